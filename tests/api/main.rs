//! Everything that talks to a real daemon or the `cocoa` binary: the application over real
//! HTTP on a real database (one module per resource; a SQLite file, or PostgreSQL with
//! `COCOA_TEST_ENGINE=postgres`, see `testdb`), the dashboard's assets, the real `cocoa serve`
//! process and the command-line tools, and several daemons on one PostgreSQL database
//! (`replicas`).

mod cli;
mod constraints;
mod dashboard;
mod demonstrations;
mod env;
mod fuzz;
mod health;
mod helpers;
mod hostile;
mod legacy;
mod missions;
mod openapi;
mod process;
mod replicas;
mod restart;
mod testdb;
mod tokens;
mod transport;
mod trials;

//! Everything that talks to a real daemon or the `cocoa` binary: the application over real
//! HTTP on a real SQLite file (one module per resource), the dashboard's assets, the real
//! `cocoa serve` process and the command-line tools.

mod cli;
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
mod restart;
mod tokens;
mod transport;
mod trials;

//! The daemon over real HTTP on a real SQLite file. One module per resource.

mod demonstrations;
mod fuzz;
mod health;
mod helpers;
mod hostile;
mod missions;
mod openapi;
mod restart;
mod tokens;
mod transport;
mod trials;

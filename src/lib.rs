//! cocoa learns, online, how to split a heterogeneous robot team across concurrent tasks whose
//! rewards are unknown (the COCOA problem).
//!
//! Data flows one way:
//!
//! ```text
//! request -> domain -> mission engine -> strategy (GP maps, acquisition) -> solver -> store -> response
//! ```
//!
//! - [`domain`]: species, teams, tasks, allocations, trait aggregates; validation.
//! - [`gp`]: Gaussian-process regression; [`model`]: the per-task trait-reward maps built on it.
//! - [`mission`]: the ask/tell engine of one mission; [`strategy`]: CMTAB and the baselines.
//! - [`solver`]: the coalition integer program (target traits -> allocation).
//! - [`mod@env`]: the emergency-response scenario (fire fighting, debris removal, coverage) as
//!   seeded robot simulations.
//! - [`sim`]: benchmark problems, the experiment runner, reports.
//! - [`store`]: SQLite persistence.
//! - [`http`], [`startup`]: the daemon.
//! - [`cli`]: the command-line tools (the benchmarks are the workspace's `cocoa-bench` crate).
//! - [`auth`]: API tokens, their scopes and mission grants.
//! - [`cancel`]: cooperative cancellation of engine work (deadlines, clients gone, shutdown).

pub mod auth;
pub mod cancel;
pub mod cli;
pub mod domain;
pub mod env;
pub mod gp;
pub mod http;
pub mod mission;
pub mod model;
pub mod service;
pub mod sim;
pub mod solver;
pub mod startup;
pub mod store;
pub mod strategy;

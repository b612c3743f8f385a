//! The `cocoa` command: the daemon and the tools around it. Parsing and dispatch only; each
//! subcommand's flags and work live in its module of [`cocoa::cli`].

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use cocoa::cli;

#[derive(Parser)]
#[command(
    name = "cocoa",
    version,
    about = "Online coalition learning for concurrent multi-robot tasks"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the HTTP daemon.
    Serve(cli::serve::Args),
    /// API tokens, on the database file directly (so the first one can be made before the
    /// daemon starts).
    Token(cli::token::Args),
    /// Solve one coalition request (JSON on stdin) and print the allocation (JSON on stdout).
    Allocate(cli::allocate::Args),
    /// Run strategies on benchmark problems; write per-trial CSV, a summary and SVG plots.
    Simulate(cli::simulate::Args),
    /// Write demonstration logs for a benchmark problem (JSON, or CSV in the reference layout).
    Demos(cli::demos::Args),
    /// Benchmark problem files.
    Problems(cli::problems::Args),
    /// Simulated environments: price an allocation, draw an episode, or plan on a daemon.
    Env(cli::env::Args),
}

fn main() -> ExitCode {
    match Cli::parse().command {
        Command::Serve(args) => cli::serve::run(args),
        Command::Token(args) => cli::token::run(args),
        Command::Allocate(args) => cli::allocate::run(args),
        Command::Simulate(args) => cli::simulate::run(args),
        Command::Demos(args) => cli::demos::run(args),
        Command::Problems(args) => cli::problems::run(args),
        Command::Env(args) => cli::env::run(args),
    }
}

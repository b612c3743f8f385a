//! `cocoa-bench`: the benchmarks of cocoa. Each measures a number that matters against a
//! baseline measured in the same run, prints a table and can write its figures as JSON.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Args, Parser, Subcommand};

mod env;
mod gp;
mod http;
mod scaling;
mod solver;
mod strategy;

#[derive(Parser)]
#[command(name = "cocoa-bench", version, about = "Benchmarks of cocoa")]
struct Cli {
    #[command(subcommand)]
    target: Target,
}

#[derive(Subcommand)]
enum Target {
    /// The coalition solver (paper-size and 10x10x100).
    Solver(Common),
    /// Gaussian-process fit, update and prediction.
    Gp(Common),
    /// One strategy step (CMTAB and the baselines) at 400 observations.
    Strategy(Common),
    /// allocation-ucb on 8 tasks x 8 species x 4 traits with 120 robots, and CMTAB at that size.
    Scaling(Common),
    /// The daemon over HTTP: suggest latency, throughput, polling dashboards, cancelled
    /// requests, storage.
    Http(HttpArgs),
    /// One evaluation of the emergency-response scenario (three robot simulations) against a
    /// clarabel QP every step; the coverage area exact against 1 cm pixels.
    Env(Common),
}

/// The options of every benchmark.
#[derive(Args)]
struct Common {
    /// Seed of the generated instances.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Number of instances or repeats (`http`: concurrent missions of part B, at most 50).
    #[arg(long, default_value_t = 200)]
    instances: usize,
    /// Also write the figures as JSON to this file.
    #[arg(long)]
    json: Option<PathBuf>,
}

#[derive(Args)]
struct HttpArgs {
    #[command(flatten)]
    common: Common,
    /// Run only this part.
    #[arg(long, value_enum)]
    only: Option<http::Part>,
    /// Dashboards polling in part C (0 skips it).
    #[arg(long, default_value_t = 5)]
    dashboards: usize,
    /// Trials of each mission of part E (storage); its marks are a fifteenth, a third and
    /// all of them.
    #[arg(long, default_value_t = 1500, value_parser = storage_trials)]
    trials: usize,
    /// The daemon binary to measure [default: the `cocoa` binary beside this one].
    #[arg(long, value_name = "PATH")]
    daemon: Option<PathBuf>,
    /// Another daemon binary (e.g. the previous commit's release build): part B also runs on
    /// it, and the ratio of the throughputs is reported.
    #[arg(long, value_name = "PATH")]
    baseline_daemon: Option<PathBuf>,
    /// A PostgreSQL server, `postgres://USER@HOST:PORT/DB` (its user may create databases):
    /// part B also runs on a fresh database there with one daemon and with two, beside SQLite.
    #[arg(long, value_name = "URL", env = "COCOA_BENCH_POSTGRES")]
    postgres: Option<String>,
}

/// Part E's trials: at least its measured window.
fn storage_trials(text: &str) -> Result<usize, String> {
    match text.trim().parse::<usize>() {
        Ok(n) if n >= http::STORAGE_WINDOW => Ok(n),
        _ => Err(format!(
            "{text:?}: expected a whole number, at least {} (the cycles measured at each mark)",
            http::STORAGE_WINDOW
        )),
    }
}

fn run(target: Target) -> anyhow::Result<()> {
    let (figures, common) = match target {
        Target::Solver(c) => (solver::run(c.seed, c.instances)?, c),
        Target::Gp(c) => (gp::run(c.seed, c.instances)?, c),
        Target::Strategy(c) => (strategy::run(c.seed, c.instances)?, c),
        Target::Scaling(c) => (scaling::run(c.seed, c.instances)?, c),
        Target::Env(c) => (env::run(c.seed, c.instances)?, c),
        Target::Http(args) => {
            let options = http::Options {
                instances: args.common.instances,
                dashboards: args.dashboards,
                trials: args.trials,
                only: args.only,
                daemon: match args.daemon {
                    Some(path) => path,
                    None => http::daemon::default_binary()?,
                },
                baseline_daemon: args.baseline_daemon,
                postgres: args.postgres,
            };
            (http::run(args.common.seed, &options)?, args.common)
        }
    };
    if let Some(path) = common.json {
        std::fs::write(&path, serde_json::to_string_pretty(&figures)?)
            .map_err(|e| anyhow::anyhow!("cannot write {}: {e}", path.display()))?;
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse().target) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            ExitCode::FAILURE
        }
    }
}

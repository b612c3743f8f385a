//! The `cocoa` command: the daemon and the tools around it. Parsing and dispatch only.

use std::io::Read;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand, ValueEnum};
use tracing_subscriber::EnvFilter;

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
    Serve {
        /// Address to listen on.
        #[arg(long, env = "COCOA_ADDR", default_value = "127.0.0.1:8080")]
        addr: SocketAddr,
        /// SQLite database file (created with its schema on first start).
        #[arg(long, env = "COCOA_DB", default_value = "cocoa.db")]
        db: PathBuf,
        /// Log format.
        #[arg(long, env = "COCOA_LOG_FORMAT", value_enum, default_value_t = LogFormat::Text)]
        log_format: LogFormat,
    },
    /// Solve one coalition request (JSON on stdin) and print the allocation (JSON on stdout).
    Allocate,
    /// Run a benchmark and print its figures.
    Bench {
        #[arg(value_enum)]
        target: BenchTarget,
        /// Seed of the generated instances.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Number of instances or repeats.
        #[arg(long, default_value_t = 200)]
        instances: usize,
        /// Also write the figures as JSON to this file.
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum LogFormat {
    Text,
    Json,
}

#[derive(Clone, Copy, ValueEnum)]
enum BenchTarget {
    /// The coalition solver (paper-size and 10x10x100).
    Solver,
    /// Gaussian-process fit, update and prediction.
    Gp,
}

fn init_tracing(format: LogFormat) {
    let filter = EnvFilter::try_from_env("COCOA_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt().with_env_filter(filter);
    match format {
        LogFormat::Text => builder.init(),
        LogFormat::Json => builder.json().init(),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Serve {
            addr,
            db,
            log_format,
        } => {
            init_tracing(log_format);
            match serve(cocoa::startup::Settings { addr, db }) {
                Ok(()) => ExitCode::SUCCESS,
                Err(err) => {
                    tracing::error!(error = %format!("{err:#}"), "daemon stopped with an error");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Allocate => {
            let mut input = String::new();
            if let Err(err) = std::io::stdin().read_to_string(&mut input) {
                eprintln!("error: cannot read stdin: {err}");
                return ExitCode::from(2);
            }
            match allocate(&input) {
                Ok(response) => {
                    println!("{response}");
                    ExitCode::SUCCESS
                }
                Err(err) => {
                    eprintln!("error: {}", err.to_string().replace('\n', " "));
                    ExitCode::from(2)
                }
            }
        }
        Command::Bench {
            target,
            seed,
            instances,
            json,
        } => {
            let result = match target {
                BenchTarget::Solver => cocoa::bench::solver::run(seed, instances),
                BenchTarget::Gp => cocoa::bench::gp::run(seed, instances),
            };
            match result.and_then(|figures| {
                if let Some(path) = json {
                    std::fs::write(&path, serde_json::to_string_pretty(&figures)?)?;
                }
                Ok(())
            }) {
                Ok(()) => ExitCode::SUCCESS,
                Err(err) => {
                    eprintln!("error: {err:#}");
                    ExitCode::FAILURE
                }
            }
        }
    }
}

fn serve(settings: cocoa::startup::Settings) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    runtime.block_on(async move {
        let app = cocoa::startup::Application::build(&settings).await?;
        tracing::info!(addr = %app.local_addr()?, db = %settings.db.display(), "cocoa listening");
        app.run_until_stopped().await
    })
}

// Wired to `cocoa::cli::allocate` once the solver lands.
fn allocate(_input: &str) -> Result<String, String> {
    Err("the solver is not built yet".into())
}

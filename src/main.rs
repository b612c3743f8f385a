//! The `cocoa` command: the daemon and the tools around it. Parsing and dispatch only.

use std::io::Read;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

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
        #[command(flatten)]
        args: ServeArgs,
        /// Log format.
        #[arg(long, env = "COCOA_LOG_FORMAT", value_enum, default_value_t = LogFormat::Text)]
        log_format: LogFormat,
    },
    /// API tokens, on the database file directly (so the first one can be made before the
    /// daemon starts).
    Token {
        #[command(subcommand)]
        command: TokenCommand,
        /// SQLite database file.
        #[arg(long, env = "COCOA_DB", default_value = "cocoa.db", global = true)]
        db: PathBuf,
    },
    /// Solve one coalition request (JSON on stdin) and print the allocation (JSON on stdout).
    Allocate,
    /// Run strategies on benchmark problems; write per-trial CSV, a summary and SVG plots.
    Simulate {
        /// Problem file (JSON; format in the README) [default: the paper's problems
        /// (data/paper-problems.json), built into the binary].
        #[arg(long)]
        problems: Option<PathBuf>,
        /// Run on N problems generated from --generate-seed (every shape in turn, as
        /// `cocoa problems generate`) instead of a file; they are saved as OUT/problems.json.
        #[arg(long, value_name = "N", conflicts_with = "problems")]
        generate: Option<usize>,
        /// Seed of the problems --generate draws.
        #[arg(long, value_name = "S", default_value_t = 1, requires = "generate")]
        generate_seed: u64,
        /// Problems to run, by name (default: the file's reported teams, else all).
        #[arg(long, value_delimiter = ',')]
        teams: Option<Vec<String>>,
        /// Strategies to run, by name.
        #[arg(long, value_delimiter = ',', default_value = "cmtab,ia,us,fd,random")]
        strategies: Vec<String>,
        /// JSON file of strategy variants: [{"label": "..", "name": "cmtab", "options": {..}}].
        #[arg(long)]
        strategy_file: Option<PathBuf>,
        /// Independent rounds per problem and strategy.
        #[arg(long, default_value_t = 5)]
        rounds: usize,
        /// Trials per run.
        #[arg(long, default_value_t = 400)]
        iterations: usize,
        /// Seed of the whole experiment.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Runs in parallel (default: the number of cores).
        #[arg(long)]
        jobs: Option<usize>,
        /// Output folder.
        #[arg(long, default_value = "results/simulate")]
        out: PathBuf,
        /// Hide the progress bar.
        #[arg(long)]
        quiet: bool,
        /// Demonstrations given to every mission before its first trial.
        #[arg(long, default_value_t = 0)]
        demonstrations: usize,
        /// Quality band of the demonstrations, in standard deviations of random allocations'
        /// totals above their mean: LO,HI (e.g. 1,2).
        #[arg(long, value_name = "LO,HI", default_value = "1,2", value_parser = band)]
        demo_band: (f64, f64),
        /// Demonstrations run by this problem's team (same file, same ground truth) for every
        /// mission, as the paper's code does with team 0 (default: each problem's own team).
        #[arg(long)]
        demo_team: Option<String>,
        /// Transfer experiment: first run --pretrain-trials trials on this problem's team (same
        /// file, same ground truth), then change every mission's team to its own and record.
        #[arg(long, requires = "pretrain_trials")]
        pretrain_team: Option<String>,
        /// Trials on --pretrain-team before the team change.
        #[arg(long, requires = "pretrain_team")]
        pretrain_trials: Option<usize>,
    },
    /// Write demonstration logs for a benchmark problem (JSON, or CSV in the reference layout).
    Demos {
        /// Problem file (JSON; format in the README) [default: the paper's problems
        /// (data/paper-problems.json), built into the binary].
        #[arg(long)]
        problems: Option<PathBuf>,
        /// The problem whose team runs the demonstrations.
        #[arg(long, default_value = "paper-team-0")]
        team: String,
        #[arg(long, default_value_t = 100)]
        count: usize,
        /// Quality band in standard deviations of random allocations' totals above their mean:
        /// LO,HI (e.g. 1,2).
        #[arg(long, value_name = "LO,HI", default_value = "1,2", value_parser = band)]
        band: (f64, f64),
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Write CSV (the reference code's column layout) instead of JSON.
        #[arg(long)]
        csv: bool,
        /// Output file (default: stdout).
        #[arg(long)]
        out: Option<PathBuf>,
    },
    /// Benchmark problem files.
    Problems {
        #[command(subcommand)]
        command: ProblemsCommand,
    },
}

/// The flags of `cocoa serve` (everything but the log format): the daemon's settings.
#[derive(clap::Args)]
struct ServeArgs {
    /// Address to listen on.
    #[arg(long, env = "COCOA_ADDR", default_value = "127.0.0.1:8080")]
    addr: SocketAddr,
    /// SQLite database file (created with its schema on first start).
    #[arg(long, env = "COCOA_DB", default_value = "cocoa.db")]
    db: PathBuf,
    /// Seconds a client has to send a request's headers, counted from the connection's
    /// opening (first request) or from the first byte of a later request on a kept-alive
    /// connection; a client still sending them then is disconnected (slowloris guard).
    #[arg(long, env = "COCOA_HEADER_TIMEOUT", value_name = "SECONDS", default_value = "10", value_parser = positive_seconds)]
    header_timeout: Duration,
    /// Seconds a client has to send a request's whole body, counted from its headers; past
    /// them the request is answered 408 and the connection closed.
    #[arg(long, env = "COCOA_BODY_TIMEOUT", value_name = "SECONDS", default_value = "30", value_parser = positive_seconds)]
    body_timeout: Duration,
    /// Seconds a kept-alive connection may sit idle between two requests before the server
    /// closes it.
    #[arg(long, env = "COCOA_IDLE_TIMEOUT", value_name = "SECONDS", default_value = "60", value_parser = positive_seconds)]
    idle_timeout: Duration,
    /// Most client connections served at once; past it a new connection is answered 503
    /// (with Retry-After) and closed. Keep it below the process's file-descriptor limit.
    #[arg(long, env = "COCOA_MAX_CONNECTIONS", value_name = "N", default_value_t = cocoa::startup::DEFAULT_MAX_CONNECTIONS, value_parser = at_least_one)]
    max_connections: usize,
    /// Seconds one engine job (a suggestion, a model refit, a demonstration fit) may run;
    /// past them it is cancelled and its request answered 503 (nothing is stored).
    #[arg(long, env = "COCOA_SUGGEST_TIMEOUT", value_name = "SECONDS", default_value = "30", value_parser = positive_seconds)]
    suggest_timeout: Duration,
    /// Seconds the daemon takes at most to stop after SIGTERM or Ctrl-C: it stops
    /// accepting, cancels engine work (those requests answer 503), lets requests in flight
    /// finish, cuts the connections still open when the grace is nearly over, and closes
    /// the database.
    #[arg(long, env = "COCOA_SHUTDOWN_GRACE", value_name = "SECONDS", default_value = "10", value_parser = seconds)]
    shutdown_grace: Duration,
    /// Another host name requests may carry in `Host` (repeat, or separate with commas),
    /// e.g. the name a proxy or the Docker host is reached by. `localhost` and IP addresses
    /// are always served; any other name is answered 421 (a defence against DNS
    /// rebinding).
    #[arg(
        long = "allowed-host",
        env = "COCOA_ALLOWED_HOSTS",
        value_name = "HOST",
        value_delimiter = ','
    )]
    allowed_hosts: Vec<String>,
    /// Serve without authentication (no token is checked), on any address; logged as a
    /// warning at every start. Without it, a daemon whose database holds no token serves
    /// only on a loopback address.
    #[arg(long, env = "COCOA_NO_AUTH")]
    no_auth: bool,
    /// Serve /metrics without a token (it needs a read token otherwise).
    #[arg(long, env = "COCOA_METRICS_PUBLIC")]
    metrics_public: bool,
}

impl From<ServeArgs> for cocoa::startup::Settings {
    fn from(a: ServeArgs) -> Self {
        cocoa::startup::Settings {
            addr: a.addr,
            db: a.db,
            header_timeout: a.header_timeout,
            body_timeout: a.body_timeout,
            idle_timeout: a.idle_timeout,
            max_connections: a.max_connections,
            suggest_timeout: a.suggest_timeout,
            shutdown_grace: a.shutdown_grace,
            allowed_hosts: a.allowed_hosts,
            no_auth: a.no_auth,
            metrics_public: a.metrics_public,
        }
    }
}

#[derive(Subcommand)]
enum TokenCommand {
    /// Create a token and print its secret (shown this once; only its hash is stored).
    Create {
        #[arg(long)]
        name: String,
        /// read (every GET), write (read + every change to missions), admin (write + tokens).
        #[arg(long, value_parser = ["read", "write", "admin"])]
        scope: String,
        /// Limit the token to this mission (repeat for more); without it, every mission.
        #[arg(long = "mission", value_name = "ID")]
        missions: Vec<i64>,
    },
    /// List the tokens (never their secrets).
    List,
    /// Revoke a token by name.
    Revoke { name: String },
}

#[derive(Subcommand)]
enum ProblemsCommand {
    /// Draw random problems from a seed (2-5 tasks, 3-6 species, 2-4 traits) and write them,
    /// exact optima included, as a problem file; the same seed gives the same file.
    Generate {
        #[arg(long)]
        seed: u64,
        /// Number of problems.
        #[arg(long)]
        count: usize,
        /// Reward shapes, taken in turn (problem i gets the (i mod k)-th of the k listed).
        #[arg(
            long,
            value_delimiter = ',',
            default_value = "gaussian-bump,threshold,multimodal"
        )]
        shapes: Vec<String>,
        /// Output file (default: stdout).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

#[derive(Clone, Copy, ValueEnum)]
enum LogFormat {
    Text,
    Json,
}

/// A duration given as seconds, fractions allowed (`0.5`), zero allowed.
fn seconds(text: &str) -> Result<Duration, String> {
    let value: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("{text:?} is not a number of seconds"))?;
    if !value.is_finite() || value < 0.0 {
        return Err(format!(
            "{text:?}: seconds must be a finite number, 0 or more"
        ));
    }
    Duration::try_from_secs_f64(value).map_err(|e| format!("{text:?}: {e}"))
}

/// A duration given as seconds, fractions allowed, above zero.
fn positive_seconds(text: &str) -> Result<Duration, String> {
    let d = seconds(text)?;
    if d.is_zero() {
        return Err(format!("{text:?}: must be more than 0 seconds"));
    }
    Ok(d)
}

/// A count of 1 or more.
fn at_least_one(text: &str) -> Result<usize, String> {
    match text.trim().parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!("{text:?}: expected a whole number, 1 or more")),
    }
}

/// A quality band `LO,HI`: two numbers, LO below HI.
fn band(text: &str) -> Result<(f64, f64), String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [lo, hi] = parts[..] else {
        return Err(format!(
            "{text:?}: expected two numbers LO,HI separated by a comma, e.g. 1,2"
        ));
    };
    let number = |s: &str| {
        s.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("{text:?}: {s:?} is not a number"))
    };
    let (lo, hi) = (number(lo)?, number(hi)?);
    if lo >= hi {
        return Err(format!("{text:?}: LO must be below HI"));
    }
    Ok((lo, hi))
}

fn init_tracing(format: LogFormat) {
    let filter = EnvFilter::try_from_env("COCOA_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()));
    match format {
        LogFormat::Text => builder.init(),
        LogFormat::Json => builder.json().init(),
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match cli.command {
        Command::Serve { args, log_format } => {
            init_tracing(log_format);
            let settings = args.into();
            match serve(settings) {
                Ok(()) => ExitCode::SUCCESS,
                Err(err) => {
                    tracing::error!(error = %format!("{err:#}"), "daemon stopped with an error");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Token { command, db } => {
            let command = match command {
                TokenCommand::Create {
                    name,
                    scope,
                    missions,
                } => cocoa::cli::token::Command::Create {
                    name,
                    scope,
                    missions: (!missions.is_empty()).then_some(missions),
                },
                TokenCommand::List => cocoa::cli::token::Command::List,
                TokenCommand::Revoke { name } => cocoa::cli::token::Command::Revoke { name },
            };
            match cocoa::cli::token::run(&db, command) {
                Ok(out) => {
                    print!("{out}");
                    ExitCode::SUCCESS
                }
                Err(err) => {
                    eprintln!("error: {err:#}");
                    ExitCode::from(2)
                }
            }
        }
        Command::Allocate => {
            let mut input = String::new();
            if let Err(err) = std::io::stdin().read_to_string(&mut input) {
                eprintln!("error: cannot read stdin: {err}");
                return ExitCode::from(2);
            }
            match cocoa::cli::allocate::run(&input) {
                Ok(response) => {
                    println!(
                        "{}",
                        serde_json::to_string(&response).expect("response serialises")
                    );
                    ExitCode::SUCCESS
                }
                Err(err) => {
                    eprintln!("error: {}", err.to_string().replace('\n', " "));
                    ExitCode::from(2)
                }
            }
        }
        Command::Simulate {
            problems,
            generate,
            generate_seed,
            teams,
            strategies,
            strategy_file,
            rounds,
            iterations,
            seed,
            jobs,
            out,
            quiet,
            demonstrations,
            demo_band,
            demo_team,
            pretrain_team,
            pretrain_trials,
        } => {
            let options = cocoa::cli::simulate::SimulateOptions {
                problems,
                generate: generate.map(|count| (count, generate_seed)),
                teams,
                strategies,
                strategy_file,
                rounds,
                iterations,
                seed,
                jobs: jobs.unwrap_or_else(|| {
                    std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
                }),
                out,
                progress: !quiet,
                demonstrations,
                demo_band,
                demo_team,
                pretrain: pretrain_team.zip(pretrain_trials),
            };
            match cocoa::cli::simulate::run(&options) {
                Ok(()) => ExitCode::SUCCESS,
                Err(err) => {
                    eprintln!("error: {err:#}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Demos {
            problems,
            team,
            count,
            band,
            seed,
            csv,
            out,
        } => {
            let options = cocoa::cli::demos::DemosOptions {
                problems,
                team,
                count,
                band,
                seed,
                csv,
                out,
            };
            match cocoa::cli::demos::run(&options) {
                Ok(()) => ExitCode::SUCCESS,
                Err(err) => {
                    eprintln!("error: {err:#}");
                    ExitCode::FAILURE
                }
            }
        }
        Command::Problems {
            command:
                ProblemsCommand::Generate {
                    seed,
                    count,
                    shapes,
                    out,
                },
        } => {
            let options = cocoa::cli::problems::GenerateOptions {
                seed,
                count,
                shapes,
                out,
            };
            match cocoa::cli::problems::run(&options) {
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
    let result = runtime.block_on(async move {
        let app = cocoa::startup::Application::build(&settings).await?;
        tracing::info!(addr = %app.local_addr()?, db = %settings.db.display(), "cocoa listening");
        app.run_until_stopped().await
    });
    // Engine jobs were cancelled and stop within milliseconds; do not wait on a straggler
    // (dropping the runtime would wait for every blocking thread).
    runtime.shutdown_timeout(cocoa::startup::EXIT_MARGIN / 2);
    result
}

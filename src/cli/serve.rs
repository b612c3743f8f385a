//! `cocoa serve`: the HTTP daemon, its flags converted into [`Settings`].

use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use clap::ValueEnum;
use tracing_subscriber::EnvFilter;

use super::{at_least_one, positive_seconds, seconds};

/// A count of 1 or more that fits 32 bits.
fn at_least_one_u32(text: &str) -> Result<u32, String> {
    let n = at_least_one(text)?;
    u32::try_from(n).map_err(|_| format!("{text:?}: at most {}", u32::MAX))
}
use crate::startup::{
    Application, DEFAULT_MAX_CONNECTIONS, EXIT_MARGIN, Settings, default_factor_cache,
};
use crate::store::{Db, DbOptions};

/// The flags of `cocoa serve`.
#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    settings: SettingsArgs,
    /// Log format.
    #[arg(long, env = "COCOA_LOG_FORMAT", value_enum, default_value_t = LogFormat::Text)]
    log_format: LogFormat,
}

#[derive(Clone, Copy, ValueEnum)]
enum LogFormat {
    Text,
    Json,
}

/// The flags of `cocoa serve` but the log format: the daemon's settings.
#[derive(clap::Args)]
struct SettingsArgs {
    /// Address to listen on.
    #[arg(long, env = "COCOA_ADDR", default_value = "127.0.0.1:8080")]
    addr: SocketAddr,
    /// The database: a SQLite file (a path or `sqlite:PATH`, created with its schema on first
    /// start), or a PostgreSQL server, `postgres://USER[:PASSWORD]@HOST[:PORT]/DATABASE` (the
    /// database must exist; its schema is applied). Several daemons may serve one PostgreSQL
    /// database, each any mission.
    #[arg(
        long,
        env = "COCOA_DB",
        default_value = "cocoa.db",
        value_name = "PATH|URL"
    )]
    db: Db,
    /// Connections of the database pool. PostgreSQL (default 16): a write in flight holds one
    /// from its mission's lock to its commit, so give at least the writes served at once plus
    /// a few for reads, and keep the daemons' sum below the server's `max_connections`.
    /// SQLite (default 4): read-only connections beside the one writer.
    #[arg(long, env = "COCOA_DB_MAX_CONNECTIONS", value_name = "N", value_parser = at_least_one_u32)]
    db_max_connections: Option<u32>,
    /// Seconds a request waits for a database connection (on PostgreSQL, also for the server
    /// to come back) before it is answered 503 with Retry-After. Default: 5 on PostgreSQL, 30
    /// on SQLite.
    #[arg(long, env = "COCOA_DB_ACQUIRE_TIMEOUT", value_name = "SECONDS", value_parser = positive_seconds)]
    db_acquire_timeout: Option<Duration>,
    /// PostgreSQL: seconds a write waits for a mission another write holds (from any daemon)
    /// before it is answered 503 with Retry-After.
    #[arg(long, env = "COCOA_DB_LOCK_TIMEOUT", value_name = "SECONDS", default_value = "60", value_parser = positive_seconds)]
    db_lock_timeout: Duration,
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
    #[arg(long, env = "COCOA_MAX_CONNECTIONS", value_name = "N", default_value_t = DEFAULT_MAX_CONNECTIONS, value_parser = at_least_one)]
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
    /// Directory where a graceful stop leaves the GP factors of the engines in memory, so
    /// that the first request to a large mission after the restart need not recompute them
    /// (a cache checked against the database, never a source of truth) [default: a SQLite
    /// database's path with `-factors` appended; none on PostgreSQL].
    #[arg(long, env = "COCOA_FACTOR_CACHE", value_name = "DIR")]
    factor_cache: Option<PathBuf>,
    /// Keep no factor cache.
    #[arg(long, env = "COCOA_NO_FACTOR_CACHE", conflicts_with = "factor_cache")]
    no_factor_cache: bool,
}

impl From<SettingsArgs> for Settings {
    fn from(a: SettingsArgs) -> Self {
        Settings {
            addr: a.addr,
            db_options: DbOptions {
                max_connections: a.db_max_connections,
                acquire_timeout: a.db_acquire_timeout,
                lock_timeout: a.db_lock_timeout,
                ..DbOptions::default()
            },
            header_timeout: a.header_timeout,
            body_timeout: a.body_timeout,
            idle_timeout: a.idle_timeout,
            max_connections: a.max_connections,
            suggest_timeout: a.suggest_timeout,
            shutdown_grace: a.shutdown_grace,
            allowed_hosts: a.allowed_hosts,
            no_auth: a.no_auth,
            metrics_public: a.metrics_public,
            factor_cache: if a.no_factor_cache {
                None
            } else {
                a.factor_cache.or_else(|| default_factor_cache(&a.db))
            },
            db: a.db,
        }
    }
}

/// Runs the daemon until SIGTERM or Ctrl-C; an error is logged.
pub fn run(args: Args) -> ExitCode {
    init_tracing(args.log_format);
    match serve(args.settings.into()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            tracing::error!(error = %format!("{err:#}"), "daemon stopped with an error");
            ExitCode::FAILURE
        }
    }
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

fn serve(settings: Settings) -> anyhow::Result<()> {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let result = runtime.block_on(async move {
        let app = Application::build(&settings).await?;
        tracing::info!(addr = %app.local_addr()?, db = %settings.db, "cocoa listening");
        app.run_until_stopped().await
    });
    // Engine jobs were cancelled and stop within milliseconds; do not wait on a straggler
    // (dropping the runtime would wait for every blocking thread).
    runtime.shutdown_timeout(EXIT_MARGIN / 2);
    result
}

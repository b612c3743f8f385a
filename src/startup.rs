//! Building and running the daemon: bind the listener, open the store, serve until a signal.
//!
//! `Application::build` binds its own listener, so tests can ask for port 0 and read the port
//! back; `run_until_stopped` serves until Ctrl-C or SIGTERM.
//!
//! The transport (the accept loop and its per-connection limits) is `crate::http::server`.
//!
//! **Shutdown.** When the shutdown future resolves the listener is closed, every engine job is
//! cancelled ([`Missions::shutdown`](crate::service::Missions::shutdown): their requests answer
//! 503 within ~100 ms), and every open connection is asked to finish its request in flight and
//! close (hyper's graceful shutdown). Whatever happens, the daemon is done within
//! [`Settings::shutdown_grace`]: connections still open when the drain's share of it is over
//! are cut, then the store is closed (which checkpoints the WAL) in what remains.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::time::Instant;

use crate::http::server::{Server, Transport};
use crate::http::{AppState, AuthPolicy, HostPolicy, router};
use crate::service::{FactorCache, Limits};
use crate::store::{Db, DbOptions, Store};

/// Default of [`Settings::header_timeout`].
pub const DEFAULT_HEADER_TIMEOUT: Duration = Duration::from_secs(10);
/// Default of [`Settings::body_timeout`].
pub const DEFAULT_BODY_TIMEOUT: Duration = Duration::from_secs(30);
/// Default of [`Settings::idle_timeout`].
pub const DEFAULT_IDLE_TIMEOUT: Duration = Duration::from_secs(60);
/// Default of [`Settings::max_connections`].
pub const DEFAULT_MAX_CONNECTIONS: usize = 1024;
/// Default of [`Settings::suggest_timeout`].
pub const DEFAULT_SUGGEST_TIMEOUT: Duration = Duration::from_secs(30);
/// Default of [`Settings::shutdown_grace`].
pub const DEFAULT_SHUTDOWN_GRACE: Duration = Duration::from_secs(10);

/// What a write may hold its mission's database lock beyond twice the suggest timeout (see
/// [`DbOptions::write_hold`]).
pub const WRITE_HOLD_MARGIN: Duration = Duration::from_secs(30);

/// Part of the shutdown grace left for the process to exit once the store is closed.
pub const EXIT_MARGIN: Duration = Duration::from_millis(250);

/// What the daemon needs to start.
#[derive(Debug, Clone)]
pub struct Settings {
    pub addr: SocketAddr,
    /// The database: a SQLite file, or a PostgreSQL server several daemons may share.
    pub db: Db,
    /// Connection-pool limits and timeouts ([`DbOptions::write_hold`] is derived from
    /// [`Settings::suggest_timeout`] at start-up).
    pub db_options: DbOptions,
    /// Longest a request's head may take to arrive (from the connection's opening, or from the
    /// first byte of a later request on a kept-alive connection).
    pub header_timeout: Duration,
    /// Longest a request's body may take to arrive in full, from its head; past it, 408.
    pub body_timeout: Duration,
    /// Longest a kept-alive connection may sit idle between two requests.
    pub idle_timeout: Duration,
    /// Most connections served at once; past it new ones are answered 503 and closed.
    pub max_connections: usize,
    /// Longest one engine job (a suggestion, a refit) may run ([`Limits::engine_timeout`]).
    pub suggest_timeout: Duration,
    /// Longest the daemon takes to stop after the shutdown signal, whatever is in flight.
    pub shutdown_grace: Duration,
    /// Host names served besides `localhost` and IP addresses ([`HostPolicy`]).
    pub allowed_hosts: Vec<String>,
    /// Serve without authentication, whatever the address and the tokens (`--no-auth`).
    pub no_auth: bool,
    /// `/metrics` needs no token (`--metrics-public`).
    pub metrics_public: bool,
    /// Where loaded engines' factors are kept across a graceful restart
    /// ([`FactorCache`]); `None` keeps none.
    pub factor_cache: Option<PathBuf>,
}

/// The factor cache's default directory: beside a SQLite file, `<db>-factors`; none on
/// PostgreSQL (a replica keeps one only where `--factor-cache` says).
pub fn default_factor_cache(db: &Db) -> Option<PathBuf> {
    match db {
        Db::Sqlite(path) => {
            let mut name = path.as_os_str().to_owned();
            name.push("-factors");
            Some(PathBuf::from(name))
        }
        Db::Postgres(_) => None,
    }
}

impl Settings {
    /// Settings with every limit at its default.
    pub fn new(addr: SocketAddr, db: impl Into<Db>) -> Self {
        let db = db.into();
        Settings {
            addr,
            db_options: DbOptions::default(),
            header_timeout: DEFAULT_HEADER_TIMEOUT,
            body_timeout: DEFAULT_BODY_TIMEOUT,
            idle_timeout: DEFAULT_IDLE_TIMEOUT,
            max_connections: DEFAULT_MAX_CONNECTIONS,
            suggest_timeout: DEFAULT_SUGGEST_TIMEOUT,
            shutdown_grace: DEFAULT_SHUTDOWN_GRACE,
            allowed_hosts: Vec::new(),
            no_auth: false,
            metrics_public: false,
            factor_cache: default_factor_cache(&db),
            db,
        }
    }
}

impl Default for Settings {
    /// `127.0.0.1:8080`, `cocoa.db`, the default limits.
    fn default() -> Self {
        Settings::new(
            SocketAddr::from(([127, 0, 0, 1], 8080)),
            std::path::PathBuf::from("cocoa.db"),
        )
    }
}

/// A daemon bound to its address with its database open.
pub struct Application {
    listener: TcpListener,
    store: Store,
    transport: Transport,
    limits: Limits,
    hosts: HostPolicy,
    auth: AuthPolicy,
    factor_cache: Option<FactorCache>,
}

impl Application {
    pub async fn build(settings: &Settings) -> anyhow::Result<Self> {
        anyhow::ensure!(
            settings.max_connections >= 1,
            "max connections must be at least 1"
        );
        for (name, d) in [
            ("header timeout", settings.header_timeout),
            ("body timeout", settings.body_timeout),
            ("idle timeout", settings.idle_timeout),
            ("suggest timeout", settings.suggest_timeout),
        ] {
            anyhow::ensure!(!d.is_zero(), "{name} must be positive");
        }
        let db_options = DbOptions {
            // A write holds its mission's lock while the engine is rebuilt and computes, each
            // at most the suggest timeout.
            write_hold: settings.suggest_timeout * 2 + WRITE_HOLD_MARGIN,
            ..settings.db_options.clone()
        };
        let store = Store::connect(&settings.db, &db_options).await?;
        let loopback = settings.addr.ip().is_loopback();
        let tokens = store.any_active_token().await?;
        if settings.no_auth {
            tracing::warn!(
                addr = %settings.addr,
                "--no-auth: serving without authentication; anyone who reaches the port can read, change and delete every mission"
            );
        } else if !tokens && loopback {
            tracing::warn!(
                addr = %settings.addr,
                "the database holds no token: serving without authentication on this loopback address until one is created (cocoa token create)"
            );
        } else if !tokens {
            anyhow::bail!(
                "refusing to serve {} without authentication: the database holds no token. Create one first:\n  cocoa token create --name admin --scope admin --db {}\nand send it as `Authorization: Bearer <secret>`; or listen on a loopback address, or pass --no-auth to serve without authentication",
                settings.addr,
                settings.db
            );
        }
        let listener = TcpListener::bind(settings.addr)
            .await
            .map_err(|e| anyhow::anyhow!("cannot listen on {}: {e}", settings.addr))?;
        Ok(Application {
            listener,
            store,
            transport: Transport {
                header_timeout: settings.header_timeout,
                body_timeout: settings.body_timeout,
                idle_timeout: settings.idle_timeout,
                max_connections: settings.max_connections,
                shutdown_grace: settings.shutdown_grace,
            },
            limits: Limits {
                engine_timeout: settings.suggest_timeout,
            },
            hosts: HostPolicy::new(&settings.allowed_hosts),
            auth: AuthPolicy {
                disabled: settings.no_auth,
                loopback,
                metrics_public: settings.metrics_public,
            },
            factor_cache: settings.factor_cache.clone().map(FactorCache::new),
        })
    }

    /// The address actually bound (useful with port 0).
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.listener.local_addr()
    }

    /// Serves until `shutdown` resolves, then stops within the shutdown grace: cancels the
    /// engine jobs, drains the connections (cutting those still open at the end), closes the
    /// store.
    pub async fn run_until<F>(self, shutdown: F) -> anyhow::Result<()>
    where
        F: std::future::Future<Output = ()> + Send + 'static,
    {
        let Application {
            listener,
            store,
            transport,
            limits,
            hosts,
            auth,
            factor_cache,
        } = self;
        let state = AppState::with_limits(store.clone(), limits)
            .with_hosts(hosts)
            .with_auth(auth);
        let missions = state.missions.clone();
        if let Some(cache) = factor_cache {
            missions.use_factor_cache(cache);
        }
        let app = router(state);
        let server = Server::new(app, transport);
        let stop = server.serve(listener, shutdown).await;
        // The accept loop has ended: the signal came. Cancel engine work first, so requests
        // waiting on it answer (503) and their connections can finish.
        let started = Instant::now();
        let deadline = started + transport.shutdown_grace;
        missions.shutdown();
        tracing::info!(
            open_connections = stop.open(),
            engine_jobs_running = missions.engine_jobs_running(),
            grace_s = transport.shutdown_grace.as_secs_f64(),
            "stopped accepting; engine jobs cancelled; draining connections"
        );
        // The drain gets most of the grace; closing the store (a WAL checkpoint) the rest, less
        // a margin for the process's own exit (the runtime's teardown).
        let close_share = (transport.shutdown_grace / 4).min(Duration::from_secs(1));
        let cut = stop.drain(deadline - close_share).await;
        if cut == 0 {
            tracing::info!(
                elapsed_ms = started.elapsed().as_millis() as u64,
                "every connection finished"
            );
        } else {
            tracing::warn!(
                cut,
                elapsed_ms = started.elapsed().as_millis() as u64,
                "shutdown grace nearly over: connections cut"
            );
        }
        let close_by =
            (deadline - EXIT_MARGIN.min(close_share / 2)).max(Instant::now() + close_share / 2);
        // The factors of the engines held go to the factor cache in half of what is left
        // before the store must close: a hint for the next start, never needed.
        let save_by = Instant::now() + close_by.saturating_duration_since(Instant::now()) / 2;
        let saved = missions.save_factors(save_by.into_std()).await;
        if saved.missions > 0 {
            tracing::info!(
                missions = saved.missions,
                bytes = saved.bytes,
                elapsed_ms = started.elapsed().as_millis() as u64,
                "engine factors saved for the next start"
            );
        }
        match tokio::time::timeout_at(close_by, store.close()).await {
            Ok(()) => tracing::info!(
                elapsed_ms = started.elapsed().as_millis() as u64,
                "store closed"
            ),
            Err(_) => tracing::error!(
                elapsed_ms = started.elapsed().as_millis() as u64,
                "the store did not close within the shutdown grace"
            ),
        }
        Ok(())
    }

    /// Serves until Ctrl-C or SIGTERM.
    pub async fn run_until_stopped(self) -> anyhow::Result<()> {
        self.run_until(shutdown_signal()).await
    }
}

/// Resolves on Ctrl-C or (on Unix) SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        if let Err(err) = tokio::signal::ctrl_c().await {
            tracing::error!(error = %err, "cannot listen for Ctrl-C");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut sig) => {
                sig.recv().await;
            }
            Err(err) => {
                tracing::error!(error = %err, "cannot listen for SIGTERM");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = terminate => {},
    }
    tracing::info!("shutdown signal received");
}

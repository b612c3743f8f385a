//! Storage through sqlx, on SQLite (a file, the default) or PostgreSQL (a server several daemons
//! share): pool set-up, migrations, every query, and the typed records the rest of the service
//! sees.
//!
//! The database is the source of truth of the service. On SQLite, connections use WAL,
//! synchronous FULL (a commit is on disk before the reply that acknowledges it), a busy timeout
//! and foreign keys; one connection writes, a few read beside it. On PostgreSQL one pool serves
//! both, and a write to a mission holds its row lock (`SELECT ... FOR UPDATE`) from the read of
//! its record to its commit ([`MissionWrite`]), so that writes to one mission are serialised by
//! the database whichever daemon makes them. Each engine has its schema (`migrations/` for
//! SQLite, `migrations/postgres/` for PostgreSQL), applied at start-up; missions written by the
//! previous storage format (SQLite only) are converted (`legacy`). Only this module contains
//! SQL, and it decodes every JSON column once, into typed records (`records`): a corrupt row is
//! a [`StoreError::Corrupt`], never a panic.
//!
//! A query is written once for both engines: `on!` expands its body for each connection type,
//! and the few places where the dialects differ (the clock, the pending list) ask the
//! `Dialect`. Integers are 64-bit and reals double precision on both; timestamps are text of
//! the same form (`2026-12-13T10:11:12.345Z`, UTC, milliseconds).
//!
//! The record (trials, observations, team versions, demonstrations) is append-mostly; an engine
//! is stored as its small head plus the arms its write changed ([`EngineWrite`]), in the same
//! transaction as the record it goes with, so the two never disagree and the bytes written per
//! request do not grow with the mission.

use std::path::{Path, PathBuf};
use std::str::FromStr;
use std::time::Duration;

use sqlx::pool::PoolConnection;
use sqlx::postgres::{PgConnectOptions, PgPoolOptions};
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use sqlx::{PgConnection, PgPool, Postgres, Sqlite, SqliteConnection, SqlitePool, Transaction};
use thiserror::Error;

/// Runs `$body` on a [`Conn`], once written, compiled for each engine: `$c` is the engine's
/// connection (`&mut SqliteConnection` or `&mut PgConnection`), `$d` its [`Dialect`].
macro_rules! on {
    ($conn:expr, |$c:ident, $d:ident| $body:expr) => {
        match $conn {
            $crate::store::Conn::Sqlite($c) => {
                #[allow(unused_variables)]
                let $d = $crate::store::Dialect::Sqlite;
                $body
            }
            $crate::store::Conn::Postgres($c) => {
                #[allow(unused_variables)]
                let $d = $crate::store::Dialect::Postgres;
                $body
            }
        }
    };
}

mod legacy;
mod missions;
mod records;
mod tokens;

pub use missions::{EngineWrite, MissionWrite, NewMission, NewTrial, StoredEngine, TrialFilter};
pub use records::{DemonstrationRecord, MissionRecord, MissionSpec, TeamRecord, TrialRecord};
pub use tokens::{NewToken, TokenInsert, TokenRow};

#[derive(Debug, Error)]
pub enum StoreError {
    #[error("cannot open database {path}: {source}")]
    Open {
        path: String,
        #[source]
        source: sqlx::Error,
    },
    #[error("cannot apply migrations: {0}")]
    Migrate(#[from] sqlx::migrate::MigrateError),
    #[error("database error: {0}")]
    Sql(#[from] sqlx::Error),
    /// A stored value that does not decode: the database was changed outside the service.
    #[error("corrupt {what}: {source}")]
    Corrupt {
        what: String,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A mission of the previous storage format that could not be converted at start-up.
    #[error(
        "mission {0} is stored in the previous format and could not be converted (see the start-up log)"
    )]
    Unconverted(i64),
}

impl StoreError {
    fn corrupt(
        what: impl Into<String>,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        StoreError::Corrupt {
            what: what.into(),
            source: Box::new(source),
        }
    }

    /// Whether the database could not answer now (unreachable, restarting, out of connections,
    /// a lock or the pool waited for too long): nothing was changed, and the same request may
    /// succeed later.
    pub fn is_unavailable(&self) -> bool {
        match self {
            StoreError::Sql(e) | StoreError::Open { source: e, .. } => unavailable(e),
            _ => false,
        }
    }
}

fn unavailable(err: &sqlx::Error) -> bool {
    match err {
        sqlx::Error::PoolTimedOut
        | sqlx::Error::PoolClosed
        | sqlx::Error::Io(_)
        | sqlx::Error::Tls(_)
        | sqlx::Error::WorkerCrashed
        | sqlx::Error::BeginFailed => true,
        sqlx::Error::Database(e) => {
            let code = e.code();
            let code = code.as_deref().unwrap_or("");
            // SQLite: busy or locked past the busy timeout. PostgreSQL: connection exceptions
            // (08), shutting down or starting up (57P01-57P03), too many connections (53300),
            // a lock not taken within the lock timeout (55P03), a deadlock or serialisation
            // failure (40001, 40P01), a statement cancelled by its timeout (57014), idle in a
            // transaction for too long (25P03).
            code.starts_with("08")
                || matches!(
                    code,
                    "57P01"
                        | "57P02"
                        | "57P03"
                        | "53300"
                        | "55P03"
                        | "40001"
                        | "40P01"
                        | "57014"
                        | "25P03"
                )
                || e.message().contains("database is locked")
        }
        _ => false,
    }
}

/// Where the service's database is: a SQLite file, or a PostgreSQL server.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Db {
    /// A SQLite file (created with its schema if missing).
    Sqlite(PathBuf),
    /// A PostgreSQL connection URL (`postgres://USER[:PASSWORD]@HOST[:PORT]/DATABASE`); the
    /// database must exist, its schema is applied.
    Postgres(String),
}

impl FromStr for Db {
    type Err = String;

    /// `postgres://...` or `postgresql://...`: PostgreSQL; `sqlite:PATH`, `sqlite://PATH` or a
    /// plain path: a SQLite file.
    fn from_str(text: &str) -> Result<Self, String> {
        let text = text.trim();
        if text.is_empty() {
            return Err("the database is empty: give a file path or a postgres:// URL".into());
        }
        if text.starts_with("postgres://") || text.starts_with("postgresql://") {
            PgConnectOptions::from_str(text)
                .map_err(|e| format!("{}: not a PostgreSQL URL: {e}", redact(text)))?;
            return Ok(Db::Postgres(text.to_string()));
        }
        if let Some(rest) = text.strip_prefix("sqlite:") {
            let path = rest.strip_prefix("//").unwrap_or(rest);
            if path.is_empty() || path.contains('?') {
                return Err(format!(
                    "{text}: expected sqlite:PATH (a file; no query parameters)"
                ));
            }
            return Ok(Db::Sqlite(PathBuf::from(path)));
        }
        if let Some((scheme, _)) = text.split_once("://") {
            return Err(format!(
                "{scheme}://: unknown database kind; give a file path, sqlite:PATH or a postgres:// URL"
            ));
        }
        Ok(Db::Sqlite(PathBuf::from(text)))
    }
}

impl From<PathBuf> for Db {
    fn from(path: PathBuf) -> Self {
        Db::Sqlite(path)
    }
}

impl From<&Path> for Db {
    fn from(path: &Path) -> Self {
        Db::Sqlite(path.to_path_buf())
    }
}

impl std::fmt::Display for Db {
    /// The file's path, or the URL without its password.
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Db::Sqlite(path) => write!(f, "{}", path.display()),
            Db::Postgres(url) => write!(f, "{}", redact(url)),
        }
    }
}

/// A URL with the password of its user part replaced by `***`.
fn redact(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_string();
    };
    let authority_end = rest.find(['/', '?']).unwrap_or(rest.len());
    let (authority, tail) = rest.split_at(authority_end);
    match authority.rsplit_once('@') {
        Some((user, host)) => match user.split_once(':') {
            Some((name, _)) => format!("{scheme}://{name}:***@{host}{tail}"),
            None => url.to_string(),
        },
        None => url.to_string(),
    }
}

/// Connection-pool limits and timeouts.
#[derive(Debug, Clone, PartialEq)]
pub struct DbOptions {
    /// PostgreSQL: connections of the pool (a write in flight holds one from its mission's
    /// lock to its commit). SQLite: read-only connections beside the one writer.
    pub max_connections: Option<u32>,
    /// Longest a request waits for a connection (on PostgreSQL, also to open one while the
    /// server is away) before it answers 503. `None`: 30 s on SQLite, 5 s on PostgreSQL.
    pub acquire_timeout: Option<Duration>,
    /// PostgreSQL: longest a write waits for the lock of a mission another write (of any
    /// daemon) holds, before it answers 503.
    pub lock_timeout: Duration,
    /// PostgreSQL: longest a write may hold a mission's lock (its transaction open) while the
    /// engine computes; past it the server ends the transaction (nothing is stored) and frees
    /// the lock, even if the daemon holding it no longer answers.
    pub write_hold: Duration,
}

/// Default of [`DbOptions::max_connections`] on PostgreSQL.
pub const DEFAULT_PG_CONNECTIONS: u32 = 16;
/// Read-only connections beside the writer on SQLite (default of [`DbOptions::max_connections`]).
const READERS: u32 = 4;
/// Default of [`DbOptions::lock_timeout`].
pub const DEFAULT_LOCK_TIMEOUT: Duration = Duration::from_secs(60);

impl Default for DbOptions {
    fn default() -> Self {
        DbOptions {
            max_connections: None,
            acquire_timeout: None,
            lock_timeout: DEFAULT_LOCK_TIMEOUT,
            write_hold: Duration::from_secs(90),
        }
    }
}

/// The SQL engine behind a connection, for the few statements whose text differs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Dialect {
    Sqlite,
    Postgres,
}

impl Dialect {
    /// `now` as text: UTC, milliseconds (`2026-12-13T10:11:12.345Z`), the same within one
    /// statement.
    fn now(self) -> &'static str {
        match self {
            Dialect::Sqlite => "strftime('%Y-%m-%dT%H:%M:%fZ', 'now')",
            Dialect::Postgres => {
                "to_char(statement_timestamp() AT TIME ZONE 'UTC', 'YYYY-MM-DD\"T\"HH24:MI:SS.MS\"Z\"')"
            }
        }
    }
}

/// A connection of either engine, borrowed (see [`on!`]).
pub(crate) enum Conn<'c> {
    Sqlite(&'c mut SqliteConnection),
    Postgres(&'c mut PgConnection),
}

/// A transaction of either engine.
pub(crate) enum Tx {
    Sqlite(Transaction<'static, Sqlite>),
    Postgres(Transaction<'static, Postgres>),
}

impl Tx {
    fn conn(&mut self) -> Conn<'_> {
        match self {
            Tx::Sqlite(tx) => Conn::Sqlite(tx),
            Tx::Postgres(tx) => Conn::Postgres(tx),
        }
    }

    async fn commit(self) -> Result<(), StoreError> {
        match self {
            Tx::Sqlite(tx) => tx.commit().await?,
            Tx::Postgres(tx) => tx.commit().await?,
        }
        Ok(())
    }
}

/// A pooled connection of either engine.
pub(crate) enum Reader {
    Sqlite(PoolConnection<Sqlite>),
    Postgres(PoolConnection<Postgres>),
}

impl Reader {
    fn conn(&mut self) -> Conn<'_> {
        match self {
            Reader::Sqlite(c) => Conn::Sqlite(c),
            Reader::Postgres(c) => Conn::Postgres(c),
        }
    }
}

#[derive(Debug, Clone)]
enum Pools {
    /// One connection that writes (SQLite takes one writer at a time; writers queue for it in
    /// the pool, in order, rather than in SQLite's busy handler, whose back-off sleeps grow to
    /// 100 ms) and a pool of read-only connections (WAL lets them read beside the writer).
    Sqlite {
        pool: SqlitePool,
        writer: SqlitePool,
    },
    /// One pool; the server serialises writers per mission by the row lock.
    Postgres { pool: PgPool },
}

/// The service's database handle.
#[derive(Debug, Clone)]
pub struct Store {
    pools: Pools,
}

impl Store {
    /// Opens (creating if missing) the SQLite file at `path` and applies pending migrations.
    pub async fn open(path: &Path) -> Result<Self, StoreError> {
        Self::open_sqlite(path, &DbOptions::default()).await
    }

    /// Opens the database `db` with the pool limits `options`, applies its engine's pending
    /// migrations and converts missions of the previous storage format.
    pub async fn connect(db: &Db, options: &DbOptions) -> Result<Self, StoreError> {
        match db {
            Db::Sqlite(path) => Self::open_sqlite(path, options).await,
            Db::Postgres(url) => Self::open_postgres(url, options).await,
        }
    }

    async fn open_sqlite(path: &Path, limits: &DbOptions) -> Result<Self, StoreError> {
        let display = path.display().to_string();
        let options = SqliteConnectOptions::from_str("sqlite://")
            .map_err(|source| StoreError::Open {
                path: display.clone(),
                source,
            })?
            .filename(path)
            .create_if_missing(true)
            .journal_mode(SqliteJournalMode::Wal)
            .synchronous(SqliteSynchronous::Full)
            .busy_timeout(Duration::from_secs(5))
            .foreign_keys(true);
        let acquire = limits.acquire_timeout.unwrap_or(Duration::from_secs(30));
        let open = |options: SqliteConnectOptions, connections: u32| {
            let display = display.clone();
            async move {
                SqlitePoolOptions::new()
                    .max_connections(connections)
                    .acquire_timeout(acquire)
                    .connect_with(options)
                    .await
                    .map_err(|source| StoreError::Open {
                        path: display,
                        source,
                    })
            }
        };
        let writer = open(options.clone(), 1).await?;
        sqlx::migrate!("./migrations").run(&writer).await?;
        let readers = limits.max_connections.unwrap_or(READERS).max(1);
        let pool = open(options.create_if_missing(false).read_only(true), readers).await?;
        let store = Store {
            pools: Pools::Sqlite { pool, writer },
        };
        store.convert_legacy().await?;
        Ok(store)
    }

    async fn open_postgres(url: &str, limits: &DbOptions) -> Result<Self, StoreError> {
        let open_error = |source| StoreError::Open {
            path: redact(url),
            source,
        };
        let millis = |d: Duration| format!("{}ms", d.as_millis().max(1));
        let options = PgConnectOptions::from_str(url)
            .map_err(open_error)?
            .application_name("cocoa")
            .options([
                ("lock_timeout", millis(limits.lock_timeout)),
                (
                    "idle_in_transaction_session_timeout",
                    millis(limits.write_hold),
                ),
                ("timezone", "UTC".to_string()),
            ]);
        let pool = PgPoolOptions::new()
            .max_connections(
                limits
                    .max_connections
                    .unwrap_or(DEFAULT_PG_CONNECTIONS)
                    .max(2),
            )
            .acquire_timeout(limits.acquire_timeout.unwrap_or(Duration::from_secs(5)))
            .connect_with(options)
            .await
            .map_err(open_error)?;
        // Daemons starting together on a fresh database apply the schema once: sqlx's
        // PostgreSQL migrator takes an advisory lock around it.
        sqlx::migrate!("./migrations/postgres").run(&pool).await?;
        Ok(Store {
            pools: Pools::Postgres { pool },
        })
    }

    /// The engine of this database.
    pub(crate) fn dialect(&self) -> Dialect {
        match self.pools {
            Pools::Sqlite { .. } => Dialect::Sqlite,
            Pools::Postgres { .. } => Dialect::Postgres,
        }
    }

    /// Whether other processes may write this database (PostgreSQL): an engine held in memory
    /// must then be checked against the mission's revision before it is used.
    pub fn shared(&self) -> bool {
        self.dialect() == Dialect::Postgres
    }

    /// A connection for reads.
    async fn reader(&self) -> Result<Reader, StoreError> {
        Ok(match &self.pools {
            Pools::Sqlite { pool, .. } => Reader::Sqlite(pool.acquire().await?),
            Pools::Postgres { pool } => Reader::Postgres(pool.acquire().await?),
        })
    }

    /// A connection for a statement that writes on its own (on SQLite, the writer).
    async fn writer(&self) -> Result<Reader, StoreError> {
        Ok(match &self.pools {
            Pools::Sqlite { writer, .. } => Reader::Sqlite(writer.acquire().await?),
            Pools::Postgres { pool } => Reader::Postgres(pool.acquire().await?),
        })
    }

    /// A write transaction (on SQLite, on the writer connection).
    async fn write_tx(&self) -> Result<Tx, StoreError> {
        Ok(match &self.pools {
            Pools::Sqlite { writer, .. } => Tx::Sqlite(writer.begin().await?),
            Pools::Postgres { pool } => Tx::Postgres(pool.begin().await?),
        })
    }

    /// A read transaction that sees one state of the database throughout.
    async fn read_tx(&self) -> Result<Tx, StoreError> {
        Ok(match &self.pools {
            // A read transaction on a WAL file reads one snapshot.
            Pools::Sqlite { pool, .. } => Tx::Sqlite(pool.begin().await?),
            Pools::Postgres { pool } => Tx::Postgres(
                pool.begin_with("BEGIN ISOLATION LEVEL REPEATABLE READ, READ ONLY")
                    .await?,
            ),
        })
    }

    /// A cheap round trip to the database, for health checks.
    pub async fn ping(&self) -> Result<(), StoreError> {
        let mut reader = self.reader().await?;
        on!(reader.conn(), |c, d| {
            sqlx::query("SELECT 1").execute(&mut *c).await?;
        });
        Ok(())
    }

    /// The journal mode in force (expected `wal`; PostgreSQL has none and answers `none`).
    pub async fn journal_mode(&self) -> Result<String, StoreError> {
        match &self.pools {
            Pools::Sqlite { pool, .. } => {
                let mode: (String,) = sqlx::query_as("PRAGMA journal_mode")
                    .fetch_one(pool)
                    .await?;
                Ok(mode.0)
            }
            Pools::Postgres { .. } => Ok("none".into()),
        }
    }

    pub async fn close(&self) {
        match &self.pools {
            Pools::Sqlite { pool, writer } => {
                pool.close().await;
                writer.close().await;
            }
            Pools::Postgres { pool } => pool.close().await,
        }
    }
}

fn dynamic(sql: String) -> sqlx::AssertSqlSafe<String> {
    // Only ever built from constant column lists and fixed clauses; every value is bound as a
    // parameter.
    sqlx::AssertSqlSafe(sql)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test]
    async fn opens_a_fresh_file_in_wal_mode_and_migrates_idempotently() {
        let dir = std::env::temp_dir().join(format!("cocoa-store-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("fresh.db");
        let _ = std::fs::remove_file(&path);
        let store = Store::open(&path).await.unwrap();
        store.ping().await.unwrap();
        assert_eq!(store.journal_mode().await.unwrap(), "wal");
        store.close().await;
        // A second start on the same file finds the schema in place.
        let again = Store::open(&path).await.unwrap();
        again.ping().await.unwrap();
        again.close().await;
        std::fs::remove_dir_all(&dir).unwrap();
    }
}

//! Storage on SQLite through sqlx: pool set-up, migrations, every query, and the typed records
//! the rest of the service sees.
//!
//! The database file is the source of truth of the service. Connections use WAL, synchronous
//! FULL (a commit is on disk before the reply that acknowledges it), a busy timeout and foreign
//! keys; the schema in `migrations/` is applied at start-up, then missions written by the
//! previous storage format are converted (`legacy`). Only this module contains SQL, and it
//! decodes every JSON column once, into typed records (`records`): a corrupt row is a
//! [`StoreError::Corrupt`], never a panic.
//!
//! The record (trials, observations, team versions, demonstrations) is append-mostly; an engine
//! is stored as its small head plus the arms its write changed ([`EngineWrite`]), in the same
//! transaction as the record it goes with, so the two never disagree and the bytes written per
//! request do not grow with the mission.

use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

use sqlx::SqlitePool;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use thiserror::Error;

mod legacy;
mod missions;
mod records;
mod tokens;

pub use missions::{EngineWrite, NewMission, NewTrial, StoredEngine, TrialFilter};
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
}

/// The service's database handle: one connection that writes (SQLite takes one writer at a
/// time; writers queue for it in the pool, in order, rather than in SQLite's busy handler, whose
/// back-off sleeps grow to 100 ms) and a pool of read-only connections (WAL lets them read
/// beside the writer).
#[derive(Debug, Clone)]
pub struct Store {
    pool: SqlitePool,
    writer: SqlitePool,
}

/// Read-only connections beside the writer.
const READERS: u32 = 4;

impl Store {
    /// Opens (creating if missing) the SQLite file at `path` and applies pending migrations.
    pub async fn open(path: &Path) -> Result<Self, StoreError> {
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
        let open = |options: SqliteConnectOptions, connections: u32| {
            let display = display.clone();
            async move {
                SqlitePoolOptions::new()
                    .max_connections(connections)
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
        let pool = open(options.create_if_missing(false).read_only(true), READERS).await?;
        let store = Store { pool, writer };
        store.convert_legacy().await?;
        Ok(store)
    }

    /// A cheap round trip to the database, for health checks.
    pub async fn ping(&self) -> Result<(), StoreError> {
        sqlx::query("SELECT 1").execute(&self.pool).await?;
        Ok(())
    }

    /// The journal mode in force (expected `wal`).
    pub async fn journal_mode(&self) -> Result<String, StoreError> {
        let mode: (String,) = sqlx::query_as("PRAGMA journal_mode")
            .fetch_one(&self.pool)
            .await?;
        Ok(mode.0)
    }

    pub async fn close(&self) {
        self.pool.close().await;
        self.writer.close().await;
    }
}

/// `now` as SQLite writes it (UTC, milliseconds).
const NOW: &str = "strftime('%Y-%m-%dT%H:%M:%fZ', 'now')";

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

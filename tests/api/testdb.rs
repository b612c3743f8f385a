//! The database a test runs on: a fresh SQLite file in a temporary directory, or a fresh
//! PostgreSQL database on the server `COCOA_TEST_POSTGRES` names (a URL whose user may create
//! databases), dropped when the test is done.
//!
//! `COCOA_TEST_ENGINE=postgres` runs the API suite on PostgreSQL (every test that does not
//! check a SQLite file itself); without it the suite runs on SQLite. The replica tests need
//! PostgreSQL whatever the engine, and are skipped, saying so, only when no server is given.

use std::sync::atomic::{AtomicU64, Ordering};

use cocoa::store::Db;
use sqlx::Connection;
use tempfile::TempDir;

/// The server the PostgreSQL tests use, if one is given.
pub fn postgres_server() -> Option<String> {
    std::env::var("COCOA_TEST_POSTGRES")
        .ok()
        .filter(|url| !url.trim().is_empty())
}

/// Whether the API suite runs on PostgreSQL.
pub fn suite_on_postgres() -> bool {
    match std::env::var("COCOA_TEST_ENGINE").as_deref() {
        Ok("postgres") => {
            assert!(
                postgres_server().is_some(),
                "COCOA_TEST_ENGINE=postgres needs COCOA_TEST_POSTGRES=postgres://USER@HOST:PORT/DB"
            );
            true
        }
        Ok("sqlite") | Ok("") | Err(_) => false,
        Ok(other) => panic!("COCOA_TEST_ENGINE={other:?}: expected sqlite or postgres"),
    }
}

/// A test's database; removed when dropped.
pub struct TestDb {
    pub db: Db,
    _dir: Option<TempDir>,
    _postgres: Option<PgDatabase>,
}

impl TestDb {
    /// A fresh database of the suite's engine.
    pub async fn new() -> TestDb {
        if suite_on_postgres() {
            TestDb::postgres()
                .await
                .expect("COCOA_TEST_POSTGRES is set")
        } else {
            TestDb::sqlite()
        }
    }

    /// A fresh SQLite file.
    pub fn sqlite() -> TestDb {
        let dir = tempfile::tempdir().expect("temp dir");
        TestDb {
            db: Db::Sqlite(dir.path().join("cocoa.db")),
            _dir: Some(dir),
            _postgres: None,
        }
    }

    /// A fresh PostgreSQL database, if a server is given.
    pub async fn postgres() -> Option<TestDb> {
        let server = postgres_server()?;
        let database = PgDatabase::create(&server).await;
        Some(TestDb {
            db: Db::Postgres(database.url.clone()),
            _dir: None,
            _postgres: Some(database),
        })
    }
}

/// A database made on a PostgreSQL server for one test.
pub struct PgDatabase {
    pub url: String,
    server: String,
    name: String,
}

static MADE: AtomicU64 = AtomicU64::new(0);

impl PgDatabase {
    pub async fn create(server: &str) -> PgDatabase {
        let nanos = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .subsec_nanos();
        let name = format!(
            "cocoa_test_{}_{}_{nanos}",
            std::process::id(),
            MADE.fetch_add(1, Ordering::Relaxed)
        );
        let mut admin = sqlx::PgConnection::connect(server)
            .await
            .unwrap_or_else(|e| panic!("cannot connect to COCOA_TEST_POSTGRES: {e}"));
        sqlx::query(sqlx::AssertSqlSafe(format!("CREATE DATABASE \"{name}\"")))
            .execute(&mut admin)
            .await
            .expect("create a test database");
        admin.close().await.ok();
        PgDatabase {
            url: with_database(server, &name),
            server: server.to_string(),
            name,
        }
    }
}

impl Drop for PgDatabase {
    fn drop(&mut self) {
        let (server, name) = (self.server.clone(), self.name.clone());
        // Drop runs inside the test's runtime: drop the database from a runtime of its own.
        let dropped = std::thread::spawn(move || {
            let runtime = tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .unwrap();
            runtime.block_on(async move {
                let mut admin = sqlx::PgConnection::connect(&server).await?;
                sqlx::query(sqlx::AssertSqlSafe(format!(
                    "DROP DATABASE IF EXISTS \"{name}\" WITH (FORCE)"
                )))
                .execute(&mut admin)
                .await?;
                admin.close().await
            })
        })
        .join();
        if let Ok(Err(e)) = dropped {
            eprintln!("could not drop the test database {}: {e}", self.name);
        }
    }
}

/// `url` with its database replaced by `name`.
pub fn with_database(url: &str, name: &str) -> String {
    let (scheme, rest) = url.split_once("://").expect("a URL");
    let authority_end = rest.find(['/', '?']).unwrap_or(rest.len());
    let (authority, tail) = rest.split_at(authority_end);
    let query = tail.find('?').map_or("", |q| &tail[q..]);
    format!("{scheme}://{authority}/{name}{query}")
}

/// Every row a mission owns, as text (to check that a refused request changed nothing).
pub async fn mission_rows(db: &Db, id: i64) -> Vec<String> {
    match db {
        Db::Sqlite(path) => {
            let mut conn = sqlx::SqliteConnection::connect(&format!("sqlite://{}", path.display()))
                .await
                .expect("open the database file");
            let queries = [
                "SELECT json_array(name, strategy, horizon, max_pending, seed, spec, head, pending, revision, team_version, trials_completed, best_total, updated_at) FROM missions WHERE id = $1",
                "SELECT json_array(key, arm) FROM arms WHERE mission_id = $1 ORDER BY key",
                "SELECT json_array(version, team, first_trial, created_at) FROM teams WHERE mission_id = $1 ORDER BY version",
                "SELECT json_array(number, status, source, team_version, allocation, aggregate, prediction, target, reason, rewards, total, revision, created_at, completed_at) FROM trials WHERE mission_id = $1 ORDER BY number",
                "SELECT json_array(id, body, created_at) FROM demonstrations WHERE mission_id = $1 ORDER BY id",
            ];
            let mut out = Vec::new();
            for q in queries {
                let rows: Vec<(String,)> = sqlx::query_as(q)
                    .bind(id)
                    .fetch_all(&mut conn)
                    .await
                    .expect("snapshot query");
                out.extend(rows.into_iter().map(|r| r.0));
            }
            conn.close().await.ok();
            out
        }
        Db::Postgres(url) => {
            let mut conn = sqlx::PgConnection::connect(url)
                .await
                .expect("connect to the database");
            let queries = [
                "SELECT json_build_array(name, strategy, horizon, max_pending, seed, spec, head, pending, revision, team_version, trials_completed, best_total, updated_at)::text FROM missions WHERE id = $1",
                "SELECT json_build_array(key, arm)::text FROM arms WHERE mission_id = $1 ORDER BY key",
                "SELECT json_build_array(version, team, first_trial, created_at)::text FROM teams WHERE mission_id = $1 ORDER BY version",
                "SELECT json_build_array(number, status, source, team_version, allocation, aggregate, prediction, target, reason, rewards, total, revision, created_at, completed_at)::text FROM trials WHERE mission_id = $1 ORDER BY number",
                "SELECT json_build_array(id, body, created_at)::text FROM demonstrations WHERE mission_id = $1 ORDER BY id",
            ];
            let mut out = Vec::new();
            for q in queries {
                let rows: Vec<(String,)> = sqlx::query_as(q)
                    .bind(id)
                    .fetch_all(&mut conn)
                    .await
                    .expect("snapshot query");
                out.extend(rows.into_iter().map(|r| r.0));
            }
            conn.close().await.ok();
            out
        }
    }
}

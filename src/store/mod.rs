//! Storage on SQLite through sqlx: pool set-up, migrations and (later) every query.
//!
//! The database file is the source of truth of the service. Connections use WAL, synchronous
//! FULL (a commit is on disk before the reply that acknowledges it), a busy timeout and foreign
//! keys; the schema in `migrations/` is applied at start-up. Only this module contains SQL.
//! Every write that changes a mission is one transaction that also stores the engine state, so
//! the state and the record never disagree.

use std::path::Path;
use std::str::FromStr;
use std::time::Duration;

use sqlx::SqlitePool;
use sqlx::sqlite::{SqliteConnectOptions, SqliteJournalMode, SqlitePoolOptions, SqliteSynchronous};
use thiserror::Error;

mod tokens;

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
}

/// The service's database handle.
#[derive(Debug, Clone)]
pub struct Store {
    pool: SqlitePool,
}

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
        let pool = SqlitePoolOptions::new()
            .max_connections(4)
            .connect_with(options)
            .await
            .map_err(|source| StoreError::Open {
                path: display,
                source,
            })?;
        sqlx::migrate!("./migrations").run(&pool).await?;
        Ok(Store { pool })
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
    }
}

/// `now` as SQLite writes it (UTC, milliseconds).
const NOW: &str = "strftime('%Y-%m-%dT%H:%M:%fZ', 'now')";

/// A mission row without its engine state.
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct MissionRow {
    pub id: i64,
    pub name: String,
    pub strategy: String,
    pub horizon: i64,
    pub max_pending: i64,
    pub seed: String,
    pub spec: String,
    pub revision: i64,
    pub team_version: i64,
    pub trials_completed: i64,
    pub best_total: Option<f64>,
    pub created_at: String,
    pub updated_at: String,
}

/// A trial row.
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct TrialRow {
    pub mission_id: i64,
    pub number: i64,
    pub status: String,
    pub source: String,
    pub team_version: i64,
    pub allocation: String,
    pub aggregate: String,
    pub prediction: String,
    pub target: Option<String>,
    pub reason: String,
    pub rewards: Option<String>,
    pub total: Option<f64>,
    pub revision: i64,
    pub created_at: String,
    pub completed_at: Option<String>,
}

/// A team version row.
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct TeamRow {
    pub version: i64,
    pub team: String,
    pub first_trial: i64,
    pub created_at: String,
}

/// A new mission.
pub struct NewMission<'a> {
    pub name: &'a str,
    pub strategy: &'a str,
    pub horizon: i64,
    pub max_pending: i64,
    pub seed: u64,
    pub spec: &'a str,
    pub state: &'a str,
    pub team: &'a str,
}

/// A trial to insert.
pub struct NewTrial<'a> {
    pub status: &'a str,
    pub source: &'a str,
    pub team_version: i64,
    pub allocation: &'a str,
    pub aggregate: &'a str,
    pub prediction: &'a str,
    pub target: Option<&'a str>,
    pub reason: &'a str,
    /// Per-task rewards (with task names) when the trial is inserted completed.
    pub rewards: Option<(&'a str, &'a [(String, f64)])>,
}

/// Filters of a trial listing.
#[derive(Debug, Clone, Default)]
pub struct TrialFilter {
    pub status: Option<String>,
    /// Only trials numbered above this.
    pub after: Option<i64>,
    /// Only trials changed after this mission revision.
    pub since_revision: Option<i64>,
    pub limit: i64,
}

const MISSION_COLUMNS: &str = "id, name, strategy, horizon, max_pending, seed, spec, revision, team_version, trials_completed, best_total, created_at, updated_at";
const TRIAL_COLUMNS: &str = "mission_id, number, status, source, team_version, allocation, aggregate, prediction, target, reason, rewards, total, revision, created_at, completed_at";

fn dynamic(sql: String) -> sqlx::AssertSqlSafe<String> {
    // Only ever built from the constant column lists and fixed clauses above; every value is
    // bound as a parameter.
    sqlx::AssertSqlSafe(sql)
}

impl Store {
    /// Inserts a mission and its first team version; returns the new id.
    pub async fn insert_mission(&self, m: &NewMission<'_>) -> Result<i64, StoreError> {
        let mut tx = self.pool.begin().await?;
        let id: (i64,) = sqlx::query_as(dynamic(format!(
            "INSERT INTO missions (name, strategy, horizon, max_pending, seed, spec, state, revision, team_version, created_at, updated_at)
             VALUES ($1, $2, $3, $4, $5, $6, $7, 1, 0, {NOW}, {NOW}) RETURNING id"
        )))
        .bind(m.name)
        .bind(m.strategy)
        .bind(m.horizon)
        .bind(m.max_pending)
        .bind(m.seed.to_string())
        .bind(m.spec)
        .bind(m.state)
        .fetch_one(&mut *tx)
        .await?;
        sqlx::query(dynamic(format!(
            "INSERT INTO teams (mission_id, version, team, first_trial, created_at) VALUES ($1, 0, $2, 1, {NOW})"
        )))
        .bind(id.0)
        .bind(m.team)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(id.0)
    }

    pub async fn mission(&self, id: i64) -> Result<Option<MissionRow>, StoreError> {
        Ok(sqlx::query_as(dynamic(format!(
            "SELECT {MISSION_COLUMNS} FROM missions WHERE id = $1"
        )))
        .bind(id)
        .fetch_optional(&self.pool)
        .await?)
    }

    /// Missions with an id above `after`, in id order, at most `limit`; with `granted_to`,
    /// only those that token is limited to.
    pub async fn missions(
        &self,
        after: i64,
        limit: i64,
        granted_to: Option<i64>,
    ) -> Result<Vec<MissionRow>, StoreError> {
        Ok(match granted_to {
            None => {
                sqlx::query_as(dynamic(format!(
                    "SELECT {MISSION_COLUMNS} FROM missions WHERE id > $1 ORDER BY id LIMIT $2"
                )))
                .bind(after)
                .bind(limit)
                .fetch_all(&self.pool)
                .await?
            }
            Some(token) => {
                sqlx::query_as(dynamic(format!(
                    "SELECT {MISSION_COLUMNS} FROM missions WHERE id > $1 AND id IN \
                     (SELECT mission_id FROM token_missions WHERE token_id = $3) ORDER BY id LIMIT $2"
                )))
                .bind(after)
                .bind(limit)
                .bind(token)
                .fetch_all(&self.pool)
                .await?
            }
        })
    }

    /// Deletes a mission and everything it owns; false if there was none.
    pub async fn delete_mission(&self, id: i64) -> Result<bool, StoreError> {
        let done = sqlx::query("DELETE FROM missions WHERE id = $1")
            .bind(id)
            .execute(&self.pool)
            .await?;
        Ok(done.rows_affected() > 0)
    }

    /// The engine state and revision of a mission.
    pub async fn state(&self, id: i64) -> Result<Option<(String, i64)>, StoreError> {
        Ok(
            sqlx::query_as("SELECT state, revision FROM missions WHERE id = $1")
                .bind(id)
                .fetch_optional(&self.pool)
                .await?,
        )
    }

    pub async fn trial(&self, id: i64, number: i64) -> Result<Option<TrialRow>, StoreError> {
        Ok(sqlx::query_as(dynamic(format!(
            "SELECT {TRIAL_COLUMNS} FROM trials WHERE mission_id = $1 AND number = $2"
        )))
        .bind(id)
        .bind(number)
        .fetch_optional(&self.pool)
        .await?)
    }

    pub async fn trials(&self, id: i64, filter: &TrialFilter) -> Result<Vec<TrialRow>, StoreError> {
        Ok(sqlx::query_as(dynamic(format!(
            "SELECT {TRIAL_COLUMNS} FROM trials WHERE mission_id = $1
               AND ($2 IS NULL OR status = $2)
               AND ($3 IS NULL OR number > $3)
               AND ($4 IS NULL OR revision > $4)
             ORDER BY number LIMIT $5"
        )))
        .bind(id)
        .bind(filter.status.as_deref())
        .bind(filter.after)
        .bind(filter.since_revision)
        .bind(filter.limit)
        .fetch_all(&self.pool)
        .await?)
    }

    pub async fn teams(&self, id: i64) -> Result<Vec<TeamRow>, StoreError> {
        Ok(sqlx::query_as("SELECT version, team, first_trial, created_at FROM teams WHERE mission_id = $1 ORDER BY version")
            .bind(id)
            .fetch_all(&self.pool)
            .await?)
    }

    /// Inserts a trial (numbered next) and stores the engine state, in one transaction.
    pub async fn insert_trial(
        &self,
        id: i64,
        trial: &NewTrial<'_>,
        state: &str,
    ) -> Result<TrialRow, StoreError> {
        let mut tx = self.pool.begin().await?;
        let revision = bump(&mut tx, id, state).await?;
        let number: (i64,) =
            sqlx::query_as("SELECT COALESCE(MAX(number), 0) + 1 FROM trials WHERE mission_id = $1")
                .bind(id)
                .fetch_one(&mut *tx)
                .await?;
        let (rewards, total) = match trial.rewards {
            Some((json, per_task)) => (
                Some(json),
                Some(per_task.iter().map(|(_, r)| r).sum::<f64>()),
            ),
            None => (None, None),
        };
        let completed = if trial.rewards.is_some() { NOW } else { "NULL" };
        sqlx::query(dynamic(format!(
            "INSERT INTO trials (mission_id, number, status, source, team_version, allocation, aggregate, prediction, target, reason, rewards, total, revision, created_at, completed_at)
             VALUES ($1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, {NOW}, {completed})"
        )))
        .bind(id)
        .bind(number.0)
        .bind(trial.status)
        .bind(trial.source)
        .bind(trial.team_version)
        .bind(trial.allocation)
        .bind(trial.aggregate)
        .bind(trial.prediction)
        .bind(trial.target)
        .bind(trial.reason)
        .bind(rewards)
        .bind(total)
        .bind(revision)
        .execute(&mut *tx)
        .await?;
        if let Some((_, per_task)) = trial.rewards {
            record_observations(&mut tx, id, number.0, per_task).await?;
        }
        tx.commit().await?;
        Ok(self.trial(id, number.0).await?.expect("just inserted"))
    }

    /// Completes a pending trial with its rewards and stores the engine state.
    pub async fn complete_trial(
        &self,
        id: i64,
        number: i64,
        rewards_json: &str,
        per_task: &[(String, f64)],
        state: &str,
    ) -> Result<TrialRow, StoreError> {
        let mut tx = self.pool.begin().await?;
        let revision = bump(&mut tx, id, state).await?;
        let total: f64 = per_task.iter().map(|(_, r)| r).sum();
        sqlx::query(dynamic(format!(
            "UPDATE trials SET status = 'completed', rewards = $3, total = $4, revision = $5, completed_at = {NOW}
             WHERE mission_id = $1 AND number = $2 AND status = 'pending'"
        )))
        .bind(id)
        .bind(number)
        .bind(rewards_json)
        .bind(total)
        .bind(revision)
        .execute(&mut *tx)
        .await?;
        record_observations(&mut tx, id, number, per_task).await?;
        tx.commit().await?;
        Ok(self.trial(id, number).await?.expect("exists"))
    }

    /// Marks a pending trial abandoned (its robots are released).
    pub async fn abandon_trial(&self, id: i64, number: i64) -> Result<TrialRow, StoreError> {
        let mut tx = self.pool.begin().await?;
        let revision: (i64,) = sqlx::query_as(dynamic(format!(
            "UPDATE missions SET revision = revision + 1, updated_at = {NOW} WHERE id = $1 RETURNING revision"
        )))
        .bind(id)
        .fetch_one(&mut *tx)
        .await?;
        sqlx::query(dynamic(format!(
            "UPDATE trials SET status = 'abandoned', revision = $3, completed_at = {NOW}
             WHERE mission_id = $1 AND number = $2 AND status = 'pending'"
        )))
        .bind(id)
        .bind(number)
        .bind(revision.0)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(self.trial(id, number).await?.expect("exists"))
    }

    /// Records a new team version and the engine state rebuilt for it.
    pub async fn set_team(
        &self,
        id: i64,
        version: i64,
        team: &str,
        state: &str,
    ) -> Result<(), StoreError> {
        let mut tx = self.pool.begin().await?;
        bump(&mut tx, id, state).await?;
        let next: (i64,) =
            sqlx::query_as("SELECT COALESCE(MAX(number), 0) + 1 FROM trials WHERE mission_id = $1")
                .bind(id)
                .fetch_one(&mut *tx)
                .await?;
        sqlx::query(dynamic(format!(
            "INSERT INTO teams (mission_id, version, team, first_trial, created_at) VALUES ($1, $2, $3, $4, {NOW})"
        )))
        .bind(id)
        .bind(version)
        .bind(team)
        .bind(next.0)
        .execute(&mut *tx)
        .await?;
        sqlx::query("UPDATE missions SET team_version = $2 WHERE id = $1")
            .bind(id)
            .bind(version)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(())
    }
}

/// A stored demonstration.
#[derive(Debug, Clone, sqlx::FromRow)]
pub struct DemonstrationRow {
    pub id: i64,
    pub body: String,
    pub created_at: String,
}

impl Store {
    pub async fn demonstrations(&self, id: i64) -> Result<Vec<DemonstrationRow>, StoreError> {
        Ok(sqlx::query_as(
            "SELECT id, body, created_at FROM demonstrations WHERE mission_id = $1 ORDER BY id",
        )
        .bind(id)
        .fetch_all(&self.pool)
        .await?)
    }

    /// Inserts demonstrations (bodies already known to be new) and the engine state built on
    /// them, in one transaction.
    pub async fn insert_demonstrations(
        &self,
        id: i64,
        bodies: &[String],
        state: &str,
    ) -> Result<(), StoreError> {
        let mut tx = self.pool.begin().await?;
        bump(&mut tx, id, state).await?;
        for body in bodies {
            sqlx::query(dynamic(format!(
                "INSERT INTO demonstrations (mission_id, body, created_at) VALUES ($1, $2, {NOW})"
            )))
            .bind(id)
            .bind(body)
            .execute(&mut *tx)
            .await?;
        }
        tx.commit().await?;
        Ok(())
    }

    /// Deletes one demonstration (or all with `None`) and stores the rebuilt engine state.
    pub async fn delete_demonstrations(
        &self,
        id: i64,
        demo: Option<i64>,
        state: &str,
    ) -> Result<u64, StoreError> {
        let mut tx = self.pool.begin().await?;
        bump(&mut tx, id, state).await?;
        let done = sqlx::query(
            "DELETE FROM demonstrations WHERE mission_id = $1 AND ($2 IS NULL OR id = $2)",
        )
        .bind(id)
        .bind(demo)
        .execute(&mut *tx)
        .await?;
        tx.commit().await?;
        Ok(done.rows_affected())
    }
}

/// Stores the engine state and bumps the mission's revision; returns the new revision.
async fn bump(
    tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>,
    id: i64,
    state: &str,
) -> Result<i64, StoreError> {
    let revision: (i64,) = sqlx::query_as(dynamic(format!(
        "UPDATE missions SET state = $2, revision = revision + 1, updated_at = {NOW} WHERE id = $1 RETURNING revision"
    )))
    .bind(id)
    .bind(state)
    .fetch_one(&mut **tx)
    .await?;
    Ok(revision.0)
}

async fn record_observations(
    tx: &mut sqlx::Transaction<'_, sqlx::Sqlite>,
    id: i64,
    number: i64,
    per_task: &[(String, f64)],
) -> Result<(), StoreError> {
    for (task, (name, reward)) in per_task.iter().enumerate() {
        sqlx::query("INSERT INTO observations (mission_id, trial_number, task, task_name, reward) VALUES ($1, $2, $3, $4, $5)")
            .bind(id)
            .bind(number)
            .bind(task as i64)
            .bind(name)
            .bind(reward)
            .execute(&mut **tx)
            .await?;
    }
    let total: f64 = per_task.iter().map(|(_, r)| r).sum();
    sqlx::query(
        "UPDATE missions SET trials_completed = trials_completed + 1,
            best_total = CASE WHEN best_total IS NULL OR $2 > best_total THEN $2 ELSE best_total END
         WHERE id = $1",
    )
    .bind(id)
    .bind(total)
    .execute(&mut **tx)
    .await?;
    Ok(())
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

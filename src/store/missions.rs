//! Missions, their record (trials and observations, team versions, demonstrations) and their
//! engines' heads and arms. Every write that changes an engine stores its head and the arms
//! that changed in the transaction of the record it goes with ([`EngineWrite`]).

use sqlx::{Sqlite, Transaction};

use super::records::{
    DemonstrationRow, MISSION_COLUMNS, MissionRow, TRIAL_COLUMNS, TeamRow, TrialRow, allocation,
    decode,
};
use super::{
    DemonstrationRecord, MissionRecord, MissionSpec, NOW, Store, StoreError, TeamRecord,
    TrialRecord, dynamic,
};
use crate::domain::{Demonstration, Predicted, Team, TrialSource, TrialStatus};
use crate::mission::{EngineHead, EngineRecord};
use crate::strategy::{Arm, ArmChanges, Observation};

/// What one write stores of the engine: its new head and the arms that changed.
pub struct EngineWrite<'a> {
    pub head: &'a EngineHead,
    pub arms: &'a ArmChanges,
}

/// A new mission, with its first team and its engine.
pub struct NewMission<'a> {
    pub name: &'a str,
    pub spec: &'a MissionSpec,
    pub team: &'a Team,
    pub engine: EngineWrite<'a>,
}

/// A trial to insert (numbered next).
pub struct NewTrial<'a> {
    pub status: TrialStatus,
    pub source: TrialSource,
    pub team_version: u32,
    pub allocation: &'a [Vec<u32>],
    pub aggregate: &'a [Vec<f64>],
    pub prediction: &'a [Predicted],
    pub target: Option<&'a [Vec<f64>]>,
    pub reason: &'a str,
    /// Per-task rewards, when the trial is inserted completed.
    pub rewards: Option<&'a [f64]>,
}

/// Filters of a trial listing.
#[derive(Debug, Clone, Default)]
pub struct TrialFilter {
    pub status: Option<TrialStatus>,
    /// Only trials numbered above this.
    pub after: Option<i64>,
    /// Only trials changed after this mission revision.
    pub since_revision: Option<i64>,
    pub limit: i64,
}

/// An engine's record as stored, and the mission revision it is at.
#[derive(Debug, Clone)]
pub struct StoredEngine {
    pub record: EngineRecord,
    pub revision: i64,
}

/// A trial's rowid: `mission_id * 2^32 + number` (see the migration `engine_head`).
fn key(id: i64, number: i64) -> i64 {
    (id << 32) + number
}

/// The rowids of a mission's trials: `key(id, 1)..=key(id, 2^32 - 1)`.
fn keys(id: i64) -> (i64, i64) {
    (key(id, 1), key(id, u32::MAX as i64))
}

fn json<T: serde::Serialize>(value: &T) -> String {
    serde_json::to_string(value).expect("plain data serialises")
}

impl Store {
    /// Inserts a mission, its first team version and its engine; returns the new id.
    pub async fn insert_mission(&self, m: &NewMission<'_>) -> Result<i64, StoreError> {
        let mut tx = self.writer.begin().await?;
        let id: (i64,) = sqlx::query_as(dynamic(format!(
            "INSERT INTO missions (name, strategy, horizon, max_pending, seed, spec, head, revision, team_version, created_at, updated_at)
             VALUES ($1, $2, $3, $4, $5, $6, $7, 1, 0, {NOW}, {NOW}) RETURNING id"
        )))
        .bind(m.name)
        .bind(m.spec.strategy.name())
        .bind(m.spec.horizon as i64)
        .bind(i64::from(m.spec.max_pending))
        .bind(m.spec.seed.to_string())
        .bind(json(m.spec))
        .bind(json(m.engine.head))
        .fetch_one(&mut *tx)
        .await?;
        sqlx::query(dynamic(format!(
            "INSERT INTO teams (mission_id, version, team, first_trial, created_at) VALUES ($1, 0, $2, 1, {NOW})"
        )))
        .bind(id.0)
        .bind(json(m.team))
        .execute(&mut *tx)
        .await?;
        write_arms(&mut tx, id.0, m.engine.arms).await?;
        tx.commit().await?;
        Ok(id.0)
    }

    pub async fn mission(&self, id: i64) -> Result<Option<MissionRecord>, StoreError> {
        let row: Option<MissionRow> = sqlx::query_as(dynamic(format!(
            "SELECT {MISSION_COLUMNS} FROM missions WHERE id = $1"
        )))
        .bind(id)
        .fetch_optional(&self.pool)
        .await?;
        row.map(MissionRecord::try_from).transpose()
    }

    /// Missions with an id above `after`, in id order, at most `limit`; with `granted_to`,
    /// only those that token is limited to.
    pub async fn missions(
        &self,
        after: i64,
        limit: i64,
        granted_to: Option<i64>,
    ) -> Result<Vec<MissionRecord>, StoreError> {
        let rows: Vec<MissionRow> = match granted_to {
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
        };
        rows.into_iter().map(MissionRecord::try_from).collect()
    }

    /// Deletes a mission and everything it owns; false if there was none.
    pub async fn delete_mission(&self, id: i64) -> Result<bool, StoreError> {
        let mut tx = self.writer.begin().await?;
        let done = sqlx::query("DELETE FROM missions WHERE id = $1")
            .bind(id)
            .execute(&mut *tx)
            .await?;
        let (lo, hi) = keys(id);
        sqlx::query("DELETE FROM trials WHERE key BETWEEN $1 AND $2")
            .bind(lo)
            .bind(hi)
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(done.rows_affected() > 0)
    }

    /// Everything the engine of a mission is rebuilt from (see
    /// [`crate::mission::Mission::restore`]), read in one transaction.
    pub async fn engine(&self, id: i64) -> Result<Option<StoredEngine>, StoreError> {
        let mut tx = self.pool.begin().await?;
        let engine = self.engine_in(&mut tx, id).await?;
        tx.commit().await?;
        Ok(engine)
    }

    /// [`Store::engine`] on a connection (or transaction) of the caller's.
    pub(super) async fn engine_in(
        &self,
        tx: &mut sqlx::SqliteConnection,
        id: i64,
    ) -> Result<Option<StoredEngine>, StoreError> {
        let Some(mission) = sqlx::query_as::<_, MissionRow>(dynamic(format!(
            "SELECT {MISSION_COLUMNS} FROM missions WHERE id = $1"
        )))
        .bind(id)
        .fetch_optional(&mut *tx)
        .await?
        else {
            return Ok(None);
        };
        let mission = MissionRecord::try_from(mission)?;
        let head: (Option<String>,) = sqlx::query_as("SELECT head FROM missions WHERE id = $1")
            .bind(id)
            .fetch_one(&mut *tx)
            .await?;
        let Some(head) = head.0 else {
            return Err(StoreError::Unconverted(id));
        };
        let head: EngineHead = decode(|| format!("engine head of mission {id}"), &head)?;
        let team = latest_team(tx, id).await?;
        let history: Vec<(String, String, String, i64)> = sqlx::query_as(
            "SELECT allocation, aggregate, rewards, team_version FROM trials
             WHERE mission_id = $1 AND status = 'completed' ORDER BY revision",
        )
        .bind(id)
        .fetch_all(&mut *tx)
        .await?;
        let history = history
            .into_iter()
            .enumerate()
            .map(|(i, (rows, aggregate, rewards, version))| {
                let what = || format!("observation {i} of mission {id}");
                Ok(Observation {
                    allocation: allocation(what, decode(what, &rows)?)?,
                    aggregate: decode(what, &aggregate)?,
                    rewards: decode(what, &rewards)?,
                    team_version: u32::try_from(version)
                        .map_err(|e| StoreError::corrupt(what(), e))?,
                })
            })
            .collect::<Result<Vec<_>, StoreError>>()?;
        let demonstrations = demonstration_rows(tx, id)
            .await?
            .into_iter()
            .map(|d| {
                let record = d.record(id)?;
                Demonstration::from_spec(&record.spec, team.team.traits(), mission.spec.tasks.len())
                    .map_err(|e| {
                        StoreError::corrupt(
                            format!("demonstration {} of mission {id}", record.id),
                            e,
                        )
                    })
            })
            .collect::<Result<Vec<_>, StoreError>>()?;
        let arms: Vec<(i64, String)> =
            sqlx::query_as("SELECT key, arm FROM arms WHERE mission_id = $1 ORDER BY key")
                .bind(id)
                .fetch_all(&mut *tx)
                .await?;
        let arms = arms
            .into_iter()
            .map(|(key, arm)| {
                let arm: Arm = decode(|| format!("arm {key} of mission {id}"), &arm)?;
                Ok((key, arm))
            })
            .collect::<Result<Vec<_>, StoreError>>()?;
        Ok(Some(StoredEngine {
            record: EngineRecord {
                config: mission.spec.config(),
                team: team.team,
                team_version: mission.team_version,
                history,
                demonstrations,
                head,
                arms,
            },
            revision: mission.revision,
        }))
    }

    pub async fn trial(&self, id: i64, number: i64) -> Result<Option<TrialRecord>, StoreError> {
        if !(1..=i64::from(u32::MAX)).contains(&number) {
            return Ok(None);
        }
        let row: Option<TrialRow> = sqlx::query_as(dynamic(format!(
            "SELECT {TRIAL_COLUMNS} FROM trials WHERE key = $1"
        )))
        .bind(key(id, number))
        .fetch_optional(&self.pool)
        .await?;
        row.map(TrialRecord::try_from).transpose()
    }

    pub async fn trials(
        &self,
        id: i64,
        filter: &TrialFilter,
    ) -> Result<Vec<TrialRecord>, StoreError> {
        let (lo, hi) = keys(id);
        let after = filter
            .after
            .map(|n| key(id, n.clamp(0, i64::from(u32::MAX))));
        let rows: Vec<TrialRow> = sqlx::query_as(dynamic(format!(
            "SELECT {TRIAL_COLUMNS} FROM trials WHERE key BETWEEN $1 AND $6
               AND ($2 IS NULL OR status = $2)
               AND ($3 IS NULL OR key > $3)
               AND ($4 IS NULL OR revision > $4)
             ORDER BY key LIMIT $5"
        )))
        .bind(lo)
        .bind(filter.status.map(TrialStatus::as_str))
        .bind(after)
        .bind(filter.since_revision)
        .bind(filter.limit)
        .bind(hi)
        .fetch_all(&self.pool)
        .await?;
        rows.into_iter().map(TrialRecord::try_from).collect()
    }

    pub async fn teams(&self, id: i64) -> Result<Vec<TeamRecord>, StoreError> {
        let rows: Vec<TeamRow> = sqlx::query_as(
            "SELECT version, team, first_trial, created_at FROM teams WHERE mission_id = $1 ORDER BY version",
        )
        .bind(id)
        .fetch_all(&self.pool)
        .await?;
        rows.into_iter().map(|r| r.record(id)).collect()
    }

    /// Inserts a trial (numbered next) and stores the engine, in one transaction.
    pub async fn insert_trial(
        &self,
        id: i64,
        trial: &NewTrial<'_>,
        engine: &EngineWrite<'_>,
    ) -> Result<TrialRecord, StoreError> {
        let mut tx = self.writer.begin().await?;
        let revision = bump(&mut tx, id, Some(engine)).await?;
        let number = (next_number(&mut tx, id).await?,);
        let total = trial.rewards.map(|r| r.iter().sum::<f64>());
        let completed = if trial.rewards.is_some() { NOW } else { "NULL" };
        sqlx::query(dynamic(format!(
            "INSERT INTO trials (key, mission_id, number, status, source, team_version, allocation, aggregate, prediction, target, reason, rewards, total, revision, created_at, completed_at)
             VALUES ($14, $1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, {NOW}, {completed})"
        )))
        .bind(id)
        .bind(number.0)
        .bind(trial.status.as_str())
        .bind(trial.source.as_str())
        .bind(i64::from(trial.team_version))
        .bind(json(&trial.allocation))
        .bind(json(&trial.aggregate))
        .bind(json(&trial.prediction))
        .bind(trial.target.map(|t| json(&t)))
        .bind(trial.reason)
        .bind(trial.rewards.map(|r| json(&r)))
        .bind(total)
        .bind(revision)
        .bind(key(id, number.0))
        .execute(&mut *tx)
        .await?;
        match trial.rewards {
            Some(rewards) => record_completion(&mut tx, id, rewards).await?,
            None => {
                sqlx::query(
                    "UPDATE missions SET pending = json_insert(pending, '$[#]', $2) WHERE id = $1",
                )
                .bind(id)
                .bind(number.0)
                .execute(&mut *tx)
                .await?;
            }
        }
        let trial = trial_in(&mut tx, id, number.0).await?;
        tx.commit().await?;
        Ok(trial)
    }

    /// Completes a pending trial with its rewards and stores the engine.
    pub async fn complete_trial(
        &self,
        id: i64,
        number: i64,
        rewards: &[f64],
        engine: &EngineWrite<'_>,
    ) -> Result<TrialRecord, StoreError> {
        let mut tx = self.writer.begin().await?;
        let revision = bump(&mut tx, id, Some(engine)).await?;
        let total: f64 = rewards.iter().sum();
        sqlx::query(dynamic(format!(
            "UPDATE trials SET status = 'completed', rewards = $2, total = $3, revision = $4, completed_at = {NOW}
             WHERE key = $1 AND status = 'pending'"
        )))
        .bind(key(id, number))
        .bind(json(&rewards))
        .bind(total)
        .bind(revision)
        .execute(&mut *tx)
        .await?;
        record_completion(&mut tx, id, rewards).await?;
        release(&mut tx, id, number).await?;
        let trial = trial_in(&mut tx, id, number).await?;
        tx.commit().await?;
        Ok(trial)
    }

    /// Marks a pending trial abandoned (its robots are released; the engine is unchanged).
    pub async fn abandon_trial(&self, id: i64, number: i64) -> Result<TrialRecord, StoreError> {
        let mut tx = self.writer.begin().await?;
        let revision = bump(&mut tx, id, None).await?;
        sqlx::query(dynamic(format!(
            "UPDATE trials SET status = 'abandoned', revision = $2, completed_at = {NOW}
             WHERE key = $1 AND status = 'pending'"
        )))
        .bind(key(id, number))
        .bind(revision)
        .execute(&mut *tx)
        .await?;
        release(&mut tx, id, number).await?;
        let trial = trial_in(&mut tx, id, number).await?;
        tx.commit().await?;
        Ok(trial)
    }

    /// The pending trials of a mission, in number order (its row lists them).
    pub async fn pending(&self, id: i64) -> Result<Vec<TrialRecord>, StoreError> {
        let rows: Vec<TrialRow> = sqlx::query_as(dynamic(format!(
            "SELECT {TRIAL_COLUMNS} FROM trials WHERE key IN
               (SELECT $2 + value FROM json_each((SELECT pending FROM missions WHERE id = $1)))
             ORDER BY key"
        )))
        .bind(id)
        .bind(key(id, 0))
        .fetch_all(&self.pool)
        .await?;
        rows.into_iter().map(TrialRecord::try_from).collect()
    }

    /// Records a new team version and the engine rebuilt for it.
    pub async fn set_team(
        &self,
        id: i64,
        version: u32,
        team: &Team,
        engine: &EngineWrite<'_>,
    ) -> Result<(), StoreError> {
        let mut tx = self.writer.begin().await?;
        bump(&mut tx, id, Some(engine)).await?;
        let next = (next_number(&mut tx, id).await?,);
        sqlx::query(dynamic(format!(
            "INSERT INTO teams (mission_id, version, team, first_trial, created_at) VALUES ($1, $2, $3, $4, {NOW})"
        )))
        .bind(id)
        .bind(i64::from(version))
        .bind(json(team))
        .bind(next.0)
        .execute(&mut *tx)
        .await?;
        sqlx::query("UPDATE missions SET team_version = $2 WHERE id = $1")
            .bind(id)
            .bind(i64::from(version))
            .execute(&mut *tx)
            .await?;
        tx.commit().await?;
        Ok(())
    }

    pub async fn demonstrations(&self, id: i64) -> Result<Vec<DemonstrationRecord>, StoreError> {
        let mut conn = self.pool.acquire().await?;
        demonstration_rows(&mut conn, id)
            .await?
            .into_iter()
            .map(|d| d.record(id))
            .collect()
    }

    /// Inserts demonstrations (canonical bodies, already known to be new) and the engine
    /// built on them, in one transaction.
    pub async fn insert_demonstrations(
        &self,
        id: i64,
        bodies: &[String],
        engine: &EngineWrite<'_>,
    ) -> Result<(), StoreError> {
        let mut tx = self.writer.begin().await?;
        bump(&mut tx, id, Some(engine)).await?;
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

    /// Deletes one demonstration (or all with `None`) and stores the rebuilt engine.
    pub async fn delete_demonstrations(
        &self,
        id: i64,
        demo: Option<i64>,
        engine: &EngineWrite<'_>,
    ) -> Result<u64, StoreError> {
        let mut tx = self.writer.begin().await?;
        bump(&mut tx, id, Some(engine)).await?;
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

/// Bumps the mission's revision and stores the engine's head and changed arms, if the write
/// changed the engine; returns the new revision.
async fn bump(
    tx: &mut Transaction<'_, Sqlite>,
    id: i64,
    engine: Option<&EngineWrite<'_>>,
) -> Result<i64, StoreError> {
    let revision: (i64,) = match engine {
        Some(engine) => {
            let revision = sqlx::query_as(dynamic(format!(
                "UPDATE missions SET head = $2, revision = revision + 1, updated_at = {NOW} WHERE id = $1 RETURNING revision"
            )))
            .bind(id)
            .bind(json(engine.head))
            .fetch_one(&mut **tx)
            .await?;
            write_arms(tx, id, engine.arms).await?;
            revision
        }
        None => {
            sqlx::query_as(dynamic(format!(
                "UPDATE missions SET revision = revision + 1, updated_at = {NOW} WHERE id = $1 RETURNING revision"
            )))
            .bind(id)
            .fetch_one(&mut **tx)
            .await?
        }
    };
    Ok(revision.0)
}

pub(super) async fn write_arms(
    tx: &mut Transaction<'_, Sqlite>,
    id: i64,
    arms: &ArmChanges,
) -> Result<(), StoreError> {
    if arms.clear {
        sqlx::query("DELETE FROM arms WHERE mission_id = $1")
            .bind(id)
            .execute(&mut **tx)
            .await?;
    }
    for (key, arm) in &arms.upsert {
        sqlx::query(
            "INSERT INTO arms (mission_id, key, arm) VALUES ($1, $2, $3)
             ON CONFLICT (mission_id, key) DO UPDATE SET arm = excluded.arm",
        )
        .bind(id)
        .bind(key)
        .bind(json(arm))
        .execute(&mut **tx)
        .await?;
    }
    Ok(())
}

/// The number the next trial of mission `id` gets.
async fn next_number(tx: &mut Transaction<'_, Sqlite>, id: i64) -> Result<i64, StoreError> {
    let (lo, hi) = keys(id);
    let last: (Option<i64>,) =
        sqlx::query_as("SELECT MAX(key) FROM trials WHERE key BETWEEN $1 AND $2")
            .bind(lo)
            .bind(hi)
            .fetch_one(&mut **tx)
            .await?;
    Ok(last.0.map_or(1, |k| k - key(id, 0) + 1))
}

async fn trial_in(
    tx: &mut Transaction<'_, Sqlite>,
    id: i64,
    number: i64,
) -> Result<TrialRecord, StoreError> {
    let row: TrialRow = sqlx::query_as(dynamic(format!(
        "SELECT {TRIAL_COLUMNS} FROM trials WHERE key = $1"
    )))
    .bind(key(id, number))
    .fetch_one(&mut **tx)
    .await?;
    TrialRecord::try_from(row)
}

async fn latest_team(tx: &mut sqlx::SqliteConnection, id: i64) -> Result<TeamRecord, StoreError> {
    let row: TeamRow = sqlx::query_as(
        "SELECT version, team, first_trial, created_at FROM teams WHERE mission_id = $1 ORDER BY version DESC LIMIT 1",
    )
    .bind(id)
    .fetch_one(&mut *tx)
    .await?;
    row.record(id)
}

async fn demonstration_rows(
    conn: &mut sqlx::SqliteConnection,
    id: i64,
) -> Result<Vec<DemonstrationRow>, StoreError> {
    Ok(sqlx::query_as(
        "SELECT id, body, created_at FROM demonstrations WHERE mission_id = $1 ORDER BY id",
    )
    .bind(id)
    .fetch_all(&mut *conn)
    .await?)
}

/// Counts a completed trial in its mission's row.
async fn record_completion(
    tx: &mut Transaction<'_, Sqlite>,
    id: i64,
    rewards: &[f64],
) -> Result<(), StoreError> {
    let total: f64 = rewards.iter().sum();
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

/// Takes a trial off its mission's pending list.
async fn release(tx: &mut Transaction<'_, Sqlite>, id: i64, number: i64) -> Result<(), StoreError> {
    sqlx::query(
        "UPDATE missions SET pending = (SELECT json_group_array(value) FROM json_each(missions.pending) WHERE value != $2)
         WHERE id = $1",
    )
    .bind(id)
    .bind(number)
    .execute(&mut **tx)
    .await?;
    Ok(())
}

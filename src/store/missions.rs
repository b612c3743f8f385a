//! Missions, their record (trials and observations, team versions, demonstrations) and their
//! engines' heads and arms. Every write that changes an engine stores its head and the arms
//! that changed in the transaction of the record it goes with ([`EngineWrite`]); every write to
//! an existing mission goes through a [`MissionWrite`], which on PostgreSQL holds the mission's
//! row lock from the read of its record to the commit.

use sqlx::{Postgres, Transaction};

use super::records::{
    DemonstrationRow, MISSION_COLUMNS, MissionRow, TRIAL_COLUMNS, TeamRow, TrialRow, allocation,
    decode,
};
use super::{
    Conn, DemonstrationRecord, Dialect, MissionRecord, MissionSpec, Pools, Reader, Store,
    StoreError, TeamRecord, TrialRecord, Tx, dynamic,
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
    /// The mission's rules the allocation breaks (an external trial's).
    pub violations: &'a [String],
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

impl Conn<'_> {
    /// The same connection, borrowed again (for one more helper call).
    pub(super) fn re(&mut self) -> Conn<'_> {
        match self {
            Conn::Sqlite(c) => Conn::Sqlite(c),
            Conn::Postgres(c) => Conn::Postgres(c),
        }
    }
}

/// An open write to one existing mission: its record as read for the write and, on
/// PostgreSQL, the transaction that holds the mission's row lock since that read, so that no
/// other write (of this daemon or another) changes the mission before this one commits or is
/// dropped (then rolled back: nothing is stored). On SQLite the daemon's own per-mission lock
/// serialises writes (one process owns the file), and each write opens its transaction on the
/// writer connection when it stores.
///
/// Reads made through it see the mission as the write found it; one of the writing methods
/// (which consume it) stores and commits.
pub struct MissionWrite {
    store: Store,
    mission: MissionRecord,
    locked: Option<Transaction<'static, Postgres>>,
}

/// Where a read under a [`MissionWrite`] runs.
enum Via<'a> {
    Locked(&'a mut sqlx::PgConnection),
    Pool(Reader),
}

impl Via<'_> {
    fn conn(&mut self) -> Conn<'_> {
        match self {
            Via::Locked(c) => Conn::Postgres(c),
            Via::Pool(reader) => reader.conn(),
        }
    }
}

impl MissionWrite {
    /// The mission as the write found it (under the lock).
    pub fn mission(&self) -> &MissionRecord {
        &self.mission
    }

    fn id(&self) -> i64 {
        self.mission.id
    }

    async fn via(&mut self) -> Result<Via<'_>, StoreError> {
        Ok(match &mut self.locked {
            Some(tx) => Via::Locked(tx),
            None => Via::Pool(self.store.reader().await?),
        })
    }

    /// The transaction the write stores in.
    async fn into_tx(self) -> Result<Tx, StoreError> {
        match self.locked {
            Some(tx) => Ok(Tx::Postgres(tx)),
            None => self.store.write_tx().await,
        }
    }

    /// The mission's pending trials, in number order.
    pub async fn pending(&mut self) -> Result<Vec<TrialRecord>, StoreError> {
        let id = self.id();
        let mut via = self.via().await?;
        pending_in(via.conn(), id).await
    }

    pub async fn trial(&mut self, number: i64) -> Result<Option<TrialRecord>, StoreError> {
        let id = self.id();
        let mut via = self.via().await?;
        trial_in(via.conn(), id, number).await
    }

    pub async fn demonstrations(&mut self) -> Result<Vec<DemonstrationRecord>, StoreError> {
        let id = self.id();
        let mut via = self.via().await?;
        demonstration_rows(via.conn(), id)
            .await?
            .into_iter()
            .map(|d| d.record(id))
            .collect()
    }

    /// Everything the mission's engine is rebuilt from, as the write found it.
    pub async fn engine(&mut self) -> Result<StoredEngine, StoreError> {
        let id = self.id();
        let engine = match &mut self.locked {
            Some(tx) => engine_in(Conn::Postgres(tx), id).await?,
            None => self.store.engine(id).await?,
        };
        engine.ok_or_else(|| StoreError::corrupt(format!("mission {id}"), Gone))
    }

    /// Inserts a trial (numbered next) and stores the engine, in one transaction.
    pub async fn insert_trial(
        self,
        trial: &NewTrial<'_>,
        engine: &EngineWrite<'_>,
    ) -> Result<TrialRecord, StoreError> {
        let id = self.id();
        let mut tx = self.into_tx().await?;
        let number = next_number(tx.conn(), id).await?;
        let total = trial.rewards.map(|r| r.iter().sum::<f64>());
        let effect = match total {
            Some(total) => RowEffect::Complete {
                total,
                release: None,
            },
            None => RowEffect::Hold(number),
        };
        let revision = bump_with(tx.conn(), id, Some(engine), effect).await?;
        let row: TrialRow = on!(tx.conn(), |c, d| {
            let now = d.now();
            let completed = if trial.rewards.is_some() { now } else { "NULL" };
            sqlx::query_as(dynamic(format!(
                "INSERT INTO trials (key, mission_id, number, status, source, team_version, allocation, aggregate, prediction, target, reason, rewards, total, revision, violations, created_at, completed_at)
                 VALUES ($14, $1, $2, $3, $4, $5, $6, $7, $8, $9, $10, $11, $12, $13, $15, {now}, {completed})
                 RETURNING {TRIAL_COLUMNS}"
            )))
            .bind(id)
            .bind(number)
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
            .bind(key(id, number))
            .bind((!trial.violations.is_empty()).then(|| json(&trial.violations)))
            .fetch_one(&mut *c)
            .await?
        });
        let trial = TrialRecord::try_from(row)?;
        tx.commit().await?;
        Ok(trial)
    }

    /// Completes a pending trial with its rewards and stores the engine.
    pub async fn complete_trial(
        self,
        number: i64,
        rewards: &[f64],
        engine: &EngineWrite<'_>,
    ) -> Result<TrialRecord, StoreError> {
        let id = self.id();
        let mut tx = self.into_tx().await?;
        let total: f64 = rewards.iter().sum();
        let effect = RowEffect::Complete {
            total,
            release: Some(number),
        };
        let revision = bump_with(tx.conn(), id, Some(engine), effect).await?;
        let row: Option<TrialRow> = on!(tx.conn(), |c, d| {
            sqlx::query_as(dynamic(format!(
                "UPDATE trials SET status = 'completed', rewards = $2, total = $3, revision = $4, completed_at = {}
                 WHERE key = $1 AND status = 'pending' RETURNING {TRIAL_COLUMNS}",
                d.now()
            )))
            .bind(key(id, number))
            .bind(json(&rewards))
            .bind(total)
            .bind(revision)
            .fetch_optional(&mut *c)
            .await?
        });
        let trial = pending_changed(row, id, number)?;
        tx.commit().await?;
        Ok(trial)
    }

    /// Marks a pending trial abandoned (its robots are released; the engine is unchanged).
    pub async fn abandon_trial(self, number: i64) -> Result<TrialRecord, StoreError> {
        let id = self.id();
        let mut tx = self.into_tx().await?;
        let revision = bump_with(tx.conn(), id, None, RowEffect::Release(number)).await?;
        let row: Option<TrialRow> = on!(tx.conn(), |c, d| {
            sqlx::query_as(dynamic(format!(
                "UPDATE trials SET status = 'abandoned', revision = $2, completed_at = {}
                 WHERE key = $1 AND status = 'pending' RETURNING {TRIAL_COLUMNS}",
                d.now()
            )))
            .bind(key(id, number))
            .bind(revision)
            .fetch_optional(&mut *c)
            .await?
        });
        let trial = pending_changed(row, id, number)?;
        tx.commit().await?;
        Ok(trial)
    }

    /// Records a new team version and the engine rebuilt for it, with the mission's spec when
    /// it changed too (new rules); returns the new revision.
    pub async fn set_team(
        self,
        version: u32,
        team: &Team,
        spec: Option<&MissionSpec>,
        engine: &EngineWrite<'_>,
    ) -> Result<i64, StoreError> {
        let id = self.id();
        let mut tx = self.into_tx().await?;
        let revision = bump(tx.conn(), id, Some(engine)).await?;
        let next = next_number(tx.conn(), id).await?;
        on!(tx.conn(), |c, d| {
            sqlx::query(dynamic(format!(
                "INSERT INTO teams (mission_id, version, team, first_trial, created_at) VALUES ($1, $2, $3, $4, {})",
                d.now()
            )))
            .bind(id)
            .bind(i64::from(version))
            .bind(json(team))
            .bind(next)
            .execute(&mut *c)
            .await?;
            sqlx::query(
                "UPDATE missions SET team_version = $2, spec = COALESCE($3, spec) WHERE id = $1",
            )
            .bind(id)
            .bind(i64::from(version))
            .bind(spec.map(json))
            .execute(&mut *c)
            .await?;
        });
        tx.commit().await?;
        Ok(revision)
    }

    /// Inserts demonstrations (canonical bodies, already known to be new) and the engine
    /// built on them, in one transaction; returns the new revision.
    pub async fn insert_demonstrations(
        self,
        bodies: &[String],
        engine: &EngineWrite<'_>,
    ) -> Result<i64, StoreError> {
        let id = self.id();
        let mut tx = self.into_tx().await?;
        let revision = bump(tx.conn(), id, Some(engine)).await?;
        on!(tx.conn(), |c, d| {
            for body in bodies {
                sqlx::query(dynamic(format!(
                    "INSERT INTO demonstrations (mission_id, body, created_at) VALUES ($1, $2, {})",
                    d.now()
                )))
                .bind(id)
                .bind(body)
                .execute(&mut *c)
                .await?;
            }
        });
        tx.commit().await?;
        Ok(revision)
    }

    /// Deletes one demonstration (or all with `None`) and stores the rebuilt engine; returns
    /// how many were deleted and the new revision.
    pub async fn delete_demonstrations(
        self,
        demo: Option<i64>,
        engine: &EngineWrite<'_>,
    ) -> Result<(u64, i64), StoreError> {
        let id = self.id();
        let mut tx = self.into_tx().await?;
        let revision = bump(tx.conn(), id, Some(engine)).await?;
        let deleted = on!(tx.conn(), |c, d| {
            sqlx::query(
                "DELETE FROM demonstrations WHERE mission_id = $1 AND ($2 IS NULL OR id = $2)",
            )
            .bind(id)
            .bind(demo)
            .execute(&mut *c)
            .await?
            .rows_affected()
        });
        tx.commit().await?;
        Ok((deleted, revision))
    }

    /// Deletes the mission and everything it owns; false if it was gone already.
    pub async fn delete_mission(self) -> Result<bool, StoreError> {
        let id = self.id();
        let mut tx = self.into_tx().await?;
        let (lo, hi) = keys(id);
        let done = on!(tx.conn(), |c, d| {
            let done = sqlx::query("DELETE FROM missions WHERE id = $1")
                .bind(id)
                .execute(&mut *c)
                .await?;
            sqlx::query("DELETE FROM trials WHERE key BETWEEN $1 AND $2")
                .bind(lo)
                .bind(hi)
                .execute(&mut *c)
                .await?;
            done.rows_affected()
        });
        tx.commit().await?;
        Ok(done > 0)
    }
}

#[derive(Debug, thiserror::Error)]
#[error("a row written in this transaction is missing")]
struct Gone;

impl Store {
    /// Inserts a mission, its first team version and its engine; returns the new id.
    pub async fn insert_mission(&self, m: &NewMission<'_>) -> Result<i64, StoreError> {
        let mut tx = self.write_tx().await?;
        let id = on!(tx.conn(), |c, d| {
            let now = d.now();
            let id: (i64,) = sqlx::query_as(dynamic(format!(
                "INSERT INTO missions (name, strategy, horizon, max_pending, seed, spec, head, revision, team_version, created_at, updated_at)
                 VALUES ($1, $2, $3, $4, $5, $6, $7, 1, 0, {now}, {now}) RETURNING id"
            )))
            .bind(m.name)
            .bind(m.spec.strategy.name())
            .bind(m.spec.horizon as i64)
            .bind(i64::from(m.spec.max_pending))
            .bind(m.spec.seed.to_string())
            .bind(json(m.spec))
            .bind(json(m.engine.head))
            .fetch_one(&mut *c)
            .await?;
            sqlx::query(dynamic(format!(
                "INSERT INTO teams (mission_id, version, team, first_trial, created_at) VALUES ($1, 0, $2, 1, {now})"
            )))
            .bind(id.0)
            .bind(json(m.team))
            .execute(&mut *c)
            .await?;
            id.0
        });
        write_arms(tx.conn(), id, m.engine.arms).await?;
        tx.commit().await?;
        Ok(id)
    }

    /// Opens a write to mission `id` (see [`MissionWrite`]); `None` if there is no such mission.
    /// On PostgreSQL this waits (at most the lock timeout) for a write in flight to the mission.
    pub async fn lock_mission(&self, id: i64) -> Result<Option<MissionWrite>, StoreError> {
        let (mission, locked) = match &self.pools {
            Pools::Sqlite { .. } => (self.mission(id).await?, None),
            Pools::Postgres { pool } => {
                let mut tx = pool.begin().await?;
                let mission = mission_row(Conn::Postgres(&mut tx), id, " FOR UPDATE").await?;
                (mission, Some(tx))
            }
        };
        Ok(mission.map(|mission| MissionWrite {
            store: self.clone(),
            mission,
            locked,
        }))
    }

    pub async fn mission(&self, id: i64) -> Result<Option<MissionRecord>, StoreError> {
        let mut reader = self.reader().await?;
        mission_in(reader.conn(), id).await
    }

    /// The revision a mission is at (`None` if there is no such mission): what an engine held
    /// in memory is checked against.
    pub async fn revision(&self, id: i64) -> Result<Option<i64>, StoreError> {
        let mut reader = self.reader().await?;
        let row: Option<(i64,)> = on!(reader.conn(), |c, d| {
            sqlx::query_as("SELECT revision FROM missions WHERE id = $1")
                .bind(id)
                .fetch_optional(&mut *c)
                .await?
        });
        Ok(row.map(|r| r.0))
    }

    /// Missions with an id above `after`, in id order, at most `limit`; with `granted_to`,
    /// only those that token is limited to.
    pub async fn missions(
        &self,
        after: i64,
        limit: i64,
        granted_to: Option<i64>,
    ) -> Result<Vec<MissionRecord>, StoreError> {
        let mut reader = self.reader().await?;
        let rows: Vec<MissionRow> = on!(reader.conn(), |c, d| match granted_to {
            None => {
                sqlx::query_as(dynamic(format!(
                    "SELECT {MISSION_COLUMNS} FROM missions WHERE id > $1 ORDER BY id LIMIT $2"
                )))
                .bind(after)
                .bind(limit)
                .fetch_all(&mut *c)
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
                .fetch_all(&mut *c)
                .await?
            }
        });
        rows.into_iter().map(MissionRecord::try_from).collect()
    }

    /// Everything the engine of a mission is rebuilt from (see
    /// [`crate::mission::Mission::restore`]), read in one transaction (one state of the
    /// database).
    pub async fn engine(&self, id: i64) -> Result<Option<StoredEngine>, StoreError> {
        let mut tx = self.read_tx().await?;
        let engine = engine_in(tx.conn(), id).await?;
        tx.commit().await?;
        Ok(engine)
    }

    pub async fn trial(&self, id: i64, number: i64) -> Result<Option<TrialRecord>, StoreError> {
        let mut reader = self.reader().await?;
        trial_in(reader.conn(), id, number).await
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
        let mut reader = self.reader().await?;
        let rows: Vec<TrialRow> = on!(reader.conn(), |c, d| {
            sqlx::query_as(dynamic(format!(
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
            .fetch_all(&mut *c)
            .await?
        });
        rows.into_iter().map(TrialRecord::try_from).collect()
    }

    pub async fn teams(&self, id: i64) -> Result<Vec<TeamRecord>, StoreError> {
        let mut reader = self.reader().await?;
        let rows: Vec<TeamRow> = on!(reader.conn(), |c, d| {
            sqlx::query_as(
                "SELECT version, team, first_trial, created_at FROM teams WHERE mission_id = $1 ORDER BY version",
            )
            .bind(id)
            .fetch_all(&mut *c)
            .await?
        });
        rows.into_iter().map(|r| r.record(id)).collect()
    }

    pub async fn demonstrations(&self, id: i64) -> Result<Vec<DemonstrationRecord>, StoreError> {
        let mut reader = self.reader().await?;
        demonstration_rows(reader.conn(), id)
            .await?
            .into_iter()
            .map(|d| d.record(id))
            .collect()
    }
}

async fn mission_in(conn: Conn<'_>, id: i64) -> Result<Option<MissionRecord>, StoreError> {
    mission_row(conn, id, "").await
}

/// A mission's record, read with `suffix` after the query (`" FOR UPDATE"` to lock its row).
async fn mission_row(
    conn: Conn<'_>,
    id: i64,
    suffix: &'static str,
) -> Result<Option<MissionRecord>, StoreError> {
    let row: Option<MissionRow> = on!(conn, |c, d| {
        sqlx::query_as(dynamic(format!(
            "SELECT {MISSION_COLUMNS} FROM missions WHERE id = $1{suffix}"
        )))
        .bind(id)
        .fetch_optional(&mut *c)
        .await?
    });
    row.map(MissionRecord::try_from).transpose()
}

/// [`Store::engine`] on a connection (or transaction) of the caller's.
pub(super) async fn engine_in(
    mut conn: Conn<'_>,
    id: i64,
) -> Result<Option<StoredEngine>, StoreError> {
    let Some(mission) = mission_in(conn.re(), id).await? else {
        return Ok(None);
    };
    let head: (Option<String>,) = on!(conn.re(), |c, d| {
        sqlx::query_as("SELECT head FROM missions WHERE id = $1")
            .bind(id)
            .fetch_one(&mut *c)
            .await?
    });
    let Some(head) = head.0 else {
        return Err(StoreError::Unconverted(id));
    };
    let head: EngineHead = decode(|| format!("engine head of mission {id}"), &head)?;
    let team = latest_team(conn.re(), id).await?;
    let history: Vec<(String, String, String, i64)> = on!(conn.re(), |c, d| {
        sqlx::query_as(
            "SELECT allocation, aggregate, rewards, team_version FROM trials
             WHERE mission_id = $1 AND status = 'completed' ORDER BY revision",
        )
        .bind(id)
        .fetch_all(&mut *c)
        .await?
    });
    let history = history
        .into_iter()
        .enumerate()
        .map(|(i, (rows, aggregate, rewards, version))| {
            let what = || format!("observation {i} of mission {id}");
            Ok(Observation {
                allocation: allocation(what, decode(what, &rows)?)?,
                aggregate: decode(what, &aggregate)?,
                rewards: decode(what, &rewards)?,
                team_version: u32::try_from(version).map_err(|e| StoreError::corrupt(what(), e))?,
            })
        })
        .collect::<Result<Vec<_>, StoreError>>()?;
    let demonstrations = demonstration_rows(conn.re(), id)
        .await?
        .into_iter()
        .map(|d| {
            let record = d.record(id)?;
            Demonstration::from_spec(&record.spec, team.team.traits(), mission.spec.tasks.len())
                .map_err(|e| {
                    StoreError::corrupt(format!("demonstration {} of mission {id}", record.id), e)
                })
        })
        .collect::<Result<Vec<_>, StoreError>>()?;
    let arms: Vec<(i64, String)> = on!(conn.re(), |c, d| {
        sqlx::query_as("SELECT key, arm FROM arms WHERE mission_id = $1 ORDER BY key")
            .bind(id)
            .fetch_all(&mut *c)
            .await?
    });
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

async fn trial_in(conn: Conn<'_>, id: i64, number: i64) -> Result<Option<TrialRecord>, StoreError> {
    if !(1..=i64::from(u32::MAX)).contains(&number) {
        return Ok(None);
    }
    let row: Option<TrialRow> = on!(conn, |c, d| {
        sqlx::query_as(dynamic(format!(
            "SELECT {TRIAL_COLUMNS} FROM trials WHERE key = $1"
        )))
        .bind(key(id, number))
        .fetch_optional(&mut *c)
        .await?
    });
    row.map(TrialRecord::try_from).transpose()
}

/// The row a write to a pending trial returned; none means the trial was not pending, which
/// the write's caller checked under the mission's locks.
fn pending_changed(row: Option<TrialRow>, id: i64, number: i64) -> Result<TrialRecord, StoreError> {
    row.map(TrialRecord::try_from)
        .transpose()?
        .ok_or_else(|| StoreError::corrupt(format!("pending trial {number} of mission {id}"), Gone))
}

async fn pending_in(conn: Conn<'_>, id: i64) -> Result<Vec<TrialRecord>, StoreError> {
    let rows: Vec<TrialRow> = on!(conn, |c, d| {
        let numbers = match d {
            Dialect::Sqlite => {
                "SELECT $2 + value FROM json_each((SELECT pending FROM missions WHERE id = $1))"
            }
            Dialect::Postgres => {
                "SELECT $2 + n FROM unnest((SELECT pending FROM missions WHERE id = $1)) AS n"
            }
        };
        sqlx::query_as(dynamic(format!(
            "SELECT {TRIAL_COLUMNS} FROM trials WHERE key IN ({numbers}) ORDER BY key"
        )))
        .bind(id)
        .bind(key(id, 0))
        .fetch_all(&mut *c)
        .await?
    });
    rows.into_iter().map(TrialRecord::try_from).collect()
}

/// Bumps the mission's revision and stores the engine's head and changed arms, if the write
/// changed the engine; returns the new revision.
async fn bump(
    conn: Conn<'_>,
    id: i64,
    engine: Option<&EngineWrite<'_>>,
) -> Result<i64, StoreError> {
    bump_with(conn, id, engine, RowEffect::None).await
}

/// What a trial write does to its mission's row beside the revision (and the head): the
/// pending list and the completed count, in the same `UPDATE`.
#[derive(Debug, Clone, Copy)]
enum RowEffect {
    None,
    /// A new pending trial.
    Hold(i64),
    /// A trial completed with this total; `release`: it was pending.
    Complete {
        total: f64,
        release: Option<i64>,
    },
    /// A pending trial abandoned.
    Release(i64),
}

/// Moves the mission's revision on (storing the engine's head and arm changes when given) and
/// applies `effect` to its row, in one statement; returns the new revision.
async fn bump_with(
    mut conn: Conn<'_>,
    id: i64,
    engine: Option<&EngineWrite<'_>>,
    effect: RowEffect,
) -> Result<i64, StoreError> {
    let revision: (i64,) = on!(conn.re(), |c, d| {
        let mut sets = vec![format!("revision = revision + 1, updated_at = {}", d.now())];
        // $1 is the mission id; the others are numbered as they are bound below.
        let mut n = 1;
        let mut next = || {
            n += 1;
            n
        };
        if engine.is_some() {
            sets.push(format!("head = ${}", next()));
        }
        let pending = |k: usize, hold: bool| match (d, hold) {
            (Dialect::Sqlite, true) => format!("pending = json_insert(pending, '$[#]', ${k})"),
            (Dialect::Postgres, true) => format!("pending = array_append(pending, ${k})"),
            (Dialect::Sqlite, false) => format!(
                "pending = (SELECT json_group_array(value) FROM json_each(missions.pending) WHERE value != ${k})"
            ),
            (Dialect::Postgres, false) => format!("pending = array_remove(pending, ${k})"),
        };
        match effect {
            RowEffect::None => {}
            RowEffect::Hold(_) => sets.push(pending(next(), true)),
            RowEffect::Release(_) => sets.push(pending(next(), false)),
            RowEffect::Complete { release, .. } => {
                let k = next();
                sets.push(format!(
                    "trials_completed = trials_completed + 1, best_total = CASE WHEN best_total IS NULL OR ${k} > best_total THEN ${k} ELSE best_total END"
                ));
                if release.is_some() {
                    sets.push(pending(next(), false));
                }
            }
        }
        let mut query = sqlx::query_as(dynamic(format!(
            "UPDATE missions SET {} WHERE id = $1 RETURNING revision",
            sets.join(", ")
        )))
        .bind(id);
        if let Some(engine) = engine {
            query = query.bind(json(engine.head));
        }
        query = match effect {
            RowEffect::None => query,
            RowEffect::Hold(number) | RowEffect::Release(number) => query.bind(number),
            RowEffect::Complete { total, release } => {
                let query = query.bind(total);
                match release {
                    Some(number) => query.bind(number),
                    None => query,
                }
            }
        };
        query.fetch_one(&mut *c).await?
    });
    if let Some(engine) = engine {
        write_arms(conn, id, engine.arms).await?;
    }
    Ok(revision.0)
}

pub(super) async fn write_arms(
    conn: Conn<'_>,
    id: i64,
    arms: &ArmChanges,
) -> Result<(), StoreError> {
    on!(conn, |c, d| {
        if arms.clear {
            sqlx::query("DELETE FROM arms WHERE mission_id = $1")
                .bind(id)
                .execute(&mut *c)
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
            .execute(&mut *c)
            .await?;
        }
    });
    Ok(())
}

/// The number the next trial of mission `id` gets.
async fn next_number(conn: Conn<'_>, id: i64) -> Result<i64, StoreError> {
    let (lo, hi) = keys(id);
    let last: (Option<i64>,) = on!(conn, |c, d| {
        sqlx::query_as("SELECT MAX(key) FROM trials WHERE key BETWEEN $1 AND $2")
            .bind(lo)
            .bind(hi)
            .fetch_one(&mut *c)
            .await?
    });
    Ok(last.0.map_or(1, |k| k - key(id, 0) + 1))
}

async fn latest_team(conn: Conn<'_>, id: i64) -> Result<TeamRecord, StoreError> {
    let row: TeamRow = on!(conn, |c, d| {
        sqlx::query_as(
            "SELECT version, team, first_trial, created_at FROM teams WHERE mission_id = $1 ORDER BY version DESC LIMIT 1",
        )
        .bind(id)
        .fetch_one(&mut *c)
        .await?
    });
    row.record(id)
}

async fn demonstration_rows(conn: Conn<'_>, id: i64) -> Result<Vec<DemonstrationRow>, StoreError> {
    Ok(on!(conn, |c, d| {
        sqlx::query_as(
            "SELECT id, body, created_at FROM demonstrations WHERE mission_id = $1 ORDER BY id",
        )
        .bind(id)
        .fetch_all(&mut *c)
        .await?
    }))
}

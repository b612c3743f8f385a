//! The typed records the store returns: every JSON column decoded once, here, and checked
//! (a row that does not decode is [`StoreError::Corrupt`]). What is persisted of a mission's
//! configuration is [`MissionSpec`], a storage type of its own (not a request).

use serde::{Deserialize, Serialize};

use super::StoreError;
use crate::domain::{
    Allocation, ConstraintsSpec, DemonstrationSpec, Name, Predicted, Team, TrialSource, TrialStatus,
};
use crate::mission::MissionConfig;
use crate::strategy::StrategySpec;

/// A mission's fixed configuration as stored in `missions.spec`. It reads the specs the
/// previous format wrote (the creation request, whose other fields it ignores).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissionSpec {
    pub tasks: Vec<Name>,
    pub traits: Vec<Name>,
    pub strategy: StrategySpec,
    pub horizon: usize,
    pub seed: u64,
    pub max_pending: u32,
    /// The mission's rules, as given at creation or with its latest team.
    #[serde(default, skip_serializing_if = "ConstraintsSpec::is_empty")]
    pub constraints: ConstraintsSpec,
}

impl MissionSpec {
    /// The engine's configuration.
    pub fn config(&self) -> MissionConfig {
        MissionConfig {
            tasks: self.tasks.clone(),
            horizon: self.horizon,
            seed: self.seed,
            strategy: self.strategy.clone(),
            constraints: self.constraints.clone(),
        }
    }
}

/// A mission.
#[derive(Debug, Clone, PartialEq)]
pub struct MissionRecord {
    pub id: i64,
    pub name: String,
    pub spec: MissionSpec,
    /// Bumped by every write to the mission.
    pub revision: i64,
    pub team_version: u32,
    pub trials_completed: i64,
    pub best_total: Option<f64>,
    pub created_at: String,
    pub updated_at: String,
}

impl MissionRecord {
    /// The strategy's name.
    pub fn strategy(&self) -> &'static str {
        self.spec.strategy.name()
    }
}

/// A trial.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialRecord {
    pub mission_id: i64,
    pub number: i64,
    pub status: TrialStatus,
    pub source: TrialSource,
    pub team_version: u32,
    /// Tasks x species of the trial's team.
    pub allocation: Allocation,
    /// Tasks x traits, raw units.
    pub aggregate: Vec<Vec<f64>>,
    /// Per task, at proposal time.
    pub prediction: Vec<Predicted>,
    /// The normalised target the strategy projected, if it had one.
    pub target: Option<Vec<Vec<f64>>>,
    pub reason: String,
    /// The paths of the mission's rules the allocation broke when the trial was recorded.
    pub violations: Vec<String>,
    /// Per task, once completed.
    pub rewards: Option<Vec<f64>>,
    pub total: Option<f64>,
    /// The mission revision of the trial's last change.
    pub revision: i64,
    pub created_at: String,
    pub completed_at: Option<String>,
}

/// A team version.
#[derive(Debug, Clone, PartialEq)]
pub struct TeamRecord {
    pub version: u32,
    pub team: Team,
    /// The number of the first trial run with it.
    pub first_trial: i64,
    pub created_at: String,
}

/// A stored demonstration.
#[derive(Debug, Clone, PartialEq)]
pub struct DemonstrationRecord {
    pub id: i64,
    pub spec: DemonstrationSpec,
    pub created_at: String,
}

/// Rows as SQLite returns them, decoded by the `TryFrom`s below.
#[derive(Debug, sqlx::FromRow)]
pub(super) struct MissionRow {
    id: i64,
    name: String,
    spec: String,
    revision: i64,
    team_version: i64,
    trials_completed: i64,
    best_total: Option<f64>,
    created_at: String,
    updated_at: String,
}

pub(super) const MISSION_COLUMNS: &str =
    "id, name, spec, revision, team_version, trials_completed, best_total, created_at, updated_at";

#[derive(Debug, sqlx::FromRow)]
pub(super) struct TrialRow {
    mission_id: i64,
    number: i64,
    status: String,
    source: String,
    team_version: i64,
    allocation: String,
    aggregate: String,
    prediction: String,
    target: Option<String>,
    reason: String,
    rewards: Option<String>,
    total: Option<f64>,
    revision: i64,
    created_at: String,
    completed_at: Option<String>,
    violations: Option<String>,
}

pub(super) const TRIAL_COLUMNS: &str = "mission_id, number, status, source, team_version, allocation, aggregate, prediction, target, reason, rewards, total, revision, created_at, completed_at, violations";

#[derive(Debug, sqlx::FromRow)]
pub(super) struct TeamRow {
    version: i64,
    team: String,
    first_trial: i64,
    created_at: String,
}

#[derive(Debug, sqlx::FromRow)]
pub(super) struct DemonstrationRow {
    id: i64,
    body: String,
    created_at: String,
}

/// A JSON column of `what`, decoded.
pub(super) fn decode<T: serde::de::DeserializeOwned>(
    what: impl FnOnce() -> String,
    text: &str,
) -> Result<T, StoreError> {
    serde_json::from_str(text).map_err(|e| StoreError::corrupt(what(), e))
}

/// An integer column that must fit `T`.
fn narrow<T: TryFrom<i64>>(what: impl FnOnce() -> String, value: i64) -> Result<T, StoreError>
where
    T::Error: std::error::Error + Send + Sync + 'static,
{
    T::try_from(value).map_err(|e| StoreError::corrupt(what(), e))
}

#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct Invalid(String);

/// Rows of one width (an allocation of `rows.len()` tasks).
pub(super) fn allocation(
    what: impl Fn() -> String,
    rows: Vec<Vec<u32>>,
) -> Result<Allocation, StoreError> {
    let width = rows.first().map_or(0, Vec::len);
    if rows.is_empty() || width == 0 || rows.iter().any(|r| r.len() != width) {
        return Err(StoreError::corrupt(
            what(),
            Invalid("not a non-empty matrix".into()),
        ));
    }
    Ok(Allocation::from_rows_unchecked(rows))
}

impl TryFrom<MissionRow> for MissionRecord {
    type Error = StoreError;

    fn try_from(r: MissionRow) -> Result<Self, StoreError> {
        let id = r.id;
        let spec: MissionSpec = decode(|| format!("spec of mission {id}"), &r.spec)?;
        Ok(MissionRecord {
            id,
            name: r.name,
            spec,
            revision: r.revision,
            team_version: narrow(|| format!("team version of mission {id}"), r.team_version)?,
            trials_completed: r.trials_completed,
            best_total: r.best_total,
            created_at: r.created_at,
            updated_at: r.updated_at,
        })
    }
}

impl TryFrom<TrialRow> for TrialRecord {
    type Error = StoreError;

    fn try_from(r: TrialRow) -> Result<Self, StoreError> {
        let (id, n) = (r.mission_id, r.number);
        let what = |field: &str| format!("{field} of trial {n} of mission {id}");
        let status = TrialStatus::parse(&r.status)
            .ok_or_else(|| StoreError::corrupt(what("status"), Invalid(r.status.clone())))?;
        let source = TrialSource::parse(&r.source)
            .ok_or_else(|| StoreError::corrupt(what("source"), Invalid(r.source.clone())))?;
        let rows: Vec<Vec<u32>> = decode(|| what("allocation"), &r.allocation)?;
        let allocation = allocation(|| what("allocation"), rows)?;
        let aggregate: Vec<Vec<f64>> = decode(|| what("aggregate"), &r.aggregate)?;
        let prediction: Vec<Predicted> = decode(|| what("prediction"), &r.prediction)?;
        let target = match &r.target {
            Some(t) => Some(decode(|| what("target"), t)?),
            None => None,
        };
        let rewards: Option<Vec<f64>> = match &r.rewards {
            Some(t) => Some(decode(|| what("rewards"), t)?),
            None => None,
        };
        let violations: Vec<String> = match &r.violations {
            Some(t) => decode(|| what("violations"), t)?,
            None => Vec::new(),
        };
        let tasks = allocation.rows().len();
        if aggregate.len() != tasks
            || prediction.len() != tasks
            || rewards.as_ref().is_some_and(|r| r.len() != tasks)
            || (status == TrialStatus::Completed) != rewards.is_some()
        {
            return Err(StoreError::corrupt(
                what("row"),
                Invalid("its columns disagree on the number of tasks or its status".into()),
            ));
        }
        Ok(TrialRecord {
            mission_id: id,
            number: n,
            status,
            source,
            team_version: narrow(|| what("team version"), r.team_version)?,
            allocation,
            aggregate,
            prediction,
            target,
            reason: r.reason,
            violations,
            rewards,
            total: r.total,
            revision: r.revision,
            created_at: r.created_at,
            completed_at: r.completed_at,
        })
    }
}

impl TeamRow {
    pub(super) fn record(self, mission: i64) -> Result<TeamRecord, StoreError> {
        let v = self.version;
        Ok(TeamRecord {
            version: narrow(|| format!("team version {v} of mission {mission}"), v)?,
            team: decode(|| format!("team {v} of mission {mission}"), &self.team)?,
            first_trial: self.first_trial,
            created_at: self.created_at,
        })
    }
}

impl DemonstrationRow {
    pub(super) fn record(self, mission: i64) -> Result<DemonstrationRecord, StoreError> {
        let d = self.id;
        Ok(DemonstrationRecord {
            id: d,
            spec: decode(
                || format!("demonstration {d} of mission {mission}"),
                &self.body,
            )?,
            created_at: self.created_at,
        })
    }
}

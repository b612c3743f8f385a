//! The rules of missions: creation (checked against every documented limit before any engine
//! work), reading with the team history, listing, deletion, and replacing the team (refused
//! while trials are pending; the same team again changes nothing).

use serde::{Deserialize, Serialize};

use super::cells::Reads;
use super::{Missions, ServiceError, not_found};
use crate::domain::{ConstraintsSpec, Name, SpeciesSpec, Team, limits};
use crate::mission::Mission;
use crate::store::{EngineWrite, MissionRecord, MissionSpec, NewMission, TeamRecord};
use crate::strategy::{ArmChanges, StrategySpec};

/// A mission to create, already parsed.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct CreateMission {
    pub name: String,
    pub tasks: Vec<String>,
    pub traits: Vec<String>,
    pub species: Vec<SpeciesSpec>,
    pub strategy: StrategySpec,
    pub horizon: usize,
    pub seed: u64,
    pub max_pending: u32,
    /// The rules every proposal satisfies (none by default).
    #[serde(default)]
    pub constraints: ConstraintsSpec,
}

/// A mission with every version of its team (the last is the current one).
#[derive(Debug, Clone, PartialEq)]
pub struct MissionDetail {
    pub mission: MissionRecord,
    pub teams: Vec<TeamRecord>,
}

/// A mission as listed: its record and the robots of its current team.
#[derive(Debug, Clone, PartialEq)]
pub struct MissionListing {
    pub mission: MissionRecord,
    pub robots: u64,
}

impl Missions {
    pub async fn create(&self, request: CreateMission) -> Result<MissionDetail, ServiceError> {
        let _writing = self.cells.writing();
        let name = Name::parse(&request.name, "name")?;
        if request.max_pending == 0 || request.max_pending > limits::MAX_PENDING {
            return Err(ServiceError::invalid(
                "max_pending",
                format!("must be between 1 and {}", limits::MAX_PENDING),
            ));
        }
        if request.horizon == 0 || request.horizon > limits::MAX_HORIZON {
            return Err(ServiceError::invalid(
                "horizon",
                format!("must be between 1 and {}", limits::MAX_HORIZON),
            ));
        }
        limits::check_len(request.tasks.len(), limits::MAX_TASKS, "tasks")?;
        let team = Team::new(&request.traits, &request.species)?;
        let req = request.clone();
        let engine_team = team.clone();
        let engine = self
            .jobs
            .run(move || {
                Ok(Mission::new(
                    &req.tasks,
                    engine_team,
                    req.horizon,
                    req.seed,
                    req.strategy.clone(),
                )?
                .with_constraints(req.constraints.clone())?)
            })
            .await?;
        let spec = MissionSpec {
            tasks: engine.config().tasks.clone(),
            traits: team.traits().to_vec(),
            strategy: request.strategy,
            horizon: request.horizon,
            seed: request.seed,
            max_pending: request.max_pending,
            constraints: request.constraints,
        };
        let head = engine.head();
        let arms = ArmChanges {
            clear: false,
            upsert: engine.arms(),
        };
        let id = self
            .store
            .insert_mission(&NewMission {
                name: name.as_str(),
                spec: &spec,
                team: &team,
                engine: EngineWrite {
                    head: &head,
                    arms: &arms,
                },
            })
            .await?;
        self.mission(id).await
    }

    pub async fn mission(&self, id: i64) -> Result<MissionDetail, ServiceError> {
        let mission = self.store.mission(id).await?.ok_or_else(|| not_found(id))?;
        self.detail(mission).await
    }

    async fn detail(&self, mission: MissionRecord) -> Result<MissionDetail, ServiceError> {
        let teams = self.store.teams(mission.id).await?;
        if teams.is_empty() {
            return Err(ServiceError::Store(crate::store::StoreError::Corrupt {
                what: format!("teams of mission {}", mission.id),
                source: "a mission without a team".into(),
            }));
        }
        Ok(MissionDetail { mission, teams })
    }

    /// Missions with an id above `after`, in id order, at most `limit`; with `granted_to`, only
    /// those that token is limited to.
    pub async fn missions(
        &self,
        after: i64,
        limit: i64,
        granted_to: Option<i64>,
    ) -> Result<Vec<MissionListing>, ServiceError> {
        let mut out = Vec::new();
        for mission in self.store.missions(after, limit, granted_to).await? {
            let robots = self.store.teams(mission.id).await?.last().map_or(0, |t| {
                t.team.species().iter().map(|s| u64::from(s.count)).sum()
            });
            out.push(MissionListing { mission, robots });
        }
        Ok(out)
    }

    pub async fn delete(&self, id: i64) -> Result<(), ServiceError> {
        let guard = self.write(id).await?;
        // The write is consumed by the delete; the locks are held until the cell is gone.
        let deleted = guard.store.delete_mission().await?;
        if !deleted {
            return Err(not_found(id));
        }
        self.cells.remove(id);
        if let Some(cache) = self.factor_cache.get() {
            cache.forget(id);
        }
        drop(guard._writer);
        Ok(())
    }

    /// Replaces the team, and the rules with it when `constraints` is given (else the mission's
    /// rules are resolved against the new team); refused while trials are pending. The same
    /// team and rules again change nothing.
    pub async fn set_team(
        &self,
        id: i64,
        species: Vec<SpeciesSpec>,
        constraints: Option<ConstraintsSpec>,
    ) -> Result<MissionDetail, ServiceError> {
        let mut guard = self.write(id).await?;
        if !guard.store.pending().await?.is_empty() {
            return Err(ServiceError::Conflict(
                "trials are pending: observe or abandon them before changing the team".into(),
            ));
        }
        let engine = self.engine_for(&mut guard).await?;
        let team = Team::new(engine.team().traits(), &species)?;
        let constraints = constraints.filter(|c| *c != guard.mission().spec.constraints);
        if &team == engine.team() && constraints.is_none() {
            // The same team again: nothing changes (no new version, no new revision).
            let mission = guard.mission().clone();
            drop(guard);
            return self.detail(mission).await;
        }
        let spec = constraints.as_ref().map(|c| MissionSpec {
            constraints: c.clone(),
            ..guard.mission().spec.clone()
        });
        let new_team = team.clone();
        let changed = self
            .change(engine, move |engine| {
                engine.set_team_with(new_team, constraints)
            })
            .await?;
        let revision = guard
            .store
            .set_team(
                changed.engine.team_version(),
                &team,
                spec.as_ref(),
                &changed.write(),
            )
            .await?;
        self.publish(id, changed.engine, Reads::Changed, revision);
        drop(guard._writer);
        self.mission(id).await
    }
}

//! The application layer of the daemon: one writer per mission, the database as the source of
//! truth, the engine computed off the async executor.
//!
//! Every write to a mission takes that mission's writer lock, computes on a copy of the engine
//! in `spawn_blocking`, stores the trial and the new engine state in one transaction, and only
//! then publishes the new engine as the mission's snapshot. Reads use the snapshot (or the
//! database) and never wait for a writer. A crash at any point leaves the last committed state,
//! from which the next suggestion is the one the uninterrupted process would have made.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, RwLock};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::domain::{Allocation, Demonstration, DemonstrationSpec, DomainError, SpeciesSpec, Team};
use crate::mission::{Mission, MissionError};
use crate::store::{MissionRow, NewMission, NewTrial, Store, StoreError, TrialFilter, TrialRow};
use crate::strategy::StrategySpec;

#[derive(Debug, Error)]
pub enum ServiceError {
    #[error("{what} not found")]
    NotFound { what: String },
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    #[error("{0}")]
    Conflict(String),
    #[error("storage: {0}")]
    Store(#[from] StoreError),
    #[error("internal: {0}")]
    Internal(String),
}

impl From<DomainError> for ServiceError {
    fn from(err: DomainError) -> Self {
        ServiceError::Invalid {
            field: err.field().to_string(),
            reason: err.to_string(),
        }
    }
}

impl From<MissionError> for ServiceError {
    fn from(err: MissionError) -> Self {
        match err {
            MissionError::Domain(e) => e.into(),
            MissionError::Invalid { field, reason } => ServiceError::Invalid { field, reason },
            other => ServiceError::Internal(other.to_string()),
        }
    }
}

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
}

/// Prediction of one task at proposal time.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Predicted {
    pub mean: f64,
    pub std: f64,
}

/// Time spent computing suggestions, for the metrics.
pub trait SuggestTimer: Send + Sync {
    fn observe(&self, seconds: f64);
}

struct Slot {
    writer: tokio::sync::Mutex<()>,
    snapshot: RwLock<Option<Arc<Mission>>>,
}

/// Missions, their engines and their storage.
pub struct Missions {
    store: Store,
    slots: Mutex<HashMap<i64, Arc<Slot>>>,
    timer: Option<Arc<dyn SuggestTimer>>,
    permits: tokio::sync::Semaphore,
}

fn not_found(id: i64) -> ServiceError {
    ServiceError::NotFound {
        what: format!("mission {id}"),
    }
}

fn json<T: Serialize>(value: &T) -> String {
    serde_json::to_string(value).expect("plain data serialises")
}

/// Runs engine work off the async executor, at most `permits` jobs at once (one per core):
/// a burst of suggestions queues instead of sharing the cores until all of them are slow.
async fn blocking<T: Send + 'static>(
    permits: &tokio::sync::Semaphore,
    f: impl FnOnce() -> Result<T, ServiceError> + Send + 'static,
) -> Result<T, ServiceError> {
    let _permit = permits
        .acquire()
        .await
        .map_err(|e| ServiceError::Internal(format!("engine pool closed: {e}")))?;
    tokio::task::spawn_blocking(f)
        .await
        .map_err(|e| ServiceError::Internal(format!("engine task failed: {e}")))?
}

impl Missions {
    pub fn new(store: Store, timer: Option<Arc<dyn SuggestTimer>>) -> Self {
        Missions {
            store,
            slots: Mutex::new(HashMap::new()),
            timer,
            permits: tokio::sync::Semaphore::new(
                std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get),
            ),
        }
    }

    pub fn store(&self) -> &Store {
        &self.store
    }

    fn slot(&self, id: i64) -> Arc<Slot> {
        let mut slots = self.slots.lock().expect("slots lock");
        slots
            .entry(id)
            .or_insert_with(|| {
                Arc::new(Slot {
                    writer: tokio::sync::Mutex::new(()),
                    snapshot: RwLock::new(None),
                })
            })
            .clone()
    }

    /// The engine as last committed (from memory, else from the database).
    pub async fn engine(&self, id: i64) -> Result<Arc<Mission>, ServiceError> {
        let slot = self.slot(id);
        if let Some(engine) = slot.snapshot.read().expect("snapshot lock").clone() {
            return Ok(engine);
        }
        let (state, _) = self.store.state(id).await?.ok_or_else(|| not_found(id))?;
        let engine: Mission =
            blocking(&self.permits, move || stored("engine state", &state)).await?;
        let engine = Arc::new(engine);
        let mut guard = slot.snapshot.write().expect("snapshot lock");
        if guard.is_none() {
            *guard = Some(engine.clone());
        }
        Ok(guard.clone().expect("set"))
    }

    /// Applies `change` to a copy of the engine, off the executor; returns the changed engine,
    /// its serialised state, and what `change` returned. Nothing is published or stored here.
    async fn change<R: Send + 'static>(
        &self,
        engine: Arc<Mission>,
        change: impl FnOnce(&mut Mission) -> Result<R, MissionError> + Send + 'static,
    ) -> Result<(Mission, String, R), ServiceError> {
        blocking(&self.permits, move || {
            let mut engine = (*engine).clone();
            let out = change(&mut engine)?;
            let state = json(&engine);
            Ok((engine, state, out))
        })
        .await
    }

    fn publish(&self, id: i64, engine: Mission) {
        *self.slot(id).snapshot.write().expect("snapshot lock") = Some(Arc::new(engine));
    }

    pub async fn create(&self, request: CreateMission) -> Result<MissionRow, ServiceError> {
        if request.name.trim().is_empty() {
            return Err(ServiceError::Invalid {
                field: "name".into(),
                reason: "must not be empty".into(),
            });
        }
        if request.max_pending == 0 {
            return Err(ServiceError::Invalid {
                field: "max_pending".into(),
                reason: "must be at least 1".into(),
            });
        }
        let team = Team::new(&request.traits, &request.species)?;
        let spec = json(&request);
        let team_json = json(&team);
        let req = request.clone();
        let state = blocking(&self.permits, move || {
            let engine = Mission::new(
                &req.tasks,
                team,
                req.horizon,
                req.seed,
                req.strategy.clone(),
            )?;
            Ok(json(&engine))
        })
        .await?;
        let id = self
            .store
            .insert_mission(&NewMission {
                name: request.name.trim(),
                strategy: request.strategy.name(),
                horizon: request.horizon as i64,
                max_pending: i64::from(request.max_pending),
                seed: request.seed,
                spec: &spec,
                state: &state,
                team: &team_json,
            })
            .await?;
        self.mission(id).await
    }

    pub async fn mission(&self, id: i64) -> Result<MissionRow, ServiceError> {
        self.store.mission(id).await?.ok_or_else(|| not_found(id))
    }

    pub async fn delete(&self, id: i64) -> Result<(), ServiceError> {
        let slot = self.slot(id);
        let _writer = slot.writer.lock().await;
        if !self.store.delete_mission(id).await? {
            return Err(not_found(id));
        }
        self.slots.lock().expect("slots lock").remove(&id);
        Ok(())
    }

    pub async fn trial(&self, id: i64, number: i64) -> Result<TrialRow, ServiceError> {
        self.mission(id).await?;
        self.store
            .trial(id, number)
            .await?
            .ok_or_else(|| ServiceError::NotFound {
                what: format!("trial {number} of mission {id}"),
            })
    }

    pub async fn trials(
        &self,
        id: i64,
        filter: &TrialFilter,
    ) -> Result<Vec<TrialRow>, ServiceError> {
        self.mission(id).await?;
        Ok(self.store.trials(id, filter).await?)
    }

    async fn pending(&self, id: i64) -> Result<Vec<TrialRow>, ServiceError> {
        Ok(self
            .store
            .trials(
                id,
                &TrialFilter {
                    status: Some("pending".into()),
                    limit: i64::MAX,
                    ..TrialFilter::default()
                },
            )
            .await?)
    }

    /// The next coalition: a new pending trial, or the oldest pending one when `max_pending`
    /// trials are already in flight. Returns the trial and whether it is new.
    pub async fn ask(&self, id: i64) -> Result<(TrialRow, bool), ServiceError> {
        let slot = self.slot(id);
        let _writer = slot.writer.lock().await;
        let row = self.mission(id).await?;
        let pending = self.pending(id).await?;
        if pending.len() as i64 >= row.max_pending {
            return Ok((pending[0].clone(), false));
        }
        let engine = self.engine(id).await?;
        let reserved = reserved(&pending)?;
        let available: Vec<u32> = engine
            .team()
            .counts()
            .iter()
            .zip(reserved.iter().chain(std::iter::repeat(&0)))
            .map(|(&n, &r)| n.saturating_sub(u32::try_from(r).unwrap_or(u32::MAX)))
            .collect();
        let (engine, state, (suggestion, seconds)) = self
            .change(engine, move |engine| {
                let start = Instant::now();
                let suggestion = engine.ask_within(&available)?;
                Ok((suggestion, start.elapsed().as_secs_f64()))
            })
            .await?;
        if let Some(timer) = &self.timer {
            timer.observe(seconds);
        }
        let predicted: Vec<Predicted> = suggestion
            .predicted
            .iter()
            .map(|&(mean, std)| Predicted { mean, std })
            .collect();
        let trial = self
            .store
            .insert_trial(
                id,
                &NewTrial {
                    status: "pending",
                    source: "suggested",
                    team_version: i64::from(engine.team_version()),
                    allocation: &json(&suggestion.proposal.allocation.rows()),
                    aggregate: &json(&suggestion.aggregate),
                    prediction: &json(&predicted),
                    target: suggestion.proposal.target.as_ref().map(json).as_deref(),
                    reason: &suggestion.proposal.reason,
                    rewards: None,
                },
                &state,
            )
            .await?;
        self.publish(id, engine);
        Ok((trial, true))
    }

    /// Records the rewards of a pending trial. Posting the same rewards for a completed trial is
    /// a no-op (returns `false`); other rewards, or an abandoned trial, are a conflict.
    pub async fn observe(
        &self,
        id: i64,
        number: i64,
        rewards: Vec<f64>,
    ) -> Result<(TrialRow, bool), ServiceError> {
        let slot = self.slot(id);
        let _writer = slot.writer.lock().await;
        let trial = self.trial(id, number).await?;
        let engine = self.engine(id).await?;
        check_rewards(&rewards, engine.n_tasks())?;
        match trial.status.as_str() {
            "completed" => {
                let previous: Vec<f64> =
                    stored("rewards", trial.rewards.as_deref().unwrap_or("[]"))?;
                return if previous == rewards {
                    Ok((trial, false))
                } else {
                    Err(ServiceError::Conflict(format!(
                        "trial {number} is already completed with other rewards {previous:?}"
                    )))
                };
            }
            "abandoned" => {
                return Err(ServiceError::Conflict(format!(
                    "trial {number} was abandoned; it cannot be observed"
                )));
            }
            _ => {}
        }
        let rows: Vec<Vec<u32>> = stored("allocation", &trial.allocation)?;
        let names: Vec<String> = engine
            .config()
            .tasks
            .iter()
            .map(|t| t.to_string())
            .collect();
        let r = rewards.clone();
        let (engine, state, ()) = self
            .change(engine, move |engine| engine.tell(rows, &r).map(|_| ()))
            .await?;
        let per_task: Vec<(String, f64)> = names.into_iter().zip(rewards.iter().copied()).collect();
        let trial = self
            .store
            .complete_trial(id, number, &json(&rewards), &per_task, &state)
            .await?;
        self.publish(id, engine);
        Ok((trial, true))
    }

    /// Abandons a pending trial (no-op if already abandoned; conflict if completed).
    pub async fn abandon(&self, id: i64, number: i64) -> Result<TrialRow, ServiceError> {
        let slot = self.slot(id);
        let _writer = slot.writer.lock().await;
        let trial = self.trial(id, number).await?;
        match trial.status.as_str() {
            "pending" => Ok(self.store.abandon_trial(id, number).await?),
            "abandoned" => Ok(trial),
            _ => Err(ServiceError::Conflict(format!(
                "trial {number} is completed; it cannot be abandoned"
            ))),
        }
    }

    /// Records an allocation chosen outside the service, with its rewards.
    pub async fn external(
        &self,
        id: i64,
        allocation: Vec<Vec<u32>>,
        rewards: Vec<f64>,
    ) -> Result<TrialRow, ServiceError> {
        let slot = self.slot(id);
        let _writer = slot.writer.lock().await;
        self.mission(id).await?;
        let engine = self.engine(id).await?;
        check_rewards(&rewards, engine.n_tasks())?;
        let checked = Allocation::new(allocation.clone(), engine.team(), engine.n_tasks())?;
        // Robots reserved by pending trials are busy: an external trial must fit beside them.
        let pending = self.pending(id).await?;
        if !pending.is_empty() {
            let mut used = checked.used();
            for (u, r) in used.iter_mut().zip(reserved(&pending)?) {
                *u += r;
            }
            if let Some(s) =
                (0..used.len()).find(|&s| used[s] > u64::from(engine.team().species()[s].count))
            {
                return Err(ServiceError::Conflict(format!(
                    "allocation: species {:?} has robots reserved by pending trials; the external trial does not fit beside them",
                    engine.team().species()[s].name.as_str()
                )));
            }
        }
        let names: Vec<String> = engine
            .config()
            .tasks
            .iter()
            .map(|t| t.to_string())
            .collect();
        let r = rewards.clone();
        let (engine, state, (predicted, aggregate)) = self
            .change(engine, move |engine| {
                let predicted: Vec<Predicted> = engine
                    .predict_allocation(&checked)?
                    .into_iter()
                    .map(|(mean, std)| Predicted { mean, std })
                    .collect();
                let observation = engine.tell(checked.rows().to_vec(), &r)?;
                Ok((predicted, observation.aggregate.clone()))
            })
            .await?;
        let per_task: Vec<(String, f64)> = names.into_iter().zip(rewards.iter().copied()).collect();
        let rewards_json = json(&rewards);
        let trial = self
            .store
            .insert_trial(
                id,
                &NewTrial {
                    status: "completed",
                    source: "external",
                    team_version: i64::from(engine.team_version()),
                    allocation: &json(&allocation),
                    aggregate: &json(&aggregate),
                    prediction: &json(&predicted),
                    target: None,
                    reason: "external",
                    rewards: Some((&rewards_json, &per_task)),
                },
                &state,
            )
            .await?;
        self.publish(id, engine);
        Ok(trial)
    }

    /// Adds demonstrations; those already stored (same canonical body) are skipped. Returns
    /// (added, duplicates). A bad demonstration rejects the whole upload.
    pub async fn add_demonstrations(
        &self,
        id: i64,
        specs: Vec<DemonstrationSpec>,
    ) -> Result<(usize, usize), ServiceError> {
        let slot = self.slot(id);
        let _writer = slot.writer.lock().await;
        self.mission(id).await?;
        let engine = self.engine(id).await?;
        let mut parsed = Vec::with_capacity(specs.len());
        for (i, spec) in specs.iter().enumerate() {
            let demo = Demonstration::from_spec(spec, engine.team().traits(), engine.n_tasks())
                .map_err(|e| ServiceError::Invalid {
                    field: format!("demonstrations[{i}].{}", e.field()),
                    reason: format!("demonstrations[{i}]: {e}"),
                })?;
            parsed.push((json(spec), demo));
        }
        let stored: std::collections::HashSet<String> = self
            .store
            .demonstrations(id)
            .await?
            .into_iter()
            .map(|d| d.body)
            .collect();
        let mut seen = std::collections::HashSet::new();
        let fresh: Vec<(String, Demonstration)> = parsed
            .into_iter()
            .filter(|(body, _)| !stored.contains(body) && seen.insert(body.clone()))
            .collect();
        let duplicates = specs.len() - fresh.len();
        if fresh.is_empty() {
            return Ok((0, duplicates));
        }
        let (bodies, demos): (Vec<String>, Vec<Demonstration>) = fresh.into_iter().unzip();
        let (engine, state, ()) = self
            .change(engine, move |engine| engine.add_demonstrations(demos))
            .await?;
        self.store
            .insert_demonstrations(id, &bodies, &state)
            .await?;
        self.publish(id, engine);
        Ok((bodies.len(), duplicates))
    }

    /// Deletes one demonstration (or all) and rebuilds the maps without it.
    pub async fn delete_demonstrations(
        &self,
        id: i64,
        demo: Option<i64>,
    ) -> Result<u64, ServiceError> {
        let slot = self.slot(id);
        let _writer = slot.writer.lock().await;
        self.mission(id).await?;
        let rows = self.store.demonstrations(id).await?;
        if let Some(d) = demo
            && !rows.iter().any(|r| r.id == d)
        {
            return Err(ServiceError::NotFound {
                what: format!("demonstration {d} of mission {id}"),
            });
        }
        let engine = self.engine(id).await?;
        let remaining = rows
            .iter()
            .filter(|r| demo.is_some_and(|d| d != r.id))
            .map(|r| {
                let spec: DemonstrationSpec = stored("demonstration", &r.body)?;
                Demonstration::from_spec(&spec, engine.team().traits(), engine.n_tasks())
                    .map_err(|e| ServiceError::Internal(format!("stored demonstration: {e}")))
            })
            .collect::<Result<Vec<_>, _>>()?;
        let (engine, state, ()) = self
            .change(engine, move |engine| {
                engine.replace_demonstrations(remaining)
            })
            .await?;
        let deleted = self.store.delete_demonstrations(id, demo, &state).await?;
        self.publish(id, engine);
        Ok(deleted)
    }

    /// Replaces the team; refused while trials are pending.
    pub async fn set_team(
        &self,
        id: i64,
        species: Vec<SpeciesSpec>,
    ) -> Result<MissionRow, ServiceError> {
        let slot = self.slot(id);
        let _writer = slot.writer.lock().await;
        self.mission(id).await?;
        if !self.pending(id).await?.is_empty() {
            return Err(ServiceError::Conflict(
                "trials are pending: observe or abandon them before changing the team".into(),
            ));
        }
        let engine = self.engine(id).await?;
        let traits: Vec<String> = engine
            .team()
            .traits()
            .iter()
            .map(|t| t.to_string())
            .collect();
        let team = Team::new(&traits, &species)?;
        let team_json = json(&team);
        let (engine, state, ()) = self
            .change(engine, move |engine| engine.set_team(team))
            .await?;
        self.store
            .set_team(id, i64::from(engine.team_version()), &team_json, &state)
            .await?;
        self.publish(id, engine);
        self.mission(id).await
    }
}

/// Robots of each species held by pending trials.
fn reserved(pending: &[TrialRow]) -> Result<Vec<u64>, ServiceError> {
    let mut held: Vec<u64> = Vec::new();
    for trial in pending {
        let rows: Vec<Vec<u32>> = stored("allocation", &trial.allocation)?;
        for row in rows {
            if held.len() < row.len() {
                held.resize(row.len(), 0);
            }
            for (h, x) in held.iter_mut().zip(row) {
                *h += u64::from(x);
            }
        }
    }
    Ok(held)
}

/// Parses JSON the service itself stored; failing means a corrupt database.
fn stored<T: serde::de::DeserializeOwned>(what: &str, text: &str) -> Result<T, ServiceError> {
    serde_json::from_str(text).map_err(|e| ServiceError::Internal(format!("stored {what}: {e}")))
}

fn check_rewards(rewards: &[f64], n_tasks: usize) -> Result<(), ServiceError> {
    if rewards.len() != n_tasks {
        return Err(ServiceError::Invalid {
            field: "rewards".into(),
            reason: format!(
                "expected {n_tasks} rewards (one per task), found {}",
                rewards.len()
            ),
        });
    }
    if let Some(m) = rewards.iter().position(|r| !r.is_finite()) {
        return Err(ServiceError::Invalid {
            field: format!("rewards[{m}]"),
            reason: "must be a finite number".into(),
        });
    }
    Ok(())
}

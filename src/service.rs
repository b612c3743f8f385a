//! The application layer of the daemon: one writer per mission, the database as the source of
//! truth, the engine computed off the async executor.
//!
//! Every write to a mission takes that mission's writer lock, computes on a copy of the engine
//! in `spawn_blocking`, stores the trial and the new engine state in one transaction, and only
//! then publishes the new engine as the mission's snapshot. Reads use the snapshot (or the
//! database) and never take a writer lock. A crash at any point leaves the last committed state,
//! from which the next suggestion is the one the uninterrupted process would have made.
//!
//! Read-side computation (the maps at given points and the best believed allocation, for
//! `GET /model`) runs off the executor too, in a pool of its own that leaves at least one core
//! to the writers. A read job starts once no write is in flight, or after `READ_YIELD` (a
//! steady stream of writes delays reads but never stops them). Its results are cached with
//! the snapshot they were computed from: every write that changes the maps or the team
//! publishes a snapshot with an empty cache, so no read after a write is answered from before
//! it.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, RwLock};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::cancel::{Cancel, CancelOnDrop, Cancelled};
use crate::domain::limits;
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
    /// More than a documented maximum in one request.
    #[error("{0}")]
    TooLarge(String),
    #[error("storage: {0}")]
    Store(#[from] StoreError),
    /// Engine work stopped before its end (deadline, client gone, shutdown); nothing was stored.
    #[error("{0}")]
    Cancelled(#[from] Cancelled),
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
            other => match other.cancelled() {
                Some(c) => ServiceError::Cancelled(c),
                None => ServiceError::Internal(other.to_string()),
            },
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

/// A read of the trait-reward maps, its input parsed: `points` in raw trait units (every
/// trait of the team) or, `normalised`, over the active traits; `task` one task, else all.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelRequest {
    pub points: Vec<Vec<f64>>,
    pub normalised: bool,
    pub task: Option<String>,
}

/// The posterior of one task's map at the requested points.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskPosterior {
    pub task: String,
    pub observations: usize,
    pub signal_variance: f64,
    pub length_scales: Vec<f64>,
    pub noise_variance: f64,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
}

/// What the maps say: per selected task, and the allocation believed best (its predicted
/// total and rows), when the team is small enough to search.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelReport {
    pub traits: Vec<String>,
    pub tasks: Vec<TaskPosterior>,
    pub best: BestBelieved,
}

/// The allocation believed best: its predicted total and rows.
pub type BestBelieved = (f64, Vec<Vec<u32>>);

/// Longest a read-side job waits for the writes in flight to finish before it starts.
const READ_YIELD: std::time::Duration = std::time::Duration::from_millis(50);

/// Model reports kept per snapshot (the most recent), and the most points one may hold.
const CACHED_REPORTS: usize = 32;
const CACHED_POINTS: usize = 4096;

/// A model read's identity within one snapshot: the selected tasks, the space and the points
/// (by their bits, so that only the very same inputs share an answer).
#[derive(Debug, Clone, PartialEq, Eq)]
struct ModelKey {
    tasks: Vec<usize>,
    normalised: bool,
    width: usize,
    points: Vec<u64>,
}

/// Results of reads computed from a snapshot, shared by the snapshots with the same maps and
/// team (a suggestion changes neither).
#[derive(Default)]
struct ReadCache {
    /// Found by the first read of the snapshot that needed it.
    best: Mutex<Option<BestBelieved>>,
    reports: Mutex<Vec<(ModelKey, Arc<ModelReport>)>>,
}

impl ReadCache {
    fn report(&self, key: &ModelKey) -> Option<Arc<ModelReport>> {
        let mut reports = self.reports.lock().expect("read cache lock");
        let at = reports.iter().position(|(k, _)| k == key)?;
        let entry = reports.remove(at);
        let hit = entry.1.clone();
        reports.push(entry);
        Some(hit)
    }

    fn keep(&self, key: ModelKey, report: Arc<ModelReport>) {
        if key.points.len() > CACHED_POINTS * key.width.max(1) {
            return;
        }
        let mut reports = self.reports.lock().expect("read cache lock");
        if reports.iter().any(|(k, _)| *k == key) {
            return;
        }
        if reports.len() >= CACHED_REPORTS {
            reports.remove(0);
        }
        reports.push((key, report));
    }
}

/// The engine as last committed, with the cache of reads computed from it.
#[derive(Clone)]
struct Snapshot {
    engine: Arc<Mission>,
    reads: Arc<ReadCache>,
}

struct Slot {
    writer: Arc<tokio::sync::Mutex<()>>,
    snapshot: RwLock<Option<Snapshot>>,
}

/// Whether a published engine may keep the read cache of the snapshot it replaces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Reads {
    /// The maps and the team are those of the replaced snapshot.
    Unchanged,
    /// Anything else.
    Changed,
}

/// Missions, their engines and their storage.
pub struct Missions {
    store: Store,
    slots: Mutex<HashMap<i64, Arc<Slot>>>,
    timer: Option<Arc<dyn SuggestTimer>>,
    /// Engine jobs of the writers: one per core.
    jobs: Jobs,
    /// Read-side jobs: one core fewer than the machine has (at least one). Both pools share
    /// one root token, which cancels every engine job at shutdown.
    read_jobs: Jobs,
    /// Model reads computed (not answered from a cache).
    model_computations: Arc<std::sync::atomic::AtomicU64>,
    /// Writes in flight (waiting for their mission's writer lock or holding it).
    writing: tokio::sync::watch::Sender<usize>,
}

/// An open write to one mission: its row as read under the writer lock, the lock, and the
/// in-flight count.
struct WriteGuard<'a> {
    row: MissionRow,
    _writer: tokio::sync::OwnedMutexGuard<()>,
    _writing: Writing<'a>,
}

/// A write in flight, counted while it lives.
struct Writing<'a>(&'a tokio::sync::watch::Sender<usize>);

impl Drop for Writing<'_> {
    fn drop(&mut self) {
        self.0.send_modify(|n| *n -= 1);
    }
}

fn not_found(id: i64) -> ServiceError {
    ServiceError::NotFound {
        what: format!("mission {id}"),
    }
}

fn json<T: Serialize>(value: &T) -> String {
    serde_json::to_string(value).expect("plain data serialises")
}

/// Bounds of the work one request may start.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Longest one engine job (a suggestion, a refit, a demonstration fit) may run; past it the
    /// job is cancelled and the request answers 503.
    pub engine_timeout: std::time::Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            engine_timeout: std::time::Duration::from_secs(30),
        }
    }
}

/// The engine's blocking jobs: how many may run at once, the token that cancels them all, and
/// how many are running (including those whose request has gone and that are stopping).
struct Jobs {
    permits: Arc<tokio::sync::Semaphore>,
    root: Cancel,
    running: Arc<std::sync::atomic::AtomicUsize>,
    timeout: std::time::Duration,
}

/// Counts a job while its closure runs.
struct Running(Arc<std::sync::atomic::AtomicUsize>);

impl Running {
    fn start(counter: &Arc<std::sync::atomic::AtomicUsize>) -> Self {
        counter.fetch_add(1, std::sync::atomic::Ordering::SeqCst);
        Running(counter.clone())
    }
}

impl Drop for Running {
    fn drop(&mut self) {
        self.0.fetch_sub(1, std::sync::atomic::Ordering::SeqCst);
    }
}

impl Jobs {
    fn new(permits: usize, root: Cancel, timeout: std::time::Duration) -> Self {
        Jobs {
            permits: Arc::new(tokio::sync::Semaphore::new(permits)),
            root,
            running: Arc::default(),
            timeout,
        }
    }

    /// Runs engine work off the async executor, at most one job per permit: a burst of
    /// suggestions queues instead of sharing the cores until all of them are slow.
    ///
    /// The permit moves into the job and is released when the job has really ended, not when
    /// the request gives up. The job runs under a cancellation token (see [`crate::cancel`])
    /// cancelled by the deadline, by the daemon's shutdown, and by dropping the returned future
    /// (a client that went away), so the work stops within one check of the engine's loops.
    async fn run<T: Send + 'static>(
        &self,
        f: impl FnOnce() -> Result<T, ServiceError> + Send + 'static,
    ) -> Result<T, ServiceError> {
        let token = self
            .root
            .child(Some(std::time::Instant::now() + self.timeout));
        let guard = CancelOnDrop::new(token.clone());
        let permit = tokio::select! {
            permit = self.permits.clone().acquire_owned() => permit
                .map_err(|e| ServiceError::Internal(format!("engine pool closed: {e}")))?,
            () = wait_cancelled(&token) => {
                return Err(ServiceError::Cancelled(token.check().err().unwrap_or(Cancelled::Requested)));
            }
        };
        let running = self.running.clone();
        let job = tokio::task::spawn_blocking(move || {
            let _permit = permit;
            let _running = Running::start(&running);
            token.check()?;
            token.scope(f)
        });
        let out = job
            .await
            .map_err(|e| ServiceError::Internal(format!("engine task failed: {e}")))?;
        guard.disarm();
        out
    }

    fn running(&self) -> usize {
        self.running.load(std::sync::atomic::Ordering::SeqCst)
    }
}

/// Resolves once `token` is cancelled or past its deadline (polled: tokens are plain flags).
async fn wait_cancelled(token: &Cancel) {
    while token.check().is_ok() {
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
}

impl Missions {
    pub fn new(store: Store, timer: Option<Arc<dyn SuggestTimer>>) -> Self {
        Self::with_limits(store, timer, Limits::default())
    }

    pub fn with_limits(store: Store, timer: Option<Arc<dyn SuggestTimer>>, limits: Limits) -> Self {
        let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
        let root = Cancel::new();
        Missions {
            store,
            slots: Mutex::new(HashMap::new()),
            timer,
            jobs: Jobs::new(cores, root.clone(), limits.engine_timeout),
            read_jobs: Jobs::new(cores.saturating_sub(1).max(1), root, limits.engine_timeout),
            model_computations: Arc::default(),
            writing: tokio::sync::watch::Sender::new(0),
        }
    }

    /// Cancels every engine job, running or queued, and every later one: the daemon is
    /// stopping. Requests whose work is cancelled answer 503 and store nothing.
    pub fn shutdown(&self) {
        self.jobs.root.cancel();
    }

    /// Engine jobs (writes and reads) whose closure is running now, including those whose
    /// request has already gone and that are stopping.
    pub fn engine_jobs_running(&self) -> usize {
        self.jobs.running() + self.read_jobs.running()
    }

    fn writing(&self) -> Writing<'_> {
        self.writing.send_modify(|n| *n += 1);
        Writing(&self.writing)
    }

    /// Waits until no write is in flight, at most [`READ_YIELD`].
    async fn yield_to_writers(&self) {
        let mut writing = self.writing.subscribe();
        let _ = tokio::time::timeout(READ_YIELD, writing.wait_for(|&n| n == 0)).await;
    }

    /// Model reads computed so far (those answered from a snapshot's cache are not counted).
    #[cfg(test)]
    fn model_computations(&self) -> u64 {
        self.model_computations
            .load(std::sync::atomic::Ordering::Relaxed)
    }

    pub fn store(&self) -> &Store {
        &self.store
    }

    /// Opens a write to an existing mission: counts it as in flight, takes the mission's writer
    /// lock and reads (under the lock) the mission's row. A missing mission leaves no lock entry
    /// behind.
    async fn write(&self, id: i64) -> Result<WriteGuard<'_>, ServiceError> {
        let writing = self.writing();
        let slot = self.slot(id);
        let writer = slot.writer.clone().lock_owned().await;
        match self.store.mission(id).await {
            Ok(Some(row)) => Ok(WriteGuard {
                row,
                _writer: writer,
                _writing: writing,
            }),
            missing => {
                drop(writer);
                self.forget(id, &slot);
                Err(missing.map_or_else(ServiceError::from, |_| not_found(id)))
            }
        }
    }

    /// Drops the slot of a mission that is gone, unless another request still holds it.
    fn forget(&self, id: i64, slot: &Arc<Slot>) {
        let mut slots = self.slots.lock().expect("slots lock");
        if slots.get(&id).is_some_and(|s| Arc::ptr_eq(s, slot)) && Arc::strong_count(slot) <= 2 {
            slots.remove(&id);
        }
    }

    /// Slots held now (one per mission with a cached engine or a write in flight).
    #[cfg(test)]
    fn slots(&self) -> usize {
        self.slots.lock().expect("slots lock").len()
    }

    fn slot(&self, id: i64) -> Arc<Slot> {
        let mut slots = self.slots.lock().expect("slots lock");
        slots
            .entry(id)
            .or_insert_with(|| {
                Arc::new(Slot {
                    writer: Arc::default(),
                    snapshot: RwLock::new(None),
                })
            })
            .clone()
    }

    /// The engine as last committed (from memory, else from the database).
    pub async fn engine(&self, id: i64) -> Result<Arc<Mission>, ServiceError> {
        Ok(self.snapshot(id).await?.engine)
    }

    async fn snapshot(&self, id: i64) -> Result<Snapshot, ServiceError> {
        let known = self.slots.lock().expect("slots lock").get(&id).cloned();
        if let Some(slot) = known
            && let Some(snapshot) = slot.snapshot.read().expect("snapshot lock").clone()
        {
            return Ok(snapshot);
        }
        let (state, _) = self.store.state(id).await?.ok_or_else(|| not_found(id))?;
        let slot = self.slot(id);
        let engine: Mission = self
            .jobs
            .run(move || stored("engine state", &state))
            .await?;
        let mut guard = slot.snapshot.write().expect("snapshot lock");
        Ok(guard
            .get_or_insert_with(|| Snapshot {
                engine: Arc::new(engine),
                reads: Arc::default(),
            })
            .clone())
    }

    /// Applies `change` to a copy of the engine, off the executor; returns the changed engine,
    /// its serialised state, and what `change` returned. Nothing is published or stored here.
    async fn change<R: Send + 'static>(
        &self,
        engine: Arc<Mission>,
        change: impl FnOnce(&mut Mission) -> Result<R, MissionError> + Send + 'static,
    ) -> Result<(Mission, String, R), ServiceError> {
        self.jobs
            .run(move || {
                let mut engine = (*engine).clone();
                let out = change(&mut engine)?;
                let state = json(&engine);
                Ok((engine, state, out))
            })
            .await
    }

    fn publish(&self, id: i64, engine: Mission, reads: Reads) {
        let slot = self.slot(id);
        let mut guard = slot.snapshot.write().expect("snapshot lock");
        let reads = match (reads, guard.as_ref()) {
            (Reads::Unchanged, Some(old)) => old.reads.clone(),
            _ => Arc::default(),
        };
        *guard = Some(Snapshot {
            engine: Arc::new(engine),
            reads,
        });
    }

    /// The maps at the requested points and the best believed allocation, from the engine as
    /// last committed. Answered from the snapshot's cache when the same read was computed from
    /// it; else computed off the executor in the read pool.
    pub async fn model(
        &self,
        id: i64,
        request: ModelRequest,
    ) -> Result<Arc<ModelReport>, ServiceError> {
        let Snapshot { engine, reads } = self.snapshot(id).await?;
        let team = engine.team();
        let active = team.active_traits().to_vec();
        let width = if request.normalised {
            active.len()
        } else {
            team.n_traits()
        };
        if let Some((i, p)) = request
            .points
            .iter()
            .enumerate()
            .find(|(_, p)| p.len() != width)
        {
            return Err(ServiceError::Invalid {
                field: format!("points[{i}]"),
                reason: format!("points[{i}]: expected {width} values, found {}", p.len()),
            });
        }
        if request.points.len() > limits::MAX_MODEL_POINTS {
            return Err(ServiceError::Invalid {
                field: "points".into(),
                reason: format!(
                    "points: {} points; at most {} per read",
                    request.points.len(),
                    limits::MAX_MODEL_POINTS
                ),
            });
        }
        check_points(&request, team)?;
        let tasks: Vec<String> = engine
            .config()
            .tasks
            .iter()
            .map(|t| t.to_string())
            .collect();
        let selected: Vec<usize> =
            match &request.task {
                None => (0..tasks.len()).collect(),
                Some(t) => vec![tasks.iter().position(|x| x == t).ok_or_else(|| {
                    ServiceError::Invalid {
                        field: "task".into(),
                        reason: format!("task: no task named {t:?}"),
                    }
                })?],
            };
        let key = ModelKey {
            tasks: selected.clone(),
            normalised: request.normalised,
            width,
            points: request
                .points
                .iter()
                .flatten()
                .map(|v| v.to_bits())
                .collect(),
        };
        if let Some(hit) = reads.report(&key) {
            return Ok(hit);
        }
        self.yield_to_writers().await;
        let cache = reads.clone();
        let computations = self.model_computations.clone();
        self.read_jobs
            .run(move || {
                // The same read may have been computed while this one waited for the pool.
                if let Some(hit) = cache.report(&key) {
                    return Ok(hit);
                }
                computations.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                let report = Arc::new(model_report(
                    &engine, &cache, &request, &active, &tasks, &selected,
                )?);
                cache.keep(key, report.clone());
                Ok(report)
            })
            .await
    }

    pub async fn create(&self, request: CreateMission) -> Result<MissionRow, ServiceError> {
        let _writing = self.writing();
        let name = crate::domain::Name::parse(&request.name, "name")?;
        if request.max_pending == 0 || request.max_pending > limits::MAX_PENDING {
            return Err(ServiceError::Invalid {
                field: "max_pending".into(),
                reason: format!("must be between 1 and {}", limits::MAX_PENDING),
            });
        }
        if request.horizon == 0 || request.horizon > limits::MAX_HORIZON {
            return Err(ServiceError::Invalid {
                field: "horizon".into(),
                reason: format!("must be between 1 and {}", limits::MAX_HORIZON),
            });
        }
        limits::check_len(request.tasks.len(), limits::MAX_TASKS, "tasks")?;
        let team = Team::new(&request.traits, &request.species)?;
        let spec = json(&request);
        let team_json = json(&team);
        let req = request.clone();
        let state = self
            .jobs
            .run(move || {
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
                name: name.as_str(),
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
        let guard = self.write(id).await?;
        if !self.store.delete_mission(id).await? {
            return Err(not_found(id));
        }
        self.slots.lock().expect("slots lock").remove(&id);
        drop(guard);
        Ok(())
    }

    pub async fn trial(&self, id: i64, number: i64) -> Result<TrialRow, ServiceError> {
        self.mission(id).await?;
        self.trial_of(id, number).await
    }

    /// A trial of a mission known to exist (a write holds its lock).
    async fn trial_of(&self, id: i64, number: i64) -> Result<TrialRow, ServiceError> {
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
        let WriteGuard { row, .. } = &self.write(id).await?;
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
        if available.iter().all(|&n| n == 0) {
            return Err(ServiceError::Conflict(format!(
                "no robot is free: the {} pending trials hold the whole team; observe or abandon one first",
                pending.len()
            )));
        }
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
        // A suggestion borrows the maps and the team (`Mission::ask_within` takes them as
        // shared references in its context): reads computed before it still hold.
        self.publish(id, engine, Reads::Unchanged);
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
        let _guard = self.write(id).await?;
        let trial = self.trial_of(id, number).await?;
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
        self.publish(id, engine, Reads::Changed);
        Ok((trial, true))
    }

    /// Abandons a pending trial (no-op if already abandoned; conflict if completed).
    pub async fn abandon(&self, id: i64, number: i64) -> Result<TrialRow, ServiceError> {
        let _guard = self.write(id).await?;
        let trial = self.trial_of(id, number).await?;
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
        let _guard = self.write(id).await?;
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
        self.publish(id, engine, Reads::Changed);
        Ok(trial)
    }

    /// Adds demonstrations; those already stored (same canonical body) are skipped. Returns
    /// (added, duplicates). A bad demonstration rejects the whole upload.
    pub async fn add_demonstrations(
        &self,
        id: i64,
        specs: Vec<DemonstrationSpec>,
    ) -> Result<(usize, usize), ServiceError> {
        let _guard = self.write(id).await?;
        if specs.len() > limits::MAX_DEMONSTRATIONS_PER_UPLOAD {
            return Err(ServiceError::TooLarge(format!(
                "demonstrations: {} in one upload; at most {} (upload them in parts)",
                specs.len(),
                limits::MAX_DEMONSTRATIONS_PER_UPLOAD
            )));
        }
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
        if stored.len() + fresh.len() > limits::MAX_DEMONSTRATIONS {
            return Err(ServiceError::Invalid {
                field: "demonstrations".into(),
                reason: format!(
                    "the mission holds {} demonstrations and this upload adds {}; a mission holds at most {}",
                    stored.len(),
                    fresh.len(),
                    limits::MAX_DEMONSTRATIONS
                ),
            });
        }
        let (bodies, demos): (Vec<String>, Vec<Demonstration>) = fresh.into_iter().unzip();
        let (engine, state, ()) = self
            .change(engine, move |engine| engine.add_demonstrations(demos))
            .await?;
        self.store
            .insert_demonstrations(id, &bodies, &state)
            .await?;
        self.publish(id, engine, Reads::Changed);
        Ok((bodies.len(), duplicates))
    }

    /// Deletes one demonstration (or all) and rebuilds the maps without it.
    pub async fn delete_demonstrations(
        &self,
        id: i64,
        demo: Option<i64>,
    ) -> Result<u64, ServiceError> {
        let _guard = self.write(id).await?;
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
        self.publish(id, engine, Reads::Changed);
        Ok(deleted)
    }

    /// Replaces the team; refused while trials are pending.
    pub async fn set_team(
        &self,
        id: i64,
        species: Vec<SpeciesSpec>,
    ) -> Result<MissionRow, ServiceError> {
        let guard = self.write(id).await?;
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
        if &team == engine.team() {
            // The same team again: nothing changes (no new version, no new revision).
            return Ok(guard.row);
        }
        let team_json = json(&team);
        let (engine, state, ()) = self
            .change(engine, move |engine| engine.set_team(team))
            .await?;
        self.store
            .set_team(id, i64::from(engine.team_version()), &team_json, &state)
            .await?;
        self.publish(id, engine, Reads::Changed);
        self.mission(id).await
    }
}

/// Computes a model read (blocking work): the best believed allocation comes from the cache
/// when an earlier read of the same snapshot found it.
fn model_report(
    engine: &Mission,
    cache: &ReadCache,
    request: &ModelRequest,
    active: &[usize],
    tasks: &[String],
    selected: &[usize],
) -> Result<ModelReport, ServiceError> {
    let team = engine.team();
    let totals = team.totals();
    let points = &request.points;
    let x = nalgebra::DMatrix::from_fn(points.len(), active.len(), |i, k| {
        if request.normalised {
            points[i][k]
        } else {
            points[i][active[k]] / totals[active[k]]
        }
    });
    let mut out = Vec::with_capacity(selected.len());
    for &m in selected {
        let gp = engine.maps().gp(m);
        let (mean, std) = if points.is_empty() {
            (vec![], vec![])
        } else {
            engine.maps().predict(m, &x).map_err(MissionError::from)?
        };
        let h = gp.hyperparameters();
        out.push(TaskPosterior {
            task: tasks[m].clone(),
            observations: gp.n_observations(),
            signal_variance: h.signal_variance,
            length_scales: h.length_scales.clone(),
            noise_variance: h.noise_variance,
            mean,
            std,
        });
    }
    let known = cache.best.lock().expect("read cache lock").clone();
    let best = match known {
        Some(best) => best,
        None => {
            let (total, allocation) = engine.best_believed()?;
            let best = (total, allocation.rows().to_vec());
            *cache.best.lock().expect("read cache lock") = Some(best.clone());
            best
        }
    };
    Ok(ModelReport {
        traits: active
            .iter()
            .map(|&u| team.traits()[u].to_string())
            .collect(),
        tasks: out,
        best,
    })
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

/// Model query points: finite, and (as shares of the team totals) at most
/// [`limits::MAX_NORMALISED_POINT`] in magnitude, so that every kernel value stays finite.
fn check_points(request: &ModelRequest, team: &Team) -> Result<(), ServiceError> {
    let totals = team.totals();
    for (i, point) in request.points.iter().enumerate() {
        for (k, &v) in point.iter().enumerate() {
            let field = format!("points[{i}][{k}]");
            if !v.is_finite() {
                return Err(ServiceError::Invalid {
                    field,
                    reason: "must be a finite number".into(),
                });
            }
            let share = if request.normalised {
                v
            } else if totals[k] > 0.0 {
                v / totals[k]
            } else {
                0.0
            };
            if share.abs() > limits::MAX_NORMALISED_POINT {
                let unit = if request.normalised {
                    String::new()
                } else {
                    format!(" of the team total {:e}", totals[k])
                };
                return Err(ServiceError::Invalid {
                    field,
                    reason: format!(
                        "{v:e} is more than {:e} times{unit}; outside the range a map can be read at",
                        limits::MAX_NORMALISED_POINT
                    ),
                });
            }
        }
    }
    Ok(())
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
    crate::domain::limits::check_rewards(rewards, "rewards")?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A temporary directory removed on drop.
    struct Dir(std::path::PathBuf);

    impl Drop for Dir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    async fn service(tag: &str) -> (Missions, Dir) {
        let dir = std::env::temp_dir().join(format!(
            "cocoa-service-{tag}-{}-{}",
            std::process::id(),
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map_or(0, |d| d.subsec_nanos())
        ));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let store = Store::open(&dir.join("cocoa.db")).await.expect("store");
        (Missions::new(store, None), Dir(dir))
    }

    fn species(counts: [u32; 2]) -> Vec<SpeciesSpec> {
        vec![
            SpeciesSpec {
                name: "s1".into(),
                count: counts[0],
                traits: vec![1.0, 2.0],
            },
            SpeciesSpec {
                name: "s2".into(),
                count: counts[1],
                traits: vec![2.0, 0.5],
            },
        ]
    }

    fn mission() -> CreateMission {
        CreateMission {
            name: "cached".into(),
            tasks: vec!["a".into(), "b".into()],
            traits: vec!["speed".into(), "payload".into()],
            species: species([3, 2]),
            strategy: StrategySpec::Random,
            horizon: 50,
            seed: 7,
            max_pending: 1,
        }
    }

    /// Rewards that depend on the allocation, so that the maps learn something.
    fn rewards(trial: &TrialRow) -> Vec<f64> {
        let rows: Vec<Vec<u32>> = serde_json::from_str(&trial.allocation).expect("allocation");
        rows.iter()
            .enumerate()
            .map(|(m, r)| f64::from(r[0]) * (1.0 + m as f64) + 0.5 * f64::from(r[1]))
            .collect()
    }

    async fn cycle(missions: &Missions, id: i64) {
        let (trial, created) = missions.ask(id).await.expect("ask");
        assert!(created);
        let r = rewards(&trial);
        missions
            .observe(id, trial.number, r)
            .await
            .expect("observe");
    }

    fn grid() -> ModelRequest {
        ModelRequest {
            points: vec![vec![0.0, 0.0], vec![3.0, 4.0], vec![7.0, 7.0]],
            normalised: false,
            task: None,
        }
    }

    /// The same read from a service that has cached nothing.
    async fn uncached(missions: &Missions, id: i64, request: ModelRequest) -> ModelReport {
        let fresh = Missions::new(missions.store().clone(), None);
        let report = fresh.model(id, request).await.expect("fresh model");
        assert_eq!(fresh.model_computations(), 1);
        (*report).clone()
    }

    #[tokio::test]
    async fn model_reads_are_answered_from_the_snapshot_until_the_maps_change() {
        let (missions, _dir) = service("reads").await;
        let id = missions.create(mission()).await.expect("create").id;
        for _ in 0..3 {
            cycle(&missions, id).await;
        }
        let first = missions.model(id, grid()).await.expect("model");
        assert_eq!(missions.model_computations(), 1);
        assert_eq!(first.tasks.len(), 2);
        assert_eq!(first.tasks[0].observations, 3);
        assert_eq!(first.best.1.len(), 2, "one row per task");
        let again = missions.model(id, grid()).await.expect("model");
        assert!(
            Arc::ptr_eq(&first, &again),
            "the same read is not computed twice"
        );
        assert_eq!(missions.model_computations(), 1);

        // Another read of the same snapshot is computed, and only the task asked for.
        let other = ModelRequest {
            points: vec![vec![0.5, 0.5]],
            normalised: true,
            task: Some("b".into()),
        };
        let b = missions.model(id, other.clone()).await.expect("model");
        assert_eq!(missions.model_computations(), 2);
        assert_eq!(b.tasks.len(), 1);
        assert_eq!(b.tasks[0].task, "b");
        assert_eq!(b.best, first.best, "one best allocation per snapshot");

        // A suggestion leaves the maps as they were: still answered from the cache.
        let (pending, created) = missions.ask(id).await.expect("ask");
        assert!(created);
        let after_ask = missions.model(id, grid()).await.expect("model");
        assert!(Arc::ptr_eq(&first, &after_ask));
        assert_eq!(missions.model_computations(), 2);
        assert_eq!(*after_ask, uncached(&missions, id, grid()).await);

        // An observation changes them: the next read is computed from the new snapshot.
        let r = rewards(&pending);
        missions
            .observe(id, pending.number, r)
            .await
            .expect("observe");
        let after_observe = missions.model(id, grid()).await.expect("model");
        assert_eq!(missions.model_computations(), 3);
        assert_eq!(after_observe.tasks[0].observations, 4);
        assert_ne!(after_observe.tasks[0].mean, first.tasks[0].mean);
        assert_eq!(*after_observe, uncached(&missions, id, grid()).await);
        let b_now = missions.model(id, other.clone()).await.expect("model");
        assert_eq!(missions.model_computations(), 4);
        assert_eq!(*b_now, uncached(&missions, id, other).await);
    }

    #[tokio::test]
    async fn every_write_that_changes_the_maps_or_the_team_empties_the_cache() {
        let (missions, _dir) = service("writes").await;
        let id = missions.create(mission()).await.expect("create").id;
        cycle(&missions, id).await;
        let mut computed = 0;
        let mut read = async |missions: &Missions| {
            let report = missions.model(id, grid()).await.expect("model");
            computed += 1;
            assert_eq!(
                missions.model_computations(),
                computed,
                "read after a write computed anew"
            );
            assert_eq!(*report, uncached(missions, id, grid()).await);
            report
        };
        let before = read(&missions).await;

        missions
            .external(id, vec![vec![2, 0], vec![1, 2]], vec![2.0, 3.0])
            .await
            .expect("external");
        let external = read(&missions).await;
        assert_eq!(
            external.tasks[0].observations,
            before.tasks[0].observations + 1
        );

        let demo = DemonstrationSpec {
            traits: vec!["speed".into(), "payload".into()],
            species: species([1, 1]),
            allocation: vec![vec![1, 0], vec![0, 1]],
            rewards: vec![1.0, 0.5],
        };
        let (added, _) = missions
            .add_demonstrations(id, vec![demo])
            .await
            .expect("demonstrations");
        assert_eq!(added, 1);
        let demonstrated = read(&missions).await;
        assert_ne!(demonstrated.tasks[0].mean, external.tasks[0].mean);

        missions
            .delete_demonstrations(id, None)
            .await
            .expect("delete demonstrations");
        let undemonstrated = read(&missions).await;
        assert_ne!(undemonstrated.tasks[0].mean, demonstrated.tasks[0].mean);

        missions
            .set_team(id, species([1, 1]))
            .await
            .expect("set team");
        let smaller = read(&missions).await;
        let (_, rows) = smaller.best.clone();
        for s in 0..2 {
            let used: u32 = rows.iter().map(|r| r[s]).sum();
            assert!(used <= 1, "the best allocation fits the new team: {rows:?}");
        }
    }

    #[tokio::test]
    async fn model_reads_wait_for_the_writes_in_flight_but_not_for_ever() {
        let (missions, _dir) = service("yield").await;
        let id = missions.create(mission()).await.expect("create").id;
        cycle(&missions, id).await;
        let write = missions.writing();
        let read = missions.model(id, grid());
        tokio::pin!(read);
        assert!(
            tokio::time::timeout(READ_YIELD / 5, &mut read)
                .await
                .is_err(),
            "the read waits while a write is in flight"
        );
        drop(write);
        tokio::time::timeout(std::time::Duration::from_secs(30), &mut read)
            .await
            .expect("the read goes on once the write is done")
            .expect("model");
        // A write that never ends delays a read by READ_YIELD at most (plus its own work).
        let _stuck = missions.writing();
        let start = Instant::now();
        let other = ModelRequest {
            task: Some("a".into()),
            ..grid()
        };
        tokio::time::timeout(
            std::time::Duration::from_secs(30),
            missions.model(id, other),
        )
        .await
        .expect("the read is not starved")
        .expect("model");
        assert!(start.elapsed() >= READ_YIELD);
    }

    #[tokio::test]
    async fn requests_to_missing_missions_leave_no_lock_behind() {
        let (missions, _dir) = service("slots").await;
        let id = missions.create(mission()).await.expect("create").id;
        cycle(&missions, id).await;
        assert_eq!(missions.slots(), 1);
        for ghost in [id + 1, id + 2, i64::MAX] {
            assert!(matches!(
                missions.ask(ghost).await,
                Err(ServiceError::NotFound { .. })
            ));
            assert!(matches!(
                missions.observe(ghost, 1, vec![1.0, 2.0]).await,
                Err(ServiceError::NotFound { .. })
            ));
            assert!(matches!(
                missions.abandon(ghost, 1).await,
                Err(ServiceError::NotFound { .. })
            ));
            assert!(matches!(
                missions.delete(ghost).await,
                Err(ServiceError::NotFound { .. })
            ));
            assert!(matches!(
                missions.model(ghost, grid()).await,
                Err(ServiceError::NotFound { .. })
            ));
        }
        assert_eq!(missions.slots(), 1, "only the real mission holds a slot");
        missions.delete(id).await.expect("delete");
        assert_eq!(missions.slots(), 0);
    }

    #[tokio::test]
    async fn engine_jobs_stop_when_their_request_goes_and_release_their_permit_only_then() {
        let (missions, _dir) = service("jobs").await;
        let started = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let flag = started.clone();
        let job = missions.jobs.run(move || {
            flag.store(true, std::sync::atomic::Ordering::SeqCst);
            // Busy engine work that checks the ambient token, as the engine's loops do.
            loop {
                crate::cancel::check()?;
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            #[allow(unreachable_code)]
            Ok(())
        });
        let result = tokio::time::timeout(std::time::Duration::from_millis(300), job).await;
        assert!(result.is_err(), "the job runs until its request goes");
        assert!(started.load(std::sync::atomic::Ordering::SeqCst));
        // The request future was dropped: the job stops within a few checks.
        let start = Instant::now();
        while missions.engine_jobs_running() > 0 {
            assert!(
                start.elapsed() < std::time::Duration::from_millis(500),
                "the job stops"
            );
            tokio::time::sleep(std::time::Duration::from_millis(5)).await;
        }
        assert_eq!(
            missions.jobs.permits.available_permits(),
            std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get),
            "the permit came back once the job ended"
        );
        // A shut-down service refuses new work with a cancellation.
        missions.shutdown();
        let refused = missions.jobs.run(|| Ok(())).await;
        assert!(matches!(
            refused,
            Err(ServiceError::Cancelled(Cancelled::Requested))
        ));
    }

    #[tokio::test]
    async fn engine_jobs_past_their_deadline_are_cancelled() {
        let dir =
            std::env::temp_dir().join(format!("cocoa-service-deadline-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("temp dir");
        let store = Store::open(&dir.join("cocoa.db")).await.expect("store");
        let missions = Missions::with_limits(
            store,
            None,
            Limits {
                engine_timeout: std::time::Duration::from_millis(100),
            },
        );
        let start = Instant::now();
        let out: Result<(), ServiceError> = missions
            .jobs
            .run(|| {
                loop {
                    crate::cancel::check()?;
                    std::thread::sleep(std::time::Duration::from_millis(1));
                }
            })
            .await;
        assert!(matches!(
            out,
            Err(ServiceError::Cancelled(Cancelled::Deadline))
        ));
        assert!(start.elapsed() < std::time::Duration::from_secs(2));
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[tokio::test]
    async fn model_reads_are_checked_against_the_snapshot() {
        let (missions, _dir) = service("checks").await;
        let id = missions.create(mission()).await.expect("create").id;
        let wrong = ModelRequest {
            points: vec![vec![1.0, 2.0], vec![1.0]],
            normalised: false,
            task: None,
        };
        match missions.model(id, wrong).await {
            Err(ServiceError::Invalid { field, .. }) => assert_eq!(field, "points[1]"),
            other => panic!("expected invalid points, got {other:?}"),
        }
        let unknown = ModelRequest {
            task: Some("c".into()),
            ..grid()
        };
        match missions.model(id, unknown).await {
            Err(ServiceError::Invalid { field, .. }) => assert_eq!(field, "task"),
            other => panic!("expected an unknown task, got {other:?}"),
        }
        assert!(matches!(
            missions.model(id + 1, grid()).await,
            Err(ServiceError::NotFound { .. })
        ));
        assert_eq!(missions.model_computations(), 0);
    }
}

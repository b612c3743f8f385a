//! The application layer of the daemon: the database as the source of truth, one writer per
//! mission, the engine computed off the async executor, view-ready records out.
//!
//! Every write to a mission takes that mission's writer lock (`cells`) and opens a write to it
//! in the store (which, on a database several daemons share, holds the mission's lock in the
//! database until it commits), computes on a copy of the engine at the mission's revision in a
//! blocking job (`jobs`), stores the record and the engine's head and changed arms in one
//! transaction, and only then publishes the new engine as the mission's snapshot.
//! Reads use the snapshot (or the database) and never take a writer lock; model reads have a
//! pool and a cache of their own (`reads`). A crash at any point leaves the last committed
//! state, from which the next suggestion is the one the uninterrupted process would have made.
//!
//! The business rules are per resource: missions (create, read, list, delete, the
//! team), trials (ask, observe, abandon, external) and demonstrations. What comes out is typed
//! records ([`crate::store`]'s, decoded once) with the labels they are shown with; the HTTP
//! layer never reaches the store.

mod cells;
mod demonstrations;
mod error;
mod factor_cache;
mod jobs;
mod missions;
mod reads;
mod trials;

#[cfg(test)]
mod tests;

use std::sync::Arc;

use crate::mission::{EngineHead, EngineRecord, Mission, MissionError};
use crate::store::{EngineWrite, MissionRecord, MissionWrite, Store};
use crate::strategy::ArmChanges;

use cells::{Cells, Reads, Snapshot};
use jobs::Jobs;

pub use error::ServiceError;
pub use factor_cache::{FactorCache, Saved};
pub use jobs::Limits;
pub use missions::{CreateMission, MissionDetail, MissionListing};
pub use reads::{BestBelieved, ModelReport, ModelRequest, TaskPosterior};
pub use trials::{Labelled, Labels, TrialList};

pub use crate::store::{DemonstrationRecord, TeamRecord, TrialFilter, TrialRecord};

/// Time spent computing suggestions, for the metrics.
pub trait SuggestTimer: Send + Sync {
    fn observe(&self, seconds: f64);
}

/// Missions, their engines and their storage.
pub struct Missions {
    store: Store,
    cells: Cells,
    timer: Option<Arc<dyn SuggestTimer>>,
    /// Engine jobs of the writers: one per core.
    jobs: Jobs,
    /// Read-side jobs: one core fewer than the machine has (at least one). Both pools share
    /// one root token, which cancels every engine job at shutdown.
    read_jobs: Jobs,
    /// Model reads computed (not answered from a cache).
    model_computations: Arc<std::sync::atomic::AtomicU64>,
    /// Where loaded engines' factors are kept across a graceful restart, if anywhere.
    factor_cache: std::sync::OnceLock<FactorCache>,
}

/// An open write to one mission: the store's write (its record as read under the locks, and on
/// a shared database the database's lock), this process's writer lock, and the in-flight count.
/// A store write consumes `store`; the locks are held until the guard goes, after the new
/// engine is published.
struct WriteGuard<'a> {
    store: MissionWrite,
    _writer: tokio::sync::OwnedMutexGuard<()>,
    _writing: cells::Writing<'a>,
}

impl WriteGuard<'_> {
    fn mission(&self) -> &MissionRecord {
        self.store.mission()
    }
}

/// An engine changed by a write, with what the write stores of it.
struct Changed<R> {
    engine: Mission,
    head: EngineHead,
    arms: ArmChanges,
    out: R,
}

impl<R> Changed<R> {
    fn write(&self) -> EngineWrite<'_> {
        EngineWrite {
            head: &self.head,
            arms: &self.arms,
        }
    }
}

fn not_found(id: i64) -> ServiceError {
    ServiceError::not_found(format!("mission {id}"))
}

impl Missions {
    pub fn new(store: Store, timer: Option<Arc<dyn SuggestTimer>>) -> Self {
        Self::with_limits(store, timer, Limits::default())
    }

    pub fn with_limits(store: Store, timer: Option<Arc<dyn SuggestTimer>>, limits: Limits) -> Self {
        let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
        let root = crate::cancel::Cancel::new();
        Missions {
            store,
            cells: Cells::default(),
            timer,
            jobs: Jobs::new(cores, root.clone(), limits.engine_timeout),
            read_jobs: Jobs::new(cores.saturating_sub(1).max(1), root, limits.engine_timeout),
            model_computations: Arc::default(),
            factor_cache: std::sync::OnceLock::new(),
        }
    }

    /// Keeps loaded engines' factors in `cache` across graceful restarts (see
    /// [`FactorCache`]); set once, before serving.
    pub fn use_factor_cache(&self, cache: FactorCache) {
        let _ = self.factor_cache.set(cache);
    }

    /// Writes the factors of the engines held now to the factor cache (if one is set), largest
    /// first, until `deadline`: the last step of a graceful shutdown, after the engine jobs
    /// are cancelled and the connections drained.
    pub async fn save_factors(&self, deadline: std::time::Instant) -> Saved {
        let Some(cache) = self.factor_cache.get().cloned() else {
            return Saved::default();
        };
        let engines = self.cells.loaded();
        let job =
            tokio::task::spawn_blocking(move || factor_cache::save_all(&cache, engines, deadline));
        match tokio::time::timeout_at(deadline.into(), job).await {
            Ok(Ok(saved)) => saved,
            _ => Saved::default(),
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

    /// A cheap round trip to the database, for health checks.
    pub async fn ping(&self) -> Result<(), ServiceError> {
        Ok(self.store.ping().await?)
    }

    /// Model reads computed so far (those answered from a snapshot's cache are not counted).
    #[cfg(test)]
    fn model_computations(&self) -> u64 {
        self.model_computations
            .load(std::sync::atomic::Ordering::Relaxed)
    }

    #[cfg(test)]
    fn store(&self) -> &Store {
        &self.store
    }

    /// Opens a write to an existing mission: counts it as in flight, takes the mission's writer
    /// lock and opens the store's write (which reads the mission's record, on a shared database
    /// under the database's lock on it). A mission this process has no cell for is looked up
    /// first, so that a missing one never gets a cell.
    async fn write(&self, id: i64) -> Result<WriteGuard<'_>, ServiceError> {
        let writing = self.cells.writing();
        let cell = match self.cells.get(id) {
            Some(cell) => cell,
            None => {
                self.store.mission(id).await?.ok_or_else(|| not_found(id))?;
                self.cells.get_or_make(id)
            }
        };
        let writer = cell.writer.clone().lock_owned().await;
        match self.store.lock_mission(id).await {
            Ok(Some(store)) => Ok(WriteGuard {
                store,
                _writer: writer,
                _writing: writing,
            }),
            missing => {
                drop(writer);
                self.cells.forget(id, &cell);
                Err(missing.map_or_else(ServiceError::from, |_| not_found(id)))
            }
        }
    }

    /// The engine at the revision the write found the mission at: the one held in memory if it
    /// is at that revision, else rebuilt from the record as the write reads it (another daemon
    /// moved the mission on, or this one has not loaded it yet).
    async fn engine_for(&self, guard: &mut WriteGuard<'_>) -> Result<Arc<Mission>, ServiceError> {
        let (id, revision) = (guard.mission().id, guard.mission().revision);
        if let Some(snapshot) = self.cells.snapshot(id)
            && snapshot.revision == revision
        {
            return Ok(snapshot.engine);
        }
        let stored = guard.store.engine().await?;
        let engine = Arc::new(self.restore(id, stored.record).await?);
        self.cells.keep_loaded(id, engine.clone(), stored.revision);
        Ok(engine)
    }

    /// The engine as last committed with its read cache: the one held in memory (on a shared
    /// database, only if it is at the mission's revision), else rebuilt from the database.
    async fn snapshot(&self, id: i64) -> Result<Snapshot, ServiceError> {
        if let Some(snapshot) = self.cells.snapshot(id) {
            if !self.store.shared() {
                return Ok(snapshot);
            }
            match self.store.revision(id).await? {
                Some(revision) if revision == snapshot.revision => return Ok(snapshot),
                Some(_) => {}
                None => return Err(not_found(id)),
            }
        }
        let stored = self.store.engine(id).await?.ok_or_else(|| not_found(id))?;
        let engine = self.restore(id, stored.record).await?;
        Ok(self
            .cells
            .keep_loaded(id, Arc::new(engine), stored.revision))
    }

    /// Rebuilds the engine of mission `id` from its record, off the executor, with the factors
    /// the factor cache holds for it when they match.
    async fn restore(&self, id: i64, record: EngineRecord) -> Result<Mission, ServiceError> {
        let cache = self.factor_cache.get().cloned();
        self.jobs
            .run(move || {
                let factors = cache.and_then(|c| c.take(id, &record)).unwrap_or_default();
                // A record that does not rebuild is the database's fault, never the client's.
                let (engine, taken) =
                    Mission::restore_with_factors(record, factors).map_err(|e| {
                        match e.cancelled() {
                            Some(c) => ServiceError::Cancelled(c),
                            None => ServiceError::Engine(e),
                        }
                    })?;
                if taken > 0 {
                    tracing::debug!(
                        mission = id,
                        factors = taken,
                        "engine rebuilt with cached factors"
                    );
                }
                Ok(engine)
            })
            .await
    }

    /// Applies `change` to a copy of the engine, off the executor; returns the changed engine,
    /// what the write stores of it, and what `change` returned. Nothing is published or stored
    /// here.
    async fn change<R: Send + 'static>(
        &self,
        engine: Arc<Mission>,
        change: impl FnOnce(&mut Mission) -> Result<R, MissionError> + Send + 'static,
    ) -> Result<Changed<R>, ServiceError> {
        self.jobs
            .run(move || {
                let mut changed = (*engine).clone();
                let out = change(&mut changed)?;
                Ok(Changed {
                    head: changed.head(),
                    arms: changed.arm_changes(&engine),
                    engine: changed,
                    out,
                })
            })
            .await
    }

    fn publish(&self, id: i64, engine: Mission, reads: Reads, revision: i64) {
        self.cells.publish(id, engine, reads, revision);
    }
}

//! Model reads (`GET /model`): the maps at given points and the best believed allocation,
//! computed off the executor in the read pool from the engine as last committed, and cached
//! with the snapshot they were computed from (see [`ReadCache`]).
//!
//! A read job starts once no write is in flight, or after [`READ_YIELD`](super::cells::READ_YIELD) (a steady stream of
//! writes delays reads but never stops them). Every write that changes the maps or the team
//! publishes a snapshot with an empty cache, so no read after a write is answered from before
//! it.

use std::sync::{Arc, Mutex};

use super::cells::Snapshot;
use super::{Missions, ServiceError};
use crate::domain::{Team, limits};
use crate::mission::{Mission, MissionError};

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

/// Model reports kept per snapshot (the most recent), and the most points one may hold.
const CACHED_REPORTS: usize = 32;
const CACHED_POINTS: usize = 4096;

/// A model read's identity within one snapshot: the selected tasks, the space and the points
/// (by their bits, so that only the very same inputs share an answer).
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct ModelKey {
    tasks: Vec<usize>,
    normalised: bool,
    width: usize,
    points: Vec<u64>,
}

/// Results of reads computed from a snapshot, shared by the snapshots with the same maps and
/// team (a suggestion changes neither).
#[derive(Default)]
pub(super) struct ReadCache {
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

impl Missions {
    /// The maps at the requested points and the best believed allocation, from the engine as
    /// last committed. Answered from the snapshot's cache when the same read was computed from
    /// it; else computed off the executor in the read pool.
    pub async fn model(
        &self,
        id: i64,
        request: ModelRequest,
    ) -> Result<Arc<ModelReport>, ServiceError> {
        let Snapshot { engine, reads, .. } = self.snapshot(id).await?;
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
        self.cells.yield_to_writers().await;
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

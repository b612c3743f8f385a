//! CMTAB: concurrent zooming over task-trait matrices with a UCB rule, as the paper's
//! reference code runs it (the `paper` preset), generalised to any number of tasks, species and
//! traits, with the reference code's bugs fixed.
//!
//! - Coarse set `Y_D`: per trait, the `M`-tuples of values `k / d` (`k >= 1`, `d` coarse
//!   intervals) with `sum_m k_m <= d`; `Y_D` is their product over traits (`|Y_D| = C(d, M)^U`,
//!   `10^U` for the paper's `M = 3, d = 5`). Each element whose target a strict (covering)
//!   projection can meet becomes a ball: centre `C`, radius `r = 0.25`, pulls `n = 0`.
//! - Neighbourhood of a ball: per task the lattice points (step 0.02, clamped to the margins of
//!   `Y_D`) nearest to `c_m`, `c_m +- r 1`, `c_m +- r/2 1`; all combinations over tasks whose
//!   per-trait sums stay `<= 1` (checked on integer lattice indices, so exactly).
//! - Index: `I_b(P) = 2 r_b + sum_m mu'_m(p_m) + 0.1 beta_i sd'_m(p_m)`, `zeta_b = max_P I_b(P)`;
//!   `mu'`, `sd'` are divided by their per-task maxima over the points scored this step (the
//!   reference takes the maxima over its whole prediction grid, `21^U` points a task and a
//!   step; `rescale_over = grid` does that, at about ten times the cost of a step).
//! - Pull: projection of the selected target; `n += 1`, children at `C +- (r_old + r(n))/2`
//!   (inside the margins and strictly projectable, i.e. some allocation covers them),
//!   `r = r(n)`, with `r(n) = sqrt(2 log10(T) / (100 (n+1)))`. When no allocation covers the
//!   target the paper drops the coverage constraint and takes the nearest allocation
//!   (`projection = fallback`, the default, as the reference's other three copies effectively
//!   do); the reference's numerical no-prior copy instead failed the pull and deactivated the
//!   ball (`projection = strict`): with the reference's phantom-only GP its first choices are
//!   the largest-trait targets, which an integer team almost never covers, and on several
//!   paper teams every ball dies that way before the first sample.
//! - Stop rule: a ball with `0 < r <= 0.035`, the horizon, or no active ball left, starts the
//!   final phase: UCB over the allocations whose normalised aggregate lies within
//!   `k * 0.035` of the best observed one (`k = 1.0, 1.1, ...` until non-empty). It enumerates
//!   a task's species box, so teams whose box exceeds [`FINAL_MAX_BOX_ROWS`] rows are refused
//!   there with an error instead of exhausting memory.
//!
//! Every long loop (the coarse set's projections, the balls of a selection and their
//! neighbourhood combinations, the final phase's box) polls the cancellation token
//! ([`crate::cancel`]) and stops with [`StrategyError::Cancelled`].
//!
//! Bugs of the reference fixed here: the final phase keeps learning (the maps are refit and
//! re-predicted every trial), its box includes allocations with idle species and never divides
//! by zero, and a run whose balls are all deactivated moves to the final phase instead of
//! re-pulling a dead ball.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, PoisonError};

use nalgebra::DMatrix;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::common::{
    EXACT_MAX_ROWS, TRANSFER_STEPS, allowed_search, believed_best, beta_schedule, box_aggregates,
    maximise_over_allocations, none_allowed, project, projectable, transfer_starts, zooming_radius,
};
use super::{
    Arm, ArmChanges, Context, Observation, Proposal, SearchCache, Strategy, StrategyError,
    list_changes,
};
use crate::cancel::{self, Cancelled};
use crate::domain::Allocation;
use crate::model::MapConfig;
use crate::solver::constrained::AllowedSearch;
use crate::solver::{CoverPolicy, box_row_count, box_rows};

/// Every constant of CMTAB; the defaults are the reference code's (`paper` preset).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CmtabOptions {
    /// Coarse intervals `d` per trait axis of `Y_D` (values `k/d`, `k >= 1`).
    pub coarse_intervals: u32,
    /// Lattice step of neighbourhood points.
    pub lattice_step: f64,
    /// `delta` of the `beta` schedule.
    pub delta: f64,
    /// `d` of the `beta` schedule.
    pub beta_d: f64,
    /// Multiplier of `beta * sd'` in the index (the reference's 0.1).
    pub beta_weight: f64,
    /// Multiplier of the radius in the index (the reference's 2; the paper writes `M`).
    pub radius_weight: f64,
    /// Radius of a never-pulled ball.
    pub initial_radius: f64,
    /// The `1/100` inside the radius formula.
    pub radius_scale: f64,
    /// Stop the zooming loop once a ball's radius is at most this.
    pub radius_limit: f64,
    /// First box scale `k` of the final phase and its increment.
    pub final_box_start: f64,
    pub final_box_step: f64,
    /// At most this many candidate allocations in the final phase (first found in a fixed order).
    pub final_max_candidates: usize,
    /// Rescale means and deviations by their per-task maxima (the reference does).
    pub rescale: bool,
    /// Where those maxima are taken: over the whole lattice of the margins (`grid`, the
    /// reference code's choice: `(1/step)^U`-ish points predicted every step) or over the points
    /// scored this step (`candidates`, much cheaper).
    pub rescale_over: RescaleOver,
    /// What a pull does when no allocation covers its target: `fallback` (the paper's rule:
    /// drop the coverage constraint and take the nearest allocation; the reference code's other
    /// copies shrink the coverage instead, to the same effect) or `strict` (the numerical
    /// no-prior copy: the pull fails and the ball is deactivated).
    pub projection: Projection,
    /// After demonstrations arrive or the team changes, and when the maps then know something
    /// (a prior from demonstrations or online data), deploy the allocation they believe best
    /// (posterior mean maximised over the allocations) once before zooming on. Not in the paper
    /// (its demonstrations only seed the GP data); without demonstrations or team changes it
    /// never fires.
    pub believed_start: bool,
    /// How the maps are kept.
    pub maps: MapConfig,
}

/// See [`CmtabOptions::projection`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Projection {
    Fallback,
    Strict,
}

impl Default for CmtabOptions {
    fn default() -> Self {
        CmtabOptions {
            coarse_intervals: 5,
            lattice_step: 0.02,
            delta: 0.8,
            beta_d: 5.0,
            beta_weight: 0.1,
            radius_weight: 2.0,
            initial_radius: 0.25,
            radius_scale: 0.01,
            radius_limit: 0.035,
            final_box_start: 1.0,
            final_box_step: 0.1,
            final_max_candidates: 20_000,
            rescale: true,
            rescale_over: RescaleOver::Candidates,
            projection: Projection::Fallback,
            believed_start: true,
            maps: MapConfig::paper(),
        }
    }
}

/// Where CMTAB takes the maxima it rescales by.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum RescaleOver {
    Grid,
    Candidates,
}

/// A zooming arm over task-trait matrices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Ball {
    /// Centre, tasks x active traits, row-major.
    pub center: Vec<f64>,
    pub radius: f64,
    pub pulls: u32,
    /// Per task, the distinct lattice points (integer indices) of the neighbourhood (shared
    /// between copies of the state: it is replaced, never changed in place).
    pub neighbourhood: Arc<Vec<Vec<Vec<i32>>>>,
}

impl Ball {
    pub fn active(&self) -> bool {
        self.radius > 0.0
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
enum Phase {
    Zoom,
    Final {
        /// Shared between copies of the state (built once, never changed: a copy per ask would
        /// cost thousands of allocations).
        candidates: Arc<Vec<Allocation>>,
        /// What the candidates were built from (absent in states written before it was kept).
        #[serde(default)]
        basis: Option<FinalBasis>,
    },
}

/// The inputs the final phase's candidates derive from (with the team and the record): the
/// number of observations then (the best of them centres the box) and the robots available.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FinalBasis {
    pub history_len: usize,
    pub available: Vec<u32>,
}

/// CMTAB's state as the engine head keeps it: everything but the balls (stored as arms, see
/// [`crate::strategy::Arm`]) and what derives from them and the record (the balls'
/// neighbourhoods, the final phase's candidates).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CmtabHead {
    frame: Option<Frame>,
    /// `None` while zooming; the final phase's basis otherwise.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    final_basis: Option<FinalBasis>,
    iteration: usize,
    believed_due: bool,
}

/// The zooming state without its balls.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Frame {
    n_tasks: usize,
    dim: usize,
    lo: i32,
    hi: i32,
    one: i32,
    coarse_size: usize,
}

/// The zooming state, built from the team on the first proposal.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Zooming {
    pub n_tasks: usize,
    pub dim: usize,
    /// Lattice index range `[lo, hi]` of the margins of `Y_D`.
    pub lo: i32,
    pub hi: i32,
    /// Lattice index of the value 1 (the column-sum bound).
    pub one: i32,
    pub balls: Vec<Ball>,
    /// Size of `Y_D` before the projection filter.
    pub coarse_size: usize,
}

/// CMTAB's state.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Cmtab {
    options: CmtabOptions,
    zooming: Option<Zooming>,
    phase: Phase,
    /// Loop iterations so far (failed pulls included), the index of `beta`.
    iteration: usize,
    /// A believed-best start is due (see [`CmtabOptions::believed_start`]).
    #[serde(default)]
    believed_due: bool,
}

impl Cmtab {
    pub fn new(options: CmtabOptions) -> Self {
        Cmtab {
            options,
            zooming: None,
            phase: Phase::Zoom,
            iteration: 0,
            believed_due: false,
        }
    }

    pub fn zooming(&self) -> Option<&Zooming> {
        self.zooming.as_ref()
    }

    pub fn in_final_phase(&self) -> bool {
        matches!(self.phase, Phase::Final { .. })
    }

    pub fn iteration(&self) -> usize {
        self.iteration
    }

    fn radius(&self, pulls: u32, horizon: usize) -> f64 {
        zooming_radius(
            pulls,
            horizon,
            self.options.initial_radius,
            self.options.radius_scale,
        )
    }

    /// The initial zooming state for `ctx`: built once per process for each team (its active
    /// traits and totals, the robots available) and coarse-set options, and copied from then on
    /// (the cache is bounded, in memory only, and shared by concurrent first proposals).
    pub fn setup(&mut self, ctx: &Context) -> Result<(), StrategyError> {
        let slot = setup_slot(SetupKey::new(ctx, &self.options));
        let mut built = slot.lock().unwrap_or_else(PoisonError::into_inner);
        let zooming = match built.as_ref() {
            Some(zooming) => zooming.clone(),
            None => {
                let zooming = build_zooming(ctx, &self.options)?;
                *built = Some(zooming.clone());
                zooming
            }
        };
        self.zooming = Some(zooming);
        Ok(())
    }

    fn zoom_step(&mut self, ctx: &Context) -> Result<Option<Result<Proposal, ()>>, StrategyError> {
        // Returns Some(Ok(proposal)) on a successful pull, Some(Err(())) on a failed pull,
        // None when the zooming loop is over.
        let zooming = self.zooming.as_ref().expect("set up");
        if self.iteration >= ctx.horizon
            || zooming
                .balls
                .iter()
                .any(|b| b.radius > 0.0 && b.radius <= self.options.radius_limit)
        {
            return Ok(None);
        }
        let beta = beta_schedule(
            self.iteration,
            ctx.horizon,
            self.options.delta,
            self.options.beta_d,
        );
        let Some((b, target)) = self.select(ctx, beta)? else {
            return Ok(None);
        };
        self.iteration += 1;
        let step = self.options.lattice_step;
        let zooming = self.zooming.as_ref().expect("set up");
        let target_values: Vec<f64> = target.iter().map(|&k| k as f64 * step).collect();
        let target_matrix = DMatrix::from_row_slice(zooming.n_tasks, zooming.dim, &target_values);
        let cover = match self.options.projection {
            Projection::Fallback => CoverPolicy::Prefer,
            Projection::Strict => CoverPolicy::Require,
        };
        let allocation = project(ctx, &target_matrix, cover)?;
        // Pull the ball: count it, spawn children from its current radius, then update it.
        let old = zooming.balls[b].clone();
        let pulls = old.pulls + 1;
        let new_radius = self.radius(pulls, ctx.horizon);
        let shift = (old.radius + new_radius) / 2.0;
        let mut children = Vec::new();
        for sign in [1.0, -1.0] {
            let center: Vec<f64> = old.center.iter().map(|c| c + sign * shift).collect();
            let lo = zooming.lo as f64 * step - 1e-12;
            let hi = zooming.hi as f64 * step + 1e-12;
            if center.iter().all(|&c| c >= lo && c <= hi) {
                let matrix = DMatrix::from_row_slice(zooming.n_tasks, zooming.dim, &center);
                if projectable(ctx, &matrix)? {
                    let neighbourhood = Arc::new(neighbourhood(&center, new_radius, zooming, step));
                    children.push(Ball {
                        center,
                        radius: new_radius,
                        pulls: 0,
                        neighbourhood,
                    });
                }
            }
        }
        let zooming = self.zooming.as_mut().expect("set up");
        zooming.balls.extend(children);
        let ball = &mut zooming.balls[b];
        ball.pulls = pulls;
        match allocation {
            Some(allocation) => {
                ball.radius = new_radius;
                let center = ball.center.clone();
                let neighbourhood = neighbourhood(&center, new_radius, zooming, step);
                zooming.balls[b].neighbourhood = Arc::new(neighbourhood);
                Ok(Some(Ok(Proposal {
                    allocation,
                    target: Some(rows(&target_values, zooming.n_tasks, zooming.dim)),
                    reason: "zoom".into(),
                })))
            }
            None => {
                // A dead ball is never scored: its neighbourhood goes too (as on a restore).
                ball.radius = 0.0;
                ball.neighbourhood = Arc::default();
                Ok(Some(Err(())))
            }
        }
    }

    /// The selected ball and its best neighbourhood combination (lattice indices, row-major).
    fn select(&self, ctx: &Context, beta: f64) -> Result<Option<(usize, Vec<i32>)>, StrategyError> {
        let zooming = self.zooming.as_ref().expect("set up");
        let (m, dim) = (zooming.n_tasks, zooming.dim);
        let step = self.options.lattice_step;
        // Distinct points per task over the active balls.
        let mut ids: Vec<HashMap<Vec<i32>, usize>> = vec![HashMap::new(); m];
        let mut points: Vec<Vec<Vec<i32>>> = vec![Vec::new(); m];
        for ball in zooming.balls.iter().filter(|b| b.active()) {
            for task in 0..m {
                for p in &ball.neighbourhood[task] {
                    if !ids[task].contains_key(p) {
                        ids[task].insert(p.clone(), points[task].len());
                        points[task].push(p.clone());
                    }
                }
            }
        }
        if points.iter().any(Vec::is_empty) {
            return Ok(None);
        }
        let scores = self.task_scores(ctx, &points, step, beta)?;
        let mut best: Option<(f64, usize, Vec<i32>)> = None;
        let mut visits = 0u32;
        for (b, ball) in zooming.balls.iter().enumerate().filter(|(_, b)| b.active()) {
            cancel::check()?;
            let bonus = self.options.radius_weight * ball.radius;
            // Depth-first over tasks with exact integer column sums.
            let mut chosen: Vec<&Vec<i32>> = Vec::with_capacity(m);
            let mut sums = vec![0i32; dim];
            let mut ball_best: Option<(f64, Vec<i32>)> = None;
            combos(
                &ball.neighbourhood,
                0,
                &mut chosen,
                &mut sums,
                zooming.one,
                &mut |chosen| {
                    visits = visits.wrapping_add(1);
                    if visits.is_multiple_of(COMBO_CHECK_EVERY) {
                        cancel::check()?;
                    }
                    let value: f64 = chosen
                        .iter()
                        .enumerate()
                        .map(|(task, p)| scores[task][ids[task][*p]])
                        .sum::<f64>()
                        + bonus;
                    if ball_best.as_ref().is_none_or(|(v, _)| value > *v) {
                        ball_best = Some((
                            value,
                            chosen.iter().flat_map(|p| p.iter().copied()).collect(),
                        ));
                    }
                    Ok(())
                },
            )?;
            if let Some((value, target)) = ball_best
                && best.as_ref().is_none_or(|(v, _, _)| value > *v)
            {
                best = Some((value, b, target));
            }
        }
        let _ = dim;
        Ok(best.map(|(_, b, t)| (b, t)))
    }

    /// `mu'_m(p) + beta_weight * beta * sd'_m(p)` for each task's distinct points.
    fn task_scores(
        &self,
        ctx: &Context,
        points: &[Vec<Vec<i32>>],
        step: f64,
        beta: f64,
    ) -> Result<Vec<Vec<f64>>, StrategyError> {
        let dim = points[0][0].len();
        let mut means = Vec::with_capacity(points.len());
        let mut sds = Vec::with_capacity(points.len());
        for (task, pts) in points.iter().enumerate() {
            let x = DMatrix::from_fn(pts.len(), dim, |i, j| pts[i][j] as f64 * step);
            let (mu, sd) = ctx.maps.predict(task, &x)?;
            means.push(mu);
            sds.push(sd);
        }
        let w = self.options.beta_weight * beta;
        if !self.options.rescale {
            return Ok(ucb_scores_with(&means, &sds, None, w));
        }
        match self.options.rescale_over {
            RescaleOver::Candidates => Ok(ucb_scores(&means, &sds, true, w)),
            RescaleOver::Grid => {
                let zooming = self.zooming.as_ref().expect("set up");
                let grid = lattice_grid(zooming, step);
                let mut mu_max = Vec::with_capacity(points.len());
                let mut sd_max = Vec::with_capacity(points.len());
                for task in 0..points.len() {
                    let (mu, sd) = ctx.maps.predict(task, &grid)?;
                    mu_max.push(mu.into_iter().fold(f64::NEG_INFINITY, f64::max));
                    sd_max.push(sd.into_iter().fold(f64::NEG_INFINITY, f64::max));
                }
                Ok(ucb_scores_with(&means, &sds, Some((&mu_max, &sd_max)), w))
            }
        }
    }

    fn enter_final_phase(&mut self, ctx: &Context) -> Result<(), StrategyError> {
        let candidates = Arc::new(self.final_candidates(ctx)?);
        self.phase = Phase::Final {
            candidates,
            basis: Some(FinalBasis {
                history_len: ctx.history.len(),
                available: ctx.available.to_vec(),
            }),
        };
        Ok(())
    }

    /// The head of this state (see [`CmtabHead`]).
    pub fn head(&self) -> CmtabHead {
        CmtabHead {
            frame: self.zooming.as_ref().map(|z| Frame {
                n_tasks: z.n_tasks,
                dim: z.dim,
                lo: z.lo,
                hi: z.hi,
                one: z.one,
                coarse_size: z.coarse_size,
            }),
            final_basis: match &self.phase {
                Phase::Zoom => None,
                Phase::Final { basis, .. } => Some(basis.clone().unwrap_or(FinalBasis {
                    history_len: 0,
                    available: Vec::new(),
                })),
            },
            iteration: self.iteration,
            believed_due: self.believed_due,
        }
    }

    /// The balls as arms, keyed by their index.
    pub fn arms(&self) -> Vec<(i64, Arm)> {
        self.zooming.as_ref().map_or_else(Vec::new, |z| {
            z.balls
                .iter()
                .enumerate()
                .map(|(i, b)| (i as i64, ball_arm(b)))
                .collect()
        })
    }

    /// The arms that differ from `before`'s (balls only change in place or are appended; a
    /// state whose balls were dropped or rebuilt is rewritten whole).
    pub fn arm_changes(&self, before: &Cmtab) -> ArmChanges {
        let empty = Vec::new();
        let old = before.zooming.as_ref().map_or(&empty, |z| &z.balls);
        let new = self.zooming.as_ref().map_or(&empty, |z| &z.balls);
        let same_frame = before.head().frame == self.head().frame;
        list_changes(
            old,
            new,
            same_frame,
            |i| i as i64,
            ball_arm,
            |a, b| {
                a.radius.to_bits() == b.radius.to_bits()
                    && a.pulls == b.pulls
                    && a.center == b.center
            },
        )
    }

    /// The state of `head` and `arms` (ordered by key), rebuilt with what derives from them:
    /// the balls' neighbourhoods, and the final phase's candidates from the record in `ctx`
    /// (the mission's history, team and all its robots).
    pub fn restore(
        options: CmtabOptions,
        head: CmtabHead,
        arms: Vec<(i64, Arm)>,
        ctx: &Context,
    ) -> Result<Self, StrategyError> {
        let step = options.lattice_step;
        let zooming = head.frame.map(|f| {
            let mut zooming = Zooming {
                n_tasks: f.n_tasks,
                dim: f.dim,
                lo: f.lo,
                hi: f.hi,
                one: f.one,
                balls: Vec::with_capacity(arms.len()),
                coarse_size: f.coarse_size,
            };
            for (_, arm) in arms {
                let neighbourhood = if arm.radius > 0.0 {
                    Arc::new(neighbourhood(&arm.center, arm.radius, &zooming, step))
                } else {
                    Arc::default()
                };
                zooming.balls.push(Ball {
                    center: arm.center,
                    radius: arm.radius,
                    pulls: arm.pulls,
                    neighbourhood,
                });
            }
            zooming
        });
        let mut cmtab = Cmtab {
            options,
            zooming,
            phase: Phase::Zoom,
            iteration: head.iteration,
            believed_due: head.believed_due,
        };
        if let Some(mut basis) = head.final_basis {
            if basis.available.len() != ctx.team.n_species() {
                // A legacy state whose basis was never found: the record of now.
                basis = FinalBasis {
                    history_len: ctx.history.len(),
                    available: ctx.available.to_vec(),
                };
            }
            let history = ctx.history.get(..basis.history_len).ok_or_else(|| {
                StrategyError::Infeasible(format!(
                    "stored final phase built on {} observations; the mission has {}",
                    basis.history_len,
                    ctx.history.len()
                ))
            })?;
            let then = Context {
                history,
                available: &basis.available,
                cache: SearchCache::default(),
                ..*ctx
            };
            let candidates = Arc::new(cmtab.final_candidates(&then)?);
            cmtab.phase = Phase::Final {
                candidates,
                basis: Some(basis),
            };
        }
        Ok(cmtab)
    }

    /// Finds the basis of a final phase written before bases were kept: the observation count
    /// (with every robot available, as with one pending trial at most) whose candidates are
    /// the stored ones. Returns false when none is (the state keeps its candidates until it
    /// is next stored, then rebuilds them from the basis of now).
    pub fn settle_legacy(&mut self, ctx: &Context) -> Result<bool, StrategyError> {
        let Phase::Final { candidates, basis } = &self.phase else {
            return Ok(true);
        };
        if basis.is_some() {
            return Ok(true);
        }
        for history_len in (0..=ctx.history.len()).rev() {
            let then = Context {
                history: &ctx.history[..history_len],
                cache: SearchCache::default(),
                ..*ctx
            };
            if self.final_candidates(&then)? == **candidates {
                let basis = FinalBasis {
                    history_len,
                    available: ctx.available.to_vec(),
                };
                if let Phase::Final { basis: b, .. } = &mut self.phase {
                    *b = Some(basis);
                }
                return Ok(true);
            }
        }
        let basis = FinalBasis {
            history_len: ctx.history.len(),
            available: ctx.available.to_vec(),
        };
        if let Phase::Final { basis: b, .. } = &mut self.phase {
            *b = Some(basis);
        }
        Ok(false)
    }

    /// Allocations whose normalised aggregate is within `k * radius_limit` of the best observed
    /// one (entrywise), for the smallest `k = start, start + step, ...` that gives any.
    fn final_candidates(&self, ctx: &Context) -> Result<Vec<Allocation>, StrategyError> {
        let m = ctx.n_tasks;
        let dim = ctx.team.active_traits().len();
        let best = ctx
            .history
            .iter()
            .filter(|o| o.team_version == ctx.history.last().map_or(0, |l| l.team_version))
            .max_by(|a, b| a.total().total_cmp(&b.total()));
        let center = match best {
            Some(obs) => ctx.team.normalise_rows(&obs.aggregate),
            None => {
                // Nothing observed yet: centre the box on the first ball's centre.
                let zooming = self.zooming.as_ref().expect("set up");
                match zooming.balls.first() {
                    Some(ball) => DMatrix::from_row_slice(m, dim, &ball.center),
                    None => DMatrix::from_element(m, dim, 1.0 / (m as f64 + 1.0)),
                }
            }
        };
        let box_size = box_row_count(ctx.available);
        if box_size > FINAL_MAX_BOX_ROWS {
            return Err(StrategyError::Infeasible(format!(
                "CMTAB's final phase enumerates a task's species box, which has {box_size:.3e} rows for these robots (at most {FINAL_MAX_BOX_ROWS:.0e})"
            )));
        }
        let rows = box_rows(ctx.available);
        let norm: Vec<Vec<f64>> = rows
            .iter()
            .map(|r| {
                ctx.team
                    .normalise(&ctx.team.aggregate_row(r))
                    .iter()
                    .copied()
                    .collect()
            })
            .collect();
        let mut k = self.options.final_box_start;
        loop {
            cancel::check()?;
            let half = k * self.options.radius_limit + 1e-12;
            let per_task: Vec<Vec<usize>> = (0..m)
                .map(|task| {
                    (0..rows.len())
                        .filter(|&i| {
                            (0..dim).all(|u| (norm[i][u] - center[(task, u)]).abs() <= half)
                        })
                        .collect()
                })
                .collect();
            let found = combine_rows(
                &rows,
                &per_task,
                ctx.available,
                self.options.final_max_candidates,
            )?;
            if !found.is_empty() || half >= 1.0 {
                return Ok(found);
            }
            k += self.options.final_box_step;
        }
    }

    /// The final phase's index of each task's points (`points[task]`, normalised rows):
    /// `ucb_scores` of the task's posterior, with the reference's beta at the number of samples
    /// so far.
    fn final_scores(
        &self,
        ctx: &Context,
        points: &[&DMatrix<f64>],
    ) -> Result<Vec<Vec<f64>>, StrategyError> {
        let mut means = Vec::with_capacity(points.len());
        let mut sds = Vec::with_capacity(points.len());
        for (task, x) in points.iter().enumerate() {
            let (mu, sd) = ctx.maps.predict(task, x)?;
            means.push(mu);
            sds.push(sd);
        }
        Ok(ucb_scores(
            &means,
            &sds,
            self.options.rescale,
            self.final_weight(ctx),
        ))
    }

    /// The weight of the deviation in the final index: `beta_weight` times this trial's
    /// `beta_t`.
    fn final_weight(&self, ctx: &Context) -> f64 {
        let beta = beta_schedule(
            ctx.history.len(),
            ctx.horizon,
            self.options.delta,
            self.options.beta_d,
        );
        self.options.beta_weight * beta
    }

    /// [`Self::final_scores`] of one task's points, not rescaled.
    fn final_index(
        &self,
        ctx: &Context,
        task: usize,
        x: &DMatrix<f64>,
    ) -> Result<Vec<f64>, StrategyError> {
        let (mu, sd) = ctx.maps.predict(task, x)?;
        let scores = ucb_scores(&[mu], &[sd], false, self.final_weight(ctx));
        Ok(scores.into_iter().next().unwrap_or_default())
    }

    fn final_step(&self, ctx: &Context, rng: &mut ChaCha8Rng) -> Result<Proposal, StrategyError> {
        let Phase::Final { candidates, .. } = &self.phase else {
            unreachable!("final_step outside the final phase")
        };
        if candidates.is_empty() {
            return Err(StrategyError::Infeasible(
                "no allocation fits the robots available".into(),
            ));
        }
        let m = ctx.n_tasks;
        // Distinct rows per task, predicted once each.
        let mut ids: Vec<HashMap<Vec<u32>, usize>> = vec![HashMap::new(); m];
        let mut inputs: Vec<Vec<Vec<f64>>> = vec![Vec::new(); m];
        for allocation in candidates.iter() {
            for (task, row) in allocation.rows().iter().enumerate() {
                if !ids[task].contains_key(row) {
                    ids[task].insert(row.clone(), inputs[task].len());
                    let raw = ctx.team.aggregate_row(row);
                    inputs[task].push(ctx.team.normalise(&raw).iter().copied().collect());
                }
            }
        }
        let points: Vec<DMatrix<f64>> = inputs
            .iter()
            .map(|pts| DMatrix::from_fn(pts.len(), pts[0].len(), |i, j| pts[i][j]))
            .collect();
        let scores = self.final_scores(ctx, &points.iter().collect::<Vec<_>>())?;
        let mut best = (f64::NEG_INFINITY, usize::MAX);
        for (c, allocation) in candidates.iter().enumerate() {
            if !ctx.constraints.is_empty()
                && !ctx
                    .constraints
                    .allows(allocation.rows(), ctx.team, ctx.available)
            {
                continue;
            }
            let value: f64 = allocation
                .rows()
                .iter()
                .enumerate()
                .map(|(task, row)| scores[task][ids[task][row]])
                .sum();
            if value > best.0 {
                best = (value, c);
            }
        }
        if best.1 == usize::MAX {
            // No candidate satisfies the mission's rules: the same index over the allowed
            // allocations instead: exact over the allowed box; on a large team by transfers
            // through allowed allocations, where the index is not rescaled (its neighbour
            // batches are no common set to rescale over).
            let rows = match allowed_search(ctx)? {
                AllowedSearch::Box(allowed) => {
                    let x = box_aggregates(ctx, allowed);
                    let tables = self.final_scores(ctx, &vec![x; m])?;
                    allowed.best(tables)?.ok_or_else(none_allowed)?.1
                }
                AllowedSearch::Program { .. } => {
                    maximise_over_allocations(
                        ctx,
                        EXACT_MAX_ROWS,
                        &TRANSFER_STEPS,
                        || transfer_starts(ctx, None, 2, rng),
                        &|task, x, _| self.final_index(ctx, task, x),
                    )?
                    .rows
                }
            };
            return Ok(Proposal {
                allocation: Allocation::from_rows_unchecked(rows),
                target: None,
                reason: "final-allowed".into(),
            });
        }
        Ok(Proposal {
            allocation: candidates[best.1].clone(),
            target: None,
            reason: "final".into(),
        })
    }
}

impl Strategy for Cmtab {
    fn map_config(&self) -> MapConfig {
        self.options.maps.clone()
    }

    fn propose(&mut self, ctx: &Context, rng: &mut ChaCha8Rng) -> Result<Proposal, StrategyError> {
        if std::mem::take(&mut self.believed_due) && self.options.believed_start {
            let informed = !ctx.history.is_empty() || ctx.maps.has_demonstration_prior();
            if informed {
                return Ok(Proposal {
                    allocation: Allocation::from_rows_unchecked(believed_best(ctx, rng)?.rows),
                    target: None,
                    reason: "believed-best".into(),
                });
            }
        }
        if self.zooming.is_none() {
            self.setup(ctx)?;
        }
        loop {
            if self.in_final_phase() {
                // Candidates were built for the robots available then; rebuild if that changed.
                let fits = match &self.phase {
                    Phase::Final { candidates, .. } => {
                        candidates.iter().all(|c| c.fits(ctx.available))
                    }
                    Phase::Zoom => true,
                };
                if !fits {
                    self.enter_final_phase(ctx)?;
                }
                return self.final_step(ctx, rng);
            }
            match self.zoom_step(ctx)? {
                Some(Ok(proposal)) => return Ok(proposal),
                Some(Err(())) => continue,
                None => self.enter_final_phase(ctx)?,
            }
        }
    }

    fn observe(&mut self, _ctx: &Context, _observation: &Observation) {}

    fn team_changed(&mut self) {
        // Balls live in the old team's normalised coordinates: start zooming afresh (the maps,
        // which are over traits, carry over).
        self.zooming = None;
        self.phase = Phase::Zoom;
        self.iteration = 0;
        self.believed_due = true;
    }

    fn demonstrations_changed(&mut self) {
        self.believed_due = true;
    }
}

/// Per-task UCB scores `mu' + w sd'`, with `mu` and `sd` divided by their per-task maxima when
/// `rescale` is on and every task's maximum is non-zero (the reference code's guard).
pub(crate) fn ucb_scores(
    means: &[Vec<f64>],
    sds: &[Vec<f64>],
    rescale: bool,
    w: f64,
) -> Vec<Vec<f64>> {
    let maxima = rescale.then(|| (per_task_max(means), per_task_max(sds)));
    ucb_scores_with(
        means,
        sds,
        maxima.as_ref().map(|(a, b)| (a.as_slice(), b.as_slice())),
        w,
    )
}

/// The per-task maxima of a set of values.
pub(crate) fn per_task_max(values: &[Vec<f64>]) -> Vec<f64> {
    values
        .iter()
        .map(|xs| xs.iter().copied().fold(f64::NEG_INFINITY, f64::max))
        .collect()
}

/// As [`ucb_scores`], dividing by the given per-task maxima (of means, of deviations), each set
/// used only if all its maxima are non-zero and finite.
pub(crate) fn ucb_scores_with(
    means: &[Vec<f64>],
    sds: &[Vec<f64>],
    maxima: Option<(&[f64], &[f64])>,
    w: f64,
) -> Vec<Vec<f64>> {
    let usable = |v: &[f64]| v.iter().all(|&x| x != 0.0 && x.is_finite());
    let (mu_div, sd_div) = match maxima {
        Some((mu, sd)) => (usable(mu).then_some(mu), usable(sd).then_some(sd)),
        None => (None, None),
    };
    means
        .iter()
        .zip(sds)
        .enumerate()
        .map(|(task, (mu, sd))| {
            mu.iter()
                .zip(sd)
                .map(|(&m, &s)| {
                    let m = mu_div.map_or(m, |d| m / d[task]);
                    let s = sd_div.map_or(s, |d| s / d[task]);
                    m + w * s
                })
                .collect()
        })
        .collect()
}

/// The admissible per-trait tuples: `m` integers `k >= 1` with `sum <= d`, lexicographic.
pub fn coarse_tuples(m: usize, d: i64) -> Vec<Vec<i64>> {
    fn rec(m: usize, left: i64, prefix: &mut Vec<i64>, out: &mut Vec<Vec<i64>>) {
        if prefix.len() == m {
            out.push(prefix.clone());
            return;
        }
        let remaining = (m - prefix.len() - 1) as i64;
        for k in 1..=(left - remaining) {
            prefix.push(k);
            rec(m, left - k, prefix, out);
            prefix.pop();
        }
    }
    let mut out = Vec::new();
    if m == 0 || (m as i64) > d {
        return out;
    }
    // Values are k/d with k <= d - 1 (the grid is [0, 1) in steps of 1/d).
    rec(m, d, &mut Vec::new(), &mut out);
    out.retain(|t| t.iter().all(|&k| k < d));
    out
}

/// The number of tuples [`coarse_tuples`] returns, without enumerating them: `C(d, m)`
/// (compositions of at most `d` into `m` positive parts), `d - 1` for one task.
pub fn coarse_tuple_count(m: usize, d: i64) -> f64 {
    if m == 0 || (m as i64) > d {
        return 0.0;
    }
    if m == 1 {
        return (d - 1) as f64;
    }
    (0..m).fold(1.0, |acc, k| acc * (d - k as i64) as f64 / (k + 1) as f64)
}

/// Number of points of the prediction grid ([`RescaleOver::Grid`]) CMTAB would predict every
/// step for `m` tasks over `dim` traits with `d` coarse intervals and lattice step `step`
/// (the margins run from `1/d` to `(d - m + 1)/d`, or `(d - 1)/d` for one task).
pub fn grid_size(m: usize, dim: usize, d: u32, step: f64) -> f64 {
    let d = i64::from(d);
    if coarse_tuple_count(m, d) == 0.0 {
        return 0.0;
    }
    let max_k = if m == 1 { d - 1 } else { d - m as i64 + 1 };
    let to_lattice = |v: f64| (v / step + 0.5).floor();
    let per_axis =
        (to_lattice(max_k as f64 / d as f64) - to_lattice(1.0 / d as f64) + 1.0).max(1.0);
    per_axis.powi(dim as i32)
}

/// Every lattice point of the margins' box `[lo, hi]^U` (the reference's prediction grid).
fn lattice_grid(zooming: &Zooming, step: f64) -> DMatrix<f64> {
    let per_axis = (zooming.hi - zooming.lo + 1).max(1) as usize;
    let n = per_axis.pow(zooming.dim as u32);
    DMatrix::from_fn(n, zooming.dim, |i, j| {
        let k = (i / per_axis.pow(j as u32)) % per_axis;
        (zooming.lo + k as i32) as f64 * step
    })
}

/// Per task, the distinct lattice points nearest to `c_m + delta 1` for
/// `delta in {0, r, -r, r/2, -r/2}`, clamped to the lattice range (ties round up).
fn ball_arm(b: &Ball) -> Arm {
    Arm {
        center: b.center.clone(),
        radius: b.radius,
        pulls: b.pulls,
    }
}

/// Builds `Y_D`, filters it by strict projection, and creates the initial balls: a function of
/// [`SetupKey`]'s fields only.
fn build_zooming(ctx: &Context, o: &CmtabOptions) -> Result<Zooming, StrategyError> {
    let m = ctx.n_tasks;
    let dim = ctx.team.active_traits().len();
    let d = o.coarse_intervals.max(1) as i64;
    let tuples = coarse_tuples(m, d);
    if tuples.is_empty() {
        return Err(StrategyError::Infeasible(format!(
            "CMTAB's coarse set is empty: {m} tasks cannot each get at least 1/{d} of a trait; raise coarse_intervals above {m}"
        )));
    }
    let step = o.lattice_step;
    let min_k = tuples.iter().flatten().copied().min().unwrap_or(1);
    let max_k = tuples.iter().flatten().copied().max().unwrap_or(1);
    let to_lattice = |v: f64| (v / step + 0.5).floor() as i32;
    let lo = to_lattice(min_k as f64 / d as f64);
    let hi = to_lattice(max_k as f64 / d as f64);
    let one = to_lattice(1.0);
    let coarse_size = tuples.len().pow(dim as u32);
    let mut zooming = Zooming {
        n_tasks: m,
        dim,
        lo,
        hi,
        one,
        balls: Vec::new(),
        coarse_size,
    };
    // Enumerate the product over traits of the admissible tuples (mixed radix, trait 0 slowest).
    let mut index = vec![0usize; dim];
    loop {
        cancel::check()?;
        let mut center = vec![0.0; m * dim];
        for (u, &t) in index.iter().enumerate() {
            for task in 0..m {
                center[task * dim + u] = tuples[t][task] as f64 / d as f64;
            }
        }
        let target = DMatrix::from_row_slice(m, dim, &center);
        if projectable(ctx, &target)? {
            let radius = o.initial_radius;
            let neighbourhood = Arc::new(neighbourhood(&center, radius, &zooming, step));
            zooming.balls.push(Ball {
                center,
                radius,
                pulls: 0,
                neighbourhood,
            });
        }
        let mut u = dim;
        loop {
            if u == 0 {
                return Ok(zooming);
            }
            u -= 1;
            index[u] += 1;
            if index[u] < tuples.len() {
                break;
            }
            index[u] = 0;
        }
    }
}

/// What the initial zooming state is built from: the tasks, the team's active traits and
/// their totals, the robots available, and the three options the coarse set uses (floats by
/// their bits, so equal keys build bit-identical states).
#[derive(Debug, Clone, PartialEq, Eq)]
struct SetupKey {
    n_tasks: usize,
    coarse_intervals: u32,
    lattice_step: u64,
    initial_radius: u64,
    /// Species x active traits, column by column (the trait count is `totals.len()`).
    q: Vec<u64>,
    totals: Vec<u64>,
    available: Vec<u32>,
}

impl SetupKey {
    fn new(ctx: &Context, o: &CmtabOptions) -> Self {
        let q = ctx.team.active_q();
        Self {
            n_tasks: ctx.n_tasks,
            coarse_intervals: o.coarse_intervals,
            lattice_step: o.lattice_step.to_bits(),
            initial_radius: o.initial_radius.to_bits(),
            q: q.iter().map(|v| v.to_bits()).collect(),
            totals: ctx
                .team
                .active_totals()
                .iter()
                .map(|v| v.to_bits())
                .collect(),
            available: ctx.available.to_vec(),
        }
    }
}

/// A built initial state, or `None` while none has been built (or its build failed).
type SetupSlot = Arc<Mutex<Option<Zooming>>>;

/// Initial zooming states built in this process, oldest first, at most [`SETUPS_KEPT`]: the
/// coarse set's projection filter is most of a CMTAB mission's first proposal (hundreds of
/// coalition programs), and missions of one team (a fleet's, a sweep's) share it. A key's
/// first builder holds its slot while it builds, so concurrent first proposals of one team
/// build it once and the others wait for it (a failed or cancelled build stores nothing and
/// the next one builds again). Derived and in memory only: never stored.
static SETUPS: Mutex<Vec<(SetupKey, SetupSlot)>> = Mutex::new(Vec::new());

/// Most keys [`SETUPS`] keeps.
const SETUPS_KEPT: usize = 64;

/// The slot of `key` in [`SETUPS`], made (and the oldest dropped past [`SETUPS_KEPT`]) if new.
fn setup_slot(key: SetupKey) -> SetupSlot {
    let mut setups = SETUPS.lock().unwrap_or_else(PoisonError::into_inner);
    if let Some((_, slot)) = setups.iter().find(|(k, _)| *k == key) {
        return Arc::clone(slot);
    }
    if setups.len() >= SETUPS_KEPT {
        setups.remove(0);
    }
    let slot = SetupSlot::default();
    setups.push((key, Arc::clone(&slot)));
    slot
}

fn neighbourhood(center: &[f64], r: f64, zooming: &Zooming, step: f64) -> Vec<Vec<Vec<i32>>> {
    let (m, dim) = (zooming.n_tasks, zooming.dim);
    (0..m)
        .map(|task| {
            let mut pts: Vec<Vec<i32>> = Vec::with_capacity(5);
            for delta in [0.0, r, -r, r / 2.0, -r / 2.0] {
                let p: Vec<i32> = (0..dim)
                    .map(|u| {
                        let v = center[task * dim + u] + delta;
                        ((v / step + 0.5).floor() as i32).clamp(zooming.lo, zooming.hi)
                    })
                    .collect();
                if !pts.contains(&p) {
                    pts.push(p);
                }
            }
            pts
        })
        .collect()
}

/// Largest species box (rows) the final phase enumerates.
pub const FINAL_MAX_BOX_ROWS: f64 = 2e6;

/// The visitor of [`combos`].
type Visit<'v, 'a> = dyn FnMut(&[&'a Vec<i32>]) -> Result<(), Cancelled> + 'v;

/// Combinations visited between two polls of the cancellation token.
const COMBO_CHECK_EVERY: u32 = 4096;

/// Calls `visit` on every combination (one point per task) whose per-trait index sums stay
/// within `one`; stops at the first `Err` of `visit`.
fn combos<'a>(
    per_task: &'a [Vec<Vec<i32>>],
    task: usize,
    chosen: &mut Vec<&'a Vec<i32>>,
    sums: &mut [i32],
    one: i32,
    visit: &mut Visit<'_, 'a>,
) -> Result<(), Cancelled> {
    if task == per_task.len() {
        return visit(chosen);
    }
    for p in &per_task[task] {
        if p.iter().zip(sums.iter()).all(|(k, s)| k + s <= one) {
            for (s, k) in sums.iter_mut().zip(p) {
                *s += k;
            }
            chosen.push(p);
            let visited = combos(per_task, task + 1, chosen, sums, one, visit);
            chosen.pop();
            for (s, k) in sums.iter_mut().zip(p) {
                *s -= k;
            }
            visited?;
        }
    }
    Ok(())
}

fn rows(values: &[f64], m: usize, dim: usize) -> Vec<Vec<f64>> {
    (0..m)
        .map(|t| values[t * dim..(t + 1) * dim].to_vec())
        .collect()
}

/// Allocations taking row `per_task[m][i]` for each task, within `available`, up to `cap`.
fn combine_rows(
    rows: &[Vec<u32>],
    per_task: &[Vec<usize>],
    available: &[u32],
    cap: usize,
) -> Result<Vec<Allocation>, Cancelled> {
    fn rec(
        rows: &[Vec<u32>],
        per_task: &[Vec<usize>],
        left: &mut Vec<u32>,
        chosen: &mut Vec<usize>,
        out: &mut Vec<Allocation>,
        cap: usize,
    ) -> Result<(), Cancelled> {
        if out.len() >= cap {
            return Ok(());
        }
        let task = chosen.len();
        if task == per_task.len() {
            out.push(Allocation::from_rows_unchecked(
                chosen.iter().map(|&i| rows[i].clone()).collect(),
            ));
            return Ok(());
        }
        cancel::check()?;
        for &i in &per_task[task] {
            if rows[i].iter().zip(left.iter()).all(|(x, l)| x <= l) {
                for (l, x) in left.iter_mut().zip(&rows[i]) {
                    *l -= x;
                }
                chosen.push(i);
                let done = rec(rows, per_task, left, chosen, out, cap);
                chosen.pop();
                for (l, x) in left.iter_mut().zip(&rows[i]) {
                    *l += x;
                }
                done?;
            }
        }
        Ok(())
    }
    let mut out = Vec::new();
    rec(
        rows,
        per_task,
        &mut available.to_vec(),
        &mut Vec::new(),
        &mut out,
        cap,
    )?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn three_tasks_on_five_intervals_have_ten_tuples_per_trait() {
        let tuples = coarse_tuples(3, 5);
        assert_eq!(tuples.len(), 10);
        assert!(
            tuples
                .iter()
                .all(|t| t.iter().sum::<i64>() <= 5 && t.iter().all(|&k| (1..=3).contains(&k)))
        );
        // |Y_D| = 10^U.
        assert_eq!(tuples.len().pow(3), 1000);
        assert_eq!(tuples.len().pow(4), 10_000);
        assert!(coarse_tuples(6, 5).is_empty());
        assert_eq!(coarse_tuples(1, 5).len(), 4);
        for m in 0..7 {
            for d in 1..12 {
                let tuples = coarse_tuples(m, d);
                assert_eq!(
                    coarse_tuple_count(m, d),
                    tuples.len() as f64,
                    "{m} tasks, {d}"
                );
                if let Some(max) = tuples.iter().flatten().max() {
                    let step = 0.02;
                    let lo = (1.0 / d as f64 / step + 0.5).floor();
                    let hi = (*max as f64 / d as f64 / step + 0.5).floor();
                    assert_eq!(grid_size(m, 2, d as u32, step), (hi - lo + 1.0).powi(2));
                }
            }
        }
    }

    #[test]
    fn a_teams_initial_state_is_built_once_and_equals_a_fresh_build() {
        use crate::model::{MapConfig, TraitRewardMaps};
        let problems = crate::sim::paper_problems(Some(&["paper-team-2".to_string()])).unwrap();
        let team = &problems[0].team;
        let dim = team.active_traits().len();
        let maps = TraitRewardMaps::new(MapConfig::default(), 3, dim).unwrap();
        fn ctx<'a>(
            team: &'a crate::domain::Team,
            maps: &'a TraitRewardMaps,
            available: &'a [u32],
        ) -> Context<'a> {
            static NO_RULES: crate::domain::Constraints = crate::domain::Constraints::none(3);
            Context {
                team,
                constraints: &NO_RULES,
                available,
                n_tasks: 3,
                horizon: 100,
                maps,
                history: &[],
                pending: &[],
                cache: SearchCache::default(),
            }
        }
        let counts = team.counts();
        let ctx = |available| ctx(team, &maps, available);
        let (mut first, mut second) = (
            Cmtab::new(CmtabOptions::default()),
            Cmtab::new(CmtabOptions::default()),
        );
        first.setup(&ctx(&counts)).unwrap();
        second.setup(&ctx(&counts)).unwrap();
        let fresh = build_zooming(&ctx(&counts), &CmtabOptions::default()).unwrap();
        let (a, b) = (
            first.zooming.as_ref().unwrap(),
            second.zooming.as_ref().unwrap(),
        );
        assert_eq!(a, &fresh);
        assert_eq!(b, &fresh);
        assert!(!fresh.balls.is_empty());
        // The second mission copied the first one's state: the neighbourhoods are the same
        // allocations, not rebuilt ones.
        assert!(
            a.balls
                .iter()
                .zip(&b.balls)
                .all(|(x, y)| Arc::ptr_eq(&x.neighbourhood, &y.neighbourhood))
        );
        assert!(
            !a.balls
                .iter()
                .zip(&fresh.balls)
                .any(|(x, y)| Arc::ptr_eq(&x.neighbourhood, &y.neighbourhood))
        );
        // Fewer robots available is another key, with its own (smaller or equal) filter.
        let fewer: Vec<u32> = counts.iter().map(|&c| c / 2).collect();
        let mut third = Cmtab::new(CmtabOptions::default());
        third.setup(&ctx(&fewer)).unwrap();
        let c = third.zooming.as_ref().unwrap();
        assert_eq!(
            c,
            &build_zooming(&ctx(&fewer), &CmtabOptions::default()).unwrap()
        );
        assert!(c.balls.len() <= a.balls.len());
    }

    #[test]
    fn neighbourhood_rounds_to_the_lattice_and_clamps_to_the_margins() {
        let zooming = Zooming {
            n_tasks: 1,
            dim: 2,
            lo: 10,
            hi: 30,
            one: 50,
            balls: vec![],
            coarse_size: 0,
        };
        let pts = neighbourhood(&[0.2, 0.4], 0.25, &zooming, 0.02);
        // 0.2 + 0.25 = 0.45 -> index 23 (22.5 rounds up); 0.2 - 0.25 clamps to 10.
        assert_eq!(pts[0][0], vec![10, 20]);
        assert!(pts[0].contains(&vec![23, 30]));
        assert!(pts[0].contains(&vec![10, 10]));
        assert_eq!(pts[0].len(), 5);
    }

    #[test]
    fn combinations_respect_column_sums_exactly() {
        let per_task = vec![vec![vec![30], vec![10]], vec![vec![20], vec![30]]];
        let mut seen = Vec::new();
        combos(&per_task, 0, &mut Vec::new(), &mut [0], 50, &mut |c| {
            seen.push(c.iter().map(|p| p[0]).collect::<Vec<_>>());
            Ok(())
        })
        .unwrap();
        assert_eq!(seen, vec![vec![30, 20], vec![10, 20], vec![10, 30]]);
    }

    #[test]
    fn ucb_scores_rescale_only_when_every_maximum_is_nonzero() {
        let s = ucb_scores(
            &[vec![1.0, 2.0], vec![4.0]],
            &[vec![0.5, 1.0], vec![2.0]],
            true,
            0.1,
        );
        assert_eq!(s[0], vec![0.5 + 0.05, 1.0 + 0.1]);
        assert_eq!(s[1], vec![1.0 + 0.1]);
        let s = ucb_scores(
            &[vec![0.0, 0.0], vec![4.0]],
            &[vec![0.5, 1.0], vec![2.0]],
            true,
            0.1,
        );
        assert_eq!(
            s[1],
            vec![4.0 + 0.1],
            "means stay unscaled when a task's max is zero"
        );
    }

    #[test]
    fn species_box_and_row_combination() {
        let rows = box_rows(&[1, 2]);
        assert_eq!(rows.len(), 6);
        let all: Vec<usize> = (0..rows.len()).collect();
        let found = combine_rows(&rows, &[all.clone(), all], &[1, 2], usize::MAX).unwrap();
        // Pairs of rows whose sum fits [1, 2]: (number of ways to split 1 robot over 2 tasks or
        // idle: 3) x (2 robots: 6) = 18.
        assert_eq!(found.len(), 18);
        assert!(found.iter().all(|a| a.fits(&[1, 2])));
    }
}

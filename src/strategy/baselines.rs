//! The paper's baselines, plus the honest floor:
//!
//! - **FD**, fixed discretisation: per task, GP-UCB over a fixed lattice of `[0, 1)^U`
//!   (`argmax_g mu'_m(g) + K sqrt(beta_i) sd'_m(g)`, `K` uniform on `{1, 2, 3}`), each task
//!   independently, then the projection. Its maps are refit like everyone's — the reference
//!   code's FD never updated its GP (it wrote the refit to an attribute nobody read), which is
//!   why the paper's FD curve is flat; this is the method the paper describes.
//! - **IA**, adaptive discretisation per task: zooming balls per task over `{0, 0.2, .., 0.8}^U`,
//!   `argmax_b mu'_m(c_b) + K sqrt(beta_i) sd'_m(c_b) + 2 r_b` per task, no concurrency.
//! - **US**, uniform sampling of trait targets from the coarse set `Y_D`.
//! - **Random**, uniform random feasible allocations: each available robot goes to a task or
//!   stays idle, uniformly.
//!
//! FD, IA and US project with the paper's rule: cover the target if possible, else nearest.
//! Their per-task loops, the predictions over their lattices and the projections poll the
//! cancellation token ([`crate::cancel`]).

use nalgebra::DMatrix;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::cmtab::{coarse_tuples, ucb_scores};
use super::common::{allowed_search, beta_schedule, none_allowed, project, zooming_radius};
use super::{Arm, ArmChanges, Context, Proposal, Strategy, StrategyError, list_changes};
use crate::domain::Allocation;
use crate::model::MapConfig;
use crate::solver::CoverPolicy;

fn projected(
    ctx: &Context,
    target: Vec<Vec<f64>>,
    reason: &str,
) -> Result<Proposal, StrategyError> {
    let m = target.len();
    let dim = target.first().map_or(0, Vec::len);
    let matrix = DMatrix::from_fn(m, dim, |i, j| target[i][j]);
    let allocation = project(ctx, &matrix, CoverPolicy::Prefer)?
        .ok_or_else(|| StrategyError::Infeasible("the projection found no allocation".into()))?;
    Ok(Proposal {
        allocation,
        target: Some(target),
        reason: reason.into(),
    })
}

/// Options of FD.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FdOptions {
    /// Lattice step of the fixed discretisation of `[0, 1)` per trait (the reference used
    /// 0.04, i.e. 25^U points per task; 0.1 keeps a step fast at 400 observations).
    pub step: f64,
    pub delta: f64,
    pub beta_d: f64,
    /// The exploration multiplier `K` is drawn uniformly from `1..=max_multiplier`.
    pub max_multiplier: u32,
    pub maps: MapConfig,
}

impl Default for FdOptions {
    fn default() -> Self {
        FdOptions {
            step: 0.1,
            delta: 0.8,
            beta_d: 5.0,
            max_multiplier: 3,
            maps: MapConfig::paper(),
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Fd {
    options: FdOptions,
    iteration: usize,
}

impl Fd {
    pub fn new(options: FdOptions) -> Self {
        Fd {
            options,
            iteration: 0,
        }
    }

    /// The state's head: its step count.
    pub fn head(&self) -> usize {
        self.iteration
    }

    pub fn restore(options: FdOptions, iteration: usize) -> Self {
        Fd { options, iteration }
    }
}

/// All points of the lattice `{0, step, ..}^dim` below 1.
fn lattice(dim: usize, step: f64) -> DMatrix<f64> {
    let per_axis = ((1.0 - 1e-9) / step).floor() as usize + 1;
    let n = per_axis.pow(dim as u32);
    DMatrix::from_fn(n, dim, |i, j| {
        let k = (i / per_axis.pow(j as u32)) % per_axis;
        k as f64 * step
    })
}

impl Strategy for Fd {
    fn map_config(&self) -> MapConfig {
        self.options.maps.clone()
    }

    fn propose(&mut self, ctx: &Context, rng: &mut ChaCha8Rng) -> Result<Proposal, StrategyError> {
        let dim = ctx.team.active_traits().len();
        let grid = lattice(dim, self.options.step);
        let beta = beta_schedule(
            self.iteration,
            ctx.horizon,
            self.options.delta,
            self.options.beta_d,
        );
        self.iteration += 1;
        let mut target = Vec::with_capacity(ctx.n_tasks);
        for task in 0..ctx.n_tasks {
            crate::cancel::check()?;
            let (mu, sd) = ctx.maps.predict(task, &grid)?;
            let k = f64::from(rng.random_range(1..=self.options.max_multiplier.max(1)));
            let scores = ucb_scores(&[mu], &[sd], true, k * beta.max(0.0).sqrt());
            let best = argmax(&scores[0]);
            target.push(grid.row(best).iter().copied().collect());
        }
        projected(ctx, target, "fd")
    }
}

fn argmax(values: &[f64]) -> usize {
    let mut best = 0;
    for (i, &v) in values.iter().enumerate() {
        if v > values[best] {
            best = i;
        }
    }
    best
}

/// Options of IA.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IaOptions {
    /// Initial ball centres per task: `{0, 1/d, .., (d-1)/d}^U`.
    pub coarse_intervals: u32,
    pub delta: f64,
    pub beta_d: f64,
    pub max_multiplier: u32,
    pub radius_weight: f64,
    pub initial_radius: f64,
    pub radius_scale: f64,
    pub radius_limit: f64,
    pub maps: MapConfig,
}

impl Default for IaOptions {
    fn default() -> Self {
        IaOptions {
            coarse_intervals: 5,
            delta: 0.8,
            beta_d: 5.0,
            max_multiplier: 3,
            radius_weight: 2.0,
            initial_radius: 0.25,
            radius_scale: 0.01,
            radius_limit: 0.035,
            maps: MapConfig::paper(),
        }
    }
}

/// One task's zooming arm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TaskBall {
    pub center: Vec<f64>,
    pub radius: f64,
    pub pulls: u32,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Ia {
    options: IaOptions,
    balls: Option<Vec<Vec<TaskBall>>>,
    frozen: bool,
    iteration: usize,
}

/// IA's state as the engine head keeps it: all but its balls (stored as arms keyed
/// `task << 32 | index`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IaHead {
    /// Tasks with balls (`None` before the first proposal).
    tasks: Option<usize>,
    frozen: bool,
    iteration: usize,
}

const IA_TASK_SHIFT: u32 = 32;

impl Ia {
    pub fn new(options: IaOptions) -> Self {
        Ia {
            options,
            balls: None,
            frozen: false,
            iteration: 0,
        }
    }

    pub fn head(&self) -> IaHead {
        IaHead {
            tasks: self.balls.as_ref().map(Vec::len),
            frozen: self.frozen,
            iteration: self.iteration,
        }
    }

    fn key(task: usize, index: usize) -> i64 {
        ((task as i64) << IA_TASK_SHIFT) | index as i64
    }

    pub fn arms(&self) -> Vec<(i64, Arm)> {
        let mut out = Vec::new();
        for (task, balls) in self.balls.iter().flatten().enumerate() {
            out.extend(
                balls
                    .iter()
                    .enumerate()
                    .map(|(i, b)| (Self::key(task, i), task_arm(b))),
            );
        }
        out
    }

    /// The arms that differ from `before`'s (balls change in place or are appended), task by task.
    pub fn arm_changes(&self, before: &Ia) -> ArmChanges {
        let (old, new) = match (&before.balls, &self.balls) {
            (Some(old), Some(new)) if old.len() == new.len() => (old, new),
            (None, None) => return ArmChanges::default(),
            _ => {
                return ArmChanges {
                    clear: true,
                    upsert: self.arms(),
                };
            }
        };
        let mut changes = ArmChanges::default();
        for (task, (o, n)) in old.iter().zip(new).enumerate() {
            let c = list_changes(o, n, true, |i| Self::key(task, i), task_arm, |a, b| a == b);
            if c.clear {
                return ArmChanges {
                    clear: true,
                    upsert: self.arms(),
                };
            }
            changes.upsert.extend(c.upsert);
        }
        changes
    }

    /// The state of `head` and `arms` (ordered by key).
    pub fn restore(
        options: IaOptions,
        head: IaHead,
        arms: Vec<(i64, Arm)>,
    ) -> Result<Self, StrategyError> {
        let balls = match head.tasks {
            None => None,
            Some(tasks) => {
                let mut balls: Vec<Vec<TaskBall>> = vec![Vec::new(); tasks];
                for (key, arm) in arms {
                    let task = (key >> IA_TASK_SHIFT) as usize;
                    let index = (key & ((1 << IA_TASK_SHIFT) - 1)) as usize;
                    match balls.get_mut(task) {
                        Some(list) if list.len() == index => list.push(TaskBall {
                            center: arm.center,
                            radius: arm.radius,
                            pulls: arm.pulls,
                        }),
                        _ => {
                            return Err(StrategyError::Infeasible(format!(
                                "stored IA arm {key} is out of sequence"
                            )));
                        }
                    }
                }
                Some(balls)
            }
        };
        Ok(Ia {
            options,
            balls,
            frozen: head.frozen,
            iteration: head.iteration,
        })
    }

    fn initial_balls(&self, n_tasks: usize, dim: usize) -> Vec<Vec<TaskBall>> {
        let d = self.options.coarse_intervals.max(1) as usize;
        let grid = lattice(dim, 1.0 / d as f64);
        let balls: Vec<TaskBall> = (0..grid.nrows())
            .map(|i| TaskBall {
                center: grid.row(i).iter().copied().collect(),
                radius: self.options.initial_radius,
                pulls: 0,
            })
            .collect();
        vec![balls; n_tasks]
    }
}

impl Strategy for Ia {
    fn map_config(&self) -> MapConfig {
        self.options.maps.clone()
    }

    fn propose(&mut self, ctx: &Context, rng: &mut ChaCha8Rng) -> Result<Proposal, StrategyError> {
        let dim = ctx.team.active_traits().len();
        if self.balls.is_none() {
            self.balls = Some(self.initial_balls(ctx.n_tasks, dim));
        }
        let o = self.options.clone();
        let beta = beta_schedule(self.iteration, ctx.horizon, o.delta, o.beta_d);
        self.iteration += 1;
        let balls = self.balls.as_mut().expect("initialised");
        let mut target = Vec::with_capacity(ctx.n_tasks);
        let mut chosen = Vec::with_capacity(ctx.n_tasks);
        for (task, task_balls) in balls.iter().enumerate() {
            crate::cancel::check()?;
            let x = DMatrix::from_fn(task_balls.len(), dim, |i, j| task_balls[i].center[j]);
            let (mu, sd) = ctx.maps.predict(task, &x)?;
            let k = f64::from(rng.random_range(1..=o.max_multiplier.max(1)));
            let mut scores = ucb_scores(&[mu], &[sd], true, k * beta.max(0.0).sqrt()).remove(0);
            for (s, b) in scores.iter_mut().zip(task_balls) {
                *s += o.radius_weight * b.radius;
            }
            let best = argmax(&scores);
            chosen.push(best);
            target.push(task_balls[best].center.clone());
        }
        let proposal = projected(ctx, target, "ia")?;
        if !self.frozen {
            for (task, &b) in chosen.iter().enumerate() {
                let task_balls = &mut balls[task];
                let old = task_balls[b].clone();
                let pulls = old.pulls + 1;
                let r_new = zooming_radius(pulls, ctx.horizon, o.initial_radius, o.radius_scale);
                let shift = (old.radius + r_new) / 2.0;
                for sign in [1.0, -1.0] {
                    let center: Vec<f64> = old.center.iter().map(|c| c + sign * shift).collect();
                    if center.iter().all(|&c| (-1e-12..=1.0 + 1e-12).contains(&c)) {
                        task_balls.push(TaskBall {
                            center,
                            radius: r_new,
                            pulls: 0,
                        });
                    }
                }
                task_balls[b].pulls = pulls;
                task_balls[b].radius = r_new;
            }
            if balls
                .iter()
                .flatten()
                .any(|b| b.radius > 0.0 && b.radius <= o.radius_limit)
            {
                self.frozen = true;
            }
        }
        Ok(proposal)
    }

    fn team_changed(&mut self) {
        self.balls = None;
        self.frozen = false;
        self.iteration = 0;
    }
}

fn task_arm(b: &TaskBall) -> Arm {
    Arm {
        center: b.center.clone(),
        radius: b.radius,
        pulls: b.pulls,
    }
}

/// Options of US.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct UsOptions {
    /// Coarse intervals of `Y_D`, as CMTAB's.
    pub coarse_intervals: u32,
    pub maps: MapConfig,
}

impl Default for UsOptions {
    fn default() -> Self {
        UsOptions {
            coarse_intervals: 5,
            maps: MapConfig::paper(),
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Us {
    options: UsOptions,
}

impl Us {
    pub fn new(options: UsOptions) -> Self {
        Us { options }
    }
}

impl Strategy for Us {
    fn map_config(&self) -> MapConfig {
        self.options.maps.clone()
    }

    fn propose(&mut self, ctx: &Context, rng: &mut ChaCha8Rng) -> Result<Proposal, StrategyError> {
        let d = self.options.coarse_intervals.max(1) as i64;
        let tuples = coarse_tuples(ctx.n_tasks, d);
        if tuples.is_empty() {
            return Err(StrategyError::Infeasible(format!(
                "the coarse set is empty for {} tasks; raise coarse_intervals",
                ctx.n_tasks
            )));
        }
        let dim = ctx.team.active_traits().len();
        let mut target = vec![vec![0.0; dim]; ctx.n_tasks];
        for u in 0..dim {
            let t = &tuples[rng.random_range(0..tuples.len())];
            for (task, row) in target.iter_mut().enumerate() {
                row[u] = t[task] as f64 / d as f64;
            }
        }
        projected(ctx, target, "us")
    }
}

/// Random allocations: each robot to a task or idle, uniformly and independently; under the
/// mission's rules, uniformly among the allowed allocations.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct RandomAllocation;

impl Strategy for RandomAllocation {
    fn map_config(&self) -> MapConfig {
        MapConfig::default()
    }

    fn propose(&mut self, ctx: &Context, rng: &mut ChaCha8Rng) -> Result<Proposal, StrategyError> {
        if !ctx.constraints.is_empty() {
            // Under rules: uniformly among the allowed allocations.
            let rows = allowed_search(ctx)?.sample(rng)?.ok_or_else(none_allowed)?;
            return Ok(Proposal {
                allocation: Allocation::from_rows_unchecked(rows),
                target: None,
                reason: "random".into(),
            });
        }
        let mut rows = vec![vec![0u32; ctx.available.len()]; ctx.n_tasks];
        for (s, &count) in ctx.available.iter().enumerate() {
            crate::cancel::check()?;
            for _ in 0..count {
                let slot = rng.random_range(0..=ctx.n_tasks);
                if slot < ctx.n_tasks {
                    rows[slot][s] += 1;
                }
            }
        }
        Ok(Proposal {
            allocation: Allocation::from_rows_unchecked(rows),
            target: None,
            reason: "random".into(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lattice_covers_the_unit_cube_below_one() {
        let g = lattice(3, 0.2);
        assert_eq!(g.nrows(), 125);
        assert!(g.iter().all(|&v| (0.0..1.0).contains(&v)));
        assert_eq!(lattice(3, 0.04).nrows(), 15_625);
        assert_eq!(lattice(2, 0.1).nrows(), 100);
    }
}

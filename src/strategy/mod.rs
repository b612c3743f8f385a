//! Strategies: how the next coalition is chosen. The mission engine drives them.
//!
//! A strategy reads the mission's [`Context`] (team, robots available, per-task trait-reward
//! maps, history) and proposes an allocation; it may keep its own state (CMTAB's zooming balls)
//! and learn from each observation. Strategies are pure and deterministic given the RNG they are
//! handed; all their state is serialisable. They call the coalition solver, never storage.

mod allocation_ucb;
mod baselines;
pub mod cmtab;
mod common;

use std::ops::Add;

use nalgebra::DMatrix;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use allocation_ucb::{AllocationUcb, AllocationUcbOptions};
pub use baselines::{Fd, FdOptions, Ia, IaOptions, RandomAllocation, Us, UsOptions};
pub use cmtab::{Cmtab, CmtabOptions, Projection, RescaleOver};
pub use common::{PROJECTION_NODE_LIMIT, believed_best, beta_schedule, project, zooming_radius};

use crate::domain::{Allocation, Team};
use crate::gp::GpError;
use crate::model::{MapConfig, TraitRewardMaps};
use crate::solver::SolverError;

/// One observed trial as the engine records it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    pub allocation: Allocation,
    /// Raw task-trait aggregate `X Q` (tasks x all traits) of the team that ran it.
    pub aggregate: Vec<Vec<f64>>,
    pub rewards: Vec<f64>,
    /// Which team composition ran it (0 = the first).
    pub team_version: u32,
}

impl Observation {
    pub fn total(&self) -> f64 {
        self.rewards.iter().sum()
    }
}

/// What a strategy sees when it proposes.
pub struct Context<'a> {
    pub team: &'a Team,
    /// Robots of each species that may be used now (team counts minus reserved ones).
    pub available: &'a [u32],
    pub n_tasks: usize,
    /// The planned number of trials.
    pub horizon: usize,
    pub maps: &'a TraitRewardMaps,
    pub history: &'a [Observation],
}

impl Context<'_> {
    /// Normalised aggregate (tasks x active traits) of raw aggregate rows under the current team.
    pub fn normalise_rows(&self, raw: &[Vec<f64>]) -> DMatrix<f64> {
        let active = self.team.active_traits();
        let totals = self.team.totals();
        DMatrix::from_fn(raw.len(), active.len(), |m, k| {
            raw[m][active[k]] / totals[active[k]]
        })
    }
}

/// A proposed coalition.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Proposal {
    pub allocation: Allocation,
    /// The normalised target (tasks x active traits) the allocation was projected from, if any.
    pub target: Option<Vec<Vec<f64>>>,
    /// A short machine-readable account of why (e.g. `zoom`, `final`, `random`).
    pub reason: String,
}

#[derive(Debug, Error)]
pub enum StrategyError {
    #[error("model: {0}")]
    Model(#[from] GpError),
    #[error("solver: {0}")]
    Solver(#[from] SolverError),
    #[error("{0}")]
    Infeasible(String),
    /// The work was cancelled (see [`crate::cancel`]).
    #[error("{0}")]
    Cancelled(#[from] crate::cancel::Cancelled),
}

/// The behaviour every strategy implements.
pub trait Strategy {
    /// The maps this strategy wants the engine to keep.
    fn map_config(&self) -> MapConfig;
    /// The next coalition, within `ctx.available`.
    fn propose(&mut self, ctx: &Context, rng: &mut ChaCha8Rng) -> Result<Proposal, StrategyError>;
    /// Called after each observation has been added to the maps and history.
    fn observe(&mut self, _ctx: &Context, _observation: &Observation) {}
    /// Called when the team composition changes; strategy state tied to the old team is reset.
    fn team_changed(&mut self) {}
    /// Called when demonstrations were added or removed (the maps' priors changed).
    fn demonstrations_changed(&mut self) {}
}

/// A strategy chosen by name with its options (the serialisable configuration).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "name", content = "options", rename_all = "lowercase")]
pub enum StrategySpec {
    Cmtab(CmtabOptions),
    #[serde(rename = "allocation-ucb")]
    AllocationUcb(AllocationUcbOptions),
    Fd(FdOptions),
    Ia(IaOptions),
    Us(UsOptions),
    Random,
}

impl StrategySpec {
    /// The strategy a mission gets when it names none.
    pub const DEFAULT: &'static str = "allocation-ucb";

    /// Names accepted by [`StrategySpec::by_name`].
    pub const NAMES: [&'static str; 6] = ["cmtab", "allocation-ucb", "fd", "ia", "us", "random"];

    /// The strategy of that name with its default options.
    pub fn by_name(name: &str) -> Option<Self> {
        Some(match name {
            "cmtab" => StrategySpec::Cmtab(CmtabOptions::default()),
            "allocation-ucb" => StrategySpec::AllocationUcb(AllocationUcbOptions::default()),
            "fd" => StrategySpec::Fd(FdOptions::default()),
            "ia" => StrategySpec::Ia(IaOptions::default()),
            "us" => StrategySpec::Us(UsOptions::default()),
            "random" => StrategySpec::Random,
            _ => return None,
        })
    }

    pub fn name(&self) -> &'static str {
        match self {
            StrategySpec::Cmtab(_) => "cmtab",
            StrategySpec::AllocationUcb(_) => "allocation-ucb",
            StrategySpec::Fd(_) => "fd",
            StrategySpec::Ia(_) => "ia",
            StrategySpec::Us(_) => "us",
            StrategySpec::Random => "random",
        }
    }

    /// Checks that the strategy can run on `n_tasks` tasks over `n_traits` active traits; the
    /// error names the option and says why.
    pub fn check(&self, n_tasks: usize, n_traits: usize) -> Result<(), (String, String)> {
        const MAX_POINTS: f64 = 2e6;
        let too_many = |field: &str, what: &str, n: f64| {
            Err((
                format!("strategy_options.{field}"),
                format!(
                    "{what} would have {n:.3e} points for {n_tasks} tasks and {n_traits} traits (at most {MAX_POINTS:.0e}); change {field}"
                ),
            ))
        };
        let coarse = |d: u32, field: &str| -> Result<(), (String, String)> {
            let tuples = cmtab::coarse_tuples(n_tasks, i64::from(d)).len();
            if tuples == 0 {
                return Err((
                    format!("strategy_options.{field}"),
                    format!(
                        "{n_tasks} tasks cannot each get at least 1/{d} of a trait: {field} must exceed the number of tasks"
                    ),
                ));
            }
            let size = (tuples as f64).powi(n_traits as i32);
            if size > MAX_POINTS {
                return too_many(field, "the coarse set", size);
            }
            Ok(())
        };
        match self {
            StrategySpec::Cmtab(o) => coarse(o.coarse_intervals, "coarse_intervals"),
            StrategySpec::Us(o) => coarse(o.coarse_intervals, "coarse_intervals"),
            StrategySpec::Fd(o) => {
                if !(o.step > 0.0 && o.step < 1.0) {
                    return Err((
                        "strategy_options.step".into(),
                        "must be between 0 and 1".into(),
                    ));
                }
                let size = ((1.0 - 1e-9) / o.step)
                    .floor()
                    .add(1.0)
                    .powi(n_traits as i32);
                if size > MAX_POINTS {
                    too_many("step", "the fixed lattice", size)
                } else {
                    Ok(())
                }
            }
            StrategySpec::Ia(o) => {
                let size = f64::from(o.coarse_intervals.max(1)).powi(n_traits as i32);
                if size > MAX_POINTS {
                    too_many("coarse_intervals", "the initial balls", size)
                } else {
                    Ok(())
                }
            }
            StrategySpec::AllocationUcb(o) => {
                if o.delta <= 0.0
                    || o.delta >= 1.0
                    || o.beta_scale < 0.0
                    || !o.beta_scale.is_finite()
                {
                    return Err((
                        "strategy_options".into(),
                        "delta must be in (0, 1) and beta_scale non-negative".into(),
                    ));
                }
                if o.transfer_steps.is_empty() || o.transfer_steps.contains(&0) {
                    return Err((
                        "strategy_options.transfer_steps".into(),
                        "must list at least one move size, each at least 1".into(),
                    ));
                }
                Ok(())
            }
            StrategySpec::Random => Ok(()),
        }
    }

    pub fn build(&self) -> StrategyState {
        match self {
            StrategySpec::Cmtab(o) => StrategyState::Cmtab(Cmtab::new(o.clone())),
            StrategySpec::AllocationUcb(o) => {
                StrategyState::AllocationUcb(AllocationUcb::new(o.clone()))
            }
            StrategySpec::Fd(o) => StrategyState::Fd(Fd::new(o.clone())),
            StrategySpec::Ia(o) => StrategyState::Ia(Ia::new(o.clone())),
            StrategySpec::Us(o) => StrategyState::Us(Us::new(o.clone())),
            StrategySpec::Random => StrategyState::Random(RandomAllocation),
        }
    }
}

/// A running strategy and its state (serialisable, for persistence).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "name", content = "state", rename_all = "lowercase")]
pub enum StrategyState {
    Cmtab(Cmtab),
    #[serde(rename = "allocation-ucb")]
    AllocationUcb(AllocationUcb),
    Fd(Fd),
    Ia(Ia),
    Us(Us),
    Random(RandomAllocation),
}

impl StrategyState {
    fn inner(&self) -> &dyn Strategy {
        match self {
            StrategyState::Cmtab(s) => s,
            StrategyState::AllocationUcb(s) => s,
            StrategyState::Fd(s) => s,
            StrategyState::Ia(s) => s,
            StrategyState::Us(s) => s,
            StrategyState::Random(s) => s,
        }
    }

    fn inner_mut(&mut self) -> &mut dyn Strategy {
        match self {
            StrategyState::Cmtab(s) => s,
            StrategyState::AllocationUcb(s) => s,
            StrategyState::Fd(s) => s,
            StrategyState::Ia(s) => s,
            StrategyState::Us(s) => s,
            StrategyState::Random(s) => s,
        }
    }
}

impl Strategy for StrategyState {
    fn map_config(&self) -> MapConfig {
        self.inner().map_config()
    }
    fn propose(&mut self, ctx: &Context, rng: &mut ChaCha8Rng) -> Result<Proposal, StrategyError> {
        self.inner_mut().propose(ctx, rng)
    }
    fn observe(&mut self, ctx: &Context, observation: &Observation) {
        self.inner_mut().observe(ctx, observation)
    }
    fn team_changed(&mut self) {
        self.inner_mut().team_changed()
    }
    fn demonstrations_changed(&mut self) {
        self.inner_mut().demonstrations_changed()
    }
}

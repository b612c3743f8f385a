//! Strategies: how the next coalition is chosen. The mission engine drives them.
//!
//! A strategy reads the mission's [`Context`] (team, robots available, per-task trait-reward
//! maps, history) and proposes an allocation; it may keep its own state (CMTAB's zooming balls)
//! and learn from each observation. Strategies are pure and deterministic given the RNG they are
//! handed; all their state is serialisable. They call the coalition solver, never storage.
//!
//! Every numeric option has a documented range ([`ranges`]); [`StrategySpec::check`] enforces
//! them and the size limits that depend on the mission's shape, and
//! [`StrategySpec::check_team`] adds CMTAB's set-up work on a given team. Long loops poll the
//! cancellation token ([`crate::cancel`]) and end in [`StrategyError::Cancelled`].

mod allocation_ucb;
mod baselines;
pub mod cmtab;
mod common;
pub mod ranges;

use std::ops::Add;

use nalgebra::DMatrix;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use allocation_ucb::{
    AllocationUcb, AllocationUcbOptions, DEFAULT_EARLY_BETA, DEFAULT_INITIAL_RANDOM,
    DEFAULT_INITIAL_SPREAD, EarlyBeta, InitialSpread, MisfitBeta, RandomBeta, Sweep,
};
pub use baselines::{Fd, FdOptions, Ia, IaOptions, RandomAllocation, Us, UsOptions};
pub use cmtab::{Cmtab, CmtabOptions, Projection, RescaleOver};
pub use common::{PROJECTION_NODE_LIMIT, believed_best, beta_schedule, project, zooming_radius};

use crate::domain::{Allocation, Constraints, Team};
use crate::gp::GpError;
use crate::model::{MapConfig, TraitRewardMaps};
use crate::solver::SolverError;
use crate::solver::constrained::{AllowedResult, ConstrainedError};
use std::sync::Arc;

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
    /// The mission's rules, resolved against `team`: every proposal satisfies them.
    pub constraints: &'a Constraints,
    /// Robots of each species that may be used now (team counts minus reserved ones).
    pub available: &'a [u32],
    pub n_tasks: usize,
    /// The planned number of trials.
    pub horizon: usize,
    pub maps: &'a TraitRewardMaps,
    pub history: &'a [Observation],
    /// Raw task-trait aggregates (tasks x all traits) of the trials suggested and not yet
    /// observed: where the mission is already looking (their robots are not in `available`).
    pub pending: &'a [Vec<Vec<f64>>],
    /// What this context's searches under the rules share; a new context starts empty or with
    /// a search of the allowed allocations built before for the same rules, team and robots.
    pub cache: SearchCache,
}

/// What the searches of one [`Context`] under the mission's rules share, built on first use:
/// the search of the allowed allocations (the enumerated box, or a large team's integer
/// program with one allowed allocation) and the normalised aggregates of the box's rows. A
/// context lives for one proposal or one observation, so its team, rules and available robots
/// cannot change under it (a context with other robots available is a new context). The search
/// depends on those alone, so an engine may hand one built for an earlier context to a new one
/// ([`SearchCache::with_allowed`]).
#[derive(Debug, Default)]
pub struct SearchCache {
    allowed: std::sync::OnceLock<Arc<AllowedResult>>,
    normalised: std::sync::OnceLock<DMatrix<f64>>,
}

impl SearchCache {
    /// A cache that starts from a search of the allowed allocations built before for the same
    /// rules, team and robots available (it depends on nothing else), if any.
    pub fn with_allowed(allowed: Option<Arc<AllowedResult>>) -> Self {
        let cache = SearchCache::default();
        if let Some(allowed) = allowed {
            let _ = cache.allowed.set(allowed);
        }
        cache
    }

    /// The search of the allowed allocations this cache holds, if one was built or given.
    pub fn allowed(&self) -> Option<Arc<AllowedResult>> {
        self.allowed.get().cloned()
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

impl From<ConstrainedError> for StrategyError {
    fn from(e: ConstrainedError) -> Self {
        match e {
            ConstrainedError::Cancelled(c) => StrategyError::Cancelled(c),
            other => StrategyError::Infeasible(other.to_string()),
        }
    }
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

    /// `{"name": name, "options": ..}` ready to deserialise, the options a caller left out
    /// taken from the strategy's defaults field by field; inside a `maps` object given, at
    /// every depth (`{"maps": {"refit": {"sample": "nested"}}}` changes that field alone and
    /// keeps the strategy's kernel, bounds and phantom point). The other option objects
    /// (`early_beta`, ...) are taken whole, their own left-out fields at their documented
    /// values. What is stored then spells out every option, so a field added later with a
    /// default of its own (read as absent from options stored before it) never changes an
    /// existing mission. Unknown names and non-object options are left for the deserialiser
    /// to refuse.
    pub fn tagged_with_defaults(
        name: &str,
        options: Option<serde_json::Value>,
    ) -> serde_json::Value {
        let mut tagged = serde_json::json!({ "name": name });
        let defaults = Self::by_name(name)
            .and_then(|spec| serde_json::to_value(spec).ok())
            .and_then(|mut v| v.get_mut("options").map(serde_json::Value::take));
        match (defaults, options) {
            (
                Some(serde_json::Value::Object(mut merged)),
                Some(serde_json::Value::Object(mut given)),
            ) => {
                let maps = given.remove("maps");
                merged.extend(given);
                if let Some(maps) = maps {
                    merge_fields(
                        merged.entry("maps").or_insert(serde_json::Value::Null),
                        maps,
                    );
                }
                tagged["options"] = serde_json::Value::Object(merged);
            }
            (Some(defaults), None) => tagged["options"] = defaults,
            (_, Some(given)) => tagged["options"] = given,
            (None, None) => {}
        }
        tagged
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

    /// Checks that every option lies in its documented range ([`ranges`]) and that the strategy
    /// can run on `n_tasks` tasks over `n_traits` active traits (set sizes, lattices); the error
    /// names the option (`strategy_options.<field>`) and says why.
    pub fn check(&self, n_tasks: usize, n_traits: usize) -> Result<(), (String, String)> {
        use ranges::{int, real};
        let too_many = |field: &str, what: &str, n: f64, max: f64| {
            Err((
                format!("strategy_options.{field}"),
                format!(
                    "{what} would have {n:.3e} points for {n_tasks} tasks and {n_traits} traits (at most {max:.0e}); change {field}"
                ),
            ))
        };
        let coarse = |d: u32, field: &str, product: bool| -> Result<(), (String, String)> {
            int(field, u64::from(d), ranges::COARSE_INTERVALS)?;
            let tuples = cmtab::coarse_tuple_count(n_tasks, i64::from(d));
            if tuples == 0.0 {
                return Err((
                    format!("strategy_options.{field}"),
                    format!(
                        "{n_tasks} tasks cannot each get at least 1/{d} of a trait: {field} must exceed the number of tasks"
                    ),
                ));
            }
            if tuples > MAX_COARSE_TUPLES {
                return Err((
                    format!("strategy_options.{field}"),
                    format!(
                        "{tuples:.3e} coarse tuples per trait for {n_tasks} tasks (at most {MAX_COARSE_TUPLES:.0e}); lower {field}"
                    ),
                ));
            }
            let size = tuples.powi(n_traits as i32);
            if product && size > MAX_COARSE_POINTS {
                return too_many(field, "the coarse set", size, MAX_COARSE_POINTS);
            }
            Ok(())
        };
        let zooming = |delta: f64,
                       beta_d: f64,
                       radius_weight: f64,
                       initial_radius: f64,
                       radius_scale: f64,
                       radius_limit: f64| {
            real("delta", delta, ranges::DELTA)?;
            real("beta_d", beta_d, ranges::BETA_D)?;
            real("radius_weight", radius_weight, ranges::WEIGHT)?;
            real("initial_radius", initial_radius, ranges::INITIAL_RADIUS)?;
            real("radius_scale", radius_scale, ranges::RADIUS_SCALE)?;
            real("radius_limit", radius_limit, ranges::RADIUS_LIMIT)
        };
        match self {
            StrategySpec::Cmtab(o) => {
                coarse(o.coarse_intervals, "coarse_intervals", true)?;
                real("lattice_step", o.lattice_step, ranges::LATTICE_STEP)?;
                zooming(
                    o.delta,
                    o.beta_d,
                    o.radius_weight,
                    o.initial_radius,
                    o.radius_scale,
                    o.radius_limit,
                )?;
                real("beta_weight", o.beta_weight, ranges::WEIGHT)?;
                real(
                    "final_box_start",
                    o.final_box_start,
                    ranges::FINAL_BOX_START,
                )?;
                real("final_box_step", o.final_box_step, ranges::FINAL_BOX_STEP)?;
                let rounds = (1.0 / o.radius_limit - o.final_box_start) / o.final_box_step;
                if rounds > ranges::FINAL_BOX_ROUNDS {
                    return Err((
                        "strategy_options.final_box_step".into(),
                        format!(
                            "the final phase could widen its box {rounds:.3e} times (at most {:.0e}: (1 / radius_limit - final_box_start) / final_box_step); raise final_box_step",
                            ranges::FINAL_BOX_ROUNDS
                        ),
                    ));
                }
                int(
                    "final_max_candidates",
                    o.final_max_candidates as u64,
                    ranges::FINAL_MAX_CANDIDATES,
                )?;
                ranges::maps(&o.maps)?;
                let work =
                    cmtab_setup_work(n_tasks, n_traits, o.coarse_intervals, PROJECTION_BASE_COST);
                if work > CMTAB_SETUP_BUDGET {
                    return Err(cmtab_refusal(n_tasks, n_traits, o.coarse_intervals, work));
                }
                if o.rescale && o.rescale_over == RescaleOver::Grid {
                    let size =
                        cmtab::grid_size(n_tasks, n_traits, o.coarse_intervals, o.lattice_step);
                    if size > MAX_LATTICE_POINTS {
                        return too_many(
                            "rescale_over",
                            "the prediction grid",
                            size,
                            MAX_LATTICE_POINTS,
                        );
                    }
                }
                Ok(())
            }
            StrategySpec::Us(o) => {
                coarse(o.coarse_intervals, "coarse_intervals", false)?;
                ranges::maps(&o.maps)
            }
            StrategySpec::Fd(o) => {
                real("step", o.step, ranges::FD_STEP)?;
                real("delta", o.delta, ranges::DELTA)?;
                real("beta_d", o.beta_d, ranges::BETA_D)?;
                int(
                    "max_multiplier",
                    u64::from(o.max_multiplier),
                    ranges::MAX_MULTIPLIER,
                )?;
                ranges::maps(&o.maps)?;
                let size = ((1.0 - 1e-9) / o.step)
                    .floor()
                    .add(1.0)
                    .powi(n_traits as i32);
                if size > MAX_LATTICE_POINTS {
                    too_many("step", "the fixed lattice", size, MAX_LATTICE_POINTS)
                } else {
                    Ok(())
                }
            }
            StrategySpec::Ia(o) => {
                int(
                    "coarse_intervals",
                    u64::from(o.coarse_intervals),
                    ranges::COARSE_INTERVALS,
                )?;
                zooming(
                    o.delta,
                    o.beta_d,
                    o.radius_weight,
                    o.initial_radius,
                    o.radius_scale,
                    o.radius_limit,
                )?;
                int(
                    "max_multiplier",
                    u64::from(o.max_multiplier),
                    ranges::MAX_MULTIPLIER,
                )?;
                ranges::maps(&o.maps)?;
                let size = f64::from(o.coarse_intervals.max(1)).powi(n_traits as i32);
                if size > MAX_LATTICE_POINTS {
                    too_many(
                        "coarse_intervals",
                        "the initial balls",
                        size,
                        MAX_LATTICE_POINTS,
                    )
                } else {
                    Ok(())
                }
            }
            StrategySpec::AllocationUcb(o) => {
                int(
                    "initial_random",
                    o.initial_random as u64,
                    ranges::INITIAL_RANDOM,
                )?;
                real("delta", o.delta, ranges::DELTA)?;
                real("beta_scale", o.beta_scale, ranges::BETA_SCALE)?;
                if let Some(misfit) = &o.misfit_beta {
                    real(
                        "misfit_beta.noise_variance",
                        misfit.noise_variance,
                        ranges::GP_NOISE_VARIANCE,
                    )?;
                    real(
                        "misfit_beta.beta_scale",
                        misfit.beta_scale,
                        ranges::BETA_SCALE,
                    )?;
                    int(
                        "misfit_beta.after",
                        misfit.after as u64,
                        ranges::INITIAL_RANDOM,
                    )?;
                }
                if let Some(random) = &o.random_beta {
                    real("random_beta.shape", random.shape, ranges::RANDOM_BETA_SHAPE)?;
                }
                if let Some(n) = o.initial_random_with_prior {
                    int(
                        "initial_random_with_prior",
                        n as u64,
                        ranges::INITIAL_RANDOM,
                    )?;
                }
                if let Some(spread) = &o.initial_spread {
                    int(
                        "initial_spread.candidates",
                        spread.candidates as u64,
                        ranges::SPREAD_CANDIDATES,
                    )?;
                }
                if let Some(early) = &o.early_beta {
                    real(
                        "early_beta.beta_scale",
                        early.beta_scale,
                        ranges::BETA_SCALE,
                    )?;
                    int("early_beta.until", early.until as u64, ranges::EARLY_TRIALS)?;
                    int("early_beta.taper", early.taper as u64, ranges::EARLY_TRIALS)?;
                }
                if let Some(sweep) = &o.sweep {
                    int("sweep.every", sweep.every as u64, ranges::SWEEP_EVERY)?;
                    int("sweep.after", sweep.after as u64, ranges::EARLY_TRIALS)?;
                    if let Some(until) = sweep.until {
                        int("sweep.until", until as u64, ranges::EARLY_TRIALS)?;
                    }
                    real("sweep.beta_scale", sweep.beta_scale, ranges::BETA_SCALE)?;
                    if let Some(noise) = sweep.noise_variance {
                        real("sweep.noise_variance", noise, ranges::GP_NOISE_VARIANCE)?;
                    }
                    if let Some(share) = sweep.max_coverage {
                        real("sweep.max_coverage", share, ranges::SWEEP_MAX_COVERAGE)?;
                    }
                    if let Some(tasks) = sweep.reference_tasks {
                        int(
                            "sweep.reference_tasks",
                            tasks as u64,
                            ranges::SWEEP_REFERENCE_TASKS,
                        )?;
                    }
                }
                int("max_rows", o.max_rows as u64, ranges::MAX_ROWS)?;
                int(
                    "transfer_steps",
                    o.transfer_steps.len() as u64,
                    ranges::TRANSFER_STEPS_LEN,
                )
                .map_err(|(field, reason)| (field, format!("the number of move sizes {reason}")))?;
                for (i, &k) in o.transfer_steps.iter().enumerate() {
                    int(
                        &format!("transfer_steps[{i}]"),
                        u64::from(k),
                        ranges::TRANSFER_STEP,
                    )?;
                }
                int(
                    "random_starts",
                    o.random_starts as u64,
                    ranges::RANDOM_STARTS,
                )?;
                ranges::maps(&o.maps)
            }
            StrategySpec::Random => Ok(()),
        }
    }

    /// [`Self::check`], plus the limits that depend on the team: CMTAB's set-up projects every
    /// element of its coarse set onto the team's allocations, so its work is estimated with the
    /// team's projection cost and refused beyond [`CMTAB_SETUP_BUDGET`].
    pub fn check_team(&self, n_tasks: usize, team: &Team) -> Result<(), (String, String)> {
        let n_traits = team.active_traits().len();
        self.check(n_tasks, n_traits)?;
        if let StrategySpec::Cmtab(o) = self {
            let cost = projection_cost(n_tasks, &team.counts());
            let work = cmtab_setup_work(n_tasks, n_traits, o.coarse_intervals, cost);
            if work > CMTAB_SETUP_BUDGET {
                return Err(cmtab_refusal(n_tasks, n_traits, o.coarse_intervals, work));
            }
        }
        Ok(())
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

/// Most per-trait tuples of a coarse set (CMTAB, US: US enumerates them at every step).
pub const MAX_COARSE_TUPLES: f64 = 1e5;

/// Most points of a coarse set `Y_D` (CMTAB; its set-up work is bounded separately).
pub const MAX_COARSE_POINTS: f64 = 2e6;

/// Most points of a lattice predicted at every step (FD's lattice, IA's initial balls, CMTAB's
/// `rescale_over = grid`): each is a GP prediction per task and step.
pub const MAX_LATTICE_POINTS: f64 = 1e5;

/// Work units (one unit is about one neighbourhood combination scored, ~50 ns) a CMTAB set-up
/// may cost: ten seconds by this estimate (most set-ups inside it take well under that).
pub const CMTAB_SETUP_BUDGET: f64 = 2e8;

/// Work units of one projection on a small team (the `table` engine on a box of a few hundred
/// rows: about half a millisecond).
pub const PROJECTION_BASE_COST: f64 = 1e4;

/// Work units of one projection on a team too large for the `table` engine (branch and bound
/// over QP relaxations: a strict projection there takes from a tenth of a second to many
/// seconds).
pub const PROJECTION_RELAX_COST: f64 = 2e6;

/// Estimated cost (work units) of one strict projection for `n_tasks` tasks onto a team with
/// these species counts: a base cost plus the per-task enumeration of the species box when the
/// exact `table` engine takes it, else [`PROJECTION_RELAX_COST`].
pub fn projection_cost(n_tasks: usize, counts: &[u32]) -> f64 {
    let rows = crate::solver::box_row_count(counts);
    if rows <= (1u64 << 20) as f64 && rows * n_tasks as f64 <= (1u64 << 22) as f64 {
        PROJECTION_BASE_COST + rows * n_tasks as f64 / 5.0
    } else {
        PROJECTION_RELAX_COST
    }
}

/// Estimated work (units) of CMTAB's set-up and first selection: every point of `Y_D` is
/// projected (`projection` units each)
/// and becomes a ball whose neighbourhood combinations (at most `5^M`) are scored.
pub fn cmtab_setup_work(
    n_tasks: usize,
    n_traits: usize,
    coarse_intervals: u32,
    projection: f64,
) -> f64 {
    let tuples = cmtab::coarse_tuple_count(n_tasks, i64::from(coarse_intervals));
    let points = tuples.powi(n_traits as i32);
    points * (projection + 5f64.powi(n_tasks as i32))
}

fn cmtab_refusal(n_tasks: usize, n_traits: usize, d: u32, work: f64) -> (String, String) {
    let tuples = cmtab::coarse_tuple_count(n_tasks, i64::from(d));
    (
        "strategy_options.coarse_intervals".into(),
        format!(
            "CMTAB's set-up would project {:.3e} coarse targets and score up to {:.3e} neighbourhood combinations each for {n_tasks} tasks and {n_traits} traits: about {:.0} s of work (at most {:.0} s); lower coarse_intervals (it must exceed the number of tasks), use fewer tasks or traits, or use allocation-ucb",
            tuples.powi(n_traits as i32),
            5f64.powi(n_tasks as i32),
            work * 5e-8,
            CMTAB_SETUP_BUDGET * 5e-8
        ),
    )
}

/// One zooming arm as stored apart from the engine head: a ball's centre, radius and pulls.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Arm {
    pub center: Vec<f64>,
    pub radius: f64,
    pub pulls: u32,
}

/// How a strategy's stored arms change with one write: `clear` drops every stored arm first;
/// `upsert` writes (inserts or replaces) these, by key.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ArmChanges {
    pub clear: bool,
    pub upsert: Vec<(i64, Arm)>,
}

impl ArmChanges {
    pub fn is_empty(&self) -> bool {
        !self.clear && self.upsert.is_empty()
    }
}

/// The changes from the arm list `old` to `new`, whose arms are changed in place or appended
/// (`same` tells equal arms apart); a list that shrank, or whose frame changed
/// (`!same_frame`), is rewritten whole.
fn list_changes<T>(
    old: &[T],
    new: &[T],
    same_frame: bool,
    key: impl Fn(usize) -> i64,
    arm: impl Fn(&T) -> Arm,
    same: impl Fn(&T, &T) -> bool,
) -> ArmChanges {
    if !same_frame || new.len() < old.len() {
        return ArmChanges {
            clear: true,
            upsert: new
                .iter()
                .enumerate()
                .map(|(i, b)| (key(i), arm(b)))
                .collect(),
        };
    }
    let upsert = new
        .iter()
        .enumerate()
        .filter(|(i, b)| old.get(*i).is_none_or(|o| !same(o, b)))
        .map(|(i, b)| (key(i), arm(b)))
        .collect();
    ArmChanges {
        clear: false,
        upsert,
    }
}

/// What the engine head keeps of a strategy's state: its small part. Options come from the
/// mission's [`StrategySpec`]; zooming balls are stored as arms; what derives from those and
/// from the record is rebuilt.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "name", rename_all = "lowercase", deny_unknown_fields)]
pub enum StrategyHead {
    Cmtab(cmtab::CmtabHead),
    #[serde(rename = "allocation-ucb")]
    AllocationUcb {
        #[serde(default, skip_serializing_if = "Option::is_none")]
        last: Option<Vec<Vec<u32>>>,
    },
    Fd {
        iteration: usize,
    },
    Ia(baselines::IaHead),
    Us,
    Random,
}

impl StrategyState {
    /// The small part of the state (see [`StrategyHead`]).
    pub fn head(&self) -> StrategyHead {
        match self {
            StrategyState::Cmtab(s) => StrategyHead::Cmtab(s.head()),
            StrategyState::AllocationUcb(s) => StrategyHead::AllocationUcb { last: s.head() },
            StrategyState::Fd(s) => StrategyHead::Fd {
                iteration: s.head(),
            },
            StrategyState::Ia(s) => StrategyHead::Ia(s.head()),
            StrategyState::Us(_) => StrategyHead::Us,
            StrategyState::Random(_) => StrategyHead::Random,
        }
    }

    /// Every arm, ordered by key.
    pub fn arms(&self) -> Vec<(i64, Arm)> {
        match self {
            StrategyState::Cmtab(s) => s.arms(),
            StrategyState::Ia(s) => s.arms(),
            _ => Vec::new(),
        }
    }

    /// The arms to write after `before` became `self` (the same strategy).
    pub fn arm_changes(&self, before: &StrategyState) -> ArmChanges {
        match (self, before) {
            (StrategyState::Cmtab(s), StrategyState::Cmtab(b)) => s.arm_changes(b),
            (StrategyState::Ia(s), StrategyState::Ia(b)) => s.arm_changes(b),
            _ => ArmChanges {
                clear: true,
                upsert: self.arms(),
            },
        }
    }

    /// The state of `spec` with this `head` and these `arms` (ordered by key), what derives
    /// from them rebuilt against the record in `ctx`.
    pub fn restore(
        spec: &StrategySpec,
        head: StrategyHead,
        arms: Vec<(i64, Arm)>,
        ctx: &Context,
    ) -> Result<StrategyState, StrategyError> {
        let mismatch = || {
            StrategyError::Infeasible(format!(
                "the stored strategy head is not one of {}",
                spec.name()
            ))
        };
        Ok(match (spec, head) {
            (StrategySpec::Cmtab(o), StrategyHead::Cmtab(head)) => {
                StrategyState::Cmtab(Cmtab::restore(o.clone(), head, arms, ctx)?)
            }
            (StrategySpec::AllocationUcb(o), StrategyHead::AllocationUcb { last }) => {
                StrategyState::AllocationUcb(AllocationUcb::restore(o.clone(), last))
            }
            (StrategySpec::Fd(o), StrategyHead::Fd { iteration }) => {
                StrategyState::Fd(Fd::restore(o.clone(), iteration))
            }
            (StrategySpec::Ia(o), StrategyHead::Ia(head)) => {
                StrategyState::Ia(Ia::restore(o.clone(), head, arms)?)
            }
            (StrategySpec::Us(_), StrategyHead::Us)
            | (StrategySpec::Random, StrategyHead::Random) => spec.build(),
            _ => return Err(mismatch()),
        })
    }

    /// Completes a state read from a whole-engine state of the previous storage format (see
    /// [`Cmtab::settle_legacy`]); false when it could not be completed exactly.
    pub fn settle_legacy(&mut self, ctx: &Context) -> Result<bool, StrategyError> {
        match self {
            StrategyState::Cmtab(s) => s.settle_legacy(ctx),
            _ => Ok(true),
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

/// `given` laid over `base`: objects field by field at every depth, anything else (a number,
/// a list, `null`) replacing what was there.
fn merge_fields(base: &mut serde_json::Value, given: serde_json::Value) {
    match (base, given) {
        (serde_json::Value::Object(base), serde_json::Value::Object(given)) => {
            for (key, value) in given {
                match base.get_mut(&key) {
                    Some(slot) => merge_fields(slot, value),
                    None => {
                        base.insert(key, value);
                    }
                }
            }
        }
        (base, given) => *base = given,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::SpeciesSpec;
    use crate::gp::{Bounds, GpConfig};

    fn allocation_ucb(value: serde_json::Value) -> AllocationUcbOptions {
        match serde_json::from_value(value).expect("deserialises") {
            StrategySpec::AllocationUcb(o) => o,
            other => panic!("not allocation-ucb: {other:?}"),
        }
    }

    /// Options left out take the strategy's defaults field by field, while options stored
    /// before a field existed (read directly) keep it absent, so their missions keep their
    /// proposals.
    #[test]
    fn options_left_out_take_the_defaults_and_stored_options_keep_their_fields() {
        let defaults = AllocationUcbOptions::default();
        assert!(
            defaults.early_beta.is_some()
                && defaults.misfit_beta.is_some()
                && defaults.initial_spread.is_some()
                && defaults.initial_random_with_prior.is_some()
                && defaults.sweep.is_some()
        );
        let none = allocation_ucb(StrategySpec::tagged_with_defaults("allocation-ucb", None));
        assert_eq!(none, defaults);
        let partial = allocation_ucb(StrategySpec::tagged_with_defaults(
            "allocation-ucb",
            Some(serde_json::json!({"beta_scale": 0.2})),
        ));
        assert_eq!(partial.beta_scale, 0.2);
        assert_eq!(partial.early_beta, defaults.early_beta);
        assert_eq!(partial.initial_random, defaults.initial_random);
        assert_eq!(partial.misfit_beta, defaults.misfit_beta);
        assert_eq!(partial.initial_spread, defaults.initial_spread);
        assert_eq!(
            partial.initial_random_with_prior,
            defaults.initial_random_with_prior
        );
        let off = allocation_ucb(StrategySpec::tagged_with_defaults(
            "allocation-ucb",
            Some(
                serde_json::json!({"early_beta": null, "misfit_beta": null, "initial_spread": null}),
            ),
        ));
        assert_eq!(off.early_beta, None);
        assert_eq!(off.misfit_beta, None);
        assert_eq!(off.initial_spread, None);
        // Inside `maps`, left-out fields keep the strategy's defaults at every depth; a value
        // given (a number, `null`) replaces the default's.
        let maps = allocation_ucb(StrategySpec::tagged_with_defaults(
            "allocation-ucb",
            Some(serde_json::json!({"maps": {
                "refit": {"every": 5},
                "gp": {"length_scale_bounds": {"lower": 0.05}, "restarts": 3}
            }})),
        ));
        let mut want = defaults.clone();
        want.maps.refit.every = 5;
        want.maps.gp.length_scale_bounds.lower = 0.05;
        want.maps.gp.restarts = 3;
        assert_eq!(maps, want);
        // Other option objects are taken whole: `early_beta` without `taper` has none.
        let early = allocation_ucb(StrategySpec::tagged_with_defaults(
            "allocation-ucb",
            Some(serde_json::json!({"early_beta": {"beta_scale": 0.4, "until": 60}})),
        ));
        assert_eq!(early.early_beta.unwrap().taper, 0);
        // Options stored before a field was on by default: every other field spelled out.
        type TurnOff = fn(&mut AllocationUcbOptions);
        let fields: [(&str, TurnOff); 5] = [
            ("early_beta", |o| o.early_beta = None),
            ("sweep", |o| o.sweep = None),
            ("misfit_beta", |o| o.misfit_beta = None),
            ("initial_spread", |o| o.initial_spread = None),
            ("initial_random_with_prior", |o| {
                o.initial_random_with_prior = None
            }),
        ];
        for (field, off) in fields {
            let mut stored =
                serde_json::to_value(StrategySpec::AllocationUcb(defaults.clone())).unwrap();
            stored["options"].as_object_mut().unwrap().remove(field);
            let mut want = defaults.clone();
            off(&mut want);
            assert_eq!(allocation_ucb(stored), want, "{field}");
        }
        // The maps' merging of repeated inputs, stored before it existed: off.
        assert!(defaults.maps.gp.merge_repeats);
        let mut stored =
            serde_json::to_value(StrategySpec::AllocationUcb(defaults.clone())).unwrap();
        let gp = stored["options"]["maps"]["gp"].as_object_mut().unwrap();
        assert!(gp.remove("merge_repeats").is_some());
        let mut want = defaults.clone();
        want.maps.gp.merge_repeats = false;
        assert_eq!(allocation_ucb(stored), want);
        // The nested fit sample, stored before it was the default: the stride.
        assert_eq!(defaults.maps.refit.sample, crate::model::FitSample::Nested);
        let mut stored =
            serde_json::to_value(StrategySpec::AllocationUcb(defaults.clone())).unwrap();
        let refit = stored["options"]["maps"]["refit"].as_object_mut().unwrap();
        assert!(refit.remove("sample").is_some());
        let mut want = defaults.clone();
        want.maps.refit.sample = crate::model::FitSample::Strided;
        assert_eq!(allocation_ucb(stored), want);
        // Sweeps stored before `with_prior` existed ran under a demonstration prior too.
        let mut stored =
            serde_json::to_value(StrategySpec::AllocationUcb(defaults.clone())).unwrap();
        let sweep = stored["options"]["sweep"].as_object_mut().unwrap();
        assert_eq!(sweep.remove("with_prior"), Some(serde_json::json!(false)));
        let mut want = defaults.clone();
        want.sweep = want.sweep.map(|sweep| Sweep {
            with_prior: true,
            ..sweep
        });
        assert_eq!(allocation_ucb(stored), want);
        // What is stored now round-trips.
        let stored = serde_json::to_value(StrategySpec::AllocationUcb(defaults.clone())).unwrap();
        assert_eq!(allocation_ucb(stored), defaults);
        // Random has no options; an unknown name is left for the deserialiser to refuse.
        assert_eq!(
            StrategySpec::tagged_with_defaults("random", None),
            serde_json::json!({"name": "random"})
        );
        assert!(
            serde_json::from_value::<StrategySpec>(StrategySpec::tagged_with_defaults(
                "nope",
                Some(serde_json::json!({}))
            ))
            .is_err()
        );
    }

    fn refused(spec: &StrategySpec, tasks: usize, traits: usize) -> (String, String) {
        spec.check(tasks, traits).expect_err("should be refused")
    }

    #[test]
    fn every_default_passes_on_the_paper_shape() {
        for name in StrategySpec::NAMES {
            let spec = StrategySpec::by_name(name).unwrap();
            spec.check(3, 3)
                .unwrap_or_else(|e| panic!("{name} defaults refused: {e:?}"));
        }
        // And allocation-ucb, random at any size.
        for (m, u) in [(1, 1), (8, 4), (20, 16), (256, 64)] {
            StrategySpec::by_name("allocation-ucb")
                .unwrap()
                .check(m, u)
                .unwrap();
            StrategySpec::Random.check(m, u).unwrap();
        }
        // The paper preset of the maps and the default maps pass on their own too.
        ranges::maps(&MapConfig::paper()).unwrap();
        ranges::maps(&MapConfig::default()).unwrap();
    }

    #[test]
    fn absurd_values_are_refused_naming_the_field() {
        let ucb = AllocationUcbOptions::default();
        let sweep = Sweep {
            every: 3,
            after: 20,
            beta_scale: 0.3,
            ..super::allocation_ucb::UNGATED_SWEEP
        };
        let with_gp = |f: &dyn Fn(&mut GpConfig)| {
            let mut o = ucb.clone();
            f(&mut o.maps.gp);
            StrategySpec::AllocationUcb(o)
        };
        let cases: Vec<(StrategySpec, &str)> = vec![
            (
                with_gp(&|g| g.restarts = 1_000_000),
                "strategy_options.maps.gp.restarts",
            ),
            (
                with_gp(&|g| g.optimizer.max_iterations = 1_000_000_000),
                "strategy_options.maps.gp.optimizer.max_iterations",
            ),
            (
                with_gp(&|g| g.optimizer.memory = 0),
                "strategy_options.maps.gp.optimizer.memory",
            ),
            (
                with_gp(&|g| g.length_scale_bounds = Bounds::new(10.0, 0.1)),
                "strategy_options.maps.gp.length_scale_bounds",
            ),
            (
                with_gp(&|g| g.signal_variance_bounds = Bounds::new(0.0, 1.0)),
                "strategy_options.maps.gp.signal_variance_bounds",
            ),
            (
                with_gp(&|g| g.noise_variance_bounds = Bounds::new(-1.0, 1.0)),
                "strategy_options.maps.gp.noise_variance_bounds",
            ),
            (
                with_gp(&|g| g.alpha = f64::NAN),
                "strategy_options.maps.gp.alpha",
            ),
            (
                with_gp(&|g| g.max_jitter = 1e9),
                "strategy_options.maps.gp.max_jitter",
            ),
            (
                with_gp(&|g| g.length_scale = 0.0),
                "strategy_options.maps.gp.length_scale",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    random_starts: 1_000_000,
                    ..ucb.clone()
                }),
                "strategy_options.random_starts",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    max_rows: 1_000_000_000_000,
                    ..ucb.clone()
                }),
                "strategy_options.max_rows",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    initial_random: 1_000_000_000,
                    ..ucb.clone()
                }),
                "strategy_options.initial_random",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    random_beta: Some(RandomBeta { shape: 0.0 }),
                    ..ucb.clone()
                }),
                "strategy_options.random_beta.shape",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    random_beta: Some(RandomBeta { shape: f64::NAN }),
                    ..ucb.clone()
                }),
                "strategy_options.random_beta.shape",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    initial_random_with_prior: Some(1_000_000_000),
                    ..ucb.clone()
                }),
                "strategy_options.initial_random_with_prior",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    initial_spread: Some(InitialSpread { candidates: 0 }),
                    ..ucb.clone()
                }),
                "strategy_options.initial_spread.candidates",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    sweep: Some(Sweep { every: 0, ..sweep }),
                    ..ucb.clone()
                }),
                "strategy_options.sweep.every",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    sweep: Some(Sweep {
                        until: Some(1_000_000_000),
                        ..sweep
                    }),
                    ..ucb.clone()
                }),
                "strategy_options.sweep.until",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    sweep: Some(Sweep {
                        beta_scale: f64::INFINITY,
                        ..sweep
                    }),
                    ..ucb.clone()
                }),
                "strategy_options.sweep.beta_scale",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    sweep: Some(Sweep {
                        noise_variance: Some(f64::NAN),
                        ..sweep
                    }),
                    ..ucb.clone()
                }),
                "strategy_options.sweep.noise_variance",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    sweep: Some(Sweep {
                        max_coverage: Some(1.5),
                        ..sweep
                    }),
                    ..ucb.clone()
                }),
                "strategy_options.sweep.max_coverage",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    sweep: Some(Sweep {
                        reference_tasks: Some(0),
                        ..sweep
                    }),
                    ..ucb.clone()
                }),
                "strategy_options.sweep.reference_tasks",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    initial_spread: Some(InitialSpread {
                        candidates: 1_000_000,
                    }),
                    ..ucb.clone()
                }),
                "strategy_options.initial_spread.candidates",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    beta_scale: 1e308,
                    ..ucb.clone()
                }),
                "strategy_options.beta_scale",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    delta: 1.0,
                    ..ucb.clone()
                }),
                "strategy_options.delta",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    transfer_steps: vec![1, 0],
                    ..ucb.clone()
                }),
                "strategy_options.transfer_steps[1]",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    transfer_steps: vec![],
                    ..ucb.clone()
                }),
                "strategy_options.transfer_steps",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    maps: MapConfig {
                        refit: crate::model::RefitSchedule {
                            max_fit_points: 100_000,
                            ..Default::default()
                        },
                        ..ucb.maps.clone()
                    },
                    ..ucb.clone()
                }),
                "strategy_options.maps.refit.max_fit_points",
            ),
            (
                StrategySpec::AllocationUcb(AllocationUcbOptions {
                    maps: MapConfig {
                        refit: crate::model::RefitSchedule {
                            every: 0,
                            ..Default::default()
                        },
                        ..ucb.maps.clone()
                    },
                    ..ucb.clone()
                }),
                "strategy_options.maps.refit.every",
            ),
            (
                StrategySpec::Cmtab(CmtabOptions {
                    lattice_step: 0.0,
                    ..CmtabOptions::default()
                }),
                "strategy_options.lattice_step",
            ),
            (
                StrategySpec::Cmtab(CmtabOptions {
                    radius_limit: 0.0,
                    ..CmtabOptions::default()
                }),
                "strategy_options.radius_limit",
            ),
            (
                StrategySpec::Cmtab(CmtabOptions {
                    final_box_step: 0.0,
                    ..CmtabOptions::default()
                }),
                "strategy_options.final_box_step",
            ),
            (
                StrategySpec::Cmtab(CmtabOptions {
                    radius_limit: 1e-3,
                    final_box_step: 0.01,
                    final_box_start: 1e-3,
                    ..CmtabOptions::default()
                }),
                "strategy_options.final_box_step",
            ),
            (
                StrategySpec::Cmtab(CmtabOptions {
                    beta_weight: f64::INFINITY,
                    ..CmtabOptions::default()
                }),
                "strategy_options.beta_weight",
            ),
            (
                StrategySpec::Cmtab(CmtabOptions {
                    coarse_intervals: 1_000,
                    ..CmtabOptions::default()
                }),
                "strategy_options.coarse_intervals",
            ),
            (
                StrategySpec::Cmtab(CmtabOptions {
                    rescale_over: RescaleOver::Grid,
                    lattice_step: 0.001,
                    ..CmtabOptions::default()
                }),
                "strategy_options.rescale_over",
            ),
            (
                StrategySpec::Fd(FdOptions {
                    step: 0.0001,
                    ..FdOptions::default()
                }),
                "strategy_options.step",
            ),
            (
                StrategySpec::Fd(FdOptions {
                    max_multiplier: 0,
                    ..FdOptions::default()
                }),
                "strategy_options.max_multiplier",
            ),
            (
                StrategySpec::Fd(FdOptions {
                    beta_d: 0.0,
                    ..FdOptions::default()
                }),
                "strategy_options.beta_d",
            ),
            (
                StrategySpec::Ia(IaOptions {
                    initial_radius: 0.0,
                    ..IaOptions::default()
                }),
                "strategy_options.initial_radius",
            ),
            (
                StrategySpec::Ia(IaOptions {
                    coarse_intervals: 90,
                    ..IaOptions::default()
                }),
                "strategy_options.coarse_intervals",
            ),
            (
                StrategySpec::Us(UsOptions {
                    coarse_intervals: 0,
                    ..UsOptions::default()
                }),
                "strategy_options.coarse_intervals",
            ),
        ];
        // US with C(100, 8) = 1.9e11 tuples: refused without enumerating them.
        let (field, _) = refused(
            &StrategySpec::Us(UsOptions {
                coarse_intervals: 100,
                ..UsOptions::default()
            }),
            8,
            3,
        );
        assert_eq!(field, "strategy_options.coarse_intervals");
        for (spec, field) in cases {
            let (got, reason) = refused(&spec, 3, 3);
            assert_eq!(got, field, "{reason}");
            assert!(!reason.is_empty());
        }
        // The reason states the range.
        let (_, reason) = refused(&with_gp(&|g| g.restarts = 1_000_000), 3, 3);
        assert!(reason.contains("0..=50"), "{reason}");
        let (_, reason) = refused(
            &with_gp(&|g| g.length_scale_bounds = Bounds::new(10.0, 0.1)),
            3,
            3,
        );
        assert!(reason.contains("must not exceed"), "{reason}");
    }

    #[test]
    fn cmtab_set_ups_that_cannot_finish_are_refused() {
        let cmtab = |d| {
            StrategySpec::Cmtab(CmtabOptions {
                coarse_intervals: d,
                ..CmtabOptions::default()
            })
        };
        // The probe's case: 9 intervals at 8 tasks x 4 traits.
        let (field, reason) = refused(&cmtab(9), 8, 4);
        assert_eq!(field, "strategy_options.coarse_intervals");
        assert!(reason.contains("set-up"), "{reason}");
        // The paper's shape, and one more trait, are fine.
        cmtab(5).check(3, 3).unwrap();
        cmtab(5).check(3, 4).unwrap();
        // On a team too large for the exact projection engine, even the paper's coarse set is
        // too much; on the paper-sized team it is fine.
        let team = |count: u32, species: usize| {
            let specs: Vec<SpeciesSpec> = (0..species)
                .map(|s| SpeciesSpec {
                    name: format!("s{s}"),
                    count,
                    traits: vec![1.0 + s as f64, 2.0, 3.0],
                })
                .collect();
            Team::new(&["a", "b", "c"], &specs).unwrap()
        };
        cmtab(5).check_team(3, &team(3, 4)).unwrap();
        let (field, _) = cmtab(5).check_team(3, &team(15, 8)).unwrap_err();
        assert_eq!(field, "strategy_options.coarse_intervals");
        // Other strategies do not care about the team's size.
        StrategySpec::by_name("allocation-ucb")
            .unwrap()
            .check_team(3, &team(15, 8))
            .unwrap();
    }

    #[test]
    fn the_range_table_lists_every_range() {
        let rows = ranges::table();
        assert!(rows.len() >= 30);
        assert!(
            rows.iter()
                .all(|(name, range)| !name.is_empty() && !range.is_empty())
        );
    }
}

//! `allocation-ucb`: GP-UCB directly over the team's feasible integer allocations.
//!
//! The total reward is a sum of per-task maps coupled only by the species counts, so the UCB
//! acquisition `sum_m mu_m(x_m Q / T) + sqrt(beta_t) sd_m(x_m Q / T)` is maximised over the
//! allocations themselves — no trait grid, no projection that can land far from the chosen
//! target:
//! - *exactly* by max-plus convolution over the species box (`solver::best_allocation`) when a
//!   task's box has at most `max_rows` rows (the paper's teams: at most 14,641);
//! - otherwise by steepest-ascent robot transfers (`solver::climb_allocation`) from several
//!   starts, climbed in parallel: the empty allocation (a greedy build), the previous proposal,
//!   the best observed allocation and `random_starts` uniform random ones; the best end point
//!   wins (the first in that order among equals, whatever the threads).
//!
//! `beta_t` follows Srinivas et al.'s finite-domain rule `2 ln(|D| t^2 pi^2 / (6 delta))`,
//! scaled by `beta_scale` (the theory's constant is known to over-explore in practice), and by
//! a larger scale over the first observations ([`EarlyBeta`]); the first `initial_random`
//! trials are random allocations spread over the tasks' trait spaces ([`InitialSpread`]) (by
//! default none once demonstrations have given the maps a prior), and a
//! task whose map calls much of its data noise gets a wider bound ([`MisfitBeta`]). From the
//! 20th observation one proposal in a few gives a task, the tasks in turn, the best coalition it
//! has not tried ([`Sweep`]: [`DEFAULT_SWEEP`]), where its map is fitted as noisy and its
//! species box is not yet well covered: a narrow peak hinted at by nothing observed around it
//! is found by nothing else. Maps: ARD
//! Matérn 5/2 + white noise, latent std, hyper-parameters refit on schedule, length scales
//! bounded below by 0.1 of the team's totals (a map that changes faster than that cannot be
//! learnt from a few hundred trials, and letting the fit collapse onto the noise costs far more
//! regret than it gains), targets centred at their minimum, and one phantom observation
//! `0 -> 0` per task (a task no robot works on earns nothing), which keeps the UCB from
//! spending trials on nearly empty tasks.
//!
//! Centring at the minimum makes the posterior mean fall back to the worst observed reward
//! where nothing was observed, so every exploratory trial is bought by the confidence bound,
//! which `beta_scale` controls. Centred at the mean (scikit-learn's `normalize_y`), an adaptive
//! search that samples mostly near its best allocation lifts the mean of everything unexplored
//! to nearly that best, and each hyper-parameter refit then sent it on a far, poor allocation:
//! half the regret on the paper's teams (see `docs/results/tuning/`).
//! The exact search prices the same box rows at every proposal; their posterior is kept per
//! task between proposals and, after an observation, only the new training row is solved
//! (`TraitRewardMaps::predict_kept`: `O(n)` per row instead of `O(n^2)`, the same bits as from
//! scratch), so an ask costs a full solve only after a hyper-parameter refit or a restart.
//! It never proposes an allocation outside `ctx.available`.

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use nalgebra::DMatrix;

use super::common::{
    EXACT_MAX_ROWS, Rows, TRANSFER_STEPS, maximise_over_allocations, transfer_starts,
};
use super::{Context, Proposal, RandomAllocation, Strategy, StrategyError};
use crate::domain::Allocation;
use crate::gp::{Bounds, Centre, GpConfig, GpError, KernelKind, Smoothness};
use crate::model::{FitSample, MapConfig, RefitSchedule};

/// Options of `allocation-ucb`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AllocationUcbOptions {
    /// Random allocations before the model is trusted (see `initial_spread` and
    /// `initial_random_with_prior`).
    pub initial_random: usize,
    /// `delta` of the `beta_t` rule.
    pub delta: f64,
    /// Multiplier of Srinivas et al.'s `beta_t`.
    pub beta_scale: f64,
    /// Largest per-task species box searched exactly (rows); larger teams use the transfer
    /// search.
    pub max_rows: usize,
    /// Robots moved at once by the transfer search (each size is a move).
    pub transfer_steps: Vec<u32>,
    /// Uniform random starts of the transfer search, besides the empty allocation, the
    /// previous proposal and the best observed allocation.
    pub random_starts: usize,
    /// A larger `beta_scale` for the tasks whose map explains much of its data as noise (see
    /// [`MisfitBeta`]); absent: one `beta_scale` for all. Absent from options written before
    /// it was on by default, so a missing field is `None` (those missions keep their
    /// proposals), not the default's value.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub misfit_beta: Option<MisfitBeta>,
    /// A larger `beta_scale` for the first trials, tapering to the strategy's (see
    /// [`EarlyBeta`]); absent: one `beta_scale` throughout. Absent from options written before
    /// it existed, so a missing field is `None` (the missions those options belong to keep
    /// their proposals), not the default's value.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub early_beta: Option<EarlyBeta>,
    /// The first `initial_random` trials spread over the aggregates (see [`InitialSpread`]);
    /// absent: each is one uniform random allocation. Absent from options written before it
    /// existed, so a missing field is `None` (those missions keep their proposals).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_spread: Option<InitialSpread>,
    /// The number of initial trials when the maps carry a prior from demonstrations, in place
    /// of `initial_random`: maps warmed by demonstrations already know where to look, and each
    /// start trial spent away from there costs regret the demonstrations were given to save.
    /// Absent: `initial_random` whatever the maps know. Absent from options written before it
    /// existed, so a missing field is `None` (those missions keep their proposals).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub initial_random_with_prior: Option<usize>,
    /// Each UCB proposal's `beta_t` times a random draw of mean 1 (see [`RandomBeta`]);
    /// absent: `beta_t` as the rule gives it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub random_beta: Option<RandomBeta>,
    /// Now and then a proposal that gives one task a coalition it has not tried (see
    /// [`Sweep`]); absent: none.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sweep: Option<Sweep>,
    pub maps: MapConfig,
}

/// A space-filling start: each of the first `initial_random` trials is the best of
/// `candidates` random allocations (uniform, or uniform among the allowed ones under rules), the
/// one whose tasks' normalised aggregates lie farthest from what each task has seen. Its score
/// is the sum over tasks of the squared distance from the task's aggregate to the nearest one
/// among the earlier trials' (observed, or suggested and still pending, so that trials asked
/// for together spread from each other too) and the origin, where the maps' phantom origin puts
/// an observation. Independent draws leave whole regions of a task's trait space unvisited, and a
/// narrow peak there is missed for good once the UCB settles on a lesser one.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitialSpread {
    pub candidates: usize,
}

/// A randomised bound (Berk et al.'s RGP-UCB): each UCB proposal multiplies `beta_t` by a draw
/// from a Gamma distribution of mean 1 and shape `shape` (variance `1 / shape`). The bound is
/// the same on average, but now and then a proposal explores far more than the rule would,
/// which a map confident about a wide decoy never does.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RandomBeta {
    pub shape: f64,
}

impl RandomBeta {
    /// One multiplier of `beta_t`.
    fn draw(&self, rng: &mut ChaCha8Rng) -> f64 {
        use rand_distr::Distribution;
        rand_distr::Gamma::new(self.shape, 1.0 / self.shape).map_or(1.0, |gamma| gamma.sample(rng))
    }
}

/// Trials that try what the maps cannot hint at: from the `after`-th observation until the
/// `until`-th, one UCB proposal in `every` is a *sweep* of one task (the tasks in turn). The
/// sweeping task takes the coalition with the best bound among those it has not tried (its
/// aggregate neither observed, nor pending, nor the phantom origin's), its bound with
/// `beta_scale` if that is larger than its own; the other tasks take their usual bounds, and
/// the whole allocation is maximised as any other (exactly where the box allows). A narrow
/// peak on a team where one robot is a large step (a *needle*: `cocoa problems sharpness`) is
/// hinted at by nothing observed around it, and a UCB settled on a wider decoy tries a few
/// dozen of a task's coalitions in a mission; a sweep adds one untried coalition of each task
/// every `every * n_tasks` observations (more on a mission of more than `reference_tasks`
/// tasks), in the order the bound gives. If every coalition the sweeping task may take has
/// been tried, the proposal is the usual one.
///
/// With `max_coverage` set, a task sweeps only while it has been given fewer coalitions than
/// that share of its species box. On a small team the UCB's own trials already cover a good
/// part of the box, and sweeps run on through the rest, every one of them paid for, where a
/// threshold or a bump hides nothing; where the box is large, the share is never reached in a
/// mission, and the sweeps go on finding what the bound alone would not try.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sweep {
    pub every: usize,
    pub after: usize,
    /// Absent: sweeps to the end of the mission.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub until: Option<usize>,
    #[serde(default)]
    pub beta_scale: f64,
    /// Sweep a task only while its map's fitted white-noise variance (standardised-reward
    /// units, as [`MisfitBeta`]'s test) exceeds this: its turn passes otherwise. Absent: every
    /// task in its turn.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise_variance: Option<f64>,
    /// Sweep a task only while the coalitions it has been given (distinct aggregates: observed,
    /// pending, and the phantom origin) number fewer than this share of its species box (the
    /// product of the team's counts plus one, robots out on pending trials included, so that
    /// trials asked for together do not shrink it). Absent: whatever the share.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_coverage: Option<f64>,
    /// The number of tasks `every` is meant for: a mission with more tasks sweeps once in
    /// `every * n_tasks / reference_tasks` observations (rounded up), so that each task's share
    /// of the sweeps, and of the mission's reward a needle can add, shrink together. Absent:
    /// once in `every` whatever the number of tasks.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_tasks: Option<usize>,
    /// Sweep also while the maps carry a prior from demonstrations. The demonstrations are
    /// trials too: on the paper's teams 100 of them take the maps to the optimum by the first
    /// trial, and sweeps then cost four to six times the regret of the mission without them
    /// (`docs/results/paper-demos*`). Absent from sweeps stored before it existed, so a
    /// missing field is `true` (those missions keep their trials).
    #[serde(default = "yes", skip_serializing_if = "is_yes")]
    pub with_prior: bool,
}

fn yes() -> bool {
    true
}

fn is_yes(b: &bool) -> bool {
    *b
}

impl Sweep {
    /// The task swept at observation `t`, if the proposal at `t` is a sweep.
    pub fn task_at(&self, t: usize, n_tasks: usize) -> Option<usize> {
        let ended = self.until.is_some_and(|until| t >= until);
        if self.every == 0 || n_tasks == 0 || t < self.after || ended {
            return None;
        }
        let every = match self.reference_tasks {
            Some(reference) if reference > 0 && n_tasks > reference => {
                (self.every * n_tasks).div_ceil(reference)
            }
            _ => self.every,
        };
        let k = t - self.after;
        k.is_multiple_of(every).then(|| (k / every) % n_tasks)
    }

    /// The task swept by the next proposal, if it is a sweep: none while the maps carry a
    /// demonstration prior (unless `with_prior`), else the task in its turn ([`Self::task_at`])
    /// unless its map is fitted with no more noise than `noise_variance` or it has been given
    /// `max_coverage` of its species box.
    fn task_due(&self, ctx: &Context) -> Option<usize> {
        if !self.with_prior && ctx.maps.has_demonstration_prior() {
            return None;
        }
        let task = self.task_at(ctx.history.len(), ctx.n_tasks)?;
        let noisy = self
            .noise_variance
            .is_none_or(|noise| fitted_noisier_than(ctx, task, noise));
        let uncovered = || {
            self.max_coverage.is_none_or(|share| {
                let rows = crate::solver::box_row_count(&ctx.team.counts());
                (coalitions_given(ctx, task) as f64) < share * rows
            })
        };
        (noisy && uncovered()).then_some(task)
    }
}

/// Whether task `task`'s map is fitted with a white-noise variance above `noise_variance`
/// (standardised-reward units): the test of [`MisfitBeta`] and of [`Sweep::noise_variance`].
fn fitted_noisier_than(ctx: &Context, task: usize, noise_variance: f64) -> bool {
    ctx.maps.gp(task).hyperparameters().noise_variance > noise_variance
}

/// A squared distance in normalised trait space under which two aggregates are the same
/// coalition's (rounding apart; distinct coalitions differ by at least one robot's traits).
const SAME_AGGREGATE: f64 = 1e-12;

/// The default space-filling start: the best of 64 random allocations (chosen on both training
/// sets and the paper's teams: `docs/results/tuning/`).
pub const DEFAULT_INITIAL_SPREAD: InitialSpread = InitialSpread { candidates: 64 };

impl InitialSpread {
    /// The candidate farthest from the aggregates seen (the first among equals): the observed
    /// ones and the pending trials', the origin counted where the maps hold a phantom
    /// observation there.
    fn propose(&self, ctx: &Context, rng: &mut ChaCha8Rng) -> Result<Proposal, StrategyError> {
        let origin = ctx.maps.config().phantom_origin;
        let seen = given_aggregates(ctx);
        let score =
            |p: &Proposal| spread(&p.allocation.normalised_aggregate(ctx.team), &seen, origin);
        let mut best = RandomAllocation.propose(ctx, rng)?;
        let mut best_score = score(&best);
        for _ in 1..self.candidates {
            crate::cancel::check()?;
            let candidate = RandomAllocation.propose(ctx, rng)?;
            let s = score(&candidate);
            if s > best_score {
                (best, best_score) = (candidate, s);
            }
        }
        Ok(best)
    }
}

/// The sum over tasks (rows of `y`) of the squared distance to the task's nearest row among
/// `seen`, the origin counted when `origin` (infinite for a task with neither).
fn spread(y: &DMatrix<f64>, seen: &[DMatrix<f64>], origin: bool) -> f64 {
    (0..y.nrows())
        .map(|m| nearest(y.row(m), seen, m, origin))
        .sum()
}

/// A row of normalised aggregates (one task's, one coalition's).
type AggregateRow<'a> =
    nalgebra::MatrixView<'a, f64, nalgebra::U1, nalgebra::Dyn, nalgebra::U1, nalgebra::Dyn>;

/// The squared distance from `row` to the nearest of task `task`'s rows among `seen`, the
/// origin counted when `origin` (infinite with neither).
fn nearest(row: AggregateRow<'_>, seen: &[DMatrix<f64>], task: usize, origin: bool) -> f64 {
    let from_origin = if origin {
        row.norm_squared()
    } else {
        f64::INFINITY
    };
    seen.iter()
        .map(|s| {
            row.iter()
                .zip(s.row(task).iter())
                .map(|(a, b)| (a - b) * (a - b))
                .sum::<f64>()
        })
        .fold(from_origin, f64::min)
}

/// How many distinct coalitions task `task` has been given, told apart by their raw
/// aggregates (observed and pending trials'), the origin counted where the maps hold a
/// phantom observation there.
fn coalitions_given(ctx: &Context, task: usize) -> usize {
    let bits = |row: &[f64]| row.iter().map(|v| v.to_bits()).collect::<Vec<u64>>();
    let mut given: std::collections::HashSet<Vec<u64>> = raw_given_aggregates(ctx)
        .filter_map(|aggregate| aggregate.get(task))
        .map(|row| bits(row))
        .collect();
    if ctx.maps.config().phantom_origin {
        given.insert(bits(&vec![0.0; ctx.team.n_traits()]));
    }
    given.len()
}

/// The raw aggregates (tasks x all traits) of the trials the mission has run and of those still
/// pending: what its tasks have been given.
fn raw_given_aggregates<'a>(ctx: &Context<'a>) -> impl Iterator<Item = &'a Vec<Vec<f64>>> {
    ctx.history.iter().map(|o| &o.aggregate).chain(ctx.pending)
}

/// [`raw_given_aggregates`], normalised (tasks x active traits).
fn given_aggregates(ctx: &Context) -> Vec<DMatrix<f64>> {
    raw_given_aggregates(ctx)
        .map(|aggregate| ctx.team.normalise_rows(aggregate))
        .collect()
}

/// A task whose fitted white-noise variance (standardised-reward units) exceeds
/// `noise_variance` uses `beta_scale` instead of the strategy's, so the search explores where
/// that task is uncertain rather than trusting its mean. The test applies from the `after`-th
/// observation on (fits of a few points call smooth maps noisy too).
///
/// What the test measures is the noise against the spread of the task's observed rewards. It
/// grows where the kernel smooths over a step or a peak, and also where the search keeps
/// repeating one allocation of a task that is noisy for its observed range: the rewards then
/// bunch up at that allocation's value and their spread shrinks. The second is the stall on a
/// decoy peak or below a threshold, where exploring is what is needed; a task whose range
/// dwarfs its noise (most smooth bumps; the paper's teams fit 0.011-0.016 by the 200th trial)
/// mostly stays under the bound. The default, `DEFAULT_MISFIT_BETA`, was chosen on the
/// training set and the paper's teams (`docs/results/tuning/`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MisfitBeta {
    pub noise_variance: f64,
    pub beta_scale: f64,
    #[serde(default)]
    pub after: usize,
}

/// Exploration bought early, while it is cheap: `beta_scale` before the `until`-th observation,
/// then falling linearly over `taper` observations to the strategy's `beta_scale`. Early
/// trials earn little whatever they do, and a narrow peak or a threshold found then is
/// exploited for the rest of the mission; found late, it has cost every trial before. It also
/// takes away most late excursions: a map explored early has no far region left whose
/// uncertainty the growing `beta_t` would send a trial to after a refit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EarlyBeta {
    pub beta_scale: f64,
    pub until: usize,
    #[serde(default)]
    pub taper: usize,
}

impl EarlyBeta {
    /// The `beta_scale` at observation `t` when the strategy's is `base`.
    pub fn scale_at(&self, t: usize, base: f64) -> f64 {
        if t < self.until {
            self.beta_scale
        } else if t < self.until + self.taper {
            let f = (t - self.until) as f64 / self.taper as f64;
            self.beta_scale + f * (base - self.beta_scale)
        } else {
            base
        }
    }
}

/// The default early phase: `beta_scale` 0.2 for the first 40 observations, back to the
/// default's over the next 60 (chosen on the training set and the paper's teams:
/// `docs/results/tuning/`).
pub const DEFAULT_EARLY_BETA: EarlyBeta = EarlyBeta {
    beta_scale: 0.2,
    until: 40,
    taper: 60,
};

/// The default wider bound for tasks fitted as noisy: `beta_scale` 0.3 where the fitted noise
/// variance exceeds 0.02, from the 40th observation on.
pub const DEFAULT_MISFIT_BETA: MisfitBeta = MisfitBeta {
    noise_variance: 0.02,
    beta_scale: 0.3,
    after: 40,
};

/// The default sweeps: one UCB proposal in 3 from the 20th observation (one in
/// `ceil(3 n_tasks / 2)` beyond two tasks), the swept task's bound with `beta_scale` 0.3, and
/// only for tasks fitted with a noise variance above 0.01 that have been given fewer than 0.4
/// of their species box (chosen on the three training sets and the paper's teams:
/// `docs/results/tuning/`, the fifteenth round).
pub const DEFAULT_SWEEP: Sweep = Sweep {
    every: 3,
    after: 20,
    until: None,
    beta_scale: 0.3,
    noise_variance: Some(0.01),
    max_coverage: Some(0.4),
    reference_tasks: Some(2),
    with_prior: false,
};

/// A sweep of every task in turn from the first observation, with no gate: no noise test, no
/// coverage, no scaling with the tasks, and under a demonstration prior too (tests set the
/// schedule on it).
#[cfg(test)]
pub(crate) const UNGATED_SWEEP: Sweep = Sweep {
    every: 1,
    after: 0,
    until: None,
    beta_scale: 0.0,
    noise_variance: None,
    max_coverage: None,
    reference_tasks: None,
    with_prior: true,
};

/// The default number of random allocations first.
pub const DEFAULT_INITIAL_RANDOM: usize = 10;

/// The default `beta_scale` (chosen on the training set and the paper's teams:
/// `docs/results/tuning/`).
pub const DEFAULT_BETA_SCALE: f64 = 0.07;

impl Default for AllocationUcbOptions {
    fn default() -> Self {
        AllocationUcbOptions {
            initial_random: DEFAULT_INITIAL_RANDOM,
            delta: 0.1,
            beta_scale: DEFAULT_BETA_SCALE,
            max_rows: EXACT_MAX_ROWS,
            transfer_steps: TRANSFER_STEPS.to_vec(),
            random_starts: 2,
            misfit_beta: Some(DEFAULT_MISFIT_BETA),
            early_beta: Some(DEFAULT_EARLY_BETA),
            initial_spread: Some(DEFAULT_INITIAL_SPREAD),
            initial_random_with_prior: Some(0),
            random_beta: None,
            sweep: Some(DEFAULT_SWEEP),
            maps: MapConfig {
                gp: GpConfig {
                    kernel: KernelKind::Ard,
                    smoothness: Smoothness::Matern52,
                    centre: Centre::Min,
                    length_scale_bounds: Bounds::new(0.1, 10.0),
                    merge_repeats: true,
                    ..GpConfig::default()
                },
                phantom_origin: true,
                refit: RefitSchedule {
                    sample: FitSample::Nested,
                    ..RefitSchedule::default()
                },
                ..MapConfig::default()
            },
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AllocationUcb {
    options: AllocationUcbOptions,
    /// The previous UCB proposal (a start of the next transfer search).
    #[serde(default)]
    last: Option<Vec<Vec<u32>>>,
}

impl AllocationUcb {
    pub fn new(options: AllocationUcbOptions) -> Self {
        AllocationUcb {
            options,
            last: None,
        }
    }

    /// The state's head: the previous UCB proposal.
    pub fn head(&self) -> Option<Vec<Vec<u32>>> {
        self.last.clone()
    }

    pub fn restore(options: AllocationUcbOptions, last: Option<Vec<Vec<u32>>>) -> Self {
        AllocationUcb { options, last }
    }

    /// The number of initial trials before the UCB: `initial_random`, or
    /// `initial_random_with_prior` when it is set and the maps carry a demonstration prior.
    fn initial_trials(&self, ctx: &Context) -> usize {
        match self.options.initial_random_with_prior {
            Some(n) if ctx.maps.has_demonstration_prior() => n,
            _ => self.options.initial_random,
        }
    }

    /// `beta_t` from the natural logarithm of the domain size (for domains whose size
    /// overflows an `f64`): `beta_scale * 2 (ln|D| + 2 ln t + ln(pi^2 / (6 delta)))`.
    pub fn beta_ln(&self, t: usize, ln_size: f64) -> f64 {
        self.options.beta_scale * self.unscaled_beta_ln(t, ln_size)
    }

    /// `beta_t` for the `t`-th observation over a domain of `size` allocations.
    pub fn beta(&self, t: usize, size: f64) -> f64 {
        self.options.beta_scale * self.unscaled_beta(t, size)
    }

    /// [`Self::beta`] before `beta_scale`: `2 ln(|D| t^2 pi^2 / (6 delta))`.
    fn unscaled_beta(&self, t: usize, size: f64) -> f64 {
        let t = t.max(1) as f64;
        let pi2 = std::f64::consts::PI * std::f64::consts::PI;
        2.0 * (size.max(1.0) * t * t * pi2 / (6.0 * self.options.delta)).ln()
    }

    /// [`Self::beta_ln`] before `beta_scale`.
    fn unscaled_beta_ln(&self, t: usize, ln_size: f64) -> f64 {
        let t = t.max(1) as f64;
        let pi2 = std::f64::consts::PI * std::f64::consts::PI;
        2.0 * (ln_size.max(0.0) + 2.0 * t.ln() + (pi2 / (6.0 * self.options.delta)).ln())
    }
}

impl Strategy for AllocationUcb {
    fn map_config(&self) -> MapConfig {
        self.options.maps.clone()
    }

    fn propose(&mut self, ctx: &Context, rng: &mut ChaCha8Rng) -> Result<Proposal, StrategyError> {
        if ctx.history.len() < self.initial_trials(ctx) {
            let mut proposal = match &self.options.initial_spread {
                Some(spread) => spread.propose(ctx, rng)?,
                None => RandomAllocation.propose(ctx, rng)?,
            };
            proposal.reason = "initial-random".into();
            return Ok(proposal);
        }
        let size = allocation_count_for(ctx.available, ctx.n_tasks);
        let unscaled = if size.is_finite() {
            self.unscaled_beta(ctx.history.len(), size)
        } else {
            // Too many allocations for an f64: the same rule from the logarithm of the count.
            self.unscaled_beta_ln(
                ctx.history.len(),
                ln_allocation_count_for(ctx.available, ctx.n_tasks),
            )
        };
        let unscaled = match &self.options.random_beta {
            Some(random) => unscaled * random.draw(rng),
            None => unscaled,
        };
        // Per task: sqrt(beta), with the misfit scale for tasks modelled poorly.
        // During the early phase a misfit task takes the larger of the two scales; without
        // one, the scales are exactly those of the options before the early phase existed.
        let t = ctx.history.len();
        let early = self
            .options
            .early_beta
            .map(|early| early.scale_at(t, self.options.beta_scale));
        let swept = self
            .options
            .sweep
            .and_then(|sweep| Some((sweep, sweep.task_due(ctx)?)));
        let weights: Vec<f64> = (0..ctx.n_tasks)
            .map(|m| {
                let misfit = self.options.misfit_beta.filter(|misfit| {
                    t >= misfit.after && fitted_noisier_than(ctx, m, misfit.noise_variance)
                });
                let scale = match (misfit, early) {
                    (Some(misfit), Some(early)) => misfit.beta_scale.max(early),
                    (Some(misfit), None) => misfit.beta_scale,
                    (None, Some(early)) => early,
                    (None, None) => self.options.beta_scale,
                };
                let scale = match swept {
                    Some((sweep, task)) if task == m => scale.max(sweep.beta_scale),
                    _ => scale,
                };
                (unscaled * scale).max(0.0).sqrt()
            })
            .collect();
        // The sweeping task's tried aggregates, and the price that puts every tried coalition
        // below every untried one.
        let tried = swept.map(|(_, task)| {
            let largest = ctx
                .history
                .iter()
                .filter_map(|o| o.rewards.get(task))
                .fold(0.0_f64, |acc, r| acc.max(r.abs()));
            let penalty = 1e3 * (1.0 + weights[task]) * (1.0 + largest);
            (task, given_aggregates(ctx), penalty)
        });
        let origin = ctx.maps.config().phantom_origin;
        let is_tried = |row: AggregateRow<'_>, task: usize, seen: &[DMatrix<f64>]| {
            nearest(row, seen, task, origin) < SAME_AGGREGATE
        };
        let ucb = |task: usize, x: &DMatrix<f64>, rows: Rows| -> Result<Vec<f64>, StrategyError> {
            let (mu, sd) = match rows {
                Rows::Box => ctx.maps.predict_kept(task, x)?,
                Rows::Neighbours => ctx.maps.predict(task, x)?,
            };
            let w = weights[task];
            let mut values: Vec<f64> = mu.iter().zip(&sd).map(|(m, s)| m + w * s).collect();
            if let Some((swept, seen, penalty)) = &tried
                && *swept == task
            {
                for (i, value) in values.iter_mut().enumerate() {
                    if is_tried(x.row(i), task, seen) {
                        *value -= penalty;
                    }
                }
            }
            if let Some(index) = values.iter().position(|v| !v.is_finite()) {
                return Err(GpError::NonFinite {
                    what: "acquisition values",
                    index,
                }
                .into());
            }
            Ok(values)
        };
        let last = self.last.clone();
        let found = maximise_over_allocations(
            ctx,
            self.options.max_rows,
            &self.options.transfer_steps,
            || transfer_starts(ctx, last.as_deref(), self.options.random_starts, rng),
            &ucb,
        )?;
        let allocation = found.rows;
        let sweeping = tried.as_ref().is_some_and(|(task, seen, _)| {
            let y =
                Allocation::from_rows_unchecked(allocation.clone()).normalised_aggregate(ctx.team);
            !is_tried(y.row(*task), *task, seen)
        });
        let reason = match (found.exact, sweeping) {
            (true, false) => "ucb",
            (false, false) => "ucb-transfer",
            (true, true) => "ucb-sweep",
            (false, true) => "ucb-transfer-sweep",
        };
        self.last = Some(allocation.clone());
        Ok(Proposal {
            allocation: Allocation::from_rows_unchecked(allocation),
            target: None,
            reason: reason.into(),
        })
    }

    fn team_changed(&mut self) {
        self.last = None;
    }
}

/// `ln` of [`allocation_count_for`], summed per species so that it never overflows.
fn ln_allocation_count_for(available: &[u32], n_tasks: usize) -> f64 {
    available
        .iter()
        .map(|&n| {
            (1..=n_tasks)
                .map(|k| ((f64::from(n) + k as f64) / k as f64).ln())
                .sum::<f64>()
        })
        .sum()
}

/// The number of allocations of `available` robots to `n_tasks` tasks (idle allowed).
fn allocation_count_for(available: &[u32], n_tasks: usize) -> f64 {
    available
        .iter()
        .map(|&n| {
            // C(n + M, M): ways to split n robots over M tasks and idle.
            (1..=n_tasks).fold(1.0, |acc, k| acc * (f64::from(n) + k as f64) / k as f64)
        })
        .product()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::{Constraints, SpeciesSpec, Team};
    use crate::model::TraitRewardMaps;
    use crate::strategy::{Observation, SearchCache};
    use rand::SeedableRng;

    #[test]
    fn beta_grows_with_time_and_domain_size() {
        let s = AllocationUcb::new(AllocationUcbOptions::default());
        assert!(s.beta(100, 1e6) > s.beta(10, 1e6));
        assert!(s.beta(10, 1e7) > s.beta(10, 1e3));
        let want =
            DEFAULT_BETA_SCALE * 2.0 * (1e6_f64 * 100.0 * std::f64::consts::PI.powi(2) / 0.6).ln();
        assert!((s.beta(10, 1e6) - want).abs() < 1e-12);
    }

    #[test]
    fn beta_from_the_log_count_agrees_and_never_overflows() {
        let s = AllocationUcb::new(AllocationUcbOptions::default());
        let (available, m) = ([2u32, 1, 7], 3);
        let size = allocation_count_for(&available, m);
        let ln = ln_allocation_count_for(&available, m);
        assert!((ln - size.ln()).abs() < 1e-12);
        assert!((s.beta_ln(10, ln) - s.beta(10, size)).abs() < 1e-12);
        let huge = vec![1_000_000u32; 256];
        assert!(allocation_count_for(&huge, 256).is_infinite());
        assert!(
            s.beta_ln(10, ln_allocation_count_for(&huge, 256))
                .is_finite()
        );
    }

    #[test]
    fn early_beta_holds_then_tapers_linearly_to_the_base() {
        let early = EarlyBeta {
            beta_scale: 0.5,
            until: 40,
            taper: 60,
        };
        assert_eq!(early.scale_at(0, 0.07), 0.5);
        assert_eq!(early.scale_at(39, 0.07), 0.5);
        assert_eq!(early.scale_at(40, 0.07), 0.5);
        assert!((early.scale_at(70, 0.07) - (0.5 + 0.5 * (0.07 - 0.5))).abs() < 1e-15);
        assert!(early.scale_at(99, 0.07) > 0.07 && early.scale_at(99, 0.07) < 0.08);
        assert_eq!(early.scale_at(100, 0.07), 0.07);
        assert_eq!(early.scale_at(10_000, 0.07), 0.07);
        // No taper: a step.
        let step = EarlyBeta { taper: 0, ..early };
        assert_eq!(step.scale_at(39, 0.07), 0.5);
        assert_eq!(step.scale_at(40, 0.07), 0.07);
    }

    /// The randomised bound's multiplier has mean 1 and variance `1 / shape`, is positive, and
    /// the same seed draws the same multipliers.
    #[test]
    fn random_beta_draws_have_mean_one_and_variance_one_over_the_shape() {
        for shape in [0.5, 1.0, 2.0] {
            let random = RandomBeta { shape };
            let mut rng = ChaCha8Rng::seed_from_u64(11);
            let draws: Vec<f64> = (0..40_000).map(|_| random.draw(&mut rng)).collect();
            assert!(draws.iter().all(|d| d.is_finite() && *d >= 0.0));
            let n = draws.len() as f64;
            let mean = draws.iter().sum::<f64>() / n;
            let var = draws.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / n;
            assert!((mean - 1.0).abs() < 0.03, "shape {shape}: mean {mean}");
            assert!(
                (var * shape - 1.0).abs() < 0.1,
                "shape {shape}: variance {var}"
            );
            let mut again = ChaCha8Rng::seed_from_u64(11);
            assert_eq!(random.draw(&mut again), draws[0]);
        }
    }

    #[test]
    fn spread_is_the_squared_distance_to_each_tasks_nearest_aggregate() {
        let y = DMatrix::from_row_slice(2, 2, &[0.5, 0.5, 0.1, 0.0]);
        let seen = [DMatrix::from_row_slice(2, 2, &[0.5, 0.0, 0.4, 0.0])];
        // Task 0: 0.25 from the earlier trial, 0.5 from the origin; task 1: 0.09 and 0.01.
        assert!((spread(&y, &seen, true) - 0.26).abs() < 1e-15);
        assert!((spread(&y, &seen, false) - 0.34).abs() < 1e-15);
        assert!((spread(&y, &[], true) - 0.51).abs() < 1e-15);
        assert_eq!(spread(&y, &[], false), f64::INFINITY);
    }

    /// A team of three species over two traits, the strategy's maps (with their phantom
    /// origin, so the origin counts as seen) and one earlier trial.
    fn spread_fixture() -> (Team, TraitRewardMaps, Vec<Observation>) {
        let species = |name: &str, count, traits: Vec<f64>| SpeciesSpec {
            name: name.into(),
            count,
            traits,
        };
        let team = Team::new(
            &["speed", "payload"],
            &[
                species("drone", 4, vec![3.0, 1.0]),
                species("rover", 3, vec![1.0, 5.0]),
                species("truck", 2, vec![0.5, 9.0]),
            ],
        )
        .unwrap();
        let maps = TraitRewardMaps::new(AllocationUcbOptions::default().maps, 3, 2).unwrap();
        let earlier =
            Allocation::from_rows_unchecked(vec![vec![2, 0, 0], vec![0, 3, 0], vec![0, 0, 1]]);
        let history = vec![Observation {
            aggregate: earlier.aggregate_rows(&team),
            allocation: earlier,
            rewards: vec![1.0, 2.0, 3.0],
            team_version: 0,
        }];
        (team, maps, history)
    }

    fn spread_context<'a>(
        (team, maps, history): &'a (Team, TraitRewardMaps, Vec<Observation>),
        constraints: &'a Constraints,
        available: &'a [u32],
        pending: &'a [Vec<Vec<f64>>],
    ) -> Context<'a> {
        Context {
            team,
            constraints,
            available,
            n_tasks: maps.n_tasks(),
            horizon: 50,
            maps,
            history,
            pending,
            cache: SearchCache::default(),
        }
    }

    /// The candidates `start` draws from `rng`'s stream, replayed, each with its spread from
    /// `seen`, and the first of those farthest from it.
    fn replay(
        start: &InitialSpread,
        ctx: &Context,
        rng: &ChaCha8Rng,
        seen: &[DMatrix<f64>],
    ) -> (Vec<f64>, Allocation) {
        let mut replay = rng.clone();
        let scored: Vec<(f64, Allocation)> = (0..start.candidates)
            .map(|_| {
                let p = RandomAllocation.propose(ctx, &mut replay).unwrap();
                let y = p.allocation.normalised_aggregate(ctx.team);
                (spread(&y, seen, true), p.allocation)
            })
            .collect();
        let top = scored.iter().map(|(s, _)| *s).fold(f64::MIN, f64::max);
        let first_top = scored.iter().find(|(s, _)| *s == top).unwrap().1.clone();
        (scored.into_iter().map(|(s, _)| s).collect(), first_top)
    }

    /// Each trial of the space-filling start is the first of its candidates (the random
    /// allocations the same generator draws) farthest from the aggregates seen, and only such
    /// trials come before `initial_random` observations.
    #[test]
    fn the_spread_start_takes_its_farthest_candidate() {
        let fixture = spread_fixture();
        let constraints = Constraints::default();
        let counts = fixture.0.counts();
        let ctx = spread_context(&fixture, &constraints, &counts, &[]);
        let seen = [ctx.team.normalise_rows(&fixture.2[0].aggregate)];
        // The summed spread of the chosen trials, and of the first candidates (plain draws).
        let (mut chosen, mut plain) = (0.0, 0.0);
        for seed in 0..20 {
            let start = InitialSpread { candidates: 16 };
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let (scores, first_top) = replay(&start, &ctx, &rng, &seen);
            let got = start.propose(&ctx, &mut rng).unwrap();
            assert_eq!(got.allocation, first_top, "seed {seed}");
            let top = scores.iter().copied().fold(f64::MIN, f64::max);
            (chosen, plain) = (chosen + top, plain + scores[0]);

            let mut strategy = AllocationUcb::new(AllocationUcbOptions {
                initial_spread: Some(start),
                ..AllocationUcbOptions::default()
            });
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let proposal = strategy.propose(&ctx, &mut rng).unwrap();
            assert_eq!(proposal.allocation, got.allocation, "seed {seed}");
            assert_eq!(proposal.reason, "initial-random");
        }
        assert!(chosen > 1.5 * plain, "{chosen} against {plain}");
    }

    /// Beside pending trials the start keeps away from their aggregates too, and draws from
    /// the robots they leave free.
    #[test]
    fn the_spread_start_counts_pending_trials_as_seen() {
        let fixture = spread_fixture();
        let constraints = Constraints::default();
        let pending_allocation =
            Allocation::from_rows_unchecked(vec![vec![0, 0, 1], vec![1, 0, 0], vec![0, 0, 0]]);
        let pending = [pending_allocation.aggregate_rows(&fixture.0)];
        let available = [3, 3, 1];
        let ctx = spread_context(&fixture, &constraints, &available, &pending);
        let alone = spread_context(&fixture, &constraints, &available, &[]);
        let observed = ctx.team.normalise_rows(&fixture.2[0].aggregate);
        let seen = [observed.clone(), ctx.team.normalise_rows(&pending[0])];
        let start = InitialSpread { candidates: 16 };
        let mut changed = 0;
        for seed in 0..20 {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            let (_, beside) = replay(&start, &ctx, &rng, &seen);
            let (_, without) = replay(&start, &alone, &rng, &seen[..1]);
            let got = start.propose(&ctx, &mut rng).unwrap();
            assert_eq!(got.allocation, beside, "seed {seed}");
            assert!(got.allocation.fits(&available), "seed {seed}");
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            assert_eq!(start.propose(&alone, &mut rng).unwrap().allocation, without);
            changed += usize::from(beside != without);
        }
        assert!(
            changed > 0,
            "the pending trial changed no choice in 20 seeds"
        );
    }

    /// Maps warmed by demonstrations skip the start (by default): the first proposal is the
    /// UCB's, and it prefers what the demonstrations rewarded. Without a prior, or with the
    /// option absent (options stored before it existed), the start runs as before. So do the
    /// sweeps: none under the prior unless `with_prior` says so.
    #[test]
    fn a_demonstration_prior_skips_the_start_and_the_sweeps() {
        let (team, cold, _) = spread_fixture();
        let options = AllocationUcbOptions::default();
        let target =
            Allocation::from_rows_unchecked(vec![vec![2, 0, 0], vec![0, 3, 0], vec![0, 0, 1]]);
        let peak = target.normalised_aggregate(&team);
        // Demonstrations: random allocations and the target, each task rewarded by the
        // closeness of its aggregate to the target's.
        let constraints = Constraints::default();
        let counts = team.counts();
        let fresh = (team.clone(), cold.clone(), vec![]);
        let draw_ctx = spread_context(&fresh, &constraints, &counts, &[]);
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut demos: Vec<Allocation> = (0..40)
            .map(|_| {
                RandomAllocation
                    .propose(&draw_ctx, &mut rng)
                    .unwrap()
                    .allocation
            })
            .collect();
        demos.push(target.clone());
        let demo_aggregates: Vec<DMatrix<f64>> = demos
            .iter()
            .map(|a| a.normalised_aggregate(&team))
            .collect();
        let reward =
            |y: &DMatrix<f64>, m: usize| (-(y.row(m) - peak.row(m)).norm_squared() / 0.05).exp();
        let demo_data: Vec<(DMatrix<f64>, Vec<f64>)> = (0..3)
            .map(|m| {
                let x = DMatrix::from_fn(demos.len(), 2, |i, j| demo_aggregates[i][(m, j)]);
                (x, demo_aggregates.iter().map(|a| reward(a, m)).collect())
            })
            .collect();
        let priors =
            TraitRewardMaps::fit_priors(&options.maps, &demo_data, 1000, &mut rng).unwrap();
        let empty: Vec<(DMatrix<f64>, Vec<f64>)> = vec![(DMatrix::zeros(0, 2), vec![]); 3];
        let warm =
            TraitRewardMaps::rebuild(options.maps.clone(), 2, &empty, priors, &mut rng).unwrap();
        assert!(warm.has_demonstration_prior() && !cold.has_demonstration_prior());

        let first = |maps: &TraitRewardMaps, options: &AllocationUcbOptions| {
            let fixture = (team.clone(), maps.clone(), vec![]);
            let ctx = spread_context(&fixture, &constraints, &counts, &[]);
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            AllocationUcb::new(options.clone())
                .propose(&ctx, &mut rng)
                .unwrap()
        };
        let warm_first = first(&warm, &options);
        assert_eq!(warm_first.reason, "ucb");
        assert!(warm_first.allocation.fits(&counts));
        let total = |y: &DMatrix<f64>| -> f64 { (0..3).map(|m| reward(y, m)).sum() };
        let mut demo_totals: Vec<f64> = demo_aggregates.iter().map(total).collect();
        demo_totals.sort_by(f64::total_cmp);
        // Better than every demonstration but the target (the first is the target itself).
        assert!(
            total(&warm_first.allocation.normalised_aggregate(&team))
                > demo_totals[demo_totals.len() - 2],
            "{:?}",
            warm_first.allocation
        );
        assert_eq!(first(&cold, &options).reason, "initial-random");
        let stored = AllocationUcbOptions {
            initial_random_with_prior: None,
            ..options.clone()
        };
        assert_eq!(first(&warm, &stored).reason, "initial-random");
        let two = AllocationUcbOptions {
            initial_random_with_prior: Some(2),
            ..options.clone()
        };
        assert_eq!(first(&warm, &two).reason, "initial-random");
        // Sweeps: none by default while the maps carry the prior; with `with_prior`, and on
        // cold maps past their start, the same sweep runs.
        let eager = Sweep {
            every: 1,
            after: 0,
            noise_variance: None,
            max_coverage: None,
            ..DEFAULT_SWEEP
        };
        let sweeping = |maps: &TraitRewardMaps, sweep: Sweep| {
            let options = AllocationUcbOptions {
                initial_random: 0,
                sweep: Some(sweep),
                ..options.clone()
            };
            first(maps, &options).reason
        };
        assert_eq!(sweeping(&warm, eager), "ucb");
        let with_prior = Sweep {
            with_prior: true,
            ..eager
        };
        assert_eq!(sweeping(&warm, with_prior), "ucb-sweep");
        assert_eq!(sweeping(&cold, eager), "ucb-sweep");
    }

    #[test]
    fn sweeps_take_the_tasks_in_turn_between_after_and_until() {
        let sweep = Sweep {
            every: 3,
            after: 20,
            until: Some(33),
            ..UNGATED_SWEEP
        };
        let swept: Vec<(usize, usize)> = (0..40)
            .filter_map(|t| Some((t, sweep.task_at(t, 2)?)))
            .collect();
        assert_eq!(swept, [(20, 0), (23, 1), (26, 0), (29, 1), (32, 0)]);
        let endless = Sweep {
            until: None,
            ..sweep
        };
        assert_eq!(endless.task_at(20 + 3 * 1001, 2), Some(1));
        assert_eq!(Sweep { every: 0, ..sweep }.task_at(20, 2), None);
        // Meant for two tasks, `every` 3 holds for two; five sweep once in 8 (15 / 2 rounded
        // up), still in turn.
        let scaled = Sweep {
            reference_tasks: Some(2),
            ..endless
        };
        let at = |n_tasks| -> Vec<(usize, usize)> {
            (0..60)
                .filter_map(|t| Some((t, scaled.task_at(t, n_tasks)?)))
                .collect()
        };
        assert_eq!(
            at(2),
            (0..14).map(|k| (20 + 3 * k, k % 2)).collect::<Vec<_>>()
        );
        assert_eq!(at(5), [(20, 0), (28, 1), (36, 2), (44, 3), (52, 4)]);
    }

    /// A mission of 40 trials on a smooth map with a sweep every other observation from the
    /// 4th: every sweep gives its task a coalition it has not been given, with the best summed
    /// bound among the allocations that do so (brute force over all 7,000 allocations); every
    /// other proposal is the plain UCB's.
    #[test]
    fn a_sweep_gives_its_task_the_best_untried_coalition() {
        let (team, maps, _) = spread_fixture();
        let constraints = Constraints::default();
        let counts = team.counts();
        let sweep = Sweep {
            every: 2,
            after: 4,
            until: Some(36),
            ..UNGATED_SWEEP
        };
        let options = AllocationUcbOptions {
            initial_random: 4,
            early_beta: None,
            misfit_beta: None,
            sweep: Some(sweep),
            ..AllocationUcbOptions::default()
        };
        let mut strategy = AllocationUcb::new(options.clone());
        let peak =
            Allocation::from_rows_unchecked(vec![vec![2, 0, 0], vec![0, 3, 0], vec![0, 0, 1]])
                .normalised_aggregate(&team);
        let reward = |y: &DMatrix<f64>, m: usize| {
            10.0 * (-(y.row(m) - peak.row(m)).norm_squared() / 0.3).exp()
        };
        let everything = crate::solver::constrained::tests::all_allocations(&counts, 3);
        assert_eq!(everything.len(), 35 * 20 * 10);
        let mut mission = (team, maps, vec![]);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut sweeps = 0;
        for t in 0..40 {
            let ctx = spread_context(&mission, &constraints, &counts, &[]);
            let (team, maps, _) = &mission;
            let proposal = strategy.propose(&ctx, &mut rng).unwrap();
            let y = proposal.allocation.normalised_aggregate(team);
            match sweep.task_at(t, 3) {
                Some(task) => {
                    sweeps += 1;
                    assert_eq!(proposal.reason, "ucb-sweep", "trial {t}");
                    let seen = given_aggregates(&ctx);
                    let is_tried =
                        |x: &DMatrix<f64>| nearest(x.row(task), &seen, task, true) < SAME_AGGREGATE;
                    assert!(!is_tried(&y), "trial {t}");
                    let w = strategy.beta(t, allocation_count_for(&counts, 3)).sqrt();
                    let bound = |rows: &[Vec<u32>]| -> f64 {
                        let x = Allocation::from_rows_unchecked(rows.to_vec())
                            .normalised_aggregate(team);
                        (0..3)
                            .map(|m| {
                                let row = DMatrix::from_fn(1, 2, |_, j| x[(m, j)]);
                                let (mu, sd) = maps.predict(m, &row).unwrap();
                                mu[0] + w * sd[0]
                            })
                            .sum()
                    };
                    let best = everything
                        .iter()
                        .filter(|rows| {
                            let x = Allocation::from_rows_unchecked(rows.to_vec())
                                .normalised_aggregate(team);
                            !is_tried(&x)
                        })
                        .map(|rows| bound(rows))
                        .fold(f64::NEG_INFINITY, f64::max);
                    let got = bound(proposal.allocation.rows());
                    assert!(
                        (got - best).abs() < 1e-9 * best.abs().max(1.0),
                        "trial {t}: {got} against {best}"
                    );
                }
                None if t >= 4 => assert_eq!(proposal.reason, "ucb", "trial {t}"),
                None => assert_eq!(proposal.reason, "initial-random"),
            }
            let rewards: Vec<f64> = (0..3).map(|m| reward(&y, m)).collect();
            let aggregate = proposal.allocation.aggregate_rows(&mission.0);
            mission.1.add(&y, &rewards, &mut rng).unwrap();
            mission.2.push(Observation {
                aggregate,
                allocation: proposal.allocation,
                rewards,
                team_version: 0,
            });
        }
        assert_eq!(sweeps, 16);
    }

    /// A task that has been given every coalition it may take (the phantom origin counted):
    /// the sweep changes nothing, and the proposal is the plain UCB's.
    #[test]
    fn a_sweep_with_nothing_untried_is_the_plain_proposal() {
        let team = Team::new(
            &["speed", "payload"],
            &[SpeciesSpec {
                name: "drone".into(),
                count: 1,
                traits: vec![3.0, 1.0],
            }],
        )
        .unwrap();
        let constraints = Constraints::default();
        let counts = team.counts();
        let defaults = AllocationUcbOptions::default();
        let mut maps = TraitRewardMaps::new(defaults.maps.clone(), 2, 2).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut history = vec![];
        for rows in [vec![vec![1], vec![0]], vec![vec![0], vec![1]]] {
            let allocation = Allocation::from_rows_unchecked(rows);
            let y = allocation.normalised_aggregate(&team);
            maps.add(&y, &[1.0, 2.0], &mut rng).unwrap();
            history.push(Observation {
                aggregate: allocation.aggregate_rows(&team),
                allocation,
                rewards: vec![1.0, 2.0],
                team_version: 0,
            });
        }
        let mission = (team, maps, history);
        let ctx = spread_context(&mission, &constraints, &counts, &[]);
        let propose = |sweep| {
            let options = AllocationUcbOptions {
                initial_random: 0,
                sweep,
                ..defaults.clone()
            };
            AllocationUcb::new(options)
                .propose(&ctx, &mut ChaCha8Rng::seed_from_u64(1))
                .unwrap()
        };
        let plain = propose(None);
        let swept = propose(Some(UNGATED_SWEEP));
        assert_eq!(swept.allocation, plain.allocation);
        assert_eq!(swept.reason, "ucb");
    }

    /// The gates: a task whose map is fitted with no more noise than `noise_variance`, or that
    /// has been given `max_coverage` of its species box, passes its turn, and the proposal is
    /// the plain one.
    #[test]
    fn a_sweep_passes_a_task_fitted_with_little_noise_or_given_its_share_of_the_box() {
        let fixture = spread_fixture();
        let constraints = Constraints::default();
        let counts = fixture.0.counts();
        let ctx = spread_context(&fixture, &constraints, &counts, &[]);
        // One observation so far: a sweep every observation from the first sweeps task 1.
        let noise = ctx.maps.gp(1).hyperparameters().noise_variance;
        let propose = |sweep: Option<Sweep>| {
            let options = AllocationUcbOptions {
                initial_random: 0,
                sweep,
                ..AllocationUcbOptions::default()
            };
            AllocationUcb::new(options)
                .propose(&ctx, &mut ChaCha8Rng::seed_from_u64(1))
                .unwrap()
        };
        let gated = |noise_variance, max_coverage| {
            Some(Sweep {
                noise_variance,
                max_coverage,
                ..UNGATED_SWEEP
            })
        };
        let plain = propose(None);
        assert_eq!(plain.reason, "ucb");
        // Task 1 has been given two coalitions (the earlier trial's and the phantom origin)
        // of a box of 5 x 4 x 3 = 60.
        assert_eq!(coalitions_given(&ctx, 1), 2);
        for passing in [gated(Some(noise), None), gated(None, Some(2.0 / 60.0))] {
            let passed = propose(passing);
            assert_eq!(
                (passed.allocation, passed.reason),
                (plain.allocation.clone(), plain.reason.clone())
            );
        }
        let swept = propose(gated(Some(noise * 0.5), Some(2.5 / 60.0)));
        assert_eq!(swept.reason, "ucb-sweep");
        assert_ne!(
            swept.allocation.rows()[1],
            fixture.2[0].allocation.rows()[1]
        );
        assert_eq!(propose(gated(None, None)).allocation, swept.allocation);
    }

    #[test]
    fn allocations_are_counted_with_idle_robots() {
        // 2 robots over 3 tasks or idle: C(5, 3) = 10; times 1 robot: 4.
        assert_eq!(allocation_count_for(&[2, 1], 3), 40.0);
    }
}

//! The ask/tell engine of one mission: team, tasks, trait-reward maps, history and strategy.
//!
//! Pure and deterministic: the randomness of the `k`-th proposal comes from a ChaCha stream
//! derived from the mission's seed and `k`, and that of the `n`-th model update from the seed
//! and `n`, so the whole state is the serialisable [`Mission`] value and a restored mission
//! continues exactly as the original would have. It accepts observations of allocations it did
//! not propose. It performs no I/O.
//!
//! Every operation runs under the ambient cancellation token ([`crate::cancel`]): a cancelled
//! `ask`, `tell` or demonstration upload returns an error for which [`MissionError::cancelled`]
//! is `Some`, and leaves the mission as it was (`ask` still counts nothing, `tell` and the
//! uploads work on copies).

use std::sync::Arc;

use nalgebra::DMatrix;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::domain::{
    Allocation, Constraints, ConstraintsSpec, Demonstration, DomainError, Name, Team, unique_names,
};
use crate::gp::GpError;
use crate::model::MapsHead;
use crate::model::TraitRewardMaps;
use crate::solver::constrained::{AllowedResult, AllowedSearch, ConstrainedError, conflicts};
use crate::strategy::{
    Arm, ArmChanges, Context, Observation, Proposal, SearchCache, Strategy, StrategyError,
    StrategyHead, StrategySpec, StrategyState, believed_best,
};

/// Stream offsets: proposals use streams `0..`, model updates `2^40..`, the best-believed
/// search one fixed stream.
const UPDATE_STREAM: u64 = 1 << 40;
const BELIEVED_STREAM: u64 = 1 << 41;

#[derive(Debug, Error)]
pub enum MissionError {
    #[error("{0}")]
    Domain(#[from] DomainError),
    #[error("{field}: {reason}")]
    Invalid { field: String, reason: String },
    #[error("strategy: {0}")]
    Strategy(#[from] StrategyError),
    #[error("model: {0}")]
    Model(#[from] GpError),
    /// The work was cancelled (see [`crate::cancel`]).
    #[error("{0}")]
    Cancelled(#[from] crate::cancel::Cancelled),
}

impl MissionError {
    /// Whether the error is a cancellation, however deep it was raised.
    pub fn cancelled(&self) -> Option<crate::cancel::Cancelled> {
        match self {
            MissionError::Cancelled(c)
            | MissionError::Model(GpError::Cancelled(c))
            | MissionError::Strategy(StrategyError::Cancelled(c))
            | MissionError::Strategy(StrategyError::Model(GpError::Cancelled(c)))
            | MissionError::Strategy(StrategyError::Solver(
                crate::solver::SolverError::Cancelled(c),
            )) => Some(*c),
            _ => None,
        }
    }
}

/// The fixed configuration of a mission.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MissionConfig {
    pub tasks: Vec<Name>,
    /// Planned number of trials (drives the strategies' schedules).
    pub horizon: usize,
    pub seed: u64,
    pub strategy: StrategySpec,
    /// The rules every proposal satisfies, by name (resolved again for each team).
    #[serde(default, skip_serializing_if = "ConstraintsSpec::is_empty")]
    pub constraints: ConstraintsSpec,
}

/// A proposal with the model's prediction for each task.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Suggestion {
    pub proposal: Proposal,
    /// Raw trait aggregate per task.
    pub aggregate: Vec<Vec<f64>>,
    /// Predicted reward per task: (mean, standard deviation).
    pub predicted: Vec<(f64, f64)>,
}

/// The format of [`EngineHead`] this version writes (and the only one it reads).
pub const HEAD_FORMAT: u32 = 1;

/// What is stored of an engine beyond the record (observations, team versions,
/// demonstrations) and its configuration: the counters every random stream derives from, each
/// map's hyper-parameters and jitter, and the strategy's small state. Its zooming arms are
/// stored apart ([`Mission::arms`]). Small and of fixed size whatever the number of trials
/// (apart from the arms).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EngineHead {
    pub format: u32,
    pub proposals: u64,
    pub updates: u64,
    pub maps: MapsHead,
    pub strategy: StrategyHead,
}

/// Everything an engine is rebuilt from (see [`Mission::restore`]).
#[derive(Debug, Clone)]
pub struct EngineRecord {
    pub config: MissionConfig,
    /// The current team and its version.
    pub team: Team,
    pub team_version: u32,
    /// Every observation, in the order the engine was told them.
    pub history: Vec<Observation>,
    /// Every demonstration, in the order they were added.
    pub demonstrations: Vec<Demonstration>,
    pub head: EngineHead,
    /// The strategy's arms, ordered by key.
    pub arms: Vec<(i64, Arm)>,
}

/// One mission's whole state.
///
/// The maps, the history and the demonstrations are shared between copies (a copy is what a
/// change works on until it is committed): a suggestion, which changes none of them, copies
/// only the strategy's state; an observation copies the maps it extends.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Mission {
    config: MissionConfig,
    team: Team,
    team_version: u32,
    maps: Arc<TraitRewardMaps>,
    history: Arc<Vec<Observation>>,
    strategy: StrategyState,
    proposals: u64,
    updates: u64,
    /// Demonstrations warm-starting the maps (see [`Mission::add_demonstrations`]).
    #[serde(default)]
    demonstrations: Arc<Vec<Demonstration>>,
    /// `config.constraints` resolved against `team`, with the searches of their allowed
    /// allocations (derived; rebuilt whenever either changes).
    #[serde(skip)]
    rules: Arc<Rules>,
}

/// A mission's rules resolved against its team, and the searches of the allowed allocations
/// built for them so far (by robots available, the last [`Rules::KEPT`], each of at most
/// [`Rules::KEPT_BYTES`]: a larger box is built again at every proposal, as before). A search depends on
/// the rules, the team and the robots alone, so every proposal of the same robots can start
/// from it; it lives and dies with the rules (a team change resolves new rules) and is shared by
/// an engine's clones. The enumerated box of a small team and the allowed allocation a large
/// team's integer program found are then computed once, not at every proposal.
#[derive(Debug, Default)]
struct Rules {
    constraints: Constraints,
    searches: std::sync::Mutex<Vec<(Vec<u32>, Arc<AllowedResult>)>>,
}

impl Rules {
    /// Searches kept, for as many sets of robots available.
    const KEPT: usize = 4;
    /// The largest search kept (an engine keeps at most `KEPT` of them).
    const KEPT_BYTES: usize = 1 << 20;

    fn new(constraints: Constraints) -> Arc<Self> {
        Arc::new(Rules {
            constraints,
            searches: std::sync::Mutex::default(),
        })
    }

    /// The search kept for `available`, if any.
    fn search(&self, available: &[u32]) -> Option<Arc<AllowedResult>> {
        let kept = self.searches.lock().unwrap_or_else(|e| e.into_inner());
        kept.iter()
            .find(|(robots, _)| robots == available)
            .map(|(_, search)| Arc::clone(search))
    }

    /// Keeps a search built for `available` (not a cancelled one: it may succeed next time).
    fn keep(&self, available: &[u32], search: Arc<AllowedResult>) {
        match &*search {
            Err(ConstrainedError::Cancelled(_)) => return,
            Ok(found) if found.approx_bytes() > Self::KEPT_BYTES => return,
            _ => {}
        }
        let mut kept = self.searches.lock().unwrap_or_else(|e| e.into_inner());
        if kept.iter().any(|(robots, _)| robots == available) {
            return;
        }
        if kept.len() >= Self::KEPT {
            kept.remove(0);
        }
        kept.push((available.to_vec(), search));
    }
}

/// `spec` resolved against `tasks` and `team`, refused when a name or bound is invalid
/// (`constraints.tasks...` names it), when the tasks and species are too many to search under
/// rules or a large team's search can neither find an allowed allocation nor prove there is
/// none within its limit, or when no allocation of the whole team satisfies the rules together (the error names a
/// smallest set of rules in conflict).
pub fn resolve_constraints(
    spec: &ConstraintsSpec,
    tasks: &[Name],
    team: &Team,
) -> Result<Constraints, MissionError> {
    Ok(resolve_rules(spec, tasks, team)?.constraints.clone())
}

/// [`resolve_constraints`], keeping the search that found an allowed allocation of the whole
/// team for the proposals that use it.
fn resolve_rules(
    spec: &ConstraintsSpec,
    tasks: &[Name],
    team: &Team,
) -> Result<Arc<Rules>, MissionError> {
    let rules = Rules::new(Constraints::resolve(spec, tasks, team)?);
    if rules.constraints.is_empty() {
        return Ok(rules);
    }
    let refused = |e: ConstrainedError| match e {
        ConstrainedError::Cancelled(c) => MissionError::Cancelled(c),
        other => MissionError::Invalid {
            field: "constraints".into(),
            reason: other.to_string(),
        },
    };
    let counts = team.counts();
    let search = AllowedSearch::new(&rules.constraints, team, &counts).map_err(refused)?;
    if search.any().map_err(MissionError::Cancelled)?.is_some() {
        rules.keep(&counts, Arc::new(Ok(search)));
        return Ok(rules);
    }
    let conflict = conflicts(&rules.constraints, team, &counts).map_err(refused)?;
    if !conflict.is_empty() {
        return Err(MissionError::Invalid {
            field: "constraints".into(),
            reason: format!(
                "no allocation of the team satisfies these rules together: {}",
                conflict.join(", ")
            ),
        });
    }
    Ok(rules)
}

impl Mission {
    pub fn new<S: AsRef<str>>(
        tasks: &[S],
        team: Team,
        horizon: usize,
        seed: u64,
        strategy: StrategySpec,
    ) -> Result<Self, MissionError> {
        let tasks = unique_names(tasks, "tasks")?;
        if horizon == 0 {
            return Err(MissionError::Invalid {
                field: "horizon".into(),
                reason: "must be at least 1".into(),
            });
        }
        strategy
            .check_team(tasks.len(), &team)
            .map_err(|(field, reason)| MissionError::Invalid { field, reason })?;
        let state = strategy.build();
        let maps =
            TraitRewardMaps::new(state.map_config(), tasks.len(), team.active_traits().len())?;
        let rules = Rules::new(Constraints::none(tasks.len()));
        Ok(Mission {
            config: MissionConfig {
                tasks,
                horizon,
                seed,
                strategy,
                constraints: ConstraintsSpec::default(),
            },
            rules,
            team,
            team_version: 0,
            maps: Arc::new(maps),
            history: Arc::default(),
            strategy: state,
            proposals: 0,
            updates: 0,
            demonstrations: Arc::default(),
        })
    }

    /// The same mission under `spec` (see [`resolve_constraints`]); before any trial or later,
    /// every later proposal satisfies them.
    pub fn with_constraints(mut self, spec: ConstraintsSpec) -> Result<Self, MissionError> {
        self.rules = resolve_rules(&spec, &self.config.tasks, &self.team)?;
        self.config.constraints = spec;
        Ok(self)
    }

    /// The mission's rules, resolved against its current team.
    pub fn constraints(&self) -> &Constraints {
        &self.rules.constraints
    }

    /// The paths of the rules `allocation` (of the current team) breaks.
    pub fn violations(&self, allocation: &Allocation) -> Vec<String> {
        self.rules
            .constraints
            .violations(allocation.rows(), &self.team, &self.team.counts())
    }

    pub fn config(&self) -> &MissionConfig {
        &self.config
    }
    pub fn team(&self) -> &Team {
        &self.team
    }
    pub fn team_version(&self) -> u32 {
        self.team_version
    }
    pub fn history(&self) -> &[Observation] {
        &self.history
    }
    pub fn maps(&self) -> &TraitRewardMaps {
        &self.maps
    }
    pub fn strategy(&self) -> &StrategyState {
        &self.strategy
    }
    pub fn n_tasks(&self) -> usize {
        self.config.tasks.len()
    }
    pub fn demonstrations(&self) -> &[Demonstration] {
        &self.demonstrations
    }

    /// The head of this engine (see [`EngineHead`]).
    pub fn head(&self) -> EngineHead {
        EngineHead {
            format: HEAD_FORMAT,
            proposals: self.proposals,
            updates: self.updates,
            maps: self.maps.head(),
            strategy: self.strategy.head(),
        }
    }

    /// The strategy's arms, ordered by key.
    pub fn arms(&self) -> Vec<(i64, Arm)> {
        self.strategy.arms()
    }

    /// The arms to store after `before` became this engine.
    pub fn arm_changes(&self, before: &Mission) -> ArmChanges {
        self.strategy.arm_changes(&before.strategy)
    }

    /// The engine of a record, equal bit for bit to the one whose head, arms and record
    /// they are: the maps are rebuilt from the observations and demonstrations with the
    /// stored hyper-parameters and jitters (no fit), the strategy from its head and arms.
    pub fn restore(record: EngineRecord) -> Result<Self, MissionError> {
        Ok(Self::restore_with_factors(record, Vec::new())?.0)
    }

    /// The factors of the maps' models ([`TraitRewardMaps::factors`]): derived state, kept only
    /// to make a later [`Self::restore_with_factors`] of the same engine cheaper.
    pub fn factors(&self) -> Vec<&[f64]> {
        self.maps.factors()
    }

    /// [`Self::restore`] taking the factors this engine's maps had ([`Self::factors`]) instead
    /// of factorising, each only when it checks out against its model (so a stale or damaged
    /// factor costs time, never a different engine); also returns how many were taken.
    pub fn restore_with_factors(
        record: EngineRecord,
        factors: Vec<Vec<f64>>,
    ) -> Result<(Self, usize), MissionError> {
        let EngineRecord {
            config,
            team,
            team_version,
            history,
            demonstrations,
            head,
            arms,
        } = record;
        if head.format != HEAD_FORMAT {
            return Err(MissionError::Invalid {
                field: "head.format".into(),
                reason: format!(
                    "engine head format {} (this version reads {HEAD_FORMAT})",
                    head.format
                ),
            });
        }
        let n_tasks = config.tasks.len();
        let map_config = config.strategy.build().map_config();
        let active = team.active_traits();
        for (i, o) in history.iter().enumerate() {
            if o.aggregate.len() != n_tasks || o.rewards.len() != n_tasks {
                return Err(MissionError::Invalid {
                    field: format!("history[{i}]"),
                    reason: "does not match the mission's tasks".into(),
                });
            }
        }
        let data = task_data(&team, n_tasks, &history, |o| (&o.aggregate, &o.rewards));
        let demos = if head.maps.priors.is_empty() {
            Vec::new()
        } else {
            task_data(&team, n_tasks, &demonstrations, |d| {
                (&d.aggregate, &d.rewards)
            })
        };
        let cap = prior_points(n_tasks, map_config.refit.max_fit_points);
        let (maps, taken) = TraitRewardMaps::restore_with_factors(
            map_config,
            active.len(),
            &head.maps,
            &data,
            &demos,
            cap,
            factors,
        )?;
        let counts = team.counts();
        // A stored spec resolved when it was stored; it must again (else the record is bad).
        let rules = Rules::new(Constraints::resolve(
            &config.constraints,
            &config.tasks,
            &team,
        )?);
        let ctx = Context {
            team: &team,
            constraints: &rules.constraints,
            available: &counts,
            n_tasks,
            horizon: config.horizon,
            maps: &maps,
            history: &history,
            pending: &[],
            cache: SearchCache::default(),
        };
        let strategy = StrategyState::restore(&config.strategy, head.strategy, arms, &ctx)?;
        let mission = Mission {
            config,
            team,
            team_version,
            maps: Arc::new(maps),
            history: Arc::new(history),
            strategy,
            proposals: head.proposals,
            updates: head.updates,
            demonstrations: Arc::new(demonstrations),
            rules,
        };
        Ok((mission, taken))
    }

    /// An engine from the whole-engine state of the previous storage format (JSON of
    /// [`Mission`]), completed as [`StrategyState::settle_legacy`] does; the flag is false when
    /// that could not be done exactly.
    pub fn from_legacy_state(state: &str) -> Result<(Self, bool), MissionError> {
        let mut mission: Mission =
            serde_json::from_str(state).map_err(|e| MissionError::Invalid {
                field: "state".into(),
                reason: format!("unreadable engine state: {e}"),
            })?;
        mission.rules = Rules::new(Constraints::resolve(
            &mission.config.constraints,
            &mission.config.tasks,
            &mission.team,
        )?);
        let counts = mission.team.counts();
        let mut strategy = mission.strategy.clone();
        let exact = strategy.settle_legacy(&mission.context(&counts, &[]))?;
        mission.strategy = strategy;
        Ok((mission, exact))
    }

    /// Adds demonstrations and rebuilds the maps on them.
    ///
    /// How they are weighed: per task, a separate GP (its own hyper-parameters, hence its own
    /// noise level) is fitted on the demonstrations' normalised aggregates and becomes the
    /// *prior mean* of the online map, which then models the residuals of online observations
    /// from it. Demonstrations thus shape where the model expects reward before and between
    /// online trials, while online data — the current team, the current environment — override
    /// them wherever they exist; a poor or outdated demonstration cannot pin the posterior.
    ///
    /// Cost is bounded whatever the number of demonstrations: each prior conditions on at most
    /// [`prior_points`] of them (a deterministic even stride through all of them, newest
    /// included) and fits its hyper-parameters on at most `refit.max_fit_points` of those.
    /// Every demonstration is kept (and used again when the maps are next rebuilt).
    pub fn add_demonstrations(&mut self, demos: Vec<Demonstration>) -> Result<(), MissionError> {
        crate::cancel::check()?;
        for (i, d) in demos.iter().enumerate() {
            if d.aggregate.len() != self.n_tasks()
                || d.rewards.len() != self.n_tasks()
                || d.aggregate
                    .iter()
                    .any(|row| row.len() != self.team.n_traits())
            {
                return Err(MissionError::Invalid {
                    field: format!("demonstrations[{i}]"),
                    reason: "does not match the mission's tasks and traits".into(),
                });
            }
        }
        let mut all = (*self.demonstrations).clone();
        all.extend(demos);
        let mut rng = self.rng(UPDATE_STREAM + self.updates);
        let maps = self.rebuilt_maps(&self.team, &all, &mut rng)?;
        self.maps = Arc::new(maps);
        self.demonstrations = Arc::new(all);
        self.updates += 1;
        self.strategy.demonstrations_changed();
        Ok(())
    }

    /// Replaces every demonstration (e.g. after some were deleted) and rebuilds the maps.
    pub fn replace_demonstrations(
        &mut self,
        demos: Vec<Demonstration>,
    ) -> Result<(), MissionError> {
        crate::cancel::check()?;
        let mut rng = self.rng(UPDATE_STREAM + self.updates);
        let maps = self.rebuilt_maps(&self.team, &demos, &mut rng)?;
        self.maps = Arc::new(maps);
        self.demonstrations = Arc::new(demos);
        self.updates += 1;
        self.strategy.demonstrations_changed();
        Ok(())
    }

    /// Maps for `team` from every observation, on top of priors from `demos`.
    fn rebuilt_maps(
        &self,
        team: &Team,
        demos: &[Demonstration],
        rng: &mut ChaCha8Rng,
    ) -> Result<TraitRewardMaps, MissionError> {
        let n_tasks = self.n_tasks();
        let priors = if demos.is_empty() {
            Vec::new()
        } else {
            let config = self.maps.config();
            TraitRewardMaps::fit_priors(
                config,
                &task_data(team, n_tasks, demos, |d| (&d.aggregate, &d.rewards)),
                prior_points(n_tasks, config.refit.max_fit_points),
                rng,
            )?
        };
        let data = task_data(team, n_tasks, &self.history, |o| (&o.aggregate, &o.rewards));
        Ok(TraitRewardMaps::rebuild(
            self.maps.config().clone(),
            team.active_traits().len(),
            &data,
            priors,
            rng,
        )?)
    }

    /// The strategies' view of this engine with `available` robots per species beside the
    /// `pending` trials' aggregates (with the search of the allowed allocations kept for those
    /// robots, if any).
    fn context<'a>(&'a self, available: &'a [u32], pending: &'a [Vec<Vec<f64>>]) -> Context<'a> {
        Context {
            team: &self.team,
            constraints: &self.rules.constraints,
            available,
            n_tasks: self.config.tasks.len(),
            horizon: self.config.horizon,
            maps: &self.maps,
            history: &self.history,
            pending,
            cache: SearchCache::with_allowed(self.rules.search(available)),
        }
    }

    /// Keeps the search of the allowed allocations a context built, for the next ones.
    fn keep_search(&self, ctx: &Context) {
        if let Some(search) = ctx.cache.allowed() {
            self.rules.keep(ctx.available, search);
        }
    }

    fn rng(&self, stream: u64) -> ChaCha8Rng {
        let mut rng = ChaCha8Rng::seed_from_u64(self.config.seed);
        rng.set_stream(stream);
        rng
    }

    /// The next coalition using all robots.
    pub fn ask(&mut self) -> Result<Suggestion, MissionError> {
        let counts = self.team.counts();
        self.ask_within(&counts, &[])
    }

    /// The next coalition using at most `available` robots per species, beside the `pending`
    /// trials (their raw aggregates, tasks x all traits), which hold the other robots.
    pub fn ask_within(
        &mut self,
        available: &[u32],
        pending: &[Vec<Vec<f64>>],
    ) -> Result<Suggestion, MissionError> {
        crate::cancel::check()?;
        if available.len() != self.team.n_species()
            || available
                .iter()
                .zip(self.team.counts())
                .any(|(a, n)| *a > n)
        {
            return Err(MissionError::Invalid {
                field: "available".into(),
                reason: "must give, per species, at most the team's count".into(),
            });
        }
        let n_traits = self.team.traits().len();
        if let Some(i) = pending.iter().position(|aggregate| {
            aggregate.len() != self.n_tasks()
                || aggregate
                    .iter()
                    .any(|row| row.len() != n_traits || row.iter().any(|v| !v.is_finite()))
        }) {
            return Err(MissionError::Invalid {
                field: format!("pending[{i}]"),
                reason: "must give, per task, a finite value for each of the team's traits".into(),
            });
        }
        let mut rng = self.rng(self.proposals);
        let ctx = self.context(available, pending);
        // Propose on a copy of the strategy's state, so that a failed (e.g. cancelled) ask
        // leaves the mission exactly as it was.
        let mut strategy = self.strategy.clone();
        let proposal = strategy.propose(&ctx, &mut rng);
        self.keep_search(&ctx);
        let proposal = proposal?;
        debug_assert!(proposal.allocation.fits(available));
        let aggregate = proposal.allocation.aggregate_rows(&self.team);
        let predicted = self.predict_allocation(&proposal.allocation)?;
        self.strategy = strategy;
        self.proposals += 1;
        Ok(Suggestion {
            proposal,
            aggregate,
            predicted,
        })
    }

    /// Predicted (mean, std) per task for an allocation of the current team.
    pub fn predict_allocation(
        &self,
        allocation: &Allocation,
    ) -> Result<Vec<(f64, f64)>, MissionError> {
        let x = allocation.normalised_aggregate(&self.team);
        (0..self.n_tasks())
            .map(|m| {
                let point = DMatrix::from_fn(1, x.ncols(), |_, j| x[(m, j)]);
                let (mu, sd) = self.maps.predict(m, &point)?;
                Ok((mu[0], sd[0]))
            })
            .collect()
    }

    /// The allocation whose predicted total reward (sum of posterior means) is highest, and that
    /// total: found exactly over every allocation of the team when a task's species box is
    /// small enough, else by robot transfers from the idle allocation, the best observed one and
    /// two random ones (a local optimum; fixed seed, so repeated calls agree).
    pub fn best_believed(&self) -> Result<(f64, Allocation), MissionError> {
        let counts = self.team.counts();
        let ctx = self.context(&counts, &[]);
        let mut rng = self.rng(BELIEVED_STREAM);
        let found = believed_best(&ctx, &mut rng);
        self.keep_search(&ctx);
        let found = found?;
        Ok((found.total, Allocation::from_rows_unchecked(found.rows)))
    }

    /// Records the observed per-task rewards of an allocation (proposed or not).
    pub fn tell(
        &mut self,
        rows: Vec<Vec<u32>>,
        rewards: &[f64],
    ) -> Result<&Observation, MissionError> {
        crate::cancel::check()?;
        let allocation = Allocation::new(rows, &self.team, self.n_tasks())?;
        if rewards.len() != self.n_tasks() {
            return Err(DomainError::DimensionMismatch {
                field: "rewards".into(),
                expected: self.n_tasks(),
                found: rewards.len(),
            }
            .into());
        }
        if let Some(m) = rewards.iter().position(|r| !r.is_finite()) {
            return Err(MissionError::Invalid {
                field: format!("rewards[{m}]"),
                reason: "must be a finite number".into(),
            });
        }
        let aggregate = allocation.aggregate_rows(&self.team);
        let inputs = self.team.normalise_rows(&aggregate);
        let mut rng = self.rng(UPDATE_STREAM + self.updates);
        // Update the model on a copy so that a failure leaves the mission unchanged.
        let mut maps = (*self.maps).clone();
        maps.add(&inputs, rewards, &mut rng)?;
        self.maps = Arc::new(maps);
        self.updates += 1;
        Arc::make_mut(&mut self.history).push(Observation {
            allocation,
            aggregate,
            rewards: rewards.to_vec(),
            team_version: self.team_version,
        });
        let counts = self.team.counts();
        let last = self.history.last().expect("just pushed").clone();
        // Field by field (not `self.context`): the strategy is borrowed mutably beside it.
        let ctx = Context {
            team: &self.team,
            constraints: &self.rules.constraints,
            available: &counts,
            n_tasks: self.config.tasks.len(),
            horizon: self.config.horizon,
            maps: &self.maps,
            history: &self.history,
            pending: &[],
            cache: SearchCache::default(),
        };
        self.strategy.observe(&ctx, &last);
        Ok(self.history.last().expect("just pushed"))
    }

    /// Replaces the team (other counts, species added or removed). The maps carry over: every
    /// past observation is re-expressed in the new team's normalised coordinates and the maps
    /// are refit; strategy state tied to the old team is reset.
    pub fn set_team(&mut self, team: Team) -> Result<(), MissionError> {
        self.set_team_with(team, None)
    }

    /// [`Self::set_team`] with new rules (`Some`) or the mission's rules resolved against the
    /// new team (`None`); nothing changes when either is refused.
    pub fn set_team_with(
        &mut self,
        team: Team,
        constraints: Option<ConstraintsSpec>,
    ) -> Result<(), MissionError> {
        self.config
            .strategy
            .check_team(self.n_tasks(), &team)
            .map_err(|(field, reason)| MissionError::Invalid { field, reason })?;
        if team.traits() != self.team.traits() {
            return Err(MissionError::Invalid {
                field: "traits".into(),
                reason: "a new team must have the mission's traits, in the same order".into(),
            });
        }
        let spec = constraints.unwrap_or_else(|| self.config.constraints.clone());
        let rules = resolve_rules(&spec, &self.config.tasks, &team)?;
        let mut rng = self.rng(UPDATE_STREAM + self.updates);
        let maps = self.rebuilt_maps(&team, &self.demonstrations, &mut rng)?;
        self.updates += 1;
        self.maps = Arc::new(maps);
        self.rules = rules;
        self.config.constraints = spec;
        self.team = team;
        self.team_version += 1;
        self.strategy.team_changed();
        Ok(())
    }
}

/// Work budget of the demonstration priors: the sum over tasks of the cube of the number of
/// demonstrations each prior conditions on (the Cholesky factor is `O(n^3)`). `1e9` lets a
/// mission of 8 tasks condition on 500 demonstrations per task (1,000 for one task), so that an
/// upload reaching the maximum of 10,000 demonstrations answers in about a second (release
/// build), and so does every later restore of the mission's maps.
pub const PRIOR_WORK_BUDGET: f64 = 1e9;

/// How many demonstrations each task's prior conditions on (an even stride through them, see
/// [`crate::model::strided`]): `cbrt(PRIOR_WORK_BUDGET / tasks)`, but never fewer than the
/// hyper-parameter fit uses (`max_fit_points`).
pub fn prior_points(n_tasks: usize, max_fit_points: usize) -> usize {
    let per_task = ((PRIOR_WORK_BUDGET / n_tasks.max(1) as f64).cbrt() + 1e-6).floor() as usize;
    per_task.max(max_fit_points).max(2)
}

/// Per task, what its map conditions on: the normalised aggregates (under `team`) and the
/// rewards of `records`, each record given by its raw aggregate rows and its rewards.
fn task_data<'a, T>(
    team: &Team,
    n_tasks: usize,
    records: &'a [T],
    fields: impl Fn(&'a T) -> (&'a Vec<Vec<f64>>, &'a Vec<f64>),
) -> Vec<(DMatrix<f64>, Vec<f64>)> {
    (0..n_tasks)
        .map(|m| {
            let rows: Vec<&Vec<f64>> = records.iter().map(|r| &fields(r).0[m]).collect();
            let rewards = records.iter().map(|r| fields(r).1[m]).collect();
            (team.normalise_rows(&rows), rewards)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use std::collections::BTreeMap;

    use super::*;
    use crate::domain::{DemonstrationSpec, SpeciesSpec};
    use crate::solver::constrained::tests::{large_rules, large_team};

    fn species(counts: [u32; 3]) -> Vec<SpeciesSpec> {
        [
            ("drone", [1.0, 2.0]),
            ("rover", [2.0, 0.5]),
            ("truck", [0.5, 3.0]),
        ]
        .iter()
        .zip(counts)
        .map(|((name, traits), count)| SpeciesSpec {
            name: (*name).into(),
            count,
            traits: traits.to_vec(),
        })
        .collect()
    }

    fn team(counts: [u32; 3]) -> Team {
        Team::new(&["speed", "payload"], &species(counts)).expect("team")
    }

    fn rewards(rows: &[Vec<u32>]) -> Vec<f64> {
        rows.iter()
            .enumerate()
            .map(|(m, row)| {
                row.iter()
                    .enumerate()
                    .map(|(s, &x)| (s as f64 + 1.0) * (m as f64 + 1.0) * f64::from(x).sqrt())
                    .sum::<f64>()
                    - 0.3 * f64::from(row.iter().sum::<u32>()).powf(1.5)
            })
            .collect()
    }

    fn demo(allocation: Vec<Vec<u32>>) -> Demonstration {
        let spec = DemonstrationSpec {
            traits: vec!["speed".into(), "payload".into()],
            species: species([2, 1, 1])[..2].to_vec(),
            rewards: rewards(&allocation),
            allocation,
        };
        let traits = team([1, 1, 1]).traits().to_vec();
        Demonstration::from_spec(&spec, &traits, 2).expect("demonstration")
    }

    /// The record a store would hold of `m`, with `arms` as the stored arms.
    fn record(m: &Mission, arms: &BTreeMap<i64, Arm>) -> EngineRecord {
        EngineRecord {
            config: m.config().clone(),
            team: m.team().clone(),
            team_version: m.team_version(),
            history: m.history().to_vec(),
            demonstrations: m.demonstrations().to_vec(),
            head: m.head(),
            arms: arms.iter().map(|(k, a)| (*k, a.clone())).collect(),
        }
    }

    /// Same head, same arms, same predictions bit for bit, same next suggestion.
    fn assert_same(restored: &Mission, m: &Mission, step: &str) {
        assert_eq!(restored.head(), m.head(), "{step}: head");
        assert_eq!(restored.arms(), m.arms(), "{step}: arms");
        let probe = Allocation::new(vec![vec![1, 0, 1], vec![0, 1, 0]], m.team(), 2)
            .expect("probe allocation");
        let (a, b) = (
            restored.predict_allocation(&probe).expect("predict"),
            m.predict_allocation(&probe).expect("predict"),
        );
        let bits = |v: &[(f64, f64)]| -> Vec<(u64, u64)> {
            v.iter().map(|(x, y)| (x.to_bits(), y.to_bits())).collect()
        };
        assert_eq!(bits(&a), bits(&b), "{step}: predictions");
        let (mut r, mut o) = (restored.clone(), m.clone());
        assert_eq!(
            r.ask().expect("ask restored"),
            o.ask().expect("ask original"),
            "{step}: next suggestion"
        );
    }

    #[test]
    fn an_engine_is_rebuilt_from_its_head_arms_and_record_bit_for_bit() {
        for name in StrategySpec::NAMES {
            let spec = StrategySpec::by_name(name).expect("strategy");
            let mut m = Mission::new(&["a", "b"], team([3, 2, 2]), 4, 5, spec).expect("mission");
            let mut arms: BTreeMap<i64, Arm> = BTreeMap::new();
            let mut reasons = std::collections::BTreeSet::new();
            // allocation-ucb goes on past the step where its maps begin to merge repeated inputs
            // (35 here; checked below), so that the restores go through the merged posterior.
            let steps = if name == "allocation-ucb" { 48 } else { 16 };
            for step in 0..steps {
                let before = m.clone();
                match step {
                    3 => m
                        .add_demonstrations(vec![
                            demo(vec![vec![1, 0], vec![1, 1]]),
                            demo(vec![vec![2, 1], vec![0, 0]]),
                        ])
                        .expect("demonstrations"),
                    6 => {
                        let rows = vec![vec![1, 1, 0], vec![1, 0, 1]];
                        let r = rewards(&rows);
                        m.tell(rows, &r).expect("external");
                    }
                    9 => m.set_team(team([2, 2, 3])).expect("team"),
                    12 => m
                        .replace_demonstrations(Vec::new())
                        .expect("no demonstrations"),
                    _ => {
                        let suggestion = m.ask().expect("ask");
                        reasons.insert(suggestion.proposal.reason.clone());
                        let rows = suggestion.proposal.allocation.rows().to_vec();
                        let r = rewards(&rows);
                        m.tell(rows, &r).expect("tell");
                    }
                }
                // The store applies the arm changes of each write.
                let changes = m.arm_changes(&before);
                if changes.clear {
                    arms.clear();
                }
                arms.extend(changes.upsert);
                let step = format!("{name}, step {step}");
                assert_eq!(
                    arms.iter()
                        .map(|(k, a)| (*k, a.clone()))
                        .collect::<Vec<_>>(),
                    m.arms(),
                    "{step}: stored arms"
                );
                let restored = Mission::restore(record(&m, &arms)).expect("restore");
                assert_same(&restored, &m, &step);
                // From the engine's own factors: every one taken, the same engine.
                let factors: Vec<Vec<f64>> = m.factors().iter().map(|f| f.to_vec()).collect();
                let count = factors.len();
                let (warm, taken) =
                    Mission::restore_with_factors(record(&m, &arms), factors).expect("warm");
                assert_eq!(taken, count, "{step}: factors taken");
                assert_same(&warm, &m, &step);
                // The previous format's whole state converts to the same engine.
                let legacy = serde_json::to_string(&m).expect("state");
                let (converted, exact) = Mission::from_legacy_state(&legacy).expect("legacy");
                assert!(exact, "{step}: legacy state settled exactly");
                assert_same(&converted, &m, &step);
            }
            if name == "cmtab" {
                assert!(
                    reasons.contains("zoom") && reasons.contains("final"),
                    "cmtab went through both phases: {reasons:?}"
                );
            }
            // allocation-ucb's maps merge repeated inputs by now (so the restores above went
            // through the merged posterior); the others' never do.
            let merged = (0..2).any(|t| {
                let gp = m.maps().gp(t);
                gp.conditioning_size() < gp.n_observations()
            });
            assert_eq!(merged, name == "allocation-ucb", "{name}: merged maps");
            let head = serde_json::to_string(&m.head()).expect("head");
            assert!(head.len() < 2_000, "{name}: head of {} bytes", head.len());
        }
    }

    /// Pending trials are checked before anything is drawn: a malformed one is refused with its
    /// index named and leaves the engine as it was; none at all is the plain `ask`.
    #[test]
    fn an_ask_beside_pending_trials_checks_them_and_changes_nothing_when_refused() {
        let spec = StrategySpec::by_name("allocation-ucb").expect("strategy");
        let m = Mission::new(&["a", "b"], team([3, 2, 2]), 12, 5, spec).expect("mission");
        let counts = m.team().counts();
        let good = vec![vec![1.0; m.team().traits().len()]; 2];
        let cases = [
            (vec![good.clone(), good[..1].to_vec()], "pending[1]"),
            (vec![vec![vec![1.0]; 2]], "pending[0]"),
            (
                vec![vec![vec![f64::NAN; m.team().traits().len()]; 2]],
                "pending[0]",
            ),
        ];
        for (pending, field) in cases {
            let mut tried = m.clone();
            match tried.ask_within(&counts, &pending) {
                Err(MissionError::Invalid { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: {other:?}"),
            }
            assert_eq!(
                tried.ask().expect("ask after the refusal"),
                m.clone().ask().expect("ask"),
                "{field}"
            );
        }
        assert_eq!(
            m.clone().ask_within(&counts, &[]).expect("ask within"),
            m.clone().ask().expect("ask")
        );
    }

    #[test]
    fn a_head_of_another_format_or_strategy_is_refused() {
        let m = Mission::new(&["a", "b"], team([3, 2, 2]), 12, 5, StrategySpec::Random)
            .expect("mission");
        let mut r = record(&m, &BTreeMap::new());
        r.head.format = HEAD_FORMAT + 1;
        assert!(matches!(
            Mission::restore(r),
            Err(MissionError::Invalid { field, .. }) if field == "head.format"
        ));
        let mut r = record(&m, &BTreeMap::new());
        r.head.strategy = StrategyHead::Us;
        assert!(Mission::restore(r).is_err());
    }

    /// The searches an engine keeps: found again for the same robots only, never a cancelled
    /// one, at most `KEPT` of them (the oldest go first), and none larger than `KEPT_BYTES`.
    #[test]
    fn the_rules_keep_small_searches_per_set_of_robots() {
        let team = large_team(2, 3, 1);
        let tasks: Vec<Name> = ["a", "b"]
            .iter()
            .map(|t| Name::parse(t, "t").unwrap())
            .collect();
        let spec: ConstraintsSpec =
            serde_json::from_value(serde_json::json!({"tasks": {"a": {"min_robots": 1}}})).unwrap();
        let rules = Rules::new(Constraints::resolve(&spec, &tasks, &team).unwrap());
        let search =
            |counts: &[u32]| Arc::new(AllowedSearch::new(&rules.constraints, &team, counts));
        rules.keep(&[3, 3], search(&[3, 3]));
        assert!(rules.search(&[3, 3]).is_some());
        assert!(rules.search(&[3, 2]).is_none());
        rules.keep(
            &[1, 1],
            Arc::new(Err(ConstrainedError::Cancelled(
                crate::cancel::Cancelled::Deadline,
            ))),
        );
        assert!(
            rules.search(&[1, 1]).is_none(),
            "a cancelled search is kept"
        );
        for n in 0..Rules::KEPT as u32 {
            rules.keep(&[n, 0], search(&[n, 0]));
        }
        assert!(
            rules.search(&[3, 3]).is_none(),
            "the oldest stays past KEPT"
        );
        assert!(rules.search(&[0, 0]).is_some());
        // A box of 2^18 rows (18 species of one robot) is too large to keep.
        let wide = large_team(18, 1, 1);
        let c = Constraints::resolve(&spec, &tasks[..1], &wide).unwrap();
        let big = Rules::new(c.clone());
        let counts = wide.counts();
        let found = AllowedSearch::new(&c, &wide, &counts).unwrap();
        assert!(
            found.approx_bytes() > Rules::KEPT_BYTES,
            "{} bytes",
            found.approx_bytes()
        );
        big.keep(&counts, Arc::new(Ok(found)));
        assert!(big.search(&counts).is_none(), "a large box is kept");
    }

    /// Teams whose species box is far too large to enumerate: the rules go to the integer
    /// program, and every strategy's proposals, and the model's best allocation, still satisfy
    /// them; a set nothing satisfies is refused naming its rules.
    #[test]
    fn every_strategy_keeps_to_rules_on_teams_too_large_to_enumerate() {
        // 8 species of 15 robots on 6 tasks; 6 species of 8 robots on 3 tasks (with 2 traits,
        // small enough for CMTAB's and US's coarse sets).
        let shapes = [
            (large_team(8, 15, 4), 6, large_rules(6)),
            (
                large_team(6, 8, 2),
                3,
                serde_json::json!({
                    "tasks": {
                        "m0": {"min_robots": 4, "max_robots": 12, "species": {"s2": {"max": 0}}},
                        "m1": {"min_traits": {"t1": 30}},
                        "m2": {"species": {"s0": {"min": 2, "max": 5}}}
                    }
                }),
            ),
        ];
        let mut ran = Vec::new();
        for (team, n_tasks, spec) in shapes {
            let spec: ConstraintsSpec = serde_json::from_value(spec).unwrap();
            let tasks: Vec<String> = (0..n_tasks).map(|m| format!("m{m}")).collect();
            let names: Vec<Name> = tasks.iter().map(|t| Name::parse(t, "t").unwrap()).collect();
            let c = Constraints::resolve(&spec, &names, &team).unwrap();
            let counts = team.counts();
            assert!(
                crate::solver::constrained::AllowedBox::new(&c, &team, &counts).is_err(),
                "the box is small enough to enumerate"
            );
            for name in crate::strategy::StrategySpec::NAMES {
                let strategy = crate::strategy::StrategySpec::by_name(name).unwrap();
                let Ok(mission) = Mission::new(&tasks, team.clone(), 30, 5, strategy) else {
                    continue; // a strategy refusing the team's shape (its set-up budget)
                };
                let mut mission = mission.with_constraints(spec.clone()).unwrap();
                for _ in 0..12 {
                    let suggestion = mission.ask().unwrap();
                    let rows = suggestion.proposal.allocation.rows().to_vec();
                    assert!(
                        c.allows(&rows, &team, &counts),
                        "{name} proposed {rows:?}, breaking {:?}",
                        c.violations(&rows, &team, &counts)
                    );
                    let r = rewards(&rows);
                    mission.tell(rows, &r).unwrap();
                }
                let (_, best) = mission.best_believed().unwrap();
                assert!(
                    c.allows(best.rows(), &team, &counts),
                    "{name}: best {best:?}"
                );
                ran.push(name);
            }
        }
        for name in crate::strategy::StrategySpec::NAMES {
            assert!(ran.contains(&name), "{name} did not run: {ran:?}");
        }
        let team = large_team(8, 15, 4);
        let tasks: Vec<String> = (0..6).map(|m| format!("m{m}")).collect();
        // 6 tasks x 25 robots each is more than the 120 robots.
        let tight: ConstraintsSpec = serde_json::from_value(serde_json::json!({
            "tasks": {"m0": {"min_robots": 25}, "m1": {"min_robots": 25}, "m2": {"min_robots": 25},
                      "m3": {"min_robots": 25}, "m4": {"min_robots": 25}, "m5": {"max_robots": 0}},
            "deploy_all": true
        }))
        .unwrap();
        let strategy = crate::strategy::StrategySpec::by_name("random").unwrap();
        let mission = Mission::new(&tasks, team.clone(), 30, 5, strategy).unwrap();
        let Err(MissionError::Invalid { field, reason }) = mission.with_constraints(tight) else {
            panic!("rules nothing satisfies were accepted")
        };
        assert_eq!(field, "constraints");
        assert!(
            reason.contains("constraints.tasks.m0.min_robots"),
            "{reason}"
        );
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(60))]

        /// On random small teams with random rule sets: a set no allocation satisfies is
        /// refused naming rules (brute force agrees), and otherwise every strategy's every
        /// proposal, and the model's best allocation, satisfy the rules.
        #[test]
        fn every_strategy_keeps_to_random_rules(
            (team, tasks, spec, seed) in crate::solver::constrained::tests::instance()
        ) {
            let counts = team.counts();
            let c = Constraints::resolve(&spec, &tasks, &team).unwrap();
            let allowed = crate::solver::constrained::tests::all_allocations(&counts, tasks.len())
                .into_iter()
                .filter(|a| c.allows(a, &team, &counts))
                .count();
            for name in crate::strategy::StrategySpec::NAMES {
                let strategy = crate::strategy::StrategySpec::by_name(name).unwrap();
                let Ok(mission) = Mission::new(&tasks, team.clone(), 20, seed, strategy) else {
                    continue; // a strategy refusing the team's shape (CMTAB's set-up budget)
                };
                let mut mission = match mission.with_constraints(spec.clone()) {
                    Ok(m) => m,
                    Err(e) => {
                        proptest::prop_assert_eq!(allowed, 0, "{} refused satisfiable rules: {}", name, e);
                        let MissionError::Invalid { field, reason } = e else {
                            panic!("{name}: {e}")
                        };
                        proptest::prop_assert_eq!(field, "constraints");
                        proptest::prop_assert!(reason.contains("constraints."), "{}", reason);
                        continue;
                    }
                };
                proptest::prop_assert!(allowed > 0, "{} accepted rules nothing satisfies", name);
                for _ in 0..5 {
                    let suggestion = mission.ask().unwrap();
                    let rows = suggestion.proposal.allocation.rows().to_vec();
                    proptest::prop_assert!(
                        c.allows(&rows, &team, &counts),
                        "{} proposed {:?}, breaking {:?}", name, rows, c.violations(&rows, &team, &counts)
                    );
                    let r = rewards(&rows);
                    mission.tell(rows, &r).unwrap();
                }
                let (_, best) = mission.best_believed().unwrap();
                proptest::prop_assert!(c.allows(best.rows(), &team, &counts), "{}: best {:?}", name, best);
            }
        }
    }
}

//! Trait-reward maps: one Gaussian process per task over normalised trait space.
//!
//! Inputs are task-trait aggregates divided by the current team's totals (active traits only),
//! outputs the observed task rewards. The maps own the refit schedule: hyper-parameters are
//! re-optimised by maximum marginal likelihood on a schedule ([`RefitSchedule`]) and, between
//! refits, new observations are appended to the Cholesky factor (`O(n^2)`), which gives exactly
//! the posterior a from-scratch build with the same hyper-parameters would give. Everything here
//! is deterministic for a given RNG stream. The maps know nothing of strategies or robots.
//!
//! An observation is never lost to a numerical failure: when a refit fails (the optimiser finds
//! no finite likelihood, or the refitted kernel matrix is not positive definite) the task keeps
//! its previous hyper-parameters, conditioned on all data, and retries the refit on the next
//! observation; when even appending under the previous hyper-parameters fails, the factor is
//! rebuilt with jitter up to [`FALLBACK_MAX_JITTER`]. Only cancellation ([`crate::cancel`]) and
//! invalid input are errors. The token is checked once per task.

use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use std::sync::{Arc, Mutex};

use crate::gp::{
    BatchPosterior, Bounds, GaussianProcess, GpConfig, GpError, Hyperparameters, KernelKind,
    PriorMean,
};

/// Largest diagonal jitter (normalised-`y` units) tried when an observation cannot be appended
/// under the configured `max_jitter`: the posterior then smooths more, but stays usable.
pub const FALLBACK_MAX_JITTER: f64 = 1.0;

/// When hyper-parameters are re-optimised.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RefitSchedule {
    /// Refit after every observation while a task has at most this many observations.
    pub dense_until: usize,
    /// Afterwards, refit once this many observations arrived since the last refit.
    pub every: usize,
    /// Fit hyper-parameters on at most this many observations (an even stride through the
    /// data, always including the newest); the posterior always conditions on all of them.
    pub max_fit_points: usize,
    /// Start the optimiser from the previous fit (else from the configured initial values).
    pub warm_start: bool,
    /// Which observations a refit of more than `max_fit_points` uses (see [`FitSample`]).
    /// Absent from options written before it existed, so a missing field is the stride they
    /// were fitted with.
    #[serde(skip_serializing_if = "FitSample::is_strided")]
    pub sample: FitSample,
}

impl Default for RefitSchedule {
    fn default() -> Self {
        RefitSchedule {
            dense_until: 30,
            every: 10,
            max_fit_points: 150,
            warm_start: true,
            sample: FitSample::Strided,
        }
    }
}

/// How a refit picks `max_fit_points` of a task's observations when it has more.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FitSample {
    /// An even stride through the data, the first and the newest included ([`strided`]). Each
    /// new observation shifts the stride, so two refits ten observations apart share fewer and
    /// fewer of their points (of 150: 133 at 160 observations, 75 at 300, 53 at 390), and the
    /// hyper-parameters move with the sample as much as with the data.
    #[default]
    Strided,
    /// The first observation and the `max_fit_points - 1` others whose fixed pseudo-random
    /// keys are smallest ([`nested`]): each new observation enters the sample with a
    /// probability of about `max_fit_points / n` and then pushes one point out, so a refit's
    /// sample is the previous one's with a few points swapped and the fit follows the data
    /// rather than the sample.
    Nested,
}

impl FitSample {
    fn is_strided(&self) -> bool {
        *self == FitSample::Strided
    }

    /// The indices of the `n` observations a fit on at most `cap` uses, in data order.
    pub fn picks(self, n: usize, cap: usize) -> Vec<usize> {
        match self {
            FitSample::Strided => strided(n, cap),
            FitSample::Nested => nested(n, cap),
        }
    }
}

/// How a strategy wants its maps kept (the default: ARD kernel, no phantom, latent std).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MapConfig {
    pub gp: GpConfig,
    /// Start every task with one phantom observation `0 -> 0` (the reference code's way of
    /// saying "zero prior mean"); it is never removed.
    pub phantom_origin: bool,
    /// Report predictive standard deviations including the white-noise term (scikit-learn's
    /// `predict(return_std=True)` does).
    pub include_noise_in_std: bool,
    pub refit: RefitSchedule,
    /// Refit a task with a lower length-scale floor when its fit explains much of the data as
    /// noise (see [`MisfitRefit`]); absent: never.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub misfit_refit: Option<MisfitRefit>,
}

/// A fit whose white-noise variance (in standardised-reward units) exceeds `noise_variance`
/// probably has structure its length-scale floor does not let it follow (a threshold, a narrow
/// peak): it is fitted again with the floor lowered to `length_scale_floor`, and that fit is
/// kept (its search space holds the first one's). The model is then rebuilt under the map's own
/// configuration with those hyper-parameters, so that a restored engine is the same. The
/// decision depends only on the data and the seeded fit, so it is reproduced exactly.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MisfitRefit {
    pub noise_variance: f64,
    pub length_scale_floor: f64,
}

impl MapConfig {
    /// The reference code's model: isotropic RBF with scikit-learn's defaults and bounds, a
    /// phantom origin point, predictive std including noise, refit from the initial values.
    pub fn paper() -> Self {
        let gp = GpConfig {
            kernel: KernelKind::Isotropic,
            ..GpConfig::default()
        };
        MapConfig {
            gp,
            phantom_origin: true,
            include_noise_in_std: true,
            refit: RefitSchedule {
                warm_start: false,
                ..RefitSchedule::default()
            },
            misfit_refit: None,
        }
    }
}

/// Per-task Gaussian processes over normalised trait space.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TraitRewardMaps {
    config: MapConfig,
    dim: usize,
    gps: Vec<GaussianProcess>,
    /// Observations (phantom included) at each task's last hyper-parameter fit.
    fitted_at: Vec<usize>,
    /// Per-task prior mean (from demonstrations); empty means zero for every task.
    #[serde(default)]
    priors: Vec<PriorMean>,
    /// Per task, the batch [`Self::predict_kept`] last answered (derived, shared by clones:
    /// a kept batch is checked against the model before use, see [`crate::gp::BatchPosterior`]).
    #[serde(skip)]
    kept: Arc<KeptBatches>,
}

/// Per task, the last batch answered by [`TraitRewardMaps::predict_kept`].
#[derive(Debug, Default)]
struct KeptBatches(Mutex<Vec<Option<BatchPosterior>>>);

impl TraitRewardMaps {
    /// Empty maps (only the phantom point, if configured) for `n_tasks` tasks in `dim` traits.
    /// With a phantom point the hyper-parameters are fitted to it, as the reference code does
    /// before its first selection (they go to their lower bounds).
    pub fn new(config: MapConfig, n_tasks: usize, dim: usize) -> Result<Self, GpError> {
        let (x, y) = Self::initial_data(&config, dim);
        let hyper = config.gp.initial_hyperparameters(dim);
        let gp = if y.is_empty() {
            GaussianProcess::with_hyperparameters(&config.gp, &x, &y, PriorMean::Zero, hyper)?
        } else {
            // The fit of one point is deterministic: no restarts are drawn from this stream.
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
            let no_restarts = GpConfig {
                restarts: 0,
                ..config.gp.clone()
            };
            let fitted =
                GaussianProcess::fit(&no_restarts, &x, &y, PriorMean::Zero, None, &mut rng)?;
            GaussianProcess::with_hyperparameters(
                &config.gp,
                &x,
                &y,
                PriorMean::Zero,
                fitted.hyperparameters().clone(),
            )?
        };
        Ok(TraitRewardMaps {
            config,
            dim,
            gps: vec![gp; n_tasks],
            fitted_at: vec![y.len(); n_tasks],
            priors: Vec::new(),
            kept: Arc::default(),
        })
    }

    fn initial_data(config: &MapConfig, dim: usize) -> (DMatrix<f64>, Vec<f64>) {
        if config.phantom_origin {
            (DMatrix::zeros(1, dim), vec![0.0])
        } else {
            (DMatrix::zeros(0, dim), Vec::new())
        }
    }

    /// Rebuilds every map from `data[m] = (inputs, rewards)` (e.g. after a team change moved the
    /// normalised coordinates) on top of the per-task `priors` (empty: zero), re-optimising
    /// hyper-parameters.
    pub fn rebuild<R: Rng>(
        config: MapConfig,
        dim: usize,
        data: &[(DMatrix<f64>, Vec<f64>)],
        priors: Vec<PriorMean>,
        rng: &mut R,
    ) -> Result<Self, GpError> {
        let mut maps = TraitRewardMaps::new(config, data.len(), dim)?;
        maps.priors = priors;
        for (m, (x, y)) in data.iter().enumerate() {
            crate::cancel::check()?;
            let (x0, y0) = Self::initial_data(&maps.config, dim);
            let x_all = stack(&x0, x);
            let y_all: Vec<f64> = y0.iter().chain(y).copied().collect();
            maps.gps[m] = if y_all.is_empty() {
                GaussianProcess::with_hyperparameters(
                    &maps.config.gp,
                    &x_all,
                    &y_all,
                    maps.prior(m),
                    maps.config.gp.initial_hyperparameters(dim),
                )?
            } else {
                match maps.fit(m, &x_all, &y_all, None, rng) {
                    Ok(gp) => gp,
                    // The initial hyper-parameters, with as much jitter as it takes.
                    Err(e) if refit_can_fall_back(&e) => {
                        crate::cancel::check()?;
                        let config = GpConfig {
                            max_jitter: maps.config.gp.max_jitter.max(FALLBACK_MAX_JITTER),
                            ..maps.config.gp.clone()
                        };
                        GaussianProcess::with_hyperparameters(
                            &config,
                            &x_all,
                            &y_all,
                            maps.prior(m),
                            maps.config.gp.initial_hyperparameters(dim),
                        )?
                    }
                    Err(e) => return Err(e),
                }
            };
            maps.fitted_at[m] = y_all.len();
        }
        Ok(maps)
    }

    pub fn config(&self) -> &MapConfig {
        &self.config
    }

    pub fn n_tasks(&self) -> usize {
        self.gps.len()
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    pub fn gp(&self, task: usize) -> &GaussianProcess {
        &self.gps[task]
    }

    /// Adds one observation per task (`inputs` rows = tasks) and refits on schedule.
    pub fn add<R: Rng>(
        &mut self,
        inputs: &DMatrix<f64>,
        rewards: &[f64],
        rng: &mut R,
    ) -> Result<(), GpError> {
        for (m, &reward) in rewards.iter().enumerate().take(self.gps.len()) {
            crate::cancel::check()?;
            let x: Vec<f64> = inputs.row(m).iter().copied().collect();
            match self.gps[m].push(&x, reward) {
                Ok(()) => {}
                Err(GpError::NotPositiveDefinite { .. }) => {
                    self.gps[m] = self.with_more_jitter(m, &x, reward)?;
                }
                Err(e) => return Err(e),
            }
            let n = self.gps[m].n_observations();
            let schedule = &self.config.refit;
            if n <= schedule.dense_until || n - self.fitted_at[m] >= schedule.every.max(1) {
                let (x_all, y_all) = (self.gps[m].x_train(), self.gps[m].y_train().to_vec());
                let warm = schedule
                    .warm_start
                    .then(|| self.gps[m].hyperparameters().clone());
                match self.fit(m, &x_all, &y_all, warm.as_ref(), rng) {
                    Ok(gp) => {
                        self.gps[m] = gp;
                        self.fitted_at[m] = n;
                    }
                    // Keep the previous hyper-parameters (the model already holds the new point)
                    // and try again on the next observation.
                    Err(e) if refit_can_fall_back(&e) => {}
                    Err(e) => return Err(e),
                }
            }
        }
        Ok(())
    }

    /// Task `m`'s model with `(x, reward)` appended under its current hyper-parameters, the
    /// factor rebuilt with jitter up to [`FALLBACK_MAX_JITTER`].
    fn with_more_jitter(
        &self,
        m: usize,
        x: &[f64],
        reward: f64,
    ) -> Result<GaussianProcess, GpError> {
        let gp = &self.gps[m];
        let config = GpConfig {
            max_jitter: gp.config().max_jitter.max(FALLBACK_MAX_JITTER),
            ..gp.config().clone()
        };
        let x_all = stack(&gp.x_train(), &DMatrix::from_row_slice(1, x.len(), x));
        let mut y_all = gp.y_train().to_vec();
        y_all.push(reward);
        GaussianProcess::with_hyperparameters(
            &config,
            &x_all,
            &y_all,
            gp.prior_mean().clone(),
            gp.hyperparameters().clone(),
        )
    }

    /// Whether some task's prior mean is a map fitted to demonstrations (checked without
    /// copying the priors, unlike [`Self::prior`]).
    pub fn has_demonstration_prior(&self) -> bool {
        self.priors.iter().any(|p| matches!(p, PriorMean::Gp(_)))
    }

    /// The prior mean of task `m`.
    pub fn prior(&self, m: usize) -> PriorMean {
        self.priors.get(m).cloned().unwrap_or(PriorMean::Zero)
    }

    fn fit<R: Rng>(
        &self,
        m: usize,
        x: &DMatrix<f64>,
        y: &[f64],
        warm: Option<&Hyperparameters>,
        rng: &mut R,
    ) -> Result<GaussianProcess, GpError> {
        let schedule = &self.config.refit;
        let gp = fit_subsampled(&self.config.gp, schedule, x, y, self.prior(m), warm, rng)?;
        let Some(misfit) = self.config.misfit_refit else {
            return Ok(gp);
        };
        let bounds = self.config.gp.length_scale_bounds;
        if gp.hyperparameters().noise_variance <= misfit.noise_variance
            || misfit.length_scale_floor >= bounds.lower
        {
            return Ok(gp);
        }
        let relaxed = GpConfig {
            length_scale_bounds: Bounds::new(misfit.length_scale_floor, bounds.upper),
            ..self.config.gp.clone()
        };
        let refit = match fit_subsampled(
            &relaxed,
            schedule,
            x,
            y,
            self.prior(m),
            Some(gp.hyperparameters()),
            rng,
        ) {
            Ok(refit) => refit,
            Err(e) if refit_can_fall_back(&e) => return Ok(gp),
            Err(e) => return Err(e),
        };
        GaussianProcess::with_hyperparameters(
            &self.config.gp,
            x,
            y,
            self.prior(m),
            refit.hyperparameters().clone(),
        )
    }

    /// The prior means of every task from its demonstrations (`demos[m] = (inputs, rewards)`,
    /// see [`Self::fit_prior`]), fitted in task order from `rng`.
    pub fn fit_priors<R: Rng>(
        config: &MapConfig,
        demos: &[(DMatrix<f64>, Vec<f64>)],
        max_points: usize,
        rng: &mut R,
    ) -> Result<Vec<PriorMean>, GpError> {
        demos
            .iter()
            .map(|(x, y)| {
                crate::cancel::check()?;
                let gp = Self::fit_prior(config, x, y, max_points, rng)?;
                Ok(PriorMean::Gp(Box::new(gp)))
            })
            .collect()
    }

    /// The prior-mean GP of one task from demonstrations (`x` normalised aggregates, `y`
    /// rewards), at bounded cost: it conditions on at most `max_points` of them (an even
    /// stride, see [`strided`]) and fits its hyper-parameters on at most
    /// `refit.max_fit_points` of those, as online refits do. When the fit fails numerically it
    /// falls back to the initial hyper-parameters with jitter up to [`FALLBACK_MAX_JITTER`].
    /// With at most `max_fit_points` demonstrations this is exactly a full fit on all of them.
    pub fn fit_prior<R: Rng>(
        config: &MapConfig,
        x: &DMatrix<f64>,
        y: &[f64],
        max_points: usize,
        rng: &mut R,
    ) -> Result<GaussianProcess, GpError> {
        let (x, y) = subsample(FitSample::Strided, x, y, max_points);
        match fit_subsampled(
            &config.gp,
            &config.refit,
            &x,
            &y,
            PriorMean::Zero,
            None,
            rng,
        ) {
            Ok(gp) => Ok(gp),
            Err(e) if refit_can_fall_back(&e) => {
                crate::cancel::check()?;
                let gp_config = GpConfig {
                    max_jitter: config.gp.max_jitter.max(FALLBACK_MAX_JITTER),
                    ..config.gp.clone()
                };
                GaussianProcess::with_hyperparameters(
                    &gp_config,
                    &x,
                    &y,
                    PriorMean::Zero,
                    config.gp.initial_hyperparameters(x.ncols()),
                )
            }
            Err(e) => Err(e),
        }
    }

    /// Posterior mean and standard deviation of task `m` at the rows of `points`.
    pub fn predict(
        &self,
        m: usize,
        points: &DMatrix<f64>,
    ) -> Result<(Vec<f64>, Vec<f64>), GpError> {
        self.gps[m].predict(points, self.config.include_noise_in_std)
    }

    /// [`Self::predict`] of a batch asked for again and again (the rows an exact allocation
    /// search prices at every proposal): the solved part of the last such batch of each task is
    /// kept and brought up to date, `O(n)` per point after an observation instead of `O(n^2)`
    /// (see [`GaussianProcess::predict_kept`]; the same bits whether kept or not).
    pub fn predict_kept(
        &self,
        m: usize,
        points: &DMatrix<f64>,
    ) -> Result<(Vec<f64>, Vec<f64>), GpError> {
        let gp = &self.gps[m];
        // Taken out while in use: a concurrent query of a clone computes its own.
        let mut kept = {
            let mut slots = self.kept.0.lock().unwrap_or_else(|e| e.into_inner());
            slots.get_mut(m).and_then(Option::take)
        };
        let result = gp.predict_kept(points, self.config.include_noise_in_std, &mut kept);
        if let Some(batch) = kept {
            let mut slots = self.kept.0.lock().unwrap_or_else(|e| e.into_inner());
            if slots.len() < self.gps.len() {
                slots.resize_with(self.gps.len(), || None);
            }
            slots[m] = Some(batch);
        }
        result
    }
}

/// What the engine head keeps of one Gaussian process: everything that is not its data.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GpHead {
    pub hyperparameters: Hyperparameters,
    /// The diagonal jitter its factor was built with (see [`GaussianProcess::jitter`]).
    pub jitter: f64,
    /// The jitter cap, when a numerical fallback raised it above the maps' configured one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_jitter: Option<f64>,
}

/// What the engine head keeps of the maps: per task, the online model's head and the
/// observation count at its last fit; per task, the demonstration prior's head (empty without
/// demonstrations). The data (observations, demonstrations) live in the record tables.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapsHead {
    pub tasks: Vec<GpHead>,
    pub fitted_at: Vec<usize>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub priors: Vec<GpHead>,
}

impl GpHead {
    fn of(gp: &GaussianProcess, config: &GpConfig) -> Self {
        let max_jitter = gp.config().max_jitter;
        GpHead {
            hyperparameters: gp.hyperparameters().clone(),
            jitter: gp.jitter(),
            max_jitter: (max_jitter.to_bits() != config.max_jitter.to_bits()).then_some(max_jitter),
        }
    }

    /// The model of `(x, y)` on top of `prior` with these hyper-parameters and this jitter,
    /// bit for bit the one the head was taken from; with `factor` (that model's
    /// [`GaussianProcess::factor`]), without factorising when it checks out. The flag says
    /// whether the factor was taken.
    fn restore(
        &self,
        config: &GpConfig,
        x: &DMatrix<f64>,
        y: &[f64],
        prior: PriorMean,
        factor: Option<Vec<f64>>,
    ) -> Result<(GaussianProcess, bool), GpError> {
        let config = match self.max_jitter {
            Some(max_jitter) => GpConfig {
                max_jitter,
                ..config.clone()
            },
            None => config.clone(),
        };
        let hyper = self.hyperparameters.clone();
        match factor {
            Some(factor) => GaussianProcess::restore_with_factor(
                &config,
                x,
                y,
                prior,
                hyper,
                self.jitter,
                factor,
            ),
            None => Ok((
                GaussianProcess::restore(&config, x, y, prior, hyper, self.jitter)?,
                false,
            )),
        }
    }
}

impl TraitRewardMaps {
    /// The maps' head (see [`MapsHead`]).
    pub fn head(&self) -> MapsHead {
        let gp = &self.config.gp;
        MapsHead {
            tasks: self.gps.iter().map(|g| GpHead::of(g, gp)).collect(),
            fitted_at: self.fitted_at.clone(),
            priors: self
                .priors
                .iter()
                .filter_map(|p| match p {
                    PriorMean::Gp(g) => Some(GpHead::of(g, gp)),
                    _ => None,
                })
                .collect(),
        }
    }

    /// The maps rebuilt, without any fit, from their head, `data[m] = (inputs, rewards)` of
    /// the online observations in the order they arrived, and `demos[m]` the demonstrations'
    /// (inputs, rewards) each prior was built from (empty without demonstrations): equal bit for
    /// bit to the maps the head was taken from when the data are theirs. `prior_points` is the
    /// cap the priors were subsampled with (see [`TraitRewardMaps::fit_prior`]).
    pub fn restore(
        config: MapConfig,
        dim: usize,
        head: &MapsHead,
        data: &[(DMatrix<f64>, Vec<f64>)],
        demos: &[(DMatrix<f64>, Vec<f64>)],
        prior_points: usize,
    ) -> Result<Self, GpError> {
        Ok(Self::restore_with_factors(config, dim, head, data, demos, prior_points, Vec::new())?.0)
    }

    /// The factors of the maps' models ([`GaussianProcess::factor`]): the priors' first, then
    /// the tasks', in order. Derived state, for [`Self::restore_with_factors`] only.
    pub fn factors(&self) -> Vec<&[f64]> {
        let priors = self.priors.iter().filter_map(|p| match p {
            PriorMean::Gp(g) => Some(g.factor()),
            _ => None,
        });
        priors.chain(self.gps.iter().map(|g| g.factor())).collect()
    }

    /// [`Self::restore`] with the factors the maps had ([`Self::factors`]), each taken when it
    /// checks out against its model (see [`GaussianProcess::restore_with_factor`]), so that
    /// restoring costs O(n^2) instead of O(n^3); factors of another shape are ignored. Also
    /// returns how many factors were taken.
    pub fn restore_with_factors(
        config: MapConfig,
        dim: usize,
        head: &MapsHead,
        data: &[(DMatrix<f64>, Vec<f64>)],
        demos: &[(DMatrix<f64>, Vec<f64>)],
        prior_points: usize,
        factors: Vec<Vec<f64>>,
    ) -> Result<(Self, usize), GpError> {
        let tasks = data.len();
        let mut factors = if factors.len() == head.priors.len() + tasks {
            factors.into_iter().map(Some).collect()
        } else {
            vec![None; head.priors.len() + tasks]
        }
        .into_iter();
        let mut taken = 0;
        if head.tasks.len() != tasks
            || head.fitted_at.len() != tasks
            || !(head.priors.is_empty() || head.priors.len() == tasks)
            || demos.len() != head.priors.len()
        {
            return Err(GpError::DimensionMismatch {
                what: "engine head (tasks of the maps)",
                expected: tasks,
                found: head.tasks.len(),
            });
        }
        let mut priors = Vec::with_capacity(head.priors.len());
        for (p, (x, y)) in head.priors.iter().zip(demos) {
            crate::cancel::check()?;
            let (x, y) = subsample(FitSample::Strided, x, y, prior_points);
            let (gp, took) = p.restore(
                &config.gp,
                &x,
                &y,
                PriorMean::Zero,
                factors.next().flatten(),
            )?;
            taken += usize::from(took);
            priors.push(PriorMean::Gp(Box::new(gp)));
        }
        let (x0, y0) = Self::initial_data(&config, dim);
        let mut gps = Vec::with_capacity(tasks);
        for (m, (x, y)) in data.iter().enumerate() {
            crate::cancel::check()?;
            let x_all = stack(&x0, x);
            let y_all: Vec<f64> = y0.iter().chain(y).copied().collect();
            let prior = priors.get(m).cloned().unwrap_or(PriorMean::Zero);
            let (gp, took) = head.tasks[m].restore(
                &config.gp,
                &x_all,
                &y_all,
                prior,
                factors.next().flatten(),
            )?;
            taken += usize::from(took);
            gps.push(gp);
        }
        let maps = TraitRewardMaps {
            config,
            dim,
            gps,
            fitted_at: head.fitted_at.clone(),
            priors,
            kept: Arc::default(),
        };
        Ok((maps, taken))
    }
}

/// `cap` indices of `0..n` in an even stride that always includes the last (newest) one; all
/// of `0..n` when `n <= cap`. Deterministic.
pub fn strided(n: usize, cap: usize) -> Vec<usize> {
    let cap = cap.max(2);
    if n <= cap {
        return (0..n).collect();
    }
    (0..cap)
        .map(|k| n - 1 - ((cap - 1 - k) * (n - 1)) / (cap - 1))
        .collect()
}

/// Index 0 and the `cap - 1` other indices below `n` with the smallest keys, in order; the
/// key of index `i` is the `i`-th draw of a fixed ChaCha8 stream, so the picks for `n + 1`
/// are those for `n` with at most one index swapped (the new one, if its key is small enough).
pub fn nested(n: usize, cap: usize) -> Vec<usize> {
    use rand::RngExt;
    let cap = cap.max(2);
    if n <= cap {
        return (0..n).collect();
    }
    let mut keys = rand_chacha::ChaCha8Rng::seed_from_u64(NESTED_SAMPLE_SEED);
    let mut keyed: Vec<(u64, usize)> = (0..n).map(|i| (keys.random::<u64>(), i)).skip(1).collect();
    keyed.select_nth_unstable(cap - 2);
    let mut picks: Vec<usize> = std::iter::once(0)
        .chain(keyed[..cap - 1].iter().map(|&(_, i)| i))
        .collect();
    picks.sort_unstable();
    picks
}

/// The seed of [`nested`]'s keys (any fixed value; changing it changes every nested fit).
const NESTED_SAMPLE_SEED: u64 = 0x6e65_7374_6564;

/// The rows of `(x, y)` that `sample` picks (all of them when there are at most `cap`).
fn subsample(
    sample: FitSample,
    x: &DMatrix<f64>,
    y: &[f64],
    cap: usize,
) -> (DMatrix<f64>, Vec<f64>) {
    let picks = sample.picks(y.len(), cap);
    if picks.len() == y.len() {
        return (x.clone(), y.to_vec());
    }
    let xs = DMatrix::from_fn(picks.len(), x.ncols(), |i, j| x[(picks[i], j)]);
    let ys = picks.iter().map(|&i| y[i]).collect();
    (xs, ys)
}

/// Fits hyper-parameters on at most `schedule.max_fit_points` of the data (picked by
/// `schedule.sample`), then conditions on all of it with them.
fn fit_subsampled<R: Rng>(
    config: &GpConfig,
    schedule: &RefitSchedule,
    x: &DMatrix<f64>,
    y: &[f64],
    prior: PriorMean,
    warm: Option<&Hyperparameters>,
    rng: &mut R,
) -> Result<GaussianProcess, GpError> {
    let max_fit_points = schedule.max_fit_points;
    if y.len() <= max_fit_points.max(2) {
        return GaussianProcess::fit(config, x, y, prior, warm, rng);
    }
    let (xs, ys) = subsample(schedule.sample, x, y, max_fit_points);
    let sub = GaussianProcess::fit(config, &xs, &ys, prior.clone(), warm, rng)?;
    GaussianProcess::with_hyperparameters(config, x, y, prior, sub.hyperparameters().clone())
}

/// Whether a failed hyper-parameter fit may be replaced by the previous (or initial)
/// hyper-parameters: numerical failures may, cancellation and invalid input may not.
fn refit_can_fall_back(e: &GpError) -> bool {
    matches!(
        e,
        GpError::Optimization(_) | GpError::NotPositiveDefinite { .. } | GpError::NonFinite { .. }
    )
}

fn stack(a: &DMatrix<f64>, b: &DMatrix<f64>) -> DMatrix<f64> {
    let cols = a.ncols().max(b.ncols());
    DMatrix::from_fn(a.nrows() + b.nrows(), cols, |i, j| {
        if i < a.nrows() {
            a[(i, j)]
        } else {
            b[(i - a.nrows(), j)]
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Maps over one trait fed a steep step (a threshold 0.02 wide at 0.5), noise-free.
    fn step_maps(misfit_refit: Option<MisfitRefit>) -> TraitRewardMaps {
        let config = MapConfig {
            gp: GpConfig {
                length_scale_bounds: Bounds::new(0.1, 10.0),
                ..GpConfig::default()
            },
            misfit_refit,
            ..MapConfig::default()
        };
        let mut maps = TraitRewardMaps::new(config, 1, 1).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        for i in 0..40 {
            let x = f64::from(i) / 39.0;
            let y = 1.0 / (1.0 + (-(x - 0.5) / 0.01).exp());
            maps.add(&DMatrix::from_element(1, 1, x), &[y], &mut rng)
                .unwrap();
        }
        maps
    }

    /// The nested sample: `cap` distinct indices in order, the first included; each new
    /// observation swaps at most one; and ten observations on it keeps nearly all the points the
    /// stride changes (the reason it exists).
    #[test]
    fn a_nested_sample_changes_by_at_most_one_point_per_observation() {
        use std::collections::BTreeSet;
        assert_eq!(nested(5, 8), vec![0, 1, 2, 3, 4]);
        let two = nested(3, 1);
        assert!(
            two.len() == 2 && two[0] == 0,
            "a cap below two is two: {two:?}"
        );
        let mut previous: Option<BTreeSet<usize>> = None;
        for n in 150..=420 {
            let picks = FitSample::Nested.picks(n, 150);
            assert_eq!(picks.len(), 150.min(n));
            assert_eq!(picks[0], 0);
            assert!(picks.windows(2).all(|w| w[0] < w[1]) && picks[149] < n);
            assert_eq!(picks, nested(n, 150), "deterministic");
            let set: BTreeSet<usize> = picks.into_iter().collect();
            if let Some(previous) = &previous {
                assert!(previous.difference(&set).count() <= 1, "{n}");
            }
            previous = Some(set);
        }
        let shared = |sample: FitSample| -> usize {
            let a: BTreeSet<usize> = sample.picks(390, 150).into_iter().collect();
            let b: BTreeSet<usize> = sample.picks(400, 150).into_iter().collect();
            a.intersection(&b).count()
        };
        assert!(shared(FitSample::Nested) >= 140);
        assert!(shared(FitSample::Strided) < 60);
        // The keys are spread: the picks of 400 are not bunched at either end.
        let picks = nested(400, 150);
        let early = picks.iter().filter(|&&i| i < 200).count();
        assert!((55..=95).contains(&early), "{early}");
    }

    /// A refit of more than `max_fit_points` fits on exactly the picks of its sample, then
    /// conditions on every observation.
    #[test]
    fn a_refit_fits_on_its_samples_picks() {
        let n = 60;
        let x = DMatrix::from_fn(n, 2, |i, j| ((i * 7 + j * 3) % 13) as f64 / 13.0);
        let y: Vec<f64> = (0..n)
            .map(|i| (3.0 * x[(i, 0)]).sin() + x[(i, 1)] * x[(i, 1)])
            .collect();
        let config = GpConfig::default();
        let fitted = |sample: FitSample| {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
            let schedule = RefitSchedule {
                max_fit_points: 20,
                sample,
                ..RefitSchedule::default()
            };
            fit_subsampled(&config, &schedule, &x, &y, PriorMean::Zero, None, &mut rng).unwrap()
        };
        for sample in [FitSample::Strided, FitSample::Nested] {
            let gp = fitted(sample);
            assert_eq!(gp.n_observations(), n);
            let (xs, ys) = subsample(sample, &x, &y, 20);
            assert_eq!(ys.len(), 20);
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
            let alone = GaussianProcess::fit(&config, &xs, &ys, PriorMean::Zero, None, &mut rng);
            assert_eq!(gp.hyperparameters(), alone.unwrap().hyperparameters());
        }
        assert_ne!(
            fitted(FitSample::Strided).hyperparameters(),
            fitted(FitSample::Nested).hyperparameters()
        );
    }

    /// Options written before `refit.sample` existed read as the stride, and the stride is
    /// not written, so their stored form is unchanged.
    #[test]
    fn a_missing_fit_sample_is_the_stride() {
        let old: RefitSchedule = serde_json::from_str(
            r#"{"dense_until": 30, "every": 10, "max_fit_points": 150, "warm_start": true}"#,
        )
        .unwrap();
        assert_eq!(old, RefitSchedule::default());
        assert_eq!(old.sample, FitSample::Strided);
        assert!(!serde_json::to_string(&old).unwrap().contains("sample"));
        let nested = RefitSchedule {
            sample: FitSample::Nested,
            ..RefitSchedule::default()
        };
        let text = serde_json::to_string(&nested).unwrap();
        assert!(text.contains(r#""sample":"nested""#), "{text}");
        assert_eq!(
            serde_json::from_str::<RefitSchedule>(&text).unwrap(),
            nested
        );
    }

    #[test]
    fn a_fit_that_calls_structure_noise_is_refit_with_the_lower_floor() {
        let floored = step_maps(None);
        let h = floored.gp(0).hyperparameters();
        assert!(
            h.length_scales[0] <= 0.1 + 1e-9 && h.noise_variance > 0.01,
            "{h:?}"
        );
        let misfit = MisfitRefit {
            noise_variance: 0.01,
            length_scale_floor: 0.01,
        };
        let refit = step_maps(Some(misfit));
        let r = refit.gp(0).hyperparameters();
        assert!(r.length_scales[0] < 0.1, "{r:?}");
        assert!(r.noise_variance < h.noise_variance, "{r:?} vs {h:?}");
        // The model keeps the map's own configuration (a restore builds it from that).
        assert_eq!(refit.gp(0).config(), &refit.config().gp);
        // Where the floored model blurs the step, the refit one follows it.
        let near = DMatrix::from_row_slice(2, 1, &[0.45, 0.55]);
        let (mu, _) = refit.predict(0, &near).unwrap();
        let (blur, _) = floored.predict(0, &near).unwrap();
        assert!(mu[1] - mu[0] > blur[1] - blur[0], "{mu:?} vs {blur:?}");
    }
}

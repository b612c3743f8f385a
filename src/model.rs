//! Trait-reward maps: one Gaussian process per task over normalised trait space.
//!
//! Inputs are task-trait aggregates divided by the current team's totals (active traits only),
//! outputs the observed task rewards. The maps own the refit schedule: hyper-parameters are
//! re-optimised by maximum marginal likelihood on a schedule ([`RefitSchedule`]) and, between
//! refits, new observations are appended to the Cholesky factor (`O(n^2)`), which gives exactly
//! the posterior a from-scratch build with the same hyper-parameters would give. Everything here
//! is deterministic for a given RNG stream. The maps know nothing of strategies or robots.

use nalgebra::DMatrix;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::gp::{GaussianProcess, GpConfig, GpError, Hyperparameters, KernelKind, PriorMean};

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
}

impl Default for RefitSchedule {
    fn default() -> Self {
        RefitSchedule {
            dense_until: 30,
            every: 10,
            max_fit_points: 150,
            warm_start: true,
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
}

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
                maps.fit(m, &x_all, &y_all, None, rng)?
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
            let x: Vec<f64> = inputs.row(m).iter().copied().collect();
            self.gps[m].push(&x, reward)?;
            let n = self.gps[m].n_observations();
            let schedule = &self.config.refit;
            if n <= schedule.dense_until || n - self.fitted_at[m] >= schedule.every.max(1) {
                let (x_all, y_all) = (self.gps[m].x_train(), self.gps[m].y_train().to_vec());
                let warm = schedule
                    .warm_start
                    .then(|| self.gps[m].hyperparameters().clone());
                self.gps[m] = self.fit(m, &x_all, &y_all, warm.as_ref(), rng)?;
                self.fitted_at[m] = n;
            }
        }
        Ok(())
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
        let n = y.len();
        let cap = self.config.refit.max_fit_points.max(2);
        if n <= cap {
            return GaussianProcess::fit(&self.config.gp, x, y, self.prior(m), warm, rng);
        }
        // An even stride through the data that always includes the newest observation.
        let picks: Vec<usize> = (0..cap)
            .map(|k| n - 1 - ((cap - 1 - k) * (n - 1)) / (cap - 1))
            .collect();
        let xs = DMatrix::from_fn(cap, x.ncols(), |i, j| x[(picks[i], j)]);
        let ys: Vec<f64> = picks.iter().map(|&i| y[i]).collect();
        let sub = GaussianProcess::fit(&self.config.gp, &xs, &ys, self.prior(m), warm, rng)?;
        GaussianProcess::with_hyperparameters(
            &self.config.gp,
            x,
            y,
            self.prior(m),
            sub.hyperparameters().clone(),
        )
    }

    /// Posterior mean and standard deviation of task `m` at the rows of `points`.
    pub fn predict(
        &self,
        m: usize,
        points: &DMatrix<f64>,
    ) -> Result<(Vec<f64>, Vec<f64>), GpError> {
        self.gps[m].predict(points, self.config.include_noise_in_std)
    }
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

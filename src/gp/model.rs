//! The fitted Gaussian process: data, hyper-parameters, factor, posterior.
//!
//! Owns [`GaussianProcess`] and [`PriorMean`]. With residuals `r_i = y_i - m(x_i)` (`m` the
//! prior mean), normalised as scikit-learn's `normalize_y=True` does (`z = (r - mean(r)) /
//! std(r)`, population std, a std below `10 eps` replaced by 1), `K = L L^T` the training
//! matrix (plus `alpha` and any jitter on the diagonal) and `w = K^-1 z`, the posterior at `x*`
//! is `mean = m(x*) + std(r) * k*^T w + mean(r)` and
//! `var = std(r)^2 * max(0, k** - |L^-1 k*|^2)` with `k** = c` (latent) or `c + s2` (with
//! noise, as scikit-learn's `predict(return_std=True)`). Hyper-parameters are fitted by
//! multi-start L-BFGS-B on the log marginal likelihood; `push` appends one observation in
//! O(n^2) without refitting and is bit-identical to a rebuild from scratch with the same
//! hyper-parameters; with [`GpConfig::merge_repeats`], predictions condition on the distinct
//! inputs only (an input seen `k` times: its mean target, the noise over `k`), the same
//! posterior in fewer rows; serialisation stores only data, hyper-parameters, jitter and
//! prior, and deserialisation rebuilds the rest bit for bit. This file must never panic on
//! caller input, never serialise derived state (the factor, weights, normalisation, the merged
//! set) and never let equal models take different arithmetic paths for the same query (the
//! bit-identity guarantees depend on it: the path is chosen from the query's size and the
//! data's sizes and repeats only).

use nalgebra::DMatrix;
use rand::RngExt;
use serde::{Deserialize, Serialize};

use super::cholesky::{PackedCholesky, dot, jitter_levels, row_start};
use super::kernel::Kernel;
use super::likelihood::{LmlData, LmlWorkspace, log_marginal_likelihood};
use super::optimize::{Minimum, OptimizeError, minimize_in_box};
use super::{Centre, GpConfig, GpError, Hyperparameters};
use crate::cancel::{self, Cancelled};

/// `ln(2 pi)`.
const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// Number of test points handled per cross-kernel block on the per-point-exact path.
const PREDICT_BLOCK: usize = 64;

/// Batches at least this large use the GEMM-blocked triangular solve ...
const GEMM_MIN_POINTS: usize = 32;

/// ... when the model has at least this many observations.
const GEMM_MIN_TRAIN: usize = 64;

/// Points per chunk of a large GEMM-path batch (chunks run in parallel).
const GEMM_CHUNK: usize = 256;

/// Prior mean `m(x)` of the GP; the GP itself models the residuals `y - m(x)`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum PriorMean {
    /// `m(x) = 0` (scikit-learn's behaviour).
    Zero,
    /// `m(x) = value`.
    Constant(f64),
    /// `m(x)` = posterior mean of another fitted GP (warm start from demonstrations).
    Gp(Box<GaussianProcess>),
}

impl PriorMean {
    fn validate(&self, dim: usize) -> Result<(), GpError> {
        match self {
            PriorMean::Zero => Ok(()),
            PriorMean::Constant(v) if v.is_finite() => Ok(()),
            PriorMean::Constant(_) => Err(GpError::NonFinite {
                what: "constant prior mean",
                index: 0,
            }),
            PriorMean::Gp(gp) if gp.dim == dim => Ok(()),
            PriorMean::Gp(gp) => Err(GpError::DimensionMismatch {
                what: "prior-mean GP input dimension",
                expected: dim,
                found: gp.dim,
            }),
        }
    }

    /// `m` at `count` row-major points of dimension `dim` (already validated).
    pub(super) fn values(&self, points: &[f64], count: usize) -> Result<Vec<f64>, Cancelled> {
        match self {
            PriorMean::Zero => Ok(vec![0.0; count]),
            PriorMean::Constant(v) => Ok(vec![*v; count]),
            PriorMean::Gp(gp) => Ok(gp.posterior(points, count, None)?.0),
        }
    }
}

/// How the factorisation chooses its diagonal jitter.
#[derive(Debug, Clone)]
enum Jitter {
    /// This jitter, with the factor already computed (see [`GaussianProcess::restore_with_factor`]).
    Factored(f64, PackedCholesky),
    /// Try none first, then growing levels up to the configured cap.
    Search,
    /// Use exactly this value (restoring a persisted model).
    Exactly(f64),
}

/// Gaussian-process regressor with kernel `c * RBF(l) + White(s2)` (or Matérn 5/2 in place of
/// the RBF, see [`super::Smoothness`]), scikit-learn semantics.
///
/// Build with [`Self::fit`] (optimise hyper-parameters), [`Self::with_hyperparameters`] (fixed)
/// or [`Self::restore`] (fixed, with a recorded jitter). Zero observations are allowed for the
/// fixed-hyper-parameter constructors: the model then returns the prior.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(try_from = "Snapshot")]
pub struct GaussianProcess {
    config: GpConfig,
    dim: usize,
    /// `n x dim` inputs, row-major.
    x: Vec<f64>,
    /// Raw targets.
    y: Vec<f64>,
    prior: PriorMean,
    hyper: Hyperparameters,
    jitter: f64,
    // Derived state (never serialised).
    kernel: Kernel,
    prior_at_x: Vec<f64>,
    chol: PackedCholesky,
    y_mean: f64,
    y_std: f64,
    /// `K^-1 z`.
    weights: Vec<f64>,
    lml: f64,
    /// The training set with repeated inputs merged, when [`GpConfig::merge_repeats`] is on
    /// and merging pays (see [`Merged`]); predictions condition on it instead of `x`.
    merged: Option<Merged>,
}

/// The training set with repeated inputs merged: each distinct input once (in the order of
/// its first observation), with the mean of its normalised targets and the white noise (plus
/// `alpha` and jitter) divided by its count `k`. With `G` the `n x d` map from observations to
/// distinct inputs and `C = G^T G`, `G^T (G K G^T + s I)^-1 = (K + s C^-1)^-1 C^-1 G^T`, so the
/// posterior mean and variance at any point are exactly those of the full training set, at
/// `O(d^2)` per point instead of `O(n^2)`. Derived from the data, the hyper-parameters and the
/// jitter alone (never serialised): equal models merge equally.
#[derive(Debug, Clone, PartialEq)]
struct Merged {
    /// `d x dim` distinct inputs, row-major.
    x: Vec<f64>,
    chol: PackedCholesky,
    /// `(K + s C^-1)^-1 zbar`.
    weights: Vec<f64>,
}

/// What a posterior conditions on: the full training set or its merged form.
struct Conditioning<'a> {
    x: &'a [f64],
    chol: &'a PackedCholesky,
    weights: &'a [f64],
}

impl Conditioning<'_> {
    fn n(&self) -> usize {
        self.weights.len()
    }
}

/// Merging is used when at least this fraction of the observations repeat an earlier input
/// (`d <= (1 - MERGE_MIN_REPEATS) n`): below it the `O(d^3)` merged factor, rebuilt at every
/// change of the data, would cost more than the smaller solves save.
const MERGE_MIN_REPEATS: f64 = 0.25;

/// Serialised form: data, hyper-parameters, jitter and prior, nothing derived.
#[derive(Serialize)]
struct SnapshotRef<'a> {
    config: &'a GpConfig,
    dim: usize,
    x: Vec<&'a [f64]>,
    y: &'a [f64],
    prior: &'a PriorMean,
    hyperparameters: &'a Hyperparameters,
    jitter: f64,
}

#[derive(Deserialize)]
struct Snapshot {
    config: GpConfig,
    dim: usize,
    x: Vec<Vec<f64>>,
    y: Vec<f64>,
    prior: PriorMean,
    hyperparameters: Hyperparameters,
    jitter: f64,
}

impl Serialize for GaussianProcess {
    fn serialize<S: serde::Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        SnapshotRef {
            config: &self.config,
            dim: self.dim,
            x: (0..self.n_observations())
                .map(|i| self.point_unchecked(i))
                .collect(),
            y: &self.y,
            prior: &self.prior,
            hyperparameters: &self.hyper,
            jitter: self.jitter,
        }
        .serialize(serializer)
    }
}

impl TryFrom<Snapshot> for GaussianProcess {
    type Error = GpError;

    fn try_from(s: Snapshot) -> Result<Self, GpError> {
        let mut flat = Vec::with_capacity(s.x.len() * s.dim);
        for (i, row) in s.x.iter().enumerate() {
            if row.len() != s.dim {
                return Err(GpError::DimensionMismatch {
                    what: "serialised input row",
                    expected: s.dim,
                    found: row.len(),
                });
            }
            check_finite(row, "serialised inputs", i * s.dim)?;
            flat.extend_from_slice(row);
        }
        Self::build(
            s.config,
            s.dim,
            flat,
            s.y,
            s.prior,
            s.hyperparameters,
            Jitter::Exactly(s.jitter),
        )
    }
}

pub(super) fn check_finite(
    values: &[f64],
    what: &'static str,
    offset: usize,
) -> Result<(), GpError> {
    match values.iter().position(|v| !v.is_finite()) {
        Some(index) => Err(GpError::NonFinite {
            what,
            index: offset + index,
        }),
        None => Ok(()),
    }
}

/// Row-major copy of a (rows = points) matrix, checked finite.
pub(super) fn flatten(points: &DMatrix<f64>, what: &'static str) -> Result<Vec<f64>, GpError> {
    let (n, d) = points.shape();
    let mut flat = Vec::with_capacity(n * d);
    for i in 0..n {
        for k in 0..d {
            flat.push(points[(i, k)]);
        }
    }
    check_finite(&flat, what, 0)?;
    Ok(flat)
}

/// Append row `i` of the training matrix for input `point` against the first `i` inputs
/// of `x`: `k(point, x_j)` for `j < i`, then the diagonal. The one and only place training
/// rows are formed (full builds and `push` alike).
fn gram_row(
    kernel: &Kernel,
    x: &[f64],
    dim: usize,
    i: usize,
    point: &[f64],
    diagonal: f64,
    out: &mut Vec<f64>,
) {
    for j in 0..i {
        out.push(kernel.signal(point, &x[j * dim..(j + 1) * dim]));
    }
    out.push(diagonal);
}

/// Factorise the training matrix of `x` with a fixed jitter.
fn factor_with(
    kernel: &Kernel,
    x: &[f64],
    dim: usize,
    n: usize,
    alpha: f64,
    jitter: f64,
) -> Option<PackedCholesky> {
    let diagonal = kernel.diagonal(alpha, jitter);
    let mut packed = Vec::with_capacity(row_start(n));
    for i in 0..n {
        gram_row(
            kernel,
            x,
            dim,
            i,
            &x[i * dim..(i + 1) * dim],
            diagonal,
            &mut packed,
        );
    }
    PackedCholesky::factor(packed, n).ok()
}

/// Try each jitter in turn; the first success wins.
fn factor_first_success(
    kernel: &Kernel,
    x: &[f64],
    dim: usize,
    n: usize,
    alpha: f64,
    levels: impl IntoIterator<Item = f64>,
) -> Result<(PackedCholesky, f64), GpError> {
    let mut tried = 0.0f64;
    for jitter in levels {
        tried = tried.max(jitter);
        if let Some(chol) = factor_with(kernel, x, dim, n, alpha, jitter) {
            return Ok((chol, jitter));
        }
        // A cancelled factorisation fails too: say so rather than trying more jitter.
        cancel::check()?;
    }
    Err(GpError::NotPositiveDefinite {
        n,
        max_jitter: tried,
    })
}

/// Targets whose mean or spread overflows cannot be modelled (far outside any reward range the
/// service accepts, e.g. `1e308` and `-1e308` together).
fn check_normalisation(mean: f64, std: f64) -> Result<(), GpError> {
    if mean.is_finite() && std.is_finite() {
        Ok(())
    } else {
        Err(GpError::NonFinite {
            what: "target mean or spread (the targets are too large)",
            index: 0,
        })
    }
}

/// `(r - mean) / std` per residual.
fn normalised(residuals: &[f64], mean: f64, std: f64) -> Vec<f64> {
    residuals.iter().map(|r| (r - mean) / std).collect()
}

/// `(mean, std)` used to normalise residuals (scikit-learn `normalize_y` semantics).
fn normalisation(residuals: &[f64], config: &GpConfig) -> (f64, f64) {
    if !config.normalize_y || residuals.is_empty() {
        return (0.0, 1.0);
    }
    let n = residuals.len() as f64;
    let mean = residuals.iter().sum::<f64>() / n;
    let var = residuals
        .iter()
        .map(|r| (r - mean) * (r - mean))
        .sum::<f64>()
        / n;
    let std = var.sqrt();
    let centre = match config.centre {
        Centre::Mean => mean,
        Centre::Min => residuals.iter().copied().fold(f64::INFINITY, f64::min),
    };
    // scikit-learn's `_handle_zeros_in_scale`.
    if std < 10.0 * f64::EPSILON {
        (centre, 1.0)
    } else {
        (centre, std)
    }
}

impl GaussianProcess {
    /// Fit hyper-parameters by maximising the LML (multi-start L-BFGS-B), then build the model.
    ///
    /// The first start is `warm_start` (e.g. the previous fit) or the config's initial values,
    /// clamped into the bounds; `config.restarts` further starts are drawn log-uniformly inside
    /// the bounds from `rng`. The start with the highest final LML wins (ties: the earlier).
    /// `x` has one row per observation; `y` one target per row. At least one observation is
    /// required ([`GpError::EmptyData`] otherwise).
    pub fn fit<R: rand::Rng + ?Sized>(
        config: &GpConfig,
        x: &DMatrix<f64>,
        y: &[f64],
        prior: PriorMean,
        warm_start: Option<&Hyperparameters>,
        rng: &mut R,
    ) -> Result<Self, GpError> {
        config.validate()?;
        let dim = x.ncols();
        let flat = flatten(x, "inputs")?;
        Self::check_targets(x.nrows(), y)?;
        if y.is_empty() {
            return Err(GpError::EmptyData {
                what: "hyper-parameter fit",
            });
        }
        prior.validate(dim)?;
        let first = match warm_start {
            Some(h) => {
                h.validate(config.kernel, dim)?;
                h.clamped(config)
            }
            None => config.initial_hyperparameters(dim).clamped(config),
        };

        let n = y.len();
        let prior_at_x = prior.values(&flat, n)?;
        let residuals: Vec<f64> = y.iter().zip(&prior_at_x).map(|(v, m)| v - m).collect();
        let (mean, std) = normalisation(&residuals, config);
        check_normalisation(mean, std)?;
        let z: Vec<f64> = residuals.iter().map(|r| (r - mean) / std).collect();
        let data = LmlData {
            x: &flat,
            y: &z,
            dim,
            kind: config.kernel,
            smoothness: config.smoothness,
            alpha: config.alpha,
        };

        let (lower, upper) = config.theta_bounds(dim);
        let mut starts = vec![first.to_theta()];
        for _ in 0..config.restarts {
            starts.push(
                lower
                    .iter()
                    .zip(&upper)
                    .map(|(&lo, &hi)| lo + rng.random::<f64>() * (hi - lo))
                    .collect(),
            );
        }

        let mut ws = LmlWorkspace::new();
        let mut best: Option<Minimum> = None;
        let mut last_error = None;
        for start in &starts {
            cancel::check()?;
            let objective = |theta: &[f64], grad: Option<&mut [f64]>| match grad {
                Some(g) => {
                    let lml = log_marginal_likelihood(&data, theta, &mut ws, Some(&mut *g));
                    for gi in g.iter_mut() {
                        *gi = -*gi;
                    }
                    -lml
                }
                None => -log_marginal_likelihood(&data, theta, &mut ws, None),
            };

            match minimize_in_box(objective, start, &lower, &upper, &config.optimizer) {
                Ok(m) if m.value.is_finite() => {
                    if best.as_ref().is_none_or(|b| m.value < b.value) {
                        best = Some(m);
                    }
                }
                Ok(_) => last_error = Some("non-finite log marginal likelihood".to_string()),
                Err(OptimizeError::Cancelled(c)) => return Err(c.into()),
                Err(OptimizeError::Failed(e)) => last_error = Some(e),
            }
        }
        let Some(best) = best else {
            return Err(GpError::Optimization(last_error.unwrap_or_default()));
        };
        let hyper = Hyperparameters::from_theta(&best.theta);
        Self::build_with_prior_values(
            config.clone(),
            dim,
            flat,
            y.to_vec(),
            prior,
            prior_at_x,
            hyper,
            Jitter::Search,
        )
    }

    /// Build with fixed hyper-parameters (no optimisation). Zero observations are allowed.
    /// The jitter starts at zero and grows only if the factorisation fails.
    pub fn with_hyperparameters(
        config: &GpConfig,
        x: &DMatrix<f64>,
        y: &[f64],
        prior: PriorMean,
        hyper: Hyperparameters,
    ) -> Result<Self, GpError> {
        Self::checked_build(config, x, y, prior, hyper, |_, _| Jitter::Search)
    }

    /// Rebuild a persisted model from its data, hyper-parameters and the recorded `jitter`
    /// ([`Self::jitter`]); predictions equal the original's bit for bit.
    pub fn restore(
        config: &GpConfig,
        x: &DMatrix<f64>,
        y: &[f64],
        prior: PriorMean,
        hyper: Hyperparameters,
        jitter: f64,
    ) -> Result<Self, GpError> {
        Self::checked_build(config, x, y, prior, hyper, |_, _| Jitter::Exactly(jitter))
    }

    /// [`Self::restore`] reusing `factor`, the packed factor ([`Self::factor`]) of a model equal
    /// to the one restored: skips the O(n^3) factorisation and gives the same model bit for
    /// bit. The factor is taken only if it passes the O(n^2) checks against this model's
    /// training matrix (every diagonal entry and three rows recomputed with the factorisation's
    /// own operations); otherwise the model is factorised as `restore` does. The flag says
    /// whether `factor` was taken.
    #[allow(clippy::too_many_arguments)]
    pub fn restore_with_factor(
        config: &GpConfig,
        x: &DMatrix<f64>,
        y: &[f64],
        prior: PriorMean,
        hyper: Hyperparameters,
        jitter: f64,
        factor: Vec<f64>,
    ) -> Result<(Self, bool), GpError> {
        let mut used = false;
        let gp = Self::checked_build(config, x, y, prior, hyper, |flat, hyper| {
            let (dim, n) = (x.ncols(), x.nrows());
            if hyper.validate(config.kernel, dim).is_err() || !(jitter.is_finite() && jitter >= 0.0)
            {
                return Jitter::Exactly(jitter);
            }
            let kernel = Kernel::new(hyper, dim, config.smoothness);
            let diagonal = kernel.diagonal(config.alpha, jitter);
            let a_row = |i: usize| {
                let mut row = Vec::with_capacity(i + 1);
                gram_row(
                    &kernel,
                    flat,
                    dim,
                    i,
                    &flat[i * dim..(i + 1) * dim],
                    diagonal,
                    &mut row,
                );
                row
            };
            let check = [n.saturating_sub(1), n / 2, n / 4];
            match PackedCholesky::adopt(factor, n, &check, |_| diagonal, a_row) {
                Some(chol) => {
                    used = true;
                    Jitter::Factored(jitter, chol)
                }
                None => Jitter::Exactly(jitter),
            }
        })?;
        Ok((gp, used))
    }

    /// The packed lower factor of the training matrix (row `i` holds `L_i0..L_ii`): derived
    /// state, for [`Self::restore_with_factor`] only.
    pub fn factor(&self) -> &[f64] {
        self.chol.packed()
    }

    /// Validates the inputs, then builds the model with the jitter rule `jitter` gives for the
    /// flattened inputs and the hyper-parameters.
    fn checked_build(
        config: &GpConfig,
        x: &DMatrix<f64>,
        y: &[f64],
        prior: PriorMean,
        hyper: Hyperparameters,
        jitter: impl FnOnce(&[f64], &Hyperparameters) -> Jitter,
    ) -> Result<Self, GpError> {
        config.validate()?;
        let flat = flatten(x, "inputs")?;
        Self::check_targets(x.nrows(), y)?;
        let jitter = jitter(&flat, &hyper);
        Self::build(
            config.clone(),
            x.ncols(),
            flat,
            y.to_vec(),
            prior,
            hyper,
            jitter,
        )
    }

    fn check_targets(rows: usize, y: &[f64]) -> Result<(), GpError> {
        if rows != y.len() {
            return Err(GpError::DimensionMismatch {
                what: "targets (one per input row)",
                expected: rows,
                found: y.len(),
            });
        }
        check_finite(y, "targets", 0)
    }

    fn build(
        config: GpConfig,
        dim: usize,
        x: Vec<f64>,
        y: Vec<f64>,
        prior: PriorMean,
        hyper: Hyperparameters,
        jitter: Jitter,
    ) -> Result<Self, GpError> {
        config.validate()?;
        prior.validate(dim)?;
        if y.len() * dim != x.len() {
            return Err(GpError::DimensionMismatch {
                what: "inputs (rows x dimension)",
                expected: y.len() * dim,
                found: x.len(),
            });
        }
        check_finite(&y, "targets", 0)?;
        let prior_at_x = prior.values(&x, y.len())?;
        Self::build_with_prior_values(config, dim, x, y, prior, prior_at_x, hyper, jitter)
    }

    #[allow(clippy::too_many_arguments)]
    fn build_with_prior_values(
        config: GpConfig,
        dim: usize,
        x: Vec<f64>,
        y: Vec<f64>,
        prior: PriorMean,
        prior_at_x: Vec<f64>,
        hyper: Hyperparameters,
        jitter: Jitter,
    ) -> Result<Self, GpError> {
        hyper.validate(config.kernel, dim)?;
        let n = y.len();
        let kernel = Kernel::new(&hyper, dim, config.smoothness);
        let (chol, jitter) = match jitter {
            Jitter::Factored(j, chol) => (chol, j),
            Jitter::Exactly(j) => {
                if !(j.is_finite() && j >= 0.0) {
                    return Err(GpError::InvalidHyperparameters(format!(
                        "jitter must be finite and >= 0, got {j}"
                    )));
                }
                factor_first_success(&kernel, &x, dim, n, config.alpha, [j])?
            }
            Jitter::Search => {
                let levels = std::iter::once(0.0).chain(jitter_levels(0.0, config.max_jitter));
                factor_first_success(&kernel, &x, dim, n, config.alpha, levels)?
            }
        };
        let mut gp = Self {
            config,
            dim,
            x,
            y,
            prior,
            hyper,
            jitter,
            kernel,
            prior_at_x,
            chol,
            y_mean: 0.0,
            y_std: 1.0,
            weights: Vec::new(),
            lml: 0.0,
            merged: None,
        };
        gp.refresh_targets();
        check_normalisation(gp.y_mean, gp.y_std)?;
        check_finite(&gp.weights, "model weights", 0)?;
        Ok(gp)
    }

    /// Recompute the normalisation, the weights `K^-1 z` and the LML from the current factor.
    fn refresh_targets(&mut self) {
        let residuals: Vec<f64> = self
            .y
            .iter()
            .zip(&self.prior_at_x)
            .map(|(v, m)| v - m)
            .collect();
        let (mean, std) = normalisation(&residuals, &self.config);
        let z = normalised(&residuals, mean, std);
        let mut w = z.clone();
        self.chol.solve_lower(&mut w);
        self.chol.solve_upper(&mut w);
        let n = z.len();
        let quad = dot(&z, &w);
        self.lml = -0.5 * quad - self.chol.half_log_det() - 0.5 * n as f64 * LN_2PI;
        self.y_mean = mean;
        self.y_std = std;
        self.weights = w;
        self.merged = self.merge(&z);
    }

    /// The merged training set ([`Merged`]) of the normalised targets `z`, or `None` when
    /// merging is off, too few observations repeat, or its factorisation fails (the full one
    /// answers then): a choice made from the data alone.
    fn merge(&self, z: &[f64]) -> Option<Merged> {
        if !self.config.merge_repeats {
            return None;
        }
        let (n, dim) = (z.len(), self.dim);
        let bits: Vec<u64> = self.x.iter().map(|v| v.to_bits()).collect();
        let mut first = std::collections::HashMap::with_capacity(n);
        let mut group = Vec::with_capacity(n);
        let mut x = Vec::new();
        let mut counts: Vec<u32> = Vec::new();
        for i in 0..n {
            let next = counts.len();
            let g = *first.entry(&bits[i * dim..(i + 1) * dim]).or_insert(next);
            if g == next {
                x.extend_from_slice(self.point_unchecked(i));
                counts.push(0);
            }
            counts[g] += 1;
            group.push(g);
        }
        let d = counts.len();
        if n == 0 || d as f64 > (1.0 - MERGE_MIN_REPEATS) * n as f64 {
            return None;
        }
        let noise = self.kernel.noise_variance() + self.config.alpha + self.jitter;
        let signal = self.kernel.signal_variance();
        let mut packed = Vec::with_capacity(row_start(d));
        for (i, &k) in counts.iter().enumerate() {
            let diagonal = signal + noise / f64::from(k);
            gram_row(
                &self.kernel,
                &x,
                dim,
                i,
                &x[i * dim..(i + 1) * dim],
                diagonal,
                &mut packed,
            );
        }
        let chol = PackedCholesky::factor(packed, d).ok()?;
        let mut weights = vec![0.0; d];
        for (&g, &zi) in group.iter().zip(z) {
            weights[g] += zi;
        }
        for (w, &k) in weights.iter_mut().zip(&counts) {
            *w /= f64::from(k);
        }
        chol.solve_lower(&mut weights);
        chol.solve_upper(&mut weights);
        check_finite(&weights, "merged weights", 0).ok()?;
        Some(Merged { x, chol, weights })
    }

    /// What predictions condition on: the merged training set when there is one.
    fn conditioning(&self) -> Conditioning<'_> {
        match &self.merged {
            Some(m) => Conditioning {
                x: &m.x,
                chol: &m.chol,
                weights: &m.weights,
            },
            None => Conditioning {
                x: &self.x,
                chol: &self.chol,
                weights: &self.weights,
            },
        }
    }

    /// Distinct inputs the predictions condition on (the observations when nothing is merged).
    pub fn conditioning_size(&self) -> usize {
        self.conditioning().n()
    }

    /// Append one observation without re-optimising hyper-parameters: one new factor row
    /// (O(n^2)), then re-normalise the targets and recompute the weights (O(n^2)). The result
    /// is bit-identical to [`Self::restore`] on all data with the same hyper-parameters and
    /// jitter. If the new row is not positive definite, everything is refactored with the next
    /// larger jitter levels; on error the model is left unchanged.
    pub fn push(&mut self, point: &[f64], y: f64) -> Result<(), GpError> {
        if point.len() != self.dim {
            return Err(GpError::DimensionMismatch {
                what: "pushed point",
                expected: self.dim,
                found: point.len(),
            });
        }
        check_finite(point, "pushed point", 0)?;
        check_finite(&[y], "pushed target", 0)?;
        let prior_value = self.prior.values(point, 1)?[0];
        let residuals: Vec<f64> = self
            .y
            .iter()
            .zip(&self.prior_at_x)
            .map(|(v, m)| v - m)
            .chain(std::iter::once(y - prior_value))
            .collect();
        let (mean, std) = normalisation(&residuals, &self.config);
        check_normalisation(mean, std)?;
        let n = self.n_observations();
        let mut row = Vec::with_capacity(n + 1);
        gram_row(
            &self.kernel,
            &self.x,
            self.dim,
            n,
            point,
            self.kernel.diagonal(self.config.alpha, self.jitter),
            &mut row,
        );
        if !self.chol.push_row(&row) {
            let mut x = self.x.clone();
            x.extend_from_slice(point);
            let levels = jitter_levels(self.jitter, self.config.max_jitter);
            let (chol, jitter) =
                factor_first_success(&self.kernel, &x, self.dim, n + 1, self.config.alpha, levels)?;
            self.chol = chol;
            self.jitter = jitter;
            self.x = x;
        } else {
            self.x.extend_from_slice(point);
        }
        self.y.push(y);
        self.prior_at_x.push(prior_value);
        self.refresh_targets();
        Ok(())
    }

    /// Posterior mean and std at each row of `points`, de-normalised to `y` units. The std is
    /// of the latent function, or includes the white noise when `include_noise` (scikit-learn's
    /// `predict(return_std=True)`). Uses one cross-kernel matrix and a triangular solve with
    /// many right-hand sides (GEMM-blocked for large batches). Means are bit-identical to
    /// [`Self::predict_one`]; stds too for batches of fewer than 32 points or models with
    /// fewer than 64 observations, and equal to rounding otherwise. Equal models (e.g. pushed
    /// vs. rebuilt vs. restored) give bit-identical results for the same query.
    pub fn predict(
        &self,
        points: &DMatrix<f64>,
        include_noise: bool,
    ) -> Result<(Vec<f64>, Vec<f64>), GpError> {
        if points.nrows() == 0 {
            return Ok((Vec::new(), Vec::new()));
        }
        self.check_points(points)?;
        let flat = flatten(points, "prediction points")?;
        let (mean, std) = self.posterior(&flat, points.nrows(), Some(include_noise))?;
        let std = std.unwrap_or_default();
        check_finite(&mean, "predicted means", 0)?;
        check_finite(&std, "predicted standard deviations", 0)?;
        Ok((mean, std))
    }

    /// Posterior mean only (skips the triangular solve).
    pub fn predict_mean(&self, points: &DMatrix<f64>) -> Result<Vec<f64>, GpError> {
        if points.nrows() == 0 {
            return Ok(Vec::new());
        }
        self.check_points(points)?;
        let flat = flatten(points, "prediction points")?;
        let mean = self.posterior(&flat, points.nrows(), None)?.0;
        check_finite(&mean, "predicted means", 0)?;
        Ok(mean)
    }

    /// Posterior `(mean, std)` at one point (same bits as the batch path).
    pub fn predict_one(&self, point: &[f64], include_noise: bool) -> Result<(f64, f64), GpError> {
        if point.len() != self.dim {
            return Err(GpError::DimensionMismatch {
                what: "prediction point",
                expected: self.dim,
                found: point.len(),
            });
        }
        check_finite(point, "prediction point", 0)?;
        let (mean, std) = self.posterior(point, 1, Some(include_noise))?;
        let (mean, std) = (mean[0], std.map_or(0.0, |s| s[0]));
        check_finite(&[mean], "predicted mean", 0)?;
        check_finite(&[std], "predicted standard deviation", 0)?;
        Ok((mean, std))
    }

    pub(super) fn check_points(&self, points: &DMatrix<f64>) -> Result<(), GpError> {
        if points.ncols() != self.dim {
            return Err(GpError::DimensionMismatch {
                what: "prediction point columns",
                expected: self.dim,
                found: points.ncols(),
            });
        }
        Ok(())
    }

    /// Core posterior on validated row-major points; `std` computed when `noise` is given.
    /// Batches of at least [`GEMM_MIN_POINTS`] points (with at least [`GEMM_MIN_TRAIN`]
    /// observations) use the GEMM-blocked solve; smaller ones the per-point-exact block path.
    /// Both compute the mean identically. Checks the cancellation token per block of points
    /// (per training point on the GEMM path) and stops with `Err` once it fires.
    fn posterior(
        &self,
        points: &[f64],
        count: usize,
        noise: Option<bool>,
    ) -> Result<(Vec<f64>, Option<Vec<f64>>), Cancelled> {
        if count >= GEMM_MIN_POINTS && self.conditioning().n() >= GEMM_MIN_TRAIN {
            self.posterior_gemm(points, count, noise)
        } else {
            self.posterior_blocks(points, count, noise)
        }
    }

    /// Mean and std from the accumulated `k*^T w` and `|L^-1 k*|^2` of one point.
    #[inline]
    pub(super) fn finish(&self, kw: f64, prior: f64, sq: Option<(f64, bool)>) -> (f64, f64) {
        let mean = self.y_std * kw + self.y_mean + prior;
        let std = sq.map_or(0.0, |(sq, include_noise)| {
            let var = (self.kernel.prior_variance(include_noise) - sq).max(0.0);
            (var * (self.y_std * self.y_std)).sqrt()
        });
        (mean, std)
    }

    fn posterior_blocks(
        &self,
        points: &[f64],
        count: usize,
        noise: Option<bool>,
    ) -> Result<(Vec<f64>, Option<Vec<f64>>), Cancelled> {
        let dim = self.dim;
        let c = self.conditioning();
        let n = c.n();
        let prior = self.prior.values(points, count)?;
        let mut mean = Vec::with_capacity(count);
        let mut std = noise.map(|_| Vec::with_capacity(count));
        let block = PREDICT_BLOCK.min(count.max(1));
        let mut kstar = vec![0.0; n * block];
        let mut acc = vec![0.0; block];
        let mut sq = vec![0.0; block];
        let mut start = 0;
        while start < count {
            cancel::check()?;
            let b = block.min(count - start);
            let ks = &mut kstar[..n * b];
            for i in 0..n {
                let xi = &c.x[i * dim..(i + 1) * dim];
                let row = &mut ks[i * b..(i + 1) * b];
                for (p, slot) in row.iter_mut().enumerate() {
                    let q = start + p;
                    *slot = self.kernel.signal(xi, &points[q * dim..(q + 1) * dim]);
                }
            }
            let acc = &mut acc[..b];
            acc.fill(0.0);
            for (i, &w) in c.weights.iter().enumerate() {
                for (a, &k) in acc.iter_mut().zip(&ks[i * b..(i + 1) * b]) {
                    *a += k * w;
                }
            }
            let sq = &mut sq[..b];
            if noise.is_some() {
                c.chol.solve_lower_many(ks, b);
                sq.fill(0.0);
                for i in 0..n {
                    for (a, &v) in sq.iter_mut().zip(&ks[i * b..(i + 1) * b]) {
                        *a += v * v;
                    }
                }
            }
            for p in 0..b {
                let (m, s) = self.finish(acc[p], prior[start + p], noise.map(|z| (sq[p], z)));
                mean.push(m);
                if let Some(std) = std.as_mut() {
                    std.push(s);
                }
            }
            start += b;
        }
        Ok((mean, std))
    }

    /// The GEMM path over chunks of at most [`GEMM_CHUNK`] points of the batch, of nearly equal
    /// sizes, on the rayon pool when there are several (each chunk under the caller's
    /// cancellation token). A point's result depends only on its own row of the cross-kernel
    /// matrix, and the GEMM sums each entry in the same order for any number of rows above a
    /// few, so chunking changes no bit (`chunked_batches_equal_one_batch_bitwise`).
    fn posterior_gemm(
        &self,
        points: &[f64],
        count: usize,
        noise: Option<bool>,
    ) -> Result<(Vec<f64>, Option<Vec<f64>>), Cancelled> {
        if count <= GEMM_CHUNK {
            return self.posterior_gemm_chunk(points, count, noise);
        }
        use rayon::prelude::*;
        let token = cancel::current();
        // Chunks of nearly equal size (at least half of GEMM_CHUNK): no small remainder.
        let per_chunk = count.div_ceil(count.div_ceil(GEMM_CHUNK));
        let chunks: Vec<_> = points
            .par_chunks(per_chunk * self.dim)
            .map(|chunk| {
                cancel::within(token.as_ref(), || {
                    self.posterior_gemm_chunk(chunk, chunk.len() / self.dim, noise)
                })
            })
            .collect::<Result<_, _>>()?;
        let mut mean = Vec::with_capacity(count);
        let mut std = noise.map(|_| Vec::with_capacity(count));
        for (m, s) in chunks {
            mean.extend(m);
            if let (Some(all), Some(s)) = (std.as_mut(), s) {
                all.extend(s);
            }
        }
        Ok((mean, std))
    }

    fn posterior_gemm_chunk(
        &self,
        points: &[f64],
        count: usize,
        noise: Option<bool>,
    ) -> Result<(Vec<f64>, Option<Vec<f64>>), Cancelled> {
        let dim = self.dim;
        let c = self.conditioning();
        let n = c.n();
        let prior = self.prior.values(points, count)?;
        // Column i holds k(x_i, point_p) for every point p.
        let mut w = DMatrix::<f64>::zeros(count, n);
        for (i, col) in w.as_mut_slice().chunks_exact_mut(count).enumerate() {
            cancel::check()?;
            let xi = &c.x[i * dim..(i + 1) * dim];
            for (p, slot) in col.iter_mut().enumerate() {
                *slot = self.kernel.signal(xi, &points[p * dim..(p + 1) * dim]);
            }
        }
        let mut acc = vec![0.0; count];
        for (col, &wi) in w.as_slice().chunks_exact(count).zip(c.weights) {
            for (a, &k) in acc.iter_mut().zip(col) {
                *a += k * wi;
            }
        }
        let mut sq = vec![0.0; count];
        if noise.is_some() {
            cancel::check()?;
            c.chol.solve_lower_rows_blocked(&mut w);
            for col in w.as_slice().chunks_exact(count) {
                for (s, &v) in sq.iter_mut().zip(col) {
                    *s += v * v;
                }
            }
        }
        let mut mean = Vec::with_capacity(count);
        let mut std = noise.map(|_| Vec::with_capacity(count));
        for p in 0..count {
            let (m, s) = self.finish(acc[p], prior[p], noise.map(|z| (sq[p], z)));
            mean.push(m);
            if let Some(std) = std.as_mut() {
                std.push(s);
            }
        }
        Ok((mean, std))
    }

    #[inline]
    fn point_unchecked(&self, i: usize) -> &[f64] {
        &self.x[i * self.dim..(i + 1) * self.dim]
    }

    /// Log marginal likelihood of the current data under the current hyper-parameters, in
    /// normalised-`y` units (scikit-learn's `log_marginal_likelihood_value_`); 0 with no data.
    pub fn log_marginal_likelihood(&self) -> f64 {
        self.lml
    }

    /// Gradient of the LML with respect to `theta = [ln c, ln l.., ln s2]` at the current
    /// hyper-parameters (without jitter; all zeros if the plain matrix is not positive
    /// definite). O(n^3); a diagnostic (near zero at an interior optimum), not used by `push`.
    pub fn log_marginal_likelihood_gradient(&self) -> Vec<f64> {
        let residuals: Vec<f64> = self
            .y
            .iter()
            .zip(&self.prior_at_x)
            .map(|(v, m)| v - m)
            .collect();
        let z: Vec<f64> = residuals
            .iter()
            .map(|r| (r - self.y_mean) / self.y_std)
            .collect();
        let data = LmlData {
            x: &self.x,
            y: &z,
            dim: self.dim,
            kind: self.config.kernel,
            smoothness: self.config.smoothness,
            alpha: self.config.alpha,
        };
        let theta = self.hyper.to_theta();
        let mut grad = vec![0.0; theta.len()];
        let mut ws = LmlWorkspace::new();
        log_marginal_likelihood(&data, &theta, &mut ws, Some(&mut grad));
        grad
    }

    /// Current hyper-parameters.
    pub fn hyperparameters(&self) -> &Hyperparameters {
        &self.hyper
    }

    /// Configuration the model was built with.
    pub fn config(&self) -> &GpConfig {
        &self.config
    }

    /// Extra diagonal jitter the factorisation needed (0 in the normal case).
    pub fn jitter(&self) -> f64 {
        self.jitter
    }

    /// Number of observations.
    pub fn n_observations(&self) -> usize {
        self.y.len()
    }

    /// Input dimension `d`.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Input `i`, if it exists.
    pub fn point(&self, i: usize) -> Option<&[f64]> {
        (i < self.n_observations()).then(|| self.point_unchecked(i))
    }

    /// Copy of the inputs, one row per observation.
    pub fn x_train(&self) -> DMatrix<f64> {
        DMatrix::from_row_slice(self.n_observations(), self.dim, &self.x)
    }

    /// Training inputs, row-major (`n x dim`).
    pub(super) fn inputs(&self) -> &[f64] {
        &self.x
    }

    /// The training factor.
    pub(super) fn factor_ref(&self) -> &PackedCholesky {
        &self.chol
    }

    /// The kernel of the current hyper-parameters.
    pub(super) fn kernel_ref(&self) -> &Kernel {
        &self.kernel
    }

    /// The normalised residuals `z` the weights solve for.
    pub(super) fn normalised_targets(&self) -> Vec<f64> {
        let residuals: Vec<f64> = self
            .y
            .iter()
            .zip(&self.prior_at_x)
            .map(|(v, m)| v - m)
            .collect();
        normalised(&residuals, self.y_mean, self.y_std)
    }

    /// Raw targets.
    pub fn y_train(&self) -> &[f64] {
        &self.y
    }

    /// Prior mean.
    pub fn prior_mean(&self) -> &PriorMean {
        &self.prior
    }

    /// `(mean, std)` of the residuals used to normalise the targets (`(0, 1)` when off).
    pub fn target_normalisation(&self) -> (f64, f64) {
        (self.y_mean, self.y_std)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gp::KernelKind;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn synthetic(n: usize, dim: usize, seed: u64) -> (DMatrix<f64>, Vec<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let x = DMatrix::from_fn(n, dim, |_, _| rng.random::<f64>());
        let y = (0..n)
            .map(|i| {
                let r = x.row(i);
                (4.0 * r[0]).sin() + r.iter().sum::<f64>() + 0.05 * (rng.random::<f64>() - 0.5)
            })
            .collect();
        (x, y)
    }

    fn hyper(dim: usize) -> Hyperparameters {
        Hyperparameters {
            signal_variance: 1.3,
            length_scales: (0..dim).map(|k| 0.3 + 0.2 * k as f64).collect(),
            noise_variance: 1e-2,
        }
    }

    fn grid(m: usize, dim: usize, seed: u64) -> DMatrix<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        DMatrix::from_fn(m, dim, |_, _| rng.random::<f64>() * 1.2 - 0.1)
    }

    #[test]
    fn closed_form_single_observation() {
        let config = GpConfig {
            normalize_y: false,
            kernel: KernelKind::Isotropic,
            ..GpConfig::default()
        };
        let h = Hyperparameters {
            signal_variance: 2.0,
            length_scales: vec![0.5],
            noise_variance: 0.1,
        };
        let x = DMatrix::from_row_slice(1, 1, &[0.0]);
        let gp =
            GaussianProcess::with_hyperparameters(&config, &x, &[3.0], PriorMean::Zero, h).unwrap();
        let kxx = 2.0 + 0.1 + 1e-10;
        let ks = 2.0 * (-0.5f64 * (0.25 / 0.5f64).powi(2)).exp();
        let (m, s) = gp.predict_one(&[0.25], false).unwrap();
        assert!((m - ks * 3.0 / kxx).abs() < 1e-14);
        assert!((s - (2.0 - ks * ks / kxx).sqrt()).abs() < 1e-14);
        let (_, s_noise) = gp.predict_one(&[0.25], true).unwrap();
        assert!((s_noise - (2.1 - ks * ks / kxx).sqrt()).abs() < 1e-14);
        let lml = -0.5 * 9.0 / kxx - 0.5 * kxx.ln() - 0.5 * LN_2PI;
        assert!((gp.log_marginal_likelihood() - lml).abs() < 1e-14);
    }

    #[test]
    fn posterior_variance_between_zero_and_prior() {
        let (x, y) = synthetic(40, 3, 1);
        let config = GpConfig::default();
        let gp = GaussianProcess::with_hyperparameters(&config, &x, &y, PriorMean::Zero, hyper(3))
            .unwrap();
        let (_, y_std) = gp.target_normalisation();
        let mut pts = grid(50, 3, 2);
        // Include the training inputs themselves.
        pts = pts.insert_rows(0, 40, 0.0);
        for i in 0..40 {
            pts.set_row(i, &x.row(i));
        }
        for include_noise in [false, true] {
            let (_, s) = gp.predict(&pts, include_noise).unwrap();
            let prior_sd = (1.3f64 + if include_noise { 1e-2 } else { 0.0 }).sqrt() * y_std;
            for &si in &s {
                assert!(si >= 0.0 && si <= prior_sd + 1e-12, "{si} vs {prior_sd}");
            }
        }
        let (_, latent) = gp.predict(&pts, false).unwrap();
        let (_, noisy) = gp.predict(&pts, true).unwrap();
        assert!(latent.iter().zip(&noisy).all(|(l, n)| l <= n));
    }

    #[test]
    fn batch_prediction_equals_single_points_bitwise() {
        let (x, y) = synthetic(30, 3, 3);
        let gp = GaussianProcess::with_hyperparameters(
            &GpConfig::default(),
            &x,
            &y,
            PriorMean::Constant(0.5),
            hyper(3),
        )
        .unwrap();
        let pts = grid(150, 3, 4); // spans several blocks
        let (m, s) = gp.predict(&pts, true).unwrap();
        let means = gp.predict_mean(&pts).unwrap();
        assert_eq!(m, means);
        for i in 0..pts.nrows() {
            let p: Vec<f64> = pts.row(i).iter().copied().collect();
            assert_eq!(gp.predict_one(&p, true).unwrap(), (m[i], s[i]));
        }
    }

    #[test]
    fn large_batches_agree_with_single_points() {
        let (x, y) = synthetic(150, 3, 13);
        let gp = GaussianProcess::with_hyperparameters(
            &GpConfig::default(),
            &x,
            &y,
            PriorMean::Zero,
            hyper(3),
        )
        .unwrap();
        let pts = grid(200, 3, 14);
        for include_noise in [false, true] {
            let (m, s) = gp.predict(&pts, include_noise).unwrap();
            for i in 0..pts.nrows() {
                let p: Vec<f64> = pts.row(i).iter().copied().collect();
                let (m1, s1) = gp.predict_one(&p, include_noise).unwrap();
                assert_eq!(m[i], m1);
                assert!((s[i] - s1).abs() <= 1e-9 * s1.max(1e-3), "{} vs {s1}", s[i]);
            }
        }
        // Equal models, same query: same bits, also on the GEMM path.
        let again = gp.clone();
        assert_eq!(again.predict(&pts, true), gp.predict(&pts, true));
    }

    #[test]
    fn a_restored_factor_gives_the_same_model_and_a_stale_one_is_refused() {
        let (x, y) = synthetic(120, 3, 31);
        let config = GpConfig::default();
        let gp = GaussianProcess::with_hyperparameters(&config, &x, &y, PriorMean::Zero, hyper(3))
            .unwrap();
        let restore = |factor: Vec<f64>, x: &DMatrix<f64>, y: &[f64]| {
            GaussianProcess::restore_with_factor(
                &config,
                x,
                y,
                PriorMean::Zero,
                gp.hyperparameters().clone(),
                gp.jitter(),
                factor,
            )
            .unwrap()
        };
        let plain = |x: &DMatrix<f64>, y: &[f64]| {
            GaussianProcess::restore(
                &config,
                x,
                y,
                PriorMean::Zero,
                gp.hyperparameters().clone(),
                gp.jitter(),
            )
            .unwrap()
        };
        let (again, taken) = restore(gp.factor().to_vec(), &x, &y);
        assert!(taken);
        assert_eq!(again, gp);
        // One observation moved: the old factor is refused and the model factorised afresh.
        let mut moved = x.clone();
        moved[(40, 1)] += 0.01;
        let (fresh, taken) = restore(gp.factor().to_vec(), &moved, &y);
        assert!(!taken);
        assert_eq!(fresh, plain(&moved, &y));
        // Targets do not enter the factor: new targets keep it and change the weights.
        let y2: Vec<f64> = y.iter().map(|v| v + 1.0).collect();
        let (shifted, taken) = restore(gp.factor().to_vec(), &x, &y2);
        assert!(taken);
        assert_eq!(shifted, plain(&x, &y2));
        // Damaged or misshapen factors are refused.
        let mut damaged = gp.factor().to_vec();
        damaged[row_start(7) + 7] *= 1.0 + 1e-15;
        assert!(!restore(damaged, &x, &y).1);
        let mut short = gp.factor().to_vec();
        short.pop();
        assert!(!restore(short, &x, &y).1);
        let mut nan = gp.factor().to_vec();
        nan[3] = f64::NAN;
        assert!(!restore(nan, &x, &y).1);
        // A different jitter is a different matrix.
        let (other, taken) = GaussianProcess::restore_with_factor(
            &config,
            &x,
            &y,
            PriorMean::Zero,
            gp.hyperparameters().clone(),
            1e-6,
            gp.factor().to_vec(),
        )
        .unwrap();
        assert!(!taken);
        assert_eq!(other.jitter(), 1e-6);
    }

    #[test]
    fn chunked_batches_equal_one_batch_bitwise() {
        for (n, dim) in [(70, 3), (150, 4)] {
            let (x, y) = synthetic(n, dim, 21);
            let gp = GaussianProcess::with_hyperparameters(
                &GpConfig::default(),
                &x,
                &y,
                PriorMean::Zero,
                hyper(dim),
            )
            .unwrap();
            // Around one chunk, just over it, several, and the size of a paper team's box.
            for count in [GEMM_CHUNK - 1, GEMM_CHUNK, GEMM_CHUNK + 1, 513, 808, 1120] {
                let pts = grid(count, dim, 22);
                let flat = flatten(&pts, "points").unwrap();
                for noise in [None, Some(false), Some(true)] {
                    let whole = gp.posterior_gemm_chunk(&flat, count, noise).unwrap();
                    let chunked = gp.posterior(&flat, count, noise).unwrap();
                    assert_eq!(
                        chunked, whole,
                        "{n} observations, {count} points, {noise:?}"
                    );
                }
            }
        }
    }

    #[test]
    fn push_equals_rebuild_bitwise() {
        let (x, y) = synthetic(25, 3, 5);
        let config = GpConfig::default();
        let inner = GaussianProcess::with_hyperparameters(
            &config,
            &x.rows(0, 10).into_owned(),
            &y[..10],
            PriorMean::Zero,
            hyper(3),
        )
        .unwrap();
        let pts = grid(20, 3, 6);
        for prior in [
            PriorMean::Zero,
            PriorMean::Constant(-1.5),
            PriorMean::Gp(Box::new(inner)),
        ] {
            pushed_one_by_one(&config, &x, &y, prior, &pts);
        }
    }

    /// The model of `x` and `y` built by pushing every observation into an empty one, checked
    /// after each push against the model rebuilt from scratch: same predictions (latent and
    /// with noise) and likelihood, bit for bit, and an equal model.
    fn pushed_one_by_one(
        config: &GpConfig,
        x: &DMatrix<f64>,
        y: &[f64],
        prior: PriorMean,
        pts: &DMatrix<f64>,
    ) -> GaussianProcess {
        let (n, dim) = x.shape();
        let empty = DMatrix::zeros(0, dim);
        let mut gp =
            GaussianProcess::with_hyperparameters(config, &empty, &[], prior.clone(), hyper(dim))
                .unwrap();
        for i in 0..n {
            let p: Vec<f64> = x.row(i).iter().copied().collect();
            gp.push(&p, y[i]).unwrap();
            let rebuilt = GaussianProcess::with_hyperparameters(
                config,
                &x.rows(0, i + 1).into_owned(),
                &y[..=i],
                prior.clone(),
                hyper(dim),
            )
            .unwrap();
            assert_eq!(gp.predict(pts, true), rebuilt.predict(pts, true));
            assert_eq!(gp.predict(pts, false), rebuilt.predict(pts, false));
            assert_eq!(
                gp.log_marginal_likelihood(),
                rebuilt.log_marginal_likelihood()
            );
            assert_eq!(gp, rebuilt);
        }
        gp
    }

    #[test]
    fn serde_round_trip_is_bit_identical() {
        let (x, y) = synthetic(20, 2, 7);
        let config = GpConfig::default();
        let inner = GaussianProcess::with_hyperparameters(
            &config,
            &x.rows(0, 5).into_owned(),
            &y[..5],
            PriorMean::Constant(0.25),
            hyper(2),
        )
        .unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let gp = GaussianProcess::fit(
            &config,
            &x,
            &y,
            PriorMean::Gp(Box::new(inner)),
            None,
            &mut rng,
        )
        .unwrap();
        let json = serde_json::to_string(&gp).unwrap();
        assert!(!json.contains("chol") && !json.contains("weights"));
        let back: GaussianProcess = serde_json::from_str(&json).unwrap();
        assert_eq!(back, gp);
        let pts = grid(30, 2, 8);
        assert_eq!(back.predict(&pts, true), gp.predict(&pts, true));
        // And through restore() from the parts.
        let restored = GaussianProcess::restore(
            gp.config(),
            &gp.x_train(),
            gp.y_train(),
            gp.prior_mean().clone(),
            gp.hyperparameters().clone(),
            gp.jitter(),
        )
        .unwrap();
        assert_eq!(restored, gp);
    }

    #[test]
    fn deserialisation_validates() {
        let bad = r#"{"config":{},"dim":2,"x":[[0.0]],"y":[1.0],"prior":"Zero",
            "hyperparameters":{"signal_variance":1.0,"length_scales":[1.0,1.0],
            "noise_variance":0.01},"jitter":0.0}"#;
        let err = serde_json::from_str::<GaussianProcess>(bad).unwrap_err();
        assert!(err.to_string().contains("dimension mismatch"), "{err}");
    }

    #[test]
    fn jitter_fallback_is_recorded_and_restored() {
        // Duplicate inputs and (almost) no noise or alpha: K is singular without jitter.
        let config = GpConfig {
            alpha: 0.0,
            normalize_y: false,
            ..GpConfig::default()
        };
        let h = Hyperparameters {
            signal_variance: 1.0,
            length_scales: vec![0.5],
            noise_variance: 1e-300,
        };
        let x = DMatrix::from_row_slice(3, 1, &[0.1, 0.1, 0.1]);
        let gp = GaussianProcess::with_hyperparameters(
            &config,
            &x,
            &[1.0, 1.1, 0.9],
            PriorMean::Zero,
            h.clone(),
        )
        .unwrap();
        assert!(gp.jitter() > 0.0);
        let (m, s) = gp.predict_one(&[0.1], false).unwrap();
        assert!(m.is_finite() && s.is_finite());
        let back: GaussianProcess =
            serde_json::from_str(&serde_json::to_string(&gp).unwrap()).unwrap();
        assert_eq!(back, gp);
        assert_eq!(back.jitter(), gp.jitter());

        // Pushing another duplicate into a jitter-free model triggers a refactor.
        let one = GaussianProcess::with_hyperparameters(
            &config,
            &DMatrix::from_row_slice(1, 1, &[0.1]),
            &[1.0],
            PriorMean::Zero,
            h.clone(),
        )
        .unwrap();
        assert_eq!(one.jitter(), 0.0);
        let mut pushed = one.clone();
        pushed.push(&[0.1], 1.1).unwrap();
        assert!(pushed.jitter() > 0.0);
        let rebuilt = GaussianProcess::with_hyperparameters(
            &config,
            &DMatrix::from_row_slice(2, 1, &[0.1, 0.1]),
            &[1.0, 1.1],
            PriorMean::Zero,
            h.clone(),
        )
        .unwrap();
        assert_eq!(pushed, rebuilt);

        // No jitter allowed: typed error, and a failed push leaves the model unchanged.
        let strict = GpConfig {
            max_jitter: 0.0,
            ..config
        };
        let err = GaussianProcess::with_hyperparameters(
            &strict,
            &x,
            &[1.0, 1.1, 0.9],
            PriorMean::Zero,
            h.clone(),
        )
        .unwrap_err();
        assert!(matches!(err, GpError::NotPositiveDefinite { n: 3, .. }));
        let mut strict_one = GaussianProcess::with_hyperparameters(
            &strict,
            &DMatrix::from_row_slice(1, 1, &[0.1]),
            &[1.0],
            PriorMean::Zero,
            h,
        )
        .unwrap();
        let before = strict_one.clone();
        assert!(strict_one.push(&[0.1], 2.0).is_err());
        assert_eq!(strict_one, before);
    }

    #[test]
    fn zero_observations_return_the_prior() {
        let config = GpConfig::default();
        let empty = DMatrix::zeros(0, 3);
        let gp = GaussianProcess::with_hyperparameters(
            &config,
            &empty,
            &[],
            PriorMean::Constant(2.5),
            hyper(3),
        )
        .unwrap();
        assert_eq!(gp.n_observations(), 0);
        assert_eq!(gp.log_marginal_likelihood(), 0.0);
        let (m, s) = gp.predict(&grid(5, 3, 1), false).unwrap();
        assert!(m.iter().all(|&v| v == 2.5));
        assert!(s.iter().all(|&v| v == 1.3f64.sqrt()));
        let (_, s) = gp.predict_one(&[0.2, 0.2, 0.2], true).unwrap();
        assert_eq!(s, (1.3f64 + 1e-2).sqrt());
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        assert!(matches!(
            GaussianProcess::fit(&config, &empty, &[], PriorMean::Zero, None, &mut rng),
            Err(GpError::EmptyData { .. })
        ));
    }

    #[test]
    fn constant_targets_use_unit_std() {
        let x = DMatrix::from_row_slice(3, 1, &[0.0, 0.5, 1.0]);
        let gp = GaussianProcess::with_hyperparameters(
            &GpConfig::default(),
            &x,
            &[4.0, 4.0, 4.0],
            PriorMean::Zero,
            hyper(1),
        )
        .unwrap();
        assert_eq!(gp.target_normalisation(), (4.0, 1.0));
        let (m, _) = gp.predict_one(&[0.3], false).unwrap();
        assert_eq!(m, 4.0);
    }

    #[test]
    fn centring_at_the_minimum_returns_far_means_to_the_worst_target() {
        let x = DMatrix::from_row_slice(3, 1, &[0.0, 0.1, 0.2]);
        let y = [1.0, 2.0, 6.0];
        let far = |centre: Centre| {
            let config = GpConfig {
                centre,
                ..GpConfig::default()
            };
            let gp =
                GaussianProcess::with_hyperparameters(&config, &x, &y, PriorMean::Zero, hyper(1))
                    .unwrap();
            (
                gp.target_normalisation(),
                gp.predict_one(&[50.0], false).unwrap().0,
            )
        };
        let ((mean_centre, std), mean_far) = far(Centre::Mean);
        assert_eq!(mean_centre, 3.0);
        assert!((mean_far - 3.0).abs() < 1e-12);
        let ((min_centre, min_std), min_far) = far(Centre::Min);
        assert_eq!((min_centre, min_std), (1.0, std));
        assert!((min_far - 1.0).abs() < 1e-12);
    }

    #[test]
    fn bad_inputs_are_typed_errors() {
        let config = GpConfig::default();
        let x = DMatrix::from_row_slice(2, 2, &[0.0, 0.1, 0.2, 0.3]);
        let e =
            GaussianProcess::with_hyperparameters(&config, &x, &[1.0], PriorMean::Zero, hyper(2));
        assert!(matches!(e, Err(GpError::DimensionMismatch { .. })));
        let e = GaussianProcess::with_hyperparameters(
            &config,
            &x,
            &[1.0, f64::NAN],
            PriorMean::Zero,
            hyper(2),
        );
        assert!(matches!(e, Err(GpError::NonFinite { index: 1, .. })));
        let xin = DMatrix::from_row_slice(2, 2, &[0.0, 0.1, f64::INFINITY, 0.3]);
        let e = GaussianProcess::with_hyperparameters(
            &config,
            &xin,
            &[1.0, 2.0],
            PriorMean::Zero,
            hyper(2),
        );
        assert!(matches!(e, Err(GpError::NonFinite { index: 2, .. })));
        let e = GaussianProcess::with_hyperparameters(
            &config,
            &x,
            &[1.0, 2.0],
            PriorMean::Zero,
            hyper(3),
        );
        assert!(matches!(e, Err(GpError::DimensionMismatch { .. })));
        let mut gp = GaussianProcess::with_hyperparameters(
            &config,
            &x,
            &[1.0, 2.0],
            PriorMean::Zero,
            hyper(2),
        )
        .unwrap();
        assert!(gp.push(&[0.1], 1.0).is_err());
        assert!(gp.push(&[0.1, f64::NAN], 1.0).is_err());
        assert!(gp.push(&[0.1, 0.2], f64::INFINITY).is_err());
        assert_eq!(gp.n_observations(), 2);
        assert!(gp.predict(&DMatrix::zeros(3, 3), false).is_err());
        assert!(gp.predict_one(&[f64::NAN, 0.0], false).is_err());
        assert!(
            gp.predict(&DMatrix::zeros(0, 7), false)
                .unwrap()
                .0
                .is_empty()
        );
        let wrong_prior = PriorMean::Gp(Box::new(gp.clone()));
        let e = GaussianProcess::with_hyperparameters(
            &config,
            &DMatrix::zeros(0, 3),
            &[],
            wrong_prior,
            hyper(3),
        );
        assert!(matches!(e, Err(GpError::DimensionMismatch { .. })));
        let e = GaussianProcess::with_hyperparameters(
            &config,
            &x,
            &[1.0, 2.0],
            PriorMean::Constant(f64::NAN),
            hyper(2),
        );
        assert!(matches!(e, Err(GpError::NonFinite { .. })));
    }

    #[test]
    fn fit_improves_lml_and_is_deterministic() {
        let (x, y) = synthetic(40, 3, 9);
        let config = GpConfig {
            restarts: 2,
            ..GpConfig::default()
        };
        let start = GaussianProcess::with_hyperparameters(
            &config,
            &x,
            &y,
            PriorMean::Zero,
            config.initial_hyperparameters(3),
        )
        .unwrap();
        let fit = |seed| {
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            GaussianProcess::fit(&config, &x, &y, PriorMean::Zero, None, &mut rng).unwrap()
        };
        let a = fit(3);
        assert!(a.log_marginal_likelihood() > start.log_marginal_likelihood());
        assert_eq!(a, fit(3));
        let single = {
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            GaussianProcess::fit(
                &GpConfig {
                    restarts: 0,
                    ..config.clone()
                },
                &x,
                &y,
                PriorMean::Zero,
                None,
                &mut rng,
            )
            .unwrap()
        };
        assert!(a.log_marginal_likelihood() >= single.log_marginal_likelihood() - 1e-9);
        // Hyper-parameters stay in the box.
        let h = a.hyperparameters();
        assert!(
            h.noise_variance >= 1e-4 * (1.0 - 1e-12) && h.noise_variance <= 1e-1 * (1.0 + 1e-12)
        );
        // Warm start from the optimum stays there.
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let warm = GaussianProcess::fit(
            &GpConfig {
                restarts: 0,
                ..config.clone()
            },
            &x,
            &y,
            PriorMean::Zero,
            Some(h),
            &mut rng,
        )
        .unwrap();
        assert!((warm.log_marginal_likelihood() - a.log_marginal_likelihood()).abs() < 1e-6);
        // At the optimum the projected gradient is small (free variables near zero).
        let g = a.log_marginal_likelihood_gradient();
        let theta = h.to_theta();
        let (lo, hi) = config.theta_bounds(3);
        for p in 0..theta.len() {
            let at_bound = (theta[p] - lo[p]).abs() < 1e-6 || (theta[p] - hi[p]).abs() < 1e-6;
            if !at_bound {
                assert!(g[p].abs() < 1e-3, "free gradient {p}: {}", g[p]);
            }
        }
    }

    #[test]
    fn gp_prior_models_residuals() {
        // Demonstrations define the prior; the outer GP only sees a constant offset.
        let (x, y) = synthetic(30, 2, 10);
        let config = GpConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let demo = GaussianProcess::fit(&config, &x, &y, PriorMean::Zero, None, &mut rng).unwrap();
        let demo_mean = demo.predict_mean(&x).unwrap();
        let shifted: Vec<f64> = demo_mean.iter().map(|m| m + 3.0).collect();
        let outer = GaussianProcess::with_hyperparameters(
            &config,
            &x,
            &shifted,
            PriorMean::Gp(Box::new(demo.clone())),
            hyper(2),
        )
        .unwrap();
        let pts = grid(10, 2, 11);
        let expected = demo.predict_mean(&pts).unwrap();
        let (m, _) = outer.predict(&pts, false).unwrap();
        for (a, b) in m.iter().zip(&expected) {
            assert!((a - (b + 3.0)).abs() < 1e-9);
        }
    }

    #[test]
    fn isotropic_kernel_fits() {
        let (x, y) = synthetic(30, 3, 12);
        let config = GpConfig {
            kernel: KernelKind::Isotropic,
            ..GpConfig::default()
        };
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let gp = GaussianProcess::fit(&config, &x, &y, PriorMean::Zero, None, &mut rng).unwrap();
        assert_eq!(gp.hyperparameters().length_scales.len(), 1);
        assert_eq!(gp.x_train(), x);
        assert_eq!(gp.point(1).unwrap(), &[x[(1, 0)], x[(1, 1)], x[(1, 2)]]);
        assert!(gp.point(30).is_none());
    }

    #[test]
    fn overflowing_targets_are_an_error_not_a_panic() {
        // The spread of these targets overflows the normalisation: no start has a finite LML.
        let x = DMatrix::from_row_slice(3, 1, &[0.0, 0.5, 1.0]);
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let r = GaussianProcess::fit(
            &GpConfig::default(),
            &x,
            &[1e308, -1e308, 0.0],
            PriorMean::Zero,
            None,
            &mut rng,
        );
        assert!(r.is_err(), "{r:?}");
    }

    #[test]
    fn a_cancelled_fit_or_prediction_is_cancelled() {
        let (x, y) = synthetic(20, 2, 3);
        let token = crate::cancel::Cancel::new();
        token.cancel();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let config = GpConfig::default();
        let r =
            token.scope(|| GaussianProcess::fit(&config, &x, &y, PriorMean::Zero, None, &mut rng));
        assert!(matches!(r, Err(GpError::Cancelled(_))), "{r:?}");
        let gp = GaussianProcess::with_hyperparameters(&config, &x, &y, PriorMean::Zero, hyper(2))
            .unwrap();
        let r = token.scope(|| gp.predict(&grid(10, 2, 1), true));
        assert!(matches!(r, Err(GpError::Cancelled(_))), "{r:?}");
    }

    /// `n` observations of at most `distinct` points, drawn with repeats in a seeded order
    /// (first appearances interleaved with repeats), each with its own noisy target; and the
    /// number of distinct points drawn.
    fn repeated(
        distinct: usize,
        n: usize,
        dim: usize,
        seed: u64,
    ) -> (DMatrix<f64>, Vec<f64>, usize) {
        let (points, base) = synthetic(distinct, dim, seed);
        let mut rng = ChaCha8Rng::seed_from_u64(seed + 1);
        let order: Vec<usize> = (0..n).map(|_| rng.random_range(0..distinct)).collect();
        let x = DMatrix::from_fn(n, dim, |i, k| points[(order[i], k)]);
        let y = order
            .iter()
            .map(|&g| base[g] + 0.2 * (rng.random::<f64>() - 0.5))
            .collect();
        let seen = order
            .iter()
            .collect::<std::collections::BTreeSet<_>>()
            .len();
        (x, y, seen)
    }

    fn merging(on: bool) -> GpConfig {
        GpConfig {
            merge_repeats: on,
            ..GpConfig::default()
        }
    }

    fn close(a: &[f64], b: &[f64], what: &str) {
        assert_eq!(a.len(), b.len());
        for (i, (a, b)) in a.iter().zip(b).enumerate() {
            assert!(
                (a - b).abs() <= 1e-8 * (1.0 + b.abs()),
                "{what}[{i}]: {a} vs {b}"
            );
        }
    }

    /// The merged training set is the same posterior (to rounding) in fewer rows, on both
    /// prediction paths (small blocks; the GEMM path from 64 distinct inputs and 32 points),
    /// under every kind of prior mean; the likelihood is the full data's.
    #[test]
    fn merging_repeats_gives_the_full_posterior() {
        for (distinct, n, dim) in [(20, 90, 2), (90, 400, 3)] {
            let (x, y, seen) = repeated(distinct, n, dim, 11);
            let (px, py) = synthetic(15, dim, 12);
            let inner = GaussianProcess::with_hyperparameters(
                &merging(true),
                &DMatrix::from_fn(30, dim, |i, k| px[(i % 15, k)]),
                &[py.clone(), py.iter().map(|v| v + 0.1).collect()].concat(),
                PriorMean::Zero,
                hyper(dim),
            )
            .unwrap();
            assert_eq!(inner.conditioning_size(), 15);
            for prior in [
                PriorMean::Zero,
                PriorMean::Constant(0.3),
                PriorMean::Gp(Box::new(inner)),
            ] {
                let build = |on| {
                    GaussianProcess::with_hyperparameters(
                        &merging(on),
                        &x,
                        &y,
                        prior.clone(),
                        hyper(dim),
                    )
                    .unwrap()
                };
                let (merged, full) = (build(true), build(false));
                assert_eq!(merged.conditioning_size(), seen);
                assert_eq!(full.conditioning_size(), n);
                assert_eq!(
                    merged.log_marginal_likelihood(),
                    full.log_marginal_likelihood()
                );
                for count in [5, 40] {
                    let pts = grid(count, dim, 13);
                    for noise in [true, false] {
                        let (mm, ms) = merged.predict(&pts, noise).unwrap();
                        let (fm, fs) = full.predict(&pts, noise).unwrap();
                        close(&mm, &fm, "mean");
                        close(&ms, &fs, "std");
                        assert_eq!(merged.predict_mean(&pts).unwrap(), mm);
                        let p: Vec<f64> = pts.row(0).iter().copied().collect();
                        assert_eq!(merged.predict_one(&p, noise).unwrap().0, mm[0]);
                    }
                }
            }
        }
    }

    /// Merging waits until a quarter of the observations repeat an earlier input: before that
    /// the model is exactly the unmerged one.
    #[test]
    fn few_repeats_are_not_merged() {
        let (points, base) = synthetic(40, 2, 14);
        let observed = |n: usize| {
            let x = DMatrix::from_fn(n, 2, |i, k| points[(i % 40, k)]);
            let y: Vec<f64> = (0..n).map(|i| base[i % 40] + 0.01 * i as f64).collect();
            (x, y)
        };
        let pts = grid(40, 2, 15);
        for (n, merges) in [(40, false), (53, false), (54, true)] {
            let (x, y) = observed(n);
            let build = |on| {
                GaussianProcess::with_hyperparameters(
                    &merging(on),
                    &x,
                    &y,
                    PriorMean::Zero,
                    hyper(2),
                )
                .unwrap()
            };
            let (gp, full) = (build(true), build(false));
            assert_eq!(gp.conditioning_size(), if merges { 40 } else { n }, "{n}");
            if !merges {
                assert_eq!(gp.predict(&pts, true), full.predict(&pts, true), "{n}");
            }
        }
    }

    /// Pushing repeats one by one gives the model rebuilt from scratch, bit for bit, and so
    /// does a serialised copy.
    #[test]
    fn pushed_repeats_equal_a_rebuild_and_a_restore_bitwise() {
        let (x, y, _) = repeated(15, 60, 2, 16);
        let pts = grid(40, 2, 17);
        let gp = pushed_one_by_one(&merging(true), &x, &y, PriorMean::Zero, &pts);
        assert_eq!(gp.conditioning_size(), 15);
        let json = serde_json::to_string(&gp).unwrap();
        assert!(json.contains("\"merge_repeats\":true"), "{json}");
        let back: GaussianProcess = serde_json::from_str(&json).unwrap();
        assert_eq!(back, gp);
        assert_eq!(back.predict(&pts, false), gp.predict(&pts, false));
    }
}

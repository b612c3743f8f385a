//! Configuration and hyper-parameters of the GP regressor.
//!
//! Owns [`GpConfig`] (kernel kind, initial values and box bounds of every hyper-parameter,
//! `normalize_y`, restarts, the scikit-learn `alpha` diagonal term, jitter cap and optimiser
//! tolerances) and [`Hyperparameters`] (signal variance `c`, length scales `l`, white-noise
//! variance `s2` of `k(a, b) = c * exp(-0.5 * sum_k (a_k - b_k)^2 / l_k^2) + s2 * [a == b]`).
//! The optimiser works on `theta = ln(c), ln(l_1..l_m), ln(s2)` in exactly scikit-learn's
//! order; the conversions live here. Defaults are scikit-learn's for the paper's kernel
//! `ConstantKernel(1.0, (1e-5, 1e5)) * RBF(1.0, (1e-2, 1e2)) + WhiteKernel(1e-2, (1e-4, 1e-1))`.
//! Variances are in normalised-`y` units when `normalize_y` is on. This file must never touch
//! data or linear algebra; it only describes and validates numbers.

use serde::{Deserialize, Serialize};

use super::GpError;

/// One length scale per input dimension (ARD) or one shared by all dimensions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum KernelKind {
    /// Automatic relevance determination: `d` length scales.
    Ard,
    /// One isotropic length scale.
    Isotropic,
}

impl KernelKind {
    /// Number of length scales for inputs of dimension `dim`.
    pub fn n_length_scales(self, dim: usize) -> usize {
        match self {
            KernelKind::Ard => dim,
            KernelKind::Isotropic => 1,
        }
    }
}

/// The kernel's correlation as a function of the scaled distance `r` (`r^2 = sum_k d_k^2 /
/// l_k^2`): the squared exponential `exp(-r^2 / 2)` (infinitely smooth maps), or Matérn 5/2
/// `(1 + s + s^2 / 3) exp(-s)` with `s = sqrt(5) r` (twice differentiable: sharper changes such
/// as thresholds cost it less; BoTorch's default).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Smoothness {
    #[default]
    Rbf,
    Matern52,
}

impl Smoothness {
    fn is_rbf(&self) -> bool {
        *self == Smoothness::Rbf
    }
}

/// Where `normalize_y` centres the targets, i.e. the value the posterior mean returns to far
/// from the data: their mean (scikit-learn), or their minimum (a pessimistic prior: where
/// nothing was observed the map is believed as poor as the worst observation, and only the
/// confidence bound makes it worth a trial; an adaptive search that samples mostly near its
/// best allocation otherwise lifts the mean of everything it has not seen to nearly that best).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Centre {
    #[default]
    Mean,
    Min,
}

impl Centre {
    fn is_mean(&self) -> bool {
        *self == Centre::Mean
    }
}

/// Closed box `[lower, upper]` for a positive hyper-parameter (searched in log space).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Bounds {
    /// Smallest allowed value (> 0).
    pub lower: f64,
    /// Largest allowed value (>= lower, finite).
    pub upper: f64,
}

impl Bounds {
    /// A new box; not validated until used.
    pub const fn new(lower: f64, upper: f64) -> Self {
        Self { lower, upper }
    }

    fn validate(&self, what: &str) -> Result<(), GpError> {
        let ok = self.lower.is_finite()
            && self.upper.is_finite()
            && self.lower > 0.0
            && self.lower <= self.upper;
        if ok {
            Ok(())
        } else {
            Err(GpError::InvalidConfig(format!(
                "{what} bounds must satisfy 0 < lower <= upper < inf, got ({}, {})",
                self.lower, self.upper
            )))
        }
    }

    /// `(ln lower, ln upper)`.
    pub fn log(&self) -> (f64, f64) {
        (self.lower.ln(), self.upper.ln())
    }

    /// `value` clamped into the box.
    pub fn clamp(&self, value: f64) -> f64 {
        value.clamp(self.lower, self.upper)
    }
}

/// Stopping rules of the L-BFGS-B hyper-parameter search. Defaults are SciPy's
/// `minimize(method="L-BFGS-B")` defaults, which scikit-learn uses.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct OptimizerSettings {
    /// Stop when the infinity norm of the projected gradient of `-LML` (in `theta`) is at most
    /// this (SciPy `gtol`, default `1e-5`).
    pub projected_gradient_tolerance: f64,
    /// Stop when the relative reduction of `-LML` in one step is at most this (SciPy `ftol`,
    /// default `1e7 * f64::EPSILON`).
    pub relative_cost_reduction_tolerance: f64,
    /// Iteration cap per start (SciPy `maxiter`, default 15000).
    pub max_iterations: u64,
    /// L-BFGS memory (SciPy `maxcor`, default 10).
    pub memory: usize,
}

impl Default for OptimizerSettings {
    fn default() -> Self {
        Self {
            projected_gradient_tolerance: 1e-5,
            relative_cost_reduction_tolerance: 1e7 * f64::EPSILON,
            max_iterations: 15_000,
            memory: 10,
        }
    }
}

impl OptimizerSettings {
    fn validate(&self) -> Result<(), GpError> {
        let tol_ok = |t: f64| t.is_finite() && t >= 0.0;
        if !tol_ok(self.projected_gradient_tolerance)
            || !tol_ok(self.relative_cost_reduction_tolerance)
        {
            return Err(GpError::InvalidConfig(
                "optimiser tolerances must be finite and >= 0".into(),
            ));
        }
        if self.max_iterations == 0 || self.memory == 0 {
            return Err(GpError::InvalidConfig(
                "optimiser max_iterations and memory must be >= 1".into(),
            ));
        }
        Ok(())
    }
}

/// Everything that defines how a GP is built and fitted (but not its data).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct GpConfig {
    /// ARD or isotropic length scales.
    pub kernel: KernelKind,
    /// The correlation's shape (absent: the squared exponential).
    #[serde(skip_serializing_if = "Smoothness::is_rbf")]
    pub smoothness: Smoothness,
    /// Initial signal variance `c` (scikit-learn `ConstantKernel` value).
    pub signal_variance: f64,
    /// Box for `c`.
    pub signal_variance_bounds: Bounds,
    /// Initial length scale (every dimension for ARD).
    pub length_scale: f64,
    /// Box for every length scale.
    pub length_scale_bounds: Bounds,
    /// Initial white-noise variance (scikit-learn `WhiteKernel` noise level).
    pub noise_variance: f64,
    /// Box for the noise variance.
    pub noise_variance_bounds: Bounds,
    /// scikit-learn `normalize_y`: centre targets and divide by their population std.
    pub normalize_y: bool,
    /// Where `normalize_y` centres (absent: the mean).
    #[serde(skip_serializing_if = "Centre::is_mean")]
    pub centre: Centre,
    /// Extra optimiser starts drawn log-uniformly inside the bounds.
    pub restarts: usize,
    /// Value added to the kernel diagonal (scikit-learn `alpha`), not a hyper-parameter.
    pub alpha: f64,
    /// Largest extra diagonal jitter tried when a factorisation fails.
    pub max_jitter: f64,
    /// L-BFGS-B stopping rules.
    pub optimizer: OptimizerSettings,
    /// Predict from the training set with repeated inputs merged (absent: off), once a quarter
    /// of the observations repeat an earlier input: an input observed `k` times becomes one
    /// input with the mean of its targets and the white noise divided by `k`, the same
    /// posterior in fewer rows (see [`super::GaussianProcess`]). Hyper-parameters are still
    /// fitted, and the likelihood computed, on every observation.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub merge_repeats: bool,
}

impl Default for GpConfig {
    fn default() -> Self {
        Self {
            kernel: KernelKind::Ard,
            smoothness: Smoothness::Rbf,
            signal_variance: 1.0,
            signal_variance_bounds: Bounds::new(1e-5, 1e5),
            length_scale: 1.0,
            length_scale_bounds: Bounds::new(1e-2, 1e2),
            noise_variance: 1e-2,
            noise_variance_bounds: Bounds::new(1e-4, 1e-1),
            normalize_y: true,
            centre: Centre::Mean,
            restarts: 0,
            alpha: 1e-10,
            max_jitter: 1e-4,
            optimizer: OptimizerSettings::default(),
            merge_repeats: false,
        }
    }
}

impl GpConfig {
    /// Check every number is in its domain.
    pub fn validate(&self) -> Result<(), GpError> {
        self.signal_variance_bounds.validate("signal_variance")?;
        self.length_scale_bounds.validate("length_scale")?;
        self.noise_variance_bounds.validate("noise_variance")?;
        for (what, v) in [
            ("signal_variance", self.signal_variance),
            ("length_scale", self.length_scale),
            ("noise_variance", self.noise_variance),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(GpError::InvalidConfig(format!(
                    "initial {what} must be finite and > 0, got {v}"
                )));
            }
        }
        if !(self.alpha.is_finite() && self.alpha >= 0.0) {
            return Err(GpError::InvalidConfig(format!(
                "alpha must be finite and >= 0, got {}",
                self.alpha
            )));
        }
        if !(self.max_jitter.is_finite() && self.max_jitter >= 0.0) {
            return Err(GpError::InvalidConfig(format!(
                "max_jitter must be finite and >= 0, got {}",
                self.max_jitter
            )));
        }
        self.optimizer.validate()
    }

    /// The configured starting hyper-parameters for inputs of dimension `dim`.
    pub fn initial_hyperparameters(&self, dim: usize) -> Hyperparameters {
        Hyperparameters {
            signal_variance: self.signal_variance,
            length_scales: vec![self.length_scale; self.kernel.n_length_scales(dim)],
            noise_variance: self.noise_variance,
        }
    }

    /// Log-space box of `theta` for inputs of dimension `dim`, as `(lower, upper)`.
    pub fn theta_bounds(&self, dim: usize) -> (Vec<f64>, Vec<f64>) {
        let m = self.kernel.n_length_scales(dim);
        let mut lower = Vec::with_capacity(m + 2);
        let mut upper = Vec::with_capacity(m + 2);
        let (lo, hi) = self.signal_variance_bounds.log();
        lower.push(lo);
        upper.push(hi);
        let (lo, hi) = self.length_scale_bounds.log();
        for _ in 0..m {
            lower.push(lo);
            upper.push(hi);
        }
        let (lo, hi) = self.noise_variance_bounds.log();
        lower.push(lo);
        upper.push(hi);
        (lower, upper)
    }
}

/// Fitted (or given) kernel hyper-parameters, in normalised-`y` units for the variances.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Hyperparameters {
    /// Signal variance `c`.
    pub signal_variance: f64,
    /// Length scales: `d` of them for ARD, one for isotropic.
    pub length_scales: Vec<f64>,
    /// White-noise variance.
    pub noise_variance: f64,
}

impl Hyperparameters {
    /// Check positivity, finiteness and the number of length scales.
    pub fn validate(&self, kind: KernelKind, dim: usize) -> Result<(), GpError> {
        let expected = kind.n_length_scales(dim);
        if self.length_scales.len() != expected {
            return Err(GpError::DimensionMismatch {
                what: "length scales",
                expected,
                found: self.length_scales.len(),
            });
        }
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if !positive(self.signal_variance) {
            return Err(GpError::InvalidHyperparameters(format!(
                "signal variance must be finite and > 0, got {}",
                self.signal_variance
            )));
        }
        if !positive(self.noise_variance) {
            return Err(GpError::InvalidHyperparameters(format!(
                "noise variance must be finite and > 0, got {}",
                self.noise_variance
            )));
        }
        if let Some(bad) = self.length_scales.iter().find(|&&l| !positive(l)) {
            return Err(GpError::InvalidHyperparameters(format!(
                "length scales must be finite and > 0, got {bad}"
            )));
        }
        Ok(())
    }

    /// `theta = [ln c, ln l_1, ..., ln l_m, ln s2]` (scikit-learn's order).
    pub fn to_theta(&self) -> Vec<f64> {
        let mut theta = Vec::with_capacity(self.length_scales.len() + 2);
        theta.push(self.signal_variance.ln());
        theta.extend(self.length_scales.iter().map(|l| l.ln()));
        theta.push(self.noise_variance.ln());
        theta
    }

    /// Inverse of [`Self::to_theta`]; `theta` must hold at least two entries.
    pub fn from_theta(theta: &[f64]) -> Self {
        let m = theta.len().saturating_sub(2);
        Self {
            signal_variance: theta[0].exp(),
            length_scales: theta[1..1 + m].iter().map(|t| t.exp()).collect(),
            noise_variance: theta[theta.len() - 1].exp(),
        }
    }

    /// A copy with every value clamped into the config's bounds.
    pub fn clamped(&self, config: &GpConfig) -> Self {
        Self {
            signal_variance: config.signal_variance_bounds.clamp(self.signal_variance),
            length_scales: self
                .length_scales
                .iter()
                .map(|&l| config.length_scale_bounds.clamp(l))
                .collect(),
            noise_variance: config.noise_variance_bounds.clamp(self.noise_variance),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_sklearn_paper_kernel() {
        let c = GpConfig::default();
        assert_eq!(c.signal_variance, 1.0);
        assert_eq!(c.signal_variance_bounds, Bounds::new(1e-5, 1e5));
        assert_eq!(c.length_scale, 1.0);
        assert_eq!(c.length_scale_bounds, Bounds::new(1e-2, 1e2));
        assert_eq!(c.noise_variance, 1e-2);
        assert_eq!(c.noise_variance_bounds, Bounds::new(1e-4, 1e-1));
        assert!(c.normalize_y);
        assert_eq!(c.alpha, 1e-10);
        c.validate().unwrap();
    }

    #[test]
    fn theta_round_trip_and_bounds() {
        let h = Hyperparameters {
            signal_variance: 2.0,
            length_scales: vec![0.5, 3.0],
            noise_variance: 0.01,
        };
        let back = Hyperparameters::from_theta(&h.to_theta());
        assert!((back.signal_variance - 2.0).abs() < 1e-14);
        assert!((back.length_scales[1] - 3.0).abs() < 1e-14);
        assert!((back.noise_variance - 0.01).abs() < 1e-16);
        let (lo, hi) = GpConfig::default().theta_bounds(2);
        assert_eq!(lo.len(), 4);
        assert_eq!(hi[3], 1e-1f64.ln());
        let (lo, _) = GpConfig {
            kernel: KernelKind::Isotropic,
            ..GpConfig::default()
        }
        .theta_bounds(5);
        assert_eq!(lo.len(), 3);
    }

    #[test]
    fn validation_rejects_bad_values() {
        let bad = GpConfig {
            length_scale_bounds: Bounds::new(2.0, 1.0),
            ..GpConfig::default()
        };
        assert!(matches!(bad.validate(), Err(GpError::InvalidConfig(_))));
        let bad = GpConfig {
            alpha: f64::NAN,
            ..GpConfig::default()
        };
        assert!(bad.validate().is_err());
        let h = Hyperparameters {
            signal_variance: 1.0,
            length_scales: vec![1.0],
            noise_variance: 1e-2,
        };
        assert!(matches!(
            h.validate(KernelKind::Ard, 3),
            Err(GpError::DimensionMismatch { .. })
        ));
        let h = Hyperparameters {
            signal_variance: -1.0,
            ..h
        };
        assert!(h.validate(KernelKind::Isotropic, 3).is_err());
    }

    #[test]
    fn config_serde_round_trip() {
        let c = GpConfig {
            kernel: KernelKind::Isotropic,
            restarts: 3,
            ..GpConfig::default()
        };
        let s = serde_json::to_string(&c).unwrap();
        let back: GpConfig = serde_json::from_str(&s).unwrap();
        assert_eq!(back, c);
        // Missing fields take defaults.
        let partial: GpConfig = serde_json::from_str(r#"{"kernel":"Isotropic"}"#).unwrap();
        assert_eq!(partial.kernel, KernelKind::Isotropic);
        assert_eq!(partial.noise_variance, 1e-2);
    }
}

//! The stationary kernel with signal variance and white noise: squared exponential (RBF) or
//! Matérn 5/2.
//!
//! Owns the one place where kernel values are computed:
//! `k(a, b) = c * rho(r2)`, `r2 = sum_k (a_k - b_k)^2 / l_k^2`, with `rho = exp(-r2 / 2)` (RBF) or
//! `(1 + s + s^2 / 3) exp(-s)`, `s = sqrt(5 r2)` (Matérn 5/2), for the signal part and
//! `K_ii = c + s2 + alpha + jitter` for a training diagonal (white noise `s2` only acts on
//! identical training indices, never on cross-covariances, exactly like scikit-learn's
//! `WhiteKernel`). Every caller (Gram rows, cross-kernels, the likelihood) goes through these
//! functions so the same inputs always give the same bits; this file must never reorder that
//! arithmetic, allocate per call, or know about data storage.

use super::{Hyperparameters, Smoothness};

/// Precomputed kernel constants for one set of hyper-parameters.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Kernel {
    signal_variance: f64,
    noise_variance: f64,
    /// `1 / l_k^2` per input dimension (the isotropic scale repeated).
    inv_sq: Vec<f64>,
    smoothness: Smoothness,
}

impl Kernel {
    /// Kernel for inputs of dimension `dim`; `hyper` must already be validated for `dim`
    /// (one length scale, or `dim` of them).
    pub(crate) fn new(hyper: &Hyperparameters, dim: usize, smoothness: Smoothness) -> Self {
        let inv_sq = (0..dim)
            .map(|k| {
                let l = if hyper.length_scales.len() == 1 {
                    hyper.length_scales[0]
                } else {
                    hyper.length_scales[k]
                };
                1.0 / (l * l)
            })
            .collect();
        Self {
            signal_variance: hyper.signal_variance,
            noise_variance: hyper.noise_variance,
            inv_sq,
            smoothness,
        }
    }

    /// Overwrite with `theta = [ln c, ln l.., ln s2]` without allocating (after the first
    /// call); the values are bit-identical to `Kernel::new(&Hyperparameters::from_theta(..))`.
    pub(crate) fn set_from_theta(&mut self, theta: &[f64], dim: usize) {
        let m = theta.len() - 2;
        self.signal_variance = theta[0].exp();
        self.noise_variance = theta[m + 1].exp();
        self.inv_sq.clear();
        for k in 0..dim {
            let l = if m == 1 { theta[1] } else { theta[1 + k] }.exp();
            self.inv_sq.push(1.0 / (l * l));
        }
    }

    /// Signal variance `c`.
    pub(crate) fn signal_variance(&self) -> f64 {
        self.signal_variance
    }

    /// White-noise variance `s2`.
    pub(crate) fn noise_variance(&self) -> f64 {
        self.noise_variance
    }

    /// `1 / l_k^2` per input dimension.
    pub(crate) fn inv_sq(&self) -> &[f64] {
        &self.inv_sq
    }

    /// Scaled squared distance `r2 = sum_k (a_k - b_k)^2 / l_k^2`.
    #[inline]
    pub(crate) fn scaled_sq_dist(&self, a: &[f64], b: &[f64]) -> f64 {
        let mut r2 = 0.0;
        for ((&ak, &bk), &w) in a.iter().zip(b).zip(&self.inv_sq) {
            let t = ak - bk;
            r2 += t * t * w;
        }
        r2
    }

    /// Signal covariance `c * rho(r2)` (no noise: cross-covariance or off-diagonal).
    #[inline]
    pub(crate) fn signal(&self, a: &[f64], b: &[f64]) -> f64 {
        let r2 = self.scaled_sq_dist(a, b);
        match self.smoothness {
            Smoothness::Rbf => self.signal_variance * (-0.5 * r2).exp(),
            Smoothness::Matern52 => {
                let s = (5.0 * r2).sqrt();
                self.signal_variance * ((1.0 + s + s * s / 3.0) * (-s).exp())
            }
        }
    }

    /// `-2 dk/d(r2)` for the pair `(a, b)` whose signal covariance is `signal`: the weight of
    /// `d_k^2 / l_k^2` in `dk/d(ln l_k)`. RBF: the covariance itself; Matérn 5/2:
    /// `c (5/3) (1 + s) exp(-s)`.
    #[inline]
    pub(crate) fn length_scale_weight(&self, a: &[f64], b: &[f64], signal: f64) -> f64 {
        match self.smoothness {
            Smoothness::Rbf => signal,
            Smoothness::Matern52 => {
                let s = (5.0 * self.scaled_sq_dist(a, b)).sqrt();
                self.signal_variance * (5.0 / 3.0) * (1.0 + s) * (-s).exp()
            }
        }
    }

    /// Diagonal entry of the training matrix: `c + s2 + alpha + jitter`, summed left to right.
    #[inline]
    pub(crate) fn diagonal(&self, alpha: f64, jitter: f64) -> f64 {
        self.signal_variance + self.noise_variance + alpha + jitter
    }

    /// Prior variance at a test point: `c` for the latent function, `c + s2` with noise
    /// (scikit-learn's `kernel_.diag`, which includes the `WhiteKernel`).
    #[inline]
    pub(crate) fn prior_variance(&self, include_noise: bool) -> f64 {
        if include_noise {
            self.signal_variance + self.noise_variance
        } else {
            self.signal_variance
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn hyper(ls: Vec<f64>) -> Hyperparameters {
        Hyperparameters {
            signal_variance: 2.0,
            length_scales: ls,
            noise_variance: 0.1,
        }
    }

    #[test]
    fn closed_form_values() {
        let k = Kernel::new(&hyper(vec![0.5]), 2, Smoothness::Rbf);
        let a = [0.0, 0.0];
        let b = [0.5, 0.0];
        // r2 = (0.5 / 0.5)^2 = 1.
        assert!((k.signal(&a, &b) - 2.0 * (-0.5f64).exp()).abs() < 1e-15);
        assert_eq!(k.signal(&a, &a), 2.0);
        assert_eq!(k.signal(&a, &b), k.signal(&b, &a));
        assert_eq!(k.diagonal(1e-10, 0.0), 2.0 + 0.1 + 1e-10);
        assert_eq!(k.prior_variance(false), 2.0);
        assert_eq!(k.prior_variance(true), 2.1);
    }

    #[test]
    fn matern_closed_form_and_length_scale_weight() {
        let k = Kernel::new(&hyper(vec![0.5]), 2, Smoothness::Matern52);
        let (a, b) = ([0.0, 0.0], [0.5, 0.0]);
        // r2 = 1, s = sqrt(5).
        let s = 5f64.sqrt();
        let want = 2.0 * (1.0 + s + 5.0 / 3.0) * (-s).exp();
        assert!((k.signal(&a, &b) - want).abs() < 1e-15);
        assert_eq!(k.signal(&a, &a), 2.0);
        // The weight is -2 dk/d(r2): against a central difference in r2 (moving b along
        // the first axis, r2 = (x / 0.5)^2).
        let at = |x: f64| k.signal(&a, &[x, 0.0]);
        let (x, h) = (0.5, 1e-6);
        let dk_dr2 = (at(x + h) - at(x - h)) / (2.0 * h) / (2.0 * x / 0.25);
        let weight = k.length_scale_weight(&a, &b, k.signal(&a, &b));
        assert!(
            (weight + 2.0 * dk_dr2).abs() < 1e-7,
            "{weight} vs {}",
            -2.0 * dk_dr2
        );
        // RBF: the weight is the covariance itself.
        let rbf = Kernel::new(&hyper(vec![0.5]), 2, Smoothness::Rbf);
        assert_eq!(rbf.length_scale_weight(&a, &b, 0.25), 0.25);
    }

    #[test]
    fn ard_scales_dimensions_separately() {
        let k = Kernel::new(&hyper(vec![1.0, 100.0]), 2, Smoothness::Rbf);
        let a = [0.0, 0.0];
        // Moving along the irrelevant dimension barely changes the covariance.
        let far_irrelevant = [0.0, 1.0];
        let far_relevant = [1.0, 0.0];
        assert!(k.signal(&a, &far_irrelevant) > 1.9998);
        assert!((k.signal(&a, &far_relevant) - 2.0 * (-0.5f64).exp()).abs() < 1e-15);
        assert_eq!(k.inv_sq(), &[1.0, 1e-4]);
    }

    #[test]
    fn set_from_theta_matches_new() {
        for ls in [vec![0.3], vec![0.3, 2.0]] {
            let h = hyper(ls);
            let theta = h.to_theta();
            let via_new = Kernel::new(&Hyperparameters::from_theta(&theta), 2, Smoothness::Rbf);
            let mut k = Kernel::new(&h, 2, Smoothness::Rbf);
            k.set_from_theta(&theta, 2);
            assert_eq!(k, via_new);
            assert_eq!(k.noise_variance(), via_new.noise_variance());
        }
    }
}

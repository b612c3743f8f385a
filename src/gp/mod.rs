//! Gaussian-process regression of one task's trait-reward map `reward = f(y)`.
//!
//! Owns everything GP: the kernel `k(a, b) = c * exp(-0.5 * sum_k (a_k - b_k)^2 / l_k^2) +
//! s2 * [a == b]` (ARD or isotropic RBF times a constant, plus white noise), scikit-learn's
//! `normalize_y=True` target handling, hyper-parameter fitting by maximising the log marginal
//! likelihood with multi-start L-BFGS-B (via the pure-Rust `basin` crate: L-BFGS-B with box
//! bounds, the method scikit-learn uses; `argmin` has no bounded quasi-Newton method), a
//! hand-written row-by-row Cholesky factor whose O(n^2) append is bit-identical to a full
//! refactorisation, batch posterior prediction and serde persistence of data plus
//! hyper-parameters only. The numbers match scikit-learn's `GaussianProcessRegressor(
//! ConstantKernel(1.0, (1e-5, 1e5)) * RBF(1.0, (1e-2, 1e2)) + WhiteKernel(1e-2, (1e-4, 1e-1)),
//! normalize_y=True)` (checked by `tests/numerics/gp_reference.rs` against a committed
//! fixture). This module must never panic on caller input (every failure is a [`GpError`]),
//! never do I/O and never know about tasks, robots or strategies.
//!
//! Files: `config` (settings, hyper-parameters, log-space conversions), `kernel` (the only
//! place kernel values are computed), `cholesky` (factor, append, solves, jitter levels),
//! `likelihood` (LML and gradient), `optimize` (the `basin` adapter, swappable), `model`
//! ([`GaussianProcess`], [`PriorMean`]), `error` ([`GpError`]).

mod batch;
mod cholesky;
mod config;
mod error;
mod kernel;
mod likelihood;
mod model;
mod optimize;

pub use batch::{BatchPosterior, MAX_KEPT_ENTRIES, MAX_KEPT_TOTAL, kept_total};
pub use config::{
    Bounds, Centre, GpConfig, Hyperparameters, KernelKind, OptimizerSettings, Smoothness,
};
pub use error::GpError;
pub use model::{GaussianProcess, PriorMean};

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// The public API end to end: prior-only model, fit, push, predict, persist, restore.
    #[test]
    fn public_api_round_trip() {
        let config = GpConfig::default();
        let prior_only = GaussianProcess::with_hyperparameters(
            &config,
            &DMatrix::zeros(0, 2),
            &[],
            PriorMean::Zero,
            config.initial_hyperparameters(2),
        )
        .unwrap();
        let (m, s) = prior_only.predict_one(&[0.5, 0.5], true).unwrap();
        assert_eq!((m, s), (0.0, (1.0f64 + 1e-2).sqrt()));

        let x = DMatrix::from_fn(12, 2, |i, k| ((i * 7 + k * 3) % 11) as f64 / 10.0);
        let y: Vec<f64> = (0..12)
            .map(|i| (x[(i, 0)] * 4.0).sin() + x[(i, 1)])
            .collect();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut gp =
            GaussianProcess::fit(&config, &x, &y, PriorMean::Zero, None, &mut rng).unwrap();
        gp.push(&[0.3, 0.9], 1.2).unwrap();
        assert_eq!(gp.n_observations(), 13);
        let json = serde_json::to_string(&gp).unwrap();
        let restored: GaussianProcess = serde_json::from_str(&json).unwrap();
        let pts = DMatrix::from_fn(40, 2, |i, k| (i + k) as f64 / 40.0);
        assert_eq!(restored.predict(&pts, true), gp.predict(&pts, true));
    }

    #[test]
    fn tiny_and_degenerate_fits_work() {
        let config = GpConfig::default();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        for n in [1, 2] {
            let x = DMatrix::from_fn(n, 3, |i, k| (i + k) as f64 / 4.0);
            let y: Vec<f64> = (0..n).map(|i| i as f64).collect();
            let gp =
                GaussianProcess::fit(&config, &x, &y, PriorMean::Zero, None, &mut rng).unwrap();
            assert!(gp.log_marginal_likelihood().is_finite());
        }
        // No input dimensions at all: the kernel is a constant plus noise.
        for kernel in [KernelKind::Ard, KernelKind::Isotropic] {
            let cfg = GpConfig {
                kernel,
                ..GpConfig::default()
            };
            let x = DMatrix::zeros(5, 0);
            let gp = GaussianProcess::fit(
                &cfg,
                &x,
                &[1.0, 2.0, 1.5, 1.2, 1.8],
                PriorMean::Zero,
                None,
                &mut rng,
            )
            .unwrap();
            let (m, s) = gp.predict_one(&[], true).unwrap();
            assert!(m.is_finite() && s > 0.0);
        }
    }
}

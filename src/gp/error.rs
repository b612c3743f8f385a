//! Typed errors of the Gaussian-process module.
//!
//! Owns [`GpError`], the single error type every fallible `gp` function returns. Each variant
//! names what was wrong (which input, which index, which dimension) so callers can report it
//! without string matching. This file must never hold logic beyond formatting: validation
//! lives next to the data it checks, and nothing in `gp` panics on bad input; it returns one of
//! these variants instead.

use thiserror::Error;

/// Everything that can go wrong when building, updating or querying a [`super::GaussianProcess`].
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GpError {
    /// Two sizes that must agree do not (points vs. input dimension, `x` rows vs. `y` length,
    /// number of length scales vs. kernel kind, ...).
    #[error("dimension mismatch in {what}: expected {expected}, found {found}")]
    DimensionMismatch {
        /// Which quantity was checked.
        what: &'static str,
        /// The size that was required.
        expected: usize,
        /// The size that was given.
        found: usize,
    },
    /// An input contained NaN or an infinity.
    #[error("non-finite value in {what} at index {index}")]
    NonFinite {
        /// Which input held the value.
        what: &'static str,
        /// Flat index of the first offending value (row-major for matrices).
        index: usize,
    },
    /// The operation needs at least one observation.
    #[error("{what} needs at least one observation")]
    EmptyData {
        /// The operation that was refused.
        what: &'static str,
    },
    /// A configuration value is out of its domain (non-positive bound, inverted bounds, ...).
    #[error("invalid GP configuration: {0}")]
    InvalidConfig(String),
    /// A hyper-parameter is non-positive or non-finite.
    #[error("invalid GP hyper-parameters: {0}")]
    InvalidHyperparameters(String),
    /// The kernel matrix could not be Cholesky-factorised, even after adding the largest
    /// allowed diagonal jitter.
    #[error(
        "kernel matrix of {n} observations is not positive definite (largest jitter tried: {max_jitter:e})"
    )]
    NotPositiveDefinite {
        /// Number of observations in the matrix.
        n: usize,
        /// Largest jitter that was tried.
        max_jitter: f64,
    },
    /// No optimiser start produced a finite log marginal likelihood.
    #[error("hyper-parameter optimisation failed: {0}")]
    Optimization(String),
    /// The work was cancelled (see [`crate::cancel`]).
    #[error("{0}")]
    Cancelled(#[from] crate::cancel::Cancelled),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_the_problem() {
        let e = GpError::DimensionMismatch {
            what: "pushed point",
            expected: 3,
            found: 2,
        };
        assert_eq!(
            e.to_string(),
            "dimension mismatch in pushed point: expected 3, found 2"
        );
        let e = GpError::NonFinite {
            what: "targets",
            index: 4,
        };
        assert_eq!(e.to_string(), "non-finite value in targets at index 4");
        let e = GpError::NotPositiveDefinite {
            n: 5,
            max_jitter: 1e-4,
        };
        assert!(e.to_string().contains("1e-4"), "{e}");
    }
}

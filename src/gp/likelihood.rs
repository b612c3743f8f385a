//! Log marginal likelihood (LML) of the GP and its analytic gradient in log-parameters.
//!
//! Owns the objective the optimiser maximises. With `K = c R + (s2 + alpha) I` (`R` the unit
//! RBF correlation) and normalised targets `y`:
//! `LML = -1/2 y^T K^-1 y - sum_i ln L_ii - n/2 ln(2 pi)` (scikit-learn's value, in
//! normalised-`y` units), and with `a = K^-1 y`, `W = a a^T - K^-1`,
//! `dLML/dtheta_p = 1/2 tr(W dK/dtheta_p)` where
//! `dK/dln c = c R`, `dK/dln l_k = c R o (x_ik - x_jk)^2 / l_k^2` (ARD; the sum over `k` for
//! isotropic) and `dK/dln s2 = s2 I`. `K^-1` is formed once per evaluation from the factor
//! (`L^-1`, then `L^-T L^-1`), all in a reusable [`LmlWorkspace`]. This file must never
//! allocate per evaluation once the workspace is warm, never add jitter (a failed
//! factorisation is an infinitely bad point, `-inf`, as in scikit-learn) and never mutate the
//! data it is given.

use super::cholesky::{PackedCholesky, dot, row_start};
use super::kernel::Kernel;
use super::{KernelKind, Smoothness};

/// `ln(2 pi)`.
const LN_2PI: f64 = 1.837_877_066_409_345_5;

/// The fixed data the LML is evaluated on (inputs row-major, normalised targets).
#[derive(Debug, Clone, Copy)]
pub(crate) struct LmlData<'a> {
    /// `n x dim` inputs, row-major.
    pub x: &'a [f64],
    /// Normalised (residual) targets, length `n`.
    pub y: &'a [f64],
    /// Input dimension.
    pub dim: usize,
    /// Kernel kind (decides the number of length scales).
    pub kind: KernelKind,
    /// The correlation's shape.
    pub smoothness: Smoothness,
    /// scikit-learn `alpha` added to the diagonal.
    pub alpha: f64,
}

impl LmlData<'_> {
    /// Number of observations.
    pub(crate) fn n(&self) -> usize {
        self.y.len()
    }

    /// Number of entries of `theta`.
    pub(crate) fn n_params(&self) -> usize {
        self.kind.n_length_scales(self.dim) + 2
    }

    #[inline]
    fn point(&self, i: usize) -> &[f64] {
        &self.x[i * self.dim..(i + 1) * self.dim]
    }
}

/// Scratch buffers reused across LML evaluations.
#[derive(Debug, Default)]
pub(crate) struct LmlWorkspace {
    kernel: Option<Kernel>,
    /// Packed lower signal part `c R`.
    signal: Vec<f64>,
    chol: PackedCholesky,
    /// `K^-1 y`.
    a: Vec<f64>,
    /// `L^-1` column by column (packed upper rows of `L^-T`).
    linv_t: Vec<f64>,
    /// Packed lower `K^-1`.
    kinv: Vec<f64>,
}

impl LmlWorkspace {
    /// An empty workspace; buffers grow on first use.
    pub(crate) fn new() -> Self {
        Self::default()
    }
}

/// Offset of row `j` in packed upper row-major storage of an `n x n` matrix.
#[inline]
fn upper_row_start(j: usize, n: usize) -> usize {
    j * n - j * j.saturating_sub(1) / 2
}

/// LML at `theta = [ln c, ln l.., ln s2]`; writes `dLML/dtheta` into `grad` when given.
/// Returns `-inf` (and a zero gradient) if the kernel matrix is not positive definite.
pub(crate) fn log_marginal_likelihood(
    data: &LmlData<'_>,
    theta: &[f64],
    ws: &mut LmlWorkspace,
    grad: Option<&mut [f64]>,
) -> f64 {
    let n = data.n();
    let dim = data.dim;
    debug_assert_eq!(theta.len(), data.n_params());
    let kernel = ws.kernel.get_or_insert_with(|| {
        Kernel::new(
            &super::Hyperparameters::from_theta(theta),
            dim,
            data.smoothness,
        )
    });
    kernel.set_from_theta(theta, dim);
    let c = kernel.signal_variance();
    let diag = kernel.diagonal(data.alpha, 0.0);

    // Signal part c R, packed lower.
    ws.signal.clear();
    ws.signal.reserve(row_start(n));
    for i in 0..n {
        let xi = data.point(i);
        for j in 0..i {
            ws.signal.push(kernel.signal(xi, data.point(j)));
        }
        ws.signal.push(c);
    }
    let signal = &ws.signal;
    let factored = ws.chol.refactor_with(n, |packed| {
        packed.copy_from_slice(signal);
        for i in 0..n {
            packed[row_start(i) + i] = diag;
        }
    });
    if factored.is_err() {
        if let Some(g) = grad {
            g.fill(0.0);
        }
        return f64::NEG_INFINITY;
    }
    ws.a.clear();
    ws.a.extend_from_slice(data.y);
    ws.chol.solve_lower(&mut ws.a);
    ws.chol.solve_upper(&mut ws.a);
    let lml = -0.5 * dot(data.y, &ws.a) - ws.chol.half_log_det() - 0.5 * n as f64 * LN_2PI;

    let Some(grad) = grad else {
        return lml;
    };
    if !lml.is_finite() {
        grad.fill(0.0);
        return lml;
    }
    inverse_from_factor(&ws.chol, &mut ws.linv_t, &mut ws.kinv);

    let m = grad.len() - 2;
    grad.fill(0.0);
    let inv_sq = kernel.inv_sq();
    let noise = kernel.noise_variance();
    let a = &ws.a;
    let mut g_c = 0.0;
    let mut g_noise = 0.0;
    for (i, &ai) in a.iter().enumerate() {
        let row = row_start(i);
        let xi = data.point(i);
        let kinv_row = &ws.kinv[row..row + i + 1];
        let signal_row = &ws.signal[row..row + i];
        // Off-diagonal pairs count twice in the trace, cancelling the 1/2.
        for (j, ((&aj, &kinv), &sig)) in a[..i].iter().zip(kinv_row).zip(signal_row).enumerate() {
            let pair = ai * aj - kinv;
            g_c += pair * sig;
            let xj = data.point(j);
            let kw = pair * kernel.length_scale_weight(xi, xj, sig);
            if m == 1 {
                let mut r2 = 0.0;
                for ((&p, &q), &w) in xi.iter().zip(xj).zip(inv_sq) {
                    let t = p - q;
                    r2 += t * t * w;
                }
                grad[1] += kw * r2;
            } else {
                for (((g, &p), &q), &w) in grad[1..].iter_mut().zip(xi).zip(xj).zip(inv_sq) {
                    let t = p - q;
                    *g += kw * (t * t * w);
                }
            }
        }
        let w = ai * ai - kinv_row[i];
        g_c += 0.5 * w * c;
        g_noise += 0.5 * w * noise;
    }
    grad[0] = g_c;
    grad[m + 1] = g_noise;
    lml
}

/// `K^-1 = L^-T L^-1` from the factor, packed lower into `kinv`; `linv_t` is scratch holding
/// the columns of `L^-1` (packed upper rows of `L^-T`).
fn inverse_from_factor(chol: &PackedCholesky, linv_t: &mut Vec<f64>, kinv: &mut Vec<f64>) {
    let n = chol.n();
    linv_t.clear();
    linv_t.resize(n * (n + 1) / 2, 0.0);
    // Column j of L^-1: x_j = 1/L_jj, x_i = -(sum_{k=j}^{i-1} L_ik x_k) / L_ii.
    for j in 0..n {
        let start = upper_row_start(j, n);
        let col = &mut linv_t[start..start + (n - j)];
        col[0] = 1.0 / chol.row(j)[j];
        for i in j + 1..n {
            let li = chol.row(i);
            let s = dot(&li[j..i], &col[..i - j]);
            col[i - j] = -s / li[i];
        }
    }
    // K^-1_ab = sum_{i >= a} Linv_ia Linv_ib for a >= b.
    kinv.clear();
    kinv.reserve(row_start(n));
    for a_idx in 0..n {
        let ua = &linv_t[upper_row_start(a_idx, n)..upper_row_start(a_idx, n) + (n - a_idx)];
        for b_idx in 0..=a_idx {
            let ub = &linv_t[upper_row_start(b_idx, n)..upper_row_start(b_idx, n) + (n - b_idx)];
            kinv.push(dot(ua, &ub[a_idx - b_idx..]));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gp::Hyperparameters;
    use nalgebra::{DMatrix, DVector};
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn dataset(n: usize, dim: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let x: Vec<f64> = (0..n * dim).map(|_| rng.random::<f64>()).collect();
        let y: Vec<f64> = (0..n)
            .map(|i| {
                let p = &x[i * dim..(i + 1) * dim];
                (3.0 * p[0]).sin() + p.iter().sum::<f64>() + 0.1 * (rng.random::<f64>() - 0.5)
            })
            .collect();
        let mean = y.iter().sum::<f64>() / n as f64;
        let sd = (y.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        (x, y.iter().map(|v| (v - mean) / sd).collect())
    }

    /// Dense reference LML with nalgebra.
    fn dense_lml(data: &LmlData<'_>, theta: &[f64]) -> f64 {
        let n = data.n();
        let k = Kernel::new(
            &Hyperparameters::from_theta(theta),
            data.dim,
            data.smoothness,
        );
        let km = DMatrix::from_fn(n, n, |i, j| {
            if i == j {
                k.diagonal(data.alpha, 0.0)
            } else {
                k.signal(data.point(i), data.point(j))
            }
        });
        let y = DVector::from_column_slice(data.y);
        let chol = km.cholesky().unwrap();
        let a = chol.solve(&y);
        -0.5 * y.dot(&a) - 0.5 * chol.determinant().ln() - 0.5 * n as f64 * LN_2PI
    }

    #[test]
    fn upper_offsets() {
        let n = 5;
        let mut expected = 0;
        for j in 0..n {
            assert_eq!(upper_row_start(j, n), expected);
            expected += n - j;
        }
    }

    #[test]
    fn single_point_closed_form() {
        let y = [0.7];
        let data = LmlData {
            x: &[0.2, 0.4],
            y: &y,
            dim: 2,
            kind: KernelKind::Isotropic,
            smoothness: Smoothness::Rbf,
            alpha: 1e-10,
        };
        let theta = [2.0f64.ln(), 0.5f64.ln(), 0.1f64.ln()];
        let mut ws = LmlWorkspace::new();
        let mut g = [0.0; 3];
        let lml = log_marginal_likelihood(&data, &theta, &mut ws, Some(&mut g));
        let kv: f64 = 2.0 + 0.1 + 1e-10;
        let expected = -0.5 * 0.49 / kv - 0.5 * kv.ln() - 0.5 * LN_2PI;
        assert!((lml - expected).abs() < 1e-14);
        // d/dln c = 1/2 (a^2 - 1/K) c with a = y/K; length scale has no effect on one point.
        let w = (0.7 / kv).powi(2) - 1.0 / kv;
        assert!((g[0] - 0.5 * w * 2.0).abs() < 1e-14);
        assert_eq!(g[1], 0.0);
        assert!((g[2] - 0.5 * w * 0.1).abs() < 1e-14);
    }

    #[test]
    fn matches_dense_reference() {
        let (x, y) = dataset(25, 3, 1);
        for (kind, smoothness) in [
            (KernelKind::Ard, Smoothness::Rbf),
            (KernelKind::Isotropic, Smoothness::Rbf),
            (KernelKind::Ard, Smoothness::Matern52),
            (KernelKind::Isotropic, Smoothness::Matern52),
        ] {
            let data = LmlData {
                x: &x,
                y: &y,
                dim: 3,
                kind,
                smoothness,
                alpha: 1e-10,
            };
            let theta: Vec<f64> = match kind {
                KernelKind::Ard => vec![0.3, -1.0, 0.2, 1.5, -4.0],
                KernelKind::Isotropic => vec![0.3, -0.7, -4.0],
            };
            let mut ws = LmlWorkspace::new();
            let ours = log_marginal_likelihood(&data, &theta, &mut ws, None);
            let reference = dense_lml(&data, &theta);
            assert!((ours - reference).abs() < 1e-9 * reference.abs().max(1.0));
        }
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let (x, y) = dataset(30, 3, 2);
        for (kind, smoothness) in [
            (KernelKind::Ard, Smoothness::Rbf),
            (KernelKind::Isotropic, Smoothness::Rbf),
            (KernelKind::Ard, Smoothness::Matern52),
            (KernelKind::Isotropic, Smoothness::Matern52),
        ] {
            let data = LmlData {
                x: &x,
                y: &y,
                dim: 3,
                kind,
                smoothness,
                alpha: 1e-10,
            };
            let theta: Vec<f64> = match kind {
                KernelKind::Ard => vec![0.4, -1.2, 0.1, 2.0, -3.5],
                KernelKind::Isotropic => vec![-0.2, -0.9, -5.0],
            };
            let mut ws = LmlWorkspace::new();
            let mut g = vec![0.0; theta.len()];
            log_marginal_likelihood(&data, &theta, &mut ws, Some(&mut g));
            let h = 1e-5;
            for p in 0..theta.len() {
                let mut tp = theta.clone();
                tp[p] += h;
                let up = log_marginal_likelihood(&data, &tp, &mut ws, None);
                tp[p] -= 2.0 * h;
                let down = log_marginal_likelihood(&data, &tp, &mut ws, None);
                let fd = (up - down) / (2.0 * h);
                let rel = (fd - g[p]).abs() / g[p].abs().max(1e-2);
                assert!(
                    rel < 1e-6,
                    "{kind:?} {smoothness:?} p={p}: analytic {} vs fd {fd}",
                    g[p]
                );
            }
        }
    }

    #[test]
    fn inverse_is_correct() {
        let (x, y) = dataset(15, 2, 3);
        let data = LmlData {
            x: &x,
            y: &y,
            dim: 2,
            kind: KernelKind::Ard,
            smoothness: Smoothness::Rbf,
            alpha: 1e-10,
        };
        let theta = [0.0, -1.0, -0.5, -3.0];
        let mut ws = LmlWorkspace::new();
        let mut g = vec![0.0; 4];
        log_marginal_likelihood(&data, &theta, &mut ws, Some(&mut g));
        let n = 15;
        let k = Kernel::new(&Hyperparameters::from_theta(&theta), 2, Smoothness::Rbf);
        let km = DMatrix::from_fn(n, n, |i, j| {
            if i == j {
                k.diagonal(1e-10, 0.0)
            } else {
                k.signal(data.point(i), data.point(j))
            }
        });
        let inv = km.try_inverse().unwrap();
        for i in 0..n {
            for j in 0..=i {
                assert!((ws.kinv[row_start(i) + j] - inv[(i, j)]).abs() < 1e-8);
            }
        }
    }

    #[test]
    fn not_positive_definite_is_minus_infinity() {
        // Two identical points, no noise and no alpha: singular.
        let y = [1.0, -1.0];
        let data = LmlData {
            x: &[0.5, 0.5],
            y: &y,
            dim: 1,
            kind: KernelKind::Isotropic,
            smoothness: Smoothness::Rbf,
            alpha: 0.0,
        };
        let mut ws = LmlWorkspace::new();
        let mut g = vec![1.0; 3];
        let lml = log_marginal_likelihood(&data, &[0.0, 0.0, -800.0], &mut ws, Some(&mut g));
        assert_eq!(lml, f64::NEG_INFINITY);
        assert_eq!(g, vec![0.0; 3]);
    }
}

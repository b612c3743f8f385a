//! The posterior over one batch of points asked for again and again (the species box that
//! every exact allocation search prices), kept between queries and brought up to date
//! incrementally.
//!
//! With `L` the training factor and `k*_p` the cross-covariances of point `p`, the posterior
//! needs `v_p = L^-1 k*_p`: `var_p = c - |v_p|^2` and, with `b = L^-1 z` (`z` the normalised
//! residuals), `k*_p^T K^-1 z = v_p^T b`. Row `i` of `V = [v_p]` depends only on the training
//! inputs `0..=i`, the kernel and the jitter (the factor's rows are a function of those, see
//! `cholesky`), so after `push` only the new rows are solved: `O(n)` per point instead of
//! `O(n^2)`. Every row is computed by the same forward substitution, in the same order, whether
//! it is solved with all the others or appended later, and the sums over rows run in row order:
//! a query answered from a kept batch gives the same bits as one answered from scratch, so what a
//! search finds never depends on what was asked before (a restarted engine proposes the same).
//! A kept batch is used only after checking that the model it was solved for is a prefix of
//! this one (same configuration, hyper-parameters, jitter and the same leading inputs) and that
//! the points are the same: any other model (a refit, a clone that took other data) recomputes.

use super::model::{GaussianProcess, PriorMean};
use super::{GpConfig, GpError, Hyperparameters};
use std::sync::atomic::{AtomicUsize, Ordering};

use crate::cancel::{self, Cancelled};

/// Points per tile: tiles are solved in parallel, and a point's arithmetic does not depend on
/// the tile it is in.
const TILE: usize = 64;

/// Training rows solved between cancellation checks.
const SOLVE_BLOCK: usize = 32;

/// Largest `observations x points` kept for one model (16 MiB of solved rows); larger batches
/// are answered by [`GaussianProcess::predict`] (a choice made from the sizes alone, so the
/// same query always takes the same arithmetic).
pub const MAX_KEPT_ENTRIES: usize = 1 << 21;

/// Largest number of solved entries kept by the whole process (512 MiB): past it, batches are
/// answered the same way without being kept, until kept ones are dropped.
pub const MAX_KEPT_TOTAL: usize = 1 << 26;

/// Entries held by every kept batch of the process (see [`BatchPosterior::counted`]).
static KEPT_TOTAL: AtomicUsize = AtomicUsize::new(0);

/// Entries the kept batches of the process hold now.
pub fn kept_total() -> usize {
    KEPT_TOTAL.load(Ordering::Relaxed)
}

/// What the solved rows of a kept batch were computed from (besides the leading inputs).
#[derive(Debug, Clone)]
struct ModelKey {
    config: GpConfig,
    hyper: Hyperparameters,
    jitter: f64,
    dim: usize,
}

impl ModelKey {
    fn of(gp: &GaussianProcess) -> Self {
        ModelKey {
            config: gp.config().clone(),
            hyper: gp.hyperparameters().clone(),
            jitter: gp.jitter(),
            dim: gp.dim(),
        }
    }

    /// Whether `gp` has these settings (compared in place: nothing is copied per query).
    fn matches(&self, gp: &GaussianProcess) -> bool {
        self.config == *gp.config()
            && self.hyper == *gp.hyperparameters()
            && self.jitter == gp.jitter()
            && self.dim == gp.dim()
    }
}

/// The prior mean's values at the batch, with what they were computed from.
#[derive(Debug, Clone)]
enum PriorKey {
    Zero,
    Constant(f64),
    Gp(Box<GpPriorKey>),
}

/// What a demonstration prior's values are computed from.
#[derive(Debug, Clone)]
struct GpPriorKey {
    key: ModelKey,
    x: Vec<f64>,
    y: Vec<f64>,
    prior: PriorKey,
}

impl PriorKey {
    fn of(prior: &PriorMean) -> Self {
        match prior {
            PriorMean::Zero => PriorKey::Zero,
            PriorMean::Constant(v) => PriorKey::Constant(*v),
            PriorMean::Gp(gp) => PriorKey::Gp(Box::new(GpPriorKey {
                key: ModelKey::of(gp),
                x: gp.inputs().to_vec(),
                y: gp.y_train().to_vec(),
                prior: PriorKey::of(gp.prior_mean()),
            })),
        }
    }

    /// Whether `prior` is the one this key was made of (compared in place).
    fn matches(&self, prior: &PriorMean) -> bool {
        match (self, prior) {
            (PriorKey::Zero, PriorMean::Zero) => true,
            (PriorKey::Constant(a), PriorMean::Constant(b)) => a == b,
            (PriorKey::Gp(key), PriorMean::Gp(gp)) => {
                key.key.matches(gp)
                    && key.x == gp.inputs()
                    && key.y == gp.y_train()
                    && key.prior.matches(gp.prior_mean())
            }
            _ => false,
        }
    }
}

/// A batch of points and its solved rows `V` (see the module docs).
#[derive(Debug)]
pub struct BatchPosterior {
    key: ModelKey,
    /// Training inputs of the rows solved (`rows x dim`, checked as a prefix of the model's).
    x: Vec<f64>,
    /// The batch (`count x dim`, row-major).
    points: Vec<f64>,
    count: usize,
    /// Per tile of [`TILE`] points: rows `0..rows` of `V`, row-major (`rows x width`).
    tiles: Vec<Vec<f64>>,
    prior: (PriorKey, Vec<f64>),
    /// Entries this batch has added to the process's count ([`kept_total`]).
    counted: usize,
}

impl BatchPosterior {
    /// Entries of `V` held.
    pub fn entries(&self) -> usize {
        self.tiles.iter().map(Vec::len).sum()
    }

    /// Training rows of `V` solved.
    fn rows(&self) -> usize {
        self.entries().checked_div(self.count).unwrap_or(0)
    }

    /// Counts this batch's entries in the process's total if they fit in [`MAX_KEPT_TOTAL`];
    /// `None` (the batch dropped) if not.
    fn keep(mut self) -> Option<Self> {
        let entries = self.entries();
        let grow = entries.saturating_sub(self.counted);
        let total = KEPT_TOTAL.fetch_add(grow, Ordering::Relaxed) + grow;
        self.counted += grow;
        if total > MAX_KEPT_TOTAL {
            return None;
        }
        Some(self)
    }
}

impl Clone for BatchPosterior {
    /// A copy, which counts nothing in the process's total until it is kept itself.
    fn clone(&self) -> Self {
        BatchPosterior {
            key: self.key.clone(),
            x: self.x.clone(),
            points: self.points.clone(),
            count: self.count,
            tiles: self.tiles.clone(),
            prior: self.prior.clone(),
            counted: 0,
        }
    }
}

impl Drop for BatchPosterior {
    fn drop(&mut self) {
        KEPT_TOTAL.fetch_sub(self.counted, Ordering::Relaxed);
    }
}

impl GaussianProcess {
    /// [`Self::predict`] of a batch that is asked for again (e.g. the same allocation rows at
    /// every proposal): `kept` holds what the previous query of this batch solved, is brought up
    /// to date (or rebuilt when it belongs to another model or batch) and is left holding this
    /// query's (`None` when the process keeps [`MAX_KEPT_TOTAL`] entries already). The result
    /// does not depend on `kept`: same bits from scratch or kept. It equals [`Self::predict`]
    /// up to rounding (the batch path sums in its own order), and is [`Self::predict`]'s for
    /// batches of more than [`MAX_KEPT_ENTRIES`] solved entries.
    pub fn predict_kept(
        &self,
        points: &nalgebra::DMatrix<f64>,
        include_noise: bool,
        kept: &mut Option<BatchPosterior>,
    ) -> Result<(Vec<f64>, Vec<f64>), GpError> {
        self.check_points(points)?;
        let flat = super::model::flatten(points, "prediction points")?;
        let count = points.nrows();
        let n = self.n_observations();
        if n.saturating_mul(count) > MAX_KEPT_ENTRIES {
            *kept = None;
            return self.predict(points, include_noise);
        }
        let reusable = kept.take().filter(|b| {
            b.key.matches(self)
                && b.count == count
                && b.points == flat
                && b.rows() <= n
                && b.x == self.inputs()[..b.rows() * self.dim()]
        });
        let mut batch = match reusable {
            Some(batch) => batch,
            None => BatchPosterior {
                key: ModelKey::of(self),
                x: Vec::new(),
                tiles: vec![Vec::new(); count.div_ceil(TILE)],
                points: flat,
                count,
                prior: (PriorKey::Zero, Vec::new()),
                counted: 0,
            },
        };
        let from = batch.rows();
        self.extend_rows(&mut batch, from)?;
        // The inputs held are a prefix of the model's: only the new rows' are appended.
        batch
            .x
            .extend_from_slice(&self.inputs()[from * self.dim()..]);
        if !batch.prior.0.matches(self.prior_mean()) || batch.prior.1.len() != count {
            let values = self.prior_mean().values(&batch.points, count)?;
            batch.prior = (PriorKey::of(self.prior_mean()), values);
        }
        // b = L^-1 z, then per point v^T b and |v|^2, summed in row order.
        let mut b = self.normalised_targets();
        self.factor_ref().solve_lower(&mut b);
        let mut mean = Vec::with_capacity(count);
        let mut std = Vec::with_capacity(count);
        let mut acc = vec![0.0; TILE];
        let mut sq = vec![0.0; TILE];
        for (t, tile) in batch.tiles.iter().enumerate() {
            let width = tile_width(count, t);
            let (acc, sq) = (&mut acc[..width], &mut sq[..width]);
            acc.fill(0.0);
            sq.fill(0.0);
            // Every tile holds at least one point.
            for (row, &bi) in tile.chunks_exact(width).zip(&b) {
                for ((a, s), &v) in acc.iter_mut().zip(sq.iter_mut()).zip(row) {
                    *a += v * bi;
                    *s += v * v;
                }
            }
            for p in 0..width {
                let (m, s) = self.finish(
                    acc[p],
                    batch.prior.1[t * TILE + p],
                    Some((sq[p], include_noise)),
                );
                mean.push(m);
                std.push(s);
            }
        }
        super::model::check_finite(&mean, "predicted means", 0)?;
        super::model::check_finite(&std, "predicted standard deviations", 0)?;
        debug_assert_eq!(batch.entries(), n * count);
        *kept = batch.keep();
        Ok((mean, std))
    }

    /// Solves rows `from..n` of `V` for every tile of `batch` (tiles in parallel, each under the
    /// caller's cancellation token).
    fn extend_rows(&self, batch: &mut BatchPosterior, from: usize) -> Result<(), Cancelled> {
        use rayon::prelude::*;
        let n = self.n_observations();
        if from >= n {
            return Ok(());
        }
        let dim = self.dim();
        let count = batch.count;
        let token = cancel::current();
        let points = &batch.points;
        batch
            .tiles
            .par_iter_mut()
            .enumerate()
            .try_for_each(|(t, tile)| {
                let width = tile_width(count, t);
                let tile_points = &points[t * TILE * dim..(t * TILE + width) * dim];
                cancel::within(token.as_ref(), || {
                    self.solve_tile_rows(tile_points, width, tile, from, n)
                })
            })
    }

    /// Appends rows `from..n` of `V` for the `width` points of one tile: the cross-kernel rows,
    /// then forward substitution ([`PackedCholesky::solve_lower_rows`], the operations of a
    /// from-scratch solve for every row), a block of rows between cancellation checks.
    fn solve_tile_rows(
        &self,
        points: &[f64],
        width: usize,
        tile: &mut Vec<f64>,
        from: usize,
        n: usize,
    ) -> Result<(), Cancelled> {
        let dim = self.dim();
        let x = self.inputs();
        let kernel = self.kernel_ref();
        tile.reserve((n - from) * width);
        for i in from..n {
            let xi = &x[i * dim..(i + 1) * dim];
            tile.extend((0..width).map(|p| kernel.signal(xi, &points[p * dim..(p + 1) * dim])));
        }
        let mut i = from;
        while i < n {
            cancel::check()?;
            let end = (i + SOLVE_BLOCK).min(n);
            self.factor_ref().solve_lower_rows(tile, width, i..end);
            i = end;
        }
        Ok(())
    }
}

/// Points in tile `t` of a batch of `count`.
fn tile_width(count: usize, t: usize) -> usize {
    count.saturating_sub(t * TILE).min(TILE)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use crate::gp::{Centre, KernelKind, Smoothness};

    fn data(n: usize, dim: usize, seed: u64) -> (DMatrix<f64>, Vec<f64>) {
        use rand::RngExt;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let x = DMatrix::<f64>::from_fn(n, dim, |_, _| rng.random_range(0.0..1.0));
        let y = (0..n)
            .map(|i| (x[(i, 0)] * 5.0).sin() + x.row(i).sum() + rng.random_range(-0.1..0.1f64))
            .collect();
        (x, y)
    }

    fn config() -> GpConfig {
        GpConfig {
            kernel: KernelKind::Ard,
            smoothness: Smoothness::Matern52,
            centre: Centre::Min,
            ..GpConfig::default()
        }
    }

    fn model(x: &DMatrix<f64>, y: &[f64], prior: PriorMean) -> GaussianProcess {
        let config = config();
        let mut hyper = config.initial_hyperparameters(x.ncols());
        hyper.length_scales = vec![0.3; x.ncols()];
        GaussianProcess::with_hyperparameters(&config, x, y, prior, hyper).unwrap()
    }

    fn grid(count: usize, dim: usize) -> DMatrix<f64> {
        DMatrix::from_fn(count, dim, |i, k| ((i * (k + 3) + k) % 17) as f64 / 16.0)
    }

    /// Kept and from scratch give the same bits after pushes, for batches across tile edges,
    /// and both agree with the plain prediction to rounding.
    #[test]
    fn a_kept_batch_gives_the_bits_of_a_fresh_one() {
        let dim = 3;
        let (x, y) = data(90, dim, 7);
        for count in [1, 63, 64, 65, 200] {
            let points = grid(count, dim);
            let mut gp = model(&x.rows(0, 70).into_owned(), &y[..70], PriorMean::Zero);
            let mut kept = None;
            for (i, &yi) in y.iter().enumerate().skip(70) {
                for include_noise in [false, true] {
                    let warm = gp.predict_kept(&points, include_noise, &mut kept).unwrap();
                    let cold = gp.predict_kept(&points, include_noise, &mut None).unwrap();
                    assert_eq!(warm, cold, "count {count}, n {i}");
                    let plain = gp.predict(&points, include_noise).unwrap();
                    for p in 0..count {
                        assert!((warm.0[p] - plain.0[p]).abs() < 1e-9 * (1.0 + plain.0[p].abs()));
                        assert!((warm.1[p] - plain.1[p]).abs() < 1e-7);
                    }
                }
                assert_eq!(kept.as_ref().unwrap().entries(), i * count);
                let point: Vec<f64> = x.row(i).iter().copied().collect();
                gp.push(&point, yi).unwrap();
            }
        }
    }

    /// A kept batch of another model (other hyper-parameters, other data at the same size, a
    /// clone that took other points) or of other points is not used.
    #[test]
    fn a_kept_batch_of_another_model_or_batch_is_recomputed() {
        let dim = 2;
        let (x, y) = data(40, dim, 3);
        let points = grid(100, dim);
        let gp = model(&x, &y, PriorMean::Zero);
        let fresh = |gp: &GaussianProcess, points: &DMatrix<f64>| {
            gp.predict_kept(points, false, &mut None).unwrap()
        };
        let mut kept = None;
        gp.predict_kept(&points, false, &mut kept).unwrap();

        // Other hyper-parameters, same data.
        let config = config();
        let mut hyper = config.initial_hyperparameters(dim);
        hyper.length_scales = vec![0.5, 0.2];
        let other =
            GaussianProcess::with_hyperparameters(&config, &x, &y, PriorMean::Zero, hyper).unwrap();
        let mut k = kept.clone();
        assert_eq!(
            other.predict_kept(&points, false, &mut k).unwrap(),
            fresh(&other, &points)
        );

        // Two clones of one model take different points; the batch kept by one is not used by
        // the other.
        let (mut a, mut b) = (gp.clone(), gp.clone());
        a.push(&[0.1, 0.9], 1.0).unwrap();
        b.push(&[0.8, 0.2], -1.0).unwrap();
        let mut k = kept.clone();
        a.predict_kept(&points, false, &mut k).unwrap();
        assert_eq!(
            b.predict_kept(&points, false, &mut k).unwrap(),
            fresh(&b, &points)
        );

        // Other points.
        let shifted = points.map(|v| v * 0.5);
        let mut k = kept.clone();
        assert_eq!(
            gp.predict_kept(&shifted, false, &mut k).unwrap(),
            fresh(&gp, &shifted)
        );
        // A prior mean changes the values, not the solved rows.
        let prior = PriorMean::Constant(2.0);
        let with_prior = model(&x, &y, prior);
        let mut k = kept.clone();
        assert_eq!(
            with_prior.predict_kept(&points, false, &mut k).unwrap(),
            fresh(&with_prior, &points)
        );
    }

    /// The prior-only model and a demonstration prior.
    #[test]
    fn prior_only_and_gp_prior_models() {
        let dim = 2;
        let points = grid(70, dim);
        let empty = model(&DMatrix::zeros(0, dim), &[], PriorMean::Zero);
        let (m, s) = empty.predict_kept(&points, true, &mut None).unwrap();
        let (pm, ps) = empty.predict(&points, true).unwrap();
        assert_eq!((m, s), (pm, ps));

        let (x, y) = data(30, dim, 11);
        let demo = model(&x, &y, PriorMean::Zero);
        let (x2, y2) = data(20, dim, 12);
        let gp = model(&x2, &y2, PriorMean::Gp(Box::new(demo)));
        let mut kept = None;
        let first = gp.predict_kept(&points, false, &mut kept).unwrap();
        assert_eq!(gp.predict_kept(&points, false, &mut kept).unwrap(), first);
        let plain = gp.predict(&points, false).unwrap();
        for p in 0..70 {
            assert!((first.0[p] - plain.0[p]).abs() < 1e-9 * (1.0 + plain.0[p].abs()));
        }
    }

    /// A kept batch counts its entries in the process's total (growing as rows are added), a
    /// copy counts nothing until it is kept itself.
    #[test]
    fn kept_batches_are_counted_once() {
        let dim = 2;
        let (x, y) = data(30, dim, 9);
        let mut gp = model(&x, &y, PriorMean::Zero);
        let points = grid(50, dim);
        let mut kept = None;
        gp.predict_kept(&points, false, &mut kept).unwrap();
        assert_eq!(kept.as_ref().unwrap().counted, 30 * 50);
        gp.push(&[0.3, 0.4], 0.5).unwrap();
        gp.predict_kept(&points, false, &mut kept).unwrap();
        let batch = kept.unwrap();
        assert_eq!(batch.counted, 31 * 50);
        assert_eq!(batch.clone().counted, 0);
        assert!(kept_total() >= batch.counted);
    }

    /// Batches too large to keep are answered by the plain prediction, without being kept.
    #[test]
    fn large_batches_are_not_kept() {
        let dim = 1;
        let (x, y) = data(40, dim, 5);
        let gp = model(&x, &y, PriorMean::Zero);
        let points = grid(MAX_KEPT_ENTRIES / 40 + 1, dim);
        let mut kept = None;
        let answer = gp.predict_kept(&points, false, &mut kept).unwrap();
        assert!(kept.is_none());
        assert_eq!(answer, gp.predict(&points, false).unwrap());
        let small = grid(100, dim);
        gp.predict_kept(&small, false, &mut kept).unwrap();
        assert_eq!(kept.unwrap().entries(), 40 * 100);
    }
}

//! Row-by-row (Cholesky–Banachiewicz) factorisation `A = L L^T` with O(n^2) row append.
//!
//! Owns [`PackedCholesky`], the lower factor stored packed row-major (row `i` holds
//! `L_i0..L_ii` contiguously), and the triangular solves on it. Row `i` is computed only from
//! row `i` of `A` and rows `< i` of `L`:
//! `L_ij = (A_ij - sum_{k<j} L_ik L_jk) / L_jj`, `L_ii = sqrt(A_ii - sum_{k<i} L_ik^2)`,
//! so appending an observation (one new row by forward substitution) runs exactly the same
//! floating-point operations as refactoring from scratch and is bit-identical to it. That
//! invariant is the reason this file exists instead of calling `nalgebra::Cholesky`: it must
//! never change the summation order between the append and the full path, and it must never
//! fail silently (a non-positive pivot is reported so the caller can retry with jitter).
//! Solves: `solve_lower_many` runs the same operations on each right-hand side whatever the
//! batch width (small prediction batches equal one-point predictions bit for bit);
//! `solve_lower_rows_blocked` does large batches with GEMM updates (SIMD via `nalgebra`),
//! equal to rounding; `solve_lower`/`solve_upper` serve the weights `K^-1 z`.

use std::ops::Range;

use nalgebra::DMatrix;

/// Training indices per block of [`PackedCholesky::solve_lower_rows_blocked`].
pub(crate) const TRSM_BLOCK: usize = 32;

/// Jitter levels tried after a failed factorisation, in order: powers of ten from `1e-10`,
/// stopping at `cap` (and `cap` itself if it is not a power of ten); only levels strictly
/// above `after` are returned.
pub(crate) fn jitter_levels(after: f64, cap: f64) -> Vec<f64> {
    const LEVELS: [f64; 11] = [
        1e-10, 1e-9, 1e-8, 1e-7, 1e-6, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0,
    ];
    let mut out: Vec<f64> = LEVELS
        .iter()
        .copied()
        .filter(|&j| j > after && j <= cap)
        .collect();
    if cap > after && out.last().is_none_or(|&last| last < cap) {
        out.push(cap);
    }
    out
}

/// Deterministic dot product (eight independent partial sums, then a fixed reduction).
#[inline]
pub(crate) fn dot(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [0.0f64; 8];
    let chunks = n / 8;
    for c in 0..chunks {
        let pa = &a[c * 8..c * 8 + 8];
        let pb = &b[c * 8..c * 8 + 8];
        for k in 0..8 {
            acc[k] += pa[k] * pb[k];
        }
    }
    let mut tail = 0.0;
    for k in chunks * 8..n {
        tail += a[k] * b[k];
    }
    ((acc[0] + acc[4]) + (acc[1] + acc[5])) + ((acc[2] + acc[6]) + (acc[3] + acc[7])) + tail
}

/// Offset of row `i` in packed row-major lower storage.
#[inline]
pub(crate) const fn row_start(i: usize) -> usize {
    i * (i + 1) / 2
}

/// Turn row `i` of `A` (in `row`, length `i + 1`) into row `i` of `L`, given the packed rows
/// `0..i` of `L` in `prev`. Returns `false` on a non-positive or non-finite pivot.
#[inline]
fn factor_row(prev: &[f64], i: usize, row: &mut [f64]) -> bool {
    for j in 0..i {
        let lj = &prev[row_start(j)..row_start(j) + j + 1];
        let s = row[j] - dot(&row[..j], &lj[..j]);
        row[j] = s / lj[j];
    }
    let d = row[i] - dot(&row[..i], &row[..i]);
    if !(d > 0.0 && d.is_finite()) {
        return false;
    }
    row[i] = d.sqrt();
    true
}

/// [`dot`] of several rows against one vector at once: for each row exactly the operations of
/// `dot(&row[..n], b)` (the same eight partial sums in the same order, the same tail, the same
/// reduction), so every result is bit for bit the single dot product; only `b` is loaded once
/// for all rows. `n = b.len()`; every row must be at least that long.
#[inline(always)]
fn dot_rows<const R: usize>(rows: [&[f64]; R], b: &[f64]) -> [f64; R] {
    let n = b.len();
    let chunks = n / 8;
    let mut acc = [[0.0f64; 8]; R];
    for c in 0..chunks {
        let pb = &b[c * 8..c * 8 + 8];
        for r in 0..R {
            let pa = &rows[r][c * 8..c * 8 + 8];
            for k in 0..8 {
                acc[r][k] += pa[k] * pb[k];
            }
        }
    }
    let mut out = [0.0f64; R];
    for r in 0..R {
        let mut tail = 0.0;
        for k in chunks * 8..n {
            tail += rows[r][k] * b[k];
        }
        let a = &acc[r];
        out[r] = ((a[0] + a[4]) + (a[1] + a[5])) + ((a[2] + a[6]) + (a[3] + a[7])) + tail;
    }
    out
}

/// Columns `j0..j1` of rows `rows` of `L`, from the finished rows in `prev` (all `j < j1`
/// there), each entry by exactly the operations of [`factor_row`]:
/// `row[j] = (row[j] - dot(&row[..j], &L_j[..j])) / L_jj`, in increasing `j` per row. The
/// rows go [`ROW_GROUP`] at a time so that each finished row is loaded once per group.
fn factor_columns(prev: &[f64], j0: usize, j1: usize, rows: &mut [&mut [f64]]) {
    let (groups, remainder) = rows.as_chunks_mut::<ROW_GROUP>();
    for [r0, r1, r2, r3] in groups {
        for j in j0..j1 {
            let lj = &prev[row_start(j)..row_start(j) + j + 1];
            let [d0, d1, d2, d3] = dot_rows([&r0[..j], &r1[..j], &r2[..j], &r3[..j]], &lj[..j]);
            r0[j] = (r0[j] - d0) / lj[j];
            r1[j] = (r1[j] - d1) / lj[j];
            r2[j] = (r2[j] - d2) / lj[j];
            r3[j] = (r3[j] - d3) / lj[j];
        }
    }
    for row in remainder {
        for j in j0..j1 {
            let lj = &prev[row_start(j)..row_start(j) + j + 1];
            let [d] = dot_rows([&row[..j]], &lj[..j]);
            row[j] = (row[j] - d) / lj[j];
        }
    }
}

/// Rows of `L` computed together: the finished rows above a block are streamed once per
/// group of [`ROW_GROUP`] rows of the block (not once per row), in chunks of [`FACTOR_CHUNK`]
/// finished rows that stay in cache while every group of a thread's share uses them; the
/// block's rows are shared between threads. The token is polled once per block.
const FACTOR_BLOCK: usize = 64;

/// Finished rows streamed through the cache together (see [`FACTOR_BLOCK`]).
const FACTOR_CHUNK: usize = 32;

/// Rows of a block whose dot products share their loads (see [`dot_rows`]).
const ROW_GROUP: usize = 4;

/// Rows of a block one thread takes at a time (a multiple of [`ROW_GROUP`]).
const THREAD_ROWS: usize = 16;

/// Factors below this order run on the calling thread only.
const PARALLEL_MIN_ROWS: usize = 256;

/// Factorise, in place, a packed row-major lower triangle of an `n x n` symmetric matrix.
/// On failure returns the row whose pivot was not positive (the contents are then garbage).
/// A cancelled token ([`crate::cancel`]) also fails it (callers that must tell the two apart
/// check the token after a failure).
///
/// Every entry is computed by exactly the operations of [`factor_row`] (the same dot products
/// over the same slices, in the same order), so the factor is bit for bit the row-by-row one
/// and the one [`PackedCholesky::push_row`] extends; only the order in which independent
/// entries are computed differs. For a block of rows `i0..i1`, the columns `j < i0` need only
/// the finished rows above (shared, read-only) and the row's own earlier columns: the block's
/// rows are computed independently there, chunk of finished rows by chunk, on several threads
/// for large factors; the block's own triangle then goes row by row.
pub(crate) fn factor_in_place(data: &mut [f64], n: usize) -> Result<(), usize> {
    debug_assert_eq!(data.len(), row_start(n));
    let parallel = n >= PARALLEL_MIN_ROWS;
    let mut i0 = 0;
    while i0 < n {
        if i0 > 0 && crate::cancel::check().is_err() {
            return Err(i0);
        }
        let i1 = (i0 + FACTOR_BLOCK).min(n);
        let (prev, rest) = data.split_at_mut(row_start(i0));
        let prev: &[f64] = prev;
        let mut rows: Vec<&mut [f64]> = Vec::with_capacity(i1 - i0);
        let mut tail = &mut rest[..row_start(i1) - row_start(i0)];
        for i in i0..i1 {
            let (row, after) = tail.split_at_mut(i + 1);
            rows.push(row);
            tail = after;
        }
        let above = |share: &mut [&mut [f64]]| {
            for jc in (0..i0).step_by(FACTOR_CHUNK) {
                factor_columns(prev, jc, (jc + FACTOR_CHUNK).min(i0), share);
            }
        };
        if parallel && i0 > 0 {
            use rayon::prelude::*;
            rows.par_chunks_mut(THREAD_ROWS).for_each(above);
        } else {
            above(&mut rows);
        }
        for b in 0..rows.len() {
            let i = i0 + b;
            let (done, current) = rows.split_at_mut(b);
            let row = &mut *current[0];
            for j in i0..i {
                let lj: &[f64] = done[j - i0];
                let s = row[j] - dot(&row[..j], &lj[..j]);
                row[j] = s / lj[j];
            }
            let d = row[i] - dot(&row[..i], &row[..i]);
            if !(d > 0.0 && d.is_finite()) {
                return Err(i);
            }
            row[i] = d.sqrt();
        }
        i0 = i1;
    }
    Ok(())
}

/// Lower Cholesky factor in packed row-major storage.
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct PackedCholesky {
    n: usize,
    data: Vec<f64>,
}

impl PackedCholesky {
    /// Factor of the `0 x 0` matrix.
    #[cfg(test)]
    pub(crate) fn empty() -> Self {
        Self::default()
    }

    /// Factorise a packed lower triangle; `Err(row)` names the failing pivot.
    pub(crate) fn factor(mut packed: Vec<f64>, n: usize) -> Result<Self, usize> {
        factor_in_place(&mut packed, n)?;
        Ok(Self { n, data: packed })
    }

    /// Refactorise reusing this factor's storage: `fill` writes the packed lower triangle of
    /// the `n x n` matrix, which is then factorised in place. On failure the factor is left
    /// empty and the failing row is returned.
    pub(crate) fn refactor_with(
        &mut self,
        n: usize,
        fill: impl FnOnce(&mut [f64]),
    ) -> Result<(), usize> {
        self.n = 0;
        self.data.clear();
        self.data.resize(row_start(n), 0.0);
        fill(&mut self.data);
        match factor_in_place(&mut self.data, n) {
            Ok(()) => {
                self.n = n;
                Ok(())
            }
            Err(row) => {
                self.data.clear();
                Err(row)
            }
        }
    }

    /// A factor computed earlier (the packed rows of [`Self::packed`]), taken only if it is
    /// one of `A`: `row_start(n)` finite entries, every diagonal entry exactly what the
    /// factorisation computes from its row and `diagonal(i) = A_ii`, and every entry of the
    /// rows `check` exactly what it computes from `a_row(i)` (row `i` of `A`, `i + 1` entries).
    /// The checks cost O(n^2) against the O(n^3) of [`Self::factor`]; any change to the data of
    /// an observation `k` changes the last row from column `k` on, so checking it (with a
    /// checksum of the bytes against damage) tells a stale factor from the right one.
    pub(crate) fn adopt(
        data: Vec<f64>,
        n: usize,
        check: &[usize],
        diagonal: impl Fn(usize) -> f64,
        a_row: impl Fn(usize) -> Vec<f64>,
    ) -> Option<Self> {
        if data.len() != row_start(n) || data.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let factor = PackedCholesky { n, data };
        for i in 0..n {
            let row = factor.row(i);
            let d = diagonal(i) - dot(&row[..i], &row[..i]);
            if !(d > 0.0 && d.is_finite()) || d.sqrt().to_bits() != row[i].to_bits() {
                return None;
            }
        }
        for &i in check.iter().filter(|&&i| i < n) {
            let a = a_row(i);
            if a.len() != i + 1 {
                return None;
            }
            let row = factor.row(i);
            for j in 0..i {
                let lj = factor.row(j);
                let v = (a[j] - dot(&row[..j], &lj[..j])) / lj[j];
                if v.to_bits() != row[j].to_bits() {
                    return None;
                }
            }
        }
        Some(factor)
    }

    /// The packed rows (row `i` holds `L_i0..L_ii`), for [`Self::adopt`].
    pub(crate) fn packed(&self) -> &[f64] {
        &self.data
    }

    /// Order of the factor.
    pub(crate) fn n(&self) -> usize {
        self.n
    }

    /// Row `i` of `L`: `L_i0, ..., L_ii`.
    #[inline]
    pub(crate) fn row(&self, i: usize) -> &[f64] {
        &self.data[row_start(i)..row_start(i) + i + 1]
    }

    /// Append one row. `a_row` holds the new row of `A` (`n + 1` entries, diagonal last). On
    /// success the factor grows by one; on failure (`false`) it is unchanged.
    pub(crate) fn push_row(&mut self, a_row: &[f64]) -> bool {
        debug_assert_eq!(a_row.len(), self.n + 1);
        let start = self.data.len();
        self.data.extend_from_slice(a_row);
        let (prev, row) = self.data.split_at_mut(start);
        if factor_row(prev, self.n, row) {
            self.n += 1;
            true
        } else {
            self.data.truncate(start);
            false
        }
    }

    /// `sum_i ln L_ii = ln det(A) / 2`.
    pub(crate) fn half_log_det(&self) -> f64 {
        (0..self.n).map(|i| self.data[row_start(i) + i].ln()).sum()
    }

    /// Solve `L V = B` in place for `width` right-hand sides; `b` is `n x width` row-major.
    /// Every column goes through the same operations whatever `width` is, so one right-hand
    /// side solved alone gives the same bits as in a batch.
    pub(crate) fn solve_lower_many(&self, b: &mut [f64], width: usize) {
        debug_assert_eq!(b.len(), self.n * width);
        self.solve_lower_rows(b, width, 0..self.n);
    }

    /// Rows `rows` of [`Self::solve_lower_many`], in place, once rows `0..rows.start` of `b` are
    /// solved: row `i` is `(b_i - sum_{k<i} L_ik v_k) / L_ii`, subtracted in `k` order. So a row
    /// solved later (after the factor grew, say) has the bits it would have had solved with the
    /// others. Rows go four at a time, the block kept in registers four columns at a time, with
    /// the same operations per entry.
    pub(crate) fn solve_lower_rows(&self, b: &mut [f64], width: usize, rows: Range<usize>) {
        debug_assert!(rows.end <= self.n && b.len() >= rows.end * width);
        if width == 0 {
            return;
        }
        let mut i = rows.start;
        while i < rows.end {
            if rows.end - i >= 4 {
                let block = [
                    self.row(i),
                    self.row(i + 1),
                    self.row(i + 2),
                    self.row(i + 3),
                ];
                solve_four_rows(b, width, i, block);
                i += 4;
            } else {
                solve_row(b, width, i, self.row(i));
                i += 1;
            }
        }
    }

    /// Solve `L v_p = b_p` in place for the `m` rows `b_p` of `w` (`m x n`, one right-hand side
    /// per row). Blocked by [`TRSM_BLOCK`] training indices: the update of a block by the
    /// solved ones is one GEMM (`nalgebra`, which dispatches to SIMD kernels at run time),
    /// the diagonal block is forward substitution vectorised across right-hand sides. Same
    /// result as [`Self::solve_lower_many`] up to rounding (not bitwise: the GEMM sums in its
    /// own order), deterministic for a given shape.
    pub(crate) fn solve_lower_rows_blocked(&self, w: &mut DMatrix<f64>) {
        let n = self.n;
        let m = w.nrows();
        debug_assert_eq!(w.ncols(), n);
        let mut i0 = 0;
        while i0 < n {
            let i1 = (i0 + TRSM_BLOCK).min(n);
            if i0 > 0 {
                // lt[(k, r)] = L_{i0 + r, k} for k < i0.
                let lt = DMatrix::from_fn(i0, i1 - i0, |k, r| self.row(i0 + r)[k]);
                let (solved, mut block) = w.columns_range_pair_mut(0..i0, i0..i1);
                block.gemm(-1.0, &solved, &lt, 1.0);
            }
            let data = w.as_mut_slice();
            for i in i0..i1 {
                let li = self.row(i);
                let (done, rest) = data.split_at_mut(i * m);
                let target = &mut rest[..m];
                for (k, &lik) in li.iter().enumerate().take(i).skip(i0) {
                    let src = &done[k * m..(k + 1) * m];
                    for (t, &s) in target.iter_mut().zip(src) {
                        *t -= lik * s;
                    }
                }
                let d = li[i];
                for t in target.iter_mut() {
                    *t /= d;
                }
            }
            i0 = i1;
        }
    }

    /// Solve `L z = b` in place (row-wise dot products; used for the weights and the LML).
    pub(crate) fn solve_lower(&self, b: &mut [f64]) {
        debug_assert_eq!(b.len(), self.n);
        for i in 0..self.n {
            let li = self.row(i);
            let s = b[i] - dot(&li[..i], &b[..i]);
            b[i] = s / li[i];
        }
    }

    /// Solve `L^T x = z` in place.
    pub(crate) fn solve_upper(&self, z: &mut [f64]) {
        debug_assert_eq!(z.len(), self.n);
        for i in (0..self.n).rev() {
            let li = self.row(i);
            let xi = z[i] / li[i];
            z[i] = xi;
            for (zk, &lik) in z[..i].iter_mut().zip(&li[..i]) {
                *zk -= lik * xi;
            }
        }
    }
}

/// Solves row `i` of `b` (`width` columns) in place (rows `0..i` solved): `t -= L_ik v_k` for
/// `k` in order, then `t /= L_ii`.
fn solve_row(b: &mut [f64], width: usize, i: usize, li: &[f64]) {
    let (done, rest) = b.split_at_mut(i * width);
    let target = &mut rest[..width];
    for (k, &lik) in li[..i].iter().enumerate() {
        let src = &done[k * width..(k + 1) * width];
        for (t, &s) in target.iter_mut().zip(src) {
            *t -= lik * s;
        }
    }
    let d = li[i];
    for t in target.iter_mut() {
        *t /= d;
    }
}

/// Solves rows `i0..i0 + 4` of `b` in place (rows `0..i0` solved), `rows` their factor
/// rows: the same operations per entry as four [`solve_row`] calls, four points at a time.
fn solve_four_rows(b: &mut [f64], width: usize, i0: usize, rows: [&[f64]; 4]) {
    let mut p = 0;
    while p + 4 <= width {
        solve_four_rows_at::<4>(b, width, i0, rows, p);
        p += 4;
    }
    while p < width {
        solve_four_rows_at::<1>(b, width, i0, rows, p);
        p += 1;
    }
}

/// [`solve_four_rows`] for the `P` points from `p`.
#[inline(always)]
fn solve_four_rows_at<const P: usize>(
    b: &mut [f64],
    width: usize,
    i0: usize,
    rows: [&[f64]; 4],
    p: usize,
) {
    let (done, rest) = b.split_at_mut(i0 * width);
    let mut acc = [[0.0; P]; 4];
    for (r, a) in acc.iter_mut().enumerate() {
        a.copy_from_slice(&rest[r * width + p..r * width + p + P]);
    }
    for k in 0..i0 {
        let src = &done[k * width + p..k * width + p + P];
        for (a, row) in acc.iter_mut().zip(rows) {
            let lk = row[k];
            for (t, &s) in a.iter_mut().zip(src) {
                *t -= lk * s;
            }
        }
    }
    for r in 0..4 {
        let (solved, current) = acc.split_at_mut(r);
        let a = &mut current[0];
        for (j, s) in solved.iter().enumerate() {
            let lk = rows[r][i0 + j];
            for (t, &v) in a.iter_mut().zip(s) {
                *t -= lk * v;
            }
        }
        let d = rows[r][i0 + r];
        for t in a.iter_mut() {
            *t /= d;
        }
    }
    for (r, a) in acc.iter().enumerate() {
        rest[r * width + p..r * width + p + P].copy_from_slice(a);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{RngExt, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn random_spd(n: usize, seed: u64) -> DMatrix<f64> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let b = DMatrix::from_fn(n, n, |_, _| rng.random::<f64>() - 0.5);
        &b * b.transpose() + DMatrix::identity(n, n) * 0.1
    }

    fn packed(a: &DMatrix<f64>) -> Vec<f64> {
        let n = a.nrows();
        let mut out = Vec::with_capacity(row_start(n));
        for i in 0..n {
            for j in 0..=i {
                out.push(a[(i, j)]);
            }
        }
        out
    }

    /// The plain row-by-row factorisation the blocked one must equal bit for bit.
    fn row_by_row(mut data: Vec<f64>, n: usize) -> Result<Vec<f64>, usize> {
        for i in 0..n {
            let (prev, rest) = data.split_at_mut(row_start(i));
            if !factor_row(prev, i, &mut rest[..i + 1]) {
                return Err(i);
            }
        }
        Ok(data)
    }

    #[test]
    fn the_blocked_parallel_factor_is_the_row_by_row_one_bit_for_bit() {
        for n in [1, 5, 63, 64, 65, 130, 255, 256, 300, 517] {
            let a = packed(&random_spd(n, 7 + n as u64));
            let blocked = PackedCholesky::factor(a.clone(), n).expect("factor");
            let plain = row_by_row(a, n).expect("plain factor");
            let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&blocked.data), bits(&plain), "order {n}");
        }
        // The first failing pivot is reported as before.
        let n = 300;
        let mut a = random_spd(n, 3);
        a[(200, 200)] = -1.0;
        let a = packed(&a);
        assert_eq!(PackedCholesky::factor(a.clone(), n).err(), Some(200));
        assert_eq!(row_by_row(a, n).err(), Some(200));
    }

    #[test]
    fn matches_nalgebra_cholesky() {
        for n in [1, 2, 7, 33] {
            let a = random_spd(n, n as u64);
            let ours = PackedCholesky::factor(packed(&a), n).unwrap();
            let theirs = a.clone().cholesky().unwrap().l();
            for i in 0..n {
                for j in 0..=i {
                    assert!((ours.row(i)[j] - theirs[(i, j)]).abs() < 1e-12);
                }
            }
        }
    }

    #[test]
    fn push_row_is_bit_identical_to_full_factorisation() {
        let n = 40;
        let a = random_spd(n, 11);
        let full = PackedCholesky::factor(packed(&a), n).unwrap();
        let mut inc = PackedCholesky::empty();
        for i in 0..n {
            let row: Vec<f64> = (0..=i).map(|j| a[(i, j)]).collect();
            assert!(inc.push_row(&row));
        }
        assert_eq!(inc, full);
    }

    #[test]
    fn failing_pivot_is_reported_and_push_leaves_factor_unchanged() {
        // Rank-one matrix [[1, 1], [1, 1]]: second pivot is 0.
        assert_eq!(PackedCholesky::factor(vec![1.0, 1.0, 1.0], 2), Err(1));
        assert_eq!(PackedCholesky::factor(vec![-1.0], 1), Err(0));
        assert_eq!(PackedCholesky::factor(vec![f64::NAN], 1), Err(0));
        let mut f = PackedCholesky::factor(vec![4.0], 1).unwrap();
        let before = f.clone();
        assert!(!f.push_row(&[2.0, 1.0]));
        assert_eq!(f, before);
        assert!(f.push_row(&[2.0, 2.0]));
        assert_eq!(f.row(1), &[1.0, 1.0]);
    }

    #[test]
    fn solves_and_log_det() {
        let n = 12;
        let a = random_spd(n, 5);
        let f = PackedCholesky::factor(packed(&a), n).unwrap();
        let b: Vec<f64> = (0..n).map(|i| (i as f64).sin()).collect();
        let mut x = b.clone();
        f.solve_lower(&mut x);
        f.solve_upper(&mut x);
        let ax = &a * nalgebra::DVector::from_vec(x);
        for i in 0..n {
            assert!((ax[i] - b[i]).abs() < 1e-9);
        }
        assert!((2.0 * f.half_log_det() - a.determinant().ln()).abs() < 1e-9);
    }

    #[test]
    fn many_rhs_solve_equals_single_solves_bitwise() {
        let n = 9;
        let width = 5;
        let f = PackedCholesky::factor(packed(&random_spd(n, 3)), n).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let b: Vec<f64> = (0..n * width).map(|_| rng.random::<f64>()).collect();
        let mut many = b.clone();
        f.solve_lower_many(&mut many, width);
        for p in 0..width {
            let mut single: Vec<f64> = (0..n).map(|i| b[i * width + p]).collect();
            let mut plain = single.clone();
            f.solve_lower_many(&mut single, 1);
            f.solve_lower(&mut plain);
            for i in 0..n {
                assert_eq!(single[i], many[i * width + p]);
                assert!((plain[i] - single[i]).abs() < 1e-12 * single[i].abs().max(1.0));
            }
        }
    }

    #[test]
    fn blocked_rows_solve_matches_plain_solve() {
        for n in [1, 31, 32, 33, 100] {
            let f = PackedCholesky::factor(packed(&random_spd(n, n as u64 + 1)), n).unwrap();
            let m = 40;
            let mut rng = ChaCha8Rng::seed_from_u64(2);
            let mut w = DMatrix::from_fn(m, n, |_, _| rng.random::<f64>());
            let original = w.clone();
            f.solve_lower_rows_blocked(&mut w);
            for p in 0..m {
                let mut single: Vec<f64> = original.row(p).iter().copied().collect();
                f.solve_lower(&mut single);
                for i in 0..n {
                    let scale = single[i].abs().max(1.0);
                    assert!(
                        (w[(p, i)] - single[i]).abs() < 1e-10 * scale,
                        "n={n} p={p} i={i}"
                    );
                }
            }
        }
    }

    #[test]
    fn jitter_schedule() {
        assert_eq!(
            jitter_levels(0.0, 1e-6),
            vec![1e-10, 1e-9, 1e-8, 1e-7, 1e-6]
        );
        assert_eq!(jitter_levels(1e-9, 1e-7), vec![1e-8, 1e-7]);
        assert_eq!(jitter_levels(0.0, 3e-10), vec![1e-10, 3e-10]);
        assert!(jitter_levels(1e-4, 1e-4).is_empty());
        assert!(jitter_levels(0.0, 0.0).is_empty());
    }

    #[test]
    fn dot_is_correct_for_all_tail_lengths() {
        for n in 0..20 {
            let a: Vec<f64> = (0..n).map(|i| i as f64).collect();
            let expected: f64 = a.iter().map(|v| v * v).sum();
            assert_eq!(dot(&a, &a), expected);
        }
    }
}

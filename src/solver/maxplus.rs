//! The best allocation for a separable reward: `max_X sum_m f_m(x_m)` subject to
//! `sum_m x_m <= N`, by max-plus convolution over the species box.
//!
//! `g_k(u) = max_{r <= u} g_{k-1}(u - r) + f_k(r)` with `u` over the mixed-radix box
//! `prod_s (N_s + 1)`; the cost is `M prod_s (N_s + 1)(N_s + 2) / 2` additions. Used for ground
//! truth optima of benchmark problems and for the allocation a model believes best. It refuses
//! boxes over a caller-given budget rather than running for hours, and
//! [`best_allocation_cancellable`] polls the cancellation token ([`crate::cancel`]) once per
//! cell of the box.

use crate::cancel::{self, Cancelled};

/// The number of (row, sub-row) pairs one convolution step visits.
pub fn maxplus_cost(counts: &[u32]) -> f64 {
    counts
        .iter()
        .map(|&n| (f64::from(n) + 1.0) * (f64::from(n) + 2.0) / 2.0)
        .product()
}

/// How many rows the species box `0 <= x <= counts` has ([`box_rows`]' length), as an `f64`
/// so that a team of any size gives a number.
pub fn box_row_count(counts: &[u32]) -> f64 {
    counts.iter().map(|&n| f64::from(n) + 1.0).product()
}

/// Every row `0 <= x <= counts`, species 0 varying fastest (index = mixed-radix code).
pub fn box_rows(counts: &[u32]) -> Vec<Vec<u32>> {
    let size: usize = counts.iter().map(|&n| n as usize + 1).product();
    (0..size)
        .map(|mut idx| {
            counts
                .iter()
                .map(|&n| {
                    let r = n as usize + 1;
                    let v = idx % r;
                    idx /= r;
                    v as u32
                })
                .collect()
        })
        .collect()
}

fn encode(v: &[u32], counts: &[u32]) -> usize {
    v.iter()
        .zip(counts)
        .rev()
        .fold(0, |acc, (&x, &n)| acc * (n as usize + 1) + x as usize)
}

/// A maximum and one maximiser (rows per task).
pub type BestAllocation = (f64, Vec<Vec<u32>>);

/// The maximum of `sum_m reward[m][row]` over allocations and one maximiser, where
/// `reward[m]` is indexed like [`box_rows`]. `None` when the work exceeds `max_cost` pairs.
pub fn best_allocation(
    counts: &[u32],
    reward: &[Vec<f64>],
    max_cost: f64,
) -> Option<(f64, Vec<Vec<u32>>)> {
    convolve(counts, reward, max_cost, false, || Ok(())).unwrap_or(None)
}

/// As [`best_allocation`], stopping with `Err` once the current cancellation token fires.
pub fn best_allocation_cancellable(
    counts: &[u32],
    reward: &[Vec<f64>],
    max_cost: f64,
) -> Result<Option<BestAllocation>, Cancelled> {
    convolve(counts, reward, max_cost, false, cancel::check)
}

/// As [`best_allocation_cancellable`] under rules: a row whose reward is `-inf` is not allowed
/// for its task, and with `deploy_all` every robot of `counts` is given a task. `None` also
/// when no allocation is allowed.
pub fn best_allowed_allocation_cancellable(
    counts: &[u32],
    reward: &[Vec<f64>],
    max_cost: f64,
    deploy_all: bool,
) -> Result<Option<BestAllocation>, Cancelled> {
    convolve(counts, reward, max_cost, deploy_all, cancel::check)
}

fn convolve(
    counts: &[u32],
    reward: &[Vec<f64>],
    max_cost: f64,
    deploy_all: bool,
    check: impl Fn() -> Result<(), Cancelled>,
) -> Result<Option<BestAllocation>, Cancelled> {
    let n_tasks = reward.len();
    if n_tasks == 0 || maxplus_cost(counts) * n_tasks as f64 > max_cost {
        return Ok(None);
    }
    let rows = box_rows(counts);
    let size = rows.len();
    let mut g = reward[0].clone();
    let mut choice: Vec<Vec<usize>> = vec![(0..size).collect()];
    for f in reward.iter().skip(1) {
        let mut next = vec![f64::NEG_INFINITY; size];
        let mut arg = vec![0usize; size];
        let mut r = vec![0u32; counts.len()];
        let mut rest = vec![0u32; counts.len()];
        for u in 0..size {
            check()?;
            let ru = &rows[u];
            r.iter_mut().for_each(|x| *x = 0);
            loop {
                for s in 0..r.len() {
                    rest[s] = ru[s] - r[s];
                }
                let r_idx = encode(&r, counts);
                let value = g[encode(&rest, counts)] + f[r_idx];
                if value > next[u] {
                    next[u] = value;
                    arg[u] = r_idx;
                }
                let mut s = 0;
                while s < r.len() {
                    if r[s] < ru[s] {
                        r[s] += 1;
                        break;
                    }
                    r[s] = 0;
                    s += 1;
                }
                if s == r.len() {
                    break;
                }
            }
        }
        g = next;
        choice.push(arg);
    }
    // `g[u]`: the best total using exactly the robots `u`; every robot out is the last cell.
    let picked = if deploy_all {
        g.last().map(|best| (size - 1, best))
    } else {
        g.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))
    };
    let Some((mut u, &best)) = picked.filter(|(_, best)| **best > f64::NEG_INFINITY) else {
        return Ok(None);
    };
    let mut allocation = vec![Vec::new(); n_tasks];
    for m in (0..n_tasks).rev() {
        let r = choice[m][u];
        allocation[m] = rows[r].clone();
        let rest: Vec<u32> = rows[u].iter().zip(&rows[r]).map(|(a, b)| a - b).collect();
        u = encode(&rest, counts);
    }
    Ok(Some((best, allocation)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn finds_the_best_split_of_a_small_team() {
        // One species of 3 robots, 2 tasks; task 0 wants exactly 2, task 1 exactly 1.
        let counts = [3];
        let rows = box_rows(&counts);
        let reward = vec![
            rows.iter()
                .map(|r| if r[0] == 2 { 5.0 } else { 0.0 })
                .collect(),
            rows.iter()
                .map(|r| if r[0] == 1 { 3.0 } else { 0.0 })
                .collect(),
        ];
        let (best, allocation) = best_allocation(&counts, &reward, 1e9).unwrap();
        assert_eq!(best, 8.0);
        assert_eq!(allocation, vec![vec![2], vec![1]]);
        assert!(best_allocation(&counts, &reward, 1.0).is_none());
    }

    #[test]
    fn agrees_with_enumeration_on_two_species() {
        let counts = [2, 3];
        let rows = box_rows(&counts);
        let f = |m: usize, r: &[u32]| {
            ((r[0] as f64 - m as f64).powi(2) + (r[1] as f64 * 0.7 - 1.0).powi(2)).cos()
        };
        let reward: Vec<Vec<f64>> = (0..3)
            .map(|m| rows.iter().map(|r| f(m, r)).collect())
            .collect();
        let (best, allocation) = best_allocation(&counts, &reward, 1e9).unwrap();
        let mut brute = f64::NEG_INFINITY;
        for a in &rows {
            for b in &rows {
                for c in &rows {
                    if (0..2).all(|s| a[s] + b[s] + c[s] <= counts[s]) {
                        brute = brute.max(f(0, a) + f(1, b) + f(2, c));
                    }
                }
            }
        }
        assert!((best - brute).abs() < 1e-12);
        let check: f64 = allocation.iter().enumerate().map(|(m, r)| f(m, r)).sum();
        assert!((check - best).abs() < 1e-12);
    }
}

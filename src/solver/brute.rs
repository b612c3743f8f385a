//! Exhaustive oracle: plain enumeration of every allocation, for tiny teams only.
//!
//! Every species' robots are split over the M tasks in all `C(N_s + M, M)` ways (idle allowed)
//! and every combination is scored with the same arithmetic as [`super::evaluate`]
//! (`D^2 = sum_m sum_u ((XQ)_mu - Y*_mu)^2 / T_u^2`). It shares no search logic with the
//! engines, so tests and benchmarks can trust it; it must never be used on large teams (it
//! refuses above [`BRUTE_MAX`] allocations).

use super::{COVER_TOL, CoalitionProblem, CoverPolicy, Solution, evaluate};

/// Largest allocation space the oracle will enumerate.
pub const BRUTE_MAX: u128 = 200_000_000;

/// All ways to split `n` robots over `m` tasks with some left idle.
fn splits(n: u32, m: usize) -> Vec<Vec<u32>> {
    let mut out = Vec::new();
    let mut cur = vec![0u32; m];
    fn rec(i: usize, left: u32, cur: &mut Vec<u32>, out: &mut Vec<Vec<u32>>) {
        if i == cur.len() {
            out.push(cur.clone());
            return;
        }
        for k in 0..=left {
            cur[i] = k;
            rec(i + 1, left - k, cur, out);
        }
        cur[i] = 0;
    }
    rec(0, n, &mut cur, &mut out);
    out
}

/// Number of allocations of the problem (saturating).
pub fn allocation_count(p: &CoalitionProblem) -> u128 {
    let m = p.n_tasks() as u128;
    let mut total: u128 = 1;
    for &n in p.counts() {
        // C(n + m, m)
        let mut c: u128 = 1;
        for i in 1..=m {
            c = c.saturating_mul(u128::from(n) + i) / i;
        }
        total = total.saturating_mul(c);
    }
    total
}

struct Best {
    cost: f64,
    alloc: Option<Vec<Vec<u32>>>,
}

struct Ctx<'a> {
    p: &'a CoalitionProblem,
    splits: Vec<Vec<Vec<u32>>>,
    /// `agg[level]`: M x U aggregates after adding species `S-1 .. S-level`.
    agg: Vec<Vec<f64>>,
    choice: Vec<usize>,
    best_all: Best,
    best_cov: Best,
    count: u64,
}

impl Ctx<'_> {
    fn rec(&mut self, level: usize) {
        let (m_n, u_n, s_n) = (self.p.n_tasks(), self.p.n_traits(), self.p.n_species());
        if level == s_n {
            self.count += 1;
            let y = &self.agg[level];
            let mut cost = 0.0;
            let mut covered = true;
            for m in 0..m_n {
                let mut c = 0.0;
                for u in 0..u_n {
                    let a = y[m * u_n + u];
                    let d = a - self.p.yn(m, u);
                    c += d * d;
                    if a < self.p.yn(m, u) - COVER_TOL {
                        covered = false;
                    }
                }
                cost += c;
            }
            if cost < self.best_all.cost || self.best_all.alloc.is_none() {
                self.best_all.cost = cost;
                self.best_all.alloc = Some(self.allocation());
            }
            if covered && (cost < self.best_cov.cost || self.best_cov.alloc.is_none()) {
                self.best_cov.cost = cost;
                self.best_cov.alloc = Some(self.allocation());
            }
            return;
        }
        let s = s_n - 1 - level;
        for k in 0..self.splits[s].len() {
            self.choice[s] = k;
            for m in 0..m_n {
                let x = f64::from(self.splits[s][k][m]);
                for u in 0..u_n {
                    let v = self.agg[level][m * u_n + u] + x * self.p.qn(s, u);
                    self.agg[level + 1][m * u_n + u] = v;
                }
            }
            self.rec(level + 1);
        }
    }

    fn allocation(&self) -> Vec<Vec<u32>> {
        let (m_n, s_n) = (self.p.n_tasks(), self.p.n_species());
        (0..m_n)
            .map(|m| {
                (0..s_n)
                    .map(|s| self.splits[s][self.choice[s]][m])
                    .collect()
            })
            .collect()
    }
}

/// Exhaustive optimum for `cover`; `None` when the team is too large (over [`BRUTE_MAX`]
/// allocations) or when `Require` finds no covering allocation. Ties keep the first allocation
/// in enumeration order.
pub fn brute_force(problem: &CoalitionProblem, cover: CoverPolicy) -> Option<Solution> {
    let total = allocation_count(problem);
    if total > BRUTE_MAX {
        return None;
    }
    let (m_n, u_n, s_n) = (problem.n_tasks(), problem.n_traits(), problem.n_species());
    let mut ctx = Ctx {
        p: problem,
        splits: problem.counts().iter().map(|&n| splits(n, m_n)).collect(),
        agg: vec![vec![0.0; m_n * u_n]; s_n + 1],
        choice: vec![0; s_n],
        best_all: Best {
            cost: f64::INFINITY,
            alloc: None,
        },
        best_cov: Best {
            cost: f64::INFINITY,
            alloc: None,
        },
        count: 0,
    };
    ctx.rec(0);
    let nodes = ctx.count;
    let (alloc, impossible) = match cover {
        CoverPolicy::Ignore => (ctx.best_all.alloc?, false),
        CoverPolicy::Require => (ctx.best_cov.alloc?, false),
        CoverPolicy::Prefer => match ctx.best_cov.alloc {
            Some(a) => (a, false),
            None => (ctx.best_all.alloc?, true),
        },
    };
    let (d2, covered) = evaluate(problem, &alloc);
    let objective = d2.max(0.0).sqrt();
    Some(Solution {
        allocation: alloc,
        covered,
        objective,
        lower_bound: objective,
        optimal: true,
        nodes,
        cover_proven_impossible: impossible && !covered,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;

    #[test]
    fn split_counts_match_binomial() {
        assert_eq!(splits(3, 2).len(), 10); // C(5, 2)
        assert_eq!(splits(0, 3).len(), 1);
        let q = DMatrix::from_row_slice(2, 1, &[1.0, 2.0]);
        let p = CoalitionProblem::new(q, vec![3, 1], vec![5.0], DMatrix::zeros(2, 1)).unwrap();
        assert_eq!(allocation_count(&p), 10 * 3);
    }

    #[test]
    fn brute_small_case() {
        // One trait, species values 1 and 2 (counts 3 and 1); task targets 2.5 and 1.
        let q = DMatrix::from_row_slice(2, 1, &[1.0, 2.0]);
        let t = DMatrix::from_row_slice(2, 1, &[2.5, 1.0]);
        let p = CoalitionProblem::new(q, vec![3, 1], vec![5.0], t).unwrap();
        let ign = brute_force(&p, CoverPolicy::Ignore).unwrap();
        // Best: 2 or 3 on task 0 (|0.5|), 1 on task 1 -> D^2 = 0.25 / 25.
        assert!((ign.objective - 0.5 / 5.0).abs() < 1e-12);
        let cov = brute_force(&p, CoverPolicy::Prefer).unwrap();
        assert!(cov.covered);
        assert!((cov.objective - 0.5 / 5.0).abs() < 1e-12);
        assert!(p.is_feasible(&cov.allocation));
        let y0: u32 = cov.allocation[0][0] + 2 * cov.allocation[0][1];
        assert_eq!(y0, 3);
    }

    #[test]
    fn brute_refuses_large() {
        let q = DMatrix::from_element(10, 1, 1.0);
        let p = CoalitionProblem::new(q, vec![10; 10], vec![100.0], DMatrix::zeros(10, 1)).unwrap();
        assert!(brute_force(&p, CoverPolicy::Ignore).is_none());
    }
}

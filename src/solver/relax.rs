//! Exact engine for large boxes: root relaxation, incumbent by iterated local search from its
//! rounding and from zero, species-subset LNS, then best-first branch and bound over convex QP
//! relaxations (clarabel, presolve off) with dual-certified bounds.
//!
//! Node relaxation (normalised units, `x` continuous in the node box `[lo, hi]`):
//! `min sum_mu r_mu^2  s.t.  r_mu = sum_s x_ms q_su - y_mu,  sum_m x_ms <= N_s,  (r_mu >= -tol)`.
//! Bounds never trust the solver's status or accuracy: for any multipliers `nu` (free),
//! `lambda >= 0`, `mu >= 0` taken from its dual vector, weak duality gives the exact bound
//! `g = sum_mu [-(nu+mu)^2/4 - nu y - mu tol] + sum_ms min(g_ms lo_ms, g_ms hi_ms) - lambda . N`
//! with `g_ms = sum_u nu_mu q_su + lambda_s`; with `nu = -mu` the linear part is a Farkas
//! certificate that the node has no covering point. A node is closed when its bound reaches the
//! incumbent (relative `1e-9`). It must never report a bound that is not such a certified value.

// Index loops mirror the formulas (several arrays share one index).
#![allow(clippy::needless_range_loop)]

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SupportedConeT, ZeroConeT,
};
use std::collections::BinaryHeap;

use super::budget::Budget;
use super::heuristic::{Inst, better, improve};
use super::table::active_species;
use super::{COVER_TOL, CoalitionProblem, Engine, PhaseResult, Stop};

/// Relative optimality tolerance on `D^2` for closing nodes.
pub(crate) const REL_TOL: f64 = 1e-9;
const ABS_TOL: f64 = 1e-14;

/// Upper limit on large-neighbourhood steps before branching.
const LNS_STEPS: usize = 400;

/// The branch-and-bound engine.
pub(crate) struct RelaxEngine;

/// Result of one relaxation.
#[derive(Debug, Clone)]
pub(crate) struct Relaxed {
    /// Certified lower bound on the node's `D^2` (`INFINITY` when proven empty).
    pub bound: f64,
    /// Primal point (`m x k`), if the solver returned one.
    pub x: Option<Vec<f64>>,
}

/// Solves the continuous relaxation on the box `[lo, hi]`.
pub(crate) fn relax(inst: &Inst, cover: bool, lo: &[u32], hi: &[u32], budget: &Budget) -> Relaxed {
    let (m_n, k, u_n) = (inst.m, inst.k, inst.u);
    let nx = m_n * k;
    let nr = m_n * u_n;
    // Quick infeasibility: lower bounds exceeding a count.
    for s in 0..k {
        let need: u64 = (0..m_n).map(|t| u64::from(lo[t * k + s])).sum();
        if need > u64::from(inst.n[s]) {
            return Relaxed {
                bound: f64::INFINITY,
                x: None,
            };
        }
    }
    if cover {
        // Quick infeasibility: a task cannot be covered even at its upper bounds.
        for t in 0..m_n {
            for j in 0..u_n {
                let mut top = 0.0;
                for s in (0..k).rev() {
                    top += f64::from(hi[t * k + s]) * inst.q[s * u_n + j];
                }
                if top < inst.y[t * u_n + j] - COVER_TOL {
                    return Relaxed {
                        bound: f64::INFINITY,
                        x: None,
                    };
                }
            }
        }
    }
    let n = nx + nr;
    let (mut ri, mut ci, mut vv) = (Vec::new(), Vec::new(), Vec::new());
    let mut b = Vec::new();
    let mut row = 0usize;
    // Equalities: sum_s q_su x_ts - r_tu = y_tu.
    for t in 0..m_n {
        for j in 0..u_n {
            for s in 0..k {
                let q = inst.q[s * u_n + j];
                if q != 0.0 {
                    ri.push(row);
                    ci.push(t * k + s);
                    vv.push(q);
                }
            }
            ri.push(row);
            ci.push(nx + t * u_n + j);
            vv.push(-1.0);
            b.push(inst.y[t * u_n + j]);
            row += 1;
        }
    }
    let n_eq = row;
    // Column sums.
    let col_row0 = row;
    for s in 0..k {
        for t in 0..m_n {
            ri.push(row);
            ci.push(t * k + s);
            vv.push(1.0);
        }
        b.push(f64::from(inst.n[s]));
        row += 1;
    }
    // Lower bounds -x <= -lo.
    for i in 0..nx {
        ri.push(row);
        ci.push(i);
        vv.push(-1.0);
        b.push(-f64::from(lo[i]));
        row += 1;
    }
    // Upper bounds where tighter than the count.
    for t in 0..m_n {
        for s in 0..k {
            let i = t * k + s;
            if hi[i] < inst.n[s] {
                ri.push(row);
                ci.push(i);
                vv.push(1.0);
                b.push(f64::from(hi[i]));
                row += 1;
            }
        }
    }
    // Coverage -r <= tol.
    let cov_row0 = row;
    if cover {
        for i in 0..nr {
            ri.push(row);
            ci.push(nx + i);
            vv.push(-1.0);
            b.push(COVER_TOL);
            row += 1;
        }
    }
    let n_rows = row;
    let a = CscMatrix::new_from_triplets(n_rows, n, ri, ci, vv);
    let pdiag: Vec<usize> = (nx..n).collect();
    let p = CscMatrix::new_from_triplets(n, n, pdiag.clone(), pdiag, vec![2.0; nr]);
    let qv = vec![0.0; n];
    let cones: Vec<SupportedConeT<f64>> = vec![ZeroConeT(n_eq), NonnegativeConeT(n_rows - n_eq)];
    let mut sb = DefaultSettingsBuilder::default();
    sb.verbose(false).presolve_enable(false).max_iter(60);
    if let Some(left) = budget.time_left() {
        sb.time_limit(left.as_secs_f64().max(1e-3));
    }
    let fallback = Relaxed {
        bound: 0.0,
        x: None,
    };
    let Ok(settings) = sb.build() else {
        return fallback;
    };
    let Ok(mut solver) = DefaultSolver::new(&p, &qv, &a, &b, &cones, settings) else {
        return fallback;
    };
    solver.solve();
    let sol = &solver.solution;
    if sol.z.len() != n_rows || sol.x.len() != n {
        return fallback;
    }
    let z = &sol.z;
    let nu = &z[..n_eq];
    let lam: Vec<f64> = z[col_row0..col_row0 + k]
        .iter()
        .map(|v| v.max(0.0))
        .collect();
    let mu: Vec<f64> = if cover {
        z[cov_row0..cov_row0 + nr]
            .iter()
            .map(|v| v.max(0.0))
            .collect()
    } else {
        vec![0.0; nr]
    };
    // Farkas check (coverage mode): nu = -mu.
    if cover {
        let neg_mu: Vec<f64> = mu.iter().map(|v| -v).collect();
        let (lin, scale) = dual_linear(inst, &neg_mu, &lam, &mu, lo, hi);
        if lin.is_finite() && lin > 1e-9 * scale.max(1e-300) && lin > 0.0 {
            return Relaxed {
                bound: f64::INFINITY,
                x: None,
            };
        }
    }
    let bound = dual_bound(inst, nu, &lam, &mu, lo, hi);
    let x = sol.x[..nx].to_vec();
    let x_ok = x.iter().all(|v| v.is_finite());
    Relaxed {
        bound: if bound.is_finite() {
            bound.max(0.0)
        } else {
            0.0
        },
        x: x_ok.then_some(x),
    }
}

/// Linear (in the multipliers) part of the Lagrangian minimum and a magnitude scale:
/// `-sum nu y - sum mu tol + sum min(g lo, g hi) - lambda . N`.
fn dual_linear(
    inst: &Inst,
    nu: &[f64],
    lam: &[f64],
    mu: &[f64],
    lo: &[u32],
    hi: &[u32],
) -> (f64, f64) {
    let (m_n, k, u_n) = (inst.m, inst.k, inst.u);
    let mut v = 0.0;
    let mut scale = 0.0;
    for i in 0..m_n * u_n {
        let a = -nu[i] * inst.y[i] - mu[i] * COVER_TOL;
        v += a;
        scale += a.abs();
    }
    for t in 0..m_n {
        for s in 0..k {
            let mut g = lam[s];
            for j in 0..u_n {
                g += nu[t * u_n + j] * inst.q[s * u_n + j];
            }
            let i = t * k + s;
            let c = if g >= 0.0 {
                g * f64::from(lo[i])
            } else {
                g * f64::from(hi[i])
            };
            v += c;
            scale += c.abs();
        }
    }
    for s in 0..k {
        let c = lam[s] * f64::from(inst.n[s]);
        v -= c;
        scale += c.abs();
    }
    (v, scale)
}

/// Certified Lagrangian lower bound (with a margin for rounding in its own evaluation).
fn dual_bound(inst: &Inst, nu: &[f64], lam: &[f64], mu: &[f64], lo: &[u32], hi: &[u32]) -> f64 {
    let (lin, mut scale) = dual_linear(inst, nu, lam, mu, lo, hi);
    let mut quad = 0.0;
    for i in 0..nu.len() {
        let w = nu[i] + mu[i];
        quad -= w * w / 4.0;
    }
    scale += quad.abs();
    lin + quad - 1e-13 * scale - 1e-300
}

/// Rounds a relaxed point into the box of the counts (never exceeding a column sum).
fn round_point(inst: &Inst, x: &[f64]) -> Vec<u32> {
    let (m_n, k) = (inst.m, inst.k);
    let mut out: Vec<u32> = x
        .iter()
        .enumerate()
        .map(|(i, &v)| {
            let cap = f64::from(inst.n[i % k]);
            v.round().clamp(0.0, cap) as u32
        })
        .collect();
    for s in 0..k {
        loop {
            let used: u64 = (0..m_n).map(|t| u64::from(out[t * k + s])).sum();
            if used <= u64::from(inst.n[s]) {
                break;
            }
            // Take a robot from the task whose value was rounded up the most.
            let mut best_t = 0;
            let mut best_excess = f64::NEG_INFINITY;
            for t in 0..m_n {
                let i = t * k + s;
                if out[i] > 0 {
                    let e = f64::from(out[i]) - x[i];
                    if e > best_excess {
                        best_excess = e;
                        best_t = t;
                    }
                }
            }
            out[best_t * k + s] -= 1;
        }
    }
    out
}

#[derive(Debug)]
struct Node {
    bound: f64,
    seq: u64,
    lo: Vec<u32>,
    hi: Vec<u32>,
    x: Option<Vec<f64>>,
}

impl PartialEq for Node {
    fn eq(&self, o: &Self) -> bool {
        self.cmp(o) == std::cmp::Ordering::Equal
    }
}
impl Eq for Node {}
impl PartialOrd for Node {
    fn partial_cmp(&self, o: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(o))
    }
}
impl Ord for Node {
    /// Max-heap order: smallest bound first, then oldest.
    fn cmp(&self, o: &Self) -> std::cmp::Ordering {
        o.bound
            .total_cmp(&self.bound)
            .then_with(|| o.seq.cmp(&self.seq))
    }
}

fn closes(bound: f64, inc: f64) -> bool {
    bound >= inc - ABS_TOL - REL_TOL * inc
}

/// Chooses the branching variable: most fractional, weighted by its trait magnitude.
fn branch_var(inst: &Inst, x: Option<&Vec<f64>>, lo: &[u32], hi: &[u32]) -> Option<(usize, u32)> {
    let k = inst.k;
    let mut best: Option<(usize, u32, f64)> = None;
    if let Some(x) = x {
        for i in 0..x.len() {
            if lo[i] >= hi[i] {
                continue;
            }
            let v = x[i].clamp(f64::from(lo[i]), f64::from(hi[i]));
            let f = v - v.floor();
            let frac = f.min(1.0 - f);
            if frac < 1e-6 {
                continue;
            }
            let s = i % k;
            let w: f64 = (0..inst.u).map(|j| inst.q[s * inst.u + j].powi(2)).sum();
            let score = frac * w.sqrt();
            if best.is_none_or(|b| score > b.2) {
                let split = (v.floor() as u32).clamp(lo[i], hi[i] - 1);
                best = Some((i, split, score));
            }
        }
    }
    if let Some((i, split, _)) = best {
        return Some((i, split));
    }
    // Integral (or no point): split the widest box in the middle.
    let mut widest: Option<(usize, u32)> = None;
    for i in 0..lo.len() {
        let w = hi[i] - lo[i];
        if w > 0 && widest.is_none_or(|(j, _)| w > hi[j] - lo[j]) {
            widest = Some((i, lo[i] + (w - 1) / 2));
        }
    }
    widest
}

impl Engine for RelaxEngine {
    fn run(
        &self,
        p: &CoalitionProblem,
        cover: bool,
        budget: &mut Budget,
        must_finish: bool,
        stop: Stop,
    ) -> Option<PhaseResult> {
        let inst = Inst::new(p, active_species(p));
        let (m_n, k) = (inst.m, inst.k);
        let s_n = p.n_species();
        let nx = m_n * k;
        let lo = vec![0u32; nx];
        let hi: Vec<u32> = (0..nx).map(|i| inst.n[i % k]).collect();
        let none = |proven: bool| PhaseResult {
            allocation: vec![vec![0; s_n]; m_n],
            allocation_found: false,
            lower_bound2: if proven { f64::INFINITY } else { 0.0 },
            proven,
        };
        let accept = |x: &[u32], merit: (f64, f64)| -> bool {
            !cover
                || merit.0 == 0.0 && {
                    let full = inst.expand(x, s_n);
                    super::evaluate(p, &full).1
                }
        };
        // Root relaxation.
        budget.tick(1);
        let root = relax(&inst, cover, &lo, &hi, budget);
        if root.bound == f64::INFINITY {
            return Some(none(true));
        }
        // Incumbent: local search from zero and from the rounded relaxation.
        let mut starts = vec![vec![0u32; nx]];
        if let Some(x) = &root.x {
            starts.insert(0, round_point(&inst, x));
        }
        let rounds = 20 + 2 * nx;
        let mut inc_x: Option<Vec<u32>> = None;
        let mut inc = f64::INFINITY;
        if let Some((x, merit)) = improve(&inst, cover, &starts, rounds, 15, budget)
            && accept(&x, merit)
        {
            inc = super::evaluate(p, &inst.expand(&x, s_n)).0;
            inc_x = Some(x);
        }
        if stop == Stop::AtFirst
            && let Some(x) = &inc_x
        {
            return Some(PhaseResult {
                allocation: inst.expand(x, s_n),
                allocation_found: true,
                lower_bound2: root.bound,
                proven: false,
            });
        }
        // Exact re-optimisation of species pairs and triples around the incumbent.
        if let Some(x) = &inc_x {
            let mut full = inst.expand(x, s_n);
            let d2 =
                super::lns::improve_species(p, cover, &mut full, &inst.active, budget, LNS_STEPS);
            if d2 < inc {
                inc = d2;
                let mut xi = vec![0u32; nx];
                for t in 0..m_n {
                    for (j, &sp) in inst.active.iter().enumerate() {
                        xi[t * k + j] = full[t][sp];
                    }
                }
                inc_x = Some(xi);
            }
        }
        if inc_x.is_none() && !cover && must_finish {
            inc_x = Some(vec![0; nx]);
            inc = super::evaluate(p, &inst.expand(&vec![0; nx], s_n)).0;
        }
        let mut heap = BinaryHeap::new();
        let mut seq = 0u64;
        let mut global_lb = root.bound;
        if !closes(root.bound, inc) {
            heap.push(Node {
                bound: root.bound,
                seq,
                lo,
                hi,
                x: root.x,
            });
        }
        let mut stopped = false;
        while let Some(node) = heap.pop() {
            if closes(node.bound, inc) {
                heap.clear();
                break;
            }
            global_lb = global_lb.max(node.bound.min(inc));
            let Some((i, split)) = branch_var(&inst, node.x.as_ref(), &node.lo, &node.hi) else {
                // Fully fixed box: evaluate the point itself.
                let xi = node.lo.clone();
                let full = inst.expand(&xi, s_n);
                if p.is_feasible(&full) {
                    let (c, cov) = super::evaluate(p, &full);
                    if (!cover || cov) && c < inc {
                        inc = c;
                        inc_x = Some(xi);
                    }
                }
                continue;
            };
            for side in 0..2 {
                if !budget.tick(1) || !budget.check_time() {
                    stopped = true;
                    break;
                }
                let (mut lo2, mut hi2) = (node.lo.clone(), node.hi.clone());
                if side == 0 {
                    hi2[i] = split;
                } else {
                    lo2[i] = split + 1;
                }
                let r = relax(&inst, cover, &lo2, &hi2, budget);
                let bound = r.bound.max(node.bound);
                if bound == f64::INFINITY {
                    continue;
                }
                // Cheap incumbent attempt from this node's point.
                if let Some(x) = &r.x {
                    let xi = round_point(&inst, x);
                    let mut ls = super::heuristic::Local::new(&inst, cover, xi);
                    ls.descend(10 * nx + 50);
                    let merit = ls.merit();
                    if accept(&ls.x, merit) {
                        let c = super::evaluate(p, &inst.expand(&ls.x, s_n)).0;
                        if c < inc && better((0.0, c), (0.0, inc), false) {
                            inc = c;
                            inc_x = Some(ls.x.clone());
                        }
                    }
                }
                if closes(bound, inc) {
                    continue;
                }
                seq += 1;
                heap.push(Node {
                    bound,
                    seq,
                    lo: lo2,
                    hi: hi2,
                    x: r.x,
                });
            }
            if stopped {
                // The popped node is only partly expanded: keep its bound.
                heap.push(node);
                break;
            }
        }
        let open_min = heap.iter().map(|n| n.bound).fold(f64::INFINITY, f64::min);
        let proven = heap.is_empty() && !stopped;
        let lower_bound2 = if proven {
            inc
        } else {
            global_lb.max(open_min.min(inc)).min(inc)
        };
        match inc_x {
            Some(x) => Some(PhaseResult {
                allocation: inst.expand(&x, s_n),
                allocation_found: true,
                lower_bound2,
                proven,
            }),
            None => Some(none(proven)),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::{CoverPolicy, brute_force};
    use nalgebra::DMatrix;

    fn small() -> CoalitionProblem {
        let q = DMatrix::from_row_slice(
            3,
            3,
            &[30.0, 400.0, 40.0, 60.0, 320.0, 30.0, 15.0, 480.0, 45.0],
        );
        let counts = vec![2, 3, 2];
        let totals: Vec<f64> = (0..3)
            .map(|u| (0..3).map(|s| f64::from(counts[s]) * q[(s, u)]).sum())
            .collect();
        let t = DMatrix::from_row_slice(2, 3, &[70.0, 900.0, 80.0, 100.0, 1000.0, 90.0]);
        CoalitionProblem::new(q, counts, totals, t).unwrap()
    }

    #[test]
    fn root_bound_is_below_optimum() {
        let p = small();
        let inst = Inst::new(&p, active_species(&p));
        let lo = vec![0; 6];
        let hi: Vec<u32> = (0..6).map(|i| inst.n[i % 3]).collect();
        let b = Budget::new(None, None);
        for cover in [false, true] {
            let r = relax(&inst, cover, &lo, &hi, &b);
            let policy = if cover {
                CoverPolicy::Require
            } else {
                CoverPolicy::Ignore
            };
            if let Some(bf) = brute_force(&p, policy) {
                assert!(r.bound <= bf.objective.powi(2) + 1e-12);
                assert!(r.bound >= 0.0);
            }
        }
    }

    #[test]
    fn engine_matches_brute_force() {
        let p = small();
        for cover in [false, true] {
            let mut b = Budget::new(None, Some(100_000));
            let res = RelaxEngine
                .run(&p, cover, &mut b, true, Stop::AtOptimum)
                .unwrap();
            let policy = if cover {
                CoverPolicy::Require
            } else {
                CoverPolicy::Ignore
            };
            let bf = brute_force(&p, policy);
            match bf {
                Some(bf) => {
                    assert!(res.proven);
                    assert!(res.allocation_found);
                    let d = super::super::evaluate(&p, &res.allocation).0.sqrt();
                    assert!((d - bf.objective).abs() < 1e-6, "{d} vs {}", bf.objective);
                }
                None => assert!(!res.allocation_found),
            }
        }
    }

    #[test]
    fn farkas_detects_uncoverable() {
        // One species with 4 robots of value 1; two tasks each need 3.
        let q = DMatrix::from_row_slice(1, 1, &[1.0]);
        let t = DMatrix::from_row_slice(2, 1, &[3.0, 3.0]);
        let p = CoalitionProblem::new(q, vec![4], vec![4.0], t).unwrap();
        let inst = Inst::new(&p, vec![0]);
        let r = relax(&inst, true, &[0, 0], &[4, 4], &Budget::new(None, None));
        assert_eq!(r.bound, f64::INFINITY);
    }

    fn random_problem(seed: u64) -> CoalitionProblem {
        let mut rng = super::super::heuristic::Rng::new(seed);
        let m = 2 + rng.below(2);
        let s = 2 + rng.below(2);
        let u = 2 + rng.below(2);
        let q = DMatrix::from_fn(s, u, |_, _| (5 + rng.below(60)) as f64);
        let counts: Vec<u32> = (0..s).map(|_| rng.below(4) as u32).collect();
        let totals: Vec<f64> = (0..u)
            .map(|j| {
                (0..s)
                    .map(|i| f64::from(counts[i]) * q[(i, j)])
                    .sum::<f64>()
                    .max(1.0)
            })
            .collect();
        let scale = [0.2, 0.5, 0.9][rng.below(3)];
        let t = DMatrix::from_fn(m, u, |_, j| {
            totals[j] * scale * (rng.below(100) as f64) / 100.0
        });
        CoalitionProblem::new(q, counts, totals, t).unwrap()
    }

    #[test]
    fn engine_matches_brute_force_on_random_tiny_teams() {
        for seed in 0..60u64 {
            let p = random_problem(seed);
            for cover in [false, true] {
                let mut b = Budget::new(None, Some(200_000));
                let res = RelaxEngine
                    .run(&p, cover, &mut b, true, Stop::AtOptimum)
                    .unwrap();
                let policy = if cover {
                    CoverPolicy::Require
                } else {
                    CoverPolicy::Ignore
                };
                let bf = brute_force(&p, policy);
                assert!(res.proven, "seed {seed} cover {cover}: not proven");
                match bf {
                    Some(bf) => {
                        assert!(res.allocation_found, "seed {seed}");
                        assert!(p.is_feasible(&res.allocation));
                        let (d2, cv) = super::super::evaluate(&p, &res.allocation);
                        assert!(!cover || cv);
                        let want = bf.objective.powi(2);
                        assert!(
                            (d2 - want).abs() <= 1e-9 * want.max(1e-6),
                            "seed {seed} cover {cover}: {d2} vs {want}"
                        );
                    }
                    None => assert!(!res.allocation_found, "seed {seed}: found a covering one"),
                }
            }
        }
    }
}

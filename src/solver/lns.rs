//! Large-neighbourhood search: re-optimise a few species exactly while the others stay fixed.
//!
//! With the columns of every species outside a subset `F` fixed, the remaining problem is again
//! a coalition program over `F` with targets `Y*_m - sum_{s not in F} x_ms Q_s` (same normalisers
//! `T_u`, same coverage test), small enough for the exact [`super::table`] engine. Subsets are
//! visited in a fixed order and each sub-solve has a fixed node limit, so the result depends only
//! on the problem and the budget. A candidate is accepted only if the full objective, recomputed
//! by [`super::evaluate`], strictly improves (and coverage is kept in coverage mode). It must
//! never return an allocation that breaks a column sum or loses coverage.

// Index loops mirror the formulas (several arrays share one index).
#![allow(clippy::needless_range_loop)]

use nalgebra::DMatrix;

use super::budget::Budget;
use super::table::TableEngine;
use super::{CoalitionProblem, Engine, Stop, evaluate};

/// Node limit of one exact sub-solve.
const SUB_NODES: u64 = 500;

/// Species subsets of size 2 and 3 over `species`, in a fixed order (triples interleaved with
/// pairs so that both neighbourhoods are tried early).
fn subsets(species: &[usize]) -> Vec<Vec<usize>> {
    let n = species.len();
    let mut pairs = Vec::new();
    let mut triples = Vec::new();
    for a in 0..n {
        for b in a + 1..n {
            pairs.push(vec![species[a], species[b]]);
            for c in b + 1..n {
                triples.push(vec![species[a], species[b], species[c]]);
            }
        }
    }
    let mut out = Vec::with_capacity(pairs.len() + triples.len());
    let mut pi = pairs.into_iter();
    let mut ti = triples.into_iter();
    loop {
        let t = ti.next();
        let p = pi.next();
        if t.is_none() && p.is_none() {
            break;
        }
        out.extend(t);
        out.extend(p);
    }
    out
}

/// Improves `alloc` (full M x S rows) in place; returns its final `D^2`. `cover`: keep coverage.
/// Stops after a full cycle of subsets without improvement, after `max_steps` sub-solves, or
/// once 70% of a time limit has elapsed.
pub(crate) fn improve_species(
    p: &CoalitionProblem,
    cover: bool,
    alloc: &mut Vec<Vec<u32>>,
    active: &[usize],
    budget: &mut Budget,
    max_steps: usize,
) -> f64 {
    let (m_n, u_n) = (p.n_tasks(), p.n_traits());
    let (mut best, mut covered) = evaluate(p, alloc);
    if cover && !covered {
        return best;
    }
    let subs = subsets(active);
    if subs.is_empty() {
        return best;
    }
    let mut since_improved = 0usize;
    let mut steps = 0usize;
    let mut i = 0usize;
    while since_improved < subs.len() && steps < max_steps {
        // Leave part of a time limit to the branch and bound (safety net, not the rule).
        if budget.exhausted() || !budget.check_time() || budget.time_fraction() > 0.7 {
            break;
        }
        let f = &subs[i % subs.len()];
        i += 1;
        steps += 1;
        since_improved += 1;
        // Sub-problem over the species in `f`.
        let q = DMatrix::from_fn(f.len(), u_n, |a, u| p.q()[(f[a], u)]);
        let counts: Vec<u32> = f.iter().map(|&s| p.counts()[s]).collect();
        let target = DMatrix::from_fn(m_n, u_n, |m, u| {
            let mut fixed = 0.0;
            for s in 0..p.n_species() {
                if !f.contains(&s) {
                    fixed += f64::from(alloc[m][s]) * p.q()[(s, u)];
                }
            }
            p.target()[(m, u)] - fixed
        });
        let Ok(sub) = CoalitionProblem::new(q, counts, p.totals().to_vec(), target) else {
            continue;
        };
        if !super::table::fits(&sub) {
            continue;
        }
        let mut sub_budget = Budget::new(budget.time_left(), Some(SUB_NODES));
        let res = TableEngine.run(&sub, cover, &mut sub_budget, false, Stop::AtOptimum);
        budget.tick(sub_budget.nodes().max(1));
        let Some(res) = res else { continue };
        if !res.allocation_found {
            continue;
        }
        let mut cand = alloc.clone();
        for m in 0..m_n {
            for (a, &s) in f.iter().enumerate() {
                cand[m][s] = res.allocation[m][a];
            }
        }
        if !p.is_feasible(&cand) {
            continue;
        }
        let (c, cv) = evaluate(p, &cand);
        if (!cover || cv) && c < best * (1.0 - 1e-12) {
            best = c;
            covered = cv;
            *alloc = cand;
            since_improved = 0;
        }
    }
    let _ = covered;
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn subsets_cover_pairs_and_triples() {
        let s = subsets(&[0, 1, 2, 3]);
        assert_eq!(s.len(), 6 + 4);
        assert!(s.contains(&vec![1, 3]));
        assert!(s.contains(&vec![0, 2, 3]));
        assert!(subsets(&[5]).is_empty());
    }

    #[test]
    fn lns_reaches_exact_target_and_keeps_counts() {
        // 4 species, 3 tasks; the target is an exact allocation.
        let q = DMatrix::from_row_slice(4, 2, &[3.0, 1.0, 1.0, 4.0, 2.0, 2.0, 5.0, 1.0]);
        let counts = vec![3, 3, 3, 3];
        let totals = vec![33.0, 24.0];
        let x = [[1u32, 0, 2, 0], [0, 2, 0, 1], [2, 1, 0, 1]];
        let target = DMatrix::from_fn(3, 2, |m, u| {
            (0..4).map(|s| f64::from(x[m][s]) * q[(s, u)]).sum()
        });
        let p = CoalitionProblem::new(q, counts, totals, target).unwrap();
        // Start from the exact allocation with species 0 and 1 scrambled: the pair {0, 1}
        // (or a triple containing it) restores an exact match.
        let mut alloc: Vec<Vec<u32>> = x.iter().map(|r| r.to_vec()).collect();
        alloc[0][0] = 0;
        alloc[1][1] = 0;
        alloc[2][0] = 3;
        alloc[0][1] = 2;
        let mut b = Budget::new(None, None);
        let d2 = improve_species(&p, false, &mut alloc, &[0, 1, 2, 3], &mut b, 1000);
        assert!(p.is_feasible(&alloc));
        assert!(d2 < 1e-20, "{d2}");
    }
}

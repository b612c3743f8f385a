//! `solve` against the exhaustive `brute_force` oracle on random small teams.
//!
//! Instances: 3-4 tasks, 3-5 species, counts up to 8 (shrunk until the allocation space is at
//! most `MAX_ALLOCS`), 2-3 traits in the paper's ranges; targets from a random allocation
//! perturbed, scaled up, or above the team totals (uncoverable). Every returned allocation must
//! respect the column sums; the exact solve must match the oracle's objective within 1e-9 and its
//! coverage flag, and time- or node-limited runs must return lower_bound <= objective.

use std::time::Duration;

use cocoa::solver::{CoalitionProblem, CoverPolicy, SolveOptions, SolverError, brute_force, solve};
use nalgebra::DMatrix;
use proptest::prelude::*;

const MAX_ALLOCS: u128 = 400_000;

fn allocs(counts: &[u32], m: usize) -> u128 {
    counts
        .iter()
        .map(|&n| {
            let mut c: u128 = 1;
            for i in 1..=m as u128 {
                c = c * (u128::from(n) + i) / i;
            }
            c
        })
        .product()
}

#[derive(Debug, Clone)]
struct Case {
    q: Vec<Vec<f64>>,
    counts: Vec<u32>,
    target: Vec<Vec<f64>>,
}

fn case() -> impl Strategy<Value = Case> {
    (3usize..=4, 3usize..=5, 2usize..=3)
        .prop_flat_map(|(m, s, u)| {
            let ranges = [(10.0, 70.0), (300.0, 500.0), (25.0, 50.0)];
            let q = proptest::collection::vec(
                (0..u)
                    .map(|j| (ranges[j].0..ranges[j].1).prop_map(|v: f64| v.round()))
                    .collect::<Vec<_>>(),
                s,
            );
            let counts = proptest::collection::vec(0u32..=8, s);
            let picks = proptest::collection::vec(proptest::collection::vec(0u32..=8, s), m);
            let noise = proptest::collection::vec(proptest::collection::vec(-0.3f64..0.3, u), m);
            let kind = 0u8..4;
            (q, counts, picks, noise, kind, Just(m))
        })
        .prop_map(|(q, mut counts, picks, noise, kind, m)| {
            let s = counts.len();
            while allocs(&counts, m) > MAX_ALLOCS {
                let i = (0..s).max_by_key(|&i| (counts[i], i)).unwrap_or(0);
                counts[i] -= 1;
            }
            let u = q[0].len();
            // A random allocation within the counts (greedy in task order).
            let mut left = counts.clone();
            let mut target = vec![vec![0.0; u]; m];
            for t in 0..m {
                for sp in 0..s {
                    let take = picks[t][sp].min(left[sp]) / 2;
                    left[sp] -= take;
                    for j in 0..u {
                        target[t][j] += f64::from(take) * q[sp][j];
                    }
                }
            }
            let totals: Vec<f64> = (0..u)
                .map(|j| (0..s).map(|sp| f64::from(counts[sp]) * q[sp][j]).sum())
                .collect();
            for t in 0..m {
                for j in 0..u {
                    let base = target[t][j];
                    target[t][j] = match kind {
                        0 => base,                                       // exactly reachable
                        1 => (base * (1.0 + noise[t][j])).max(0.0),      // perturbed
                        2 => base * 1.6 + noise[t][j] * totals[j] * 0.2, // often jointly uncoverable
                        _ => totals[j] * (0.9 + noise[t][j].abs()),      // above team totals
                    };
                }
            }
            Case { q, counts, target }
        })
}

fn problem(c: &Case) -> Option<CoalitionProblem> {
    let s = c.counts.len();
    let u = c.q[0].len();
    let q = DMatrix::from_fn(s, u, |i, j| c.q[i][j]);
    let totals: Vec<f64> = (0..u)
        .map(|j| (0..s).map(|i| f64::from(c.counts[i]) * c.q[i][j]).sum())
        .collect();
    if totals.iter().any(|&t| t <= 0.0) {
        return None;
    }
    let t = DMatrix::from_fn(c.target.len(), u, |i, j| c.target[i][j]);
    CoalitionProblem::new(q, c.counts.clone(), totals, t).ok()
}

fn column_sums_ok(p: &CoalitionProblem, a: &[Vec<u32>]) -> bool {
    a.len() == p.n_tasks()
        && (0..p.n_species()).all(|s| a.iter().map(|r| r[s]).sum::<u32>() <= p.counts()[s])
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 240, ..ProptestConfig::default() })]

    #[test]
    fn solve_matches_brute_force(c in case()) {
        let Some(p) = problem(&c) else { return Ok(()); };
        for cover in [CoverPolicy::Prefer, CoverPolicy::Ignore, CoverPolicy::Require] {
            let opts = SolveOptions { cover, ..SolveOptions::default() };
            let got = solve(&p, &opts);
            let want = brute_force(&p, cover);
            match (got, want) {
                (Ok(g), Some(w)) => {
                    prop_assert!(column_sums_ok(&p, &g.allocation));
                    prop_assert!(g.optimal, "not optimal: {:?}", g);
                    prop_assert_eq!(g.covered, w.covered);
                    prop_assert!((g.objective - w.objective).abs() < 1e-9,
                        "{:?}: solve {} vs brute {}", cover, g.objective, w.objective);
                    prop_assert!((g.lower_bound - g.objective).abs() < 1e-12);
                    if cover == CoverPolicy::Prefer {
                        prop_assert_eq!(g.cover_proven_impossible, !w.covered);
                    }
                }
                (Err(SolverError::NotCoverable), None) => {
                    prop_assert_eq!(cover, CoverPolicy::Require);
                }
                (g, w) => prop_assert!(false, "{:?}: solve {:?} vs brute {:?}", cover, g, w),
            }
        }
    }

    #[test]
    fn limited_runs_are_valid(c in case(), nodes in 1u64..6) {
        let Some(p) = problem(&c) else { return Ok(()); };
        let exact = brute_force(&p, CoverPolicy::Prefer);
        for opts in [
            SolveOptions { node_limit: Some(nodes), ..SolveOptions::default() },
            SolveOptions { time_limit: Some(Duration::ZERO), ..SolveOptions::default() },
        ] {
            let g = solve(&p, &opts).expect("Prefer always yields an allocation");
            prop_assert!(column_sums_ok(&p, &g.allocation));
            prop_assert!(g.lower_bound <= g.objective + 1e-15);
            prop_assert!(g.lower_bound >= 0.0);
            if let Some(w) = &exact {
                if g.covered == w.covered {
                    prop_assert!(g.objective >= w.objective - 1e-9);
                    prop_assert!(g.lower_bound <= w.objective + 1e-9);
                }
                if g.optimal {
                    prop_assert!((g.objective - w.objective).abs() < 1e-9);
                }
            }
        }
    }
}

#[test]
fn deterministic_for_same_input() {
    let c = Case {
        q: vec![
            vec![30.0, 400.0, 40.0],
            vec![60.0, 320.0, 30.0],
            vec![15.0, 480.0, 45.0],
            vec![45.0, 350.0, 28.0],
        ],
        counts: vec![7, 3, 5, 4],
        target: vec![
            vec![150.0, 2100.0, 190.0],
            vec![120.0, 1500.0, 130.0],
            vec![100.0, 1900.0, 150.0],
        ],
    };
    let p = problem(&c).unwrap();
    let opts = SolveOptions {
        node_limit: Some(50),
        ..SolveOptions::default()
    };
    let a = solve(&p, &opts).unwrap();
    let b = solve(&p, &opts).unwrap();
    assert_eq!(a, b);
    let full = solve(&p, &SolveOptions::default()).unwrap();
    let w = brute_force(&p, CoverPolicy::Prefer).unwrap();
    assert!(full.optimal);
    assert!((full.objective - w.objective).abs() < 1e-9);
}

/// A 10 x 10 x 100 team: too large for tables, so the relaxation engine runs.
fn large_case(scale: f64) -> CoalitionProblem {
    let s = 10;
    let q = DMatrix::from_fn(s, 3, |i, j| {
        let base = [10.0, 300.0, 25.0][j];
        let span = [60.0, 200.0, 25.0][j];
        (base + span * (((i * 7 + j * 3) % 10) as f64) / 10.0).round()
    });
    let counts = vec![10u32; s];
    let totals: Vec<f64> = (0..3)
        .map(|j| (0..s).map(|i| 10.0 * q[(i, j)]).sum())
        .collect();
    let target = DMatrix::from_fn(10, 3, |m, j| {
        totals[j] * scale * (0.5 + ((m * 5 + j) % 7) as f64 / 7.0)
    });
    CoalitionProblem::new(q, counts, totals, target).unwrap()
}

#[test]
fn large_runs_are_deterministic_under_a_node_limit() {
    let p = large_case(0.08);
    let opts = SolveOptions {
        node_limit: Some(400),
        ..SolveOptions::default()
    };
    let a = solve(&p, &opts).unwrap();
    let b = solve(&p, &opts).unwrap();
    assert_eq!(a, b);
    assert!(column_sums_ok(&p, &a.allocation));
    assert!(a.lower_bound <= a.objective);
    assert!(a.lower_bound >= 0.0);
}

#[test]
fn large_time_limited_run_is_valid() {
    let p = large_case(0.08);
    let g = solve(
        &p,
        &SolveOptions {
            time_limit: Some(Duration::from_millis(50)),
            ..SolveOptions::default()
        },
    )
    .unwrap();
    assert!(column_sums_ok(&p, &g.allocation));
    assert!(g.lower_bound <= g.objective);
}

#[test]
fn large_uncoverable_is_proven_and_required_errs() {
    // Every task asks for more than half of the team in every trait.
    let p = large_case(0.6);
    let g = solve(
        &p,
        &SolveOptions {
            node_limit: Some(300),
            ..SolveOptions::default()
        },
    )
    .unwrap();
    assert!(!g.covered && g.cover_proven_impossible);
    assert!(column_sums_ok(&p, &g.allocation));
    let r = solve(
        &p,
        &SolveOptions {
            cover: CoverPolicy::Require,
            node_limit: Some(300),
            ..SolveOptions::default()
        },
    );
    assert_eq!(r, Err(SolverError::NotCoverable));
}

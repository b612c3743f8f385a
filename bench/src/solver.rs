//! `cocoa-bench solver`: the coalition solver on paper-size and 10 x 10 x 100 teams.
//!
//! (a) Paper-size (3 tasks, 4 species, counts 1-10, traits in [10-70, 300-500, 25-50]) with
//! coverage preferred: time to a proven optimum, against `brute_force` on the same instances in
//! the same run (speed ratio, and a check that both agree on `D` within 1e-9). (b) 10 tasks x 10
//! species x 10 robots each, 3-4 traits, 50 ms limit: time, fraction proven optimal and the
//! relative gap `(D - lower_bound) / D` of the unproven ones. Instances come from a fixed-seed
//! generator; targets are random allocations perturbed, exact, or uncoverable. It must never
//! report a figure it did not measure in this run.

use std::time::{Duration, Instant};

use anyhow::Context;
use nalgebra::DMatrix;
use serde_json::json;

use cocoa::solver::{
    CoalitionProblem, CoverPolicy, SolveOptions, allocation_count, brute_force, solve,
};

/// Largest allocation space sent to the brute-force baseline (seconds per instance beyond).
const BRUTE_BENCH_MAX: u128 = 50_000_000;

struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn unit(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
    fn int(&mut self, lo: u32, hi: u32) -> u32 {
        lo + (self.next() % u64::from(hi - lo + 1)) as u32
    }
}

const RANGES: [(f64, f64); 4] = [(10.0, 70.0), (300.0, 500.0), (25.0, 50.0), (5.0, 20.0)];

/// Target kinds: 0 perturbed allocation, 1 exact allocation, 2 uncoverable.
fn instance(
    rng: &mut Rng,
    m: usize,
    counts: Vec<u32>,
    u: usize,
    kind: u8,
) -> anyhow::Result<CoalitionProblem> {
    let s = counts.len();
    let mut q = DMatrix::zeros(s, u);
    for i in 0..s {
        for j in 0..u {
            q[(i, j)] = rng.range(RANGES[j].0, RANGES[j].1).round();
        }
    }
    let totals: Vec<f64> = (0..u)
        .map(|j| (0..s).map(|i| f64::from(counts[i]) * q[(i, j)]).sum())
        .collect();
    // Random allocation: each robot goes to a random task or stays idle (1 in m + 1).
    let mut x = vec![vec![0u32; s]; m];
    for (i, &n) in counts.iter().enumerate() {
        for _ in 0..n {
            let t = (rng.next() % (m as u64 + 1)) as usize;
            if t < m {
                x[t][i] += 1;
            }
        }
    }
    let mut target = DMatrix::zeros(m, u);
    for t in 0..m {
        for j in 0..u {
            let y: f64 = (0..s).map(|i| f64::from(x[t][i]) * q[(i, j)]).sum();
            target[(t, j)] = match kind {
                0 => (y * rng.range(0.8, 1.2)).max(0.0),
                1 => y,
                _ => totals[j] * rng.range(0.45, 0.75),
            };
        }
    }
    Ok(CoalitionProblem::new(q, counts, totals, target)?)
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn sorted(mut v: Vec<f64>) -> Vec<f64> {
    v.sort_by(f64::total_cmp);
    v
}

fn ms(d: Duration) -> f64 {
    d.as_secs_f64() * 1e3
}

/// Runs both parts and returns the figures as JSON.
pub fn run(seed: u64, instances: usize) -> anyhow::Result<serde_json::Value> {
    let n = instances.max(1);
    let mut rng = Rng(seed ^ 0xC0C0_A501_7E55_0001);

    // (a) Paper size.
    let mut t_solve_all = Vec::new();
    let mut t_solve = Vec::new();
    let mut t_brute = Vec::new();
    let mut mismatches = 0usize;
    let mut not_proven = 0usize;
    let mut uncovered = 0usize;
    for i in 0..n {
        let counts: Vec<u32> = (0..4).map(|_| rng.int(1, 10)).collect();
        let kind = match i % 5 {
            0..=2 => 0,
            3 => 1,
            _ => 2,
        };
        let p = instance(&mut rng, 3, counts, 3, kind)?;
        let start = Instant::now();
        let sol = solve(&p, &SolveOptions::default())?;
        let elapsed = ms(start.elapsed());
        t_solve_all.push(elapsed);
        if allocation_count(&p) <= BRUTE_BENCH_MAX {
            t_solve.push(elapsed);
            let start = Instant::now();
            let bf = brute_force(&p, CoverPolicy::Prefer)
                .context("brute force refused a paper-size team")?;
            t_brute.push(ms(start.elapsed()));
            if (sol.objective - bf.objective).abs() > 1e-9 || sol.covered != bf.covered {
                mismatches += 1;
            }
        }
        if !sol.optimal {
            not_proven += 1;
        }
        if !sol.covered {
            uncovered += 1;
        }
    }
    let ta = sorted(t_solve_all);
    let ts = sorted(t_solve);
    let tb = sorted(t_brute);
    let paper = json!({
        "instances": n,
        "solve_ms": {"median": quantile(&ta, 0.5), "p90": quantile(&ta, 0.9), "worst": quantile(&ta, 1.0)},
        "brute_compared": tb.len(),
        "brute_max_allocations": BRUTE_BENCH_MAX as f64,
        "solve_ms_on_compared": {"median": quantile(&ts, 0.5), "p90": quantile(&ts, 0.9), "worst": quantile(&ts, 1.0)},
        "brute_ms": {"median": quantile(&tb, 0.5), "p90": quantile(&tb, 0.9), "worst": quantile(&tb, 1.0)},
        "median_speed_ratio": quantile(&tb, 0.5) / quantile(&ts, 0.5).max(1e-9),
        "total_speed_ratio": tb.iter().sum::<f64>() / ts.iter().sum::<f64>().max(1e-9),
        "mismatches": mismatches,
        "not_proven": not_proven,
        "uncovered": uncovered,
    });

    // (b) 10 x 10 x 100 with a 50 ms limit.
    let limit = Duration::from_millis(50);
    let mut t_large = Vec::new();
    let mut gaps = Vec::new();
    let mut proven = 0usize;
    let mut large_uncovered = 0usize;
    let mut cover_impossible = 0usize;
    for i in 0..n {
        let u = 3 + i % 2;
        let kind = match i % 5 {
            0..=2 => 0,
            3 => 1,
            _ => 2,
        };
        let p = instance(&mut rng, 10, vec![10; 10], u, kind)?;
        let start = Instant::now();
        let sol = solve(
            &p,
            &SolveOptions {
                cover: CoverPolicy::Prefer,
                time_limit: Some(limit),
                node_limit: None,
            },
        )?;
        t_large.push(ms(start.elapsed()));
        anyhow::ensure!(
            p.is_feasible(&sol.allocation),
            "infeasible allocation returned"
        );
        if sol.optimal {
            proven += 1;
        } else {
            let gap = if sol.objective > 0.0 {
                (sol.objective - sol.lower_bound) / sol.objective
            } else {
                0.0
            };
            gaps.push(gap);
        }
        if !sol.covered {
            large_uncovered += 1;
            if sol.cover_proven_impossible {
                cover_impossible += 1;
            }
        }
    }
    let tl = sorted(t_large);
    let g = sorted(gaps);
    let large = json!({
        "instances": n,
        "time_limit_ms": ms(limit),
        "solve_ms": {"median": quantile(&tl, 0.5), "p90": quantile(&tl, 0.9), "worst": quantile(&tl, 1.0)},
        "proven_fraction": proven as f64 / n as f64,
        "unproven": g.len(),
        "relative_gap": {"min": quantile(&g, 0.0), "median": quantile(&g, 0.5), "p90": quantile(&g, 0.9), "max": quantile(&g, 1.0)},
        "uncovered": large_uncovered,
        "cover_proven_impossible": cover_impossible,
    });

    println!("solver benchmark (seed {seed}, {n} instances per size)");
    println!("{:<34} {:>10} {:>10} {:>10}", "", "median", "p90", "worst");
    println!(
        "{:<34} {:>10.3} {:>10.3} {:>10.3}",
        "paper-size solve, all (ms)",
        quantile(&ta, 0.5),
        quantile(&ta, 0.9),
        quantile(&ta, 1.0)
    );
    println!(
        "{:<34} {:>10.3} {:>10.3} {:>10.3}",
        "paper-size solve, compared (ms)",
        quantile(&ts, 0.5),
        quantile(&ts, 0.9),
        quantile(&ts, 1.0)
    );
    println!(
        "{:<34} {:>10.3} {:>10.3} {:>10.3}",
        "paper-size brute force (ms)",
        quantile(&tb, 0.5),
        quantile(&tb, 0.9),
        quantile(&tb, 1.0)
    );
    println!(
        "paper-size: brute force on {} of {n} (<= {BRUTE_BENCH_MAX} allocations); speed ratio (median) {:.0}x, mismatches {mismatches}, not proven {not_proven}, uncovered {uncovered}",
        tb.len(),
        quantile(&tb, 0.5) / quantile(&ts, 0.5).max(1e-9)
    );
    println!(
        "{:<34} {:>10.3} {:>10.3} {:>10.3}",
        "10x10x100 solve, 50 ms limit (ms)",
        quantile(&tl, 0.5),
        quantile(&tl, 0.9),
        quantile(&tl, 1.0)
    );
    println!(
        "10x10x100: proven {proven}/{n}; gap of unproven min {:.3} median {:.3} p90 {:.3} max {:.3}; uncovered {large_uncovered} (proven impossible {cover_impossible})",
        quantile(&g, 0.0),
        quantile(&g, 0.5),
        quantile(&g, 0.9),
        quantile(&g, 1.0)
    );
    Ok(json!({"seed": seed, "paper": paper, "large": large}))
}

#[cfg(test)]
mod tests {
    #[test]
    #[ignore = "benchmark; run in release"]
    fn bench_solver_runs() {
        let n = std::env::var("COCOA_BENCH_N")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(40);
        let v = super::run(1, n).unwrap();
        println!("{v}");
        assert_eq!(v["paper"]["mismatches"], 0);
    }

    #[test]
    fn quantiles() {
        let v = super::sorted(vec![3.0, 1.0, 2.0]);
        assert_eq!(super::quantile(&v, 0.5), 2.0);
        assert_eq!(super::quantile(&v, 1.0), 3.0);
        assert!(super::quantile(&[], 0.5).is_nan());
    }
}

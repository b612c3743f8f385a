//! `cocoa-bench scaling`: one `allocation-ucb` proposal on a large team (8 tasks, 8 species of
//! 15 robots = 120 robots, 4 traits; a per-task species box of 16^8 = 4.3e9 rows, far beyond any
//! exact search) once 400 observations are in, against the uniform random proposal on the same
//! team in the same run; and what CMTAB's construction does at that size.
//!
//! The problem is drawn by the benchmark generator (`generate_sized`, Gaussian-bump maps placed
//! on a random target allocation). `allocation-ucb` runs 400 trials against the noise-free
//! ground truth, then `samples` proposals are timed (each followed by its observation). For
//! CMTAB the default options are checked, and with the smallest coarse grid that admits 8 tasks
//! the strict projections that build its initial balls are timed on three points of `Y_D`, each
//! capped at 20 s (CMTAB itself has no cap, only the node limit), and multiplied by `|Y_D|`: a
//! lower bound on the build, which is one uninterruptible loop before the first proposal.

use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::DMatrix;
use serde_json::json;

use cocoa::domain::Team;
use cocoa::mission::Mission;
use cocoa::sim::generate::{Shape, generate_sized};
use cocoa::solver::{CoalitionProblem, CoverPolicy, SolveOptions, SolverError, solve};
use cocoa::strategy::{PROJECTION_NODE_LIMIT, StrategySpec, cmtab};

const TASKS: usize = 8;
const COUNTS: [u32; 8] = [15; 8];
const TRAITS: usize = 4;
const WARMUP: usize = 400;
/// Wall-clock cap of one timed CMTAB projection (its own runs have none: only a node limit).
const PROBE_LIMIT_S: u64 = 20;

fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * q).round() as usize]
}

pub fn run(seed: u64, samples: usize) -> anyhow::Result<serde_json::Value> {
    let samples = samples.clamp(5, 100);
    let spec = generate_sized(seed, Shape::GaussianBump, TASKS, &COUNTS, TRAITS);
    let team = Team::new(&spec.traits, &spec.species)?;
    let truth = spec.ground_truth.clone();
    let rewards = |rows: &[Vec<u32>]| -> Vec<f64> {
        rows.iter()
            .enumerate()
            .map(|(m, row)| truth.reward(m, &team.aggregate_row(row)))
            .collect()
    };
    println!(
        "{}: {TASKS} tasks, {} species, {} robots, {TRAITS} traits; {} cores",
        spec.name,
        COUNTS.len(),
        COUNTS.iter().sum::<u32>(),
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    let mut rows = Vec::new();
    let mut random_p50 = f64::NAN;
    for name in ["random", "allocation-ucb"] {
        let spec = StrategySpec::by_name(name).expect("known strategy");
        let mut mission = Mission::new(&spec_tasks(), team.clone(), WARMUP + samples, seed, spec)?;
        let bar = ProgressBar::new((WARMUP + samples) as u64);
        bar.set_style(ProgressStyle::with_template(
            "{prefix:>15} {bar:40} {pos}/{len} trials {elapsed}",
        )?);
        bar.set_prefix(name);
        let start = Instant::now();
        let mut best = f64::NEG_INFINITY;
        for _ in 0..WARMUP {
            let s = mission.ask()?;
            let r = rewards(s.proposal.allocation.rows());
            best = best.max(r.iter().sum());
            mission.tell(s.proposal.allocation.rows().to_vec(), &r)?;
            bar.inc(1);
        }
        let warmup = start.elapsed().as_secs_f64();
        let (mut asks, mut tells) = (Vec::new(), Vec::new());
        let mut reasons = std::collections::BTreeSet::new();
        for _ in 0..samples {
            let t0 = Instant::now();
            let s = mission.ask()?;
            asks.push(t0.elapsed().as_secs_f64() * 1e3);
            reasons.insert(s.proposal.reason.clone());
            let r = rewards(s.proposal.allocation.rows());
            best = best.max(r.iter().sum());
            let t1 = Instant::now();
            mission.tell(s.proposal.allocation.rows().to_vec(), &r)?;
            tells.push(t1.elapsed().as_secs_f64() * 1e3);
            bar.inc(1);
        }
        bar.finish_and_clear();
        let (p50, p90, max) = (
            quantile(&mut asks, 0.5),
            quantile(&mut asks, 0.9),
            quantile(&mut asks, 1.0),
        );
        let tell = quantile(&mut tells, 0.5);
        if name == "random" {
            random_p50 = p50;
        }
        println!(
            "{name:<15} ask p50 {p50:8.2} ms  p90 {p90:8.2}  max {max:8.2}  tell p50 {tell:7.2} ms  ask/random {:7.1}  best total {best:7.2} ({:.3} of the peak bound; {:?}; first {WARMUP} trials {warmup:.1} s)",
            p50 / random_p50,
            best / peak_bound(&truth),
            reasons
        );
        rows.push(
            json!({"strategy": name, "ask_p50_ms": p50, "ask_p90_ms": p90, "ask_max_ms": max,
            "tell_p50_ms": tell, "ask_ratio_to_random": p50 / random_p50, "best_total": best,
            "reasons": reasons, "first_trials_s": warmup}),
        );
    }
    let bound = peak_bound(&spec.ground_truth);
    println!("sum of the per-task peaks (no allocation earns more): {bound:.2}");
    let cmtab = cmtab_at_size(&team)?;
    Ok(
        json!({"problem": spec.name, "observations": WARMUP, "samples": samples,
        "strategies": rows, "peak_bound": bound, "cmtab": cmtab}),
    )
}

fn spec_tasks() -> Vec<String> {
    (1..=TASKS).map(|m| format!("task-{m}")).collect()
}

/// The sum of the per-task peaks: no allocation earns more, so `best / bound` is a lower
/// bound on the fraction of the (unknown) optimum reached.
fn peak_bound(truth: &cocoa::sim::GroundTruth) -> f64 {
    (0..TASKS).map(|m| truth.reward_scale(m)).sum()
}

/// CMTAB at this size: the default check, then strict-projection timings of its build.
fn cmtab_at_size(team: &Team) -> anyhow::Result<serde_json::Value> {
    let default = StrategySpec::by_name("cmtab").expect("known");
    let refusal = default.check(TASKS, TRAITS).err().map(|(field, reason)| {
        println!("cmtab (default options): refused — {field}: {reason}");
        format!("{field}: {reason}")
    });
    let d = TASKS as i64 + 1;
    let tuples = cmtab::coarse_tuples(TASKS, d);
    let coarse = (tuples.len() as f64).powi(TRAITS as i32);
    let totals = team.active_totals();
    let probes = 3.min(coarse as usize);
    let limit = Duration::from_secs(PROBE_LIMIT_S);
    let (mut times, mut settled) = (Vec::new(), 0);
    for k in 0..probes {
        // Spread the probes over Y_D (mixed radix over the traits, trait 0 slowest).
        let mut index = (k as f64 * coarse / probes as f64) as usize;
        let mut target = DMatrix::zeros(TASKS, TRAITS);
        for u in (0..TRAITS).rev() {
            let t = &tuples[index % tuples.len()];
            index /= tuples.len();
            for m in 0..TASKS {
                target[(m, u)] = t[m] as f64 / d as f64 * totals[u];
            }
        }
        println!(
            "cmtab: strict projection {} of {probes} (at most {PROBE_LIMIT_S} s) ...",
            k + 1
        );
        let problem =
            CoalitionProblem::new(team.active_q(), team.counts(), totals.clone(), target)?;
        let options = SolveOptions {
            cover: CoverPolicy::Require,
            time_limit: Some(limit),
            node_limit: Some(PROJECTION_NODE_LIMIT),
        };
        let t0 = Instant::now();
        let outcome = solve(&problem, &options);
        times.push(t0.elapsed().as_secs_f64());
        // Settled: proven optimal, or proven that nothing covers the target.
        settled += usize::from(match &outcome {
            Ok(solution) => solution.optimal,
            Err(SolverError::NotCoverable) => true,
            Err(_) => false,
        });
    }
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    let build = mean * coarse;
    println!(
        "cmtab (coarse_intervals = {d}, the smallest that admits {TASKS} tasks): |Y_D| = {coarse:.0}; strict projections took {mean:.1} s on average ({settled} of {probes} settled within {PROBE_LIMIT_S} s) => building its initial balls takes at least {:.1} hours before the first proposal",
        build / 3600.0
    );
    Ok(
        json!({"default_refusal": refusal, "coarse_intervals": d, "coarse_set_size": coarse,
        "projection_mean_s": mean, "probe_limit_s": PROBE_LIMIT_S, "probes": probes,
        "probes_settled": settled, "build_lower_bound_s": build}),
    )
}

//! `cocoa-bench env`: one evaluation of the emergency-response scenario (the three tasks, one
//! episode each) for team [4, 4, 4, 3] and its hand-set allocation
//! `[[4,0,0,1],[0,4,0,1],[0,0,4,1]]`, on one thread, against the straightforward
//! implementation in the same run: the barrier certificate as a clarabel QP every step instead
//! of Hildreth's method on the steps that need it. A second part times the coverage reward's
//! area: the exact union of discs against counting 1 cm pixels. Every figure is measured here.

use std::time::Instant;

use anyhow::Context;
use serde_json::{Value, json};

use cocoa::env::geometry::{ARENA, Disc, Point, sampled_union_area, union_area_in};
use cocoa::env::{Avoidance, CoverageArea, Emergency, Options, episode_seed};

const HAND_SET: [[u32; 4]; 3] = [[4, 0, 0, 1], [0, 4, 0, 1], [0, 0, 4, 1]];

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn median(values: &mut [f64]) -> f64 {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n == 0 {
        return f64::NAN;
    }
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

/// Milliseconds per evaluation (each a new seed) and the total reward of each.
fn time_evaluations(
    scenario: &Emergency,
    episodes: usize,
    seed: u64,
) -> anyhow::Result<(Vec<f64>, Vec<f64>)> {
    let rows: Vec<Vec<u32>> = HAND_SET.iter().map(|r| r.to_vec()).collect();
    let mut times = Vec::with_capacity(episodes);
    let mut totals = Vec::with_capacity(episodes);
    for k in 0..episodes {
        let start = Instant::now();
        let rewards = scenario.episode(&rows, episode_seed(seed, k as u64))?;
        times.push(start.elapsed().as_secs_f64() * 1e3);
        totals.push(rewards.iter().sum::<f64>());
    }
    Ok((times, totals))
}

fn machine() -> Value {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|text| {
            text.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| "unknown".into());
    let cores = std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get);
    json!({"cpu": cpu, "cores": cores, "threads_used": 1})
}

pub fn run(seed: u64, instances: usize) -> anyhow::Result<Value> {
    let instances = instances.max(2);
    let naive_instances = (instances / 10).max(2);
    let mut figures = serde_json::Map::new();
    println!("emergency scenario, team [4,4,4,3], allocation {HAND_SET:?}, one thread");
    println!(
        "{:<34} {:>8} {:>10} {:>10} {:>12}",
        "variant", "evals", "median ms", "mean ms", "mean total"
    );
    let mut medians = Vec::new();
    let mut totals_of = Vec::new();
    for (label, avoidance, coverage, n) in [
        (
            "barrier (Hildreth), exact area",
            Avoidance::Barrier,
            CoverageArea::Exact,
            instances,
        ),
        (
            "barrier (Hildreth), reference area",
            Avoidance::Barrier,
            CoverageArea::Reference,
            instances,
        ),
        (
            "no avoidance, exact area",
            Avoidance::None,
            CoverageArea::Exact,
            instances,
        ),
        (
            "baseline: clarabel QP every step",
            Avoidance::BarrierClarabel,
            CoverageArea::Exact,
            naive_instances,
        ),
    ] {
        let scenario = Emergency::paper(Options {
            avoidance,
            coverage,
            ..Options::default()
        })
        .context("the paper's scenario")?;
        let (mut times, totals) = time_evaluations(&scenario, n, seed)?;
        let mean_total = mean(&totals);
        totals_of.push(totals);
        let mean = mean(&times);
        let med = median(&mut times);
        println!("{label:<34} {n:>8} {med:>10.3} {mean:>10.3} {mean_total:>12.4}");
        medians.push(med);
        figures.insert(
            label.to_string(),
            json!({"evaluations": n, "median_ms": med, "mean_ms": mean, "mean_total": mean_total}),
        );
    }
    let ratio = medians[3] / medians[0];
    println!("baseline / barrier (Hildreth), exact area: {ratio:.1}x (median per evaluation)");
    figures.insert("ratio_baseline_over_fast".into(), json!(ratio));
    // The same episodes through both solvers: the QP's optimum is the same to clarabel's
    // tolerance, so the totals agree up to where tiny differences change an arrival.
    let same = &totals_of[0][..naive_instances.min(totals_of[0].len())];
    let fast_mean = mean(same);
    let naive_mean = mean(&totals_of[3]);
    let identical = same
        .iter()
        .zip(&totals_of[3])
        .filter(|(a, b)| (*a - *b).abs() < 1e-9)
        .count();
    println!(
        "the same {} episodes: mean total {fast_mean:.4} (Hildreth) vs {naive_mean:.4} (clarabel), {identical} with equal totals",
        same.len()
    );
    figures.insert(
        "same_episodes".into(),
        json!({"episodes": same.len(), "mean_total_fast": fast_mean, "mean_total_clarabel": naive_mean, "equal_totals": identical}),
    );

    // The coverage area alone: five C-like discs and a D disc at random places.
    let mut state = seed;
    let mut next = || {
        state = episode_seed(state, 1);
        (state >> 11) as f64 / (1u64 << 53) as f64
    };
    let configurations: Vec<Vec<Disc>> = (0..50)
        .map(|_| {
            [0.54, 0.54, 0.54, 0.54, 0.24]
                .iter()
                .map(|&radius| Disc {
                    centre: Point::new(-1.6 + 3.2 * next(), -1.0 + 2.0 * next()),
                    radius,
                })
                .collect()
        })
        .collect();
    let start = Instant::now();
    let exact: Vec<f64> = configurations
        .iter()
        .map(|d| union_area_in(d, &ARENA))
        .collect();
    let exact_us = start.elapsed().as_secs_f64() * 1e6 / configurations.len() as f64;
    let start = Instant::now();
    let pixels: Vec<f64> = configurations
        .iter()
        .map(|d| sampled_union_area(d, &ARENA, 100))
        .collect();
    let pixel_us = start.elapsed().as_secs_f64() * 1e6 / configurations.len() as f64;
    let worst = exact
        .iter()
        .zip(&pixels)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    println!(
        "coverage area: exact union {exact_us:.1} us, 1 cm pixels {pixel_us:.1} us ({:.0}x), largest difference {worst:.2e} m^2",
        pixel_us / exact_us
    );
    figures.insert(
        "coverage_area".into(),
        json!({"exact_us": exact_us, "pixels_us": pixel_us, "ratio": pixel_us / exact_us, "largest_difference_m2": worst}),
    );
    let machine = machine();
    println!("machine: {machine}");
    figures.insert("machine".into(), machine);
    Ok(Value::Object(figures))
}

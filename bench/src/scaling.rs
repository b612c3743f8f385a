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
//!
//! The same team is then timed under a set of rules ([`rules`]), which at this size go to the
//! rules' integer program: random, allocation-ucb and FD (whose projection searches it at
//! every proposal), against random under the same rules.

use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::DMatrix;
use serde_json::json;

use cocoa::domain::{Constraints, ConstraintsSpec, Name, Team};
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
        let row = time_strategy(&team, &rewards, &truth, name, None, WARMUP, seed, samples)?;
        if name == "random" {
            random_p50 = row.p50;
        }
        rows.push(row.report(random_p50));
    }
    // The same team under rules: beyond the enumerations, so they go to the integer program.
    let rules = rules(&team);
    let mut ruled = Vec::new();
    let mut random_p50 = f64::NAN;
    for (name, warmup) in [
        ("random", WARMUP),
        ("allocation-ucb", WARMUP),
        ("fd", RULED_FD_WARMUP),
    ] {
        let row = time_strategy(
            &team,
            &rewards,
            &truth,
            name,
            Some(&rules),
            warmup,
            seed,
            samples,
        )?;
        if name == "random" {
            random_p50 = row.p50;
        }
        ruled.push(row.report(random_p50));
    }
    let bound = peak_bound(&spec.ground_truth);
    println!("sum of the per-task peaks (no allocation earns more): {bound:.2}");
    let cmtab = cmtab_at_size(&team)?;
    Ok(
        json!({"problem": spec.name, "observations": WARMUP, "samples": samples,
        "strategies": rows, "under_rules": {"rules": rules, "strategies": ruled},
        "peak_bound": bound, "cmtab": cmtab}),
    )
}

/// Observations before FD's timed proposals under rules (its proposals do not depend on them;
/// each costs a projection, so fewer keep the run short).
const RULED_FD_WARMUP: usize = 40;

/// The rules of the constrained part: task 1 takes 10-20 robots and never the second species,
/// task 4 needs a third of the team's total of the third trait and at least 3 robots of the
/// fifth species, task 8 at most 5 robots, and every robot is deployed.
fn rules(team: &Team) -> ConstraintsSpec {
    let species = team.specs();
    let traits = team.trait_names();
    let third = team.totals()[2] / 3.0;
    serde_json::from_value(json!({
        "tasks": {
            "task-1": {"min_robots": 10, "max_robots": 20,
                       "species": {species[1].name.clone(): {"max": 0}}},
            "task-4": {"min_traits": {traits[2].clone(): third},
                       "species": {species[4].name.clone(): {"min": 3}}},
            "task-8": {"max_robots": 5}
        },
        "deploy_all": true
    }))
    .expect("a valid rule set")
}

/// One strategy's timed proposals.
struct Timed {
    name: &'static str,
    ruled: bool,
    warmup: usize,
    p50: f64,
    p90: f64,
    max: f64,
    tell: f64,
    best: f64,
    peak: f64,
    reasons: std::collections::BTreeSet<String>,
    warmup_s: f64,
}

impl Timed {
    fn report(&self, random_p50: f64) -> serde_json::Value {
        let (name, p50, p90, max, tell, best) = (
            self.name, self.p50, self.p90, self.max, self.tell, self.best,
        );
        let rules = if self.ruled { " under rules" } else { "" };
        println!(
            "{name:<15} ask p50 {p50:8.2} ms  p90 {p90:8.2}  max {max:8.2}  tell p50 {tell:7.2} ms  ask/random {:7.1}{rules}  best total {best:7.2} ({:.3} of the peak bound; {:?}; first {} trials {:.1} s)",
            p50 / random_p50,
            best / self.peak,
            self.reasons,
            self.warmup,
            self.warmup_s,
        );
        json!({"strategy": name, "ask_p50_ms": p50, "ask_p90_ms": p90, "ask_max_ms": max,
        "tell_p50_ms": tell, "ask_ratio_to_random": p50 / random_p50, "best_total": best,
        "reasons": self.reasons, "observations": self.warmup, "first_trials_s": self.warmup_s})
    }
}

/// `warmup` trials of `name` (under `rules`, checked at every proposal), then `samples` timed
/// proposals, each followed by its observation.
#[allow(clippy::too_many_arguments)]
fn time_strategy(
    team: &Team,
    rewards: &dyn Fn(&[Vec<u32>]) -> Vec<f64>,
    truth: &cocoa::sim::GroundTruth,
    name: &'static str,
    rules: Option<&ConstraintsSpec>,
    warmup: usize,
    seed: u64,
    samples: usize,
) -> anyhow::Result<Timed> {
    let spec = StrategySpec::by_name(name).expect("known strategy");
    let mut mission = Mission::new(&spec_tasks(), team.clone(), warmup + samples, seed, spec)?;
    let resolved = match rules {
        Some(rules) => {
            mission = mission.with_constraints(rules.clone())?;
            let names: Vec<Name> = spec_tasks()
                .iter()
                .map(|t| Name::parse(t, "tasks"))
                .collect::<Result<_, _>>()?;
            Some(Constraints::resolve(rules, &names, team)?)
        }
        None => None,
    };
    let counts = team.counts();
    let check = |rows: &[Vec<u32>]| -> anyhow::Result<()> {
        if let Some(c) = &resolved {
            anyhow::ensure!(
                c.allows(rows, team, &counts),
                "{name} proposed an allocation that breaks {:?}",
                c.violations(rows, team, &counts)
            );
        }
        Ok(())
    };
    let bar = ProgressBar::new((warmup + samples) as u64);
    bar.set_style(ProgressStyle::with_template(
        "{prefix:>15} {bar:40} {pos}/{len} trials {elapsed}",
    )?);
    bar.set_prefix(name);
    let start = Instant::now();
    let mut best = f64::NEG_INFINITY;
    for _ in 0..warmup {
        let s = mission.ask()?;
        check(s.proposal.allocation.rows())?;
        let r = rewards(s.proposal.allocation.rows());
        best = best.max(r.iter().sum());
        mission.tell(s.proposal.allocation.rows().to_vec(), &r)?;
        bar.inc(1);
    }
    let warmup_s = start.elapsed().as_secs_f64();
    let (mut asks, mut tells) = (Vec::new(), Vec::new());
    let mut reasons = std::collections::BTreeSet::new();
    for _ in 0..samples {
        let t0 = Instant::now();
        let s = mission.ask()?;
        asks.push(t0.elapsed().as_secs_f64() * 1e3);
        check(s.proposal.allocation.rows())?;
        reasons.insert(s.proposal.reason.clone());
        let r = rewards(s.proposal.allocation.rows());
        best = best.max(r.iter().sum());
        let t1 = Instant::now();
        mission.tell(s.proposal.allocation.rows().to_vec(), &r)?;
        tells.push(t1.elapsed().as_secs_f64() * 1e3);
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(Timed {
        name,
        ruled: rules.is_some(),
        warmup,
        p50: quantile(&mut asks, 0.5),
        p90: quantile(&mut asks, 0.9),
        max: quantile(&mut asks, 1.0),
        tell: quantile(&mut tells, 0.5),
        best,
        peak: peak_bound(truth),
        reasons,
        warmup_s,
    })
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

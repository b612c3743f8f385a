//! `cocoa-bench strategy`: the time of one strategy step on a paper team once 400 observations
//! are in — the proposal (`ask`) and the model update (`tell`) separately — for allocation-ucb, CMTAB and each
//! baseline, with the uniform random allocation as the baseline measured in the same run; then
//! the same for random, allocation-ucb and CMTAB on that team under a set of rules
//! ([`rules`]), against random under the same rules.
//!
//! Each strategy runs 400 trials against the noise-free ground truth of `paper-team-1`, then
//! `samples` more trials are timed. Wall-clock medians on a shared machine: repeat the run.

use std::time::Instant;

use serde_json::json;

use cocoa::domain::ConstraintsSpec;
use cocoa::mission::Mission;
use cocoa::sim::{Problem, paper_problems};
use cocoa::strategy::StrategySpec;

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The rules of the constrained part: the first task takes 2-6 robots and never species 2,
/// the second at least one robot of species 4, the third at least 1,200 payload.
fn rules() -> ConstraintsSpec {
    serde_json::from_value(json!({"tasks": {
        "task-1": {"min_robots": 2, "max_robots": 6, "species": {"species-2": {"max": 0}}},
        "task-2": {"species": {"species-4": {"min": 1}}},
        "task-3": {"min_traits": {"payload": 1200.0}},
    }}))
    .expect("a valid rule set")
}

/// One strategy's timings (ms): ask p50, tell p50, ask max, and the 400 warm-up trials (s).
fn time_strategy(
    problem: &Problem,
    name: &str,
    rules: Option<&ConstraintsSpec>,
    seed: u64,
    samples: usize,
) -> anyhow::Result<(f64, f64, f64, f64)> {
    let spec = StrategySpec::by_name(name).expect("known strategy");
    let mut mission = Mission::new(&problem.tasks, problem.team.clone(), 400, seed, spec)?;
    if let Some(rules) = rules {
        mission = mission.with_constraints(rules.clone())?;
    }
    let start = Instant::now();
    for _ in 0..400 {
        let s = mission.ask()?;
        let rewards = problem.expected_rewards(&s.proposal.allocation);
        mission.tell(s.proposal.allocation.rows().to_vec(), &rewards)?;
    }
    let warmup = start.elapsed().as_secs_f64();
    let (mut asks, mut tells) = (Vec::new(), Vec::new());
    for _ in 0..samples {
        let t0 = Instant::now();
        let s = mission.ask()?;
        asks.push(t0.elapsed().as_secs_f64() * 1e3);
        if rules.is_some() {
            anyhow::ensure!(
                mission.violations(&s.proposal.allocation).is_empty(),
                "{name} proposed an allocation that breaks the rules"
            );
        }
        let rewards = problem.expected_rewards(&s.proposal.allocation);
        let t1 = Instant::now();
        mission.tell(s.proposal.allocation.rows().to_vec(), &rewards)?;
        tells.push(t1.elapsed().as_secs_f64() * 1e3);
    }
    let worst = asks.iter().copied().fold(0.0, f64::max);
    Ok((median(&mut asks), median(&mut tells), worst, warmup))
}

pub fn run(seed: u64, samples: usize) -> anyhow::Result<serde_json::Value> {
    let samples = samples.clamp(5, 200);
    let problems = paper_problems(Some(&["paper-team-1".to_string()]))?;
    let problem = &problems[0];
    println!(
        "strategy step at 400 observations, paper-team-1, {samples} timed steps, {} cores",
        std::thread::available_parallelism().map_or(1, |n| n.get())
    );
    let rules = rules();
    let parts: [(&str, Option<&ConstraintsSpec>, &[&str]); 2] = [
        (
            "no rules",
            None,
            &["random", "allocation-ucb", "cmtab", "us", "ia", "fd"],
        ),
        (
            "under rules",
            Some(&rules),
            &["random", "allocation-ucb", "cmtab"],
        ),
    ];
    let mut out = Vec::new();
    for (label, rules, names) in parts {
        println!("{label}:");
        println!(
            "{:<15} {:>12} {:>12} {:>12} {:>10}",
            "strategy", "ask p50 ms", "tell p50 ms", "ask max ms", "ask/random"
        );
        let mut random_ask = f64::NAN;
        let mut rows = Vec::new();
        for &name in names {
            let (ask, tell, worst, warmup) = time_strategy(problem, name, rules, seed, samples)?;
            if name == "random" {
                random_ask = ask;
            }
            println!(
                "{name:<15} {ask:>12.3} {tell:>12.3} {worst:>12.3} {:>10.1}",
                ask / random_ask
            );
            rows.push(
                json!({"strategy": name, "ask_p50_ms": ask, "tell_p50_ms": tell,
                "ask_max_ms": worst, "ask_ratio_to_random": ask / random_ask,
                "first_400_trials_s": warmup}),
            );
        }
        out.push((label, rows));
    }
    let [(_, plain), (_, ruled)] = <[_; 2]>::try_from(out).expect("two parts");
    Ok(
        json!({"problem": problem.name, "observations": 400, "samples": samples,
        "strategies": plain, "under_rules": {"rules": rules, "strategies": ruled}}),
    )
}

//! The experiment runner: every (problem, strategy, round) is one independent mission driven
//! for a number of trials against the simulated environment, in parallel over `jobs` threads.
//!
//! Seeds: round `k` of problem `p` uses the mission seed `hash(seed, p, k)` for every strategy
//! and a separate noise stream, so strategies in one round face the same noise draws
//! (common random numbers) and the whole experiment is reproducible.

use std::time::Instant;

use anyhow::Context as _;
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;

use super::Problem;
use crate::mission::Mission;
use crate::strategy::StrategySpec;

/// What to run.
#[derive(Debug, Clone)]
pub struct RunConfig {
    /// Strategies with the label they carry in the reports.
    pub strategies: Vec<(String, StrategySpec)>,
    pub rounds: usize,
    pub iterations: usize,
    pub seed: u64,
    pub jobs: usize,
    pub progress: bool,
    /// Demonstrations given to every mission before its first trial, and their quality band.
    pub demonstrations: usize,
    pub demo_band: (f64, f64),
    /// The problem whose team runs the demonstrations (the paper's variant: team 0 for every
    /// team); `None`: each problem's own team. It must share the problems' ground truth.
    pub demo_source: Option<Problem>,
    /// Trials run on another team (same ground truth) before the recorded ones, which follow a
    /// team change to the problem's own team: the transfer experiment.
    pub pretrain: Option<(Problem, usize)>,
}

/// One trial of one run.
#[derive(Debug, Clone, Serialize)]
pub struct TrialRecord {
    pub problem: String,
    pub strategy: String,
    pub round: usize,
    pub trial: usize,
    pub allocation: String,
    pub expected_total: f64,
    pub observed_total: f64,
    /// Running max of expected totals / exhaustive optimum.
    pub bur: f64,
    /// Running max of expected totals / published optimum (the paper's normaliser).
    pub bur_published: f64,
    /// Running max of observed (noisy) totals / published optimum.
    pub noisy_bur_published: f64,
    /// `sum_j (1 - expected_total_j / exhaustive optimum)`.
    pub cmr: f64,
    /// The same with the published optimum.
    pub cmr_published: f64,
    /// Wall time of the proposal, milliseconds.
    pub propose_ms: f64,
}

/// One whole run.
#[derive(Debug, Clone, Serialize)]
pub struct RunResult {
    pub problem: String,
    pub strategy: String,
    pub round: usize,
    pub trials: Vec<TrialRecord>,
    pub wall_seconds: f64,
}

fn mix(seed: u64, a: u64, b: u64) -> u64 {
    // SplitMix64-style mixing of the three parts.
    let mut z =
        seed ^ a.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ b.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Runs one strategy on one problem for `iterations` trials.
pub fn run_one(
    problem: &Problem,
    problem_index: usize,
    label: &str,
    strategy: &StrategySpec,
    round: usize,
    config: &RunConfig,
) -> anyhow::Result<RunResult> {
    let (iterations, seed) = (config.iterations, config.seed);
    let demonstrations = (config.demonstrations, config.demo_band);
    let start = Instant::now();
    let mission_seed = mix(seed, problem_index as u64, round as u64);
    let mut noise_rng = ChaCha8Rng::seed_from_u64(mission_seed);
    noise_rng.set_stream(u64::MAX);
    let first_team = config
        .pretrain
        .as_ref()
        .map_or(problem, |(source, _)| source);
    let mut mission = Mission::new(
        &problem.tasks,
        first_team.team.clone(),
        iterations,
        mission_seed,
        strategy.clone(),
    )?
    .with_constraints(first_team.constraints.clone())?;
    if demonstrations.0 > 0 {
        // The same demonstrations for every strategy of a round (their own stream).
        let mut demo_rng = ChaCha8Rng::seed_from_u64(mission_seed);
        demo_rng.set_stream(u64::MAX - 1);
        let source = config.demo_source.as_ref().unwrap_or(problem);
        let specs =
            super::demos::generate(source, demonstrations.0, demonstrations.1, &mut demo_rng)?;
        let demos = specs
            .iter()
            .map(|d| {
                crate::domain::Demonstration::from_spec(d, problem.team.traits(), problem.n_tasks())
            })
            .collect::<Result<Vec<_>, _>>()?;
        mission.add_demonstrations(demos)?;
    }
    if let Some((source, n)) = &config.pretrain {
        for trial in 1..=*n {
            let suggestion = mission.ask().with_context(|| {
                format!(
                    "{label} pre-training on {} round {round}, trial {trial}",
                    source.name
                )
            })?;
            let allocation = suggestion.proposal.allocation;
            let observed = source.observe(&allocation, &mut noise_rng)?;
            mission.tell(allocation.rows().to_vec(), &observed)?;
        }
        mission
            .set_team_with(problem.team.clone(), Some(problem.constraints.clone()))
            .with_context(|| format!("{label}: team change to {}", problem.name))?;
    }
    let published = problem.published_optimum.unwrap_or(problem.optimum);
    let mut trials = Vec::with_capacity(iterations);
    let (mut best, mut best_noisy, mut cmr, mut cmr_pub) =
        (f64::NEG_INFINITY, f64::NEG_INFINITY, 0.0, 0.0);
    for trial in 1..=iterations {
        let t0 = Instant::now();
        let suggestion = mission
            .ask()
            .with_context(|| format!("{label} on {} round {round}, trial {trial}", problem.name))?;
        let propose_ms = t0.elapsed().as_secs_f64() * 1e3;
        let allocation = suggestion.proposal.allocation;
        let expected = problem.expected_rewards(&allocation);
        let observed = problem.observe(&allocation, &mut noise_rng)?;
        let expected_total: f64 = expected.iter().sum();
        let observed_total: f64 = observed.iter().sum();
        best = best.max(expected_total);
        best_noisy = best_noisy.max(observed_total);
        cmr += 1.0 - expected_total / problem.optimum;
        cmr_pub += 1.0 - expected_total / published;
        trials.push(TrialRecord {
            problem: problem.name.clone(),
            strategy: label.to_string(),
            round,
            trial,
            allocation: serde_json::to_string(allocation.rows())?,
            expected_total,
            observed_total,
            bur: best / problem.optimum,
            bur_published: best / published,
            noisy_bur_published: best_noisy / published,
            cmr,
            cmr_published: cmr_pub,
            propose_ms,
        });
        mission.tell(allocation.rows().to_vec(), &observed)?;
    }
    Ok(RunResult {
        problem: problem.name.clone(),
        strategy: label.to_string(),
        round,
        trials,
        wall_seconds: start.elapsed().as_secs_f64(),
    })
}

/// Runs every (problem, strategy, round) combination, `jobs` at a time, with a progress bar.
pub fn run_experiment(problems: &[Problem], config: &RunConfig) -> anyhow::Result<Vec<RunResult>> {
    let mut work = Vec::new();
    for (p, _) in problems.iter().enumerate() {
        for round in 0..config.rounds {
            for s in 0..config.strategies.len() {
                work.push((p, s, round));
            }
        }
    }
    let bar = if config.progress {
        let bar = ProgressBar::new(work.len() as u64);
        bar.set_style(
            ProgressStyle::with_template(
                "{elapsed_precise} [{bar:40}] {pos}/{len} runs  eta {eta}  {msg}",
            )
            .expect("valid template")
            .progress_chars("=> "),
        );
        bar
    } else {
        ProgressBar::hidden()
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(config.jobs.max(1))
        .build()?;
    let results: Vec<anyhow::Result<RunResult>> = pool.install(|| {
        work.par_iter()
            .map(|&(p, s, round)| {
                let (label, spec) = &config.strategies[s];
                let result = run_one(&problems[p], p, label, spec, round, config);
                bar.set_message(format!("{} {label}", problems[p].name));
                bar.inc(1);
                result
            })
            .collect()
    });
    bar.finish_and_clear();
    results.into_iter().collect()
}

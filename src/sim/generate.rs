//! A seeded generator of benchmark problems beyond the paper's six teams: other numbers of
//! tasks, species and traits, and other reward shapes, each with its exact optimum.
//!
//! Problem `i` of seed `S` is drawn from its own ChaCha8 stream (`seed_from_u64(S)`, stream
//! `i`), so it does not depend on how many problems are generated; its shape is
//! `shapes[i % shapes.len()]` (the shapes take turns). One draw:
//!
//! - sizes: `M` tasks in [`TASKS`], `S` species in [`SPECIES`], `U` traits in [`TRAITS`];
//! - traits: a magnitude per trait, log-uniform in `[1, 1000]`; each species' value is the
//!   magnitude times `U(0.4, 1.6)`, or with probability 0.2 a weak `U(0.02, 0.2)`;
//! - counts: `1..=c_S` robots per species (`c_S` = 10, 7, 5, 4 for 3, 4, 5, 6 species), the
//!   largest reduced until the per-task species box `prod_s (N_s + 1)` is at most
//!   [`MAX_BOX_ROWS`] (so [`super::exact_optimum`] takes milliseconds and `allocation-ucb`
//!   can search the box), the smallest raised until the team has `2 M + 2` robots;
//! - a target allocation: one robot (in random order) for each task, then every other robot
//!   joins a uniformly chosen task with probability `share ~ U(0.6, 0.9)` and stays idle
//!   otherwise. Each task's best trait aggregate is placed at or near its target aggregate
//!   `y*_m`, so the tasks compete for robots and neither "everyone everywhere" nor "all idle" is
//!   optimal. With `T_u` the team total of trait `u`:
//!   - `gaussian-bump`: `sd_mu = 0.07 T_u U(0.85, 1.15)`, `mu_mu = y*_mu + sd_mu U(-0.3, 0.3)`,
//!     `var = sd^2`, `scale` such that the tasks' peaks average 20;
//!   - `threshold`: `scale_m ~ U(10, 30)`; each trait needed with probability 0.7 (at least
//!     two); `width_mu = T_u U(0.01, 0.03)`, `need_mu = max(y*_mu - 3 width_mu, y*_mu / 2)`;
//!     `penalty_m ~ U(0.1, 0.3)`;
//!   - `multimodal`: 2 to 4 bumps; bump 0 has height `scale_m ~ U(10, 30)`, centre near
//!     `y*_m` as above and `sd_u = 0.06 T_u U(0.85, 1.15)`; every other bump has height
//!     `scale_m U(0.45, 0.8)`, is wider (`sd_u = 0.06 T_u U(1.6, 2.6)`) and sits on the
//!     aggregate of a random group of robots (each robot in with probability `U(0.15, 0.5)`),
//!     the first of 30 such groups at least 2 apart from the bumps placed before (see
//!     `separation`), else the farthest: the highest bump is the narrowest and the wide ones are
//!     decoys, separate local optima;
//! - noise: `noise_sd_m = `[`NOISE_FRACTION`]` * ` the task's reward scale
//!   ([`GroundTruth::reward_scale`]), as in the paper (about 1 % there);
//! - non-triviality: a draw is kept only if [`RANDOM_SAMPLE`] uniformly random allocations
//!   average at most [`MAX_RANDOM_RATIO`] of its exact optimum; otherwise the stream draws again
//!   (at most [`MAX_DRAWS`] times, then the hardest draw is kept).
//!
//! Parameters are rounded to 6 significant digits (trait values to 4) before the optimum is
//! computed, so a file round-trips exactly; the same seed gives byte-identical output.

use std::ops::RangeInclusive;

use anyhow::{Context, ensure};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::problem::{GroundTruth, KnownOptimum, Problem, ProblemFile, ProblemSpec};
use crate::domain::{
    Constraints, ConstraintsSpec, SpeciesBoundsSpec, SpeciesSpec, TaskRulesSpec, Team, unique_names,
};
use crate::solver::constrained::any_allowed;

/// Numbers of tasks drawn.
pub const TASKS: RangeInclusive<usize> = 2..=5;
/// Numbers of species drawn.
pub const SPECIES: RangeInclusive<usize> = 3..=6;
/// Numbers of traits drawn.
pub const TRAITS: RangeInclusive<usize> = 2..=4;
/// Largest per-task species box `prod_s (N_s + 1)`.
pub const MAX_BOX_ROWS: u64 = 4096;
/// Noise standard deviation of a task as a fraction of its reward scale.
pub const NOISE_FRACTION: f64 = 0.02;
/// A draw is kept when uniformly random allocations average at most this fraction of its
/// optimum (over [`RANDOM_SAMPLE`] of them) ...
pub const MAX_RANDOM_RATIO: f64 = 0.5;
/// ... else it is redrawn, at most this many times in all (the hardest draw is kept then).
pub const MAX_DRAWS: usize = 20;
/// Random allocations that estimate their mean.
pub const RANDOM_SAMPLE: usize = 200;

/// A reward shape the generator draws.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Shape {
    GaussianBump,
    Threshold,
    Multimodal,
}

impl Shape {
    pub const ALL: [Shape; 3] = [Shape::GaussianBump, Shape::Threshold, Shape::Multimodal];

    /// The name used on the command line, in problem names and as `ground_truth.kind`.
    pub fn name(self) -> &'static str {
        match self {
            Shape::GaussianBump => "gaussian-bump",
            Shape::Threshold => "threshold",
            Shape::Multimodal => "multimodal",
        }
    }

    pub fn parse(name: &str) -> Option<Shape> {
        Shape::ALL.into_iter().find(|s| s.name() == name)
    }
}

/// `count` problems of `seed`, with their exact optima, as a problem file.
pub fn generate(seed: u64, count: usize, shapes: &[Shape]) -> anyhow::Result<ProblemFile> {
    generate_with(seed, count, shapes, false)
}

/// [`generate`], each problem with rules drawn for it when `constrained` (see
/// [`draw_constraints`]; the problems are otherwise the same).
pub fn generate_with(
    seed: u64,
    count: usize,
    shapes: &[Shape],
    constrained: bool,
) -> anyhow::Result<ProblemFile> {
    ensure!(!shapes.is_empty(), "no shape to generate");
    let problems = (0..count)
        .map(|i| {
            let spec = generate_problem(seed, i, shapes[i % shapes.len()])?;
            if constrained {
                draw_constraints(spec, seed, i)
            } else {
                Ok(spec)
            }
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let names: Vec<&str> = shapes.iter().map(|s| s.name()).collect();
    Ok(ProblemFile {
        source: Some(format!(
            "cocoa problems generate --seed {seed} --count {count} --shapes {}{}",
            names.join(","),
            if constrained { " --constraints" } else { "" }
        )),
        problems,
        protocol: None,
    })
}

/// Stream offset of the rules of problem `i` (apart from the problem's own stream, so that a
/// problem is the same with or without rules).
const CONSTRAINTS_STREAM: u64 = 1 << 32;

/// `spec` with rules that bind: for one task drawn at random, and for each other with
/// probability 0.6, one rule its unconstrained
/// optimum `X*` breaks (in turn: at least one robot more than `X*_m`, one fewer, a species of
/// `X*_m` never on the task, a trait requirement `U(1.1, 1.4)` times `X*_m`'s aggregate), and
/// `deploy_all` with probability 0.3. Rules are dropped, last first, until some allocation
/// satisfies them; the name gets a `-c` and the optimum is the exact one under them.
pub fn draw_constraints(
    mut spec: ProblemSpec,
    seed: u64,
    index: usize,
) -> anyhow::Result<ProblemSpec> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(CONSTRAINTS_STREAM + index as u64);
    let problem = Problem::from_spec(&spec)?;
    let best = problem.optimum_allocation.rows().to_vec();
    let team = &problem.team;
    let mut rules: Vec<(String, TaskRulesSpec)> = Vec::new();
    let forced = rng.random_range(0..best.len());
    for (m, row) in best.iter().enumerate() {
        if m != forced && !rng.random_bool(0.6) {
            continue;
        }
        let robots: u32 = row.iter().sum();
        let mut rule = TaskRulesSpec::default();
        match rng.random_range(0..4) {
            0 => rule.min_robots = Some(robots + 1),
            1 if robots > 0 => rule.max_robots = Some(robots - 1),
            2 if robots > 0 => {
                let used: Vec<usize> = (0..row.len()).filter(|&s| row[s] > 0).collect();
                let s = used[rng.random_range(0..used.len())];
                rule.species.insert(
                    spec.species[s].name.clone(),
                    SpeciesBoundsSpec {
                        min: None,
                        max: Some(0),
                    },
                );
            }
            _ => {
                let aggregate = team.aggregate_row(row);
                let u = rng.random_range(0..aggregate.len());
                let need = round(
                    aggregate[u].max(team.totals()[u] * 0.05) * rng.random_range(1.1..1.4),
                    6,
                );
                rule.min_traits.insert(spec.traits[u].clone(), need);
            }
        }
        rules.push((spec.tasks[m].clone(), rule));
    }
    let deploy_all = rng.random_bool(0.3);
    let tasks = unique_names(&spec.tasks, "tasks")?;
    loop {
        let candidate = ConstraintsSpec {
            tasks: rules.iter().cloned().collect(),
            deploy_all,
        };
        let resolved = Constraints::resolve(&candidate, &tasks, team)?;
        if any_allowed(&resolved, team, &team.counts())?.is_some() {
            spec.constraints = candidate;
            break;
        }
        if rules.pop().is_none() {
            // deploy_all alone always admits an allocation: never reached.
            anyhow::bail!("problem {:?}: no rule set admits an allocation", spec.name);
        }
    }
    spec.name = format!("{}-c", spec.name);
    spec.exhaustive_optimum = None;
    let constrained = Problem::from_spec(&spec)?;
    spec.exhaustive_optimum = Some(KnownOptimum {
        allocation: constrained.optimum_allocation.rows().to_vec(),
        total: constrained.optimum,
        task_rewards: Some(constrained.expected_rewards(&constrained.optimum_allocation)),
    });
    Ok(spec)
}

/// Problem `index` of `seed` with the given shape, its exhaustive optimum filled in.
pub fn generate_problem(seed: u64, index: usize, shape: Shape) -> anyhow::Result<ProblemSpec> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(index as u64);
    let mut hardest: Option<(f64, ProblemSpec)> = None;
    for _ in 0..MAX_DRAWS {
        let mut spec = draw(&mut rng, shape);
        spec.name = format!(
            "gen-{seed}-{index}-{}-M{}S{}U{}",
            shape.name(),
            spec.tasks.len(),
            spec.species.len(),
            spec.traits.len()
        );
        let problem = Problem::from_spec(&spec)
            .with_context(|| format!("generated problem {:?} is invalid", spec.name))?;
        spec.exhaustive_optimum = Some(KnownOptimum {
            allocation: problem.optimum_allocation.rows().to_vec(),
            total: problem.optimum,
            task_rewards: Some(problem.expected_rewards(&problem.optimum_allocation)),
        });
        let ratio = random_mean(&problem, &mut rng) / problem.optimum;
        if ratio <= MAX_RANDOM_RATIO {
            return Ok(spec);
        }
        if hardest.as_ref().is_none_or(|(r, _)| ratio < *r) {
            hardest = Some((ratio, spec));
        }
    }
    Ok(hardest.expect("at least one draw").1)
}

/// Mean expected total of [`RANDOM_SAMPLE`] uniformly random allocations.
pub fn random_mean(problem: &Problem, rng: &mut ChaCha8Rng) -> f64 {
    (0..RANDOM_SAMPLE)
        .map(|_| problem.expected_total(&problem.random_allocation(rng)))
        .sum::<f64>()
        / RANDOM_SAMPLE as f64
}

/// One candidate problem (unnamed, without its optimum).
fn draw(rng: &mut ChaCha8Rng, shape: Shape) -> ProblemSpec {
    let n_tasks = rng.random_range(TASKS);
    let n_species = rng.random_range(SPECIES);
    let n_traits = rng.random_range(TRAITS);
    draw_with(rng, shape, n_tasks, n_traits, |rng| {
        draw_counts(rng, n_species, n_tasks)
    })
}

/// A problem of a given size drawn as [`generate_problem`] draws its problems, for teams too
/// large for the exact optimum (benchmarks of large teams): unnamed beyond its sizes, without
/// `exhaustive_optimum`, and not checked for non-triviality.
pub fn generate_sized(
    seed: u64,
    shape: Shape,
    n_tasks: usize,
    counts: &[u32],
    n_traits: usize,
) -> ProblemSpec {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut spec = draw_with(&mut rng, shape, n_tasks, n_traits, |_| counts.to_vec());
    spec.name = format!(
        "sized-{seed}-{}-M{n_tasks}S{}U{n_traits}-N{}",
        shape.name(),
        counts.len(),
        counts.iter().sum::<u32>()
    );
    spec
}

/// The draw after the sizes: trait magnitudes, then `counts(rng)`, then the rest.
fn draw_with(
    rng: &mut ChaCha8Rng,
    shape: Shape,
    n_tasks: usize,
    n_traits: usize,
    counts: impl FnOnce(&mut ChaCha8Rng) -> Vec<u32>,
) -> ProblemSpec {
    let magnitude: Vec<f64> = (0..n_traits)
        .map(|_| 10f64.powf(rng.random_range(0.0..3.0)))
        .collect();
    let counts = counts(rng);
    let species: Vec<SpeciesSpec> = counts
        .iter()
        .enumerate()
        .map(|(s, &count)| SpeciesSpec {
            name: format!("species-{}", s + 1),
            count,
            traits: magnitude
                .iter()
                .map(|&mag| {
                    let factor = if rng.random_bool(0.2) {
                        rng.random_range(0.02..0.2)
                    } else {
                        rng.random_range(0.4..1.6)
                    };
                    round(mag * factor, 4)
                })
                .collect(),
        })
        .collect();
    let traits: Vec<String> = (1..=n_traits).map(|u| format!("trait-{u}")).collect();
    let tasks: Vec<String> = (1..=n_tasks).map(|m| format!("task-{m}")).collect();
    let team = Team::new(&traits, &species).expect("generated names and values are valid");
    let totals = team.totals().to_vec();

    let share = rng.random_range(0.6..0.9);
    let target = draw_target(rng, &counts, n_tasks, share);
    let aims: Vec<Vec<f64>> = target.iter().map(|row| team.aggregate_row(row)).collect();

    let ground_truth = match shape {
        Shape::GaussianBump => gaussian_bump(rng, &aims, &totals),
        Shape::Threshold => threshold(rng, &aims, &totals),
        Shape::Multimodal => multimodal(rng, &aims, &totals, &team),
    };
    let noise_sd = (0..n_tasks)
        .map(|m| round(NOISE_FRACTION * ground_truth.reward_scale(m), 6))
        .collect();
    ProblemSpec {
        name: String::new(),
        tasks,
        traits,
        species,
        ground_truth,
        noise_sd,
        published_optimum: None,
        exhaustive_optimum: None,
        constraints: ConstraintsSpec::default(),
    }
}

/// `x` rounded to `digits` significant digits (through its decimal form, so the result prints
/// as that decimal).
fn round(x: f64, digits: usize) -> f64 {
    format!("{x:.*e}", digits - 1)
        .parse()
        .expect("a formatted float parses")
}

fn box_rows(counts: &[u32]) -> u64 {
    counts.iter().map(|&n| u64::from(n) + 1).product()
}

fn draw_counts(rng: &mut ChaCha8Rng, n_species: usize, n_tasks: usize) -> Vec<u32> {
    let most = match n_species {
        0..=3 => 10,
        4 => 7,
        5 => 5,
        _ => 4,
    };
    let mut counts: Vec<u32> = (0..n_species).map(|_| rng.random_range(1..=most)).collect();
    while box_rows(&counts) > MAX_BOX_ROWS {
        let s = (0..n_species)
            .max_by_key(|&s| (counts[s], std::cmp::Reverse(s)))
            .expect("species");
        counts[s] -= 1;
    }
    while counts.iter().sum::<u32>() < 2 * n_tasks as u32 + 2 {
        let s = (0..n_species)
            .min_by_key(|&s| (counts[s], s))
            .expect("species");
        counts[s] += 1;
    }
    counts
}

/// One robot for each task (robots in random order), then each other robot to a uniformly
/// drawn task with probability `share`, idle otherwise.
fn draw_target(rng: &mut ChaCha8Rng, counts: &[u32], n_tasks: usize, share: f64) -> Vec<Vec<u32>> {
    let mut robots: Vec<usize> = counts
        .iter()
        .enumerate()
        .flat_map(|(s, &n)| std::iter::repeat_n(s, n as usize))
        .collect();
    for i in (1..robots.len()).rev() {
        let j = rng.random_range(0..=i);
        robots.swap(i, j);
    }
    let mut rows = vec![vec![0u32; counts.len()]; n_tasks];
    for (i, &s) in robots.iter().enumerate() {
        if i < n_tasks {
            rows[i][s] += 1;
        } else if rng.random_bool(share) {
            rows[rng.random_range(0..n_tasks)][s] += 1;
        }
    }
    rows
}

/// A centre near `aim`: `aim_u + sd_u U(-0.3, 0.3)`.
fn near(rng: &mut ChaCha8Rng, aim: &[f64], sd: &[f64]) -> Vec<f64> {
    aim.iter()
        .zip(sd)
        .map(|(&a, &s)| round(a + s * rng.random_range(-0.3..0.3), 6))
        .collect()
}

fn gaussian_bump(rng: &mut ChaCha8Rng, aims: &[Vec<f64>], totals: &[f64]) -> GroundTruth {
    let mut mu = Vec::with_capacity(aims.len());
    let mut var = Vec::with_capacity(aims.len());
    for aim in aims {
        let sd: Vec<f64> = totals
            .iter()
            .map(|&t| 0.07 * t * rng.random_range(0.85..1.15))
            .collect();
        mu.push(near(rng, aim, &sd));
        var.push(sd.iter().map(|s| round(s * s, 6)).collect::<Vec<f64>>());
    }
    // Peaks are scale / (2 pi sqrt(det_m)); choose scale so that they average 20.
    let inverse_roots: f64 = var
        .iter()
        .map(|v: &Vec<f64>| 1.0 / v.iter().product::<f64>().sqrt())
        .sum::<f64>()
        / aims.len() as f64;
    let scale = round(20.0 * 2.0 * std::f64::consts::PI / inverse_roots, 6);
    GroundTruth::GaussianBump { scale, mu, var }
}

fn threshold(rng: &mut ChaCha8Rng, aims: &[Vec<f64>], totals: &[f64]) -> GroundTruth {
    let n_traits = totals.len();
    let (mut scale, mut need, mut width, mut penalty) = (vec![], vec![], vec![], vec![]);
    for aim in aims {
        scale.push(round(rng.random_range(10.0..30.0), 6));
        let mut needed: Vec<bool> = (0..n_traits).map(|_| rng.random_bool(0.7)).collect();
        while needed.iter().filter(|&&n| n).count() < 2 {
            needed[rng.random_range(0..n_traits)] = true;
        }
        let w: Vec<f64> = totals
            .iter()
            .map(|&t| round(t * rng.random_range(0.01..0.03), 6))
            .collect();
        need.push(
            (0..n_traits)
                .map(|u| {
                    if needed[u] {
                        round((aim[u] - 3.0 * w[u]).max(aim[u] / 2.0), 6)
                    } else {
                        0.0
                    }
                })
                .collect(),
        );
        width.push(w);
        penalty.push(round(rng.random_range(0.1..0.3), 6));
    }
    GroundTruth::Threshold {
        scale,
        need,
        width,
        penalty: Some(penalty),
    }
}

fn multimodal(rng: &mut ChaCha8Rng, aims: &[Vec<f64>], totals: &[f64], team: &Team) -> GroundTruth {
    let (mut height, mut center, mut var) = (vec![], vec![], vec![]);
    for aim in aims {
        let top = rng.random_range(10.0..30.0);
        let bumps = rng.random_range(2..=4);
        let sd_of = |rng: &mut ChaCha8Rng, widen: std::ops::Range<f64>| -> Vec<f64> {
            totals
                .iter()
                .map(|&t| 0.06 * t * rng.random_range(widen.clone()))
                .collect()
        };
        let sd = sd_of(rng, 0.85..1.15);
        let mut h = vec![round(top, 6)];
        let mut c = vec![near(rng, aim, &sd)];
        let mut sds = vec![sd];
        for _ in 1..bumps {
            let sd = sd_of(rng, 1.6..2.6);
            // The farthest of a few random groups from the bumps placed so far.
            let mut best: Option<(f64, Vec<f64>)> = None;
            for _ in 0..DECOY_TRIES {
                let at = team.aggregate_row(&random_group(rng, team));
                let gap = c
                    .iter()
                    .zip(&sds)
                    .map(|(other, other_sd)| separation(&at, &sd, other, other_sd))
                    .fold(f64::INFINITY, f64::min);
                if best.as_ref().is_none_or(|(g, _)| gap > *g) {
                    best = Some((gap, at));
                }
                if gap >= DECOY_SEPARATION {
                    break;
                }
            }
            let (_, at) = best.expect("at least one try");
            h.push(round(top * rng.random_range(0.45..0.8), 6));
            c.push(at.iter().map(|&a| round(a, 6)).collect());
            sds.push(sd);
        }
        height.push(h);
        center.push(c);
        var.push(
            sds.iter()
                .map(|sd| sd.iter().map(|s| round(s * s, 6)).collect())
                .collect(),
        );
    }
    GroundTruth::Multimodal {
        height,
        center,
        var,
    }
}

/// Random groups drawn per decoy bump, and the separation (see [`separation`]) that ends the
/// search early.
const DECOY_TRIES: usize = 30;
const DECOY_SEPARATION: f64 = 2.0;

/// Each robot of the team in with one probability `U(0.15, 0.5)`; never empty.
fn random_group(rng: &mut ChaCha8Rng, team: &Team) -> Vec<u32> {
    let p = rng.random_range(0.15..0.5);
    let mut row: Vec<u32> = team
        .species()
        .iter()
        .map(|sp| (0..sp.count).filter(|_| rng.random_bool(p)).count() as u32)
        .collect();
    if row.iter().all(|&x| x == 0) {
        let s = rng.random_range(0..row.len());
        row[s] = 1;
    }
    row
}

/// How far apart two bumps are: `sqrt(sum_u ((a_u - b_u) / (sd_a_u + sd_b_u))^2)`.
fn separation(a: &[f64], sd_a: &[f64], b: &[f64], sd_b: &[f64]) -> f64 {
    a.iter()
        .zip(sd_a)
        .zip(b.iter().zip(sd_b))
        .map(|((a, sa), (b, sb))| ((a - b) / (sa + sb)).powi(2))
        .sum::<f64>()
        .sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::Allocation;
    use crate::sim::{exact_optimum, select_problems};

    /// Every allocation of `counts` robots to `n_tasks` tasks (idle allowed), by recursion over
    /// species: an oracle that shares nothing with the max-plus search.
    fn every_allocation(counts: &[u32], n_tasks: usize) -> Vec<Vec<Vec<u32>>> {
        /// Every `parts`-tuple with sum at most `n`.
        fn splits(n: u32, parts: usize) -> Vec<Vec<u32>> {
            if parts == 0 {
                return vec![vec![]];
            }
            (0..=n)
                .flat_map(|k| {
                    splits(n - k, parts - 1).into_iter().map(move |mut rest| {
                        rest.insert(0, k);
                        rest
                    })
                })
                .collect()
        }
        let mut out = vec![vec![vec![0u32; counts.len()]; n_tasks]];
        for (s, &n) in counts.iter().enumerate() {
            // Split over the tasks; the robots left over are idle.
            let ways = splits(n, n_tasks);
            out = out
                .into_iter()
                .flat_map(|rows| {
                    ways.iter().map(move |w| {
                        let mut rows = rows.clone();
                        for (m, &k) in w.iter().enumerate() {
                            rows[m][s] = k;
                        }
                        rows
                    })
                })
                .collect();
        }
        out
    }

    #[test]
    fn the_same_seed_gives_the_same_file_and_problems_do_not_depend_on_the_count() {
        let text = |seed, count| {
            serde_json::to_string_pretty(&generate(seed, count, &Shape::ALL).unwrap()).unwrap()
        };
        assert_eq!(text(7, 4), text(7, 4));
        assert_ne!(text(7, 4), text(8, 4));
        let four = generate(7, 4, &Shape::ALL).unwrap();
        let two = generate(7, 2, &Shape::ALL).unwrap();
        for (a, b) in two.problems.iter().zip(&four.problems) {
            assert_eq!(
                serde_json::to_string(a).unwrap(),
                serde_json::to_string(b).unwrap()
            );
        }
    }

    #[test]
    fn generated_problems_are_valid_non_trivial_and_reload_with_their_optima() {
        let file = generate(5, 12, &Shape::ALL).unwrap();
        let text = serde_json::to_string_pretty(&file).unwrap();
        let reread: ProblemFile = serde_json::from_str(&text).unwrap();
        // Loading checks every stored optimum against its allocation's reward.
        let problems = select_problems(&reread, None, "generated").unwrap();
        assert_eq!(problems.len(), 12);
        for (i, (spec, problem)) in reread.problems.iter().zip(&problems).enumerate() {
            let shape = Shape::ALL[i % 3];
            assert_eq!(spec.ground_truth.kind(), shape.name());
            let (m, s, u) = (spec.tasks.len(), spec.species.len(), spec.traits.len());
            assert_eq!(
                spec.name,
                format!("gen-5-{i}-{}-M{m}S{s}U{u}", shape.name())
            );
            assert!(TASKS.contains(&m) && SPECIES.contains(&s) && TRAITS.contains(&u));
            assert!(box_rows(&problem.team.counts()) <= MAX_BOX_ROWS);
            // The stored optimum is the exact one.
            let (best, _) = exact_optimum(&problem.team, m, &problem.truth).unwrap();
            assert!(
                (best - problem.optimum).abs() <= 1e-9 * best,
                "{}",
                spec.name
            );
            for (task, sd) in spec.noise_sd.iter().enumerate() {
                let scale = problem.truth.reward_scale(task);
                assert!((sd / scale - NOISE_FRACTION).abs() < 1e-4, "{}", spec.name);
            }
            // Every task is staffed at the optimum.
            assert!(
                problem
                    .optimum_allocation
                    .rows()
                    .iter()
                    .all(|row| row.iter().sum::<u32>() > 0),
                "{}: a task is left empty at the optimum",
                spec.name
            );
        }
    }

    #[test]
    fn the_exact_optimum_of_tiny_generated_problems_matches_enumeration() {
        for (index, shape) in Shape::ALL.into_iter().enumerate() {
            let mut spec = generate_problem(11, index, shape).unwrap();
            let n_tasks = spec.tasks.len();
            // Shrink the team (the ground truth is on raw aggregates, so it stays valid) until
            // enumeration is cheap.
            for species in &mut spec.species {
                species.count = species.count.min(2);
            }
            let count = |spec: &ProblemSpec| -> u64 {
                spec.species
                    .iter()
                    .map(|sp| {
                        (1..=n_tasks as u64).fold(1, |c, k| c * (u64::from(sp.count) + k) / k)
                    })
                    .product()
            };
            while count(&spec) > 50_000 {
                let s = (0..spec.species.len())
                    .max_by_key(|&s| spec.species[s].count)
                    .unwrap();
                spec.species[s].count -= 1;
            }
            spec.exhaustive_optimum = None;
            let problem = Problem::from_spec(&spec).unwrap();
            let all = every_allocation(&problem.team.counts(), n_tasks);
            assert_eq!(all.len() as u64, count(&spec));
            let best = all
                .into_iter()
                .map(|rows| problem.expected_total(&Allocation::from_rows_unchecked(rows)))
                .fold(f64::NEG_INFINITY, f64::max);
            assert!(
                (best - problem.optimum).abs() <= 1e-9 * best.abs().max(1.0),
                "{}: enumeration {best} vs max-plus {}",
                spec.name,
                problem.optimum
            );
        }
    }

    fn committed(name: &str) -> (String, ProblemFile) {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("data")
            .join(name);
        let text = std::fs::read_to_string(&path).expect("the problem file is committed");
        let file = serde_json::from_str(&text).unwrap();
        (text, file)
    }

    fn heldout() -> (String, ProblemFile) {
        committed("heldout-problems.json")
    }

    #[test]
    fn constrained_problems_have_binding_rules_and_their_exact_optimum_under_them() {
        let file = generate_with(20261216, 9, &Shape::ALL, true).unwrap();
        for spec in &file.problems {
            let problem = Problem::from_spec(spec).unwrap();
            let team = &problem.team;
            let counts = team.counts();
            assert!(!problem.rules.is_empty(), "{}: no rule", spec.name);
            assert!(
                problem
                    .rules
                    .allows(problem.optimum_allocation.rows(), team, &counts)
            );
            // The rules bind: the same problem's optimum without them breaks one (or every robot
            // was out anyway only if deploy_all is the one rule).
            let index: usize = spec.name.split('-').nth(2).unwrap().parse().unwrap();
            let free = generate_problem(20261216, index, Shape::ALL[index % 3]).unwrap();
            let free = Problem::from_spec(&free).unwrap();
            assert!(
                !problem
                    .rules
                    .allows(free.optimum_allocation.rows(), team, &counts),
                "{}: the rules do not bind",
                spec.name
            );
            // Brute force over every allocation the rules allow (small boxes only).
            if box_rows(&counts).pow(problem.n_tasks() as u32) <= 2_000_000 {
                let best =
                    crate::solver::constrained::tests::all_allocations(&counts, problem.n_tasks())
                        .into_iter()
                        .filter(|a| problem.rules.allows(a, team, &counts))
                        .map(|a| {
                            let a =
                                crate::domain::Allocation::new(a, team, problem.n_tasks()).unwrap();
                            problem.expected_total(&a)
                        })
                        .fold(f64::NEG_INFINITY, f64::max);
                assert!(
                    (best - problem.optimum).abs() < 1e-9 * best.abs().max(1.0),
                    "{}: {best} vs {}",
                    spec.name,
                    problem.optimum
                );
            }
        }
    }

    #[test]
    fn the_committed_problem_files_are_what_their_commands_generate() {
        // The held-out set (reports only) and the training sets (tuning), from other seeds.
        let mut files = Vec::new();
        // And the constrained set (results under rules).
        let all = "gaussian-bump,threshold,multimodal";
        for (name, seed, count, shapes, constrained) in [
            ("heldout-problems.json", 20261213, 12, all, false),
            ("training-problems.json", 20261215, 24, all, false),
            (
                "training-multimodal-problems.json",
                20261223,
                12,
                "multimodal",
                false,
            ),
            (
                "training-threshold-problems.json",
                20261224,
                12,
                "threshold",
                false,
            ),
            ("constrained-problems.json", 20261216, 12, all, true),
        ] {
            let (text, file) = committed(name);
            let command = format!(
                "cocoa problems generate --seed {seed} --count {count} --shapes {shapes}{}",
                if constrained { " --constraints" } else { "" }
            );
            assert_eq!(file.source.as_deref(), Some(command.as_str()), "{name}");
            let shapes: Vec<Shape> = shapes
                .split(',')
                .map(|s| Shape::parse(s).unwrap())
                .collect();
            let again = generate_with(seed, count, &shapes, constrained).unwrap();
            assert_eq!(
                text,
                serde_json::to_string_pretty(&again).unwrap() + "\n",
                "{name}"
            );
            files.push(file);
        }
        // No held-out problem is in the training set, whatever its name.
        let unnamed = |file: &ProblemFile| -> Vec<serde_json::Value> {
            let mut value = serde_json::to_value(file).unwrap();
            let problems = value["problems"].as_array_mut().unwrap();
            for p in problems.iter_mut() {
                p.as_object_mut().unwrap().remove("name");
            }
            problems.clone()
        };
        let held = unnamed(&files[0]);
        for training in [&files[1], &files[2], &files[3]] {
            assert!(unnamed(training).iter().all(|p| !held.contains(p)));
        }
    }

    #[test]
    fn random_allocations_score_clearly_below_the_heldout_optima() {
        let (_, file) = heldout();
        let problems = select_problems(&file, None, "held-out").unwrap();
        assert_eq!(problems.len(), 12);
        let mut rng = ChaCha8Rng::seed_from_u64(2024);
        let mut ratios = Vec::new();
        for problem in &problems {
            let ratio = random_mean(problem, &mut rng) / problem.optimum;
            assert!(
                ratio < 0.6,
                "{}: random allocations average {ratio:.3} of the optimum",
                problem.name
            );
            ratios.push(ratio);
        }
        let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
        assert!(
            mean < 0.4,
            "random allocations average {mean:.3} of the optima"
        );
    }
}

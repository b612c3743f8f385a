//! The emergency-response scenario ([`crate::env`]) as a benchmark problem: a ground truth whose
//! per-trial reward is one seeded episode of the three simulations and whose expected reward is
//! a table of episode means, one entry per task and per species-count row of a box.
//!
//! A task's reward depends only on the robots sent to it, so the expected total of an
//! allocation is `sum_m E[r_m(x_m)]`, and the table `T[m][x]` (mean of `K` episodes, the same
//! `K` seeds for every row) prices every allocation of the box at once; the optimum over all
//! allocations of a team is then exact for that table (max-plus convolution over the rows,
//! [`crate::solver::best_allocation`]), and its standard error is
//! `sqrt(sum_m se_m(x*_m)^2)`. Rows are in the order of [`crate::solver::box_rows`] (species 0
//! varying fastest).
//!
//! Building a table runs `3 K prod_s (N_s + 1)` episodes (in parallel); loading one runs none.
//! Nothing here is used by the daemon.

use anyhow::{Context, bail, ensure};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use super::problem::{GroundTruth, KnownOptimum, Problem, ProblemFile, ProblemSpec, check_matrix};
use crate::domain::{SpeciesSpec, Team};
use crate::env::{Emergency, Estimate, Options, PAPER_SPECIES, SpeciesTraits, TASKS, TRAITS, Task};
use crate::solver::box_rows;

/// The emergency ground truth: the scenario's options, the species it was tabulated for, and
/// the table of expected rewards over the box `0 <= x <= span`.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct EmergencyTruth {
    #[serde(default)]
    pub options: Options,
    /// Traits per species, in the order speed, water, payload, sensing radius.
    pub species: Vec<Vec<f64>>,
    /// The largest count of each species the table covers.
    pub span: Vec<u32>,
    pub table: RewardTable,
}

/// Episode means over the box, per task.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RewardTable {
    /// Episodes per entry.
    pub episodes: usize,
    /// Base seed of the episodes ([`crate::env::episode_seed`]).
    pub seed: u64,
    /// Per task, the mean reward of each row of the box.
    pub mean: Vec<Vec<f64>>,
    /// Per task, the standard error of each mean.
    pub standard_error: Vec<Vec<f64>>,
}

impl EmergencyTruth {
    /// The scenario it simulates.
    pub fn scenario(&self) -> anyhow::Result<Emergency> {
        let species = self
            .species
            .iter()
            .map(|t| match t[..] {
                [speed, water, payload, sensing_radius] => Ok(SpeciesTraits {
                    speed,
                    water,
                    payload,
                    sensing_radius,
                }),
                _ => bail!(
                    "ground_truth.species: every entry needs {} traits",
                    TRAITS.len()
                ),
            })
            .collect::<anyhow::Result<Vec<_>>>()?;
        Emergency::new(species, self.options).context("ground_truth")
    }

    /// The index of `row` in the box, if it lies inside.
    pub fn row_index(&self, row: &[u32]) -> Option<usize> {
        if row.len() != self.span.len() {
            return None;
        }
        let mut index = 0usize;
        for (&x, &n) in row.iter().zip(&self.span).rev() {
            if x > n {
                return None;
            }
            index = index * (n as usize + 1) + x as usize;
        }
        Some(index)
    }

    /// Expected reward of task `m` for the species counts `row` (inside the box).
    pub fn row_reward(&self, m: usize, row: &[u32]) -> Option<f64> {
        let k = self.row_index(row)?;
        self.table.mean.get(m)?.get(k).copied()
    }

    /// Expected reward of task `m` at the raw aggregate `y`: the table entry of the row of the
    /// box whose aggregate is nearest to `y` (exactly the row that makes `y` when the species'
    /// trait vectors are linearly independent, as the paper's are).
    pub fn aggregate_reward(&self, m: usize, y: &[f64]) -> f64 {
        let mut best = (f64::INFINITY, 0usize);
        for (k, row) in box_rows(&self.span).iter().enumerate() {
            let distance: f64 = (0..y.len())
                .map(|u| {
                    let made: f64 = row
                        .iter()
                        .zip(&self.species)
                        .map(|(&x, t)| f64::from(x) * t.get(u).copied().unwrap_or(0.0))
                        .sum();
                    (made - y[u]) * (made - y[u])
                })
                .sum();
            if distance < best.0 {
                best = (distance, k);
            }
        }
        self.table
            .mean
            .get(m)
            .and_then(|t| t.get(best.1))
            .copied()
            .unwrap_or(0.0)
    }

    /// One episode's rewards for the allocation `rows`.
    pub fn episode(&self, rows: &[Vec<u32>], seed: u64) -> anyhow::Result<Vec<f64>> {
        Ok(self.scenario()?.episode(rows, seed)?.to_vec())
    }

    /// Checks the truth against a problem of `n_tasks` tasks and `n_traits` traits.
    pub fn check(&self, n_tasks: usize, n_traits: usize) -> anyhow::Result<()> {
        ensure!(
            n_tasks == TASKS.len(),
            "ground_truth: the emergency scenario has {} tasks ({}), the problem {n_tasks}",
            TASKS.len(),
            TASKS.join(", ")
        );
        ensure!(
            n_traits == TRAITS.len(),
            "ground_truth: the emergency scenario has {} traits ({}), the problem {n_traits}",
            TRAITS.len(),
            TRAITS.join(", ")
        );
        self.scenario()?;
        ensure!(
            self.span.len() == self.species.len(),
            "ground_truth.span: expected {} entries (one per species), found {}",
            self.species.len(),
            self.span.len()
        );
        ensure!(
            self.span.iter().all(|&n| n <= 64),
            "ground_truth.span: at most 64 robots of a species"
        );
        let rows: usize = self.span.iter().map(|&n| n as usize + 1).product();
        ensure!(
            self.table.episodes > 0,
            "ground_truth.table.episodes: at least 1"
        );
        check_matrix(
            "table.mean",
            &self.table.mean,
            n_tasks,
            rows,
            |v| (0.0..=1.0).contains(&v),
            "in [0, 1]",
        )?;
        check_matrix(
            "table.standard_error",
            &self.table.standard_error,
            n_tasks,
            rows,
            |v| v.is_finite() && v >= 0.0,
            "finite and 0 or more",
        )?;
        Ok(())
    }

    /// Checks that `team` is the table's species with counts inside the box.
    pub fn check_team(&self, team: &Team) -> anyhow::Result<()> {
        ensure!(
            team.n_species() == self.species.len(),
            "species: the ground truth was tabulated for {} species, the team has {}",
            self.species.len(),
            team.n_species()
        );
        for (s, (species, traits)) in team.species().iter().zip(&self.species).enumerate() {
            ensure!(
                species.traits == *traits,
                "species[{s}]: traits {:?} differ from the ground truth's {traits:?}",
                species.traits
            );
            ensure!(
                species.count <= self.span[s],
                "species[{s}]: {} robots, the table covers at most {}",
                species.count,
                self.span[s]
            );
        }
        Ok(())
    }
}

/// The table of `scenario` over the box `span`: `episodes` episodes per task and row from
/// `seed`, on `jobs` threads.
pub fn tabulate(
    scenario: &Emergency,
    span: &[u32],
    episodes: usize,
    seed: u64,
    jobs: usize,
    progress: &(dyn Fn(usize) + Sync),
) -> anyhow::Result<RewardTable> {
    ensure!(episodes > 0, "--episodes must be at least 1");
    let rows = box_rows(span);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(jobs.max(1))
        .build()?;
    let work: Vec<(Task, &Vec<u32>)> = Task::ALL
        .iter()
        .flat_map(|&task| rows.iter().map(move |row| (task, row)))
        .collect();
    let estimates: Vec<Estimate> = pool.install(|| {
        work.par_iter()
            .map(|(task, row)| {
                let estimate = scenario.estimate(*task, row, episodes, seed);
                progress(1);
                estimate
            })
            .collect::<Result<Vec<_>, _>>()
    })?;
    let per_task = |f: fn(&Estimate) -> f64, digits: i32| -> Vec<Vec<f64>> {
        estimates
            .chunks(rows.len())
            .map(|chunk| chunk.iter().map(|e| round(f(e), digits)).collect())
            .collect()
    };
    Ok(RewardTable {
        episodes,
        seed,
        mean: per_task(|e| e.mean, 6),
        standard_error: per_task(|e| e.standard_error, 6),
    })
}

fn round(v: f64, digits: i32) -> f64 {
    let k = 10f64.powi(digits);
    (v * k).round() / k
}

/// One team of the paper's species for the problem file.
#[derive(Debug, Clone)]
pub struct TeamSpec {
    pub name: String,
    pub counts: Vec<u32>,
    /// The paper's hand-set optimum (allocation and per-task scores), if it has one.
    pub published: Option<KnownOptimum>,
}

/// The paper's teams: [4, 4, 4, 3] and [3, 3, 3, 3] with the reference code's hand-set optima
/// (the second's scores copied from the first), and the appendix's [5, 4, 6, 3].
pub fn paper_teams() -> Vec<TeamSpec> {
    let hand_set = |k: u32| KnownOptimum {
        allocation: vec![vec![k, 0, 0, 1], vec![0, k, 0, 1], vec![0, 0, k, 1]],
        total: 1.81,
        task_rewards: Some(vec![0.68, 0.53, 0.6]),
    };
    vec![
        TeamSpec {
            name: "emergency-4443".into(),
            counts: vec![4, 4, 4, 3],
            published: Some(hand_set(4)),
        },
        TeamSpec {
            name: "emergency-3333".into(),
            counts: vec![3, 3, 3, 3],
            published: Some(hand_set(3)),
        },
        TeamSpec {
            name: "emergency-5463".into(),
            counts: vec![5, 4, 6, 3],
            published: None,
        },
    ]
}

/// The problem file of `teams` of the paper's species, with one table over the smallest box
/// holding every team (shared, so the teams have the same ground truth) and each team's
/// optimum over that table.
pub fn problem_file(
    teams: &[TeamSpec],
    options: Options,
    episodes: usize,
    seed: u64,
    jobs: usize,
    progress: &(dyn Fn(usize) + Sync),
) -> anyhow::Result<ProblemFile> {
    ensure!(!teams.is_empty(), "no team");
    let scenario = Emergency::paper(options)?;
    let mut span = vec![0u32; PAPER_SPECIES.len()];
    for team in teams {
        ensure!(
            team.counts.len() == span.len(),
            "team {}: expected {} counts (species A-D), found {}",
            team.name,
            span.len(),
            team.counts.len()
        );
        for (s, &c) in team.counts.iter().enumerate() {
            span[s] = span[s].max(c);
        }
    }
    let table = tabulate(&scenario, &span, episodes, seed, jobs, progress)?;
    let truth = GroundTruth::Emergency(Box::new(EmergencyTruth {
        options,
        species: PAPER_SPECIES.iter().map(|(_, t)| t.to_vec()).collect(),
        span,
        table,
    }));
    let mut problems = Vec::with_capacity(teams.len());
    for team in teams {
        let mut spec = ProblemSpec {
            name: team.name.clone(),
            tasks: TASKS.iter().map(|t| t.to_string()).collect(),
            traits: TRAITS.iter().map(|t| t.to_string()).collect(),
            species: PAPER_SPECIES
                .iter()
                .zip(&team.counts)
                .map(|((name, t), &count)| SpeciesSpec {
                    name: name.to_string(),
                    count,
                    traits: t.to_vec(),
                })
                .collect(),
            ground_truth: truth.clone(),
            noise_sd: vec![0.0; TASKS.len()],
            published_optimum: team.published.clone(),
            exhaustive_optimum: None,
            constraints: Default::default(),
        };
        let problem = Problem::from_spec(&spec)?;
        spec.exhaustive_optimum = Some(KnownOptimum {
            allocation: problem.optimum_allocation.rows().to_vec(),
            total: problem.optimum,
            task_rewards: Some(problem.expected_rewards(&problem.optimum_allocation)),
        });
        problems.push(spec);
    }
    Ok(ProblemFile {
        source: Some(format!(
            "cocoa problems emergency --episodes {episodes} --seed {seed} --avoidance {} --fire-credit {} --coverage {} --steps {}",
            options.avoidance.name(),
            options.fire_credit.name(),
            options.coverage.name(),
            options.steps
        )),
        problems,
        protocol: None,
    })
}

/// The standard error of an allocation's expected total under the table.
pub fn total_standard_error(truth: &EmergencyTruth, rows: &[Vec<u32>]) -> f64 {
    rows.iter()
        .enumerate()
        .filter_map(|(m, row)| {
            let k = truth.row_index(row)?;
            truth.table.standard_error.get(m)?.get(k).copied()
        })
        .map(|se| se * se)
        .sum::<f64>()
        .sqrt()
}

/// JSON text with every array of numbers on one line (tables stay readable and small).
pub fn compact_json(value: &impl Serialize) -> anyhow::Result<String> {
    let pretty = serde_json::to_string_pretty(value)?;
    let mut out = String::with_capacity(pretty.len());
    let (mut in_string, mut escaped) = (false, false);
    let mut rest = pretty.as_str();
    while let Some(c) = rest.chars().next() {
        let width = c.len_utf8();
        if in_string {
            out.push(c);
            match (escaped, c) {
                (true, _) => escaped = false,
                (false, '\\') => escaped = true,
                (false, '"') => in_string = false,
                _ => {}
            }
            rest = &rest[width..];
            continue;
        }
        if c == '"' {
            in_string = true;
        }
        if c == '[' {
            // An array of numbers: no nested array, object or string before its end.
            if let Some(end) = rest.find(']') {
                let inner = &rest[1..end];
                if !inner.contains(['[', '{', '"']) && !inner.trim().is_empty() {
                    let items: Vec<&str> = inner.split(',').map(str::trim).collect();
                    out.push('[');
                    out.push_str(&items.join(", "));
                    out.push(']');
                    rest = &rest[end + 1..];
                    continue;
                }
            }
        }
        out.push(c);
        rest = &rest[width..];
    }
    Ok(out + "\n")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::Allocation;
    use crate::env::CoverageArea;

    fn small_file() -> ProblemFile {
        let teams = vec![
            TeamSpec {
                name: "a".into(),
                counts: vec![1, 1, 0, 1],
                published: None,
            },
            TeamSpec {
                name: "b".into(),
                counts: vec![0, 1, 1, 1],
                published: None,
            },
        ];
        let options = Options {
            steps: 300,
            coverage: CoverageArea::Reference,
            ..Options::default()
        };
        problem_file(&teams, options, 3, 5, 2, &|_| {}).unwrap()
    }

    #[test]
    fn the_table_prices_rows_and_the_optimum_is_the_best_allocation_of_the_box() {
        let file = small_file();
        let text = compact_json(&file).unwrap();
        // The compact text is the same file.
        let back: ProblemFile = serde_json::from_str(&text).unwrap();
        assert_eq!(
            serde_json::to_value(&back).unwrap(),
            serde_json::to_value(&file).unwrap()
        );
        assert!(text.contains("\"span\": [1, 1, 1, 1]"), "{text}");
        let problems = super::super::select_problems(&file, None, "test").unwrap();
        let GroundTruth::Emergency(truth) = &problems[0].truth else {
            panic!("an emergency truth");
        };
        // The shared box spans both teams: 2^4 rows.
        assert_eq!(truth.table.mean[0].len(), 16);
        for problem in &problems {
            // Brute force over every allocation of the team.
            let counts = problem.team.counts();
            let rows = box_rows(&counts);
            let mut best = f64::NEG_INFINITY;
            for a in &rows {
                for b in &rows {
                    for c in &rows {
                        let x = vec![a.clone(), b.clone(), c.clone()];
                        if let Ok(x) = Allocation::new(x, &problem.team, 3) {
                            best = best.max(problem.expected_total(&x));
                        }
                    }
                }
            }
            assert!((best - problem.optimum).abs() < 1e-12, "{}", problem.name);
            // The table's entries are the episode means they claim to be.
            let scenario = truth.scenario().unwrap();
            let row = &problem.optimum_allocation.rows()[0];
            let estimate = scenario.estimate(Task::Fire, row, 3, 5).unwrap();
            let got = truth.row_reward(0, row).unwrap();
            assert!((estimate.mean - got).abs() < 1e-6);
            // The aggregate of a row finds that row's entry.
            let y = problem.team.aggregate_row(row);
            assert_eq!(truth.aggregate_reward(0, &y), got);
        }
    }

    #[test]
    fn a_table_that_does_not_fit_the_problem_is_refused() {
        let file = small_file();
        let mut spec = file.problems[0].clone();
        spec.species[0].count = 2;
        let err = format!("{:#}", Problem::from_spec(&spec).unwrap_err());
        assert!(
            err.contains("species[0]: 2 robots, the table covers at most 1"),
            "{err}"
        );
        let mut spec = file.problems[0].clone();
        spec.species[1].traits[2] = 6.0;
        let err = format!("{:#}", Problem::from_spec(&spec).unwrap_err());
        assert!(err.contains("species[1]: traits"), "{err}");
        let mut spec = file.problems[0].clone();
        if let GroundTruth::Emergency(truth) = &mut spec.ground_truth {
            truth.table.mean[2].pop();
        }
        let err = format!("{:#}", Problem::from_spec(&spec).unwrap_err());
        assert!(
            err.contains("ground_truth.table.mean[2]: expected 16 entries"),
            "{err}"
        );
    }

    /// The committed problem file: valid, its optima the best of every allocation under its
    /// table, and the reference's hand-set optimum what it is.
    #[test]
    fn the_committed_file_holds_and_shows_what_the_hand_set_optimum_gets_wrong() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/emergency-problems.json");
        let problems = super::super::load_problems(&path, None).unwrap();
        assert_eq!(problems.len(), 3);
        // The table is what the simulation gives now (a change to it needs a new table).
        let GroundTruth::Emergency(truth) = &problems[0].truth else {
            panic!("an emergency truth");
        };
        let scenario = truth.scenario().unwrap();
        for (task, row) in [(Task::Fire, [1, 0, 0, 1]), (Task::Debris, [0, 2, 0, 0])] {
            let estimate = scenario
                .estimate(task, &row, truth.table.episodes, truth.table.seed)
                .unwrap();
            let stored = truth.row_reward(task.index(), &row).unwrap();
            assert!(
                (estimate.mean - stored).abs() < 1e-6,
                "{row:?}: {estimate:?} vs {stored}"
            );
        }
        for problem in &problems {
            let GroundTruth::Emergency(truth) = &problem.truth else {
                panic!("an emergency truth");
            };
            assert_eq!(truth.options.coverage, CoverageArea::Reference);
            // The optimum beats every single-task transfer of one robot from it.
            let best = problem.optimum;
            let rows = problem.optimum_allocation.rows().to_vec();
            for from in 0..3 {
                for to in 0..4 {
                    for s in 0..4 {
                        if rows[from][s] == 0 || from == to {
                            continue;
                        }
                        let mut moved = rows.clone();
                        moved[from][s] -= 1;
                        if to < 3 {
                            moved[to][s] += 1;
                        }
                        let x = Allocation::new(moved, &problem.team, 3).unwrap();
                        assert!(problem.expected_total(&x) <= best + 1e-12);
                    }
                }
            }
            if let Some(published) = problem.published_optimum {
                // 1.81 for both paper teams; for [3, 3, 3, 3] it is far above anything the
                // team can reach, because it is [4, 4, 4, 3]'s copied.
                assert_eq!(published, 1.81);
                let k = problem.team.counts()[0];
                let hand_set = vec![vec![k, 0, 0, 1], vec![0, k, 0, 1], vec![0, 0, k, 1]];
                let x = Allocation::new(hand_set, &problem.team, 3).unwrap();
                let real = problem.expected_total(&x);
                assert!(
                    real < best,
                    "{}: the hand-set allocation is not the optimum",
                    problem.name
                );
                if k == 3 {
                    assert!(best < 0.85 * published, "{}: {best}", problem.name);
                }
            }
        }
    }

    /// A trial observes one episode, its seed drawn from the runner's stream; the runner plays
    /// strategies on the problems and scores them by the table.
    #[test]
    fn trials_observe_seeded_episodes_and_the_runner_scores_them_by_the_table() {
        use rand::{RngExt, SeedableRng};
        let file = small_file();
        let problems = super::super::select_problems(&file, None, "test").unwrap();
        let problem = &problems[0];
        let GroundTruth::Emergency(truth) = &problem.truth else {
            panic!("an emergency truth");
        };
        let x = problem.optimum_allocation.clone();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let observed = problem.observe(&x, &mut rng).unwrap();
        let mut again = rand_chacha::ChaCha8Rng::seed_from_u64(4);
        let seed: u64 = again.random();
        assert_eq!(observed, truth.episode(x.rows(), seed).unwrap());
        let config = crate::sim::RunConfig {
            strategies: ["random", "allocation-ucb"]
                .iter()
                .map(|n| {
                    (
                        n.to_string(),
                        crate::strategy::StrategySpec::by_name(n).unwrap(),
                    )
                })
                .collect(),
            rounds: 1,
            iterations: 6,
            seed: 2,
            jobs: 1,
            progress: false,
            demonstrations: 0,
            demo_band: (1.0, 2.0),
            demo_source: None,
            pretrain: None,
        };
        let results = crate::sim::run_experiment(&problems, &config).unwrap();
        assert_eq!(results.len(), 4);
        for run in &results {
            let problem = problems.iter().find(|p| p.name == run.problem).unwrap();
            for t in &run.trials {
                let rows: Vec<Vec<u32>> = serde_json::from_str(&t.allocation).unwrap();
                let x = Allocation::new(rows, &problem.team, 3).unwrap();
                assert_eq!(t.expected_total, problem.expected_total(&x));
                assert!(t.bur <= 1.0 + 1e-12 && t.bur >= 0.0);
                assert!((0.0..=3.0).contains(&t.observed_total));
            }
        }
    }
}

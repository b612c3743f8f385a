//! Benchmark problems: a team, its tasks, a ground-truth reward per task, and known optima.
//!
//! The file format (JSON) is the one of the paper's benchmark file:
//!
//! ```json
//! {"problems": [{
//!    "name": "paper-team-1", "tasks": ["task-1", ...], "traits": ["speed", ...],
//!    "species": [{"name": "species-1", "count": 7, "traits": [28.1, 363.2, 51.2]}, ...],
//!    "ground_truth": {"kind": "gaussian-bump", "scale": 2e8, "mu": [[..], ..], "var": [[..], ..]},
//!    "noise_sd": [0.236, 0.282, 0.232],
//!    "published_optimum": {"allocation": [[..]], "total": 34.55},      (optional)
//!    "exhaustive_optimum": {"allocation": [[..]], "total": 35.66}      (optional)
//! }]}
//! ```
//!
//! `gaussian-bump`: `f_m(y) = scale / (2 pi sqrt(prod_u var_mu)) * exp(-1/2 sum_u (y_u - mu_mu)^2 / var_mu)`
//! on the raw aggregate `y = x_m Q` (the reference code's normalising constant, kept as is).
//! A missing exhaustive optimum is computed exactly (see [`exact_optimum`]).

use anyhow::{Context, bail, ensure};
use serde::{Deserialize, Serialize};

use crate::domain::{Allocation, Name, SpeciesSpec, Team, unique_names};
use crate::solver::{best_allocation, box_rows, maxplus_cost};

/// A ground-truth trait-reward map per task, on raw trait aggregates.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum GroundTruth {
    /// An axis-aligned Gaussian bump per task.
    GaussianBump {
        scale: f64,
        mu: Vec<Vec<f64>>,
        var: Vec<Vec<f64>>,
    },
}

impl GroundTruth {
    /// Expected (noise-free) reward of task `m` at raw aggregate `y`.
    pub fn reward(&self, m: usize, y: &[f64]) -> f64 {
        match self {
            GroundTruth::GaussianBump { scale, mu, var } => {
                let det: f64 = var[m].iter().product();
                let q: f64 = y
                    .iter()
                    .zip(&mu[m])
                    .zip(&var[m])
                    .map(|((y, mu), v)| (y - mu) * (y - mu) / v)
                    .sum();
                scale / (2.0 * std::f64::consts::PI * det.sqrt()) * (-0.5 * q).exp()
            }
        }
    }

    fn check(&self, n_tasks: usize, n_traits: usize) -> anyhow::Result<()> {
        match self {
            GroundTruth::GaussianBump { scale, mu, var } => {
                ensure!(
                    scale.is_finite() && *scale > 0.0,
                    "ground_truth.scale must be positive"
                );
                for (field, rows) in [("mu", mu), ("var", var)] {
                    ensure!(
                        rows.len() == n_tasks,
                        "ground_truth.{field}: expected {n_tasks} rows (one per task), found {}",
                        rows.len()
                    );
                    for (m, row) in rows.iter().enumerate() {
                        ensure!(
                            row.len() == n_traits,
                            "ground_truth.{field}[{m}]: expected {n_traits} entries, found {}",
                            row.len()
                        );
                        ensure!(
                            row.iter().all(|v| v.is_finite()),
                            "ground_truth.{field}[{m}]: entries must be finite"
                        );
                    }
                }
                ensure!(
                    var.iter().flatten().all(|&v| v > 0.0),
                    "ground_truth.var: entries must be positive"
                );
                Ok(())
            }
        }
    }
}

/// A known optimum as stored in a problem file.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct KnownOptimum {
    pub allocation: Vec<Vec<u32>>,
    pub total: f64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub task_rewards: Option<Vec<f64>>,
}

/// One problem as written in the file.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ProblemSpec {
    pub name: String,
    pub tasks: Vec<String>,
    pub traits: Vec<String>,
    pub species: Vec<SpeciesSpec>,
    pub ground_truth: GroundTruth,
    pub noise_sd: Vec<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub published_optimum: Option<KnownOptimum>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exhaustive_optimum: Option<KnownOptimum>,
}

/// A problem file: a list of problems, and optionally which of them a default run uses
/// (`protocol.reported_teams`). Other keys are documentation and are ignored.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ProblemFile {
    pub problems: Vec<ProblemSpec>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub protocol: Option<Protocol>,
}

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Protocol {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reported_teams: Option<Vec<String>>,
}

/// A validated benchmark problem.
#[derive(Debug, Clone)]
pub struct Problem {
    pub name: String,
    pub tasks: Vec<Name>,
    pub team: Team,
    pub truth: GroundTruth,
    pub noise_sd: Vec<f64>,
    /// The optimum over all allocations (idle robots allowed).
    pub optimum: f64,
    pub optimum_allocation: Allocation,
    /// The optimum the paper normalised by, where the file gives one.
    pub published_optimum: Option<f64>,
}

impl Problem {
    pub fn from_spec(spec: &ProblemSpec) -> anyhow::Result<Self> {
        let ctx = || format!("problem {:?}", spec.name);
        let tasks = unique_names(&spec.tasks, "tasks").with_context(ctx)?;
        let team = Team::new(&spec.traits, &spec.species).with_context(ctx)?;
        spec.ground_truth
            .check(tasks.len(), team.n_traits())
            .with_context(ctx)?;
        ensure!(
            spec.noise_sd.len() == tasks.len()
                && spec.noise_sd.iter().all(|s| s.is_finite() && *s >= 0.0),
            "problem {:?}: noise_sd must have one finite non-negative entry per task",
            spec.name
        );
        let (optimum, optimum_allocation) = match &spec.exhaustive_optimum {
            Some(known) => {
                let allocation = Allocation::new(known.allocation.clone(), &team, tasks.len())
                    .with_context(ctx)?;
                (known.total, allocation)
            }
            None => exact_optimum(&team, tasks.len(), &spec.ground_truth).with_context(ctx)?,
        };
        let problem = Problem {
            name: spec.name.clone(),
            tasks,
            team,
            truth: spec.ground_truth.clone(),
            noise_sd: spec.noise_sd.clone(),
            optimum,
            optimum_allocation,
            published_optimum: spec.published_optimum.as_ref().map(|o| o.total),
        };
        let check = problem.expected_total(&problem.optimum_allocation);
        if (check - problem.optimum).abs() > 1e-6 * problem.optimum.abs().max(1.0) {
            bail!(
                "problem {:?}: the stated optimum {} does not match its allocation's reward {check}",
                spec.name,
                problem.optimum
            );
        }
        Ok(problem)
    }

    pub fn n_tasks(&self) -> usize {
        self.tasks.len()
    }

    /// Expected per-task rewards of an allocation.
    pub fn expected_rewards(&self, allocation: &Allocation) -> Vec<f64> {
        let y = allocation.aggregate(&self.team);
        (0..self.n_tasks())
            .map(|m| {
                let row: Vec<f64> = y.row(m).iter().copied().collect();
                self.truth.reward(m, &row)
            })
            .collect()
    }

    pub fn expected_total(&self, allocation: &Allocation) -> f64 {
        self.expected_rewards(allocation).iter().sum()
    }
}

/// Reads a problem file; `names` selects problems by name (`None`: the file's
/// `protocol.reported_teams` if it has one, else every problem).
pub fn load_problems(
    path: &std::path::Path,
    names: Option<&[String]>,
) -> anyhow::Result<Vec<Problem>> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("cannot read problem file {}", path.display()))?;
    let file: ProblemFile = serde_json::from_str(&text)
        .with_context(|| format!("{} is not a valid problem file", path.display()))?;
    ensure!(!file.problems.is_empty(), "{}: no problems", path.display());
    let wanted: Option<Vec<String>> = names.map(<[String]>::to_vec).or_else(|| {
        file.protocol
            .as_ref()
            .and_then(|p| p.reported_teams.clone())
    });
    let specs: Vec<&ProblemSpec> = match &wanted {
        None => file.problems.iter().collect(),
        Some(names) => names
            .iter()
            .map(|n| {
                file.problems
                    .iter()
                    .find(|p| &p.name == n)
                    .with_context(|| format!("{}: no problem named {n:?}", path.display()))
            })
            .collect::<anyhow::Result<_>>()?,
    };
    specs.into_iter().map(Problem::from_spec).collect()
}

/// The exact optimum of `sum_m f_m(x_m Q)` over all allocations (idle robots allowed), by
/// max-plus convolution over the species box ([`crate::solver::best_allocation`]); refused for
/// teams whose box makes that cost over about 2e8 operations.
pub fn exact_optimum(
    team: &Team,
    n_tasks: usize,
    truth: &GroundTruth,
) -> anyhow::Result<(f64, Allocation)> {
    let counts = team.counts();
    let rows = box_rows(&counts);
    let reward: Vec<Vec<f64>> = (0..n_tasks)
        .map(|m| {
            rows.iter()
                .map(|row| truth.reward(m, &team.aggregate_row(row)))
                .collect()
        })
        .collect();
    let (best, rows) = best_allocation(&counts, &reward, 2e8).with_context(|| {
        format!(
            "the team is too large for the exact optimum ({:.3e} pairs per task); give exhaustive_optimum in the file",
            maxplus_cost(&counts)
        )
    })?;
    Ok((best, Allocation::new(rows, team, n_tasks)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper_file() -> Option<Vec<ProblemSpec>> {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/paper-problems.json");
        let text = std::fs::read_to_string(path).ok()?;
        Some(serde_json::from_str::<ProblemFile>(&text).unwrap().problems)
    }

    #[test]
    fn published_optima_are_reproduced_by_the_ground_truth() {
        let specs = paper_file().expect("fixture present");
        for spec in &specs {
            let problem = Problem::from_spec(spec).unwrap();
            let published = spec.published_optimum.as_ref().unwrap();
            let allocation =
                Allocation::new(published.allocation.clone(), &problem.team, 3).unwrap();
            let rewards = problem.expected_rewards(&allocation);
            for (got, want) in rewards.iter().zip(published.task_rewards.as_ref().unwrap()) {
                assert!((got - want).abs() < 1e-6, "{}: {got} vs {want}", spec.name);
            }
        }
    }

    #[test]
    fn exact_optimum_matches_the_files_exhaustive_optimum() {
        let specs = paper_file().expect("fixture present");
        for spec in specs.iter().take(3) {
            let problem = Problem::from_spec(spec).unwrap();
            let (best, allocation) = exact_optimum(&problem.team, 3, &problem.truth).unwrap();
            let want = spec.exhaustive_optimum.as_ref().unwrap();
            assert!(
                (best - want.total).abs() < 1e-8,
                "{}: {best} vs {}",
                spec.name,
                want.total
            );
            assert_eq!(allocation.rows(), &want.allocation[..]);
        }
    }
}

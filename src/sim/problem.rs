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
//! Every ground truth is a reward per task `f_m(y)` of the task's raw aggregate `y = x_m Q`
//! (`ground_truth.kind` selects the shape; indices below are task `m`, trait `u`, bump `k`):
//!
//! - `gaussian-bump` (`scale`, `mu`, `var`; `mu`, `var` tasks x traits):
//!   `f_m(y) = scale / (2 pi sqrt(prod_u var_mu)) * exp(-1/2 sum_u (y_u - mu_mu)^2 / var_mu)`
//!   (the reference code's normalising constant, kept as is).
//! - `threshold` (`scale` per task, `need` and `width` tasks x traits, optional `penalty` per
//!   task): the task pays only once each trait it needs reaches its requirement, and saturates
//!   after; over-provisioning costs a little, so sending everything is not optimal:
//!   `f_m(y) = scale_m * prod_{u in N_m} sigmoid((y_u - need_mu) / width_mu)
//!   * exp(-penalty_m * sum_{u in N_m} max(0, y_u - need_mu) / need_mu)`,
//!   with `N_m = {u : need_mu > 0}` the traits task `m` needs (`need_mu = 0`: not needed, its
//!   `width_mu` is ignored), `sigmoid(z) = 1 / (1 + exp(-z))` and `penalty_m = 0` when absent.
//! - `multimodal` (`height` tasks x bumps, `center` and `var` tasks x bumps x traits; tasks may
//!   have different numbers of bumps): a sum of axis-aligned Gaussian bumps, several local
//!   optima in trait space,
//!   `f_m(y) = sum_k height_mk * exp(-1/2 sum_u (y_u - center_mku)^2 / var_mku)`.
//!
//! - `emergency` (`options`, `species`, `span`, `table`): the paper's emergency-response
//!   scenario ([`crate::env`]); a trial's reward is one seeded episode of its three
//!   simulations, the expected reward of task `m` is the episode mean `table.mean[m][x_m]` of
//!   the task's species counts `x_m` (tabulated over the box `0 <= x <= span`; see
//!   [`super::emergency`]). The problem's species must be the table's, and `noise_sd` is added
//!   on top of the episode (0: the episode is the noise).
//!
//! A missing exhaustive optimum is computed exactly (see [`exact_optimum`]).

use anyhow::{Context, bail, ensure};
use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use super::emergency::EmergencyTruth;
use crate::domain::{
    Allocation, Constraints, ConstraintsSpec, Name, SpeciesSpec, Team, unique_names,
};
use crate::mission::resolve_constraints;
use crate::solver::constrained::best_allowed;
use crate::solver::{best_allocation, box_rows, maxplus_cost};

/// A ground-truth trait-reward map per task, on raw trait aggregates (formulas in the module
/// documentation).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum GroundTruth {
    /// An axis-aligned Gaussian bump per task.
    GaussianBump {
        scale: f64,
        mu: Vec<Vec<f64>>,
        var: Vec<Vec<f64>>,
    },
    /// A product of sigmoids over the traits a task needs, times an over-provisioning penalty.
    Threshold {
        /// Reward of a task whose needs are met by far (per task).
        scale: Vec<f64>,
        /// Requirement per task and trait (raw units); 0 where the task does not need the trait.
        need: Vec<Vec<f64>>,
        /// Steepness per task and trait (raw units); ignored where `need` is 0.
        width: Vec<Vec<f64>>,
        /// Per task; none: no penalty.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        penalty: Option<Vec<f64>>,
    },
    /// A sum of axis-aligned Gaussian bumps of different heights per task.
    Multimodal {
        /// Per task, the height of each bump.
        height: Vec<Vec<f64>>,
        /// Per task and bump, the centre (one entry per trait).
        center: Vec<Vec<Vec<f64>>>,
        /// Per task and bump, the variance along each trait.
        var: Vec<Vec<Vec<f64>>>,
    },
    /// The emergency-response scenario: episodes per trial, a table of their means.
    Emergency(Box<EmergencyTruth>),
}

fn sigmoid(z: f64) -> f64 {
    1.0 / (1.0 + (-z).exp())
}

/// Checks that `rows` has `n_rows` rows of `n_cols` entries each satisfying `ok`; errors name
/// `ground_truth.<field>[i]` and say what `ok` demands.
pub(super) fn check_matrix(
    field: &str,
    rows: &[Vec<f64>],
    n_rows: usize,
    n_cols: usize,
    ok: impl Fn(f64) -> bool,
    demand: &str,
) -> anyhow::Result<()> {
    ensure!(
        rows.len() == n_rows,
        "ground_truth.{field}: expected {n_rows} rows (one per task), found {}",
        rows.len()
    );
    for (i, row) in rows.iter().enumerate() {
        ensure!(
            row.len() == n_cols,
            "ground_truth.{field}[{i}]: expected {n_cols} entries, found {}",
            row.len()
        );
        if let Some(j) = row.iter().position(|&v| !ok(v)) {
            bail!(
                "ground_truth.{field}[{i}][{j}]: entries must be {demand}, found {}",
                row[j]
            );
        }
    }
    Ok(())
}

/// Checks that `values` has `n` entries (one per `per`) each satisfying `ok`.
fn check_vector(
    field: &str,
    values: &[f64],
    (n, per): (usize, &str),
    ok: impl Fn(f64) -> bool,
    demand: &str,
) -> anyhow::Result<()> {
    ensure!(
        values.len() == n,
        "ground_truth.{field}: expected {n} entries (one per {per}), found {}",
        values.len()
    );
    if let Some(i) = values.iter().position(|&v| !ok(v)) {
        bail!(
            "ground_truth.{field}[{i}]: must be {demand}, found {}",
            values[i]
        );
    }
    Ok(())
}

fn positive(v: f64) -> bool {
    v.is_finite() && v > 0.0
}

fn non_negative(v: f64) -> bool {
    v.is_finite() && v >= 0.0
}

impl GroundTruth {
    /// Expected (noise-free) reward of task `m` at raw aggregate `y` (for `emergency`, see
    /// [`EmergencyTruth::aggregate_reward`]; [`GroundTruth::row_reward`] is exact for every kind).
    pub fn reward(&self, m: usize, y: &[f64]) -> f64 {
        match self {
            GroundTruth::Emergency(truth) => truth.aggregate_reward(m, y),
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
            GroundTruth::Threshold {
                scale,
                need,
                width,
                penalty,
            } => {
                let mut met = 1.0;
                let mut excess = 0.0;
                for ((&y, &need), &width) in y.iter().zip(&need[m]).zip(&width[m]) {
                    if need > 0.0 {
                        met *= sigmoid((y - need) / width);
                        excess += (y - need).max(0.0) / need;
                    }
                }
                let penalty = penalty.as_ref().map_or(0.0, |p| p[m]);
                scale[m] * met * (-penalty * excess).exp()
            }
            GroundTruth::Multimodal {
                height,
                center,
                var,
            } => height[m]
                .iter()
                .zip(&center[m])
                .zip(&var[m])
                .map(|((h, c), v)| {
                    let q: f64 = y
                        .iter()
                        .zip(c)
                        .zip(v)
                        .map(|((y, c), v)| (y - c) * (y - c) / v)
                        .sum();
                    h * (-0.5 * q).exp()
                })
                .sum(),
        }
    }

    /// Expected reward of task `m` for the species counts `row` of `team`.
    pub fn row_reward(&self, m: usize, team: &Team, row: &[u32]) -> f64 {
        match self {
            GroundTruth::Emergency(truth) => truth
                .row_reward(m, row)
                .unwrap_or_else(|| truth.aggregate_reward(m, &team.aggregate_row(row))),
            _ => self.reward(m, &team.aggregate_row(row)),
        }
    }

    /// The reward scale of task `m`: the peak of its bump (`gaussian-bump`), `scale_m`
    /// (`threshold`, the supremum), its highest bump's height (`multimodal`), or 1
    /// (`emergency`, whose rewards are shares of a task done).
    pub fn reward_scale(&self, m: usize) -> f64 {
        match self {
            GroundTruth::Emergency(_) => 1.0,
            GroundTruth::GaussianBump { scale, var, .. } => {
                let det: f64 = var[m].iter().product();
                scale / (2.0 * std::f64::consts::PI * det.sqrt())
            }
            GroundTruth::Threshold { scale, .. } => scale[m],
            GroundTruth::Multimodal { height, .. } => height[m].iter().copied().fold(0.0, f64::max),
        }
    }

    /// The shape's name as the file writes it (`ground_truth.kind`).
    pub fn kind(&self) -> &'static str {
        match self {
            GroundTruth::GaussianBump { .. } => "gaussian-bump",
            GroundTruth::Threshold { .. } => "threshold",
            GroundTruth::Multimodal { .. } => "multimodal",
            GroundTruth::Emergency(_) => "emergency",
        }
    }

    fn check(&self, n_tasks: usize, n_traits: usize) -> anyhow::Result<()> {
        match self {
            GroundTruth::Emergency(truth) => truth.check(n_tasks, n_traits),
            GroundTruth::GaussianBump { scale, mu, var } => {
                ensure!(
                    scale.is_finite() && *scale > 0.0,
                    "ground_truth.scale must be positive"
                );
                check_matrix("mu", mu, n_tasks, n_traits, f64::is_finite, "finite")?;
                check_matrix(
                    "var",
                    var,
                    n_tasks,
                    n_traits,
                    |v| v.is_finite() && v > 0.0,
                    "positive and finite",
                )?;
                Ok(())
            }
            GroundTruth::Threshold {
                scale,
                need,
                width,
                penalty,
            } => {
                check_vector("scale", scale, (n_tasks, "task"), positive, "positive")?;
                check_matrix(
                    "need",
                    need,
                    n_tasks,
                    n_traits,
                    non_negative,
                    "finite and non-negative",
                )?;
                check_matrix(
                    "width",
                    width,
                    n_tasks,
                    n_traits,
                    non_negative,
                    "finite and non-negative",
                )?;
                for (m, (need, width)) in need.iter().zip(width).enumerate() {
                    ensure!(
                        need.iter().any(|&v| v > 0.0),
                        "ground_truth.need[{m}]: the task needs no trait (every entry is 0)"
                    );
                    if let Some(u) = (0..n_traits).find(|&u| need[u] > 0.0 && width[u] <= 0.0) {
                        bail!(
                            "ground_truth.width[{m}][{u}]: must be positive where need is positive"
                        );
                    }
                }
                if let Some(penalty) = penalty {
                    check_vector(
                        "penalty",
                        penalty,
                        (n_tasks, "task"),
                        non_negative,
                        "finite and non-negative",
                    )?;
                }
                Ok(())
            }
            GroundTruth::Multimodal {
                height,
                center,
                var,
            } => {
                ensure!(
                    height.len() == n_tasks,
                    "ground_truth.height: expected {n_tasks} rows (one per task), found {}",
                    height.len()
                );
                for (field, per_task) in [("center", center), ("var", var)] {
                    ensure!(
                        per_task.len() == n_tasks,
                        "ground_truth.{field}: expected {n_tasks} entries (one per task), found {}",
                        per_task.len()
                    );
                }
                for (m, heights) in height.iter().enumerate() {
                    let bumps = heights.len();
                    ensure!(
                        bumps > 0,
                        "ground_truth.height[{m}]: a task needs at least one bump"
                    );
                    check_vector(
                        &format!("height[{m}]"),
                        heights,
                        (bumps, "bump"),
                        positive,
                        "positive",
                    )?;
                    for (field, rows) in [("center", &center[m]), ("var", &var[m])] {
                        ensure!(
                            rows.len() == bumps,
                            "ground_truth.{field}[{m}]: expected {bumps} rows (one per bump of height[{m}]), found {}",
                            rows.len()
                        );
                    }
                    for k in 0..bumps {
                        check_vector(
                            &format!("center[{m}][{k}]"),
                            &center[m][k],
                            (n_traits, "trait"),
                            f64::is_finite,
                            "finite",
                        )?;
                        check_vector(
                            &format!("var[{m}][{k}]"),
                            &var[m][k],
                            (n_traits, "trait"),
                            positive,
                            "positive",
                        )?;
                    }
                }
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
    /// Rules every strategy keeps to, as a mission's `constraints` (the optima are under them).
    #[serde(default, skip_serializing_if = "ConstraintsSpec::is_empty")]
    pub constraints: ConstraintsSpec,
}

/// A problem file: a list of problems, and optionally where they come from (`source`, free
/// text) and which of them a default run uses (`protocol.reported_teams`). Other keys are
/// documentation and are ignored.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ProblemFile {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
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
    /// The rules, as written and resolved against the team.
    pub constraints: ConstraintsSpec,
    pub rules: Constraints,
    /// The optimum over all allocations the rules allow (idle robots allowed unless
    /// `deploy_all`).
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
        if let GroundTruth::Emergency(truth) = &spec.ground_truth {
            truth.check_team(&team).with_context(ctx)?;
        }
        ensure!(
            spec.noise_sd.len() == tasks.len()
                && spec.noise_sd.iter().all(|s| s.is_finite() && *s >= 0.0),
            "problem {:?}: noise_sd must have one finite non-negative entry per task",
            spec.name
        );
        let rules = resolve_constraints(&spec.constraints, &tasks, &team).with_context(ctx)?;
        let (optimum, optimum_allocation) = match &spec.exhaustive_optimum {
            Some(known) => {
                let allocation = Allocation::new(known.allocation.clone(), &team, tasks.len())
                    .with_context(ctx)?;
                let broken = rules.violations(allocation.rows(), &team, &team.counts());
                ensure!(
                    broken.is_empty(),
                    "problem {:?}: the stated optimum breaks {}",
                    spec.name,
                    broken.join(", ")
                );
                (known.total, allocation)
            }
            None => exact_optimum_under(&team, tasks.len(), &spec.ground_truth, &rules)
                .with_context(ctx)?,
        };
        let problem = Problem {
            name: spec.name.clone(),
            tasks,
            team,
            truth: spec.ground_truth.clone(),
            noise_sd: spec.noise_sd.clone(),
            constraints: spec.constraints.clone(),
            rules,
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
        if let GroundTruth::Emergency(_) = &self.truth {
            return allocation
                .rows()
                .iter()
                .enumerate()
                .map(|(m, row)| self.truth.row_reward(m, &self.team, row))
                .collect();
        }
        let y = allocation.aggregate(&self.team);
        (0..self.n_tasks())
            .map(|m| {
                let row: Vec<f64> = y.row(m).iter().copied().collect();
                self.truth.reward(m, &row)
            })
            .collect()
    }

    /// The per-task rewards one trial of `allocation` observes: the expected rewards
    /// (`emergency`: one episode, its seed drawn from `rng`) plus `Normal(0, noise_sd[m]^2)`
    /// per task with a positive `noise_sd` (drawn from `rng` in task order).
    pub fn observe(
        &self,
        allocation: &Allocation,
        rng: &mut ChaCha8Rng,
    ) -> anyhow::Result<Vec<f64>> {
        let base = match &self.truth {
            GroundTruth::Emergency(truth) => {
                let seed: u64 = rng.random();
                truth
                    .episode(allocation.rows(), seed)
                    .with_context(|| format!("problem {:?}: episode {seed}", self.name))?
            }
            _ => self.expected_rewards(allocation),
        };
        Ok(base
            .iter()
            .zip(&self.noise_sd)
            .map(|(&f, &sd)| match Normal::new(0.0, sd) {
                Ok(normal) if sd > 0.0 => f + normal.sample(rng),
                _ => f,
            })
            .collect())
    }

    pub fn expected_total(&self, allocation: &Allocation) -> f64 {
        self.expected_rewards(allocation).iter().sum()
    }

    /// A uniformly random allocation: each robot to one of the tasks or idle, all `M + 1`
    /// equally likely (species in order, one draw per robot).
    pub fn random_allocation(&self, rng: &mut ChaCha8Rng) -> Allocation {
        let mut rows = vec![vec![0u32; self.team.n_species()]; self.n_tasks()];
        for (s, species) in self.team.species().iter().enumerate() {
            for _ in 0..species.count {
                let slot = rng.random_range(0..=self.n_tasks());
                if slot < self.n_tasks() {
                    rows[slot][s] += 1;
                }
            }
        }
        Allocation::from_rows_unchecked(rows)
    }
}

/// The paper's problem file (`data/paper-problems.json`), built into the binary so that the
/// tools work from any directory.
pub const PAPER_PROBLEMS: &str = include_str!("../../data/paper-problems.json");

/// How errors name the built-in problem file.
const PAPER_PROBLEMS_ORIGIN: &str = "the built-in data/paper-problems.json";

/// The paper's problems (the built-in [`PAPER_PROBLEMS`]) that `names` selects, as
/// [`load_problems`].
pub fn paper_problems(names: Option<&[String]>) -> anyhow::Result<Vec<Problem>> {
    let file: ProblemFile = serde_json::from_str(PAPER_PROBLEMS)
        .with_context(|| format!("{PAPER_PROBLEMS_ORIGIN} is not a valid problem file"))?;
    select_problems(&file, names, PAPER_PROBLEMS_ORIGIN)
}

/// The problems of the file at `path`, or of the built-in paper file when there is none.
pub fn load_problems_or_paper(
    path: Option<&std::path::Path>,
    names: Option<&[String]>,
) -> anyhow::Result<Vec<Problem>> {
    match path {
        Some(path) => load_problems(path, names),
        None => paper_problems(names),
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
    select_problems(&file, names, &path.display().to_string())
}

/// The problems of `file` that `names` selects (as [`load_problems`]), validated; `origin`
/// names the file in errors.
pub fn select_problems(
    file: &ProblemFile,
    names: Option<&[String]>,
    origin: &str,
) -> anyhow::Result<Vec<Problem>> {
    ensure!(!file.problems.is_empty(), "{origin}: no problems");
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
                    .with_context(|| format!("{origin}: no problem named {n:?}"))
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
                .map(|row| truth.row_reward(m, team, row))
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

/// [`exact_optimum`] over the allocations `rules` allow (the same search when there are none).
pub fn exact_optimum_under(
    team: &Team,
    n_tasks: usize,
    truth: &GroundTruth,
    rules: &Constraints,
) -> anyhow::Result<(f64, Allocation)> {
    if rules.is_empty() {
        return exact_optimum(team, n_tasks, truth);
    }
    let (best, rows) = best_allowed(rules, team, &team.counts(), |m, row| {
        truth.row_reward(m, team, row)
    })?
    .context("no allocation satisfies the rules")?;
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

    /// A two-task, two-trait, one-species problem with the given ground truth.
    fn spec_with(truth: serde_json::Value) -> ProblemSpec {
        serde_json::from_value(serde_json::json!({
            "name": "t", "tasks": ["a", "b"], "traits": ["speed", "payload"],
            "species": [{"name": "s", "count": 3, "traits": [1.0, 2.0]}],
            "ground_truth": truth, "noise_sd": [0.1, 0.1]
        }))
        .unwrap()
    }

    fn threshold_json() -> serde_json::Value {
        serde_json::json!({
            "kind": "threshold", "scale": [10.0, 4.0],
            "need": [[2.0, 0.0], [1.0, 2.0]], "width": [[0.1, 0.0], [0.2, 0.2]],
            "penalty": [0.5, 0.0]
        })
    }

    fn multimodal_json() -> serde_json::Value {
        serde_json::json!({
            "kind": "multimodal", "height": [[5.0, 2.0], [1.0]],
            "center": [[[1.0, 2.0], [3.0, 6.0]], [[0.0, 0.0]]],
            "var": [[[0.5, 0.5], [4.0, 4.0]], [[1.0, 1.0]]]
        })
    }

    fn error_of(truth: serde_json::Value) -> String {
        format!("{:#}", Problem::from_spec(&spec_with(truth)).unwrap_err())
    }

    #[test]
    fn threshold_and_multimodal_rewards_follow_their_formulas() {
        let threshold: GroundTruth = serde_json::from_value(threshold_json()).unwrap();
        // Task 0 needs speed only: at the need the sigmoid is 1/2 and nothing is in excess.
        assert!((threshold.reward(0, &[2.0, 100.0]) - 5.0).abs() < 1e-12);
        // One unit of speed over the need: sigmoid(10) times exp(-0.5 * 1 / 2).
        let want = 10.0 / (1.0 + (-10f64).exp()) * (-0.25f64).exp();
        assert!((threshold.reward(0, &[3.0, 0.0]) - want).abs() < 1e-12);
        // Far below a need pays nearly nothing.
        assert!(threshold.reward(1, &[5.0, 0.0]) < 1e-3);
        assert_eq!(threshold.reward_scale(1), 4.0);
        let multimodal: GroundTruth = serde_json::from_value(multimodal_json()).unwrap();
        let tail = 2.0 * (-0.5f64 * (4.0 / 4.0 + 16.0 / 4.0)).exp();
        assert!((multimodal.reward(0, &[1.0, 2.0]) - (5.0 + tail)).abs() < 1e-12);
        assert_eq!(multimodal.reward_scale(0), 5.0);
        assert!((multimodal.reward(1, &[0.0, 0.0]) - 1.0).abs() < 1e-12);
        // Both load, and their optimum is computed.
        for truth in [threshold_json(), multimodal_json()] {
            let problem = Problem::from_spec(&spec_with(truth)).unwrap();
            assert!(problem.optimum > 0.0);
        }
    }

    #[test]
    fn bad_threshold_and_multimodal_fields_are_named() {
        use serde_json::json;
        type Case = (
            fn() -> serde_json::Value,
            &'static str,
            serde_json::Value,
            &'static str,
        );
        let cases: [Case; 10] = [
            (
                threshold_json,
                "scale",
                json!([1.0]),
                "ground_truth.scale: expected 2 entries",
            ),
            (
                threshold_json,
                "need",
                json!([[1.0, 0.0], [1.0]]),
                "ground_truth.need[1]: expected 2 entries",
            ),
            (
                threshold_json,
                "need",
                json!([[0.0, 0.0], [1.0, 1.0]]),
                "ground_truth.need[0]: the task needs no trait",
            ),
            (
                threshold_json,
                "width",
                json!([[0.1, 0.0], [0.0, 0.2]]),
                "ground_truth.width[1][0]: must be positive where need is positive",
            ),
            (
                threshold_json,
                "penalty",
                json!([0.5, -1.0]),
                "ground_truth.penalty[1]: must be finite and non-negative",
            ),
            (
                multimodal_json,
                "height",
                json!([[5.0, 0.0], [1.0]]),
                "ground_truth.height[0][1]: must be positive",
            ),
            (
                multimodal_json,
                "height",
                json!([[5.0, 2.0], []]),
                "ground_truth.height[1]: a task needs at least one bump",
            ),
            (
                multimodal_json,
                "height",
                json!([[5.0], [1.0]]),
                "ground_truth.center[0]: expected 1 rows (one per bump of height[0]), found 2",
            ),
            (
                multimodal_json,
                "var",
                json!([[[0.5, 0.5], [4.0]], [[1.0, 1.0]]]),
                "ground_truth.var[0][1]: expected 2 entries (one per trait), found 1",
            ),
            (
                multimodal_json,
                "var",
                json!([[[0.5, 0.5], [4.0, 4.0]], [[-1.0, 1.0]]]),
                "ground_truth.var[1][0][0]: must be positive, found -1",
            ),
        ];
        for (base, field, value, want) in cases {
            let mut truth = base();
            truth[field] = value;
            let err = error_of(truth);
            assert!(err.contains(want), "{field}: {err}");
            assert!(err.starts_with("problem \"t\""), "{err}");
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

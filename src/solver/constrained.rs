//! Searches over the allocations a mission's rules allow ([`Constraints`]): the best allowed
//! allocation of a separable reward, whether any allocation is allowed, which rules conflict
//! when none is, and sampling among the allowed allocations.
//!
//! Two representations, chosen by size ([`AllowedSearch`]):
//! - [`AllowedBox`], when the per-task species box is small enough to enumerate: per-task rules
//!   (robots, species bounds, trait requirements) decide which rows of the box a task may take;
//!   `deploy_all` asks the tasks' rows to sum to the counts. Both enter the max-plus convolution
//!   ([`super::best_allowed_allocation_cancellable`]): a row a task may not take is priced
//!   `-inf`, and `deploy_all` reads the convolution at the full team. Exact, and sampling is
//!   exactly uniform.
//! - [`RuleProgram`] beyond that: the rules as linear constraints of an integer program, solved
//!   by branch and bound over convex relaxations within a node limit, and a Markov chain for
//!   sampling (see [`super::rules`]).

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::best_allowed_allocation_cancellable;
use super::maxplus::{BestAllocation, box_rows, maxplus_cost};
use super::rules::{MAX_VARIABLES, RuleProgram};
use crate::cancel::Cancelled;
use crate::domain::{Constraints, Team};

/// Most (row, sub-row) pairs one search over the species box may visit.
pub const MAX_PAIRS: f64 = 5e8;

/// Relaxations one search for an allowed allocation of a large team may solve (when a mission
/// or a team change is checked, and once per proposal context).
pub const FEASIBILITY_NODES: u64 = 5_000;

/// Relaxations one projection under rules of a large team may solve.
pub const PROJECTION_NODES: u64 = 300;

/// Why a constrained search could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ConstrainedError {
    #[error(
        "the team is too large to search exactly under constraints ({pairs:.3e} steps; at most {MAX_PAIRS:.0e})"
    )]
    TooLarge { pairs: f64 },
    #[error(
        "the tasks and species are too many to search under constraints ({variables} task-species pairs; at most {MAX_VARIABLES})"
    )]
    TooManyVariables { variables: usize },
    #[error(
        "no allocation satisfying the constraints was found within {nodes} relaxations, and none was proven impossible; loosen the rules"
    )]
    Undecided { nodes: u64 },
    #[error(transparent)]
    Cancelled(#[from] Cancelled),
}

/// What building an [`AllowedSearch`] gave.
pub type AllowedResult = Result<AllowedSearch, ConstrainedError>;

/// The allocations some robots may take under a mission's rules, in the representation their
/// size affords (see the module documentation).
#[derive(Debug, Clone)]
pub enum AllowedSearch {
    /// The species box, enumerated.
    Box(AllowedBox),
    /// The integer program, with one allowed allocation (`None`: proven that none exists).
    Program {
        program: Box<RuleProgram>,
        start: Option<Vec<Vec<u32>>>,
    },
}

impl AllowedSearch {
    /// The search of the `counts` robots under `constraints`: the box when it is small enough,
    /// else the program, which then looks for one allowed allocation at once (refused when it
    /// neither finds one nor proves that none exists within [`FEASIBILITY_NODES`]).
    pub fn new(
        constraints: &Constraints,
        team: &Team,
        counts: &[u32],
    ) -> Result<Self, ConstrainedError> {
        match AllowedBox::new(constraints, team, counts) {
            Ok(b) => Ok(AllowedSearch::Box(b)),
            Err(ConstrainedError::TooLarge { .. }) => {
                let variables = constraints.n_tasks() * counts.len();
                if variables > MAX_VARIABLES {
                    return Err(ConstrainedError::TooManyVariables { variables });
                }
                let program = RuleProgram::new(constraints, team, counts);
                let found = program.any(FEASIBILITY_NODES)?;
                if found.rows.is_none() && !found.proven {
                    return Err(ConstrainedError::Undecided {
                        nodes: FEASIBILITY_NODES,
                    });
                }
                Ok(AllowedSearch::Program {
                    program: Box::new(program),
                    start: found.rows,
                })
            }
            Err(other) => Err(other),
        }
    }

    /// About how many bytes this search holds (the box's rows and flags; the program's bounds,
    /// rows, team and rules).
    pub fn approx_bytes(&self) -> usize {
        match self {
            AllowedSearch::Box(b) => {
                let per_row =
                    4 * b.counts.len() + b.allowed.len() + std::mem::size_of::<Vec<u32>>();
                b.rows.len() * per_row
            }
            AllowedSearch::Program { program, start } => {
                let start = start
                    .as_ref()
                    .map_or(0, |rows| rows.len() * 4 * program.counts().len());
                program.approx_bytes() + start
            }
        }
    }

    /// One allowed allocation, if any.
    pub fn any(&self) -> Result<Option<Vec<Vec<u32>>>, Cancelled> {
        match self {
            AllowedSearch::Box(b) => {
                let tables = vec![vec![0.0; b.rows().len()]; b.allowed.len()];
                Ok(b.best(tables)?.map(|(_, rows)| rows))
            }
            AllowedSearch::Program { start, .. } => Ok(start.clone()),
        }
    }

    /// An allowed allocation drawn at random: uniformly over the box, by the chain of
    /// [`RuleProgram::sample`] on the program; `None` when none is allowed.
    pub fn sample(&self, rng: &mut ChaCha8Rng) -> Result<Option<Vec<Vec<u32>>>, Cancelled> {
        match self {
            AllowedSearch::Box(b) => b.sample(rng),
            AllowedSearch::Program { program, start } => match start {
                Some(start) => Ok(Some(program.sample(start, program.chain_steps(), rng)?)),
                None => Ok(None),
            },
        }
    }
}

/// The species box of some robots with, per task, the rows its rules allow: what every search
/// under rules works on.
#[derive(Debug, Clone)]
pub struct AllowedBox {
    counts: Vec<u32>,
    rows: Vec<Vec<u32>>,
    allowed: Vec<Vec<bool>>,
    deploy_all: bool,
}

impl AllowedBox {
    /// The box of the `counts` robots under `constraints`; refused when a search over it would
    /// cost more than [`MAX_PAIRS`].
    pub fn new(
        constraints: &Constraints,
        team: &Team,
        counts: &[u32],
    ) -> Result<Self, ConstrainedError> {
        check_size(counts, constraints.n_tasks())?;
        let rows = box_rows(counts);
        let allowed = (0..constraints.n_tasks())
            .map(|m| {
                rows.iter()
                    .map(|r| constraints.allows_row(m, r, team))
                    .collect()
            })
            .collect();
        Ok(AllowedBox {
            counts: counts.to_vec(),
            rows,
            allowed,
            deploy_all: constraints.deploy_all(),
        })
    }

    /// Every row of the box (species 0 fastest), the order of the tables [`Self::best`] takes.
    pub fn rows(&self) -> &[Vec<u32>] {
        &self.rows
    }

    /// Whether task `m` may take row `index` of [`Self::rows`].
    pub fn allows(&self, m: usize, index: usize) -> bool {
        self.allowed[m][index]
    }

    /// The allowed allocation maximising `sum_m table[m][row]` and its total; `None` when no
    /// allocation is allowed. A `-inf` entry is a row its task may not take either.
    pub fn best(&self, mut tables: Vec<Vec<f64>>) -> Result<Option<BestAllocation>, Cancelled> {
        for (table, allowed) in tables.iter_mut().zip(&self.allowed) {
            for (value, &ok) in table.iter_mut().zip(allowed) {
                if !ok {
                    *value = f64::NEG_INFINITY;
                }
            }
        }
        best_allowed_allocation_cancellable(&self.counts, &tables, f64::INFINITY, self.deploy_all)
    }

    /// An allowed allocation drawn uniformly among all allowed ones; `None` when none is.
    /// Counts allowed completions per cell of the box (as `f64`: exact up to `2^53`
    /// allocations, proportional beyond), then draws task by task from the last.
    pub fn sample(&self, rng: &mut ChaCha8Rng) -> Result<Option<Vec<Vec<u32>>>, Cancelled> {
        let (rows, allowed, counts) = (&self.rows, &self.allowed, &self.counts);
        let n_tasks = allowed.len();
        let size = rows.len();
        let index = |v: &[u32]| {
            v.iter()
                .zip(counts)
                .rev()
                .fold(0usize, |acc, (&x, &n)| acc * (n as usize + 1) + x as usize)
        };
        // ways[k][u]: allowed rows of tasks 0..=k using exactly the robots u.
        let mut ways: Vec<Vec<f64>> = Vec::with_capacity(n_tasks);
        ways.push(allowed[0].iter().map(|&a| f64::from(u8::from(a))).collect());
        for m in 1..n_tasks {
            let prev = &ways[m - 1];
            let mut next = vec![0.0; size];
            for (u, ru) in rows.iter().enumerate() {
                crate::cancel::check()?;
                next[u] = sub_rows(ru)
                    .filter(|r| allowed[m][index(r)])
                    .map(|r| {
                        let rest: Vec<u32> = ru.iter().zip(&r).map(|(a, b)| a - b).collect();
                        prev[index(&rest)]
                    })
                    .sum();
            }
            ways.push(next);
        }
        let last = &ways[n_tasks - 1];
        // The robots used in all: every robot with deploy_all, else any cell, by its count.
        let mut u = if self.deploy_all {
            size - 1
        } else {
            match pick(rng, last.iter().copied()) {
                Some(u) => u,
                None => return Ok(None),
            }
        };
        if last[u] <= 0.0 {
            return Ok(None);
        }
        let mut out = vec![Vec::new(); n_tasks];
        for m in (1..n_tasks).rev() {
            let ru = &rows[u];
            let options: Vec<(Vec<u32>, f64)> = sub_rows(ru)
                .filter(|r| allowed[m][index(r)])
                .map(|r| {
                    let rest: Vec<u32> = ru.iter().zip(&r).map(|(a, b)| a - b).collect();
                    let w = ways[m - 1][index(&rest)];
                    (r, w)
                })
                .collect();
            let Some(chosen) = pick(rng, options.iter().map(|(_, w)| *w)) else {
                return Ok(None);
            };
            let r = options[chosen].0.clone();
            u = index(&ru.iter().zip(&r).map(|(a, b)| a - b).collect::<Vec<u32>>());
            out[m] = r;
        }
        out[0] = rows[u].clone();
        Ok(Some(out))
    }
}

fn check_size(counts: &[u32], n_tasks: usize) -> Result<(), ConstrainedError> {
    let pairs = maxplus_cost(counts) * n_tasks as f64;
    if pairs > MAX_PAIRS {
        return Err(ConstrainedError::TooLarge { pairs });
    }
    Ok(())
}

/// The allowed allocation of the `counts` robots maximising `sum_m reward(m, row)`, and its
/// total; `None` when no allocation is allowed.
pub fn best_allowed(
    constraints: &Constraints,
    team: &Team,
    counts: &[u32],
    mut reward: impl FnMut(usize, &[u32]) -> f64,
) -> Result<Option<BestAllocation>, ConstrainedError> {
    let b = AllowedBox::new(constraints, team, counts)?;
    let tables = (0..constraints.n_tasks())
        .map(|m| b.rows().iter().map(|r| reward(m, r)).collect())
        .collect();
    Ok(b.best(tables)?)
}

/// One allowed allocation of the `counts` robots, if any (see [`AllowedSearch::new`] for when
/// a large team is refused instead).
pub fn any_allowed(
    constraints: &Constraints,
    team: &Team,
    counts: &[u32],
) -> Result<Option<Vec<Vec<u32>>>, ConstrainedError> {
    if constraints.is_empty() {
        return Ok(Some(vec![vec![0; counts.len()]; constraints.n_tasks()]));
    }
    Ok(AllowedSearch::new(constraints, team, counts)?.any()?)
}

/// The paths of a smallest-by-deletion set of rules that no allocation of the `counts` robots
/// satisfies together (each of them needed for the conflict: without any one, the others admit
/// an allocation); empty when some allocation is allowed. On a large team a rule whose removal
/// the search cannot decide within its node limit is kept: the set named still admits no
/// allocation, though it may then not be the smallest.
pub fn conflicts(
    constraints: &Constraints,
    team: &Team,
    counts: &[u32],
) -> Result<Vec<String>, ConstrainedError> {
    if any_allowed(constraints, team, counts)?.is_some() {
        return Ok(Vec::new());
    }
    // Deletion filter: drop each rule in turn; keep it only if the rest become satisfiable.
    let mut kept: Vec<usize> = (0..constraints.rules().len()).collect();
    let mut i = 0;
    while i < kept.len() {
        let mut trial = kept.clone();
        trial.remove(i);
        match any_allowed(&constraints.only(&trial), team, counts) {
            Ok(None) => kept = trial,
            Ok(Some(_)) | Err(ConstrainedError::Undecided { .. }) => i += 1,
            Err(other) => return Err(other),
        }
    }
    Ok(kept
        .into_iter()
        .map(|i| constraints.rules()[i].1.clone())
        .collect())
}

/// An allowed allocation of the `counts` robots drawn at random (see
/// [`AllowedSearch::sample`]); `None` when none is allowed.
pub fn sample_allowed(
    constraints: &Constraints,
    team: &Team,
    counts: &[u32],
    rng: &mut ChaCha8Rng,
) -> Result<Option<Vec<Vec<u32>>>, ConstrainedError> {
    Ok(AllowedSearch::new(constraints, team, counts)?.sample(rng)?)
}

/// Every row `r <= top` (species 0 fastest).
fn sub_rows(top: &[u32]) -> impl Iterator<Item = Vec<u32>> + '_ {
    let mut next = Some(vec![0u32; top.len()]);
    std::iter::from_fn(move || {
        let current = next.take()?;
        let mut r = current.clone();
        let mut s = 0;
        while s < r.len() {
            if r[s] < top[s] {
                r[s] += 1;
                next = Some(r);
                break;
            }
            r[s] = 0;
            s += 1;
        }
        Some(current)
    })
}

/// An index drawn with probability proportional to its weight; `None` when every weight is 0.
fn pick(rng: &mut ChaCha8Rng, weights: impl Iterator<Item = f64> + Clone) -> Option<usize> {
    let total: f64 = weights.clone().sum();
    if total <= 0.0 || !total.is_finite() {
        return None;
    }
    let mut target = rng.random_range(0.0..total);
    let mut last_positive = None;
    for (i, w) in weights.enumerate() {
        if w > 0.0 {
            last_positive = Some(i);
            if target < w {
                return Some(i);
            }
            target -= w;
        }
    }
    last_positive
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::domain::{ConstraintsSpec, Name, SpeciesSpec};
    use proptest::prelude::*;
    use rand::SeedableRng;
    use std::collections::HashMap;

    /// Every allocation of `counts` robots to `n_tasks` tasks (idle allowed).
    pub(crate) fn all_allocations(counts: &[u32], n_tasks: usize) -> Vec<Vec<Vec<u32>>> {
        let rows = box_rows(counts);
        let mut out: Vec<Vec<Vec<u32>>> = vec![vec![]];
        for _ in 0..n_tasks {
            let mut next = Vec::new();
            for partial in &out {
                for r in &rows {
                    let fits = (0..counts.len()).all(|s| {
                        partial.iter().map(|p: &Vec<u32>| p[s]).sum::<u32>() + r[s] <= counts[s]
                    });
                    if fits {
                        let mut p = partial.clone();
                        p.push(r.clone());
                        next.push(p);
                    }
                }
            }
            out = next;
        }
        out
    }

    /// A small random team, its tasks and a random rule set (often one no allocation meets).
    pub(crate) fn instance() -> impl Strategy<Value = (Team, Vec<Name>, ConstraintsSpec, u64)> {
        (1usize..=3, 1usize..=3, 1usize..=2, any::<u64>()).prop_map(
            |(n_tasks, n_species, n_traits, seed)| {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let species: Vec<SpeciesSpec> = (0..n_species)
                    .map(|s| SpeciesSpec {
                        name: format!("s{s}"),
                        count: rng.random_range(0..=3),
                        traits: (0..n_traits)
                            .map(|_| f64::from(rng.random_range(0..=4u32)))
                            .collect(),
                    })
                    .collect();
                let mut species = species;
                // A valid team: at least one robot, and one with a trait.
                species[0].count = species[0].count.max(1);
                species[0].traits[0] = species[0].traits[0].max(1.0);
                let traits: Vec<String> = (0..n_traits).map(|u| format!("t{u}")).collect();
                let team = Team::new(&traits, &species).unwrap();
                let tasks: Vec<Name> = (0..n_tasks)
                    .map(|m| Name::parse(&format!("m{m}"), "t").unwrap())
                    .collect();
                let mut spec = ConstraintsSpec {
                    deploy_all: rng.random_bool(0.25),
                    ..ConstraintsSpec::default()
                };
                for m in 0..n_tasks {
                    if !rng.random_bool(0.7) {
                        continue;
                    }
                    let mut t = crate::domain::TaskRulesSpec::default();
                    if rng.random_bool(0.4) {
                        t.min_robots = Some(rng.random_range(0..=3));
                    }
                    if rng.random_bool(0.4) {
                        t.max_robots = Some(rng.random_range(t.min_robots.unwrap_or(0)..=5));
                    }
                    for s in 0..n_species {
                        if rng.random_bool(0.3) {
                            let min = rng.random_bool(0.5).then(|| rng.random_range(0..=2));
                            let max = rng
                                .random_bool(0.5)
                                .then(|| rng.random_range(min.unwrap_or(0)..=3));
                            t.species.insert(
                                format!("s{s}"),
                                crate::domain::SpeciesBoundsSpec { min, max },
                            );
                        }
                    }
                    for u in 0..n_traits {
                        if rng.random_bool(0.3) {
                            t.min_traits
                                .insert(format!("t{u}"), f64::from(rng.random_range(0..=8u32)));
                        }
                    }
                    spec.tasks.insert(format!("m{m}"), t);
                }
                (team, tasks, spec, seed)
            },
        )
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(300))]

        #[test]
        fn searches_agree_with_brute_force((team, tasks, spec, seed) in instance()) {
            let c = Constraints::resolve(&spec, &tasks, &team).unwrap();
            let counts = team.counts();
            let allowed: Vec<Vec<Vec<u32>>> = all_allocations(&counts, tasks.len())
                .into_iter()
                .filter(|a| c.allows(a, &team, &counts))
                .collect();
            // A reward that tells rows apart.
            let reward = |m: usize, r: &[u32]| -> f64 {
                r.iter().enumerate().map(|(s, &x)| ((m + 1) as f64 * (s as f64 + 0.5) * f64::from(x)).sin()).sum()
            };
            let best = best_allowed(&c, &team, &counts, reward).unwrap();
            let brute = allowed
                .iter()
                .map(|a| a.iter().enumerate().map(|(m, r)| reward(m, r)).sum::<f64>())
                .fold(f64::NEG_INFINITY, f64::max);
            match best {
                None => prop_assert!(allowed.is_empty()),
                Some((total, rows)) => {
                    prop_assert!((total - brute).abs() < 1e-9, "{total} vs brute force {brute}");
                    prop_assert!(c.allows(&rows, &team, &counts), "the optimum breaks {:?}", c.violations(&rows, &team, &counts));
                }
            }
            let conflict = conflicts(&c, &team, &counts).unwrap();
            prop_assert_eq!(conflict.is_empty(), !allowed.is_empty());
            if !conflict.is_empty() {
                // The named rules alone admit nothing, and each is needed.
                let idx: Vec<usize> = c.rules().iter().enumerate().filter(|(_, (_, p))| conflict.contains(p)).map(|(i, _)| i).collect();
                let only = c.only(&idx);
                prop_assert!(any_allowed(&only, &team, &counts).unwrap().is_none());
                for k in 0..idx.len() {
                    let others: Vec<usize> = idx.iter().copied().filter(|&i| i != idx[k]).collect();
                    prop_assert!(any_allowed(&c.only(&others), &team, &counts).unwrap().is_some());
                }
            }
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            for _ in 0..5 {
                match sample_allowed(&c, &team, &counts, &mut rng).unwrap() {
                    None => prop_assert!(allowed.is_empty()),
                    Some(rows) => prop_assert!(c.allows(&rows, &team, &counts)),
                }
            }
        }
    }

    /// A team of `n_species` species of `count` robots with `n_traits` traits (named `s0..`,
    /// `t0..`), for searches beyond the enumerations.
    pub(crate) fn large_team(n_species: usize, count: u32, n_traits: usize) -> Team {
        let species: Vec<SpeciesSpec> = (0..n_species)
            .map(|s| SpeciesSpec {
                name: format!("s{s}"),
                count,
                traits: (0..n_traits)
                    .map(|u| f64::from(((s * 7 + u * 3) % 5) as u32 + 1))
                    .collect(),
            })
            .collect();
        let traits: Vec<String> = (0..n_traits).map(|u| format!("t{u}")).collect();
        Team::new(&traits, &species).unwrap()
    }

    /// Rules for [`large_team`]`(8, 15, 4)` (or any team with species `s1`, `s4` and trait `t2`)
    /// on tasks `m0..m{n_tasks - 1}`: `m0` takes 10-20 robots and never `s1`, `m3` needs 60 of
    /// `t2` and 3 of `s4`, the last task at most 5 robots, and every robot is deployed.
    pub(crate) fn large_rules(n_tasks: usize) -> serde_json::Value {
        let last = format!("m{}", n_tasks - 1);
        serde_json::json!({
            "tasks": {
                "m0": {"min_robots": 10, "max_robots": 20, "species": {"s1": {"max": 0}}},
                "m3": {"min_traits": {"t2": 60}, "species": {"s4": {"min": 3}}},
                last: {"max_robots": 5}
            },
            "deploy_all": true
        })
    }

    /// `spec` resolved against `team` and tasks `m0..m{n_tasks - 1}`.
    pub(crate) fn resolved(team: &Team, n_tasks: usize, spec: serde_json::Value) -> Constraints {
        let tasks: Vec<Name> = (0..n_tasks)
            .map(|m| Name::parse(&format!("m{m}"), "t").unwrap())
            .collect();
        let spec: ConstraintsSpec = serde_json::from_value(spec).unwrap();
        Constraints::resolve(&spec, &tasks, team).unwrap()
    }

    /// Two species of two robots, two tasks and rules that leave several allocations allowed:
    /// the team, its rules and the allowed allocations.
    pub(crate) fn small_case() -> (Team, Constraints, Vec<Vec<Vec<u32>>>) {
        let team = Team::new(
            &["t"],
            &[
                SpeciesSpec {
                    name: "a".into(),
                    count: 2,
                    traits: vec![1.0],
                },
                SpeciesSpec {
                    name: "b".into(),
                    count: 2,
                    traits: vec![3.0],
                },
            ],
        )
        .unwrap();
        let tasks: Vec<Name> = ["x", "y"]
            .iter()
            .map(|n| Name::parse(n, "t").unwrap())
            .collect();
        let spec: ConstraintsSpec = serde_json::from_value(serde_json::json!({
            "tasks": {"x": {"min_traits": {"t": 3}}, "y": {"max_robots": 2}}}))
        .unwrap();
        let c = Constraints::resolve(&spec, &tasks, &team).unwrap();
        let counts = team.counts();
        let allowed = all_allocations(&counts, 2)
            .into_iter()
            .filter(|a| c.allows(a, &team, &counts))
            .collect();
        (team, c, allowed)
    }

    /// Draws `200 x |allowed|` allocations and checks that every allowed one comes up, as
    /// often as uniform draws would (chi-square with `|allowed| - 1` degrees of freedom; three
    /// times its mean is far beyond any quantile used).
    pub(crate) fn assert_uniform(
        allowed: &[Vec<Vec<u32>>],
        mut draw: impl FnMut() -> Vec<Vec<u32>>,
    ) {
        let mut seen: HashMap<Vec<Vec<u32>>, usize> = HashMap::new();
        let draws = 200 * allowed.len();
        for _ in 0..draws {
            let rows = draw();
            assert!(allowed.contains(&rows), "{rows:?} is not allowed");
            *seen.entry(rows).or_default() += 1;
        }
        assert_eq!(
            seen.len(),
            allowed.len(),
            "every allowed allocation is drawn"
        );
        let expected = draws as f64 / allowed.len() as f64;
        let chi2: f64 = seen
            .values()
            .map(|&n| (n as f64 - expected).powi(2) / expected)
            .sum();
        assert!(
            chi2 < 3.0 * allowed.len() as f64,
            "chi2 {chi2} over {} cells",
            allowed.len()
        );
    }

    #[test]
    fn samples_are_uniform_among_the_allowed() {
        let (team, c, allowed) = small_case();
        let counts = team.counts();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        assert_uniform(&allowed, || {
            sample_allowed(&c, &team, &counts, &mut rng)
                .unwrap()
                .unwrap()
        });
    }

    #[test]
    fn a_conflict_names_the_rules_in_it() {
        let team = Team::new(
            &["payload"],
            &[SpeciesSpec {
                name: "rover".into(),
                count: 3,
                traits: vec![100.0],
            }],
        )
        .unwrap();
        let tasks: Vec<Name> = ["a", "b"]
            .iter()
            .map(|n| Name::parse(n, "t").unwrap())
            .collect();
        let spec: ConstraintsSpec = serde_json::from_value(serde_json::json!({
            "tasks": {"a": {"min_robots": 2, "max_robots": 3}, "b": {"min_traits": {"payload": 200}}}})).unwrap();
        let c = Constraints::resolve(&spec, &tasks, &team).unwrap();
        assert_eq!(
            conflicts(&c, &team, &team.counts()).unwrap(),
            [
                "constraints.tasks.a.min_robots",
                "constraints.tasks.b.min_traits.payload"
            ]
        );
    }
}

//! The rules a planner knows before any trial: per task a minimum and maximum number of robots,
//! per task and species a minimum and maximum (maximum 0: that species never works on that
//! task), per task minimum trait aggregates, and per mission `deploy_all` (no robot idle).
//!
//! [`ConstraintsSpec`] is what a caller writes, by name (tasks, species and traits); it is what
//! is stored, so that a team change resolves it again against the new species.
//! [`Constraints`] is a spec resolved against a mission's tasks and one team: a list of
//! [`Rule`]s by index, each with the path that names it in errors and trial views
//! (`constraints.tasks.debris.species.drone.max`). Whether any allocation satisfies a set of
//! rules is a search, which lives in the solver; this module
//! only validates and checks.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use super::{DomainError, Name, Team, limits};

/// Bounds of one species on one task, as written.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeciesBoundsSpec {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max: Option<u32>,
}

/// The rules of one task, as written.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TaskRulesSpec {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub min_robots: Option<u32>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_robots: Option<u32>,
    /// By species name.
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub species: BTreeMap<String, SpeciesBoundsSpec>,
    /// Minimum raw trait aggregates, by trait name (hard requirements).
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub min_traits: BTreeMap<String, f64>,
}

/// A mission's constraints as written: rules by task name, and `deploy_all`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConstraintsSpec {
    #[serde(default, skip_serializing_if = "BTreeMap::is_empty")]
    pub tasks: BTreeMap<String, TaskRulesSpec>,
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub deploy_all: bool,
}

impl ConstraintsSpec {
    /// No rule at all.
    pub fn is_empty(&self) -> bool {
        !self.deploy_all && self.tasks.values().all(|t| *t == TaskRulesSpec::default())
    }
}

/// One rule, by index.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Rule {
    MinRobots {
        task: usize,
        value: u64,
    },
    MaxRobots {
        task: usize,
        value: u64,
    },
    SpeciesMin {
        task: usize,
        species: usize,
        value: u32,
    },
    SpeciesMax {
        task: usize,
        species: usize,
        value: u32,
    },
    /// Raw aggregate of trait `trait_index` at least `value`.
    MinTrait {
        task: usize,
        trait_index: usize,
        value: f64,
    },
    DeployAll,
}

/// Relative slack of a trait requirement: an aggregate within `1e-9` of the requirement (in
/// relative terms) meets it, so that sums such as `3 x 0.1` meet `0.3`.
pub const TRAIT_SLACK: f64 = 1e-9;

impl Rule {
    /// The task the rule is about (`None`: the mission's `deploy_all`).
    pub fn task(&self) -> Option<usize> {
        match *self {
            Rule::MinRobots { task, .. }
            | Rule::MaxRobots { task, .. }
            | Rule::SpeciesMin { task, .. }
            | Rule::SpeciesMax { task, .. }
            | Rule::MinTrait { task, .. } => Some(task),
            Rule::DeployAll => None,
        }
    }

    /// Whether task row `row` (robots per species) with raw aggregate `aggregate` satisfies a
    /// per-task rule (`deploy_all` is about whole allocations: always true here).
    pub fn allows_row(&self, row: &[u32], aggregate: &[f64]) -> bool {
        match *self {
            Rule::MinRobots { value, .. } => row_robots(row) >= value,
            Rule::MaxRobots { value, .. } => row_robots(row) <= value,
            Rule::SpeciesMin { species, value, .. } => row[species] >= value,
            Rule::SpeciesMax { species, value, .. } => row[species] <= value,
            Rule::MinTrait {
                trait_index, value, ..
            } => aggregate[trait_index] >= value - TRAIT_SLACK * value.abs(),
            Rule::DeployAll => true,
        }
    }
}

/// Whether one of `rules` reads a row's trait aggregate (a trait requirement): the others
/// decide from the robot counts alone, so the aggregate need not be computed for them.
fn needs_aggregates<'r>(mut rules: impl Iterator<Item = &'r Rule>) -> bool {
    rules.any(|r| matches!(r, Rule::MinTrait { .. }))
}

fn row_robots(row: &[u32]) -> u64 {
    row.iter().map(|&n| u64::from(n)).sum()
}

/// A spec resolved against a mission's tasks and a team: its rules, each with its path.
#[derive(Debug, Clone, PartialEq)]
pub struct Constraints {
    n_tasks: usize,
    rules: Vec<(Rule, String)>,
}

/// No rules, for no task (a placeholder until a mission resolves its own).
impl Default for Constraints {
    fn default() -> Self {
        Constraints::none(0)
    }
}

impl Constraints {
    /// No rules, for `n_tasks` tasks.
    pub const fn none(n_tasks: usize) -> Self {
        Constraints {
            n_tasks,
            rules: Vec::new(),
        }
    }

    /// Resolves `spec` against the mission's `tasks` and `team`: every name must exist, every
    /// bound be at most [`limits::MAX_COUNT`] (robots of a task: that times the species), every
    /// requirement finite and non-negative, and no minimum above its maximum. Errors name the
    /// field (`constraints.tasks.debris.species.drone`). Whether the rules together admit an
    /// allocation is not checked here.
    pub fn resolve(
        spec: &ConstraintsSpec,
        tasks: &[Name],
        team: &Team,
    ) -> Result<Self, DomainError> {
        let mut rules = Vec::new();
        for (name, task_spec) in &spec.tasks {
            let field = format!("constraints.tasks.{name}");
            let task = tasks
                .iter()
                .position(|t| t.as_str() == name)
                .ok_or_else(|| DomainError::InvalidValue {
                    field: field.clone(),
                    reason: format!("no task is named {name:?}"),
                })?;
            let max_robots = limits::MAX_COUNT as u64 * team.n_species() as u64;
            for (value, what) in [
                (task_spec.min_robots, "min_robots"),
                (task_spec.max_robots, "max_robots"),
            ] {
                if let Some(v) = value
                    && u64::from(v) > max_robots
                {
                    return Err(DomainError::InvalidValue {
                        field: format!("{field}.{what}"),
                        reason: format!("{v} robots; at most {max_robots} for this team's species"),
                    });
                }
            }
            if let (Some(lo), Some(hi)) = (task_spec.min_robots, task_spec.max_robots)
                && lo > hi
            {
                return Err(DomainError::InvalidValue {
                    field: format!("{field}.min_robots"),
                    reason: format!("{lo} is above max_robots {hi}"),
                });
            }
            if let Some(v) = task_spec.min_robots.filter(|&v| v > 0) {
                rules.push((
                    Rule::MinRobots {
                        task,
                        value: u64::from(v),
                    },
                    format!("{field}.min_robots"),
                ));
            }
            if let Some(v) = task_spec.max_robots {
                rules.push((
                    Rule::MaxRobots {
                        task,
                        value: u64::from(v),
                    },
                    format!("{field}.max_robots"),
                ));
            }
            for (species_name, bounds) in &task_spec.species {
                let sfield = format!("{field}.species.{species_name}");
                let species =
                    team.species_index(species_name)
                        .ok_or_else(|| DomainError::InvalidValue {
                            field: sfield.clone(),
                            reason: format!("the team has no species named {species_name:?}"),
                        })?;
                for (value, what) in [(bounds.min, "min"), (bounds.max, "max")] {
                    if let Some(v) = value {
                        limits::check_count(v, &format!("{sfield}.{what}"))?;
                    }
                }
                if let (Some(lo), Some(hi)) = (bounds.min, bounds.max)
                    && lo > hi
                {
                    return Err(DomainError::InvalidValue {
                        field: format!("{sfield}.min"),
                        reason: format!("{lo} is above max {hi}"),
                    });
                }
                if let Some(v) = bounds.min.filter(|&v| v > 0) {
                    rules.push((
                        Rule::SpeciesMin {
                            task,
                            species,
                            value: v,
                        },
                        format!("{sfield}.min"),
                    ));
                }
                if let Some(v) = bounds.max {
                    rules.push((
                        Rule::SpeciesMax {
                            task,
                            species,
                            value: v,
                        },
                        format!("{sfield}.max"),
                    ));
                }
            }
            for (trait_name, &value) in &task_spec.min_traits {
                let tfield = format!("{field}.min_traits.{trait_name}");
                let trait_index = team
                    .traits()
                    .iter()
                    .position(|t| t.as_str() == trait_name)
                    .ok_or_else(|| DomainError::InvalidValue {
                        field: tfield.clone(),
                        reason: format!("the team has no trait named {trait_name:?}"),
                    })?;
                let largest =
                    limits::MAX_TRAIT * f64::from(limits::MAX_COUNT) * limits::MAX_SPECIES as f64;
                if !(value.is_finite() && (0.0..=largest).contains(&value)) {
                    return Err(DomainError::InvalidValue {
                        field: tfield,
                        reason: format!(
                            "{value} is not a requirement (finite, between 0 and {largest:e})"
                        ),
                    });
                }
                if value > 0.0 {
                    rules.push((
                        Rule::MinTrait {
                            task,
                            trait_index,
                            value,
                        },
                        tfield,
                    ));
                }
            }
        }
        if spec.deploy_all {
            rules.push((Rule::DeployAll, "constraints.deploy_all".into()));
        }
        Ok(Constraints {
            n_tasks: tasks.len(),
            rules,
        })
    }

    pub fn n_tasks(&self) -> usize {
        self.n_tasks
    }

    /// No rules.
    pub fn is_empty(&self) -> bool {
        self.rules.is_empty()
    }

    /// Every robot must be deployed.
    pub fn deploy_all(&self) -> bool {
        self.rules.iter().any(|(r, _)| matches!(r, Rule::DeployAll))
    }

    /// The rules with their paths.
    pub fn rules(&self) -> &[(Rule, String)] {
        &self.rules
    }

    /// Only the rules at `indices`.
    pub fn only(&self, indices: &[usize]) -> Self {
        Constraints {
            n_tasks: self.n_tasks,
            rules: indices.iter().map(|&i| self.rules[i].clone()).collect(),
        }
    }

    /// The rules about task `m`.
    pub fn task_rules(&self, m: usize) -> impl Iterator<Item = &Rule> {
        self.rules
            .iter()
            .map(|(r, _)| r)
            .filter(move |r| r.task() == Some(m))
    }

    /// Whether task `m` may be given `row` (robots per species) of `team`.
    pub fn allows_row(&self, m: usize, row: &[u32], team: &Team) -> bool {
        let aggregate = if needs_aggregates(self.task_rules(m)) {
            team.aggregate_row(row)
        } else {
            Vec::new()
        };
        self.task_rules(m).all(|r| r.allows_row(row, &aggregate))
    }

    /// The rules allocation `rows` of `team` breaks (`counts`: the robots that `deploy_all`
    /// asks to be all deployed), in rule order, found as they are asked for.
    fn broken<'a>(
        &'a self,
        rows: &'a [Vec<u32>],
        team: &Team,
        counts: &'a [u32],
    ) -> impl Iterator<Item = &'a (Rule, String)> + 'a {
        // Aggregates only when a trait requirement needs them (no allocation otherwise: this
        // runs once per candidate of CMTAB's final phase).
        let aggregates: Option<Vec<Vec<f64>>> = needs_aggregates(self.rules.iter().map(|(r, _)| r))
            .then(|| rows.iter().map(|r| team.aggregate_row(r)).collect());
        self.rules
            .iter()
            .filter(move |(rule, _)| match rule.task() {
                Some(m) => rows.get(m).is_some_and(|row| {
                    let aggregate = aggregates.as_ref().map_or(&[][..], |a| &a[m]);
                    !rule.allows_row(row, aggregate)
                }),
                None => counts.iter().enumerate().any(|(s, &n)| {
                    rows.iter().map(|r| u64::from(r[s])).sum::<u64>() != u64::from(n)
                }),
            })
    }

    /// The paths of the rules allocation `rows` of `team` breaks (`counts`: the robots that
    /// `deploy_all` asks to be all deployed), in rule order.
    pub fn violations(&self, rows: &[Vec<u32>], team: &Team, counts: &[u32]) -> Vec<String> {
        self.broken(rows, team, counts)
            .map(|(_, path)| path.clone())
            .collect()
    }

    /// Whether allocation `rows` of `team` satisfies every rule (`counts` as in
    /// [`Constraints::violations`]); stops at the first rule broken.
    pub fn allows(&self, rows: &[Vec<u32>], team: &Team, counts: &[u32]) -> bool {
        self.broken(rows, team, counts).next().is_none()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::SpeciesSpec;

    fn team() -> Team {
        Team::new(
            &["speed", "payload"],
            &[
                SpeciesSpec {
                    name: "drone".into(),
                    count: 3,
                    traits: vec![2.0, 0.0],
                },
                SpeciesSpec {
                    name: "rover".into(),
                    count: 2,
                    traits: vec![1.0, 300.0],
                },
            ],
        )
        .unwrap()
    }

    fn tasks() -> Vec<Name> {
        vec![
            Name::parse("search", "t").unwrap(),
            Name::parse("debris", "t").unwrap(),
        ]
    }

    fn spec(json: serde_json::Value) -> ConstraintsSpec {
        serde_json::from_value(json).unwrap()
    }

    #[test]
    fn the_issue_example_resolves_and_checks_rows() {
        let s = spec(
            serde_json::json!({"tasks": {"debris": {"min_robots": 2, "max_robots": 6,
            "species": {"drone": {"max": 0}, "rover": {"min": 1}}, "min_traits": {"payload": 500}}},
            "deploy_all": false}),
        );
        let c = Constraints::resolve(&s, &tasks(), &team()).unwrap();
        let paths: Vec<&str> = c.rules().iter().map(|(_, p)| p.as_str()).collect();
        assert_eq!(
            paths,
            [
                "constraints.tasks.debris.min_robots",
                "constraints.tasks.debris.max_robots",
                "constraints.tasks.debris.species.drone.max",
                "constraints.tasks.debris.species.rover.min",
                "constraints.tasks.debris.min_traits.payload",
            ]
        );
        let t = team();
        assert!(c.allows_row(1, &[0, 2], &t));
        assert!(!c.allows_row(1, &[1, 2], &t), "a drone on debris");
        assert!(!c.allows_row(1, &[0, 1], &t), "one robot, payload 300");
        assert!(c.allows_row(0, &[3, 0], &t), "search has no rules");
        assert_eq!(
            c.violations(&[vec![1, 0], vec![2, 1]], &t, &[3, 2]),
            [
                "constraints.tasks.debris.species.drone.max",
                "constraints.tasks.debris.min_traits.payload"
            ]
        );
    }

    #[test]
    fn deploy_all_asks_every_robot_out() {
        let c = Constraints::resolve(
            &spec(serde_json::json!({"deploy_all": true})),
            &tasks(),
            &team(),
        )
        .unwrap();
        let t = team();
        assert!(c.allows(&[vec![3, 0], vec![0, 2]], &t, &[3, 2]));
        assert_eq!(
            c.violations(&[vec![2, 0], vec![0, 2]], &t, &[3, 2]),
            ["constraints.deploy_all"]
        );
    }

    #[test]
    fn bad_specs_name_their_field() {
        let cases = [
            (
                serde_json::json!({"tasks": {"nope": {}}}),
                "constraints.tasks.nope",
            ),
            (
                serde_json::json!({"tasks": {"search": {"species": {"cat": {"max": 1}}}}}),
                "constraints.tasks.search.species.cat",
            ),
            (
                serde_json::json!({"tasks": {"search": {"min_traits": {"water": 1.0}}}}),
                "constraints.tasks.search.min_traits.water",
            ),
            (
                serde_json::json!({"tasks": {"search": {"min_traits": {"speed": -1.0}}}}),
                "constraints.tasks.search.min_traits.speed",
            ),
            (
                serde_json::json!({"tasks": {"search": {"min_robots": 3, "max_robots": 2}}}),
                "constraints.tasks.search.min_robots",
            ),
            (
                serde_json::json!({"tasks": {"search": {"species": {"drone": {"min": 2, "max": 1}}}}}),
                "constraints.tasks.search.species.drone.min",
            ),
            (
                serde_json::json!({"tasks": {"search": {"species": {"drone": {"max": 2_000_000}}}}}),
                "constraints.tasks.search.species.drone.max",
            ),
        ];
        for (json, field) in cases {
            let err = Constraints::resolve(&spec(json.clone()), &tasks(), &team()).unwrap_err();
            assert_eq!(err.field(), field, "{json}");
        }
        assert!(
            serde_json::from_value::<ConstraintsSpec>(serde_json::json!({"task": {}})).is_err()
        );
        assert!(
            serde_json::from_value::<ConstraintsSpec>(
                serde_json::json!({"tasks": {"search": {"min_robot": 1}}})
            )
            .is_err()
        );
    }

    #[test]
    fn trait_requirements_allow_rounding() {
        let s = spec(
            serde_json::json!({"tasks": {"search": {"min_traits": {"speed": 0.30000000000000004}}}}),
        );
        let t = Team::new(
            &["speed"],
            &[SpeciesSpec {
                name: "a".into(),
                count: 3,
                traits: vec![0.1],
            }],
        )
        .unwrap();
        let c = Constraints::resolve(&s, &tasks(), &t).unwrap();
        assert!(c.allows_row(0, &[3], &t));
        assert!(!c.allows_row(0, &[2], &t));
    }
}

//! Demonstrations: past trials of possibly other teams (other counts, other trait values, other
//! species), each with the allocation it ran and the reward of every task.
//!
//! A demonstration enters learning only through its task-trait aggregates `Y = X Q` of *its own*
//! team, matched to the mission by trait name (a mission trait the demonstration's team lacks
//! counts as zero; traits the mission does not know are ignored) — maps are over traits, not
//! robots, which is what lets demonstrations transfer to new teams.

use serde::{Deserialize, Serialize};

use super::{Allocation, DomainError, Name, SpeciesSpec, Team};

/// A demonstration as a caller gives it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemonstrationSpec {
    /// Trait names of the demonstration's team, in the order of its species' `traits`.
    pub traits: Vec<String>,
    pub species: Vec<SpeciesSpec>,
    /// Rows = tasks (the mission's, in order), columns = the demonstration's species.
    pub allocation: Vec<Vec<u32>>,
    /// The observed reward of every task.
    pub rewards: Vec<f64>,
}

/// A validated demonstration, reduced to what learning uses.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Demonstration {
    /// Raw aggregates, rows = tasks, columns = the mission's traits.
    pub aggregate: Vec<Vec<f64>>,
    pub rewards: Vec<f64>,
}

impl Demonstration {
    /// Validates `spec` for a mission with `n_tasks` tasks over `mission_traits`.
    pub fn from_spec(
        spec: &DemonstrationSpec,
        mission_traits: &[Name],
        n_tasks: usize,
    ) -> Result<Self, DomainError> {
        let team = Team::new(&spec.traits, &spec.species)?;
        let allocation = Allocation::new(spec.allocation.clone(), &team, n_tasks)?;
        if spec.rewards.len() != n_tasks {
            return Err(DomainError::DimensionMismatch {
                field: "rewards".into(),
                expected: n_tasks,
                found: spec.rewards.len(),
            });
        }
        super::limits::check_rewards(&spec.rewards, "rewards")?;
        let own = allocation.aggregate(&team);
        let columns: Vec<Option<usize>> = mission_traits
            .iter()
            .map(|t| team.traits().iter().position(|u| u == t))
            .collect();
        if columns.iter().all(Option::is_none) {
            return Err(DomainError::InvalidValue {
                field: "traits".into(),
                reason: "the demonstration's team shares no trait with the mission".into(),
            });
        }
        let aggregate = (0..n_tasks)
            .map(|m| {
                columns
                    .iter()
                    .map(|c| c.map_or(0.0, |u| own[(m, u)]))
                    .collect()
            })
            .collect();
        Ok(Demonstration {
            aggregate,
            rewards: spec.rewards.clone(),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::unique_names;

    fn spec() -> DemonstrationSpec {
        DemonstrationSpec {
            traits: vec!["payload".into(), "speed".into(), "colour".into()],
            species: vec![
                SpeciesSpec {
                    name: "old-drone".into(),
                    count: 3,
                    traits: vec![1.0, 10.0, 5.0],
                },
                SpeciesSpec {
                    name: "old-rover".into(),
                    count: 1,
                    traits: vec![8.0, 2.0, 5.0],
                },
            ],
            allocation: vec![vec![2, 0], vec![1, 1]],
            rewards: vec![1.5, 2.5],
        }
    }

    #[test]
    fn aggregates_are_matched_by_trait_name() {
        let mission_traits = unique_names(&["speed", "payload", "battery"], "traits").unwrap();
        let d = Demonstration::from_spec(&spec(), &mission_traits, 2).unwrap();
        // Task 0: 2 drones: speed 20, payload 2, battery (unknown to that team) 0.
        assert_eq!(d.aggregate[0], vec![20.0, 2.0, 0.0]);
        assert_eq!(d.aggregate[1], vec![12.0, 9.0, 0.0]);
    }

    #[test]
    fn bad_demonstrations_name_the_field() {
        let traits = unique_names(&["speed"], "traits").unwrap();
        let mut s = spec();
        s.rewards = vec![1.0];
        assert_eq!(
            Demonstration::from_spec(&s, &traits, 2)
                .unwrap_err()
                .field(),
            "rewards"
        );
        let mut s = spec();
        s.allocation = vec![vec![4, 0], vec![0, 0]];
        assert_eq!(
            Demonstration::from_spec(&s, &traits, 2)
                .unwrap_err()
                .field(),
            "allocation"
        );
        let mut s = spec();
        s.rewards = vec![1.0, f64::INFINITY];
        assert_eq!(
            Demonstration::from_spec(&s, &traits, 2)
                .unwrap_err()
                .field(),
            "rewards[1]"
        );
        let other = unique_names(&["water"], "traits").unwrap();
        assert_eq!(
            Demonstration::from_spec(&spec(), &other, 2)
                .unwrap_err()
                .field(),
            "traits"
        );
    }
}

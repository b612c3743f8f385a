//! Allocations `X` (tasks x species, non-negative integers, column sums `<= N`) and the
//! task-trait aggregates `Y = X Q` they produce.

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};

use super::{DomainError, Team};

/// A validated allocation of a team's robots to `M` tasks: `rows[m][s]` robots of species `s`
/// on task `m`; robots not allocated stay idle.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(transparent)]
pub struct Allocation {
    rows: Vec<Vec<u32>>,
}

impl Allocation {
    /// Validates `rows` against the team and the number of tasks.
    pub fn new(rows: Vec<Vec<u32>>, team: &Team, n_tasks: usize) -> Result<Self, DomainError> {
        if rows.len() != n_tasks {
            return Err(DomainError::DimensionMismatch {
                field: "allocation".into(),
                expected: n_tasks,
                found: rows.len(),
            });
        }
        for (m, row) in rows.iter().enumerate() {
            if row.len() != team.n_species() {
                return Err(DomainError::DimensionMismatch {
                    field: format!("allocation[{m}]"),
                    expected: team.n_species(),
                    found: row.len(),
                });
            }
        }
        let allocation = Allocation { rows };
        if let Some((s, used)) = allocation.first_excess(&team.counts()) {
            return Err(DomainError::ExceedsCount {
                species: team.species()[s].name.to_string(),
                used,
                count: team.species()[s].count,
            });
        }
        Ok(allocation)
    }

    /// The all-idle allocation.
    pub fn idle(n_tasks: usize, n_species: usize) -> Self {
        Allocation {
            rows: vec![vec![0; n_species]; n_tasks],
        }
    }

    /// Wraps rows a solver produced for `team`; they must fit the team's counts.
    pub fn from_rows_unchecked(rows: Vec<Vec<u32>>) -> Self {
        debug_assert!(rows.iter().all(|r| r.len() == rows[0].len()));
        Allocation { rows }
    }

    pub fn rows(&self) -> &[Vec<u32>] {
        &self.rows
    }

    pub fn n_tasks(&self) -> usize {
        self.rows.len()
    }

    /// Robots of each species used over all tasks.
    pub fn used(&self) -> Vec<u64> {
        let n_species = self.rows.first().map_or(0, Vec::len);
        (0..n_species)
            .map(|s| self.rows.iter().map(|r| u64::from(r[s])).sum())
            .collect()
    }

    /// The first species whose column sum exceeds its count, with that sum.
    pub fn first_excess(&self, counts: &[u32]) -> Option<(usize, u64)> {
        self.used()
            .into_iter()
            .enumerate()
            .find(|&(s, used)| used > u64::from(counts[s]))
    }

    /// Whether the allocation fits the given counts (column sums `<= counts`).
    pub fn fits(&self, counts: &[u32]) -> bool {
        self.rows.iter().all(|r| r.len() == counts.len()) && self.first_excess(counts).is_none()
    }

    /// The raw task-trait aggregate `Y = X Q` (tasks x traits).
    pub fn aggregate(&self, team: &Team) -> DMatrix<f64> {
        let x = DMatrix::from_fn(self.rows.len(), team.n_species(), |m, s| {
            f64::from(self.rows[m][s])
        });
        x * team.q()
    }

    /// [`Allocation::aggregate`] as one row of all traits per task, the form observations and
    /// trials keep.
    pub fn aggregate_rows(&self, team: &Team) -> Vec<Vec<f64>> {
        let y = self.aggregate(team);
        (0..y.nrows())
            .map(|m| y.row(m).iter().copied().collect())
            .collect()
    }

    /// The normalised aggregate over the team's active traits (tasks x active traits).
    pub fn normalised_aggregate(&self, team: &Team) -> DMatrix<f64> {
        team.normalise_matrix(&self.aggregate(team))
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
                    count: 2,
                    traits: vec![3.0, 10.0],
                },
                SpeciesSpec {
                    name: "rover".into(),
                    count: 1,
                    traits: vec![1.0, 20.0],
                },
            ],
        )
        .unwrap()
    }

    #[test]
    fn aggregate_is_x_times_q() {
        let team = team();
        let x = Allocation::new(vec![vec![1, 1], vec![1, 0]], &team, 2).unwrap();
        let y = x.aggregate(&team);
        assert_eq!(y[(0, 0)], 4.0);
        assert_eq!(y[(0, 1)], 30.0);
        assert_eq!(y[(1, 0)], 3.0);
        let yn = x.normalised_aggregate(&team);
        assert!((yn[(0, 1)] - 0.75).abs() < 1e-15);
        assert_eq!(x.used(), vec![2, 1]);
    }

    #[test]
    fn allocations_that_exceed_counts_or_mismatch_are_rejected() {
        let team = team();
        let err = Allocation::new(vec![vec![2, 0], vec![1, 0]], &team, 2).unwrap_err();
        assert!(matches!(
            &err,
            DomainError::ExceedsCount { species, used: 3, count: 2 } if species == "drone"
        ));
        let err = Allocation::new(vec![vec![0, 0]], &team, 2).unwrap_err();
        assert_eq!(err.field(), "allocation");
        let err = Allocation::new(vec![vec![0, 0], vec![0]], &team, 2).unwrap_err();
        assert_eq!(err.field(), "allocation[1]");
        assert!(Allocation::idle(2, 2).fits(&team.counts()));
    }
}

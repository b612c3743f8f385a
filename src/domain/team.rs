//! Species and teams: the species-trait matrix `Q`, the counts `N` and the totals `T = N Q`.
//!
//! A team is valid when it has at least one trait and one species, unique names, finite
//! non-negative trait values, and at least one robot. Traits with `T_u = 0` (no robot has them)
//! stay in the team but are not *active*: normalised coordinates only cover active traits.

use nalgebra::{DMatrix, DVector};
use serde::{Deserialize, Serialize};
use std::collections::HashSet;

use super::{DomainError, Name, limits, unique_names};

/// A species as a caller describes it (unvalidated).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpeciesSpec {
    pub name: String,
    pub count: u32,
    pub traits: Vec<f64>,
}

/// A validated species: its name, how many robots, and each robot's trait vector.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Species {
    pub name: Name,
    pub count: u32,
    pub traits: Vec<f64>,
}

/// A validated heterogeneous team over named traits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "TeamRepr", into = "TeamRepr")]
pub struct Team {
    traits: Vec<Name>,
    species: Vec<Species>,
    totals: Vec<f64>,
    active: Vec<usize>,
}

#[derive(Serialize, Deserialize)]
struct TeamRepr {
    traits: Vec<String>,
    species: Vec<SpeciesSpec>,
}

impl TryFrom<TeamRepr> for Team {
    type Error = DomainError;
    fn try_from(repr: TeamRepr) -> Result<Self, Self::Error> {
        Team::new(&repr.traits, &repr.species)
    }
}

impl From<Team> for TeamRepr {
    fn from(team: Team) -> Self {
        TeamRepr {
            traits: team.trait_names(),
            species: team.specs(),
        }
    }
}

impl Team {
    /// Validates a team. `traits` names the columns of every species' trait vector.
    pub fn new<S: AsRef<str>>(traits: &[S], species: &[SpeciesSpec]) -> Result<Self, DomainError> {
        let traits = unique_names(traits, "traits")?;
        limits::check_len(traits.len(), limits::MAX_TRAITS, "traits")?;
        limits::check_len(species.len(), limits::MAX_SPECIES, "species")?;
        let mut seen = HashSet::new();
        let mut parsed = Vec::with_capacity(species.len());
        for (s, spec) in species.iter().enumerate() {
            let name = Name::parse(&spec.name, &format!("species[{s}].name"))?;
            if !seen.insert(name.clone()) {
                return Err(DomainError::DuplicateName {
                    field: format!("species[{s}].name"),
                    name: name.to_string(),
                });
            }
            if spec.traits.len() != traits.len() {
                return Err(DomainError::DimensionMismatch {
                    field: format!("species[{s}].traits"),
                    expected: traits.len(),
                    found: spec.traits.len(),
                });
            }
            limits::check_count(spec.count, &format!("species[{s}].count"))?;
            for (u, &value) in spec.traits.iter().enumerate() {
                limits::check_trait(value, &format!("species[{s}].traits[{u}]"))?;
            }
            parsed.push(Species {
                name,
                count: spec.count,
                traits: spec.traits.clone(),
            });
        }
        if parsed.iter().all(|s| s.count == 0) {
            return Err(DomainError::NoRobots);
        }
        let totals: Vec<f64> = (0..traits.len())
            .map(|u| {
                parsed
                    .iter()
                    .map(|s| f64::from(s.count) * s.traits[u])
                    .sum()
            })
            .collect();
        let active: Vec<usize> = (0..traits.len()).filter(|&u| totals[u] > 0.0).collect();
        if active.is_empty() {
            return Err(DomainError::InvalidValue {
                field: "species".into(),
                reason: "no robot has any trait (every trait total is zero)".into(),
            });
        }
        Ok(Team {
            traits,
            species: parsed,
            totals,
            active,
        })
    }

    pub fn traits(&self) -> &[Name] {
        &self.traits
    }

    /// The trait names as plain strings.
    pub fn trait_names(&self) -> Vec<String> {
        self.traits.iter().map(|t| t.to_string()).collect()
    }

    /// The species as a caller would describe them (the inverse of [`Team::new`]).
    pub fn specs(&self) -> Vec<SpeciesSpec> {
        self.species
            .iter()
            .map(|s| SpeciesSpec {
                name: s.name.to_string(),
                count: s.count,
                traits: s.traits.clone(),
            })
            .collect()
    }

    pub fn species(&self) -> &[Species] {
        &self.species
    }

    pub fn n_species(&self) -> usize {
        self.species.len()
    }

    pub fn n_traits(&self) -> usize {
        self.traits.len()
    }

    /// Robot counts `N`, one per species.
    pub fn counts(&self) -> Vec<u32> {
        self.species.iter().map(|s| s.count).collect()
    }

    /// Total number of robots.
    pub fn robots(&self) -> u64 {
        self.species.iter().map(|s| u64::from(s.count)).sum()
    }

    /// The species-trait matrix `Q` (species x traits, raw units).
    pub fn q(&self) -> DMatrix<f64> {
        DMatrix::from_fn(self.species.len(), self.traits.len(), |s, u| {
            self.species[s].traits[u]
        })
    }

    /// `Q` restricted to the active traits (species x active traits).
    pub fn active_q(&self) -> DMatrix<f64> {
        DMatrix::from_fn(self.species.len(), self.active.len(), |s, k| {
            self.species[s].traits[self.active[k]]
        })
    }

    /// Team totals `T_u = sum_s N_s Q_su` over all traits (zero for traits no robot has).
    pub fn totals(&self) -> &[f64] {
        &self.totals
    }

    /// Totals of the active traits only (all strictly positive).
    pub fn active_totals(&self) -> Vec<f64> {
        self.active.iter().map(|&u| self.totals[u]).collect()
    }

    /// Indices of the traits some robot has (`T_u > 0`): the coordinates of normalised space.
    pub fn active_traits(&self) -> &[usize] {
        &self.active
    }

    /// Index of a species by name.
    pub fn species_index(&self, name: &str) -> Option<usize> {
        self.species.iter().position(|s| s.name.as_str() == name)
    }

    /// Normalises one raw trait vector (all traits) into active-trait coordinates `y_u / T_u`.
    pub fn normalise(&self, raw: &[f64]) -> DVector<f64> {
        DVector::from_iterator(
            self.active.len(),
            self.active.iter().map(|&u| raw[u] / self.totals[u]),
        )
    }

    /// Normalises raw trait rows (all traits each) into a matrix of active-trait coordinates,
    /// one row per input row: the [`Team::normalise`] of each.
    pub fn normalise_rows<R: AsRef<[f64]>>(&self, rows: &[R]) -> DMatrix<f64> {
        self.normalise_by(rows.len(), |i, u| rows[i].as_ref()[u])
    }

    /// [`Team::normalise_rows`] of the rows of a raw aggregate matrix (rows x all traits).
    pub fn normalise_matrix(&self, raw: &DMatrix<f64>) -> DMatrix<f64> {
        self.normalise_by(raw.nrows(), |i, u| raw[(i, u)])
    }

    /// `n` rows of active-trait coordinates `raw(i, u) / T_u`.
    fn normalise_by(&self, n: usize, raw: impl Fn(usize, usize) -> f64) -> DMatrix<f64> {
        DMatrix::from_fn(n, self.active.len(), |i, k| {
            let u = self.active[k];
            raw(i, u) / self.totals[u]
        })
    }

    /// Inverse of [`Team::normalise`]: active coordinates back to raw units (inactive traits 0).
    pub fn denormalise(&self, normalised: &[f64]) -> Vec<f64> {
        let mut raw = vec![0.0; self.traits.len()];
        for (k, &u) in self.active.iter().enumerate() {
            raw[u] = normalised[k] * self.totals[u];
        }
        raw
    }

    /// The raw trait aggregate `x Q` of one task's row of robots per species.
    pub fn aggregate_row(&self, row: &[u32]) -> Vec<f64> {
        (0..self.traits.len())
            .map(|u| {
                self.species
                    .iter()
                    .zip(row)
                    .map(|(s, &x)| f64::from(x) * s.traits[u])
                    .sum()
            })
            .collect()
    }

    /// Same species and traits but other counts (a new composition of the same kinds of robot).
    pub fn with_counts(&self, counts: &[u32]) -> Result<Team, DomainError> {
        if counts.len() != self.species.len() {
            return Err(DomainError::DimensionMismatch {
                field: "counts".into(),
                expected: self.species.len(),
                found: counts.len(),
            });
        }
        let specs: Vec<SpeciesSpec> = self
            .species
            .iter()
            .zip(counts)
            .map(|(s, &count)| SpeciesSpec {
                name: s.name.to_string(),
                count,
                traits: s.traits.clone(),
            })
            .collect();
        Team::new(&self.traits, &specs)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    pub(crate) fn spec(name: &str, count: u32, traits: &[f64]) -> SpeciesSpec {
        SpeciesSpec {
            name: name.into(),
            count,
            traits: traits.to_vec(),
        }
    }

    #[test]
    fn totals_and_normalisation_follow_t_equals_n_q() {
        let team = Team::new(
            &["speed", "payload"],
            &[
                spec("drone", 2, &[3.0, 10.0]),
                spec("rover", 1, &[1.0, 20.0]),
            ],
        )
        .unwrap();
        assert_eq!(team.totals(), &[7.0, 40.0]);
        assert_eq!(team.q()[(1, 1)], 20.0);
        assert_eq!(team.robots(), 3);
        let y = team.normalise(&[3.5, 10.0]);
        assert_eq!(y.as_slice(), &[0.5, 0.25]);
        assert_eq!(team.denormalise(y.as_slice()), vec![3.5, 10.0]);
    }

    #[test]
    fn traits_no_robot_has_are_dropped_not_divided_by_zero() {
        let team = Team::new(
            &["speed", "water", "payload"],
            &[
                spec("a", 2, &[1.0, 0.0, 2.0]),
                spec("b", 0, &[1.0, 5.0, 1.0]),
            ],
        )
        .unwrap();
        assert_eq!(team.totals(), &[2.0, 0.0, 4.0]);
        assert_eq!(team.active_traits(), &[0, 2]);
        assert_eq!(team.normalise(&[1.0, 0.0, 1.0]).as_slice(), &[0.5, 0.25]);
        assert_eq!(team.active_q().shape(), (2, 2));
        assert!(
            team.normalise(&[1.0, 3.0, 1.0])
                .iter()
                .all(|v| v.is_finite())
        );
    }

    #[test]
    fn rows_and_matrices_normalise_as_each_row_does() {
        let team = Team::new(
            &["speed", "water", "payload"],
            &[
                spec("a", 2, &[1.0, 0.0, 2.0]),
                spec("b", 3, &[3.0, 0.0, 1.0]),
            ],
        )
        .unwrap();
        let rows = vec![
            vec![5.5, 0.0, 1.0],
            vec![0.0, 2.0, 7.0],
            vec![1.0, 0.0, 0.0],
        ];
        let by_rows = team.normalise_rows(&rows);
        let raw = DMatrix::from_fn(3, 3, |i, u| rows[i][u]);
        assert_eq!(team.normalise_matrix(&raw), by_rows);
        assert_eq!(by_rows.shape(), (3, 2));
        for (i, row) in rows.iter().enumerate() {
            let one = team.normalise(row);
            assert_eq!(
                by_rows.row(i).iter().copied().collect::<Vec<_>>(),
                one.as_slice()
            );
        }
        assert_eq!(by_rows[(0, 0)], 0.5);
        assert_eq!(by_rows[(1, 1)], 1.0);
        assert_eq!(team.normalise_rows::<Vec<f64>>(&[]).shape(), (0, 2));
    }

    #[test]
    fn invalid_teams_are_rejected_with_the_field_named() {
        let cases: Vec<(Vec<&str>, Vec<SpeciesSpec>, &str)> = vec![
            (vec![], vec![spec("a", 1, &[])], "traits"),
            (vec!["x"], vec![], "species"),
            (vec!["x", "x"], vec![spec("a", 1, &[1.0, 1.0])], "traits[1]"),
            (
                vec!["x"],
                vec![spec("a", 1, &[1.0]), spec("a", 1, &[1.0])],
                "species[1].name",
            ),
            (
                vec!["x"],
                vec![spec("a", 1, &[-1.0])],
                "species[0].traits[0]",
            ),
            (
                vec!["x"],
                vec![spec("a", 1, &[f64::NAN])],
                "species[0].traits[0]",
            ),
            (
                vec!["x"],
                vec![spec("a", 1, &[1.0]), spec("b", 1, &[f64::INFINITY])],
                "species[1].traits[0]",
            ),
            (
                vec!["x"],
                vec![spec("a", 1, &[1.0, 2.0])],
                "species[0].traits",
            ),
            (vec!["x"], vec![spec("a", 0, &[1.0])], "species"),
            (vec!["x"], vec![spec(" ", 1, &[1.0])], "species[0].name"),
            (vec!["x"], vec![spec("a", 2, &[0.0])], "species"),
        ];
        for (traits, species, field) in cases {
            let err = Team::new(&traits, &species).unwrap_err();
            assert_eq!(err.field(), field, "{err}");
        }
    }

    #[test]
    fn serde_round_trip_revalidates() {
        let team = Team::new(&["t"], &[spec("a", 3, &[2.0])]).unwrap();
        let json = serde_json::to_string(&team).unwrap();
        let back: Team = serde_json::from_str(&json).unwrap();
        assert_eq!(back, team);
        let bad = r#"{"traits":["t"],"species":[{"name":"a","count":0,"traits":[2.0]}]}"#;
        assert!(serde_json::from_str::<Team>(bad).is_err());
    }

    #[test]
    fn with_counts_keeps_species_and_traits() {
        let team = Team::new(&["t"], &[spec("a", 3, &[2.0]), spec("b", 1, &[1.0])]).unwrap();
        let other = team.with_counts(&[0, 4]).unwrap();
        assert_eq!(other.totals(), &[4.0]);
        assert!(team.with_counts(&[1]).is_err());
        assert!(team.with_counts(&[0, 0]).is_err());
    }
}

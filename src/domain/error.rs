//! Typed validation errors of the domain; each names the field it is about.

use thiserror::Error;

/// Why a domain value was rejected. `field` is a path such as `species[1].traits[2]`.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum DomainError {
    #[error("{field}: must not be empty")]
    Empty { field: String },
    #[error("{field}: {reason}")]
    InvalidName { field: String, reason: String },
    #[error("{field}: duplicate name {name:?}")]
    DuplicateName { field: String, name: String },
    #[error("{field}: {value} is not a valid trait value ({reason})")]
    InvalidTrait {
        field: String,
        value: f64,
        reason: String,
    },
    #[error("{field}: expected {expected} entries, found {found}")]
    DimensionMismatch {
        field: String,
        expected: usize,
        found: usize,
    },
    #[error("species: the team has no robots (every count is zero)")]
    NoRobots,
    #[error("{field}: {reason}")]
    InvalidValue { field: String, reason: String },
    #[error(
        "allocation: species {species:?} is given {used} robots across tasks but the team has {count}"
    )]
    ExceedsCount {
        species: String,
        used: u64,
        count: u32,
    },
}

impl DomainError {
    /// The field path the error is about, for API error bodies.
    pub fn field(&self) -> &str {
        match self {
            DomainError::Empty { field }
            | DomainError::InvalidName { field, .. }
            | DomainError::DuplicateName { field, .. }
            | DomainError::InvalidTrait { field, .. }
            | DomainError::DimensionMismatch { field, .. }
            | DomainError::InvalidValue { field, .. } => field,
            DomainError::NoRobots => "species",
            DomainError::ExceedsCount { .. } => "allocation",
        }
    }
}

//! The COCOA domain: species, teams, tasks, allocations and trait aggregates.
//!
//! A team has `S` species; species `s` has `N_s` robots, each with the trait vector `Q_s`
//! (row `s` of the `S x U` species-trait matrix `Q`). An allocation `X` (tasks x species,
//! non-negative integers, column sums `<= N`) gives each task the trait aggregate `Y = X Q`.
//! Learning happens in normalised trait space `Y_mu / T_u`, with the team totals
//! `T_u = sum_s N_s Q_su`; traits no robot has (`T_u = 0`) are dropped from that space rather
//! than divided by zero.
//!
//! Every value here is built through a constructor that validates it, so invalid data cannot
//! exist past the boundary. Errors name the offending field (`species[1].traits[2]`). This module
//! does no I/O and knows nothing of models, strategies or storage.

mod allocation;
mod constraints;
mod demo_csv;
mod demonstration;
mod error;
pub mod limits;
mod name;
mod team;
mod trial;

pub use allocation::Allocation;
pub use constraints::{
    Constraints, ConstraintsSpec, Rule, SpeciesBoundsSpec, TRAIT_SLACK, TaskRulesSpec,
};
pub use demo_csv::parse_demonstrations_csv;
pub use demonstration::{Demonstration, DemonstrationSpec};
pub use error::DomainError;
pub use name::{Name, unique_names};
pub use team::{Species, SpeciesSpec, Team};
pub use trial::{Predicted, TrialSource, TrialStatus};

//! `cocoa allocate`: the coalition solver on the command line.
//!
//! Reads one JSON request
//! `{"species":[{"name":..,"count":..,"traits":[..]}], "targets":[[..],..]}` (targets: one row
//! per task, raw trait units; optional `traits` names, `time_limit_ms`, `node_limit`) and answers
//! `{"allocation":[[..]], "covered":bool, "objective":f64, "optimal":bool, "lower_bound":f64}`
//! with allocation rows = tasks and columns = species in input order. The objective is the
//! distance in normalised trait units, `sqrt(sum_mu ((XQ)_mu - Y*_mu)^2 / T_u^2)`.

use std::io::Read;
use std::process::ExitCode;
use std::time::Duration;

use nalgebra::DMatrix;
use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::domain::{DomainError, SpeciesSpec, Team};
use crate::solver::{CoalitionProblem, CoverPolicy, SolveOptions, SolverError, solve};

/// Default time limit of one command-line solve.
pub const DEFAULT_TIME_LIMIT: Duration = Duration::from_secs(10);

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AllocateRequest {
    pub species: Vec<SpeciesSpec>,
    pub targets: Vec<Vec<f64>>,
    /// Names of the traits, in the order of each species' `traits`; defaults to `trait-1`, ...
    #[serde(default)]
    pub traits: Option<Vec<String>>,
    #[serde(default)]
    pub time_limit_ms: Option<u64>,
    #[serde(default)]
    pub node_limit: Option<u64>,
}

#[derive(Debug, Serialize, PartialEq)]
pub struct AllocateResponse {
    pub allocation: Vec<Vec<u32>>,
    pub covered: bool,
    pub objective: f64,
    pub optimal: bool,
    pub lower_bound: f64,
}

#[derive(Debug, Error)]
pub enum AllocateError {
    #[error("invalid JSON request: {0}")]
    Json(#[from] serde_json::Error),
    #[error("{0}")]
    Domain(#[from] DomainError),
    #[error("{field}: {reason}")]
    Request { field: String, reason: String },
    #[error("{0}")]
    Solver(#[from] SolverError),
}

/// `cocoa allocate` has no flags: the request comes on stdin.
#[derive(clap::Args)]
pub struct Args {}

/// Runs `cocoa allocate`: the request from stdin, the response on stdout; an error on one
/// line of stderr, exit code 2.
pub fn run(_args: Args) -> ExitCode {
    let mut input = String::new();
    if let Err(err) = std::io::stdin().read_to_string(&mut input) {
        eprintln!("error: cannot read stdin: {err}");
        return ExitCode::from(2);
    }
    match allocate(&input) {
        Ok(response) => match serde_json::to_string(&response) {
            Ok(text) => {
                println!("{text}");
                ExitCode::SUCCESS
            }
            Err(err) => {
                eprintln!("error: cannot write the response: {err}");
                ExitCode::from(2)
            }
        },
        Err(err) => {
            eprintln!("error: {}", err.to_string().replace('\n', " "));
            ExitCode::from(2)
        }
    }
}

/// Parses a request, solves it and returns the response.
pub fn allocate(input: &str) -> Result<AllocateResponse, AllocateError> {
    let request: AllocateRequest = serde_json::from_str(input)?;
    if request.species.is_empty() {
        return Err(DomainError::Empty {
            field: "species".into(),
        }
        .into());
    }
    let n_traits = request.species[0].traits.len();
    let names: Vec<String> = match &request.traits {
        Some(names) => names.clone(),
        None => (1..=n_traits).map(|u| format!("trait-{u}")).collect(),
    };
    let team = Team::new(&names, &request.species)?;
    if request.targets.is_empty() {
        return Err(AllocateError::Request {
            field: "targets".into(),
            reason: "must have one row per task (none given)".into(),
        });
    }
    for (m, row) in request.targets.iter().enumerate() {
        if row.len() != team.n_traits() {
            return Err(DomainError::DimensionMismatch {
                field: format!("targets[{m}]"),
                expected: team.n_traits(),
                found: row.len(),
            }
            .into());
        }
        if let Some(u) = row.iter().position(|v| !v.is_finite()) {
            return Err(AllocateError::Request {
                field: format!("targets[{m}][{u}]"),
                reason: "must be a finite number".into(),
            });
        }
    }
    let solution = solve_targets(
        &team,
        &request.targets,
        request.time_limit_ms,
        request.node_limit,
    )?;
    Ok(solution)
}

/// Solves for raw targets on a team; traits no robot has are left out of the distance, and a
/// positive target in such a trait makes coverage impossible.
pub fn solve_targets(
    team: &Team,
    targets: &[Vec<f64>],
    time_limit_ms: Option<u64>,
    node_limit: Option<u64>,
) -> Result<AllocateResponse, AllocateError> {
    let active = team.active_traits();
    let target = DMatrix::from_fn(targets.len(), active.len(), |m, k| targets[m][active[k]]);
    let uncoverable = targets
        .iter()
        .any(|row| (0..team.n_traits()).any(|u| !active.contains(&u) && row[u] > 0.0));
    let problem =
        CoalitionProblem::new(team.active_q(), team.counts(), team.active_totals(), target)?;
    let options = SolveOptions {
        cover: if uncoverable {
            CoverPolicy::Ignore
        } else {
            CoverPolicy::Prefer
        },
        time_limit: Some(time_limit_ms.map_or(DEFAULT_TIME_LIMIT, Duration::from_millis)),
        node_limit,
    };
    let solution = solve(&problem, &options)?;
    Ok(AllocateResponse {
        allocation: solution.allocation,
        covered: solution.covered && !uncoverable,
        objective: solution.objective,
        optimal: solution.optimal,
        lower_bound: solution.lower_bound,
    })
}

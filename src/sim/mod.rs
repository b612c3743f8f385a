//! Simulation: benchmark problems with known ground truth (read from files or drawn by the
//! seeded generator), the experiment runner that plays strategies against them, and the reports
//! (CSV, JSON, table, SVG plots).
//!
//! The environment adds independent Gaussian noise `N(0, noise_sd[m]^2)` to each task's
//! expected reward. Metrics follow the paper: BUR (best uncovered reward) is the running maximum
//! of the *expected* total reward of the allocations tried, normalised by the optimum; the
//! noisy running maximum of observed totals (what the paper's code plotted) is reported beside
//! it; CMR (cumulative multi-task regret) is `sum_j (1 - r_total^(j) / r*)` on expected totals.
//! The `emergency` problems ([`emergency`]) observe one seeded episode of the robot simulations
//! per trial instead, their expected rewards being tabulated episode means.

pub mod demos;
pub mod emergency;
pub mod generate;
pub mod problem;
pub mod report;
pub mod runner;
pub mod sharpness;

pub use problem::{
    GroundTruth, Problem, ProblemFile, ProblemSpec, exact_optimum, load_problems,
    load_problems_or_paper, paper_problems, select_problems,
};
pub use runner::{RunConfig, RunResult, TrialRecord, run_experiment, run_one};

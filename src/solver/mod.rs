//! The coalition integer program: the projection step of CMTAB (paper Eq. 6-8).
//!
//! This module owns the public API ([`CoalitionProblem`], [`solve`], [`brute_force`]) and the
//! shared evaluation of an allocation. Given species trait rows `Q` (S x U), counts `N`, team
//! totals `T_u` and targets `Y*` (M x U), it finds an integer allocation `X` (M x S, column sums
//! `<= N`) minimising `D(X)^2 = sum_m sum_u ((X Q)_mu - Y*_mu)^2 / T_u^2`, first among the
//! allocations that cover the targets (`X Q >= Y*`, tolerance `1e-9` in normalised units, i.e.
//! `1e-9 * T_u` raw) when [`CoverPolicy`] asks for it. Internally every trait is normalised by
//! `T_u` once, and [`evaluate`] is the single definition of cost and coverage used by the search,
//! the oracle and the reported [`Solution`]. It must never panic on any input and never report a
//! bound it has not proven. Without a time limit the result depends only on the input and the
//! node limit (fixed search orders, fixed-seed perturbations; among equal objectives the first
//! allocation found in that order is kept); a time limit is a safety net that can only cut work.
//!
//! Two exact engines sit behind [`solve`]:
//! - `table`, when each task's box `prod(N_s + 1)` is at most 2^20 cells (and tasks x box at most
//!   2^22): per-task enumeration, down-set minimum tables, dominance pruning to efficient rows, a
//!   local-search-polished greedy incumbent, and a depth-first search over tasks bounded by the
//!   per-task minima and, on hard instances, by fixed Lagrange multipliers on the column sums
//!   (reduced-cost order). Exact; proves coverage infeasible when no covering rows combine.
//! - `relax` otherwise: incumbent from local search and an exact re-optimisation of species
//!   pairs/triples (`lns`, using `table` on the sub-problem), then best-first branch and bound
//!   over convex QP relaxations (clarabel) whose bounds are certified from the dual vector.

mod brute;
mod budget;
pub mod constrained;
mod heuristic;
mod lns;
mod maxplus;
mod relax;
pub mod rules;
mod table;
mod transfer;

use std::time::Duration;

use nalgebra::DMatrix;

pub use brute::{BRUTE_MAX, allocation_count, brute_force};
pub use maxplus::{
    best_allocation, best_allocation_cancellable, best_allowed_allocation_cancellable,
    box_row_count, box_rows, maxplus_cost,
};
pub use transfer::{Pricer, SeparableMax, climb_allocation, maximise_separable, searched_exactly};

/// Coverage tolerance in normalised units: `(XQ)_mu >= Y*_mu - COVER_TOL * T_u` counts as covered.
pub const COVER_TOL: f64 = 1e-9;

/// Errors from building or solving a coalition problem.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SolverError {
    /// Matrix or vector sizes disagree.
    #[error("dimension mismatch: {0}")]
    DimensionMismatch(String),
    /// A NaN or infinite number in the input.
    #[error("non-finite value in {0}")]
    NonFinite(String),
    /// A negative entry in the trait matrix `Q`.
    #[error("negative trait value at species {species}, trait {trait_index}")]
    NegativeTrait { species: usize, trait_index: usize },
    /// A team total `T_u` that is zero or negative (drop traits no robot has before calling).
    #[error("team total for trait {0} must be positive")]
    ZeroTotal(usize),
    /// `CoverPolicy::Require` and it was proven that no allocation covers the targets.
    #[error("no allocation covers the targets")]
    NotCoverable,
    /// A limit stopped the search before any allocation of the required mode was found.
    #[error("search limit reached before any allocation of the required mode was found")]
    NoIncumbent,
    /// The work was cancelled (see [`crate::cancel`]).
    #[error("{0}")]
    Cancelled(#[from] crate::cancel::Cancelled),
}

/// How coverage of the targets (`X Q >= Y*`) is treated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CoverPolicy {
    /// Optimise among covering allocations if one exists, otherwise among all allocations.
    #[default]
    Prefer,
    /// Only covering allocations; `Err(NotCoverable)` when it is proven that none exists.
    Require,
    /// Nearest allocation overall, coverage ignored.
    Ignore,
}

/// Limits and policy for [`solve`].
#[derive(Debug, Clone, Default)]
pub struct SolveOptions {
    pub cover: CoverPolicy,
    /// Wall-clock safety net; results are deterministic only when it does not trigger.
    pub time_limit: Option<Duration>,
    /// Deterministic effort limit (search nodes, summed over the phases of one call).
    pub node_limit: Option<u64>,
}

/// Result of [`solve`] or [`brute_force`].
#[derive(Debug, Clone, PartialEq)]
pub struct Solution {
    /// M rows, S columns; column sums never exceed the counts.
    pub allocation: Vec<Vec<u32>>,
    /// `X Q >= Y*` elementwise (within [`COVER_TOL`] normalised).
    pub covered: bool,
    /// `D(X)`: square root of the normalised squared distance.
    pub objective: f64,
    /// Proven lower bound on `D` over the allocations of the mode that produced the solution
    /// (covering ones when `covered`, all allocations otherwise); `<= objective`.
    pub lower_bound: f64,
    /// Proven optimum for the stated mode (for `Prefer` with `covered == false` this also needs
    /// `cover_proven_impossible`).
    pub optimal: bool,
    /// Search nodes used.
    pub nodes: u64,
    /// When `covered == false` under `Prefer` (or `Ignore`): proven that no covering allocation exists.
    pub cover_proven_impossible: bool,
}

/// A validated coalition problem, with its normalised copy used by every engine.
#[derive(Debug, Clone)]
pub struct CoalitionProblem {
    q: DMatrix<f64>,
    counts: Vec<u32>,
    totals: Vec<f64>,
    target: DMatrix<f64>,
    /// `Q_su / T_u`, row-major S x U.
    qn: Vec<f64>,
    /// `Y*_mu / T_u`, row-major M x U.
    yn: Vec<f64>,
}

impl CoalitionProblem {
    /// Validates dimensions (`q` S x U, `counts` S, `totals` U, `target` M x U), finiteness,
    /// non-negative `q` and positive totals.
    pub fn new(
        q: DMatrix<f64>,
        counts: Vec<u32>,
        totals: Vec<f64>,
        target: DMatrix<f64>,
    ) -> Result<Self, SolverError> {
        let (s, u) = (q.nrows(), q.ncols());
        if counts.len() != s {
            return Err(SolverError::DimensionMismatch(format!(
                "q has {s} species rows but counts has {} entries",
                counts.len()
            )));
        }
        if totals.len() != u {
            return Err(SolverError::DimensionMismatch(format!(
                "q has {u} trait columns but totals has {} entries",
                totals.len()
            )));
        }
        if target.ncols() != u {
            return Err(SolverError::DimensionMismatch(format!(
                "q has {u} trait columns but target has {}",
                target.ncols()
            )));
        }
        for si in 0..s {
            for ui in 0..u {
                let v = q[(si, ui)];
                if !v.is_finite() {
                    return Err(SolverError::NonFinite(format!("q[{si}][{ui}]")));
                }
                if v < 0.0 {
                    return Err(SolverError::NegativeTrait {
                        species: si,
                        trait_index: ui,
                    });
                }
            }
        }
        for (ui, &t) in totals.iter().enumerate() {
            if !t.is_finite() {
                return Err(SolverError::NonFinite(format!("totals[{ui}]")));
            }
            if t <= 0.0 {
                return Err(SolverError::ZeroTotal(ui));
            }
        }
        for mi in 0..target.nrows() {
            for ui in 0..u {
                if !target[(mi, ui)].is_finite() {
                    return Err(SolverError::NonFinite(format!("target[{mi}][{ui}]")));
                }
            }
        }
        let mut qn = Vec::with_capacity(s * u);
        for si in 0..s {
            for ui in 0..u {
                qn.push(q[(si, ui)] / totals[ui]);
            }
        }
        let mut yn = Vec::with_capacity(target.nrows() * u);
        for mi in 0..target.nrows() {
            for ui in 0..u {
                yn.push(target[(mi, ui)] / totals[ui]);
            }
        }
        if qn.iter().chain(yn.iter()).any(|v| !v.is_finite()) {
            return Err(SolverError::NonFinite(
                "target or q divided by totals overflows".into(),
            ));
        }
        // The largest possible squared distance must be finite too.
        let mut worst = 0.0f64;
        for ui in 0..u {
            let reach: f64 = (0..s)
                .map(|si| f64::from(counts[si]) * qn[si * u + ui])
                .sum();
            for mi in 0..target.nrows() {
                let d = reach + yn[mi * u + ui].abs();
                worst += d * d;
            }
        }
        if !worst.is_finite() {
            return Err(SolverError::NonFinite(
                "the squared distance overflows".into(),
            ));
        }
        Ok(Self {
            q,
            counts,
            totals,
            target,
            qn,
            yn,
        })
    }

    /// Number of tasks M.
    pub fn n_tasks(&self) -> usize {
        self.target.nrows()
    }
    /// Number of species S.
    pub fn n_species(&self) -> usize {
        self.q.nrows()
    }
    /// Number of traits U.
    pub fn n_traits(&self) -> usize {
        self.q.ncols()
    }
    /// Species counts N.
    pub fn counts(&self) -> &[u32] {
        &self.counts
    }
    /// Trait matrix Q (raw units).
    pub fn q(&self) -> &DMatrix<f64> {
        &self.q
    }
    /// Team totals T (normalisers).
    pub fn totals(&self) -> &[f64] {
        &self.totals
    }
    /// Target matrix Y* (raw units).
    pub fn target(&self) -> &DMatrix<f64> {
        &self.target
    }

    /// Normalised trait `Q_su / T_u`.
    pub(crate) fn qn(&self, s: usize, u: usize) -> f64 {
        self.qn[s * self.n_traits() + u]
    }
    /// Normalised target `Y*_mu / T_u`.
    pub(crate) fn yn(&self, m: usize, u: usize) -> f64 {
        self.yn[m * self.n_traits() + u]
    }

    /// `true` when the allocation has M rows of S entries and respects the column sums.
    pub fn is_feasible(&self, allocation: &[Vec<u32>]) -> bool {
        if allocation.len() != self.n_tasks() {
            return false;
        }
        if allocation.iter().any(|r| r.len() != self.n_species()) {
            return false;
        }
        (0..self.n_species()).all(|s| {
            let used: u64 = allocation.iter().map(|r| u64::from(r[s])).sum();
            used <= u64::from(self.counts[s])
        })
    }
}

/// Cost and coverage of one task row: `(sum_u (y_u - y*_u)^2 normalised, covered)`.
///
/// The aggregate is accumulated from the last species to the first, starting at `0.0`; the
/// enumeration engines reproduce exactly this order so that their numbers agree bit for bit.
pub(crate) fn row_eval(p: &CoalitionProblem, m: usize, row: &[u32]) -> (f64, bool) {
    let u_n = p.n_traits();
    let mut cost = 0.0;
    let mut covered = true;
    for u in 0..u_n {
        let mut acc = 0.0;
        for s in (0..p.n_species()).rev() {
            acc += f64::from(row[s]) * p.qn(s, u);
        }
        let d = acc - p.yn(m, u);
        cost += d * d;
        if acc < p.yn(m, u) - COVER_TOL {
            covered = false;
        }
    }
    (cost, covered)
}

/// `(D(X)^2, covered)` for a full allocation (rows summed in task order).
pub fn evaluate(p: &CoalitionProblem, allocation: &[Vec<u32>]) -> (f64, bool) {
    let mut total = 0.0;
    let mut covered = true;
    for (m, row) in allocation.iter().enumerate() {
        let (c, cv) = row_eval(p, m, row);
        total += c;
        covered &= cv;
    }
    (total, covered)
}

/// Solves the coalition program; see the module docs for the modes and guarantees.
///
/// Returns [`SolverError::Cancelled`] (never an incumbent) when the current cancellation token
/// ([`crate::cancel`]) fires during the search; the token is polled with the node budget.
///
/// Deterministic for a given `node_limit` when the time limit does not trigger: the engines use a
/// fixed search order and keep the first allocation found among equal objectives (no randomness).
pub fn solve(problem: &CoalitionProblem, options: &SolveOptions) -> Result<Solution, SolverError> {
    let mut budget = budget::Budget::new(options.time_limit, options.node_limit);
    let m = problem.n_tasks();
    let s = problem.n_species();
    if m == 0 {
        return Ok(Solution {
            allocation: Vec::new(),
            covered: true,
            objective: 0.0,
            lower_bound: 0.0,
            optimal: true,
            nodes: 0,
            cover_proven_impossible: false,
        });
    }
    let engine = engine_for(problem);
    let finish = |res: PhaseResult, budget: &budget::Budget| -> Solution {
        let (d2, covered) = evaluate(problem, &res.allocation);
        let objective = d2.max(0.0).sqrt();
        let lb = if res.proven {
            objective
        } else {
            res.lower_bound2.max(0.0).sqrt().min(objective)
        };
        Solution {
            allocation: res.allocation,
            covered,
            objective,
            lower_bound: lb,
            optimal: res.proven,
            nodes: budget.nodes(),
            cover_proven_impossible: false,
        }
    };
    let zero = vec![vec![0u32; s]; m];
    crate::cancel::check()?;
    match options.cover {
        CoverPolicy::Ignore => {
            let res = engine.run(problem, false, &mut budget, true, Stop::AtOptimum);
            cancelled(&budget)?;
            let res = res
                .filter(|r| r.allocation_found)
                .unwrap_or_else(|| PhaseResult::fallback(zero));
            Ok(finish(res, &budget))
        }
        CoverPolicy::Require | CoverPolicy::Prefer => {
            let phase1 = engine.run(problem, true, &mut budget, false, Stop::AtOptimum);
            cancelled(&budget)?;
            match phase1 {
                Some(res) if res.allocation_found => Ok(finish(res, &budget)),
                other => {
                    let proven_none = other.as_ref().is_some_and(|r| r.proven);
                    if options.cover == CoverPolicy::Require {
                        return Err(if proven_none {
                            SolverError::NotCoverable
                        } else {
                            SolverError::NoIncumbent
                        });
                    }
                    let res = engine.run(problem, false, &mut budget, true, Stop::AtOptimum);
                    cancelled(&budget)?;
                    let res = res
                        .filter(|r| r.allocation_found)
                        .unwrap_or_else(|| PhaseResult::fallback(zero));
                    let mut sol = finish(res, &budget);
                    if sol.covered {
                        // A covering allocation turned up in the unconstrained phase (possible
                        // only when phase 1 was cut short): it is the nearest overall, hence
                        // also the nearest covering one.
                        sol.cover_proven_impossible = false;
                    } else {
                        sol.cover_proven_impossible = proven_none;
                        sol.optimal = sol.optimal && proven_none;
                    }
                    Ok(sol)
                }
            }
        }
    }
}

/// Whether some allocation covers the targets (`X Q >= Y*` within [`COVER_TOL`]): the answer
/// [`solve`] gives under [`CoverPolicy::Require`] with the same `node_limit` and no time limit
/// (`true` for a solution, `false` for [`SolverError::NotCoverable`] and
/// [`SolverError::NoIncumbent`]), from the same search stopped at its first covering
/// allocation. The searches are deterministic and never lose an allocation once found, so
/// stopping there cannot change the answer, only the work (the tables, the greedy dive and, when
/// that finds one, nothing else).
///
/// Returns [`SolverError::Cancelled`] when the current cancellation token fires.
pub fn coverable(problem: &CoalitionProblem, node_limit: Option<u64>) -> Result<bool, SolverError> {
    if problem.n_tasks() == 0 {
        return Ok(true);
    }
    let mut budget = budget::Budget::new(None, node_limit);
    crate::cancel::check()?;
    let found = engine_for(problem)
        .run(problem, true, &mut budget, false, Stop::AtFirst)
        .is_some_and(|r| r.allocation_found);
    cancelled(&budget)?;
    Ok(found)
}

/// `Err` when the search stopped because the cancellation token fired.
fn cancelled(budget: &budget::Budget) -> Result<(), SolverError> {
    match budget.cancelled() {
        Some(c) => Err(SolverError::Cancelled(c)),
        None => Ok(()),
    }
}

/// The exact engine for a problem's size (see the module documentation).
fn engine_for(problem: &CoalitionProblem) -> &'static dyn Engine {
    if table::fits(problem) {
        &table::TableEngine
    } else {
        &relax::RelaxEngine
    }
}

/// When an engine's phase may stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Stop {
    /// At a proven optimum (or a limit).
    AtOptimum,
    /// At the first allocation of the mode (only `allocation_found` is then meaningful).
    AtFirst,
}

/// Outcome of one phase (one coverage mode) of an engine.
#[derive(Debug, Clone)]
pub(crate) struct PhaseResult {
    /// Best allocation of the mode found (meaningful only when `allocation_found`).
    pub allocation: Vec<Vec<u32>>,
    /// Whether any allocation of the mode was found.
    pub allocation_found: bool,
    /// Proven lower bound on `D^2` over the mode's allocations.
    pub lower_bound2: f64,
    /// Search completed: the allocation is optimal, or (with `!allocation_found`) none exists.
    pub proven: bool,
}

impl PhaseResult {
    fn fallback(zero: Vec<Vec<u32>>) -> Self {
        Self {
            allocation: zero,
            allocation_found: true,
            lower_bound2: 0.0,
            proven: false,
        }
    }
}

/// An exact engine for one coverage mode.
pub(crate) trait Engine {
    /// Runs one phase. `cover`: restrict to covering allocations. `must_finish`: give at least a
    /// first incumbent even if the budget is already spent. `None` only when the engine could not
    /// start (treated as an unproven empty result). `stop`: see [`Stop`].
    fn run(
        &self,
        p: &CoalitionProblem,
        cover: bool,
        budget: &mut budget::Budget,
        must_finish: bool,
        stop: Stop,
    ) -> Option<PhaseResult>;
}

#[cfg(test)]
mod tests {
    use super::*;

    fn prob(q: &[&[f64]], counts: &[u32], target: &[&[f64]]) -> CoalitionProblem {
        let s = q.len();
        let u = q[0].len();
        let qm = DMatrix::from_fn(s, u, |i, j| q[i][j]);
        let totals: Vec<f64> = (0..u)
            .map(|j| (0..s).map(|i| f64::from(counts[i]) * q[i][j]).sum())
            .collect();
        let tm = DMatrix::from_fn(target.len(), u, |i, j| target[i][j]);
        CoalitionProblem::new(qm, counts.to_vec(), totals, tm).unwrap()
    }

    #[test]
    fn one_species_one_task() {
        // Q = [10], N = [5], T = 50, target 32 -> 3 robots (30) is nearest, but covering needs 4.
        let p = prob(&[&[10.0]], &[5], &[&[32.0]]);
        let ign = solve(
            &p,
            &SolveOptions {
                cover: CoverPolicy::Ignore,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(ign.allocation, vec![vec![3]]);
        assert!((ign.objective - 2.0 / 50.0).abs() < 1e-12);
        assert!(ign.optimal);
        assert!(!ign.covered);
        let pre = solve(&p, &SolveOptions::default()).unwrap();
        assert_eq!(pre.allocation, vec![vec![4]]);
        assert!(pre.covered && pre.optimal);
        assert!((pre.objective - 8.0 / 50.0).abs() < 1e-12);
    }

    #[test]
    fn exactly_reachable_target_is_zero() {
        let p = prob(
            &[
                &[30.0, 400.0, 40.0],
                &[50.0, 300.0, 25.0],
                &[10.0, 500.0, 50.0],
            ],
            &[3, 2, 4],
            &[&[80.0, 700.0, 65.0], &[20.0, 1000.0, 100.0]],
        );
        let sol = solve(&p, &SolveOptions::default()).unwrap();
        assert!(sol.objective < 1e-12, "{}", sol.objective);
        assert!(sol.covered && sol.optimal);
        assert_eq!(sol.allocation, vec![vec![1, 1, 0], vec![0, 0, 2]]);
        assert!(p.is_feasible(&sol.allocation));
    }

    #[test]
    fn uncoverable_falls_back_to_nearest() {
        // Two tasks each want 3 robots' worth but only 4 robots exist.
        let p = prob(&[&[1.0]], &[4], &[&[3.0], &[3.0]]);
        let sol = solve(&p, &SolveOptions::default()).unwrap();
        assert!(!sol.covered);
        assert!(sol.cover_proven_impossible);
        assert!(sol.optimal);
        let used: u32 = sol.allocation.iter().map(|r| r[0]).sum();
        assert_eq!(used, 4);
        // Best split is 2 + 2: distance sqrt(1 + 1) / 4.
        assert!((sol.objective - 2f64.sqrt() / 4.0).abs() < 1e-12);
        let req = solve(
            &p,
            &SolveOptions {
                cover: CoverPolicy::Require,
                ..Default::default()
            },
        );
        assert_eq!(req, Err(SolverError::NotCoverable));
    }

    #[test]
    fn zero_counts_and_zero_traits() {
        let qm = DMatrix::from_row_slice(2, 2, &[1.0, 2.0, 0.0, 0.0]);
        let p = CoalitionProblem::new(
            qm,
            vec![0, 3],
            vec![1.0, 1.0],
            DMatrix::from_element(1, 2, 0.5),
        )
        .unwrap();
        let sol = solve(&p, &SolveOptions::default()).unwrap();
        assert_eq!(sol.allocation, vec![vec![0, 0]]);
        assert!(!sol.covered && sol.cover_proven_impossible && sol.optimal);
        assert!((sol.objective - (0.5f64).sqrt()).abs() < 1e-12);
    }

    #[test]
    fn invalid_inputs_rejected() {
        let q = DMatrix::from_row_slice(1, 2, &[1.0, -1.0]);
        let t = DMatrix::from_element(1, 2, 1.0);
        assert!(matches!(
            CoalitionProblem::new(q, vec![1], vec![1.0, 1.0], t.clone()),
            Err(SolverError::NegativeTrait { .. })
        ));
        let q = DMatrix::from_row_slice(1, 2, &[1.0, f64::NAN]);
        assert!(matches!(
            CoalitionProblem::new(q, vec![1], vec![1.0, 1.0], t.clone()),
            Err(SolverError::NonFinite(_))
        ));
        let q = DMatrix::from_row_slice(1, 2, &[1.0, 1.0]);
        assert!(matches!(
            CoalitionProblem::new(q.clone(), vec![1], vec![1.0, 0.0], t.clone()),
            Err(SolverError::ZeroTotal(1))
        ));
        assert!(matches!(
            CoalitionProblem::new(q.clone(), vec![1, 2], vec![1.0, 1.0], t.clone()),
            Err(SolverError::DimensionMismatch(_))
        ));
        let bad_t = DMatrix::from_row_slice(1, 2, &[f64::INFINITY, 0.0]);
        assert!(matches!(
            CoalitionProblem::new(q, vec![1], vec![1.0, 1.0], bad_t),
            Err(SolverError::NonFinite(_))
        ));
    }

    #[test]
    fn overflowing_distance_rejected_and_huge_counts_do_not_panic() {
        let q = DMatrix::from_row_slice(1, 1, &[1.0]);
        let t = DMatrix::from_row_slice(1, 1, &[1e300]);
        assert!(matches!(
            CoalitionProblem::new(q.clone(), vec![1], vec![1e-10], t),
            Err(SolverError::NonFinite(_))
        ));
        let qm = DMatrix::from_row_slice(2, 1, &[1.0, 3.0]);
        let t = DMatrix::from_row_slice(2, 1, &[5e9, 1e9]);
        let p = CoalitionProblem::new(qm, vec![u32::MAX, u32::MAX], vec![1.6e10], t).unwrap();
        let sol = solve(
            &p,
            &SolveOptions {
                node_limit: Some(200),
                time_limit: Some(Duration::from_millis(200)),
                ..Default::default()
            },
        )
        .unwrap();
        assert!(p.is_feasible(&sol.allocation));
        assert!(sol.lower_bound <= sol.objective);
    }

    proptest::proptest! {
        #![proptest_config(proptest::prelude::ProptestConfig::with_cases(160))]
        /// `coverable` is `solve` under `Require` stopped early: the same answer on random
        /// problems of both engines (small boxes: tables; large counts: relaxations), with node
        /// limits from ones that cut every search short to ones that let small ones finish.
        #[test]
        fn coverable_answers_as_the_required_cover_solve_does(
            species in 1usize..4,
            tasks in 1usize..4,
            traits in 1usize..3,
            large in proptest::bool::ANY,
            limit in 1u64..3_000,
            seed in 0u64..u64::MAX,
        ) {
            use rand::{RngExt, SeedableRng};
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let q = DMatrix::from_fn(species, traits, |_, _| f64::from(rng.random_range(0u32..5)));
            let counts: Vec<u32> = (0..species)
                .map(|_| if large { rng.random_range(30u32..300) } else { rng.random_range(0u32..5) })
                .collect();
            let totals: Vec<f64> = (0..traits)
                .map(|u| (0..species).map(|s| f64::from(counts[s]) * q[(s, u)]).sum::<f64>().max(1.0))
                .collect();
            // Targets of up to 0.6 of the total per task: sometimes coverable, sometimes not.
            let target = DMatrix::from_fn(tasks, traits, |_, u| totals[u] * rng.random_range(0.0..0.6));
            let p = CoalitionProblem::new(q, counts, totals, target).unwrap();
            let options = SolveOptions { cover: CoverPolicy::Require, time_limit: None, node_limit: Some(limit) };
            let solved = match solve(&p, &options) {
                Ok(sol) => {
                    proptest::prop_assert!(sol.covered);
                    true
                }
                Err(SolverError::NotCoverable | SolverError::NoIncumbent) => false,
                Err(other) => panic!("unexpected error {other}"),
            };
            proptest::prop_assert_eq!(coverable(&p, Some(limit)).unwrap(), solved);
        }
    }

    #[test]
    fn no_tasks_is_trivial() {
        let q = DMatrix::from_row_slice(1, 1, &[1.0]);
        let p = CoalitionProblem::new(q, vec![2], vec![2.0], DMatrix::zeros(0, 1)).unwrap();
        let sol = solve(&p, &SolveOptions::default()).unwrap();
        assert!(sol.allocation.is_empty() && sol.optimal);
    }

    #[test]
    fn a_cancelled_solve_returns_cancelled_not_an_incumbent() {
        let p = prob(&[&[10.0]], &[5], &[&[32.0]]);
        let token = crate::cancel::Cancel::new();
        token.cancel();
        for cover in [
            CoverPolicy::Prefer,
            CoverPolicy::Require,
            CoverPolicy::Ignore,
        ] {
            let r = token.scope(|| {
                solve(
                    &p,
                    &SolveOptions {
                        cover,
                        ..Default::default()
                    },
                )
            });
            assert_eq!(
                r,
                Err(SolverError::Cancelled(crate::cancel::Cancelled::Requested))
            );
        }
    }
}

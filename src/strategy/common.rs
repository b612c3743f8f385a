//! Pieces the strategies share: the reference code's `beta` schedule and zooming radius, the
//! projection of a normalised target onto the team's allocations through the solver, and the
//! maximisation of a per-task score over the allocations themselves (exact or by transfers).

use nalgebra::DMatrix;
use rand_chacha::ChaCha8Rng;
use std::f64::consts::PI;

use super::{Context, RandomAllocation, Strategy, StrategyError};
use crate::domain::Allocation;
use crate::solver::constrained::{AllowedBox, AllowedSearch, PROJECTION_NODES};
use crate::solver::{
    COVER_TOL, CoalitionProblem, CoverPolicy, SeparableMax, SolveOptions, SolverError,
    climb_allocation, coverable, maximise_separable, searched_exactly, solve,
};

/// Robots moved at once by the transfer search.
pub const TRANSFER_STEPS: [u32; 3] = [1, 2, 4];

/// Largest per-task species box the allocation searches enumerate exactly.
pub const EXACT_MAX_ROWS: usize = 20_000;

/// Node budget of one projection: deterministic (no wall-clock limit), generous enough to prove
/// optimality on every team the strategies are run on.
pub const PROJECTION_NODE_LIMIT: u64 = 2_000_000;

/// The reference code's exploration weight at loop iteration `i` of a `horizon`-trial run:
///
/// `beta_i = [0.08 ln(2 pi^2 (T-i)^2 / (3 delta)) + 2 d ln(d (T-i)^2 sqrt(ln(4 d / delta)))] / (2 s_i^2)`,
/// `s_i = 5 + 5 i / (T - i)`. Past the horizon `i` is held at `T - 1` (the formula is undefined
/// at `i = T`).
pub fn beta_schedule(i: usize, horizon: usize, delta: f64, d: f64) -> f64 {
    let t = horizon.max(1) as f64;
    let i = (i as f64).min(t - 1.0);
    let left = t - i;
    let s = 5.0 + 5.0 * i / left;
    let a = 0.08 * (2.0 * PI * PI * left * left / (3.0 * delta)).ln();
    let b = 2.0 * d * (d * left * left * (4.0 * d / delta).ln().sqrt()).ln();
    (a + b) / (2.0 * s * s)
}

/// The reference code's confidence radius after `pulls` pulls:
/// `initial` when never pulled, else `sqrt(2 log10(T) * scale / (pulls + 1))`.
pub fn zooming_radius(pulls: u32, horizon: usize, initial: f64, scale: f64) -> f64 {
    if pulls == 0 {
        initial
    } else {
        (2.0 * (horizon.max(2) as f64).log10() * scale / (f64::from(pulls) + 1.0)).sqrt()
    }
}

/// Projects a normalised target (tasks x active traits) onto an allocation of the robots in
/// `ctx.available`. Returns `None` only under [`CoverPolicy::Require`] when no allocation covers
/// the target.
pub fn project(
    ctx: &Context,
    target: &DMatrix<f64>,
    cover: CoverPolicy,
) -> Result<Option<Allocation>, StrategyError> {
    if !ctx.constraints.is_empty() {
        return project_allowed(ctx, target, cover);
    }
    let problem = projection_problem(ctx, target)?;
    let options = SolveOptions {
        cover,
        time_limit: None,
        node_limit: Some(PROJECTION_NODE_LIMIT),
    };
    match solve(&problem, &options) {
        Ok(solution) => Ok(Some(Allocation::from_rows_unchecked(solution.allocation))),
        Err(SolverError::NotCoverable) if matches!(cover, CoverPolicy::Require) => Ok(None),
        Err(SolverError::NoIncumbent) if matches!(cover, CoverPolicy::Require) => Ok(None),
        Err(err) => Err(err.into()),
    }
}

/// Whether [`project`] under [`CoverPolicy::Require`] would give an allocation (the same answer,
/// from the search stopped at its first covering allocation: see [`coverable`]).
pub fn projectable(ctx: &Context, target: &DMatrix<f64>) -> Result<bool, StrategyError> {
    if !ctx.constraints.is_empty() {
        return Ok(project_allowed(ctx, target, CoverPolicy::Require)?.is_some());
    }
    let problem = projection_problem(ctx, target)?;
    Ok(coverable(&problem, Some(PROJECTION_NODE_LIMIT))?)
}

/// The allocations of the robots in `ctx.available` the mission's rules allow (built once per
/// context): the enumerated box, or the integer program on a large team.
pub(super) fn allowed_search<'c>(ctx: &'c Context) -> Result<&'c AllowedSearch, StrategyError> {
    ctx.cache
        .allowed
        .get_or_init(|| {
            std::sync::Arc::new(AllowedSearch::new(ctx.constraints, ctx.team, ctx.available))
        })
        .as_ref()
        .as_ref()
        .map_err(|err| err.clone().into())
}

/// The normalised aggregates (rows x active traits) of an allowed box's rows, in its order
/// (built once per context).
pub(super) fn box_aggregates<'c>(ctx: &'c Context, allowed: &AllowedBox) -> &'c DMatrix<f64> {
    ctx.cache
        .normalised
        .get_or_init(|| normalised_rows(ctx, allowed.rows()))
}

/// What a search under the mission's rules answers when no allocation is allowed.
pub(super) fn none_allowed() -> StrategyError {
    StrategyError::Infeasible(
        "no allocation of the robots available satisfies the mission's constraints".into(),
    )
}

/// [`project`] under the mission's rules: the same objective (squared distance of the
/// normalised aggregates to the target, covering allocations first as `cover` says), minimised
/// over the allowed allocations: exactly over the species box (the objective is separable over
/// tasks), or by the rules' integer program on a large team (within [`PROJECTION_NODES`]
/// relaxations; an allowed allocation is always returned unless `cover` requires one).
fn project_allowed(
    ctx: &Context,
    target: &DMatrix<f64>,
    cover: CoverPolicy,
) -> Result<Option<Allocation>, StrategyError> {
    let allowed = match allowed_search(ctx)? {
        AllowedSearch::Box(allowed) => allowed,
        AllowedSearch::Program { program, start } => {
            let Some(start) = start else {
                return Ok(None);
            };
            let nearest = |cover: bool| -> Result<Option<Vec<Vec<u32>>>, StrategyError> {
                Ok(program.nearest(target, cover, PROJECTION_NODES)?.rows)
            };
            let rows = match cover {
                CoverPolicy::Require => nearest(true)?,
                CoverPolicy::Prefer => match nearest(true)? {
                    Some(rows) => Some(rows),
                    None => Some(nearest(false)?.unwrap_or_else(|| start.clone())),
                },
                CoverPolicy::Ignore => Some(nearest(false)?.unwrap_or_else(|| start.clone())),
            };
            return Ok(rows.map(Allocation::from_rows_unchecked));
        }
    };
    let x = box_aggregates(ctx, allowed);
    // Per task and row: minus the squared distance, and the same only where the row covers.
    let tables = |covering_only: bool| -> Vec<Vec<f64>> {
        (0..ctx.n_tasks)
            .map(|m| {
                (0..x.nrows())
                    .map(|i| {
                        let mut dist = 0.0;
                        let mut covers = true;
                        for k in 0..x.ncols() {
                            let gap = x[(i, k)] - target[(m, k)];
                            dist += gap * gap;
                            covers &= gap >= -COVER_TOL;
                        }
                        if covers || !covering_only {
                            -dist
                        } else {
                            f64::NEG_INFINITY
                        }
                    })
                    .collect()
            })
            .collect()
    };
    let found = match cover {
        CoverPolicy::Require => allowed.best(tables(true))?,
        CoverPolicy::Prefer => match allowed.best(tables(true))? {
            Some(found) => Some(found),
            None => allowed.best(tables(false))?,
        },
        CoverPolicy::Ignore => allowed.best(tables(false))?,
    };
    Ok(found.map(|(_, rows)| Allocation::from_rows_unchecked(rows)))
}

/// The normalised aggregates (rows x active traits) of task rows of the current team.
fn normalised_rows(ctx: &Context, rows: &[Vec<u32>]) -> DMatrix<f64> {
    Allocation::from_rows_unchecked(rows.to_vec()).normalised_aggregate(ctx.team)
}

/// The coalition program of a normalised target over the robots in `ctx.available`.
fn projection_problem(
    ctx: &Context,
    target: &DMatrix<f64>,
) -> Result<CoalitionProblem, StrategyError> {
    let totals = ctx.team.active_totals();
    let raw = DMatrix::from_fn(target.nrows(), target.ncols(), |m, k| {
        target[(m, k)] * totals[k]
    });
    Ok(CoalitionProblem::new(
        ctx.team.active_q(),
        ctx.available.to_vec(),
        totals,
        raw,
    )?)
}

/// Starts of a transfer search within `ctx.available`: the idle allocation, `extra` (e.g. the
/// previous proposal) and the best observed allocation of this shape (both cut to what is
/// available), and `random` uniform random allocations.
pub fn transfer_starts(
    ctx: &Context,
    extra: Option<&[Vec<u32>]>,
    random: usize,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<Vec<Vec<u32>>>, StrategyError> {
    let width = ctx.available.len();
    let shaped =
        |rows: &[Vec<u32>]| rows.len() == ctx.n_tasks && rows.iter().all(|r| r.len() == width);
    let mut starts = vec![vec![vec![0; width]; ctx.n_tasks]];
    let best_seen = ctx
        .history
        .iter()
        .filter(|o| shaped(o.allocation.rows()))
        .max_by(|a, b| a.total().total_cmp(&b.total()))
        .map(|o| o.allocation.rows());
    for rows in extra.into_iter().chain(best_seen) {
        if shaped(rows) {
            starts.push(clamp(rows.to_vec(), ctx.available));
        }
    }
    for _ in 0..random {
        starts.push(
            RandomAllocation
                .propose(ctx, rng)?
                .allocation
                .rows()
                .to_vec(),
        );
    }
    Ok(starts)
}

/// `rows` with each species' column cut to `available`, taking from the last tasks first.
fn clamp(mut rows: Vec<Vec<u32>>, available: &[u32]) -> Vec<Vec<u32>> {
    for (s, &cap) in available.iter().enumerate() {
        let mut excess = rows.iter().map(|r| r[s]).sum::<u32>().saturating_sub(cap);
        for row in rows.iter_mut().rev() {
            let cut = excess.min(row[s]);
            row[s] -= cut;
            excess -= cut;
        }
    }
    rows
}

/// Which rows a [`TaskScore`] is asked to price.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rows {
    /// Every row of the species box, or of the allowed box under rules: the same rows at every
    /// proposal while the team, the robots available and the rules stay the same (worth
    /// keeping per-batch work for, see [`crate::model::TraitRewardMaps::predict_kept`]).
    Box,
    /// Rows around a transfer search's current allocation.
    Neighbours,
}

/// A per-task score of normalised aggregates (rows) of the current team.
pub type TaskScore<'a> =
    dyn Fn(usize, &DMatrix<f64>, Rows) -> Result<Vec<f64>, StrategyError> + Sync + 'a;

/// The allocation within `ctx.available` maximising `sum_m score(m, normalised rows)`: exact
/// over the species box when it has at most `max_rows` rows, else by transfers of `steps`
/// robots from `starts()`. Under rules: exact over the allowed box, or on a large team by
/// transfers through allowed allocations only (from the allowed ones among `starts()` and the
/// program's own; without the idle pool under `deploy_all`).
pub fn maximise_over_allocations(
    ctx: &Context,
    max_rows: usize,
    steps: &[u32],
    starts: impl FnOnce() -> Result<Vec<Vec<Vec<u32>>>, StrategyError>,
    score: &TaskScore<'_>,
) -> Result<SeparableMax, StrategyError> {
    if !ctx.constraints.is_empty() {
        return match allowed_search(ctx)? {
            AllowedSearch::Box(allowed) => {
                // Exactly, over the allowed allocations of the species box.
                let x = box_aggregates(ctx, allowed);
                let tables = (0..ctx.n_tasks)
                    .map(|m| score(m, x, Rows::Box))
                    .collect::<Result<Vec<_>, _>>()?;
                let (total, rows) = allowed.best(tables)?.ok_or_else(none_allowed)?;
                Ok(SeparableMax {
                    total,
                    rows,
                    exact: true,
                })
            }
            AllowedSearch::Program { program, start } => {
                let start = start.as_ref().ok_or_else(none_allowed)?;
                let mut starts = starts()?;
                starts.push(start.clone());
                starts.retain(|rows| program.allows(rows));
                // Rows the task may not take are priced -inf without asking the score.
                let eval = |task: usize, rows: &[Vec<u32>]| {
                    let allowed: Vec<usize> = (0..rows.len())
                        .filter(|&i| program.allows_row(task, &rows[i]))
                        .collect();
                    let mut values = vec![f64::NEG_INFINITY; rows.len()];
                    if !allowed.is_empty() {
                        let kept: Vec<Vec<u32>> =
                            allowed.iter().map(|&i| rows[i].clone()).collect();
                        let scored = score(task, &normalised_rows(ctx, &kept), Rows::Neighbours)?;
                        for (&i, value) in allowed.iter().zip(scored) {
                            values[i] = value;
                        }
                    }
                    Ok::<_, StrategyError>(values)
                };
                climb_allocation(
                    ctx.available,
                    ctx.n_tasks,
                    &starts,
                    steps,
                    10_000,
                    !program.deploy_all(),
                    &eval,
                )?
                .ok_or_else(none_allowed)
            }
        };
    }
    // The exact search prices the same box rows for every task: normalise them once; the
    // transfer search's climbs (in parallel) price their own neighbour rows.
    let exact = searched_exactly(ctx.available, ctx.n_tasks, max_rows);
    let box_x = std::sync::OnceLock::new();
    let eval = |task: usize, rows: &[Vec<u32>]| {
        if exact {
            let x = box_x.get_or_init(|| normalised_rows(ctx, rows));
            score(task, x, Rows::Box)
        } else {
            score(task, &normalised_rows(ctx, rows), Rows::Neighbours)
        }
    };
    maximise_separable(ctx.available, ctx.n_tasks, max_rows, starts, steps, &eval)?
        .ok_or_else(|| StrategyError::Infeasible("no allocation to choose from".into()))
}

/// The allocation within `ctx.available` whose predicted total (sum of the maps' posterior
/// means) is highest.
pub fn believed_best(ctx: &Context, rng: &mut ChaCha8Rng) -> Result<SeparableMax, StrategyError> {
    maximise_over_allocations(
        ctx,
        EXACT_MAX_ROWS,
        &TRANSFER_STEPS,
        || transfer_starts(ctx, None, 2, rng),
        &|task, x, _| Ok(ctx.maps.gp(task).predict_mean(x)?),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beta_matches_the_reference_values() {
        // Values of the reference schedule (T = 400, delta = 0.8, d = 5).
        let cases = [
            (0, 2.8579),
            (50, 2.1469),
            (100, 1.5423),
            (200, 0.6446),
            (300, 0.1437),
            (350, 0.0316),
        ];
        for (i, want) in cases {
            let got = beta_schedule(i, 400, 0.8, 5.0);
            assert!((got - want).abs() < 5e-4, "beta_{i} = {got}, want {want}");
        }
        assert!((beta_schedule(399, 400, 0.8, 5.0) - 2.8e-6).abs() < 1e-6);
        assert_eq!(
            beta_schedule(400, 400, 0.8, 5.0),
            beta_schedule(399, 400, 0.8, 5.0)
        );
    }

    #[test]
    fn radius_matches_the_reference_values() {
        let r = |n| zooming_radius(n, 400, 0.25, 0.01);
        assert_eq!(r(0), 0.25);
        for (n, want) in [
            (1, 0.161309),
            (2, 0.131708),
            (5, 0.093132),
            (20, 0.049781),
            (41, 0.035201),
            (42, 0.034789),
        ] {
            assert!((r(n) - want).abs() < 1e-6, "r({n}) = {}", r(n));
        }
        assert!(
            r(41) > 0.035 && r(42) <= 0.035,
            "the stop rule fires at 42 pulls"
        );
    }
}

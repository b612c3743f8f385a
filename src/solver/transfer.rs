//! Steepest-ascent transfer search for separable rewards over allocations too large for
//! [`best_allocation`](super::best_allocation): `max_X sum_m f_m(x_m)` subject to
//! `sum_m x_m <= N`, where each `f_m` can only be evaluated (e.g. a GP acquisition), in batches.
//!
//! A move takes `k` robots of one species (`k` from a small step set) from one task or the idle
//! pool and gives them to another task or to the idle pool. Because the objective is a sum of
//! per-task terms, the gain of every move is the sum of a "give" change of the source task and a
//! "take" change of the destination, so one batch of `2 S |steps|` neighbour rows per task prices
//! all `(M + 1)^2 S |steps|` moves; after a move only the two tasks it touched are re-priced.
//! From each start the best move is applied until none gains; the best end point over all starts
//! is returned. It is a local method (no optimality proof): callers give it several starts.
//! The climbs run in parallel (each start's climb is the same computation on any thread, and the
//! best is chosen in start order, so the result does not depend on the threads).
//! Both searches poll the cancellation token ([`crate::cancel`]): once per task priced, per cell
//! of the exact convolution, per climb and per move; a cancelled search returns `Err`.

use super::maxplus::best_allocation_cancellable;
use super::{box_row_count, box_rows, maxplus_cost};
use crate::cancel::{self, Cancelled};

/// Prices rows of one task: `eval(m, rows)` is `f_m` at each row (species counts). Shared by
/// the climbs, which run in parallel.
pub type Pricer<'a, E> = dyn Fn(usize, &[Vec<u32>]) -> Result<Vec<f64>, E> + Sync + 'a;

/// What [`maximise_separable`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct SeparableMax {
    pub total: f64,
    pub rows: Vec<Vec<u32>>,
    /// Proven optimal (the exact search ran) rather than a local optimum.
    pub exact: bool,
}

/// The maximum of `sum_m f_m(x_m)` over allocations within `counts`, and one maximiser:
/// exact (max-plus over the species box, every row priced once) when a task's box has at most
/// `max_rows` rows and the convolution stays affordable, else the best transfer climb from
/// `starts()` (called only then) with moves of `steps` robots. The flag says which was used.
pub fn maximise_separable<E>(
    counts: &[u32],
    n_tasks: usize,
    max_rows: usize,
    starts: impl FnOnce() -> Result<Vec<Vec<Vec<u32>>>, E>,
    steps: &[u32],
    eval: &Pricer<'_, E>,
) -> Result<Option<SeparableMax>, E>
where
    E: From<Cancelled> + Send,
{
    if searched_exactly(counts, n_tasks, max_rows) {
        let rows = box_rows(counts);
        let table = (0..n_tasks)
            .map(|m| {
                cancel::check()?;
                eval(m, &rows)
            })
            .collect::<Result<Vec<_>, E>>()?;
        return Ok(
            best_allocation_cancellable(counts, &table, MAX_PAIRS)?.map(|(total, rows)| {
                SeparableMax {
                    total,
                    rows,
                    exact: true,
                }
            }),
        );
    }
    climb_allocation(counts, n_tasks, &starts()?, steps, 10_000, true, eval)
}

/// Largest convolution work (pairs of rows) of the exact search.
const MAX_PAIRS: f64 = 5e8;

/// Whether [`maximise_separable`] searches `counts` over `n_tasks` tasks exactly (pricing the
/// whole species box, [`box_rows`], once per task) rather than by transfers.
pub fn searched_exactly(counts: &[u32], n_tasks: usize, max_rows: usize) -> bool {
    let rows = box_row_count(counts);
    rows <= max_rows as f64 && maxplus_cost(counts) * n_tasks as f64 <= MAX_PAIRS
}

/// The best of the climbs from `starts` (each distinct start climbed once): `(total, rows)`.
/// `eval(m, rows)` returns `f_m` at each row (species counts) of task `m`. Every start must be
/// feasible; infeasible ones are skipped. `max_moves` bounds the moves of one climb. Without
/// `use_idle` robots only move between tasks (every robot stays deployed). A row priced `-inf`
/// is never entered: a start whose rows are all finite climbs through finite rows only, and a
/// start with a `-inf` row is skipped.
pub fn climb_allocation<E>(
    counts: &[u32],
    n_tasks: usize,
    starts: &[Vec<Vec<u32>>],
    steps: &[u32],
    max_moves: usize,
    use_idle: bool,
    eval: &Pricer<'_, E>,
) -> Result<Option<SeparableMax>, E>
where
    E: From<Cancelled> + Send,
{
    use rayon::prelude::*;
    cancel::check()?;
    let token = cancel::current();
    // A start equal to an earlier one would climb to the same end, which could not win (the
    // first among equals does): it is climbed once.
    let climbed: Vec<&Vec<Vec<u32>>> = starts
        .iter()
        .enumerate()
        .filter(|&(i, start)| !starts[..i].contains(start) && feasible(counts, n_tasks, start))
        .map(|(_, start)| start)
        .collect();
    let ends = climbed
        .par_iter()
        .map(|&start| {
            cancel::within(token.as_ref(), || {
                climb(counts, start.clone(), steps, max_moves, use_idle, eval)
            })
        })
        .collect::<Result<Vec<_>, E>>()?;
    let mut best: Option<SeparableMax> = None;
    for (total, rows) in ends.into_iter().filter(|(total, _)| total.is_finite()) {
        if best.as_ref().is_none_or(|b| total > b.total) {
            best = Some(SeparableMax {
                total,
                rows,
                exact: false,
            });
        }
    }
    Ok(best)
}

fn feasible(counts: &[u32], n_tasks: usize, rows: &[Vec<u32>]) -> bool {
    rows.len() == n_tasks
        && rows.iter().all(|r| r.len() == counts.len())
        && (0..counts.len())
            .all(|s| rows.iter().map(|r| u64::from(r[s])).sum::<u64>() <= u64::from(counts[s]))
}

/// Per-task prices of the neighbour rows: `give[s][j]` is `f(x - k_j e_s) - f(x)` and
/// `take[s][j]` is `f(x + k_j e_s) - f(x)` (`-inf` where the row would leave the box).
struct Prices {
    value: f64,
    give: Vec<Vec<f64>>,
    take: Vec<Vec<f64>>,
}

fn price<E>(
    m: usize,
    row: &[u32],
    counts: &[u32],
    steps: &[u32],
    eval: &Pricer<'_, E>,
) -> Result<Prices, E> {
    let n_species = counts.len();
    // Batch: the row itself, then per species and step the give and the take rows that exist.
    let mut batch = vec![row.to_vec()];
    let mut slots = Vec::with_capacity(2 * n_species * steps.len());
    for s in 0..n_species {
        for (j, &k) in steps.iter().enumerate() {
            if row[s] >= k {
                let mut r = row.to_vec();
                r[s] -= k;
                slots.push((s, j, false));
                batch.push(r);
            }
            if row[s] + k <= counts[s] {
                let mut r = row.to_vec();
                r[s] += k;
                slots.push((s, j, true));
                batch.push(r);
            }
        }
    }
    let values = eval(m, &batch)?;
    let value = values[0];
    let mut give = vec![vec![f64::NEG_INFINITY; steps.len()]; n_species];
    let mut take = give.clone();
    for (&(s, j, is_take), &v) in slots.iter().zip(&values[1..]) {
        let gain = v - value;
        if is_take {
            take[s][j] = gain;
        } else {
            give[s][j] = gain;
        }
    }
    Ok(Prices { value, give, take })
}

fn climb<E>(
    counts: &[u32],
    mut rows: Vec<Vec<u32>>,
    steps: &[u32],
    max_moves: usize,
    use_idle: bool,
    eval: &Pricer<'_, E>,
) -> Result<(f64, Vec<Vec<u32>>), E>
where
    E: From<Cancelled>,
{
    let n_tasks = rows.len();
    let n_species = counts.len();
    let mut prices = (0..n_tasks)
        .map(|m| price(m, &rows[m], counts, steps, eval))
        .collect::<Result<Vec<_>, E>>()?;
    if prices.iter().any(|p| !p.value.is_finite()) {
        return Ok((f64::NEG_INFINITY, rows));
    }
    // The places robots move between: the tasks, then (index n_tasks) the idle pool.
    let places = if use_idle { n_tasks + 1 } else { n_tasks };
    let mut idle: Vec<u32> = (0..n_species)
        .map(|s| counts[s] - rows.iter().map(|r| r[s]).sum::<u32>())
        .collect();
    for _ in 0..max_moves {
        cancel::check()?;
        // (gain, species, step index, source, destination); index n_tasks is the idle pool.
        let mut best: Option<(f64, usize, usize, usize, usize)> = None;
        for (s, &idle_s) in idle.iter().enumerate() {
            for (j, &k) in steps.iter().enumerate() {
                let give = |a: usize| {
                    if a == n_tasks {
                        if idle_s >= k { 0.0 } else { f64::NEG_INFINITY }
                    } else {
                        prices[a].give[s][j]
                    }
                };
                let take = |b: usize| {
                    if b == n_tasks {
                        0.0
                    } else {
                        prices[b].take[s][j]
                    }
                };
                for a in 0..places {
                    let g = give(a);
                    if g == f64::NEG_INFINITY {
                        continue;
                    }
                    for b in (0..places).filter(|&b| b != a) {
                        let gain = g + take(b);
                        if best.is_none_or(|(bg, ..)| gain > bg) {
                            best = Some((gain, s, j, a, b));
                        }
                    }
                }
            }
        }
        let scale = prices.iter().map(|p| p.value.abs()).sum::<f64>().max(1.0);
        let Some((_, s, j, a, b)) = best.filter(|&(g, ..)| g > 1e-12 * scale) else {
            break;
        };
        let k = steps[j];
        if a == n_tasks {
            idle[s] -= k;
        } else {
            rows[a][s] -= k;
            prices[a] = price(a, &rows[a], counts, steps, eval)?;
        }
        if b == n_tasks {
            idle[s] += k;
        } else {
            rows[b][s] += k;
            prices[b] = price(b, &rows[b], counts, steps, eval)?;
        }
    }
    let total = prices.iter().map(|p| p.value).sum();
    Ok((total, rows))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::best_allocation;

    #[derive(Debug, PartialEq)]
    enum TestError {
        Model,
        Cancelled,
    }

    impl From<Cancelled> for TestError {
        fn from(_: Cancelled) -> Self {
            TestError::Cancelled
        }
    }

    #[test]
    fn a_cancelled_search_returns_the_cancellation() {
        let token = crate::cancel::Cancel::new();
        token.cancel();
        let eval = |_: usize, batch: &[Vec<u32>]| -> Result<Vec<f64>, TestError> {
            Ok(vec![1.0; batch.len()])
        };
        let r = token.scope(|| maximise_separable(&[3, 3], 2, 1_000, || Ok(vec![]), &[1], &eval));
        assert_eq!(r.unwrap_err(), TestError::Cancelled);
        let r = token
            .scope(|| climb_allocation(&[3, 3], 2, &[vec![vec![0, 0]; 2]], &[1], 10, true, &eval));
        assert_eq!(r.unwrap_err(), TestError::Cancelled);
    }

    /// A concave-then-falling separable reward: task m wants about `want[m][s]` of species s.
    fn bump(want: &[Vec<f64>]) -> impl Fn(usize, &[u32]) -> f64 + '_ {
        move |m, row| {
            let d: f64 = row
                .iter()
                .zip(&want[m])
                .map(|(&x, &w)| (f64::from(x) - w).powi(2))
                .sum();
            10.0 * (-d / 8.0).exp()
        }
    }

    #[test]
    fn a_repeated_start_is_climbed_once_with_the_same_end() {
        let counts = [4, 3, 5];
        let want = vec![vec![2.0, 1.0, 3.0], vec![1.5, 2.0, 1.0]];
        let f = bump(&want);
        let calls = std::sync::atomic::AtomicUsize::new(0);
        let eval = |m: usize, batch: &[Vec<u32>]| -> Result<Vec<f64>, TestError> {
            calls.fetch_add(batch.len(), std::sync::atomic::Ordering::Relaxed);
            Ok(batch.iter().map(|r| f(m, r)).collect())
        };
        let run = |starts: &[Vec<Vec<u32>>]| {
            calls.store(0, std::sync::atomic::Ordering::Relaxed);
            let found = climb_allocation(&counts, 2, starts, &[1, 2], 100, true, &eval);
            (
                found.unwrap().unwrap(),
                calls.load(std::sync::atomic::Ordering::Relaxed),
            )
        };
        let a = vec![vec![0, 0, 0], vec![4, 3, 5]];
        let b = vec![vec![1, 1, 1], vec![0, 0, 0]];
        let (once, priced_once) = run(&[a.clone(), b.clone()]);
        let (twice, priced_twice) = run(&[a.clone(), b.clone(), a, b]);
        assert_eq!(once, twice);
        assert_eq!(priced_once, priced_twice);
    }

    #[test]
    fn climbs_to_the_exact_optimum_of_a_smooth_separable_reward() {
        let counts = [4, 3, 5];
        let want = vec![
            vec![2.0, 1.0, 3.0],
            vec![1.5, 2.0, 1.0],
            vec![0.5, 0.0, 2.0],
        ];
        let f = bump(&want);
        let rows = box_rows(&counts);
        let table: Vec<Vec<f64>> = (0..3)
            .map(|m| rows.iter().map(|r| f(m, r)).collect())
            .collect();
        let (exact, _) = best_allocation(&counts, &table, f64::INFINITY).unwrap();
        let calls = std::sync::atomic::AtomicUsize::new(0);
        let eval = |m: usize, batch: &[Vec<u32>]| -> Result<Vec<f64>, TestError> {
            calls.fetch_add(batch.len(), std::sync::atomic::Ordering::Relaxed);
            Ok(batch.iter().map(|r| f(m, r)).collect())
        };
        let empty = vec![vec![0; 3]; 3];
        let SeparableMax {
            total: value,
            rows: found,
            exact: proven,
        } = climb_allocation(&counts, 3, &[empty], &[1, 2], 100, true, &eval)
            .unwrap()
            .unwrap();
        assert!(!proven, "a climb proves nothing");
        assert!((value - exact).abs() < 1e-9, "{value} vs exact {exact}");
        for s in 0..3 {
            assert!(found.iter().map(|r| r[s]).sum::<u32>() <= counts[s]);
        }
        let recomputed: f64 = found.iter().enumerate().map(|(m, r)| f(m, r)).sum();
        assert!((recomputed - value).abs() < 1e-9);
        assert!(
            calls.load(std::sync::atomic::Ordering::Relaxed) < 3 * rows.len(),
            "priced {} rows, the box has {}",
            calls.load(std::sync::atomic::Ordering::Relaxed),
            3 * rows.len()
        );
    }

    #[test]
    fn without_the_idle_pool_every_robot_stays_deployed_and_forbidden_rows_are_never_entered() {
        // The reward wants few robots, so an unrestricted climb would idle some of them.
        let counts = [3, 2];
        let f = |m: usize, r: &[u32]| -> f64 {
            -(f64::from(r[0]) - 0.5 * m as f64).powi(2) - f64::from(r[1]).powi(2)
        };
        // Task 1 may never take more than one robot of species 0 (priced -inf).
        let forbidden = |m: usize, r: &[u32]| m == 1 && r[0] > 1;
        let eval = |m: usize, batch: &[Vec<u32>]| -> Result<Vec<f64>, TestError> {
            Ok(batch
                .iter()
                .map(|r| {
                    if forbidden(m, r) {
                        f64::NEG_INFINITY
                    } else {
                        f(m, r)
                    }
                })
                .collect())
        };
        let start = vec![vec![3, 0], vec![0, 2]];
        let SeparableMax { total, rows, .. } =
            climb_allocation(&counts, 2, &[start], &[1], 100, false, &eval)
                .unwrap()
                .unwrap();
        for s in 0..2 {
            assert_eq!(
                rows.iter().map(|r| r[s]).sum::<u32>(),
                counts[s],
                "{rows:?}"
            );
        }
        assert!(!forbidden(1, &rows[1]), "{rows:?}");
        // The best fully deployed allocation task 1 may take (by enumeration).
        let mut best = f64::NEG_INFINITY;
        for a in 0..=3u32 {
            for b in 0..=2u32 {
                let rows = [vec![a, b], vec![3 - a, 2 - b]];
                if !forbidden(1, &rows[1]) {
                    best = best.max(f(0, &rows[0]) + f(1, &rows[1]));
                }
            }
        }
        assert!((total - best).abs() < 1e-12, "{total} vs {best}");
        // A start with a forbidden row is skipped.
        let bad = vec![vec![0, 0], vec![3, 2]];
        assert_eq!(
            climb_allocation(&counts, 2, &[bad], &[1], 100, false, &eval).unwrap(),
            None
        );
    }

    #[test]
    fn never_worse_than_its_best_start_and_skips_infeasible_starts() {
        let counts = [3, 3];
        let want = vec![vec![3.0, 0.0], vec![0.0, 3.0]];
        let f = bump(&want);
        let eval = |m: usize, batch: &[Vec<u32>]| -> Result<Vec<f64>, TestError> {
            Ok(batch.iter().map(|r| f(m, r)).collect())
        };
        let good = vec![vec![3, 0], vec![0, 3]];
        let infeasible = vec![vec![3, 0], vec![1, 3]];
        let SeparableMax {
            total: value, rows, ..
        } = climb_allocation(
            &counts,
            2,
            &[infeasible.clone(), good.clone()],
            &[1],
            10,
            true,
            &eval,
        )
        .unwrap()
        .unwrap();
        assert_eq!(rows, good);
        assert!((value - 20.0).abs() < 1e-12);
        assert!(
            climb_allocation(&counts, 2, &[infeasible], &[1], 10, true, &eval)
                .unwrap()
                .is_none()
        );
    }

    #[test]
    fn maximise_separable_is_exact_on_small_boxes_and_climbs_on_large_ones() {
        let counts = [4, 3, 5];
        let want = vec![vec![2.0, 1.0, 3.0], vec![1.5, 2.0, 1.0]];
        let f = bump(&want);
        let eval = |m: usize, batch: &[Vec<u32>]| -> Result<Vec<f64>, TestError> {
            Ok(batch.iter().map(|r| f(m, r)).collect())
        };
        let mut started = false;
        let exact = maximise_separable(&counts, 2, 1_000, || Ok(vec![]), &[1], &eval)
            .unwrap()
            .unwrap();
        assert!(exact.exact);
        let climbed = maximise_separable(
            &counts,
            2,
            10,
            || {
                started = true;
                Ok(vec![vec![vec![0; 3]; 2]])
            },
            &[1],
            &eval,
        )
        .unwrap()
        .unwrap();
        assert!(started && !climbed.exact);
        assert!((climbed.total - exact.total).abs() < 1e-9);
    }

    #[test]
    fn errors_from_the_evaluator_propagate() {
        let eval =
            |_: usize, _: &[Vec<u32>]| -> Result<Vec<f64>, TestError> { Err(TestError::Model) };
        let r = climb_allocation(&[1], 1, &[vec![vec![0]]], &[1], 5, true, &eval);
        assert_eq!(r.unwrap_err(), TestError::Model);
    }
}

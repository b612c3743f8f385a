//! Adapter from the GP's objective to the `basin` L-BFGS-B solver (the only file that names
//! `basin`, so the optimiser can be swapped by rewriting this file alone).
//!
//! Owns [`minimize_in_box`]: minimise a smooth `f(theta)` with analytic gradient over a box
//! `lower <= theta <= upper` from one start, with SciPy's L-BFGS-B stopping rules
//! ([`OptimizerSettings`]). Why `basin`: scikit-learn fits hyper-parameters with L-BFGS-B on
//! box bounds in log space; `basin` is a pure-Rust, iteration-faithful port of Nocedal–Zhu's
//! L-BFGS-B 3.0 (the code SciPy wraps), so no Fortran/BLAS is needed and the search path is the
//! one scikit-learn takes; `argmin` offers no bounded quasi-Newton method. The objective may
//! return `+inf` (a soft reject, e.g. a non-positive-definite kernel matrix): the line search
//! backs off. This file must never know about kernels or data, and never panic: a solver
//! error, or a run in which no point had a finite cost, becomes [`OptimizeError::Failed`].
//!
//! Cancellation ([`crate::cancel`]): every objective evaluation first checks the current token;
//! once it is cancelled the objective answers `+inf` without evaluating (so the remaining
//! iterations cost nothing) and the run returns [`OptimizeError::Cancelled`] as soon as `basin`
//! gives control back. When nothing is cancelled the search path is unchanged.

use std::cell::{Cell, RefCell};
use std::convert::Infallible;

use basin::{
    BoxBounds, ConstraintDescription, ConstraintSet, Constraints, ConvergenceTest, CostFunction,
    Executor, FirstOrderState, Gradient, Lbfgsb, Termination,
};

use super::OptimizerSettings;

/// Result of one bounded minimisation.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Minimum {
    /// Best point found (inside the box).
    pub theta: Vec<f64>,
    /// Objective at `theta`.
    pub value: f64,
    /// Solver iterations used.
    pub iterations: u64,
}

/// Why a bounded minimisation gave no minimum.
#[derive(Debug, Clone, PartialEq)]
pub(crate) enum OptimizeError {
    /// The current cancellation token fired (see [`crate::cancel`]).
    Cancelled(crate::cancel::Cancelled),
    /// The solver failed, or no evaluated point had a finite cost.
    Failed(String),
}

/// The objective with its box, in the shape `basin` wants. `f` writes the gradient into the
/// slice when one is given and returns the value.
struct BoxedObjective<'a, F> {
    f: &'a RefCell<F>,
    lower: Vec<f64>,
    upper: Vec<f64>,
    /// Set once an evaluation found the current token cancelled.
    cancelled: &'a Cell<Option<crate::cancel::Cancelled>>,
}

impl<F> BoxedObjective<'_, F>
where
    F: FnMut(&[f64], Option<&mut [f64]>) -> f64,
{
    fn eval(&self, theta: &[f64], grad: Option<&mut [f64]>) -> f64 {
        if self.cancelled.get().is_some() {
            return f64::INFINITY;
        }
        if let Err(c) = crate::cancel::check() {
            self.cancelled.set(Some(c));
            return f64::INFINITY;
        }
        let value = (self.f.borrow_mut())(theta, grad);
        if value.is_nan() { f64::INFINITY } else { value }
    }
}

impl<F> Constraints for BoxedObjective<'_, F> {
    type Set = ConstraintSet<BoxBounds<Vec<f64>>>;
    fn constraints(&self) -> <Self::Set as ConstraintDescription>::Borrowed<'_> {
        ConstraintSet::new().with_bounds(BoxBounds::new(Some(&self.lower), Some(&self.upper)))
    }
}

impl<F> CostFunction for BoxedObjective<'_, F>
where
    F: FnMut(&[f64], Option<&mut [f64]>) -> f64,
{
    type Param = Vec<f64>;
    type Output = f64;
    type Error = Infallible;

    fn cost(&self, theta: &Vec<f64>) -> Result<f64, Infallible> {
        Ok(self.eval(theta, None))
    }
}

impl<F> Gradient for BoxedObjective<'_, F>
where
    F: FnMut(&[f64], Option<&mut [f64]>) -> f64,
{
    type Gradient = Vec<f64>;

    fn gradient(&self, theta: &Vec<f64>) -> Result<Vec<f64>, Infallible> {
        Ok(self.cost_and_gradient(theta)?.1)
    }

    fn cost_and_gradient(&self, theta: &Vec<f64>) -> Result<(f64, Vec<f64>), Infallible> {
        let mut g = vec![0.0; theta.len()];
        let value = self.cost_and_gradient_into(theta, &mut g)?;
        Ok((value, g))
    }

    fn cost_and_gradient_into(
        &self,
        theta: &Vec<f64>,
        gradient: &mut Vec<f64>,
    ) -> Result<f64, Infallible> {
        gradient.resize(theta.len(), 0.0);
        let value = self.eval(theta, Some(gradient));
        if !value.is_finite() || gradient.iter().any(|g| !g.is_finite()) {
            gradient.fill(0.0);
            return Ok(f64::INFINITY);
        }
        Ok(value)
    }
}

/// Components closer than this (absolute, in the optimiser's coordinates) to a bound are
/// snapped onto it before a polishing run.
const SNAP_TOLERANCE: f64 = 1e-9;

/// Maximum number of polishing runs after the first one.
const MAX_POLISH_RUNS: usize = 3;

/// Minimise `f` over `lower <= theta <= upper` from `start` (projected into the box first).
///
/// `basin` forms an accepted iterate that hits a bound as `x + stp * d`, shrunk by a few ulps
/// so it stays feasible, where the Fortran code may land on (or round past) the bound. A
/// variable left a few ulps inside its bound caps the next step length at 1, so the line
/// search cannot extrapolate and L-BFGS-B may stop early on its cost-reduction test where
/// SciPy continues. So when a run stops on that test with some variable at or next to a
/// bound, the result is polished: such variables are snapped onto the bound and the solver
/// is restarted from there, keeping any improvement (at most [`MAX_POLISH_RUNS`] times).
pub(crate) fn minimize_in_box<F>(
    f: F,
    start: &[f64],
    lower: &[f64],
    upper: &[f64],
    settings: &OptimizerSettings,
) -> Result<Minimum, OptimizeError>
where
    F: FnMut(&[f64], Option<&mut [f64]>) -> f64,
{
    crate::cancel::check().map_err(OptimizeError::Cancelled)?;
    let f = RefCell::new(f);
    let x0: Vec<f64> = start
        .iter()
        .zip(lower.iter().zip(upper))
        .map(|(&v, (&lo, &hi))| v.clamp(lo, hi))
        .collect();
    let (mut best, mut cost_stop) = run_once(&f, lower, upper, x0, settings)?;
    for _ in 0..MAX_POLISH_RUNS {
        let mut near_bound = false;
        let snapped: Vec<f64> = best
            .theta
            .iter()
            .zip(lower.iter().zip(upper))
            .map(|(&v, (&lo, &hi))| {
                if (v - lo).abs() <= SNAP_TOLERANCE {
                    near_bound = true;
                    lo
                } else if (hi - v).abs() <= SNAP_TOLERANCE {
                    near_bound = true;
                    hi
                } else {
                    v
                }
            })
            .collect();
        if !(cost_stop && near_bound) {
            break;
        }
        let (again, again_cost_stop) = match run_once(&f, lower, upper, snapped, settings) {
            Ok(run) => run,
            Err(OptimizeError::Failed(_)) => break,
            Err(cancelled) => return Err(cancelled),
        };
        let improved = again.value < best.value;
        if again.value <= best.value {
            best = Minimum {
                iterations: best.iterations + again.iterations,
                ..again
            };
            cost_stop = again_cost_stop;
        }
        if !improved {
            break;
        }
    }
    Ok(best)
}

/// One L-BFGS-B run; also says whether it stopped on the relative cost-reduction test.
/// Never reads a `basin` accessor that can panic: the incumbent is taken from the final state
/// as an `Option`, and a run without a finite-cost incumbent is an error.
fn run_once<F>(
    f: &RefCell<F>,
    lower: &[f64],
    upper: &[f64],
    x0: Vec<f64>,
    settings: &OptimizerSettings,
) -> Result<(Minimum, bool), OptimizeError>
where
    F: FnMut(&[f64], Option<&mut [f64]>) -> f64,
{
    let cancelled = Cell::new(None);
    let problem = BoxedObjective {
        f,
        lower: lower.to_vec(),
        upper: upper.to_vec(),
        cancelled: &cancelled,
    };
    let solver = Lbfgsb::new()
        .with_m_capacity(settings.memory)
        .with_absolute_projected_gradient_tolerance(settings.projected_gradient_tolerance)
        .with_relative_cost_reduction_tolerance(settings.relative_cost_reduction_tolerance);
    let result = Executor::new(problem, solver, FirstOrderState::new(x0))
        .max_iter(settings.max_iterations)
        .run();
    if let Some(c) = cancelled.get() {
        return Err(OptimizeError::Cancelled(c));
    }
    let result = result.map_err(|e| OptimizeError::Failed(e.to_string()))?;
    let cost_stop = match &result.report.termination {
        Termination::Converged(c) => c
            .criteria()
            .iter()
            .all(|k| k.test == ConvergenceTest::RelativeCostReduction),
        _ => false,
    };
    let iterations = result.iter();
    let state = result.into_state();
    let Some((theta, value)) = state.best().filter(|(_, v)| v.is_finite()) else {
        return Err(OptimizeError::Failed(
            "no evaluated point had a finite objective".into(),
        ));
    };
    let minimum = Minimum {
        theta: theta.clone(),
        value,
        iterations,
    };
    Ok((minimum, cost_stop))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quadratic(target: [f64; 2]) -> impl FnMut(&[f64], Option<&mut [f64]>) -> f64 {
        move |x, g| {
            if let Some(g) = g {
                g[0] = 2.0 * (x[0] - target[0]);
                g[1] = 20.0 * (x[1] - target[1]);
            }
            (x[0] - target[0]).powi(2) + 10.0 * (x[1] - target[1]).powi(2)
        }
    }

    #[test]
    fn interior_minimum() {
        let m = minimize_in_box(
            quadratic([0.5, -0.25]),
            &[3.0, 3.0],
            &[-5.0, -5.0],
            &[5.0, 5.0],
            &OptimizerSettings::default(),
        )
        .unwrap();
        assert!((m.theta[0] - 0.5).abs() < 1e-5);
        assert!((m.theta[1] + 0.25).abs() < 1e-5);
        assert!(m.value < 1e-9);
    }

    #[test]
    fn active_bound_and_projected_start() {
        // Minimum outside the box in x1: solution sits on the upper bound; the start is
        // outside the box and must be projected.
        let m = minimize_in_box(
            quadratic([0.0, 9.0]),
            &[10.0, -10.0],
            &[-1.0, -1.0],
            &[1.0, 1.0],
            &OptimizerSettings::default(),
        )
        .unwrap();
        assert!(m.theta[0].abs() < 1e-5);
        assert_eq!(m.theta[1], 1.0);
    }

    #[test]
    fn infinite_regions_are_avoided() {
        // +inf (soft reject) for x > 0.5; minimum of the finite part at the edge.
        let f = |x: &[f64], g: Option<&mut [f64]>| {
            if x[0] > 0.5 {
                return f64::INFINITY;
            }
            if let Some(g) = g {
                g[0] = 2.0 * (x[0] - 2.0);
            }
            (x[0] - 2.0).powi(2)
        };
        let m = minimize_in_box(f, &[0.0], &[-3.0], &[3.0], &OptimizerSettings::default()).unwrap();
        assert!(m.value.is_finite());
        assert!(m.theta[0] <= 0.5);
    }

    #[test]
    fn no_finite_cost_is_an_error_not_a_panic() {
        for bad in [f64::INFINITY, f64::NAN] {
            let f = move |_: &[f64], _: Option<&mut [f64]>| bad;
            let r = minimize_in_box(f, &[0.0], &[-1.0], &[1.0], &OptimizerSettings::default());
            assert!(matches!(r, Err(OptimizeError::Failed(_))), "{r:?}");
        }
    }

    #[test]
    fn a_cancelled_token_stops_the_run() {
        let token = crate::cancel::Cancel::new();
        token.cancel();
        let r = token.scope(|| {
            minimize_in_box(
                quadratic([0.5, -0.25]),
                &[3.0, 3.0],
                &[-5.0, -5.0],
                &[5.0, 5.0],
                &OptimizerSettings::default(),
            )
        });
        assert_eq!(
            r,
            Err(OptimizeError::Cancelled(
                crate::cancel::Cancelled::Requested
            ))
        );
    }
}

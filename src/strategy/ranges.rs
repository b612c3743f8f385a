//! The documented range of every numeric strategy option, and the checks that enforce them.
//!
//! Every constant here is one row of the option table in the README: a closed range `[lo, hi]`
//! (or a half-open one where the formula needs it) chosen so that the defaults and every
//! sensible tuning pass while absurd values (a million restarts, `beta_scale = 1e308`, ...) are
//! refused with the option's full field name (`strategy_options.maps.gp.restarts`) and the
//! allowed range. Inverted or non-positive bounds are a field error too. Size limits that depend
//! on the mission's shape (coarse sets, lattices, CMTAB's set-up work) live in
//! [`super::StrategySpec::check`] and [`super::StrategySpec::check_team`]; this file only knows
//! single numbers. It must never decide anything but "accept" or "refuse with a reason".

use crate::gp::{Bounds, GpConfig};
use crate::model::{MapConfig, RefitSchedule};

/// A field error: (field name, reason).
pub type FieldError = (String, String);

/// Inclusive range of a real option.
#[derive(Debug, Clone, Copy)]
pub struct RealRange {
    pub lo: f64,
    pub hi: f64,
    /// The lower end is excluded (`(lo, hi]`).
    pub open_lo: bool,
    /// The upper end is excluded (`[lo, hi)`).
    pub open_hi: bool,
}

impl RealRange {
    pub const fn closed(lo: f64, hi: f64) -> Self {
        Self {
            lo,
            hi,
            open_lo: false,
            open_hi: false,
        }
    }
    pub const fn open(lo: f64, hi: f64) -> Self {
        Self {
            lo,
            hi,
            open_lo: true,
            open_hi: true,
        }
    }
    pub const fn open_lo(lo: f64, hi: f64) -> Self {
        Self {
            lo,
            hi,
            open_lo: true,
            open_hi: false,
        }
    }

    pub fn contains(&self, v: f64) -> bool {
        v.is_finite()
            && (if self.open_lo {
                v > self.lo
            } else {
                v >= self.lo
            })
            && (if self.open_hi {
                v < self.hi
            } else {
                v <= self.hi
            })
    }

    /// `[1e-5, 1e5]`, `(0, 1)` and the like.
    pub fn describe(&self) -> String {
        format!(
            "{}{}, {}{}",
            if self.open_lo { "(" } else { "[" },
            fmt_num(self.lo),
            fmt_num(self.hi),
            if self.open_hi { ")" } else { "]" }
        )
    }
}

fn fmt_num(v: f64) -> String {
    if v != 0.0 && (v.abs() >= 1e4 || v.abs() < 1e-2) {
        format!("{v:e}")
    } else {
        format!("{v}")
    }
}

/// Inclusive range of an integer option.
#[derive(Debug, Clone, Copy)]
pub struct IntRange {
    pub lo: u64,
    pub hi: u64,
}

impl IntRange {
    pub const fn new(lo: u64, hi: u64) -> Self {
        Self { lo, hi }
    }
    pub fn describe(&self) -> String {
        format!("{}..={}", self.lo, self.hi)
    }
}

// --- GP (`maps.gp`) -----------------------------------------------------------------------

/// Signal variance `c` (initial value and both bounds; normalised-reward units).
pub const GP_SIGNAL_VARIANCE: RealRange = RealRange::closed(1e-8, 1e8);
/// Length scale (initial value and both bounds; inputs are shares of the team's totals, in
/// `[0, 1]`).
pub const GP_LENGTH_SCALE: RealRange = RealRange::closed(1e-4, 1e4);
/// White-noise variance (initial value and both bounds; normalised-reward units).
pub const GP_NOISE_VARIANCE: RealRange = RealRange::closed(1e-10, 1e4);
/// Extra optimiser starts per fit.
pub const GP_RESTARTS: IntRange = IntRange::new(0, 50);
/// scikit-learn's `alpha`, added to the kernel diagonal.
pub const GP_ALPHA: RealRange = RealRange::closed(0.0, 1.0);
/// Largest jitter tried when a factorisation fails.
pub const GP_MAX_JITTER: RealRange = RealRange::closed(0.0, 1.0);
/// L-BFGS-B projected-gradient tolerance (SciPy `gtol`).
pub const GP_GRADIENT_TOLERANCE: RealRange = RealRange::closed(0.0, 1.0);
/// L-BFGS-B relative cost-reduction tolerance (SciPy `ftol`).
pub const GP_COST_TOLERANCE: RealRange = RealRange::closed(0.0, 1.0);
/// L-BFGS-B iterations per start (SciPy `maxiter`).
pub const GP_MAX_ITERATIONS: IntRange = IntRange::new(1, 100_000);
/// L-BFGS memory (SciPy `maxcor`).
pub const GP_MEMORY: IntRange = IntRange::new(1, 100);

// --- Refit schedule (`maps.refit`) ---------------------------------------------------------

/// Refit after every observation up to this many observations per task.
pub const REFIT_DENSE_UNTIL: IntRange = IntRange::new(0, 1_000);
/// Then refit every this many observations.
pub const REFIT_EVERY: IntRange = IntRange::new(1, 1_000_000);
/// Observations a hyper-parameter fit uses (each likelihood evaluation is cubic in it).
pub const REFIT_MAX_FIT_POINTS: IntRange = IntRange::new(2, 500);

// --- Shared by the zooming strategies and FD ----------------------------------------------

/// `delta` of a confidence schedule (`beta`, `beta_t`).
pub const DELTA: RealRange = RealRange::open(0.0, 1.0);
/// `d` of the reference `beta` schedule (it takes `ln(4 d / delta)`).
pub const BETA_D: RealRange = RealRange::closed(0.5, 100.0);
/// Weights of the index terms (`beta_weight`, `radius_weight`).
pub const WEIGHT: RealRange = RealRange::closed(0.0, 1e3);
/// Radius of a never-pulled ball.
pub const INITIAL_RADIUS: RealRange = RealRange::open_lo(0.0, 1.0);
/// The `1/100` inside the zooming radius formula.
pub const RADIUS_SCALE: RealRange = RealRange::open_lo(0.0, 1.0);
/// Radius that ends the zooming loop (CMTAB) or freezes the balls (IA).
pub const RADIUS_LIMIT: RealRange = RealRange::closed(1e-3, 1.0);
/// Coarse intervals per trait axis (CMTAB, US, IA); the set sizes are checked separately.
pub const COARSE_INTERVALS: IntRange = IntRange::new(1, 100);
/// The exploration multiplier `K` of FD and IA is drawn from `1..=max_multiplier`.
pub const MAX_MULTIPLIER: IntRange = IntRange::new(1, 100);

// --- CMTAB ---------------------------------------------------------------------------------

/// Lattice step of CMTAB's neighbourhood points.
pub const LATTICE_STEP: RealRange = RealRange::closed(1e-3, 0.5);
/// First box scale of the final phase.
pub const FINAL_BOX_START: RealRange = RealRange::open_lo(0.0, 1e3);
/// Box scale increment of the final phase.
pub const FINAL_BOX_STEP: RealRange = RealRange::closed(1e-2, 1e3);
/// Most box-widening rounds the final phase may need (`(1 / radius_limit - start) / step`).
pub const FINAL_BOX_ROUNDS: f64 = 1e4;
/// Candidate allocations of the final phase.
pub const FINAL_MAX_CANDIDATES: IntRange = IntRange::new(1, 1_000_000);

// --- allocation-ucb ------------------------------------------------------------------------

/// Uniform random trials before the model is trusted.
pub const INITIAL_RANDOM: IntRange = IntRange::new(0, 100_000);
/// Observations counted by `early_beta.until`, `early_beta.taper`, `sweep.after` and `sweep.until`.
pub const EARLY_TRIALS: IntRange = IntRange::new(0, 100_000);
/// Multiplier of Srinivas et al.'s `beta_t`.
pub const BETA_SCALE: RealRange = RealRange::closed(0.0, 1e3);
/// `random_beta.shape`: the Gamma draw's shape (its variance is the inverse).
pub const RANDOM_BETA_SHAPE: RealRange = RealRange::closed(0.1, 1e3);
/// Largest per-task species box searched exactly.
pub const MAX_ROWS: IntRange = IntRange::new(1, 1_000_000);
/// Robots moved at once by one transfer-search move.
pub const TRANSFER_STEP: IntRange = IntRange::new(1, 1_000_000);
/// How many move sizes `transfer_steps` may list.
pub const TRANSFER_STEPS_LEN: IntRange = IntRange::new(1, 16);
/// Random starts of the transfer search.
pub const RANDOM_STARTS: IntRange = IntRange::new(0, 1_000);
/// One UCB proposal in `sweep.every` is a sweep.
pub const SWEEP_EVERY: IntRange = IntRange::new(1, 100_000);
/// `sweep.max_coverage`: a share of a task's species box.
pub const SWEEP_MAX_COVERAGE: RealRange = RealRange::closed(0.0, 1.0);
/// `sweep.reference_tasks`: the number of tasks `sweep.every` is meant for.
pub const SWEEP_REFERENCE_TASKS: IntRange = IntRange::new(1, 1_000);
/// Random allocations scored per trial of the space-filling start.
pub const SPREAD_CANDIDATES: IntRange = IntRange::new(1, 256);

// --- FD ------------------------------------------------------------------------------------

/// Lattice step of FD's fixed discretisation of `[0, 1)`.
pub const FD_STEP: RealRange = RealRange::closed(1e-2, 0.5);

/// `Err` naming `field` unless `v` lies in `range`.
pub fn real(field: &str, v: f64, range: RealRange) -> Result<(), FieldError> {
    if range.contains(v) {
        Ok(())
    } else {
        Err((
            format!("strategy_options.{field}"),
            format!("must be a number in {}, got {v}", range.describe()),
        ))
    }
}

/// `Err` naming `field` unless `v` lies in `range`.
pub fn int(field: &str, v: u64, range: IntRange) -> Result<(), FieldError> {
    if (range.lo..=range.hi).contains(&v) {
        Ok(())
    } else {
        Err((
            format!("strategy_options.{field}"),
            format!("must be an integer in {}, got {v}", range.describe()),
        ))
    }
}

/// A box of a positive hyper-parameter: both ends in `range`, `lower <= upper`.
fn bounds(field: &str, b: &Bounds, range: RealRange) -> Result<(), FieldError> {
    let field_name = format!("strategy_options.{field}");
    if !(range.contains(b.lower) && range.contains(b.upper)) {
        return Err((
            field_name,
            format!(
                "lower and upper must lie in {}, got lower {} and upper {}",
                range.describe(),
                b.lower,
                b.upper
            ),
        ));
    }
    if b.lower > b.upper {
        return Err((
            field_name,
            format!("lower ({}) must not exceed upper ({})", b.lower, b.upper),
        ));
    }
    Ok(())
}

/// Every number of a GP configuration (`prefix` is e.g. `maps.gp`).
pub fn gp(prefix: &str, g: &GpConfig) -> Result<(), FieldError> {
    let f = |name: &str| format!("{prefix}.{name}");
    real(&f("signal_variance"), g.signal_variance, GP_SIGNAL_VARIANCE)?;
    bounds(
        &f("signal_variance_bounds"),
        &g.signal_variance_bounds,
        GP_SIGNAL_VARIANCE,
    )?;
    real(&f("length_scale"), g.length_scale, GP_LENGTH_SCALE)?;
    bounds(
        &f("length_scale_bounds"),
        &g.length_scale_bounds,
        GP_LENGTH_SCALE,
    )?;
    real(&f("noise_variance"), g.noise_variance, GP_NOISE_VARIANCE)?;
    bounds(
        &f("noise_variance_bounds"),
        &g.noise_variance_bounds,
        GP_NOISE_VARIANCE,
    )?;
    int(&f("restarts"), g.restarts as u64, GP_RESTARTS)?;
    real(&f("alpha"), g.alpha, GP_ALPHA)?;
    real(&f("max_jitter"), g.max_jitter, GP_MAX_JITTER)?;
    let o = &g.optimizer;
    real(
        &f("optimizer.projected_gradient_tolerance"),
        o.projected_gradient_tolerance,
        GP_GRADIENT_TOLERANCE,
    )?;
    real(
        &f("optimizer.relative_cost_reduction_tolerance"),
        o.relative_cost_reduction_tolerance,
        GP_COST_TOLERANCE,
    )?;
    int(
        &f("optimizer.max_iterations"),
        o.max_iterations,
        GP_MAX_ITERATIONS,
    )?;
    int(&f("optimizer.memory"), o.memory as u64, GP_MEMORY)?;
    // Anything the GP itself refuses (belt and braces: the ranges above imply validity).
    g.validate()
        .map_err(|e| (format!("strategy_options.{prefix}"), e.to_string()))
}

/// Every number of a refit schedule (`prefix` is e.g. `maps.refit`).
pub fn refit(prefix: &str, r: &RefitSchedule) -> Result<(), FieldError> {
    let f = |name: &str| format!("{prefix}.{name}");
    int(&f("dense_until"), r.dense_until as u64, REFIT_DENSE_UNTIL)?;
    int(&f("every"), r.every as u64, REFIT_EVERY)?;
    int(
        &f("max_fit_points"),
        r.max_fit_points as u64,
        REFIT_MAX_FIT_POINTS,
    )
}

/// Every number of a map configuration (under `maps`).
pub fn maps(m: &MapConfig) -> Result<(), FieldError> {
    gp("maps.gp", &m.gp)?;
    if let Some(misfit) = &m.misfit_refit {
        real(
            "maps.misfit_refit.noise_variance",
            misfit.noise_variance,
            GP_NOISE_VARIANCE,
        )?;
        real(
            "maps.misfit_refit.length_scale_floor",
            misfit.length_scale_floor,
            GP_LENGTH_SCALE,
        )?;
    }
    refit("maps.refit", &m.refit)
}

/// The rows of the option table (option, range), for the README.
pub fn table() -> Vec<(&'static str, String)> {
    vec![
        (
            "maps.gp.signal_variance, maps.gp.signal_variance_bounds.{lower,upper}",
            GP_SIGNAL_VARIANCE.describe(),
        ),
        (
            "maps.gp.length_scale, maps.gp.length_scale_bounds.{lower,upper}",
            GP_LENGTH_SCALE.describe(),
        ),
        (
            "maps.gp.noise_variance, maps.gp.noise_variance_bounds.{lower,upper}",
            GP_NOISE_VARIANCE.describe(),
        ),
        ("maps.gp.restarts", GP_RESTARTS.describe()),
        ("maps.gp.alpha", GP_ALPHA.describe()),
        ("maps.gp.max_jitter", GP_MAX_JITTER.describe()),
        (
            "maps.gp.optimizer.projected_gradient_tolerance",
            GP_GRADIENT_TOLERANCE.describe(),
        ),
        (
            "maps.gp.optimizer.relative_cost_reduction_tolerance",
            GP_COST_TOLERANCE.describe(),
        ),
        (
            "maps.gp.optimizer.max_iterations",
            GP_MAX_ITERATIONS.describe(),
        ),
        ("maps.gp.optimizer.memory", GP_MEMORY.describe()),
        (
            "maps.misfit_refit.noise_variance",
            GP_NOISE_VARIANCE.describe(),
        ),
        (
            "maps.misfit_refit.length_scale_floor",
            GP_LENGTH_SCALE.describe(),
        ),
        ("maps.refit.dense_until", REFIT_DENSE_UNTIL.describe()),
        ("maps.refit.every", REFIT_EVERY.describe()),
        ("maps.refit.max_fit_points", REFIT_MAX_FIT_POINTS.describe()),
        ("delta (cmtab, allocation-ucb, fd, ia)", DELTA.describe()),
        ("beta_d (cmtab, fd, ia)", BETA_D.describe()),
        ("beta_weight, radius_weight (cmtab, ia)", WEIGHT.describe()),
        ("initial_radius (cmtab, ia)", INITIAL_RADIUS.describe()),
        ("radius_scale (cmtab, ia)", RADIUS_SCALE.describe()),
        ("radius_limit (cmtab, ia)", RADIUS_LIMIT.describe()),
        (
            "coarse_intervals (cmtab, us, ia)",
            COARSE_INTERVALS.describe(),
        ),
        ("max_multiplier (fd, ia)", MAX_MULTIPLIER.describe()),
        ("lattice_step (cmtab)", LATTICE_STEP.describe()),
        ("final_box_start (cmtab)", FINAL_BOX_START.describe()),
        ("final_box_step (cmtab)", FINAL_BOX_STEP.describe()),
        (
            "final_max_candidates (cmtab)",
            FINAL_MAX_CANDIDATES.describe(),
        ),
        ("initial_random (allocation-ucb)", INITIAL_RANDOM.describe()),
        (
            "initial_random_with_prior (allocation-ucb)",
            INITIAL_RANDOM.describe(),
        ),
        ("beta_scale (allocation-ucb)", BETA_SCALE.describe()),
        (
            "random_beta.shape (allocation-ucb)",
            RANDOM_BETA_SHAPE.describe(),
        ),
        (
            "misfit_beta.noise_variance (allocation-ucb)",
            GP_NOISE_VARIANCE.describe(),
        ),
        (
            "misfit_beta.beta_scale (allocation-ucb)",
            BETA_SCALE.describe(),
        ),
        (
            "misfit_beta.after (allocation-ucb)",
            INITIAL_RANDOM.describe(),
        ),
        (
            "early_beta.beta_scale (allocation-ucb)",
            BETA_SCALE.describe(),
        ),
        (
            "early_beta.until, early_beta.taper (allocation-ucb)",
            EARLY_TRIALS.describe(),
        ),
        ("sweep.every (allocation-ucb)", SWEEP_EVERY.describe()),
        (
            "sweep.after, sweep.until (allocation-ucb)",
            EARLY_TRIALS.describe(),
        ),
        ("sweep.beta_scale (allocation-ucb)", BETA_SCALE.describe()),
        (
            "sweep.noise_variance (allocation-ucb)",
            GP_NOISE_VARIANCE.describe(),
        ),
        (
            "sweep.max_coverage (allocation-ucb)",
            SWEEP_MAX_COVERAGE.describe(),
        ),
        (
            "sweep.reference_tasks (allocation-ucb)",
            SWEEP_REFERENCE_TASKS.describe(),
        ),
        ("max_rows (allocation-ucb)", MAX_ROWS.describe()),
        (
            "transfer_steps (allocation-ucb): each entry; number of entries",
            format!(
                "{}; {}",
                TRANSFER_STEP.describe(),
                TRANSFER_STEPS_LEN.describe()
            ),
        ),
        ("random_starts (allocation-ucb)", RANDOM_STARTS.describe()),
        (
            "initial_spread.candidates (allocation-ucb)",
            SPREAD_CANDIDATES.describe(),
        ),
        ("step (fd)", FD_STEP.describe()),
    ]
}

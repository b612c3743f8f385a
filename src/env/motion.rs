//! Robot motion as the Robotarium simulates it: unicycles driven through a point ahead of them,
//! a P-controller towards a goal, and the single-integrator barrier certificate that keeps
//! robots apart.
//!
//! One control step of one robot, with pose `(x, y, theta)`:
//!
//! 1. the controlled point `p = (x, y) + l (cos theta, sin theta)`, `l = 0.05 m`;
//! 2. the P-controller `u = k (goal - p)`, scaled down to `|u| <= limit`;
//! 3. the barrier certificate, over all robots of the task at once: `u'` minimises
//!    `sum_i |u'_i - u_i|^2` subject to, for every pair, `-2 e_ij . (u'_i - u'_j) <= gamma h_ij^3`
//!    with `e_ij = p_i - p_j`, `h_ij = |e_ij|^2 - 0.17^2`, `gamma = 100` (inputs first scaled to
//!    `|u| <= 0.2`);
//! 4. the unicycle map `v = cos theta u'_x + sin theta u'_y`,
//!    `w = (-sin theta u'_x + cos theta u'_y) / l` capped at `+-pi`, then `v` capped at the
//!    robot's speed trait (forward only) and the Robotarium's limits `|v| <= 0.2`,
//!    `|w| <= 3.636`;
//! 5. Euler integration over `dt = 0.033 s`, the heading wrapped to `(-pi, pi]`, and the arena's
//!    walls: a position that would leave the arena stays on its edge.
//!
//! The barrier QP is solved exactly: `u` itself when it is already safe; otherwise by
//! Hildreth's dual coordinate ascent (the projection onto an intersection of half-planes) from
//! the previous step's multipliers (a warm start), finished after sweeps 1, 2, 4, 8, ... by an
//! active-set solve whose KKT conditions are checked before it is taken; the sweeps alone stop
//! once one moves no input by more than 1e-12 m/s, or after [`MAX_SWEEPS`]. The constraints are
//! always feasible (spreading every robot away from the others fast enough satisfies them), so
//! the ascent converges. The straightforward baseline solves the same QP by clarabel every step
//! ([`Avoidance::BarrierClarabel`]); a test checks that both agree to 1e-4 m/s (clarabel's
//! tolerance) and that Hildreth's answer is feasible and never costlier.
//!
//! Nothing here draws random numbers or allocates per step once its buffers have grown.

use std::f64::consts::PI;

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SolverStatus, SupportedConeT,
};
use serde::{Deserialize, Serialize};

use super::EnvError;
use super::geometry::{Point, Rect};

/// Time step, seconds.
pub const DT: f64 = 0.033;
/// Distance of the controlled point ahead of the robot, metres.
pub const PROJECTION_DISTANCE: f64 = 0.05;
/// A robot has arrived when its controlled point is nearer its goal than this, metres.
pub const ARRIVAL_RADIUS: f64 = 0.1;
/// Safety distance of the barrier certificate, metres.
pub const SAFETY_RADIUS: f64 = 0.17;
/// Gain of the barrier certificate.
pub const BARRIER_GAIN: f64 = 100.0;
/// The barrier certificate scales its inputs to at most this speed first, m/s.
pub const BARRIER_INPUT_LIMIT: f64 = 0.2;
/// The unicycle map's cap on the angular speed, rad/s.
pub const MAP_ANGULAR_LIMIT: f64 = PI;
/// The Robotarium's linear speed limit, m/s.
pub const MAX_LINEAR_SPEED: f64 = 0.2;
/// The Robotarium's angular speed limit, `2 (0.016 / 0.11) (0.2 / 0.016)` rad/s.
pub const MAX_ANGULAR_SPEED: f64 = 2.0 * (0.016 / 0.11) * (0.2 / 0.016);
/// Most sweeps of Hildreth's method in one step.
pub const MAX_SWEEPS: usize = 5000;
/// Hildreth's method stops after a sweep that moved no input by more than this, m/s.
pub const SWEEP_TOLERANCE: f64 = 1e-12;
/// Largest active set the exact finish solves directly.
pub const MAX_POLISHED: usize = 64;

/// How robots of one task avoid each other.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Avoidance {
    /// No avoidance: robots pass through each other.
    None,
    /// The barrier certificate, solved by Hildreth's method (exact, fast).
    #[default]
    Barrier,
    /// The barrier certificate, one clarabel QP per step (the straightforward baseline).
    BarrierClarabel,
}

impl Avoidance {
    pub fn name(self) -> &'static str {
        match self {
            Avoidance::None => "none",
            Avoidance::Barrier => "barrier",
            Avoidance::BarrierClarabel => "barrier-clarabel",
        }
    }
}

/// A unicycle's pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
}

impl Pose {
    pub fn position(&self) -> Point {
        Point::new(self.x, self.y)
    }

    /// The controlled point ahead of the robot.
    pub fn point(&self) -> Point {
        Point::new(
            self.x + PROJECTION_DISTANCE * self.theta.cos(),
            self.y + PROJECTION_DISTANCE * self.theta.sin(),
        )
    }

    /// Steps the unicycle whose controlled point is to move at `u` for one `DT` (items 4-5 of
    /// the module documentation), forward speed capped at `speed_cap`, inside `arena`.
    pub fn drive(&mut self, u: Point, speed_cap: f64, arena: &Rect) {
        let (s, c) = self.theta.sin_cos();
        let mut v = c * u.x + s * u.y;
        let mut w = ((-s * u.x + c * u.y) / PROJECTION_DISTANCE)
            .clamp(-MAP_ANGULAR_LIMIT, MAP_ANGULAR_LIMIT);
        if v > speed_cap {
            v = speed_cap;
        }
        v = v.clamp(-MAX_LINEAR_SPEED, MAX_LINEAR_SPEED);
        w = w.clamp(-MAX_ANGULAR_SPEED, MAX_ANGULAR_SPEED);
        let next = arena.clamp(Point::new(self.x + DT * v * c, self.y + DT * v * s));
        self.x = next.x;
        self.y = next.y;
        let theta = self.theta + DT * w;
        self.theta = theta.sin().atan2(theta.cos());
    }
}

/// Solves the `n x n` system `a x = b` (row-major `a`) by Gaussian elimination with partial
/// pivoting, `x` into `b`; false when it is singular.
fn solve_in_place(a: &mut [f64], b: &mut [f64], n: usize) -> bool {
    let scale = a.iter().fold(f64::MIN_POSITIVE, |m, v| m.max(v.abs()));
    for col in 0..n {
        let pivot = (col..n)
            .max_by(|&r, &s| a[r * n + col].abs().total_cmp(&a[s * n + col].abs()))
            .unwrap_or(col);
        if a[pivot * n + col].abs() <= 1e-13 * scale {
            return false;
        }
        if pivot != col {
            for c in 0..n {
                a.swap(pivot * n + c, col * n + c);
            }
            b.swap(pivot, col);
        }
        for r in col + 1..n {
            let f = a[r * n + col] / a[col * n + col];
            if f != 0.0 {
                for c in col..n {
                    a[r * n + c] -= f * a[col * n + c];
                }
                b[r] -= f * b[col];
            }
        }
    }
    for r in (0..n).rev() {
        let mut v = b[r];
        for c in r + 1..n {
            v -= a[r * n + c] * b[c];
        }
        b[r] = v / a[r * n + r];
    }
    b.iter().all(|v| v.is_finite())
}

/// The P-controller: `gain (goal - p)` scaled down to `|u| <= limit`.
pub fn p_control(p: Point, goal: Point, gain: f64, limit: f64) -> Point {
    let u = (goal - p).scale(gain);
    let norm = u.norm();
    if norm > limit {
        u.scale(limit / norm)
    } else {
        u
    }
}

/// One pairwise constraint `-2 e . (u'_i - u'_j) <= b`.
#[derive(Debug, Clone, Copy)]
struct Pair {
    i: usize,
    j: usize,
    e: Point,
    b: f64,
}

/// What the barrier certificate did over an episode.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BarrierStats {
    /// Steps at which the controller's inputs were unsafe and had to be changed.
    pub active_steps: usize,
    /// Sweeps of Hildreth's method in all.
    pub sweeps: usize,
    /// Steps at which it stopped at [`MAX_SWEEPS`].
    pub capped: usize,
}

/// The barrier certificate's work buffers.
#[derive(Debug, Default)]
pub struct Barrier {
    pairs: Vec<Pair>,
    lambda: Vec<f64>,
    /// The inputs before the certificate, and the exact finish's work space.
    nominal: Vec<Point>,
    candidate: Vec<Point>,
    active: Vec<usize>,
    gram: Vec<f64>,
    rhs: Vec<f64>,
    pub stats: BarrierStats,
}

impl Barrier {
    /// Replaces the inputs `u` of the robots whose controlled points are `points` by the
    /// barrier certificate's (item 3 of the module documentation).
    pub fn filter(
        &mut self,
        points: &[Point],
        u: &mut [Point],
        method: Avoidance,
    ) -> Result<(), EnvError> {
        if method == Avoidance::None || points.len() < 2 {
            return Ok(());
        }
        for v in u.iter_mut() {
            let norm = v.norm();
            if norm > BARRIER_INPUT_LIMIT {
                *v = v.scale(BARRIER_INPUT_LIMIT / norm);
            }
        }
        self.pairs.clear();
        let mut safe = true;
        for i in 0..points.len() {
            for j in i + 1..points.len() {
                let e = points[i] - points[j];
                let h = e.norm2() - SAFETY_RADIUS * SAFETY_RADIUS;
                let b = BARRIER_GAIN * h * h * h;
                safe &= -2.0 * e.dot(u[i] - u[j]) <= b;
                self.pairs.push(Pair { i, j, e, b });
            }
        }
        match method {
            Avoidance::None => Ok(()),
            Avoidance::Barrier if safe => {
                // The optimum is `u` itself, with no multiplier.
                self.lambda.clear();
                Ok(())
            }
            Avoidance::Barrier => {
                self.stats.active_steps += 1;
                self.hildreth(u);
                Ok(())
            }
            Avoidance::BarrierClarabel => {
                if !safe {
                    self.stats.active_steps += 1;
                }
                self.clarabel(u)
            }
        }
    }

    /// Hildreth's method: `u' = u - sum_k lambda_k a_k`, one constraint at a time,
    /// `lambda_k <- max(0, lambda_k + (a_k . u' - b_k) / |a_k|^2)`, from the previous step's
    /// multipliers (the same pairs, in the same order, when the number of robots is the same):
    /// any `lambda >= 0` is a valid start of the dual ascent, and consecutive steps' optima are
    /// close, so few sweeps remain.
    fn hildreth(&mut self, u: &mut [Point]) {
        self.nominal.clear();
        self.nominal.extend_from_slice(u);
        if self.lambda.len() == self.pairs.len() {
            for (pair, &lambda) in self.pairs.iter().zip(&self.lambda) {
                if lambda > 0.0 {
                    u[pair.i] = u[pair.i] + pair.e.scale(2.0 * lambda);
                    u[pair.j] = u[pair.j] - pair.e.scale(2.0 * lambda);
                }
            }
        } else {
            self.lambda.clear();
            self.lambda.resize(self.pairs.len(), 0.0);
        }
        for sweep in 1..=MAX_SWEEPS {
            let mut largest = 0.0f64;
            for (pair, lambda) in self.pairs.iter().zip(self.lambda.iter_mut()) {
                let Pair { i, j, e, b } = *pair;
                let norm2 = 8.0 * e.norm2();
                if norm2 == 0.0 {
                    continue;
                }
                let slack = -2.0 * e.dot(u[i] - u[j]) - b;
                let next = (*lambda + slack / norm2).max(0.0);
                let delta = next - *lambda;
                if delta != 0.0 {
                    *lambda = next;
                    // a_k is -2e at robot i and 2e at robot j.
                    u[i] = u[i] + e.scale(2.0 * delta);
                    u[j] = u[j] - e.scale(2.0 * delta);
                    largest = largest.max(delta.abs() * norm2.sqrt());
                }
            }
            self.stats.sweeps += 1;
            // The exact finish after sweeps 1, 2, 4, 8, ...
            if largest <= SWEEP_TOLERANCE || (sweep.is_power_of_two() && self.polish(u)) {
                return;
            }
            if sweep == MAX_SWEEPS {
                self.stats.capped += 1;
            }
        }
    }

    /// The exact finish, an active-set iteration from `W` = the constraints whose multipliers
    /// are positive: solve `(A_W A_W^T) lambda_W = A_W u - b_W` (the projection onto their
    /// boundaries); drop the most negative multiplier while there is one, else add the most
    /// violated constraint while there is one. When neither is left, `u' = u - A_W^T lambda_W`
    /// satisfies the KKT conditions, so it is the QP's optimum and replaces the sweeps'
    /// iterate. False (the sweeps go on) when it does not settle, or a system is singular.
    fn polish(&mut self, u: &mut [Point]) -> bool {
        self.active.clear();
        self.active
            .extend((0..self.pairs.len()).filter(|&k| self.lambda[k] > 0.0));
        // Robot r's coefficient in a_k: -2 at i_k, 2 at j_k.
        let coefficient = |k: &Pair, r: usize| -> f64 {
            if r == k.i {
                -2.0
            } else if r == k.j {
                2.0
            } else {
                0.0
            }
        };
        for _ in 0..4 * self.pairs.len().max(4) {
            let w = self.active.len();
            if w > MAX_POLISHED {
                return false;
            }
            self.gram.clear();
            self.rhs.clear();
            for &k in &self.active {
                let pk = self.pairs[k];
                for &l in &self.active {
                    let pl = self.pairs[l];
                    let shared = coefficient(&pk, pl.i) * coefficient(&pl, pl.i)
                        + coefficient(&pk, pl.j) * coefficient(&pl, pl.j);
                    self.gram.push(shared * pk.e.dot(pl.e));
                }
                let (ui, uj) = (self.nominal[pk.i], self.nominal[pk.j]);
                self.rhs.push(-2.0 * pk.e.dot(ui - uj) - pk.b);
            }
            if !solve_in_place(&mut self.gram, &mut self.rhs, w) {
                return false;
            }
            let negative = self
                .rhs
                .iter()
                .enumerate()
                .filter(|(_, l)| **l < 0.0)
                .min_by(|a, b| a.1.total_cmp(b.1))
                .map(|(at, _)| at);
            if let Some(at) = negative {
                self.active.remove(at);
                continue;
            }
            let candidate = &mut self.candidate;
            candidate.clear();
            candidate.extend_from_slice(&self.nominal);
            for (&k, &lambda) in self.active.iter().zip(&self.rhs) {
                let p = self.pairs[k];
                candidate[p.i] = candidate[p.i] + p.e.scale(2.0 * lambda);
                candidate[p.j] = candidate[p.j] - p.e.scale(2.0 * lambda);
            }
            let mut worst: Option<(usize, f64)> = None;
            for (k, p) in self.pairs.iter().enumerate() {
                let lhs = -2.0 * p.e.dot(candidate[p.i] - candidate[p.j]);
                let excess = lhs - p.b - 1e-12 * (1.0 + p.b.abs());
                if excess > 0.0
                    && worst.is_none_or(|(_, e)| excess > e)
                    && !self.active.contains(&k)
                {
                    worst = Some((k, excess));
                }
            }
            match worst {
                Some((k, _)) => self.active.push(k),
                None => {
                    u.copy_from_slice(candidate);
                    for lambda in &mut self.lambda {
                        *lambda = 0.0;
                    }
                    for (&k, &lambda) in self.active.iter().zip(&self.rhs) {
                        self.lambda[k] = lambda;
                    }
                    return true;
                }
            }
        }
        false
    }

    /// The same QP through clarabel: minimise `|u'|^2 - 2 u . u'` subject to `A u' <= b`.
    fn clarabel(&mut self, u: &mut [Point]) -> Result<(), EnvError> {
        let n = 2 * u.len();
        let m = self.pairs.len();
        let (mut rows, mut cols, mut vals) = (
            Vec::with_capacity(4 * m),
            Vec::with_capacity(4 * m),
            Vec::with_capacity(4 * m),
        );
        let mut b = Vec::with_capacity(m);
        for (k, pair) in self.pairs.iter().enumerate() {
            for (robot, sign) in [(pair.i, -2.0), (pair.j, 2.0)] {
                rows.extend([k, k]);
                cols.extend([2 * robot, 2 * robot + 1]);
                vals.extend([sign * pair.e.x, sign * pair.e.y]);
            }
            b.push(pair.b);
        }
        let a = CscMatrix::new_from_triplets(m, n, rows, cols, vals);
        let diagonal: Vec<usize> = (0..n).collect();
        let p = CscMatrix::new_from_triplets(n, n, diagonal.clone(), diagonal, vec![2.0; n]);
        let q: Vec<f64> = u.iter().flat_map(|v| [-2.0 * v.x, -2.0 * v.y]).collect();
        let cones: Vec<SupportedConeT<f64>> = vec![NonnegativeConeT(m)];
        let settings = DefaultSettingsBuilder::default()
            .verbose(false)
            .build()
            .map_err(|e| EnvError::Solver(format!("{e:?}")))?;
        let mut solver = DefaultSolver::new(&p, &q, &a, &b, &cones, settings)
            .map_err(|e| EnvError::Solver(format!("{e:?}")))?;
        solver.solve();
        let solution = &solver.solution;
        if !matches!(
            solution.status,
            SolverStatus::Solved | SolverStatus::AlmostSolved
        ) || solution.x.len() != n
        {
            return Err(EnvError::Solver(format!(
                "the barrier QP ended {:?}",
                solution.status
            )));
        }
        for (k, v) in u.iter_mut().enumerate() {
            *v = Point::new(solution.x[2 * k], solution.x[2 * k + 1]);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::geometry::ARENA;
    use rand::{RngExt, SeedableRng};

    fn violation(points: &[Point], u: &[Point]) -> f64 {
        let mut worst = f64::NEG_INFINITY;
        for i in 0..points.len() {
            for j in i + 1..points.len() {
                let e = points[i] - points[j];
                let h = e.norm2() - SAFETY_RADIUS * SAFETY_RADIUS;
                worst = worst.max(-2.0 * e.dot(u[i] - u[j]) - BARRIER_GAIN * h * h * h);
            }
        }
        worst
    }

    #[test]
    fn hildreth_and_clarabel_solve_the_same_barrier_qp() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let mut compared = 0;
        for _ in 0..200 {
            let n = rng.random_range(2..8);
            // Crowded: robots within a 0.5 m square, heading into each other.
            let points: Vec<Point> = (0..n)
                .map(|_| Point::new(rng.random_range(-0.25..0.25), rng.random_range(-0.25..0.25)))
                .collect();
            let nominal: Vec<Point> = points.iter().map(|p| p.scale(-0.5)).collect();
            let mut fast = nominal.clone();
            let mut slow = nominal.clone();
            let mut barrier = Barrier::default();
            barrier
                .filter(&points, &mut fast, Avoidance::Barrier)
                .unwrap();
            barrier
                .filter(&points, &mut slow, Avoidance::BarrierClarabel)
                .unwrap();
            if violation(&points, &nominal) <= 0.0 {
                assert_eq!(fast, nominal, "a safe input is kept as it is");
                continue;
            }
            compared += 1;
            // Hildreth's answer is feasible and at least as good as the interior-point one,
            // which stays a little inside the feasible set (its tolerance).
            let cost = |v: &[Point]| -> f64 {
                v.iter().zip(&nominal).map(|(a, b)| (*a - *b).norm2()).sum()
            };
            assert!(violation(&points, &fast) < 1e-9);
            assert!(cost(&fast) <= cost(&slow) + 1e-12);
            assert!(cost(&slow) - cost(&fast) < 1e-7);
            for (a, b) in fast.iter().zip(&slow) {
                assert!((*a - *b).norm() < 1e-4, "{a:?} vs {b:?}");
            }
        }
        assert!(
            compared > 50,
            "most crowded cases need the certificate: {compared}"
        );
    }

    #[test]
    fn the_unicycle_turns_towards_its_goal_within_its_limits() {
        let mut pose = Pose {
            x: 0.0,
            y: 0.0,
            theta: 0.0,
        };
        let goal = Point::new(0.0, 0.5);
        for _ in 0..400 {
            let before = pose.position();
            let u = p_control(pose.point(), goal, 1.0, 0.15);
            pose.drive(u, 0.1, &ARENA);
            assert!((pose.position() - before).norm() <= 0.1 * DT + 1e-12);
        }
        assert!((pose.point() - goal).norm() < 0.02, "{pose:?}");
        // A wall stops a robot driving at it.
        let mut pose = Pose {
            x: 1.59,
            y: 0.0,
            theta: 0.0,
        };
        for _ in 0..100 {
            pose.drive(Point::new(0.2, 0.0), 0.2, &ARENA);
        }
        assert_eq!(pose.x, 1.6);
    }
}

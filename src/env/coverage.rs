//! Coverage (search): Lloyd's algorithm over the whole arena, and the covered fraction of the
//! arena at the end.
//!
//! Start: the robots take a random subset of a lattice of 6 rows, spacing 0.17 m, whose lower
//! left point is `(-1.4, -0.8)` (6 columns, more when there are over 36 robots), with headings
//! `U(-pi, pi)`; species are placed in random order. Every step each robot's goal is the
//! centroid of its Voronoi cell (sites: the robots' positions) clipped to the arena, reached by
//! the P-controller with gain 0.8 and limit 0.1 m/s, the barrier certificate and the unicycle
//! map of [`super::motion`] (the forward speed capped at the robot's speed trait). Robots that
//! have all but stopped at a fixed point of the iteration ([`CONVERGED_SPEED`]) end the
//! episode early: the rest of it would not move them.
//!
//! Reward (`n` robots, sensing radii `r_i`, arena area `A = 6.4`):
//! - [`CoverageArea::Exact`]: `min(1, |(D_1 u ... u D_n) n arena| / A)` at the final positions,
//!   the union's area computed exactly ([`super::geometry::union_area_in`]); 0 with no robot;
//! - [`CoverageArea::Reference`]: what the reference computes, overlaps never subtracted:
//!   `min(1, pi sum_i r_i^2 / A)` for `n >= 2`, and `pi r_last^2 / A` for `n <= 1` with `r_last`
//!   the radius of the last species (of the scenario) with a non-zero radius — 0.0282743 for the
//!   paper's species — whoever is assigned. It does not depend on positions, so the episode is
//!   only simulated when a trace is wanted.

use std::f64::consts::PI;

use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::geometry::{ARENA, Disc, Point, area_centroid, union_area_in, voronoi_cell};
use super::motion::{Barrier, Pose, p_control};
use super::{EnvError, Options, TaskTrace};

/// Gain of the coverage P-controller.
pub const GAIN: f64 = 0.8;
/// Speed limit of the coverage P-controller, m/s.
pub const SPEED_LIMIT: f64 = 0.1;
/// Spacing of the start lattice, metres.
pub const LATTICE_SPACING: f64 = 0.17;
/// Lower left point of the start lattice.
pub const LATTICE_ORIGIN: Point = Point::new(-1.4, -0.8);
/// Rows of the start lattice.
pub const LATTICE_ROWS: usize = 6;
/// The episode ends early at a fixed point of Lloyd's iteration: every commanded speed below
/// this, m/s (a test checks that running on changes no reward by more than 1e-6).
pub const CONVERGED_SPEED: f64 = 1e-6;

/// How the covered area is measured.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CoverageArea {
    /// The area of the union of the discs inside the arena.
    #[default]
    Exact,
    /// The reference's: the sum of the discs' areas (overlaps ignored), and a constant for zero
    /// or one robot.
    Reference,
}

impl CoverageArea {
    pub fn name(self) -> &'static str {
        match self {
            CoverageArea::Exact => "exact",
            CoverageArea::Reference => "reference",
        }
    }
}

/// One robot of the coverage task.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Sensor {
    pub species: usize,
    pub speed: f64,
    pub radius: f64,
}

/// The reference's reward (see the module documentation); `last_radius` is `r_last`.
pub fn reference_reward(radii: &[f64], last_radius: f64) -> f64 {
    let area = if radii.len() <= 1 {
        PI * last_radius * last_radius
    } else {
        radii.iter().map(|r| PI * r * r).sum()
    };
    (area / ARENA.area()).min(1.0)
}

/// Runs one episode; returns the reward (and fills `trace` when given). It stops early once
/// every commanded speed is below `converged_speed` (0: never).
pub(crate) fn run(
    robots: &[Sensor],
    last_radius: f64,
    options: &Options,
    rng: &mut ChaCha8Rng,
    mut trace: Option<&mut TaskTrace>,
    converged_speed: f64,
) -> Result<f64, EnvError> {
    let n = robots.len();
    let radii: Vec<f64> = robots.iter().map(|r| r.radius).collect();
    if n == 0 || (options.coverage == CoverageArea::Reference && trace.is_none()) {
        let reward = match options.coverage {
            CoverageArea::Exact => 0.0,
            CoverageArea::Reference => reference_reward(&radii, last_radius),
        };
        if let Some(t) = trace {
            t.finish(0, &[], reward, Default::default());
        }
        return Ok(reward);
    }
    // Start: a random subset of the lattice, random headings, species in random order.
    let columns = LATTICE_ROWS.max(n.div_ceil(LATTICE_ROWS));
    let mut slots: Vec<usize> = (0..LATTICE_ROWS * columns).collect();
    shuffle(&mut slots, rng);
    let mut poses: Vec<Pose> = slots[..n]
        .iter()
        .map(|&slot| Pose {
            x: LATTICE_ORIGIN.x + LATTICE_SPACING * (slot % columns) as f64,
            y: LATTICE_ORIGIN.y + LATTICE_SPACING * (slot / columns) as f64,
            theta: rng.random_range(-PI..PI),
        })
        .collect();
    let mut order: Vec<usize> = (0..n).collect();
    shuffle(&mut order, rng);
    let robot = |i: usize| robots[order[i]];
    if let Some(t) = trace.as_deref_mut() {
        t.start(order.iter().map(|&k| robots[k].species), &poses);
    }
    let mut sites = vec![Point::default(); n];
    let mut points = vec![Point::default(); n];
    let mut inputs = vec![Point::default(); n];
    let (mut cell, mut scratch) = (Vec::with_capacity(16), Vec::with_capacity(16));
    let mut barrier = Barrier::default();
    let mut steps = options.steps;
    for step in 0..options.steps {
        for (i, pose) in poses.iter().enumerate() {
            sites[i] = pose.position();
            points[i] = pose.point();
        }
        for i in 0..n {
            voronoi_cell(&sites, i, &ARENA, &mut cell, &mut scratch);
            let goal = area_centroid(&cell).map_or(sites[i], |(_, c)| c);
            inputs[i] = p_control(points[i], goal, GAIN, SPEED_LIMIT);
        }
        barrier.filter(&points, &mut inputs, options.avoidance)?;
        if inputs.iter().all(|u| u.norm() < converged_speed) {
            steps = step;
            break;
        }
        for (i, pose) in poses.iter_mut().enumerate() {
            pose.drive(inputs[i], robot(i).speed, &ARENA);
        }
        if let Some(t) = trace.as_deref_mut() {
            t.record(step + 1, &poses);
        }
    }
    let discs: Vec<Disc> = poses
        .iter()
        .enumerate()
        .map(|(i, pose)| Disc {
            centre: pose.position(),
            radius: robot(i).radius,
        })
        .collect();
    let reward = match options.coverage {
        CoverageArea::Exact => (union_area_in(&discs, &ARENA) / ARENA.area()).min(1.0),
        CoverageArea::Reference => reference_reward(&radii, last_radius),
    };
    if let Some(t) = trace {
        t.finish(steps, &poses, reward, barrier.stats);
        t.discs = discs;
    }
    Ok(reward)
}

/// Fisher-Yates, drawing from `rng`.
fn shuffle<T>(items: &mut [T], rng: &mut ChaCha8Rng) {
    for i in (1..items.len()).rev() {
        let j = rng.random_range(0..=i);
        items.swap(i, j);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn stopping_at_a_fixed_point_changes_no_reward() {
        let paper = crate::env::PAPER_SPECIES;
        let mut stopped_early = 0;
        for (seed, row) in [[0u32, 0, 4, 1], [2, 1, 3, 0], [5, 4, 6, 3], [0, 0, 1, 1]]
            .iter()
            .enumerate()
        {
            let robots: Vec<Sensor> = row
                .iter()
                .enumerate()
                .flat_map(|(s, &c)| std::iter::repeat_n(s, c as usize))
                .map(|s| Sensor {
                    species: s,
                    speed: paper[s].1.speed,
                    radius: paper[s].1.sensing_radius,
                })
                .collect();
            let options = Options::default();
            let play = |converged: f64| {
                let mut rng = ChaCha8Rng::seed_from_u64(seed as u64);
                let mut trace = TaskTrace::new(crate::env::Task::Coverage, 1000);
                let reward = run(
                    &robots,
                    0.24,
                    &options,
                    &mut rng,
                    Some(&mut trace),
                    converged,
                )
                .unwrap();
                (reward, trace.steps)
            };
            let (early, steps) = play(CONVERGED_SPEED);
            let (full, all_steps) = play(0.0);
            assert_eq!(all_steps, options.steps);
            assert!((early - full).abs() < 1e-6, "{row:?}: {early} vs {full}");
            stopped_early += usize::from(steps < all_steps);
        }
        assert!(
            stopped_early >= 2,
            "Lloyd's iteration settles within the episode"
        );
    }
}

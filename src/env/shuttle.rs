//! Fire fighting and debris removal: each robot shuttles between two points of its own, and
//! every delivery takes its capacity off a stock of 45 units.
//!
//! Per robot, drawn once per episode (in this order: every robot's start, then every robot's
//! two points): a start `x ~ U(-1, 1)`, `y ~ U(-1, -0.6)`, heading 0; a point in the task's
//! first region and one in its second (fire: water point `U([1.2, 1.6] x [-0.2, 0.6])` first,
//! fire point `U([-1.2, -0.7] x [0.5, 0.9])` second; debris: debris point in the fire region
//! first, drop-off point in the water region second). Every robot heads to its first point,
//! then alternates. With `F` the stock left, each arrival that delivers sets
//! `F <- max(0, F - capacity)`: arrivals at the first point for the reference's fire fighting
//! (water credited at the refill point), at the second for debris removal and for fixed fire
//! fighting (water credited where it is poured). The episode ends after [`super::Options::steps`]
//! steps, or early when `F < 1` at an arrival at a second point, as the reference's loops end.
//! Reward `(45 - F) / 45`; with no robot, 0.
//!
//! A task never reads another task's robots, and draws only from the stream it is handed.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::geometry::{ARENA, Point, Rect};
use super::motion::{ARRIVAL_RADIUS, Barrier, Pose, p_control};
use super::{Options, TaskTrace};

/// Units of fire (or debris) at the start of an episode.
pub const STOCK: f64 = 45.0;
/// The P-controller's speed limit, m/s.
pub const GOAL_SPEED_LIMIT: f64 = 0.15;
/// Where the fires and the debris are.
pub const FIRE_REGION: Rect = Rect {
    x_min: -1.2,
    x_max: -0.7,
    y_min: 0.5,
    y_max: 0.9,
};
/// Where water is drawn and debris dropped off.
pub const WATER_REGION: Rect = Rect {
    x_min: 1.2,
    x_max: 1.6,
    y_min: -0.2,
    y_max: 0.6,
};
/// Where robots start.
pub const START_REGION: Rect = Rect {
    x_min: -1.0,
    x_max: 1.0,
    y_min: -1.0,
    y_max: -0.6,
};

/// Where a delivery is credited.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Credit {
    /// On every arrival at the first point (the reference's fire fighting).
    AtFirst,
    /// On every arrival at the second point.
    AtSecond,
}

/// A shuttle task's layout.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Shuttle {
    pub first: Rect,
    pub second: Rect,
    pub credit: Credit,
}

/// One robot of a shuttle task.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Shuttler {
    pub species: usize,
    pub speed: f64,
    pub capacity: f64,
}

fn uniform_in(rect: &Rect, rng: &mut ChaCha8Rng) -> Point {
    Point::new(
        rng.random_range(rect.x_min..rect.x_max),
        rng.random_range(rect.y_min..rect.y_max),
    )
}

/// Runs one episode; returns the reward (and fills `trace` when given).
pub(crate) fn run(
    shuttle: &Shuttle,
    robots: &[Shuttler],
    options: &Options,
    rng: &mut ChaCha8Rng,
    mut trace: Option<&mut TaskTrace>,
) -> Result<f64, super::EnvError> {
    let n = robots.len();
    if n == 0 {
        return Ok(0.0);
    }
    let mut poses: Vec<Pose> = (0..n)
        .map(|_| {
            let p = uniform_in(&START_REGION, rng);
            Pose {
                x: p.x,
                y: p.y,
                theta: 0.0,
            }
        })
        .collect();
    let goals: Vec<[Point; 2]> = (0..n)
        .map(|_| {
            [
                uniform_in(&shuttle.first, rng),
                uniform_in(&shuttle.second, rng),
            ]
        })
        .collect();
    // Which of its two points each robot heads to.
    let mut heading_to = vec![0usize; n];
    let mut left = STOCK;
    let mut points = vec![Point::default(); n];
    let mut inputs = vec![Point::default(); n];
    let mut barrier = Barrier::default();
    if let Some(t) = trace.as_deref_mut() {
        t.start(robots.iter().map(|r| r.species), &poses);
        t.goals = goals.clone();
    }
    let mut steps = 0;
    for step in 0..options.steps {
        let mut ended = false;
        for (i, pose) in poses.iter().enumerate() {
            points[i] = pose.point();
            let leg = heading_to[i];
            if (points[i] - goals[i][leg]).norm() < ARRIVAL_RADIUS {
                let delivers = match shuttle.credit {
                    Credit::AtFirst => leg == 0,
                    Credit::AtSecond => leg == 1,
                };
                if delivers {
                    left = (left - robots[i].capacity).max(0.0);
                }
                ended |= leg == 1 && left < 1.0;
                heading_to[i] = 1 - leg;
            }
        }
        if ended {
            break;
        }
        for i in 0..n {
            inputs[i] = p_control(points[i], goals[i][heading_to[i]], 1.0, GOAL_SPEED_LIMIT);
        }
        barrier.filter(&points, &mut inputs, options.avoidance)?;
        for (i, pose) in poses.iter_mut().enumerate() {
            pose.drive(inputs[i], robots[i].speed, &ARENA);
        }
        steps = step + 1;
        if let Some(t) = trace.as_deref_mut() {
            t.record(step + 1, &poses);
        }
    }
    let reward = (STOCK - left) / STOCK;
    if let Some(t) = trace {
        t.finish(steps, &poses, reward, barrier.stats);
    }
    Ok(reward)
}

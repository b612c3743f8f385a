//! The paper's emergency-response scenario as seeded simulations: three tasks — fire fighting,
//! debris removal, coverage — each played by the robots the allocation sends to it and by no
//! other (the reference simulates the tasks separately too), in the Robotarium's 3.2 m x 2 m
//! arena with its unicycle robots.
//!
//! A robot of species `s` has four traits, in this order: speed (m/s; caps its forward speed),
//! water capacity (units per trip, fire fighting), payload capacity (units per trip, debris
//! removal) and sensing radius (m, coverage). An allocation gives one row of species counts per
//! task; an episode returns one reward per task in `[0, 1]`: for fire and debris the share of
//! the 45 units delivered within 2000 steps of 0.033 s ([`shuttle`] rules), for coverage the
//! covered share of the arena after Lloyd's algorithm ([`coverage`] rules).
//!
//! Randomness (start poses, goal points, Lloyd's start) is the environment's noise: episode
//! seed `S` plays task `m` on the ChaCha8 stream `m` of `seed_from_u64(S)`, so an episode is a
//! pure function of (species, options, allocation row, seed) and a task's draws do not depend
//! on the other tasks. [`Emergency::estimate`] averages episodes `0..K` of a base seed (the same
//! `K` seeds for every allocation: common random numbers).
//!
//! This module never reads a clock, a file or a global random source, and refuses bad input
//! with an [`EnvError`] instead of panicking.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

pub mod coverage;
pub mod geometry;
pub mod motion;
pub mod shuttle;
pub mod trace;

pub use coverage::CoverageArea;
pub use motion::{Avoidance, BarrierStats};

use geometry::{Disc, Point};
use motion::Pose;
use shuttle::{Credit, FIRE_REGION, Shuttle, Shuttler, WATER_REGION};

/// The tasks, in the row order of an allocation.
pub const TASKS: [&str; 3] = ["fire-fighting", "debris-removal", "coverage"];
/// The traits, in the column order of a species' trait vector.
pub const TRAITS: [&str; 4] = ["speed", "water", "payload", "sensing-radius"];
/// Steps of an episode.
pub const STEPS: usize = 2000;
/// Most steps an episode may be asked for.
pub const MAX_STEPS: usize = 100_000;
/// Most robots one task may have.
pub const MAX_ROBOTS_PER_TASK: u32 = 100;

/// The errors of the scenario.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EnvError {
    #[error("the scenario needs at least one species")]
    NoSpecies,
    #[error("species {species}: {field} must be a finite number, 0 or more (found {value})")]
    Trait {
        species: usize,
        field: &'static str,
        value: f64,
    },
    #[error("expected {expected} rows (fire fighting, debris removal, coverage), found {found}")]
    Tasks { expected: usize, found: usize },
    #[error("{task}: expected {expected} counts (one per species), found {found}")]
    Row {
        task: &'static str,
        expected: usize,
        found: usize,
    },
    #[error("{task}: {robots} robots, at most {max} per task")]
    TooManyRobots {
        task: &'static str,
        robots: u64,
        max: u32,
    },
    #[error("steps must be 1 to {max}, found {found}")]
    Steps { found: usize, max: usize },
    #[error("episodes must be at least 1")]
    Episodes,
    #[error("barrier certificate: {0}")]
    Solver(String),
    #[error("drawing the trace: {0}")]
    Draw(String),
}

/// One of the three tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Task {
    Fire,
    Debris,
    Coverage,
}

impl Task {
    pub const ALL: [Task; 3] = [Task::Fire, Task::Debris, Task::Coverage];

    pub fn index(self) -> usize {
        match self {
            Task::Fire => 0,
            Task::Debris => 1,
            Task::Coverage => 2,
        }
    }

    pub fn name(self) -> &'static str {
        TASKS[self.index()]
    }
}

/// Where fire fighting credits the water a robot brings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FireCredit {
    /// On arrival at the refill point, as the reference does (half a trip early: the first
    /// load counts before the robot has reached the fire).
    #[default]
    Refill,
    /// On arrival at the fire with the water.
    Fire,
}

impl FireCredit {
    pub fn name(self) -> &'static str {
        match self {
            FireCredit::Refill => "refill",
            FireCredit::Fire => "fire",
        }
    }
}

/// How the scenario is simulated.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Options {
    /// Collision avoidance between robots of a task.
    pub avoidance: Avoidance,
    pub fire_credit: FireCredit,
    pub coverage: CoverageArea,
    /// Steps of an episode (2000 in the paper).
    pub steps: usize,
}

impl Default for Options {
    fn default() -> Self {
        Options {
            avoidance: Avoidance::Barrier,
            fire_credit: FireCredit::Refill,
            coverage: CoverageArea::Exact,
            steps: STEPS,
        }
    }
}

/// A species' four traits.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SpeciesTraits {
    pub speed: f64,
    pub water: f64,
    pub payload: f64,
    pub sensing_radius: f64,
}

impl SpeciesTraits {
    /// The traits in [`TRAITS`] order.
    pub fn to_vec(self) -> Vec<f64> {
        vec![self.speed, self.water, self.payload, self.sensing_radius]
    }
}

/// The paper's species A-D (radii `0.06 x (3, 2, 9, 4)`).
pub const PAPER_SPECIES: [(&str, SpeciesTraits); 4] = [
    ("A", species(0.1, 4.0, 1.0, 0.18)),
    ("B", species(0.1, 1.0, 5.0, 0.12)),
    ("C", species(0.1, 1.0, 2.0, 0.54)),
    ("D", species(0.2, 2.0, 2.0, 0.24)),
];

const fn species(speed: f64, water: f64, payload: f64, sensing_radius: f64) -> SpeciesTraits {
    SpeciesTraits {
        speed,
        water,
        payload,
        sensing_radius,
    }
}

/// One task's episode as it went: who, where, what it earned.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskTrace {
    pub task: Task,
    /// Species of each robot.
    pub species: Vec<usize>,
    /// Each robot's position every `every` steps, the start and the end included.
    pub paths: Vec<Vec<Point>>,
    /// Each robot's two points (fire and debris; empty for coverage).
    pub goals: Vec<[Point; 2]>,
    /// The sensing discs at the end (coverage; empty otherwise).
    pub discs: Vec<Disc>,
    pub reward: f64,
    /// Steps simulated.
    pub steps: usize,
    pub barrier: BarrierStats,
    /// Positions are kept every this many steps.
    pub every: usize,
}

impl TaskTrace {
    pub(crate) fn new(task: Task, every: usize) -> Self {
        TaskTrace {
            every: every.max(1),
            task,
            species: Vec::new(),
            paths: Vec::new(),
            goals: Vec::new(),
            discs: Vec::new(),
            reward: 0.0,
            steps: 0,
            barrier: BarrierStats::default(),
        }
    }

    fn start(&mut self, species: impl Iterator<Item = usize>, poses: &[Pose]) {
        self.species = species.collect();
        self.paths = poses.iter().map(|p| vec![p.position()]).collect();
    }

    fn record(&mut self, step: usize, poses: &[Pose]) {
        if step.is_multiple_of(self.every) {
            for (path, pose) in self.paths.iter_mut().zip(poses) {
                path.push(pose.position());
            }
        }
    }

    fn finish(&mut self, steps: usize, poses: &[Pose], reward: f64, barrier: BarrierStats) {
        if !steps.is_multiple_of(self.every) {
            for (path, pose) in self.paths.iter_mut().zip(poses) {
                path.push(pose.position());
            }
        }
        self.steps = steps;
        self.reward = reward;
        self.barrier = barrier;
    }
}

/// A task's mean reward over episodes and its standard error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    pub mean: f64,
    pub standard_error: f64,
}

/// The scenario for a set of species.
#[derive(Debug, Clone, PartialEq)]
pub struct Emergency {
    species: Vec<SpeciesTraits>,
    options: Options,
}

impl Emergency {
    /// The scenario for `species` (one entry per allocation column) simulated as `options` say.
    pub fn new(species: Vec<SpeciesTraits>, options: Options) -> Result<Self, EnvError> {
        if species.is_empty() {
            return Err(EnvError::NoSpecies);
        }
        for (s, t) in species.iter().enumerate() {
            for (field, value) in TRAITS.iter().zip(t.to_vec()) {
                if !value.is_finite() || value < 0.0 {
                    return Err(EnvError::Trait {
                        species: s,
                        field,
                        value,
                    });
                }
            }
        }
        if options.steps == 0 || options.steps > MAX_STEPS {
            return Err(EnvError::Steps {
                found: options.steps,
                max: MAX_STEPS,
            });
        }
        Ok(Emergency { species, options })
    }

    /// The paper's species A-D.
    pub fn paper(options: Options) -> Result<Self, EnvError> {
        Emergency::new(PAPER_SPECIES.iter().map(|(_, t)| *t).collect(), options)
    }

    pub fn species(&self) -> &[SpeciesTraits] {
        &self.species
    }

    pub fn options(&self) -> &Options {
        &self.options
    }

    /// Checks an allocation's shape and sizes.
    pub fn check(&self, rows: &[Vec<u32>]) -> Result<(), EnvError> {
        if rows.len() != TASKS.len() {
            return Err(EnvError::Tasks {
                expected: TASKS.len(),
                found: rows.len(),
            });
        }
        for (task, row) in Task::ALL.iter().zip(rows) {
            self.check_row(*task, row)?;
        }
        Ok(())
    }

    fn check_row(&self, task: Task, row: &[u32]) -> Result<(), EnvError> {
        if row.len() != self.species.len() {
            return Err(EnvError::Row {
                task: task.name(),
                expected: self.species.len(),
                found: row.len(),
            });
        }
        let robots: u64 = row.iter().map(|&c| u64::from(c)).sum();
        if robots > u64::from(MAX_ROBOTS_PER_TASK) {
            return Err(EnvError::TooManyRobots {
                task: task.name(),
                robots,
                max: MAX_ROBOTS_PER_TASK,
            });
        }
        Ok(())
    }

    /// The rewards of one episode of every task (rows: fire, debris, coverage).
    pub fn episode(&self, rows: &[Vec<u32>], seed: u64) -> Result<[f64; 3], EnvError> {
        self.check(rows)?;
        let mut rewards = [0.0; 3];
        for (task, row) in Task::ALL.iter().zip(rows) {
            rewards[task.index()] = self.run(*task, row, seed, None)?;
        }
        Ok(rewards)
    }

    /// One episode of one task for the species counts `row`.
    pub fn task_episode(&self, task: Task, row: &[u32], seed: u64) -> Result<f64, EnvError> {
        self.check_row(task, row)?;
        self.run(task, row, seed, None)
    }

    /// One episode of every task, traced (positions kept every `every` steps).
    pub fn traced_episode(
        &self,
        rows: &[Vec<u32>],
        seed: u64,
        every: usize,
    ) -> Result<Vec<TaskTrace>, EnvError> {
        self.check(rows)?;
        Task::ALL
            .iter()
            .zip(rows)
            .map(|(task, row)| {
                let mut trace = TaskTrace::new(*task, every);
                self.run(*task, row, seed, Some(&mut trace))?;
                Ok(trace)
            })
            .collect()
    }

    /// Mean and standard error of task `task`'s reward for `row` over the episodes
    /// `episode_seed(seed, 0..episodes)`.
    pub fn estimate(
        &self,
        task: Task,
        row: &[u32],
        episodes: usize,
        seed: u64,
    ) -> Result<Estimate, EnvError> {
        if episodes == 0 {
            return Err(EnvError::Episodes);
        }
        self.check_row(task, row)?;
        let mut rewards = Vec::with_capacity(episodes);
        for k in 0..episodes {
            rewards.push(self.run(task, row, episode_seed(seed, k as u64), None)?);
        }
        Ok(summarise(&rewards))
    }

    fn run(
        &self,
        task: Task,
        row: &[u32],
        seed: u64,
        trace: Option<&mut TaskTrace>,
    ) -> Result<f64, EnvError> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(task.index() as u64);
        let members = row
            .iter()
            .enumerate()
            .flat_map(|(s, &count)| std::iter::repeat_n(s, count as usize));
        match task {
            Task::Fire | Task::Debris => {
                let shuttle = match (task, self.options.fire_credit) {
                    (Task::Fire, FireCredit::Refill) => Shuttle {
                        first: WATER_REGION,
                        second: FIRE_REGION,
                        credit: Credit::AtFirst,
                    },
                    (Task::Fire, FireCredit::Fire) => Shuttle {
                        first: WATER_REGION,
                        second: FIRE_REGION,
                        credit: Credit::AtSecond,
                    },
                    _ => Shuttle {
                        first: FIRE_REGION,
                        second: WATER_REGION,
                        credit: Credit::AtSecond,
                    },
                };
                let robots: Vec<Shuttler> = members
                    .map(|s| {
                        let t = &self.species[s];
                        Shuttler {
                            species: s,
                            speed: t.speed,
                            capacity: if task == Task::Fire {
                                t.water
                            } else {
                                t.payload
                            },
                        }
                    })
                    .collect();
                shuttle::run(&shuttle, &robots, &self.options, &mut rng, trace)
            }
            Task::Coverage => {
                let robots: Vec<coverage::Sensor> = members
                    .map(|s| coverage::Sensor {
                        species: s,
                        speed: self.species[s].speed,
                        radius: self.species[s].sensing_radius,
                    })
                    .collect();
                let last_radius = self
                    .species
                    .iter()
                    .rev()
                    .map(|t| t.sensing_radius)
                    .find(|&r| r > 0.0)
                    .unwrap_or(0.0);
                coverage::run(
                    &robots,
                    last_radius,
                    &self.options,
                    &mut rng,
                    trace,
                    coverage::CONVERGED_SPEED,
                )
            }
        }
    }
}

/// The seed of episode `k` of an estimate from `seed` (SplitMix64 of the pair).
pub fn episode_seed(seed: u64, k: u64) -> u64 {
    let mut z = seed ^ k.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Mean and standard error (sample standard deviation over `sqrt(n)`; 0 for one value).
pub fn summarise(values: &[f64]) -> Estimate {
    let n = values.len().max(1) as f64;
    if let Some(&first) = values.first().filter(|&&v| values.iter().all(|&w| w == v)) {
        // Equal values: exactly that mean, no spread (not the sum's rounding).
        return Estimate {
            mean: first,
            standard_error: 0.0,
        };
    }
    let mean = values.iter().sum::<f64>() / n;
    let standard_error = if values.len() > 1 {
        let var = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0);
        (var / n).sqrt()
    } else {
        0.0
    };
    Estimate {
        mean,
        standard_error,
    }
}

#[cfg(test)]
mod tests;

//! `allocation-ucb`: GP-UCB directly over the team's feasible integer allocations.
//!
//! The total reward is a sum of per-task maps coupled only by the species counts, so the UCB
//! acquisition `sum_m mu_m(x_m Q / T) + sqrt(beta_t) sd_m(x_m Q / T)` is maximised *exactly* over
//! every allocation by max-plus convolution over the species box (`solver::best_allocation`):
//! no trait grid, no projection that can land far from the chosen target. `beta_t` follows
//! Srinivas et al.'s finite-domain rule `2 ln(|D| t^2 pi^2 / (6 delta))`, scaled (the theory's
//! constant is known to over-explore in practice); the first trials are uniform random
//! allocations. Maps: ARD RBF + white noise, latent std, hyper-parameters refit on schedule.
//! It never proposes an allocation outside `ctx.available`.

use nalgebra::DMatrix;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::{Context, Proposal, RandomAllocation, Strategy, StrategyError};
use crate::domain::Allocation;
use crate::gp::{GpConfig, KernelKind};
use crate::model::MapConfig;
use crate::solver::{best_allocation, box_rows, maxplus_cost};

/// Options of `allocation-ucb`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AllocationUcbOptions {
    /// Uniform random allocations before the model is trusted.
    pub initial_random: usize,
    /// `delta` of the `beta_t` rule.
    pub delta: f64,
    /// Multiplier of Srinivas et al.'s `beta_t`.
    pub beta_scale: f64,
    /// Largest per-task species box searched exactly (rows).
    pub max_rows: usize,
    pub maps: MapConfig,
}

impl Default for AllocationUcbOptions {
    fn default() -> Self {
        AllocationUcbOptions {
            initial_random: 3,
            delta: 0.1,
            beta_scale: 0.03,
            max_rows: 200_000,
            maps: MapConfig {
                gp: GpConfig {
                    kernel: KernelKind::Ard,
                    ..GpConfig::default()
                },
                ..MapConfig::default()
            },
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct AllocationUcb {
    options: AllocationUcbOptions,
}

impl AllocationUcb {
    pub fn new(options: AllocationUcbOptions) -> Self {
        AllocationUcb { options }
    }

    /// `beta_t` for the `t`-th observation over a domain of `size` allocations.
    pub fn beta(&self, t: usize, size: f64) -> f64 {
        let t = t.max(1) as f64;
        let pi2 = std::f64::consts::PI * std::f64::consts::PI;
        self.options.beta_scale
            * 2.0
            * (size.max(1.0) * t * t * pi2 / (6.0 * self.options.delta)).ln()
    }
}

impl Strategy for AllocationUcb {
    fn map_config(&self) -> MapConfig {
        self.options.maps.clone()
    }

    fn propose(&mut self, ctx: &Context, rng: &mut ChaCha8Rng) -> Result<Proposal, StrategyError> {
        if ctx.history.len() < self.options.initial_random {
            let mut random = RandomAllocation;
            let mut proposal = random.propose(ctx, rng)?;
            proposal.reason = "initial-random".into();
            return Ok(proposal);
        }
        let rows_count: f64 = ctx.available.iter().map(|&n| f64::from(n) + 1.0).product();
        if rows_count > self.options.max_rows as f64
            || maxplus_cost(ctx.available) * ctx.n_tasks as f64 > 5e8
        {
            return Err(StrategyError::Infeasible(format!(
                "the team's species box has {rows_count:.3e} rows per task, above max_rows"
            )));
        }
        let rows = box_rows(ctx.available);
        let dim = ctx.team.active_traits().len();
        let normalised: Vec<_> = rows
            .iter()
            .map(|row| ctx.team.normalise(&ctx.team.aggregate_row(row)))
            .collect();
        let x = DMatrix::from_fn(rows.len(), dim, |i, k| normalised[i][k]);
        let size = allocation_count_for(ctx.available, ctx.n_tasks);
        let w = self.beta(ctx.history.len(), size).max(0.0).sqrt();
        let mut ucb = Vec::with_capacity(ctx.n_tasks);
        for task in 0..ctx.n_tasks {
            let (mu, sd) = ctx.maps.predict(task, &x)?;
            ucb.push(
                mu.iter()
                    .zip(&sd)
                    .map(|(m, s)| m + w * s)
                    .collect::<Vec<f64>>(),
            );
        }
        let (_, allocation) = best_allocation(ctx.available, &ucb, f64::INFINITY)
            .ok_or_else(|| StrategyError::Infeasible("no allocation to choose from".into()))?;
        Ok(Proposal {
            allocation: Allocation::from_rows_unchecked(allocation),
            target: None,
            reason: "ucb".into(),
        })
    }
}

/// The number of allocations of `available` robots to `n_tasks` tasks (idle allowed).
fn allocation_count_for(available: &[u32], n_tasks: usize) -> f64 {
    available
        .iter()
        .map(|&n| {
            // C(n + M, M): ways to split n robots over M tasks and idle.
            (1..=n_tasks).fold(1.0, |acc, k| acc * (f64::from(n) + k as f64) / k as f64)
        })
        .product()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn beta_grows_with_time_and_domain_size() {
        let s = AllocationUcb::new(AllocationUcbOptions::default());
        assert!(s.beta(100, 1e6) > s.beta(10, 1e6));
        assert!(s.beta(10, 1e7) > s.beta(10, 1e3));
        let want = 0.03 * 2.0 * (1e6_f64 * 100.0 * std::f64::consts::PI.powi(2) / 0.6).ln();
        assert!((s.beta(10, 1e6) - want).abs() < 1e-12);
    }

    #[test]
    fn allocations_are_counted_with_idle_robots() {
        // 2 robots over 3 tasks or idle: C(5, 3) = 10; times 1 robot: 4.
        assert_eq!(allocation_count_for(&[2, 1], 3), 40.0);
    }
}

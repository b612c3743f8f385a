//! Demonstration logs for benchmark problems, generated the way the paper's appendix describes:
//! random allocations of the problem's team (each robot to a task or idle, uniformly), scored by
//! the noise-free ground truth, kept when their total lies in a band of sub-optimal quality
//! (`[mean + lo std, mean + hi std]` of the generated totals; the paper keeps `[1, 2]`), then
//! given small noise (the problem's `noise_sd`; for `emergency` problems the rewards of one
//! episode).

use rand_chacha::ChaCha8Rng;

use super::Problem;
use crate::domain::DemonstrationSpec;

/// How many random allocations are drawn per demonstration wanted (about 13 % survive the
/// default band).
const DRAWS_PER_KEPT: usize = 12;

/// `count` demonstrations of `problem`'s team whose totals fall in `band` (in standard deviations
/// of random allocations' totals above their mean). Fewer are returned only if the band is so
/// narrow that 100 draws per wanted demonstration do not fill it.
pub fn generate(
    problem: &Problem,
    count: usize,
    band: (f64, f64),
    rng: &mut ChaCha8Rng,
) -> anyhow::Result<Vec<DemonstrationSpec>> {
    let draw = |rng: &mut ChaCha8Rng| problem.random_allocation(rng);
    // The band is set on a first sample of random allocations.
    let sample: Vec<f64> = (0..(count * DRAWS_PER_KEPT).max(200))
        .map(|_| problem.expected_total(&draw(rng)))
        .collect();
    let mean = sample.iter().sum::<f64>() / sample.len() as f64;
    let sd =
        (sample.iter().map(|t| (t - mean) * (t - mean)).sum::<f64>() / sample.len() as f64).sqrt();
    let (lo, hi) = (mean + band.0 * sd, mean + band.1 * sd);
    let species = problem.team.specs();
    let traits = problem.team.trait_names();
    let mut out = Vec::with_capacity(count);
    for _ in 0..count * 100 {
        if out.len() == count {
            break;
        }
        let allocation = draw(rng);
        let expected = problem.expected_rewards(&allocation);
        let total: f64 = expected.iter().sum();
        if total < lo || total > hi {
            continue;
        }
        let rewards = problem.observe(&allocation, rng)?;
        out.push(DemonstrationSpec {
            traits: traits.clone(),
            species: species.clone(),
            allocation: allocation.rows().to_vec(),
            rewards,
        });
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::Allocation;
    use rand::SeedableRng;

    #[test]
    fn demonstrations_are_sub_optimal_feasible_and_reproducible() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/paper-problems.json");
        let problem = super::super::load_problems(&path, Some(&["paper-team-2".to_string()]))
            .unwrap()
            .remove(0);
        let a = generate(&problem, 30, (1.0, 2.0), &mut ChaCha8Rng::seed_from_u64(4)).unwrap();
        let b = generate(&problem, 30, (1.0, 2.0), &mut ChaCha8Rng::seed_from_u64(4)).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.len(), 30);
        for d in &a {
            let x = Allocation::new(d.allocation.clone(), &problem.team, 3).unwrap();
            let total = problem.expected_total(&x);
            assert!(
                total < 0.95 * problem.optimum,
                "a demonstration is sub-optimal: {total}"
            );
        }
    }
}

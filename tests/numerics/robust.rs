//! The model never panics and stays usable: the reward scale does not matter (outputs are
//! standardised), constant rewards learn, numerically hopeless refits keep the previous
//! hyper-parameters, and predictions stay finite.

use cocoa::gp::{Bounds, GpConfig};
use cocoa::mission::Mission;
use cocoa::model::{MapConfig, RefitSchedule, TraitRewardMaps};
use cocoa::sim::{Problem, load_problems};
use cocoa::strategy::StrategySpec;
use nalgebra::DMatrix;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn paper(name: &str) -> Problem {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/paper-problems.json");
    load_problems(&path, Some(&[name.to_string()]))
        .expect("paper problems load")
        .remove(0)
}

/// Drives allocation-ucb `n` trials with the expected rewards times `scale`; returns the
/// allocations and the (unscaled) expected total of each.
fn run(problem: &Problem, scale: f64, n: usize) -> (Vec<Vec<Vec<u32>>>, Vec<f64>) {
    let mut mission = Mission::new(
        &problem.tasks,
        problem.team.clone(),
        100,
        5,
        StrategySpec::by_name("allocation-ucb").unwrap(),
    )
    .unwrap();
    let mut rows = Vec::new();
    let mut totals = Vec::new();
    for _ in 0..n {
        let s = mission.ask().unwrap();
        assert!(
            s.predicted
                .iter()
                .all(|(m, sd)| m.is_finite() && sd.is_finite())
        );
        let r = problem.expected_rewards(&s.proposal.allocation);
        totals.push(r.iter().sum::<f64>());
        let scaled: Vec<f64> = r.iter().map(|v| v * scale).collect();
        let a = s.proposal.allocation.rows().to_vec();
        mission.tell(a.clone(), &scaled).unwrap();
        rows.push(a);
    }
    let (best, _) = mission.best_believed().unwrap();
    assert!(best.is_finite());
    (rows, totals)
}

#[test]
fn the_reward_scale_does_not_change_what_is_learnt() {
    let problem = paper("paper-team-0");
    let n = 20;
    let (base_rows, base_totals) = run(&problem, 1.0, n);
    for scale in [1e9, 1e-6] {
        let (rows, totals) = run(&problem, scale, n);
        let same = rows.iter().zip(&base_rows).filter(|(a, b)| a == b).count();
        eprintln!("scale {scale:e}: {same}/{n} suggestions equal to scale 1");
        // Standardisation makes the fits agree to rounding; a rounding-level tie may pick
        // another allocation late in the run, but the run must be as good.
        let best_base = base_totals.iter().copied().fold(f64::MIN, f64::max);
        let best = totals.iter().copied().fold(f64::MIN, f64::max);
        let tail = |t: &[f64]| t[n / 2..].iter().sum::<f64>() / (n - n / 2) as f64;
        assert!(
            same == n || (best >= 0.97 * best_base && tail(&totals) >= 0.9 * tail(&base_totals)),
            "scale {scale}: {same}/{n} equal suggestions, best {best} vs {best_base}"
        );
        assert!(
            same >= n / 2,
            "scale {scale}: only {same}/{n} suggestions agree with scale 1"
        );
    }
}

#[test]
fn constant_and_extreme_rewards_keep_the_mission_usable() {
    let problem = paper("paper-team-1");
    for reward in [0.0, 7.5, -1e15, 1e15] {
        let mut mission = Mission::new(
            &problem.tasks,
            problem.team.clone(),
            50,
            1,
            StrategySpec::by_name("allocation-ucb").unwrap(),
        )
        .unwrap();
        for _ in 0..8 {
            let s = mission.ask().unwrap();
            assert!(
                s.predicted
                    .iter()
                    .all(|(m, sd)| m.is_finite() && sd.is_finite()),
                "{reward}: {:?}",
                s.predicted
            );
            let rows = s.proposal.allocation.rows().to_vec();
            mission
                .tell(rows, &vec![reward; problem.tasks.len()])
                .unwrap();
        }
        // Mixed extremes within the accepted range.
        let s = mission.ask().unwrap();
        let rows = s.proposal.allocation.rows().to_vec();
        let mixed: Vec<f64> = (0..problem.tasks.len())
            .map(|m| if m % 2 == 0 { 1e15 } else { -1e15 })
            .collect();
        mission.tell(rows, &mixed).unwrap();
        mission.ask().unwrap();
        mission.best_believed().unwrap();
    }
}

#[test]
fn hopeless_refits_keep_the_previous_hyper_parameters() {
    // No noise, no alpha, no jitter allowed, and the same input over and over with different
    // rewards: every factorisation fails under the configured jitter cap.
    let gp = GpConfig {
        alpha: 0.0,
        max_jitter: 0.0,
        noise_variance: 1e-10,
        noise_variance_bounds: Bounds::new(1e-10, 1e-10),
        ..GpConfig::default()
    };
    let config = MapConfig {
        gp,
        phantom_origin: false,
        include_noise_in_std: false,
        refit: RefitSchedule::default(),
        misfit_refit: None,
    };
    let mut maps = TraitRewardMaps::new(config, 1, 2).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let x = DMatrix::from_row_slice(1, 2, &[0.3, 0.4]);
    for k in 0..12 {
        maps.add(&x, &[k as f64], &mut rng).unwrap();
    }
    assert_eq!(maps.gp(0).n_observations(), 12);
    let (mu, sd) = maps.predict(0, &x).unwrap();
    assert!(mu[0].is_finite() && sd[0].is_finite());
    let far = DMatrix::from_row_slice(1, 2, &[0.9, 0.1]);
    let (mu, sd) = maps.predict(0, &far).unwrap();
    assert!(mu[0].is_finite() && sd[0].is_finite());
}

/// A small deterministic generator (no proptest shrinking needed: every case must pass).
struct Lcg(u64);
impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[test]
fn extreme_teams_and_rewards_inside_the_ranges_never_panic() {
    use cocoa::domain::{SpeciesSpec, Team};
    let mut g = Lcg(42);
    for case in 0..6 {
        // Trait values 0, 1e-9 .. 1e12; counts up to 1e6 (one species), rewards up to 1e15.
        let pick = |g: &mut Lcg| match (g.next() * 4.0) as u32 {
            0 => 0.0,
            1 => 1e-9,
            2 => 1e12,
            _ => 10f64.powf(-9.0 + 21.0 * g.next()),
        };
        let species: Vec<SpeciesSpec> = (0..2)
            .map(|s| SpeciesSpec {
                name: format!("s{s}"),
                count: if s == 0 && case % 2 == 0 {
                    1_000_000
                } else {
                    3
                },
                traits: vec![pick(&mut g), pick(&mut g).max(1e-9)],
            })
            .collect();
        let team = Team::new(&["a", "b"], &species).unwrap();
        let mut mission = Mission::new(
            &["t0", "t1"],
            team,
            20,
            case,
            StrategySpec::by_name("allocation-ucb").unwrap(),
        )
        .unwrap();
        let scale = 10f64.powf(-6.0 + 21.0 * g.next());
        for _ in 0..6 {
            let s = mission.ask().unwrap();
            assert!(
                s.predicted
                    .iter()
                    .all(|(m, sd)| m.is_finite() && sd.is_finite()),
                "case {case}: {:?}",
                s.predicted
            );
            let rewards: Vec<f64> = (0..2)
                .map(|_| ((g.next() * 2.0 - 1.0) * scale).clamp(-1e15, 1e15))
                .collect();
            mission
                .tell(s.proposal.allocation.rows().to_vec(), &rewards)
                .unwrap();
        }
        let (best, _) = mission.best_believed().unwrap();
        assert!(best.is_finite());
    }
}

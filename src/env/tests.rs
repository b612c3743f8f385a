//! The scenario's behaviour: the reference's closed forms, its fire-fighting quirk and the fix,
//! reproducibility, the arena's walls, collision avoidance and the edge cases.

use std::f64::consts::PI;

use proptest::prelude::*;

use super::*;
use crate::env::geometry::ARENA;

fn scenario(options: Options) -> Emergency {
    Emergency::paper(options).unwrap()
}

fn with(f: impl FnOnce(&mut Options)) -> Emergency {
    let mut options = Options::default();
    f(&mut options);
    scenario(options)
}

fn idle() -> Vec<Vec<u32>> {
    vec![vec![0; 4]; 3]
}

#[test]
fn reference_coverage_is_the_overlap_free_closed_form() {
    let env = with(|o| o.coverage = CoverageArea::Reference);
    let radii = PAPER_SPECIES.map(|(_, t)| t.sensing_radius);
    for row in [
        [0, 0, 4, 1],
        [1, 1, 0, 0],
        [5, 4, 6, 3],
        [0, 0, 2, 0],
        [3, 0, 0, 0],
    ] {
        let want = (PI
            * row
                .iter()
                .zip(&radii)
                .map(|(&x, r)| f64::from(x) * r * r)
                .sum::<f64>()
            / 6.4)
            .min(1.0);
        for seed in [1, 2] {
            let got = env.task_episode(Task::Coverage, &row, seed).unwrap();
            assert!((got - want).abs() < 1e-12, "{row:?}: {got} vs {want}");
        }
    }
    // The team's hand-set optimum: 3.84531 / 6.4.
    let got = env.task_episode(Task::Coverage, &[0, 0, 4, 1], 1).unwrap();
    assert!((got - 0.600_83).abs() < 1e-5, "{got}");
    // Zero or one robot, whoever it is: the area of a D disc.
    for row in [[0, 0, 0, 0], [1, 0, 0, 0], [0, 0, 1, 0]] {
        let got = env.task_episode(Task::Coverage, &row, 3).unwrap();
        assert!(
            (got - PI * 0.24 * 0.24 / 6.4).abs() < 1e-12,
            "{row:?}: {got}"
        );
        assert!((got - 0.028_274_3).abs() < 1e-7);
    }
}

#[test]
fn exact_coverage_counts_overlaps_once_and_is_below_the_reference() {
    let exact = scenario(Options::default());
    let reference = with(|o| o.coverage = CoverageArea::Reference);
    // Seven C robots: 7 x 0.916 m^2 > 6.4 m^2 without overlaps, so the reference says 1; Lloyd's
    // cells spread them out but their discs overlap and spill over the walls.
    let row = [0, 0, 7, 0];
    let r_exact = exact.task_episode(Task::Coverage, &row, 5).unwrap();
    let r_reference = reference.task_episode(Task::Coverage, &row, 5).unwrap();
    assert_eq!(r_reference, 1.0);
    assert!(r_exact > 0.5 && r_exact < 0.95, "{r_exact}");
    // One robot alone drives to the arena's centre: its whole disc counts.
    let one = exact
        .task_episode(Task::Coverage, &[0, 0, 1, 0], 2)
        .unwrap();
    assert!((one - PI * 0.54 * 0.54 / 6.4).abs() < 1e-6, "{one}");
    // Two small discs far apart: no overlap, so both measures agree.
    let two = exact
        .task_episode(Task::Coverage, &[2, 0, 0, 0], 4)
        .unwrap();
    let two_reference = reference
        .task_episode(Task::Coverage, &[2, 0, 0, 0], 4)
        .unwrap();
    assert!(
        (two - two_reference).abs() < 1e-9,
        "{two} vs {two_reference}"
    );
}

#[test]
fn debris_of_four_b_and_one_d_averages_the_hand_set_score() {
    // 4 B (payload 5, 0.1 m/s) deliver once each, D (payload 2, 0.15 m/s effective) twice:
    // (4 5 + 2 2) / 45 = 0.533.
    let env = with(|o| o.avoidance = Avoidance::None);
    let estimate = env.estimate(Task::Debris, &[0, 4, 0, 1], 100, 7).unwrap();
    assert!(
        (estimate.mean - 0.533).abs() < 0.02,
        "debris mean {} +- {}",
        estimate.mean,
        estimate.standard_error
    );
}

#[test]
fn the_reference_credits_water_at_the_refill_point_and_the_fix_at_the_fire() {
    let refill = with(|o| o.fire_credit = FireCredit::Refill);
    let fire = with(|o| o.fire_credit = FireCredit::Fire);
    let mut early = 0;
    for seed in 0..20 {
        // One A robot: the credit rule does not change how it moves, only when it counts.
        let a = refill
            .task_episode(Task::Fire, &[1, 0, 0, 0], seed)
            .unwrap();
        let b = fire.task_episode(Task::Fire, &[1, 0, 0, 0], seed).unwrap();
        let unit = 4.0 / 45.0;
        let gap = (a - b) / unit;
        assert!(
            (gap - gap.round()).abs() < 1e-9 && (0.0..=1.0).contains(&gap.round()),
            "seed {seed}: refill {a}, fire {b}"
        );
        early += usize::from(gap.round() == 1.0);
    }
    // The robot ends most episodes between a refill and the fire: the reference is a unit
    // ahead there.
    assert!(early >= 5, "refill ahead in {early} of 20 episodes");
    // Over a short episode the robot reaches the water (about 1.5 m away) but not the fire:
    // the reference already credits a load, the fix nothing.
    let short = |credit| {
        with(|o| {
            o.fire_credit = credit;
            o.steps = 800;
        })
        .task_episode(Task::Fire, &[1, 0, 0, 0], 3)
        .unwrap()
    };
    assert!((short(FireCredit::Refill) - 4.0 / 45.0).abs() < 1e-12);
    assert_eq!(short(FireCredit::Fire), 0.0);
}

#[test]
fn a_seed_reproduces_an_episode_and_another_seed_changes_it() {
    let env = scenario(Options::default());
    let rows = vec![vec![4, 0, 0, 1], vec![0, 4, 0, 1], vec![0, 0, 4, 1]];
    let a = env.episode(&rows, 42).unwrap();
    assert_eq!(a, env.episode(&rows, 42).unwrap());
    assert_eq!(
        env.traced_episode(&rows, 42, 1).unwrap(),
        env.traced_episode(&rows, 42, 1).unwrap()
    );
    let others: Vec<[f64; 3]> = (43..48).map(|s| env.episode(&rows, s).unwrap()).collect();
    assert!(
        others.iter().any(|o| o != &a),
        "five other seeds, the same rewards"
    );
    // A task's episode does not depend on what the other tasks get.
    let mut changed = rows.clone();
    changed[1] = vec![0, 1, 0, 0];
    assert_eq!(env.episode(&changed, 42).unwrap()[0], a[0]);
    assert_eq!(env.episode(&changed, 42).unwrap()[2], a[2]);
}

#[test]
fn the_barrier_keeps_shuttling_robots_apart() {
    // Eight robots crowd the same two regions.
    let closest = |avoidance| {
        let env = with(|o| {
            o.avoidance = avoidance;
            o.steps = 1200;
        });
        let mut rows = idle();
        rows[1] = vec![2, 2, 2, 2];
        let traces = env.traced_episode(&rows, 9, 1).unwrap();
        let paths = &traces[1].paths;
        let mut closest = f64::INFINITY;
        // From step 100 on (robots may start closer than the safety distance).
        for t in 100..paths[0].len() {
            for i in 0..paths.len() {
                for j in i + 1..paths.len() {
                    closest = closest.min((paths[i][t] - paths[j][t]).norm());
                }
            }
        }
        (closest, traces[1].barrier)
    };
    let (without, _) = closest(Avoidance::None);
    let (with_barrier, stats) = closest(Avoidance::Barrier);
    // The certificate acts on the controlled points through the unicycle map, whose turn-rate
    // cap and the speed caps let a pair come closer than 0.17 m at times; without it robots
    // drive nearly through each other.
    assert!(with_barrier > 0.03, "{with_barrier}");
    assert!(without < 0.25 * with_barrier, "{without} vs {with_barrier}");
    assert!(stats.active_steps > 0 && stats.capped == 0, "{stats:?}");
}

#[test]
fn edge_cases_no_robot_one_robot_every_robot() {
    for coverage in [CoverageArea::Exact, CoverageArea::Reference] {
        let env = with(|o| o.coverage = coverage);
        let none = env.episode(&idle(), 1).unwrap();
        assert_eq!(none[..2], [0.0, 0.0]);
        let want = match coverage {
            CoverageArea::Exact => 0.0,
            CoverageArea::Reference => PI * 0.24 * 0.24 / 6.4,
        };
        assert!((none[2] - want).abs() < 1e-12);
        // One robot per task.
        let one = env
            .episode(&[vec![1, 0, 0, 0], vec![0, 1, 0, 0], vec![0, 0, 0, 1]], 2)
            .unwrap();
        assert!((one[0] * 45.0 - (one[0] * 45.0 / 4.0).round() * 4.0).abs() < 1e-9);
        assert!(one[0] > 0.0 && one[1] > 0.0 && one[2] > 0.0, "{one:?}");
        // The whole team [5, 4, 6, 3] on each task in turn.
        for task in 0..3 {
            let mut rows = idle();
            rows[task] = vec![5, 4, 6, 3];
            let r = env.episode(&rows, 3).unwrap();
            assert!(r.iter().all(|v| (0.0..=1.0).contains(v)), "{r:?}");
            assert!(r[task] > 0.5, "task {task} with everyone: {r:?}");
        }
    }
    // Traced, an empty task has no paths and the same reward.
    let traces = scenario(Options::default())
        .traced_episode(&idle(), 1, 10)
        .unwrap();
    assert!(traces.iter().all(|t| t.paths.is_empty() && t.reward == 0.0));
}

#[test]
fn bad_allocations_and_options_are_refused_with_their_reason() {
    let env = scenario(Options::default());
    assert_eq!(
        env.episode(&[vec![0; 4], vec![0; 4]], 1),
        Err(EnvError::Tasks {
            expected: 3,
            found: 2
        })
    );
    assert_eq!(
        env.episode(&[vec![0; 4], vec![0; 3], vec![0; 4]], 1),
        Err(EnvError::Row {
            task: "debris-removal",
            expected: 4,
            found: 3
        })
    );
    let too_many = env.episode(&[vec![0; 4], vec![0; 4], vec![u32::MAX, 1, 0, 0]], 1);
    assert!(
        matches!(too_many, Err(EnvError::TooManyRobots { robots, .. }) if robots == u64::from(u32::MAX) + 1)
    );
    assert_eq!(
        env.estimate(Task::Fire, &[1, 0, 0, 0], 0, 1),
        Err(EnvError::Episodes)
    );
    let bad_steps = Emergency::paper(Options {
        steps: 0,
        ..Options::default()
    });
    assert!(matches!(bad_steps, Err(EnvError::Steps { found: 0, .. })));
    let bad_trait = Emergency::new(
        vec![SpeciesTraits {
            speed: f64::NAN,
            water: 1.0,
            payload: 1.0,
            sensing_radius: 0.1,
        }],
        Options::default(),
    );
    assert!(matches!(
        bad_trait,
        Err(EnvError::Trait { field: "speed", .. })
    ));
    assert_eq!(
        Emergency::new(vec![], Options::default()),
        Err(EnvError::NoSpecies)
    );
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(24))]

    /// Whatever the allocation and the seed, every robot stays in the arena at every step.
    #[test]
    fn no_robot_ever_leaves_the_arena(
        rows in proptest::collection::vec(proptest::collection::vec(0u32..4, 4), 3),
        seed in any::<u64>(),
        avoid in any::<bool>(),
    ) {
        let env = with(|o| {
            o.steps = 400;
            o.avoidance = if avoid { Avoidance::Barrier } else { Avoidance::None };
        });
        for trace in env.traced_episode(&rows, seed, 1).unwrap() {
            for path in &trace.paths {
                prop_assert_eq!(path.len(), trace.steps + 1);
                for p in path {
                    prop_assert!(ARENA.contains(*p), "{:?} left the arena at {:?}", trace.task, p);
                }
            }
            prop_assert!((0.0..=1.0).contains(&trace.reward));
        }
    }
}

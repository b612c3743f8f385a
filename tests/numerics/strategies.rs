//! The ask/tell engine and its strategies on the paper's problems: feasibility, CMTAB's
//! structures against the reference code's verified figures, determinism, persistence.

use cocoa::mission::Mission;
use cocoa::sim::{Problem, load_problems};
use cocoa::strategy::{StrategySpec, StrategyState};

fn paper(names: &[&str]) -> Vec<Problem> {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/paper-problems.json");
    let names: Vec<String> = names.iter().map(|s| s.to_string()).collect();
    load_problems(&path, Some(&names)).expect("paper problems load")
}

fn mission(problem: &Problem, strategy: &str, seed: u64) -> Mission {
    Mission::new(
        &problem.tasks,
        problem.team.clone(),
        400,
        seed,
        StrategySpec::by_name(strategy).unwrap(),
    )
    .unwrap()
}

/// Asks and tells `n` times with the expected rewards; returns the allocations.
fn drive(mission: &mut Mission, problem: &Problem, n: usize) -> Vec<Vec<Vec<u32>>> {
    (0..n)
        .map(|_| {
            let s = mission.ask().unwrap();
            let rows = s.proposal.allocation.rows().to_vec();
            let rewards = problem.expected_rewards(&s.proposal.allocation);
            mission.tell(rows.clone(), &rewards).unwrap();
            rows
        })
        .collect()
}

#[test]
fn cmtab_initial_balls_match_the_reference_counts() {
    // The reference's strict-IP filter of the 1000-element coarse set keeps these many balls
    // (verified there with an exact solver).
    let want = [
        ("paper-team-0", 64),
        ("paper-team-1", 46),
        ("paper-team-2", 58),
        ("paper-team-3", 40),
        ("paper-team-4", 52),
        ("paper-team-5", 52),
        ("paper-team-6", 58),
    ];
    let names: Vec<&str> = want.iter().map(|w| w.0).collect();
    for (problem, (name, balls)) in paper(&names).iter().zip(want) {
        let mut m = mission(problem, "cmtab", 1);
        m.ask().unwrap();
        let StrategyState::Cmtab(cmtab) = m.strategy() else {
            panic!("cmtab")
        };
        let zooming = cmtab.zooming().unwrap();
        assert_eq!(
            zooming.coarse_size, 1000,
            "|Y_D| = 10^3 for 3 tasks and 3 traits"
        );
        // One ball was pulled by the first ask and may have spawned children; count the
        // initial ones (never pulled, initial radius) plus the pulled one.
        let initial = zooming
            .balls
            .iter()
            .filter(|b| {
                b.center
                    .iter()
                    .all(|c| [0.2, 0.4, 0.6].iter().any(|v| (c - v).abs() < 1e-12))
            })
            .count();
        assert_eq!(initial, balls, "{name}");
        assert_eq!((zooming.lo, zooming.hi, zooming.one), (10, 30, 50));
    }
}

#[test]
fn every_strategy_proposes_only_feasible_allocations() {
    let problems = paper(&["paper-team-1"]);
    let problem = &problems[0];
    for name in StrategySpec::NAMES {
        let mut m = mission(problem, name, 7);
        for rows in drive(&mut m, problem, 25) {
            assert!(
                cocoa::domain::Allocation::new(rows.clone(), &problem.team, 3).is_ok(),
                "{name} proposed {rows:?}"
            );
        }
        assert_eq!(m.history().len(), 25);
    }
}

#[test]
fn same_seed_same_run_and_other_seed_other_run() {
    let problems = paper(&["paper-team-2"]);
    let problem = &problems[0];
    for name in ["cmtab", "us", "random"] {
        let a = drive(&mut mission(problem, name, 11), problem, 15);
        let b = drive(&mut mission(problem, name, 11), problem, 15);
        assert_eq!(a, b, "{name} is deterministic for a seed");
    }
    let a = drive(&mut mission(problem, "random", 11), problem, 5);
    let c = drive(&mut mission(problem, "random", 12), problem, 5);
    assert_ne!(a, c, "another seed gives another random run");
}

#[test]
fn a_restored_mission_continues_identically() {
    let problems = paper(&["paper-team-5"]);
    let problem = &problems[0];
    for name in StrategySpec::NAMES {
        let mut original = mission(problem, name, 3);
        drive(&mut original, problem, 12);
        let saved = serde_json::to_string(&original).unwrap();
        let mut restored: Mission = serde_json::from_str(&saved).unwrap();
        let a = drive(&mut original, problem, 8);
        let b = drive(&mut restored, problem, 8);
        assert_eq!(a, b, "{name} continues identically after a round trip");
    }
}

#[test]
fn observations_of_unproposed_allocations_are_learned_from() {
    let problems = paper(&["paper-team-1"]);
    let problem = &problems[0];
    let mut m = mission(problem, "cmtab", 5);
    let best = problem.optimum_allocation.clone();
    let rewards = problem.expected_rewards(&best);
    m.tell(best.rows().to_vec(), &rewards).unwrap();
    let predicted = m.predict_allocation(&best).unwrap();
    for ((mean, _), want) in predicted.iter().zip(&rewards) {
        assert!(
            (mean - want).abs() < 0.05 * want.abs().max(1.0),
            "{mean} vs {want}"
        );
    }
    // Bad observations change nothing.
    assert!(
        m.tell(vec![vec![99, 0, 0, 0], vec![0; 4], vec![0; 4]], &rewards)
            .is_err()
    );
    assert!(m.tell(best.rows().to_vec(), &[1.0, f64::NAN, 1.0]).is_err());
    assert!(m.tell(best.rows().to_vec(), &[1.0]).is_err());
    assert_eq!(m.history().len(), 1);
}

#[test]
fn cmtab_moves_to_its_final_phase_and_keeps_learning() {
    let problems = paper(&["paper-team-1"]);
    let problem = &problems[0];
    // A short horizon makes the zooming loop end early.
    let mut m = Mission::new(
        &problem.tasks,
        problem.team.clone(),
        30,
        2,
        StrategySpec::by_name("cmtab").unwrap(),
    )
    .unwrap();
    drive(&mut m, problem, 40);
    let StrategyState::Cmtab(cmtab) = m.strategy() else {
        panic!("cmtab")
    };
    assert!(cmtab.in_final_phase());
    assert_eq!(m.history().len(), 40);
    assert!(
        m.maps().gp(0).n_observations() >= 40,
        "the final phase still feeds the maps"
    );
}

#[test]
fn demonstrations_that_point_to_the_optimum_pull_the_first_suggestion_towards_it() {
    use cocoa::domain::{Demonstration, DemonstrationSpec};
    use cocoa::strategy::AllocationUcbOptions;
    let problems = paper(&["paper-team-2"]);
    let problem = &problems[0];
    let species = problem.team.specs();
    let traits = problem.team.trait_names();
    // Demonstrations: the optimum and poorer allocations, with their true rewards.
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(9);
    let mut specs = cocoa::sim::demos::generate(problem, 40, (0.0, 2.0), &mut rng).unwrap();
    specs.push(DemonstrationSpec {
        traits: traits.clone(),
        species: species.clone(),
        allocation: problem.optimum_allocation.rows().to_vec(),
        rewards: problem.expected_rewards(&problem.optimum_allocation),
    });
    let demos: Vec<Demonstration> = specs
        .iter()
        .map(|d| Demonstration::from_spec(d, problem.team.traits(), 3).unwrap())
        .collect();
    let spec = StrategySpec::AllocationUcb(AllocationUcbOptions {
        initial_random: 0,
        ..AllocationUcbOptions::default()
    });
    let first = |warm: bool| {
        let mut m =
            Mission::new(&problem.tasks, problem.team.clone(), 400, 1, spec.clone()).unwrap();
        if warm {
            m.add_demonstrations(demos.clone()).unwrap();
        }
        let s = m.ask().unwrap();
        (
            problem.expected_total(&s.proposal.allocation),
            s.predicted.iter().map(|p| p.0).sum::<f64>(),
        )
    };
    let (cold, cold_predicted) = first(false);
    let (warm, warm_predicted) = first(true);
    assert!(
        warm > 0.85 * problem.optimum,
        "warm first suggestion {warm} of optimum {}",
        problem.optimum
    );
    assert!(
        warm > cold + 0.2 * problem.optimum,
        "warm {warm} vs cold {cold}"
    );
    assert!(
        warm_predicted > cold_predicted,
        "the warm model expects reward where the demonstrations found it"
    );
}

#[test]
fn allocation_ucb_searches_teams_too_large_for_the_exact_search_by_transfers() {
    use cocoa::domain::{SpeciesSpec, Team};
    use cocoa::sim::GroundTruth;
    // 5 tasks, 6 species of 12 robots, 3 traits: a task's box has 13^6 = 4.8e6 rows.
    let traits: Vec<String> = ["speed", "payload", "sensing"].map(String::from).to_vec();
    let q = [
        [3.0, 1.0, 0.5],
        [1.0, 4.0, 0.2],
        [0.5, 0.5, 3.0],
        [2.0, 2.0, 1.0],
        [4.0, 0.1, 1.5],
        [0.2, 3.0, 2.5],
    ];
    let species: Vec<SpeciesSpec> = q
        .iter()
        .enumerate()
        .map(|(s, t)| SpeciesSpec {
            name: format!("s{s}"),
            count: 12,
            traits: t.to_vec(),
        })
        .collect();
    let team = Team::new(&traits, &species).unwrap();
    // Each task peaks at the aggregate of its row of a feasible target allocation.
    let target: Vec<Vec<u32>> = vec![
        vec![3, 0, 1, 2, 0, 1],
        vec![0, 4, 0, 1, 2, 0],
        vec![2, 1, 3, 0, 1, 2],
        vec![1, 2, 2, 3, 0, 0],
        vec![0, 1, 0, 2, 4, 3],
    ];
    let mu: Vec<Vec<f64>> = target
        .iter()
        .map(|row| team.aggregate_row(row).to_vec())
        .collect();
    // Widths of a tenth of the team's totals, peaks of 10.
    let var_row: Vec<f64> = team.totals().iter().map(|t| (0.1 * t).powi(2)).collect();
    let var = vec![var_row.clone(); 5];
    let truth = GroundTruth::GaussianBump {
        scale: 10.0 * 2.0 * std::f64::consts::PI * var_row.iter().product::<f64>().sqrt(),
        mu,
        var,
    };
    let reward = |rows: &[Vec<u32>]| -> Vec<f64> {
        rows.iter()
            .enumerate()
            .map(|(m, row)| truth.reward(m, team.aggregate_row(row).as_slice()))
            .collect()
    };
    let tasks: Vec<String> = (0..5).map(|m| format!("t{m}")).collect();
    let run = |strategy: &str, seed: u64| {
        let mut mission = Mission::new(
            &tasks,
            team.clone(),
            60,
            seed,
            StrategySpec::by_name(strategy).unwrap(),
        )
        .unwrap();
        let mut best = f64::NEG_INFINITY;
        let mut trail = Vec::new();
        for _ in 0..60 {
            let s = mission.ask().unwrap();
            let rows = s.proposal.allocation.rows().to_vec();
            for sp in 0..6 {
                assert!(rows.iter().map(|r| r[sp]).sum::<u32>() <= 12, "{rows:?}");
            }
            let r = reward(&rows);
            best = best.max(r.iter().sum());
            trail.push((rows.clone(), s.proposal.reason.clone()));
            mission.tell(rows, &r).unwrap();
        }
        (best, trail)
    };
    let (best, trail) = run("allocation-ucb", 3);
    assert!(
        trail[cocoa::strategy::DEFAULT_INITIAL_RANDOM..]
            .iter()
            .all(|(_, reason)| reason == "ucb-transfer")
    );
    assert_eq!(run("allocation-ucb", 3).1, trail, "same seed, same run");
    let (random_best, _) = run("random", 3);
    // The target allocation earns 50 (10 per task); random search stays far below it.
    assert!(
        best > 40.0,
        "allocation-ucb best {best} of 50 after 60 trials"
    );
    assert!(
        best > random_best + 10.0,
        "allocation-ucb {best} vs random {random_best}"
    );
}

#[test]
fn cmtab_deploys_the_believed_best_once_after_demonstrations_or_a_team_change() {
    use cocoa::domain::Demonstration;
    let problems = paper(&["paper-team-3", "paper-team-5"]);
    let (problem, other) = (&problems[0], &problems[1]);
    let reasons = |m: &mut Mission, n: usize| -> Vec<(String, f64)> {
        (0..n)
            .map(|_| {
                let s = m.ask().unwrap();
                let rewards = problem.expected_rewards(&s.proposal.allocation);
                m.tell(s.proposal.allocation.rows().to_vec(), &rewards)
                    .unwrap();
                (s.proposal.reason, rewards.iter().sum())
            })
            .collect()
    };
    // Cold: never.
    let mut cold = mission(problem, "cmtab", 4);
    let cold_trials = reasons(&mut cold, 5);
    assert!(cold_trials.iter().all(|(r, _)| r != "believed-best"));

    // Warm: the first proposal is the believed best, then zooming resumes.
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(2);
    let demos: Vec<Demonstration> = cocoa::sim::demos::generate(problem, 60, (1.0, 2.0), &mut rng)
        .unwrap()
        .iter()
        .map(|d| Demonstration::from_spec(d, problem.team.traits(), 3).unwrap())
        .collect();
    let best_demo = demos
        .iter()
        .map(|d| d.rewards.iter().sum::<f64>())
        .fold(f64::NEG_INFINITY, f64::max);
    let mut warm = mission(problem, "cmtab", 4);
    warm.add_demonstrations(demos).unwrap();
    let warm_trials = reasons(&mut warm, 3);
    assert_eq!(warm_trials[0].0, "believed-best");
    assert!(warm_trials[1..].iter().all(|(r, _)| r != "believed-best"));
    assert!(
        warm_trials[0].1 > cold_trials[0].1 && warm_trials[0].1 > 0.9 * best_demo,
        "believed best {} vs cold first {} and best demonstration {best_demo}",
        warm_trials[0].1,
        cold_trials[0].1
    );

    // A team change: the maps know the tasks, so the new team starts from their belief.
    let mut changed = mission(problem, "cmtab", 4);
    reasons(&mut changed, 6);
    changed.set_team(other.team.clone()).unwrap();
    assert_eq!(changed.ask().unwrap().proposal.reason, "believed-best");

    // Off by option: the paper's behaviour.
    let spec = StrategySpec::Cmtab(cocoa::strategy::CmtabOptions {
        believed_start: false,
        ..Default::default()
    });
    let mut paper_like = Mission::new(&problem.tasks, problem.team.clone(), 400, 4, spec).unwrap();
    paper_like
        .add_demonstrations(warm.demonstrations().to_vec())
        .unwrap();
    assert_ne!(paper_like.ask().unwrap().proposal.reason, "believed-best");
}

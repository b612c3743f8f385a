//! Demonstration priors have bounded cost: however many demonstrations a mission holds, each
//! task's prior conditions on at most `prior_points` of them and fits on fewer.
//!
//! Timing (release build): `cargo test --release --locked --test numerics demos:: -- --ignored
//! --nocapture` uploads the maximum (10 x 1,000 demonstrations) to an 8-task mission.

use std::time::Instant;

use cocoa::domain::{Demonstration, Team};

use crate::support::big_team;
use cocoa::gp::PriorMean;
use cocoa::mission::{Mission, prior_points};
use cocoa::strategy::StrategySpec;

/// `n` demonstrations starting at index `from`, with a smooth reward per task.
fn demonstrations(team: &Team, from: usize, n: usize, tasks: usize) -> Vec<Demonstration> {
    (from..from + n)
        .map(|k| {
            let rows: Vec<Vec<u32>> = (0..tasks)
                .map(|m| {
                    (0..8)
                        .map(|s| ((m * 5 + s * 3 + k * 11 + k / 7) % 4) as u32)
                        .collect()
                })
                .collect();
            let rewards = rows
                .iter()
                .enumerate()
                .map(|(m, r)| {
                    let x: f64 = r
                        .iter()
                        .enumerate()
                        .map(|(s, &c)| f64::from(c) * (1.0 + ((m + s) % 3) as f64))
                        .sum();
                    (x / 10.0).sin() + 0.01 * (k % 13) as f64
                })
                .collect();
            Demonstration {
                aggregate: rows.iter().map(|r| team.aggregate_row(r)).collect(),
                rewards,
            }
        })
        .collect()
}

fn mission(tasks: usize) -> Mission {
    let names: Vec<String> = (0..tasks).map(|m| format!("t{m}")).collect();
    Mission::new(
        &names,
        big_team(),
        1000,
        9,
        StrategySpec::by_name("allocation-ucb").unwrap(),
    )
    .unwrap()
}

fn prior_sizes(mission: &Mission) -> Vec<usize> {
    (0..mission.n_tasks())
        .map(|m| match mission.maps().prior(m) {
            PriorMean::Gp(gp) => gp.n_observations(),
            _ => 0,
        })
        .collect()
}

#[test]
fn priors_condition_on_a_bounded_subsample() {
    assert_eq!(prior_points(8, 150), 500);
    assert_eq!(prior_points(1, 150), 1000);
    assert_eq!(prior_points(256, 150), 157);
    assert_eq!(prior_points(10_000, 150), 150);
    let team = big_team();
    let mut m = mission(2);
    m.add_demonstrations(demonstrations(&team, 0, 100, 2))
        .unwrap();
    assert_eq!(
        prior_sizes(&m),
        vec![100, 100],
        "few demonstrations: all of them"
    );
    m.add_demonstrations(demonstrations(&team, 100, 1000, 2))
        .unwrap();
    let cap = prior_points(2, 150);
    assert_eq!(prior_sizes(&m), vec![cap, cap]);
    assert_eq!(
        m.demonstrations().len(),
        1100,
        "every demonstration is kept"
    );
    // The mission still learns and answers.
    let s = m.ask().unwrap();
    assert!(
        s.predicted
            .iter()
            .all(|(a, b)| a.is_finite() && b.is_finite())
    );
}

#[test]
#[ignore = "timing; run in a release build with --ignored --nocapture"]
fn the_maximum_upload_answers_in_seconds() {
    let team = big_team();
    let tasks = 8;
    let mut m = mission(tasks);
    let mut worst = 0.0f64;
    for batch in 0..10 {
        let demos = demonstrations(&team, batch * 1000, 1000, tasks);
        let t0 = Instant::now();
        m.add_demonstrations(demos).unwrap();
        let dt = t0.elapsed().as_secs_f64();
        worst = worst.max(dt);
        println!(
            "upload {} (1000 demonstrations, {} held, {tasks} tasks): {dt:.3} s; prior sizes {:?}",
            batch + 1,
            m.demonstrations().len(),
            prior_sizes(&m)
        );
    }
    let t0 = Instant::now();
    let s = m.ask().unwrap();
    println!(
        "first ask after 10,000 demonstrations: {:.3} s",
        t0.elapsed().as_secs_f64()
    );
    assert!(
        s.predicted
            .iter()
            .all(|(a, b)| a.is_finite() && b.is_finite())
    );
    let t0 = Instant::now();
    let json = serde_json::to_string(&m).unwrap();
    let back: Mission = serde_json::from_str(&json).unwrap();
    println!(
        "serialise + restore the mission ({} bytes): {:.3} s",
        json.len(),
        t0.elapsed().as_secs_f64()
    );
    assert_eq!(back.demonstrations().len(), 10_000);
    assert!(worst < 10.0, "the slowest upload took {worst:.3} s");
}

//! Cancellation inside the engine: heavy work on a large mission stops soon after its token is
//! cancelled (or its deadline passes) with a cancelled error, and a token that never fires
//! changes nothing.

use std::time::{Duration, Instant};

use cocoa::cancel::{Cancel, Cancelled};
use cocoa::domain::Demonstration;

use crate::support::big_team;
use cocoa::mission::{Mission, MissionError};
use cocoa::model::{MapConfig, TraitRewardMaps};
use cocoa::strategy::{
    AllocationUcbOptions, Cmtab, CmtabOptions, Context, StrategyError, StrategySpec,
};

/// How late a cancelled call may return. The target is 100 ms, and alone on the machine a
/// cancelled call returns within 2 ms; the rest is slack for a shared two-core test machine,
/// where 150 ms was overrun twice (by 4 and 24 ms) while other tests held the cores.
const SLACK: Duration = Duration::from_millis(300);

/// The timed tests run one at a time: each starts work that fills every core, and two at once
/// make each other's return after the cancel wait for a core.
static TIMED: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    TIMED.lock().unwrap_or_else(|e| e.into_inner())
}

fn tasks(n: usize) -> Vec<String> {
    (0..n).map(|m| format!("t{m}")).collect()
}

/// A smooth reward per task of a (tasks x species) allocation.
fn rewards(rows: &[Vec<u32>]) -> Vec<f64> {
    rows.iter()
        .enumerate()
        .map(|(m, r)| {
            let x: f64 = r
                .iter()
                .enumerate()
                .map(|(s, &n)| f64::from(n) * (1.0 + ((m + s) % 3) as f64))
                .sum();
            (x / 20.0).sin() + 0.01 * m as f64
        })
        .collect()
}

/// An allocation-ucb mission with `observations` trials told, whose asks climb from many
/// random starts (seconds of work).
fn heavy_ucb_mission(observations: usize) -> Mission {
    let options = AllocationUcbOptions {
        initial_random: 0,
        random_starts: 1_000,
        ..AllocationUcbOptions::default()
    };
    let mut mission = Mission::new(
        &tasks(8),
        big_team(),
        1000,
        7,
        StrategySpec::AllocationUcb(options),
    )
    .unwrap();
    for k in 0..observations {
        // Spread the robots over the tasks in a pattern that changes with k.
        let rows: Vec<Vec<u32>> = (0..8)
            .map(|m| {
                (0..8)
                    .map(|s| ((m * 3 + s * 5 + k * 7) % 4) as u32)
                    .collect()
            })
            .collect();
        let r = rewards(&rows);
        mission.tell(rows, &r).unwrap();
    }
    mission
}

/// Runs `f` under `token`, cancelling it from another thread after `after` (if given).
fn run_cancelled<R>(
    token: &Cancel,
    after: Option<Duration>,
    f: impl FnOnce() -> R,
) -> (R, Duration) {
    // The clock starts before the canceller, so that `elapsed` is never shorter than `after`
    // when the cancellation stopped the work.
    let start = Instant::now();
    let canceller = after.map(|after| {
        let t = token.clone();
        std::thread::spawn(move || {
            std::thread::sleep(after.saturating_sub(start.elapsed()));
            t.cancel();
        })
    });
    let out = token.scope(f);
    let elapsed = start.elapsed();
    if let Some(c) = canceller {
        c.join().unwrap();
    }
    (out, elapsed)
}

#[test]
fn a_cancelled_ask_stops_within_the_slack_and_changes_nothing() {
    let _timed = one_at_a_time();
    let mut mission = heavy_ucb_mission(40);
    let before = serde_json::to_string(&mission).unwrap();
    let token = Cancel::new();
    let after = Duration::from_millis(200);
    let (result, elapsed) = run_cancelled(&token, Some(after), || mission.ask());
    let err = result.expect_err("the ask should take longer than 200 ms");
    assert_eq!(err.cancelled(), Some(Cancelled::Requested), "{err}");
    eprintln!(
        "cancelled ask returned {:?} after the cancel",
        elapsed.saturating_sub(after)
    );
    assert!(elapsed < after + SLACK, "stopped after {elapsed:?}");
    // Nothing was recorded: the mission continues as if the ask never happened.
    assert_eq!(serde_json::to_string(&mission).unwrap(), before);
}

#[test]
fn a_deadline_stops_an_ask() {
    let _timed = one_at_a_time();
    let mut mission = heavy_ucb_mission(40);
    let deadline = Instant::now() + Duration::from_millis(200);
    let token = Cancel::new().child(Some(deadline));
    let (result, _) = run_cancelled(&token, None, || mission.ask());
    let late = Instant::now().saturating_duration_since(deadline);
    let err = result.expect_err("the ask should take longer than 200 ms");
    assert_eq!(err.cancelled(), Some(Cancelled::Deadline), "{err}");
    eprintln!("deadline ask returned {late:?} after the deadline");
    assert!(late < SLACK, "stopped {late:?} after the deadline");
}

#[test]
fn cmtab_setup_on_a_huge_coarse_set_stops_when_cancelled() {
    let _timed = one_at_a_time();
    // 8 tasks need at least 9 coarse intervals; over 4 traits the set up projects thousands of
    // targets onto a team whose species box has 16^8 rows (hours of work).
    let team = big_team();
    let maps = TraitRewardMaps::new(MapConfig::paper(), 8, 4).unwrap();
    let counts = team.counts();
    let no_rules = cocoa::domain::Constraints::none(8);
    let ctx = Context {
        team: &team,
        constraints: &no_rules,
        available: &counts,
        n_tasks: 8,
        horizon: 400,
        maps: &maps,
        history: &[],
        pending: &[],
        cache: Default::default(),
    };
    let mut cmtab = Cmtab::new(CmtabOptions {
        coarse_intervals: 10,
        ..CmtabOptions::default()
    });
    let token = Cancel::new();
    let after = Duration::from_millis(200);
    let (result, elapsed) = run_cancelled(&token, Some(after), || cmtab.setup(&ctx));
    assert!(
        matches!(
            result,
            Err(StrategyError::Cancelled(Cancelled::Requested))
                | Err(StrategyError::Solver(
                    cocoa::solver::SolverError::Cancelled(_)
                ))
        ),
        "{result:?}"
    );
    eprintln!(
        "cancelled CMTAB set-up returned {:?} after the cancel",
        elapsed.saturating_sub(after)
    );
    assert!(elapsed < after + SLACK, "stopped after {elapsed:?}");
    assert!(cmtab.zooming().is_none());
}

/// `n` demonstrations of random-looking allocations of [`big_team`] over 8 tasks.
fn demonstrations(n: usize) -> Vec<Demonstration> {
    let team = big_team();
    (0..n)
        .map(|k| {
            let rows: Vec<Vec<u32>> = (0..8)
                .map(|m| {
                    (0..8)
                        .map(|s| ((m * 5 + s * 3 + k * 11 + k / 7) % 3) as u32)
                        .collect()
                })
                .collect();
            Demonstration {
                aggregate: rows.iter().map(|r| team.aggregate_row(r)).collect(),
                rewards: rewards(&rows),
            }
        })
        .collect()
}

#[test]
fn a_cancelled_model_update_stops_and_leaves_the_mission_unchanged() {
    let _timed = one_at_a_time();
    let mut mission = Mission::new(
        &tasks(8),
        big_team(),
        1000,
        3,
        StrategySpec::by_name("allocation-ucb").unwrap(),
    )
    .unwrap();
    let before = serde_json::to_string(&mission).unwrap();
    let token = Cancel::new();
    let after = Duration::from_millis(200);
    let demos = demonstrations(1000);
    let (result, elapsed) =
        run_cancelled(&token, Some(after), || mission.add_demonstrations(demos));
    let err: MissionError =
        result.expect_err("fitting 8 priors on 1000 demonstrations takes longer");
    assert!(err.cancelled().is_some(), "{err}");
    eprintln!(
        "cancelled upload returned {:?} after the cancel",
        elapsed.saturating_sub(after)
    );
    assert!(elapsed < after + SLACK, "stopped after {elapsed:?}");
    assert_eq!(serde_json::to_string(&mission).unwrap(), before);
}

#[test]
#[ignore = "timing: how long the heavy ask runs uncancelled"]
fn the_heavy_ask_takes_seconds_uncancelled() {
    let mut mission = heavy_ucb_mission(40);
    let t0 = Instant::now();
    mission.ask().unwrap();
    eprintln!("uncancelled heavy ask: {:?}", t0.elapsed());
}

#[test]
fn a_token_that_never_fires_changes_no_suggestion() {
    let options = AllocationUcbOptions {
        initial_random: 1,
        random_starts: 3,
        ..AllocationUcbOptions::default()
    };
    let mut plain = Mission::new(
        &tasks(4),
        big_team(),
        100,
        11,
        StrategySpec::AllocationUcb(options),
    )
    .unwrap();
    let mut scoped = plain.clone();
    let token = Cancel::new().child(Some(Instant::now() + Duration::from_secs(3600)));
    for _ in 0..4 {
        let a = plain.ask().unwrap();
        let b = token.scope(|| scoped.ask()).unwrap();
        assert_eq!(a, b);
        let rows = a.proposal.allocation.rows().to_vec();
        let r = rewards(&rows);
        plain.tell(rows.clone(), &r).unwrap();
        token.scope(|| scoped.tell(rows, &r).map(|_| ())).unwrap();
    }
    assert_eq!(
        serde_json::to_string(&plain).unwrap(),
        serde_json::to_string(&scoped).unwrap()
    );
}

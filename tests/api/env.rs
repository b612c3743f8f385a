//! `cocoa env emergency` as a user runs it: planning on a real daemon (a real server on a free
//! port over a fresh database), pricing an allocation without one, and its refusals.

use std::process::Command;

use cocoa::env::{Emergency, Options, episode_seed};
use serde_json::Value;

use crate::helpers::spawn_app;

fn cocoa(args: &[String]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_cocoa"))
        .args(args)
        .output()
        .expect("cocoa runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).to_string(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

fn strings(args: &[&str]) -> Vec<String> {
    args.iter().map(|s| s.to_string()).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_planner_drives_a_daemon_through_fifty_trials_of_real_episodes() {
    let app = spawn_app().await;
    let args = strings(&[
        "env",
        "emergency",
        "--url",
        &app.url(""),
        "--trials",
        "50",
        "--seed",
        "5",
        "--strategy",
        "random",
        "--quiet",
    ]);
    let (code, stdout, stderr) = tokio::task::spawn_blocking(move || cocoa(&args))
        .await
        .unwrap();
    assert_eq!(code, 0, "{stderr}");
    let summary: Value = serde_json::from_str(stdout.trim()).expect("a JSON summary");
    let id = summary["mission"].as_i64().unwrap();
    assert_eq!(summary["trials"], 50);

    let mission = app.mission(id).await;
    assert_eq!(mission["trials_completed"], 50, "{mission}");
    let page = app.trials(id, "?limit=100").await;
    let trials = page["trials"].as_array().expect("trials");
    assert_eq!(trials.len(), 50);
    // Every posted reward is the reward of that trial's episode, in [0, 1].
    let scenario = Emergency::paper(Options::default()).unwrap();
    let mut best = f64::NEG_INFINITY;
    for trial in trials {
        assert_eq!(trial["status"], "completed", "{trial}");
        let rewards: Vec<f64> = serde_json::from_value(trial["rewards"].clone()).unwrap();
        assert_eq!(rewards.len(), 3);
        assert!(
            rewards.iter().all(|r| (0.0..=1.0).contains(r)),
            "{rewards:?}"
        );
        let rows: Vec<Vec<u32>> = serde_json::from_value(trial["allocation"].clone()).unwrap();
        let number = trial["number"].as_u64().unwrap();
        let episode = scenario.episode(&rows, episode_seed(5, number)).unwrap();
        assert_eq!(rewards, episode.to_vec(), "trial {number}");
        best = best.max(rewards.iter().sum());
    }
    let reported = summary["best"]["total"].as_f64().unwrap();
    assert!((reported - best).abs() < 1e-12, "{reported} vs {best}");
    app.stop().await;
}

#[test]
fn evaluate_prints_each_tasks_mean_and_standard_error() {
    let (code, stdout, stderr) = cocoa(&strings(&[
        "env",
        "emergency",
        "--evaluate",
        "[[4,0,0,1],[0,4,0,1],[0,0,4,1]]",
        "--episodes",
        "4",
        "--coverage",
        "reference",
    ]));
    assert_eq!(code, 0, "{stderr}");
    let report: Value = serde_json::from_str(stdout.trim()).unwrap();
    let tasks = report["tasks"].as_array().unwrap();
    assert_eq!(tasks.len(), 3);
    assert_eq!(tasks[2]["task"], "coverage");
    // The reference's coverage is a closed form of the counts: 0.6008, no spread.
    assert!((tasks[2]["mean"].as_f64().unwrap() - 0.600_83).abs() < 1e-5);
    assert_eq!(tasks[2]["standard_error"], 0.0);
    for task in tasks {
        let mean = task["mean"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&mean) && mean > 0.0, "{task}");
    }
    assert_eq!(report["episodes"], 4);
}

#[test]
fn bad_flags_are_refused_naming_the_flag() {
    let cases: [(&[&str], &str); 5] = [
        (
            &["--evaluate", "[[1,0,0,0]]"],
            "--evaluate: expected 3 rows",
        ),
        (
            &["--evaluate", "[[5,0,0,0],[0,0,0,0],[0,0,0,0]]"],
            "species A are sent, --team has 4",
        ),
        (
            &["--evaluate", "nonsense"],
            "--evaluate: expected a JSON matrix",
        ),
        (
            &["--team", "1,2", "--evaluate", "[[0,0],[0,0],[0,0]]"],
            "--team",
        ),
        (
            &["--url", "localhost:1"],
            "--url: expected an http:// or https:// URL",
        ),
    ];
    for (flags, want) in cases {
        let mut args = strings(&["env", "emergency"]);
        args.extend(strings(flags));
        let (code, _, stderr) = cocoa(&args);
        assert_ne!(code, 0, "{flags:?}");
        assert!(stderr.contains(want), "{flags:?}: {stderr}");
    }
}

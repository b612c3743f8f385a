//! The `cocoa` binary's command-line tools, run as a user would.

use std::io::Write;
use std::path::Path;
use std::process::{Command, Stdio};

fn allocate(input: &str) -> (i32, String, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_cocoa"))
        .arg("allocate")
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("cocoa runs");
    child
        .stdin
        .take()
        .unwrap()
        .write_all(input.as_bytes())
        .unwrap();
    outcome(child.wait_with_output().unwrap())
}

/// Exit code, stdout and stderr of a finished `cocoa`.
fn outcome(out: std::process::Output) -> (i32, String, String) {
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).to_string(),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

#[test]
fn allocate_finds_the_exact_cover_and_says_it_is_optimal() {
    // Two drones (speed 2, payload 1) and one rover (speed 1, payload 4); targets a team can
    // meet exactly: task 1 = one drone + the rover, task 2 = one drone.
    let input = r#"{"species":[{"name":"drone","count":2,"traits":[2,1]},
                               {"name":"rover","count":1,"traits":[1,4]}],
                    "targets":[[3,5],[2,1]]}"#;
    let (code, stdout, stderr) = allocate(input);
    assert_eq!(code, 0, "{stderr}");
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(v["allocation"], serde_json::json!([[1, 1], [1, 0]]));
    assert_eq!(v["covered"], true);
    assert_eq!(v["optimal"], true);
    assert!(v["objective"].as_f64().unwrap().abs() < 1e-12);
    assert_eq!(stdout.lines().count(), 1, "one line of JSON");
}

#[test]
fn allocate_falls_back_to_the_nearest_when_nothing_covers() {
    let input = r#"{"species":[{"name":"a","count":1,"traits":[1]}],"targets":[[5],[5]]}"#;
    let (code, stdout, _) = allocate(input);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(v["covered"], false);
    assert_eq!(v["optimal"], true);
    // One robot, two tasks wanting 5 units each: either task gets it; distance
    // sqrt((4^2 + 5^2)) / T with T = 1.
    assert!((v["objective"].as_f64().unwrap() - 41f64.sqrt()).abs() < 1e-9);
}

#[test]
fn bad_requests_exit_2_with_one_line_naming_the_problem() {
    let cases = [
        ("not json", "invalid JSON"),
        (r#"{"species":[],"targets":[[1]]}"#, "species"),
        (
            r#"{"species":[{"name":"a","count":1,"traits":[-1]}],"targets":[[1]]}"#,
            "species[0].traits[0]",
        ),
        (
            r#"{"species":[{"name":"a","count":1,"traits":[1]}],"targets":[[1,2]]}"#,
            "targets[0]",
        ),
        (
            r#"{"species":[{"name":"a","count":1,"traits":[1]}],"targets":[]}"#,
            "targets",
        ),
        (
            r#"{"species":[{"name":"a","count":1,"traits":[1]}],"targets":[[1]],"extra":1}"#,
            "unknown field",
        ),
        (
            r#"{"species":[{"name":"a","count":0,"traits":[1]}],"targets":[[1]]}"#,
            "no robots",
        ),
    ];
    for (input, needle) in cases {
        let (code, stdout, stderr) = allocate(input);
        assert_eq!(code, 2, "{input}: {stderr}");
        assert!(stdout.is_empty());
        assert_eq!(stderr.trim_end().lines().count(), 1, "{stderr}");
        assert!(stderr.contains(needle), "{input}: {stderr}");
    }
}

fn cocoa(args: &[&str]) -> (i32, String, String) {
    cocoa_in(Path::new("."), args)
}

#[test]
fn problems_generate_is_reproducible_and_names_bad_arguments() {
    let args = ["problems", "generate", "--seed", "3", "--count", "2"];
    let (code, first, stderr) = cocoa(&args);
    assert_eq!(code, 0, "{stderr}");
    let (_, second, _) = cocoa(&args);
    assert_eq!(first, second, "the same seed writes the same file");
    let file: serde_json::Value = serde_json::from_str(&first).unwrap();
    let problems = file["problems"].as_array().unwrap();
    assert_eq!(problems.len(), 2);
    assert!(
        problems[0]["name"]
            .as_str()
            .unwrap()
            .starts_with("gen-3-0-gaussian-bump-M")
    );
    assert_eq!(problems[1]["ground_truth"]["kind"], "threshold");
    assert!(
        problems
            .iter()
            .all(|p| p["exhaustive_optimum"]["total"].as_f64().unwrap() > 0.0)
    );

    let (code, _, stderr) = cocoa(&[
        "problems",
        "generate",
        "--seed",
        "3",
        "--count",
        "2",
        "--shapes",
        "threshold,cube",
    ]);
    assert_ne!(code, 0);
    assert!(
        stderr.contains("--shapes: unknown shape \"cube\""),
        "{stderr}"
    );
    let (code, _, stderr) = cocoa(&["problems", "generate", "--seed", "3", "--count", "0"]);
    assert_ne!(code, 0);
    assert!(stderr.contains("--count"), "{stderr}");
}

#[test]
fn problems_sharpness_reports_each_task_of_a_file_and_names_unknown_problems() {
    let heldout = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/heldout-problems.json");
    let name = "gen-20261213-11-multimodal-M3S3U4";
    let args = [
        "problems",
        "sharpness",
        "--problems",
        heldout.to_str().unwrap(),
        "--teams",
        name,
    ];
    let (code, table, stderr) = cocoa(&args);
    assert_eq!(code, 0, "{stderr}");
    assert!(
        table.starts_with(&format!("{name} (multimodal, 18 robots)")),
        "{table}"
    );
    assert!(
        table.contains("3 of 3 tasks, in 1 of 1 problems"),
        "{table}"
    );
    let (code, json, stderr) = cocoa(&[&args[..], &["--json"]].concat());
    assert_eq!(code, 0, "{stderr}");
    let report: serde_json::Value = serde_json::from_str(&json).unwrap();
    let tasks = report[0]["tasks"].as_array().unwrap();
    assert_eq!(tasks.len(), 3);
    // Task 2's optimum is six robots of species 2 and 3; one robot more or less earns a
    // fifth of it.
    assert_eq!(tasks[1]["coalition"], serde_json::json!([0, 2, 4]));
    let ratio = tasks[1]["ratio"].as_f64().unwrap();
    assert!(ratio > 0.2 && ratio < 0.25, "{ratio}");
    let lost: f64 = tasks
        .iter()
        .map(|t| t["lost"].as_f64().unwrap())
        .fold(0.0, f64::max);
    assert!((lost - 0.34).abs() < 0.01, "{lost}");

    // The paper's teams are the default.
    let (code, table, _) = cocoa(&["problems", "sharpness"]);
    assert_eq!(code, 0);
    assert_eq!(table.matches("optimum").count(), 6, "{table}");

    let (code, _, stderr) = cocoa(&["problems", "sharpness", "--teams", "nobody"]);
    assert_ne!(code, 0);
    assert!(stderr.contains("no problem named \"nobody\""), "{stderr}");
}

#[test]
fn simulate_runs_on_generated_problems_and_keeps_them() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let (code, stdout, stderr) = cocoa(&[
        "simulate",
        "--generate",
        "2",
        "--generate-seed",
        "3",
        "--strategies",
        "random",
        "--rounds",
        "1",
        "--iterations",
        "5",
        "--jobs",
        "1",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("2 runs"), "{stdout}");
    let kept = std::fs::read_to_string(out.join("problems.json")).unwrap();
    let (_, generated, _) = cocoa(&["problems", "generate", "--seed", "3", "--count", "2"]);
    assert_eq!(
        kept, generated,
        "simulate --generate uses the generator's problems"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["problems"].as_array().unwrap().len(), 2);

    let (code, _, stderr) = cocoa(&["simulate", "--generate", "2", "--problems", "x.json"]);
    assert_ne!(code, 0);
    assert!(stderr.contains("cannot be used with"), "{stderr}");
}

#[test]
fn simulate_refuses_a_variant_before_any_run_and_names_it() {
    let dir = tempfile::tempdir().unwrap();
    let variants = dir.path().join("variants.json");
    std::fs::write(
        &variants,
        r#"[{"label": "fine", "name": "allocation-ucb", "options": {}},
            {"label": "huge", "name": "allocation-ucb",
             "options": {"maps": {"refit": {"max_fit_points": 1000}}}}]"#,
    )
    .unwrap();
    let out = dir.path().join("out");
    let (code, stdout, stderr) = cocoa(&[
        "simulate",
        "--strategy-file",
        variants.to_str().unwrap(),
        "--strategies",
        "",
        "--rounds",
        "1",
        "--iterations",
        "5",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_ne!(code, 0, "{stdout}");
    assert!(
        stderr.contains(
            "strategy \"huge\" on problem \"paper-team-1\": strategy_options.maps.refit.max_fit_points: must be an integer in 2..=500, got 1000"
        ),
        "{stderr}"
    );
    assert!(!out.exists(), "nothing ran, so nothing was written");
}

#[test]
fn simulate_transfers_from_another_team_and_refuses_teams_of_other_tasks() {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("data");
    let paper = data.join("paper-problems.json");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let (code, stdout, stderr) = cocoa(&[
        "simulate",
        "--problems",
        paper.to_str().unwrap(),
        "--teams",
        "paper-team-2",
        "--pretrain-team",
        "paper-team-0",
        "--pretrain-trials",
        "4",
        "--demonstrations",
        "5",
        "--demo-team",
        "paper-team-0",
        "--strategies",
        "random",
        "--rounds",
        "1",
        "--iterations",
        "3",
        "--jobs",
        "1",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("T95"), "{stdout}");
    let trials = std::fs::read_to_string(out.join("trials.csv")).unwrap();
    assert_eq!(
        trials.lines().count(),
        1 + 3,
        "only the trials after the team change are recorded"
    );
    assert!(
        trials
            .lines()
            .skip(1)
            .all(|l| l.starts_with("paper-team-2,"))
    );

    // The held-out problems have other tasks: their rewards cannot transfer.
    let heldout = data.join("heldout-problems.json");
    let file: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&heldout).unwrap()).unwrap();
    let names: Vec<&str> = file["problems"]
        .as_array()
        .unwrap()
        .iter()
        .map(|p| p["name"].as_str().unwrap())
        .collect();
    for flag in [
        vec!["--demo-team", names[1], "--demonstrations", "2"],
        vec!["--pretrain-team", names[1], "--pretrain-trials", "2"],
    ] {
        let mut args = vec![
            "simulate",
            "--problems",
            heldout.to_str().unwrap(),
            "--teams",
            names[0],
            "--strategies",
            "random",
            "--rounds",
            "1",
            "--iterations",
            "2",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend(flag.iter().copied());
        let (code, _, stderr) = cocoa(&args);
        assert_ne!(code, 0);
        assert!(
            stderr.contains(flag[0]) && stderr.contains("ground truth differs"),
            "{stderr}"
        );
    }
}

/// Runs `cocoa` in `dir` (not the crate root: the built-in problems must be enough).
fn cocoa_in(dir: &Path, args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_cocoa"))
        .args(args)
        .current_dir(dir)
        .output()
        .expect("cocoa runs");
    outcome(out)
}

#[test]
fn demos_takes_its_band_as_lo_comma_hi_and_runs_from_any_directory() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let (code, stdout, stderr) = cocoa_in(
        dir,
        &[
            "demos",
            "--team",
            "paper-team-1",
            "--count",
            "3",
            "--band",
            "1,2",
        ],
    );
    assert_eq!(code, 0, "{stderr}");
    let demos: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    assert_eq!(demos.as_array().unwrap().len(), 3);
    // The default band is the same 1,2; the same seed gives the same demonstrations.
    let (code, default_band, stderr) =
        cocoa_in(dir, &["demos", "--team", "paper-team-1", "--count", "3"]);
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(default_band, stdout);
    // Fractions and spaces.
    let (code, _, stderr) = cocoa_in(dir, &["demos", "--count", "2", "--band", "0.5, 1.5"]);
    assert_eq!(code, 0, "{stderr}");
    // Bad bands are refused by name.
    for bad in ["2,1", "1", "1,2,3", "a,2", "1 2"] {
        let (code, _, stderr) = cocoa_in(dir, &["demos", "--count", "2", "--band", bad]);
        assert_eq!(code, 2, "--band {bad}: {stderr}");
        assert!(stderr.contains("--band"), "--band {bad}: {stderr}");
    }
    // Another file is still read with --problems.
    let paper = Path::new(env!("CARGO_MANIFEST_DIR")).join("data/paper-problems.json");
    let (code, from_file, stderr) = cocoa_in(
        dir,
        &[
            "demos",
            "--team",
            "paper-team-1",
            "--count",
            "3",
            "--problems",
            paper.to_str().unwrap(),
        ],
    );
    assert_eq!(code, 0, "{stderr}");
    assert_eq!(
        from_file, stdout,
        "the built-in file is data/paper-problems.json"
    );
    let (code, _, stderr) = cocoa_in(dir, &["demos", "--problems", "no-such.json"]);
    assert_eq!(code, 1);
    assert!(stderr.contains("no-such.json"), "{stderr}");
    assert_eq!(
        std::fs::read_dir(dir).unwrap().count(),
        0,
        "nothing written"
    );
}

#[test]
fn simulate_takes_its_demo_band_as_lo_comma_hi_and_runs_from_any_directory() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let (code, stdout, stderr) = cocoa_in(
        dir,
        &[
            "simulate",
            "--teams",
            "paper-team-1",
            "--strategies",
            "random",
            "--demonstrations",
            "3",
            "--demo-band",
            "1,2",
            "--rounds",
            "1",
            "--iterations",
            "2",
            "--jobs",
            "1",
            "--quiet",
            "--out",
            "out",
        ],
    );
    assert_eq!(code, 0, "{stderr}");
    assert!(stdout.contains("random"), "{stdout}");
    assert!(dir.join("out/trials.csv").exists());
    let (code, _, stderr) = cocoa_in(dir, &["simulate", "--demo-band", "3,1"]);
    assert_eq!(code, 2, "{stderr}");
    assert!(stderr.contains("--demo-band"), "{stderr}");
}

//! `cocoa-bench http` at a tiny size against the real `cocoa` binary of this workspace: part B
//! with a baseline daemon, on PostgreSQL with one daemon and two (when `COCOA_TEST_POSTGRES` names a
//! server), and part E, so that the benchmark cannot rot. Each run gets a
//! `TMPDIR` of its own, which must be empty again afterwards (the daemons' databases removed).

use std::path::{Path, PathBuf};
use std::process::Command;

use serde_json::Value;

/// The `cocoa` daemon, built (if it is not up to date) into the target directory of this
/// test's `cocoa-bench`, with the same profile.
fn daemon() -> PathBuf {
    let bench = Path::new(env!("CARGO_BIN_EXE_cocoa-bench"));
    let dir = bench.parent().expect("the bench binary's directory");
    let mut build = Command::new(env!("CARGO"));
    build.args([
        "build", "--locked", "--quiet", "-p", "cocoa", "--bin", "cocoa",
    ]);
    if dir.file_name().is_some_and(|n| n == "release") {
        build.arg("--release");
    } else {
        build.args(["--profile", "test"]);
    }
    let status = build.status().expect("cargo runs");
    assert!(status.success(), "cargo build --bin cocoa failed");
    let daemon = dir.join(format!("cocoa{}", std::env::consts::EXE_SUFFIX));
    assert!(daemon.is_file(), "no {}", daemon.display());
    daemon
}

/// Runs `cocoa-bench http ARGS --json FILE` and returns the figures.
fn bench(args: &[&str]) -> Value {
    let scratch = tempfile::tempdir().expect("a scratch directory");
    let tmp = scratch.path().join("tmp");
    std::fs::create_dir(&tmp).expect("a TMPDIR");
    let json = scratch.path().join("figures.json");
    let out = Command::new(env!("CARGO_BIN_EXE_cocoa-bench"))
        .arg("http")
        .args(args)
        .arg("--json")
        .arg(&json)
        .env("TMPDIR", &tmp)
        .output()
        .expect("cocoa-bench runs");
    assert!(
        out.status.success(),
        "cocoa-bench http {args:?}: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let left: Vec<_> = std::fs::read_dir(&tmp).expect("TMPDIR").collect();
    assert!(left.is_empty(), "the run left {left:?} behind");
    serde_json::from_str(&std::fs::read_to_string(&json).expect("the figures")).expect("JSON")
}

#[test]
fn throughput_runs_on_the_daemon_and_the_baseline() {
    let daemon = daemon();
    let daemon = daemon.to_str().expect("a UTF-8 path");
    let figures = bench(&[
        "--only",
        "throughput",
        "--instances",
        "2",
        "--daemon",
        daemon,
        "--baseline-daemon",
        daemon,
    ]);
    for part in ["part_b", "part_b_baseline"] {
        let b = &figures[part];
        assert_eq!(b["missions"], 2, "{b}");
        assert!(b["cycles_completed"].as_u64().unwrap_or(0) > 0, "{b}");
        assert!(b["errors"].as_object().is_some_and(|e| e.is_empty()), "{b}");
    }
    let ratio = figures["part_b_ratio_over_baseline"]["cycles_per_second"].as_f64();
    assert!(ratio.is_some_and(|r| r > 0.0), "{figures}");
}

#[test]
fn storage_measures_writes_restart_and_handler_time() {
    let daemon = daemon();
    let figures = bench(&[
        "--only",
        "storage",
        "--trials",
        "40",
        "--daemon",
        daemon.to_str().expect("a UTF-8 path"),
    ]);
    let e = &figures["part_e"];
    let missions = e["missions"].as_array().expect("the missions");
    let strategies: Vec<&str> = missions
        .iter()
        .filter_map(|m| m["strategy"].as_str())
        .collect();
    assert_eq!(strategies, ["allocation-ucb", "cmtab"]);
    for m in missions {
        let marks = m["marks"].as_array().expect("the marks");
        let trials: Vec<u64> = marks.iter().filter_map(|k| k["trials"].as_u64()).collect();
        assert_eq!(trials, [20, 40], "{m}");
        for mark in marks {
            // Every request is stored: SQLite appends at least one WAL frame (a 4 KB page and
            // its 24-byte header) for each ask and each observation.
            for key in ["ask_sqlite_bytes_mean", "observe_sqlite_bytes_mean"] {
                assert!(mark[key].as_f64().unwrap_or(0.0) >= 4120.0, "{key}: {mark}");
            }
            assert_eq!(mark["ask_outside_engine"]["n"], 20, "{mark}");
        }
        let restart = &m["restart"];
        assert!(
            restart["first_ask_client_ms"].as_f64().unwrap_or(0.0) > 0.0,
            "{m}"
        );
    }
}

#[test]
fn throughput_runs_on_postgres_with_one_daemon_and_with_two() {
    let Some(server) = std::env::var("COCOA_TEST_POSTGRES")
        .ok()
        .filter(|u| !u.is_empty())
    else {
        use std::io::Write;
        let _ = std::io::stderr().write_all(
            b"throughput_runs_on_postgres_with_one_daemon_and_with_two: skipped, no PostgreSQL server (COCOA_TEST_POSTGRES)\n",
        );
        return;
    };
    let daemon = daemon();
    let figures = bench(&[
        "--only",
        "throughput",
        "--instances",
        "2",
        "--daemon",
        daemon.to_str().expect("a UTF-8 path"),
        "--postgres",
        &server,
    ]);
    let rows = figures["part_b_postgres"]
        .as_array()
        .expect("part B on PostgreSQL");
    let daemons: Vec<u64> = rows.iter().filter_map(|b| b["daemons"].as_u64()).collect();
    assert_eq!(daemons, [1, 2], "{figures}");
    for b in rows.iter().chain([&figures["part_b"]]) {
        assert!(b["cycles_completed"].as_u64().unwrap_or(0) > 0, "{b}");
        assert!(b["errors"].as_object().is_some_and(|e| e.is_empty()), "{b}");
        let cpu = b["daemon_cpu_seconds"].as_array().expect("CPU per daemon");
        assert!(
            cpu.iter().all(|c| c.as_f64().is_some_and(|c| c > 0.0)),
            "{b}"
        );
    }
}

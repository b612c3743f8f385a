use serde_json::json;

use crate::helpers::{mission_body, paper_problem, rewards_of, spawn_app, spawn_on};
use crate::testdb::TestDb;

/// Runs `n` ask/observe cycles and returns the allocations.
async fn cycles(
    app: &crate::helpers::TestApp,
    id: i64,
    problem: &cocoa::sim::Problem,
    n: usize,
) -> Vec<serde_json::Value> {
    let mut out = Vec::new();
    for _ in 0..n {
        let (status, trial) = app.ask_raw(id).await;
        assert!(status == 201 || status == 200, "{trial}");
        let number = trial["number"].as_i64().unwrap();
        let observed = app
            .observe(id, number, &json!(rewards_of(problem, &trial)))
            .await;
        assert_eq!(observed["status"], "completed", "{observed}");
        out.push(trial["allocation"].clone());
    }
    out
}

#[tokio::test]
async fn a_restarted_daemon_continues_exactly_where_it_was() {
    for strategy in ["allocation-ucb", "cmtab"] {
        restart_mid_mission(strategy).await;
    }
}

async fn restart_mid_mission(strategy: &str) {
    let problem = paper_problem();
    // Uninterrupted reference run.
    let reference = spawn_app().await;
    let id = reference
        .new_mission(&mission_body(&problem, strategy, 21))
        .await;
    let expected = cycles(&reference, id, &problem, 24).await;
    reference.stop().await;

    // The same mission, with the daemon stopped gracefully after 8 trials and killed (its task
    // aborted, no shutdown) after 16, each time restarted on the same file.
    let db = TestDb::new().await;
    let app = spawn_on(db.db.clone()).await;
    let id = app.new_mission(&mission_body(&problem, strategy, 21)).await;
    let mut got = cycles(&app, id, &problem, 8).await;
    app.stop().await;
    let app = spawn_on(db.db.clone()).await;
    got.extend(cycles(&app, id, &problem, 8).await);
    // A pending trial survives the kill.
    let pending = app.ask(id).await;
    app.kill();
    let app = spawn_on(db.db.clone()).await;
    let again = app.ask_again(id).await;
    assert_eq!(again["number"], pending["number"]);
    let number = again["number"].as_i64().unwrap();
    let observed = app
        .observe(id, number, &json!(rewards_of(&problem, &again)))
        .await;
    assert_eq!(observed["status"], "completed", "{observed}");
    got.push(again["allocation"].clone());
    got.extend(cycles(&app, id, &problem, 7).await);
    assert_eq!(
        got, expected,
        "{strategy}: the interrupted mission made the same suggestions"
    );
    app.stop().await;
    drop(db);
}

#[tokio::test]
async fn two_missions_proceed_in_parallel() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let a = app.new_mission(&mission_body(&problem, "cmtab", 1)).await;
    let b = app.new_mission(&mission_body(&problem, "random", 2)).await;
    let (ra, rb) = tokio::join!(cycles(&app, a, &problem, 10), cycles(&app, b, &problem, 10));
    assert_eq!((ra.len(), rb.len()), (10, 10));
    for id in [a, b] {
        let m = app.mission(id).await;
        assert_eq!(m["trials_completed"], 10);
    }
    app.stop().await;
}

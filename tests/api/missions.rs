use serde_json::json;

use crate::helpers::{mission_body, paper_problem, spawn_app};

#[tokio::test]
async fn a_mission_is_created_listed_read_and_deleted() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let id = app.new_mission(&mission_body(&problem, "cmtab", 1)).await;
    let mission = app.mission(id).await;
    assert_eq!(mission["strategy"], "cmtab");
    assert_eq!(mission["horizon"], 100);
    assert_eq!(mission["max_pending"], 1);
    assert_eq!(mission["seed"], 1);
    assert_eq!(mission["team"]["version"], 0);
    assert_eq!(mission["team"]["species"].as_array().unwrap().len(), 4);
    assert_eq!(mission["tasks"], json!(["task-1", "task-2", "task-3"]));
    let list = app.missions("").await;
    assert_eq!(list["missions"][0]["id"], id);
    assert_eq!(list["missions"][0]["robots"], 19);
    app.delete_mission(id).await;
    assert_eq!(app.mission_raw(id).await.0, 404);
    assert_eq!(app.delete(&format!("/v1/missions/{id}")).await, 404);
    app.stop().await;
}

#[tokio::test]
async fn defaults_are_allocation_ucb_400_trials_one_pending_and_a_stored_seed() {
    let app = spawn_app().await;
    let body = json!({"name": "m", "tasks": ["a"], "traits": ["x"], "species": [{"name": "s", "count": 2, "traits": [1.0]}]});
    let id = app.new_mission(&body).await;
    let mission = app.mission(id).await;
    assert_eq!(mission["strategy"], "allocation-ucb");
    assert_eq!(mission["horizon"], 400);
    assert_eq!(mission["max_pending"], 1);
    assert!(mission["seed"].as_u64().unwrap() < 1 << 53);
    app.stop().await;
}

#[tokio::test]
async fn every_bad_mission_is_a_4xx_naming_the_field_and_creates_nothing() {
    let app = spawn_app().await;
    let good = json!({"name": "m", "tasks": ["a", "b"], "traits": ["x", "y"],
                      "species": [{"name": "s", "count": 2, "traits": [1.0, 2.0]}]});
    let with = |patch: serde_json::Value| {
        let mut body = good.clone();
        for (k, v) in patch.as_object().unwrap() {
            body[k] = v.clone();
        }
        body
    };
    let cases = [
        (with(json!({"tasks": []})), "tasks"),
        (with(json!({"tasks": ["a", "a"]})), "tasks[1]"),
        (with(json!({"traits": []})), "traits"),
        (with(json!({"species": []})), "species"),
        (
            with(json!({"species": [{"name": "s", "count": 2, "traits": [1.0]}]})),
            "species[0].traits",
        ),
        (
            with(json!({"species": [{"name": "s", "count": 2, "traits": [1.0, -2.0]}]})),
            "species[0].traits[1]",
        ),
        (
            with(json!({"species": [{"name": "s", "count": 0, "traits": [1.0, 2.0]}]})),
            "species",
        ),
        (
            with(json!({"species": [{"name": "s", "count": -1, "traits": [1.0, 2.0]}]})),
            "species[0].count",
        ),
        (
            with(
                json!({"species": [{"name": "s", "count": 1, "traits": [1.0, 2.0], "colour": "red"}]}),
            ),
            "species[0]",
        ),
        (with(json!({"strategy": "magic"})), "strategy"),
        (
            with(json!({"strategy_options": {"no_such_option": 1}})),
            "strategy_options",
        ),
        (with(json!({"horizon": 0})), "horizon"),
        (
            with(
                json!({"strategy": "allocation-ucb", "strategy_options": {"transfer_steps": [1, 0]}}),
            ),
            "strategy_options.transfer_steps",
        ),
        (
            with(json!({"strategy": "cmtab", "tasks": ["a", "b", "c", "d", "e", "f"]})),
            "strategy_options.coarse_intervals",
        ),
        (
            with(json!({"strategy": "fd", "strategy_options": {"step": 0.0001}})),
            "strategy_options.step",
        ),
        (with(json!({"max_pending": 0})), "max_pending"),
        (with(json!({"name": "  "})), "name"),
        (with(json!({"surprise": true})), "surprise"),
    ];
    for (body, field) in cases {
        let (status, problem) = app.create_mission_raw(&body).await;
        assert!((400..500).contains(&status), "{body}: {status} {problem}");
        assert!(
            problem["detail"].as_str().unwrap().contains(field),
            "{field}: {problem}"
        );
        assert!(
            problem["type"].as_str().unwrap().starts_with("/problems/"),
            "{problem}"
        );
    }
    let list = app.missions("").await;
    assert_eq!(
        list["missions"],
        json!([]),
        "no bad request created anything"
    );
    app.stop().await;
}

#[tokio::test]
async fn malformed_bodies_wrong_media_types_and_oversized_bodies_are_rejected() {
    let app = spawn_app().await;
    let response = app
        .client
        .post(app.url("/v1/missions"))
        .header("content-type", "application/json")
        .body("{not json")
        .send()
        .await
        .unwrap();
    assert_eq!(response.status().as_u16(), 400);
    assert_eq!(
        response.headers()["content-type"],
        "application/problem+json"
    );
    let response = app
        .client
        .post(app.url("/v1/missions"))
        .header("content-type", "text/plain")
        .body("{}")
        .send()
        .await
        .unwrap();
    assert_eq!(response.status().as_u16(), 415);
    let huge = format!("{{\"name\": \"{}\"}}", "x".repeat(2 << 20));
    let response = app
        .client
        .post(app.url("/v1/missions"))
        .header("content-type", "application/json")
        .body(huge)
        .send()
        .await
        .unwrap();
    assert_eq!(response.status().as_u16(), 413);
    let (status, problem) = app.mission_raw(999).await;
    assert_eq!(status, 404);
    assert_eq!(problem["type"], "/problems/not-found");
    app.stop().await;
}

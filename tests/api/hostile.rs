//! The findings of the attacker's probe, one test each: every one reproduces the request that
//! broke the daemon and shows what it does now.

use serde_json::{Value, json};

use crate::helpers::{TestApp, spawn_app};

fn team_body() -> Value {
    json!({
        "name": "m",
        "tasks": ["search", "debris", "supply"],
        "traits": ["speed", "payload", "battery"],
        "species": [
            {"name": "drone", "count": 4, "traits": [30, 40, 30]},
            {"name": "rover", "count": 3, "traits": [10, 400, 50]},
            {"name": "walker", "count": 2, "traits": [15, 150, 80]}
        ],
        "seed": 1
    })
}

fn species(traits: [f64; 3]) -> Value {
    json!([
        {"name": "drone", "count": 4, "traits": traits},
        {"name": "rover", "count": 3, "traits": [10, 400, 50]},
        {"name": "walker", "count": 2, "traits": [15, 150, 80]}
    ])
}

/// A mission with one completed trial; returns its id.
async fn mission_with_a_trial(app: &TestApp) -> i64 {
    let id = app.new_mission(&team_body()).await;
    let trial = app.ask(id).await;
    let number = trial["number"].as_i64().unwrap();
    app.observe(id, number, &json!([1, 2, 3])).await;
    id
}

fn assert_problem(status: u16, body: &Value, expected: u16, field: Option<&str>) {
    assert_eq!(status, expected, "{body}");
    assert!(
        body["type"]
            .as_str()
            .is_some_and(|t| t.starts_with("/problems/")),
        "a problem body: {body}"
    );
    if let Some(field) = field {
        assert_eq!(body["field"], field, "{body}");
    }
}

async fn revision(app: &TestApp, id: i64) -> i64 {
    app.mission(id).await["revision"].as_i64().unwrap()
}

/// The mission answers asks and model reads.
async fn still_usable(app: &TestApp, id: i64) {
    let (status, body) = app.ask_raw(id).await;
    assert!(status == 200 || status == 201, "ask: {status} {body}");
    app.trials(id, "").await;
    app.model(id, "?points=[[45,440,80]]").await;
}

#[tokio::test]
async fn rewards_outside_the_range_are_refused_and_the_mission_stays_usable() {
    let app = spawn_app().await;
    let id = mission_with_a_trial(&app).await;
    let trial = app.ask(id).await;
    let number = trial["number"].as_i64().unwrap();
    let before = revision(&app, id).await;
    for (rewards, field) in [
        (json!([1e200, 2, 3]), "rewards[0]"),
        (json!([1, -1.5e15, 3]), "rewards[1]"),
        (
            json!({"search": 1, "debris": 2, "supply": 1e300}),
            "rewards.supply",
        ),
    ] {
        let (status, body) = app.observe_raw(id, number, &rewards).await;
        assert_problem(status, &body, 400, Some(field));
    }
    assert_eq!(revision(&app, id).await, before, "nothing was written");
    // The range's ends are accepted, and the model copes.
    app.observe(id, number, &json!([1e15, -1e15, 1e-300])).await;
    still_usable(&app, id).await;
}

#[tokio::test]
async fn external_trials_with_absurd_rewards_are_refused() {
    let app = spawn_app().await;
    let id = app.new_mission(&team_body()).await;
    let before = revision(&app, id).await;
    let (status, body) = app
        .add_trial_raw(
            id,
            &json!({"allocation": [[1, 0, 0], [0, 1, 0], [0, 0, 1]], "rewards": [1e308, 1e308, 1e308]}),
        )
        .await;
    assert_problem(status, &body, 400, Some("rewards[0]"));
    assert_eq!(revision(&app, id).await, before);
    let page = app.trials(id, "").await;
    assert_eq!(page["trials"].as_array().unwrap().len(), 0);
    still_usable(&app, id).await;
}

#[tokio::test]
async fn trait_values_outside_the_range_are_refused_at_creation_and_on_team_changes() {
    let app = spawn_app().await;
    let mut body = team_body();
    body["species"] = species([1e308, 40.0, 30.0]);
    let (status, problem) = app.create_mission_raw(&body).await;
    assert_problem(status, &problem, 400, Some("species[0].traits[0]"));
    body["species"] = species([1e-300, 40.0, 30.0]);
    let (status, problem) = app.create_mission_raw(&body).await;
    assert_problem(status, &problem, 400, Some("species[0].traits[0]"));
    let mut body = team_body();
    body["species"][1]["count"] = json!(1_000_001);
    let (status, problem) = app.create_mission_raw(&body).await;
    assert_problem(status, &problem, 400, Some("species[1].count"));

    let id = app.new_mission(&team_body()).await;
    let before = revision(&app, id).await;
    let (status, problem) = app
        .change_team_raw(id, &json!({"species": species([1e308, 40.0, 30.0])}))
        .await;
    assert_problem(status, &problem, 400, Some("species[0].traits[0]"));
    assert_eq!(revision(&app, id).await, before);
    still_usable(&app, id).await;
}

fn demonstration(rewards: Value, drone: Value) -> Value {
    json!({
        "traits": ["speed", "payload", "battery"],
        "species": [{"name": "drone", "count": 2, "traits": drone}],
        "allocation": [[1], [1], [0]],
        "rewards": rewards
    })
}

#[tokio::test]
async fn demonstrations_with_absurd_values_are_refused_without_a_panic() {
    let app = spawn_app().await;
    let id = mission_with_a_trial(&app).await;
    let before = revision(&app, id).await;
    for (demo, field) in [
        (
            demonstration(json!([1e308, 1, 1]), json!([1, 2, 3])),
            "demonstrations[0].rewards[0]",
        ),
        (
            demonstration(json!([-1e308, 1, 1]), json!([1, 2, 3])),
            "demonstrations[0].rewards[0]",
        ),
        (
            demonstration(json!([1, 1, 1]), json!([1e308, 2, 3])),
            "demonstrations[0].species[0].traits[0]",
        ),
    ] {
        let (status, body) = app.upload_demonstrations_raw(id, &demo).await;
        assert_problem(status, &body, 400, Some(field));
    }
    let csv = "x.search.d,x.debris.d,x.supply.d,q.d.speed,q.d.payload,q.d.battery,reward.search,reward.debris,reward.supply\n1,1,0,1,2,3,1e308,1,1\n";
    let (status, body) = app.upload_raw(id, "text/csv", csv).await;
    assert_eq!(status, 400);
    assert_eq!(body["field"], "row 1, column reward.search", "{body}");
    assert_eq!(revision(&app, id).await, before);
    still_usable(&app, id).await;
}

#[tokio::test]
async fn csv_uploads_with_an_unknown_trait_or_a_duplicate_column_are_refused() {
    let app = spawn_app().await;
    let id = app.new_mission(&team_body()).await;
    let before = revision(&app, id).await;
    let post = async |csv: &str| app.upload_raw(id, "text/csv", csv).await;
    let (status, body) = post("x.search.d,x.debris.d,x.supply.d,q.d.colour,q.d.payload,q.d.battery,reward.search,reward.debris,reward.supply\n1,1,0,1,2,3,1,1,1\n").await;
    assert_problem(status, &body, 400, Some("header, column q.d.colour"));
    let (status, body) = post("x.search.d,x.debris.d,x.supply.d,q.d.speed,q.d.payload,q.d.battery,reward.search,reward.debris,reward.supply,reward.supply\n1,1,0,1,2,3,1,1,1,1\n").await;
    assert_problem(status, &body, 400, Some("header, column reward.supply"));
    assert_eq!(revision(&app, id).await, before);
}

#[tokio::test]
async fn uploads_beyond_the_demonstration_limit_are_refused() {
    let app = spawn_app().await;
    let id = app.new_mission(&team_body()).await;
    let before = revision(&app, id).await;
    let many: Vec<Value> = (0..1001)
        .map(|i| demonstration(json!([f64::from(i), 1, 1]), json!([1, 2, 3])))
        .collect();
    let (status, body) = app.upload_demonstrations_raw(id, &json!(many)).await;
    assert_problem(status, &body, 413, None);
    assert_eq!(revision(&app, id).await, before);
}

#[tokio::test]
async fn an_ask_when_no_robot_is_free_is_a_conflict_not_an_empty_trial() {
    let app = spawn_app().await;
    let mut body = team_body();
    body["max_pending"] = json!(1000);
    let id = app.new_mission(&body).await;
    let counts = [4u64, 3, 2];
    let mut held = [0u64; 3];
    let mut refused = false;
    for _ in 0..60 {
        let (status, trial) = app.ask_raw(id).await;
        if status == 409 {
            assert_problem(status, &trial, 409, None);
            assert_eq!(
                held, counts,
                "refused only when the pending trials hold every robot"
            );
            refused = true;
            break;
        }
        assert_eq!(status, 201, "{trial}");
        for row in trial["allocation"].as_array().unwrap() {
            for (s, n) in row.as_array().unwrap().iter().enumerate() {
                held[s] += n.as_u64().unwrap();
            }
        }
        assert!(held.iter().zip(counts).all(|(h, c)| *h <= c), "{held:?}");
    }
    assert!(refused, "asks stop once every robot is held: {held:?}");
    let mut too_many = team_body();
    too_many["max_pending"] = json!(1_000_000);
    let (status, problem) = app.create_mission_raw(&too_many).await;
    assert_problem(status, &problem, 400, Some("max_pending"));
}

#[tokio::test]
async fn the_mission_name_follows_the_rules_of_other_names() {
    let app = spawn_app().await;
    for name in [json!("x".repeat(10_000)), json!("a\u{0}b"), json!("  ")] {
        let mut body = team_body();
        body["name"] = name;
        let (status, problem) = app.create_mission_raw(&body).await;
        assert_problem(status, &problem, 400, Some("name"));
    }
    let list = app.missions("").await;
    assert_eq!(list["missions"].as_array().unwrap().len(), 0);
}

#[tokio::test]
async fn sequences_are_not_objects() {
    let app = spawn_app().await;
    let mut body = team_body();
    body["strategy_options"] = json!([1]);
    let (status, problem) = app.create_mission_raw(&body).await;
    assert_problem(status, &problem, 400, Some("strategy_options"));
    let id = app.new_mission(&team_body()).await;
    let before = revision(&app, id).await;
    let (status, problem) = app.add_trial_raw(id, &json!([])).await;
    assert_problem(status, &problem, 400, None);
    assert_eq!(revision(&app, id).await, before);
}

#[tokio::test]
async fn an_identical_team_is_a_no_op() {
    let app = spawn_app().await;
    let id = app.new_mission(&team_body()).await;
    let before = revision(&app, id).await;
    let view = app
        .change_team(id, &json!({"species": team_body()["species"]}))
        .await;
    assert_eq!(view["revision"], before);
    assert_eq!(view["teams"].as_array().unwrap().len(), 1);
}

#[tokio::test]
async fn missions_are_listed_in_pages() {
    let app = spawn_app().await;
    let mut ids = Vec::new();
    for _ in 0..5 {
        ids.push(app.new_mission(&team_body()).await);
    }
    let mut seen = Vec::new();
    let mut after: Option<i64> = None;
    loop {
        let query = match after {
            None => "?limit=2".to_string(),
            Some(a) => format!("?limit=2&after={a}"),
        };
        let page = app.missions(&query).await;
        let missions = page["missions"].as_array().unwrap();
        assert!(missions.len() <= 2);
        seen.extend(missions.iter().map(|m| m["id"].as_i64().unwrap()));
        match page["next_after"].as_i64() {
            Some(a) => after = Some(a),
            None => break,
        }
    }
    assert_eq!(seen, ids);
    for bad in ["limit=0", "limit=1001", "after=-1", "colour=red"] {
        let (status, problem) = app.get_json(&format!("/v1/missions?{bad}")).await;
        assert_problem(status, &problem, 400, None);
    }
}

#[tokio::test]
async fn every_error_is_a_problem_body() {
    let app = spawn_app().await;
    for path in [
        "/v1/missions/abc",
        "/v1/missions/1.5",
        "/v1/missions/9223372036854775808",
        "/v1/missions/1/trials/x",
    ] {
        let (status, body) = app.get_json(path).await;
        assert_problem(status, &body, 400, None);
        assert!(body["field"].is_string(), "{path}: {body}");
    }
    let (status, body) = app.get_json("/v1/nothing-here").await;
    assert_problem(status, &body, 404, None);
    let response = app
        .client
        .patch(app.url("/v1/missions"))
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), 405);
    assert_eq!(
        response.headers()["content-type"],
        "application/problem+json"
    );
    let big = "x".repeat(2 << 20);
    let response = app
        .client
        .post(app.url("/v1/missions"))
        .header("content-type", "application/json")
        .body(big)
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), 413);
    assert_eq!(
        response.headers()["content-type"],
        "application/problem+json"
    );
}

#[tokio::test]
async fn json_bodies_must_say_so() {
    let app = spawn_app().await;
    let body = serde_json::to_string(&team_body()).unwrap();
    for content_type in [
        None,
        Some("text/plain"),
        Some("application/x-www-form-urlencoded"),
    ] {
        let mut request = app.client.post(app.url("/v1/missions")).body(body.clone());
        if let Some(ct) = content_type {
            request = request.header("content-type", ct);
        }
        let response = request.send().await.unwrap();
        assert_eq!(response.status(), 415, "{content_type:?}");
    }
    let response = app
        .client
        .post(app.url("/v1/missions/1/demonstrations"))
        .body("[]")
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), 415);
    let list = app.missions("").await;
    assert_eq!(list["missions"].as_array().unwrap().len(), 0);
    // An empty ask needs no type.
    let id = app.new_mission(&team_body()).await;
    app.ask(id).await;
}

#[tokio::test]
async fn other_hosts_and_other_origins_are_refused() {
    let app = spawn_app().await;
    let id = app.new_mission(&team_body()).await;
    let before = revision(&app, id).await;
    let response = app
        .client
        .get(app.url(&format!("/v1/missions/{id}")))
        .header("host", "evil.example")
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), 421);
    let response = app
        .client
        .delete(app.url(&format!("/v1/missions/{id}")))
        .header("origin", "http://evil.example")
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), 403);
    let response = app
        .client
        .post(app.url(&format!("/v1/missions/{id}/trials")))
        .header("origin", "http://evil.example")
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), 403);
    assert_eq!(revision(&app, id).await, before);
    // The dashboard's own origin may write.
    let response = app
        .client
        .post(app.url(&format!("/v1/missions/{id}/trials")))
        .header("origin", format!("http://{}", app.addr))
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), 201);
}

#[tokio::test]
async fn the_dashboard_carries_the_security_headers() {
    let app = spawn_app().await;
    for path in ["/", "/dashboard/app.js", "/v1/missions"] {
        let response = app.client.get(app.url(path)).send().await.unwrap();
        assert_eq!(response.status(), 200);
        let h = response.headers();
        assert_eq!(
            h["content-security-policy"],
            "default-src 'self'; img-src 'self' data:; frame-ancestors 'none'"
        );
        assert_eq!(h["x-content-type-options"], "nosniff");
    }
}

#[tokio::test]
async fn metrics_say_the_format_they_write() {
    let app = spawn_app().await;
    let response = app.client.get(app.url("/metrics")).send().await.unwrap();
    assert_eq!(response.status(), 200);
    let ct = response.headers()["content-type"]
        .to_str()
        .unwrap()
        .to_string();
    assert!(ct.starts_with("application/openmetrics-text"), "{ct}");
    let text = response.text().await.unwrap();
    assert!(text.trim_end().ends_with("# EOF"));
    assert!(text.contains("cocoa_engine_jobs_running"));
}

/// The box posteriors allocation-ucb keeps between asks are reported, in bytes.
#[tokio::test]
async fn metrics_report_the_kept_box_posteriors() {
    let app = spawn_app().await;
    let problem = crate::helpers::paper_problem();
    let id = app
        .new_mission(&crate::helpers::mission_body(&problem, "allocation-ucb", 4))
        .await;
    // The random first trials, then two asks the box posteriors answer.
    let observed = cocoa::strategy::DEFAULT_INITIAL_RANDOM + 2;
    for _ in 0..observed {
        let trial = app.ask(id).await;
        let rewards = crate::helpers::rewards_of(&problem, &trial);
        app.observe(id, trial["number"].as_i64().unwrap(), &json!(rewards))
            .await;
    }
    let (status, text) = app.get("/metrics").await;
    assert_eq!(status, 200);
    let bytes =
        crate::helpers::metric(&text, "cocoa_kept_posterior_bytes").expect("the gauge, a number");
    // At least this mission's: 3 tasks x 960 box rows x (observations + phantom) x 8 bytes,
    // kept at the last ask (one observation before the last).
    assert!(bytes >= (3 * 960 * observed * 8) as f64, "{bytes}");
    app.stop().await;
}

#[tokio::test]
async fn model_points_outside_the_range_are_refused() {
    let app = spawn_app().await;
    let id = mission_with_a_trial(&app).await;
    for (points, field) in [
        ("[[1e300,1,1]]", "points[0][0]"),
        ("[[1,2,3],[1,1e20,1]]", "points[1][1]"),
    ] {
        let (status, body) = app
            .get_json(&format!("/v1/missions/{id}/model?points={points}"))
            .await;
        assert_problem(status, &body, 400, Some(field));
    }
    let (status, body) = app
        .get_json(&format!(
            "/v1/missions/{id}/model?space=normalized&points=[[0.5,0.5,0.5]]"
        ))
        .await;
    assert_eq!(status, 200, "{body}");
}

#[tokio::test]
async fn oversized_targets_and_headers_are_problem_bodies() {
    let app = spawn_app().await;
    let long = format!("/v1/missions?after={}", "1".repeat(62 << 10));
    let response = app.client.get(app.url(&long)).send().await.unwrap();
    assert_eq!(response.status(), 414);
    assert_eq!(
        response.headers()["content-type"],
        "application/problem+json"
    );
    let response = app
        .client
        .get(app.url("/v1/missions"))
        .header("x-padding", "p".repeat(100 << 10))
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), 431);
    assert_eq!(
        response.headers()["content-type"],
        "application/problem+json"
    );
    // A model read of many points still fits.
    let id = mission_with_a_trial(&app).await;
    let points = vec![vec![45.0, 440.0, 80.0]; 2000];
    let (status, body) = app
        .get_json(&format!(
            "/v1/missions/{id}/model?points={}",
            serde_json::to_string(&points).unwrap()
        ))
        .await;
    assert_eq!(status, 200, "{body}");
    assert_eq!(body["tasks"][0]["mean"].as_array().unwrap().len(), 2000);
}

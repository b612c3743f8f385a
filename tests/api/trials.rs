use serde_json::json;

use crate::helpers::{mission_body, paper_problem, rewards_of, spawn_app};

#[tokio::test]
async fn a_full_100_trial_mission_improves_and_everything_is_recorded() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let id = app
        .create_mission(&mission_body(&problem, "allocation-ucb", 3))
        .await;
    let mut totals = Vec::new();
    for n in 1..=100 {
        let (status, trial) = app.ask(id).await;
        assert_eq!(status, 201, "{trial}");
        assert_eq!(trial["number"], n);
        assert_eq!(trial["status"], "pending");
        let rewards = rewards_of(&problem, &trial);
        let (status, done) = app.observe(id, n, &json!(rewards)).await;
        assert_eq!(status, 200, "{done}");
        assert_eq!(done["status"], "completed");
        totals.push(rewards.iter().sum::<f64>());
    }
    let best = totals.iter().copied().fold(f64::MIN, f64::max);
    assert!(
        best > 0.85 * problem.optimum,
        "best {best} of optimum {}",
        problem.optimum
    );
    let (_, mission) = app.get_json(&format!("/v1/missions/{id}")).await;
    assert_eq!(mission["trials_completed"], 100);
    assert!((mission["best_total"].as_f64().unwrap() - best).abs() < 1e-9);
    // Paging through every trial.
    let mut seen = 0;
    let mut after = 0;
    loop {
        let (_, page) = app
            .get_json(&format!("/v1/missions/{id}/trials?limit=30&after={after}"))
            .await;
        let trials = page["trials"].as_array().unwrap();
        seen += trials.len();
        match page["next_after"].as_i64() {
            Some(next) => after = next,
            None => break,
        }
    }
    assert_eq!(seen, 100);
    // CSV export: a header and one line per trial.
    let csv = app
        .client
        .get(app.url(&format!("/v1/missions/{id}/trials")))
        .header("accept", "text/csv")
        .send()
        .await
        .unwrap();
    assert!(
        csv.headers()["content-type"]
            .to_str()
            .unwrap()
            .starts_with("text/csv")
    );
    let text = csv.text().await.unwrap();
    assert_eq!(text.lines().count(), 101);
    assert!(text.lines().next().unwrap().contains("reward_task-1"));
    app.stop().await;
}

#[tokio::test]
async fn asking_is_idempotent_while_a_trial_is_pending_and_observing_twice_is_a_no_op() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let id = app
        .create_mission(&mission_body(&problem, "random", 4))
        .await;
    let (s1, first) = app.ask(id).await;
    let (s2, again) = app.ask(id).await;
    assert_eq!((s1, s2), (201, 200));
    assert_eq!(first["number"], again["number"]);
    assert_eq!(first["allocation"], again["allocation"]);
    // The coalition by name matches the matrix.
    let robots: u64 = first["coalition"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|t| {
            t["robots"]
                .as_object()
                .unwrap()
                .values()
                .map(|v| v.as_u64().unwrap())
        })
        .sum();
    let matrix: u64 = first["allocation"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|r| r.as_array().unwrap().iter().map(|v| v.as_u64().unwrap()))
        .sum();
    assert_eq!(robots, matrix);
    let rewards = json!({"task-1": 1.0, "task-2": 2.5, "task-3": 0.25});
    let (a, one) = app.observe(id, 1, &rewards).await;
    let (b, two) = app.observe(id, 1, &json!([1.0, 2.5, 0.25])).await;
    assert_eq!((a, b), (200, 200), "{one} {two}");
    assert_eq!(one, two, "the same rewards again return the same trial");
    let (c, conflict) = app.observe(id, 1, &json!([1.0, 2.5, 9.0])).await;
    assert_eq!(c, 409, "{conflict}");
    let (_, mission) = app.get_json(&format!("/v1/missions/{id}")).await;
    assert_eq!(mission["trials_completed"], 1, "nothing was counted twice");
    let (s3, next) = app.ask(id).await;
    assert_eq!((s3, next["number"].as_i64()), (201, Some(2)));
    app.stop().await;
}

#[tokio::test]
async fn every_error_class_is_a_4xx_and_changes_nothing() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let id = app.create_mission(&mission_body(&problem, "us", 5)).await;
    let (_, _) = app.ask(id).await;
    let (_, before) = app.get_json(&format!("/v1/missions/{id}")).await;
    let cases: Vec<(serde_json::Value, u16, &str)> = vec![
        (json!([1.0, 2.0]), 400, "rewards"),
        (json!([1.0, 2.0, "x"]), 400, "rewards[2]"),
        (json!({"task-1": 1.0, "task-2": 1.0}), 400, "rewards.task-3"),
        (
            json!({"task-1": 1.0, "task-2": 1.0, "task-3": 1.0, "task-9": 1.0}),
            400,
            "rewards.task-9",
        ),
        (json!("nope"), 400, "rewards"),
    ];
    for (rewards, status, field) in cases {
        let (got, problem) = app.observe(id, 1, &rewards).await;
        assert_eq!(got, status, "{rewards}: {problem}");
        assert!(
            problem["detail"].as_str().unwrap().contains(field),
            "{field}: {problem}"
        );
    }
    assert_eq!(app.observe(id, 99, &json!([1.0, 1.0, 1.0])).await.0, 404);
    assert_eq!(app.observe(999, 1, &json!([1.0, 1.0, 1.0])).await.0, 404);
    let (status, _) = app
        .post(
            &format!("/v1/missions/{id}/trials/1/observations"),
            &json!({"rewards": [1, 1, 1], "extra": 1}),
        )
        .await;
    assert_eq!(status, 400);
    let (status, _) = app
        .get_json(&format!("/v1/missions/{id}/trials?status=weird"))
        .await;
    assert_eq!(status, 400);
    let (status, _) = app
        .get_json(&format!("/v1/missions/{id}/trials?limit=abc"))
        .await;
    assert_eq!(status, 400);
    // External trials: over-allocation and missing parts.
    let (status, p) = app.post(&format!("/v1/missions/{id}/trials"), &json!({"allocation": [[99, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]], "rewards": [1, 1, 1]})).await;
    assert_eq!(status, 400, "{p}");
    let (status, _) = app
        .post(
            &format!("/v1/missions/{id}/trials"),
            &json!({"allocation": [[0, 0, 0, 0]]}),
        )
        .await;
    assert_eq!(status, 400);
    // Abandon, then observing the abandoned trial is an illegal transition.
    let (status, abandoned) = app
        .post_empty(&format!("/v1/missions/{id}/trials/1/abandon"))
        .await;
    assert_eq!(
        (status, abandoned["status"].as_str()),
        (200, Some("abandoned"))
    );
    let (status, p) = app.observe(id, 1, &json!([1.0, 1.0, 1.0])).await;
    assert_eq!(status, 409, "{p}");
    let (_, after) = app.get_json(&format!("/v1/missions/{id}")).await;
    assert_eq!(after["trials_completed"], before["trials_completed"]);
    assert_eq!(after["best_total"], before["best_total"]);
    app.stop().await;
}

#[tokio::test]
async fn external_trials_are_recorded_and_learned_from() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let id = app
        .create_mission(&mission_body(&problem, "cmtab", 6))
        .await;
    let best = problem.optimum_allocation.rows().to_vec();
    let rewards = problem.expected_rewards(&problem.optimum_allocation);
    let (status, trial) = app
        .post(
            &format!("/v1/missions/{id}/trials"),
            &json!({"allocation": best, "rewards": rewards}),
        )
        .await;
    assert_eq!(status, 201, "{trial}");
    assert_eq!(trial["source"], "external");
    assert_eq!(trial["status"], "completed");
    let (status, model) = app.get_json(&format!("/v1/missions/{id}/model")).await;
    assert_eq!(status, 200, "{model}");
    assert_eq!(
        model["tasks"][0]["observations"], 2,
        "the phantom point and the external trial"
    );
    let (status, model) = app
        .get_json(&format!(
            "/v1/missions/{id}/model?space=normalised&task=task-2&points=[[0.3,0.3,0.3]]"
        ))
        .await;
    assert_eq!(status, 200, "{model}");
    assert_eq!(model["tasks"].as_array().unwrap().len(), 1);
    assert!(model["tasks"][0]["mean"][0].is_number());
    assert!(model["best_allocation"].is_array());
    let (status, _) = app
        .get_json(&format!("/v1/missions/{id}/model?points=[[1,2]]"))
        .await;
    assert_eq!(status, 400);
    app.stop().await;
}

#[tokio::test]
async fn pending_trials_reserve_their_robots() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let mut body = mission_body(&problem, "random", 8);
    body["max_pending"] = json!(3);
    let id = app.create_mission(&body).await;
    let counts: Vec<u64> = problem
        .team
        .counts()
        .iter()
        .map(|&c| u64::from(c))
        .collect();
    let mut used = vec![0u64; counts.len()];
    let mut numbers = Vec::new();
    for _ in 0..3 {
        let (status, trial) = app.ask(id).await;
        assert_eq!(status, 201);
        numbers.push(trial["number"].as_i64().unwrap());
        for row in trial["allocation"].as_array().unwrap() {
            for (s, v) in row.as_array().unwrap().iter().enumerate() {
                used[s] += v.as_u64().unwrap();
            }
        }
    }
    assert!(
        used.iter().zip(&counts).all(|(u, c)| u <= c),
        "concurrent trials use {used:?} of {counts:?}"
    );
    assert_eq!(numbers, vec![1, 2, 3]);
    let (status, again) = app.ask(id).await;
    assert_eq!(
        (status, again["number"].as_i64()),
        (200, Some(1)),
        "at max_pending the oldest pending comes back"
    );
    let (_, pending) = app
        .get_json(&format!("/v1/missions/{id}/trials?status=pending"))
        .await;
    assert_eq!(pending["trials"].as_array().unwrap().len(), 3);
    app.post_empty(&format!("/v1/missions/{id}/trials/2/abandon"))
        .await;
    let (status, fresh) = app.ask(id).await;
    assert_eq!(
        (status, fresh["number"].as_i64()),
        (201, Some(4)),
        "an abandoned trial frees its slot"
    );
    app.stop().await;
}

#[tokio::test]
async fn a_new_team_keeps_the_maps_and_is_refused_while_trials_are_pending() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let id = app
        .create_mission(&mission_body(&problem, "cmtab", 9))
        .await;
    for n in 1..=5 {
        let (_, trial) = app.ask(id).await;
        app.observe(id, n, &json!(rewards_of(&problem, &trial)))
            .await;
    }
    let (_, _) = app.ask(id).await;
    let new_team = json!({"species": [
        {"name": "species-1", "count": 3, "traits": problem.team.species()[0].traits},
        {"name": "species-2", "count": 6, "traits": problem.team.species()[1].traits}
    ]});
    let (status, p) = app.put(&format!("/v1/missions/{id}/team"), &new_team).await;
    assert_eq!(status, 409, "{p}");
    app.post_empty(&format!("/v1/missions/{id}/trials/6/abandon"))
        .await;
    let (status, mission) = app.put(&format!("/v1/missions/{id}/team"), &new_team).await;
    assert_eq!(status, 200, "{mission}");
    assert_eq!(mission["team"]["version"], 1);
    assert_eq!(mission["teams"].as_array().unwrap().len(), 2);
    let (_, model) = app.get_json(&format!("/v1/missions/{id}/model")).await;
    assert_eq!(
        model["tasks"][0]["observations"], 6,
        "the phantom point and five trials carry over"
    );
    let (status, trial) = app.ask(id).await;
    assert_eq!(status, 201);
    assert_eq!(trial["team_version"], 1);
    assert_eq!(
        trial["allocation"][0].as_array().unwrap().len(),
        2,
        "allocations are over the new species"
    );
    let (status, _) = app
        .put(
            &format!("/v1/missions/{id}/team"),
            &json!({"species": [{"name": "x", "count": 1, "traits": [1.0]}]}),
        )
        .await;
    assert_eq!(status, 409, "still pending");
    app.stop().await;
}

#[tokio::test]
async fn the_model_read_after_an_observation_is_never_the_one_from_before() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let id = app
        .create_mission(&mission_body(&problem, "random", 11))
        .await;
    let path = format!("/v1/missions/{id}/model?space=normalised&points=[[0.2,0.4,0.6]]");
    let mut previous: Option<serde_json::Value> = None;
    for n in 1..=4 {
        let (status, trial) = app.ask(id).await;
        assert_eq!(status, 201, "{trial}");
        // Read while the trial is pending (twice: the second is the same answer).
        let (_, pending) = app.get_json(&path).await;
        let (_, again) = app.get_json(&path).await;
        assert_eq!(pending, again);
        if let Some(previous) = &previous {
            assert_eq!(&pending, previous, "a suggestion does not change the maps");
        }
        let (status, _) = app
            .observe(id, n, &json!(rewards_of(&problem, &trial)))
            .await;
        assert_eq!(status, 200);
        let (status, model) = app.get_json(&path).await;
        assert_eq!(status, 200, "{model}");
        assert_eq!(model["tasks"][0]["observations"], n);
        assert_ne!(model["tasks"][0]["mean"], pending["tasks"][0]["mean"]);
        previous = Some(model);
    }
    app.stop().await;
}

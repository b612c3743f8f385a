use serde_json::json;

use crate::helpers::{mission_body, paper_problem, rewards_of, spawn_app};

#[tokio::test]
async fn a_full_100_trial_mission_improves_and_everything_is_recorded() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let id = app
        .new_mission(&mission_body(&problem, "allocation-ucb", 3))
        .await;
    let mut totals = Vec::new();
    for n in 1..=100 {
        let trial = app.ask(id).await;
        assert_eq!(trial["number"], n);
        assert_eq!(trial["status"], "pending");
        let rewards = rewards_of(&problem, &trial);
        let done = app.observe(id, n, &json!(rewards)).await;
        assert_eq!(done["status"], "completed");
        totals.push(rewards.iter().sum::<f64>());
    }
    let best = totals.iter().copied().fold(f64::MIN, f64::max);
    assert!(
        best > 0.85 * problem.optimum,
        "best {best} of optimum {}",
        problem.optimum
    );
    let mission = app.mission(id).await;
    assert_eq!(mission["trials_completed"], 100);
    assert!((mission["best_total"].as_f64().unwrap() - best).abs() < 1e-9);
    // Paging through every trial.
    let mut seen = 0;
    let mut after = 0;
    loop {
        let page = app.trials(id, &format!("?limit=30&after={after}")).await;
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
    let id = app.new_mission(&mission_body(&problem, "random", 4)).await;
    let first = app.ask(id).await;
    let again = app.ask_again(id).await;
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
    let one = app.observe(id, 1, &rewards).await;
    let two = app.observe(id, 1, &json!([1.0, 2.5, 0.25])).await;
    assert_eq!(one, two, "the same rewards again return the same trial");
    let (c, conflict) = app.observe_raw(id, 1, &json!([1.0, 2.5, 9.0])).await;
    assert_eq!(c, 409, "{conflict}");
    let mission = app.mission(id).await;
    assert_eq!(mission["trials_completed"], 1, "nothing was counted twice");
    let next = app.ask(id).await;
    assert_eq!(next["number"].as_i64(), Some(2));
    app.stop().await;
}

#[tokio::test]
async fn every_error_class_is_a_4xx_and_changes_nothing() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let id = app.new_mission(&mission_body(&problem, "us", 5)).await;
    app.ask(id).await;
    let before = app.mission(id).await;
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
        let (got, problem) = app.observe_raw(id, 1, &rewards).await;
        assert_eq!(got, status, "{rewards}: {problem}");
        assert!(
            problem["detail"].as_str().unwrap().contains(field),
            "{field}: {problem}"
        );
    }
    let ones = json!([1.0, 1.0, 1.0]);
    assert_eq!(app.observe_raw(id, 99, &ones).await.0, 404);
    assert_eq!(app.observe_raw(999, 1, &ones).await.0, 404);
    let (status, _) = app
        .post(
            &format!("/v1/missions/{id}/trials/1/observations"),
            &json!({"rewards": [1, 1, 1], "extra": 1}),
        )
        .await;
    assert_eq!(status, 400);
    assert_eq!(app.trials_raw(id, "?status=weird").await.0, 400);
    assert_eq!(app.trials_raw(id, "?limit=abc").await.0, 400);
    // External trials: over-allocation and missing parts.
    let over =
        json!({"allocation": [[99, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]], "rewards": [1, 1, 1]});
    let (status, p) = app.add_trial_raw(id, &over).await;
    assert_eq!(status, 400, "{p}");
    let (status, _) = app
        .add_trial_raw(id, &json!({"allocation": [[0, 0, 0, 0]]}))
        .await;
    assert_eq!(status, 400);
    // Abandon, then observing the abandoned trial is an illegal transition.
    let abandoned = app.abandon(id, 1).await;
    assert_eq!(abandoned["status"], "abandoned");
    let (status, p) = app.observe_raw(id, 1, &ones).await;
    assert_eq!(status, 409, "{p}");
    let after = app.mission(id).await;
    assert_eq!(after["trials_completed"], before["trials_completed"]);
    assert_eq!(after["best_total"], before["best_total"]);
    app.stop().await;
}

#[tokio::test]
async fn external_trials_are_recorded_and_learned_from() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let id = app.new_mission(&mission_body(&problem, "cmtab", 6)).await;
    let best = problem.optimum_allocation.rows().to_vec();
    let rewards = problem.expected_rewards(&problem.optimum_allocation);
    let trial = app
        .add_trial(id, &json!({"allocation": best, "rewards": rewards}))
        .await;
    assert_eq!(trial["source"], "external");
    assert_eq!(trial["status"], "completed");
    let model = app.model(id, "").await;
    assert_eq!(
        model["tasks"][0]["observations"], 2,
        "the phantom point and the external trial"
    );
    let model = app
        .model(id, "?space=normalised&task=task-2&points=[[0.3,0.3,0.3]]")
        .await;
    assert_eq!(model["tasks"].as_array().unwrap().len(), 1);
    assert!(model["tasks"][0]["mean"][0].is_number());
    assert!(model["best_allocation"].is_array());
    assert_eq!(app.model_raw(id, "?points=[[1,2]]").await.0, 400);
    app.stop().await;
}

#[tokio::test]
async fn pending_trials_reserve_their_robots() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let mut body = mission_body(&problem, "random", 8);
    body["max_pending"] = json!(3);
    let id = app.new_mission(&body).await;
    let counts: Vec<u64> = problem
        .team
        .counts()
        .iter()
        .map(|&c| u64::from(c))
        .collect();
    let mut used = vec![0u64; counts.len()];
    let mut numbers = Vec::new();
    for _ in 0..3 {
        let trial = app.ask(id).await;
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
    let again = app.ask_again(id).await;
    assert_eq!(
        again["number"].as_i64(),
        Some(1),
        "at max_pending the oldest pending comes back"
    );
    let pending = app.trials(id, "?status=pending").await;
    assert_eq!(pending["trials"].as_array().unwrap().len(), 3);
    app.abandon(id, 2).await;
    let fresh = app.ask(id).await;
    assert_eq!(
        fresh["number"].as_i64(),
        Some(4),
        "an abandoned trial frees its slot"
    );
    app.stop().await;
}

#[tokio::test]
async fn a_new_team_keeps_the_maps_and_is_refused_while_trials_are_pending() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let id = app.new_mission(&mission_body(&problem, "cmtab", 9)).await;
    for n in 1..=5 {
        let trial = app.ask(id).await;
        app.observe(id, n, &json!(rewards_of(&problem, &trial)))
            .await;
    }
    app.ask(id).await;
    let new_team = json!({"species": [
        {"name": "species-1", "count": 3, "traits": problem.team.species()[0].traits},
        {"name": "species-2", "count": 6, "traits": problem.team.species()[1].traits}
    ]});
    let (status, p) = app.change_team_raw(id, &new_team).await;
    assert_eq!(status, 409, "{p}");
    app.abandon(id, 6).await;
    let mission = app.change_team(id, &new_team).await;
    assert_eq!(mission["team"]["version"], 1);
    assert_eq!(mission["teams"].as_array().unwrap().len(), 2);
    let model = app.model(id, "").await;
    assert_eq!(
        model["tasks"][0]["observations"], 6,
        "the phantom point and five trials carry over"
    );
    let trial = app.ask(id).await;
    assert_eq!(trial["team_version"], 1);
    assert_eq!(
        trial["allocation"][0].as_array().unwrap().len(),
        2,
        "allocations are over the new species"
    );
    let (status, _) = app
        .change_team_raw(
            id,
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
    let id = app.new_mission(&mission_body(&problem, "random", 11)).await;
    let query = "?space=normalised&points=[[0.2,0.4,0.6]]";
    let mut previous: Option<serde_json::Value> = None;
    for n in 1..=4 {
        let trial = app.ask(id).await;
        // Read while the trial is pending (twice: the second is the same answer).
        let pending = app.model(id, query).await;
        let again = app.model(id, query).await;
        assert_eq!(pending, again);
        if let Some(previous) = &previous {
            assert_eq!(&pending, previous, "a suggestion does not change the maps");
        }
        app.observe(id, n, &json!(rewards_of(&problem, &trial)))
            .await;
        let model = app.model(id, query).await;
        assert_eq!(model["tasks"][0]["observations"], n);
        assert_ne!(model["tasks"][0]["mean"], pending["tasks"][0]["mean"]);
        previous = Some(model);
    }
    app.stop().await;
}

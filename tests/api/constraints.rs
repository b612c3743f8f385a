//! Missions with rules: every suggestion of every strategy satisfies them, the model's best
//! allocation too, rules in conflict are refused naming them, external trials that break them
//! are kept and say which, and a team change carries or replaces them; a team too large to
//! enumerate takes rules too (its integer program).

use serde_json::{Value, json};

use crate::helpers::{mission_body, paper_problem, rewards_of, spawn_app};
use cocoa::domain::{Constraints, ConstraintsSpec, Name};

/// Rules over paper-team-1 (tasks task-1..3; species-1..4 of 7, 3, 5, 4 robots; payload about
/// 360-440 per robot).
fn rules() -> Value {
    json!({
        "tasks": {
            "task-1": {"min_robots": 3, "max_robots": 8},
            "task-2": {"species": {"species-1": {"max": 0}, "species-4": {"min": 1}}},
            "task-3": {"min_traits": {"payload": 1500.0}}
        }
    })
}

/// The rules of `spec` resolved against the problem's team.
fn resolved(spec: &Value) -> Constraints {
    let problem = paper_problem();
    let spec: ConstraintsSpec = serde_json::from_value(spec.clone()).unwrap();
    let tasks: Vec<Name> = problem.tasks.clone();
    Constraints::resolve(&spec, &tasks, &problem.team).unwrap()
}

fn rows(value: &Value) -> Vec<Vec<u32>> {
    serde_json::from_value(value.clone()).unwrap()
}

#[tokio::test]
async fn fifty_suggestions_of_a_constrained_mission_all_satisfy_its_rules() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let mut body = mission_body(&problem, "allocation-ucb", 3);
    body["constraints"] = rules();
    let id = app.new_mission(&body).await;
    assert_eq!(app.mission(id).await["constraints"], rules());
    let c = resolved(&rules());
    let counts = problem.team.counts();
    let mut distinct = std::collections::BTreeSet::new();
    for _ in 0..50 {
        let trial = app.ask(id).await;
        let allocation = rows(&trial["allocation"]);
        assert_eq!(
            c.violations(&allocation, &problem.team, &counts),
            Vec::<String>::new(),
            "trial {} breaks the rules: {allocation:?}",
            trial["number"]
        );
        assert!(trial.get("violations").is_none(), "{trial}");
        distinct.insert(allocation);
        let rewards = rewards_of(&problem, &trial);
        app.observe(id, trial["number"].as_i64().unwrap(), &json!(rewards))
            .await;
    }
    assert!(
        distinct.len() > 5,
        "it explores: {} distinct",
        distinct.len()
    );
    let model = app.model(id, "").await;
    let best = rows(&model["best_allocation"]);
    assert!(c.allows(&best, &problem.team, &counts), "{best:?}");
    app.stop().await;
}

#[tokio::test]
async fn every_strategy_proposes_only_allowed_allocations() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let spec = json!({"tasks": {"task-1": {"min_robots": 2, "species": {"species-3": {"max": 1}}},
                                "task-2": {"max_robots": 4}},
                      "deploy_all": true});
    let c = resolved(&spec);
    let counts = problem.team.counts();
    for strategy in ["allocation-ucb", "cmtab", "ia", "us", "fd", "random"] {
        let mut body = mission_body(&problem, strategy, 11);
        body["constraints"] = spec.clone();
        let id = app.new_mission(&body).await;
        for _ in 0..12 {
            let trial = app.ask(id).await;
            let allocation = rows(&trial["allocation"]);
            assert!(
                c.allows(&allocation, &problem.team, &counts),
                "{strategy}: {allocation:?} breaks {:?}",
                c.violations(&allocation, &problem.team, &counts)
            );
            let rewards = rewards_of(&problem, &trial);
            app.observe(id, trial["number"].as_i64().unwrap(), &json!(rewards))
                .await;
        }
    }
    app.stop().await;
}

#[tokio::test]
async fn rules_no_allocation_satisfies_are_refused_naming_them() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let cases = [
        // 19 robots in all; two tasks asking 10 each.
        (
            json!({"tasks": {"task-1": {"min_robots": 10}, "task-2": {"min_robots": 10}}}),
            vec![
                "constraints.tasks.task-1.min_robots",
                "constraints.tasks.task-2.min_robots",
            ],
        ),
        // Every robot out, but no task may take species-2.
        (
            json!({"deploy_all": true, "tasks": {"task-1": {"species": {"species-2": {"max": 0}}},
                   "task-2": {"species": {"species-2": {"max": 0}}},
                   "task-3": {"species": {"species-2": {"max": 0}}, "max_robots": 30}}}),
            vec![
                "constraints.tasks.task-1.species.species-2.max",
                "constraints.tasks.task-2.species.species-2.max",
                "constraints.tasks.task-3.species.species-2.max",
                "constraints.deploy_all",
            ],
        ),
    ];
    for (spec, named) in cases {
        let mut body = mission_body(&problem, "allocation-ucb", 1);
        body["constraints"] = spec.clone();
        let (status, error) = app.create_mission_raw(&body).await;
        assert_eq!(status, 400, "{spec}: {error}");
        let detail = error["detail"].as_str().unwrap();
        for rule in &named {
            assert!(detail.contains(rule), "{rule} not in {detail}");
        }
        assert!(
            !detail.contains("max_robots"),
            "a rule not in the conflict is not named: {detail}"
        );
    }
    for (spec, field) in [
        (
            json!({"tasks": {"nope": {"min_robots": 1}}}),
            "constraints.tasks.nope",
        ),
        (
            json!({"tasks": {"task-1": {"species": {"cat": {"max": 0}}}}}),
            "constraints.tasks.task-1.species.cat",
        ),
        (
            json!({"tasks": {"task-1": {"min_traits": {"payload": -1}}}}),
            "constraints.tasks.task-1.min_traits.payload",
        ),
        (
            json!({"tasks": {"task-1": {"min_robots": 3, "max_robots": 2}}}),
            "constraints.tasks.task-1.min_robots",
        ),
        (json!({"tasks": {"task-1": {"least": 1}}}), "constraints"),
    ] {
        let mut body = mission_body(&problem, "allocation-ucb", 1);
        body["constraints"] = spec.clone();
        let (status, error) = app.create_mission_raw(&body).await;
        assert_eq!(status, 400, "{spec}: {error}");
        assert!(
            error["detail"].as_str().unwrap().contains(field),
            "{field}: {error}"
        );
    }
    assert_eq!(app.missions("").await["missions"], json!([]));
    app.stop().await;
}

#[tokio::test]
async fn an_external_trial_that_breaks_a_rule_is_kept_and_names_it() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let mut body = mission_body(&problem, "allocation-ucb", 2);
    body["constraints"] = rules();
    let id = app.new_mission(&body).await;
    // task-1 gets one robot (min 3), task-2 a species-1 robot (max 0).
    let allocation = json!([[1, 0, 0, 0], [1, 0, 0, 1], [0, 2, 2, 0]]);
    let trial = app
        .add_trial(
            id,
            &json!({"allocation": allocation, "rewards": [1.0, 2.0, 3.0]}),
        )
        .await;
    assert_eq!(trial["source"], "external");
    assert_eq!(
        trial["violations"],
        json!([
            "constraints.tasks.task-1.min_robots",
            "constraints.tasks.task-2.species.species-1.max"
        ])
    );
    let number = trial["number"].as_i64().unwrap();
    let listed = app.trials(id, "").await;
    assert_eq!(
        listed["trials"][0]["violations"], trial["violations"],
        "{listed}"
    );
    assert_eq!(listed["trials"][0]["number"], number);
    // A suggestion after it still satisfies the rules.
    let next = app.ask(id).await;
    let c = resolved(&rules());
    assert!(c.allows(
        &rows(&next["allocation"]),
        &problem.team,
        &problem.team.counts()
    ));
    app.stop().await;
}

#[tokio::test]
async fn a_team_change_keeps_or_replaces_the_rules_and_a_refused_one_changes_nothing() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let mut body = mission_body(&problem, "allocation-ucb", 4);
    body["constraints"] = rules();
    let id = app.new_mission(&body).await;
    let before = app.mission(id).await;
    let species = before["team"]["species"].clone();
    // Without species-4, task-2's rule "species-4 min 1" names a species the team lacks.
    let without_4: Vec<Value> = species.as_array().unwrap()[..3].to_vec();
    let (status, error) = app
        .change_team_raw(id, &json!({"species": without_4}))
        .await;
    assert_eq!(status, 400, "{error}");
    assert!(
        error["detail"]
            .as_str()
            .unwrap()
            .contains("constraints.tasks.task-2.species.species-4"),
        "{error}"
    );
    assert_eq!(
        app.mission(id).await,
        before,
        "a refused change changes nothing"
    );
    // With new rules for the new team it goes through, and they hold from then on.
    let new_rules = json!({"tasks": {"task-3": {"min_robots": 4}}, "deploy_all": true});
    let changed = app
        .change_team(id, &json!({"species": without_4, "constraints": new_rules}))
        .await;
    assert_eq!(changed["constraints"], new_rules);
    assert_eq!(changed["team"]["version"], 1);
    let trial = app.ask(id).await;
    let allocation = rows(&trial["allocation"]);
    assert!(allocation[2].iter().sum::<u32>() >= 4, "{allocation:?}");
    let deployed: Vec<u32> = (0..3)
        .map(|s| allocation.iter().map(|r| r[s]).sum())
        .collect();
    assert_eq!(deployed, [7, 3, 5], "every robot out: {allocation:?}");
    app.stop().await;
}

#[tokio::test]
async fn a_team_too_large_to_enumerate_takes_rules_too() {
    // 8 species of 15 robots on 8 tasks: a per-task species box of 16^8 rows, so the rules go
    // to their integer program.
    let app = spawn_app().await;
    let species: Vec<Value> = (0..8)
        .map(|s| {
            json!({"name": format!("s{s}"), "count": 15,
                   "traits": (0..4).map(|u| ((s * 7 + u * 3) % 5 + 1) as f64).collect::<Vec<_>>()})
        })
        .collect();
    let tasks: Vec<String> = (1..=8).map(|m| format!("task-{m}")).collect();
    let spec = json!({
        "tasks": {
            "task-1": {"min_robots": 10, "max_robots": 20, "species": {"s1": {"max": 0}}},
            "task-4": {"min_traits": {"t2": 60.0}, "species": {"s4": {"min": 3}}},
            "task-8": {"max_robots": 5}
        },
        "deploy_all": true
    });
    let body = json!({"name": "large", "tasks": tasks, "traits": ["t0", "t1", "t2", "t3"],
                      "species": species, "strategy": "allocation-ucb", "horizon": 100,
                      "seed": 4, "constraints": spec});
    let id = app.new_mission(&body).await;
    let team = cocoa::domain::Team::new(
        &["t0", "t1", "t2", "t3"],
        &serde_json::from_value::<Vec<cocoa::domain::SpeciesSpec>>(json!(species)).unwrap(),
    )
    .unwrap();
    let names: Vec<Name> = tasks
        .iter()
        .map(|t| Name::parse(t, "tasks").unwrap())
        .collect();
    let c = Constraints::resolve(&serde_json::from_value(spec).unwrap(), &names, &team).unwrap();
    let counts = team.counts();
    for _ in 0..20 {
        let trial = app.ask(id).await;
        let allocation = rows(&trial["allocation"]);
        assert!(
            c.allows(&allocation, &team, &counts),
            "{allocation:?} breaks {:?}",
            c.violations(&allocation, &team, &counts)
        );
        // A reward that likes three robots per task.
        let rewards: Vec<f64> = allocation
            .iter()
            .map(|r| -(f64::from(r.iter().sum::<u32>()) - 3.0).powi(2))
            .collect();
        app.observe(id, trial["number"].as_i64().unwrap(), &json!(rewards))
            .await;
    }
    let best = rows(&app.model(id, "").await["best_allocation"]);
    assert!(c.allows(&best, &team, &counts), "{best:?}");
    // Rules nothing satisfies on that team are refused naming them: 5 x 25 > 120 robots.
    let mut refused = body.clone();
    refused["constraints"] = json!({"tasks": {
        "task-1": {"min_robots": 25}, "task-2": {"min_robots": 25}, "task-3": {"min_robots": 25},
        "task-4": {"min_robots": 25}, "task-5": {"min_robots": 25}}});
    let (status, problem) = app.post("/v1/missions", &refused).await;
    assert_eq!(status, 400, "{problem}");
    let detail = problem.to_string();
    for m in 1..=5 {
        assert!(
            detail.contains(&format!("constraints.tasks.task-{m}.min_robots")),
            "{detail}"
        );
    }
    app.stop().await;
}

use serde_json::json;

use crate::helpers::{mission_body, paper_problem, rewards_of, spawn_app};

fn demo(problem: &cocoa::sim::Problem, allocation: &[Vec<u32>]) -> serde_json::Value {
    let x = cocoa::domain::Allocation::new(allocation.to_vec(), &problem.team, 3).unwrap();
    json!({
        "traits": problem.team.traits().iter().map(|t| t.to_string()).collect::<Vec<_>>(),
        "species": problem.team.species().iter().map(|s| json!({"name": s.name.to_string(), "count": s.count, "traits": s.traits})).collect::<Vec<_>>(),
        "allocation": allocation,
        "rewards": problem.expected_rewards(&x),
    })
}

async fn count(app: &crate::helpers::TestApp, id: i64) -> usize {
    let list = app.demonstrations(id).await;
    list["demonstrations"].as_array().unwrap().len()
}

#[tokio::test]
async fn json_and_csv_uploads_are_stored_once_and_warm_the_maps() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let id = app.new_mission(&mission_body(&problem, "cmtab", 1)).await;
    let one = demo(&problem, problem.optimum_allocation.rows());
    let r = app.upload_demonstrations(id, &one).await;
    assert_eq!(r["added"].as_u64(), Some(1), "{r}");
    // The same one again, inside an array with a new one: only the new one counts.
    let other = demo(
        &problem,
        &[vec![1, 0, 0, 0], vec![0, 1, 0, 0], vec![0, 0, 1, 0]],
    );
    let r = app.upload_demonstrations(id, &json!([one, other])).await;
    assert_eq!(
        (
            r["added"].as_u64(),
            r["duplicates"].as_u64(),
            r["total"].as_u64()
        ),
        (Some(1), Some(1), Some(2))
    );
    // CSV, the reference layout (traits by index, species sp1..sp4).
    let mut header = Vec::new();
    for s in 1..=4 {
        for m in 1..=3 {
            header.push(format!("X_sp{s}_task{m}"));
        }
    }
    for s in 1..=4 {
        for u in 1..=3 {
            header.push(format!("Q_trait{u}_sp{s}"));
        }
    }
    header.extend(["score1", "score2", "score3", "total_score"].map(String::from));
    let mut row: Vec<String> = Vec::new();
    for s in 0..4 {
        for m in 0..3 {
            row.push(if m == s % 3 { "1".into() } else { "0".into() });
        }
    }
    for sp in problem.team.species() {
        row.extend(sp.traits.iter().map(|v| v.to_string()));
    }
    row.extend(["1.0", "2.0", "3.0", "6.0"].map(String::from));
    let csv = format!("{}\n{}\n", header.join(","), row.join(","));
    app.upload_csv(id, &csv).await;
    assert_eq!(count(&app, id).await, 3);
    // The named layout.
    let named = "x.task-1.a,x.task-2.a,x.task-3.a,q.a.speed,q.a.payload,q.a.battery,reward.task-1,reward.task-2,reward.task-3\n2,2,2,30,400,40,5,6,7\n";
    app.upload_csv(id, named).await;
    assert_eq!(count(&app, id).await, 4);
    // The model now expects the demonstrated optimum to be good.
    let model = app.model(id, "").await;
    let best: f64 = model["best_predicted_total"].as_f64().unwrap();
    assert!(best > 0.5 * problem.optimum, "{best}");
    app.stop().await;
}

#[tokio::test]
async fn every_bad_upload_names_the_item_or_row_and_column_and_stores_nothing() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let id = app.new_mission(&mission_body(&problem, "cmtab", 2)).await;
    let good = demo(&problem, problem.optimum_allocation.rows());
    let mut short = good.clone();
    short["rewards"] = json!([1.0]);
    let mut over = good.clone();
    over["allocation"] = json!([[99, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]);
    let mut unknown = good.clone();
    unknown["colour"] = json!("red");
    for (body, field) in [
        (json!([good.clone(), short]), "demonstrations[1].rewards"),
        (json!([over]), "demonstrations[0].allocation"),
        (unknown, "demonstrations[0]"),
        (json!([]), "demonstrations"),
    ] {
        let (status, p) = app.upload_demonstrations_raw(id, &body).await;
        assert_eq!(status, 400, "{p}");
        assert!(
            p["detail"].as_str().unwrap().contains(field),
            "{field}: {p}"
        );
    }
    let bad_csv = "x.task-1.a,x.task-2.a,x.task-3.a,q.a.speed,q.a.payload,q.a.battery,reward.task-1,reward.task-2,reward.task-3\n2,2,2,30,400,40,5,6,7\n1,1,1,30,oops,40,5,6,7\n";
    let (status, p) = app.upload_raw(id, "text/csv", bad_csv).await;
    assert_eq!(status, 400);
    assert_eq!(p["field"], "row 2, column q.a.payload", "{p}");
    assert_eq!(app.upload_raw(id, "text/plain", "x").await.0, 415);
    assert_eq!(count(&app, id).await, 0, "nothing was stored");
    assert_eq!(app.upload_demonstrations_raw(999, &good).await.0, 404);
    app.stop().await;
}

#[tokio::test]
async fn demonstrations_can_arrive_mid_mission_and_be_deleted() {
    let app = spawn_app().await;
    let problem = paper_problem();
    let id = app.new_mission(&mission_body(&problem, "cmtab", 3)).await;
    for n in 1..=3 {
        let trial = app.ask(id).await;
        app.observe(id, n, &json!(rewards_of(&problem, &trial)))
            .await;
    }
    app.upload_demonstrations(id, &demo(&problem, problem.optimum_allocation.rows()))
        .await;
    let model = app.model(id, "").await;
    assert_eq!(
        model["tasks"][0]["observations"], 4,
        "the online data stay (phantom + 3 trials)"
    );
    app.ask(id).await;
    let list = app.demonstrations(id).await;
    let demo_id = list["demonstrations"][0]["id"].as_i64().unwrap();
    app.delete_demonstration(id, demo_id).await;
    assert_eq!(
        app.delete(&format!("/v1/missions/{id}/demonstrations/{demo_id}"))
            .await,
        404
    );
    app.delete_demonstrations(id).await;
    assert_eq!(count(&app, id).await, 0);
    app.stop().await;
}

/// With demonstrations, `allocation-ucb` proposes from the warm maps at once (no space-filling
/// start), near the optimum when they are the paper's kind (random allocations 1-2 standard
/// deviations better than random); once they are deleted, the start resumes.
#[tokio::test]
async fn allocation_ucb_skips_its_start_while_demonstrations_warm_the_maps() {
    use rand::SeedableRng;
    let app = spawn_app().await;
    let problem = paper_problem();
    let id = app
        .new_mission(&mission_body(&problem, "allocation-ucb", 4))
        .await;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(4);
    let demos = cocoa::sim::demos::generate(&problem, 100, (1.0, 2.0), &mut rng).unwrap();
    let best_demo = demos
        .iter()
        .map(|d| d.rewards.iter().sum::<f64>())
        .fold(f64::MIN, f64::max);
    app.upload_demonstrations(id, &json!(demos)).await;
    let first = app.ask(id).await;
    assert_eq!(first["reason"], "ucb", "{first}");
    let rewards = rewards_of(&problem, &first);
    let total: f64 = rewards.iter().sum();
    assert!(
        total >= 0.9 * problem.optimum && total > best_demo,
        "first {} earns {total}: optimum {}, best demonstration {best_demo}",
        first["allocation"],
        problem.optimum
    );
    app.observe(id, 1, &json!(rewards)).await;
    app.delete_demonstrations(id).await;
    let second = app.ask(id).await;
    assert_eq!(second["reason"], "initial-random", "{second}");
    app.stop().await;
}

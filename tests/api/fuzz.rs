//! A seeded property test through HTTP: random and extreme values in every numeric field of
//! every write route. After each request: no 5xx; a refused request leaves the mission byte for
//! byte as it was (its row, teams, trials, observations and demonstrations); after an accepted
//! write the next ask and `/model` succeed.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::{Value, json};

use crate::helpers::{TestApp, small_mission, snapshot, spawn_app};

/// Numbers a hostile or careless client sends.
const EXTREMES: [f64; 22] = [
    0.0,
    1.0,
    -1.0,
    0.5,
    3.0,
    1e-300,
    5e-324,
    -5e-324,
    1e-9,
    1e-10,
    1e-6,
    1e9,
    1e12,
    1.000001e12,
    1e15,
    -1e15,
    1.5e15,
    1e200,
    -1e200,
    1e308,
    -1e308,
    4294967296.0,
];

fn number(rng: &mut ChaCha8Rng) -> Value {
    match rng.random_range(0..10) {
        0 => json!(rng.random_range(-1000..1000)),
        1 => json!(rng.random::<f64>() * 100.0),
        2 => json!(u64::MAX),
        3 => json!(i64::MIN),
        _ => json!(EXTREMES[rng.random_range(0..EXTREMES.len())]),
    }
}

fn count(rng: &mut ChaCha8Rng) -> Value {
    match rng.random_range(0..8) {
        0 => json!(1_000_001),
        1 => json!(u32::MAX),
        2 => json!(-1),
        3 => json!(1.5),
        4 => json!(1_000_000),
        _ => json!(rng.random_range(0..5)),
    }
}

fn numbers(rng: &mut ChaCha8Rng, n: usize) -> Value {
    Value::Array((0..n).map(|_| number(rng)).collect())
}

fn species(rng: &mut ChaCha8Rng) -> Value {
    json!([
        {"name": "drone", "count": count(rng), "traits": numbers(rng, 2)},
        {"name": "rover", "count": count(rng), "traits": numbers(rng, 2)}
    ])
}

/// One random write; returns (what, status, body).
async fn write(app: &TestApp, id: i64, rng: &mut ChaCha8Rng) -> (String, u16, Value) {
    let pending = || async {
        let (_, page) = app.trials_raw(id, "?status=pending").await;
        page["trials"]
            .as_array()
            .and_then(|t| t.first())
            .and_then(|t| t["number"].as_i64())
    };
    match rng.random_range(0..7) {
        0 => {
            let number = pending().await.unwrap_or(1);
            let rewards = if rng.random_bool(0.3) {
                json!({"a": number_of(rng), "b": number_of(rng)})
            } else {
                let n = rng.random_range(1..4);
                numbers(rng, n)
            };
            let (s, b) = app.observe_raw(id, number, &rewards).await;
            (format!("observe {number} {rewards}"), s, b)
        }
        1 => {
            let allocation = json!([[count(rng), count(rng)], [count(rng), count(rng)]]);
            let body = json!({"allocation": allocation, "rewards": numbers(rng, 2)});
            let (s, b) = app.add_trial_raw(id, &body).await;
            (format!("external {body}"), s, b)
        }
        2 => {
            let body = json!({"species": species(rng)});
            let (s, b) = app.change_team_raw(id, &body).await;
            (format!("team {body}"), s, b)
        }
        3 => {
            let demo = json!({
                "traits": ["speed", "payload"],
                "species": [{"name": "old", "count": count(rng), "traits": numbers(rng, 2)}],
                "allocation": [[count(rng)], [count(rng)]],
                "rewards": numbers(rng, 2)
            });
            let (s, b) = app.upload_demonstrations_raw(id, &demo).await;
            (format!("demonstration {demo}"), s, b)
        }
        4 => {
            let number = match rng.random_range(0..3) {
                0 => pending().await.unwrap_or(1),
                1 => rng.random_range(-3..30),
                _ => i64::MAX,
            };
            let (s, b) = app
                .post_empty(&format!("/v1/missions/{id}/trials/{number}/abandon"))
                .await;
            (format!("abandon {number}"), s, b)
        }
        5 => {
            let (s, b) = app.ask_raw(id).await;
            ("ask".into(), s, b)
        }
        _ => {
            // A model read with hostile points (not a write, but it must not break anything).
            let points = json!([[number_of(rng), number_of(rng)]]);
            let space = if rng.random_bool(0.5) {
                "raw"
            } else {
                "normalised"
            };
            let (s, b) = app
                .get_json(&format!(
                    "/v1/missions/{id}/model?space={space}&points={}",
                    urlencode(&points.to_string())
                ))
                .await;
            (format!("model {points}"), s, b)
        }
    }
}

fn number_of(rng: &mut ChaCha8Rng) -> Value {
    number(rng)
}

fn urlencode(text: &str) -> String {
    text.bytes()
        .map(|b| match b {
            b'0'..=b'9' | b'a'..=b'z' | b'A'..=b'Z' | b'-' | b'.' | b'_' => (b as char).to_string(),
            _ => format!("%{b:02X}"),
        })
        .collect()
}

/// Random creations with hostile options: none may answer 5xx, a refused one creates nothing.
async fn creations(app: &TestApp, rng: &mut ChaCha8Rng) {
    for _ in 0..40 {
        let mut body = small_mission("fuzzed");
        match rng.random_range(0..6) {
            0 => body["species"] = species(rng),
            1 => body["max_pending"] = count(rng),
            2 => body["horizon"] = count(rng),
            3 => body["seed"] = number(rng),
            4 => {
                let strategy =
                    ["allocation-ucb", "cmtab", "fd", "ia", "us"][rng.random_range(0..5)];
                body["strategy"] = json!(strategy);
                let key = [
                    "initial_random",
                    "initial_random_with_prior",
                    "beta_scale",
                    "delta",
                    "max_rows",
                    "random_starts",
                    "coarse_intervals",
                    "step",
                ][rng.random_range(0..8)];
                body["strategy_options"] = json!({ key: number(rng) });
            }
            _ => {
                let key = [
                    "restarts",
                    "alpha",
                    "max_jitter",
                    "noise_variance",
                    "length_scale",
                ][rng.random_range(0..5)];
                body["strategy_options"] = json!({"maps": {"gp": { key: number(rng) }}});
            }
        }
        let (_, before) = app.get_json("/v1/missions?limit=1000").await;
        let (status, answer) = app.create_mission_raw(&body).await;
        assert!(status < 500, "create {body} -> {status} {answer}");
        if status == 201 {
            let id = answer["id"].as_i64().unwrap();
            let (status, trial) = app.ask_raw(id).await;
            assert!(status < 500, "ask after create {body} -> {status} {trial}");
            let (status, model) = app.get_json(&format!("/v1/missions/{id}/model")).await;
            assert_eq!(status, 200, "model after create {body}: {model}");
        } else {
            let (_, after) = app.get_json("/v1/missions?limit=1000").await;
            assert_eq!(before, after, "a refused creation creates nothing: {body}");
        }
    }
}

#[tokio::test]
async fn hostile_numbers_in_every_write_never_break_a_mission() {
    let app = spawn_app().await;
    let mut rng = ChaCha8Rng::seed_from_u64(20261215);
    creations(&app, &mut rng).await;
    let id = app.new_mission(&small_mission("fuzzed")).await;
    let mut accepted = 0;
    let mut refused = 0;
    for step in 0..150 {
        let before = snapshot(&app.db, id).await;
        let (what, status, body) = write(&app, id, &mut rng).await;
        assert!(status < 500, "step {step}: {what} -> {status} {body}");
        if (200..300).contains(&status) {
            accepted += 1;
            let (s, trial) = app.ask_raw(id).await;
            assert!(
                [200, 201, 409].contains(&s),
                "step {step}: ask after {what} -> {s} {trial}"
            );
            let (s, model) = app
                .get_json(&format!("/v1/missions/{id}/model?points=[[1,1]]"))
                .await;
            assert_eq!(s, 200, "step {step}: model after {what}: {model}");
        } else {
            refused += 1;
            assert!(
                body["type"]
                    .as_str()
                    .is_some_and(|t| t.starts_with("/problems/")),
                "step {step}: {what} -> {status} is a problem body: {body}"
            );
            assert_eq!(
                snapshot(&app.db, id).await,
                before,
                "step {step}: the refused {what} ({status}) changed nothing"
            );
        }
    }
    assert!(
        accepted > 10 && refused > 10,
        "{accepted} accepted, {refused} refused"
    );
    app.stop().await;
}

//! A database written by the previous storage format (whole engine states, see
//! `tests/fixtures/legacy-v1/make.py`) opens with this version: every mission, trial,
//! demonstration and model read is as the old version answered it, and every mission goes on
//! with the suggestions the old version made.

use serde_json::Value;

use crate::helpers::spawn_on;

/// Timestamps of trials made now differ from those the old version made.
fn without_times(mut trial: Value) -> Value {
    if let Some(object) = trial.as_object_mut() {
        object.remove("created_at");
        object.remove("completed_at");
    }
    trial
}

#[tokio::test]
async fn a_database_of_the_previous_format_is_converted_and_goes_on_as_before() {
    let fixture = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/legacy-v1");
    let expected: Value = serde_json::from_str(
        &std::fs::read_to_string(fixture.join("expected.json")).expect("expected.json"),
    )
    .expect("expected JSON");
    let dir = tempfile::tempdir().expect("temp dir");
    let db = dir.path().join("cocoa.db");
    std::fs::copy(fixture.join("cocoa.db"), &db).expect("copy the fixture");
    let app = spawn_on(db.as_path()).await;
    let ids = expected["ids"].as_object().expect("ids");
    assert_eq!(ids.len(), 7);
    let points = expected["points"].as_str().expect("points");
    for (name, id) in ids {
        let id = id.as_i64().expect("id");
        let views = &expected["views"][name];
        assert_eq!(app.mission(id).await, views["mission"], "{name}: mission");
        assert_eq!(
            app.trials(id, "?limit=1000").await,
            views["trials"],
            "{name}: trials"
        );
        assert_eq!(
            app.demonstrations(id).await,
            views["demonstrations"],
            "{name}: demonstrations"
        );
        assert_eq!(
            app.model(id, &format!("?points={points}")).await,
            views["model"],
            "{name}: model"
        );
    }
    // The database keeps no whole engine state once converted.
    let pool = sqlx::SqlitePool::connect(&format!("sqlite://{}", db.display()))
        .await
        .expect("pool");
    let (legacy,): (i64,) = sqlx::query_as("SELECT COUNT(*) FROM legacy_states")
        .fetch_one(&pool)
        .await
        .expect("count");
    assert_eq!(legacy, 0);
    pool.close().await;

    for (name, id) in ids {
        let id = id.as_i64().expect("id");
        let continued = &expected["continued"][name];
        for pending in continued["pending"].as_array().expect("pending") {
            let number = pending["number"].as_i64().expect("number");
            app.observe(id, number, &pending["rewards"]).await;
        }
        for (k, step) in continued["steps"]
            .as_array()
            .expect("steps")
            .iter()
            .enumerate()
        {
            let trial = app.ask(id).await;
            assert_eq!(
                without_times(trial.clone()),
                without_times(step["trial"].clone()),
                "{name}: suggestion {k} after the conversion"
            );
            let number = trial["number"].as_i64().expect("number");
            app.observe(id, number, &step["rewards"]).await;
        }
    }
    app.stop().await;
}

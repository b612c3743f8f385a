//! `openapi.yaml` is the contract: it must be what the code generates, every documented route
//! must be served, and its example bodies must be accepted.

use serde_json::Value;

use crate::helpers::spawn_app;

#[test]
fn the_committed_openapi_yaml_is_what_the_router_generates() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("openapi.yaml");
    let generated = cocoa::http::openapi_yaml();
    if std::env::var_os("UPDATE_OPENAPI").is_some() {
        std::fs::write(&path, &generated).unwrap();
    }
    let committed = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        committed == generated,
        "openapi.yaml is out of date: run `UPDATE_OPENAPI=1 cargo test --test api openapi` and commit it"
    );
    assert!(generated.starts_with("openapi: 3.1"));
}

fn example(doc: &Value, schema: &str) -> Value {
    doc["components"]["schemas"][schema]["example"].clone()
}

#[tokio::test]
async fn every_documented_route_is_served_and_the_examples_are_valid() {
    let doc: Value = serde_json::from_str(&cocoa::http::openapi().to_json().unwrap()).unwrap();
    let app = spawn_app().await;
    // The examples, in the order a user would send them.
    let id = app.new_mission(&example(&doc, "CreateMissionBody")).await;
    app.add_trial(id, &example(&doc, "TrialRequest")).await;
    // The example is the whole body, `{"rewards": ...}`.
    let (status, done) = app
        .post(
            &format!("/v1/missions/{id}/trials/1/observations"),
            &example(&doc, "ObservationBody"),
        )
        .await;
    assert_eq!(status, 200, "{done}");
    app.change_team(id, &example(&doc, "TeamBody")).await;
    app.upload_demonstrations(id, &example(&doc, "DemonstrationBody"))
        .await;
    let list = app.demonstrations(id).await;
    let demo = list["demonstrations"][0]["id"].as_i64().unwrap();
    app.ask_raw(id).await;
    // Every documented (path, method) reaches a handler: nothing answers "no such route" or 405.
    let paths = doc["paths"].as_object().unwrap();
    assert!(paths.len() >= 10);
    let mut deletes = Vec::new();
    for (path, item) in paths {
        let concrete = path
            .replace("{id}", &id.to_string())
            .replace("{number}", "2")
            .replace("{demonstration}", &demo.to_string());
        for method in item.as_object().unwrap().keys() {
            let request = match method.as_str() {
                "get" => app.client.get(app.url(&concrete)),
                "post" => app
                    .client
                    .post(app.url(&concrete))
                    .json(&serde_json::json!({})),
                "put" => app
                    .client
                    .put(app.url(&concrete))
                    .json(&serde_json::json!({})),
                "delete" => {
                    deletes.push(concrete.clone());
                    continue;
                }
                other => panic!("undocumented method kind {other}"),
            };
            let response = request.send().await.unwrap();
            let status = response.status().as_u16();
            let body = response.text().await.unwrap();
            assert_ne!(status, 405, "{method} {path}");
            assert!(
                !(status == 404 && body.contains("no such route")),
                "{method} {path} is not served"
            );
        }
    }
    // The most specific first: the mission itself goes last.
    deletes.sort_by_key(|p| std::cmp::Reverse(p.len()));
    for path in deletes {
        if path == "/v1/tokens/{name}" {
            // Served (a token is made and revoked in tests/api/tokens.rs): no such token here.
            let (status, body) = app.get_json("/v1/tokens").await;
            assert_eq!(status, 200, "{body}");
            assert_eq!(app.delete("/v1/tokens/nobody").await, 404, "DELETE {path}");
            continue;
        }
        assert_eq!(app.delete(&path).await, 204, "DELETE {path}");
    }
    app.stop().await;
}

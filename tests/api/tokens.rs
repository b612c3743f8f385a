//! Tokens: every route against every kind of caller, the token routes themselves, and what a
//! token limited to missions sees.

use serde_json::{Value, json};

use crate::helpers::{TestApp, small_mission, snapshot, spawn_app};

fn demonstration() -> Value {
    json!({
        "traits": ["speed", "payload"],
        "species": [{"name": "old", "count": 2, "traits": [1.0, 1.0]}],
        "allocation": [[1], [1]],
        "rewards": [1.0, 2.0]
    })
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Caller {
    Nobody,
    Revoked,
    OtherMission,
    Read,
    Write,
    Admin,
}

const CALLERS: [Caller; 6] = [
    Caller::Nobody,
    Caller::Revoked,
    Caller::OtherMission,
    Caller::Read,
    Caller::Write,
    Caller::Admin,
];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Needs {
    Open,
    Read,
    Write,
    Admin,
}

struct Secrets {
    revoked: String,
    other: String,
    read: String,
    write: String,
    admin: String,
}

impl Secrets {
    fn of(&self, caller: Caller) -> Option<&str> {
        match caller {
            Caller::Nobody => None,
            Caller::Revoked => Some(&self.revoked),
            Caller::OtherMission => Some(&self.other),
            Caller::Read => Some(&self.read),
            Caller::Write => Some(&self.write),
            Caller::Admin => Some(&self.admin),
        }
    }
}

async fn send(
    app: &TestApp,
    method: &str,
    path: &str,
    body: Option<&Value>,
    secret: Option<&str>,
) -> (u16, String, Option<String>) {
    let url = app.url(path);
    let mut request = match method {
        "GET" => app.client.get(url),
        "POST" => app.client.post(url),
        "PUT" => app.client.put(url),
        "DELETE" => app.client.delete(url),
        other => panic!("method {other}"),
    };
    if let Some(body) = body {
        request = request.json(body);
    }
    if let Some(secret) = secret {
        request = request.bearer_auth(secret);
    }
    let response = request.send().await.expect("request");
    let status = response.status().as_u16();
    let challenge = response
        .headers()
        .get("www-authenticate")
        .map(|v| v.to_str().unwrap().to_string());
    (status, response.text().await.unwrap(), challenge)
}

async fn create_token(app: &TestApp, admin: Option<&str>, body: Value) -> String {
    let (status, text, _) = send(app, "POST", "/v1/tokens", Some(&body), admin).await;
    assert_eq!(status, 201, "{text}");
    let created: Value = serde_json::from_str(&text).unwrap();
    assert!(created["token"].get("secret").is_none());
    created["secret"].as_str().unwrap().to_string()
}

/// What a caller should get from a route that needs `needs` on a mission it may (`visible`)
/// or may not see: `None` means served (any status but 401/403 and a hidden 404). `creates`:
/// the route creates a mission (which a token limited to missions may not).
fn expected(caller: Caller, needs: Needs, visible: bool, creates: bool) -> Option<u16> {
    if needs == Needs::Open {
        return None;
    }
    if caller == Caller::OtherMission && creates {
        return Some(403);
    }
    match caller {
        Caller::Nobody | Caller::Revoked => Some(401),
        Caller::OtherMission if needs == Needs::Admin => Some(403),
        Caller::OtherMission if !visible => Some(404),
        Caller::OtherMission => None,
        Caller::Read if needs != Needs::Read => Some(403),
        Caller::Write if needs == Needs::Admin => Some(403),
        _ => None,
    }
}

#[tokio::test]
async fn every_route_answers_each_caller_as_its_token_allows_and_refusals_change_nothing() {
    let app = spawn_app().await;
    // While the database holds no token, the loopback daemon serves without one.
    let a = app.new_mission(&small_mission("granted")).await;
    // Two robots at most per task: whatever the strategy proposes, a first pending trial
    // leaves a robot for the second one below.
    let mut other = small_mission("other");
    other["constraints"] = json!({"tasks": {"a": {"max_robots": 2}, "b": {"max_robots": 2}}});
    let b = app.new_mission(&other).await;
    let admin = create_token(&app, None, json!({"name": "admin", "scope": "admin"})).await;
    let secrets = Secrets {
        read: create_token(
            &app,
            Some(&admin),
            json!({"name": "reader", "scope": "read"}),
        )
        .await,
        write: create_token(
            &app,
            Some(&admin),
            json!({"name": "writer", "scope": "write"}),
        )
        .await,
        other: create_token(
            &app,
            Some(&admin),
            json!({"name": "limited", "scope": "write", "missions": [a]}),
        )
        .await,
        revoked: create_token(
            &app,
            Some(&admin),
            json!({"name": "gone", "scope": "admin"}),
        )
        .await,
        admin,
    };
    let (status, _, _) = send(
        &app,
        "DELETE",
        "/v1/tokens/gone",
        None,
        Some(&secrets.admin),
    )
    .await;
    assert_eq!(status, 204);
    // Trials and a demonstration on mission b for the routes below to find.
    for body in [None, None] {
        let (status, text, _) = send(
            &app,
            "POST",
            &format!("/v1/missions/{b}/trials"),
            body,
            Some(&secrets.write),
        )
        .await;
        assert_eq!(status, 201, "{text}");
    }
    let (status, text, _) = send(
        &app,
        "POST",
        &format!("/v1/missions/{b}/demonstrations"),
        Some(&demonstration()),
        Some(&secrets.write),
    )
    .await;
    assert_eq!(status, 201, "{text}");

    let m = format!("/v1/missions/{b}");
    let routes: Vec<(&str, String, Option<Value>, Needs, bool)> = vec![
        ("GET", "/healthz".into(), None, Needs::Open, true),
        ("GET", "/".into(), None, Needs::Open, true),
        ("GET", "/openapi.yaml".into(), None, Needs::Open, true),
        ("GET", "/metrics".into(), None, Needs::Read, true),
        ("GET", "/v1/missions".into(), None, Needs::Read, true),
        (
            "POST",
            "/v1/missions".into(),
            Some(small_mission("made")),
            Needs::Write,
            true,
        ),
        ("GET", m.clone(), None, Needs::Read, false),
        ("GET", format!("{m}/trials"), None, Needs::Read, false),
        ("GET", format!("{m}/trials/1"), None, Needs::Read, false),
        ("GET", format!("{m}/model"), None, Needs::Read, false),
        (
            "GET",
            format!("{m}/demonstrations"),
            None,
            Needs::Read,
            false,
        ),
        ("POST", format!("{m}/trials"), None, Needs::Write, false),
        (
            "POST",
            format!("{m}/trials/1/observations"),
            Some(json!({"rewards": [1.0, 2.0]})),
            Needs::Write,
            false,
        ),
        (
            "POST",
            format!("{m}/trials/2/abandon"),
            None,
            Needs::Write,
            false,
        ),
        (
            "PUT",
            format!("{m}/team"),
            Some(json!({"species": [{"name": "drone", "count": 2, "traits": [1.0, 2.0]}]})),
            Needs::Write,
            false,
        ),
        (
            "POST",
            format!("{m}/demonstrations"),
            Some(demonstration()),
            Needs::Write,
            false,
        ),
        ("GET", "/v1/tokens".into(), None, Needs::Admin, true),
        (
            "POST",
            "/v1/tokens".into(),
            Some(json!({"name": "", "scope": "read"})),
            Needs::Admin,
            true,
        ),
        (
            "DELETE",
            "/v1/tokens/nobody".into(),
            None,
            Needs::Admin,
            true,
        ),
        (
            "DELETE",
            format!("{m}/demonstrations/1"),
            None,
            Needs::Write,
            false,
        ),
        (
            "DELETE",
            format!("{m}/demonstrations"),
            None,
            Needs::Write,
            false,
        ),
        ("DELETE", m.clone(), None, Needs::Write, false),
    ];
    let mut checked = 0;
    for (method, path, body, needs, visible) in &routes {
        for caller in CALLERS {
            let before = snapshot(&app.db, b).await;
            let (status, text, challenge) =
                send(&app, method, path, body.as_ref(), secrets.of(caller)).await;
            let what = format!("{caller:?} {method} {path} -> {status} {text}");
            let creates = *method == "POST" && path == "/v1/missions";
            match expected(caller, *needs, *visible, creates) {
                Some(refused) => {
                    assert_eq!(status, refused, "{what}");
                    let problem: Value = serde_json::from_str(&text).expect(&what);
                    assert!(
                        problem["type"].as_str().unwrap().starts_with("/problems/"),
                        "{what}"
                    );
                    if refused == 401 {
                        assert_eq!(
                            challenge.as_deref(),
                            Some("Bearer realm=\"cocoa\""),
                            "{what}"
                        );
                    }
                    assert_eq!(snapshot(&app.db, b).await, before, "refused: {what}");
                }
                None => {
                    assert!(![401, 403].contains(&status), "{what}");
                    assert!(status < 500, "{what}");
                }
            }
            checked += 1;
        }
    }
    assert_eq!(checked, routes.len() * CALLERS.len());
    app.stop().await;
}

#[tokio::test]
async fn a_token_limited_to_missions_sees_only_those_and_cannot_create_any() {
    let app = spawn_app().await;
    let a = app.new_mission(&small_mission("mine")).await;
    let b = app.new_mission(&small_mission("not mine")).await;
    let admin = create_token(&app, None, json!({"name": "admin", "scope": "admin"})).await;
    let limited = create_token(
        &app,
        Some(&admin),
        json!({"name": "robots", "scope": "write", "missions": [a]}),
    )
    .await;
    let (status, text, _) = send(&app, "GET", "/v1/missions", None, Some(&limited)).await;
    assert_eq!(status, 200);
    let list: Value = serde_json::from_str(&text).unwrap();
    let ids: Vec<i64> = list["missions"]
        .as_array()
        .unwrap()
        .iter()
        .map(|m| m["id"].as_i64().unwrap())
        .collect();
    assert_eq!(ids, vec![a], "only the granted mission is listed");
    let (status, _, _) = send(
        &app,
        "POST",
        &format!("/v1/missions/{a}/trials"),
        None,
        Some(&limited),
    )
    .await;
    assert_eq!(status, 201, "it works on its own mission");
    let (status, text, _) = send(
        &app,
        "GET",
        &format!("/v1/missions/{b}"),
        None,
        Some(&limited),
    )
    .await;
    assert_eq!(status, 404, "another mission does not exist for it: {text}");
    let (status, _, _) = send(
        &app,
        "POST",
        "/v1/missions",
        Some(&small_mission("new")),
        Some(&limited),
    )
    .await;
    assert_eq!(status, 403);
    // The admin sees both, and the grant in the token list.
    let (_, text, _) = send(&app, "GET", "/v1/tokens", None, Some(&admin)).await;
    let tokens: Value = serde_json::from_str(&text).unwrap();
    let robots = tokens["tokens"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| t["name"] == "robots")
        .unwrap()
        .clone();
    assert_eq!(robots["missions"], json!([a]));
    assert!(robots["last_used_at"].is_string(), "{robots}");
    assert!(!text.contains(&limited), "secrets are never listed");
    // Bad token requests are refused by name.
    for (body, field) in [
        (json!({"name": "x", "scope": "root"}), "scope"),
        (
            json!({"name": "x", "scope": "read", "missions": [999]}),
            "missions",
        ),
        (
            json!({"name": "x", "scope": "read", "missions": []}),
            "missions",
        ),
        (json!({"name": "\u{0}", "scope": "read"}), "name"),
        (
            json!({"name": "x", "scope": "admin", "missions": [a]}),
            "missions",
        ),
    ] {
        let (status, text, _) = send(&app, "POST", "/v1/tokens", Some(&body), Some(&admin)).await;
        assert_eq!(status, 400, "{text}");
        let problem: Value = serde_json::from_str(&text).unwrap();
        assert_eq!(problem["field"], field, "{text}");
    }
    let (status, _, _) = send(
        &app,
        "POST",
        "/v1/tokens",
        Some(&json!({"name": "robots", "scope": "read"})),
        Some(&admin),
    )
    .await;
    assert_eq!(status, 409, "names are unique");
    // A malformed header is a 401 too.
    let response = app
        .client
        .get(app.url("/v1/missions"))
        .header("authorization", format!("Basic {limited}"))
        .send()
        .await
        .unwrap();
    assert_eq!(response.status(), 401);
}

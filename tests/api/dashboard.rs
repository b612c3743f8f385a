//! The dashboard's static assets, served by the real daemon: status, content types, and that
//! the page references its script and stylesheet and carries the ids the browser test uses.

use crate::helpers::spawn_app;

struct Served {
    status: u16,
    content_type: String,
    body: String,
}

async fn fetch(client: &reqwest::Client, url: String) -> Served {
    let response = client.get(url).send().await.expect("request");
    let status = response.status().as_u16();
    let content_type = response
        .headers()
        .get(reqwest::header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .unwrap_or_default()
        .to_string();
    let body = response.text().await.expect("body");
    Served {
        status,
        content_type,
        body,
    }
}

#[tokio::test]
async fn the_dashboard_is_served_with_its_assets() {
    let app = spawn_app().await;
    let client = &app.client;
    let url = |path: &str| app.url(path);

    let index = fetch(client, url("/")).await;
    assert_eq!(index.status, 200, "{}", index.body);
    assert!(
        index.content_type.starts_with("text/html"),
        "{}",
        index.content_type
    );
    assert!(index.body.contains("/dashboard/app.js"), "{}", index.body);
    assert!(
        index.body.contains("/dashboard/style.css"),
        "{}",
        index.body
    );
    for id in [
        "missions-table",
        "trial-count",
        "best-total",
        "curve",
        "coalition-table",
    ] {
        assert!(index.body.contains(&format!("id=\"{id}\"")), "no #{id}");
    }

    let script = fetch(client, url("/dashboard/app.js")).await;
    assert_eq!(script.status, 200);
    assert!(
        script.content_type.starts_with("text/javascript"),
        "{}",
        script.content_type
    );
    assert!(script.body.contains("/v1/missions"));

    let style = fetch(client, url("/dashboard/style.css")).await;
    assert_eq!(style.status, 200);
    assert!(
        style.content_type.starts_with("text/css"),
        "{}",
        style.content_type
    );
    assert!(!style.body.is_empty());

    // The page fetches nothing from elsewhere: no absolute URL in any asset.
    for body in [&index.body, &script.body, &style.body] {
        for scheme in ["http://", "https://", "//cdn"] {
            let outside = body
                .match_indices(scheme)
                .any(|(i, _)| !body[i..].starts_with("http://www.w3.org/2000/svg"));
            assert!(!outside, "an asset names an outside URL ({scheme})");
        }
    }

    // The API is unchanged by the dashboard's routes.
    let missions = fetch(client, url("/v1/missions")).await;
    assert_eq!(missions.status, 200);
    assert!(missions.content_type.starts_with("application/json"));
    let unknown = fetch(client, url("/dashboard/nope.js")).await;
    assert_eq!(unknown.status, 404);

    app.stop().await;
}

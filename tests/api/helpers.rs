//! `spawn_app()`: a fresh database (a SQLite file in a temporary directory, or with
//! `COCOA_TEST_ENGINE=postgres` a fresh PostgreSQL database, see [`crate::testdb`]), the real
//! application on port 0, and a client; `TestApp` has one method per endpoint (asserting its
//! success status) and a raw variant for refusals; and the mission bodies the tests share.

use std::net::SocketAddr;
use std::time::Duration;

use cocoa::startup::{Application, Settings};
use cocoa::store::Db;
use serde_json::Value;
use tokio::sync::oneshot;

use crate::testdb::TestDb;

pub struct TestApp {
    pub addr: SocketAddr,
    pub db: Db,
    pub client: reqwest::Client,
    shutdown: Option<oneshot::Sender<()>>,
    handle: Option<tokio::task::JoinHandle<anyhow::Result<()>>>,
    /// The database the app made for itself (none for [`spawn_on`]).
    _db: Option<TestDb>,
}

/// The application with the default settings on a fresh database of the suite's engine.
pub async fn spawn_app() -> TestApp {
    spawn_with(|_| {}).await
}

/// The application on a fresh database of the suite's engine, with settings changed by `tune`.
pub async fn spawn_with(tune: impl FnOnce(&mut Settings)) -> TestApp {
    let db = TestDb::new().await;
    let mut app = spawn_on_tuned(db.db.clone(), tune).await;
    app._db = Some(db);
    app
}

/// The application on the database `db` (which the caller keeps, across restarts).
pub async fn spawn_on(db: impl Into<Db>) -> TestApp {
    spawn_on_tuned(db.into(), |_| {}).await
}

/// The application on the database `db`, with settings changed by `tune`.
pub async fn spawn_on_tuned(db: Db, tune: impl FnOnce(&mut Settings)) -> TestApp {
    let mut settings = Settings::new("127.0.0.1:0".parse().unwrap(), db.clone());
    tune(&mut settings);
    let app = Application::build(&settings)
        .await
        .expect("application builds");
    let addr = app.local_addr().unwrap();
    let (tx, rx) = oneshot::channel::<()>();
    let handle = tokio::spawn(app.run_until(async move {
        let _ = rx.await;
    }));
    TestApp {
        addr,
        db,
        client: reqwest::Client::new(),
        shutdown: Some(tx),
        handle: Some(handle),
        _db: None,
    }
}

impl TestApp {
    pub fn url(&self, path: &str) -> String {
        format!("http://{}{}", self.addr, path)
    }

    /// Kills the server without a graceful shutdown (as `kill -9` would).
    pub fn kill(mut self) {
        if let Some(handle) = self.handle.take() {
            handle.abort();
        }
        self.shutdown.take();
    }

    /// Stops the server gracefully and waits for it.
    pub async fn stop(mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        if let Some(handle) = self.handle.take() {
            handle.await.unwrap().unwrap();
        }
    }

    /// Stops the server gracefully; fails if it takes longer than `limit`.
    pub async fn stop_within(mut self, limit: Duration) {
        let _ = self.shutdown.take().unwrap().send(());
        tokio::time::timeout(limit, self.handle.take().unwrap())
            .await
            .expect("the daemon stops within its grace")
            .unwrap()
            .unwrap();
    }

    /// POST a JSON body; returns status and the parsed body (Null if empty).
    pub async fn post(&self, path: &str, body: &Value) -> (u16, Value) {
        send(self.client.post(self.url(path)).json(body)).await
    }

    /// POST with no body.
    pub async fn post_empty(&self, path: &str) -> (u16, Value) {
        send(self.client.post(self.url(path))).await
    }

    pub async fn put(&self, path: &str, body: &Value) -> (u16, Value) {
        send(self.client.put(self.url(path)).json(body)).await
    }

    pub async fn delete(&self, path: &str) -> u16 {
        send(self.client.delete(self.url(path))).await.0
    }

    pub async fn get_json(&self, path: &str) -> (u16, Value) {
        send(self.client.get(self.url(path))).await
    }

    /// GET `path`; returns status and body text.
    pub async fn get(&self, path: &str) -> (u16, String) {
        let response = self
            .client
            .get(self.url(path))
            .send()
            .await
            .expect("request");
        let status = response.status().as_u16();
        (status, response.text().await.expect("body"))
    }
}

/// One helper per endpoint: each asserts the endpoint's success status (failing with the
/// request, the status and the body) and returns the decoded body; a `_raw` variant returns
/// the status and body as they came, for tests of refusals.
impl TestApp {
    /// `POST /v1/missions`: 201 and the mission.
    pub async fn create_mission(&self, body: &Value) -> Value {
        expect(
            "POST /v1/missions",
            201,
            self.create_mission_raw(body).await,
        )
    }

    pub async fn create_mission_raw(&self, body: &Value) -> (u16, Value) {
        self.post("/v1/missions", body).await
    }

    /// The id of a mission created from `body`.
    pub async fn new_mission(&self, body: &Value) -> i64 {
        let mission = self.create_mission(body).await;
        mission["id"].as_i64().expect("a mission id")
    }

    /// `GET /v1/missions{query}`: 200 and the page.
    pub async fn missions(&self, query: &str) -> Value {
        let path = format!("/v1/missions{query}");
        expect_get(&path, self.get_json(&path).await)
    }

    /// `GET /v1/missions/{id}`: 200 and the mission.
    pub async fn mission(&self, id: i64) -> Value {
        let path = format!("/v1/missions/{id}");
        expect_get(&path, self.get_json(&path).await)
    }

    pub async fn mission_raw(&self, id: i64) -> (u16, Value) {
        self.get_json(&format!("/v1/missions/{id}")).await
    }

    /// `DELETE /v1/missions/{id}`: 204.
    pub async fn delete_mission(&self, id: i64) {
        self.expect_deleted(&format!("/v1/missions/{id}")).await;
    }

    /// `POST /v1/missions/{id}/trials` without a body, a new trial: 201 and the trial.
    pub async fn ask(&self, id: i64) -> Value {
        expect(
            &format!("POST /v1/missions/{id}/trials"),
            201,
            self.ask_raw(id).await,
        )
    }

    /// The same ask while the mission is at its pending limit: 200 and a pending trial.
    pub async fn ask_again(&self, id: i64) -> Value {
        expect(
            &format!("POST /v1/missions/{id}/trials"),
            200,
            self.ask_raw(id).await,
        )
    }

    pub async fn ask_raw(&self, id: i64) -> (u16, Value) {
        self.post_empty(&format!("/v1/missions/{id}/trials")).await
    }

    /// `POST /v1/missions/{id}/trials` with a body (an external trial): 201 and the trial.
    pub async fn add_trial(&self, id: i64, body: &Value) -> Value {
        expect(
            &format!("POST /v1/missions/{id}/trials"),
            201,
            self.add_trial_raw(id, body).await,
        )
    }

    pub async fn add_trial_raw(&self, id: i64, body: &Value) -> (u16, Value) {
        self.post(&format!("/v1/missions/{id}/trials"), body).await
    }

    /// `GET /v1/missions/{id}/trials{query}`: 200 and the page.
    pub async fn trials(&self, id: i64, query: &str) -> Value {
        let path = format!("/v1/missions/{id}/trials{query}");
        expect_get(&path, self.get_json(&path).await)
    }

    pub async fn trials_raw(&self, id: i64, query: &str) -> (u16, Value) {
        self.get_json(&format!("/v1/missions/{id}/trials{query}"))
            .await
    }

    /// `POST /v1/missions/{id}/trials/{number}/observations`: 200 and the trial.
    pub async fn observe(&self, id: i64, number: i64, rewards: &Value) -> Value {
        let what = format!("POST /v1/missions/{id}/trials/{number}/observations");
        expect(&what, 200, self.observe_raw(id, number, rewards).await)
    }

    pub async fn observe_raw(&self, id: i64, number: i64, rewards: &Value) -> (u16, Value) {
        self.post(
            &format!("/v1/missions/{id}/trials/{number}/observations"),
            &serde_json::json!({"rewards": rewards}),
        )
        .await
    }

    /// `POST /v1/missions/{id}/trials/{number}/abandon`: 200 and the trial.
    pub async fn abandon(&self, id: i64, number: i64) -> Value {
        let path = format!("/v1/missions/{id}/trials/{number}/abandon");
        expect(&format!("POST {path}"), 200, self.post_empty(&path).await)
    }

    /// `PUT /v1/missions/{id}/team`: 200 and the mission.
    pub async fn change_team(&self, id: i64, body: &Value) -> Value {
        let what = format!("PUT /v1/missions/{id}/team");
        expect(&what, 200, self.change_team_raw(id, body).await)
    }

    pub async fn change_team_raw(&self, id: i64, body: &Value) -> (u16, Value) {
        self.put(&format!("/v1/missions/{id}/team"), body).await
    }

    /// `GET /v1/missions/{id}/model{query}`: 200 and the model.
    pub async fn model(&self, id: i64, query: &str) -> Value {
        let path = format!("/v1/missions/{id}/model{query}");
        expect_get(&path, self.get_json(&path).await)
    }

    pub async fn model_raw(&self, id: i64, query: &str) -> (u16, Value) {
        self.get_json(&format!("/v1/missions/{id}/model{query}"))
            .await
    }

    /// `POST /v1/missions/{id}/demonstrations` with JSON: 201 and the upload's counts.
    pub async fn upload_demonstrations(&self, id: i64, body: &Value) -> Value {
        let what = format!("POST /v1/missions/{id}/demonstrations");
        expect(&what, 201, self.upload_demonstrations_raw(id, body).await)
    }

    pub async fn upload_demonstrations_raw(&self, id: i64, body: &Value) -> (u16, Value) {
        self.post(&format!("/v1/missions/{id}/demonstrations"), body)
            .await
    }

    /// The same upload as a CSV file: 201 and the upload's counts.
    pub async fn upload_csv(&self, id: i64, csv: &str) -> Value {
        let what = format!("POST /v1/missions/{id}/demonstrations");
        expect(&what, 201, self.upload_raw(id, "text/csv", csv).await)
    }

    /// An upload of `body` as `content_type`.
    pub async fn upload_raw(&self, id: i64, content_type: &str, body: &str) -> (u16, Value) {
        let url = self.url(&format!("/v1/missions/{id}/demonstrations"));
        let request = self.client.post(url).header("content-type", content_type);
        send(request.body(body.to_string())).await
    }

    /// `GET /v1/missions/{id}/demonstrations`: 200 and the list.
    pub async fn demonstrations(&self, id: i64) -> Value {
        let path = format!("/v1/missions/{id}/demonstrations");
        expect_get(&path, self.get_json(&path).await)
    }

    /// `DELETE /v1/missions/{id}/demonstrations/{demonstration}`: 204.
    pub async fn delete_demonstration(&self, id: i64, demonstration: i64) {
        self.expect_deleted(&format!("/v1/missions/{id}/demonstrations/{demonstration}"))
            .await;
    }

    /// `DELETE /v1/missions/{id}/demonstrations`: 204.
    pub async fn delete_demonstrations(&self, id: i64) {
        self.expect_deleted(&format!("/v1/missions/{id}/demonstrations"))
            .await;
    }

    /// `GET /healthz`: 200 and the health report.
    pub async fn health(&self) -> Value {
        expect_get("/healthz", self.get_json("/healthz").await)
    }

    async fn expect_deleted(&self, path: &str) {
        let status = self.delete(path).await;
        assert_eq!(status, 204, "DELETE {path}: {status}");
    }
}

/// The body of an answer that has the status `want`; fails naming the request otherwise.
fn expect(what: &str, want: u16, (status, body): (u16, Value)) -> Value {
    assert_eq!(status, want, "{what} answered {status}: {body}");
    body
}

fn expect_get(path: &str, answer: (u16, Value)) -> Value {
    expect(&format!("GET {path}"), 200, answer)
}

/// Sends a request; returns status and the parsed body (Null if empty, a string if not JSON).
async fn send(request: reqwest::RequestBuilder) -> (u16, Value) {
    let response = request.send().await.expect("request");
    let status = response.status().as_u16();
    let text = response.text().await.expect("body");
    let value = if text.is_empty() {
        serde_json::Value::Null
    } else {
        serde_json::from_str(&text).unwrap_or(serde_json::Value::String(text))
    };
    (status, value)
}

/// The paper's team 1 as a mission body, with its ground truth for rewards.
pub fn paper_problem() -> cocoa::sim::Problem {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("data/paper-problems.json");
    cocoa::sim::load_problems(&path, Some(&["paper-team-1".to_string()]))
        .unwrap()
        .remove(0)
}

pub fn mission_body(problem: &cocoa::sim::Problem, strategy: &str, seed: u64) -> serde_json::Value {
    serde_json::json!({
        "name": format!("{} with {strategy}", problem.name),
        "tasks": problem.tasks.iter().map(|t| t.to_string()).collect::<Vec<_>>(),
        "traits": problem.team.traits().iter().map(|t| t.to_string()).collect::<Vec<_>>(),
        "species": problem.team.species().iter().map(|s| serde_json::json!({"name": s.name.to_string(), "count": s.count, "traits": s.traits})).collect::<Vec<_>>(),
        "strategy": strategy,
        "horizon": 100,
        "seed": seed,
    })
}

/// The value of the sample `name` (no labels) in a `/metrics` text.
pub fn metric(text: &str, name: &str) -> Option<f64> {
    text.lines()
        .find_map(|l| l.strip_prefix(name)?.strip_prefix(' '))
        .and_then(|v| v.trim().parse().ok())
}

/// The expected rewards of a trial's allocation under the problem's ground truth.
pub fn rewards_of(problem: &cocoa::sim::Problem, trial: &serde_json::Value) -> Vec<f64> {
    let rows: Vec<Vec<u32>> = serde_json::from_value(trial["allocation"].clone()).unwrap();
    let allocation =
        cocoa::domain::Allocation::new(rows, &problem.team, problem.n_tasks()).unwrap();
    problem.expected_rewards(&allocation)
}

/// Every row the mission owns, as text.
pub async fn snapshot(db: &Db, id: i64) -> Vec<String> {
    crate::testdb::mission_rows(db, id).await
}

/// A small mission body: two tasks, two traits, two species, two trials pending at most.
pub fn small_mission(name: &str) -> serde_json::Value {
    serde_json::json!({
        "name": name,
        "tasks": ["a", "b"],
        "traits": ["speed", "payload"],
        "species": [
            {"name": "drone", "count": 3, "traits": [1.0, 2.0]},
            {"name": "rover", "count": 2, "traits": [2.0, 0.5]}
        ],
        "seed": 3,
        "max_pending": 2
    })
}

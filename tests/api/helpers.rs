//! `spawn_app()`: a fresh SQLite file, the real application on port 0, and a client.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use cocoa::startup::{Application, Settings};
use tempfile::TempDir;
use tokio::sync::oneshot;

pub struct TestApp {
    pub addr: SocketAddr,
    pub db: PathBuf,
    pub client: reqwest::Client,
    shutdown: Option<oneshot::Sender<()>>,
    handle: Option<tokio::task::JoinHandle<anyhow::Result<()>>>,
    /// The directory of a database file the app made for itself (none for [`spawn_on`]).
    _dir: Option<TempDir>,
}

/// The application with the default settings on a fresh database file.
pub async fn spawn_app() -> TestApp {
    spawn_with(|_| {}).await
}

/// The application on a fresh database file, with settings changed by `tune`.
pub async fn spawn_with(tune: impl FnOnce(&mut Settings)) -> TestApp {
    let dir = tempfile::tempdir().expect("temp dir");
    let mut app = spawn_tuned(dir.path().join("cocoa.db"), tune).await;
    app._dir = Some(dir);
    app
}

/// The application on the database file `db` (which the caller keeps, across restarts).
pub async fn spawn_on(db: &Path) -> TestApp {
    spawn_tuned(db.to_path_buf(), |_| {}).await
}

async fn spawn_tuned(db: PathBuf, tune: impl FnOnce(&mut Settings)) -> TestApp {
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
        _dir: None,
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
    pub async fn post(&self, path: &str, body: &serde_json::Value) -> (u16, serde_json::Value) {
        let response = self
            .client
            .post(self.url(path))
            .json(body)
            .send()
            .await
            .expect("request");
        read(response).await
    }

    /// POST with no body.
    pub async fn post_empty(&self, path: &str) -> (u16, serde_json::Value) {
        let response = self
            .client
            .post(self.url(path))
            .send()
            .await
            .expect("request");
        read(response).await
    }

    pub async fn put(&self, path: &str, body: &serde_json::Value) -> (u16, serde_json::Value) {
        let response = self
            .client
            .put(self.url(path))
            .json(body)
            .send()
            .await
            .expect("request");
        read(response).await
    }

    pub async fn delete(&self, path: &str) -> u16 {
        self.client
            .delete(self.url(path))
            .send()
            .await
            .expect("request")
            .status()
            .as_u16()
    }

    pub async fn get_json(&self, path: &str) -> (u16, serde_json::Value) {
        let response = self
            .client
            .get(self.url(path))
            .send()
            .await
            .expect("request");
        read(response).await
    }

    /// Creates a mission from a body and returns its id.
    pub async fn create_mission(&self, body: &serde_json::Value) -> i64 {
        let (status, mission) = self.post("/v1/missions", body).await;
        assert_eq!(status, 201, "{mission}");
        mission["id"].as_i64().unwrap()
    }

    /// Asks for the next trial; returns (status, trial).
    pub async fn ask(&self, id: i64) -> (u16, serde_json::Value) {
        self.post_empty(&format!("/v1/missions/{id}/trials")).await
    }

    pub async fn observe(
        &self,
        id: i64,
        number: i64,
        rewards: &serde_json::Value,
    ) -> (u16, serde_json::Value) {
        self.post(
            &format!("/v1/missions/{id}/trials/{number}/observations"),
            &serde_json::json!({"rewards": rewards}),
        )
        .await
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

async fn read(response: reqwest::Response) -> (u16, serde_json::Value) {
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

/// The expected rewards of a trial's allocation under the problem's ground truth.
pub fn rewards_of(problem: &cocoa::sim::Problem, trial: &serde_json::Value) -> Vec<f64> {
    let rows: Vec<Vec<u32>> = serde_json::from_value(trial["allocation"].clone()).unwrap();
    let allocation =
        cocoa::domain::Allocation::new(rows, &problem.team, problem.n_tasks()).unwrap();
    problem.expected_rewards(&allocation)
}

/// Every row the mission owns, as text.
pub async fn snapshot(pool: &sqlx::SqlitePool, id: i64) -> Vec<String> {
    let queries = [
        "SELECT json_array(name, strategy, horizon, max_pending, seed, spec, state, revision, team_version, trials_completed, best_total, updated_at) FROM missions WHERE id = $1",
        "SELECT json_array(version, team, first_trial, created_at) FROM teams WHERE mission_id = $1 ORDER BY version",
        "SELECT json_array(number, status, source, team_version, allocation, aggregate, prediction, target, reason, rewards, total, revision, created_at, completed_at) FROM trials WHERE mission_id = $1 ORDER BY number",
        "SELECT json_array(trial_number, task, task_name, reward) FROM observations WHERE mission_id = $1 ORDER BY trial_number, task",
        "SELECT json_array(id, body, created_at) FROM demonstrations WHERE mission_id = $1 ORDER BY id",
    ];
    let mut out = Vec::new();
    for q in queries {
        let rows: Vec<(String,)> = sqlx::query_as(q)
            .bind(id)
            .fetch_all(pool)
            .await
            .expect("snapshot query");
        out.extend(rows.into_iter().map(|r| r.0));
    }
    out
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

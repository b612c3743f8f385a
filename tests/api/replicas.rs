//! Several daemons on one PostgreSQL database, any of them serving any mission: asks at once
//! through both give one pending trial, observations and abandons race as on one daemon, a
//! mission driven through alternating daemons makes the suggestions one daemon on SQLite makes,
//! a daemon killed with SIGKILL in the middle of writes leaves nothing half-written, and a
//! database that goes away answers 503 with Retry-After until it is back.
//!
//! They need a PostgreSQL server (`COCOA_TEST_POSTGRES`, see `testdb`); without one each test
//! says it is skipped and returns.

use std::io::Write;
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::sync::Arc;
use std::time::{Duration, Instant};

use cocoa::store::Db;
use serde_json::{Value, json};
use sqlx::Connection;

use crate::helpers::{TestApp, mission_body, paper_problem, rewards_of, spawn_on, spawn_on_tuned};
use crate::testdb::{TestDb, postgres_server};

/// A fresh PostgreSQL database, or `None` (and a line saying the test is skipped).
async fn postgres(test: &str) -> Option<TestDb> {
    if postgres_server().is_none() {
        // Straight to the process's stderr, past the test harness's capture: a skip is said.
        let line = format!(
            "replicas::{test}: skipped, no PostgreSQL server (set COCOA_TEST_POSTGRES=postgres://USER@HOST:PORT/DB; `.ci/postgres run cargo test` makes one)\n"
        );
        let _ = std::io::stderr().write_all(line.as_bytes());
        return None;
    }
    TestDb::postgres().await
}

/// A mission of two tasks, at most one trial pending (the default).
fn one_pending(name: &str) -> Value {
    let mut body = crate::helpers::small_mission(name);
    body["seed"] = json!(11);
    body.as_object_mut()
        .expect("an object")
        .remove("max_pending");
    body
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn twenty_asks_at_once_through_two_daemons_make_one_pending_trial() {
    let Some(db) = postgres("twenty_asks").await else {
        return;
    };
    let a = spawn_on(db.db.clone()).await;
    let b = spawn_on(db.db.clone()).await;
    let id = a.new_mission(&one_pending("contended")).await;
    let apps = [&a, &b];
    let asks: Vec<_> = (0..20)
        .map(|i| {
            let (client, url) = (
                apps[i % 2].client.clone(),
                apps[i % 2].url(&format!("/v1/missions/{id}/trials")),
            );
            tokio::spawn(async move { post(&client, url, None).await })
        })
        .collect();
    let mut answers = Vec::new();
    for ask in asks {
        answers.push(ask.await.unwrap().expect("the daemon answers"));
    }
    let created: Vec<&Value> = answers
        .iter()
        .filter(|(s, _)| *s == 201)
        .map(|(_, t)| t)
        .collect();
    assert_eq!(
        created.len(),
        1,
        "exactly one ask makes a trial: {answers:?}"
    );
    for (status, trial) in &answers {
        assert!(*status == 200 || *status == 201, "{status} {trial}");
        assert_eq!(
            trial["number"], 1,
            "every ask answers the one pending trial"
        );
        assert_eq!(trial["allocation"], created[0]["allocation"]);
    }
    for app in apps {
        let page = app.trials(id, "").await;
        assert_eq!(page["trials"].as_array().unwrap().len(), 1, "{page}");
        assert_eq!(page["trials"][0]["status"], "pending");
    }

    // The same observation through both at once: completed once, the other a no-op.
    let rewards = json!([0.5, 0.25]);
    let (x, y) = tokio::join!(
        a.observe_raw(id, 1, &rewards),
        b.observe_raw(id, 1, &rewards)
    );
    assert_eq!((x.0, y.0), (200, 200), "{x:?} {y:?}");
    for app in apps {
        let mission = app.mission(id).await;
        assert_eq!(mission["trials_completed"], 1, "{mission}");
    }
    // Other rewards for it, through either, are a conflict.
    let (status, body) = b.observe_raw(id, 1, &json!([0.1, 0.1])).await;
    assert_eq!(status, 409, "{body}");

    // An abandon racing an observation: exactly one of them wins, as on one daemon.
    for _ in 0..5 {
        let trial = a.ask(id).await;
        let n = trial["number"].as_i64().unwrap();
        let abandon_path = format!("/v1/missions/{id}/trials/{n}/abandon");
        let (observed, abandoned) =
            tokio::join!(a.observe_raw(id, n, &rewards), b.post_empty(&abandon_path));
        let outcome = b.get_json(&format!("/v1/missions/{id}/trials/{n}")).await.1;
        match (observed.0, abandoned.0) {
            (200, 409) => assert_eq!(outcome["status"], "completed", "{outcome}"),
            (409, 200) => assert_eq!(outcome["status"], "abandoned", "{outcome}"),
            other => {
                panic!("observe and abandon both answered {other:?}: {observed:?} {abandoned:?}")
            }
        }
    }
    let (ma, mb) = (a.mission(id).await, b.mission(id).await);
    assert_eq!(ma, mb, "both daemons read the same mission");
    a.stop().await;
    b.stop().await;
}

/// A trial as compared across runs: everything but its timestamps.
fn comparable(trial: &Value) -> Value {
    let mut trial = trial.clone();
    if let Some(object) = trial.as_object_mut() {
        object.retain(|k, _| !k.ends_with("_at"));
    }
    trial
}

/// `n` ask/observe cycles with the paper's ground truth, asking through `apps[k % len]` and
/// observing through the next one; returns the trials as suggested.
async fn drive(apps: &[&TestApp], id: i64, problem: &cocoa::sim::Problem, n: usize) -> Vec<Value> {
    let mut out = Vec::new();
    for k in 0..n {
        let asker = apps[k % apps.len()];
        let observer = apps[(k + 1) % apps.len()];
        let trial = asker.ask(id).await;
        let number = trial["number"].as_i64().unwrap();
        let done = observer
            .observe(id, number, &json!(rewards_of(problem, &trial)))
            .await;
        assert_eq!(done["status"], "completed", "{done}");
        out.push(comparable(&trial));
    }
    out
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_mission_through_alternating_daemons_on_postgres_suggests_what_one_daemon_on_sqlite_does()
{
    let Some(db) = postgres("same_suggestions").await else {
        return;
    };
    let problem = paper_problem();
    for strategy in ["allocation-ucb", "cmtab"] {
        let body = mission_body(&problem, strategy, 42);
        let sqlite = TestDb::sqlite();
        let one = spawn_on(sqlite.db.clone()).await;
        let id = one.new_mission(&body).await;
        let expected = drive(&[&one], id, &problem, 16).await;
        let model_sqlite = one.model(id, "?points=[[1,1,1]]").await;
        one.stop().await;

        let a = spawn_on(db.db.clone()).await;
        let b = spawn_on(db.db.clone()).await;
        let id = a.new_mission(&body).await;
        // Each daemon's engine is behind after every write of the other: it must notice.
        let got = drive(&[&a, &b], id, &problem, 16).await;
        assert_eq!(
            got, expected,
            "{strategy}: the same suggestions on PostgreSQL through two daemons as on SQLite"
        );
        for app in [&a, &b] {
            let model = app.model(id, "?points=[[1,1,1]]").await;
            assert_eq!(
                model, model_sqlite,
                "{strategy}: the same maps read from either daemon"
            );
        }
        a.stop().await;
        b.stop().await;
    }
}

/// A real `cocoa serve` process on one port, restartable.
struct Replica {
    port: u16,
    url: String,
    child: Option<Child>,
    log: std::path::PathBuf,
}

impl Replica {
    fn start(db: &str, dir: &std::path::Path, name: &str) -> Replica {
        let port = std::net::TcpListener::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap()
            .port();
        let mut replica = Replica {
            port,
            url: db.to_string(),
            child: None,
            log: dir.join(format!("{name}.log")),
        };
        replica.spawn();
        replica
    }

    fn spawn(&mut self) {
        let log = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&self.log)
            .unwrap();
        let child = Command::new(env!("CARGO_BIN_EXE_cocoa"))
            .args(["serve", "--addr", &format!("127.0.0.1:{}", self.port)])
            .args(["--db", &self.url, "--db-acquire-timeout", "2"])
            .env("COCOA_LOG", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::from(log))
            .spawn()
            .expect("cocoa serve starts");
        self.child = Some(child);
    }

    fn base(&self) -> String {
        format!("http://127.0.0.1:{}", self.port)
    }

    /// SIGKILL: no shutdown, no commit of what is in flight.
    fn kill9(&mut self) {
        if let Some(mut child) = self.child.take() {
            child.kill().unwrap();
            child.wait().unwrap();
        }
    }

    async fn wait_ready(&self, client: &reqwest::Client) {
        let deadline = Instant::now() + Duration::from_secs(30);
        while Instant::now() < deadline {
            if let Ok(r) = client.get(format!("{}/healthz", self.base())).send().await
                && r.status() == 200
            {
                return;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
        panic!(
            "replica on port {} not ready: {}",
            self.port,
            std::fs::read_to_string(&self.log).unwrap_or_default()
        );
    }
}

impl Drop for Replica {
    fn drop(&mut self) {
        self.kill9();
    }
}

/// POST; `None` when the daemon did not answer (killed, or not up yet).
async fn post(client: &reqwest::Client, url: String, body: Option<&Value>) -> Option<(u16, Value)> {
    let request = client.post(url);
    let request = match body {
        Some(b) => request.json(b),
        None => request,
    };
    let response = request.send().await.ok()?;
    let status = response.status().as_u16();
    let text = response.text().await.ok()?;
    Some((
        status,
        serde_json::from_str(&text).unwrap_or(Value::String(text)),
    ))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_daemon_killed_three_times_mid_writes_loses_no_acknowledged_observation() {
    let Some(db) = postgres("kill_nine").await else {
        return;
    };
    let Db::Postgres(url) = db.db.clone() else {
        unreachable!()
    };
    let dir = tempfile::tempdir().unwrap();
    let client = reqwest::Client::builder()
        .timeout(Duration::from_secs(20))
        .build()
        .unwrap();
    let steady = Replica::start(&url, dir.path(), "steady");
    let victim = Arc::new(tokio::sync::Mutex::new(Replica::start(
        &url,
        dir.path(),
        "victim",
    )));
    steady.wait_ready(&client).await;
    victim.lock().await.wait_ready(&client).await;
    let bases = [steady.base(), victim.lock().await.base()];

    let mut missions = Vec::new();
    for m in 0..10 {
        let (status, body) = post(
            &client,
            format!("{}/v1/missions", bases[0]),
            Some(&one_pending(&format!("m{m}"))),
        )
        .await
        .unwrap();
        assert_eq!(status, 201, "{body}");
        missions.push(body["id"].as_i64().unwrap());
    }

    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let acknowledged = Arc::new(std::sync::Mutex::new(Vec::<(i64, i64, Vec<f64>)>::new()));
    let mut loops = Vec::new();
    for (m, &id) in missions.iter().enumerate() {
        let (client, bases, stop, acknowledged) = (
            client.clone(),
            bases.clone(),
            stop.clone(),
            acknowledged.clone(),
        );
        loops.push(tokio::spawn(async move {
            let mut k = m;
            let mut cycles = 0;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                // Ask through one daemon; if it does not answer, through the other.
                let trial = loop {
                    let base = &bases[k % 2];
                    k += 1;
                    match post(&client, format!("{base}/v1/missions/{id}/trials"), None).await {
                        Some((200 | 201, trial)) => break trial,
                        Some((503, _)) | None => {
                            tokio::time::sleep(Duration::from_millis(20)).await
                        }
                        Some(other) => panic!("ask on mission {id}: {other:?}"),
                    }
                };
                let number = trial["number"].as_i64().unwrap();
                let rewards = vec![(number % 7) as f64 / 7.0, (id % 5) as f64 / 5.0];
                // Observe through the other daemon, until one acknowledges it.
                loop {
                    let base = &bases[k % 2];
                    k += 1;
                    let url = format!("{base}/v1/missions/{id}/trials/{number}/observations");
                    match post(&client, url, Some(&json!({"rewards": rewards}))).await {
                        Some((200, done)) => {
                            assert_eq!(done["status"], "completed", "{done}");
                            acknowledged
                                .lock()
                                .unwrap()
                                .push((id, number, rewards.clone()));
                            break;
                        }
                        Some((503, _)) | None => {
                            tokio::time::sleep(Duration::from_millis(20)).await
                        }
                        Some(other) => panic!("observe {number} of mission {id}: {other:?}"),
                    }
                }
                cycles += 1;
            }
            cycles
        }));
    }

    for _ in 0..3 {
        tokio::time::sleep(Duration::from_millis(700)).await;
        let mut victim = victim.lock().await;
        victim.kill9();
        tokio::time::sleep(Duration::from_millis(200)).await;
        victim.spawn();
        victim.wait_ready(&client).await;
    }
    tokio::time::sleep(Duration::from_millis(500)).await;
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let mut cycles = 0;
    for l in loops {
        cycles += l.await.unwrap();
    }
    assert!(cycles >= 20, "only {cycles} cycles ran");

    // Every acknowledged observation is stored, with its rewards, and counted once.
    let acknowledged = acknowledged.lock().unwrap().clone();
    let mut conn = sqlx::PgConnection::connect(&url).await.unwrap();
    for &(id, number, ref rewards) in &acknowledged {
        let row: (String, Option<String>) = sqlx::query_as(
            "SELECT status, rewards FROM trials WHERE mission_id = $1 AND number = $2",
        )
        .bind(id)
        .bind(number)
        .fetch_one(&mut conn)
        .await
        .unwrap();
        assert_eq!(row.0, "completed", "trial {number} of mission {id}");
        let stored: Vec<f64> = serde_json::from_str(row.1.as_deref().unwrap()).unwrap();
        assert_eq!(&stored, rewards, "trial {number} of mission {id}");
    }
    // No trial half-written: each mission's row agrees with its trials.
    for &id in &missions {
        let (completed, pending, revision): (i64, Vec<i64>, i64) = sqlx::query_as(
            "SELECT trials_completed, pending, revision FROM missions WHERE id = $1",
        )
        .bind(id)
        .fetch_one(&mut conn)
        .await
        .unwrap();
        let counted: (i64, i64) = sqlx::query_as(
            "SELECT COUNT(*) FILTER (WHERE status = 'completed'), COALESCE(MAX(revision), 0) FROM trials WHERE mission_id = $1",
        )
        .bind(id)
        .fetch_one(&mut conn)
        .await
        .unwrap();
        assert_eq!(
            completed, counted.0,
            "mission {id}: completed trials counted once"
        );
        assert!(
            revision >= counted.1,
            "mission {id}: no trial beyond the mission's revision"
        );
        let listed: Vec<(i64,)> = sqlx::query_as(
            "SELECT number FROM trials WHERE mission_id = $1 AND status = 'pending' ORDER BY number",
        )
        .bind(id)
        .fetch_all(&mut conn)
        .await
        .unwrap();
        assert_eq!(
            pending,
            listed.iter().map(|r| r.0).collect::<Vec<_>>(),
            "mission {id}: pending list"
        );
        let broken: (i64,) = sqlx::query_as(
            "SELECT COUNT(*) FROM trials WHERE mission_id = $1 AND status = 'completed' AND (rewards IS NULL OR total IS NULL OR completed_at IS NULL)",
        )
        .bind(id)
        .fetch_one(&mut conn)
        .await
        .unwrap();
        assert_eq!(
            broken.0, 0,
            "mission {id}: a completed trial without its rewards"
        );
        let acked = acknowledged.iter().filter(|a| a.0 == id).count() as i64;
        assert_eq!(
            completed, acked,
            "mission {id}: every completed trial was acknowledged once"
        );
        // Both daemons go on with it.
        for base in &bases {
            let (status, trial) = post(&client, format!("{base}/v1/missions/{id}/trials"), None)
                .await
                .unwrap();
            assert!(status == 200 || status == 201, "{status} {trial}");
        }
    }
    conn.close().await.ok();
}

/// A TCP relay standing for the database server: stopping it drops every connection through
/// it and refuses new ones, as a server restarting does.
struct Relay {
    listen: SocketAddr,
    upstream: SocketAddr,
    task: Option<tokio::task::JoinHandle<()>>,
}

impl Relay {
    async fn start(upstream: SocketAddr) -> Relay {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let listen = listener.local_addr().unwrap();
        let mut relay = Relay {
            listen,
            upstream,
            task: None,
        };
        relay.serve(listener);
        relay
    }

    fn serve(&mut self, listener: tokio::net::TcpListener) {
        let upstream = self.upstream;
        self.task = Some(tokio::spawn(async move {
            let mut connections = tokio::task::JoinSet::new();
            loop {
                let Ok((mut inbound, _)) = listener.accept().await else {
                    continue;
                };
                connections.spawn(async move {
                    if let Ok(mut outbound) = tokio::net::TcpStream::connect(upstream).await {
                        let _ = tokio::io::copy_bidirectional(&mut inbound, &mut outbound).await;
                    }
                });
            }
        }));
    }

    /// Drops every connection and stops listening.
    fn stop(&mut self) {
        if let Some(task) = self.task.take() {
            task.abort();
        }
    }

    /// Listens again on the same address.
    async fn restart(&mut self) {
        let listener = loop {
            match tokio::net::TcpListener::bind(self.listen).await {
                Ok(l) => break l,
                Err(_) => tokio::time::sleep(Duration::from_millis(50)).await,
            }
        };
        self.serve(listener);
    }
}

/// `url` with its host and port replaced by `addr`.
fn through(url: &str, addr: SocketAddr) -> String {
    let (scheme, rest) = url.split_once("://").unwrap();
    let authority_end = rest.find(['/', '?']).unwrap_or(rest.len());
    let (authority, tail) = rest.split_at(authority_end);
    let user = authority
        .rsplit_once('@')
        .map_or(String::new(), |(u, _)| format!("{u}@"));
    format!("{scheme}://{user}{addr}{tail}")
}

/// The server's address in a URL (host and port).
fn server_addr(url: &str) -> SocketAddr {
    let options: sqlx::postgres::PgConnectOptions = url.parse().unwrap();
    let host = options.get_host();
    let host = if host == "localhost" {
        "127.0.0.1"
    } else {
        host
    };
    format!("{host}:{}", options.get_port()).parse().unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn while_the_database_is_away_requests_answer_503_with_retry_after_then_recover() {
    let Some(db) = postgres("database_away").await else {
        return;
    };
    let Db::Postgres(url) = db.db.clone() else {
        unreachable!()
    };
    let mut relay = Relay::start(server_addr(&url)).await;
    let relayed = Db::Postgres(through(&url, relay.listen));
    let app = spawn_with_db(relayed).await;
    let id = app.new_mission(&one_pending("away")).await;
    let pending = app.ask(id).await;

    relay.stop();
    for (what, answer) in [
        ("read", app.get_raw(&format!("/v1/missions/{id}")).await),
        (
            "ask",
            app.post_raw(&format!("/v1/missions/{id}/trials")).await,
        ),
        ("health", app.get_raw("/healthz").await),
    ] {
        let (status, retry_after, content_type, body) = answer;
        assert_eq!(status, 503, "{what}: {body}");
        assert!(retry_after.is_some_and(|s| s >= 1), "{what}: Retry-After");
        assert_eq!(
            content_type.as_deref(),
            Some("application/problem+json"),
            "{what}"
        );
        assert!(body.contains("/problems/"), "{what}: {body}");
    }

    relay.restart().await;
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        let (status, body) = app.mission_raw(id).await;
        if status == 200 {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "not back after the database: {status} {body}"
        );
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    // Nothing was lost or made meanwhile: the pending trial is the one from before.
    let again = app.ask_again(id).await;
    assert_eq!(again["number"], pending["number"]);
    let done = app.observe(id, 1, &json!([0.3, 0.4])).await;
    assert_eq!(done["status"], "completed");
    app.stop().await;
    relay.stop();
}

async fn spawn_with_db(db: Db) -> TestApp {
    spawn_on_tuned(db, |s| {
        s.db_options.acquire_timeout = Some(Duration::from_secs(1))
    })
    .await
}

impl TestApp {
    /// GET; status, Retry-After seconds, content type and body text.
    async fn get_raw(&self, path: &str) -> (u16, Option<u64>, Option<String>, String) {
        raw(self.client.get(self.url(path))).await
    }

    /// POST without a body; as [`TestApp::get_raw`].
    async fn post_raw(&self, path: &str) -> (u16, Option<u64>, Option<String>, String) {
        raw(self.client.post(self.url(path))).await
    }
}

async fn raw(request: reqwest::RequestBuilder) -> (u16, Option<u64>, Option<String>, String) {
    let response = request.send().await.expect("the daemon answers");
    let status = response.status().as_u16();
    let header = |name: &str| {
        response
            .headers()
            .get(name)
            .and_then(|v| v.to_str().ok())
            .map(str::to_string)
    };
    let retry_after = header("retry-after").and_then(|v| v.parse().ok());
    let content_type = header("content-type");
    (
        status,
        retry_after,
        content_type,
        response.text().await.unwrap(),
    )
}

#[tokio::test]
async fn both_engines_have_the_same_tables_and_columns_at_the_same_schema_version() {
    let Some(pg) = postgres("schemas_in_step").await else {
        return;
    };
    let sqlite = TestDb::sqlite();
    // Each daemon applies its engine's migrations at start-up.
    for db in [&sqlite.db, &pg.db] {
        spawn_on(db.clone()).await.stop().await;
    }
    let Db::Sqlite(path) = &sqlite.db else {
        unreachable!()
    };
    let mut lite = sqlx::SqliteConnection::connect(&format!("sqlite://{}", path.display()))
        .await
        .unwrap();
    let lite_columns: Vec<(String, String)> = sqlx::query_as(
        "SELECT m.name, p.name FROM sqlite_master m, pragma_table_info(m.name) p
         WHERE m.type = 'table' AND m.name NOT LIKE 'sqlite_%' AND m.name NOT LIKE '\\_sqlx%' ESCAPE '\\'
           AND m.name != 'legacy_states'
         ORDER BY m.name, p.name",
    )
    .fetch_all(&mut lite)
    .await
    .unwrap();
    let lite_version: (i64,) = sqlx::query_as("SELECT MAX(version) FROM _sqlx_migrations")
        .fetch_one(&mut lite)
        .await
        .unwrap();
    let Db::Postgres(url) = &pg.db else {
        unreachable!()
    };
    let mut postgres = sqlx::PgConnection::connect(url).await.unwrap();
    let pg_columns: Vec<(String, String)> = sqlx::query_as(
        "SELECT table_name::text, column_name::text FROM information_schema.columns
         WHERE table_schema = 'public' AND table_name NOT LIKE '\\_sqlx%'
         ORDER BY table_name, column_name",
    )
    .fetch_all(&mut postgres)
    .await
    .unwrap();
    let pg_version: (i64,) = sqlx::query_as("SELECT MAX(version) FROM _sqlx_migrations")
        .fetch_one(&mut postgres)
        .await
        .unwrap();
    // PostgreSQL sorts by its collation, SQLite bytewise: compare as sets.
    let sorted = |mut v: Vec<(String, String)>| {
        v.sort();
        v
    };
    assert_eq!(
        sorted(pg_columns),
        sorted(lite_columns),
        "migrations/ and migrations/postgres/ make the same tables and columns (legacy_states is SQLite's alone)"
    );
    assert_eq!(
        pg_version, lite_version,
        "both engines' schemas are at the same migration version"
    );
}

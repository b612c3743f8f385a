//! The real `cocoa serve` process. Stopped with SIGTERM in the middle of heavy work, it exits
//! within its shutdown grace, the database is intact and holds every acknowledged observation.
//! On every interface it serves only with a token (or an explicit `--no-auth`).

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde_json::{Value, json};

const GRACE_S: u64 = 3;

/// A trial number and the rewards whose observation the daemon acknowledged (200).
type Acknowledged = (i64, Vec<f64>);

/// Kills the child if the test fails before it exits.
struct Daemon(Child);

impl Drop for Daemon {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `cocoa serve` on `addr` with the database `db` and `extra` flags, logging (at `info`) to
/// `log_path`.
fn serve(addr: &str, db: &Path, extra: &[&str], log_path: &Path) -> Daemon {
    let log = std::fs::File::create(log_path).unwrap();
    let child = Command::new(env!("CARGO_BIN_EXE_cocoa"))
        .args(["serve", "--addr", addr, "--db"])
        .arg(db)
        .args(extra)
        .env("COCOA_LOG", "info")
        .stdout(Stdio::null())
        .stderr(Stdio::from(log))
        .spawn()
        .expect("cocoa serve starts");
    Daemon(child)
}

/// A port free a moment ago (bound, read, released).
fn free_port() -> u16 {
    let listener = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    listener.local_addr().unwrap().port()
}

fn heavy_mission() -> Value {
    // 8 tasks, 8 species of 15 robots, 4 traits; the most GP restarts the options allow make
    // a demonstration fit (the upload's engine job) take seconds.
    let species: Vec<Value> = (0..8)
        .map(|s| {
            let traits: Vec<f64> = (0..4)
                .map(|u| 0.5 + ((s * 7 + u * 3) % 11) as f64 / 4.0)
                .collect();
            json!({"name": format!("s{s}"), "count": 15, "traits": traits})
        })
        .collect();
    json!({
        "name": "heavy",
        "tasks": (0..8).map(|m| format!("t{m}")).collect::<Vec<_>>(),
        "traits": ["a", "b", "c", "d"],
        "species": species,
        "strategy": "allocation-ucb",
        "strategy_options": {"maps": {"gp": {"restarts": 50}}},
        "horizon": 400,
        "seed": 7,
    })
}

/// `n` demonstrations of a one-species team for the heavy mission.
fn demonstrations(n: usize) -> Vec<Value> {
    (0..n)
        .map(|i| {
            let allocation: Vec<Vec<u32>> = (0..8).map(|m| vec![u32::from((i + m) % 3 == 0)]).collect();
            let rewards: Vec<f64> = (0..8).map(|m| ((i * 7 + m * 3) % 13) as f64 / 13.0).collect();
            json!({
                "traits": ["a", "b", "c", "d"],
                "species": [{"name": "old", "count": 8, "traits": [1.0 + (i % 5) as f64, 2.0, 0.5, 1.5]}],
                "allocation": allocation,
                "rewards": rewards
            })
        })
        .collect()
}

fn light_mission() -> Value {
    json!({
        "name": "light",
        "tasks": ["t0", "t1"],
        "traits": ["a", "b"],
        "species": [
            {"name": "x", "count": 2, "traits": [1.0, 2.0]},
            {"name": "y", "count": 2, "traits": [2.0, 1.0]}
        ],
        "strategy": "random",
        "horizon": 10000,
        "seed": 3,
    })
}

async fn post(client: &reqwest::Client, url: &str, body: &Value) -> Option<(u16, Value)> {
    let response = client.post(url).json(body).send().await.ok()?;
    let status = response.status().as_u16();
    let text = response.text().await.ok()?;
    Some((
        status,
        serde_json::from_str(&text).unwrap_or(Value::String(text)),
    ))
}

async fn engine_jobs_running(client: &reqwest::Client, base: &str) -> f64 {
    let Ok(response) = client.get(format!("{base}/metrics")).send().await else {
        return 0.0;
    };
    let text = response.text().await.unwrap_or_default();
    crate::helpers::metric(&text, "cocoa_engine_jobs_running").unwrap_or(0.0)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_during_heavy_work_exits_within_the_grace_and_keeps_every_acknowledged_observation()
{
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("cocoa.db");
    let log_path = dir.path().join("daemon.log");
    let port = free_port();
    let base = format!("http://127.0.0.1:{port}");
    let mut daemon = serve(
        &format!("127.0.0.1:{port}"),
        &db,
        &[
            "--shutdown-grace",
            &GRACE_S.to_string(),
            // Long enough that the slow-header connection below is still open at the end.
            "--header-timeout",
            "60",
        ],
        &log_path,
    );
    let log_text = || std::fs::read_to_string(&log_path).unwrap_or_default();

    let client = reqwest::Client::builder()
        .timeout(Duration::from_secs(60))
        .build()
        .unwrap();
    let started = Instant::now();
    loop {
        if let Ok(r) = client.get(format!("{base}/healthz")).send().await
            && r.status() == 200
        {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(10),
            "the daemon did not come up: {}",
            log_text()
        );
        tokio::time::sleep(Duration::from_millis(50)).await;
    }

    let (status, light) = post(&client, &format!("{base}/v1/missions"), &light_mission())
        .await
        .unwrap();
    assert_eq!(status, 201, "{light}");
    let light = light["id"].as_i64().unwrap();
    let (status, heavy) = post(&client, &format!("{base}/v1/missions"), &heavy_mission())
        .await
        .unwrap();
    assert_eq!(status, 201, "{heavy}");
    let heavy = heavy["id"].as_i64().unwrap();

    // Light ask/observe cycles until the daemon goes away; the acknowledged ones are kept.
    let acknowledged: Arc<Mutex<Vec<Acknowledged>>> = Arc::default();
    let cycles = {
        let (client, base, acknowledged) = (client.clone(), base.clone(), acknowledged.clone());
        tokio::spawn(async move {
            let mut k = 0u32;
            loop {
                let Some((201, trial)) = post(
                    &client,
                    &format!("{base}/v1/missions/{light}/trials"),
                    &json!({}),
                )
                .await
                else {
                    return;
                };
                let number = trial["number"].as_i64().unwrap();
                k += 1;
                let rewards = vec![f64::from(k % 7) / 7.0, f64::from(k % 5) / 5.0];
                let url = format!("{base}/v1/missions/{light}/trials/{number}/observations");
                match post(&client, &url, &json!({"rewards": rewards})).await {
                    Some((200, _)) => acknowledged.lock().unwrap().push((number, rewards)),
                    _ => return,
                }
                tokio::time::sleep(Duration::from_millis(20)).await;
            }
        })
    };

    // The heavy mission: two cycles, then the largest demonstration upload, whose fit takes
    // seconds.
    let mut heavy_request = None;
    for cycle in 0..3 {
        let (status, trial) = post(
            &client,
            &format!("{base}/v1/missions/{heavy}/trials"),
            &json!({}),
        )
        .await
        .unwrap();
        assert_eq!(status, 201, "{trial}");
        let number = trial["number"].as_i64().unwrap();
        let rewards: Vec<f64> = (0..8).map(|m| f64::from((m + cycle) % 4) / 4.0).collect();
        let url = format!("{base}/v1/missions/{heavy}/trials/{number}/observations");
        let body = json!({"rewards": rewards});
        if cycle < 2 {
            let (status, answer) = post(&client, &url, &body).await.unwrap();
            assert_eq!(status, 200, "{answer}");
        } else {
            let url = format!("{base}/v1/missions/{heavy}/demonstrations");
            let body = json!(demonstrations(1000));
            let client = client.clone();
            heavy_request = Some(tokio::spawn(async move {
                let sent = Instant::now();
                let answer = post(&client, &url, &body).await;
                (answer.map(|a| a.0), sent.elapsed())
            }));
        }
    }
    // Wait until the heavy job is running.
    let waiting = Instant::now();
    while engine_jobs_running(&client, &base).await < 1.0 {
        assert!(
            waiting.elapsed() < Duration::from_secs(10),
            "no engine job started"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    // A connection that never finishes its headers: the drain must cut it.
    let mut slow = tokio::net::TcpStream::connect(("127.0.0.1", port))
        .await
        .unwrap();
    tokio::io::AsyncWriteExt::write_all(&mut slow, b"GET /healthz HTTP/1.1\r\nHo")
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(
        engine_jobs_running(&client, &base).await >= 1.0,
        "the heavy job ended before the signal; make it heavier"
    );
    let before = acknowledged.lock().unwrap().len();
    assert!(before >= 1, "no light cycle completed: {}", log_text());

    let pid = daemon.0.id().to_string();
    let signalled = Instant::now();
    let kill = Command::new("kill").args(["-TERM", &pid]).status().unwrap();
    assert!(kill.success());
    let exit = loop {
        if let Some(status) = daemon.0.try_wait().unwrap() {
            break status;
        }
        assert!(
            signalled.elapsed() < Duration::from_secs(GRACE_S + 5),
            "still running {:?} after SIGTERM: {}",
            signalled.elapsed(),
            log_text()
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    let took = signalled.elapsed();
    let log = log_text();
    assert!(exit.success(), "exit {exit:?}: {log}");
    assert!(
        took <= Duration::from_secs(GRACE_S),
        "exited {took:?} after SIGTERM, grace {GRACE_S} s: {log}"
    );
    assert!(log.contains("connections cut"), "{log}");
    assert!(log.contains("store closed"), "{log}");

    // The heavy request was cancelled: answered 503, and quickly.
    let (heavy_status, heavy_took) = heavy_request.unwrap().await.unwrap();
    assert_eq!(
        heavy_status,
        Some(503),
        "the heavy upload answered {heavy_status:?}"
    );
    assert!(heavy_took < Duration::from_secs(GRACE_S + 5));
    cycles.await.unwrap();

    // The database: intact, with every acknowledged observation.
    let acknowledged = acknowledged.lock().unwrap().clone();
    let options = sqlx::sqlite::SqliteConnectOptions::new()
        .filename(&db)
        .create_if_missing(false);
    let pool = sqlx::SqlitePool::connect_with(options).await.unwrap();
    let check: (String,) = sqlx::query_as("PRAGMA integrity_check")
        .fetch_one(&pool)
        .await
        .unwrap();
    assert_eq!(check.0, "ok");
    let rows: Vec<(i64, String, Option<String>)> = sqlx::query_as(
        "SELECT number, status, rewards FROM trials WHERE mission_id = ? ORDER BY number",
    )
    .bind(light)
    .fetch_all(&pool)
    .await
    .unwrap();
    for (number, rewards) in &acknowledged {
        let row = rows
            .iter()
            .find(|r| r.0 == *number)
            .unwrap_or_else(|| panic!("acknowledged trial {number} is missing"));
        assert_eq!(row.1, "completed", "trial {number}");
        let stored: Vec<f64> = serde_json::from_str(row.2.as_deref().unwrap()).unwrap();
        assert_eq!(&stored, rewards, "trial {number}");
    }
    // Nothing of the cancelled heavy upload was stored.
    let heavy_demonstrations: (i64,) =
        sqlx::query_as("SELECT COUNT(*) FROM demonstrations WHERE mission_id = ?")
            .bind(heavy)
            .fetch_one(&pool)
            .await
            .unwrap();
    assert_eq!(heavy_demonstrations.0, 0);
    pool.close().await;
    eprintln!(
        "exited {took:?} after SIGTERM; {} acknowledged observations, all stored; heavy answer {heavy_status:?} after {heavy_took:?}",
        acknowledged.len()
    );
}

/// Starts `cocoa serve` on `0.0.0.0:0` (any interface, a port of the system's choosing) with
/// `extra` flags; returns whether it was still serving after it logged that it listens, and
/// its log. A daemon that refuses exits at once.
fn serve_everywhere(db: &Path, extra: &[&str]) -> (bool, String) {
    let log_path = db.with_extension("log");
    let mut daemon = serve("0.0.0.0:0", db, extra, &log_path);
    let started = Instant::now();
    loop {
        let text = std::fs::read_to_string(&log_path).unwrap_or_default();
        if let Some(status) = daemon.0.try_wait().unwrap() {
            assert!(!status.success(), "a refusal is a failure exit: {text}");
            return (false, text);
        }
        if text.contains("cocoa listening") {
            return (true, text);
        }
        assert!(
            started.elapsed() < Duration::from_secs(20),
            "neither served nor refused: {text}"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn on_every_interface_the_daemon_needs_a_token_or_an_explicit_no_auth() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("cocoa.db");
    let (serving, log) = serve_everywhere(&db, &[]);
    assert!(!serving, "an empty database on 0.0.0.0 is refused: {log}");
    assert!(
        log.contains("cocoa token create"),
        "the refusal shows the way: {log}"
    );

    let (serving, log) = serve_everywhere(&db, &["--no-auth"]);
    assert!(serving, "--no-auth serves: {log}");
    assert!(
        log.contains("WARN") && log.contains("--no-auth"),
        "and warns: {log}"
    );

    let created = Command::new(env!("CARGO_BIN_EXE_cocoa"))
        .args([
            "token", "create", "--name", "admin", "--scope", "admin", "--db",
        ])
        .arg(&db)
        .output()
        .unwrap();
    assert!(created.status.success(), "{created:?}");
    let secret = String::from_utf8(created.stdout).unwrap();
    assert!(
        secret.trim().starts_with("cocoa_") && secret.lines().count() == 1,
        "{secret}"
    );
    let (serving, log) = serve_everywhere(&db, &[]);
    assert!(serving, "with a token it serves: {log}");
    assert!(!log.contains("without authentication"), "{log}");

    let listed = Command::new(env!("CARGO_BIN_EXE_cocoa"))
        .args(["token", "list", "--db"])
        .arg(&db)
        .output()
        .unwrap();
    let listed = String::from_utf8(listed.stdout).unwrap();
    assert!(listed.contains("admin\tadmin\tall"), "{listed}");
    assert!(
        !listed.contains(secret.trim()),
        "the secret is never listed"
    );
    let revoked = Command::new(env!("CARGO_BIN_EXE_cocoa"))
        .args(["token", "revoke", "admin", "--db"])
        .arg(&db)
        .status()
        .unwrap();
    assert!(revoked.success());
    let (serving, log) = serve_everywhere(&db, &[]);
    assert!(!serving, "with every token revoked it refuses again: {log}");
}

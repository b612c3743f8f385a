//! The transport's limits, over real sockets: slow headers, idle keep-alive connections, the
//! connection cap. Each test runs its own daemon with short limits.

use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;

use crate::helpers::spawn_with;

/// How long a daemon may take to stop gracefully.
const STOP: Duration = Duration::from_secs(15);

const HEALTH: &[u8] = b"GET /healthz HTTP/1.1\r\nHost: localhost\r\n\r\n";

/// Reads one answer (head, then a `content-length` body); returns the head and body as text,
/// or `None` if the connection closed (or was reset) before a whole answer.
async fn read_answer(stream: &mut TcpStream) -> Option<String> {
    let mut buf = Vec::new();
    let mut chunk = [0u8; 4096];
    loop {
        if let Some(end) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            let head = String::from_utf8_lossy(&buf[..end]).to_ascii_lowercase();
            let length: usize = head
                .lines()
                .find_map(|l| l.strip_prefix("content-length:"))
                .map_or(0, |v| v.trim().parse().unwrap());
            if buf.len() >= end + 4 + length {
                return Some(String::from_utf8_lossy(&buf[..end + 4 + length]).to_string());
            }
        }
        match stream.read(&mut chunk).await {
            Ok(0) | Err(_) => return None,
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
        }
    }
}

/// Waits until the server closes `stream` (EOF or reset); returns how long that took, or
/// `None` past `patience`. Anything the server sends meanwhile is dropped.
async fn closed_within(stream: &mut TcpStream, patience: Duration) -> Option<Duration> {
    let start = Instant::now();
    let mut sink = [0u8; 1024];
    tokio::time::timeout(patience, async {
        loop {
            match stream.read(&mut sink).await {
                Ok(0) | Err(_) => return start.elapsed(),
                Ok(_) => {}
            }
        }
    })
    .await
    .ok()
}

#[tokio::test]
async fn slow_header_connections_are_cut_while_a_normal_client_is_served() {
    let daemon = spawn_with(|s| s.header_timeout = Duration::from_secs(1)).await;
    let addr = daemon.addr;
    let attack_start = Instant::now();
    let attackers: Vec<_> = (0..50)
        .map(|_| {
            tokio::spawn(async move {
                let mut stream = TcpStream::connect(addr).await.expect("connects");
                let opened = Instant::now();
                stream.write_all(b"GET /healthz HT").await.unwrap();
                let mut sink = [0u8; 256];
                // A byte every 500 ms until the server hangs up (at most 10 s).
                while opened.elapsed() < Duration::from_secs(10) {
                    tokio::select! {
                        read = stream.read(&mut sink) => match read {
                            Ok(0) | Err(_) => return Some(opened.elapsed()),
                            Ok(_) => {}
                        },
                        () = tokio::time::sleep(Duration::from_millis(500)) => {
                            if stream.write_all(b"T").await.is_err() {
                                return Some(opened.elapsed());
                            }
                        }
                    }
                }
                None
            })
        })
        .collect();
    // A normal client, throughout the attack.
    let client = reqwest::Client::new();
    let url = format!("http://{addr}/healthz");
    let mut served = 0;
    while attack_start.elapsed() < Duration::from_millis(2500) {
        let response = tokio::time::timeout(Duration::from_secs(5), client.get(&url).send())
            .await
            .expect("a normal request is answered during the attack")
            .expect("a normal request succeeds during the attack");
        assert_eq!(response.status(), 200);
        served += 1;
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert!(
        served >= 5,
        "only {served} normal requests during the attack"
    );
    for attacker in attackers {
        let held = attacker
            .await
            .unwrap()
            .expect("a slow-header connection is cut by the server");
        // Cut at the header timeout (1 s), not before; generous on a loaded machine.
        assert!(
            held >= Duration::from_millis(900) && held < Duration::from_secs(6),
            "a slow-header connection was held {held:?}"
        );
    }
    daemon.stop_within(STOP).await;
}

#[tokio::test]
async fn idle_keep_alive_connections_are_closed_after_the_idle_timeout() {
    let daemon = spawn_with(|s| {
        s.idle_timeout = Duration::from_secs(1);
        s.header_timeout = Duration::from_secs(10);
    })
    .await;
    let mut stream = TcpStream::connect(daemon.addr).await.unwrap();
    stream.write_all(HEALTH).await.unwrap();
    let first = read_answer(&mut stream).await.expect("an answer");
    assert!(first.starts_with("HTTP/1.1 200"), "{first}");
    // Reused within the idle timeout: kept alive.
    tokio::time::sleep(Duration::from_millis(300)).await;
    stream.write_all(HEALTH).await.unwrap();
    let second = read_answer(&mut stream).await.expect("a kept-alive answer");
    assert!(second.starts_with("HTTP/1.1 200"), "{second}");
    // Then left idle: closed after about a second (not the 10 s header timeout).
    let closed = closed_within(&mut stream, Duration::from_secs(6))
        .await
        .expect("the idle connection is closed");
    assert!(
        closed >= Duration::from_millis(900),
        "closed after {closed:?}, before the idle timeout"
    );
    daemon.stop_within(STOP).await;
}

#[tokio::test]
async fn past_the_connection_cap_new_connections_are_refused_until_slots_free() {
    let cap = 8;
    let daemon = spawn_with(|s| {
        s.max_connections = cap;
        s.idle_timeout = Duration::from_secs(2);
    })
    .await;
    let addr = daemon.addr;
    // Eight connections, each served once and then left idle.
    let mut held = Vec::new();
    for _ in 0..cap {
        let mut stream = TcpStream::connect(addr).await.unwrap();
        stream.write_all(HEALTH).await.unwrap();
        let answer = read_answer(&mut stream).await.expect("served");
        assert!(answer.starts_with("HTTP/1.1 200"), "{answer}");
        held.push(stream);
    }
    let opened = Instant::now();
    // The ninth is answered 503 (or closed) at once: the accept loop does not wait for a slot.
    let mut ninth = TcpStream::connect(addr).await.unwrap();
    let _ = ninth.write_all(HEALTH).await;
    let answer = tokio::time::timeout(Duration::from_secs(3), read_answer(&mut ninth))
        .await
        .expect("the ninth connection is answered or closed at once");
    if let Some(answer) = answer {
        let lower = answer.to_ascii_lowercase();
        assert!(lower.starts_with("http/1.1 503"), "{answer}");
        assert!(lower.contains("retry-after:"), "{answer}");
        assert!(lower.contains("application/problem+json"), "{answer}");
        assert!(lower.contains("too-many-connections"), "{answer}");
    }
    assert!(
        closed_within(&mut ninth, Duration::from_secs(3))
            .await
            .is_some(),
        "the refused connection is closed"
    );
    assert!(opened.elapsed() < Duration::from_secs(3));
    // The idle ones are closed by the server after the idle timeout; then a new client is served.
    for stream in &mut held {
        assert!(
            closed_within(stream, Duration::from_secs(8))
                .await
                .is_some(),
            "an idle connection is closed"
        );
    }
    let client = reqwest::Client::new();
    let url = format!("http://{addr}/healthz");
    let mut status = 0;
    for _ in 0..20 {
        if let Ok(response) = client.get(&url).send().await {
            status = response.status().as_u16();
            if status == 200 {
                break;
            }
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_eq!(
        status, 200,
        "a new client is served once the slots are free"
    );
    daemon.stop_within(STOP).await;
}

#[tokio::test]
async fn a_body_that_does_not_arrive_in_time_is_answered_408() {
    let daemon = spawn_with(|s| s.body_timeout = Duration::from_millis(500)).await;
    let mut stream = TcpStream::connect(daemon.addr).await.unwrap();
    stream
        .write_all(
            b"POST /v1/missions HTTP/1.1\r\nHost: localhost\r\nContent-Type: application/json\r\nContent-Length: 100\r\n\r\n{\"name\"",
        )
        .await
        .unwrap();
    let answer = tokio::time::timeout(Duration::from_secs(5), read_answer(&mut stream))
        .await
        .expect("answered")
        .expect("an answer");
    let lower = answer.to_ascii_lowercase();
    assert!(lower.starts_with("http/1.1 408"), "{answer}");
    assert!(lower.contains("application/problem+json"), "{answer}");
    assert!(
        closed_within(&mut stream, Duration::from_secs(3))
            .await
            .is_some()
    );
    daemon.stop_within(STOP).await;
}

#[tokio::test]
async fn shutdown_cuts_connections_still_open_after_the_grace() {
    // A connection that never finishes its headers (the header timeout is long) is cut when
    // the grace is over, and the daemon stops within it.
    let daemon = spawn_with(|s| {
        s.header_timeout = Duration::from_secs(30);
        s.shutdown_grace = Duration::from_secs(1);
    })
    .await;
    let mut stream = TcpStream::connect(daemon.addr).await.unwrap();
    stream
        .write_all(b"GET /healthz HTTP/1.1\r\nHo")
        .await
        .unwrap();
    tokio::time::sleep(Duration::from_millis(200)).await;
    let start = Instant::now();
    daemon.stop_within(STOP).await;
    assert!(
        start.elapsed() < Duration::from_secs(3),
        "stopped after {:?}",
        start.elapsed()
    );
    assert!(
        closed_within(&mut stream, Duration::from_secs(2))
            .await
            .is_some()
    );
}

#[tokio::test]
async fn names_given_with_allowed_host_are_served_other_names_are_misdirected() {
    let daemon = spawn_with(|s| s.allowed_hosts = vec!["cocoa.example.org".into()]).await;
    let ask = async |host: &str| {
        let mut stream = TcpStream::connect(daemon.addr).await.unwrap();
        let request = format!("GET /healthz HTTP/1.1\r\nHost: {host}\r\nConnection: close\r\n\r\n");
        stream.write_all(request.as_bytes()).await.unwrap();
        read_answer(&mut stream)
            .await
            .expect("an answer")
            .to_ascii_lowercase()
    };
    for host in [
        "cocoa.example.org:8080",
        "localhost",
        "127.0.0.1:1",
        "10.0.0.7",
    ] {
        let answer = ask(host).await;
        assert!(answer.starts_with("http/1.1 200"), "{host}: {answer}");
    }
    for host in ["other.example.org", "cocoa.example.org.evil"] {
        let answer = ask(host).await;
        assert!(answer.starts_with("http/1.1 421"), "{host}: {answer}");
        assert!(answer.contains("application/problem+json"), "{answer}");
    }
    daemon.stop_within(STOP).await;
}

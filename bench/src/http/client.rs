//! The benchmark's HTTP client: `reqwest` (HTTP/1.1, no proxy), one client per simulated
//! user. A client keeps at most one idle keep-alive connection, so a user who sends one request
//! at a time talks over one connection, reopened (and the request retried once, by hyper's
//! pool) when the server closed it; every connection a client opens is counted.

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::task::{Context as TaskContext, Poll};

use anyhow::Context;
use serde_json::Value;

/// A whole answer: its status and body.
pub(super) struct Answer {
    pub(super) status: u16,
    pub(super) body: Vec<u8>,
}

impl Answer {
    pub(super) fn json(&self) -> anyhow::Result<Value> {
        serde_json::from_slice(&self.body).with_context(|| {
            format!(
                "status {}: body is not JSON: {}",
                self.status,
                String::from_utf8_lossy(&self.body)
            )
        })
    }

    pub(super) fn ok(&self) -> bool {
        (200..300).contains(&self.status)
    }

    /// The start of the body, for error reports.
    pub(super) fn text(&self) -> String {
        let text = String::from_utf8_lossy(&self.body);
        text.chars().take(300).collect()
    }
}

/// One simulated user of the daemon at `addr`.
pub(super) struct Client {
    pub(super) addr: SocketAddr,
    http: reqwest::Client,
    opened: Arc<AtomicUsize>,
}

impl Client {
    pub(super) fn new(addr: SocketAddr) -> Self {
        let opened = Arc::new(AtomicUsize::new(0));
        let http = reqwest::Client::builder()
            .http1_only()
            .no_proxy()
            .tcp_nodelay(true)
            .pool_max_idle_per_host(1)
            .connector_layer(CountConnections(opened.clone()))
            .build()
            // Plain HTTP without TLS, proxies or a custom resolver: nothing here can fail.
            .expect("a plain-HTTP reqwest client builds");
        Client { addr, http, opened }
    }

    /// Connections this client opened so far.
    pub(super) fn opened(&self) -> usize {
        self.opened.load(Ordering::Relaxed)
    }

    pub(super) async fn get(&mut self, path: &str) -> anyhow::Result<Answer> {
        let request = self.http.get(self.url(path));
        send(request, "GET", path).await
    }

    pub(super) async fn post(&mut self, path: &str, body: &Value) -> anyhow::Result<Answer> {
        let request = self.http.post(self.url(path)).json(body);
        send(request, "POST", path).await
    }

    /// A POST without a body (`Content-Length: 0`).
    pub(super) async fn post_empty(&mut self, path: &str) -> anyhow::Result<Answer> {
        let request = self.http.post(self.url(path)).body(Vec::new());
        send(request, "POST", path).await
    }

    fn url(&self, path: &str) -> String {
        format!("http://{}{path}", self.addr)
    }
}

async fn send(
    request: reqwest::RequestBuilder,
    method: &str,
    path: &str,
) -> anyhow::Result<Answer> {
    let exchange = async {
        let response = request.send().await?;
        let status = response.status().as_u16();
        let body = response.bytes().await?.to_vec();
        Ok::<_, reqwest::Error>(Answer { status, body })
    };
    exchange.await.with_context(|| format!("{method} {path}"))
}

/// A connector layer counting the connections a client opens.
#[derive(Clone)]
struct CountConnections(Arc<AtomicUsize>);

impl<S> tower_layer::Layer<S> for CountConnections {
    type Service = Counted<S>;

    fn layer(&self, inner: S) -> Counted<S> {
        Counted {
            inner,
            opened: self.0.clone(),
        }
    }
}

#[derive(Clone)]
struct Counted<S> {
    inner: S,
    opened: Arc<AtomicUsize>,
}

impl<S, R> tower_service::Service<R> for Counted<S>
where
    S: tower_service::Service<R>,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = S::Future;

    fn poll_ready(&mut self, cx: &mut TaskContext<'_>) -> Poll<Result<(), S::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: R) -> S::Future {
        self.opened.fetch_add(1, Ordering::Relaxed);
        self.inner.call(request)
    }
}

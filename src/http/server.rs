//! The daemon's transport: a hand-written accept loop over hyper's HTTP/1.1 connections, so
//! that each connection is bounded ([`crate::startup`] builds it from the settings and drives
//! its shutdown):
//!
//! * **Connections.** At most [`Transport::max_connections`] are served at once. Past the cap a
//!   connection is accepted and answered at once with `503` (problem+json, `Retry-After`,
//!   `Connection: close`) by a short task of its own (at most [`MAX_REFUSING`] of them; beyond,
//!   the connection is closed without a word); the accept loop itself never waits for a slot.
//! * **Headers.** A request's head must arrive within [`Transport::header_timeout`], counted from
//!   the connection's opening for its first request and from the first byte of every later one;
//!   a client that trickles its headers (slowloris) is disconnected when it runs out.
//! * **Idle keep-alive.** A connection that sits with no request between two requests longer
//!   than [`Transport::idle_timeout`] is closed.
//! * **Bodies.** A request body must have arrived in full within [`Transport::body_timeout`] of
//!   the request's head (tower-http's `DeadlineBody`: a total deadline, so a body trickled a
//!   byte at a time cannot hold the request open either); past it the request answers `408`
//!   (problem+json) and the connection is closed.
//!
//! hyper's own `header_read_timeout` is not used: in hyper 1.x its timer also runs while the
//! connection idles between requests, so it cannot tell the two limits apart. A small watchdog
//! per connection does both instead (see [`Activity`]).
//!
//! Accept errors (for instance `EMFILE`, out of file descriptors) are logged and the loop
//! sleeps [`ACCEPT_BACKOFF`] before the next accept instead of spinning.
//!
//! Written by hand rather than with `axum::serve`, which has no header, idle or connection
//! limits, and hyper-util's `auto` server, whose header timer also runs between requests.

use std::convert::Infallible;
use std::net::SocketAddr;
use std::pin::Pin;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::Duration;

use axum::Router;
use axum::body::{Body, Bytes, HttpBody};
use axum::http::{HeaderValue, Request, Response, StatusCode, header};
use axum::response::IntoResponse;
use http_body::{Frame, SizeHint};
use hyper::body::Incoming;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::server::graceful::GracefulShutdown;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{Notify, Semaphore};
use tokio::task::JoinSet;
use tokio::time::Instant;
use tower_http::timeout::{DeadlineBody, TimeoutError};
use tower_service::Service;

use crate::http::ApiError;

/// Connections over the cap being answered `503` at once; past this they are closed unanswered.
pub const MAX_REFUSING: usize = 64;
/// Pause after an accept error that is not one connection's own (e.g. `EMFILE`).
pub const ACCEPT_BACKOFF: Duration = Duration::from_millis(100);
/// `Retry-After` of the over-capacity answer, in seconds.
const REFUSED_RETRY_AFTER: u32 = 1;

/// The transport's share of the daemon's settings.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Transport {
    pub(crate) header_timeout: Duration,
    pub(crate) body_timeout: Duration,
    pub(crate) idle_timeout: Duration,
    pub(crate) max_connections: usize,
    pub(crate) shutdown_grace: Duration,
}

pub(crate) struct Server {
    app: Router,
    transport: Transport,
    /// One permit per connection served.
    permits: Arc<Semaphore>,
    /// One permit per over-capacity connection being answered 503.
    refusing: Arc<Semaphore>,
    /// Connections being served (their tasks running).
    open: Arc<AtomicUsize>,
    /// Connections refused so far (logged at 1, 2, 4, 8, ... and every 1000th).
    refused: AtomicUsize,
}

/// The server once its accept loop has stopped: the connections still running.
pub(crate) struct Stopping {
    tasks: JoinSet<()>,
    graceful: GracefulShutdown,
    open: Arc<AtomicUsize>,
}

impl Stopping {
    pub(crate) fn open(&self) -> usize {
        self.open.load(Ordering::SeqCst)
    }

    /// Asks every connection to finish and waits for them until `until`; then cuts those still
    /// open. Returns how many were cut.
    pub(crate) async fn drain(self, until: Instant) -> usize {
        let Stopping {
            mut tasks,
            graceful,
            open,
        } = self;
        let all_done = async {
            graceful.shutdown().await;
            while tasks.join_next().await.is_some() {}
        };
        if tokio::time::timeout_at(until, all_done).await.is_ok() {
            return 0;
        }
        let cut = open.load(Ordering::SeqCst);
        tasks.shutdown().await;
        cut
    }
}

impl Server {
    pub(crate) fn new(app: Router, transport: Transport) -> Self {
        Server {
            app,
            transport,
            permits: Arc::new(Semaphore::new(transport.max_connections)),
            refusing: Arc::new(Semaphore::new(MAX_REFUSING)),
            open: Arc::default(),
            refused: AtomicUsize::new(0),
        }
    }

    /// Accepts connections until `shutdown` resolves.
    pub(crate) async fn serve<F>(self, listener: TcpListener, shutdown: F) -> Stopping
    where
        F: std::future::Future<Output = ()> + Send + 'static,
    {
        let mut tasks = JoinSet::new();
        let graceful = GracefulShutdown::new();
        let mut shutdown = std::pin::pin!(shutdown);
        loop {
            tokio::select! {
                biased;
                () = &mut shutdown => break,
                // Reap finished connection tasks so the set does not grow.
                Some(_) = tasks.join_next(), if !tasks.is_empty() => {}
                accepted = listener.accept() => match accepted {
                    Ok((stream, peer)) => self.admit(&mut tasks, &graceful, stream, peer),
                    Err(err) if is_connection_error(&err) => {
                        tracing::debug!(error = %err, "accept: connection error");
                    }
                    Err(err) => {
                        tracing::error!(error = %err, "accept failed; pausing");
                        tokio::time::sleep(ACCEPT_BACKOFF).await;
                    }
                },
            }
        }
        drop(listener);
        Stopping {
            tasks,
            graceful,
            open: self.open,
        }
    }

    fn admit(
        &self,
        tasks: &mut JoinSet<()>,
        graceful: &GracefulShutdown,
        stream: TcpStream,
        peer: SocketAddr,
    ) {
        let Ok(permit) = self.permits.clone().try_acquire_owned() else {
            match self.refusing.clone().try_acquire_owned() {
                Ok(refusing) => {
                    let n = self.refused.fetch_add(1, Ordering::Relaxed);
                    if n.is_power_of_two() || n.is_multiple_of(1000) {
                        tracing::warn!(%peer, max = self.transport.max_connections, refused = n + 1, "too many connections: answering 503");
                    }
                    tasks.spawn(async move {
                        refuse(stream).await;
                        drop(refusing);
                    });
                }
                Err(_) => {
                    tracing::debug!(%peer, "too many connections: closing at once");
                    drop(stream);
                }
            }
            return;
        };
        let _ = stream.set_nodelay(true);
        let open = Open::new(&self.open);
        let activity = Arc::new(Activity::new(
            self.transport.header_timeout,
            self.transport.idle_timeout,
        ));
        let io = TokioIo::new(Watched {
            inner: stream,
            activity: activity.clone(),
        });
        let service = Connection {
            app: self.app.clone(),
            activity: activity.clone(),
            body_timeout: self.transport.body_timeout,
        };
        let mut builder = hyper::server::conn::http1::Builder::new();
        // Room for the largest request the router accepts (a target of `MAX_URI` and headers
        // of `MAX_HEADERS`), so that the router answers oversized ones with problem+json.
        builder
            .timer(TokioTimer::new())
            .header_read_timeout(None)
            .max_buf_size(super::guard::MAX_URI + super::guard::MAX_HEADERS + (64 << 10))
            .max_headers(1000)
            .keep_alive(true);
        let conn = graceful.watch(builder.serve_connection(io, service));
        tasks.spawn(async move {
            let _permit = permit;
            let _open = open;
            tokio::select! {
                result = conn => {
                    if let Err(err) = result {
                        tracing::debug!(%peer, error = %err, "connection ended with an error");
                    }
                }
                reason = activity.expired() => {
                    tracing::debug!(%peer, reason, "connection closed");
                }
            }
        });
    }
}

/// Counts a connection being served while it lives.
struct Open(Arc<AtomicUsize>);

impl Open {
    fn new(counter: &Arc<AtomicUsize>) -> Self {
        counter.fetch_add(1, Ordering::SeqCst);
        Open(counter.clone())
    }
}

impl Drop for Open {
    fn drop(&mut self) {
        self.0.fetch_sub(1, Ordering::SeqCst);
    }
}

/// Errors of one connection (it went away before it was accepted), not of the listener.
fn is_connection_error(err: &std::io::Error) -> bool {
    matches!(
        err.kind(),
        std::io::ErrorKind::ConnectionRefused
            | std::io::ErrorKind::ConnectionAborted
            | std::io::ErrorKind::ConnectionReset
    )
}

/// The over-capacity answer.
fn refused_response() -> Vec<u8> {
    let body = serde_json::json!({
        "type": "/problems/too-many-connections",
        "title": "Service Unavailable",
        "status": 503,
        "detail": "the server has too many open connections; retry later",
    })
    .to_string();
    format!(
        "HTTP/1.1 503 Service Unavailable\r\ncontent-type: application/problem+json\r\nretry-after: {REFUSED_RETRY_AFTER}\r\nconnection: close\r\ncontent-length: {}\r\n\r\n{body}",
        body.len()
    )
    .into_bytes()
}

/// Answers 503 and closes, in at most about a second whatever the client does. What the client
/// sent is read (and dropped) for a moment after the answer, so that closing with unread data
/// does not reset the connection before the client has read the answer.
async fn refuse(mut stream: TcpStream) {
    let answer = async {
        stream.write_all(&refused_response()).await?;
        stream.flush().await?;
        stream.shutdown().await?;
        let mut sink = [0u8; 4096];
        let mut total = 0usize;
        while total < 1 << 16 {
            match stream.read(&mut sink).await? {
                0 => break,
                n => total += n,
            }
        }
        Ok::<_, std::io::Error>(())
    };
    let _ = tokio::time::timeout(Duration::from_millis(1000), answer).await;
}

// ---------------------------------------------------------------------------------------------
// Per-connection limits.

/// Where a connection stands, for its header and idle limits.
#[derive(Debug, Clone, Copy)]
enum Phase {
    /// Waiting for a request's head, which must be complete by then.
    Head(Instant),
    /// A request is being handled (its body is bounded by the body limit, its handling by the
    /// router's timeout).
    Busy,
    /// Between requests, to be closed by then.
    Idle(Instant),
}

#[derive(Debug)]
struct ActivityState {
    phase: Phase,
    in_flight: usize,
}

/// A connection's phase, updated by its reads (a byte after idling starts a head) and by its
/// requests (their start and the end of their handling), and watched by [`Activity::expired`].
#[derive(Debug)]
struct Activity {
    state: Mutex<ActivityState>,
    changed: Notify,
    header_timeout: Duration,
    idle_timeout: Duration,
}

impl Activity {
    /// A new connection: its first request's head is due within the header timeout.
    fn new(header_timeout: Duration, idle_timeout: Duration) -> Self {
        Activity {
            state: Mutex::new(ActivityState {
                phase: Phase::Head(Instant::now() + header_timeout),
                in_flight: 0,
            }),
            changed: Notify::new(),
            header_timeout,
            idle_timeout,
        }
    }

    fn update(&self, f: impl FnOnce(&mut ActivityState) -> bool) {
        let changed = f(&mut self.state.lock().expect("activity lock"));
        if changed {
            self.changed.notify_one();
        }
    }

    /// Bytes arrived.
    fn read(&self) {
        let timeout = self.header_timeout;
        self.update(|s| match s.phase {
            Phase::Idle(_) => {
                s.phase = Phase::Head(Instant::now() + timeout);
                true
            }
            _ => false,
        });
    }

    /// A request's head has been parsed; its handling starts.
    fn begin(self: &Arc<Self>) -> Handling {
        self.update(|s| {
            s.in_flight += 1;
            s.phase = Phase::Busy;
            true
        });
        Handling(self.clone())
    }

    fn end(&self) {
        let timeout = self.idle_timeout;
        self.update(|s| {
            s.in_flight = s.in_flight.saturating_sub(1);
            if s.in_flight == 0 {
                s.phase = Phase::Idle(Instant::now() + timeout);
            }
            true
        });
    }

    /// Resolves when the connection has run past its header or idle limit; says which.
    async fn expired(&self) -> &'static str {
        loop {
            let changed = self.changed.notified();
            let phase = self.state.lock().expect("activity lock").phase;
            let (due, reason) = match phase {
                Phase::Busy => {
                    changed.await;
                    continue;
                }
                Phase::Head(due) => (due, "header timeout"),
                Phase::Idle(due) => (due, "idle timeout"),
            };
            if Instant::now() >= due {
                return reason;
            }
            tokio::select! {
                () = tokio::time::sleep_until(due) => {}
                () = changed => {}
            }
        }
    }
}

/// A request being handled; its end is recorded when dropped (answered, or abandoned).
struct Handling(Arc<Activity>);

impl Drop for Handling {
    fn drop(&mut self) {
        self.0.end();
    }
}

/// The connection's socket, reporting its reads to the connection's [`Activity`].
struct Watched {
    inner: TcpStream,
    activity: Arc<Activity>,
}

impl AsyncRead for Watched {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        let before = buf.filled().len();
        let polled = Pin::new(&mut self.inner).poll_read(cx, buf);
        if matches!(polled, Poll::Ready(Ok(()))) && buf.filled().len() > before {
            self.activity.read();
        }
        polled
    }
}

impl AsyncWrite for Watched {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[std::io::IoSlice<'_>],
    ) -> Poll<std::io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }
}

/// The router as one connection's hyper service: records each request's handling, bounds its
/// body, and turns a body that ran past its deadline into a 408.
#[derive(Clone)]
struct Connection {
    app: Router,
    activity: Arc<Activity>,
    body_timeout: Duration,
}

impl hyper::service::Service<Request<Incoming>> for Connection {
    type Response = Response<Body>;
    type Error = Infallible;
    type Future = Pin<Box<dyn Future<Output = Result<Response<Body>, Infallible>> + Send>>;

    fn call(&self, request: Request<Incoming>) -> Self::Future {
        let handling = self.activity.begin();
        let late = Arc::new(AtomicBool::new(false));
        let body_timeout = self.body_timeout;
        let request = request.map(|body| TimedBody {
            inner: Box::pin(DeadlineBody::new(body_timeout, body)),
            late: late.clone(),
        });
        let mut app = self.app.clone();
        Box::pin(async move {
            let response = app.call(request).await?;
            drop(handling);
            if late.load(Ordering::SeqCst) {
                let mut response = ApiError::status(
                    StatusCode::REQUEST_TIMEOUT,
                    "request-timeout",
                    format!(
                        "the request body did not arrive within {} s",
                        body_timeout.as_secs_f64()
                    ),
                )
                .into_response();
                response
                    .headers_mut()
                    .insert(header::CONNECTION, HeaderValue::from_static("close"));
                return Ok(response);
            }
            Ok(response)
        })
    }
}

/// A request body under its deadline, noting when it ran past it.
struct TimedBody {
    inner: Pin<Box<DeadlineBody<Incoming>>>,
    late: Arc<AtomicBool>,
}

impl HttpBody for TimedBody {
    type Data = Bytes;
    type Error = Box<dyn std::error::Error + Send + Sync>;

    fn poll_frame(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
    ) -> Poll<Option<Result<Frame<Bytes>, Self::Error>>> {
        let polled = self.inner.as_mut().poll_frame(cx);
        if let Poll::Ready(Some(Err(err))) = &polled
            && err.is::<TimeoutError>()
        {
            self.late.store(true, Ordering::SeqCst);
        }
        polled
    }

    fn is_end_stream(&self) -> bool {
        self.inner.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.inner.size_hint()
    }
}

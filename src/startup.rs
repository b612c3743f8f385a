//! Building and running the daemon: bind the listener, open the store, serve until a signal.
//!
//! `Application::build` binds its own listener, so tests can ask for port 0 and read the port
//! back; `run_until_stopped` serves until Ctrl-C or SIGTERM.
//!
//! The transport is a hand-written accept loop over hyper's HTTP/1.1 connections, so that each
//! connection is bounded:
//!
//! * **Connections.** At most [`Settings::max_connections`] are served at once. Past the cap a
//!   connection is accepted and answered at once with `503` (problem+json, `Retry-After`,
//!   `Connection: close`) by a short task of its own (at most [`MAX_REFUSING`] of them; beyond,
//!   the connection is closed without a word); the accept loop itself never waits for a slot.
//! * **Headers.** A request's head must arrive within [`Settings::header_timeout`], counted from
//!   the connection's opening for its first request and from the first byte of every later one;
//!   a client that trickles its headers (slowloris) is disconnected when it runs out.
//! * **Idle keep-alive.** A connection that sits with no request between two requests longer
//!   than [`Settings::idle_timeout`] is closed.
//! * **Bodies.** A request body must have arrived in full within [`Settings::body_timeout`] of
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
//! **Shutdown.** When the shutdown future resolves the listener is closed, every engine job is
//! cancelled ([`Missions::shutdown`](crate::service::Missions::shutdown): their requests answer
//! 503 within ~100 ms), and every open connection is asked to finish its request in flight and
//! close (hyper's graceful shutdown). Whatever happens, the daemon is done within
//! [`Settings::shutdown_grace`]: connections still open when the drain's share of it is over
//! are cut, then the store is closed (which checkpoints the WAL) in what remains.

use std::convert::Infallible;
use std::net::SocketAddr;
use std::path::PathBuf;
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

use crate::http::{ApiError, AppState, HostPolicy, router};
use crate::service::Limits;
use crate::store::Store;

/// Default of [`Settings::header_timeout`].
pub const DEFAULT_HEADER_TIMEOUT: Duration = Duration::from_secs(10);
/// Default of [`Settings::body_timeout`].
pub const DEFAULT_BODY_TIMEOUT: Duration = Duration::from_secs(30);
/// Default of [`Settings::idle_timeout`].
pub const DEFAULT_IDLE_TIMEOUT: Duration = Duration::from_secs(60);
/// Default of [`Settings::max_connections`].
pub const DEFAULT_MAX_CONNECTIONS: usize = 1024;
/// Default of [`Settings::suggest_timeout`].
pub const DEFAULT_SUGGEST_TIMEOUT: Duration = Duration::from_secs(30);
/// Default of [`Settings::shutdown_grace`].
pub const DEFAULT_SHUTDOWN_GRACE: Duration = Duration::from_secs(10);

/// Connections over the cap being answered `503` at once; past this they are closed unanswered.
pub const MAX_REFUSING: usize = 64;
/// Pause after an accept error that is not one connection's own (e.g. `EMFILE`).
pub const ACCEPT_BACKOFF: Duration = Duration::from_millis(100);
/// Part of the shutdown grace left for the process to exit once the store is closed.
pub const EXIT_MARGIN: Duration = Duration::from_millis(250);
/// `Retry-After` of the over-capacity answer, in seconds.
const REFUSED_RETRY_AFTER: u32 = 1;

/// What the daemon needs to start.
#[derive(Debug, Clone)]
pub struct Settings {
    pub addr: SocketAddr,
    pub db: PathBuf,
    /// Longest a request's head may take to arrive (from the connection's opening, or from the
    /// first byte of a later request on a kept-alive connection).
    pub header_timeout: Duration,
    /// Longest a request's body may take to arrive in full, from its head; past it, 408.
    pub body_timeout: Duration,
    /// Longest a kept-alive connection may sit idle between two requests.
    pub idle_timeout: Duration,
    /// Most connections served at once; past it new ones are answered 503 and closed.
    pub max_connections: usize,
    /// Longest one engine job (a suggestion, a refit) may run ([`Limits::engine_timeout`]).
    pub suggest_timeout: Duration,
    /// Longest the daemon takes to stop after the shutdown signal, whatever is in flight.
    pub shutdown_grace: Duration,
    /// Host names served besides the loopback names and the bound address ([`HostPolicy`]).
    pub allowed_hosts: Vec<String>,
}

impl Settings {
    /// Settings with every limit at its default.
    pub fn new(addr: SocketAddr, db: PathBuf) -> Self {
        Settings {
            addr,
            db,
            header_timeout: DEFAULT_HEADER_TIMEOUT,
            body_timeout: DEFAULT_BODY_TIMEOUT,
            idle_timeout: DEFAULT_IDLE_TIMEOUT,
            max_connections: DEFAULT_MAX_CONNECTIONS,
            suggest_timeout: DEFAULT_SUGGEST_TIMEOUT,
            shutdown_grace: DEFAULT_SHUTDOWN_GRACE,
            allowed_hosts: Vec::new(),
        }
    }
}

impl Default for Settings {
    /// `127.0.0.1:8080`, `cocoa.db`, the default limits.
    fn default() -> Self {
        Settings::new(
            SocketAddr::from(([127, 0, 0, 1], 8080)),
            PathBuf::from("cocoa.db"),
        )
    }
}

/// The transport's share of [`Settings`].
#[derive(Debug, Clone, Copy)]
struct Transport {
    header_timeout: Duration,
    body_timeout: Duration,
    idle_timeout: Duration,
    max_connections: usize,
    shutdown_grace: Duration,
}

/// A daemon bound to its address with its database open.
pub struct Application {
    listener: TcpListener,
    store: Store,
    transport: Transport,
    limits: Limits,
    hosts: HostPolicy,
}

impl Application {
    pub async fn build(settings: &Settings) -> anyhow::Result<Self> {
        anyhow::ensure!(
            settings.max_connections >= 1,
            "max connections must be at least 1"
        );
        for (name, d) in [
            ("header timeout", settings.header_timeout),
            ("body timeout", settings.body_timeout),
            ("idle timeout", settings.idle_timeout),
            ("suggest timeout", settings.suggest_timeout),
        ] {
            anyhow::ensure!(!d.is_zero(), "{name} must be positive");
        }
        let store = Store::open(&settings.db).await?;
        let listener = TcpListener::bind(settings.addr)
            .await
            .map_err(|e| anyhow::anyhow!("cannot listen on {}: {e}", settings.addr))?;
        let listener_addr = listener.local_addr().ok();
        Ok(Application {
            listener,
            store,
            transport: Transport {
                header_timeout: settings.header_timeout,
                body_timeout: settings.body_timeout,
                idle_timeout: settings.idle_timeout,
                max_connections: settings.max_connections,
                shutdown_grace: settings.shutdown_grace,
            },
            limits: Limits {
                engine_timeout: settings.suggest_timeout,
            },
            hosts: HostPolicy::new(listener_addr, &settings.allowed_hosts),
        })
    }

    /// The address actually bound (useful with port 0).
    pub fn local_addr(&self) -> std::io::Result<SocketAddr> {
        self.listener.local_addr()
    }

    /// Serves until `shutdown` resolves, then stops within the shutdown grace: cancels the
    /// engine jobs, drains the connections (cutting those still open at the end), closes the
    /// store.
    pub async fn run_until<F>(self, shutdown: F) -> anyhow::Result<()>
    where
        F: std::future::Future<Output = ()> + Send + 'static,
    {
        let Application {
            listener,
            store,
            transport,
            limits,
            hosts,
        } = self;
        let state = AppState::with_limits(store.clone(), limits).with_hosts(hosts);
        let missions = state.missions.clone();
        let app = router(state);
        let server = Server::new(app, transport);
        let stop = server.serve(listener, shutdown).await;
        // The accept loop has ended: the signal came. Cancel engine work first, so requests
        // waiting on it answer (503) and their connections can finish.
        let started = Instant::now();
        let deadline = started + transport.shutdown_grace;
        missions.shutdown();
        tracing::info!(
            open_connections = stop.open(),
            engine_jobs_running = missions.engine_jobs_running(),
            grace_s = transport.shutdown_grace.as_secs_f64(),
            "stopped accepting; engine jobs cancelled; draining connections"
        );
        // The drain gets most of the grace; closing the store (a WAL checkpoint) the rest, less
        // a margin for the process's own exit (the runtime's teardown).
        let close_share = (transport.shutdown_grace / 4).min(Duration::from_secs(1));
        let cut = stop.drain(deadline - close_share).await;
        if cut == 0 {
            tracing::info!(
                elapsed_ms = started.elapsed().as_millis() as u64,
                "every connection finished"
            );
        } else {
            tracing::warn!(
                cut,
                elapsed_ms = started.elapsed().as_millis() as u64,
                "shutdown grace nearly over: connections cut"
            );
        }
        let close_by =
            (deadline - EXIT_MARGIN.min(close_share / 2)).max(Instant::now() + close_share / 2);
        match tokio::time::timeout_at(close_by, store.close()).await {
            Ok(()) => tracing::info!(
                elapsed_ms = started.elapsed().as_millis() as u64,
                "store closed"
            ),
            Err(_) => tracing::error!(
                elapsed_ms = started.elapsed().as_millis() as u64,
                "the store did not close within the shutdown grace"
            ),
        }
        Ok(())
    }

    /// Serves until Ctrl-C or SIGTERM.
    pub async fn run_until_stopped(self) -> anyhow::Result<()> {
        self.run_until(shutdown_signal()).await
    }
}

/// Resolves on Ctrl-C or (on Unix) SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = async {
        if let Err(err) = tokio::signal::ctrl_c().await {
            tracing::error!(error = %err, "cannot listen for Ctrl-C");
            std::future::pending::<()>().await;
        }
    };
    #[cfg(unix)]
    let terminate = async {
        match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(mut sig) => {
                sig.recv().await;
            }
            Err(err) => {
                tracing::error!(error = %err, "cannot listen for SIGTERM");
                std::future::pending::<()>().await;
            }
        }
    };
    #[cfg(not(unix))]
    let terminate = std::future::pending::<()>();
    tokio::select! {
        () = ctrl_c => {},
        () = terminate => {},
    }
    tracing::info!("shutdown signal received");
}

// ---------------------------------------------------------------------------------------------
// The accept loop.

struct Server {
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
struct Stopping {
    tasks: JoinSet<()>,
    graceful: GracefulShutdown,
    open: Arc<AtomicUsize>,
}

impl Stopping {
    fn open(&self) -> usize {
        self.open.load(Ordering::SeqCst)
    }

    /// Asks every connection to finish and waits for them until `until`; then cuts those still
    /// open. Returns how many were cut.
    async fn drain(self, until: Instant) -> usize {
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
    fn new(app: Router, transport: Transport) -> Self {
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
    async fn serve<F>(self, listener: TcpListener, shutdown: F) -> Stopping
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
        builder
            .timer(TokioTimer::new())
            .header_read_timeout(None)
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

//! Part C of `cocoa-bench http`: does polling from open dashboards slow ask/observe?
//!
//! A paper-size `cmtab` mission is driven to [`WARMUP`] observations, then `N` simulated
//! dashboards are opened on it (each reads every trial and its first heat maps, not measured).
//! Then [`BLOCKS`] blocks of [`BLOCK`] ask/observe cycles are measured, alternately without and
//! with the dashboards polling, in the order U P P U U P P U … (so that the slow growth of the
//! costs with the data weighs on both conditions alike). Besides the medians of each condition
//! it reports the geometric mean over the adjacent pairs (blocks 2k and 2k+1, one of each) of
//! the ratio of their medians, which the drift of the machine's other load disturbs less. The cycles are paced, one every
//! [`PACE`] (a cycle takes well under that at 400 observations): a block then spans several
//! dashboard periods and model refreshes without adding thousands of observations. Each cycle is
//! measured as in part A: client latency of the ask and of the observation, handler times and
//! engine time from `/metrics` (only the measuring client posts, so each difference is its own).
//!
//! A dashboard does what the mission page the daemon serves (`/dashboard/app.js`) does, with
//! the paths, heat-map grid, rounding and model period of that script's polling definition
//! (see [`super::page`]), every [`POLL`] (twice the page's load when the page waits 2 s): the
//! mission; when the revision moved, the trials changed since its cursor (paged by `after`);
//! the heat maps when the completed count changed and the last ones are older than the page's
//! model period (one model request per task, in turn, on its own connection while the page
//! keeps polling, a grid over the first two traits with the others at the best trial's
//! aggregate, numbers written as the page writes them); and, in addition, the missions list. The next poll starts a period after the last one ended, as with the
//! page's `setTimeout`. The dashboards start staggered over one period, run on a thread and
//! runtime of their own (a browser is not the daemon's executor), and between polled stretches
//! (two adjacent polled blocks) they pause: the unpolled blocks start only when no dashboard
//! request is in flight, and for the dashboards time stands still while paused (their heat
//! maps are refreshed when they would have been had the polling gone on), so the polled
//! blocks see steady polling rather than a burst of refreshes at every resumption.

use std::sync::Mutex;

use tokio::sync::watch;

use super::page::{Polling, js_number};
use super::*;

/// The dashboards' poll period (the requirement: every second).
const POLL: Duration = Duration::from_secs(1);
/// One measured cycle starts every `PACE`.
const PACE: Duration = Duration::from_millis(200);
/// Cycles per block (a block spans four dashboard periods).
const BLOCK: usize = 20;
/// Blocks, half of them polled.
const BLOCKS: usize = 24;
/// Longest wait for the dashboards to open or to pause.
const PATIENCE: Duration = Duration::from_secs(120);

/// Whether block `b` runs with the dashboards polling: U P P U, repeated.
fn polled(b: usize) -> bool {
    matches!(b % 4, 1 | 2)
}

// ---------------------------------------------------------------------------------------------
// The page's requests.

/// What a dashboard keeps of a trial.
struct SeenTrial {
    completed_total: Option<f64>,
    aggregate: Vec<Vec<f64>>,
}

/// The `model` requests of one heat-map refresh (one per task) and the page's key of it.
fn model_requests(
    polling: &Polling,
    id: i64,
    mission: &Value,
    trials: &BTreeMap<i64, SeenTrial>,
) -> anyhow::Result<(String, Vec<String>)> {
    let traits = mission["traits"].as_array().map_or(0, Vec::len);
    let tasks: Vec<&str> = mission["tasks"]
        .as_array()
        .map(|t| t.iter().filter_map(Value::as_str).collect())
        .unwrap_or_default();
    let mut totals = vec![0.0; traits];
    for s in mission["team"]["species"].as_array().into_iter().flatten() {
        let count = s["count"].as_f64().unwrap_or(0.0);
        for (k, t) in s["traits"].as_array().into_iter().flatten().enumerate() {
            if k < traits {
                totals[k] += count * t.as_f64().unwrap_or(0.0);
            }
        }
    }
    let active: Vec<usize> = (0..traits).filter(|&k| totals[k] > 0.0).collect();
    let (xi, yi) = match active.len() {
        0 => (None, None),
        n => (Some(active[0]), Some(active[1.min(n - 1)])),
    };
    let key = format!(
        "{}:{}:{}:{}",
        mission["team"]["version"],
        mission["trials_completed"],
        xi.map_or(String::new(), |x| x.to_string()),
        yi.map_or(String::new(), |y| y.to_string()),
    );
    // The best completed trial (the first of equals), else the latest.
    let mut reference: Option<&SeenTrial> = None;
    let mut best = f64::NEG_INFINITY;
    for t in trials.values() {
        if let Some(total) = t.completed_total
            && (reference.is_none() || total > best)
        {
            best = total;
            reference = Some(t);
        }
    }
    if reference.is_none() {
        reference = trials.values().next_back();
    }
    let heat = match (xi, yi) {
        (Some(x), Some(y)) if x != y => Some((x, y)),
        _ => None,
    };
    let paths: Vec<String> = tasks
        .iter()
        .enumerate()
        .map(|(m, task)| {
            let mut points = Vec::new();
            if let Some((x, y)) = heat {
                let fixed: Vec<f64> = (0..traits)
                    .map(|k| {
                        reference
                            .and_then(|r| r.aggregate.get(m))
                            .and_then(|a| a.get(k))
                            .copied()
                            .unwrap_or(totals[k] / 2.0)
                    })
                    .collect();
                let grid = polling.grid;
                for j in 0..grid {
                    for i in 0..grid {
                        let mut p = fixed.clone();
                        p[x] = totals[x] * i as f64 / (grid - 1) as f64;
                        p[y] = totals[y] * j as f64 / (grid - 1) as f64;
                        let p: Vec<String> =
                            p.iter().map(|&v| js_number(polling.round(v))).collect();
                        points.push(format!("[{}]", p.join(",")));
                    }
                }
            }
            let points = format!("[{}]", points.join(","));
            polling.path(
                "model",
                &[("id", &id.to_string()), ("points", &points), ("task", task)],
                &[],
            )
        })
        .collect::<anyhow::Result<_>>()?;
    Ok((key, paths))
}

// ---------------------------------------------------------------------------------------------
// The dashboards.

/// Dashboard requests, shared by every dashboard; the measuring side takes it between phases.
#[derive(Default)]
struct Log {
    /// Client latencies in seconds by endpoint: `mission`, `trials`, `model`, `missions`.
    latency: BTreeMap<&'static str, Vec<f64>>,
    errors: BTreeMap<String, usize>,
    kept: Vec<String>,
    bytes: usize,
}

impl Log {
    fn requests(&self) -> usize {
        self.latency.values().map(Vec::len).sum::<usize>() + self.errors.values().sum::<usize>()
    }
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
enum Control {
    Pause,
    Run,
    Stop,
}

#[derive(Clone)]
struct Shared {
    control: watch::Receiver<Control>,
    /// Dashboards with no request in flight and waiting to run.
    paused: Arc<watch::Sender<usize>>,
    /// Dashboards that have read every trial and drawn their first heat maps.
    opened: Arc<watch::Sender<usize>>,
    log: Arc<Mutex<Log>>,
    /// What the page polls.
    polling: Arc<Polling>,
}

impl Shared {
    /// One of the page's paths; a path the definition cannot fill is logged as an error.
    fn path(
        &self,
        name: &'static str,
        vars: &[(&str, &str)],
        optional: &[(&str, Option<&str>)],
    ) -> Option<String> {
        match self.polling.path(name, vars, optional) {
            Ok(path) => Some(path),
            Err(e) => {
                self.record(name, 0.0, &Err(e));
                None
            }
        }
    }

    fn record(&self, what: &'static str, seconds: f64, answer: &anyhow::Result<Answer>) {
        let mut log = self.log.lock().expect("log lock");
        match answer {
            Ok(a) if a.ok() => {
                log.bytes += a.body.len();
                log.latency.entry(what).or_default().push(seconds);
            }
            Ok(a) => {
                let key = format!("{what} {}", a.status);
                *log.errors.entry(key.clone()).or_default() += 1;
                if log.kept.len() < KEPT_ERRORS {
                    log.kept.push(format!("{key}: {}", a.text()));
                }
            }
            Err(e) => {
                let key = format!("{what} transport");
                *log.errors.entry(key.clone()).or_default() += 1;
                if log.kept.len() < KEPT_ERRORS {
                    log.kept.push(format!("{key}: {e:#}"));
                }
            }
        }
    }
}

/// One timed GET, logged; the body as JSON when the answer is a success.
async fn get_json(
    client: &mut Client,
    shared: &Shared,
    what: &'static str,
    path: &str,
) -> Option<Value> {
    let start = Instant::now();
    let answer = client.get(path).await;
    shared.record(what, start.elapsed().as_secs_f64(), &answer);
    answer.ok().filter(Answer::ok).and_then(|a| a.json().ok())
}

/// A finished heat-map refresh: its connection back, and when it completed if it succeeded.
type Refresh = tokio::task::JoinHandle<(Client, Option<Instant>)>;

struct Dashboard {
    id: i64,
    shared: Shared,
    page: Client,
    /// The connection of the heat-map refreshes, while none runs.
    model_client: Option<Client>,
    refresh: Option<(Refresh, String)>,
    revision: Option<i64>,
    trials: BTreeMap<i64, SeenTrial>,
    model_key: Option<String>,
    model_at: Option<Instant>,
    opened: bool,
}

impl Dashboard {
    /// Reads every page of the trials changed since revision `since` (`None`: every trial)
    /// into `trials`; returns the revision of the first.
    async fn read_trials(&mut self, since: Option<i64>) -> Option<i64> {
        let mut after: Option<i64> = None;
        let mut revision = None;
        let id = self.id.to_string();
        let since = since.map(|r| r.to_string());
        loop {
            let after_text = after.map(|a| a.to_string());
            let path = self.shared.path(
                "trials",
                &[("id", &id)],
                &[
                    ("since_revision", since.as_deref()),
                    ("after", after_text.as_deref()),
                ],
            )?;
            let page = get_json(&mut self.page, &self.shared, "trials", &path).await?;
            if revision.is_none() {
                revision = page["revision"].as_i64();
            }
            for t in page["trials"].as_array().into_iter().flatten() {
                let Some(number) = t["number"].as_i64() else {
                    continue;
                };
                let completed_total = (t["status"] == "completed")
                    .then(|| t["total"].as_f64())
                    .flatten();
                let aggregate = serde_json::from_value(t["aggregate"].clone()).unwrap_or_default();
                self.trials.insert(
                    number,
                    SeenTrial {
                        completed_total,
                        aggregate,
                    },
                );
            }
            match page["next_after"].as_i64() {
                Some(a) => after = Some(a),
                None => return revision,
            }
        }
    }

    /// Takes back a finished refresh.
    async fn reap(&mut self, wait: bool) {
        let done = match &self.refresh {
            Some((handle, _)) => wait || handle.is_finished(),
            None => false,
        };
        if !done {
            return;
        }
        let (handle, key) = self.refresh.take().expect("a refresh");
        match handle.await {
            Ok((client, finished)) => {
                self.model_client = Some(client);
                if let Some(at) = finished {
                    self.model_at = Some(at);
                    self.model_key = Some(key);
                    if !self.opened {
                        self.opened = true;
                        self.shared.opened.send_modify(|n| *n += 1);
                    }
                }
            }
            Err(_) => self.model_client = Some(Client::new(self.page.addr)),
        }
    }

    /// The page's `refreshModel(state, gen, false)`: started, not awaited.
    fn refresh_model(&mut self, mission: &Value) {
        if self.refresh.is_some() {
            return;
        }
        let (key, paths) =
            match model_requests(&self.shared.polling, self.id, mission, &self.trials) {
                Ok(requests) => requests,
                Err(e) => {
                    self.shared.record("model", 0.0, &Err(e));
                    return;
                }
            };
        if self.model_key.as_deref() == Some(key.as_str()) {
            return;
        }
        if self
            .model_at
            .is_some_and(|at| at.elapsed() < self.shared.polling.model_min())
        {
            return;
        }
        let mut client = self
            .model_client
            .take()
            .unwrap_or_else(|| Client::new(self.page.addr));
        let shared = self.shared.clone();
        let handle = tokio::spawn(async move {
            for path in &paths {
                if get_json(&mut client, &shared, "model", path)
                    .await
                    .is_none()
                {
                    return (client, None);
                }
            }
            (client, Some(Instant::now()))
        });
        self.refresh = Some((handle, key));
    }

    /// One poll of the mission page, then the missions list.
    async fn poll(&mut self) {
        self.reap(false).await;
        let Some(path) = self
            .shared
            .path("mission", &[("id", &self.id.to_string())], &[])
        else {
            return;
        };
        if let Some(mission) = get_json(&mut self.page, &self.shared, "mission", &path).await {
            let now = mission["revision"].as_i64();
            let fresh = match self.revision {
                None => Some(self.read_trials(None).await.or(now)),
                Some(r) if now != Some(r) => Some(self.read_trials(Some(r)).await.or(Some(r))),
                Some(_) => None,
            };
            if let Some(revision) = fresh {
                self.revision = revision;
            }
            self.refresh_model(&mission);
        }
        if let Some(path) = self.shared.path("missions", &[], &[("after", None)]) {
            get_json(&mut self.page, &self.shared, "missions", &path).await;
        }
    }
}

/// Sleeps `d` unless the dashboards are told to stop running first; true if it slept.
async fn sleep_running(control: &mut watch::Receiver<Control>, d: Duration) -> bool {
    tokio::select! {
        () = tokio::time::sleep(d) => true,
        _ = control.wait_for(|c| *c != Control::Run) => false,
    }
}

async fn dashboard(i: usize, n: usize, addr: SocketAddr, id: i64, shared: Shared) {
    let mut d = Dashboard {
        id,
        shared: shared.clone(),
        page: Client::new(addr),
        model_client: Some(Client::new(addr)),
        refresh: None,
        revision: None,
        trials: BTreeMap::new(),
        model_key: None,
        model_at: None,
        opened: false,
    };
    let mut control = shared.control.clone();
    let mut paused_at: Option<Instant> = None;
    loop {
        let state = match control.wait_for(|c| *c != Control::Pause).await {
            Ok(c) => *c,
            Err(_) => Control::Stop,
        };
        if state == Control::Stop {
            break;
        }
        shared.paused.send_modify(|p| *p -= 1);
        // Time stands still while paused: the heat maps are as old as when the pause began.
        if let (Some(at), Some(since)) = (d.model_at.as_mut(), paused_at) {
            *at += since.elapsed();
        }
        let offset = POLL.mul_f64(i as f64 / n as f64);
        if sleep_running(&mut control, offset).await {
            loop {
                d.poll().await;
                if !sleep_running(&mut control, POLL).await {
                    break;
                }
            }
        }
        d.reap(true).await;
        paused_at = Some(Instant::now());
        shared.paused.send_modify(|p| *p += 1);
    }
}

/// The dashboards, on a thread and runtime of their own, and their controls.
struct Dashboards {
    n: usize,
    control: watch::Sender<Control>,
    paused: watch::Receiver<usize>,
    opened: watch::Receiver<usize>,
    log: Arc<Mutex<Log>>,
    thread: std::thread::JoinHandle<anyhow::Result<()>>,
}

impl Dashboards {
    fn start(n: usize, addr: SocketAddr, id: i64, polling: Arc<Polling>) -> anyhow::Result<Self> {
        let (control, control_rx) = watch::channel(Control::Pause);
        let (paused_tx, paused) = watch::channel(n);
        let (opened_tx, opened) = watch::channel(0);
        let shared = Shared {
            control: control_rx,
            paused: Arc::new(paused_tx),
            opened: Arc::new(opened_tx),
            log: Arc::new(Mutex::new(Log::default())),
            polling,
        };
        let log = shared.log.clone();
        let thread = std::thread::Builder::new()
            .name("bench-dashboards".into())
            .spawn(move || {
                let runtime = tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()?;
                runtime.block_on(async move {
                    let handles: Vec<_> = (0..n)
                        .map(|i| tokio::spawn(dashboard(i, n, addr, id, shared.clone())))
                        .collect();
                    for h in handles {
                        h.await.context("a dashboard panicked")?;
                    }
                    Ok(())
                })
            })?;
        Ok(Dashboards {
            n,
            control,
            paused,
            opened,
            log,
            thread,
        })
    }

    fn run(&self) {
        self.control.send_replace(Control::Run);
    }

    /// Pauses the dashboards and waits until none has a request in flight.
    async fn pause(&mut self) -> anyhow::Result<()> {
        self.control.send_replace(Control::Pause);
        let n = self.n;
        tokio::time::timeout(PATIENCE, self.paused.wait_for(|&p| p == n))
            .await
            .context("the dashboards did not pause")?
            .context("the dashboards stopped")?;
        Ok(())
    }

    /// Runs the dashboards until each has read the mission and drawn its heat maps once.
    async fn open(&mut self) -> anyhow::Result<()> {
        self.run();
        let n = self.n;
        tokio::time::timeout(PATIENCE, self.opened.wait_for(|&o| o == n))
            .await
            .context("the dashboards did not open within the time")?
            .context("the dashboards stopped")?;
        self.pause().await
    }

    fn requests(&self) -> usize {
        self.log.lock().expect("log lock").requests()
    }

    fn take_log(&self) -> Log {
        std::mem::take(&mut *self.log.lock().expect("log lock"))
    }

    fn stop(self) -> anyhow::Result<()> {
        self.control.send_replace(Control::Stop);
        self.thread
            .join()
            .map_err(|_| anyhow::anyhow!("the dashboards' thread panicked"))?
    }
}

// ---------------------------------------------------------------------------------------------
// The measurement.

/// One measured block.
struct Block {
    polled: bool,
    first_cycle: usize,
    series: Series,
    dashboard_requests: usize,
    seconds: f64,
}

pub(super) struct PartC {
    /// The served page's polling definition.
    polling: Arc<Polling>,
    dashboards: usize,
    warmup_seconds: f64,
    opening: Log,
    opening_seconds: f64,
    blocks: Vec<Block>,
    log: Log,
    /// Server-side (count, summed seconds) of the GET routes over the measured blocks.
    server: BTreeMap<String, (f64, f64)>,
}

fn route_sums(all: &BTreeMap<String, f64>) -> BTreeMap<String, (f64, f64)> {
    let mut out: BTreeMap<String, (f64, f64)> = BTreeMap::new();
    for (key, value) in all {
        let Some(labels) = key.strip_prefix("cocoa_http_request_duration_seconds_") else {
            continue;
        };
        let (kind, labels) = match labels.split_once('{') {
            Some(x) => x,
            None => continue,
        };
        if !labels.starts_with("method=\"GET\"") || labels.contains("/metrics") {
            continue;
        }
        let route = labels
            .split("route=\"")
            .nth(1)
            .and_then(|r| r.split('"').next())
            .unwrap_or("")
            .to_string();
        let entry = out.entry(route).or_default();
        match kind {
            "count" => entry.0 += value,
            "sum" => entry.1 += value,
            _ => {}
        }
    }
    out
}

/// Runs part C on a fresh mission of `problem`, with `n` dashboards (at least one).
pub(super) async fn part_c(
    addr: SocketAddr,
    client: &mut Client,
    metrics: &mut Client,
    problem: &Problem,
    seed: u64,
    n: usize,
) -> anyhow::Result<PartC> {
    let body = mission_body(problem, "cmtab", seed, "bench-http dashboards");
    let id = create_mission(client, &body).await?;
    let warmup = Instant::now();
    for number in 1..=WARMUP {
        strict_cycle(client, problem, id, number as i64).await?;
    }
    let warmup_seconds = warmup.elapsed().as_secs_f64();
    let polling = Arc::new(Polling::served(client).await?);
    let mut dashboards = Dashboards::start(n, addr, id, polling.clone())?;
    let opening = Instant::now();
    let opened = dashboards.open().await;
    let opening_seconds = opening.elapsed().as_secs_f64();
    let measured = match opened {
        Ok(()) => {
            let opening = dashboards.take_log();
            measure(client, metrics, problem, id, &mut dashboards)
                .await
                .map(|(blocks, server)| (opening, blocks, server))
        }
        Err(e) => Err(e),
    };
    let log = dashboards.take_log();
    let stopped = dashboards.stop();
    let (opening, blocks, server) = measured?;
    stopped?;
    Ok(PartC {
        polling,
        dashboards: n,
        warmup_seconds,
        opening,
        opening_seconds,
        blocks,
        log,
        server,
    })
}

type Measured = (Vec<Block>, BTreeMap<String, (f64, f64)>);

async fn measure(
    client: &mut Client,
    metrics: &mut Client,
    problem: &Problem,
    id: i64,
    dashboards: &mut Dashboards,
) -> anyhow::Result<Measured> {
    let (mut before, all) = read_metrics(metrics).await?;
    let start_sums = route_sums(&all);
    let mut blocks = Vec::with_capacity(BLOCKS);
    for b in 0..BLOCKS {
        let polled = polled(b);
        let requests = dashboards.requests();
        if polled {
            dashboards.run();
        }
        let first_cycle = WARMUP + b * BLOCK + 1;
        let mut series = Series::default();
        let start = Instant::now();
        for c in 0..BLOCK {
            tokio::time::sleep_until((start + PACE * c as u32).into()).await;
            let number = (first_cycle + c) as i64;
            let (a, o) = strict_cycle(client, problem, id, number).await?;
            let (after, _) = read_metrics(metrics).await?;
            series.record(a, o, &before, &after)?;
            before = after;
        }
        let seconds = start.elapsed().as_secs_f64();
        // Adjacent polled blocks are one stretch of polling.
        if polled && !(b + 1 < BLOCKS && self::polled(b + 1)) {
            dashboards.pause().await?;
        }
        blocks.push(Block {
            polled,
            first_cycle,
            series,
            dashboard_requests: dashboards.requests() - requests,
            seconds,
        });
    }
    let (_, all) = read_metrics(metrics).await?;
    let mut server = route_sums(&all);
    for (route, (count, sum)) in &mut server {
        if let Some((c0, s0)) = start_sums.get(route) {
            *count -= c0;
            *sum -= s0;
        }
    }
    server.retain(|_, (count, _)| *count > 0.0);
    Ok((blocks, server))
}

// ---------------------------------------------------------------------------------------------
// The report.

fn condition(blocks: &[Block], polled: bool) -> Series {
    let mut s = Series::default();
    for b in blocks.iter().filter(|b| b.polled == polled) {
        s.ask.extend(&b.series.ask);
        s.observe.extend(&b.series.observe);
        s.ask_handler.extend(&b.series.ask_handler);
        s.observe_handler.extend(&b.series.observe_handler);
        s.suggest.extend(&b.series.suggest);
    }
    s
}

fn cycles(s: &Series) -> Vec<f64> {
    s.ask.iter().zip(&s.observe).map(|(a, o)| a + o).collect()
}

fn condition_json(s: &Series) -> Value {
    json!({
        "cycles": s.ask.len(),
        "ask_client": stats(&s.ask),
        "observe_client": stats(&s.observe),
        "cycle_client": stats(&cycles(s)),
        "ask_server_handler": stats(&s.ask_handler),
        "observe_server_handler": stats(&s.observe_handler),
        "suggest_engine": stats(&s.suggest),
    })
}

const COMPARED: [&str; 6] = [
    "ask_client",
    "observe_client",
    "cycle_client",
    "ask_server_handler",
    "observe_server_handler",
    "suggest_engine",
];

/// The limit of the requirement on polled / unpolled p50.
const LIMIT: f64 = 1.10;

fn log_json(log: &Log, seconds: f64) -> Value {
    let by: serde_json::Map<String, Value> = log
        .latency
        .iter()
        .map(|(k, v)| ((*k).to_string(), stats(v)))
        .collect();
    json!({
        "requests": log.requests(),
        "requests_per_second": log.requests() as f64 / seconds.max(1e-9),
        "bytes": log.bytes,
        "client_by_endpoint": by,
        "errors": log.errors,
        "first_errors": log.kept,
    })
}

/// The p50 of a block's asks (0), observations (1) or cycles (2), in seconds.
fn block_p50(b: &Block, which: usize) -> f64 {
    match which {
        0 => percentile(&b.series.ask, 0.5),
        1 => percentile(&b.series.observe, 0.5),
        _ => percentile(&cycles(&b.series), 0.5),
    }
}

/// Geometric mean over the pairs of adjacent blocks (one polled, one not) of polled / unpolled.
fn paired_ratio(blocks: &[Block], which: usize) -> f64 {
    let logs: Vec<f64> = blocks
        .chunks_exact(2)
        .filter_map(|pair| {
            let (p, u) = match pair {
                [a, b] if a.polled && !b.polled => (a, b),
                [a, b] if b.polled && !a.polled => (b, a),
                _ => return None,
            };
            Some((block_p50(p, which) / block_p50(u, which)).ln())
        })
        .collect();
    (logs.iter().sum::<f64>() / logs.len().max(1) as f64).exp()
}

pub(super) fn part_c_json(c: &PartC) -> Value {
    let unpolled = condition_json(&condition(&c.blocks, false));
    let with = condition_json(&condition(&c.blocks, true));
    let ratio: serde_json::Map<String, Value> = COMPARED
        .iter()
        .map(|k| {
            (
                format!("{k}_p50"),
                json!(ms(&with[*k], "p50_ms") / ms(&unpolled[*k], "p50_ms")),
            )
        })
        .collect();
    let within = ["ask_client_p50", "observe_client_p50"]
        .iter()
        .all(|k| ratio[*k].as_f64().is_some_and(|r| r <= LIMIT));
    let paired: serde_json::Map<String, Value> = [
        ("ask_client_p50", 0),
        ("observe_client_p50", 1),
        ("cycle_client_p50", 2),
    ]
    .into_iter()
    .map(|(name, which)| (name.to_string(), json!(paired_ratio(&c.blocks, which))))
    .collect();
    let polled_seconds: f64 = c
        .blocks
        .iter()
        .filter(|b| b.polled)
        .map(|b| b.seconds)
        .sum();
    let blocks: Vec<Value> = c
        .blocks
        .iter()
        .map(|b| {
            json!({
                "polled": b.polled,
                "cycles": [b.first_cycle, b.first_cycle + b.series.ask.len() - 1],
                "seconds": b.seconds,
                "ask_client_p50_ms": percentile(&b.series.ask, 0.5),
                "observe_client_p50_ms": percentile(&b.series.observe, 0.5),
                "cycle_client_p50_ms": percentile(&cycles(&b.series), 0.5),
                "dashboard_requests": b.dashboard_requests,
            })
        })
        .collect();
    let server: serde_json::Map<String, Value> = c
        .server
        .iter()
        .map(|(route, (count, sum))| {
            (
                route.clone(),
                json!({"count": count, "handler_mean_ms": 1e3 * sum / count.max(1.0)}),
            )
        })
        .collect();
    json!({
        "strategy": "cmtab",
        "dashboards": c.dashboards,
        "poll_seconds": POLL.as_secs_f64(),
        "page_poll_seconds": c.polling.poll().as_secs_f64(),
        "model_min_seconds": c.polling.model_min().as_secs_f64(),
        "heat_map_grid": c.polling.grid,
        "pace_ms": PACE.as_secs_f64() * 1e3,
        "block_cycles": BLOCK,
        "blocks_per_condition": BLOCKS / 2,
        "order": (0..BLOCKS).map(|b| if polled(b) { 'P' } else { 'U' }).collect::<String>(),
        "warmup_cycles": WARMUP,
        "warmup_seconds": c.warmup_seconds,
        "observations": [WARMUP, WARMUP + BLOCKS * BLOCK],
        "unpolled": unpolled,
        "polled": with,
        "ratio_polled_over_unpolled": ratio,
        "paired_ratio_geometric_mean": paired,
        "limit": LIMIT,
        "ask_and_observe_p50_within_limit": within,
        "blocks": blocks,
        "dashboard_requests": log_json(&c.log, polled_seconds),
        "dashboard_server_by_route": server,
        "opening": {
            "seconds": c.opening_seconds,
            "requests": log_json(&c.opening, c.opening_seconds),
        },
    })
}

pub(super) fn print_part_c(c: &Value) {
    println!(
        "C. ask/observe with {} dashboards polling every {} s (the page: every {} s), cmtab, {} paced cycles per block ({} ms apart), order {}, observations {}-{}",
        c["dashboards"],
        c["poll_seconds"],
        c["page_poll_seconds"],
        c["block_cycles"],
        c["pace_ms"],
        c["order"].as_str().unwrap_or(""),
        WARMUP + 1,
        WARMUP + BLOCKS * BLOCK,
    );
    println!(
        "  {:<34} {:>9} {:>9} {:>9} {:>9}",
        "latency, ms", "p50", "p90", "p99", "max"
    );
    for (name, key) in [
        ("ask, client", "ask_client"),
        ("observe, client", "observe_client"),
        ("cycle (ask + observe), client", "cycle_client"),
        ("ask handler, server", "ask_server_handler"),
        ("observe handler, server", "observe_server_handler"),
        ("suggest, engine", "suggest_engine"),
    ] {
        print_row(&format!("{name}, unpolled"), &c["unpolled"][key]);
        print_row(&format!("{name}, polled"), &c["polled"][key]);
    }
    let r = &c["ratio_polled_over_unpolled"];
    let ratio = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
    println!(
        "  polled / unpolled p50: ask {:.3}x, observe {:.3}x, cycle {:.3}x (server: ask {:.3}x, observe {:.3}x, engine {:.3}x); limit {LIMIT:.2}x: {}",
        ratio("ask_client_p50"),
        ratio("observe_client_p50"),
        ratio("cycle_client_p50"),
        ratio("ask_server_handler_p50"),
        ratio("observe_server_handler_p50"),
        ratio("suggest_engine_p50"),
        if c["ask_and_observe_p50_within_limit"] == true {
            "within"
        } else {
            "OVER"
        }
    );
    let pr = &c["paired_ratio_geometric_mean"];
    let paired = |k: &str| pr[k].as_f64().unwrap_or(f64::NAN);
    println!(
        "  the same, geometric mean of the ratios of adjacent blocks: ask {:.3}x, observe {:.3}x, cycle {:.3}x",
        paired("ask_client_p50"),
        paired("observe_client_p50"),
        paired("cycle_client_p50"),
    );
    let blocks: Vec<String> = c["blocks"]
        .as_array()
        .into_iter()
        .flatten()
        .map(|b| {
            format!(
                "{}{:.1}",
                if b["polled"] == true { 'P' } else { 'U' },
                ms(b, "cycle_client_p50_ms")
            )
        })
        .collect();
    println!("  cycle p50 by block, ms: {}", blocks.join(" "));
    let d = &c["dashboard_requests"];
    println!(
        "  dashboard requests while polled: {} ({:.1}/s), {:.1} MB, errors {}",
        d["requests"],
        d["requests_per_second"].as_f64().unwrap_or(f64::NAN),
        d["bytes"].as_f64().unwrap_or(0.0) / 1e6,
        if d["errors"]
            .as_object()
            .is_none_or(serde_json::Map::is_empty)
        {
            "none".to_string()
        } else {
            d["errors"].to_string()
        }
    );
    if let Some(by) = d["client_by_endpoint"].as_object() {
        for (endpoint, v) in by {
            print_row(&format!("  {endpoint} (n = {})", v["n"]), v);
        }
    }
    if let Some(server) = c["dashboard_server_by_route"].as_object() {
        let routes: Vec<String> = server
            .iter()
            .map(|(route, v)| {
                format!(
                    "{route} {} x {:.2} ms",
                    v["count"],
                    ms(v, "handler_mean_ms")
                )
            })
            .collect();
        println!(
            "  server, GET routes (count x mean handler): {}",
            routes.join("; ")
        );
    }
    for e in d["first_errors"].as_array().into_iter().flatten() {
        println!("    {e}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_order_alternates_in_balanced_pairs() {
        let order: String = (0..BLOCKS)
            .map(|b| if polled(b) { 'P' } else { 'U' })
            .collect();
        assert_eq!(order, "UPPUUPPUUPPUUPPUUPPUUPPU");
    }

    #[test]
    fn paired_ratios_compare_adjacent_blocks() {
        let block = |polled: bool, ms: f64| Block {
            polled,
            first_cycle: 1,
            series: Series {
                ask: vec![ms / 1e3; 3],
                observe: vec![ms / 1e3; 3],
                ..Series::default()
            },
            dashboard_requests: 0,
            seconds: 1.0,
        };
        // A drift (10, 20, 40, 80) that a pooled median would mix up; each pair is 1.1x.
        let blocks = vec![
            block(false, 10.0),
            block(true, 11.0),
            block(true, 22.0),
            block(false, 20.0),
            block(false, 40.0),
            block(true, 44.0),
        ];
        for which in 0..3 {
            assert!((paired_ratio(&blocks, which) - 1.1).abs() < 1e-9);
        }
    }

    #[test]
    fn model_requests_cover_the_grid_per_task_at_the_best_trial() {
        let mission = json!({
            "tasks": ["t1", "t2"],
            "traits": ["a", "b", "c"],
            "team": {"version": 0, "species": [
                {"name": "s", "count": 2, "traits": [1.0, 10.0, 0.0]},
                {"name": "r", "count": 1, "traits": [3.0, 0.0, 0.0]},
            ]},
            "trials_completed": 2,
        });
        let mut trials = BTreeMap::new();
        let trial = |total, agg: f64| SeenTrial {
            completed_total: total,
            aggregate: vec![vec![agg, agg, agg], vec![agg, agg, 2.0 * agg]],
        };
        trials.insert(1, trial(Some(5.0), 1.0));
        trials.insert(2, trial(Some(7.0), 2.0));
        trials.insert(3, trial(None, 4.0));
        let polling = Polling::from_script(include_str!("../../../assets/dashboard/app.js"))
            .expect("the page's polling definition");
        let grid = polling.grid;
        let (key, paths) = model_requests(&polling, 9, &mission, &trials).expect("the requests");
        assert_eq!(key, "0:2:0:1");
        assert_eq!(paths.len(), 2);
        assert!(paths[1].starts_with("/v1/missions/9/model?points=%5B%5B0%2C0%2C4%5D%2C"));
        assert!(paths[1].ends_with("&space=raw&task=t2"));
        let query = paths[0]
            .strip_prefix("/v1/missions/9/model?points=")
            .and_then(|p| p.split('&').next())
            .expect("points");
        let mut text = String::new();
        let bytes = query.as_bytes();
        let mut i = 0;
        while i < bytes.len() {
            if bytes[i] == b'%' {
                let hex = std::str::from_utf8(&bytes[i + 1..i + 3]).expect("hex");
                text.push(char::from(u8::from_str_radix(hex, 16).expect("hex")));
                i += 3;
            } else {
                text.push(char::from(bytes[i]));
                i += 1;
            }
        }
        let points: Vec<Vec<f64>> = serde_json::from_str(&text).expect("points JSON");
        assert_eq!(points.len(), grid * grid);
        // Totals 5 and 20; the third trait at trial 2's aggregate (the best completed).
        assert_eq!(points[0], vec![0.0, 0.0, 2.0]);
        assert_eq!(points[grid - 1], vec![5.0, 0.0, 2.0]);
        assert_eq!(points[grid * grid - 1], vec![5.0, 20.0, 2.0]);
        assert_eq!(points[1], vec![0.357, 0.0, 2.0]);
    }
}

//! `cocoa-bench http`: the daemon as its clients see it, over real HTTP on the loopback.
//!
//! Each part starts the real daemon as a child process (`cocoa serve`, the binary given by
//! `--daemon`, by default the `cocoa` built beside this one) on `127.0.0.1`, port 0, with a
//! fresh SQLite file of its own in a temporary directory removed at the end (see
//! [`daemon`]); the daemon is stopped with SIGTERM after the part, and killed on an error or
//! Ctrl-C. The clients are `reqwest` clients (see [`client`]) on a two-worker tokio runtime
//! built here.
//!
//! (A) Suggest latency at 400 observations. A paper-size mission (`paper-team-1`, `cmtab`,
//! horizon 400) is driven through 400 ask/observe cycles with the ground truth's expected
//! rewards, then 100 more cycles are measured: the client-side latency of the ask and of the
//! observation; the server-side handler time of each (the change of
//! `cocoa_http_request_duration_seconds_sum` of its route); and the engine time of the
//! suggestion (the change of `cocoa_suggest_duration_seconds_sum`, its `_count` checked to grow
//! by exactly one). The metrics are read with `GET /metrics` on a second connection after every
//! cycle, outside the timed requests; only one client is active, so each difference is that one
//! request's. The same is measured in the same run for a `random` mission, the baseline, its
//! cycles interleaved with CMTAB's so that both see the same machine: ratios cmtab / random of
//! the medians. Medians per 100 cycles show how the costs grow with the data.
//!
//! (B) Throughput. `k = clamp(instances, 1, 50)` fresh `cmtab` missions over
//! `paper-team-1..6` run concurrently, one client task and one connection per mission, 40
//! ask/observe cycles each (no new cycle after a 60 s deadline). It reports cycles per second
//! over the whole run and over the steady window (every mission past its first cycle, where
//! CMTAB sets itself up, and none finished), against the baseline of one more such mission
//! driven alone just before (its cycles 2 to 40); percentiles of the client latency of the
//! first ask and of later cycles; the server's summed handler and engine times; and every
//! non-2xx answer (counted, the first ones kept; the server's own counts by status beside them).
//! With `--baseline-daemon`, the same part then runs on that binary (another build, e.g. the
//! previous commit's), back to back in the same run, and the cycles per second of both and
//! their ratio are reported. With `--postgres URL`, it then runs on a fresh database made on
//! that PostgreSQL server (and dropped after), once with one daemon and once with two daemons
//! on that database (mission `i` on daemon `i mod 2`, as a load balancer routing by mission
//! would), and the cycles per second of SQLite and of both are reported side by side, with the
//! CPU each daemon process used while the missions ran (from `/proc/<pid>/stat`).
//!
//! (C) Dashboards. Ask/observe latency at 400+ observations in alternating blocks without and
//! with `N` simulated dashboards polling the mission as the page does (see [`dashboards`]).
//!
//! (D) Cancelled requests. Asks on a heavy mission whose clients give up after 2 s, beside a
//! light mission's paced ask/observe cycles: the light ask latency with and without the attack,
//! and the engine jobs still running a second after the last client gave up (see [`cancel`]).
//!
//! (E) Storage. The bytes the daemon process writes per ask and per observation as a mission
//! grows, its first ask after a restart, and the ask handler's time outside the engine, for
//! `allocation-ucb` and `cmtab` (see [`storage`]).
//!
//! The benchmark only ever talks to the daemons it started, on 127.0.0.1 (and, with
//! `--postgres`, to that server, where it writes only in the database it made); it writes only
//! inside its own temporary directory; it never reports a figure it did not measure in this
//! run.

use std::collections::BTreeMap;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{Context, bail, ensure};
use serde_json::{Value, json};

use cocoa::domain::Allocation;
use cocoa::sim::{Problem, paper_problems};

use client::{Answer, Client};
use daemon::Daemon;

mod cancel;
mod client;
pub(crate) mod daemon;
mod dashboards;
mod page;
mod postgres;
mod storage;
mod wal;

/// The parts of the benchmark.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Part {
    /// A: suggest latency at 400 observations.
    Latency,
    /// B: throughput over concurrent missions (against --baseline-daemon too, if given).
    Throughput,
    /// C: ask/observe latency with and without polling dashboards.
    Dashboards,
    /// D: a live mission's latency and the engine's load while clients give up on heavy asks.
    Cancel,
    /// E: bytes written per ask and observation, first ask after a restart, ask time outside
    /// the engine.
    Storage,
}

/// What to run.
#[derive(Debug, Clone)]
pub struct Options {
    /// Concurrent missions of part B (at most 50).
    pub instances: usize,
    /// Simulated dashboards of part C (0 skips it).
    pub dashboards: usize,
    /// Trials of part E's missions.
    pub trials: usize,
    /// Only this part (default: every part).
    pub only: Option<Part>,
    /// The daemon binary under test.
    pub daemon: PathBuf,
    /// A second daemon binary part B is also run on, for the ratio of their throughputs.
    pub baseline_daemon: Option<PathBuf>,
    /// A PostgreSQL server (a URL whose user may create databases): part B also runs on a
    /// fresh database there, with one daemon and with two.
    pub postgres: Option<String>,
}

/// Cycles part E measures at each mark (its least number of trials).
pub(crate) const STORAGE_WINDOW: usize = storage::WINDOW;

/// Worker threads of the clients' runtime.
const CLIENT_WORKERS: usize = 2;
/// Observations before the measured cycles of part A.
const WARMUP: usize = 400;
/// Measured cycles of part A.
const MEASURED: usize = 100;
const HORIZON: usize = 400;
/// Most concurrent missions of part B.
const MAX_MISSIONS: usize = 50;
/// Ask/observe cycles per mission in part B.
const CYCLES_PER_MISSION: usize = 40;
/// Part B clients start no new cycle after this.
const DEADLINE: Duration = Duration::from_secs(60);
/// Error answers kept verbatim (the rest are only counted).
const KEPT_ERRORS: usize = 10;

const TRIALS_ROUTE: &str = "/v1/missions/{id}/trials";
const OBSERVE_ROUTE: &str = "/v1/missions/{id}/trials/{number}/observations";

// ---------------------------------------------------------------------------------------------
// Metrics and statistics.

/// The samples of a Prometheus text page, by their full key (name and labels).
fn samples(text: &str) -> BTreeMap<String, f64> {
    text.lines()
        .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        .filter_map(|l| {
            let (key, value) = l.rsplit_once(' ')?;
            Some((key.trim().to_string(), value.trim().parse().ok()?))
        })
        .collect()
}

/// What part A reads from `/metrics` between cycles.
#[derive(Debug, Clone, Copy)]
struct Reading {
    suggest_sum: f64,
    suggest_count: f64,
    ask_sum: f64,
    observe_sum: f64,
}

async fn read_metrics(client: &mut Client) -> anyhow::Result<(Reading, BTreeMap<String, f64>)> {
    let answer = client.get("/metrics").await?;
    ensure!(answer.ok(), "GET /metrics: status {}", answer.status);
    let all = samples(&String::from_utf8_lossy(&answer.body));
    let get = |key: &str| all.get(key).copied();
    let route = |route: &str| {
        get(&format!(
            "cocoa_http_request_duration_seconds_sum{{method=\"POST\",route=\"{route}\"}}"
        ))
        .unwrap_or(0.0)
    };
    let reading = Reading {
        suggest_sum: get("cocoa_suggest_duration_seconds_sum")
            .context("/metrics has no cocoa_suggest_duration_seconds_sum")?,
        suggest_count: get("cocoa_suggest_duration_seconds_count")
            .context("/metrics has no cocoa_suggest_duration_seconds_count")?,
        ask_sum: route(TRIALS_ROUTE),
        observe_sum: route(OBSERVE_ROUTE),
    };
    Ok((reading, all))
}

/// Nearest-rank percentile of durations in seconds, returned in milliseconds.
fn percentile(samples: &[f64], p: f64) -> f64 {
    if samples.is_empty() {
        return f64::NAN;
    }
    let mut sorted = samples.to_vec();
    sorted.sort_by(f64::total_cmp);
    let rank = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[rank - 1] * 1e3
}

fn stats(samples: &[f64]) -> Value {
    let mean = samples.iter().sum::<f64>() / samples.len().max(1) as f64;
    json!({
        "n": samples.len(),
        "p50_ms": percentile(samples, 0.50),
        "p90_ms": percentile(samples, 0.90),
        "p99_ms": percentile(samples, 0.99),
        "max_ms": percentile(samples, 1.0),
        "mean_ms": mean * 1e3,
    })
}

fn ms(v: &Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or(f64::NAN)
}

// ---------------------------------------------------------------------------------------------
// The API calls.

fn mission_body(problem: &Problem, strategy: &str, seed: u64, name: &str) -> Value {
    json!({
        "name": name,
        "tasks": problem.tasks.iter().map(|t| t.to_string()).collect::<Vec<_>>(),
        "traits": problem.team.traits().iter().map(|t| t.to_string()).collect::<Vec<_>>(),
        "species": problem.team.species().iter().map(|s| json!({
            "name": s.name.to_string(),
            "count": s.count,
            "traits": s.traits,
        })).collect::<Vec<_>>(),
        "strategy": strategy,
        "horizon": HORIZON,
        // Seeds stay below 2^53 like the daemon's own.
        "seed": seed >> 11,
    })
}

async fn create_mission(client: &mut Client, body: &Value) -> anyhow::Result<i64> {
    let answer = client.post("/v1/missions", body).await?;
    ensure!(
        answer.status == 201,
        "creating a mission: status {}: {}",
        answer.status,
        answer.text()
    );
    answer.json()?["id"]
        .as_i64()
        .context("the created mission has no id")
}

/// The expected rewards of a trial's allocation under the problem's ground truth.
fn rewards_of(problem: &Problem, trial: &Value) -> anyhow::Result<Vec<f64>> {
    let rows: Vec<Vec<u32>> = serde_json::from_value(trial["allocation"].clone())
        .context("the trial has no allocation matrix")?;
    let allocation = Allocation::new(rows, &problem.team, problem.n_tasks())?;
    Ok(problem.expected_rewards(&allocation))
}

/// One ask, timed; the answer is checked to be a trial.
async fn ask(client: &mut Client, id: i64) -> anyhow::Result<(Answer, f64)> {
    let start = Instant::now();
    let answer = client
        .post_empty(&format!("/v1/missions/{id}/trials"))
        .await?;
    Ok((answer, start.elapsed().as_secs_f64()))
}

async fn observe(
    client: &mut Client,
    id: i64,
    number: i64,
    rewards: &[f64],
) -> anyhow::Result<(Answer, f64)> {
    let path = format!("/v1/missions/{id}/trials/{number}/observations");
    let body = json!({ "rewards": rewards });
    let start = Instant::now();
    let answer = client.post(&path, &body).await?;
    Ok((answer, start.elapsed().as_secs_f64()))
}

// ---------------------------------------------------------------------------------------------
// Part A.

/// Per-cycle figures of one mission, in seconds, in cycle order.
#[derive(Default)]
struct Series {
    ask: Vec<f64>,
    observe: Vec<f64>,
    ask_handler: Vec<f64>,
    observe_handler: Vec<f64>,
    suggest: Vec<f64>,
}

impl Series {
    /// Records one strict ask/observe cycle (client seconds `ask`, `observe`) from the metric
    /// readings before and after it; the suggest count must have grown by exactly one.
    fn record(
        &mut self,
        ask: f64,
        observe: f64,
        before: &Reading,
        after: &Reading,
    ) -> anyhow::Result<()> {
        ensure!(
            after.suggest_count - before.suggest_count == 1.0,
            "cocoa_suggest_duration_seconds_count grew by {} over one ask",
            after.suggest_count - before.suggest_count
        );
        self.ask.push(ask);
        self.observe.push(observe);
        self.suggest.push(after.suggest_sum - before.suggest_sum);
        self.ask_handler.push(after.ask_sum - before.ask_sum);
        self.observe_handler
            .push(after.observe_sum - before.observe_sum);
        Ok(())
    }

    fn tail(&self, from: usize) -> Series {
        Series {
            ask: self.ask[from..].to_vec(),
            observe: self.observe[from..].to_vec(),
            ask_handler: self.ask_handler[from..].to_vec(),
            observe_handler: self.observe_handler[from..].to_vec(),
            suggest: self.suggest[from..].to_vec(),
        }
    }
}

/// One strict ask: it must create trial `expect`; returns the trial and the client latency.
async fn ask_trial(client: &mut Client, id: i64, expect: i64) -> anyhow::Result<(Value, f64)> {
    let (answer, t_ask) = ask(client, id).await?;
    ensure!(
        answer.status == 201,
        "ask {expect} of mission {id}: status {}: {}",
        answer.status,
        answer.text()
    );
    let trial = answer.json()?;
    let number = trial["number"]
        .as_i64()
        .context("the trial has no number")?;
    ensure!(
        number == expect,
        "mission {id}: trial {number}, expected {expect}"
    );
    Ok((trial, t_ask))
}

/// One strict observation of a trial with the ground truth's expected rewards; returns the
/// client latency.
async fn observe_trial(
    client: &mut Client,
    problem: &Problem,
    id: i64,
    trial: &Value,
) -> anyhow::Result<f64> {
    let number = trial["number"]
        .as_i64()
        .context("the trial has no number")?;
    let rewards = rewards_of(problem, trial)?;
    let (answer, t_obs) = observe(client, id, number, &rewards).await?;
    ensure!(
        answer.status == 200,
        "observe {number} of mission {id}: status {}: {}",
        answer.status,
        answer.text()
    );
    Ok(t_obs)
}

/// One strict cycle (ask must create the expected trial, observe must succeed); returns the
/// client latencies of both.
async fn strict_cycle(
    client: &mut Client,
    problem: &Problem,
    id: i64,
    expect: i64,
) -> anyhow::Result<(f64, f64)> {
    let (trial, t_ask) = ask_trial(client, id, expect).await?;
    let t_obs = observe_trial(client, problem, id, &trial).await?;
    Ok((t_ask, t_obs))
}

struct PartA {
    /// Time this mission's warm-up cycles took (client side, ask + observe).
    warmup_seconds: f64,
    /// Every cycle, warm-up included.
    all: Series,
}

/// Drives one mission per `(strategy, seed)` through the warm-up and the measured cycles, the
/// missions' cycles interleaved (one cycle of each in turn) so that the baseline sees the same
/// machine as CMTAB. `/metrics` is read (on its own connection) after every cycle; only this
/// client is active, so each difference of the sums is that cycle's.
async fn part_a(
    client: &mut Client,
    metrics: &mut Client,
    problem: &Problem,
    strategies: &[(&str, u64)],
) -> anyhow::Result<Vec<PartA>> {
    let mut ids = Vec::new();
    for &(strategy, seed) in strategies {
        let body = mission_body(problem, strategy, seed, &format!("bench-http {strategy}"));
        ids.push(create_mission(client, &body).await?);
    }
    let mut out: Vec<PartA> = ids
        .iter()
        .map(|_| PartA {
            warmup_seconds: 0.0,
            all: Series::default(),
        })
        .collect();
    let (mut before, _) = read_metrics(metrics).await?;
    for n in 1..=WARMUP + MEASURED {
        for (&id, part) in ids.iter().zip(out.iter_mut()) {
            let (a, o) = strict_cycle(client, problem, id, n as i64).await?;
            let (after, _) = read_metrics(metrics).await?;
            part.all.record(a, o, &before, &after)?;
            before = after;
            if n <= WARMUP {
                part.warmup_seconds += a + o;
            }
        }
    }
    for part in &out {
        ensure!(
            part.all.ask_handler.iter().all(|&t| t > 0.0)
                && part.all.observe_handler.iter().all(|&t| t > 0.0),
            "/metrics has no request duration for the trial routes"
        );
    }
    Ok(out)
}

fn part_a_json(a: &PartA) -> Value {
    let s = a.all.tail(WARMUP);
    let transport: Vec<f64> = s
        .ask
        .iter()
        .zip(&s.ask_handler)
        .map(|(c, h)| c - h)
        .collect();
    let p50 = |v: &[f64]| percentile(v, 0.5);
    let blocks: Vec<Value> = (0..WARMUP + MEASURED)
        .step_by(100)
        .map(|from| {
            let to = (from + 100).min(WARMUP + MEASURED);
            json!({
                "cycles": [from + 1, to],
                "ask_client_p50_ms": p50(&a.all.ask[from..to]),
                "ask_client_max_ms": percentile(&a.all.ask[from..to], 1.0),
                "suggest_engine_p50_ms": p50(&a.all.suggest[from..to]),
                "observe_client_p50_ms": p50(&a.all.observe[from..to]),
                "observe_client_max_ms": percentile(&a.all.observe[from..to], 1.0),
            })
        })
        .collect();
    // Observations far above the median (the maps' scheduled hyper-parameter refits).
    let slow = 5.0 * percentile(&s.observe_handler, 0.5) / 1e3;
    let slow_cycles: Vec<usize> = s
        .observe_handler
        .iter()
        .enumerate()
        .filter(|&(_, &t)| t > slow)
        .map(|(i, _)| WARMUP + i + 1)
        .collect();
    json!({
        "warmup_cycles": WARMUP,
        "warmup_seconds": a.warmup_seconds,
        "first_ask_client_ms": a.all.ask[0] * 1e3,
        "first_suggest_engine_ms": a.all.suggest[0] * 1e3,
        "by_100_cycles": blocks,
        "measured_cycles": MEASURED,
        "ask_client": stats(&s.ask),
        "observe_client": stats(&s.observe),
        "ask_server_handler": stats(&s.ask_handler),
        "observe_server_handler": stats(&s.observe_handler),
        "suggest_engine": stats(&s.suggest),
        "ask_client_minus_handler": stats(&transport),
        "observe_over_5x_median_at_cycles": slow_cycles,
    })
}

// ---------------------------------------------------------------------------------------------
// Part B.

#[derive(Default)]
struct Load {
    /// Client latency of whole cycles (ask + observe), of cycles 2.. of each mission.
    cycles: Vec<f64>,
    /// Client latency of the first ask of each mission (CMTAB sets its balls up there).
    first_ask: Vec<f64>,
    /// Client latency of the first cycle of each mission.
    first_cycle: Vec<f64>,
    /// Client latency of asks and observations of cycles 2..
    ask: Vec<f64>,
    observe: Vec<f64>,
    /// Sums over every request, for the comparison with the server's sums.
    ask_total: f64,
    observe_total: f64,
    /// When each client completed each of its cycles, one list per client.
    completions: Vec<Vec<Instant>>,
    /// Non-2xx answers and transport errors by "request status".
    errors: BTreeMap<String, usize>,
    kept: Vec<String>,
    /// Asks answered 200 (a pending trial handed out again).
    repeats: usize,
    /// Connections opened after each client's first (the server had closed the previous one).
    reconnects: usize,
    connections: usize,
}

impl Load {
    fn completed(&self) -> usize {
        self.cycles.len() + self.first_cycle.len()
    }

    fn error(&mut self, what: String, detail: String) {
        *self.errors.entry(what.clone()).or_default() += 1;
        if self.kept.len() < KEPT_ERRORS {
            self.kept.push(format!("{what}: {detail}"));
        }
    }

    fn merge(&mut self, other: Load) {
        self.cycles.extend(other.cycles);
        self.first_ask.extend(other.first_ask);
        self.first_cycle.extend(other.first_cycle);
        self.ask.extend(other.ask);
        self.observe.extend(other.observe);
        self.ask_total += other.ask_total;
        self.observe_total += other.observe_total;
        self.completions.extend(other.completions);
        for (k, v) in other.errors {
            *self.errors.entry(k).or_default() += v;
        }
        for k in other.kept {
            if self.kept.len() < KEPT_ERRORS {
                self.kept.push(k);
            }
        }
        self.repeats += other.repeats;
        self.reconnects += other.reconnects;
        self.connections += other.connections;
    }
}

/// One client driving one mission until it has done its cycles or the deadline passed. Errors
/// are counted, never fatal: a failed observation leaves the trial pending, and the next ask
/// hands it out again.
async fn drive(
    addr: SocketAddr,
    problem: Arc<Problem>,
    id: i64,
    start: Arc<tokio::sync::Barrier>,
    deadline: Instant,
) -> Load {
    let mut client = Client::new(addr);
    let mut load = Load::default();
    start.wait().await;
    let mut done = 0;
    let mut attempts = 0;
    let mut completions = Vec::with_capacity(CYCLES_PER_MISSION);
    while done < CYCLES_PER_MISSION
        && Instant::now() < deadline
        && attempts < 4 * CYCLES_PER_MISSION
    {
        attempts += 1;
        let began = Instant::now();
        let (answer, t_ask) = match ask(&mut client, id).await {
            Ok(x) => x,
            Err(e) => {
                load.error("ask transport".into(), format!("{e:#}"));
                continue;
            }
        };
        load.ask_total += t_ask;
        if !answer.ok() {
            load.error(format!("ask {}", answer.status), answer.text());
            continue;
        }
        if answer.status == 200 {
            load.repeats += 1;
        }
        let outcome = answer.json().and_then(|trial| {
            let number = trial["number"].as_i64().context("no trial number")?;
            Ok((number, rewards_of(&problem, &trial)?))
        });
        let (number, rewards) = match outcome {
            Ok(x) => x,
            Err(e) => {
                load.error("ask body".into(), format!("{e:#}"));
                continue;
            }
        };
        let (answer, t_obs) = match observe(&mut client, id, number, &rewards).await {
            Ok(x) => x,
            Err(e) => {
                load.error("observe transport".into(), format!("{e:#}"));
                continue;
            }
        };
        load.observe_total += t_obs;
        if !answer.ok() {
            load.error(format!("observe {}", answer.status), answer.text());
            continue;
        }
        let cycle = began.elapsed().as_secs_f64();
        completions.push(Instant::now());
        if done == 0 {
            load.first_ask.push(t_ask);
            load.first_cycle.push(cycle);
        } else {
            load.ask.push(t_ask);
            load.observe.push(t_obs);
            load.cycles.push(cycle);
        }
        done += 1;
    }
    load.completions.push(completions);
    load.connections = client.opened();
    load.reconnects = load.connections.saturating_sub(1);
    load
}

/// Throughput while every mission is past its first cycle and none has finished: cycles
/// completed between the last first cycle and the first client's last cycle, per second.
/// `None` when that window is empty.
fn steady_window(completions: &[Vec<Instant>]) -> Option<(f64, usize, f64)> {
    let lo = completions
        .iter()
        .map(|c| c.first().copied())
        .collect::<Option<Vec<_>>>()?;
    let hi = completions
        .iter()
        .map(|c| c.last().copied())
        .collect::<Option<Vec<_>>>()?;
    let lo = lo.into_iter().max()?;
    let hi = hi.into_iter().min()?;
    if hi <= lo {
        return None;
    }
    let n = completions
        .iter()
        .flatten()
        .filter(|&&t| t > lo && t <= hi)
        .count();
    let seconds = (hi - lo).as_secs_f64();
    Some((n as f64 / seconds, n, seconds))
}

struct PartB {
    missions: usize,
    create: Vec<f64>,
    seconds: f64,
    load: Load,
    /// Differences of the server's sums over the run: engine, ask handler, observe handler.
    suggest_seconds: f64,
    suggestions: f64,
    ask_handler_seconds: f64,
    observe_handler_seconds: f64,
    server_errors: BTreeMap<String, f64>,
    /// Cycles per second, cycles and seconds of the steady window ([`steady_window`]).
    steady: Option<(f64, usize, f64)>,
    /// The baseline: one more mission driven alone, before the others, and its steady window.
    alone: Load,
    alone_steady: Option<(f64, usize, f64)>,
    /// CPU seconds each daemon process used while the missions ran concurrently.
    cpu_seconds: Vec<f64>,
    /// Connections the benchmark's own clients (setup and metrics) opened.
    connections: usize,
}

/// Part B on the daemons at `addrs` (processes `pids`), one database behind them all: mission
/// `i` is created and driven on daemon `i % n` (as a load balancer routing by mission would),
/// the mission alone on the first; the server's sums are those of every daemon.
async fn part_b(
    addrs: &[SocketAddr],
    pids: &[u32],
    problems: &[Arc<Problem>],
    k: usize,
    seed: u64,
) -> anyhow::Result<PartB> {
    let mut clients: Vec<Client> = addrs.iter().map(|&a| Client::new(a)).collect();
    let mut ids = Vec::with_capacity(k);
    let mut create = Vec::with_capacity(k);
    for i in 0..k {
        let problem = &problems[i % problems.len()];
        let body = mission_body(
            problem,
            "cmtab",
            seed.wrapping_add(1000 + i as u64),
            &format!("bench-http load {i} {}", problem.name),
        );
        let start = Instant::now();
        let at = i % addrs.len();
        ids.push((
            create_mission(&mut clients[at], &body).await?,
            problem.clone(),
            addrs[at],
        ));
        create.push(start.elapsed().as_secs_f64());
    }
    // The baseline: one mission like the first, driven alone.
    let body = mission_body(
        &problems[0],
        "cmtab",
        seed.wrapping_add(999),
        &format!("bench-http alone {}", problems[0].name),
    );
    let lone = create_mission(&mut clients[0], &body).await?;
    let barrier = Arc::new(tokio::sync::Barrier::new(2));
    let handle = tokio::spawn(drive(
        addrs[0],
        problems[0].clone(),
        lone,
        barrier.clone(),
        Instant::now() + DEADLINE,
    ));
    barrier.wait().await;
    let alone = handle.await.context("the baseline client panicked")?;
    let alone_steady = steady_window(&alone.completions);
    let before = read_all(&mut clients).await?.0;
    let cpu_before = pids
        .iter()
        .map(|&p| daemon::cpu_seconds(p))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let barrier = Arc::new(tokio::sync::Barrier::new(k + 1));
    let deadline = Instant::now() + DEADLINE;
    let handles: Vec<_> = ids
        .into_iter()
        .map(|(id, problem, addr)| {
            tokio::spawn(drive(addr, problem, id, barrier.clone(), deadline))
        })
        .collect();
    barrier.wait().await;
    let start = Instant::now();
    let mut load = Load::default();
    for handle in handles {
        load.merge(handle.await.context("a load client panicked")?);
    }
    let seconds = start.elapsed().as_secs_f64();
    let cpu_seconds = pids
        .iter()
        .zip(cpu_before)
        .map(|(&p, before)| Ok(daemon::cpu_seconds(p)? - before))
        .collect::<anyhow::Result<Vec<_>>>()?;
    let (after, all) = read_all(&mut clients).await?;
    let server_errors = all
        .iter()
        .filter(|(key, _)| {
            key.starts_with("cocoa_http_requests")
                && key.contains("status=")
                && !key.contains("status=\"2")
        })
        .map(|(k, v)| (k.clone(), *v))
        .collect();
    Ok(PartB {
        missions: k,
        create,
        seconds,
        suggest_seconds: after.suggest_sum - before.suggest_sum,
        suggestions: after.suggest_count - before.suggest_count,
        ask_handler_seconds: after.ask_sum - before.ask_sum,
        observe_handler_seconds: after.observe_sum - before.observe_sum,
        server_errors,
        steady: steady_window(&load.completions),
        load,
        alone,
        alone_steady,
        cpu_seconds,
        connections: clients.iter().map(Client::opened).sum(),
    })
}

/// The metrics of every daemon, summed.
async fn read_all(clients: &mut [Client]) -> anyhow::Result<(Reading, BTreeMap<String, f64>)> {
    let mut sum = Reading {
        suggest_sum: 0.0,
        suggest_count: 0.0,
        ask_sum: 0.0,
        observe_sum: 0.0,
    };
    let mut all: BTreeMap<String, f64> = BTreeMap::new();
    for client in clients {
        let (reading, samples) = read_metrics(client).await?;
        sum.suggest_sum += reading.suggest_sum;
        sum.suggest_count += reading.suggest_count;
        sum.ask_sum += reading.ask_sum;
        sum.observe_sum += reading.observe_sum;
        for (key, value) in samples {
            *all.entry(key).or_default() += value;
        }
    }
    Ok((sum, all))
}

fn part_b_json(b: &PartB) -> Value {
    let completed = b.load.completed();
    let per = |total: f64, n: f64| 1e3 * total / n.max(1.0);
    json!({
        "missions": b.missions,
        "cycles_per_mission": CYCLES_PER_MISSION,
        "deadline_seconds": DEADLINE.as_secs_f64(),
        "create_client": stats(&b.create),
        "cycles_completed": completed,
        "cycles_planned": b.missions * CYCLES_PER_MISSION,
        "seconds": b.seconds,
        "cycles_per_second": completed as f64 / b.seconds,
        "steady": b.steady.map(|(rate, n, seconds)| json!({
            "cycles_per_second": rate,
            "cycles": n,
            "seconds": seconds,
        })),
        "alone": {
            "cycles_completed": b.alone.completed(),
            "steady_cycles_per_second": b.alone_steady.map(|(rate, _, _)| rate),
            "first_ask_client": stats(&b.alone.first_ask),
            "cycle_client": stats(&b.alone.cycles),
            "errors": b.alone.errors,
        },
        "steady_over_alone": match (b.steady, b.alone_steady) {
            (Some((many, _, _)), Some((one, _, _))) => Some(many / one),
            _ => None,
        },
        "first_ask_client": stats(&b.load.first_ask),
        "first_cycle_client": stats(&b.load.first_cycle),
        "cycle_client": stats(&b.load.cycles),
        "ask_client": stats(&b.load.ask),
        "observe_client": stats(&b.load.observe),
        "suggestions": b.suggestions,
        "suggest_engine_seconds": b.suggest_seconds,
        "suggest_engine_mean_ms": per(b.suggest_seconds, b.suggestions),
        "engine_busy_per_wall_second": b.suggest_seconds / b.seconds,
        "ask_handler_mean_ms": per(b.ask_handler_seconds, b.suggestions),
        "ask_client_mean_ms": per(b.load.ask_total, b.suggestions),
        "observe_handler_mean_ms": per(b.observe_handler_seconds, completed as f64),
        "observe_client_mean_ms": per(b.load.observe_total, completed as f64),
        "errors": b.load.errors,
        "first_errors": b.load.kept,
        "server_non_2xx": b.server_errors,
        "pending_handed_out_again": b.load.repeats,
        "connections_opened": b.load.connections,
        "reconnects": b.load.reconnects,
        "daemons": b.cpu_seconds.len(),
        "daemon_cpu_seconds": b.cpu_seconds,
        "daemon_cpu_cores": b.cpu_seconds.iter().map(|c| c / b.seconds).collect::<Vec<_>>(),
    })
}

// ---------------------------------------------------------------------------------------------
// The run.

/// The bytes of the files under `dir`, its subdirectories included.
fn file_sizes(dir: &Path) -> u64 {
    std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .filter_map(Result::ok)
                .filter_map(|e| {
                    let meta = e.metadata().ok()?;
                    Some(if meta.is_dir() {
                        file_sizes(&e.path())
                    } else {
                        meta.len()
                    })
                })
                .sum()
        })
        .unwrap_or(0)
}

fn print_row(label: &str, v: &Value) {
    println!(
        "  {label:<34} {:>9.2} {:>9.2} {:>9.2} {:>9.2}",
        ms(v, "p50_ms"),
        ms(v, "p90_ms"),
        ms(v, "p99_ms"),
        ms(v, "max_ms")
    );
}

/// Part A's two missions in JSON, with the ratios of their medians.
fn part_a_report(cmtab: &PartA, random: &PartA) -> (Value, Value, Value) {
    let a_cmtab = part_a_json(cmtab);
    let a_random = part_a_json(random);
    let ratio = |key: &str| ms(&a_cmtab[key], "p50_ms") / ms(&a_random[key], "p50_ms");
    let ratios = json!({
        "ask_client_p50": ratio("ask_client"),
        "observe_client_p50": ratio("observe_client"),
        "suggest_engine_p50": ratio("suggest_engine"),
        "ask_server_handler_p50": ratio("ask_server_handler"),
    });
    (a_cmtab, a_random, ratios)
}

fn print_part_a(a_cmtab: &Value, a_random: &Value, ratios: &Value) {
    println!();
    println!(
        "A. latency at {}-{} observations, ms  {:>9} {:>9} {:>9} {:>9}",
        WARMUP + 1,
        WARMUP + MEASURED,
        "p50",
        "p90",
        "p99",
        "max"
    );
    for (name, a) in [("cmtab", a_cmtab), ("random", a_random)] {
        println!(
            " {name} (warm-up {:.1} s; first ask {:.1} ms, of which engine {:.1} ms)",
            a["warmup_seconds"].as_f64().unwrap_or(f64::NAN),
            a["first_ask_client_ms"].as_f64().unwrap_or(f64::NAN),
            a["first_suggest_engine_ms"].as_f64().unwrap_or(f64::NAN),
        );
        print_row("ask, client", &a["ask_client"]);
        print_row("  ask handler, server", &a["ask_server_handler"]);
        print_row("  suggest, engine", &a["suggest_engine"]);
        print_row("  ask client - handler", &a["ask_client_minus_handler"]);
        print_row("observe, client", &a["observe_client"]);
        print_row("  observe handler, server", &a["observe_server_handler"]);
        let slow: Vec<String> = a["observe_over_5x_median_at_cycles"]
            .as_array()
            .map(|v| v.iter().map(ToString::to_string).collect())
            .unwrap_or_default();
        println!(
            "  observations over 5x the median at cycles: {}",
            slow.join(" ")
        );
    }
    println!(" p50 by 100 cycles, ms (ask / suggest / observe):");
    for (name, a) in [("cmtab", a_cmtab), ("random", a_random)] {
        let blocks: Vec<String> = a["by_100_cycles"]
            .as_array()
            .map(|b| {
                b.iter()
                    .map(|x| {
                        format!(
                            "{:.1}/{:.1}/{:.1}",
                            ms(x, "ask_client_p50_ms"),
                            ms(x, "suggest_engine_p50_ms"),
                            ms(x, "observe_client_p50_ms")
                        )
                    })
                    .collect()
            })
            .unwrap_or_default();
        println!("  {name:<7} {}", blocks.join("  "));
    }
    println!(
        " ratio cmtab / random of the p50s: ask {:.2}x, suggest {:.2}x, observe {:.2}x",
        ratios["ask_client_p50"].as_f64().unwrap_or(f64::NAN),
        ratios["suggest_engine_p50"].as_f64().unwrap_or(f64::NAN),
        ratios["observe_client_p50"].as_f64().unwrap_or(f64::NAN),
    );
}

fn print_part_b(b: &PartB, b_json: &Value) {
    let cpu: Vec<String> = b
        .cpu_seconds
        .iter()
        .map(|c| format!("{c:.1} s ({:.2} cores)", c / b.seconds))
        .collect();
    println!();
    println!(
        "B. throughput: {} missions, {} of {} cycles in {:.1} s = {:.1} cycles/s",
        b.missions,
        b.load.completed(),
        b.missions * CYCLES_PER_MISSION,
        b.seconds,
        b_json["cycles_per_second"].as_f64().unwrap_or(f64::NAN)
    );
    match b.steady {
        Some((rate, n, seconds)) => println!(
            "  with all {} past their first cycle and none done: {n} cycles in {seconds:.1} s = {rate:.1} cycles/s",
            b.missions
        ),
        None => println!("  no window with every mission past its first cycle and none done"),
    }
    if let Some((rate, n, seconds)) = b.alone_steady {
        println!(
            "  baseline, one more mission alone before them: cycles 2-{}: {n} in {seconds:.2} s = {rate:.1} cycles/s (concurrent / alone: {:.2}x)",
            n + 1,
            b.steady.map_or(f64::NAN, |(many, _, _)| many / rate)
        );
    }
    println!(
        "  {:<34} {:>9} {:>9} {:>9} {:>9}",
        "client latency, ms", "p50", "p90", "p99", "max"
    );
    print_row("create mission (sequential)", &b_json["create_client"]);
    print_row("first ask of a mission", &b_json["first_ask_client"]);
    print_row("first cycle of a mission", &b_json["first_cycle_client"]);
    print_row("cycle (ask + observe), 2nd on", &b_json["cycle_client"]);
    print_row(
        "  the same, mission alone",
        &b_json["alone"]["cycle_client"],
    );
    print_row("  ask, 2nd on", &b_json["ask_client"]);
    print_row("  observe, 2nd on", &b_json["observe_client"]);
    println!(
        "  server means, ms: ask {:.1} client / {:.1} handler / {:.1} engine; observe {:.1} client / {:.1} handler",
        ms(b_json, "ask_client_mean_ms"),
        ms(b_json, "ask_handler_mean_ms"),
        ms(b_json, "suggest_engine_mean_ms"),
        ms(b_json, "observe_client_mean_ms"),
        ms(b_json, "observe_handler_mean_ms"),
    );
    println!(
        "  engine: {} suggestions, {:.1} s of suggest time in {:.1} s (on average {:.1} at once)",
        b.suggestions,
        b.suggest_seconds,
        b.seconds,
        ms(b_json, "engine_busy_per_wall_second"),
    );
    println!(
        "  CPU of each daemon process while the missions ran: {}",
        cpu.join(", ")
    );
    if !b.alone.errors.is_empty() {
        println!("  errors of the mission alone: {:?}", b.alone.errors);
    }
    if b.load.errors.is_empty() && b.server_errors.is_empty() {
        println!("  errors: none");
    } else {
        println!("  errors (client): {:?}", b.load.errors);
        for e in &b.load.kept {
            println!("    {e}");
        }
        println!("  non-2xx (server metrics): {:?}", b.server_errors);
    }
    println!(
        "  connections: {} opened, {} of them after the server had closed a client's previous one; pending trials handed out again: {}",
        b.load.connections + b.alone.connections + b.connections,
        b.load.reconnects + b.alone.reconnects,
        b.load.repeats
    );
}

/// The 1-minute load average of the machine (other work on it), where the system tells it.
fn load_average() -> Option<f64> {
    std::fs::read_to_string("/proc/loadavg")
        .ok()?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}
/// Starts `binary` on a fresh database `db`, runs `part` against it (its address and process
/// id), then stops it; the part's error first, else the daemon's.
async fn on_daemon<T, F>(
    binary: &Path,
    db: impl AsRef<std::ffi::OsStr>,
    part: F,
) -> anyhow::Result<T>
where
    F: AsyncFnOnce(SocketAddr, u32) -> anyhow::Result<T>,
{
    let daemon = Daemon::start(binary, db).await?;
    let result = part(daemon.addr, daemon.pid()).await;
    let stopped = daemon.stop().await;
    let value = result?;
    stopped?;
    Ok(value)
}

/// Starts `n` daemons of `binary` on the database `db` one after the other, runs `part`
/// against them (their addresses and process ids), then stops them; the part's error first.
async fn on_replicas<T, F>(binary: &Path, db: &str, n: usize, part: F) -> anyhow::Result<T>
where
    F: AsyncFnOnce(&[SocketAddr], &[u32]) -> anyhow::Result<T>,
{
    let mut daemons = Vec::with_capacity(n);
    for _ in 0..n {
        daemons.push(Daemon::start(binary, db).await?);
    }
    let addrs: Vec<SocketAddr> = daemons.iter().map(|d| d.addr).collect();
    let pids: Vec<u32> = daemons.iter().map(Daemon::pid).collect();
    let result = part(&addrs, &pids).await;
    let mut stopped = Ok(());
    for daemon in daemons {
        let s = daemon.stop().await;
        if stopped.is_ok() {
            stopped = s;
        }
    }
    let value = result?;
    stopped?;
    Ok(value)
}

/// What the parts measured.
#[derive(Default)]
struct Parts {
    a: Option<(PartA, PartA)>,
    /// Part B on the daemon under test, then on the baseline daemon if given.
    b: Vec<PartB>,
    /// Part B on PostgreSQL, with one daemon and with two ([`Options::postgres`]).
    b_postgres: Vec<PartB>,
    c: Option<dashboards::PartC>,
    d: Option<cancel::PartD>,
    e: Option<storage::PartE>,
}

async fn parts(
    seed: u64,
    options: &Options,
    problems: &[Arc<Problem>],
    dir: &Path,
) -> anyhow::Result<Parts> {
    let wants = |part: Part| options.only.is_none_or(|only| only == part);
    let k = options.instances.clamp(1, MAX_MISSIONS);
    let team1 = &problems[0];
    let daemon = options.daemon.as_path();
    let mut out = Parts::default();
    if wants(Part::Latency) {
        println!(
            "A. {WARMUP} ask/observe cycles, then {MEASURED} measured, on {}: cmtab and, interleaved with it, random as the baseline",
            team1.name
        );
        let db = dir.join("latency.db");
        out.a = Some(
            on_daemon(daemon, &db, async |addr, _| {
                let mut client = Client::new(addr);
                let mut metrics = Client::new(addr);
                let mut both = part_a(
                    &mut client,
                    &mut metrics,
                    team1,
                    &[("cmtab", seed), ("random", seed.wrapping_add(1))],
                )
                .await?;
                let random = both.pop().context("the random mission")?;
                let cmtab = both.pop().context("the cmtab mission")?;
                Ok((cmtab, random))
            })
            .await?,
        );
    }
    if wants(Part::Throughput) {
        let mut binaries = vec![("", daemon)];
        if let Some(baseline) = &options.baseline_daemon {
            binaries.push(("baseline-", baseline.as_path()));
        }
        for (label, binary) in binaries {
            println!(
                "B. {k} concurrent cmtab missions, {CYCLES_PER_MISSION} cycles each (deadline {} s), on {}",
                DEADLINE.as_secs(),
                binary.display()
            );
            let db = dir.join(format!("{label}throughput.db"));
            let b = on_daemon(binary, &db, async |addr, pid| {
                part_b(&[addr], &[pid], problems, k, seed).await
            })
            .await?;
            out.b.push(b);
        }
        if let Some(server) = &options.postgres {
            for replicas in [1, 2] {
                println!(
                    "B. the same on PostgreSQL, {replicas} daemon{} on one fresh database, mission i on daemon i mod {replicas}",
                    if replicas == 1 { "" } else { "s" }
                );
                let db = postgres::Scratch::create(server).await?;
                let measured = on_replicas(daemon, &db.url, replicas, async |addrs, pids| {
                    part_b(addrs, pids, problems, k, seed).await
                })
                .await;
                db.drop_database().await?;
                out.b_postgres.push(measured?);
            }
        }
    }
    if wants(Part::Dashboards) && options.dashboards > 0 {
        println!(
            "C. {WARMUP} ask/observe cycles on {}, then blocks without and with {} dashboards polling",
            team1.name, options.dashboards
        );
        let db = dir.join("dashboards.db");
        out.c = Some(
            on_daemon(daemon, &db, async |addr, _| {
                let mut client = Client::new(addr);
                let mut metrics = Client::new(addr);
                dashboards::part_c(
                    addr,
                    &mut client,
                    &mut metrics,
                    team1,
                    seed.wrapping_add(2),
                    options.dashboards,
                )
                .await
            })
            .await?,
        );
    }
    if wants(Part::Cancel) {
        println!(
            "D. {} cycles on {} with cmtab, then a heavy mission's asks given up after 2 s beside its paced cycles",
            cancel::LIGHT_WARMUP,
            team1.name
        );
        let db = dir.join("cancel.db");
        out.d = Some(
            on_daemon(daemon, &db, async |addr, _| {
                let mut client = Client::new(addr);
                let mut metrics = Client::new(addr);
                cancel::part_d(addr, &mut client, &mut metrics, team1, seed.wrapping_add(3)).await
            })
            .await?,
        );
    }
    if wants(Part::Storage) {
        out.e =
            Some(storage::part_e(daemon, dir, team1, seed.wrapping_add(4), options.trials).await?);
    }
    Ok(out)
}

/// Runs the benchmark: each part on a daemon process and a database of its own.
pub fn run(seed: u64, options: &Options) -> anyhow::Result<Value> {
    let wants = |part: Part| options.only.is_none_or(|only| only == part);
    ensure!(
        options.only != Some(Part::Dashboards) || options.dashboards > 0,
        "nothing to run: part C needs at least one dashboard"
    );
    ensure!(
        options.baseline_daemon.is_none() || wants(Part::Throughput),
        "--baseline-daemon is compared in part B (throughput), which this run leaves out"
    );
    ensure!(
        options.postgres.is_none() || wants(Part::Throughput),
        "--postgres runs part B (throughput), which this run leaves out"
    );
    let names: Vec<String> = (1..=6).map(|i| format!("paper-team-{i}")).collect();
    let problems: Vec<Arc<Problem>> = paper_problems(Some(&names))?
        .into_iter()
        .map(Arc::new)
        .collect();
    let dir = tempfile::Builder::new()
        .prefix("cocoa-bench-http-")
        .tempdir()
        .context("cannot create a temporary directory")?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(CLIENT_WORKERS)
        .enable_all()
        .build()?;
    let cores = std::thread::available_parallelism().map_or(0, std::num::NonZeroUsize::get);
    let load_start = load_average();
    let total = Instant::now();
    println!(
        "HTTP benchmark: daemon {} on the loopback{}; {cores} cores, the clients on a runtime with {CLIENT_WORKERS} workers; load average {} at the start",
        options.daemon.display(),
        options
            .baseline_daemon
            .as_ref()
            .map_or(String::new(), |b| format!(
                ", baseline daemon {}",
                b.display()
            )),
        load_start.map_or("unknown".to_string(), |l| format!("{l:.2}"))
    );
    let measured = runtime.block_on(async {
        tokio::select! {
            parts = parts(seed, options, &problems, dir.path()) => parts,
            signal = tokio::signal::ctrl_c() => {
                signal.context("cannot listen for Ctrl-C")?;
                bail!("interrupted: the daemons were killed")
            }
        }
    });
    // The daemons are stopped (or killed, on an error) by now; their files go with the directory.
    drop(runtime);
    let db_bytes = file_sizes(dir.path());
    dir.close()
        .context("cannot remove the temporary directory")?;
    let parts = measured?;
    let load_end = load_average();
    let mut out = json!({
        "machine": {
            "available_parallelism": cores,
            "client_runtime_workers": CLIENT_WORKERS,
            "load_average_1m_start": load_start,
            "load_average_1m_end": load_end,
        },
        "seed": seed,
        "daemon": options.daemon.display().to_string(),
        "baseline_daemon": options.baseline_daemon.as_ref().map(|b| b.display().to_string()),
        "http_client": "reqwest, HTTP/1.1 keep-alive, 127.0.0.1",
    });
    if let Some((cmtab, random)) = &parts.a {
        let (a_cmtab, a_random, ratios) = part_a_report(cmtab, random);
        print_part_a(&a_cmtab, &a_random, &ratios);
        out["part_a"] = json!({
            "problem": problems[0].name,
            "cmtab": a_cmtab,
            "random": a_random,
            "ratio_cmtab_over_random": ratios,
        });
    }
    let b_json: Vec<Value> = parts.b.iter().map(part_b_json).collect();
    for ((b, json), name) in parts
        .b
        .iter()
        .zip(&b_json)
        .zip(["daemon", "baseline daemon"])
    {
        if options.baseline_daemon.is_some() {
            println!();
            println!("B on the {name}:");
        }
        print_part_b(b, json);
    }
    if let [new, baseline] = &b_json[..] {
        let ratio = |v: &Value| v.as_f64().unwrap_or(f64::NAN);
        let whole = ratio(&new["cycles_per_second"]) / ratio(&baseline["cycles_per_second"]);
        let steady = ratio(&new["steady"]["cycles_per_second"])
            / ratio(&baseline["steady"]["cycles_per_second"]);
        println!();
        println!(
            "B, daemon / baseline daemon: {:.1} / {:.1} cycles/s = {whole:.2}x over the whole run; steady window {:.1} / {:.1} = {steady:.2}x",
            ratio(&new["cycles_per_second"]),
            ratio(&baseline["cycles_per_second"]),
            ratio(&new["steady"]["cycles_per_second"]),
            ratio(&baseline["steady"]["cycles_per_second"]),
        );
        out["part_b_baseline"] = baseline.clone();
        out["part_b_ratio_over_baseline"] = json!({
            "cycles_per_second": whole,
            "steady_cycles_per_second": steady,
        });
    }
    let first_b = b_json.into_iter().next();
    if !parts.b_postgres.is_empty() {
        let mut rows = Vec::new();
        for b in &parts.b_postgres {
            let n = b.cpu_seconds.len();
            println!();
            println!(
                "B on PostgreSQL with {n} daemon{}:",
                if n == 1 { "" } else { "s" }
            );
            let json = part_b_json(b);
            print_part_b(b, &json);
            rows.push(json);
        }
        println!();
        println!(
            "B, cycles per second (whole run / steady window), and the CPU of each daemon process:"
        );
        let line = |label: &str, v: &Value| {
            let cpu: Vec<String> = v["daemon_cpu_seconds"]
                .as_array()
                .map(|a| {
                    a.iter()
                        .zip(v["daemon_cpu_cores"].as_array().into_iter().flatten())
                        .map(|(s, c)| {
                            format!(
                                "{:.1} s = {:.2} cores",
                                s.as_f64().unwrap_or(f64::NAN),
                                c.as_f64().unwrap_or(f64::NAN)
                            )
                        })
                        .collect()
                })
                .unwrap_or_default();
            println!(
                "  {label:<28} {:>7.1} / {:>7.1}   {}",
                v["cycles_per_second"].as_f64().unwrap_or(f64::NAN),
                v["steady"]["cycles_per_second"]
                    .as_f64()
                    .unwrap_or(f64::NAN),
                cpu.join(", ")
            );
        };
        if let Some(b) = &first_b {
            line("SQLite, 1 daemon", b);
        }
        for row in &rows {
            let n = row["daemons"].as_u64().unwrap_or(0);
            line(
                &format!("PostgreSQL, {n} daemon{}", if n == 1 { "" } else { "s" }),
                row,
            );
        }
        println!(
            "  (the PostgreSQL server's own processes are not counted; they ran on the same machine)"
        );
        out["part_b_postgres"] = json!(rows);
    }
    if let Some(b) = first_b {
        out["part_b"] = b;
    }
    if let Some(c) = &parts.c {
        let mut c_json = dashboards::part_c_json(c);
        c_json["problem"] = json!(problems[0].name);
        println!();
        dashboards::print_part_c(&c_json);
        out["part_c"] = c_json;
    }
    if let Some(d) = &parts.d {
        let d_json = cancel::part_d_json(d);
        println!();
        cancel::print_part_d(&d_json);
        out["part_d"] = d_json;
    }
    if let Some(e) = &parts.e {
        let mut e_json = storage::part_e_json(e);
        e_json["problem"] = json!(problems[0].name);
        println!();
        storage::print_part_e(&e_json);
        out["part_e"] = e_json;
    }
    let seconds = total.elapsed().as_secs_f64();
    println!(
        "machine: {cores} cores, load average {} at the start and {} at the end; databases at the end: {:.1} MB; whole benchmark {seconds:.1} s",
        load_start.map_or("unknown".to_string(), |l| format!("{l:.2}")),
        load_end.map_or("unknown".to_string(), |l| format!("{l:.2}")),
        db_bytes as f64 / 1e6
    );
    if let Some(b) = parts.b_postgres.iter().find(|b| b.load.completed() == 0) {
        bail!(
            "part B completed no cycle on PostgreSQL with {} daemons",
            b.cpu_seconds.len()
        );
    }
    if let Some(b) = parts.b.iter().find(|b| b.load.completed() == 0) {
        bail!(
            "part B completed no cycle on one of the daemons ({} missions)",
            b.missions
        );
    }
    out["database_bytes"] = json!(db_bytes);
    out["seconds"] = json!(seconds);
    Ok(out)
}

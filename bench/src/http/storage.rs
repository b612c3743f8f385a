//! Part E of `cocoa-bench http`: what the daemon writes to storage as a mission grows, how long
//! its first ask takes after a restart, and what the ask handler costs outside the engine.
//!
//! For each of [`STRATEGIES`], on a daemon and a database of its own, one `paper-team-1`
//! mission (horizon: the trials) is driven through `trials` ask/observe cycles (1,500 by
//! default) with the ground truth's expected rewards. Over the [`WINDOW`] cycles ending at each
//! mark (a fifteenth, a third and all of the trials: 100, 500 and 1,500 by default) the daemon
//! process's `/proc/<pid>/io` is read just before and just after each ask and each observation:
//! `write_bytes`, the bytes it caused to be written to storage; and `/metrics` before and after
//! each ask (outside the `/proc` readings): the ask route's handler time (`cocoa_http_request_duration_seconds_sum`) minus the engine's
//! suggest time (`cocoa_suggest_duration_seconds_sum`, its count checked to grow by one) is the
//! handler's time outside the engine. Only this client talks to the daemon, so each difference
//! is that request's.
//!
//! Beside `write_bytes`, the bytes SQLite itself wrote are read from the database's WAL (see
//! [`super::wal`]): the frames appended to the log and the pages checkpoints copied into the
//! database file — SQLite's page writes. `write_bytes` counts 4 KB blocks of the files: a WAL
//! frame is 4,120 bytes, so three frames touch four blocks. The daemon runs with [`QUIET_LOG`]
//! (no per-request log line).
//!
//! After the last cycle the daemon is stopped (SIGTERM, its graceful shutdown, which leaves
//! the engines' factors in its factor cache) and started again on the same file; once it
//! answers `/healthz`, the first ask is timed (client side), with its engine time from
//! `/metrics`.

use indicatif::{ProgressBar, ProgressStyle};

use super::daemon::Io;
use super::wal::{Wal, WalState};
use super::*;

/// The daemon's log filter: warnings, and the line that says where it listens.
const QUIET_LOG: &str = "warn,cocoa::cli::serve=info";

/// The strategies measured, each on a mission of its own.
const STRATEGIES: [&str; 2] = ["allocation-ucb", "cmtab"];
/// Cycles measured at each mark (those ending at it).
pub(crate) const WINDOW: usize = 20;
/// The targets printed beside the figures.
const TARGET_BYTES_PER_REQUEST: f64 = 16.0 * 1024.0;
const TARGET_FIRST_ASK: Duration = Duration::from_millis(300);
const TARGET_OUTSIDE_ENGINE_P50: Duration = Duration::from_millis(2);

/// The marks for `trials` trials: a fifteenth, a third and all of them, each at least a window.
fn marks(trials: usize) -> Vec<usize> {
    let mut marks: Vec<usize> = [trials.div_ceil(15), trials.div_ceil(3), trials]
        .into_iter()
        .map(|m| m.max(WINDOW))
        .collect();
    marks.dedup();
    marks
}

/// What one request wrote: 4 KB blocks as the kernel counts them, and SQLite's own writes.
#[derive(Debug, Clone, Copy)]
struct Written {
    write_bytes: u64,
    sqlite: u64,
}

/// The daemon's I/O counters and its database's WAL, read around a request.
struct Probe {
    pid: u32,
    wal: Wal,
}

impl Probe {
    fn of(daemon: &Daemon, db: &Path) -> Probe {
        Probe {
            pid: daemon.pid(),
            wal: Wal::of(db),
        }
    }

    fn read(&self) -> anyhow::Result<(Io, WalState)> {
        Ok((Io::of(self.pid)?, self.wal.state()?))
    }

    fn since(&self, (io, wal): (Io, WalState)) -> anyhow::Result<Written> {
        let (io_now, wal_now) = self.read()?;
        Ok(Written {
            write_bytes: io_now.since(io).write_bytes,
            sqlite: self.wal.written(wal, wal_now)?,
        })
    }
}

/// One measured cycle.
struct Sample {
    ask: Written,
    observe: Written,
    /// Ask handler time minus engine suggest time, seconds.
    outside_engine: f64,
    ask_client: f64,
}

/// The cycles measured at one mark.
struct Mark {
    trials: usize,
    samples: Vec<Sample>,
}

/// The first ask after the restart.
struct Restart {
    /// From the spawn until the daemon answered `/healthz`.
    ready_seconds: f64,
    ask_client: f64,
    suggest_engine: f64,
    outside_engine: f64,
    ask: Written,
}

pub(super) struct Mission {
    strategy: &'static str,
    seconds: f64,
    marks: Vec<Mark>,
    restart: Restart,
    database_bytes: u64,
    /// What the last graceful stop left in the factor cache.
    factor_cache_bytes: u64,
}

pub(super) struct PartE {
    trials: usize,
    missions: Vec<Mission>,
}

/// One ask with the daemon's `/proc/<pid>/io` read around it and `/metrics` outside that.
async fn measured_ask(
    client: &mut Client,
    metrics: &mut Client,
    probe: &Probe,
    id: i64,
    number: i64,
) -> anyhow::Result<(Value, Written, Reading, Reading, f64)> {
    let (before, _) = read_metrics(metrics).await?;
    let start = probe.read()?;
    let (trial, t_ask) = ask_trial(client, id, number).await?;
    let written = probe.since(start)?;
    let (after, _) = read_metrics(metrics).await?;
    ensure!(
        after.suggest_count - before.suggest_count == 1.0,
        "cocoa_suggest_duration_seconds_count grew by {} over one ask",
        after.suggest_count - before.suggest_count
    );
    Ok((trial, written, before, after, t_ask))
}

fn outside_engine(before: &Reading, after: &Reading) -> f64 {
    (after.ask_sum - before.ask_sum) - (after.suggest_sum - before.suggest_sum)
}

async fn mission(
    binary: &Path,
    db: &Path,
    problem: &Problem,
    strategy: &'static str,
    seed: u64,
    trials: usize,
) -> anyhow::Result<Mission> {
    let marks = marks(trials);
    let daemon = Daemon::start_logging(binary, db, QUIET_LOG).await?;
    let probe = Probe::of(&daemon, db);
    let mut client = Client::new(daemon.addr);
    let mut metrics = Client::new(daemon.addr);
    let bar = ProgressBar::new(trials as u64);
    bar.set_style(ProgressStyle::with_template(
        "{prefix:>15} {bar:40} {pos}/{len} trials {elapsed}",
    )?);
    bar.set_prefix(strategy);
    let driven = async {
        let mut body = mission_body(
            problem,
            strategy,
            seed,
            &format!("bench-http storage {strategy}"),
        );
        body["horizon"] = json!(trials);
        let id = create_mission(&mut client, &body).await?;
        let start = Instant::now();
        let mut measured: Vec<Mark> = marks
            .iter()
            .map(|&m| Mark {
                trials: m,
                samples: Vec::with_capacity(WINDOW),
            })
            .collect();
        for n in 1..=trials {
            let number = n as i64;
            match measured
                .iter_mut()
                .find(|m| n + WINDOW > m.trials && n <= m.trials)
            {
                Some(mark) => {
                    let (trial, ask, before, after, ask_client) =
                        measured_ask(&mut client, &mut metrics, &probe, id, number).await?;
                    let start = probe.read()?;
                    observe_trial(&mut client, problem, id, &trial).await?;
                    let observe = probe.since(start)?;
                    mark.samples.push(Sample {
                        ask,
                        observe,
                        outside_engine: outside_engine(&before, &after),
                        ask_client,
                    });
                }
                None => {
                    strict_cycle(&mut client, problem, id, number).await?;
                }
            }
            bar.inc(1);
        }
        Ok::<_, anyhow::Error>((id, start.elapsed().as_secs_f64(), measured))
    }
    .await;
    bar.finish_and_clear();
    let stopped = daemon.stop().await;
    let (id, seconds, measured) = driven?;
    stopped?;

    let daemon = Daemon::start_logging(binary, db, QUIET_LOG).await?;
    let ready_seconds = daemon.ready_seconds;
    let probe = Probe::of(&daemon, db);
    let mut client = Client::new(daemon.addr);
    let mut metrics = Client::new(daemon.addr);
    let first = measured_ask(&mut client, &mut metrics, &probe, id, trials as i64 + 1).await;
    let stopped = daemon.stop().await;
    let (_, ask, before, after, ask_client) = first?;
    stopped?;
    // The daemon's default factor cache, beside the database.
    let factor_cache = cocoa::startup::default_factor_cache(&cocoa::store::Db::Sqlite(db.into()))
        .context("a SQLite database has a factor cache")?;
    Ok(Mission {
        strategy,
        seconds,
        marks: measured,
        restart: Restart {
            ready_seconds,
            ask_client,
            suggest_engine: after.suggest_sum - before.suggest_sum,
            outside_engine: outside_engine(&before, &after),
            ask,
        },
        database_bytes: file_sizes(db.parent().context("the database has a directory")?)
            - file_sizes(&factor_cache),
        factor_cache_bytes: file_sizes(&factor_cache),
    })
}

/// Runs part E: each strategy's mission on a daemon and database of its own, in `dir`.
pub(super) async fn part_e(
    binary: &Path,
    dir: &Path,
    problem: &Problem,
    seed: u64,
    trials: usize,
) -> anyhow::Result<PartE> {
    ensure!(
        trials >= WINDOW,
        "part E needs at least {WINDOW} trials (its measured window)"
    );
    let marks: Vec<String> = marks(trials).iter().map(ToString::to_string).collect();
    println!(
        "E. {trials} ask/observe cycles on {} with each of {}, the {WINDOW} cycles ending at {} trials measured; then a restart",
        problem.name,
        STRATEGIES.join(", "),
        marks.join(", ")
    );
    let mut missions = Vec::with_capacity(STRATEGIES.len());
    for (k, strategy) in STRATEGIES.into_iter().enumerate() {
        // A directory per mission, so that its database's size is its own.
        let own = dir.join(format!("storage-{strategy}"));
        std::fs::create_dir_all(&own)
            .with_context(|| format!("cannot create {}", own.display()))?;
        let db = own.join("cocoa.db");
        missions.push(
            mission(
                binary,
                &db,
                problem,
                strategy,
                seed.wrapping_add(k as u64),
                trials,
            )
            .await?,
        );
    }
    Ok(PartE { trials, missions })
}

fn mean(values: impl Iterator<Item = u64>) -> f64 {
    let (sum, n) = values.fold((0u64, 0usize), |(s, n), v| (s + v, n + 1));
    sum as f64 / n.max(1) as f64
}

fn mark_json(m: &Mark) -> Value {
    let outside: Vec<f64> = m.samples.iter().map(|s| s.outside_engine).collect();
    let ask_client: Vec<f64> = m.samples.iter().map(|s| s.ask_client).collect();
    let first = m.trials + 1 - m.samples.len();
    json!({
        "trials": m.trials,
        "cycles": [first, m.trials],
        "ask_write_bytes_mean": mean(m.samples.iter().map(|s| s.ask.write_bytes)),
        "observe_write_bytes_mean": mean(m.samples.iter().map(|s| s.observe.write_bytes)),
        "ask_sqlite_bytes_mean": mean(m.samples.iter().map(|s| s.ask.sqlite)),
        "observe_sqlite_bytes_mean": mean(m.samples.iter().map(|s| s.observe.sqlite)),
        "ask_outside_engine": stats(&outside),
        "ask_client": stats(&ask_client),
    })
}

pub(super) fn part_e_json(e: &PartE) -> Value {
    let missions: Vec<Value> = e
        .missions
        .iter()
        .map(|m| {
            let marks: Vec<Value> = m.marks.iter().map(mark_json).collect();
            let last = marks.last().cloned().unwrap_or(Value::Null);
            let first = marks.first().cloned().unwrap_or(Value::Null);
            let growth = |key: &str| ms_or_nan(&last, key) / ms_or_nan(&first, key);
            let worst = ms_or_nan(&last, "ask_write_bytes_mean")
                .max(ms_or_nan(&last, "observe_write_bytes_mean"));
            let worst_sqlite =
                ms_or_nan(&last, "ask_sqlite_bytes_mean")
                    .max(ms_or_nan(&last, "observe_sqlite_bytes_mean"));
            let first_ask_ms = m.restart.ask_client * 1e3;
            let outside_p50 = ms(&last["ask_outside_engine"], "p50_ms");
            json!({
                "strategy": m.strategy,
                "seconds": m.seconds,
                "marks": marks,
                "write_bytes_last_over_first_mark": {
                    "ask": growth("ask_write_bytes_mean"),
                    "observe": growth("observe_write_bytes_mean"),
                },
                "restart": {
                    "ready_seconds": m.restart.ready_seconds,
                    "first_ask_client_ms": first_ask_ms,
                    "first_ask_suggest_engine_ms": m.restart.suggest_engine * 1e3,
                    "first_ask_outside_engine_ms": m.restart.outside_engine * 1e3,
                    "first_ask_write_bytes": m.restart.ask.write_bytes,
                    "first_ask_sqlite_bytes": m.restart.ask.sqlite,
                },
                "database_bytes": m.database_bytes,
                "factor_cache_bytes": m.factor_cache_bytes,
                "within_target": {
                    "write_bytes_per_request": worst <= TARGET_BYTES_PER_REQUEST,
                    "sqlite_bytes_per_request": worst_sqlite <= TARGET_BYTES_PER_REQUEST,
                    "first_ask_after_restart": first_ask_ms <= TARGET_FIRST_ASK.as_secs_f64() * 1e3,
                    "ask_outside_engine_p50": outside_p50 <= TARGET_OUTSIDE_ENGINE_P50.as_secs_f64() * 1e3,
                },
            })
        })
        .collect();
    json!({
        "trials": e.trials,
        "window_cycles": WINDOW,
        "targets": {
            "write_bytes_per_request_at_last_mark": TARGET_BYTES_PER_REQUEST,
            "flat": true,
            "first_ask_after_restart_ms": TARGET_FIRST_ASK.as_secs_f64() * 1e3,
            "ask_outside_engine_p50_ms": TARGET_OUTSIDE_ENGINE_P50.as_secs_f64() * 1e3,
        },
        "missions": missions,
    })
}

fn ms_or_nan(v: &Value, key: &str) -> f64 {
    v[key].as_f64().unwrap_or(f64::NAN)
}

fn verdict(ok: &Value) -> &'static str {
    if ok == true { "met" } else { "MISSED" }
}

pub(super) fn print_part_e(e: &Value) {
    let kb = |v: &Value, key: &str| ms_or_nan(v, key) / 1024.0;
    println!(
        "E. storage: {} trials, means over the {} cycles ending at each mark; targets: per request flat and <= {:.0} KB at the last mark, first ask after a restart <= {:.0} ms, ask outside the engine p50 <= {:.0} ms",
        e["trials"],
        e["window_cycles"],
        TARGET_BYTES_PER_REQUEST / 1024.0,
        TARGET_FIRST_ASK.as_secs_f64() * 1e3,
        TARGET_OUTSIDE_ENGINE_P50.as_secs_f64() * 1e3,
    );
    for m in e["missions"].as_array().into_iter().flatten() {
        println!(
            " {} ({:.1} s of cycles)",
            m["strategy"].as_str().unwrap_or(""),
            ms_or_nan(m, "seconds")
        );
        println!(
            "  {:>8} {:>14} {:>14} {:>14} {:>14} {:>12} {:>12}",
            "trials",
            "ask write KB",
            "obs write KB",
            "ask SQLite KB",
            "obs SQLite KB",
            "outside p50",
            "ask p50"
        );
        for mark in m["marks"].as_array().into_iter().flatten() {
            println!(
                "  {:>8} {:>14.1} {:>14.1} {:>14.1} {:>14.1} {:>9.2} ms {:>9.2} ms",
                mark["trials"],
                kb(mark, "ask_write_bytes_mean"),
                kb(mark, "observe_write_bytes_mean"),
                kb(mark, "ask_sqlite_bytes_mean"),
                kb(mark, "observe_sqlite_bytes_mean"),
                ms(&mark["ask_outside_engine"], "p50_ms"),
                ms(&mark["ask_client"], "p50_ms"),
            );
        }
        let growth = &m["write_bytes_last_over_first_mark"];
        let ok = &m["within_target"];
        println!(
            "  write bytes per request, last mark / first: ask {:.2}x, observe {:.2}x; <= {:.0} KB at the last mark: by SQLite's writes {}, by 4 KB blocks {}",
            ms_or_nan(growth, "ask"),
            ms_or_nan(growth, "observe"),
            TARGET_BYTES_PER_REQUEST / 1024.0,
            verdict(&ok["sqlite_bytes_per_request"]),
            verdict(&ok["write_bytes_per_request"]),
        );
        let r = &m["restart"];
        println!(
            "  after a restart (ready in {:.2} s): first ask {:.1} ms (engine {:.1} ms, outside it {:.1} ms; {:.1} KB written): <= {:.0} ms: {}",
            ms_or_nan(r, "ready_seconds"),
            ms_or_nan(r, "first_ask_client_ms"),
            ms_or_nan(r, "first_ask_suggest_engine_ms"),
            ms_or_nan(r, "first_ask_outside_engine_ms"),
            kb(r, "first_ask_write_bytes"),
            TARGET_FIRST_ASK.as_secs_f64() * 1e3,
            verdict(&ok["first_ask_after_restart"]),
        );
        println!(
            "  ask outside the engine, p50 at the last mark: {}; database {:.1} MB, factor cache {:.1} MB",
            verdict(&ok["ask_outside_engine_p50"]),
            ms_or_nan(m, "database_bytes") / 1e6,
            ms_or_nan(m, "factor_cache_bytes") / 1e6,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn marks_are_a_fifteenth_a_third_and_all_at_least_a_window() {
        assert_eq!(marks(1500), vec![100, 500, 1500]);
        assert_eq!(marks(60), vec![20, 60]);
        assert_eq!(marks(20), vec![20]);
    }
}

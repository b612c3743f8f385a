//! Part D of `cocoa-bench http`: do requests whose clients gave up keep the engine busy?
//!
//! The attack: a heavy mission (16 tasks, 16 species of 15 robots, 4 traits, `allocation-ucb`
//! with a large allocation search: [`HEAVY_STARTS`] random starts over up to [`HEAVY_ROWS`]
//! rows, so that one suggestion takes seconds once [`HEAVY_OBSERVED`] observations are in)
//! receives [`ATTACKS`] asks one after the other, each from a client that gives up after
//! [`GIVE_UP`] and closes its connection (a client timing out and retrying). Meanwhile a light
//! mission (`paper-team-1`, `cmtab`, warmed up with [`LIGHT_WARMUP`] cycles) runs paced
//! ask/observe cycles, one every [`PACE`], on a connection of its own. Its ask latency is
//! measured for [`BASELINE`] cycles before the attack (the heavy mission created and warmed up,
//! nothing running) and for every cycle during it, in the same run on the same daemon: the
//! ratio of the medians says how much the abandoned work slowed the live mission down.
//!
//! One second after the last client gave up, `cocoa_engine_jobs_running` is read from
//! `/metrics`: the engine jobs still running for requests nobody waits for (0 when abandoned
//! work is cancelled). It is then polled until it reaches 0, for at most [`IDLE_PATIENCE`].

use super::*;

/// Asks whose clients give up.
const ATTACKS: usize = 6;
/// How long each of them waits for its answer.
const GIVE_UP: Duration = Duration::from_secs(2);
/// Light cycles measured before the attack.
const BASELINE: usize = 40;
/// Light cycles before anything is measured.
pub(super) const LIGHT_WARMUP: usize = 20;
/// One light cycle starts every `PACE` (a cycle takes well under that).
const PACE: Duration = Duration::from_millis(100);
/// Observations of the heavy mission before the attack (its first `initial_random` asks are
/// random and cheap).
const HEAVY_OBSERVED: usize = 3;
/// The most random starts and searched rows the options allow: within the documented ranges,
/// an ask on this team still takes seconds.
const HEAVY_STARTS: u64 = 1000;
const HEAVY_TASKS: usize = 16;
const HEAVY_SPECIES: usize = 16;
const HEAVY_ROWS: u64 = 1_000_000;
/// Longest wait for the engine to become idle after the attack.
const IDLE_PATIENCE: Duration = Duration::from_secs(120);

/// The heavy mission: 16 tasks, 16 species of 15 robots with traits drawn from `seed`.
fn heavy_body(seed: u64) -> Value {
    let mut state = seed | 1;
    let mut draw = move || {
        // xorshift64: a fixed, seedable sequence for the traits.
        state ^= state << 13;
        state ^= state >> 7;
        state ^= state << 17;
        0.5 + (state % 1000) as f64 / 400.0
    };
    let species: Vec<Value> = (0..HEAVY_SPECIES)
        .map(|s| json!({"name": format!("s{s}"), "count": 15, "traits": (0..4).map(|_| draw()).collect::<Vec<_>>()}))
        .collect();
    json!({
        "name": "part D heavy",
        "tasks": (0..HEAVY_TASKS).map(|m| format!("t{m}")).collect::<Vec<_>>(),
        "traits": ["a", "b", "c", "d"],
        "species": species,
        "strategy": "allocation-ucb",
        "strategy_options": {
            "initial_random": HEAVY_OBSERVED,
            "random_starts": HEAVY_STARTS,
            "max_rows": HEAVY_ROWS,
        },
        "horizon": HORIZON,
        "seed": seed >> 11,
    })
}

/// Client latencies of light cycles, in seconds.
#[derive(Default)]
struct Cycles {
    ask: Vec<f64>,
    observe: Vec<f64>,
}

/// One abandoned ask: its status if it was answered within [`GIVE_UP`] (a trial answered in
/// time is abandoned at once, so that the next ask computes again), and its client time.
#[derive(Debug, Clone)]
pub(super) struct Attack {
    answered: Option<u16>,
    seconds: f64,
}

pub(super) struct PartD {
    baseline_ask: Vec<f64>,
    attack_ask: Vec<f64>,
    baseline_observe: Vec<f64>,
    attack_observe: Vec<f64>,
    attacks: Vec<Attack>,
    /// `cocoa_engine_jobs_running` one second after the last client gave up.
    jobs_after_1s: f64,
    /// Seconds from the last give-up until the gauge read 0 (None: not within the patience).
    idle_after: Option<f64>,
    heavy_warmup_seconds: f64,
}

async fn engine_jobs(metrics: &mut Client) -> anyhow::Result<f64> {
    let answer = metrics.get("/metrics").await?;
    ensure!(answer.ok(), "GET /metrics: status {}", answer.status);
    samples(&String::from_utf8_lossy(&answer.body))
        .get("cocoa_engine_jobs_running")
        .copied()
        .context("/metrics has no cocoa_engine_jobs_running")
}

/// Paced light cycles until `stop` is set (or `count` cycles, if given); appends the ask and
/// observe latencies. Returns the next trial number.
async fn light_cycles(
    client: &mut Client,
    problem: &Problem,
    id: i64,
    mut next: i64,
    count: Option<usize>,
    stop: &std::sync::atomic::AtomicBool,
    out: &mut Cycles,
) -> anyhow::Result<i64> {
    let mut done = 0;
    while count.is_none_or(|c| done < c) && !stop.load(std::sync::atomic::Ordering::SeqCst) {
        let started = Instant::now();
        let (t_ask, t_obs) = strict_cycle(client, problem, id, next).await?;
        out.ask.push(t_ask);
        out.observe.push(t_obs);
        next += 1;
        done += 1;
        tokio::time::sleep(PACE.saturating_sub(started.elapsed())).await;
    }
    Ok(next)
}

pub(super) async fn part_d(
    addr: SocketAddr,
    client: &mut Client,
    metrics: &mut Client,
    problem: &Problem,
    seed: u64,
) -> anyhow::Result<PartD> {
    let light = create_mission(
        client,
        &mission_body(problem, "cmtab", seed, "part D light"),
    )
    .await?;
    let mut next = 1;
    let never = std::sync::atomic::AtomicBool::new(false);
    next = light_cycles(
        client,
        problem,
        light,
        next,
        Some(LIGHT_WARMUP),
        &never,
        &mut Cycles::default(),
    )
    .await?;

    // The heavy mission, warmed up to the point where a suggestion takes seconds.
    let heavy = create_mission(client, &heavy_body(seed)).await?;
    let warm = Instant::now();
    for k in 0..HEAVY_OBSERVED {
        let (answer, _) = ask(client, heavy).await?;
        ensure!(
            answer.status == 201,
            "heavy ask {}: status {}: {}",
            k + 1,
            answer.status,
            answer.text()
        );
        let trial = answer.json()?;
        let number = trial["number"].as_i64().context("no trial number")?;
        let rewards: Vec<f64> = (0..HEAVY_TASKS)
            .map(|m| ((m + k) % 5) as f64 / 5.0)
            .collect();
        let (answer, _) = observe(client, heavy, number, &rewards).await?;
        ensure!(
            answer.ok(),
            "heavy observe: status {}: {}",
            answer.status,
            answer.text()
        );
    }
    let heavy_warmup_seconds = warm.elapsed().as_secs_f64();

    let mut baseline = Cycles::default();
    next = light_cycles(
        client,
        problem,
        light,
        next,
        Some(BASELINE),
        &never,
        &mut baseline,
    )
    .await?;

    // The attack, with the light mission's cycles running beside it.
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let attacker = {
        let stop = stop.clone();
        tokio::spawn(async move {
            let mut attacks = Vec::new();
            for _ in 0..ATTACKS {
                // A fresh connection per attempt, dropped when the client gives up.
                let mut impatient = Client::new(addr);
                let sent = Instant::now();
                let answered = tokio::time::timeout(
                    GIVE_UP,
                    impatient.post_empty(&format!("/v1/missions/{heavy}/trials")),
                )
                .await;
                let answered = match answered {
                    Ok(Ok(answer)) => {
                        // Answered in time: abandon the trial, so that the next ask computes
                        // again instead of handing out this pending one.
                        if answer.status == 201
                            && let Some(number) =
                                answer.json().ok().and_then(|t| t["number"].as_i64())
                        {
                            let _ = impatient
                                .post_empty(&format!(
                                    "/v1/missions/{heavy}/trials/{number}/abandon"
                                ))
                                .await;
                        }
                        Some(answer.status)
                    }
                    Ok(Err(_)) => Some(0),
                    Err(_) => None,
                };
                drop(impatient);
                attacks.push(Attack {
                    answered,
                    seconds: sent.elapsed().as_secs_f64(),
                });
            }
            let gave_up = Instant::now();
            // The light cycles go on for the second after the last give-up too.
            tokio::time::sleep(Duration::from_secs(1)).await;
            stop.store(true, std::sync::atomic::Ordering::SeqCst);
            (attacks, gave_up)
        })
    };
    let mut under_attack = Cycles::default();
    let cycles = light_cycles(client, problem, light, next, None, &stop, &mut under_attack).await;
    let (attacks, gave_up) = attacker.await.context("the attacking client failed")?;
    cycles?;
    let jobs_after_1s = engine_jobs(metrics).await?;
    let mut idle_after = None;
    while gave_up.elapsed() < IDLE_PATIENCE {
        if engine_jobs(metrics).await? == 0.0 {
            idle_after = Some(gave_up.elapsed().as_secs_f64());
            break;
        }
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    Ok(PartD {
        baseline_ask: baseline.ask,
        attack_ask: under_attack.ask,
        baseline_observe: baseline.observe,
        attack_observe: under_attack.observe,
        attacks,
        jobs_after_1s,
        idle_after,
        heavy_warmup_seconds,
    })
}

pub(super) fn part_d_json(d: &PartD) -> Value {
    let baseline = stats(&d.baseline_ask);
    let attack = stats(&d.attack_ask);
    json!({
        "attacks": d.attacks.len(),
        "give_up_after_s": GIVE_UP.as_secs_f64(),
        "attacks_answered_in_time": d.attacks.iter().filter(|a| a.answered.is_some()).count(),
        "attack_statuses": d.attacks.iter().map(|a| a.answered).collect::<Vec<_>>(),
        "attack_client_seconds": d.attacks.iter().map(|a| a.seconds).collect::<Vec<_>>(),
        "heavy": {
            "tasks": HEAVY_TASKS, "species": HEAVY_SPECIES, "robots_per_species": 15, "traits": 4,
            "strategy": "allocation-ucb", "random_starts": HEAVY_STARTS, "max_rows": HEAVY_ROWS,
            "observations": HEAVY_OBSERVED, "warmup_seconds": d.heavy_warmup_seconds,
        },
        "light_ask_baseline": baseline,
        "light_ask_under_attack": attack,
        "light_observe_baseline": stats(&d.baseline_observe),
        "light_observe_under_attack": stats(&d.attack_observe),
        "light_ask_p50_ratio": ms(&attack, "p50_ms") / ms(&baseline, "p50_ms"),
        "engine_jobs_running_1s_after_last_give_up": d.jobs_after_1s,
        "seconds_until_engine_idle": d.idle_after,
    })
}

pub(super) fn print_part_d(d: &Value) {
    println!(
        "D. cancelled requests: {} heavy asks, each given up after {:.0} s ({} answered in time), beside a light mission's paced cycles",
        d["attacks"],
        d["give_up_after_s"].as_f64().unwrap_or(f64::NAN),
        d["attacks_answered_in_time"],
    );
    println!(
        "  {:<34} {:>9} {:>9} {:>9} {:>9}",
        "light mission, ms", "p50", "p90", "p99", "max"
    );
    print_row("ask, no attack", &d["light_ask_baseline"]);
    print_row("ask, under attack", &d["light_ask_under_attack"]);
    print_row("observe, no attack", &d["light_observe_baseline"]);
    print_row("observe, under attack", &d["light_observe_under_attack"]);
    println!(
        "  light ask p50 under attack / without: {:.2}x (target: within 1.5x)",
        d["light_ask_p50_ratio"].as_f64().unwrap_or(f64::NAN)
    );
    println!(
        "  engine jobs running 1 s after the last client gave up: {} (target: 0); engine idle {}",
        d["engine_jobs_running_1s_after_last_give_up"],
        d["seconds_until_engine_idle"]
            .as_f64()
            .map_or("not within the patience".to_string(), |s| format!(
                "{s:.1} s after the last give-up"
            ))
    );
}

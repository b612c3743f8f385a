//! `cocoa env emergency`: the emergency-response scenario from the command line — price one
//! allocation (`--evaluate`, JSON out), draw one episode (`--trace FILE.svg`), or plan on a
//! running daemon (`--url`): create a mission, then ask for a coalition, run the three
//! simulations with it and post the rewards, trial after trial, with a progress bar showing the
//! best total so far.
//!
//! Episode seeds: trial `n` of a planning run plays episode `episode_seed(seed, n)`; `--evaluate`
//! averages episodes `episode_seed(seed, 0..N)`; a trace draws episode `episode_seed(seed, 0)`
//! (so it is the first episode `--evaluate` averages with the same seed).

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{Context, bail, ensure};
use indicatif::{ProgressBar, ProgressStyle};
use serde_json::{Value, json};

use crate::env::{
    Avoidance, CoverageArea, Emergency, FireCredit, Options, PAPER_SPECIES, STEPS, TASKS, TRAITS,
    Task, episode_seed, summarise, trace,
};

use super::{at_least_one, finish};

/// The flags of `cocoa env`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand)]
enum Command {
    /// The paper's emergency-response scenario: fire fighting, debris removal and coverage by
    /// a team of the species A-D (traits speed, water, payload, sensing radius).
    Emergency(EmergencyArgs),
}

/// The flags of `cocoa env emergency`.
#[derive(clap::Args, Debug, Clone)]
pub struct EmergencyArgs {
    /// Base URL of a running daemon to plan on (e.g. http://127.0.0.1:8080).
    #[arg(long, conflicts_with = "evaluate", required_unless_present_any = ["evaluate", "trace"])]
    pub url: Option<String>,
    /// API token sent as `Authorization: Bearer`.
    #[arg(long, env = "COCOA_TOKEN", hide_env_values = true)]
    pub token: Option<String>,
    /// Robots of species A, B, C, D.
    #[arg(long, value_name = "A,B,C,D", default_value = "4,4,4,3", value_parser = team)]
    pub team: TeamCounts,
    /// Trials of the planning run.
    #[arg(long, default_value_t = 50, value_parser = at_least_one)]
    pub trials: usize,
    /// Seed of the episodes (and of the mission).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Strategy of the mission.
    #[arg(long, default_value = "allocation-ucb")]
    pub strategy: String,
    /// Name of the mission (default: "emergency A,B,C,D seed S").
    #[arg(long)]
    pub name: Option<String>,
    /// Price one allocation instead: a JSON matrix, rows fire, debris, coverage, columns
    /// species A-D, e.g. `'[[4,0,0,1],[0,4,0,1],[0,0,4,1]]'`.
    #[arg(long, value_name = "JSON")]
    pub evaluate: Option<String>,
    /// Episodes --evaluate averages.
    #[arg(long, default_value_t = 100, value_parser = at_least_one)]
    pub episodes: usize,
    /// How coverage measures the covered area: the union of the discs (exact) or the
    /// reference's sum of their areas (reference).
    #[arg(long, value_enum, default_value = "exact")]
    pub coverage: CoverageFlag,
    /// Where fire fighting credits water: at the refill point as the reference does (refill)
    /// or at the fire (fire).
    #[arg(long, value_enum, default_value = "refill")]
    pub fire_credit: FireCreditFlag,
    /// Collision avoidance: the barrier certificate (barrier), the same QP through clarabel
    /// every step (barrier-clarabel, slow), or none.
    #[arg(long, value_enum, default_value = "barrier")]
    pub avoidance: AvoidanceFlag,
    /// Steps of an episode.
    #[arg(long, default_value_t = STEPS, value_parser = at_least_one)]
    pub steps: usize,
    /// Draw one episode as SVG: of the --evaluate allocation, or of the best allocation a
    /// planning run found (default: the hand-set `[[4,0,0,1],[0,4,0,1],[0,0,4,1]]` scaled to the
    /// team).
    #[arg(long, value_name = "FILE.svg")]
    pub trace: Option<PathBuf>,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// `--team`: four counts.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TeamCounts(pub Vec<u32>);

fn team(text: &str) -> Result<TeamCounts, String> {
    let counts: Vec<u32> = text
        .split(',')
        .map(|s| {
            s.trim()
                .parse::<u32>()
                .map_err(|_| format!("{text:?}: {s:?} is not a whole number of robots"))
        })
        .collect::<Result<_, _>>()?;
    if counts.len() != PAPER_SPECIES.len() {
        return Err(format!(
            "{text:?}: expected {} counts (species A, B, C, D), found {}",
            PAPER_SPECIES.len(),
            counts.len()
        ));
    }
    if counts.iter().all(|&c| c == 0) {
        return Err(format!("{text:?}: the team has no robot"));
    }
    if counts.iter().any(|&c| c > 64) {
        return Err(format!("{text:?}: at most 64 robots of a species"));
    }
    Ok(TeamCounts(counts))
}

#[derive(clap::ValueEnum, Debug, Clone, Copy)]
pub enum CoverageFlag {
    Exact,
    Reference,
}

#[derive(clap::ValueEnum, Debug, Clone, Copy)]
pub enum FireCreditFlag {
    Refill,
    Fire,
}

#[derive(clap::ValueEnum, Debug, Clone, Copy)]
pub enum AvoidanceFlag {
    Barrier,
    BarrierClarabel,
    None,
}

impl EmergencyArgs {
    fn options(&self) -> Options {
        options_of(self.avoidance, self.fire_credit, self.coverage, self.steps)
    }
}

/// The scenario options the flags name.
pub(crate) fn options_of(
    avoidance: AvoidanceFlag,
    fire_credit: FireCreditFlag,
    coverage: CoverageFlag,
    steps: usize,
) -> Options {
    Options {
        avoidance: match avoidance {
            AvoidanceFlag::Barrier => Avoidance::Barrier,
            AvoidanceFlag::BarrierClarabel => Avoidance::BarrierClarabel,
            AvoidanceFlag::None => Avoidance::None,
        },
        fire_credit: match fire_credit {
            FireCreditFlag::Refill => FireCredit::Refill,
            FireCreditFlag::Fire => FireCredit::Fire,
        },
        coverage: match coverage {
            CoverageFlag::Exact => CoverageArea::Exact,
            CoverageFlag::Reference => CoverageArea::Reference,
        },
        steps,
    }
}

/// Runs `cocoa env`.
pub fn run(args: Args) -> ExitCode {
    match args.command {
        Command::Emergency(args) => finish(emergency(&args), ExitCode::FAILURE),
    }
}

/// Runs `cocoa env emergency` as `args` say.
pub fn emergency(args: &EmergencyArgs) -> anyhow::Result<()> {
    let scenario = Emergency::paper(args.options())?;
    if let Some(text) = &args.evaluate {
        let rows = parse_allocation(text, &args.team.0)?;
        let report = evaluate(&scenario, &rows, args.episodes, args.seed)?;
        println!("{}", serde_json::to_string(&report)?);
        if let Some(path) = &args.trace {
            write_trace(&scenario, &rows, args.seed, path)?;
        }
        return Ok(());
    }
    let best = match &args.url {
        Some(url) => Some(plan(&scenario, args, url)?),
        None => None,
    };
    if let Some(path) = &args.trace {
        let rows = best.unwrap_or_else(|| hand_set(&args.team.0));
        write_trace(&scenario, &rows, args.seed, path)?;
    }
    Ok(())
}

/// The reference's hand-set allocation `[[k,0,0,1],[0,k,0,1],[0,0,k,1]]` for the team (each of
/// A, B, C to its task, one D each, as far as the team has them).
fn hand_set(team: &[u32]) -> Vec<Vec<u32>> {
    let mut d_left = team[3];
    (0..3)
        .map(|m| {
            let mut row = vec![0; 4];
            row[m] = team[m];
            if d_left > 0 {
                row[3] = 1;
                d_left -= 1;
            }
            row
        })
        .collect()
}

/// `--evaluate`: the matrix, checked against the team.
fn parse_allocation(text: &str, team: &[u32]) -> anyhow::Result<Vec<Vec<u32>>> {
    let rows: Vec<Vec<u32>> = serde_json::from_str(text).with_context(|| {
        format!("--evaluate: expected a JSON matrix of whole numbers like [[4,0,0,1],[0,4,0,1],[0,0,4,1]], found {text:?}")
    })?;
    ensure!(
        rows.len() == TASKS.len(),
        "--evaluate: expected {} rows ({}), found {}",
        TASKS.len(),
        TASKS.join(", "),
        rows.len()
    );
    for (m, row) in rows.iter().enumerate() {
        ensure!(
            row.len() == team.len(),
            "--evaluate: row {m} ({}) has {} entries, expected {} (species A-D)",
            TASKS[m],
            row.len(),
            team.len()
        );
    }
    for (s, &count) in team.iter().enumerate() {
        let used: u64 = rows.iter().map(|r| u64::from(r[s])).sum();
        ensure!(
            used <= u64::from(count),
            "--evaluate: {used} robots of species {} are sent, --team has {count}",
            PAPER_SPECIES[s].0
        );
    }
    Ok(rows)
}

/// Each task's mean reward and standard error over `episodes` episodes of `rows`.
pub fn evaluate(
    scenario: &Emergency,
    rows: &[Vec<u32>],
    episodes: usize,
    seed: u64,
) -> anyhow::Result<Value> {
    scenario.check(rows)?;
    let mut tasks = Vec::new();
    let mut totals = vec![0.0; episodes];
    for (task, row) in Task::ALL.iter().zip(rows) {
        let rewards: Vec<f64> = (0..episodes)
            .map(|k| scenario.task_episode(*task, row, episode_seed(seed, k as u64)))
            .collect::<Result<_, _>>()?;
        for (total, r) in totals.iter_mut().zip(&rewards) {
            *total += r;
        }
        let estimate = summarise(&rewards);
        tasks.push(json!({
            "task": task.name(),
            "mean": estimate.mean,
            "standard_error": estimate.standard_error,
        }));
    }
    let total = summarise(&totals);
    let options = scenario.options();
    Ok(json!({
        "allocation": rows,
        "episodes": episodes,
        "seed": seed,
        "options": options,
        "tasks": tasks,
        "total": {"mean": total.mean, "standard_error": total.standard_error},
    }))
}

fn write_trace(
    scenario: &Emergency,
    rows: &[Vec<u32>],
    seed: u64,
    path: &std::path::Path,
) -> anyhow::Result<()> {
    let traces = scenario.traced_episode(rows, episode_seed(seed, 0), 10)?;
    let names: Vec<String> = PAPER_SPECIES.iter().map(|(n, _)| n.to_string()).collect();
    let total: f64 = traces.iter().map(|t| t.reward).sum();
    let title = format!(
        "allocation {} (rows fire, debris, coverage; columns A-D), episode seed {seed}: total {total:.3}",
        serde_json::to_string(rows)?
    );
    let svg = trace::svg(&traces, &names, &title)?;
    std::fs::write(path, svg).with_context(|| format!("cannot write {}", path.display()))?;
    eprintln!("trace written to {}", path.display());
    Ok(())
}

/// The planning loop against the daemon at `url`; returns the best allocation observed.
fn plan(scenario: &Emergency, args: &EmergencyArgs, url: &str) -> anyhow::Result<Vec<Vec<u32>>> {
    let base = url.trim_end_matches('/').to_string();
    ensure!(
        base.starts_with("http://") || base.starts_with("https://"),
        "--url: expected an http:// or https:// URL, found {url:?}"
    );
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("cannot start the HTTP client's runtime")?;
    runtime.block_on(plan_async(scenario, args, &base))
}

/// A client of the daemon's API: JSON in and out, the token on every request, refusals turned
/// into errors carrying the daemon's detail, `503` retried after its `Retry-After`.
struct Daemon {
    client: reqwest::Client,
    base: String,
    token: Option<String>,
}

impl Daemon {
    async fn post(&self, path: &str, body: Option<&Value>) -> anyhow::Result<(u16, Value)> {
        for attempt in 0..5 {
            let mut request = self.client.post(format!("{}{path}", self.base));
            if let Some(token) = &self.token {
                request = request.bearer_auth(token);
            }
            if let Some(body) = body {
                request = request.json(body);
            }
            let response = request
                .send()
                .await
                .with_context(|| format!("POST {}{path}: no answer", self.base))?;
            let status = response.status().as_u16();
            let retry = response
                .headers()
                .get("retry-after")
                .and_then(|v| v.to_str().ok())
                .and_then(|v| v.parse::<u64>().ok());
            let text = response.text().await.unwrap_or_default();
            if status == 503 && attempt < 4 {
                tokio::time::sleep(Duration::from_secs(retry.unwrap_or(1).min(10))).await;
                continue;
            }
            let value: Value = serde_json::from_str(&text).unwrap_or(Value::String(text));
            if !(200..300).contains(&status) {
                let detail = value
                    .get("detail")
                    .and_then(Value::as_str)
                    .map_or_else(|| value.to_string(), str::to_string);
                bail!("POST {path}: the daemon answered {status}: {detail}");
            }
            return Ok((status, value));
        }
        bail!("POST {path}: the daemon stayed busy (503) five times")
    }
}

async fn plan_async(
    scenario: &Emergency,
    args: &EmergencyArgs,
    base: &str,
) -> anyhow::Result<Vec<Vec<u32>>> {
    let daemon = Daemon {
        client: reqwest::Client::builder()
            .timeout(Duration::from_secs(120))
            .build()
            .context("cannot build the HTTP client")?,
        base: base.to_string(),
        token: args.token.clone(),
    };
    let team = &args.team.0;
    let name = args.name.clone().unwrap_or_else(|| {
        let counts: Vec<String> = team.iter().map(u32::to_string).collect();
        format!("emergency {} seed {}", counts.join(","), args.seed)
    });
    let species: Vec<Value> = PAPER_SPECIES
        .iter()
        .zip(team)
        .map(|((name, traits), &count)| {
            json!({"name": name, "count": count, "traits": traits.to_vec()})
        })
        .collect();
    let body = json!({
        "name": name,
        "tasks": TASKS,
        "traits": TRAITS,
        "species": species,
        "strategy": args.strategy,
        "horizon": args.trials,
        "seed": args.seed,
    });
    let (_, mission) = daemon.post("/v1/missions", Some(&body)).await?;
    let id = mission["id"]
        .as_i64()
        .context("the daemon's mission has no id")?;
    let bar = if args.quiet {
        ProgressBar::hidden()
    } else {
        let bar = ProgressBar::new(args.trials as u64);
        bar.set_style(
            ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} trials  {msg}")
                .context("progress template")?
                .progress_chars("=> "),
        );
        bar
    };
    bar.println(format!("mission {id} on {base} ({name})"));
    let mut best: Option<(f64, i64, Vec<Vec<u32>>)> = None;
    for _ in 0..args.trials {
        let (_, trial) = daemon
            .post(&format!("/v1/missions/{id}/trials"), None)
            .await?;
        let number = trial["number"]
            .as_i64()
            .context("the daemon's trial has no number")?;
        let rows: Vec<Vec<u32>> = serde_json::from_value(trial["allocation"].clone())
            .context("the daemon's trial has no allocation matrix")?;
        let seed = episode_seed(args.seed, u64::try_from(number).unwrap_or(0));
        let rewards = scenario
            .episode(&rows, seed)
            .with_context(|| format!("trial {number}: the allocation {rows:?}"))?;
        daemon
            .post(
                &format!("/v1/missions/{id}/trials/{number}/observations"),
                Some(&json!({"rewards": rewards})),
            )
            .await?;
        let total: f64 = rewards.iter().sum();
        if best.as_ref().is_none_or(|(b, _, _)| total > *b) {
            best = Some((total, number, rows));
        }
        if let Some((b, n, _)) = &best {
            bar.set_message(format!("best total {b:.3} (trial {n})"));
        }
        bar.inc(1);
    }
    bar.finish_and_clear();
    let (total, number, rows) = best.context("no trial ran")?;
    println!(
        "{}",
        json!({
            "mission": id,
            "trials": args.trials,
            "best": {"trial": number, "total": total, "allocation": rows},
        })
    );
    Ok(rows)
}

//! `cocoa simulate`: runs strategies on benchmark problems and writes the reports.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, bail};

use crate::sim::generate::{Shape, generate};
use crate::sim::report::{summarise, table, write_all};
use crate::sim::{Problem, RunConfig, load_problems_or_paper, run_experiment, select_problems};
use crate::strategy::StrategySpec;

use super::{band, finish};

/// The flags of `cocoa simulate`.
#[derive(clap::Args)]
pub struct Args {
    /// Problem file (JSON; format in the README) [default: the paper's problems
    /// (data/paper-problems.json), built into the binary].
    #[arg(long)]
    problems: Option<PathBuf>,
    /// Run on N problems generated from --generate-seed (every shape in turn, as
    /// `cocoa problems generate`) instead of a file; they are saved as OUT/problems.json.
    #[arg(long, value_name = "N", conflicts_with = "problems")]
    generate: Option<usize>,
    /// Seed of the problems --generate draws.
    #[arg(long, value_name = "S", default_value_t = 1, requires = "generate")]
    generate_seed: u64,
    /// Problems to run, by name (default: the file's reported teams, else all).
    #[arg(long, value_delimiter = ',')]
    teams: Option<Vec<String>>,
    /// Strategies to run, by name.
    #[arg(long, value_delimiter = ',', default_value = "cmtab,ia,us,fd,random")]
    strategies: Vec<String>,
    /// JSON file of strategy variants: [{"label": "..", "name": "cmtab", "options": {..}}].
    #[arg(long)]
    strategy_file: Option<PathBuf>,
    /// Independent rounds per problem and strategy.
    #[arg(long, default_value_t = 5)]
    rounds: usize,
    /// Trials per run.
    #[arg(long, default_value_t = 400)]
    iterations: usize,
    /// Seed of the whole experiment.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Runs in parallel (default: the number of cores).
    #[arg(long)]
    jobs: Option<usize>,
    /// Output folder.
    #[arg(long, default_value = "results/simulate")]
    out: PathBuf,
    /// Hide the progress bar.
    #[arg(long)]
    quiet: bool,
    /// Demonstrations given to every mission before its first trial.
    #[arg(long, default_value_t = 0)]
    demonstrations: usize,
    /// Quality band of the demonstrations, in standard deviations of random allocations'
    /// totals above their mean: LO,HI (e.g. 1,2).
    #[arg(long, value_name = "LO,HI", default_value = "1,2", value_parser = band)]
    demo_band: (f64, f64),
    /// Demonstrations run by this problem's team (same file, same ground truth) for every
    /// mission, as the paper's code does with team 0 (default: each problem's own team).
    #[arg(long)]
    demo_team: Option<String>,
    /// Transfer experiment: first run --pretrain-trials trials on this problem's team (same
    /// file, same ground truth), then change every mission's team to its own and record.
    #[arg(long, requires = "pretrain_trials")]
    pretrain_team: Option<String>,
    /// Trials on --pretrain-team before the team change.
    #[arg(long, requires = "pretrain_team")]
    pretrain_trials: Option<usize>,
}

impl From<Args> for SimulateOptions {
    fn from(a: Args) -> Self {
        SimulateOptions {
            problems: a.problems,
            generate: a.generate.map(|count| (count, a.generate_seed)),
            teams: a.teams,
            strategies: a.strategies,
            strategy_file: a.strategy_file,
            rounds: a.rounds,
            iterations: a.iterations,
            seed: a.seed,
            jobs: a.jobs.unwrap_or_else(|| {
                std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
            }),
            out: a.out,
            progress: !a.quiet,
            demonstrations: a.demonstrations,
            demo_band: a.demo_band,
            demo_team: a.demo_team,
            pretrain: a.pretrain_team.zip(a.pretrain_trials),
        }
    }
}

/// Runs `cocoa simulate`.
pub fn run(args: Args) -> ExitCode {
    finish(simulate(&args.into()), ExitCode::FAILURE)
}

/// Everything `cocoa simulate` takes.
#[derive(Debug, Clone)]
pub struct SimulateOptions {
    /// Problem file; `None`: the paper's, built into the binary.
    pub problems: Option<PathBuf>,
    /// Instead of reading `problems`: this many problems generated from this seed (every
    /// shape in turn, as `cocoa problems generate`); the file is written to `out` as
    /// `problems.json`.
    pub generate: Option<(usize, u64)>,
    pub teams: Option<Vec<String>>,
    pub strategies: Vec<String>,
    /// JSON file with strategy variants: `[{"label": "..", "name": "cmtab", "options": {..}}]`;
    /// they run after the named ones.
    pub strategy_file: Option<PathBuf>,
    pub rounds: usize,
    pub iterations: usize,
    pub seed: u64,
    pub jobs: usize,
    pub out: PathBuf,
    pub progress: bool,
    /// Demonstrations per mission (0: none) and their quality band.
    pub demonstrations: usize,
    pub demo_band: (f64, f64),
    /// Demonstrations run by this problem of the file (by name) for every mission.
    pub demo_team: Option<String>,
    /// Trials on this problem's team (by name, same file and ground truth) before switching
    /// every mission to its own team: the transfer experiment.
    pub pretrain: Option<(String, usize)>,
}

/// Runs the experiment `options` describe and writes its reports.
pub fn simulate(options: &SimulateOptions) -> anyhow::Result<()> {
    if options.rounds == 0 || options.iterations == 0 {
        bail!("--rounds and --iterations must be at least 1");
    }
    let mut strategies = options
        .strategies
        .iter()
        .filter(|name| !name.trim().is_empty())
        .map(|name| {
            let spec = StrategySpec::by_name(name).with_context(|| {
                format!(
                    "--strategies: unknown strategy {name:?} (known: {})",
                    StrategySpec::NAMES.join(", ")
                )
            })?;
            Ok((name.clone(), spec))
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    if let Some(path) = &options.strategy_file {
        strategies.extend(read_strategy_file(path)?);
    }
    if strategies.is_empty() {
        bail!("no strategy to run: name some with --strategies or --strategy-file");
    }
    let problems = match options.generate {
        None => load_problems_or_paper(options.problems.as_deref(), options.teams.as_deref())?,
        Some((count, seed)) => {
            if count == 0 {
                bail!("--generate must be at least 1");
            }
            let file = generate(seed, count, &Shape::ALL)?;
            std::fs::create_dir_all(&options.out)
                .with_context(|| format!("cannot create {}", options.out.display()))?;
            let path = options.out.join("problems.json");
            std::fs::write(&path, serde_json::to_string_pretty(&file)? + "\n")
                .with_context(|| format!("cannot write {}", path.display()))?;
            select_problems(
                &file,
                options.teams.as_deref(),
                &format!("--generate {count} --generate-seed {seed}"),
            )?
        }
    };
    let demo_source = options
        .demo_team
        .as_deref()
        .map(|name| same_truth_problem(options, &problems, name, "--demo-team"))
        .transpose()?;
    let pretrain = match &options.pretrain {
        None => None,
        Some((name, trials)) => Some((
            same_truth_problem(options, &problems, name, "--pretrain-team")?,
            *trials,
        )),
    };
    // Every variant on every team it will meet, before the first run: a refused option is named
    // now, not when its first mission starts behind hours of the others' runs.
    let pretrain_problem = pretrain.as_ref().map(|(p, _)| p);
    for (label, spec) in &strategies {
        for problem in problems.iter().chain(pretrain_problem) {
            spec.check_team(problem.n_tasks(), &problem.team)
                .map_err(|(field, reason)| {
                    anyhow::anyhow!(
                        "strategy {label:?} on problem {:?}: {field}: {reason}",
                        problem.name
                    )
                })?;
        }
    }
    let config = RunConfig {
        strategies,
        rounds: options.rounds,
        iterations: options.iterations,
        seed: options.seed,
        jobs: options.jobs,
        progress: options.progress,
        demonstrations: options.demonstrations,
        demo_band: options.demo_band,
        demo_source,
        pretrain,
    };
    let start = Instant::now();
    let results = run_experiment(&problems, &config)?;
    let wall = start.elapsed().as_secs_f64();
    let summary = summarise(
        &results,
        options.iterations,
        options.rounds,
        options.seed,
        wall,
    );
    write_all(&options.out, &results, &summary)?;
    print!("{}", table(&summary));
    println!(
        "{} runs in {wall:.1} s; reports in {}",
        results.len(),
        options.out.display()
    );
    Ok(())
}

/// The problem `name` of the options' file, checked to share every problem's ground truth (its
/// rewards must mean the same tasks).
fn same_truth_problem(
    options: &SimulateOptions,
    problems: &[Problem],
    name: &str,
    flag: &str,
) -> anyhow::Result<Problem> {
    let source = load_problems_or_paper(options.problems.as_deref(), Some(&[name.to_string()]))
        .with_context(|| format!("{flag} {name}"))?
        .remove(0);
    for problem in problems {
        if serde_json::to_value(&problem.truth)? != serde_json::to_value(&source.truth)? {
            bail!(
                "{flag} {name}: its ground truth differs from {}'s, so its rewards would score other tasks",
                problem.name
            );
        }
    }
    Ok(source)
}

/// Reads `[{"label": "..", "name": "cmtab", "options": {..}}, ..]`.
pub fn read_strategy_file(path: &std::path::Path) -> anyhow::Result<Vec<(String, StrategySpec)>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let entries: Vec<serde_json::Value> = serde_json::from_str(&text)
        .with_context(|| format!("{}: expected a JSON array", path.display()))?;
    entries
        .into_iter()
        .enumerate()
        .map(|(i, mut entry)| {
            let label = entry
                .as_object_mut()
                .and_then(|o| o.remove("label"))
                .and_then(|l| l.as_str().map(str::to_string))
                .with_context(|| format!("{}[{i}]: needs a string \"label\"", path.display()))?;
            let name = entry.get("name").and_then(|n| n.as_str()).unwrap_or("");
            let options = entry.get("options").cloned();
            let entry = match entry
                .as_object()
                .map(|o| o.keys().all(|k| k == "name" || k == "options"))
            {
                // Options left out take the strategy's defaults, as the service's do.
                Some(true) => StrategySpec::tagged_with_defaults(name, options),
                _ => entry,
            };
            let spec: StrategySpec = serde_json::from_value(entry)
                .with_context(|| format!("{}[{i}] ({label})", path.display()))?;
            Ok((label, spec))
        })
        .collect()
}

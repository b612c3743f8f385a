//! `cocoa problems generate`: writes a problem file of seeded random problems (see
//! [`crate::sim::generate`]) with their exact optima; `cocoa problems emergency`: writes the
//! emergency-response problems (see [`crate::sim::emergency`]) with their tabulated episode
//! means and the optima over them; `cocoa problems sharpness`: how sharp each task's optimum is
//! (see [`crate::sim::sharpness`]).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};

use crate::sim::generate::{Shape, generate_with};

use super::finish;

/// The flags of `cocoa problems`.
#[derive(clap::Args)]
pub struct Args {
    #[command(subcommand)]
    command: Command,
}

#[derive(clap::Subcommand)]
enum Command {
    /// Draw random problems from a seed (2-5 tasks, 3-6 species, 2-4 traits) and write them,
    /// exact optima included, as a problem file; the same seed gives the same file.
    Generate(GenerateArgs),
    /// Tabulate the emergency-response scenario (episode means of every species-count row of
    /// the box spanning the paper's teams [4,4,4,3], [3,3,3,3] and [5,4,6,3]) and write the
    /// three problems with their optima.
    Emergency(EmergencyArgs),
    /// For each task of each problem's exact optimum: its coalition's reward beside the best
    /// reward one robot away (one added or removed), and whether it is a needle that
    /// nothing near it hints at.
    Sharpness(SharpnessArgs),
}

/// The flags of `cocoa problems sharpness`.
#[derive(clap::Args)]
pub struct SharpnessArgs {
    /// Problem file [default: the paper's problems, built into the binary].
    #[arg(long)]
    pub problems: Option<PathBuf>,
    /// Problems, by name (default: the file's reported teams, else all).
    #[arg(long, value_delimiter = ',')]
    pub teams: Option<Vec<String>>,
    /// Write JSON (one object per problem) instead of the table.
    #[arg(long)]
    pub json: bool,
}

/// The flags of `cocoa problems emergency`.
#[derive(clap::Args)]
pub struct EmergencyArgs {
    /// Episodes per task and row.
    #[arg(long, default_value_t = 400, value_parser = super::at_least_one)]
    pub episodes: usize,
    /// Base seed of the episodes.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    #[arg(long, value_enum, default_value = "exact")]
    pub coverage: super::env::CoverageFlag,
    #[arg(long, value_enum, default_value = "refill")]
    pub fire_credit: super::env::FireCreditFlag,
    #[arg(long, value_enum, default_value = "barrier")]
    pub avoidance: super::env::AvoidanceFlag,
    /// Steps of an episode.
    #[arg(long, default_value_t = crate::env::STEPS, value_parser = super::at_least_one)]
    pub steps: usize,
    /// Threads (default: the number of cores).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Prefix of the problems' names.
    #[arg(long, default_value = "emergency")]
    pub prefix: String,
    /// Output file (default: stdout).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Hide the progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// The flags of `cocoa problems generate`.
#[derive(clap::Args)]
pub struct GenerateArgs {
    #[arg(long)]
    pub seed: u64,
    /// Number of problems.
    #[arg(long)]
    pub count: usize,
    /// Reward shapes, taken in turn (problem i gets the (i mod k)-th of the k listed).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "gaussian-bump,threshold,multimodal"
    )]
    pub shapes: Vec<String>,
    /// Give every problem rules that bind (its unconstrained optimum breaks them; see the
    /// README), with the exact optimum under them.
    #[arg(long)]
    pub constraints: bool,
    /// Output file (default: stdout).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Runs `cocoa problems`.
pub fn run(args: Args) -> ExitCode {
    match args.command {
        Command::Generate(args) => finish(generate_file(&args), ExitCode::FAILURE),
        Command::Emergency(args) => finish(emergency_file(&args), ExitCode::FAILURE),
        Command::Sharpness(args) => finish(sharpness_report(&args), ExitCode::FAILURE),
    }
}

/// Parses `--shapes`; the error lists the known names.
pub fn parse_shapes(names: &[String]) -> anyhow::Result<Vec<Shape>> {
    let shapes = names
        .iter()
        .map(|name| name.trim())
        .filter(|name| !name.is_empty())
        .map(|name| {
            Shape::parse(name).with_context(|| {
                let known: Vec<&str> = Shape::ALL.iter().map(|s| s.name()).collect();
                format!(
                    "--shapes: unknown shape {name:?} (known: {})",
                    known.join(", ")
                )
            })
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    if shapes.is_empty() {
        bail!("--shapes: name at least one shape");
    }
    Ok(shapes)
}

/// Writes the problem file `options` describe.
pub fn generate_file(options: &GenerateArgs) -> anyhow::Result<()> {
    if options.count == 0 {
        bail!("--count must be at least 1");
    }
    let shapes = parse_shapes(&options.shapes)?;
    let file = generate_with(options.seed, options.count, &shapes, options.constraints)?;
    let text = serde_json::to_string_pretty(&file)? + "\n";
    match &options.out {
        Some(path) => std::fs::write(path, text)
            .with_context(|| format!("cannot write {}", path.display()))?,
        None => print!("{text}"),
    }
    for spec in &file.problems {
        let optimum = spec
            .exhaustive_optimum
            .as_ref()
            .map_or(f64::NAN, |o| o.total);
        eprintln!("{}: optimum {optimum:.4}", spec.name);
    }
    Ok(())
}

/// Writes the emergency problem file `options` describe.
pub fn emergency_file(options: &EmergencyArgs) -> anyhow::Result<()> {
    use crate::sim::emergency::{compact_json, paper_teams, problem_file, total_standard_error};
    use crate::sim::problem::GroundTruth;
    let env_options = super::env::options_of(
        options.avoidance,
        options.fire_credit,
        options.coverage,
        options.steps,
    );
    let mut teams = paper_teams();
    for team in &mut teams {
        team.name = team.name.replacen("emergency", &options.prefix, 1);
    }
    // Rows of the box spanning every team.
    let span_rows: usize = (0..crate::env::PAPER_SPECIES.len())
        .map(|s| {
            teams
                .iter()
                .filter_map(|t| t.counts.get(s))
                .max()
                .map_or(1, |&c| c as usize + 1)
        })
        .product();
    let bar = if options.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        indicatif::ProgressBar::new((3 * span_rows) as u64)
    };
    let jobs = options.jobs.unwrap_or_else(|| {
        std::thread::available_parallelism().map_or(1, std::num::NonZeroUsize::get)
    });
    let start = std::time::Instant::now();
    let file = problem_file(
        &teams,
        env_options,
        options.episodes,
        options.seed,
        jobs,
        &|n| bar.inc(n as u64),
    )?;
    bar.finish_and_clear();
    let text = compact_json(&file)?;
    match &options.out {
        Some(path) => std::fs::write(path, text)
            .with_context(|| format!("cannot write {}", path.display()))?,
        None => print!("{text}"),
    }
    eprintln!(
        "{} episodes in {:.1} s",
        3 * span_rows * options.episodes,
        start.elapsed().as_secs_f64()
    );
    for spec in &file.problems {
        if let (Some(optimum), GroundTruth::Emergency(truth)) =
            (&spec.exhaustive_optimum, &spec.ground_truth)
        {
            eprintln!(
                "{}: optimum {:.4} +- {:.4} at {:?}",
                spec.name,
                optimum.total,
                total_standard_error(truth, &optimum.allocation),
                optimum.allocation
            );
        }
    }
    Ok(())
}

/// Prints the sharpness of the problems `options` select ([`crate::sim::sharpness`]).
pub fn sharpness_report(options: &SharpnessArgs) -> anyhow::Result<()> {
    use crate::sim::sharpness::{sharpness, table};
    let problems =
        crate::sim::load_problems_or_paper(options.problems.as_deref(), options.teams.as_deref())?;
    let report: Vec<_> = problems.iter().map(sharpness).collect();
    if options.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    } else {
        print!("{}", table(&report));
    }
    Ok(())
}

//! `cocoa problems generate`: writes a problem file of seeded random problems (see
//! [`crate::sim::generate`]) with their exact optima.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};

use crate::sim::generate::{Shape, generate};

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
    /// Output file (default: stdout).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Runs `cocoa problems`.
pub fn run(args: Args) -> ExitCode {
    match args.command {
        Command::Generate(args) => finish(generate_file(&args), ExitCode::FAILURE),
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
    let file = generate(options.seed, options.count, &shapes)?;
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

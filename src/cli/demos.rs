//! `cocoa demos`: writes demonstration logs for a benchmark problem, as JSON (an array of
//! `{"traits", "species", "allocation", "rewards"}`) or as CSV in the reference code's layout
//! (`X_sp{s}_task{m}`, `Q_trait{u}_sp{s}`, `score{m}`, `total_score`; 1-based indices).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::domain::DemonstrationSpec;
use crate::sim::{demos::generate, load_problems_or_paper};

use super::{band, finish};

/// The flags of `cocoa demos`.
#[derive(clap::Args)]
pub struct Args {
    /// Problem file (JSON; format in the README) [default: the paper's problems
    /// (data/paper-problems.json), built into the binary].
    #[arg(long)]
    pub problems: Option<PathBuf>,
    /// The problem whose team runs the demonstrations.
    #[arg(long, default_value = "paper-team-0")]
    pub team: String,
    #[arg(long, default_value_t = 100)]
    pub count: usize,
    /// Quality band in standard deviations of random allocations' totals above their mean:
    /// LO,HI (e.g. 1,2).
    #[arg(long, value_name = "LO,HI", default_value = "1,2", value_parser = band)]
    pub band: (f64, f64),
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Write CSV (the reference code's column layout) instead of JSON.
    #[arg(long)]
    pub csv: bool,
    /// Output file (default: stdout).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// Runs `cocoa demos`.
pub fn run(args: Args) -> ExitCode {
    finish(demos(&args), ExitCode::FAILURE)
}

/// Writes the demonstrations `options` ask for.
pub fn demos(options: &Args) -> anyhow::Result<()> {
    if options.band.0 >= options.band.1 {
        bail!("--band: LO must be below HI");
    }
    let problem = load_problems_or_paper(
        options.problems.as_deref(),
        Some(std::slice::from_ref(&options.team)),
    )?
    .remove(0);
    let demos = generate(
        &problem,
        options.count,
        options.band,
        &mut ChaCha8Rng::seed_from_u64(options.seed),
    )?;
    let text = if options.csv {
        reference_csv(&demos)?
    } else {
        serde_json::to_string_pretty(&demos)?
    };
    match &options.out {
        Some(path) => std::fs::write(path, text)
            .with_context(|| format!("cannot write {}", path.display()))?,
        None => print!("{text}"),
    }
    eprintln!("{} demonstrations of {}", demos.len(), problem.name);
    Ok(())
}

/// The reference code's CSV layout.
pub fn reference_csv(demos: &[DemonstrationSpec]) -> anyhow::Result<String> {
    let mut out = csv::Writer::from_writer(Vec::new());
    let Some(first) = demos.first() else {
        return Ok(String::new());
    };
    let (n_tasks, n_species, n_traits) = (
        first.allocation.len(),
        first.species.len(),
        first.traits.len(),
    );
    let mut header = Vec::new();
    for s in 1..=n_species {
        for m in 1..=n_tasks {
            header.push(format!("X_sp{s}_task{m}"));
        }
    }
    for s in 1..=n_species {
        for u in 1..=n_traits {
            header.push(format!("Q_trait{u}_sp{s}"));
        }
    }
    header.extend((1..=n_tasks).map(|m| format!("score{m}")));
    header.push("total_score".into());
    out.write_record(&header)?;
    for d in demos {
        let mut row = Vec::new();
        for s in 0..n_species {
            for m in 0..n_tasks {
                row.push(d.allocation[m][s].to_string());
            }
        }
        for sp in &d.species {
            row.extend(sp.traits.iter().map(f64::to_string));
        }
        row.extend(d.rewards.iter().map(f64::to_string));
        row.push(d.rewards.iter().sum::<f64>().to_string());
        out.write_record(&row)?;
    }
    Ok(String::from_utf8(out.into_inner()?)?)
}

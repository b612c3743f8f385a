//! `cocoa problems generate`: writes a problem file of seeded random problems (see
//! [`crate::sim::generate`]) with their exact optima.

use std::path::PathBuf;

use anyhow::{Context, bail};

use crate::sim::generate::{Shape, generate};

#[derive(Debug, Clone)]
pub struct GenerateOptions {
    pub seed: u64,
    pub count: usize,
    /// Shape names, used in turn.
    pub shapes: Vec<String>,
    /// Output file (`None`: stdout).
    pub out: Option<PathBuf>,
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

pub fn run(options: &GenerateOptions) -> anyhow::Result<()> {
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

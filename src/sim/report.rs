//! Reports of an experiment: the per-trial CSV, a summary (JSON and a printed table) and SVG
//! plots in the style of the paper's figures (BUR per problem with a band over rounds; CMR
//! averaged over problems).

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::Context;
use plotters::prelude::*;
use serde::Serialize;

use super::RunResult;

/// Trials at which the summary reports BUR.
pub const CHECKPOINTS: [usize; 4] = [10, 50, 100, 400];

/// Mean figures of one strategy (over problems and rounds, or over one problem's rounds).
#[derive(Debug, Clone, Serialize)]
pub struct Figures {
    pub runs: usize,
    /// Noise-free BUR / exhaustive optimum at each checkpoint (trial -> value).
    pub bur: BTreeMap<usize, f64>,
    /// Noise-free BUR / published optimum at each checkpoint.
    pub bur_published: BTreeMap<usize, f64>,
    /// Noisy running maximum / published optimum at the last trial (the paper's metric).
    pub noisy_bur_published_final: f64,
    pub cmr_final: f64,
    pub cmr_published_final: f64,
    pub median_propose_ms: f64,
    pub median_propose_ms_last_50: f64,
    pub mean_run_seconds: f64,
    /// Mean first trial at which BUR reaches 0.95, a run that never does counted at the last
    /// trial (so a lower bound when not every run reached it) ...
    pub trials_to_95: f64,
    /// ... and how many runs reached it.
    pub reached_95: usize,
}

#[derive(Debug, Clone, Serialize)]
pub struct Summary {
    pub iterations: usize,
    pub rounds: usize,
    pub seed: u64,
    pub problems: Vec<String>,
    pub wall_seconds: f64,
    /// strategy -> figures over every problem and round.
    pub overall: BTreeMap<String, Figures>,
    /// problem -> strategy -> figures over rounds.
    pub per_problem: BTreeMap<String, BTreeMap<String, Figures>>,
}

fn median(values: &mut [f64]) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let n = values.len();
    if n % 2 == 1 {
        values[n / 2]
    } else {
        0.5 * (values[n / 2 - 1] + values[n / 2])
    }
}

fn figures(runs: &[&RunResult], iterations: usize) -> Figures {
    let mean =
        |f: &dyn Fn(&RunResult) -> f64| runs.iter().map(|r| f(r)).sum::<f64>() / runs.len() as f64;
    fn at(r: &RunResult, t: usize) -> &super::TrialRecord {
        &r.trials[t.min(r.trials.len()) - 1]
    }
    let mut bur = BTreeMap::new();
    let mut bur_published = BTreeMap::new();
    for t in CHECKPOINTS
        .iter()
        .copied()
        .filter(|&t| t <= iterations)
        .chain([iterations])
    {
        bur.insert(t, mean(&|r| at(r, t).bur));
        bur_published.insert(t, mean(&|r| at(r, t).bur_published));
    }
    let mut all: Vec<f64> = runs
        .iter()
        .flat_map(|r| r.trials.iter().map(|t| t.propose_ms))
        .collect();
    let mut last: Vec<f64> = runs
        .iter()
        .flat_map(|r| r.trials.iter().rev().take(50).map(|t| t.propose_ms))
        .collect();
    let first_95 = |r: &RunResult| r.trials.iter().find(|t| t.bur >= 0.95).map(|t| t.trial);
    Figures {
        trials_to_95: mean(&|r| first_95(r).unwrap_or(iterations) as f64),
        reached_95: runs.iter().filter(|r| first_95(r).is_some()).count(),
        runs: runs.len(),
        bur,
        bur_published,
        noisy_bur_published_final: mean(&|r| at(r, iterations).noisy_bur_published),
        cmr_final: mean(&|r| at(r, iterations).cmr),
        cmr_published_final: mean(&|r| at(r, iterations).cmr_published),
        median_propose_ms: median(&mut all),
        median_propose_ms_last_50: median(&mut last),
        mean_run_seconds: mean(&|r| r.wall_seconds),
    }
}

/// Aggregates the runs.
pub fn summarise(
    results: &[RunResult],
    iterations: usize,
    rounds: usize,
    seed: u64,
    wall_seconds: f64,
) -> Summary {
    let mut problems: Vec<String> = Vec::new();
    let mut strategies: Vec<String> = Vec::new();
    for r in results {
        if !problems.contains(&r.problem) {
            problems.push(r.problem.clone());
        }
        if !strategies.contains(&r.strategy) {
            strategies.push(r.strategy.clone());
        }
    }
    let mut overall = BTreeMap::new();
    let mut per_problem: BTreeMap<String, BTreeMap<String, Figures>> = BTreeMap::new();
    for s in &strategies {
        let runs: Vec<&RunResult> = results.iter().filter(|r| &r.strategy == s).collect();
        overall.insert(s.clone(), figures(&runs, iterations));
        for p in &problems {
            let runs: Vec<&RunResult> = runs.iter().copied().filter(|r| &r.problem == p).collect();
            per_problem
                .entry(p.clone())
                .or_default()
                .insert(s.clone(), figures(&runs, iterations));
        }
    }
    Summary {
        iterations,
        rounds,
        seed,
        problems,
        wall_seconds,
        overall,
        per_problem,
    }
}

/// The summary as a plain-text table (one row per strategy).
pub fn table(summary: &Summary) -> String {
    let mut out = String::new();
    let checkpoints: Vec<usize> = summary
        .overall
        .values()
        .next()
        .map_or(vec![], |f| f.bur.keys().copied().collect());
    out.push_str(&format!("{:<10}", "strategy"));
    for t in &checkpoints {
        out.push_str(&format!(" {:>8}", format!("BUR@{t}")));
    }
    out.push_str(&format!(
        " {:>10} {:>10} {:>9} {:>9} {:>9} {:>11}\n",
        "BURpub@end", "noisyBURpub", "CMR", "CMRpub", "step ms", "T95 (runs)"
    ));
    for (name, f) in &summary.overall {
        out.push_str(&format!("{name:<10}"));
        for t in &checkpoints {
            out.push_str(&format!(" {:>8.4}", f.bur[t]));
        }
        let end = *checkpoints.last().unwrap_or(&summary.iterations);
        out.push_str(&format!(
            " {:>10.4} {:>10.4} {:>9.1} {:>9.1} {:>9.2} {:>11}\n",
            f.bur_published.get(&end).copied().unwrap_or(f64::NAN),
            f.noisy_bur_published_final,
            f.cmr_final,
            f.cmr_published_final,
            f.median_propose_ms,
            format!("{:.1} ({}/{})", f.trials_to_95, f.reached_95, f.runs)
        ));
    }
    out.push_str("BUR: noise-free best uncovered reward / exhaustive optimum (mean over problems and rounds);\n");
    out.push_str("BURpub, CMRpub: normalised by the published optimum; noisyBURpub: running max of noisy totals.\n");
    out.push_str("T95: mean first trial with BUR >= 0.95 (runs that never reach it count as the last trial), runs that reached it.\n");
    out
}

/// Writes `trials.csv`, `summary.json`, `summary.txt`, `bur.svg`, `cmr.svg` into `dir`.
pub fn write_all(dir: &Path, results: &[RunResult], summary: &Summary) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let mut csv = csv::Writer::from_path(dir.join("trials.csv"))?;
    for r in results {
        for t in &r.trials {
            csv.serialize(t)?;
        }
    }
    csv.flush()?;
    std::fs::write(
        dir.join("summary.json"),
        serde_json::to_string_pretty(summary)?,
    )?;
    std::fs::write(dir.join("summary.txt"), table(summary))?;
    plot_bur(&dir.join("bur.svg"), results, summary)?;
    plot_cmr(&dir.join("cmr.svg"), results, summary)?;
    Ok(())
}

const COLOURS: [RGBColor; 7] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(127, 127, 127),
    RGBColor(23, 190, 207),
];

fn strategies_of(summary: &Summary) -> Vec<String> {
    summary.overall.keys().cloned().collect()
}

/// Per-trial (mean, min, max) over the runs selected.
fn bands(
    runs: &[&RunResult],
    n: usize,
    value: &dyn Fn(&super::TrialRecord) -> f64,
) -> Vec<(f64, f64, f64)> {
    (0..n)
        .map(|t| {
            let vals: Vec<f64> = runs
                .iter()
                .filter_map(|r| r.trials.get(t))
                .map(value)
                .collect();
            let mean = vals.iter().sum::<f64>() / vals.len().max(1) as f64;
            let lo = vals.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            (mean, lo, hi)
        })
        .collect()
}

fn plot_bur(path: &Path, results: &[RunResult], summary: &Summary) -> anyhow::Result<()> {
    let n = summary.iterations;
    let panels = summary.problems.len().max(1);
    let cols = panels.min(3);
    let rows = panels.div_ceil(cols);
    let root = SVGBackend::new(path, (420 * cols as u32, 320 * rows as u32)).into_drawing_area();
    root.fill(&WHITE)?;
    let areas = root.split_evenly((rows, cols));
    let strategies = strategies_of(summary);
    for (area, problem) in areas.iter().zip(&summary.problems) {
        let mut chart = ChartBuilder::on(area)
            .caption(format!("{problem}: BUR / optimum"), ("sans-serif", 16))
            .margin(8)
            .x_label_area_size(28)
            .y_label_area_size(40)
            .build_cartesian_2d(1usize..n, 0f64..1.02)?;
        chart
            .configure_mesh()
            .x_desc("trial")
            .max_light_lines(2)
            .draw()?;
        for (k, s) in strategies.iter().enumerate() {
            let colour = COLOURS[k % COLOURS.len()];
            let runs: Vec<&RunResult> = results
                .iter()
                .filter(|r| &r.problem == problem && &r.strategy == s)
                .collect();
            let band = bands(&runs, n, &|t| t.bur);
            let mut outline: Vec<(usize, f64)> =
                band.iter().enumerate().map(|(t, b)| (t + 1, b.2)).collect();
            outline.extend(band.iter().enumerate().rev().map(|(t, b)| (t + 1, b.1)));
            chart.draw_series(std::iter::once(Polygon::new(
                outline,
                colour.mix(0.15).filled(),
            )))?;
            mean_line(&mut chart, &band, colour, s)?;
        }
        legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    }
    root.present()?;
    Ok(())
}

fn plot_cmr(path: &Path, results: &[RunResult], summary: &Summary) -> anyhow::Result<()> {
    let n = summary.iterations;
    let strategies = strategies_of(summary);
    let curves: Vec<Vec<(f64, f64, f64)>> = strategies
        .iter()
        .map(|s| {
            let runs: Vec<&RunResult> = results.iter().filter(|r| &r.strategy == s).collect();
            bands(&runs, n, &|t| t.cmr)
        })
        .collect();
    let top = curves.iter().flatten().map(|b| b.0).fold(1.0, f64::max) * 1.05;
    let root = SVGBackend::new(path, (640, 420)).into_drawing_area();
    root.fill(&WHITE)?;
    let mut chart = ChartBuilder::on(&root)
        .caption(
            "Cumulative multi-task regret (mean over problems and rounds)",
            ("sans-serif", 16),
        )
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(50)
        .build_cartesian_2d(1usize..n, 0f64..top)?;
    chart
        .configure_mesh()
        .x_desc("trial")
        .y_desc("CMR")
        .draw()?;
    for (k, (s, curve)) in strategies.iter().zip(&curves).enumerate() {
        mean_line(&mut chart, curve, COLOURS[k % COLOURS.len()], s)?;
    }
    legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    root.present()?;
    Ok(())
}

type Chart<'a, 'b> = ChartContext<
    'a,
    SVGBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordusize, plotters::coord::types::RangedCoordf64>,
>;

/// The mean of a band as a labelled line.
fn mean_line(
    chart: &mut Chart,
    band: &[(f64, f64, f64)],
    colour: RGBColor,
    label: &str,
) -> anyhow::Result<()> {
    chart
        .draw_series(LineSeries::new(
            band.iter().enumerate().map(|(t, b)| (t + 1, b.0)),
            colour.stroke_width(2),
        ))?
        .label(label)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], colour.stroke_width(2)));
    Ok(())
}

fn legend<'a, 'b: 'a>(
    chart: &mut Chart<'a, 'b>,
    position: SeriesLabelPosition,
) -> anyhow::Result<()> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()?;
    Ok(())
}

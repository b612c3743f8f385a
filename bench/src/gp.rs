//! `cocoa-bench gp`: cost of the GP trait-reward map at service sizes.
//!
//! On synthetic 3-D noisy data (`y = sin(3 x0) + x1 x2 + 0.1 N(0, 1)`, inputs uniform in the
//! unit cube, fixed seed) at n = 100 and 400 it measures, as medians: the full hyper-parameter
//! fit (one start; one start plus two restarts), the fixed-hyper-parameter rebuild from data,
//! `push` of one observation (the baseline it must beat: the rebuild, reported as the ratio
//! rebuild / push), one LML + gradient evaluation, and a batch prediction at 1,000 points. It
//! also checks in the same run that the pushed model equals the rebuilt one bit for bit. It
//! must never report a figure it did not measure in this run. Fits are repeated
//! `min(repeats, 10)` times (they take up to seconds); everything else `repeats` times.

use std::hint::black_box;
use std::time::{Duration, Instant};

use anyhow::{Context, ensure};
use nalgebra::DMatrix;
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde_json::json;

use cocoa::gp::{GaussianProcess, GpConfig, PriorMean};

const DIM: usize = 3;
const SIZES: [usize; 2] = [100, 400];
const PREDICT_POINTS: usize = 1_000;
const MAX_FIT_REPEATS: usize = 10;

fn data(n: usize, rng: &mut ChaCha8Rng) -> (DMatrix<f64>, Vec<f64>) {
    let x = DMatrix::from_fn(n, DIM, |_, _| rng.random::<f64>());
    let y = (0..n)
        .map(|i| {
            // Box-Muller for the noise.
            let u1: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
            let u2: f64 = rng.random();
            let noise = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
            (3.0 * x[(i, 0)]).sin() + x[(i, 1)] * x[(i, 2)] + 0.1 * noise
        })
        .collect();
    (x, y)
}

fn median(mut samples: Vec<Duration>) -> f64 {
    samples.sort();
    let n = samples.len();
    let mid = if n % 2 == 1 {
        samples[n / 2].as_secs_f64()
    } else {
        0.5 * (samples[n / 2 - 1].as_secs_f64() + samples[n / 2].as_secs_f64())
    };
    mid * 1e3
}

fn time<T>(repeats: usize, mut f: impl FnMut() -> anyhow::Result<T>) -> anyhow::Result<f64> {
    let mut samples = Vec::with_capacity(repeats);
    for _ in 0..repeats {
        let start = Instant::now();
        black_box(f()?);
        samples.push(start.elapsed());
    }
    Ok(median(samples))
}

/// Run the benchmark; figures in milliseconds unless named otherwise.
pub fn run(seed: u64, repeats: usize) -> anyhow::Result<serde_json::Value> {
    let repeats = repeats.max(1);
    let fit_repeats = repeats.min(MAX_FIT_REPEATS);
    let config = GpConfig::default();
    let mut rows = Vec::new();
    for &n in &SIZES {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ n as u64);
        let (x, y) = data(n, &mut rng);
        let points = DMatrix::from_fn(PREDICT_POINTS, DIM, |_, _| rng.random::<f64>());

        let fit_one = time(fit_repeats, || {
            let mut r = ChaCha8Rng::seed_from_u64(seed);
            GaussianProcess::fit(&config, &x, &y, PriorMean::Zero, None, &mut r)
                .context("fit with one start")
        })?;
        let restarts = GpConfig {
            restarts: 2,
            ..config.clone()
        };
        let fit_three = time(fit_repeats, || {
            let mut r = ChaCha8Rng::seed_from_u64(seed);
            GaussianProcess::fit(&restarts, &x, &y, PriorMean::Zero, None, &mut r)
                .context("fit with restarts")
        })?;
        let mut r = ChaCha8Rng::seed_from_u64(seed);
        let fitted = GaussianProcess::fit(&config, &x, &y, PriorMean::Zero, None, &mut r)?;
        let hyper = fitted.hyperparameters().clone();

        let rebuild = time(repeats, || {
            GaussianProcess::with_hyperparameters(&config, &x, &y, PriorMean::Zero, hyper.clone())
                .context("rebuild")
        })?;

        let head = x.rows(0, n - 1).into_owned();
        let base = GaussianProcess::with_hyperparameters(
            &config,
            &head,
            &y[..n - 1],
            PriorMean::Zero,
            hyper.clone(),
        )?;
        let last: Vec<f64> = x.row(n - 1).iter().copied().collect();
        let mut push_samples = Vec::with_capacity(repeats);
        let mut pushed = base.clone();
        for _ in 0..repeats {
            pushed = base.clone();
            let start = Instant::now();
            pushed.push(&last, y[n - 1]).context("push")?;
            push_samples.push(start.elapsed());
        }
        let push = median(push_samples);
        let rebuilt =
            GaussianProcess::with_hyperparameters(&config, &x, &y, PriorMean::Zero, hyper.clone())?;
        let identical = pushed == rebuilt
            && pushed.predict(&points, true)? == rebuilt.predict(&points, true)?;
        ensure!(identical, "push differs from rebuild at n = {n}");

        let lml_grad = time(repeats.min(50), || {
            Ok(fitted.log_marginal_likelihood_gradient())
        })?;
        let predict = time(repeats, || fitted.predict(&points, true).context("predict"))?;

        rows.push(json!({
            "n": n,
            "fit_one_start_ms": fit_one,
            "fit_three_starts_ms": fit_three,
            "rebuild_ms": rebuild,
            "push_ms": push,
            "rebuild_over_push": rebuild / push,
            "lml_gradient_ms": lml_grad,
            "predict_1000_ms": predict,
            "push_equals_rebuild": identical,
            "fitted_lml": fitted.log_marginal_likelihood(),
        }));
    }

    println!("GP benchmark: d = {DIM}, medians (fits x{fit_repeats}, others x{repeats})");
    println!(
        "{:>6} {:>12} {:>12} {:>11} {:>10} {:>9} {:>11} {:>12}",
        "n",
        "fit 1 [ms]",
        "fit 3 [ms]",
        "rebuild[ms]",
        "push [ms]",
        "ratio",
        "lml+g [ms]",
        "pred 1k [ms]"
    );
    for r in &rows {
        let f = |k: &str| r[k].as_f64().unwrap_or(f64::NAN);
        println!(
            "{:>6} {:>12.2} {:>12.2} {:>11.3} {:>10.4} {:>9.1} {:>11.2} {:>12.2}",
            r["n"],
            f("fit_one_start_ms"),
            f("fit_three_starts_ms"),
            f("rebuild_ms"),
            f("push_ms"),
            f("rebuild_over_push"),
            f("lml_gradient_ms"),
            f("predict_1000_ms"),
        );
    }
    Ok(json!({
        "benchmark": "gp",
        "seed": seed,
        "dim": DIM,
        "repeats": repeats,
        "fit_repeats": fit_repeats,
        "predict_points": PREDICT_POINTS,
        "sizes": rows,
    }))
}

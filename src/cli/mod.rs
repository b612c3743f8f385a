//! The `cocoa` subcommands: each module owns its command's flags (a clap `Args` struct) and
//! its `run`, which reads the input, calls the library and writes the answer, so that
//! `main.rs` only parses and dispatches and the logic is testable without a process.

use std::process::ExitCode;
use std::time::Duration;

pub mod allocate;
pub mod demos;
pub mod env;
pub mod problems;
pub mod serve;
pub mod simulate;
pub mod token;

/// The exit of a command: success, or its error on stderr and `failure`.
fn finish(result: anyhow::Result<()>, failure: ExitCode) -> ExitCode {
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(err) => {
            eprintln!("error: {err:#}");
            failure
        }
    }
}

/// A duration given as seconds, fractions allowed (`0.5`), zero allowed.
pub(crate) fn seconds(text: &str) -> Result<Duration, String> {
    let value: f64 = text
        .trim()
        .parse()
        .map_err(|_| format!("{text:?} is not a number of seconds"))?;
    if !value.is_finite() || value < 0.0 {
        return Err(format!(
            "{text:?}: seconds must be a finite number, 0 or more"
        ));
    }
    Duration::try_from_secs_f64(value).map_err(|e| format!("{text:?}: {e}"))
}

/// A duration given as seconds, fractions allowed, above zero.
pub(crate) fn positive_seconds(text: &str) -> Result<Duration, String> {
    let d = seconds(text)?;
    if d.is_zero() {
        return Err(format!("{text:?}: must be more than 0 seconds"));
    }
    Ok(d)
}

/// A count of 1 or more.
pub(crate) fn at_least_one(text: &str) -> Result<usize, String> {
    match text.trim().parse::<usize>() {
        Ok(n) if n >= 1 => Ok(n),
        _ => Err(format!("{text:?}: expected a whole number, 1 or more")),
    }
}

/// A quality band `LO,HI`: two numbers, LO below HI.
pub(crate) fn band(text: &str) -> Result<(f64, f64), String> {
    let parts: Vec<&str> = text.split(',').map(str::trim).collect();
    let [lo, hi] = parts[..] else {
        return Err(format!(
            "{text:?}: expected two numbers LO,HI separated by a comma, e.g. 1,2"
        ));
    };
    let number = |s: &str| {
        s.parse::<f64>()
            .ok()
            .filter(|v| v.is_finite())
            .ok_or_else(|| format!("{text:?}: {s:?} is not a number"))
    };
    let (lo, hi) = (number(lo)?, number(hi)?);
    if lo >= hi {
        return Err(format!("{text:?}: LO must be below HI"));
    }
    Ok((lo, hi))
}

//! Benchmarks behind `cocoa bench`: each measures a number that matters against a baseline
//! measured in the same run, prints a table and returns the figures as JSON.

pub mod gp;
pub mod http;
pub mod scaling;
pub mod solver;
pub mod strategy;

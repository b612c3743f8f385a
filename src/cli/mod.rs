//! Command-line front ends that are more than argument parsing: each reads its input, calls the
//! library and formats the answer, so that `main.rs` stays a thin dispatcher and the logic is
//! testable without a process.

pub mod allocate;
pub mod demos;
pub mod problems;
pub mod simulate;
pub mod token;

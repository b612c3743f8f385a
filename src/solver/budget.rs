//! Search budget shared by the phases of one [`super::solve`] call.
//!
//! Counts nodes (the deterministic limit) and checks the wall clock only every few hundred nodes
//! (the safety net). It must never make a decision from the clock other than "stop now".
//!
//! It also polls the ambient cancellation token ([`crate::cancel`]) at the same points (every
//! 256 nodes and at every [`Budget::check_time`]): a cancelled budget stops like an exhausted
//! one, and [`Budget::cancelled`] tells [`super::solve`] to return
//! [`super::SolverError::Cancelled`] instead of whatever incumbent the search held.

use std::time::{Duration, Instant};

use crate::cancel::{self, Cancelled};

/// Node counter plus optional limits.
#[derive(Debug)]
pub(crate) struct Budget {
    start: Instant,
    time_limit: Option<Duration>,
    node_limit: Option<u64>,
    nodes: u64,
    stopped: bool,
    cancelled: Option<Cancelled>,
}

impl Budget {
    pub(crate) fn new(time_limit: Option<Duration>, node_limit: Option<u64>) -> Self {
        Self {
            start: Instant::now(),
            time_limit,
            node_limit,
            nodes: 0,
            stopped: false,
            cancelled: None,
        }
    }

    /// Nodes counted so far.
    pub(crate) fn nodes(&self) -> u64 {
        self.nodes
    }

    /// Counts `n` nodes; returns `false` once a limit is reached (and from then on).
    pub(crate) fn tick(&mut self, n: u64) -> bool {
        if self.stopped {
            return false;
        }
        let before = self.nodes;
        self.nodes = self.nodes.saturating_add(n);
        if let Some(limit) = self.node_limit
            && self.nodes >= limit
        {
            self.stopped = true;
            return false;
        }
        if (before >> 8) != (self.nodes >> 8) {
            return self.check_time();
        }
        true
    }

    /// Checks the clock and the cancellation token now (for coarse steps such as one QP solve).
    pub(crate) fn check_time(&mut self) -> bool {
        if self.stopped {
            return false;
        }
        if let Err(c) = cancel::check() {
            self.cancelled = Some(c);
            self.stopped = true;
            return false;
        }
        if let Some(t) = self.time_limit
            && self.start.elapsed() >= t
        {
            self.stopped = true;
            return false;
        }
        true
    }

    /// `true` once a limit has been hit.
    pub(crate) fn exhausted(&self) -> bool {
        self.stopped
    }

    /// Why the search was cancelled, if it was (the work is then to be thrown away).
    pub(crate) fn cancelled(&self) -> Option<Cancelled> {
        self.cancelled.or_else(|| cancel::check().err())
    }

    /// Fraction of the time limit already used (`0.0` when unlimited).
    pub(crate) fn time_fraction(&self) -> f64 {
        match self.time_limit {
            Some(t) if !t.is_zero() => self.start.elapsed().as_secs_f64() / t.as_secs_f64(),
            Some(_) => 1.0,
            None => 0.0,
        }
    }

    /// Time left before the time limit (`None` when unlimited).
    pub(crate) fn time_left(&self) -> Option<Duration> {
        self.time_limit
            .map(|t| t.saturating_sub(self.start.elapsed()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn node_limit_stops() {
        let mut b = Budget::new(None, Some(3));
        assert!(b.tick(1));
        assert!(b.tick(1));
        assert!(!b.tick(1));
        assert!(b.exhausted());
        assert!(!b.tick(1));
        assert_eq!(b.nodes(), 3);
    }

    #[test]
    fn zero_time_limit_stops_on_check() {
        let mut b = Budget::new(Some(Duration::ZERO), None);
        assert!(!b.check_time());
        assert!(b.exhausted());
    }

    #[test]
    fn a_cancelled_token_stops_and_is_reported() {
        let token = crate::cancel::Cancel::new();
        token.scope(|| {
            let mut b = Budget::new(None, None);
            assert!(b.tick(300));
            assert!(b.cancelled().is_none());
            token.cancel();
            // Noticed at the next 256-node boundary at the latest.
            assert!(!b.tick(256));
            assert!(b.exhausted());
            assert_eq!(b.cancelled(), Some(crate::cancel::Cancelled::Requested));
        });
    }
}

//! Search budget shared by the phases of one [`super::solve`] call.
//!
//! Counts nodes (the deterministic limit) and checks the wall clock only every few hundred nodes
//! (the safety net). It must never make a decision from the clock other than "stop now".

use std::time::{Duration, Instant};

/// Node counter plus optional limits.
#[derive(Debug)]
pub(crate) struct Budget {
    start: Instant,
    time_limit: Option<Duration>,
    node_limit: Option<u64>,
    nodes: u64,
    stopped: bool,
}

impl Budget {
    pub(crate) fn new(time_limit: Option<Duration>, node_limit: Option<u64>) -> Self {
        Self {
            start: Instant::now(),
            time_limit,
            node_limit,
            nodes: 0,
            stopped: false,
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
        if self.time_limit.is_some() && (before >> 8) != (self.nodes >> 8) {
            return self.check_time();
        }
        true
    }

    /// Checks the clock now (for coarse steps such as one QP solve).
    pub(crate) fn check_time(&mut self) -> bool {
        if self.stopped {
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
}

//! Incumbent heuristics: first-improvement local search plus deterministic iterated perturbation.
//!
//! Works on the active species in normalised units. The merit is lexicographic:
//! first the coverage deficit `sum_mu max(0, Y*_mu - (XQ)_mu - tol)^2` (coverage mode only), then
//! `D^2 = sum_mu ((XQ)_mu - Y*_mu)^2`. Moves: add an idle robot to a task, send one to idle, move
//! one between tasks, change one robot's species within a task, swap two robots of different
//! species between two tasks. Perturbations use a fixed-seed generator, so the result depends
//! only on the problem and the round count. It must never break a column sum and never claim
//! anything about optimality: it only supplies incumbents.

// Index loops mirror the formulas (several arrays share one index).
#![allow(clippy::needless_range_loop)]

use super::budget::Budget;
use super::{COVER_TOL, CoalitionProblem};

/// The problem restricted to its active species, normalised, row-major.
#[derive(Debug, Clone)]
pub(crate) struct Inst {
    pub m: usize,
    pub k: usize,
    pub u: usize,
    /// Original species index of each active species.
    pub active: Vec<usize>,
    /// `k x u` normalised traits.
    pub q: Vec<f64>,
    /// `m x u` normalised targets.
    pub y: Vec<f64>,
    pub n: Vec<u32>,
}

impl Inst {
    pub(crate) fn new(p: &CoalitionProblem, active: Vec<usize>) -> Self {
        let (m, u) = (p.n_tasks(), p.n_traits());
        let k = active.len();
        let q = active
            .iter()
            .flat_map(|&s| (0..u).map(move |j| p.qn(s, j)))
            .collect();
        let y = (0..m)
            .flat_map(|t| (0..u).map(move |j| p.yn(t, j)))
            .collect();
        let n = active.iter().map(|&s| p.counts()[s]).collect();
        Self {
            m,
            k,
            u,
            active,
            q,
            y,
            n,
        }
    }

    /// Expands an `m x k` active allocation into full `M x S` rows.
    pub(crate) fn expand(&self, x: &[u32], s_n: usize) -> Vec<Vec<u32>> {
        (0..self.m)
            .map(|t| {
                let mut row = vec![0u32; s_n];
                for (j, &s) in self.active.iter().enumerate() {
                    row[s] = x[t * self.k + j];
                }
                row
            })
            .collect()
    }

    /// `(deficit, cost)` of task `t` with aggregate `agg`.
    #[inline]
    fn score(&self, t: usize, agg: &[f64]) -> (f64, f64) {
        let mut def = 0.0;
        let mut cost = 0.0;
        for j in 0..self.u {
            let tgt = self.y[t * self.u + j];
            let d = agg[j] - tgt;
            cost += d * d;
            let short = tgt - COVER_TOL - agg[j];
            if short > 0.0 {
                def += short * short;
            }
        }
        (def, cost)
    }

    fn aggregate(&self, x: &[u32], t: usize, out: &mut [f64]) {
        for (j, o) in out.iter_mut().enumerate() {
            let mut acc = 0.0;
            for s in (0..self.k).rev() {
                acc += f64::from(x[t * self.k + s]) * self.q[s * self.u + j];
            }
            *o = acc;
        }
    }
}

/// `a` is better than `b` in the lexicographic merit.
pub(crate) fn better(a: (f64, f64), b: (f64, f64), cover: bool) -> bool {
    if cover {
        let scale = 1e-12 * (1.0 + b.0.abs());
        if a.0 < b.0 - scale {
            return true;
        }
        if a.0 > b.0 + scale {
            return false;
        }
    }
    a.1 < b.1 - 1e-15 * (1.0 + b.1.abs())
}

/// Local search state.
pub(crate) struct Local<'a> {
    inst: &'a Inst,
    cover: bool,
    pub x: Vec<u32>,
    idle: Vec<u32>,
    agg: Vec<f64>,
    def: Vec<f64>,
    cost: Vec<f64>,
    tmp: Vec<f64>,
}

const EPS_GAIN: f64 = 1e-15;

impl<'a> Local<'a> {
    /// Starts from `x` (`m x k`), which must respect the counts.
    pub(crate) fn new(inst: &'a Inst, cover: bool, x: Vec<u32>) -> Self {
        let mut s = Self {
            inst,
            cover,
            x,
            idle: vec![0; inst.k],
            agg: vec![0.0; inst.m * inst.u],
            def: vec![0.0; inst.m],
            cost: vec![0.0; inst.m],
            tmp: vec![0.0; inst.u],
        };
        s.resync();
        s
    }

    /// Recomputes aggregates and scores from `x` (removes drift).
    pub(crate) fn resync(&mut self) {
        let inst = self.inst;
        for s in 0..inst.k {
            let used: u32 = (0..inst.m).map(|t| self.x[t * inst.k + s]).sum();
            self.idle[s] = inst.n[s] - used;
        }
        let mut agg = vec![0.0; inst.u];
        for t in 0..inst.m {
            inst.aggregate(&self.x, t, &mut agg);
            self.agg[t * inst.u..(t + 1) * inst.u].copy_from_slice(&agg);
            let (d, c) = inst.score(t, &agg);
            self.def[t] = d;
            self.cost[t] = c;
        }
    }

    pub(crate) fn merit(&self) -> (f64, f64) {
        (self.def.iter().sum(), self.cost.iter().sum())
    }

    /// Score of task `t` after adding `a * q_s + b * q_r` to its aggregate.
    #[inline]
    fn trial(&mut self, t: usize, s: usize, a: f64, r: usize, b: f64) -> (f64, f64) {
        let inst = self.inst;
        for j in 0..inst.u {
            self.tmp[j] =
                self.agg[t * inst.u + j] + a * inst.q[s * inst.u + j] + b * inst.q[r * inst.u + j];
        }
        inst.score(t, &self.tmp)
    }

    #[inline]
    fn gain(&self, old: (f64, f64), new: (f64, f64)) -> bool {
        // `new`, `old` are (deficit, cost) sums over the touched tasks.
        if self.cover {
            let dd = new.0 - old.0;
            if dd < -EPS_GAIN * EPS_GAIN {
                return true;
            }
            if dd > EPS_GAIN * EPS_GAIN {
                return false;
            }
        }
        new.1 - old.1 < -EPS_GAIN
    }

    fn apply(&mut self, t: usize, s: usize, delta: i32) {
        let inst = self.inst;
        let i = t * inst.k + s;
        self.x[i] = (i64::from(self.x[i]) + i64::from(delta)) as u32;
        self.idle[s] = (i64::from(self.idle[s]) - i64::from(delta)) as u32;
        for j in 0..inst.u {
            self.agg[t * inst.u + j] += f64::from(delta) * inst.q[s * inst.u + j];
        }
        let (d, c) = inst.score(t, &self.agg[t * inst.u..(t + 1) * inst.u]);
        self.def[t] = d;
        self.cost[t] = c;
    }

    /// First-improvement descent until no move improves (or `max_moves` moves were made).
    /// Returns the number of moves applied.
    pub(crate) fn descend(&mut self, max_moves: usize) -> usize {
        let inst = self.inst;
        let (m_n, k) = (inst.m, inst.k);
        let mut moves = 0;
        loop {
            let mut improved = false;
            for t in 0..m_n {
                for s in 0..k {
                    let old = (self.def[t], self.cost[t]);
                    // Add an idle robot of species s to task t.
                    if self.idle[s] > 0 {
                        let new = self.trial(t, s, 1.0, s, 0.0);
                        if self.gain(old, new) {
                            self.apply(t, s, 1);
                            improved = true;
                            moves += 1;
                            continue;
                        }
                    }
                    if self.x[t * k + s] == 0 {
                        continue;
                    }
                    // Send one robot of species s from task t to idle.
                    let new = self.trial(t, s, -1.0, s, 0.0);
                    if self.gain(old, new) {
                        self.apply(t, s, -1);
                        improved = true;
                        moves += 1;
                        continue;
                    }
                    // Change species s -> r within task t (r idle).
                    let mut done = false;
                    for r in 0..k {
                        if r == s || self.idle[r] == 0 {
                            continue;
                        }
                        let new = self.trial(t, s, -1.0, r, 1.0);
                        if self.gain(old, new) {
                            self.apply(t, s, -1);
                            self.apply(t, r, 1);
                            done = true;
                            break;
                        }
                    }
                    if done {
                        improved = true;
                        moves += 1;
                        continue;
                    }
                    // Move one robot of species s from t to t2, or swap it with one of species r.
                    'outer: for t2 in 0..m_n {
                        if t2 == t {
                            continue;
                        }
                        let old2 = (old.0 + self.def[t2], old.1 + self.cost[t2]);
                        let a = self.trial(t, s, -1.0, s, 0.0);
                        let b = self.trial(t2, s, 1.0, s, 0.0);
                        if self.gain(old2, (a.0 + b.0, a.1 + b.1)) {
                            self.apply(t, s, -1);
                            self.apply(t2, s, 1);
                            done = true;
                            break;
                        }
                        for r in 0..k {
                            if r == s || self.x[t2 * k + r] == 0 {
                                continue;
                            }
                            let a = self.trial(t, s, -1.0, r, 1.0);
                            let b = self.trial(t2, s, 1.0, r, -1.0);
                            if self.gain(old2, (a.0 + b.0, a.1 + b.1)) {
                                self.apply(t, s, -1);
                                self.apply(t, r, 1);
                                self.apply(t2, r, -1);
                                self.apply(t2, s, 1);
                                done = true;
                                break 'outer;
                            }
                        }
                    }
                    if done {
                        improved = true;
                        moves += 1;
                    }
                }
            }
            if !improved || moves >= max_moves {
                break;
            }
        }
        self.resync();
        moves
    }
}

/// Deterministic 64-bit generator (SplitMix64).
pub(crate) struct Rng(u64);

impl Rng {
    pub(crate) fn new(seed: u64) -> Self {
        Self(seed)
    }
    pub(crate) fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub(crate) fn below(&mut self, n: usize) -> usize {
        if n == 0 {
            0
        } else {
            (self.next_u64() % n as u64) as usize
        }
    }
}

/// Iterated local search from each start; returns the best `(x, merit)` found.
/// Each perturbation round costs one budget node; stops after `rounds` rounds or
/// `patience` rounds without improvement.
pub(crate) fn improve(
    inst: &Inst,
    cover: bool,
    starts: &[Vec<u32>],
    rounds: usize,
    patience: usize,
    budget: &mut Budget,
) -> Option<(Vec<u32>, (f64, f64))> {
    let mut best: Option<(Vec<u32>, (f64, f64))> = None;
    let mut rng = Rng::new(0x5EED_C0A1_1710_0001);
    let max_moves = 20 * inst.m * inst.k + 100;
    for start in starts {
        let mut ls = Local::new(inst, cover, start.clone());
        ls.descend(max_moves);
        let mut local_best = (ls.x.clone(), ls.merit());
        let mut since = 0;
        for _ in 0..rounds {
            if since >= patience || !budget.tick(1) || !budget.check_time() {
                break;
            }
            if inst.k == 0 || inst.m == 0 {
                break;
            }
            // Perturb: a few random robot moves (between tasks and idle).
            let kicks = 2 + rng.below(3);
            for _ in 0..kicks {
                let s = rng.below(inst.k);
                let from = rng.below(inst.m + 1); // inst.m = idle
                let to = rng.below(inst.m + 1);
                if from == to {
                    continue;
                }
                let avail = if from == inst.m {
                    ls.idle[s]
                } else {
                    ls.x[from * inst.k + s]
                };
                if avail == 0 {
                    continue;
                }
                if from < inst.m {
                    ls.apply(from, s, -1);
                }
                if to < inst.m {
                    ls.apply(to, s, 1);
                }
            }
            ls.descend(max_moves);
            let mer = ls.merit();
            if better(mer, local_best.1, cover) {
                local_best = (ls.x.clone(), mer);
                since = 0;
            } else {
                since += 1;
                ls.x.clone_from(&local_best.0);
                ls.resync();
            }
        }
        let take = match &best {
            None => true,
            Some((_, b)) => better(local_best.1, *b, cover),
        };
        if take {
            best = Some(local_best);
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DMatrix;

    fn inst() -> (CoalitionProblem, Inst) {
        let q = DMatrix::from_row_slice(3, 2, &[1.0, 0.0, 0.0, 1.0, 1.0, 1.0]);
        let t = DMatrix::from_row_slice(2, 2, &[2.0, 1.0, 1.0, 2.0]);
        let p = CoalitionProblem::new(q, vec![2, 2, 2], vec![4.0, 4.0], t).unwrap();
        let i = Inst::new(&p, vec![0, 1, 2]);
        (p, i)
    }

    #[test]
    fn descent_reaches_exact_target() {
        let (_, i) = inst();
        let mut ls = Local::new(&i, false, vec![0; 6]);
        ls.descend(1000);
        let (_, c) = ls.merit();
        assert!(c < 1e-20, "cost {c}");
        // Column sums respected.
        for s in 0..3 {
            assert!(ls.x[s] + ls.x[3 + s] <= 2);
        }
    }

    #[test]
    fn improve_respects_counts_and_covers() {
        let (p, i) = inst();
        let mut b = Budget::new(None, None);
        let (x, (d, _)) = improve(&i, true, &[vec![0; 6]], 20, 5, &mut b).unwrap();
        assert_eq!(d, 0.0);
        let full = i.expand(&x, 3);
        assert!(p.is_feasible(&full));
        assert!(crate::solver::evaluate(&p, &full).1);
    }

    #[test]
    fn rng_is_deterministic() {
        let mut a = Rng::new(7);
        let mut b = Rng::new(7);
        assert_eq!(a.next_u64(), b.next_u64());
        assert!(a.below(5) < 5);
        assert_eq!(a.below(0), 0);
    }
}

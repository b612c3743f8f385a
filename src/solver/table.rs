//! Exact engine for small per-task boxes: enumeration, down-set minimum tables, task DFS.
//!
//! The objective separates per task, `D^2 = sum_m c_m(x_m)` with
//! `c_m(x) = sum_u ((x Q)_u - Y*_mu)^2 / T_u^2`, and the tasks are coupled only by the column
//! sums. Every task shares the box `B = prod_s {0..N_s}`; for each task we enumerate `B` once
//! and build `best_m[c] = min { c_m(x) : x <= c, x a candidate }` (candidates: covering rows in
//! coverage mode, all rows otherwise) by one cumulative-minimum pass per species. A row that is
//! not the minimum of its own down-set is dominated (a smaller row with no larger cost fits
//! wherever it fits), so only the remaining "efficient" rows are branched on. The depth-first
//! search fixes tasks one by one in cost order with the exact bound
//! `partial + sum_{j not fixed} best_j[remaining capacity]` and closes the last task with one
//! table look-up. When a first pass of [`FIRST_PASS_NODES`] does not finish, subgradient
//! ascent fixes multipliers `lambda >= 0` on the column sums and the search restarts with the
//! extra bound `sum_j h_j[c] - lambda . c`, `h_j[c] = min_{x <= c} c_j(x) + lambda . x` (again a
//! down-set table), visiting rows by reduced cost. It is exact, and it proves coverage
//! infeasible when no combination of covering rows fits (a finite sentinel above every covering
//! allocation's cost lets the bounds prune). It must never be used on boxes above
//! [`TABLE_MAX_BOX`] (memory/time).

// Index loops mirror the formulas (several arrays share one index).
#![allow(clippy::needless_range_loop)]

use super::budget::Budget;
use super::heuristic::{Inst, improve};
use super::{COVER_TOL, CoalitionProblem, Engine, PhaseResult, Stop, row_eval};

/// Largest per-task box handled by tables.
pub(crate) const TABLE_MAX_BOX: u64 = 1 << 20;
/// Largest total table size (tasks x box).
pub(crate) const TABLE_MAX_CELLS: u64 = 1 << 22;

/// Species that can matter: robots exist and at least one trait is non-zero.
pub(crate) fn active_species(p: &CoalitionProblem) -> Vec<usize> {
    (0..p.n_species())
        .filter(|&s| p.counts()[s] > 0 && (0..p.n_traits()).any(|u| p.qn(s, u) != 0.0))
        .collect()
}

fn box_size(p: &CoalitionProblem, active: &[usize]) -> u64 {
    let mut b: u64 = 1;
    for &s in active {
        b = b.saturating_mul(u64::from(p.counts()[s]) + 1);
    }
    b
}

/// Whether the table engine applies to `p`.
pub(crate) fn fits(p: &CoalitionProblem) -> bool {
    let b = box_size(p, &active_species(p));
    b <= TABLE_MAX_BOX && b.saturating_mul(p.n_tasks() as u64) <= TABLE_MAX_CELLS
}

/// The table engine.
pub(crate) struct TableEngine;

/// Nodes of the first (plain-bound) pass before Lagrange multipliers are added.
const FIRST_PASS_NODES: u64 = 300;
/// Perturbation rounds of the local search that polishes the greedy incumbent.
const POLISH_ROUNDS: usize = 8;
/// Subgradient iterations for the multipliers.
const LAGRANGE_ITERS: usize = 40;

/// A descent-only incumbent from the empty allocation (used when time ran out before the
/// tables were built); never claims a bound.
fn quick_incumbent(
    p: &CoalitionProblem,
    g: &Geometry,
    cover: bool,
    budget: &mut Budget,
) -> Option<PhaseResult> {
    let inst = Inst::new(p, g.active.clone());
    let start = vec![0u32; inst.m * inst.k];
    let (x, (def, _)) = improve(&inst, cover, &[start], 0, 0, budget)?;
    let allocation = inst.expand(&x, p.n_species());
    let ok = !cover || (def == 0.0 && super::evaluate(p, &allocation).1);
    Some(PhaseResult {
        allocation,
        allocation_found: ok,
        lower_bound2: 0.0,
        proven: false,
    })
}

/// Per-task tables.
struct TaskTable {
    best_cost: Vec<f64>,
    best_idx: Vec<u32>,
    /// Efficient rows `(cost, box index)`, ascending by cost then index.
    rows: Vec<(f64, u32)>,
    /// Digits of `rows`, `k` per row.
    digits: Vec<u32>,
}

/// Shared box geometry over the active species.
struct Geometry {
    active: Vec<usize>,
    radix: Vec<u32>,
    stride: Vec<u32>,
    size: usize,
}

impl Geometry {
    fn new(p: &CoalitionProblem) -> Self {
        let active = active_species(p);
        let radix: Vec<u32> = active.iter().map(|&s| p.counts()[s] + 1).collect();
        let mut stride = Vec::with_capacity(active.len());
        let mut acc: u32 = 1;
        for &r in &radix {
            stride.push(acc);
            acc = acc.saturating_mul(r);
        }
        Self {
            active,
            radix,
            stride,
            size: acc as usize,
        }
    }

    fn decode(&self, mut idx: u32, out: &mut [u32]) {
        for (j, &r) in self.radix.iter().enumerate() {
            out[j] = idx % r;
            idx /= r;
        }
    }
}

fn build_table(p: &CoalitionProblem, g: &Geometry, m: usize, cover: bool) -> TaskTable {
    let k = g.active.len();
    let u_n = p.n_traits();
    let size = g.size;
    let mut best_cost = vec![f64::INFINITY; size];
    let mut best_idx = vec![u32::MAX; size];
    let target: Vec<f64> = (0..u_n).map(|u| p.yn(m, u)).collect();
    // part[j*u_n + u] = sum over active j' >= j of d_j' * q_j'u, added from the highest j' down
    // (the same order as `row_eval`, whose extra terms for inactive species are exact zeros).
    let mut part = vec![0.0f64; (k + 1) * u_n];
    let mut d = vec![0u32; k];
    let qa: Vec<f64> = g
        .active
        .iter()
        .flat_map(|&s| (0..u_n).map(move |u| p.qn(s, u)))
        .collect();
    for idx in 0..size {
        let mut cost = 0.0;
        let mut covered = true;
        for u in 0..u_n {
            let a = part[u];
            let dd = a - target[u];
            cost += dd * dd;
            if a < target[u] - COVER_TOL {
                covered = false;
            }
        }
        if !cover || covered {
            best_cost[idx] = cost;
            best_idx[idx] = idx as u32;
        }
        // Odometer step.
        let mut j = 0;
        while j < k {
            d[j] += 1;
            if d[j] < g.radix[j] {
                break;
            }
            d[j] = 0;
            j += 1;
        }
        if j == k {
            break;
        }
        for i in (0..=j).rev() {
            let x = f64::from(d[i]);
            for u in 0..u_n {
                part[i * u_n + u] = part[(i + 1) * u_n + u] + x * qa[i * u_n + u];
            }
        }
    }
    // Candidate flags before the down-set passes overwrite entries.
    let own: Vec<bool> = best_idx
        .iter()
        .enumerate()
        .map(|(i, &b)| b == i as u32)
        .collect();
    for j in 0..k {
        let stride = g.stride[j] as usize;
        let len = g.radix[j] as usize;
        let block = stride * len;
        let mut base = 0;
        while base < size {
            for t in 1..len {
                let row = base + t * stride;
                for i in row..row + stride {
                    let src = i - stride;
                    let (cs, is) = (best_cost[src], best_idx[src]);
                    if cs < best_cost[i] || (cs == best_cost[i] && is < best_idx[i]) {
                        best_cost[i] = cs;
                        best_idx[i] = is;
                    }
                }
            }
            base += block;
        }
    }
    let mut rows: Vec<(f64, u32)> = (0..size)
        .filter(|&i| own[i] && best_idx[i] == i as u32)
        .map(|i| (best_cost[i], i as u32))
        .collect();
    rows.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    let mut digits = vec![0u32; rows.len() * k];
    for (r, &(_, idx)) in rows.iter().enumerate() {
        g.decode(idx, &mut digits[r * k..(r + 1) * k]);
    }
    TaskTable {
        best_cost,
        best_idx,
        rows,
        digits,
    }
}

/// Fixed Lagrange multipliers on the column sums, as down-set tables:
/// `h_m[c] = min { c_m(x) + lambda . x : x <= c }`, `lamcap[c] = lambda . c`.
struct Lagrange {
    h: Vec<Vec<f64>>,
    lamcap: Vec<f64>,
    /// Per task: `(c + lambda . x, row position)` ascending.
    order: Vec<Vec<(f64, u32)>>,
}

/// In-place down-set minimum of plain values: `v[c] = min { v[x] : x <= c }`.
fn downset_min(g: &Geometry, v: &mut [f64]) {
    let size = g.size;
    for j in 0..g.active.len() {
        let stride = g.stride[j] as usize;
        let len = g.radix[j] as usize;
        let block = stride * len;
        let mut base = 0;
        while base < size {
            for t in 1..len {
                let row = base + t * stride;
                for i in row..row + stride {
                    let a = v[i - stride];
                    if a < v[i] {
                        v[i] = a;
                    }
                }
            }
            base += block;
        }
    }
}

/// Subgradient ascent on `L(lambda) = sum_m min_rows [c_m(x) + lambda . x] - lambda . N`.
/// Returns the best multipliers and their (valid) bound. `ub` steers the Polyak step.
fn lagrange_multipliers(
    g: &Geometry,
    tables: &[TaskTable],
    ub: f64,
    iters: usize,
    budget: &mut Budget,
) -> (Vec<f64>, f64) {
    let k = g.active.len();
    let cap: Vec<f64> = g.radix.iter().map(|&r| f64::from(r - 1)).collect();
    let mut lam = vec![0.0; k];
    let mut best_lam = lam.clone();
    let mut best_l = f64::NEG_INFINITY;
    let mut theta = 2.0;
    let mut since = 0;
    let mut used = vec![0.0; k];
    for _ in 0..iters {
        if !budget.tick(1) || !budget.check_time() {
            break;
        }
        used.fill(0.0);
        let mut l = 0.0;
        for t in tables {
            let mut best = f64::INFINITY;
            let mut bi = usize::MAX;
            for (r, &(c, _)) in t.rows.iter().enumerate() {
                if c >= best {
                    break;
                }
                let d = &t.digits[r * k..(r + 1) * k];
                let mut v = c;
                for j in 0..k {
                    v += lam[j] * f64::from(d[j]);
                }
                if v < best {
                    best = v;
                    bi = r;
                }
            }
            if bi == usize::MAX {
                return (lam, f64::INFINITY);
            }
            l += best;
            for j in 0..k {
                used[j] += f64::from(t.digits[bi * k + j]);
            }
        }
        for j in 0..k {
            l -= lam[j] * cap[j];
        }
        if l > best_l {
            best_l = l;
            best_lam.clone_from(&lam);
            since = 0;
        } else {
            since += 1;
            if since >= 3 {
                theta *= 0.5;
                since = 0;
            }
        }
        if best_l >= ub {
            break;
        }
        let mut norm2 = 0.0;
        let mut grad = vec![0.0; k];
        for j in 0..k {
            let gj = used[j] - cap[j];
            grad[j] = if lam[j] <= 0.0 && gj < 0.0 { 0.0 } else { gj };
            norm2 += grad[j] * grad[j];
        }
        if norm2 == 0.0 {
            break;
        }
        let step = theta * (ub - l).max(1e-9 * ub.abs() + 1e-15) / norm2;
        for j in 0..k {
            lam[j] = (lam[j] + step * grad[j]).max(0.0);
        }
    }
    (best_lam, best_l)
}

fn build_lagrange(g: &Geometry, tables: &[TaskTable], lam: &[f64]) -> Lagrange {
    let k = g.active.len();
    let order = tables
        .iter()
        .map(|t| {
            let mut o: Vec<(f64, u32)> = (0..t.rows.len())
                .map(|r| {
                    let d = &t.digits[r * k..(r + 1) * k];
                    let mut x = t.rows[r].0;
                    for j in 0..k {
                        x += lam[j] * f64::from(d[j]);
                    }
                    // Lowered slightly so the key never exceeds the exact reduced cost.
                    (x * (1.0 - 1e-12), r as u32)
                })
                .collect();
            o.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            o
        })
        .collect();
    let h = tables
        .iter()
        .map(|t| {
            let mut v = vec![f64::INFINITY; g.size];
            for (r, &(c, idx)) in t.rows.iter().enumerate() {
                let d = &t.digits[r * k..(r + 1) * k];
                let mut x = c;
                for j in 0..k {
                    x += lam[j] * f64::from(d[j]);
                }
                v[idx as usize] = x;
            }
            downset_min(g, &mut v);
            v
        })
        .collect();
    let mut lamcap = vec![0.0; g.size];
    let mut d = vec![0u32; k];
    for (i, slot) in lamcap.iter_mut().enumerate() {
        g.decode(i as u32, &mut d);
        let mut x = 0.0;
        for j in 0..k {
            x += lam[j] * f64::from(d[j]);
        }
        // Lowered by a relative margin so rounding can never lift the bound.
        *slot = x * (1.0 + 1e-12) + 1e-15;
    }
    Lagrange { h, lamcap, order }
}

struct Search<'a> {
    g: &'a Geometry,
    lag: Option<Lagrange>,
    tables: &'a [TaskTable],
    order: Vec<usize>,
    /// Chosen box index per level.
    choice: Vec<u32>,
    best_choice: Option<Vec<u32>>,
    inc: f64,
    stopped: bool,
    /// Node cap of the current pass (`u64::MAX`: none); `paused` when it was hit.
    pass_left: u64,
    paused: bool,
    /// Per level: (partial cost, capacity index, first row not yet started).
    frames: Vec<(f64, u32, usize)>,
    depth: usize,
}

impl Search<'_> {
    /// Lower bound for the tasks from `from_level` on with capacity `cap`: the larger of the
    /// independent minima and the Lagrangian bound.
    fn rest(&self, from_level: usize, cap: u32) -> f64 {
        let plain = self.plain_rest(from_level, cap);
        match &self.lag {
            Some(_) => plain.max(self.lag_rest(from_level, cap)),
            None => plain,
        }
    }

    fn plain_rest(&self, from_level: usize, cap: u32) -> f64 {
        let c = cap as usize;
        let mut s = 0.0;
        for &t in &self.order[from_level..] {
            s += self.tables[t].best_cost[c];
        }
        s
    }

    fn lag_rest(&self, from_level: usize, cap: u32) -> f64 {
        let c = cap as usize;
        let Some(l) = &self.lag else {
            return f64::NEG_INFINITY;
        };
        let mut h = -l.lamcap[c];
        for &t in &self.order[from_level..] {
            h += l.h[t][c];
        }
        h
    }

    /// Row visited `it`-th at a level of task `t`, with its sort key: rows by cost without
    /// multipliers, by reduced cost `c + lambda . x` with them. The matching monotone bound for
    /// all later rows is `partial + key + break_rest`.
    #[inline]
    fn item(&self, t: usize, it: usize) -> (usize, f64) {
        match &self.lag {
            Some(l) => {
                let (key, pos) = l.order[t][it];
                (pos as usize, key)
            }
            None => (it, self.tables[t].rows[it].0),
        }
    }

    fn break_rest(&self, from_level: usize, cap: u32) -> f64 {
        match &self.lag {
            Some(_) => self.lag_rest(from_level, cap),
            None => self.plain_rest(from_level, cap),
        }
    }

    fn dfs(
        &mut self,
        level: usize,
        partial: f64,
        cap: u32,
        cap_digits: &[u32],
        budget: &mut Budget,
    ) {
        let k = self.g.active.len();
        let last = self.order.len() - 1;
        let t = self.order[level];
        let n_rows = self.tables[t].rows.len();
        let rest_break = self.break_rest(level + 1, cap);
        self.depth = level;
        self.frames[level] = (partial, cap, 0);
        let mut next_digits = vec![0u32; k];
        for it in 0..n_rows {
            let (pos, key) = self.item(t, it);
            if partial + key + rest_break >= self.inc {
                break;
            }
            let table = &self.tables[t];
            let (c, ridx) = table.rows[pos];
            let rd = &table.digits[pos * k..(pos + 1) * k];
            if rd.iter().zip(cap_digits).any(|(a, b)| a > b) {
                continue;
            }
            self.frames[level].2 = it;
            if self.pass_left == 0 {
                self.paused = true;
                return;
            }
            self.pass_left -= 1;
            if !budget.tick(1) {
                self.stopped = true;
                return;
            }
            let ncap = cap - ridx;
            self.frames[level].2 = it + 1;
            if level + 1 == last {
                let lt = self.order[last];
                let total = partial + c + self.tables[lt].best_cost[ncap as usize];
                if total < self.inc {
                    self.choice[level] = ridx;
                    self.choice[last] = self.tables[lt].best_idx[ncap as usize];
                    self.inc = total;
                    self.best_choice = Some(self.choice.clone());
                }
                continue;
            }
            let lb = partial + c + self.rest(level + 1, ncap);
            if lb >= self.inc {
                continue;
            }
            self.choice[level] = ridx;
            let rd = &self.tables[t].digits[pos * k..(pos + 1) * k];
            for j in 0..k {
                next_digits[j] = cap_digits[j] - rd[j];
            }
            self.dfs(level + 1, partial + c, ncap, &next_digits, budget);
            if self.stopped || self.paused {
                return;
            }
            self.depth = level;
        }
        self.frames[level].2 = n_rows;
    }

    /// Lower bound over the subtrees left open when the search stopped.
    fn open_bound(&self) -> f64 {
        let mut lb = self.inc;
        for level in 0..=self.depth {
            let (partial, cap, from) = self.frames[level];
            let t = self.order[level];
            if from < self.tables[t].rows.len() {
                let (_, key) = self.item(t, from);
                lb = lb.min(partial + key + self.break_rest(level + 1, cap));
            }
        }
        lb
    }
}

impl Engine for TableEngine {
    fn run(
        &self,
        p: &CoalitionProblem,
        cover: bool,
        budget: &mut Budget,
        must_finish: bool,
        stop: Stop,
    ) -> Option<PhaseResult> {
        let g = Geometry::new(p);
        let m_n = p.n_tasks();
        let s_n = p.n_species();
        let k = g.active.len();
        if m_n == 0 || g.size == 0 {
            return None;
        }
        let mut tables: Vec<TaskTable> = Vec::with_capacity(m_n);
        for m in 0..m_n {
            if !budget.check_time() {
                // Out of time before the tables exist: a quick local-search incumbent at most.
                return must_finish
                    .then(|| quick_incumbent(p, &g, cover, budget))
                    .flatten();
            }
            tables.push(build_table(p, &g, m, cover));
        }
        let full = (g.size - 1) as u32;
        let root_lb: f64 = tables.iter().map(|t| t.best_cost[full as usize]).sum();
        let to_alloc = |choice_by_task: &[u32]| -> Vec<Vec<u32>> {
            let mut digits = vec![0u32; k];
            choice_by_task
                .iter()
                .map(|&idx| {
                    g.decode(idx, &mut digits);
                    let mut row = vec![0u32; s_n];
                    for (j, &s) in g.active.iter().enumerate() {
                        row[s] = digits[j];
                    }
                    row
                })
                .collect()
        };
        if !root_lb.is_finite() {
            // Some task has no candidate row at all (coverage impossible even alone).
            return Some(PhaseResult {
                allocation: vec![vec![0; s_n]; m_n],
                allocation_found: false,
                lower_bound2: f64::INFINITY,
                proven: true,
            });
        }
        // Greedy dive (fewest efficient rows first): each task takes its cheapest fitting row.
        let mut order: Vec<usize> = (0..m_n).collect();
        order.sort_by_key(|&t| (tables[t].rows.len(), t));
        let mut cap = full;
        let mut greedy_by_task = vec![0u32; m_n];
        let mut greedy_cost = 0.0;
        for &t in &order {
            let c = tables[t].best_cost[cap as usize];
            greedy_cost += c;
            if !c.is_finite() {
                break;
            }
            let idx = tables[t].best_idx[cap as usize];
            greedy_by_task[t] = idx;
            cap -= idx;
        }
        let first = |greedy_by_task: &[u32]| PhaseResult {
            allocation: to_alloc(greedy_by_task),
            allocation_found: true,
            lower_bound2: root_lb,
            proven: false,
        };
        if stop == Stop::AtFirst && greedy_cost.is_finite() {
            return Some(first(&greedy_by_task));
        }
        // Polish the greedy allocation (or, without one, the empty allocation) by local search.
        {
            let inst = Inst::new(p, g.active.clone());
            let mut start = vec![0u32; m_n * k];
            if greedy_cost.is_finite() {
                let mut d = vec![0u32; k];
                for t in 0..m_n {
                    g.decode(greedy_by_task[t], &mut d);
                    start[t * k..(t + 1) * k].copy_from_slice(&d);
                }
            }
            if let Some((x, (def, _))) = improve(&inst, cover, &[start], POLISH_ROUNDS, 4, budget)
                && (!cover || def == 0.0)
            {
                let mut cost = 0.0;
                let mut by_task = vec![0u32; m_n];
                let mut row = vec![0u32; s_n];
                let mut covered = true;
                for t in 0..m_n {
                    let mut idx = 0u32;
                    for (j, &sp) in g.active.iter().enumerate() {
                        row[sp] = x[t * k + j];
                        idx += x[t * k + j] * g.stride[j];
                    }
                    let (c, cv) = row_eval(p, t, &row);
                    cost += c;
                    covered &= cv;
                    by_task[t] = idx;
                }
                if (!cover || covered) && cost < greedy_cost {
                    greedy_cost = cost;
                    greedy_by_task = by_task;
                }
            }
        }
        if stop == Stop::AtFirst && greedy_cost.is_finite() {
            return Some(first(&greedy_by_task));
        }
        // Without a greedy incumbent (coverage mode), any covering allocation can be reduced to
        // efficient rows, so its cost is at most the sum of the largest efficient-row costs:
        // a slightly larger sentinel lets bounds prove that no covering allocation exists.
        let inc0 = if greedy_cost.is_finite() {
            greedy_cost
        } else {
            let ub0: f64 = tables
                .iter()
                .map(|t| t.rows.last().map_or(0.0, |r| r.0))
                .sum();
            ub0 * (1.0 + 1e-9) + 1e-12
        };
        // Row fixing: a row can only be part of an allocation better than `inc0` if its cost
        // plus the other tasks' minima in the capacity it leaves is below it. The down-set
        // tables keep all rows (their minima stay valid lower bounds).
        if m_n > 1 {
            let keep: Vec<Vec<bool>> = (0..m_n)
                .map(|t| {
                    tables[t]
                        .rows
                        .iter()
                        .map(|&(c, idx)| {
                            let left = (full - idx) as usize;
                            let others: f64 = (0..m_n)
                                .filter(|&j| j != t)
                                .map(|j| tables[j].best_cost[left])
                                .sum();
                            c + others < inc0
                        })
                        .collect()
                })
                .collect();
            for (t, table) in tables.iter_mut().enumerate() {
                let mut digits = Vec::with_capacity(table.digits.len());
                let mut rows = Vec::with_capacity(table.rows.len());
                for (r, &row) in table.rows.iter().enumerate() {
                    if keep[t][r] {
                        rows.push(row);
                        digits.extend_from_slice(&table.digits[r * k..(r + 1) * k]);
                    }
                }
                table.rows = rows;
                table.digits = digits;
            }
        }
        // Search order: fewest remaining rows first; the last level is a table look-up.
        let mut order: Vec<usize> = (0..m_n).collect();
        order.sort_by_key(|&t| (tables[t].rows.len(), t));
        let mut search = Search {
            g: &g,
            lag: None,
            tables: &tables,
            order: order.clone(),
            choice: vec![0; m_n],
            best_choice: None,
            inc: inc0,
            stopped: false,
            pass_left: FIRST_PASS_NODES,
            paused: false,
            frames: vec![(0.0, full, 0); m_n],
            depth: 0,
        };
        if greedy_cost.is_finite() {
            search.best_choice = Some(order.iter().map(|&t| greedy_by_task[t]).collect());
        }
        let mut root_lb = root_lb;
        let mut full_digits = vec![0u32; k];
        g.decode(full, &mut full_digits);
        if m_n > 1 && root_lb < search.inc {
            search.dfs(0, 0.0, full, &full_digits, budget);
            if search.paused && !search.stopped {
                // Hard instance: add fixed Lagrange multipliers on the column sums and restart.
                let (lam, lag_lb) =
                    lagrange_multipliers(&g, &tables, search.inc, LAGRANGE_ITERS, budget);
                if lag_lb.is_finite() {
                    root_lb = root_lb.max(lag_lb * (1.0 - 1e-12) - 1e-15);
                }
                if budget.check_time() {
                    search.lag = Some(build_lagrange(&g, &tables, &lam));
                }
                search.paused = false;
                search.pass_left = u64::MAX;
                if budget.exhausted() {
                    search.stopped = true;
                } else if root_lb < search.inc {
                    search.dfs(0, 0.0, full, &full_digits, budget);
                }
            }
        }
        let proven = !search.stopped && !search.paused;
        let lower_bound2 = if proven {
            if search.best_choice.is_some() {
                search.inc
            } else {
                f64::INFINITY
            }
        } else {
            search.open_bound().max(root_lb)
        };
        let (allocation, found) = match &search.best_choice {
            Some(levels) => {
                let mut by_task = vec![0u32; m_n];
                for (level, &t) in order.iter().enumerate() {
                    by_task[t] = levels[level];
                }
                (to_alloc(&by_task), true)
            }
            None => (vec![vec![0; s_n]; m_n], false),
        };
        Some(PhaseResult {
            allocation,
            allocation_found: found,
            lower_bound2,
            proven,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::{CoverPolicy, SolveOptions, brute_force, solve};
    use nalgebra::DMatrix;

    fn paper_like(counts: &[u32], target: &[[f64; 3]]) -> CoalitionProblem {
        let q = DMatrix::from_row_slice(
            4,
            3,
            &[
                30.0, 400.0, 40.0, 60.0, 320.0, 30.0, 15.0, 480.0, 45.0, 45.0, 350.0, 28.0,
            ],
        );
        let totals: Vec<f64> = (0..3)
            .map(|u| (0..4).map(|s| f64::from(counts[s]) * q[(s, u)]).sum())
            .collect();
        let t = DMatrix::from_fn(target.len(), 3, |m, u| target[m][u]);
        CoalitionProblem::new(q, counts.to_vec(), totals, t).unwrap()
    }

    #[test]
    fn geometry_decode_roundtrip() {
        let p = paper_like(&[2, 0, 3, 1], &[[0.0; 3]]);
        let g = Geometry::new(&p);
        assert_eq!(g.active, vec![0, 2, 3]);
        assert_eq!(g.size, 3 * 4 * 2);
        let mut d = vec![0; 3];
        g.decode(2 + 3 * 3 + 12, &mut d);
        assert_eq!(d, vec![2, 3, 1]);
    }

    #[test]
    fn downset_table_is_minimum_over_smaller_rows() {
        let p = paper_like(&[2, 1, 2, 1], &[[100.0, 1500.0, 120.0]]);
        let g = Geometry::new(&p);
        let t = build_table(&p, &g, 0, false);
        let mut d = vec![0; 4];
        let mut e = vec![0; 4];
        for c in 0..g.size {
            g.decode(c as u32, &mut d);
            let mut want = f64::INFINITY;
            for x in 0..g.size {
                g.decode(x as u32, &mut e);
                if e.iter().zip(&d).all(|(a, b)| a <= b) {
                    let row: Vec<u32> = e.clone();
                    want = want.min(crate::solver::row_eval(&p, 0, &row).0);
                }
            }
            assert_eq!(t.best_cost[c], want);
        }
        // Efficient rows are sorted ascending.
        assert!(t.rows.windows(2).all(|w| w[0].0 <= w[1].0));
    }

    #[test]
    fn matches_brute_force_on_paper_team() {
        let p = paper_like(
            &[3, 2, 2, 2],
            &[
                [100.0, 1500.0, 120.0],
                [70.0, 900.0, 80.0],
                [50.0, 700.0, 60.0],
            ],
        );
        for cover in [CoverPolicy::Prefer, CoverPolicy::Ignore] {
            let s = solve(
                &p,
                &SolveOptions {
                    cover,
                    ..Default::default()
                },
            )
            .unwrap();
            let b = brute_force(&p, cover).unwrap();
            assert!(s.optimal);
            assert_eq!(s.covered, b.covered);
            assert!((s.objective - b.objective).abs() < 1e-9);
            assert!(p.is_feasible(&s.allocation));
        }
    }

    #[test]
    fn node_limit_gives_valid_bound() {
        let p = paper_like(
            &[7, 3, 5, 4],
            &[
                [200.0, 3000.0, 250.0],
                [150.0, 2500.0, 200.0],
                [100.0, 2000.0, 150.0],
                [90.0, 1000.0, 100.0],
            ],
        );
        let full = solve(&p, &SolveOptions::default()).unwrap();
        let cut = solve(
            &p,
            &SolveOptions {
                node_limit: Some(2),
                ..Default::default()
            },
        );
        if let Ok(cut) = cut {
            assert!(p.is_feasible(&cut.allocation));
            assert!(cut.lower_bound <= cut.objective + 1e-15);
            if cut.covered == full.covered {
                assert!(cut.lower_bound <= full.objective + 1e-12);
                assert!(cut.objective >= full.objective - 1e-12);
            }
        }
        assert!(full.optimal);
    }
}

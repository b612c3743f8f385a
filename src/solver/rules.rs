//! The mission's rules as linear constraints of an integer program, for teams whose species box
//! is too large for the exact enumerations of [`super::constrained`].
//!
//! Variables are the allocation `x_ms` (tasks x species), integer. The rules are linear:
//! - species bounds per task: `lo_ms <= x_ms <= hi_ms` (with `hi_ms <= N_s`);
//! - robots per task: `r_lo_m <= sum_s x_ms <= r_hi_m`;
//! - trait requirements: `sum_s x_ms Q_su >= need_mu` (each row divided by the team's total
//!   `T_u`, and loosened by the rule's own slack so the relaxation never cuts an allocation
//!   the rule allows);
//! - the robots: `sum_m x_ms <= N_s`, or `= N_s` under `deploy_all`.
//!
//! [`RuleProgram::nearest`] minimises the squared distance of the normalised aggregates to a
//! target (the projection of CMTAB and its kin), optionally among covering allocations only, by
//! depth-first branch and bound over convex QP relaxations (clarabel), from a first allowed
//! allocation built greedily when the greedy build manages. Node bounds never trust the
//! solver: they are the Lagrangian value of the dual vector it returns, which weak duality
//! makes a lower bound for any multipliers (free for equalities, clamped at zero for
//! inequalities); the same vector with the objective's multipliers dropped is a Farkas
//! certificate when its value is positive. A candidate allocation is accepted only after the
//! exact check of [`Constraints::allows`] (integer arithmetic and the rules' own trait slack).
//! The best allocation found is then polished by moves and exchanges of robots among allowed
//! allocations. The search is deterministic for a node limit (fixed branching order, no
//! clock); it reports whether it finished (`proven`): a proven empty answer means no allocation
//! satisfies the rules.
//!
//! [`RuleProgram::sample`] draws among the allowed allocations by a Metropolis chain from an
//! allowed one: single-robot moves between tasks and the idle pool, and exchanges of two robots
//! between two tasks, each proposed uniformly, kept when the result is allowed. The proposal is
//! symmetric, so the chain's stationary law is uniform over the allowed allocations it can reach.

// Index loops mirror the formulas (several arrays share one index).
#![allow(clippy::needless_range_loop)]

use clarabel::algebra::CscMatrix;
use clarabel::solver::{
    DefaultSettingsBuilder, DefaultSolver, IPSolver, NonnegativeConeT, SupportedConeT, ZeroConeT,
};
use nalgebra::DMatrix;
use rand::RngExt;
use rand_chacha::ChaCha8Rng;

use super::COVER_TOL;
use super::budget::Budget;
use crate::cancel::Cancelled;
use crate::domain::{Constraints, Rule, TRAIT_SLACK, Team};

/// Most integer variables (tasks x species) a rule program takes.
pub const MAX_VARIABLES: usize = 4096;

/// Most candidate steps one polish of an incumbent may price (about a second of work).
const POLISH_EVALUATIONS: u64 = 2_000_000;

/// One linear requirement `sum_s coef_s x_ms >= rhs` on task `task`.
#[derive(Debug, Clone)]
struct Need {
    task: usize,
    coef: Vec<f64>,
    rhs: f64,
}

/// The rules of one team and its robots as an integer program.
#[derive(Debug, Clone)]
pub struct RuleProgram {
    team: Team,
    constraints: Constraints,
    counts: Vec<u32>,
    n_tasks: usize,
    lo: Vec<u32>,
    hi: Vec<u32>,
    robots: Vec<(u64, u64)>,
    needs: Vec<Need>,
    deploy_all: bool,
    /// The species' normalised active traits (species x active traits): what a target of
    /// [`Self::nearest`] is in.
    q: DMatrix<f64>,
}

/// What a search found: an allowed allocation (the best one found for [`RuleProgram::nearest`])
/// and whether the search finished (then the allocation is optimal, or none exists).
#[derive(Debug, Clone, PartialEq)]
pub struct Searched {
    pub rows: Option<Vec<Vec<u32>>>,
    pub proven: bool,
}

/// The objective of one search: `sum_ma (sum_s q_sa x_ms - y_ma)^2` (normalised active traits),
/// and whether only covering allocations (`>= y - COVER_TOL`) count.
struct Objective<'a> {
    q: &'a DMatrix<f64>,
    y: &'a DMatrix<f64>,
    cover: bool,
}

impl Objective<'_> {
    /// Adds task `m`'s terms for `row` to `cost`, trait by trait; whether the row covers the
    /// task's target.
    fn add_task(&self, m: usize, row: &[u32], cost: &mut f64) -> bool {
        let mut covered = true;
        for a in 0..self.q.ncols() {
            let agg: f64 = row
                .iter()
                .enumerate()
                .map(|(s, &x)| f64::from(x) * self.q[(s, a)])
                .sum();
            let gap = agg - self.y[(m, a)];
            *cost += gap * gap;
            covered &= gap >= -COVER_TOL;
        }
        covered
    }
}

/// A relaxation's certified bound and its point (tasks x species), if any.
struct Relaxed {
    bound: f64,
    x: Option<Vec<f64>>,
}

impl RuleProgram {
    /// The program of `constraints` (resolved against `team`) over the `counts` robots.
    pub fn new(constraints: &Constraints, team: &Team, counts: &[u32]) -> Self {
        let (m_n, s_n) = (constraints.n_tasks(), counts.len());
        let mut lo = vec![0u32; m_n * s_n];
        let mut hi: Vec<u32> = (0..m_n * s_n).map(|i| counts[i % s_n]).collect();
        let all: u64 = counts.iter().map(|&n| u64::from(n)).sum();
        let mut robots = vec![(0u64, all); m_n];
        let mut needs = Vec::new();
        for (rule, _) in constraints.rules() {
            match *rule {
                Rule::MinRobots { task, value } => robots[task].0 = robots[task].0.max(value),
                Rule::MaxRobots { task, value } => robots[task].1 = robots[task].1.min(value),
                Rule::SpeciesMin {
                    task,
                    species,
                    value,
                } => lo[task * s_n + species] = lo[task * s_n + species].max(value),
                Rule::SpeciesMax {
                    task,
                    species,
                    value,
                } => hi[task * s_n + species] = hi[task * s_n + species].min(value),
                Rule::MinTrait {
                    task,
                    trait_index,
                    value,
                } => {
                    let total = team.totals()[trait_index];
                    let scale = if total > 0.0 { total } else { 1.0 };
                    let coef = (0..s_n)
                        .map(|s| team.species()[s].traits[trait_index] / scale)
                        .collect();
                    // Looser than the rule: never cuts an allocation the exact check allows.
                    let rhs = (value - TRAIT_SLACK * value.abs()) / scale * (1.0 - 1e-12) - 1e-12;
                    needs.push(Need { task, coef, rhs });
                }
                Rule::DeployAll => {}
            }
        }
        let active = team.active_traits();
        let q = DMatrix::from_fn(s_n, active.len(), |s, k| {
            team.species()[s].traits[active[k]] / team.totals()[active[k]]
        });
        RuleProgram {
            team: team.clone(),
            constraints: constraints.clone(),
            counts: counts.to_vec(),
            n_tasks: m_n,
            lo,
            hi,
            robots,
            needs,
            deploy_all: constraints.deploy_all(),
            q,
        }
    }

    /// About how many bytes the program holds (its bounds, requirements, traits, team and
    /// rules).
    pub fn approx_bytes(&self) -> usize {
        let word = std::mem::size_of::<f64>();
        let cells = self.lo.len() + self.hi.len();
        let needs = self.needs.len() * (self.counts.len() * word + 4 * word);
        let team = self.team.n_species() * (self.team.n_traits() + 8) * word;
        let rules = self.constraints.rules().len() * 16 * word;
        std::mem::size_of::<Self>() + 4 * cells + needs + self.q.len() * word + team + rules
    }

    /// Steps of the sampling chain: enough to move every robot many times (20 per robot and
    /// task-species pair), at most 200,000.
    pub fn chain_steps(&self) -> usize {
        let robots: u64 = self.counts.iter().map(|&n| u64::from(n)).sum();
        let moves = 20 * (robots + self.lo.len() as u64);
        moves.min(200_000) as usize
    }

    /// Whether `rows` satisfies every rule and fits the robots (the exact check).
    pub fn allows(&self, rows: &[Vec<u32>]) -> bool {
        rows.len() == self.n_tasks
            && rows.iter().all(|r| r.len() == self.counts.len())
            && (0..self.counts.len()).all(|s| {
                rows.iter().map(|r| u64::from(r[s])).sum::<u64>() <= u64::from(self.counts[s])
            })
            && self.constraints.allows(rows, &self.team, &self.counts)
    }

    /// Whether task `m` may take `row` under its own rules.
    pub fn allows_row(&self, m: usize, row: &[u32]) -> bool {
        self.constraints.allows_row(m, row, &self.team)
    }

    /// The robots of each species the program allocates.
    pub fn counts(&self) -> &[u32] {
        &self.counts
    }

    /// Whether every robot must be deployed.
    pub fn deploy_all(&self) -> bool {
        self.deploy_all
    }

    /// Some allowed allocation, found by the search of [`Self::nearest`] towards the empty
    /// allocation and stopped at the first one, within `node_limit` relaxations.
    pub fn any(&self, node_limit: u64) -> Result<Searched, Cancelled> {
        let none = DMatrix::zeros(self.counts.len(), 0);
        let target = DMatrix::zeros(self.n_tasks, 0);
        let objective = Objective {
            q: &none,
            y: &target,
            cover: false,
        };
        self.search(&objective, true, node_limit)
    }

    /// The allowed allocation whose normalised aggregates (over the team's active traits) are
    /// nearest to `target` (tasks x active traits) in squared distance; with `cover`, among the
    /// allocations whose aggregates reach the target (within [`COVER_TOL`]) only. Within
    /// `node_limit` relaxations; the best allocation found when the search did not finish.
    pub fn nearest(
        &self,
        target: &DMatrix<f64>,
        cover: bool,
        node_limit: u64,
    ) -> Result<Searched, Cancelled> {
        let objective = Objective {
            q: &self.q,
            y: target,
            cover,
        };
        self.search(&objective, false, node_limit)
    }

    /// Exact cost and coverage of an allocation under an objective.
    fn cost(&self, obj: &Objective, rows: &[Vec<u32>]) -> (f64, bool) {
        let mut cost = 0.0;
        let mut covered = true;
        for (m, row) in rows.iter().enumerate() {
            covered &= obj.add_task(m, row, &mut cost);
        }
        (cost, covered)
    }

    /// Depth-first branch and bound (see the module documentation).
    fn search(&self, obj: &Objective, first: bool, node_limit: u64) -> Result<Searched, Cancelled> {
        let mut budget = Budget::new(None, Some(node_limit));
        let mut best: Option<(f64, Vec<Vec<u32>>)> = None;
        let closes = |bound: f64, best: &Option<(f64, Vec<Vec<u32>>)>| {
            best.as_ref()
                .is_some_and(|(inc, _)| first || bound >= inc - 1e-14 - 1e-9 * inc)
        };
        // A first incumbent built greedily, if the greedy build meets the rules.
        if let Some(x) = self.greedy() {
            self.offer(obj, &x, &mut best);
            if first && best.is_some() {
                return Ok(Searched {
                    rows: best.map(|(_, rows)| rows),
                    proven: true,
                });
            }
        }
        // (lo, hi, the parent's bound)
        let mut stack = vec![(self.lo.clone(), self.hi.clone(), 0.0f64)];
        let mut stopped = false;
        while let Some((lo, hi, parent)) = stack.pop() {
            if closes(parent, &best) {
                continue;
            }
            if !budget.tick(1) || !budget.check_time() {
                stopped = true;
                break;
            }
            let relaxed = self.relax(obj, &lo, &hi);
            let bound = relaxed.bound.max(parent);
            if bound == f64::INFINITY || closes(bound, &best) {
                continue;
            }
            let Some(x) = relaxed.x else {
                // No point to guide: split the widest variable.
                if let Some((i, split)) = widest(&lo, &hi) {
                    push_children(&mut stack, &lo, &hi, i, split, false, bound);
                } else {
                    self.offer(obj, &lo, &mut best);
                }
                continue;
            };
            // The rounded point, if the rules allow it.
            let rounded: Vec<u32> = x
                .iter()
                .enumerate()
                .map(|(i, &v)| v.round().clamp(f64::from(lo[i]), f64::from(hi[i])) as u32)
                .collect();
            let accepted = self.offer(obj, &rounded, &mut best);
            if first && best.is_some() {
                break;
            }
            let fractional = (0..x.len())
                .filter(|&i| lo[i] < hi[i])
                .map(|i| {
                    let v = x[i].clamp(f64::from(lo[i]), f64::from(hi[i]));
                    let f = v - v.floor();
                    (i, v, f.min(1.0 - f))
                })
                .filter(|&(_, _, frac)| frac > 1e-6)
                .max_by(|a, b| a.2.total_cmp(&b.2).then(b.0.cmp(&a.0)));
            match fractional {
                Some((i, v, _)) => {
                    let split = (v.floor() as u32).clamp(lo[i], hi[i] - 1);
                    let up_first = v - v.floor() >= 0.5;
                    push_children(&mut stack, &lo, &hi, i, split, up_first, bound);
                }
                // An integral relaxed point is this node's optimum when the rules allow it.
                None if accepted => {}
                None => {
                    if let Some((i, split)) = widest(&lo, &hi) {
                        push_children(&mut stack, &lo, &hi, i, split, false, bound);
                    }
                }
            }
        }
        if let Some(c) = budget.cancelled() {
            return Err(c);
        }
        if !first && let Some((cost, rows)) = &mut best {
            *cost = self.polish(obj, rows)?;
        }
        // A first allocation found answers a search for one; otherwise the search finished
        // when nothing is left to explore.
        let proven = first && best.is_some() || !stopped && stack.is_empty();
        Ok(Searched {
            rows: best.map(|(_, rows)| rows),
            proven,
        })
    }

    /// An allocation (tasks x species, flat) built greedily to meet the rules, when the greedy
    /// build manages: the species minima; then per task, robots up to its minimum (from the
    /// species with the most robots left) and its trait requirements (the species with the most
    /// of that trait first); then, under `deploy_all`, every robot left on a task with room.
    /// It respects every maximum and the counts as it goes; [`Self::offer`] checks the result.
    fn greedy(&self) -> Option<Vec<u32>> {
        let (m_n, s_n) = (self.n_tasks, self.counts.len());
        let mut x = self.lo.clone();
        let mut left: Vec<u64> = (0..s_n).map(|s| u64::from(self.counts[s])).collect();
        for s in 0..s_n {
            let used: u64 = (0..m_n).map(|m| u64::from(x[m * s_n + s])).sum();
            left[s] = left[s].checked_sub(used)?;
        }
        let robots = |x: &[u32], m: usize| -> u64 {
            x[m * s_n..(m + 1) * s_n]
                .iter()
                .map(|&v| u64::from(v))
                .sum()
        };
        // Adds robots of the best species by `rank` to task m while `short` holds.
        let fill = |x: &mut Vec<u32>,
                    left: &mut Vec<u64>,
                    m: usize,
                    rank: &dyn Fn(usize) -> f64,
                    short: &dyn Fn(&[u32]) -> bool|
         -> Option<()> {
            while short(x) {
                if robots(x, m) >= self.robots[m].1 {
                    return None;
                }
                let s = (0..s_n)
                    .filter(|&s| left[s] > 0 && x[m * s_n + s] < self.hi[m * s_n + s])
                    .filter(|&s| rank(s) > 0.0)
                    .max_by(|&a, &b| rank(a).total_cmp(&rank(b)).then(b.cmp(&a)))?;
                x[m * s_n + s] += 1;
                left[s] -= 1;
            }
            Some(())
        };
        for m in 0..m_n {
            let r_lo = self.robots[m].0;
            // The species with the most robots left when the task's turn came.
            let snapshot = left.clone();
            let most_left = |s: usize| snapshot[s] as f64 + 1.0;
            fill(&mut x, &mut left, m, &most_left, &|x| robots(x, m) < r_lo)?;
            for need in self.needs.iter().filter(|n| n.task == m) {
                let have = |x: &[u32]| -> f64 {
                    (0..s_n)
                        .map(|s| f64::from(x[m * s_n + s]) * need.coef[s])
                        .sum()
                };
                fill(&mut x, &mut left, m, &|s| need.coef[s], &|x| {
                    have(x) < need.rhs
                })?;
            }
        }
        if self.deploy_all {
            for s in 0..s_n {
                for m in 0..m_n {
                    let room_species = u64::from(self.hi[m * s_n + s] - x[m * s_n + s]);
                    let room_task = self.robots[m].1.saturating_sub(robots(&x, m));
                    let put = left[s].min(room_species).min(room_task);
                    x[m * s_n + s] += put as u32;
                    left[s] -= put;
                }
                if left[s] > 0 {
                    return None;
                }
            }
        }
        Some(x)
    }

    /// Steepest descent of the objective from the allowed allocation `rows` through allowed
    /// allocations: a move of one robot between two places (tasks, and the idle pool unless
    /// every robot must be deployed) or an exchange of two robots of other species between two
    /// tasks. Returns the cost reached. It polishes an incumbent the search left unproven, and
    /// stops after [`POLISH_EVALUATIONS`] candidate steps (whole sweeps only, so the result does
    /// not depend on the clock) or when the cancellation token fires.
    fn polish(&self, obj: &Objective, rows: &mut [Vec<u32>]) -> Result<f64, Cancelled> {
        let (m_n, s_n) = (self.n_tasks, self.counts.len());
        // A place's share of the objective (the idle pool's is 0); `None` when the rules or the
        // coverage forbid the row.
        let cost_of = |p: usize, row: &[u32]| -> Option<f64> {
            if p == m_n {
                return Some(0.0);
            }
            if !self.allows_row(p, row) {
                return None;
            }
            let mut cost = 0.0;
            let covered = obj.add_task(p, row, &mut cost);
            (covered || !obj.cover).then_some(cost)
        };
        let mut at = self.places_of(rows);
        let mut costs: Vec<f64> = (0..=m_n)
            .map(|p| cost_of(p, &at[p]).unwrap_or(f64::INFINITY))
            .collect();
        let places = if self.deploy_all { m_n } else { m_n + 1 };
        // Candidate steps of one sweep: moves and exchanges between every pair of places.
        let sweep = (places * places * s_n * (s_n + 1)) as u64;
        let mut spent = 0u64;
        while spent + sweep <= POLISH_EVALUATIONS {
            crate::cancel::check()?;
            spent += sweep;
            let mut best: Option<Step> = None;
            let mut consider = |a: usize, b: usize, ra: Vec<u32>, rb: Vec<u32>| {
                let (Some(ca), Some(cb)) = (cost_of(a, &ra), cost_of(b, &rb)) else {
                    return;
                };
                let before = costs[a] + costs[b];
                let gain = before - ca - cb;
                if gain > 1e-12 * before.max(1e-12) && best.as_ref().is_none_or(|b| gain > b.gain) {
                    best = Some(Step { gain, a, b, ra, rb });
                }
            };
            for a in 0..places {
                for b in 0..places {
                    if a == b {
                        continue;
                    }
                    for s in 0..s_n {
                        let (mut ra, mut rb) = (at[a].clone(), at[b].clone());
                        if ra[s] == 0 {
                            continue;
                        }
                        ra[s] -= 1;
                        rb[s] += 1;
                        consider(a, b, ra.clone(), rb.clone());
                        if a < b && a < m_n && b < m_n {
                            // Exchanges: then one robot of another species back from b to a.
                            for t in 0..s_n {
                                if t != s && rb[t] > 0 {
                                    let (mut ra2, mut rb2) = (ra.clone(), rb.clone());
                                    rb2[t] -= 1;
                                    ra2[t] += 1;
                                    consider(a, b, ra2, rb2);
                                }
                            }
                        }
                    }
                }
            }
            let Some(Step { a, b, ra, rb, .. }) = best else {
                break;
            };
            for (p, r) in [(a, ra), (b, rb)] {
                costs[p] = cost_of(p, &r).unwrap_or(f64::INFINITY);
                at[p] = r;
            }
        }
        rows.clone_from_slice(&at[..m_n]);
        Ok(costs[..m_n].iter().sum())
    }

    /// The rows of `rows` (tasks x species) followed by the robots they leave idle: the places
    /// robots move between, the idle pool last (index `n_tasks`).
    fn places_of(&self, rows: &[Vec<u32>]) -> Vec<Vec<u32>> {
        let idle: Vec<u32> = (0..self.counts.len())
            .map(|s| self.counts[s] - rows.iter().map(|r| r[s]).sum::<u32>())
            .collect();
        let mut at = rows.to_vec();
        at.push(idle);
        at
    }

    /// Keeps `x` (tasks x species, flat) as the incumbent when the rules allow it, it meets the
    /// objective's coverage and it is better; returns whether the rules (and coverage) allow it.
    fn offer(&self, obj: &Objective, x: &[u32], best: &mut Option<(f64, Vec<Vec<u32>>)>) -> bool {
        let rows: Vec<Vec<u32>> = x.chunks(self.counts.len()).map(<[u32]>::to_vec).collect();
        if !self.allows(&rows) {
            return false;
        }
        let (cost, covered) = self.cost(obj, &rows);
        if obj.cover && !covered {
            return false;
        }
        if best.as_ref().is_none_or(|(inc, _)| cost < *inc) {
            *best = Some((cost, rows));
        }
        true
    }

    /// The relaxation on the box `[lo, hi]`: a certified lower bound and the solver's point.
    fn relax(&self, obj: &Objective, lo: &[u32], hi: &[u32]) -> Relaxed {
        let infeasible = Relaxed {
            bound: f64::INFINITY,
            x: None,
        };
        let (m_n, s_n, a_n) = (self.n_tasks, self.counts.len(), obj.q.ncols());
        if self.quickly_empty(obj, lo, hi) {
            return infeasible;
        }
        let nx = m_n * s_n;
        let nr = m_n * a_n;
        // Rows (coefficient triplets over x, then r) and their right-hand sides; the first
        // `n_zero` rows are equalities.
        let mut rows: Vec<(Vec<(usize, f64)>, f64)> = Vec::new();
        for m in 0..m_n {
            for a in 0..a_n {
                let mut row: Vec<(usize, f64)> = (0..s_n)
                    .filter(|&s| obj.q[(s, a)] != 0.0)
                    .map(|s| (m * s_n + s, obj.q[(s, a)]))
                    .collect();
                row.push((nx + m * a_n + a, -1.0));
                rows.push((row, obj.y[(m, a)]));
            }
        }
        let column = |s: usize| (0..m_n).map(|m| (m * s_n + s, 1.0)).collect::<Vec<_>>();
        if self.deploy_all {
            for s in 0..s_n {
                rows.push((column(s), f64::from(self.counts[s])));
            }
        }
        let n_zero = rows.len();
        if !self.deploy_all {
            for s in 0..s_n {
                rows.push((column(s), f64::from(self.counts[s])));
            }
        }
        for (m, &(r_lo, r_hi)) in self.robots.iter().enumerate() {
            let all: Vec<(usize, f64)> = (0..s_n).map(|s| (m * s_n + s, 1.0)).collect();
            rows.push((all.clone(), r_hi as f64));
            if r_lo > 0 {
                let neg = all.iter().map(|&(i, _)| (i, -1.0)).collect();
                rows.push((neg, -(r_lo as f64)));
            }
        }
        for need in &self.needs {
            let row = (0..s_n)
                .filter(|&s| need.coef[s] != 0.0)
                .map(|s| (need.task * s_n + s, -need.coef[s]))
                .collect();
            rows.push((row, -need.rhs));
        }
        if obj.cover {
            for m in 0..m_n {
                for a in 0..a_n {
                    let row = (0..s_n)
                        .filter(|&s| obj.q[(s, a)] != 0.0)
                        .map(|s| (m * s_n + s, -obj.q[(s, a)]))
                        .collect();
                    rows.push((row, -(obj.y[(m, a)] - COVER_TOL)));
                }
            }
        }
        let n_rules = rows.len();
        // The node's box, for the solver (the bound minimises over it directly instead).
        for i in 0..nx {
            rows.push((vec![(i, -1.0)], -f64::from(lo[i])));
            rows.push((vec![(i, 1.0)], f64::from(hi[i])));
        }
        let (mut ri, mut ci, mut vv, mut b) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for (k, (row, rhs)) in rows.iter().enumerate() {
            for &(j, v) in row {
                ri.push(k);
                ci.push(j);
                vv.push(v);
            }
            b.push(*rhs);
        }
        let n = nx + nr;
        let a = CscMatrix::new_from_triplets(rows.len(), n, ri, ci, vv);
        let diag: Vec<usize> = (nx..n).collect();
        let p = CscMatrix::new_from_triplets(n, n, diag.clone(), diag, vec![2.0; nr]);
        let cones: Vec<SupportedConeT<f64>> =
            vec![ZeroConeT(n_zero), NonnegativeConeT(rows.len() - n_zero)];
        let mut settings = DefaultSettingsBuilder::default();
        settings.verbose(false).presolve_enable(false).max_iter(80);
        let unknown = Relaxed {
            bound: 0.0,
            x: None,
        };
        let Ok(settings) = settings.build() else {
            return unknown;
        };
        let Ok(mut solver) = DefaultSolver::new(&p, &vec![0.0; n], &a, &b, &cones, settings) else {
            return unknown;
        };
        solver.solve();
        let z = &solver.solution.z;
        if z.len() != rows.len() || solver.solution.x.len() != n {
            return unknown;
        }
        // Multipliers of the rule rows: free on equalities, clamped at zero on inequalities.
        let w: Vec<f64> = (0..n_rules)
            .map(|k| if k < n_zero { z[k] } else { z[k].max(0.0) })
            .map(|v| if v.is_finite() { v } else { 0.0 })
            .collect();
        let value = |w: &[f64]| -> (f64, f64) {
            let mut g = vec![0.0; nx];
            let mut constant = 0.0;
            let mut scale = 0.0;
            for (k, (row, rhs)) in rows[..n_rules].iter().enumerate() {
                if w[k] == 0.0 {
                    continue;
                }
                for &(j, v) in row {
                    if j < nx {
                        g[j] += w[k] * v;
                    }
                }
                constant -= w[k] * rhs;
                scale += (w[k] * rhs).abs();
            }
            let mut lin = constant;
            for i in 0..nx {
                let c = if g[i] >= 0.0 {
                    g[i] * f64::from(lo[i])
                } else {
                    g[i] * f64::from(hi[i])
                };
                lin += c;
                scale += c.abs();
            }
            (lin, scale)
        };
        // Farkas: the objective's multipliers dropped, a positive value proves the node empty.
        let mut ray = w.clone();
        ray[..nr].iter_mut().for_each(|v| *v = 0.0);
        let (lin, scale) = value(&ray);
        if lin.is_finite() && lin > 1e-9 * scale.max(1e-300) {
            return infeasible;
        }
        let (lin, mut scale) = value(&w);
        let quad: f64 = w[..nr].iter().map(|v| -v * v / 4.0).sum();
        scale += quad.abs();
        let bound = lin + quad - 1e-12 * scale - 1e-300;
        let x = solver.solution.x[..nx].to_vec();
        Relaxed {
            bound: if bound.is_finite() {
                bound.max(0.0)
            } else {
                0.0
            },
            x: x.iter().all(|v| v.is_finite()).then_some(x),
        }
    }

    /// Cheap proofs that the box `[lo, hi]` holds no allowed allocation.
    fn quickly_empty(&self, obj: &Objective, lo: &[u32], hi: &[u32]) -> bool {
        let (m_n, s_n) = (self.n_tasks, self.counts.len());
        if lo.iter().zip(hi).any(|(l, h)| l > h) {
            return true;
        }
        for s in 0..s_n {
            let least: u64 = (0..m_n).map(|m| u64::from(lo[m * s_n + s])).sum();
            let most: u64 = (0..m_n).map(|m| u64::from(hi[m * s_n + s])).sum();
            let n = u64::from(self.counts[s]);
            if least > n || self.deploy_all && most < n {
                return true;
            }
        }
        for (m, &(r_lo, r_hi)) in self.robots.iter().enumerate() {
            let least: u64 = lo[m * s_n..(m + 1) * s_n]
                .iter()
                .map(|&v| u64::from(v))
                .sum();
            let most: u64 = hi[m * s_n..(m + 1) * s_n]
                .iter()
                .map(|&v| u64::from(v))
                .sum();
            if least > r_hi || most < r_lo {
                return true;
            }
        }
        let reach = |m: usize, coef: &dyn Fn(usize) -> f64| -> f64 {
            (0..s_n).map(|s| f64::from(hi[m * s_n + s]) * coef(s)).sum()
        };
        if self
            .needs
            .iter()
            .any(|n| reach(n.task, &|s| n.coef[s]) < n.rhs)
        {
            return true;
        }
        obj.cover
            && (0..m_n).any(|m| {
                (0..obj.q.ncols())
                    .any(|a| reach(m, &|s| obj.q[(s, a)]) < obj.y[(m, a)] - COVER_TOL - 1e-12)
            })
    }

    /// An allowed allocation after `steps` steps of the chain of the module documentation from
    /// `start` (which must be allowed).
    pub fn sample(
        &self,
        start: &[Vec<u32>],
        steps: usize,
        rng: &mut ChaCha8Rng,
    ) -> Result<Vec<Vec<u32>>, Cancelled> {
        let (m_n, s_n) = (self.n_tasks, self.counts.len());
        let mut at = self.places_of(start);
        // Places are the tasks and, unless every robot must be deployed, the idle pool (m_n).
        let places = if self.deploy_all { m_n } else { m_n + 1 };
        if places < 2 || s_n == 0 {
            at.truncate(m_n);
            return Ok(at);
        }
        for step in 0..steps {
            if step % 1024 == 0 {
                crate::cancel::check()?;
            }
            let a = rng.random_range(0..places);
            let mut b = rng.random_range(0..places - 1);
            if b >= a {
                b += 1;
            }
            let s = rng.random_range(0..s_n);
            if rng.random_bool(0.5) {
                // Move one robot of species s from a to b.
                if at[a][s] == 0 {
                    continue;
                }
                shift(&mut at, a, b, s);
                if self.touched_allowed(&at, a, b) {
                    continue;
                }
                shift(&mut at, b, a, s);
            } else {
                // Exchange a robot of species s at a for one of species t at b.
                let t = rng.random_range(0..s_n);
                if s == t || at[a][s] == 0 || at[b][t] == 0 {
                    continue;
                }
                shift(&mut at, a, b, s);
                shift(&mut at, b, a, t);
                if self.touched_allowed(&at, a, b) {
                    continue;
                }
                shift(&mut at, a, b, t);
                shift(&mut at, b, a, s);
            }
        }
        at.truncate(m_n);
        Ok(at)
    }

    /// Whether the rows of the places a move touched (tasks; `n_tasks` is the idle pool) are
    /// allowed: the other rows did not change, and the robots are conserved by the move.
    fn touched_allowed(&self, at: &[Vec<u32>], a: usize, b: usize) -> bool {
        [a, b]
            .into_iter()
            .filter(|&m| m < self.n_tasks)
            .all(|m| self.allows_row(m, &at[m]))
    }
}

/// A step of [`RuleProgram::polish`]: its gain and the new rows of the two places it touches
/// (`a`, `b`; the task count stands for the idle pool).
struct Step {
    gain: f64,
    a: usize,
    b: usize,
    ra: Vec<u32>,
    rb: Vec<u32>,
}

/// Moves one robot of species `s` from place `from` to place `to`.
fn shift(at: &mut [Vec<u32>], from: usize, to: usize, s: usize) {
    at[from][s] -= 1;
    at[to][s] += 1;
}

/// The widest variable of a box and its middle, if any is not fixed.
fn widest(lo: &[u32], hi: &[u32]) -> Option<(usize, u32)> {
    (0..lo.len())
        .filter(|&i| lo[i] < hi[i])
        .max_by(|&i, &j| (hi[i] - lo[i]).cmp(&(hi[j] - lo[j])).then(j.cmp(&i)))
        .map(|i| (i, lo[i] + (hi[i] - lo[i] - 1) / 2))
}

/// Pushes the two children of splitting variable `i` at `split` (`<= split`, `> split`), the
/// one to explore first last.
fn push_children(
    stack: &mut Vec<(Vec<u32>, Vec<u32>, f64)>,
    lo: &[u32],
    hi: &[u32],
    i: usize,
    split: u32,
    up_first: bool,
    bound: f64,
) {
    let mut down = (lo.to_vec(), hi.to_vec(), bound);
    down.1[i] = split;
    let mut up = (lo.to_vec(), hi.to_vec(), bound);
    up.0[i] = split + 1;
    if up_first {
        stack.push(down);
        stack.push(up);
    } else {
        stack.push(up);
        stack.push(down);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::solver::constrained::tests::{
        all_allocations, assert_uniform, instance, large_rules, large_team, resolved, small_case,
    };
    use proptest::prelude::*;
    use rand::SeedableRng;

    /// A target and the normalised active trait matrix of `team`, drawn from `seed`.
    fn objective_of(team: &Team, n_tasks: usize, seed: u64) -> (DMatrix<f64>, DMatrix<f64>) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
        let totals = team.active_totals();
        let raw = team.active_q();
        let q = DMatrix::from_fn(raw.nrows(), raw.ncols(), |s, a| raw[(s, a)] / totals[a]);
        let y = DMatrix::from_fn(n_tasks, q.ncols(), |_, _| rng.random_range(0.0..0.7));
        (q, y)
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(200))]

        #[test]
        fn searches_agree_with_brute_force((team, tasks, spec, seed) in instance()) {
            let c = Constraints::resolve(&spec, &tasks, &team).unwrap();
            let counts = team.counts();
            let program = RuleProgram::new(&c, &team, &counts);
            let allowed: Vec<Vec<Vec<u32>>> = all_allocations(&counts, tasks.len())
                .into_iter()
                .filter(|a| c.allows(a, &team, &counts))
                .collect();
            let found = program.any(100_000).unwrap();
            prop_assert!(found.proven);
            prop_assert_eq!(found.rows.is_some(), !allowed.is_empty());
            if let Some(rows) = &found.rows {
                prop_assert!(c.allows(rows, &team, &counts));
            }
            let (q, y) = objective_of(&team, tasks.len(), seed);
            let objective = Objective { q: &q, y: &y, cover: false };
            for cover in [false, true] {
                let brute = allowed
                    .iter()
                    .map(|a| program.cost(&Objective { cover, ..objective }, a))
                    .filter(|&(_, covered)| covered || !cover)
                    .map(|(cost, _)| cost)
                    .fold(f64::INFINITY, f64::min);
                let got = program.nearest(&y, cover, 100_000).unwrap();
                prop_assert!(got.proven, "cover {cover}: not finished");
                match got.rows {
                    None => prop_assert!(brute == f64::INFINITY, "cover {cover}: missed {brute}"),
                    Some(rows) => {
                        prop_assert!(c.allows(&rows, &team, &counts));
                        let (cost, covered) = program.cost(&Objective { cover, ..objective }, &rows);
                        prop_assert!(covered || !cover);
                        prop_assert!(
                            (cost - brute).abs() <= 1e-9 * brute.max(1e-9),
                            "cover {cover}: {cost} against brute force {brute}"
                        );
                    }
                }
            }
            if let Some(start) = found.rows {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                for _ in 0..5 {
                    let rows = program.sample(&start, 200, &mut rng).unwrap();
                    prop_assert!(c.allows(&rows, &team, &counts), "the chain left the rules");
                }
            }
        }
    }

    #[test]
    fn the_chain_visits_the_allowed_allocations_uniformly() {
        let (team, c, allowed) = small_case();
        let program = RuleProgram::new(&c, &team, &team.counts());
        let start = program.any(1000).unwrap().rows.unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        assert_uniform(&allowed, || program.sample(&start, 100, &mut rng).unwrap());
    }

    #[test]
    fn a_large_team_under_rules_is_searched() {
        // 8 species of 15 robots, 8 tasks: far beyond the enumerations.
        let team = large_team(8, 15, 4);
        let c = resolved(&team, 8, large_rules(8));
        let counts = team.counts();
        let program = RuleProgram::new(&c, &team, &counts);
        let found = program.any(2_000).unwrap();
        let start = found.rows.expect("an allowed allocation");
        assert!(c.allows(&start, &team, &counts));
        let (q, y) = objective_of(&team, 8, 11);
        let near = program.nearest(&y, false, 500).unwrap();
        let rows = near.rows.expect("an allowed allocation near the target");
        assert!(c.allows(&rows, &team, &counts));
        let objective = Objective {
            q: &q,
            y: &y,
            cover: false,
        };
        assert!(program.cost(&objective, &rows).0 <= program.cost(&objective, &start).0);
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let drawn = program.sample(&start, 20_000, &mut rng).unwrap();
        assert!(c.allows(&drawn, &team, &counts));
        assert_ne!(drawn, start, "the chain moves");
        // The same seed gives the same draw.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        assert_eq!(program.sample(&start, 20_000, &mut rng).unwrap(), drawn);
    }

    #[test]
    fn infeasible_rules_are_proven_so() {
        let team = large_team(6, 30, 1);
        // Each task needs 50 robots: 200 > 180.
        let c = resolved(
            &team,
            4,
            serde_json::json!({
            "tasks": {"m0": {"min_robots": 50}, "m1": {"min_robots": 50},
                      "m2": {"min_robots": 50}, "m3": {"min_robots": 50}}}),
        );
        let program = RuleProgram::new(&c, &team, &team.counts());
        let found = program.any(10_000).unwrap();
        assert_eq!(
            found,
            Searched {
                rows: None,
                proven: true
            }
        );
    }

    #[test]
    fn the_largest_programs_stop_soon_after_a_deadline() {
        // 64 tasks x 64 species (the most variables taken) with rules; each relaxation is
        // large, the whole search far longer than the deadline.
        let team = large_team(64, 20, 3);
        let mut tasks = serde_json::Map::new();
        for m in 0..64 {
            tasks.insert(
                format!("m{m}"),
                serde_json::json!({"min_robots": 3, "max_robots": 40}),
            );
        }
        let c = resolved(
            &team,
            64,
            serde_json::json!({"tasks": tasks, "deploy_all": true}),
        );
        let program = RuleProgram::new(&c, &team, &team.counts());
        // One allowed allocation is found well within a deadline...
        let deadline = |ms| {
            crate::cancel::Cancel::new().child(Some(
                std::time::Instant::now() + std::time::Duration::from_millis(ms),
            ))
        };
        let found = deadline(5_000)
            .scope(|| program.any(1_000_000))
            .expect("found before the deadline");
        assert!(program.allows(&found.rows.expect("an allowed allocation")));
        // ...but the nearest one to a target is not proven in 300 ms: the search stops soon
        // after the deadline and reports the cancellation, not an incumbent.
        let (_, y) = objective_of(&team, 64, 5);
        let started = std::time::Instant::now();
        let outcome = deadline(300).scope(|| program.nearest(&y, false, 1_000_000));
        let took = started.elapsed();
        assert!(outcome.is_err(), "{outcome:?}");
        assert!(took.as_secs_f64() < 3.0, "stopped after {took:?}");
    }

    /// On a team the box still enumerates (5 species of 4-6 robots, 4 tasks, 3 traits: 8,820
    /// rows a task) and rules that bind, the projection's budget
    /// ([`super::super::constrained::PROJECTION_NODES`]) and polish find the exact optimum for
    /// most targets and come close for the others.
    #[test]
    fn the_budgeted_projection_is_near_the_exact_one() {
        use crate::solver::constrained::{AllowedBox, PROJECTION_NODES};
        let traits = [
            [3.0, 1.0, 0.0],
            [1.0, 4.0, 2.0],
            [0.0, 2.0, 5.0],
            [2.0, 2.0, 2.0],
            [4.0, 0.0, 1.0],
        ];
        let species: Vec<crate::domain::SpeciesSpec> = [6, 5, 6, 4, 5]
            .iter()
            .zip(traits)
            .enumerate()
            .map(|(s, (&count, t))| crate::domain::SpeciesSpec {
                name: format!("s{s}"),
                count,
                traits: t.to_vec(),
            })
            .collect();
        let team = Team::new(&["a", "b", "c"], &species).unwrap();
        let c = resolved(
            &team,
            4,
            serde_json::json!({
            "tasks": {"m0": {"min_robots": 3, "max_robots": 8, "species": {"s1": {"max": 0}}},
                      "m1": {"min_traits": {"c": 10}},
                      "m2": {"species": {"s3": {"min": 1}}},
                      "m3": {"max_robots": 6}},
            "deploy_all": true}),
        );
        let counts = team.counts();
        let program = RuleProgram::new(&c, &team, &counts);
        let exact_box = AllowedBox::new(&c, &team, &counts).unwrap();
        let (mut exact, mut worst, mut targets) = (0, 0.0f64, 0);
        for seed in 0..24 {
            let (q, y) = objective_of(&team, 4, seed);
            let objective = Objective {
                q: &q,
                y: &y,
                cover: false,
            };
            // Per task and row of the box: minus its share of the objective.
            let tables: Vec<Vec<f64>> = (0..4)
                .map(|m| {
                    let target = y.rows(m, 1).into_owned();
                    let task = Objective {
                        y: &target,
                        ..objective
                    };
                    exact_box
                        .rows()
                        .iter()
                        .map(|r| -program.cost(&task, std::slice::from_ref(r)).0)
                        .collect()
                })
                .collect();
            let (best, _) = exact_box.best(tables).unwrap().unwrap();
            let got = program.nearest(&y, false, PROJECTION_NODES).unwrap();
            let rows = got.rows.expect("an allowed allocation");
            assert!(c.allows(&rows, &team, &counts));
            let cost = program.cost(&objective, &rows).0;
            let optimum = -best;
            assert!(
                cost >= optimum - 1e-9,
                "below the optimum: {cost} < {optimum}"
            );
            targets += 1;
            if cost <= optimum + 1e-9 * optimum.max(1e-9) {
                exact += 1;
            }
            worst = worst.max(cost - optimum);
        }
        eprintln!("exact for {exact} of {targets} targets; worst excess {worst:.2e}");
        assert!(
            exact * 10 >= targets * 9,
            "exact for {exact} of {targets} targets"
        );
        assert!(worst < 0.05, "worst excess {worst}");
    }
}

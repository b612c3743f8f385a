//! How sharp each task's optimum is: the reward of the task's coalition in the problem's exact
//! optimum beside the best reward of any coalition one robot away from it (one robot added or
//! removed; within the team's counts, rules ignored).
//!
//! A map over traits can only find a peak that its neighbours hint at. When every coalition
//! one robot away earns a small part of the peak (a *needle*: a multimodal problem's narrow top
//! bump on a small team, say), nothing observed near it says it is there, and only a trial of
//! that very coalition finds it. `cocoa problems sharpness` prints these figures so that a
//! benchmark's hard cases can be told apart from a strategy's faults.

use serde::Serialize;

use super::Problem;

/// Below this ratio of the best neighbour's reward to the peak's, a task's optimum is called a
/// needle.
pub const NEEDLE_RATIO: f64 = 0.5;

/// One task of a problem's optimum and its best neighbour.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TaskSharpness {
    pub task: String,
    /// The task's coalition (species counts) in the exact optimum.
    pub coalition: Vec<u32>,
    /// Its expected reward.
    pub reward: f64,
    /// The coalition one robot away with the highest expected reward (none for a team of one
    /// robot of one species, the only case without a neighbour).
    pub neighbour: Option<Vec<u32>>,
    pub neighbour_reward: Option<f64>,
    /// `neighbour_reward / reward`, when the reward is positive.
    pub ratio: Option<f64>,
    /// `(reward - neighbour_reward) / optimum`: the share of the optimum lost when only this
    /// task's coalition moves to the neighbour (when the optimum is positive); negative where
    /// the neighbour earns more (it then takes a robot another task uses, or breaks a rule).
    pub lost: Option<f64>,
}

impl TaskSharpness {
    /// Whether the optimum's coalition is a needle ([`NEEDLE_RATIO`]).
    pub fn is_needle(&self) -> bool {
        self.ratio.is_some_and(|r| r < NEEDLE_RATIO)
    }
}

/// A problem's tasks, in order, with their sharpness.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ProblemSharpness {
    pub problem: String,
    pub kind: &'static str,
    pub robots: u64,
    pub optimum: f64,
    pub allocation: Vec<Vec<u32>>,
    pub tasks: Vec<TaskSharpness>,
}

/// The coalitions one robot away from `row` within `counts`, in a fixed order: one robot of a
/// species added or removed, so that each moves the aggregate by one robot's traits. (An
/// exchange of one species for another is left out: between species of similar traits it
/// leaves the aggregate nearly where it was, and says nothing about the peak's width.)
pub fn neighbours(row: &[u32], counts: &[u32]) -> Vec<Vec<u32>> {
    let mut out = Vec::new();
    for s in 0..row.len() {
        if row[s] < counts[s] {
            let mut r = row.to_vec();
            r[s] += 1;
            out.push(r);
        }
        if row[s] > 0 {
            let mut r = row.to_vec();
            r[s] -= 1;
            out.push(r);
        }
    }
    out
}

/// The sharpness of every task of `problem`'s optimum.
pub fn sharpness(problem: &Problem) -> ProblemSharpness {
    let counts = problem.team.counts();
    let reward = |m: usize, row: &[u32]| problem.truth.row_reward(m, &problem.team, row);
    let tasks = problem
        .optimum_allocation
        .rows()
        .iter()
        .enumerate()
        .map(|(m, row)| {
            let peak = reward(m, row);
            // The first of the best, in `neighbours`' order.
            let best = neighbours(row, &counts)
                .into_iter()
                .map(|r| {
                    let v = reward(m, &r);
                    (r, v)
                })
                .reduce(|best, next| if next.1 > best.1 { next } else { best });
            let neighbour_reward = best.as_ref().map(|(_, v)| *v);
            TaskSharpness {
                task: problem.tasks[m].to_string(),
                coalition: row.clone(),
                reward: peak,
                ratio: neighbour_reward.filter(|_| peak > 0.0).map(|v| v / peak),
                lost: neighbour_reward
                    .filter(|_| problem.optimum > 0.0)
                    .map(|v| (peak - v) / problem.optimum),
                neighbour: best.map(|(r, _)| r),
                neighbour_reward,
            }
        })
        .collect();
    ProblemSharpness {
        problem: problem.name.clone(),
        kind: problem.truth.kind(),
        robots: problem.team.robots(),
        optimum: problem.optimum,
        allocation: problem.optimum_allocation.rows().to_vec(),
        tasks,
    }
}

/// The plain-text table of `problems`: one block per problem, one line per task, and a closing
/// count of the needles.
pub fn table(problems: &[ProblemSharpness]) -> String {
    use std::fmt::Write;
    let fmt = |v: Option<f64>, digits: usize| v.map_or("-".to_owned(), |v| format!("{v:.digits$}"));
    // Coalitions and allocations as the trial records write them (`[[1,0],[0,2]]`).
    let row = |r: &[u32]| serde_json::to_string(r).unwrap_or_default();
    let mut out = String::new();
    let (mut needles, mut tasks, mut with_needle) = (0, 0, 0);
    for p in problems {
        let _ = writeln!(
            out,
            "{} ({}, {} robots): optimum {:.4} at {}",
            p.problem,
            p.kind,
            p.robots,
            p.optimum,
            serde_json::to_string(&p.allocation).unwrap_or_default()
        );
        let _ = writeln!(
            out,
            "  {:<12} {:<16} {:>9}  {:<16} {:>9} {:>6} {:>6}",
            "task", "coalition", "reward", "best neighbour", "reward", "ratio", "lost"
        );
        let mut any = false;
        for t in &p.tasks {
            tasks += 1;
            if t.is_needle() {
                needles += 1;
                any = true;
            }
            let _ = writeln!(
                out,
                "  {:<12} {:<16} {:>9.3}  {:<16} {:>9} {:>6} {:>6}{}",
                t.task,
                row(&t.coalition),
                t.reward,
                t.neighbour.as_deref().map_or("-".to_owned(), row),
                fmt(t.neighbour_reward, 3),
                fmt(t.ratio, 2),
                fmt(t.lost, 2),
                if t.is_needle() { "  needle" } else { "" }
            );
        }
        with_needle += usize::from(any);
    }
    let _ = writeln!(
        out,
        "needles (best neighbour under {NEEDLE_RATIO} of the peak): {needles} of {tasks} tasks, in {with_needle} of {} problems",
        problems.len()
    );
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::ProblemSpec;

    fn problem(var: f64) -> Problem {
        // One trait; species of 10 and 1 (counts 3 and 4); one bump at 21 (two big, one
        // small robot).
        let spec: ProblemSpec = serde_json::from_value(serde_json::json!({
            "name": "p",
            "tasks": ["a"],
            "traits": ["t"],
            "species": [
                {"name": "big", "count": 3, "traits": [10.0]},
                {"name": "small", "count": 4, "traits": [1.0]}
            ],
            "ground_truth": {
                "kind": "multimodal",
                "height": [[5.0]],
                "center": [[[21.0]]],
                "var": [[[var]]]
            },
            "noise_sd": [0.0]
        }))
        .unwrap();
        Problem::from_spec(&spec).unwrap()
    }

    #[test]
    fn neighbours_are_every_row_one_robot_away_within_the_counts() {
        // Add: species 1 (species 0 and 2 are full). Remove: species 0 or 2.
        assert_eq!(
            neighbours(&[1, 0, 2], &[1, 2, 2]),
            vec![vec![0, 0, 2], vec![1, 1, 2], vec![1, 0, 1]]
        );
        assert_eq!(neighbours(&[1], &[1]), vec![vec![0]]);
    }

    #[test]
    fn a_narrow_peak_is_a_needle_and_a_wide_one_is_not() {
        // sd 0.5: one small robot away (20 or 22) earns exp(-2) of the peak.
        let narrow = sharpness(&problem(0.25));
        assert_eq!(narrow.allocation, vec![vec![2, 1]]);
        let t = &narrow.tasks[0];
        assert!((t.reward - 5.0).abs() < 1e-12);
        let r = t.ratio.unwrap();
        assert!((r - (-2.0f64).exp()).abs() < 1e-12, "{r}");
        assert!(t.is_needle());
        assert!((t.lost.unwrap() - (1.0 - r)).abs() < 1e-12);
        // sd 5: one small robot away earns exp(-0.02) of it.
        let wide = sharpness(&problem(25.0));
        let t = &wide.tasks[0];
        assert!((t.ratio.unwrap() - (-0.02f64).exp()).abs() < 1e-12);
        assert!(!t.is_needle());
        let text = table(&[narrow, wide]);
        assert!(text.contains("needle\n"), "{text}");
        assert!(text.contains("1 of 2 tasks, in 1 of 2 problems"), "{text}");
    }

    /// Against brute force over the species box: the neighbour is the best row at L1 distance
    /// one from the coalition, on the paper's teams and generated problems of every shape.
    #[test]
    fn the_neighbour_is_the_best_row_one_robot_away() {
        use crate::sim::generate::{Shape, generate};
        let generated = generate(7, 6, &Shape::ALL).unwrap();
        let mut problems = crate::sim::paper_problems(None).unwrap();
        problems.extend(
            generated
                .problems
                .iter()
                .map(|spec| Problem::from_spec(spec).unwrap()),
        );
        for p in &problems {
            let s = sharpness(p);
            let rows = crate::solver::box_rows(&p.team.counts());
            for (m, t) in s.tasks.iter().enumerate() {
                let distance = |r: &[u32]| -> u32 {
                    r.iter()
                        .zip(&t.coalition)
                        .map(|(a, b)| a.abs_diff(*b))
                        .sum()
                };
                let best = rows
                    .iter()
                    .filter(|r| distance(r) == 1)
                    .map(|r| p.truth.row_reward(m, &p.team, r))
                    .fold(f64::NEG_INFINITY, f64::max);
                let neighbour = t.neighbour.as_deref().unwrap();
                assert_eq!(distance(neighbour), 1, "{}", s.problem);
                assert_eq!(t.neighbour_reward, Some(best), "{} {}", s.problem, t.task);
                assert_eq!(p.truth.row_reward(m, &p.team, neighbour), best);
                assert_eq!(t.reward, p.truth.row_reward(m, &p.team, &t.coalition));
                let lost = (t.reward - best) / p.optimum;
                assert!((t.lost.unwrap() - lost).abs() < 1e-15);
            }
        }
    }
}

//! Demonstration logs as CSV, one row per demonstration, in either of two layouts:
//!
//! - named (ours): `x.<task>.<species>` robots of a species on a task, `q.<species>.<trait>` the
//!   trait values of one robot of that species, `reward.<task>` the observed task reward;
//! - the reference code's: `X_sp{s}_task{m}`, `Q_trait{u}_sp{s}`, `score{m}` (1-based; tasks and
//!   traits in the mission's order, species named `sp{s}`); `total_score` is ignored.
//!
//! Every cell is checked; an error names the row (1 = the first data row) and the column.

use std::collections::BTreeMap;

use super::{DemonstrationSpec, DomainError, Name, SpeciesSpec};

fn bad(row: usize, column: &str, reason: impl Into<String>) -> DomainError {
    let field = if row == 0 {
        format!("header, column {column}")
    } else {
        format!("row {row}, column {column}")
    };
    DomainError::InvalidValue {
        field,
        reason: reason.into(),
    }
}

/// A reference-layout index (1-based, at most `len`) as a 0-based one.
fn one_based(column: &str, text: &str, what: &str, len: usize) -> Result<usize, DomainError> {
    let k: usize = text
        .parse()
        .map_err(|_| bad(0, column, format!("{what} index is not a number")))?;
    if k == 0 || k > len {
        return Err(bad(
            0,
            column,
            format!("{what} {k} does not exist (the mission has {len})"),
        ));
    }
    Ok(k - 1)
}

/// Parses a CSV body for a mission with `tasks` and `traits`.
pub fn parse_demonstrations_csv(
    body: &str,
    tasks: &[Name],
    traits: &[Name],
) -> Result<Vec<DemonstrationSpec>, DomainError> {
    let mut reader = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(body.as_bytes());
    let header: Vec<String> = reader
        .headers()
        .map_err(|e| bad(0, "header", e.to_string()))?
        .iter()
        .map(str::to_string)
        .collect();
    let mut seen = std::collections::HashSet::new();
    if let Some(dup) = header.iter().find(|h| !seen.insert(h.as_str())) {
        return Err(bad(0, dup, "the column appears twice"));
    }
    let reference = header.iter().any(|h| h.starts_with("X_sp"));
    // Column -> (kind, a, b) with names resolved.
    enum Col {
        X(usize, String),
        Q(String, String),
        R(usize),
        Ignore,
    }
    let mut columns = Vec::with_capacity(header.len());
    for h in &header {
        let col = if reference {
            if let Some(rest) = h.strip_prefix("X_sp") {
                let (s, m) = rest
                    .split_once("_task")
                    .ok_or_else(|| bad(0, h, "expected X_sp{s}_task{m}"))?;
                Col::X(one_based(h, m, "task", tasks.len())?, format!("sp{s}"))
            } else if let Some(rest) = h.strip_prefix("Q_trait") {
                let (u, s) = rest
                    .split_once("_sp")
                    .ok_or_else(|| bad(0, h, "expected Q_trait{u}_sp{s}"))?;
                let u = one_based(h, u, "trait", traits.len())?;
                Col::Q(format!("sp{s}"), traits[u].to_string())
            } else if let Some(m) = h.strip_prefix("score") {
                Col::R(one_based(h, m, "task", tasks.len())?)
            } else {
                Col::Ignore
            }
        } else {
            let parts: Vec<&str> = h.splitn(3, '.').collect();
            match parts.as_slice() {
                ["x", task, species] => {
                    let m = tasks
                        .iter()
                        .position(|t| t.as_str() == *task)
                        .ok_or_else(|| bad(0, h, format!("no task named {task:?}")))?;
                    Col::X(m, species.to_string())
                }
                ["q", species, t] => {
                    if !traits.iter().any(|u| u.as_str() == *t) {
                        let known: Vec<&str> = traits.iter().map(Name::as_str).collect();
                        return Err(bad(
                            0,
                            h,
                            format!(
                                "no trait named {t:?} (the mission's traits: {})",
                                known.join(", ")
                            ),
                        ));
                    }
                    Col::Q(species.to_string(), t.to_string())
                }
                ["reward", task] => Col::R(
                    tasks
                        .iter()
                        .position(|x| x.as_str() == *task)
                        .ok_or_else(|| bad(0, h, format!("no task named {task:?}")))?,
                ),
                _ => {
                    return Err(bad(
                        0,
                        h,
                        "unknown column (expected x.<task>.<species>, q.<species>.<trait> or reward.<task>)",
                    ));
                }
            }
        };
        columns.push(col);
    }
    let mut out = Vec::new();
    for (i, record) in reader.records().enumerate() {
        let row = i + 1;
        let record = record.map_err(|e| bad(row, "-", e.to_string()))?;
        let mut species: BTreeMap<String, (u32, BTreeMap<String, f64>)> = BTreeMap::new();
        let mut counts: BTreeMap<(usize, String), u32> = BTreeMap::new();
        let mut rewards = vec![None; tasks.len()];
        for (col, (cell, name)) in columns.iter().zip(record.iter().zip(&header)) {
            match col {
                Col::X(m, s) => {
                    let n: u32 = cell
                        .parse()
                        .map_err(|_| bad(row, name, format!("{cell:?} is not a robot count")))?;
                    counts.insert((*m, s.clone()), n);
                    species.entry(s.clone()).or_default().0 += n;
                }
                Col::Q(s, t) => {
                    let v: f64 = cell
                        .parse()
                        .map_err(|_| bad(row, name, format!("{cell:?} is not a number")))?;
                    super::limits::check_trait(v, name)
                        .map_err(|e| bad(row, name, e.to_string()))?;
                    species.entry(s.clone()).or_default().1.insert(t.clone(), v);
                }
                Col::R(m) => {
                    let v: f64 = cell
                        .parse()
                        .map_err(|_| bad(row, name, format!("{cell:?} is not a number")))?;
                    super::limits::check_reward(v, name)
                        .map_err(|e| bad(row, name, e.to_string()))?;
                    rewards[*m] = Some(v);
                }
                Col::Ignore => {}
            }
        }
        let rewards: Vec<f64> = rewards
            .iter()
            .enumerate()
            .map(|(m, r)| {
                r.ok_or_else(|| {
                    bad(
                        row,
                        &format!("reward of {}", tasks[m]),
                        "missing: every task needs its reward",
                    )
                })
            })
            .collect::<Result<_, _>>()?;
        let trait_names: Vec<String> = species
            .values()
            .flat_map(|(_, t)| t.keys().cloned())
            .collect::<std::collections::BTreeSet<_>>()
            .into_iter()
            .collect();
        let names: Vec<String> = species.keys().cloned().collect();
        let specs: Vec<SpeciesSpec> = species
            .iter()
            .map(|(name, (count, t))| {
                let values = trait_names
                    .iter()
                    .map(|u| {
                        t.get(u).copied().ok_or_else(|| {
                            bad(row, &format!("q.{name}.{u}"), "missing trait value")
                        })
                    })
                    .collect::<Result<Vec<_>, _>>()?;
                Ok(SpeciesSpec {
                    name: name.clone(),
                    count: (*count).max(1),
                    traits: values,
                })
            })
            .collect::<Result<_, DomainError>>()?;
        let allocation = (0..tasks.len())
            .map(|m| {
                names
                    .iter()
                    .map(|s| counts.get(&(m, s.clone())).copied().unwrap_or(0))
                    .collect()
            })
            .collect();
        out.push(DemonstrationSpec {
            traits: trait_names,
            species: specs,
            allocation,
            rewards,
        });
    }
    if out.is_empty() {
        return Err(bad(0, "-", "no demonstration rows"));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::domain::{Demonstration, unique_names};

    #[test]
    fn both_layouts_give_the_same_demonstration() {
        let tasks = unique_names(&["t1", "t2"], "tasks").unwrap();
        let traits = unique_names(&["speed", "payload"], "traits").unwrap();
        let named = "x.t1.sp1,x.t2.sp1,x.t1.sp2,x.t2.sp2,q.sp1.speed,q.sp1.payload,q.sp2.speed,q.sp2.payload,reward.t1,reward.t2\n2,1,0,1,3,10,1,20,1.5,2.5\n";
        let reference = "X_sp1_task1,X_sp1_task2,X_sp2_task1,X_sp2_task2,Q_trait1_sp1,Q_trait2_sp1,Q_trait1_sp2,Q_trait2_sp2,score1,score2,total_score\n2,1,0,1,3,10,1,20,1.5,2.5,4.0\n";
        let a = parse_demonstrations_csv(named, &tasks, &traits).unwrap();
        let b = parse_demonstrations_csv(reference, &tasks, &traits).unwrap();
        let da = Demonstration::from_spec(&a[0], &traits, 2).unwrap();
        let db = Demonstration::from_spec(&b[0], &traits, 2).unwrap();
        assert_eq!(da, db);
        assert_eq!(da.aggregate[0], vec![6.0, 20.0]);
        assert_eq!(da.aggregate[1], vec![4.0, 30.0]);
    }

    #[test]
    fn errors_name_row_and_column() {
        let tasks = unique_names(&["t1"], "tasks").unwrap();
        let traits = unique_names(&["speed"], "traits").unwrap();
        let err = parse_demonstrations_csv(
            "x.t1.a,q.a.speed,reward.t1\n1,2,3\n1,zz,3\n",
            &tasks,
            &traits,
        )
        .unwrap_err();
        assert_eq!(err.field(), "row 2, column q.a.speed");
        let err = parse_demonstrations_csv("x.t9.a,q.a.speed,reward.t1\n1,2,3\n", &tasks, &traits)
            .unwrap_err();
        assert_eq!(err.field(), "header, column x.t9.a");
        let err = parse_demonstrations_csv("x.t1.a,q.a.speed\n1,2\n", &tasks, &traits).unwrap_err();
        assert!(
            err.to_string().contains("every task needs its reward"),
            "{err}"
        );
    }
}

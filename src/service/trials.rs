//! The rules of trials: ask (a new pending trial, or the oldest pending one while
//! `max_pending` are in flight), observe (exactly once; the same rewards again are a no-op),
//! abandon, external trials (which must fit beside the pending ones), and the labels trials are
//! shown with.

use std::collections::BTreeMap;
use std::time::Instant;

use super::cells::Reads;
use super::{Missions, ServiceError, WriteGuard, not_found};
use crate::domain::{Allocation, Predicted, Team, TrialSource, TrialStatus};
use crate::store::{MissionRecord, NewTrial, TrialFilter, TrialRecord};

/// What a mission's trials are shown with: its task and trait names, and the species names of
/// each team version.
#[derive(Debug, Clone, PartialEq)]
pub struct Labels {
    pub tasks: Vec<String>,
    pub traits: Vec<String>,
    pub species: BTreeMap<u32, Vec<String>>,
}

impl Labels {
    fn of(mission: &MissionRecord, species: BTreeMap<u32, Vec<String>>) -> Self {
        Labels {
            tasks: mission.spec.tasks.iter().map(|t| t.to_string()).collect(),
            traits: mission.spec.traits.iter().map(|t| t.to_string()).collect(),
            species,
        }
    }

    /// The labels of `mission` with only its current team's species (version `version`): all a
    /// view of a trial of that team needs, without reading the team versions back.
    fn of_current_team(mission: &MissionRecord, version: u32, team: &Team) -> Self {
        Self::of(mission, BTreeMap::from([(version, species_names(team))]))
    }
}

fn species_names(team: &Team) -> Vec<String> {
    team.species().iter().map(|s| s.name.to_string()).collect()
}

/// A value with the labels it is shown with.
#[derive(Debug, Clone, PartialEq)]
pub struct Labelled<T> {
    pub labels: Labels,
    pub value: T,
}

/// A page of trials and the mission's revision when it was read.
#[derive(Debug, Clone, PartialEq)]
pub struct TrialList {
    pub trials: Vec<TrialRecord>,
    pub revision: i64,
}

impl Missions {
    /// The labels of a mission's trials.
    pub async fn labels(&self, id: i64) -> Result<Labels, ServiceError> {
        let mission = self.store.mission(id).await?.ok_or_else(|| not_found(id))?;
        let species = self
            .store
            .teams(id)
            .await?
            .into_iter()
            .map(|t| (t.version, species_names(&t.team)))
            .collect();
        Ok(Labels::of(&mission, species))
    }

    /// The task names of mission `id` (what named rewards are read by), without its teams.
    pub async fn task_names(&self, id: i64) -> Result<Vec<String>, ServiceError> {
        let mission = self.store.mission(id).await?.ok_or_else(|| not_found(id))?;
        Ok(Labels::of(&mission, BTreeMap::new()).tasks)
    }

    /// `value` with the labels of mission `id` (read after it, so that every team version it
    /// names is known).
    async fn labelled<T>(&self, id: i64, value: T) -> Result<Labelled<T>, ServiceError> {
        Ok(Labelled {
            labels: self.labels(id).await?,
            value,
        })
    }

    pub async fn trial(&self, id: i64, number: i64) -> Result<Labelled<TrialRecord>, ServiceError> {
        let labels = self.labels(id).await?;
        let trial = self.trial_of(id, number).await?;
        Ok(Labelled {
            labels,
            value: trial,
        })
    }

    /// A trial of a mission known to exist.
    async fn trial_of(&self, id: i64, number: i64) -> Result<TrialRecord, ServiceError> {
        self.store
            .trial(id, number)
            .await?
            .ok_or_else(|| ServiceError::not_found(format!("trial {number} of mission {id}")))
    }

    pub async fn trials(
        &self,
        id: i64,
        filter: &TrialFilter,
    ) -> Result<Labelled<TrialList>, ServiceError> {
        let mission = self.store.mission(id).await?.ok_or_else(|| not_found(id))?;
        let trials = self.store.trials(id, filter).await?;
        self.labelled(
            id,
            TrialList {
                trials,
                revision: mission.revision,
            },
        )
        .await
    }

    /// The next coalition: a new pending trial, or the oldest pending one when `max_pending`
    /// trials are already in flight. Returns the trial and whether it is new.
    pub async fn ask(&self, id: i64) -> Result<(Labelled<TrialRecord>, bool), ServiceError> {
        let mut guard = self.write(id).await?;
        let pending = guard.store.pending().await?;
        if pending.len() >= guard.mission().spec.max_pending as usize {
            drop(guard);
            return Ok((self.labelled(id, pending[0].clone()).await?, false));
        }
        let (trial, labels) = self.suggest(guard, &pending).await?;
        Ok((
            Labelled {
                labels,
                value: trial,
            },
            true,
        ))
    }

    /// A new suggestion beside the `pending` trials, stored (under the write's locks), with the
    /// labels it is shown with: the mission's, and its team's (the current one, which a new
    /// trial is of).
    async fn suggest(
        &self,
        mut guard: WriteGuard<'_>,
        pending: &[TrialRecord],
    ) -> Result<(TrialRecord, Labels), ServiceError> {
        let id = guard.mission().id;
        let engine = self.engine_for(&mut guard).await?;
        let reserved = reserved(pending);
        let available: Vec<u32> = engine
            .team()
            .counts()
            .iter()
            .zip(reserved.iter().chain(std::iter::repeat(&0)))
            .map(|(&n, &r)| n.saturating_sub(u32::try_from(r).unwrap_or(u32::MAX)))
            .collect();
        if available.iter().all(|&n| n == 0) {
            return Err(ServiceError::Conflict(format!(
                "no robot is free: the {} pending trials hold the whole team; observe or abandon one first",
                pending.len()
            )));
        }
        let beside: Vec<Vec<Vec<f64>>> = pending.iter().map(|t| t.aggregate.clone()).collect();
        let changed = self
            .change(engine, move |engine| {
                let start = Instant::now();
                let suggestion = engine.ask_within(&available, &beside)?;
                Ok((suggestion, start.elapsed().as_secs_f64()))
            })
            .await?;
        let (suggestion, seconds) = &changed.out;
        if let Some(timer) = &self.timer {
            timer.observe(*seconds);
        }
        let predicted: Vec<Predicted> = suggestion
            .predicted
            .iter()
            .map(|&(mean, std)| Predicted { mean, std })
            .collect();
        let labels = Labels::of_current_team(
            guard.mission(),
            changed.engine.team_version(),
            changed.engine.team(),
        );
        let trial = guard
            .store
            .insert_trial(
                &NewTrial {
                    status: TrialStatus::Pending,
                    source: TrialSource::Suggested,
                    team_version: changed.engine.team_version(),
                    allocation: suggestion.proposal.allocation.rows(),
                    aggregate: &suggestion.aggregate,
                    prediction: &predicted,
                    target: suggestion.proposal.target.as_deref(),
                    reason: &suggestion.proposal.reason,
                    rewards: None,
                    violations: &[],
                },
                &changed.write(),
            )
            .await?;
        // A suggestion borrows the maps and the team (`Mission::ask_within` takes them as
        // shared references in its context): reads computed before it still hold.
        self.publish(id, changed.engine, Reads::Unchanged, trial.revision);
        Ok((trial, labels))
    }

    /// Records the rewards of a pending trial. Posting the same rewards for a completed trial is
    /// a no-op (returns `false`); other rewards, or an abandoned trial, are a conflict.
    pub async fn observe(
        &self,
        id: i64,
        number: i64,
        rewards: Vec<f64>,
    ) -> Result<(Labelled<TrialRecord>, bool), ServiceError> {
        let trial = {
            let mut guard = self.write(id).await?;
            let trial = guard.store.trial(number).await?.ok_or_else(|| {
                ServiceError::not_found(format!("trial {number} of mission {id}"))
            })?;
            check_rewards(&rewards, guard.mission().spec.tasks.len())?;
            match trial.status {
                TrialStatus::Completed => {
                    let previous = trial.rewards.clone().unwrap_or_default();
                    if previous != rewards {
                        return Err(ServiceError::Conflict(format!(
                            "trial {number} is already completed with other rewards {previous:?}"
                        )));
                    }
                    trial
                }
                TrialStatus::Abandoned => {
                    return Err(ServiceError::Conflict(format!(
                        "trial {number} was abandoned; it cannot be observed"
                    )));
                }
                TrialStatus::Pending => {
                    let engine = self.engine_for(&mut guard).await?;
                    let rows = trial.allocation.rows().to_vec();
                    let r = rewards.clone();
                    let changed = self
                        .change(engine, move |engine| engine.tell(rows, &r).map(|_| ()))
                        .await?;
                    // A pending trial is of the current team (a team change waits for none).
                    let labels = Labels::of_current_team(
                        guard.mission(),
                        changed.engine.team_version(),
                        changed.engine.team(),
                    );
                    let trial = guard
                        .store
                        .complete_trial(number, &rewards, &changed.write())
                        .await?;
                    self.publish(id, changed.engine, Reads::Changed, trial.revision);
                    return Ok((
                        Labelled {
                            labels,
                            value: trial,
                        },
                        true,
                    ));
                }
            }
        };
        Ok((self.labelled(id, trial).await?, false))
    }

    /// Abandons a pending trial (no-op if already abandoned; conflict if completed).
    pub async fn abandon(
        &self,
        id: i64,
        number: i64,
    ) -> Result<Labelled<TrialRecord>, ServiceError> {
        let trial = {
            let mut guard = self.write(id).await?;
            let trial = guard.store.trial(number).await?.ok_or_else(|| {
                ServiceError::not_found(format!("trial {number} of mission {id}"))
            })?;
            match trial.status {
                TrialStatus::Pending => {
                    let from = guard.mission().revision;
                    let trial = guard.store.abandon_trial(number).await?;
                    // The engine is unchanged: the one held at the old revision is at the new.
                    self.cells.advance(id, from, trial.revision);
                    trial
                }
                TrialStatus::Abandoned => trial,
                TrialStatus::Completed => {
                    return Err(ServiceError::Conflict(format!(
                        "trial {number} is completed; it cannot be abandoned"
                    )));
                }
            }
        };
        self.labelled(id, trial).await
    }

    /// Records an allocation chosen outside the service, with its rewards.
    pub async fn external(
        &self,
        id: i64,
        allocation: Vec<Vec<u32>>,
        rewards: Vec<f64>,
    ) -> Result<Labelled<TrialRecord>, ServiceError> {
        let trial = {
            let mut guard = self.write(id).await?;
            let engine = self.engine_for(&mut guard).await?;
            check_rewards(&rewards, engine.n_tasks())?;
            let checked = Allocation::new(allocation, engine.team(), engine.n_tasks())?;
            // Robots reserved by pending trials are busy: an external trial must fit beside them.
            let pending = guard.store.pending().await?;
            if !pending.is_empty() {
                let mut used = checked.used();
                for (u, r) in used.iter_mut().zip(reserved(&pending)) {
                    *u += r;
                }
                if let Some(s) =
                    (0..used.len()).find(|&s| used[s] > u64::from(engine.team().species()[s].count))
                {
                    return Err(ServiceError::Conflict(format!(
                        "allocation: species {:?} has robots reserved by pending trials; the external trial does not fit beside them",
                        engine.team().species()[s].name.as_str()
                    )));
                }
            }
            let r = rewards.clone();
            let rows = checked.rows().to_vec();
            let changed = self
                .change(engine, move |engine| {
                    let predicted: Vec<Predicted> = engine
                        .predict_allocation(&checked)?
                        .into_iter()
                        .map(|(mean, std)| Predicted { mean, std })
                        .collect();
                    // A record of what happened: kept whatever rules it breaks, which it names.
                    let violations = engine.violations(&checked);
                    let observation = engine.tell(checked.rows().to_vec(), &r)?;
                    Ok((predicted, observation.aggregate.clone(), violations))
                })
                .await?;
            let (predicted, aggregate, violations) = &changed.out;
            let labels = Labels::of_current_team(
                guard.mission(),
                changed.engine.team_version(),
                changed.engine.team(),
            );
            let trial = guard
                .store
                .insert_trial(
                    &NewTrial {
                        status: TrialStatus::Completed,
                        source: TrialSource::External,
                        team_version: changed.engine.team_version(),
                        allocation: &rows,
                        aggregate,
                        prediction: predicted,
                        target: None,
                        reason: "external",
                        rewards: Some(&rewards),
                        violations,
                    },
                    &changed.write(),
                )
                .await?;
            self.publish(id, changed.engine, Reads::Changed, trial.revision);
            Labelled {
                labels,
                value: trial,
            }
        };
        Ok(trial)
    }
}

/// Robots of each species held by pending trials.
fn reserved(pending: &[TrialRecord]) -> Vec<u64> {
    let mut held: Vec<u64> = Vec::new();
    for trial in pending {
        for row in trial.allocation.rows() {
            if held.len() < row.len() {
                held.resize(row.len(), 0);
            }
            for (h, &x) in held.iter_mut().zip(row) {
                *h += u64::from(x);
            }
        }
    }
    held
}

fn check_rewards(rewards: &[f64], n_tasks: usize) -> Result<(), ServiceError> {
    if rewards.len() != n_tasks {
        return Err(ServiceError::invalid(
            "rewards",
            format!(
                "expected {n_tasks} rewards (one per task), found {}",
                rewards.len()
            ),
        ));
    }
    crate::domain::limits::check_rewards(rewards, "rewards")?;
    Ok(())
}

//! The rules of demonstrations: uploads all or nothing, recognised again by their canonical
//! body (not counted twice), at most [`limits::MAX_DEMONSTRATIONS_PER_UPLOAD`] per upload and
//! [`limits::MAX_DEMONSTRATIONS`] per mission; deleting one or all rebuilds the maps.

use std::collections::HashSet;

use super::cells::Reads;
use super::{DemonstrationRecord, Missions, ServiceError, not_found};
use crate::domain::{Demonstration, DemonstrationSpec, limits};

/// What an upload did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Uploaded {
    pub added: usize,
    pub duplicates: usize,
    /// Demonstrations the mission holds now.
    pub total: usize,
}

impl Missions {
    pub async fn demonstrations(&self, id: i64) -> Result<Vec<DemonstrationRecord>, ServiceError> {
        self.store.mission(id).await?.ok_or_else(|| not_found(id))?;
        Ok(self.store.demonstrations(id).await?)
    }

    /// Adds demonstrations; those already stored (same canonical body) are skipped. A bad
    /// demonstration rejects the whole upload.
    pub async fn add_demonstrations(
        &self,
        id: i64,
        specs: Vec<DemonstrationSpec>,
    ) -> Result<Uploaded, ServiceError> {
        let mut guard = self.write(id).await?;
        if specs.len() > limits::MAX_DEMONSTRATIONS_PER_UPLOAD {
            return Err(ServiceError::TooLarge(format!(
                "demonstrations: {} in one upload; at most {} (upload them in parts)",
                specs.len(),
                limits::MAX_DEMONSTRATIONS_PER_UPLOAD
            )));
        }
        let engine = self.engine_for(&mut guard).await?;
        let mut parsed = Vec::with_capacity(specs.len());
        for (i, spec) in specs.iter().enumerate() {
            let demo = Demonstration::from_spec(spec, engine.team().traits(), engine.n_tasks())
                .map_err(|e| {
                    ServiceError::invalid(
                        format!("demonstrations[{i}].{}", e.field()),
                        format!("demonstrations[{i}]: {e}"),
                    )
                })?;
            let body = serde_json::to_string(spec).expect("plain data serialises");
            parsed.push((body, demo));
        }
        let stored: HashSet<String> = guard
            .store
            .demonstrations()
            .await?
            .into_iter()
            .map(|d| serde_json::to_string(&d.spec).expect("plain data serialises"))
            .collect();
        let mut seen = HashSet::new();
        let fresh: Vec<(String, Demonstration)> = parsed
            .into_iter()
            .filter(|(body, _)| !stored.contains(body) && seen.insert(body.clone()))
            .collect();
        let duplicates = specs.len() - fresh.len();
        if fresh.is_empty() {
            return Ok(Uploaded {
                added: 0,
                duplicates,
                total: stored.len(),
            });
        }
        if stored.len() + fresh.len() > limits::MAX_DEMONSTRATIONS {
            return Err(ServiceError::invalid(
                "demonstrations",
                format!(
                    "the mission holds {} demonstrations and this upload adds {}; a mission holds at most {}",
                    stored.len(),
                    fresh.len(),
                    limits::MAX_DEMONSTRATIONS
                ),
            ));
        }
        let (bodies, demos): (Vec<String>, Vec<Demonstration>) = fresh.into_iter().unzip();
        let changed = self
            .change(engine, move |engine| engine.add_demonstrations(demos))
            .await?;
        let revision = guard
            .store
            .insert_demonstrations(&bodies, &changed.write())
            .await?;
        self.publish(id, changed.engine, Reads::Changed, revision);
        Ok(Uploaded {
            added: bodies.len(),
            duplicates,
            total: stored.len() + bodies.len(),
        })
    }

    /// Deletes one demonstration (or all) and rebuilds the maps without it.
    pub async fn delete_demonstrations(
        &self,
        id: i64,
        demo: Option<i64>,
    ) -> Result<u64, ServiceError> {
        let mut guard = self.write(id).await?;
        let rows = guard.store.demonstrations().await?;
        if let Some(d) = demo
            && !rows.iter().any(|r| r.id == d)
        {
            return Err(ServiceError::not_found(format!(
                "demonstration {d} of mission {id}"
            )));
        }
        let engine = self.engine_for(&mut guard).await?;
        let remaining =
            rows.iter()
                .filter(|r| demo.is_some_and(|d| d != r.id))
                .map(|r| {
                    Demonstration::from_spec(&r.spec, engine.team().traits(), engine.n_tasks())
                        .map_err(|e| {
                            ServiceError::Store(crate::store::StoreError::Corrupt {
                                what: format!("demonstration {} of mission {id}", r.id),
                                source: Box::new(e),
                            })
                        })
                })
                .collect::<Result<Vec<_>, _>>()?;
        let changed = self
            .change(engine, move |engine| {
                engine.replace_demonstrations(remaining)
            })
            .await?;
        let (deleted, revision) = guard
            .store
            .delete_demonstrations(demo, &changed.write())
            .await?;
        self.publish(id, changed.engine, Reads::Changed, revision);
        Ok(deleted)
    }
}

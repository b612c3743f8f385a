//! Conversion of missions written by the previous storage format, which kept each mission's
//! whole engine as JSON after every write (the migration `engine_head` moved those states to
//! `legacy_states`).
//!
//! At start-up each such state is read as an engine, its head and arms are written, and the
//! engine rebuilt from the record is checked against it (same head, same arms, same
//! observations in the same order, same predictions) before the state is deleted, in one
//! transaction per mission. A mission that fails the check keeps its state, answers 500
//! ([`StoreError::Unconverted`]) and is named in the log; the others are served.

use super::missions::{engine_in, write_arms};
use super::{Conn, Pools, Store, StoreError};
use crate::domain::Allocation;
use crate::mission::Mission;
use crate::strategy::ArmChanges;

impl Store {
    /// Converts every mission of the previous format (SQLite only: no PostgreSQL database was
    /// ever written in it).
    pub(super) async fn convert_legacy(&self) -> Result<(), StoreError> {
        let Pools::Sqlite { pool, .. } = &self.pools else {
            return Ok(());
        };
        let pending: Vec<(i64,)> =
            sqlx::query_as("SELECT mission_id FROM legacy_states ORDER BY mission_id")
                .fetch_all(pool)
                .await?;
        for (id,) in pending {
            match self.convert(id).await {
                Ok(exact) => tracing::info!(
                    mission = id,
                    exact,
                    "converted a mission of the previous storage format"
                ),
                Err(e) => tracing::error!(
                    mission = id,
                    error = %e,
                    "cannot convert a mission of the previous storage format; it answers 500 until it can"
                ),
            }
        }
        Ok(())
    }

    /// Converts one mission; the flag says whether its engine was settled exactly (see
    /// [`Mission::from_legacy_state`]).
    async fn convert(&self, id: i64) -> Result<bool, Box<dyn std::error::Error + Send + Sync>> {
        let Pools::Sqlite { pool, writer } = &self.pools else {
            return Err("only SQLite databases hold missions of the previous format".into());
        };
        let (state,): (String,) =
            sqlx::query_as("SELECT state FROM legacy_states WHERE mission_id = $1")
                .bind(id)
                .fetch_one(pool)
                .await?;
        let (engine, exact) =
            tokio::task::spawn_blocking(move || Mission::from_legacy_state(&state)).await??;
        let head = engine.head();
        let arms = ArmChanges {
            clear: true,
            upsert: engine.arms(),
        };
        let mut tx = writer.begin().await?;
        sqlx::query("UPDATE missions SET head = $2 WHERE id = $1")
            .bind(id)
            .bind(serde_json::to_string(&head)?)
            .execute(&mut *tx)
            .await?;
        write_arms(Conn::Sqlite(&mut tx), id, &arms).await?;
        sqlx::query("DELETE FROM legacy_states WHERE mission_id = $1")
            .bind(id)
            .execute(&mut *tx)
            .await?;
        // Checked on the transaction's own view before it commits.
        let stored = engine_in(Conn::Sqlite(&mut tx), id)
            .await?
            .ok_or("the mission is gone")?;
        let restored =
            tokio::task::spawn_blocking(move || Mission::restore(stored.record)).await??;
        check(&restored, &engine)?;
        tx.commit().await?;
        Ok(exact)
    }
}

/// The engine rebuilt from the converted record is the one the state held.
fn check(restored: &Mission, engine: &Mission) -> Result<(), String> {
    if restored.history() != engine.history() {
        return Err("its completed trials are not the engine's observations".into());
    }
    if restored.demonstrations() != engine.demonstrations() {
        return Err("its demonstrations are not the engine's".into());
    }
    if restored.head() != engine.head() || restored.arms() != engine.arms() {
        return Err("the engine rebuilt from its head differs from its state".into());
    }
    let probe =
        Allocation::from_rows_unchecked(vec![vec![0; engine.team().n_species()]; engine.n_tasks()]);
    let (a, b) = (
        restored
            .predict_allocation(&probe)
            .map_err(|e| e.to_string())?,
        engine
            .predict_allocation(&probe)
            .map_err(|e| e.to_string())?,
    );
    let bits = |v: &[(f64, f64)]| -> Vec<(u64, u64)> {
        v.iter().map(|(x, y)| (x.to_bits(), y.to_bits())).collect()
    };
    if bits(&a) != bits(&b) {
        return Err("the maps rebuilt from its record predict otherwise".into());
    }
    Ok(())
}

//! Engine cells: per mission, the writer lock and the engine as last committed (with the
//! mission revision it is at), with the cache of reads computed from it; and the count of
//! writes in flight, which reads yield to.
//!
//! The writer lock serialises this process's writes to a mission, so that they queue here
//! rather than for the database; on a database several daemons share, the database's lock on
//! the mission ([`crate::store::MissionWrite`]) serialises them across daemons, and an engine
//! held here is used only at the revision the database says the mission is at (another daemon
//! may have moved it on; it is then rebuilt from the record).
//!
//! A cell exists only for a mission the database holds: a write finds the mission before it
//! makes one ([`Missions::write`](super::Missions)), and drops it again if the mission was
//! deleted meanwhile; a deleted mission's cell goes with it.

use std::collections::HashMap;
use std::sync::{Arc, Mutex, RwLock};

use super::reads::ReadCache;
use crate::mission::Mission;

/// Longest a read-side job waits for the writes in flight to finish before it starts.
pub(super) const READ_YIELD: std::time::Duration = std::time::Duration::from_millis(50);

/// The engine as last committed, the mission revision it is at, with the cache of reads
/// computed from it.
#[derive(Clone)]
pub(super) struct Snapshot {
    pub(super) engine: Arc<Mission>,
    pub(super) reads: Arc<ReadCache>,
    pub(super) revision: i64,
}

pub(super) struct Cell {
    pub(super) writer: Arc<tokio::sync::Mutex<()>>,
    snapshot: RwLock<Option<Snapshot>>,
}

/// Whether a published engine may keep the read cache of the snapshot it replaces.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Reads {
    /// The maps and the team are those of the replaced snapshot.
    Unchanged,
    /// Anything else.
    Changed,
}

#[derive(Default)]
pub(super) struct Cells {
    cells: Mutex<HashMap<i64, Arc<Cell>>>,
    /// Writes in flight (waiting for their mission's writer lock or holding it).
    writing: tokio::sync::watch::Sender<usize>,
}

/// A write in flight, counted while it lives.
pub(super) struct Writing<'a>(&'a tokio::sync::watch::Sender<usize>);

impl Drop for Writing<'_> {
    fn drop(&mut self) {
        self.0.send_modify(|n| *n -= 1);
    }
}

impl Cells {
    pub(super) fn writing(&self) -> Writing<'_> {
        self.writing.send_modify(|n| *n += 1);
        Writing(&self.writing)
    }

    /// Waits until no write is in flight, at most [`READ_YIELD`].
    pub(super) async fn yield_to_writers(&self) {
        let mut writing = self.writing.subscribe();
        let _ = tokio::time::timeout(READ_YIELD, writing.wait_for(|&n| n == 0)).await;
    }

    /// The cell of a mission, if it has one.
    pub(super) fn get(&self, id: i64) -> Option<Arc<Cell>> {
        self.cells.lock().expect("cells lock").get(&id).cloned()
    }

    /// The cell of a mission known to exist, made if it has none.
    pub(super) fn get_or_make(&self, id: i64) -> Arc<Cell> {
        self.cells
            .lock()
            .expect("cells lock")
            .entry(id)
            .or_insert_with(|| {
                Arc::new(Cell {
                    writer: Arc::default(),
                    snapshot: RwLock::new(None),
                })
            })
            .clone()
    }

    /// The engine as last committed, if this process holds it.
    pub(super) fn snapshot(&self, id: i64) -> Option<Snapshot> {
        self.get(id)?
            .snapshot
            .read()
            .expect("snapshot lock")
            .clone()
    }

    /// Keeps `engine` (loaded from the database at `revision`) unless the cell holds one at a
    /// later revision (a write published it meanwhile); returns the snapshot kept.
    pub(super) fn keep_loaded(&self, id: i64, engine: Arc<Mission>, revision: i64) -> Snapshot {
        let cell = self.get_or_make(id);
        let mut guard = cell.snapshot.write().expect("snapshot lock");
        match guard.as_ref() {
            Some(held) if held.revision >= revision => held.clone(),
            _ => {
                let snapshot = Snapshot {
                    engine,
                    reads: Arc::default(),
                    revision,
                };
                *guard = Some(snapshot.clone());
                snapshot
            }
        }
    }

    /// Publishes the engine a write committed at `revision`.
    pub(super) fn publish(&self, id: i64, engine: Mission, reads: Reads, revision: i64) {
        let cell = self.get_or_make(id);
        let mut guard = cell.snapshot.write().expect("snapshot lock");
        let reads = match (reads, guard.as_ref()) {
            (Reads::Unchanged, Some(old)) => old.reads.clone(),
            _ => Arc::default(),
        };
        *guard = Some(Snapshot {
            engine: Arc::new(engine),
            reads,
            revision,
        });
    }

    /// A write that left the engine as it was moved the mission from revision `from` to `to`:
    /// the engine held at `from` is the one at `to`.
    pub(super) fn advance(&self, id: i64, from: i64, to: i64) {
        if let Some(cell) = self.get(id) {
            let mut guard = cell.snapshot.write().expect("snapshot lock");
            if let Some(held) = guard.as_mut().filter(|s| s.revision == from) {
                held.revision = to;
            }
        }
    }

    /// Drops the cell of a mission that is gone, unless another request still holds it.
    pub(super) fn forget(&self, id: i64, cell: &Arc<Cell>) {
        let mut cells = self.cells.lock().expect("cells lock");
        if cells.get(&id).is_some_and(|c| Arc::ptr_eq(c, cell)) && Arc::strong_count(cell) <= 2 {
            cells.remove(&id);
        }
    }

    /// Drops the cell of a deleted mission.
    pub(super) fn remove(&self, id: i64) {
        self.cells.lock().expect("cells lock").remove(&id);
    }

    /// The engines held now, by mission.
    pub(super) fn loaded(&self) -> Vec<(i64, Arc<Mission>)> {
        let cells: Vec<(i64, Arc<Cell>)> = self
            .cells
            .lock()
            .expect("cells lock")
            .iter()
            .map(|(id, c)| (*id, c.clone()))
            .collect();
        cells
            .into_iter()
            .filter_map(|(id, c)| {
                let snapshot = c.snapshot.read().expect("snapshot lock");
                snapshot.as_ref().map(|s| (id, s.engine.clone()))
            })
            .collect()
    }

    /// Cells held now (one per mission with a cached engine or a write in flight).
    #[cfg(test)]
    pub(super) fn len(&self) -> usize {
        self.cells.lock().expect("cells lock").len()
    }
}

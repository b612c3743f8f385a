//! SQLite's own page writes to a WAL-mode database, read from outside the process: the frames
//! appended to the write-ahead log (its wal-index header in `<db>-shm`: `mxFrame`, the salts
//! that change when the log restarts) and the pages a checkpoint copied into the database
//! (`nBackfill` of the checkpoint info; the distinct pages of the frames it backfilled, read
//! from the frames' headers in `<db>-wal`). The layouts are SQLite's documented WAL format
//! (<https://www.sqlite.org/walformat.html>); the wal-index is in native byte order, the log's
//! frame headers big-endian.

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use anyhow::{Context, ensure};

/// Bytes of the WAL file header and of each frame header.
const WAL_HEADER: u64 = 32;
const FRAME_HEADER: u64 = 24;

/// The wal-index header fields read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct WalState {
    salt: [u32; 2],
    mx_frame: u32,
    n_backfill: u32,
    page_size: u32,
}

pub(crate) struct Wal {
    shm: PathBuf,
    wal: PathBuf,
}

impl Wal {
    pub(crate) fn of(db: &Path) -> Wal {
        let with = |suffix: &str| {
            let mut name = db.as_os_str().to_owned();
            name.push(suffix);
            PathBuf::from(name)
        };
        Wal {
            shm: with("-shm"),
            wal: with("-wal"),
        }
    }

    pub(crate) fn state(&self) -> anyhow::Result<WalState> {
        let bytes = std::fs::read(&self.shm)
            .with_context(|| format!("cannot read {}", self.shm.display()))?;
        ensure!(bytes.len() >= 136, "{} is too short", self.shm.display());
        let u32_at = |o: usize| u32::from_ne_bytes(bytes[o..o + 4].try_into().expect("4 bytes"));
        let size = u32::from(u16::from_ne_bytes([bytes[14], bytes[15]]));
        Ok(WalState {
            salt: [u32_at(32), u32_at(36)],
            mx_frame: u32_at(16),
            n_backfill: u32_at(96),
            page_size: if size == 1 { 65_536 } else { size },
        })
    }

    /// Bytes SQLite wrote between two readings: the frames appended to the log (header and
    /// page each) and the pages a checkpoint copied into the database file.
    pub(crate) fn written(&self, before: WalState, after: WalState) -> anyhow::Result<u64> {
        let restarted = before.salt != after.salt;
        let frames = if restarted {
            after.mx_frame
        } else {
            after.mx_frame.saturating_sub(before.mx_frame)
        };
        let from = if restarted { 0 } else { before.n_backfill };
        let pages = if after.n_backfill > from {
            self.distinct_pages(from, after.n_backfill, after.page_size)?
        } else {
            0
        };
        let page = u64::from(after.page_size);
        Ok(u64::from(frames) * (FRAME_HEADER + page) + pages * page)
    }

    /// Distinct database pages of the frames `from + 1..=to` of the log.
    fn distinct_pages(&self, from: u32, to: u32, page_size: u32) -> anyhow::Result<u64> {
        let bytes = std::fs::read(&self.wal)
            .with_context(|| format!("cannot read {}", self.wal.display()))?;
        let stride = FRAME_HEADER + u64::from(page_size);
        let mut pages = HashSet::new();
        for frame in from..to {
            let at = usize::try_from(WAL_HEADER + u64::from(frame) * stride)?;
            let header = bytes
                .get(at..at + 4)
                .with_context(|| format!("{} has no frame {}", self.wal.display(), frame + 1))?;
            pages.insert(u32::from_be_bytes(header.try_into().expect("4 bytes")));
        }
        Ok(pages.len() as u64)
    }
}

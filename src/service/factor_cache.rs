//! The factor cache: the GP factors of loaded engines kept across a graceful restart.
//!
//! Rebuilding an engine refactorises every map's training matrix, O(n^3) in the observations:
//! at 1,500 trials on three tasks that is most of the first request's time after a restart.
//! The factors are derived state, so the database never holds them; instead, at a graceful
//! shutdown, the daemon writes those of its loaded engines to files in a directory of its own
//! (one per mission, largest engines first, within a time and a byte budget), and the first load
//! of a mission after the restart takes its file instead of factorising, then deletes it.
//!
//! A file is only ever a hint. It is keyed by the digest of the engine head it was written with
//! and the number of observations and demonstrations, guarded by a CRC of its bytes, and every
//! factor in it is checked against its model before it is taken
//! ([`Mission::restore_with_factors`]): a stale, damaged or foreign file costs the
//! factorisation it was meant to save, never a different engine. A daemon killed with `kill -9`
//! writes none, and the files of the previous graceful stop are stale by then (deleted when
//! read, or ignored).
//!
//! Format: `COCOAFC1`, the header's length (u64 LE), the header (JSON: mission, head digest,
//! observations, demonstrations, each factor's length in values), the factors' values (f64 LE,
//! in the order of [`Mission::factors`]), and the CRC-64/XZ of everything before it (u64 LE).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::mission::{EngineHead, EngineRecord, Mission};

const MAGIC: &[u8; 8] = b"COCOAFC1";

/// Engines whose factors hold fewer values than this are not written (refactorising them takes
/// a few milliseconds).
pub(super) const MIN_VALUES: usize = 100_000;

/// At most this many bytes of factors are written at one shutdown.
pub(super) const MAX_BYTES: u64 = 1 << 30;

const CRC: crc::Crc<u64, crc::Table<16>> = crc::Crc::<u64, crc::Table<16>>::new(&crc::CRC_64_XZ);

#[derive(Debug, Serialize, Deserialize, PartialEq)]
struct Header {
    mission: i64,
    /// SHA-256 of the engine head's JSON, hex.
    head: String,
    observations: usize,
    demonstrations: usize,
    /// Values of each factor.
    factors: Vec<usize>,
}

/// The values of an engine's factors.
fn values(engine: &Mission) -> usize {
    engine.factors().iter().map(|f| f.len()).sum()
}

fn head_digest(head: &EngineHead) -> String {
    let json = serde_json::to_vec(head).expect("plain data serialises");
    hex::encode(Sha256::digest(&json))
}

/// The directory of factor files, beside the database by default.
#[derive(Debug, Clone)]
pub struct FactorCache {
    dir: PathBuf,
    /// Engines with fewer factor values are not written ([`MIN_VALUES`]).
    min_values: usize,
}

impl FactorCache {
    pub fn new(dir: impl Into<PathBuf>) -> Self {
        FactorCache {
            dir: dir.into(),
            min_values: MIN_VALUES,
        }
    }

    /// Writes engines of any size (tests use small ones).
    #[cfg(test)]
    pub(super) fn of_any_size(mut self) -> Self {
        self.min_values = 0;
        self
    }

    fn path(&self, id: i64) -> PathBuf {
        self.dir.join(format!("mission-{id}.factors"))
    }

    /// Writes the factors of `engine` (mission `id`) to its file, replacing any: to a temporary
    /// file first, renamed into place once whole. Returns the bytes written, 0 when the engine
    /// is too small to be worth it.
    pub(super) fn write(&self, id: i64, engine: &Mission) -> std::io::Result<u64> {
        let factors = engine.factors();
        let values = values(engine);
        if values < self.min_values.max(1) {
            return Ok(0);
        }
        let header = Header {
            mission: id,
            head: head_digest(&engine.head()),
            observations: engine.history().len(),
            demonstrations: engine.demonstrations().len(),
            factors: factors.iter().map(|f| f.len()).collect(),
        };
        let header = serde_json::to_vec(&header).expect("plain data serialises");
        let mut bytes = Vec::with_capacity(8 + 8 + header.len() + values * 8 + 8);
        bytes.extend_from_slice(MAGIC);
        bytes.extend_from_slice(&(header.len() as u64).to_le_bytes());
        bytes.extend_from_slice(&header);
        for factor in &factors {
            for v in *factor {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
        }
        let crc = CRC.checksum(&bytes);
        bytes.extend_from_slice(&crc.to_le_bytes());
        std::fs::create_dir_all(&self.dir)?;
        let path = self.path(id);
        let partial = path.with_extension("partial");
        let mut file = std::fs::File::create(&partial)?;
        file.write_all(&bytes)?;
        drop(file);
        std::fs::rename(&partial, &path)?;
        Ok(bytes.len() as u64)
    }

    /// The factors stored for mission `id` if its file matches `record` (head digest, sizes,
    /// CRC), deleting the file either way. `None` when there is none or it does not match.
    pub(super) fn take(&self, id: i64, record: &EngineRecord) -> Option<Vec<Vec<f64>>> {
        let path = self.path(id);
        let bytes = std::fs::read(&path).ok()?;
        if let Err(error) = std::fs::remove_file(&path) {
            tracing::warn!(mission = id, %error, "cannot delete a read factor file");
        }
        let factors = decode(&bytes, id, record);
        if factors.is_none() {
            tracing::info!(
                mission = id,
                "factor file ignored (stale or damaged): refactorising"
            );
        }
        factors
    }

    /// Deletes the file of mission `id`, if any (the mission is gone).
    pub(super) fn forget(&self, id: i64) {
        let _ = std::fs::remove_file(self.path(id));
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }
}

fn decode(bytes: &[u8], id: i64, record: &EngineRecord) -> Option<Vec<Vec<f64>>> {
    let (body, crc) = bytes.split_last_chunk::<8>()?;
    if CRC.checksum(body) != u64::from_le_bytes(*crc) {
        return None;
    }
    let rest = body.strip_prefix(MAGIC)?;
    let (len, rest) = rest.split_first_chunk::<8>()?;
    let len = usize::try_from(u64::from_le_bytes(*len)).ok()?;
    if len > rest.len() {
        return None;
    }
    let (header, mut data) = rest.split_at(len);
    let header: Header = serde_json::from_slice(header).ok()?;
    let expected = Header {
        mission: id,
        head: head_digest(&record.head),
        observations: record.history.len(),
        demonstrations: record.demonstrations.len(),
        factors: header.factors.clone(),
    };
    if header != expected || header.factors.iter().sum::<usize>().checked_mul(8)? != data.len() {
        return None;
    }
    let mut factors = Vec::with_capacity(header.factors.len());
    for &values in &header.factors {
        let (these, after) = data.split_at(values * 8);
        factors.push(
            these
                .as_chunks::<8>()
                .0
                .iter()
                .map(|b| f64::from_le_bytes(*b))
                .collect(),
        );
        data = after;
    }
    Some(factors)
}

/// What one shutdown wrote.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Saved {
    pub missions: usize,
    pub bytes: u64,
}

/// Writes the factors of `engines` (largest first) until `deadline` or [`MAX_BYTES`].
pub(super) fn save_all(
    cache: &FactorCache,
    mut engines: Vec<(i64, std::sync::Arc<Mission>)>,
    deadline: Instant,
) -> Saved {
    engines.sort_by_cached_key(|(id, m)| (std::cmp::Reverse(values(m)), *id));
    let mut saved = Saved::default();
    for (id, engine) in engines {
        let bytes = values(&engine) as u64 * 8;
        if Instant::now() >= deadline || saved.bytes + bytes > MAX_BYTES {
            break;
        }
        match cache.write(id, &engine) {
            Ok(0) => break,
            Ok(written) => {
                saved.missions += 1;
                saved.bytes += written;
            }
            Err(error) => {
                tracing::warn!(mission = id, %error, dir = %cache.dir.display(), "cannot write a factor file");
                break;
            }
        }
    }
    saved
}

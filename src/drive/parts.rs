//! Where a run's outputs go, and how a killed run resumes without duplicates.
//!
//! A recording's sets are cut into chunks of `chunk_sets` consecutive sets; chunk `c` of
//! recording `r` belongs to shard `(fnv(r) + c) mod N`, so shards split every recording the
//! same way in every run. While a shard runs, each of its chunks is written whole under
//! `_work/part-K-of-N/<recording>/` (annotations first, then the table; each put is whole or
//! absent, see [`crate::drive::store`]): a chunk whose table file exists is done, and a resumed run skips it.
//! When every chunk is done the shard merges them into `detections/part-K-of-N.parquet`,
//! `annotations/<recording>.part-K-of-N.mcap` and `summary/part-K-of-N.json`, then removes
//! its `_work/` folder; a shard whose summary exists has nothing left to do.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use crate::drive::DriveError;
use crate::drive::store::Store;
use crate::drive::table;

/// This run's share of the work: shard `index` of `count`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    pub index: u32,
    pub count: u32,
}

impl Shard {
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// `K/N` with `0 ≤ K < N`.
    pub fn parse(s: &str) -> Result<Shard, String> {
        let (k, n) = s
            .split_once('/')
            .ok_or_else(|| format!("shard {s:?}: expected K/N, e.g. 0/4"))?;
        let index: u32 = k
            .trim()
            .parse()
            .map_err(|_| format!("shard {s:?}: K is not a number"))?;
        let count: u32 = n
            .trim()
            .parse()
            .map_err(|_| format!("shard {s:?}: N is not a number"))?;
        if count == 0 || index >= count {
            return Err(format!("shard {s:?}: need 0 ≤ K < N"));
        }
        Ok(Shard { index, count })
    }

    /// Whether chunk `chunk` of `recording` is this shard's.
    pub fn owns(self, recording: &str, chunk: u64) -> bool {
        let h = fnv1a(recording.as_bytes());
        (h.wrapping_add(chunk) % u64::from(self.count)) == u64::from(self.index)
    }

    /// `part-00002-of-00004`.
    pub fn name(self) -> String {
        format!("part-{:05}-of-{:05}", self.index, self.count)
    }
}

/// FNV-1a: a fixed hash (std's is seeded per process, and shards must agree).
fn fnv1a(b: &[u8]) -> u64 {
    b.iter().fold(0xcbf2_9ce4_8422_2325, |h, &x| {
        (h ^ u64::from(x)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

/// A frame that was skipped: it did not decode, or its message held no image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SkippedFrame {
    pub camera: String,
    pub frame_set: u64,
    pub timestamp_ns: i64,
    pub reason: String,
}

/// What one chunk held (in its table file's footer, key [`CHUNK_KEY`]).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ChunkStats {
    pub recording: String,
    pub chunk: u64,
    pub sets: u64,
    pub frames: u64,
    pub detections: u64,
    /// Frames that found no set while this chunk's sets were read, by camera.
    pub unmatched: Vec<u64>,
    pub skipped: Vec<SkippedFrame>,
}

pub const CHUNK_KEY: &str = "fisheyedet.chunk";

/// The output location's layout for one shard (keys relative to the output location).
pub struct Layout {
    pub store: Arc<Store>,
    pub shard: Shard,
}

impl Layout {
    pub fn work(&self) -> String {
        format!("_work/{}", self.shard.name())
    }

    fn chunk_base(&self, recording: &str, chunk: u64) -> String {
        format!("{}/{recording}/chunk-{chunk:08}", self.work())
    }

    pub fn chunk_table(&self, recording: &str, chunk: u64) -> String {
        format!("{}.parquet", self.chunk_base(recording, chunk))
    }

    pub fn chunk_annotations(&self, recording: &str, chunk: u64) -> String {
        format!("{}.mcap", self.chunk_base(recording, chunk))
    }

    pub fn table(&self) -> String {
        format!("detections/{}.parquet", self.shard.name())
    }

    pub fn annotations(&self, recording: &str) -> String {
        format!("annotations/{recording}.{}.mcap", self.shard.name())
    }

    pub fn summary(&self) -> String {
        format!("summary/{}.json", self.shard.name())
    }

    /// The chunks of `recording` already done, in order.
    pub fn done_chunks(&self, recording: &str) -> Result<Vec<u64>, DriveError> {
        let dir = format!("{}/{recording}/", self.work());
        let mut done: Vec<u64> = self
            .store
            .list(&dir)?
            .into_iter()
            .filter_map(|(k, _)| {
                k.strip_prefix(&dir)?
                    .strip_prefix("chunk-")?
                    .strip_suffix(".parquet")?
                    .parse()
                    .ok()
            })
            .collect();
        done.sort_unstable();
        Ok(done)
    }

    /// Reads a done chunk's table back.
    pub fn read_chunk(
        &self,
        recording: &str,
        chunk: u64,
    ) -> Result<(Vec<arrow_array::RecordBatch>, ChunkStats), DriveError> {
        let key = self.chunk_table(recording, chunk);
        let bytes = self
            .store
            .get(&key)?
            .ok_or_else(|| DriveError::Output(format!("{key}: gone while the run went on")))?;
        let (batches, kv) =
            table::read(bytes).map_err(|e| DriveError::Output(format!("{key}: {e}")))?;
        Ok((batches, chunk_stats(&kv)?))
    }
}

/// A chunk's stats from its table file.
pub fn chunk_stats(kv: &[(String, String)]) -> Result<ChunkStats, DriveError> {
    let v = kv
        .iter()
        .find(|(k, _)| k == CHUNK_KEY)
        .map(|(_, v)| v.as_str())
        .ok_or_else(|| DriveError::Output("a chunk file without its stats".into()))?;
    serde_json::from_str(v).map_err(|e| DriveError::Output(format!("a chunk's stats: {e}")))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn shards_split_every_chunk_exactly_once() {
        assert!(Shard::parse("4/4").is_err());
        assert!(Shard::parse("1").is_err());
        let shards: Vec<Shard> = (0..3)
            .map(|k| Shard::parse(&format!("{k}/3")).unwrap())
            .collect();
        let mut per = [0; 3];
        for c in 0..300 {
            let owners: Vec<_> = shards.iter().filter(|s| s.owns("drive-7", c)).collect();
            assert_eq!(owners.len(), 1);
            per[owners[0].index as usize] += 1;
        }
        assert_eq!(per, [100, 100, 100]);
        assert!(Shard::ALL.owns("x", 12));
    }
}

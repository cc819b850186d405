//! What a run does ([`ProcessOptions`]) and what its last stage receives: batches' heads and
//! the end of each chunk (shared by `run.rs`, which sends them, and `writer.rs`).

use std::path::PathBuf;
use std::sync::Arc;

use crate::drive::parts::{Shard, SkippedFrame};
use crate::drive::source::SetOptions;
use crate::engine::model::{HeadOutput, SessionOptions};
use crate::engine::options::DetectOptions;
use crate::engine::pipeline::PreparedFrame;
use crate::engine::preprocess::ImageLimits;
use crate::engine::rig::Rig;

/// What a run does.
#[derive(Clone)]
pub struct ProcessOptions {
    pub model: PathBuf,
    pub session: SessionOptions,
    /// Files, folders or object-storage URLs ([`source::recordings`]).
    pub inputs: Vec<String>,
    /// A local folder or an object-storage URL ([`crate::drive::store`]).
    pub out: String,
    pub sets: SetOptions,
    /// Frames per ONNX Runtime batch (frame sets are batched together).
    pub batch: usize,
    /// Sets per chunk: the unit of resuming and of sharding.
    pub chunk_sets: u64,
    pub shard: Shard,
    pub detect: DetectOptions,
    pub limits: ImageLimits,
    pub dct_scaling: bool,
    /// With a rig: each detection's ground contact and the merged objects (and the map topic).
    pub rig: Option<Arc<Rig>>,
    /// With a rig: follow the merged objects over each chunk's sets ([`crate::engine::track`]),
    /// a tracker per chunk, so that every run, resumed or sharded, gives the same tracks.
    pub track: bool,
    /// Write the annotations MCAP.
    pub annotations: bool,
    pub progress: bool,
}

/// What the main stage needs of a chunk once all its batches are back.
pub(super) struct ChunkInfo {
    pub(super) rec: usize,
    pub(super) chunk: u64,
    pub(super) sets: Vec<SetInfo>,
    pub(super) unmatched: Vec<u64>,
    pub(super) skipped: Vec<SkippedFrame>,
}

/// Per set: index, time, and per frame (camera, time).
pub(super) type SetInfo = (u64, i64, Vec<(usize, i64)>);

pub(super) enum Done {
    Batch {
        keys: Vec<(usize, usize)>,
        frames: Vec<PreparedFrame>,
        heads: Vec<HeadOutput>,
    },
    ChunkEnd(ChunkInfo),
}

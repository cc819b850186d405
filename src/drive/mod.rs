//! Recorded drives: frame sets out of MCAP recordings and image folders, through the engine's
//! one pipeline, into a Parquet detections table and an MCAP of annotations for Foxglove.
//!
//! - [`source`]: the recordings of a run (`.mcap` files, image folders) and their frame sets;
//!   [`mcap_in`] reads image messages, [`matcher`] groups frames into sets by timestamp;
//! - [`run`]: the run itself (reader → preprocessing → ONNX Runtime → postprocessing and
//!   writing, each on its own thread, overlapping), sharding and resuming;
//! - [`parts`]: the output layout: one finished part per chunk of sets while a run goes on
//!   (what a resumed run skips), merged into one part per shard when it ends;
//! - [`table`]: the detections table (Parquet, versioned schema); [`annotate`]: the MCAP;
//! - [`store`]: local folders and object storage (S3, GCS, Azure) for inputs and outputs.

pub mod annotate;
mod job;
pub mod matcher;
pub mod mcap_in;
pub mod parts;
pub mod run;
pub mod source;
pub mod store;
pub mod table;
mod writer;

use std::path::{Path, PathBuf};

/// Why a run of recordings could not go on. (A frame that does not decode is not an error:
/// it is counted, logged and skipped.)
#[derive(Debug, thiserror::Error)]
pub enum DriveError {
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// The inputs are not what the command needs (no such file, unknown camera, …).
    #[error("{0}")]
    Input(String),
    /// An output could not be written or an earlier part read back.
    #[error("{0}")]
    Output(String),
    #[error(transparent)]
    Engine(#[from] crate::engine::error::Error),
}

impl DriveError {
    pub fn io(path: &Path, source: std::io::Error) -> DriveError {
        DriveError::Io {
            path: path.to_path_buf(),
            source,
        }
    }
}

//! fisheyedet: serves FisheyeDetNet ONNX graphs (box, oriented box, ellipse, polar polygon)
//! for surround-view fisheye cameras.
//!
//! Six floors, each importing only from the ones below it (checked by `tests/layers.rs`):
//! - [`geometry`]: shapes, clipping, exact IoU, rasterising to COCO RLE;
//! - [`engine`]: the model contract, ONNX Runtime, preprocessing, head decoding, NMS, detections
//!   and the one [`engine::pipeline`] that the CLI, the evaluation and the server all run;
//! - [`server`]: configuration, model registry, admission, batcher, workers, HTTP, gRPC, metrics;
//! - [`data`]: the fisheye camera model, COCO datasets, WoodScape import, synthetic scenes;
//! - [`eval`]: the paper's evaluations (Table I, Table II) and their reports;
//! - [`drive`]: recorded drives (MCAP, image folders) through the pipeline into Parquet and MCAP.

pub mod data;
pub mod drive;
pub mod engine;
pub mod eval;
pub mod geometry;
pub mod server;

pub use engine::error::{Error, Result};

//! fisheyedet: serves FisheyeDetNet ONNX graphs (box, oriented box, ellipse, polar polygon)
//! for surround-view fisheye cameras.
//!
//! The modules follow the data: [`preprocess`] (decode, resize, normalise) → [`model`]
//! (ONNX Runtime) → [`decode`] (raw heads to candidates) → [`nms`] (with [`iou`]) →
//! [`detection`] (original-image coordinates, [`mask`]s) → JSON. [`detector`] strings them
//! together; [`contract`] is the model contract; [`runtime`] finds ONNX Runtime.

pub mod batcher;
pub mod camera;
pub mod clip;
pub mod config;
pub mod contract;
pub mod dataset;
pub mod decode;
pub mod detection;
pub mod detector;
pub mod draw;
pub mod error;
pub mod eval;
pub mod fit;
pub mod grpc;
pub mod http;
pub mod iou;
pub mod mask;
pub mod metrics;
pub mod model;
pub mod nms;
pub mod openapi;
pub mod preprocess;
pub mod runtime;
pub mod serve;
pub mod service;
pub mod shape;
pub mod synth;
pub mod woodscape;

pub use error::{Error, Result};

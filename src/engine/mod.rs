//! The inference engine, in the order a frame goes through it: [`preprocess`] (decode, resize,
//! normalise) → [`model`] (ONNX Runtime, found by [`runtime`], checked against the
//! [`contract`]) → [`decode`] (raw heads to candidates) → [`nms`] → [`detection`] (original-image
//! coordinates, masks). [`pipeline`] strings them together; it is the one path the CLI, the
//! evaluation and the server's workers run. Knows nothing of HTTP, gRPC or datasets.

pub mod bev;
pub mod contract;
pub mod decode;
pub mod detection;
pub mod draw;
pub mod error;
pub mod model;
pub mod nms;
pub mod options;
pub mod pipeline;
pub mod preprocess;
pub mod providers;
pub mod rig;
pub mod runtime;
pub mod tiles;
pub mod track;
pub mod world;

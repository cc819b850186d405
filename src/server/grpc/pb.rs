//! The generated `fisheyedet.v1` messages and services (build.rs, from proto/).

#![allow(clippy::all, clippy::pedantic, missing_docs)]

tonic::include_proto!("fisheyedet.v1");

/// For server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/fisheyedet_descriptor.bin"));

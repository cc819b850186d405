//! The generated `fisheyedet.v1` messages and services (build.rs, from proto/).

#![allow(clippy::all, clippy::pedantic, missing_docs)]

tonic::include_proto!("fisheyedet.v1");

/// The Open Inference Protocol's `inference` package (proto/inference/grpc_predict_v2.proto).
pub mod inference {
    #![allow(clippy::all, clippy::pedantic, missing_docs)]
    tonic::include_proto!("inference");
}

/// For server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/fisheyedet_descriptor.bin"));

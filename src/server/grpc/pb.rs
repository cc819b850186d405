//! The generated `fisheyedet.v1` messages and services (build.rs, from proto/).

#![allow(clippy::all, clippy::pedantic, missing_docs)]

tonic::include_proto!("fisheyedet.v1");

use crate::server::grpc::codec::WireLimits;
use crate::server::service::MAX_CAMERAS;

impl WireLimits for ListModelsRequest {}
impl WireLimits for ListModelsResponse {}
impl WireLimits for DetectRequest {}
impl WireLimits for DetectResponse {}
impl WireLimits for DetectFramesResponse {}
// The limit's message below spells the number out.
const _: () = assert!(MAX_CAMERAS == 8);

impl WireLimits for DetectFramesRequest {
    /// `repeated Frame frames = 2`: counted before decoding.
    const REPEATED: &'static [(u32, usize, &'static str)] =
        &[(2, MAX_CAMERAS, "frames (a frame set has 1 to 8 cameras)")];
}

/// For server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/fisheyedet_descriptor.bin"));

//! The gRPC codec: prost, with a look at the encoded message before it is decoded.
//!
//! tonic decodes a whole message before a handler sees it, so a `repeated Frame` of 15 M empty
//! frames (30 MB on the wire) became 15 M structs (GBs) before it could be counted. This codec
//! counts the repeated fields that a message type bounds ([`WireLimits`]) by walking the
//! encoded bytes, which allocates nothing, and refuses the message with `INVALID_ARGUMENT`
//! before prost builds it. `bytes` fields are decoded as slices of the received buffer
//! (`build.rs` maps them to `Bytes`), so images are not copied either.
//!
//! Written by hand because it is the project's own rule on top of `tonic_prost::ProstCodec`
//! (which it otherwise mirrors); the wire format walk is protobuf's four wire types.

use std::marker::PhantomData;

use bytes::Buf;
use prost::Message;
use prost::encoding::{WireType, decode_key, decode_varint};
use tonic::Status;
use tonic::codec::{BufferSettings, Codec, DecodeBuf, Decoder, EncodeBuf, Encoder};

use crate::server::error::{ApiError, ErrorKind};
use crate::server::grpc::convert::status;
use crate::server::grpc::pb;
use crate::server::service::MAX_CAMERAS;

/// What a message type bounds before it is decoded: (field number, most occurrences, what it
/// is called in the error) for each repeated field a client could inflate.
pub trait WireLimits {
    const REPEATED: &'static [(u32, usize, &'static str)] = &[];
}

impl WireLimits for pb::ListModelsRequest {}
impl WireLimits for pb::ListModelsResponse {}
impl WireLimits for pb::DetectRequest {}
impl WireLimits for pb::DetectResponse {}
impl WireLimits for pb::DetectFramesResponse {}
// The limit's message below spells the number out.
const _: () = assert!(MAX_CAMERAS == 8);

impl WireLimits for pb::DetectFramesRequest {
    /// `repeated Frame frames = 2`: counted before decoding.
    const REPEATED: &'static [(u32, usize, &'static str)] =
        &[(2, MAX_CAMERAS, "frames (a frame set has 1 to 8 cameras)")];
}

/// `tonic_prost::ProstCodec` plus [`WireLimits`] (named in build.rs as the codec of every
/// generated service and client).
#[derive(Debug, Clone)]
pub struct BoundedCodec<T, U>(PhantomData<(T, U)>);

impl<T, U> Default for BoundedCodec<T, U> {
    fn default() -> Self {
        BoundedCodec(PhantomData)
    }
}

impl<T, U> Codec for BoundedCodec<T, U>
where
    T: Message + Send + 'static,
    U: Message + Default + WireLimits + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = ProstEncoder<T>;
    type Decoder = BoundedDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        ProstEncoder(PhantomData)
    }

    fn decoder(&mut self) -> Self::Decoder {
        BoundedDecoder(PhantomData)
    }
}

#[derive(Debug)]
pub struct ProstEncoder<T>(PhantomData<T>);

impl<T: Message> Encoder for ProstEncoder<T> {
    type Item = T;
    type Error = Status;

    fn encode(&mut self, item: T, buf: &mut EncodeBuf<'_>) -> Result<(), Status> {
        // EncodeBuf grows as needed, so encoding cannot run out of room.
        item.encode(buf)
            .map_err(|e| Status::internal(format!("encoding the response: {e}")))
    }

    fn buffer_settings(&self) -> BufferSettings {
        BufferSettings::default()
    }
}

#[derive(Debug)]
pub struct BoundedDecoder<U>(PhantomData<U>);

impl<U: Message + Default + WireLimits> Decoder for BoundedDecoder<U> {
    type Item = U;
    type Error = Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<U>, Status> {
        // The whole message is in memory already; taking it as `Bytes` does not copy it.
        let raw = buf.copy_to_bytes(buf.remaining());
        check_repeated(&raw, U::REPEATED).map_err(status)?;
        U::decode(raw).map(Some).map_err(|e| {
            status(ApiError::new(
                ErrorKind::InvalidRequest,
                format!("the message is not valid protobuf: {e}"),
            ))
        })
    }

    fn buffer_settings(&self) -> BufferSettings {
        BufferSettings::default()
    }
}

/// Walks the top-level fields of an encoded message and refuses it once a bounded repeated
/// field occurs more often than allowed. Malformed bytes are left for prost to report.
pub fn check_repeated(
    mut raw: &[u8],
    limits: &[(u32, usize, &'static str)],
) -> Result<(), ApiError> {
    if limits.is_empty() {
        return Ok(());
    }
    let mut counts = vec![0usize; limits.len()];
    while raw.has_remaining() {
        let Ok((field, wire)) = decode_key(&mut raw) else {
            return Ok(());
        };
        if let Some(i) = limits.iter().position(|l| l.0 == field) {
            counts[i] += 1;
            let (_, most, what) = limits[i];
            if counts[i] > most {
                return Err(ApiError::new(
                    ErrorKind::InvalidRequest,
                    format!(
                        "a message holds at most {most} {what}; this one has more (refused before decoding)"
                    ),
                ));
            }
        }
        let skip = match wire {
            WireType::Varint => match decode_varint(&mut raw) {
                Ok(_) => 0,
                Err(_) => return Ok(()),
            },
            WireType::SixtyFourBit => 8,
            WireType::ThirtyTwoBit => 4,
            WireType::LengthDelimited => match decode_varint(&mut raw) {
                Ok(n) => usize::try_from(n).unwrap_or(usize::MAX),
                Err(_) => return Ok(()),
            },
            // Groups are not proto3; prost refuses what it cannot parse.
            WireType::StartGroup | WireType::EndGroup => return Ok(()),
        };
        if skip > raw.remaining() {
            return Ok(());
        }
        raw.advance(skip);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: &[(u32, usize, &str)] = &[(2, 8, "frames")];

    fn frames(n: usize) -> Vec<u8> {
        let mut m = vec![0x0a, 0x03, b'b', b'o', b'x']; // model = "box"
        for _ in 0..n {
            m.extend_from_slice(&[0x12, 0x00]); // an empty Frame
        }
        m.extend_from_slice(&[0x20, 0x07]); // sequence = 7
        m
    }

    #[test]
    fn counts_top_level_repeats_without_decoding() {
        assert!(check_repeated(&frames(8), LIMITS).is_ok());
        let e = check_repeated(&frames(9), LIMITS).unwrap_err();
        assert_eq!(e.kind, ErrorKind::InvalidRequest);
        assert!(e.message.contains("at most 8 frames"), "{}", e.message);
        // A field with another number does not count; truncated input is left to prost.
        assert!(check_repeated(&[0x1a, 0x00, 0x1a, 0x00], &[(2, 1, "frames")]).is_ok());
        assert!(check_repeated(&[0x12, 0x7f], LIMITS).is_ok());
        assert!(check_repeated(&[0xff], LIMITS).is_ok());
    }
}

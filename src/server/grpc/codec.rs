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
//! (whose encoder it uses as is); the wire format walk is protobuf's four wire types.

use std::marker::PhantomData;

use bytes::Buf;
use prost::Message;
use prost::encoding::{WireType, decode_key, decode_varint};
use tonic::Status;
use tonic::codec::{BufferSettings, Codec, DecodeBuf, Decoder};

use crate::server::error::{ApiError, ErrorKind};
use crate::server::grpc::convert::status;
use crate::server::grpc::pb;
use crate::server::service::MAX_CAMERAS;

/// A bound on one field of an encoded message: at most `most` occurrences (a repeated
/// field), at most `max_bytes` in each (a packed list, a string), and rules for the fields of
/// the message it holds (`inner`).
pub struct Rule {
    pub field: u32,
    pub most: usize,
    pub max_bytes: usize,
    pub what: &'static str,
    pub inner: &'static [Rule],
}

impl Rule {
    pub const fn repeated(field: u32, most: usize, what: &'static str) -> Rule {
        Rule {
            field,
            most,
            max_bytes: usize::MAX,
            what,
            inner: &[],
        }
    }
    pub const fn with(self, inner: &'static [Rule]) -> Rule {
        Rule { inner, ..self }
    }
    pub const fn bytes(self, max_bytes: usize) -> Rule {
        Rule { max_bytes, ..self }
    }
}

/// What a message type bounds before it is decoded: each field a client could inflate (a
/// repeated message of 2 bytes on the wire is a 50-byte struct once decoded; a packed list of
/// 1-byte varints is 8 bytes each as i64).
pub trait WireLimits {
    const RULES: &'static [Rule] = &[];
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
    const RULES: &'static [Rule] = &[Rule::repeated(
        2,
        MAX_CAMERAS,
        "frames (a frame set has 1 to 8 cameras)",
    )];
}

mod v2 {
    use super::{Rule, WireLimits};
    use crate::server::grpc::pb::inference as v2;

    impl WireLimits for v2::ServerLiveRequest {}
    impl WireLimits for v2::ServerLiveResponse {}
    impl WireLimits for v2::ServerReadyRequest {}
    impl WireLimits for v2::ServerReadyResponse {}
    impl WireLimits for v2::ModelReadyRequest {}
    impl WireLimits for v2::ModelReadyResponse {}
    impl WireLimits for v2::ServerMetadataRequest {}
    impl WireLimits for v2::ServerMetadataResponse {}
    impl WireLimits for v2::ModelMetadataRequest {}
    impl WireLimits for v2::ModelMetadataResponse {}
    impl WireLimits for v2::ModelInferResponse {}
    impl WireLimits for v2::SystemSharedMemoryStatusRequest {}
    impl WireLimits for v2::SystemSharedMemoryStatusResponse {}
    impl WireLimits for v2::SystemSharedMemoryRegisterRequest {}
    impl WireLimits for v2::SystemSharedMemoryRegisterResponse {}
    impl WireLimits for v2::SystemSharedMemoryUnregisterRequest {}
    impl WireLimits for v2::SystemSharedMemoryUnregisterResponse {}

    /// Parameter maps, tensor lists, shapes and BYTES contents: every field whose decoded
    /// form is much larger than its encoding.
    const PARAMETERS: Rule = Rule::repeated(4, 64, "parameters");
    const INPUT: &[Rule] = &[
        Rule::repeated(3, 4, "shape dimensions").bytes(40),
        PARAMETERS,
        Rule::repeated(5, 1, "contents").with(&[Rule::repeated(8, 8, "BYTES contents")]),
    ];

    impl WireLimits for v2::ModelInferRequest {
        const RULES: &'static [Rule] = &[
            PARAMETERS,
            Rule::repeated(5, 3, "inputs").with(INPUT),
            Rule::repeated(6, 16, "outputs").with(&[Rule::repeated(2, 64, "output parameters")]),
            Rule::repeated(7, 3, "raw input contents"),
        ];
    }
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
    type Encoder = tonic_prost::ProstEncoder<T>;
    type Decoder = BoundedDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        tonic_prost::ProstEncoder::default()
    }

    fn decoder(&mut self) -> Self::Decoder {
        BoundedDecoder(PhantomData)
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
        check_rules(&raw, U::RULES).map_err(status)?;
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

/// Walks the fields of an encoded message (and, where a rule says, of the messages in it)
/// and refuses it once a field breaks its rule. Malformed bytes are left for prost to report.
pub fn check_rules(mut raw: &[u8], rules: &[Rule]) -> Result<(), ApiError> {
    if rules.is_empty() {
        return Ok(());
    }
    let mut counts = vec![0usize; rules.len()];
    while raw.has_remaining() {
        let Ok((field, wire)) = decode_key(&mut raw) else {
            return Ok(());
        };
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
        if let Some(i) = rules.iter().position(|r| r.field == field) {
            let rule = &rules[i];
            counts[i] += 1;
            if counts[i] > rule.most {
                return Err(ApiError::new(
                    ErrorKind::InvalidRequest,
                    format!(
                        "a message holds at most {} {}; this one has more (refused before decoding)",
                        rule.most, rule.what
                    ),
                ));
            }
            if wire == WireType::LengthDelimited {
                if skip > rule.max_bytes {
                    return Err(ApiError::new(
                        ErrorKind::InvalidRequest,
                        format!(
                            "{} is over {} bytes (refused before decoding)",
                            rule.what, rule.max_bytes
                        ),
                    ));
                }
                check_rules(&raw[..skip], rule.inner)?;
            }
        }
        raw.advance(skip);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: &[Rule] = &[Rule::repeated(2, 8, "frames")];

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
        assert!(check_rules(&frames(8), LIMITS).is_ok());
        let e = check_rules(&frames(9), LIMITS).unwrap_err();
        assert_eq!(e.kind, ErrorKind::InvalidRequest);
        assert!(e.message.contains("at most 8 frames"), "{}", e.message);
        // A field with another number does not count; truncated input is left to prost.
        assert!(check_rules(&[0x1a, 0x00, 0x1a, 0x00], &[Rule::repeated(2, 1, "frames")]).is_ok());
        // Nested: field 1 holds messages whose field 3 is a packed list of at most 4 bytes.
        const NESTED: &[Rule] =
            &[Rule::repeated(1, 2, "inputs").with(&[Rule::repeated(3, 1, "shapes").bytes(4)])];
        assert!(check_rules(&[0x0a, 0x04, 0x1a, 0x02, 0x01, 0x02], NESTED).is_ok());
        let e = check_rules(&[0x0a, 0x07, 0x1a, 0x05, 1, 2, 3, 4, 5], NESTED).unwrap_err();
        assert!(e.message.contains("over 4 bytes"), "{}", e.message);
        let three = [0x0a, 0x00, 0x0a, 0x00, 0x0a, 0x00];
        assert!(
            check_rules(&three, NESTED)
                .unwrap_err()
                .message
                .contains("at most 2 inputs")
        );
        assert!(check_rules(&[0x12, 0x7f], LIMITS).is_ok());
        assert!(check_rules(&[0xff], LIMITS).is_ok());
    }
}

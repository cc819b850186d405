//! Fuzz targets on stable Rust (issue 12): each takes one input of bytes, runs one parser or
//! geometry routine of the crate on it and checks what must hold for any input (no panic,
//! results within their limits, round trips). A small mutator drives them from a seed corpus
//! (bit flips, interesting bytes, inserted, deleted, repeated and spliced runs) plus purely
//! random inputs. Shared by `tests/fuzz.rs` (a short run in CI) and `benches/fuzz.rs` (the long
//! run: `cargo bench --bench fuzz -- --iterations 1000000`).
//!
//! Written by hand rather than with cargo-fuzz, which needs a nightly toolchain this project
//! does not have; the mutations are the classic AFL ones.

#![allow(dead_code, clippy::unwrap_used)]

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};

use fisheyedet::engine::contract::{CAPS, InputSpec, ModelSpec};
use fisheyedet::engine::preprocess::{ImageLimits, decode_for, decode_image};
use fisheyedet::geometry::iou::{Prepared, iou};
use fisheyedet::geometry::mask::{CocoRle, Rle, decode_counts, encode_counts, rasterize};
use fisheyedet::geometry::shape::Shape;
use fisheyedet::server::grpc::codec::{WireLimits, check_rules};
use fisheyedet::server::grpc::pb;
use prost::Message;

use crate::common::Rng;

/// One fuzz target: its name, its seed inputs, and the check of one input (which panics on
/// a broken property).
pub struct Target {
    pub name: &'static str,
    pub seeds: Vec<Vec<u8>>,
    pub check: fn(&[u8]),
}

/// Limits small enough that a mutated header cannot make each input a 20 MP decode.
const LIMITS: ImageLimits = ImageLimits {
    max_pixels: 1 << 20,
    max_side: 4096,
};

fn fixture(name: &str) -> Vec<u8> {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name);
    std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn small_jpeg() -> Vec<u8> {
    let img = image::RgbImage::from_fn(40, 24, |x, y| image::Rgb([x as u8 * 6, y as u8 * 9, 77]));
    let mut out = std::io::Cursor::new(Vec::new());
    img.write_to(&mut out, image::ImageFormat::Jpeg).unwrap();
    out.into_inner()
}

fn input_spec() -> InputSpec {
    serde_json::from_value(
        serde_json::json!({"name": "images", "width": 32, "height": 16,
        "resize": "letterbox", "mean": [0, 0, 0], "std": [1, 1, 1], "pad_value": 0.5}),
    )
    .unwrap()
}

fn check_image(b: &[u8]) {
    if let Ok(img) = decode_image(b, LIMITS) {
        assert!(img.width() <= LIMITS.max_side && img.height() <= LIMITS.max_side);
        assert!(u64::from(img.width()) * u64::from(img.height()) <= LIMITS.max_pixels);
    }
    if let Ok(d) = decode_for(b, LIMITS, &input_spec(), true) {
        assert!(d.image.width() <= d.width && d.image.height() <= d.height);
        assert!(d.width <= LIMITS.max_side && d.height <= LIMITS.max_side);
    }
}

/// A raw frame: the first 7 bytes declare the layout (format, width, height, stride: u16s),
/// the rest is the buffer; the rest of the input again as a part's media type. Whatever the
/// layout claims, it is checked against the buffer before a pixel is read: no panic, and a
/// frame that passes fills the model input with finite values.
fn check_raw(b: &[u8]) {
    use fisheyedet::engine::preprocess::{PixelFormat, Preprocessor, RawLayout};
    if b.len() < 7 {
        return;
    }
    let u16_at = |i: usize| u16::from_le_bytes([b[i], b[i + 1]]) as u32;
    let layout = RawLayout {
        format: PixelFormat::ALL[b[0] as usize % PixelFormat::ALL.len()],
        width: u16_at(1) % 300,
        height: u16_at(3) % 300,
        stride: u16_at(5) % 2000,
    };
    let data = &b[7..];
    let mut pre = Preprocessor::new(&input_spec());
    let mut out = vec![0.0f32; pre.slot_len()];
    if layout.check(data.len(), LIMITS).is_ok() {
        assert_eq!(layout.byte_len(), data.len() as u64);
        pre.run_raw(&layout, data, LIMITS, true, &mut out).unwrap();
        assert!(out.iter().all(|v| v.is_finite()));
    } else {
        assert!(pre.run_raw(&layout, data, LIMITS, true, &mut out).is_err());
    }
    let text = String::from_utf8_lossy(data);
    let _ = fisheyedet::server::http::raw::layout_of_media_type(&text, "FV");
}

/// The multipart body parser of the HTTP API, on a body with a fixed boundary.
/// A recorded image message: the first byte picks the schema, the rest is the message. It
/// decodes or is refused, and a raw image's layout is checked before its bytes are read.
fn check_drive_message(b: &[u8]) {
    use fisheyedet::drive::matcher::Payload;
    const SCHEMAS: [(&str, &str); 4] = [
        ("foxglove.CompressedImage", "protobuf"),
        ("foxglove.RawImage", "protobuf"),
        ("sensor_msgs/msg/CompressedImage", "cdr"),
        ("sensor_msgs/msg/Image", "cdr"),
    ];
    let Some((&k, data)) = b.split_first() else {
        return;
    };
    let (schema, enc) = SCHEMAS[k as usize % 4];
    let r = fisheyedet::drive::mcap_in::decode_message(schema, enc, data).unwrap();
    if let Ok((_, Payload::Raw { layout, data })) = r {
        let mut pre = fisheyedet::engine::preprocess::Preprocessor::new(&input_spec());
        let mut out = vec![0.0; pre.slot_len()];
        let _ = pre.run_raw(&layout, &data, LIMITS, true, &mut out);
    }
}

/// A whole MCAP file: read to its end or to the first error, never a panic, each frame into
/// the set matcher.
fn check_drive_file(b: &[u8]) {
    use fisheyedet::drive::{matcher::Matcher, mcap_in};
    let dir = std::env::temp_dir().join(format!("fisheyedet-fuzz-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("in.mcap");
    std::fs::write(&path, b).unwrap();
    let map = mcap_in::TopicMap {
        cameras: vec!["FV".into(), "RV".into()],
        explicit: vec![],
    };
    let mut m = Matcher::new(2, 20_000_000);
    let n = std::sync::atomic::AtomicU64::new(0);
    let _ = mcap_in::read(&path, &map, &n, |f| {
        m.push(f);
        true
    });
    m.finish();
}

/// A small MCAP of two image topics (foxglove protobuf and ROS 2 CDR) and one other.
fn small_mcap() -> Vec<u8> {
    let mut w = mcap::Writer::new(std::io::Cursor::new(Vec::new())).unwrap();
    let pb = w
        .add_schema("foxglove.CompressedImage", "protobuf", b"")
        .unwrap();
    let ros = w
        .add_schema("sensor_msgs/msg/CompressedImage", "ros2msg", b"")
        .unwrap();
    let front = w
        .add_channel(pb, "/cam/front", "protobuf", &Default::default())
        .unwrap();
    let rear = w
        .add_channel(ros, "/cam/rear", "cdr", &Default::default())
        .unwrap();
    let imu = w
        .add_channel(0, "/imu", "json", &Default::default())
        .unwrap();
    // timestamp {seconds: 5}, data "abc", format "jpeg".
    let fox = [
        0x0a, 2, 0x08, 5, 0x12, 3, b'a', b'b', b'c', 0x1a, 4, b'j', b'p', b'e', b'g',
    ];
    let mut cdr = vec![0, 1, 0, 0, 5, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0];
    cdr.extend([
        5, 0, 0, 0, b'j', b'p', b'e', b'g', 0, 0, 0, 0, 2, 0, 0, 0, 7, 8,
    ]);
    for (ch, data) in [(front, &fox[..]), (rear, &cdr[..]), (imu, b"{}")] {
        let h = mcap::records::MessageHeader {
            channel_id: ch,
            sequence: 1,
            log_time: 5_000_000_000,
            publish_time: 5_000_000_000,
        };
        w.write_to_known_channel(&h, data).unwrap();
    }
    w.finish().unwrap();
    w.into_inner().into_inner()
}

fn check_multipart(b: &[u8]) {
    const LIMIT: usize = 1 << 16;
    let req = axum::http::Request::builder()
        .method("POST")
        .header("content-type", "multipart/form-data; boundary=XyZ")
        .body(axum::body::Body::from(b.to_vec()))
        .unwrap();
    let rt = tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap();
    let parsed = rt.block_on(fisheyedet::server::http::handlers::parts(req, LIMIT));
    if let Ok(parts) = parsed {
        let total: usize = parts.iter().map(|(_, _, p)| p.len()).sum();
        assert!(total <= b.len(), "parts hold more bytes than the body");
    }
}

/// The gRPC request path before the handler: the wire count, then prost, then the options.
fn check_grpc(b: &[u8]) {
    let limits = <pb::DetectFramesRequest as WireLimits>::RULES;
    let counted = check_rules(b, limits);
    if let Ok(m) = pb::DetectFramesRequest::decode(b) {
        assert_eq!(
            counted.is_err(),
            m.frames.len() > 8,
            "the wire count and prost disagree on {} frames",
            m.frames.len()
        );
        let _ = fisheyedet::server::grpc::convert::options(m.options, None);
    }
    let _ = pb::DetectRequest::decode(b);
}

/// The Open Inference Protocol's REST body (JSON header + binary tensors) and gRPC request.
fn check_v2(b: &[u8]) {
    // The first byte splits the input into a JSON header and a binary tail.
    let split = b.first().map_or(0, |v| *v as usize).min(b.len());
    let mut headers = axum::http::HeaderMap::new();
    if split > 0 {
        headers.insert("inference-header-content-length", (b.len() - split).into());
    }
    let body = bytes::Bytes::copy_from_slice(&b[split.min(1)..]);
    if let Ok((req, _)) = fisheyedet::server::http::v2::parse(&headers, body.clone()) {
        assert!(req.inputs.len() <= 3 && req.outputs.len() <= 16);
        let total: usize = req.inputs.iter().map(|t| t.data.len()).sum();
        assert!(total <= body.len(), "more elements than body bytes");
    }
    let rules = <pb::inference::ModelInferRequest as WireLimits>::RULES;
    if check_rules(b, rules).is_ok()
        && let Ok(m) = pb::inference::ModelInferRequest::decode(b)
    {
        assert!(m.inputs.len() <= 3 && m.raw_input_contents.len() <= 3);
        let _ = fisheyedet::server::grpc::v2::request(m);
    }
}

fn check_contract(b: &[u8]) {
    let text = String::from_utf8_lossy(b);
    if let Ok(spec) = ModelSpec::from_json(&text) {
        // What is accepted survives a round trip unchanged.
        let again = ModelSpec::from_json(&serde_json::to_string(&spec).unwrap()).unwrap();
        assert_eq!(again, spec);
        assert!(spec.classes.len() <= CAPS.classes);
        assert!(spec.input.width <= CAPS.input_side && spec.input.height <= CAPS.input_side);
        let _ = spec.io_bytes(8);
    }
}

/// Floats from bytes: mostly ordinary coordinates, sometimes the values that break geometry.
fn floats(b: &[u8]) -> Vec<f64> {
    b.chunks(2)
        .map(|c| {
            let v = u16::from_le_bytes([c[0], *c.get(1).unwrap_or(&0)]);
            match v % 64 {
                0 => f64::NAN,
                1 => f64::INFINITY,
                2 => -1e300,
                3 => 0.0,
                4 => 1e-300,
                _ => (v >> 6) as f64 / 8.0 - 200.0,
            }
        })
        .collect()
}

fn shape(kind: u8, f: &[f64]) -> Option<Shape> {
    let g = |i: usize| f.get(i).copied().unwrap_or(1.0);
    Some(match kind % 4 {
        0 => Shape::Box {
            x1: g(0),
            y1: g(1),
            x2: g(0) + g(2).abs(),
            y2: g(1) + g(3).abs(),
        },
        1 => Shape::Quad([[g(0), g(1)], [g(2), g(3)], [g(4), g(5)], [g(6), g(7)]]),
        2 => Shape::Ellipse {
            cx: g(0),
            cy: g(1),
            a: g(2).abs(),
            b: g(3).abs(),
            angle: g(4),
        },
        _ => {
            let pts: Vec<[f64; 2]> = f.chunks_exact(2).take(64).map(|p| [p[0], p[1]]).collect();
            if pts.len() < 3 {
                return None;
            }
            Shape::Polygon(pts)
        }
    })
}

fn check_geometry(b: &[u8]) {
    if b.len() < 4 {
        return;
    }
    let (k1, k2, split) = (b[0], b[1], 2 + (b[2] as usize % (b.len() - 2)));
    let (fa, fb) = (floats(&b[3..split.max(3)]), floats(&b[split.max(3)..]));
    let (Some(sa), Some(sb)) = (shape(k1, &fa), shape(k2, &fb)) else {
        return;
    };
    if sa.is_finite() && sb.is_finite() {
        let (pa, pb) = (Prepared::new(&sa), Prepared::new(&sb));
        let v = iou(&pa, &pb);
        assert!(
            v.is_nan() || (-1e-9..=1.0 + 1e-9).contains(&v),
            "IoU {v} of {sa:?} and {sb:?}"
        );
    }
    // The rasteriser on any outline (non-finite ones included): a full, consistent RLE.
    let (w, h) = (1 + b[0] as u32 % 64, 1 + b[1] as u32 % 48);
    let rle = rasterize(&sa.outline(), w, h);
    let total: u64 = rle.counts.iter().map(|&c| u64::from(c)).sum();
    assert_eq!(
        total,
        u64::from(w) * u64::from(h),
        "RLE of {sa:?} covers {total} pixels"
    );
    let coco = rle.to_coco();
    assert_eq!(
        decode_counts(&coco.counts).unwrap(),
        rle.counts,
        "RLE round trip"
    );
    assert_eq!(Rle::from_coco(&coco).unwrap().counts, rle.counts);
}

fn check_rle(b: &[u8]) {
    let s = String::from_utf8_lossy(b);
    if let Ok(counts) = decode_counts(&s) {
        assert_eq!(decode_counts(&encode_counts(&counts)).unwrap(), counts);
    }
    let h = b.first().map_or(1, |v| u32::from(*v));
    let _ = Rle::from_coco(&CocoRle {
        size: [h, 7],
        counts: s.into_owned(),
    });
}

pub fn targets() -> Vec<Target> {
    let frames = pb::DetectFramesRequest {
        model: "box".into(),
        frames: vec![
            pb::Frame {
                camera: "FV".into(),
                image: vec![1, 2, 3].into(),
                raw: None,
            },
            pb::Frame {
                camera: "RV".into(),
                image: vec![].into(),
                raw: None,
            },
        ],
        options: Some(pb::Options {
            score_threshold: Some(0.5),
            masks: 2,
            ..Default::default()
        }),
        sequence: 9,
        world: true,
        rig: "default".into(),
        tracking: Some(pb::Tracking {
            enabled: true,
            max_tracks: 9,
            ..Default::default()
        }),
        timestamp_ns: 1_000,
        ego: Some(pb::EgoMotion {
            motion: Some(pb::ego_motion::Motion::Twist(pb::Twist {
                speed_mps: 1.0,
                yaw_rate_rps: 0.1,
            })),
        }),
    };
    let png = fixture("white.png");
    let multipart = |parts: &[(&str, &[u8])]| {
        let mut b = Vec::new();
        for (name, data) in parts {
            b.extend_from_slice(format!("--XyZ\r\nContent-Disposition: form-data; name=\"{name}\"\r\nContent-Type: image/png\r\n\r\n").as_bytes());
            b.extend_from_slice(data);
            b.extend_from_slice(b"\r\n");
        }
        b.extend_from_slice(b"--XyZ--\r\n");
        b
    };
    let spec = include_str!("../fixtures/expected/box.json");
    let meta = serde_json::json!({
        "schema_version": 1, "name": "m", "representation": "polygon", "classes": ["a", "b"],
        "input": {"name": "images", "width": 96, "height": 64, "resize": "stretch",
            "mean": [0, 0, 0], "std": [1, 1, 1]},
        "strides": [8, 16, 32], "anchors": [[[1, 2]], [[3, 4]], [[5, 6]]], "rays": 12,
        "outputs": ["a", "b", "c"]
    });
    vec![
        Target {
            name: "image",
            seeds: vec![
                png.clone(),
                fixture("white.jpg"),
                small_jpeg(),
                fixture("corrupt.png"),
                fixture("black.png"),
            ],
            check: check_image,
        },
        Target {
            name: "raw",
            seeds: vec![
                // NV12 4x2 packed (12 bytes), RGB8 2x2 with a 7-byte stride, a media type.
                [
                    &[0u8, 4, 0, 2, 0, 0, 0][..],
                    &[16, 80, 160, 235, 16, 80, 160, 235, 128, 128, 90, 240],
                ]
                .concat(),
                [&[3u8, 2, 0, 2, 0, 7, 0][..], &[255u8; 14]].concat(),
                [
                    &[1u8, 2, 0, 1, 0, 0, 0][..],
                    b"application/octet-stream; format=YUYV; width=2; height=1".as_slice(),
                ]
                .concat(),
            ],
            check: check_raw,
        },
        Target {
            name: "drive-message",
            seeds: vec![
                // foxglove.CompressedImage: timestamp {seconds: 5}, data "abc".
                vec![0, 0x0a, 2, 0x08, 5, 0x12, 3, b'a', b'b', b'c'],
                // foxglove.RawImage: width 2, height 2, "rgb8", step 6, 12 bytes.
                [
                    &[1u8, 0x15, 2, 0, 0, 0, 0x1d, 2, 0, 0, 0, 0x22, 4][..],
                    b"rgb8",
                    &[0x2d, 6, 0, 0, 0, 0x32, 12],
                    &[9; 12],
                ]
                .concat(),
                // ROS 2 Image: stamp, frame_id "", 2x1 "bgr8", step 6, 6 bytes.
                [
                    &[
                        3u8, 0, 1, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0,
                    ][..],
                    &[1, 0, 0, 0, 2, 0, 0, 0, 5, 0, 0, 0],
                    b"bgr8\0",
                    &[0, 0, 0, 0, 6, 0, 0, 0, 6, 0, 0, 0, 1, 2, 3, 4, 5, 6],
                ]
                .concat(),
            ],
            check: check_drive_message,
        },
        Target {
            name: "drive-file",
            seeds: vec![small_mcap()],
            check: check_drive_file,
        },
        Target {
            name: "multipart",
            seeds: vec![
                multipart(&[("FV", b"abc"), ("RV", &[0, 1, 2])]),
                multipart(&[("image", &png[..64])]),
                multipart(&[]),
            ],
            check: check_multipart,
        },
        Target {
            name: "grpc",
            seeds: vec![
                frames.encode_to_vec(),
                pb::DetectRequest {
                    model: "p".into(),
                    image: vec![9; 8].into(),
                    raw: None,
                    options: None,
                }
                .encode_to_vec(),
            ],
            check: check_grpc,
        },
        Target {
            name: "v2",
            seeds: vec![
                {
                    let head = br#"{"inputs":[{"name":"IMAGE","datatype":"BYTES","shape":[1],"parameters":{"binary_data_size":7}}],"outputs":[{"name":"DETECTIONS","parameters":{"binary_data":true}}]}"#;
                    let mut v = vec![7u8];
                    v.extend_from_slice(head);
                    v.extend_from_slice(&[3, 0, 0, 0, 1, 2, 3]);
                    v
                },
                {
                    let mut v = vec![0u8];
                    v.extend_from_slice(br#"{"id":"x","parameters":{"masks":"rle"},"inputs":[{"name":"images","datatype":"FP32","shape":[1,3,1,2],"data":[1,2,3,4,5,6]}]}"#);
                    v
                },
                pb::inference::ModelInferRequest {
                    model_name: "p".into(),
                    inputs: vec![pb::inference::model_infer_request::InferInputTensor {
                        name: "IMAGE".into(),
                        datatype: "BYTES".into(),
                        shape: vec![1],
                        ..Default::default()
                    }],
                    raw_input_contents: vec![vec![1, 0, 0, 0, 9].into()],
                    ..Default::default()
                }
                .encode_to_vec(),
            ],
            check: check_v2,
        },
        Target {
            name: "contract",
            seeds: vec![
                meta.to_string().into_bytes(),
                spec.as_bytes()[..spec.len().min(2000)].to_vec(),
            ],
            check: check_contract,
        },
        Target {
            name: "geometry",
            seeds: vec![
                vec![
                    3, 3, 20, 10, 40, 90, 40, 10, 200, 90, 200, 200, 160, 44, 9, 100, 100, 30, 30,
                    5, 5,
                ],
                vec![
                    2, 1, 7, 100, 100, 80, 40, 3, 3, 1, 2, 150, 150, 90, 90, 60, 60,
                ],
                (0..64).collect(),
            ],
            check: check_geometry,
        },
        Target {
            name: "rle",
            seeds: vec![
                b"Pjac05Rm0T1_Oa0J5K6J5K".to_vec(),
                encode_counts(&[5, 3, 0, 9, 100000]).into_bytes(),
            ],
            check: check_rle,
        },
    ]
}

/// One mutation of a seed (or a random input, one time in ten).
pub fn mutate(rng: &mut Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    if rng.below(10) == 0 {
        let n = rng.below(300);
        return (0..n).map(|_| rng.next_u64() as u8).collect();
    }
    let mut b = seeds[rng.below(seeds.len())].clone();
    for _ in 0..1 + rng.below(8) {
        let len = b.len();
        match rng.below(8) {
            0 if len > 0 => {
                let i = rng.below(len);
                b[i] ^= 1 << rng.below(8);
            }
            1 if len > 0 => {
                let i = rng.below(len);
                b[i] = [0u8, 0xff, 0x7f, 0x80, 0x01, 0x12, b'"', b'9'][rng.below(8)];
            }
            2 => {
                let i = rng.below(len + 1);
                let n = 1 + rng.below(16);
                let ins: Vec<u8> = (0..n).map(|_| rng.next_u64() as u8).collect();
                b.splice(i..i, ins);
            }
            3 if len > 1 => {
                let i = rng.below(len);
                let n = 1 + rng.below((len - i).min(64));
                b.drain(i..i + n);
            }
            4 if len > 1 => {
                // Repeat a run: the shape of many amplification bugs.
                let i = rng.below(len);
                let n = 1 + rng.below((len - i).min(16));
                let run = b[i..i + n].to_vec();
                for _ in 0..1 + rng.below(32) {
                    b.splice(i..i, run.iter().copied());
                }
            }
            5 if len > 0 => b.truncate(rng.below(len)),
            6 => {
                let other = &seeds[rng.below(seeds.len())];
                if !other.is_empty() {
                    let i = rng.below(other.len());
                    let at = rng.below(len + 1);
                    b.splice(at..at, other[i..].iter().copied().take(64));
                }
            }
            _ if len >= 4 => {
                // An interesting 32-bit value (sizes and lengths live in such fields).
                let i = rng.below(len - 3);
                let v: u32 =
                    [0, 1, 0x7fff_ffff, 0xffff_ffff, 0x8000_0000, 65535, 4097][rng.below(7)];
                b[i..i + 4].copy_from_slice(&v.to_be_bytes());
            }
            _ => {}
        }
    }
    b
}

/// What a run found.
pub struct Report {
    pub inputs: u64,
    pub crashes: Vec<(PathBuf, String)>,
    pub seconds: f64,
}

/// Runs `target` on its seeds, then on `iterations` mutated inputs. A crashing input is
/// written to `out/` (for a regression test) and reported; the run goes on.
pub fn run(target: &Target, iterations: u64, seed: u64, out: &Path) -> Report {
    let mut rng = Rng::new(seed);
    let t0 = std::time::Instant::now();
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let mut crashes = Vec::new();
    let inputs = target
        .seeds
        .iter()
        .cloned()
        .chain((0..iterations).map(|_| mutate(&mut rng, &target.seeds)));
    let mut n = 0;
    for input in inputs {
        n += 1;
        if let Err(p) = catch_unwind(AssertUnwindSafe(|| (target.check)(&input))) {
            let msg = p
                .downcast_ref::<String>()
                .cloned()
                .or_else(|| p.downcast_ref::<&str>().map(|s| s.to_string()))
                .unwrap_or_default();
            let _ = std::fs::create_dir_all(out);
            let path = out.join(format!("{}-{}.bin", target.name, crashes.len()));
            let _ = std::fs::write(&path, &input);
            crashes.push((path, msg));
            if crashes.len() >= 20 {
                break;
            }
        }
    }
    std::panic::set_hook(hook);
    Report {
        inputs: n,
        crashes,
        seconds: t0.elapsed().as_secs_f64(),
    }
}

//! Golden test: the Rust postprocessing (decode → NMS → original-image shapes) and the Python
//! reference decoder (tests/crosscheck/decode_reference.py, numpy + shapely, written from the
//! contract alone) give the same detections from the same raw heads, for every bundled graph,
//! on a synthetic frame the graphs never saw.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::path::Path;
use std::process::Command;

use fisheyedet::engine::model::{HeadOutput, Model, SessionOptions};
use fisheyedet::engine::options::DetectOptions;
use fisheyedet::engine::pipeline::postprocess;
use fisheyedet::geometry::shape::Shape;
use serde_json::Value;

const SCORE: f32 = 0.05;

fn assert_close(name: &str, k: usize, ours: &[[f64; 2]], theirs: &[[f64; 2]]) {
    assert_eq!(ours.len(), theirs.len(), "{name} #{k}");
    for (p, q) in ours.iter().zip(theirs) {
        let d = (p[0] - q[0]).hypot(p[1] - q[1]);
        assert!(d < 2e-3, "{name} #{k}: vertex {p:?} vs {q:?}");
    }
}

#[test]
fn rust_and_python_reference_decoders_agree_on_the_bundled_graphs() {
    let dir = tempfile::tempdir().unwrap();
    let data = dir.path().join("frame");
    let o = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .args(["synth", "--scenes", "1", "--seed", "31337", "--out"])
        .arg(&data)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let image = data.join("images").join("00000_FV.jpg");
    for name in ["box", "oriented_box", "ellipse", "polygon24"] {
        let model_path = common::root().join("models").join(format!("{name}.onnx"));
        let out = dir.path().join(format!("{name}.json"));
        let log = common::run_python(
            "decode_reference.py",
            &[&model_path, &image, &out, Path::new(&SCORE.to_string())],
        );
        let reference: Value = serde_json::from_slice(&common::read(&out)).unwrap();
        let heads: Vec<HeadOutput> = reference["heads"]
            .as_array()
            .unwrap()
            .iter()
            .map(|h| {
                let s: Vec<usize> = serde_json::from_value(h["shape"].clone()).unwrap();
                HeadOutput {
                    data: serde_json::from_value(h["data"].clone()).unwrap(),
                    shape: [s[0], s[1], s[2], s[3]],
                }
            })
            .collect();
        let spec = Model::load(&model_path, &SessionOptions::default())
            .unwrap()
            .spec;
        let (w, h) = (
            reference["width"].as_u64().unwrap() as u32,
            reference["height"].as_u64().unwrap() as u32,
        );
        let placement = fisheyedet::engine::preprocess::placement(&spec.input, w, h);
        let opts = DetectOptions {
            score_threshold: SCORE,
            ..DetectOptions::default()
        };
        let ours = postprocess(&spec, &heads, 0, &placement, w, h, &opts).unwrap();
        let theirs = reference["detections"].as_array().unwrap();
        assert!(
            !ours.is_empty(),
            "{name}: no detections on a synthetic frame ({log})"
        );
        assert_eq!(ours.len(), theirs.len(), "{name}: {log}");
        for (k, (a, b)) in ours.iter().zip(theirs).enumerate() {
            assert_eq!(
                a.class_id as u64,
                b["class_id"].as_u64().unwrap(),
                "{name} #{k}"
            );
            let score = b["score"].as_f64().unwrap();
            assert!(
                (a.score as f64 - score).abs() < 1e-5,
                "{name} #{k}: score {} vs {score}",
                a.score
            );
            let outline: Vec<[f64; 2]> = serde_json::from_value(b["outline"].clone()).unwrap();
            if name == "box" {
                // fisheyedet clips boxes to the image.
                let env = fisheyedet::geometry::shape::envelope_of(&outline);
                let want = [
                    env[0].clamp(0.0, w as f64),
                    env[1].clamp(0.0, h as f64),
                    env[2].clamp(0.0, w as f64),
                    env[3].clamp(0.0, h as f64),
                ];
                for i in 0..4 {
                    assert!(
                        (a.bbox[i] - want[i]).abs() < 1e-3,
                        "{name} #{k}: {:?} vs {want:?}",
                        a.bbox
                    );
                }
                continue;
            }
            match (&a.polygon, &a.oriented_box) {
                // Vertices in the same order (rays; corners), to the output's 1/1000 px rounding.
                (Some(p), _) => assert_close(name, k, p, &outline),
                (_, Some(o)) => assert_close(name, k, &o.corners, &outline),
                _ => {
                    // Ellipses: the exact ellipse against the reference's 512-gon.
                    let iou =
                        fisheyedet::geometry::iou::shape_iou(&a.shape(), &Shape::Polygon(outline));
                    assert!(
                        iou > 0.999,
                        "{name} #{k}: IoU {iou} with the reference ellipse"
                    );
                }
            }
        }
    }
}

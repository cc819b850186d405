//! The int8 graphs of `models/int8/` keep their fp32 graph's contract and find the same
//! objects on a held-out synthetic frame (synth seed 4242, never seen in training or in the
//! calibration): each confident int8 detection has an fp32 one of its class over it.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use fisheyedet::engine::model::{Model, SessionOptions};

fn box_iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - iw * ih;
    iw * ih / union
}

#[test]
fn int8_graphs_keep_the_contract_and_find_the_same_objects() {
    let frame = common::read(&common::fixture("synth_fv_1280x966.jpg"));
    for name in ["box", "oriented_box", "ellipse", "polygon24"] {
        let load =
            |path: std::path::PathBuf| Model::load(path, &SessionOptions::default()).unwrap();
        let fp32 = load(common::root().join(format!("models/{name}.onnx")));
        let int8 = load(common::root().join(format!("models/int8/{name}-int8.onnx")));
        let mut want = fp32.spec.clone();
        want.name = format!("{}-int8", want.name);
        assert_eq!(int8.spec, want, "{name}: the contract is the fp32 graph's");
        let (a, b) = (
            common::detections_of(fp32, &frame),
            common::detections_of(int8, &frame),
        );
        let confident: Vec<_> = b.iter().filter(|d| d.score > 0.5).collect();
        assert!(
            confident.len() >= 3,
            "{name}: int8 finds the frame's objects ({})",
            b.len()
        );
        for d in confident {
            let best = a
                .iter()
                .filter(|e| e.class_id == d.class_id)
                .map(|e| box_iou(&e.bbox, &d.bbox))
                .fold(0.0, f64::max);
            assert!(
                best > 0.7,
                "{name}: int8 {:?} at {:?} has no fp32 match (IoU {best:.2})",
                d.class,
                d.bbox
            );
        }
        let n = a.iter().filter(|d| d.score > 0.5).count() as f64;
        let m = b.iter().filter(|d| d.score > 0.5).count() as f64;
        assert!(
            (m - n).abs() <= (0.25 * n).max(2.0),
            "{name}: {m} confident int8 detections, fp32 {n}"
        );
    }
}

//! Rust's ONNX Runtime path and preprocessing against independent Python implementations
//! (tests/crosscheck/onnxruntime_outputs.py): the raw head tensors of every bundled and fixture
//! graph against Python `onnxruntime` on the same input, and the resize + normalise step
//! against Pillow's BILINEAR resize and numpy.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::path::Path;

use common::{Rng, fixture, read};
use fisheyedet::engine::model::{Model, SessionOptions};
use fisheyedet::engine::preprocess::{DEFAULT_LIMITS, Preprocessor, decode_image};
use serde_json::json;

fn write_f32(path: &Path, data: &[f32]) {
    let bytes: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    std::fs::write(path, bytes).unwrap();
}

#[test]
fn raw_outputs_match_python_onnxruntime() {
    let dir = tempfile::tempdir().unwrap();
    let mut rng = Rng::new(99);
    let mut cases = Vec::new();
    let models = [
        "box.onnx",
        "oriented_box.onnx",
        "ellipse.onnx",
        "polygon24.onnx",
    ]
    .map(|m| common::root().join("models").join(m))
    .into_iter()
    .chain(
        [
            "box.onnx",
            "oriented_box.onnx",
            "ellipse.onnx",
            "polygon.onnx",
        ]
        .map(fixture),
    );
    for (i, path) in models.enumerate() {
        let mut model = Model::load(&path, &SessionOptions::default()).unwrap();
        let n = 3;
        let len = 3 * model.spec.input.width as usize * model.spec.input.height as usize;
        let input: Vec<f32> = (0..n * len)
            .map(|_| rng.uniform(-2.0, 2.0) as f32)
            .collect();
        let input_file = dir.path().join(format!("in{i}.f32"));
        write_f32(&input_file, &input);
        let heads = model.run(input, n).unwrap();
        let mut outs = Vec::new();
        for (k, (head, name)) in heads.iter().zip(&model.spec.outputs).enumerate() {
            let f = dir.path().join(format!("out{i}_{k}.f32"));
            write_f32(&f, &head.data);
            outs.push(json!({"name": name, "shape": head.shape, "file": f}));
        }
        cases.push(json!({
            "model": path,
            "input": {"name": model.spec.input.name, "shape": [n, 3, model.spec.input.height, model.spec.input.width], "file": input_file},
            "outputs": outs,
        }));
    }
    let manifest = dir.path().join("outputs.json");
    std::fs::write(&manifest, serde_json::to_vec(&cases).unwrap()).unwrap();
    let out = common::run_python("onnxruntime_outputs.py", &[Path::new("outputs"), &manifest]);
    assert!(out.contains("onnxruntime: 8 graphs agree"), "{out}");
    eprintln!("{out}");
}

#[test]
fn preprocessing_matches_pillow_bilinear() {
    let dir = tempfile::tempdir().unwrap();
    let model = Model::load(
        common::root().join("models").join("polygon24.onnx"),
        &SessionOptions::default(),
    )
    .unwrap();
    let img = decode_image(&read(&fixture("sample_1280x966.jpg")), DEFAULT_LIMITS).unwrap();
    let mut pre = Preprocessor::new(&model.spec.input);
    let mut slot = vec![0.0f32; pre.slot_len()];
    pre.run(&img, &mut slot).unwrap();
    // Rust's decoded pixels go to Pillow, so the resize is compared on its own; the decoders
    // are compared separately (two JPEG decoders may differ by a level here and there).
    let rgb = dir.path().join("decoded.rgb");
    std::fs::write(&rgb, img.as_raw()).unwrap();
    let tensor = dir.path().join("tensor.f32");
    write_f32(&tensor, &slot);
    let spec = dir.path().join("pre.json");
    let i = &model.spec.input;
    std::fs::write(
        &spec,
        serde_json::to_vec(&json!({
            "jpeg": fixture("sample_1280x966.jpg"), "decoded": rgb, "size": [img.width(), img.height()],
            "tensor": tensor, "input": [i.width, i.height], "mean": i.mean, "std": i.std,
        }))
        .unwrap(),
    )
    .unwrap();
    let out = common::run_python("onnxruntime_outputs.py", &[Path::new("preprocess"), &spec]);
    assert!(out.contains("preprocess: agrees with Pillow"), "{out}");
    eprintln!("{out}");
}

//! WoodScape import on small hand-written files in the real format
//! (tests/fixtures/woodscape/, made by its make.py): class mapping, group merges, occlusion by
//! z_order, calibration, and the COCO folder it writes.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::process::Command;

use fisheyedet::data::dataset::{Dataset, rle_bbox};
use fisheyedet::data::woodscape::{category_of, import};

#[test]
fn instances_follow_classes_groups_and_z_order() {
    let imported = import(&common::fixture("woodscape")).unwrap();
    let ds = &imported.dataset;
    assert_eq!(ds.images.len(), 2);
    assert_eq!(ds.images[0].camera.as_deref(), Some("FV"));
    let got: Vec<(u64, u64, u64, [u32; 4])> = ds
        .annotations
        .iter()
        .map(|a| (a.image_id, a.category_id, a.mask.area(), rle_bbox(&a.mask)))
        .collect();
    assert_eq!(
        got,
        vec![
            // The car's two parts (group 7) merged: 20×20 + 16×20 pixels, the pole between.
            (1, 1, 720, [10, 10, 40, 20]),
            // The van, less the 10×30 pixels the person (higher z_order) covers.
            (1, 1, 1300, [60, 40, 40, 40]),
            // The truck triangle: centres on its diagonal are outside (the half-open rule).
            (1, 1, 378, [101, 0, 27, 27]),
            // The person, whole: 10×40 (nothing above it). The bicycle and the pole are dropped.
            (1, 2, 400, [70, 50, 10, 40]),
            // The bus; the road surface is not a class.
            (2, 1, 3072, [0, 0, 64, 48]),
        ]
    );
    // Calibration of the FV image only (the RV image has none).
    assert_eq!(imported.calibrations.len(), 1);
    assert!((imported.calibrations[&1].intrinsic.k1 - 339.749).abs() < 1e-12);
    assert_eq!(category_of("Train/Tram"), Some(1));
    assert_eq!(category_of("rider"), None);
}

#[test]
fn the_written_folder_reads_back_and_evaluates() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("ws");
    let o = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .args(["import-woodscape", "--root"])
        .arg(common::fixture("woodscape"))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(
        String::from_utf8_lossy(&o.stderr)
            .contains("2 images, 4 vehicles, 1 pedestrians, 1 calibrations")
    );
    let back = Dataset::load(&out).unwrap();
    let imported = import(&common::fixture("woodscape")).unwrap();
    assert_eq!(back.annotations, imported.dataset.annotations);
    assert!(std::path::Path::new(&back.images[0].file_name).is_file());
    assert!(out.join("calibration").join("00000_FV.json").is_file());
    let o = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .args(["eval", "upper-bound", "--json", "--data"])
        .arg(&out)
        .output()
        .unwrap();
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    // The person is an axis rectangle: its box fits exactly.
    assert_eq!(r["by_category"]["pedestrian"]["box"], 1.0);
    assert_eq!(r["instances"], 5);
}

#[test]
fn malformed_files_are_refused_with_the_file_named() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    std::fs::create_dir_all(root.join("instance_annotations")).unwrap();
    let err = import(root).err().unwrap().to_string();
    assert!(err.contains("no instance annotation files"), "{err}");
    let f = root.join("instance_annotations").join("00000_FV.json");
    for (body, want) in [
        (
            r#"{"00000_FV.png": {"annotation": [{"segmentation": [[0,0],[4,0],[4,4]]}], "image_width": 8, "image_height": 8}}"#,
            "has no tags[0]",
        ),
        (
            r#"{"00000_FV.png": {"annotation": [], "image_width": 0, "image_height": 8}}"#,
            "no positive image_width",
        ),
        (
            r#"{"00000_FV.png": {"annotation": [{"tags": ["car"], "segmentation": [1, 2]}], "image_width": 8, "image_height": 8}}"#,
            "must be [[x, y]",
        ),
        ("[1, 2]", "not a JSON object"),
    ] {
        std::fs::write(&f, body).unwrap();
        let err = import(root).err().unwrap().to_string();
        assert!(
            err.contains(want) && err.contains("00000_FV.json"),
            "{body}: {err}"
        );
    }
}

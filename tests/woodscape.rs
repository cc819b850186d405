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
            // The rider (z_order 2), whole above its bicycle: a pedestrian, 10×24.
            (1, 2, 240, [8, 56, 10, 24]),
            // The person, whole: 10×40 (nothing above it). The bicycles, the pole, and the
            // people on a poster and behind glass are dropped.
            (1, 2, 400, [70, 50, 10, 40]),
            // The bus; the road surface is not a class.
            (2, 1, 3072, [0, 0, 64, 48]),
        ]
    );
    // Calibration of the FV image only (the RV image has none).
    assert_eq!(imported.calibrations.len(), 1);
    // The published front camera's file, whose image size is written as floats.
    assert!((imported.calibrations[&1].intrinsic.k1 - 339.749).abs() < 1e-12);
    assert_eq!(imported.calibrations[&1].intrinsic.height, 966);
    assert_eq!(category_of("Train/Tram"), Some(1));
    assert_eq!(category_of("rider"), Some(2));
    assert_eq!(category_of("bicycle"), None);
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
            .contains("2 images, 4 vehicles, 2 pedestrians, 1 calibrations")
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
    assert_eq!(r["instances"], 6);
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

#[test]
fn a_synthetic_set_exported_in_woodscape_layout_imports_back_pixel_for_pixel() {
    let dir = tempfile::tempdir().unwrap();
    let (data, ws, back) = (
        dir.path().join("synth"),
        dir.path().join("ws"),
        dir.path().join("back"),
    );
    let run = |args: &[&std::ffi::OsStr]| {
        let o = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
            .args(args)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let os = |s: &str| std::ffi::OsString::from(s);
    run(&[
        &os("synth"),
        &os("--out"),
        data.as_os_str(),
        &os("--scenes"),
        &os("1"),
        &os("--seed"),
        &os("5"),
        &os("--style"),
        &os("sunny"),
        &os("--width"),
        &os("320"),
        &os("--height"),
        &os("241"),
    ]);
    let said = run(&[
        &os("export-woodscape"),
        &os("--data"),
        data.as_os_str(),
        &os("--out"),
        ws.as_os_str(),
    ]);
    assert!(said.contains("4 images"), "{said}");
    // The published layout: one file of each kind per image.
    for (sub, ext) in [
        ("rgb_images", "png"),
        ("instance_annotations", "json"),
        ("box_2d_annotations", "txt"),
        ("calibration", "json"),
    ] {
        for cam in ["FV", "MVL", "MVR", "RV"] {
            assert!(ws.join(sub).join(format!("00000_{cam}.{ext}")).is_file());
        }
    }
    let cal = std::fs::read_to_string(ws.join("calibration").join("00000_FV.json")).unwrap();
    assert!(
        cal.contains("\"height\": 241.0") && cal.contains("\"poly_order\": 4"),
        "{cal}"
    );
    let inst: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(ws.join("instance_annotations").join("00000_FV.json")).unwrap(),
    )
    .unwrap();
    let entry = &inst["00000_FV.png"];
    assert_eq!(entry["image_width"], 320);
    assert_eq!(entry["image_channels"], 3);
    run(&[
        &os("import-woodscape"),
        &os("--root"),
        ws.as_os_str(),
        &os("--out"),
        back.as_os_str(),
    ]);
    // Every instance comes back with its class and exactly its pixels.
    let original = Dataset::load(&data).unwrap();
    let again = Dataset::load(&back).unwrap();
    assert_eq!(original.images.len(), again.images.len());
    let by_image = |ds: &Dataset, name: &str| {
        let id = ds
            .images
            .iter()
            .find(|i| i.file_name.contains(name))
            .unwrap()
            .id;
        let mut v: Vec<(u64, Vec<u32>)> = ds
            .annotations
            .iter()
            .filter(|a| a.image_id == id)
            .map(|a| (a.category_id, a.mask.counts.clone()))
            .collect();
        v.sort();
        v
    };
    let mut instances = 0;
    for cam in ["FV", "MVL", "MVR", "RV"] {
        let name = format!("00000_{cam}.");
        let (a, b) = (by_image(&original, &name), by_image(&again, &name));
        assert_eq!(a, b, "{cam}");
        instances += a.len();
    }
    assert!(instances > 10, "{instances} instances");
    // The box rows are the masks' boxes, in WoodScape's 5-class CSV.
    let boxes =
        std::fs::read_to_string(ws.join("box_2d_annotations").join("00000_FV.txt")).unwrap();
    let first = original
        .annotations
        .iter()
        .find(|a| a.image_id == original.images[0].id)
        .map(|a| rle_bbox(&a.mask))
        .unwrap();
    let row = format!(
        "{},{},{},{}",
        first[0],
        first[1],
        first[0] + first[2],
        first[1] + first[3]
    );
    assert!(
        boxes
            .lines()
            .any(|l| l.ends_with(&row)
                && (l.starts_with("vehicles,0,") || l.starts_with("person,1,"))),
        "{row} not in {boxes}"
    );
}

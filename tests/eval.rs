//! `fisheyedet eval detections` (paper Table II): its COCO and VOC APs agree with pycocotools'
//! COCOeval and an independent VOC implementation (tests/crosscheck/coco_eval.py), a model's
//! saved predictions score the same when read back, and ground truth given as predictions
//! scores 1 in its own representation.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use fisheyedet::geometry::shape::{polar_polygon, rotated_rect_corners};
use serde_json::{Value, json};

fn fisheyedet(args: &[&str], extra: &[&Path]) -> String {
    let o = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .args(args)
        .args(extra)
        .output()
        .unwrap();
    assert!(
        o.status.success(),
        "fisheyedet {args:?} {extra:?}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    String::from_utf8(o.stdout).unwrap()
}

fn synth(dir: &Path, scenes: &str, seed: &str) -> PathBuf {
    let out = dir.join(format!("synth-{seed}"));
    fisheyedet(
        &[
            "synth", "--scenes", scenes, "--seed", seed, "--width", "640", "--height", "483",
            "--out",
        ],
        &[&out],
    );
    out
}

fn report(data: &Path, flag: &str, file: &Path) -> Value {
    let text = fisheyedet(
        &["eval", "detections", "--json", "--data"],
        &[data, Path::new(flag), file],
    );
    serde_json::from_str(&text).unwrap()
}

fn ap(r: &Value, metric: &str, interp: &str) -> f64 {
    r["ap"][metric][interp]["mean"].as_f64().unwrap()
}

#[test]
fn coco_and_voc_ap_agree_with_pycocotools_on_perturbed_ground_truth() {
    let dir = tempfile::tempdir().unwrap();
    let data = synth(dir.path(), "3", "11");
    let preds = dir.path().join("pred.json");
    common::run_python(
        "coco_eval.py",
        &[Path::new("perturb"), &data, &preds, Path::new("5")],
    );
    let r = report(&data, "--predictions", &preds);
    let out = dir.path().join("report.json");
    std::fs::write(&out, r.to_string()).unwrap();
    let log = common::run_python("coco_eval.py", &[Path::new("compare"), &data, &preds, &out]);
    // 12 APs, the objects found of the two categories (all, and by box height), the false
    // alarms.
    assert_eq!(log.matches(" ok").count(), 17, "{log}");
    // The perturbed copies are found (a sixth dropped, shifts of a few pixels), not all.
    for c in ["vehicle", "pedestrian"] {
        let recall = r["found"]["per_category"][c]["recall"].as_f64().unwrap();
        assert!(recall > 0.3 && recall < 1.0, "{c}: found {recall}");
    }
    // Shifted copies with duplicates and false positives: neither perfect nor useless.
    for m in ["bbox", "rep_vs_instance"] {
        let v = ap(&r, m, "coco_101_point");
        assert!(v > 0.2 && v < 0.95, "{m}: {v}");
    }
    // Results without shape fields are boxes: their own representation is the mask's box.
    assert_eq!(r["representation"], "box");
    for interp in ["voc_all_point", "coco_101_point"] {
        assert!((ap(&r, "rep_vs_rep", interp) - ap(&r, "bbox", interp)).abs() < 1e-12);
    }
}

#[test]
fn ground_truth_fitted_in_a_representation_scores_one_in_it() {
    let dir = tempfile::tempdir().unwrap();
    let data = synth(dir.path(), "2", "12");
    let fits_path = dir.path().join("fits.json");
    fisheyedet(
        &["eval", "fits", "--rays", "24", "--data"],
        &[&data, Path::new("--out"), &fits_path],
    );
    let fits: Value = serde_json::from_slice(&common::read(&fits_path)).unwrap();
    let mut rng = common::Rng::new(3);
    for rep in ["oriented_box", "ellipse", "polygon24"] {
        let results: Vec<Value> = fits["annotations"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| {
                let f = &a["fits"];
                let g = |v: &Value, k: &str| v[k].as_f64().unwrap();
                let mut r = json!({"image_id": a["image_id"], "category_id": a["category_id"],
                                   "score": rng.uniform(0.1, 1.0)});
                match rep {
                    "oriented_box" => {
                        let o = &f["oriented_box"];
                        let c = rotated_rect_corners(g(o, "cx"), g(o, "cy"), g(o, "along"), g(o, "across"), g(o, "angle"));
                        r["oriented_box"] = json!({"corners": c});
                    }
                    "ellipse" => {
                        let e = &f["ellipse"];
                        r["ellipse"] = json!({"cx": g(e, "cx"), "cy": g(e, "cy"), "a": g(e, "along"),
                                              "b": g(e, "across"), "angle_deg": g(e, "angle").to_degrees()});
                    }
                    _ => {
                        let p = &f["polygons"][0];
                        let radii: Vec<f64> = p["radii"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect();
                        r["polygon"] = json!(polar_polygon(g(p, "cx"), g(p, "cy"), radii.into_iter()));
                    }
                }
                r
            })
            .collect();
        let preds = dir.path().join(format!("{rep}.json"));
        std::fs::write(&preds, Value::Array(results).to_string()).unwrap();
        let r = report(&data, "--predictions", &preds);
        assert_eq!(r["representation"], rep);
        for interp in ["voc_all_point", "coco_101_point"] {
            let v = ap(&r, "rep_vs_rep", interp);
            assert!((v - 1.0).abs() < 1e-9, "{rep} {interp}: {v}");
        }
    }
}

#[test]
fn a_models_saved_predictions_score_the_same_and_agree_with_pycocotools() {
    let dir = tempfile::tempdir().unwrap();
    let data = synth(dir.path(), "2", "13");
    let saved = dir.path().join("saved.json");
    let model = common::root().join("models").join("polygon24.onnx");
    let text = fisheyedet(
        &["eval", "detections", "--json", "--data"],
        &[
            &data,
            Path::new("--model"),
            &model,
            Path::new("--save-predictions"),
            &saved,
        ],
    );
    let direct: Value = serde_json::from_str(&text).unwrap();
    assert_eq!(direct["representation"], "polygon24");
    assert!(direct["predictions"].as_u64().unwrap() > 0);
    let again = report(&data, "--predictions", &saved);
    assert_eq!(direct["ap"], again["ap"]);
    let out = dir.path().join("report.json");
    std::fs::write(&out, again.to_string()).unwrap();
    common::run_python("coco_eval.py", &[Path::new("compare"), &data, &saved, &out]);
}

#[test]
fn bad_predictions_are_refused_with_the_reason() {
    let dir = tempfile::tempdir().unwrap();
    let data = synth(dir.path(), "1", "14");
    for (body, want) in [
        ("{}", "must be a JSON list"),
        (
            r#"[{"image_id": 999, "category_id": 1, "score": 0.5, "bbox": [0, 0, 5, 5]}]"#,
            "image_id 999 is not in the dataset",
        ),
        (
            r#"[{"image_id": 1, "category_id": 1, "score": 0.5, "bbox": [0, 0, 5]}]"#,
            "bbox must be [x, y, w, h]",
        ),
        (
            r#"[{"image_id": 1, "category_id": 1, "score": 0.5}]"#,
            "needs a bbox",
        ),
    ] {
        let p = dir.path().join("bad.json");
        std::fs::write(&p, body).unwrap();
        let o = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
            .args(["eval", "detections", "--data"])
            .arg(&data)
            .arg("--predictions")
            .arg(&p)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(want), "{body}: {err}");
    }
}

/// `eval ground` (issue 14) on a parking scene: the instance masks themselves lift to within
/// a few decimetres of the scenes' 3D poses and leave the slot free; a model's predictions
/// are scored and saved predictions give the same report.
#[test]
fn ground_footprints_of_the_masks_meet_the_poses_and_leave_the_parking_slot_free() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("parking");
    fisheyedet(
        &[
            "synth",
            "--scenes",
            "3",
            "--seed",
            "21",
            "--width",
            "640",
            "--height",
            "483",
            "--scenario",
            "parking",
            "--out",
        ],
        &[&out],
    );
    let ground = |extra: &[&Path]| -> Value {
        let text = fisheyedet(
            &["eval", "ground", "--json", "--data"],
            &[&[out.as_path()], extra].concat(),
        );
        serde_json::from_str(&text).unwrap()
    };
    let masks = ground(&[Path::new("--ground-truth-masks")]);
    for bin in masks["contact_error"].as_array().unwrap().iter().take(3) {
        if bin["matched"].as_u64().unwrap() > 0 {
            let median = bin["median_m"].as_f64().unwrap();
            assert!(median < 0.3, "masks, {bin}");
            // The signed range error of the masks is no larger than their error.
            let range = bin["median_range_error_m"].as_f64().unwrap();
            assert!(range.abs() <= median + 1e-9, "masks, {bin}");
            // Nor is its distance off the true footprint (the true contact lies on it).
            let off = bin["median_off_footprint_m"].as_f64().unwrap();
            assert!((0.0..=median + 1e-9).contains(&off), "masks, {bin}");
        }
    }
    assert!(
        masks["recall_within_10m"].as_f64().unwrap() > 0.95,
        "{masks}"
    );
    assert_eq!(masks["parking"]["scenes"], 3);
    assert!(
        masks["parking"]["mean_occupied_share"].as_f64().unwrap() < 0.1,
        "{masks}"
    );
    assert!(
        masks["false_occupancy_10m"].as_f64().unwrap() < 0.05,
        "{masks}"
    );
    // A model's predictions, and the same predictions from a results file.
    let model = common::root().join("models/polygon24.onnx");
    let preds = dir.path().join("preds.json");
    fisheyedet(
        &[
            "eval",
            "detections",
            "--json",
            "--score-threshold",
            "0.25",
            "--data",
        ],
        &[
            &out,
            Path::new("--model"),
            &model,
            Path::new("--save-predictions"),
            &preds,
        ],
    );
    let direct = ground(&[Path::new("--model"), &model]);
    let saved = ground(&[Path::new("--predictions"), &preds]);
    assert_eq!(direct["contact_error"], saved["contact_error"]);
    assert_eq!(direct["parking"], saved["parking"]);
    assert!(
        direct["recall_within_10m"].as_f64().unwrap() > 0.5,
        "{direct}"
    );

    // Each representation's own limit: the masks fitted as a 24-ray polygon and as a box
    // (`eval fits`), written as results by scripts/fits-to-results.py, then lifted. The
    // polygon keeps close to the masks' contact; the box covers more of the slot.
    let fits = dir.path().join("fits.json");
    fisheyedet(
        &["eval", "fits", "--rays", "24", "--data"],
        &[&out, Path::new("--out"), &fits],
    );
    let fitted = dir.path().join("fitted");
    std::fs::create_dir(&fitted).unwrap();
    common::run_python_file(
        &common::root().join("scripts/fits-to-results.py"),
        &[&fits, &fitted],
    );
    let polygon = ground(&[Path::new("--predictions"), &fitted.join("polygon24.json")]);
    let boxes = ground(&[Path::new("--predictions"), &fitted.join("box.json")]);
    for (p, m) in polygon["contact_error"]
        .as_array()
        .unwrap()
        .iter()
        .zip(masks["contact_error"].as_array().unwrap())
        .take(3)
    {
        if m["matched"].as_u64().unwrap() > 0 {
            let (pm, mm) = (
                p["median_m"].as_f64().unwrap(),
                m["median_m"].as_f64().unwrap(),
            );
            assert!(pm < mm + 0.25, "polygon24 fit {p} against masks {m}");
        }
    }
    let share = |v: &Value| v["parking"]["mean_occupied_share"].as_f64().unwrap();
    assert!(share(&polygon) < share(&boxes), "{polygon}\n{boxes}");
}

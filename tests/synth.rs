//! `fisheyedet synth`: deterministic for a seed, and its COCO annotations are exactly its
//! instance masks (checked in Rust and with pycocotools, tests/crosscheck/synth_coco.py).

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::process::Command;

use fisheyedet::geometry::mask::{CocoRle, Rle};
use serde_json::Value;

fn synth(out: &std::path::Path, seed: &str) {
    synth_with(out, seed, ["640", "483"], &[]);
}

fn synth_with(out: &std::path::Path, seed: &str, [w, h]: [&str; 2], extra: &[&str]) {
    let o = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .args([
            "synth", "--scenes", "3", "--seed", seed, "--width", w, "--height", h, "--format",
            "png", "--out",
        ])
        .arg(out)
        .args(extra)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn synthetic_scenes_are_deterministic_and_annotated_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, c) = (
        dir.path().join("a"),
        dir.path().join("b"),
        dir.path().join("c"),
    );
    synth(&a, "7");
    synth(&b, "7");
    synth(&c, "8");
    let read = |p: &std::path::Path| std::fs::read(p).unwrap();
    assert_eq!(
        read(&a.join("annotations.json")),
        read(&b.join("annotations.json"))
    );
    assert_eq!(
        read(&a.join("images/00002_MVR.png")),
        read(&b.join("images/00002_MVR.png"))
    );
    assert_ne!(
        read(&a.join("annotations.json")),
        read(&c.join("annotations.json")),
        "another seed, another set"
    );

    let coco = annotations_are_the_masks(&a);
    // Calibration files in WoodScape format, readable by the camera module.
    for cam in ["FV", "MVL", "MVR", "RV"] {
        let text = std::fs::read_to_string(a.join(format!("calibration/{cam}.json"))).unwrap();
        let cal = fisheyedet::geometry::camera::Calibration::from_json(&text).unwrap();
        assert_eq!(
            (cal.name.as_str(), cal.intrinsic.width, cal.intrinsic.height),
            (cam, 640, 483)
        );
    }
    // Paper Table I on this set: every representation in the table, in the paper's order of
    // quality (polygons improve with rays; the box is the worst).
    let o = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .args(["eval", "upper-bound", "--json", "--data"])
        .arg(&a)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ub: Value = serde_json::from_slice(&o.stdout).unwrap();
    let m = |k: &str| {
        ub["mean_iou"][k]
            .as_f64()
            .unwrap_or_else(|| panic!("{k} missing: {ub}"))
    };
    assert_eq!(
        ub["instances"].as_u64().unwrap() as usize,
        coco["annotations"].as_array().unwrap().len()
    );
    assert!(
        m("box") < m("rotated_box") && m("box") < m("polygon_24"),
        "{ub}"
    );
    assert!(
        m("polygon_12") < m("polygon_24") && m("polygon_24") < m("polygon_120"),
        "{ub}"
    );
    assert!(m("polygon_120") > 0.9 && m("polygon_120") <= 1.0, "{ub}");
    let out = common::run_python("synth_coco.py", &[&a]);
    assert!(
        out.contains("synth_coco: ") && out.contains(" annotations agree"),
        "{out}"
    );
    eprintln!("{out}");
}

/// Every annotation of the set in `dir` is exactly its instance-id mask (RLE, area), both
/// classes occur, and some object is seen by two cameras; returns annotations.json.
fn annotations_are_the_masks(a: &std::path::Path) -> Value {
    let read = |p: &std::path::Path| std::fs::read(p).unwrap();
    let coco: Value = serde_json::from_slice(&read(&a.join("annotations.json"))).unwrap();
    let images = coco["images"].as_array().unwrap();
    assert_eq!(images.len(), 3 * 4);
    let cams: BTreeSet<&str> = images
        .iter()
        .map(|i| i["camera"].as_str().unwrap())
        .collect();
    assert_eq!(cams, ["FV", "MVL", "MVR", "RV"].into_iter().collect());
    let by_id: BTreeMap<u64, &Value> = images
        .iter()
        .map(|i| (i["id"].as_u64().unwrap(), i))
        .collect();
    let mut cats = BTreeSet::new();
    let mut seen_by: BTreeMap<(u64, u64), BTreeSet<String>> = BTreeMap::new();
    let mut masks: BTreeMap<u64, image::ImageBuffer<image::Luma<u16>, Vec<u16>>> = BTreeMap::new();
    for ann in coco["annotations"].as_array().unwrap() {
        let img = by_id[&ann["image_id"].as_u64().unwrap()];
        let mask = masks.entry(img["id"].as_u64().unwrap()).or_insert_with(|| {
            image::open(a.join(img["mask_file"].as_str().unwrap()))
                .unwrap()
                .into_luma16()
        });
        let oid = ann["object_id"].as_u64().unwrap() as u16;
        let rle: CocoRle = serde_json::from_value(ann["segmentation"].clone()).unwrap();
        let bits = Rle::from_coco(&rle).unwrap().to_bitmap();
        let want: Vec<bool> = mask.pixels().map(|p| p.0[0] == oid).collect();
        assert_eq!(bits, want, "annotation {} is not its mask", ann["id"]);
        assert_eq!(
            ann["area"].as_u64().unwrap(),
            want.iter().filter(|b| **b).count() as u64
        );
        cats.insert(ann["category_id"].as_u64().unwrap());
        seen_by
            .entry((img["scene"].as_u64().unwrap(), oid as u64))
            .or_default()
            .insert(img["camera"].as_str().unwrap().to_string());
        let pose = &ann["pose"];
        assert_eq!(pose["size"].as_array().unwrap().len(), 3);
    }
    assert_eq!(
        cats,
        [1, 2].into_iter().collect(),
        "vehicles and pedestrians"
    );
    assert!(
        seen_by.values().any(|c| c.len() >= 2),
        "some object is seen by two cameras"
    );
    coco
}

/// Issue 23: the street styles. Deterministic, annotated exactly (props are never annotated:
/// the masks hold only annotated ids), black outside the lens's image circle, and
/// `--scenario distractors` draws the street with nothing to detect.
#[test]
fn street_styles_are_deterministic_exact_and_distractors_are_never_annotated() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, e) = (
        dir.path().join("a"),
        dir.path().join("b"),
        dir.path().join("e"),
    );
    let styles = ["--style", "sunny,overcast,dusk,random"];
    // A small size: a debug build draws the street slowly.
    let small = ["320", "241"];
    synth_with(&a, "11", small, &styles);
    synth_with(&b, "11", small, &styles);
    let read = |p: &std::path::Path| std::fs::read(p).unwrap();
    assert_eq!(
        read(&a.join("annotations.json")),
        read(&b.join("annotations.json"))
    );
    assert_eq!(
        read(&a.join("images/00001_FV.png")),
        read(&b.join("images/00001_FV.png"))
    );
    let coco = annotations_are_the_masks(&a);
    assert_eq!(coco["info"]["styles"].as_array().unwrap().len(), 4);
    // Each mask holds only ids that are annotated in that image (nothing else is an instance).
    for img in coco["images"].as_array().unwrap() {
        let mask = image::open(a.join(img["mask_file"].as_str().unwrap()))
            .unwrap()
            .into_luma16();
        let ids: BTreeSet<u64> = coco["annotations"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|x| x["image_id"] == img["id"])
            .map(|x| x["object_id"].as_u64().unwrap())
            .collect();
        assert!(
            mask.pixels()
                .all(|p| p.0[0] == 0 || ids.contains(&(p.0[0] as u64)))
        );
        let rgb = image::open(a.join(img["file_name"].as_str().unwrap()))
            .unwrap()
            .into_rgb8();
        assert!(
            rgb.get_pixel(0, 0).0.iter().all(|c| *c < 12),
            "a corner outside the image circle is black"
        );
    }
    synth_with(
        &e,
        "11",
        small,
        &["--style", "sunny,overcast", "--scenario", "distractors"],
    );
    let empty: Value = serde_json::from_slice(&read(&e.join("annotations.json"))).unwrap();
    assert_eq!(empty["images"].as_array().unwrap().len(), 12);
    assert!(empty["annotations"].as_array().unwrap().is_empty());
    // The classic world is its own style: mixing it is refused with a message.
    let o = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .args([
            "synth",
            "--scenes",
            "1",
            "--style",
            "classic,sunny",
            "--out",
        ])
        .arg(dir.path().join("x"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("classic"));
}

/// `--people detailed`: the jointed figures are drawn deterministically and annotated exactly,
/// the set says so in its info, the vehicles of the same seed are unchanged (by their 3D
/// poses; only the people differ), and the classic world refuses it.
#[test]
fn detailed_people_are_deterministic_exact_and_only_change_the_people() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b, s) = (
        dir.path().join("a"),
        dir.path().join("b"),
        dir.path().join("s"),
    );
    let small = ["320", "241"];
    let detailed = ["--style", "sunny,overcast", "--people", "detailed"];
    synth_with(&a, "12", small, &detailed);
    synth_with(&b, "12", small, &detailed);
    synth_with(&s, "12", small, &detailed[..2]);
    let read = |p: &std::path::Path| std::fs::read(p).unwrap();
    assert_eq!(
        read(&a.join("annotations.json")),
        read(&b.join("annotations.json"))
    );
    let coco = annotations_are_the_masks(&a);
    let simple = annotations_are_the_masks(&s);
    assert_eq!(coco["info"]["people"], "detailed");
    assert!(simple["info"].get("people").is_none());
    // The same vehicles (by their 3D poses), different people.
    let poses = |c: &Value, cat: u64| -> BTreeSet<String> {
        c["annotations"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|x| x["category_id"] == cat)
            .map(|x| x["pose"].to_string())
            .collect()
    };
    assert!(!poses(&coco, 1).is_empty());
    assert_eq!(poses(&coco, 1), poses(&simple, 1));
    let people = poses(&coco, 2);
    assert!(!people.is_empty());
    assert_ne!(people, poses(&simple, 2));
    let o = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .args(["synth", "--scenes", "1", "--people", "detailed", "--out"])
        .arg(dir.path().join("x"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("street styles only"));
}

/// The parking scenario in the street styles (a car park's aisle): annotated exactly, the
/// slot recorded per scene with a vehicle parked on each side of it and no annotated object
/// on it (by the 3D poses), and `eval ground` over the instance masks scores every slot.
#[test]
fn street_parking_scenes_leave_the_slot_free_between_two_cars() {
    use fisheyedet::geometry::ground::{inside, rectangle};
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("p");
    synth_with(
        &out,
        "12",
        ["640", "483"],
        &["--style", "sunny,dusk,random", "--scenario", "parking"],
    );
    let coco = annotations_are_the_masks(&out);
    let slots = coco["info"]["slots"].as_array().unwrap();
    assert_eq!(slots.len(), 3, "{slots:?}");
    // Points along a rectangle's edges, 0.02 m in from them (touching is not overlapping).
    let edge_points = |r: &[[f64; 2]; 4]| -> Vec<[f64; 2]> {
        let c = [0, 1].map(|k| r.iter().map(|p| p[k]).sum::<f64>() / 4.0);
        let mut pts = vec![c];
        for i in 0..4 {
            let (a, b) = (r[i], r[(i + 1) % 4]);
            for t in 0..10 {
                let t = t as f64 / 10.0;
                let p = [0, 1].map(|k| a[k] + t * (b[k] - a[k]));
                let d = [p[0] - c[0], p[1] - c[1]];
                let n = d[0].hypot(d[1]).max(1e-9);
                pts.push([p[0] - 0.02 * d[0] / n, p[1] - 0.02 * d[1] / n]);
            }
        }
        pts
    };
    for slot in slots {
        let corners: [[f64; 2]; 4] = serde_json::from_value(slot["corners"].clone()).unwrap();
        let scene = slot["scene"].as_u64().unwrap();
        let images: BTreeSet<u64> = coco["images"]
            .as_array()
            .unwrap()
            .iter()
            .filter(|i| i["scene"].as_u64() == Some(scene))
            .map(|i| i["id"].as_u64().unwrap())
            .collect();
        let mut flanking = BTreeSet::new();
        for a in coco["annotations"].as_array().unwrap() {
            if !images.contains(&a["image_id"].as_u64().unwrap()) {
                continue;
            }
            let (c, size) = (&a["pose"]["centre"], &a["pose"]["size"]);
            let f = |v: &Value, k: usize| v[k].as_f64().unwrap();
            let yaw = a["pose"]["yaw_deg"].as_f64().unwrap().to_radians();
            let foot = rectangle([f(c, 0), f(c, 1)], f(size, 0), f(size, 1), yaw);
            let overlaps = edge_points(&foot).iter().any(|p| inside(*p, &corners))
                || edge_points(&corners).iter().any(|p| inside(*p, &foot));
            assert!(
                !overlaps,
                "scene {scene}: {a} stands in the slot {corners:?}"
            );
            // Objects 1 and 2 are the cars beside the slot: vehicles, on its side of the car.
            if a["object_id"].as_u64().unwrap() <= 2 {
                assert_eq!(a["category_id"], 1, "{a}");
                assert!(f(c, 1) * corners[0][1] > 0.0, "{a}");
                flanking.insert(a["object_id"].as_u64().unwrap());
            }
        }
        assert_eq!(
            flanking.len(),
            2,
            "scene {scene}: both flanking cars are seen"
        );
    }
    let o = Command::new(env!("CARGO_BIN_EXE_fisheyedet"))
        .args(["eval", "ground", "--json", "--ground-truth-masks", "--data"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let ground: Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(ground["parking"]["scenes"], 3);
    assert!(
        ground["parking"]["mean_occupied_share"].as_f64().unwrap() < 0.1,
        "{}",
        ground["parking"]
    );
}

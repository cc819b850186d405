//! The fixture graphs through the real ONNX Runtime → decode → NMS → mapping path, compared with
//! detections derived by hand and with the independent Python reference decoder
//! (tests/fixtures/make_fixtures.py, shapely NMS).

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use common::{fixture, read};
use fisheyedet::engine::contract::Representation;
use fisheyedet::engine::detection::{Detection, MaskFormat, Segmentation};
use fisheyedet::engine::model::{Model, SessionOptions};
use fisheyedet::engine::options::DetectOptions;
use fisheyedet::engine::pipeline::Pipeline;
use fisheyedet::engine::preprocess::{DEFAULT_LIMITS, decode_image};
use fisheyedet::geometry::mask::Rle;
use serde_json::Value;

const REPS: [&str; 4] = ["box", "oriented_box", "ellipse", "polygon"];

fn detector(rep: &str) -> Pipeline {
    let model = Model::load(
        fixture(&format!("{rep}.onnx")),
        &SessionOptions {
            intra_threads: 1,
            ..Default::default()
        },
    )
    .unwrap_or_else(|e| panic!("{rep}: {e}"));
    Pipeline::new(model)
}

fn images() -> Vec<image::RgbImage> {
    ["black.png", "white.png"]
        .iter()
        .map(|n| decode_image(&read(&fixture(n)), DEFAULT_LIMITS).unwrap())
        .collect()
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

fn assert_matches_reference(rep: &str, got: &Detection, want: &Value) {
    assert_eq!(
        got.class_id as u64,
        want["class_id"].as_u64().unwrap(),
        "{rep}"
    );
    assert_eq!(got.class, want["class"].as_str().unwrap());
    assert!(
        close(got.score as f64, num(&want["score"]), 1e-5),
        "{rep} score {} vs {}",
        got.score,
        want["score"]
    );
    for (g, w) in got.bbox.iter().zip(want["bbox"].as_array().unwrap()) {
        assert!(
            close(*g, num(w), 2e-3),
            "{rep} bbox {:?} vs {}",
            got.bbox,
            want["bbox"]
        );
    }
    match rep {
        "box" => {
            assert!(got.oriented_box.is_none() && got.ellipse.is_none() && got.polygon.is_none())
        }
        "oriented_box" => {
            let o = got.oriented_box.as_ref().expect("oriented box");
            for (g, w) in o
                .corners
                .iter()
                .zip(want["oriented_box"]["corners"].as_array().unwrap())
            {
                assert!(
                    close(g[0], num(&w[0]), 2e-3) && close(g[1], num(&w[1]), 2e-3),
                    "{rep} {o:?}"
                );
            }
            // w·h is the parallelogram's exact area (documented in detection.rs).
            assert!(
                close(o.w * o.h, num(&want["oriented_box"]["area"]), 0.05),
                "{o:?}"
            );
        }
        "ellipse" => {
            let e = got.ellipse.as_ref().expect("ellipse");
            let w = &want["ellipse"];
            for (g, k) in [(e.cx, "cx"), (e.cy, "cy"), (e.a, "a"), (e.b, "b")] {
                assert!(close(g, num(&w[k]), 2e-3), "{rep} {k}: {e:?} vs {w}");
            }
            // Axis directions agree modulo 180°.
            let d = (e.angle_deg - num(&w["angle_deg"])).rem_euclid(180.0);
            assert!(d.min(180.0 - d) < 1e-2, "{e:?} vs {w}");
        }
        "polygon" => {
            let p = got.polygon.as_ref().expect("polygon");
            let wp = want["polygon"].as_array().unwrap();
            assert_eq!(p.len(), wp.len());
            assert_eq!(p.len(), 12);
            for (g, w) in p.iter().zip(wp) {
                assert!(
                    close(g[0], num(&w[0]), 2e-3) && close(g[1], num(&w[1]), 2e-3),
                    "{rep}"
                );
            }
        }
        _ => unreachable!(),
    }
}

#[test]
fn all_representations_match_the_python_reference_in_one_batch() {
    for rep in REPS {
        let mut det = detector(rep);
        let expected: Value =
            serde_json::from_slice(&read(&fixture(&format!("expected/{rep}.json")))).unwrap();
        // Both images in one batch: results must come back to the right image.
        let (res, _) = det.detect(&images(), &DetectOptions::default()).unwrap();
        assert_eq!(res.len(), 2);
        for (r, name) in res.iter().zip(["black", "white"]) {
            assert_eq!((r.width, r.height), (192, 96));
            let want = expected[name].as_array().unwrap();
            assert_eq!(
                r.detections.len(),
                want.len(),
                "{rep}/{name}: {:#?}",
                r.detections
            );
            for (g, w) in r.detections.iter().zip(want) {
                assert_matches_reference(rep, g, w);
            }
        }
    }
}

/// The sigmoid used by the contract, for hand-derived expectations.
fn sig(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

#[test]
fn box_fixture_hand_derived() {
    let mut det = detector("box");
    assert_eq!(det.model.spec.representation, Representation::Box);
    let (res, _) = det.detect(&images(), &DetectOptions::default()).unwrap();
    let (black, white) = (&res[0].detections, &res[1].detections);
    // Object A: cell (3, 2) at stride 8, anchor 12x10, tx = 2, tw = ln 2, th = ln 1.5;
    // score σ(2)·softmax([2, 0])₀; the image is the 96x64 input stretched x2, x1.5.
    let x = (sig(2.0) + 3.0) * 8.0;
    let y = 2.5 * 8.0;
    let a = black
        .iter()
        .find(|d| d.class == "vehicle" && close(d.score as f64, sig(2.0) * sig(2.0), 1e-6))
        .expect("A");
    let want = [
        (x - 12.0) * 2.0,
        (y - 7.5) * 1.5,
        (x + 12.0) * 2.0,
        (y + 7.5) * 1.5,
    ];
    for (g, w) in a.bbox.iter().zip(want) {
        assert!(close(*g, w, 1e-3), "{:?} vs {want:?}", a.bbox);
    }
    // A-dup (score σ(1)·σ(2)) is suppressed by A; A-ped (same box, other class) is kept.
    assert!(
        !black
            .iter()
            .any(|d| close(d.score as f64, sig(1.0) * sig(2.0), 1e-6))
    );
    let ped = black
        .iter()
        .find(|d| d.class == "pedestrian" && close(d.score as f64, sig(1.5) * sig(2.0), 1e-6))
        .expect("A-ped");
    for (g, w) in ped.bbox.iter().zip(want) {
        assert!(close(*g, w, 1e-3));
    }
    // The low-score object never appears; the gated one only in the white image.
    assert!(!black.iter().chain(white).any(|d| d.score < 0.25));
    assert_eq!(white.len(), black.len() + 1);
    let gated = &white[0];
    assert!(close(
        gated.score as f64,
        sig(10.0) * (3f64.exp() / (3f64.exp() + 1.0)),
        1e-5
    ));
    assert!(close(gated.bbox[0], (72.0 - 12.0) * 2.0, 1e-3));
    // The edge object is clipped to the image.
    let edge = black
        .iter()
        .find(|d| d.bbox[2] == 192.0)
        .expect("edge object");
    assert_eq!(edge.bbox[3], 96.0);
    // Sorted best first.
    assert!(white.windows(2).all(|w| w[0].score >= w[1].score));
}

#[test]
fn options_change_what_comes_out() {
    let mut det = detector("polygon");
    let imgs = images();
    let strict = DetectOptions {
        score_threshold: 0.8,
        ..Default::default()
    };
    let (res, _) = det.detect(&imgs[..1], &strict).unwrap();
    assert!(res[0].detections.iter().all(|d| d.score >= 0.8));
    assert_eq!(res[0].detections.len(), 1);
    // IoU threshold 0.95: the duplicate of A is no longer suppressed.
    let mut loose = DetectOptions::default();
    loose.nms.iou_threshold = 0.95;
    let (res, _) = det.detect(&imgs[..1], &loose).unwrap();
    assert_eq!(res[0].detections.len(), 5);
    let mut one = DetectOptions::default();
    one.nms.max_detections = 1;
    let (res, _) = det.detect(&imgs[..1], &one).unwrap();
    assert_eq!(res[0].detections.len(), 1);
    let bad = DetectOptions {
        score_threshold: 1.5,
        ..DetectOptions::default()
    };
    assert_eq!(
        det.detect(&imgs, &bad).unwrap_err().code(),
        "invalid_parameter"
    );
}

#[test]
fn masks_are_rle_and_polygons_of_the_same_shape() {
    for rep in REPS {
        let mut det = detector(rep);
        let opts = DetectOptions {
            masks: MaskFormat::Rle,
            ..Default::default()
        };
        let (res, _) = det.detect(&images()[1..], &opts).unwrap();
        for d in &res[0].detections {
            let Some(Segmentation::Rle(rle)) = &d.segmentation else {
                panic!("{rep}: no RLE")
            };
            assert_eq!(rle.size, [96, 192]);
            let rle = Rle::from_coco(rle).unwrap();
            let bitmap = rle.to_bitmap();
            // Every set pixel lies inside the (clipped) bbox.
            for (i, set) in bitmap.iter().enumerate() {
                if *set {
                    let (x, y) = ((i % 192) as f64 + 0.5, (i / 192) as f64 + 0.5);
                    assert!(
                        x >= d.bbox[0] && x <= d.bbox[2] && y >= d.bbox[1] && y <= d.bbox[3],
                        "{rep}"
                    );
                }
            }
            assert!(rle.area() > 50, "{rep}: area {}", rle.area());
        }
        let opts = DetectOptions {
            masks: MaskFormat::Polygon,
            ..Default::default()
        };
        let (res, _) = det.detect(&images()[1..], &opts).unwrap();
        for d in &res[0].detections {
            let Some(Segmentation::Polygon(p)) = &d.segmentation else {
                panic!("{rep}: no polygon")
            };
            assert_eq!(p.len(), 1);
            assert!(p[0].len() >= 8 && p[0].len() % 2 == 0);
        }
    }
}

#[test]
fn contract_violations_are_rejected_at_load_with_the_problem_named() {
    let cases = [
        (
            "bad_no_metadata.onnx",
            "missing the 'fisheyedet' metadata property",
        ),
        ("bad_anchor_sets.onnx", "2 anchor sets for 3 strides"),
        ("bad_channels.onnx", "contract needs [N, 38, 8, 12]"),
        ("bad_fixed_batch.onnx", "fixed batch size 1"),
        ("bad_output_name.onnx", "metadata names output \"head_s8\""),
        ("bad_not_onnx.onnx", "ONNX Runtime could not load it"),
        ("does_not_exist.onnx", "no such file"),
    ];
    for (file, needle) in cases {
        let err = Model::load(fixture(file), &SessionOptions::default())
            .err()
            .unwrap_or_else(|| panic!("{file} loaded"));
        assert_eq!(err.code(), "invalid_model", "{file}: {err}");
        let msg = err.to_string();
        assert!(msg.contains(needle) && msg.contains(file), "{file}: {msg}");
    }
}

#[test]
fn outputs_whose_runtime_shape_breaks_the_contract_fail_the_run_not_the_process() {
    // Symbolic output dims pass the load check; the real shape is caught after the run.
    let model = Model::load(
        fixture("bad_runtime_shape.onnx"),
        &SessionOptions::default(),
    )
    .unwrap();
    let mut det = Pipeline::new(model);
    let err = det
        .detect(&images(), &DetectOptions::default())
        .unwrap_err();
    assert_eq!(err.code(), "inference_failed");
    assert!(
        err.to_string()
            .contains("has shape [2, 14, 8, 12], the contract says [2, 38, 8, 12]"),
        "{err}"
    );
}

#[test]
fn bundled_models_load_and_run() {
    // A held-out synthetic frame (synth seed 4242, scene 3, FV), never seen in training.
    let img = decode_image(&read(&fixture("synth_fv_1280x966.jpg")), DEFAULT_LIMITS).unwrap();
    for (file, rep, input) in [
        ("box.onnx", Representation::Box, (352, 256)),
        ("oriented_box.onnx", Representation::OrientedBox, (352, 256)),
        ("ellipse.onnx", Representation::Ellipse, (352, 256)),
        ("polygon24.onnx", Representation::Polygon, (416, 320)),
    ] {
        let model = Model::load(
            common::root().join("models").join(file),
            &SessionOptions::default(),
        )
        .unwrap();
        assert_eq!(model.spec.representation, rep);
        assert_eq!((model.spec.input.width, model.spec.input.height), input);
        let mut det = Pipeline::new(model);
        let (res, _) = det
            .detect(&[img.clone(), img.clone()], &DetectOptions::default())
            .unwrap();
        assert_eq!(
            res[0], res[1],
            "{file}: the same image twice in a batch gives the same detections"
        );
        assert!(
            !res[0].detections.is_empty(),
            "{file}: the trained graph finds the objects of a synthetic frame"
        );
    }
}

#[test]
fn the_contract_read_from_the_onnx_bytes_is_the_one_the_session_reads() {
    // TensorRT's profile is built from this before a session exists (engine/providers.rs).
    use fisheyedet::engine::contract::ModelSpec;
    let mut graphs: Vec<std::path::PathBuf> =
        REPS.iter().map(|r| fixture(&format!("{r}.onnx"))).collect();
    graphs.push(common::root().join("models/polygon24.onnx"));
    for g in graphs {
        let from_bytes = ModelSpec::from_onnx_bytes(&read(&g));
        let model = Model::load(&g, &SessionOptions::default()).unwrap();
        assert_eq!(from_bytes.as_ref(), Some(&model.spec), "{}", g.display());
        assert_eq!(
            model.providers,
            [fisheyedet::engine::providers::Provider::Cpu]
        );
    }
    for bad in [
        "bad_no_metadata.onnx",
        "bad_not_onnx.onnx",
        "bad_anchor_sets.onnx",
    ] {
        assert_eq!(
            ModelSpec::from_onnx_bytes(&read(&fixture(bad))),
            None,
            "{bad}"
        );
    }
}

/// Box IoU, written out here so the tiled merge is checked against an independent sum.
fn box_iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = w * h;
    let area = |r: &[f64; 4]| (r[2] - r[0]) * (r[3] - r[1]);
    inter / (area(a) + area(b) - inter)
}

#[test]
fn tiled_detection_maps_each_window_keeps_what_the_rules_keep_and_merges() {
    use fisheyedet::engine::tiles::{
        EDGE_MARGIN_PX, EVIDENCE_IOU, EVIDENCE_SCORE, FRAGMENT_COVER, Tiling, windows,
    };
    // The fixture's outputs do not depend on where the input comes from, so every window
    // reports the black image's objects at the same model pixels: where each lands in the
    // frame follows from the window alone.
    let mut det = detector("box");
    let black = read(&fixture("black.png"));
    let opts = DetectOptions {
        score_threshold: 0.7, // B, A, A-ped; not the edge object (0.68)
        ..Default::default()
    };
    let (whole, _) = det
        .detect_encoded(&[&black], DEFAULT_LIMITS, false, &opts)
        .unwrap();
    let whole = &whole[0].detections;
    assert_eq!(whole.len(), 3);
    // Every whole-frame candidate down to the evidence score (no NMS).
    let mut all = DetectOptions {
        score_threshold: EVIDENCE_SCORE,
        ..Default::default()
    };
    all.nms.iou_threshold = 1.0;
    let (ev, _) = det
        .detect_encoded(&[&black], DEFAULT_LIMITS, false, &all)
        .unwrap();
    let evidence: Vec<(usize, [f64; 4])> = ev[0]
        .detections
        .iter()
        .map(|d| (d.class_id, d.bbox))
        .collect();
    assert_eq!(evidence.len(), 6);
    let inside = |a: &[f64; 4], b: &[f64; 4]| {
        let w = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
        let h = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
        w * h / ((a[2] - a[0]) * (a[3] - a[1]))
    };
    let mut added = 0;
    for t in ["2x2", "3x3", "2x1", "2x3", "4x1"] {
        let tiling: Tiling = t.parse().unwrap();
        let (tiled, timings) = det
            .detect_tiled_encoded(&[&black], DEFAULT_LIMITS, tiling, &opts)
            .unwrap();
        assert_eq!(timings.batch_size, 1);
        // Expected: the whole frame's detections, then each window's (model px = frame px
        // / (2, 1.5) for the whole frame; × window size / (96, 64) + window origin), less
        // those within the margin of an inner edge and those with no whole-frame candidate of
        // their class at box IoU ≥ EVIDENCE_IOU; class-aware greedy NMS at IoU 0.7; then
        // no box lying over FRAGMENT_COVER of its area inside a better one of its class.
        let mut cands: Vec<(usize, f32, [f64; 4])> = Vec::new();
        for (k, w) in windows(192, 96, tiling).into_iter().enumerate() {
            let (sx, sy) = (w.width / 96.0, w.height / 64.0);
            for d in whole {
                let m = [
                    d.bbox[0] / 2.0,
                    d.bbox[1] / 1.5,
                    d.bbox[2] / 2.0,
                    d.bbox[3] / 1.5,
                ];
                let b = [
                    w.x + m[0] * sx,
                    w.y + m[1] * sy,
                    w.x + m[2] * sx,
                    w.y + m[3] * sy,
                ];
                let (mx, my) = (EDGE_MARGIN_PX * sx, EDGE_MARGIN_PX * sy);
                let cut = (w.inner[0] && b[0] <= w.x + mx)
                    || (w.inner[1] && b[1] <= w.y + my)
                    || (w.inner[2] && b[2] >= w.x + w.width - mx)
                    || (w.inner[3] && b[3] >= w.y + w.height - my);
                let seen = k == 0
                    || evidence
                        .iter()
                        .any(|(c, e)| *c == d.class_id && box_iou(&b, e) >= EVIDENCE_IOU);
                if k == 0 {
                    assert!(!cut);
                }
                if !cut && seen {
                    cands.push((d.class_id, d.score, b));
                }
            }
        }
        cands.sort_by(|a, b| b.1.total_cmp(&a.1));
        let mut nms: Vec<(usize, f32, [f64; 4])> = Vec::new();
        for c in cands {
            if !nms.iter().any(|k| k.0 == c.0 && box_iou(&k.2, &c.2) > 0.7) {
                nms.push(c);
            }
        }
        let mut want: Vec<(usize, f32, [f64; 4])> = Vec::new();
        for c in nms {
            if !want
                .iter()
                .any(|k| k.0 == c.0 && inside(&c.2, &k.2) > FRAGMENT_COVER)
            {
                want.push(c);
            }
        }
        let got = &tiled[0].detections;
        added += want.len() - whole.len();
        assert_eq!(got.len(), want.len(), "{t}: {got:#?}\nwant {want:#?}");
        for w in &want {
            assert!(
                got.iter().any(|g| g.class_id == w.0
                    && close(g.score as f64, w.1 as f64, 1e-6)
                    && g.bbox.iter().zip(&w.2).all(|(a, b)| close(*a, *b, 2e-3))),
                "{t}: {w:?} missing from {got:#?}"
            );
        }
        // The whole frame's own detections are all there, unmoved.
        for d in whole {
            assert!(got.iter().any(|g| g.score == d.score
                && g.bbox.iter().zip(&d.bbox).all(|(a, b)| close(*a, *b, 1e-3))));
        }
    }
    assert!(added > 0, "some window adds a detection");
}

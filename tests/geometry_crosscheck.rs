//! Areas and IoU of every representation against shapely (tests/crosscheck/geometry.py), on
//! randomised shapes built from their parameters on both sides independently.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use common::Rng;
use fisheyedet::geometry::iou::{Prepared, iou};
use fisheyedet::geometry::shape::{Shape, Transform, polar_polygon, rotated_rect_corners};
use serde_json::{Value, json};

fn random_shape(kind: &str, rng: &mut Rng, near: [f64; 2]) -> (Shape, Value) {
    let cx = near[0] + rng.uniform(-40.0, 40.0);
    let cy = near[1] + rng.uniform(-40.0, 40.0);
    match kind {
        "box" => {
            let (w, h) = (rng.uniform(2.0, 120.0), rng.uniform(2.0, 120.0));
            let s = Shape::Box {
                x1: cx - w / 2.0,
                y1: cy - h / 2.0,
                x2: cx + w / 2.0,
                y2: cy + h / 2.0,
            };
            (s, json!({"cx": cx, "cy": cy, "w": w, "h": h}))
        }
        "oriented_box" => {
            let (w, h) = (rng.uniform(2.0, 120.0), rng.uniform(2.0, 120.0));
            let angle = rng.uniform(-std::f64::consts::PI, std::f64::consts::PI);
            let s = Shape::Quad(rotated_rect_corners(cx, cy, w, h, angle));
            (
                s,
                json!({"cx": cx, "cy": cy, "w": w, "h": h, "angle": angle}),
            )
        }
        "ellipse" => {
            let (a, b) = (rng.uniform(2.0, 70.0), rng.uniform(2.0, 70.0));
            let angle = rng.uniform(-std::f64::consts::PI, std::f64::consts::PI);
            (
                Shape::Ellipse {
                    cx,
                    cy,
                    a,
                    b,
                    angle,
                },
                json!({"cx": cx, "cy": cy, "a": a, "b": b, "angle": angle}),
            )
        }
        "polygon" => {
            // Star-shaped and (almost always) non-convex: radii vary a lot from ray to ray.
            let rays = [8usize, 12, 24, 36][(rng.next_u64() % 4) as usize];
            let base = rng.uniform(5.0, 60.0);
            let radii: Vec<f64> = (0..rays).map(|_| base * rng.uniform(0.2, 1.5)).collect();
            let s = Shape::Polygon(polar_polygon(cx, cy, radii.iter().copied()));
            (s, json!({"cx": cx, "cy": cy, "radii": radii}))
        }
        _ => unreachable!(),
    }
}

#[test]
fn areas_and_iou_agree_with_shapely() {
    let mut rng = Rng::new(20261213);
    let mut cases = Vec::new();
    let mut disjoint = 0;
    for kind in ["box", "oriented_box", "ellipse", "polygon"] {
        for i in 0..150 {
            // Every 5th pair is far apart (disjoint); a third are seen through an anisotropic
            // resize (a stretch 544×288 → 1280×966 makes rectangles parallelograms).
            let far = i % 5 == 4;
            let (a, pa) = random_shape(kind, &mut rng, [200.0, 150.0]);
            let (b, pb) = random_shape(
                kind,
                &mut rng,
                if far { [900.0, 700.0] } else { [200.0, 150.0] },
            );
            let t = if i % 3 == 0 {
                Transform {
                    sx: 1280.0 / 544.0,
                    sy: 966.0 / 288.0,
                    ox: 3.0,
                    oy: -7.5,
                }
            } else {
                Transform::IDENTITY
            };
            let (ta, tb) = (a.transformed(&t), b.transformed(&t));
            let (qa, qb) = (Prepared::new(&ta), Prepared::new(&tb));
            let v = iou(&qa, &qb);
            if far {
                assert_eq!(v, 0.0, "{kind} case {i}: far-apart shapes must have IoU 0");
                disjoint += 1;
            }
            cases.push(json!({
                "kind": kind,
                "a": pa, "b": pb,
                "transform": [t.sx, t.sy, t.ox, t.oy],
                "outline_a": qa.outline(), "outline_b": qb.outline(),
                "area_a": qa.area, "area_b": qb.area, "iou": v,
            }));
        }
    }
    assert!(disjoint >= 100);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("cases.json");
    std::fs::write(&path, serde_json::to_vec(&cases).unwrap()).unwrap();
    let out = common::run_python("geometry.py", &[&path]);
    assert!(out.contains("geometry: 600 cases agree"), "{out}");
    eprintln!("{out}");
}

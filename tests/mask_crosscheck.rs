//! Instance masks against pycocotools and shapely (tests/crosscheck/masks.py): the RLE string
//! decodes with pycocotools to exactly the pixels whose centres shapely finds inside the
//! outline, its area matches, and pycocotools re-encodes that mask to the same bytes.

#![allow(clippy::unwrap_used)] // test code: a panic is a failed test

mod common;

use common::Rng;
use fisheyedet::geometry::mask::{Rle, rasterize};
use fisheyedet::geometry::shape::{Shape, polar_polygon, rotated_rect_corners};
use serde_json::json;

#[test]
fn rle_masks_agree_with_pycocotools_and_shapely() {
    let mut rng = Rng::new(7);
    let mut cases = Vec::new();
    for i in 0..240 {
        // Odd sizes catch row/column mix-ups; shapes hang off every edge.
        let (w, h) = if i % 40 == 0 {
            (1280u32, 966u32)
        } else {
            (97, 61)
        };
        let (cx, cy) = (
            rng.uniform(-10.0, w as f64 + 10.0),
            rng.uniform(-10.0, h as f64 + 10.0),
        );
        let size = rng.uniform(0.3, 0.6) * w.min(h) as f64;
        let shape = match i % 4 {
            0 => Shape::Box {
                x1: cx - size,
                y1: cy - size / 2.0,
                x2: cx + size,
                y2: cy + size / 2.0,
            },
            1 => Shape::Quad(rotated_rect_corners(
                cx,
                cy,
                size,
                size / 3.0,
                rng.uniform(-3.2, 3.2),
            )),
            2 => Shape::Ellipse {
                cx,
                cy,
                a: size,
                b: size / 2.5,
                angle: rng.uniform(-3.2, 3.2),
            },
            _ => {
                let radii: Vec<f64> = (0..24).map(|_| size * rng.uniform(0.2, 1.0)).collect();
                Shape::Polygon(polar_polygon(cx, cy, radii.into_iter()))
            }
        };
        let outline = shape.outline();
        let rle = rasterize(&outline, w, h);
        // The string form round-trips in Rust too.
        assert_eq!(Rle::from_coco(&rle.to_coco()).unwrap(), rle, "case {i}");
        cases.push(json!({"outline": outline, "rle": rle.to_coco(), "area": rle.area()}));
    }
    // Degenerate masks: empty, outside the image, the whole image.
    for outline in [
        vec![],
        vec![[-50.0, -50.0], [-40.0, -50.0], [-40.0, -40.0]],
        vec![[-1.0, -1.0], [98.0, -1.0], [98.0, 62.0], [-1.0, 62.0]],
    ] {
        let rle = rasterize(&outline, 97, 61);
        cases.push(json!({"outline": outline, "rle": rle.to_coco(), "area": rle.area()}));
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("masks.json");
    std::fs::write(&path, serde_json::to_vec(&cases).unwrap()).unwrap();
    let out = common::run_python("masks.py", &[&path]);
    assert!(out.contains("masks: 243 masks agree"), "{out}");
    eprintln!("{out}");
}

//! The paper's Table II: per-class AP at IoU 0.5 and their mean, for one set of predictions of one
//! representation, scored three ways:
//!
//! - `rep_vs_rep`: the prediction's own shape against the ground truth fitted in the same
//!   representation ([`crate::fit`], image pixels; polygons with the prediction's ray count), by
//!   exact geometric IoU;
//! - `rep_vs_instance`: the prediction rasterised at the image's resolution (its `segmentation`)
//!   against the instance mask, by mask IoU (COCO's `segm`);
//! - `bbox`: the prediction's axis box against the mask's box (COCO's `bbox`; the paper's
//!   "representation vs representation" for polygons, which it scores by their boxes).
//!
//! each with VOC all-point and COCO 101-point AP ([`super::ap`]).

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;
use serde_json::{Value, json};

use super::ap::{ImageCase, Interpolation, average_precision};
use crate::dataset::{Dataset, rle_bbox, segmentation_mask};
use crate::fit::{Fits, Instance};
use crate::mask::{Rle, rasterize};
use crate::shape::{Shape, rotated_rect_corners};

/// The paper's Table II (mAP@0.5; its own data): (representation, rep-vs-rep [vehicle,
/// pedestrian, mean], rep-vs-instance [vehicle, pedestrian, mean]).
#[allow(clippy::approx_constant)] // 0.3010 is the paper's AP, not log10(2)
pub const PAPER_TABLE_II: [(&str, [f64; 3], [f64; 3]); 4] = [
    ("box", [0.6627, 0.3157, 0.4892], [0.5132, 0.3150, 0.4141]),
    (
        "oriented_box",
        [0.6548, 0.3010, 0.4779],
        [0.5234, 0.3185, 0.4210],
    ),
    (
        "ellipse",
        [0.6601, 0.2900, 0.4751],
        [0.5290, 0.2889, 0.4090],
    ),
    (
        "polygon24",
        [0.6624, 0.3140, 0.4882],
        [0.6761, 0.3155, 0.4958],
    ),
];

pub const IOU_THRESHOLD: f64 = 0.5;
/// COCOeval's maxDets for AP.
pub const MAX_DETS: usize = 100;

const INTERPOLATIONS: [(Interpolation, &str); 2] = [
    (Interpolation::VocAllPoint, "voc_all_point"),
    (Interpolation::Coco101, "coco_101_point"),
];

/// One prediction in image pixels.
#[derive(Debug, Clone)]
pub struct Prediction {
    pub image_id: u64,
    pub category_id: u64,
    pub score: f32,
    /// [x1, y1, x2, y2].
    pub bbox: [f64; 4],
    pub shape: Shape,
    pub mask: Rle,
}

#[derive(Debug, Clone, Serialize)]
pub struct ApRow {
    /// Category name → AP (categories without ground truth are absent).
    pub per_category: BTreeMap<String, f64>,
    /// Mean over the categories present.
    pub mean: f64,
}

#[derive(Debug, Clone, Serialize)]
pub struct DetectionReport {
    /// box, oriented_box, ellipse or polygonR.
    pub representation: String,
    pub images: usize,
    pub instances: usize,
    pub predictions: usize,
    pub iou_threshold: f64,
    /// metric (rep_vs_rep, rep_vs_instance, bbox) → interpolation (voc_all_point,
    /// coco_101_point) → APs.
    pub ap: BTreeMap<String, BTreeMap<String, ApRow>>,
}

/// The representation name of a shape (polygons by ray count).
pub fn representation_of(s: &Shape) -> String {
    match s {
        Shape::Box { .. } => "box".into(),
        Shape::Quad(_) => "oriented_box".into(),
        Shape::Ellipse { .. } => "ellipse".into(),
        Shape::Polygon(p) => format!("polygon{}", p.len()),
    }
}

fn gt_shape(f: &Fits, rep: &str) -> Shape {
    match rep {
        "box" => f.box_shape(),
        "oriented_box" => f.oriented_box_shape(),
        "ellipse" => f.ellipse_shape(),
        _ => f
            .polygons
            .first()
            .map(Fits::polygon_shape)
            .unwrap_or_else(|| f.box_shape()),
    }
}

fn box_iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let union = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

fn overlaps(a: &[f64; 4], b: &[f64; 4]) -> bool {
    a[0] < b[2] && b[0] < a[2] && a[1] < b[3] && b[1] < a[3]
}

/// Scores `preds` against every instance of `ds`.
pub fn evaluate(ds: &Dataset, preds: &[Prediction]) -> Result<DetectionReport, String> {
    let rep = match preds.first() {
        Some(p) => representation_of(&p.shape),
        None => "box".into(),
    };
    if let Some(p) = preds.iter().find(|p| representation_of(&p.shape) != rep) {
        return Err(format!(
            "predictions mix representations: {rep} and {}",
            representation_of(&p.shape)
        ));
    }
    let rays: Vec<usize> = rep
        .strip_prefix("polygon")
        .and_then(|r| r.parse().ok())
        .into_iter()
        .collect();
    // Ground truth per annotation: mask, its box, and the fitted shape.
    struct Gt<'a> {
        image_id: u64,
        category_id: u64,
        crowd: bool,
        mask: &'a Rle,
        area: u64,
        bbox: [f64; 4],
        shape: Shape,
    }
    let gts: Vec<Gt> = {
        use rayon::prelude::*;
        ds.annotations
            .par_iter()
            .filter_map(|a| {
                let inst = Instance::from_rle(&a.mask)?;
                let b = rle_bbox(&a.mask);
                Some(Gt {
                    image_id: a.image_id,
                    category_id: a.category_id,
                    crowd: a.iscrowd,
                    mask: &a.mask,
                    area: a.mask.area(),
                    bbox: [
                        b[0] as f64,
                        b[1] as f64,
                        (b[0] + b[2]) as f64,
                        (b[1] + b[3]) as f64,
                    ],
                    shape: gt_shape(&inst.fit(1.0, 1.0, &rays), &rep),
                })
            })
            .collect()
    };
    let mut gt_by_image: BTreeMap<(u64, u64), Vec<&Gt>> = BTreeMap::new();
    for g in &gts {
        gt_by_image
            .entry((g.image_id, g.category_id))
            .or_default()
            .push(g);
    }
    let mut pred_by_image: BTreeMap<(u64, u64), Vec<&Prediction>> = BTreeMap::new();
    for p in preds {
        pred_by_image
            .entry((p.image_id, p.category_id))
            .or_default()
            .push(p);
    }
    // `pa`: the prediction's mask area, counted once per prediction rather than per pair.
    let iou = |metric: usize, p: &Prediction, pa: f64, g: &Gt| -> f64 {
        match metric {
            0 if overlaps(&p.shape.envelope(), &g.shape.envelope()) => {
                crate::iou::shape_iou(&p.shape, &g.shape)
            }
            1 if overlaps(&p.bbox, &g.bbox) => {
                let inter = p.mask.intersection_area(g.mask) as f64;
                // COCO: a crowd region's IoU is inter / area(det).
                let union = if g.crowd {
                    pa
                } else {
                    pa + g.area as f64 - inter
                };
                if union > 0.0 { inter / union } else { 0.0 }
            }
            2 => box_iou(&p.bbox, &g.bbox),
            _ => 0.0,
        }
    };
    let mut ap: BTreeMap<String, BTreeMap<String, ApRow>> = BTreeMap::new();
    for (mi, metric) in ["rep_vs_rep", "rep_vs_instance", "bbox"].iter().enumerate() {
        let mut per: BTreeMap<&str, BTreeMap<String, f64>> = BTreeMap::new();
        for (cat, cat_name) in &ds.categories {
            let cases: Vec<ImageCase> = {
                use rayon::prelude::*;
                ds.images
                    .par_iter()
                    .map(|img| {
                        let g = gt_by_image.get(&(img.id, *cat)).map_or(&[][..], |v| &v[..]);
                        let d = pred_by_image
                            .get(&(img.id, *cat))
                            .map_or(&[][..], |v| &v[..]);
                        ImageCase {
                            scores: d.iter().map(|p| p.score).collect(),
                            crowd: g.iter().map(|g| g.crowd).collect(),
                            ious: d
                                .iter()
                                .map(|p| {
                                    let pa = p.mask.area() as f64;
                                    g.iter().map(|g| iou(mi, p, pa, g)).collect()
                                })
                                .collect(),
                        }
                    })
                    .collect()
            };
            for (interp, name) in INTERPOLATIONS {
                if let Some(v) = average_precision(&cases, IOU_THRESHOLD, interp, MAX_DETS) {
                    per.entry(name).or_default().insert(cat_name.clone(), v);
                }
            }
        }
        let rows = INTERPOLATIONS
            .iter()
            .map(|(_, name)| {
                let per_category = per.remove(name).unwrap_or_default();
                let mean = if per_category.is_empty() {
                    0.0
                } else {
                    per_category.values().sum::<f64>() / per_category.len() as f64
                };
                (name.to_string(), ApRow { per_category, mean })
            })
            .collect();
        ap.insert(metric.to_string(), rows);
    }
    Ok(DetectionReport {
        representation: rep,
        images: ds.images.len(),
        instances: gts.len(),
        predictions: preds.len(),
        iou_threshold: IOU_THRESHOLD,
        ap,
    })
}

/// Reads COCO results JSON: a list of {image_id, category_id, score, bbox [x, y, w, h] and/or
/// segmentation}, optionally with fisheyedet's shape fields (`oriented_box.corners`, `ellipse`,
/// `polygon`) that give the representation; without them the representation is the box.
pub fn load_predictions(path: &Path, ds: &Dataset) -> Result<Vec<Prediction>, String> {
    let text = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let v: Value = serde_json::from_slice(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let list = v.as_array().ok_or(format!(
        "{}: COCO results must be a JSON list",
        path.display()
    ))?;
    let sizes: BTreeMap<u64, (u32, u32)> = ds
        .images
        .iter()
        .map(|i| (i.id, (i.width, i.height)))
        .collect();
    list.iter()
        .enumerate()
        .map(|(k, r)| {
            parse_result(r, &sizes).map_err(|e| format!("{}: result {k}: {e}", path.display()))
        })
        .collect()
}

fn parse_result(r: &Value, sizes: &BTreeMap<u64, (u32, u32)>) -> Result<Prediction, String> {
    let image_id = r["image_id"].as_u64().ok_or("no integer image_id")?;
    let &(w, h) = sizes
        .get(&image_id)
        .ok_or(format!("image_id {image_id} is not in the dataset"))?;
    let category_id = r["category_id"].as_u64().ok_or("no integer category_id")?;
    let score = r["score"].as_f64().ok_or("no score")? as f32;
    let pt = |v: &Value| -> Option<[f64; 2]> { Some([v.get(0)?.as_f64()?, v.get(1)?.as_f64()?]) };
    let bbox = match r.get("bbox").and_then(Value::as_array) {
        Some(b) if b.len() == 4 => {
            let b: Vec<f64> = b
                .iter()
                .map(Value::as_f64)
                .collect::<Option<_>>()
                .ok_or("bbox has a non-number")?;
            Some([b[0], b[1], b[0] + b[2], b[1] + b[3]])
        }
        Some(_) => return Err("bbox must be [x, y, w, h]".into()),
        None => None,
    };
    let shape = if let Some(p) = r.get("polygon") {
        let pts: Vec<[f64; 2]> = p
            .as_array()
            .ok_or("polygon must be [[x, y], …]")?
            .iter()
            .map(pt)
            .collect::<Option<_>>()
            .ok_or("polygon must be [[x, y], …]")?;
        if pts.len() < 3 {
            return Err("polygon needs ≥ 3 vertices".into());
        }
        Some(Shape::Polygon(pts))
    } else if let Some(e) = r.get("ellipse") {
        let f = |k: &str| e[k].as_f64().ok_or(format!("ellipse has no number `{k}`"));
        Some(Shape::Ellipse {
            cx: f("cx")?,
            cy: f("cy")?,
            a: f("a")?,
            b: f("b")?,
            angle: f("angle_deg")?.to_radians(),
        })
    } else if let Some(o) = r.get("oriented_box") {
        if let Some(c) = o.get("corners") {
            let c: Vec<[f64; 2]> = c
                .as_array()
                .and_then(|c| c.iter().map(pt).collect::<Option<Vec<_>>>())
                .filter(|c| c.len() == 4)
                .ok_or("oriented_box.corners must be four [x, y]")?;
            Some(Shape::Quad([c[0], c[1], c[2], c[3]]))
        } else {
            let f = |k: &str| {
                o[k].as_f64()
                    .ok_or(format!("oriented_box has no number `{k}`"))
            };
            Some(Shape::Quad(rotated_rect_corners(
                f("cx")?,
                f("cy")?,
                f("w")?,
                f("h")?,
                f("angle_deg")?.to_radians(),
            )))
        }
    } else {
        None
    };
    let mask = match r.get("segmentation") {
        Some(s) => Some(segmentation_mask(s, w, h)?),
        None => None,
    };
    let bbox = match (bbox, &shape, &mask) {
        (Some(b), _, _) => b,
        (None, Some(s), _) => s.envelope(),
        (None, None, Some(m)) => {
            let b = rle_bbox(m);
            [
                b[0] as f64,
                b[1] as f64,
                (b[0] + b[2]) as f64,
                (b[1] + b[3]) as f64,
            ]
        }
        (None, None, None) => return Err("needs a bbox, a segmentation or a shape".into()),
    };
    let shape = shape.unwrap_or(Shape::Box {
        x1: bbox[0],
        y1: bbox[1],
        x2: bbox[2],
        y2: bbox[3],
    });
    if !shape.is_finite() {
        return Err("shape has a non-finite coordinate".into());
    }
    let mask = mask.unwrap_or_else(|| rasterize(&shape.outline(), w, h));
    Ok(Prediction {
        image_id,
        category_id,
        score,
        bbox,
        shape,
        mask,
    })
}

/// Predictions as COCO results JSON (bbox [x, y, w, h], RLE segmentation) with the shape fields
/// that `load_predictions` reads back.
pub fn to_results(preds: &[Prediction]) -> Value {
    Value::Array(
        preds
            .iter()
            .map(|p| {
                let b = p.bbox;
                let mut v = json!({
                    "image_id": p.image_id, "category_id": p.category_id, "score": p.score,
                    "bbox": [b[0], b[1], b[2] - b[0], b[3] - b[1]],
                    "segmentation": p.mask.to_coco(),
                });
                match &p.shape {
                    Shape::Box { .. } => {}
                    Shape::Quad(c) => v["oriented_box"] = json!({"corners": c}),
                    Shape::Ellipse { cx, cy, a, b, angle } => {
                        v["ellipse"] = json!({"cx": cx, "cy": cy, "a": a, "b": b, "angle_deg": angle.to_degrees()})
                    }
                    Shape::Polygon(pts) => v["polygon"] = json!(pts),
                }
                v
            })
            .collect(),
    )
}

/// Runs a model over every image of the dataset (batches of `batch`) and keeps, per image, the
/// `max_dets` best detections above `score_threshold` after NMS at `iou_threshold`.
pub fn predict(
    ds: &Dataset,
    model: &Path,
    score_threshold: f32,
    iou_threshold: f64,
    max_dets: usize,
    progress: bool,
) -> Result<Vec<Prediction>, String> {
    use crate::detection::MaskFormat;
    use crate::detector::{DetectOptions, Detector};
    let m = crate::model::Model::load(
        model,
        &crate::model::SessionOptions {
            intra_threads: 0,
            intra_op_spinning: true,
        },
    )
    .map_err(|e| e.to_string())?;
    let class_to_category: Vec<Option<u64>> =
        m.spec.classes.iter().map(|c| ds.category_id(c)).collect();
    if class_to_category.iter().all(Option::is_none) {
        return Err(format!(
            "none of the model's classes {:?} is a dataset category {:?}",
            m.spec.classes,
            ds.categories.values().collect::<Vec<_>>()
        ));
    }
    let mut detector = Detector::new(m);
    let opts = DetectOptions::with_overrides(
        Some(score_threshold),
        Some(iou_threshold),
        Some(max_dets),
        Some(MaskFormat::Rle),
    );
    let bar = if progress {
        indicatif::ProgressBar::new(ds.images.len() as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    let mut out = Vec::new();
    for chunk in ds.images.chunks(4) {
        let mut imgs = Vec::with_capacity(chunk.len());
        for info in chunk {
            let path = ds.root.join(&info.file_name);
            let bytes = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
            let img = crate::preprocess::decode_image(&bytes, u64::MAX)
                .map_err(|e| format!("{}: {e}", path.display()))?;
            if (img.width(), img.height()) != (info.width, info.height) {
                return Err(format!(
                    "{}: {}x{}, annotations say {}x{}",
                    path.display(),
                    img.width(),
                    img.height(),
                    info.width,
                    info.height
                ));
            }
            imgs.push(img);
        }
        let (results, _) = detector.detect(&imgs, &opts).map_err(|e| e.to_string())?;
        for (info, r) in chunk.iter().zip(results) {
            for d in r.detections {
                let Some(Some(category_id)) = class_to_category.get(d.class_id) else {
                    continue;
                };
                let shape = d.shape();
                let mask = match &d.segmentation {
                    Some(crate::detection::Segmentation::Rle(r)) => Rle::from_coco(r)?,
                    _ => rasterize(&shape.outline(), info.width, info.height),
                };
                out.push(Prediction {
                    image_id: info.id,
                    category_id: *category_id,
                    score: d.score,
                    bbox: d.bbox,
                    shape,
                    mask,
                });
            }
        }
        bar.inc(chunk.len() as u64);
    }
    bar.finish_and_clear();
    Ok(out)
}

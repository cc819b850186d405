//! The paper's Table II: per-class AP at IoU 0.5 and their mean, for one set of predictions of one
//! representation, scored three ways:
//!
//! - `rep_vs_rep`: the prediction's own shape against the ground truth fitted in the same
//!   representation ([`crate::eval::fit`], image pixels; polygons with the prediction's ray count), by
//!   exact geometric IoU;
//! - `rep_vs_instance`: the prediction rasterised at the image's resolution (its `segmentation`)
//!   against the instance mask, by mask IoU (COCO's `segm`);
//! - `bbox`: the prediction's axis box against the mask's box (COCO's `bbox`; the paper's
//!   "representation vs representation" for polygons, which it scores by their boxes).
//!
//! each with VOC all-point and COCO 101-point AP ([`super::ap`]).

use std::collections::BTreeMap;

use serde::Serialize;

use super::ap::{ImageCase, Interpolation, average_precision};
use crate::data::dataset::{Dataset, rle_bbox};
use crate::eval::EvalError;
use crate::eval::fit::{Fits, Instance};
use crate::geometry::iou::box_iou;
use crate::geometry::mask::Rle;
use crate::geometry::shape::Shape;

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
    /// Confident detections that touch no object of their class.
    pub false_alarms: FalseAlarms,
    /// Objects found as a person checking real frames counts them.
    pub found: Found,
}

/// Objects (crowds left out) that a detection of their class, at the service's default score
/// threshold, overlaps with box IoU ≥ `iou`: how issue 23's real-frame check counts "found".
#[derive(Debug, Clone, Serialize)]
pub struct Found {
    pub score_threshold: f32,
    pub iou: f64,
    /// Category name → its objects and how many were found (categories without objects are
    /// absent).
    pub per_category: BTreeMap<String, FoundRow>,
}

#[derive(Debug, Clone, Serialize)]
pub struct FoundRow {
    pub objects: usize,
    pub found: usize,
    /// found / objects.
    pub recall: f64,
    /// The same by the object's box height in image pixels, split at [`FOUND_HEIGHTS`]: how a
    /// graph does on the people of a real 1280×966 frame depends on how tall they are there.
    pub by_height: Vec<HeightRow>,
}

/// Box heights (image pixels) that split [`FoundRow::by_height`] into four rows: under 32,
/// 32–96, 96–256 and from 256 up.
pub const FOUND_HEIGHTS: [f64; 3] = [32.0, 96.0, 256.0];

#[derive(Debug, Clone, Serialize)]
pub struct HeightRow {
    /// Box heights h with min_px ≤ h < max_px (no max_px: no upper bound).
    pub min_px: f64,
    pub max_px: Option<f64>,
    pub objects: usize,
    pub found: usize,
    /// found / objects; none without objects.
    pub recall: Option<f64>,
}

fn height_row(h: f64) -> usize {
    FOUND_HEIGHTS.iter().take_while(|&&e| h >= e).count()
}

/// [`Found`]'s score threshold: what `/detect` returns when the client names none.
pub const FOUND_SCORE: f32 = crate::engine::options::DEFAULT_SCORE_THRESHOLD;

fn found(
    ds: &Dataset,
    gts: &BTreeMap<(u64, u64), Vec<&Gt<'_>>>,
    preds: &BTreeMap<(u64, u64), Vec<&Prediction>>,
) -> Found {
    let mut per_category = BTreeMap::new();
    for (cat, name) in &ds.categories {
        let (mut objects, mut found) = (0, 0);
        let mut rows = [(0usize, 0usize); FOUND_HEIGHTS.len() + 1];
        for ((image_id, _), group) in gts.iter().filter(|((_, c), _)| c == cat) {
            let ps = preds.get(&(*image_id, *cat)).map_or(&[][..], |v| &v[..]);
            for g in group.iter().filter(|g| !g.crowd) {
                let row = &mut rows[height_row(g.bbox[3] - g.bbox[1])];
                objects += 1;
                row.0 += 1;
                if ps
                    .iter()
                    .any(|p| p.score >= FOUND_SCORE && box_iou(&p.bbox, &g.bbox) >= MATCH_IOU)
                {
                    found += 1;
                    row.1 += 1;
                }
            }
        }
        if objects == 0 {
            continue;
        }
        let by_height = rows
            .iter()
            .enumerate()
            .map(|(i, &(objects, found))| HeightRow {
                min_px: if i == 0 { 0.0 } else { FOUND_HEIGHTS[i - 1] },
                max_px: FOUND_HEIGHTS.get(i).copied(),
                objects,
                found,
                recall: (objects > 0).then(|| found as f64 / objects as f64),
            })
            .collect();
        per_category.insert(
            name.clone(),
            FoundRow {
                objects,
                found,
                recall: found as f64 / objects as f64,
                by_height,
            },
        );
    }
    Found {
        score_threshold: FOUND_SCORE,
        iou: MATCH_IOU,
        per_category,
    }
}

/// Detections with score ≥ `score_threshold` whose box overlaps every ground-truth box of
/// their class in their image by less than `iou` (on a set with nothing to detect: every
/// confident detection).
#[derive(Debug, Clone, Serialize)]
pub struct FalseAlarms {
    pub score_threshold: f32,
    pub iou: f64,
    pub count: usize,
    pub per_frame: f64,
}

/// Box IoU at which a detection counts as touching an object, for [`Found`] and
/// [`FalseAlarms`]: issue 23's real-frame check counts "found" at box IoU ≥ 0.3.
pub const MATCH_IOU: f64 = 0.3;
/// [`FalseAlarms`]' score threshold: a confident detection.
pub const FALSE_ALARM_SCORE: f32 = 0.5;

fn false_alarms(
    ds: &Dataset,
    gts: &BTreeMap<(u64, u64), Vec<&Gt<'_>>>,
    preds: &[Prediction],
) -> FalseAlarms {
    let count = preds
        .iter()
        .filter(|p| p.score >= FALSE_ALARM_SCORE)
        .filter(|p| {
            gts.get(&(p.image_id, p.category_id))
                .is_none_or(|group| group.iter().all(|g| box_iou(&p.bbox, &g.bbox) < MATCH_IOU))
        })
        .count();
    FalseAlarms {
        score_threshold: FALSE_ALARM_SCORE,
        iou: MATCH_IOU,
        count,
        per_frame: count as f64 / ds.images.len().max(1) as f64,
    }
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

fn overlaps(a: &[f64; 4], b: &[f64; 4]) -> bool {
    a[0] < b[2] && b[0] < a[2] && a[1] < b[3] && b[1] < a[3]
}

/// One ground-truth instance as the scorings see it: its mask, the mask's box, and the
/// representation fitted to it.
struct Gt<'a> {
    image_id: u64,
    category_id: u64,
    crowd: bool,
    mask: &'a Rle,
    area: u64,
    bbox: [f64; 4],
    shape: Shape,
}

/// The three scorings of Table II.
#[derive(Debug, Clone, Copy)]
enum Metric {
    /// The prediction's shape against the same representation fitted to the mask.
    RepVsRep,
    /// The prediction's mask against the instance mask.
    RepVsInstance,
    /// The axis-aligned boxes.
    Bbox,
}

impl Metric {
    const ALL: [Metric; 3] = [Metric::RepVsRep, Metric::RepVsInstance, Metric::Bbox];

    fn name(self) -> &'static str {
        match self {
            Metric::RepVsRep => "rep_vs_rep",
            Metric::RepVsInstance => "rep_vs_instance",
            Metric::Bbox => "bbox",
        }
    }

    /// `pa`: the prediction's mask area, counted once per prediction rather than per pair.
    fn iou(self, p: &Prediction, pa: f64, g: &Gt) -> f64 {
        match self {
            Metric::RepVsRep if overlaps(&p.shape.envelope(), &g.shape.envelope()) => {
                crate::geometry::iou::shape_iou(&p.shape, &g.shape)
            }
            Metric::RepVsInstance if overlaps(&p.bbox, &g.bbox) => {
                let inter = p.mask.intersection_area(g.mask) as f64;
                // COCO: a crowd region's IoU is inter / area(det).
                let union = if g.crowd {
                    pa
                } else {
                    pa + g.area as f64 - inter
                };
                if union > 0.0 { inter / union } else { 0.0 }
            }
            Metric::Bbox => box_iou(&p.bbox, &g.bbox),
            _ => 0.0,
        }
    }
}

/// The one representation all predictions share.
fn common_representation(preds: &[Prediction]) -> Result<String, EvalError> {
    let rep = match preds.first() {
        Some(p) => representation_of(&p.shape),
        None => "box".into(),
    };
    if let Some(p) = preds.iter().find(|p| representation_of(&p.shape) != rep) {
        return Err(format!(
            "predictions mix representations: {rep} and {}",
            representation_of(&p.shape)
        )
        .into());
    }
    Ok(rep)
}

/// Every annotation with a mask, with `rep` fitted to it.
fn ground_truth<'a>(ds: &'a Dataset, rep: &str) -> Vec<Gt<'a>> {
    use rayon::prelude::*;
    let rays: Vec<usize> = rep
        .strip_prefix("polygon")
        .and_then(|r| r.parse().ok())
        .into_iter()
        .collect();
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
                shape: gt_shape(&inst.fit(1.0, 1.0, &rays), rep),
            })
        })
        .collect()
}

/// Items grouped by (image, category).
fn by_image<T>(
    items: impl IntoIterator<Item = T>,
    key: impl Fn(&T) -> (u64, u64),
) -> BTreeMap<(u64, u64), Vec<T>> {
    let mut out: BTreeMap<(u64, u64), Vec<T>> = BTreeMap::new();
    for it in items {
        out.entry(key(&it)).or_default().push(it);
    }
    out
}

/// AP per category and its mean, for each interpolation, under one scoring.
fn ap_rows(
    ds: &Dataset,
    metric: Metric,
    gts: &BTreeMap<(u64, u64), Vec<&Gt>>,
    preds: &BTreeMap<(u64, u64), Vec<&Prediction>>,
) -> BTreeMap<String, ApRow> {
    use rayon::prelude::*;
    let mut per: BTreeMap<&str, BTreeMap<String, f64>> = BTreeMap::new();
    for (cat, cat_name) in &ds.categories {
        let cases: Vec<ImageCase> = ds
            .images
            .par_iter()
            .map(|img| {
                let g = gts.get(&(img.id, *cat)).map_or(&[][..], |v| &v[..]);
                let d = preds.get(&(img.id, *cat)).map_or(&[][..], |v| &v[..]);
                ImageCase {
                    scores: d.iter().map(|p| p.score).collect(),
                    crowd: g.iter().map(|g| g.crowd).collect(),
                    ious: d
                        .iter()
                        .map(|p| {
                            let pa = p.mask.area() as f64;
                            g.iter().map(|g| metric.iou(p, pa, g)).collect()
                        })
                        .collect(),
                }
            })
            .collect();
        for (interp, name) in INTERPOLATIONS {
            if let Some(v) = average_precision(&cases, IOU_THRESHOLD, interp, MAX_DETS) {
                per.entry(name).or_default().insert(cat_name.clone(), v);
            }
        }
    }
    INTERPOLATIONS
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
        .collect()
}

/// Scores `preds` against every instance of `ds`.
pub fn evaluate(ds: &Dataset, preds: &[Prediction]) -> Result<DetectionReport, EvalError> {
    let rep = common_representation(preds)?;
    let gts = ground_truth(ds, &rep);
    let gt_by_image = by_image(&gts, |g| (g.image_id, g.category_id));
    let pred_by_image = by_image(preds, |p| (p.image_id, p.category_id));
    let ap = Metric::ALL
        .iter()
        .map(|m| {
            (
                m.name().to_string(),
                ap_rows(ds, *m, &gt_by_image, &pred_by_image),
            )
        })
        .collect();
    Ok(DetectionReport {
        representation: rep,
        images: ds.images.len(),
        instances: gts.len(),
        predictions: preds.len(),
        iou_threshold: IOU_THRESHOLD,
        ap,
        false_alarms: false_alarms(ds, &gt_by_image, preds),
        found: found(ds, &gt_by_image, &pred_by_image),
    })
}

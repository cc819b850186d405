//! Predictions to score: a model run over a dataset ([`predict`]), or a COCO results file read
//! back ([`load_predictions`]); and predictions written as COCO results ([`to_results`]).

use std::collections::BTreeMap;
use std::path::Path;

use serde_json::{Value, json};

use crate::data::DataError;
use crate::data::dataset::{Dataset, rle_bbox, segmentation_mask};
use crate::eval::detections::Prediction;
use crate::geometry::mask::{Rle, rasterize};
use crate::geometry::shape::{Shape, rotated_rect_corners};

/// Reads COCO results JSON: a list of {image_id, category_id, score, bbox [x, y, w, h] and/or
/// segmentation}, optionally with fisheyedet's shape fields (`oriented_box.corners`, `ellipse`,
/// `polygon`) that give the representation; without them the representation is the box.
pub fn load_predictions(path: &Path, ds: &Dataset) -> Result<Vec<Prediction>, DataError> {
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
            parse_result(r, &sizes)
                .map_err(|e| DataError::Invalid(format!("{}: result {k}: {e}", path.display())))
        })
        .collect()
}

fn parse_result(r: &Value, sizes: &BTreeMap<u64, (u32, u32)>) -> Result<Prediction, DataError> {
    let image_id = r["image_id"].as_u64().ok_or("no integer image_id")?;
    let &(w, h) = sizes
        .get(&image_id)
        .ok_or(format!("image_id {image_id} is not in the dataset"))?;
    let category_id = r["category_id"].as_u64().ok_or("no integer category_id")?;
    let score = r["score"].as_f64().ok_or("no score")? as f32;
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
    let shape = parse_shape(r)?;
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

fn pt(v: &Value) -> Option<[f64; 2]> {
    Some([v.get(0)?.as_f64()?, v.get(1)?.as_f64()?])
}

/// The fisheyedet shape fields of a result (`polygon`, `ellipse`, `oriented_box`), if any.
fn parse_shape(r: &Value) -> Result<Option<Shape>, DataError> {
    Ok(if let Some(p) = r.get("polygon") {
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
) -> Result<Vec<Prediction>, DataError> {
    use crate::engine::detection::MaskFormat;
    use crate::engine::options::DetectOptions;
    use crate::engine::pipeline::Pipeline;
    let m = crate::engine::model::Model::load(
        model,
        &crate::engine::model::SessionOptions {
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
        )
        .into());
    }
    let mut detector = Pipeline::new(m);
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
            let img = crate::engine::preprocess::decode_image(&bytes, u64::MAX)
                .map_err(|e| format!("{}: {e}", path.display()))?;
            if (img.width(), img.height()) != (info.width, info.height) {
                return Err(format!(
                    "{}: {}x{}, annotations say {}x{}",
                    path.display(),
                    img.width(),
                    img.height(),
                    info.width,
                    info.height
                )
                .into());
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
                    Some(crate::engine::detection::Segmentation::Rle(r)) => Rle::from_coco(r)?,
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

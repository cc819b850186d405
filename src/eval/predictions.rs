//! Predictions to score: a model run over a dataset ([`predict`]), or a COCO results file read
//! back ([`load_predictions`]); and predictions written as COCO results ([`to_results`]).

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use serde_json::Value;
use serde_with::skip_serializing_none;

use crate::data::DataError;
use crate::data::coco::CocoSegmentation;
use crate::data::dataset::{Dataset, ImageInfo, rle_bbox, segmentation_mask};
use crate::engine::detection::{Detection, EllipseParams, Segmentation};
use crate::engine::preprocess::ImageLimits;
use crate::eval::EvalError;
use crate::eval::detections::Prediction;
use crate::geometry::mask::{Rle, rasterize};
use crate::geometry::shape::{Shape, rotated_rect_corners};

/// One entry of a COCO results file, with fisheyedet's optional shape fields that give the
/// representation (without them it is the box).
#[skip_serializing_none]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoResult {
    pub image_id: u64,
    pub category_id: u64,
    pub score: f32,
    /// [x, y, w, h] (a list, so that a wrong length is reported as such).
    pub bbox: Option<Vec<f64>>,
    pub segmentation: Option<CocoSegmentation>,
    pub polygon: Option<Vec<[f64; 2]>>,
    pub ellipse: Option<EllipseParams>,
    pub oriented_box: Option<ResultOrientedBox>,
}

/// Either the four corners, or centre, size and angle.
#[skip_serializing_none]
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ResultOrientedBox {
    pub corners: Option<Vec<[f64; 2]>>,
    pub cx: Option<f64>,
    pub cy: Option<f64>,
    pub w: Option<f64>,
    pub h: Option<f64>,
    pub angle_deg: Option<f64>,
}

/// Reads COCO results JSON: a list of {image_id, category_id, score, bbox [x, y, w, h] and/or
/// segmentation}, optionally with fisheyedet's shape fields (`oriented_box.corners`, `ellipse`,
/// `polygon`) that give the representation; without them the representation is the box.
pub fn load_predictions(path: &Path, ds: &Dataset) -> Result<Vec<Prediction>, EvalError> {
    let text = std::fs::read(path).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let v: Value = serde_json::from_slice(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let Value::Array(list) = v else {
        return Err(format!("{}: COCO results must be a JSON list", path.display()).into());
    };
    let sizes: BTreeMap<u64, (u32, u32)> = ds
        .images
        .iter()
        .map(|i| (i.id, (i.width, i.height)))
        .collect();
    list.into_iter()
        .enumerate()
        .map(|(k, r)| {
            serde_json::from_value::<CocoResult>(r)
                .map_err(|e| EvalError::from(e.to_string()))
                .and_then(|r| parse_result(&r, &sizes))
                .map_err(|e| EvalError::from(format!("{}: result {k}: {e}", path.display())))
        })
        .collect()
}

fn parse_result(
    r: &CocoResult,
    sizes: &BTreeMap<u64, (u32, u32)>,
) -> Result<Prediction, EvalError> {
    let &(w, h) = sizes
        .get(&r.image_id)
        .ok_or(format!("image_id {} is not in the dataset", r.image_id))?;
    let bbox = match r.bbox.as_deref() {
        Some(&[x, y, w, h]) => Some(xyxy([x, y, w, h])),
        Some(_) => return Err("bbox must be [x, y, w, h]".into()),
        None => None,
    };
    let shape = parse_shape(r)?;
    let mask = match &r.segmentation {
        Some(s) => Some(segmentation_mask(s, w, h)?),
        None => None,
    };
    let bbox = match (bbox, &shape, &mask) {
        (Some(b), _, _) => b,
        (None, Some(s), _) => s.envelope(),
        (None, None, Some(m)) => xyxy(rle_bbox(m).map(f64::from)),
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
        image_id: r.image_id,
        category_id: r.category_id,
        score: r.score,
        bbox,
        shape,
        mask,
    })
}

/// COCO [x, y, w, h] → [x1, y1, x2, y2].
fn xyxy([x, y, w, h]: [f64; 4]) -> [f64; 4] {
    [x, y, x + w, y + h]
}

/// The fisheyedet shape fields of a result (`polygon`, `ellipse`, `oriented_box`), if any.
fn parse_shape(r: &CocoResult) -> Result<Option<Shape>, EvalError> {
    if let Some(pts) = &r.polygon {
        if pts.len() < 3 {
            return Err("polygon needs ≥ 3 vertices".into());
        }
        return Ok(Some(Shape::Polygon(pts.clone())));
    }
    if let Some(e) = &r.ellipse {
        return Ok(Some(Shape::Ellipse {
            cx: e.cx,
            cy: e.cy,
            a: e.a,
            b: e.b,
            angle: e.angle_deg.to_radians(),
        }));
    }
    let Some(o) = &r.oriented_box else {
        return Ok(None);
    };
    if let Some(c) = &o.corners {
        let &[a, b, c, d] = c.as_slice() else {
            return Err("oriented_box.corners must be four [x, y]".into());
        };
        return Ok(Some(Shape::Quad([a, b, c, d])));
    }
    let f = |v: Option<f64>, k: &str| v.ok_or(format!("oriented_box has no number `{k}`"));
    Ok(Some(Shape::Quad(rotated_rect_corners(
        f(o.cx, "cx")?,
        f(o.cy, "cy")?,
        f(o.w, "w")?,
        f(o.h, "h")?,
        f(o.angle_deg, "angle_deg")?.to_radians(),
    ))))
}

/// Predictions as COCO results JSON (bbox [x, y, w, h], RLE segmentation) with the shape fields
/// that `load_predictions` reads back.
pub fn to_results(preds: &[Prediction]) -> Vec<CocoResult> {
    preds
        .iter()
        .map(|p| {
            let b = p.bbox;
            let mut r = CocoResult {
                image_id: p.image_id,
                category_id: p.category_id,
                score: p.score,
                bbox: Some(vec![b[0], b[1], b[2] - b[0], b[3] - b[1]]),
                segmentation: Some(p.mask.to_coco().into()),
                polygon: None,
                ellipse: None,
                oriented_box: None,
            };
            match &p.shape {
                Shape::Box { .. } => {}
                Shape::Quad(c) => {
                    r.oriented_box = Some(ResultOrientedBox {
                        corners: Some(c.to_vec()),
                        ..ResultOrientedBox::default()
                    })
                }
                Shape::Ellipse {
                    cx,
                    cy,
                    a,
                    b,
                    angle,
                } => {
                    r.ellipse = Some(EllipseParams {
                        cx: *cx,
                        cy: *cy,
                        a: *a,
                        b: *b,
                        angle_deg: angle.to_degrees(),
                    })
                }
                Shape::Polygon(pts) => r.polygon = Some(pts.clone()),
            }
            r
        })
        .collect()
}

/// The encoded images of `chunk`.
fn read_images(ds: &Dataset, chunk: &[ImageInfo]) -> Result<Vec<Vec<u8>>, EvalError> {
    chunk
        .iter()
        .map(|info| {
            let path = ds.root.join(&info.file_name);
            std::fs::read(&path).map_err(|source| DataError::Io { path, source }.into())
        })
        .collect()
}

/// A model's detection as a prediction to score (its RLE mask, or its shape rasterised).
fn prediction(info: &ImageInfo, category_id: u64, d: Detection) -> Result<Prediction, EvalError> {
    let shape = d.shape();
    let mask = match &d.segmentation {
        Some(Segmentation::Rle(r)) => Rle::from_coco(r)?,
        _ => rasterize(&shape.outline(), info.width, info.height),
    };
    Ok(Prediction {
        image_id: info.id,
        category_id,
        score: d.score,
        bbox: d.bbox,
        shape,
        mask,
    })
}

/// How [`predict`] runs the model.
#[derive(Debug, Clone, Copy)]
pub struct PredictOptions {
    pub score_threshold: f32,
    pub iou_threshold: f64,
    /// Detections kept per image.
    pub max_detections: usize,
    /// Decode JPEGs at a reduced DCT scale, as the server does by default.
    pub dct_scaling: bool,
    /// Tiled detection: each image also run as this grid of windows.
    pub tiles: Option<crate::engine::tiles::Tiling>,
    pub progress: bool,
}

/// Runs a model over every image of the dataset (batches of `batch`) and keeps, per image, the
/// `max_dets` best detections above `score_threshold` after NMS at `iou_threshold`.
pub fn predict(
    ds: &Dataset,
    model: &Path,
    o: &PredictOptions,
) -> Result<Vec<Prediction>, EvalError> {
    use crate::engine::detection::MaskFormat;
    use crate::engine::options::DetectOptions;
    use crate::engine::pipeline::Pipeline;
    let m = crate::engine::model::Model::load(
        model,
        &crate::engine::model::SessionOptions {
            intra_threads: 0,
            intra_op_spinning: true,
            ..Default::default()
        },
    )?;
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
        Some(o.score_threshold),
        Some(o.iou_threshold),
        Some(o.max_detections),
        Some(MaskFormat::Rle),
    );
    let bar = if o.progress {
        indicatif::ProgressBar::new(ds.images.len() as u64)
    } else {
        indicatif::ProgressBar::hidden()
    };
    let mut out = Vec::new();
    for chunk in ds.images.chunks(4) {
        let bytes = read_images(ds, chunk)?;
        let bytes: Vec<&[u8]> = bytes.iter().map(Vec::as_slice).collect();
        let limits = ImageLimits {
            max_pixels: u64::MAX,
            max_side: u32::MAX,
        };
        let (results, _) = match o.tiles {
            Some(t) => detector.detect_tiled_encoded(&bytes, limits, t, &opts)?,
            None => detector.detect_encoded(&bytes, limits, o.dct_scaling, &opts)?,
        };
        for (info, r) in chunk.iter().zip(results) {
            if (r.width, r.height) != (info.width, info.height) {
                return Err(format!(
                    "{}: {}x{}, annotations say {}x{}",
                    info.file_name, r.width, r.height, info.width, info.height
                )
                .into());
            }
            for d in r.detections {
                if let Some(Some(category_id)) = class_to_category.get(d.class_id) {
                    out.push(prediction(info, *category_id, d)?);
                }
            }
        }
        bar.inc(chunk.len() as u64);
    }
    bar.finish_and_clear();
    Ok(out)
}

//! The paper's evaluations on a COCO-format instance dataset (e.g. `fisheyedet synth`).
//!
//! Upper bound (paper Table I): fit each representation to each instance mask, rasterise it at
//! the image's resolution with the same rule as the service's masks (pixel centres), and take
//! the IoU with the mask; report the mean over instances. The fits are [`crate::eval::fit`]'s.

pub mod ap;
pub mod detections;
pub mod fit;
pub mod ground;
pub mod predictions;
pub mod report;
pub mod sequences;
pub mod tracks;

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use crate::data::DataError;
use crate::data::dataset::Dataset;
use crate::eval::fit::{Fits, Instance};

/// Why an evaluation could not run: its data (dataset, predictions file) or the model.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Engine(#[from] crate::Error),
}

impl From<String> for EvalError {
    fn from(m: String) -> Self {
        EvalError::Data(DataError::Invalid(m))
    }
}

impl From<&str> for EvalError {
    fn from(m: &str) -> Self {
        EvalError::Data(DataError::Invalid(m.to_string()))
    }
}

impl From<crate::geometry::mask::InvalidRle> for EvalError {
    fn from(e: crate::geometry::mask::InvalidRle) -> Self {
        EvalError::Data(e.into())
    }
}

/// The paper's Table I on its fisheye data.
pub const PAPER_UPPER_BOUND: [(&str, f64); 7] = [
    ("box", 0.552),
    ("rotated_box", 0.643),
    ("polygon_12", 0.853),
    ("polygon_24", 0.897),
    ("polygon_36", 0.918),
    ("polygon_60", 0.942),
    ("polygon_120", 0.984),
];

pub const RAYS: [usize; 5] = [12, 24, 36, 60, 120];

#[derive(Debug, Clone, Serialize)]
pub struct UpperBound {
    pub instances: usize,
    /// Representation → mean IoU with the instance masks.
    pub mean_iou: BTreeMap<String, f64>,
    /// The same per category name.
    pub by_category: BTreeMap<String, BTreeMap<String, f64>>,
}

/// The IoU of every representation fitted to one instance.
fn fit_all(m: &Instance) -> Vec<(String, f64)> {
    let f = m.fit(1.0, 1.0, &RAYS);
    let mut out = vec![
        ("box".to_string(), m.iou(&f.box_shape())),
        ("rotated_box".to_string(), m.iou(&f.oriented_box_shape())),
        ("ellipse".to_string(), m.iou(&f.ellipse_shape())),
    ];
    for (rays, p) in RAYS.iter().zip(&f.polygons) {
        out.push((format!("polygon_{rays}"), m.iou(&Fits::polygon_shape(p))));
    }
    out
}

/// One annotation's fits ([`fits`]).
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct AnnotationFits {
    pub id: u64,
    pub image_id: u64,
    pub category_id: u64,
    pub fits: Fits,
}

/// Every instance's fits, in image pixels or in a stretched model-input frame.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct DatasetFits {
    /// `null` for image pixels, else the model input [width, height] each image was stretched to.
    pub input: Option<[u32; 2]>,
    pub rays: Vec<usize>,
    pub annotations: Vec<AnnotationFits>,
}

/// Fits every representation to every instance of `DIR/annotations.json`.
pub fn fits(
    dir: &Path,
    input: Option<(u32, u32)>,
    rays: &[usize],
) -> Result<DatasetFits, EvalError> {
    let ds = Dataset::load(dir)?;
    let sizes: BTreeMap<u64, (f64, f64)> = ds
        .images
        .iter()
        .map(|i| (i.id, (i.width as f64, i.height as f64)))
        .collect();
    use rayon::prelude::*;
    let annotations = ds
        .annotations
        .par_iter()
        .filter_map(|a| {
            let inst = Instance::from_rle(&a.mask)?;
            let (sx, sy) = match input {
                None => (1.0, 1.0),
                Some((w, h)) => {
                    // Dataset::load checked that every annotation's image exists.
                    let (iw, ih) = sizes
                        .get(&a.image_id)
                        .copied()
                        .unwrap_or((w as f64, h as f64));
                    (w as f64 / iw, h as f64 / ih)
                }
            };
            Some(AnnotationFits {
                id: a.id,
                image_id: a.image_id,
                category_id: a.category_id,
                fits: inst.fit(sx, sy, rays),
            })
        })
        .collect();
    Ok(DatasetFits {
        input: input.map(|(w, h)| [w, h]),
        rays: rays.to_vec(),
        annotations,
    })
}

/// Table I over every instance of a COCO file (`DIR/annotations.json`).
pub fn upper_bound(dir: &Path) -> Result<UpperBound, EvalError> {
    let ds = Dataset::load(dir)?;
    let cats = &ds.categories;
    let per: Vec<(String, Vec<(String, f64)>)> = {
        use rayon::prelude::*;
        ds.annotations
            .par_iter()
            .filter_map(|a| {
                let inst = Instance::from_rle(&a.mask)?;
                let cat = cats.get(&a.category_id).cloned().unwrap_or_default();
                Some((cat, fit_all(&inst)))
            })
            .collect()
    };
    let mean = |rows: &mut dyn Iterator<Item = &Vec<(String, f64)>>| {
        let mut sums: BTreeMap<String, (f64, usize)> = BTreeMap::new();
        for r in rows {
            for (k, v) in r {
                let e = sums.entry(k.clone()).or_default();
                e.0 += v;
                e.1 += 1;
            }
        }
        sums.into_iter()
            .map(|(k, (s, n))| (k, s / n as f64))
            .collect::<BTreeMap<_, _>>()
    };
    let mut by_category = BTreeMap::new();
    for cat in cats.values() {
        by_category.insert(
            cat.clone(),
            mean(&mut per.iter().filter(|(c, _)| c == cat).map(|(_, r)| r)),
        );
    }
    Ok(UpperBound {
        instances: per.len(),
        mean_iou: mean(&mut per.iter().map(|(_, r)| r)),
        by_category,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::mask::Rle;

    fn instance(w: u32, h: u32, inside: impl Fn(f64, f64) -> bool) -> Instance {
        let rle = Rle::from_fn(w, h, |x, y| inside(x as f64 + 0.5, y as f64 + 0.5));
        Instance::from_rle(&rle).unwrap()
    }

    fn get(v: &[(String, f64)], k: &str) -> f64 {
        v.iter().find(|(n, _)| n == k).unwrap().1
    }

    #[test]
    fn each_representation_fits_its_own_shape() {
        // An axis rectangle: box and rotated box are exact.
        let r = fit_all(&instance(64, 48, |x, y| {
            (10.0..40.0).contains(&x) && (5.0..30.0).contains(&y)
        }));
        assert!(
            (get(&r, "box") - 1.0).abs() < 1e-12 && (get(&r, "rotated_box") - 1.0).abs() < 1e-12,
            "{r:?}"
        );
        // A 30° rotated rectangle: the axis box is poor, the rotated box near exact.
        let (s, c) = (30f64.to_radians().sin(), 30f64.to_radians().cos());
        let r = fit_all(&instance(120, 100, |x, y| {
            let (u, v) = (
                (x - 60.0) * c + (y - 50.0) * s,
                -(x - 60.0) * s + (y - 50.0) * c,
            );
            u.abs() < 40.0 && v.abs() < 10.0
        }));
        assert!(
            get(&r, "rotated_box") > 0.93 && get(&r, "box") < 0.5,
            "{r:?}"
        );
        // An ellipse: the moment ellipse is near exact; polygons improve with rays.
        let r = fit_all(&instance(120, 100, |x, y| {
            ((x - 60.0) / 45.0).powi(2) + ((y - 50.0) / 20.0).powi(2) < 1.0
        }));
        assert!(get(&r, "ellipse") > 0.97, "{r:?}");
        assert!(
            get(&r, "polygon_120") > get(&r, "polygon_12") && get(&r, "polygon_120") > 0.97,
            "{r:?}"
        );
    }
}

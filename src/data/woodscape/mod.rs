//! WoodScape import: `rgb_images/`, `instance_annotations/` and `calibration/` of a WoodScape
//! folder into the internal [`Dataset`] (and, by `fisheyedet import-woodscape`, a COCO folder that
//! `eval` and `models/training/` read like a synthetic one).
//!
//! An instance file `instance_annotations/NNNNN_CAM.json` is keyed by the image's file name; its
//! `annotation` list has per object `tags[0]` (the class), `segmentation` ([[x, y], …] in
//! pixels), `z_order`, and optionally `group_id`. The import:
//! - maps classes to the paper's two: **vehicle** ← car, van, truck, bus, trailer, caravan,
//!   train/tram (WoodScape's "vehicles"); **pedestrian** ← person and rider (the person on a
//!   bicycle or motorcycle, which WoodScape's own parser renames "person"). Other tags are
//!   dropped;
//! - drops objects whose `states` say they are depicted (a person on a poster) or seen through
//!   glass, as WoodScape's box script does (they still cover what lies behind them);
//! - rasterises each polygon with the service's mask rule, then removes what polygons of higher
//!   `z_order` cover (they are drawn over it, as WoodScape's own mask script paints them);
//! - merges parts with the same `group_id` *and* the same mapped class into one instance (an
//!   object split by an occluder; a rider's bicycle, being unmapped, is not merged in).
//!
//! The calibration of each image (`calibration/NNNNN_CAM.json`, or
//! `calibration_data/calibration/` as OmniDet's loader finds it) is read and checked with
//! [`Calibration`]. Sizes may be written as floats (`"image_width": 1280.0`), as the published
//! calibrations write theirs.

pub mod export;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::data::DataError;
use crate::data::dataset::{Annotation, Dataset, ImageInfo};
use crate::geometry::camera::Calibration;
use crate::geometry::mask::{Rle, rasterize};

pub const VEHICLE_TAGS: [&str; 7] = [
    "car",
    "van",
    "truck",
    "bus",
    "trailer",
    "caravan",
    "train/tram",
];
pub const PEDESTRIAN_TAGS: [&str; 2] = ["person", "rider"];

/// The paper's class of a WoodScape tag: 1 vehicle, 2 pedestrian.
pub fn category_of(tag: &str) -> Option<u64> {
    let t = tag.trim().to_ascii_lowercase();
    if VEHICLE_TAGS.contains(&t.as_str()) {
        Some(1)
    } else if PEDESTRIAN_TAGS.contains(&t.as_str()) {
        Some(2)
    } else {
        None
    }
}

/// An imported WoodScape folder: the dataset and each image's calibration.
pub struct Imported {
    pub dataset: Dataset,
    /// Image id → calibration.
    pub calibrations: BTreeMap<u64, Calibration>,
}

struct Part {
    category: u64,
    z: f64,
    group: Option<u64>,
    mask: Rle,
}

/// Whether an annotation's `states` mark it as depicted (`"depiction": {"id": "depiction-yes"}`)
/// or covered by glass (a key with "glass" whose id ends in "-yes"), read as WoodScape's parser
/// reads them: by the key naming the state and the id's last word.
fn depicted_or_behind_glass(states: &Value) -> bool {
    states.as_object().is_some_and(|m| {
        m.iter().any(|(k, v)| {
            (k.contains("depiction") || k.contains("glass"))
                && v["id"]
                    .as_str()
                    .or(v.as_str())
                    .is_some_and(|id| id.rsplit('-').next() == Some("yes"))
        })
    })
}

/// A positive whole number that a file may write as `1280` or `1280.0`.
fn whole(v: &Value) -> Option<u32> {
    v.as_u64()
        .or_else(|| {
            v.as_f64()
                .filter(|f| f.fract() == 0.0 && *f >= 0.0 && *f <= u32::MAX as f64)
                .map(|f| f as u64)
        })
        .and_then(|d| u32::try_from(d).ok())
        .filter(|d| *d > 0)
}

/// The instances of one WoodScape instance file (for an image of `w`×`h`).
pub fn instances_of(entry: &Value, w: u32, h: u32) -> Result<Vec<(u64, Rle)>, DataError> {
    let anns = entry["annotation"]
        .as_array()
        .ok_or("no `annotation` list")?;
    // Every polygon with its z_order, mapped or not: unmapped ones still occlude.
    let mut all: Vec<(Option<u64>, f64, Option<u64>, Rle)> = Vec::new();
    for (k, a) in anns.iter().enumerate() {
        let tag = a["tags"]
            .get(0)
            .and_then(Value::as_str)
            .ok_or(format!("annotation {k} has no tags[0]"))?;
        let pts: Vec<[f64; 2]> = a["segmentation"]
            .as_array()
            .ok_or(format!("annotation {k}: segmentation is not a list"))?
            .iter()
            .map(|p| Some([p.get(0)?.as_f64()?, p.get(1)?.as_f64()?]))
            .collect::<Option<_>>()
            .ok_or(format!("annotation {k}: segmentation must be [[x, y], …]"))?;
        if pts.len() < 3 {
            continue;
        }
        let z = a["z_order"].as_f64().unwrap_or(0.0);
        let group = a["group_id"].as_u64();
        let category = category_of(tag).filter(|_| !depicted_or_behind_glass(&a["states"]));
        all.push((category, z, group, rasterize(&pts, w, h)));
    }
    let mut parts: Vec<Part> = Vec::new();
    for (i, (cat, z, group, mask)) in all.iter().enumerate() {
        let Some(cat) = cat else { continue };
        let above: Vec<&Rle> = all
            .iter()
            .enumerate()
            .filter(|(j, o)| *j != i && (o.1 > *z || (o.1 == *z && *j > i)))
            .map(|(_, o)| &o.3)
            .collect();
        let mut visible = mask.clone();
        for o in above {
            visible = visible.minus(o);
        }
        if visible.area() > 0 {
            parts.push(Part {
                category: *cat,
                z: *z,
                group: *group,
                mask: visible,
            });
        }
    }
    let mut out: Vec<(u64, Rle)> = Vec::new();
    let mut groups: BTreeMap<(u64, u64), usize> = BTreeMap::new();
    parts.sort_by(|a, b| a.z.total_cmp(&b.z));
    for p in parts {
        match p.group {
            Some(g) => match groups.get(&(g, p.category)) {
                Some(&at) => out[at].1 = out[at].1.union(&p.mask),
                None => {
                    groups.insert((g, p.category), out.len());
                    out.push((p.category, p.mask));
                }
            },
            None => out.push((p.category, p.mask)),
        }
    }
    Ok(out)
}

/// Reads a WoodScape folder (`rgb_images/`, `instance_annotations/`, `calibration/`).
pub fn import(root: &Path) -> Result<Imported, DataError> {
    let ann_dir = root.join("instance_annotations");
    let mut files: Vec<PathBuf> = std::fs::read_dir(&ann_dir)
        .map_err(|e| format!("{}: {e}", ann_dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(format!(
            "{}: no instance annotation files (*.json)",
            ann_dir.display()
        )
        .into());
    }
    let mut ds = Dataset {
        root: root.to_path_buf(),
        categories: BTreeMap::from([(1, "vehicle".to_string()), (2, "pedestrian".to_string())]),
        ..Dataset::default()
    };
    let mut calibrations = BTreeMap::new();
    for path in files {
        let text = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
        let v: Value =
            serde_json::from_slice(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        let obj = v
            .as_object()
            .ok_or(format!("{}: not a JSON object", path.display()))?;
        for (image_name, entry) in obj {
            let id = ds.images.len() as u64 + 1;
            let dim = |k: &str| {
                whole(&entry[k])
                    .or_else(|| whole(&v[k]))
                    .ok_or(format!("{}: {image_name}: no positive {k}", path.display()))
            };
            let (w, h) = (dim("image_width")?, dim("image_height")?);
            let stem = Path::new(image_name)
                .file_stem()
                .and_then(|s| s.to_str())
                .ok_or(format!("{}: bad image name {image_name:?}", path.display()))?;
            let camera = stem.rsplit('_').next().map(str::to_string);
            let cal_path = ["calibration", "calibration_data/calibration"]
                .iter()
                .map(|d| root.join(d).join(format!("{stem}.json")))
                .find(|p| p.is_file());
            if let Some(cal_path) = cal_path {
                let text = std::fs::read_to_string(&cal_path)
                    .map_err(|e| format!("{}: {e}", cal_path.display()))?;
                let cal = Calibration::from_json(&text)
                    .map_err(|e| format!("{}: {e}", cal_path.display()))?;
                calibrations.insert(id, cal);
            }
            for (category_id, mask) in instances_of(entry, w, h)
                .map_err(|e| format!("{}: {image_name}: {e}", path.display()))?
            {
                ds.annotations.push(Annotation {
                    id: ds.annotations.len() as u64 + 1,
                    image_id: id,
                    category_id,
                    iscrowd: false,
                    mask,
                });
            }
            ds.images.push(ImageInfo {
                id,
                file_name: format!("rgb_images/{image_name}"),
                width: w,
                height: h,
                camera,
            });
        }
    }
    Ok(Imported {
        dataset: ds,
        calibrations,
    })
}

/// Writes an imported dataset as a COCO folder: `OUT/annotations.json` (image paths made
/// absolute, so the images stay where they are) and `OUT/calibration/NNNNN_CAM.json`.
pub fn write(imported: &Imported, out: &Path) -> Result<(), DataError> {
    std::fs::create_dir_all(out.join("calibration"))
        .map_err(|e| format!("{}: {e}", out.display()))?;
    let root = imported
        .dataset
        .root
        .canonicalize()
        .map_err(|e| format!("{}: {e}", imported.dataset.root.display()))?;
    let mut ds = imported.dataset.clone();
    for img in &mut ds.images {
        img.file_name = root.join(&img.file_name).to_string_lossy().into_owned();
    }
    let mut coco = ds.to_coco();
    // `to_coco` lists the images in the dataset's order.
    for (img, entry) in ds.images.iter().zip(&mut coco.images) {
        let Some(cal) = imported.calibrations.get(&img.id) else {
            continue;
        };
        let stem = Path::new(&img.file_name)
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let rel = format!("calibration/{stem}.json");
        let p = out.join(&rel);
        let text = serde_json::to_string_pretty(cal).map_err(|e| e.to_string())?;
        std::fs::write(&p, text).map_err(|source| DataError::Io { path: p, source })?;
        entry.calibration_file = Some(rel);
    }
    let p = out.join("annotations.json");
    let text = serde_json::to_vec(&coco).map_err(|e| e.to_string())?;
    std::fs::write(&p, text).map_err(|source| DataError::Io { path: p, source })
}

//! A COCO dataset folder (as `fisheyedet synth` writes it) laid out as WoodScape publishes its
//! data, so the WoodScape path (`import-woodscape` → train → export → serve) can be run end to
//! end without the real data: `rgb_images/NNNNN_CAM.png`, `instance_annotations/NNNNN_CAM.json`,
//! `box_2d_annotations/NNNNN_CAM.txt` and `calibration/NNNNN_CAM.json`.
//!
//! - Instance files: keyed by the image's file name, with `image_width`, `image_height`,
//!   `image_channels` and an `annotation` list: per object part `id`, `tags` (`car` or
//!   `person`), `segmentation` ([[x, y], …] on pixel corners: [`mask_outlines`], exact under
//!   the importer's pixel-centre rule), `z_order` (farther objects lower, from the synthetic
//!   pose), `group_id` when an object is seen in several parts, and `states`.
//! - Box files: WoodScape's 5-class CSV rows `class_name,class_id,x_min,y_min,x_max,y_max`
//!   (`vehicles` 0, `person` 1).
//! - Calibrations: the image's camera file in the published layout (key order, the size
//!   written as floats).

use std::collections::BTreeMap;
use std::path::Path;

use rayon::prelude::*;
use serde_json::{Value, json};

use crate::data::DataError;
use crate::data::coco::CocoFile;
use crate::data::dataset::{Dataset, rle_bbox};
use crate::geometry::camera::Calibration;
use crate::geometry::outline::mask_outlines;

/// What was written.
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct Exported {
    pub images: usize,
    pub objects: usize,
    pub parts: usize,
}

/// Writes the dataset folder `data` in WoodScape's layout under `out`.
pub fn export(data: &Path, out: &Path) -> Result<Exported, DataError> {
    let (ds, coco) = Dataset::load_with_coco(data)?;
    for sub in [
        "rgb_images",
        "instance_annotations",
        "box_2d_annotations",
        "calibration",
    ] {
        std::fs::create_dir_all(out.join(sub))
            .map_err(|e| format!("{}: {e}", out.join(sub).display()))?;
    }
    let names = &ds.categories;
    let mut of_image: BTreeMap<u64, Vec<usize>> = BTreeMap::new();
    for (k, a) in ds.annotations.iter().enumerate() {
        if !a.iscrowd {
            of_image.entry(a.image_id).or_default().push(k);
        }
    }
    let counts: Vec<Exported> = ds
        .images
        .par_iter()
        .zip(&coco.images)
        .map(|(img, entry)| -> Result<Exported, DataError> {
            let stem = Path::new(&img.file_name)
                .file_stem()
                .and_then(|s| s.to_str())
                .ok_or(format!(
                    "image {}: bad file name {:?}",
                    img.id, img.file_name
                ))?;
            let png = format!("{stem}.png");
            // The image, as PNG.
            let src = data.join(&img.file_name);
            let pixels = image::open(&src).map_err(|e| format!("{}: {e}", src.display()))?;
            let dst = out.join("rgb_images").join(&png);
            pixels
                .to_rgb8()
                .save(&dst)
                .map_err(|e| format!("{}: {e}", dst.display()))?;
            // The camera's calibration.
            let cal = calibration_of(data, img.camera.as_deref(), entry)?;
            if let Some(cal) = &cal {
                let text = serde_json::to_string_pretty(cal).map_err(|e| e.to_string())? + "\n";
                write(&out.join("calibration").join(format!("{stem}.json")), &text)?;
            }
            let eye = cal.as_ref().map(|c| c.extrinsic.translation);
            // The objects, farthest first (z_order 1, 2, …: nearer ones are drawn over them).
            let mut objects: Vec<(f64, usize)> = of_image
                .get(&img.id)
                .into_iter()
                .flatten()
                .map(|&k| (distance(&coco, k, eye), k))
                .collect();
            objects.sort_by(|a, b| b.0.total_cmp(&a.0).then(a.1.cmp(&b.1)));
            let mut anns: Vec<Value> = Vec::new();
            let mut boxes = String::new();
            let mut done = Exported {
                images: 1,
                ..Exported::default()
            };
            for (z, (_, k)) in objects.iter().enumerate() {
                let a = &ds.annotations[*k];
                let (tag, box_class, box_id) = match names.get(&a.category_id).map(String::as_str) {
                    Some("vehicle") => ("car", "vehicles", 0),
                    Some("pedestrian") => ("person", "person", 1),
                    _ => continue,
                };
                let rings = mask_outlines(&a.mask);
                if rings.is_empty() {
                    continue;
                }
                done.objects += 1;
                for ring in &rings {
                    let mut ann = json!({
                        "id": anns.len() + 1,
                        "tags": [tag],
                        "segmentation": ring,
                        "z_order": z + 1,
                        "states": {},
                    });
                    if rings.len() > 1 {
                        ann["group_id"] = json!(a.id);
                    }
                    anns.push(ann);
                    done.parts += 1;
                }
                let [x, y, w, h] = rle_bbox(&a.mask);
                boxes += &format!("{box_class},{box_id},{x},{y},{},{}\n", x + w, y + h);
            }
            let doc = json!({ png.clone(): {
                "annotation": anns,
                "image_width": img.width,
                "image_height": img.height,
                "image_channels": 3,
            }});
            let text = serde_json::to_string(&doc).map_err(|e| e.to_string())?;
            write(
                &out.join("instance_annotations")
                    .join(format!("{stem}.json")),
                &text,
            )?;
            write(
                &out.join("box_2d_annotations").join(format!("{stem}.txt")),
                &boxes,
            )?;
            Ok(done)
        })
        .collect::<Result<_, _>>()?;
    Ok(counts.iter().fold(Exported::default(), |t, c| Exported {
        images: t.images + c.images,
        objects: t.objects + c.objects,
        parts: t.parts + c.parts,
    }))
}

/// The image's calibration: its `calibration_file`, or `calibration/CAM.json` (synth's).
fn calibration_of(
    data: &Path,
    camera: Option<&str>,
    entry: &crate::data::coco::CocoImage,
) -> Result<Option<Calibration>, DataError> {
    let path = match (&entry.calibration_file, camera) {
        (Some(f), _) => data.join(f),
        (None, Some(cam)) => data.join("calibration").join(format!("{cam}.json")),
        (None, None) => return Ok(None),
    };
    if !path.is_file() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    Ok(Some(
        Calibration::from_json(&text).map_err(|e| format!("{}: {e}", path.display()))?,
    ))
}

/// Distance from the camera to annotation `k`'s 3D centre (0 without a pose or calibration).
fn distance(coco: &CocoFile, k: usize, eye: Option<[f64; 3]>) -> f64 {
    match (coco.annotations.get(k).and_then(|a| a.pose.as_ref()), eye) {
        (Some(p), Some(e)) => (0..3)
            .map(|i| (p.centre[i] - e[i]).powi(2))
            .sum::<f64>()
            .sqrt(),
        _ => 0.0,
    }
}

fn write(path: &Path, text: &str) -> Result<(), DataError> {
    std::fs::write(path, text).map_err(|source| DataError::Io {
        path: path.to_path_buf(),
        source,
    })
}

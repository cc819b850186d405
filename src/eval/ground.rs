//! `eval ground`: how well footprints on the ground ([`crate::geometry::ground`]) and the
//! world map ([`crate::engine::world`]) match a synthetic dataset's 3D poses (each object's
//! footprint rectangle on the ground).
//!
//! - **Contact error**: per image, each estimate (a prediction above the score threshold, or
//!   with `--ground-truth-masks` each instance mask's boundary) is lifted to the ground and
//!   matched to the nearest unmatched true footprint of its class in that image, within
//!   [`MATCH_GATE_M`], most confident first. Its error is |estimated − true contact|, where
//!   the true contact is the footprint point nearest the camera. Errors are binned by that
//!   point's distance from the camera (0–3, 3–6, 6–10, 10–20 m): median and 90th percentile,
//!   and the median of the signed range error (estimated minus true distance from the camera;
//!   negative: the estimate lies nearer), which tells a bias from scatter, and the median
//!   distance of the estimated contact from the true footprint (0 inside it): small where the
//!   estimate lands on the object but at another point of it than its nearest.
//! - **Recall within 10 m**: of the true objects whose contact is within 10 m of a camera
//!   that sees them (an instance mask of ≥ [`MIN_VISIBLE_PX`] pixels), the share matched.
//! - **Occupancy within 10 m of the car**: the scene's grid ([`crate::engine::world::grid`])
//!   against the true footprints: false occupancy = truly free cells marked occupied / truly
//!   free cells; missed = truly occupied cells not marked occupied / truly occupied cells.
//! - **Parking** (`synth --scenario parking`): the share of scenes whose free slot has room
//!   for the car (no occupied cell in a car-wide strip down its middle), and the share of
//!   the slot marked occupied.
//!
//! `--ground-truth-masks` lifts the instance masks themselves: the method's own limit.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use serde::Serialize;

use crate::data::DataError;
use crate::data::coco::{CocoAnnotation, CocoFile};
use crate::data::dataset::Dataset;
use crate::engine::detection::Detection;
use crate::engine::rig::{EGO_OUTLINE, Rig};
use crate::engine::world::{CameraView, grid, lowest_edge_m};
use crate::eval::EvalError;
use crate::eval::detections::Prediction;
use crate::geometry::camera::Calibration;
use crate::geometry::ground::{
    Footprint, densify, distance_to_polygon, inside, nearest_on_polygon, rectangle,
};
use crate::geometry::mask::Rle;
use crate::geometry::shape::Point;

/// An estimate further than this from every true footprint of its class matches nothing.
pub const MATCH_GATE_M: f64 = 2.0;
/// A true object counts for recall where its mask has at least this many pixels.
pub const MIN_VISIBLE_PX: u64 = 200;
/// Distance bins of the contact error (m from the camera).
pub const BINS: [(f64, f64); 4] = [(0.0, 3.0), (3.0, 6.0), (6.0, 10.0), (10.0, 20.0)];

/// What is lifted.
pub enum Source<'a> {
    Predictions(&'a [Prediction]),
    GroundTruthMasks,
}

#[derive(Debug, Clone, Serialize)]
pub struct BinRow {
    pub from_m: f64,
    pub to_m: f64,
    pub matched: usize,
    pub median_m: Option<f64>,
    pub p90_m: Option<f64>,
    /// Median of (estimated − true) distance of the contact from the camera.
    pub median_range_error_m: Option<f64>,
    /// Median distance of the estimated contact from the true footprint (0 inside it).
    pub median_off_footprint_m: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct ParkingRow {
    pub scenes: usize,
    /// Scenes whose slot has room for the car: no occupied cell in a strip of the car's
    /// width + 0.2 m ([`PARK_STRIP_M`]) down the slot's middle, 0.1 m in from its ends.
    pub reported_free: usize,
    pub rate: f64,
    /// The share of the slot's cells marked occupied, averaged over the scenes.
    pub mean_occupied_share: f64,
}

/// The width a slot must keep clear for the ego car (its 1.76 m and 0.1 m each side).
pub const PARK_STRIP_M: f64 = 1.96;

#[derive(Debug, Clone, Serialize)]
pub struct GroundReport {
    pub source: String,
    pub images: usize,
    pub contact_error: Vec<BinRow>,
    pub objects_within_10m: usize,
    pub recall_within_10m: f64,
    pub false_occupancy_10m: f64,
    pub missed_occupancy_10m: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub parking: Option<ParkingRow>,
}

/// The matched estimates of one distance bin: contact error, signed range error, distance
/// off the true footprint (m), one of each per match.
#[derive(Debug, Clone, Default)]
struct BinSamples {
    error: Vec<f64>,
    range_error: Vec<f64>,
    off_footprint: Vec<f64>,
}

/// A lifted estimate: category, score, footprint.
type Estimate = (u64, f32, Footprint);

/// One true object of a scene.
struct Truth {
    category_id: u64,
    rect: [Point; 4],
}

fn quantile(sorted: &[f64], q: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    Some(sorted[i])
}

/// The 4 corners of every pixel of a mask's boundary, in image coordinates.
fn boundary_points(mask: &Rle) -> Vec<Point> {
    let (w, h) = (mask.width as usize, mask.height as usize);
    let bits = mask.to_bitmap(); // row-major
    let on = |x: i64, y: i64| {
        x >= 0
            && y >= 0
            && (x as usize) < w
            && (y as usize) < h
            && bits[y as usize * w + x as usize]
    };
    let mut out = Vec::new();
    for y in 0..h as i64 {
        for x in 0..w as i64 {
            if on(x, y) && !(on(x - 1, y) && on(x + 1, y) && on(x, y - 1) && on(x, y + 1)) {
                let (fx, fy) = (x as f64, y as f64);
                out.extend([
                    [fx, fy],
                    [fx + 1.0, fy],
                    [fx, fy + 1.0],
                    [fx + 1.0, fy + 1.0],
                ]);
            }
        }
    }
    out
}

/// The rig of a dataset's cameras: `calibration/{camera}.json` of every camera its images
/// name, with the ego car's outline.
pub fn dataset_rig(dir: &Path, coco: &CocoFile) -> Result<Rig, EvalError> {
    let mut cameras: Vec<Calibration> = Vec::new();
    for img in &coco.images {
        let cam = img
            .camera
            .as_deref()
            .ok_or_else(|| format!("image {} names no camera", img.id))?;
        if !cameras.iter().any(|c| c.name == cam) {
            let f = dir.join("calibration").join(format!("{cam}.json"));
            let t = std::fs::read_to_string(&f).map_err(|source| DataError::Io {
                path: f.clone(),
                source,
            })?;
            cameras.push(Calibration::from_json(&t).map_err(DataError::from)?);
        }
    }
    Ok(Rig::new("dataset".into(), cameras, EGO_OUTLINE.to_vec()))
}

/// Scores `source` on the dataset in `dir`: `coco` is its annotations.json (which must carry
/// synth's poses) and `ds` the same file as a [`Dataset`] (read by
/// [`Dataset::load_with_coco`]).
pub fn evaluate(
    dir: &Path,
    coco: &CocoFile,
    ds: &Dataset,
    source: Source<'_>,
    score_threshold: f32,
) -> Result<GroundReport, EvalError> {
    let rig = dataset_rig(dir, coco)?;
    // True objects by (scene, object id).
    let mut truth: BTreeMap<(u64, u16), Truth> = BTreeMap::new();
    let scene_of: HashMap<u64, (u64, usize)> = coco
        .images
        .iter()
        .filter_map(|i| {
            let k = rig.camera(i.camera.as_deref()?)?.0;
            Some((i.id, (i.scene?, k)))
        })
        .collect();
    for a in &coco.annotations {
        let (Some(pose), Some(oid), Some(&(scene, _))) =
            (&a.pose, a.object_id, scene_of.get(&a.image_id))
        else {
            continue;
        };
        truth.entry((scene, oid)).or_insert(Truth {
            category_id: a.category_id,
            rect: rectangle(
                [pose.centre[0], pose.centre[1]],
                pose.size[0],
                pose.size[1],
                pose.yaw_deg.to_radians(),
            ),
        });
    }
    if truth.is_empty() {
        return Err("the dataset has no 3D poses (eval ground needs a synth dataset)".into());
    }
    let masks: HashMap<u64, &Rle> = ds.annotations.iter().map(|a| (a.id, &a.mask)).collect();
    let mut by_image: HashMap<u64, Vec<&CocoAnnotation>> = HashMap::new();
    for a in &coco.annotations {
        by_image.entry(a.image_id).or_default().push(a);
    }
    let sizes: HashMap<u64, (f64, f64)> = coco
        .images
        .iter()
        .map(|i| (i.id, (i.width as f64, i.height as f64)))
        .collect();
    let edge = |cat: u64| lowest_edge_m(ds.categories.get(&cat).map_or("", String::as_str));

    // Estimates per image, lifted once (the contact errors and the grids both use them):
    // (category, score, footprint).
    let mut estimates: HashMap<u64, Vec<Estimate>> = HashMap::new();
    let cal_size = |k: usize| {
        let c = &rig.cameras[k].intrinsic;
        (c.width as f64, c.height as f64)
    };
    match &source {
        Source::Predictions(preds) => {
            for p in preds.iter().filter(|p| p.score >= score_threshold) {
                let Some(&(_, k)) = scene_of.get(&p.image_id) else {
                    continue;
                };
                let (w, h) = sizes.get(&p.image_id).copied().unwrap_or(cal_size(k));
                let (cw, ch) = cal_size(k);
                let outline: Vec<Point> = p
                    .shape
                    .outline()
                    .into_iter()
                    .map(|q| [q[0] * cw / w, q[1] * ch / h])
                    .collect();
                if let Some(f) = rig
                    .ground(k)
                    .lift_at(&densify(&outline, 2.0), edge(p.category_id))
                {
                    estimates
                        .entry(p.image_id)
                        .or_default()
                        .push((p.category_id, p.score, f));
                }
            }
        }
        Source::GroundTruthMasks => {
            for a in &coco.annotations {
                let (Some(&(_, k)), Some(m)) = (scene_of.get(&a.image_id), masks.get(&a.id)) else {
                    continue;
                };
                if m.area() < MIN_VISIBLE_PX {
                    continue;
                }
                if let Some(f) = rig
                    .ground(k)
                    .lift_at(&boundary_points(m), edge(a.category_id))
                {
                    estimates
                        .entry(a.image_id)
                        .or_default()
                        .push((a.category_id, 1.0, f));
                }
            }
        }
    }

    // Contact errors and recall.
    let mut samples: Vec<BinSamples> = vec![BinSamples::default(); BINS.len()];
    let (mut within, mut found) = (0usize, 0usize);
    for img in &coco.images {
        let Some(&(scene, k)) = scene_of.get(&img.id) else {
            continue;
        };
        let cam_pos = rig.ground(k).position();
        // The true objects this image shows.
        let mut shown: Vec<(u16, bool)> = by_image
            .get(&img.id)
            .into_iter()
            .flatten()
            .filter_map(|a| {
                let big = masks.get(&a.id).is_some_and(|m| m.area() >= MIN_VISIBLE_PX);
                Some((a.object_id?, big))
            })
            .collect();
        shown.sort();
        shown.dedup();
        let mut est: Vec<&Estimate> = estimates.get(&img.id).into_iter().flatten().collect();
        est.sort_by(|a, b| b.1.total_cmp(&a.1));
        let mut taken = vec![false; shown.len()];
        for (cat, _, f) in est {
            let best = shown
                .iter()
                .enumerate()
                .filter(|(i, (oid, _))| {
                    !taken[*i]
                        && truth
                            .get(&(scene, *oid))
                            .is_some_and(|t| t.category_id == *cat)
                })
                .map(|(i, (oid, _))| {
                    (
                        i,
                        distance_to_polygon(f.contact, &truth[&(scene, *oid)].rect),
                    )
                })
                .filter(|(_, d)| *d <= MATCH_GATE_M)
                .min_by(|a, b| a.1.total_cmp(&b.1));
            if let Some((i, off)) = best {
                taken[i] = true;
                let t = &truth[&(scene, shown[i].0)];
                let true_contact = nearest_on_polygon(cam_pos, &t.rect);
                let range = (true_contact[0] - cam_pos[0]).hypot(true_contact[1] - cam_pos[1]);
                let err = (f.contact[0] - true_contact[0]).hypot(f.contact[1] - true_contact[1]);
                let est_range = (f.contact[0] - cam_pos[0]).hypot(f.contact[1] - cam_pos[1]);
                if let Some(b) = BINS.iter().position(|(lo, hi)| range >= *lo && range < *hi) {
                    let s = &mut samples[b];
                    s.error.push(err);
                    s.range_error.push(est_range - range);
                    s.off_footprint.push(off);
                }
            }
        }
        for (i, (oid, big)) in shown.iter().enumerate() {
            let t = &truth[&(scene, *oid)];
            let c = nearest_on_polygon(cam_pos, &t.rect);
            if *big && (c[0] - cam_pos[0]).hypot(c[1] - cam_pos[1]) <= 10.0 {
                within += 1;
                found += taken[i] as usize;
            }
        }
    }
    let contact_error = BINS
        .iter()
        .zip(&mut samples)
        .map(|(&(from_m, to_m), s)| {
            for v in [&mut s.error, &mut s.range_error, &mut s.off_footprint] {
                v.sort_by(f64::total_cmp);
            }
            BinRow {
                from_m,
                to_m,
                matched: s.error.len(),
                median_m: quantile(&s.error, 0.5),
                p90_m: quantile(&s.error, 0.9),
                median_range_error_m: quantile(&s.range_error, 0.5),
                median_off_footprint_m: quantile(&s.off_footprint, 0.5),
            }
        })
        .collect();

    // Occupancy per scene, and the parking slots.
    let (occ, parking) = occupancy(coco, &rig, ds, &estimates, &truth);
    Ok(GroundReport {
        source: match source {
            Source::Predictions(_) => "predictions".into(),
            Source::GroundTruthMasks => "ground-truth masks".into(),
        },
        images: coco.images.len(),
        contact_error,
        objects_within_10m: within,
        recall_within_10m: if within > 0 {
            found as f64 / within as f64
        } else {
            0.0
        },
        false_occupancy_10m: occ.0,
        missed_occupancy_10m: occ.1,
        parking,
    })
}

/// (false occupancy, missed occupancy) within 10 m over all scenes, and the parking rows,
/// from the grid of each scene's lifted estimates.
fn occupancy(
    coco: &CocoFile,
    rig: &Rig,
    ds: &Dataset,
    estimates: &HashMap<u64, Vec<Estimate>>,
    truth: &BTreeMap<(u64, u16), Truth>,
) -> ((f64, f64), Option<ParkingRow>) {
    let frame = rig.grid_frame();
    let n = frame.cells as usize;
    let centres: Vec<Point> = (0..n * n)
        .map(|i| frame.centre((i / n) as u32, (i % n) as u32))
        .collect();
    let near: Vec<bool> = centres
        .iter()
        .map(|c| !inside(*c, &rig.ego) && distance_to_polygon(*c, &rig.ego) <= 10.0)
        .collect();
    let slots: HashMap<u64, [Point; 4]> = coco
        .info
        .as_ref()
        .and_then(|i| i.slots.as_ref())
        .map(|s| s.iter().map(|s| (s.scene, s.corners)).collect())
        .unwrap_or_default();
    let name = |cat: u64| ds.categories.get(&cat).cloned().unwrap_or_default();
    let mut scenes: BTreeMap<u64, Vec<&crate::data::coco::CocoImage>> = BTreeMap::new();
    for img in &coco.images {
        if let Some(s) = img.scene {
            scenes.entry(s).or_default().push(img);
        }
    }
    let (mut fp, mut free_total, mut missed, mut occ_total) = (0usize, 0usize, 0usize, 0usize);
    let (mut slot_scenes, mut slot_free, mut slot_share) = (0usize, 0usize, 0.0f64);
    for (scene, imgs) in scenes {
        let mut dets: Vec<Vec<Detection>> = Vec::new();
        let mut prints: Vec<Vec<Option<Footprint>>> = Vec::new();
        let mut views_at: Vec<(String, usize, u32, u32)> = Vec::new();
        for img in imgs {
            let Some((k, _)) = img.camera.as_deref().and_then(|c| rig.camera(c)) else {
                continue;
            };
            // The grid reads only a detection's class and the footprint.
            let (d, p): (Vec<Detection>, Vec<Option<Footprint>>) = estimates
                .get(&img.id)
                .into_iter()
                .flatten()
                .map(|(cat, score, f)| {
                    let d = Detection {
                        class: name(*cat),
                        class_id: 0,
                        score: *score,
                        bbox: [0.0; 4],
                        oriented_box: None,
                        ellipse: None,
                        polygon: None,
                        segmentation: None,
                        ground: None,
                    };
                    (d, Some(f.clone()))
                })
                .unzip();
            views_at.push((
                img.camera.clone().unwrap_or_default(),
                k,
                img.width,
                img.height,
            ));
            dets.push(d);
            prints.push(p);
        }
        let views: Vec<CameraView<'_>> = views_at
            .iter()
            .zip(&dets)
            .map(|((camera, k, w, h), d)| CameraView {
                camera,
                rig_index: *k,
                width: *w,
                height: *h,
                detections: d,
            })
            .collect();
        let (occupied, _free) = grid(rig, &views, &prints);
        let rects: Vec<&[Point; 4]> = truth
            .iter()
            .filter(|((s, _), _)| *s == scene)
            .map(|(_, t)| &t.rect)
            .collect();
        for i in 0..n * n {
            if !near[i] {
                continue;
            }
            let truly = rects.iter().any(|r| inside(centres[i], *r));
            if truly {
                occ_total += 1;
                missed += !occupied[i] as usize;
            } else {
                free_total += 1;
                fp += occupied[i] as usize;
            }
        }
        if let Some(slot) = slots.get(&scene) {
            slot_scenes += 1;
            let c = [
                slot.iter().map(|p| p[0]).sum::<f64>() / 4.0,
                slot.iter().map(|p| p[1]).sum::<f64>() / 4.0,
            ];
            let (w, l) = (
                (slot[0][0] - slot[1][0])
                    .abs()
                    .max((slot[0][0] - slot[3][0]).abs()),
                (slot[0][1] - slot[3][1])
                    .abs()
                    .max((slot[0][1] - slot[1][1]).abs()),
            );
            let strip = rectangle(c, PARK_STRIP_M.min(w), l - 2.0 * frame.cell_m, 0.0);
            let blocked = (0..n * n).any(|i| occupied[i] && inside(centres[i], &strip));
            slot_free += !blocked as usize;
            let cells: Vec<usize> = (0..n * n).filter(|&i| inside(centres[i], slot)).collect();
            let marked = cells.iter().filter(|&&i| occupied[i]).count();
            slot_share += marked as f64 / cells.len().max(1) as f64;
        }
    }
    let ratio = |a: usize, b: usize| if b > 0 { a as f64 / b as f64 } else { 0.0 };
    let parking = (slot_scenes > 0).then(|| ParkingRow {
        scenes: slot_scenes,
        reported_free: slot_free,
        rate: ratio(slot_free, slot_scenes),
        mean_occupied_share: slot_share / slot_scenes.max(1) as f64,
    });
    ((ratio(fp, free_total), ratio(missed, occ_total)), parking)
}

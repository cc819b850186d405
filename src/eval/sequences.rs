//! `eval tracks --data DIR`: the tracker ([`crate::engine::track`]) run over a
//! `synth --scenario sequence` dataset, one frame set after another with the sequence's times
//! and ego motion (as a client of `StreamFrames` sends them), and scored against the
//! dataset's identities ([`crate::eval::tracks`]).
//!
//! - Detections: a model's (`Source::Model`, the server's pipeline: decode, batch of the four
//!   cameras, NMS, world map) or the instance masks themselves (`Source::GroundTruth`: each
//!   mask of at least [`MIN_VISIBLE_PX`] pixels as a 24-ray polar polygon fitted to it, score
//!   1): the tracker's own limit, with perfect detections in the representation it is fed.
//! - Truth per frame set: every object some camera shows with at least [`MIN_VISIBLE_PX`]
//!   pixels, at its footprint's centre, its camera the one that shows most of it.
//! - Hypotheses: the confirmed tracks of each set (tentative ones are not yet reported; lost
//!   ones coast unseen).
//! - A truth object and a track pair within `gate` of each other: a tracked position is the
//!   centre of the footprint points the cameras see (the near side of a car), so a vehicle's
//!   gate is its half length (2.5 m), a person's 1 m.
//! - Speed error: over the matched pairs of confirmed tracks and objects whose footprint
//!   centre lies within 10 m of the car's outline (per class: the people's row is the one the
//!   target speaks of), the median of |speed − true speed| and of the
//!   velocity error's length ‖v − v_true‖ (m/s, over the ground).

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use serde::Serialize;

use crate::data::coco::CocoFile;
use crate::data::dataset::Dataset;
use crate::engine::detection::Detection;
use crate::engine::rig::Rig;
use crate::engine::track::{EgoMotion, TrackState, Tracker, TrackerConfig};
use crate::engine::world::{Placed, WorldObject, locate};
use crate::eval::EvalError;
use crate::eval::fit::{Fits, Instance};
use crate::eval::ground::{MIN_VISIBLE_PX, dataset_rig};
use crate::eval::tracks::{MotMetrics, TrackPoint, mot_with};
use crate::geometry::ground::distance_to_polygon;

/// Where the detections come from.
pub enum Source<'a> {
    /// A graph run over each frame set (score threshold: the tracker's low score).
    Model(&'a Path),
    GroundTruth,
}

/// A person's and a vehicle's gates (m).
pub const PERSON_GATE_M: f64 = 1.0;
pub const VEHICLE_GATE_M: f64 = 2.5;
/// People this near the car's outline count for the speed error (m).
pub const SPEED_RANGE_M: f64 = 10.0;

#[derive(Debug, Clone, Serialize)]
pub struct ClassRow {
    pub class: String,
    #[serde(flatten)]
    pub mot: MotMetrics,
    /// Matched pairs within [`SPEED_RANGE_M`] of the car, with velocities.
    pub speed_pairs: usize,
    pub median_speed_error_mps: Option<f64>,
    pub median_velocity_error_mps: Option<f64>,
}

#[derive(Debug, Clone, Serialize)]
pub struct SequenceReport {
    pub source: String,
    pub sequences: usize,
    pub frame_sets: usize,
    pub rows: Vec<ClassRow>,
}

/// The truth and the tracks as track points (`eval tracks --truth --tracks` reads them back).
pub struct Points {
    pub truth: Vec<TrackPoint>,
    pub tracks: Vec<TrackPoint>,
}

/// The tracks of `source` over the dataset in `dir`, scored against its truth.
pub fn run(dir: &Path, source: &Source<'_>) -> Result<(SequenceReport, Points), EvalError> {
    let (ds, coco) = Dataset::load_with_coco(dir)?;
    let seqs = coco
        .info
        .as_ref()
        .and_then(|i| i.sequences.clone())
        .ok_or("the dataset has no sequences (make one with synth --scenario sequence)")?;
    let rig = dataset_rig(dir, &coco)?;
    let truth = truth_points(&coco, &ds, &rig)?;
    let mut model = match source {
        Source::Model(path) => Some(Detector::new(path)?),
        Source::GroundTruth => None,
    };
    // Images of each scene, by rig index.
    let mut scenes: BTreeMap<u64, Vec<(usize, &crate::data::coco::CocoImage)>> = BTreeMap::new();
    for img in &coco.images {
        let (Some(scene), Some(cam)) = (img.scene, img.camera.as_deref()) else {
            continue;
        };
        let (k, _) = rig
            .camera(cam)
            .ok_or_else(|| format!("image {}: camera {cam} has no calibration", img.id))?;
        scenes.entry(scene).or_default().push((k, img));
    }
    let masks: HashMap<u64, Vec<&crate::data::dataset::Annotation>> =
        ds.annotations.iter().fold(HashMap::new(), |mut m, a| {
            m.entry(a.image_id).or_insert_with(Vec::new).push(a);
            m
        });
    let mut hyps = Vec::new();
    let mut frame_sets = 0;
    for seq in &seqs {
        let mut tracker = Tracker::new(TrackerConfig::default());
        let ego = EgoMotion::Twist {
            speed_mps: seq.ego_speed_mps,
            yaw_rate_rps: seq.ego_yaw_rate_rps,
        };
        for scene in seq.first_scene..seq.first_scene + seq.frames {
            let Some(views) = scenes.get(&scene) else {
                continue;
            };
            let t_ns = views
                .first()
                .and_then(|(_, i)| i.timestamp_ns)
                .ok_or_else(|| format!("scene {scene} has no timestamp_ns"))?;
            let mut dets: Vec<Vec<Detection>> = match &mut model {
                Some(m) => m.detect(&ds, views)?,
                None => views
                    .iter()
                    .map(|(_, img)| truth_detections(&ds, masks.get(&img.id)))
                    .collect(),
            };
            let objects = world_objects(&rig, views, &mut dets);
            let tracks = tracker
                .update(t_ns, Some(ego), &objects)
                .map_err(|e| format!("scene {scene}: {e}"))?;
            frame_sets += 1;
            for t in tracks.iter().filter(|t| t.state == TrackState::Confirmed) {
                hyps.push(TrackPoint {
                    frame: scene,
                    id: seq.sequence * 1_000_000 + t.id,
                    x: t.position[0],
                    y: t.position[1],
                    class: Some(t.class.clone()),
                    camera: None,
                    vx: Some(t.velocity[0]),
                    vy: Some(t.velocity[1]),
                });
            }
        }
    }
    let rows = score(&truth, &hyps, &rig, &gate);
    let report = SequenceReport {
        source: match source {
            Source::Model(p) => p.display().to_string(),
            Source::GroundTruth => "ground-truth masks (24-ray polygons)".into(),
        },
        sequences: seqs.len(),
        frame_sets,
        rows,
    };
    Ok((
        report,
        Points {
            truth,
            tracks: hyps,
        },
    ))
}

/// The truth of the sequence dataset in `dir` (as [`run`] scores against it).
pub fn truth(dir: &Path) -> Result<Vec<TrackPoint>, EvalError> {
    let (ds, coco) = Dataset::load_with_coco(dir)?;
    let rig = dataset_rig(dir, &coco)?;
    truth_points(&coco, &ds, &rig)
}

/// The truth: per scene, each object shown with ≥ [`MIN_VISIBLE_PX`] pixels somewhere.
fn truth_points(coco: &CocoFile, ds: &Dataset, rig: &Rig) -> Result<Vec<TrackPoint>, EvalError> {
    let img: HashMap<u64, &crate::data::coco::CocoImage> =
        coco.images.iter().map(|i| (i.id, i)).collect();
    let area: HashMap<u64, u64> = ds
        .annotations
        .iter()
        .map(|a| (a.id, a.mask.area()))
        .collect();
    // (scene, track) → (largest area, point).
    let mut best: BTreeMap<(u64, u64), (u64, TrackPoint)> = BTreeMap::new();
    for a in &coco.annotations {
        let (Some(track), Some(pose), Some(v), Some(i)) =
            (a.track_id, &a.pose, a.velocity, img.get(&a.image_id))
        else {
            continue;
        };
        let (Some(scene), px) = (i.scene, area.get(&a.id).copied().unwrap_or(0)) else {
            continue;
        };
        if px < MIN_VISIBLE_PX || i.camera.as_deref().and_then(|c| rig.camera(c)).is_none() {
            continue;
        }
        let point = TrackPoint {
            frame: scene,
            id: track,
            x: pose.centre[0],
            y: pose.centre[1],
            class: ds.categories.get(&a.category_id).cloned(),
            camera: i.camera.clone(),
            vx: Some(v[0]),
            vy: Some(v[1]),
        };
        let e = best.entry((scene, track)).or_insert((0, point.clone()));
        if px > e.0 {
            *e = (px, point);
        }
    }
    if best.is_empty() {
        return Err("the dataset's annotations carry no track_id/velocity".into());
    }
    Ok(best.into_values().map(|(_, p)| p).collect())
}

/// One image's instance masks as detections: 24-ray polygons, score 1.
fn truth_detections(
    ds: &Dataset,
    masks: Option<&Vec<&crate::data::dataset::Annotation>>,
) -> Vec<Detection> {
    masks
        .into_iter()
        .flatten()
        .filter(|a| a.mask.area() >= MIN_VISIBLE_PX)
        .filter_map(|a| {
            let class = ds.categories.get(&a.category_id)?.clone();
            let fits = Instance::from_rle(&a.mask)?.fit(1.0, 1.0, &[24]);
            let crate::geometry::shape::Shape::Polygon(poly) =
                Fits::polygon_shape(fits.polygons.first()?)
            else {
                return None;
            };
            Some(Detection {
                class,
                class_id: a.category_id as usize,
                score: 1.0,
                bbox: fits.bbox,
                oriented_box: None,
                ellipse: None,
                polygon: Some(poly),
                segmentation: None,
                ground: None,
            })
        })
        .collect()
}

fn world_objects(
    rig: &Rig,
    views: &[(usize, &crate::data::coco::CocoImage)],
    dets: &mut [Vec<Detection>],
) -> Vec<WorldObject> {
    let mut placed: Vec<Placed<'_>> = views
        .iter()
        .zip(dets.iter_mut())
        .map(|((k, img), d)| Placed {
            camera: img.camera.as_deref().unwrap_or(""),
            rig_index: *k,
            width: img.width,
            height: img.height,
            detections: d,
        })
        .collect();
    locate(rig, &mut placed).objects
}

/// A graph and its pipeline, run over one frame set at a time.
struct Detector {
    pipeline: crate::engine::pipeline::Pipeline,
    options: crate::engine::options::DetectOptions,
}

impl Detector {
    fn new(path: &Path) -> Result<Detector, EvalError> {
        let m = crate::engine::model::Model::load(
            path,
            &crate::engine::model::SessionOptions {
                intra_threads: 0,
                intra_op_spinning: true,
                ..Default::default()
            },
        )?;
        Ok(Detector {
            pipeline: crate::engine::pipeline::Pipeline::new(m),
            options: crate::engine::options::DetectOptions::with_overrides(
                Some(TrackerConfig::default().low_score),
                None,
                None,
                None,
            ),
        })
    }

    fn detect(
        &mut self,
        ds: &Dataset,
        views: &[(usize, &crate::data::coco::CocoImage)],
    ) -> Result<Vec<Vec<Detection>>, EvalError> {
        let bytes = views
            .iter()
            .map(|(_, img)| {
                let path = ds.root.join(&img.file_name);
                std::fs::read(&path)
                    .map_err(|source| crate::data::DataError::Io { path, source }.into())
            })
            .collect::<Result<Vec<_>, EvalError>>()?;
        let bytes: Vec<&[u8]> = bytes.iter().map(Vec::as_slice).collect();
        let (results, _) = self.pipeline.detect_encoded(
            &bytes,
            crate::engine::preprocess::DEFAULT_LIMITS,
            true,
            &self.options,
        )?;
        Ok(results.into_iter().map(|r| r.detections).collect())
    }
}

/// The gate of a truth point: a person's or a vehicle's.
pub fn gate(p: &TrackPoint) -> f64 {
    if p.class
        .as_deref()
        .is_some_and(crate::engine::world::is_vehicle)
    {
        VEHICLE_GATE_M
    } else {
        PERSON_GATE_M
    }
}

/// The rows: all classes, then each class; a truth point pairs within `gate` of it.
pub fn score(
    truth: &[TrackPoint],
    hyps: &[TrackPoint],
    rig: &Rig,
    gate: &dyn Fn(&TrackPoint) -> f64,
) -> Vec<ClassRow> {
    let mut classes: Vec<String> = truth.iter().filter_map(|t| t.class.clone()).collect();
    classes.sort();
    classes.dedup();
    let mut rows = vec![row("all", truth, hyps, rig, gate)];
    for c in classes {
        let of = |v: &[TrackPoint]| -> Vec<TrackPoint> {
            v.iter()
                .filter(|t| t.class.as_deref() == Some(&c))
                .cloned()
                .collect()
        };
        rows.push(row(&c, &of(truth), &of(hyps), rig, gate));
    }
    rows
}

fn row(
    class: &str,
    truth: &[TrackPoint],
    hyps: &[TrackPoint],
    rig: &Rig,
    gate: &dyn Fn(&TrackPoint) -> f64,
) -> ClassRow {
    let (mut speed, mut velocity) = (Vec::new(), Vec::new());
    let m = mot_with(truth, hyps, gate, |o, h| {
        if let (Some(ox), Some(oy), Some(hx), Some(hy)) = (o.vx, o.vy, h.vx, h.vy)
            && distance_to_polygon([o.x, o.y], &rig.ego) <= SPEED_RANGE_M
        {
            speed.push((hx.hypot(hy) - ox.hypot(oy)).abs());
            velocity.push((hx - ox).hypot(hy - oy));
        }
    });
    ClassRow {
        class: class.into(),
        mot: m,
        speed_pairs: speed.len(),
        median_speed_error_mps: median(&mut speed),
        median_velocity_error_mps: median(&mut velocity),
    }
}

fn median(v: &mut [f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    Some(v[v.len() / 2])
}

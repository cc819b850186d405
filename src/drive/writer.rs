//! The last stage of a run: each batch's heads into detections (NMS), then, once a chunk's
//! last batch is back, its world maps, table rows and annotations, written as the chunk's
//! two files (the table last: it marks the chunk done).

use std::collections::HashMap;

use rayon::prelude::*;

use crate::drive::DriveError;
use crate::drive::annotate::AnnotationWriter;
use crate::drive::job::{ChunkInfo, Done, ProcessOptions};
use crate::drive::parts::{self, ChunkStats, Layout, SkippedFrame};
use crate::drive::source::Recording;
use crate::drive::table::{self, Row};
use crate::engine::detection::{Detection, Segmentation};
use crate::engine::pipeline::{first_slots, postprocess_frame};
use crate::engine::track::{Track, TrackState, Tracker, TrackerConfig};
use crate::engine::world::{self, Placed};
use std::sync::mpsc::Receiver;

/// The main stage's context.
pub(super) struct Writer<'a> {
    pub(super) opts: &'a ProcessOptions,
    pub(super) layout: &'a Layout,
    pub(super) recs: &'a [Recording],
    pub(super) spec: &'a crate::engine::contract::ModelSpec,
    pub(super) rig_index: Option<&'a [usize]>,
}

/// One frame's answer.
struct FrameResult {
    width: u32,
    height: u32,
    detections: Vec<Detection>,
}

impl Writer<'_> {
    pub(super) fn run(
        &self,
        rx: Receiver<Done>,
        frames_processed: &mut u64,
        tick: &dyn Fn(u64),
    ) -> Result<(), DriveError> {
        let mut results: HashMap<(usize, usize), FrameResult> = HashMap::new();
        let mut failed: Vec<((usize, usize), String)> = Vec::new();
        for d in rx {
            match d {
                Done::Batch {
                    keys,
                    frames,
                    heads,
                } => {
                    let slots = first_slots(frames.iter());
                    let outs: Vec<_> = (0..frames.len())
                        .into_par_iter()
                        .map(|i| {
                            postprocess_frame(
                                self.spec,
                                &heads,
                                slots[i],
                                &frames[i],
                                &self.opts.detect,
                            )
                        })
                        .collect();
                    for ((k, f), out) in keys.into_iter().zip(&frames).zip(outs) {
                        match out {
                            Ok(detections) => {
                                results.insert(
                                    k,
                                    FrameResult {
                                        width: f.width,
                                        height: f.height,
                                        detections,
                                    },
                                );
                            }
                            Err(e) => failed.push((k, e.to_string())),
                        }
                    }
                    *frames_processed += frames.len() as u64;
                    tick(*frames_processed);
                }
                Done::ChunkEnd(mut info) => {
                    let cams = &self.opts.sets.topics.cameras;
                    for ((si, fi), reason) in failed.drain(..) {
                        let (index, _, frames) = &info.sets[si];
                        let (cam, ts) = frames[fi];
                        info.skipped.push(SkippedFrame {
                            camera: cams[cam].clone(),
                            frame_set: *index,
                            timestamp_ns: ts,
                            reason,
                        });
                    }
                    self.write_chunk(info, &mut results)?;
                    results.clear();
                }
            }
        }
        Ok(())
    }

    /// A chunk's rows and annotations, written as its two files (the table last).
    fn write_chunk(
        &self,
        info: ChunkInfo,
        results: &mut HashMap<(usize, usize), FrameResult>,
    ) -> Result<(), DriveError> {
        let rec = &self.recs[info.rec].name;
        let cams = &self.opts.sets.topics.cameras;
        let mut rows = Vec::new();
        let mut ann = if self.opts.annotations {
            Some(AnnotationWriter::new(cams)?)
        } else {
            None
        };
        let mut frames = 0u64;
        // A tracker per chunk: the same tracks whichever run or shard writes the chunk.
        let mut tracker = self
            .opts
            .track
            .then(|| Tracker::new(TrackerConfig::default()));
        for (si, (index, set_ts, set_frames)) in info.sets.iter().enumerate() {
            // This set's frames that have an answer, in camera order.
            let mut mine: Vec<(usize, i64, FrameResult)> = set_frames
                .iter()
                .enumerate()
                .filter_map(|(fi, &(cam, ts))| results.remove(&(si, fi)).map(|r| (cam, ts, r)))
                .collect();
            frames += mine.len() as u64;
            let mut objects: HashMap<(usize, usize), u32> = HashMap::new();
            let mut tracked: HashMap<(String, usize), Track> = HashMap::new();
            let mut world_map = None;
            if let (Some(rig), Some(ix)) = (&self.opts.rig, self.rig_index) {
                let mut placed: Vec<Placed<'_>> = mine
                    .iter_mut()
                    .map(|(cam, _, r)| Placed {
                        camera: &cams[*cam],
                        rig_index: ix[*cam],
                        width: r.width,
                        height: r.height,
                        detections: &mut r.detections,
                    })
                    .collect();
                let w = world::locate(rig, &mut placed);
                drop(placed);
                for (k, o) in w.objects.iter().enumerate() {
                    for (c, d) in &o.sources {
                        if let Some(pos) = mine.iter().position(|(cam, _, _)| cams[*cam] == *c) {
                            objects.insert((pos, *d), k as u32);
                        }
                    }
                }
                if let Some(t) = &mut tracker {
                    tracked = track_of(t, *set_ts, &w, info.chunk)?;
                }
                world_map = Some(w);
            }
            for (pos, (cam, ts, r)) in mine.iter().enumerate() {
                for (k, d) in r.detections.iter().enumerate() {
                    let object = objects.get(&(pos, k)).copied();
                    let object_position = object
                        .and_then(|o| world_map.as_ref().map(|w| w.objects[o as usize].position));
                    let track = tracked.get(&(cams[*cam].clone(), k));
                    rows.push(row(
                        self.spec,
                        rec,
                        *index,
                        *set_ts,
                        &cams[*cam],
                        *ts,
                        r,
                        k,
                        d,
                        object,
                        object_position,
                        track,
                    ));
                }
                if let Some(a) = &mut ann {
                    a.image(*cam, *ts, &r.detections)?;
                }
            }
            if let (Some(a), Some(w), Some(rig)) = (&mut ann, &world_map, &self.opts.rig) {
                a.map(*set_ts, w, &rig.ego)?;
            }
        }
        let stats = ChunkStats {
            recording: rec.clone(),
            chunk: info.chunk,
            sets: info.sets.len() as u64,
            frames,
            detections: rows.len() as u64,
            unmatched: info.unmatched,
            skipped: info.skipped,
        };
        if let Some(a) = ann {
            let key = self.layout.chunk_annotations(rec, info.chunk);
            self.layout.store.put(&key, a.finish()?)?;
        }
        let kv = vec![(
            parts::CHUNK_KEY.to_string(),
            serde_json::to_string(&stats).map_err(|e| DriveError::Output(e.to_string()))?,
        )];
        let bytes = table::write([table::batch(&rows)?], kv)?;
        let key = self.layout.chunk_table(rec, info.chunk);
        self.layout.store.put(&key, bytes)
    }
}

/// One table row.
#[allow(clippy::too_many_arguments)]
fn row(
    spec: &crate::engine::contract::ModelSpec,
    rec: &str,
    frame_set: u64,
    timestamp_ns: i64,
    camera: &str,
    frame_ts: i64,
    r: &FrameResult,
    k: usize,
    d: &Detection,
    object: Option<u32>,
    object_position: Option<[f64; 2]>,
    track: Option<&Track>,
) -> Row {
    let params = if let Some(o) = &d.oriented_box {
        vec![o.cx, o.cy, o.w, o.h, o.angle_deg]
    } else if let Some(e) = &d.ellipse {
        vec![e.cx, e.cy, e.a, e.b, e.angle_deg]
    } else {
        Vec::new()
    };
    let rle = match &d.segmentation {
        Some(Segmentation::Rle(m)) => Some(m.counts.clone()),
        _ => None,
    };
    Row {
        recording: rec.to_string(),
        frame_set,
        timestamp_ns,
        camera: camera.to_string(),
        frame_timestamp_ns: frame_ts,
        image_width: r.width,
        image_height: r.height,
        detection: k as u32,
        class: d.class.clone(),
        class_id: d.class_id as u32,
        score: d.score,
        bbox: d.bbox,
        representation: spec.representation.as_str().to_string(),
        params,
        polygon: d.shape().outline().into_iter().flatten().collect(),
        rle,
        contact: d.ground.as_ref().map(|g| g.contact),
        distance_m: d.ground.as_ref().map(|g| g.distance_m),
        bearing_deg: d.ground.as_ref().map(|g| g.bearing_deg),
        footprint: d
            .ground
            .as_ref()
            .map(|g| g.outline.iter().flatten().copied().collect())
            .unwrap_or_default(),
        object,
        object_position,
        track: track.map(|t| t.id),
        track_state: track.map(|t| match t.state {
            TrackState::Tentative => "tentative",
            TrackState::Confirmed => "confirmed",
            TrackState::Lost => "lost",
        }),
        track_position: track.map(|t| t.position),
        track_velocity: track.map(|t| t.velocity),
        model: spec.name.clone(),
    }
}

/// Tracks per chunk are numbered from `chunk · TRACK_ID_STRIDE`: unique in the recording (a
/// chunk births at most 256 tracks a set, so 10⁹ ids last 3.9 million sets).
pub const TRACK_ID_STRIDE: u64 = 1_000_000_000;

/// One set taken into the chunk's tracker: each matched track by the `(camera, detection)`
/// it was made from, its id made unique in the recording.
fn track_of(
    tracker: &mut Tracker,
    set_ts: i64,
    w: &world::World,
    chunk: u64,
) -> Result<HashMap<(String, usize), Track>, DriveError> {
    // Sets come in time order; a clock that steps back starts the chunk's tracks over.
    let tracks = match tracker.update(set_ts, None, &w.objects) {
        Ok(t) => t,
        Err(e) => {
            tracing::warn!(error = %e, "tracks start over");
            *tracker = Tracker::new(TrackerConfig::default());
            tracker
                .update(set_ts, None, &w.objects)
                .map_err(|e| DriveError::Output(e.to_string()))?
        }
    };
    let mut out = HashMap::new();
    for mut t in tracks {
        t.id += chunk * TRACK_ID_STRIDE;
        for s in std::mem::take(&mut t.sources) {
            out.insert(s, t.clone());
        }
    }
    Ok(out)
}

//! One run over recordings: four stages on their own threads, joined by bounded channels, so
//! that reading, JPEG decoding, ONNX Runtime and writing overlap:
//!
//! ```text
//! reader (sets of this shard's undone chunks) → preprocess (rayon: decode + resize a batch)
//!   → inference (the one Pipeline's session) → main (postprocess, world map, rows,
//!   annotations; a chunk's files when its last batch is back)
//! ```
//!
//! Each stage is the engine's ([`crate::engine::pipeline`]): the answers are `/v1`'s.

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::drive::DriveError;
use crate::drive::annotate::{self, AnnotationWriter};
use crate::drive::matcher::{MatchedSet, Payload};
use crate::drive::parts::{self, ChunkStats, Layout, Shard, SkippedFrame};
use crate::drive::source::{self, Recording, SetOptions};
use crate::drive::store::{self, Store};
use crate::drive::table::{self, Row};
use crate::engine::detection::{Detection, Segmentation};
use crate::engine::model::{HeadOutput, Model, SessionOptions};
use crate::engine::options::DetectOptions;
use crate::engine::pipeline::{Pipeline, PreparedFrame, postprocess, prepare_encoded, prepare_raw};
use crate::engine::preprocess::{ImageLimits, Preprocessor};
use crate::engine::rig::Rig;
use crate::engine::world::{self, Placed};

/// What a run does.
#[derive(Clone)]
pub struct ProcessOptions {
    pub model: PathBuf,
    pub session: SessionOptions,
    /// Files, folders or object-storage URLs ([`source::recordings`]).
    pub inputs: Vec<String>,
    /// A local folder or an object-storage URL ([`crate::drive::store`]).
    pub out: String,
    pub sets: SetOptions,
    /// Frames per ONNX Runtime batch (frame sets are batched together).
    pub batch: usize,
    /// Sets per chunk: the unit of resuming and of sharding.
    pub chunk_sets: u64,
    pub shard: Shard,
    pub detect: DetectOptions,
    pub limits: ImageLimits,
    pub dct_scaling: bool,
    /// With a rig: each detection's ground contact and the merged objects (and the map topic).
    pub rig: Option<Arc<Rig>>,
    /// Write the annotations MCAP.
    pub annotations: bool,
    pub progress: bool,
}

/// One recording's share of a shard's output.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct RecordingSummary {
    pub name: String,
    pub chunks: u64,
    pub sets: u64,
    pub frames: u64,
    pub detections: u64,
    /// Frames that found no set, by camera (summed over this shard's chunks).
    pub unmatched: BTreeMap<String, u64>,
    pub skipped: Vec<SkippedFrame>,
    /// Image topics that are none of the cameras.
    pub ignored_topics: Vec<String>,
    /// Why the recording's file ended early, if it did (what it held was processed).
    pub read_error: Option<String>,
}

/// What a shard wrote (also `summary/part-K-of-N.json`).
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct Summary {
    pub schema: String,
    pub shard: String,
    pub model: String,
    pub cameras: Vec<String>,
    pub recordings: Vec<RecordingSummary>,
    /// Chunks done by an earlier run that this one skipped.
    pub resumed_chunks: u64,
    /// Frames this run processed, its time from the model being loaded, and their rate.
    pub frames_processed: u64,
    pub seconds: f64,
    pub frames_per_s: f64,
}

/// What the reader hands on: this shard's sets as they are matched, and the end of each of
/// its chunks (sets stream through, so memory holds a few sets, not a chunk).
enum Work {
    Set(MatchedSet),
    ChunkEnd {
        rec: usize,
        chunk: u64,
        unmatched: Vec<u64>,
    },
}

/// What the main stage needs of a chunk once all its batches are back.
struct ChunkInfo {
    rec: usize,
    chunk: u64,
    sets: Vec<SetInfo>,
    unmatched: Vec<u64>,
    skipped: Vec<SkippedFrame>,
}

/// Per set: index, time, and per frame (camera, time).
type SetInfo = (u64, i64, Vec<(usize, i64)>);

enum Stage {
    Batch {
        keys: Vec<(usize, usize)>,
        frames: Vec<PreparedFrame>,
    },
    ChunkEnd(ChunkInfo),
}

enum Done {
    Batch {
        keys: Vec<(usize, usize)>,
        frames: Vec<PreparedFrame>,
        heads: Vec<HeadOutput>,
    },
    ChunkEnd(ChunkInfo),
}

/// Runs this shard over the recordings of `opts.inputs` (resuming an earlier run's chunks).
pub fn process(opts: &ProcessOptions) -> Result<Summary, DriveError> {
    let layout = Layout {
        store: Arc::new(Store::open(&opts.out)?),
        shard: opts.shard,
    };
    if let Some(b) = layout.store.get(&layout.summary())? {
        // This shard finished before: nothing is left to do.
        let mut s: Summary = serde_json::from_slice(&b)
            .map_err(|e| DriveError::Output(format!("{}: {e}", layout.summary())))?;
        s.resumed_chunks = s.recordings.iter().map(|r| r.chunks).sum();
        s.frames_processed = 0;
        s.seconds = 0.0;
        s.frames_per_s = 0.0;
        return Ok(s);
    }
    let recs = source::recordings(&opts.inputs)?;
    let cameras = &opts.sets.topics.cameras;
    if cameras.is_empty() {
        return Err(DriveError::Input("no cameras to read".into()));
    }
    let rig_index: Option<Vec<usize>> = match &opts.rig {
        Some(rig) => Some(
            cameras
                .iter()
                .map(|c| rig.camera_index(c).map_err(DriveError::Input))
                .collect::<Result<_, _>>()?,
        ),
        None => None,
    };
    let done: Vec<Vec<u64>> = recs
        .iter()
        .map(|r| layout.done_chunks(&r.name))
        .collect::<Result<_, _>>()?;
    let model = Model::load(&opts.model, &opts.session)?;
    let pipeline = Pipeline::new(model);
    let spec = pipeline.spec().clone();
    let t0 = Instant::now();
    let total: u64 = recs.iter().map(|r| source::size(r, cameras)).sum();
    let bar = progress_bar(opts.progress, total);
    let bytes_read = AtomicU64::new(0);
    let stop = AtomicBool::new(false);
    let mut frames_processed = 0u64;
    let mut reports = Vec::new();
    let result: Result<(), DriveError> = std::thread::scope(|s| {
        // About two batches of frames in flight from the reader.
        let cams = opts.sets.topics.cameras.len().max(1);
        let (job_tx, job_rx) = sync_channel::<Work>((2 * opts.batch / cams).max(2));
        let (stage_tx, stage_rx) = sync_channel::<Stage>(2);
        let (done_tx, done_rx) = sync_channel::<Done>(2);
        let reader = s.spawn(|| read_all(&recs, &done, opts, &bytes_read, &stop, job_tx));
        s.spawn(|| preprocess_stage(opts, &spec.input, job_rx, stage_tx));
        let mut pipeline = pipeline;
        let infer = s.spawn(move || infer_stage(&mut pipeline, stage_rx, done_tx));
        let ctx = Writer {
            opts,
            layout: &layout,
            recs: &recs,
            spec: &spec,
            rig_index: rig_index.as_deref(),
        };
        let main = ctx.run(done_rx, &mut frames_processed, &|frames| {
            if let Some(b) = &bar {
                b.set_position(bytes_read.load(Ordering::Relaxed));
                let secs = t0.elapsed().as_secs_f64().max(1e-9);
                b.set_message(format!(
                    "{frames} frames, {:.1} frames/s",
                    frames as f64 / secs
                ));
            }
        });
        if main.is_err() {
            stop.store(true, Ordering::Relaxed);
        }
        let infer = infer
            .join()
            .unwrap_or_else(|_| Err(DriveError::Output("the inference thread panicked".into())));
        match reader.join() {
            Ok(Ok(r)) => reports = r,
            Ok(Err(e)) => return Err(e),
            Err(_) => return Err(DriveError::Output("the reader thread panicked".into())),
        }
        main?;
        infer
    });
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    result?;
    let seconds = t0.elapsed().as_secs_f64();
    let mut summary = finish(&layout, &recs, &reports, opts, &spec.name)?;
    summary.resumed_chunks = done.iter().map(|d| d.len() as u64).sum();
    summary.frames_processed = frames_processed;
    summary.seconds = seconds;
    summary.frames_per_s = frames_processed as f64 / seconds.max(1e-9);
    let json =
        serde_json::to_vec_pretty(&summary).map_err(|e| DriveError::Output(e.to_string()))?;
    layout.store.put(&layout.summary(), json)?;
    layout.store.delete_all(&layout.work())?;
    if !store::is_url(&opts.out) {
        // The local store leaves the folders; other shards may still be working beside this
        // one, so only an empty _work/ goes.
        let work = PathBuf::from(&opts.out).join("_work");
        let _ = std::fs::remove_dir_all(work.join(opts.shard.name()));
        let _ = std::fs::remove_dir(work);
    }
    Ok(summary)
}

fn progress_bar(on: bool, total: u64) -> Option<indicatif::ProgressBar> {
    if !on {
        return None;
    }
    let b = indicatif::ProgressBar::new(total);
    let style = indicatif::ProgressStyle::with_template(
        "{bar:30} {percent:>3}% {binary_bytes}/{binary_total_bytes} {msg} · {elapsed} · left {eta}",
    )
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar());
    b.set_style(style);
    Some(b)
}

/// The reader stage: every recording's sets, cut into chunks; the sets of this shard's undone
/// chunks go on. Returns what each recording's read found.
fn read_all(
    recs: &[Recording],
    done: &[Vec<u64>],
    opts: &ProcessOptions,
    bytes_read: &AtomicU64,
    stop: &AtomicBool,
    tx: SyncSender<Work>,
) -> Result<Vec<source::SourceReport>, DriveError> {
    let per = opts.chunk_sets.max(1);
    let mut reports = Vec::new();
    for (rec, r) in recs.iter().enumerate() {
        let wanted = |c: u64| opts.shard.owns(&r.name, c) && done[rec].binary_search(&c).is_err();
        let mut cur: Option<u64> = None; // the chunk being read, if it is wanted
        let mut cur_chunk = None;
        let mut last_unmatched = vec![0u64; opts.sets.topics.cameras.len()];
        let mut delta = |now: &[u64]| -> Vec<u64> {
            let d = now
                .iter()
                .zip(&last_unmatched)
                .map(|(a, b)| a - b)
                .collect();
            last_unmatched = now.to_vec();
            d
        };
        let report = source::frame_sets(r, &opts.sets, bytes_read, |set, m| {
            if stop.load(Ordering::Relaxed) {
                return false;
            }
            let c = set.index / per;
            if cur_chunk != Some(c) {
                // The frames dropped since the last chunk began are the last chunk's.
                let unmatched = delta(&m.unmatched);
                if let Some(chunk) = cur.take()
                    && tx
                        .send(Work::ChunkEnd {
                            rec,
                            chunk,
                            unmatched,
                        })
                        .is_err()
                {
                    return false;
                }
                cur_chunk = Some(c);
                cur = wanted(c).then_some(c);
            }
            match cur {
                Some(_) => tx.send(Work::Set(set)).is_ok(),
                None => true,
            }
        })?;
        let unmatched = delta(&report.unmatched);
        if cur_chunk.is_none() && wanted(0) {
            // No set at all: chunk 0 records the recording's unmatched frames.
            cur = Some(0);
        }
        if let Some(chunk) = cur {
            let _ = tx.send(Work::ChunkEnd {
                rec,
                chunk,
                unmatched,
            });
        }
        reports.push(report);
        if stop.load(Ordering::Relaxed) {
            break;
        }
    }
    Ok(reports)
}

/// The preprocessing stage: frames in batches of `opts.batch` across sets (a chunk's last
/// batch may be short), decoded and resized in parallel.
fn preprocess_stage(
    opts: &ProcessOptions,
    input: &crate::engine::contract::InputSpec,
    rx: Receiver<Work>,
    tx: SyncSender<Stage>,
) {
    let b = opts.batch.max(1);
    // The chunk's sets so far, its frames waiting for a batch, and its skipped frames.
    let mut sets: Vec<SetInfo> = Vec::new();
    let mut waiting: Vec<((usize, usize), Payload)> = Vec::new();
    let mut skipped: Vec<SkippedFrame> = Vec::new();
    for w in rx {
        let end = match w {
            Work::Set(set) => {
                let si = sets.len();
                sets.push((
                    set.index,
                    set.timestamp_ns,
                    set.frames
                        .iter()
                        .map(|f| (f.camera, f.timestamp_ns))
                        .collect(),
                ));
                waiting.extend(
                    set.frames
                        .into_iter()
                        .enumerate()
                        .map(|(fi, f)| ((si, fi), f.payload)),
                );
                None
            }
            Work::ChunkEnd {
                rec,
                chunk,
                unmatched,
            } => Some((rec, chunk, unmatched)),
        };
        while waiting.len() >= b || (end.is_some() && !waiting.is_empty()) {
            let n = waiting.len().min(b);
            let batch: Vec<_> = waiting.drain(..n).collect();
            let st = prepare_batch(opts, input, batch, &sets, &mut skipped);
            if let Some(st) = st
                && tx.send(st).is_err()
            {
                return;
            }
        }
        if let Some((rec, chunk, unmatched)) = end {
            let info = ChunkInfo {
                rec,
                chunk,
                sets: std::mem::take(&mut sets),
                unmatched,
                skipped: std::mem::take(&mut skipped),
            };
            if tx.send(Stage::ChunkEnd(info)).is_err() {
                return;
            }
        }
    }
}

/// One batch prepared in parallel; frames that do not decode go to `skipped`.
fn prepare_batch(
    opts: &ProcessOptions,
    input: &crate::engine::contract::InputSpec,
    batch: Vec<((usize, usize), Payload)>,
    sets: &[SetInfo],
    skipped: &mut Vec<SkippedFrame>,
) -> Option<Stage> {
    let prepared: Vec<_> = batch
        .into_par_iter()
        .map_init(
            || Preprocessor::new(input),
            |pre, (key, payload)| {
                let enc = |pre: &mut Preprocessor, b: &[u8]| {
                    prepare_encoded(pre, b, opts.limits, opts.dct_scaling)
                        .map_err(|e| e.to_string())
                };
                let r = match payload {
                    Payload::Bytes(b) => enc(pre, &b),
                    Payload::File(p) => std::fs::read(&p)
                        .map_err(|e| format!("{}: {e}", p.display()))
                        .and_then(|b| enc(pre, &b)),
                    Payload::Raw { layout, data } => {
                        prepare_raw(pre, &layout, &data, opts.limits).map_err(|e| e.to_string())
                    }
                    Payload::Bad(why) => Err(why),
                };
                (key, r)
            },
        )
        .collect();
    let mut keys = Vec::new();
    let mut frames = Vec::new();
    for ((si, fi), r) in prepared {
        match r {
            Ok(p) => {
                keys.push((si, fi));
                frames.push(p);
            }
            Err(reason) => {
                let (index, _, fs) = &sets[si];
                let (cam, ts) = fs[fi];
                let camera = opts
                    .sets
                    .topics
                    .cameras
                    .get(cam)
                    .cloned()
                    .unwrap_or_default();
                tracing::warn!(camera, frame_set = index, timestamp_ns = ts, %reason, "frame skipped");
                skipped.push(SkippedFrame {
                    camera,
                    frame_set: *index,
                    timestamp_ns: ts,
                    reason,
                });
            }
        }
    }
    (!frames.is_empty()).then_some(Stage::Batch { keys, frames })
}

/// The inference stage: one session, batch after batch.
fn infer_stage(
    pipeline: &mut Pipeline,
    rx: Receiver<Stage>,
    tx: SyncSender<Done>,
) -> Result<(), DriveError> {
    for st in rx {
        let d = match st {
            Stage::Batch { keys, frames } => {
                let heads = pipeline.infer(frames.iter())?;
                Done::Batch {
                    keys,
                    frames,
                    heads,
                }
            }
            Stage::ChunkEnd(info) => Done::ChunkEnd(info),
        };
        if tx.send(d).is_err() {
            break;
        }
    }
    Ok(())
}

/// The main stage's context.
struct Writer<'a> {
    opts: &'a ProcessOptions,
    layout: &'a Layout,
    recs: &'a [Recording],
    spec: &'a crate::engine::contract::ModelSpec,
    rig_index: Option<&'a [usize]>,
}

/// One frame's answer.
struct FrameResult {
    width: u32,
    height: u32,
    detections: Vec<Detection>,
}

impl Writer<'_> {
    fn run(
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
                    let outs: Vec<_> = (0..frames.len())
                        .into_par_iter()
                        .map(|i| {
                            let f = &frames[i];
                            postprocess(
                                self.spec,
                                &heads,
                                i,
                                &f.placement,
                                f.width,
                                f.height,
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
        for (si, (index, set_ts, set_frames)) in info.sets.iter().enumerate() {
            // This set's frames that have an answer, in camera order.
            let mut mine: Vec<(usize, i64, FrameResult)> = set_frames
                .iter()
                .enumerate()
                .filter_map(|(fi, &(cam, ts))| results.remove(&(si, fi)).map(|r| (cam, ts, r)))
                .collect();
            frames += mine.len() as u64;
            let mut objects: HashMap<(usize, usize), u32> = HashMap::new();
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
                world_map = Some(w);
            }
            for (pos, (cam, ts, r)) in mine.iter().enumerate() {
                for (k, d) in r.detections.iter().enumerate() {
                    let object = objects.get(&(pos, k)).copied();
                    let object_position = object
                        .and_then(|o| world_map.as_ref().map(|w| w.objects[o as usize].position));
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
        model: spec.name.clone(),
    }
}

/// Merges this shard's chunks into its outputs and sums their stats.
fn finish(
    layout: &Layout,
    recs: &[Recording],
    reports: &[source::SourceReport],
    opts: &ProcessOptions,
    model: &str,
) -> Result<Summary, DriveError> {
    let cams = &opts.sets.topics.cameras;
    let mut batches = Vec::new();
    let mut summaries = Vec::new();
    for (i, rec) in recs.iter().enumerate() {
        let chunks = layout.done_chunks(&rec.name)?;
        let mut s = RecordingSummary {
            name: rec.name.clone(),
            chunks: chunks.len() as u64,
            ..RecordingSummary::default()
        };
        if let Some(r) = reports.get(i) {
            s.ignored_topics = r.read.ignored_topics.clone();
            s.read_error = r.read.error.clone();
        }
        let mut mcaps = Vec::new();
        for &c in &chunks {
            let (b, st) = layout.read_chunk(&rec.name, c)?;
            batches.extend(b);
            s.sets += st.sets;
            s.frames += st.frames;
            s.detections += st.detections;
            for (k, n) in st.unmatched.iter().enumerate() {
                if let Some(cam) = cams.get(k) {
                    *s.unmatched.entry(cam.clone()).or_default() += n;
                }
            }
            s.skipped.extend(st.skipped);
            if opts.annotations {
                let key = layout.chunk_annotations(&rec.name, c);
                let m = layout.store.get(&key)?;
                mcaps.push(m.ok_or_else(|| DriveError::Output(format!("{key}: missing")))?);
            }
        }
        if !mcaps.is_empty() {
            layout
                .store
                .put(&layout.annotations(&rec.name), annotate::merge(&mcaps)?)?;
        }
        summaries.push(s);
    }
    let kv = vec![("fisheyedet.shard".to_string(), layout.shard.name())];
    layout
        .store
        .put(&layout.table(), table::write(batches, kv)?)?;
    Ok(Summary {
        schema: table::SCHEMA_VERSION.to_string(),
        shard: layout.shard.name(),
        model: model.to_string(),
        cameras: cams.clone(),
        recordings: summaries,
        ..Summary::default()
    })
}

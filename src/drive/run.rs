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

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::time::Instant;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::drive::DriveError;
use crate::drive::annotate;
pub use crate::drive::job::ProcessOptions;
use crate::drive::job::{ChunkInfo, Done, SetInfo};
use crate::drive::matcher::{MatchedSet, Payload};
use crate::drive::parts::{Layout, SkippedFrame};
use crate::drive::source::{self, Recording};
use crate::drive::store::{self, Store};
use crate::drive::table;
use crate::drive::writer::Writer;
use crate::engine::model::Model;
use crate::engine::pipeline::{Pipeline, PreparedFrame, prepare_image, prepare_raw};
use crate::engine::preprocess::Preprocessor;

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

enum Stage {
    Batch {
        keys: Vec<(usize, usize)>,
        frames: Vec<PreparedFrame>,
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
                    prepare_image(pre, b, opts.limits, opts.dct_scaling, opts.detect.tiles)
                        .map_err(|e| e.to_string())
                };
                let r = match payload {
                    Payload::Bytes(b) => enc(pre, &b),
                    Payload::File(p) => std::fs::read(&p)
                        .map_err(|e| format!("{}: {e}", p.display()))
                        .and_then(|b| enc(pre, &b)),
                    Payload::Raw { layout, data } => prepare_raw(
                        pre,
                        &layout,
                        &data,
                        opts.limits,
                        opts.dct_scaling,
                        opts.detect.tiles,
                    )
                    .map_err(|e| e.to_string()),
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

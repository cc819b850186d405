//! `fisheyedet process`: the command line's side of a run over recorded drives.

use std::io::IsTerminal;
use std::sync::Arc;

use anyhow::{Context, Result};

use fisheyedet::drive::DriveError;
use fisheyedet::drive::mcap_in::TopicMap;
use fisheyedet::drive::parts::Shard;
use fisheyedet::drive::run::{ProcessOptions, process as run};
use fisheyedet::drive::source::SetOptions;
use fisheyedet::engine::model::SessionOptions;
use fisheyedet::engine::providers::Providers;
use fisheyedet::engine::rig::Rig;

use crate::cli::ProcessArgs;

/// An argument no retry will fix (exit code 2).
fn usage(msg: String) -> anyhow::Error {
    DriveError::Input(msg).into()
}

macro_rules! bail {
    ($($t:tt)*) => { return Err(usage(format!($($t)*))) };
}

pub fn process(a: &ProcessArgs) -> Result<()> {
    fisheyedet::engine::runtime::environment()?;
    let shard = Shard::parse(&a.shard).map_err(usage)?;
    if !(a.tolerance_ms.is_finite() && a.tolerance_ms >= 0.0 && a.tolerance_ms <= 10_000.0) {
        bail!(
            "--tolerance-ms must be in [0, 10000], got {}",
            a.tolerance_ms
        );
    }
    if !(a.folder_fps.is_finite() && a.folder_fps > 0.0) {
        bail!("--folder-fps must be > 0, got {}", a.folder_fps);
    }
    if a.batch == 0 || a.batch > 256 {
        bail!("--batch must be in 1..=256, got {}", a.batch);
    }
    let detect = a.run.detect_options();
    detect.validate().map_err(|e| usage(e.to_string()))?;
    let rig = if a.world || a.rig.is_some() {
        Some(Arc::new(match &a.rig {
            Some(dir) => Rig::load(dir).map_err(usage)?,
            None => Rig::builtin(),
        }))
    } else {
        None
    };
    let opts = ProcessOptions {
        model: a.model.clone(),
        session: SessionOptions {
            intra_threads: a.run.intra_threads,
            // Off, as in the service: the cores are shared with JPEG decoding.
            intra_op_spinning: false,
            providers: Providers::default(),
            max_batch: a.batch,
        },
        inputs: a.inputs.clone(),
        out: a.out.clone(),
        sets: SetOptions {
            topics: TopicMap {
                cameras: a.cameras.clone(),
                explicit: a.topics.clone(),
            },
            tolerance_ns: (a.tolerance_ms * 1e6).round() as i64,
            folder_fps: a.folder_fps,
            cache: a
                .cache
                .clone()
                .unwrap_or_else(|| std::env::temp_dir().join("fisheyedet-cache")),
        },
        batch: a.batch,
        chunk_sets: a.chunk_sets.max(1),
        shard,
        detect,
        limits: a.run.limits(),
        dct_scaling: a.run.jpeg_dct_scaling,
        rig,
        track: a.track,
        annotations: !a.no_annotations,
        progress: std::io::stderr().is_terminal(),
    };
    let s = run(&opts)?;
    let skipped: usize = s.recordings.iter().map(|r| r.skipped.len()).sum();
    let unmatched: u64 = s.recordings.iter().flat_map(|r| r.unmatched.values()).sum();
    eprintln!(
        "process {}: {} recordings, {} sets, {} detections; {} frames skipped, {} unmatched; this run {} frames in {:.1} s ({:.1} frames/s), {} chunks resumed",
        s.shard,
        s.recordings.len(),
        s.recordings.iter().map(|r| r.sets).sum::<u64>(),
        s.recordings.iter().map(|r| r.detections).sum::<u64>(),
        skipped,
        unmatched,
        s.frames_processed,
        s.seconds,
        s.frames_per_s,
        s.resumed_chunks,
    );
    for r in &s.recordings {
        if let Some(e) = &r.read_error {
            eprintln!("warning: {}: the recording ends early: {e}", r.name);
        }
    }
    if let Some(secs) = a.compare_raw {
        let jpegs = crate::bench::default_frames()
            .iter()
            .map(|p| std::fs::read(p).with_context(|| format!("cannot read {}", p.display())))
            .collect::<Result<Vec<_>>>()?;
        let (raw, _) = crate::bench::raw_rate(
            &a.model,
            &Providers::default(),
            &jpegs,
            a.batch,
            a.run.intra_threads,
            secs,
        )?;
        println!(
            "process: {:.1} frames/s; raw ONNX Runtime at batch {}, {} intra-op threads: {raw:.1} frames/s; ratio {:.3}",
            s.frames_per_s,
            a.batch,
            match a.run.intra_threads {
                0 => "all".to_string(),
                n => n.to_string(),
            },
            s.frames_per_s / raw
        );
    }
    Ok(())
}

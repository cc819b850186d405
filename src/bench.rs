//! `fisheyedet bench`: raw ONNX Runtime against the service on one graph, in one run, at
//! several batch sizes and on any execution providers; on a GPU provider, also the same
//! frames through the CPU provider (raw heads and detections after NMS compared).
//!
//! It is a command of the binary, not a criterion bench, so that the GPU machine, which has
//! no Rust toolchain, runs the release binary built here (scripts/gpu-check.sh). It prints a
//! Markdown table, and JSON with --json. Nothing here asserts a time.
//!
//! - raw: `Model::run` back to back on an already-prepared batch of `b` frames (ONNX
//!   Runtime's own defaults: every core, spinning threads), one session.
//! - service: the real server in this process (gRPC on 127.0.0.1), `--max-batch b`, with
//!   closed-loop clients posting four-camera sets of the JPEG frames, enough of them to keep
//!   every session's batches full: answered frames/s, set latency, and the ratio to raw.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use serde::Serialize;

use fisheyedet::engine::detection::Detection;
use fisheyedet::engine::model::{HeadOutput, Model, SessionOptions};
use fisheyedet::engine::options::DetectOptions;
use fisheyedet::engine::pipeline::{Pipeline, PreparedFrame};
use fisheyedet::engine::preprocess::{DEFAULT_LIMITS, RawLayout, decode_image, nv12_of};
use fisheyedet::engine::providers::Providers;
use fisheyedet::server::config::{ServeConfig, default_sessions};
use fisheyedet::server::loadgen::{self, percentile};

use crate::cli::BenchArgs;

/// The cameras of a set, in the order the frames are given.
const CAMERAS: [&str; 4] = ["FV", "MVL", "MVR", "RV"];

#[derive(Debug, Serialize)]
struct Row {
    batch: usize,
    raw_frames_per_s: f64,
    raw_batch_p50_ms: f64,
    service_frames_per_s: f64,
    service_over_raw: f64,
    set_p50_ms: f64,
    set_p99_ms: f64,
    clients: usize,
    failed_sets: usize,
    /// The same load with the frames sent raw (NV12, `Frame.raw`): no JPEG decoding.
    nv12_frames_per_s: f64,
    nv12_over_raw: f64,
    nv12_set_p50_ms: f64,
    nv12_set_p99_ms: f64,
    /// The NV12 frames in a shared-memory region, sent as v2 requests naming it.
    shm_frames_per_s: f64,
    shm_over_raw: f64,
    shm_set_p50_ms: f64,
    shm_set_p99_ms: f64,
    /// One client sending one shared-memory NV12 set at a time: an idle server's latency.
    idle_shm_set_p50_ms: f64,
    failed_raw_sets: usize,
    /// With --tiles: the JPEG load with tiled detection (camera frames/s, each 1 + C·R model
    /// inputs), and its ratio to the untiled JPEG load.
    #[serde(skip_serializing_if = "Option::is_none")]
    tiled: Option<Tiled>,
}

#[derive(Debug, Serialize)]
struct Tiled {
    tiles: String,
    frames_per_s: f64,
    over_untiled: f64,
    set_p50_ms: f64,
    set_p99_ms: f64,
    failed_sets: usize,
}

#[derive(Debug, Serialize)]
struct Agreement {
    frames: usize,
    max_abs_head_diff: f64,
    max_abs_score_diff: f64,
    detections_cpu: usize,
    detections_here: usize,
    /// Same count, and pairwise the same class with box IoU ≥ 0.99.
    same_detections: bool,
    min_box_iou: f64,
}

#[derive(Debug, Serialize)]
struct Report {
    model: String,
    providers: Vec<String>,
    library: String,
    cores: usize,
    sessions: usize,
    seconds_per_phase: f64,
    rows: Vec<Row>,
    #[serde(skip_serializing_if = "Option::is_none")]
    against_cpu: Option<Agreement>,
}

pub fn default_frames() -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    ["fv", "mvl", "mvr", "rv"]
        .iter()
        .map(|c| dir.join(format!("synth_{c}_1280x966.jpg")))
        .collect()
}

pub fn run(args: &BenchArgs) -> Result<()> {
    let providers = args.exec.clone().validate()?;
    providers.check()?;
    if !(args.seconds.is_finite() && args.seconds > 0.0 && args.seconds <= 3600.0) {
        bail!("--seconds must be in (0, 3600], got {}", args.seconds);
    }
    let frames = if args.frames.is_empty() {
        default_frames()
    } else {
        args.frames.clone()
    };
    if frames.len() != CAMERAS.len() {
        bail!("--frames takes {} images (FV MVL MVR RV)", CAMERAS.len());
    }
    let jpegs: Vec<Vec<u8>> = frames
        .iter()
        .map(|p| std::fs::read(p).with_context(|| format!("reading {}", p.display())))
        .collect::<Result<_>>()?;
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let sessions = match args.sessions {
        0 => default_sessions(&providers),
        n => n,
    };
    let mut report = Report {
        model: args.model.display().to_string(),
        providers: providers
            .effective()
            .iter()
            .map(|p| p.to_string())
            .collect(),
        library: fisheyedet::engine::runtime::loaded()
            .map(|p| p.display().to_string())
            .unwrap_or_default(),
        cores,
        sessions,
        seconds_per_phase: args.seconds,
        rows: Vec::new(),
        against_cpu: None,
    };
    eprintln!(
        "bench: {} on {} ({}), {cores} cores",
        report.model,
        report.providers.join(","),
        report.library
    );
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    if let Some(b) = args.batches.iter().find(|b| !(1..=256).contains(*b)) {
        bail!("--batches: {b} is not 1..=256");
    }
    if let Some((t, b)) = args.tiles.and_then(|t| {
        args.batches
            .iter()
            .find(|b| **b < t.inputs())
            .map(|b| (t, b))
    }) {
        bail!(
            "--tiles {t} takes {} model inputs per frame, more than a batch of {b}: give --batches of at least {}",
            t.inputs(),
            t.inputs()
        );
    }
    for &b in &args.batches {
        let (raw_fps, raw_p50) = raw(args, &providers, &jpegs, b)?;
        let clients = if args.clients > 0 {
            args.clients
        } else {
            2 * sessions * b.div_ceil(CAMERAS.len()) + 1
        };
        let phase = Phase {
            batch: b,
            sessions,
            clients,
        };
        let ([svc, nv12, shm, idle], tiled) =
            rt.block_on(service(args, &providers, &jpegs, phase))?;
        let frames_per_s = CAMERAS.len() as f64 * svc.sets_per_s();
        let nv12_per_s = CAMERAS.len() as f64 * nv12.sets_per_s();
        let shm_per_s = CAMERAS.len() as f64 * shm.sets_per_s();
        let row = Row {
            batch: b,
            raw_frames_per_s: raw_fps,
            raw_batch_p50_ms: raw_p50,
            service_frames_per_s: frames_per_s,
            service_over_raw: frames_per_s / raw_fps,
            set_p50_ms: percentile(&svc.set_ms, 0.5),
            set_p99_ms: percentile(&svc.set_ms, 0.99),
            clients,
            failed_sets: svc.failed,
            nv12_frames_per_s: nv12_per_s,
            nv12_over_raw: nv12_per_s / raw_fps,
            nv12_set_p50_ms: percentile(&nv12.set_ms, 0.5),
            nv12_set_p99_ms: percentile(&nv12.set_ms, 0.99),
            shm_frames_per_s: shm_per_s,
            shm_over_raw: shm_per_s / raw_fps,
            shm_set_p50_ms: percentile(&shm.set_ms, 0.5),
            shm_set_p99_ms: percentile(&shm.set_ms, 0.99),
            idle_shm_set_p50_ms: percentile(&idle.set_ms, 0.5),
            failed_raw_sets: nv12.failed + shm.failed + idle.failed,
            tiled: tiled.map(|(t, load)| {
                let per_s = CAMERAS.len() as f64 * load.sets_per_s();
                Tiled {
                    tiles: t.to_string(),
                    frames_per_s: per_s,
                    over_untiled: per_s / frames_per_s,
                    set_p50_ms: percentile(&load.set_ms, 0.5),
                    set_p99_ms: percentile(&load.set_ms, 0.99),
                    failed_sets: load.failed,
                }
            }),
        };
        eprintln!("bench: {row:?}");
        report.rows.push(row);
    }
    if args.compare_cpu.unwrap_or(providers.uses_gpu()) {
        report.against_cpu = Some(agreement(args, &providers, &jpegs)?);
    }
    print_table(&report);
    if let Some(path) = &args.json {
        std::fs::write(path, serde_json::to_vec_pretty(&report)?)
            .with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

fn session_options(providers: &Providers, max_batch: usize) -> SessionOptions {
    SessionOptions {
        intra_threads: 0,
        intra_op_spinning: true,
        providers: providers.clone(),
        max_batch,
    }
}

fn prepared(pipeline: &mut Pipeline, jpegs: &[Vec<u8>]) -> Result<Vec<PreparedFrame>> {
    jpegs
        .iter()
        .map(|j| Ok(pipeline.prepare_encoded(j, DEFAULT_LIMITS, true)?))
        .collect()
}

/// Raw ONNX Runtime at batch `b`: frames/s and the median batch time.
fn raw(args: &BenchArgs, providers: &Providers, jpegs: &[Vec<u8>], b: usize) -> Result<(f64, f64)> {
    raw_rate(&args.model, providers, jpegs, b, 0, args.seconds)
}

/// Raw ONNX Runtime on `model` at batch `b` for `seconds` (at least 3 batches): frames/s and
/// the median batch time. `Model::run` back to back on one prepared batch of `jpegs`, with
/// `intra_threads` ONNX Runtime threads (0: one per core).
pub fn raw_rate(
    model: &Path,
    providers: &Providers,
    jpegs: &[Vec<u8>],
    b: usize,
    intra_threads: usize,
    seconds: f64,
) -> Result<(f64, f64)> {
    let opts = SessionOptions {
        intra_threads,
        ..session_options(providers, b)
    };
    let model = Model::load(model, &opts)?;
    let mut pipeline = Pipeline::new(model);
    let frames = prepared(&mut pipeline, jpegs)?;
    let batch: Vec<f32> = frames
        .iter()
        .cycle()
        .take(b)
        .flat_map(|f| f.tensor.iter().copied())
        .collect();
    for _ in 0..3 {
        pipeline.model.run(batch.clone(), b)?;
    }
    let phase = Duration::from_secs_f64(seconds);
    let mut times = Vec::new();
    let t0 = Instant::now();
    while t0.elapsed() < phase || times.len() < 3 {
        let t = Instant::now();
        pipeline.model.run(batch.clone(), b)?;
        times.push(t.elapsed().as_secs_f64() * 1000.0);
    }
    let fps = (b * times.len()) as f64 / t0.elapsed().as_secs_f64();
    times.sort_by(f64::total_cmp);
    Ok((fps, percentile(&times, 0.5)))
}

/// The JPEG, NV12 gRPC, NV12 shared-memory and idle loads; with --tiles, the tiled JPEG load.
type Loads = (
    [loadgen::Load; 4],
    Option<(fisheyedet::engine::tiles::Tiling, loadgen::Load)>,
);

/// One service measurement: batch size, sessions and clients.
#[derive(Clone, Copy)]
struct Phase {
    batch: usize,
    sessions: usize,
    clients: usize,
}

/// The real server at `--max-batch` `phase.batch`, driven over gRPC by `phase.clients`
/// closed-loop clients with the JPEGs, then with the same frames as NV12 over gRPC, then as NV12
/// in a shared-memory region (v2), then by one client from shared memory (idle latency).
async fn service(
    args: &BenchArgs,
    providers: &Providers,
    jpegs: &[Vec<u8>],
    phase: Phase,
) -> Result<Loads> {
    let b = phase.batch;
    // A models folder of its own holding the graph as "bench".
    let dir = std::env::temp_dir().join(format!("fisheyedet-bench-{}-{b}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let graph = dir.join("bench.onnx");
    let _ = std::fs::remove_file(&graph);
    let target = std::fs::canonicalize(&args.model)
        .with_context(|| format!("reading {}", args.model.display()))?;
    std::os::unix::fs::symlink(&target, &graph)?;
    let result = serve_and_load(args, providers, jpegs, &phase, &dir).await;
    let _ = std::fs::remove_dir_all(&dir);
    result
}

async fn serve_and_load(
    args: &BenchArgs,
    providers: &Providers,
    jpegs: &[Vec<u8>],
    phase: &Phase,
    dir: &Path,
) -> Result<Loads> {
    let Phase {
        batch: b,
        sessions,
        clients,
    } = *phase;
    let config = ServeConfig {
        models: dir.to_path_buf(),
        http: "127.0.0.1:0".parse()?,
        grpc: "127.0.0.1:0".parse()?,
        max_batch: b,
        max_queue: (clients * CAMERAS.len() * 2).max(b) * args.tiles.map_or(1, |t| t.inputs()),
        sessions_per_model: sessions,
        intra_threads: if providers.uses_gpu() { 0 } else { 1 },
        providers: providers.clone(),
        ..ServeConfig::defaults()
    };
    let srv = fisheyedet::server::Running::start(config).await?;
    let t0 = Instant::now();
    while !srv.service.ready() {
        for m in srv.service.models() {
            if let fisheyedet::server::registry::ModelState::Failed(why) = m.state() {
                srv.shutdown().await;
                bail!("the service could not load the graph: {why}");
            }
        }
        if t0.elapsed() > Duration::from_secs(1800) {
            bail!("the service was not ready after 30 min");
        }
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let frames: Vec<(&str, Vec<u8>)> = CAMERAS.iter().copied().zip(jpegs.iter().cloned()).collect();
    let nv12: Vec<(&str, RawLayout, Vec<u8>)> = CAMERAS
        .iter()
        .zip(jpegs)
        .map(|(camera, jpeg)| {
            let (layout, data) = nv12_of(&decode_image(jpeg, DEFAULT_LIMITS)?);
            Ok((*camera, layout, data))
        })
        .collect::<Result<_>>()?;
    let duration = Duration::from_secs_f64(args.seconds);
    // The four NV12 frames one after another in a shared-memory object, as a camera process
    // on this host would leave them.
    let key = format!("fisheyedet-bench-{}", std::process::id());
    let shm_path = Path::new(fisheyedet::server::shm::SHM_DIR).join(&key);
    let set: Vec<u8> = nv12
        .iter()
        .flat_map(|(_, _, d)| d.iter().copied())
        .collect();
    std::fs::write(&shm_path, &set).with_context(|| format!("writing {}", shm_path.display()))?;
    let layout = nv12[0].1;
    let loads = async {
        srv.service
            .shm
            .register("bench", &format!("/{key}"), 0, set.len() as u64)
            .map_err(|e| e.message)?;
        let n = CAMERAS.len();
        let four = [
            loadgen::frame_sets(srv.grpc, "bench", &frames, clients, duration).await?,
            loadgen::raw_frame_sets(srv.grpc, "bench", &nv12, clients, duration).await?,
            loadgen::shm_sets(srv.grpc, "bench", "bench", layout, n, clients, duration).await?,
            loadgen::shm_sets(srv.grpc, "bench", "bench", layout, n, 1, duration).await?,
        ];
        let tiled = match args.tiles {
            Some(t) => {
                let options = fisheyedet::server::grpc::pb::Options {
                    tiles: Some(t.to_string()),
                    ..Default::default()
                };
                // As many model inputs in flight as the untiled load keeps.
                let load = loadgen::frame_sets_with(
                    srv.grpc,
                    "bench",
                    &frames,
                    Some(options),
                    clients.div_ceil(t.inputs()),
                    duration,
                )
                .await?;
                Some((t, load))
            }
            None => None,
        };
        Ok::<_, String>((four, tiled))
    }
    .await;
    srv.shutdown().await;
    let _ = std::fs::remove_file(&shm_path);
    loads.map_err(anyhow::Error::msg)
}

/// The frames through the CPU provider and through `providers`, as one batch each.
fn agreement(args: &BenchArgs, providers: &Providers, jpegs: &[Vec<u8>]) -> Result<Agreement> {
    let n = jpegs.len();
    let run = |p: &Providers| -> Result<(Vec<HeadOutput>, Vec<Vec<Detection>>)> {
        let mut pipeline = Pipeline::new(Model::load(&args.model, &session_options(p, n))?);
        let frames = prepared(&mut pipeline, jpegs)?;
        let heads = pipeline.infer(frames.iter())?;
        let opts = DetectOptions::default();
        let dets = frames
            .iter()
            .enumerate()
            .map(|(i, f)| Ok(pipeline.postprocess(&heads, i, f, &opts)?.detections))
            .collect::<Result<Vec<_>>>()?;
        Ok((heads, dets))
    };
    let (cpu_heads, cpu_dets) = run(&Providers::default())?;
    let (heads, dets) = run(providers)?;
    let max_abs_head_diff = cpu_heads
        .iter()
        .zip(&heads)
        .flat_map(|(a, b)| a.data.iter().zip(&b.data))
        .map(|(a, b)| f64::from((a - b).abs()))
        .fold(0.0, f64::max);
    let (mut same, mut max_score, mut min_iou) = (true, 0.0f64, 1.0f64);
    for (a, b) in cpu_dets.iter().zip(&dets) {
        same &= a.len() == b.len();
        for (x, y) in a.iter().zip(b) {
            same &= x.class_id == y.class_id;
            max_score = max_score.max(f64::from((x.score - y.score).abs()));
            let iou = fisheyedet::geometry::iou::box_iou(&x.bbox, &y.bbox);
            min_iou = min_iou.min(iou);
            same &= iou >= 0.99;
        }
    }
    Ok(Agreement {
        frames: n,
        max_abs_head_diff,
        max_abs_score_diff: max_score,
        detections_cpu: cpu_dets.iter().map(Vec::len).sum(),
        detections_here: dets.iter().map(Vec::len).sum(),
        same_detections: same,
        min_box_iou: min_iou,
    })
}

fn print_table(r: &Report) {
    println!(
        "model {} | providers {} | {} cores | {} sessions | {} s per phase",
        r.model,
        r.providers.join(","),
        r.cores,
        r.sessions,
        r.seconds_per_phase
    );
    println!();
    println!(
        "| batch | raw frames/s | raw batch p50 ms | JPEG: frames/s | / raw | set p50 / p99 ms | NV12 gRPC: frames/s | / raw | set p50 / p99 ms | NV12 shm: frames/s | / raw | set p50 / p99 ms | idle shm set p50 ms | clients | failed sets |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|");
    for row in &r.rows {
        println!(
            "| {} | {:.1} | {:.2} | {:.1} | **{:.2}** | {:.1} / {:.1} | {:.1} | **{:.2}** | {:.1} / {:.1} | {:.1} | **{:.2}** | {:.1} / {:.1} | {:.1} | {} | {} |",
            row.batch,
            row.raw_frames_per_s,
            row.raw_batch_p50_ms,
            row.service_frames_per_s,
            row.service_over_raw,
            row.set_p50_ms,
            row.set_p99_ms,
            row.nv12_frames_per_s,
            row.nv12_over_raw,
            row.nv12_set_p50_ms,
            row.nv12_set_p99_ms,
            row.shm_frames_per_s,
            row.shm_over_raw,
            row.shm_set_p50_ms,
            row.shm_set_p99_ms,
            row.idle_shm_set_p50_ms,
            row.clients,
            row.failed_sets + row.failed_raw_sets
        );
    }
    if r.rows.iter().any(|row| row.tiled.is_some()) {
        println!();
        println!(
            "| batch | tiles | JPEG tiled: frames/s | / untiled | set p50 / p99 ms | failed sets |"
        );
        println!("|---|---|---|---|---|---|");
        for row in &r.rows {
            if let Some(t) = &row.tiled {
                println!(
                    "| {} | {} | {:.1} | **{:.2}** | {:.1} / {:.1} | {} |",
                    row.batch,
                    t.tiles,
                    t.frames_per_s,
                    t.over_untiled,
                    t.set_p50_ms,
                    t.set_p99_ms,
                    t.failed_sets
                );
            }
        }
    }
    if let Some(a) = &r.against_cpu {
        println!();
        println!(
            "against the CPU provider, {} frames: max |raw head difference| {:.2e}, max |score difference| {:.2e}, detections {} (cpu) / {} (here), same after NMS: {} (min box IoU {:.4})",
            a.frames,
            a.max_abs_head_diff,
            a.max_abs_score_diff,
            a.detections_cpu,
            a.detections_here,
            if a.same_detections { "yes" } else { "no" },
            a.min_box_iou
        );
    }
}

//! What each command does: the glue between the command line and the library.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use serde_json::json;

use fisheyedet::engine::model::{Model, SessionOptions};
use fisheyedet::engine::pipeline::Pipeline;
use fisheyedet::engine::preprocess::decode_image;

use crate::cli::{DetectArgs, DetectFramesArgs, DetectionsArgs, GroundArgs, SynthArgs};

pub fn synth(a: &SynthArgs) -> Result<()> {
    let styles = a
        .style
        .iter()
        .map(|s| {
            fisheyedet::data::synth::Style::parse(s).ok_or_else(|| {
                anyhow::anyhow!("--style {s:?}: expected classic, sunny, overcast, dusk or random")
            })
        })
        .collect::<Result<Vec<_>>>()?;
    let opts = fisheyedet::data::synth::SynthOptions {
        styles,
        out: a.out.clone(),
        scenario: a.scenario.into(),
        scenes: a.scenes,
        frames: a.frames,
        fps: a.fps,
        seed: a.seed,
        width: a.width,
        height: a.height,
        format: a.format.into(),
        people: a.people.into(),
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
    };
    let rate = fisheyedet::data::synth::synthesize(&opts)?;
    eprintln!(
        "synth: {} scenes × 4 cameras in {} ({rate:.2} scenes/s)",
        a.scenes,
        a.out.display()
    );
    Ok(())
}

pub fn write_fits(
    data: &Path,
    input: Option<(u32, u32)>,
    rays: &[usize],
    out: &Path,
) -> Result<()> {
    let fits = fisheyedet::eval::fits(data, input, rays)?;
    std::fs::write(out, serde_json::to_vec(&fits)?)
        .with_context(|| format!("cannot write {}", out.display()))?;
    eprintln!("{}: {} instances", out.display(), fits.annotations.len());
    Ok(())
}

pub fn export_woodscape(data: &Path, out: &Path) -> Result<()> {
    let e = fisheyedet::data::woodscape::export::export(data, out)?;
    eprintln!(
        "{}: {} images, {} objects in {} polygons",
        out.display(),
        e.images,
        e.objects,
        e.parts
    );
    Ok(())
}

pub fn import_woodscape(root: &Path, out: &Path) -> Result<()> {
    let imported = fisheyedet::data::woodscape::import(root)?;
    fisheyedet::data::woodscape::write(&imported, out)?;
    let ds = &imported.dataset;
    let count = |c: u64| ds.annotations.iter().filter(|a| a.category_id == c).count();
    eprintln!(
        "{}: {} images, {} vehicles, {} pedestrians, {} calibrations",
        out.display(),
        ds.images.len(),
        count(1),
        count(2),
        imported.calibrations.len()
    );
    Ok(())
}

pub fn eval_detections(args: &DetectionsArgs) -> Result<()> {
    use fisheyedet::eval::detections as det;
    let ds = fisheyedet::data::dataset::Dataset::load(&args.data)?;
    let preds = match (&args.model, &args.predictions) {
        (Some(m), _) => {
            let opts = fisheyedet::eval::predictions::PredictOptions {
                score_threshold: args.score_threshold,
                iou_threshold: args.iou_threshold,
                max_detections: args.max_detections,
                dct_scaling: args.jpeg_dct_scaling,
                tiles: args.tiles,
                progress: std::io::stderr().is_terminal(),
            };
            let p = fisheyedet::eval::predictions::predict(&ds, m, &opts)?;
            if let Some(out) = &args.save_predictions {
                std::fs::write(
                    out,
                    serde_json::to_vec(&fisheyedet::eval::predictions::to_results(&p))?,
                )
                .with_context(|| format!("cannot write {}", out.display()))?;
            }
            p
        }
        (None, Some(p)) => fisheyedet::eval::predictions::load_predictions(p, &ds)?,
        (None, None) => bail!("give --model or --predictions"),
    };
    let r = det::evaluate(&ds, &preds)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    let cats: Vec<&String> = ds.categories.values().collect();
    print!("{}", fisheyedet::eval::report::detections_table(&r, &cats));
    Ok(())
}

pub fn eval_ground(args: &GroundArgs) -> Result<()> {
    use fisheyedet::eval::ground::{Source, evaluate};
    let (ds, coco) = fisheyedet::data::dataset::Dataset::load_with_coco(&args.data)?;
    let preds = match (&args.model, &args.predictions) {
        (Some(m), _) => {
            let opts = fisheyedet::eval::predictions::PredictOptions {
                score_threshold: args.score_threshold,
                iou_threshold: fisheyedet::engine::options::DEFAULT_IOU_THRESHOLD,
                max_detections: fisheyedet::engine::options::DEFAULT_MAX_DETECTIONS,
                dct_scaling: true,
                tiles: None,
                progress: std::io::stderr().is_terminal(),
            };
            Some(fisheyedet::eval::predictions::predict(&ds, m, &opts)?)
        }
        (None, Some(p)) => Some(fisheyedet::eval::predictions::load_predictions(p, &ds)?),
        (None, None) => None,
    };
    let source = match &preds {
        Some(p) => Source::Predictions(p),
        None => Source::GroundTruthMasks,
    };
    let r = evaluate(&args.data, &coco, &ds, source, args.score_threshold)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    print!("{}", fisheyedet::eval::report::ground_table(&r));
    Ok(())
}

pub fn upper_bound(data: &Path, as_json: bool) -> Result<()> {
    let r = fisheyedet::eval::upper_bound(data)?;
    if as_json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    print!("{}", fisheyedet::eval::report::upper_bound_table(&r));
    Ok(())
}

pub fn serve(args: fisheyedet::server::config::ServeArgs) -> Result<()> {
    let config = args.validate()?;
    crate::init_logs(
        "info,ort=warn",
        config.log_format == fisheyedet::server::config::LogFormat::Json,
    );
    // Fail fast, with the one-line message, when ONNX Runtime is missing (the GPU build
    // first when a GPU provider is asked for).
    config.providers.choose_library();
    fisheyedet::engine::runtime::environment()?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    rt.block_on(async move {
        let running = fisheyedet::server::Running::start(config).await?;
        fisheyedet::server::signal().await;
        tracing::info!("shutting down: refusing new work, finishing accepted work");
        running.shutdown().await;
        tracing::info!("stopped");
        Ok(())
    })
}

pub fn inspect(path: &Path) -> Result<()> {
    let model = Model::load(path, &SessionOptions::default())?;
    let doc = json!({
        "path": model.path,
        "metadata": model.spec,
        "channels_per_anchor": model.spec.channels_per_anchor(),
        "inputs": model.inputs,
        "outputs": model.outputs,
    });
    println!("{}", serde_json::to_string_pretty(&doc)?);
    Ok(())
}

fn draw_path(base: &Path, index: usize, count: usize) -> PathBuf {
    if count == 1 {
        return base.to_path_buf();
    }
    let stem = base
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let ext = base
        .extension()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| "png".into());
    base.with_file_name(format!("{stem}-{index}.{ext}"))
}

/// A batch's pipeline, encoded images, results and timings.
type Batch = (
    Pipeline,
    Vec<Vec<u8>>,
    Vec<fisheyedet::engine::pipeline::ImageDetections>,
    fisheyedet::engine::pipeline::Timings,
);

/// The images of `args` through its model as one batch (drawn with --draw): the pipeline,
/// the encoded images, the results and the timings.
fn run_batch(args: &DetectArgs) -> Result<Batch> {
    let opts = args.run.detect_options();
    opts.validate()?;
    if let Some(d) = &args.draw {
        let ext = d
            .extension()
            .and_then(|e| e.to_str())
            .map(str::to_ascii_lowercase);
        if !matches!(ext.as_deref(), Some("png" | "jpg" | "jpeg")) {
            bail!(
                "--draw {}: the file name must end in .png, .jpg or .jpeg",
                d.display()
            );
        }
    }
    let model = Model::load(
        &args.model,
        &SessionOptions {
            intra_threads: args.run.intra_threads,
            // One batch and exit: nothing else wants the cores.
            intra_op_spinning: true,
            ..Default::default()
        },
    )?;
    let mut detector = Pipeline::new(model);
    let t0 = std::time::Instant::now();
    let mut files = Vec::with_capacity(args.images.len());
    let mut frames = Vec::with_capacity(args.images.len());
    for path in &args.images {
        let bytes =
            std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        let frame = detector
            .prepare_image(
                &bytes,
                args.run.limits(),
                args.run.jpeg_dct_scaling,
                opts.tiles,
            )
            .with_context(|| format!("{}", path.display()))?;
        frames.push(frame);
        files.push(bytes);
    }
    let (results, timings) = detector.run_prepared(&frames, &opts, t0)?;
    if let Some(base) = &args.draw {
        for (i, (bytes, res)) in files.iter().zip(&results).enumerate() {
            let mut img = decode_image(bytes, args.run.limits())?;
            fisheyedet::engine::draw::draw_detections(&mut img, &res.detections);
            let out = draw_path(base, i, args.images.len());
            img.save(&out)
                .with_context(|| format!("cannot write {}", out.display()))?;
        }
    }
    Ok((detector, files, results, timings))
}

pub fn detect(args: &DetectArgs) -> Result<()> {
    let (detector, _files, results, timings) = run_batch(args)?;
    let spec = &detector.model.spec;
    let doc = json!({
        "model": spec.name,
        "representation": spec.representation,
        "classes": spec.classes,
        "images": args.images.iter().zip(&results).map(|(p, r)| json!({
            "file": p,
            "width": r.width,
            "height": r.height,
            "detections": r.detections,
        })).collect::<Vec<_>>(),
        "timings": timings,
    });
    println!("{}", serde_json::to_string_pretty(&doc)?);
    Ok(())
}

pub fn detect_frames(args: &DetectFramesArgs) -> Result<()> {
    use fisheyedet::engine::rig::Rig;
    use fisheyedet::engine::world::{Placed, locate};
    let d = &args.detect;
    if args.cameras.len() != d.images.len() {
        bail!(
            "{} images for {} cameras ({}): give one image per camera, in --cameras order",
            d.images.len(),
            args.cameras.len(),
            args.cameras.join(",")
        );
    }
    let rig = match &args.rig {
        Some(dir) => Rig::load(dir).map_err(anyhow::Error::msg)?,
        None => Rig::builtin(),
    };
    let at = args
        .cameras
        .iter()
        .map(|c| rig.camera_index(c))
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(anyhow::Error::msg)?;
    let (detector, files, mut results, timings) = run_batch(d)?;
    let spec = &detector.model.spec;
    let mut doc = json!({
        "model": spec.name,
        "representation": spec.representation,
        "rig": rig.name,
        "timings": timings,
    });
    if args.world || args.bev.is_some() {
        let mut placed: Vec<Placed<'_>> = results
            .iter_mut()
            .zip(&at)
            .zip(&args.cameras)
            .map(|((r, &rig_index), camera)| Placed {
                camera,
                rig_index,
                width: r.width,
                height: r.height,
                detections: &mut r.detections,
            })
            .collect();
        let world = locate(&rig, &mut placed);
        drop(placed);
        if let Some(out) = &args.bev {
            use fisheyedet::engine::bev::{Frame, picture};
            let frames: Vec<Frame<'_>> = files
                .iter()
                .zip(&results)
                .zip(&args.cameras)
                .map(|((bytes, r), camera)| Frame {
                    camera,
                    image: bytes,
                    detections: &r.detections,
                })
                .collect();
            std::fs::write(out, picture(&rig, &frames, &world, d.run.limits())?)
                .with_context(|| format!("cannot write {}", out.display()))?;
        }
        if args.world {
            doc["world"] = serde_json::to_value(&world)?;
        }
    }
    doc["cameras"] = json!(
        args.cameras
            .iter()
            .zip(&d.images)
            .zip(&results)
            .map(|((c, p), r)| json!({
                "camera": c,
                "file": p,
                "width": r.width,
                "height": r.height,
                "detections": r.detections,
            }))
            .collect::<Vec<_>>()
    );
    println!("{}", serde_json::to_string_pretty(&doc)?);
    Ok(())
}

/// `eval tracks`: the metrics over all classes and per class.
pub fn eval_tracks(a: &crate::cli::TracksArgs) -> Result<()> {
    use fisheyedet::eval::sequences::{ClassRow, Source, run, score};
    use fisheyedet::eval::tracks::TrackPoint;
    let rows: Vec<ClassRow> = if let Some(data) = &a.data {
        let source = match (&a.model, a.ground_truth) {
            (Some(m), false) => Source::Model(m),
            (None, true) => Source::GroundTruth,
            _ => bail!("--data needs --model GRAPH or --ground-truth"),
        };
        let (report, points) = run(data, &source)?;
        eprintln!(
            "eval tracks: {} sequences, {} frame sets, detections from {}",
            report.sequences, report.frame_sets, report.source
        );
        if let Some(out) = &a.save_tracks {
            std::fs::write(out, serde_json::to_vec(&points.tracks)?)
                .with_context(|| format!("cannot write {}", out.display()))?;
            let truth = out.with_extension("truth.json");
            std::fs::write(&truth, serde_json::to_vec(&points.truth)?)
                .with_context(|| format!("cannot write {}", truth.display()))?;
        }
        report.rows
    } else {
        let (Some(truth), Some(tracks)) = (&a.truth, &a.tracks) else {
            bail!("give --truth and --tracks, or --data");
        };
        let d = a.max_distance_m;
        if !(d.is_finite() && d > 0.0) {
            bail!("--max-distance-m must be > 0, got {d}");
        }
        let read = |p: &Path| -> Result<Vec<TrackPoint>> {
            let b = std::fs::read(p).with_context(|| format!("cannot read {}", p.display()))?;
            serde_json::from_slice(&b)
                .with_context(|| format!("{}: not a list of track points", p.display()))
        };
        let (truth, tracks) = (read(truth)?, read(tracks)?);
        // One gate for every class here, as motmetrics is given one.
        score(
            &truth,
            &tracks,
            &fisheyedet::engine::rig::Rig::builtin(),
            &|_| d,
        )
    };
    if a.json {
        let doc: serde_json::Map<String, serde_json::Value> = rows
            .into_iter()
            .map(|r| (r.class.clone(), serde_json::to_value(r).unwrap_or_default()))
            .collect();
        println!("{}", serde_json::to_string_pretty(&doc)?);
        return Ok(());
    }
    println!(
        "| class | objects | MOTA | MOTP m | IDF1 | switches | at hand-over / hand-overs | misses | false positives | median speed error m/s (pairs within 10 m) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for r in rows {
        let m = &r.mot;
        let speed = r
            .median_speed_error_mps
            .map_or("–".to_string(), |v| format!("{v:.3} ({})", r.speed_pairs));
        println!(
            "| {} | {} | {:.3} | {:.3} | {:.3} | {} | {} / {} | {} | {} | {speed} |",
            r.class,
            m.num_objects,
            m.mota,
            m.motp,
            m.idf1,
            m.num_switches,
            m.handover_switches,
            m.handovers,
            m.num_misses,
            m.num_false_positives
        );
    }
    Ok(())
}

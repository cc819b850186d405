//! The `fisheyedet` command line.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use serde_json::json;

use fisheyedet::detection::MaskFormat;
use fisheyedet::detector::{DetectOptions, Detector};
use fisheyedet::model::{Model, SessionOptions};
use fisheyedet::nms::NmsOptions;
use fisheyedet::preprocess::{DEFAULT_MAX_PIXELS, decode_image};

#[derive(Parser)]
#[command(
    name = "fisheyedet",
    version,
    about = "Object detection for surround-view fisheye cameras (FisheyeDetNet over ONNX Runtime)"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print a model's fisheyedet metadata and its graph inputs and outputs (JSON).
    Inspect {
        /// The .onnx file.
        model: PathBuf,
    },
    /// Detect objects in images and print one JSON document.
    Detect(DetectArgs),
    /// Serve every graph of a models folder over HTTP and gRPC.
    Serve(fisheyedet::config::ServeArgs),
    /// Render synthetic surround-view fisheye scenes with exact instance masks (COCO JSON).
    Synth(SynthArgs),
    /// Convert a WoodScape folder (rgb_images/, instance_annotations/, calibration/) into a
    /// COCO dataset folder (vehicle / pedestrian instance masks) that eval and training read.
    ImportWoodscape {
        /// WoodScape folder.
        #[arg(long)]
        root: PathBuf,
        /// Output folder (annotations.json, calibration/).
        #[arg(long)]
        out: PathBuf,
    },
    /// The paper's evaluations on a COCO-format instance dataset.
    Eval {
        #[command(subcommand)]
        which: EvalCommand,
    },
}

#[derive(Subcommand)]
enum EvalCommand {
    /// Paper Table I: mean IoU of each representation fitted to each instance mask.
    UpperBound {
        /// Dataset folder with annotations.json (COCO, RLE masks), e.g. from `fisheyedet synth`.
        #[arg(long)]
        data: PathBuf,
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// Paper Table II: AP@0.5 per class and mAP of a model's (or a results file's) predictions,
    /// representation vs representation, vs instance masks, and by boxes.
    Detections(DetectionsArgs),
    /// Fit every representation to every instance mask and write them as JSON (the ground
    /// truth of "representation vs representation", and the training targets).
    Fits {
        /// Dataset folder with annotations.json.
        #[arg(long)]
        data: PathBuf,
        /// Fit in a model's stretched input frame WIDTHxHEIGHT (e.g. 272x144) instead of image pixels.
        #[arg(long, value_parser = parse_size)]
        input: Option<(u32, u32)>,
        /// Polygon ray counts.
        #[arg(long, value_delimiter = ',', default_value = "24")]
        rays: Vec<usize>,
        /// Output file.
        #[arg(long)]
        out: PathBuf,
    },
}

#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["model", "predictions"])))]
struct DetectionsArgs {
    /// Dataset folder with annotations.json and the images it names.
    #[arg(long)]
    data: PathBuf,
    /// Run this graph over every image of the dataset.
    #[arg(long)]
    model: Option<PathBuf>,
    /// Score a COCO results JSON instead (image_id, category_id, score, bbox and/or
    /// segmentation; optional fisheyedet shape fields oriented_box, ellipse, polygon).
    #[arg(long)]
    predictions: Option<PathBuf>,
    /// With --model: also write its predictions as COCO results JSON.
    #[arg(long)]
    save_predictions: Option<PathBuf>,
    /// With --model: the score threshold (low, as evaluations use).
    #[arg(long, default_value_t = 0.001)]
    score_threshold: f32,
    /// With --model: the NMS IoU threshold.
    #[arg(long, default_value_t = 0.7)]
    iou_threshold: f64,
    /// With --model: detections kept per image (COCOeval's maxDets).
    #[arg(long, default_value_t = 100)]
    max_detections: usize,
    /// Print JSON instead of a table.
    #[arg(long)]
    json: bool,
}

fn parse_size(s: &str) -> std::result::Result<(u32, u32), String> {
    let (w, h) = s
        .split_once('x')
        .ok_or("expected WIDTHxHEIGHT, e.g. 272x144")?;
    let (w, h) = (w.parse::<u32>(), h.parse::<u32>());
    match (w, h) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 => Ok((w, h)),
        _ => Err("expected WIDTHxHEIGHT with positive integers, e.g. 272x144".into()),
    }
}

#[derive(clap::Args)]
struct SynthArgs {
    /// Output folder (images/, masks/, calibration/, annotations.json).
    #[arg(long)]
    out: PathBuf,
    /// Number of scenes (each seen by FV, MVL, MVR, RV).
    #[arg(long, default_value_t = 10)]
    scenes: u64,
    /// Seed: the same seed gives the same dataset.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 1280)]
    width: u32,
    #[arg(long, default_value_t = 966)]
    height: u32,
    #[arg(long, value_enum, default_value_t = fisheyedet::synth::OutFormat::Jpeg)]
    format: fisheyedet::synth::OutFormat,
}

#[derive(clap::Args)]
struct DetectArgs {
    /// The .onnx model.
    #[arg(long, env = "FISHEYEDET_MODEL")]
    model: PathBuf,
    /// JPEG or PNG images; all go through the model as one batch.
    #[arg(required = true)]
    images: Vec<PathBuf>,
    /// Minimum objectness x class probability.
    #[arg(long, default_value_t = 0.25)]
    score_threshold: f32,
    /// NMS IoU threshold (same class, exact IoU of the representation).
    #[arg(long, default_value_t = 0.7)]
    iou_threshold: f64,
    /// At most this many detections per image.
    #[arg(long, default_value_t = 300)]
    max_detections: usize,
    /// At most this many candidates (best scores) into NMS.
    #[arg(long, default_value_t = 30_000)]
    max_candidates: usize,
    /// Instance masks in the output.
    #[arg(long, value_enum, default_value_t = MaskFormat::None)]
    masks: MaskFormat,
    /// Write the image with the detections drawn (PNG or JPEG by extension). With several
    /// images, the image's index is appended to the file stem.
    #[arg(long)]
    draw: Option<PathBuf>,
    /// ONNX Runtime intra-op threads (0 = one per core).
    #[arg(long, env = "FISHEYEDET_INTRA_THREADS", default_value_t = 0)]
    intra_threads: usize,
    /// Refuse images with more pixels than this (checked from the header, before decoding).
    #[arg(long, default_value_t = DEFAULT_MAX_PIXELS)]
    max_pixels: u64,
}

/// Logs to stderr; `RUST_LOG` overrides `default_filter`.
fn init_logs(default_filter: &str, json: bool) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default_filter));
    let b = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_env_filter(filter);
    if json {
        b.json().init();
    } else {
        b.init();
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Inspect { model } => {
            init_quiet_logs();
            inspect(&model)
        }
        Command::Detect(args) => {
            init_quiet_logs();
            detect(&args)
        }
        Command::Serve(args) => serve(args),
        Command::Synth(args) => {
            init_quiet_logs();
            synth(&args)
        }
        Command::Eval {
            which: EvalCommand::UpperBound { data, json },
        } => {
            init_quiet_logs();
            upper_bound(&data, json)
        }
        Command::ImportWoodscape { root, out } => {
            init_quiet_logs();
            import_woodscape(&root, &out)
        }
        Command::Eval {
            which: EvalCommand::Detections(args),
        } => {
            init_quiet_logs();
            eval_detections(&args)
        }
        Command::Eval {
            which:
                EvalCommand::Fits {
                    data,
                    input,
                    rays,
                    out,
                },
        } => {
            init_quiet_logs();
            write_fits(&data, input, &rays, &out)
        }
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}

fn synth(a: &SynthArgs) -> Result<()> {
    let opts = fisheyedet::synth::SynthOptions {
        out: a.out.clone(),
        scenes: a.scenes,
        seed: a.seed,
        width: a.width,
        height: a.height,
        format: a.format,
        progress: std::io::IsTerminal::is_terminal(&std::io::stderr()),
    };
    let rate = fisheyedet::synth::synthesize(&opts).map_err(anyhow::Error::msg)?;
    eprintln!(
        "synth: {} scenes × 4 cameras in {} ({rate:.2} scenes/s)",
        a.scenes,
        a.out.display()
    );
    Ok(())
}

fn write_fits(data: &Path, input: Option<(u32, u32)>, rays: &[usize], out: &Path) -> Result<()> {
    let fits = fisheyedet::eval::fits(data, input, rays).map_err(anyhow::Error::msg)?;
    std::fs::write(out, serde_json::to_vec(&fits)?)
        .with_context(|| format!("cannot write {}", out.display()))?;
    eprintln!("{}: {} instances", out.display(), fits.annotations.len());
    Ok(())
}

fn import_woodscape(root: &Path, out: &Path) -> Result<()> {
    let imported = fisheyedet::woodscape::import(root).map_err(anyhow::Error::msg)?;
    fisheyedet::woodscape::write(&imported, out).map_err(anyhow::Error::msg)?;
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

fn eval_detections(args: &DetectionsArgs) -> Result<()> {
    use fisheyedet::eval::detections as det;
    let ds = fisheyedet::dataset::Dataset::load(&args.data).map_err(anyhow::Error::msg)?;
    let preds = match (&args.model, &args.predictions) {
        (Some(m), _) => {
            let p = det::predict(
                &ds,
                m,
                args.score_threshold,
                args.iou_threshold,
                args.max_detections,
                std::io::stderr().is_terminal(),
            )
            .map_err(anyhow::Error::msg)?;
            if let Some(out) = &args.save_predictions {
                std::fs::write(out, serde_json::to_vec(&det::to_results(&p))?)
                    .with_context(|| format!("cannot write {}", out.display()))?;
            }
            p
        }
        (None, Some(p)) => det::load_predictions(p, &ds).map_err(anyhow::Error::msg)?,
        (None, None) => bail!("give --model or --predictions"),
    };
    let r = det::evaluate(&ds, &preds).map_err(anyhow::Error::msg)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    let cats: Vec<&String> = ds.categories.values().collect();
    println!(
        "{}: {} images, {} instances, {} predictions; AP at IoU {}",
        r.representation, r.images, r.instances, r.predictions, r.iou_threshold
    );
    print!("| metric | AP |");
    for c in &cats {
        print!(" {c} |");
    }
    println!(" mAP |");
    println!("|---|---|{}---|", "---|".repeat(cats.len()));
    for (metric, label) in [
        ("rep_vs_rep", "representation vs representation"),
        ("rep_vs_instance", "representation vs instance"),
        ("bbox", "axis box vs instance box"),
    ] {
        for (interp, ilabel) in [
            ("voc_all_point", "VOC all-point"),
            ("coco_101_point", "COCO 101-point"),
        ] {
            let row = &r.ap[metric][interp];
            print!("| {label} | {ilabel} |");
            for c in &cats {
                match row.per_category.get(*c) {
                    Some(v) => print!(" {v:.4} |"),
                    None => print!(" – |"),
                }
            }
            println!(" {:.4} |", row.mean);
        }
    }
    if let Some((_, rr, ri)) = det::PAPER_TABLE_II
        .iter()
        .find(|(k, _, _)| *k == r.representation)
    {
        println!(
            "paper Table II ({}; its data, interpolation unstated): rep vs rep {:.4}/{:.4}/{:.4}, rep vs instance {:.4}/{:.4}/{:.4} (vehicle/pedestrian/mAP)",
            r.representation, rr[0], rr[1], rr[2], ri[0], ri[1], ri[2]
        );
    }
    Ok(())
}

fn upper_bound(data: &Path, as_json: bool) -> Result<()> {
    let r = fisheyedet::eval::upper_bound(data).map_err(anyhow::Error::msg)?;
    if as_json {
        println!("{}", serde_json::to_string_pretty(&r)?);
        return Ok(());
    }
    let cats: Vec<&String> = r.by_category.keys().collect();
    print!("| representation | mean IoU ({} instances) |", r.instances);
    for c in &cats {
        print!(" {c} |");
    }
    println!(" paper (Table I) |");
    println!("|---|---|{}---|", "---|".repeat(cats.len()));
    let mut names: Vec<&String> = r.mean_iou.keys().collect();
    let order = |n: &str| match n {
        "box" => 0,
        "rotated_box" => 1,
        "ellipse" => 2,
        p => {
            3 + p
                .trim_start_matches("polygon_")
                .parse::<usize>()
                .unwrap_or(0)
        }
    };
    names.sort_by_key(|n| order(n));
    for n in names {
        print!("| {n} | {:.3} |", r.mean_iou[n]);
        for c in &cats {
            print!(
                " {:.3} |",
                r.by_category[*c].get(n).copied().unwrap_or(f64::NAN)
            );
        }
        let paper = fisheyedet::eval::PAPER_UPPER_BOUND
            .iter()
            .find(|(k, _)| k == n)
            .map_or("–".to_string(), |(_, v)| format!("{v:.3}"));
        println!(" {paper} |");
    }
    Ok(())
}

/// The one-shot commands log only warnings unless `RUST_LOG` says otherwise.
fn init_quiet_logs() {
    init_logs("warn,ort=warn", false);
}

fn serve(args: fisheyedet::config::ServeArgs) -> Result<()> {
    let config = args.validate().map_err(anyhow::Error::msg)?;
    init_logs(
        "info,ort=warn",
        config.log_format == fisheyedet::config::LogFormat::Json,
    );
    // Fail fast, with the one-line message, when ONNX Runtime is missing.
    fisheyedet::runtime::environment()?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("cannot start the async runtime")?;
    rt.block_on(async move {
        let running = fisheyedet::serve::Running::start(config)
            .await
            .map_err(anyhow::Error::msg)?;
        fisheyedet::serve::signal().await;
        tracing::info!("shutting down: refusing new work, finishing accepted work");
        running.shutdown().await;
        tracing::info!("stopped");
        Ok(())
    })
}

fn inspect(path: &Path) -> Result<()> {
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

fn detect(args: &DetectArgs) -> Result<()> {
    let opts = DetectOptions {
        score_threshold: args.score_threshold,
        nms: NmsOptions {
            iou_threshold: args.iou_threshold,
            max_candidates: args.max_candidates,
            max_detections: args.max_detections,
        },
        masks: args.masks,
    };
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
    let mut images = Vec::with_capacity(args.images.len());
    for path in &args.images {
        let bytes =
            std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
        let img =
            decode_image(&bytes, args.max_pixels).with_context(|| format!("{}", path.display()))?;
        images.push(img);
    }
    let model = Model::load(
        &args.model,
        &SessionOptions {
            intra_threads: args.intra_threads,
            // One batch and exit: nothing else wants the cores.
            intra_op_spinning: true,
        },
    )?;
    let mut detector = Detector::new(model);
    let (results, timings) = detector.detect(&images, &opts)?;
    if let Some(base) = &args.draw {
        for (i, (img, res)) in images.iter_mut().zip(&results).enumerate() {
            fisheyedet::draw::draw_detections(img, &res.detections);
            let out = draw_path(base, i, args.images.len());
            img.save(&out)
                .with_context(|| format!("cannot write {}", out.display()))?;
        }
    }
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

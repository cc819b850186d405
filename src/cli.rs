//! The command line's arguments (clap). The engine and data types they become know nothing
//! of clap; the small enums here are the CLI's spelling of them.

use std::path::PathBuf;

use clap::{Parser, Subcommand, ValueEnum};

use fisheyedet::data::synth::OutFormat;
use fisheyedet::engine::detection::MaskFormat;
use fisheyedet::engine::options;
use fisheyedet::engine::preprocess::{DEFAULT_MAX_PIXELS, DEFAULT_MAX_SIDE, ImageLimits};
use fisheyedet::engine::tiles::Tiling;

#[derive(Parser)]
#[command(
    name = "fisheyedet",
    version,
    about = "Object detection for surround-view fisheye cameras (FisheyeDetNet over ONNX Runtime)"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Print a model's fisheyedet metadata and its graph inputs and outputs (JSON).
    Inspect {
        /// The .onnx file.
        model: PathBuf,
    },
    /// Detect objects in images and print one JSON document.
    Detect(DetectArgs),
    /// Detect objects in one frame set (one image per camera) and print one JSON document;
    /// with --world and --bev, the map around the car from the rig's calibrations.
    DetectFrames(DetectFramesArgs),
    /// Serve every graph of a models folder over HTTP and gRPC.
    Serve(Box<fisheyedet::server::config::ServeArgs>),
    /// Measure raw ONNX Runtime and the service (gRPC, four-camera JPEG sets) on one graph at
    /// several batch sizes and on any execution providers, in one run; on a GPU provider also
    /// compare its outputs with the CPU provider's. Prints a Markdown table.
    Bench(Box<BenchArgs>),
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
    /// Lay a COCO dataset folder (as `synth` writes it) out as WoodScape publishes its data:
    /// rgb_images/ (PNG), instance_annotations/, box_2d_annotations/, calibration/.
    ExportWoodscape {
        /// Dataset folder (annotations.json).
        #[arg(long)]
        data: PathBuf,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
    },
    /// Run a graph over recorded drives (MCAP files with one compressed-image topic per
    /// camera, or image folders): a Parquet detections table and an MCAP of annotations for
    /// Foxglove. Resumes a killed run; --shard K/N splits the work between machines.
    Process(Box<ProcessArgs>),
    /// The paper's evaluations on a COCO-format instance dataset.
    Eval {
        #[command(subcommand)]
        which: EvalCommand,
    },
}

#[derive(clap::Args)]
pub struct BenchArgs {
    /// The .onnx graph.
    #[arg(long)]
    pub model: PathBuf,
    #[command(flatten)]
    pub exec: fisheyedet::server::config::ExecArgs,
    /// Batch sizes to measure (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "1,4,8,16,32")]
    pub batches: Vec<usize>,
    /// Seconds per measurement (raw, then service, at each batch size).
    #[arg(long, default_value_t = 5.0)]
    pub seconds: f64,
    /// The four camera images of a set (FV MVL MVR RV); default: the synthetic fixtures.
    #[arg(long, num_args = 4)]
    pub frames: Vec<PathBuf>,
    /// Service sessions (0: 2 on a GPU provider, else one per core).
    #[arg(long, default_value_t = 0)]
    pub sessions: usize,
    /// Closed-loop clients (0: enough four-camera sets to fill every session's batch twice).
    #[arg(long, default_value_t = 0)]
    pub clients: usize,
    /// Also run the frames on the CPU provider and compare (default: on a GPU provider).
    #[arg(long, action = clap::ArgAction::Set)]
    pub compare_cpu: Option<bool>,
    /// Also write the report as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Also load the service with tiled detection (COLSxROWS, e.g. 2x1) and report its
    /// frames/s against the untiled JPEG load's.
    #[arg(long)]
    pub tiles: Option<Tiling>,
}

#[derive(Subcommand)]
pub enum EvalCommand {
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
    /// Ground footprints and the world map against a synth dataset's 3D poses: contact-point
    /// error by distance, recall within 10 m, occupancy errors, and parking slots reported free.
    Ground(GroundArgs),
    /// Tracking metrics per class: CLEAR MOT (MOTA, MOTP, switches) and IDF1, as motmetrics
    /// computes them, on ground positions; identity switches at camera hand-overs apart.
    /// Either scores two JSON files (--truth, --tracks) or runs the tracker over a
    /// `synth --scenario sequence` dataset (--data, with --model or --ground-truth).
    Tracks(TracksArgs),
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
#[command(group(clap::ArgGroup::new("input").required(true).args(["truth", "data"])))]
pub struct TracksArgs {
    /// Truth: a JSON list of {frame, id, x, y, class?, camera?, vx?, vy?} (vehicle frame, m).
    #[arg(long, requires = "tracks")]
    pub truth: Option<PathBuf>,
    /// Tracks, the same form.
    #[arg(long, requires = "truth")]
    pub tracks: Option<PathBuf>,
    /// With --truth: a truth object and a track pair within this distance (m).
    #[arg(long, default_value_t = 1.0, requires = "truth")]
    pub max_distance_m: f64,
    /// A `synth --scenario sequence` dataset: the tracker runs over its frame sets with their
    /// times and ego motion; people pair within 1 m, vehicles within 2.5 m.
    #[arg(long, conflicts_with = "truth")]
    pub data: Option<PathBuf>,
    /// With --data: detections by this graph.
    #[arg(long, requires = "data", conflicts_with = "ground_truth")]
    pub model: Option<PathBuf>,
    /// With --data: detections from the instance masks (24-ray polygons): the tracker's own
    /// limit.
    #[arg(long, requires = "data")]
    pub ground_truth: bool,
    /// With --data: also write the tracks (and the truth beside, `.truth.json`) as track points.
    #[arg(long, requires = "data")]
    pub save_tracks: Option<PathBuf>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["model", "predictions"])))]
pub struct DetectionsArgs {
    /// Dataset folder with annotations.json and the images it names.
    #[arg(long)]
    pub data: PathBuf,
    /// Run this graph over every image of the dataset.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Score a COCO results JSON instead (image_id, category_id, score, bbox and/or
    /// segmentation; optional fisheyedet shape fields oriented_box, ellipse, polygon).
    #[arg(long)]
    pub predictions: Option<PathBuf>,
    /// With --model: also write its predictions as COCO results JSON.
    #[arg(long)]
    pub save_predictions: Option<PathBuf>,
    /// With --model: the score threshold (low, as evaluations use).
    #[arg(long, default_value_t = 0.001)]
    pub score_threshold: f32,
    /// With --model: the NMS IoU threshold.
    #[arg(long, default_value_t = options::DEFAULT_IOU_THRESHOLD)]
    pub iou_threshold: f64,
    /// With --model: detections kept per image (COCOeval's maxDets).
    #[arg(long, default_value_t = 100)]
    pub max_detections: usize,
    /// With --model: decode JPEGs at a reduced DCT scale where the model input allows it, as
    /// `serve` does by default (`false`: full-size decoding).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub jpeg_dct_scaling: bool,
    /// With --model: tiled detection, each image also run as a COLSxROWS grid of overlapping
    /// windows (e.g. 2x2; docs/tiles.md).
    #[arg(long)]
    pub tiles: Option<Tiling>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("source").required(true).args(["model", "predictions", "ground_truth_masks"])))]
pub struct GroundArgs {
    /// A synth dataset folder (annotations.json with 3D poses, calibration/, images/).
    #[arg(long)]
    pub data: PathBuf,
    /// Run this graph over every image.
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Lift a COCO results JSON's predictions instead.
    #[arg(long)]
    pub predictions: Option<PathBuf>,
    /// Lift the instance masks themselves (the method's own limit).
    #[arg(long)]
    pub ground_truth_masks: bool,
    /// Predictions below this score are not lifted (the service's default).
    #[arg(long, default_value_t = options::DEFAULT_SCORE_THRESHOLD)]
    pub score_threshold: f32,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn parse_size(s: &str) -> std::result::Result<(u32, u32), String> {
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
pub struct SynthArgs {
    /// Output folder (images/, masks/, calibration/, annotations.json).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of scenes (each seen by FV, MVL, MVR, RV).
    #[arg(long, default_value_t = 10)]
    pub scenes: u64,
    /// Seed: the same seed gives the same dataset.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, default_value_t = 1280)]
    pub width: u32,
    #[arg(long, default_value_t = 966)]
    pub height: u32,
    #[arg(long, value_enum, default_value_t = ImageFormat::Jpeg)]
    pub format: ImageFormat,
    /// street: objects anywhere around the car; parking: the paper's case, the car beside a
    /// free slot between two parked cars (slot widths 2.4/2.8/3.2 m at 1/2/3 m, both sides;
    /// in the street styles a car park's aisle).
    /// distractors: the street styles' world with nothing to detect (false alarms).
    /// sequence: moving scenes (people walking across the camera seams, cars pulling out, the
    /// ego car still, at 2 or 4 m/s, straight or turning), --frames per sequence at --fps,
    /// with track ids, velocities and times in annotations.json; --scenes counts frame sets.
    #[arg(long, value_enum, default_value_t = ScenarioArg::Street)]
    pub scenario: ScenarioArg,
    /// With --scenario sequence: frame sets per sequence.
    #[arg(long, default_value_t = 30)]
    pub frames: u64,
    /// With --scenario sequence: frames per second.
    #[arg(long, default_value_t = 10.0)]
    pub fps: f64,
    /// The looks, comma-separated, one drawn per scene: classic (the original world: flat
    /// ground, box vehicles, capsule people), or the street world in sunny, overcast, dusk or
    /// random (random colours on every surface, random shapes). A family left out of
    /// training is a held-out set.
    #[arg(long, value_delimiter = ',', default_value = "classic")]
    pub style: Vec<String>,
    /// The street styles' people: simple (capsule torso and limbs, what the bundled graphs
    /// learned; the held-out sets of their cards) or detailed (jointed figures: shoulders wider
    /// than hips, knees, elbows, hands, hair, hats, skirts, coats, backpacks).
    #[arg(long, value_enum, default_value_t = PeopleArg::Simple)]
    pub people: PeopleArg,
}

/// `synth --people`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum PeopleArg {
    Simple,
    Detailed,
}

impl From<PeopleArg> for fisheyedet::data::synth::People {
    fn from(p: PeopleArg) -> Self {
        match p {
            PeopleArg::Simple => fisheyedet::data::synth::People::Simple,
            PeopleArg::Detailed => fisheyedet::data::synth::People::Detailed,
        }
    }
}

/// `synth --scenario`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ScenarioArg {
    Street,
    Parking,
    Distractors,
    Sequence,
}

impl From<ScenarioArg> for fisheyedet::data::synth::Scenario {
    fn from(s: ScenarioArg) -> Self {
        match s {
            ScenarioArg::Street => fisheyedet::data::synth::Scenario::Street,
            ScenarioArg::Parking => fisheyedet::data::synth::Scenario::Parking,
            ScenarioArg::Distractors => fisheyedet::data::synth::Scenario::Distractors,
            ScenarioArg::Sequence => fisheyedet::data::synth::Scenario::Sequence,
        }
    }
}

#[derive(clap::Args)]
pub struct DetectFramesArgs {
    #[command(flatten)]
    pub detect: DetectArgs,
    /// The camera of each image, in order.
    #[arg(long, value_delimiter = ',', default_value = "FV,MVL,MVR,RV")]
    pub cameras: Vec<String>,
    /// A rig folder (a WoodScape calibration JSON per camera, optional ego.json); the built-in
    /// default rig (rigs/default, the one synth renders with) otherwise.
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Add each detection's ground footprint and the world map to the JSON.
    #[arg(long)]
    pub world: bool,
    /// Write the bird's-eye picture (PNG): the images with their detections around the map.
    #[arg(long)]
    pub bev: Option<PathBuf>,
}

#[derive(clap::Args)]
pub struct ProcessArgs {
    /// The .onnx model.
    #[arg(long, env = "FISHEYEDET_MODEL")]
    pub model: PathBuf,
    /// Recordings: .mcap files, folders of .mcap files, image folders (`NNNNN_FV.png`, …),
    /// WoodScape roots (their rgb_images/), or object-storage URLs (s3://, gs://, az://: every
    /// .mcap object under it).
    #[arg(required = true)]
    pub inputs: Vec<String>,
    /// Output folder or object-storage URL (detections/, annotations/, summary/; _work/ while a
    /// run goes on).
    #[arg(long)]
    pub out: String,
    /// Where recordings from object storage are downloaded, one at a time, to be read.
    #[arg(long, env = "FISHEYEDET_CACHE")]
    pub cache: Option<PathBuf>,
    /// The cameras of a frame set, in order.
    #[arg(long, value_delimiter = ',', default_value = "FV,MVL,MVR,RV")]
    pub cameras: Vec<String>,
    /// A camera's topic, as CAMERA=TOPIC (repeat for each); without any, image topics are
    /// matched by the words in their names (front/fv, left/mvl, right/mvr, rear/back/rv).
    #[arg(long = "topic", value_parser = parse_topic)]
    pub topics: Vec<(String, String)>,
    /// Frames of one set are at most this many milliseconds apart.
    #[arg(long, default_value_t = 20.0)]
    pub tolerance_ms: f64,
    /// The frame rate that times an image folder's sets.
    #[arg(long, default_value_t = 10.0)]
    pub folder_fps: f64,
    /// Frames per ONNX Runtime batch.
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Frame sets per chunk: what a killed run redoes at most, and the unit of sharding.
    #[arg(long, default_value_t = 100)]
    pub chunk_sets: u64,
    /// This run's share of the work, K/N (0 ≤ K < N); a Kubernetes Indexed Job passes
    /// JOB_COMPLETION_INDEX as K.
    #[arg(long, default_value = "0/1")]
    pub shard: String,
    /// Ground contacts, merged objects and the map topic from the rig's calibrations.
    #[arg(long)]
    pub world: bool,
    /// With --world: follow the merged objects over the sets (track, track_state, track_x/y,
    /// track_vx/vy columns); a tracker per chunk, so tracks run for at most --chunk-sets sets.
    /// Without ego motion the car is taken to stand still: velocities are relative to it.
    #[arg(long, requires = "world")]
    pub track: bool,
    /// A rig folder (a WoodScape calibration JSON per camera, optional ego.json); the built-in
    /// default rig otherwise.
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Do not write the annotations MCAP.
    #[arg(long)]
    pub no_annotations: bool,
    /// Then measure raw ONNX Runtime on the same graph and batch for this many seconds and
    /// print both rates.
    #[arg(long)]
    pub compare_raw: Option<f64>,
    #[command(flatten)]
    pub run: RunArgs,
}

fn parse_topic(s: &str) -> Result<(String, String), String> {
    let (cam, topic) = s
        .split_once('=')
        .ok_or_else(|| format!("{s:?}: expected CAMERA=TOPIC"))?;
    Ok((cam.to_string(), topic.to_string()))
}

#[derive(clap::Args)]
pub struct DetectArgs {
    /// The .onnx model.
    #[arg(long, env = "FISHEYEDET_MODEL")]
    pub model: PathBuf,
    /// JPEG or PNG images; all go through the model as one batch.
    #[arg(required = true)]
    pub images: Vec<PathBuf>,
    /// Write the image with the detections drawn (PNG or JPEG by extension). With several
    /// images, the image's index is appended to the file stem.
    #[arg(long)]
    pub draw: Option<PathBuf>,
    #[command(flatten)]
    pub run: RunArgs,
}

/// How a graph runs and what it keeps: `detect`, `detect-frames` and `process` share these.
#[derive(clap::Args)]
pub struct RunArgs {
    /// Minimum objectness x class probability.
    #[arg(long, default_value_t = options::DEFAULT_SCORE_THRESHOLD)]
    pub score_threshold: f32,
    /// NMS IoU threshold (same class, exact IoU of the representation).
    #[arg(long, default_value_t = options::DEFAULT_IOU_THRESHOLD)]
    pub iou_threshold: f64,
    /// At most this many detections per image.
    #[arg(long, default_value_t = options::DEFAULT_MAX_DETECTIONS)]
    pub max_detections: usize,
    /// At most this many candidates (best scores) into NMS.
    #[arg(long, default_value_t = options::DEFAULT_MAX_CANDIDATES)]
    pub max_candidates: usize,
    /// Instance masks in the output (`process`: COCO RLE counts in the table's `rle` column).
    #[arg(long, value_enum, default_value_t = Masks::None)]
    pub masks: Masks,
    /// ONNX Runtime intra-op threads (0 = one per core).
    #[arg(long, env = "FISHEYEDET_INTRA_THREADS", default_value_t = 0)]
    pub intra_threads: usize,
    /// Refuse images with more pixels than this (checked from the header, before decoding;
    /// `process` skips such a frame).
    #[arg(long, default_value_t = DEFAULT_MAX_PIXELS)]
    pub max_pixels: u64,
    /// Refuse images with a side longer than this (checked from the header).
    #[arg(long, default_value_t = DEFAULT_MAX_SIDE)]
    pub max_side: u32,
    /// Decode JPEGs at a reduced DCT scale where the model input allows it, and box-average raw
    /// YUV frames likewise, as `serve` does by default (`false`: full-size decoding).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub jpeg_dct_scaling: bool,
    /// Tiled detection: each image also runs as a COLSxROWS grid of overlapping windows (e.g.
    /// 2x2), for small objects, at 1 + COLS*ROWS model inputs per image; JPEG and PNG only
    /// (docs/tiles.md).
    #[arg(long)]
    pub tiles: Option<Tiling>,
}

/// `--masks`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Masks {
    None,
    Rle,
    Polygon,
}

impl RunArgs {
    pub fn detect_options(&self) -> options::DetectOptions {
        options::DetectOptions {
            score_threshold: self.score_threshold,
            nms: options::NmsOptions {
                iou_threshold: self.iou_threshold,
                max_candidates: self.max_candidates,
                max_detections: self.max_detections,
            },
            masks: self.masks.into(),
            tiles: self.tiles,
            ..options::DetectOptions::default()
        }
    }

    pub fn limits(&self) -> ImageLimits {
        ImageLimits {
            max_pixels: self.max_pixels,
            max_side: self.max_side,
        }
    }
}

impl From<Masks> for MaskFormat {
    fn from(m: Masks) -> Self {
        match m {
            Masks::None => MaskFormat::None,
            Masks::Rle => MaskFormat::Rle,
            Masks::Polygon => MaskFormat::Polygon,
        }
    }
}

/// `synth --format`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum ImageFormat {
    Jpeg,
    Png,
}

impl From<ImageFormat> for OutFormat {
    fn from(f: ImageFormat) -> Self {
        match f {
            ImageFormat::Jpeg => OutFormat::Jpeg,
            ImageFormat::Png => OutFormat::Png,
        }
    }
}

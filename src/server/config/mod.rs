//! `fisheyedet serve` configuration: every option is a flag with an environment fallback,
//! validated into one [`ServeConfig`] before anything starts.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use clap::{Args, ValueEnum};

use crate::engine::options::DEFAULT_MAX_MASK_COLUMNS;
use crate::engine::preprocess::{DEFAULT_MAX_PIXELS, DEFAULT_MAX_SIDE, ImageLimits};
use crate::server::error::StartError;

mod conn;
mod ops;
mod tiles;

pub use tiles::TileDefaults;

pub use conn::{ConnArgs, ConnConfig};
pub use ops::{OpsArgs, OpsConfig, TlsFiles};

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum LogFormat {
    Pretty,
    Json,
}

#[derive(Debug, Clone, Args)]
pub struct ServeArgs {
    /// Folder of .onnx graphs to serve; each is served under its file stem (models/box.onnx → "box").
    #[arg(long, env = "FISHEYEDET_MODELS", default_value = "models")]
    pub models: PathBuf,
    /// Folder of rigs, one sub-folder per rig (a WoodScape calibration JSON per camera, and
    /// optionally ego.json with the car's outline), for frame sets that ask for `world`. The
    /// rig `default` (the one `synth` renders with) is built in; a folder of that name
    /// replaces it.
    #[arg(long, env = "FISHEYEDET_RIGS", default_value = "rigs")]
    pub rigs: PathBuf,
    /// HTTP listen address.
    #[arg(long, env = "FISHEYEDET_HTTP", default_value = "0.0.0.0:8080")]
    pub http: SocketAddr,
    /// gRPC listen address.
    #[arg(long, env = "FISHEYEDET_GRPC", default_value = "0.0.0.0:50051")]
    pub grpc: SocketAddr,
    /// Largest batch a model runs (frames).
    #[arg(long, env = "FISHEYEDET_MAX_BATCH", default_value_t = 8)]
    pub max_batch: usize,
    /// How long an idle worker waits after the oldest queued frame for a fuller batch. 0 (the
    /// default): a batch leaves as soon as a worker is idle; batches still grow under load,
    /// while every worker is busy.
    #[arg(long, env = "FISHEYEDET_MAX_QUEUE_DELAY_MS", default_value_t = 0.0)]
    pub max_queue_delay_ms: f64,
    /// Frames admitted per model (queued, preprocessing or running); beyond it requests get 429.
    #[arg(long, env = "FISHEYEDET_MAX_QUEUE", default_value_t = 64)]
    pub max_queue: usize,
    /// ONNX Runtime intra-op threads per session (0 = one per core). The default, one thread
    /// per session and one session per core, measured best on CPU for both throughput and idle
    /// latency (idle workers share a frame set; see the README's benchmarks).
    #[arg(long, env = "FISHEYEDET_INTRA_THREADS", default_value_t = 1)]
    pub intra_threads: usize,
    /// ONNX Runtime sessions (inference threads) per model. Default: one per core on the CPU;
    /// 2 with a GPU provider (one batch on the GPU while the next is copied in; each more
    /// session holds its own GPU memory).
    #[arg(long, env = "FISHEYEDET_SESSIONS_PER_MODEL")]
    pub sessions_per_model: Option<usize>,
    /// Image decode/resize workers (0 = one per core).
    #[arg(long, env = "FISHEYEDET_PREPROCESS_THREADS", default_value_t = 0)]
    pub preprocess_threads: usize,
    /// Largest request body accepted, in bytes.
    #[arg(long, env = "FISHEYEDET_MAX_BODY_BYTES", default_value_t = 32 << 20)]
    pub max_body_bytes: usize,
    /// Largest image accepted, in pixels (checked from the header, before decoding).
    #[arg(long, env = "FISHEYEDET_MAX_PIXELS", default_value_t = DEFAULT_MAX_PIXELS)]
    pub max_pixels: u64,
    /// Longest image side accepted, in pixels (checked from the header, before decoding).
    #[arg(long, env = "FISHEYEDET_MAX_SIDE", default_value_t = DEFAULT_MAX_SIDE)]
    pub max_side: u32,
    /// Most image columns the RLE masks of one image may cover together (the sum of their
    /// widths; it bounds the mask work and the response size). Past it: 422 response_too_large.
    #[arg(long, env = "FISHEYEDET_MAX_MASK_COLUMNS", default_value_t = DEFAULT_MAX_MASK_COLUMNS)]
    pub max_mask_columns: u64,
    /// Decode JPEGs at the smallest DCT scale (1/8, 1/4, 1/2) that still covers the model's
    /// input, and box-average raw YUV frames by the same factor, then resize (`false`: always
    /// resize from full size).
    #[arg(long, env = "FISHEYEDET_JPEG_DCT_SCALING", default_value_t = true, action = clap::ArgAction::Set)]
    pub jpeg_dct_scaling: bool,
    /// Seconds to let accepted work finish after SIGTERM/SIGINT.
    #[arg(long, env = "FISHEYEDET_SHUTDOWN_TIMEOUT_S", default_value_t = 30.0)]
    pub shutdown_timeout_s: f64,
    /// Memory budget per model for its tensors at --max-batch in all its sessions, in MiB; a
    /// graph over it fails to load (alone) with the estimate. 0: half the memory free at load
    /// time (the cgroup limit included).
    #[arg(long, env = "FISHEYEDET_MODEL_MEMORY_MB", default_value_t = 0)]
    pub model_memory_mb: u64,
    /// Each frame set of a gRPC StreamFrames call must be answered within this time (or the
    /// call's own deadline, if sooner); past it the set is answered deadline_exceeded.
    #[arg(long, env = "FISHEYEDET_STREAM_SET_TIMEOUT_S", default_value_t = 30.0)]
    pub stream_set_timeout_s: f64,
    /// Liveness fails (503) while a worker has been on one batch longer than this many seconds.
    #[arg(long, env = "FISHEYEDET_STUCK_WORKER_S", default_value_t = 120.0)]
    pub stuck_worker_s: f64,
    #[command(flatten)]
    pub exec: ExecArgs,
    #[command(flatten)]
    pub conn: ConnArgs,
    #[command(flatten)]
    pub ops: OpsArgs,
    /// Tiled detection for every image frame whose request does not choose (docs/tiles.md):
    /// COLSxROWS (e.g. 2x1), as the request option `tiles`, which overrides it (`tiles=none`:
    /// the whole frame only); per model with NAME=GRID entries, comma-separated
    /// (`2x1,ellipse=none`, `polygon24=2x1,box=2x1`). Each tiled frame takes 1 + COLS·ROWS
    /// model inputs of a batch and of --max-queue. Default (or `none`): one input per frame.
    #[arg(long, env = "FISHEYEDET_TILES")]
    pub tiles: Option<String>,
    /// Log format.
    #[arg(long, env = "FISHEYEDET_LOG_FORMAT", value_enum, default_value_t = LogFormat::Pretty)]
    pub log_format: LogFormat,
}

/// Where the graphs run: ONNX Runtime's execution providers.
#[derive(Debug, Clone, Args)]
pub struct ExecArgs {
    /// Execution providers in priority order (comma-separated): cpu, cuda, tensorrt. ONNX
    /// Runtime gives each node to the first that runs it; cpu takes the rest (and comes last
    /// where named). cuda and tensorrt need the GPU build of ONNX Runtime
    /// (`scripts/install-ort.sh --gpu`, or the image of docker/Dockerfile.gpu); one that the
    /// loaded library lacks, or that fails to register, stops the start (no fall-back to cpu).
    #[arg(
        long = "execution-providers",
        env = "FISHEYEDET_EXECUTION_PROVIDERS",
        value_delimiter = ',',
        default_value = "cpu"
    )]
    pub execution_providers: Vec<crate::engine::providers::Provider>,
    /// The GPU (CUDA device ordinal) for cuda and tensorrt.
    #[arg(long, env = "FISHEYEDET_GPU_DEVICE", default_value_t = 0)]
    pub gpu_device: u32,
    /// TensorRT builds fp16 engines (layers that need it stay fp32).
    #[arg(long, env = "FISHEYEDET_TRT_FP16", default_value_t = true, action = clap::ArgAction::Set)]
    pub trt_fp16: bool,
    /// Folder for TensorRT's engine and timing caches (created if missing), so a restart
    /// loads the engines instead of building them again (minutes for a large graph).
    #[arg(long, env = "FISHEYEDET_TRT_CACHE")]
    pub trt_cache: Option<PathBuf>,
}

impl ExecArgs {
    /// The checked providers (the flags' names in the messages).
    pub fn validate(self) -> Result<crate::engine::providers::Providers, StartError> {
        use crate::engine::providers::{Provider, Providers};
        let bad = |m: String| Err(StartError::Config(m));
        let mut p = match Providers::new(self.execution_providers) {
            Ok(p) => p,
            Err(e) => return bad(format!("--execution-providers: {e}")),
        };
        if self.gpu_device != 0 && !p.uses_gpu() {
            return bad(format!(
                "--gpu-device {} needs cuda or tensorrt in --execution-providers",
                self.gpu_device
            ));
        }
        if self.gpu_device > 63 {
            return bad(format!(
                "--gpu-device must be 0..=63, got {}",
                self.gpu_device
            ));
        }
        if self.trt_cache.is_some() && !p.uses(Provider::Tensorrt) {
            return bad("--trt-cache needs tensorrt in --execution-providers".into());
        }
        p.device_id = self.gpu_device;
        p.trt_fp16 = self.trt_fp16;
        p.trt_cache = self.trt_cache;
        Ok(p)
    }
}

/// The validated configuration.
#[derive(Debug, Clone)]
pub struct ServeConfig {
    pub models: PathBuf,
    pub rigs: PathBuf,
    pub http: SocketAddr,
    pub grpc: SocketAddr,
    pub max_batch: usize,
    pub max_queue_delay: Duration,
    pub max_queue: usize,
    pub intra_threads: usize,
    pub sessions_per_model: usize,
    pub preprocess_threads: usize,
    pub max_body_bytes: usize,
    pub max_pixels: u64,
    pub max_side: u32,
    pub max_mask_columns: u64,
    pub jpeg_dct_scaling: bool,
    pub shutdown_timeout: Duration,
    pub stuck_worker: Duration,
    pub model_memory_mb: u64,
    pub stream_set_timeout: Duration,
    /// The tiling of frames whose request does not choose one (`--tiles`), per model.
    pub tiles: TileDefaults,
    /// Where the graphs run.
    pub providers: crate::engine::providers::Providers,
    pub conn: ConnConfig,
    pub ops: OpsConfig,
    pub log_format: LogFormat,
}

/// `--sessions-per-model` when not given: one per core on the CPU; 2 with a GPU provider (one
/// batch runs while the next is prepared; each more session holds its own GPU memory).
pub fn default_sessions(providers: &crate::engine::providers::Providers) -> usize {
    if providers.uses_gpu() { 2 } else { cores() }
}

/// The cores this process may use (cgroup quotas included).
fn cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

impl ServeConfig {
    /// What an image's header may declare.
    pub fn image_limits(&self) -> ImageLimits {
        ImageLimits {
            max_pixels: self.max_pixels,
            max_side: self.max_side,
        }
    }

    /// The configuration with every flag at its default or its `FISHEYEDET_*` variable (for
    /// embedding and tests, which then set the fields they care about).
    pub fn defaults() -> ServeConfig {
        #[derive(clap::Parser)]
        struct Defaults {
            #[command(flatten)]
            serve: ServeArgs,
        }
        let args = <Defaults as clap::Parser>::parse_from(["fisheyedet"]).serve;
        args.validate()
            .unwrap_or_else(|e| unreachable!("the default flags validate: {e}"))
    }
}

impl ServeArgs {
    pub fn validate(self) -> Result<ServeConfig, StartError> {
        let bad = |m: String| Err(StartError::Config(m));
        if !(1..=256).contains(&self.max_batch) {
            return bad(format!(
                "--max-batch must be 1..=256, got {}",
                self.max_batch
            ));
        }
        if !(self.max_queue_delay_ms.is_finite()
            && (0.0..=10_000.0).contains(&self.max_queue_delay_ms))
        {
            return bad(format!(
                "--max-queue-delay-ms must be 0..=10000, got {}",
                self.max_queue_delay_ms
            ));
        }
        if self.max_queue < self.max_batch {
            return bad(format!(
                "--max-queue ({}) must be at least --max-batch ({}), or no batch could fill",
                self.max_queue, self.max_batch
            ));
        }
        let tiles = match TileDefaults::parse(self.tiles.as_deref().unwrap_or("")) {
            Ok(t) => t,
            Err(e) => return bad(format!("--tiles: {e}")),
        };
        if let Some((whose, t)) = tiles.grids().find(|(_, t)| t.inputs() > self.max_batch) {
            return bad(format!(
                "--tiles {t} ({whose}) takes {} model inputs per frame, more than --max-batch ({}): no frame could run",
                t.inputs(),
                self.max_batch
            ));
        }
        let providers = self.exec.validate()?;
        let sessions_per_model = self
            .sessions_per_model
            .unwrap_or_else(|| default_sessions(&providers));
        if !(1..=64).contains(&sessions_per_model) {
            return bad(format!(
                "--sessions-per-model must be 1..=64, got {sessions_per_model}"
            ));
        }
        if self.max_body_bytes < 1024 {
            return bad(format!(
                "--max-body-bytes must be at least 1024, got {}",
                self.max_body_bytes
            ));
        }
        if self.max_pixels == 0 {
            return bad("--max-pixels must be positive".into());
        }
        if self.max_side == 0 {
            return bad("--max-side must be positive".into());
        }
        if !(self.shutdown_timeout_s.is_finite() && self.shutdown_timeout_s >= 0.0) {
            return bad(format!(
                "--shutdown-timeout-s must be ≥ 0, got {}",
                self.shutdown_timeout_s
            ));
        }
        if !(self.stream_set_timeout_s.is_finite() && self.stream_set_timeout_s > 0.0) {
            return bad(format!(
                "--stream-set-timeout-s must be > 0, got {}",
                self.stream_set_timeout_s
            ));
        }
        if !(self.stuck_worker_s.is_finite() && self.stuck_worker_s > 0.0) {
            return bad(format!(
                "--stuck-worker-s must be > 0, got {}",
                self.stuck_worker_s
            ));
        }
        if self.http == self.grpc && self.http.port() != 0 {
            return bad(format!("--http and --grpc are both {}", self.http));
        }
        if let Some(admin) = self.ops.admin
            && admin.port() != 0
            && (admin == self.http || admin == self.grpc)
        {
            return bad(format!("--admin {admin} is also --http or --grpc"));
        }
        let cores = cores();
        Ok(ServeConfig {
            models: self.models,
            rigs: self.rigs,
            http: self.http,
            grpc: self.grpc,
            max_batch: self.max_batch,
            max_queue_delay: Duration::from_secs_f64(self.max_queue_delay_ms / 1000.0),
            max_queue: self.max_queue,
            intra_threads: self.intra_threads,
            sessions_per_model,
            preprocess_threads: if self.preprocess_threads == 0 {
                cores
            } else {
                self.preprocess_threads
            },
            max_body_bytes: self.max_body_bytes,
            max_pixels: self.max_pixels,
            max_side: self.max_side,
            max_mask_columns: self.max_mask_columns,
            jpeg_dct_scaling: self.jpeg_dct_scaling,
            shutdown_timeout: Duration::from_secs_f64(self.shutdown_timeout_s),
            stuck_worker: Duration::from_secs_f64(self.stuck_worker_s),
            stream_set_timeout: Duration::from_secs_f64(self.stream_set_timeout_s),
            model_memory_mb: self.model_memory_mb,
            tiles,
            providers,
            conn: self.conn.validate(self.max_body_bytes)?,
            ops: self.ops.validate()?,
            log_format: self.log_format,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        serve: ServeArgs,
    }

    fn parse(args: &[&str]) -> Result<ServeConfig, String> {
        let mut all = vec!["x"];
        all.extend_from_slice(args);
        Cli::try_parse_from(all)
            .map_err(|e| e.to_string())?
            .serve
            .validate()
            .map_err(|e| e.to_string())
    }

    #[test]
    fn defaults_validate_and_bad_values_are_named() {
        let c = parse(&[]).unwrap();
        assert_eq!(c.max_batch, 8);
        assert_eq!(c.http.port(), 8080);
        assert_eq!(c.grpc.port(), 50051);
        assert_eq!(c.max_queue_delay, Duration::ZERO);
        assert_eq!(c.sessions_per_model, cores());
        assert_eq!(c.tiles, TileDefaults::default());
        assert_eq!(
            parse(&["--tiles", "none"]).unwrap().tiles,
            TileDefaults::default()
        );
        let two = Some(crate::engine::tiles::Tiling::new(2, 1).unwrap());
        assert_eq!(
            parse(&["--tiles", "2x1"]).unwrap().tiles,
            TileDefaults::all(two)
        );
        let per = parse(&["--tiles", "2x1,ellipse=none"]).unwrap().tiles;
        assert_eq!(
            (per.for_model("box"), per.for_model("ellipse")),
            (two, None)
        );
        assert_eq!(
            c.providers.order(),
            [crate::engine::providers::Provider::Cpu]
        );
        let c = parse(&[
            "--execution-providers",
            "tensorrt,cuda",
            "--gpu-device",
            "2",
            "--trt-fp16",
            "false",
            "--trt-cache",
            "/var/cache/trt",
        ])
        .unwrap();
        assert!(c.providers.uses_gpu());
        assert_eq!(c.sessions_per_model, 2, "a GPU provider's default");
        assert_eq!(c.providers.device_id, 2);
        assert!(!c.providers.trt_fp16);
        assert_eq!(
            c.providers.trt_cache.as_deref(),
            Some(std::path::Path::new("/var/cache/trt"))
        );
        for (args, needle) in [
            (vec!["--max-batch", "0"], "--max-batch"),
            (vec!["--max-queue", "4"], "--max-queue (4)"),
            (vec!["--tiles", "3x3"], "--tiles 3x3 (every model) takes 10"),
            (vec!["--tiles", "2x1,box=3x3"], "--tiles 3x3 (box) takes 10"),
            (
                vec!["--tiles", "box=2x1,box=2x2"],
                "--tiles: model box named twice",
            ),
            (vec!["--tiles", "1x1"], "at least two windows"),
            (vec!["--tiles", "big"], "--tiles: tiles must be COLSxROWS"),
            (vec!["--max-queue-delay-ms=-1"], "--max-queue-delay-ms"),
            (vec!["--sessions-per-model", "0"], "--sessions-per-model"),
            (
                vec!["--http", "127.0.0.1:9", "--grpc", "127.0.0.1:9"],
                "both",
            ),
            (vec!["--admin", "0.0.0.0:8080"], "--admin"),
            (
                vec!["--cors-origin", "https://a.example/x"],
                "--cors-origin",
            ),
            (vec!["--cors-origin", "a.example"], "--cors-origin"),
            (vec!["--watch-interval-s", "0"], "--watch-interval-s"),
            (vec!["--tls-cert", "c.pem"], "--tls-key"),
            (
                vec!["--execution-providers", "rocm"],
                "one of cpu, cuda, tensorrt",
            ),
            (
                vec!["--execution-providers", "cpu,cuda"],
                "cpu must come last",
            ),
            (vec!["--gpu-device", "1"], "needs cuda or tensorrt"),
            (
                vec!["--execution-providers", "cuda", "--trt-cache", "/tmp/t"],
                "--trt-cache needs tensorrt",
            ),
        ] {
            let e = parse(&args).unwrap_err();
            assert!(e.contains(needle), "{args:?}: {e}");
        }
    }
}

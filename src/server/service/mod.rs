//! The serving core shared by HTTP and gRPC. A frame set goes through [`Service::detect_frames`]
//! as four plain steps:
//!
//! 1. [`Service::admit`]: the model is ready, the request is well formed, and a permit for each
//!    frame is free (bounded: fails fast with `queue_full`);
//! 2. [`Service::preprocess`]: decode + resize every camera in the bounded CPU pool, off the
//!    async runtime ([`crate::engine::pipeline::prepare_image`]);
//! 3. [`Service::submit`]: one [`Job`] per frame into the model's batcher, which hands whole
//!    batches to a worker ([`crate::server::worker`]) that runs the engine's pipeline;
//! 4. [`Service::gather`]: one oneshot answer per frame, back into one result.

use std::collections::BTreeMap;
use std::sync::{Arc, RwLock};

use bytes::Bytes;
use serde::Serialize;
use tokio::sync::{OwnedSemaphorePermit, Semaphore, mpsc};

use crate::engine::contract::{InputSpec, ModelSpec, Representation};
use crate::engine::detection::Detection;
use crate::engine::options::DetectOptions;
use crate::engine::pipeline::{PreparedFrame, Timings, ms, prepare_image, prepare_raw};
use crate::engine::preprocess::Preprocessor;
use crate::engine::preprocess::RawLayout;
use crate::engine::tiles::Tiling;
use crate::server::config::ServeConfig;
use crate::server::error::{ApiError, ErrorKind, StartError};
use crate::server::metrics::{GaugeGuard, Metrics, RejectReason};
use crate::server::registry::{
    GraphFile, ModelEntry, ModelState, ModelVersion, discover, read, write,
};
use crate::server::worker::{FrameOutcome, Job};

mod frames;

/// Most cameras in one frame set.
pub const MAX_CAMERAS: usize = 8;

/// The `model` label of requests for a model the service does not serve.
pub const UNKNOWN_MODEL: &str = "_unknown";

/// How much of an unknown model name an error message repeats.
const MAX_SHOWN_NAME: usize = 64;

/// One camera image of a frame set: encoded (JPEG, PNG), or a raw frame whose layout `raw`
/// gives.
pub struct FrameInput {
    pub camera: String,
    pub bytes: FrameBytes,
    pub raw: Option<RawLayout>,
}

/// A frame's bytes: in the request, or in a shared-memory region (read on the thread that
/// preprocesses the frame, right before).
pub enum FrameBytes {
    Inline(Bytes),
    Shared(crate::server::shm::ShmPart),
}

impl FrameBytes {
    /// The bytes, when they came in the request.
    pub fn inline(&self) -> Option<&Bytes> {
        match self {
            FrameBytes::Inline(b) => Some(b),
            FrameBytes::Shared(_) => None,
        }
    }
}

impl From<Bytes> for FrameBytes {
    fn from(b: Bytes) -> FrameBytes {
        FrameBytes::Inline(b)
    }
}

impl FrameInput {
    /// An encoded image.
    pub fn encoded(camera: impl Into<String>, bytes: Bytes) -> FrameInput {
        FrameInput {
            camera: camera.into(),
            bytes: bytes.into(),
            raw: None,
        }
    }
}

/// A camera's result.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct CameraResult {
    pub camera: String,
    pub width: u32,
    pub height: u32,
    pub detections: Vec<Detection>,
}

#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct FrameSetResult {
    pub model: String,
    /// The version that answered (the first 12 hex digits of its graph's sha256).
    pub model_version: String,
    pub representation: Representation,
    pub cameras: Vec<CameraResult>,
    /// The slowest frame's stage times.
    pub timings: Timings,
    /// One map around the car (frame sets with `world=true`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub world: Option<crate::engine::world::World>,
}

/// An admitted frame set: the model's contract, its batcher, and the frames' permits. The
/// permits are shared by everything doing the set's work (each decode, each queued or running
/// job), so they come back when the work ends, not when the client hangs up.
struct Admitted {
    spec: ModelSpec,
    version: String,
    batches: mpsc::Sender<Vec<Job>>,
    permit: Arc<OwnedSemaphorePermit>,
}

pub struct Service {
    pub config: ServeConfig,
    pub metrics: Arc<Metrics>,
    /// The served names; a reload adds, replaces and removes entries.
    pub(crate) models: RwLock<BTreeMap<String, Arc<ModelEntry>>>,
    /// One reload at a time.
    pub(crate) reloading: tokio::sync::Mutex<()>,
    preprocess: Arc<Semaphore>,
    /// KiB of request bodies being received (`--max-inflight-body-bytes`).
    body_kib: Arc<Semaphore>,
    /// The rigs frame sets may name (`--rigs`, and the built-in `default`).
    pub rigs: BTreeMap<String, Arc<crate::engine::rig::Rig>>,
    /// The API keys, when `--api-keys-file` is set.
    pub keys: Option<crate::server::auth::ApiKeys>,
    /// Turns true once, at shutdown (read by admission, awaited by streams that must end).
    stopping: tokio::sync::watch::Sender<bool>,
    /// Clients' registered shared-memory regions (the v2 `system_shared_memory` extension).
    pub shm: crate::server::shm::SharedMemory,
}

impl Service {
    /// Registers every graph of the models folder and starts loading them in the background
    /// (load, contract checks, warm-up at each batch size 1..=max_batch). Must be called
    /// inside a Tokio runtime. A graph that fails is reported as failed; the others serve.
    pub fn start(config: ServeConfig) -> Result<Arc<Service>, StartError> {
        if config.providers.uses_gpu() {
            config
                .providers
                .check()
                .map_err(|e| StartError::Provider(e.to_string()))?;
            if let Some(dir) = &config.providers.trt_cache {
                std::fs::create_dir_all(dir).map_err(|e| {
                    StartError::Config(format!("--trt-cache {}: {e}", dir.display()))
                })?;
            }
            tracing::info!(
                providers = ?config.providers.order(),
                gpu_device = config.providers.device_id,
                library = ?crate::engine::runtime::loaded(),
                "execution providers registered"
            );
        }
        let metrics = Arc::new(Metrics::new());
        let keys = match &config.ops.api_keys_file {
            Some(f) => Some(crate::server::auth::ApiKeys::load(f).map_err(StartError::Config)?),
            None => None,
        };
        let rigs = load_rigs(&config.rigs)?;
        let service = Arc::new(Service {
            rigs,
            keys,
            preprocess: Arc::new(Semaphore::new(config.preprocess_threads)),
            // Rounded up, as each body's share is: a budget equal to --max-body-bytes must
            // admit one body of that size whatever the byte counts.
            body_kib: Arc::new(Semaphore::new(
                config.conn.max_inflight_body_bytes.div_ceil(1024),
            )),
            models: RwLock::new(BTreeMap::new()),
            reloading: tokio::sync::Mutex::new(()),
            config,
            metrics,
            stopping: tokio::sync::watch::Sender::new(false),
            shm: crate::server::shm::SharedMemory::new(Default::default()),
        });
        for (name, path) in discover(&service.config.models)? {
            let (entry, file) = service.register(name, &path, true);
            if let Some(file) = file {
                let (entry, svc) = (entry.clone(), service.clone());
                let handle = tokio::runtime::Handle::current();
                std::thread::Builder::new()
                    .name(format!("load-{}", entry.name))
                    .spawn(move || svc.load_version(&entry, &entry.current(), &file, &handle))
                    .map_err(StartError::Thread)?;
            }
        }
        Ok(service)
    }

    /// Adds the entry of a newly found graph file, loading (or failed, if the file cannot be
    /// read); returns it and the file to load.
    pub(crate) fn register(
        &self,
        name: String,
        path: &std::path::Path,
        initial: bool,
    ) -> (Arc<ModelEntry>, Option<GraphFile>) {
        self.metrics.register_model(&name);
        let (version, file) = match GraphFile::read(path) {
            Ok(f) => (ModelVersion::new(&f), Some(f)),
            Err(e) => {
                tracing::error!(model = %name, error = %e, "cannot read the graph file");
                let why = format!("its graph file could not be read ({})", e.kind());
                (ModelVersion::unreadable(path, why), None)
            }
        };
        let entry = Arc::new(ModelEntry::new(
            name.clone(),
            Arc::new(version),
            self.config.max_queue,
            initial,
        ));
        write(&self.models).insert(name, entry.clone());
        (entry, file)
    }

    /// Loads `version` of `entry` from `file` (blocking); once it is ready and current, the
    /// model's metrics say so.
    pub(crate) fn load_version(
        &self,
        entry: &ModelEntry,
        version: &ModelVersion,
        file: &GraphFile,
        rt: &tokio::runtime::Handle,
    ) {
        version.load(&entry.name, &file.bytes, &self.config, &self.metrics, rt);
        if version.is_ready() && std::ptr::eq(&*entry.current(), version) {
            self.metrics.serving(&entry.name, &version.id, None);
        }
    }

    /// A snapshot of the served models, by name.
    pub fn models(&self) -> Vec<Arc<ModelEntry>> {
        read(&self.models).values().cloned().collect()
    }

    /// Every served model's listing, with its tiling default (`--tiles`).
    pub fn model_infos(&self) -> Vec<crate::server::registry::ModelInfo> {
        self.models()
            .iter()
            .map(|m| m.info(&self.config.tiles))
            .collect()
    }

    pub fn model(&self, name: &str) -> Result<Arc<ModelEntry>, ApiError> {
        let models = read(&self.models);
        models.get(name).cloned().ok_or_else(|| {
            // A client's name is echoed only in part: it may be kilobytes long.
            let mut shown: String = name.chars().take(MAX_SHOWN_NAME).collect();
            if shown.len() < name.len() {
                shown.push('…');
            }
            ApiError::new(
                ErrorKind::ModelNotFound,
                format!(
                    "no model named {shown:?} (served: {})",
                    models.keys().cloned().collect::<Vec<_>>().join(", ")
                ),
            )
        })
    }

    /// Reserves room for a request body of `declared` bytes (its Content-Length; unknown
    /// counts as `--max-body-bytes`) under `--max-inflight-body-bytes`, before it is read.
    pub fn reserve_body(&self, declared: Option<u64>) -> Result<OwnedSemaphorePermit, ApiError> {
        let limit = self.config.max_body_bytes;
        let bytes = match declared {
            Some(n) if n > limit as u64 => {
                return Err(ApiError::new(
                    ErrorKind::PayloadTooLarge,
                    format!("the request body is over the {limit}-byte limit"),
                ));
            }
            Some(n) => n as usize,
            None => limit,
        };
        let kib = bytes.div_ceil(1024).max(1) as u32;
        self.body_kib.clone().try_acquire_many_owned(kib).map_err(|_| {
            let max = self.config.conn.max_inflight_body_bytes;
            ApiError::new(
                ErrorKind::QueueFull,
                format!(
                    "the server is receiving {} MiB of request bodies (limit {} MiB); retry later",
                    (max.div_ceil(1024)).saturating_sub(self.body_kib.available_permits()) >> 10,
                    max >> 20
                ),
            )
        })
    }

    /// One finished request in the metrics. A model name the service does not serve is
    /// counted under [`UNKNOWN_MODEL`]: label values come from the URL or the message, and a
    /// client must not be able to add series (memory) to `/metrics` with made-up names.
    pub fn observe_request(&self, model: &str, endpoint: &str, status: &str, seconds: f64) {
        let label = if read(&self.models).contains_key(model) {
            model
        } else {
            UNKNOWN_MODEL
        };
        self.metrics
            .observe_request(label, endpoint, status, seconds);
    }

    /// Frames of `model` admitted and not yet answered.
    pub fn in_flight(&self, model: &str) -> usize {
        read(&self.models).get(model).map_or(0, |m| {
            self.config.max_queue - m.admitted.available_permits()
        })
    }

    /// Ready when not shutting down, at least one model loaded, and none of those found at
    /// start still loading (a model added by a reload does not take readiness away while it
    /// loads; a replaced version is swapped only once its successor is warm).
    pub fn ready(&self) -> bool {
        let models = read(&self.models);
        !self.is_shutting_down()
            && models.values().any(|m| m.state() == ModelState::Ready)
            && models
                .values()
                .all(|m| !m.initial || m.state() != ModelState::Loading)
    }

    /// Live unless a worker has been on one batch longer than `--stuck-worker-s` (a hung
    /// inference: the orchestrator should restart the process). Returns the stuck model.
    pub fn stuck(&self) -> Option<(String, std::time::Duration)> {
        read(&self.models).values().find_map(|m| {
            let busy = m.longest_busy();
            (busy > self.config.stuck_worker).then(|| (m.name.clone(), busy))
        })
    }

    pub fn begin_shutdown(&self) {
        self.stopping.send_replace(true);
    }

    /// Resolves once shutdown has begun.
    pub fn stopped(&self) -> impl std::future::Future<Output = ()> + Send + 'static {
        let mut rx = self.stopping.subscribe();
        async move {
            let _ = rx.wait_for(|s| *s).await;
        }
    }

    pub fn is_shutting_down(&self) -> bool {
        *self.stopping.borrow()
    }

    /// Closes every batcher's input so queued work drains and the workers exit.
    pub fn close(&self) {
        for m in read(&self.models).values() {
            m.close();
        }
    }
}

/// The built-in `default` rig, then each sub-folder of `dir` (a missing folder leaves the
/// built-in one alone); the grids' visibility tables are made here, not on a first request.
fn load_rigs(
    dir: &std::path::Path,
) -> Result<BTreeMap<String, Arc<crate::engine::rig::Rig>>, StartError> {
    use crate::engine::rig::Rig;
    let mut rigs = BTreeMap::new();
    rigs.insert("default".to_string(), Arc::new(Rig::builtin()));
    match std::fs::read_dir(dir) {
        Ok(rd) => {
            let mut dirs: Vec<_> = rd
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.is_dir())
                .collect();
            dirs.sort();
            for d in dirs {
                let rig = Rig::load(&d).map_err(StartError::Config)?;
                rigs.insert(rig.name.clone(), Arc::new(rig));
            }
        }
        Err(e) => {
            tracing::info!(rigs = %dir.display(), error = %e, "no rigs folder: only the built-in default rig")
        }
    }
    for rig in rigs.values() {
        rig.warm();
    }
    Ok(rigs)
}

/// `opts` with the `tiles` of a query or a gRPC request: "COLSxROWS", "none" (the whole frame
/// only), or absent or empty: the server's `--tiles` (`default`).
pub fn with_tiles(
    mut opts: DetectOptions,
    tiles: Option<&str>,
    default: Option<Tiling>,
) -> Result<DetectOptions, ApiError> {
    opts.tiles = match tiles.map(str::trim).filter(|t| !t.is_empty()) {
        None => default,
        Some(t) => Tiling::parse_or_none(t).map_err(ApiError::from)?,
    };
    Ok(opts)
}

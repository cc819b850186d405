//! The models being served and their lifecycle. Each name (a graph's file stem in `--models`)
//! is a [`ModelEntry`]; what it serves is one [`ModelVersion`]: a graph's bytes, named by the
//! start of their sha256, loaded and warmed in the background (each of `--sessions-per-model`
//! pipelines at every batch size), then served by a batcher and its workers. A reload
//! ([`crate::server::reload`]) loads a changed graph as a new version beside the serving one
//! and swaps it in; requests already admitted finish on the version that admitted them.

use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};
use std::time::{Instant, SystemTime};

use serde::Serialize;
use tokio::sync::{Semaphore, mpsc};

use crate::engine::contract::{ModelSpec, Representation};
use crate::engine::model::{Model, SessionOptions};
use crate::engine::pipeline::Pipeline;
use crate::engine::providers::{Provider, Providers};
use crate::server::batcher;
use crate::server::config::{ServeConfig, TileDefaults};
use crate::server::error::StartError;
use crate::server::metrics::Metrics;
use crate::server::worker::{Job, WorkerHealth, Workers};

/// Most characters of a failure reason that clients see.
const MAX_PUBLIC_REASON: usize = 300;

/// A model's lifecycle.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ModelState {
    Loading,
    Ready,
    Failed(String),
}

/// The state's name, as clients see it.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum ModelStatus {
    Loading,
    Ready,
    Failed,
}

impl ModelStatus {
    pub fn as_str(self) -> &'static str {
        match self {
            ModelStatus::Loading => "loading",
            ModelStatus::Ready => "ready",
            ModelStatus::Failed => "failed",
        }
    }
}

/// What clients see of a model (HTTP and gRPC).
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct ModelInfo {
    /// The name requests use (the graph's file stem).
    pub name: String,
    pub state: ModelStatus,
    /// Why it failed, when it did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    pub ready: bool,
    /// The version serving (or loading, or failed): the first 12 hex digits of the graph
    /// file's sha256.
    pub version: String,
    /// When this version became ready (RFC 3339, UTC).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub loaded_at: Option<String>,
    /// The last replacement that failed to load while this version kept serving.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rejected: Option<Rejected>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub representation: Option<Representation>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub classes: Option<Vec<String>>,
    /// [width, height] of the model input.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub input_size: Option<[u32; 2]>,
    /// Polygon rays (polygon models).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rays: Option<u32>,
    /// The graph's own name from its metadata.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub graph_name: Option<String>,
    /// The execution providers its sessions run on, in priority order: ONNX Runtime gives
    /// each node to the first that takes it, and `cpu` (always last) runs the rest. Empty
    /// until loaded.
    pub execution_providers: Vec<Provider>,
    /// The GPU it runs on, when a GPU provider is in use.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub gpu_device: Option<u32>,
    /// The tiling of this model's frames whose request does not choose (`serve --tiles`):
    /// COLSxROWS, or `none` (the whole frame only).
    #[schema(example = "2x1")]
    pub tiles: String,
}

/// A replacement graph that failed to load or warm; the version before it still serves.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct Rejected {
    pub version: String,
    pub reason: String,
    /// RFC 3339, UTC.
    pub at: String,
    #[serde(skip)]
    pub(crate) file: FileStamp,
}

/// A graph file's size and modification time: what a reload compares before it hashes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FileStamp {
    len: u64,
    modified: Option<SystemTime>,
}

impl FileStamp {
    pub fn of(path: &Path) -> std::io::Result<FileStamp> {
        let m = std::fs::metadata(path)?;
        Ok(FileStamp {
            len: m.len(),
            modified: m.modified().ok(),
        })
    }
}

/// The first 12 hex digits of the sha256 of a graph's bytes: its version.
pub fn version_of(bytes: &[u8]) -> String {
    use sha2::Digest;
    let digest = sha2::Sha256::digest(bytes);
    digest.iter().take(6).map(|b| format!("{b:02x}")).collect()
}

/// A graph file read once: its bytes, its version and its stamp.
pub struct GraphFile {
    pub path: PathBuf,
    pub bytes: Vec<u8>,
    pub version: String,
    pub stamp: FileStamp,
}

impl GraphFile {
    pub fn read(path: &Path) -> std::io::Result<GraphFile> {
        let stamp = FileStamp::of(path)?;
        let bytes = std::fs::read(path)?;
        Ok(GraphFile {
            path: path.to_path_buf(),
            version: version_of(&bytes),
            bytes,
            stamp,
        })
    }
}

pub fn rfc3339(t: SystemTime) -> String {
    humantime::format_rfc3339_seconds(t).to_string()
}

/// One version of a model: one graph's bytes, loaded (or loading, or failed), with its
/// batcher and workers while it serves.
pub struct ModelVersion {
    pub id: String,
    pub path: PathBuf,
    file: RwLock<FileStamp>,
    loaded_at: RwLock<Option<SystemTime>>,
    state: RwLock<ModelState>,
    spec: RwLock<Option<ModelSpec>>,
    /// The execution providers its sessions registered, once loaded.
    providers: RwLock<Option<Providers>>,
    /// The batcher's input while serving.
    batches: RwLock<Option<mpsc::Sender<Vec<Job>>>>,
    /// The workers' heartbeats and panics, while serving.
    health: RwLock<Option<Arc<WorkerHealth>>>,
}

/// What admission needs of a serving version.
pub struct Serving {
    pub spec: ModelSpec,
    pub batches: mpsc::Sender<Vec<Job>>,
    pub version: String,
}

impl ModelVersion {
    /// A version of `file`, loading.
    pub fn new(file: &GraphFile) -> Self {
        Self::with(
            file.version.clone(),
            &file.path,
            file.stamp,
            ModelState::Loading,
        )
    }

    /// A version that could not even be read.
    pub fn unreadable(path: &Path, why: String) -> Self {
        let stamp = FileStamp {
            len: 0,
            modified: None,
        };
        Self::with(String::new(), path, stamp, ModelState::Failed(why))
    }

    fn with(id: String, path: &Path, stamp: FileStamp, state: ModelState) -> Self {
        ModelVersion {
            id,
            path: path.to_path_buf(),
            file: RwLock::new(stamp),
            loaded_at: RwLock::new(None),
            state: RwLock::new(state),
            spec: RwLock::new(None),
            providers: RwLock::new(None),
            batches: RwLock::new(None),
            health: RwLock::new(None),
        }
    }

    /// The state; a version whose workers kept panicking is failed.
    pub fn state(&self) -> ModelState {
        let state = read(&self.state).clone();
        match (&state, read(&self.health).as_ref().and_then(|h| h.failed())) {
            (ModelState::Ready, Some(why)) => ModelState::Failed(why),
            _ => state,
        }
    }

    pub fn is_ready(&self) -> bool {
        self.state() == ModelState::Ready && read(&self.batches).is_some()
    }

    pub fn stamp(&self) -> FileStamp {
        *read(&self.file)
    }

    /// The file changed on disk without changing its bytes (touched, copied over itself).
    pub fn restamp(&self, stamp: FileStamp) {
        *write(&self.file) = stamp;
    }

    pub fn loaded_at(&self) -> Option<SystemTime> {
        *read(&self.loaded_at)
    }

    /// Closes the batcher's input: work already admitted drains, then the workers exit and
    /// the sessions are dropped.
    pub fn close(&self) {
        write(&self.batches).take();
    }

    /// Marks the version failed: `public` is what clients see (no paths, no ONNX Runtime
    /// text), `full` goes to the log.
    fn fail(&self, name: &str, public: String, full: &dyn std::fmt::Display) {
        tracing::error!(model = %name, version = %self.id, error = %full, "model failed to load");
        *write(&self.state) = ModelState::Failed(public_reason(public, full));
    }

    fn fail_with(&self, name: &str, e: &crate::Error) {
        self.fail(name, e.public_reason(), e);
    }

    /// Loads `bytes` (this version's graph) into `--sessions-per-model` warmed pipelines,
    /// starts their workers and the batcher, and marks the version ready (or failed, with the
    /// reason). Blocking: runs on its own thread.
    pub fn load(
        &self,
        name: &str,
        bytes: &[u8],
        cfg: &ServeConfig,
        metrics: &Arc<Metrics>,
        rt: &tokio::runtime::Handle,
    ) {
        let t0 = Instant::now();
        let opts = SessionOptions {
            intra_threads: cfg.intra_threads,
            intra_op_spinning: false,
            providers: cfg.providers.clone(),
            max_batch: cfg.max_batch,
        };
        let open = || Model::from_bytes(&self.path, bytes, &opts);
        // The first session tells the contract; its tensors must fit before anything warms.
        let first = match open() {
            Ok(m) => m,
            Err(e) => return self.fail_with(name, &e),
        };
        if let Err(why) = fits_in_memory(&first.spec, cfg) {
            return self.fail(name, why.clone(), &why);
        }
        let rest = (1..cfg.sessions_per_model).map(|_| open());
        let pipelines = match std::iter::once(Ok(first))
            .chain(rest)
            .map(|m| m.and_then(|m| warm_up(m, cfg.max_batch)))
            .collect::<crate::Result<Vec<_>>>()
        {
            Ok(p) => p,
            Err(e) => return self.fail_with(name, &e),
        };
        let spec = pipelines[0].spec().clone();
        let idle = Arc::new(Semaphore::new(pipelines.len()));
        let health = Arc::new(WorkerHealth::new(pipelines.len()));
        let started = Workers::start(
            pipelines,
            name,
            &self.id,
            idle.clone(),
            metrics.clone(),
            health.clone(),
        );
        let workers = match started {
            Ok(w) => w,
            Err(e) => {
                return self.fail(
                    name,
                    "could not start its inference workers".into(),
                    &format!("cannot start a worker: {e}"),
                );
            }
        };
        // The queue is bounded by admission; the channel only needs room for what is admitted.
        let (batches, rx) = mpsc::channel::<Vec<Job>>(cfg.max_queue.max(1));
        rt.spawn(batcher::run(
            rx,
            idle,
            cfg.max_batch,
            cfg.max_queue_delay,
            workers,
        ));
        *write(&self.spec) = Some(spec);
        *write(&self.providers) = Some(opts.providers);
        *write(&self.batches) = Some(batches);
        *write(&self.health) = Some(health);
        *write(&self.loaded_at) = Some(SystemTime::now());
        *write(&self.state) = ModelState::Ready;
        tracing::info!(model = %name, version = %self.id, seconds = t0.elapsed().as_secs_f64(), "model version ready");
    }
}

/// What clients see of a failure: its start, with no paths.
fn public_reason(public: String, full: &dyn std::fmt::Display) -> String {
    // Graph-supplied names can be long: clients get the start.
    let mut public: String = public.chars().take(MAX_PUBLIC_REASON).collect();
    if public.len() < full.to_string().len() && public.chars().count() == MAX_PUBLIC_REASON {
        public.push('…');
    }
    public
}

/// One served name: the version serving it now, the last replacement refused, and the frames
/// admitted (shared by its versions: `--max-queue` is per model, not per version).
pub struct ModelEntry {
    pub name: String,
    /// Frames admitted and not yet answered (queued, preprocessing or running).
    pub(crate) admitted: Arc<Semaphore>,
    /// Registered at start: readiness waits for its first load, not for models added later.
    pub(crate) initial: bool,
    current: RwLock<Arc<ModelVersion>>,
    rejected: RwLock<Option<Rejected>>,
}

impl ModelEntry {
    pub fn new(name: String, version: Arc<ModelVersion>, max_queue: usize, initial: bool) -> Self {
        ModelEntry {
            name,
            admitted: Arc::new(Semaphore::new(max_queue)),
            initial,
            current: RwLock::new(version),
            rejected: RwLock::new(None),
        }
    }

    /// The version serving now (or loading, or failed).
    pub fn current(&self) -> Arc<ModelVersion> {
        read(&self.current).clone()
    }

    /// Puts `version` in place of the current one (atomically: admission reads one or the
    /// other) and returns the one it replaced.
    pub fn swap(&self, version: Arc<ModelVersion>) -> Arc<ModelVersion> {
        write(&self.rejected).take();
        std::mem::replace(&mut *write(&self.current), version)
    }

    /// Records a replacement that failed while the current version serves on.
    pub fn reject(&self, refused: &ModelVersion) {
        let reason = match refused.state() {
            ModelState::Failed(why) => why,
            other => format!("{other:?}"),
        };
        *write(&self.rejected) = Some(Rejected {
            version: refused.id.clone(),
            reason,
            at: rfc3339(SystemTime::now()),
            file: refused.stamp(),
        });
    }

    pub fn rejected(&self) -> Option<Rejected> {
        read(&self.rejected).clone()
    }

    pub fn info(&self, tiles: &TileDefaults) -> ModelInfo {
        let v = self.current();
        let spec = read(&v.spec).clone();
        let providers = read(&v.providers).clone();
        let (state, reason) = match v.state() {
            ModelState::Loading => (ModelStatus::Loading, None),
            ModelState::Ready => (ModelStatus::Ready, None),
            ModelState::Failed(r) => (ModelStatus::Failed, Some(r)),
        };
        ModelInfo {
            name: self.name.clone(),
            state,
            reason,
            ready: state == ModelStatus::Ready,
            version: v.id.clone(),
            loaded_at: v.loaded_at().map(rfc3339),
            rejected: self.rejected(),
            representation: spec.as_ref().map(|s| s.representation),
            classes: spec.as_ref().map(|s| s.classes.clone()),
            input_size: spec.as_ref().map(|s| [s.input.width, s.input.height]),
            rays: spec.as_ref().filter(|s| s.rays > 0).map(|s| s.rays),
            graph_name: spec.as_ref().map(|s| s.name.clone()),
            execution_providers: providers
                .as_ref()
                .map(Providers::effective)
                .unwrap_or_default(),
            gpu_device: providers.filter(Providers::uses_gpu).map(|p| p.device_id),
            tiles: tiles.shown_for(&self.name),
        }
    }

    /// The current version's state.
    pub fn state(&self) -> ModelState {
        self.current().state()
    }

    /// Ready to take work: loaded, warm, not failed, not closed.
    pub fn is_ready(&self) -> bool {
        self.current().is_ready()
    }

    /// The contract, once the graph is loaded.
    pub fn spec(&self) -> Option<ModelSpec> {
        read(&self.current().spec).clone()
    }

    /// How long the model's slowest worker has been on its current batch (zero when idle).
    pub fn longest_busy(&self) -> std::time::Duration {
        read(&self.current().health)
            .as_ref()
            .map_or(std::time::Duration::ZERO, |h| h.longest_busy())
    }

    /// The current version's contract, batcher input and id, while it serves.
    pub fn serving(&self) -> Option<Serving> {
        let v = self.current();
        Some(Serving {
            spec: read(&v.spec).clone()?,
            batches: read(&v.batches).clone()?,
            version: v.id.clone(),
        })
    }

    /// Closes the current version's batcher input so queued work drains and the workers exit.
    pub fn close(&self) {
        self.current().close();
    }
}

/// Refuses a graph whose tensors at `--max-batch`, in every session, would not fit in the
/// model memory budget (`--model-memory-mb`, or half the memory free at load time), so that a
/// graph too large fails alone instead of the process being killed while it warms up. The
/// estimate is a lower bound: each session's input and output tensors at the largest batch,
/// twice (the warm-up input and ONNX Runtime's buffers); intermediate activations come on top.
fn fits_in_memory(spec: &ModelSpec, cfg: &ServeConfig) -> Result<(), String> {
    let need = 2 * cfg.sessions_per_model as u64 * spec.io_bytes(cfg.max_batch);
    let budget = match cfg.model_memory_mb {
        0 => free_memory().map(|b| b / 2),
        mb => Some(mb << 20),
    };
    match budget {
        Some(budget) if need > budget => Err(format!(
            "its {}x{} input at --max-batch {} in {} sessions needs at least {} MiB, over the model memory budget of {} MiB (--model-memory-mb)",
            spec.input.width,
            spec.input.height,
            cfg.max_batch,
            cfg.sessions_per_model,
            need >> 20,
            budget >> 20
        )),
        _ => Ok(()),
    }
}

/// Memory this process may still use: the smaller of the system's available memory and the
/// room left under its cgroup (v2) limit. `None` where neither can be read.
fn free_memory() -> Option<u64> {
    let meminfo = std::fs::read_to_string("/proc/meminfo").ok().and_then(|s| {
        let line = s.lines().find(|l| l.starts_with("MemAvailable:"))?;
        line.split_whitespace()
            .nth(1)?
            .parse::<u64>()
            .ok()
            .map(|kb| kb << 10)
    });
    let read = |f: &str| -> Option<u64> {
        std::fs::read_to_string(format!("/sys/fs/cgroup/{f}"))
            .ok()?
            .trim()
            .parse()
            .ok()
    };
    let cgroup =
        read("memory.max").map(|max| max.saturating_sub(read("memory.current").unwrap_or(0)));
    match (meminfo, cgroup) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

/// Runs every batch size the model will see once, so the first requests do not pay for
/// ONNX Runtime's lazy allocations.
fn warm_up(mut model: Model, max_batch: usize) -> crate::Result<Pipeline> {
    let slot = 3 * model.spec.input.width as usize * model.spec.input.height as usize;
    for n in 1..=max_batch {
        model.run(vec![0.0; n * slot], n)?;
    }
    Ok(Pipeline::new(model))
}

/// Graphs in a folder, by file stem, sorted.
pub fn discover(dir: &Path) -> Result<Vec<(String, PathBuf)>, StartError> {
    let rd = std::fs::read_dir(dir).map_err(|source| StartError::ModelsFolder {
        path: dir.to_path_buf(),
        source,
    })?;
    let mut out: Vec<(String, PathBuf)> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "onnx") && p.is_file())
        .filter_map(|p| Some((p.file_stem()?.to_str()?.to_string(), p)))
        .collect();
    out.sort();
    if out.is_empty() {
        return Err(StartError::NoModels(dir.to_path_buf()));
    }
    Ok(out)
}

pub(crate) fn read<T>(l: &RwLock<T>) -> std::sync::RwLockReadGuard<'_, T> {
    l.read().unwrap_or_else(|p| p.into_inner())
}

pub(crate) fn write<T>(l: &RwLock<T>) -> std::sync::RwLockWriteGuard<'_, T> {
    l.write().unwrap_or_else(|p| p.into_inner())
}

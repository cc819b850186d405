//! The models being served and their lifecycle: found in the models folder, loaded and warmed
//! in the background (each of `--sessions-per-model` pipelines at every batch size), then
//! served by a batcher and its workers. A graph that fails is reported; the others serve.

use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};
use std::time::Instant;

use serde::Serialize;
use tokio::sync::{Semaphore, mpsc};

use crate::engine::contract::{ModelSpec, Representation};
use crate::engine::model::{Model, SessionOptions};
use crate::engine::pipeline::Pipeline;
use crate::server::batcher;
use crate::server::config::ServeConfig;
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
}

/// One served graph.
pub struct ModelEntry {
    pub name: String,
    pub path: PathBuf,
    state: RwLock<ModelState>,
    spec: RwLock<Option<ModelSpec>>,
    /// The batcher's input while serving.
    batches: RwLock<Option<mpsc::Sender<Vec<Job>>>>,
    /// Frames admitted and not yet answered (queued, preprocessing or running).
    pub(crate) admitted: Arc<Semaphore>,
    /// The workers' heartbeats and panics, while serving.
    health: RwLock<Option<Arc<WorkerHealth>>>,
}

impl ModelEntry {
    pub fn new(name: String, path: PathBuf, max_queue: usize) -> Self {
        ModelEntry {
            name,
            path,
            state: RwLock::new(ModelState::Loading),
            spec: RwLock::new(None),
            batches: RwLock::new(None),
            admitted: Arc::new(Semaphore::new(max_queue)),
            health: RwLock::new(None),
        }
    }

    pub fn info(&self) -> ModelInfo {
        let spec = read(&self.spec).clone();
        let (state, reason) = match self.state() {
            ModelState::Loading => (ModelStatus::Loading, None),
            ModelState::Ready => (ModelStatus::Ready, None),
            ModelState::Failed(r) => (ModelStatus::Failed, Some(r)),
        };
        ModelInfo {
            name: self.name.clone(),
            state,
            reason,
            ready: state == ModelStatus::Ready,
            representation: spec.as_ref().map(|s| s.representation),
            classes: spec.as_ref().map(|s| s.classes.clone()),
            input_size: spec.as_ref().map(|s| [s.input.width, s.input.height]),
            rays: spec.as_ref().filter(|s| s.rays > 0).map(|s| s.rays),
            graph_name: spec.as_ref().map(|s| s.name.clone()),
        }
    }

    /// The state; a model whose workers kept panicking is failed.
    pub fn state(&self) -> ModelState {
        let state = read(&self.state).clone();
        match (&state, read(&self.health).as_ref().and_then(|h| h.failed())) {
            (ModelState::Ready, Some(why)) => ModelState::Failed(why),
            _ => state,
        }
    }

    /// Ready to take work: loaded, warm, not failed, not closed.
    pub fn is_ready(&self) -> bool {
        self.state() == ModelState::Ready && read(&self.batches).is_some()
    }

    /// The contract, once the graph is loaded.
    pub fn spec(&self) -> Option<ModelSpec> {
        read(&self.spec).clone()
    }

    /// How long the model's slowest worker has been on its current batch (zero when idle).
    pub fn longest_busy(&self) -> std::time::Duration {
        read(&self.health)
            .as_ref()
            .map_or(std::time::Duration::ZERO, |h| h.longest_busy())
    }

    /// The contract and the batcher's input, while serving.
    pub fn serving(&self) -> Option<(ModelSpec, mpsc::Sender<Vec<Job>>)> {
        Some((read(&self.spec).clone()?, read(&self.batches).clone()?))
    }

    /// Closes the batcher's input so queued work drains and the workers exit.
    pub fn close(&self) {
        write(&self.batches).take();
    }

    /// Marks the model failed: `public` is what clients see (no paths, no ONNX Runtime text),
    /// `full` goes to the log.
    fn fail(&self, public: String, full: &dyn std::fmt::Display) {
        tracing::error!(model = %self.name, error = %full, "model failed to load");
        // Graph-supplied names can be long: clients get the start.
        let mut public: String = public.chars().take(MAX_PUBLIC_REASON).collect();
        if public.len() < full.to_string().len() && public.chars().count() == MAX_PUBLIC_REASON {
            public.push('…');
        }
        *write(&self.state) = ModelState::Failed(public);
    }

    fn fail_with(&self, e: &crate::Error) {
        self.fail(e.public_reason(), e);
    }

    /// Loads and warms `--sessions-per-model` pipelines, starts their workers and the batcher,
    /// and marks the model ready (or failed, with the reason). Runs on its own thread.
    pub fn load(&self, cfg: &ServeConfig, metrics: &Arc<Metrics>, rt: &tokio::runtime::Handle) {
        let t0 = Instant::now();
        let opts = SessionOptions {
            intra_threads: cfg.intra_threads,
            intra_op_spinning: false,
        };
        // The first session tells the contract; its tensors must fit before anything warms.
        let first = match Model::load(&self.path, &opts) {
            Ok(m) => m,
            Err(e) => return self.fail_with(&e),
        };
        if let Err(why) = fits_in_memory(&first.spec, cfg) {
            return self.fail(why.clone(), &why);
        }
        let rest = (1..cfg.sessions_per_model).map(|_| Model::load(&self.path, &opts));
        let pipelines = match std::iter::once(Ok(first))
            .chain(rest)
            .map(|m| m.and_then(|m| warm_up(m, cfg.max_batch)))
            .collect::<crate::Result<Vec<_>>>()
        {
            Ok(p) => p,
            Err(e) => return self.fail_with(&e),
        };
        let spec = pipelines[0].spec().clone();
        let idle = Arc::new(Semaphore::new(pipelines.len()));
        let health = Arc::new(WorkerHealth::new(pipelines.len()));
        let started = Workers::start(
            pipelines,
            &self.name,
            idle.clone(),
            metrics.clone(),
            health.clone(),
        );
        let workers = match started {
            Ok(w) => w,
            Err(e) => {
                return self.fail(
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
        *write(&self.batches) = Some(batches);
        *write(&self.health) = Some(health);
        *write(&self.state) = ModelState::Ready;
        metrics.model_ready.with_label_values(&[&self.name]).set(1);
        tracing::info!(model = %self.name, seconds = t0.elapsed().as_secs_f64(), "model ready");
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

fn read<T>(l: &RwLock<T>) -> std::sync::RwLockReadGuard<'_, T> {
    l.read().unwrap_or_else(|p| p.into_inner())
}

fn write<T>(l: &RwLock<T>) -> std::sync::RwLockWriteGuard<'_, T> {
    l.write().unwrap_or_else(|p| p.into_inner())
}

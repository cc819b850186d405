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

    fn fail(&self, why: String) {
        tracing::error!(model = %self.name, error = %why, "model failed to load");
        *write(&self.state) = ModelState::Failed(why);
    }

    /// Loads and warms `--sessions-per-model` pipelines, starts their workers and the batcher,
    /// and marks the model ready (or failed, with the reason). Runs on its own thread.
    pub fn load(&self, cfg: &ServeConfig, metrics: &Arc<Metrics>, rt: &tokio::runtime::Handle) {
        let t0 = Instant::now();
        let opts = SessionOptions {
            intra_threads: cfg.intra_threads,
            intra_op_spinning: false,
        };
        let pipelines = match (0..cfg.sessions_per_model)
            .map(|_| Model::load(&self.path, &opts).and_then(|m| warm_up(m, cfg.max_batch)))
            .collect::<crate::Result<Vec<_>>>()
        {
            Ok(p) => p,
            Err(e) => return self.fail(e.to_string()),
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
            Err(e) => return self.fail(format!("cannot start a worker: {e}")),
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

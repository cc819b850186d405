//! The serving core shared by HTTP and gRPC: the models being served, admission, the
//! preprocessing pool, and the path of a frame set through its model's batcher and workers.
//!
//! request → admission (bounded, fails fast with queue_full) → preprocess (bounded CPU pool,
//! off the async runtime) → batcher (one per model) → worker thread (owns a session) →
//! postprocess → one oneshot answer per frame → response.

pub mod error;
pub mod worker;

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc as std_mpsc;
use std::sync::{Arc, Mutex, RwLock};
use std::time::Instant;

use bytes::Bytes;
use serde::Serialize;
use tokio::sync::{OwnedSemaphorePermit, Semaphore, mpsc, oneshot};

use crate::batcher::{self, Hooks};
use crate::config::ServeConfig;
use crate::contract::ModelSpec;
use crate::detection::Detection;
use crate::detector::DetectOptions;
use crate::metrics::Metrics;
use crate::model::{Model, SessionOptions};
use crate::preprocess::{Preprocessor, decode_image};
use error::{ApiError, ErrorKind};
use worker::{FrameOutcome, Job};

/// Most cameras in one frame set.
pub const MAX_CAMERAS: usize = 8;

/// A model's lifecycle as clients see it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ModelState {
    Loading,
    Ready,
    Failed(String),
}

/// One served graph.
pub struct ModelEntry {
    pub name: String,
    pub path: PathBuf,
    state: RwLock<ModelState>,
    spec: RwLock<Option<ModelSpec>>,
    tx: RwLock<Option<mpsc::Sender<Vec<Job>>>>,
    /// Frames admitted and not yet answered (queued, preprocessing or running).
    admitted: Arc<Semaphore>,
}

impl ModelEntry {
    /// What clients see of this model (HTTP and gRPC).
    pub fn info(&self) -> ModelInfo {
        let spec = self.spec();
        let (state, reason) = match self.state() {
            ModelState::Loading => ("loading", None),
            ModelState::Ready => ("ready", None),
            ModelState::Failed(r) => ("failed", Some(r)),
        };
        ModelInfo {
            name: self.name.clone(),
            state: state.into(),
            reason,
            ready: state == "ready",
            representation: spec.as_ref().map(|s| s.representation.as_str().to_string()),
            classes: spec.as_ref().map(|s| s.classes.clone()),
            input_size: spec.as_ref().map(|s| [s.input.width, s.input.height]),
            rays: spec.as_ref().filter(|s| s.rays > 0).map(|s| s.rays),
            graph_name: spec.as_ref().map(|s| s.name.clone()),
        }
    }

    pub fn state(&self) -> ModelState {
        read(&self.state).clone()
    }
    pub fn spec(&self) -> Option<ModelSpec> {
        read(&self.spec).clone()
    }
}

fn read<T>(l: &RwLock<T>) -> std::sync::RwLockReadGuard<'_, T> {
    l.read().unwrap_or_else(|p| p.into_inner())
}

fn write<T>(l: &RwLock<T>) -> std::sync::RwLockWriteGuard<'_, T> {
    l.write().unwrap_or_else(|p| p.into_inner())
}

#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct ModelInfo {
    /// The name requests use (the graph's file stem).
    pub name: String,
    /// loading | ready | failed
    pub state: String,
    /// Why it failed, when it did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    pub ready: bool,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub representation: Option<String>,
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

/// One camera image of a frame set, still encoded.
pub struct FrameInput {
    pub camera: String,
    pub bytes: Bytes,
}

/// A camera's result.
#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct CameraResult {
    pub camera: String,
    pub width: u32,
    pub height: u32,
    pub detections: Vec<Detection>,
}

/// Where the time went, in milliseconds (the slowest frame's stage times for a set).
#[derive(Debug, Clone, Copy, Default, Serialize, utoipa::ToSchema)]
pub struct StageTimings {
    pub queue_ms: f64,
    pub preprocess_ms: f64,
    pub inference_ms: f64,
    pub postprocess_ms: f64,
    /// Frames in the (largest) batch this set ran in.
    pub batch_size: usize,
}

#[derive(Debug, Clone, Serialize, utoipa::ToSchema)]
pub struct FrameSetResult {
    pub model: String,
    pub representation: String,
    pub cameras: Vec<CameraResult>,
    pub timings: StageTimings,
}

pub struct Service {
    pub config: ServeConfig,
    pub metrics: Arc<Metrics>,
    models: BTreeMap<String, Arc<ModelEntry>>,
    preprocess: Arc<Semaphore>,
    shutting_down: AtomicBool,
}

/// Graphs in a folder, by file stem, sorted.
pub fn discover(dir: &Path) -> Result<Vec<(String, PathBuf)>, String> {
    let rd = std::fs::read_dir(dir).map_err(|e| format!("models folder {}: {e}", dir.display()))?;
    let mut out: Vec<(String, PathBuf)> = rd
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "onnx") && p.is_file())
        .filter_map(|p| Some((p.file_stem()?.to_str()?.to_string(), p)))
        .collect();
    out.sort();
    if out.is_empty() {
        return Err(format!("no .onnx graphs in {}", dir.display()));
    }
    Ok(out)
}

impl Service {
    /// Registers every graph of the models folder and starts loading them in the background
    /// (load, contract checks, warm-up at each batch size 1..=max_batch). Must be called
    /// inside a Tokio runtime. A graph that fails is reported as failed; the others serve.
    pub fn start(config: ServeConfig) -> Result<Arc<Service>, String> {
        let graphs = discover(&config.models)?;
        let metrics = Arc::new(Metrics::new());
        let models = graphs
            .into_iter()
            .map(|(name, path)| {
                metrics.model_ready.with_label_values(&[&name]).set(0);
                metrics.queue_depth.with_label_values(&[&name]).set(0);
                // Series exist from the start (at 0), so rates and alerts see them.
                for reason in [
                    "queue_full",
                    "deadline_exceeded",
                    "client_gone",
                    "shutting_down",
                ] {
                    metrics
                        .rejected
                        .with_label_values(&[&name, reason])
                        .inc_by(0);
                }
                let entry = Arc::new(ModelEntry {
                    name: name.clone(),
                    path,
                    state: RwLock::new(ModelState::Loading),
                    spec: RwLock::new(None),
                    tx: RwLock::new(None),
                    admitted: Arc::new(Semaphore::new(config.max_queue)),
                });
                (name, entry)
            })
            .collect::<BTreeMap<_, _>>();
        let service = Arc::new(Service {
            preprocess: Arc::new(Semaphore::new(config.preprocess_threads)),
            config,
            metrics,
            models,
            shutting_down: AtomicBool::new(false),
        });
        for entry in service.models.values() {
            let (entry, svc) = (entry.clone(), service.clone());
            let handle = tokio::runtime::Handle::current();
            std::thread::Builder::new()
                .name(format!("load-{}", entry.name))
                .spawn(move || svc.load(&entry, &handle))
                .map_err(|e| format!("cannot start a loader thread: {e}"))?;
        }
        Ok(service)
    }

    fn load(&self, entry: &Arc<ModelEntry>, rt: &tokio::runtime::Handle) {
        let cfg = &self.config;
        let opts = SessionOptions {
            intra_threads: cfg.intra_threads,
            intra_op_spinning: false,
        };
        let t0 = Instant::now();
        let mut sessions = Vec::with_capacity(cfg.sessions_per_model);
        for _ in 0..cfg.sessions_per_model {
            match Model::load(&entry.path, &opts).and_then(|m| warm_up(m, cfg.max_batch)) {
                Ok(m) => sessions.push(m),
                Err(e) => {
                    tracing::error!(model = %entry.name, error = %e, "model failed to load");
                    *write(&entry.state) = ModelState::Failed(e.to_string());
                    return;
                }
            }
        }
        let spec = sessions[0].spec.clone();
        let (batch_tx, batch_rx) = std_mpsc::channel::<Vec<Job>>();
        let batch_rx = Arc::new(Mutex::new(batch_rx));
        let idle = Arc::new(Semaphore::new(sessions.len()));
        for (i, model) in sessions.into_iter().enumerate() {
            let (rx, idle, metrics, name) = (
                batch_rx.clone(),
                idle.clone(),
                self.metrics.clone(),
                entry.name.clone(),
            );
            let spawned = std::thread::Builder::new()
                .name(format!("infer-{}-{i}", entry.name))
                .spawn(move || worker::work(model, name, rx, idle, metrics));
            if let Err(e) = spawned {
                *write(&entry.state) = ModelState::Failed(format!("cannot start a worker: {e}"));
                return;
            }
        }
        // The queue is bounded by admission; the channel only needs room for what is admitted.
        let (tx, rx) = mpsc::channel::<Vec<Job>>(cfg.max_queue.max(1));
        let m = self.metrics.clone();
        let name = entry.name.clone();
        let (m1, m2, m3, n1, n2, n3) = (m.clone(), m.clone(), m, name.clone(), name.clone(), name);
        let hooks = Hooks {
            dispatch: Box::new(move |b| {
                // Workers end only when this sender is dropped, so this cannot fail while running.
                let _ = batch_tx.send(b);
            }),
            expire: Box::new(move |jobs: Vec<Job>| {
                m1.rejected
                    .with_label_values(&[&n1, "deadline_exceeded"])
                    .inc_by(jobs.len() as u64);
                for j in jobs {
                    let _ = j.reply.send(Err(ApiError::new(
                        ErrorKind::DeadlineExceeded,
                        "the request's deadline passed while it was queued",
                    )));
                }
            }),
            depth: Box::new(move |d| m2.queue_depth.with_label_values(&[&n2]).set(d as i64)),
            cancelled: Box::new(move |c| {
                m3.rejected
                    .with_label_values(&[&n3, "client_gone"])
                    .inc_by(c as u64)
            }),
        };
        rt.spawn(batcher::run(
            rx,
            idle,
            cfg.max_batch,
            cfg.max_queue_delay,
            hooks,
        ));
        *write(&entry.spec) = Some(spec);
        *write(&entry.tx) = Some(tx);
        *write(&entry.state) = ModelState::Ready;
        self.metrics
            .model_ready
            .with_label_values(&[&entry.name])
            .set(1);
        tracing::info!(model = %entry.name, seconds = t0.elapsed().as_secs_f64(), "model ready");
    }

    pub fn models(&self) -> impl Iterator<Item = &Arc<ModelEntry>> {
        self.models.values()
    }

    pub fn model(&self, name: &str) -> Result<&Arc<ModelEntry>, ApiError> {
        self.models.get(name).ok_or_else(|| {
            ApiError::new(
                ErrorKind::ModelNotFound,
                format!(
                    "no model named {name:?} (served: {})",
                    self.models.keys().cloned().collect::<Vec<_>>().join(", ")
                ),
            )
        })
    }

    /// Frames of `model` admitted and not yet answered.
    pub fn in_flight(&self, model: &str) -> usize {
        self.models.get(model).map_or(0, |m| {
            self.config.max_queue - m.admitted.available_permits()
        })
    }

    /// Ready when not shutting down, at least one model loaded, and none still loading.
    pub fn ready(&self) -> bool {
        !self.is_shutting_down()
            && self.models.values().any(|m| m.state() == ModelState::Ready)
            && self
                .models
                .values()
                .all(|m| m.state() != ModelState::Loading)
    }

    pub fn begin_shutdown(&self) {
        self.shutting_down.store(true, Ordering::SeqCst);
    }

    pub fn is_shutting_down(&self) -> bool {
        self.shutting_down.load(Ordering::SeqCst)
    }

    /// Closes every batcher's input so queued work drains and the workers exit.
    pub fn close(&self) {
        for m in self.models.values() {
            write(&m.tx).take();
        }
    }

    /// Runs one frame set through `model` as one batch (or as few as its size allows).
    pub async fn detect_frames(
        &self,
        model: &str,
        frames: Vec<FrameInput>,
        opts: DetectOptions,
        deadline: Option<tokio::time::Instant>,
    ) -> Result<FrameSetResult, ApiError> {
        let entry = self.model(model)?;
        let reject = |reason: &str| {
            self.metrics
                .rejected
                .with_label_values(&[&entry.name, reason])
                .inc();
        };
        if self.is_shutting_down() {
            reject("shutting_down");
            return Err(ApiError::new(
                ErrorKind::ShuttingDown,
                "the server is shutting down",
            ));
        }
        opts.validate()?;
        check_cameras(&frames)?;
        let (spec, tx) = match (entry.state(), entry.spec(), read(&entry.tx).clone()) {
            (ModelState::Ready, Some(spec), Some(tx)) => (spec, tx),
            (ModelState::Failed(why), ..) => {
                return Err(ApiError::new(
                    ErrorKind::ModelNotReady,
                    format!("model {model:?} failed to load: {why}"),
                ));
            }
            _ => {
                return Err(ApiError::new(
                    ErrorKind::ModelNotReady,
                    format!("model {model:?} is still loading"),
                ));
            }
        };
        let n = frames.len();
        let _admitted: OwnedSemaphorePermit = entry
            .admitted
            .clone()
            .try_acquire_many_owned(n as u32)
            .map_err(|_| {
                reject("queue_full");
                ApiError::new(
                    ErrorKind::QueueFull,
                    format!(
                        "model {model:?} has {} frames in flight (limit {}); retry later",
                        self.config.max_queue - entry.admitted.available_permits(),
                        self.config.max_queue
                    ),
                )
            })?;
        // Decode and resize every camera in the CPU pool, in parallel.
        let t0 = Instant::now();
        let pre = futures::future::join_all(frames.into_iter().map(|f| {
            let (input, pool, max_pixels) = (
                spec.input.clone(),
                self.preprocess.clone(),
                self.config.max_pixels,
            );
            async move {
                let _slot = pool.acquire_owned().await.map_err(ApiError::internal)?;
                let camera = f.camera.clone();
                tokio::task::spawn_blocking(move || {
                    let img = decode_image(&f.bytes, max_pixels)?;
                    let mut pre = Preprocessor::new(&input);
                    let mut tensor = vec![0.0f32; pre.slot_len()];
                    let placement = pre.run(&img, &mut tensor)?;
                    Ok::<_, crate::Error>((f.camera, img.width(), img.height(), tensor, placement))
                })
                .await
                .map_err(ApiError::internal)?
                .map_err(|e| {
                    let e = ApiError::from(e);
                    ApiError::new(e.kind, format!("camera {camera:?}: {}", e.message))
                })
            }
        }))
        .await;
        let preprocess_ms = t0.elapsed().as_secs_f64() * 1000.0;
        let mut ready = Vec::with_capacity(n);
        for r in pre {
            ready.push(r?);
        }
        self.metrics
            .preprocess_duration
            .with_label_values(&[&entry.name])
            .observe(t0.elapsed().as_secs_f64() / n as f64);
        if deadline.is_some_and(|d| tokio::time::Instant::now() >= d) {
            reject("deadline_exceeded");
            return Err(ApiError::new(
                ErrorKind::DeadlineExceeded,
                "the request's deadline passed during preprocessing",
            ));
        }
        let now = tokio::time::Instant::now();
        let mut answers = Vec::with_capacity(n);
        let mut jobs = Vec::with_capacity(n);
        let mut cameras = Vec::with_capacity(n);
        for (camera, width, height, tensor, placement) in ready {
            let (reply, answer) = oneshot::channel();
            answers.push(answer);
            cameras.push((camera, width, height));
            jobs.push(Job {
                tensor,
                placement,
                width,
                height,
                opts,
                enqueued: now,
                deadline,
                reply,
                span: tracing::Span::current(),
            });
        }
        tx.send(jobs)
            .await
            .map_err(|_| ApiError::new(ErrorKind::ShuttingDown, "the server is shutting down"))?;
        let wait = futures::future::join_all(answers);
        let outcomes = match deadline {
            Some(d) => tokio::time::timeout_at(d, wait).await.map_err(|_| {
                reject("deadline_exceeded");
                ApiError::new(ErrorKind::DeadlineExceeded, "the request's deadline passed")
            })?,
            None => wait.await,
        };
        let mut timings = StageTimings {
            preprocess_ms,
            ..StageTimings::default()
        };
        let mut results = Vec::with_capacity(n);
        for ((camera, width, height), outcome) in cameras.into_iter().zip(outcomes) {
            let o: FrameOutcome = outcome
                .map_err(|_| ApiError::internal("a worker dropped a frame unanswered"))??;
            timings.queue_ms = timings.queue_ms.max(o.queue_ms);
            timings.inference_ms = timings.inference_ms.max(o.inference_ms);
            timings.postprocess_ms = timings.postprocess_ms.max(o.postprocess_ms);
            timings.batch_size = timings.batch_size.max(o.batch_size);
            results.push(CameraResult {
                camera,
                width,
                height,
                detections: o.detections,
            });
        }
        Ok(FrameSetResult {
            model: entry.name.clone(),
            representation: spec.representation.as_str().to_string(),
            cameras: results,
            timings,
        })
    }
}

fn check_cameras(frames: &[FrameInput]) -> Result<(), ApiError> {
    if frames.is_empty() || frames.len() > MAX_CAMERAS {
        return Err(ApiError::new(
            ErrorKind::InvalidRequest,
            format!(
                "a frame set has 1 to {MAX_CAMERAS} cameras, this one has {}",
                frames.len()
            ),
        ));
    }
    for (i, f) in frames.iter().enumerate() {
        let ok = !f.camera.is_empty()
            && f.camera.len() <= 64
            && f.camera
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-');
        if !ok {
            return Err(ApiError::new(
                ErrorKind::InvalidRequest,
                format!(
                    "camera name {:?} must be 1–64 characters of A–Z, a–z, 0–9, _ or -",
                    f.camera
                ),
            ));
        }
        if frames[..i].iter().any(|g| g.camera == f.camera) {
            return Err(ApiError::new(
                ErrorKind::InvalidRequest,
                format!("camera {:?} appears twice in the frame set", f.camera),
            ));
        }
    }
    Ok(())
}

/// Runs every batch size the model will see once, so the first requests do not pay for
/// ONNX Runtime's lazy allocations.
fn warm_up(mut model: Model, max_batch: usize) -> crate::Result<Model> {
    let slot = 3 * model.spec.input.width as usize * model.spec.input.height as usize;
    for n in 1..=max_batch {
        model.run(vec![0.0; n * slot], n)?;
    }
    Ok(model)
}

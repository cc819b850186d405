//! Inference workers: each is an OS thread that owns one engine [`Pipeline`] (ONNX Runtime's
//! `Session::run` takes `&mut self`), takes whole batches from the batcher, runs them and
//! answers each frame on its own oneshot channel.
//!
//! A panic while running a batch is contained here: the batch's frames are answered
//! `internal` (their reply channels drop), the worker's idle permit comes back and the worker
//! goes on; after [`MAX_PANICS`] the model is marked failed. Each worker keeps a heartbeat (the
//! time its current batch started), so liveness can see a worker that is stuck.

use std::panic::AssertUnwindSafe;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::mpsc as std_mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tokio::sync::{OwnedSemaphorePermit, Semaphore, oneshot};

use crate::engine::detection::Detection;
use crate::engine::options::DetectOptions;
use crate::engine::pipeline::{Pipeline, PreparedFrame, Timings, first_slots, ms};
use crate::server::batcher::{Downstream, Pending};
use crate::server::error::{ApiError, ErrorKind};
use crate::server::metrics::{Metrics, RejectReason};

/// One preprocessed frame waiting for inference.
pub struct Job {
    pub frame: PreparedFrame,
    pub opts: DetectOptions,
    pub enqueued: tokio::time::Instant,
    pub deadline: Option<tokio::time::Instant>,
    pub reply: oneshot::Sender<Result<FrameOutcome, ApiError>>,
    pub span: tracing::Span,
    /// Answer the raw head tensors of this frame instead of detections (the Open Inference
    /// Protocol's plain-tensor path).
    pub raw: bool,
    /// The frame set's admission permit: it comes back when the last of its jobs is done.
    pub _admitted: Arc<OwnedSemaphorePermit>,
}

impl Pending for Job {
    fn is_cancelled(&self) -> bool {
        self.reply.is_closed()
    }
    fn deadline(&self) -> Option<tokio::time::Instant> {
        self.deadline
    }
    fn slots(&self) -> usize {
        self.frame.slots()
    }
}

/// A frame's result and where its time went (`preprocess_ms` is the service's to fill).
#[derive(Debug, Clone)]
pub struct FrameOutcome {
    pub detections: Vec<Detection>,
    /// For raw jobs: each head's slab of this frame, [channels, h, w] row-major.
    pub heads: Vec<Vec<f32>>,
    pub timings: Timings,
}

type BatchReceiver = Arc<Mutex<std_mpsc::Receiver<Vec<Job>>>>;

/// Panics of one model's workers after which the model is marked failed.
pub const MAX_PANICS: u32 = 3;

/// What the rest of the server can see of a model's workers: their heartbeats and panics.
pub struct WorkerHealth {
    epoch: Instant,
    /// Per worker: milliseconds since `epoch` (+1) when its current batch started; 0 = idle.
    busy_since: Vec<AtomicU64>,
    panics: AtomicU32,
    failed: Mutex<Option<String>>,
}

impl WorkerHealth {
    pub fn new(workers: usize) -> Self {
        WorkerHealth {
            epoch: Instant::now(),
            busy_since: (0..workers).map(|_| AtomicU64::new(0)).collect(),
            panics: AtomicU32::new(0),
            failed: Mutex::new(None),
        }
    }

    fn begin(&self, worker: usize) {
        let now = self.epoch.elapsed().as_millis() as u64 + 1;
        self.busy_since[worker].store(now, Ordering::Relaxed);
    }

    fn end(&self, worker: usize) {
        self.busy_since[worker].store(0, Ordering::Relaxed);
    }

    /// The longest any worker has been on its current batch.
    pub fn longest_busy(&self) -> Duration {
        let now = self.epoch.elapsed().as_millis() as u64 + 1;
        let oldest = self
            .busy_since
            .iter()
            .map(|b| b.load(Ordering::Relaxed))
            .filter(|&b| b > 0)
            .min();
        oldest.map_or(Duration::ZERO, |b| {
            Duration::from_millis(now.saturating_sub(b))
        })
    }

    pub fn panics(&self) -> u32 {
        self.panics.load(Ordering::Relaxed)
    }

    /// Why the workers gave up on the model, once they did.
    pub fn failed(&self) -> Option<String> {
        self.failed
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .clone()
    }

    /// Counts a panic; returns true when it is the one that fails the model.
    fn panicked(&self) -> bool {
        let n = self.panics.fetch_add(1, Ordering::Relaxed) + 1;
        if n == MAX_PANICS {
            *self.failed.lock().unwrap_or_else(|p| p.into_inner()) = Some(format!(
                "its inference workers panicked {n} times (see the server log)"
            ));
            return true;
        }
        false
    }
}

/// The inference workers of one model, as the batcher sees them: batches go to whichever
/// worker is free; expired and abandoned frames are answered and counted here.
pub struct Workers {
    tx: std_mpsc::Sender<Vec<Job>>,
    model: String,
    metrics: Arc<Metrics>,
}

impl Workers {
    /// Starts one thread per pipeline. `idle` gets a permit back after each batch a worker ran
    /// (also when it panicked); `health` has one heartbeat per pipeline.
    pub fn start(
        pipelines: Vec<Pipeline>,
        model: &str,
        version: &str,
        idle: Arc<Semaphore>,
        metrics: Arc<Metrics>,
        health: Arc<WorkerHealth>,
    ) -> std::io::Result<Workers> {
        let (tx, rx) = std_mpsc::channel::<Vec<Job>>();
        let rx = Arc::new(Mutex::new(rx));
        for (i, pipeline) in pipelines.into_iter().enumerate() {
            let worker = Worker {
                index: i,
                pipeline,
                model: model.to_string(),
                version: version.to_string(),
                idle: idle.clone(),
                metrics: metrics.clone(),
                health: health.clone(),
            };
            let rx = rx.clone();
            std::thread::Builder::new()
                .name(format!("infer-{model}-{i}"))
                .spawn(move || worker.work(rx))?;
        }
        Ok(Workers {
            tx,
            model: model.to_string(),
            metrics,
        })
    }
}

impl Downstream<Job> for Workers {
    fn dispatch(&self, batch: Vec<Job>) {
        // Workers end only when this sender is dropped, so this cannot fail while running.
        let _ = self.tx.send(batch);
    }

    fn expired(&self, jobs: Vec<Job>) {
        let (metrics, model) = (&self.metrics, &self.model);
        metrics.reject(model, RejectReason::DeadlineExceeded, jobs.len());
        for j in jobs {
            let _ = j.reply.send(Err(ApiError::new(
                ErrorKind::DeadlineExceeded,
                "the request's deadline passed while it was queued",
            )));
        }
    }

    fn cancelled(&self, frames: usize) {
        self.metrics
            .reject(&self.model, RejectReason::ClientGone, frames);
    }

    fn depth(&self, frames: usize) {
        self.metrics
            .queue_depth
            .with_label_values(&[&self.model])
            .set(frames as i64);
    }
}

struct Worker {
    index: usize,
    pipeline: Pipeline,
    model: String,
    /// The model version whose session this worker owns (for its log lines).
    version: String,
    idle: Arc<Semaphore>,
    metrics: Arc<Metrics>,
    health: Arc<WorkerHealth>,
}

impl Worker {
    /// Runs batches until the batch channel closes.
    fn work(mut self, rx: BatchReceiver) {
        loop {
            // Hold the lock only to receive, so another worker can take the next batch.
            let batch = match rx.lock() {
                Ok(r) => r.recv(),
                Err(poisoned) => poisoned.into_inner().recv(),
            };
            let Ok(batch) = batch else { break };
            self.health.begin(self.index);
            // A panic drops the batch's jobs while unwinding: their reply channels close and
            // each waiting request is answered `internal` (see `Service::gather`).
            let outcome = std::panic::catch_unwind(AssertUnwindSafe(|| self.run(batch)));
            self.health.end(self.index);
            self.idle.add_permits(1);
            if let Err(payload) = outcome {
                self.contain(payload.as_ref());
            }
        }
        // The version was replaced or removed (or the server stops) and its queue drained:
        // the session is dropped with this worker.
        tracing::info!(model = %self.model, version = %self.version, worker = self.index, "inference worker stopped; session unloaded");
    }

    /// After a panic: log it, count it, and fail the model once it keeps happening.
    fn contain(&self, payload: &(dyn std::any::Any + Send)) {
        let what = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "(no message)".into());
        tracing::error!(model = %self.model, worker = self.index, panic = %what, "a batch panicked; its frames were answered internal");
        self.metrics
            .worker_panics
            .with_label_values(&[self.model.as_str()])
            .inc();
        if self.health.panicked() {
            tracing::error!(model = %self.model, panics = MAX_PANICS, "model marked failed after repeated panics");
            self.metrics
                .model_ready
                .with_label_values(&[self.model.as_str()])
                .set(0);
        }
    }

    /// One batch: inference, then each frame's postprocessing and answer.
    fn run(&mut self, batch: Vec<Job>) {
        let started = tokio::time::Instant::now();
        // A client may have gone while the batch waited for this worker.
        let (jobs, gone): (Vec<Job>, Vec<Job>) = batch.into_iter().partition(|j| !j.is_cancelled());
        if !gone.is_empty() {
            self.metrics
                .reject(&self.model, RejectReason::ClientGone, gone.len());
        }
        if jobs.is_empty() {
            return;
        }
        // Model inputs in the batch (a tiled frame has one per window).
        let n: usize = jobs.iter().map(|j| j.frame.slots()).sum();
        let label = [self.model.as_str()];
        #[cfg(feature = "fault-injection")]
        for j in &jobs {
            fault::hit(j.frame.width);
        }
        let t0 = Instant::now();
        let result = self.pipeline.infer(jobs.iter().map(|j| &j.frame));
        let inference = t0.elapsed();
        // Not busy once the graph has run, before any answer leaves: a client that got its
        // answer and then asks /health/live must not see this batch as still running.
        self.health.end(self.index);
        self.metrics
            .batch_size
            .with_label_values(&label)
            .observe(n as f64);
        self.metrics
            .inference_duration
            .with_label_values(&label)
            .observe(inference.as_secs_f64());
        let heads = match result {
            Ok(heads) => heads,
            Err(e) => {
                tracing::error!(model = %self.model, error = %e, "inference failed");
                let err = ApiError::new(
                    ErrorKind::Internal,
                    "inference failed (logged on the server)",
                );
                for j in jobs {
                    let _ = j.reply.send(Err(err.clone()));
                }
                return;
            }
        };
        let slots = first_slots(jobs.iter().map(|j| &j.frame));
        for (i, j) in slots.into_iter().zip(jobs) {
            let _enter = j.span.enter();
            let t1 = Instant::now();
            let (detections, raw) = if j.raw {
                (
                    Vec::new(),
                    heads.iter().map(|h| h.view(i).data.to_vec()).collect(),
                )
            } else {
                match self.pipeline.postprocess(&heads, i, &j.frame, &j.opts) {
                    Ok(out) => (out.detections, Vec::new()),
                    Err(e) => {
                        let _ = j.reply.send(Err(e.into()));
                        continue;
                    }
                }
            };
            let post = t1.elapsed();
            let queued = started.saturating_duration_since(j.enqueued);
            self.metrics
                .postprocess_duration
                .with_label_values(&label)
                .observe(post.as_secs_f64());
            self.metrics
                .queue_duration
                .with_label_values(&label)
                .observe(queued.as_secs_f64());
            tracing::debug!(batch = n, detections = detections.len(), "frame done");
            // The client may have gone meanwhile; nothing to do then.
            let _ = j.reply.send(Ok(FrameOutcome {
                detections,
                heads: raw,
                timings: Timings {
                    queue_ms: ms(queued),
                    preprocess_ms: 0.0,
                    inference_ms: ms(inference),
                    postprocess_ms: ms(post),
                    batch_size: n,
                },
            }));
        }
    }
}

/// Faults for tests (feature `fault-injection`, enabled only by the crate's own dev-dependency
/// on itself): a frame of a chosen width makes its batch panic or stall, so tests can check
/// that the server contains it. Nothing in a release build can reach this.
#[cfg(feature = "fault-injection")]
pub mod fault {
    use std::sync::Mutex;
    use std::time::Duration;

    #[derive(Debug, Clone, Copy)]
    pub enum Fault {
        Panic,
        Stall(Duration),
    }

    static FAULTS: Mutex<Vec<(u32, Fault)>> = Mutex::new(Vec::new());

    /// Frames `width` pixels wide hit `fault` from now on.
    pub fn inject(width: u32, fault: Fault) {
        FAULTS
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .push((width, fault));
    }

    pub(crate) fn hit(width: u32) {
        let found = FAULTS
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .iter()
            .find(|(w, _)| *w == width)
            .map(|(_, f)| *f);
        match found {
            Some(Fault::Panic) => panic!("injected fault: a frame {width} pixels wide"),
            Some(Fault::Stall(d)) => std::thread::sleep(d),
            None => {}
        }
    }
}

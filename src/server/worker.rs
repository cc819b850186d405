//! Inference workers: each is an OS thread that owns one engine [`Pipeline`] (ONNX Runtime's
//! `Session::run` takes `&mut self`), takes whole batches from the batcher, runs them and
//! answers each frame on its own oneshot channel.

use std::sync::mpsc as std_mpsc;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use tokio::sync::{Semaphore, oneshot};

use crate::engine::detection::Detection;
use crate::engine::options::DetectOptions;
use crate::engine::pipeline::{Pipeline, PreparedFrame, Timings, ms};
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
}

impl Pending for Job {
    fn is_cancelled(&self) -> bool {
        self.reply.is_closed()
    }
    fn deadline(&self) -> Option<tokio::time::Instant> {
        self.deadline
    }
}

/// A frame's result and where its time went (`preprocess_ms` is the service's to fill).
#[derive(Debug, Clone)]
pub struct FrameOutcome {
    pub detections: Vec<Detection>,
    pub timings: Timings,
}

type BatchReceiver = Arc<Mutex<std_mpsc::Receiver<Vec<Job>>>>;

/// The inference workers of one model, as the batcher sees them: batches go to whichever
/// worker is free; expired and abandoned frames are answered and counted here.
pub struct Workers {
    tx: std_mpsc::Sender<Vec<Job>>,
    model: String,
    metrics: Arc<Metrics>,
}

impl Workers {
    /// Starts one thread per pipeline. `idle` gets a permit back after each batch a worker ran.
    pub fn start(
        pipelines: Vec<Pipeline>,
        model: &str,
        idle: Arc<Semaphore>,
        metrics: Arc<Metrics>,
    ) -> std::io::Result<Workers> {
        let (tx, rx) = std_mpsc::channel::<Vec<Job>>();
        let rx = Arc::new(Mutex::new(rx));
        for (i, pipeline) in pipelines.into_iter().enumerate() {
            let worker = Worker {
                pipeline,
                model: model.to_string(),
                idle: idle.clone(),
                metrics: metrics.clone(),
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
    pipeline: Pipeline,
    model: String,
    idle: Arc<Semaphore>,
    metrics: Arc<Metrics>,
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
            self.run(batch);
            self.idle.add_permits(1);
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
        let (n, label) = (jobs.len(), [self.model.as_str()]);
        let t0 = Instant::now();
        let result = self.pipeline.infer(jobs.iter().map(|j| &j.frame));
        let inference = t0.elapsed();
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
        for (i, j) in jobs.into_iter().enumerate() {
            let _enter = j.span.enter();
            let t1 = Instant::now();
            let out = self.pipeline.postprocess(&heads, i, &j.frame, &j.opts);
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
            tracing::debug!(batch = n, detections = out.detections.len(), "frame done");
            // The client may have gone meanwhile; nothing to do then.
            let _ = j.reply.send(Ok(FrameOutcome {
                detections: out.detections,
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

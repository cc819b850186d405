//! Inference workers: each is an OS thread that owns one ONNX Runtime session (`Session::run`
//! takes `&mut self`), takes whole batches from the batcher, runs them, postprocesses each
//! frame and answers it on its own oneshot channel.

use std::sync::mpsc as std_mpsc;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use tokio::sync::{Semaphore, oneshot};

use crate::batcher::Pending;
use crate::contract::ModelSpec;
use crate::detection::Detection;
use crate::detector::{DetectOptions, postprocess};
use crate::metrics::Metrics;
use crate::model::Model;
use crate::preprocess::Placement;
use crate::service::error::{ApiError, ErrorKind};

/// One preprocessed frame waiting for inference.
pub struct Job {
    /// This frame's slot of the batch tensor (3·H·W floats).
    pub tensor: Vec<f32>,
    pub placement: Placement,
    pub width: u32,
    pub height: u32,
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

/// A frame's result and where its time went.
#[derive(Debug, Clone)]
pub struct FrameOutcome {
    pub detections: Vec<Detection>,
    pub queue_ms: f64,
    pub inference_ms: f64,
    pub postprocess_ms: f64,
    pub batch_size: usize,
}

pub type BatchReceiver = Arc<Mutex<std_mpsc::Receiver<Vec<Job>>>>;

fn ms(d: std::time::Duration) -> f64 {
    d.as_secs_f64() * 1000.0
}

/// Runs batches until the batch channel closes. `idle` gets a permit back after each batch.
pub fn work(
    mut model: Model,
    name: String,
    rx: BatchReceiver,
    idle: Arc<Semaphore>,
    metrics: Arc<Metrics>,
) {
    let spec: ModelSpec = model.spec.clone();
    loop {
        // Hold the lock only to receive, so another worker can take the next batch.
        let batch = match rx.lock() {
            Ok(r) => r.recv(),
            Err(poisoned) => poisoned.into_inner().recv(),
        };
        let Ok(batch) = batch else { break };
        let started = tokio::time::Instant::now();
        // A client may have gone while the batch waited for this worker.
        let (jobs, gone): (Vec<Job>, Vec<Job>) = batch.into_iter().partition(|j| !j.is_cancelled());
        if !gone.is_empty() {
            metrics
                .rejected
                .with_label_values(&[&name, "client_gone"])
                .inc_by(gone.len() as u64);
        }
        if jobs.is_empty() {
            idle.add_permits(1);
            continue;
        }
        let n = jobs.len();
        let mut input = Vec::with_capacity(n * jobs[0].tensor.len());
        for j in &jobs {
            input.extend_from_slice(&j.tensor);
        }
        let t0 = Instant::now();
        let result = model.run(input, n);
        let inference = t0.elapsed();
        metrics
            .batch_size
            .with_label_values(&[&name])
            .observe(n as f64);
        metrics
            .inference_duration
            .with_label_values(&[&name])
            .observe(inference.as_secs_f64());
        match result {
            Ok(heads) => {
                for (i, j) in jobs.into_iter().enumerate() {
                    let _enter = j.span.enter();
                    let t1 = Instant::now();
                    let detections =
                        postprocess(&spec, &heads, i, &j.placement, j.width, j.height, &j.opts);
                    let post = t1.elapsed();
                    metrics
                        .postprocess_duration
                        .with_label_values(&[&name])
                        .observe(post.as_secs_f64());
                    let queued = started.saturating_duration_since(j.enqueued);
                    metrics
                        .queue_duration
                        .with_label_values(&[&name])
                        .observe(queued.as_secs_f64());
                    tracing::debug!(batch = n, detections = detections.len(), "frame done");
                    // The client may have gone meanwhile; nothing to do then.
                    let _ = j.reply.send(Ok(FrameOutcome {
                        detections,
                        queue_ms: ms(queued),
                        inference_ms: ms(inference),
                        postprocess_ms: ms(post),
                        batch_size: n,
                    }));
                }
            }
            Err(e) => {
                let err = ApiError::new(
                    ErrorKind::Internal,
                    "inference failed (logged on the server)",
                );
                tracing::error!(model = %name, error = %e, "inference failed");
                for j in jobs {
                    let _ = j.reply.send(Err(err.clone()));
                }
            }
        }
        idle.add_permits(1);
    }
}

//! A frame set's path through the service: [`Service::admit`], [`Service::preprocess`],
//! [`Service::submit`], [`Service::gather`] (the module above lists them), and the plain-tensor
//! path of the Open Inference Protocol.

use std::sync::Arc;
use std::time::Instant;

use tokio::sync::oneshot;

use super::*;

impl Service {
    /// Runs one frame set through `model` as one batch (or as few as its size allows).
    pub async fn detect_frames(
        &self,
        model: &str,
        frames: Vec<FrameInput>,
        mut opts: DetectOptions,
        deadline: Option<tokio::time::Instant>,
    ) -> Result<FrameSetResult, ApiError> {
        let entry = self.model(model)?;
        let entry = &*entry;
        opts.max_mask_columns = self.config.max_mask_columns;
        check_cameras(&frames)?;
        let admitted = self.admit(entry, frames.len(), &opts)?;
        let cameras: Vec<String> = frames.iter().map(|f| f.camera.clone()).collect();
        let t0 = Instant::now();
        let prepared = self
            .preprocess(&admitted.spec.input, frames, &admitted.permit, &opts)
            .await?;
        let preprocess = t0.elapsed();
        self.metrics
            .preprocess_duration
            .with_label_values(&[&entry.name])
            .observe(preprocess.as_secs_f64() / cameras.len() as f64);
        if deadline.is_some_and(|d| tokio::time::Instant::now() >= d) {
            self.metrics
                .reject(&entry.name, RejectReason::DeadlineExceeded, 1);
            return Err(ApiError::new(
                ErrorKind::DeadlineExceeded,
                "the request's deadline passed during preprocessing",
            ));
        }
        let answers = self
            .submit(&admitted, prepared, opts, deadline, false)
            .await?;
        let outcomes = self.gather(entry, answers, deadline).await?;
        let mut timings = Timings {
            preprocess_ms: ms(preprocess),
            ..Timings::default()
        };
        let cameras = cameras
            .into_iter()
            .zip(outcomes)
            .map(|(camera, (width, height, o))| {
                timings = timings.max(o.timings);
                CameraResult {
                    camera,
                    width,
                    height,
                    detections: o.detections,
                }
            })
            .collect();
        Ok(FrameSetResult {
            model: entry.name.clone(),
            model_version: admitted.version,
            representation: admitted.spec.representation,
            cameras,
            timings,
            world: None,
        })
    }

    /// [`Service::detect_frames`], then each detection's ground footprint and the `world` map
    /// from the cameras of `rig` (every camera of the set must be in it: checked first).
    pub async fn detect_frames_world(
        &self,
        model: &str,
        frames: Vec<FrameInput>,
        opts: DetectOptions,
        deadline: Option<tokio::time::Instant>,
        rig: &str,
    ) -> Result<FrameSetResult, ApiError> {
        let rig = self.rig(rig)?;
        let at = frames
            .iter()
            .map(|f| rig.camera_index(&f.camera))
            .collect::<Result<Vec<_>, _>>()
            .map_err(|m| ApiError::new(ErrorKind::InvalidRequest, m))?;
        let mut r = self.detect_frames(model, frames, opts, deadline).await?;
        let t0 = Instant::now();
        let mut placed: Vec<crate::engine::world::Placed<'_>> = r
            .cameras
            .iter_mut()
            .zip(&at)
            .map(|(c, &rig_index)| crate::engine::world::Placed {
                camera: &c.camera,
                rig_index,
                width: c.width,
                height: c.height,
                detections: &mut c.detections,
            })
            .collect();
        let world = crate::engine::world::locate(&rig, &mut placed);
        drop(placed);
        self.metrics
            .world_duration
            .observe(t0.elapsed().as_secs_f64());
        r.world = Some(world);
        Ok(r)
    }

    /// The rig named `name`.
    pub fn rig(&self, name: &str) -> Result<Arc<crate::engine::rig::Rig>, ApiError> {
        self.rigs.get(name).cloned().ok_or_else(|| {
            ApiError::new(
                ErrorKind::RigNotFound,
                format!(
                    "no rig named {:?} (rigs: {})",
                    name.chars().take(MAX_SHOWN_NAME).collect::<String>(),
                    self.rigs.keys().cloned().collect::<Vec<_>>().join(", ")
                ),
            )
        })
    }

    /// Already preprocessed input tensors (`n` frames of the model's [3, H, W] input, one
    /// flat batch) through the same admission, batcher and workers as frame sets; answers
    /// each head's output for the batch, [n, C, h, w], in the contract's head order.
    pub async fn infer_tensors(
        &self,
        model: &str,
        input: &[f32],
        n: usize,
        deadline: Option<tokio::time::Instant>,
    ) -> Result<(ModelSpec, String, Vec<Vec<f32>>), ApiError> {
        let entry = self.model(model)?;
        let entry = &*entry;
        if n == 0 || n > self.config.max_batch {
            return Err(ApiError::new(
                ErrorKind::InvalidRequest,
                format!(
                    "a tensor batch has 1 to {} frames (--max-batch), this one has {n}",
                    self.config.max_batch
                ),
            ));
        }
        let admitted = self.admit(entry, n, &DetectOptions::default())?;
        let spec = admitted.spec.clone();
        let slot = 3 * spec.input.width as usize * spec.input.height as usize;
        if input.len() != n * slot {
            return Err(ApiError::new(
                ErrorKind::InvalidRequest,
                format!(
                    "the tensor has {} values; [{n}, 3, {}, {}] needs {}",
                    input.len(),
                    spec.input.height,
                    spec.input.width,
                    n * slot
                ),
            ));
        }
        let placement =
            crate::engine::preprocess::placement(&spec.input, spec.input.width, spec.input.height);
        let frames = input
            .chunks_exact(slot)
            .map(|t| PreparedFrame {
                tensor: t.to_vec(),
                placement,
                width: spec.input.width,
                height: spec.input.height,
                windows: Vec::new(),
            })
            .collect();
        let answers = self
            .submit(&admitted, frames, DetectOptions::default(), deadline, true)
            .await?;
        let outcomes = self.gather(entry, answers, deadline).await?;
        let mut heads: Vec<Vec<f32>> = vec![Vec::new(); spec.outputs.len()];
        for (_, _, o) in outcomes {
            for (all, mine) in heads.iter_mut().zip(o.heads) {
                all.extend_from_slice(&mine);
            }
        }
        Ok((spec, admitted.version.clone(), heads))
    }

    /// Step 1: refuses the set unless the server is up, the options are valid, the model is
    /// ready, and its queue has room for all `frames`.
    fn admit(
        &self,
        entry: &ModelEntry,
        frames: usize,
        opts: &DetectOptions,
    ) -> Result<Admitted, ApiError> {
        if self.is_shutting_down() {
            self.metrics
                .reject(&entry.name, RejectReason::ShuttingDown, 1);
            return Err(ApiError::new(
                ErrorKind::ShuttingDown,
                "the server is shutting down",
            ));
        }
        opts.validate()?;
        // A tiled frame takes a model input per window: in a batch, and in the queue's room.
        let per = opts.inputs_per_frame();
        let inputs = frames * per;
        if let Some(tiles) = opts
            .tiles
            .filter(|_| per > self.config.max_batch || inputs > self.config.max_queue)
        {
            return Err(ApiError::new(
                ErrorKind::InvalidParameter,
                format!(
                    "tiles {tiles} takes {per} model inputs per frame, {inputs} for these {frames} frames; this server runs at most {} per batch and admits {} per model (--max-batch, --max-queue): ask for fewer tiles",
                    self.config.max_batch, self.config.max_queue
                ),
            ));
        }
        let serving = match (entry.state(), entry.serving()) {
            (ModelState::Ready, Some(serving)) => serving,
            (ModelState::Failed(why), _) => {
                return Err(ApiError::new(
                    ErrorKind::ModelNotReady,
                    format!("model {:?} failed to load: {why}", entry.name),
                ));
            }
            _ => {
                return Err(ApiError::new(
                    ErrorKind::ModelNotReady,
                    format!("model {:?} is still loading", entry.name),
                ));
            }
        };
        let permit = entry
            .admitted
            .clone()
            .try_acquire_many_owned(inputs as u32)
            .map_err(|_| {
                self.metrics.reject(&entry.name, RejectReason::QueueFull, 1);
                ApiError::new(
                    ErrorKind::QueueFull,
                    format!(
                        "model {:?} has {} model inputs in flight (limit {}; a tiled frame takes one per window); retry later",
                        entry.name,
                        self.config.max_queue - entry.admitted.available_permits(),
                        self.config.max_queue
                    ),
                )
            })?;
        Ok(Admitted {
            spec: serving.spec,
            version: serving.version,
            batches: serving.batches,
            permit: Arc::new(permit),
        })
    }

    /// Step 2: decodes and resizes every camera in the CPU pool, in parallel. The pool slot
    /// and the admission permit move into the blocking decode: if the client hangs up, the
    /// decode still runs to its end and holds both until then, so abandoned requests cannot
    /// pile up decodes beyond the pool.
    async fn preprocess(
        &self,
        input: &InputSpec,
        frames: Vec<FrameInput>,
        admitted: &Arc<OwnedSemaphorePermit>,
        opts: &DetectOptions,
    ) -> Result<Vec<PreparedFrame>, ApiError> {
        let (limits, dct_scaling) = (self.config.image_limits(), self.config.jpeg_dct_scaling);
        let tiles = opts.tiles;
        let prepared = futures::future::join_all(frames.into_iter().map(|f| {
            let (input, pool) = (input.clone(), self.preprocess.clone());
            let (admitted, metrics) = (admitted.clone(), self.metrics.clone());
            async move {
                let slot = pool.acquire_owned().await.map_err(ApiError::internal)?;
                let camera = f.camera;
                tokio::task::spawn_blocking(move || {
                    let _held = (slot, admitted, GaugeGuard::hold(&metrics.preprocess_active));
                    let read;
                    let bytes: &[u8] = match &f.bytes {
                        FrameBytes::Inline(b) => b,
                        FrameBytes::Shared(part) => {
                            if let Some(layout) = &f.raw {
                                // The size first: nothing is read for a frame that cannot be one.
                                layout.check(part.len(), limits).map_err(ApiError::from)?;
                            }
                            read = part.read()?;
                            &read
                        }
                    };
                    with_preprocessor(&input, |pre| match &f.raw {
                        Some(layout) => prepare_raw(pre, layout, bytes, limits, dct_scaling, tiles),
                        None => prepare_image(pre, bytes, limits, dct_scaling, tiles),
                    })
                    .map_err(ApiError::from)
                })
                .await
                .map_err(ApiError::internal)?
                .map_err(|e| ApiError::new(e.kind, format!("camera {camera:?}: {}", e.message)))
            }
        }))
        .await;
        prepared.into_iter().collect()
    }

    /// Step 3: one job per frame into the model's batcher; returns where each answer comes.
    async fn submit(
        &self,
        admitted: &Admitted,
        frames: Vec<PreparedFrame>,
        opts: DetectOptions,
        deadline: Option<tokio::time::Instant>,
        raw: bool,
    ) -> Result<Vec<Answer>, ApiError> {
        let enqueued = tokio::time::Instant::now();
        let mut answers = Vec::with_capacity(frames.len());
        let mut jobs = Vec::with_capacity(frames.len());
        for frame in frames {
            let (reply, answer) = oneshot::channel();
            answers.push(Answer {
                width: frame.width,
                height: frame.height,
                rx: answer,
            });
            jobs.push(Job {
                frame,
                opts,
                enqueued,
                deadline,
                reply,
                span: tracing::Span::current(),
                raw,
                _admitted: admitted.permit.clone(),
            });
        }
        admitted
            .batches
            .send(jobs)
            .await
            .map_err(|_| ApiError::new(ErrorKind::ShuttingDown, "the server is shutting down"))?;
        Ok(answers)
    }

    /// Step 4: waits for every frame's answer (until the deadline, if any).
    async fn gather(
        &self,
        entry: &ModelEntry,
        answers: Vec<Answer>,
        deadline: Option<tokio::time::Instant>,
    ) -> Result<Vec<(u32, u32, FrameOutcome)>, ApiError> {
        let sizes: Vec<(u32, u32)> = answers.iter().map(|a| (a.width, a.height)).collect();
        let wait = futures::future::join_all(answers.into_iter().map(|a| a.rx));
        let outcomes = match deadline {
            Some(d) => tokio::time::timeout_at(d, wait).await.map_err(|_| {
                self.metrics
                    .reject(&entry.name, RejectReason::DeadlineExceeded, 1);
                ApiError::new(ErrorKind::DeadlineExceeded, "the request's deadline passed")
            })?,
            None => wait.await,
        };
        sizes
            .into_iter()
            .zip(outcomes)
            .map(|((w, h), o)| {
                // A reply channel closes unanswered only when the worker's batch panicked.
                let o = o.map_err(|_| {
                    ApiError::new(
                        ErrorKind::Internal,
                        "the worker running this frame failed (logged on the server)",
                    )
                })??;
                Ok((w, h, o))
            })
            .collect()
    }
}

/// Where a submitted frame's answer will come, and the size of its image.
struct Answer {
    width: u32,
    height: u32,
    rx: oneshot::Receiver<Result<FrameOutcome, ApiError>>,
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

thread_local! {
    /// Each blocking-pool thread keeps its preprocessor (the resizer's buffers, the raw frames'
    /// scratch images) from one frame to the next, for the last model input it served.
    static PREPROCESSOR: std::cell::RefCell<Option<Preprocessor>> =
        const { std::cell::RefCell::new(None) };
}

/// Runs `f` with this thread's preprocessor for `input`, made anew when the input differs.
fn with_preprocessor<R>(input: &InputSpec, f: impl FnOnce(&mut Preprocessor) -> R) -> R {
    PREPROCESSOR.with_borrow_mut(|slot| {
        if slot.as_ref().is_some_and(|p| p.input() != input) {
            *slot = None;
        }
        f(slot.get_or_insert_with(|| Preprocessor::new(input)))
    })
}

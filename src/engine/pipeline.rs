//! The whole path for a batch of images: preprocess → ONNX Runtime → decode → NMS →
//! detections. The service reuses the stages separately; the CLI calls [`Detector::detect`].

use std::time::Instant;

use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::contract::ModelSpec;
use crate::decode::decode;
use crate::detection::{Detection, MaskFormat, to_detection};
use crate::error::{Error, Result};
use crate::model::{HeadOutput, Model};
use crate::nms::{NmsOptions, nms};
use crate::preprocess::{Placement, Preprocessor};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectOptions {
    /// Minimum objectness × class probability (Ultralytics' default 0.25).
    pub score_threshold: f32,
    pub nms: NmsOptions,
    pub masks: MaskFormat,
}

impl Default for DetectOptions {
    fn default() -> Self {
        DetectOptions {
            score_threshold: 0.25,
            nms: NmsOptions::default(),
            masks: MaskFormat::None,
        }
    }
}

/// Upper bound on `max_detections` a caller may ask for.
pub const MAX_DETECTIONS_LIMIT: usize = 10_000;

impl DetectOptions {
    /// The defaults with whatever a request set (the HTTP query and the gRPC `Options` both
    /// come through here).
    pub fn with_overrides(
        score_threshold: Option<f32>,
        iou_threshold: Option<f64>,
        max_detections: Option<usize>,
        masks: Option<MaskFormat>,
    ) -> Self {
        let d = DetectOptions::default();
        DetectOptions {
            score_threshold: score_threshold.unwrap_or(d.score_threshold),
            nms: NmsOptions {
                iou_threshold: iou_threshold.unwrap_or(d.nms.iou_threshold),
                max_detections: max_detections.unwrap_or(d.nms.max_detections),
                ..d.nms
            },
            masks: masks.unwrap_or(d.masks),
        }
    }

    pub fn validate(&self) -> Result<()> {
        if !(0.0..=1.0).contains(&self.score_threshold) {
            return Err(Error::InvalidParameter(format!(
                "score_threshold must be in [0, 1], not {}",
                self.score_threshold
            )));
        }
        if !(0.0..=1.0).contains(&self.nms.iou_threshold) {
            return Err(Error::InvalidParameter(format!(
                "iou_threshold must be in [0, 1], not {}",
                self.nms.iou_threshold
            )));
        }
        if self.nms.max_detections == 0 || self.nms.max_detections > MAX_DETECTIONS_LIMIT {
            return Err(Error::InvalidParameter(format!(
                "max_detections must be in 1..={MAX_DETECTIONS_LIMIT}, not {}",
                self.nms.max_detections
            )));
        }
        if self.nms.max_candidates == 0 {
            return Err(Error::InvalidParameter(
                "max_candidates must be at least 1".into(),
            ));
        }
        Ok(())
    }
}

/// Stage timings of one call, in milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    pub preprocess_ms: f64,
    pub inference_ms: f64,
    pub postprocess_ms: f64,
}

/// Detections for one image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImageDetections {
    pub width: u32,
    pub height: u32,
    pub detections: Vec<Detection>,
}

/// Decode + NMS + mapping for batch element `i` of a model run.
pub fn postprocess(
    spec: &ModelSpec,
    heads: &[HeadOutput],
    i: usize,
    placement: &Placement,
    width: u32,
    height: u32,
    opts: &DetectOptions,
) -> Vec<Detection> {
    let views: Vec<_> = heads.iter().map(|h| h.view(i)).collect();
    let cands = decode(spec, &views, opts.score_threshold);
    nms(cands, &opts.nms)
        .iter()
        .map(|c| to_detection(spec, c, &placement.to_original, width, height, opts.masks))
        .collect()
}

pub struct Detector {
    pub model: Model,
    pre: Preprocessor,
}

impl Detector {
    pub fn new(model: Model) -> Self {
        let pre = Preprocessor::new(&model.spec.input);
        Detector { model, pre }
    }

    /// Runs `images` through the model as one batch.
    pub fn detect(
        &mut self,
        images: &[RgbImage],
        opts: &DetectOptions,
    ) -> Result<(Vec<ImageDetections>, Timings)> {
        opts.validate()?;
        if images.is_empty() {
            return Ok((Vec::new(), Timings::default()));
        }
        let t0 = Instant::now();
        let slot = self.pre.slot_len();
        let mut batch = vec![0.0f32; slot * images.len()];
        let mut placements = Vec::with_capacity(images.len());
        for (img, out) in images.iter().zip(batch.chunks_exact_mut(slot)) {
            placements.push(self.pre.run(img, out)?);
        }
        let t1 = Instant::now();
        let heads = self.model.run(batch, images.len())?;
        let t2 = Instant::now();
        let results = images
            .iter()
            .zip(&placements)
            .enumerate()
            .map(|(i, (img, p))| ImageDetections {
                width: img.width(),
                height: img.height(),
                detections: postprocess(
                    &self.model.spec,
                    &heads,
                    i,
                    p,
                    img.width(),
                    img.height(),
                    opts,
                ),
            })
            .collect();
        let t3 = Instant::now();
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1000.0;
        Ok((
            results,
            Timings {
                preprocess_ms: ms(t0, t1),
                inference_ms: ms(t1, t2),
                postprocess_ms: ms(t2, t3),
            },
        ))
    }
}

//! What a caller chooses for one detection call, and the defaults: the only place the default
//! values are written (the CLI, the HTTP query, the gRPC options and the OpenAPI document read
//! them from here).

use crate::engine::detection::MaskFormat;
use crate::engine::error::{Error, Result};
use crate::engine::tiles::Tiling;

/// Minimum objectness × class probability (Ultralytics' default).
pub const DEFAULT_SCORE_THRESHOLD: f32 = 0.25;
/// NMS IoU threshold (Ultralytics' default).
pub const DEFAULT_IOU_THRESHOLD: f64 = 0.7;
/// Detections kept per image (Ultralytics' default).
pub const DEFAULT_MAX_DETECTIONS: usize = 300;
/// Best-scoring candidates that go into NMS (Ultralytics' default).
pub const DEFAULT_MAX_CANDIDATES: usize = 30_000;
/// Upper bound on `max_detections` a caller may ask for.
pub const MAX_DETECTIONS_LIMIT: usize = 10_000;
/// Most image columns one image's RLE masks may cover together (the sum of their widths).
/// The rasteriser walks every column of a mask and its RLE holds about two counts per
/// column, so this bounds both the work and the response: about 2 M counts, a few MB of
/// JSON per image. 300 masks as wide as a 1280-pixel image take 0.38 M.
pub const DEFAULT_MAX_MASK_COLUMNS: u64 = 1 << 20;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NmsOptions {
    pub iou_threshold: f64,
    /// At most this many candidates (the best-scoring) go into NMS.
    pub max_candidates: usize,
    /// At most this many detections come out.
    pub max_detections: usize,
}

impl Default for NmsOptions {
    fn default() -> Self {
        NmsOptions {
            iou_threshold: DEFAULT_IOU_THRESHOLD,
            max_candidates: DEFAULT_MAX_CANDIDATES,
            max_detections: DEFAULT_MAX_DETECTIONS,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectOptions {
    /// Minimum objectness × class probability.
    pub score_threshold: f32,
    pub nms: NmsOptions,
    pub masks: MaskFormat,
    /// Most columns the RLE masks of one image may cover (set by whoever runs the pipeline,
    /// not by a request): past it the image fails with `response_too_large`.
    pub max_mask_columns: u64,
    /// Tiled detection: each frame also runs as this grid of windows
    /// ([`crate::engine::tiles`]). Read where frames are prepared (the server's preprocessing);
    /// a prepared frame carries its windows.
    pub tiles: Option<Tiling>,
}

impl Default for DetectOptions {
    fn default() -> Self {
        DetectOptions {
            score_threshold: DEFAULT_SCORE_THRESHOLD,
            nms: NmsOptions::default(),
            masks: MaskFormat::None,
            max_mask_columns: DEFAULT_MAX_MASK_COLUMNS,
            tiles: None,
        }
    }
}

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
            ..d
        }
    }

    /// Model inputs one frame takes with these options (1, or a tiled frame's windows).
    pub fn inputs_per_frame(&self) -> usize {
        self.tiles.map_or(1, |t| t.inputs())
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

//! The query strings of `detect` and `frames`: the detect options, the raw-frame layout, the
//! world map and the bird's-eye render.

use axum::extract::Query;
use axum::extract::rejection::QueryRejection;
use serde::Deserialize;

use crate::engine::detection::MaskFormat;
use crate::engine::options::DetectOptions;
use crate::engine::preprocess::PixelFormat;
use crate::engine::tiles::Tiling;
use crate::server::error::{ApiError, ErrorKind};

/// Query options of `detect` and `frames`.
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct DetectQuery {
    /// Minimum objectness × class probability, 0..1 (default 0.25).
    #[param(minimum = 0.0, maximum = 1.0)]
    pub score_threshold: Option<f32>,
    /// NMS IoU threshold, 0..1 (default 0.7).
    #[param(minimum = 0.0, maximum = 1.0)]
    pub iou_threshold: Option<f64>,
    /// At most this many detections per image (default 300).
    #[param(minimum = 1, maximum = 10000)]
    pub max_detections: Option<usize>,
    /// Instance masks: none (default), rle (COCO compressed RLE), polygon.
    pub masks: Option<MaskFormat>,
    /// Tiled detection, for small objects: each frame also runs as a COLSxROWS grid of
    /// overlapping windows (e.g. 2x1 or 2x2; each side 1..4), at 1 + COLS*ROWS model inputs
    /// per frame (docs/tiles.md); `none`: the whole frame only. Absent: the server's
    /// `--tiles` (none unless set).
    pub tiles: Option<String>,
    /// For an application/octet-stream body (a raw frame): its pixel format.
    pub format: Option<RawFormat>,
    /// The raw frame's width in pixels.
    #[param(minimum = 1)]
    pub width: Option<u32>,
    /// The raw frame's height in pixels.
    #[param(minimum = 1)]
    pub height: Option<u32>,
    /// Bytes from one row to the next of the raw frame's first plane (default: packed rows).
    pub stride: Option<u32>,
}

/// A raw frame's pixel format in a query (`docs/api.md`, "Raw frames").
#[derive(Debug, Clone, Copy, Deserialize, utoipa::ToSchema)]
#[allow(clippy::upper_case_acronyms)]
pub enum RawFormat {
    #[serde(alias = "nv12")]
    NV12,
    #[serde(alias = "yuyv")]
    YUYV,
    #[serde(alias = "uyvy")]
    UYVY,
    #[serde(alias = "rgb8")]
    RGB8,
    #[serde(alias = "bgr8")]
    BGR8,
}

impl RawFormat {
    pub(crate) fn pixel_format(self) -> PixelFormat {
        use PixelFormat as P;
        match self {
            RawFormat::NV12 => P::Nv12,
            RawFormat::YUYV => P::Yuyv,
            RawFormat::UYVY => P::Uyvy,
            RawFormat::RGB8 => P::Rgb8,
            RawFormat::BGR8 => P::Bgr8,
        }
    }
}

/// Query options of `frames`: those of `detect`, and the world map. (Its own struct, not a
/// flattened one: serde cannot deny unknown fields through a flatten.)
#[derive(Debug, Default, Deserialize, utoipa::IntoParams)]
#[serde(deny_unknown_fields)]
#[into_params(parameter_in = Query)]
pub struct FramesQuery {
    /// Minimum objectness × class probability, 0..1 (default 0.25).
    #[param(minimum = 0.0, maximum = 1.0)]
    pub score_threshold: Option<f32>,
    /// NMS IoU threshold, 0..1 (default 0.7).
    #[param(minimum = 0.0, maximum = 1.0)]
    pub iou_threshold: Option<f64>,
    /// At most this many detections per image (default 300).
    #[param(minimum = 1, maximum = 10000)]
    pub max_detections: Option<usize>,
    /// Instance masks: none (default), rle (COCO compressed RLE), polygon.
    pub masks: Option<MaskFormat>,
    /// Tiled detection, for small objects: each frame also runs as a COLSxROWS grid of
    /// overlapping windows (e.g. 2x1 or 2x2; each side 1..4), at 1 + COLS*ROWS model inputs
    /// per frame (docs/tiles.md); `none`: the whole frame only. Absent: the server's
    /// `--tiles` (none unless set).
    pub tiles: Option<String>,
    /// Add each detection's ground footprint and the `world` map around the car (objects
    /// from all cameras, occupancy grid), placing the cameras with `rig`.
    pub world: Option<bool>,
    /// The rig whose calibrations place the cameras, with world=true (default `default`;
    /// see GET /v1/rigs); without world it is not used.
    pub rig: Option<String>,
    /// bev: answer a PNG instead of JSON: the camera images with their detections around a
    /// bird's-eye map of the ground (world=true implied).
    pub render: Option<Render>,
}

/// `frames?render=`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, utoipa::ToSchema)]
#[serde(rename_all = "lowercase")]
pub enum Render {
    Bev,
}

impl DetectQuery {
    /// The detect options of this query; `tiles`: the server's `--tiles`, for a query without.
    pub(crate) fn options(&self, tiles: Option<Tiling>) -> Result<DetectOptions, ApiError> {
        crate::server::service::with_tiles(
            DetectOptions::with_overrides(
                self.score_threshold,
                self.iou_threshold,
                self.max_detections,
                self.masks,
            ),
            self.tiles.as_deref(),
            tiles,
        )
    }
}

impl FramesQuery {
    /// The detect options of this query: those `detect` takes.
    pub(crate) fn options(&self, tiles: Option<Tiling>) -> Result<DetectOptions, ApiError> {
        let detect = DetectQuery {
            score_threshold: self.score_threshold,
            iou_threshold: self.iou_threshold,
            max_detections: self.max_detections,
            masks: self.masks,
            tiles: self.tiles.clone(),
            ..DetectQuery::default()
        };
        detect.options(tiles)
    }
}

pub(crate) fn query<Q>(q: Result<Query<Q>, QueryRejection>) -> Result<Q, ApiError> {
    let Query(q) = q.map_err(|e| ApiError::new(ErrorKind::InvalidParameter, e.body_text()))?;
    Ok(q)
}

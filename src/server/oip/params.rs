//! The request parameters of an Open Inference Protocol call: the detect options.

use crate::engine::detection::MaskFormat;
use crate::engine::options::DetectOptions;
use crate::engine::tiles::Tiling;
use crate::server::error::{ApiError, ErrorKind};
use crate::server::service::with_tiles;

use super::Param;

/// Request parameters that are clients' own bookkeeping (tritonclient sends them): accepted
/// on both paths and not used.
pub(super) const CLIENT_PARAMS: &[&str] = &[
    "binary_data_output",
    "priority",
    "timeout",
    "sequence_id",
    "sequence_start",
    "sequence_end",
];

/// Request parameters of the `RAW_IMAGE` path: the frames' layout.
pub(super) const RAW_PARAMS: &[&str] = &["pixel_format", "width", "height", "stride"];

/// The detect options of a request's parameters; `tiles`: the server's `--tiles`, for a
/// request without the parameter.
pub(super) fn options(
    params: &[(String, Param)],
    masks_asked: bool,
    raw: bool,
    tiles: Option<Tiling>,
) -> Result<DetectOptions, ApiError> {
    let mut o = DetectOptions {
        tiles,
        ..DetectOptions::default()
    };
    let num = |k: &str, p: &Param| match p {
        Param::Float(v) => Ok(*v),
        Param::Int(v) => Ok(*v as f64),
        _ => Err(ApiError::new(
            ErrorKind::InvalidParameter,
            format!("parameter {k} must be a number"),
        )),
    };
    for (k, p) in params {
        match k.as_str() {
            "score_threshold" => o.score_threshold = num(k, p)? as f32,
            "iou_threshold" => o.nms.iou_threshold = num(k, p)?,
            "max_detections" => match p {
                Param::Int(v) if *v > 0 => {
                    o.nms.max_detections = (*v).min(i64::from(u32::MAX)) as usize
                }
                _ => {
                    return Err(ApiError::new(
                        ErrorKind::InvalidParameter,
                        "parameter max_detections must be a positive integer",
                    ));
                }
            },
            "masks" => {
                o.masks = match p {
                    Param::Str(s) if s == "none" => MaskFormat::None,
                    Param::Str(s) if s == "rle" => MaskFormat::Rle,
                    Param::Str(s) if s == "polygon" => MaskFormat::Polygon,
                    _ => {
                        return Err(ApiError::new(
                            ErrorKind::InvalidParameter,
                            "parameter masks must be none, rle or polygon",
                        ));
                    }
                }
            }
            "tiles" => match p {
                Param::Str(t) => o = with_tiles(o, Some(t), tiles)?,
                _ => {
                    return Err(ApiError::new(
                        ErrorKind::InvalidParameter,
                        "parameter tiles must be a string, COLSxROWS or none",
                    ));
                }
            },
            k if CLIENT_PARAMS.contains(&k) => {}
            k if raw && RAW_PARAMS.contains(&k) => {}
            other => {
                return Err(ApiError::new(
                    ErrorKind::InvalidParameter,
                    format!(
                        "unknown parameter {:?} (score_threshold, iou_threshold, max_detections, masks, tiles)",
                        other.chars().take(64).collect::<String>()
                    ),
                ));
            }
        }
    }
    if masks_asked && o.masks == MaskFormat::None {
        o.masks = MaskFormat::Rle;
    }
    o.validate()?;
    Ok(o)
}

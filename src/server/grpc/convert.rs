//! Between the service's types and the protobuf messages, and the gRPC deadline.

use std::time::Duration;

use tonic::{Code, Request, Status};

use crate::engine::detection::{Detection, MaskFormat, Segmentation};
use crate::engine::options::DetectOptions;
use crate::engine::pipeline::Timings;
use crate::engine::preprocess::PixelFormat;
use crate::engine::tiles::Tiling;
use crate::server::error::{ApiError, ErrorKind};
use crate::server::grpc::pb;
use crate::server::registry::ModelInfo;
use crate::server::service::FrameSetResult;

/// The error's stable code rides along in this metadata key, as in the HTTP body.
pub const ERROR_CODE_KEY: &str = "fisheyedet-error-code";

pub fn status(e: ApiError) -> Status {
    let mut s = Status::new(Code::from(e.kind.grpc_code()), e.message.clone());
    if let Ok(v) = e.code().parse() {
        s.metadata_mut().insert(ERROR_CODE_KEY, v);
    }
    s
}

pub fn options(o: Option<pb::Options>, tiles: Option<Tiling>) -> Result<DetectOptions, ApiError> {
    let Some(o) = o else {
        return Ok(DetectOptions {
            tiles,
            ..DetectOptions::default()
        });
    };
    let masks = match pb::MaskFormat::try_from(o.masks) {
        Ok(pb::MaskFormat::Unspecified) => None,
        Ok(pb::MaskFormat::None) => Some(MaskFormat::None),
        Ok(pb::MaskFormat::Rle) => Some(MaskFormat::Rle),
        Ok(pb::MaskFormat::Polygon) => Some(MaskFormat::Polygon),
        Err(_) => {
            return Err(ApiError::new(
                ErrorKind::InvalidParameter,
                format!("options.masks: unknown MaskFormat value {}", o.masks),
            ));
        }
    };
    crate::server::service::with_tiles(
        DetectOptions::with_overrides(
            o.score_threshold,
            o.iou_threshold,
            o.max_detections.map(|m| m as usize),
            masks,
        ),
        o.tiles.as_deref(),
        tiles,
    )
}

/// The gRPC deadline from the `grpc-timeout` header ("<digits><H|M|S|m|u|n>").
pub fn deadline<T>(req: &Request<T>) -> Option<tokio::time::Instant> {
    let v = req.metadata().get("grpc-timeout")?.to_str().ok()?;
    let (digits, unit) = v.split_at(v.len().checked_sub(1)?);
    let n: u64 = digits.parse().ok()?;
    let d = match unit {
        "H" => Duration::from_secs(n.saturating_mul(3600)),
        "M" => Duration::from_secs(n.saturating_mul(60)),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    };
    tokio::time::Instant::now().checked_add(d)
}

pub fn point(p: [f64; 2]) -> pb::Point {
    pb::Point { x: p[0], y: p[1] }
}

/// `(camera, detection index)` pairs as the protocol's sources.
pub fn sources(s: Vec<(String, usize)>) -> Vec<pb::Source> {
    s.into_iter()
        .map(|(camera, i)| pb::Source {
            camera,
            detection: i as u32,
        })
        .collect()
}

pub fn detection(d: Detection) -> pb::Detection {
    use pb::detection::{Mask, Shape};
    let shape = if let Some(o) = d.oriented_box {
        Some(Shape::OrientedBox(pb::OrientedBox {
            cx: o.cx,
            cy: o.cy,
            w: o.w,
            h: o.h,
            angle_deg: o.angle_deg,
            corners: o.corners.into_iter().map(point).collect(),
        }))
    } else if let Some(e) = d.ellipse {
        Some(Shape::Ellipse(pb::Ellipse {
            cx: e.cx,
            cy: e.cy,
            a: e.a,
            b: e.b,
            angle_deg: e.angle_deg,
        }))
    } else {
        d.polygon.map(|p| {
            Shape::Polygon(pb::Polygon {
                points: p.into_iter().map(point).collect(),
            })
        })
    };
    let mask = d.segmentation.map(|s| match s {
        Segmentation::Rle(r) => Mask::Rle(rle(r)),
        Segmentation::Polygon(rings) => Mask::MaskPolygon(pb::Polygon {
            points: rings
                .first()
                .map(|r| {
                    r.chunks_exact(2)
                        .map(|c| pb::Point { x: c[0], y: c[1] })
                        .collect()
                })
                .unwrap_or_default(),
        }),
    });
    pb::Detection {
        class_name: d.class,
        class_id: d.class_id as u32,
        score: d.score,
        bbox: d.bbox.to_vec(),
        shape,
        mask,
        ground: d.ground.map(|g| pb::Ground {
            contact: Some(point(g.contact)),
            distance_m: g.distance_m,
            bearing_deg: g.bearing_deg,
            outline: g.outline.into_iter().map(point).collect(),
        }),
    }
}

fn rle(r: crate::geometry::mask::CocoRle) -> pb::Rle {
    pb::Rle {
        height: r.size[0],
        width: r.size[1],
        counts: r.counts,
    }
}

pub fn world(w: crate::engine::world::World) -> pb::World {
    pb::World {
        rig: w.rig,
        objects: w
            .objects
            .into_iter()
            .map(|o| pb::WorldObject {
                class_name: o.class,
                score: o.score,
                sources: sources(o.sources),
                position: Some(point(o.position)),
                contact: Some(point(o.contact)),
                distance_m: o.distance_m,
                footprint: o.footprint.into_iter().map(point).collect(),
            })
            .collect(),
        occupancy: Some(pb::Occupancy {
            origin: Some(point(w.occupancy.origin)),
            cell_m: w.occupancy.cell_m,
            width: w.occupancy.width,
            height: w.occupancy.height,
            occupied: Some(rle(w.occupancy.occupied)),
            free: Some(rle(w.occupancy.free)),
        }),
    }
}

pub fn timings(t: Timings) -> pb::Timings {
    pb::Timings {
        queue_ms: t.queue_ms,
        preprocess_ms: t.preprocess_ms,
        inference_ms: t.inference_ms,
        postprocess_ms: t.postprocess_ms,
        batch_size: t.batch_size as u32,
    }
}

pub fn frames_response(r: FrameSetResult, sequence: u64) -> pb::DetectFramesResponse {
    pb::DetectFramesResponse {
        model: r.model,
        representation: r.representation.as_str().to_string(),
        cameras: r
            .cameras
            .into_iter()
            .map(|c| pb::CameraResult {
                camera: c.camera,
                width: c.width,
                height: c.height,
                detections: c.detections.into_iter().map(detection).collect(),
            })
            .collect(),
        timings: Some(timings(r.timings)),
        sequence,
        error: None,
        model_version: r.model_version,
        world: r.world.map(world),
        tracks: Vec::new(),
    }
}

pub fn model(i: ModelInfo) -> pb::Model {
    let [input_width, input_height] = i.input_size.unwrap_or_default();
    pb::Model {
        name: i.name,
        state: i.state.as_str().to_string(),
        reason: i.reason.unwrap_or_default(),
        ready: i.ready,
        representation: i
            .representation
            .map(|r| r.as_str().to_string())
            .unwrap_or_default(),
        classes: i.classes.unwrap_or_default(),
        input_width,
        input_height,
        rays: i.rays.unwrap_or_default(),
        graph_name: i.graph_name.unwrap_or_default(),
        version: i.version,
        loaded_at: i.loaded_at.unwrap_or_default(),
        execution_providers: i
            .execution_providers
            .iter()
            .map(|p| p.as_str().to_string())
            .collect(),
        gpu_device: i.gpu_device,
        tiles: i.tiles,
    }
}

/// `fisheyedet.v1.PixelFormat` ↔ the engine's pixel formats, in one table.
const PIXEL_FORMATS: [(pb::PixelFormat, PixelFormat); 5] = [
    (pb::PixelFormat::Nv12, PixelFormat::Nv12),
    (pb::PixelFormat::Yuyv, PixelFormat::Yuyv),
    (pb::PixelFormat::Uyvy, PixelFormat::Uyvy),
    (pb::PixelFormat::Rgb8, PixelFormat::Rgb8),
    (pb::PixelFormat::Bgr8, PixelFormat::Bgr8),
];

/// The pixel format a `RawImage.format` names; `None` for unspecified or unknown values.
pub fn pixel_format(wire: i32) -> Option<PixelFormat> {
    PIXEL_FORMATS
        .iter()
        .find(|(p, _)| *p as i32 == wire)
        .map(|(_, f)| *f)
}

/// The wire value of a pixel format.
pub fn pb_pixel_format(format: PixelFormat) -> pb::PixelFormat {
    PIXEL_FORMATS
        .iter()
        .find(|(_, f)| *f == format)
        .map_or(pb::PixelFormat::Unspecified, |(p, _)| *p)
}

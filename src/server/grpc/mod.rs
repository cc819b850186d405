//! The gRPC API (tonic): `fisheyedet.v1.Detector`, plus `grpc.health.v1.Health` (NOT_SERVING
//! until every model is warm, and again while shutting down) and server reflection, so grpcurl
//! and Kubernetes gRPC probes work.

use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant};

use futures::{Stream, StreamExt};
use tonic::{Code, Request, Response, Status, Streaming};

use crate::detection::{Detection, MaskFormat, Segmentation};
use crate::detector::DetectOptions;
use crate::service::error::{ApiError, ErrorKind};
use crate::service::{FrameInput, FrameSetResult, Service, StageTimings};

#[allow(clippy::all, clippy::pedantic, missing_docs)]
pub mod pb {
    tonic::include_proto!("fisheyedet.v1");
    /// For server reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] =
        include_bytes!(concat!(env!("OUT_DIR"), "/fisheyedet_descriptor.bin"));
}

use pb::detector_server::{Detector, DetectorServer};

/// Frame sets of one stream in flight at once (results still leave in order).
const STREAM_PIPELINE: usize = 4;

/// The error's stable code rides along in this metadata key, as in the HTTP body.
pub const ERROR_CODE_KEY: &str = "fisheyedet-error-code";

fn status(e: ApiError) -> Status {
    let mut s = Status::new(Code::from(e.kind.grpc_code()), e.message.clone());
    if let Ok(v) = e.code().parse() {
        s.metadata_mut().insert(ERROR_CODE_KEY, v);
    }
    s
}

fn options(o: Option<pb::Options>) -> Result<DetectOptions, ApiError> {
    let Some(o) = o else {
        return Ok(DetectOptions::default());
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
    Ok(DetectOptions::with_overrides(
        o.score_threshold,
        o.iou_threshold,
        o.max_detections.map(|m| m as usize),
        masks,
    ))
}

/// The gRPC deadline from the `grpc-timeout` header ("<digits><H|M|S|m|u|n>").
fn deadline<T>(req: &Request<T>) -> Option<tokio::time::Instant> {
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

fn point(p: [f64; 2]) -> pb::Point {
    pb::Point { x: p[0], y: p[1] }
}

fn detection(d: Detection) -> pb::Detection {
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
        Segmentation::Rle(r) => Mask::Rle(pb::Rle {
            height: r.size[0],
            width: r.size[1],
            counts: r.counts,
        }),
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
    }
}

fn timings(t: StageTimings) -> pb::Timings {
    pb::Timings {
        queue_ms: t.queue_ms,
        preprocess_ms: t.preprocess_ms,
        inference_ms: t.inference_ms,
        postprocess_ms: t.postprocess_ms,
        batch_size: t.batch_size as u32,
    }
}

fn frames_response(r: FrameSetResult, sequence: u64) -> pb::DetectFramesResponse {
    pb::DetectFramesResponse {
        model: r.model,
        representation: r.representation,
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
    }
}

pub struct GrpcDetector {
    svc: Arc<Service>,
}

/// Counts a finished call by its gRPC code and records its duration.
fn record(
    svc: &Service,
    model: &str,
    endpoint: &str,
    t0: Instant,
    r: &Result<impl Sized, ApiError>,
) {
    let code = match r {
        Ok(_) => "OK".to_string(),
        Err(e) => format!("{:?}", Code::from(e.kind.grpc_code())),
    };
    svc.metrics
        .observe_request(model, endpoint, &code, t0.elapsed().as_secs_f64());
}

async fn run_frames(
    svc: &Service,
    req: pb::DetectFramesRequest,
    deadline: Option<tokio::time::Instant>,
) -> Result<FrameSetResult, ApiError> {
    let opts = options(req.options)?;
    let frames = req
        .frames
        .into_iter()
        .map(|f| FrameInput {
            camera: f.camera,
            bytes: f.image.into(),
        })
        .collect();
    svc.detect_frames(&req.model, frames, opts, deadline).await
}

type FrameStream = Pin<Box<dyn Stream<Item = Result<pb::DetectFramesResponse, Status>> + Send>>;

#[tonic::async_trait]
impl Detector for GrpcDetector {
    async fn list_models(
        &self,
        _req: Request<pb::ListModelsRequest>,
    ) -> Result<Response<pb::ListModelsResponse>, Status> {
        let models = self
            .svc
            .models()
            .map(|m| {
                let i = m.info();
                let [input_width, input_height] = i.input_size.unwrap_or_default();
                pb::Model {
                    name: i.name,
                    state: i.state,
                    reason: i.reason.unwrap_or_default(),
                    ready: i.ready,
                    representation: i.representation.unwrap_or_default(),
                    classes: i.classes.unwrap_or_default(),
                    input_width,
                    input_height,
                    rays: i.rays.unwrap_or_default(),
                    graph_name: i.graph_name.unwrap_or_default(),
                }
            })
            .collect();
        Ok(Response::new(pb::ListModelsResponse { models }))
    }

    async fn detect(
        &self,
        req: Request<pb::DetectRequest>,
    ) -> Result<Response<pb::DetectResponse>, Status> {
        let t0 = Instant::now();
        let deadline = deadline(&req);
        let req = req.into_inner();
        let model = req.model.clone();
        let r = async {
            let opts = options(req.options)?;
            let frames = vec![FrameInput {
                camera: "image".into(),
                bytes: req.image.into(),
            }];
            let mut r = self
                .svc
                .detect_frames(&model, frames, opts, deadline)
                .await?;
            let cam = r.cameras.remove(0);
            Ok(pb::DetectResponse {
                model: r.model,
                representation: r.representation,
                width: cam.width,
                height: cam.height,
                detections: cam.detections.into_iter().map(detection).collect(),
                timings: Some(timings(r.timings)),
            })
        }
        .await;
        record(&self.svc, &model, "grpc_detect", t0, &r);
        r.map(Response::new).map_err(status)
    }

    async fn detect_frames(
        &self,
        req: Request<pb::DetectFramesRequest>,
    ) -> Result<Response<pb::DetectFramesResponse>, Status> {
        let t0 = Instant::now();
        let deadline = deadline(&req);
        let req = req.into_inner();
        let (model, seq) = (req.model.clone(), req.sequence);
        let r = run_frames(&self.svc, req, deadline).await;
        record(&self.svc, &model, "grpc_detect_frames", t0, &r);
        r.map(|r| Response::new(frames_response(r, seq)))
            .map_err(status)
    }

    type StreamFramesStream = FrameStream;

    async fn stream_frames(
        &self,
        req: Request<Streaming<pb::DetectFramesRequest>>,
    ) -> Result<Response<Self::StreamFramesStream>, Status> {
        let svc = self.svc.clone();
        let inbound = req.into_inner();
        let out = inbound
            .take_while(|item| std::future::ready(item.is_ok()))
            .filter_map(|item| std::future::ready(item.ok()))
            .map(move |set| {
                let svc = svc.clone();
                async move {
                    let t0 = Instant::now();
                    let (model, seq) = (set.model.clone(), set.sequence);
                    let r = run_frames(&svc, set, None).await;
                    record(&svc, &model, "grpc_stream_frames", t0, &r);
                    Ok(match r {
                        Ok(r) => frames_response(r, seq),
                        Err(e) => pb::DetectFramesResponse {
                            model,
                            sequence: seq,
                            error: Some(pb::Error {
                                code: e.code().to_string(),
                                message: e.message,
                            }),
                            ..Default::default()
                        },
                    })
                }
            })
            .buffered(STREAM_PIPELINE);
        Ok(Response::new(Box::pin(out)))
    }
}

/// The gRPC server until `shutdown` resolves: the detector, health and reflection.
pub async fn serve(
    svc: Arc<Service>,
    listener: tokio::net::TcpListener,
    shutdown: impl std::future::Future<Output = ()> + Send + 'static,
) -> Result<(), String> {
    let (reporter, health) = tonic_health::server::health_reporter();
    reporter
        .set_not_serving::<DetectorServer<GrpcDetector>>()
        .await;
    reporter
        .set_service_status("", tonic_health::ServingStatus::NotServing)
        .await;
    // Health follows the service: SERVING once warm, NOT_SERVING when shutting down.
    let watched = svc.clone();
    tokio::spawn(async move {
        let mut last = None;
        loop {
            let ready = watched.ready();
            if last != Some(ready) {
                let s = if ready {
                    tonic_health::ServingStatus::Serving
                } else {
                    tonic_health::ServingStatus::NotServing
                };
                reporter
                    .set_service_status("fisheyedet.v1.Detector", s)
                    .await;
                reporter.set_service_status("", s).await;
                last = Some(ready);
            }
            if watched.is_shutting_down() && !ready {
                break;
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    });
    // Both reflection versions: grpcurl and older tools still ask for v1alpha.
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let reflection_v1 = reflection()
        .build_v1()
        .map_err(|e| format!("gRPC reflection: {e}"))?;
    let reflection_v1alpha = reflection()
        .build_v1alpha()
        .map_err(|e| format!("gRPC reflection: {e}"))?;
    let limit = svc.config.max_body_bytes;
    let detector = DetectorServer::new(GrpcDetector { svc })
        .max_decoding_message_size(limit)
        .max_encoding_message_size(256 << 20);
    tonic::transport::Server::builder()
        .add_service(health)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(detector)
        .serve_with_incoming_shutdown(
            tokio_stream::wrappers::TcpListenerStream::new(listener),
            shutdown,
        )
        .await
        .map_err(|e| format!("gRPC server: {e}"))
}

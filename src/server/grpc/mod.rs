//! The gRPC API (tonic): `fisheyedet.v1.Detector`, plus `grpc.health.v1.Health` (NOT_SERVING
//! until every model is warm, and again while shutting down) and server reflection, so grpcurl
//! and Kubernetes gRPC probes work.

pub mod codec;
pub mod convert;
pub mod keys;
pub mod pb;
pub mod tracks;
pub mod v2;

use std::pin::Pin;
use std::sync::Arc;
use std::time::{Duration, Instant};

use futures::{Stream, StreamExt};
use tonic::{Code, Request, Response, Status, Streaming};

use bytes::Bytes;

use crate::engine::preprocess::RawLayout;
use crate::server::error::{ApiError, ErrorKind};
use crate::server::grpc::convert::{
    deadline, detection, frames_response, model, options, status, timings,
};
use crate::server::request_id::{REQUEST_ID, drop_bad_request_id};
use crate::server::service::{FrameInput, FrameSetResult, Service};
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};

/// Frame sets of one stream in flight at once (results still leave in order).
const STREAM_PIPELINE: usize = 4;

use pb::detector_server::{Detector, DetectorServer};

pub struct GrpcDetector {
    svc: Arc<Service>,
}

/// Counts a finished call by its gRPC code and records its duration.
pub(crate) fn record(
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
    svc.observe_request(model, endpoint, &code, t0.elapsed().as_secs_f64());
}

/// A frame from its encoded `image` or its `raw` frame (one of the two).
fn frame_input(
    camera: String,
    image: Bytes,
    raw: Option<pb::RawImage>,
) -> Result<FrameInput, ApiError> {
    let Some(raw) = raw else {
        return Ok(FrameInput::encoded(camera, image));
    };
    if !image.is_empty() {
        return Err(ApiError::new(
            ErrorKind::InvalidRequest,
            format!("camera {camera:?}: send either image (encoded) or raw, not both"),
        ));
    }
    let format = convert::pixel_format(raw.format).ok_or_else(|| {
        ApiError::new(
            ErrorKind::InvalidParameter,
            format!(
                "camera {camera:?}: raw.format {} is not a pixel format (NV12, YUYV, UYVY, RGB8, BGR8)",
                raw.format
            ),
        )
    })?;
    Ok(FrameInput {
        camera,
        bytes: raw.data.into(),
        raw: Some(RawLayout {
            format,
            width: raw.width,
            height: raw.height,
            stride: raw.stride,
        }),
    })
}

async fn run_frames(
    svc: &Service,
    req: pb::DetectFramesRequest,
    deadline: Option<tokio::time::Instant>,
) -> Result<FrameSetResult, ApiError> {
    let opts = options(req.options, svc.config.tiles.for_model(&req.model))?;
    let frames = req
        .frames
        .into_iter()
        .map(|f| frame_input(f.camera, f.image, f.raw))
        .collect::<Result<_, _>>()?;
    if req.world {
        let rig = if req.rig.is_empty() {
            "default"
        } else {
            &req.rig
        };
        svc.detect_frames_world(&req.model, frames, opts, deadline, rig)
            .await
    } else {
        svc.detect_frames(&req.model, frames, opts, deadline).await
    }
}

type FrameStream = Pin<Box<dyn Stream<Item = Result<pb::DetectFramesResponse, Status>> + Send>>;

#[tonic::async_trait]
impl Detector for GrpcDetector {
    async fn list_models(
        &self,
        _req: Request<pb::ListModelsRequest>,
    ) -> Result<Response<pb::ListModelsResponse>, Status> {
        let models = self.svc.model_infos().into_iter().map(model).collect();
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
            let opts = options(req.options, self.svc.config.tiles.for_model(&model))?;
            let frames = vec![frame_input("image".into(), req.image, req.raw)?];
            let mut r = self
                .svc
                .detect_frames(&model, frames, opts, deadline)
                .await?;
            let cam = r.cameras.remove(0);
            Ok(pb::DetectResponse {
                model: r.model,
                representation: r.representation.as_str().to_string(),
                width: cam.width,
                height: cam.height,
                detections: cam.detections.into_iter().map(detection).collect(),
                timings: Some(timings(r.timings)),
                model_version: r.model_version,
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

    /// Sets are answered in order, each within `--stream-set-timeout-s` (or the call's
    /// deadline). A message that cannot be read (too large, not protobuf, too many frames)
    /// ends the stream with its error status after the sets before it are answered; at
    /// shutdown no more sets are read, the accepted ones are answered, and the stream ends
    /// with UNAVAILABLE.
    async fn stream_frames(
        &self,
        req: Request<Streaming<pb::DetectFramesRequest>>,
    ) -> Result<Response<Self::StreamFramesStream>, Status> {
        let svc = self.svc.clone();
        let call_deadline = deadline(&req);
        let inbound = req.into_inner();
        let per_set = svc.config.stream_set_timeout;
        let ending = svc.clone();
        let tail = futures::stream::once(async move {
            ending
                .is_shutting_down()
                .then(|| Err(Status::unavailable("the server is shutting down")))
        })
        .filter_map(std::future::ready);
        let out = inbound
            .take_until(svc.stopped())
            .map(move |item| {
                let svc = svc.clone();
                async move {
                    let set = item?;
                    let t0 = Instant::now();
                    let set_deadline = tokio::time::Instant::now() + per_set;
                    let deadline = call_deadline.map_or(set_deadline, |d| d.min(set_deadline));
                    let (model, seq) = (set.model.clone(), set.sequence);
                    let track_in = tracks::TrackInput::of(&set);
                    let r = run_frames(&svc, set, Some(deadline)).await;
                    record(&svc, &model, "grpc_stream_frames", t0, &r);
                    Ok((r, model, seq, track_in))
                }
            })
            .buffered(STREAM_PIPELINE)
            // Tracks in the order the sets came, whatever order their answers were ready in.
            .scan(tracks::StreamTracks::default(), |st, item| {
                let out = item.map(|(r, model, seq, track_in)| {
                    let failed = |model, e: ApiError| pb::DetectFramesResponse {
                        model,
                        sequence: seq,
                        error: Some(pb::Error {
                            code: e.code().to_string(),
                            message: e.message,
                        }),
                        ..Default::default()
                    };
                    match r {
                        Ok(r) => match st.apply(&track_in, &r) {
                            Ok(tracks) => pb::DetectFramesResponse {
                                tracks,
                                ..frames_response(r, seq)
                            },
                            Err(e) => failed(model, e),
                        },
                        Err(e) => {
                            st.start_if_first(&track_in);
                            failed(model, e)
                        }
                    }
                });
                std::future::ready(Some(out))
            })
            .chain(tail)
            // Nothing after an error status: it ends the stream.
            .scan(false, |ended, item| {
                let next = (!*ended).then(|| {
                    *ended = item.is_err();
                    item
                });
                std::future::ready(next)
            });
        Ok(Response::new(Box::pin(out)))
    }
}

/// The gRPC server until `shutdown` resolves: the detector, health and reflection.
pub async fn serve(
    svc: Arc<Service>,
    incoming: impl Stream<Item = std::io::Result<crate::server::tls::Io>> + Send + 'static,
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
    let on = svc.config.ops.grpc_reflection;
    let reflection_v1 = on
        .then(|| reflection().build_v1())
        .transpose()
        .map_err(|e| format!("gRPC reflection: {e}"))?;
    let reflection_v1alpha = on
        .then(|| reflection().build_v1alpha())
        .transpose()
        .map_err(|e| format!("gRPC reflection: {e}"))?;
    let limit = svc.config.max_body_bytes;
    let conn = svc.config.conn;
    let v2 =
        pb::inference::grpc_inference_service_server::GrpcInferenceServiceServer::new(v2::V2 {
            svc: svc.clone(),
        })
        .max_decoding_message_size(limit)
        .max_encoding_message_size(256 << 20);
    let keys = keys::KeyLayer(svc.clone());
    let detector = DetectorServer::new(GrpcDetector { svc })
        .max_decoding_message_size(limit)
        .max_encoding_message_size(256 << 20);
    tonic::transport::Server::builder()
        // Request ids as over HTTP: a valid client id is kept, else one is made; every
        // response carries it, and the call's log span names it.
        // The last line, as on HTTP: a handler that panics answers INTERNAL.
        .layer(tower_http::catch_panic::CatchPanicLayer::custom(
            |_: Box<dyn std::any::Any + Send>| {
                tracing::error!("a gRPC handler panicked");
                Status::internal("the call failed (logged on the server)")
                    .into_http::<axum::body::Body>()
            },
        ))
        .layer(tower::util::MapRequestLayer::new(drop_bad_request_id))
        .layer(SetRequestIdLayer::new(REQUEST_ID, MakeRequestUuid))
        .layer(PropagateRequestIdLayer::new(REQUEST_ID))
        // After the request id, so that a refused call still carries one.
        .layer(keys)
        .trace_fn(|req| {
            let id = req
                .headers()
                .get(&REQUEST_ID)
                .and_then(|v| v.to_str().ok())
                .unwrap_or("-");
            tracing::info_span!("grpc", request_id = %id, path = %req.uri().path())
        })
        .max_concurrent_streams(conn.max_streams)
        // Flow-control windows for raw frames (1.85 MB an NV12 camera, 7.4 MB a set): with
        // HTTP/2's 64 KiB default a set waits on over a hundred window updates. The connection
        // window bounds what one connection may have in flight unread (32 MiB).
        .initial_stream_window_size(Some(8 << 20))
        .initial_connection_window_size(Some(32 << 20))
        .http2_keepalive_interval(Some(conn.keepalive))
        .http2_keepalive_timeout(Some(Duration::from_secs(20)))
        .http2_max_pending_accept_reset_streams(Some(20))
        .http2_max_header_list_size(64 << 10)
        .add_service(health)
        .add_optional_service(reflection_v1)
        .add_optional_service(reflection_v1alpha)
        .add_service(detector)
        .add_service(v2)
        .serve_with_incoming_shutdown(incoming, shutdown)
        .await
        .map_err(|e| format!("gRPC server: {e}"))
}

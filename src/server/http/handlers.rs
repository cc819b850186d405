//! The HTTP handlers and their request and response types.

use std::sync::Arc;
use std::time::{Duration, Instant};

use axum::Json;
use axum::extract::rejection::QueryRejection;
use axum::extract::{FromRequest, Multipart, Path, Query, Request, State};
use axum::http::{HeaderMap, HeaderName, StatusCode, header};
use axum::response::IntoResponse;
use bytes::Bytes;
use serde::Serialize;

use crate::engine::contract::Representation;
use crate::engine::detection::Detection;
use crate::engine::pipeline::Timings;
use crate::server::error::{ApiError, ErrorKind};
use crate::server::http::error::{ErrorBody, body_error, status_of};
use crate::server::http::query::query;
pub use crate::server::http::query::{DetectQuery, FramesQuery, RawFormat, Render};
use crate::server::http::raw;
use crate::server::http::schema::{FrameSetForm, ImageBody, ImageForm};
use crate::server::registry::ModelInfo;
use crate::server::service::{FrameInput, FrameSetResult, Service};

/// The response header naming the model version that answered.
pub const MODEL_VERSION: HeaderName = HeaderName::from_static("x-model-version");

/// A detection response, with the version that answered in [`MODEL_VERSION`].
pub struct Versioned<T>(String, T);

impl<T: Serialize> IntoResponse for Versioned<T> {
    fn into_response(self) -> axum::response::Response {
        let mut r = Json(self.1).into_response();
        if let Ok(v) = axum::http::HeaderValue::from_str(&self.0) {
            r.headers_mut().insert(MODEL_VERSION, v);
        }
        r
    }
}

/// Relative deadline in milliseconds: past it, the request is dropped, not run.
pub const REQUEST_TIMEOUT: HeaderName = HeaderName::from_static("x-request-timeout-ms");

pub(crate) fn deadline(headers: &HeaderMap) -> Result<Option<tokio::time::Instant>, ApiError> {
    let Some(v) = headers.get(&REQUEST_TIMEOUT) else {
        return Ok(None);
    };
    let ms: f64 = v
        .to_str()
        .ok()
        .and_then(|s| s.trim().parse().ok())
        .filter(|ms: &f64| ms.is_finite() && *ms > 0.0 && *ms <= 3.6e6)
        .ok_or_else(|| {
            ApiError::new(
                ErrorKind::InvalidParameter,
                format!("{REQUEST_TIMEOUT} must be a number of milliseconds in (0, 3600000]"),
            )
        })?;
    Ok(Some(
        tokio::time::Instant::now() + Duration::from_secs_f64(ms / 1000.0),
    ))
}

#[derive(Serialize, utoipa::ToSchema)]
pub struct ModelList {
    pub models: Vec<ModelInfo>,
}

/// The served models.
#[utoipa::path(get, tag = "fisheyedet", path = "/v1/models", responses((status = 200, body = ModelList)))]
pub async fn list_models(State(svc): State<Arc<Service>>) -> Json<ModelList> {
    Json(ModelList {
        models: svc.model_infos(),
    })
}

/// One model.
#[utoipa::path(get, tag = "fisheyedet", path = "/v1/models/{name}", params(("name" = String, Path)),
    responses((status = 200, body = ModelInfo), (status = 404, body = ErrorBody)))]
pub async fn get_model(
    State(svc): State<Arc<Service>>,
    Path(name): Path<String>,
) -> Result<Json<ModelInfo>, ApiError> {
    Ok(Json(svc.model(&name)?.info(&svc.config.tiles)))
}

/// Detections for one image.
#[derive(Serialize, utoipa::ToSchema)]
pub struct DetectResponse {
    pub model: String,
    /// The version that answered (the first 12 hex digits of its graph's sha256).
    pub model_version: String,
    pub representation: Representation,
    pub width: u32,
    pub height: u32,
    pub detections: Vec<Detection>,
    pub timings: Timings,
}

fn is_multipart(headers: &HeaderMap) -> bool {
    headers
        .get(header::CONTENT_TYPE)
        .and_then(|v| v.to_str().ok())
        .is_some_and(|v| v.to_ascii_lowercase().starts_with("multipart/form-data"))
}

/// The body length a request declares (its Content-Length), if it is a number.
pub(crate) fn declared_length(headers: &HeaderMap) -> Option<u64> {
    headers
        .get(header::CONTENT_LENGTH)
        .and_then(|v| v.to_str().ok())
        .and_then(|v| v.parse::<u64>().ok())
}

/// Reads a request body with `read` under the server's body limits: room for it is reserved
/// first (`--max-inflight-body-bytes`, by its Content-Length), and it must arrive within
/// `--body-timeout-s`. The reservation lasts as long as the returned guard.
pub(crate) async fn receive<T>(
    svc: &Service,
    headers: &HeaderMap,
    read: impl std::future::Future<Output = Result<T, ApiError>>,
) -> Result<(T, tokio::sync::OwnedSemaphorePermit), ApiError> {
    let room = svc.reserve_body(declared_length(headers))?;
    let timeout = svc.config.conn.body_timeout;
    let body = tokio::time::timeout(timeout, read).await.map_err(|_| {
        ApiError::new(
            ErrorKind::RequestTimeout,
            format!(
                "the request body did not arrive within {} s",
                timeout.as_secs_f64()
            ),
        )
    })??;
    Ok((body, room))
}

/// Reads every part of a multipart body as (name, content type, bytes) (public for the fuzz
/// harness).
pub async fn parts(req: Request, limit: usize) -> Result<Vec<(String, String, Bytes)>, ApiError> {
    let mut mp = Multipart::from_request(req, &())
        .await
        .map_err(|e| ApiError::new(ErrorKind::InvalidRequest, e.body_text()))?;
    let mut out = Vec::new();
    loop {
        let field = match mp.next_field().await {
            Ok(Some(f)) => f,
            Ok(None) => break,
            // multer rejects a body that is only the closing boundary.
            Err(e) if out.is_empty() && e.status() != StatusCode::PAYLOAD_TOO_LARGE => {
                return Err(ApiError::new(
                    ErrorKind::InvalidRequest,
                    format!(
                        "the multipart body holds no parts (a frame set has 1 to {} cameras): {e}",
                        crate::server::service::MAX_CAMERAS
                    ),
                ));
            }
            Err(e) => return Err(body_error(e.status(), e.body_text(), limit)),
        };
        if out.len() == crate::server::service::MAX_CAMERAS {
            // Counted as they arrive: a body of 100 000 tiny parts is refused at the ninth.
            return Err(ApiError::new(
                ErrorKind::InvalidRequest,
                format!(
                    "a frame set has 1 to {} cameras; the body has more parts",
                    crate::server::service::MAX_CAMERAS
                ),
            ));
        }
        let name = field.name().unwrap_or_default().to_string();
        let media_type = field.content_type().unwrap_or_default().to_string();
        let bytes = field
            .bytes()
            .await
            .map_err(|e| body_error(e.status(), e.body_text(), limit))?;
        out.push((name, media_type, bytes));
    }
    Ok(out)
}

struct Finish<'a> {
    svc: &'a Service,
    model: String,
    endpoint: &'static str,
    t0: Instant,
}

impl Finish<'_> {
    fn record<T>(self, r: &Result<T, ApiError>) {
        let status = match r {
            Ok(_) => StatusCode::OK,
            Err(e) => status_of(e.kind),
        };
        self.svc.observe_request(
            &self.model,
            self.endpoint,
            status.as_str(),
            self.t0.elapsed().as_secs_f64(),
        );
    }
}

/// Detect objects in one image: the body (image/jpeg, image/png, or a raw frame as
/// application/octet-stream with its layout in the query) or a multipart part `image`.
#[utoipa::path(post, tag = "fisheyedet", path = "/v1/models/{name}/detect",
    params(("name" = String, Path), DetectQuery,
        ("x-request-timeout-ms" = Option<f64>, Header, nullable = false, exclusive_minimum = 0.0, maximum = 3600000.0,
            description = "Deadline in milliseconds: the work is dropped, not run, once it passes")),
    request_body(description = "A JPEG or PNG image; a raw frame (application/octet-stream, its layout in the query: format, width, height, stride); or multipart/form-data with a part named image",
        content((ImageBody = "image/jpeg"), (ImageBody = "image/png"), (ImageBody = "application/octet-stream"), (ImageForm = "multipart/form-data"))),
    responses((status = 200, body = DetectResponse), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 413, body = ErrorBody), (status = 422, body = ErrorBody), (status = 429, body = ErrorBody),
        (status = 503, body = ErrorBody), (status = 504, body = ErrorBody)))]
pub async fn detect(
    State(svc): State<Arc<Service>>,
    Path(name): Path<String>,
    q: Result<Query<DetectQuery>, QueryRejection>,
    headers: HeaderMap,
    req: Request,
) -> Result<Versioned<DetectResponse>, ApiError> {
    let fin = Finish {
        svc: &svc,
        model: name.clone(),
        endpoint: "detect",
        t0: Instant::now(),
    };
    let r = async {
        let q = query(q)?;
        let opts = q.options(svc.config.tiles.for_model(&name))?;
        let deadline = deadline(&headers)?;
        let limit = svc.config.max_body_bytes;
        let raw_body = headers
            .get(header::CONTENT_TYPE)
            .and_then(|v| v.to_str().ok())
            .is_some_and(raw::is_raw);
        // Judged once the body is in: a refusal before it is read would reset the connection
        // under a client still sending megabytes of pixels.
        let query_layout = || {
            if raw_body {
                raw::layout(
                    q.format.map(RawFormat::pixel_format),
                    q.width,
                    q.height,
                    q.stride,
                    "the query",
                )
                .map(Some)
            } else if q.format.is_some() || q.width.is_some() || q.height.is_some() || q.stride.is_some() {
                Err(ApiError::new(
                    ErrorKind::InvalidParameter,
                    "format, width, height and stride describe a raw frame: send it as application/octet-stream",
                ))
            } else {
                Ok(None)
            }
        };
        let raw;
        let (bytes, _room) = if is_multipart(&headers) {
            let (mut ps, room) = receive(&svc, &headers, parts(req, limit)).await?;
            let i = ps.iter().position(|(n, ..)| n == "image").ok_or_else(|| {
                ApiError::new(
                    ErrorKind::InvalidRequest,
                    "the multipart body has no part named \"image\"",
                )
            })?;
            let (name, media_type, bytes) = ps.swap_remove(i);
            query_layout()?;
            raw = raw::layout_of_media_type(&media_type, &name)?;
            (bytes, room)
        } else {
            let read = async {
                Bytes::from_request(req, &())
                    .await
                    .map_err(|e| body_error(e.status(), e.body_text(), limit))
            };
            let got = receive(&svc, &headers, read).await?;
            raw = query_layout()?;
            got
        };
        if bytes.is_empty() {
            return Err(ApiError::new(
                ErrorKind::InvalidRequest,
                "the request body is empty: send a JPEG or PNG image",
            ));
        }
        let frames = vec![FrameInput {
            camera: "image".into(),
            bytes: bytes.into(),
            raw,
        }];
        let mut r = svc.detect_frames(&name, frames, opts, deadline).await?;
        let cam = r.cameras.remove(0);
        Ok(DetectResponse {
            model: r.model,
            model_version: r.model_version,
            representation: r.representation,
            width: cam.width,
            height: cam.height,
            detections: cam.detections,
            timings: r.timings,
        })
    }
    .await;
    fin.record(&r);
    r.map(|r| Versioned(r.model_version.clone(), r))
}

/// Detect objects in one frame set: multipart with one part per camera, named by the camera
/// (FV, MVL, MVR, RV; any 1–8 unique names). The set goes through the model as one batch.
#[utoipa::path(post, tag = "fisheyedet", path = "/v1/models/{name}/frames",
    params(("name" = String, Path), FramesQuery,
        ("x-request-timeout-ms" = Option<f64>, Header, nullable = false, exclusive_minimum = 0.0, maximum = 3600000.0,
            description = "Deadline in milliseconds: the work is dropped, not run, once it passes")),
    request_body(content = FrameSetForm, content_type = "multipart/form-data", description = "One part per camera, each a JPEG or PNG, or a raw frame: Content-Type application/octet-stream; format=NV12; width=1280; height=966 (optionally stride=…)"),
    responses((status = 200, description = "The detections (JSON); with render=bev, the bird's-eye picture (PNG)",
            content((FrameSetResult = "application/json"), (ImageBody = "image/png"))), (status = 400, body = ErrorBody), (status = 404, body = ErrorBody),
        (status = 413, body = ErrorBody), (status = 422, body = ErrorBody), (status = 429, body = ErrorBody),
        (status = 503, body = ErrorBody), (status = 504, body = ErrorBody)))]
pub async fn frames(
    State(svc): State<Arc<Service>>,
    Path(name): Path<String>,
    q: Result<Query<FramesQuery>, QueryRejection>,
    headers: HeaderMap,
    req: Request,
) -> Result<axum::response::Response, ApiError> {
    let fin = Finish {
        svc: &svc,
        model: name.clone(),
        endpoint: "frames",
        t0: Instant::now(),
    };
    let r = async {
        let q = query(q)?;
        let opts = q.options(svc.config.tiles.for_model(&name))?;
        let deadline = deadline(&headers)?;
        if !is_multipart(&headers) {
            return Err(ApiError::new(
                ErrorKind::InvalidRequest,
                "send multipart/form-data with one part per camera (FV, MVL, MVR, RV)",
            ));
        }
        let read = parts(req, svc.config.max_body_bytes);
        let (parts, _room) = receive(&svc, &headers, read).await?;
        let frames: Vec<FrameInput> = parts
            .into_iter()
            .map(|(camera, media_type, bytes)| {
                let raw = raw::layout_of_media_type(&media_type, &camera)?;
                Ok(FrameInput {
                    camera,
                    bytes: bytes.into(),
                    raw,
                })
            })
            .collect::<Result<_, ApiError>>()?;
        if q.render.is_some() && frames.iter().any(|f| f.raw.is_some()) {
            return Err(ApiError::new(
                ErrorKind::InvalidParameter,
                "render=bev draws the camera images: send them as JPEG or PNG parts",
            ));
        }
        // HTTP frames are all in the request.
        let images: Vec<Bytes> = frames
            .iter()
            .filter_map(|f| f.bytes.inline().cloned())
            .collect();
        if q.world.unwrap_or(false) || q.render.is_some() {
            let rig = q.rig.as_deref().unwrap_or("default");
            let r = svc
                .detect_frames_world(&name, frames, opts, deadline, rig)
                .await?;
            match q.render {
                Some(Render::Bev) => bev(&svc, rig, r, images).await,
                None => Ok(Versioned(r.model_version.clone(), r).into_response()),
            }
        } else {
            let r = svc.detect_frames(&name, frames, opts, deadline).await?;
            Ok(Versioned(r.model_version.clone(), r).into_response())
        }
    }
    .await;
    fin.record(&r);
    r
}

/// The bird's-eye PNG of an answered frame set: its images decoded again at tile size (on a
/// blocking thread), drawn around the map.
async fn bev(
    svc: &Arc<Service>,
    rig: &str,
    r: FrameSetResult,
    images: Vec<Bytes>,
) -> Result<axum::response::Response, ApiError> {
    let rig = svc.rig(rig)?;
    let limits = svc.config.image_limits();
    let version = r.model_version.clone();
    let t0 = Instant::now();
    let png = tokio::task::spawn_blocking(move || -> Result<Vec<u8>, ApiError> {
        use crate::engine::bev::{Frame, picture};
        let frames: Vec<Frame<'_>> = r
            .cameras
            .iter()
            .zip(&images)
            .map(|(cam, bytes)| Frame {
                camera: &cam.camera,
                image: bytes,
                detections: &cam.detections,
            })
            .collect();
        let world = r
            .world
            .as_ref()
            .ok_or_else(|| ApiError::internal("a world answer without its world"))?;
        Ok(picture(&rig, &frames, world, limits)?)
    })
    .await
    .map_err(ApiError::internal)??;
    svc.metrics.bev_duration.observe(t0.elapsed().as_secs_f64());
    let mut resp = ([(header::CONTENT_TYPE, "image/png")], png).into_response();
    if let Ok(v) = axum::http::HeaderValue::from_str(&version) {
        resp.headers_mut().insert(MODEL_VERSION, v);
    }
    Ok(resp)
}

/// A rig: its cameras and the car's outline.
#[derive(Serialize, utoipa::ToSchema)]
pub struct RigInfo {
    pub name: String,
    /// Camera names, as frame-set parts name them.
    pub cameras: Vec<String>,
    /// Calibrated image size per camera, [width, height] (other image sizes are scaled).
    pub image_sizes: Vec<[u32; 2]>,
    /// The car's footprint in the vehicle frame (m).
    pub ego: Vec<[f64; 2]>,
}

#[derive(Serialize, utoipa::ToSchema)]
pub struct RigList {
    pub rigs: Vec<RigInfo>,
}

/// The rigs frame sets can name for `world=true`.
#[utoipa::path(get, tag = "fisheyedet", path = "/v1/rigs", responses((status = 200, body = RigList)))]
pub async fn list_rigs(State(svc): State<Arc<Service>>) -> Json<RigList> {
    Json(RigList {
        rigs: svc
            .rigs
            .values()
            .map(|r| RigInfo {
                name: r.name.clone(),
                cameras: r.cameras.iter().map(|c| c.name.clone()).collect(),
                image_sizes: r
                    .cameras
                    .iter()
                    .map(|c| [c.intrinsic.width, c.intrinsic.height])
                    .collect(),
                ego: r.ego.clone(),
            })
            .collect(),
    })
}

#[derive(Serialize, utoipa::ToSchema)]
pub struct Health {
    /// live | stuck | ready | not_ready | shutting_down
    pub status: String,
    pub models: Vec<ModelInfo>,
}

/// Liveness: the process serves HTTP and no inference worker is stuck on one batch longer
/// than `--stuck-worker-s` (503 `stuck` then: restart the process).
#[utoipa::path(get, tag = "fisheyedet", path = "/health/live", responses((status = 200, body = Health), (status = 503, body = Health)))]
pub async fn live(State(svc): State<Arc<Service>>) -> (StatusCode, Json<Health>) {
    if let Some((model, busy)) = svc.stuck() {
        tracing::error!(
            model,
            seconds = busy.as_secs_f64(),
            "an inference worker is stuck"
        );
        let models = svc.model_infos();
        return (
            StatusCode::SERVICE_UNAVAILABLE,
            Json(Health {
                status: "stuck".into(),
                models,
            }),
        );
    }
    (
        StatusCode::OK,
        Json(Health {
            status: "live".into(),
            models: vec![],
        }),
    )
}

/// Readiness: 200 once every loaded model is warm; 503 before, and while shutting down.
#[utoipa::path(get, tag = "fisheyedet", path = "/health/ready", responses((status = 200, body = Health), (status = 503, body = Health)))]
pub async fn ready(State(svc): State<Arc<Service>>) -> (StatusCode, Json<Health>) {
    let models = svc.model_infos();
    let (code, status) = if svc.is_shutting_down() {
        (StatusCode::SERVICE_UNAVAILABLE, "shutting_down")
    } else if svc.ready() {
        (StatusCode::OK, "ready")
    } else {
        (StatusCode::SERVICE_UNAVAILABLE, "not_ready")
    };
    (
        code,
        Json(Health {
            status: status.into(),
            models,
        }),
    )
}

/// Prometheus metrics (text exposition format).
#[utoipa::path(get, tag = "fisheyedet", path = "/metrics", responses((status = 200, content_type = "text/plain", body = String)))]
pub async fn metrics(State(svc): State<Arc<Service>>) -> impl IntoResponse {
    (
        [(header::CONTENT_TYPE, "text/plain; version=0.0.4")],
        svc.metrics.render(),
    )
}

//! The HTTP API (axum): JSON everywhere, errors as `{"error": {"code", "message"}}`.

pub mod admin;
pub mod error;
pub mod guard;
pub mod handlers;
pub mod linger;
pub mod query;
pub mod raw;
pub mod schema;
pub mod serve;
pub mod ui;
pub mod v2;
pub mod v2_shm;

use std::sync::Arc;

use axum::Json;
use axum::Router;
use axum::extract::DefaultBodyLimit;
use axum::response::IntoResponse;
use axum::routing::{get, post};
use tower_http::catch_panic::CatchPanicLayer;
use tower_http::request_id::{MakeRequestUuid, PropagateRequestIdLayer, SetRequestIdLayer};
use tower_http::trace::TraceLayer;
use utoipa::OpenApi;

use crate::engine::contract::Representation;
use crate::engine::detection::{Detection, EllipseParams, MaskFormat, OrientedBox, Segmentation};
use crate::engine::pipeline::Timings;
use crate::geometry::mask::CocoRle;
use crate::server::error::{ApiError, ErrorKind};
use crate::server::http::error::{ErrorBody, ErrorDetail};
use crate::server::http::handlers::{
    DetectResponse, Health, ModelList, detect, frames, get_model, list_models, live, metrics, ready,
};
use crate::server::registry::{ModelInfo, ModelStatus, Rejected};
use crate::server::request_id::{REQUEST_ID, drop_bad_request_id};
use crate::server::service::{CameraResult, FrameSetResult, Service};

#[derive(OpenApi)]
#[openapi(
    info(
        title = "fisheyedet",
        description = "Object detection for surround-view fisheye cameras: FisheyeDetNet graphs (box, oriented box, ellipse, polar polygon) over ONNX Runtime. Coordinates are original-image pixels, x right, y down; angles turn from +x toward +y.",
    ),
    paths(
        handlers::list_models,
        handlers::get_model,
        handlers::detect,
        handlers::frames,
        handlers::list_rigs,
        handlers::live,
        handlers::ready,
        handlers::metrics,
    ),
    components(schemas(
        Detection,
        OrientedBox,
        EllipseParams,
        Segmentation,
        CocoRle,
        MaskFormat,
        DetectResponse,
        FrameSetResult,
        CameraResult,
        Timings,
        Representation,
        ModelStatus,
        ModelInfo,
        Rejected,
        ModelList,
        Health,
        handlers::RigInfo,
        handlers::RigList,
        handlers::Render,
        handlers::RawFormat,
        crate::engine::detection::Ground,
        crate::engine::world::World,
        crate::engine::world::WorldObject,
        crate::engine::world::Occupancy,
        ErrorBody,
        ErrorDetail,
    ))
)]
struct ApiDoc;

/// The OpenAPI 3 document served at `GET /openapi.json`, generated from the handlers and the
/// response types (utoipa), so it cannot drift from the code.
pub fn document() -> utoipa::openapi::OpenApi {
    ApiDoc::openapi()
}

async fn openapi() -> impl IntoResponse {
    Json(document())
}

async fn not_found() -> ApiError {
    ApiError::new(
        ErrorKind::NotFound,
        "no such endpoint (see GET /openapi.json)",
    )
}

pub fn router(svc: Arc<Service>) -> Router {
    let limit = svc.config.max_body_bytes;
    let mut public = Router::new();
    // With an admin port, metrics are served there only.
    if svc.config.ops.admin.is_none() {
        public = public.route("/metrics", get(metrics));
    }
    let cors = guard::cors(&svc.config.ops.cors_origins);
    public
        .route("/v1/models", get(list_models))
        .route("/v1/models/{name}", get(get_model))
        .route("/v1/models/{name}/detect", post(detect))
        .route("/v1/models/{name}/frames", post(frames))
        .route("/v1/rigs", get(handlers::list_rigs))
        .route("/health/live", get(live))
        .route("/health/ready", get(ready))
        .route("/openapi.json", get(openapi))
        .merge(v2::routes())
        .merge(v2_shm::routes())
        .merge(ui::routes())
        .fallback(not_found)
        .layer(DefaultBodyLimit::max(limit))
        // Keys and origins before any handler, even the fallback: no probing without a key.
        .layer(axum::middleware::from_fn_with_state(svc.clone(), guard::check))
        // Around every early refusal: an unread HTTP/2 body is drained so the answer arrives.
        .layer(axum::middleware::from_fn_with_state(svc.clone(), linger::drain_unread))
        // Outside the key check: browsers send pre-flights without credentials.
        .layer(tower::util::option_layer(cors))
        .layer(PropagateRequestIdLayer::new(REQUEST_ID))
        .layer(TraceLayer::new_for_http().make_span_with(|req: &axum::http::Request<_>| {
            let id = req
                .headers()
                .get(&REQUEST_ID)
                .and_then(|v| v.to_str().ok())
                .unwrap_or("-");
            tracing::info_span!("request", request_id = %id, method = %req.method(), path = %req.uri().path())
        }))
        .layer(SetRequestIdLayer::new(REQUEST_ID, MakeRequestUuid))
        .layer(tower::util::MapRequestLayer::new(drop_bad_request_id))
        // The last line: a handler that panics answers 500 `internal`, not a dropped connection.
        .layer(CatchPanicLayer::custom(|_: Box<dyn std::any::Any + Send>| {
            tracing::error!("an HTTP handler panicked");
            ApiError::new(ErrorKind::Internal, "the request failed (logged on the server)")
                .into_response()
        }))
        .with_state(svc)
}

#[cfg(test)]
mod tests {
    use serde_json::Value;

    /// Every `"$ref"` in `v`, wherever it is.
    fn refs<'a>(v: &'a Value, out: &mut Vec<&'a str>) {
        match v {
            Value::Object(m) => {
                for (k, x) in m {
                    match (k.as_str(), x) {
                        ("$ref", Value::String(r)) => out.push(r),
                        _ => refs(x, out),
                    }
                }
            }
            Value::Array(a) => a.iter().for_each(|x| refs(x, out)),
            _ => {}
        }
    }

    #[test]
    fn every_ref_of_the_openapi_document_resolves() {
        let doc = serde_json::to_value(crate::server::http::document()).unwrap();
        let mut found = Vec::new();
        refs(&doc, &mut found);
        assert!(found.len() > 20, "only {} references", found.len());
        let dangling: Vec<_> = found
            .iter()
            .filter(|r| {
                let Some(path) = r.strip_prefix("#/") else {
                    return true; // not a local reference: nothing else is served
                };
                let target = path.split('/').try_fold(&doc, |v, key| v.get(key));
                target.is_none()
            })
            .collect();
        assert!(dangling.is_empty(), "dangling references: {dangling:?}");
        assert!(found.contains(&"#/components/schemas/Render"));
    }
}

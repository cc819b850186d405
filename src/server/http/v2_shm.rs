//! The v2 system shared-memory extension over REST (Triton's routes, as `tritonclient.http`
//! calls them): register, status and unregister regions (`server/shm.rs` holds them).
//!
//! - `POST /v2/systemsharedmemory/region/{name}/register` `{"key": "/frames", "offset": 0,
//!   "byte_size": 1854720}`
//! - `GET /v2/systemsharedmemory/status`, `GET /v2/systemsharedmemory/region/{name}/status`:
//!   `[{"name", "key", "offset", "byte_size"}]`
//! - `POST /v2/systemsharedmemory/region/{name}/unregister`, `POST
//!   /v2/systemsharedmemory/unregister` (all)

use std::sync::Arc;

use axum::extract::rejection::BytesRejection;
use axum::extract::{Path, State};
use axum::routing::{get, post};
use axum::{Json, Router};
use bytes::Bytes;
use serde::Deserialize;
use serde_json::{Value, json};

use crate::server::error::{ApiError, ErrorKind};
use crate::server::http::v2::V2Error;
use crate::server::service::Service;
use crate::server::shm::RegionStatus;

pub fn routes() -> Router<Arc<Service>> {
    Router::new()
        .route("/v2/systemsharedmemory/status", get(status_all))
        .route("/v2/systemsharedmemory/region/{name}/status", get(status))
        .route(
            "/v2/systemsharedmemory/region/{name}/register",
            post(register),
        )
        .route(
            "/v2/systemsharedmemory/region/{name}/unregister",
            post(unregister),
        )
        .route("/v2/systemsharedmemory/unregister", post(unregister_all))
}

#[derive(Deserialize)]
struct Register {
    key: String,
    #[serde(default)]
    offset: u64,
    byte_size: u64,
}

/// The body is JSON whatever its Content-Type (tritonclient sends none).
async fn register(
    State(svc): State<Arc<Service>>,
    Path(name): Path<String>,
    body: Result<Bytes, BytesRejection>,
) -> Result<Json<Value>, V2Error> {
    let body = body.map_err(|e| ApiError::new(ErrorKind::InvalidRequest, e.body_text()))?;
    let r: Register = serde_json::from_slice(&body).map_err(|e| {
        ApiError::new(
            ErrorKind::InvalidRequest,
            format!("a register request is {{\"key\", \"offset\", \"byte_size\"}}: {e}"),
        )
    })?;
    svc.shm.register(&name, &r.key, r.offset, r.byte_size)?;
    Ok(Json(json!({})))
}

async fn status_all(State(svc): State<Arc<Service>>) -> Result<Json<Vec<RegionStatus>>, V2Error> {
    Ok(Json(svc.shm.status("")?))
}

async fn status(
    State(svc): State<Arc<Service>>,
    Path(name): Path<String>,
) -> Result<Json<Vec<RegionStatus>>, V2Error> {
    Ok(Json(svc.shm.status(&name)?))
}

async fn unregister(State(svc): State<Arc<Service>>, Path(name): Path<String>) -> Json<Value> {
    svc.shm.unregister(&name);
    Json(json!({}))
}

async fn unregister_all(State(svc): State<Arc<Service>>) -> Json<Value> {
    svc.shm.unregister("");
    Json(json!({}))
}

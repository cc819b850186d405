//! The admin port (`--admin`, off by default): what operators and Prometheus call, kept off
//! the public port. No key and no TLS: bind it to loopback or a cluster-internal address.
//!
//! - `GET /metrics`: the Prometheus text exposition (then absent from the public port);
//! - `POST /admin/reload`: reads the models folder again and answers what it did, once the
//!   new versions are warm (or failed) ([`crate::server::reload`]);
//! - `GET /admin/models`: each model's state, version, file and frames in flight.

use std::sync::Arc;

use axum::extract::State;
use axum::routing::{get, post};
use axum::{Json, Router};
use serde::Serialize;

use crate::server::error::{ApiError, ErrorKind};
use crate::server::http::handlers::metrics;
use crate::server::registry::ModelInfo;
use crate::server::reload::Report;
use crate::server::service::Service;

#[derive(Serialize)]
struct AdminModel {
    #[serde(flatten)]
    info: ModelInfo,
    /// The graph file of the serving version.
    path: String,
    /// Frames admitted and not yet answered.
    in_flight: usize,
}

async fn models(State(svc): State<Arc<Service>>) -> Json<Vec<AdminModel>> {
    Json(
        svc.models()
            .iter()
            .map(|m| AdminModel {
                info: m.info(&svc.config.tiles),
                path: m.current().path.display().to_string(),
                in_flight: svc.in_flight(&m.name),
            })
            .collect(),
    )
}

async fn reload(State(svc): State<Arc<Service>>) -> Result<Json<Report>, ApiError> {
    let report = svc
        .reload()
        .await
        .map_err(|e| ApiError::new(ErrorKind::ReloadFailed, e))?;
    tracing::info!(report = ?report.models, "reload by the admin port");
    Ok(Json(report))
}

pub fn router(svc: Arc<Service>) -> Router {
    Router::new()
        .route("/metrics", get(metrics))
        .route("/admin/reload", post(reload))
        .route("/admin/models", get(models))
        .with_state(svc)
}

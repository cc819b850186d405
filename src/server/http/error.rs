//! Errors over HTTP: the status from the error table, the body `{"error": {"code", "message"}}`,
//! and `Retry-After` where retrying helps.

use axum::Json;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};
use serde::Serialize;

use crate::server::error::{ApiError, ErrorKind};

/// `{"error": {"code": "…", "message": "…"}}`
#[derive(Serialize, utoipa::ToSchema)]
#[schema(example = json!({"error": {"code": "queue_full", "message": "model \"polygon24\" has 64 frames in flight (limit 64); retry later"}}))]
pub struct ErrorBody {
    pub error: ErrorDetail,
}

#[derive(Serialize, utoipa::ToSchema)]
pub struct ErrorDetail {
    /// Stable: not_found, model_not_found, model_not_ready, invalid_image, image_too_large,
    /// payload_too_large, response_too_large, invalid_parameter, invalid_request, queue_full,
    /// request_timeout, deadline_exceeded, shutting_down, internal.
    pub code: String,
    pub message: String,
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let status = status_of(self.kind);
        let mut resp = (
            status,
            Json(ErrorBody {
                error: ErrorDetail {
                    code: self.code().to_string(),
                    message: self.message,
                },
            }),
        )
            .into_response();
        if self.kind == ErrorKind::QueueFull || self.kind == ErrorKind::ShuttingDown {
            resp.headers_mut()
                .insert(header::RETRY_AFTER, HeaderValue::from_static("1"));
        }
        resp
    }
}

/// The HTTP status of an error kind (the table is [`ErrorKind::http_status`]).
pub fn status_of(kind: ErrorKind) -> StatusCode {
    StatusCode::from_u16(kind.http_status()).unwrap_or(StatusCode::INTERNAL_SERVER_ERROR)
}

/// A body that could not be read: over the limit (the rejection's own 413) or malformed.
pub fn body_error(status: StatusCode, text: String, limit: usize) -> ApiError {
    if status == StatusCode::PAYLOAD_TOO_LARGE {
        ApiError::new(
            ErrorKind::PayloadTooLarge,
            format!("the request body is over the {limit}-byte limit"),
        )
    } else {
        ApiError::new(
            ErrorKind::InvalidRequest,
            format!("could not read the request body: {text}"),
        )
    }
}

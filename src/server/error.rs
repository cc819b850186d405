//! The one table of error kinds the service returns, mapped once to HTTP and once to gRPC.
//! Each has a stable `code` string that clients can match on; the message says what was wrong.

use axum::http::StatusCode;

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    NotFound,
    ModelNotFound,
    ModelNotReady,
    InvalidImage,
    ImageTooLarge,
    PayloadTooLarge,
    InvalidParameter,
    InvalidRequest,
    QueueFull,
    DeadlineExceeded,
    ShuttingDown,
    Internal,
}

impl ErrorKind {
    pub fn code(self) -> &'static str {
        match self {
            ErrorKind::NotFound => "not_found",
            ErrorKind::ModelNotFound => "model_not_found",
            ErrorKind::ModelNotReady => "model_not_ready",
            ErrorKind::InvalidImage => "invalid_image",
            ErrorKind::ImageTooLarge => "image_too_large",
            ErrorKind::PayloadTooLarge => "payload_too_large",
            ErrorKind::InvalidParameter => "invalid_parameter",
            ErrorKind::InvalidRequest => "invalid_request",
            ErrorKind::QueueFull => "queue_full",
            ErrorKind::DeadlineExceeded => "deadline_exceeded",
            ErrorKind::ShuttingDown => "shutting_down",
            ErrorKind::Internal => "internal",
        }
    }

    pub fn http_status(self) -> StatusCode {
        match self {
            ErrorKind::NotFound | ErrorKind::ModelNotFound => StatusCode::NOT_FOUND,
            ErrorKind::ModelNotReady | ErrorKind::ShuttingDown => StatusCode::SERVICE_UNAVAILABLE,
            ErrorKind::InvalidImage => StatusCode::UNPROCESSABLE_ENTITY,
            ErrorKind::ImageTooLarge | ErrorKind::PayloadTooLarge => StatusCode::PAYLOAD_TOO_LARGE,
            ErrorKind::InvalidParameter | ErrorKind::InvalidRequest => StatusCode::BAD_REQUEST,
            ErrorKind::QueueFull => StatusCode::TOO_MANY_REQUESTS,
            ErrorKind::DeadlineExceeded => StatusCode::GATEWAY_TIMEOUT,
            ErrorKind::Internal => StatusCode::INTERNAL_SERVER_ERROR,
        }
    }

    /// The gRPC status code (as tonic's `Code` number, so this module needs no tonic types).
    pub fn grpc_code(self) -> i32 {
        match self {
            ErrorKind::NotFound | ErrorKind::ModelNotFound => 5, // NOT_FOUND
            ErrorKind::ModelNotReady | ErrorKind::ShuttingDown => 14, // UNAVAILABLE
            ErrorKind::InvalidImage | ErrorKind::InvalidParameter | ErrorKind::InvalidRequest => 3, // INVALID_ARGUMENT
            ErrorKind::ImageTooLarge | ErrorKind::PayloadTooLarge | ErrorKind::QueueFull => 8, // RESOURCE_EXHAUSTED
            ErrorKind::DeadlineExceeded => 4, // DEADLINE_EXCEEDED
            ErrorKind::Internal => 13,        // INTERNAL
        }
    }
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ApiError {
    pub kind: ErrorKind,
    pub message: String,
}

impl ApiError {
    pub fn new(kind: ErrorKind, message: impl Into<String>) -> Self {
        ApiError {
            kind,
            message: message.into(),
        }
    }

    /// An internal failure: the details are logged here, once; the client gets a generic message.
    pub fn internal(detail: impl std::fmt::Display) -> Self {
        tracing::error!(error = %detail, "internal error");
        ApiError::new(ErrorKind::Internal, "internal error (logged on the server)")
    }

    pub fn code(&self) -> &'static str {
        self.kind.code()
    }
}

impl std::fmt::Display for ApiError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.kind.code(), self.message)
    }
}

impl std::error::Error for ApiError {}

impl From<crate::Error> for ApiError {
    fn from(e: crate::Error) -> Self {
        use crate::Error;
        match e {
            Error::InvalidImage(m) => ApiError::new(ErrorKind::InvalidImage, m),
            e @ Error::ImageTooLarge { .. } => {
                ApiError::new(ErrorKind::ImageTooLarge, e.to_string())
            }
            Error::InvalidParameter(m) => ApiError::new(ErrorKind::InvalidParameter, m),
            other => ApiError::internal(other),
        }
    }
}

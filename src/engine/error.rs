//! One table of error kinds for the whole crate. Each kind has a stable machine-readable
//! code; the HTTP and gRPC layers map these codes once (see the service issue).

use std::path::PathBuf;

pub type Result<T, E = Error> = std::result::Result<T, E>;

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// The ONNX Runtime shared library could not be found or loaded.
    #[error("{0}")]
    Runtime(String),
    /// A model file that does not follow the fisheyedet ONNX contract (models/README.md).
    /// `reason` is this crate's own words (no paths); `detail`, where there is one, is ONNX
    /// Runtime's text, which may name files.
    #[error("model {path}: {reason}{}", detail.as_ref().map(|d| format!(": {d}")).unwrap_or_default())]
    InvalidModel {
        path: PathBuf,
        reason: String,
        detail: Option<String>,
    },
    /// Bytes that are not a JPEG or PNG image, or a truncated/corrupt one.
    #[error("{0}")]
    InvalidImage(String),
    /// An image whose header declares more pixels than allowed (refused before decoding).
    #[error("image is {width}x{height} ({} pixels), over the limit of {max_pixels} pixels", *width as u64 * *height as u64)]
    ImageTooLarge {
        width: u32,
        height: u32,
        max_pixels: u64,
    },
    /// An image whose header declares a side longer than allowed (refused before decoding).
    #[error("image is {width}x{height}, a side over the limit of {max_side} pixels")]
    ImageSideTooLong {
        width: u32,
        height: u32,
        max_side: u32,
    },
    /// A request whose answer would exceed a limit on work or size (e.g. mask columns).
    #[error("{0}")]
    ResponseTooLarge(String),
    /// An option value outside its allowed range.
    #[error("{0}")]
    InvalidParameter(String),
    /// ONNX Runtime failed while running a model, or its outputs broke the contract.
    #[error("inference failed: {0}")]
    Inference(String),
}

impl Error {
    /// The stable error code clients can match on.
    pub fn code(&self) -> &'static str {
        match self {
            Error::Runtime(_) => "runtime_unavailable",
            Error::InvalidModel { .. } => "invalid_model",
            Error::InvalidImage(_) => "invalid_image",
            Error::ImageTooLarge { .. } | Error::ImageSideTooLong { .. } => "image_too_large",
            Error::InvalidParameter(_) => "invalid_parameter",
            Error::ResponseTooLarge(_) => "response_too_large",
            Error::Inference(_) => "inference_failed",
        }
    }

    pub(crate) fn invalid_model(path: impl Into<PathBuf>, reason: impl Into<String>) -> Self {
        Error::InvalidModel {
            path: path.into(),
            reason: reason.into(),
            detail: None,
        }
    }

    /// What a client may be shown: the crate's own words, without file paths or ONNX
    /// Runtime's text (those go to the server log with [`std::fmt::Display`]).
    pub fn public_reason(&self) -> String {
        match self {
            Error::Runtime(_) => "ONNX Runtime is not available on the server".into(),
            Error::InvalidModel { reason, .. } => reason.clone(),
            Error::Inference(_) => "a run of the graph failed (see the server log)".into(),
            other => other.to_string(),
        }
    }
}

impl From<ort::Error> for Error {
    fn from(e: ort::Error) -> Self {
        Error::Inference(e.to_string())
    }
}

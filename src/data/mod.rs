//! Data around the engine: instance [`dataset`]s in COCO form, the [`woodscape`] import and
//! the [`synth`]etic surround-view scenes (the fisheye camera model they use is
//! [`crate::geometry::camera`]).

pub mod coco;
pub mod dataset;
pub mod synth;
pub mod woodscape;

use std::path::PathBuf;

/// What is wrong with a dataset, a calibration, a WoodScape folder or a predictions file:
/// the message names the file or item and the problem.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    #[error("{}: {source}", path.display())]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error(transparent)]
    Rle(#[from] crate::geometry::mask::InvalidRle),
    #[error("{0}")]
    Invalid(String),
}

impl From<String> for DataError {
    fn from(m: String) -> Self {
        DataError::Invalid(m)
    }
}

impl From<crate::geometry::camera::CameraError> for DataError {
    fn from(e: crate::geometry::camera::CameraError) -> Self {
        DataError::Invalid(e.0)
    }
}

impl From<&str> for DataError {
    fn from(m: &str) -> Self {
        DataError::Invalid(m.to_string())
    }
}

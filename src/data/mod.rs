//! Data around the engine: the WoodScape fisheye [`camera`] model, instance [`dataset`]s in
//! COCO form, the [`woodscape`] import and the [`synth`]etic surround-view scenes.

pub mod camera;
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

impl From<&str> for DataError {
    fn from(m: &str) -> Self {
        DataError::Invalid(m.to_string())
    }
}

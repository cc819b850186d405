//! COCO files as typed structs: a dataset's `annotations.json` (what `synth`, the WoodScape
//! import and [`crate::data::dataset::Dataset::to_coco`] write, and what the evaluation reads)
//! and results files (predictions). Fields this project does not use are ignored when reading,
//! so real COCO files load; fisheyedet's own fields are optional.

use serde::{Deserialize, Serialize};
use serde_json::Number;

use crate::geometry::mask::CocoRle;

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CocoFile {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub info: Option<CocoInfo>,
    pub images: Vec<CocoImage>,
    pub annotations: Vec<CocoAnnotation>,
    pub categories: Vec<CocoCategory>,
}

/// How a dataset was made (synth fills it).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CocoInfo {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub description: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scenes: Option<u64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generator: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoCategory {
    pub id: u64,
    pub name: String,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoImage {
    pub id: u64,
    /// Relative to the dataset folder, or absolute.
    pub file_name: String,
    pub width: u32,
    pub height: u32,
    /// FV, MVL, MVR or RV when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera: Option<String>,
    /// The synthetic scene the frame shows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene: Option<u64>,
    /// The 16-bit instance-id PNG (synth).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mask_file: Option<String>,
    /// The camera's WoodScape calibration, relative to the dataset folder.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub calibration_file: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoAnnotation {
    pub id: u64,
    pub image_id: u64,
    pub category_id: u64,
    pub segmentation: CocoSegmentation,
    #[serde(default)]
    pub iscrowd: u8,
    /// Pixels (an integer when written here; COCO files may have fractions).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub area: Option<Number>,
    /// [x, y, w, h] (integers when written here, from the mask's pixels).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bbox: Option<[Number; 4]>,
    /// The instance id in the synth mask PNG.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub object_id: Option<u16>,
    /// The object's 3D box in the vehicle frame (synth).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose: Option<Pose>,
}

/// A 3D box on the ground: centre (m, ISO 8855 vehicle frame), length/width/height, yaw.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub centre: [f64; 3],
    pub size: [f64; 3],
    pub yaw_deg: f64,
}

/// A COCO `segmentation`: RLE (compressed string or run list) or polygons [[x1, y1, …], …].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum CocoSegmentation {
    Rle { size: [u32; 2], counts: RleCounts },
    Polygons(Vec<Vec<f64>>),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum RleCounts {
    /// pycocotools' compressed string.
    Compressed(String),
    /// Run lengths, zeros first, column-major.
    Runs(Vec<u32>),
}

impl From<CocoRle> for CocoSegmentation {
    fn from(r: CocoRle) -> Self {
        CocoSegmentation::Rle {
            size: r.size,
            counts: RleCounts::Compressed(r.counts),
        }
    }
}

/// One entry of a COCO results file, with fisheyedet's optional shape fields that give the
/// representation (without them it is the box).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoResult {
    pub image_id: u64,
    pub category_id: u64,
    pub score: f32,
    /// [x, y, w, h] (a list, so that a wrong length is reported as such).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bbox: Option<Vec<f64>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub segmentation: Option<CocoSegmentation>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub polygon: Option<Vec<[f64; 2]>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ellipse: Option<ResultEllipse>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub oriented_box: Option<ResultOrientedBox>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ResultEllipse {
    pub cx: f64,
    pub cy: f64,
    pub a: f64,
    pub b: f64,
    pub angle_deg: f64,
}

/// Either the four corners, or centre, size and angle.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ResultOrientedBox {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub corners: Option<Vec<[f64; 2]>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cx: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cy: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub w: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub h: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub angle_deg: Option<f64>,
}

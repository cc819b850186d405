//! COCO files as typed structs: a dataset's `annotations.json` (what `synth`, the WoodScape
//! import and [`crate::data::dataset::Dataset::to_coco`] write, and what the evaluation reads)
//! (results files are eval's: `eval/predictions.rs`). Fields this project does not use are ignored when reading,
//! so real COCO files load; fisheyedet's own fields are optional.

use serde::{Deserialize, Serialize};
use serde_json::Number;
use serde_with::skip_serializing_none;

use crate::geometry::mask::CocoRle;

/// A dataset's `annotations.json`.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CocoFile {
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub info: Option<CocoInfo>,
    pub images: Vec<CocoImage>,
    /// One instance each: its mask, class and (synth) 3D pose.
    pub annotations: Vec<CocoAnnotation>,
    pub categories: Vec<CocoCategory>,
}

/// How a dataset was made (synth fills it).
#[skip_serializing_none]
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CocoInfo {
    pub description: Option<String>,
    /// `synth --seed` and `--scenes`: the same pair gives the same dataset.
    pub seed: Option<u64>,
    pub scenes: Option<u64>,
    /// The program and version that wrote the file.
    pub generator: Option<String>,
    /// `synth --scenario` (street, parking).
    pub scenario: Option<String>,
    /// The free parking slot of each scene (`--scenario parking`).
    pub slots: Option<Vec<CocoSlot>>,
    /// `synth --style`: the looks the scenes were drawn from (absent: classic).
    pub styles: Option<Vec<String>>,
    /// `synth --people detailed` (absent: the simple figures).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub people: Option<String>,
    /// `synth --scenario sequence`: each sequence's frames and the ego car's motion.
    pub sequences: Option<Vec<CocoSequence>>,
}

/// One sequence of `synth --scenario sequence`: scenes `first_scene ..` `first_scene + frames`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoSequence {
    pub sequence: u64,
    pub first_scene: u64,
    pub frames: u64,
    pub fps: f64,
    /// The ego car's speed (m/s, forward) and yaw rate (rad/s, left positive), held.
    pub ego_speed_mps: f64,
    pub ego_yaw_rate_rps: f64,
}

/// A free parking slot on the ground (vehicle frame, m).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoSlot {
    pub scene: u64,
    pub corners: [[f64; 2]; 4],
    pub width_m: f64,
    pub distance_m: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoCategory {
    pub id: u64,
    pub name: String,
}

#[skip_serializing_none]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoImage {
    pub id: u64,
    /// Relative to the dataset folder, or absolute.
    pub file_name: String,
    pub width: u32,
    pub height: u32,
    /// FV, MVL, MVR or RV when known.
    pub camera: Option<String>,
    /// The synthetic scene the frame shows.
    pub scene: Option<u64>,
    /// `synth --scenario sequence`: the sequence the scene belongs to, its time (ns from the
    /// sequence's start) and the ego car's pose then in the sequence's ground frame (the
    /// vehicle frame of its first set): x, y (m), yaw (rad).
    pub sequence: Option<u64>,
    pub timestamp_ns: Option<i64>,
    pub ego_pose: Option<[f64; 3]>,
    /// The 16-bit instance-id PNG (synth).
    pub mask_file: Option<String>,
    /// The camera's WoodScape calibration, relative to the dataset folder.
    pub calibration_file: Option<String>,
}

#[skip_serializing_none]
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CocoAnnotation {
    pub id: u64,
    pub image_id: u64,
    pub category_id: u64,
    pub segmentation: CocoSegmentation,
    #[serde(default)]
    pub iscrowd: u8,
    /// Pixels (an integer when written here; COCO files may have fractions).
    pub area: Option<Number>,
    /// [x, y, w, h] (integers when written here, from the mask's pixels).
    pub bbox: Option<[Number; 4]>,
    /// The instance id in the synth mask PNG.
    pub object_id: Option<u16>,
    /// The object's 3D box in the vehicle frame (synth).
    pub pose: Option<Pose>,
    /// `synth --scenario sequence`: the object's identity over its sequence (unique in the
    /// dataset) and its velocity over the ground in the vehicle frame's axes (m/s).
    pub track_id: Option<u64>,
    pub velocity: Option<[f64; 2]>,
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

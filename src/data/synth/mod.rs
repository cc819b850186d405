//! `fisheyedet synth`: surround-view fisheye scenes with exact ground truth.
//!
//! Each scene is a ground plane with lane and parking markings, the ego car, and vehicles
//! (body + cabin boxes, any yaw) and pedestrians (a body cylinder and a head sphere) placed
//! 0.5–20 m around the ego car. All four cameras of [`crate::geometry::camera::default_rig`] see it at the
//! same instant. Every pixel's ray is cast through the exact fisheye model, so occlusion and
//! masks are exact: the instance mask is the id of the first object each ray hits.
//!
//! Per scene and camera it writes the image and a 16-bit instance-id PNG; for the whole set one
//! COCO JSON (images with camera and scene, annotations with RLE masks, boxes, areas and each
//! object's 3D pose in the vehicle frame) and the four calibration files in WoodScape format.
//!
//! [`scene`] places the objects, [`render`] casts every pixel's ray through the camera model,
//! [`write`] renders a whole dataset to disk.

pub mod look;
pub mod material;
pub mod parking;
pub mod render;
pub mod scene;
pub mod sequence;
pub mod street;
pub mod write;

pub use look::Style;
pub use parking::{ParkingSlot, parking_scene};
pub use render::{rays, render, rig};
pub use scene::{Category, Object, scene_objects};
pub use street::People;
pub use write::{OutFormat, Scenario, SynthOptions, synthesize};

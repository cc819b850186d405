//! Plane geometry of the four representations, in pixels: [`shape`] (the shapes and their
//! transforms), [`clip`] (exact polygon intersection), [`iou`] (exact IoU and the bounds NMS
//! decides from) and [`mask`] (rasteriser and COCO RLE). Imports nothing else of the crate.

pub mod camera;
pub mod clip;
pub mod ground;
pub mod iou;
pub mod mask;
pub mod outline;
pub mod shape;

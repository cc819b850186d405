//! Detections as clients see them: original-image pixels, the representation's own
//! parameters, and optionally an instance mask.

use serde::{Deserialize, Serialize};

use crate::engine::contract::ModelSpec;
use crate::engine::decode::Candidate;
use crate::geometry::mask::{CocoRle, rasterize};
use crate::geometry::shape::{Shape, Transform, signed_area};

/// How (and whether) to attach an instance mask to each detection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MaskFormat {
    /// No mask.
    #[default]
    None,
    /// COCO compressed RLE of the shape rasterised at the original resolution.
    Rle,
    /// The shape's outline as a COCO polygon ([[x1, y1, x2, y2, …]]).
    Polygon,
}

impl MaskFormat {
    pub const ALL: [MaskFormat; 3] = [MaskFormat::None, MaskFormat::Rle, MaskFormat::Polygon];

    /// The name requests and the CLI use.
    pub fn as_str(self) -> &'static str {
        match self {
            MaskFormat::None => "none",
            MaskFormat::Rle => "rle",
            MaskFormat::Polygon => "polygon",
        }
    }
}

/// An oriented box in original-image pixels. `corners` are exact; `w` is the length of the
/// first side (corner 0 → 1), `angle_deg` its direction, `h` = area / w. Under a letterbox
/// resize the corners form a rectangle and (cx, cy, w, h, angle) describe it exactly; under an
/// anisotropic stretch the model's rectangle maps to a parallelogram, which the corners give.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OrientedBox {
    pub cx: f64,
    pub cy: f64,
    pub w: f64,
    pub h: f64,
    pub angle_deg: f64,
    pub corners: [[f64; 2]; 4],
}

/// An ellipse in original-image pixels: semi-axis `a` along `angle_deg`, `b` across it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EllipseParams {
    pub cx: f64,
    pub cy: f64,
    pub a: f64,
    pub b: f64,
    pub angle_deg: f64,
}

/// A COCO `segmentation`: RLE or polygons.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Segmentation {
    Rle(CocoRle),
    Polygon(Vec<Vec<f64>>),
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    pub class: String,
    pub class_id: usize,
    pub score: f32,
    /// Axis-aligned envelope of the shape [x1, y1, x2, y2], clipped to the image.
    pub bbox: [f64; 4],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub oriented_box: Option<OrientedBox>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ellipse: Option<EllipseParams>,
    /// Polygon vertices [[x, y], …], one per ray in ray order.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub polygon: Option<Vec<[f64; 2]>>,
    /// Instance mask (COCO `segmentation`), when asked for.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub segmentation: Option<Segmentation>,
    /// Where it meets the ground (vehicle frame, m), when a frame set asks for `world`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ground: Option<Ground>,
}

impl Detection {
    /// The detection's own shape in image pixels (its representation's parameters; the box
    /// for box models). Polygons and oriented boxes are exact; the ellipse is rebuilt from its
    /// rounded parameters.
    pub fn shape(&self) -> Shape {
        if let Some(p) = &self.polygon {
            Shape::Polygon(p.clone())
        } else if let Some(o) = &self.oriented_box {
            Shape::Quad(o.corners)
        } else if let Some(e) = &self.ellipse {
            Shape::Ellipse {
                cx: e.cx,
                cy: e.cy,
                a: e.a,
                b: e.b,
                angle: e.angle_deg.to_radians(),
            }
        } else {
            let [x1, y1, x2, y2] = self.bbox;
            Shape::Box { x1, y1, x2, y2 }
        }
    }
}

/// Output coordinates are rounded to 1/1000 pixel: well below any model's precision, and it
/// keeps the JSON short and stable.
pub(crate) fn r3(v: f64) -> f64 {
    (v * 1000.0).round() / 1000.0
}

pub(crate) fn r3p(p: [f64; 2]) -> [f64; 2] {
    [r3(p[0]), r3(p[1])]
}

/// Turns a kept candidate (model-input pixels) into a detection in the original image of
/// `width`×`height`, mapping the shape through `to_original`.
pub fn to_detection(
    spec: &ModelSpec,
    cand: &Candidate,
    to_original: &Transform,
    width: u32,
    height: u32,
    masks: MaskFormat,
) -> Detection {
    let shape = cand.shape.transformed(to_original);
    let env = shape.envelope();
    let (w, h) = (width as f64, height as f64);
    let bbox = [
        r3(env[0].clamp(0.0, w)),
        r3(env[1].clamp(0.0, h)),
        r3(env[2].clamp(0.0, w)),
        r3(env[3].clamp(0.0, h)),
    ];
    let mut det = Detection {
        class: spec.classes.get(cand.class_id).cloned().unwrap_or_default(),
        class_id: cand.class_id,
        score: cand.score,
        bbox,
        oriented_box: None,
        ellipse: None,
        polygon: None,
        segmentation: None,
        ground: None,
    };
    match &shape {
        Shape::Box { .. } => {}
        Shape::Quad(c) => {
            let (ux, uy) = (c[1][0] - c[0][0], c[1][1] - c[0][1]);
            let side = ux.hypot(uy);
            let area = signed_area(c).abs();
            det.oriented_box = Some(OrientedBox {
                cx: r3((c[0][0] + c[1][0] + c[2][0] + c[3][0]) / 4.0),
                cy: r3((c[0][1] + c[1][1] + c[2][1] + c[3][1]) / 4.0),
                w: r3(side),
                h: r3(if side > 0.0 { area / side } else { 0.0 }),
                angle_deg: r3(uy.atan2(ux).to_degrees()),
                corners: c.map(r3p),
            });
        }
        Shape::Ellipse {
            cx,
            cy,
            a,
            b,
            angle,
        } => {
            det.ellipse = Some(EllipseParams {
                cx: r3(*cx),
                cy: r3(*cy),
                a: r3(*a),
                b: r3(*b),
                angle_deg: r3(crate::geometry::shape::wrap_angle(*angle).to_degrees()),
            });
        }
        Shape::Polygon(p) => det.polygon = Some(p.iter().map(|v| r3p(*v)).collect()),
    }
    det.segmentation = match masks {
        MaskFormat::None => None,
        MaskFormat::Rle => Some(Segmentation::Rle(
            rasterize(&shape.outline(), width, height).to_coco(),
        )),
        MaskFormat::Polygon => Some(Segmentation::Polygon(vec![
            shape.outline().iter().flat_map(|p| r3p(*p)).collect(),
        ])),
    };
    det
}

/// A detection's ground footprint, as answered (vehicle frame, metres).
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct Ground {
    pub contact: [f64; 2],
    pub distance_m: f64,
    pub bearing_deg: f64,
    pub outline: Vec<[f64; 2]>,
}

impl From<&crate::geometry::ground::Footprint> for Ground {
    fn from(f: &crate::geometry::ground::Footprint) -> Ground {
        Ground {
            contact: r3p(f.contact),
            distance_m: r3(f.distance_m),
            bearing_deg: r3(f.bearing_deg),
            outline: f.outline.iter().copied().map(r3p).collect(),
        }
    }
}

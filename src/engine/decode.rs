//! Raw head tensors → candidate detections, for all four representations.
//!
//! Per head (stride s), anchor a (aw, ah) and cell (gx, gy), with the channels of that anchor
//! tx, ty, tw, th, to, class logits c₀…c_{C−1}, extra channels e₀…e_{K−1}:
//!
//! - centre x = (σ(tx) + gx)·s, y = (σ(ty) + gy)·s; size w = aw·e^tw, h = ah·e^th
//!   (model-input pixels);
//! - score = σ(to) · softmax(c)_best, the best class only;
//! - oriented box / ellipse: angle = π·tanh(e₀) (−1…1 ↔ −180°…180°, the paper's
//!   normalisation), turning from +x towards +y; the box has side w along the angle, h across;
//!   the ellipse has semi-axes w/2 along the angle and h/2 across;
//! - polygon: R rays, ray k at 2πk/R from +x towards +y, radius r_k = e^{e_k}·√(aw·ah)/2,
//!   vertex (x + r_k cos, y + r_k sin).
//!
//! Cells whose objectness logit is below logit(score_threshold) are skipped before any
//! exponential is taken (score ≤ σ(to)), which is what keeps decoding cheap.

use std::f64::consts::PI;

use crate::engine::contract::{ModelSpec, Representation};
use crate::geometry::shape::{Shape, polar_polygon, rotated_rect_corners};

/// One head's output for one image: [channels, h, w] row-major.
#[derive(Debug, Clone, Copy)]
pub struct HeadView<'a> {
    pub data: &'a [f32],
    pub height: usize,
    pub width: usize,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    pub class_id: usize,
    pub score: f32,
    /// The shape in model-input pixels.
    pub shape: Shape,
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// logit(p): objectness logits below this cannot reach score p.
fn logit(p: f32) -> f32 {
    if p <= 0.0 {
        f32::NEG_INFINITY
    } else if p >= 1.0 {
        f32::INFINITY
    } else {
        (p / (1.0 - p)).ln()
    }
}

/// Decodes every head of one image into candidates with score ≥ `score_threshold`.
/// Heads must match `spec` (checked when the model was loaded and after each run).
pub fn decode(spec: &ModelSpec, heads: &[HeadView<'_>], score_threshold: f32) -> Vec<Candidate> {
    let mut out = Vec::new();
    let cpa = spec.channels_per_anchor();
    let nc = spec.num_classes();
    let k = spec.extra_channels();
    let obj_min = logit(score_threshold);
    let mut radii: Vec<f64> = Vec::with_capacity(k);
    for (head, (view, anchors)) in heads.iter().zip(&spec.anchors).enumerate() {
        let stride = spec.strides[head] as f32;
        let plane = view.height * view.width;
        for (a, anchor) in anchors.iter().enumerate() {
            let base = a * cpa * plane;
            let ch = |c: usize, idx: usize| view.data[base + c * plane + idx];
            let obj_plane = &view.data[base + 4 * plane..base + 5 * plane];
            for (idx, &to) in obj_plane.iter().enumerate() {
                // Also skips NaN (a NaN is not >= anything).
                if to.partial_cmp(&obj_min).is_none_or(|o| o.is_lt()) {
                    continue;
                }
                let (best, best_logit) =
                    (0..nc)
                        .map(|c| (c, ch(5 + c, idx)))
                        .fold(
                            (0, f32::NEG_INFINITY),
                            |acc, x| if x.1 > acc.1 { x } else { acc },
                        );
                let denom: f32 = (0..nc).map(|c| (ch(5 + c, idx) - best_logit).exp()).sum();
                let score = sigmoid(to) / denom;
                if score
                    .partial_cmp(&score_threshold)
                    .is_none_or(|o| o.is_lt())
                {
                    continue;
                }
                let (gy, gx) = (idx / view.width, idx % view.width);
                let x = ((sigmoid(ch(0, idx)) + gx as f32) * stride) as f64;
                let y = ((sigmoid(ch(1, idx)) + gy as f32) * stride) as f64;
                let w = anchor[0] as f64 * (ch(2, idx) as f64).exp();
                let h = anchor[1] as f64 * (ch(3, idx) as f64).exp();
                let extra = |e: usize| ch(5 + nc + e, idx) as f64;
                let shape = match spec.representation {
                    Representation::Box => Shape::Box {
                        x1: x - w / 2.0,
                        y1: y - h / 2.0,
                        x2: x + w / 2.0,
                        y2: y + h / 2.0,
                    },
                    Representation::OrientedBox => {
                        Shape::Quad(rotated_rect_corners(x, y, w, h, PI * extra(0).tanh()))
                    }
                    Representation::Ellipse => Shape::Ellipse {
                        cx: x,
                        cy: y,
                        a: w / 2.0,
                        b: h / 2.0,
                        angle: PI * extra(0).tanh(),
                    },
                    Representation::Polygon => {
                        let unit = (anchor[0] as f64 * anchor[1] as f64).sqrt() / 2.0;
                        radii.clear();
                        radii.extend((0..k).map(|e| extra(e).exp() * unit));
                        Shape::Polygon(polar_polygon(x, y, radii.iter().copied()))
                    }
                };
                if shape.is_finite() {
                    out.push(Candidate {
                        class_id: best,
                        score,
                        shape,
                    });
                }
            }
        }
    }
    out
}

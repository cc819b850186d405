//! The four FisheyeDetNet shapes, in one pixel frame (x right, y down).
//!
//! Angles are in radians and turn from +x towards +y, i.e. clockwise as seen on screen.
//! Every shape has an outline with positive shoelace area in this frame; ellipses are
//! polygonised with [`ELLIPSE_VERTICES`] vertices placed on the ellipse.

use std::f64::consts::PI;

/// Vertices of an ellipse's polygonisation. The inscribed 128-gon has
/// (N / 2π)·sin(2π / N) = 0.9995985 of the ellipse's area, so each ellipse loses at most
/// δ = 4.02e-4 of its area, its boundary is within a·(1 − cos(π/N)) = 3.02e-4·a of the true
/// one, and an IoU between two polygonised ellipses is within 2δ/(1 − 2δ) = 8.1e-4 of the IoU
/// of the true ellipses.
pub const ELLIPSE_VERTICES: usize = 128;

pub type Point = [f64; 2];

/// (cos, sin) of 2πk/N for the ellipse polygonisation, computed once: NMS polygonises every
/// ellipse candidate, and 128 `sin_cos` calls each were a quarter of its time.
fn unit_circle() -> &'static [[f64; 2]; ELLIPSE_VERTICES] {
    static TABLE: std::sync::OnceLock<[[f64; 2]; ELLIPSE_VERTICES]> = std::sync::OnceLock::new();
    TABLE.get_or_init(|| {
        std::array::from_fn(|k| {
            let (s, c) = (2.0 * PI * k as f64 / ELLIPSE_VERTICES as f64).sin_cos();
            [c, s]
        })
    })
}

#[derive(Debug, Clone, PartialEq)]
pub enum Shape {
    /// Axis-aligned box.
    Box { x1: f64, y1: f64, x2: f64, y2: f64 },
    /// An oriented box's four corners, in order (a rectangle in the model frame; a
    /// parallelogram after an anisotropic resize is undone).
    Quad([Point; 4]),
    /// Centre, semi-axis `a` along `angle`, semi-axis `b` across it.
    Ellipse {
        cx: f64,
        cy: f64,
        a: f64,
        b: f64,
        angle: f64,
    },
    /// A polygon's vertices (a polar polygon: one vertex per ray, star-shaped around its centre).
    Polygon(Vec<Point>),
}

/// Axis-aligned envelope [x1, y1, x2, y2].
pub type Envelope = [f64; 4];

/// A per-axis scale then offset: p' = (p.x·sx + ox, p.y·sy + oy). Model-input pixels to
/// original-image pixels is one of these for both resize modes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transform {
    pub sx: f64,
    pub sy: f64,
    pub ox: f64,
    pub oy: f64,
}

impl Transform {
    pub const IDENTITY: Transform = Transform {
        sx: 1.0,
        sy: 1.0,
        ox: 0.0,
        oy: 0.0,
    };

    pub fn apply(&self, p: Point) -> Point {
        [p[0] * self.sx + self.ox, p[1] * self.sy + self.oy]
    }
}

/// The corners of a rotated rectangle with centre (cx, cy), side `w` along `angle`, side `h`
/// across it.
pub fn rotated_rect_corners(cx: f64, cy: f64, w: f64, h: f64, angle: f64) -> [Point; 4] {
    let (s, c) = angle.sin_cos();
    let (ux, uy) = (c * w / 2.0, s * w / 2.0);
    let (vx, vy) = (-s * h / 2.0, c * h / 2.0);
    [
        [cx - ux - vx, cy - uy - vy],
        [cx + ux - vx, cy + uy - vy],
        [cx + ux + vx, cy + uy + vy],
        [cx - ux + vx, cy - uy + vy],
    ]
}

/// The vertices of a polar polygon: ray k at angle 2πk/R, vertex (cx + r·cos, cy + r·sin).
pub fn polar_polygon(cx: f64, cy: f64, radii: impl ExactSizeIterator<Item = f64>) -> Vec<Point> {
    let n = radii.len() as f64;
    radii
        .enumerate()
        .map(|(k, r)| {
            let (s, c) = (2.0 * PI * k as f64 / n).sin_cos();
            [cx + r * c, cy + r * s]
        })
        .collect()
}

/// Wraps an angle into (−π, π].
pub fn wrap_angle(a: f64) -> f64 {
    let mut x = a % (2.0 * PI);
    if x <= -PI {
        x += 2.0 * PI;
    } else if x > PI {
        x -= 2.0 * PI;
    }
    x
}

/// Whether a closed polygon is simple: no two non-adjacent edges touch. O(n²), which for
/// the 4–64 vertices of a detection is cheaper than any sweep.
pub fn is_simple(pts: &[Point]) -> bool {
    let n = pts.len();
    if n < 3 {
        return false;
    }
    // Fast path, O(n): star-shaped about the vertex mean (a polar polygon is, about its centre,
    // and nearly always about its mean). Every step turns positively around c and the
    // outline winds around c exactly once ⇒ the fan triangles tile it ⇒ simple.
    let c = [
        pts.iter().map(|p| p[0]).sum::<f64>() / n as f64,
        pts.iter().map(|p| p[1]).sum::<f64>() / n as f64,
    ];
    let mut turns_positively = true;
    let mut windings = 0;
    for i in 0..n {
        let (a, b) = (pts[i], pts[(i + 1) % n]);
        let (ax, ay, bx, by) = (a[0] - c[0], a[1] - c[1], b[0] - c[0], b[1] - c[1]);
        if ax * by - ay * bx <= 0.0 {
            turns_positively = false;
            break;
        }
        // A positive step from y < 0 to y ≥ 0 crosses the half-line x > 0 once.
        if ay < 0.0 && by >= 0.0 {
            windings += 1;
        }
    }
    if turns_positively && windings == 1 {
        return true;
    }
    let orient = |a: Point, b: Point, c: Point| {
        let v = (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]);
        if v > 0.0 {
            1
        } else if v < 0.0 {
            -1
        } else {
            0
        }
    };
    for i in 0..n {
        let (p1, p2) = (pts[i], pts[(i + 1) % n]);
        for j in i + 1..n {
            // Adjacent edges share a vertex; that is not a crossing.
            if j == i + 1 || (i == 0 && j == n - 1) {
                continue;
            }
            let (q1, q2) = (pts[j], pts[(j + 1) % n]);
            let (d1, d2) = (orient(q1, q2, p1), orient(q1, q2, p2));
            let (d3, d4) = (orient(p1, p2, q1), orient(p1, p2, q2));
            // Proper crossings, and any touching or collinear contact, count as not simple
            // (the general clipper then decides the area).
            if d1 * d2 <= 0 && d3 * d4 <= 0 {
                return false;
            }
        }
    }
    true
}

/// Shoelace area, positive for the orientation used here.
pub fn signed_area(pts: &[Point]) -> f64 {
    let n = pts.len();
    let mut s = 0.0;
    for i in 0..n {
        let p = pts[i];
        let q = pts[(i + 1) % n];
        s += p[0] * q[1] - q[0] * p[1];
    }
    s / 2.0
}

pub fn envelope_of(pts: &[Point]) -> Envelope {
    let mut e = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for p in pts {
        e[0] = e[0].min(p[0]);
        e[1] = e[1].min(p[1]);
        e[2] = e[2].max(p[0]);
        e[3] = e[3].max(p[1]);
    }
    e
}

/// True when a closed polygon turns the same way at every vertex (collinear vertices allowed).
pub fn is_convex(pts: &[Point]) -> bool {
    let n = pts.len();
    if n < 3 {
        return false;
    }
    let (mut pos, mut neg) = (false, false);
    for i in 0..n {
        let a = pts[i];
        let b = pts[(i + 1) % n];
        let c = pts[(i + 2) % n];
        let cross = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0]);
        pos |= cross > 0.0;
        neg |= cross < 0.0;
        if pos && neg {
            return false;
        }
    }
    // A convex outline also winds around once: the turning angles sum to 2π. Polar polygons
    // with strictly increasing ray angles always do; this guards hand-made inputs.
    let mut total = 0.0;
    for i in 0..n {
        let a = pts[i];
        let b = pts[(i + 1) % n];
        let c = pts[(i + 2) % n];
        let d1 = (b[1] - a[1]).atan2(b[0] - a[0]);
        let d2 = (c[1] - b[1]).atan2(c[0] - b[0]);
        total += wrap_angle(d2 - d1);
    }
    (total.abs() - 2.0 * PI).abs() < 1e-6
}

impl Shape {
    /// The outline as a closed polygon (first vertex not repeated).
    pub fn outline(&self) -> Vec<Point> {
        match self {
            Shape::Box { x1, y1, x2, y2 } => vec![[*x1, *y1], [*x2, *y1], [*x2, *y2], [*x1, *y2]],
            Shape::Quad(c) => c.to_vec(),
            Shape::Ellipse {
                cx,
                cy,
                a,
                b,
                angle,
            } => {
                let (s, c) = angle.sin_cos();
                unit_circle()
                    .iter()
                    .map(|&[ct, st]| {
                        let (u, v) = (a * ct, b * st);
                        [cx + u * c - v * s, cy + u * s + v * c]
                    })
                    .collect()
            }
            Shape::Polygon(p) => p.clone(),
        }
    }

    /// The tight axis-aligned envelope of the shape (of the true ellipse, not its polygonisation).
    pub fn envelope(&self) -> Envelope {
        match self {
            Shape::Box { x1, y1, x2, y2 } => [*x1, *y1, *x2, *y2],
            Shape::Quad(c) => envelope_of(c),
            Shape::Ellipse {
                cx,
                cy,
                a,
                b,
                angle,
            } => {
                let (s, c) = angle.sin_cos();
                let hx = ((a * c).powi(2) + (b * s).powi(2)).sqrt();
                let hy = ((a * s).powi(2) + (b * c).powi(2)).sqrt();
                [cx - hx, cy - hy, cx + hx, cy + hy]
            }
            Shape::Polygon(p) => envelope_of(p),
        }
    }

    /// Maps the shape through `t`. Boxes, quads and polygons map vertex by vertex; an ellipse
    /// maps to the exact ellipse that is the image of the original (a per-axis scale keeps
    /// ellipses ellipses).
    pub fn transformed(&self, t: &Transform) -> Shape {
        match self {
            Shape::Box { x1, y1, x2, y2 } => {
                let p = t.apply([*x1, *y1]);
                let q = t.apply([*x2, *y2]);
                Shape::Box {
                    x1: p[0].min(q[0]),
                    y1: p[1].min(q[1]),
                    x2: p[0].max(q[0]),
                    y2: p[1].max(q[1]),
                }
            }
            Shape::Quad(c) => Shape::Quad(c.map(|p| t.apply(p))),
            Shape::Polygon(p) => Shape::Polygon(p.iter().map(|p| t.apply(*p)).collect()),
            Shape::Ellipse {
                cx,
                cy,
                a,
                b,
                angle,
            } => {
                let [ncx, ncy] = t.apply([*cx, *cy]);
                if t.sx == t.sy {
                    return Shape::Ellipse {
                        cx: ncx,
                        cy: ncy,
                        a: a * t.sx.abs(),
                        b: b * t.sx.abs(),
                        angle: *angle,
                    };
                }
                // M = S·R(θ)·diag(a, b); the image ellipse's axes are the eigen-decomposition
                // of M·Mᵀ = [[p, q], [q, r]].
                let (s, c) = angle.sin_cos();
                let m = [[t.sx * a * c, -t.sx * b * s], [t.sy * a * s, t.sy * b * c]];
                let p = m[0][0] * m[0][0] + m[0][1] * m[0][1];
                let r = m[1][0] * m[1][0] + m[1][1] * m[1][1];
                let q = m[0][0] * m[1][0] + m[0][1] * m[1][1];
                let mean = (p + r) / 2.0;
                let dev = (((p - r) / 2.0).powi(2) + q * q).sqrt();
                Shape::Ellipse {
                    cx: ncx,
                    cy: ncy,
                    a: (mean + dev).sqrt(),
                    b: (mean - dev).max(0.0).sqrt(),
                    angle: 0.5 * (2.0 * q).atan2(p - r),
                }
            }
        }
    }

    /// Whether the outline is convex (then IoU takes the convex clipping path).
    pub fn is_convex(&self) -> bool {
        match self {
            Shape::Box { .. } | Shape::Quad(_) | Shape::Ellipse { .. } => true,
            Shape::Polygon(p) => is_convex(p),
        }
    }

    /// All coordinates finite (a model can emit NaN/inf; such shapes are dropped).
    pub fn is_finite(&self) -> bool {
        match self {
            Shape::Box { x1, y1, x2, y2 } => [x1, y1, x2, y2].iter().all(|v| v.is_finite()),
            Shape::Quad(c) => c.iter().flatten().all(|v| v.is_finite()),
            Shape::Ellipse {
                cx,
                cy,
                a,
                b,
                angle,
            } => [cx, cy, a, b, angle].iter().all(|v| v.is_finite()),
            Shape::Polygon(p) => p.iter().flatten().all(|v| v.is_finite()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn outlines_have_positive_area() {
        let shapes = [
            Shape::Box {
                x1: 0.0,
                y1: 0.0,
                x2: 2.0,
                y2: 3.0,
            },
            Shape::Quad(rotated_rect_corners(5.0, 5.0, 4.0, 2.0, 0.7)),
            Shape::Ellipse {
                cx: 0.0,
                cy: 0.0,
                a: 3.0,
                b: 1.0,
                angle: -2.0,
            },
            Shape::Polygon(polar_polygon(
                0.0,
                0.0,
                [1.0, 2.0, 1.0, 2.0, 1.0, 2.0].into_iter(),
            )),
        ];
        for s in &shapes {
            assert!(signed_area(&s.outline()) > 0.0, "{s:?}");
        }
        assert!((signed_area(&shapes[1].outline()) - 8.0).abs() < 1e-12);
        assert!(!shapes[3].is_convex());
        assert!(Shape::Polygon(polar_polygon(0.0, 0.0, [1.0; 12].into_iter())).is_convex());
    }

    #[test]
    fn ellipse_maps_exactly_under_anisotropic_scale() {
        let e = Shape::Ellipse {
            cx: 10.0,
            cy: 20.0,
            a: 5.0,
            b: 2.0,
            angle: 0.6,
        };
        let t = Transform {
            sx: 2.0,
            sy: 3.0,
            ox: 1.0,
            oy: -1.0,
        };
        let mapped = e.transformed(&t);
        // Every point of the mapped outline of the original lies on the mapped ellipse.
        let Shape::Ellipse {
            cx,
            cy,
            a,
            b,
            angle,
        } = mapped
        else {
            panic!()
        };
        let (s, c) = angle.sin_cos();
        for p in e.outline() {
            let [x, y] = t.apply(p);
            let (dx, dy) = (x - cx, y - cy);
            let u = dx * c + dy * s;
            let v = -dx * s + dy * c;
            assert!(((u / a).powi(2) + (v / b).powi(2) - 1.0).abs() < 1e-9);
        }
        // Area scales by sx·sy.
        assert!((a * b - 5.0 * 2.0 * 6.0).abs() < 1e-9);
    }

    #[test]
    fn ellipse_envelope_is_tight() {
        let e = Shape::Ellipse {
            cx: 0.0,
            cy: 0.0,
            a: 4.0,
            b: 1.0,
            angle: 0.4,
        };
        let env = e.envelope();
        let poly = envelope_of(&e.outline());
        for i in 0..4 {
            assert!((env[i] - poly[i]).abs() < 4.0 * 3.1e-4, "{env:?} {poly:?}");
        }
    }
}

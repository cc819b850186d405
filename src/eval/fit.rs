//! Fitting each representation to an instance mask: the ground truth of the paper's Table I
//! (upper bound), of Table II's "representation vs representation", and the training targets
//! (`fisheyedet eval fits`, read by `models/training/`). One implementation for all three, so
//! what the network learns is exactly what it is scored against.
//!
//! - box: the mask's pixel bounding box;
//! - oriented box: the minimum-area rectangle of the mask's pixel centres (rotating calipers
//!   over their convex hull), grown by half a pixel on every side;
//! - ellipse: the ellipse with the mask's centroid and second moments (pixels as unit squares);
//! - polar polygon with R rays: rays from the mask's **centroid** at angles 2πk/R (from +x toward
//!   +y, as the contract's rays), each as long as the farthest mask point along it (sampled
//!   every 1/8 px), at least ½ px.
//!
//! Fits can be made in a frame scaled per axis (`sx`, `sy`), e.g. a model's stretched input:
//! the network predicts rectangles, ellipses and rays in its input frame, so its targets are fitted
//! there. Box, centroid and moments are exact under the scale; the rectangle and the rays are
//! fitted anew in the scaled frame.

use serde::{Deserialize, Serialize};

use crate::geometry::mask::Rle;
use crate::geometry::shape::{Point, Shape, polar_polygon, rotated_rect_corners};

/// One instance's mask as a bitmap of the image, with its pixel bounding box.
pub struct Instance {
    w: u32,
    h: u32,
    bits: Vec<bool>,
    /// Pixel bounding box, inclusive.
    x0: u32,
    y0: u32,
    x1: u32,
    y1: u32,
}

/// An oriented rectangle or ellipse: centre, extent along `angle` (`w`, or semi-axis `a`) and
/// across it, angle in radians in [−π/2, π/2) turning from +x toward +y (clockwise on screen).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Oriented {
    pub cx: f64,
    pub cy: f64,
    pub along: f64,
    pub across: f64,
    pub angle: f64,
}

/// A polar polygon: centre and one radius per ray (ray k at 2πk/R).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Polar {
    pub cx: f64,
    pub cy: f64,
    pub radii: Vec<f64>,
}

/// Every representation fitted to one mask, in one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Fits {
    /// [x1, y1, x2, y2].
    pub bbox: [f64; 4],
    /// `along` = w (side along the angle), `across` = h.
    pub oriented_box: Oriented,
    /// `along` = a (semi-axis along the angle), `across` = b.
    pub ellipse: Oriented,
    /// One per requested ray count, in the order asked.
    pub polygons: Vec<Polar>,
}

impl Fits {
    pub fn box_shape(&self) -> Shape {
        let [x1, y1, x2, y2] = self.bbox;
        Shape::Box { x1, y1, x2, y2 }
    }

    pub fn oriented_box_shape(&self) -> Shape {
        let o = &self.oriented_box;
        Shape::Quad(rotated_rect_corners(o.cx, o.cy, o.along, o.across, o.angle))
    }

    pub fn ellipse_shape(&self) -> Shape {
        let o = &self.ellipse;
        Shape::Ellipse {
            cx: o.cx,
            cy: o.cy,
            a: o.along,
            b: o.across,
            angle: o.angle,
        }
    }

    pub fn polygon_shape(p: &Polar) -> Shape {
        Shape::Polygon(polar_polygon(p.cx, p.cy, p.radii.iter().copied()))
    }
}

/// Wraps an undirected axis angle into [−π/2, π/2).
pub fn axis_angle(a: f64) -> f64 {
    use std::f64::consts::PI;
    let x = (a + PI / 2.0).rem_euclid(PI) - PI / 2.0;
    if x >= PI / 2.0 { x - PI } else { x }
}

impl Instance {
    /// None for an empty mask.
    pub fn from_rle(rle: &Rle) -> Option<Instance> {
        let bits = rle.to_bitmap();
        let (w, h) = (rle.width, rle.height);
        let (mut x0, mut y0, mut x1, mut y1) = (u32::MAX, u32::MAX, 0, 0);
        for (k, b) in bits.iter().enumerate() {
            if *b {
                let (x, y) = (k as u32 % w, k as u32 / w);
                (x0, y0, x1, y1) = (x0.min(x), y0.min(y), x1.max(x), y1.max(y));
            }
        }
        (x0 != u32::MAX).then_some(Instance {
            w,
            h,
            bits,
            x0,
            y0,
            x1,
            y1,
        })
    }

    fn at(&self, x: f64, y: f64) -> bool {
        if x < 0.0 || y < 0.0 {
            return false;
        }
        let (xi, yi) = (x.floor() as u32, y.floor() as u32);
        xi < self.w && yi < self.h && self.bits[(yi * self.w + xi) as usize]
    }

    fn pixels(&self) -> impl Iterator<Item = (u32, u32)> + '_ {
        (self.y0..=self.y1).flat_map(move |y| {
            (self.x0..=self.x1)
                .filter_map(move |x| self.bits[(y * self.w + x) as usize].then_some((x, y)))
        })
    }

    /// IoU of a shape in image pixels (rasterised by pixel centres, as the service's masks)
    /// with the mask.
    pub fn iou(&self, shape: &Shape) -> f64 {
        // Only the region covering the mask's box and the shape's envelope can differ from 0:
        // rasterise there (outline shifted to the region's origin) instead of the whole image.
        let outline = shape.outline();
        let env = crate::geometry::shape::envelope_of(&outline);
        let rx0 = (env[0].floor().max(0.0) as u32).min(self.x0);
        let ry0 = (env[1].floor().max(0.0) as u32).min(self.y0);
        let rx1 = ((env[2].ceil().max(0.0) as u32).min(self.w)).max(self.x1 + 1);
        let ry1 = ((env[3].ceil().max(0.0) as u32).min(self.h)).max(self.y1 + 1);
        let (rw, rh) = (rx1 - rx0, ry1 - ry0);
        let shifted: Vec<Point> = outline
            .iter()
            .map(|p| [p[0] - rx0 as f64, p[1] - ry0 as f64])
            .collect();
        let r = crate::geometry::mask::rasterize(&shifted, rw, rh).to_bitmap();
        let (mut inter, mut union) = (0u64, 0u64);
        for y in 0..rh {
            let row = ((ry0 + y) * self.w + rx0) as usize;
            for x in 0..rw {
                let (a, b) = (r[(y * rw + x) as usize], self.bits[row + x as usize]);
                inter += (a && b) as u64;
                union += (a || b) as u64;
            }
        }
        if union == 0 {
            0.0
        } else {
            inter as f64 / union as f64
        }
    }

    /// Every representation fitted in the frame p' = (x·sx, y·sy) of image pixels;
    /// `rays` lists the polygon ray counts wanted.
    pub fn fit(&self, sx: f64, sy: f64, rays: &[usize]) -> Fits {
        let bbox = [
            self.x0 as f64 * sx,
            self.y0 as f64 * sy,
            (self.x1 as f64 + 1.0) * sx,
            (self.y1 as f64 + 1.0) * sy,
        ];
        let centres: Vec<Point> = self
            .pixels()
            .map(|(x, y)| [(x as f64 + 0.5) * sx, (y as f64 + 0.5) * sy])
            .collect();
        // Half an image pixel, in the scaled frame (exact when sx = sy).
        let half = 0.5 * (sx * sy).sqrt();
        let oriented_box = min_area_rect(&hull(centres), half);
        // Moments of the pixel squares.
        let (mut n, mut mx, mut my) = (0.0, 0.0, 0.0);
        for (x, y) in self.pixels() {
            n += 1.0;
            mx += x as f64 + 0.5;
            my += y as f64 + 0.5;
        }
        let (mx, my) = (mx / n, my / n);
        let (mut cxx, mut cyy, mut cxy) = (0.0, 0.0, 0.0);
        for (x, y) in self.pixels() {
            let (dx, dy) = (x as f64 + 0.5 - mx, y as f64 + 0.5 - my);
            cxx += dx * dx;
            cyy += dy * dy;
            cxy += dx * dy;
        }
        // A unit square adds 1/12 to each variance; then into the scaled frame.
        let (cxx, cyy, cxy) = (
            (cxx / n + 1.0 / 12.0) * sx * sx,
            (cyy / n + 1.0 / 12.0) * sy * sy,
            cxy / n * sx * sy,
        );
        let (cx, cy) = (mx * sx, my * sy);
        let mean = (cxx + cyy) / 2.0;
        let dev = (((cxx - cyy) / 2.0).powi(2) + cxy * cxy).sqrt();
        // A uniform ellipse with semi-axis a has variance a²/4 along it.
        let ellipse = Oriented {
            cx,
            cy,
            along: 2.0 * (mean + dev).sqrt(),
            across: 2.0 * (mean - dev).max(0.0).sqrt(),
            angle: axis_angle(0.5 * (2.0 * cxy).atan2(cxx - cyy)),
        };
        let reach = (bbox[2] - bbox[0]).hypot(bbox[3] - bbox[1]) + sx.max(sy);
        let step = 0.125 * sx.min(sy);
        let polygons = rays
            .iter()
            .map(|&rays| Polar {
                cx,
                cy,
                radii: (0..rays)
                    .map(|k| {
                        let (s, c) = (std::f64::consts::TAU * k as f64 / rays as f64).sin_cos();
                        let mut far: f64 = 0.0;
                        let mut d = 0.0;
                        while d <= reach {
                            if self.at((cx + d * c) / sx, (cy + d * s) / sy) {
                                far = d;
                            }
                            d += step;
                        }
                        far.max(half)
                    })
                    .collect(),
            })
            .collect();
        Fits {
            bbox,
            oriented_box,
            ellipse,
            polygons,
        }
    }
}

fn cross(o: Point, a: Point, b: Point) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// Convex hull (Andrew's monotone chain).
fn hull(mut pts: Vec<Point>) -> Vec<Point> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let mut lower: Vec<Point> = Vec::new();
    for p in &pts {
        while lower.len() >= 2 && cross(lower[lower.len() - 2], lower[lower.len() - 1], *p) <= 0.0 {
            lower.pop();
        }
        lower.push(*p);
    }
    let mut upper: Vec<Point> = Vec::new();
    for p in pts.iter().rev() {
        while upper.len() >= 2 && cross(upper[upper.len() - 2], upper[upper.len() - 1], *p) <= 0.0 {
            upper.pop();
        }
        upper.push(*p);
    }
    lower.pop();
    upper.pop();
    lower.extend(upper);
    lower
}

/// Minimum-area rectangle around a convex polygon (one side lies on a hull edge), grown by
/// `grow` on every side.
fn min_area_rect(h: &[Point], grow: f64) -> Oriented {
    // (area, centre along u / v, extents, direction)
    let mut best: Option<(f64, Oriented)> = None;
    let dirs: Vec<Point> = if h.len() < 2 {
        vec![[1.0, 0.0]]
    } else {
        (0..h.len())
            .filter_map(|i| {
                let (p, q) = (h[i], h[(i + 1) % h.len()]);
                let len = (q[0] - p[0]).hypot(q[1] - p[1]);
                (len > 0.0).then(|| [(q[0] - p[0]) / len, (q[1] - p[1]) / len])
            })
            .collect()
    };
    for u in dirs {
        let v = [-u[1], u[0]];
        let (mut a0, mut a1, mut b0, mut b1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for r in h {
            let (a, b) = (r[0] * u[0] + r[1] * u[1], r[0] * v[0] + r[1] * v[1]);
            (a0, a1, b0, b1) = (a0.min(a), a1.max(a), b0.min(b), b1.max(b));
        }
        let (w, hh) = (a1 - a0 + 2.0 * grow, b1 - b0 + 2.0 * grow);
        let area = w * hh;
        if best.as_ref().is_none_or(|(ba, _)| area < *ba) {
            let (ca, cb) = ((a0 + a1) / 2.0, (b0 + b1) / 2.0);
            best = Some((
                area,
                Oriented {
                    cx: ca * u[0] + cb * v[0],
                    cy: ca * u[1] + cb * v[1],
                    along: w,
                    across: hh,
                    angle: axis_angle(u[1].atan2(u[0])),
                },
            ));
        }
    }
    best.map(|b| b.1).unwrap_or(Oriented {
        cx: 0.0,
        cy: 0.0,
        along: 0.0,
        across: 0.0,
        angle: 0.0,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn instance(w: u32, h: u32, inside: impl Fn(f64, f64) -> bool) -> Instance {
        let rle = Rle::from_fn(w, h, |x, y| inside(x as f64 + 0.5, y as f64 + 0.5));
        Instance::from_rle(&rle).unwrap()
    }

    #[test]
    fn axis_angle_wraps_into_half_open_range() {
        use std::f64::consts::PI;
        for (a, want) in [
            (0.0, 0.0),
            (PI / 2.0, -PI / 2.0),
            (-PI / 2.0, -PI / 2.0),
            (PI, 0.0),
        ] {
            assert!(
                (axis_angle(a) - want).abs() < 1e-12,
                "{a} → {}",
                axis_angle(a)
            );
        }
        assert!((axis_angle(3.0 * PI / 4.0) + PI / 4.0).abs() < 1e-12);
    }

    #[test]
    fn fits_in_a_scaled_frame_are_the_scaled_fits() {
        // An axis-aligned ellipse: box, centroid and moments scale exactly.
        let m = instance(200, 160, |x, y| {
            ((x - 90.0) / 50.0).powi(2) + ((y - 70.0) / 30.0).powi(2) < 1.0
        });
        let (one, half) = (m.fit(1.0, 1.0, &[24]), m.fit(0.5, 0.25, &[24]));
        assert_eq!(
            half.bbox,
            [
                one.bbox[0] * 0.5,
                one.bbox[1] * 0.25,
                one.bbox[2] * 0.5,
                one.bbox[3] * 0.25
            ]
        );
        assert!((half.ellipse.cx - one.ellipse.cx * 0.5).abs() < 1e-9);
        assert!(
            (half.ellipse.along - one.ellipse.along * 0.5).abs() < 1e-6,
            "{half:?}"
        );
        assert!(
            (half.ellipse.across - one.ellipse.across * 0.25).abs() < 1e-6,
            "{half:?}"
        );
        // Ray 0 points along +x: its radius scales by sx, ray 6 (down) by sy.
        let (r1, r2) = (&one.polygons[0].radii, &half.polygons[0].radii);
        assert!(
            (r2[0] - r1[0] * 0.5).abs() < 0.1 && (r2[6] - r1[6] * 0.25).abs() < 0.1,
            "{r1:?} {r2:?}"
        );
        // The ellipse fit's own parameters: semi-axes 50 and 30, angle 0.
        assert!((one.ellipse.along - 50.0).abs() < 0.2 && (one.ellipse.across - 30.0).abs() < 0.2);
        assert!(one.ellipse.angle.abs() < 1e-6);
    }

    #[test]
    fn oriented_box_fit_recovers_a_rotated_rectangle() {
        let (s, c) = (30f64.to_radians().sin(), 30f64.to_radians().cos());
        let m = instance(120, 100, |x, y| {
            let (u, v) = (
                (x - 60.0) * c + (y - 50.0) * s,
                -(x - 60.0) * s + (y - 50.0) * c,
            );
            u.abs() < 40.0 && v.abs() < 10.0
        });
        let o = m.fit(1.0, 1.0, &[]).oriented_box;
        assert!((o.angle - 30f64.to_radians()).abs() < 0.03, "{o:?}");
        assert!(
            (o.along - 80.0).abs() < 1.5 && (o.across - 20.0).abs() < 1.5,
            "{o:?}"
        );
        assert!(
            (o.cx - 60.0).abs() < 0.5 && (o.cy - 50.0).abs() < 0.5,
            "{o:?}"
        );
    }
}

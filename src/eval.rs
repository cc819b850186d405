//! The paper's evaluations on a COCO-format instance dataset (e.g. `fisheyedet synth`).
//!
//! Upper bound (paper Table I): fit each representation to each instance mask, rasterise it at
//! the image's resolution with the same rule as the service's masks (pixel centres), and take
//! the IoU with the mask; report the mean over instances.
//!
//! - box: the mask's pixel bounding box;
//! - rotated box: the minimum-area rectangle around the mask's pixel squares (rotating calipers
//!   over the convex hull of their corners);
//! - ellipse: the ellipse with the mask's centroid and second moments (pixels as unit squares);
//! - polar polygon with R rays: rays from the mask's centroid at angles 2πk/R (from +x toward
//!   +y, as the contract's rays), each as long as the farthest mask point along it (sampled
//!   every 1/8 px).

use std::collections::BTreeMap;
use std::path::Path;

use serde::Serialize;

use crate::mask::{CocoRle, Rle, rasterize};
use crate::shape::{Point, Shape, polar_polygon};

/// The paper's Table I on its fisheye data.
pub const PAPER_UPPER_BOUND: [(&str, f64); 7] = [
    ("box", 0.552),
    ("rotated_box", 0.643),
    ("polygon_12", 0.853),
    ("polygon_24", 0.897),
    ("polygon_36", 0.918),
    ("polygon_60", 0.942),
    ("polygon_120", 0.984),
];

pub const RAYS: [usize; 5] = [12, 24, 36, 60, 120];

#[derive(Debug, Clone, Serialize)]
pub struct UpperBound {
    pub instances: usize,
    /// Representation → mean IoU with the instance masks.
    pub mean_iou: BTreeMap<String, f64>,
    /// The same per category name.
    pub by_category: BTreeMap<String, BTreeMap<String, f64>>,
}

/// One instance's mask as a bitmap of its bounding region.
struct Instance {
    w: u32,
    h: u32,
    bits: Vec<bool>,
    /// Pixel bounding box, inclusive.
    x0: u32,
    y0: u32,
    x1: u32,
    y1: u32,
}

impl Instance {
    fn from_rle(rle: &Rle) -> Option<Instance> {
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

    /// IoU of a shape (rasterised by pixel centres) with the mask.
    fn iou(&self, shape: &Shape) -> f64 {
        // Only the region covering the mask's box and the shape's envelope can differ from 0:
        // rasterise there (outline shifted to the region's origin) instead of the whole image.
        let outline = shape.outline();
        let env = crate::shape::envelope_of(&outline);
        let rx0 = (env[0].floor().max(0.0) as u32).min(self.x0);
        let ry0 = (env[1].floor().max(0.0) as u32).min(self.y0);
        let rx1 = ((env[2].ceil().max(0.0) as u32).min(self.w)).max(self.x1 + 1);
        let ry1 = ((env[3].ceil().max(0.0) as u32).min(self.h)).max(self.y1 + 1);
        let (rw, rh) = (rx1 - rx0, ry1 - ry0);
        let shifted: Vec<Point> = outline
            .iter()
            .map(|p| [p[0] - rx0 as f64, p[1] - ry0 as f64])
            .collect();
        let r = rasterize(&shifted, rw, rh).to_bitmap();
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
}

fn cross(o: Point, a: Point, b: Point) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// Convex hull (Andrew's monotone chain), counter-clockwise in y-down = positive area here.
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

/// Minimum-area enclosing rectangle of a convex polygon: one side lies on a hull edge.
fn min_area_rect(h: &[Point]) -> Shape {
    let mut best: Option<(f64, [Point; 4])> = None;
    for i in 0..h.len() {
        let (p, q) = (h[i], h[(i + 1) % h.len()]);
        let len = (q[0] - p[0]).hypot(q[1] - p[1]);
        if len == 0.0 {
            continue;
        }
        let u = [(q[0] - p[0]) / len, (q[1] - p[1]) / len];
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
        let area = (a1 - a0) * (b1 - b0);
        if best.as_ref().is_none_or(|(ba, _)| area < *ba) {
            let at = |a: f64, b: f64| [a * u[0] + b * v[0], a * u[1] + b * v[1]];
            best = Some((area, [at(a0, b0), at(a1, b0), at(a1, b1), at(a0, b1)]));
        }
    }
    let corners = best.map(|b| b.1).unwrap_or([[0.0; 2]; 4]);
    // Positive orientation for the clipper.
    let mut c = corners.to_vec();
    if crate::shape::signed_area(&c) < 0.0 {
        c.reverse();
    }
    Shape::Quad([c[0], c[1], c[2], c[3]])
}

/// A quad grown outward by `d` along both of its axes.
fn grow(q: Shape, d: f64) -> Shape {
    let Shape::Quad(c) = q else { return q };
    let centre = [(c[0][0] + c[2][0]) / 2.0, (c[0][1] + c[2][1]) / 2.0];
    let unit = |a: Point, b: Point| {
        let l = (b[0] - a[0]).hypot(b[1] - a[1]).max(1e-12);
        [(b[0] - a[0]) / l, (b[1] - a[1]) / l]
    };
    let (u, v) = (unit(c[0], c[1]), unit(c[1], c[2]));
    Shape::Quad(c.map(|p| {
        let (du, dv) = (
            (p[0] - centre[0]) * u[0] + (p[1] - centre[1]) * u[1],
            (p[0] - centre[0]) * v[0] + (p[1] - centre[1]) * v[1],
        );
        let (su, sv) = (du.signum() * d, dv.signum() * d);
        [p[0] + su * u[0] + sv * v[0], p[1] + su * u[1] + sv * v[1]]
    }))
}

/// The IoU of every representation fitted to one instance.
fn fit_all(m: &Instance) -> Vec<(String, f64)> {
    let mut out = Vec::new();
    let (x0, y0, x1, y1) = (
        m.x0 as f64,
        m.y0 as f64,
        m.x1 as f64 + 1.0,
        m.y1 as f64 + 1.0,
    );
    out.push((
        "box".into(),
        m.iou(&Shape::Box {
            x1: x0,
            y1: y0,
            x2: x1,
            y2: y1,
        }),
    ));
    // Rotated box: the minimum-area rectangle of the pixel centres, grown by half a pixel on
    // every side (what the pixel squares on its edges cover).
    let centres: Vec<Point> = m
        .pixels()
        .map(|(x, y)| [x as f64 + 0.5, y as f64 + 0.5])
        .collect();
    out.push((
        "rotated_box".into(),
        m.iou(&grow(min_area_rect(&hull(centres)), 0.5)),
    ));
    // Moments of the pixel squares.
    let (mut n, mut sx, mut sy) = (0.0, 0.0, 0.0);
    for (x, y) in m.pixels() {
        n += 1.0;
        sx += x as f64 + 0.5;
        sy += y as f64 + 0.5;
    }
    let (cx, cy) = (sx / n, sy / n);
    let (mut cxx, mut cyy, mut cxy) = (0.0, 0.0, 0.0);
    for (x, y) in m.pixels() {
        let (dx, dy) = (x as f64 + 0.5 - cx, y as f64 + 0.5 - cy);
        cxx += dx * dx;
        cyy += dy * dy;
        cxy += dx * dy;
    }
    // A unit square adds 1/12 to each variance.
    let (cxx, cyy, cxy) = (cxx / n + 1.0 / 12.0, cyy / n + 1.0 / 12.0, cxy / n);
    let mean = (cxx + cyy) / 2.0;
    let dev = (((cxx - cyy) / 2.0).powi(2) + cxy * cxy).sqrt();
    // A uniform ellipse with semi-axis a has variance a²/4 along it.
    let ellipse = Shape::Ellipse {
        cx,
        cy,
        a: 2.0 * (mean + dev).sqrt(),
        b: 2.0 * (mean - dev).max(0.0).sqrt(),
        angle: 0.5 * (2.0 * cxy).atan2(cxx - cyy),
    };
    out.push(("ellipse".into(), m.iou(&ellipse)));
    let reach = (x1 - x0).hypot(y1 - y0) + 1.0;
    for rays in RAYS {
        let radii: Vec<f64> = (0..rays)
            .map(|k| {
                let (s, c) = (std::f64::consts::TAU * k as f64 / rays as f64).sin_cos();
                let mut far: f64 = 0.0;
                let mut d = 0.0;
                while d <= reach {
                    if m.at(cx + d * c, cy + d * s) {
                        far = d;
                    }
                    d += 0.125;
                }
                far.max(0.5)
            })
            .collect();
        let poly = Shape::Polygon(polar_polygon(cx, cy, radii.into_iter()));
        out.push((format!("polygon_{rays}"), m.iou(&poly)));
    }
    out
}

/// Table I over every instance of a COCO file (`DIR/annotations.json`).
pub fn upper_bound(dir: &Path) -> Result<UpperBound, String> {
    let path = dir.join("annotations.json");
    let text = std::fs::read(&path).map_err(|e| format!("{}: {e}", path.display()))?;
    let coco: serde_json::Value =
        serde_json::from_slice(&text).map_err(|e| format!("{}: {e}", path.display()))?;
    let cats: BTreeMap<u64, String> = coco["categories"]
        .as_array()
        .ok_or("annotations.json has no categories")?
        .iter()
        .filter_map(|c| Some((c["id"].as_u64()?, c["name"].as_str()?.to_string())))
        .collect();
    let anns = coco["annotations"]
        .as_array()
        .ok_or("annotations.json has no annotations")?;
    let per: Vec<(String, Vec<(String, f64)>)> = {
        use rayon::prelude::*;
        anns.par_iter()
            .filter_map(|a| {
                let rle: CocoRle = serde_json::from_value(a["segmentation"].clone()).ok()?;
                let inst = Instance::from_rle(&Rle::from_coco(&rle).ok()?)?;
                let cat = cats
                    .get(&a["category_id"].as_u64()?)
                    .cloned()
                    .unwrap_or_default();
                Some((cat, fit_all(&inst)))
            })
            .collect()
    };
    let mean = |rows: &mut dyn Iterator<Item = &Vec<(String, f64)>>| {
        let mut sums: BTreeMap<String, (f64, usize)> = BTreeMap::new();
        for r in rows {
            for (k, v) in r {
                let e = sums.entry(k.clone()).or_default();
                e.0 += v;
                e.1 += 1;
            }
        }
        sums.into_iter()
            .map(|(k, (s, n))| (k, s / n as f64))
            .collect::<BTreeMap<_, _>>()
    };
    let mut by_category = BTreeMap::new();
    for cat in cats.values() {
        by_category.insert(
            cat.clone(),
            mean(&mut per.iter().filter(|(c, _)| c == cat).map(|(_, r)| r)),
        );
    }
    Ok(UpperBound {
        instances: per.len(),
        mean_iou: mean(&mut per.iter().map(|(_, r)| r)),
        by_category,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn instance(w: u32, h: u32, inside: impl Fn(f64, f64) -> bool) -> Instance {
        let rle = Rle::from_fn(w, h, |x, y| inside(x as f64 + 0.5, y as f64 + 0.5));
        Instance::from_rle(&rle).unwrap()
    }

    fn get(v: &[(String, f64)], k: &str) -> f64 {
        v.iter().find(|(n, _)| n == k).unwrap().1
    }

    #[test]
    fn each_representation_fits_its_own_shape() {
        // An axis rectangle: box and rotated box are exact.
        let r = fit_all(&instance(64, 48, |x, y| {
            (10.0..40.0).contains(&x) && (5.0..30.0).contains(&y)
        }));
        assert!(
            (get(&r, "box") - 1.0).abs() < 1e-12 && (get(&r, "rotated_box") - 1.0).abs() < 1e-12,
            "{r:?}"
        );
        // A 30° rotated rectangle: the axis box is poor, the rotated box near exact.
        let (s, c) = (30f64.to_radians().sin(), 30f64.to_radians().cos());
        let r = fit_all(&instance(120, 100, |x, y| {
            let (u, v) = (
                (x - 60.0) * c + (y - 50.0) * s,
                -(x - 60.0) * s + (y - 50.0) * c,
            );
            u.abs() < 40.0 && v.abs() < 10.0
        }));
        assert!(
            get(&r, "rotated_box") > 0.93 && get(&r, "box") < 0.5,
            "{r:?}"
        );
        // An ellipse: the moment ellipse is near exact; polygons improve with rays.
        let r = fit_all(&instance(120, 100, |x, y| {
            ((x - 60.0) / 45.0).powi(2) + ((y - 50.0) / 20.0).powi(2) < 1.0
        }));
        assert!(get(&r, "ellipse") > 0.97, "{r:?}");
        assert!(
            get(&r, "polygon_120") > get(&r, "polygon_12") && get(&r, "polygon_120") > 0.97,
            "{r:?}"
        );
    }
}

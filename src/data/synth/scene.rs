//! The scenes: a seeded layout of vehicles and pedestrians around the ego car, and how a ray
//! meets each object's parts.

use serde::Serialize;

use crate::geometry::camera::Vec3;

/// A deterministic generator for scene layouts (SplitMix64): written here so a seed gives the
/// same dataset whatever crate versions are in the lock file.
#[derive(Clone)]
pub(super) struct Rng(u64);

impl Rng {
    pub(super) fn new(seed: u64, stream: u64) -> Rng {
        let mut r = Rng(seed ^ stream.wrapping_mul(0xA076_1D64_78BD_642F));
        r.next();
        r
    }
    pub(super) fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    pub(super) fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * ((self.next() >> 11) as f64 / (1u64 << 53) as f64)
    }
}

/// A pixel-level hash for noise and texture (deterministic, no state).
pub(super) fn hash(a: u64, b: u64, c: u64) -> f64 {
    let mut r = Rng::new(a.wrapping_mul(0x1000_0000_01B3) ^ b, c);
    (r.next() >> 11) as f64 / (1u64 << 53) as f64
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Category {
    Vehicle = 1,
    Pedestrian = 2,
}

#[derive(Debug, Clone)]
pub(super) enum Part {
    /// A box with centre `c`, half extents `h` (along its own x, y, z), turned by `yaw` about Z.
    Box {
        c: Vec3,
        h: Vec3,
        yaw: f64,
    },
    /// A vertical cylinder from z0 to z1 with its top cap.
    Cylinder {
        c: [f64; 2],
        r: f64,
        z0: f64,
        z1: f64,
    },
    Sphere {
        c: Vec3,
        r: f64,
    },
    /// The points within `r` of the segment from `a` to `b` (limbs, poles at an angle).
    Capsule {
        a: Vec3,
        b: Vec3,
        r: f64,
    },
    /// A cylinder of radius `r` around the unit `axis` through `c`, `half` either side of it
    /// along the axis, with both caps (wheels, discs, posts).
    Disc {
        c: Vec3,
        axis: Vec3,
        r: f64,
        half: f64,
    },
}

/// One placed object.
#[derive(Debug, Clone)]
pub struct Object {
    /// Instance id in the masks (1-based within a scene).
    pub id: u16,
    pub category: Category,
    /// Centre of its 3D box in the vehicle frame.
    pub centre: Vec3,
    /// Length, width, height (m).
    pub size: Vec3,
    pub yaw: f64,
    pub(super) colour: [f64; 3],
    pub(super) parts: Vec<Part>,
    /// One material per part (the street styles); empty: every part is `colour`, as the
    /// classic style draws it.
    pub(super) mats: Vec<crate::data::synth::material::Mat>,
    /// Bounding sphere for a cheap ray pre-check.
    pub(super) bound: (Vec3, f64),
}

/// The ego car: a lower body below every camera (FV 0.66 m, RV 0.9 m, mirrors 1.0 m high) and
/// a cabin behind FV, between the mirrors and ahead of RV, so each camera sees the car's edge
/// as a real one does but none sits inside it.
pub(super) const EGO_BOXES: [(Vec3, Vec3); 2] = [
    ([-0.93, -0.88, 0.2], [3.73, 0.88, 0.62]),
    ([0.2, -0.75, 0.62], [2.6, 0.75, 1.4]),
];
pub(super) const EGO_CENTRE: [f64; 2] = [1.4, 0.0];

pub(super) fn sub(a: Vec3, b: Vec3) -> Vec3 {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}
pub(super) fn dot(a: Vec3, b: Vec3) -> f64 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Slab test of a ray against an axis-aligned box: (t, normal) of the entry (or exit, if the
/// origin is inside).
pub(super) fn ray_aabb(o: Vec3, d: Vec3, lo: Vec3, hi: Vec3) -> Option<(f64, Vec3)> {
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    let (mut n0, mut n1) = ([0.0; 3], [0.0; 3]);
    for k in 0..3 {
        if d[k] == 0.0 {
            if o[k] < lo[k] || o[k] > hi[k] {
                return None;
            }
            continue;
        }
        let (mut a, mut b) = ((lo[k] - o[k]) / d[k], (hi[k] - o[k]) / d[k]);
        let mut na = [0.0; 3];
        na[k] = -d[k].signum();
        let mut nb = [0.0; 3];
        nb[k] = d[k].signum();
        if a > b {
            std::mem::swap(&mut a, &mut b);
        }
        if a > t0 {
            t0 = a;
            n0 = na;
        }
        if b < t1 {
            t1 = b;
            n1 = nb;
        }
    }
    if t0 > t1 || t1 <= 1e-9 {
        return None;
    }
    Some(if t0 > 1e-9 { (t0, n0) } else { (t1, n1) })
}

impl Object {
    /// Whether a ray from `o` along the unit `d` surely misses the object (its bounding
    /// sphere): every renderer's cheap test before the parts. With `far`, also when the sphere
    /// lies wholly beyond that distance.
    pub(super) fn misses(&self, o: Vec3, d: Vec3, far: f64) -> bool {
        let (c, r) = self.bound;
        let p = sub(o, c);
        let b = dot(p, d);
        b * b - (dot(p, p) - r * r) < 0.0 || (b > 0.0 && dot(p, p) > r * r) || -b - r > far
    }
}

impl Part {
    /// A sphere (centre, radius) that holds the whole part.
    pub(super) fn sphere(&self) -> (Vec3, f64) {
        match *self {
            Part::Box { c, h, .. } => (c, dot(h, h).sqrt()),
            Part::Cylinder { c, r, z0, z1 } => {
                let hz = (z1 - z0) / 2.0;
                ([c[0], c[1], z0 + hz], r.hypot(hz))
            }
            Part::Sphere { c, r } => (c, r),
            Part::Capsule { a, b, r } => {
                let mid = [0, 1, 2].map(|k| (a[k] + b[k]) / 2.0);
                let half = sub(b, a);
                (mid, dot(half, half).sqrt() / 2.0 + r)
            }
            Part::Disc { c, r, half, .. } => (c, r.hypot(half)),
        }
    }

    pub(super) fn hit(&self, o: Vec3, d: Vec3) -> Option<(f64, Vec3)> {
        match *self {
            Part::Box { c, h, yaw } => {
                // Into the box's frame: turn by −yaw about its centre.
                let (s, co) = yaw.sin_cos();
                let p = sub(o, c);
                let lo = [co * p[0] + s * p[1], -s * p[0] + co * p[1], p[2]];
                let ld = [co * d[0] + s * d[1], -s * d[0] + co * d[1], d[2]];
                let (t, n) = ray_aabb(lo, ld, [-h[0], -h[1], -h[2]], h)?;
                Some((t, [co * n[0] - s * n[1], s * n[0] + co * n[1], n[2]]))
            }
            Part::Cylinder { c, r, z0, z1 } => {
                let mut best: Option<(f64, Vec3)> = None;
                let (px, py) = (o[0] - c[0], o[1] - c[1]);
                let a = d[0] * d[0] + d[1] * d[1];
                if a > 0.0 {
                    let b = px * d[0] + py * d[1];
                    let cc = px * px + py * py - r * r;
                    let disc = b * b - a * cc;
                    if disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / a;
                        let z = o[2] + t * d[2];
                        if t > 1e-9 && z >= z0 && z <= z1 {
                            let (hx, hy) = (px + t * d[0], py + t * d[1]);
                            best = Some((t, [hx / r, hy / r, 0.0]));
                        }
                    }
                }
                if d[2] < 0.0 {
                    let t = (z1 - o[2]) / d[2];
                    let (hx, hy) = (px + t * d[0], py + t * d[1]);
                    if t > 1e-9 && hx * hx + hy * hy <= r * r && best.is_none_or(|b| t < b.0) {
                        best = Some((t, [0.0, 0.0, 1.0]));
                    }
                }
                best
            }
            Part::Capsule { a, b, r } => capsule(o, d, a, b, r),
            Part::Disc { c, axis, r, half } => disc(o, d, c, axis, r, half),
            Part::Sphere { c, r } => {
                let p = sub(o, c);
                let b = dot(p, d);
                let disc = b * b - (dot(p, p) - r * r);
                if disc < 0.0 {
                    return None;
                }
                let t = -b - disc.sqrt();
                if t <= 1e-9 {
                    return None;
                }
                let h = [p[0] + t * d[0], p[1] + t * d[1], p[2] + t * d[2]];
                Some((t, [h[0] / r, h[1] / r, h[2] / r]))
            }
        }
    }
}

/// Ray against a capsule (Quílez's closed form): the side, else the nearer end cap.
fn capsule(o: Vec3, d: Vec3, a: Vec3, b: Vec3, r: f64) -> Option<(f64, Vec3)> {
    let ba = sub(b, a);
    let oa = sub(o, a);
    let (baba, bard, baoa) = (dot(ba, ba), dot(ba, d), dot(ba, oa));
    let (rdoa, oaoa) = (dot(d, oa), dot(oa, oa));
    let qa = baba - bard * bard;
    let qb = baba * rdoa - baoa * bard;
    let qc = baba * oaoa - baoa * baoa - r * r * baba;
    let h = qb * qb - qa * qc;
    if h < 0.0 {
        return None;
    }
    if qa.abs() > 1e-12 {
        let t = (-qb - h.sqrt()) / qa;
        let y = baoa + t * bard;
        if t > 1e-9 && y > 0.0 && y < baba {
            let n = [0, 1, 2].map(|k| (oa[k] + t * d[k] - ba[k] * y / baba) / r);
            return Some((t, n));
        }
        if t <= 1e-9 && y > 0.0 && y < baba {
            return None; // the origin is inside
        }
    }
    // The end caps: spheres at a and b.
    [a, b]
        .into_iter()
        .filter_map(|c| Part::Sphere { c, r }.hit(o, d))
        .min_by(|x, y| x.0.total_cmp(&y.0))
}

/// Ray against a capped cylinder with any axis.
fn disc(o: Vec3, d: Vec3, c: Vec3, u: Vec3, r: f64, half: f64) -> Option<(f64, Vec3)> {
    let p = sub(o, c);
    let (pu, du) = (dot(p, u), dot(d, u));
    let pp = [0, 1, 2].map(|k| p[k] - pu * u[k]);
    let dp = [0, 1, 2].map(|k| d[k] - du * u[k]);
    let mut best: Option<(f64, Vec3)> = None;
    let a = dot(dp, dp);
    if a > 1e-12 {
        let b = dot(pp, dp);
        let disc = b * b - a * (dot(pp, pp) - r * r);
        if disc >= 0.0 {
            let t = (-b - disc.sqrt()) / a;
            if t > 1e-9 && (pu + t * du).abs() <= half {
                best = Some((t, [0, 1, 2].map(|k| (pp[k] + t * dp[k]) / r)));
            }
        }
    }
    if du.abs() > 1e-12 {
        for side in [-1.0, 1.0] {
            let t = (side * half - pu) / du;
            let q = [0, 1, 2].map(|k| pp[k] + t * dp[k]);
            if t > 1e-9 && dot(q, q) <= r * r && best.is_none_or(|b| t < b.0) {
                best = Some((t, u.map(|x| x * side)));
            }
        }
    }
    best
}

pub(super) fn vehicle(id: u16, x: f64, y: f64, yaw: f64, rng: &mut Rng) -> Object {
    let (l, w) = (rng.uniform(3.6, 5.2), rng.uniform(1.65, 2.0));
    let body_h = rng.uniform(0.75, 1.0);
    let cabin_h = rng.uniform(0.45, 0.65);
    let (clearance, h) = (0.18, 0.18 + body_h + cabin_h);
    let palette = [
        [0.75, 0.1, 0.1],
        [0.1, 0.2, 0.6],
        [0.85, 0.85, 0.85],
        [0.15, 0.15, 0.15],
        [0.7, 0.6, 0.1],
        [0.2, 0.5, 0.25],
    ];
    let colour = palette[(rng.next() % palette.len() as u64) as usize];
    let cabin_shift = rng.uniform(-0.15, 0.05) * l;
    let (s, c) = yaw.sin_cos();
    let parts = vec![
        Part::Box {
            c: [x, y, clearance + body_h / 2.0],
            h: [l / 2.0, w / 2.0, body_h / 2.0],
            yaw,
        },
        Part::Box {
            c: [
                x + c * cabin_shift,
                y + s * cabin_shift,
                clearance + body_h + cabin_h / 2.0,
            ],
            h: [0.28 * l, 0.45 * w, cabin_h / 2.0],
            yaw,
        },
    ];
    Object {
        id,
        category: Category::Vehicle,
        centre: [x, y, h / 2.0],
        size: [l, w, h],
        yaw,
        colour,
        parts,
        mats: Vec::new(),
        bound: ([x, y, h / 2.0], 0.5 * (l * l + w * w + h * h).sqrt()),
    }
}

pub(super) fn pedestrian(id: u16, x: f64, y: f64, yaw: f64, rng: &mut Rng) -> Object {
    let r = rng.uniform(0.18, 0.26);
    let body = rng.uniform(1.2, 1.55);
    let head = rng.uniform(0.1, 0.13);
    let h = body + 2.0 * head;
    let colour = [
        rng.uniform(0.2, 0.9),
        rng.uniform(0.2, 0.9),
        rng.uniform(0.2, 0.9),
    ];
    Object {
        id,
        category: Category::Pedestrian,
        centre: [x, y, h / 2.0],
        size: [2.0 * r, 2.0 * r, h],
        yaw,
        colour,
        parts: vec![
            Part::Cylinder {
                c: [x, y],
                r,
                z0: 0.0,
                z1: body,
            },
            Part::Sphere {
                c: [x, y, body + head],
                r: head,
            },
        ],
        mats: Vec::new(),
        bound: ([x, y, h / 2.0], (r * r + h * h / 4.0).sqrt() + 0.01),
    }
}

/// Objects of scene `index` for `seed`: 4–10 vehicles and 2–8 pedestrians, 0.5–20 m from the
/// ego car, not overlapping each other or the ego car.
pub fn scene_objects(seed: u64, index: u64) -> Vec<Object> {
    let mut rng = Rng::new(seed, index);
    let n_veh = 4 + (rng.next() % 7) as usize;
    let n_ped = 2 + (rng.next() % 7) as usize;
    let mut out: Vec<Object> = Vec::new();
    let mut footprints: Vec<([f64; 2], f64)> = vec![(EGO_CENTRE, 2.5)];
    populate(&mut rng, &mut out, &mut footprints, n_veh, n_ped);
    out
}

/// Adds `n_veh` vehicles and `n_ped` pedestrians at random places 0.5–20 m from the ego car's
/// outline, each clear of every circle in `footprints` (which it extends).
pub(super) fn populate(
    rng: &mut Rng,
    out: &mut Vec<Object>,
    footprints: &mut Vec<([f64; 2], f64)>,
    n_veh: usize,
    n_ped: usize,
) {
    for k in 0..n_veh + n_ped {
        let is_vehicle = k < n_veh;
        for _attempt in 0..50 {
            let angle = rng.uniform(-std::f64::consts::PI, std::f64::consts::PI);
            let gap = rng.uniform(0.5, 20.0);
            // From the ego car's outline outward along `angle` (its half-size ~2.35 × 0.9 m).
            let (s, c) = angle.sin_cos();
            let edge = (2.35 / c.abs().max(1e-9)).min(0.9 / s.abs().max(1e-9));
            let (x, y) = (
                EGO_CENTRE[0] + (edge + gap) * c,
                EGO_CENTRE[1] + (edge + gap) * s,
            );
            let yaw = rng.uniform(-std::f64::consts::PI, std::f64::consts::PI);
            let id = out.len() as u16 + 1;
            let obj = if is_vehicle {
                vehicle(id, x, y, yaw, rng)
            } else {
                pedestrian(id, x, y, yaw, rng)
            };
            let radius = 0.5 * obj.size[0].hypot(obj.size[1]);
            if footprints
                .iter()
                .all(|(p, r)| (p[0] - x).hypot(p[1] - y) > r + radius + 0.2)
            {
                footprints.push(([x, y], radius));
                out.push(obj);
                break;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn capsules_and_discs_are_hit_where_they_are() {
        let o = [0.0, 0.0, 0.0];
        // A capsule across the x axis at x = 5, radius 0.5: the ray along x meets it at 4.5.
        let c = Part::Capsule {
            a: [5.0, -2.0, 0.0],
            b: [5.0, 2.0, 0.0],
            r: 0.5,
        };
        let (t, n) = c.hit(o, [1.0, 0.0, 0.0]).unwrap();
        assert!(
            (t - 4.5).abs() < 1e-9 && (n[0] + 1.0).abs() < 1e-9,
            "{t} {n:?}"
        );
        // Its end cap: a ray along y at x = 5 meets the cap of b... from below: at y = -2.5.
        let (t, _) = c.hit([5.0, -10.0, 0.0], [0.0, 1.0, 0.0]).unwrap();
        assert!((t - 7.5).abs() < 1e-9, "{t}");
        assert!(c.hit(o, [0.0, 1.0, 0.0]).is_none());
        // A wheel (axis y, radius 0.3, half width 0.1) at x = 3: hit on its tread at 2.7,
        // and on its side cap from along the axis.
        let w = Part::Disc {
            c: [3.0, 0.0, 0.0],
            axis: [0.0, 1.0, 0.0],
            r: 0.3,
            half: 0.1,
        };
        let (t, n) = w.hit(o, [1.0, 0.0, 0.0]).unwrap();
        assert!(
            (t - 2.7).abs() < 1e-9 && (n[0] + 1.0).abs() < 1e-9,
            "{t} {n:?}"
        );
        let (t, n) = w.hit([3.0, -5.0, 0.1], [0.0, 1.0, 0.0]).unwrap();
        assert!(
            (t - 4.9).abs() < 1e-9 && (n[1] + 1.0).abs() < 1e-9,
            "{t} {n:?}"
        );
        assert!(w.hit([3.0, -5.0, 0.5], [0.0, 1.0, 0.0]).is_none());
    }
}

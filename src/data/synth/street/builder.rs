//! Objects built from parts in their own frame (x forward, y left, z up, origin on the
//! ground), placed at a ground point and heading.

use crate::data::synth::look::{Mat, Style, rand_colour};
use crate::data::synth::scene::{Category, Object, Part, Rng};
use crate::geometry::camera::Vec3;

/// Builds objects in a local frame (x forward, y left, z up, origin on the ground) and places
/// them: `at` is the ground position, `yaw` the heading.
pub(super) struct Builder {
    pub(super) at: [f64; 2],
    pub(super) yaw: f64,
    pub(super) parts: Vec<Part>,
    pub(super) mats: Vec<Mat>,
    random: Option<Rng>,
}

impl Builder {
    pub(super) fn new(at: [f64; 2], yaw: f64, style: Style, rng: &mut Rng) -> Builder {
        let random = (style == Style::Random).then(|| Rng::new(rng.next(), 77));
        Builder {
            at,
            yaw,
            parts: Vec::new(),
            mats: Vec::new(),
            random,
        }
    }
    pub(super) fn p(&self, l: Vec3) -> Vec3 {
        let d = self.dir(l);
        [self.at[0] + d[0], self.at[1] + d[1], d[2]]
    }
    pub(super) fn dir(&self, l: Vec3) -> Vec3 {
        let (s, c) = self.yaw.sin_cos();
        [c * l[0] - s * l[1], s * l[0] + c * l[1], l[2]]
    }
    /// Adds a part; under domain randomisation two thirds of them take a random colour.
    fn add(&mut self, part: Part, m: Mat) {
        self.parts.push(part);
        let m = match self.random.as_mut() {
            Some(r) => {
                if r.next().is_multiple_of(3) {
                    m
                } else {
                    Mat::Matte(rand_colour(r))
                }
            }
            None => m,
        };
        self.mats.push(m);
    }
    /// A box from local `lo` to `hi`.
    pub(super) fn cuboid(&mut self, lo: Vec3, hi: Vec3, m: Mat) {
        let c = [0, 1, 2].map(|k| (lo[k] + hi[k]) / 2.0);
        let h = [0, 1, 2].map(|k| (hi[k] - lo[k]).abs() / 2.0);
        self.add(
            Part::Box {
                c: self.p(c),
                h,
                yaw: self.yaw,
            },
            m,
        );
    }
    pub(super) fn capsule(&mut self, a: Vec3, b: Vec3, r: f64, m: Mat) {
        self.add(
            Part::Capsule {
                a: self.p(a),
                b: self.p(b),
                r,
            },
            m,
        );
    }
    pub(super) fn disc(&mut self, c: Vec3, axis: Vec3, r: f64, half: f64, m: Mat) {
        self.add(
            Part::Disc {
                c: self.p(c),
                axis: self.dir(axis),
                r,
                half,
            },
            m,
        );
    }
    pub(super) fn sphere(&mut self, c: Vec3, r: f64, m: Mat) {
        self.add(Part::Sphere { c: self.p(c), r }, m);
    }
    pub(super) fn post(&mut self, x: f64, y: f64, z1: f64, r: f64, m: Mat) {
        self.disc([x, y, z1 / 2.0], [0.0, 0.0, 1.0], r, z1 / 2.0, m);
    }
    pub(super) fn finish(self, id: u16, category: Category, size: Vec3) -> Object {
        let centre = [self.at[0], self.at[1], size[2] / 2.0];
        // The bounding sphere holds every part (a lamp's arm, a cyclist's wheels reach past
        // `size`, which is only the annotated box).
        let radius = self
            .parts
            .iter()
            .map(|p| {
                let (c, r) = p.sphere();
                let d = [0, 1, 2].map(|k| c[k] - centre[k]);
                (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() + r
            })
            .fold(0.0, f64::max);
        Object {
            id,
            category,
            centre,
            size,
            yaw: crate::geometry::shape::wrap_angle(self.yaw),
            colour: [0.5; 3],
            parts: self.parts,
            mats: self.mats,
            bound: (centre, radius),
        }
    }
}

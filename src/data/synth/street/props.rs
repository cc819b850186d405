//! What a detector must not report: kerbs, buildings (or hedges and fences), lamp posts,
//! trees, sign poles, traffic lights, bollards, bins, parked bicycles, billboards, shelters,
//! and (style random) random shapes.

use super::builder::Builder;
use super::people::bicycle;
use super::{Footprint, colour_or_any, footprint, weighted};
use crate::data::synth::look::{Look, Mat, Style, rand_colour};
use crate::data::synth::scene::{Category, EGO_CENTRE, Object, Rng};
use crate::geometry::camera::Vec3;

/// The street's props: buildings, pavement furniture, trees, and random shapes (style random).
pub(super) fn props(look: &Look, rng: &mut Rng, style: Style) -> (Vec<Object>, Vec<Footprint>) {
    let mut out = Vec::new();
    let mut taken = Vec::new();
    let along = |l: &Look, a: f64, v: f64| l.world(a, v);
    let street_yaw = look.axis[1].atan2(look.axis[0]);
    let edge = look.road_half + 0.15;
    // Kerbs: long low boxes along both road edges.
    for side in [-1.0, 1.0] {
        let at = along(look, 0.0, side * (look.road_half + 0.07));
        let mut b = Builder::new(at, street_yaw, style, rng);
        b.cuboid(
            [-60.0, -0.08, 0.0],
            [60.0, 0.08, 0.12],
            Mat::Matte([0.6, 0.6, 0.58]),
        );
        out.push(b.finish(0, Category::Vehicle, [120.0, 0.16, 0.12]));
    }
    // Buildings behind the pavement on each side (sometimes open ground with a hedge or fence).
    for side in [-1.0f64, 1.0] {
        let front = edge
            + look.pavement
            + if look.grass {
                rng.uniform(2.0, 6.0)
            } else {
                0.0
            };
        if rng.next().is_multiple_of(5) {
            let at = along(look, 0.0, side * (front + 0.3));
            let mut b = Builder::new(at, street_yaw, style, rng);
            if rng.next().is_multiple_of(2) {
                b.cuboid(
                    [-40.0, -0.4, 0.0],
                    [40.0, 0.4, rng.uniform(0.8, 1.8)],
                    Mat::Foliage([0.12, 0.3, 0.1]),
                );
            } else {
                let c = rand_colour(rng).map(|c| 0.2 + 0.4 * c);
                b.cuboid(
                    [-40.0, -0.03, 0.0],
                    [40.0, 0.03, rng.uniform(1.0, 2.0)],
                    Mat::Matte(c),
                );
            }
            out.push(b.finish(0, Category::Vehicle, [80.0, 0.8, 2.0]));
            continue;
        }
        let mut a = rng.uniform(-45.0, -35.0);
        while a < 45.0 {
            let width = rng.uniform(6.0, 22.0);
            let depth = rng.uniform(8.0, 14.0);
            let height = rng.uniform(3.5, 16.0);
            let wall = colour_or_any(
                rng,
                &[
                    ([0.72, 0.66, 0.58], 3),
                    ([0.55, 0.3, 0.22], 3),
                    ([0.85, 0.85, 0.82], 2),
                    ([0.4, 0.42, 0.45], 2),
                ],
                1,
            );
            let at = along(look, a + width / 2.0, side * (front + depth / 2.0));
            let mut b = Builder::new(at, street_yaw, style, rng);
            let facade = Mat::Facade {
                wall,
                window: [0.1, 0.12, 0.14],
                sign: rand_colour(rng),
                bay: rng.uniform(1.4, 3.0),
                floor: rng.uniform(2.8, 3.6),
                seed: rng.next(),
            };
            b.cuboid(
                [-width / 2.0, -depth / 2.0, 0.0],
                [width / 2.0, depth / 2.0, height],
                facade,
            );
            out.push(b.finish(0, Category::Vehicle, [width, depth, height]));
            a += width
                + if rng.next().is_multiple_of(4) {
                    rng.uniform(1.0, 5.0)
                } else {
                    0.0
                };
        }
    }
    // Pavement furniture, both sides, at random spacing.
    for side in [-1.0f64, 1.0] {
        let mut a = rng.uniform(-40.0, -30.0);
        while a < 40.0 {
            let v = side * (edge + rng.uniform(0.35, 0.9));
            let at = along(look, a, v);
            let kind = rng.next() % 100;
            let mut b = Builder::new(at, street_yaw, style, rng);
            let grey = Mat::Paint {
                base: [0.35, 0.37, 0.38],
                gloss: 0.3,
            };
            let size: Vec3 = if kind < 20 {
                // A lamp post with its arm and head.
                let hgt = rng.uniform(4.5, 8.0);
                b.post(0.0, 0.0, hgt, 0.07, grey);
                b.capsule([0.0, 0.0, hgt], [0.0, -side * 1.2, hgt + 0.2], 0.05, grey);
                b.cuboid(
                    [-0.15, -side * 1.2 - 0.3, hgt],
                    [0.15, -side * 1.2 + 0.3, hgt + 0.15],
                    Mat::Glow([0.9, 0.85, 0.7]),
                );
                [0.4, 2.6, hgt + 0.4]
            } else if kind < 35 {
                // A tree: trunk and canopy.
                let hgt = rng.uniform(3.0, 7.0);
                let r = rng.uniform(1.2, 2.6);
                b.post(
                    0.0,
                    0.0,
                    hgt - r * 0.6,
                    rng.uniform(0.1, 0.2),
                    Mat::Matte([0.25, 0.18, 0.12]),
                );
                let leaves = [
                    0.1 + rng.uniform(0.0, 0.15),
                    0.28 + rng.uniform(0.0, 0.15),
                    0.08,
                ];
                b.sphere([0.0, 0.0, hgt], r, Mat::Foliage(leaves));
                b.sphere([0.3, 0.4, hgt + r * 0.5], r * 0.7, Mat::Foliage(leaves));
                [2.0 * r + 0.6, 2.0 * r + 0.8, hgt + r * 1.3]
            } else if kind < 47 {
                // A sign pole, or traffic lights.
                let hgt = rng.uniform(2.2, 3.5);
                b.post(0.0, 0.0, hgt, 0.04, grey);
                if rng.next().is_multiple_of(2) {
                    let face = weighted(
                        rng,
                        &[
                            ([0.8, 0.1, 0.1], 2),
                            ([0.1, 0.3, 0.75], 2),
                            ([0.9, 0.9, 0.9], 1),
                        ],
                    );
                    b.disc(
                        [0.0, 0.0, hgt],
                        [0.0, -side, 0.0],
                        0.32,
                        0.02,
                        Mat::Glow(face),
                    );
                } else {
                    b.cuboid(
                        [-0.15, -0.15, hgt - 0.9],
                        [0.15, 0.15, hgt],
                        Mat::Matte([0.08; 3]),
                    );
                    let on = rng.next() % 3;
                    for (k, c) in [[0.9, 0.1, 0.1], [0.9, 0.7, 0.1], [0.1, 0.9, 0.3]]
                        .into_iter()
                        .enumerate()
                    {
                        let glow = if k as u64 == on {
                            c
                        } else {
                            c.map(|x| x * 0.2)
                        };
                        b.sphere(
                            [0.0, -side * 0.16, hgt - 0.17 - 0.27 * k as f64],
                            0.09,
                            Mat::Glow(glow),
                        );
                    }
                }
                [0.7, 0.7, hgt]
            } else if kind < 62 {
                // A row of bollards.
                let n = 2 + rng.next() % 5;
                for k in 0..n {
                    b.post(k as f64 * 1.4, 0.0, rng.uniform(0.7, 1.0), 0.1, grey);
                }
                [1.4 * n as f64, 0.3, 1.0]
            } else if kind < 72 {
                // A bin.
                let c = colour_or_any(rng, &[([0.1, 0.3, 0.15], 2), ([0.15, 0.15, 0.15], 2)], 1);
                b.cuboid(
                    [-0.35, -0.35, 0.0],
                    [0.35, 0.35, rng.uniform(0.9, 1.2)],
                    Mat::Matte(c),
                );
                [0.8, 0.8, 1.2]
            } else if kind < 84 {
                // Parked bicycles (no rider): what a detector must not call a person.
                let n = 1 + rng.next() % 3;
                for k in 0..n {
                    let yaw_off = std::f64::consts::FRAC_PI_2;
                    let at_k = along(look, a + k as f64 * 0.7, v);
                    let mut bb = Builder::new(at_k, street_yaw + yaw_off, style, rng);
                    bicycle(&mut bb, 0.0);
                    out.push(bb.finish(0, Category::Vehicle, [1.8, 0.6, 1.1]));
                }
                [0.7 * n as f64 + 1.0, 1.8, 1.1]
            } else if kind < 92 {
                // A billboard on two legs.
                let (bw, bh) = (rng.uniform(1.5, 3.5), rng.uniform(1.0, 2.2));
                b.post(-bw / 2.0 + 0.1, 0.0, 1.2, 0.05, grey);
                b.post(bw / 2.0 - 0.1, 0.0, 1.2, 0.05, grey);
                b.cuboid(
                    [-bw / 2.0, -0.06, 1.2],
                    [bw / 2.0, 0.06, 1.2 + bh],
                    Mat::Glow(rand_colour(rng)),
                );
                [bw, 0.2, 1.2 + bh]
            } else {
                // A bus stop shelter: posts and a roof.
                b.post(-1.5, 0.0, 2.4, 0.04, grey);
                b.post(1.5, 0.0, 2.4, 0.04, grey);
                b.cuboid(
                    [-1.6, -0.7, 2.4],
                    [1.6, 0.7, 2.5],
                    Mat::Matte([0.3, 0.32, 0.33]),
                );
                b.cuboid(
                    [-1.5, 0.55, 0.1],
                    [1.5, 0.6, 2.3],
                    Mat::Glass([0.3, 0.35, 0.35]),
                );
                [3.2, 1.4, 2.5]
            };
            if !b.parts.is_empty() {
                taken.push(footprint(at, size, street_yaw));
                out.push(b.finish(0, Category::Vehicle, size));
            }
            a += rng.uniform(3.0, 12.0);
        }
    }
    if style == Style::Random {
        // Random shapes standing about, anywhere off the ego car.
        for _ in 0..(4 + rng.next() % 10) {
            let at = [rng.uniform(-18.0, 20.0), rng.uniform(-18.0, 18.0)];
            if (at[0] - EGO_CENTRE[0]).hypot(at[1]) < 3.5 {
                continue;
            }
            let mut b = Builder::new(at, rng.uniform(0.0, 6.3), style, rng);
            let c = Mat::Matte(rand_colour(rng));
            let (sx, sy, sz) = (
                rng.uniform(0.2, 2.5),
                rng.uniform(0.2, 2.5),
                rng.uniform(0.2, 3.0),
            );
            match rng.next() % 3 {
                0 => b.cuboid([-sx / 2.0, -sy / 2.0, 0.0], [sx / 2.0, sy / 2.0, sz], c),
                1 => b.sphere([0.0, 0.0, sz / 2.0 + 0.1], sz / 2.0, c),
                _ => b.post(0.0, 0.0, sz, sx / 4.0, c),
            }
            taken.push(footprint(at, [sx, sy, sz], b.yaw));
            out.push(b.finish(0, Category::Vehicle, [sx, sy, sz]));
        }
    }
    (out, taken)
}

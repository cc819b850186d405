//! People: head, torso, arms and legs in walking or standing poses, children to adults,
//! with bags, prams or bicycles (cyclists).

use super::builder::Builder;
use super::{colour_or_any, weighted};
use crate::data::synth::look::{Mat, Style, mix, rand_colour};
use crate::data::synth::scene::{Category, Object, Rng};
use crate::geometry::camera::Vec3;

/// A person: head, torso, arms and legs in a walking or standing pose; sometimes a bag, a
/// pram or a bicycle (a cyclist), all one instance.
pub(super) fn person(id: u16, at: [f64; 2], yaw: f64, style: Style, rng: &mut Rng) -> Object {
    let (child, height, build) = stature(rng);
    let s = height / 1.75;
    let top = colour_or_any(
        rng,
        &[
            ([0.08, 0.08, 0.1], 5),
            ([0.85, 0.85, 0.85], 2),
            ([0.15, 0.2, 0.4], 3),
            ([0.5, 0.1, 0.1], 2),
        ],
        5,
    );
    let bottom = colour_or_any(
        rng,
        &[
            ([0.1, 0.12, 0.2], 6),
            ([0.08, 0.08, 0.08], 4),
            ([0.45, 0.4, 0.35], 2),
        ],
        2,
    );
    let stripes = if rng.next().is_multiple_of(4) {
        rng.uniform(0.04, 0.12)
    } else {
        0.0
    };
    let shirt = Mat::Cloth {
        a: top,
        b: mix(top, [1.0; 3], 0.6),
        scale: stripes,
    };
    let trousers = Mat::Cloth {
        a: bottom,
        b: bottom,
        scale: 0.0,
    };
    let (skin, hair) = skin_and_hair(rng);
    let cyclist = !child && rng.next().is_multiple_of(8);
    let mut b = Builder::new(at, yaw, style, rng);
    let head_r = 0.11 * s;
    let (hip, shoulder) = (0.52 * height, 0.81 * height);
    let leg = hip - 0.04;
    let phase = if cyclist {
        0.0
    } else {
        rng.uniform(-0.45, 0.45)
    };
    let lean = if cyclist { 0.5 } else { 0.0 };
    let neck = [0.0 + lean * 0.35, 0.0, shoulder + 0.04 * s];
    b.capsule(
        [0.0, 0.0, hip + 0.05],
        [neck[0], 0.0, shoulder - 0.04],
        0.12 * s * build,
        shirt,
    );
    let head_c = [neck[0] + 0.02, 0.0, neck[2] + head_r * 1.1];
    b.sphere(
        head_c,
        head_r,
        Mat::Head {
            skin,
            hair,
            hair_z: head_c[2] + head_r * 0.35,
        },
    );
    for side in [-1.0f64, 1.0] {
        let a = side * phase;
        let hy = side * 0.09 * s * build;
        let foot = if cyclist {
            [0.25 + side * 0.1, hy * 0.9, 0.25 + side * 0.12]
        } else {
            [leg * a.sin(), hy, 0.06]
        };
        b.capsule([0.0, hy, hip], foot, 0.065 * s * build, trousers);
        b.cuboid(
            [foot[0] - 0.04, hy - 0.05, foot[2] - 0.06],
            [foot[0] + 0.14 * s, hy + 0.05, foot[2] + 0.02],
            Mat::Matte([0.06, 0.05, 0.05]),
        );
        let sh = [neck[0] * 0.8, side * 0.2 * s * build, shoulder - 0.03];
        let arm = 0.36 * height;
        let hand = if cyclist {
            [0.55, side * 0.22, 1.0]
        } else {
            [
                sh[0] - arm * a.sin() * 0.8,
                sh[1] + side * 0.03,
                sh[2] - arm * a.cos(),
            ]
        };
        b.capsule(sh, hand, 0.045 * s * build, shirt);
        if side > 0.0 && !cyclist && rng.next().is_multiple_of(5) {
            hand_bag(&mut b, hand, rng);
        }
    }
    let mut size = [0.5 * s * build, 0.55 * s * build, height];
    if cyclist {
        bicycle(&mut b, 0.15);
        size = [1.8, 0.6, height];
    } else if !child && rng.next().is_multiple_of(25) {
        pram(&mut b, rng, false);
        size = [1.7, 0.6, height];
    }
    b.finish(id, Category::Pedestrian, size)
}

/// A person's draws that both figures share: a child one time in seven, the standing height
/// (m), and a build (width factor).
pub(super) fn stature(rng: &mut Rng) -> (bool, f64, f64) {
    let child = rng.next().is_multiple_of(7);
    let height = if child {
        rng.uniform(0.95, 1.4)
    } else {
        rng.uniform(1.5, 1.95)
    };
    (child, height, rng.uniform(0.85, 1.25))
}

/// Skin and hair colours.
pub(super) fn skin_and_hair(rng: &mut Rng) -> ([f64; 3], [f64; 3]) {
    let skin = weighted(
        rng,
        &[
            ([0.85, 0.67, 0.55], 3),
            ([0.6, 0.43, 0.32], 2),
            ([0.35, 0.24, 0.17], 2),
        ],
    );
    let hair = weighted(
        rng,
        &[
            ([0.05, 0.04, 0.03], 4),
            ([0.35, 0.22, 0.1], 2),
            ([0.7, 0.6, 0.4], 1),
            ([0.5, 0.5, 0.5], 1),
        ],
    );
    (skin, hair)
}

/// A bag held in the hand at `hand` (local frame).
pub(super) fn hand_bag(b: &mut Builder, hand: Vec3, rng: &mut Rng) {
    let bag = rand_colour(rng).map(|c| c * 0.6);
    b.cuboid(
        [hand[0] - 0.1, hand[1], hand[2] - 0.3],
        [hand[0] + 0.12, hand[1] + 0.1, hand[2] - 0.02],
        Mat::Matte(bag),
    );
}

/// A pram pushed ahead of a person at the origin: its body, with `handles` its two handles
/// in the hands' reach, and four wheels (the person's box becomes 1.7 × 0.6 m with it). The
/// parts go in this order: under domain randomisation each part draws its colour in turn.
pub(super) fn pram(b: &mut Builder, rng: &mut Rng, handles: bool) {
    let c = rand_colour(rng).map(|c| c * 0.5);
    b.cuboid([0.55, -0.28, 0.35], [1.2, 0.28, 0.85], Mat::Matte(c));
    if handles {
        for y in [-0.25, 0.25] {
            b.capsule([0.55, y, 0.85], [0.3, y, 1.0], 0.015, Mat::Matte([0.1; 3]));
        }
    }
    for x in [0.62, 1.12] {
        for y in [-0.26, 0.26] {
            b.disc(
                [x, y, 0.12],
                [0.0, 1.0, 0.0],
                0.12,
                0.02,
                Mat::Matte([0.05; 3]),
            );
        }
    }
}

/// A bicycle along local x, its middle at `x0`.
pub(super) fn bicycle(b: &mut Builder, x0: f64) {
    let frame = Mat::Paint {
        base: [0.1, 0.1, 0.1].map(|c: f64| c + 0.5 * (x0.abs() * 7.0).fract()),
        gloss: 0.4,
    };
    let tyre = Mat::Matte([0.03; 3]);
    for x in [x0 - 0.52, x0 + 0.52] {
        b.disc([x, 0.0, 0.34], [0.0, 1.0, 0.0], 0.34, 0.018, tyre);
    }
    b.capsule([x0 - 0.52, 0.0, 0.34], [x0 - 0.05, 0.0, 0.82], 0.02, frame);
    b.capsule([x0 - 0.05, 0.0, 0.82], [x0 + 0.45, 0.0, 0.85], 0.02, frame);
    b.capsule([x0 - 0.1, 0.0, 0.34], [x0 + 0.45, 0.0, 0.85], 0.02, frame);
    b.capsule([x0 + 0.52, 0.0, 0.34], [x0 + 0.45, 0.0, 1.0], 0.02, frame);
    b.capsule(
        [x0 + 0.45, -0.25, 1.0],
        [x0 + 0.45, 0.25, 1.0],
        0.015,
        frame,
    );
}

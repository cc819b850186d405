//! Detailed people (`synth --people detailed`): a figure with a real silhouette. Shoulders
//! wider than hips and the torso wider than deep, a neck, jointed arms and legs (knees and
//! elbows solved so the feet stand on the ground and a cyclist's hands hold the bars), hands,
//! hair short or long, hats, skirts, shorts, long coats, backpacks and bags carried.
//! [`super::people::person`] is the simpler figure the bundled graphs first learned; it stays
//! the default so that the held-out sets drawn with it keep their numbers.

use super::builder::Builder;
use super::colour_or_any;
use super::people::{bicycle, hand_bag, pram, skin_and_hair, stature};
use crate::data::synth::look::{Mat, Style, mix, rand_colour};
use crate::data::synth::scene::{Category, Object, Rng, dot, sub};
use crate::geometry::camera::Vec3;

fn add(a: Vec3, b: Vec3, t: f64) -> Vec3 {
    [0, 1, 2].map(|k| a[k] + b[k] * t)
}

fn norm(v: Vec3) -> f64 {
    dot(v, v).sqrt()
}

/// The middle joint (knee, elbow) of a limb from `a` to `c` with segment lengths `l1`, `l2`,
/// bent towards `hint`. A target out of reach leaves the limb reaching towards it, all but
/// straight (bent as for 0.999 of its length).
pub(super) fn joint(a: Vec3, c: Vec3, l1: f64, l2: f64, hint: Vec3) -> Vec3 {
    let d = sub(c, a);
    let len = norm(d).max(1e-6);
    let u = d.map(|x| x / len);
    let reach = len.min((l1 + l2) * 0.999).max((l1 - l2).abs() + 1e-6);
    let along = (l1 * l1 - l2 * l2 + reach * reach) / (2.0 * reach);
    let up = (l1 * l1 - along * along).max(0.0).sqrt();
    let h = dot(hint, u);
    let w = [0, 1, 2].map(|k| hint[k] - h * u[k]);
    let wn = norm(w);
    if wn < 1e-9 {
        return add(a, u, l1);
    }
    add(add(a, u, along), w.map(|x| x / wn), up)
}

/// What a figure wears below the waist.
#[derive(Clone, Copy, PartialEq)]
enum Lower {
    Trousers,
    Shorts,
    Skirt,
    Coat,
}

/// A detailed person; the arguments are those of [`super::people::person`].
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
            ([0.35, 0.33, 0.3], 2),
            ([0.3, 0.35, 0.2], 1),
            ([0.75, 0.6, 0.3], 1),
        ],
        5,
    );
    let bottom = colour_or_any(
        rng,
        &[
            ([0.12, 0.17, 0.32], 6),
            ([0.08, 0.08, 0.08], 5),
            ([0.45, 0.4, 0.35], 2),
            ([0.3, 0.3, 0.32], 2),
        ],
        2,
    );
    let pattern = match rng.next() % 6 {
        0 => rng.uniform(0.03, 0.07), // stripes
        1 => rng.uniform(0.09, 0.16), // checks
        _ => 0.0,
    };
    let shirt = Mat::Cloth {
        a: top,
        b: mix(top, [1.0; 3], 0.55),
        scale: pattern,
    };
    let legs = Mat::Cloth {
        a: bottom,
        b: bottom,
        scale: 0.0,
    };
    let (skin_c, hair) = skin_and_hair(rng);
    let skin = Mat::Matte(skin_c);
    let warm = style == Style::Sunny;
    let lower = match rng.next() % 10 {
        0 | 1 if !child => Lower::Coat,
        2 => Lower::Skirt,
        3 if warm => Lower::Shorts,
        _ => Lower::Trousers,
    };
    let short_sleeves = warm && rng.next().is_multiple_of(3);
    let cyclist = !child && rng.next().is_multiple_of(8);
    let phone = !cyclist && rng.next().is_multiple_of(8);
    let phase = if cyclist {
        0.0
    } else if rng.next().is_multiple_of(3) {
        rng.uniform(-0.08, 0.08) // standing
    } else {
        rng.uniform(0.2, 0.42)
            * if rng.next().is_multiple_of(2) {
                1.0
            } else {
                -1.0
            }
    };
    let mut b = Builder::new(at, yaw, style, rng);

    // Proportions (fractions of the standing height; a child's head is larger).
    let head_r = if child { 0.07 } else { 0.062 } * height;
    let leg = 0.49 * height;
    let (thigh, shin) = (0.52 * leg, 0.48 * leg);
    let ankle = 0.07 * s;
    // Walking lowers the hips so that both straight legs reach the ground.
    let hip = ankle + leg * phase.cos() * 0.995;
    let torso = 0.29 * height;
    let shoulder_z = hip + torso;
    let (hip_w, sh_w) = (0.085 * height * build, 0.112 * height * build);
    let lean = if cyclist { 0.35 } else { 0.0 };
    let sh_x = lean * torso;

    // The torso: two capsules side by side (wider than deep), spreading from the hips to the
    // shoulders, and a pelvis across the hips; a long coat hangs from the waist to the knees.
    let tr = 0.058 * height * build;
    for side in [-1.0, 1.0] {
        b.capsule(
            [0.0, side * (hip_w - tr * 0.6), hip + 0.04 * s],
            [sh_x, side * (sh_w - tr * 0.9), shoulder_z - tr * 0.6],
            tr,
            shirt,
        );
    }
    b.capsule(
        [0.0, -hip_w + 0.05 * s, hip],
        [0.0, hip_w - 0.05 * s, hip],
        0.075 * s * build,
        if lower == Lower::Coat { shirt } else { legs },
    );
    let neck_z = shoulder_z + 0.035 * height;
    b.capsule(
        [sh_x, 0.0, shoulder_z - 0.04 * s],
        [sh_x + 0.01, 0.0, neck_z],
        0.042 * s,
        skin,
    );
    let head = [sh_x + 0.02 * s, 0.0, neck_z + head_r * 0.85];
    let (long_hair, hat, bald) = (
        rng.next().is_multiple_of(4),
        rng.next().is_multiple_of(9),
        !child && rng.next().is_multiple_of(12),
    );
    b.sphere(
        head,
        head_r,
        Mat::Head {
            skin: skin_c,
            hair,
            hair_z: if bald {
                head[2] + head_r * 2.0
            } else {
                head[2] + head_r * 0.3
            },
        },
    );
    if long_hair && !hat {
        b.capsule(
            [head[0] - head_r * 0.35, 0.0, head[2]],
            [head[0] - head_r * 0.5, 0.0, shoulder_z - 0.02 * s],
            head_r * 0.75,
            Mat::Matte(hair),
        );
    }
    if hat {
        let c = rand_colour(rng).map(|c| c * 0.5);
        b.disc(
            [head[0], 0.0, head[2] + head_r * 0.55],
            [0.0, 0.0, 1.0],
            head_r * 1.08,
            head_r * 0.35,
            Mat::Matte(c),
        );
    }
    if lower == Lower::Coat {
        b.disc(
            [0.0, 0.0, (hip + 0.04 + ankle + shin * 0.9) / 2.0],
            [0.0, 0.0, 1.0],
            hip_w + 0.05 * s,
            (hip + 0.04 - ankle - shin * 0.9) / 2.0,
            shirt,
        );
    }
    if lower == Lower::Skirt {
        b.disc(
            [0.0, 0.0, hip - 0.1 * s],
            [0.0, 0.0, 1.0],
            hip_w + 0.03 * s,
            0.14 * s,
            legs,
        );
    }

    // Legs: hip, knee and ankle; the rear foot on its toes, the knees bending forward.
    let foot_shoe = Mat::Matte([0.06, 0.05, 0.05]);
    for side in [-1.0f64, 1.0] {
        let a = side * phase;
        let hj = [0.0, side * (hip_w - 0.045 * s), hip];
        let foot = if cyclist {
            // On the pedals around the crank, one forward, one back.
            [0.05 + side * 0.15, side * 0.1, 0.3 + side * 0.1]
        } else {
            let rear = a < -0.1;
            [
                leg * a.sin() * if rear { 0.85 } else { 1.0 },
                hj[1],
                if rear { ankle + 0.06 * s } else { ankle },
            ]
        };
        let knee = joint(hj, foot, thigh, shin, [1.0, 0.0, 0.0]);
        let shin_mat = if lower == Lower::Shorts || lower == Lower::Skirt {
            skin
        } else {
            legs
        };
        let thigh_mat = match lower {
            Lower::Trousers | Lower::Shorts => legs,
            Lower::Skirt => skin,
            Lower::Coat => shirt,
        };
        b.capsule(hj, knee, 0.068 * s * build, thigh_mat);
        b.capsule(knee, foot, 0.05 * s * build, shin_mat);
        b.cuboid(
            [foot[0] - 0.04 * s, hj[1] - 0.045 * s, foot[2] - ankle],
            [foot[0] + 0.15 * s, hj[1] + 0.045 * s, foot[2] + 0.02],
            foot_shoe,
        );
    }

    // Arms: shoulder, elbow, hand; swinging against the legs, holding the bars, or a phone.
    let (upper, fore) = (0.19 * height, 0.16 * height);
    for side in [-1.0f64, 1.0] {
        let sj = [sh_x, side * sh_w, shoulder_z - 0.03 * s];
        let hand = if cyclist {
            [0.6, side * 0.24, 1.0]
        } else if phone && side > 0.0 {
            [sj[0] + 0.25 * s, side * 0.06, sj[2] - 0.2 * s]
        } else {
            let c = -side * phase * 0.9;
            let l = upper + fore * 0.95;
            [
                sj[0] + l * c.sin() + 0.04 * s,
                sj[1] + side * 0.03 * s,
                sj[2] - l * c.cos(),
            ]
        };
        let elbow = joint(sj, hand, upper, fore, [-1.0, side * 0.4, 0.0]);
        b.capsule(sj, elbow, 0.048 * s * build, shirt);
        b.capsule(
            elbow,
            hand,
            0.04 * s * build,
            if short_sleeves { skin } else { shirt },
        );
        b.sphere(hand, 0.045 * s, skin);
        if side > 0.0 && !cyclist && !phone && rng.next().is_multiple_of(6) {
            hand_bag(&mut b, hand, rng);
        }
    }
    if !child && rng.next().is_multiple_of(6) {
        // A backpack.
        let c = rand_colour(rng).map(|c| c * 0.45);
        b.cuboid(
            [-0.1 * s - 0.16, -0.15 * s, shoulder_z - 0.45 * s],
            [-0.06 * s, 0.15 * s, shoulder_z - 0.03],
            Mat::Matte(c),
        );
    }

    let mut size = [0.5 * s * build, 0.55 * s * build, head[2] + head_r];
    if cyclist {
        bicycle(&mut b, 0.15);
        size = [1.8, 0.6, size[2]];
    } else if !child && rng.next().is_multiple_of(25) {
        pram(&mut b, rng, true);
        size = [1.7, 0.6, size[2]];
    }
    b.finish(id, Category::Pedestrian, size)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn joints_keep_the_segment_lengths_and_bend_towards_the_hint() {
        let (a, c) = ([0.0, 0.0, 1.0], [0.2, 0.0, 0.1]);
        let k = joint(a, c, 0.5, 0.45, [1.0, 0.0, 0.0]);
        let d = |p: Vec3, q: Vec3| norm(sub(p, q));
        assert!((d(a, k) - 0.5).abs() < 1e-9, "{k:?}");
        assert!((d(k, c) - 0.45).abs() < 1e-9, "{k:?}");
        // The knee lies forward of the line from hip to ankle.
        assert!(k[0] > 0.1 + 0.1 * (1.0 - k[2]), "{k:?}");
        // Out of reach: towards the target, all but straight (within 0.05 of the line).
        let s = joint(a, [0.0, 0.0, -2.0], 0.5, 0.45, [1.0, 0.0, 0.0]);
        assert!(
            s[0] > 0.0 && s[0] < 0.05 && (s[2] - 0.5).abs() < 1e-3,
            "{s:?}"
        );
    }

    #[test]
    fn figures_stand_on_the_ground_at_their_height() {
        use crate::data::synth::scene::Part;
        let mut rng = Rng::new(9, 1);
        let mut walkers = 0;
        for id in 1..200u16 {
            let o = person(id, [3.0, 1.0], 0.7, Style::Sunny, &mut rng);
            assert!((0.9..2.0).contains(&o.size[2]), "height {}", o.size[2]);
            assert!(o.parts.len() >= 14, "{} parts", o.parts.len());
            let mut shoe = f64::MAX;
            for p in &o.parts {
                let bottom = match *p {
                    Part::Box { c, h, .. } => {
                        shoe = shoe.min(c[2] - h[2]);
                        c[2] - h[2]
                    }
                    Part::Capsule { a, b, r } => a[2].min(b[2]) - r,
                    Part::Sphere { c, r } => c[2] - r,
                    _ => 0.0,
                };
                assert!(bottom > -1e-9, "figure {id}: {p:?} below the ground");
            }
            if o.size[0] < 1.0 {
                // Not a cyclist or a pram: a shoe on the ground.
                walkers += 1;
                assert!(shoe.abs() < 1e-9, "figure {id}: lowest shoe at {shoe}");
            }
        }
        assert!(walkers > 150, "{walkers}");
    }
}

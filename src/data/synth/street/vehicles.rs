//! Vehicles from parts: hatchback, saloon, SUV, van, bus, truck; body, cabin with windows
//! and pillars, wheels with tyres and rims, mirrors, lights and number plates.

use super::builder::Builder;
use super::{colour_or_any, weighted};
use crate::data::synth::look::{Mat, Style};
use crate::data::synth::scene::{Category, Object, Rng};

/// Paint colours in about the real-world mix (white, black, grey and silver most).
const PAINT: [([f64; 3], u32); 9] = [
    ([0.88, 0.88, 0.87], 26),
    ([0.05, 0.05, 0.06], 20),
    ([0.38, 0.39, 0.41], 16),
    ([0.66, 0.67, 0.69], 13),
    ([0.08, 0.16, 0.45], 9),
    ([0.55, 0.05, 0.05], 8),
    ([0.12, 0.25, 0.15], 3),
    ([0.55, 0.4, 0.22], 3),
    ([0.85, 0.6, 0.05], 2),
];

#[derive(Clone, Copy)]
enum Body {
    Hatch,
    Saloon,
    Suv,
    Van,
    Bus,
    Truck,
}

pub(super) fn vehicle(id: u16, at: [f64; 2], yaw: f64, style: Style, rng: &mut Rng) -> Object {
    let body = weighted(
        rng,
        &[
            (Body::Hatch, 26),
            (Body::Saloon, 24),
            (Body::Suv, 22),
            (Body::Van, 14),
            (Body::Bus, 6),
            (Body::Truck, 8),
        ],
    );
    let u = |rng: &mut Rng, a: f64, b: f64| rng.uniform(a, b);
    let (l, w, h) = match body {
        Body::Hatch => (u(rng, 3.7, 4.3), u(rng, 1.68, 1.8), u(rng, 1.42, 1.55)),
        Body::Saloon => (u(rng, 4.4, 4.95), u(rng, 1.75, 1.86), u(rng, 1.38, 1.5)),
        Body::Suv => (u(rng, 4.3, 4.9), u(rng, 1.8, 1.96), u(rng, 1.62, 1.8)),
        Body::Van => (u(rng, 4.6, 5.6), u(rng, 1.9, 2.05), u(rng, 1.9, 2.5)),
        Body::Bus => (u(rng, 9.5, 12.0), 2.5, u(rng, 2.9, 3.2)),
        Body::Truck => (u(rng, 6.5, 9.0), u(rng, 2.3, 2.5), u(rng, 2.9, 3.5)),
    };
    let paint = if matches!(body, Body::Bus) {
        weighted(
            rng,
            &[
                ([0.75, 0.08, 0.06], 3),
                ([0.9, 0.9, 0.88], 2),
                ([0.1, 0.3, 0.6], 1),
            ],
        )
    } else {
        weighted(rng, &PAINT)
    };
    let shade = rng.uniform(0.9, 1.1);
    let paint = paint.map(|c| (c * shade).min(1.0));
    let gloss = rng.uniform(0.25, 0.8);
    let glass = [0.06, 0.07, 0.08].map(|c| c * rng.uniform(0.7, 1.6));
    let mut b = Builder::new(at, yaw, style, rng);
    let (hl, hw) = (l / 2.0, w / 2.0);
    let big = matches!(body, Body::Bus | Body::Truck);
    let wheel_r = if big { 0.5 } else { rng.uniform(0.3, 0.36) };
    let clear = wheel_r * 0.75;
    let belt = if big { 1.15 } else { (h * 0.6).clamp(0.8, 1.2) };
    let metal = Mat::Paint { base: paint, gloss };
    let tyre = Mat::Matte([0.04, 0.04, 0.045]);
    let rim = Mat::Paint {
        base: [0.6, 0.62, 0.64],
        gloss: 0.6,
    };
    // Wheels: a tyre and a rim that stands out of it a little.
    let axle = hl - if big { 1.6 } else { l * 0.19 };
    let rear_axle = if matches!(body, Body::Bus) {
        -hl + 2.6
    } else {
        -axle
    };
    for x in [axle, rear_axle] {
        for side in [-1.0, 1.0] {
            let y = side * (hw - 0.13);
            b.disc([x, y, wheel_r], [0.0, 1.0, 0.0], wheel_r, 0.11, tyre);
            b.disc(
                [x, y + side * 0.005, wheel_r],
                [0.0, 1.0, 0.0],
                wheel_r * 0.58,
                0.115,
                rim,
            );
        }
    }
    match body {
        Body::Bus => {
            b.cuboid([-hl, -hw, clear], [hl, hw, belt], metal);
            let band = Mat::Cabin {
                paint,
                glass,
                roof_z: h - 0.35,
                axis: [yaw.cos(), yaw.sin()],
                mid: at,
                half: hl * 1.3,
            };
            b.cuboid([-hl, -hw, belt], [hl, hw, h], band);
        }
        Body::Truck => {
            let cab = rng.uniform(1.8, 2.3);
            b.cuboid([hl - cab, -hw, clear], [hl, hw, belt], metal);
            let cmid = b.p([hl - cab / 2.0, 0.0, 0.0]);
            b.cuboid(
                [hl - cab, -hw, belt],
                [hl, hw, h * 0.85],
                Mat::Cabin {
                    paint,
                    glass,
                    roof_z: h * 0.85 - 0.3,
                    axis: [yaw.cos(), yaw.sin()],
                    mid: [cmid[0], cmid[1]],
                    half: cab / 2.0,
                },
            );
            let cargo = colour_or_any(rng, &[([0.9, 0.9, 0.9], 4), ([0.3, 0.35, 0.4], 1)], 2);
            b.cuboid(
                [-hl, -hw, clear + 0.3],
                [hl - cab - 0.15, hw, h],
                Mat::Matte(cargo),
            );
        }
        _ => {
            let (front, rear) = match body {
                Body::Hatch => (0.30, 0.05),
                Body::Saloon => (0.27, 0.2),
                Body::Suv => (0.24, 0.06),
                _ => (0.12, 0.02),
            };
            b.cuboid([-hl, -hw, clear], [hl, hw, belt], metal);
            // The cabin, narrower than the body, set back from the bonnet.
            let (c0, c1) = (-hl + rear * l, hl - front * l);
            let cmid = b.p([(c0 + c1) / 2.0, 0.0, 0.0]);
            let cabin = Mat::Cabin {
                paint,
                glass,
                roof_z: h - 0.07,
                axis: [yaw.cos(), yaw.sin()],
                mid: [cmid[0], cmid[1]],
                half: (c1 - c0) / 2.0,
            };
            b.cuboid([c0, -hw * 0.9, belt], [c1, hw * 0.9, h], cabin);
            // Mirrors.
            for side in [-1.0, 1.0] {
                b.cuboid(
                    [c1 - 0.25, side * hw * 0.9, belt],
                    [c1 - 0.1, side * (hw + 0.12), belt + 0.14],
                    metal,
                );
            }
        }
    }
    // Lights and number plates, front and back.
    let lz = if big { 0.7 } else { belt - 0.12 };
    for side in [-1.0, 1.0] {
        let y0 = side * (hw - 0.08);
        let y1 = side * (hw - 0.38);
        b.cuboid(
            [hl - 0.02, y0.min(y1), lz - 0.07],
            [hl + 0.02, y0.max(y1), lz + 0.07],
            Mat::Glow([0.95, 0.93, 0.85]),
        );
        b.cuboid(
            [-hl - 0.02, y0.min(y1), lz - 0.06],
            [-hl + 0.02, y0.max(y1), lz + 0.06],
            Mat::Glow([0.7, 0.05, 0.04]),
        );
    }
    let plate = weighted(rng, &[([0.92, 0.92, 0.9], 3), ([0.92, 0.8, 0.1], 1)]);
    let pz = clear + 0.18;
    b.cuboid(
        [hl, -0.26, pz],
        [hl + 0.025, 0.26, pz + 0.11],
        Mat::Matte(plate),
    );
    b.cuboid(
        [-hl - 0.025, -0.26, pz],
        [-hl, 0.26, pz + 0.11],
        Mat::Matte(plate),
    );
    b.finish(id, Category::Vehicle, [l + 0.05, w + 0.25, h])
}

//! How the street styles look: materials, the sun and sky, the ground of a street, and what
//! the camera adds (exposure, white balance, vignetting, the lens's image circle, noise, blur).
//!
//! Everything is procedural and seeded: a scene's look is a function of (seed, scene), a
//! pixel's texture of the world point it shows. Written by hand because no crate renders a
//! fisheye view with exact instance masks; the formulas are the usual ones (Lambert light with
//! a hard-shadow ray, a Blinn-Phong highlight, Schlick-like sky reflection).

pub use crate::data::synth::material::Mat;
use crate::data::synth::scene::{Rng, dot, hash};
use crate::geometry::camera::Vec3;

/// The families of looks (`fisheyedet synth --style`). A family can be held out of training.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Style {
    /// The original world: flat grey ground, box vehicles, capsule people, nothing else.
    Classic,
    /// A street in sun: hard shadows, clouds in a blue sky.
    Sunny,
    /// A street under cloud: soft light, grey sky, no hard shadows.
    Overcast,
    /// Low warm sun, dark sky, lights on.
    Dusk,
    /// Domain randomisation: the street with random colours on every surface and random
    /// shapes standing about.
    Random,
}

impl Style {
    pub fn name(self) -> &'static str {
        match self {
            Style::Classic => "classic",
            Style::Sunny => "sunny",
            Style::Overcast => "overcast",
            Style::Dusk => "dusk",
            Style::Random => "random",
        }
    }

    pub fn parse(s: &str) -> Option<Style> {
        [
            Style::Classic,
            Style::Sunny,
            Style::Overcast,
            Style::Dusk,
            Style::Random,
        ]
        .into_iter()
        .find(|st| st.name() == s)
    }
}

/// The light and the street of one scene.
#[derive(Debug, Clone)]
pub struct Look {
    pub style: Style,
    /// Unit vector toward the sun.
    pub sun: Vec3,
    pub sun_colour: [f64; 3],
    pub ambient: [f64; 3],
    pub shadows: bool,
    pub sky_low: [f64; 3],
    pub sky_high: [f64; 3],
    pub clouds: f64,
    /// The street: direction of its axis (unit, ground plane) and the ego car's offset across.
    pub axis: [f64; 2],
    pub offset: f64,
    pub road_half: f64,
    pub pavement: f64,
    /// Beyond the pavement: grass (true) or paving up to the buildings.
    pub grass: bool,
    pub asphalt: f64,
    pub seed: u64,
}

impl Look {
    pub(super) fn new(style: Style, rng: &mut Rng, seed: u64) -> Look {
        let az = rng.uniform(0.0, std::f64::consts::TAU);
        let (elev, sun_colour, ambient, shadows, sky_low, sky_high, clouds) = match style {
            Style::Classic | Style::Sunny => (
                rng.uniform(20f64, 70.0).to_radians(),
                [1.0, 0.97, 0.9],
                [0.38, 0.42, 0.5],
                true,
                [0.75, 0.85, 0.95],
                [0.3, 0.5, 0.9],
                rng.uniform(0.0, 0.6),
            ),
            Style::Overcast => {
                let g = rng.uniform(0.6, 0.85);
                (
                    rng.uniform(30f64, 70.0).to_radians(),
                    [0.25, 0.25, 0.26],
                    [0.75, 0.76, 0.8],
                    false,
                    [g, g, g * 1.02],
                    [g * 0.85, g * 0.87, g * 0.92],
                    0.0,
                )
            }
            Style::Dusk => (
                rng.uniform(2f64, 10.0).to_radians(),
                [1.0, 0.62, 0.35],
                [0.18, 0.17, 0.25],
                true,
                [0.95, 0.55, 0.35],
                [0.15, 0.18, 0.4],
                rng.uniform(0.0, 0.5),
            ),
            Style::Random => (
                rng.uniform(10f64, 80.0).to_radians(),
                rand_colour(rng).map(|c| 0.6 + 0.4 * c),
                rand_colour(rng).map(|c| 0.2 + 0.4 * c),
                rng.next().is_multiple_of(2),
                rand_colour(rng),
                rand_colour(rng),
                rng.uniform(0.0, 1.0),
            ),
        };
        // Most streets run along the car; some cross it (a junction, a car park's row).
        let street = if rng.next().is_multiple_of(5) {
            rng.uniform(0.0, std::f64::consts::PI)
        } else {
            rng.uniform(-0.12, 0.12)
        };
        let road_half = rng.uniform(3.2, 7.5);
        Look {
            style,
            sun: [elev.cos() * az.cos(), elev.cos() * az.sin(), elev.sin()],
            sun_colour,
            ambient,
            shadows,
            sky_low,
            sky_high,
            clouds,
            axis: [street.cos(), street.sin()],
            offset: rng.uniform(-road_half + 1.2, road_half - 1.2),
            road_half,
            pavement: rng.uniform(1.8, 4.5),
            grass: rng.next().is_multiple_of(3),
            asphalt: rng.uniform(0.22, 0.42),
            seed,
        }
    }

    /// A world point in street coordinates: (along, across), across 0 on the road's middle.
    pub fn street(&self, x: f64, y: f64) -> (f64, f64) {
        let [c, s] = self.axis;
        (c * x + s * y, -s * x + c * y + self.offset)
    }

    /// Street coordinates back to the vehicle frame.
    pub fn world(&self, along: f64, across: f64) -> [f64; 2] {
        let [c, s] = self.axis;
        let v = across - self.offset;
        [c * along - s * v, s * along + c * v]
    }

    pub fn sky(&self, d: Vec3) -> [f64; 3] {
        let e = d[2].clamp(0.0, 1.0);
        let mut c = mix(self.sky_low, self.sky_high, e.sqrt());
        if self.clouds > 0.0 && d[2] > 0.02 {
            let (u, v) = (d[0] / (d[2] + 0.15), d[1] / (d[2] + 0.15));
            let n = fbm(u * 1.5, v * 1.5, self.seed);
            let cover = ((n - (1.0 - self.clouds)) * 3.0).clamp(0.0, 1.0);
            c = mix(
                c,
                [0.92, 0.92, 0.94].map(|x| x * (0.6 + 0.4 * self.sun_colour[1])),
                cover,
            );
        }
        // The sun's disc and glow.
        let s = dot(d, self.sun).max(0.0);
        let glow = s.powi(64) * 0.6 + if s > 0.9995 { 2.0 } else { 0.0 };
        if self.style != Style::Overcast {
            c = [0, 1, 2].map(|k| c[k] + glow * self.sun_colour[k]);
        }
        c
    }

    /// The ground's colour at a world point: road, markings, kerb line, pavement, grass.
    pub fn ground(&self, x: f64, y: f64) -> [f64; 3] {
        let (a, v) = self.street(x, y);
        let av = v.abs();
        let fine = hash(
            (x * 25.0).floor() as i64 as u64,
            (y * 25.0).floor() as i64 as u64,
            11,
        );
        let coarse = fbm(x * 0.4, y * 0.4, self.seed ^ 5);
        if av < self.road_half {
            let g = self.asphalt * (0.85 + 0.2 * fine + 0.25 * (coarse - 0.5));
            let mut c = [g, g, g * 1.01];
            let dashed = av < 0.06 && a.rem_euclid(6.0) < 3.0;
            let edge = (av - (self.road_half - 0.35)).abs() < 0.05;
            let zebra = (a - 9.0 - (self.seed % 7) as f64).abs() < 1.6
                && (v * 1.8).rem_euclid(2.0) < 1.0
                && av < self.road_half - 0.3;
            let manhole = {
                let (ma, mv) = ((a / 13.0).round() * 13.0, self.road_half * 0.45);
                (a - ma).hypot(v.abs() - mv) < 0.32
            };
            if dashed || edge || zebra {
                let wear = 0.75 + 0.25 * fine;
                c = [0.86 * wear, 0.86 * wear, 0.8 * wear];
            } else if manhole {
                c = [0.2 + 0.05 * fine, 0.2, 0.19];
            }
            return c;
        }
        if av < self.road_half + 0.15 {
            let k = 0.62 + 0.1 * fine;
            return [k, k, k * 0.98];
        }
        let pave = av - self.road_half - 0.15;
        if pave < self.pavement || !self.grass {
            let joint = (a.rem_euclid(0.6) < 0.02) || (pave.rem_euclid(0.6) < 0.02);
            let k = (0.5 + 0.12 * fine + 0.1 * (coarse - 0.5)) * if joint { 0.7 } else { 1.0 };
            return [k, k * 0.98, k * 0.94];
        }
        let g = 0.5 + 0.5 * fine;
        [0.18 * g + 0.05 * coarse, 0.32 * g + 0.1 * coarse, 0.1 * g]
    }

    /// Light reaching a surface with normal `n`: the sun (unless `shadowed`) and the sky.
    pub fn light(&self, n: Vec3, shadowed: bool) -> [f64; 3] {
        let l = if shadowed {
            0.0
        } else {
            dot(n, self.sun).max(0.0)
        };
        let up = 0.5 + 0.5 * n[2];
        [0, 1, 2].map(|k| self.sun_colour[k] * l + self.ambient[k] * (0.55 + 0.45 * up))
    }

    /// The colour of `mat` at `p` (normal `n`, seen along `d`).
    pub fn shade(&self, mat: &Mat, p: Vec3, n: Vec3, d: Vec3, shadowed: bool) -> [f64; 3] {
        let light = self.light(n, shadowed);
        let lit = |c: [f64; 3]| [0, 1, 2].map(|k| c[k] * light[k]);
        let reflect = |gloss: f64| {
            let dn = dot(d, n);
            let r = [0, 1, 2].map(|k| d[k] - 2.0 * dn * n[k]);
            let fresnel = gloss * (0.15 + 0.85 * (1.0 + dn).clamp(0.0, 1.0).powi(4));
            let spec = if shadowed {
                0.0
            } else {
                dot(r, self.sun).max(0.0).powi(40) * gloss
            };
            let sky = self.sky([r[0], r[1], r[2].abs()]);
            (fresnel.min(0.9), sky, spec)
        };
        match *mat {
            Mat::Matte(c) => lit(c),
            Mat::Foliage(c) => {
                let m = 0.65
                    + 0.5
                        * hash(
                            (p[0] * 9.0) as i64 as u64,
                            (p[1] * 9.0) as i64 as u64,
                            (p[2] * 9.0) as i64 as u64,
                        );
                lit(c.map(|x| x * m))
            }
            Mat::Paint { base, gloss } => {
                let (f, sky, spec) = reflect(gloss);
                let c = lit(base);
                [0, 1, 2].map(|k| c[k] * (1.0 - f) + sky[k] * f * 0.8 + spec * self.sun_colour[k])
            }
            Mat::Glass(tint) => {
                let (f, sky, spec) = reflect(1.0);
                let inside = lit(tint).map(|x| x * 0.5);
                [0, 1, 2].map(|k| inside[k] * (1.0 - f) + sky[k] * f * 0.7 + spec)
            }
            Mat::Cabin {
                paint,
                glass,
                roof_z,
                axis,
                mid,
                half,
            } => {
                let along = (p[0] - mid[0]) * axis[0] + (p[1] - mid[1]) * axis[1];
                let t = (along / half).abs(); // 0 at the cabin's middle, 1 at its ends
                let pillar = t > 0.88 || (t - 0.12).abs() < 0.05;
                if n[2] > 0.5 || p[2] > roof_z || pillar {
                    self.shade(
                        &Mat::Paint {
                            base: paint,
                            gloss: 0.5,
                        },
                        p,
                        n,
                        d,
                        shadowed,
                    )
                } else {
                    self.shade(&Mat::Glass(glass), p, n, d, shadowed)
                }
            }
            Mat::Glow(c) => {
                let boost = if self.style == Style::Dusk { 1.3 } else { 0.9 };
                c.map(|x| x * boost)
            }
            Mat::Facade {
                wall,
                window,
                sign,
                bay,
                floor,
                seed,
            } => {
                // Along the face: x or y, whichever the face runs along.
                let u = if n[0].abs() > n[1].abs() { p[1] } else { p[0] };
                let (bu, fz) = ((u / bay).rem_euclid(1.0), (p[2] / floor).rem_euclid(1.0));
                let level = (p[2] / floor).floor();
                if n[2].abs() > 0.5 {
                    return lit(wall.map(|x| x * 0.8));
                }
                if level < 1.0 {
                    // The ground floor: a shop front (glass, door) with a sign band above it.
                    if fz > 0.78 {
                        let k = hash((u / bay).floor() as i64 as u64, seed, 3);
                        let band = mix(sign, [k, 1.0 - k, 0.5], 0.3).map(|c| 0.25 + 0.5 * c);
                        return lit(band);
                    }
                    if (0.15..0.85).contains(&bu) && fz < 0.72 {
                        return self.shade(&Mat::Glass(window), p, n, d, shadowed);
                    }
                    return lit(wall);
                }
                let lit_window = hash((u / bay).floor() as i64 as u64, level as u64, seed) < 0.3;
                if (0.25..0.75).contains(&bu) && (0.25..0.8).contains(&fz) {
                    if self.style == Style::Dusk && lit_window {
                        return [0.9, 0.75, 0.45];
                    }
                    return self.shade(&Mat::Glass(window), p, n, d, shadowed);
                }
                lit(wall)
            }
            Mat::Cloth { a, b, scale } => {
                if scale <= 0.0 {
                    return lit(a);
                }
                let s = ((p[2] / scale).floor() as i64
                    + ((p[0] + p[1]) / scale).floor() as i64 * (scale > 0.08) as i64)
                    .rem_euclid(2);
                lit(if s == 0 { a } else { b })
            }
            Mat::Head { skin, hair, hair_z } => lit(if p[2] > hair_z { hair } else { skin }),
        }
    }
}

pub fn mix(a: [f64; 3], b: [f64; 3], t: f64) -> [f64; 3] {
    [0, 1, 2].map(|k| a[k] + (b[k] - a[k]) * t)
}

pub(super) fn rand_colour(rng: &mut Rng) -> [f64; 3] {
    [
        rng.uniform(0.0, 1.0),
        rng.uniform(0.0, 1.0),
        rng.uniform(0.0, 1.0),
    ]
}

/// Smooth value noise in 0..1 (bilinear between lattice hashes), three octaves.
pub fn fbm(x: f64, y: f64, seed: u64) -> f64 {
    let mut sum = 0.0;
    let (mut f, mut amp, mut norm) = (1.0, 0.5, 0.0);
    for o in 0..3u64 {
        let (xi, yi) = ((x * f).floor(), (y * f).floor());
        let (tx, ty) = (x * f - xi, y * f - yi);
        let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
        let h = |i: f64, j: f64| hash(i as i64 as u64, j as i64 as u64, seed.wrapping_add(o));
        let top = h(xi, yi) * (1.0 - sx) + h(xi + 1.0, yi) * sx;
        let bottom = h(xi, yi + 1.0) * (1.0 - sx) + h(xi + 1.0, yi + 1.0) * sx;
        sum += amp * (top * (1.0 - sy) + bottom * sy);
        norm += amp;
        f *= 2.0;
        amp *= 0.5;
    }
    sum / norm
}

/// What one camera adds to its image, drawn per (scene, camera).
#[derive(Debug, Clone, Copy)]
pub struct Sensor {
    pub gain: [f64; 3],
    pub noise: f64,
    pub blur: bool,
    pub vignette: f64,
    /// Rays more than this far from the optical axis (radians) fall outside the lens's image
    /// circle: black.
    pub circle: f64,
    pub jpeg_quality: u8,
}

impl Sensor {
    pub(super) fn new(rng: &mut Rng, style: Style) -> Sensor {
        let exposure = rng.uniform(0.8, 1.25) * if style == Style::Dusk { 1.3 } else { 1.0 };
        let wb = [rng.uniform(0.92, 1.08), 1.0, rng.uniform(0.92, 1.08)];
        Sensor {
            gain: wb.map(|w| w * exposure),
            noise: rng.uniform(1.5, 7.0) * if style == Style::Dusk { 1.6 } else { 1.0 },
            blur: rng.next().is_multiple_of(4),
            vignette: rng.uniform(0.15, 0.5),
            circle: rng.uniform(94f64, 100.0).to_radians(),
            jpeg_quality: rng.uniform(55.0, 95.0) as u8,
        }
    }

    /// Applies gain, vignetting and the image circle (`theta` per pixel), blur and noise;
    /// outside the circle the image is black.
    pub fn develop(&self, lin: &[[f64; 3]], theta: &[f64], w: usize, seed: u64) -> Vec<u8> {
        use rayon::prelude::*;
        let h = lin.len() / w;
        let mut out = vec![0u8; lin.len() * 3];
        out.par_chunks_mut(w * 3).enumerate().for_each(|(y, row)| {
            for x in 0..w {
                let i = y * w + x;
                let t = theta[i];
                if t > self.circle {
                    continue;
                }
                let mut c = lin[i];
                if self.blur {
                    let mut acc = [0.0; 3];
                    let mut n = 0.0;
                    for (dx, dy) in [(0i64, 0i64), (1, 0), (-1, 0), (0, 1), (0, -1)] {
                        let (xx, yy) = (x as i64 + dx, y as i64 + dy);
                        if xx >= 0 && yy >= 0 && (xx as usize) < w && (yy as usize) < h {
                            let q = lin[yy as usize * w + xx as usize];
                            acc = [acc[0] + q[0], acc[1] + q[1], acc[2] + q[2]];
                            n += 1.0;
                        }
                    }
                    c = acc.map(|v| v / n);
                }
                let v = 1.0 - self.vignette * (t / self.circle).powi(3);
                let noise = self.noise
                    * (hash(seed, y as u64, x as u64) + hash(seed ^ 1, x as u64, y as u64) - 1.0);
                for k in 0..3 {
                    // A soft shoulder instead of clipping, then a display gamma.
                    let lin = c[k] * self.gain[k] * v;
                    let tone = (lin / (1.0 + 0.25 * lin)).max(0.0).powf(1.0 / 1.25);
                    row[x * 3 + k] = (tone * 255.0 + noise).round().clamp(0.0, 255.0) as u8;
                }
            }
        });
        out
    }
}

//! One camera's view of a scene: every pixel's ray through the exact fisheye model, the first
//! object it hits (the instance mask) and a shaded colour.

use rayon::prelude::*;

use crate::data::DataError;
use crate::data::synth::look::{Mat, Sensor};
use crate::data::synth::scene::{EGO_BOXES, Object, dot, hash, ray_aabb};
use crate::data::synth::street::Street;
use crate::geometry::camera::{Calibration, Vec3, default_rig};

const SUN: Vec3 = [0.35, 0.25, 0.9];

fn shade(base: [f64; 3], n: Vec3) -> [f64; 3] {
    let norm = dot(SUN, SUN).sqrt();
    let l = (dot(n, SUN) / norm).max(0.0);
    base.map(|c| c * (0.4 + 0.6 * l))
}

/// Ground colour at a world point: asphalt with texture, lane lines along X, parking bays.
fn ground(x: f64, y: f64) -> [f64; 3] {
    let tex = hash(
        (x * 20.0).floor() as i64 as u64,
        (y * 20.0).floor() as i64 as u64,
        7,
    );
    let asphalt = 0.32 + 0.08 * tex;
    let lane =
        [-5.4, -1.8, 5.4].iter().any(|l| (y - l).abs() < 0.07) && (x / 3.0).rem_euclid(2.0) < 1.0;
    let edge = (y - 1.8).abs() < 0.06;
    let parking =
        (3.0..9.0).contains(&y.abs()) && (x - 0.2).rem_euclid(2.7) < 0.08 && y.abs() > 7.0;
    if lane || edge || parking {
        [0.85, 0.85, 0.8]
    } else {
        [asphalt, asphalt, asphalt * 0.98]
    }
}

/// One camera's image (RGB) and instance mask for a scene; `rays` are the camera's unit rays
/// per pixel in the vehicle frame.
pub fn render(
    cam: &Calibration,
    rays: &[Vec3],
    objects: &[Object],
    scene: u64,
    cam_index: u64,
) -> (Vec<u8>, Vec<u16>) {
    render_moved(cam, rays, objects, scene, cam_index, [0.0; 3])
}

/// [`render`] from a car whose pose in the ground's frame is `pose` (x, y, yaw): the ground's
/// markings are drawn where that pose puts them (the objects are already in the car's frame).
pub fn render_moved(
    cam: &Calibration,
    rays: &[Vec3],
    objects: &[Object],
    scene: u64,
    cam_index: u64,
    pose: [f64; 3],
) -> (Vec<u8>, Vec<u16>) {
    let (ps, pc) = pose[2].sin_cos();
    let (w, h) = (cam.intrinsic.width as usize, cam.intrinsic.height as usize);
    let o = cam.extrinsic.translation;
    let mut rgb = vec![0u8; w * h * 3];
    let mut ids = vec![0u16; w * h];
    rgb.par_chunks_mut(w * 3)
        .zip(ids.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, (row, id_row))| {
            for x in 0..w {
                let d = rays[y * w + x];
                let mut best_t = f64::INFINITY;
                let mut colour = [0.0; 3];
                let mut id = 0u16;
                // Sky, then ground, ego car and objects, nearest first.
                let elev = d[2].clamp(-1.0, 1.0);
                if elev >= 0.0 {
                    colour = [0.55 + 0.2 * elev, 0.7 + 0.15 * elev, 0.95];
                }
                if d[2] < 0.0 {
                    let t = -o[2] / d[2];
                    best_t = t;
                    let (gx, gy) = (o[0] + t * d[0], o[1] + t * d[1]);
                    colour = ground(pose[0] + pc * gx - ps * gy, pose[1] + ps * gx + pc * gy);
                }
                for (lo, hi) in EGO_BOXES {
                    if let Some((t, n)) = ray_aabb(o, d, lo, hi)
                        && t < best_t
                    {
                        best_t = t;
                        colour = shade([0.25, 0.27, 0.3], n);
                    }
                }
                for obj in objects {
                    if obj.misses(o, d, f64::INFINITY) {
                        continue;
                    }
                    for part in &obj.parts {
                        if let Some((t, n)) = part.hit(o, d)
                            && t < best_t
                        {
                            best_t = t;
                            colour = shade(obj.colour, n);
                            id = obj.id;
                        }
                    }
                }
                let noise = 8.0 * (hash(scene * 4 + cam_index, y as u64, x as u64) - 0.5);
                for k in 0..3 {
                    row[x * 3 + k] = (colour[k] * 255.0 + noise).round().clamp(0.0, 255.0) as u8;
                }
                id_row[x] = id;
            }
        });
    (rgb, ids)
}

/// The rig at `width`×`height`: the 1280×966 calibrations scaled (the aspect must match).
pub fn rig(width: u32, height: u32) -> Result<Vec<Calibration>, DataError> {
    let s = width as f64 / 1280.0;
    if ((height as f64 / 966.0) - s).abs() > 0.01 {
        return Err(format!(
            "--width {width} --height {height}: the cameras are 1280×966; keep that aspect ratio"
        )
        .into());
    }
    Ok(default_rig()
        .into_iter()
        .map(|mut c| {
            let i = &mut c.intrinsic;
            (i.k1, i.k2, i.k3, i.k4) = (i.k1 * s, i.k2 * s, i.k3 * s, i.k4 * s);
            (i.cx_offset, i.cy_offset) = (i.cx_offset * s, i.cy_offset * s);
            (i.width, i.height) = (width, height);
            c
        })
        .collect())
}

/// The camera's unit rays in the vehicle frame, one per pixel (pixel centres).
pub fn rays(cam: &Calibration) -> Vec<Vec3> {
    let (w, h) = (cam.intrinsic.width, cam.intrinsic.height);
    (0..h)
        .into_par_iter()
        .flat_map_iter(|y| {
            (0..w).map(move |x| cam.camera_to_vehicle_dir(cam.unproject([x as f64, y as f64])))
        })
        .collect()
}

/// The first thing a ray meets: (t, normal, material, instance id), ego car and ground
/// included (the ground has no material: its colour comes from [`Look::ground`]); `None`:
/// the sky.
fn first_hit<'a>(
    o: Vec3,
    d: Vec3,
    street: &'a Street,
    ego: &'a Mat,
) -> Option<(f64, Vec3, Option<&'a Mat>, u16)> {
    let mut best: Option<(f64, Vec3, Option<&Mat>, u16)> = None;
    if d[2] < 0.0 {
        best = Some((-o[2] / d[2], [0.0, 0.0, 1.0], None, 0));
    }
    for (lo, hi) in EGO_BOXES {
        if let Some((t, n)) = ray_aabb(o, d, lo, hi)
            && best.is_none_or(|b| t < b.0)
        {
            best = Some((t, n, Some(ego), 0));
        }
    }
    for obj in street.objects.iter().chain(&street.props) {
        if obj.misses(o, d, best.map_or(f64::INFINITY, |h| h.0)) {
            continue;
        }
        for (part, mat) in obj.parts.iter().zip(&obj.mats) {
            if let Some((t, n)) = part.hit(o, d)
                && best.is_none_or(|h| t < h.0)
            {
                best = Some((t, n, Some(mat), obj.id));
            }
        }
    }
    best
}

/// Whether anything but the ground lies along the ray (a shadow ray).
fn blocked(o: Vec3, d: Vec3, street: &Street) -> bool {
    EGO_BOXES
        .iter()
        .any(|(lo, hi)| ray_aabb(o, d, *lo, *hi).is_some())
        || street.objects.iter().chain(&street.props).any(|obj| {
            !obj.misses(o, d, f64::INFINITY)
                && obj.parts.iter().any(|part| part.hit(o, d).is_some())
        })
}

/// One camera's view of a street scene: the image through `sensor` and the instance mask.
/// `theta` is each pixel's angle from the optical axis ([`thetas`]).
pub fn render_street(
    cam: &Calibration,
    rays: &[Vec3],
    theta: &[f64],
    street: &Street,
    sensor: &Sensor,
    ego_paint: [f64; 3],
    seed: u64,
) -> (Vec<u8>, Vec<u16>) {
    let (w, h) = (cam.intrinsic.width as usize, cam.intrinsic.height as usize);
    let o = cam.extrinsic.translation;
    let look = &street.look;
    let ego = Mat::Paint {
        base: ego_paint,
        gloss: 0.5,
    };
    let mut lin = vec![[0.0f64; 3]; w * h];
    let mut ids = vec![0u16; w * h];
    lin.par_chunks_mut(w)
        .zip(ids.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, (row, id_row))| {
            for x in 0..w {
                let i = y * w + x;
                if theta[i] > sensor.circle {
                    continue; // outside the image circle: black, nothing seen
                }
                let d = rays[i];
                let Some((t, n, mat, id)) = first_hit(o, d, street, &ego) else {
                    row[x] = look.sky(d);
                    continue;
                };
                let p = [o[0] + t * d[0], o[1] + t * d[1], o[2] + t * d[2]];
                let lift = [p[0] + n[0] * 1e-4, p[1] + n[1] * 1e-4, p[2] + n[2] * 1e-4];
                let shadowed = look.shadows && blocked(lift, look.sun, street);
                row[x] = match mat {
                    Some(mat) => look.shade(mat, p, n, d, shadowed),
                    None => {
                        // Under a car or a tree the sky is hidden too: a contact shadow.
                        let covered = blocked(lift, [0.0, 0.0, 1.0], street);
                        let light = look.light(n, shadowed);
                        let g = look.ground(p[0], p[1]);
                        let k = if covered { 0.45 } else { 1.0 };
                        [0, 1, 2].map(|c| g[c] * light[c] * k)
                    }
                };
                id_row[x] = id;
            }
        });
    (sensor.develop(&lin, theta, w, seed), ids)
}

/// Each pixel's angle from the camera's optical axis (radians).
pub fn thetas(cam: &Calibration) -> Vec<f64> {
    let (w, h) = (cam.intrinsic.width, cam.intrinsic.height);
    (0..h)
        .into_par_iter()
        .flat_map_iter(|y| {
            (0..w).map(move |x| {
                let d = cam.unproject([x as f64, y as f64]);
                d[0].hypot(d[1]).atan2(d[2])
            })
        })
        .collect()
}

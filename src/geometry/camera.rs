//! The fisheye camera model of WoodScape (`radial_poly`, 4th order) and its calibration JSON,
//! plus a default four-camera rig on a virtual car.
//!
//! Frames: the vehicle frame is ISO 8855 (origin on the ground below the middle of the rear
//! axle, X forward, Y left, Z up); the camera frame is OpenCV (x right, y down, z along the
//! optical axis). The extrinsic maps camera to vehicle: X_veh = R·X_cam + t.
//!
//! Pixels: u = ρ·X/χ + cx_offset + W/2 − 0.5, v = ρ·Y/χ·aspect + cy_offset + H/2 − 0.5, with
//! ρ(θ) = k1·θ + k2·θ² + k3·θ³ + k4·θ⁴ and θ the angle from the optical axis. The −0.5 (as in
//! WoodScape's official script) puts pixel (0, 0)'s centre at (0, 0); fisheyedet's masks use
//! the pixel-centre rule at (x + 0.5, y + 0.5) in image coordinates whose origin is the
//! top-left corner, so a projected point p maps to image coordinates p + 0.5.

use std::f64::consts::PI;

use serde::{Deserialize, Serialize};

pub type Vec3 = [f64; 3];

/// A calibration that cannot be used (names the camera and what is wrong).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{0}")]
pub struct CameraError(pub String);

impl From<String> for CameraError {
    fn from(m: String) -> Self {
        CameraError(m)
    }
}

/// WoodScape's intrinsic block; field order is the file's key order (some readers index by
/// position). The published files write the image size as floats (`"height": 966.0,
/// "width": 1280.0`) and `poly_order` as an integer: both forms are read, and the size is
/// written as the published files write it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Intrinsic {
    pub aspect_ratio: f64,
    pub cx_offset: f64,
    pub cy_offset: f64,
    #[serde(with = "whole_as_float")]
    pub height: u32,
    pub k1: f64,
    pub k2: f64,
    pub k3: f64,
    pub k4: f64,
    pub model: String,
    #[serde(deserialize_with = "whole_as_float::deserialize")]
    pub poly_order: u32,
    #[serde(with = "whole_as_float")]
    pub width: u32,
}

/// A count that a JSON file may write as `966` or `966.0` (WoodScape's calibrations do the
/// latter): read from either if it is a whole number in range, written as a float.
mod whole_as_float {
    use serde::{Deserialize, Deserializer, Serializer, de::Error};

    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Number {
        Int(u64),
        Float(f64),
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<u32, D::Error> {
        let v = match Number::deserialize(d)? {
            Number::Int(i) => u32::try_from(i).ok(),
            Number::Float(f) if f.fract() == 0.0 && (0.0..=u32::MAX as f64).contains(&f) => {
                Some(f as u32)
            }
            Number::Float(_) => None,
        };
        v.ok_or_else(|| D::Error::custom("expected a whole number from 0 to 4294967295"))
    }

    pub fn serialize<S: Serializer>(v: &u32, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_f64(f64::from(*v))
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Extrinsic {
    /// [qx, qy, qz, qw]: scalar LAST.
    pub quaternion: [f64; 4],
    /// Metres, vehicle frame.
    pub translation: [f64; 3],
}

/// One camera's calibration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Calibration {
    pub extrinsic: Extrinsic,
    pub intrinsic: Intrinsic,
    pub name: String,
}

/// Largest angle from the optical axis the model is used to (the lens sees ≈ 95°; the
/// polynomial is monotone well past that for real calibrations).
pub const MAX_THETA: f64 = PI;

impl Calibration {
    pub fn from_json(text: &str) -> Result<Calibration, CameraError> {
        let c: Calibration =
            serde_json::from_str(text).map_err(|e| format!("calibration JSON: {e}"))?;
        c.validate()?;
        Ok(c)
    }

    pub fn validate(&self) -> Result<(), CameraError> {
        let i = &self.intrinsic;
        if i.model != "radial_poly" || i.poly_order != 4 {
            return Err(format!(
                "camera {}: only model radial_poly with poly_order 4 is supported, not {} / {}",
                self.name, i.model, i.poly_order
            )
            .into());
        }
        let q = self.extrinsic.quaternion;
        let norm = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]).sqrt();
        if !(norm.is_finite() && (norm - 1.0).abs() < 1e-3) {
            return Err(format!(
                "camera {}: quaternion {q:?} is not a unit quaternion",
                self.name
            )
            .into());
        }
        // ρ must rise monotonically for the inverse to be unique.
        let mut last = 0.0;
        for k in 1..=1000 {
            let r = self.rho(MAX_THETA * k as f64 / 1000.0);
            if r.is_nan() || r <= last {
                return Err(format!(
                    "camera {}: rho(theta) stops rising at theta = {:.3} rad",
                    self.name,
                    MAX_THETA * k as f64 / 1000.0
                )
                .into());
            }
            last = r;
        }
        Ok(())
    }

    /// ρ(θ) in pixels.
    pub fn rho(&self, theta: f64) -> f64 {
        let i = &self.intrinsic;
        theta * (i.k1 + theta * (i.k2 + theta * (i.k3 + theta * i.k4)))
    }

    fn drho(&self, theta: f64) -> f64 {
        let i = &self.intrinsic;
        i.k1 + theta * (2.0 * i.k2 + theta * (3.0 * i.k3 + theta * 4.0 * i.k4))
    }

    /// The principal point (cu, cv) in pixel coordinates.
    pub fn principal_point(&self) -> [f64; 2] {
        let i = &self.intrinsic;
        [
            i.cx_offset + i.width as f64 / 2.0 - 0.5,
            i.cy_offset + i.height as f64 / 2.0 - 0.5,
        ]
    }

    /// Camera-frame point → pixel. `None` at the camera centre or past [`MAX_THETA`].
    pub fn project(&self, p: Vec3) -> Option<[f64; 2]> {
        let chi = p[0].hypot(p[1]);
        let norm = chi.hypot(p[2]);
        if norm.is_nan() || norm <= 0.0 {
            return None;
        }
        let theta = chi.atan2(p[2]);
        let [cu, cv] = self.principal_point();
        if chi == 0.0 {
            return Some([cu, cv]);
        }
        let r = self.rho(theta);
        Some([
            r * p[0] / chi + cu,
            r * p[1] / chi * self.intrinsic.aspect_ratio + cv,
        ])
    }

    /// Pixel → unit ray in the camera frame (Newton on ρ(θ) = ρ, safeguarded by bisection).
    pub fn unproject(&self, px: [f64; 2]) -> Vec3 {
        let [cu, cv] = self.principal_point();
        let x = px[0] - cu;
        let y = (px[1] - cv) / self.intrinsic.aspect_ratio;
        let r = x.hypot(y);
        if r == 0.0 {
            return [0.0, 0.0, 1.0];
        }
        let (mut lo, mut hi) = (0.0, MAX_THETA);
        let mut t = (r / self.intrinsic.k1).clamp(lo, hi);
        for _ in 0..100 {
            let f = self.rho(t) - r;
            if f == 0.0 {
                break;
            }
            if f > 0.0 {
                hi = t;
            } else {
                lo = t;
            }
            let step = f / self.drho(t);
            let next = t - step;
            // Newton while it stays inside the bracket, bisection otherwise.
            t = if next >= lo && next <= hi {
                next
            } else {
                0.5 * (lo + hi)
            };
            if step.abs() <= 1e-16 * t.max(1.0) || hi - lo <= f64::EPSILON * t.max(1.0) {
                break;
            }
        }
        let s = t.sin();
        [s * x / r, s * y / r, t.cos()]
    }

    /// The rotation camera → vehicle, from the scalar-last quaternion.
    pub fn rotation(&self) -> [[f64; 3]; 3] {
        let [x, y, z, w] = self.extrinsic.quaternion;
        let n = (x * x + y * y + z * z + w * w).sqrt();
        let (x, y, z, w) = (x / n, y / n, z / n, w / n);
        [
            [
                1.0 - 2.0 * (y * y + z * z),
                2.0 * (x * y - z * w),
                2.0 * (x * z + y * w),
            ],
            [
                2.0 * (x * y + z * w),
                1.0 - 2.0 * (x * x + z * z),
                2.0 * (y * z - x * w),
            ],
            [
                2.0 * (x * z - y * w),
                2.0 * (y * z + x * w),
                1.0 - 2.0 * (x * x + y * y),
            ],
        ]
    }

    /// Vehicle-frame point → camera frame: Rᵀ(X − t).
    pub fn vehicle_to_camera(&self, p: Vec3) -> Vec3 {
        let r = self.rotation();
        let t = self.extrinsic.translation;
        let d = [p[0] - t[0], p[1] - t[1], p[2] - t[2]];
        [0, 1, 2].map(|c| r[0][c] * d[0] + r[1][c] * d[1] + r[2][c] * d[2])
    }

    /// Camera-frame direction → vehicle frame: R·d.
    pub fn camera_to_vehicle_dir(&self, d: Vec3) -> Vec3 {
        let r = self.rotation();
        [0, 1, 2].map(|row| r[row][0] * d[0] + r[row][1] * d[1] + r[row][2] * d[2])
    }
}

/// Scalar-last quaternion of a rotation matrix (Shepperd's method).
pub fn quaternion_of(r: &[[f64; 3]; 3]) -> [f64; 4] {
    let tr = r[0][0] + r[1][1] + r[2][2];
    let (x, y, z, w) = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        (
            (r[2][1] - r[1][2]) / s,
            (r[0][2] - r[2][0]) / s,
            (r[1][0] - r[0][1]) / s,
            0.25 * s,
        )
    } else if r[0][0] > r[1][1] && r[0][0] > r[2][2] {
        let s = (1.0 + r[0][0] - r[1][1] - r[2][2]).sqrt() * 2.0;
        (
            0.25 * s,
            (r[0][1] + r[1][0]) / s,
            (r[0][2] + r[2][0]) / s,
            (r[2][1] - r[1][2]) / s,
        )
    } else if r[1][1] > r[2][2] {
        let s = (1.0 + r[1][1] - r[0][0] - r[2][2]).sqrt() * 2.0;
        (
            (r[0][1] + r[1][0]) / s,
            0.25 * s,
            (r[1][2] + r[2][1]) / s,
            (r[0][2] - r[2][0]) / s,
        )
    } else {
        let s = (1.0 + r[2][2] - r[0][0] - r[1][1]).sqrt() * 2.0;
        (
            (r[0][2] + r[2][0]) / s,
            (r[1][2] + r[2][1]) / s,
            0.25 * s,
            (r[1][0] - r[0][1]) / s,
        )
    };
    // One sign convention (w ≥ 0) so files are stable.
    if w < 0.0 {
        [-x, -y, -z, -w]
    } else {
        [x, y, z, w]
    }
}

/// The camera → vehicle rotation of a camera whose optical axis has heading `yaw` (from +X
/// toward +Y, i.e. to the left) and points `pitch_down` below the horizon, with no roll.
pub fn look_rotation(yaw_deg: f64, pitch_down_deg: f64) -> [[f64; 3]; 3] {
    let (ps, pc) = pitch_down_deg.to_radians().sin_cos();
    let (ys, yc) = yaw_deg.to_radians().sin_cos();
    let z = [pc * yc, pc * ys, -ps]; // optical axis
    let x = [ys, -yc, 0.0]; // right, horizontal
    let y = [
        z[1] * x[2] - z[2] * x[1],
        z[2] * x[0] - z[0] * x[2],
        z[0] * x[1] - z[1] * x[0],
    ]; // z × x: down
    // Columns are the camera axes in vehicle coordinates.
    [[x[0], y[0], z[0]], [x[1], y[1], z[1]], [x[2], y[2], z[2]]]
}

/// The default rig of the virtual car (a 4.7 m hatchback, rear axle at the origin):
/// intrinsics are WoodScape's synthetic calibrations; poses are
///
/// | cam | position (m) | yaw | pitch down |
/// |---|---|---|---|
/// | FV  | (3.75, 0.00, 0.66) | 0° | 30° |
/// | MVL | (2.00, 1.00, 1.00) | +108° | 76° |
/// | MVR | (2.00, −1.00, 1.00) | −111° | 76° |
/// | RV  | (−0.95, 0.00, 0.90) | 180° | 49° |
pub fn default_rig() -> Vec<Calibration> {
    // name, k1..k4, (cx, cy) offsets, aspect, position, yaw, pitch down
    type Row = (&'static str, [f64; 4], [f64; 2], f64, [f64; 3], f64, f64);
    let cams: [Row; 4] = [
        (
            "FV",
            [341.725, -26.445, 32.786, 0.505],
            [0.329, -3.551],
            1.00021,
            [3.75, 0.0, 0.66],
            0.0,
            30.0,
        ),
        (
            "MVL",
            [342.234, -18.666, 23.157, 4.281],
            [1.185, -3.367],
            1.00014,
            [2.0, 1.0, 1.0],
            108.0,
            76.0,
        ),
        (
            "MVR",
            [340.749, -16.970, 20.991, 4.609],
            [0.384, -0.461],
            1.00045,
            [2.0, -1.0, 1.0],
            -111.0,
            76.0,
        ),
        (
            "RV",
            [342.457, -22.477, 28.546, 1.782],
            [2.865, -2.066],
            1.00034,
            [-0.95, 0.0, 0.9],
            180.0,
            49.0,
        ),
    ];
    cams.iter()
        .map(|&(name, k, off, aspect, t, yaw, pitch)| Calibration {
            extrinsic: Extrinsic {
                quaternion: quaternion_of(&look_rotation(yaw, pitch)),
                translation: t,
            },
            intrinsic: Intrinsic {
                aspect_ratio: aspect,
                cx_offset: off[0],
                cy_offset: off[1],
                height: 966,
                k1: k[0],
                k2: k[1],
                k3: k[2],
                k4: k[3],
                model: "radial_poly".into(),
                poly_order: 4,
                width: 1280,
            },
            name: name.into(),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn angle_between(a: Vec3, b: Vec3) -> f64 {
        // atan2(|a × b|, a · b): accurate at tiny angles, any lengths.
        let dot = a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
        let cross = [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ];
        let nc = (cross[0] * cross[0] + cross[1] * cross[1] + cross[2] * cross[2]).sqrt();
        nc.atan2(dot)
    }

    #[test]
    fn project_unproject_round_trips_over_the_whole_field_of_view() {
        for cam in default_rig() {
            cam.validate().unwrap();
            let mut worst: f64 = 0.0;
            // θ up to 95° (a 190° field of view), all azimuths.
            for i in 0..=95 {
                for j in 0..72 {
                    let theta = (i as f64).to_radians();
                    let phi = (j as f64 * 5.0).to_radians();
                    let ray = [
                        theta.sin() * phi.cos(),
                        theta.sin() * phi.sin(),
                        theta.cos(),
                    ];
                    let px = cam.project(ray).unwrap();
                    let back = cam.unproject(px);
                    worst = worst.max(angle_between(ray, back));
                }
            }
            assert!(worst < 1e-9, "{}: worst ray error {worst:e} rad", cam.name);
            // The paper's cameras: ρ(90°) ≈ 600 px.
            let r90 = cam.rho(PI / 2.0);
            assert!(
                (560.0..640.0).contains(&r90),
                "{}: rho(90°) = {r90}",
                cam.name
            );
        }
    }

    #[test]
    fn calibration_json_round_trips_in_woodscape_key_order() {
        for cam in default_rig() {
            let text = serde_json::to_string(&cam).unwrap();
            // Key order as WoodScape writes it.
            let keys = [
                "\"aspect_ratio\"",
                "\"cx_offset\"",
                "\"cy_offset\"",
                "\"height\"",
                "\"k1\"",
                "\"k2\"",
                "\"k3\"",
                "\"k4\"",
                "\"model\"",
                "\"poly_order\"",
                "\"width\"",
            ];
            let pos: Vec<usize> = keys.iter().map(|k| text.find(k).unwrap()).collect();
            assert!(pos.windows(2).all(|w| w[0] < w[1]), "{text}");
            assert_eq!(Calibration::from_json(&text).unwrap(), cam);
        }
        let bad = serde_json::to_string(&Calibration {
            intrinsic: Intrinsic {
                model: "pinhole".into(),
                ..default_rig()[0].intrinsic.clone()
            },
            ..default_rig()[0].clone()
        })
        .unwrap();
        assert!(
            Calibration::from_json(&bad)
                .unwrap_err()
                .to_string()
                .contains("radial_poly")
        );
    }

    #[test]
    fn the_published_calibration_file_reads() {
        // Laid out as WoodScape publishes its front camera's file (tests/fixtures/woodscape/make.py): the image size is written
        // as floats ("height": 966.0), which a u32 field alone refused.
        let text = include_str!("../../tests/fixtures/woodscape/calibration/00000_FV.json");
        let cal = Calibration::from_json(text).unwrap();
        assert_eq!((cal.intrinsic.width, cal.intrinsic.height), (1280, 966));
        assert_eq!(cal.intrinsic.poly_order, 4);
        assert_eq!(cal.extrinsic.translation, [3.7484, 0.0, 0.6601699999999999]);
        // Written back as the published file writes it, and read back equal.
        let out = serde_json::to_string(&cal).unwrap();
        assert!(
            out.contains("\"height\":966.0") && out.contains("\"poly_order\":4"),
            "{out}"
        );
        assert_eq!(Calibration::from_json(&out).unwrap(), cal);
        for (bad, what) in [
            ("966.5", "whole number"),
            ("-1.0", "whole number"),
            ("\"966\"", ""),
        ] {
            let t = text.replace("966.0", bad);
            let err = Calibration::from_json(&t).unwrap_err().to_string();
            assert!(
                err.contains("calibration JSON") && err.contains(what),
                "{bad}: {err}"
            );
        }
    }

    #[test]
    fn the_rig_looks_where_its_table_says() {
        let rig = default_rig();
        let axis = |c: &Calibration| c.camera_to_vehicle_dir([0.0, 0.0, 1.0]);
        // FV looks forward and down; MVL left; MVR right; RV back.
        let fv = axis(&rig[0]);
        assert!(fv[0] > 0.8 && fv[2] < 0.0, "{fv:?}");
        assert!(axis(&rig[1])[1] > 0.2 && axis(&rig[2])[1] < -0.2);
        assert!(axis(&rig[3])[0] < -0.6);
        // FV looks 30° down from 0.66 m: the ground 10 m ahead (3.8° down) is above the image
        // centre, the ground 0.5 m ahead (53° down) below it, both in the middle column.
        let [cu, cv] = rig[0].principal_point();
        let far = rig[0]
            .project(rig[0].vehicle_to_camera([13.75, 0.0, 0.0]))
            .unwrap();
        let near = rig[0]
            .project(rig[0].vehicle_to_camera([4.25, 0.0, 0.0]))
            .unwrap();
        assert!((far[0] - cu).abs() < 1.0 && far[1] < cv, "{far:?}");
        assert!((near[0] - cu).abs() < 1.0 && near[1] > cv, "{near:?}");
        // Left of the car is the left of FV's image (x right in the camera).
        let left = rig[0]
            .project(rig[0].vehicle_to_camera([8.0, 3.0, 0.0]))
            .unwrap();
        assert!(left[0] < cu, "{left:?}");
        // The quaternion is scalar-last: reading it back gives the same rotation.
        for c in &rig {
            let r = c.rotation();
            let again = quaternion_of(&r);
            for (a, b) in again.iter().zip(&c.extrinsic.quaternion) {
                assert!((a - b).abs() < 1e-12);
            }
        }
        // A point 3 m left of the left mirror, at mirror height: inside MVL's 95° half-angle, outside MVR's.
        let left = [2.0, 4.0, 1.0];
        let th = |c: &Calibration| {
            let q = c.vehicle_to_camera(left);
            q[0].hypot(q[1]).atan2(q[2]).to_degrees()
        };
        let (l, r) = (th(&rig[1]), th(&rig[2]));
        assert!(
            l < 90.0 && r > 95.0,
            "MVL sees it at {l:.1}°, MVR at {r:.1}°"
        );
    }
}

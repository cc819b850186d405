//! A constant-velocity Kalman filter on the ground plane: state `[x, y, vx, vy]` (m, m/s) in
//! the vehicle frame, white-noise acceleration as the process noise.

use nalgebra::{Matrix2, Matrix2x4, Matrix4, Vector2, Vector4};

#[derive(Debug, Clone, PartialEq)]
pub struct Kalman {
    pub x: Vector4<f64>,
    pub p: Matrix4<f64>,
}

fn h() -> Matrix2x4<f64> {
    Matrix2x4::new(1.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0)
}

impl Kalman {
    /// A track born at `z` with position noise `r` (m, one sigma) and an unknown velocity of
    /// about `v0` (m/s, one sigma).
    pub fn new(z: [f64; 2], r: f64, v0: f64) -> Kalman {
        Kalman {
            x: Vector4::new(z[0], z[1], 0.0, 0.0),
            p: Matrix4::from_diagonal(&Vector4::new(r * r, r * r, v0 * v0, v0 * v0)),
        }
    }

    /// Moves the state `dt` seconds on, with accelerations of `sigma_a` m/s² (one sigma).
    pub fn predict(&mut self, dt: f64, sigma_a: f64) {
        let f = Matrix4::new(
            1.0, 0.0, dt, 0.0, //
            0.0, 1.0, 0.0, dt, //
            0.0, 0.0, 1.0, 0.0, //
            0.0, 0.0, 0.0, 1.0,
        );
        let q = sigma_a * sigma_a;
        let (a, b, c) = (dt.powi(4) / 4.0 * q, dt.powi(3) / 2.0 * q, dt * dt * q);
        let qm = Matrix4::new(
            a, 0.0, b, 0.0, //
            0.0, a, 0.0, b, //
            b, 0.0, c, 0.0, //
            0.0, b, 0.0, c,
        );
        self.x = f * self.x;
        self.p = f * self.p * f.transpose() + qm;
    }

    /// The innovation of a position measurement `z` with noise `r` (m, one sigma): the
    /// residual and its covariance.
    fn innovation(&self, z: [f64; 2], r: f64) -> (Vector2<f64>, Matrix2<f64>) {
        let h = h();
        let y = Vector2::new(z[0], z[1]) - h * self.x;
        let s = h * self.p * h.transpose() + Matrix2::identity() * (r * r);
        (y, s)
    }

    /// The squared Mahalanobis distance of `z` from the predicted position (∞ when the
    /// covariance is not invertible).
    pub fn mahalanobis2(&self, z: [f64; 2], r: f64) -> f64 {
        let (y, s) = self.innovation(z, r);
        match s.try_inverse() {
            Some(si) => (y.transpose() * si * y)[(0, 0)],
            None => f64::INFINITY,
        }
    }

    /// Takes in a position measurement `z` with noise `r`.
    pub fn update(&mut self, z: [f64; 2], r: f64) {
        let (y, s) = self.innovation(z, r);
        let Some(si) = s.try_inverse() else { return };
        let h = h();
        let k = self.p * h.transpose() * si;
        self.x += k * y;
        // Joseph form: stays symmetric and positive definite.
        let ikh = Matrix4::identity() - k * h;
        self.p =
            ikh * self.p * ikh.transpose() + k * (Matrix2::identity() * (r * r)) * k.transpose();
    }

    /// The state seen from a vehicle frame that moved by `(dx, dy)` and turned by `dtheta`
    /// (the old frame's coordinates of the new origin, and its heading): positions shift and
    /// rotate, velocities rotate.
    pub fn to_moved_frame(&mut self, dx: f64, dy: f64, dtheta: f64) {
        let (s, c) = (-dtheta).sin_cos();
        let r = Matrix2::new(c, -s, s, c);
        let pos = r * Vector2::new(self.x[0] - dx, self.x[1] - dy);
        let vel = r * Vector2::new(self.x[2], self.x[3]);
        self.x = Vector4::new(pos[0], pos[1], vel[0], vel[1]);
        let mut t = Matrix4::zeros();
        t.fixed_view_mut::<2, 2>(0, 0).copy_from(&r);
        t.fixed_view_mut::<2, 2>(2, 2).copy_from(&r);
        self.p = t * self.p * t.transpose();
    }

    pub fn position(&self) -> [f64; 2] {
        [self.x[0], self.x[1]]
    }

    pub fn velocity(&self) -> [f64; 2] {
        [self.x[2], self.x[3]]
    }

    /// The 2×2 covariance block starting at row and column `at` (0: position, 2: velocity).
    pub fn cov(&self, at: usize) -> [[f64; 2]; 2] {
        let b = self.p.fixed_view::<2, 2>(at, at);
        [[b[(0, 0)], b[(0, 1)]], [b[(1, 0)], b[(1, 1)]]]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_target_at_constant_velocity_is_followed_and_its_speed_found() {
        let mut k = Kalman::new([5.0, 2.0], 0.2, 2.0);
        let (vx, vy) = (1.2, -0.4);
        let dt = 0.1;
        let mut noise = 0x1234_5678u64;
        for i in 1..=60 {
            k.predict(dt, 1.0);
            noise = noise
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let n = ((noise >> 33) as f64 / (1u64 << 31) as f64 - 0.5) * 0.2;
            let t = i as f64 * dt;
            k.update([5.0 + vx * t + n, 2.0 + vy * t - n], 0.1);
        }
        let v = k.velocity();
        assert!((v[0] - vx).abs() < 0.1 && (v[1] - vy).abs() < 0.1, "{v:?}");
        let cov = k.cov(2);
        assert!(cov[0][0] > 0.0 && cov[0][0] < 0.1 && (cov[0][1] - cov[1][0]).abs() < 1e-12);
        assert!(k.mahalanobis2(k.position(), 0.1) < 1e-9);
        assert!(k.mahalanobis2([k.position()[0] + 5.0, 0.0], 0.1) > 100.0);
    }

    #[test]
    fn a_moved_frame_shifts_and_turns_the_state() {
        let mut k = Kalman::new([10.0, 0.0], 0.1, 1.0);
        k.x[2] = 1.0;
        // The car drove 2 m forward and turned left by 90°: the point is now 8 m to its right,
        // moving toward its right.
        k.to_moved_frame(2.0, 0.0, std::f64::consts::FRAC_PI_2);
        let p = k.position();
        let v = k.velocity();
        assert!(
            (p[0] - 0.0).abs() < 1e-9 && (p[1] + 8.0).abs() < 1e-9,
            "{p:?}"
        );
        assert!((v[0]).abs() < 1e-9 && (v[1] + 1.0).abs() < 1e-9, "{v:?}");
    }
}

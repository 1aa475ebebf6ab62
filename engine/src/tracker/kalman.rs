//! Constant-velocity Kalman filter in 3-D with isotropic noise.
//!
//! State `[x, v]` per axis. The model is white-noise acceleration with spectral density
//! `q` (unit²/s³); over a step `dt`:
//!
//! ```text
//! F = [[1, dt], [0, 1]]        Q = q · [[dt³/3, dt²/2], [dt²/2, dt]]
//! ```
//!
//! The measurement is the position with isotropic variance `r`. With isotropic `Q`, `r`
//! and initial covariance, the three axes share one 2×2 covariance, so the filter keeps
//! three numbers (`pxx`, `pxv`, `pvv`) instead of a 6×6 matrix; this is exact, not an
//! approximation, as long as the noise stays isotropic.

use nalgebra::{Point3, Vector3};

/// One constant-velocity track state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CvFilter {
    /// Position, world frame.
    pub position: Point3<f64>,
    /// Velocity, world frame, unit/s.
    pub velocity: Vector3<f64>,
    /// Per-axis position variance.
    pub pxx: f64,
    /// Per-axis position–velocity covariance.
    pub pxv: f64,
    /// Per-axis velocity variance.
    pub pvv: f64,
}

impl CvFilter {
    /// A filter at `position` with zero velocity, position variance `r` and velocity
    /// variance `v_var`.
    pub fn new(position: Point3<f64>, r: f64, v_var: f64) -> Self {
        CvFilter {
            position,
            velocity: Vector3::zeros(),
            pxx: r,
            pxv: 0.0,
            pvv: v_var,
        }
    }

    /// The predicted position and its per-axis variance `dt` seconds ahead (no change).
    pub fn predicted(&self, dt: f64, q: f64) -> (Point3<f64>, f64) {
        let pxx = self.pxx + 2.0 * dt * self.pxv + dt * dt * self.pvv + q * dt * dt * dt / 3.0;
        (self.position + self.velocity * dt, pxx)
    }

    /// Propagates the state `dt ≥ 0` seconds.
    pub fn predict(&mut self, dt: f64, q: f64) {
        let (p, pxx) = self.predicted(dt, q);
        self.position = p;
        self.pxv += dt * self.pvv + q * dt * dt / 2.0;
        self.pvv += q * dt;
        self.pxx = pxx;
    }

    /// Innovation variance per axis for a measurement of variance `r`.
    pub fn innovation_variance(&self, r: f64) -> f64 {
        self.pxx + r
    }

    /// Squared Mahalanobis distance of a measurement `z` with variance `r`.
    pub fn mahalanobis2(&self, z: &Point3<f64>, r: f64) -> f64 {
        (z - self.position).norm_squared() / self.innovation_variance(r)
    }

    /// Measurement update with position `z` of per-axis variance `r`.
    pub fn update(&mut self, z: &Point3<f64>, r: f64) {
        let s = self.pxx + r;
        let kx = self.pxx / s;
        let kv = self.pxv / s;
        let innov = z - self.position;
        self.position += innov * kx;
        self.velocity += innov * kv;
        let (pxx, pxv, pvv) = (self.pxx, self.pxv, self.pvv);
        self.pxx = (1.0 - kx) * pxx;
        self.pxv = (1.0 - kx) * pxv;
        self.pvv = pvv - kv * pxv;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn predict_and_update_match_hand_computation() {
        let mut f = CvFilter::new(Point3::new(1.0, 0.0, 0.0), 0.01, 1.0);
        f.velocity = Vector3::new(2.0, 0.0, 0.0);
        f.predict(0.5, 0.4);
        // pxx = 0.01 + 0 + 0.25·1 + 0.4·0.125/3
        assert!((f.pxx - (0.26 + 0.05 / 3.0)).abs() < 1e-15);
        assert!((f.pxv - (0.5 + 0.4 * 0.125)).abs() < 1e-15);
        assert!((f.pvv - 1.2).abs() < 1e-15);
        assert_eq!(f.position, Point3::new(2.0, 0.0, 0.0));
        let (pxx, pxv) = (f.pxx, f.pxv);
        f.update(&Point3::new(3.0, 0.0, 0.0), pxx);
        // Equal variances: the position moves half-way.
        assert!((f.position.x - 2.5).abs() < 1e-15);
        assert!((f.velocity.x - (2.0 + pxv / (2.0 * pxx))).abs() < 1e-12);
        assert!((f.pxx - pxx / 2.0).abs() < 1e-15);
    }

    #[test]
    fn constant_velocity_is_learnt_exactly() {
        let mut f = CvFilter::new(Point3::origin(), 1e-6, 4.0);
        let v = Vector3::new(0.3, -0.2, 0.1);
        for k in 1..200 {
            f.predict(0.01, 1.0);
            f.update(&Point3::from(v * (k as f64 * 0.01)), 1e-6);
        }
        assert!((f.velocity - v).norm() < 1e-6, "{:?}", f.velocity);
    }
}

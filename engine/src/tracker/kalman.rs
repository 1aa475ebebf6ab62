//! Constant-velocity Kalman filter in 3-D.
//!
//! State `[x, v]` (position and velocity, 3 each). The model is white-noise acceleration
//! with isotropic spectral density `q` (unit²/s³); over a step `dt`:
//!
//! ```text
//! F = [[I, dt·I], [0, I]]        Q = q · [[dt³/3·I, dt²/2·I], [dt²/2·I, dt·I]]
//! ```
//!
//! The 6×6 covariance is kept as its three 3×3 blocks `Pxx`, `Pxv`, `Pvv`. Two kinds of
//! measurement: a 3-D position with isotropic variance `r` ([`CvFilter::update`]), and a
//! ray — one camera's view of the point, which fixes the two directions across the ray and
//! says nothing along it ([`CvFilter::update_ray`]). After a ray the covariance is no
//! longer isotropic: the depth along the ray stays as uncertain as the prediction, which
//! is what keeps the gate of the next 3-D point honest.

use nalgebra::{Matrix2, Matrix3, Matrix3x2, Point3, Vector2, Vector3};

/// One constant-velocity track state.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CvFilter {
    /// Position, world frame.
    pub position: Point3<f64>,
    /// Velocity, world frame, unit/s.
    pub velocity: Vector3<f64>,
    /// Position covariance.
    pub pxx: Matrix3<f64>,
    /// Position–velocity cross-covariance `E[δx δvᵀ]`.
    pub pxv: Matrix3<f64>,
    /// Velocity covariance.
    pub pvv: Matrix3<f64>,
}

/// Two unit vectors orthogonal to the unit vector `d` and to each other.
fn across(d: &Vector3<f64>) -> Matrix3x2<f64> {
    let a = if d.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let u = d.cross(&a).normalize();
    let w = d.cross(&u);
    Matrix3x2::from_columns(&[u, w])
}

fn symmetric(m: &Matrix3<f64>) -> Matrix3<f64> {
    (m + m.transpose()) * 0.5
}

impl CvFilter {
    /// A filter at `position` with zero velocity, position variance `r` and velocity
    /// variance `v_var` (per axis).
    pub fn new(position: Point3<f64>, r: f64, v_var: f64) -> Self {
        CvFilter {
            position,
            velocity: Vector3::zeros(),
            pxx: Matrix3::identity() * r,
            pxv: Matrix3::zeros(),
            pvv: Matrix3::identity() * v_var,
        }
    }

    /// Mean per-axis position variance (a third of the trace of `Pxx`).
    pub fn variance(&self) -> f64 {
        self.pxx.trace() / 3.0
    }

    /// The predicted position and its mean per-axis variance `dt` seconds ahead (no
    /// change).
    pub fn predicted(&self, dt: f64, q: f64) -> (Point3<f64>, f64) {
        let pxx = self.predicted_pxx(dt, q);
        (self.position + self.velocity * dt, pxx.trace() / 3.0)
    }

    fn predicted_pxx(&self, dt: f64, q: f64) -> Matrix3<f64> {
        self.pxx
            + (self.pxv + self.pxv.transpose()) * dt
            + self.pvv * (dt * dt)
            + Matrix3::identity() * (q * dt * dt * dt / 3.0)
    }

    /// Propagates the state `dt ≥ 0` seconds.
    pub fn predict(&mut self, dt: f64, q: f64) {
        let pxx = self.predicted_pxx(dt, q);
        self.position += self.velocity * dt;
        self.pxv += self.pvv * dt + Matrix3::identity() * (q * dt * dt / 2.0);
        self.pvv += Matrix3::identity() * (q * dt);
        self.pxx = pxx;
    }

    /// Innovation covariance for a 3-D measurement of per-axis variance `r`.
    pub fn innovation_covariance(&self, r: f64) -> Matrix3<f64> {
        self.pxx + Matrix3::identity() * r
    }

    /// Squared Mahalanobis distance of a measurement `z` with per-axis variance `r`
    /// (infinite when the innovation covariance is singular).
    pub fn mahalanobis2(&self, z: &Point3<f64>, r: f64) -> f64 {
        let innov = z - self.position;
        match self.innovation_covariance(r).try_inverse() {
            Some(s_inv) => innov.dot(&(s_inv * innov)),
            None => f64::INFINITY,
        }
    }

    /// Measurement update with position `z` of per-axis variance `r`.
    pub fn update(&mut self, z: &Point3<f64>, r: f64) {
        let Some(s_inv) = self.innovation_covariance(r).try_inverse() else {
            return;
        };
        let kx = self.pxx * s_inv;
        let kv = self.pxv.transpose() * s_inv;
        let innov = z - self.position;
        self.position += kx * innov;
        self.velocity += kv * innov;
        let (pxx, pxv) = (self.pxx, self.pxv);
        self.pxx = symmetric(&(pxx - kx * pxx));
        self.pxv = pxv - kx * pxv;
        self.pvv = symmetric(&(self.pvv - kv * pxv));
    }

    /// The innovation across a ray (`origin`, unit `direction`) and its 2×2 covariance
    /// for a cross-ray variance `r`, in the basis `b` of the two cross-ray directions.
    fn ray_innovation(
        &self,
        origin: &Point3<f64>,
        direction: &Vector3<f64>,
        r: f64,
    ) -> (Matrix3x2<f64>, Vector2<f64>, Matrix2<f64>) {
        let b = across(direction);
        let innov = b.transpose() * (origin - self.position);
        let s = b.transpose() * self.pxx * b + Matrix2::identity() * r;
        (b, innov, s)
    }

    /// Squared Mahalanobis distance (2 degrees of freedom) of the prediction from a ray
    /// with cross-ray variance `r` (infinite when singular).
    pub fn ray_mahalanobis2(&self, origin: &Point3<f64>, direction: &Vector3<f64>, r: f64) -> f64 {
        let (_, innov, s) = self.ray_innovation(origin, direction, r);
        match s.try_inverse() {
            Some(s_inv) => innov.dot(&(s_inv * innov)),
            None => f64::INFINITY,
        }
    }

    /// Measurement update with a ray (`origin`, unit `direction`, world frame) the point
    /// lies on, with per-direction variance `r` across the ray: the position moves towards
    /// the ray, the depth along it keeps the prediction's uncertainty.
    pub fn update_ray(&mut self, origin: &Point3<f64>, direction: &Vector3<f64>, r: f64) {
        let (b, innov, s) = self.ray_innovation(origin, direction, r);
        let Some(s_inv) = s.try_inverse() else {
            return;
        };
        let kx = self.pxx * b * s_inv;
        let kv = self.pxv.transpose() * b * s_inv;
        self.position += kx * innov;
        self.velocity += kv * innov;
        let (pxx, pxv) = (self.pxx, self.pxv);
        self.pxx = symmetric(&(pxx - kx * (b.transpose() * pxx)));
        self.pxv = pxv - kx * (b.transpose() * pxv);
        self.pvv = symmetric(&(self.pvv - kv * (b.transpose() * pxv)));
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
        // pxx = 0.01 + 0 + 0.25·1 + 0.4·0.125/3, on every axis, no cross terms.
        let i = Matrix3::identity();
        assert!((f.pxx - i * (0.26 + 0.05 / 3.0)).norm() < 1e-15);
        assert!((f.pxv - i * (0.5 + 0.4 * 0.125)).norm() < 1e-15);
        assert!((f.pvv - i * 1.2).norm() < 1e-15);
        assert_eq!(f.position, Point3::new(2.0, 0.0, 0.0));
        let (pxx, pxv) = (f.pxx[(0, 0)], f.pxv[(0, 0)]);
        f.update(&Point3::new(3.0, 0.0, 0.0), pxx);
        // Equal variances: the position moves half-way.
        assert!((f.position.x - 2.5).abs() < 1e-15);
        assert!((f.velocity.x - (2.0 + pxv / (2.0 * pxx))).abs() < 1e-12);
        assert!((f.pxx - i * (pxx / 2.0)).norm() < 1e-15);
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

    #[test]
    fn a_ray_fixes_the_position_across_it_and_leaves_the_depth_uncertain() {
        let mut f = CvFilter::new(Point3::new(0.1, 0.2, 3.0), 0.01, 1.0);
        // A ray along z through (0, 0): x and y move to it, z stays.
        let (o, d) = (Point3::new(0.0, 0.0, 0.0), Vector3::z());
        let before = f.ray_mahalanobis2(&o, &d, 1e-8);
        assert!(
            (before - (0.01 + 0.04) / (0.01 + 1e-8)).abs() < 1e-6,
            "{before}"
        );
        f.update_ray(&o, &d, 1e-8);
        assert!(
            f.position.x.abs() < 1e-5 && f.position.y.abs() < 1e-5,
            "{f:?}"
        );
        assert!((f.position.z - 3.0).abs() < 1e-12);
        assert!(f.pxx[(0, 0)] < 1e-7 && f.pxx[(1, 1)] < 1e-7);
        assert!((f.pxx[(2, 2)] - 0.01).abs() < 1e-15);
        assert!(f.ray_mahalanobis2(&o, &d, 1e-8) < 1e-3);
        // A second, crossing ray (along x, through z = 2.9) then fixes the depth.
        f.update_ray(&Point3::new(0.0, 0.0, 2.9), &Vector3::x(), 1e-8);
        assert!((f.position.z - 2.9).abs() < 1e-5, "{f:?}");
        // A 3-D point far along the first ray is still inside a 4σ gate of the depth.
        let mut g = CvFilter::new(Point3::new(0.0, 0.0, 3.0), 1e-6, 1.0);
        g.predict(0.2, 1.0);
        g.update_ray(&o, &d, 1e-8);
        let deep = Point3::new(0.0, 0.0, 3.3);
        let wide = Point3::new(0.3, 0.0, 3.0);
        assert!(g.mahalanobis2(&deep, 1e-6) < 16.0);
        assert!(g.mahalanobis2(&wide, 1e-6) > 1e3);
    }
}

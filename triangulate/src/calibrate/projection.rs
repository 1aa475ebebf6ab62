//! Projection through the full camera model with analytic Jacobians, shared by the
//! intrinsic Levenberg–Marquardt and the bundle adjustment.
//!
//! ```text
//! x_c = R X + t,  n = (x_c/z_c, y_c/z_c),  d = distort(n),
//! u = fx d_x + skew d_y + cx,  v = fy d_y + cy
//! ```
//!
//! Pose updates are left perturbations: `R ← exp([ω]×) R`, `t ← t + τ`, so that
//! `∂x_c/∂ω = −[R X]×` and `∂x_c/∂τ = I`.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Point2, Point3, Rotation3, SMatrix, Vector3};

use crate::distortion::Distortion;

/// Parameters of one camera (or one board view), as plain numbers for optimisation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct CameraParams {
    /// `fx, fy, cx, cy, skew`.
    pub k: [f64; 5],
    /// OpenCV `k1, k2, p1, p2, k3`.
    pub dist: [f64; 5],
    /// World→camera rotation.
    pub r: Matrix3<f64>,
    /// World→camera translation.
    pub t: Vector3<f64>,
}

/// A projection and its Jacobians.
#[derive(Debug, Clone, Copy)]
pub(crate) struct ProjectionJacobian {
    /// The pixel.
    pub pixel: Point2<f64>,
    /// ∂pixel/∂(fx, fy, cx, cy, skew).
    pub d_k: SMatrix<f64, 2, 5>,
    /// ∂pixel/∂(k1, k2, p1, p2, k3).
    pub d_dist: SMatrix<f64, 2, 5>,
    /// ∂pixel/∂(ω, τ), left perturbation.
    pub d_pose: SMatrix<f64, 2, 6>,
    /// ∂pixel/∂X.
    pub d_point: Matrix2x3<f64>,
}

/// Smallest depth (camera-frame z, in length units) treated as "in front".
pub(crate) const MIN_DEPTH: f64 = 1e-9;

/// The skew-symmetric matrix `[v]×`.
pub(crate) fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// `exp([ω]×)` as a matrix.
pub(crate) fn exp_so3(omega: &Vector3<f64>) -> Matrix3<f64> {
    *Rotation3::new(*omega).matrix()
}

/// Re-orthonormalises a nearly orthonormal matrix (nearest rotation, det +1).
pub(crate) fn nearest_rotation(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let mut r = u * v_t;
    if r.determinant() < 0.0 {
        let mut u2 = u;
        for i in 0..3 {
            u2[(i, 2)] = -u2[(i, 2)];
        }
        r = u2 * v_t;
    }
    r.iter().all(|x| x.is_finite()).then_some(r)
}

impl CameraParams {
    /// Projects `x` only; `None` when the point is not in front of the camera.
    pub(crate) fn project(&self, x: &Point3<f64>) -> Option<Point2<f64>> {
        let pc = self.r * x.coords + self.t;
        if !(pc.z > MIN_DEPTH) {
            return None;
        }
        let n = nalgebra::Vector2::new(pc.x / pc.z, pc.y / pc.z);
        let d = Distortion::from_opencv(self.dist).distort(n);
        let [fx, fy, cx, cy, s] = self.k;
        Some(Point2::new(fx * d.x + s * d.y + cx, fy * d.y + cy))
    }

    /// Projects `x` with all Jacobians; `None` when the point is not in front.
    pub(crate) fn project_with_jacobian(&self, x: &Point3<f64>) -> Option<ProjectionJacobian> {
        let rx = self.r * x.coords;
        let pc = rx + self.t;
        if !(pc.z > MIN_DEPTH) {
            return None;
        }
        let iz = 1.0 / pc.z;
        let n = nalgebra::Vector2::new(pc.x * iz, pc.y * iz);
        let lens = Distortion::from_opencv(self.dist);
        let d = lens.distort(n);
        let [fx, fy, cx, cy, s] = self.k;
        let pixel = Point2::new(fx * d.x + s * d.y + cx, fy * d.y + cy);

        let k2 = Matrix2::new(fx, s, 0.0, fy);
        let dn_dpc = Matrix2x3::new(iz, 0.0, -n.x * iz, 0.0, iz, -n.y * iz);
        let d_pc = k2 * lens.jacobian(n) * dn_dpc;

        let mut d_k = SMatrix::<f64, 2, 5>::zeros();
        d_k[(0, 0)] = d.x;
        d_k[(1, 1)] = d.y;
        d_k[(0, 2)] = 1.0;
        d_k[(1, 3)] = 1.0;
        d_k[(0, 4)] = d.y;

        let (x, y) = (n.x, n.y);
        let r2 = x * x + y * y;
        let (r4, r6) = (r2 * r2, r2 * r2 * r2);
        // ∂d/∂(k1, k2, p1, p2, k3), then through K₂.
        let dd = SMatrix::<f64, 2, 5>::new(
            x * r2,
            x * r4,
            2.0 * x * y,
            r2 + 2.0 * x * x,
            x * r6,
            y * r2,
            y * r4,
            r2 + 2.0 * y * y,
            2.0 * x * y,
            y * r6,
        );
        let d_dist = k2 * dd;

        let mut d_pose = SMatrix::<f64, 2, 6>::zeros();
        d_pose
            .fixed_view_mut::<2, 3>(0, 0)
            .copy_from(&(d_pc * (-skew(&rx))));
        d_pose.fixed_view_mut::<2, 3>(0, 3).copy_from(&d_pc);
        let d_point = d_pc * self.r;
        Some(ProjectionJacobian {
            pixel,
            d_k,
            d_dist,
            d_pose,
            d_point,
        })
    }

    /// Applies a left-perturbation pose step.
    pub(crate) fn apply_pose_step(&mut self, omega: &Vector3<f64>, tau: &Vector3<f64>) {
        self.r = exp_so3(omega) * self.r;
        self.t += tau;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> CameraParams {
        CameraParams {
            k: [800.0, 790.0, 320.0, 240.0, 0.7],
            dist: [-0.2, 0.05, 0.001, -0.002, 0.01],
            r: exp_so3(&Vector3::new(0.1, -0.3, 0.2)),
            t: Vector3::new(0.1, -0.2, 2.5),
        }
    }

    /// Every analytic Jacobian against central differences.
    #[test]
    fn jacobians_match_finite_differences() {
        let c = params();
        let x = Point3::new(0.3, -0.2, 0.4);
        let j = c.project_with_jacobian(&x).unwrap();
        let h = 1e-6;
        let num = |f: &dyn Fn(f64) -> Point2<f64>| (f(h) - f(-h)) / (2.0 * h);
        for i in 0..5 {
            let d = num(&|e| {
                let mut c2 = c;
                c2.k[i] += e;
                c2.project(&x).unwrap()
            });
            assert!(
                (d - j.d_k.column(i)).norm() < 1e-5 * (1.0 + d.norm()),
                "k{i}"
            );
            let d = num(&|e| {
                let mut c2 = c;
                c2.dist[i] += e;
                c2.project(&x).unwrap()
            });
            assert!(
                (d - j.d_dist.column(i)).norm() < 1e-4 * (1.0 + d.norm()),
                "dist{i}"
            );
        }
        for i in 0..6 {
            let d = num(&|e| {
                let mut c2 = c;
                let mut step = nalgebra::Vector6::zeros();
                step[i] = e;
                c2.apply_pose_step(
                    &step.fixed_rows::<3>(0).into(),
                    &step.fixed_rows::<3>(3).into(),
                );
                c2.project(&x).unwrap()
            });
            assert!(
                (d - j.d_pose.column(i)).norm() < 1e-4 * (1.0 + d.norm()),
                "pose{i}"
            );
        }
        for i in 0..3 {
            let d = num(&|e| {
                let mut x2 = x;
                x2[i] += e;
                c.project(&x2).unwrap()
            });
            assert!(
                (d - j.d_point.column(i)).norm() < 1e-4 * (1.0 + d.norm()),
                "X{i}"
            );
        }
    }
}

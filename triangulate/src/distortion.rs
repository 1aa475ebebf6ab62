//! The OpenCV 5-coefficient lens model (`k1, k2, p1, p2, k3`) on normalised image
//! coordinates, and its inverse.
//!
//! With `(x, y)` the undistorted normalised coordinates (`X/Z`, `Y/Z` in the camera frame)
//! and `r² = x² + y²`:
//!
//! ```text
//! radial = 1 + k1 r² + k2 r⁴ + k3 r⁶
//! x_d = x · radial + 2 p1 x y + p2 (r² + 2 x²)
//! y_d = y · radial + p1 (r² + 2 y²) + 2 p2 x y
//! ```
//!
//! exactly as `cv::projectPoints` with a 5-element distortion vector. The inverse has no
//! closed form; [`Distortion::undistort`] solves it by Newton's method to a tolerance the
//! caller gives (the camera model asks for 1e-6 px) and refuses points outside the region
//! where the radial polynomial is monotonic, where the model has no unique inverse.

use nalgebra::{Matrix2, Vector2};

/// Newton iterations before [`Distortion::undistort`] gives up. Inside the valid region the
/// iteration converges quadratically; 8–10 steps reach 1e-12 for real lenses.
pub const MAX_UNDISTORT_ITERATIONS: usize = 50;

/// Largest normalised radius we ever consider (tan of ~84°): beyond it a pinhole camera
/// does not image at all, so the valid region is capped here even for a lens whose
/// polynomial stays monotonic further out.
pub const MAX_MODEL_RADIUS: f64 = 10.0;

/// OpenCV 5-coefficient distortion: radial `k1, k2, k3`, tangential `p1, p2`.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Distortion {
    /// Radial coefficient of r².
    pub k1: f64,
    /// Radial coefficient of r⁴.
    pub k2: f64,
    /// Tangential coefficient p1.
    pub p1: f64,
    /// Tangential coefficient p2.
    pub p2: f64,
    /// Radial coefficient of r⁶.
    pub k3: f64,
}

/// Why undistortion of a point failed.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum UndistortError {
    /// The input was NaN or infinite.
    #[error("distorted point ({x}, {y}) is not finite")]
    NonFinite {
        /// Normalised distorted x.
        x: f64,
        /// Normalised distorted y.
        y: f64,
    },
    /// The point lies outside the region where the lens model is invertible.
    #[error(
        "distorted point ({x:.6}, {y:.6}) lies outside the lens model's valid region \
         (undistorted radius must stay below {r_max:.4} in normalised units)"
    )]
    OutsideValidRegion {
        /// Normalised distorted x.
        x: f64,
        /// Normalised distorted y.
        y: f64,
        /// Largest normalised undistorted radius where the model is monotonic.
        r_max: f64,
    },
    /// Newton's method did not reach the tolerance.
    #[error(
        "undistortion of ({x:.6}, {y:.6}) did not converge (residual {residual:.3e} in \
         normalised units)"
    )]
    NoConvergence {
        /// Normalised distorted x.
        x: f64,
        /// Normalised distorted y.
        y: f64,
        /// Remaining residual.
        residual: f64,
    },
}

impl Distortion {
    /// No distortion.
    pub const NONE: Distortion = Distortion {
        k1: 0.0,
        k2: 0.0,
        p1: 0.0,
        p2: 0.0,
        k3: 0.0,
    };

    /// From OpenCV's order `[k1, k2, p1, p2, k3]`.
    pub fn from_opencv(c: [f64; 5]) -> Self {
        Distortion {
            k1: c[0],
            k2: c[1],
            p1: c[2],
            p2: c[3],
            k3: c[4],
        }
    }

    /// In OpenCV's order `[k1, k2, p1, p2, k3]`.
    pub fn to_opencv(&self) -> [f64; 5] {
        [self.k1, self.k2, self.p1, self.p2, self.k3]
    }

    /// True when every coefficient is exactly zero (projection is then a pure pinhole).
    pub fn is_none(&self) -> bool {
        self.to_opencv().iter().all(|&c| c == 0.0)
    }

    /// Maps undistorted normalised coordinates to distorted ones (the forward model).
    #[inline]
    pub fn distort(&self, p: Vector2<f64>) -> Vector2<f64> {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        let two_xy = 2.0 * x * y;
        Vector2::new(
            x * radial + self.p1 * two_xy + self.p2 * (r2 + 2.0 * x * x),
            y * radial + self.p1 * (r2 + 2.0 * y * y) + self.p2 * two_xy,
        )
    }

    /// Jacobian of [`Distortion::distort`] with respect to the undistorted coordinates.
    #[inline]
    pub fn jacobian(&self, p: Vector2<f64>) -> Matrix2<f64> {
        let (x, y) = (p.x, p.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3));
        // d radial / d r²
        let d_radial = self.k1 + r2 * (2.0 * self.k2 + 3.0 * r2 * self.k3);
        let dxd_dx = radial + 2.0 * x * x * d_radial + 2.0 * self.p1 * y + 6.0 * self.p2 * x;
        let dxd_dy = 2.0 * x * y * d_radial + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
        let dyd_dx = 2.0 * x * y * d_radial + 2.0 * self.p1 * x + 2.0 * self.p2 * y;
        let dyd_dy = radial + 2.0 * y * y * d_radial + 6.0 * self.p1 * y + 2.0 * self.p2 * x;
        Matrix2::new(dxd_dx, dxd_dy, dyd_dx, dyd_dy)
    }

    /// The largest undistorted normalised radius up to which the radial part
    /// `r · (1 + k1 r² + k2 r⁴ + k3 r⁶)` is strictly increasing, capped at
    /// [`MAX_MODEL_RADIUS`]. Beyond it two undistorted points map to one distorted point
    /// and the model cannot be inverted.
    pub fn valid_radius(&self) -> f64 {
        // d/dr [r · radial(r²)] = 1 + 3 k1 s + 5 k2 s² + 7 k3 s³ with s = r².
        let deriv = |s: f64| 1.0 + s * (3.0 * self.k1 + s * (5.0 * self.k2 + s * 7.0 * self.k3));
        let s_cap = MAX_MODEL_RADIUS * MAX_MODEL_RADIUS;
        // Bracket the first sign change on a fine grid (the cubic has at most three roots),
        // then bisect.
        const STEPS: usize = 4096;
        let mut prev = 0.0;
        for i in 1..=STEPS {
            let s = s_cap * (i as f64 / STEPS as f64).powi(2);
            if deriv(s) <= 0.0 {
                let (mut lo, mut hi) = (prev, s);
                for _ in 0..60 {
                    let mid = 0.5 * (lo + hi);
                    if deriv(mid) > 0.0 {
                        lo = mid;
                    } else {
                        hi = mid;
                    }
                }
                return lo.sqrt();
            }
            prev = s;
        }
        MAX_MODEL_RADIUS
    }

    /// Inverts [`Distortion::distort`]: finds undistorted `p` with `distort(p) = p_d` to
    /// within `tolerance` (normalised units; divide a pixel tolerance by the focal length).
    ///
    /// `r_max` is the valid radius ([`Distortion::valid_radius`], cache it: it does not
    /// change per point). Fails, rather than returning a wrong answer, when the point is not
    /// finite, when the iteration leaves the valid region or meets a singular Jacobian, or
    /// when it does not converge.
    pub fn undistort(
        &self,
        p_d: Vector2<f64>,
        r_max: f64,
        tolerance: f64,
    ) -> Result<Vector2<f64>, UndistortError> {
        if !(p_d.x.is_finite() && p_d.y.is_finite()) {
            return Err(UndistortError::NonFinite { x: p_d.x, y: p_d.y });
        }
        if self.is_none() {
            return Ok(p_d);
        }
        let outside = UndistortError::OutsideValidRegion {
            x: p_d.x,
            y: p_d.y,
            r_max,
        };
        let mut p = p_d;
        if p.norm() > r_max {
            // Start inside the valid region on the same ray.
            p *= 0.5 * r_max / p.norm();
        }
        let mut residual = f64::INFINITY;
        for _ in 0..MAX_UNDISTORT_ITERATIONS {
            let err = self.distort(p) - p_d;
            residual = err.norm();
            if residual <= tolerance {
                return if p.norm() <= r_max {
                    Ok(p)
                } else {
                    Err(outside)
                };
            }
            let jac = self.jacobian(p);
            let det = jac.determinant();
            if !det.is_finite() || det <= 1e-12 {
                return Err(outside);
            }
            let inv = Matrix2::new(jac.m22, -jac.m12, -jac.m21, jac.m11) / det;
            let mut step = inv * err;
            // Damp steps that would leave the valid region.
            let mut next = p - step;
            let mut halvings = 0;
            while next.norm() > r_max && halvings < 30 {
                step *= 0.5;
                next = p - step;
                halvings += 1;
            }
            if next.norm() > r_max {
                return Err(outside);
            }
            p = next;
        }
        Err(UndistortError::NoConvergence {
            x: p_d.x,
            y: p_d.y,
            residual,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    fn lens() -> Distortion {
        Distortion::from_opencv([-0.28, 0.07, 0.0012, -0.0008, -0.006])
    }

    #[test]
    fn distort_matches_hand_computed_value() {
        // x = 0.1, y = -0.2: r² = 0.05, radial = 1 + 0.1*0.05 + 0.01*0.0025 + 0.001*1.25e-4
        let d = Distortion::from_opencv([0.1, 0.01, 0.001, 0.002, 0.001]);
        let p = d.distort(Vector2::new(0.1, -0.2));
        let radial = 1.0 + 0.1 * 0.05 + 0.01 * 0.0025 + 0.001 * 0.000125;
        let xd = 0.1 * radial + 2.0 * 0.001 * 0.1 * -0.2 + 0.002 * (0.05 + 2.0 * 0.01);
        let yd = -0.2 * radial + 0.001 * (0.05 + 2.0 * 0.04) + 2.0 * 0.002 * 0.1 * -0.2;
        assert_relative_eq!(p.x, xd, epsilon = 1e-15);
        assert_relative_eq!(p.y, yd, epsilon = 1e-15);
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let d = lens();
        let p = Vector2::new(0.31, -0.22);
        let j = d.jacobian(p);
        let h = 1e-7;
        for c in 0..2 {
            let mut dp = Vector2::zeros();
            dp[c] = h;
            let num = (d.distort(p + dp) - d.distort(p - dp)) / (2.0 * h);
            assert_relative_eq!(j[(0, c)], num.x, epsilon = 1e-7);
            assert_relative_eq!(j[(1, c)], num.y, epsilon = 1e-7);
        }
    }

    #[test]
    fn undistort_inverts_distort() {
        let d = lens();
        let r_max = d.valid_radius();
        for &(x, y) in &[(0.0, 0.0), (0.4, 0.3), (-0.6, 0.1), (0.05, -0.7)] {
            let p = Vector2::new(x, y);
            let q = d.undistort(d.distort(p), r_max, 1e-14).unwrap();
            assert_relative_eq!(p, q, epsilon = 1e-12);
        }
    }

    #[test]
    fn valid_radius_of_barrel_lens_is_where_derivative_vanishes() {
        // k1 only: 1 + 3 k1 r² = 0 → r = sqrt(-1 / (3 k1)).
        let d = Distortion::from_opencv([-0.3, 0.0, 0.0, 0.0, 0.0]);
        assert_relative_eq!(d.valid_radius(), (1.0f64 / 0.9).sqrt(), epsilon = 1e-9);
        assert_eq!(Distortion::NONE.valid_radius(), MAX_MODEL_RADIUS);
    }

    #[test]
    fn undistort_refuses_points_beyond_the_fold() {
        let d = Distortion::from_opencv([-0.3, 0.0, 0.0, 0.0, 0.0]);
        let r_max = d.valid_radius();
        // The largest distorted radius reachable is g(r_max); beyond it nothing maps there.
        let g_max = r_max * (1.0 - 0.3 * r_max * r_max);
        let err = d
            .undistort(Vector2::new(g_max * 1.05, 0.0), r_max, 1e-12)
            .unwrap_err();
        assert!(matches!(err, UndistortError::OutsideValidRegion { .. }));
        assert!(matches!(
            d.undistort(Vector2::new(f64::NAN, 0.0), r_max, 1e-12),
            Err(UndistortError::NonFinite { .. })
        ));
    }
}

//! The outputs' coordinate frames: the rig's world (Z up) as it is, or Motive's default
//! Y-up streaming frame (`up_axis = "y"`).

use crate::rig::outputs::UpAxis;

/// Maps world coordinates and orientations into an output's frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Axes(pub UpAxis);

impl Axes {
    /// A point or position: Y up is `(x, z, −y)` (a −90° turn about X).
    pub fn point(self, p: [f64; 3]) -> [f64; 3] {
        match self.0 {
            UpAxis::Z => p,
            UpAxis::Y => [p[0], p[2], -p[1]],
        }
    }

    /// An orientation `r_world_body` as `[w, x, y, z]`, returned as `r_out_body`
    /// (`C · R`, with `C` the turn of [`Axes::point`]) in the same order.
    pub fn quaternion(self, q: [f64; 4]) -> [f64; 4] {
        match self.0 {
            UpAxis::Z => q,
            UpAxis::Y => {
                // C = rotation of −90° about X: (cos(−45°), sin(−45°), 0, 0).
                let h = std::f64::consts::FRAC_1_SQRT_2;
                let (cw, cx) = (h, -h);
                let [w, x, y, z] = q;
                // Hamilton product (cw + cx·i) ⊗ (w + x·i + y·j + z·k).
                [
                    cw * w - cx * x,
                    cw * x + cx * w,
                    cw * y - cx * z,
                    cw * z + cx * y,
                ]
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Quaternion, UnitQuaternion, Vector3};

    #[test]
    fn y_up_turns_points_and_orientations_alike() {
        let a = Axes(UpAxis::Y);
        assert_eq!(a.point([1.0, 2.0, 3.0]), [1.0, 3.0, -2.0]);
        let r = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.1);
        let q = a.quaternion([r.w, r.i, r.j, r.k]);
        let r_out = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
        // The body's X axis, turned by R then mapped, equals R' applied to X.
        let v = r * Vector3::x();
        let mapped = a.point([v.x, v.y, v.z]);
        let w = r_out * Vector3::x();
        for k in 0..3 {
            assert!((mapped[k] - w[k]).abs() < 1e-12, "{mapped:?} vs {w:?}");
        }
        assert_eq!(
            Axes(UpAxis::Z).quaternion([1.0, 0.0, 0.0, 0.0]),
            [1.0, 0.0, 0.0, 0.0]
        );
    }
}

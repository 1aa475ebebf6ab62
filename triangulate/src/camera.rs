//! The calibrated camera: pinhole intrinsics with optional skew, OpenCV 5-coefficient
//! distortion, and world→camera extrinsics.
//!
//! Conventions:
//! - Extrinsics map world to camera, `x_cam = R · x_world + t` (OpenCV, anipose). The
//!   camera looks along its +Z axis; +X is image right, +Y image down.
//! - Pixel `(u, v)` with pixel (0, 0)'s centre at (0.0, 0.0) (OpenCV):
//!   `u = fx · x_d + skew · y_d + cx`, `v = fy · y_d + cy`, where `(x_d, y_d)` are the
//!   distorted normalised coordinates.
//! - Lengths are in the calibration file's unit (metres by default).

use nalgebra::{Matrix3, Matrix3x4, Point2, Point3, Rotation3, Unit, Vector2, Vector3};

use crate::distortion::{Distortion, UndistortError};

/// Undistortion tolerance in pixels: the round trip project∘undistort is exact to this.
pub const UNDISTORT_TOLERANCE_PX: f64 = 1e-7;

/// How far a rotation matrix may be from orthonormal (‖RᵀR − I‖∞) and still be accepted.
/// Calibration files carry ~15 significant digits; 1e-6 accepts rounding, rejects typos.
pub const ROTATION_ORTHONORMAL_TOLERANCE: f64 = 1e-6;

/// Errors from building or using a camera model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CameraError {
    /// An intrinsic parameter is out of range.
    #[error("intrinsics: {field} = {value} is invalid: {reason}")]
    InvalidIntrinsics {
        /// Which parameter (`fx`, `fy`, `cx`, `cy`, `skew`, `matrix`).
        field: &'static str,
        /// Its value.
        value: f64,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// A distortion coefficient is not finite.
    #[error("distortion: {field} = {value} is not finite")]
    InvalidDistortion {
        /// Which coefficient.
        field: &'static str,
        /// Its value.
        value: f64,
    },
    /// The rotation is not finite or not a proper rotation.
    #[error("rotation is invalid: {reason}")]
    InvalidRotation {
        /// What is wrong with it.
        reason: String,
    },
    /// The translation is not finite.
    #[error("translation [{x}, {y}, {z}] is not finite")]
    InvalidTranslation {
        /// x component.
        x: f64,
        /// y component.
        y: f64,
        /// z component.
        z: f64,
    },
    /// The image size is zero.
    #[error("image size {width}x{height} is invalid: both must be positive")]
    InvalidSize {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// A point or pixel given to the model was NaN or infinite.
    #[error("camera '{camera}': input ({x}, {y}, {z}) is not finite")]
    NonFinite {
        /// Camera name.
        camera: String,
        /// x (or u).
        x: f64,
        /// y (or v).
        y: f64,
        /// z (0 for pixels).
        z: f64,
    },
    /// The point is on or behind the camera's image plane.
    #[error("camera '{camera}': point is behind the camera (z_cam = {z_cam})")]
    BehindCamera {
        /// Camera name.
        camera: String,
        /// Depth in the camera frame.
        z_cam: f64,
    },
    /// Undistortion failed.
    #[error("camera '{camera}': cannot undistort pixel ({u:.3}, {v:.3}): {source}")]
    Undistort {
        /// Camera name.
        camera: String,
        /// Pixel u.
        u: f64,
        /// Pixel v.
        v: f64,
        /// Why.
        source: UndistortError,
    },
}

/// Pinhole intrinsics. `K = [[fx, skew, cx], [0, fy, cy], [0, 0, 1]]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics {
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    skew: f64,
}

impl Intrinsics {
    /// Validated constructor: focal lengths finite and positive, centre and skew finite.
    pub fn new(fx: f64, fy: f64, cx: f64, cy: f64, skew: f64) -> Result<Self, CameraError> {
        for (field, value) in [("fx", fx), ("fy", fy)] {
            if !value.is_finite() || value <= 0.0 {
                return Err(CameraError::InvalidIntrinsics {
                    field,
                    value,
                    reason: "focal length must be finite and positive",
                });
            }
        }
        for (field, value) in [("cx", cx), ("cy", cy), ("skew", skew)] {
            if !value.is_finite() {
                return Err(CameraError::InvalidIntrinsics {
                    field,
                    value,
                    reason: "must be finite",
                });
            }
        }
        Ok(Intrinsics {
            fx,
            fy,
            cx,
            cy,
            skew,
        })
    }

    /// From a camera matrix `K`; its bottom row must be `[0, 0, 1]` and `K[1][0]` zero.
    pub fn from_matrix(k: &Matrix3<f64>) -> Result<Self, CameraError> {
        for (value, want, what) in [
            (k[(1, 0)], 0.0, "K[1][0] must be 0"),
            (k[(2, 0)], 0.0, "K[2][0] must be 0"),
            (k[(2, 1)], 0.0, "K[2][1] must be 0"),
            (k[(2, 2)], 1.0, "K[2][2] must be 1"),
        ] {
            if (value - want).abs() > 1e-9 || !value.is_finite() {
                return Err(CameraError::InvalidIntrinsics {
                    field: "matrix",
                    value,
                    reason: what,
                });
            }
        }
        Intrinsics::new(k[(0, 0)], k[(1, 1)], k[(0, 2)], k[(1, 2)], k[(0, 1)])
    }

    /// The camera matrix `K`.
    pub fn matrix(&self) -> Matrix3<f64> {
        Matrix3::new(
            self.fx, self.skew, self.cx, 0.0, self.fy, self.cy, 0.0, 0.0, 1.0,
        )
    }

    /// Focal length along x, pixels.
    pub fn fx(&self) -> f64 {
        self.fx
    }
    /// Focal length along y, pixels.
    pub fn fy(&self) -> f64 {
        self.fy
    }
    /// Principal point x, pixels.
    pub fn cx(&self) -> f64 {
        self.cx
    }
    /// Principal point y, pixels.
    pub fn cy(&self) -> f64 {
        self.cy
    }
    /// Skew, pixels.
    pub fn skew(&self) -> f64 {
        self.skew
    }

    /// Normalised (distorted) coordinates to pixels.
    #[inline]
    pub fn to_pixel(&self, n: Vector2<f64>) -> Point2<f64> {
        Point2::new(
            self.fx * n.x + self.skew * n.y + self.cx,
            self.fy * n.y + self.cy,
        )
    }

    /// Pixels to normalised (still distorted) coordinates.
    #[inline]
    pub fn to_normalised(&self, px: Point2<f64>) -> Vector2<f64> {
        let y = (px.y - self.cy) / self.fy;
        let x = (px.x - self.cx - self.skew * y) / self.fx;
        Vector2::new(x, y)
    }
}

/// A rigid world→camera transform: `x_cam = r_cam_world · x_world + t_cam_world`.
///
/// A pose remembers the Rodrigues vector it was built from, so that a calibration file
/// read and written again carries bit-identical numbers (the conversion vector → matrix →
/// vector is only exact to rounding).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    r_cam_world: Rotation3<f64>,
    /// The Rodrigues vector of `r_cam_world`: as given to [`Pose::from_rodrigues`], else
    /// `r_cam_world.scaled_axis()`.
    rvec_cam_world: Vector3<f64>,
    t_cam_world: Vector3<f64>,
}

impl Pose {
    /// The identity: camera at the world origin looking along world +Z.
    pub fn identity() -> Self {
        Pose {
            r_cam_world: Rotation3::identity(),
            rvec_cam_world: Vector3::zeros(),
            t_cam_world: Vector3::zeros(),
        }
    }

    /// From a Rodrigues (axis·angle, radians) rotation vector and a translation, as in
    /// anipose files and `cv::Rodrigues`.
    pub fn from_rodrigues(
        rvec: Vector3<f64>,
        t_cam_world: Vector3<f64>,
    ) -> Result<Self, CameraError> {
        if !rvec.iter().all(|v| v.is_finite()) {
            return Err(CameraError::InvalidRotation {
                reason: format!(
                    "Rodrigues vector [{}, {}, {}] is not finite",
                    rvec.x, rvec.y, rvec.z
                ),
            });
        }
        Self::checked(Rotation3::new(rvec), Some(rvec), t_cam_world)
    }

    /// From a rotation matrix (must be orthonormal with determinant +1 within
    /// [`ROTATION_ORTHONORMAL_TOLERANCE`]; it is re-orthonormalised) and a translation.
    pub fn from_matrix(r: Matrix3<f64>, t_cam_world: Vector3<f64>) -> Result<Self, CameraError> {
        if !r.iter().all(|v| v.is_finite()) {
            return Err(CameraError::InvalidRotation {
                reason: "matrix has non-finite entries".into(),
            });
        }
        let dev = (r.transpose() * r - Matrix3::identity()).abs().max();
        if dev > ROTATION_ORTHONORMAL_TOLERANCE {
            return Err(CameraError::InvalidRotation {
                reason: format!("matrix is not orthonormal (‖RᵀR − I‖ = {dev:.3e})"),
            });
        }
        let det = r.determinant();
        if det < 0.0 {
            return Err(CameraError::InvalidRotation {
                reason: format!("matrix is a reflection (det = {det:.6})"),
            });
        }
        Self::checked(
            Rotation3::from_matrix_eps(&r, 1e-12, 100, Rotation3::identity()),
            None,
            t_cam_world,
        )
    }

    /// From the camera centre in world coordinates and the rotation.
    pub fn from_centre(
        r_cam_world: Rotation3<f64>,
        centre_world: Point3<f64>,
    ) -> Result<Self, CameraError> {
        Self::checked(r_cam_world, None, -(r_cam_world * centre_world.coords))
    }

    /// A camera at `centre_world` looking at `target_world`, with image "up" (−Y) as
    /// close to `up_world` as the viewing direction allows. Errors when the viewing
    /// direction is zero, not finite, or parallel to `up_world`.
    pub fn look_at(
        centre_world: Point3<f64>,
        target_world: Point3<f64>,
        up_world: Vector3<f64>,
    ) -> Result<Self, CameraError> {
        let z = target_world - centre_world;
        let x = z.cross(&up_world);
        if !(z.norm() > 0.0 && x.norm() > 1e-9 * z.norm() * up_world.norm()) {
            return Err(CameraError::InvalidRotation {
                reason: "look_at: viewing direction is zero or parallel to up".into(),
            });
        }
        let z = z.normalize();
        let x = x.normalize();
        let y = z.cross(&x);
        let r = Rotation3::from_matrix_unchecked(Matrix3::from_rows(&[
            x.transpose(),
            y.transpose(),
            z.transpose(),
        ]));
        Self::from_centre(r, centre_world)
    }

    fn checked(
        r_cam_world: Rotation3<f64>,
        rvec_cam_world: Option<Vector3<f64>>,
        t_cam_world: Vector3<f64>,
    ) -> Result<Self, CameraError> {
        if !t_cam_world.iter().all(|v| v.is_finite()) {
            return Err(CameraError::InvalidTranslation {
                x: t_cam_world.x,
                y: t_cam_world.y,
                z: t_cam_world.z,
            });
        }
        if !r_cam_world.matrix().iter().all(|v| v.is_finite()) {
            return Err(CameraError::InvalidRotation {
                reason: "rotation has non-finite entries".into(),
            });
        }
        Ok(Pose {
            r_cam_world,
            rvec_cam_world: rvec_cam_world.unwrap_or_else(|| r_cam_world.scaled_axis()),
            t_cam_world,
        })
    }

    /// The rotation world→camera.
    pub fn rotation(&self) -> &Rotation3<f64> {
        &self.r_cam_world
    }

    /// The rotation as a Rodrigues vector (radians): exactly the vector given to
    /// [`Pose::from_rodrigues`], or the rotation's scaled axis for other constructors.
    pub fn rodrigues(&self) -> Vector3<f64> {
        self.rvec_cam_world
    }

    /// The translation `t` in `x_cam = R · x_world + t`.
    pub fn translation(&self) -> &Vector3<f64> {
        &self.t_cam_world
    }

    /// World point to camera frame.
    #[inline]
    pub fn to_camera(&self, p_world: &Point3<f64>) -> Vector3<f64> {
        self.r_cam_world * p_world.coords + self.t_cam_world
    }

    /// The camera centre in world coordinates, `−Rᵀ t`.
    pub fn centre_world(&self) -> Point3<f64> {
        Point3::from(-(self.r_cam_world.inverse() * self.t_cam_world))
    }

    /// `[R | t]`: the projection matrix on normalised coordinates.
    pub fn matrix3x4(&self) -> Matrix3x4<f64> {
        let mut m = Matrix3x4::zeros();
        m.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(self.r_cam_world.matrix());
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&self.t_cam_world);
        m
    }
}

/// A ray in the world frame: `origin + s · direction`, `s ≥ 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ray {
    /// The camera centre, world frame.
    pub origin: Point3<f64>,
    /// Unit direction, world frame.
    pub direction: Unit<Vector3<f64>>,
}

/// A calibrated camera: name, image size, intrinsics, distortion and pose.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraModel {
    name: String,
    width: u32,
    height: u32,
    intrinsics: Intrinsics,
    distortion: Distortion,
    pose: Pose,
    /// Cached [`Distortion::valid_radius`].
    r_max: f64,
}

impl CameraModel {
    /// Validated constructor.
    pub fn new(
        name: impl Into<String>,
        size: (u32, u32),
        intrinsics: Intrinsics,
        distortion: Distortion,
        pose: Pose,
    ) -> Result<Self, CameraError> {
        let (width, height) = size;
        if width == 0 || height == 0 {
            return Err(CameraError::InvalidSize { width, height });
        }
        for (field, value) in [
            ("k1", distortion.k1),
            ("k2", distortion.k2),
            ("p1", distortion.p1),
            ("p2", distortion.p2),
            ("k3", distortion.k3),
        ] {
            if !value.is_finite() {
                return Err(CameraError::InvalidDistortion { field, value });
            }
        }
        Ok(CameraModel {
            name: name.into(),
            width,
            height,
            intrinsics,
            distortion,
            pose,
            r_max: distortion.valid_radius(),
        })
    }

    /// The camera's name (unique within a rig).
    pub fn name(&self) -> &str {
        &self.name
    }
    /// Image size `(width, height)` in pixels.
    pub fn size(&self) -> (u32, u32) {
        (self.width, self.height)
    }
    /// Intrinsics.
    pub fn intrinsics(&self) -> &Intrinsics {
        &self.intrinsics
    }
    /// Distortion.
    pub fn distortion(&self) -> &Distortion {
        &self.distortion
    }
    /// World→camera pose.
    pub fn pose(&self) -> &Pose {
        &self.pose
    }
    /// A copy with another pose (for calibration).
    pub fn with_pose(&self, pose: Pose) -> Self {
        CameraModel {
            pose,
            ..self.clone()
        }
    }
    /// Camera centre in the world frame.
    pub fn centre_world(&self) -> Point3<f64> {
        self.pose.centre_world()
    }
    /// Largest undistorted normalised radius where the lens model is invertible.
    pub fn valid_radius(&self) -> f64 {
        self.r_max
    }

    /// Whether a pixel lies inside the image (pixel centres span `0 ..= width − 1`; the
    /// image area spans `−0.5 ..< width − 0.5`).
    pub fn in_image(&self, px: Point2<f64>) -> bool {
        px.x >= -0.5
            && px.y >= -0.5
            && px.x < self.width as f64 - 0.5
            && px.y < self.height as f64 - 0.5
    }

    /// Projects a world point to distorted pixels. Errors for non-finite input and for
    /// points on or behind the image plane; a point outside the image still projects.
    #[inline]
    pub fn project(&self, p_world: &Point3<f64>) -> Result<Point2<f64>, CameraError> {
        if !p_world.coords.iter().all(|v| v.is_finite()) {
            return Err(CameraError::NonFinite {
                camera: self.name.clone(),
                x: p_world.x,
                y: p_world.y,
                z: p_world.z,
            });
        }
        let pc = self.pose.to_camera(p_world);
        self.project_camera_frame(&pc)
    }

    /// Projects a point given in the camera frame.
    #[inline]
    pub fn project_camera_frame(&self, pc: &Vector3<f64>) -> Result<Point2<f64>, CameraError> {
        if pc.z.is_nan() || pc.z <= 0.0 {
            return Err(CameraError::BehindCamera {
                camera: self.name.clone(),
                z_cam: pc.z,
            });
        }
        let n = Vector2::new(pc.x / pc.z, pc.y / pc.z);
        Ok(self.intrinsics.to_pixel(self.distortion.distort(n)))
    }

    /// [`CameraModel::project`] without the error: `None` for non-finite points and for
    /// points on or behind the image plane. It allocates nothing (the error names the
    /// camera), for hot paths that project many candidate points, most of them wrong.
    #[inline]
    pub fn project_quiet(&self, p_world: &Point3<f64>) -> Option<Point2<f64>> {
        if !p_world.coords.iter().all(|v| v.is_finite()) {
            return None;
        }
        let pc = self.pose.to_camera(p_world);
        if !(pc.z > 0.0) {
            return None;
        }
        let n = Vector2::new(pc.x / pc.z, pc.y / pc.z);
        Some(self.intrinsics.to_pixel(self.distortion.distort(n)))
    }

    /// [`CameraModel::undistort`] without the error (`None` where it fails), allocating
    /// nothing.
    #[inline]
    pub fn undistort_quiet(&self, px: Point2<f64>) -> Option<Vector2<f64>> {
        if !(px.x.is_finite() && px.y.is_finite()) {
            return None;
        }
        let nd = self.intrinsics.to_normalised(px);
        let tol = UNDISTORT_TOLERANCE_PX / self.intrinsics.fx.max(self.intrinsics.fy);
        self.distortion.undistort(nd, self.r_max, tol).ok()
    }

    /// The camera's orientation in the world: `R_cam_worldᵀ`, turning a camera-frame
    /// direction into a world one.
    pub fn world_from_camera(&self) -> Rotation3<f64> {
        self.pose.r_cam_world.inverse()
    }

    /// Undistorts a raw pixel to undistorted normalised coordinates `(X/Z, Y/Z)`,
    /// converged so that re-projecting it lands within [`UNDISTORT_TOLERANCE_PX`] of the
    /// input. Fails for non-finite pixels and outside the lens model's valid region.
    #[inline]
    pub fn undistort(&self, px: Point2<f64>) -> Result<Vector2<f64>, CameraError> {
        if !(px.x.is_finite() && px.y.is_finite()) {
            return Err(CameraError::NonFinite {
                camera: self.name.clone(),
                x: px.x,
                y: px.y,
                z: 0.0,
            });
        }
        let nd = self.intrinsics.to_normalised(px);
        let tol = UNDISTORT_TOLERANCE_PX / self.intrinsics.fx.max(self.intrinsics.fy);
        self.distortion
            .undistort(nd, self.r_max, tol)
            .map_err(|source| CameraError::Undistort {
                camera: self.name.clone(),
                u: px.x,
                v: px.y,
                source,
            })
    }

    /// Undistorts a raw pixel to the pixel an ideal (distortion-free) camera with the same
    /// `K` would see.
    pub fn undistort_pixel(&self, px: Point2<f64>) -> Result<Point2<f64>, CameraError> {
        Ok(self.intrinsics.to_pixel(self.undistort(px)?))
    }

    /// The world-frame ray through a raw pixel.
    pub fn ray(&self, px: Point2<f64>) -> Result<Ray, CameraError> {
        let n = self.undistort(px)?;
        let d_cam = Vector3::new(n.x, n.y, 1.0);
        let d_world = self.pose.r_cam_world.inverse() * d_cam;
        Ok(Ray {
            origin: self.centre_world(),
            direction: Unit::new_normalize(d_world),
        })
    }

    /// `K [R | t]`, the 3×4 pixel projection matrix (ignores distortion).
    pub fn projection_matrix(&self) -> Matrix3x4<f64> {
        self.intrinsics.matrix() * self.pose.matrix3x4()
    }
}

#[cfg(test)]
mod tests {

    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    fn cam() -> CameraModel {
        CameraModel::new(
            "cam_a",
            (640, 480),
            Intrinsics::new(600.0, 605.0, 319.5, 239.5, 0.0).unwrap(),
            Distortion::from_opencv([-0.21, 0.05, 0.001, -0.0007, -0.004]),
            Pose::from_rodrigues(Vector3::new(0.1, -0.2, 0.05), Vector3::new(0.1, 0.2, 2.0))
                .unwrap(),
        )
        .unwrap()
    }

    #[test]
    fn quiet_projection_and_undistortion_agree_with_the_checked_ones() {
        let k = Intrinsics::new(500.0, 500.0, 319.5, 239.5, 0.0).unwrap();
        let lens = Distortion::from_opencv([-0.3, 0.08, 0.0, 0.0, 0.0]);
        let cam = CameraModel::new("c", (640, 480), k, lens, Pose::identity()).unwrap();
        for p in [
            Point3::new(0.1, -0.2, 1.5),
            Point3::new(0.0, 0.0, -1.0),
            Point3::new(f64::NAN, 0.0, 1.0),
            Point3::new(1.0, 1.0, 0.0),
        ] {
            assert_eq!(cam.project_quiet(&p), cam.project(&p).ok(), "{p:?}");
        }
        for px in [
            Point2::new(320.0, 240.0),
            Point2::new(-5000.0, 9000.0),
            Point2::new(f64::INFINITY, 0.0),
        ] {
            assert_eq!(cam.undistort_quiet(px), cam.undistort(px).ok(), "{px:?}");
        }
    }

    #[test]
    fn hand_computed_pinhole_projection() {
        let c = CameraModel::new(
            "p",
            (640, 480),
            Intrinsics::new(500.0, 500.0, 320.0, 240.0, 0.0).unwrap(),
            Distortion::NONE,
            Pose::identity(),
        )
        .unwrap();
        // X/Z = 0.1, Y/Z = -0.05 → (370, 215).
        let px = c.project(&Point3::new(0.2, -0.1, 2.0)).unwrap();
        assert_relative_eq!(px, Point2::new(370.0, 215.0), epsilon = 1e-12);
        assert_eq!(c.centre_world(), Point3::origin());
    }

    #[test]
    fn centre_projects_nowhere_and_behind_is_an_error() {
        let c = cam();
        let centre = c.centre_world();
        assert!(matches!(
            c.project(&centre),
            Err(CameraError::BehindCamera { .. })
        ));
        assert!(matches!(
            c.project(&Point3::new(f64::NAN, 0.0, 0.0)),
            Err(CameraError::NonFinite { .. })
        ));
        assert!(c.undistort(Point2::new(f64::INFINITY, 0.0)).is_err());
    }

    #[test]
    fn validated_constructors_reject_bad_values() {
        assert!(Intrinsics::new(0.0, 1.0, 0.0, 0.0, 0.0).is_err());
        assert!(Intrinsics::new(1.0, -1.0, 0.0, 0.0, 0.0).is_err());
        assert!(Intrinsics::new(1.0, 1.0, f64::NAN, 0.0, 0.0).is_err());
        assert!(Pose::from_rodrigues(Vector3::new(f64::NAN, 0.0, 0.0), Vector3::zeros()).is_err());
        assert!(
            Pose::from_matrix(
                Matrix3::new(1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0),
                Vector3::zeros()
            )
            .is_err()
        );
        assert!(Pose::from_matrix(Matrix3::identity() * 1.01, Vector3::zeros()).is_err());
        assert!(
            Pose::from_rodrigues(Vector3::zeros(), Vector3::new(0.0, f64::INFINITY, 0.0)).is_err()
        );
        let bad = Distortion::from_opencv([f64::NAN, 0.0, 0.0, 0.0, 0.0]);
        assert!(CameraModel::new("x", (10, 10), cam().intrinsics, bad, Pose::identity()).is_err());
        assert!(
            CameraModel::new(
                "x",
                (0, 10),
                cam().intrinsics,
                Distortion::NONE,
                Pose::identity()
            )
            .is_err()
        );
    }

    #[test]
    fn matrix_and_rodrigues_agree() {
        let p = cam().pose;
        let q = Pose::from_matrix(*p.rotation().matrix(), *p.translation()).unwrap();
        assert_relative_eq!(p.rodrigues(), q.rodrigues(), epsilon = 1e-12);
        let k = cam().intrinsics.matrix();
        assert_eq!(Intrinsics::from_matrix(&k).unwrap(), cam().intrinsics);
    }

    #[test]
    fn look_at_points_the_optical_axis_at_the_target() {
        let c = Point3::new(2.0, -1.0, 1.5);
        let t = Point3::new(0.0, 0.5, 0.7);
        let pose = Pose::look_at(c, t, Vector3::z()).unwrap();
        assert_relative_eq!(pose.centre_world(), c, epsilon = 1e-12);
        let tc = pose.to_camera(&t);
        assert!(tc.x.abs() < 1e-12 && tc.y.abs() < 1e-12 && tc.z > 0.0);
        // World up appears as image up (−Y).
        let above = pose.to_camera(&(t + Vector3::z() * 0.1));
        assert!(above.y < 0.0);
        assert!(Pose::look_at(c, c + Vector3::z(), Vector3::z()).is_err());
    }

    #[test]
    fn rodrigues_vector_is_kept_bit_exact() {
        // Includes an angle above π, whose scaled axis would be a different vector.
        for v in [
            Vector3::new(0.1, -0.2, 0.05),
            Vector3::new(0.3347111, 1.0e-17, -2.9),
            Vector3::new(4.0, 0.0, 0.0),
        ] {
            let p = Pose::from_rodrigues(v, Vector3::zeros()).unwrap();
            assert_eq!(p.rodrigues(), v);
            let q = Pose::from_matrix(*p.rotation().matrix(), Vector3::zeros()).unwrap();
            assert_relative_eq!(q.rotation(), p.rotation(), epsilon = 1e-9);
        }
    }

    #[test]
    fn ray_passes_through_the_point() {
        let c = cam();
        let p = Point3::new(0.3, -0.2, 0.4);
        let ray = c.ray(c.project(&p).unwrap()).unwrap();
        let v = p - ray.origin;
        let off_axis = (v - ray.direction.into_inner() * v.dot(&ray.direction)).norm();
        assert!(off_axis < 1e-9, "off-axis distance {off_axis}");
        assert!(v.dot(&ray.direction) > 0.0);
    }

    #[test]
    fn projection_matrix_matches_project_without_distortion() {
        let c = CameraModel::new(
            "s",
            (640, 480),
            Intrinsics::new(600.0, 610.0, 320.0, 240.0, 1.5).unwrap(),
            Distortion::NONE,
            cam().pose,
        )
        .unwrap();
        let p = Point3::new(0.1, 0.2, 0.3);
        let h = c.projection_matrix() * p.to_homogeneous();
        let px = c.project(&p).unwrap();
        assert_relative_eq!(px, Point2::new(h.x / h.z, h.y / h.z), epsilon = 1e-9);
    }

    proptest! {
        #[test]
        fn project_undistort_round_trip(u in 0.0f64..639.0, v in 0.0f64..479.0) {
            let c = cam();
            let px = Point2::new(u, v);
            let n = c.undistort(px).unwrap();
            let back = c.intrinsics().to_pixel(c.distortion().distort(n));
            prop_assert!((back - px).norm() < 1e-6, "round trip error {}", (back - px).norm());
            // And through the full 3-D path.
            let ray = c.ray(px).unwrap();
            let p = ray.origin + ray.direction.into_inner() * 1.7;
            prop_assert!((c.project(&p).unwrap() - px).norm() < 1e-6);
        }
    }
}

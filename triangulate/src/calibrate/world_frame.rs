//! The world frame: origin and axes from an L-frame of three markers or from floor points
//! and an origin marker, applied to every camera's extrinsics.
//!
//! A [`WorldTransform`] maps the calibration's current frame ("old", e.g. camera 0's after
//! a wand calibration) to the new world frame: `x_new = scale · r_new_old · x_old +
//! t_new_old`. [`apply_world_transform`] rewrites each camera so that `x_cam = R' · x_new +
//! t'` projects exactly as before: `R' = R · r_new_oldᵀ`, `t' = scale · t − R' · t_new_old`
//! (with a scale ≠ 1 the camera frame is scaled too, which leaves the pixels unchanged).
//!
//! **L-frame convention** ([`l_frame`]): of the three markers, the corner is the one where
//! the two legs meet closest to 90°; it is the origin. The **longer leg is +X**, the
//! shorter +Y (made orthogonal to X), `+Z = X × Y`. So lay the L on the floor with the
//! short leg 90° counter-clockwise from the long one, seen from above, and +Z points up;
//! a mirrored L (Z pointing away from the cameras) is an error, not a silently
//! upside-down world.

use nalgebra::{Matrix3, Point3, Rotation3, Vector3};

use crate::camera::{CameraError, CameraModel, Pose};

/// Largest deviation of the L-frame's corner angle from 90° accepted by default: 10°.
pub const DEFAULT_MAX_CORNER_ERROR_DEG: f64 = 10.0;

/// Smallest long/short leg ratio for the legs to be told apart: 1.1 (a 10 % difference,
/// far above marker noise on any real L-frame, e.g. 0.5 m vs 0.4 m legs).
pub const MIN_LEG_RATIO: f64 = 1.1;

/// A similarity from the old frame to the new world frame:
/// `x_new = scale · r_new_old · x_old + t_new_old`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WorldTransform {
    /// Rotation old → new.
    pub r_new_old: Rotation3<f64>,
    /// Translation, new frame.
    pub t_new_old: Vector3<f64>,
    /// Scale (1 unless a known length corrected it).
    pub scale: f64,
}

impl WorldTransform {
    /// Maps an old-frame point to the new frame.
    pub fn apply(&self, p_old: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.scale * (self.r_new_old * p_old.coords) + self.t_new_old)
    }
}

/// Why a world frame could not be set.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WorldFrameError {
    /// A point is NaN or infinite.
    #[error("{what} point {index} is not finite")]
    NonFinite {
        /// Which input.
        what: &'static str,
        /// Index.
        index: usize,
    },
    /// No vertex of the three markers has a right angle.
    #[error(
        "the three markers are not an L: the best corner angle is {angle_deg:.1}° (allowed \
         90° ± {max_error_deg}°); check that only the L-frame's markers are given"
    )]
    NotAnLFrame {
        /// The angle closest to 90°.
        angle_deg: f64,
        /// The tolerance.
        max_error_deg: f64,
    },
    /// The two legs have (nearly) the same length, so X cannot be told from Y.
    #[error(
        "the L-frame's legs are {long:.4} and {short:.4} long (ratio below {MIN_LEG_RATIO}); \
         use an L-frame with clearly different legs"
    )]
    AmbiguousLegs {
        /// Longer leg.
        long: f64,
        /// Shorter leg.
        short: f64,
    },
    /// Fewer floor points than needed, or they are collinear.
    #[error(
        "the {points} floor point(s) do not span a plane; give at least 3 non-collinear points"
    )]
    NoPlane {
        /// Number of points.
        points: usize,
    },
    /// The X direction is (nearly) perpendicular to the floor.
    #[error("the X-axis direction is perpendicular to the floor; pick a marker along the floor")]
    BadXAxis,
    /// The cameras end up below the floor: the L-frame is mirrored or upside down.
    #[error(
        "{below} of {cameras} cameras would be below the floor (z < 0): the L-frame is \
         mirrored (its short leg must be 90° counter-clockwise from the long leg, seen \
         from above)"
    )]
    CamerasBelowFloor {
        /// Cameras below.
        below: usize,
        /// Cameras checked.
        cameras: usize,
    },
    /// A given leg length is not finite and positive.
    #[error("leg length {value} must be finite and positive")]
    InvalidLength {
        /// The value.
        value: f64,
    },
}

/// Options of [`l_frame`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LFrameOptions {
    /// See [`DEFAULT_MAX_CORNER_ERROR_DEG`].
    pub max_corner_error_deg: f64,
    /// Known `(long, short)` leg lengths (corner to marker centres): when given, the
    /// transform's scale corrects the calibration so that the measured legs match.
    pub leg_lengths: Option<(f64, f64)>,
}

impl Default for LFrameOptions {
    fn default() -> Self {
        LFrameOptions {
            max_corner_error_deg: DEFAULT_MAX_CORNER_ERROR_DEG,
            leg_lengths: None,
        }
    }
}

/// What [`l_frame`] found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LFrameReport {
    /// Index of the corner marker (origin).
    pub corner: usize,
    /// Index of the marker on +X (long leg).
    pub x_marker: usize,
    /// Index of the marker on +Y (short leg).
    pub y_marker: usize,
    /// The corner angle, degrees.
    pub angle_deg: f64,
    /// Measured leg lengths (long, short), old units.
    pub legs: (f64, f64),
}

fn check_finite(what: &'static str, pts: &[Point3<f64>]) -> Result<(), WorldFrameError> {
    match pts
        .iter()
        .position(|p| !p.coords.iter().all(|v| v.is_finite()))
    {
        Some(index) => Err(WorldFrameError::NonFinite { what, index }),
        None => Ok(()),
    }
}

fn from_axes(
    origin: &Point3<f64>,
    ex: Vector3<f64>,
    ey: Vector3<f64>,
    ez: Vector3<f64>,
    scale: f64,
) -> WorldTransform {
    // Columns: the new axes in old coordinates; x_new = scale · Rᵀ (x_old − origin).
    let r_old_new = Matrix3::from_columns(&[ex, ey, ez]);
    let r_new_old = Rotation3::from_matrix_unchecked(r_old_new.transpose());
    WorldTransform {
        r_new_old,
        t_new_old: -(scale * (r_new_old * origin.coords)),
        scale,
    }
}

fn check_cameras(t: &WorldTransform, cameras: &[Point3<f64>]) -> Result<(), WorldFrameError> {
    let below = cameras.iter().filter(|c| t.apply(c).z < 0.0).count();
    if 2 * below > cameras.len() {
        return Err(WorldFrameError::CamerasBelowFloor {
            below,
            cameras: cameras.len(),
        });
    }
    Ok(())
}

/// The world frame of an L-frame of three unlabelled markers (see the module docs for the
/// convention). `camera_centres` (old frame; may be empty) must mostly end up above the
/// floor (z > 0).
pub fn l_frame(
    markers: &[Point3<f64>; 3],
    camera_centres: &[Point3<f64>],
    opts: &LFrameOptions,
) -> Result<(WorldTransform, LFrameReport), WorldFrameError> {
    check_finite("L-frame", markers)?;
    check_finite("camera", camera_centres)?;
    let mut best: Option<(usize, f64)> = None;
    for c in 0..3 {
        let a = markers[(c + 1) % 3] - markers[c];
        let b = markers[(c + 2) % 3] - markers[c];
        let cos = a.dot(&b) / (a.norm() * b.norm());
        let angle = cos.clamp(-1.0, 1.0).acos().to_degrees();
        if angle.is_finite() && best.is_none_or(|(_, ba)| (angle - 90.0).abs() < (ba - 90.0).abs())
        {
            best = Some((c, angle));
        }
    }
    let Some((corner, angle_deg)) =
        best.filter(|(_, a)| (a - 90.0).abs() <= opts.max_corner_error_deg)
    else {
        return Err(WorldFrameError::NotAnLFrame {
            angle_deg: best.map_or(f64::NAN, |b| b.1),
            max_error_deg: opts.max_corner_error_deg,
        });
    };
    let (i, j) = ((corner + 1) % 3, (corner + 2) % 3);
    let (li, lj) = (
        (markers[i] - markers[corner]).norm(),
        (markers[j] - markers[corner]).norm(),
    );
    let (x_marker, y_marker, long, short) = if li >= lj {
        (i, j, li, lj)
    } else {
        (j, i, lj, li)
    };
    if !(long >= MIN_LEG_RATIO * short) {
        return Err(WorldFrameError::AmbiguousLegs { long, short });
    }
    let scale = match opts.leg_lengths {
        Some((a, b)) => {
            for v in [a, b] {
                if !(v > 0.0 && v.is_finite()) {
                    return Err(WorldFrameError::InvalidLength { value: v });
                }
            }
            (a + b) / (long + short)
        }
        None => 1.0,
    };
    let ex = (markers[x_marker] - markers[corner]).normalize();
    let y = markers[y_marker] - markers[corner];
    let ey = (y - ex * ex.dot(&y)).normalize();
    let ez = ex.cross(&ey);
    let t = from_axes(&markers[corner], ex, ey, ez, scale);
    check_cameras(&t, camera_centres)?;
    Ok((
        t,
        LFrameReport {
            corner,
            x_marker,
            y_marker,
            angle_deg,
            legs: (long, short),
        },
    ))
}

/// The world frame of a floor plane fitted to `floor_points` (≥ 3, least squares), with
/// the origin at `origin` projected onto the plane, +Z the plane normal on the side of
/// most `camera_centres` (or along old +Z without cameras), and +X towards `x_towards`
/// projected onto the plane (or old +X projected, else old +Y, when `None`).
pub fn floor_frame(
    floor_points: &[Point3<f64>],
    origin: &Point3<f64>,
    x_towards: Option<&Point3<f64>>,
    camera_centres: &[Point3<f64>],
) -> Result<WorldTransform, WorldFrameError> {
    check_finite("floor", floor_points)?;
    check_finite("origin", std::slice::from_ref(origin))?;
    check_finite("camera", camera_centres)?;
    let n_pts = floor_points.len();
    if n_pts < 3 {
        return Err(WorldFrameError::NoPlane { points: n_pts });
    }
    let c = floor_points
        .iter()
        .fold(Vector3::zeros(), |a, p| a + p.coords)
        / n_pts as f64;
    let mut cov = Matrix3::zeros();
    for p in floor_points {
        let d = p.coords - c;
        cov += d * d.transpose();
    }
    let eig = cov.symmetric_eigen();
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let (l0, l1) = (eig.eigenvalues[idx[0]], eig.eigenvalues[idx[1]]);
    if !(l1 > 1e-12 * eig.eigenvalues[idx[2]].max(f64::MIN_POSITIVE)) || !(l0 <= l1) {
        return Err(WorldFrameError::NoPlane { points: n_pts });
    }
    let mut ez: Vector3<f64> = eig.eigenvectors.column(idx[0]).normalize();
    let above = |ez: &Vector3<f64>| {
        camera_centres
            .iter()
            .filter(|p| (p.coords - c).dot(ez) > 0.0)
            .count()
    };
    let flip = if camera_centres.is_empty() {
        ez.z < 0.0
    } else {
        2 * above(&ez) < camera_centres.len()
    };
    if flip {
        ez = -ez;
    }
    let o = origin - ez * (origin.coords - c).dot(&ez);
    let dir = match x_towards {
        Some(p) => {
            check_finite("x_towards", std::slice::from_ref(p))?;
            p - o
        }
        None => {
            let x = Vector3::x();
            if (x - ez * x.dot(&ez)).norm() > 0.1 {
                x
            } else {
                Vector3::y()
            }
        }
    };
    let dx = dir - ez * dir.dot(&ez);
    if !(dx.norm() > 1e-9 * dir.norm()) {
        return Err(WorldFrameError::BadXAxis);
    }
    let ex = dx.normalize();
    let ey = ez.cross(&ex);
    Ok(from_axes(&o, ex, ey, ez, 1.0))
}

/// Re-expresses every camera's extrinsics in the new world frame (see the module docs).
pub fn apply_world_transform(
    cameras: &[CameraModel],
    t: &WorldTransform,
) -> Result<Vec<CameraModel>, CameraError> {
    let r_inv = t.r_new_old.inverse();
    cameras
        .iter()
        .map(|c| {
            let r = c.pose().rotation() * r_inv;
            let tr = t.scale * c.pose().translation() - r * t.t_new_old;
            Ok(c.with_pose(Pose::from_matrix(*r.matrix(), tr)?))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;
    use crate::distortion::Distortion;
    use crate::test_cameras::look_at;

    fn world_cameras() -> Vec<CameraModel> {
        let k = Intrinsics::new(600.0, 600.0, 320.0, 240.0, 0.0).unwrap();
        let target = Point3::new(0.0, 0.0, 0.5);
        [
            Point3::new(3.0, 0.5, 2.5),
            Point3::new(-1.0, 2.8, 2.2),
            Point3::new(-2.0, -2.0, 2.8),
        ]
        .iter()
        .enumerate()
        .map(|(i, &c)| look_at(&format!("c{i}"), k, Distortion::NONE, c, target))
        .collect()
    }

    /// An arbitrary "old" frame: x_old = s_o · R_o x_world + t_o.
    fn old_from_world() -> WorldTransform {
        WorldTransform {
            r_new_old: Rotation3::from_euler_angles(0.4, -1.1, 2.0),
            t_new_old: Vector3::new(0.3, -2.0, 1.5),
            scale: 0.8,
        }
    }

    fn assert_same_cameras(a: &[CameraModel], b: &[CameraModel]) {
        for (x, y) in a.iter().zip(b) {
            assert!(
                (x.centre_world() - y.centre_world()).norm() < 1e-9,
                "{}",
                x.name()
            );
            assert!((x.pose().rotation().matrix() - y.pose().rotation().matrix()).norm() < 1e-9);
        }
    }

    #[test]
    fn l_frame_recovers_the_world_and_its_scale() {
        let world = world_cameras();
        let to_old = old_from_world();
        let old = apply_world_transform(&world, &to_old).unwrap();
        // The L in the world: corner at the origin, 0.5 m along X, 0.4 m along Y; given
        // in shuffled order.
        let l_world = [
            Point3::new(0.0, 0.4, 0.0),
            Point3::new(0.5, 0.0, 0.0),
            Point3::origin(),
        ];
        let l_old = l_world.map(|p| to_old.apply(&p));
        let centres: Vec<_> = old.iter().map(|c| c.centre_world()).collect();
        let opts = LFrameOptions {
            leg_lengths: Some((0.5, 0.4)),
            ..Default::default()
        };
        let (t, rep) = l_frame(&l_old, &centres, &opts).unwrap();
        assert_eq!((rep.corner, rep.x_marker, rep.y_marker), (2, 1, 0));
        assert!((rep.angle_deg - 90.0).abs() < 1e-9);
        assert!((t.scale - 1.25).abs() < 1e-12);
        for p in &l_world {
            assert!((t.apply(&to_old.apply(p)) - p).norm() < 1e-12);
        }
        let back = apply_world_transform(&old, &t).unwrap();
        assert_same_cameras(&back, &world);
        // Projection is unchanged by a world transform.
        let p_world = Point3::new(0.2, 0.1, 0.9);
        let px_old = old[0].project(&to_old.apply(&p_world)).unwrap();
        assert!((back[0].project(&p_world).unwrap() - px_old).norm() < 1e-9);
    }

    #[test]
    fn mirrored_or_bad_l_frames_are_errors() {
        let world = world_cameras();
        let centres: Vec<_> = world.iter().map(|c| c.centre_world()).collect();
        let o = LFrameOptions::default();
        let mirrored = [
            Point3::origin(),
            Point3::new(0.5, 0.0, 0.0),
            Point3::new(0.0, -0.4, 0.0),
        ];
        assert!(matches!(
            l_frame(&mirrored, &centres, &o),
            Err(WorldFrameError::CamerasBelowFloor {
                below: 3,
                cameras: 3
            })
        ));
        let square = [
            Point3::origin(),
            Point3::new(0.5, 0.0, 0.0),
            Point3::new(0.0, 0.5, 0.0),
        ];
        assert!(matches!(
            l_frame(&square, &centres, &o),
            Err(WorldFrameError::AmbiguousLegs { .. })
        ));
        let line = [
            Point3::origin(),
            Point3::new(0.5, 0.0, 0.0),
            Point3::new(0.9, 0.1, 0.0),
        ];
        assert!(matches!(
            l_frame(&line, &centres, &o),
            Err(WorldFrameError::NotAnLFrame { .. })
        ));
        let nan = [
            Point3::origin(),
            Point3::new(f64::NAN, 0.0, 0.0),
            Point3::new(0.0, 0.4, 0.0),
        ];
        assert!(matches!(
            l_frame(&nan, &centres, &o),
            Err(WorldFrameError::NonFinite { .. })
        ));
    }

    #[test]
    fn floor_plane_and_origin_recover_the_world() {
        let world = world_cameras();
        let to_old = WorldTransform {
            scale: 1.0,
            ..old_from_world()
        };
        let old = apply_world_transform(&world, &to_old).unwrap();
        let floor: Vec<_> = [
            (0.3, 0.2),
            (-0.5, 0.9),
            (1.1, -0.7),
            (0.0, -1.0),
            (-0.8, -0.4),
        ]
        .iter()
        .map(|&(x, y)| to_old.apply(&Point3::new(x, y, 0.0)))
        .collect();
        let origin = to_old.apply(&Point3::new(0.0, 0.0, 0.012)); // a marker 12 mm high
        let x_mark = to_old.apply(&Point3::new(0.7, 0.0, 0.012));
        let centres: Vec<_> = old.iter().map(|c| c.centre_world()).collect();
        let t = floor_frame(&floor, &origin, Some(&x_mark), &centres).unwrap();
        assert_same_cameras(&apply_world_transform(&old, &t).unwrap(), &world);
        assert!(matches!(
            floor_frame(&floor[..2], &origin, None, &centres),
            Err(WorldFrameError::NoPlane { points: 2 })
        ));
        let line: Vec<_> = (0..4).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
        assert!(matches!(
            floor_frame(&line, &origin, None, &[]),
            Err(WorldFrameError::NoPlane { .. })
        ));
    }
}

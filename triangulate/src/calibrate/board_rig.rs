//! Rig extrinsics from a planar board seen by several cameras at once (the stereo
//! workflow of OpenCV's `stereoCalibrate` and anipose's board calibration), for 2–N
//! cameras whose intrinsics are known.
//!
//! Input: per camera its calibrated model (intrinsics, distortion) and, per time index
//! ("shot"), the board pose it saw (board → camera, e.g. the view poses of
//! [`super::intrinsics::calibrate_intrinsics`], which are PnP solutions refined with the
//! lens) and the detected corners.
//!
//! 1. **Initial rig**: for each camera pair, the relative pose of every shot both saw,
//!    `T_b←a = T_b,shot · T_a,shot⁻¹`, averaged (chordal mean of the rotations, median of
//!    the translations); pairs weighted by shared shots are chained along the maximum
//!    spanning tree ([`super::pose_graph`]) from the root camera (the one paired with
//!    most others), whose frame is the rig's.
//! 2. **Board poses** per shot from the camera that saw it with the most corners.
//! 3. **Levenberg–Marquardt** over the poses of every camera but the root and of every
//!    shot's board, on the pixel reprojection error of every corner in every camera,
//!    intrinsics fixed — the board stays rigid and planar, unlike a points-only bundle.
//!
//! The report gives per-camera RMS, which the calibration file records so that the
//! correspondence gates can be derived from it
//! ([`crate::correspondence::gates`]).

use nalgebra::{DMatrix, DVector, Matrix3, Point2, Point3, Vector3};

use super::pose_graph::{PairEdge, chain_poses, most_connected};
use super::projection::{CameraParams, exp_so3, nearest_rotation, skew};
use crate::camera::{CameraError, CameraModel, Pose};

/// One camera's view of the board at one shot.
#[derive(Debug, Clone, PartialEq)]
pub struct BoardShot {
    /// The shot (time index) the view belongs to.
    pub shot: usize,
    /// Board → camera pose of this view (initial guess).
    pub board_to_camera: Pose,
    /// Board points `(X, Y)` (Z = 0), calibration units.
    pub board: Vec<Point2<f64>>,
    /// Detected raw pixels, same order.
    pub pixels: Vec<Point2<f64>>,
}

/// Why a board rig calibration failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BoardRigError {
    /// Fewer than two cameras.
    #[error("{cameras} camera(s) given; a rig needs at least 2")]
    TooFewCameras {
        /// Cameras given.
        cameras: usize,
    },
    /// The views are not given per camera.
    #[error("{views} view lists for {cameras} cameras: one list per camera is needed")]
    ViewsMismatch {
        /// Cameras given.
        cameras: usize,
        /// View lists given.
        views: usize,
    },
    /// A camera has two views of one shot.
    #[error("camera `{camera}` has two views of shot {shot}: one view per camera and shot")]
    DuplicateShot {
        /// The camera.
        camera: String,
        /// The shot.
        shot: usize,
    },
    /// Some cameras never saw the board in the same shot as the others.
    #[error(
        "the cameras do not form one rig: groups {groups:?} never saw the board in the same \
         shot as each other — record shots where the board is seen by cameras of both groups"
    )]
    Disconnected {
        /// Camera names per connected group.
        groups: Vec<Vec<String>>,
    },
    /// A camera pair shares too few shots.
    #[error(
        "camera `{camera}` shares no shot with another camera; at least {required} shots \
         with the board seen by it and another camera are needed"
    )]
    TooFewShots {
        /// The camera.
        camera: String,
        /// Minimum.
        required: usize,
    },
    /// The result is not a valid camera.
    #[error("camera `{camera}`: {source}")]
    Camera {
        /// The camera.
        camera: String,
        /// Why.
        source: CameraError,
    },
}

/// The result of [`calibrate_board_rig`].
#[derive(Debug, Clone, PartialEq)]
pub struct BoardRigCalibration {
    /// The cameras with their rig poses (world = the root camera's frame).
    pub cameras: Vec<CameraModel>,
    /// The root camera (identity pose).
    pub root: usize,
    /// Per camera: RMS reprojection error over its corners, pixels (`None` if it saw
    /// nothing).
    pub per_camera_rms_px: Vec<Option<f64>>,
    /// Per camera: corners used.
    pub per_camera_observations: Vec<usize>,
    /// RMS over all corners, pixels.
    pub rms_px: f64,
    /// Shots used (seen by at least two cameras; at most [`MAX_SHOTS`]).
    pub shots: usize,
    /// Shots seen by at least two cameras.
    pub shared_shots: usize,
    /// LM iterations.
    pub iterations: usize,
}

/// Most shots used in the fit: 300, evenly spaced over those seen by two or more cameras
/// (a video gives thousands; the board poses are unknowns of a dense solve).
pub const MAX_SHOTS: usize = 300;

/// Fewest shots a camera must share with another for the initial rig: 1 (more are
/// better; the LM uses all).
pub const MIN_SHARED_SHOTS: usize = 1;

type Rt = (Matrix3<f64>, Vector3<f64>);

fn rt(p: &Pose) -> Rt {
    (*p.rotation().matrix(), *p.translation())
}

fn compose(a: &Rt, b: &Rt) -> Rt {
    (a.0 * b.0, a.0 * b.1 + a.1)
}

fn inverse(a: &Rt) -> Rt {
    let rt = a.0.transpose();
    (rt, -(rt * a.1))
}

/// Chordal mean of rotations and component-wise median of translations.
fn average(poses: &[Rt]) -> Option<Rt> {
    let sum = poses.iter().fold(Matrix3::zeros(), |s, p| s + p.0);
    let r = nearest_rotation(&sum)?;
    let med = |k: usize| {
        let mut v: Vec<f64> = poses.iter().map(|p| p.1[k]).collect();
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    Some((r, Vector3::new(med(0), med(1), med(2))))
}

/// Calibrates the rig's extrinsics from `views[c]`, the board shots of camera `c` (see the
/// module docs). The cameras' poses in the result are relative to the root camera (the
/// one paired with most others; ties to the lowest index), whose pose is the identity.
pub fn calibrate_board_rig(
    cameras: &[CameraModel],
    views: &[Vec<BoardShot>],
    max_iterations: usize,
) -> Result<BoardRigCalibration, BoardRigError> {
    let n = cameras.len();
    if n < 2 {
        return Err(BoardRigError::TooFewCameras { cameras: n });
    }
    if views.len() != n {
        return Err(BoardRigError::ViewsMismatch {
            cameras: n,
            views: views.len(),
        });
    }
    // Per shot (renumbered densely), which camera saw it (index into views[c]).
    let mut ids: Vec<usize> = views.iter().flatten().map(|s| s.shot).collect();
    ids.sort_unstable();
    ids.dedup();
    let slot = |shot: usize| ids.binary_search(&shot).unwrap_or(0);
    let shots = ids.len();
    let mut seen: Vec<Vec<Option<usize>>> = vec![vec![None; n]; shots];
    for (c, vs) in views.iter().enumerate() {
        for (i, s) in vs.iter().enumerate() {
            let cell = &mut seen[slot(s.shot)][c];
            if cell.is_some() {
                return Err(BoardRigError::DuplicateShot {
                    camera: cameras[c].name().to_owned(),
                    shot: s.shot,
                });
            }
            *cell = Some(i);
        }
    }
    // 1. Pair edges.
    let mut edges = Vec::new();
    for a in 0..n {
        for b in a + 1..n {
            let rel: Vec<Rt> = seen
                .iter()
                .filter_map(|s| Some((s[a]?, s[b]?)))
                .map(|(ia, ib)| {
                    let ta = rt(&views[a][ia].board_to_camera);
                    let tb = rt(&views[b][ib].board_to_camera);
                    compose(&tb, &inverse(&ta))
                })
                .collect();
            if rel.len() < MIN_SHARED_SHOTS {
                continue;
            }
            if let Some((r, t)) = average(&rel) {
                edges.push(PairEdge {
                    a,
                    b,
                    weight: rel.len() as f64,
                    r_b_a: r,
                    t_b_a: t,
                });
            }
        }
    }
    let root = most_connected(n, &edges);
    let mut cams: Vec<Rt> = chain_poses(n, &edges, root, root).map_err(|groups| {
        let named: Vec<Vec<String>> = groups
            .iter()
            .map(|g| g.iter().map(|&c| cameras[c].name().to_owned()).collect())
            .collect();
        if let Some(lone) = groups.iter().find(|g| g.len() == 1) {
            BoardRigError::TooFewShots {
                camera: cameras[lone[0]].name().to_owned(),
                required: MIN_SHARED_SHOTS,
            }
        } else {
            BoardRigError::Disconnected { groups: named }
        }
    })?;
    // 2. Board poses (board → rig) of the shots seen by at least two cameras; at most
    // [`MAX_SHOTS`], evenly spaced (the normal equations are dense in the board poses).
    let shared: Vec<usize> = (0..shots)
        .filter(|&s| seen[s].iter().flatten().count() >= 2)
        .collect();
    let used: Vec<usize> = if shared.len() > MAX_SHOTS {
        (0..MAX_SHOTS)
            .map(|i| shared[i * shared.len() / MAX_SHOTS])
            .collect()
    } else {
        shared.clone()
    };
    let mut boards: Vec<Rt> = used
        .iter()
        .map(|&s| {
            let (c, i) = (0..n)
                .filter_map(|c| seen[s][c].map(|i| (c, i)))
                .max_by_key(|&(c, i)| views[c][i].pixels.len())
                .unwrap_or((root, 0));
            compose(&inverse(&cams[c]), &rt(&views[c][i].board_to_camera))
        })
        .collect();
    // Observations: (camera, board slot, view).
    let obs: Vec<(usize, usize, &BoardShot)> = used
        .iter()
        .enumerate()
        .flat_map(|(slot, &s)| {
            let seen = &seen[s];
            (0..n).filter_map(move |c| seen[c].map(|i| (c, slot, &views[c][i])))
        })
        .collect();
    let params: Vec<CameraParams> = cameras
        .iter()
        .map(|c| {
            let k = c.intrinsics();
            CameraParams {
                k: [k.fx(), k.fy(), k.cx(), k.cy(), k.skew()],
                dist: c.distortion().to_opencv(),
                r: Matrix3::identity(),
                t: Vector3::zeros(),
            }
        })
        .collect();
    // Unknown layout: cameras except the root (6 each), then boards (6 each).
    let cam_slot: Vec<Option<usize>> = {
        let mut k = 0;
        (0..n)
            .map(|c| {
                (c != root).then(|| {
                    k += 1;
                    k - 1
                })
            })
            .collect()
    };
    let nc = n - 1;
    let unknowns = 6 * (nc + used.len());
    let cost = |cams: &[Rt], boards: &[Rt]| -> f64 {
        let mut total = 0.0;
        for &(c, b, v) in &obs {
            let (r, t) = compose(&cams[c], &boards[b]);
            let p = CameraParams { r, t, ..params[c] };
            for (x, px) in v.board.iter().zip(&v.pixels) {
                match p.project(&Point3::new(x.x, x.y, 0.0)) {
                    Some(q) => total += (q - px).norm_squared(),
                    None => return f64::INFINITY,
                }
            }
        }
        total
    };
    let mut current = cost(&cams, &boards);
    let mut lambda = 1e-3;
    let mut iterations = 0;
    for _ in 0..max_iterations {
        iterations += 1;
        let mut a = DMatrix::<f64>::zeros(unknowns, unknowns);
        let mut g = DVector::<f64>::zeros(unknowns);
        for &(c, b, v) in &obs {
            let rc = cams[c].0;
            let (r, t) = compose(&cams[c], &boards[b]);
            let p = CameraParams { r, t, ..params[c] };
            let cam_col = cam_slot[c].map(|k| 6 * k);
            let board_col = 6 * (nc + b);
            // Chain rule onto the combined pose's left perturbation (ω', τ'):
            // board (ω, τ): ω' = R_c ω, τ' = R_c τ; camera (ω, τ): ω' = ω,
            // τ' = τ − [R_c t_b]× ω.
            let rc_tb = rc * boards[b].1;
            for (x, px) in v.board.iter().zip(&v.pixels) {
                let Some(j) = p.project_with_jacobian(&Point3::new(x.x, x.y, 0.0)) else {
                    continue;
                };
                let r = j.pixel - px;
                let d_w = j.d_pose.fixed_view::<2, 3>(0, 0).into_owned();
                let d_t = j.d_pose.fixed_view::<2, 3>(0, 3).into_owned();
                let mut row = nalgebra::SMatrix::<f64, 2, 12>::zeros();
                row.fixed_view_mut::<2, 3>(0, 0).copy_from(&(d_w * rc));
                row.fixed_view_mut::<2, 3>(0, 3).copy_from(&(d_t * rc));
                row.fixed_view_mut::<2, 3>(0, 6)
                    .copy_from(&(d_w - d_t * skew(&rc_tb)));
                row.fixed_view_mut::<2, 3>(0, 9).copy_from(&d_t);
                let cols: Vec<(usize, usize)> = (0..6)
                    .map(|i| (i, board_col + i))
                    .chain(
                        cam_col
                            .into_iter()
                            .flat_map(|c0| (0..6).map(move |i| (6 + i, c0 + i))),
                    )
                    .collect();
                for &(pi, gi) in &cols {
                    g[gi] += row.column(pi).dot(&r);
                    for &(qi, gq) in &cols {
                        a[(gi, gq)] += row.column(pi).dot(&row.column(qi));
                    }
                }
            }
        }
        let mut damped = a.clone();
        for i in 0..unknowns {
            damped[(i, i)] += lambda * a[(i, i)].max(1e-12);
        }
        let Some(chol) = damped.cholesky() else {
            lambda *= 10.0;
            if lambda > 1e12 {
                break;
            }
            continue;
        };
        let step = chol.solve(&(-&g));
        let apply = |pose: &Rt, o: usize| -> Rt {
            let w = Vector3::new(step[o], step[o + 1], step[o + 2]);
            let t = Vector3::new(step[o + 3], step[o + 4], step[o + 5]);
            (exp_so3(&w) * pose.0, pose.1 + t)
        };
        let cand_cams: Vec<Rt> = (0..n)
            .map(|c| cam_slot[c].map_or(cams[c], |k| apply(&cams[c], 6 * k)))
            .collect();
        let cand_boards: Vec<Rt> = boards
            .iter()
            .enumerate()
            .map(|(b, p)| apply(p, 6 * (nc + b)))
            .collect();
        let c = cost(&cand_cams, &cand_boards);
        if c < current {
            let done = current.is_finite() && current - c <= 1e-12 * current;
            cams = cand_cams;
            boards = cand_boards;
            current = c;
            lambda = (lambda / 10.0).max(1e-12);
            if done {
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e12 {
                break;
            }
        }
    }
    // Report.
    let mut sq = vec![0.0; n];
    let mut count = vec![0usize; n];
    for &(c, b, v) in &obs {
        let (r, t) = compose(&cams[c], &boards[b]);
        let p = CameraParams { r, t, ..params[c] };
        for (x, px) in v.board.iter().zip(&v.pixels) {
            if let Some(q) = p.project(&Point3::new(x.x, x.y, 0.0)) {
                sq[c] += (q - px).norm_squared();
                count[c] += 1;
            }
        }
    }
    let total: usize = count.iter().sum();
    let out: Vec<CameraModel> = cameras
        .iter()
        .zip(&cams)
        .map(|(cam, (r, t))| {
            let r = nearest_rotation(r).unwrap_or(*r);
            Pose::from_matrix(r, *t)
                .map(|pose| cam.with_pose(pose))
                .map_err(|source| BoardRigError::Camera {
                    camera: cam.name().to_owned(),
                    source,
                })
        })
        .collect::<Result<_, _>>()?;
    Ok(BoardRigCalibration {
        cameras: out,
        root,
        per_camera_rms_px: sq
            .iter()
            .zip(&count)
            .map(|(s, &k)| (k > 0).then(|| (s / k as f64).sqrt()))
            .collect(),
        per_camera_observations: count,
        rms_px: (sq.iter().sum::<f64>() / total.max(1) as f64).sqrt(),
        shots: used.len(),
        shared_shots: shared.len(),
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;
    use crate::distortion::Distortion;
    use crate::test_cameras::ring;
    use nalgebra::Rotation3;
    use ocellus_testkit::Rng;

    fn cameras() -> Vec<CameraModel> {
        let k = Intrinsics::new(800.0, 800.0, 639.5, 479.5, 0.0).unwrap();
        let lens = Distortion::from_opencv([-0.12, 0.02, 0.0, 0.0, 0.0]);
        let mut c = ring(3, (k, lens), 1.2, 0.3, |_| 1.2, Point3::new(0.0, 0.0, 0.6));
        for cam in &mut c {
            *cam = CameraModel::new(
                cam.name(),
                (1280, 960),
                *cam.intrinsics(),
                *cam.distortion(),
                *cam.pose(),
            )
            .unwrap();
        }
        c
    }

    /// Shots of an 8×6 board (30 mm) near the rig's centre, seen by every camera that has
    /// all of it in view; the board poses given to the solver are off by ~1 cm / ~1°.
    fn shots(cams: &[CameraModel], n: usize, noise: f64, rng: &mut Rng) -> Vec<Vec<BoardShot>> {
        let board: Vec<Point2<f64>> = (0..6)
            .flat_map(|r| (0..8).map(move |c| Point2::new(0.03 * c as f64, 0.03 * r as f64)))
            .collect();
        let mut views = vec![Vec::new(); cams.len()];
        for shot in 0..n {
            let r = Rotation3::from_euler_angles(
                rng.range(-0.4, 0.4),
                rng.range(-0.4, 0.4),
                rng.range(-3.0, 3.0),
            );
            let t = Vector3::new(rng.range(-0.1, 0.1), rng.range(-0.1, 0.1), 0.6)
                - r * Vector3::new(0.105, 0.075, 0.0);
            for (c, cam) in cams.iter().enumerate() {
                let pixels: Option<Vec<Point2<f64>>> = board
                    .iter()
                    .map(|b| {
                        let x = Point3::from(r * Vector3::new(b.x, b.y, 0.0) + t);
                        let px = cam.project(&x).ok()?;
                        cam.in_image(px).then(|| {
                            Point2::new(px.x + noise * rng.gauss(), px.y + noise * rng.gauss())
                        })
                    })
                    .collect();
                let Some(pixels) = pixels else { continue };
                // Board → camera, perturbed.
                let (rc, tc) = rt(cam.pose());
                let bc = compose(&(rc, tc), &(*r.matrix(), t));
                let noisy = (
                    exp_so3(&Vector3::new(0.01, -0.01, 0.01)) * bc.0,
                    bc.1 + Vector3::new(0.01, 0.005, -0.01),
                );
                views[c].push(BoardShot {
                    shot,
                    board_to_camera: Pose::from_matrix(noisy.0, noisy.1).unwrap(),
                    board: board.clone(),
                    pixels,
                });
            }
        }
        views
    }

    #[test]
    fn recovers_a_three_camera_rig_from_board_shots() {
        let truth = cameras();
        let mut rng = Rng::xorshift64(3);
        let views = shots(&truth, 12, 0.2, &mut rng);
        assert!(
            views.iter().all(|v| v.len() >= 6),
            "every camera sees the board"
        );
        let cal = calibrate_board_rig(&truth, &views, 100).unwrap();
        let root = &truth[cal.root];
        let (rr, tr) = rt(root.pose());
        for (c, cam) in cal.cameras.iter().enumerate() {
            // Truth relative to the root camera.
            let (r, t) = compose(&rt(truth[c].pose()), &inverse(&(rr, tr)));
            let (re, te) = rt(cam.pose());
            let angle = Rotation3::from_matrix(&(re * r.transpose())).angle();
            let dt = (te - t).norm();
            // 0.2 px of noise, 12 shots: worst 0.98 mrad, 1.03 mm (camera 2, which sees the
            // fewest shots); with 0.02 px of noise all are under 0.2 mrad / 0.2 mm (the
            // error is the noise's, not a bias). Held to 3×.
            assert!(angle < 3e-3 && dt < 3e-3, "camera {c}: {angle} rad, {dt} m");
        }
        assert!(cal.rms_px < 0.35, "{}", cal.rms_px);
        assert!(cal.per_camera_rms_px.iter().all(|r| r.is_some()));
        assert_eq!(cal.shots, 12);
    }

    #[test]
    fn a_camera_that_shares_no_shot_is_an_error_naming_it() {
        let truth = cameras();
        let mut rng = Rng::xorshift64(4);
        let mut views = shots(&truth, 8, 0.2, &mut rng);
        // Camera 2's shots renumbered so that none is shared.
        for s in &mut views[2] {
            s.shot += 100;
        }
        match calibrate_board_rig(&truth, &views, 50) {
            Err(e @ BoardRigError::TooFewShots { .. }) => {
                assert!(e.to_string().contains(truth[2].name()), "{e}");
            }
            other => panic!("{other:?}"),
        }
    }
}

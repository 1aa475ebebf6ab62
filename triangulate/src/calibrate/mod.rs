//! Calibration maths: intrinsics from a planar target, extrinsics from a wand, and the
//! world frame. Pure functions over 2-D observations; image loading, recordings and the
//! CLI live elsewhere and call these.
//!
//! - [`homography`]: Hartley-normalised DLT homography (board plane → image) with optional
//!   Gauss–Newton refinement of the pixel error.
//! - [`zhang`]: Zhang's closed-form `K` from homographies and per-view board poses.
//! - [`intrinsics`]: the full intrinsic calibration: Zhang start, Levenberg–Marquardt over
//!   `K`, the OpenCV distortion and all board poses, outlier views, image coverage.
//! - [`essential`]: the essential matrix of a camera pair (8-point, RANSAC) and its
//!   decomposition into `R, t` with the cheirality check.
//! - [`board_rig`]: rig extrinsics from a board seen by several cameras at once (board
//!   poses per shot, chained pair poses, Levenberg–Marquardt with the board rigid).
//! - [`pose_graph`]: the pair graph, its maximum spanning tree and the chained poses.
//! - [`bundle`]: sparse bundle adjustment (Schur complement on the point blocks, Huber
//!   loss, wand-length residuals).
//! - [`wand`]: the wand extrinsic calibration pipeline from synchronised detections.
//! - [`world_frame`]: world origin and axes from an L-frame or a floor plane.
//! - [`circle_grid`], [`subpix`]: target geometry helpers (grid ordering, corner
//!   sub-pixel refinement).
//! - [`report`]: calibration reports as `[metadata]` tables of the calibration file.
//!
//! Conventions are those of [`crate::camera`]: `x_cam = R · x_world + t`, pixel (0, 0)'s
//! centre at (0.0, 0.0), lengths in the calibration's unit.

pub mod board_rig;
pub mod bundle;
pub mod circle_grid;
pub mod essential;
pub mod homography;
pub mod intrinsics;
pub(crate) mod linalg;
pub mod pose_graph;
pub(crate) mod projection;
pub mod report;
pub(crate) mod rng;
pub mod subpix;
pub mod wand;
pub mod world_frame;
pub mod zhang;

pub use intrinsics::{IntrinsicsCalibration, IntrinsicsOptions, TargetView, calibrate_intrinsics};
pub use wand::{WandCalibration, WandOptions, WandSample, calibrate_wand};
pub use world_frame::{WorldTransform, apply_world_transform, floor_frame, l_frame};

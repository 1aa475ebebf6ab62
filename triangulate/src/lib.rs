//! Ocellus geometry: pure maths, free of I/O except for calibration files.
//!
//! - [`camera`]: the pinhole camera model with OpenCV 5-coefficient distortion,
//!   projection, undistortion, pixel rays.
//! - [`distortion`]: the OpenCV `k1, k2, p1, p2, k3` lens model on normalised coordinates.
//! - [`calibration_file`]: read/write the anipose/aniposelib `calibration.toml` layout.
//! - [`dlt`]: Hartley-normalised N-view linear triangulation.
//! - [`refine`]: Levenberg–Marquardt refinement of a point's reprojection error.
//! - [`correspondence`]: matching identical markers across cameras into 3-D points.
//! - [`registration`]: Umeyama (rigid, similarity) and Kabsch rigid-body pose.
//! - [`calibrate`]: calibration maths: intrinsics (Zhang + LM), wand extrinsics (essential
//!   matrices, spanning tree, sparse bundle adjustment), world frame, target geometry.
//!
//! Conventions (see `docs/` in the repository): extrinsics are world→camera,
//! `x_cam = R · x_world + t` (OpenCV); pixel (0, 0)'s centre is at (0.0, 0.0); lengths
//! are in the calibration file's unit.

pub mod calibrate;
pub mod calibration_file;
pub mod camera;
pub mod correspondence;
pub mod distortion;
pub mod dlt;
pub mod refine;
pub mod registration;
#[cfg(test)]
mod test_cameras;

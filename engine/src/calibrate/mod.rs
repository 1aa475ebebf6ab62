//! `ocellus calibrate …`: the calibration commands on top of the pure maths of
//! [`ocellus_triangulate::calibrate`], as functions from a job to a typed outcome (the
//! `ocellus` binary parses the command line into the job and prints the outcome; nothing
//! here prints).
//!
//! - [`intrinsics`]: `K` and distortion of one camera from images of a planar target
//!   (circle grid or chessboard);
//! - [`wand`]: every camera's extrinsics from a wand recording;
//! - [`board_print`]: a printable chessboard or ChArUco board (SVG, PNG);
//! - [`board_rig`]: a rig of cameras from images of a chessboard or ChArUco board seen by several at once;
//! - [`world`]: the world origin and axes from an L-frame or floor recording.
//!
//! Recordings come through [`recording::DetectionRecording`]: the `frame,camera,x,y` CSV,
//! or a directory of per-camera raw-frame recordings (detected and synchronised here), or
//! live from a rig's capture processes (`calibrate wand --live`). Every
//! command writes its calibration file atomically and only on success, with its report in
//! `[metadata]`; a failure is a [`CalibrateError`] naming what is wrong and what to do.

pub mod board_print;
pub mod board_rig;
pub mod coverage;
pub mod error;
pub mod frame_recordings;
pub mod intrinsics;
pub mod live;
pub mod progress;
pub mod recording;
pub mod session_recording;
pub mod view;
pub mod wand;
pub mod world;

pub use error::CalibrateError;
pub use progress::{NoProgress, ProgressSink};
use serde::Serialize;

/// `[metadata]` key of the world-frame entry written by [`world`].
pub const WORLD_KEY: &str = "world";

/// A calibration command.
#[derive(Debug, Clone)]
pub enum CalibrateJob {
    /// One camera's intrinsics (K, distortion) from images of a planar target.
    Intrinsics(intrinsics::IntrinsicsJob),
    /// All cameras' extrinsics from a wand recording (bundle adjustment).
    Wand(wand::WandJob),
    /// The world origin and axes from an L-frame (or floor) recording.
    World(world::WorldJob),
}

/// What a calibration command found and wrote.
#[derive(Debug, Clone, Serialize)]
#[serde(tag = "command", rename_all = "lowercase")]
pub enum CalibrateOutcome {
    /// See [`intrinsics::run`].
    Intrinsics(intrinsics::IntrinsicsOutcome),
    /// See [`wand::run`].
    Wand(wand::WandOutcome),
    /// See [`world::run`].
    World(world::WorldOutcome),
}

/// Runs a calibration command; `progress` hears about the long steps.
pub fn run(
    job: &CalibrateJob,
    progress: &dyn ProgressSink,
) -> Result<CalibrateOutcome, CalibrateError> {
    Ok(match job {
        CalibrateJob::Intrinsics(j) => CalibrateOutcome::Intrinsics(intrinsics::run(j, progress)?),
        CalibrateJob::Wand(j) => CalibrateOutcome::Wand(wand::run(j, progress)?),
        CalibrateJob::World(j) => CalibrateOutcome::World(world::run(j)?),
    })
}

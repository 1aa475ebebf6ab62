//! `ocellus calibrate …`: the calibration commands on top of the pure maths of
//! [`ocellus_triangulate::calibrate`].
//!
//! - [`intrinsics`]: `K` and distortion of one camera from images of a planar target
//!   (circle grid or chessboard);
//! - [`wand`]: every camera's extrinsics from a wand recording;
//! - [`world`]: the world origin and axes from an L-frame or floor recording.
//!
//! Recordings come through [`recording::DetectionRecording`]: the `frame,camera,x,y` CSV,
//! or a directory of per-camera raw-frame recordings (detected and synchronised here), or
//! live from a rig's capture processes (`calibrate wand --live`). Every
//! command writes its calibration file atomically and only on success, with its report in
//! `[metadata]`; a failure is a [`CalibrateError`] naming what is wrong and what to do.

pub mod coverage;
pub mod error;
pub mod frame_recordings;
pub mod intrinsics;
pub mod live;
pub mod progress;
pub mod recording;
pub mod session_recording;
pub mod wand;
pub mod world;

pub use error::CalibrateError;

/// `[metadata]` key of the world-frame entry written by [`world`].
pub const WORLD_KEY: &str = "world";

/// `ocellus calibrate`.
#[derive(Debug, Clone, clap::Args)]
pub struct CalibrateArgs {
    /// What to calibrate.
    #[command(subcommand)]
    pub command: CalibrateCommand,
}

/// The calibration commands.
#[derive(Debug, Clone, clap::Subcommand)]
pub enum CalibrateCommand {
    /// One camera's intrinsics (K, distortion) from images of a planar target.
    Intrinsics(intrinsics::IntrinsicsArgs),
    /// All cameras' extrinsics from a wand recording (bundle adjustment).
    Wand(wand::WandArgs),
    /// The world origin and axes from an L-frame (or floor) recording.
    World(world::WorldArgs),
}

/// Runs a calibration command.
pub fn run(args: &CalibrateArgs) -> Result<(), CalibrateError> {
    match &args.command {
        CalibrateCommand::Intrinsics(a) => intrinsics::run(a),
        CalibrateCommand::Wand(a) => wand::run(a),
        CalibrateCommand::World(a) => world::run(a),
    }
}

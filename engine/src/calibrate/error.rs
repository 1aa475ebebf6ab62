//! The error of the `ocellus calibrate` commands: one variant per failing stage, each
//! naming the file (and line, camera or view) at fault and saying what to do.

use std::path::PathBuf;

use ocellus_triangulate::calibrate::intrinsics::IntrinsicsError;
use ocellus_triangulate::calibrate::wand::WandError;
use ocellus_triangulate::calibrate::world_frame::WorldFrameError;
use ocellus_triangulate::calibration_file::CalibrationError;
use ocellus_triangulate::camera::CameraError;

use super::recording::RecordingError;

/// Why a calibration command failed. Nothing is written when one is returned.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    /// A calibration file could not be read or written.
    #[error(transparent)]
    Calibration(#[from] Box<CalibrationError>),
    /// The recording could not be read.
    #[error(transparent)]
    Recording(#[from] RecordingError),
    /// The recording holds no frame.
    #[error("{path}: the recording holds no observations; record the wand (or target) first")]
    EmptyRecording {
        /// The recording.
        path: PathBuf,
    },
    /// Every frame with a detection had more than the wand's two in each camera.
    #[error(
        "{path}: no wand sample in {frames} frame(s): every frame that shows anything has \
         more than {max} blobs in each camera ({counts}); a wand calibration needs the \
         wand's two markers alone in view — cover reflections and other markers, or lower \
         the exposure or raise the detection threshold",
        counts = crowded.iter().map(|(c, n)| format!("{c}: {n} frame(s)")).collect::<Vec<_>>().join(", ")
    )]
    CrowdedRecording {
        /// The recording.
        path: PathBuf,
        /// Frames read.
        frames: usize,
        /// Most detections a camera may have in a wand frame.
        max: usize,
        /// Per camera with any: frames with more than `max` detections.
        crowded: Vec<(String, usize)>,
    },
    /// The wand calibration failed. (`error` is not a `source`: the message is the wand
    /// error's own plus advice, and a chain would print it twice.)
    #[error("{error}{hint}")]
    Wand {
        /// Why.
        error: WandError,
        /// Extra advice (empty or starting with a newline).
        hint: String,
    },
    /// An image file was refused (missing, truncated, too large, undecodable).
    #[error(transparent)]
    ImageFile(#[from] crate::image_file::ImageFileError),
    /// An image directory could not be listed or an image read.
    #[error("{path}: {reason}")]
    Image {
        /// The directory or image.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Too few images showed the target.
    #[error(
        "{dir}: the target ({target}) was found in {found} of {images} image(s); at least \
         {required} are needed{}",
        if found == images {
            " — record more views of the target".to_owned()
        } else {
            format!(
                " — check --rows/--cols (inner corners for a chessboard, circles for a \
                 grid) and that the whole target is in view{why}"
            )
        }
    )]
    TooFewTargetViews {
        /// The image directory.
        dir: PathBuf,
        /// Target description.
        target: String,
        /// Views with the target.
        found: usize,
        /// Images read.
        images: usize,
        /// Minimum.
        required: usize,
        /// Why, in the first images that missed it (empty, or ` (e.g. ...)`).
        why: String,
    },
    /// The intrinsic calibration failed.
    #[error("intrinsic calibration of camera `{camera}`: {source}")]
    Intrinsics {
        /// The camera.
        camera: String,
        /// Why.
        source: IntrinsicsError,
    },
    /// The board-based rig calibration failed.
    #[error("rig calibration: {reason}")]
    Rig {
        /// Why.
        reason: String,
    },
    /// A command-line value is invalid.
    #[error("--{flag} {value}: {reason}")]
    Argument {
        /// The flag.
        flag: &'static str,
        /// Its value.
        value: String,
        /// What is wrong.
        reason: String,
    },
    /// The world frame could not be set.
    #[error("{path}: {source}")]
    World {
        /// The recording.
        path: PathBuf,
        /// Why.
        source: WorldFrameError,
    },
    /// The recording did not show what a world-frame method needs.
    #[error("{path}: {reason}")]
    WorldInput {
        /// The recording.
        path: PathBuf,
        /// What is missing.
        reason: String,
    },
    /// A camera model could not be built from the result.
    #[error("camera `{camera}`: {source}")]
    Camera {
        /// The camera.
        camera: String,
        /// Why.
        source: CameraError,
    },
}

impl From<CalibrationError> for CalibrateError {
    fn from(e: CalibrationError) -> Self {
        CalibrateError::Calibration(Box::new(e))
    }
}

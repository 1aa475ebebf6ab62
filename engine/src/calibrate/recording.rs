//! Where calibration commands get their synchronised 2-D detections from.
//!
//! A [`DetectionRecording`] yields frames: per camera (in the calibration file's order)
//! the raw pixels of what the detector found in that frame. The wand and world-frame
//! commands consume only this trait, so every source plugs in the same way:
//!
//! - **now**: [`CsvRecording`], the `frame,camera,x,y` observation CSV of
//!   `ocellus triangulate` (from Ocellus or any other tool), see
//!   [`crate::observations`];
//! - a directory of raw-frame recordings, one per camera (`ocellus capture --record`):
//!   [`super::frame_recordings::FrameRecordingSet`] replays each camera's frames, runs
//!   `ocellus_capture::detect::Detector` on them and groups the detections into frame sets by
//!   exposure stamp;
//! - a session recording (`ocellus demo|run --record DIR`, a directory with
//!   `session.toml`): [`super::session_recording::SessionDetections`] yields its recorded
//!   frame sets' detections;
//! - **live** (`--live RIG.toml`): [`super::live::LiveRecording`] starts the rig's
//!   capture processes; the fusion stage assembles their frames into frame sets and
//!   detects markers per camera; collection ends after `--seconds` or on Ctrl-C.
//!
//! [`open_recording`] picks the implementation from the path.

use std::path::{Path, PathBuf};

use crate::observations::{ObservationError, ObservationFrame, ObservationReader};

/// Why a recording could not be read.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// The observation CSV is malformed or unreadable.
    #[error(transparent)]
    Observations(#[from] ObservationError),
    /// A directory of frame recordings is unusable.
    #[error("{path}: {reason}")]
    FrameDirectory {
        /// The directory.
        path: PathBuf,
        /// Why.
        reason: String,
    },
    /// Reading or detecting a recorded frame failed.
    #[error("{0}")]
    Frames(String),
    /// Live collection from the rig's capture processes failed.
    #[error("live collection from {rig}: {reason}")]
    Live {
        /// The rig file.
        rig: PathBuf,
        /// Why.
        reason: String,
    },
    /// The path is not a recording format this build can read.
    #[error(
        "{path}: not a recording this build can read; give a `frame,camera,x,y` CSV \
         (`.csv`) of 2-D detections, a session recording directory (`--record`) or a \
         directory of per-camera frame recordings"
    )]
    UnsupportedFormat {
        /// The path.
        path: PathBuf,
    },
}

/// A source of synchronised 2-D detections, frame by frame.
pub trait DetectionRecording {
    /// What the recording is (a path), for messages.
    fn source(&self) -> &Path;
    /// Fills `frame` with the next frame (buffers reused); `Ok(false)` at the end.
    fn next_frame(&mut self, frame: &mut ObservationFrame) -> Result<bool, RecordingError>;
    /// `(done, total)` in recording-specific units, when known, for a progress bar.
    fn progress(&self) -> Option<(u64, u64)>;
    /// Frames lost because the reader fell behind (a live collection's).
    fn dropped(&self) -> u64 {
        0
    }
}

/// The `frame,camera,x,y` CSV as a recording.
pub struct CsvRecording {
    reader: crate::observations::FileObservations,
}

impl CsvRecording {
    /// Opens `path`; `calibration` and `cameras` resolve the camera column.
    pub fn open(path: &Path, calibration: &Path, cameras: &[&str]) -> Result<Self, RecordingError> {
        Ok(CsvRecording {
            reader: ObservationReader::open(path, calibration, cameras)?,
        })
    }
}

impl DetectionRecording for CsvRecording {
    fn source(&self) -> &Path {
        self.reader.path()
    }

    fn next_frame(&mut self, frame: &mut ObservationFrame) -> Result<bool, RecordingError> {
        Ok(self.reader.next_frame(frame)?)
    }

    fn progress(&self) -> Option<(u64, u64)> {
        self.reader.progress()
    }
}

/// Opens the recording at `path` for the cameras of `calibration` (their names, in order).
pub fn open_recording(
    path: &Path,
    calibration: &Path,
    cameras: &[&str],
) -> Result<Box<dyn DetectionRecording>, RecordingError> {
    if path.is_dir() && super::session_recording::is_session(path) {
        return Ok(Box::new(super::session_recording::SessionDetections::open(
            path, cameras,
        )?));
    }
    if path.is_dir() {
        let calib =
            ocellus_triangulate::calibration_file::Calibration::load(calibration).map_err(|e| {
                RecordingError::FrameDirectory {
                    path: path.to_owned(),
                    reason: e.to_string(),
                }
            })?;
        let sizes: Vec<(&str, (u32, u32))> = cameras
            .iter()
            .map(|n| {
                let size = calib
                    .cameras
                    .iter()
                    .find(|c| c.name() == *n)
                    .map_or((0, 0), |c| c.size());
                (*n, size)
            })
            .collect();
        return Ok(Box::new(super::frame_recordings::FrameRecordingSet::open(
            path,
            &sizes,
            ocellus_capture::detect::DetectorConfig::default(),
        )?));
    }
    let is_csv = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("csv"));
    if !is_csv && !path.is_file() {
        return Err(RecordingError::UnsupportedFormat {
            path: path.to_owned(),
        });
    }
    // Anything that is a file is read as the observation CSV: its header check says
    // clearly when it is not one.
    Ok(Box::new(CsvRecording::open(path, calibration, cameras)?))
}

//! Session recordings: what the fusion stage saw and published, for deterministic replay
//! (`ocellus replay`) and export (`ocellus export`). The layout is in `docs/RECORDING.md`.
//!
//! A session recording is a directory:
//!
//! ```text
//! calibration.toml   the rig's calibration (anipose layout), as the live run used it
//! session.toml       stage and pipeline settings (tracker, rigid bodies, camera names,
//!                    period), see [`settings`]
//! detections.ocdet   one checksummed record per fused frame set: its stamp, every
//!                    camera's raw-pixel detections (f64 bits) and the published
//!                    TracksMessage, see [`format`]
//! frames/            with --record-frames: each camera's raw frames, written by its
//!                    capture process, see [`frames`]
//! ```
//!
//! **Writing** ([`SessionRecorder`]): the fusion thread calls
//! [`SessionRecorder::record`] from the live stage's `on_message` hook. It copies the
//! message and the detections into a preallocated record taken from a fixed pool and hands
//! it to a background writer thread over a bounded crossbeam channel; it never blocks and
//! allocates nothing. When the pool is empty (the disk fell behind) the frame set is
//! counted as dropped, the next written record says how many were dropped before it, and
//! [`SessionRecorder::finish`] reports them.
//!
//! **Reading** ([`SessionRecording`]): opens and cross-checks the three files and streams
//! the records. A record cut off by a crash (short, torn, or a zeroed tail) is reported as
//! [`Tail::Truncated`] with its byte offset, and everything before it is kept; damage in
//! the middle of the file is an error naming the file, the record and the byte offset.

pub mod commands;
pub mod export;
pub mod format;
pub mod frames;
mod reader;
pub mod replay;
pub mod settings;
pub mod takes;
mod writer;

#[cfg(test)]
mod tests;

use std::path::{Path, PathBuf};

pub use reader::{RecordReader, RecordedSet, SessionRecording, Tail};
pub use replay::{Replay, ReplayStats};
pub use writer::{DropReason, RecordOutcome, RecorderOptions, RecordingReport, SessionRecorder};

/// Exit status of a command whose run finished but whose recording is incomplete (see
/// [`crate::exit_status::RECORDING_INCOMPLETE`]); distinct from 1 (the run failed).
pub use crate::exit_status::RECORDING_INCOMPLETE as EXIT_RECORDING_INCOMPLETE;

/// File name of the calibration copy in a session directory.
pub const CALIBRATION_FILE: &str = "calibration.toml";
/// File name of the settings in a session directory.
pub const SESSION_FILE: &str = "session.toml";
/// File name of the detection records in a session directory.
pub const DETECTIONS_FILE: &str = "detections.ocdet";

/// Errors of writing or reading a session recording; each names the file at fault.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// An output file could not be written (names the file).
    #[error(transparent)]
    Output(#[from] ocellus_files::OutputError),
    /// An I/O call failed.
    #[error("{path}: cannot {operation}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// What was being done.
        operation: &'static str,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The directory is not a session recording (a file is missing).
    #[error("{path}: not a session recording: {reason}")]
    NotARecording {
        /// The directory or file.
        path: PathBuf,
        /// What is missing or wrong.
        reason: String,
    },
    /// `session.toml` is not valid TOML or has the wrong shape (unknown key, wrong type).
    #[error("{path}: {message}")]
    Settings {
        /// The file.
        path: PathBuf,
        /// The parser's message (line, column, key).
        message: String,
    },
    /// A settings or header version this build does not read.
    #[error("{path}: {what} version {version}, this build reads version {supported}")]
    Version {
        /// The file.
        path: PathBuf,
        /// Which layout.
        what: &'static str,
        /// The file's version.
        version: u32,
        /// The version this build reads.
        supported: u32,
    },
    /// The calibration copy could not be read (the error names the file).
    #[error(transparent)]
    Calibration(#[from] Box<ocellus_triangulate::calibration_file::CalibrationError>),
    /// Camera lists of the files disagree, or a camera count is out of range.
    #[error("{path}: {reason}")]
    Cameras {
        /// The file whose cameras disagree.
        path: PathBuf,
        /// What disagrees.
        reason: String,
    },
    /// A field of the detections file header is invalid.
    #[error("{path}: file header field {field} = {value} is invalid")]
    Header {
        /// The file.
        path: PathBuf,
        /// Which field.
        field: &'static str,
        /// Its value.
        value: String,
    },
    /// A record before the end of the file is damaged.
    #[error("{path}: record {record} at byte {offset}: {reason}")]
    Corrupt {
        /// The detections file.
        path: PathBuf,
        /// Index of the record (0 = first).
        record: u64,
        /// Byte offset of the record.
        offset: u64,
        /// What is wrong.
        reason: String,
    },
    /// Settings given to the recorder are unusable.
    #[error("session recording in {dir}: {reason}")]
    Invalid {
        /// The session directory.
        dir: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The recorded pipeline settings are refused by the fusion pipeline.
    #[error("{path}: the fusion pipeline refuses these settings: {source}")]
    Pipeline {
        /// The settings file.
        path: PathBuf,
        /// Why.
        source: crate::fusion::pipeline::FusionError,
    },
    /// The fusion pipeline refused a recorded frame set during replay.
    #[error("{path}: record {record} at byte {offset}: replay: {source}")]
    Replay {
        /// The detections file.
        path: PathBuf,
        /// Index of the record.
        record: u64,
        /// Byte offset of the record.
        offset: u64,
        /// Why.
        source: crate::fusion::pipeline::FusionError,
    },
    /// A raw-frame recording of the session is unreadable (the message names the file).
    #[error("{0}")]
    Frames(String),
    /// The writer thread failed or stopped.
    #[error("{path}: the recording's writer thread failed: {reason}")]
    Writer {
        /// The detections file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// Maps an I/O error on `path` during `operation` to [`SessionError::Io`].
pub(crate) fn io<'a>(
    path: &'a Path,
    operation: &'static str,
) -> impl FnOnce(std::io::Error) -> SessionError + 'a {
    move |source| SessionError::Io {
        path: path.to_owned(),
        operation,
        source,
    }
}

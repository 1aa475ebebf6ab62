//! Raw frames of a session recording (`ocellus run|demo --record DIR --record-frames`):
//! each camera's capture process writes its frames to `DIR/frames/<camera>.ocrec`
//! (`ocellus_capture::recording`); a capture process restarted by the supervisor writes the next
//! segment, `<camera>.1.ocrec`, `<camera>.2.ocrec`, … ([`ocellus_capture::frame_dir`] reads a
//! camera's segments in order as one stream). `session.toml` says so in `[frames]`.

use std::path::{Path, PathBuf};

use ocellus_capture::frame_dir::{self, FrameStream};
use serde::Serialize;

use super::SessionError;

/// The frames directory inside a session directory.
pub const FRAMES_DIR: &str = "frames";
/// `[frames] layout` of `session.toml`: segmented `.ocrec` files, see the module docs.
pub const FRAMES_LAYOUT: &str = "ocrec-segments";

/// What one camera's frame files hold.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct CameraFrames {
    /// Camera name (from the files' headers).
    pub camera: String,
    /// Segment files (1 + restarts of its capture process that got to write a header).
    pub segments: usize,
    /// Complete frames, all segments.
    pub frames: u64,
    /// Frames its capture processes published but did not record (publisher sequence
    /// numbers missing from the files, before the last recorded one of each segment):
    /// dropped by the recorder because the disk fell behind.
    pub missing: u64,
    /// Whether some segment ends with an incomplete frame (a killed process).
    pub truncated: bool,
    /// Frames of this camera the fusion stage saw published (received plus sequence
    /// gaps), when known ([`FramesReport::account`]).
    pub published: Option<u64>,
    /// Of those, frames not in the files: `published − frames` (dropped for a slow disk,
    /// or after the writer stopped).
    pub unrecorded: Option<u64>,
}

/// What the frames directory of a session holds, summed up after a run.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct FramesReport {
    /// The frames directory.
    pub dir: PathBuf,
    /// Per camera, sorted by name.
    pub cameras: Vec<CameraFrames>,
    /// Bytes of all frame files.
    pub bytes: u64,
    /// Cameras whose frame writer stopped on an I/O error (a full disk) before the end.
    pub incomplete: Vec<String>,
}

impl FramesReport {
    /// Adds what the run knows beyond the files: per camera (`names`, in rig order) the
    /// frames published, and the cameras whose capture process said its recording is
    /// incomplete.
    pub fn account(&mut self, names: &[String], published: &[u64], incomplete: &[String]) {
        for cam in &mut self.cameras {
            if let Some(n) = names
                .iter()
                .position(|c| *c == cam.camera)
                .and_then(|i| published.get(i))
            {
                cam.published = Some(*n);
                cam.unrecorded = Some(n.saturating_sub(cam.frames));
            }
        }
        self.incomplete = incomplete.to_vec();
    }
}

fn frame_error(e: ocellus_capture::recording::RecordingError) -> SessionError {
    // The capture error's message names the file.
    SessionError::Frames(e.to_string())
}

/// Reads the frame headers of one camera's stream: frames missing from the publisher's
/// sequence, per segment (each capture process numbers its frames from 0).
fn camera_frames(stream: &FrameStream) -> Result<CameraFrames, SessionError> {
    let mut missing = 0u64;
    for segment in stream.segments() {
        let n = segment.frames();
        if n == 0 {
            continue;
        }
        let last = segment
            .read_header(n - 1)
            .map_err(frame_error)?
            .map_or(0, |h| h.sequence);
        missing += (last + 1).saturating_sub(n);
    }
    Ok(CameraFrames {
        camera: stream.camera().to_owned(),
        segments: stream.segments().len(),
        frames: stream.frames(),
        missing,
        truncated: stream.truncated(),
        published: None,
        unrecorded: None,
    })
}

/// Sums up the frame files in `dir` (a session's frames directory).
pub fn summarize(dir: &Path) -> Result<FramesReport, SessionError> {
    let streams = frame_dir::open_dir(dir).map_err(frame_error)?;
    let mut bytes = 0;
    let mut cameras = Vec::with_capacity(streams.len());
    for s in &streams {
        for seg in s.segments() {
            bytes += std::fs::metadata(seg.path())
                .map_err(super::io(seg.path(), "read the size of"))?
                .len();
        }
        cameras.push(camera_frames(s)?);
    }
    Ok(FramesReport {
        dir: dir.to_owned(),
        cameras,
        bytes,
        incomplete: Vec::new(),
    })
}

/// Why a run's recording is incomplete, if it is: the session writer's error and the
/// cameras whose frame writers stopped (see [`super::EXIT_RECORDING_INCOMPLETE`]).
pub fn incomplete_reason(
    session: Option<&super::RecordingReport>,
    frames: Option<&FramesReport>,
) -> Option<String> {
    let mut parts = Vec::new();
    if let Some(r) = session
        && let Some(e) = &r.error
    {
        parts.push(format!(
            "the session recording holds the first {} frame sets, {} were not written \
                 ({e})",
            r.records, r.dropped_writer_stopped
        ));
    }
    if let Some(f) = frames
        && !f.incomplete.is_empty()
    {
        let counts: Vec<String> = f
            .cameras
            .iter()
            .filter(|c| f.incomplete.contains(&c.camera))
            .map(|c| match c.unrecorded {
                Some(u) => format!("{} ({} recorded, {u} not)", c.camera, c.frames),
                None => format!("{} ({} recorded)", c.camera, c.frames),
            })
            .collect();
        parts.push(format!(
            "the frame recording of {} stopped on a write error (see the capture \
                 processes' messages): {}",
            f.incomplete.join(", "),
            counts.join(", ")
        ));
    }
    (!parts.is_empty()).then(|| parts.join("; "))
}

//! A session recording (`ocellus demo|run --record DIR`, [`crate::recorder`]) as a
//! calibration input: every recorded frame set's raw-pixel detections, cameras mapped by
//! name onto the calibration's order. So a session recorded while a wand was waved (or an
//! L-frame lay in the volume) calibrates without recording it again.

use std::path::{Path, PathBuf};

use super::recording::{DetectionRecording, RecordingError};
use crate::observations::ObservationFrame;
use crate::recorder::{RecordReader, RecordedSet, SessionRecording};

/// Whether `dir` looks like a session recording (it has the session file).
pub fn is_session(dir: &Path) -> bool {
    dir.join(crate::recorder::SESSION_FILE).is_file()
}

/// The detections of a session recording, frame set by frame set.
pub struct SessionDetections {
    dir: PathBuf,
    reader: RecordReader,
    set: RecordedSet,
    /// Per recorded camera (`cam_N`), its index in the calibration's order.
    to_calibration: Vec<Option<usize>>,
}

impl SessionDetections {
    /// Opens the session in `dir` for the calibration cameras `cameras`, each of which the
    /// session must have recorded.
    pub fn open(dir: &Path, cameras: &[&str]) -> Result<Self, RecordingError> {
        let err = |reason: String| RecordingError::FrameDirectory {
            path: dir.to_owned(),
            reason,
        };
        let session = SessionRecording::open(dir).map_err(|e| err(e.to_string()))?;
        let recorded: Vec<&str> = session.cameras().iter().map(|c| c.name()).collect();
        let mut to_calibration = vec![None; recorded.len()];
        for (k, c) in cameras.iter().enumerate() {
            match recorded.iter().position(|n| n == c) {
                Some(i) => to_calibration[i] = Some(k),
                None => {
                    return Err(err(format!(
                        "camera `{c}` of the calibration was not recorded in this session \
                         (it has {}); record a session with every camera",
                        recorded.join(", ")
                    )));
                }
            }
        }
        let reader = session.records().map_err(|e| err(e.to_string()))?;
        Ok(SessionDetections {
            dir: dir.to_owned(),
            reader,
            set: RecordedSet::new(recorded.len()),
            to_calibration,
        })
    }
}

impl DetectionRecording for SessionDetections {
    fn source(&self) -> &Path {
        &self.dir
    }

    fn next_frame(&mut self, frame: &mut ObservationFrame) -> Result<bool, RecordingError> {
        let more = self
            .reader
            .next_set(&mut self.set)
            .map_err(|e| RecordingError::Frames(e.to_string()))?;
        if !more {
            if let Some(tail) = self.reader.tail() {
                tracing::warn!(session = %self.dir.display(), "{tail}");
            }
            return Ok(false);
        }
        frame.frame = self.set.record;
        frame.last_line = self.set.record;
        for dets in &mut frame.per_camera {
            dets.clear();
        }
        for (i, dets) in self.set.detections.iter().enumerate() {
            if let Some(Some(k)) = self.to_calibration.get(i) {
                frame.per_camera[*k].extend_from_slice(dets);
            }
        }
        Ok(true)
    }

    fn progress(&self) -> Option<(u64, u64)> {
        Some(self.reader.position())
    }
}

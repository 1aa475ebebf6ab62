//! Raw-frame recordings as a calibration input: a directory holding each camera's frame
//! recording (`ocellus capture --record DIR/<camera>.ocrec`, or the `frames/` directory of
//! a session recorded with `ocellus run --record DIR --record-frames`, docs/RECORDING.md);
//! a camera's segments (`<camera>.1.ocrec`, … after restarts of its capture process) are
//! read in order as one stream (`ocellus_capture::frame_dir`). Each
//! camera's frames are replayed and detected (`ocellus_capture::detect`, bright blobs by default),
//! and frames of different cameras are grouped into frame sets by exposure stamp — the
//! same synchronisation the live fusion stage does — before the calibration sees them.

use std::path::{Path, PathBuf};

use nalgebra::Point2;
use ocellus_capture::detect::{Detections, Detector, DetectorConfig};
use ocellus_capture::frame_dir::FrameStream;
use ocellus_capture::image::ImageView;
use ocellus_capture::wire::FrameHeader;

use super::recording::{DetectionRecording, RecordingError};
use crate::observations::ObservationFrame;

struct CameraStream {
    reader: FrameStream,
    buffer: Vec<u8>,
    head: Option<FrameHeader>,
}

impl CameraStream {
    fn advance(&mut self) -> Result<(), RecordingError> {
        self.head = self
            .reader
            .next_frame(&mut self.buffer)
            .map_err(|e| RecordingError::Frames(e.to_string()))?;
        Ok(())
    }
}

/// A directory of per-camera frame recordings, detected and grouped into frame sets.
pub struct FrameRecordingSet {
    dir: PathBuf,
    cameras: Vec<CameraStream>,
    detector: Detector,
    detections: Detections,
    tolerance_ns: u64,
    sets: u64,
    consumed: u64,
    total: u64,
}

/// Median spacing of the first frames' stamps, ns.
fn frame_interval_ns(reader: &FrameStream) -> Result<Option<u64>, RecordingError> {
    let n = reader.frames().min(12);
    let mut stamps = Vec::with_capacity(n as usize);
    for i in 0..n {
        if let Some(h) = reader
            .read_header(i)
            .map_err(|e| RecordingError::Frames(e.to_string()))?
        {
            stamps.push(h.exposure_mid_ns);
        }
    }
    let mut d: Vec<u64> = stamps
        .windows(2)
        .map(|w| w[1].saturating_sub(w[0]))
        .collect();
    d.sort_unstable();
    Ok(d.get(d.len() / 2).copied().filter(|&x| x > 0))
}

impl FrameRecordingSet {
    /// Opens the recordings in `dir` for `cameras` (names in calibration order, with their
    /// image sizes). Every camera needs a recording (one file, or its segments); files that
    /// are not frame recordings are ignored.
    pub fn open(
        dir: &Path,
        cameras: &[(&str, (u32, u32))],
        detector: DetectorConfig,
    ) -> Result<Self, RecordingError> {
        let bad = |reason: String| RecordingError::FrameDirectory {
            path: dir.to_owned(),
            reason,
        };
        let mut found: Vec<(String, FrameStream)> = ocellus_capture::frame_dir::open_dir(dir)
            .map_err(|e| bad(e.to_string()))?
            .into_iter()
            .map(|s| (s.camera().to_owned(), s))
            .collect();
        let missing: Vec<&str> = cameras
            .iter()
            .map(|(n, _)| *n)
            .filter(|n| !found.iter().any(|(f, _)| f == n))
            .collect();
        if !missing.is_empty() {
            let have: Vec<&str> = found.iter().map(|(n, _)| n.as_str()).collect();
            return Err(bad(format!(
                "no frame recording of camera(s) {} (found: {}); record each with \
                 `ocellus capture --rig RIG --camera NAME --record {}/NAME.ocrec`",
                missing.join(", "),
                if have.is_empty() {
                    "none".to_owned()
                } else {
                    have.join(", ")
                },
                dir.display()
            )));
        }
        let mut streams = Vec::with_capacity(cameras.len());
        let mut max_width = 0;
        let mut interval = None::<u64>;
        for (name, size) in cameras {
            let i = found
                .iter()
                .position(|(n, _)| n == name)
                .unwrap_or_default();
            let (_, reader) = found.swap_remove(i);
            let g = reader.geometry();
            if (g.width(), g.height()) != *size {
                return Err(bad(format!(
                    "camera {name:?}: the recording is {}x{}, the calibration says {}x{}",
                    g.width(),
                    g.height(),
                    size.0,
                    size.1
                )));
            }
            max_width = max_width.max(g.width());
            let buffer = vec![0u8; g.payload_len()];
            if let Some(d) = frame_interval_ns(&reader)? {
                interval = Some(interval.map_or(d, |i: u64| i.min(d)));
            }
            streams.push(CameraStream {
                reader,
                buffer,
                head: None,
            });
        }
        for (name, _) in &found {
            tracing::warn!(camera = %name, dir = %dir.display(), "frame recording of a camera the calibration does not have; ignored");
        }
        let detector = Detector::new(detector, max_width).map_err(|e| bad(e.to_string()))?;
        let total = streams.iter().map(|s| s.reader.frames()).sum();
        for s in &mut streams {
            s.advance()?;
        }
        Ok(FrameRecordingSet {
            dir: dir.to_owned(),
            cameras: streams,
            detector,
            detections: Detections::new(),
            // A third of the frame period: a common trigger's cameras agree to well
            // within it, the next trigger is two thirds away. Single-frame recordings
            // fall back to 5 ms.
            tolerance_ns: interval.map_or(5_000_000, |i| i / 3),
            sets: 0,
            consumed: 0,
            total,
        })
    }
}

impl DetectionRecording for FrameRecordingSet {
    fn source(&self) -> &Path {
        &self.dir
    }

    fn next_frame(&mut self, frame: &mut ObservationFrame) -> Result<bool, RecordingError> {
        let Some(first) = self
            .cameras
            .iter()
            .filter_map(|c| c.head.map(|h| h.exposure_mid_ns))
            .min()
        else {
            return Ok(false);
        };
        frame.frame = self.sets;
        frame.last_line = 0;
        frame.per_camera.resize(self.cameras.len(), Vec::new());
        for (c, stream) in self.cameras.iter_mut().enumerate() {
            frame.per_camera[c].clear();
            let Some(h) = stream.head else { continue };
            if h.exposure_mid_ns > first + self.tolerance_ns {
                continue; // belongs to a later set
            }
            let image = ImageView::new(
                &stream.buffer,
                h.width,
                h.height,
                h.stride as usize,
                ocellus_capture::image::PixelFormat::from_code(h.pixel_format).ok_or_else(
                    || {
                        RecordingError::Frames(format!(
                            "{}: frame {}: pixel format code {}",
                            stream.reader.path().display(),
                            h.sequence,
                            h.pixel_format
                        ))
                    },
                )?,
            )
            .map_err(|e| {
                RecordingError::Frames(format!("{}: {e}", stream.reader.path().display()))
            })?;
            self.detector
                .detect(&image, &mut self.detections)
                .map_err(|e| {
                    RecordingError::Frames(format!("{}: {e}", stream.reader.path().display()))
                })?;
            frame.per_camera[c].extend(
                self.detections
                    .iter()
                    .filter(|d| !d.touches_border)
                    .map(|d| Point2::new(d.x, d.y)),
            );
            stream.advance()?;
            self.consumed += 1;
        }
        self.sets += 1;
        Ok(true)
    }

    fn progress(&self) -> Option<(u64, u64)> {
        Some((self.consumed, self.total))
    }
}

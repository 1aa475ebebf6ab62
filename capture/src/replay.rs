//! [`ReplaySource`]: a [`FrameSource`] that plays a recording (`crate::recording`) back.
//!
//! * **Speed.** [`ReplaySpeed::Recorded`] reproduces the recorded timing: frame `i` is
//!   delivered at `t₀ + (publish_i − publish₀)`, `t₀` being when the first frame was asked
//!   for, so the inter-frame gaps (and any stalls) of the original run come back.
//!   [`ReplaySpeed::Max`] delivers as fast as the file is read.
//! * **Stamps.** [`ReplayStamps::Rebase`] adds `t₀ − publish₀` to every exposure stamp, so
//!   that, at recorded speed, each frame's exposure-to-delivery latency is the recorded
//!   one and the stamps are on today's clock (what a live fusion stage expects).
//!   [`ReplayStamps::Keep`] publishes the recorded stamps unchanged (deterministic offline
//!   replays: same recording → same stamps). At max speed with `Rebase` the stamps keep
//!   their recorded spacing, so they run ahead of the wall clock.
//! * **Sequence.** `FrameInfo::sequence` is the recorded header's sequence minus the
//!   first one's: gaps of the original publisher come back; the trigger offset is kept.
//! * **Segments.** A replay of a directory ([`ReplaySource::open_camera`], a rig's replay
//!   `path` naming a directory such as a session's `frames/`) plays the camera's segments
//!   (`<camera>.ocrec`, `<camera>.1.ocrec`, … after restarts of its capture process) in
//!   order, the restart's pause included at recorded speed; each segment's publisher
//!   numbered its frames from 0, so the sequence goes on across a segment boundary with
//!   the frames of the pause counted as a gap (the exposure gap over the frame interval).
//!
//! Pixels are read from the file straight into the caller's buffer (the loaned
//! shared-memory sample in the capture process): no extra copy, and nothing here allocates
//! per frame (iceoryx2's loan allocates one small block, see [`crate::transport`]).
//! The replay ends (`Ok(None)`) after the last complete frame.

use std::path::Path;

use ocellus_clock::{Clock, MonotonicClock};

use crate::frame_dir::FrameStream;
use crate::recording::RecordingError;
use crate::source::{FrameInfo, FrameSource, SourceError};
use crate::transport::FrameGeometry;

/// How fast to replay.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ReplaySpeed {
    /// With the recorded inter-frame timing.
    #[default]
    Recorded,
    /// As fast as possible.
    Max,
}

/// What to do with the recorded stamps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ReplayStamps {
    /// Shift them so the first frame is published now (see the module docs).
    #[default]
    Rebase,
    /// Keep them as recorded.
    Keep,
}

/// Replay settings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct ReplayOptions {
    /// Speed.
    pub speed: ReplaySpeed,
    /// Stamps.
    pub stamps: ReplayStamps,
}

/// A recording played back as a camera.
#[derive(Debug)]
pub struct ReplaySource<C: Clock = MonotonicClock> {
    reader: FrameStream,
    options: ReplayOptions,
    clock: C,
    /// `(t₀, publish₀)` once the first frame was read.
    start: Option<(u64, u64)>,
    /// `(segment, its first recorded sequence, the output sequence it maps to)`.
    segment: Option<(usize, u64, u64)>,
    /// `(output sequence, exposure)` of the last frame, and the exposure spacing before it.
    last: Option<(u64, u64, u64)>,
}

fn to_source_error(e: RecordingError) -> SourceError {
    let path = match &e {
        RecordingError::Io { path, .. }
        | RecordingError::NotARecording { path, .. }
        | RecordingError::Version { path, .. }
        | RecordingError::BadHeader { path, .. }
        | RecordingError::Corrupt { path, .. }
        | RecordingError::Segment { path, .. }
        | RecordingError::Misuse { path, .. } => path.clone(),
    };
    // The recording error's message starts with the path; `SourceError::Recording` adds it.
    let message = e.to_string();
    let prefix = format!("{}: ", path.display());
    let reason = message.strip_prefix(&prefix).unwrap_or(&message).to_owned();
    SourceError::Recording { path, reason }
}

impl ReplaySource<MonotonicClock> {
    /// Opens the recording at `path` on the machine's clock.
    pub fn open(path: impl AsRef<Path>, options: ReplayOptions) -> Result<Self, RecordingError> {
        Ok(Self::with_clock(
            FrameStream::open(path)?,
            options,
            MonotonicClock,
        ))
    }

    /// Opens `camera`'s frames in the directory `dir`, its segments chained.
    pub fn open_camera(
        dir: impl AsRef<Path>,
        camera: &str,
        options: ReplayOptions,
    ) -> Result<Self, RecordingError> {
        Ok(Self::with_clock(
            crate::frame_dir::open_camera(dir.as_ref(), camera)?,
            options,
            MonotonicClock,
        ))
    }
}

impl<C: Clock> ReplaySource<C> {
    /// Plays `reader` (a recording or a [`FrameStream`] of segments) paced by `clock`.
    pub fn with_clock(reader: impl Into<FrameStream>, options: ReplayOptions, clock: C) -> Self {
        ReplaySource {
            reader: reader.into(),
            options,
            clock,
            start: None,
            segment: None,
            last: None,
        }
    }

    /// The recording.
    pub fn reader(&self) -> &FrameStream {
        &self.reader
    }

    /// The clock (tests read a [`ManualClock`](ocellus_clock::ManualClock) through it).
    pub fn clock(&self) -> &C {
        &self.clock
    }
}

impl<C: Clock + Send> FrameSource for ReplaySource<C> {
    fn camera(&self) -> &str {
        self.reader.camera()
    }

    fn geometry(&self) -> FrameGeometry {
        self.reader.geometry()
    }

    fn next_frame(&mut self, out: &mut [u8]) -> Result<Option<FrameInfo>, SourceError> {
        let needed = self.reader.geometry().payload_len();
        if out.len() != needed {
            return Err(SourceError::BufferSize {
                camera: self.camera().to_owned(),
                expected: needed,
                got: out.len(),
            });
        }
        let Some(h) = self.reader.next_frame(out).map_err(to_source_error)? else {
            return Ok(None);
        };
        let (t0, publish0) = *self
            .start
            .get_or_insert((self.clock.now_ns(), h.publish_ns));
        let segment = self.reader.current_segment();
        let (_, seg_seq0, seg_out0) = match self.segment {
            Some(s) if s.0 == segment => s,
            _ => {
                // A new segment: go on after the last frame, the pause counted as a gap.
                let out0 = match self.last {
                    None => 0,
                    Some((seq, exposure, interval)) => {
                        let gap = h.exposure_mid_ns.saturating_sub(exposure);
                        let skipped = (gap + interval / 2)
                            .checked_div(interval)
                            .map_or(0, |n| n.saturating_sub(1));
                        seq + 1 + skipped
                    }
                };
                *self.segment.insert((segment, h.sequence, out0))
            }
        };
        let sequence = seg_out0 + h.sequence.saturating_sub(seg_seq0);
        let interval = match self.last {
            Some((_, e, i)) if h.exposure_mid_ns > e => {
                let d = h.exposure_mid_ns - e;
                if i == 0 { d } else { i.min(d) }
            }
            Some((_, _, i)) => i,
            None => 0,
        };
        self.last = Some((sequence, h.exposure_mid_ns, interval));
        if self.options.speed == ReplaySpeed::Recorded {
            let due = t0.saturating_add(h.publish_ns.saturating_sub(publish0));
            self.clock.sleep_until_ns(due);
        }
        let exposure_mid_ns = match self.options.stamps {
            ReplayStamps::Keep => h.exposure_mid_ns,
            ReplayStamps::Rebase => {
                let shifted = i128::from(h.exposure_mid_ns) + i128::from(t0) - i128::from(publish0);
                shifted.clamp(0, i128::from(u64::MAX)) as u64
            }
        };
        Ok(Some(FrameInfo {
            sequence,
            exposure_mid_ns,
            trigger_offset_ns: h.trigger_offset_ns,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::PixelFormat;
    use crate::recording::{RecordingReader, RecordingWriter};
    use crate::wire::FrameHeader;
    use ocellus_clock::ManualClock;

    fn record(path: &Path) {
        let g = FrameGeometry::new(4, 2, PixelFormat::Gray8).unwrap();
        let mut w = RecordingWriter::create(path, "cam_r", g).unwrap();
        // Frames at 0, 10, 30 ms (a stall), exposed 3 ms before publish; sequence gap 1→3.
        for (seq, publish) in [
            (5u64, 1_000_000_000u64),
            (6, 1_010_000_000),
            (8, 1_030_000_000),
        ] {
            let h = FrameHeader {
                sequence: seq,
                width: 4,
                height: 2,
                stride: 4,
                payload_len: 8,
                pixel_format: PixelFormat::Gray8 as u32,
                exposure_mid_ns: publish - 3_000_000,
                publish_ns: publish,
                trigger_offset_ns: 250_000,
                ..FrameHeader::default()
            };
            w.write_frame(&h, &[seq as u8; 8]).unwrap();
        }
        w.finish().unwrap();
    }

    #[test]
    fn recorded_speed_reproduces_timing_and_rebases_stamps() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.ocrec");
        record(&path);
        let reader = RecordingReader::open(&path).unwrap();
        let mut s = ReplaySource::with_clock(
            reader,
            ReplayOptions::default(),
            ManualClock::new(5_000_000_000),
        );
        let mut buf = [0u8; 8];
        let mut got = Vec::new();
        while let Some(info) = s.next_frame(&mut buf).unwrap() {
            got.push((
                info.sequence,
                info.exposure_mid_ns,
                s.clock().now_ns(),
                buf[0],
            ));
            assert_eq!(info.trigger_offset_ns, 250_000);
        }
        assert_eq!(
            got,
            vec![
                (0, 4_997_000_000, 5_000_000_000, 5),
                (1, 5_007_000_000, 5_010_000_000, 6),
                (3, 5_027_000_000, 5_030_000_000, 8),
            ]
        );
    }

    #[test]
    fn max_speed_keeps_stamps_when_asked() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("k.ocrec");
        record(&path);
        let reader = RecordingReader::open(&path).unwrap();
        let options = ReplayOptions {
            speed: ReplaySpeed::Max,
            stamps: ReplayStamps::Keep,
        };
        let mut s = ReplaySource::with_clock(reader, options, ManualClock::new(7));
        let mut buf = [0u8; 8];
        let a = s.next_frame(&mut buf).unwrap().unwrap();
        let b = s.next_frame(&mut buf).unwrap().unwrap();
        assert_eq!(
            (a.exposure_mid_ns, b.exposure_mid_ns),
            (997_000_000, 1_007_000_000)
        );
        assert_eq!(s.clock().now_ns(), 7);
    }

    #[test]
    fn a_directory_of_segments_replays_as_one_camera() {
        let dir = tempfile::tempdir().unwrap();
        let g = FrameGeometry::new(4, 2, PixelFormat::Gray8).unwrap();
        // cam_r's first process: frames 0..3 every 10 ms; killed, restarted 50 ms later
        // (4 triggers missed), numbering from 0 again.
        for (segment, start, n) in [(0u32, 1_000_000_000u64, 3u64), (1, 1_070_000_000, 2)] {
            let path = dir
                .path()
                .join(crate::frame_dir::segment_file_name("cam_r", segment));
            let mut w = RecordingWriter::create(&path, "cam_r", g).unwrap();
            for i in 0..n {
                let t = start + i * 10_000_000;
                let h = FrameHeader {
                    sequence: i,
                    width: 4,
                    height: 2,
                    stride: 4,
                    payload_len: 8,
                    pixel_format: PixelFormat::Gray8 as u32,
                    exposure_mid_ns: t,
                    publish_ns: t + 1_000_000,
                    ..FrameHeader::default()
                };
                w.write_frame(&h, &[segment as u8; 8]).unwrap();
            }
            w.finish().unwrap();
        }
        let options = ReplayOptions {
            speed: ReplaySpeed::Recorded,
            stamps: ReplayStamps::Keep,
        };
        let stream = crate::frame_dir::open_camera(dir.path(), "cam_r").unwrap();
        let mut s = ReplaySource::with_clock(stream, options, ManualClock::new(0));
        let mut buf = [0u8; 8];
        let mut got = Vec::new();
        while let Some(info) = s.next_frame(&mut buf).unwrap() {
            got.push((
                info.sequence,
                info.exposure_mid_ns,
                s.clock().now_ns(),
                buf[0],
            ));
        }
        assert_eq!(
            got,
            vec![
                (0, 1_000_000_000, 0, 0),
                (1, 1_010_000_000, 10_000_000, 0),
                (2, 1_020_000_000, 20_000_000, 0),
                // The restart's pause at recorded speed, its 4 missed triggers a gap.
                (7, 1_070_000_000, 70_000_000, 1),
                (8, 1_080_000_000, 80_000_000, 1),
            ]
        );
        let e = crate::frame_dir::open_camera(dir.path(), "cam_x").unwrap_err();
        assert!(
            e.to_string().contains("cam_x") && e.to_string().contains("cam_r"),
            "{e}"
        );
    }
}

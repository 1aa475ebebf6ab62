//! The `FrameSource` trait every camera source implements (synthetic, replay, V4L2), and
//! the trigger schedule that sets when each camera exposes.
//!
//! A source writes each frame's pixels straight into a buffer the caller provides (in the
//! capture process, the iceoryx2 sample loaned from shared memory), so a frame is copied
//! at most once between the sensor and the fusion stage.

use crate::transport::FrameGeometry;

/// What a source reports with each frame's pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FrameInfo {
    /// The source's own frame counter, from 0; a gap means the source dropped frames.
    pub sequence: u64,
    /// Mid-exposure time, ns of CLOCK_MONOTONIC (device stamps are mapped onto it).
    pub exposure_mid_ns: u64,
    /// Offset of this camera's exposure from the common trigger, ns (0 when free-running).
    pub trigger_offset_ns: i64,
}

/// Why a source could not deliver a frame.
#[derive(Debug, thiserror::Error)]
pub enum SourceError {
    /// The camera went away (unplugged, driver error): the capture process must end.
    #[error("camera '{camera}' disconnected: {reason}")]
    Disconnected {
        /// Camera name.
        camera: String,
        /// What the driver said.
        reason: String,
    },
    /// The caller's buffer does not have the frame's size.
    #[error("camera '{camera}': frame buffer is {got} bytes, the frame needs {expected}")]
    BufferSize {
        /// Camera name.
        camera: String,
        /// Bytes needed.
        expected: usize,
        /// Bytes given.
        got: usize,
    },
    /// The device refused a setting or failed otherwise.
    #[error("camera '{camera}': {reason}")]
    Device {
        /// Camera name.
        camera: String,
        /// What went wrong.
        reason: String,
    },
    /// A recording could not be read.
    #[error("{path}: {reason}")]
    Recording {
        /// The recording file.
        path: std::path::PathBuf,
        /// What is wrong with it.
        reason: String,
    },
}

/// A camera: something that produces frames of a fixed geometry.
pub trait FrameSource: Send {
    /// The camera's name (as in the calibration and rig files).
    fn camera(&self) -> &str;

    /// Size, stride and pixel format of every frame this source produces.
    fn geometry(&self) -> FrameGeometry;

    /// Blocks until the next frame and writes its pixels (`geometry().payload_len()`
    /// bytes, rows `stride` apart) into `out`. `Ok(None)` when the source has ended (a
    /// replay at its end); an error when the camera is gone.
    fn next_frame(&mut self, out: &mut [u8]) -> Result<Option<FrameInfo>, SourceError>;

    /// What the source itself counted, for the capture process's report (a camera's
    /// incomplete frames, lost packets, clock mapping); `None` when it has nothing to add.
    fn summary(&self) -> Option<String> {
        None
    }
}

/// A common trigger: every camera exposes at `start_ns + k · period_ns + offset_ns`
/// (mid-exposure), the offset being the rig file's adjustable per-camera delay.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TriggerSchedule {
    /// Trigger period, ns (10 ms for 100 Hz).
    pub period_ns: u64,
    /// This camera's delay after the common trigger, ns (may be negative).
    pub offset_ns: i64,
    /// Mid-exposure time of trigger 0, ns of CLOCK_MONOTONIC.
    pub start_ns: u64,
}

impl TriggerSchedule {
    /// Mid-exposure time of trigger `k`.
    pub fn exposure_mid_ns(&self, k: u64) -> u64 {
        let t = i128::from(self.start_ns)
            + i128::from(k) * i128::from(self.period_ns)
            + i128::from(self.offset_ns);
        t.clamp(0, i128::from(u64::MAX)) as u64
    }

    /// A camera's measured offset from this common trigger: `stamp − (start + k ·
    /// period)` for the nearest `k`, in `(−period/2, period/2]` (0 without a period).
    pub fn measured_offset_ns(&self, exposure_mid_ns: u64) -> i64 {
        if self.period_ns == 0 {
            return 0;
        }
        let p = i128::from(self.period_ns);
        let mut r = (i128::from(exposure_mid_ns) - i128::from(self.start_ns)).rem_euclid(p);
        if r > p / 2 {
            r -= p;
        }
        r as i64
    }

    /// The first trigger index whose mid-exposure is at or after `now_ns`.
    pub fn next_index_at_or_after(&self, now_ns: u64) -> u64 {
        if self.period_ns == 0 {
            return 0;
        }
        let first = i128::from(self.start_ns) + i128::from(self.offset_ns);
        let now = i128::from(now_ns);
        if now <= first {
            return 0;
        }
        let p = i128::from(self.period_ns);
        ((now - first + p - 1) / p) as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_places_exposures_on_the_grid_with_offsets() {
        let s = TriggerSchedule {
            period_ns: 10_000_000,
            offset_ns: -250_000,
            start_ns: 1_000_000_000,
        };
        assert_eq!(s.exposure_mid_ns(0), 999_750_000);
        assert_eq!(s.exposure_mid_ns(3), 1_029_750_000);
        assert_eq!(s.next_index_at_or_after(0), 0);
        assert_eq!(s.next_index_at_or_after(999_750_000), 0);
        assert_eq!(s.next_index_at_or_after(999_750_001), 1);
        assert_eq!(s.next_index_at_or_after(1_029_750_000), 3);
        let late = TriggerSchedule {
            offset_ns: 3_000_000,
            ..s
        };
        assert_eq!(late.exposure_mid_ns(1), 1_013_000_000);
    }
}

//! Driver timestamps and sequence numbers → [`FrameInfo`](crate::source::FrameInfo) fields.
//!
//! * **Clock.** A driver that flags `V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC` (uvcvideo and
//!   most others since Linux 3.10) stamps with CLOCK_MONOTONIC, our clock: used as is.
//!   Other drivers (flag `UNKNOWN` or `COPY`, or a "monotonic" stamp more than
//!   [`MONOTONIC_SANITY_NS`] from now) get a fixed offset, estimated over the first
//!   [`OFFSET_ESTIMATION_FRAMES`] frames as the smallest `dequeue time − driver stamp`
//!   (the delivery latency's minimum is its least noisy sample), then locked. Stamps of
//!   such drivers are late by that minimum latency (unknowable without hardware help),
//!   but their spacing is the driver's.
//! * **Mid-exposure.** A start-of-exposure stamp moves forward by half the exposure time,
//!   an end-of-exposure (end-of-frame) stamp back by half. With the exposure time unknown
//!   (auto exposure) the stamp is left where the driver put it.
//! * **Sequence.** The driver's 32-bit `sequence` counts every frame it captured, so a
//!   gap is a frame dropped (by the driver or because we were late); it is unwrapped to
//!   64 bits and counted from the first frame we got.

use crate::source::TriggerSchedule;

/// A "monotonic" driver stamp further than this from now at the first frame is not
/// believed (1 s: far beyond any delivery latency, far below a REALTIME-vs-MONOTONIC gap).
pub const MONOTONIC_SANITY_NS: u64 = 1_000_000_000;
/// Frames over which a non-monotonic driver clock's offset is estimated (about half a
/// second at 30 Hz) before it is locked.
pub const OFFSET_ESTIMATION_FRAMES: u32 = 16;

/// Which instant of the frame a driver stamp marks, after the config and flags are read.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StampInstant {
    /// Start of exposure (`V4L2_BUF_FLAG_TSTAMP_SRC_SOE`).
    StartOfExposure,
    /// End of exposure / end of frame (`V4L2_BUF_FLAG_TSTAMP_SRC_EOF`).
    EndOfExposure,
}

/// A driver `timeval` as ns; `None` for negative fields (a driver that stamps nothing).
pub fn timeval_ns(sec: i64, usec: i64) -> Option<u64> {
    let sec = u64::try_from(sec).ok()?;
    let usec = u64::try_from(usec).ok()?;
    sec.checked_mul(1_000_000_000)?
        .checked_add(usec.checked_mul(1_000)?)
}

/// Moves a driver stamp to mid-exposure.
pub fn mid_exposure_ns(stamp_ns: u64, instant: StampInstant, exposure_ns: Option<u64>) -> u64 {
    let half = exposure_ns.unwrap_or(0) / 2;
    match instant {
        StampInstant::StartOfExposure => stamp_ns.saturating_add(half),
        StampInstant::EndOfExposure => stamp_ns.saturating_sub(half),
    }
}

/// How driver stamps become CLOCK_MONOTONIC ns; decided at the first frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClockMapping {
    /// No frame seen yet.
    Undecided,
    /// The driver stamps with CLOCK_MONOTONIC.
    Monotonic,
    /// `monotonic = driver + offset_ns`; `locked` once the estimate is final.
    Offset {
        /// Offset, ns.
        offset_ns: i128,
        /// Frames that went into the estimate.
        frames: u32,
        /// The estimate is final.
        locked: bool,
    },
}

/// Maps driver stamps onto CLOCK_MONOTONIC (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ClockMapper {
    mapping: ClockMapping,
}

impl Default for ClockMapper {
    fn default() -> Self {
        Self::new()
    }
}

impl ClockMapper {
    /// Undecided until the first frame.
    pub const fn new() -> Self {
        ClockMapper {
            mapping: ClockMapping::Undecided,
        }
    }

    /// The mapping in use.
    pub fn mapping(&self) -> ClockMapping {
        self.mapping
    }

    /// Maps one stamp: `driver_ns` from the buffer, `flags_monotonic` from its flags,
    /// `now_ns` = [`monotonic_ns`](ocellus_clock::monotonic_ns) right after the dequeue.
    pub fn map(&mut self, driver_ns: u64, flags_monotonic: bool, now_ns: u64) -> u64 {
        if self.mapping == ClockMapping::Undecided {
            self.mapping = if flags_monotonic && driver_ns.abs_diff(now_ns) <= MONOTONIC_SANITY_NS {
                ClockMapping::Monotonic
            } else {
                ClockMapping::Offset {
                    offset_ns: i128::from(now_ns) - i128::from(driver_ns),
                    frames: 0,
                    locked: false,
                }
            };
        }
        match &mut self.mapping {
            ClockMapping::Undecided | ClockMapping::Monotonic => driver_ns,
            ClockMapping::Offset {
                offset_ns,
                frames,
                locked,
            } => {
                if !*locked {
                    *offset_ns = (*offset_ns).min(i128::from(now_ns) - i128::from(driver_ns));
                    *frames += 1;
                    *locked = *frames >= OFFSET_ESTIMATION_FRAMES;
                }
                (i128::from(driver_ns) + *offset_ns).clamp(0, i128::from(u64::MAX)) as u64
            }
        }
    }
}

/// Unwraps the driver's 32-bit sequence into a 64-bit count from the first frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SequenceUnwrapper {
    last: Option<(u32, u64)>,
}

impl SequenceUnwrapper {
    /// Starts at the next frame.
    pub const fn new() -> Self {
        SequenceUnwrapper { last: None }
    }

    /// The 64-bit sequence of a frame with driver sequence `raw`. A driver that repeats
    /// a number (some never count) is taken to have advanced by one, so our count still
    /// grows; a backward jump (a driver restart) is likewise counted as one frame.
    pub fn next(&mut self, raw: u32) -> u64 {
        let seq = match self.last {
            None => 0,
            Some((prev_raw, prev)) => {
                let step = raw.wrapping_sub(prev_raw);
                // A step over half the u32 range is a backward jump, not 2³¹ lost frames.
                let step = if step == 0 || step > u32::MAX / 2 {
                    1
                } else {
                    step
                };
                prev + u64::from(step)
            }
        };
        self.last = Some((raw, seq));
        seq
    }
}

/// This camera's measured offset from the rig's common trigger: `stamp − (start + k ·
/// period)` for the nearest `k`, in `(−period/2, period/2]`. A camera exactly on its
/// schedule reports the schedule's own `offset_ns` (if that is within half a period).
pub fn measured_trigger_offset_ns(schedule: &TriggerSchedule, exposure_mid_ns: u64) -> i64 {
    schedule.measured_offset_ns(exposure_mid_ns)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn timevals_convert_and_negative_ones_are_rejected() {
        assert_eq!(timeval_ns(12, 345_678), Some(12_345_678_000));
        assert_eq!(timeval_ns(0, 0), Some(0));
        assert_eq!(timeval_ns(-1, 0), None);
        assert_eq!(timeval_ns(1, -5), None);
        assert_eq!(timeval_ns(i64::MAX, 0), None);
    }

    #[test]
    fn mid_exposure_moves_by_half_the_exposure_either_way() {
        assert_eq!(
            mid_exposure_ns(10_000_000, StampInstant::StartOfExposure, Some(2_000_000)),
            11_000_000
        );
        assert_eq!(
            mid_exposure_ns(10_000_000, StampInstant::EndOfExposure, Some(2_000_000)),
            9_000_000
        );
        assert_eq!(
            mid_exposure_ns(10_000_000, StampInstant::EndOfExposure, None),
            10_000_000
        );
        assert_eq!(
            mid_exposure_ns(5, StampInstant::EndOfExposure, Some(100)),
            0
        );
    }

    #[test]
    fn monotonic_driver_stamps_are_used_as_they_are() {
        let mut m = ClockMapper::new();
        assert_eq!(m.map(5_000_000_000, true, 5_004_000_000), 5_000_000_000);
        assert_eq!(m.mapping(), ClockMapping::Monotonic);
        // Later latency changes do not move stamps.
        assert_eq!(m.map(5_033_000_000, true, 5_090_000_000), 5_033_000_000);
    }

    #[test]
    fn a_monotonic_flag_with_an_absurd_stamp_falls_back_to_an_offset() {
        let mut m = ClockMapper::new();
        // A wall-clock-like stamp (2023) while CLOCK_MONOTONIC reads 100 s since boot.
        let wall = 1_700_000_000_000_000_000;
        assert_eq!(m.map(wall, true, 100_000_000_000), 100_000_000_000);
        assert!(matches!(m.mapping(), ClockMapping::Offset { .. }));
    }

    #[test]
    fn offset_is_the_smallest_latency_over_the_first_frames_then_locked() {
        let mut m = ClockMapper::new();
        let period = 33_333_333u64;
        let base_driver = 1_000_000u64; // a driver clock that started near 0
        let base_mono = 50_000_000_000u64;
        // Latencies 5 ms, then 2 ms on frame 3 (the minimum), others 4 ms.
        let latency = |k: u64| match k {
            0 => 5_000_000,
            3 => 2_000_000,
            _ => 4_000_000,
        };
        let mut last = 0;
        for k in 0..u64::from(OFFSET_ESTIMATION_FRAMES) {
            let d = base_driver + k * period;
            last = m.map(d, false, base_mono + k * period + latency(k));
        }
        let want = base_mono + 2_000_000 - base_driver;
        assert_eq!(
            m.mapping(),
            ClockMapping::Offset {
                offset_ns: i128::from(want),
                frames: OFFSET_ESTIMATION_FRAMES,
                locked: true
            }
        );
        assert_eq!(
            last,
            (u64::from(OFFSET_ESTIMATION_FRAMES) - 1) * period + base_mono + 2_000_000
        );
        // Locked: an even smaller latency later does not move the offset.
        let d = base_driver + 100 * period;
        assert_eq!(m.map(d, false, base_mono + 100 * period), d + want);
    }

    #[test]
    fn sequences_unwrap_from_zero_and_show_gaps() {
        let mut s = SequenceUnwrapper::new();
        assert_eq!(s.next(7), 0);
        assert_eq!(s.next(8), 1);
        assert_eq!(s.next(11), 4, "frames 9 and 10 were dropped");
        let mut s = SequenceUnwrapper::new();
        assert_eq!(s.next(u32::MAX - 1), 0);
        assert_eq!(s.next(u32::MAX), 1);
        assert_eq!(s.next(0), 2, "wraps");
        assert_eq!(s.next(2), 4);
        assert_eq!(s.next(2), 5, "a repeated number still advances");
        assert_eq!(s.next(0), 6, "a backward jump counts as one frame");
    }

    #[test]
    fn trigger_offset_is_measured_from_the_nearest_common_trigger() {
        let s = TriggerSchedule {
            period_ns: 10_000_000,
            offset_ns: 0,
            start_ns: 1_000_000_000,
        };
        assert_eq!(measured_trigger_offset_ns(&s, 1_000_000_000), 0);
        assert_eq!(measured_trigger_offset_ns(&s, 1_030_250_000), 250_000);
        assert_eq!(measured_trigger_offset_ns(&s, 1_029_750_000), -250_000);
        assert_eq!(measured_trigger_offset_ns(&s, 1_005_000_000), 5_000_000);
        assert_eq!(measured_trigger_offset_ns(&s, 1_005_000_001), -4_999_999);
        // Before the schedule's start, too.
        assert_eq!(measured_trigger_offset_ns(&s, 999_000_000), -1_000_000);
        // A camera placed exactly on its own schedule offset reports that offset.
        let delayed = TriggerSchedule {
            offset_ns: 3_000_000,
            ..s
        };
        assert_eq!(
            measured_trigger_offset_ns(&delayed, delayed.exposure_mid_ns(7)),
            3_000_000
        );
        let none = TriggerSchedule { period_ns: 0, ..s };
        assert_eq!(measured_trigger_offset_ns(&none, 123), 0);
    }
}

//! A camera's own clock → CLOCK_MONOTONIC. A GenICam camera stamps each frame with its
//! free-running tick counter (GigE Vision: `GevTimestampTickFrequency` ticks since power
//! on; Aravis hands it over in ns), which neither starts at our zero nor runs at exactly
//! our rate. Every frame gives one pair (camera stamp, arrival on our clock); arrival =
//! camera stamp + offset + transport delay, the delay never below its minimum. So, as an
//! NTP client does with its exchanges, the mapping is fitted through the *least-delayed*
//! pairs: the frames are cut into blocks of [`BLOCK_FRAMES`], each block keeps its
//! least-delayed pair, and a least-squares line through the last [`BLOCKS`] of those gives
//! offset and drift (two blocks at least; before that, the smallest delay so far as a
//! fixed offset, as the V4L2 path does). The mapped stamps are late by the minimum
//! transport delay, which a camera without a latchable clock cannot reveal, but their
//! spacing is the camera's and the camera's drift no longer accumulates.
//!
//! A camera stamp that goes backwards or lands more than [`JUMP_NS`] from the prediction
//! (a camera that restarted, a clock reset) restarts the estimate and is counted.

use arrayvec::ArrayVec;

/// Frames per block of the minimum-delay filter (0.16 s at 100 Hz).
pub const BLOCK_FRAMES: u32 = 16;
/// Blocks the fit spans (about 5 s at 100 Hz).
pub const BLOCKS: usize = 32;
/// A stamp this far from the prediction is a clock jump, ns.
pub const JUMP_NS: i128 = 1_000_000_000;

#[derive(Debug, Clone, Copy)]
struct Pair {
    camera_ns: u64,
    delay_ns: i128,
}

/// The estimate in use (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClockFit {
    /// `monotonic − camera` at `reference_ns` of the camera's clock, ns.
    pub offset_ns: i128,
    /// Drift of the camera's clock against ours, parts per million (positive: ours runs
    /// faster).
    pub drift_ppm: f64,
    /// The camera instant the offset is given at.
    pub reference_ns: u64,
    /// RMS of the least-delayed pairs about the line, ns: how well it holds.
    pub residual_ns: f64,
    /// Blocks in the fit (0: the offset alone, not yet a line).
    pub blocks: usize,
}

/// The mapping's state (see the module docs).
#[derive(Debug, Clone)]
pub struct CameraClock {
    minima: ArrayVec<Pair, BLOCKS>,
    block: Option<Pair>,
    in_block: u32,
    fit: Option<ClockFit>,
    last_camera_ns: Option<u64>,
    jumps: u64,
}

impl Default for CameraClock {
    fn default() -> Self {
        Self::new()
    }
}

impl CameraClock {
    /// No frame seen yet.
    pub const fn new() -> Self {
        CameraClock {
            minima: ArrayVec::new_const(),
            block: None,
            in_block: 0,
            fit: None,
            last_camera_ns: None,
            jumps: 0,
        }
    }

    /// The estimate in use; `None` before the first frame.
    pub fn fit(&self) -> Option<ClockFit> {
        self.fit
    }

    /// Clock jumps seen (each restarted the estimate).
    pub fn jumps(&self) -> u64 {
        self.jumps
    }

    /// Takes one frame's camera stamp and its arrival on CLOCK_MONOTONIC; returns the
    /// camera stamp on CLOCK_MONOTONIC.
    pub fn map(&mut self, camera_ns: u64, arrival_ns: u64) -> u64 {
        let delay = i128::from(arrival_ns) - i128::from(camera_ns);
        if let (Some(last), Some(fit)) = (self.last_camera_ns, self.fit) {
            let predicted = apply(&fit, camera_ns);
            if camera_ns < last || (predicted - i128::from(arrival_ns)).abs() > JUMP_NS {
                self.jumps += 1;
                self.minima.clear();
                self.block = None;
                self.in_block = 0;
                self.fit = None;
            }
        }
        self.last_camera_ns = Some(camera_ns);
        let pair = Pair {
            camera_ns,
            delay_ns: delay,
        };
        if self.block.is_none_or(|b| delay < b.delay_ns) {
            self.block = Some(pair);
        }
        self.in_block += 1;
        if self.in_block >= BLOCK_FRAMES
            && let Some(b) = self.block.take()
        {
            if self.minima.is_full() {
                self.minima.remove(0);
            }
            self.minima.push(b);
            self.in_block = 0;
        }
        let fit = self.estimate(pair);
        self.fit = Some(fit);
        apply(&fit, camera_ns).clamp(0, i128::from(u64::MAX)) as u64
    }

    fn estimate(&self, latest: Pair) -> ClockFit {
        if self.minima.len() < 2 {
            // The smallest delay so far, as a fixed offset.
            let best = self
                .minima
                .iter()
                .chain(self.block.iter())
                .copied()
                .fold(latest, |a, b| if b.delay_ns < a.delay_ns { b } else { a });
            return ClockFit {
                offset_ns: best.delay_ns,
                drift_ppm: 0.0,
                reference_ns: best.camera_ns,
                residual_ns: 0.0,
                blocks: 0,
            };
        }
        let reference = self.minima[0];
        let n = self.minima.len() as f64;
        let xs = self
            .minima
            .iter()
            .map(|p| (p.camera_ns - reference.camera_ns) as f64);
        let ys = self
            .minima
            .iter()
            .map(|p| (p.delay_ns - reference.delay_ns) as f64);
        let (mx, my) = (xs.clone().sum::<f64>() / n, ys.clone().sum::<f64>() / n);
        let (mut sxx, mut sxy) = (0.0, 0.0);
        for (x, y) in xs.clone().zip(ys.clone()) {
            sxx += (x - mx) * (x - mx);
            sxy += (x - mx) * (y - my);
        }
        let slope = if sxx > 0.0 { sxy / sxx } else { 0.0 };
        let intercept = my - slope * mx;
        let residual = (xs
            .zip(ys)
            .map(|(x, y)| (y - intercept - slope * x).powi(2))
            .sum::<f64>()
            / n)
            .sqrt();
        ClockFit {
            offset_ns: reference.delay_ns + intercept.round() as i128,
            drift_ppm: slope * 1e6,
            reference_ns: reference.camera_ns,
            residual_ns: residual,
            blocks: self.minima.len(),
        }
    }
}

fn apply(fit: &ClockFit, camera_ns: u64) -> i128 {
    let dx = (i128::from(camera_ns) - i128::from(fit.reference_ns)) as f64;
    i128::from(camera_ns) + fit.offset_ns + (dx * fit.drift_ppm * 1e-6).round() as i128
}

#[cfg(test)]
mod tests {
    use super::*;
    use ocellus_testkit::rng::Rng;

    #[test]
    fn offset_and_drift_are_found_through_the_delay_noise() {
        // A camera clock 40 ppm slow and 3.2 s behind ours; delays of 300 µs plus up to
        // 2 ms of exponential-ish noise; 100 Hz for 20 s.
        let mut rng = Rng::xorshift64_star(7);
        let mut clock = CameraClock::new();
        let (offset, drift) = (3_200_000_000i128, 40e-6);
        let mut worst_late = 0i128;
        for k in 0..2000u64 {
            let camera = 5_000_000_000u64 + k * 10_000_000;
            let truth = i128::from(camera) + offset + (camera as f64 * drift) as i128;
            let noise = (-(1.0 - rng.uniform()).ln() * 300_000.0).min(2e6) as i128;
            let arrival = truth + 300_000 + noise;
            let mapped = i128::from(clock.map(camera, arrival as u64));
            if k >= 400 {
                // Late by the minimum delay (300 µs) and by what a block's least delay
                // exceeds it (16 draws of a 300 µs exponential: ~19 µs on average).
                worst_late = worst_late.max((mapped - truth - 300_000).abs());
            }
        }
        let fit = clock.fit().unwrap();
        // Without the drift the error would grow to 800 µs over the 20 s.
        assert!(worst_late < 60_000, "mapped stamps off by {worst_late} ns");
        assert!((fit.drift_ppm - 40.0).abs() < 2.0, "{fit:?}");
        assert_eq!(fit.blocks, BLOCKS);
        assert_eq!(clock.jumps(), 0);
    }

    #[test]
    fn a_camera_restart_restarts_the_estimate() {
        let mut clock = CameraClock::new();
        for k in 0..100u64 {
            clock.map(
                10_000_000_000 + k * 10_000_000,
                20_000_000_000 + k * 10_000_000,
            );
        }
        // The camera power-cycled: its clock starts again near zero.
        let t = clock.map(1_000_000, 21_000_000_000);
        assert_eq!(t, 21_000_000_000);
        assert_eq!(clock.jumps(), 1);
        let t = clock.map(11_000_000, 21_010_000_000);
        assert_eq!(t, 21_010_000_000);
    }
}

/// A camera's frame ids → our 64-bit frame sequence. GigE Vision 1.x block ids are 16
/// bits and skip 0 (…, 65534, 65535, 1, 2, …); GigE Vision 2 and USB3 Vision ids are 64
/// bits. A gap is frames the camera sent that never arrived whole.
#[derive(Debug, Clone, Copy, Default)]
pub struct FrameIds {
    last: Option<(u64, u64)>,
}

impl FrameIds {
    /// Counts from the next frame.
    pub const fn new() -> Self {
        FrameIds { last: None }
    }

    /// The sequence number of the frame with camera id `id`. A repeated or backward id
    /// (a camera restart) advances by one.
    pub fn next(&mut self, id: u64) -> u64 {
        let seq = match self.last {
            None => 0,
            Some((prev_id, prev)) => {
                let step = if prev_id <= 0xFFFF && id <= 0xFFFF {
                    // 16-bit ids: forward modulo 65535 (0 is never used).
                    let (p, i) = (prev_id.max(1), id.max(1));
                    (i + 0xFFFF - p) % 0xFFFF
                } else {
                    id.wrapping_sub(prev_id)
                };
                // A step of 0 or beyond half the range is a restart, not lost frames.
                let limit = if prev_id <= 0xFFFF && id <= 0xFFFF {
                    0x7FFF
                } else {
                    u64::MAX / 2
                };
                prev + if step == 0 || step > limit { 1 } else { step }
            }
        };
        self.last = Some((id, seq));
        seq
    }
}

#[cfg(test)]
mod frame_id_tests {
    use super::*;

    #[test]
    fn sixteen_bit_ids_wrap_past_zero_and_gaps_count() {
        let mut ids = FrameIds::new();
        let got: Vec<u64> = [65533, 65534, 65535, 1, 2, 5, 6]
            .into_iter()
            .map(|i| ids.next(i))
            .collect();
        assert_eq!(got, [0, 1, 2, 3, 4, 7, 8]);
        // A restart (ids back to 1) advances by one.
        assert_eq!(ids.next(1), 9);
        let mut wide = FrameIds::new();
        assert_eq!(wide.next(70_000), 0);
        assert_eq!(wide.next(70_003), 3);
    }
}

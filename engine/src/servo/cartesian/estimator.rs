//! Target position and velocity from its recent vision samples: a least-squares line
//! per axis over the last [`WINDOW`] samples (a finite difference that averages the
//! noise). The slope is the velocity; the position is the line at the newest sample.
//!
//! With σ = 0.2 mm per sample at 100 Hz, ten samples give σ_v ≈ 2 mm/s (a two-point
//! difference would give 28 mm/s). The line's lag on a curved path is second order: on a
//! 0.1 m circle of 10 s it is ~30 µm at the newest sample.
//!
//! A non-finite sample is not fitted: it is passed on as it is, so the watchdog counts and
//! refuses it, and the window restarts. A gap longer than [`MAX_GAP_NS`] restarts it too
//! (an old velocity would be a guess). Fixed capacity: nothing allocated per sample.

use nalgebra::Vector3;
use ocellus_control::watchdog::RawMeasurement;

/// Samples fitted: 10 (90 ms at 100 Hz).
pub const WINDOW: usize = 10;
/// Fewest samples for a velocity (fewer: no measurement yet).
pub const MIN_SAMPLES: usize = 3;
/// A gap between samples longer than this restarts the window, ns (100 ms).
pub const MAX_GAP_NS: u64 = 100_000_000;

/// The windowed line fit (see the module docs).
#[derive(Debug, Clone)]
pub struct TargetEstimator {
    stamps: [u64; WINDOW],
    positions: [Vector3<f64>; WINDOW],
    /// Index of the oldest sample.
    head: usize,
    len: usize,
    /// A non-finite sample waiting to be handed to the watchdog.
    bad: Option<RawMeasurement>,
}

impl Default for TargetEstimator {
    fn default() -> Self {
        TargetEstimator {
            stamps: [0; WINDOW],
            positions: [Vector3::zeros(); WINDOW],
            head: 0,
            len: 0,
            bad: None,
        }
    }
}

impl TargetEstimator {
    /// An empty estimator.
    pub fn new() -> Self {
        Self::default()
    }

    /// Forgets every sample.
    pub fn reset(&mut self) {
        self.len = 0;
        self.head = 0;
        self.bad = None;
    }

    fn newest_stamp(&self) -> Option<u64> {
        (self.len > 0).then(|| self.stamps[(self.head + self.len - 1) % WINDOW])
    }

    /// Adds a sample (exposure stamp, world position). A stamp not newer than the newest
    /// is ignored (the same message seen twice).
    pub fn push(&mut self, stamp_ns: u64, position_m: Vector3<f64>) {
        if !position_m.iter().all(|v| v.is_finite()) {
            self.reset();
            self.bad = Some(RawMeasurement {
                stamp_ns,
                position_m,
                velocity_m_s: Vector3::zeros(),
                yaw_rad: 0.0,
            });
            return;
        }
        self.bad = None;
        if let Some(newest) = self.newest_stamp() {
            if stamp_ns <= newest {
                return;
            }
            if stamp_ns - newest > MAX_GAP_NS {
                self.reset();
            }
        }
        let slot = if self.len == WINDOW {
            let s = self.head;
            self.head = (self.head + 1) % WINDOW;
            s
        } else {
            self.len += 1;
            (self.head + self.len - 1) % WINDOW
        };
        self.stamps[slot] = stamp_ns;
        self.positions[slot] = position_m;
    }

    /// The estimate at the newest sample, for the watchdog to judge; `None` before
    /// [`MIN_SAMPLES`] samples.
    pub fn estimate(&self) -> Option<RawMeasurement> {
        if let Some(bad) = self.bad {
            return Some(bad);
        }
        if self.len < MIN_SAMPLES {
            return None;
        }
        let newest = self.newest_stamp()?;
        // Times relative to the newest sample, s (small numbers: well conditioned).
        let t = |i: usize| -((newest - self.stamps[(self.head + i) % WINDOW]) as f64) * 1e-9;
        let n = self.len as f64;
        let t_mean = (0..self.len).map(t).sum::<f64>() / n;
        let p_mean = (0..self.len)
            .map(|i| self.positions[(self.head + i) % WINDOW])
            .sum::<Vector3<f64>>()
            / n;
        let mut stt = 0.0;
        let mut stp = Vector3::zeros();
        for i in 0..self.len {
            let dt = t(i) - t_mean;
            stt += dt * dt;
            stp += (self.positions[(self.head + i) % WINDOW] - p_mean) * dt;
        }
        let velocity = if stt > 0.0 {
            stp / stt
        } else {
            Vector3::zeros()
        };
        Some(RawMeasurement {
            stamp_ns: newest,
            // The line at t = 0 (the newest sample).
            position_m: p_mean - velocity * t_mean,
            velocity_m_s: velocity,
            yaw_rad: 0.0,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn constant_velocity_is_exact_and_needs_three_samples() {
        let mut e = TargetEstimator::new();
        let v = Vector3::new(0.1, -0.05, 0.02);
        let p0 = Vector3::new(0.0, 0.0, 1.0);
        for k in 0..2u64 {
            e.push(k * 10 * MS, p0 + v * (k as f64 * 0.01));
        }
        assert!(e.estimate().is_none());
        for k in 2..25u64 {
            e.push(k * 10 * MS, p0 + v * (k as f64 * 0.01));
        }
        let m = e.estimate().unwrap();
        assert_eq!(m.stamp_ns, 240 * MS);
        assert!((m.velocity_m_s - v).norm() < 1e-9);
        assert!((m.position_m - (p0 + v * 0.24)).norm() < 1e-12);
    }

    #[test]
    fn noise_is_averaged() {
        // ±0.2 mm alternating noise on a still target: a two-point difference would give
        // 40 mm/s; the fitted line gives a few.
        let mut e = TargetEstimator::new();
        for k in 0..WINDOW as u64 {
            let s = if k % 2 == 0 { 2e-4 } else { -2e-4 };
            e.push(k * 10 * MS, Vector3::new(s, 0.0, 1.0));
        }
        let m = e.estimate().unwrap();
        assert!(m.velocity_m_s.norm() < 5e-3, "{}", m.velocity_m_s);
        assert!(m.position_m.x.abs() < 2e-4);
    }

    #[test]
    fn nan_is_passed_on_and_gaps_and_repeats_restart_or_are_ignored() {
        let mut e = TargetEstimator::new();
        for k in 0..5u64 {
            e.push(k * 10 * MS, Vector3::new(k as f64 * 1e-3, 0.0, 1.0));
        }
        // The same stamp again changes nothing.
        e.push(40 * MS, Vector3::new(9.0, 9.0, 9.0));
        assert!((e.estimate().unwrap().position_m.x - 4e-3).abs() < 1e-12);
        e.push(50 * MS, Vector3::new(f64::NAN, 0.0, 1.0));
        let m = e.estimate().unwrap();
        assert!(m.position_m.x.is_nan() && m.stamp_ns == 50 * MS);
        // Good samples again: the window starts over.
        e.push(60 * MS, Vector3::new(0.0, 0.0, 1.0));
        assert!(e.estimate().is_none());
        e.push(70 * MS, Vector3::new(0.0, 0.0, 1.0));
        e.push(80 * MS, Vector3::new(0.0, 0.0, 1.0));
        assert!(e.estimate().is_some());
        // A 200 ms gap: the old velocity is not trusted.
        e.push(280 * MS, Vector3::new(0.0, 0.0, 1.0));
        assert!(e.estimate().is_none());
    }
}

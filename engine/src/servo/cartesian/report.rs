//! The experiment's figures from its time series: tracking error against the sim
//! world's truth, settling, steady state, the vision-measured error, and the SVG plot.
//!
//! Definitions (also in `docs/SERVO.md`):
//! - **tracking error** `|tip − target|` of the world's truth, both from the same world
//!   state (the instant the loop tick read it);
//! - **RMS tracking error**: over the samples at or after the settling window
//!   (`settle_window_s` from the loop's start, the same for both modes);
//! - **steady-state error**: mean tracking error over the last [`STEADY_STATE_S`];
//! - **settling time**: the first time from which the tracking error stays within the
//!   band (`settle_band_mm`) to the end of the run; `None` if it never does.

use nalgebra::Vector3;
use serde::Serialize;

use crate::servo::plot::{Figure, Line, Panel};

/// The steady-state window at the end of a run, s.
pub const STEADY_STATE_S: f64 = 2.0;

/// One loop tick's record.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sample {
    /// Seconds since the loop started.
    pub t_s: f64,
    /// True target, world, m (NaN before the world was heard).
    pub target_m: Vector3<f64>,
    /// True tip, world, m.
    pub tip_m: Vector3<f64>,
    /// Vision-measured `|target − tip|`, m (NaN when either was not measured).
    pub vision_error_m: f64,
    /// Whether the controller held (watchdog) this tick.
    pub held: bool,
}

impl Sample {
    /// The true tracking error, m.
    pub fn error_m(&self) -> f64 {
        (self.tip_m - self.target_m).norm()
    }
}

/// Error statistics, mm.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct ErrorStats {
    /// RMS.
    pub rms_mm: f64,
    /// Mean.
    pub mean_mm: f64,
    /// 95th percentile.
    pub p95_mm: f64,
    /// Largest.
    pub max_mm: f64,
    /// Samples.
    pub samples: usize,
}

impl ErrorStats {
    /// Statistics of the finite values in `errors_m`.
    pub fn of(errors_m: impl Iterator<Item = f64>) -> Self {
        let mut acc = StatsAccumulator::new();
        for e in errors_m {
            acc.push(e);
        }
        acc.stats()
    }
}

/// [`ErrorStats`] accumulated one value at a time in constant memory (a run of any
/// length): exact RMS, mean and maximum; the 95th percentile from a histogram of 0.1 µm
/// bins to 3 significant digits (within 0.1 %).
#[derive(Debug, Clone)]
pub struct StatsAccumulator {
    n: usize,
    sum_mm: f64,
    sum_sq_mm2: f64,
    max_mm: f64,
    /// Errors in 0.1 µm.
    histogram: hdrhistogram::Histogram<u64>,
}

/// Largest error the percentile histogram holds: 100 m in 0.1 µm (larger ones saturate;
/// the maximum stays exact).
const HISTOGRAM_MAX: u64 = 1_000_000_000;

impl Default for StatsAccumulator {
    fn default() -> Self {
        Self::new()
    }
}

impl StatsAccumulator {
    /// An empty accumulator.
    pub fn new() -> Self {
        StatsAccumulator {
            n: 0,
            sum_mm: 0.0,
            sum_sq_mm2: 0.0,
            max_mm: 0.0,
            #[allow(clippy::expect_used)] // constant, valid bounds
            histogram: hdrhistogram::Histogram::new_with_bounds(1, HISTOGRAM_MAX, 3)
                .expect("valid histogram bounds"),
        }
    }

    /// Adds one error, m; a non-finite one is ignored.
    pub fn push(&mut self, error_m: f64) {
        if !error_m.is_finite() {
            return;
        }
        let e = error_m.abs() * 1e3;
        self.n += 1;
        self.sum_mm += e;
        self.sum_sq_mm2 += e * e;
        self.max_mm = self.max_mm.max(e);
        let bins = ((e * 1e4).round() as u64).clamp(1, HISTOGRAM_MAX);
        self.histogram.saturating_record(bins);
    }

    /// The statistics so far.
    pub fn stats(&self) -> ErrorStats {
        if self.n == 0 {
            return ErrorStats::default();
        }
        let n = self.n as f64;
        ErrorStats {
            rms_mm: (self.sum_sq_mm2 / n).sqrt(),
            mean_mm: self.sum_mm / n,
            p95_mm: (self.histogram.value_at_quantile(0.95) as f64 * 1e-4).min(self.max_mm),
            max_mm: self.max_mm,
            samples: self.n,
        }
    }
}

/// The [`TrackingFigures`] of a run, accumulated tick by tick in constant memory, so a
/// loop of any length (a live run's servo, the demo's) need not keep its samples.
#[derive(Debug, Clone)]
pub struct FiguresAccumulator {
    settle_window_s: f64,
    settle_band_m: f64,
    after: StatsAccumulator,
    vision_after: StatsAccumulator,
    /// The valid samples of the last [`STEADY_STATE_S`]: (t, error m).
    recent: std::collections::VecDeque<(f64, f64)>,
    /// Start of the current within-band stretch (the settling time if the run ends in it).
    settled_since: Option<f64>,
    /// The newest valid sample's time.
    last_t_s: f64,
    /// The true target of the last sample that had one.
    last_target_m: Option<Vector3<f64>>,
    /// Path length of the true target so far, m.
    target_travel_m: f64,
}

impl FiguresAccumulator {
    /// For the settling window and band of [`figures`].
    pub fn new(settle_window_s: f64, settle_band_m: f64) -> Self {
        FiguresAccumulator {
            settle_window_s,
            settle_band_m,
            after: StatsAccumulator::new(),
            vision_after: StatsAccumulator::new(),
            // 2 s at the 50 Hz loop, with room: allocated once.
            recent: std::collections::VecDeque::with_capacity(256),
            settled_since: None,
            last_t_s: f64::NAN,
            last_target_m: None,
            target_travel_m: 0.0,
        }
    }

    /// Adds one tick's sample.
    pub fn push(&mut self, s: &Sample) {
        if s.target_m.iter().all(|v| v.is_finite()) {
            if let Some(last) = self.last_target_m {
                self.target_travel_m += (s.target_m - last).norm();
            }
            self.last_target_m = Some(s.target_m);
        }
        // The vision-measured error needs no truth (a live rig has none).
        if s.t_s >= self.settle_window_s {
            self.vision_after.push(s.vision_error_m);
        }
        let e = s.error_m();
        if !e.is_finite() {
            return;
        }
        if s.t_s >= self.settle_window_s {
            self.after.push(e);
        }
        if e > self.settle_band_m {
            self.settled_since = None;
        } else if self.settled_since.is_none() {
            self.settled_since = Some(s.t_s);
        }
        self.last_t_s = if self.last_t_s.is_nan() {
            s.t_s
        } else {
            self.last_t_s.max(s.t_s)
        };
        self.recent.push_back((s.t_s, e));
        while self
            .recent
            .front()
            .is_some_and(|(t, _)| *t < self.last_t_s - STEADY_STATE_S)
        {
            self.recent.pop_front();
        }
    }

    /// The figures so far.
    pub fn figures(&self) -> TrackingFigures {
        let steady = ErrorStats::of(self.recent.iter().map(|(_, e)| *e));
        TrackingFigures {
            after_window: self.after.stats(),
            steady_state_error_mm: steady.mean_mm,
            settling_time_s: self.settled_since,
            vision_after_window: self.vision_after.stats(),
            target_travel_mm: self.target_travel_m * 1e3,
        }
    }
}

/// The tracking figures of a run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrackingFigures {
    /// True tracking error after the settling window.
    pub after_window: ErrorStats,
    /// Mean true tracking error over the last [`STEADY_STATE_S`], mm.
    pub steady_state_error_mm: f64,
    /// Settling time, s (see the module docs).
    pub settling_time_s: Option<f64>,
    /// Vision-measured error after the settling window.
    pub vision_after_window: ErrorStats,
    /// Path length of the true target over the whole loop, mm (0: it stood still, or
    /// there is no truth).
    pub target_travel_mm: f64,
}

/// Computes the figures (see the module docs for the definitions).
pub fn figures(samples: &[Sample], settle_window_s: f64, settle_band_m: f64) -> TrackingFigures {
    let mut acc = FiguresAccumulator::new(settle_window_s, settle_band_m);
    for s in samples {
        acc.push(s);
    }
    acc.figures()
}

/// The plot: target and tip x and y (world, mm) and the error magnitudes against time.
pub fn figure(title: &str, samples: &[Sample]) -> Figure {
    let series = |f: &dyn Fn(&Sample) -> f64| -> Vec<(f64, f64)> {
        samples.iter().map(|s| (s.t_s, f(s))).collect()
    };
    let axis = |k: usize, name: &str| Panel {
        title: String::new(),
        y_label: format!("{name} (world)"),
        y_unit: "mm".into(),
        lines: vec![
            Line::new("target (truth)", series(&|s| s.target_m[k] * 1e3)),
            Line::new("tip (truth)", series(&|s| s.tip_m[k] * 1e3)),
        ],
    };
    Figure {
        title: title.to_owned(),
        x_label: "time".into(),
        x_unit: "s".into(),
        panels: vec![
            axis(0, "x"),
            axis(1, "y"),
            Panel {
                title: String::new(),
                y_label: "|tip − target|".into(),
                y_unit: "mm".into(),
                lines: vec![
                    Line::new("truth", series(&|s| s.error_m() * 1e3)),
                    Line::new("vision", series(&|s| s.vision_error_m * 1e3)),
                ],
            },
        ],
    }
}

/// The paths seen from above: target and tip, world y against world x, mm.
pub fn paths_figure(title: &str, samples: &[Sample]) -> Figure {
    let path = |f: &dyn Fn(&Sample) -> Vector3<f64>| -> Vec<(f64, f64)> {
        samples
            .iter()
            .map(|s| {
                let p = f(s);
                (p.x * 1e3, p.y * 1e3)
            })
            .collect()
    };
    Figure {
        title: title.to_owned(),
        x_label: "x (world)".into(),
        x_unit: "mm".into(),
        panels: vec![Panel {
            title: "paths seen from above".into(),
            y_label: "y (world)".into(),
            y_unit: "mm".into(),
            lines: vec![
                Line::new("target (truth)", path(&|s| s.target_m)),
                Line::new("tip (truth)", path(&|s| s.tip_m)),
            ],
        }],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(t_s: f64, err_m: f64) -> Sample {
        Sample {
            t_s,
            target_m: Vector3::new(0.0, 0.0, 1.0),
            tip_m: Vector3::new(err_m, 0.0, 1.0),
            vision_error_m: err_m + 1e-4,
            held: false,
        }
    }

    #[test]
    fn hand_computed_figures() {
        // 10 s at 1 Hz: error 10 mm for t < 3, then 3 mm at t = 3, then 0.5 mm; a 2 mm
        // blip at t = 5.
        let s: Vec<Sample> = (0..=10)
            .map(|i| {
                let t = i as f64;
                let e = match i {
                    0..=2 => 0.010,
                    3 => 0.003,
                    5 => 0.002,
                    _ => 0.0005,
                };
                sample(t, e)
            })
            .collect();
        let f = figures(&s, 4.0, 0.001);
        assert_eq!(f.settling_time_s, Some(6.0));
        // After t ≥ 4: 4 → 0.5, 5 → 2, 6..10 → 0.5 (7 samples).
        assert_eq!(f.after_window.samples, 7);
        let rms = ((6.0 * 0.25 + 4.0) / 7.0f64).sqrt();
        assert!((f.after_window.rms_mm - rms).abs() < 1e-9);
        assert!((f.after_window.max_mm - 2.0).abs() < 1e-9);
        // Last 2 s: t = 8, 9, 10.
        assert!((f.steady_state_error_mm - 0.5).abs() < 1e-9);
        assert!((f.vision_after_window.mean_mm - (f.after_window.mean_mm + 0.1)).abs() < 1e-9);
    }

    #[test]
    fn never_settling_and_gaps() {
        let mut s: Vec<Sample> = (0..10).map(|i| sample(i as f64, 0.004)).collect();
        s[3].target_m.x = f64::NAN;
        let f = figures(&s, 0.0, 0.001);
        assert_eq!(f.settling_time_s, None);
        assert_eq!(f.after_window.samples, 9);
        assert!((f.after_window.rms_mm - 4.0).abs() < 1e-9);
        let e = ErrorStats::of([f64::NAN].into_iter());
        assert_eq!(e.samples, 0);
        let svg = figure("t", &s).to_svg();
        assert!(svg.contains("target (truth)") && svg.contains("vision"));
        let paths = paths_figure("p", &s).to_svg();
        assert!(paths.contains("x (world) [mm]") && paths.contains("tip (truth)"));
    }
}

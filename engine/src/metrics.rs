//! Latency metrics: per-stage HdrHistograms, corrected for coordinated omission at the
//! frame period, and the figures reported in status lines, exit tables and summaries.
//!
//! Every stage stamp is recorded as `stamp − exposure` (µs). When the pipeline stalls,
//! the frames that would have been measured during the stall are missing from a plain
//! histogram; `record_correct` back-fills them at the frame period (HdrHistogram's
//! coordinated-omission correction), so p99 reflects what a consumer polling at the frame
//! rate would have seen.
//!
//! Beside each corrected histogram a plain one counts the *stalls*: frame sets whose
//! interval exceeded its own median by more than the stall threshold (one frame period
//! by default). A stall is one event however long it lasted, which the back-filled
//! histogram cannot say.

use hdrhistogram::Histogram;
use serde::Serialize;

use crate::wire::StageStamps;

/// Highest latency tracked, µs (10 s); larger values are clamped and counted.
pub const MAX_LATENCY_US: u64 = 10_000_000;

/// The stage intervals Ocellus reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Interval {
    /// Mid-exposure → the capture process published the frame.
    ExposureToPublished,
    /// Mid-exposure → the fusion stage had the whole frame set.
    ExposureToReceived,
    /// Received → detection done.
    ReceivedToDetected,
    /// Received → triangulation done.
    ReceivedToTriangulated,
    /// Received → tracks published.
    ReceivedToTracks,
    /// Mid-exposure → tracks published (the end-to-end figure).
    ExposureToTracks,
}

impl Interval {
    /// All intervals, in report order.
    pub const ALL: [Interval; 6] = [
        Interval::ExposureToPublished,
        Interval::ExposureToReceived,
        Interval::ReceivedToDetected,
        Interval::ReceivedToTriangulated,
        Interval::ReceivedToTracks,
        Interval::ExposureToTracks,
    ];

    /// The name used in summaries (`exposure_to_tracks`, …).
    pub fn name(self) -> &'static str {
        match self {
            Interval::ExposureToPublished => "exposure_to_published",
            Interval::ExposureToReceived => "exposure_to_received",
            Interval::ReceivedToDetected => "received_to_detected",
            Interval::ReceivedToTriangulated => "received_to_triangulated",
            Interval::ReceivedToTracks => "received_to_tracks",
            Interval::ExposureToTracks => "exposure_to_tracks",
        }
    }

    fn of(self, s: &StageStamps) -> u64 {
        let d = |a: u64, b: u64| a.saturating_sub(b);
        match self {
            Interval::ExposureToPublished => d(s.published_ns, s.exposure_ns),
            Interval::ExposureToReceived => d(s.received_ns, s.exposure_ns),
            Interval::ReceivedToDetected => d(s.detected_ns, s.received_ns),
            Interval::ReceivedToTriangulated => d(s.triangulated_ns, s.received_ns),
            Interval::ReceivedToTracks => d(s.sent_ns, s.received_ns),
            Interval::ExposureToTracks => d(s.sent_ns, s.exposure_ns),
        }
    }
}

/// Percentiles of one interval, µs.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct Percentiles {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// 99.9th percentile.
    pub p999: f64,
    /// Maximum.
    pub max: f64,
    /// Samples recorded (including coordinated-omission back-fill).
    pub count: u64,
    /// Frame sets (measured, not back-filled) more than [`LatencyMetrics`]'s stall
    /// threshold above the median; only for the stage intervals.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub stalls: Option<u64>,
}

impl Percentiles {
    /// The percentiles of `h`, in its unit (all zero when it is empty).
    pub fn of(h: &Histogram<u64>) -> Self {
        if h.is_empty() {
            return Percentiles::default();
        }
        Percentiles {
            p50: h.value_at_quantile(0.5) as f64,
            p99: h.value_at_quantile(0.99) as f64,
            p999: h.value_at_quantile(0.999) as f64,
            max: h.max() as f64,
            count: h.len(),
            stalls: None,
        }
    }
}

/// One histogram per [`Interval`], corrected for coordinated omission, and one of the
/// measured samples only (for the stall count).
#[derive(Debug, Clone)]
pub struct LatencyMetrics {
    hists: Vec<Histogram<u64>>,
    raw: Vec<Histogram<u64>>,
    period_us: u64,
    stall_us: u64,
}

impl LatencyMetrics {
    /// Histograms (3 significant digits, 1 µs … 10 s) for a pipeline running at
    /// `period_ns` per frame set.
    /// `period_ns` per frame set; a stall is a frame set one period above the median.
    pub fn new(period_ns: u64) -> Result<Self, hdrhistogram::CreationError> {
        Self::with_stall_threshold(period_ns, period_ns)
    }

    /// As [`LatencyMetrics::new`], a stall being a frame set more than `stall_ns` above
    /// its interval's median.
    pub fn with_stall_threshold(
        period_ns: u64,
        stall_ns: u64,
    ) -> Result<Self, hdrhistogram::CreationError> {
        let make = || {
            Interval::ALL
                .iter()
                .map(|_| Histogram::new_with_bounds(1, MAX_LATENCY_US, 3))
                .collect::<Result<Vec<_>, _>>()
        };
        Ok(LatencyMetrics {
            hists: make()?,
            raw: make()?,
            period_us: (period_ns / 1000).max(1),
            stall_us: (stall_ns / 1000).max(1),
        })
    }

    /// The stall threshold above the median, µs.
    pub fn stall_threshold_us(&self) -> u64 {
        self.stall_us
    }

    /// Records one frame set's stamps.
    pub fn record(&mut self, stamps: &StageStamps) {
        for ((h, raw), iv) in self.hists.iter_mut().zip(&mut self.raw).zip(Interval::ALL) {
            let us = (iv.of(stamps) / 1000).clamp(1, MAX_LATENCY_US);
            // Cannot fail: the value is within the histograms' bounds.
            let _ = h.record_correct(us, self.period_us);
            let _ = raw.record(us);
        }
    }

    /// Percentiles of `interval`, with its stall count.
    pub fn percentiles(&self, interval: Interval) -> Percentiles {
        let idx = Interval::ALL
            .iter()
            .position(|&i| i == interval)
            .unwrap_or(0);
        let raw = &self.raw[idx];
        let stalls = if raw.is_empty() {
            0
        } else {
            let above = raw.value_at_quantile(0.5).saturating_add(self.stall_us);
            // Values within the histogram's precision of the bound count as equal to it.
            let from = raw.next_non_equivalent(above);
            if from > raw.max() {
                0
            } else {
                raw.count_between(from, raw.max())
            }
        };
        Percentiles {
            stalls: Some(stalls),
            ..Percentiles::of(&self.hists[idx])
        }
    }

    /// Clears every histogram (e.g. after warm-up).
    pub fn reset(&mut self) {
        self.hists.iter_mut().for_each(Histogram::reset);
        self.raw.iter_mut().for_each(Histogram::reset);
    }
}

/// Latency figures of the summary, µs.
#[derive(Debug, Clone, Serialize)]
pub struct LatencySummary {
    /// A stall (each interval's `stalls`) is a frame set more than this far above the
    /// interval's median, µs: one frame period.
    pub stall_threshold_us: u64,
    /// Mid-exposure → tracks published.
    pub exposure_to_tracks: Percentiles,
    /// Frame set complete at the fusion stage → tracks published.
    pub received_to_tracks: Percentiles,
    /// Mid-exposure → frame published by the capture process.
    pub exposure_to_published: Percentiles,
    /// Mid-exposure → frame set complete at the fusion stage.
    pub exposure_to_received: Percentiles,
    /// Frame set complete → 2-D detection done.
    pub received_to_detected: Percentiles,
    /// Frame set complete → triangulation done.
    pub received_to_triangulated: Percentiles,
    /// Per output (`[[outputs]]`) and vehicle (`[[vehicles]]`), `tracks_to_<name>`:
    /// tracks published → its last send of them returned (`crate::outputs`), and
    /// `exposure_to_<name>`: mid-exposure → the same send.
    #[serde(flatten)]
    pub outputs: std::collections::BTreeMap<String, Percentiles>,
}

impl LatencySummary {
    /// The figures of a run's histograms.
    pub fn from_metrics(m: &LatencyMetrics) -> Self {
        LatencySummary {
            stall_threshold_us: m.stall_threshold_us(),
            exposure_to_tracks: m.percentiles(Interval::ExposureToTracks),
            received_to_tracks: m.percentiles(Interval::ReceivedToTracks),
            exposure_to_published: m.percentiles(Interval::ExposureToPublished),
            exposure_to_received: m.percentiles(Interval::ExposureToReceived),
            received_to_detected: m.percentiles(Interval::ReceivedToDetected),
            received_to_triangulated: m.percentiles(Interval::ReceivedToTriangulated),
            outputs: Default::default(),
        }
    }

    /// With each output's `tracks_to_<name>` and `exposure_to_<name>` (name, figures).
    pub fn with_outputs<'a>(
        mut self,
        outputs: impl IntoIterator<Item = (&'a str, Percentiles, Percentiles)>,
    ) -> Self {
        for (name, tracks_to, exposure_to) in outputs {
            self.outputs.insert(format!("tracks_to_{name}"), tracks_to);
            self.outputs
                .insert(format!("exposure_to_{name}"), exposure_to);
        }
        self
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intervals_and_percentiles() {
        let mut m = LatencyMetrics::new(10_000_000).unwrap();
        for k in 0..1000u64 {
            let e = 1_000_000_000 + k * 10_000_000;
            m.record(&StageStamps {
                exposure_ns: e,
                published_ns: e + 1_000_000,
                received_ns: e + 1_200_000,
                detected_ns: e + 1_300_000,
                triangulated_ns: e + 1_400_000,
                tracked_ns: e + 1_450_000,
                sent_ns: e + 1_500_000 + (k % 10) * 10_000,
            });
        }
        let p = m.percentiles(Interval::ExposureToPublished);
        assert!((p.p50 - 1000.0).abs() <= 1.0 && p.count == 1000);
        let r = m.percentiles(Interval::ReceivedToTracks);
        assert!((r.p50 - 340.0).abs() <= 1.0, "{r:?}");
        assert!((r.max - 390.0).abs() <= 1.0);
    }

    #[test]
    fn a_stall_is_back_filled_at_the_frame_period() {
        let mut m = LatencyMetrics::new(10_000_000).unwrap();
        let mut s = StageStamps::default();
        for _ in 0..98 {
            s.sent_ns = 1_000_000; // 1 ms
            m.record(&s);
        }
        s.sent_ns = 100_000_000; // one 100 ms stall
        m.record(&s);
        let p = m.percentiles(Interval::ExposureToTracks);
        // The stall hides ~9 frame periods; they are counted, so p99 sees them.
        assert!(p.count >= 98 + 10, "{p:?}");
        assert!(p.p99 > 50_000.0, "{p:?}");
        // And it is one stall, not ten.
        assert_eq!(p.stalls, Some(1), "{p:?}");
    }

    #[test]
    fn stalls_are_counted_above_the_median_plus_the_threshold() {
        let mut m = LatencyMetrics::with_stall_threshold(10_000_000, 2_000_000).unwrap();
        let mut s = StageStamps::default();
        // 3 ms typical; 4.9 ms is within 2 ms of it, 5.2 and 9 ms are not.
        for (us, n) in [(3000u64, 200), (4900, 5), (5200, 3), (9000, 2)] {
            for _ in 0..n {
                s.sent_ns = us * 1000;
                m.record(&s);
            }
        }
        let p = m.percentiles(Interval::ExposureToTracks);
        assert_eq!(p.stalls, Some(5), "{p:?}");
        assert_eq!(m.stall_threshold_us(), 2000);
        m.reset();
        assert_eq!(m.percentiles(Interval::ExposureToTracks).stalls, Some(0));
    }
}

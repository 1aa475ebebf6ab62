//! [`SyntheticSource`]: a [`FrameSource`] that renders a [`SceneProvider`] with a
//! [`SyntheticRenderer`] on a [`TriggerSchedule`], with physically honest timing.
//!
//! # Timing
//!
//! Frame `k` is exposed from `m_k − E/2` to `m_k + E/2`, where `m_k =
//! schedule.exposure_mid_ns(k)` is its mid-exposure stamp (exactly on the schedule) and `E`
//! the exposure time (`RenderSettings::motion_blur.exposure_ns`). A real sensor then reads
//! out; the source models that with a readout latency `L`, so frame `k` is **ready** at
//! `r_k = m_k + E/2 + L`. [`next_frame`](FrameSource::next_frame) sleeps until `r_k` and
//! only then renders the scene at `m_k` into the caller's buffer, so a subscriber never
//! sees a frame before a real camera could have delivered it; rendering time adds to the
//! latency like a real camera's transfer time would.
//!
//! The first frame is the first trigger whose exposure has not started when the source is
//! first asked. Its `sequence` is 0; frame `k` has `sequence = k − k₀`.
//!
//! # Late frames
//!
//! When the caller comes for frame `k` more than [`late tolerance`](SyntheticSource::late_tolerance_ns)
//! (half a trigger period) after `r_k` (rendering or publishing fell behind), the frames
//! whose ready time is that far past are skipped: the source jumps to the first trigger
//! slot it can still deliver on time, counts the skipped slots in
//! [`SyntheticStats::late`], and the gap shows in `sequence`. A frame is never delivered
//! with a stamp other than its own slot's.

use ocellus_clock::{Clock, MonotonicClock};

use crate::source::{FrameInfo, FrameSource, SourceError, TriggerSchedule};
use crate::synthetic::{MarkerTruth, SceneProvider, SyntheticRenderer};
use crate::transport::FrameGeometry;

/// Counters of a [`SyntheticSource`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SyntheticStats {
    /// Frames delivered.
    pub frames: u64,
    /// Trigger slots skipped because the caller came too late for them.
    pub late: u64,
}

/// A synthetic camera on a trigger schedule (see the module docs for the timing).
#[derive(Debug)]
pub struct SyntheticSource<P: SceneProvider, C: Clock = MonotonicClock> {
    renderer: SyntheticRenderer,
    scene: P,
    schedule: TriggerSchedule,
    readout_latency_ns: u64,
    clock: C,
    geometry: FrameGeometry,
    first_index: Option<u64>,
    next_index: u64,
    stats: SyntheticStats,
    truth: Vec<MarkerTruth>,
}

impl<P: SceneProvider + Send> SyntheticSource<P, MonotonicClock> {
    /// A source on the machine's clock. `readout_latency_ns` is the time from the end of
    /// the exposure to the frame being ready.
    pub fn new(
        renderer: SyntheticRenderer,
        scene: P,
        schedule: TriggerSchedule,
        readout_latency_ns: u64,
    ) -> Result<Self, SourceError> {
        Self::with_clock(
            renderer,
            scene,
            schedule,
            readout_latency_ns,
            MonotonicClock,
        )
    }
}

impl<P: SceneProvider + Send, C: Clock> SyntheticSource<P, C> {
    /// A source paced by `clock` (a [`ManualClock`](ocellus_clock::ManualClock) in tests).
    pub fn with_clock(
        renderer: SyntheticRenderer,
        scene: P,
        schedule: TriggerSchedule,
        readout_latency_ns: u64,
        clock: C,
    ) -> Result<Self, SourceError> {
        let camera = renderer.camera().name().to_owned();
        if schedule.period_ns == 0 {
            return Err(SourceError::Device {
                camera,
                reason: "trigger period is 0".to_owned(),
            });
        }
        let (w, h) = renderer.camera().size();
        let geometry =
            FrameGeometry::new(w, h, renderer.format()).map_err(|e| SourceError::Device {
                camera: camera.clone(),
                reason: e.to_string(),
            })?;
        let truth = Vec::with_capacity(renderer.settings().max_markers);
        Ok(SyntheticSource {
            renderer,
            scene,
            schedule,
            readout_latency_ns,
            clock,
            geometry,
            first_index: None,
            next_index: 0,
            stats: SyntheticStats::default(),
            truth,
        })
    }

    /// The schedule.
    pub fn schedule(&self) -> TriggerSchedule {
        self.schedule
    }

    /// Exposure time, ns.
    pub fn exposure_ns(&self) -> u64 {
        self.renderer.settings().motion_blur.exposure_ns
    }

    /// How late past its ready time a frame may still be delivered: half a trigger period.
    pub fn late_tolerance_ns(&self) -> u64 {
        self.schedule.period_ns / 2
    }

    /// When frame `k` is ready: end of its exposure plus the readout latency.
    pub fn ready_ns(&self, k: u64) -> u64 {
        self.schedule
            .exposure_mid_ns(k)
            .saturating_add(self.exposure_ns() / 2)
            .saturating_add(self.readout_latency_ns)
    }

    /// Counters so far.
    pub fn stats(&self) -> SyntheticStats {
        self.stats
    }

    /// Ground truth of the last delivered frame, one entry per scene marker.
    pub fn truth(&self) -> &[MarkerTruth] {
        &self.truth
    }

    /// The clock (tests advance a [`ManualClock`](ocellus_clock::ManualClock) through it).
    pub fn clock(&self) -> &C {
        &self.clock
    }

    /// The first slot `k` whose ready time plus the tolerance is at or after `now`.
    fn first_deliverable(&self, now: u64) -> u64 {
        let lead = (self.exposure_ns() / 2)
            .saturating_add(self.readout_latency_ns)
            .saturating_add(self.late_tolerance_ns());
        self.schedule
            .next_index_at_or_after(now.saturating_sub(lead))
    }
}

impl<P: SceneProvider + Send, C: Clock + Send> FrameSource for SyntheticSource<P, C> {
    fn camera(&self) -> &str {
        self.renderer.camera().name()
    }

    fn geometry(&self) -> FrameGeometry {
        self.geometry
    }

    fn next_frame(&mut self, out: &mut [u8]) -> Result<Option<FrameInfo>, SourceError> {
        let needed = self.geometry.payload_len();
        if out.len() != needed {
            return Err(SourceError::BufferSize {
                camera: self.camera().to_owned(),
                expected: needed,
                got: out.len(),
            });
        }
        let now = self.clock.now_ns();
        let (first, mut k) = match self.first_index {
            Some(first) => (first, self.next_index),
            None => {
                // The first trigger whose exposure has not begun.
                let k0 = self
                    .schedule
                    .next_index_at_or_after(now.saturating_add(self.exposure_ns() / 2));
                self.first_index = Some(k0);
                (k0, k0)
            }
        };
        if now > self.ready_ns(k).saturating_add(self.late_tolerance_ns()) {
            let resume = self.first_deliverable(now).max(k + 1);
            self.stats.late += resume - k;
            tracing::debug!(
                camera = self.camera(),
                skipped = resume - k,
                "synthetic source fell behind; skipping trigger slots"
            );
            k = resume;
        }
        let ready = self.ready_ns(k);
        self.clock.sleep_until_ns(ready);
        let mid = self.schedule.exposure_mid_ns(k);
        self.renderer
            .render_into(&self.scene, mid, out, &mut self.truth)
            .map_err(|e| SourceError::Device {
                camera: self.renderer.camera().name().to_owned(),
                reason: e.to_string(),
            })?;
        self.next_index = k + 1;
        self.stats.frames += 1;
        Ok(Some(FrameInfo {
            sequence: k - first,
            exposure_mid_ns: mid,
            trigger_offset_ns: self.schedule.offset_ns,
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::{Colour, Marker, RenderSettings, TrajectoryScene, Visibility};
    use nalgebra::Point3;
    use ocellus_clock::ManualClock;
    use ocellus_triangulate::camera::CameraModel;

    fn camera() -> CameraModel {
        ocellus_testkit::rig::pinhole("syn", (64, 48), 60.0)
    }

    fn source(readout_ns: u64, now: u64) -> SyntheticSource<TrajectoryScene, ManualClock> {
        let settings = RenderSettings {
            noise_sigma: 0.0,
            ..RenderSettings::default()
        };
        let renderer = SyntheticRenderer::new(camera(), settings).unwrap();
        let scene = TrajectoryScene::new(vec![crate::synthetic::TrajectoryMarker {
            trajectory: crate::synthetic::Trajectory::Static {
                position_m: Point3::new(0.0, 0.0, 1.0),
            },
            radius_m: 0.05,
            colour: Colour::WHITE,
        }])
        .unwrap();
        let schedule = TriggerSchedule {
            period_ns: 10_000_000,
            offset_ns: 300_000,
            start_ns: 0,
        };
        SyntheticSource::with_clock(renderer, scene, schedule, readout_ns, ManualClock::new(now))
            .unwrap()
    }

    #[test]
    fn frames_are_stamped_on_the_schedule_and_delivered_after_readout() {
        // now = 1.0051 s: trigger 100's exposure (1.0003 s ± 0.5 ms) has begun, so the
        // first frame is trigger 101.
        let mut s = source(2_000_000, 1_000_100_000);
        let mut buf = vec![0u8; s.geometry().payload_len()];
        for i in 0..5u64 {
            let info = s.next_frame(&mut buf).unwrap().unwrap();
            assert_eq!(info.sequence, i);
            assert_eq!(info.exposure_mid_ns, (101 + i) * 10_000_000 + 300_000);
            assert_eq!(info.trigger_offset_ns, 300_000);
            // Delivered no earlier than exposure end + readout.
            assert_eq!(
                s.clock().now_ns(),
                info.exposure_mid_ns + 500_000 + 2_000_000
            );
        }
        assert_eq!(s.stats(), SyntheticStats { frames: 5, late: 0 });
        assert_eq!(s.truth()[0].visibility, Visibility::Visible);
        // The marker is on the optical axis: pixels around the centre are bright.
        assert!(buf[23 * 64 + 31] > 200, "{}", buf[23 * 64 + 31]);
    }

    #[test]
    fn a_caller_that_falls_behind_skips_slots_and_the_gap_shows_in_sequence() {
        let mut s = source(1_000_000, 0);
        let mut buf = vec![0u8; s.geometry().payload_len()];
        let a = s.next_frame(&mut buf).unwrap().unwrap();
        assert_eq!(a.sequence, 0);
        // Slightly late (under half a period): frame 1 is still delivered.
        s.clock().advance_ns(10_000_000 + 4_000_000);
        let b = s.next_frame(&mut buf).unwrap().unwrap();
        assert_eq!(b.sequence, 1);
        assert_eq!(s.stats().late, 0);
        // 35 ms of work: frames 2 and 3 are more than half a period past ready.
        s.clock().advance_ns(35_000_000);
        let c = s.next_frame(&mut buf).unwrap().unwrap();
        assert_eq!(
            c.exposure_mid_ns,
            a.exposure_mid_ns + c.sequence * 10_000_000
        );
        assert_eq!(c.sequence, 5);
        assert_eq!(s.stats(), SyntheticStats { frames: 3, late: 3 });
        assert!(s.clock().now_ns() >= s.ready_ns(5));
    }

    #[test]
    fn wrong_buffer_size_is_an_error() {
        let mut s = source(0, 0);
        let mut buf = vec![0u8; 10];
        assert!(matches!(
            s.next_frame(&mut buf),
            Err(SourceError::BufferSize {
                expected: 3072,
                got: 10,
                ..
            })
        ));
    }

    #[test]
    fn renders_what_the_renderer_renders_at_the_stamp() {
        let mut s = source(0, 0);
        let mut buf = vec![0u8; s.geometry().payload_len()];
        let info = s.next_frame(&mut buf).unwrap().unwrap();
        let mut r = SyntheticRenderer::new(
            camera(),
            RenderSettings {
                noise_sigma: 0.0,
                ..RenderSettings::default()
            },
        )
        .unwrap();
        let mut img = r.new_frame().unwrap();
        let mut truth = Vec::new();
        let m = [Marker {
            position_world_m: Point3::new(0.0, 0.0, 1.0),
            radius_m: 0.05,
            colour: Colour::WHITE,
        }];
        r.render_markers(&m, info.exposure_mid_ns, &mut img, &mut truth)
            .unwrap();
        assert_eq!(img.data(), &buf[..]);
    }
}

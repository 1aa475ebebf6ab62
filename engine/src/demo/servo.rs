//! The demo's Cartesian closed loop: a gantry stands in the demo volume below the demo's
//! markers, its tip follows a target marker on a circle, and a servo thread of the demo
//! process closes the loop through the whole pipeline (sim world → synthetic cameras →
//! capture processes → fusion → `tracks` → servo → sim link), with the controller,
//! watchdog and limits of `ocellus servo cartesian --mode closed`
//! ([`crate::servo::cartesian::servo_loop`]).
//!
//! Registration: none is run. The servo starts from the gantry's *nominal mounting*, the
//! true placement deliberately off by [`NOMINAL_ERROR_DEG`] and [`NOMINAL_ERROR_MM`]
//! (a robot set down from a drawing), and the closed loop removes that error. The target
//! pick is restricted to the gantry's reach (through that estimate), so a demo free marker
//! is never taken for the target.
//!
//! Geometry: the reach (a 0.49 m cube, tip box) is centred at [`WORKSPACE_CENTRE_WORLD_M`],
//! 0.2 m above the floor; the demo's free markers and rigid body stay above z = 0.55 m,
//! so the reach (z ≤ 0.45 m) and its target never come near them, while every demo camera
//! sees all of it (`the_reach_is_below_the_demo_markers_and_in_every_view`).

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use iceoryx2::prelude::ipc;
use nalgebra::Vector3;
use ocellus_control::trajectory::Reference;
use serde::Serialize;

use crate::rig::sim::{EntitySettings, MocapSettings, MotionSettings, SimSettings};
use crate::servo::cartesian::controller::{ControllerConfig, SafetyReport};
use crate::servo::cartesian::experiment::GantryReport;
use crate::servo::cartesian::report::ErrorStats;
use crate::servo::cartesian::servo_loop::{LoopOutcome, LoopSetup, ServoLoop, ThreadHost};
use crate::servo::cartesian::vision::VisionReader;
use crate::servo::cartesian::{CartesianError, LOOP_RATE_HZ, Layout, MAX_AGE_FRAMES, Mode};
use crate::servo::tracks::TracksClient;
use crate::sim::link::SimLink;
use crate::sim::service::WorldSubscriber;

/// Middle of the gantry's reach in the demo world, m: below the demo's markers.
pub const WORKSPACE_CENTRE_WORLD_M: [f64; 3] = [0.0, 0.0, 0.2];
/// The target's circle: radius (m) and period (s), about the reach's middle (6.3 cm/s).
pub const TARGET_CIRCLE: (f64, f64) = (0.1, 10.0);
/// Index of the target in the demo's sim world.
pub const TARGET_ENTITY: u32 = 0;
/// Index of the gantry in the demo's sim world.
pub const GANTRY_ENTITY: u32 = 1;
/// Name of the tool plate's rigid body in the demo rig (its ID: [`crate::rig::Rig::rigid_body_id`]).
pub use crate::servo::cartesian::TOOL_BODY;
/// Rotation error of the nominal mounting the servo starts from, degrees.
pub const NOMINAL_ERROR_DEG: f64 = 1.0;
/// Translation error of the nominal mounting, mm.
pub const NOMINAL_ERROR_MM: f64 = 5.0;
/// `servo_rms_mm` counts from this long into the loop, s (approach and removal of the
/// mounting error: the integrator's time constant is ~0.4 s).
pub const SETTLE_WINDOW_S: f64 = 2.0;
/// Settling band, mm.
pub const SETTLE_BAND_MM: f64 = 1.0;
/// Integration rate of the demo's sim world, Hz.
pub const SIM_RATE_HZ: f64 = 1000.0;
/// Longest wait for the first tracks, then for target and tool, s.
pub const ACQUIRE_TIMEOUT_S: f64 = 20.0;

/// A box around the gantry's reach, its tool plate and target (min, max corner, world
/// m): the tip box with 15 cm to spare sideways and below, up to 0.5 m — below every
/// demo marker (z ≥ 0.55 m).
pub fn reach_box() -> (nalgebra::Point3<f64>, nalgebra::Point3<f64>) {
    let c = WORKSPACE_CENTRE_WORLD_M;
    (
        nalgebra::Point3::new(c[0] - 0.4, c[1] - 0.4, c[2] - 0.4),
        nalgebra::Point3::new(c[0] + 0.4, c[1] + 0.4, 0.5),
    )
}

/// The demo's gantry and target.
pub fn layout() -> Layout {
    let c = WORKSPACE_CENTRE_WORLD_M;
    Layout::placed(
        c,
        MotionSettings::Circle {
            centre_m: c,
            radius_m: TARGET_CIRCLE.0,
            period_s: TARGET_CIRCLE.1,
            phase_rad: 0.0,
        },
    )
}

/// The demo's sim world: with the servo, target (0), gantry (1) and the scripted mocap
/// markers (2) with `free_markers` free markers; without, the mocap markers alone.
/// The scene's time zero is `epoch_ns` (CLOCK_MONOTONIC; [`MocapSettings::epoch_ns`]).
pub fn sim_settings(servo: bool, free_markers: usize, epoch_ns: u64) -> SimSettings {
    let mocap = EntitySettings::Mocap(MocapSettings {
        epoch_ns,
        free_markers,
    });
    let entities = if servo {
        let l = layout();
        vec![
            EntitySettings::Target(l.target.clone()),
            EntitySettings::Gantry(l.gantry.clone()),
            mocap,
        ]
    } else {
        vec![mocap]
    };
    SimSettings {
        rate_hz: SIM_RATE_HZ,
        entities,
    }
}

/// The servo part of the demo summary (`servo` in `--summary`; keys in `docs/SERVO.md`).
#[derive(Debug, Clone, Serialize)]
pub struct DemoServoSummary {
    /// Always `closed`.
    pub mode: Mode,
    /// Rotation error of the mounting the servo started from, degrees.
    pub mounting_error_deg: f64,
    /// Its translation error, mm.
    pub mounting_error_mm: f64,
    /// Seconds of the loop (after acquisition).
    pub seconds: f64,
    /// True tip-vs-target RMS after the settling window, mm (null: the loop was shorter).
    pub rms_tracking_error_mm: Option<f64>,
    /// Largest true error after the settling window, mm.
    pub max_tracking_error_mm: Option<f64>,
    /// The settling window, s.
    pub settle_window_s: f64,
    /// The settling band, mm.
    pub settle_band_mm: f64,
    /// First time from which the true error stays within the band, s (null: never).
    pub settling_time_s: Option<f64>,
    /// Vision-measured `|target − tip|` after the window.
    pub vision_error_mm: ErrorStats,
    /// Loop ticks per second.
    pub loop_hz: f64,
    /// 99th percentile of the loop's wake-up lateness, µs.
    pub loop_jitter_us_p99: f64,
    /// Largest wake-up lateness, µs.
    pub loop_jitter_us_max: f64,
    /// Ticks skipped by overruns.
    pub loop_skipped_ticks: u64,
    /// Ticks on which a command limit bit (speed or workspace). Unlike the experiment's
    /// `safety_events`, watchdog holds are not in it: they are `holds_sent` (and
    /// `safety.hold_ticks`), a measure of the vision stream's freshness on the machine.
    pub safety_events: u64,
    /// The safety breakdown.
    pub safety: SafetyReport,
    /// References computed from fresh measurements and sent.
    pub commands_sent: u64,
    /// Hold references sent.
    pub holds_sent: u64,
    /// Mid-exposure of the measurement → command sent, µs.
    pub latency_exposure_to_command_us: crate::metrics::Percentiles,
    /// The gantry controller's counters.
    pub gantry: GantryReport,
}

impl DemoServoSummary {
    fn of(o: &LoopOutcome) -> Self {
        let f = o.figures;
        let measured = f.after_window.samples > 0;
        DemoServoSummary {
            mode: Mode::Closed,
            mounting_error_deg: NOMINAL_ERROR_DEG,
            mounting_error_mm: NOMINAL_ERROR_MM,
            seconds: o.last_t_s,
            rms_tracking_error_mm: measured.then_some(f.after_window.rms_mm),
            max_tracking_error_mm: measured.then_some(f.after_window.max_mm),
            settle_window_s: SETTLE_WINDOW_S,
            settle_band_mm: SETTLE_BAND_MM,
            settling_time_s: f.settling_time_s,
            vision_error_mm: f.vision_after_window,
            loop_hz: o.loop_hz,
            loop_jitter_us_p99: o.jitter_p99_us,
            loop_jitter_us_max: o.jitter_max_us,
            loop_skipped_ticks: o.skipped,
            safety_events: o.safety.speed_limited + o.safety.workspace_limited,
            safety: o.safety,
            commands_sent: o.commands,
            holds_sent: o.holds,
            latency_exposure_to_command_us: o.latency,
            gantry: o.gantry,
        }
    }
}

/// The running servo thread.
#[derive(Debug)]
pub struct DemoServo {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<Result<Option<LoopOutcome>, CartesianError>>>,
}

fn servo_thread(
    config: &iceoryx2::config::Config,
    rig: &str,
    tool_body_id: u32,
    period_ns: u64,
    max_seconds: f64,
    stop: &AtomicBool,
) -> Result<Option<LoopOutcome>, CartesianError> {
    let node = ocellus_capture::transport::create_node::<ipc::Service>(config).map_err(|e| {
        CartesianError::Session(ocellus_capture::ipc::IpcError::new(rig, "create node", e).into())
    })?;
    let mut host = ThreadHost {
        tracks: TracksClient::create(&node, rig)?,
        world: Some(WorldSubscriber::create(&node, rig)?),
        stop,
    };
    let mut link = SimLink::<Reference>::create(&node, rig, GANTRY_ENTITY)?;
    let layout = layout();
    let estimate = layout.nominal_mounting(NOMINAL_ERROR_DEG, NOMINAL_ERROR_MM);
    let reader = VisionReader::new(layout.tool_model_as(tool_body_id))
        .with_region(layout.target_region(estimate));
    let (lo, hi) = layout.workspace_robot_m();
    let mut lp = ServoLoop::new(
        LoopSetup {
            config: ControllerConfig::new(Mode::Closed, lo, hi, MAX_AGE_FRAMES * period_ns),
            transform: estimate,
            hold_at: Reference {
                position_m: layout.centre_robot_m(),
                velocity_m_s: Vector3::zeros(),
            },
            target_entity: TARGET_ENTITY,
            gantry_entity: GANTRY_ENTITY,
            max_ticks: (max_seconds * LOOP_RATE_HZ).ceil() as usize,
            // The demo prints figures, no plot: keep no trace (memory flat for any
            // --seconds).
            trace_ticks: 0,
            settle_window_s: SETTLE_WINDOW_S,
            settle_band_m: SETTLE_BAND_MM * 1e-3,
        },
        reader,
    )?;
    // The capture processes and the tracker need a moment: wait for the first tracks.
    let deadline = Instant::now() + Duration::from_secs_f64(ACQUIRE_TIMEOUT_S);
    loop {
        if stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
        if host.tracks.latest()?.is_some() {
            break;
        }
        if Instant::now() > deadline {
            return Err(CartesianError::NotAcquired {
                target: false,
                tool: false,
                timeout_s: ACQUIRE_TIMEOUT_S,
            });
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    match lp.acquire(&mut host, &mut link, ACQUIRE_TIMEOUT_S) {
        Err(CartesianError::Stopped) => return Ok(None),
        r => r?,
    }
    tracing::info!("demo servo: target and tool acquired, closed loop running");
    while !stop.load(Ordering::Relaxed) && !lp.is_full() {
        lp.tick(&mut host, &mut link)?;
    }
    Ok(Some(lp.finish()))
}

impl DemoServo {
    /// Starts the servo thread on rig `rig`'s services (iceoryx2 `config`), the tool
    /// plate tracked as body `tool_body_id`; it runs until [`DemoServo::finish`], at most
    /// `max_seconds`.
    pub fn start(
        config: iceoryx2::config::Config,
        rig: String,
        tool_body_id: u32,
        period_ns: u64,
        max_seconds: f64,
        realtime: crate::rig::realtime::RealtimeSettings,
    ) -> Result<Self, CartesianError> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let thread = std::thread::Builder::new()
            .name("servo".into())
            .spawn(move || {
                crate::realtime::log(&crate::realtime::apply_thread(
                    &realtime,
                    crate::rig::realtime::Role::Servo,
                    "servo",
                ));
                servo_thread(&config, &rig, tool_body_id, period_ns, max_seconds, &flag)
            })
            .map_err(|e| CartesianError::Output {
                path: "(servo thread)".into(),
                reason: e.to_string(),
            })?;
        Ok(DemoServo {
            stop,
            thread: Some(thread),
        })
    }

    /// Stops the loop and returns its figures (`None`: it never got to run).
    pub fn finish(mut self) -> Result<Option<DemoServoSummary>, CartesianError> {
        self.stop.store(true, Ordering::Relaxed);
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(r)) => Ok(r?.as_ref().map(DemoServoSummary::of)),
            _ => Err(CartesianError::Output {
                path: "(servo thread)".into(),
                reason: "it panicked".into(),
            }),
        }
    }
}

impl Drop for DemoServo {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::cameras::{HEIGHT, WIDTH, demo_cameras};
    use crate::sim::mocap::DemoScene;
    use nalgebra::Point3;

    #[test]
    fn the_reach_is_below_the_demo_markers_and_in_every_view() {
        let l = layout();
        let free = crate::sim::mocap::DEFAULT_FREE_MARKERS;
        let max = crate::sim::mocap::MAX_FREE_MARKERS;
        assert!(sim_settings(true, free, 0).validate().is_ok());
        assert!(sim_settings(false, free, 0).validate().is_ok());
        assert!(sim_settings(true, max, 0).validate().is_ok());
        let err = sim_settings(true, max + 1, 0).validate().unwrap_err();
        assert_eq!(err.0, "sim.entities[2].free_markers");
        assert!(sim_settings(true, 0, 0).validate().is_err());
        let truth = l.true_robot_from_world();
        let (lo, hi) = l.workspace_robot_m();
        let plate_top = l
            .gantry
            .plate_markers_m
            .iter()
            .map(|m| m[2] - l.gantry.tip_in_plate_m[2])
            .fold(0.0, f64::max);
        let mut corners = Vec::new();
        for i in 0..8 {
            let pick = |k: usize| if i >> k & 1 == 0 { lo[k] } else { hi[k] };
            let tip = Vector3::new(pick(0), pick(1), pick(2));
            corners.push(truth.world_point(&tip));
            // The plate markers above the tip, at the top of the reach.
            corners.push(truth.world_point(&(tip + Vector3::new(0.0, 0.0, plate_top))));
        }
        let top = corners.iter().map(|c| c.z).fold(f64::MIN, f64::max);
        // The lowest demo marker over a minute of the scene.
        let scene = DemoScene::with_free_markers(0, crate::sim::mocap::MAX_FREE_MARKERS);
        let lowest = (0..6000u64)
            .flat_map(|k| (0..scene.marker_count()).map(move |m| (m, k * 10_000_000)))
            .map(|(m, t)| scene.marker(m, t).z)
            .fold(f64::MAX, f64::min);
        // The tip's reach and the target stay ~10 cm below every demo marker.
        let reach_top = (0..8).map(|i| corners[2 * i].z).fold(f64::MIN, f64::max);
        assert!(lowest - reach_top > 0.09, "{reach_top} vs {lowest}");
        for n in 2..=4 {
            for cam in demo_cameras(n).unwrap() {
                for c in &corners {
                    let px = cam.project(&Point3::from(*c)).unwrap();
                    assert!(
                        px.x > 20.0
                            && px.x < f64::from(WIDTH) - 20.0
                            && px.y > 20.0
                            && px.y < f64::from(HEIGHT) - 20.0,
                        "{n} cameras: {} sees {c} at {px}",
                        cam.name()
                    );
                }
            }
        }
        assert!(top > reach_top);
        // The target's circle is inside the reach through the servo's own (wrong)
        // mounting estimate, so the target region never excludes it.
        let region = l.target_region(l.nominal_mounting(NOMINAL_ERROR_DEG, NOMINAL_ERROR_MM));
        let c = Vector3::from(WORKSPACE_CENTRE_WORLD_M);
        for k in 0..36 {
            let a = f64::from(k) * std::f64::consts::TAU / 36.0;
            let p = c + TARGET_CIRCLE.0 * Vector3::new(a.cos(), a.sin(), 0.0);
            assert!(region.contains(&p), "{p}");
        }
        for k in 0..600u64 {
            for m in 0..scene.marker_count() {
                let p = scene.marker(m, k * 100_000_000).coords;
                assert!(!region.contains(&p), "marker {m} in the target region: {p}");
            }
        }
    }
}

//! `ocellus servo quadrotor`: the session (sim world with 1–2 vehicles, 2–4 cameras,
//! fusion tracking each vehicle's marker pattern as a rigid body), the 50 Hz loop that
//! runs every vehicle's [`VehicleServo`] on the newest tracks and sends its command over
//! its [`SimLink`], fault injection (one camera killed, all cameras lost), and the
//! summary (per vehicle `hover_rms_mm`, `gust_recovery_s`, `safety_events`, `landed`)
//! with SVG plots. Ground truth comes from the sim world and is used for the figures
//! only, never for control. See `docs/QUADROTOR.md`.

use std::path::{Path, PathBuf};

use hdrhistogram::Histogram;
use nalgebra::Vector3;
use ocellus_control::actuator::Actuator;
use ocellus_control::attitude::AttitudeCommand;
use ocellus_control::loop_runner::{LoopConfig, LoopRunner};
use ocellus_control::pid::PidConfig;
use ocellus_control::position::PositionConfig;
use ocellus_control::quadrotor::QuadrotorParams;
use ocellus_control::trajectory::MotionLimits;
use serde::Serialize;

use crate::flight::estimator::{EstimatorConfig, EstimatorCounters};
use crate::flight::plan::{FlightPlan, Phase};
use crate::flight::servo::{
    Action, DEFAULT_LAND_AFTER_S, ServoCounters, VehicleConfig, VehicleServo,
};
use crate::rig::RigidBodySettings;
use crate::rig::sim::{EntitySettings, SimSettings};
use crate::rig::sim::{GustSettings, MARKER_PATTERNS, QuadrotorSettings};
use crate::servo::plot::{Figure, Line, Panel};
use crate::servo::quadrotor::QuadrotorError;
use crate::servo::session::{Session, SessionSpec};
use crate::sim::link::SimLink;
use crate::sim::quadrotor::{
    EXTRA_ARMED, EXTRA_FAILSAFE_ENTRIES, EXTRA_ON_GROUND, EXTRA_TOUCHDOWN_SPEED, EXTRA_TOUCHDOWNS,
};
use crate::wire::sim::SimWorldMessage;

/// The servo loop rate, Hz: the source system's 50 Hz.
pub const LOOP_RATE_HZ: f64 = ocellus_control::loop_runner::DEFAULT_LOOP_RATE_HZ;
/// Take-off ramp from the ground to the hover point, s.
pub const TAKEOFF_S: f64 = 3.0;
/// Hover height, m.
pub const HOVER_HEIGHT_M: f64 = 1.0;
/// Duration of a gust, s.
pub const GUST_DURATION_S: f64 = 0.5;
/// A gust is recovered from when the vehicle is back within this distance of the hover
/// point and stays there: 2 cm, the hover goal.
pub const GUST_BAND_M: f64 = 0.02;
/// Seconds after a gust's start that the hover figures leave out (and the recovery
/// must happen in).
pub const GUST_WINDOW_S: f64 = 8.0;
/// Waypoint tour limits: 0.5 m/s, 1 m/s² (a 6° tilt), and PX4's default auto-mode jerk
/// limit `MPC_JERK_AUTO` of 4 m/s³; the vehicle stops at every waypoint.
pub const TOUR_LIMITS: MotionLimits = MotionLimits {
    max_speed_m_s: 0.5,
    max_accel_m_s2: 1.0,
    max_jerk_m_s3: 4.0,
};
/// Grey-level noise of the synthetic cameras.
pub const CAMERA_NOISE_SIGMA: f64 = 1.0;

/// The controller gains of vehicle `i`: vehicle 0 flies PX4's defaults; vehicle 1 a
/// stiffer tuning (position P ×1.6, velocity P/I/D ×1.5/×2/×1.5), as the source
/// experiment flew two vehicles with different controllers.
pub fn gains(i: usize) -> (&'static str, PositionConfig) {
    let hover = QuadrotorParams::pelican().hover_thrust_fraction();
    let base = PositionConfig {
        hover_thrust: hover,
        ..PositionConfig::default()
    };
    if i == 0 {
        return ("px4-default", base);
    }
    let scale = |c: PidConfig, p: f64, i: f64, d: f64| PidConfig {
        kp: c.kp * p,
        ki: c.ki * i,
        kd: c.kd * d,
        ..c
    };
    (
        "stiff",
        PositionConfig {
            xy_p: base.xy_p * 1.6,
            z_p: base.z_p * 1.6,
            vel_xy: scale(base.vel_xy, 1.5, 2.0, 1.5),
            vel_z: scale(base.vel_z, 1.5, 2.0, 1.0),
            ..base
        },
    )
}

/// Start (on the ground) and hover point of vehicle `i` of `n`.
pub fn start_and_hover(i: usize, n: usize) -> (Vector3<f64>, Vector3<f64>) {
    let x = if n == 1 { 0.0 } else { -0.4 + 0.8 * i as f64 };
    (
        Vector3::new(x, 0.0, 0.0),
        Vector3::new(x, 0.0, HOVER_HEIGHT_M),
    )
}

/// The waypoint tour, relative to the hover point (along y and z, so two vehicles side
/// by side in x never come closer than their spacing).
pub fn tour() -> [Vector3<f64>; 4] {
    [
        Vector3::new(0.0, 0.3, 0.0),
        Vector3::new(0.0, 0.3, 0.3),
        Vector3::new(0.0, -0.3, 0.3),
        Vector3::new(0.0, -0.3, 0.0),
    ]
}

/// What to run.
#[derive(Debug, Clone)]
pub struct QuadrotorOptions {
    /// The `ocellus` executable (for the child processes).
    pub exe: PathBuf,
    /// Cameras, 2–4.
    pub cameras: usize,
    /// Vehicles, 1 or 2.
    pub vehicles: usize,
    /// Seconds of the loop.
    pub seconds: f64,
    /// Camera trigger rate, Hz; the watchdog's age bound is 3 periods.
    pub camera_rate_hz: f64,
    /// Gust force along +x, N, for [`GUST_DURATION_S`], on every vehicle.
    pub gust_n: Option<f64>,
    /// Gust start, flight time, s (default: 2 s into the hover).
    pub gust_at_s: Option<f64>,
    /// Fly the waypoint tour before the hover.
    pub waypoints: bool,
    /// SIGKILL camera 0 at this loop time, s.
    pub kill_camera_at_s: Option<f64>,
    /// SIGKILL every camera at this loop time, s.
    pub lose_cameras_at_s: Option<f64>,
    /// Hover on the last estimate this long before landing, s.
    pub land_after_s: f64,
    /// Write the summary here.
    pub summary: Option<PathBuf>,
    /// Write the plots into this directory.
    pub plots: Option<PathBuf>,
    /// Keep the generated rig here.
    pub rig_dir: Option<PathBuf>,
    /// Session name (part of the iceoryx2 prefix).
    pub name: String,
}

impl QuadrotorOptions {
    /// Defaults: 4 cameras at 50 Hz, one vehicle, 20 s, no gust, no faults.
    pub fn new(exe: PathBuf) -> Self {
        QuadrotorOptions {
            exe,
            cameras: 4,
            vehicles: 1,
            seconds: 20.0,
            camera_rate_hz: 50.0,
            gust_n: None,
            gust_at_s: None,
            waypoints: false,
            kill_camera_at_s: None,
            lose_cameras_at_s: None,
            land_after_s: DEFAULT_LAND_AFTER_S,
            summary: None,
            plots: None,
            rig_dir: None,
            name: "quadrotor".into(),
        }
    }

    fn validate(&self) -> Result<(), QuadrotorError> {
        let bad = |f: &str, v: String, why: &str| {
            Err(QuadrotorError::Config(format!("--{f} {v}: {why}")))
        };
        if !(1..=2).contains(&self.vehicles) {
            return bad("vehicles", self.vehicles.to_string(), "must be 1 or 2");
        }
        if !(2..=4).contains(&self.cameras) {
            return bad("cameras", self.cameras.to_string(), "must be 2 to 4");
        }
        if !(self.seconds.is_finite() && self.seconds > 0.0 && self.seconds <= 3600.0) {
            return bad("seconds", self.seconds.to_string(), "must be in (0, 3600]");
        }
        if !(self.camera_rate_hz.is_finite() && (10.0..=200.0).contains(&self.camera_rate_hz)) {
            return bad(
                "camera-rate-hz",
                self.camera_rate_hz.to_string(),
                "must be in [10, 200]",
            );
        }
        if let Some(g) = self.gust_n
            && !(g.is_finite() && g.abs() <= 10.0)
        {
            return bad("gust", g.to_string(), "must be finite, at most 10 N");
        }
        for (f, v) in [
            ("gust-at-s", self.gust_at_s),
            ("kill-camera-at-s", self.kill_camera_at_s),
            ("lose-cameras-at-s", self.lose_cameras_at_s),
            ("land-after-s", Some(self.land_after_s)),
        ] {
            if let Some(v) = v
                && !(v.is_finite() && v >= 0.0)
            {
                return bad(f, v.to_string(), "must be finite and >= 0");
            }
        }
        Ok(())
    }
}

/// Percentiles of a latency, µs.
#[derive(Debug, Clone, Copy, Serialize, Default)]
pub struct LatencyUs {
    /// Median.
    pub p50: f64,
    /// 99th percentile.
    pub p99: f64,
    /// Largest.
    pub max: f64,
    /// Samples.
    pub count: u64,
}

fn percentiles(h: &Histogram<u64>) -> LatencyUs {
    if h.is_empty() {
        return LatencyUs::default();
    }
    LatencyUs {
        p50: h.value_at_quantile(0.5) as f64,
        p99: h.value_at_quantile(0.99) as f64,
        max: h.max() as f64,
        count: h.len(),
    }
}

/// Safety events of one vehicle (the watchdog's counters and the autopilot's).
#[derive(Debug, Clone, Copy, Serialize, Default)]
pub struct SafetyReport {
    /// Times the watchdog entered its safe state.
    pub safe_entries: u64,
    /// Landings started (hover timeout).
    pub landings: u64,
    /// Commands clamped by a tilt or thrust limit.
    pub commands_limited: u64,
    /// Ticks refused: no estimate yet.
    pub missing: u64,
    /// Ticks refused: estimate older than the bound.
    pub stale: u64,
    /// Ticks refused: non-finite.
    pub non_finite: u64,
    /// The autopilot's link-loss failsafe entries.
    pub autopilot_failsafes: u64,
}

/// The one-camera-loss figures of one vehicle.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct KillCameraReport {
    /// When camera 0 was killed, loop time, s.
    pub at_s: f64,
    /// Hover RMS error in the 3 s before, mm (truth).
    pub rms_before_mm: f64,
    /// Hover RMS error in the 3 s after, mm (truth).
    pub rms_after_mm: f64,
    /// Largest error in the 3 s after, mm.
    pub max_after_mm: f64,
    /// Loop ticks in the 3 s after without a command from a fresh measurement.
    pub uncommanded_ticks_after: u64,
}

/// What one vehicle did.
#[derive(Debug, Clone, Serialize)]
pub struct VehicleSummary {
    /// Vehicle index (sim entity index; rigid body ID is this + 1).
    pub vehicle: usize,
    /// Controller gains in use.
    pub gains: &'static str,
    /// The gains' values.
    pub position_config: PositionConfig,
    /// Hover point, m.
    pub hover_m: [f64; 3],
    /// RMS distance from the hover point in the hover phase, mm (truth; gust windows and
    /// time after all cameras were lost left out).
    pub hover_rms_mm: f64,
    /// Per-axis RMS in the hover phase, mm.
    pub hover_rms_xyz_mm: [f64; 3],
    /// Largest distance in the hover phase, mm.
    pub hover_max_mm: f64,
    /// The same RMS as vision saw it (estimate vs hover point), mm.
    pub vision_hover_rms_mm: f64,
    /// Hover samples used.
    pub hover_samples: usize,
    /// RMS of (estimate − truth) at the loop ticks, mm: the vision error the loop acts
    /// on, latency included.
    pub estimate_error_rms_mm: f64,
    /// Seconds from the gust's start until the vehicle is back within
    /// [`GUST_BAND_M`] and stays (None: no gust, or not recovered in the window).
    pub gust_recovery_s: Option<f64>,
    /// Largest distance from the hover point during the gust window, mm.
    pub gust_peak_mm: Option<f64>,
    /// RMS distance from the tour reference while flying it, mm.
    pub tour_rms_mm: Option<f64>,
    /// `safe_entries + landings + commands_limited + autopilot_failsafes`.
    pub safety_events: u64,
    /// Their breakdown.
    pub safety: SafetyReport,
    /// On the ground and disarmed at the end (truth).
    pub landed: bool,
    /// Touchdowns (truth).
    pub touchdowns: u64,
    /// Speed at the last touchdown, m/s.
    pub touchdown_speed_m_s: f64,
    /// Exposure → command sent, µs.
    pub latency_exposure_to_command_us: LatencyUs,
    /// The estimator's counters.
    pub estimator: EstimatorCounters,
    /// The servo's tick counts.
    pub ticks: ServoCounters,
    /// One camera killed mid-flight.
    pub kill_camera: Option<KillCameraReport>,
    /// Loop time at which the landing was handed to the autopilot, s.
    pub released_at_s: Option<f64>,
}

/// The experiment's summary (`--summary`).
#[derive(Debug, Clone, Serialize)]
pub struct QuadrotorSummary {
    /// Cameras at the start.
    pub cameras: usize,
    /// Camera trigger rate, Hz.
    pub camera_rate_hz: f64,
    /// Loop seconds.
    pub seconds: f64,
    /// Gust force, N.
    pub gust_n: Option<f64>,
    /// Gust start, flight time, s.
    pub gust_at_s: Option<f64>,
    /// Waypoint tour flown.
    pub waypoints: bool,
    /// Camera 0 killed at, s.
    pub kill_camera_at_s: Option<f64>,
    /// All cameras killed at, s.
    pub lose_cameras_at_s: Option<f64>,
    /// Measured loop rate, Hz.
    pub loop_hz: f64,
    /// Loop wake-up lateness p99, µs.
    pub loop_jitter_us_p99: f64,
    /// Ticks skipped by overruns.
    pub loop_skipped: u64,
    /// Watchdog age bound, ms.
    pub max_age_ms: f64,
    /// Per vehicle.
    pub vehicles: Vec<VehicleSummary>,
    /// Frame sets the fusion stage fused.
    pub fusion_sets: u64,
    /// Capture restarts per camera (crashes, not the kills).
    pub capture_restarts: Vec<u32>,
    /// Files left in /dev/shm.
    pub shm_leftovers: usize,
}

/// One vehicle at one loop tick.
#[derive(Debug, Clone, Copy)]
struct Sample {
    /// Loop time, s.
    t_s: f64,
    truth: Vector3<f64>,
    estimate: Vector3<f64>,
    reference: Vector3<f64>,
    phase: Phase,
    commanded: bool,
}

fn rms(values: impl Iterator<Item = f64>) -> (f64, usize) {
    let (s, n) = values.fold((0.0, 0usize), |(s, n), e| (s + e * e, n + 1));
    if n == 0 {
        (f64::NAN, 0)
    } else {
        ((s / n as f64).sqrt(), n)
    }
}

/// Runs the experiment and writes the summary and plots.
pub fn run_quadrotor(opts: &QuadrotorOptions) -> Result<QuadrotorSummary, QuadrotorError> {
    opts.validate()?;
    let n = opts.vehicles;
    let period_ns = (1e9 / opts.camera_rate_hz).round() as u64;
    let max_age_ns = 3 * period_ns;
    let mut plans = Vec::with_capacity(n);
    let mut entities = Vec::with_capacity(n);
    let mut bodies = Vec::with_capacity(n);
    for (i, pattern) in MARKER_PATTERNS.iter().enumerate().take(n) {
        let (start, hover) = start_and_hover(i, n);
        let mut plan = FlightPlan::new(start, hover, TAKEOFF_S)?;
        if opts.waypoints {
            plan = plan.with_tour(&tour(), &TOUR_LIMITS)?;
        }
        plans.push(plan);
        bodies.push(RigidBodySettings {
            name: format!("quad{i}"),
            markers_m: pattern.to_vec(),
        });
    }
    let gust_at_s = opts
        .gust_n
        .map(|_| opts.gust_at_s.unwrap_or(plans[0].hover_from_s() + 2.0));
    for (i, pattern) in MARKER_PATTERNS.iter().enumerate().take(n) {
        let (start, _) = start_and_hover(i, n);
        entities.push(EntitySettings::Quadrotor(QuadrotorSettings {
            start_m: start.into(),
            markers_m: pattern.to_vec(),
            gusts: match (opts.gust_n, gust_at_s) {
                (Some(f), Some(at_s)) => vec![GustSettings {
                    at_s,
                    duration_s: GUST_DURATION_S,
                    force_n: [f, 0.0, 0.0],
                }],
                _ => Vec::new(),
            },
            ..QuadrotorSettings::default()
        }));
    }
    let spec = SessionSpec {
        name: opts.name.clone(),
        cameras: opts.cameras,
        rate_hz: opts.camera_rate_hz,
        sim: SimSettings {
            rate_hz: 1000.0,
            entities,
        },
        rigid_bodies: bodies,
        exe: opts.exe.clone(),
        rig_dir: opts.rig_dir.clone(),
        noise_sigma: CAMERA_NOISE_SIGMA,
        distractors: 0,
    };
    let mut servos = Vec::with_capacity(n);
    let mut configs = Vec::with_capacity(n);
    for (i, plan) in plans.into_iter().enumerate() {
        let (name, position) = gains(i);
        let cfg = VehicleConfig {
            body_id: i as u32 + 1,
            position,
            estimator: EstimatorConfig::default(),
            max_age_ns,
            land_after_s: opts.land_after_s,
        };
        servos.push(VehicleServo::new(&cfg, plan)?);
        configs.push((name, position));
    }
    let mut session = Session::start(&spec)?;
    let mut links = (0..n)
        .map(|i| SimLink::<AttitudeCommand>::create(session.node(), session.rig_name(), i as u32))
        .collect::<Result<Vec<_>, _>>()?;
    let ticks = (opts.seconds * LOOP_RATE_HZ).round() as u64;
    let mut samples: Vec<Vec<Sample>> = (0..n)
        .map(|_| Vec::with_capacity(ticks as usize + 1))
        .collect();
    let mut latency = (0..n)
        .map(|_| Histogram::<u64>::new_with_bounds(1, 10_000_000, 3))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| QuadrotorError::Config(format!("latency histogram: {e}")))?;
    let mut runner = LoopRunner::new(
        ocellus_clock::MonotonicClock,
        LoopConfig {
            rate_hz: LOOP_RATE_HZ,
        },
    )?;
    let period_s = runner.period_s();
    let mut world = SimWorldMessage::default();
    let mut truth = vec![Vector3::repeat(f64::NAN); n];
    let mut first_ns = None;
    let mut last_ns = 0;
    let mut killed_one = None;
    let mut lost_all = None;
    for _ in 0..ticks {
        let t = runner.wait_next();
        let start = *first_ns.get_or_insert(t.now_ns);
        last_ns = t.now_ns;
        let t_s = (t.now_ns - start) as f64 * 1e-9;
        session.poll()?;
        if let Some(at) = opts.kill_camera_at_s
            && killed_one.is_none()
            && t_s >= at
        {
            session.kill_camera(0)?;
            killed_one = Some(t_s);
            tracing::warn!(at_s = t_s, "fault injection: camera 0 killed");
        }
        if let Some(at) = opts.lose_cameras_at_s
            && lost_all.is_none()
            && t_s >= at
        {
            for c in 0..opts.cameras {
                if session.camera_pid(c).is_some() {
                    session.kill_camera(c)?;
                }
            }
            lost_all = Some(t_s);
            tracing::warn!(at_s = t_s, "fault injection: every camera killed");
        }
        let msg = session.tracks().latest()?;
        let now = ocellus_clock::monotonic_ns();
        let dt = period_s * (1 + t.skipped) as f64;
        if session.world().latest(&mut world)? {
            for (i, tr) in truth.iter_mut().enumerate() {
                if let Some(e) = world.entities().get(i) {
                    *tr = Vector3::from(e.position_m);
                }
            }
        }
        for i in 0..n {
            let s = &mut servos[i];
            let a = s.tick(now, msg.as_ref(), dt);
            if let Some(c) = a.command() {
                links[i].send(c)?;
            }
            if let Action::Command { stamp_ns, .. } = a {
                let sent = ocellus_clock::monotonic_ns();
                let _ =
                    latency[i].record((sent.saturating_sub(stamp_ns) / 1000).clamp(1, 10_000_000));
            }
            let (reference, phase) = s.plan().reference(s.flight_time_s(now));
            let estimate = s
                .estimator()
                .last()
                .map_or(Vector3::repeat(f64::NAN), |m| m.position_m);
            samples[i].push(Sample {
                t_s,
                truth: truth[i],
                estimate,
                reference: reference.position_m,
                phase,
                commanded: matches!(a, Action::Command { .. }),
            });
        }
    }
    let elapsed_s = last_ns.saturating_sub(first_ns.unwrap_or(last_ns)) as f64 * 1e-9;
    // Let the last commands and the world settle into the truth we report.
    let _ = session.world().latest(&mut world)?;
    let stats = runner.stats();
    let loop_hz = if elapsed_s > 0.0 {
        (stats.ticks().saturating_sub(1)) as f64 / elapsed_s
    } else {
        0.0
    };
    let loop_jitter_us_p99 = stats.lateness_quantile_ns(0.99) as f64 * 1e-3;
    let loop_skipped = stats.skipped();
    let mut vehicles = Vec::with_capacity(n);
    for i in 0..n {
        let s = &servos[i];
        let extra = world.entities().get(i).map(|e| e.extra).unwrap_or_default();
        let start_ns = first_ns.unwrap_or(0);
        let armed_t = s
            .armed_ns()
            .map_or(0.0, |a| a.saturating_sub(start_ns) as f64 * 1e-9);
        vehicles.push(vehicle_summary(
            i,
            configs[i],
            s,
            &samples[i],
            &extra,
            percentiles(&latency[i]),
            gust_at_s.map(|g| g + armed_t),
            killed_one,
            lost_all,
            start_ns,
        ));
    }
    // The links' publishers keep the command service open: close them first.
    drop(links);
    let report = session.shutdown()?;
    let summary = QuadrotorSummary {
        cameras: opts.cameras,
        camera_rate_hz: opts.camera_rate_hz,
        seconds: opts.seconds,
        gust_n: opts.gust_n,
        gust_at_s,
        waypoints: opts.waypoints,
        kill_camera_at_s: killed_one,
        lose_cameras_at_s: lost_all,
        loop_hz,
        loop_jitter_us_p99,
        loop_skipped,
        max_age_ms: max_age_ns as f64 * 1e-6,
        vehicles,
        fusion_sets: report.fusion.sets,
        capture_restarts: report.capture_restarts,
        shm_leftovers: report.shm_leftovers,
    };
    if let Some(path) = &opts.summary {
        let text = serde_json::to_string_pretty(&summary).map_err(|e| QuadrotorError::Output {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        std::fs::write(path, text + "\n").map_err(|e| QuadrotorError::Output {
            path: path.clone(),
            reason: e.to_string(),
        })?;
    }
    if let Some(dir) = &opts.plots {
        write_plots(dir, &samples, &summary)?;
    }
    Ok(summary)
}

#[allow(clippy::too_many_arguments)]
fn vehicle_summary(
    i: usize,
    (gains, position_config): (&'static str, PositionConfig),
    s: &VehicleServo,
    samples: &[Sample],
    extra: &[f64],
    latency: LatencyUs,
    gust_loop_s: Option<f64>,
    killed_one: Option<f64>,
    lost_all: Option<f64>,
    start_ns: u64,
) -> VehicleSummary {
    let hover = s.plan().hover_m();
    let in_gust = |t: f64| gust_loop_s.is_some_and(|g| t >= g && t < g + GUST_WINDOW_S);
    let blind = |t: f64| lost_all.is_some_and(|l| t >= l);
    let hovering: Vec<&Sample> = samples
        .iter()
        .filter(|x| x.phase == Phase::Hover && !in_gust(x.t_s) && !blind(x.t_s))
        .filter(|x| x.truth.iter().all(|v| v.is_finite()))
        .collect();
    let (hover_rms, hover_n) = rms(hovering.iter().map(|x| (x.truth - hover).norm()));
    let axis = |k: usize| rms(hovering.iter().map(|x| x.truth[k] - hover[k])).0 * 1e3;
    let hover_max = hovering
        .iter()
        .map(|x| (x.truth - hover).norm())
        .fold(0.0, f64::max);
    let (vision_rms, _) = rms(hovering
        .iter()
        .filter(|x| x.estimate.iter().all(|v| v.is_finite()))
        .map(|x| (x.estimate - hover).norm()));
    let (est_rms, _) = rms(samples
        .iter()
        .filter(|x| x.commanded && x.truth.iter().all(|v| v.is_finite()))
        .map(|x| (x.estimate - x.truth).norm()));
    let (gust_recovery_s, gust_peak_mm) = match gust_loop_s {
        Some(g) => {
            let window: Vec<&Sample> = samples
                .iter()
                .filter(|x| x.t_s >= g && x.t_s < g + GUST_WINDOW_S && !blind(x.t_s))
                .collect();
            let peak = window
                .iter()
                .map(|x| (x.truth - hover).norm())
                .fold(0.0, f64::max);
            let full = window
                .last()
                .is_some_and(|x| x.t_s >= g + GUST_WINDOW_S - 0.1);
            let last_out = window
                .iter()
                .rposition(|x| (x.truth - hover).norm() > GUST_BAND_M);
            let rec = match last_out {
                None => Some(0.0),
                Some(k) if k + 1 < window.len() && full => Some(window[k + 1].t_s - g),
                Some(_) => None,
            };
            (rec, (!window.is_empty()).then_some(peak * 1e3))
        }
        None => (None, None),
    };
    let touring: Vec<&Sample> = samples
        .iter()
        .filter(|x| x.phase == Phase::Waypoints && x.truth.iter().all(|v| v.is_finite()))
        .collect();
    let tour_rms_mm = (!touring.is_empty())
        .then(|| rms(touring.iter().map(|x| (x.truth - x.reference).norm())).0 * 1e3);
    let kill_camera = killed_one.map(|k| {
        let win = |a: f64, b: f64| -> Vec<f64> {
            samples
                .iter()
                .filter(|x| x.t_s >= a && x.t_s < b && !blind(x.t_s))
                .map(|x| (x.truth - x.reference).norm())
                .collect()
        };
        let before = win(k - 3.0, k);
        let after = win(k, k + 3.0);
        KillCameraReport {
            at_s: k,
            rms_before_mm: rms(before.iter().copied()).0 * 1e3,
            rms_after_mm: rms(after.iter().copied()).0 * 1e3,
            max_after_mm: after.iter().copied().fold(0.0, f64::max) * 1e3,
            uncommanded_ticks_after: samples
                .iter()
                .filter(|x| x.t_s >= k && x.t_s < k + 3.0 && !x.commanded)
                .count() as u64,
        }
    });
    let c = s.safety();
    let safety = SafetyReport {
        safe_entries: c.safe_entries,
        landings: c.landings,
        commands_limited: c.commands_limited,
        missing: c.missing,
        stale: c.stale,
        non_finite: c.non_finite,
        autopilot_failsafes: extra.get(EXTRA_FAILSAFE_ENTRIES).copied().unwrap_or(0.0) as u64,
    };
    let flag = |k: usize| extra.get(k).is_some_and(|v| *v != 0.0);
    VehicleSummary {
        vehicle: i,
        gains,
        position_config,
        hover_m: hover.into(),
        hover_rms_mm: hover_rms * 1e3,
        hover_rms_xyz_mm: [axis(0), axis(1), axis(2)],
        hover_max_mm: hover_max * 1e3,
        vision_hover_rms_mm: vision_rms * 1e3,
        hover_samples: hover_n,
        estimate_error_rms_mm: est_rms * 1e3,
        gust_recovery_s,
        gust_peak_mm,
        tour_rms_mm,
        safety_events: safety.safe_entries
            + safety.landings
            + safety.commands_limited
            + safety.autopilot_failsafes,
        safety,
        landed: flag(EXTRA_ON_GROUND) && !flag(EXTRA_ARMED),
        touchdowns: extra.get(EXTRA_TOUCHDOWNS).copied().unwrap_or(0.0) as u64,
        touchdown_speed_m_s: extra.get(EXTRA_TOUCHDOWN_SPEED).copied().unwrap_or(0.0),
        latency_exposure_to_command_us: latency,
        estimator: *s.estimator().counters(),
        ticks: *s.counters(),
        kill_camera,
        released_at_s: s
            .released_ns()
            .map(|r| r.saturating_sub(start_ns) as f64 * 1e-9),
    }
}

fn write_plots(
    dir: &Path,
    samples: &[Vec<Sample>],
    summary: &QuadrotorSummary,
) -> Result<(), QuadrotorError> {
    std::fs::create_dir_all(dir).map_err(|e| QuadrotorError::Output {
        path: dir.to_owned(),
        reason: e.to_string(),
    })?;
    let line = |name: String, s: &[Sample], f: &dyn Fn(&Sample) -> f64| {
        Line::new(name, s.iter().map(|x| (x.t_s, f(x))).collect())
    };
    let mut panels = Vec::new();
    for (k, axis) in ["x", "y", "z"].iter().enumerate() {
        let mut lines = Vec::new();
        for (i, s) in samples.iter().enumerate() {
            lines.push(line(format!("vehicle {i} truth"), s, &|x| x.truth[k]));
            lines.push(line(format!("vehicle {i} reference"), s, &|x| {
                x.reference[k]
            }));
        }
        panels.push(Panel {
            title: String::new(),
            y_label: (*axis).into(),
            y_unit: "m".into(),
            lines,
        });
    }
    let title = format!(
        "servo quadrotor: {} vehicle(s), {} cameras at {} Hz{}{}{}",
        samples.len(),
        summary.cameras,
        summary.camera_rate_hz,
        summary
            .gust_n
            .map_or(String::new(), |g| format!(", gust {g} N")),
        summary
            .kill_camera_at_s
            .map_or(String::new(), |k| format!(", camera 0 killed at {k:.1} s")),
        summary
            .lose_cameras_at_s
            .map_or(String::new(), |k| format!(", all cameras lost at {k:.1} s")),
    );
    let fig = Figure {
        title: title.clone(),
        x_label: "time".into(),
        x_unit: "s".into(),
        panels,
    };
    let save = |fig: &Figure, name: &str| {
        fig.save(&dir.join(name))
            .map_err(|e| QuadrotorError::Output {
                path: e.path,
                reason: e.reason,
            })
    };
    save(&fig, "quadrotor_position.svg")?;
    let mut err_lines = Vec::new();
    let mut est_lines = Vec::new();
    for (i, s) in samples.iter().enumerate() {
        err_lines.push(line(
            format!("vehicle {i} |truth − reference|"),
            s,
            &|x| (x.truth - x.reference).norm() * 1e3,
        ));
        est_lines.push(line(format!("vehicle {i} |estimate − truth|"), s, &|x| {
            (x.estimate - x.truth).norm() * 1e3
        }));
    }
    let fig = Figure {
        title,
        x_label: "time".into(),
        x_unit: "s".into(),
        panels: vec![
            Panel {
                title: "position error (truth)".into(),
                y_label: "error".into(),
                y_unit: "mm".into(),
                lines: err_lines,
            },
            Panel {
                title: "vision estimate error (latency included)".into(),
                y_label: "error".into(),
                y_unit: "mm".into(),
                lines: est_lines,
            },
        ],
    };
    save(&fig, "quadrotor_error.svg")?;
    write_samples(&dir.join("quadrotor_samples.csv"), samples)
}

/// Every loop tick of every vehicle as CSV (truth, estimate, reference; m).
fn write_samples(path: &Path, samples: &[Vec<Sample>]) -> Result<(), QuadrotorError> {
    let mut text = String::from(
        "t_s,vehicle,phase,commanded,truth_x,truth_y,truth_z,est_x,est_y,est_z,ref_x,ref_y,ref_z\n",
    );
    for (i, s) in samples.iter().enumerate() {
        for x in s {
            let phase = match x.phase {
                Phase::Takeoff => "takeoff",
                Phase::Settle => "settle",
                Phase::Waypoints => "waypoints",
                Phase::Hover => "hover",
            };
            text.push_str(&format!(
                "{:.4},{i},{phase},{},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5},{:.5}\n",
                x.t_s,
                u8::from(x.commanded),
                x.truth.x,
                x.truth.y,
                x.truth.z,
                x.estimate.x,
                x.estimate.y,
                x.estimate.z,
                x.reference.x,
                x.reference.y,
                x.reference.z
            ));
        }
    }
    std::fs::write(path, text).map_err(|e| QuadrotorError::Output {
        path: path.to_owned(),
        reason: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_are_checked_with_their_flag() {
        let mut o = QuadrotorOptions::new("ocellus".into());
        o.vehicles = 3;
        assert!(
            o.validate()
                .unwrap_err()
                .to_string()
                .contains("--vehicles 3")
        );
        let mut o = QuadrotorOptions::new("ocellus".into());
        o.gust_n = Some(f64::NAN);
        assert!(o.validate().unwrap_err().to_string().contains("--gust"));
        let mut o = QuadrotorOptions::new("ocellus".into());
        o.kill_camera_at_s = Some(-1.0);
        assert!(
            o.validate()
                .unwrap_err()
                .to_string()
                .contains("--kill-camera-at-s")
        );
        QuadrotorOptions::new("ocellus".into()).validate().unwrap();
    }

    #[test]
    fn the_two_vehicles_fly_different_gains_apart() {
        let (a, ga) = gains(0);
        let (b, gb) = gains(1);
        assert_ne!(a, b);
        assert!(gb.xy_p > ga.xy_p && gb.vel_xy.kp > ga.vel_xy.kp);
        ocellus_control::position::PositionController::new(gb).unwrap();
        let (_, h0) = start_and_hover(0, 2);
        let (_, h1) = start_and_hover(1, 2);
        assert!((h0 - h1).norm() >= 0.8 - 1e-12);
        for p in tour() {
            assert_eq!(p.x, 0.0, "tours stay clear of the other vehicle");
        }
    }
}

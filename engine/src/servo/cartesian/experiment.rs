//! The live experiment: session, registration, target acquisition and the 50 Hz loop
//! ([`super::servo_loop`], shared with `ocellus demo`), shutdown, summary. The steps are
//! in [`super`]'s docs.

use iceoryx2::prelude::ipc;
use nalgebra::Vector3;
use ocellus_clock::MonotonicClock;
use ocellus_control::loop_runner::{LoopConfig, LoopRunner};
use ocellus_control::trajectory::Reference;
use serde::Serialize;

use super::controller::{ControllerConfig, SafetyReport};
use super::report::{self, ErrorStats, Sample};
use super::servo_loop::{LoopHost, LoopSetup, ServoLoop};
use super::vision::VisionReader;
use super::{
    CartesianError, CartesianOptions, GANTRY_ENTITY, LOOP_RATE_HZ, Layout, MAX_AGE_FRAMES, Mode,
    RIG_NAME, TARGET_ENTITY, TOOL_BODY, TargetKind, perturbation_directions, write_json,
};
use crate::metrics::Percentiles;
use crate::servo::registration::{
    self, RegistrationError, RegistrationPair, RegistrationPlan, RegistrationRig, RigTick,
    RobotFromWorld,
};
use crate::servo::session::{Session, SessionSpec};
use crate::servo::tracks::TracksClient;
use crate::sim::gantry::EXTRA_ENCODER_M;
use crate::sim::link::SimLink;
use crate::sim::service::WorldSubscriber;
use crate::wire::sim::SimWorldMessage;
use ocellus_control::actuator::Actuator;

/// Longest wait for the target and the tool after registration, s.
pub const ACQUIRE_TIMEOUT_S: f64 = 5.0;

/// Grey-level noise of the synthetic cameras (the sim-world test's setting).
pub const CAMERA_NOISE_SIGMA: f64 = 1.0;

/// How the registration went, and how wrong the estimate in use is.
#[derive(Debug, Clone, Serialize)]
pub struct RegistrationSummary {
    /// Points visited.
    pub points: usize,
    /// RMS residual of the fit, mm.
    pub residual_rms_mm: f64,
    /// Time the routine took, s.
    pub duration_s: f64,
    /// The fitted estimate against the sim's true placement: rotation, degrees.
    pub estimate_rotation_error_deg: f64,
    /// … and the distance it misplaces the workspace centre by, mm.
    pub estimate_error_at_centre_mm: f64,
    /// Deliberate rotation error applied, degrees.
    pub applied_rotation_deg: f64,
    /// Deliberate translation error applied (at the registration centroid), mm.
    pub applied_translation_mm: f64,
    /// Axis of the applied rotation, robot frame.
    pub applied_axis: [f64; 3],
    /// The estimate in use against the truth: rotation, degrees.
    pub used_rotation_error_deg: f64,
    /// … and its error at the workspace centre, mm.
    pub used_error_at_centre_mm: f64,
    /// The recorded pairs.
    pub pairs: Vec<RegistrationPair>,
}

/// The gantry controller's own counters at the end.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct GantryReport {
    /// Tip references it received.
    pub commands_received: u64,
    /// Holds for lack of commands.
    pub link_timeouts: u64,
    /// Holding at the end.
    pub holding_at_end: bool,
}

/// What happened after every camera was killed (`--kill-cameras-at-s`).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct VisionLossReport {
    /// When, s into the loop.
    pub at_s: f64,
    /// Loop ticks after it on which the controller held.
    pub hold_ticks: u64,
    /// Ticks after it, for comparison.
    pub ticks: u64,
    /// Commands computed from measurements later than the age bound after the loss
    /// (there can be none: no camera is left to expose one).
    pub commands_after_age_bound: u64,
    /// Largest true tip displacement from where it was 0.5 s after the loss, mm.
    pub tip_drift_mm: f64,
}

/// Fusion counters of the session.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct FusionCounters {
    /// Frame sets fused.
    pub sets: u64,
    /// Sets with every camera.
    pub complete: u64,
    /// Sets with some camera missing.
    pub partial: u64,
    /// Sets dropped (< 2 cameras).
    pub dropped: u64,
}

/// The experiment's summary (`--summary FILE.json`; keys in `docs/SERVO.md`).
#[derive(Debug, Clone, Serialize)]
pub struct CartesianSummary {
    /// `open` or `closed`.
    pub mode: Mode,
    /// `static` or `circle`.
    pub target: TargetKind,
    /// Seconds of the loop.
    pub seconds: f64,
    /// Cameras.
    pub cameras: usize,
    /// Camera trigger rate, Hz.
    pub camera_rate_hz: f64,
    /// RMS true tracking error after the settling window, mm.
    pub rms_tracking_error_mm: f64,
    /// Largest true tracking error after the settling window, mm.
    pub max_tracking_error_mm: f64,
    /// Mean true tracking error over the last 2 s, mm.
    pub steady_state_error_mm: f64,
    /// Path length of the true target over the loop, mm (`--target circle`: 63 mm/s).
    pub target_travel_mm: f64,
    /// First time from which the true error stays within the band, s (null: never).
    pub settling_time_s: Option<f64>,
    /// The settling window, s.
    pub settle_window_s: f64,
    /// The settling band, mm.
    pub settle_band_mm: f64,
    /// True tracking error statistics after the settling window.
    pub tracking_error_mm: ErrorStats,
    /// Vision-measured `|target − tip|` after the settling window.
    pub vision_error_mm: ErrorStats,
    /// Loop ticks per second.
    pub loop_hz: f64,
    /// 99th percentile of the loop's wake-up lateness, µs.
    pub loop_jitter_us_p99: f64,
    /// Largest wake-up lateness, µs.
    pub loop_jitter_us_max: f64,
    /// Loop ticks run.
    pub loop_ticks: u64,
    /// Ticks skipped by overruns.
    pub loop_skipped_ticks: u64,
    /// Hold ticks plus ticks on which a command limit bit.
    pub safety_events: u64,
    /// The safety breakdown.
    pub safety: SafetyReport,
    /// RMS residual of the registration fit, mm.
    pub registration_residual_mm: f64,
    /// The registration.
    pub registration: RegistrationSummary,
    /// Mid-exposure of the measurement → command sent, µs.
    pub latency_exposure_to_command_us: Percentiles,
    /// References computed from fresh measurements and sent.
    pub commands_sent: u64,
    /// Hold references sent.
    pub holds_sent: u64,
    /// The gantry controller's counters.
    pub gantry: GantryReport,
    /// After the injected vision loss, if any.
    pub vision_loss: Option<VisionLossReport>,
    /// Fusion counters.
    pub fusion: FusionCounters,
    /// Capture-process restarts per camera.
    pub capture_restarts: Vec<u32>,
    /// Files of the session left in /dev/shm.
    pub shm_leftovers: usize,
    /// The per-tick record (for the plot; not serialised).
    #[serde(skip)]
    pub samples: Vec<Sample>,
}

/// The live rig the registration routine drives.
struct LiveRig<'a> {
    session: &'a mut Session,
    link: &'a mut SimLink<Reference>,
    runner: &'a mut LoopRunner<MonotonicClock>,
    reader: &'a mut VisionReader,
    world: &'a mut SimWorldMessage,
    tool_offset_m: Vector3<f64>,
    encoder_tip: Option<Vector3<f64>>,
}

impl LiveRig<'_> {
    /// The gantry's reported encoder-FK tip from the newest world state. The sim has no
    /// separate robot-status channel; these are the controller's encoder readings (counts
    /// × resolution), never the true axis positions.
    fn refresh_encoders(&mut self) -> Result<(), crate::sim::SimError> {
        if self.session.world().latest(self.world)?
            && let Some(g) = self.world.entities().get(GANTRY_ENTITY as usize)
        {
            let e = &g.extra[EXTRA_ENCODER_M..EXTRA_ENCODER_M + 3];
            self.encoder_tip = Some(Vector3::new(e[0], e[1], e[2]) + self.tool_offset_m);
        }
        Ok(())
    }
}

impl RegistrationRig for LiveRig<'_> {
    fn tick(&mut self, reference: &Reference) -> Result<RigTick, RegistrationError> {
        let rig = |e: &dyn std::fmt::Display| RegistrationError::Rig(e.to_string());
        let t = self.runner.wait_next();
        self.session.poll().map_err(|e| rig(&e))?;
        self.link.send(reference).map_err(|e| rig(&e))?;
        let vision = match self.session.tracks().latest().map_err(|e| rig(&e))? {
            Some(msg) => {
                let s = self.reader.read(&msg);
                s.tip.map(|p| (s.exposure_ns, p))
            }
            None => None,
        };
        self.refresh_encoders().map_err(|e| rig(&e))?;
        Ok(RigTick {
            now_ns: t.now_ns,
            vision_tip_world: vision,
            encoder_tip_robot: self.encoder_tip,
        })
    }
}

/// The experiment's session as the loop's host: its children are checked every tick, and
/// `--kill-cameras-at-s` SIGKILLs every camera once.
struct ExperimentHost<'a> {
    session: &'a mut Session,
    kill_at_s: Option<f64>,
    cameras: usize,
    killed: bool,
}

impl LoopHost for ExperimentHost<'_> {
    fn poll(&mut self, _now_ns: u64, loop_t_s: Option<f64>) -> Result<bool, CartesianError> {
        self.session.poll()?;
        match (self.kill_at_s, loop_t_s) {
            (Some(at), Some(t_s)) if !self.killed && t_s >= at => {
                for i in 0..self.cameras {
                    self.session.kill_camera(i)?;
                }
                self.killed = true;
                tracing::warn!(at_s = t_s, "fault injection: every camera killed");
                Ok(true)
            }
            _ => Ok(false),
        }
    }

    fn tracks(&self) -> &TracksClient {
        self.session.tracks()
    }

    fn world(&self) -> Option<&WorldSubscriber<ipc::Service>> {
        Some(self.session.world())
    }
}

/// Everything measured inside the session (the session is shut down by the caller).
struct Measured {
    registration: RegistrationSummary,
    samples: Vec<Sample>,
    safety: SafetyReport,
    loop_hz: f64,
    jitter_p99_us: f64,
    jitter_max_us: f64,
    ticks: u64,
    skipped: u64,
    latency: Percentiles,
    commands: u64,
    holds: u64,
    gantry: GantryReport,
    vision_loss: Option<VisionLossReport>,
}

fn experiment(
    session: &mut Session,
    opts: &CartesianOptions,
    layout: &Layout,
) -> Result<Measured, CartesianError> {
    let mut link = SimLink::<Reference>::create(session.node(), session.rig_name(), GANTRY_ENTITY)?;
    let mut runner = LoopRunner::new(
        MonotonicClock,
        LoopConfig {
            rate_hz: LOOP_RATE_HZ,
        },
    )?;
    let period_s = runner.period_s();
    let tool_id = session
        .rig()
        .rigid_body_id(TOOL_BODY)
        .ok_or(CartesianError::NoToolBody(TOOL_BODY))?;
    let mut reader = VisionReader::new(layout.tool_model_as(tool_id));
    let mut world = Box::<SimWorldMessage>::default();
    let tool_offset = Vector3::from(layout.gantry.tool_offset_m);

    // 1. Registration.
    let plan = RegistrationPlan {
        points: opts.registration_points,
        ..RegistrationPlan::around(layout.centre_robot_m())
    };
    let mut rig = LiveRig {
        session,
        link: &mut link,
        runner: &mut runner,
        reader: &mut reader,
        world: &mut world,
        tool_offset_m: tool_offset,
        encoder_tip: None,
    };
    let reg = registration::run(&mut rig, &plan, period_s)?;
    if let Some(path) = &opts.save_registration {
        crate::servo::registration_file::RegistrationFile::of(
            &reg.transform,
            Some(reg.rms_m * 1e3),
            Some(reg.pairs.len() as u32),
        )
        .save(path)
        .map_err(|e| CartesianError::Output {
            path: path.clone(),
            reason: e.to_string(),
        })?;
    }
    let truth = layout.true_robot_from_world();
    let centre_world = truth.world_point(&layout.centre_robot_m());
    let (axis, dir) = perturbation_directions();
    let used: RobotFromWorld =
        if opts.registration_error_deg > 0.0 || opts.registration_error_mm > 0.0 {
            reg.transform.perturbed(
                &axis,
                opts.registration_error_deg.to_radians(),
                &(dir * opts.registration_error_mm * 1e-3),
                &reg.centroid_world_m,
            )
        } else {
            reg.transform
        };
    let registration = RegistrationSummary {
        points: reg.pairs.len(),
        residual_rms_mm: reg.rms_m * 1e3,
        duration_s: reg.duration_s,
        estimate_rotation_error_deg: reg.transform.rotation_error_rad(&truth).to_degrees(),
        estimate_error_at_centre_mm: reg.transform.error_at_m(&truth, &centre_world) * 1e3,
        applied_rotation_deg: opts.registration_error_deg,
        applied_translation_mm: opts.registration_error_mm,
        applied_axis: [axis.x, axis.y, axis.z],
        used_rotation_error_deg: used.rotation_error_rad(&truth).to_degrees(),
        used_error_at_centre_mm: used.error_at_m(&truth, &centre_world) * 1e3,
        pairs: reg.pairs.clone(),
    };
    tracing::info!(
        residual_mm = registration.residual_rms_mm,
        rotation_error_deg = registration.estimate_rotation_error_deg,
        used_error_at_centre_mm = registration.used_error_at_centre_mm,
        "registration done"
    );
    let hold_at = Reference {
        position_m: plan
            .targets_robot_m()
            .last()
            .copied()
            .unwrap_or_else(|| layout.centre_robot_m()),
        velocity_m_s: Vector3::zeros(),
    };

    // 2. Acquire target and tool while holding at the last registration point; 3. the loop.
    let (lo, hi) = layout.workspace_robot_m();
    let ticks = (opts.seconds * LOOP_RATE_HZ).round() as usize;
    let mut lp = ServoLoop::new(
        LoopSetup {
            config: ControllerConfig::new(opts.mode, lo, hi, MAX_AGE_FRAMES * session.period_ns()),
            transform: used,
            hold_at,
            target_entity: TARGET_ENTITY,
            gantry_entity: GANTRY_ENTITY,
            max_ticks: ticks,
            // A bounded experiment: its whole trace, for the plots and the summary.
            trace_ticks: ticks,
            settle_window_s: opts.settle_window_s,
            settle_band_m: opts.settle_band_mm * 1e-3,
        },
        reader,
    )?;
    let mut host = ExperimentHost {
        session,
        kill_at_s: opts.kill_cameras_at_s,
        cameras: opts.cameras,
        killed: false,
    };
    lp.acquire(&mut host, &mut link, ACQUIRE_TIMEOUT_S)?;
    for _ in 0..ticks {
        lp.tick(&mut host, &mut link)?;
    }
    let o = lp.finish();
    let samples = o.samples;
    let vision_loss = o.vision_cut_at_s.map(|at_s| {
        let after: Vec<&Sample> = samples.iter().filter(|s| s.t_s >= at_s).collect();
        let settle = samples
            .iter()
            .find(|s| s.t_s >= at_s + 0.5)
            .map(|s| s.tip_m);
        let drift = settle.map_or(f64::NAN, |p0| {
            samples
                .iter()
                .filter(|s| s.t_s >= at_s + 0.5)
                .map(|s| (s.tip_m - p0).norm())
                .fold(0.0, f64::max)
        });
        VisionLossReport {
            at_s,
            hold_ticks: after.iter().filter(|s| s.held).count() as u64,
            ticks: after.len() as u64,
            commands_after_age_bound: o.commands_after_age_bound,
            tip_drift_mm: drift * 1e3,
        }
    });
    Ok(Measured {
        registration,
        safety: o.safety,
        loop_hz: o.loop_hz,
        jitter_p99_us: o.jitter_p99_us,
        jitter_max_us: o.jitter_max_us,
        ticks: o.ticks,
        skipped: o.skipped,
        samples,
        latency: o.latency,
        commands: o.commands,
        holds: o.holds,
        gantry: o.gantry,
        vision_loss,
    })
}

/// Runs the experiment (see [`super`]): starts the session, registers, runs the loop,
/// shuts everything down, writes `--summary`/`--plots` if asked and returns the summary.
pub fn run_cartesian(opts: &CartesianOptions) -> Result<CartesianSummary, CartesianError> {
    opts.validate()?;
    let layout = Layout::new(opts.target);
    let spec = SessionSpec {
        name: RIG_NAME.into(),
        cameras: opts.cameras,
        rate_hz: opts.camera_rate_hz,
        sim: layout.sim(),
        rigid_bodies: vec![layout.tool_body()],
        exe: opts.exe.clone(),
        rig_dir: opts.rig_dir.clone(),
        noise_sigma: CAMERA_NOISE_SIGMA,
        distractors: 0,
    };
    let mut session = Session::start(&spec)?;
    let measured = experiment(&mut session, opts, &layout);
    // Shut down whatever happened; the experiment's error comes first.
    let report = session.shutdown();
    let m = measured?;
    let report = report?;
    let f = report::figures(&m.samples, opts.settle_window_s, opts.settle_band_mm * 1e-3);
    let summary = CartesianSummary {
        mode: opts.mode,
        target: opts.target,
        seconds: opts.seconds,
        cameras: opts.cameras,
        camera_rate_hz: opts.camera_rate_hz,
        rms_tracking_error_mm: f.after_window.rms_mm,
        max_tracking_error_mm: f.after_window.max_mm,
        steady_state_error_mm: f.steady_state_error_mm,
        target_travel_mm: f.target_travel_mm,
        settling_time_s: f.settling_time_s,
        settle_window_s: opts.settle_window_s,
        settle_band_mm: opts.settle_band_mm,
        tracking_error_mm: f.after_window,
        vision_error_mm: f.vision_after_window,
        loop_hz: m.loop_hz,
        loop_jitter_us_p99: m.jitter_p99_us,
        loop_jitter_us_max: m.jitter_max_us,
        loop_ticks: m.ticks,
        loop_skipped_ticks: m.skipped,
        safety_events: m.safety.events(),
        safety: m.safety,
        registration_residual_mm: m.registration.residual_rms_mm,
        registration: m.registration,
        latency_exposure_to_command_us: m.latency,
        commands_sent: m.commands,
        holds_sent: m.holds,
        gantry: m.gantry,
        vision_loss: m.vision_loss,
        fusion: FusionCounters {
            sets: report.fusion.sets,
            complete: report.fusion.assembly.complete,
            partial: report.fusion.assembly.partial,
            dropped: report.fusion.assembly.dropped,
        },
        capture_restarts: report.capture_restarts,
        shm_leftovers: report.shm_leftovers,
        samples: m.samples,
    };
    if let Some(path) = &opts.summary {
        write_json(path, &summary)?;
    }
    if let Some(dir) = &opts.plots {
        let out =
            |path: std::path::PathBuf, reason: String| CartesianError::Output { path, reason };
        std::fs::create_dir_all(dir).map_err(|e| out(dir.clone(), e.to_string()))?;
        let title = format!(
            "ocellus servo cartesian: {} loop, {} target, registration error {}° / {} mm",
            opts.mode.name(),
            opts.target.name(),
            opts.registration_error_deg,
            opts.registration_error_mm
        );
        let stem = format!("{}_{}", opts.mode.name(), opts.target.name());
        for (name, fig) in [
            ("error", report::figure(&title, &summary.samples)),
            ("paths", report::paths_figure(&title, &summary.samples)),
        ] {
            fig.save(&dir.join(format!("{stem}_{name}.svg")))
                .map_err(|e| out(e.path, e.reason))?;
        }
    }
    Ok(summary)
}

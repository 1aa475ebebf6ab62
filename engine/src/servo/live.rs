//! The servo of `ocellus run`: a rig file's `[servo]` section (`docs/RIG.md`,
//! `docs/SERVO.md` "The servo on your rig") makes the run close a Cartesian loop on the
//! `tracks` it publishes, in a thread of the run process, with the controllers of
//! `ocellus servo cartesian` and no ground truth.
//!
//! - `actuator.kind = "sim"`: a gantry of the rig's `[sim]` world (the run starts the
//!   world), commanded over the sim link by the continuous 50 Hz loop of
//!   [`crate::servo::cartesian::servo_loop`] (watchdog, PI in closed loop, workspace and
//!   speed limits). Until target and tool are tracked it holds the tip at `hold_at_m`.
//! - `actuator.kind = "grbl"`: a Grbl 1.1 gantry on a serial port, servoed look-and-move
//!   ([`crate::servo::cartesian::look_and_move`]): Grbl's planner does not take a
//!   continuous set-point stream. Nothing is sent until the target is seen; the run's end
//!   cancels a jog still running.
//!
//! The registration (world → robot) comes from the file `registration` names
//! ([`crate::servo::registration_file`]); the tool is one of the rig's rigid bodies with
//! the tip at `tip_in_body_m` in its frame. What the summary can say without truth is what
//! vision measured: the `|target − tip|` error (closed loop), the commands, holds, limits,
//! rates and the exposure → command latency.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU8, AtomicU64, Ordering};
use std::thread::JoinHandle;

use crate::rig::realtime::Role;
use std::time::{Duration, Instant};

use iceoryx2::prelude::ipc;
use nalgebra::Vector3;
use ocellus_control::grbl::Grbl;
use ocellus_control::trajectory::Reference;
use serde::Serialize;

use crate::metrics::Percentiles;
use crate::rig::Rig;
use crate::rig::servo::{ActuatorSettings, GrblActuatorSettings, ServoSettings};
use crate::rig::sim::EntitySettings;
use crate::servo::cartesian::controller::{ControllerConfig, Mode, SafetyReport};
use crate::servo::cartesian::look_and_move::{
    JogMachine, LookAndMove, LookAndMoveConfig, LookAndMoveReport,
};
use crate::servo::cartesian::report::ErrorStats;
use crate::servo::cartesian::servo_loop::{self, LoopSetup, ServoLoop, ThreadHost};
use crate::servo::cartesian::vision::{TargetRegion, ToolModel, VisionReader};
use crate::servo::cartesian::{CartesianError, LOOP_RATE_HZ};
use crate::servo::registration;
use crate::servo::registration::RobotFromWorld;
use crate::servo::registration_file::RegistrationFile;
use crate::servo::rig_registration::{
    BOX_FRACTION, JogRegistrationRig, JogSettings, SimRegistrationRig, plan_for,
};
use crate::servo::tracks::TracksClient;
use crate::sim::link::SimLink;
use crate::sim::service::WorldSubscriber;
use crate::wire::sim::SimWorldMessage;

/// The continuous loop's vision error counts from this long after acquisition, s.
pub const SETTLE_WINDOW_S: f64 = 2.0;

/// A `[servo]` section resolved against its rig: what the servo thread runs.
#[derive(Debug, Clone)]
pub struct LivePlan {
    /// The section.
    pub settings: ServoSettings,
    /// The registration file's path (resolved).
    pub registration_path: PathBuf,
    /// Its transform.
    pub transform: RobotFromWorld,
    /// The tool (body ID = its position in `[[rigid_bodies]]` + 1, as fusion numbers them).
    pub tool: ToolModel,
    /// The trigger period, ns (the age bound is counted in it).
    pub period_ns: u64,
    /// Run the guided registration first and write the registration file
    /// (`ocellus run --register`); `transform` is then a placeholder until it is done.
    pub register: bool,
    /// Sim actuator: the gantry's tool offset (tip = axes + offset), m.
    pub sim_tool_offset_m: Vector3<f64>,
    /// The longest exposure of the rig's cameras, ns.
    pub max_exposure_ns: u64,
    /// Sim actuator on a world with exactly one `target` entity: its index. The loop then
    /// reads the world's truth and reports the true `|tip − target|` beside what vision
    /// measured (the vision error is what the closed loop minimises, so it alone cannot
    /// show the loop is right).
    pub sim_target_entity: Option<u32>,
    /// The rig's `[realtime]` (the servo thread applies its `servo` settings).
    pub realtime: crate::rig::realtime::RealtimeSettings,
}

/// A refused `--register`/registration file.
#[derive(Debug, thiserror::Error)]
pub enum PlanError {
    /// The registration file.
    #[error(transparent)]
    File(#[from] crate::servo::registration_file::RegistrationFileError),
    /// No registration file yet.
    #[error(
        "{path}: no registration file yet; measure it with `ocellus run --register` \
         (or write one, docs/SERVO.md)"
    )]
    Missing {
        /// The file `[servo] registration` names.
        path: PathBuf,
    },
    /// `--register` without a tool to see.
    #[error("--register needs the tool: set [servo] tool_body (and tip_in_body_m) in {rig}")]
    NoTool {
        /// The rig file.
        rig: PathBuf,
    },
}

impl LivePlan {
    /// Resolves `settings` (the `[servo]` of `rig_file`) against its rig: reads the
    /// registration (unless `register`: the run is to measure and write it).
    pub fn new(
        settings: &ServoSettings,
        rig_file: &Rig,
        register: bool,
    ) -> Result<Self, PlanError> {
        let registration_path = rig_file.resolve(&settings.registration);
        let period_ns = rig_file.period_ns();
        let rig = rig_file.file();
        if register && settings.tool_body.is_none() {
            return Err(PlanError::NoTool {
                rig: rig_file.path().to_owned(),
            });
        }
        let transform = if register {
            RobotFromWorld::new(nalgebra::Rotation3::identity(), Vector3::zeros())
        } else if !registration_path.exists() {
            return Err(PlanError::Missing {
                path: registration_path,
            });
        } else {
            RegistrationFile::load(&registration_path)?
        };
        let sim_tool_offset_m = match &settings.actuator {
            ActuatorSettings::Sim(s) => match rig
                .sim
                .as_ref()
                .and_then(|w| w.entities.get(s.entity as usize))
            {
                Some(EntitySettings::Gantry(g)) => Vector3::from(g.tool_offset_m),
                _ => Vector3::zeros(),
            },
            ActuatorSettings::Grbl(_) => Vector3::zeros(),
        };
        let tool = match settings
            .tool_body
            .as_ref()
            .and_then(|n| rig.rigid_bodies.iter().position(|b| &b.name == n))
        {
            Some(i) => ToolModel {
                body_id: i as u32 + 1,
                tip_in_plate_m: Vector3::from(settings.tip_in_body_m),
                markers_m: rig.rigid_bodies[i]
                    .markers_m
                    .iter()
                    .map(|m| Vector3::from(*m))
                    .collect(),
            },
            // Open loop without a tool: no body has this ID, so no tip is ever read.
            None => ToolModel {
                body_id: u32::MAX,
                tip_in_plate_m: Vector3::zeros(),
                markers_m: Vec::new(),
            },
        };
        let sim_target_entity = match &settings.actuator {
            ActuatorSettings::Sim(_) => {
                let targets: Vec<u32> = rig
                    .sim
                    .iter()
                    .flat_map(|w| w.entities.iter().enumerate())
                    .filter(|(_, e)| matches!(e, EntitySettings::Target(_)))
                    .map(|(i, _)| i as u32)
                    .collect();
                (targets.len() == 1).then(|| targets[0])
            }
            ActuatorSettings::Grbl(_) => None,
        };
        Ok(LivePlan {
            settings: settings.clone(),
            registration_path,
            transform,
            tool,
            period_ns,
            register,
            sim_tool_offset_m,
            sim_target_entity,
            realtime: rig.realtime.clone(),
            max_exposure_ns: rig
                .cameras
                .iter()
                .map(|c| c.exposure_us.unwrap_or(rig.exposure.exposure_us))
                .max()
                .map_or(0, |us| u64::from(us) * 1000),
        })
    }

    fn workspace(&self) -> (Vector3<f64>, Vector3<f64>) {
        (
            Vector3::from(self.settings.workspace_min_m),
            Vector3::from(self.settings.workspace_max_m),
        )
    }

    fn reader(&self) -> VisionReader {
        let reader = VisionReader::new(self.tool.clone());
        if self.settings.target_in_workspace {
            let (min_m, max_m) = self.workspace();
            reader.with_region(TargetRegion {
                robot_from_world: self.transform,
                min_m,
                max_m,
            })
        } else {
            reader
        }
    }

    fn max_age_ns(&self) -> u64 {
        self.settings.max_age_frames * self.period_ns
    }

    /// How the actuator is named in the summary and in errors.
    pub fn actuator_name(&self) -> String {
        match &self.settings.actuator {
            ActuatorSettings::Sim(s) => format!("sim gantry (entity {})", s.entity),
            ActuatorSettings::Grbl(g) => format!("grbl {}", g.port),
        }
    }
}

/// The continuous loop's figures (sim actuator).
#[derive(Debug, Clone, Serialize)]
pub struct ContinuousReport {
    /// Seconds from the servo's start until target and tool were tracked.
    pub acquired_after_s: Option<f64>,
    /// Loop ticks per second.
    pub loop_hz: f64,
    /// 99th percentile of the wake-up lateness, µs.
    pub loop_jitter_us_p99: f64,
    /// Ticks skipped by overruns.
    pub loop_skipped_ticks: u64,
    /// References computed from fresh measurements and sent.
    pub commands_sent: u64,
    /// Hold references sent (the watchdog refused the measurements).
    pub holds_sent: u64,
    /// The safety breakdown (holds and the reasons, limits that bit).
    pub safety: SafetyReport,
    /// Mid-exposure of the measurement → command sent, µs.
    pub latency_exposure_to_command_us: Percentiles,
}

/// What `--register` measured.
#[derive(Debug, Clone, Serialize)]
pub struct RegistrationFit {
    /// Points visited.
    pub points: usize,
    /// RMS residual of the fit, mm.
    pub rms_mm: f64,
    /// Seconds the routine took.
    pub duration_s: f64,
    /// The pairs (vision world, robot), with their residuals.
    pub pairs: Vec<crate::servo::registration::RegistrationPair>,
}

/// The servo part of the run summary (`servo` in `--summary`).
#[derive(Debug, Clone, Serialize)]
pub struct LiveServoSummary {
    /// Open or closed loop.
    pub mode: Mode,
    /// The actuator, e.g. `grbl /dev/ttyUSB0`.
    pub actuator: String,
    /// The registration file used (and, with `--register`, written).
    pub registration: PathBuf,
    /// With `--register`: the guided registration's fit.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub registered: Option<RegistrationFit>,
    /// Seconds the servo ran (after acquisition, for the continuous loop).
    pub seconds: f64,
    /// What vision measured of `|target − tip|` (closed loop; with the continuous loop
    /// from [`SETTLE_WINDOW_S`] on, per tick; with look-and-move, per look from the first
    /// converged look on). Open loop: the same where the tool is tracked too; with
    /// look-and-move and no tool, `|T̂(target) − machine position|`.
    pub vision_error_mm: ErrorStats,
    /// With a sim actuator whose world has one target: the true `|tip − target|` from the
    /// sim world, per tick from [`SETTLE_WINDOW_S`] on (`null` otherwise).
    pub tracking_error_mm: Option<ErrorStats>,
    /// The continuous loop (sim actuator).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub continuous: Option<ContinuousReport>,
    /// Look-and-move (grbl actuator).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub look_and_move: Option<LookAndMoveReport>,
    /// What became of the rig's `[realtime] servo` settings in the servo thread.
    pub realtime: Vec<crate::realtime::Outcome>,
}

/// What the servo is doing, shared with the run's status line (atomics: the servo thread
/// writes once per tick without allocating or locking).
#[derive(Debug)]
pub struct ServoStatus {
    phase: AtomicU8,
    commands: AtomicU64,
    holds: AtomicU64,
    error_um: AtomicU64,
}

const PHASE_STARTING: u8 = 0;
const PHASE_REGISTERING: u8 = 1;
const PHASE_ACQUIRING: u8 = 2;
const PHASE_RUNNING: u8 = 3;

impl Default for ServoStatus {
    fn default() -> Self {
        ServoStatus {
            phase: AtomicU8::new(PHASE_STARTING),
            commands: AtomicU64::new(0),
            holds: AtomicU64::new(0),
            error_um: AtomicU64::new(u64::MAX),
        }
    }
}

impl ServoStatus {
    fn set_phase(&self, phase: u8) {
        self.phase.store(phase, Ordering::Relaxed);
    }

    /// `commands` sent (jogs, for look-and-move), `holds` (converged looks), and the
    /// newest vision error, m (NaN: none).
    fn update(&self, (commands, holds, error_m): (u64, u64, f64)) {
        self.commands.store(commands, Ordering::Relaxed);
        self.holds.store(holds, Ordering::Relaxed);
        let um = if error_m.is_finite() {
            (error_m * 1e6).round().clamp(0.0, 1e12) as u64
        } else {
            u64::MAX
        };
        self.error_um.store(um, Ordering::Relaxed);
    }

    /// The status line's part, e.g. `servo closed: 412 cmd, 0 hold, |e| 0.37 mm`.
    pub fn line(&self, mode: Mode, look_and_move: bool) -> String {
        let phase = match self.phase.load(Ordering::Relaxed) {
            PHASE_STARTING => return format!("servo {}: waiting for tracks", mode.name()),
            PHASE_REGISTERING => return format!("servo {}: registering", mode.name()),
            PHASE_ACQUIRING => "waiting for target/tool, ",
            _ => "",
        };
        let (c, h) = (
            self.commands.load(Ordering::Relaxed),
            self.holds.load(Ordering::Relaxed),
        );
        let e = match self.error_um.load(Ordering::Relaxed) {
            u64::MAX => "-".to_owned(),
            um => format!("{:.2} mm", um as f64 * 1e-3),
        };
        if look_and_move {
            format!(
                "servo {}: {phase}{c} moves, {h} converged, |e| {e}",
                mode.name()
            )
        } else {
            format!("servo {}: {phase}{c} cmd, {h} hold, |e| {e}", mode.name())
        }
    }
}

/// Longest wait for the servo thread to stop at the end of a run (a Grbl link's own
/// timeouts are added).
pub const STOP_TIMEOUT: Duration = Duration::from_secs(10);

/// The running servo thread of `ocellus run`.
#[derive(Debug)]
pub struct LiveServo {
    stop: Arc<AtomicBool>,
    status: Arc<ServoStatus>,
    mode: Mode,
    look_and_move: bool,
    stop_timeout: Duration,
    thread: Option<JoinHandle<Result<LiveServoSummary, CartesianError>>>,
}

fn iox(
    rig: &str,
    operation: &'static str,
    e: impl std::error::Error + Send + Sync + 'static,
) -> CartesianError {
    CartesianError::Session(ocellus_capture::ipc::IpcError::new(rig, operation, e).into())
}

fn continuous(
    config: &iceoryx2::config::Config,
    rig: &str,
    plan: &LivePlan,
    entity: u32,
    max_ticks: usize,
    stop: &AtomicBool,
    status: &ServoStatus,
) -> Result<LiveServoSummary, CartesianError> {
    let node = ocellus_capture::transport::create_node::<ipc::Service>(config)
        .map_err(|e| iox(rig, "create node", e))?;
    // The truth is read only from a sim world with one target (never on a real rig).
    let mut host = ThreadHost {
        tracks: TracksClient::create(&node, rig)?,
        world: match plan.sim_target_entity {
            Some(_) => Some(WorldSubscriber::create(&node, rig)?),
            None => None,
        },
        stop,
    };
    let mut link = SimLink::<Reference>::create(&node, rig, entity)?;
    let (lo, hi) = plan.workspace();
    let registered_plan;
    let (plan, registered) = if plan.register {
        if !wait_for_tracks(&host.tracks, stop)? {
            return Ok(summary(plan, None, 0.0, ErrorStats::default(), None, None));
        }
        status.set_phase(PHASE_REGISTERING);
        let world = WorldSubscriber::create(&node, rig)?;
        let mut buffer = Box::<SimWorldMessage>::default();
        let mut runner = servo_loop::runner()?;
        let mut reader = VisionReader::new(plan.tool.clone());
        let routine = plan_for(&lo, &hi, SIM_REACH_TIMEOUT_S);
        let period_s = runner.period_s();
        let mut r = SimRegistrationRig {
            runner: &mut runner,
            link: &mut link,
            tracks: &host.tracks,
            reader: &mut reader,
            world: &world,
            buffer: &mut buffer,
            entity: entity as usize,
            tool_offset_m: plan.sim_tool_offset_m,
            encoder_tip: None,
            stop,
        };
        let result = registration::run(&mut r, &routine, period_s);
        let (p, fit) = registered_with(plan, result, stop, CartesianError::from)?;
        registered_plan = p;
        (&registered_plan, Some(fit))
    } else {
        (plan, None)
    };
    let s = &plan.settings;
    let mut cfg = ControllerConfig::new(s.mode, lo, hi, plan.max_age_ns());
    cfg.kp = s.gains.kp;
    cfg.ki_per_s = s.gains.ki_per_s;
    cfg.correction_limit_m = s.gains.correction_limit_m;
    cfg.integral_zone_m = s.gains.integral_zone_m;
    cfg.max_tip_speed_m_s = s.gains.max_tip_speed_m_s;
    let hold = s.hold_at_m.map_or((lo + hi) / 2.0, Vector3::from);
    let mut lp = ServoLoop::new(
        LoopSetup {
            config: cfg,
            transform: plan.transform,
            hold_at: Reference {
                position_m: hold,
                velocity_m_s: Vector3::zeros(),
            },
            target_entity: plan.sim_target_entity.unwrap_or(u32::MAX),
            gantry_entity: if plan.sim_target_entity.is_some() {
                entity
            } else {
                u32::MAX
            },
            max_ticks,
            trace_ticks: 0,
            settle_window_s: SETTLE_WINDOW_S,
            // No settling time is reported here: no band.
            settle_band_m: f64::INFINITY,
        },
        plan.reader(),
    )?;
    let started = Instant::now();
    let mut logged = false;
    status.set_phase(PHASE_ACQUIRING);
    loop {
        match lp.acquire(&mut host, &mut link, 1.0) {
            Ok(()) => break,
            Err(CartesianError::Stopped) => {
                return Ok(summary(
                    plan,
                    registered,
                    0.0,
                    ErrorStats::default(),
                    None,
                    None,
                ));
            }
            Err(CartesianError::NotAcquired { target, tool, .. }) => {
                if !logged {
                    tracing::warn!(
                        target_tracked = target,
                        tool_tracked = tool,
                        "servo: waiting for the target and the tool (holding the tip)"
                    );
                    logged = true;
                }
            }
            Err(e) => return Err(e),
        }
    }
    let acquired_after_s = started.elapsed().as_secs_f64();
    tracing::info!(
        acquired_after_s,
        "servo: target and tool tracked, loop running"
    );
    status.set_phase(PHASE_RUNNING);
    while !stop.load(Ordering::Relaxed) {
        lp.tick(&mut host, &mut link)?;
        status.update(lp.progress());
    }
    let o = lp.finish();
    let errors = o.figures.vision_after_window;
    let truth = (o.figures.after_window.samples > 0).then_some(o.figures.after_window);
    let seconds = o.elapsed_s;
    Ok(summary(
        plan,
        registered,
        seconds,
        errors,
        Some(ContinuousReport {
            acquired_after_s: Some(acquired_after_s),
            loop_hz: o.loop_hz,
            loop_jitter_us_p99: o.jitter_p99_us,
            loop_skipped_ticks: o.skipped,
            commands_sent: o.commands,
            holds_sent: o.holds,
            safety: o.safety,
            latency_exposure_to_command_us: o.latency,
        }),
        None,
    )
    .with_truth(truth))
}

impl LiveServoSummary {
    fn with_truth(mut self, truth: Option<ErrorStats>) -> Self {
        self.tracking_error_mm = truth;
        self
    }
}

/// Look-and-move: frames exposed this long after an Idle report are the first used (the
/// status round trip and the mechanics settling; half the longest exposure is added), ns.
pub const SETTLE_AFTER_IDLE_NS: u64 = 30_000_000;
/// Look-and-move: the machine's status is checked this often while looking, ns.
pub const WATCH_INTERVAL_NS: u64 = 500_000_000;

/// Sim actuator: time to reach one registration corner, s.
pub const SIM_REACH_TIMEOUT_S: f64 = 10.0;

/// Waits until the first tracks message arrives; `false` if the run ended first.
fn wait_for_tracks(tracks: &TracksClient, stop: &AtomicBool) -> Result<bool, CartesianError> {
    while !stop.load(Ordering::Relaxed) {
        if tracks.latest()?.is_some() {
            return Ok(true);
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(false)
}

/// The run ended during `--register`: nothing was written.
fn incomplete(plan: &LivePlan) -> CartesianError {
    CartesianError::Output {
        path: plan.registration_path.clone(),
        reason: "the run ended before the registration finished; nothing was written \
                 (give --register more --seconds, or none)"
            .into(),
    }
}

/// Largest RMS residual of a registration that is written, m: the tip seen by vision
/// and the robot's own position disagree by more only when the tool is not the robot's
/// (a wrong `tool_body`, a plate that slipped) or the cameras are off.
pub const MAX_REGISTRATION_RMS_M: f64 = 0.002;
/// Largest scale error of a similarity fit to the same pairs (both sides are metres: a
/// scale off 1 means a wrong camera calibration or robot steps/mm).
pub const MAX_REGISTRATION_SCALE_ERROR: f64 = 0.01;

/// Takes the routine's `result`: writes the fitted registration to the plan's file and
/// returns the plan using it. Refuses a fit that is no registration (residual or scale
/// off) and a routine the run's end (`stop`) cut short; a failed routine's error goes
/// through `routine_err`. Nothing is written unless it is accepted.
fn registered_with(
    plan: &LivePlan,
    result: Result<registration::Registration, registration::RegistrationError>,
    stop: &AtomicBool,
    routine_err: impl FnOnce(registration::RegistrationError) -> CartesianError,
) -> Result<(LivePlan, RegistrationFit), CartesianError> {
    let reg = match result {
        Ok(reg) => reg,
        Err(_) if stop.load(Ordering::Relaxed) => return Err(incomplete(plan)),
        Err(e) => return Err(routine_err(e)),
    };
    let refuse = |reason: String| CartesianError::Output {
        path: plan.registration_path.clone(),
        reason,
    };
    if !(reg.rms_m <= MAX_REGISTRATION_RMS_M) {
        return Err(refuse(format!(
            "registration refused, nothing written: residual {:.2} mm RMS over {} points \
             (> {:.1} mm): is [servo] tool_body the robot's tool, fixed to it, and the \
             tip offset right?",
            reg.rms_m * 1e3,
            reg.pairs.len(),
            MAX_REGISTRATION_RMS_M * 1e3
        )));
    }
    let src: Vec<nalgebra::Point3<f64>> = reg
        .pairs
        .iter()
        .map(|p| nalgebra::Point3::from(p.vision_world_m))
        .collect();
    let dst: Vec<nalgebra::Point3<f64>> = reg
        .pairs
        .iter()
        .map(|p| nalgebra::Point3::from(p.encoder_robot_m))
        .collect();
    let scale = ocellus_triangulate::registration::umeyama(&src, &dst, true)
        .map(|f| f.scale)
        .map_err(|e| refuse(format!("registration refused: {e}")))?;
    if !((scale - 1.0).abs() <= MAX_REGISTRATION_SCALE_ERROR) {
        return Err(refuse(format!(
            "registration refused, nothing written: robot and cameras disagree on scale \
             by {:+.2} % (> {:.0} %): check the calibration's units and the robot's \
             steps per mm",
            (scale - 1.0) * 100.0,
            MAX_REGISTRATION_SCALE_ERROR * 100.0
        )));
    }
    RegistrationFile::of(
        &reg.transform,
        Some(reg.rms_m * 1e3),
        Some(reg.pairs.len() as u32),
    )
    .save(&plan.registration_path)
    .map_err(|e| CartesianError::Output {
        path: plan.registration_path.clone(),
        reason: e.to_string(),
    })?;
    tracing::info!(
        points = reg.pairs.len(),
        rms_mm = reg.rms_m * 1e3,
        file = %plan.registration_path.display(),
        "servo: registration measured and written"
    );
    let mut p = plan.clone();
    p.transform = reg.transform;
    p.register = false;
    Ok((
        p,
        RegistrationFit {
            points: reg.pairs.len(),
            rms_mm: reg.rms_m * 1e3,
            duration_s: reg.duration_s,
            pairs: reg.pairs.clone(),
        },
    ))
}

fn summary(
    plan: &LivePlan,
    registered: Option<RegistrationFit>,
    seconds: f64,
    vision_error_mm: ErrorStats,
    continuous: Option<ContinuousReport>,
    look_and_move: Option<LookAndMoveReport>,
) -> LiveServoSummary {
    LiveServoSummary {
        tracking_error_mm: None,
        mode: plan.settings.mode,
        actuator: plan.actuator_name(),
        registration: plan.registration_path.clone(),
        registered,
        seconds,
        vision_error_mm,
        continuous,
        look_and_move,
        realtime: Vec::new(),
    }
}

fn look_and_move(
    config: &iceoryx2::config::Config,
    rig: &str,
    plan: &LivePlan,
    g: &GrblActuatorSettings,
    grbl: &mut Grbl,
    stop: &AtomicBool,
    status: &ServoStatus,
) -> Result<LiveServoSummary, CartesianError> {
    let node = ocellus_capture::transport::create_node::<ipc::Service>(config)
        .map_err(|e| iox(rig, "create node", e))?;
    let tracks = TracksClient::create(&node, rig)?;
    let (lo, hi) = plan.workspace();
    let actuator_err = |e: &dyn std::fmt::Display| CartesianError::Actuator {
        actuator: plan.actuator_name(),
        reason: e.to_string(),
    };
    let registered_plan;
    let (plan, registered) = if plan.register {
        if !wait_for_tracks(&tracks, stop)? {
            return Ok(summary(plan, None, 0.0, ErrorStats::default(), None, None));
        }
        status.set_phase(PHASE_REGISTERING);
        let mut runner = servo_loop::runner()?;
        let mut reader = VisionReader::new(plan.tool.clone());
        let vision = || -> Result<Option<(u64, Vector3<f64>)>, String> {
            Ok(tracks.latest().map_err(|e| e.to_string())?.and_then(|m| {
                let s = reader.read(&m);
                s.tip.map(|p| (s.exposure_ns, p))
            }))
        };
        // A corner takes several jogs: each may take `move_timeout_s`, the whole edge
        // half as long again as its length at the feed.
        let feed_m_s = g.feed_mm_min / 60_000.0;
        let edge_m = (hi - lo).max() * BOX_FRACTION;
        let reach_s = g.move_timeout_s + 1.5 * edge_m / feed_m_s;
        let routine = plan_for(&lo, &hi, reach_s);
        let period_s = runner.period_s();
        let mut r = JogRegistrationRig::new(
            &mut runner,
            grbl,
            vision,
            JogSettings {
                feed_m_s,
                max_step_m: g.max_step_mm * 1e-3,
                tolerance_m: routine.settle_tolerance_m / 2.0,
                status_interval_ns: g.link.status_interval_ms * 1_000_000,
            },
            stop,
        );
        let result = registration::run(&mut r, &routine, period_s);
        if r.moving() && grbl.stop().is_ok() {
            let _ = grbl.wait_idle(Duration::from_secs(5));
        }
        let (p, fit) = registered_with(plan, result, stop, |e| actuator_err(&e))?;
        registered_plan = p;
        (&registered_plan, Some(fit))
    } else {
        (plan, None)
    };
    let mut reader = plan.reader();
    let mut lam = LookAndMove::new(LookAndMoveConfig {
        mode: plan.settings.mode,
        transform: plan.transform,
        workspace_min_m: lo,
        workspace_max_m: hi,
        feed_m_s: g.feed_mm_min / 60_000.0,
        tolerance_m: g.tolerance_mm * 1e-3,
        gain: g.gain,
        samples: g.samples,
        max_step_m: g.max_step_mm * 1e-3,
        max_age_ns: plan.max_age_ns(),
        status_interval_ns: g.link.status_interval_ms * 1_000_000,
        move_timeout_ns: (g.move_timeout_s * 1e9) as u64,
        settle_ns: SETTLE_AFTER_IDLE_NS + plan.max_exposure_ns / 2,
        // One sample per servo tick at most (the newest tracks), so a look spans
        // `samples` ticks or camera frames, whichever is slower, plus one.
        max_look_ns: plan.max_age_ns()
            + (u64::from(g.samples) + 1) * plan.period_ns.max((1e9 / LOOP_RATE_HZ) as u64),
        watch_interval_ns: WATCH_INTERVAL_NS,
    })
    .map_err(|e| CartesianError::Output {
        path: "(look-and-move histograms)".into(),
        reason: e.to_string(),
    })?;
    let mut runner = servo_loop::runner()?;
    let started = Instant::now();
    let mut result = Ok(());
    status.set_phase(PHASE_RUNNING);
    while !stop.load(Ordering::Relaxed) {
        let t = runner.wait_next();
        let sample = match tracks.latest() {
            Ok(m) => m.map(|m| reader.read(&m)),
            Err(e) => {
                result = Err(e.into());
                break;
            }
        };
        if let Err(e) = lam.tick(t.now_ns, sample.as_ref(), grbl) {
            result = Err(actuator_err(&e));
            break;
        }
        status.update(lam.progress());
    }
    // The iceoryx2 ports go first: if the robot's link hangs in what follows, the run
    // still ends with nothing of this thread left in /dev/shm.
    drop(tracks);
    drop(node);
    // Whatever ended the loop: a jog still running is cancelled (Grbl decelerates and
    // drops the queue); then the final position is asked for.
    let was_moving = lam.moving();
    let stopped = lam.stop(grbl).and_then(|()| {
        if was_moving {
            grbl.wait_idle(Duration::from_secs(5))?;
        }
        Ok(())
    });
    let _ = lam.refresh(grbl);
    result?;
    stopped.map_err(|e| actuator_err(&e))?;
    let errors = ErrorStats::of(lam.converged_errors_m().iter().copied());
    Ok(summary(
        plan,
        registered,
        started.elapsed().as_secs_f64(),
        errors,
        None,
        Some(lam.report()),
    ))
}

impl LiveServo {
    /// Starts the servo of `plan` on rig `rig`'s services (iceoryx2 `config`). A Grbl
    /// actuator's port is opened here, so a wrong port fails the start; the thread then
    /// runs until [`LiveServo::finish`] (at most `max_seconds` of samples are kept).
    pub fn start(
        config: iceoryx2::config::Config,
        rig: String,
        plan: LivePlan,
        max_seconds: Option<f64>,
    ) -> Result<Self, CartesianError> {
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let status = Arc::new(ServoStatus::default());
        let shared = status.clone();
        let mode = plan.settings.mode;
        let look_and_move_kind = matches!(plan.settings.actuator, ActuatorSettings::Grbl(_));
        let plan_realtime = plan.realtime.clone();
        // Grbl's end of a run: a jog cancel, up to 5 s for Idle, a few answers.
        let stop_timeout = match &plan.settings.actuator {
            ActuatorSettings::Grbl(g) => {
                STOP_TIMEOUT + Duration::from_millis(5_000 + 4 * g.link.response_timeout_ms)
            }
            ActuatorSettings::Sim(_) => STOP_TIMEOUT,
        };
        // The loop runs until the run stops; its figures cover every tick in constant
        // memory (no per-tick trace is kept), whatever the run's length.
        let max_ticks = max_seconds.map_or(usize::MAX, |s| (s * LOOP_RATE_HZ).ceil() as usize + 1);
        let body: Box<dyn FnOnce() -> Result<LiveServoSummary, CartesianError> + Send> =
            match plan.settings.actuator.clone() {
                ActuatorSettings::Sim(s) => Box::new(move || {
                    continuous(&config, &rig, &plan, s.entity, max_ticks, &flag, &shared)
                }),
                ActuatorSettings::Grbl(g) => {
                    let mut grbl =
                        Grbl::open(&g.port, g.link).map_err(|e| CartesianError::Actuator {
                            actuator: plan.actuator_name(),
                            reason: e.to_string(),
                        })?;
                    tracing::info!(
                        port = %g.port,
                        version = grbl.version().unwrap_or("?"),
                        "servo: Grbl connected (look-and-move)"
                    );
                    Box::new(move || {
                        look_and_move(&config, &rig, &plan, &g, &mut grbl, &flag, &shared)
                    })
                }
            };
        let realtime = plan_realtime;
        let thread = std::thread::Builder::new()
            .name("servo".into())
            .spawn(move || {
                let outcomes = crate::realtime::apply_thread(&realtime, Role::Servo, "servo");
                crate::realtime::log(&outcomes);
                body().map(|mut s| {
                    s.realtime = outcomes;
                    s
                })
            })
            .map_err(|e| CartesianError::Output {
                path: "(servo thread)".into(),
                reason: e.to_string(),
            })?;
        Ok(LiveServo {
            stop,
            status,
            mode,
            look_and_move: look_and_move_kind,
            stop_timeout,
            thread: Some(thread),
        })
    }

    /// The live status line's part for the servo.
    pub fn status_line(&self) -> String {
        self.status.line(self.mode, self.look_and_move)
    }

    /// Whether the thread has ended (on its own: an error, which [`LiveServo::finish`]
    /// returns).
    pub fn ended(&self) -> bool {
        self.thread.as_ref().is_none_or(JoinHandle::is_finished)
    }

    /// Stops the servo and returns its figures or its error.
    pub fn finish(mut self) -> Result<LiveServoSummary, CartesianError> {
        self.stop.store(true, Ordering::Relaxed);
        let deadline = Instant::now() + self.stop_timeout;
        while !self.ended() && Instant::now() < deadline {
            std::thread::sleep(Duration::from_millis(5));
        }
        if !self.ended() {
            // Blocked on the robot's link (a serial port that stopped answering): the
            // run ends without it; the process exit closes the port.
            self.thread = None;
            return Err(CartesianError::Output {
                path: "(servo thread)".into(),
                reason: format!("did not stop within {} s", self.stop_timeout.as_secs()),
            });
        }
        match self.thread.take().map(JoinHandle::join) {
            Some(Ok(r)) => r,
            _ => Err(CartesianError::Output {
                path: "(servo thread)".into(),
                reason: "it panicked".into(),
            }),
        }
    }
}

impl Drop for LiveServo {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take()
            && t.is_finished()
        {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::RigFile;
    use ocellus_control::grbl::GrblConfig;
    use std::path::Path;

    fn rig_file(servo: &str) -> Result<RigFile, String> {
        let text = format!(
            "name = \"r\"\ncalibration = \"c.toml\"\n\
             [[rigid_bodies]]\nname = \"tool\"\nmarkers_m = [[0.0, 0.0, 0.0], [0.05, 0.0, 0.0], [0.0, 0.04, 0.0]]\n\
             [[cameras]]\nname = \"a\"\n[cameras.source]\nkind = \"synthetic\"\n\
             [servo]\n{servo}"
        );
        toml::from_str::<RigFile>(&text).map_err(|e| e.to_string())
    }

    const BASE: &str = "mode = \"closed\"\nregistration = \"reg.toml\"\ntool_body = \"tool\"\n\
                        workspace_min_m = [0.0, 0.0, 0.0]\nworkspace_max_m = [0.3, 0.3, 0.2]\n";

    fn check(servo: &str) -> Result<(), String> {
        let f = rig_file(servo)?;
        f.servo
            .as_ref()
            .ok_or("no servo")?
            .validate(&f)
            .map_err(|e| e.to_string())
    }

    #[test]
    fn a_grbl_section_parses_with_its_defaults_and_checks() {
        let ok = format!("{BASE}[servo.actuator]\nkind = \"grbl\"\nport = \"/dev/ttyUSB0\"\n");
        check(&ok).unwrap();
        let f = rig_file(&ok).unwrap();
        let ActuatorSettings::Grbl(g) = &f.servo.as_ref().unwrap().actuator else {
            panic!("not grbl");
        };
        assert_eq!(g.feed_mm_min, 600.0);
        assert_eq!(g.link, GrblConfig::default());
        let with_link = format!("{ok}[servo.actuator.link]\nbaud = 250000\n");
        let f = rig_file(&with_link).unwrap();
        let ActuatorSettings::Grbl(g) = &f.servo.as_ref().unwrap().actuator else {
            panic!("not grbl");
        };
        assert_eq!(g.link.baud, 250_000);
        assert_eq!(g.link.rx_buffer_bytes, 128);
    }

    fn plan_in(dir: &Path) -> LivePlan {
        let f = rig_file(&format!(
            "{BASE}[servo.actuator]\nkind = \"grbl\"\nport = \"/dev/ttyUSB0\"\n"
        ))
        .unwrap();
        LivePlan {
            settings: f.servo.unwrap(),
            registration_path: dir.join("reg.toml"),
            transform: RobotFromWorld::new(nalgebra::Rotation3::identity(), Vector3::zeros()),
            tool: ToolModel {
                body_id: 1,
                tip_in_plate_m: Vector3::zeros(),
                markers_m: Vec::new(),
            },
            period_ns: 10_000_000,
            register: true,
            sim_tool_offset_m: Vector3::zeros(),
            max_exposure_ns: 1_000_000,
            sim_target_entity: None,
            realtime: Default::default(),
        }
    }

    /// A registration from the 8 corners of a ±`half` m box, the vision side scaled by
    /// `scale` and shifted by `noise` on one corner.
    fn registration_of(half: f64, scale: f64, noise: f64) -> registration::Registration {
        let truth = RobotFromWorld::new(
            nalgebra::Rotation3::from_axis_angle(&Vector3::z_axis(), 0.3),
            Vector3::new(0.1, 0.2, -0.5),
        );
        let mut vision = Vec::new();
        let mut robot = Vec::new();
        for i in 0..8 {
            let r = Vector3::new(
                if i & 1 == 0 { -half } else { half },
                if i & 2 == 0 { -half } else { half },
                if i & 4 == 0 { -half } else { half },
            ) + Vector3::new(0.15, 0.15, -0.05);
            let mut w = truth.world_point(&r) * scale;
            if i == 3 {
                w.x += noise;
            }
            vision.push(w);
            robot.push(r);
        }
        let (transform, rms_m, residuals) = registration::fit(&vision, &robot).unwrap();
        registration::Registration {
            transform,
            rms_m,
            pairs: vision
                .iter()
                .zip(&robot)
                .zip(&residuals)
                .map(|((v, e), r)| registration::RegistrationPair {
                    vision_world_m: (*v).into(),
                    encoder_robot_m: (*e).into(),
                    residual_mm: r * 1e3,
                    vision_spread_mm: 0.0,
                })
                .collect(),
            centroid_world_m: Vector3::zeros(),
            duration_s: 1.0,
        }
    }

    /// `registered_with` for a routine that finished while the run went on.
    fn accept(
        plan: &LivePlan,
        reg: &registration::Registration,
    ) -> Result<(LivePlan, RegistrationFit), CartesianError> {
        registered_with(
            plan,
            Ok(reg.clone()),
            &AtomicBool::new(false),
            CartesianError::from,
        )
    }

    #[test]
    fn a_good_registration_is_written_and_a_bad_one_is_refused_and_not() {
        let dir = tempfile::tempdir().unwrap();
        let plan = plan_in(dir.path());
        let path = dir.path().join("reg.toml");
        // Noise of a tool that is not the robot's: 30 mm on one corner.
        let e = accept(&plan, &registration_of(0.06, 1.0, 0.03)).unwrap_err();
        assert!(e.to_string().contains("residual"), "{e}");
        assert!(!path.exists());
        // Vision 3 % larger than the robot (a calibration in the wrong units would be
        // far more): the rigid residual is small, the scale is not.
        let reg = registration_of(0.01, 1.03, 0.0);
        assert!(reg.rms_m < MAX_REGISTRATION_RMS_M, "{}", reg.rms_m);
        let e = accept(&plan, &reg).unwrap_err();
        assert!(e.to_string().contains("scale"), "{e}");
        assert!(!path.exists());
        // A good one is written, and read back the same.
        let good = registration_of(0.06, 1.0, 0.0002);
        let (p, fit) = accept(&plan, &good).unwrap();
        assert!(!p.register && fit.points == 8);
        let back = RegistrationFile::load(&path).unwrap();
        assert!(back.rotation_error_rad(&good.transform) < 1e-9);
    }

    #[test]
    fn bad_sections_name_the_field() {
        let grbl = "[servo.actuator]\nkind = \"grbl\"\nport = \"/dev/ttyUSB0\"\n";
        let cases = [
            (
                BASE.replace("tool_body = \"tool\"\n", "") + grbl,
                "servo.tool_body",
            ),
            (
                BASE.replace("\"tool\"", "\"wand\"") + grbl,
                "servo.tool_body = \"wand\"",
            ),
            (
                BASE.replace("0.3, 0.3, 0.2", "0.3, -0.3, 0.2") + grbl,
                "servo.workspace_max_m",
            ),
            (
                format!("{BASE}hold_at_m = [1.0, 0.1, 0.1]\n{grbl}"),
                "servo.hold_at_m",
            ),
            (
                format!("{BASE}{grbl}gain = 1.5\n"),
                "servo.actuator.gain = 1.5",
            ),
            (
                format!("{BASE}{grbl}feed_mm_min = 5000.0\n"),
                "servo.actuator.feed_mm_min",
            ),
            (
                format!("{BASE}{grbl}samples = 0\n"),
                "servo.actuator.samples",
            ),
            (
                format!("{BASE}{grbl}max_step_mm = 500.0\n"),
                "servo.actuator.max_step_mm",
            ),
            (
                format!("{BASE}{grbl}[servo.actuator.link]\nbaud = 0\n"),
                "servo.actuator.link",
            ),
            (
                format!("{BASE}[servo.actuator]\nkind = \"sim\"\nentity = 1\n"),
                "servo.actuator.kind = \"sim\": a sim gantry is only seen",
            ),
            (
                format!("{BASE}[servo.gains]\ncorrection_limit_m = 0.0\n{grbl}"),
                "servo.gains.correction_limit_m = 0.0",
            ),
            (
                BASE.replace(
                    "workspace_min_m = [0.0, 0.0, 0.0]",
                    "workspace_min_m = [0.0, nan, 0.0]",
                ) + grbl,
                "servo.workspace_min_m",
            ),
            (
                format!("{BASE}[servo.gains]\nkp = -1.0\n{grbl}"),
                "servo.gains.kp",
            ),
        ];
        for (text, needle) in cases {
            let e = check(&text).unwrap_err();
            assert!(e.contains(needle), "{needle:?} not in {e:?}");
        }
        // Unknown keys are refused by the parser, in the actuator as elsewhere.
        for text in [
            format!("{BASE}{grbl}speed = 3\n"),
            format!("{BASE}colour = 1\n{grbl}"),
            format!("{BASE}[servo.actuator]\nkind = \"mavlink\"\n"),
        ] {
            assert!(rig_file(&text).is_err(), "{text}");
        }
        // Open loop needs no tool.
        check(
            &(BASE
                .replace("closed", "open")
                .replace("tool_body = \"tool\"\n", "")
                + grbl),
        )
        .unwrap();
    }

    #[test]
    fn the_sim_gantry_example_loads_and_asks_for_its_registration() {
        let path =
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/rigs/sim_gantry/rig.toml");
        assert_eq!(Rig::load(&path).unwrap().camera_names().count(), 3);
        // Without the file (it is measured, not shipped): the error says how to get it.
        let dir = tempfile::tempdir().unwrap();
        let copy = dir.path().join("rig.toml");
        std::fs::copy(&path, &copy).unwrap();
        std::fs::copy(
            path.with_file_name("calibration.toml"),
            dir.path().join("calibration.toml"),
        )
        .unwrap();
        let rig = Rig::load(&copy).unwrap();
        let servo = rig.file().servo.as_ref().unwrap();
        let e = LivePlan::new(servo, &rig, false).unwrap_err().to_string();
        assert!(
            e.contains("registration.toml") && e.contains("--register"),
            "{e}"
        );
        let plan = LivePlan::new(servo, &rig, true).unwrap();
        assert_eq!(plan.tool.body_id, 2);
        assert_eq!(plan.registration_path, dir.path().join("registration.toml"));
    }
}

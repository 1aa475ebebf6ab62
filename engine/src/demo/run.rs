//! `ocellus demo`: writes the demo rig (calibration + rig file) to a temporary directory,
//! starts one capture process per camera, runs the fusion stage for `--seconds`, and
//! reports rates, latency and accuracy against the scene's ground truth.

use std::path::{Path, PathBuf};

use ocellus_clock::monotonic_ns;
use ocellus_triangulate::calibration_file::Calibration;
use serde::Serialize;

use crate::demo::accuracy::{Accuracy, AccuracyReport};
use crate::demo::servo::{DemoServo, DemoServoSummary};
use crate::fusion::pipeline::FusionPipeline;
use crate::fusion::stage::{self, Status};
use crate::launch::generated::{self, GeneratedRigError};
use crate::launch::{Hooks, Launch, LaunchError, LaunchSpec, RecordSpec};
use crate::metrics::LatencySummary;
use crate::rig::sim::SimSettings;
use crate::rig::{
    DetectionMode, DetectionSettings, ExposureSettings, FusionSettings, RigFile, RigidBodySettings,
    SceneSettings, TransportSettings, TriggerSettings,
};
use crate::sim::cameras::{demo_cameras, synthetic_camera_settings};
use crate::sim::mocap::{BODY_MARKERS_M, DemoScene};
use crate::wire::TracksMessage;

/// Trigger rate of the demo, Hz.
pub const DEMO_RATE_HZ: f64 = 100.0;

/// Frame sets at the start left out of the statistics (0.5 s: capture start-up, track
/// confirmation).
pub const WARMUP_SETS: u64 = 50;

/// Frame-set tolerance of the demo rig, µs (`[fusion] max_skew_us`): a fifth of the
/// trigger period, well above the cameras' 0–300 µs trigger skew.
pub const DEMO_MAX_SKEW_US: u32 = 2000;

/// Most cameras of the demo ring: 16 (the frame-set assembly's limit). One capture
/// process renders each at 100 Hz; beyond 4 a 2-core machine runs short of CPU (the
/// status line and the summary show the fused rate and the drops it reaches).
pub const DEMO_MAX_CAMERAS: usize = crate::fusion::assembly::MAX_CAMERAS;

/// How long to wait for the first frame set before giving up.
pub const FIRST_SET_TIMEOUT_NS: u64 = 20_000_000_000;

/// What to run.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// Seconds of tracking after the first frame set.
    pub seconds: f64,
    /// Number of cameras (2–[`DEMO_MAX_CAMERAS`]), on a ring around the volume.
    pub cameras: usize,
    /// The `ocellus` executable to start capture processes from.
    pub exe: PathBuf,
    /// Write the summary JSON here.
    pub summary: Option<PathBuf>,
    /// Keep the generated rig directory here instead of a temporary one.
    pub rig_dir: Option<PathBuf>,
    /// Record the session (detections, tracks, settings, calibration) into this
    /// directory (`docs/RECORDING.md`); it must not hold a recording yet.
    pub record: Option<PathBuf>,
    /// With `record`: also record every camera's raw frames into `DIR/frames`
    /// (`docs/RECORDING.md`, "Raw frames of a session").
    pub record_frames: bool,
    /// Run the gantry and its closed loop ([`crate::demo::servo`]); `--no-servo` clears it.
    pub servo: bool,
    /// Free markers of the scene (1–[`crate::sim::mocap::MAX_FREE_MARKERS`]; default 3,
    /// [`crate::sim::mocap::DemoScene::free_marker`]).
    pub markers: usize,
    /// Outputs to run (`--natnet`, `--vrpn`, `--ros2`: each kind's defaults, on
    /// loopback; docs/OUTPUTS.md).
    pub outputs: Vec<crate::rig::outputs::OutputSettings>,
    /// MAVLink vehicles (`--mavlink-pose`: the demo body's pose as external vision;
    /// docs/VEHICLES.md).
    pub vehicles: Vec<crate::rig::vehicles::VehicleSettings>,
    /// Takes started and stopped from the web UI go into this directory (`--takes DIR`:
    /// `DIR/take-001`, …; docs/UI.md "Recording").
    pub takes: Option<PathBuf>,
}

/// Errors of the demo.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// Bad options.
    #[error("demo: {0}")]
    Options(String),
    /// Writing the rig failed.
    #[error("demo rig: {0}")]
    Rig(#[from] GeneratedRigError),
    /// Bringing the rig up or down failed, or a part of it failed while it ran.
    #[error(transparent)]
    Launch(#[from] LaunchError),
    /// The fusion stage failed.
    #[error(transparent)]
    Stage(#[from] stage::StageError),
    /// No frame set arrived.
    #[error(
        "no frame set arrived within {0} s: the capture processes did not publish (run \
         `ocellus capture --rig RIG --camera cam0` by hand to see why)"
    )]
    NoFrames(u64),
    /// The session recording failed.
    #[error(transparent)]
    Record(#[from] crate::recorder::SessionError),
    /// The servo loop failed.
    #[error("demo: servo: {0}")]
    Servo(#[from] crate::servo::cartesian::CartesianError),
    /// Writing the summary failed.
    #[error(transparent)]
    Summary(#[from] crate::summary::SummaryError),
}

/// The demo's summary (`--summary FILE.json`).
#[derive(Debug, Clone, Serialize)]
pub struct DemoSummary {
    /// Cameras.
    pub cameras: usize,
    /// Free markers of the scene.
    pub markers: usize,
    /// Trigger rate, Hz.
    pub trigger_hz: f64,
    /// Seconds measured (after the warm-up, to the last frame set).
    pub seconds: f64,
    /// Frame sets fused per second.
    pub fused_hz: f64,
    /// Frame sets with every camera.
    pub frames_complete: u64,
    /// Frame sets with some camera missing (fused from ≥ 2).
    pub frames_partial: u64,
    /// Frame sets dropped (< 2 cameras).
    pub frames_dropped: u64,
    /// Frames that arrived after their set was fused.
    pub frames_late: u64,
    /// Frames lost between capture and fusion, per camera (sequence gaps).
    pub camera_frames_dropped: Vec<u64>,
    /// Capture-process restarts, per camera.
    pub capture_restarts: Vec<u32>,
    /// Free-marker RMS 3-D error vs ground truth, mm.
    pub rms_error_mm: f64,
    /// Rigid-body RMS position error, mm.
    pub rigid_body_rms_mm: f64,
    /// Rigid-body RMS rotation error, degrees.
    pub rigid_body_rms_deg: f64,
    /// Free-marker ID switches.
    pub id_switches: u64,
    /// Full accuracy figures.
    pub accuracy: AccuracyReport,
    /// Latency, µs (HdrHistogram, coordinated-omission corrected at the frame period).
    pub latency_us: LatencySummary,
    /// True RMS distance of the gantry tip from its target after the servo's settling
    /// window, mm (null with `--no-servo` or a run too short for the window).
    pub servo_rms_mm: Option<f64>,
    /// The closed loop's figures (null with `--no-servo`).
    pub servo: Option<DemoServoSummary>,
    /// The outputs (`--natnet`, `--vrpn`, `--ros2`; docs/OUTPUTS.md): endpoint, clients,
    /// frames sent, send latency.
    pub outputs: Vec<crate::outputs::OutputReport>,
    /// The vehicles (`[[vehicles]]`, `demo --mavlink-pose`; docs/VEHICLES.md): endpoint,
    /// poses sent and refused, link counters, send latency.
    pub vehicles: Vec<crate::outputs::OutputReport>,
    /// Files of this run left in /dev/shm after shutdown (should be 0).
    pub shm_leftovers: usize,
    /// The rig's `[realtime]`: each setting applied or refused, and what every process's
    /// threads ran with at the end (docs/LATENCY.md).
    pub realtime: crate::realtime::RealtimeReport,
    /// The session recording, with `--record`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recording: Option<RecordingSummary>,
    /// With `--record-frames`: what each camera's frame files hold.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames: Option<crate::recorder::frames::FramesReport>,
    /// The takes recorded from the web UI (`--takes`), oldest first.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub takes: Vec<crate::recorder::takes::TakeReport>,
    /// Why the recording is incomplete (a writer stopped on an I/O error such as a full
    /// disk), `null` when it is complete or there is none. The command then exits with
    /// [`crate::recorder::EXIT_RECORDING_INCOMPLETE`].
    pub recording_incomplete: Option<String>,
}

/// What `--record` wrote.
#[derive(Debug, Clone, Serialize)]
pub struct RecordingSummary {
    /// The session directory.
    pub dir: PathBuf,
    /// Frame sets recorded (all of them, warm-up included).
    pub records: u64,
    /// Frame sets the recorder dropped (its queue was full, or its writer had stopped).
    pub dropped: u64,
    /// Of which: after its writer stopped on an I/O error.
    pub dropped_writer_stopped: u64,
    /// The writer's I/O error, if it stopped before the end.
    pub error: Option<String>,
    /// Size of the detections file, bytes.
    pub bytes: u64,
    /// Median time of one `record` call on the fusion thread, ns.
    pub record_call_p50_ns: u64,
    /// Its 99th percentile, ns.
    pub record_call_p99_ns: u64,
}

/// The demo rig as a rig file: `names` cameras (of [`demo_cameras`]) rendering the
/// demo world — the sim world `sim` (`scene.kind = "sim"`), or the analytic scene of the
/// same markers (`mocap`) without one — the demo body and, with a gantry, its tool plate
/// (`tool`, rigid body 2).
pub fn rig_file(
    names: &[String],
    sim: Option<SimSettings>,
    tool_markers_m: Option<Vec<[f64; 3]>>,
) -> RigFile {
    let mut rigid_bodies = vec![RigidBodySettings {
        name: "body".into(),
        markers_m: BODY_MARKERS_M.to_vec(),
    }];
    if let Some(markers_m) = tool_markers_m {
        rigid_bodies.push(RigidBodySettings {
            name: crate::demo::servo::TOOL_BODY.into(),
            markers_m,
        });
    }
    RigFile {
        name: "demo".into(),
        calibration: PathBuf::from("calibration.toml"),
        trigger: TriggerSettings {
            rate_hz: DEMO_RATE_HZ,
        },
        exposure: ExposureSettings { exposure_us: 1000 },
        detection: DetectionSettings {
            mode: DetectionMode::Bright,
            threshold: 100,
            ..DetectionSettings::default()
        },
        transport: TransportSettings::default(),
        scene: if sim.is_some() {
            SceneSettings::Sim
        } else {
            SceneSettings::Mocap
        },
        fusion: FusionSettings {
            max_skew_us: Some(DEMO_MAX_SKEW_US),
            min_cameras: 2,
            volume: Some(DEMO_VOLUME),
            ..FusionSettings::default()
        },
        rigid_bodies,
        sim,
        servo: None,
        realtime: crate::rig::realtime::RealtimeSettings::default(),
        outputs: Vec::new(),
        vehicles: Vec::new(),
        cameras: synthetic_camera_settings(names, 2.0, 1),
    }
}

/// The demo rig's tracking volume: the scene's markers (free markers and body within
/// 0.7 m of the axis, the rings at 0.88 m, z 0.55–1.5 m) and the gantry's tool plate and
/// target (circling 0.2 m above the floor), from the floor up, with room to spare and
/// inside every camera's view. A point triangulated outside it is a ghost.
pub const DEMO_VOLUME: crate::rig::VolumeSettings = crate::rig::VolumeSettings {
    min_m: [-1.25, -1.25, 0.0],
    max_m: [1.25, 1.25, 2.0],
};

const RIG_HEADER: &str = "# Generated by `ocellus demo`: synthetic cameras around a ~2 m volume.";

fn generate(
    dir: Option<&Path>,
    n: usize,
    sim: Option<SimSettings>,
    tool_markers_m: Option<Vec<[f64; 3]>>,
) -> Result<generated::GeneratedRig, DemoError> {
    generate_as(dir, n, sim, tool_markers_m, ("demo", RIG_HEADER), |_| {})
}

/// [`generate`] with the rig file changed by `adjust`, written as `label` under `header`.
fn generate_as(
    dir: Option<&Path>,
    n: usize,
    sim: Option<SimSettings>,
    tool_markers_m: Option<Vec<[f64; 3]>>,
    (label, header): (&str, &str),
    adjust: impl FnOnce(&mut RigFile),
) -> Result<generated::GeneratedRig, DemoError> {
    let cameras = demo_cameras(n)
        .map_err(|e| DemoError::Options(format!("the demo rig has no {n}-camera layout: {e}")))?;
    let names: Vec<String> = cameras.iter().map(|c| c.name().to_owned()).collect();
    let calibration = Calibration {
        cameras,
        metadata: Default::default(),
    };
    let mut file = rig_file(&names, sim, tool_markers_m);
    adjust(&mut file);
    Ok(generated::write(dir, label, header, &calibration, &file)?)
}

/// Writes the demo rig of `n` cameras (calibration.toml, rig.toml) into `dir` with the
/// analytic demo scene (`scene.kind = "mocap"`: no sim world needed); returns the rig
/// file and the camera names. The ready-made rig for `ocellus run`.
pub fn write_rig(dir: &Path, n: usize) -> Result<(PathBuf, Vec<String>), DemoError> {
    let g = generate(Some(dir), n, None, None)?;
    Ok((
        g.rig.path().to_owned(),
        g.rig.camera_names().map(str::to_owned).collect(),
    ))
}

/// Writes the rig `ocellus demo` runs: the same cameras and markers, rendered from the
/// sim world (`scene.kind = "sim"`, `[sim]` = [`crate::demo::servo::sim_settings`]), with
/// the gantry, its target and its tool plate (rigid body 2) when `servo` is set.
pub fn write_sim_rig(
    dir: &Path,
    n: usize,
    servo: bool,
) -> Result<(PathBuf, Vec<String>), DemoError> {
    let g = generate_sim(
        Some(dir),
        n,
        servo,
        crate::sim::mocap::DEFAULT_FREE_MARKERS,
        // A rig kept for `ocellus run`, maybe after a reboot: the scene runs on the
        // absolute clock (an epoch from this boot could lie in the next boot's future).
        0,
        &[],
        &[],
    )?;
    Ok((
        g.rig.path().to_owned(),
        g.rig.camera_names().map(str::to_owned).collect(),
    ))
}

/// The demo rig of `n` cameras rendering the sim world with the demo's markers and an
/// LED (`ocellus bench latency`), every camera's readout latency `readout_us` if given,
/// a full-frame detection sweep every `full_sweep_every` sets, and `outputs`; written
/// into `dir`, or a private temporary directory.
pub fn write_led_rig(
    dir: Option<&Path>,
    n: usize,
    led: crate::rig::sim::LedSettings,
    readout_us: Option<u32>,
    full_sweep_every: u32,
    outputs: Vec<crate::rig::outputs::OutputSettings>,
) -> Result<generated::GeneratedRig, DemoError> {
    let mut sim = crate::demo::servo::sim_settings(
        false,
        crate::sim::mocap::DEFAULT_FREE_MARKERS,
        monotonic_ns(),
    );
    let led_position = led.position_m;
    sim.entities.push(crate::rig::sim::EntitySettings::Led(led));
    generate_as(
        dir,
        n,
        Some(sim),
        None,
        (
            "bench-latency",
            "# Generated by `ocellus bench latency`: the demo rig and a blinking LED.",
        ),
        |file| {
            file.name = "bench-latency".into();
            file.fusion.full_sweep_every = full_sweep_every;
            // The LED may be placed anywhere in view: the volume grows to hold it.
            if let Some(v) = &mut file.fusion.volume {
                for ((lo, hi), p) in v.min_m.iter_mut().zip(&mut v.max_m).zip(led_position) {
                    *lo = lo.min(p - 0.1);
                    *hi = hi.max(p + 0.1);
                }
            }
            file.outputs = outputs;
            if let Some(us) = readout_us {
                for c in &mut file.cameras {
                    if let crate::rig::SourceSettings::Synthetic(s) = &mut c.source {
                        s.readout_latency_us = us;
                    }
                }
            }
        },
    )
}

fn generate_sim(
    dir: Option<&Path>,
    n: usize,
    servo: bool,
    free_markers: usize,
    epoch_ns: u64,
    outputs: &[crate::rig::outputs::OutputSettings],
    vehicles: &[crate::rig::vehicles::VehicleSettings],
) -> Result<generated::GeneratedRig, DemoError> {
    generate_as(
        dir,
        n,
        Some(crate::demo::servo::sim_settings(
            servo,
            free_markers,
            epoch_ns,
        )),
        servo.then(|| crate::demo::servo::layout().gantry.plate_markers_m),
        ("demo", RIG_HEADER),
        |file| {
            file.outputs = outputs.to_vec();
            file.vehicles = vehicles.to_vec();
        },
    )
}

/// The demo's part of the fusion stage: the run lasts `seconds` from the first frame
/// set; the sets after the warm-up are compared with the scene's ground truth.
struct DemoHooks<P: FnMut(&str)> {
    accuracy: Accuracy,
    started_ns: u64,
    seconds_ns: u64,
    first_set_ns: Option<u64>,
    measured_from_ns: u64,
    last_set_ns: u64,
    seen: u64,
    progress: P,
}

impl<P: FnMut(&str)> Hooks for DemoHooks<P> {
    fn should_stop(&mut self, now_ns: u64) -> bool {
        match self.first_set_ns {
            Some(t0) => now_ns >= t0 + self.seconds_ns,
            None => now_ns >= self.started_ns + FIRST_SET_TIMEOUT_NS,
        }
    }

    fn on_tracks(&mut self, msg: &TracksMessage, _pipeline: &FusionPipeline) {
        let now = monotonic_ns();
        self.first_set_ns.get_or_insert(now);
        self.seen += 1;
        if self.seen == WARMUP_SETS {
            self.measured_from_ns = now;
        }
        if self.seen > WARMUP_SETS {
            self.last_set_ns = now;
            self.accuracy.record(msg, msg.stamps.exposure_ns);
        }
    }

    fn on_status(&mut self, status: &Status) {
        (self.progress)(&status.to_string());
    }
}

/// Runs the demo and returns its summary (written if asked); `progress` gets the status
/// line about once a second.
pub fn run(opts: &DemoOptions, progress: impl FnMut(&str)) -> Result<DemoSummary, DemoError> {
    if !(2..=DEMO_MAX_CAMERAS).contains(&opts.cameras) {
        return Err(DemoError::Options(format!(
            "--cameras {} is out of range: the demo rig has 2 to {DEMO_MAX_CAMERAS} cameras",
            opts.cameras
        )));
    }
    crate::launch::check_seconds(opts.seconds).map_err(DemoError::Options)?;
    if opts.record_frames && opts.record.is_none() {
        return Err(DemoError::Options(
            "--record-frames records into the session directory: give --record DIR too".into(),
        ));
    }
    let max_markers = crate::sim::mocap::MAX_FREE_MARKERS;
    if !(1..=max_markers).contains(&opts.markers) {
        return Err(DemoError::Options(format!(
            "--markers {} is out of range: the demo scene has 1 to {max_markers} free markers",
            opts.markers
        )));
    }
    // The scene starts with the run: every demo run sees the same motion (with the
    // absolute clock as its time, what a run saw depended on the machine's uptime, and
    // some stretches of the scene are harder than others for two cameras).
    let epoch_ns = monotonic_ns();
    let g = generate_sim(
        opts.rig_dir.as_deref(),
        opts.cameras,
        opts.servo,
        opts.markers,
        epoch_ns,
        &opts.outputs,
        &opts.vehicles,
    )?;
    let mut launch = Launch::start_in(
        g.rig,
        &LaunchSpec {
            exe: opts.exe.clone(),
            iox_prefix: Some(format!("ocellus_demo_{}_", std::process::id())),
            record: opts.record.clone().map(|dir| RecordSpec {
                dir,
                frames: opts.record_frames,
            }),
            warmup_sets: WARMUP_SETS,
            control: None,
            outputs: true,
            extra_outputs: Vec::new(),
            calibration: None,
            takes: opts.takes.clone(),
        },
        g.temp_dir,
    )?;
    let period_ns = launch.rig().period_ns();
    let servo = if opts.servo {
        let tool = launch
            .rig()
            .rigid_body_id(crate::demo::servo::TOOL_BODY)
            .ok_or_else(|| DemoError::Options("the demo rig has no tool body".into()))?;
        Some(DemoServo::start(
            launch.config().clone(),
            launch.rig().name().to_owned(),
            tool,
            period_ns,
            opts.seconds + FIRST_SET_TIMEOUT_NS as f64 * 1e-9,
            launch.rig().file().realtime.clone(),
        )?)
    } else {
        None
    };
    let mut hooks = DemoHooks {
        accuracy: {
            let acc = Accuracy::new(DemoScene::with_free_markers(epoch_ns, opts.markers));
            if opts.servo {
                let (lo, hi) = crate::demo::servo::reach_box();
                acc.ignoring(lo, hi)
            } else {
                acc
            }
        },
        started_ns: monotonic_ns(),
        seconds_ns: (opts.seconds * 1e9) as u64,
        first_set_ns: None,
        measured_from_ns: 0,
        last_set_ns: 0,
        seen: 0,
        progress,
    };
    let result = launch.run_fusion(&mut hooks);
    let servo = servo.map(DemoServo::finish).transpose();
    let names = launch.stage().cameras.clone();
    let realtime = launch.realtime_report(
        result
            .as_ref()
            .map(|r| r.realtime.clone())
            .unwrap_or_default(),
    );
    let (launched, _) = launch.finish();
    let report = result?;
    let frames = launched.frames();
    let session = launched.recording.transpose()?;
    let recording = session.clone().map(|r| RecordingSummary {
        dir: r.dir,
        records: r.records,
        dropped: r.dropped,
        dropped_writer_stopped: r.dropped_writer_stopped,
        error: r.error,
        bytes: r.bytes,
        record_call_p50_ns: launched.record_call_ns.map_or(0, |p| p[0]),
        record_call_p99_ns: launched.record_call_ns.map_or(0, |p| p[1]),
    });
    // A crashed child explains a damaged frames directory: report it first.
    if let Some(e) = launched.failure {
        return Err(e.into());
    }
    let mut frames = frames?;
    if let Some(f) = frames.as_mut() {
        f.account(
            &names,
            &report.published_frames(),
            &launched.frames_incomplete,
        );
    }
    let recording_incomplete =
        crate::recorder::frames::incomplete_reason(session.as_ref(), frames.as_ref());
    let servo = servo?.flatten();
    let seen = hooks.seen;
    if hooks.first_set_ns.is_none() {
        return Err(DemoError::NoFrames(FIRST_SET_TIMEOUT_NS / 1_000_000_000));
    }
    if seen <= WARMUP_SETS {
        return Err(DemoError::Options(format!(
            "only {seen} frame sets in {} s: too short to measure (the first {WARMUP_SETS} are \
             warm-up); give more --seconds",
            opts.seconds
        )));
    }
    let span_s = hooks.last_set_ns.saturating_sub(hooks.measured_from_ns) as f64 * 1e-9;
    let acc = hooks.accuracy.report();
    let (outputs, vehicles) = crate::outputs::outputs_and_vehicles(&launched.outputs);
    let summary = DemoSummary {
        cameras: opts.cameras,
        markers: opts.markers,
        trigger_hz: 1e9 / period_ns as f64,
        seconds: span_s,
        fused_hz: if span_s > 0.0 {
            (seen - WARMUP_SETS - 1) as f64 / span_s
        } else {
            0.0
        },
        frames_complete: report.assembly.complete,
        frames_partial: report.assembly.partial,
        frames_dropped: report.assembly.dropped,
        frames_late: report.assembly.late_frames,
        camera_frames_dropped: report.camera_dropped.clone(),
        capture_restarts: launched.capture_restarts,
        rms_error_mm: acc.rms_error_mm,
        rigid_body_rms_mm: acc.rigid_body_rms_mm,
        rigid_body_rms_deg: acc.rigid_body_rms_deg,
        id_switches: acc.id_switches,
        accuracy: acc,
        latency_us: LatencySummary::from_metrics(&report.metrics).with_outputs(
            launched
                .outputs
                .iter()
                .map(|o| (o.name.as_str(), o.tracks_to_sent_us, o.exposure_to_sent_us)),
        ),
        outputs,
        vehicles,
        servo_rms_mm: servo.as_ref().and_then(|s| s.rms_tracking_error_mm),
        servo,
        shm_leftovers: launched.shm_leftovers,
        realtime,
        recording,
        frames,
        takes: launched.takes.clone(),
        recording_incomplete,
    };
    if let Some(path) = &opts.summary {
        crate::summary::write_json(path, &summary)?;
    }
    Ok(summary)
}

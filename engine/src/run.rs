//! `ocellus run --rig RIG.toml`: the live system on a user's rig. One capture process per
//! camera of the rig (the same executable), restarted when it dies; the fusion stage
//! (frame-set assembly with the rig's `[fusion]` tolerance and camera minimum, detection,
//! correspondence, DLT, tracking, the rig's rigid bodies) publishing the `tracks` service;
//! a status line once a second; until `--seconds` or Ctrl-C, then a clean shutdown (no
//! files of the run left in `/dev/shm`) and the exit table (`--summary FILE.json`).
//!
//! A rig whose scene is the sim world (`scene.kind = "sim"`) gets its `ocellus sim`
//! process too, started before the cameras. A rig with a `[servo]` section gets the servo
//! thread ([`crate::servo::live`]), started once the cameras run and stopped first at the
//! end (a Grbl jog still running is cancelled); a servo that fails ends the run with its
//! error, after the same clean shutdown.

use std::io::{IsTerminal, Write as _};
use std::path::{Path, PathBuf};

use serde::Serialize;

use crate::capture_process::rig_config;
use crate::demo::run::LatencySummary;
use crate::fusion::stage::{self, StageConfig};
use crate::recorder::{RecorderOptions, SessionRecorder};
use crate::rig::{Rig, SceneSettings};
use crate::servo::live::{LivePlan, LiveServo, LiveServoSummary};
use crate::sim::process::SimProcess;
use crate::supervisor::{Supervisor, remove_idle_global_mgmt, shm_files};

/// Frame sets at the start left out of the latency statistics (capture start-up).
pub const WARMUP_SETS: u64 = 50;

/// What to run.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// The rig file (docs/RIG.md).
    pub rig: PathBuf,
    /// Stop after this many seconds (default: on Ctrl-C / SIGTERM).
    pub seconds: Option<f64>,
    /// Write the summary JSON here.
    pub summary: Option<PathBuf>,
    /// iceoryx2 prefix override (default: the rig's `transport.prefix`).
    pub iox_prefix: Option<String>,
    /// Record the session (detections, tracks, settings, calibration) into this new
    /// directory (docs/RECORDING.md).
    pub record: Option<PathBuf>,
    /// With `record`: also record every camera's raw frames into `DIR/frames`
    /// (docs/RECORDING.md, "Raw frames of a session").
    pub record_frames: bool,
    /// Run the servo's guided registration first and write the `[servo] registration`
    /// file (docs/SERVO.md), then servo with it.
    pub register: bool,
    /// The `ocellus` executable to start capture processes from.
    pub exe: PathBuf,
}

/// Errors of `ocellus run`.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// Bad options.
    #[error("run: {0}")]
    Options(String),
    /// The rig file is unusable.
    #[error(transparent)]
    Rig(#[from] crate::rig::RigError),
    /// The iceoryx2 configuration of the rig is unusable.
    #[error(transparent)]
    Capture(#[from] crate::capture_process::CaptureError),
    /// The capture processes could not be started or restarted.
    #[error(transparent)]
    Supervisor(#[from] crate::supervisor::SupervisorError),
    /// The fusion stage failed.
    #[error(transparent)]
    Stage(#[from] stage::StageError),
    /// The session recording failed.
    #[error(transparent)]
    Record(#[from] crate::recorder::SessionError),
    /// The rig's `[servo]` could not start, or failed while running.
    #[error("servo: {0}")]
    Servo(String),
    /// The rig's sim world process could not start, or died.
    #[error("sim world (ocellus sim --rig {rig}): {reason}")]
    Sim {
        /// The rig file.
        rig: PathBuf,
        /// Why.
        reason: String,
    },
    /// Writing the summary failed.
    #[error("{path}: {reason}")]
    Summary {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// The exit report of a run (`--summary FILE.json`).
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// The rig's name.
    pub rig: String,
    /// Camera names, in `cam_N` order.
    pub cameras: Vec<String>,
    /// Trigger rate, Hz.
    pub trigger_hz: f64,
    /// Seconds the fusion stage ran.
    pub seconds: f64,
    /// Frame sets fused per second over the run.
    pub fused_hz: f64,
    /// Frame sets fused.
    pub frame_sets: u64,
    /// Frame sets with every camera (after the warm-up).
    pub frames_complete: u64,
    /// Frame sets with some camera missing, fused from at least `[fusion] min_cameras`.
    pub frames_partial: u64,
    /// Frame sets dropped (too few cameras).
    pub frames_dropped: u64,
    /// Frames that arrived after their set was fused.
    pub frames_late: u64,
    /// Frames each camera's subscriber received.
    pub camera_frames: Vec<u64>,
    /// Frames lost between capture and fusion, per camera (sequence gaps).
    pub camera_frames_dropped: Vec<u64>,
    /// Capture-process restarts, per camera.
    pub capture_restarts: Vec<u32>,
    /// Latency, µs (HdrHistogram, coordinated-omission corrected at the frame period).
    pub latency_us: LatencySummary,
    /// Files of this run's iceoryx2 domain left in /dev/shm after shutdown (should be 0).
    pub shm_leftovers: usize,
    /// With `--record`: frame sets recorded, and dropped by the recorder.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recording: Option<crate::recorder::RecordingReport>,
    /// With `--record-frames`: what each camera's frame files hold.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames: Option<crate::recorder::frames::FramesReport>,
    /// With a `[servo]` section: what the servo did and what vision measured of it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub servo: Option<LiveServoSummary>,
    /// Why the run failed (a capture process that could not be restarted, the sim world,
    /// the servo); the run then exits with this error after writing the summary.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// Runs the rig until `--seconds` or a termination signal; returns (and prints, and writes
/// if asked) the summary.
pub fn run(opts: &RunOptions) -> Result<RunSummary, RunError> {
    if let Some(s) = opts.seconds {
        if !(s.is_finite() && s > 0.0) {
            return Err(RunError::Options(format!(
                "--seconds {s} must be a positive number"
            )));
        }
    }
    if opts.record_frames && opts.record.is_none() {
        return Err(RunError::Options(
            "--record-frames records into the session directory: give --record DIR too".into(),
        ));
    }
    let rig = Rig::load(&opts.rig)?;
    let config = rig_config(&rig, opts.iox_prefix.as_deref())?;
    let prefix = config.global.prefix.to_string();
    // The registration file is read now: a bad one fails before anything starts.
    let plan = match &rig.file().servo {
        Some(s) => Some(
            LivePlan::new(s, &rig, opts.register).map_err(|e| RunError::Servo(e.to_string()))?,
        ),
        None if opts.register => {
            return Err(RunError::Options(format!(
                "--register registers the rig's robot: {} has no [servo] section",
                opts.rig.display()
            )));
        }
        None => None,
    };
    let stage_cfg = StageConfig::for_rig(&rig, WARMUP_SETS);
    let names = stage_cfg.cameras.clone();
    let mut recorder = match &opts.record {
        Some(d) => Some(SessionRecorder::create_with(
            d,
            rig.calibration(),
            &stage_cfg,
            RecorderOptions {
                frames: opts.record_frames,
                ..RecorderOptions::default()
            },
        )?),
        None => None,
    };
    let frames_dir = recorder
        .as_ref()
        .and_then(|r| r.frames_dir().map(Path::to_owned));
    // On every way out, after the children (declared later, dropped first) are gone: the
    // domain's node counter.
    let _domain = DomainCleanup(config.clone());
    // The world first, so the cameras render it from their first frame on.
    let sim_err = |reason: String| RunError::Sim {
        rig: opts.rig.clone(),
        reason,
    };
    let mut sim = match rig.file().scene {
        SceneSettings::Sim => {
            Some(SimProcess::spawn(&opts.exe, &opts.rig, &prefix).map_err(sim_err)?)
        }
        _ => None,
    };
    let mut supervisor = Supervisor::start_recording(
        &opts.exe,
        &opts.rig,
        opts.iox_prefix.as_deref(),
        &names,
        frames_dir.as_deref(),
    )?;
    let servo = match plan {
        Some(p) => Some(
            LiveServo::start(config.clone(), rig.name().to_owned(), p, opts.seconds)
                .map_err(|e| RunError::Servo(e.to_string()))?,
        ),
        None => None,
    };
    let started = ocellus_capture::clock::monotonic_ns();
    let stop_ns = opts.seconds.map(|s| started + (s * 1e9) as u64);
    let tty = std::io::stderr().is_terminal();
    let mut restart_error = None;
    let mut sim_error = None;
    let failed = std::cell::Cell::new(false);
    let result = stage::run(
        &config,
        &stage_cfg,
        rig.calibration().cameras.as_slice(),
        |now: u64| {
            failed.get()
                || servo.as_ref().is_some_and(LiveServo::ended)
                || stop_ns.is_some_and(|t| now >= t)
        },
        |msg, pipeline| {
            if let Some(r) = recorder.as_mut() {
                r.record(msg, pipeline);
            }
        },
        |status| {
            let mut line = status.to_string();
            if let Some(s) = &servo {
                line.push_str("  ");
                line.push_str(&s.status_line());
            }
            if tty {
                eprint!("\r{line}\x1b[K");
            } else {
                eprintln!("{line}");
            }
            match supervisor.restart_dead() {
                Ok(0) => {}
                Ok(n) => tracing::warn!(restarted = n, "capture process(es) restarted"),
                Err(e) => {
                    restart_error = Some(e);
                    failed.set(true);
                }
            }
            if let Some(Err(e)) = sim.as_mut().map(SimProcess::check) {
                sim_error = Some(e);
                failed.set(true);
            }
        },
    );
    if tty {
        eprintln!();
    }
    // The servo first: the robot holds (or a jog is cancelled) while vision still runs.
    let servo = servo.map(LiveServo::finish);
    supervisor.shutdown();
    if let Some(s) = sim.as_mut() {
        s.stop();
    }
    let restarts = supervisor.restarts();
    drop(supervisor);
    // Finish the recording first: what was recorded is kept even if the stage failed.
    let recording = recorder.take().map(SessionRecorder::finish).transpose();
    // The children's and the stage's nodes are gone: drop the domain's node counter.
    remove_idle_global_mgmt(&prefix);
    let report = match result {
        Ok(r) => r,
        Err(e) => {
            if let Some(Err(s)) = &servo {
                tracing::error!(error = %s, "the servo failed too");
            }
            return Err(e.into());
        }
    };
    let recording = recording?;
    let frames = frames_dir
        .as_deref()
        .map(crate::recorder::frames::summarize)
        .transpose()?;
    // A failure of a part ends the run with its error, after the summary is written (with
    // the error in it): what the servo did until then is what one wants to look at.
    let (servo, servo_error) = match servo {
        Some(Ok(s)) => (Some(s), None),
        Some(Err(e)) => (None, Some(RunError::Servo(e.to_string()))),
        None => (None, None),
    };
    let failure = restart_error
        .map(RunError::from)
        .or(sim_error.map(sim_err))
        .or(servo_error);
    let summary = RunSummary {
        rig: rig.name().to_owned(),
        cameras: names,
        trigger_hz: 1e9 / rig.period_ns() as f64,
        seconds: report.elapsed_s,
        fused_hz: if report.elapsed_s > 0.0 {
            report.sets as f64 / report.elapsed_s
        } else {
            0.0
        },
        frame_sets: report.sets,
        frames_complete: report.assembly.complete,
        frames_partial: report.assembly.partial,
        frames_dropped: report.assembly.dropped,
        frames_late: report.assembly.late_frames,
        camera_frames: report.camera_frames.clone(),
        camera_frames_dropped: report.camera_dropped.clone(),
        capture_restarts: restarts,
        latency_us: LatencySummary::from_metrics(&report.metrics),
        shm_leftovers: shm_files(&prefix),
        recording,
        frames,
        servo,
        error: failure.as_ref().map(ToString::to_string),
    };
    print_table(&summary);
    if let Some(path) = &opts.summary {
        let err = |reason: String| RunError::Summary {
            path: path.clone(),
            reason,
        };
        let json = serde_json::to_string_pretty(&summary).map_err(|e| err(e.to_string()))?;
        std::fs::write(path, json + "\n").map_err(|e| err(e.to_string()))?;
    }
    match failure {
        Some(e) => Err(e),
        None => Ok(summary),
    }
}

/// Cleans the run's iceoryx2 domain when dropped (every way out of [`run`]), after the
/// children are gone: frees what dead processes left and removes the domain counter.
///
/// A child stopped moments after it was started (a run that fails at start-up) can be hit
/// by the signal before it has installed its handler; it then dies by the signal's default
/// action and leaves its iceoryx2 resources behind. Creating a node frees the resources
/// of dead nodes ([`ocellus_capture::transport::create_node`]), as the next start would.
struct DomainCleanup(iceoryx2::config::Config);

impl Drop for DomainCleanup {
    fn drop(&mut self) {
        let prefix = self.0.global.prefix.to_string();
        match ocellus_capture::transport::create_node::<iceoryx2::prelude::ipc::Service>(&self.0) {
            Ok(node) => drop(node),
            Err(e) => tracing::warn!(%prefix, "cleaning the iceoryx2 domain: {e}"),
        }
        remove_idle_global_mgmt(&prefix);
    }
}

fn print_table(s: &RunSummary) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(
        out,
        "\nocellus run {}: {} cameras, {:.0} Hz trigger, {:.1} s",
        s.rig,
        s.cameras.len(),
        s.trigger_hz,
        s.seconds
    );
    let _ = writeln!(
        out,
        "  fused {:.1} Hz ({} sets)   complete {}  partial {}  dropped {}  late frames {}",
        s.fused_hz,
        s.frame_sets,
        s.frames_complete,
        s.frames_partial,
        s.frames_dropped,
        s.frames_late
    );
    for (i, name) in s.cameras.iter().enumerate() {
        let _ = writeln!(
            out,
            "  {name}: {} frames received, {} lost, {} restarts",
            s.camera_frames.get(i).copied().unwrap_or(0),
            s.camera_frames_dropped.get(i).copied().unwrap_or(0),
            s.capture_restarts.get(i).copied().unwrap_or(0)
        );
    }
    let _ = s.latency_us.write_table(&mut out);
    if let Some(r) = &s.recording {
        let _ = writeln!(
            out,
            "  recorded {} frame sets ({} dropped, {} bytes) to {}",
            r.records,
            r.dropped,
            r.bytes,
            r.dir.display()
        );
    }
    if let Some(f) = &s.frames {
        let _ = write_frames_line(&mut out, f);
    }
    if let Some(v) = &s.servo {
        let _ = write_servo_line(&mut out, v);
    }
    if let Some(e) = &s.error {
        let _ = writeln!(out, "  FAILED: {e}");
    }
    if s.shm_leftovers > 0 {
        let _ = writeln!(out, "  warning: {} files left in /dev/shm", s.shm_leftovers);
    }
}

/// The exit table's line about the raw frames of `--record-frames`.
pub fn write_frames_line(
    out: &mut impl std::io::Write,
    f: &crate::recorder::frames::FramesReport,
) -> std::io::Result<()> {
    write!(
        out,
        "  recorded raw frames ({} MB) to {}:",
        f.bytes / 1_000_000,
        f.dir.display()
    )?;
    for c in &f.cameras {
        write!(
            out,
            " {} {} frames ({} missing, {} files)",
            c.camera, c.frames, c.missing, c.segments
        )?;
    }
    writeln!(out)
}

/// The exit table's lines about the servo.
fn write_servo_line(out: &mut impl std::io::Write, v: &LiveServoSummary) -> std::io::Result<()> {
    write!(
        out,
        "  servo {} loop on {}, {:.1} s:",
        v.mode.name(),
        v.actuator,
        v.seconds
    )?;
    if v.vision_error_mm.samples > 0 {
        write!(
            out,
            " vision |target - tip| RMS {:.3} mm, max {:.3} mm ({} samples);",
            v.vision_error_mm.rms_mm, v.vision_error_mm.max_mm, v.vision_error_mm.samples
        )?;
    }
    if let Some(c) = &v.continuous {
        write!(
            out,
            " {:.1} Hz, {} commands, {} holds, exposure->command p50/p99 {:.0}/{:.0} us",
            c.loop_hz,
            c.commands_sent,
            c.holds_sent,
            c.latency_exposure_to_command_us.p50,
            c.latency_exposure_to_command_us.p99
        )?;
    }
    if let Some(l) = &v.look_and_move {
        write!(
            out,
            " {} moves, {} converged looks, move p50 {:.0} ms, last error {:.3} mm",
            l.moves, l.converged_looks, l.move_time_ms.p50, l.last_error_mm
        )?;
    }
    writeln!(out)
}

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

use std::path::PathBuf;

use serde::Serialize;

use crate::fusion::stage::{self, Status};
use crate::launch::{Hooks, Launch, LaunchError, LaunchSpec, RecordSpec};
use crate::metrics::LatencySummary;
use crate::realtime::RealtimeReport;
use crate::rig::Rig;
use crate::servo::live::{LivePlan, LiveServo, LiveServoSummary};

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
    /// Serve the offboard vehicles' control socket here (`ocellus vehicle --control`).
    pub control: Option<PathBuf>,
    /// Outputs besides the rig's (`--ui`).
    pub extra_outputs: Vec<crate::rig::outputs::OutputSettings>,
    /// Takes started and stopped from the web UI go into this directory (`--takes DIR`:
    /// `DIR/take-001`, …; docs/UI.md "Recording").
    pub takes: Option<PathBuf>,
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
    /// Bringing the rig up or down failed, or a part of it failed while it ran.
    #[error(transparent)]
    Launch(#[from] LaunchError),
    /// The fusion stage failed.
    #[error(transparent)]
    Stage(#[from] stage::StageError),
    /// The session recording failed.
    #[error(transparent)]
    Record(#[from] crate::recorder::SessionError),
    /// The rig's `[servo]` could not be planned (its registration file).
    #[error("servo: {0}")]
    ServoPlan(#[from] crate::servo::live::PlanError),
    /// The rig's `[servo]` could not start, or failed while running.
    #[error("servo: {0}")]
    Servo(#[from] crate::servo::cartesian::CartesianError),
    /// Writing the summary failed.
    #[error(transparent)]
    Summary(#[from] crate::summary::SummaryError),
    /// A camera delivered no frame in the whole run.
    #[error(
        "camera {camera} delivered no frames in {seconds:.1} s (check its source and its capture process's log)"
    )]
    SilentCamera {
        /// The camera.
        camera: String,
        /// How long the run was.
        seconds: f64,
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
    /// The rig's outputs (`[[outputs]]`, docs/OUTPUTS.md): endpoint, clients, frames sent,
    /// send latency.
    pub outputs: Vec<crate::outputs::OutputReport>,
    /// The vehicles (`[[vehicles]]`, `demo --mavlink-pose`; docs/VEHICLES.md): endpoint,
    /// poses sent and refused, link counters, send latency.
    pub vehicles: Vec<crate::outputs::OutputReport>,
    /// Files of this run's iceoryx2 domain left in /dev/shm after shutdown (should be 0).
    pub shm_leftovers: usize,
    /// The rig's `[realtime]`: each setting applied or refused, and what every process's
    /// threads ran with at the end (docs/LATENCY.md).
    pub realtime: RealtimeReport,
    /// With `--record`: frame sets recorded, and dropped by the recorder.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recording: Option<crate::recorder::RecordingReport>,
    /// With `--record-frames`: what each camera's frame files hold.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames: Option<crate::recorder::frames::FramesReport>,
    /// The takes recorded from the web UI (`--takes`), oldest first.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub takes: Vec<crate::recorder::takes::TakeReport>,
    /// Why the recording is incomplete (a writer stopped on an I/O error such as a full
    /// disk), `null` when it is complete or there is none; the command then exits with
    /// [`crate::recorder::EXIT_RECORDING_INCOMPLETE`].
    pub recording_incomplete: Option<String>,
    /// With a `[servo]` section: what the servo did and what vision measured of it.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub servo: Option<LiveServoSummary>,
    /// Why the run failed (a capture process that could not be restarted, the sim world,
    /// the servo); the run then exits with this error after writing the summary.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
}

/// What a run did: the summary (also for `--summary`), and the failure of a part (a
/// capture process that could not be restarted, the sim world, the servo), if any — the
/// summary is written either way, then the run ends with that error.
#[derive(Debug)]
pub struct RunOutcome {
    /// The exit report.
    pub summary: RunSummary,
    /// Why the run failed after it had started.
    pub failure: Option<RunError>,
}

/// Ends the run at `--seconds`, or when the servo thread ended; shows the status.
struct RunHooks<'a, P: FnMut(&str)> {
    stop_ns: Option<u64>,
    servo: Option<&'a LiveServo>,
    progress: P,
}

impl<P: FnMut(&str)> Hooks for RunHooks<'_, P> {
    fn should_stop(&mut self, now_ns: u64) -> bool {
        self.servo.is_some_and(LiveServo::ended) || self.stop_ns.is_some_and(|t| now_ns >= t)
    }

    fn on_status(&mut self, status: &Status) {
        let mut line = status.to_string();
        if let Some(s) = self.servo {
            line.push_str("  ");
            line.push_str(&s.status_line());
        }
        (self.progress)(&line);
    }
}

/// Runs the rig until `--seconds` or a termination signal; `progress` gets the status
/// line about once a second. Writes the summary if asked.
pub fn run(opts: &RunOptions, progress: impl FnMut(&str)) -> Result<RunOutcome, RunError> {
    if let Some(s) = opts.seconds {
        crate::launch::check_seconds(s).map_err(RunError::Options)?;
    }
    if opts.record_frames && opts.record.is_none() {
        return Err(RunError::Options(
            "--record-frames records into the session directory: give --record DIR too".into(),
        ));
    }
    let rig = Rig::load(&opts.rig)?;
    // The registration file is read now: a bad one fails before anything starts.
    let plan = match &rig.file().servo {
        Some(s) => Some(LivePlan::new(s, &rig, opts.register)?),
        None if opts.register => {
            return Err(RunError::Options(format!(
                "--register registers the rig's robot: {} has no [servo] section",
                opts.rig.display()
            )));
        }
        None => None,
    };
    let mut launch = Launch::start(
        rig,
        &LaunchSpec {
            exe: opts.exe.clone(),
            iox_prefix: opts.iox_prefix.clone(),
            record: opts.record.clone().map(|dir| RecordSpec {
                dir,
                frames: opts.record_frames,
            }),
            warmup_sets: WARMUP_SETS,
            control: opts.control.clone(),
            outputs: true,
            extra_outputs: opts.extra_outputs.clone(),
            calibration: None,
            takes: opts.takes.clone(),
        },
    )?;
    let servo = match plan {
        Some(p) => Some(LiveServo::start(
            launch.config().clone(),
            launch.rig().name().to_owned(),
            p,
            opts.seconds,
        )?),
        None => None,
    };
    let started = ocellus_clock::monotonic_ns();
    let result = launch.run_fusion(&mut RunHooks {
        stop_ns: opts.seconds.map(|s| started + (s * 1e9) as u64),
        servo: servo.as_ref(),
        progress,
    });
    // The servo first: the robot holds (or a jog is cancelled) while vision still runs.
    let servo = servo.map(LiveServo::finish);
    let rig_name = launch.rig().name().to_owned();
    let names = launch.stage().cameras.clone();
    let trigger_hz = 1e9 / launch.rig().period_ns() as f64;
    // What the hot threads ran with, read while they still run.
    let mut outcomes = result
        .as_ref()
        .map(|r| r.realtime.clone())
        .unwrap_or_default();
    if let Some(Ok(s)) = &servo {
        outcomes.extend(s.realtime.iter().cloned());
    }
    let realtime = launch.realtime_report(outcomes);
    let (launched, _) = launch.finish();
    let report = match result {
        Ok(r) => r,
        Err(e) => {
            if let Some(Err(s)) = &servo {
                tracing::error!(error = %s, "the servo failed too");
            }
            return Err(e.into());
        }
    };
    // Finishing the recording failed: what was recorded stays, the run is an error. A
    // writer that stopped on an I/O error (a full disk) is not: tracking went on, the
    // summary says what was not written.
    let mut frames = launched.frames()?;
    let recording = launched.recording.transpose()?;
    if let Some(f) = frames.as_mut() {
        f.account(
            &names,
            &report.published_frames(),
            &launched.frames_incomplete,
        );
    }
    let recording_incomplete =
        crate::recorder::frames::incomplete_reason(recording.as_ref(), frames.as_ref());
    // A failure of a part ends the run with its error, after the summary is written (with
    // the error in it): what the servo did until then is what one wants to look at.
    let (servo, servo_error) = match servo {
        Some(Ok(s)) => (Some(s), None),
        Some(Err(e)) => (None, Some(RunError::from(e))),
        None => (None, None),
    };
    // A camera that never delivered is a failed run, not "0 frames received" and exit 0.
    let silent = names
        .iter()
        .zip(&report.camera_frames)
        .find(|(_, n)| **n == 0)
        .map(|(c, _)| RunError::SilentCamera {
            camera: c.clone(),
            seconds: report.elapsed_s,
        });
    let failure = launched
        .failure
        .map(RunError::from)
        .or(servo_error)
        .or(silent);
    let (outputs, vehicles) = crate::outputs::outputs_and_vehicles(&launched.outputs);
    let summary = RunSummary {
        rig: rig_name,
        cameras: names,
        trigger_hz,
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
        capture_restarts: launched.capture_restarts,
        latency_us: LatencySummary::from_metrics(&report.metrics).with_outputs(
            launched
                .outputs
                .iter()
                .map(|o| (o.name.as_str(), o.tracks_to_sent_us, o.exposure_to_sent_us)),
        ),
        outputs,
        vehicles,
        shm_leftovers: launched.shm_leftovers,
        realtime,
        recording,
        frames,
        takes: launched.takes.clone(),
        recording_incomplete,
        servo,
        error: failure.as_ref().map(ToString::to_string),
    };
    if let Some(path) = &opts.summary {
        crate::summary::write_json(path, &summary)?;
    }
    Ok(RunOutcome { summary, failure })
}

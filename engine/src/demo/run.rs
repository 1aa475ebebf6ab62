//! `ocellus demo`: writes the demo rig (calibration + rig file) to a temporary directory,
//! starts one capture process per camera, runs the fusion stage for `--seconds`, and
//! reports rates, latency and accuracy against the scene's ground truth.

use std::cell::Cell;
use std::io::{IsTerminal, Write as _};
use std::path::{Path, PathBuf};

use ocellus_capture::clock::monotonic_ns;
use ocellus_triangulate::calibration_file::Calibration;
use serde::Serialize;

use crate::capture_process::rig_config;
use crate::demo::accuracy::{Accuracy, AccuracyReport};
use crate::demo::rig::demo_cameras;
use crate::demo::scene::{BODY_ID, BODY_MARKERS_M, DemoScene};
use crate::demo::servo::{DemoServo, DemoServoSummary, TOOL_BODY_ID};
use crate::fusion::pipeline::PipelineConfig;
use crate::fusion::stage::{self, StageConfig};
use crate::metrics::{Interval, Percentiles};
use crate::recorder::SessionRecorder;
use crate::rig::Rig;
use crate::sim::process::SimProcess;
use crate::sim::settings::SimSettings;
use crate::supervisor::Supervisor;
use crate::tracker::RigidBodyConfig;

/// Trigger rate of the demo, Hz.
pub const DEMO_RATE_HZ: f64 = 100.0;

/// Frame sets at the start left out of the statistics (0.5 s: capture start-up, track
/// confirmation).
pub const WARMUP_SETS: u64 = 50;

/// How long to wait for the first frame set before giving up.
pub const FIRST_SET_TIMEOUT_NS: u64 = 20_000_000_000;

/// What to run.
#[derive(Debug, Clone)]
pub struct DemoOptions {
    /// Seconds of tracking after the first frame set.
    pub seconds: f64,
    /// Number of cameras (2–4).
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
}

/// Removes the run's iceoryx2 domain counter and its temporary rig directory: on the way
/// out of an error, or explicitly on success (before counting what is left).
struct Cleanup {
    prefix: String,
    temp_dir: Option<PathBuf>,
}

impl Cleanup {
    /// Does it now (once): after the children are gone.
    fn run(&mut self) {
        if !self.prefix.is_empty() {
            crate::supervisor::remove_idle_global_mgmt(&self.prefix);
            self.prefix.clear();
        }
        if let Some(d) = self.temp_dir.take() {
            let _ = std::fs::remove_dir_all(d);
        }
    }
}

impl Drop for Cleanup {
    fn drop(&mut self) {
        self.run();
    }
}

/// Errors of the demo.
#[derive(Debug, thiserror::Error)]
pub enum DemoError {
    /// Bad options.
    #[error("demo: {0}")]
    Options(String),
    /// Writing the rig failed.
    #[error("demo rig in {dir}: {reason}")]
    Rig {
        /// The directory.
        dir: PathBuf,
        /// Why.
        reason: String,
    },
    /// The capture processes could not be started.
    #[error(transparent)]
    Supervisor(#[from] crate::supervisor::SupervisorError),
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
    /// The sim world process failed.
    #[error("demo: sim world process: {0}")]
    Sim(String),
    /// The servo loop failed.
    #[error("demo: servo: {0}")]
    Servo(#[from] crate::servo::cartesian::CartesianError),
    /// Writing the summary failed.
    #[error("{path}: {reason}")]
    Summary {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// Latency figures of the summary, µs.
#[derive(Debug, Clone, Serialize)]
pub struct LatencySummary {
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
}

impl LatencySummary {
    /// The figures of a run's histograms.
    pub fn from_metrics(m: &crate::metrics::LatencyMetrics) -> Self {
        LatencySummary {
            exposure_to_tracks: m.percentiles(Interval::ExposureToTracks),
            received_to_tracks: m.percentiles(Interval::ReceivedToTracks),
            exposure_to_published: m.percentiles(Interval::ExposureToPublished),
            exposure_to_received: m.percentiles(Interval::ExposureToReceived),
            received_to_detected: m.percentiles(Interval::ReceivedToDetected),
            received_to_triangulated: m.percentiles(Interval::ReceivedToTriangulated),
        }
    }

    /// The latency table of the exit report, stage by stage.
    pub fn write_table(&self, out: &mut impl std::io::Write) -> std::io::Result<()> {
        writeln!(
            out,
            "  {:<26} {:>9} {:>9} {:>9} {:>9}",
            "latency (µs)", "p50", "p99", "p99.9", "max"
        )?;
        for (name, p) in [
            ("exposure → published", &self.exposure_to_published),
            ("exposure → received", &self.exposure_to_received),
            ("received → detected", &self.received_to_detected),
            ("received → triangulated", &self.received_to_triangulated),
            ("received → tracks", &self.received_to_tracks),
            ("exposure → tracks", &self.exposure_to_tracks),
        ] {
            writeln!(
                out,
                "  {name:<26} {:>9.0} {:>9.0} {:>9.0} {:>9.0}",
                p.p50, p.p99, p.p999, p.max
            )?;
        }
        Ok(())
    }
}

/// The demo's summary (`--summary FILE.json`).
#[derive(Debug, Clone, Serialize)]
pub struct DemoSummary {
    /// Cameras.
    pub cameras: usize,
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
    /// Files of this run left in /dev/shm after shutdown (should be 0).
    pub shm_leftovers: usize,
    /// The session recording, with `--record`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub recording: Option<RecordingSummary>,
    /// With `--record-frames`: what each camera's frame files hold.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frames: Option<crate::recorder::frames::FramesReport>,
}

/// What `--record` wrote.
#[derive(Debug, Clone, Serialize)]
pub struct RecordingSummary {
    /// The session directory.
    pub dir: PathBuf,
    /// Frame sets recorded (all of them, warm-up included).
    pub records: u64,
    /// Frame sets the recorder dropped (its queue was full).
    pub dropped: u64,
    /// Size of the detections file, bytes.
    pub bytes: u64,
    /// Median time of one `record` call on the fusion thread, ns.
    pub record_call_p50_ns: u64,
    /// Its 99th percentile, ns.
    pub record_call_p99_ns: u64,
}

/// The sim world of a demo rig and the gantry's tool plate, if there is a gantry.
struct DemoWorld {
    sim: SimSettings,
    tool_markers_m: Option<Vec<[f64; 3]>>,
}

fn markers_toml(s: &mut String, markers: &[[f64; 3]]) {
    for (i, m) in markers.iter().enumerate() {
        if i > 0 {
            s.push_str(", ");
        }
        s.push_str(&format!("[{:?}, {:?}, {:?}]", m[0], m[1], m[2]));
    }
}

fn rig_toml(cameras: &[String], world: Option<&DemoWorld>) -> Result<String, String> {
    let scene = if world.is_some() { "sim" } else { "mocap" };
    let mut s = format!(
        "# Generated by `ocellus demo`: four synthetic cameras around a ~2 m volume.\n\
         name = \"demo\"\ncalibration = \"calibration.toml\"\n\n\
         [trigger]\nrate_hz = 100.0\n\n[exposure]\nexposure_us = 1000\n\n\
         [detection]\nmode = \"bright\"\nthreshold = 100\n\n[scene]\nkind = \"{scene}\"\n\n\
         [[rigid_bodies]]\nname = \"body\"\nmarkers_m = ["
    );
    markers_toml(&mut s, &BODY_MARKERS_M);
    s.push_str("]\n");
    if let Some(tool) = world.and_then(|w| w.tool_markers_m.as_ref()) {
        s.push_str("\n# The gantry's tool plate (body 2).\n[[rigid_bodies]]\nname = \"tool\"\nmarkers_m = [");
        markers_toml(&mut s, tool);
        s.push_str("]\n");
    }
    for (i, c) in cameras.iter().enumerate() {
        // Small per-camera delays, as a hardware trigger with cable skew gives.
        s.push_str(&format!(
            "\n[[cameras]]\nname = \"{c}\"\noffset_us = {}\n[cameras.source]\nkind = \"synthetic\"\n\
             readout_latency_us = 1000\n[cameras.source.render]\nseed = {}\nnoise_sigma = 2.0\n\
             [cameras.source.render.distractors]\ncount = 1\n",
            i * 100,
            i + 1
        ));
    }
    if let Some(w) = world {
        #[derive(Serialize)]
        struct Section<'a> {
            sim: &'a SimSettings,
        }
        let text = toml::to_string(&Section { sim: &w.sim }).map_err(|e| e.to_string())?;
        s.push_str("\n# The sim world `ocellus sim` integrates (docs/SIM.md).\n");
        s.push_str(&text);
    }
    Ok(s)
}

fn write_rig_files(
    dir: &Path,
    n: usize,
    world: Option<&DemoWorld>,
) -> Result<(PathBuf, Vec<String>), DemoError> {
    let err = |reason: String| DemoError::Rig {
        dir: dir.to_owned(),
        reason,
    };
    std::fs::create_dir_all(dir).map_err(|e| err(e.to_string()))?;
    let cams = demo_cameras(n).map_err(|e| err(e.to_string()))?;
    let names: Vec<String> = cams.iter().map(|c| c.name().to_owned()).collect();
    Calibration {
        cameras: cams,
        metadata: Default::default(),
    }
    .save(dir.join("calibration.toml"))
    .map_err(|e| err(e.to_string()))?;
    let rig = dir.join("rig.toml");
    std::fs::write(&rig, rig_toml(&names, world).map_err(err)?).map_err(|e| err(e.to_string()))?;
    Ok((rig, names))
}

/// Writes the demo rig of `n` cameras (calibration.toml, rig.toml) into `dir` with the
/// analytic demo scene (`scene.kind = "mocap"`: no sim world needed); returns the rig
/// file and the camera names. The ready-made rig for `ocellus run`.
pub fn write_rig(dir: &Path, n: usize) -> Result<(PathBuf, Vec<String>), DemoError> {
    write_rig_files(dir, n, None)
}

/// Writes the rig `ocellus demo` runs: the same cameras and markers, rendered from the
/// sim world (`scene.kind = "sim"`, `[sim]` = [`crate::demo::servo::sim_settings`]), with
/// the gantry, its target and its tool plate (rigid body 2) when `servo` is set.
pub fn write_sim_rig(
    dir: &Path,
    n: usize,
    servo: bool,
) -> Result<(PathBuf, Vec<String>), DemoError> {
    let world = DemoWorld {
        sim: crate::demo::servo::sim_settings(servo),
        tool_markers_m: servo.then(|| crate::demo::servo::layout().gantry.plate_markers_m),
    };
    write_rig_files(dir, n, Some(&world))
}

/// Runs the demo and returns its summary (also printed, and written if asked).
pub fn run(opts: &DemoOptions) -> Result<DemoSummary, DemoError> {
    if !(2..=4).contains(&opts.cameras) {
        return Err(DemoError::Options(format!(
            "--cameras {} is out of range: the demo rig has 2 to 4 cameras",
            opts.cameras
        )));
    }
    if !(opts.seconds.is_finite() && opts.seconds > 0.0) {
        return Err(DemoError::Options(format!(
            "--seconds {} must be a positive number",
            opts.seconds
        )));
    }
    if opts.record_frames && opts.record.is_none() {
        return Err(DemoError::Options(
            "--record-frames records into the session directory: give --record DIR too".into(),
        ));
    }
    let pid = std::process::id();
    let temp = opts.rig_dir.is_none();
    let dir = opts
        .rig_dir
        .clone()
        .unwrap_or_else(|| std::env::temp_dir().join(format!("ocellus-demo-{pid}")));
    let (rig_path, names) = write_sim_rig(&dir, opts.cameras, opts.servo)?;
    let rig = Rig::load(&rig_path).map_err(|e| DemoError::Rig {
        dir: dir.clone(),
        reason: e.to_string(),
    })?;
    let prefix = format!("ocellus_demo_{pid}_");
    // On every way out, after the children (declared later, dropped first) are gone.
    let mut cleanup = Cleanup {
        prefix: prefix.clone(),
        temp_dir: temp.then(|| dir.clone()),
    };
    let config = rig_config(&rig, Some(&prefix)).map_err(|e| DemoError::Rig {
        dir: dir.clone(),
        reason: e.to_string(),
    })?;
    let period_ns = rig.period_ns();
    let stage_cfg = StageConfig {
        rig: rig.name().to_owned(),
        cameras: names.clone(),
        period_ns,
        tolerance_ns: period_ns / 5,
        deadline_ns: period_ns * 8 / 10,
        min_cameras: 2,
        pipeline: PipelineConfig {
            detector: rig.file().detection.detector_config(),
            rigid_bodies: rig
                .file()
                .rigid_bodies
                .iter()
                .enumerate()
                .map(|(i, b)| RigidBodyConfig {
                    id: if i == 0 { BODY_ID } else { TOOL_BODY_ID },
                    name: b.name.clone(),
                    markers: b.markers_m.clone(),
                })
                .collect(),
            ..PipelineConfig::default()
        },
        warmup_sets: WARMUP_SETS,
    };
    let mut recorder = match &opts.record {
        Some(d) => Some(SessionRecorder::create_with(
            d,
            rig.calibration(),
            &stage_cfg,
            crate::recorder::RecorderOptions {
                frames: opts.record_frames,
                ..crate::recorder::RecorderOptions::default()
            },
        )?),
        None => None,
    };
    let frames_dir = recorder
        .as_ref()
        .and_then(|r| r.frames_dir().map(Path::to_owned));
    // Cost of `record` on the fusion thread, ns (preallocated, no allocation per set).
    let mut record_ns = hdrhistogram::Histogram::<u64>::new_with_bounds(1, 1_000_000_000, 3)
        .map_err(|e| DemoError::Options(format!("histogram: {e}")))?;
    // The world first, so the cameras render it from their first frame on.
    let mut sim = SimProcess::spawn(&opts.exe, &rig_path, &prefix).map_err(DemoError::Sim)?;
    let mut supervisor = Supervisor::start_recording(
        &opts.exe,
        &rig_path,
        Some(&prefix),
        &names,
        frames_dir.as_deref(),
    )?;
    let seconds_ns = (opts.seconds * 1e9) as u64;
    let servo = if opts.servo {
        Some(DemoServo::start(
            config.clone(),
            rig.name().to_owned(),
            period_ns,
            opts.seconds + FIRST_SET_TIMEOUT_NS as f64 * 1e-9,
        )?)
    } else {
        None
    };
    let scene = DemoScene { epoch_ns: 0 };
    let mut accuracy = Accuracy::new(scene);
    let first_set = Cell::new(None::<u64>);
    let last_set = Cell::new(0u64);
    let measured_from = Cell::new(0u64);
    let seen = Cell::new(0u64);
    let started = monotonic_ns();
    let mut sim_error = None;
    let tty = std::io::stderr().is_terminal();
    let mut restart_error = None;
    let result = stage::run(
        &config,
        &stage_cfg,
        rig.calibration().cameras.as_slice(),
        |now: u64| match first_set.get() {
            Some(t0) => now >= t0 + seconds_ns,
            None => now >= started + FIRST_SET_TIMEOUT_NS,
        },
        |msg, pipeline| {
            if let Some(r) = recorder.as_mut() {
                let t = monotonic_ns();
                r.record(msg, pipeline);
                let _ = record_ns.record(monotonic_ns().saturating_sub(t).max(1));
            }
            let now = monotonic_ns();
            if first_set.get().is_none() {
                first_set.set(Some(now));
            }
            seen.set(seen.get() + 1);
            if seen.get() == WARMUP_SETS {
                measured_from.set(now);
            }
            if seen.get() > WARMUP_SETS {
                last_set.set(now);
                accuracy.record(msg, msg.stamps.exposure_ns);
            }
        },
        |status| {
            let line = status.to_string();
            if tty {
                eprint!("\r{line}\x1b[K");
            } else {
                eprintln!("{line}");
            }
            if let Err(e) = supervisor.restart_dead() {
                restart_error = Some(e);
            }
            if let Err(e) = sim.check() {
                sim_error.get_or_insert(e);
            }
        },
    );
    if tty {
        eprintln!();
    }
    let servo = servo.map(DemoServo::finish).transpose();
    supervisor.shutdown();
    sim.stop();
    let restarts = supervisor.restarts();
    drop(supervisor);
    let recording = recorder.take().map(SessionRecorder::finish).transpose();
    let report = result?;
    let recording = recording?.map(|r| {
        eprintln!(
            "recorded {} frame sets ({} dropped, {} bytes) to {}",
            r.records,
            r.dropped,
            r.bytes,
            r.dir.display()
        );
        RecordingSummary {
            dir: r.dir,
            records: r.records,
            dropped: r.dropped,
            bytes: r.bytes,
            record_call_p50_ns: record_ns.value_at_quantile(0.5),
            record_call_p99_ns: record_ns.value_at_quantile(0.99),
        }
    });
    // A crashed child explains a damaged frames directory: report it first.
    if let Some(e) = restart_error {
        return Err(e.into());
    }
    if let Some(e) = sim_error {
        return Err(DemoError::Sim(e));
    }
    let frames = frames_dir
        .as_deref()
        .map(crate::recorder::frames::summarize)
        .transpose()?;
    let servo = servo?.flatten();
    if first_set.get().is_none() {
        return Err(DemoError::NoFrames(FIRST_SET_TIMEOUT_NS / 1_000_000_000));
    }
    if seen.get() <= WARMUP_SETS {
        return Err(DemoError::Options(format!(
            "only {} frame sets in {} s: too short to measure (the first {WARMUP_SETS} are \
             warm-up); give more --seconds",
            seen.get(),
            opts.seconds
        )));
    }
    let t0 = measured_from.get();
    // iceoryx2 0.10 keeps one `*.global_mgmt` file per prefix after its last node is
    // gone; the prefix is this run's own, so that file is removed here (once the
    // children's files are gone) and only anything else counts as left over.
    cleanup.run();
    let leftovers = crate::supervisor::shm_files(&prefix);
    let span_s = (last_set.get().saturating_sub(t0)) as f64 * 1e-9;
    let m = &report.metrics;
    let acc = accuracy.report();
    let summary = DemoSummary {
        cameras: opts.cameras,
        trigger_hz: 1e9 / period_ns as f64,
        seconds: span_s,
        fused_hz: if span_s > 0.0 {
            (seen.get() - WARMUP_SETS - 1) as f64 / span_s
        } else {
            0.0
        },
        frames_complete: report.assembly.complete,
        frames_partial: report.assembly.partial,
        frames_dropped: report.assembly.dropped,
        frames_late: report.assembly.late_frames,
        camera_frames_dropped: report.camera_dropped.clone(),
        capture_restarts: restarts,
        rms_error_mm: acc.rms_error_mm,
        rigid_body_rms_mm: acc.rigid_body_rms_mm,
        rigid_body_rms_deg: acc.rigid_body_rms_deg,
        id_switches: acc.id_switches,
        accuracy: acc,
        latency_us: LatencySummary::from_metrics(m),
        servo_rms_mm: servo.as_ref().and_then(|s| s.rms_tracking_error_mm),
        servo,
        shm_leftovers: leftovers,
        recording,
        frames,
    };
    print_table(&summary);
    if let Some(path) = &opts.summary {
        let json = serde_json::to_string_pretty(&summary).map_err(|e| DemoError::Summary {
            path: path.clone(),
            reason: e.to_string(),
        })?;
        std::fs::write(path, json + "\n").map_err(|e| DemoError::Summary {
            path: path.clone(),
            reason: e.to_string(),
        })?;
    }
    Ok(summary)
}

fn print_table(s: &DemoSummary) {
    let mut out = std::io::stdout().lock();
    let _ = writeln!(
        out,
        "\nocellus demo: {} cameras, {:.0} Hz trigger, {:.1} s tracked",
        s.cameras, s.trigger_hz, s.seconds
    );
    let _ = writeln!(
        out,
        "  fused {:.1} Hz   sets complete {}  partial {}  dropped {}  late frames {}  camera drops {:?}  restarts {:?}",
        s.fused_hz,
        s.frames_complete,
        s.frames_partial,
        s.frames_dropped,
        s.frames_late,
        s.camera_frames_dropped,
        s.capture_restarts
    );
    let _ = s.latency_us.write_table(&mut out);
    let a = &s.accuracy;
    let _ = writeln!(
        out,
        "  accuracy vs ground truth: free markers {:.3} mm RMS ({} samples, {} missed), {} ID switches",
        a.rms_error_mm, a.free_samples, a.missed, a.id_switches
    );
    let _ = writeln!(
        out,
        "                            rigid body {:.3} mm / {:.3}° RMS ({} samples, {} without pose)",
        a.rigid_body_rms_mm, a.rigid_body_rms_deg, a.rigid_body_samples, a.rigid_body_missed
    );
    if let Some(f) = &s.frames {
        let _ = crate::run::write_frames_line(&mut out, f);
    }
    if let Some(v) = &s.servo {
        let rms = v
            .rms_tracking_error_mm
            .map_or("n/a (run shorter than the window)".to_owned(), |r| {
                format!("{r:.3} mm RMS")
            });
        let settled = v.settling_time_s.map_or("never settled".to_owned(), |t| {
            format!("settled at {t:.1} s")
        });
        let _ = writeln!(
            out,
            "  servo (closed loop, gantry tip vs target): {rms} after {:.0} s, {settled}; \
             loop {:.1} Hz, jitter p99 {:.0} µs; {} commands, {} holds, {} safety events",
            v.settle_window_s,
            v.loop_hz,
            v.loop_jitter_us_p99,
            v.commands_sent,
            v.holds_sent,
            v.safety_events
        );
    }
    if s.shm_leftovers > 0 {
        let _ = writeln!(out, "  warning: {} files left in /dev/shm", s.shm_leftovers);
    }
}

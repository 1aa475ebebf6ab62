//! The one launcher: brings a rig up and down. Every command that runs a rig live —
//! `ocellus run`, `ocellus demo`, the servo experiments, `ocellus calibrate wand --live` —
//! goes through [`Launch`], so they share one start-up and one shutdown order:
//!
//! 1. the run's iceoryx2 domain (the rig's `transport.prefix`, or a per-run prefix) and
//!    the fusion stage's settings, by the one rule [`StageConfig::for_rig`];
//! 2. the session recorder, if asked (`--record DIR [--record-frames]`);
//! 3. the sim world process, when the rig's scene is the sim world, so the cameras
//!    render it from their first frame on;
//! 4. one capture process per camera ([`Supervisor`]), restarted when one dies;
//! 5. the fusion stage — on the calling thread with [`Hooks`] ([`Launch::run_fusion`]),
//!    or on a thread of its own while the caller runs a servo loop
//!    ([`Launch::spawn_fusion`] and [`Launch::poll`]);
//! 6. [`Launch::finish`]: fusion stopped, capture processes and the sim world stopped,
//!    the recording finished (what was recorded is kept whatever failed), and the run's
//!    iceoryx2 domain cleaned, so nothing of the run is left in `/dev/shm`; a generated
//!    rig's temporary directory is removed last.
//!
//! A caller's own parts (a servo thread, an accuracy report, a calibration collector)
//! start between [`Launch::start`] and the fusion stage and stop before
//! [`Launch::finish`]: the robot holds while vision still runs.

pub mod generated;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

use hdrhistogram::Histogram;
use iceoryx2::config::Config;

use crate::fusion::pipeline::FusionPipeline;
use crate::fusion::stage::{self, StageConfig, StageError, StageReport, Status};
use crate::realtime::{ProcessState, RealtimeReport};
use crate::recorder::frames::FramesReport;
use crate::recorder::{RecorderOptions, RecordingReport, SessionError, SessionRecorder};
use crate::rig::{Rig, RigError, SceneSettings};
use crate::sim::process::SimProcess;
use crate::supervisor::{Supervisor, SupervisorError, remove_idle_global_mgmt, shm_files};
use crate::wire::TracksMessage;

/// [`LaunchError::DomainBusy`] if any of `cameras` already has a frame publisher in the
/// domain of `config` (checked before this run starts any process of its own).
fn refuse_foreign_publishers(
    config: &iceoryx2::config::Config,
    rig: &str,
    cameras: &[String],
) -> Result<(), LaunchError> {
    use iceoryx2::node::NodeView;
    use iceoryx2::prelude::*;
    let node = ocellus_capture::transport::create_node::<ipc::Service>(config)?;
    let mut busy = Vec::new();
    for camera in cameras {
        let name = ocellus_capture::transport::frames_service_name(rig, camera)?;
        let service_name =
            ServiceName::new(&name).map_err(|e| {
                ocellus_capture::transport::TransportError::from(
                    ocellus_capture::ipc::IpcError::new(name.clone(), "service name", e),
                )
            })?;
        let exists =
            ipc::Service::does_exist(
                &service_name,
                config,
                iceoryx2::service::messaging_pattern::MessagingPattern::PublishSubscribe,
            )
            .map_err(|e| {
                ocellus_capture::transport::TransportError::from(
                    ocellus_capture::ipc::IpcError::new(name.clone(), "does_exist", e),
                )
            })?;
        if !exists {
            continue;
        }
        let services = ocellus_capture::transport::open_frame_services(&node, rig, camera)?;
        if services.frames().dynamic_config().number_of_publishers() > 0 {
            busy.push(camera.clone());
        }
    }
    drop(node);
    if busy.is_empty() {
        return Ok(());
    }
    let me = std::process::id() as i32;
    let mut pids = Vec::new();
    let _ = iceoryx2::node::Node::<ipc::Service>::list(config, |state| {
        if let iceoryx2::node::NodeState::Alive(view) = state
            && let Ok(pid) = view.id().pid::<ipc::Service>()
        {
            let pid = pid.value();
            if pid != me && !pids.contains(&pid) {
                pids.push(pid);
            }
        }
        CallbackProgression::Continue
    });
    pids.sort_unstable();
    Err(LaunchError::DomainBusy {
        rig: rig.to_owned(),
        prefix: config.global.prefix.to_string(),
        cameras: busy,
        pids,
    })
}

/// The longest `--seconds` a run accepts (about 11.6 days): a stop time is
/// `start + seconds · 1e9` ns, and `1e20` used to overflow into nonsense or zero.
pub const MAX_RUN_SECONDS: f64 = 1e6;

/// How far into [`Launch::run_fusion`] the run's threads are read from `/proc` for the
/// `[realtime]` report, s: every hot thread has applied its settings by then.
pub const OBSERVE_AFTER_S: f64 = 2.0;

/// `Err(message)` unless `seconds` is a usable run length (finite, positive, at most
/// [`MAX_RUN_SECONDS`]).
pub fn check_seconds(seconds: f64) -> Result<(), String> {
    if seconds.is_finite() && seconds > 0.0 && seconds <= MAX_RUN_SECONDS {
        Ok(())
    } else {
        Err(format!(
            "--seconds {seconds} must be a positive number of at most {MAX_RUN_SECONDS} s"
        ))
    }
}

/// Errors of bringing a rig up, running it, or bringing it down.
#[derive(Debug, thiserror::Error)]
pub enum LaunchError {
    /// Another process already publishes frames of this rig's cameras in this iceoryx2
    /// domain: a second run of the same rig, or processes of an earlier run still alive.
    /// Fusing their frames would report someone else's tracking as this run's.
    #[error(
        "rig {rig:?} is already running in iceoryx2 domain {prefix:?}: cameras {cameras:?} \
         are published by another process (live processes of the domain: {pids:?}); stop \
         them, or start this run with another --iox-prefix"
    )]
    DomainBusy {
        /// The rig's name.
        rig: String,
        /// The iceoryx2 prefix.
        prefix: String,
        /// The cameras whose frame service has a publisher.
        cameras: Vec<String>,
        /// Process ids of the domain's live nodes (other than this process).
        pids: Vec<i32>,
    },
    /// A camera's source cannot be opened (checked before any process starts).
    #[error(transparent)]
    Source(Box<crate::capture_process::CaptureError>),
    /// The rig file is unusable.
    #[error(transparent)]
    Rig(#[from] RigError),
    /// The rig's iceoryx2 configuration is unusable.
    #[error("{rig}: transport: {source}")]
    Transport {
        /// The rig file.
        rig: PathBuf,
        /// Why.
        source: ocellus_capture::transport::TransportError,
    },
    /// Checking the domain for another run's publishers failed.
    #[error(transparent)]
    DomainCheck(#[from] ocellus_capture::transport::TransportError),
    /// A capture process could not be started or restarted.
    #[error(transparent)]
    Supervisor(#[from] SupervisorError),
    /// The rig's sim world process could not start, or died.
    #[error("sim world (ocellus sim --rig {rig}): {reason}")]
    Sim {
        /// The rig file.
        rig: PathBuf,
        /// Why.
        reason: String,
    },
    /// The session recording could not be created or finished.
    #[error(transparent)]
    Record(#[from] SessionError),
    /// The fusion stage failed.
    #[error(transparent)]
    Stage(#[from] StageError),
    /// The fusion thread ended (or panicked) while the run went on.
    #[error("fusion stage stopped: {0}")]
    FusionStopped(String),
    /// An output (`[[outputs]]`) could not start.
    #[error(transparent)]
    Output(#[from] crate::outputs::OutputError),
    /// The takes directory (`--takes`) is unusable.
    #[error("--takes: {0}")]
    Takes(#[from] crate::recorder::takes::TakeError),
    /// SIGINT/SIGTERM.
    #[error("interrupted")]
    Interrupted,
    /// The outputs asked on the command line clash with the rig's (a port in use).
    #[error("{0}")]
    Options(String),
}

/// What to record (`--record DIR [--record-frames]`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordSpec {
    /// The new session directory.
    pub dir: PathBuf,
    /// Also every camera's raw frames into `DIR/frames`.
    pub frames: bool,
}

/// How to bring a rig up.
#[derive(Debug, Clone)]
pub struct LaunchSpec {
    /// The `ocellus` executable the capture and sim processes are started from.
    pub exe: PathBuf,
    /// iceoryx2 prefix of this run (default: the rig's `transport.prefix`).
    pub iox_prefix: Option<String>,
    /// Record the session.
    pub record: Option<RecordSpec>,
    /// Frame sets left out of the statistics at the start.
    pub warmup_sets: u64,
    /// The offboard vehicles' control socket (`ocellus run --control`).
    pub control: Option<PathBuf>,
    /// Start the rig's `[[outputs]]` and `[[vehicles]]`. Off where the rig runs for
    /// another purpose (`calibrate wand --live`, `ocellus mask`): no server opens and no
    /// vehicle is streamed to or flown.
    pub outputs: bool,
    /// Outputs started besides the rig's (`ocellus run --ui`), checked with them; started
    /// even where [`LaunchSpec::outputs`] is off (`calibrate wand --live --ui`).
    pub extra_outputs: Vec<crate::rig::outputs::OutputSettings>,
    /// A live calibration's state, for the UI among the outputs to show.
    pub calibration: Option<crate::outputs::ui::CalibrationFeed>,
    /// Takes started and stopped from the UI go into this directory (`--takes DIR`,
    /// [`crate::recorder::takes`]); only with [`Launch::run_fusion`].
    pub takes: Option<PathBuf>,
}

impl LaunchSpec {
    /// The rig as it is, from `exe`: its own prefix and outputs, nothing recorded, no
    /// warm-up, no control socket, nothing besides; callers change what they need.
    pub fn of_exe(exe: PathBuf) -> Self {
        LaunchSpec {
            exe,
            iox_prefix: None,
            record: None,
            warmup_sets: 0,
            control: None,
            outputs: true,
            extra_outputs: Vec::new(),
            calibration: None,
            takes: None,
        }
    }
}

/// The caller's part of a fusion stage run on the calling thread.
pub trait Hooks {
    /// Called at least once a second; `true` ends the run.
    fn should_stop(&mut self, _now_ns: u64) -> bool {
        false
    }
    /// Every published tracks message, after the recorder took it.
    fn on_tracks(&mut self, _msg: &TracksMessage, _pipeline: &FusionPipeline) {}
    /// The stage's status, about once a second.
    fn on_status(&mut self, _status: &Status) {}
}

/// No hooks.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoHooks;

impl Hooks for NoHooks {}

/// What bringing the rig down reports.
#[derive(Debug)]
pub struct LaunchReport {
    /// Capture-process restarts, per camera.
    pub capture_restarts: Vec<u32>,
    /// The session recording (`None` without `--record`); an error if finishing it
    /// failed (what was written before stays).
    pub recording: Option<Result<RecordingReport, SessionError>>,
    /// Cost of one `record` call on the fusion thread, ns, median and 99th percentile
    /// (with `--record`).
    pub record_call_ns: Option<[u64; 2]>,
    /// The raw-frame files (with `--record-frames`).
    pub frames_dir: Option<PathBuf>,
    /// Cameras whose frame recording stopped on an I/O error (a full disk): their files
    /// hold the frames before it.
    pub frames_incomplete: Vec<String>,
    /// A part that failed while the rig ran: a capture process that could not be
    /// restarted, or the sim world.
    pub failure: Option<LaunchError>,
    /// Files of the run's iceoryx2 domain left in /dev/shm after shutdown (should be 0).
    pub shm_leftovers: usize,
    /// The rig's outputs (`[[outputs]]`), in rig order.
    pub outputs: Vec<crate::outputs::OutputReport>,
    /// The takes recorded from the UI (`--takes`), oldest first.
    pub takes: Vec<crate::recorder::takes::TakeReport>,
}

impl LaunchReport {
    /// What `--record-frames` wrote (read back from the frames directory).
    pub fn frames(&self) -> Result<Option<FramesReport>, SessionError> {
        self.frames_dir
            .as_deref()
            .map(crate::recorder::frames::summarize)
            .transpose()
    }
}

/// A rig brought up (see the module docs). Dropping it stops everything, in order.
pub struct Launch {
    rig: Rig,
    config: Config,
    prefix: String,
    stage: StageConfig,
    recorder: Option<SessionRecorder>,
    record_ns: Histogram<u64>,
    frames_dir: Option<PathBuf>,
    /// The takes' control and the fusion thread's side of them (`--takes`).
    takes: Option<(
        crate::recorder::takes::Takes,
        crate::recorder::takes::TakeSlot,
    )>,
    fusion: Option<FusionThread>,
    /// The rig's outputs, each on its own thread with its own tracks subscription.
    outputs: Option<crate::outputs::Outputs>,
    children: Children,
    /// Reads what the run's threads run with from `/proc`, once, a few seconds into the
    /// run (off the fusion thread: reading `/proc` takes milliseconds).
    observer: Option<JoinHandle<Vec<ProcessState>>>,
    // Dropped after the children: the domain, then the generated rig's directory.
    domain: Option<DomainCleanup>,
    _temp_dir: Option<tempfile::TempDir>,
}

impl std::fmt::Debug for Launch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Launch")
            .field("rig", &self.rig.path())
            .field("prefix", &self.prefix)
            .finish_non_exhaustive()
    }
}

/// The rig's processes, and the first failure among them.
struct Children {
    rig_path: PathBuf,
    supervisor: Option<Supervisor>,
    sim: Option<SimProcess>,
    failure: Option<LaunchError>,
}

impl Children {
    fn sim_error(&self, reason: String) -> LaunchError {
        LaunchError::Sim {
            rig: self.rig_path.clone(),
            reason,
        }
    }

    /// This process (the fusion stage's), each capture process and the sim world, with
    /// their PIDs.
    fn processes(&self, cameras: &[String]) -> Vec<(String, u32)> {
        let mut out = vec![("fusion (this process)".to_owned(), std::process::id())];
        if let Some(s) = &self.supervisor {
            out.extend(
                cameras
                    .iter()
                    .enumerate()
                    .filter_map(|(i, c)| Some((format!("capture {c}"), s.pid(i)?))),
            );
        }
        if let Some(pid) = self.sim.as_ref().and_then(SimProcess::pid) {
            out.push(("sim world".to_owned(), pid));
        }
        out
    }

    /// Reads [`Children::processes`]' state on a thread of its own.
    fn observe(&self, cameras: &[String]) -> Option<JoinHandle<Vec<ProcessState>>> {
        let procs = self.processes(cameras);
        std::thread::Builder::new()
            .name("realtime-observe".into())
            .spawn(move || {
                procs
                    .iter()
                    .filter_map(|(name, pid)| crate::realtime::observe(name, *pid))
                    .collect()
            })
            .ok()
    }

    /// Restarts capture processes that died and checks the sim world; `false` once a part
    /// failed (kept for [`LaunchReport::failure`]).
    fn housekeeping(&mut self) -> bool {
        if self.failure.is_some() {
            return false;
        }
        if let Some(s) = self.supervisor.as_mut() {
            match s.restart_dead() {
                Ok(0) => {}
                Ok(n) => tracing::warn!(restarted = n, "capture process(es) restarted"),
                Err(e) => self.failure = Some(e.into()),
            }
        }
        if let Some(Err(reason)) = self.sim.as_mut().map(SimProcess::check) {
            self.failure = Some(self.sim_error(reason));
        }
        self.failure.is_none()
    }

    /// Stops the capture processes, then the sim world; returns the restart counts and
    /// the cameras whose frame recordings are incomplete.
    fn stop(&mut self) -> (Vec<u32>, Vec<String>) {
        let restarts = self
            .supervisor
            .as_ref()
            .map(Supervisor::restarts)
            .unwrap_or_default();
        let mut incomplete = Vec::new();
        if let Some(mut s) = self.supervisor.take() {
            s.shutdown();
            incomplete = s.incomplete_recordings();
        }
        if let Some(mut sim) = self.sim.take() {
            sim.stop();
        }
        (restarts, incomplete)
    }
}

struct FusionThread {
    stop: Arc<AtomicBool>,
    handle: JoinHandle<Result<StageReport, StageError>>,
}

impl FusionThread {
    fn join(self) -> Result<StageReport, LaunchError> {
        self.stop.store(true, Ordering::Relaxed);
        match self.handle.join() {
            Ok(r) => Ok(r?),
            Err(_) => Err(LaunchError::FusionStopped("it panicked".into())),
        }
    }
}

impl Launch {
    /// Brings `rig` up: domain, recorder, sim world, capture processes (steps 1–4 of the
    /// module docs). The children load the rig from its file, `rig.path()`.
    pub fn start(rig: Rig, spec: &LaunchSpec) -> Result<Launch, LaunchError> {
        Self::start_in(rig, spec, None)
    }

    /// [`Launch::start`] for a rig written into `temp_dir` (a [`generated`] rig), which is
    /// removed at the end.
    pub fn start_in(
        rig: Rig,
        spec: &LaunchSpec,
        temp_dir: Option<tempfile::TempDir>,
    ) -> Result<Launch, LaunchError> {
        let config = rig
            .iceoryx_config(spec.iox_prefix.as_deref())
            .map_err(|source| LaunchError::Transport {
                rig: rig.path().to_owned(),
                source,
            })?;
        let prefix = config.global.prefix.to_string();
        let stage = StageConfig::for_rig(&rig, spec.warmup_sets);
        let recorder = match &spec.record {
            Some(r) => Some(SessionRecorder::create_with(
                &r.dir,
                rig.calibration(),
                &stage,
                RecorderOptions {
                    frames: r.frames,
                    ..RecorderOptions::default()
                },
            )?),
            None => None,
        };
        let frames_dir = recorder
            .as_ref()
            .and_then(|r| r.frames_dir().map(Path::to_owned));
        // 3 significant digits over 1 ns..1 s: allocated once, here.
        let record_ns =
            Histogram::<u64>::new_with_bounds(1, 1_000_000_000, 3).map_err(StageError::Metrics)?;
        let mut launch = Launch {
            domain: Some(DomainCleanup(config.clone())),
            _temp_dir: temp_dir,
            children: Children {
                rig_path: rig.path().to_owned(),
                supervisor: None,
                sim: None,
                failure: None,
            },
            prefix,
            stage,
            recorder,
            record_ns,
            frames_dir,
            takes: None,
            fusion: None,
            outputs: None,
            observer: None,
            config,
            rig,
        };
        if let Some(dir) = &spec.takes {
            // Takes are started from the UI: without one, nothing could start them.
            let rig_outputs: &[crate::rig::outputs::OutputSettings] = if spec.outputs {
                &launch.rig.file().outputs
            } else {
                &[]
            };
            let has_ui = rig_outputs
                .iter()
                .chain(&spec.extra_outputs)
                .any(|o| matches!(o, crate::rig::outputs::OutputSettings::Ui(_)));
            if !has_ui {
                return Err(LaunchError::Options(format!(
                    "--takes {}: takes are started from the web UI; add --ui (or an \
                     [[outputs]] kind = \"ui\" to {})",
                    dir.display(),
                    launch.rig.path().display()
                )));
            }
            launch.takes = Some(crate::recorder::takes::Takes::new(
                dir,
                launch.rig.calibration(),
                &launch.stage,
                RecorderOptions::default(),
                launch.stage.mask_updates.clone(),
            )?);
        }
        refuse_foreign_publishers(&launch.config, launch.rig.name(), &launch.stage.cameras)?;
        crate::capture_process::preflight(&launch.rig, &launch.stage.cameras, &launch.config)
            .map_err(|e| LaunchError::Source(Box::new(e)))?;
        // Before the cameras: a port in use fails the start-up before anything runs.
        // The rig's own outputs and vehicles only where the run is for tracking.
        let (mut outputs, vehicles) = if spec.outputs {
            (
                launch.rig.file().outputs.clone(),
                launch.rig.file().vehicles.as_slice(),
            )
        } else {
            (Vec::new(), &[][..])
        };
        outputs.extend(spec.extra_outputs.iter().cloned());
        if !spec.extra_outputs.is_empty() {
            let bodies: Vec<&str> = launch
                .rig
                .rigid_bodies()
                .map(|(_, b)| b.name.as_str())
                .collect();
            crate::rig::outputs::validate(&outputs, &bodies).map_err(|e| {
                LaunchError::Options(format!("{}: {e}", launch.rig.path().display()))
            })?;
        }
        if !outputs.is_empty() || !vehicles.is_empty() {
            // The stage's masks follow the UI's edits, unless the run records its
            // session (whose settings are the masks it started with).
            if launch.recorder.is_some() {
                launch.stage.mask_updates.freeze();
            }
            let mut info = crate::outputs::RigInfo::of(&launch.rig);
            info.mask_updates = Some(launch.stage.mask_updates.clone());
            info.calibration = spec.calibration.clone();
            info.takes = launch.takes.as_ref().map(|(t, _)| t.clone());
            info.warmup_sets = spec.warmup_sets;
            launch.outputs = Some(crate::outputs::Outputs::start(
                &launch.config,
                &info,
                &outputs,
                vehicles,
                &launch.rig.file().realtime,
                spec.control.as_deref(),
            )?);
        }
        if matches!(launch.rig.file().scene, SceneSettings::Sim) {
            let private_dir = launch._temp_dir.as_ref().map(tempfile::TempDir::path);
            let sim = SimProcess::spawn(&spec.exe, launch.rig.path(), &launch.prefix, private_dir)
                .map_err(|reason| launch.children.sim_error(reason))?;
            launch.children.sim = Some(sim);
        }
        launch.children.supervisor = Some(Supervisor::start_recording(
            &spec.exe,
            launch.rig.path(),
            spec.iox_prefix.as_deref(),
            &launch.stage.cameras,
            launch.frames_dir.as_deref(),
        )?);
        Ok(launch)
    }

    /// The rig.
    pub fn rig(&self) -> &Rig {
        &self.rig
    }

    /// The run's iceoryx2 configuration (for the caller's own nodes: servo, clients).
    pub fn config(&self) -> &Config {
        &self.config
    }

    /// The run's iceoryx2 prefix.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }

    /// The fusion stage's settings ([`StageConfig::for_rig`]).
    pub fn stage(&self) -> &StageConfig {
        &self.stage
    }

    /// SIGKILLs camera `i`'s capture process and does not restart it (a camera lost);
    /// `false` if there is no such camera.
    pub fn kill_camera(&mut self, i: usize) -> bool {
        self.children
            .supervisor
            .as_mut()
            .is_some_and(|s| i < self.stage.cameras.len() && s.kill(i))
    }

    /// PID of camera `i`'s capture process.
    pub fn camera_pid(&self, i: usize) -> Option<u32> {
        self.children.supervisor.as_ref()?.pid(i)
    }

    /// The run's `[realtime]` report: the rig's settings, `outcomes` (what the launcher's
    /// threads applied: the stage's, the servo's; the output threads' are added here), and
    /// what was in effect for this process, each capture process and the sim world, read
    /// from `/proc` [`OBSERVE_AFTER_S`] into [`Launch::run_fusion`] (or now, if it ran
    /// shorter). Call it before [`Launch::finish`].
    pub fn realtime_report(
        &mut self,
        mut outcomes: Vec<crate::realtime::Outcome>,
    ) -> RealtimeReport {
        if let Some(o) = &self.outputs {
            outcomes.extend(o.realtime_outcomes());
        }
        let observed = match self.observer.take().map(JoinHandle::join) {
            Some(Ok(v)) => v,
            // A run shorter than the observer's delay: as things are now.
            _ => self
                .children
                .processes(&self.stage.cameras)
                .iter()
                .filter_map(|(name, pid)| crate::realtime::observe(name, *pid))
                .collect(),
        };
        RealtimeReport {
            settings: self.rig.file().realtime.clone(),
            outcomes,
            observed,
        }
    }

    /// Runs the fusion stage on this thread until `hooks` or a termination signal stop
    /// it, or a part fails (then [`LaunchReport::failure`] says which): every tracks
    /// message is recorded (with `--record`) and handed to `hooks`; about once a second
    /// the status goes to `hooks` and dead capture processes are restarted.
    pub fn run_fusion(&mut self, hooks: &mut impl Hooks) -> Result<StageReport, StageError> {
        let cameras = self.rig.calibration().cameras.clone();
        let Launch {
            config,
            stage,
            recorder,
            record_ns,
            children,
            observer,
            outputs,
            takes,
            ..
        } = self;
        let failed = std::cell::Cell::new(children.failure.is_some());
        let hooks = std::cell::RefCell::new(hooks);
        let slot = std::cell::RefCell::new(takes.as_mut().map(|(_, slot)| slot));
        stage::run::<iceoryx2::prelude::ipc::Service>(
            config,
            stage,
            &cameras,
            |now: u64| failed.get() || hooks.borrow_mut().should_stop(now),
            |msg, pipeline| {
                if let Some(r) = recorder.as_mut() {
                    let t = ocellus_clock::monotonic_ns();
                    r.record(msg, pipeline);
                    let dt = ocellus_clock::monotonic_ns().saturating_sub(t);
                    let _ = record_ns.record(dt.max(1));
                }
                if let Some(s) = slot.borrow_mut().as_mut() {
                    s.on_tracks(msg, pipeline);
                }
                hooks.borrow_mut().on_tracks(msg, pipeline);
            },
            |status| {
                if let Some(s) = slot.borrow_mut().as_mut() {
                    s.commands();
                }
                hooks.borrow_mut().on_status(status);
                if !children.housekeeping() {
                    failed.set(true);
                }
                if let Some(o) = outputs.as_mut() {
                    o.check();
                }
                if status.elapsed_s >= OBSERVE_AFTER_S && observer.is_none() {
                    *observer = children.observe(&stage.cameras);
                }
            },
        )
    }

    /// Starts the fusion stage on a thread of its own (no recorder, no hooks), for a
    /// caller that runs its own loop and calls [`Launch::poll`] about once per tick.
    pub fn spawn_fusion(&mut self) -> Result<(), LaunchError> {
        let stop = Arc::new(AtomicBool::new(false));
        let (config, stage, cameras, flag) = (
            self.config.clone(),
            self.stage.clone(),
            self.rig.calibration().cameras.clone(),
            stop.clone(),
        );
        let handle = std::thread::Builder::new()
            .name("fusion".into())
            .spawn(move || {
                stage::run::<iceoryx2::prelude::ipc::Service>(
                    &config,
                    &stage,
                    &cameras,
                    |_now: u64| flag.load(Ordering::Relaxed),
                    |_, _| {},
                    |status| tracing::debug!(%status, "fusion"),
                )
            })
            .map_err(|e| LaunchError::FusionStopped(format!("cannot start the thread: {e}")))?;
        self.fusion = Some(FusionThread { stop, handle });
        Ok(())
    }

    /// Housekeeping for [`Launch::spawn_fusion`]'s caller: crashed capture processes are
    /// restarted (killed ones are not); a part that failed, or a fusion thread that
    /// ended, is an error.
    pub fn poll(&mut self) -> Result<(), LaunchError> {
        if let Some(o) = self.outputs.as_mut() {
            o.check();
        }
        if !self.children.housekeeping()
            && let Some(e) = self.children.failure.take()
        {
            return Err(e);
        }
        if self.fusion.as_ref().is_some_and(|f| f.handle.is_finished()) {
            let why = match self.fusion.take().map(FusionThread::join) {
                Some(Ok(_)) => "it ended (a termination signal?)".to_owned(),
                Some(Err(e)) => e.to_string(),
                None => "it had already stopped".to_owned(),
            };
            return Err(LaunchError::FusionStopped(why));
        }
        Ok(())
    }

    /// Brings the rig down (step 6 of the module docs) and reports. With
    /// [`Launch::spawn_fusion`], the fusion thread's report comes back too.
    pub fn finish(mut self) -> (LaunchReport, Option<Result<StageReport, LaunchError>>) {
        let fusion = self.fusion.take().map(FusionThread::join);
        let outputs = self
            .outputs
            .take()
            .map(crate::outputs::Outputs::finish)
            .unwrap_or_default();
        let (capture_restarts, frames_incomplete) = self.children.stop();
        let recording = self.recorder.take().map(SessionRecorder::finish);
        // A take that records ends with the run; then the outputs' view of them goes.
        let takes = match self.takes.take() {
            Some((control, slot)) => {
                slot.finish();
                control.reports()
            }
            None => Vec::new(),
        };
        let record_call_ns = recording
            .is_some()
            .then(|| [0.5, 0.99].map(|q| self.record_ns.value_at_quantile(q)));
        // The children's and the stage's nodes are gone: the domain's files go now.
        if let Some(d) = self.domain.take() {
            drop(d);
        }
        let report = LaunchReport {
            capture_restarts,
            recording,
            record_call_ns,
            frames_dir: self.frames_dir.take(),
            frames_incomplete,
            failure: self.children.failure.take(),
            shm_leftovers: shm_files(&self.prefix),
            outputs,
            takes,
        };
        (report, fusion)
    }
}

impl Drop for Launch {
    fn drop(&mut self) {
        if let Some(f) = self.fusion.take() {
            let _ = f.join();
        }
        drop(self.outputs.take());
        self.children.stop();
    }
}

/// Cleans the run's iceoryx2 domain when dropped (every way out), after the children are
/// gone: frees what dead processes left and removes the domain counter.
///
/// A child stopped moments after it was started (a run that fails at start-up) can be hit
/// by the signal before it has installed its handler; it then dies by the signal's default
/// action and leaves its iceoryx2 resources behind. Creating a node frees the resources
/// of dead nodes ([`ocellus_capture::transport::create_node`]), as the next start would.
struct DomainCleanup(Config);

impl Drop for DomainCleanup {
    fn drop(&mut self) {
        let prefix = self.0.global.prefix.to_string();
        match ocellus_capture::transport::create_node::<iceoryx2::prelude::ipc::Service>(&self.0) {
            Ok(node) => drop(node),
            Err(e) => tracing::warn!(%prefix, "cleaning the iceoryx2 domain: {e}"),
        }
        // Every process of the run is gone: a service description still in creation was
        // left by one of them (killed while it created the service), however young. Only
        // iceoryx2's shared default domain waits the usual age, for other applications.
        let age = if prefix == "iox2_" {
            ocellus_capture::transport::STALE_CREATION_AGE
        } else {
            std::time::Duration::ZERO
        };
        ocellus_capture::transport::remove_stale_service_creations(&self.0, age);
        remove_idle_global_mgmt(&prefix);
    }
}

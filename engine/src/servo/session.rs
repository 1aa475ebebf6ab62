//! [`Session`]: everything a servo experiment runs against — a generated rig around the
//! demo cameras with the sim world as its scene, `ocellus sim`, one `ocellus capture` per
//! camera, and the fusion stage (a thread of this process) publishing the tracks — with a
//! unique iceoryx2 prefix, so the servo loop closes through the whole pipeline.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use iceoryx2::prelude::*;
use ocellus_capture::synthetic::RenderSettings;
use ocellus_triangulate::calibration_file::Calibration;

use crate::capture_process::rig_config;
use crate::demo::rig::demo_cameras;
use crate::fusion::pipeline::PipelineConfig;
use crate::fusion::stage::{self, StageConfig, StageError, StageReport};
use crate::rig::{
    CameraSettings, DetectionSettings, ExposureSettings, Rig, RigFile, RigidBodySettings,
    SceneSettings, SourceSettings, SyntheticSourceSettings, TransportSettings, TriggerSettings,
};
use crate::servo::tracks::TracksClient;
use crate::sim::process::SimProcess;
use crate::sim::service::WorldSubscriber;
use crate::sim::settings::SimSettings;
use crate::supervisor::{Supervisor, SupervisorError};
use crate::tracker::RigidBodyConfig;

/// How long [`Session::start`] waits for the first tracks message.
pub const FIRST_TRACKS_TIMEOUT: Duration = Duration::from_secs(30);

/// Errors of a session.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// Bad settings.
    #[error("servo session: {0}")]
    Settings(String),
    /// Writing or loading the generated rig failed.
    #[error("servo session rig in {dir}: {reason}")]
    Rig {
        /// The directory.
        dir: PathBuf,
        /// Why.
        reason: String,
    },
    /// A child process could not be started.
    #[error(transparent)]
    Supervisor(#[from] SupervisorError),
    /// `ocellus sim` could not be started or died.
    #[error("sim world process: {0}")]
    Sim(String),
    /// The fusion stage failed.
    #[error("fusion stage: {0}")]
    Fusion(#[from] StageError),
    /// The fusion thread ended (or panicked) while the servo still ran.
    #[error("fusion stage stopped: {0}")]
    FusionStopped(String),
    /// An iceoryx2 operation failed.
    #[error("service '{service}': {operation}: {reason}")]
    Iceoryx {
        /// Service.
        service: String,
        /// What was attempted.
        operation: &'static str,
        /// The iceoryx2 error.
        reason: String,
    },
    /// A message of another layout arrived.
    #[error(
        "service '{service}': message with magic {magic:#x} version {version}: not this build's TracksMessage"
    )]
    Foreign {
        /// Service.
        service: String,
        /// Its magic.
        magic: u32,
        /// Its version.
        version: u32,
    },
    /// The sim world's services failed.
    #[error(transparent)]
    SimService(#[from] crate::sim::SimError),
    /// No tracks arrived in time.
    #[error(
        "no tracks within {0:?}: the cameras or the fusion stage did not start (run with RUST_LOG=info)"
    )]
    NoTracks(Duration),
    /// SIGINT/SIGTERM.
    #[error("interrupted")]
    Interrupted,
}

/// What to run.
#[derive(Debug, Clone)]
pub struct SessionSpec {
    /// Rig name (part of every service name).
    pub name: String,
    /// Demo cameras, 2..=4.
    pub cameras: usize,
    /// Camera trigger rate, Hz.
    pub rate_hz: f64,
    /// The sim world.
    pub sim: SimSettings,
    /// Rigid bodies for fusion to track; body IDs are 1, 2, … in this order.
    pub rigid_bodies: Vec<RigidBodySettings>,
    /// The `ocellus` executable.
    pub exe: PathBuf,
    /// Keep the generated rig here (else a temporary directory, removed at shutdown).
    pub rig_dir: Option<PathBuf>,
    /// Sensor noise of the synthetic cameras, grey levels.
    pub noise_sigma: f64,
    /// Distractor blobs per camera.
    pub distractors: u32,
}

/// What a session did.
#[derive(Debug, Clone)]
pub struct SessionReport {
    /// The fusion stage's report.
    pub fusion: StageReport,
    /// Restarts per camera.
    pub capture_restarts: Vec<u32>,
    /// Files of this session left in /dev/shm after shutdown (should be 0).
    pub shm_leftovers: usize,
}

/// A running session (see the module docs). Dropping it stops everything.
pub struct Session {
    rig: Rig,
    rig_path: PathBuf,
    temp_dir: Option<PathBuf>,
    prefix: String,
    node: Node<ipc::Service>,
    tracks: TracksClient,
    world: WorldSubscriber<ipc::Service>,
    supervisor: Option<Supervisor>,
    sim: Option<SimProcess>,
    stop: Arc<AtomicBool>,
    fusion: Option<JoinHandle<Result<StageReport, StageError>>>,
    period_ns: u64,
}

impl std::fmt::Debug for Session {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Session")
            .field("rig", &self.rig_path)
            .field("prefix", &self.prefix)
            .finish()
    }
}

fn rig_file(spec: &SessionSpec, names: &[String]) -> RigFile {
    let cameras = names
        .iter()
        .enumerate()
        .map(|(i, n)| {
            let mut render = RenderSettings {
                seed: i as u64 + 1,
                noise_sigma: spec.noise_sigma as f32,
                ..RenderSettings::default()
            };
            render.distractors.count = spec.distractors;
            CameraSettings {
                name: n.clone(),
                // Small per-camera delays, as a hardware trigger with cable skew gives.
                offset_us: i as i64 * 100,
                exposure_us: None,
                source: SourceSettings::Synthetic(SyntheticSourceSettings {
                    render,
                    readout_latency_us: 1000,
                }),
            }
        })
        .collect();
    RigFile {
        name: spec.name.clone(),
        calibration: PathBuf::from("calibration.toml"),
        trigger: TriggerSettings {
            rate_hz: spec.rate_hz,
        },
        exposure: ExposureSettings { exposure_us: 1000 },
        detection: DetectionSettings::default(),
        transport: TransportSettings::default(),
        scene: SceneSettings::Sim,
        fusion: Default::default(),
        rigid_bodies: spec.rigid_bodies.clone(),
        sim: Some(spec.sim.clone()),
        servo: None,
        cameras,
    }
}

fn write_rig(dir: &Path, spec: &SessionSpec) -> Result<(PathBuf, Vec<String>), SessionError> {
    let err = |reason: String| SessionError::Rig {
        dir: dir.to_owned(),
        reason,
    };
    std::fs::create_dir_all(dir).map_err(|e| err(e.to_string()))?;
    let cams = demo_cameras(spec.cameras).map_err(|e| err(e.to_string()))?;
    let names: Vec<String> = cams.iter().map(|c| c.name().to_owned()).collect();
    Calibration {
        cameras: cams,
        metadata: Default::default(),
    }
    .save(dir.join("calibration.toml"))
    .map_err(|e| err(e.to_string()))?;
    let text = toml::to_string_pretty(&rig_file(spec, &names)).map_err(|e| err(e.to_string()))?;
    let rig = dir.join("rig.toml");
    std::fs::write(
        &rig,
        format!("# Generated by an `ocellus servo` experiment (docs/SERVO.md).\n{text}"),
    )
    .map_err(|e| err(e.to_string()))?;
    Ok((rig, names))
}

impl Session {
    /// Writes the rig, starts the sim world, the capture processes and the fusion stage,
    /// and waits for the first tracks message.
    pub fn start(spec: &SessionSpec) -> Result<Session, SessionError> {
        if !(2..=4).contains(&spec.cameras) {
            return Err(SessionError::Settings(format!(
                "--cameras {} is out of range: the demo rig has 2 to 4 cameras",
                spec.cameras
            )));
        }
        let pid = std::process::id();
        let dir = spec
            .rig_dir
            .clone()
            .unwrap_or_else(|| std::env::temp_dir().join(format!("ocellus-{}-{pid}", spec.name)));
        let (rig_path, names) = write_rig(&dir, spec)?;
        let rig = Rig::load(&rig_path).map_err(|e| SessionError::Rig {
            dir: dir.clone(),
            reason: e.to_string(),
        })?;
        let prefix = format!("ocellus_{}_{pid}_", spec.name);
        let config = rig_config(&rig, Some(&prefix)).map_err(|e| SessionError::Rig {
            dir: dir.clone(),
            reason: e.to_string(),
        })?;
        let node =
            ocellus_capture::transport::create_node::<ipc::Service>(&config).map_err(|e| {
                SessionError::Iceoryx {
                    service: prefix.clone(),
                    operation: "create node",
                    reason: e.to_string(),
                }
            })?;
        let tracks = TracksClient::create(&node, rig.name())?;
        let world = WorldSubscriber::create(&node, rig.name())?;

        let sim = SimProcess::spawn(&spec.exe, &rig_path, &prefix).map_err(SessionError::Sim)?;
        let mut session = Session {
            period_ns: rig.period_ns(),
            rig,
            rig_path: rig_path.clone(),
            temp_dir: spec.rig_dir.is_none().then_some(dir),
            prefix: prefix.clone(),
            node,
            tracks,
            world,
            supervisor: None,
            sim: Some(sim),
            stop: Arc::new(AtomicBool::new(false)),
            fusion: None,
        };
        session.supervisor = Some(Supervisor::start(
            &spec.exe,
            &rig_path,
            Some(&prefix),
            &names,
        )?);

        let period_ns = session.period_ns;
        let stage_cfg = StageConfig {
            rig: session.rig.name().to_owned(),
            cameras: names,
            period_ns,
            tolerance_ns: period_ns / 5,
            deadline_ns: period_ns * 8 / 10,
            min_cameras: 2,
            pipeline: PipelineConfig {
                detector: session.rig.file().detection.detector_config(),
                rigid_bodies: spec
                    .rigid_bodies
                    .iter()
                    .enumerate()
                    .map(|(i, b)| RigidBodyConfig {
                        id: i as u32 + 1,
                        name: b.name.clone(),
                        markers: b.markers_m.clone(),
                    })
                    .collect(),
                ..PipelineConfig::default()
            },
            warmup_sets: 0,
        };
        let cameras = session.rig.calibration().cameras.clone();
        let stop = session.stop.clone();
        session.fusion = Some(
            std::thread::Builder::new()
                .name("fusion".into())
                .spawn(move || {
                    stage::run(
                        &config,
                        &stage_cfg,
                        &cameras,
                        |_now: u64| stop.load(Ordering::Relaxed),
                        |_, _| {},
                        |status| tracing::debug!(%status, "fusion"),
                    )
                })
                .map_err(|e| SessionError::FusionStopped(e.to_string()))?,
        );
        let deadline = std::time::Instant::now() + FIRST_TRACKS_TIMEOUT;
        loop {
            if session.tracks.latest()?.is_some() {
                break;
            }
            session.poll()?;
            if std::time::Instant::now() > deadline {
                return Err(SessionError::NoTracks(FIRST_TRACKS_TIMEOUT));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(session)
    }

    /// The session's iceoryx2 node (for sim links and extra subscribers).
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// The rig name.
    pub fn rig_name(&self) -> &str {
        self.rig.name()
    }

    /// The generated rig.
    pub fn rig(&self) -> &Rig {
        &self.rig
    }

    /// Camera trigger period, ns.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The live tracks.
    pub fn tracks(&self) -> &TracksClient {
        &self.tracks
    }

    /// The sim world's states (ground truth for reports; never for control).
    pub fn world(&self) -> &WorldSubscriber<ipc::Service> {
        &self.world
    }

    /// Housekeeping, about once per servo tick: a signal ends the session
    /// ([`SessionError::Interrupted`]), crashed capture processes are restarted (killed
    /// ones are not), and a dead sim world or fusion stage is an error.
    pub fn poll(&mut self) -> Result<(), SessionError> {
        if self.node.wait(Duration::ZERO).is_err() {
            return Err(SessionError::Interrupted);
        }
        if let Some(s) = self.supervisor.as_mut() {
            s.restart_dead()?;
        }
        if let Some(sim) = self.sim.as_mut() {
            sim.check().map_err(SessionError::Sim)?;
        }
        if self.fusion.as_ref().is_some_and(JoinHandle::is_finished) {
            let why = match self.fusion.take().map(JoinHandle::join) {
                Some(Ok(Ok(_))) => "it ended (a termination signal?)".to_owned(),
                Some(Ok(Err(e))) => e.to_string(),
                _ => "it panicked".to_owned(),
            };
            return Err(SessionError::FusionStopped(why));
        }
        Ok(())
    }

    /// SIGKILLs camera `i`'s capture process and does not restart it (a camera lost).
    pub fn kill_camera(&mut self, i: usize) -> Result<(), SessionError> {
        let n = self.rig.calibration().cameras.len();
        match self.supervisor.as_mut() {
            Some(s) if i < n => {
                s.kill(i);
                Ok(())
            }
            _ => Err(SessionError::Settings(format!(
                "no camera {i} to kill (the session has {n})"
            ))),
        }
    }

    /// PID of camera `i`'s capture process.
    pub fn camera_pid(&self, i: usize) -> Option<u32> {
        self.supervisor.as_ref()?.pid(i)
    }

    fn stop_children(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(mut s) = self.supervisor.take() {
            s.shutdown();
        }
        if let Some(mut sim) = self.sim.take() {
            sim.stop();
        }
    }

    /// Stops everything and reports.
    pub fn shutdown(mut self) -> Result<SessionReport, SessionError> {
        let restarts = self
            .supervisor
            .as_ref()
            .map(Supervisor::restarts)
            .unwrap_or_default();
        self.stop_children();
        let fusion = match self.fusion.take().map(JoinHandle::join) {
            Some(Ok(r)) => r?,
            Some(Err(_)) => return Err(SessionError::FusionStopped("it panicked".into())),
            None => return Err(SessionError::FusionStopped("it had already stopped".into())),
        };
        let prefix = self.prefix.clone();
        let temp = self.temp_dir.take();
        drop(self);
        crate::supervisor::remove_idle_global_mgmt(&prefix);
        if let Some(dir) = temp {
            let _ = std::fs::remove_dir_all(dir);
        }
        Ok(SessionReport {
            fusion,
            capture_restarts: restarts,
            shm_leftovers: crate::supervisor::shm_files(&prefix),
        })
    }
}

impl Drop for Session {
    fn drop(&mut self) {
        self.stop_children();
        if let Some(f) = self.fusion.take() {
            let _ = f.join();
        }
    }
}

//! [`Session`]: everything a servo experiment runs against — a generated rig around the
//! demo cameras with the sim world as its scene, `ocellus sim`, one `ocellus capture` per
//! camera, and the fusion stage (a thread of this process) publishing the tracks — with a
//! unique iceoryx2 prefix, so the servo loop closes through the whole pipeline.

use std::path::PathBuf;
use std::time::Duration;

use iceoryx2::prelude::*;
use ocellus_triangulate::calibration_file::Calibration;

use crate::fusion::stage::{StageError, StageReport};
use crate::launch::generated::{self, GeneratedRigError};
use crate::launch::{Launch, LaunchError, LaunchSpec};
use crate::rig::sim::SimSettings;
use crate::rig::{
    DetectionSettings, ExposureSettings, FusionSettings, Rig, RigFile, RigidBodySettings,
    SceneSettings, TransportSettings, TriggerSettings,
};
use crate::servo::tracks::TracksClient;
use crate::sim::cameras::{demo_cameras, synthetic_camera_settings};
use crate::sim::service::WorldSubscriber;

/// How long [`Session::start`] waits for the first tracks message.
pub const FIRST_TRACKS_TIMEOUT: Duration = Duration::from_secs(30);

/// Errors of a session.
#[derive(Debug, thiserror::Error)]
pub enum SessionError {
    /// Bad settings.
    #[error("servo session: {0}")]
    Settings(String),
    /// Writing or loading the generated rig failed.
    #[error("servo session rig: {0}")]
    Rig(#[from] GeneratedRigError),
    /// Bringing the rig up or down failed, or a part of it failed while it ran.
    #[error(transparent)]
    Launch(#[from] LaunchError),
    /// The fusion stage failed.
    #[error("fusion stage: {0}")]
    Fusion(#[from] StageError),
    /// The fusion thread ended (or panicked) while the servo still ran.
    #[error("fusion stage stopped: {0}")]
    FusionStopped(String),
    /// An iceoryx2 operation failed.
    #[error(transparent)]
    Ipc(#[from] ocellus_capture::ipc::IpcError),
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
    // The session's own node and its ports go before the launch (its domain cleanup).
    tracks: TracksClient,
    world: WorldSubscriber<ipc::Service>,
    node: Node<ipc::Service>,
    launch: Launch,
    period_ns: u64,
}

impl std::fmt::Debug for Session {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Session")
            .field("launch", &self.launch)
            .finish_non_exhaustive()
    }
}

/// The session's rig as a rig file: the demo cameras rendering the sim world, the spec's
/// rigid bodies (IDs 1, 2, … in order), and a frame-set tolerance of a fifth of the
/// trigger period.
fn rig_file(spec: &SessionSpec, names: &[String]) -> RigFile {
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
        fusion: FusionSettings {
            max_skew_us: Some((1e6 / spec.rate_hz / 5.0) as u32),
            min_cameras: 2,
            ..FusionSettings::default()
        },
        rigid_bodies: spec.rigid_bodies.clone(),
        sim: Some(spec.sim.clone()),
        servo: None,
        realtime: crate::rig::realtime::RealtimeSettings::default(),
        outputs: Vec::new(),
        vehicles: Vec::new(),
        cameras: synthetic_camera_settings(names, spec.noise_sigma, spec.distractors),
    }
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
        let cameras = demo_cameras(spec.cameras)
            .map_err(|e| SessionError::Settings(format!("demo cameras: {e}")))?;
        let names: Vec<String> = cameras.iter().map(|c| c.name().to_owned()).collect();
        let g = generated::write(
            spec.rig_dir.as_deref(),
            &spec.name,
            "# Generated by an `ocellus servo` experiment (docs/SERVO.md).",
            &Calibration {
                cameras,
                metadata: Default::default(),
            },
            &rig_file(spec, &names),
        )?;
        let prefix = format!("ocellus_{}_{}_", spec.name, std::process::id());
        let mut launch = Launch::start_in(
            g.rig,
            &LaunchSpec {
                iox_prefix: Some(prefix),
                ..LaunchSpec::of_exe(spec.exe.clone())
            },
            g.temp_dir,
        )?;
        let node =
            ocellus_capture::transport::create_node::<ipc::Service>(launch.config()).map_err(
                ocellus_capture::ipc::IpcError::on(launch.prefix(), "create node"),
            )?;
        let tracks = TracksClient::create(&node, launch.rig().name())?;
        let world = WorldSubscriber::create(&node, launch.rig().name())?;
        launch.spawn_fusion()?;
        let mut session = Session {
            period_ns: launch.rig().period_ns(),
            tracks,
            world,
            node,
            launch,
        };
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
        self.launch.rig().name()
    }

    /// The generated rig.
    pub fn rig(&self) -> &Rig {
        self.launch.rig()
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
        if crate::signals::terminated(&self.node) {
            return Err(SessionError::Interrupted);
        }
        self.launch.poll().map_err(|e| match e {
            LaunchError::FusionStopped(why) => SessionError::FusionStopped(why),
            e => e.into(),
        })
    }

    /// SIGKILLs camera `i`'s capture process and does not restart it (a camera lost).
    pub fn kill_camera(&mut self, i: usize) -> Result<(), SessionError> {
        if self.launch.kill_camera(i) {
            Ok(())
        } else {
            Err(SessionError::Settings(format!(
                "no camera {i} to kill (the session has {})",
                self.launch.stage().cameras.len()
            )))
        }
    }

    /// PID of camera `i`'s capture process.
    pub fn camera_pid(&self, i: usize) -> Option<u32> {
        self.launch.camera_pid(i)
    }

    /// Stops everything and reports.
    pub fn shutdown(self) -> Result<SessionReport, SessionError> {
        let Session {
            launch,
            tracks,
            world,
            node,
            ..
        } = self;
        // The session's node first, so the domain cleanup finds the domain idle.
        drop((tracks, world, node));
        let (report, fusion) = launch.finish();
        let fusion = match fusion {
            Some(Ok(r)) => r,
            Some(Err(LaunchError::Stage(e))) => return Err(SessionError::Fusion(e)),
            Some(Err(e)) => return Err(e.into()),
            None => return Err(SessionError::FusionStopped("it had already stopped".into())),
        };
        Ok(SessionReport {
            fusion,
            capture_restarts: report.capture_restarts,
            shm_leftovers: report.shm_leftovers,
        })
    }
}

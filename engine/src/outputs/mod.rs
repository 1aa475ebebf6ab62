//! The outputs: the tracks streamed to the tools labs already use — a NatNet server
//! ([`natnet`], OptiTrack's protocol: Motive clients, libmotioncapture/crazyswarm2), a VRPN
//! tracker server ([`vrpn`]), and (with the `ros2` feature) a ROS 2 publisher. Configured
//! in the rig's `[[outputs]]` (`crate::rig::outputs`), conventions in `docs/OUTPUTS.md`.
//!
//! Each output runs on a thread of its own with its own subscription to the rig's
//! iceoryx2 `tracks` service, like any other client: fusion publishes and never waits for
//! an output, and one output never waits for another. An output's sockets are
//! non-blocking; a client too slow to take what it is sent is dropped (TCP) or loses
//! datagrams (UDP), never delays the others. The time from a tracks message's `sent_ns`
//! to the return of the output's last send of it is its histogram
//! (`latency_us.tracks_to_<name>`).
//!
//! Sockets are bound when the outputs start, on the caller's thread, so a port in use
//! fails the start-up with the output and address named.

pub mod axes;
pub mod control;
pub mod mavlink;
pub mod natnet;
pub mod offboard;
#[cfg(feature = "ros2")]
pub mod ros2;
pub mod ui;
pub mod vrpn;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use hdrhistogram::Histogram;
use iceoryx2::config::Config;
use iceoryx2::prelude::*;
use serde::Serialize;

use crate::fusion::stage::{open_tracks_service, tracks_service_name};
use crate::metrics::{MAX_LATENCY_US, Percentiles};
use crate::realtime::Outcome;
use crate::rig::Rig;
use crate::rig::outputs::OutputSettings;
use crate::rig::realtime::{RealtimeSettings, Role};
use crate::rig::vehicles::VehicleSettings;
use crate::wire::TracksMessage;

/// How long an output thread sleeps at most between looks at its sockets, when no tracks
/// arrive (a command or a connection is answered within this).
pub const POLL_INTERVAL: Duration = Duration::from_millis(5);

/// Errors of starting the outputs.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// A socket could not be created, configured or bound.
    #[error("output {output:?}: {what} {address}: {source}")]
    Socket {
        /// The output's name.
        output: String,
        /// What was being done (`bind the command socket`, …).
        what: &'static str,
        /// The address.
        address: String,
        /// The error.
        source: std::io::Error,
    },
    /// The output's thread could not be started.
    #[error("output {output:?}: cannot start its thread: {source}")]
    Thread {
        /// The output's name.
        output: String,
        /// The error.
        source: std::io::Error,
    },
    /// An output needs a feature this build lacks.
    #[error(
        "output {output:?}: kind = {kind:?} needs a build with `--features {kind}` \
         (docs/OUTPUTS.md)"
    )]
    NotBuilt {
        /// The output's name.
        output: String,
        /// Its kind.
        kind: &'static str,
    },
    /// A vehicle's MAVLink link could not be opened.
    #[error("vehicle {vehicle:?}: {reason}")]
    Vehicle {
        /// The vehicle's name.
        vehicle: String,
        /// Why (the endpoint is named).
        reason: String,
    },
    /// The control socket could not be set up.
    #[error("control socket {path}: cannot {what}: {source}")]
    Control {
        /// Its path.
        path: String,
        /// What was being done.
        what: &'static str,
        /// The error.
        source: std::io::Error,
    },
    /// The output failed while it ran (its iceoryx2 subscription).
    #[error("output {output:?}: {reason}")]
    Failed {
        /// The output's name.
        output: String,
        /// What failed.
        reason: String,
    },
}

impl OutputError {
    /// [`OutputError::Socket`] of output `output` doing `what` on `address`, for
    /// `map_err`.
    pub fn socket(
        output: &str,
        what: &'static str,
        address: std::net::SocketAddr,
    ) -> impl FnOnce(std::io::Error) -> OutputError + use<> {
        let output = output.to_owned();
        move |source| OutputError::Socket {
            output,
            what,
            address: address.to_string(),
            source,
        }
    }
}

/// A rigid body as the outputs name it.
#[derive(Debug, Clone, PartialEq)]
pub struct Body {
    /// The tracker's ID (1, 2, … in rig order), the `tracks` message's `RigidBodyPose::id`.
    pub id: u32,
    /// Its name in the rig.
    pub name: String,
    /// Its markers in its own frame, metres.
    pub markers_m: Vec<[f64; 3]>,
}

/// What every output knows of the rig.
#[derive(Debug, Clone)]
pub struct RigInfo {
    /// The rig's name.
    pub name: String,
    /// The rigid bodies.
    pub bodies: Vec<Body>,
    /// Trigger rate, Hz.
    pub rate_hz: f64,
    /// The tracking volume (`[fusion.volume]`): the offboard vehicles' geofence.
    pub volume: Option<crate::rig::VolumeSettings>,
    /// The scene is the sim world: its ground truth can be read (the offboard vehicles'
    /// true hover figures).
    pub sim_scene: bool,
    /// The calibrated cameras, in the calibration's order (the UI draws them).
    pub cameras: Vec<ocellus_triangulate::camera::CameraModel>,
    /// The rig's 2-D detection settings (the UI's camera panes detect with them).
    pub detector: ocellus_capture::detect::DetectorConfig,
    /// The cameras' static-reflection masks (`cameras[].masks`).
    pub masks: Vec<crate::fusion::pipeline::CameraMask>,
    /// The rig file (the UI's mask editor saves into it).
    pub path: Option<std::path::PathBuf>,
    /// The running fusion stage's mask changes (the UI's editor applies its edits there
    /// too), when there is one.
    pub mask_updates: Option<crate::fusion::pipeline::MaskUpdates>,
    /// A live calibration's state, which the UI shows (`calibrate wand --live --ui`);
    /// its UI then serves on after the run, until the calibration is done with it.
    pub calibration: Option<ui::CalibrationFeed>,
    /// The run's takes (`--takes`), which the UI starts and stops.
    pub takes: Option<crate::recorder::takes::Takes>,
    /// Frame sets at the start the run's statistics leave out (the UI's health figures
    /// leave them out too).
    pub warmup_sets: u64,
    /// Every output's live send latency (set by [`Outputs::start`]; the UI shows it).
    pub board: Option<OutputBoard>,
}

impl RigInfo {
    /// A rig of `bodies` at `rate_hz` and nothing else (no cameras, volume, masks, file):
    /// the outputs' unit tests start from it.
    #[cfg(test)]
    pub(crate) fn of_bodies(name: &str, rate_hz: f64, bodies: Vec<Body>) -> Self {
        RigInfo {
            name: name.to_owned(),
            bodies,
            rate_hz,
            volume: None,
            sim_scene: false,
            cameras: Vec::new(),
            detector: Default::default(),
            masks: Vec::new(),
            path: None,
            mask_updates: None,
            calibration: None,
            takes: None,
            warmup_sets: 0,
            board: None,
        }
    }

    /// The outputs' view of `rig`.
    pub fn of(rig: &Rig) -> Self {
        RigInfo {
            name: rig.name().to_owned(),
            bodies: rig
                .rigid_bodies()
                .map(|(id, b)| Body {
                    id,
                    name: b.name.clone(),
                    markers_m: b.markers_m.clone(),
                })
                .collect(),
            rate_hz: 1e9 / rig.period_ns() as f64,
            volume: rig.file().fusion.volume,
            sim_scene: matches!(rig.file().scene, crate::rig::SceneSettings::Sim),
            cameras: rig.calibration().cameras.clone(),
            detector: rig.file().detection.detector_config(),
            masks: crate::fusion::pipeline::CameraMask::of_rig(rig.file()),
            path: Some(rig.path().to_owned()),
            mask_updates: None,
            calibration: None,
            takes: None,
            warmup_sets: 0,
            board: None,
        }
    }
}

/// Counters every output keeps.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct OutputCounters {
    /// Tracks messages sent (to at least one client; with no client, none is sent).
    pub frames_sent: u64,
    /// Datagrams or TCP writes that failed (an unreachable client, a full socket
    /// buffer); each is also a frame that client did not get.
    pub send_errors: u64,
    /// Requests that were not understood (malformed or unknown), answered or ignored.
    pub malformed: u64,
    /// Clients that connected (NatNet: connect requests; VRPN: connections).
    pub connections: u64,
    /// Clients dropped: too slow (their queue full), gone, or misbehaving.
    pub dropped_clients: u64,
    /// Clients connected at the end.
    pub clients: u64,
}

/// One output's protocol side, driven by [`run`]'s thread.
pub trait Sink: Send {
    /// Sends one tracks message to every client; returns how many it was sent to.
    fn send(&mut self, msg: &TracksMessage, now_ns: u64) -> usize;
    /// Serves the sockets: requests, connections, keep-alives. Called after every wake.
    fn poll(&mut self, now_ns: u64);
    /// The counters so far.
    fn counters(&self) -> OutputCounters;
    /// Where it listens, for the report (`udp 127.0.0.1:1510`).
    fn endpoint(&self) -> String;
    /// A vehicle's own counters (`[[vehicles]]`); `None` for the outputs.
    fn vehicle(&self) -> Option<crate::outputs::mavlink::VehicleCounters> {
        None
    }
    /// Whether it wants the sim world's ground truth (a sim scene's offboard vehicle).
    fn wants_sim_truth(&self) -> bool {
        false
    }
    /// The sim world's latest state, when it changed (only if [`Sink::wants_sim_truth`]),
    /// before the sink's `send`/`poll` of that wake.
    fn sim_truth(&mut self, _world: &crate::wire::sim::SimWorldMessage) {}
    /// Called once when the run stops, before the counters are read (an offboard vehicle
    /// in the air is told to land).
    fn finish(&mut self, _now_ns: u64) {}
}

/// What an output reports when the run ends.
#[derive(Debug, Clone, Serialize)]
pub struct OutputReport {
    /// The output's name.
    pub name: String,
    /// `natnet`, `vrpn`, `ros2`.
    pub kind: &'static str,
    /// Where it listened.
    pub endpoint: String,
    /// Its counters.
    #[serde(flatten)]
    pub counters: OutputCounters,
    /// Gaps in the frame index of the tracks messages it got: frame sets fusion dropped,
    /// or messages its subscription lost.
    pub frames_missed: u64,
    /// Tracks `sent_ns` → its last send of the message returned, µs.
    pub tracks_to_sent_us: Percentiles,
    /// Mid-exposure (the tracks' `exposure_ns`) → its last send of the message returned, µs.
    pub exposure_to_sent_us: Percentiles,
    /// A vehicle's counters (`[[vehicles]]`); none for an output.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vehicle: Option<crate::outputs::mavlink::VehicleCounters>,
    /// Why it stopped early, if it did.
    pub error: Option<String>,
}

/// The reports of the outputs and of the vehicles, apart (the summaries list them as
/// `outputs` and `vehicles`).
pub fn outputs_and_vehicles(reports: &[OutputReport]) -> (Vec<OutputReport>, Vec<OutputReport>) {
    reports.iter().cloned().partition(|o| o.vehicle.is_none())
}

/// Every output's send latency as it goes (the web UI shows it): each output's thread
/// posts its figures here about once a second.
#[derive(Debug, Clone, Default)]
pub struct OutputBoard {
    entries: Arc<Mutex<Vec<LiveOutput>>>,
}

/// One output's figures on the [`OutputBoard`].
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct LiveOutput {
    /// The output's name.
    pub name: String,
    /// Its kind (`natnet`, `vrpn`, `ui`, `ros2`, `mavlink`).
    pub kind: &'static str,
    /// Tracks published → its send of them returned, µs: median, 99th percentile, max.
    pub p50_us: u64,
    /// See `p50_us`.
    pub p99_us: u64,
    /// See `p50_us`.
    pub max_us: u64,
    /// Messages sent.
    pub count: u64,
    /// Clients connected now.
    pub clients: u64,
    /// Sends that failed or updates a client lost ([`OutputCounters::send_errors`]).
    pub send_errors: u64,
    /// Frames it did not get from the tracks topic (it fell behind).
    pub missed: u64,
}

impl OutputBoard {
    /// Reads the figures of every output, in start order (under the board's lock: no
    /// copy).
    pub fn read<R>(&self, f: impl FnOnce(&[LiveOutput]) -> R) -> Option<R> {
        self.entries.lock().ok().map(|e| f(&e))
    }

    fn add(&self, name: &str, kind: &'static str) -> usize {
        match self.entries.lock() {
            Ok(mut e) => {
                e.push(LiveOutput {
                    name: name.to_owned(),
                    kind,
                    ..LiveOutput::default()
                });
                e.len() - 1
            }
            Err(_) => usize::MAX,
        }
    }

    fn post(&self, slot: usize, latency: &Histogram<u64>, counters: &OutputCounters, missed: u64) {
        if let Ok(mut e) = self.entries.lock()
            && let Some(o) = e.get_mut(slot)
        {
            let q = |v: f64| {
                if latency.is_empty() {
                    0
                } else {
                    latency.value_at_quantile(v)
                }
            };
            o.p50_us = q(0.5);
            o.p99_us = q(0.99);
            o.max_us = latency.max();
            o.count = latency.len();
            o.clients = counters.clients;
            o.send_errors = counters.send_errors;
            o.missed = missed;
        }
    }
}

struct Running {
    name: String,
    kind: &'static str,
    handle: JoinHandle<Result<Finished, String>>,
    reported: bool,
}

struct Finished {
    counters: OutputCounters,
    vehicle: Option<crate::outputs::mavlink::VehicleCounters>,
    endpoint: String,
    missed: u64,
    latency: Histogram<u64>,
    exposure: Histogram<u64>,
}

/// The rig's outputs, running.
pub struct Outputs {
    stop: Arc<AtomicBool>,
    running: Vec<Running>,
    realtime: Arc<Mutex<Vec<Outcome>>>,
    control: Option<control::ControlServer>,
}

impl std::fmt::Debug for Outputs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Outputs")
            .field(
                "outputs",
                &self.running.iter().map(|r| &r.name).collect::<Vec<_>>(),
            )
            .finish()
    }
}

/// The sink of one `[[outputs]]` entry, its sockets bound; `config` is the run's iceoryx2
/// domain (the UI reads the cameras' frames there).
pub fn sink(
    settings: &OutputSettings,
    rig: &RigInfo,
    config: &Config,
) -> Result<Box<dyn Sink>, OutputError> {
    match settings {
        OutputSettings::Natnet(s) => Ok(Box::new(natnet::Server::bind(settings.name(), s, rig)?)),
        OutputSettings::Vrpn(s) => Ok(Box::new(vrpn::Server::bind(settings.name(), s, rig)?)),
        OutputSettings::Ui(s) => Ok(Box::new(ui::Server::bind(
            settings.name(),
            s,
            rig,
            Some(config),
        )?)),
        #[cfg(feature = "ros2")]
        OutputSettings::Ros2(s) => Ok(Box::new(ros2::Publisher2::bind(settings.name(), s, rig)?)),
        #[cfg(not(feature = "ros2"))]
        OutputSettings::Ros2(_) => Err(OutputError::NotBuilt {
            output: settings.name().to_owned(),
            kind: "ros2",
        }),
    }
}

impl Outputs {
    /// Binds every output of `outputs`, opens the link of every vehicle of `vehicles`, and
    /// starts a thread for each, subscribed to the tracks of the rig `rig` in the iceoryx2
    /// domain of `config`, scheduled as `realtime.outputs` says (what each thread got is
    /// in [`Outputs::realtime_outcomes`]). With `control`, the offboard vehicles take
    /// commands from a control socket there ([`control`]).
    pub fn start(
        config: &Config,
        rig: &RigInfo,
        outputs: &[OutputSettings],
        vehicles: &[VehicleSettings],
        realtime: &RealtimeSettings,
        control: Option<&std::path::Path>,
    ) -> Result<Outputs, OutputError> {
        let stop = Arc::new(AtomicBool::new(false));
        let mut started = Outputs {
            stop: stop.clone(),
            running: Vec::new(),
            realtime: Arc::new(Mutex::new(Vec::new())),
            control: None,
        };
        let mut handles = Vec::new();
        let mut made = Vec::new();
        // Every output's live figures, for the UI among them.
        let board = OutputBoard::default();
        let mut with_board = rig.clone();
        with_board.board = Some(board.clone());
        let rig = &with_board;
        for o in outputs {
            made.push((o.name(), o.kind(), sink(o, rig, config)?));
        }
        for v in vehicles {
            let end = (control.is_some() && v.mode == crate::rig::vehicles::VehicleMode::Offboard)
                .then(|| {
                    let (handle, end) = control::vehicle_channel(v.name());
                    handles.push(handle);
                    end
                });
            made.push((
                v.name(),
                "mavlink",
                crate::outputs::mavlink::sink(v, rig, end)?,
            ));
        }
        if let Some(path) = control {
            started.control = Some(control::ControlServer::start(path, handles)?);
        }
        for made in made.into_iter().map(Ok::<_, OutputError>) {
            let (name, kind, sink): (&str, &'static str, Box<dyn Sink>) = made?;
            tracing::info!(output = name, kind, endpoint = %sink.endpoint(), "output started");
            let (config, rig_name, stop) = (config.clone(), rig.name.clone(), stop.clone());
            let name = name.to_owned();
            let (realtime, outcomes) = (realtime.clone(), started.realtime.clone());
            let posted = (board.clone(), board.add(&name, kind));
            let thread = format!("out-{name}");
            let handle = std::thread::Builder::new()
                .name(thread.clone())
                .spawn(move || {
                    let mut applied =
                        crate::realtime::apply_thread(&realtime, Role::Outputs, &thread);
                    if kind == "ros2" {
                        // RustDDS sends from its own threads, made with the participant.
                        applied.extend(crate::realtime::apply_to_threads_named(
                            &realtime,
                            Role::Outputs,
                            "RustDDS",
                        ));
                    }
                    crate::realtime::log(&applied);
                    if let Ok(mut all) = outcomes.lock() {
                        all.extend(applied);
                    }
                    run(&config, &rig_name, sink, &stop, &posted)
                })
                .map_err(|source| OutputError::Thread {
                    output: name.clone(),
                    source,
                })?;
            started.running.push(Running {
                name,
                kind,
                handle,
                reported: false,
            });
        }
        Ok(started)
    }

    /// What each output thread's `[realtime]` settings got, once it has started.
    pub fn realtime_outcomes(&self) -> Vec<Outcome> {
        self.realtime.lock().map(|v| v.clone()).unwrap_or_default()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.running.is_empty()
    }

    /// Says once, as an error in the log, that an output's thread ended while the run
    /// goes on (its error is in the report at the end). Tracking and the other outputs
    /// carry on: a dead stream must not stop a recording.
    pub fn check(&mut self) {
        for r in &mut self.running {
            if !r.reported && r.handle.is_finished() {
                r.reported = true;
                tracing::error!(output = %r.name, "output stopped; the run goes on without it (the summary says why)");
            }
        }
    }

    /// Stops every output and reports.
    pub fn finish(mut self) -> Vec<OutputReport> {
        drop(self.control.take());
        self.stop.store(true, Ordering::Relaxed);
        std::mem::take(&mut self.running)
            .into_iter()
            .map(|r| {
                let result = r
                    .handle
                    .join()
                    .unwrap_or_else(|_| Err("its thread panicked".into()));
                match result {
                    Ok(f) => OutputReport {
                        name: r.name,
                        kind: r.kind,
                        endpoint: f.endpoint,
                        counters: f.counters,
                        frames_missed: f.missed,
                        tracks_to_sent_us: Percentiles::of(&f.latency),
                        exposure_to_sent_us: Percentiles::of(&f.exposure),
                        vehicle: f.vehicle,
                        error: None,
                    },
                    Err(e) => OutputReport {
                        name: r.name,
                        kind: r.kind,
                        endpoint: String::new(),
                        counters: OutputCounters::default(),
                        frames_missed: 0,
                        tracks_to_sent_us: Percentiles::default(),
                        exposure_to_sent_us: Percentiles::default(),
                        vehicle: (r.kind == "mavlink")
                            .then(crate::outputs::mavlink::VehicleCounters::default),
                        error: Some(e),
                    },
                }
            })
            .collect()
    }
}

impl Drop for Outputs {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for r in self.running.drain(..) {
            let _ = r.handle.join();
        }
    }
}

/// An output's thread: wakes on the tracks service's event (or every
/// [`POLL_INTERVAL`]), sends every new message, then serves the sockets.
fn run(
    config: &Config,
    rig: &str,
    mut sink: Box<dyn Sink>,
    stop: &AtomicBool,
    (board, slot): &(OutputBoard, usize),
) -> Result<Finished, String> {
    let service = tracks_service_name(rig);
    let node = ocellus_capture::transport::create_node::<ipc::Service>(config)
        .map_err(|e| e.to_string())?;
    let subscriber = open_tracks_service(&node, rig)
        .map_err(|e| e.to_string())?
        .subscriber_builder()
        .create()
        .map_err(|e| format!("{service}: create subscriber: {e:?}"))?;
    let listener = node
        .service_builder(
            &ServiceName::new(&service).map_err(|e| format!("{service}: service name: {e:?}"))?,
        )
        .event()
        .open_or_create()
        .map_err(|e| format!("{service}: open_or_create event: {e:?}"))?
        .listener_builder()
        .create()
        .map_err(|e| format!("{service}: create listener: {e:?}"))?;
    // The sim world's truth, for a sink that wants it (its subscriber is not `Send`, so
    // it lives here, on the thread).
    let world = if sink.wants_sim_truth() {
        match crate::sim::service::WorldSubscriber::create(&node, rig) {
            Ok(w) => Some((w, Box::new(crate::wire::sim::SimWorldMessage::default()))),
            Err(e) => {
                tracing::warn!(error = %e, "output: no sim truth");
                None
            }
        }
    } else {
        None
    };
    let mut world = world;
    let mut latency = Histogram::<u64>::new_with_bounds(1, MAX_LATENCY_US, 3)
        .map_err(|e| format!("histogram: {e}"))?;
    let mut exposure = latency.clone();
    let mut next_index: Option<u64> = None;
    let mut missed = 0u64;
    let mut posted_ns = 0u64;
    while !stop.load(Ordering::Relaxed) {
        match listener.timed_wait(|_| {}, POLL_INTERVAL) {
            // A signal (SIGCONT after a SIGSTOP, SIGWINCH, …) ended the wait early: a
            // wake like any other.
            Ok(_) | Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => {}
            Err(e) => return Err(format!("{service}: wait: {e:?}")),
        }
        if let Some((w, buf)) = world.as_mut()
            && matches!(w.latest(buf), Ok(true))
        {
            sink.sim_truth(buf);
        }
        loop {
            let sample = match subscriber.receive() {
                Ok(Some(s)) => s,
                Ok(None) => break,
                Err(e) => return Err(format!("{service}: receive: {e:?}")),
            };
            let msg: &TracksMessage = sample.payload();
            if !msg.is_current() {
                return Err(format!(
                    "{service}: a message of another layout (magic {:#x}, version {}): a \
                     mismatched publisher",
                    msg.magic, msg.version
                ));
            }
            if let Some(n) = next_index {
                missed += msg.frame_index.saturating_sub(n);
            }
            next_index = Some(msg.frame_index + 1);
            let now = ocellus_clock::monotonic_ns();
            if sink.send(msg, now) > 0 {
                let done = ocellus_clock::monotonic_ns();
                let us = |since: u64| (done.saturating_sub(since) / 1000).clamp(1, MAX_LATENCY_US);
                let _ = latency.record(us(msg.stamps.sent_ns));
                let _ = exposure.record(us(msg.stamps.exposure_ns));
            }
        }
        let now = ocellus_clock::monotonic_ns();
        sink.poll(now);
        if now >= posted_ns + 1_000_000_000 {
            posted_ns = now;
            board.post(*slot, &latency, &sink.counters(), missed);
        }
    }
    sink.finish(ocellus_clock::monotonic_ns());
    Ok(Finished {
        counters: sink.counters(),
        vehicle: sink.vehicle(),
        endpoint: sink.endpoint(),
        missed,
        latency,
        exposure,
    })
}

/// `CLOCK_REALTIME − CLOCK_MONOTONIC`, ns: maps a stamp onto Unix time for the protocols
/// that carry wall-clock time (VRPN's message times, ROS 2 stamps). Taken once when an
/// output starts; an NTP step later on shifts those stamps by the step, never their
/// spacing.
pub fn unix_offset_ns() -> i128 {
    let mono = ocellus_clock::monotonic_ns();
    let unix = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as i128);
    unix - i128::from(mono)
}

/// Rate-limits the warnings about bad requests: the first ten, then the 16th, 32nd, 64th…
/// (a flood of garbage must not flood the log; the counters keep the exact number).
#[derive(Debug, Default)]
pub struct Complaints {
    n: u64,
}

impl Complaints {
    /// Counts one; whether to log it.
    pub fn should_log(&mut self) -> bool {
        self.n += 1;
        self.n <= 10 || self.n.is_power_of_two()
    }
}

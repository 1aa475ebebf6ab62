//! `ocellus bench latency`: the photon-to-output delay. A light switches on at known
//! times in front of the cameras; for every switch the benchmark measures the delay from
//! the light's onset to (a) the first frame that shows it, (b) the first `tracks`
//! message with a measured point on it, (c) that message arriving at a subscriber (this
//! process: what any client of the `tracks` topic sees), (d) on the generated rig, the
//! NatNet frame of that message arriving at a NatNet client (this process, unicast on
//! loopback: the whole chain to a Motive-protocol client such as crazyswarm2), and
//! splits (b)/(c) into exposure phase, readout, transport, detection, fusion and output
//! from the message's own stage stamps (docs/LATENCY.md).
//!
//! In the sim world the light is an LED entity ([`crate::sim::led`]) of the demo rig;
//! its onset is the stamp of the first world state that shows it lit, which the world's
//! truth reports. The expected delay from the rig is: the exposure phase (the onset falls
//! uniformly in a trigger period: P/2 on average), half the exposure and the readout
//! latency (mid-exposure → frame delivered), and the pipeline's own latency (frame
//! published → tracks sent), measured in the same run.

use std::collections::VecDeque;
use std::path::PathBuf;
use std::time::Duration;

use hdrhistogram::Histogram;
use iceoryx2::prelude::*;
use iceoryx2::waitset::WaitSetRunResult;
use nalgebra::Point3;
use ocellus_capture::image::{ImageView, PixelFormat};
use ocellus_capture::transport::{FrameSubscriber, create_node};
use ocellus_clock::monotonic_ns;
use serde::Serialize;

use crate::launch::{Launch, LaunchSpec};
use crate::metrics::Percentiles;
use crate::rig::sim::{EntitySettings, LedSettings};
use crate::servo::tracks::TracksClient;
use crate::sim::service::WorldSubscriber;
use crate::wire::sim::SimWorldMessage;
use crate::wire::{POINT_COASTING, TracksMessage};

/// Where the bench's LED stands: on a stand 0.55 m below the middle of the demo volume,
/// seen by every demo camera and away from the demo's markers.
pub const LED_POSITION_M: [f64; 3] = [0.0, 0.0, 0.45];

/// A tracked point this close to the LED is the LED, m.
pub const MATCH_RADIUS_M: f64 = 0.03;

/// Pixels around the LED's projection searched for its light.
const LIT_WINDOW_PX: i64 = 3;

/// Seconds after the last onset a pulse may still be matched before it counts as missed.
const MATCH_TIMEOUT_NS: u64 = 300_000_000;

/// Where the light comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Light {
    /// The LED entity of the rig's sim world (the generated demo rig has one).
    Sim,
    /// A real LED on a serial port's modem-control line, switched by the benchmark
    /// ([`super::serial_led`]).
    Serial {
        /// The port, e.g. `/dev/ttyUSB0`.
        port: PathBuf,
        /// DTR or RTS.
        line: super::serial_led::SerialLine,
    },
}

/// What to run.
#[derive(Debug, Clone)]
pub struct LatencyBenchOptions {
    /// Seconds of measurement (after the first tracks).
    pub seconds: f64,
    /// A rig of the user's instead of the generated demo rig: a sim rig with an LED
    /// entity, or (with [`Light::Serial`]) real cameras looking at a real LED.
    pub rig: Option<PathBuf>,
    /// The light.
    pub light: Light,
    /// Where the LED is in a camera's image (`camera`, x, y): needed for a real LED
    /// unless `led_position_m` is given; overrides the projection.
    pub led_pixels: Vec<(String, f64, f64)>,
    /// Where the LED is in the world, m: the tracks are searched for a point there (a
    /// sim LED's own position by default). Without it only the frames are measured.
    pub led_position_m: Option<[f64; 3]>,
    /// Cameras of the generated demo rig (2–16).
    pub cameras: usize,
    /// Readout latency of every camera, µs (mid-exposure + half the exposure → frame
    /// delivered); default the demo cameras' own (1000).
    pub readout_us: Option<u32>,
    /// Keep the generated rig here instead of a temporary directory.
    pub rig_dir: Option<PathBuf>,
    /// The generated rig's `[fusion] full_sweep_every`: 1 (the default here) finds the
    /// light in the first frame set that shows it; the rigs' default 10 adds the wait
    /// for the next whole-frame sweep (up to 10 sets) that a marker appearing anywhere
    /// sees.
    pub full_sweep_every: u32,
    /// The `ocellus` executable to start the capture processes and the sim world from.
    pub exe: PathBuf,
}

/// Errors of the benchmark.
#[derive(Debug, thiserror::Error)]
pub enum LatencyBenchError {
    /// Bad options.
    #[error("bench latency: {0}")]
    Options(String),
    /// The rig could not be made.
    #[error(transparent)]
    Demo(#[from] crate::demo::run::DemoError),
    /// Bringing the rig up or down failed.
    #[error(transparent)]
    Launch(#[from] crate::launch::LaunchError),
    /// A subscription failed.
    #[error("bench latency: {0}")]
    Transport(String),
    /// Nothing was tracked.
    #[error("bench latency: no tracks message within {0} s of the start")]
    NoTracks(u64),
}

/// The phase and stage split of a delay, µs.
#[derive(Debug, Clone, Serialize)]
pub struct TracksSplit {
    /// Onset → mid-exposure of the frame set that shows it.
    pub exposure_phase: Percentiles,
    /// Mid-exposure → the last camera of the set published its frame (half the exposure,
    /// the sensor's readout and transfer, the capture process).
    pub readout: Percentiles,
    /// Published → the fusion stage had the whole set.
    pub transport: Percentiles,
    /// Set complete → 2-D detection done.
    pub detection: Percentiles,
    /// Detection done → tracks sent (correspondence, DLT, tracking, rigid bodies).
    pub fusion: Percentiles,
    /// Tracks sent → received by a subscriber.
    pub output: Percentiles,
}

/// The first frame's split, µs.
#[derive(Debug, Clone, Serialize)]
pub struct FrameSplit {
    /// Onset → mid-exposure of the first frame (any camera) that shows it.
    pub exposure_phase: Percentiles,
    /// Mid-exposure → that frame published.
    pub readout: Percentiles,
}

/// Onset → a NatNet client, µs.
#[derive(Debug, Clone, Serialize)]
pub struct NatNetStage {
    /// Where the output listened.
    pub command: String,
    /// Onset → the NatNet frame of the first tracks message with the light received.
    pub onset_to_frame_us: Percentiles,
    /// That message sent → its NatNet frame received (the output's thread, encoding,
    /// the loopback datagram, the client's wake-up).
    pub tracks_to_frame_us: Percentiles,
    /// Onsets whose NatNet frame never came (a datagram lost, or dropped by the output).
    pub missed: u64,
}

/// A NatNet client of the bench: connects to the generated rig's output and stamps each
/// frame's arrival on a thread of its own (blocked in `recv`, so the stamp is the
/// client's wake-up, not the bench loop's).
struct NatNetProbe {
    command: std::net::SocketAddr,
    socket: std::net::UdpSocket,
    seen: std::sync::Arc<std::sync::Mutex<VecDeque<(u64, u64)>>>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl NatNetProbe {
    /// Binds the data socket and picks a free command port for the output.
    fn bind() -> std::io::Result<(NatNetProbe, crate::rig::outputs::OutputSettings)> {
        use crate::rig::outputs::OutputSettings;
        let socket = std::net::UdpSocket::bind("127.0.0.1:0")?;
        let data_port = socket.local_addr()?.port();
        let command_port = std::net::UdpSocket::bind("127.0.0.1:0")?
            .local_addr()?
            .port();
        let Some(OutputSettings::Natnet(mut s)) = OutputSettings::default_of("natnet") else {
            unreachable!("natnet is an output kind")
        };
        s.command_port = command_port;
        s.data_port = data_port;
        let probe = NatNetProbe {
            command: std::net::SocketAddr::new(s.address, command_port),
            socket,
            seen: Default::default(),
            stop: Default::default(),
            thread: None,
        };
        Ok((probe, OutputSettings::Natnet(s)))
    }

    /// Connects (the output is up: it starts before the cameras) and starts the thread.
    fn start(&mut self) -> std::io::Result<()> {
        let socket = self.socket.try_clone()?;
        socket.set_read_timeout(Some(Duration::from_millis(100)))?;
        // From the data socket: the server answers there, and unicasts the frames to this
        // address's IP at the data port, which is this socket.
        self.socket.send_to(&[0, 0, 0, 0], self.command)?;
        let (seen, stop) = (self.seen.clone(), self.stop.clone());
        self.thread = Some(
            std::thread::Builder::new()
                .name("bench-natnet".into())
                .spawn(move || {
                    let mut buf = vec![0u8; 65_536];
                    while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                        let Ok(n) = socket.recv(&mut buf) else {
                            continue;
                        };
                        let t = monotonic_ns();
                        if n >= 8 && buf[0] == 7 && buf[1] == 0 {
                            let frame = u32::from_le_bytes([buf[4], buf[5], buf[6], buf[7]]);
                            if let Ok(mut q) = seen.lock() {
                                q.push_back((u64::from(frame), t));
                                while q.len() > 1024 {
                                    q.pop_front();
                                }
                            }
                        }
                    }
                })?,
        );
        Ok(())
    }

    /// When the frame of tracks message `index` arrived, if it has.
    fn arrival(&self, index: u64) -> Option<u64> {
        let q = self.seen.lock().ok()?;
        q.iter()
            .rev()
            .find(|(f, _)| *f == index & 0xffff_ffff)
            .map(|(_, t)| *t)
    }
}

impl Drop for NatNetProbe {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// What the rig says the delays should be, µs.
#[derive(Debug, Clone, Serialize)]
pub struct Expected {
    /// Mean exposure phase of the first frame for onsets spread uniformly over the
    /// trigger period: P/2.
    pub exposure_phase_us: f64,
    /// Mean wait from the onset to the mid-exposure of the set whose tracks first report
    /// it: the first set in which detection looks at the whole frame (P/2 when every set
    /// is swept; at most `full_sweep_every` · P / 2 otherwise, as a coasting track also
    /// makes a set sweep), then `confirm_hits - 1` sets until its track is confirmed.
    pub tracks_phase_us: f64,
    /// Sets a new track must be seen in before it is reported (the tracker's M of M-of-N).
    pub confirm_hits: u8,
    /// The rig's `[fusion] full_sweep_every`.
    pub full_sweep_every: u32,
    /// Half the exposure plus the readout latency.
    pub readout_us: f64,
    /// What the pipeline adds: the median exposure → tracks sent of this run's frame
    /// sets, less `readout_us`.
    pub pipeline_us: f64,
    /// Onset → first frame published: phase + readout.
    pub onset_to_frame_us: f64,
    /// Onset → tracks sent: tracks phase + readout + pipeline.
    pub onset_to_tracks_us: f64,
    /// One trigger period: the tolerance of the comparison.
    pub period_us: f64,
    /// Whether the measured p50s of onset → frame and onset → tracks are each within one
    /// period of these.
    pub p50_within_one_period: bool,
}

/// The benchmark's report (`--json`).
#[derive(Debug, Clone, Serialize)]
pub struct LatencyBenchReport {
    /// The rig's name.
    pub rig: String,
    /// Cameras.
    pub cameras: usize,
    /// Trigger rate, Hz.
    pub trigger_hz: f64,
    /// Exposure, µs.
    pub exposure_us: u32,
    /// Readout latency of the cameras, µs.
    pub readout_latency_us: u32,
    /// Seconds measured.
    pub seconds: f64,
    /// The light: `sim LED (entity N)` or `serial PORT (LINE)`.
    pub light: String,
    /// A real LED: the largest half-duration of a switching call, µs (how far an onset
    /// stamp may be from the line's real edge); 0 for the sim LED, whose onset is exact.
    pub switch_uncertainty_us: f64,
    /// Onsets of the light during the measurement.
    pub pulses: u64,
    /// Of those, with a first frame found.
    pub framed: u64,
    /// Of those, with a tracks message found.
    pub tracked: u64,
    /// Onsets with no tracks message within 0.3 s of the light going off.
    pub missed: u64,
    /// Frames bright at the LED's pixel while it was off: another marker crossing its
    /// image. Never taken for the LED (the LED is dark until its onset stamp).
    pub stray_frames: u64,
    /// Onset → first frame that shows it published, µs.
    pub onset_to_frame_us: Percentiles,
    /// Onset → first tracks message with it sent, µs.
    pub onset_to_tracks_us: Percentiles,
    /// Onset → that message received here, µs.
    pub onset_to_output_us: Percentiles,
    /// The NatNet stage (generated rig only): onset → that message's NatNet frame
    /// received by a NatNet client here, and tracks sent → that frame received, µs.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub natnet: Option<NatNetStage>,
    /// The first frame's split.
    pub frame_split_us: FrameSplit,
    /// The tracks message's split (sums to onset → output).
    pub tracks_split_us: TracksSplit,
    /// What the rig predicts.
    pub expected: Expected,
    /// `tracks` messages received during the run.
    pub frame_sets: u64,
}

impl LatencyBenchReport {
    /// The report as pretty-printed JSON.
    pub fn to_json(&self) -> String {
        serde_json::to_string_pretty(self).unwrap_or_else(|e| format!("{{\"error\": \"{e}\"}}"))
    }
}

/// The figures of the pulses done with.
struct Retired {
    framed: u64,
    tracked: u64,
    missed: u64,
    /// Whether the tracks are searched (the LED's position is known).
    searched: bool,
    h_frame: Histogram<u64>,
    h_frame_phase: Histogram<u64>,
    h_frame_readout: Histogram<u64>,
}

fn retire(p: &Pulse, r: &mut Retired) {
    if p.done {
        r.tracked += 1;
    } else if r.searched {
        r.missed += 1;
    }
    if let Some((mid, publ)) = p.frame {
        r.framed += 1;
        record(&mut r.h_frame, d(publ, p.onset_ns));
        record(&mut r.h_frame_phase, d(mid, p.onset_ns));
        record(&mut r.h_frame_readout, d(publ, mid));
    }
}

/// Where the onsets come from.
enum Source {
    /// The sim world's LED entity `index`: its truth has the onsets.
    Sim { index: usize },
    /// A real LED switched here on `schedule`, pulse `next` is due.
    Serial {
        led: super::serial_led::SerialLed,
        schedule: LedSettings,
        next: u64,
        max_uncertainty_ns: u64,
    },
}

/// One onset being matched.
#[derive(Debug, Clone, Copy)]
struct Pulse {
    onset_ns: u64,
    /// The light went off (0 while on).
    off_ns: u64,
    /// (mid-exposure, published) of the first frame showing it.
    frame: Option<(u64, u64)>,
    done: bool,
    /// (frame index, sent) of the first tracks message with it.
    tracks: Option<(u64, u64)>,
    /// Its NatNet frame was received.
    natnet_done: bool,
}

impl Pulse {
    fn new(onset_ns: u64) -> Self {
        Pulse {
            onset_ns,
            off_ns: 0,
            frame: None,
            done: false,
            tracks: None,
            natnet_done: false,
        }
    }
}

/// 1 µs .. 10 s, 3 digits (a phase below 1 µs is recorded as 1).
fn hist() -> Result<Histogram<u64>, LatencyBenchError> {
    Histogram::new_with_bounds(1, crate::metrics::MAX_LATENCY_US, 3)
        .map_err(|e| LatencyBenchError::Transport(format!("histogram: {e}")))
}

fn record(h: &mut Histogram<u64>, ns: i128) {
    let us = (ns / 1000).clamp(1, i128::from(crate::metrics::MAX_LATENCY_US)) as u64;
    let _ = h.record(us);
}

fn d(a: u64, b: u64) -> i128 {
    i128::from(a) - i128::from(b)
}

/// The brightest pixel value of `img` within `LIT_WINDOW_PX` of `(x, y)`.
fn peak_near(img: &ImageView<'_>, x: f64, y: f64) -> u8 {
    let (w, h) = (i64::from(img.width()), i64::from(img.height()));
    let (cx, cy) = (x.round() as i64, y.round() as i64);
    let mut peak = 0u8;
    for yy in (cy - LIT_WINDOW_PX).max(0)..=(cy + LIT_WINDOW_PX).min(h - 1) {
        let row = img.row(yy as u32);
        for xx in (cx - LIT_WINDOW_PX).max(0)..=(cx + LIT_WINDOW_PX).min(w - 1) {
            let v = match img.format() {
                PixelFormat::Gray8 => row.get(xx as usize).copied(),
                PixelFormat::Rgb24 => row
                    .get(3 * xx as usize..3 * xx as usize + 3)
                    .and_then(|p| p.iter().max().copied()),
                PixelFormat::Yuyv => row.get(2 * xx as usize).copied(),
            };
            peak = peak.max(v.unwrap_or(0));
        }
    }
    peak
}

/// Runs the benchmark on the demo rig with the LED; `progress` gets a line about once a
/// second.
pub fn run(
    opts: &LatencyBenchOptions,
    mut progress: impl FnMut(&str),
) -> Result<LatencyBenchReport, LatencyBenchError> {
    crate::launch::check_seconds(opts.seconds).map_err(LatencyBenchError::Options)?;
    if let Some(r) = opts.readout_us
        && r > crate::rig::MAX_READOUT_LATENCY_US
    {
        return Err(LatencyBenchError::Options(format!(
            "--readout-us {r}: at most {} µs",
            crate::rig::MAX_READOUT_LATENCY_US
        )));
    }
    let mut probe: Option<NatNetProbe> = None;
    let (rig, temp_dir) = match &opts.rig {
        Some(path) => (
            crate::rig::Rig::load(path).map_err(|e| LatencyBenchError::Options(e.to_string()))?,
            None,
        ),
        None => {
            let (p, natnet) = NatNetProbe::bind().map_err(|e| {
                LatencyBenchError::Transport(format!("the NatNet client's socket: {e}"))
            })?;
            probe = Some(p);
            if opts.light != Light::Sim {
                return Err(LatencyBenchError::Options(
                    "a real LED stands in front of real cameras: give --rig RIG.toml".into(),
                ));
            }
            let g = crate::demo::run::write_led_rig(
                opts.rig_dir.as_deref(),
                opts.cameras,
                LedSettings::at(LED_POSITION_M),
                opts.readout_us,
                opts.full_sweep_every,
                vec![natnet],
            )?;
            (g.rig, g.temp_dir)
        }
    };
    // The sim world's LED: its entity index and settings.
    let sim_led = rig.file().sim.as_ref().and_then(|s| {
        s.entities.iter().enumerate().find_map(|(i, e)| match e {
            EntitySettings::Led(l) => Some((i, *l)),
            _ => None,
        })
    });
    let mut source = match &opts.light {
        Light::Sim => {
            let (index, _) = sim_led.ok_or_else(|| {
                LatencyBenchError::Options(format!(
                    "{}: the sim world has no LED entity (docs/SIM.md, kind = \"led\"); for a \
                     real LED give --led serial:PORT:dtr",
                    rig.path().display()
                ))
            })?;
            Source::Sim { index }
        }
        Light::Serial { port, line } => Source::Serial {
            led: super::serial_led::SerialLed::open(port, *line)
                .map_err(|e| LatencyBenchError::Options(e.to_string()))?,
            schedule: LedSettings::at([0.0; 3]),
            next: 1,
            max_uncertainty_ns: 0,
        },
    };
    let light_name = match (&opts.light, &source) {
        (Light::Serial { port, line }, _) => format!("serial {} ({})", port.display(), line.name()),
        (Light::Sim, _) => format!("sim LED (entity {})", sim_led.map_or(0, |(i, _)| i)),
    };
    let led_position = opts.led_position_m.or_else(|| {
        sim_led
            .map(|(_, l)| l.position_m)
            .filter(|_| opts.light == Light::Sim)
    });
    let period_ns = rig.period_ns();
    let exposure_us = rig.file().exposure.exposure_us;
    let readout_latency_us = rig
        .file()
        .cameras
        .iter()
        .filter_map(|c| match &c.source {
            crate::rig::SourceSettings::Synthetic(s) => Some(s.readout_latency_us),
            _ => None,
        })
        .max()
        .unwrap_or(0);
    // The LED's pixel in every camera: given, or projected from its position.
    let mut led_px: Vec<Option<(f64, f64)>> = rig
        .calibration()
        .cameras
        .iter()
        .map(|c| {
            let p = led_position?;
            let (w, h) = c.size();
            c.project(&Point3::from(p))
                .ok()
                .filter(|px| {
                    px.x >= 0.0 && px.y >= 0.0 && px.x < f64::from(w) && px.y < f64::from(h)
                })
                .map(|p| (p.x, p.y))
        })
        .collect();
    for (cam, x, y) in &opts.led_pixels {
        let i = rig
            .camera_names()
            .position(|c| c == cam)
            .ok_or_else(|| LatencyBenchError::Options(format!("--led-pixel: no camera {cam:?}")))?;
        led_px[i] = Some((*x, *y));
    }
    if led_px.iter().all(Option::is_none) {
        return Err(LatencyBenchError::Options(
            "the LED is in no camera's image: give --led-pixel CAMERA:X,Y (or --led-position)"
                .into(),
        ));
    }
    let threshold = match rig.file().detection.mode {
        crate::rig::DetectionMode::Bright => rig.file().detection.threshold,
        _ => 100,
    };
    let full_sweep_every = rig.file().fusion.full_sweep_every;
    // A new track is reported once confirmed: seen in `confirm_hits` sets.
    let confirm_hits = crate::fusion::stage::StageConfig::for_rig(&rig, 0)
        .pipeline
        .tracker
        .confirm_hits;
    let rig_name = rig.name().to_owned();
    let camera_names: Vec<String> = rig.camera_names().map(str::to_owned).collect();
    let mut launch = Launch::start_in(
        rig,
        &LaunchSpec {
            warmup_sets: crate::live::WARMUP_SETS,
            ..LaunchSpec::of_exe(opts.exe.clone())
        },
        temp_dir,
    )?;
    launch.spawn_fusion()?;
    let transport = |what: &str, e: &dyn std::fmt::Display| {
        LatencyBenchError::Transport(format!("{what}: {e}"))
    };
    if let Some(p) = probe.as_mut() {
        p.start().map_err(|e| transport("NatNet client", &e))?;
    }
    let mut h_natnet = hist()?;
    let mut h_natnet_split = hist()?;
    let mut natnet_missed = 0u64;
    let node =
        create_node::<ipc::Service>(launch.config()).map_err(|e| transport("create node", &e))?;
    let tracks =
        TracksClient::create(&node, &rig_name).map_err(|e| transport("tracks subscriber", &e))?;
    let world = match &source {
        Source::Sim { .. } => Some(
            WorldSubscriber::<ipc::Service>::create(&node, &rig_name)
                .map_err(|e| transport("world subscriber", &e))?,
        ),
        Source::Serial { .. } => None,
    };
    let frames: Vec<FrameSubscriber<ipc::Service>> = camera_names
        .iter()
        .map(|c| FrameSubscriber::create(&node, &rig_name, c))
        .collect::<Result<_, _>>()
        .map_err(|e| transport("frame subscriber", &e))?;
    let waitset = WaitSetBuilder::new()
        .create::<ipc::Service>()
        .map_err(|e| transport("WaitSet", &e))?;
    let tracks_listener = node
        .service_builder(
            &ServiceName::new(&crate::fusion::stage::tracks_service_name(&rig_name))
                .map_err(|e| transport("tracks service name", &e))?,
        )
        .event()
        .open_or_create()
        .map_err(|e| transport("tracks events", &e))?
        .listener_builder()
        .create()
        .map_err(|e| transport("tracks listener", &e))?;
    let mut guards = Vec::new();
    guards.push(
        waitset
            .attach_notification(&tracks_listener)
            .map_err(|e| transport("attach", &e))?,
    );
    for f in &frames {
        guards.push(
            waitset
                .attach_notification(f.listener())
                .map_err(|e| transport("attach", &e))?,
        );
    }

    let mut retired = Retired {
        framed: 0,
        tracked: 0,
        missed: 0,
        searched: led_position.is_some(),
        h_frame: hist()?,
        h_frame_phase: hist()?,
        h_frame_readout: hist()?,
    };
    let mut h_tracks = hist()?;
    let mut h_output = hist()?;
    let mut split = [hist()?, hist()?, hist()?, hist()?, hist()?, hist()?];
    let mut h_pipeline = hist()?;
    let mut world_msg = Box::new(SimWorldMessage::default());
    let mut pulses: VecDeque<Pulse> = VecDeque::new();
    let mut last_pulse = 0u64;
    let mut lit_before: Vec<bool> = vec![false; frames.len()];
    let mut last_sequence: Vec<Option<u64>> = vec![None; frames.len()];
    let (mut n_pulses, mut stray) = (0u64, 0u64);
    let start = monotonic_ns();
    let mut measuring_from: Option<u64> = None;
    let mut sets = 0u64;
    let mut last_progress = start;
    let mut last_poll = start;
    let end_ns = |from: u64| from + (opts.seconds * 1e9) as u64;
    loop {
        let now = monotonic_ns();
        if crate::signals::stop_requested() {
            break;
        }
        if let Some(from) = measuring_from {
            if now >= end_ns(from) {
                break;
            }
        } else if now.saturating_sub(start) > 60_000_000_000 {
            return Err(LatencyBenchError::NoTracks(60));
        }
        match waitset.wait_and_process_once_with_timeout(
            |_| CallbackProgression::Continue,
            Duration::from_millis(2),
        ) {
            Ok(WaitSetRunResult::TerminationRequest) => {
                crate::signals::note_termination();
                break;
            }
            Ok(_) => {}
            Err(e) => return Err(transport("WaitSet wait", &e)),
        }
        let _ = tracks_listener.try_wait(|_| {});
        // The light's onsets: from the world's truth, or switched here.
        match &mut source {
            Source::Sim { index } => {
                if let Some(world) = &world
                    && world
                        .latest(&mut world_msg)
                        .map_err(|e| transport("world", &e))?
                {
                    let t = &world_msg.entities[*index];
                    let k = t.extra[2] as u64;
                    if k > last_pulse {
                        last_pulse = k;
                        if measuring_from.is_some() {
                            pulses.push_back(Pulse::new(t.extra[1] as u64));
                            n_pulses += 1;
                        }
                    }
                    if t.extra[0] == 0.0
                        && let Some(p) = pulses.back_mut()
                        && p.off_ns == 0
                        && t.extra[3] as u64 >= p.onset_ns
                    {
                        p.off_ns = t.extra[3] as u64;
                    }
                }
            }
            Source::Serial {
                led,
                schedule,
                next,
                max_uncertainty_ns,
            } => {
                if let Some(from) = measuring_from {
                    let (on, off) = crate::sim::led::pulse_ns(schedule, *next);
                    let now = monotonic_ns();
                    if !led.is_on() && now >= from + on && now < from + off {
                        let s = led
                            .set(true)
                            .map_err(|e| LatencyBenchError::Options(e.to_string()))?;
                        *max_uncertainty_ns = (*max_uncertainty_ns).max(s.uncertainty_ns());
                        pulses.push_back(Pulse::new(s.at_ns()));
                        n_pulses += 1;
                    } else if led.is_on() && now >= from + off {
                        let s = led
                            .set(false)
                            .map_err(|e| LatencyBenchError::Options(e.to_string()))?;
                        if let Some(p) = pulses.back_mut() {
                            p.off_ns = s.at_ns();
                        }
                        *next += 1;
                    } else if !led.is_on() && now >= from + off {
                        *next += 1; // a pulse the loop slept through
                    }
                }
            }
        }
        // The first frame of each camera that shows it.
        for (c, f) in frames.iter().enumerate() {
            let _ = f.listener().try_wait(|_| {});
            let Some(frame) = f.receive_latest().map_err(|e| transport("frames", &e))? else {
                continue;
            };
            let hdr = *frame.header();
            let gap = last_sequence[c].is_some_and(|s| hdr.sequence != s + 1);
            last_sequence[c] = Some(hdr.sequence);
            let Some((x, y)) = led_px[c] else { continue };
            let Ok(img) = frame.image() else { continue };
            let lit = peak_near(&img, x, y) >= threshold;
            let was = std::mem::replace(&mut lit_before[c], lit);
            if !lit || was || gap {
                continue;
            }
            // Lit now, dark in this camera's previous frame: the pulse that was on at its
            // mid-exposure, if any (else another marker crossed the LED's image).
            let mid = hdr.exposure_mid_ns;
            match pulses
                .iter_mut()
                .rev()
                .find(|p| p.onset_ns <= mid && (p.off_ns == 0 || mid < p.off_ns))
            {
                None => stray += 1,
                Some(p) if p.done => {}
                Some(p) => {
                    let first = p.frame.is_none_or(|(_, publ)| hdr.publish_ns < publ);
                    if first {
                        p.frame = Some((hdr.exposure_mid_ns, hdr.publish_ns));
                    }
                }
            }
        }
        // The first tracks message with a measured point on it.
        if let Some(msg) = tracks.latest().map_err(|e| transport("tracks", &e))? {
            let received = monotonic_ns();
            if measuring_from.is_none() {
                measuring_from = Some(received);
            }
            sets += 1;
            record(
                &mut h_pipeline,
                d(msg.stamps.sent_ns, msg.stamps.exposure_ns),
            );
            if let Some(pos) = led_position
                && sees_led(&msg, pos)
                && let Some(p) = pulses.iter_mut().find(|p| {
                    // A set exposed while this pulse was on (the cameras' offsets spread
                    // a set's mid-exposures around its mean by less than half a period).
                    !p.done
                        && msg.stamps.exposure_ns + period_ns / 2 >= p.onset_ns
                        && (p.off_ns == 0 || msg.stamps.exposure_ns <= p.off_ns)
                })
            {
                p.done = true;
                p.tracks = Some((msg.frame_index, msg.stamps.sent_ns));
                let s = &msg.stamps;
                record(&mut h_tracks, d(s.sent_ns, p.onset_ns));
                record(&mut h_output, d(received, p.onset_ns));
                for (h, v) in split.iter_mut().zip([
                    d(s.exposure_ns, p.onset_ns),
                    d(s.published_ns, s.exposure_ns),
                    d(s.received_ns, s.published_ns),
                    d(s.detected_ns, s.received_ns),
                    d(s.sent_ns, s.detected_ns),
                    d(received, s.sent_ns),
                ]) {
                    record(h, v);
                }
            }
        }
        // Pulses done with: kept a while after being tracked, so that a later camera's
        // first lit frame still finds its own pulse (and not an older one).
        if let Some(probe) = &probe {
            for p in pulses.iter_mut().filter(|p| !p.natnet_done) {
                if let Some((index, sent)) = p.tracks
                    && let Some(at) = probe.arrival(index)
                {
                    p.natnet_done = true;
                    record(&mut h_natnet, d(at, p.onset_ns));
                    record(&mut h_natnet_split, d(at, sent));
                }
            }
        }
        let now = monotonic_ns();
        while let Some(p) = pulses.front() {
            let settled = p.off_ns != 0 && now > p.off_ns + MATCH_TIMEOUT_NS;
            if !settled {
                break;
            }
            if let Some(p) = pulses.pop_front() {
                if probe.is_some() && p.tracks.is_some() && !p.natnet_done {
                    natnet_missed += 1;
                }
                retire(&p, &mut retired);
            }
        }
        if now - last_progress >= 1_000_000_000 {
            last_progress = now;
            progress(&format!(
                "{:5.1} s  onsets {n_pulses}  tracked {}  missed {}  onset→tracks p50 {:.1} ms",
                now.saturating_sub(measuring_from.unwrap_or(now)) as f64 * 1e-9,
                retired.tracked,
                retired.missed,
                h_tracks.value_at_quantile(0.5) as f64 / 1000.0
            ));
        }
        if now - last_poll >= 100_000_000 {
            last_poll = now;
            launch.poll()?;
        }
    }
    let seconds = measuring_from.map_or(0.0, |f| monotonic_ns().saturating_sub(f) as f64 * 1e-9);
    // Pulses still open at the end: those with a frame count, the others are not missed.
    for p in pulses.iter().filter(|p| p.done || p.frame.is_some()) {
        retire(p, &mut retired);
    }
    let Retired {
        framed,
        tracked,
        missed,
        h_frame,
        h_frame_phase,
        h_frame_readout,
        ..
    } = retired;
    drop(guards);
    drop(frames);
    drop(tracks_listener);
    drop(tracks);
    drop(world);
    drop(node);
    let (_, fusion) = launch.finish();
    if let Some(Err(e)) = fusion {
        return Err(e.into());
    }
    let period_us = period_ns as f64 / 1000.0;
    let p = |h: &Histogram<u64>| Percentiles::of(h);
    // The onset falls uniformly in a period; a light is found by the first whole-frame
    // sweep after it, which comes every `full_sweep_every` sets (for the tracks the wait
    // is uniform over that many periods), and reported once its track is confirmed,
    // `confirm_hits - 1` sets later.
    let expected_phase = period_us / 2.0;
    let expected_tracks_phase = period_us * f64::from(full_sweep_every) / 2.0
        + period_us * f64::from(confirm_hits.saturating_sub(1));
    let expected_readout = f64::from(exposure_us) / 2.0 + f64::from(readout_latency_us);
    // The run's exposure → tracks, less what the rig says the readout takes: what the
    // capture processes, transport, detection and fusion add.
    let pipeline = p(&h_pipeline).p50 - expected_readout;
    let onset_to_frame = p(&h_frame);
    let onset_to_tracks = p(&h_tracks);
    let exp_frame = expected_phase + expected_readout;
    let exp_tracks = expected_tracks_phase + expected_readout + pipeline;
    Ok(LatencyBenchReport {
        rig: rig_name,
        cameras: camera_names.len(),
        trigger_hz: 1e9 / period_ns as f64,
        exposure_us,
        readout_latency_us,
        seconds,
        light: light_name,
        switch_uncertainty_us: match &source {
            Source::Serial {
                max_uncertainty_ns, ..
            } => *max_uncertainty_ns as f64 / 1000.0,
            Source::Sim { .. } => 0.0,
        },
        pulses: n_pulses,
        framed,
        tracked,
        missed,
        stray_frames: stray,
        expected: Expected {
            exposure_phase_us: expected_phase,
            tracks_phase_us: expected_tracks_phase,
            confirm_hits,
            full_sweep_every,
            readout_us: expected_readout,
            pipeline_us: pipeline,
            onset_to_frame_us: exp_frame,
            onset_to_tracks_us: exp_tracks,
            period_us,
            p50_within_one_period: tracked > 0
                && framed > 0
                && (onset_to_frame.p50 - exp_frame).abs() <= period_us
                && (onset_to_tracks.p50 - exp_tracks).abs() <= period_us,
        },
        onset_to_frame_us: onset_to_frame,
        onset_to_tracks_us: onset_to_tracks,
        onset_to_output_us: p(&h_output),
        natnet: probe.as_ref().map(|pr| NatNetStage {
            command: pr.command.to_string(),
            onset_to_frame_us: p(&h_natnet),
            tracks_to_frame_us: p(&h_natnet_split),
            missed: natnet_missed,
        }),
        frame_split_us: FrameSplit {
            exposure_phase: p(&h_frame_phase),
            readout: p(&h_frame_readout),
        },
        tracks_split_us: TracksSplit {
            exposure_phase: p(&split[0]),
            readout: p(&split[1]),
            transport: p(&split[2]),
            detection: p(&split[3]),
            fusion: p(&split[4]),
            output: p(&split[5]),
        },
        frame_sets: sets,
    })
}

/// Whether `msg` has a measured (not coasting) point within [`MATCH_RADIUS_M`] of `led`.
fn sees_led(msg: &TracksMessage, led: [f64; 3]) -> bool {
    msg.points().iter().any(|p| {
        p.flags & POINT_COASTING == 0
            && (0..3)
                .map(|k| (p.position[k] - led[k]).powi(2))
                .sum::<f64>()
                .sqrt()
                <= MATCH_RADIUS_M
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::TrackedPoint;

    #[test]
    fn the_led_is_seen_only_where_it_is_and_only_when_measured() {
        let mut msg = TracksMessage {
            n_points: 2,
            ..TracksMessage::default()
        };
        msg.points[0] = TrackedPoint {
            position: [0.5, 0.5, 1.0],
            ..TrackedPoint::default()
        };
        msg.points[1] = TrackedPoint {
            position: [0.01, 0.0, 0.45],
            flags: POINT_COASTING,
            ..TrackedPoint::default()
        };
        assert!(!sees_led(&msg, LED_POSITION_M));
        msg.points[1].flags = 0;
        assert!(sees_led(&msg, LED_POSITION_M));
    }
}

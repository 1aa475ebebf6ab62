//! `ocellus bench ipc`: publish→receive latency and throughput of camera frames through the
//! iceoryx2 frame transport, side by side with a Unix-domain-socket copy baseline measured in
//! the same run.
//!
//! # Method
//!
//! * Two processes (or, in tests, two threads): the parent ([`run`]) publishes; the peer
//!   ([`run_peer`], the hidden `ocellus bench ipc-peer` role) receives and measures. Both use
//!   the same production code path: `ocellus_capture::transport` over `ipc::Service` under a
//!   benchmark-only iceoryx2 prefix and a run-unique rig name, and a `UnixStream` that carries the 80-byte
//!   [`FrameHeader`] followed by the pixel bytes.
//! * **Latency** (paced): frames are sent on a fixed schedule (`rate_hz`, default 100 Hz, the
//!   camera rates Ocellus runs at). The frame is made ready before its slot — written into
//!   the loaned shared-memory buffer for iceoryx2 2 ms before its slot (as a source that
//!   renders or DMAs in place would; not right after the previous send, where a large
//!   frame's write would compete with the receiver's wake-up), held in a user buffer for the
//!   socket — and handed to the transport at the slot time (spin-waited for the last 1 ms).
//!   The receiver records `receive stamp − origin` (CLOCK_MONOTONIC in both processes), where
//!   the origin is the frame's **publish stamp** (taken as the frame is handed to the
//!   transport), unless the transport's own work for the sender ran past the slot (`held`
//!   counts these; [`held_origin`]): the socket's previous write had not returned by the
//!   slot, then the origin is the slot; iceoryx2's loan of the frame (with its zero-fill)
//!   had not returned by the slot, then the origin is the later of the slot and the moment
//!   the sender woke up to loan. That is publish → receive latency without coordinated
//!   omission: a transport that holds up the sender is charged for every frame behind the
//!   holdup, while the sending thread's own wake-up lateness — the machine's scheduling, the
//!   same for any transport — is not. The frame carries its slot in `exposure_mid_ns` and,
//!   for a held frame, its origin − slot (≥ 0) in `trigger_offset_ns` (−1 if not held). The
//!   first `warmup` frames are not recorded. Percentiles come from an HdrHistogram (3
//!   significant digits). iceoryx2 hands the receiver the newest frame only: a frame
//!   overwritten while the receiver was behind is counted in `dropped`, not as latency.
//! * **Beside it**: per paced frame, the sender's lateness (publish stamp − slot,
//!   `send_late_p99_us`) and slot → receive (`from_slot_p99_us`: the latency plus the sending
//!   thread's wake-up, the end-to-end figure of a source that must send at its slot).
//! * **Receive mode** ([`ReceiveMode`]): `spin` (default, as iceoryx2's own benchmark
//!   does) busy-polls both transports (a non-blocking socket for the baseline), taking the
//!   receiver's wake-up out and leaving the transport's own cost; `block` sleeps in the event
//!   listener / a blocking `read`, so the figures include the kernel's wake-up latency of the
//!   receiving thread, which on a VM is most of the iceoryx2 figure. Both modes treat the two
//!   transports alike, so the ratio stays fair; report which one was used.
//! * **Throughput** (unpaced): the publisher copies a frame from a source buffer into the
//!   transport as fast as it can (one copy into shared memory for iceoryx2; into the kernel
//!   and out again for the socket), `throughput_frames` times; `frames_per_s` is
//!   `throughput_frames / (receive stamp of the last frame − send stamp of the first)`, the
//!   sustained rate at which the camera side can push frames until the receiver has the
//!   newest. iceoryx2 never blocks the publisher, so a receiver that falls behind skips frames
//!   (reported as `throughput_dropped`); the socket blocks the sender instead. Receivers do not read the pixels beyond what the transport
//!   needs (the socket receiver reads every byte, iceoryx2's none).

use std::ffi::OsString;
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

use hdrhistogram::Histogram;
use iceoryx2::prelude::ipc;
use ocellus_capture::image::{ImageBuf, ImageError, PixelFormat};
use ocellus_capture::transport::{
    FrameGeometry, FramePublisher, FrameStamps, FrameSubscriber, TransportError,
    config_with_prefix, create_node,
};
use ocellus_capture::wire::{FRAME_HEADER_SIZE, FrameHeader};
use ocellus_clock::monotonic_ns;
use serde::{Deserialize, Serialize};

/// Start of the iceoryx2 `global.prefix` of a benchmark run: keeps them apart from
/// production services. Each run has its own prefix ([`bench_prefix`]), so that removing
/// its domain counter from `/dev/shm` at the end cannot race with another run starting.
const BENCH_PREFIX: &str = "ocellus_bench_";

/// The iceoryx2 prefix of the run whose frame service is named `rig`.
fn bench_prefix(rig: &str) -> String {
    format!("{BENCH_PREFIX}{rig}_")
}
/// Camera name of the benchmark's frame service.
const BENCH_CAMERA: &str = "cam0";
/// Prefix of every line of the peer's protocol on its stdout (other lines are ignored).
const PEER_LINE: &str = "ocellus-ipc-peer ";
/// The receiver gives up on a phase after this long without a frame.
const IDLE_TIMEOUT: Duration = Duration::from_secs(5);
/// Spin instead of sleeping for the last 1 ms before a send slot: timer slack is ~50 µs, but
/// on a VM a sleeping thread wakes up late by up to a few hundred µs at p99, which would be
/// counted as latency of both transports.
const SPIN_NS: u64 = 1_000_000;
/// The paced iceoryx2 frame is loaned and written this long before its slot (at most half
/// a period).
const PREPARE_NS: u64 = 2_000_000;

/// Why a benchmark run failed.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// A bad option value.
    #[error("invalid bench option {name} = {value:?}: {reason}")]
    InvalidOption {
        /// Option name.
        name: &'static str,
        /// Value given.
        value: String,
        /// Why it is invalid.
        reason: &'static str,
    },
    /// The frame geometry is invalid.
    #[error("invalid frame size: {0}")]
    Geometry(#[from] ImageError),
    /// The iceoryx2 transport failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// A socket, pipe or process operation failed.
    #[error("{what}: {source}")]
    Io {
        /// What was being done.
        what: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The peer did not follow the protocol or failed.
    #[error("bench peer: {0}")]
    Peer(String),
}

fn io_err(what: impl Into<String>) -> impl FnOnce(std::io::Error) -> BenchError {
    let what = what.into();
    move |source| BenchError::Io { what, source }
}

/// How the receiver waits for the next frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ReceiveMode {
    /// Sleeps until woken: on the iceoryx2 event listener, in a blocking socket `read`. How
    /// a real consumer that shares the machine waits; includes the scheduler's wake-up
    /// latency.
    Block,
    /// Busy-polls: `receive_latest` in a loop, a non-blocking socket read in a loop. Burns a
    /// core; takes the wake-up latency out and leaves the transport's own cost. The default,
    /// as in iceoryx2's own publish-subscribe benchmark: it measures the transport.
    #[default]
    Spin,
}

impl ReceiveMode {
    /// `"block"` or `"spin"`.
    pub fn name(self) -> &'static str {
        match self {
            ReceiveMode::Block => "block",
            ReceiveMode::Spin => "spin",
        }
    }
}

impl std::str::FromStr for ReceiveMode {
    type Err = BenchError;
    fn from_str(s: &str) -> Result<Self, BenchError> {
        match s {
            "block" => Ok(ReceiveMode::Block),
            "spin" => Ok(ReceiveMode::Spin),
            _ => Err(BenchError::InvalidOption {
                name: "--receive",
                value: s.to_owned(),
                reason: "must be block or spin",
            }),
        }
    }
}

/// How the parent starts the receiving peer.
#[derive(Debug, Clone)]
pub enum PeerLauncher {
    /// A child process: `program args… <peer options>`, e.g. the `ocellus` executable with
    /// `["bench", "ipc-peer"]`. The realistic case.
    Process {
        /// Executable to spawn (usually `std::env::current_exe()`).
        program: PathBuf,
        /// Arguments before the peer options.
        args: Vec<OsString>,
    },
    /// A thread of this process (tests); same transports, no process boundary.
    Thread,
}

/// Options of one benchmark run.
#[derive(Debug, Clone)]
pub struct IpcBenchOptions {
    /// Frame width in pixels.
    pub width: u32,
    /// Frame height in pixels.
    pub height: u32,
    /// Bytes per pixel: 1 (GRAY8), 2 (YUYV) or 3 (RGB24).
    pub channels: u32,
    /// Paced frames measured for latency, per transport.
    pub frames: u64,
    /// Paced frames sent first and not measured.
    pub warmup: u64,
    /// Send rate of the latency phase, Hz.
    pub rate_hz: f64,
    /// Unpaced frames of the throughput phase, per transport.
    pub throughput_frames: u64,
    /// How to start the receiver.
    pub peer: PeerLauncher,
    /// How the receiver waits.
    pub receive: ReceiveMode,
}

impl IpcBenchOptions {
    /// Defaults for a size: 1000 frames at 100 Hz after 100 warm-up frames, 1000 throughput
    /// frames, receiver in a thread, spinning.
    pub fn new(width: u32, height: u32, channels: u32) -> Self {
        Self {
            width,
            height,
            channels,
            frames: 1000,
            warmup: 100,
            rate_hz: 100.0,
            throughput_frames: 1000,
            peer: PeerLauncher::Thread,
            receive: ReceiveMode::default(),
        }
    }
}

/// Figures of one transport. The latency percentiles are publish → receive, counted from the
/// slot instead when the transport still held the sender at the slot (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TransportReport {
    /// Median latency, µs.
    pub p50_us: f64,
    /// 99th percentile latency, µs.
    pub p99_us: f64,
    /// 99.9th percentile latency, µs.
    pub p999_us: f64,
    /// Largest latency, µs.
    pub max_us: f64,
    /// Frames per second delivered to the receiver in the unpaced phase.
    pub frames_per_s: f64,
    /// Latency samples recorded.
    pub frames: u64,
    /// Measured (post-warm-up) paced frames that the receiver never got.
    pub dropped: u64,
    /// Unpaced frames that never reached the receiver (overwritten while it was behind).
    pub throughput_dropped: u64,
    /// Measured paced frames whose sender the transport still held at the frame's slot (the
    /// socket: the previous frame's write; iceoryx2: this frame's loan); their latency counts
    /// from the slot, or from when the sender woke up to loan if that was later.
    pub held: u64,
    /// 99th percentile of the sender's lateness, µs: the frame's publish stamp minus its
    /// scheduled slot (held by the transport, or the sending thread woke up late).
    pub send_late_p99_us: f64,
    /// 99th percentile of scheduled slot → receive, µs: the latency plus the sending thread's
    /// own lateness (its wake-up from the sleep before the slot, which is the machine's
    /// scheduling and the same for any transport).
    pub from_slot_p99_us: f64,
}

/// Result of a run: both transports, measured in the same run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct IpcBenchReport {
    /// iceoryx2 zero-copy frame transport.
    pub iceoryx2: TransportReport,
    /// Unix-domain-socket copy baseline.
    pub uds: TransportReport,
}

impl IpcBenchReport {
    /// The human-readable report: one line per transport, then the p99 ratio.
    pub fn table(&self) -> String {
        let mut out = String::new();
        for (name, r) in [("iceoryx2", &self.iceoryx2), ("uds", &self.uds)] {
            out.push_str(&format!(
                "{name:>9}: p50 {:8.1} us  p99 {:8.1} us  p99.9 {:8.1} us  max {:8.1} us  \
                 {:8.0} frames/s  (dropped {} paced, {} unpaced; {} held; p99 sender late \
                 {:.1} us, p99 slot→receive {:.1} us)\n",
                r.p50_us,
                r.p99_us,
                r.p999_us,
                r.max_us,
                r.frames_per_s,
                r.dropped,
                r.throughput_dropped,
                r.held,
                r.send_late_p99_us,
                r.from_slot_p99_us
            ));
        }
        out.push_str(&format!(
            "uds p99 / iceoryx2 p99 = {:.1}x",
            self.p99_ratio()
        ));
        out
    }

    /// `{"iceoryx2": {"p50_us": …, "p99_us": …, "p999_us": …, "max_us": …, "frames_per_s": …,
    /// …}, "uds": {…}}`.
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"))
    }

    /// UDS p99 latency divided by iceoryx2 p99 latency.
    pub fn p99_ratio(&self) -> f64 {
        self.uds.p99_us / self.iceoryx2.p99_us
    }
}

/// What the peer measured: the figures plus the receive stamp of the last unpaced frame, from
/// which the parent computes `frames_per_s` against its own first-send stamp.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
struct PeerTransport {
    report: TransportReport,
    last_recv_ns: u64,
}

/// The peer's report line.
#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
struct PeerReport {
    iceoryx2: PeerTransport,
    uds: PeerTransport,
}

/// Options of the receiving peer; the parent passes them on the command line
/// ([`PeerOptions::to_args`], [`PeerOptions::from_args`]).
#[derive(Debug, Clone, PartialEq)]
pub struct PeerOptions {
    /// Frame width.
    pub width: u32,
    /// Frame height.
    pub height: u32,
    /// Bytes per pixel.
    pub channels: u32,
    /// Paced frames including warm-up (sequence numbers `0..paced`).
    pub paced: u64,
    /// Warm-up frames not recorded.
    pub warmup: u64,
    /// Unpaced frames (sequence numbers `paced..paced + unpaced`).
    pub unpaced: u64,
    /// Run-unique rig name of the frame service (under the benchmark's iceoryx2 prefix).
    pub rig: String,
    /// Path of the parent's Unix socket.
    pub socket: PathBuf,
    /// How to wait for frames (optional on the command line; default spin).
    pub receive: ReceiveMode,
}

impl PeerOptions {
    /// As `--name value` arguments.
    pub fn to_args(&self) -> Vec<OsString> {
        let mut out: Vec<OsString> = Vec::new();
        for (k, v) in [
            ("--width", self.width.to_string()),
            ("--height", self.height.to_string()),
            ("--channels", self.channels.to_string()),
            ("--paced", self.paced.to_string()),
            ("--warmup", self.warmup.to_string()),
            ("--unpaced", self.unpaced.to_string()),
            ("--rig", self.rig.clone()),
        ] {
            out.push(k.into());
            out.push(v.into());
        }
        out.push("--socket".into());
        out.push(self.socket.clone().into_os_string());
        out.push("--receive".into());
        out.push(self.receive.name().into());
        out
    }

    /// Parses the arguments made by [`PeerOptions::to_args`] (all required, any order).
    pub fn from_args<I: IntoIterator<Item = OsString>>(args: I) -> Result<Self, BenchError> {
        let mut it = args.into_iter();
        let (mut width, mut height, mut channels) = (None, None, None);
        let (mut paced, mut warmup, mut unpaced) = (None, None, None);
        let (mut rig, mut socket) = (None, None);
        let mut receive = ReceiveMode::default();
        fn num<T: std::str::FromStr>(name: &'static str, v: &str) -> Result<T, BenchError> {
            v.parse().map_err(|_| BenchError::InvalidOption {
                name,
                value: v.to_owned(),
                reason: "not a number",
            })
        }
        while let Some(key) = it.next() {
            let key = key.to_string_lossy().into_owned();
            let value = it.next().ok_or_else(|| BenchError::InvalidOption {
                name: "peer arguments",
                value: key.clone(),
                reason: "option without a value",
            })?;
            let v = value.to_string_lossy();
            match key.as_str() {
                "--width" => width = Some(num("--width", &v)?),
                "--height" => height = Some(num("--height", &v)?),
                "--channels" => channels = Some(num("--channels", &v)?),
                "--paced" => paced = Some(num("--paced", &v)?),
                "--warmup" => warmup = Some(num("--warmup", &v)?),
                "--unpaced" => unpaced = Some(num("--unpaced", &v)?),
                "--rig" => rig = Some(v.into_owned()),
                "--socket" => socket = Some(PathBuf::from(value)),
                "--receive" => receive = v.parse()?,
                _ => {
                    return Err(BenchError::InvalidOption {
                        name: "peer arguments",
                        value: key,
                        reason: "unknown option",
                    });
                }
            }
        }
        let missing = |name: &'static str| BenchError::InvalidOption {
            name,
            value: String::new(),
            reason: "missing",
        };
        Ok(Self {
            width: width.ok_or_else(|| missing("--width"))?,
            height: height.ok_or_else(|| missing("--height"))?,
            channels: channels.ok_or_else(|| missing("--channels"))?,
            paced: paced.ok_or_else(|| missing("--paced"))?,
            warmup: warmup.ok_or_else(|| missing("--warmup"))?,
            unpaced: unpaced.ok_or_else(|| missing("--unpaced"))?,
            rig: rig.ok_or_else(|| missing("--rig"))?,
            socket: socket.ok_or_else(|| missing("--socket"))?,
            receive,
        })
    }
}

fn geometry(width: u32, height: u32, channels: u32) -> Result<FrameGeometry, BenchError> {
    let format = match channels {
        1 => PixelFormat::Gray8,
        2 => PixelFormat::Yuyv,
        3 => PixelFormat::Rgb24,
        _ => {
            return Err(BenchError::InvalidOption {
                name: "--channels",
                value: channels.to_string(),
                reason: "must be 1 (GRAY8), 2 (YUYV) or 3 (RGB24)",
            });
        }
    };
    Ok(FrameGeometry::new(width, height, format)?)
}

/// Sleeps until `t_ns`, spinning the last [`SPIN_NS`] (a send slot).
fn sleep_until(t_ns: u64) {
    sleep_until_spinning(t_ns, SPIN_NS);
}

/// Sleeps until `t_ns`, spinning the last `spin_ns`.
fn sleep_until_spinning(t_ns: u64, spin_ns: u64) {
    loop {
        let now = monotonic_ns();
        if now >= t_ns {
            return;
        }
        let left = t_ns - now;
        if left > spin_ns {
            std::thread::sleep(Duration::from_nanos(left - spin_ns));
        } else {
            std::hint::spin_loop();
        }
    }
}

/// Reads protocol lines of the peer, skipping anything else it prints.
struct PeerLines<R: Read> {
    reader: BufReader<R>,
}

impl<R: Read> PeerLines<R> {
    fn next(&mut self, expect: &str) -> Result<String, BenchError> {
        let mut line = String::new();
        loop {
            line.clear();
            let n = self
                .reader
                .read_line(&mut line)
                .map_err(io_err("reading the bench peer's output"))?;
            if n == 0 {
                return Err(BenchError::Peer(format!(
                    "ended before sending {expect:?} (see its stderr)"
                )));
            }
            if let Some(rest) = line.trim_end().strip_prefix(PEER_LINE) {
                return Ok(rest.to_owned());
            }
        }
    }
}

/// Runs the benchmark: starts the peer, publishes through iceoryx2 and then through the
/// socket, and returns the peer's figures.
pub fn run(opts: &IpcBenchOptions) -> Result<IpcBenchReport, BenchError> {
    let geometry = geometry(opts.width, opts.height, opts.channels)?;
    if !(opts.rate_hz > 0.0) || !opts.rate_hz.is_finite() {
        return Err(BenchError::InvalidOption {
            name: "--rate",
            value: opts.rate_hz.to_string(),
            reason: "must be a positive number of Hz",
        });
    }
    if opts.frames == 0 || opts.throughput_frames < 2 {
        return Err(BenchError::InvalidOption {
            name: "--frames",
            value: format!("{} / {}", opts.frames, opts.throughput_frames),
            reason: "need at least 1 paced and 2 unpaced frames",
        });
    }
    let run_id = monotonic_ns() % 1_000_000_000;
    let pid = std::process::id();
    // The baseline's socket lives in a fresh private directory (random name, 0700), not at
    // a predictable path in /tmp another user could plant or race for.
    let socket_dir = {
        use std::os::unix::fs::PermissionsExt;
        tempfile::Builder::new()
            .prefix("ocellus-bench-")
            .permissions(std::fs::Permissions::from_mode(0o700))
            .tempdir()
            .map_err(io_err(
                "creating a private directory for the socket".to_owned(),
            ))?
    };
    let peer_opts = PeerOptions {
        width: opts.width,
        height: opts.height,
        channels: opts.channels,
        paced: opts.warmup + opts.frames,
        warmup: opts.warmup,
        unpaced: opts.throughput_frames,
        rig: format!("b{pid}_{run_id}"),
        socket: socket_dir.path().join("baseline.sock"),
        receive: opts.receive,
    };

    let listener = UnixListener::bind(&peer_opts.socket)
        .map_err(io_err(format!("binding {}", peer_opts.socket.display())))?;
    let result = run_parent(opts, geometry, &peer_opts, &listener);
    let _ = std::fs::remove_file(&peer_opts.socket);
    drop(socket_dir);
    // The run's iceoryx2 domain counter stays in /dev/shm after its last node: remove it.
    crate::supervisor::remove_idle_global_mgmt(&bench_prefix(&peer_opts.rig));
    result
}

fn run_parent(
    opts: &IpcBenchOptions,
    geometry: FrameGeometry,
    peer_opts: &PeerOptions,
    listener: &UnixListener,
) -> Result<IpcBenchReport, BenchError> {
    let node = create_node::<ipc::Service>(&config_with_prefix(&bench_prefix(&peer_opts.rig))?)?;
    let mut publisher = FramePublisher::create(&node, &peer_opts.rig, BENCH_CAMERA, 0, geometry)?;

    match &opts.peer {
        PeerLauncher::Process { program, args } => {
            let mut cmd = Command::new(program);
            cmd.args(args)
                .args(peer_opts.to_args())
                .stdout(Stdio::piped())
                .stdin(Stdio::null());
            crate::signals::die_with_parent(&mut cmd);
            let mut child = cmd
                .spawn()
                .map_err(io_err(format!("spawning {}", program.display())))?;
            let stdout = child
                .stdout
                .take()
                .ok_or_else(|| BenchError::Peer("no stdout pipe".into()))?;
            let result = drive(opts, geometry, peer_opts, listener, &mut publisher, stdout);
            if result.is_err() {
                let _ = child.kill();
            }
            let status = child.wait().map_err(io_err("waiting for the bench peer"))?;
            let report = result?;
            if !status.success() {
                return Err(BenchError::Peer(format!("exited with {status}")));
            }
            Ok(report)
        }
        PeerLauncher::Thread => {
            let (reader, mut writer) =
                UnixStream::pair().map_err(io_err("creating the peer channel"))?;
            let thread_opts = peer_opts.clone();
            let peer = std::thread::spawn(move || run_peer(&thread_opts, &mut writer));
            let result = drive(opts, geometry, peer_opts, listener, &mut publisher, reader);
            let joined = peer
                .join()
                .map_err(|_| BenchError::Peer("peer thread panicked".into()))?;
            let report = result?;
            joined?;
            Ok(report)
        }
    }
}

fn drive<R: Read>(
    opts: &IpcBenchOptions,
    geometry: FrameGeometry,
    peer_opts: &PeerOptions,
    listener: &UnixListener,
    publisher: &mut FramePublisher<ipc::Service>,
    peer_out: R,
) -> Result<IpcBenchReport, BenchError> {
    let mut lines = PeerLines {
        reader: BufReader::new(peer_out),
    };
    let ready = lines.next("ready")?;
    if ready != "ready" {
        return Err(BenchError::Peer(format!("expected ready, got {ready:?}")));
    }
    let (mut stream, _) = listener
        .accept()
        .map_err(io_err("accepting the peer's socket connection"))?;

    let period_ns = (1e9 / opts.rate_hz) as u64;
    let paced = peer_opts.paced;
    let mut source = ImageBuf::new(geometry.width(), geometry.height(), geometry.format())?;
    for (i, b) in source.data_mut().iter_mut().enumerate() {
        *b = (i % 251) as u8;
    }

    // iceoryx2, paced: the frame is written in place shortly before its slot (as a camera's
    // frame lands shortly before it is published), sent at the slot. Not right after the
    // previous send: the loan's zero-fill and write of a large frame would then compete
    // with the receiver's wake-up (often on the same CPU) and show up as latency growing
    // with the frame size.
    let start = monotonic_ns() + 20_000_000;
    for i in 0..paced {
        let slot = start + i * period_ns;
        // A plain sleep (timer slack only): spinning here would take the CPU the receiver
        // of the previous frame may still need.
        sleep_until_spinning(slot.saturating_sub(PREPARE_NS.min(period_ns / 2)), 0);
        let woke_ns = monotonic_ns();
        let mut loan = publisher.loan()?;
        loan.pixels_mut()[0] = i as u8;
        let ready_ns = monotonic_ns();
        sleep_until(slot);
        loan.send(FrameStamps {
            exposure_mid_ns: slot,
            trigger_offset_ns: held_origin(slot, woke_ns, ready_ns),
        })?;
    }
    // iceoryx2, unpaced: one copy from the source buffer per frame.
    std::thread::sleep(Duration::from_millis(50));
    let iox_first_ns = monotonic_ns();
    for _ in 0..peer_opts.unpaced {
        let now = monotonic_ns();
        publisher.publish(
            &source.view(),
            FrameStamps {
                exposure_mid_ns: now,
                trigger_offset_ns: -1,
            },
        )?;
    }
    let done = lines.next("iceoryx2-done")?;
    if done != "iceoryx2-done" {
        return Err(BenchError::Peer(format!(
            "expected iceoryx2-done, got {done:?}"
        )));
    }

    // Socket baseline: header bytes then pixel bytes, same schedule.
    let mut header = FrameHeader {
        camera_index: 0,
        pixel_format: geometry.format() as u32,
        width: geometry.width(),
        height: geometry.height(),
        stride: geometry.stride(),
        payload_len: geometry.stride() * geometry.height(),
        ..FrameHeader::default()
    };
    let pixels = source.data();
    let start = monotonic_ns() + 20_000_000;
    let mut uds_first_ns = 0;
    // When the previous frame's write returned: the sender is free from then on. It was
    // busy in the transport since before the slot, so a held frame counts from its slot.
    let mut ready_ns = 0u64;
    for i in 0..paced + peer_opts.unpaced {
        let now = if i < paced {
            let slot = start + i * period_ns;
            sleep_until(slot);
            header.exposure_mid_ns = slot;
            header.trigger_offset_ns = held_origin(slot, 0, ready_ns);
            monotonic_ns()
        } else {
            let now = monotonic_ns();
            if i == paced {
                uds_first_ns = now;
            }
            header.exposure_mid_ns = now;
            header.trigger_offset_ns = -1;
            now
        };
        header.sequence = i;
        header.publish_ns = now;
        stream
            .write_all(&header.to_le_bytes())
            .and_then(|()| stream.write_all(pixels))
            .map_err(io_err("writing a frame to the socket"))?;
        ready_ns = monotonic_ns();
    }

    let json = lines.next("report")?;
    let peer: PeerReport = serde_json::from_str(&json)
        .map_err(|e| BenchError::Peer(format!("unreadable report {json:?}: {e}")))?;
    let unpaced = peer_opts.unpaced as f64;
    let with_rate = |t: PeerTransport, first_ns: u64| {
        let span_s = t.last_recv_ns.saturating_sub(first_ns) as f64 / 1e9;
        TransportReport {
            frames_per_s: if span_s > 0.0 { unpaced / span_s } else { 0.0 },
            ..t.report
        }
    };
    Ok(IpcBenchReport {
        iceoryx2: with_rate(peer.iceoryx2, iox_first_ns),
        uds: with_rate(peer.uds, uds_first_ns),
    })
}

/// What a paced frame carries in `trigger_offset_ns`: −1 if the sender was ready for it by its
/// `slot` (the latency counts from the publish stamp), else the origin of its latency
/// relative to the slot: the later of the slot and `busy_from_ns`, when the sender started
/// the transport work (`ready_ns`: when that work returned) that ran past the slot.
fn held_origin(slot: u64, busy_from_ns: u64, ready_ns: u64) -> i64 {
    if ready_ns <= slot {
        -1
    } else {
        i64::try_from(busy_from_ns.saturating_sub(slot)).unwrap_or(i64::MAX)
    }
}

/// Latency histogram and throughput counters of one transport at the receiver.
struct Recorder {
    paced: u64,
    warmup: u64,
    unpaced: u64,
    latency_ns: Histogram<u64>,
    send_late_ns: Histogram<u64>,
    from_slot_ns: Histogram<u64>,
    held: u64,
    unpaced_received: u64,
    last_unpaced_ns: u64,
}

impl Recorder {
    fn new(opts: &PeerOptions) -> Result<Self, BenchError> {
        // 1 ns … 60 s, 3 significant digits.
        let latency_ns = Histogram::new_with_bounds(1, 60_000_000_000, 3)
            .map_err(|e| BenchError::Peer(format!("histogram: {e}")))?;
        Ok(Self {
            paced: opts.paced,
            warmup: opts.warmup,
            unpaced: opts.unpaced,
            send_late_ns: latency_ns.clone(),
            from_slot_ns: latency_ns.clone(),
            held: 0,
            latency_ns,
            unpaced_received: 0,
            last_unpaced_ns: 0,
        })
    }

    /// Records a frame; true once the last frame of the run arrived.
    fn record(&mut self, header: &FrameHeader, recv_ns: u64) -> bool {
        if header.sequence < self.paced {
            if header.sequence >= self.warmup {
                // The slot is in `exposure_mid_ns`; `trigger_offset_ns` is the origin of a
                // held frame relative to its slot (see `held_origin`).
                let slot = header.exposure_mid_ns;
                let held = u64::try_from(header.trigger_offset_ns).ok();
                self.held += u64::from(held.is_some());
                let origin = match held {
                    Some(offset) => slot.saturating_add(offset),
                    None => header.publish_ns.max(slot),
                };
                let latency = recv_ns.saturating_sub(origin).max(1);
                self.latency_ns.saturating_record(latency);
                let late = header.publish_ns.saturating_sub(slot);
                self.send_late_ns.saturating_record(late.max(1));
                let from_slot = recv_ns.saturating_sub(slot);
                self.from_slot_ns.saturating_record(from_slot.max(1));
            }
        } else {
            self.unpaced_received += 1;
            self.last_unpaced_ns = recv_ns;
        }
        header.sequence + 1 >= self.paced + self.unpaced
    }

    fn report(&self) -> PeerTransport {
        let us = |q: f64| self.latency_ns.value_at_quantile(q) as f64 / 1000.0;
        let report = TransportReport {
            p50_us: us(0.5),
            p99_us: us(0.99),
            p999_us: us(0.999),
            max_us: self.latency_ns.max() as f64 / 1000.0,
            frames_per_s: 0.0,
            frames: self.latency_ns.len(),
            dropped: (self.paced - self.warmup.min(self.paced))
                .saturating_sub(self.latency_ns.len()),
            throughput_dropped: self.unpaced.saturating_sub(self.unpaced_received),
            held: self.held,
            send_late_p99_us: self.send_late_ns.value_at_quantile(0.99) as f64 / 1000.0,
            from_slot_p99_us: self.from_slot_ns.value_at_quantile(0.99) as f64 / 1000.0,
        };
        PeerTransport {
            report,
            last_recv_ns: self.last_unpaced_ns,
        }
    }
}

fn say(out: &mut dyn Write, line: &str) -> Result<(), BenchError> {
    writeln!(out, "{PEER_LINE}{line}")
        .and_then(|()| out.flush())
        .map_err(io_err("writing to the bench parent"))
}

/// The receiving peer (`ocellus bench ipc-peer …`): subscribes, connects to the parent's
/// socket, says `ready` on `out`, measures the iceoryx2 phase, says `iceoryx2-done`, measures
/// the socket phase and writes the report as one JSON line.
pub fn run_peer(opts: &PeerOptions, out: &mut dyn Write) -> Result<(), BenchError> {
    let geometry = geometry(opts.width, opts.height, opts.channels)?;
    let node = create_node::<ipc::Service>(&config_with_prefix(&bench_prefix(&opts.rig))?)?;
    let subscriber = FrameSubscriber::create(&node, &opts.rig, BENCH_CAMERA)?;
    let mut stream = UnixStream::connect(&opts.socket)
        .map_err(io_err(format!("connecting to {}", opts.socket.display())))?;
    stream
        .set_read_timeout(Some(IDLE_TIMEOUT))
        .map_err(io_err("setting the socket timeout"))?;
    say(out, "ready")?;

    let mut iox = Recorder::new(opts)?;
    match opts.receive {
        ReceiveMode::Block => {
            while let Some(frame) = subscriber.wait_latest(IDLE_TIMEOUT)? {
                let recv_ns = monotonic_ns();
                if iox.record(frame.header(), recv_ns) {
                    break;
                }
            }
        }
        ReceiveMode::Spin => {
            let mut last = std::time::Instant::now();
            while last.elapsed() < IDLE_TIMEOUT {
                let Some(frame) = subscriber.receive_latest()? else {
                    std::hint::spin_loop();
                    continue;
                };
                let recv_ns = monotonic_ns();
                last = std::time::Instant::now();
                if iox.record(frame.header(), recv_ns) {
                    break;
                }
            }
        }
    }
    drop(subscriber);
    say(out, "iceoryx2-done")?;

    let mut uds = Recorder::new(opts)?;
    let mut header_bytes = [0u8; FRAME_HEADER_SIZE];
    let mut pixels = vec![0u8; geometry.payload_len()];
    if opts.receive == ReceiveMode::Spin {
        stream
            .set_nonblocking(true)
            .map_err(io_err("making the socket non-blocking"))?;
    }
    loop {
        let read = match opts.receive {
            ReceiveMode::Block => read_frame(&mut stream, &mut header_bytes, &mut pixels),
            ReceiveMode::Spin => read_spin(&mut stream, &mut header_bytes)
                .and_then(|()| read_spin(&mut stream, &mut pixels)),
        };
        if let Err(e) = read {
            if e.kind() == std::io::ErrorKind::UnexpectedEof
                || e.kind() == std::io::ErrorKind::WouldBlock
                || e.kind() == std::io::ErrorKind::TimedOut
            {
                break;
            }
            return Err(io_err("reading a frame from the socket")(e));
        }
        let recv_ns = monotonic_ns();
        let header = FrameHeader::from_le_bytes(&header_bytes);
        if uds.record(&header, recv_ns) {
            break;
        }
    }

    let report = PeerReport {
        iceoryx2: iox.report(),
        uds: uds.report(),
    };
    let json = serde_json::to_string(&report)
        .map_err(|e| BenchError::Peer(format!("encoding the report: {e}")))?;
    say(out, &json)
}

/// Fills `buf` from a non-blocking socket, spinning while it has nothing; `TimedOut` after
/// [`IDLE_TIMEOUT`] without a byte.
fn read_spin(stream: &mut UnixStream, buf: &mut [u8]) -> std::io::Result<()> {
    let mut at = 0;
    let mut last = std::time::Instant::now();
    while at < buf.len() {
        match stream.read(&mut buf[at..]) {
            Ok(0) => return Err(std::io::ErrorKind::UnexpectedEof.into()),
            Ok(n) => {
                at += n;
                last = std::time::Instant::now();
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                if last.elapsed() > IDLE_TIMEOUT {
                    return Err(std::io::ErrorKind::TimedOut.into());
                }
                std::hint::spin_loop();
            }
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(e),
        }
    }
    Ok(())
}

fn read_frame(
    stream: &mut UnixStream,
    header: &mut [u8; FRAME_HEADER_SIZE],
    pixels: &mut [u8],
) -> std::io::Result<()> {
    stream.read_exact(header)?;
    stream.read_exact(pixels)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn header(sequence: u64, slot: u64, woke: u64, ready: u64, publish: u64) -> FrameHeader {
        FrameHeader {
            sequence,
            exposure_mid_ns: slot,
            trigger_offset_ns: held_origin(slot, woke, ready),
            publish_ns: publish,
            ..FrameHeader::default()
        }
    }

    #[test]
    fn held_origin_marks_only_frames_the_transport_held_past_their_slot() {
        // Ready before or at the slot: not held, whenever the sender woke.
        assert_eq!(held_origin(1000, 0, 999), -1);
        assert_eq!(held_origin(1000, 900, 1000), -1);
        // The socket's previous write returned after the slot: from the slot.
        assert_eq!(held_origin(1000, 0, 1500), 0);
        // iceoryx2's loan started before the slot and ended after it: from the slot.
        assert_eq!(held_origin(1000, 800, 1200), 0);
        // The sender woke late (its own lateness), then the loan ran on: from the wake-up.
        assert_eq!(held_origin(1000, 1300, 1400), 300);
    }

    /// A frame whose sender was free before its slot counts from its publish stamp; one the
    /// transport still held at its slot counts from the slot (no coordinated omission).
    #[test]
    fn latency_counts_from_publish_unless_the_transport_held_the_sender() {
        let opts = PeerOptions {
            width: 8,
            height: 8,
            channels: 1,
            paced: 2,
            warmup: 0,
            unpaced: 0,
            rig: "t".into(),
            socket: "/tmp/unused.sock".into(),
            receive: ReceiveMode::Block,
        };
        let ms = 1_000_000;
        // Ready 1 ms before its slot, woke up 300 µs late, received 50 µs after publishing.
        let mut free = Recorder::new(&opts).unwrap();
        free.record(
            &header(0, 10 * ms, 8 * ms, 9 * ms, 10 * ms + 300_000),
            10 * ms + 350_000,
        );
        let r = free.report().report;
        assert_eq!(r.held, 0);
        assert!((r.p50_us - 50.0).abs() < 0.1, "{r:?}");
        assert!((r.from_slot_p99_us - 350.0).abs() < 0.5, "{r:?}");
        assert!((r.send_late_p99_us - 300.0).abs() < 0.5, "{r:?}");
        // The previous write returned 2 ms after the slot: 2.05 ms from the slot.
        let mut held = Recorder::new(&opts).unwrap();
        held.record(&header(0, 10 * ms, 0, 12 * ms, 12 * ms), 12 * ms + 50_000);
        let r = held.report().report;
        assert_eq!(r.held, 1);
        assert!((r.p50_us - 2050.0).abs() < 2.0, "{r:?}");
        assert!((r.from_slot_p99_us - r.p50_us).abs() < 2.0, "{r:?}");
        // iceoryx2: woke 1 ms late, the loan took 1.5 ms: 1.55 ms from the wake-up.
        let mut late = Recorder::new(&opts).unwrap();
        late.record(
            &header(0, 10 * ms, 11 * ms, 12_500_000, 12_500_000),
            12_550_000,
        );
        let r = late.report().report;
        assert_eq!(r.held, 1);
        assert!((r.p50_us - 1550.0).abs() < 2.0, "{r:?}");
        assert!((r.from_slot_p99_us - 2550.0).abs() < 2.0, "{r:?}");
    }
}

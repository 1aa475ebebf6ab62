//! The `ocellus` binary: one executable for every subcommand; child processes are the
//! same executable.

use std::path::PathBuf;

mod calibrate;
mod progress;
mod report;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use nalgebra::Point3;
use ocellus_engine::bench::ipc as bench_ipc;
use ocellus_engine::capture_process;
use ocellus_engine::offline::detect as detect_image;
use ocellus_engine::offline::triangulate::{self as offline_triangulate, TriangulateJob};
use ocellus_triangulate::correspondence::TrackingVolume;

/// `eprintln!` as one `write(2)`: the capture processes, the sim world and the launcher
/// share one stderr, and `eprintln!` writes a formatted line in pieces, so two processes
/// ending at once interleaved their exit lines mid-word.
macro_rules! eline {
    ($($arg:tt)*) => {
        write_stderr_line(&format!($($arg)*))
    };
}

fn write_stderr_line(line: &str) {
    use std::io::Write;
    let mut buf = String::with_capacity(line.len() + 1);
    buf.push_str(line);
    buf.push('\n');
    let _ = std::io::stderr().lock().write_all(buf.as_bytes());
}

/// Ocellus: real-time multi-camera 3-D tracking.
#[derive(Debug, Parser)]
#[command(name = "ocellus", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The live system on a rig: one capture process per camera (restarted if it dies),
    /// fusion and tracking publishing `tracks`, a status line, until --seconds or Ctrl-C;
    /// then the rates and latency table.
    Run {
        /// The rig file (docs/RIG.md).
        #[arg(long)]
        rig: PathBuf,
        /// Stop after this many seconds (default: run until Ctrl-C).
        #[arg(long, value_parser = parse_seconds)]
        seconds: Option<f64>,
        /// Write the summary as JSON to this file.
        #[arg(long)]
        summary: Option<PathBuf>,
        /// iceoryx2 `global.prefix` (overrides the rig's `transport.prefix`).
        #[arg(long)]
        iox_prefix: Option<String>,
        /// Record the session into this new directory (docs/RECORDING.md); replay it
        /// with `ocellus replay`, export it with `ocellus export`, calibrate from it.
        #[arg(long)]
        record: Option<PathBuf>,
        /// With --record: also record every camera's raw frames into DIR/frames (one
        /// file per camera, a new segment per capture-process restart; docs/RECORDING.md).
        #[arg(long, requires = "record")]
        record_frames: bool,
        /// With a [servo] section: first run the guided registration on the robot (the
        /// tip through 8 corners of a box in its workspace, seen by the cameras), write
        /// the result to the section's `registration` file, then servo with it.
        #[arg(long)]
        register: bool,
        /// Serve the web UI at ADDR:PORT (default 127.0.0.1:8610; docs/UI.md): the 3-D
        /// view, the rig's cameras and the health figures, live. Any address but loopback
        /// needs the token the run prints.
        #[arg(long, value_name = "ADDR:PORT", num_args = 0..=1,
              default_missing_value = "127.0.0.1:8610")]
        ui: Option<std::net::SocketAddr>,
        /// With the web UI: its Record button writes each take into DIR (created if
        /// missing) as DIR/take-001, DIR/take-002, … (session recordings, docs/UI.md).
        #[arg(long, value_name = "DIR")]
        takes: Option<PathBuf>,
        /// Serve a control socket here for the offboard vehicles (`ocellus vehicle
        /// --control PATH takeoff NAME`); the path must not exist (a killed run's stale
        /// socket is replaced); removed at the end.
        #[arg(long)]
        control: Option<PathBuf>,
    },
    /// Command an offboard vehicle of a live `ocellus run --control PATH`
    /// (docs/VEHICLES.md): `takeoff NAME`, `land NAME`, `goto NAME X Y Z`, `status`.
    Vehicle {
        /// The run's control socket.
        #[arg(long)]
        control: PathBuf,
        /// The request: takeoff NAME | land NAME | goto NAME X Y Z | status.
        #[arg(required = true, num_args = 1.., allow_negative_numbers = true)]
        request: Vec<String>,
    },
    /// The embedded default: synthetic four-camera rig, one capture process per camera,
    /// fusion and tracking, then rates, latency and accuracy against ground truth.
    Demo {
        /// Seconds of tracking.
        #[arg(long, default_value_t = 10.0, value_parser = parse_seconds)]
        seconds: f64,
        /// Number of cameras (2–16), on a ring around the volume; beyond 4, a small
        /// machine may not render them all at 100 Hz (the summary shows the rate reached).
        #[arg(long, default_value_t = 4)]
        cameras: usize,
        /// Free markers (1–48) besides the rigid bodies: three waved through the middle,
        /// the others swaying on rings around it (docs/SIM.md).
        #[arg(long, default_value_t = ocellus_engine::sim::mocap::DEFAULT_FREE_MARKERS)]
        markers: usize,
        /// Write the summary as JSON to this file.
        #[arg(long)]
        summary: Option<PathBuf>,
        /// Write the generated rig (calibration.toml, rig.toml) here and keep it.
        #[arg(long)]
        rig_dir: Option<PathBuf>,
        /// Record the session into this directory (docs/RECORDING.md); it must not hold a
        /// recording yet.
        #[arg(long)]
        record: Option<PathBuf>,
        /// With --record: also record every camera's raw frames into DIR/frames (one
        /// file per camera, a new segment per capture-process restart; docs/RECORDING.md).
        #[arg(long, requires = "record")]
        record_frames: bool,
        /// Leave out the gantry and its closed loop (docs/SERVO.md), e.g. to compare
        /// latency.
        #[arg(long)]
        no_servo: bool,
        /// Serve the web UI at ADDR:PORT (default 127.0.0.1:8610; docs/UI.md).
        #[arg(long, value_name = "ADDR:PORT", num_args = 0..=1,
              default_missing_value = "127.0.0.1:8610")]
        ui: Option<std::net::SocketAddr>,
        /// With the web UI: its Record button writes each take into DIR (created if
        /// missing) as DIR/take-001, DIR/take-002, … (session recordings, docs/UI.md).
        #[arg(long, value_name = "DIR")]
        takes: Option<PathBuf>,
        /// Serve the tracks over NatNet (OptiTrack's protocol; docs/OUTPUTS.md): command
        /// port at ADDR:PORT (default 127.0.0.1:1510), frames unicast from port PORT+1 to
        /// each connected client.
        #[arg(long, value_name = "ADDR:PORT", num_args = 0..=1,
              default_missing_value = "127.0.0.1:1510")]
        natnet: Option<std::net::SocketAddr>,
        /// Serve the rigid bodies as VRPN trackers at ADDR:PORT (default 127.0.0.1:3883).
        #[arg(long, value_name = "ADDR:PORT", num_args = 0..=1,
              default_missing_value = "127.0.0.1:3883")]
        vrpn: Option<std::net::SocketAddr>,
        /// Publish the tracks on ROS 2 topics in DDS domain DOMAIN (default 0), on this
        /// host only (needs a build with `--features ros2`).
        #[arg(long, value_name = "DOMAIN", num_args = 0..=1, default_missing_value = "0")]
        ros2: Option<u16>,
        /// Stream the demo body's pose to a MAVLink autopilot's estimator as external
        /// vision (ODOMETRY at 50 Hz; docs/VEHICLES.md): `udpout:HOST:PORT` (e.g. PX4
        /// SITL's udpout:127.0.0.1:14540), `udpin:127.0.0.1:PORT` or `serial:PATH:BAUD`.
        #[arg(long, value_name = "ENDPOINT")]
        mavlink_pose: Option<String>,
    },
    /// Replays a session recording (`demo --record`) through the fusion pipeline and
    /// writes the tracks; bit-identical run after run.
    Replay {
        /// The session directory.
        recording: PathBuf,
        /// Tracks CSV `frame,time_s,id,x_mm,y_mm,z_mm,error_px,cameras,flags,body_id`
        /// (must not exist).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Rigid-body CSV (must not exist).
        #[arg(long)]
        bodies: Option<PathBuf>,
        /// Write the summary (sets, differences from the live run, speed) as JSON here.
        #[arg(long)]
        summary: Option<PathBuf>,
        /// Length unit of the recording's calibration: m or mm.
        #[arg(long, default_value = "m")]
        unit: ocellus_engine::recorder::export::LengthUnit,
    },
    /// Exports the tracks of a session recording as CSV or C3D (positions in mm).
    Export {
        /// The session directory.
        recording: PathBuf,
        /// csv or c3d.
        #[arg(long)]
        format: ocellus_engine::recorder::commands::ExportFormat,
        /// The output file (must not exist).
        #[arg(long)]
        out: PathBuf,
        /// CSV only: also write the rigid bodies to this CSV.
        #[arg(long)]
        bodies: Option<PathBuf>,
        /// Length unit of the recording's calibration: m or mm.
        #[arg(long, default_value = "m")]
        unit: ocellus_engine::recorder::export::LengthUnit,
    },
    /// One capture process: publishes one camera's frames to its iceoryx2 service until
    /// SIGINT/SIGTERM (spawned by `run`/`demo`, or by hand).
    Capture {
        /// The rig file (docs/RIG.md).
        #[arg(long)]
        rig: PathBuf,
        /// The camera, as named in the rig file.
        #[arg(long)]
        camera: String,
        /// Also write every frame to this recording (docs/RECORDING.md); must not exist.
        #[arg(long)]
        record: Option<PathBuf>,
        /// Frames the recording may hold back while the disk is behind (allocated once);
        /// beyond that frames are dropped from the recording (not from the stream) and
        /// counted.
        #[arg(long, default_value_t = capture_process::RECORD_POOL_FRAMES)]
        record_pool: usize,
        /// iceoryx2 `global.prefix` (overrides the rig's `transport.prefix`).
        #[arg(long)]
        iox_prefix: Option<String>,
        /// Stop after this many frames.
        #[arg(long)]
        frames: Option<u64>,
    },
    /// The sim world (demo and tests): integrates the rig's `[sim]` entities and publishes
    /// their markers for the synthetic cameras (docs/SIM.md); spawned by `servo`, or by hand.
    Sim {
        /// The rig file, with a `[sim]` section.
        #[arg(long)]
        rig: PathBuf,
        /// iceoryx2 `global.prefix` (overrides the rig's `transport.prefix`).
        #[arg(long)]
        iox_prefix: Option<String>,
        /// Stop after this many seconds (default: until SIGINT/SIGTERM).
        #[arg(long, value_parser = parse_seconds)]
        seconds: Option<f64>,
        /// The launcher's private temporary directory (a generated rig): removed at exit
        /// if the launcher has died meanwhile (set by the launcher).
        #[arg(long, hide = true)]
        remove_if_orphaned: Option<PathBuf>,
    },
    /// Servo experiments in the sim world, closed through the whole pipeline
    /// (docs/SERVO.md, docs/QUADROTOR.md).
    Servo {
        #[command(subcommand)]
        servo: ServoCommand,
    },
    /// Lists the cameras this machine sees (V4L2 with the `v4l` feature, GenICam / GigE
    /// Vision with `genicam`) and what each offers; with --write-rig, adds a starting
    /// `[[cameras]]` block for each GenICam camera to a rig (docs/CAMERAS.md).
    Cameras {
        /// Add a block per GenICam camera to this rig file (comments kept, atomic; the
        /// result must load, so its calibration must name the cameras).
        #[arg(long)]
        write_rig: Option<PathBuf>,
        /// Names for the written cameras, in the order listed (default `cam_<serial>`).
        #[arg(long, value_delimiter = ',')]
        names: Vec<String>,
    },
    /// Checks a rig's [realtime] settings on this machine as this user: applies each
    /// role's (capture, fusion, servo) on a thread of its own and lock_memory, and says
    /// which took and why not; exits 1 if any was refused (docs/LATENCY.md).
    Realtime {
        /// The rig file (docs/RIG.md).
        #[arg(long)]
        rig: PathBuf,
    },
    /// Finds each camera's static reflections (blobs that stay put with nothing in the
    /// volume) and adds rectangles masking them to the rig's `cameras[].masks`
    /// (docs/RIG.md): the rig runs for --seconds without its outputs and vehicles.
    Mask {
        /// The rig file (docs/RIG.md); rewritten in place (comments kept) unless --dry-run.
        #[arg(long)]
        rig: PathBuf,
        /// Seconds to watch, from the first frame set (a marker that pauses for a few
        /// seconds is not a reflection: watch longer than anything lingers).
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Share of the full-frame detection sweeps a blob must be seen in, at the same
        /// place, to be masked (0–1).
        #[arg(long, default_value_t = 0.5)]
        min_share: f64,
        /// Pixels added around each masked blob.
        #[arg(long, default_value_t = 2)]
        margin_px: u32,
        /// Report what would be masked; leave the rig file as it is.
        #[arg(long)]
        dry_run: bool,
        /// Write the report as JSON to this file.
        #[arg(long)]
        summary: Option<PathBuf>,
        /// iceoryx2 `global.prefix` (overrides the rig's `transport.prefix`).
        #[arg(long)]
        iox_prefix: Option<String>,
    },
    /// Offline: 2-D marker detection on one image (PNG, JPEG, PGM); writes `x,y,area`.
    Detect {
        /// The image file.
        #[arg(long)]
        image: PathBuf,
        /// bright (grey image), red or white (colour image).
        #[arg(long, default_value = "bright", value_parser = ["bright", "red", "white"])]
        mode: String,
        /// Bright mode: marker pixels are strictly above this grey level (1..=254).
        #[arg(long, default_value_t = 100)]
        threshold: u8,
        /// Smallest blob, pixels.
        #[arg(long, default_value_t = 4)]
        min_area: u32,
        /// Smallest roundness λmin/λmax, 0..=1 (0 keeps every shape).
        #[arg(long, default_value_t = 0.2)]
        min_roundness: f64,
        /// Output CSV, header `x,y,area`.
        #[arg(long)]
        out: PathBuf,
    },
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        bench: BenchCommand,
    },
    /// Calibration: intrinsics, wand extrinsics, world frame.
    Calibrate(calibrate::CalibrateArgs),
    /// Offline: 2-D observations (`frame,camera,x,y`) to 3-D points.
    Triangulate {
        /// anipose/aniposelib-format calibration.toml.
        #[arg(long)]
        calibration: PathBuf,
        /// Observations CSV with header `frame,camera,x,y` (raw pixels; rows of a frame
        /// contiguous; correspondence unknown).
        #[arg(long)]
        points: PathBuf,
        /// Output CSV `frame,point,x,y,z,error_px,cameras`.
        #[arg(long)]
        out: PathBuf,
        /// Refine each point by Levenberg–Marquardt on its reprojection error.
        #[arg(long)]
        refine: bool,
        /// Largest per-view reprojection error a point may keep, pixels. Default: 2, or 4×
        /// the calibration's recorded reprojection RMS when that is larger.
        #[arg(long)]
        max_error_px: Option<f64>,
        /// Largest distance of a pair of detections from each other's epipolar line to
        /// be matched, pixels. Default: 2, or 8× the calibration's recorded reprojection
        /// RMS, or twice --max-error-px when that is given, whichever is largest.
        #[arg(long)]
        epipolar_gate_px: Option<f64>,
        /// Tracking volume `xmin,ymin,zmin,xmax,ymax,zmax` (calibration units); points
        /// outside are dropped as ghosts.
        #[arg(long, value_parser = parse_volume)]
        volume: Option<TrackingVolume>,
    },
}

/// `servo cartesian --mode`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum ServoModeArg {
    /// Vision gives the reference; the encoders close the loop.
    Open,
    /// Vision measures target and tip; a PI on the vision error corrects the reference.
    Closed,
}

impl From<ServoModeArg> for ocellus_engine::rig::servo::Mode {
    fn from(m: ServoModeArg) -> Self {
        match m {
            ServoModeArg::Open => Self::Open,
            ServoModeArg::Closed => Self::Closed,
        }
    }
}

/// `servo cartesian --target`.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum ServoTargetArg {
    /// Still, 5 cm from the workspace centre.
    Static,
    /// A horizontal circle of 0.1 m radius and 10 s period.
    Circle,
}

impl From<ServoTargetArg> for ocellus_engine::servo::cartesian::TargetKind {
    fn from(t: ServoTargetArg) -> Self {
        match t {
            ServoTargetArg::Static => Self::Static,
            ServoTargetArg::Circle => Self::Circle,
        }
    }
}

#[derive(Debug, Subcommand)]
enum ServoCommand {
    /// A Cartesian gantry's tip tracks a target: guided registration, then the 50 Hz loop
    /// with vision giving the reference (open) or being the sensor (closed).
    Cartesian {
        /// open: vision gives the reference, the encoders close the loop; closed: a PI on
        /// the vision error target − tip corrects the reference.
        #[arg(long, value_enum)]
        mode: ServoModeArg,
        /// static target, or a 0.1 m circle of 10 s.
        #[arg(long, value_enum)]
        target: ServoTargetArg,
        /// Seconds of the loop (after registration).
        #[arg(long, default_value_t = 20.0)]
        seconds: f64,
        /// Number of cameras (2–4).
        #[arg(long, default_value_t = 4)]
        cameras: usize,
        /// Camera trigger rate, Hz (the watchdog's age bound is 3 frame periods).
        #[arg(long, default_value_t = 50.0)]
        camera_rate_hz: f64,
        /// Deliberate registration rotation error, degrees.
        #[arg(long, default_value_t = 0.0)]
        registration_error_deg: f64,
        /// Deliberate registration translation error, mm.
        #[arg(long, default_value_t = 0.0)]
        registration_error_mm: f64,
        /// Registration points (box corners), 6–8.
        #[arg(long, default_value_t = 8)]
        registration_points: usize,
        /// The RMS tracking error counts from this many seconds into the loop.
        #[arg(long, default_value_t = 3.0)]
        settle_window_s: f64,
        /// Settling band, mm.
        #[arg(long, default_value_t = 1.0)]
        settle_band_mm: f64,
        /// Fault injection: SIGKILL every camera this many seconds into the loop.
        #[arg(long)]
        kill_cameras_at_s: Option<f64>,
        /// Write the summary as JSON to this file.
        #[arg(long)]
        summary: Option<PathBuf>,
        /// Write the SVG plots here (`{mode}_{target}_error.svg`: target and tip x, y and
        /// the error against time; `{mode}_{target}_paths.svg`: the paths from above).
        #[arg(long)]
        plots: Option<PathBuf>,
        /// Write the generated rig (calibration.toml, rig.toml) here and keep it.
        #[arg(long)]
        rig_dir: Option<PathBuf>,
        /// Write the fitted registration (before any deliberate error) to this file, in
        /// the format a rig's `[servo] registration` reads (docs/SERVO.md).
        #[arg(long)]
        save_registration: Option<PathBuf>,
    },
    /// One or two quadrotors take off from the ground, optionally fly a waypoint tour,
    /// then hover at 1 m, flown by PX4-style position cascades on the tracked rigid-body
    /// poses (docs/QUADROTOR.md).
    Quadrotor {
        /// Number of cameras (2–4).
        #[arg(long, default_value_t = 4)]
        cameras: usize,
        /// Number of vehicles (1 or 2; vehicle 1 flies stiffer gains than vehicle 0).
        #[arg(long, default_value_t = 1)]
        vehicles: usize,
        /// Seconds of the loop (take-off 3 s + 2 s settling come first).
        #[arg(long, default_value_t = 20.0)]
        seconds: f64,
        /// Camera trigger rate, Hz (the watchdog's age bound is 3 frame periods).
        #[arg(long, default_value_t = 50.0)]
        camera_rate_hz: f64,
        /// A gust of N newtons along +x for 0.5 s on every vehicle.
        #[arg(long, value_name = "N")]
        gust: Option<f64>,
        /// Gust start, seconds of flight (default: 2 s into the hover).
        #[arg(long)]
        gust_at_s: Option<f64>,
        /// Fly a waypoint tour (±0.3 m in y, +0.3 m in z; stopping at each, ≤ 0.5 m/s, 1 m/s², 4 m/s³) before hovering.
        #[arg(long)]
        waypoints: bool,
        /// Fault injection: SIGKILL camera 0 this many seconds into the loop.
        #[arg(long)]
        kill_camera_at_s: Option<f64>,
        /// Fault injection: SIGKILL every camera this many seconds into the loop.
        #[arg(long)]
        lose_cameras_at_s: Option<f64>,
        /// Without fresh poses: hover on the last estimate this long, then land, s.
        #[arg(long, default_value_t = ocellus_engine::flight::servo::DEFAULT_LAND_AFTER_S)]
        land_after_s: f64,
        /// Write the summary as JSON to this file.
        #[arg(long)]
        summary: Option<PathBuf>,
        /// Write the SVG plots (quadrotor_position.svg, quadrotor_error.svg) here.
        #[arg(long)]
        plots: Option<PathBuf>,
        /// Write the generated rig (calibration.toml, rig.toml) here and keep it.
        #[arg(long)]
        rig_dir: Option<PathBuf>,
    },
}

#[derive(Debug, Subcommand)]
enum BenchCommand {
    /// Frame publish→receive latency and throughput: iceoryx2 against a Unix-socket copy
    /// baseline, receiver in a child process.
    Ipc {
        /// Frame width, pixels.
        #[arg(long, default_value_t = 640)]
        width: u32,
        /// Frame height, pixels.
        #[arg(long, default_value_t = 480)]
        height: u32,
        /// Bytes per pixel: 1 (GRAY8), 2 (YUYV), 3 (RGB24).
        #[arg(long, default_value_t = 1)]
        channels: u32,
        /// Paced frames measured per transport.
        #[arg(long, default_value_t = 1000)]
        frames: u64,
        /// Paced warm-up frames, not measured.
        #[arg(long, default_value_t = 100)]
        warmup: u64,
        /// Send rate of the latency phase, Hz.
        #[arg(long, default_value_t = 100.0)]
        rate: f64,
        /// Unpaced frames of the throughput phase.
        #[arg(long, default_value_t = 1000)]
        throughput_frames: u64,
        /// How the receiver waits: spin (busy-poll: the transport's own latency) or block
        /// (event listener / blocking read: adds the kernel's wake-up of the receiver).
        #[arg(long, default_value = "spin")]
        receive: ocellus_engine::bench::ipc::ReceiveMode,
        /// Print `{"iceoryx2": {...}, "uds": {...}}` instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// The correspondence stage alone on pre-generated detections (a ring of distorted
    /// cameras, moving markers, noise, occlusion, false detections; no rendering, no
    /// processes): per-frame p50/p99/max, cost per observation against the 4-camera ×
    /// 10-marker size of the same run, recall and ghost rate.
    Fusion {
        /// Camera counts, comma-separated (each 2 to 16); every count is run with every
        /// marker count.
        #[arg(long, value_delimiter = ',', default_value = "4,8,16")]
        cameras: Vec<usize>,
        /// Marker counts, comma-separated.
        #[arg(long, value_delimiter = ',', default_value = "10,50,100")]
        markers: Vec<usize>,
        /// Probability a marker inside a camera's view is hidden from it.
        #[arg(long, default_value_t = 0.0)]
        occlusion: f64,
        /// False detections per camera and frame, mean.
        #[arg(long, default_value_t = 1.5)]
        false_detections: f64,
        /// Detection noise, pixels (σ).
        #[arg(long, default_value_t = 0.25)]
        noise_px: f64,
        /// Frames timed per size.
        #[arg(long, default_value_t = 300)]
        frames: usize,
        /// Seed of the scene.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Also run the tracker and count ID switches (up to the tracker's 64 tracks).
        #[arg(long)]
        tracked: bool,
        /// The swarm scene: identical single markers on a 0.6 m lattice (≤ 27), each
        /// within 0.2 m of its node (≥ 0.2 m apart) at up to 2 m/s and 1.2 g, every ~5 s
        /// hidden from all but two cameras for 0.6–1.0 s. Implies `--tracked`.
        #[arg(long)]
        swarm: bool,
        /// Print one JSON object per size (the reference size first) instead of a table.
        #[arg(long)]
        json: bool,
        /// Instead of measuring, write each size's scene (the reference size too) as
        /// input of `ocellus triangulate`: DIR/<cameras>x<markers>/calibration.toml and
        /// observations.csv; prints the commands that time them.
        #[arg(long)]
        write_observations: Option<PathBuf>,
    },
    /// Photon to output: a sim-world LED in front of the demo rig's cameras switches on
    /// at known times; per onset the delay to the first frame that shows it, to the
    /// first tracks message with it, and to a subscriber's receipt, split into exposure
    /// phase, readout, transport, detection, fusion and output, against what the rig
    /// predicts (docs/LATENCY.md).
    Latency {
        /// Seconds of measurement.
        #[arg(long, default_value_t = 30.0, value_parser = parse_seconds)]
        seconds: f64,
        /// Cameras of the demo rig (2 to 16).
        #[arg(long, default_value_t = 4)]
        cameras: usize,
        /// Every camera's readout latency, µs (end of exposure → frame delivered);
        /// default the demo cameras' 1000.
        #[arg(long)]
        readout_us: Option<u32>,
        /// Keep the generated rig in this directory.
        #[arg(long)]
        rig_dir: Option<PathBuf>,
        /// The generated rig's [fusion] full_sweep_every: 1 finds the light in the first
        /// frame set that shows it; 10 (the rigs' default) adds the wait for the next
        /// whole-frame sweep that a marker appearing anywhere sees.
        #[arg(long, default_value_t = 1)]
        full_sweep_every: u32,
        /// Your rig instead of the generated one: a sim rig with an LED entity, or real
        /// cameras looking at the LED of --led.
        #[arg(long)]
        rig: Option<PathBuf>,
        /// A real LED: `serial:PORT:dtr` or `serial:PORT:rts` (the modem-control line it
        /// hangs on; docs/LATENCY.md has the wiring). Needs --rig.
        #[arg(long)]
        led: Option<String>,
        /// Where the LED is in a camera's image, `CAMERA:X,Y` (repeatable); needed for a
        /// real LED unless --led-position is given.
        #[arg(long)]
        led_pixel: Vec<String>,
        /// Where the LED is in the world, `X,Y,Z` metres: the tracks are searched for it
        /// there (without it a real LED's delay is measured to the first frame only).
        #[arg(long, value_delimiter = ',', num_args = 3)]
        led_position: Option<Vec<f64>>,
        /// Print the report as JSON instead of a table.
        #[arg(long)]
        json: bool,
    },
    /// The receiving peer of `bench ipc` (started by it).
    #[command(hide = true)]
    IpcPeer {
        /// Options made by the parent.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<std::ffi::OsString>,
    },
}

fn parse_volume(s: &str) -> Result<TrackingVolume> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("volume `{s}`: expected six numbers"))?;
    if v.len() != 6 {
        bail!(
            "volume `{s}`: expected six numbers xmin,ymin,zmin,xmax,ymax,zmax, got {}",
            v.len()
        );
    }
    for (k, axis) in ["x", "y", "z"].iter().enumerate() {
        let (lo, hi) = (v[k], v[k + 3]);
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            bail!(
                "volume `{s}`: {axis}min = {lo} and {axis}max = {hi}: need finite {axis}min < \
                 {axis}max (the order is xmin,ymin,zmin,xmax,ymax,zmax)"
            );
        }
    }
    Ok(TrackingVolume {
        min: Point3::new(v[0], v[1], v[2]),
        max: Point3::new(v[3], v[4], v[5]),
    })
}

/// Removes a killed launcher's private directory when dropped (`ocellus sim
/// --remove-if-orphaned`).
struct OrphanDir {
    dir: PathBuf,
    parent: u32,
}

impl Drop for OrphanDir {
    fn drop(&mut self) {
        ocellus_engine::sim::process::remove_orphaned_dir(&self.dir, self.parent);
    }
}

/// `--seconds` of a run: finite, positive, at most `launch::MAX_RUN_SECONDS`.
/// `cam_a:320.5,240` → the camera and the pixel.
fn parse_led_pixel(s: &str) -> anyhow::Result<(String, f64, f64)> {
    let (cam, xy) = s
        .rsplit_once(':')
        .ok_or_else(|| anyhow::anyhow!("--led-pixel {s:?}: CAMERA:X,Y"))?;
    let (x, y) = xy
        .split_once(',')
        .ok_or_else(|| anyhow::anyhow!("--led-pixel {s:?}: CAMERA:X,Y"))?;
    let coord = |v: &str| {
        v.trim()
            .parse::<f64>()
            .map_err(|e| anyhow::anyhow!("--led-pixel {s:?}: {v:?}: {e}"))
    };
    let (x, y) = (coord(x)?, coord(y)?);
    if cam.is_empty() || !x.is_finite() || !y.is_finite() {
        anyhow::bail!("--led-pixel {s:?}: CAMERA:X,Y with finite pixel coordinates");
    }
    Ok((cam.to_owned(), x, y))
}

fn parse_seconds(text: &str) -> Result<f64, String> {
    let s: f64 = text
        .parse()
        .map_err(|_| format!("`{text}` is not a number of seconds"))?;
    ocellus_engine::launch::check_seconds(s).map(|()| s)
}

/// Set by a command whose run finished but whose recording is incomplete; the process then
/// exits with [`ocellus_engine::recorder::EXIT_RECORDING_INCOMPLETE`].
static RECORDING_INCOMPLETE: std::sync::atomic::AtomicBool =
    std::sync::atomic::AtomicBool::new(false);

/// Reports an incomplete recording on stderr and marks the exit status.
fn recording_incomplete(what: &str) {
    eline!(
        "warning: the recording is incomplete: {what}; tracking went on and the summary \
         was written; exit status {}",
        ocellus_engine::recorder::EXIT_RECORDING_INCOMPLETE
    );
    RECORDING_INCOMPLETE.store(true, std::sync::atomic::Ordering::Relaxed);
}

fn main() -> Result<std::process::ExitCode> {
    cli_main()?;
    Ok(
        if RECORDING_INCOMPLETE.load(std::sync::atomic::Ordering::Relaxed) {
            std::process::ExitCode::from(ocellus_engine::recorder::EXIT_RECORDING_INCOMPLETE)
        } else {
            std::process::ExitCode::SUCCESS
        },
    )
}

fn cli_main() -> Result<()> {
    ocellus_engine::signals::install().context("cannot install the SIGHUP handler")?;
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                // The board detectors log every failed search as a warning; a miss is
                // reported per image by the calibration itself. RustDDS (the ROS 2
                // output) logs discovery at info and warns many times a second about
                // readers it has no locator for: its errors only.
                .unwrap_or_else(|_| {
                    tracing_subscriber::EnvFilter::new(
                        "info,calib_targets_charuco=error,calib_targets_chessboard=error,\
                         rustdds=error,ros2_client=warn",
                    )
                }),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    // The offline commands have no signal handling of their own: Ctrl-C must not leave
    // their half-written outputs (`.NAME.partial-XXXXXX`) behind.
    let offline = match &cli.command {
        Command::Replay { .. }
        | Command::Export { .. }
        | Command::Detect { .. }
        | Command::Triangulate { .. } => true,
        Command::Calibrate(args) => !args.is_live(),
        _ => false,
    };
    if offline {
        ocellus_files::remove_partials_on_signals()
            .context("cannot install the signal handler for partial outputs")?;
    }
    match cli.command {
        Command::Vehicle { control, request } => {
            let reply = ocellus_engine::outputs::control::send(&control, &request.join(" "))
                .with_context(|| format!("control socket {}", control.display()))?;
            if !reply.starts_with("ok") {
                anyhow::bail!("{}", reply.trim_start_matches("error: "));
            }
            println!("{reply}");
            Ok(())
        }
        Command::Run {
            rig,
            seconds,
            summary,
            iox_prefix,
            record,
            record_frames,
            register,
            ui,
            takes,
            control,
        } => {
            let exe = std::env::current_exe().context("cannot find the ocellus executable")?;
            let mut status = report::StatusLine::stderr();
            let outcome = ocellus_engine::live::run(
                &ocellus_engine::live::RunOptions {
                    rig,
                    seconds,
                    summary,
                    iox_prefix,
                    record,
                    record_frames,
                    register,
                    exe,
                    control,
                    extra_outputs: ui_output(ui),
                    takes,
                },
                |line| status.show(line),
            )
            .context("ocellus run failed")?;
            drop(status);
            report::run(&outcome.summary)?;
            if let Some(why) = &outcome.summary.recording_incomplete {
                recording_incomplete(why);
            }
            match outcome.failure {
                Some(e) => Err(anyhow::Error::new(e).context("ocellus run failed")),
                None => Ok(()),
            }
        }
        Command::Demo {
            seconds,
            cameras,
            markers,
            summary,
            rig_dir,
            record,
            record_frames,
            no_servo,
            ui,
            takes,
            natnet,
            vrpn,
            ros2,
            mavlink_pose,
        } => {
            let exe = std::env::current_exe().context("cannot find the ocellus executable")?;
            let mut outputs = demo_outputs(natnet, vrpn, ros2);
            outputs.extend(ui_output(ui));
            let vehicles = mavlink_pose
                .map(|endpoint| ocellus_engine::rig::vehicles::VehicleSettings {
                    name: None,
                    body: "body".into(),
                    endpoint,
                    peer: None,
                    system_id: ocellus_control::mavlink_link::DEFAULT_SYSTEM_ID,
                    component_id: ocellus_control::mavlink_link::DEFAULT_COMPONENT_ID,
                    target_system: ocellus_control::mavlink_link::DEFAULT_TARGET_SYSTEM,
                    target_component: ocellus_control::mavlink_link::DEFAULT_TARGET_COMPONENT,
                    companion: false,
                    mode: ocellus_engine::rig::vehicles::VehicleMode::Pose,
                    pose: ocellus_engine::rig::vehicles::PoseSettings::default(),
                    offboard: Default::default(),
                })
                .into_iter()
                .collect();
            let mut status = report::StatusLine::stderr();
            let summary = ocellus_engine::demo::run::run(
                &ocellus_engine::demo::run::DemoOptions {
                    seconds,
                    cameras,
                    exe,
                    summary,
                    rig_dir,
                    record,
                    record_frames,
                    servo: !no_servo,
                    markers,
                    outputs,
                    vehicles,
                    takes,
                },
                |line| status.show(line),
            )
            .context("ocellus demo failed")?;
            drop(status);
            report::demo(&summary)?;
            if let Some(why) = &summary.recording_incomplete {
                recording_incomplete(why);
            }
            Ok(())
        }
        Command::Servo {
            servo:
                ServoCommand::Cartesian {
                    mode,
                    target,
                    seconds,
                    cameras,
                    camera_rate_hz,
                    registration_error_deg,
                    registration_error_mm,
                    registration_points,
                    settle_window_s,
                    settle_band_mm,
                    kill_cameras_at_s,
                    summary,
                    plots,
                    rig_dir,
                    save_registration,
                },
        } => {
            let mode = ocellus_engine::rig::servo::Mode::from(mode);
            let target = ocellus_engine::servo::cartesian::TargetKind::from(target);
            let exe = std::env::current_exe().context("cannot find the ocellus executable")?;
            let mut opts =
                ocellus_engine::servo::cartesian::CartesianOptions::new(mode, target, exe);
            opts.save_registration = save_registration;
            opts.seconds = seconds;
            opts.cameras = cameras;
            opts.camera_rate_hz = camera_rate_hz;
            opts.registration_error_deg = registration_error_deg;
            opts.registration_error_mm = registration_error_mm;
            opts.registration_points = registration_points;
            opts.settle_window_s = settle_window_s;
            opts.settle_band_mm = settle_band_mm;
            opts.kill_cameras_at_s = kill_cameras_at_s;
            opts.summary = summary;
            opts.plots = plots;
            opts.rig_dir = rig_dir;
            let s = ocellus_engine::servo::cartesian::run_cartesian(&opts)
                .context("ocellus servo cartesian failed")?;
            let settling = s
                .settling_time_s
                .map_or_else(|| "never".to_owned(), |t| format!("{t:.2} s"));
            println!(
                "servo cartesian: {} loop, {} target, {} s, {} cameras at {} Hz",
                mode.name(),
                target.name(),
                s.seconds,
                s.cameras,
                s.camera_rate_hz
            );
            println!(
                "  registration: {} points, residual {:.3} mm RMS; in use: {:.2}° / {:.2} mm off \
                 at the workspace centre (applied {}° / {} mm)",
                s.registration.points,
                s.registration_residual_mm,
                s.registration.used_rotation_error_deg,
                s.registration.used_error_at_centre_mm,
                s.registration.applied_rotation_deg,
                s.registration.applied_translation_mm
            );
            println!(
                "  tracking (truth, after {} s): RMS {:.3} mm, max {:.3} mm; steady state \
                 {:.3} mm; settling ({} mm) {settling}",
                s.settle_window_s,
                s.rms_tracking_error_mm,
                s.max_tracking_error_mm,
                s.steady_state_error_mm,
                s.settle_band_mm
            );
            println!(
                "  vision-measured error: RMS {:.3} mm, p95 {:.3} mm",
                s.vision_error_mm.rms_mm, s.vision_error_mm.p95_mm
            );
            println!(
                "  loop {:.2} Hz, jitter p99 {:.0} µs; exposure → command p50 {:.1} ms p99 \
                 {:.1} ms; safety events {} ({} hold ticks, {} speed-limited, {} \
                 workspace-limited)",
                s.loop_hz,
                s.loop_jitter_us_p99,
                s.latency_exposure_to_command_us.p50 / 1e3,
                s.latency_exposure_to_command_us.p99 / 1e3,
                s.safety_events,
                s.safety.hold_ticks,
                s.safety.speed_limited,
                s.safety.workspace_limited
            );
            Ok(())
        }
        Command::Servo {
            servo:
                ServoCommand::Quadrotor {
                    cameras,
                    vehicles,
                    seconds,
                    camera_rate_hz,
                    gust,
                    gust_at_s,
                    waypoints,
                    kill_camera_at_s,
                    lose_cameras_at_s,
                    land_after_s,
                    summary,
                    plots,
                    rig_dir,
                },
        } => {
            let exe = std::env::current_exe().context("cannot find the ocellus executable")?;
            let mut opts = ocellus_engine::servo::quadrotor::experiment::QuadrotorOptions::new(exe);
            opts.cameras = cameras;
            opts.vehicles = vehicles;
            opts.seconds = seconds;
            opts.camera_rate_hz = camera_rate_hz;
            opts.gust_n = gust;
            opts.gust_at_s = gust_at_s;
            opts.waypoints = waypoints;
            opts.kill_camera_at_s = kill_camera_at_s;
            opts.lose_cameras_at_s = lose_cameras_at_s;
            opts.land_after_s = land_after_s;
            opts.summary = summary;
            opts.plots = plots;
            opts.rig_dir = rig_dir;
            let s = ocellus_engine::servo::quadrotor::experiment::run_quadrotor(&opts)
                .context("ocellus servo quadrotor failed")?;
            print_quadrotor_summary(&s);
            Ok(())
        }
        Command::Replay {
            recording,
            out,
            bodies,
            summary,
            unit,
        } => {
            let job = ocellus_engine::recorder::commands::ReplayJob {
                recording,
                out,
                bodies,
                summary,
                unit,
            };
            let s = ocellus_engine::recorder::commands::replay(&job)
                .context("ocellus replay failed")?;
            eline!(
                "{}: replayed {} frame sets ({:.1} s recorded) in {:.3} s, {:.0}x real time; \
                 {} differ from the live run (max {:.3e} mm); {}",
                job.recording.display(),
                s.sets,
                s.recorded_seconds,
                s.replay_seconds,
                s.speed_vs_real_time,
                s.differing_sets,
                s.max_position_diff_mm,
                s.tail
            );
            Ok(())
        }
        Command::Export {
            recording,
            format,
            out,
            bodies,
            unit,
        } => {
            let job = ocellus_engine::recorder::commands::ExportJob {
                recording,
                format,
                out,
                bodies,
                unit,
            };
            let r = ocellus_engine::recorder::commands::export(&job)
                .context("ocellus export failed")?;
            eline!(
                "{}: {} frame sets → {} ({} frames, {} points; {})",
                job.recording.display(),
                r.sets,
                job.out.display(),
                r.frames,
                r.points,
                r.tail
            );
            Ok(())
        }
        Command::Sim {
            rig,
            iox_prefix,
            seconds,
            remove_if_orphaned,
        } => {
            let parent = std::os::unix::process::parent_id();
            // Whatever ends the sim (the launcher's death sends it SIGTERM), an orphaned
            // launcher's directory goes with it.
            let _cleanup = remove_if_orphaned.map(|dir| OrphanDir { dir, parent });
            let opts = ocellus_engine::sim::world::SimOptions {
                rig,
                iox_prefix,
                seconds,
            };
            let stats = ocellus_engine::sim::world::run(&opts)
                .with_context(|| format!("ocellus sim --rig {} failed", opts.rig.display()))?;
            let w = stats.world;
            eline!(
                "sim world: {} steps, {} commands ({} refused), {} late steps",
                w.steps,
                w.commands,
                w.rejected_commands,
                w.late_steps
            );
            for (entity, a) in &stats.autopilots {
                eline!(
                    "sim autopilot of entity {entity}: commands {} accepted, {} refused; \
                     set-points {} ({} flown, {} refused); vision {} fused, {} refused, {} resets; \
                     {} offboard losses; {} foreign messages; estimate error {:.2} mm RMS, {:.2} mm max ({} samples)",
                    a.commands_accepted,
                    a.commands_refused,
                    a.setpoints,
                    a.setpoints_flown,
                    a.setpoints_refused,
                    a.vision_fused,
                    a.vision_refused,
                    a.vision_resets,
                    a.offboard_losses,
                    a.foreign_messages,
                    a.estimate_rms_mm,
                    a.estimate_max_mm,
                    a.estimate_samples
                );
            }
            Ok(())
        }
        Command::Capture {
            rig,
            camera,
            record,
            record_pool,
            iox_prefix,
            frames,
        } => {
            let opts = capture_process::CaptureOptions {
                rig,
                camera,
                record,
                record_pool_frames: record_pool,
                iox_prefix,
                max_frames: frames,
            };
            let report = capture_process::run(&opts).with_context(|| {
                format!(
                    "ocellus capture --rig {} --camera {} failed",
                    opts.rig.display(),
                    opts.camera
                )
            })?;
            eline!(
                "camera {}: {} frames published, {} skipped by the source, \
                 exposure→publish p50 {:.0} µs p99 {:.0} µs max {:.0} µs ({:?})",
                opts.camera,
                report.frames,
                report.skipped,
                report.latency_ns.value_at_quantile(0.5) as f64 / 1e3,
                report.latency_ns.value_at_quantile(0.99) as f64 / 1e3,
                report.latency_ns.max() as f64 / 1e3,
                report.end
            );
            if let Some(s) = &report.source {
                eline!("camera {}: {s}", opts.camera);
            }
            if let (Some(r), Some(path)) = (&report.recording, &opts.record) {
                let (p50, p99) = report.record_call_ns.as_ref().map_or((0, 0), |h| {
                    (h.value_at_quantile(0.5), h.value_at_quantile(0.99))
                });
                eline!(
                    "camera {}: recorded {} frames to {} ({} dropped because the disk fell \
                     behind, {} after a write error, {} of the wrong size); hand-off to the \
                     recorder p50 {:.1} µs p99 {:.1} µs",
                    opts.camera,
                    r.written,
                    path.display(),
                    r.dropped_queue_full,
                    r.dropped_writer_stopped,
                    r.dropped_wrong_size,
                    p50 as f64 / 1e3,
                    p99 as f64 / 1e3
                );
                if let Some(e) = &r.error {
                    recording_incomplete(&format!(
                        "camera {}: frames after the first {} not recorded: {e}",
                        opts.camera, r.written
                    ));
                }
            }
            Ok(())
        }
        Command::Cameras { write_rig, names } => cameras(write_rig.as_deref(), &names),
        Command::Realtime { rig } => {
            let rig = ocellus_engine::rig::Rig::load(&rig)?;
            let outcomes = ocellus_engine::realtime::check(&rig.file().realtime);
            for o in &outcomes {
                println!("{o}");
            }
            let refused = outcomes.iter().filter(|o| !o.applied).count();
            if refused > 0 {
                anyhow::bail!(
                    "{refused} of {} [realtime] settings of {} refused on this machine",
                    outcomes.len(),
                    rig.path().display()
                );
            }
            Ok(())
        }
        Command::Mask {
            rig,
            seconds,
            min_share,
            margin_px,
            dry_run,
            summary,
            iox_prefix,
        } => {
            let exe = std::env::current_exe().context("cannot find the ocellus executable")?;
            let r = ocellus_engine::mask::run(&ocellus_engine::mask::MaskOptions {
                rig,
                seconds,
                min_share,
                margin_px,
                dry_run,
                iox_prefix,
                exe,
            })
            .context("ocellus mask failed")?;
            println!(
                "{:<12} {:>7} {:>14} {:>13} {:>7}  new masks",
                "camera", "sweeps", "blobs/sweep", "after masks", "static"
            );
            for c in &r.cameras {
                let new: Vec<String> = c
                    .static_blobs
                    .iter()
                    .map(|b| {
                        format!(
                            "{:?} at ({:.1}, {:.1}) in {:.0} %",
                            b.rect,
                            b.x,
                            b.y,
                            100.0 * b.share
                        )
                    })
                    .collect();
                println!(
                    "{:<12} {:>7} {:>14.2} {:>13.2} {:>7}  {}",
                    c.camera,
                    c.sweeps,
                    c.detections_per_sweep,
                    c.detections_per_sweep_after,
                    c.static_blobs.len(),
                    if new.is_empty() {
                        "-".to_owned()
                    } else {
                        new.join("; ")
                    }
                );
            }
            let found: usize = r.cameras.iter().map(|c| c.static_blobs.len()).sum();
            if r.written {
                println!("{found} masks added to {}", r.rig.display());
            } else if found > 0 {
                println!("--dry-run: {} is unchanged", r.rig.display());
            } else {
                println!("nothing stands still: {} is unchanged", r.rig.display());
            }
            if let Some(path) = summary {
                r.write_json(&path).context("cannot write the report")?;
            }
            Ok(())
        }
        Command::Detect {
            image,
            mode,
            threshold,
            min_area,
            min_roundness,
            out,
        } => {
            let mode = match mode.as_str() {
                "red" => detect_image::DetectMode::Red,
                "white" => detect_image::DetectMode::White,
                _ => detect_image::DetectMode::Bright,
            };
            let job = detect_image::DetectJob {
                image,
                mode,
                threshold,
                min_area,
                min_roundness,
                out,
            };
            let r = detect_image::run(&job).context("ocellus detect failed")?;
            eline!(
                "{}: {}x{}, {} detections written to {} ({} blobs rejected by the filters, {} over capacity)",
                job.image.display(),
                r.width,
                r.height,
                r.detections,
                job.out.display(),
                r.rejected,
                r.overflow
            );
            Ok(())
        }
        Command::Bench {
            bench:
                BenchCommand::Ipc {
                    width,
                    height,
                    channels,
                    frames,
                    warmup,
                    rate,
                    throughput_frames,
                    receive,
                    json,
                },
        } => {
            let mut opts = bench_ipc::IpcBenchOptions::new(width, height, channels);
            opts.frames = frames;
            opts.warmup = warmup;
            opts.rate_hz = rate;
            opts.throughput_frames = throughput_frames;
            opts.receive = receive;
            opts.peer = bench_ipc::PeerLauncher::Process {
                program: std::env::current_exe().context("locating the ocellus executable")?,
                args: vec!["bench".into(), "ipc-peer".into()],
            };
            let report = bench_ipc::run(&opts).context("ocellus bench ipc failed")?;
            if json {
                println!("{}", report.to_json());
            } else {
                println!(
                    "{width}x{height}x{channels}, {frames} frames at {rate} Hz, receiver {}",
                    receive.name()
                );
                println!("{}", report.table());
            }
            Ok(())
        }
        Command::Bench {
            bench:
                BenchCommand::Fusion {
                    cameras,
                    markers,
                    occlusion,
                    false_detections,
                    noise_px,
                    frames,
                    seed,
                    tracked,
                    swarm,
                    json,
                    write_observations,
                },
        } => {
            use ocellus_engine::bench::fusion;
            let cfg = fusion::FusionBenchConfig {
                sizes: cameras
                    .iter()
                    .flat_map(|&c| markers.iter().map(move |&m| (c, m)))
                    .collect(),
                occlusion,
                false_per_camera: false_detections,
                noise_px,
                frames,
                seed,
                tracked: tracked || swarm,
                swarm,
                ..fusion::FusionBenchConfig::default()
            };
            if let Some(dir) = write_observations {
                let (dirs, volume) = fusion::write_observations(&cfg, &dir)
                    .context("ocellus bench fusion --write-observations failed")?;
                for d in dirs {
                    println!(
                        "ocellus triangulate --calibration {0}/calibration.toml --points \
                         {0}/observations.csv --out {0}/points.csv --volume={volume}",
                        d.display()
                    );
                }
                return Ok(());
            }
            let report = fusion::run(&cfg).context("ocellus bench fusion failed")?;
            let rows = std::iter::once(&report.reference).chain(&report.sizes);
            if json {
                for r in rows {
                    println!("{}", r.to_json());
                }
            } else {
                println!(
                    "correspondence alone, {frames} frames per size, occlusion {occlusion}, \
                     {false_detections} false detections per camera, noise {noise_px} px; \
                     ratio: cost per observation over the first row's (same run)"
                );
                println!(
                    "{:>4} {:>5} {:>7} {:>9} {:>9} {:>9} {:>8} {:>6} {:>7} {:>8} {:>7}",
                    "cams",
                    "marks",
                    "obs/fr",
                    "p50 µs",
                    "p99 µs",
                    "max µs",
                    "ns/obs",
                    "ratio",
                    "recall",
                    "2-ray",
                    "ghosts"
                );

                for r in rows {
                    println!(
                        "{:>4} {:>5} {:>7.1} {:>9.1} {:>9.1} {:>9.1} {:>8.1} {:>6.2} {:>7.4} {:>8} {:>7.4}",
                        r.cameras,
                        r.markers,
                        r.observations_per_frame,
                        r.p50_us,
                        r.p99_us,
                        r.max_us,
                        r.per_observation_ns,
                        r.per_observation_ratio,
                        r.recall,
                        if r.occluded_two_view == 0 {
                            "-".to_owned()
                        } else {
                            format!("{:.3}", r.occluded_two_view_recall)
                        },
                        r.ghost_rate
                    );
                    if let (Some(sw), Some(tr)) = (r.id_switches, r.track_recall) {
                        println!("{:>10} tracked: {sw} ID switches, track recall {tr:.4}", "");
                    }
                }
            }
            Ok(())
        }
        Command::Bench {
            bench:
                BenchCommand::Latency {
                    seconds,
                    cameras,
                    readout_us,
                    rig_dir,
                    full_sweep_every,
                    rig,
                    led,
                    led_pixel,
                    led_position,
                    json,
                },
        } => {
            use ocellus_engine::bench::latency::Light;
            let light = match led {
                Some(spec) => {
                    let (port, line) = ocellus_engine::bench::serial_led::parse_spec(&spec)
                        .map_err(|e| anyhow::anyhow!("--led {e}"))?;
                    Light::Serial { port, line }
                }
                None => Light::Sim,
            };
            let led_pixels = led_pixel
                .iter()
                .map(|s| parse_led_pixel(s))
                .collect::<anyhow::Result<Vec<_>>>()?;
            let led_position_m = match led_position.as_deref() {
                Some(&[x, y, z]) if [x, y, z].iter().all(|v| v.is_finite()) => Some([x, y, z]),
                Some(v) => anyhow::bail!("--led-position {v:?}: three finite numbers X,Y,Z"),
                None => None,
            };
            let opts = ocellus_engine::bench::latency::LatencyBenchOptions {
                seconds,
                rig,
                light,
                led_pixels,
                led_position_m,
                cameras,
                readout_us,
                rig_dir,
                full_sweep_every,
                exe: std::env::current_exe().context("cannot find the ocellus executable")?,
            };
            let mut status = report::StatusLine::stderr();
            let r = ocellus_engine::bench::latency::run(&opts, |l| status.show(l))
                .context("ocellus bench latency failed")?;
            drop(status);
            if json {
                println!("{}", r.to_json());
            } else {
                report::latency_bench(&r)?;
            }
            Ok(())
        }
        Command::Bench {
            bench: BenchCommand::IpcPeer { args },
        } => {
            let opts = bench_ipc::PeerOptions::from_args(args).context("ocellus bench ipc-peer")?;
            bench_ipc::run_peer(&opts, &mut std::io::stdout().lock())
                .context("ocellus bench ipc-peer failed")?;
            Ok(())
        }
        Command::Calibrate(args) => calibrate::run(args).context("ocellus calibrate failed"),
        Command::Triangulate {
            calibration,
            points,
            out,
            refine,
            max_error_px,
            epipolar_gate_px,
            volume,
        } => {
            let job = TriangulateJob {
                calibration,
                points,
                out,
                refine,
                max_error_px,
                epipolar_gate_px,
                volume,
            };
            let report = offline_triangulate::run(&job).context("ocellus triangulate failed")?;
            eline!(
                "gates: reprojection {:.2} px, epipolar {:.2} px ({})",
                report.max_error_px,
                report.epipolar_gate_px,
                match (job.max_error_px, report.residual_px) {
                    (Some(_), _) => "as given".to_owned(),
                    (None, Some(r)) => format!("calibration residual {r:.3} px"),
                    (None, None) => "defaults: no residual recorded in the calibration".to_owned(),
                }
            );
            eline!(
                "{} observations in {} frames → {} points written to {} ({} observations unmatched)",
                report.observations,
                report.frames,
                report.points,
                job.out.display(),
                report.unmatched
            );
            Ok(())
        }
    }
}

fn print_quadrotor_summary(s: &ocellus_engine::servo::quadrotor::experiment::QuadrotorSummary) {
    println!(
        "servo quadrotor: {} vehicle(s), {} cameras at {} Hz, {} s; loop {:.2} Hz, \
         jitter p99 {:.0} µs, {} skipped; age bound {:.0} ms",
        s.vehicles.len(),
        s.cameras,
        s.camera_rate_hz,
        s.seconds,
        s.loop_hz,
        s.loop_jitter_us_p99,
        s.loop_skipped,
        s.max_age_ms
    );
    let opt =
        |v: Option<f64>, unit: &str| v.map_or_else(|| "-".to_owned(), |v| format!("{v:.2} {unit}"));
    for v in &s.vehicles {
        println!(
            "  vehicle {} ({}): hover RMS {:.2} mm (x {:.2} y {:.2} z {:.2}; max {:.1} mm; \
             vision sees {:.2} mm; estimate error {:.2} mm RMS) over {} ticks",
            v.vehicle,
            v.gains,
            v.hover_rms_mm,
            v.hover_rms_xyz_mm[0],
            v.hover_rms_xyz_mm[1],
            v.hover_rms_xyz_mm[2],
            v.hover_max_mm,
            v.vision_hover_rms_mm,
            v.estimate_error_rms_mm,
            v.hover_samples
        );
        println!(
            "    gust: recovery {}, peak {}; tour RMS {}; exposure → command p50 {:.1} ms \
             p99 {:.1} ms",
            opt(v.gust_recovery_s, "s"),
            opt(v.gust_peak_mm, "mm"),
            opt(v.tour_rms_mm, "mm"),
            v.latency_exposure_to_command_us.p50 / 1e3,
            v.latency_exposure_to_command_us.p99 / 1e3
        );
        if let Some(k) = &v.kill_camera {
            println!(
                "    camera 0 killed at {:.1} s: error RMS {:.2} mm before, {:.2} mm after \
                 (max {:.1} mm, {} ticks without a fresh command)",
                k.at_s, k.rms_before_mm, k.rms_after_mm, k.max_after_mm, k.uncommanded_ticks_after
            );
        }
        println!(
            "    safety events {} (safe entries {}, landings {}, limited {}, autopilot \
             failsafes {}); landing released at {}; landed {} ({} touchdowns, {:.2} m/s)",
            v.safety_events,
            v.safety.safe_entries,
            v.safety.landings,
            v.safety.commands_limited,
            v.safety.autopilot_failsafes,
            opt(v.released_at_s, "s"),
            v.landed,
            v.touchdowns,
            v.touchdown_speed_m_s
        );
    }
}

/// The output of `--ui [ADDR:PORT]`.
fn ui_output(
    ui: Option<std::net::SocketAddr>,
) -> Vec<ocellus_engine::rig::outputs::OutputSettings> {
    use ocellus_engine::rig::outputs::OutputSettings;
    ui.and_then(|addr| match OutputSettings::default_of("ui") {
        Some(OutputSettings::Ui(mut s)) => {
            s.address = addr.ip();
            s.port = addr.port();
            Some(OutputSettings::Ui(s))
        }
        _ => None,
    })
    .into_iter()
    .collect()
}

/// The outputs of `demo --natnet/--vrpn/--ros2`: each kind's defaults at the given
/// address (docs/OUTPUTS.md).
fn demo_outputs(
    natnet: Option<std::net::SocketAddr>,
    vrpn: Option<std::net::SocketAddr>,
    ros2: Option<u16>,
) -> Vec<ocellus_engine::rig::outputs::OutputSettings> {
    use ocellus_engine::rig::outputs::OutputSettings;
    let mut outputs = Vec::new();
    if let Some(addr) = natnet
        && let Some(OutputSettings::Natnet(mut s)) = OutputSettings::default_of("natnet")
    {
        s.address = addr.ip();
        s.command_port = addr.port();
        s.data_port = addr.port().wrapping_add(1).max(1);
        outputs.push(OutputSettings::Natnet(s));
    }
    if let Some(addr) = vrpn
        && let Some(OutputSettings::Vrpn(mut s)) = OutputSettings::default_of("vrpn")
    {
        s.address = addr.ip();
        s.port = addr.port();
        outputs.push(OutputSettings::Vrpn(s));
    }
    if let Some(domain) = ros2
        && let Some(OutputSettings::Ros2(mut s)) = OutputSettings::default_of("ros2")
    {
        s.domain_id = domain;
        outputs.push(OutputSettings::Ros2(s));
    }
    outputs
}

/// `ocellus cameras`: what this machine sees; with `write_rig`, a block per camera.
fn cameras(write_rig: Option<&std::path::Path>, names: &[String]) -> anyhow::Result<()> {
    // A closed pipe (`ocellus cameras | head`) ends the listing, not the process.
    macro_rules! outln {
        ($($t:tt)*) => {{
            use std::io::Write as _;
            let _ = writeln!(std::io::stdout(), $($t)*);
        }};
    }
    #[cfg_attr(
        not(any(feature = "v4l", feature = "genicam")),
        allow(unused_variables)
    )]
    let clean = |s: &str| -> String {
        s.chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() {
                    c.to_ascii_lowercase()
                } else {
                    '_'
                }
            })
            .collect()
    };
    // (default name, block) of every camera a block can be written for, in listed order.
    #[cfg_attr(not(any(feature = "v4l", feature = "genicam")), allow(unused_mut))]
    let mut blocks: Vec<(String, String)> = Vec::new();
    #[cfg(feature = "v4l")]
    {
        let v4l = ocellus_capture::v4l2::enumerate();
        outln!("V4L2: {} camera(s)", v4l.len());
        for c in v4l {
            match c {
                Ok(c) => {
                    outln!("{}", c.to_string().trim_end());
                    let name = format!(
                        "cam_{}",
                        clean(&c.path.file_name().unwrap_or_default().to_string_lossy())
                    );
                    match c.rig_block(&name) {
                        Some(b) => blocks.push((name, b)),
                        None => outln!("    (no format Ocellus reads: no rig block)"),
                    }
                }
                Err(e) => outln!("  {e}"),
            }
        }
    }
    #[cfg(not(feature = "v4l"))]
    outln!("V4L2: not in this build (`--features v4l`, needs libclang-dev)");
    #[cfg(feature = "genicam")]
    {
        let found = ocellus_capture::genicam::enumerate::enumerate();
        outln!("GenICam: {} camera(s)", found.len());
        for c in &found {
            outln!("{}", c.to_string().trim_end());
            let name = format!("cam_{}", clean(&c.serial));
            blocks.push((name.clone(), c.rig_block(&name)));
        }
    }
    #[cfg(not(feature = "genicam"))]
    outln!(
        "GenICam: not in this build (`--features genicam`, needs libaravis-dev and \
         libusb-1.0-0-dev)"
    );
    let Some(path) = write_rig else {
        return Ok(());
    };
    if blocks.is_empty() {
        anyhow::bail!("no camera to write: nothing written to {}", path.display());
    }
    if !names.is_empty() && names.len() != blocks.len() {
        anyhow::bail!(
            "--names gives {} name(s) for {} camera(s)",
            names.len(),
            blocks.len()
        );
    }
    let original = ocellus_files::read_bounded(path, ocellus_files::MAX_CONFIG_BYTES)
        .with_context(|| format!("{}", path.display()))?;
    let mut text = original.clone();
    if !text.ends_with('\n') {
        text.push('\n');
    }
    for (i, (default, block)) in blocks.iter().enumerate() {
        text.push('\n');
        match names.get(i) {
            Some(n) => text.push_str(&block.replacen(
                &format!("name = \"{default}\""),
                &format!("name = \"{}\"", n.replace('"', "")),
                1,
            )),
            None => text.push_str(block),
        }
    }
    ocellus_engine::rig::edit::replace(path, &original, &text)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    outln!(
        "wrote {} camera block(s) to {}",
        blocks.len(),
        path.display()
    );
    Ok(())
}

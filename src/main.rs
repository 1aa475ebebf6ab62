//! The `ocellus` binary: one executable for every subcommand; child processes are the
//! same executable.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use engine::offline_triangulate::{self, TriangulateJob};
use engine::{bench_ipc, capture_process, detect_image};
use nalgebra::Point3;
use triangulate::correspondence::TrackingVolume;

/// Ocellus: real-time multi-camera 3-D tracking.
#[derive(Debug, Parser)]
#[command(name = "ocellus", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// The embedded default: synthetic four-camera rig, one capture process per camera,
    /// fusion and tracking, then rates, latency and accuracy against ground truth.
    Demo {
        /// Seconds of tracking.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Number of cameras (2–4).
        #[arg(long, default_value_t = 4)]
        cameras: usize,
        /// Write the summary as JSON to this file.
        #[arg(long)]
        summary: Option<PathBuf>,
        /// Write the generated rig (calibration.toml, rig.toml) here and keep it.
        #[arg(long)]
        rig_dir: Option<PathBuf>,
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
        #[arg(long)]
        seconds: Option<f64>,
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
    Calibrate(engine::calibrate_cli::CalibrateArgs),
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
        /// Largest per-view reprojection error a point may keep, pixels.
        #[arg(long, default_value_t = 2.0)]
        max_error_px: f64,
        /// Tracking volume `xmin,ymin,zmin,xmax,ymax,zmax` (calibration units); points
        /// outside are dropped as ghosts.
        #[arg(long, value_parser = parse_volume)]
        volume: Option<TrackingVolume>,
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
        /// How the receiver waits: block (event listener / blocking read) or spin.
        #[arg(long, default_value = "block")]
        receive: engine::bench_ipc::ReceiveMode,
        /// Print `{"iceoryx2": {...}, "uds": {...}}` instead of a table.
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
    Ok(TrackingVolume {
        min: Point3::new(v[0], v[1], v[2]),
        max: Point3::new(v[3], v[4], v[5]),
    })
}

fn main() -> Result<()> {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .with_writer(std::io::stderr)
        .init();
    let cli = Cli::parse();
    match cli.command {
        Command::Demo {
            seconds,
            cameras,
            summary,
            rig_dir,
        } => {
            let exe = std::env::current_exe().context("cannot find the ocellus executable")?;
            engine::demo::run::run(&engine::demo::run::DemoOptions {
                seconds,
                cameras,
                exe,
                summary,
                rig_dir,
            })
            .context("ocellus demo failed")?;
            Ok(())
        }
        Command::Sim {
            rig,
            iox_prefix,
            seconds,
        } => {
            let opts = engine::sim::world::SimOptions {
                rig,
                iox_prefix,
                seconds,
            };
            let stats = engine::sim::world::run(&opts)
                .with_context(|| format!("ocellus sim --rig {} failed", opts.rig.display()))?;
            eprintln!(
                "sim world: {} steps, {} commands ({} refused), {} late steps",
                stats.steps, stats.commands, stats.rejected_commands, stats.late_steps
            );
            Ok(())
        }
        Command::Capture {
            rig,
            camera,
            record,
            iox_prefix,
            frames,
        } => {
            let opts = capture_process::CaptureOptions {
                rig,
                camera,
                record,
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
            eprintln!(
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
            eprintln!(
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
                for (name, r) in [("iceoryx2", report.iceoryx2), ("uds", report.uds)] {
                    println!(
                        "{name:>9}: p50 {:8.1} us  p99 {:8.1} us  p99.9 {:8.1} us  max {:8.1} us  \
                         {:8.0} frames/s  (dropped {} paced, {} unpaced; p99 sender late {:.1} us, \
                         p99 publish→receive {:.1} us)",
                        r.p50_us,
                        r.p99_us,
                        r.p999_us,
                        r.max_us,
                        r.frames_per_s,
                        r.dropped,
                        r.throughput_dropped,
                        r.send_late_p99_us,
                        r.from_publish_p99_us
                    );
                }
                println!("uds p99 / iceoryx2 p99 = {:.1}x", report.p99_ratio());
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
        Command::Calibrate(args) => {
            engine::calibrate_cli::run(&args).context("ocellus calibrate failed")
        }
        Command::Triangulate {
            calibration,
            points,
            out,
            refine,
            max_error_px,
            volume,
        } => {
            let job = TriangulateJob {
                calibration,
                points,
                out,
                refine,
                max_error_px,
                volume,
            };
            let report = offline_triangulate::run(&job).context("ocellus triangulate failed")?;
            eprintln!(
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

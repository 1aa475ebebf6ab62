//! The `ocellus` binary: one executable for every subcommand; child processes are the
//! same executable.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use engine::capture_process;
use engine::offline_triangulate::{self, TriangulateJob};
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

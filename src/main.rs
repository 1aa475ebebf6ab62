//! The `ocellus` binary: one executable for every subcommand; child processes are the
//! same executable.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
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
    /// The embedded default: synthetic rig, capture processes, fusion, report.
    Demo,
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
        Command::Demo => {
            eprintln!(
                "ocellus demo: not yet — the live pipeline lands with the fusion issue; \
                 try `ocellus triangulate --help` for the offline tool"
            );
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

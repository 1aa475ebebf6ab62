//! `ocellus calibrate world`: puts the world origin and axes where the user wants them and
//! re-expresses every camera's extrinsics in that frame
//! ([`ocellus_triangulate::calibrate::apply_world_transform`]).
//!
//! - **L-frame** (default): a recording of the three markers of an L-frame lying still on
//!   the floor. Per frame the markers are matched across cameras and triangulated
//!   ([`ocellus_triangulate::correspondence::Matcher`]); frames with exactly three points are
//!   kept, their markers labelled by proximity to the first such frame, and the median of
//!   each marker over the frames goes to [`ocellus_triangulate::calibrate::l_frame`] (corner = the
//!   origin, long leg = +X, short leg = +Y, +Z up).
//! - **floor**: a recording of one marker put down at several places on the floor (at
//!   least three, spread out; every triangulated point of every frame is a floor point)
//!   plus `--origin`, a recording of one marker lying at the origin, and optionally
//!   `--x-towards`, one marker on the +X axis
//!   ([`ocellus_triangulate::calibrate::floor_frame`]).
//!
//! The transform and its inputs go into `[metadata.world]`.

use std::path::{Path, PathBuf};

use nalgebra::Point3;
use ocellus_triangulate::calibrate::world_frame::{
    LFrameOptions, WorldTransform, apply_world_transform, floor_frame, l_frame,
};
use ocellus_triangulate::calibration_file::Calibration;
use ocellus_triangulate::correspondence::{CorrespondenceOptions, MatchedPoint, Matcher};
use toml::{Table, Value};

use super::WORLD_KEY;
use super::error::CalibrateError;
use super::recording::open_recording;
use crate::observations::ObservationFrame;

/// How the world frame is defined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum WorldMethod {
    /// Three markers of an L-frame on the floor: corner = origin, long leg = +X.
    LFrame,
    /// Floor points, an origin marker and optionally a +X marker.
    Floor,
}

/// Arguments of `ocellus calibrate world`.
#[derive(Debug, Clone, clap::Args)]
pub struct WorldArgs {
    /// The calibration to move into the world frame (e.g. the output of `calibrate wand`).
    #[arg(long)]
    pub calibration: PathBuf,
    /// The L-frame recording, or for `--method floor` the floor-points recording
    /// (`frame,camera,x,y` CSV).
    #[arg(long)]
    pub recording: PathBuf,
    /// How the world frame is defined.
    #[arg(long, value_enum, default_value_t = WorldMethod::LFrame)]
    pub method: WorldMethod,
    /// Floor method: a recording of one marker lying at the world origin.
    #[arg(long)]
    pub origin: Option<PathBuf>,
    /// Floor method: a recording of one marker on the +X axis (default: the old +X
    /// projected onto the floor).
    #[arg(long)]
    pub x_towards: Option<PathBuf>,
    /// L-frame method: the known leg lengths `LONG,SHORT` (corner to marker centres);
    /// when given, the calibration is rescaled so the measured legs match.
    #[arg(long, value_parser = parse_legs)]
    pub leg_lengths: Option<(f64, f64)>,
    /// Where to write the calibration (may be the same file as --calibration).
    #[arg(long)]
    pub out: PathBuf,
}

fn parse_legs(s: &str) -> Result<(f64, f64), String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>())
        .collect::<Result<_, _>>()
        .map_err(|_| format!("`{s}`: expected two numbers LONG,SHORT"))?;
    match v[..] {
        [a, b] => Ok((a, b)),
        _ => Err(format!("`{s}`: expected two numbers LONG,SHORT")),
    }
}

/// Every triangulated point of every frame of `path`, grouped by frame.
fn triangulate_recording(
    calib: &Calibration,
    calib_path: &Path,
    path: &Path,
) -> Result<Vec<Vec<Point3<f64>>>, CalibrateError> {
    let names: Vec<&str> = calib.cameras.iter().map(|c| c.name()).collect();
    let mut rec = open_recording(path, calib_path, &names)?;
    let mut matcher =
        Matcher::new(&calib.cameras, CorrespondenceOptions::default()).map_err(|e| {
            CalibrateError::WorldInput {
                path: calib_path.to_owned(),
                reason: e.to_string(),
            }
        })?;
    let mut frame = ObservationFrame::new(names.len());
    let mut out: Vec<MatchedPoint> = Vec::new();
    let mut frames = Vec::new();
    while rec.next_frame(&mut frame)? {
        matcher
            .solve(&frame.per_camera, &mut out)
            .map_err(|e| CalibrateError::WorldInput {
                path: path.to_owned(),
                reason: format!("frame {} (line {}): {e}", frame.frame, frame.last_line),
            })?;
        frames.push(out.iter().map(|m| m.triangulation.point).collect());
    }
    if frames.is_empty() {
        return Err(CalibrateError::EmptyRecording {
            path: path.to_owned(),
        });
    }
    Ok(frames)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

fn median_point(points: &[Point3<f64>]) -> Point3<f64> {
    let c = |k: usize| median(&mut points.iter().map(|p| p[k]).collect::<Vec<_>>());
    Point3::new(c(0), c(1), c(2))
}

/// The L-frame's three markers: median over the frames that show exactly three points,
/// labelled by proximity to the first such frame. Returns the markers and frames used.
pub fn l_frame_markers(frames: &[Vec<Point3<f64>>]) -> Option<([Point3<f64>; 3], usize)> {
    let three: Vec<&Vec<Point3<f64>>> = frames.iter().filter(|f| f.len() == 3).collect();
    let reference = three.first()?;
    let mut per_marker: [Vec<Point3<f64>>; 3] = Default::default();
    for f in &three {
        let mut used = [false; 3];
        for (m, r) in reference.iter().enumerate() {
            let best = (0..3)
                .filter(|&k| !used[k])
                .min_by(|&a, &b| (f[a] - r).norm().total_cmp(&(f[b] - r).norm()))?;
            used[best] = true;
            per_marker[m].push(f[best]);
        }
    }
    Some((
        [
            median_point(&per_marker[0]),
            median_point(&per_marker[1]),
            median_point(&per_marker[2]),
        ],
        three.len(),
    ))
}

fn point_value(p: &Point3<f64>) -> Value {
    Value::Array(vec![
        Value::Float(p.x),
        Value::Float(p.y),
        Value::Float(p.z),
    ])
}

fn single_marker(
    calib: &Calibration,
    calib_path: &Path,
    path: &Path,
    what: &str,
) -> Result<Point3<f64>, CalibrateError> {
    let frames = triangulate_recording(calib, calib_path, path)?;
    let pts: Vec<Point3<f64>> = frames
        .iter()
        .filter(|f| f.len() == 1)
        .map(|f| f[0])
        .collect();
    if pts.is_empty() {
        return Err(CalibrateError::WorldInput {
            path: path.to_owned(),
            reason: format!(
                "no frame shows exactly one marker; record only the {what} marker, seen by \
                 at least two cameras"
            ),
        });
    }
    Ok(median_point(&pts))
}

/// `ocellus calibrate world`.
pub fn run(args: &WorldArgs) -> Result<(), CalibrateError> {
    let calib = Calibration::load(&args.calibration)?;
    let centres: Vec<Point3<f64>> = calib.cameras.iter().map(|c| c.centre_world()).collect();
    let frames = triangulate_recording(&calib, &args.calibration, &args.recording)?;
    let world_err = |source| CalibrateError::World {
        path: args.recording.clone(),
        source,
    };
    let mut meta = Table::new();
    let transform: WorldTransform = match args.method {
        WorldMethod::LFrame => {
            let Some((markers, used)) = l_frame_markers(&frames) else {
                return Err(CalibrateError::WorldInput {
                    path: args.recording.clone(),
                    reason: format!(
                        "none of the {} frames shows exactly three markers; record the \
                         L-frame alone, each marker seen by at least two cameras",
                        frames.len()
                    ),
                });
            };
            let opts = LFrameOptions {
                leg_lengths: args.leg_lengths,
                ..LFrameOptions::default()
            };
            let (t, report) = l_frame(&markers, &centres, &opts).map_err(world_err)?;
            println!(
                "L-frame from {used} of {} frames: corner angle {:.2}°, legs {:.4} and {:.4}",
                frames.len(),
                report.angle_deg,
                report.legs.0,
                report.legs.1
            );
            meta.insert("method".into(), Value::String("l-frame".into()));
            meta.insert("frames_used".into(), Value::Integer(used as i64));
            meta.insert("corner_angle_deg".into(), Value::Float(report.angle_deg));
            meta.insert(
                "legs".into(),
                Value::Array(vec![
                    Value::Float(report.legs.0),
                    Value::Float(report.legs.1),
                ]),
            );
            meta.insert(
                "markers_old".into(),
                Value::Array(markers.iter().map(point_value).collect()),
            );
            t
        }
        WorldMethod::Floor => {
            let Some(origin_path) = &args.origin else {
                return Err(CalibrateError::Argument {
                    flag: "origin",
                    value: String::new(),
                    reason: "--method floor needs --origin ORIGIN.csv (one marker at the \
                             world origin)"
                        .into(),
                });
            };
            let floor: Vec<Point3<f64>> = frames.into_iter().flatten().collect();
            let origin = single_marker(&calib, &args.calibration, origin_path, "origin")?;
            let x = match &args.x_towards {
                Some(p) => Some(single_marker(&calib, &args.calibration, p, "+X")?),
                None => None,
            };
            let t = floor_frame(&floor, &origin, x.as_ref(), &centres).map_err(world_err)?;
            println!("floor plane from {} points", floor.len());
            meta.insert("method".into(), Value::String("floor".into()));
            meta.insert("floor_points".into(), Value::Integer(floor.len() as i64));
            meta.insert("origin_old".into(), point_value(&origin));
            t
        }
    };
    let cameras = apply_world_transform(&calib.cameras, &transform).map_err(|source| {
        CalibrateError::Camera {
            camera: String::new(),
            source,
        }
    })?;
    let r = transform.r_new_old.scaled_axis();
    meta.insert(
        "rotation_new_old".into(),
        Value::Array(vec![
            Value::Float(r.x),
            Value::Float(r.y),
            Value::Float(r.z),
        ]),
    );
    meta.insert(
        "translation_new_old".into(),
        point_value(&Point3::from(transform.t_new_old)),
    );
    meta.insert("scale".into(), Value::Float(transform.scale));
    let mut out = Calibration {
        cameras,
        metadata: calib.metadata,
    };
    out.metadata.insert(WORLD_KEY.into(), Value::Table(meta));
    out.save(&args.out)?;
    for c in &out.cameras {
        let p = c.centre_world();
        println!(
            "  {}: centre ({:.4}, {:.4}, {:.4})",
            c.name(),
            p.x,
            p.y,
            p.z
        );
    }
    println!("wrote {}", args.out.display());
    Ok(())
}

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
//! The transform and its inputs go into `[metadata.world]`; [`run`] returns them, with
//! the cameras' new centres, as a [`WorldOutcome`].

use std::path::{Path, PathBuf};

use nalgebra::Point3;
use ocellus_triangulate::calibrate::world_frame::{
    LFrameOptions, WorldTransform, apply_world_transform, floor_frame, l_frame,
};
use ocellus_triangulate::calibration_file::Calibration;
use ocellus_triangulate::correspondence::{CorrespondenceOptions, MatchedPoint, Matcher};
use serde::Serialize;
use toml::{Table, Value};

use super::WORLD_KEY;
use super::error::CalibrateError;
use super::recording::open_recording;
use crate::observations::ObservationFrame;

/// How the world frame is defined.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum WorldMethod {
    /// Three markers of an L-frame on the floor: corner = origin, long leg = +X.
    LFrame,
    /// Floor points, an origin marker and optionally a +X marker.
    Floor,
}

/// What `ocellus calibrate world` does.
#[derive(Debug, Clone)]
pub struct WorldJob {
    /// The calibration to move into the world frame (e.g. the output of `calibrate wand`).
    pub calibration: PathBuf,
    /// The L-frame recording, or for [`WorldMethod::Floor`] the floor-points recording.
    pub recording: PathBuf,
    /// How the world frame is defined.
    pub method: WorldMethod,
    /// Floor method: a recording of one marker lying at the world origin (required).
    pub origin: Option<PathBuf>,
    /// Floor method: a recording of one marker on the +X axis (default: the old +X
    /// projected onto the floor).
    pub x_towards: Option<PathBuf>,
    /// L-frame method: the known leg lengths `(long, short)` (corner to marker centres);
    /// when given, the calibration is rescaled so the measured legs match.
    pub leg_lengths: Option<(f64, f64)>,
    /// Where to write the calibration (may be the same file as `calibration`).
    pub out: PathBuf,
}

/// What the world frame was fitted to.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(tag = "method", rename_all = "kebab-case")]
pub enum WorldFit {
    /// The L-frame's three markers.
    LFrame {
        /// Frames showing exactly three markers, whose medians were used.
        frames_used: usize,
        /// The measured corner angle, degrees.
        corner_angle_deg: f64,
        /// The measured legs `(long, short)`, in the input calibration's unit.
        legs: (f64, f64),
    },
    /// Floor points and an origin marker.
    Floor {
        /// Points the floor plane was fitted to.
        floor_points: usize,
    },
}

/// A camera's centre in the new world frame.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CameraCentre {
    /// The camera.
    pub camera: String,
    /// Its centre, world frame.
    pub centre: [f64; 3],
}

/// What `ocellus calibrate world` found and wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct WorldOutcome {
    /// Frames in the (L-frame or floor) recording.
    pub frames: usize,
    /// What the frame was fitted to.
    pub fit: WorldFit,
    /// The transform old → new: rotation vector, rad.
    pub rotation_new_old: [f64; 3],
    /// The transform old → new: translation.
    pub translation_new_old: [f64; 3],
    /// The transform old → new: scale.
    pub scale: f64,
    /// Every camera's centre in the new frame.
    pub cameras: Vec<CameraCentre>,
    /// The calibration file written.
    pub out: PathBuf,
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
pub fn run(job: &WorldJob) -> Result<WorldOutcome, CalibrateError> {
    let calib = Calibration::load(&job.calibration)?;
    let centres: Vec<Point3<f64>> = calib.cameras.iter().map(|c| c.centre_world()).collect();
    let frames = triangulate_recording(&calib, &job.calibration, &job.recording)?;
    let n_frames = frames.len();
    let world_err = |source| CalibrateError::World {
        path: job.recording.clone(),
        source,
    };
    let mut meta = Table::new();
    let (transform, fit): (WorldTransform, WorldFit) = match job.method {
        WorldMethod::LFrame => {
            let Some((markers, used)) = l_frame_markers(&frames) else {
                return Err(CalibrateError::WorldInput {
                    path: job.recording.clone(),
                    reason: format!(
                        "none of the {} frames shows exactly three markers; record the \
                         L-frame alone, each marker seen by at least two cameras",
                        frames.len()
                    ),
                });
            };
            let opts = LFrameOptions {
                leg_lengths: job.leg_lengths,
                ..LFrameOptions::default()
            };
            let (t, report) = l_frame(&markers, &centres, &opts).map_err(world_err)?;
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
            let fit = WorldFit::LFrame {
                frames_used: used,
                corner_angle_deg: report.angle_deg,
                legs: report.legs,
            };
            (t, fit)
        }
        WorldMethod::Floor => {
            let Some(origin_path) = &job.origin else {
                return Err(CalibrateError::Argument {
                    flag: "origin",
                    value: String::new(),
                    reason: "--method floor needs --origin ORIGIN.csv (one marker at the \
                             world origin)"
                        .into(),
                });
            };
            let floor: Vec<Point3<f64>> = frames.into_iter().flatten().collect();
            let origin = single_marker(&calib, &job.calibration, origin_path, "origin")?;
            let x = match &job.x_towards {
                Some(p) => Some(single_marker(&calib, &job.calibration, p, "+X")?),
                None => None,
            };
            let t = floor_frame(&floor, &origin, x.as_ref(), &centres).map_err(world_err)?;
            meta.insert("method".into(), Value::String("floor".into()));
            meta.insert("floor_points".into(), Value::Integer(floor.len() as i64));
            meta.insert("origin_old".into(), point_value(&origin));
            let fit = WorldFit::Floor {
                floor_points: floor.len(),
            };
            (t, fit)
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
    out.save(&job.out)?;
    Ok(WorldOutcome {
        frames: n_frames,
        fit,
        rotation_new_old: [r.x, r.y, r.z],
        translation_new_old: transform.t_new_old.into(),
        scale: transform.scale,
        cameras: out
            .cameras
            .iter()
            .map(|c| CameraCentre {
                camera: c.name().to_owned(),
                centre: c.centre_world().into(),
            })
            .collect(),
        out: job.out.clone(),
    })
}

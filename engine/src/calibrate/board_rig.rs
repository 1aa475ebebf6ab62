//! `ocellus calibrate rig`: a rig of 2–N cameras from images of a chessboard or a
//! ChArUco board seen by several cameras at once — the seed system's stereo workflow and anipose's board
//! calibration; an alternative to the wand (`calibrate world` still sets the floor).
//!
//! Per camera a directory of images; images of different cameras with the same frame
//! number (the last run of digits in the file name: `left07.jpg` and `right07.jpg`, or
//! `cam0/000123.png` and `cam1/000123.png`) were taken at the same moment. Each camera's
//! intrinsics are calibrated from its own images
//! ([`super::intrinsics::find_targets`], [`calibrate_intrinsics`]); the per-view board
//! poses then seed [`calibrate_board_rig`]. A chessboard must have one odd and one even
//! side (9×6): its squares' colours then fix corner 0 in every camera. A ChArUco board's
//! markers name its corners, so any board works and a view that sees only part of it
//! counts with the corners it has. The file written has
//! every camera with its pose in the frame of the root camera (the one paired with most
//! others), its intrinsics
//! report under `[metadata.intrinsics.<camera>]` and the rig's under `[metadata.board]`
//! (per-camera reprojection RMS, from which the correspondence gates are derived).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use ocellus_triangulate::calibrate::board_rig::{BoardShot, calibrate_board_rig};
use ocellus_triangulate::calibrate::circle_grid::grid_board_points;
use ocellus_triangulate::calibrate::intrinsics::{IntrinsicsOptions, calibrate_intrinsics};
use ocellus_triangulate::calibrate::report::{BOARD_KEY, insert_intrinsics};
use ocellus_triangulate::calibration_file::Calibration;
use serde::Serialize;
use toml::{Table, Value};

use super::error::CalibrateError;
use super::intrinsics::{IntrinsicsJob, Target, find_targets};
use super::progress::ProgressSink;

/// What `ocellus calibrate rig` does.
#[derive(Debug, Clone)]
pub struct BoardRigJob {
    /// `(camera name, image directory)`, at least two.
    pub cameras: Vec<(String, PathBuf)>,
    /// Inner-corner rows of the chessboard, or squares down of the ChArUco board.
    pub rows: usize,
    /// Inner-corner columns, or squares across.
    pub cols: usize,
    /// Square side, in the calibration's unit.
    pub spacing: f64,
    /// A ChArUco board: `(marker side, dictionary)`; a chessboard when `None`.
    pub charuco: Option<(f64, String)>,
    /// Calibration file to write (replaced).
    pub out: PathBuf,
}

/// One camera of the outcome.
#[derive(Debug, Clone, Serialize)]
pub struct RigCamera {
    /// Name.
    pub name: String,
    /// Images read.
    pub images: usize,
    /// Images with the board.
    pub found: usize,
    /// Intrinsic RMS, pixels.
    pub intrinsics_rms_px: f64,
    /// `fx, fy, cx, cy`.
    pub k: [f64; 4],
    /// Rig RMS over its corners, pixels.
    pub rig_rms_px: Option<f64>,
    /// Corners used in the rig fit.
    pub observations: usize,
    /// Camera centre in the root camera's frame, calibration units.
    pub centre: [f64; 3],
}

/// What `ocellus calibrate rig` found and wrote.
#[derive(Debug, Clone, Serialize)]
pub struct BoardRigOutcome {
    /// Per camera.
    pub cameras: Vec<RigCamera>,
    /// The root camera (identity pose).
    pub root: String,
    /// Shots used in the fit.
    pub shots: usize,
    /// Shots seen by at least two cameras (more than `shots` when subsampled).
    pub shared_shots: usize,
    /// RMS over all corners of the rig fit, pixels.
    pub rms_px: f64,
    /// The file written.
    pub out: PathBuf,
}

/// The frame number of an image: the last run of ASCII digits in its file stem.
pub fn frame_number(path: &Path) -> Option<u64> {
    let stem = path.file_stem()?.to_str()?;
    let end = stem.rfind(|c: char| c.is_ascii_digit())? + 1;
    let start = stem[..end]
        .rfind(|c: char| !c.is_ascii_digit())
        .map_or(0, |i| i + 1);
    stem[start..end].parse().ok()
}

/// Runs `ocellus calibrate rig`.
pub fn run(
    job: &BoardRigJob,
    progress: &dyn ProgressSink,
) -> Result<BoardRigOutcome, CalibrateError> {
    if job.cameras.len() < 2 {
        return Err(CalibrateError::Argument {
            flag: "camera",
            value: job.cameras.len().to_string(),
            reason: "a rig needs at least two cameras (--camera NAME=DIR, once per camera)".into(),
        });
    }
    if job.charuco.is_none() && (job.rows + job.cols).is_multiple_of(2) {
        return Err(CalibrateError::Argument {
            flag: "rows/--cols",
            value: format!("{}x{}", job.rows, job.cols),
            reason: "a rig needs a board with one odd and one even side (e.g. 6x9 inner \
                     corners): a symmetric board looks the same turned half round, so two \
                     cameras could number its corners from opposite ends"
                .into(),
        });
    }
    let mut names = std::collections::HashSet::new();
    for (name, _) in &job.cameras {
        if !names.insert(name.as_str()) {
            return Err(CalibrateError::Argument {
                flag: "camera",
                value: name.clone(),
                reason: "camera names must be unique".into(),
            });
        }
    }
    let board = grid_board_points(job.rows, job.cols, job.spacing);
    let mut models = Vec::new();
    let mut shots_per_camera = Vec::new();
    let mut shot_ids: HashMap<u64, usize> = HashMap::new();
    let mut summary = Vec::new();
    let mut metadata = Table::new();
    for (name, dir) in &job.cameras {
        let ij = IntrinsicsJob {
            images: dir.clone(),
            target: if job.charuco.is_some() {
                Target::Charuco
            } else {
                Target::Chessboard
            },
            rows: job.rows,
            cols: job.cols,
            spacing: job.spacing,
            out: job.out.clone(),
            camera: name.clone(),
            size: None,
            charuco: job.charuco.clone(),
        };
        progress.message(&format!("camera {name}: detecting the board"));
        let search = find_targets(&ij, progress)?;
        // Frame numbers, unique per camera.
        let mut seen = HashMap::new();
        for r in &search.images {
            let Some(f) = frame_number(&r.path) else {
                return Err(CalibrateError::Image {
                    path: r.path.clone(),
                    reason: "no frame number in the file name (images of one shot must share \
                             it across cameras, e.g. left07.jpg and right07.jpg)"
                        .into(),
                });
            };
            if let Some(other) = seen.insert(f, r.path.clone()) {
                return Err(CalibrateError::Image {
                    path: r.path.clone(),
                    reason: format!(
                        "frame number {f} is also that of {}: one image per camera and frame",
                        other.display()
                    ),
                });
            }
        }
        // Each found view with its board points: the whole grid, or a ChArUco view's
        // identified corners.
        let found: Vec<_> = search
            .images
            .iter()
            .filter_map(|r| {
                r.pixels.as_ref().map(|p| {
                    let points = r
                        .board
                        .as_ref()
                        .map_or_else(|| board.clone(), |b| b.0.clone());
                    (r, p, points)
                })
            })
            .collect();
        let views: Vec<_> = found
            .iter()
            .map(
                |(_, p, b)| ocellus_triangulate::calibrate::intrinsics::TargetView {
                    board: b.clone(),
                    pixels: (*p).clone(),
                },
            )
            .collect();
        let cal = calibrate_intrinsics(&views, search.image_size, &IntrinsicsOptions::default())
            .map_err(|source| CalibrateError::Intrinsics {
                camera: name.clone(),
                source,
            })?;
        let model = cal.camera(name).map_err(|source| CalibrateError::Camera {
            camera: name.clone(),
            source,
        })?;
        let mut shots = Vec::new();
        for ((r, p, b), pose) in found.iter().zip(&cal.view_poses) {
            let (Some(pose), Some(f)) = (pose, frame_number(&r.path)) else {
                continue;
            };
            let next = shot_ids.len();
            let shot = *shot_ids.entry(f).or_insert(next);
            shots.push(BoardShot {
                shot,
                board_to_camera: *pose,
                board: b.clone(),
                pixels: (*p).clone(),
            });
        }
        insert_intrinsics(&mut metadata, name, &cal.report);
        let k = &cal.intrinsics;
        summary.push(RigCamera {
            name: name.clone(),
            images: search.images.len(),
            found: found.len(),
            intrinsics_rms_px: cal.report.rms_px,
            k: [k.fx(), k.fy(), k.cx(), k.cy()],
            rig_rms_px: None,
            observations: 0,
            centre: [0.0; 3],
        });
        models.push(model);
        shots_per_camera.push(shots);
    }
    progress.message("solving the rig");
    let rig =
        calibrate_board_rig(&models, &shots_per_camera, 100).map_err(|e| CalibrateError::Rig {
            reason: e.to_string(),
        })?;
    let mut rms = Table::new();
    let mut obs = Table::new();
    for (i, s) in summary.iter_mut().enumerate() {
        s.rig_rms_px = rig.per_camera_rms_px[i];
        s.observations = rig.per_camera_observations[i];
        let c = rig.cameras[i].pose().centre_world();
        s.centre = [c.x, c.y, c.z];
        if let Some(v) = s.rig_rms_px {
            rms.insert(s.name.clone(), Value::Float(v));
        }
        obs.insert(
            s.name.clone(),
            Value::Integer(i64::try_from(s.observations).unwrap_or(i64::MAX)),
        );
    }
    let mut t = Table::new();
    t.insert("per_camera_rms_px".into(), Value::Table(rms));
    t.insert("per_camera_observations".into(), Value::Table(obs));
    t.insert("rms_px".into(), Value::Float(rig.rms_px));
    t.insert(
        "shots".into(),
        Value::Integer(i64::try_from(rig.shots).unwrap_or(i64::MAX)),
    );
    let root = rig.cameras[rig.root].name().to_owned();
    t.insert("root_camera".into(), Value::String(root.clone()));
    t.insert(
        "board".into(),
        Value::String(match &job.charuco {
            None => format!(
                "chessboard {}x{} inner corners, spacing {}",
                job.rows, job.cols, job.spacing
            ),
            Some((marker, dictionary)) => format!(
                "charuco {}x{} squares (across x down), square {}, marker {marker}, {dictionary}",
                job.cols, job.rows, job.spacing
            ),
        }),
    );
    metadata.insert(BOARD_KEY.into(), Value::Table(t));
    let out = Calibration {
        cameras: rig.cameras,
        metadata,
    };
    out.save(&job.out)?;
    Ok(BoardRigOutcome {
        cameras: summary,
        root,
        shots: rig.shots,
        shared_shots: rig.shared_shots,
        rms_px: rig.rms_px,
        out: job.out.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frame_numbers_are_the_last_digits_of_the_stem() {
        assert_eq!(frame_number(Path::new("a/left07.jpg")), Some(7));
        assert_eq!(frame_number(Path::new("cam1/000123.png")), Some(123));
        assert_eq!(frame_number(Path::new("cam2_shot15_v2.png")), Some(2));
        assert_eq!(frame_number(Path::new("board.png")), None);
    }
}

//! `ocellus calibrate intrinsics`: one camera's `K` and OpenCV distortion from images of a
//! planar target, by [`ocellus_triangulate::calibrate::calibrate_intrinsics`].
//!
//! Every PNG, JPEG or PGM/PPM in `--images` is read as greyscale and searched for the
//! target:
//!
//! - **circles**: a symmetric grid of `rows × cols` circles, dark on light or light on
//!   dark (both polarities are tried). Blobs by [`ocellus_capture::detect::Detector`] above an
//!   Otsu threshold, blobs touching the border dropped, the `rows·cols` of most typical
//!   area kept, ordered by [`ocellus_triangulate::calibrate::circle_grid::order_circle_grid`];
//! - **chessboard**: `rows × cols` *inner* corners by [`ocellus_capture::chessboard`].
//!
//! Board points are [`grid_board_points`]`(rows, cols, spacing)`. The report (per-view
//! RMS, rejected views, coverage) is returned in the [`IntrinsicsOutcome`] (the binary
//! prints it) and stored under `[metadata.intrinsics.<camera>]`. If `--out` exists, only
//! this camera's intrinsics are replaced (its pose and the other cameras are kept);
//! otherwise a new file with this camera at the identity pose is written.

use std::path::{Path, PathBuf};

use nalgebra::Point2;
use ocellus_capture::charuco::{
    CharucoBoard, CharucoSearch, MAX_CHARUCO_HALF_WINDOW, find_charuco,
};
use ocellus_capture::chessboard::{BoardSearch, ChessboardOptions, find_chessboard};
use ocellus_capture::detect::{Detections, Detector, DetectorConfig, Mode};
use ocellus_capture::image::{ImageBuf, PixelFormat};
use ocellus_triangulate::calibrate::circle_grid::{grid_board_points, order_circle_grid};
use ocellus_triangulate::calibrate::intrinsics::{
    IntrinsicsOptions, IntrinsicsReport, TargetView, calibrate_intrinsics,
};
use ocellus_triangulate::calibrate::report::insert_intrinsics;
use ocellus_triangulate::calibrate::subpix::SubPixOptions;
use ocellus_triangulate::calibration_file::Calibration;
use serde::Serialize;

use super::error::CalibrateError;
use super::progress::ProgressSink;

/// Fewest views with the target found: 3 (Zhang's closed form needs three homographies
/// for a general `K`).
pub const MIN_TARGET_VIEWS: usize = 3;

/// File extensions read from `--images`.
pub const IMAGE_EXTENSIONS: [&str; 6] = ["png", "jpg", "jpeg", "pgm", "ppm", "pnm"];

/// The planar target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Target {
    /// A symmetric grid of `rows × cols` circles.
    Circles,
    /// A chessboard with `rows × cols` inner corners.
    Chessboard,
    /// A ChArUco board of `rows × cols` squares (OpenCV's `squaresY × squaresX`), with
    /// [`IntrinsicsJob::charuco`]'s markers; partly seen boards count.
    Charuco,
}

impl Target {
    /// The target as messages name it, e.g. `9x6 circle grid`.
    pub fn describe(self, rows: usize, cols: usize) -> String {
        match self {
            Target::Circles => format!("{rows}x{cols} circle grid"),
            Target::Chessboard => format!("chessboard with {rows}x{cols} inner corners"),
            Target::Charuco => format!("ChArUco board of {rows}x{cols} squares"),
        }
    }
}

/// What `ocellus calibrate intrinsics` does.
#[derive(Debug, Clone)]
pub struct IntrinsicsJob {
    /// Directory of target images (PNG, JPEG, PGM), all of one camera at one resolution.
    pub images: PathBuf,
    /// The target type.
    pub target: Target,
    /// Rows of circles, or of inner corners of a chessboard.
    pub rows: usize,
    /// Columns of circles, or of inner corners of a chessboard.
    pub cols: usize,
    /// Centre-to-centre (corner-to-corner) spacing, in the calibration's unit.
    pub spacing: f64,
    /// Calibration file to write or update.
    pub out: PathBuf,
    /// The camera's name in the calibration file.
    pub camera: String,
    /// Expected image size `(width, height)`; images of another size are an error.
    pub size: Option<(u32, u32)>,
    /// For [`Target::Charuco`]: the marker side (calibration unit) and the ArUco
    /// dictionary's OpenCV name.
    pub charuco: Option<(f64, String)>,
}

impl IntrinsicsJob {
    /// The ChArUco board of a [`Target::Charuco`] job.
    pub fn charuco_board(&self) -> Result<CharucoBoard, CalibrateError> {
        let Some((marker, dictionary)) = &self.charuco else {
            return Err(CalibrateError::Argument {
                flag: "marker-size",
                value: String::new(),
                reason: "a ChArUco board needs --marker-size and --dictionary".into(),
            });
        };
        Ok(CharucoBoard {
            squares_x: self.cols,
            squares_y: self.rows,
            square: self.spacing,
            marker: *marker,
            dictionary: dictionary.clone(),
        })
    }
}

/// The image files of `dir`, sorted by name.
pub fn list_images(dir: &Path) -> Result<Vec<PathBuf>, CalibrateError> {
    let entries = std::fs::read_dir(dir).map_err(|e| CalibrateError::Image {
        path: dir.to_owned(),
        reason: format!("cannot list the directory: {e}"),
    })?;
    let mut files = Vec::new();
    for entry in entries {
        let entry = entry.map_err(|e| CalibrateError::Image {
            path: dir.to_owned(),
            reason: format!("cannot list the directory: {e}"),
        })?;
        let path = entry.path();
        let ok = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| IMAGE_EXTENSIONS.iter().any(|x| x.eq_ignore_ascii_case(e)));
        if ok && path.is_file() {
            files.push(path);
        }
    }
    files.sort();
    Ok(files)
}

/// Reads an image file as GRAY8.
pub fn load_gray(path: &Path) -> Result<ImageBuf, CalibrateError> {
    let img = crate::image_file::read(path)?;
    let gray = img.to_luma8();
    let (w, h) = gray.dimensions();
    ImageBuf::from_vec(gray.into_raw(), w, h, PixelFormat::Gray8).map_err(|e| {
        CalibrateError::Image {
            path: path.to_owned(),
            reason: e.to_string(),
        }
    })
}

/// Otsu's threshold of a GRAY8 buffer.
pub fn otsu_threshold(data: &[u8]) -> u8 {
    let mut hist = [0u64; 256];
    for &v in data {
        hist[v as usize] += 1;
    }
    let total = data.len() as f64;
    let sum: f64 = hist
        .iter()
        .enumerate()
        .map(|(i, &n)| i as f64 * n as f64)
        .sum();
    let (mut w0, mut sum0, mut best, mut best_t) = (0.0, 0.0, -1.0, 128u8);
    for (t, &n) in hist.iter().enumerate() {
        w0 += n as f64;
        sum0 += t as f64 * n as f64;
        let w1 = total - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let (m0, m1) = (sum0 / w0, (sum - sum0) / w1);
        let between = w0 * w1 * (m0 - m1) * (m0 - m1);
        if between > best {
            best = between;
            best_t = t as u8;
        }
    }
    best_t
}

/// Finds a `rows × cols` circle grid (either polarity) in a GRAY8 image; centres in the
/// order of [`grid_board_points`].
pub fn find_circle_grid(img: &ImageBuf, rows: usize, cols: usize) -> Option<Vec<Point2<f64>>> {
    let n = rows * cols;
    let t = otsu_threshold(img.data());
    let (w, h) = (img.width(), img.height());
    let max_area = u32::try_from(u64::from(w) * u64::from(h) / n.max(1) as u64).unwrap_or(u32::MAX);
    for dark in [true, false] {
        let (buf, threshold) = if dark {
            let inv: Vec<u8> = img.data().iter().map(|&v| 255 - v).collect();
            (
                ImageBuf::from_vec(inv, w, h, PixelFormat::Gray8).ok()?,
                255 - t,
            )
        } else {
            (img.clone(), t)
        };
        let config = DetectorConfig {
            mode: Mode::Bright {
                threshold: threshold.clamp(1, 254),
            },
            min_area: 6,
            max_area: max_area.max(7),
            min_roundness: 0.2,
            ..DetectorConfig::default()
        };
        let Ok(mut detector) = Detector::new(config, w) else {
            continue;
        };
        let mut found = Detections::new();
        if detector.detect(&buf.view(), &mut found).is_err() {
            continue;
        }
        let mut blobs: Vec<(f64, Point2<f64>)> = found
            .iter()
            .filter(|d| !d.touches_border)
            .map(|d| (f64::from(d.area), Point2::new(d.x, d.y)))
            .collect();
        if blobs.len() < n {
            continue;
        }
        if blobs.len() > n {
            let mut areas: Vec<f64> = blobs.iter().map(|b| b.0).collect();
            areas.sort_by(f64::total_cmp);
            let med = areas[areas.len() / 2];
            blobs.sort_by(|a, b| (a.0 / med).ln().abs().total_cmp(&(b.0 / med).ln().abs()));
            blobs.truncate(n);
        }
        let centres: Vec<Point2<f64>> = blobs.iter().map(|b| b.1).collect();
        if let Ok(Some(ordered)) = order_circle_grid(&centres, rows, cols) {
            return Some(ordered);
        }
    }
    None
}

/// One image and what was found in it.
#[derive(Debug, Clone)]
pub struct ImageResult {
    /// The file.
    pub path: PathBuf,
    /// The target points, if found.
    pub pixels: Option<Vec<Point2<f64>>>,
    /// Their board points when they are not the whole grid (a partly seen ChArUco
    /// board), and the corners' IDs.
    pub board: Option<(Vec<Point2<f64>>, Vec<u32>)>,
    /// Why the target was not found (when it was not).
    pub miss: Option<String>,
}

/// An image in which the target was not found, and why.
#[derive(Debug, Clone, Serialize)]
pub struct MissedView {
    /// The image.
    pub path: PathBuf,
    /// Why, e.g. `only 40 of the board's 54 corners seen (...)`.
    pub reason: String,
}

/// The first step of [`run`]: where the target was found in the images.
#[derive(Debug, Clone)]
pub struct TargetSearch {
    /// The target, as messages name it ([`Target::describe`]).
    pub target: String,
    /// Every image read, in name order, with the target's points where found.
    pub images: Vec<ImageResult>,
    /// The images' size `(width, height)`.
    pub image_size: (u32, u32),
    /// The calibration file already at `--out`, read before any work.
    existing: Option<Calibration>,
}

impl TargetSearch {
    /// Images in which the target was found.
    pub fn found(&self) -> usize {
        self.images.iter().filter(|r| r.pixels.is_some()).count()
    }
}

/// What `ocellus calibrate intrinsics` found and wrote.
#[derive(Debug, Clone, Serialize)]
pub struct IntrinsicsOutcome {
    /// The camera's name in the calibration file.
    pub camera: String,
    /// The target, as messages name it.
    pub target: String,
    /// Images read.
    pub images: usize,
    /// The images in which the target was found: view `i` of the report is `views[i]`.
    pub views: Vec<PathBuf>,
    /// The images in which the target was not found, and why.
    pub missed: Vec<MissedView>,
    /// Focal length x, pixels.
    pub fx: f64,
    /// Focal length y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Image size `(width, height)`.
    pub image_size: (u32, u32),
    /// Distortion in OpenCV order: k1, k2, p1, p2, k3.
    pub distortion: [f64; 5],
    /// The quality report (also stored under `[metadata.intrinsics.<camera>]`).
    pub report: IntrinsicsReport,
    /// The calibration file written.
    pub out: PathBuf,
}

fn check_job(job: &IntrinsicsJob) -> Result<(), CalibrateError> {
    if job.rows < 2 || job.cols < 2 {
        return Err(CalibrateError::Argument {
            flag: "rows/--cols",
            value: format!("{}x{}", job.rows, job.cols),
            reason: "the target needs at least 2 rows and 2 columns".into(),
        });
    }
    if !(job.spacing > 0.0 && job.spacing.is_finite()) {
        return Err(CalibrateError::Argument {
            flag: "spacing",
            value: job.spacing.to_string(),
            reason: "must be a positive distance in the calibration's unit".into(),
        });
    }
    if job.camera.is_empty() {
        return Err(CalibrateError::Argument {
            flag: "camera",
            value: String::new(),
            reason: "the camera needs a name".into(),
        });
    }
    Ok(())
}

/// Checks the job, reads an existing `--out` and searches every image for the target;
/// an error when fewer than [`MIN_TARGET_VIEWS`] show it.
pub fn find_targets(
    job: &IntrinsicsJob,
    progress: &dyn ProgressSink,
) -> Result<TargetSearch, CalibrateError> {
    check_job(job)?;
    // Read the existing output first: a malformed file is an error before any work.
    let existing = if job.out.exists() {
        Some(Calibration::load(&job.out)?)
    } else {
        None
    };
    let files = list_images(&job.images)?;
    let target = job.target.describe(job.rows, job.cols);
    let charuco = match job.target {
        Target::Charuco => Some(job.charuco_board()?),
        _ => None,
    };
    progress.message("detecting the target");
    let mut size: Option<(u32, u32)> = job.size;
    let mut results = Vec::with_capacity(files.len());
    for (i, path) in files.iter().enumerate() {
        progress.set(i as u64, files.len() as u64);
        let img = load_gray(path)?;
        let this = (img.width(), img.height());
        match size {
            Some(s) if s != this => {
                return Err(CalibrateError::Image {
                    path: path.clone(),
                    reason: format!(
                        "image is {}x{}, expected {}x{} (all images must come from one camera \
                         at one resolution)",
                        this.0, this.1, s.0, s.1
                    ),
                });
            }
            _ => size = Some(this),
        }
        let mut board = None;
        let (pixels, miss) = match job.target {
            Target::Circles => match find_circle_grid(&img, job.rows, job.cols) {
                Some(p) => (Some(p), None),
                None => (None, Some(format!("no complete {target} in the image"))),
            },
            Target::Charuco => {
                let b = charuco.as_ref().ok_or_else(|| CalibrateError::Argument {
                    flag: "marker-size",
                    value: String::new(),
                    reason: "a ChArUco board needs --marker-size and --dictionary".into(),
                })?;
                let subpix = SubPixOptions {
                    half_window: MAX_CHARUCO_HALF_WINDOW,
                    ..ChessboardOptions::default().subpix
                };
                match find_charuco(&img.view(), b, &subpix) {
                    Ok(CharucoSearch::Found(c)) => {
                        board = Some((
                            c.iter().map(|c| c.board).collect(),
                            c.iter().map(|c| c.id).collect(),
                        ));
                        (Some(c.iter().map(|c| c.pixel).collect()), None)
                    }
                    Ok(CharucoSearch::Missed(why)) => (None, Some(why)),
                    Err(e) => {
                        return Err(CalibrateError::Argument {
                            flag: "rows/--cols/--spacing/--marker-size/--dictionary",
                            value: format!("{}x{} squares", job.rows, job.cols),
                            reason: e.to_string(),
                        });
                    }
                }
            }
            Target::Chessboard => match find_chessboard(
                &img.view(),
                job.rows,
                job.cols,
                &ChessboardOptions::default(),
            ) {
                Ok(BoardSearch::Found(p)) => (Some(p), None),
                Ok(BoardSearch::Missed(why)) => (None, Some(why.to_string())),
                Err(e) => {
                    return Err(CalibrateError::Image {
                        path: path.clone(),
                        reason: e.to_string(),
                    });
                }
            },
        };
        results.push(ImageResult {
            path: path.clone(),
            pixels,
            board,
            miss,
        });
    }
    progress.finish();
    let found = results.iter().filter(|r| r.pixels.is_some()).count();
    let Some(image_size) = size.filter(|_| found >= MIN_TARGET_VIEWS) else {
        let mut misses = results.iter().filter_map(|r| {
            let name = r.path.file_name()?.to_string_lossy().into_owned();
            r.miss.as_ref().map(|m| format!("{name}: {m}"))
        });
        let why = match (misses.next(), misses.count()) {
            (None, _) => String::new(),
            (Some(first), 0) => format!(" ({first})"),
            (Some(first), more) => format!(" (e.g. {first}; and {more} more image(s))"),
        };
        return Err(CalibrateError::TooFewTargetViews {
            dir: job.images.clone(),
            target,
            found,
            images: files.len(),
            required: MIN_TARGET_VIEWS,
            why,
        });
    };
    Ok(TargetSearch {
        target,
        images: results,
        image_size,
        existing,
    })
}

/// The target points of every image of `search` as JSON (`--corners-out`): the target,
/// and per image its file name, its points in board order (`[[x, y], …]`, pixel (0, 0)'s
/// centre at (0, 0)) or `null`, and why it was missed.
pub fn points_json(job: &IntrinsicsJob, search: &TargetSearch) -> String {
    #[derive(Serialize)]
    struct Image<'a> {
        file: String,
        points: Option<Vec<[f64; 2]>>,
        #[serde(skip_serializing_if = "Option::is_none")]
        ids: Option<&'a [u32]>,
        missed: Option<&'a str>,
    }
    #[derive(Serialize)]
    struct Doc<'a> {
        target: &'a str,
        rows: usize,
        cols: usize,
        spacing: f64,
        image_size: (u32, u32),
        images: Vec<Image<'a>>,
    }
    let doc = Doc {
        target: &search.target,
        rows: job.rows,
        cols: job.cols,
        spacing: job.spacing,
        image_size: search.image_size,
        images: search
            .images
            .iter()
            .map(|r| Image {
                file: r
                    .path
                    .file_name()
                    .map(|n| n.to_string_lossy().into_owned())
                    .unwrap_or_default(),
                points: r
                    .pixels
                    .as_ref()
                    .map(|p| p.iter().map(|q| [q.x, q.y]).collect()),
                ids: r.board.as_ref().map(|b| b.1.as_slice()),
                missed: r.miss.as_deref(),
            })
            .collect(),
    };
    serde_json::to_string_pretty(&doc).unwrap_or_default()
}

/// Calibrates from the views of `search` and writes the camera into `--out`.
pub fn calibrate(
    job: &IntrinsicsJob,
    search: TargetSearch,
) -> Result<IntrinsicsOutcome, CalibrateError> {
    let (used, missed): (Vec<&ImageResult>, Vec<&ImageResult>) =
        search.images.iter().partition(|r| r.pixels.is_some());
    let board = grid_board_points(job.rows, job.cols, job.spacing);
    let views: Vec<TargetView> = used
        .iter()
        .filter_map(|r| {
            r.pixels.as_ref().map(|p| TargetView {
                board: r
                    .board
                    .as_ref()
                    .map_or_else(|| board.clone(), |b| b.0.clone()),
                pixels: p.clone(),
            })
        })
        .collect();
    let cal = calibrate_intrinsics(&views, search.image_size, &IntrinsicsOptions::default())
        .map_err(|source| CalibrateError::Intrinsics {
            camera: job.camera.clone(),
            source,
        })?;
    let camera = cal
        .camera(&job.camera)
        .map_err(|source| CalibrateError::Camera {
            camera: job.camera.clone(),
            source,
        })?;
    let mut out = search.existing.unwrap_or(Calibration {
        cameras: Vec::new(),
        metadata: toml::Table::new(),
    });
    match out.camera(&job.camera).map(|(i, c)| (i, *c.pose())) {
        Some((i, pose)) => out.cameras[i] = camera.with_pose(pose),
        None => out.cameras.push(camera),
    }
    insert_intrinsics(&mut out.metadata, &job.camera, &cal.report);
    out.save(&job.out)?;
    let k = &cal.intrinsics;
    Ok(IntrinsicsOutcome {
        camera: job.camera.clone(),
        target: search.target,
        images: search.images.len(),
        views: used.iter().map(|r| r.path.clone()).collect(),
        missed: missed
            .iter()
            .map(|r| MissedView {
                path: r.path.clone(),
                reason: r.miss.clone().unwrap_or_default(),
            })
            .collect(),
        fx: k.fx(),
        fy: k.fy(),
        cx: k.cx(),
        cy: k.cy(),
        image_size: cal.image_size,
        distortion: cal.distortion.to_opencv(),
        report: cal.report,
        out: job.out.clone(),
    })
}

/// `ocellus calibrate intrinsics`: [`find_targets`], then [`calibrate`].
pub fn run(
    job: &IntrinsicsJob,
    progress: &dyn ProgressSink,
) -> Result<IntrinsicsOutcome, CalibrateError> {
    let search = find_targets(job, progress)?;
    calibrate(job, search)
}

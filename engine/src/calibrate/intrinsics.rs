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
//! RMS, rejected views, coverage) is printed and stored under
//! `[metadata.intrinsics.<camera>]`. If `--out` exists, only this camera's intrinsics are
//! replaced (its pose and the other cameras are kept); otherwise a new file with this
//! camera at the identity pose is written.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use nalgebra::Point2;
use ocellus_capture::chessboard::{ChessboardOptions, find_chessboard};
use ocellus_capture::detect::{Detections, Detector, DetectorConfig, Mode};
use ocellus_capture::image::{ImageBuf, PixelFormat};
use ocellus_triangulate::calibrate::circle_grid::{grid_board_points, order_circle_grid};
use ocellus_triangulate::calibrate::intrinsics::{
    IntrinsicsCalibration, IntrinsicsOptions, IntrinsicsReport, IntrinsicsWarning, TargetView,
    calibrate_intrinsics,
};
use ocellus_triangulate::calibrate::report::insert_intrinsics;
use ocellus_triangulate::calibration_file::Calibration;

use super::error::CalibrateError;
use super::progress::Progress;

/// Fewest views with the target found: 3 (Zhang's closed form needs three homographies
/// for a general `K`).
pub const MIN_TARGET_VIEWS: usize = 3;

/// File extensions read from `--images`.
pub const IMAGE_EXTENSIONS: [&str; 6] = ["png", "jpg", "jpeg", "pgm", "ppm", "pnm"];

/// The planar target.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Target {
    /// A symmetric grid of circles (`--rows × --cols` circles).
    Circles,
    /// A chessboard (`--rows × --cols` inner corners).
    Chessboard,
}

/// Arguments of `ocellus calibrate intrinsics`.
#[derive(Debug, Clone, clap::Args)]
pub struct IntrinsicsArgs {
    /// Directory of target images (PNG, JPEG, PGM), all of one camera at one resolution.
    #[arg(long)]
    pub images: PathBuf,
    /// The target type.
    #[arg(long, value_enum)]
    pub target: Target,
    /// Rows of circles, or of inner corners of a chessboard.
    #[arg(long)]
    pub rows: usize,
    /// Columns of circles, or of inner corners of a chessboard.
    #[arg(long)]
    pub cols: usize,
    /// Centre-to-centre (corner-to-corner) spacing, in the calibration's unit.
    #[arg(long)]
    pub spacing: f64,
    /// Calibration file to write or update.
    #[arg(long)]
    pub out: PathBuf,
    /// The camera's name in the calibration file.
    #[arg(long)]
    pub camera: String,
    /// Expected image size `WxH`; images of another size are an error.
    #[arg(long, value_parser = parse_size)]
    pub size: Option<(u32, u32)>,
}

fn parse_size(s: &str) -> Result<(u32, u32), String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("`{s}`: expected WIDTHxHEIGHT, e.g. 1280x1024"))?;
    match (w.trim().parse::<u32>(), h.trim().parse::<u32>()) {
        (Ok(w), Ok(h)) if w > 0 && h > 0 => Ok((w, h)),
        _ => Err(format!("`{s}`: expected WIDTHxHEIGHT, e.g. 1280x1024")),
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
    let img = image::open(path).map_err(|e| CalibrateError::Image {
        path: path.to_owned(),
        reason: format!("cannot read the image: {e}"),
    })?;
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
}

/// The report as text, with the image names.
pub fn report_text(
    cal: &IntrinsicsCalibration,
    used: &[&ImageResult],
    missed: &[&ImageResult],
) -> String {
    let r: &IntrinsicsReport = &cal.report;
    let mut s = String::new();
    let name = |p: &Path| {
        p.file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
    };
    for m in missed {
        let _ = writeln!(s, "  {}: target not found", name(&m.path));
    }
    let _ = writeln!(s, "per-view reprojection RMS:");
    for (i, v) in used.iter().enumerate() {
        let rms = r.per_view_rms_px.get(i).copied().flatten();
        let tag = if r.rejected_views.contains(&i) {
            " REJECTED (outlier)"
        } else if rms.is_none() {
            " SKIPPED (degenerate view)"
        } else {
            ""
        };
        let rms = rms.map_or("-".to_owned(), |v| format!("{v:.3} px"));
        let _ = writeln!(s, "  {}: {rms}{tag}", name(&v.path));
    }
    let k = &cal.intrinsics;
    let d = cal.distortion.to_opencv();
    let _ = writeln!(
        s,
        "overall RMS {:.3} px over {} views ({} rejected), {} iterations",
        r.rms_px,
        used.len() - r.rejected_views.len(),
        r.rejected_views.len(),
        r.iterations
    );
    let _ = writeln!(
        s,
        "fx {:.3}  fy {:.3}  cx {:.3}  cy {:.3}  size {}x{}",
        k.fx(),
        k.fy(),
        k.cx(),
        k.cy(),
        cal.image_size.0,
        cal.image_size.1
    );
    let _ = writeln!(
        s,
        "distortion k1 {:.5}  k2 {:.5}  p1 {:.5}  p2 {:.5}  k3 {:.5}",
        d[0], d[1], d[2], d[3], d[4]
    );
    let cov = &r.coverage;
    let _ = writeln!(
        s,
        "coverage ({}x{} cells, target points per cell; `.` = none): {:.0} %",
        cov.grid.0,
        cov.grid.1,
        100.0 * cov.fraction
    );
    for row in 0..cov.grid.1 as usize {
        s.push_str("  |");
        for col in 0..cov.grid.0 as usize {
            match cov.counts.get(row * cov.grid.0 as usize + col) {
                Some(0) | None => s.push_str(&format!("{:>6}", ".")),
                Some(n) => s.push_str(&format!("{n:>6}")),
            }
        }
        s.push_str(" |\n");
    }
    for w in &r.warnings {
        let msg = match w {
            IntrinsicsWarning::PoorCoverage {
                fraction,
                empty_cells,
            } => format!(
                "the target covered only {:.0} % of the image (empty cells {empty_cells:?}): \
                 distortion there is extrapolated; add views with the target near those \
                 parts of the image",
                100.0 * fraction
            ),
            IntrinsicsWarning::ViewsRejected { views } => format!(
                "{} view(s) rejected as outliers: {}",
                views.len(),
                views
                    .iter()
                    .filter_map(|&i| used.get(i).map(|v| name(&v.path)))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            IntrinsicsWarning::ViewsSkipped { views } => format!(
                "{} degenerate view(s) skipped: {}",
                views.len(),
                views
                    .iter()
                    .filter_map(|&i| used.get(i).map(|v| name(&v.path)))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
            IntrinsicsWarning::NotConverged => {
                "the optimiser hit its iteration cap; the result may be inaccurate".to_owned()
            }
        };
        let _ = writeln!(s, "warning: {msg}");
    }
    s
}

/// `ocellus calibrate intrinsics`.
pub fn run(args: &IntrinsicsArgs) -> Result<(), CalibrateError> {
    if args.rows < 2 || args.cols < 2 {
        return Err(CalibrateError::Argument {
            flag: "rows/--cols",
            value: format!("{}x{}", args.rows, args.cols),
            reason: "the target needs at least 2 rows and 2 columns".into(),
        });
    }
    if !(args.spacing > 0.0 && args.spacing.is_finite()) {
        return Err(CalibrateError::Argument {
            flag: "spacing",
            value: args.spacing.to_string(),
            reason: "must be a positive distance in the calibration's unit".into(),
        });
    }
    if args.camera.is_empty() {
        return Err(CalibrateError::Argument {
            flag: "camera",
            value: String::new(),
            reason: "the camera needs a name".into(),
        });
    }
    // Read the existing output first: a malformed file is an error before any work.
    let existing = if args.out.exists() {
        Some(Calibration::load(&args.out)?)
    } else {
        None
    };
    let files = list_images(&args.images)?;
    let target = match args.target {
        Target::Circles => format!("{}x{} circle grid", args.rows, args.cols),
        Target::Chessboard => format!("chessboard with {}x{} inner corners", args.rows, args.cols),
    };
    let progress = Progress::new("detecting the target");
    let mut size: Option<(u32, u32)> = args.size;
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
        let pixels = match args.target {
            Target::Circles => find_circle_grid(&img, args.rows, args.cols),
            Target::Chessboard => find_chessboard(
                &img.view(),
                args.rows,
                args.cols,
                &ChessboardOptions::default(),
            )
            .ok()
            .flatten(),
        };
        results.push(ImageResult {
            path: path.clone(),
            pixels,
        });
    }
    progress.finish();
    let (used, missed): (Vec<&ImageResult>, Vec<&ImageResult>) =
        results.iter().partition(|r| r.pixels.is_some());
    let Some(size) = size.filter(|_| used.len() >= MIN_TARGET_VIEWS) else {
        return Err(CalibrateError::TooFewTargetViews {
            dir: args.images.clone(),
            target,
            found: used.len(),
            images: files.len(),
            required: MIN_TARGET_VIEWS,
        });
    };
    println!(
        "{target}: found in {} of {} images",
        used.len(),
        files.len()
    );
    let board = grid_board_points(args.rows, args.cols, args.spacing);
    let views: Vec<TargetView> = used
        .iter()
        .filter_map(|r| {
            r.pixels.as_ref().map(|p| TargetView {
                board: board.clone(),
                pixels: p.clone(),
            })
        })
        .collect();
    let cal =
        calibrate_intrinsics(&views, size, &IntrinsicsOptions::default()).map_err(|source| {
            CalibrateError::Intrinsics {
                camera: args.camera.clone(),
                source,
            }
        })?;
    print!("{}", report_text(&cal, &used, &missed));
    let camera = cal
        .camera(&args.camera)
        .map_err(|source| CalibrateError::Camera {
            camera: args.camera.clone(),
            source,
        })?;
    let mut out = existing.unwrap_or(Calibration {
        cameras: Vec::new(),
        metadata: toml::Table::new(),
    });
    match out.camera(&args.camera).map(|(i, c)| (i, *c.pose())) {
        Some((i, pose)) => out.cameras[i] = camera.with_pose(pose),
        None => out.cameras.push(camera),
    }
    insert_intrinsics(&mut out.metadata, &args.camera, &cal.report);
    out.save(&args.out)?;
    println!("wrote camera `{}` to {}", args.camera, args.out.display());
    Ok(())
}

//! Intrinsic calibration from views of a planar target.
//!
//! [`calibrate_intrinsics`]: per view a homography ([`super::homography`]), Zhang's
//! closed-form `K` ([`super::zhang`]) and board poses, then Levenberg–Marquardt over
//! `fx, fy, cx, cy` (optionally skew), the OpenCV distortion `k1, k2, p1, p2, k3` (each
//! group can be held at zero) and every view's board pose, minimising the pixel
//! reprojection error (analytic Jacobian, dense normal equations: 9 + 6·views unknowns).
//! Views whose RMS exceeds [`IntrinsicsOptions::outlier_view_factor`] × the median (and
//! [`OUTLIER_VIEW_FLOOR_PX`]) are dropped and the fit repeated. The report gives per-view
//! and overall RMS and the image coverage on a grid, with warnings the caller should show.

use nalgebra::{DMatrix, DVector, Point2, Point3, Vector3};

use super::homography::{HomographyError, homography};
use super::linalg::median;
use super::projection::CameraParams;
use super::zhang::{ZhangError, intrinsics_from_homographies, pose_from_homography};
use crate::camera::{CameraError, CameraModel, Intrinsics, Pose};
use crate::distortion::Distortion;

/// A view's RMS must also exceed this to be rejected as an outlier: 0.5 px, so that views
/// of a clean data set (all ~0.1–0.3 px) are never dropped for ordinary scatter.
pub const OUTLIER_VIEW_FLOOR_PX: f64 = 0.5;

/// Coverage below which [`IntrinsicsWarning::PoorCoverage`] is raised: 75 % of the grid
/// cells. Distortion is only constrained where corners were seen.
pub const MIN_COVERAGE_FRACTION: f64 = 0.75;

/// With fewer accepted views than this, `k3` is held at zero (unless the caller asked to
/// estimate it regardless): 8. `k3` only differs from `k1, k2` far out in the image, and
/// a handful of views fits it to noise (3 real views gave `k3 = −66`: 0.11 px on them,
/// 4.7 px on other views of the same camera).
pub const MIN_VIEWS_FOR_K3: usize = 8;

/// `k3` is held at zero when its standard deviation exceeds this: 0.5. A normal lens has
/// `|k3|` well below 1; an uncertainty of that order means the data cannot tell it from
/// `k1, k2`. (On OpenCV's 13-view stereo sample it is ±0.09 and ±0.02.)
pub const MAX_K3_STD: f64 = 0.5;

/// A calibration is refused when `fx` or `fy` is more uncertain than this fraction of its
/// value (one standard deviation): 2 %. A usable calibration has well under 0.5 %.
pub const MAX_FOCAL_REL_STD: f64 = 0.02;

/// A calibration is refused when the principal point is more uncertain than this fraction
/// of the image size (one standard deviation): 3 %.
pub const MAX_PRINCIPAL_REL_STD: f64 = 0.03;

/// One view of the planar target.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TargetView {
    /// Target points on the board plane `(X, Y)` (Z = 0), calibration units.
    pub board: Vec<Point2<f64>>,
    /// The detected pixels, same order.
    pub pixels: Vec<Point2<f64>>,
}

/// Options of [`calibrate_intrinsics`].
#[derive(Debug, Clone, PartialEq)]
pub struct IntrinsicsOptions {
    /// Hold skew at zero (default: modern sensors have square-grid pixels).
    pub fix_skew: bool,
    /// Hold `k3` at zero (default false: estimate all five like OpenCV).
    pub fix_k3: bool,
    /// When `k3` is not fixed: hold it at zero anyway if the data cannot determine it
    /// (fewer than [`MIN_VIEWS_FOR_K3`] views, poor coverage, or a standard deviation
    /// above [`MAX_K3_STD`]), as OpenCV users do with `CALIB_FIX_K3`. Default true.
    pub guard_k3: bool,
    /// Hold `p1, p2` at zero.
    pub fix_tangential: bool,
    /// Hold all distortion at zero (a pinhole fit).
    pub fix_distortion: bool,
    /// LM iterations per fit.
    pub max_iterations: usize,
    /// A view is an outlier when its RMS exceeds this × the median view RMS (and
    /// [`OUTLIER_VIEW_FLOOR_PX`]). 3: clearly separated from ordinary scatter.
    pub outlier_view_factor: f64,
    /// Coverage grid `(columns, rows)`; 4×4 by default.
    pub coverage_grid: (u32, u32),
    /// Refine each homography on the pixel error before Zhang's step.
    pub refine_homographies: bool,
}

impl Default for IntrinsicsOptions {
    fn default() -> Self {
        IntrinsicsOptions {
            fix_skew: true,
            fix_k3: false,
            guard_k3: true,
            fix_tangential: false,
            fix_distortion: false,
            max_iterations: 100,
            outlier_view_factor: 3.0,
            coverage_grid: (4, 4),
            refine_homographies: true,
        }
    }
}

/// Why an intrinsic calibration failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum IntrinsicsError {
    /// Too few usable views.
    #[error(
        "{usable} usable view(s) of {given}; at least {required} are needed — record more \
         views of the target, tilted differently"
    )]
    TooFewViews {
        /// Views with a valid homography.
        usable: usize,
        /// Views given.
        given: usize,
        /// Minimum.
        required: usize,
    },
    /// A view's homography failed.
    #[error("view {view}: {source}")]
    Homography {
        /// View index.
        view: usize,
        /// Why.
        source: HomographyError,
    },
    /// Zhang's closed form failed.
    #[error(
        "closed-form intrinsics: {0} — the views do not determine the camera; record views \
         of the target tilted 20–45° in different directions"
    )]
    Zhang(#[from] ZhangError),
    /// The image size is zero.
    #[error("image size {width}x{height} is invalid")]
    InvalidSize {
        /// Width.
        width: u32,
        /// Height.
        height: u32,
    },
    /// An option is out of range.
    #[error("intrinsics option {field} is invalid: {reason}")]
    InvalidOption {
        /// Field.
        field: &'static str,
        /// Why.
        reason: &'static str,
    },
    /// The refined parameters are not a valid camera.
    #[error("refined intrinsics are invalid: {0}")]
    Camera(#[from] CameraError),
    /// The fit's normal equations are singular (or a target point does not project): the
    /// views do not determine the camera at all.
    #[error(
        "the views do not determine the camera (the fit is singular) — record more views of \
         the target, tilted 20–45° in different directions and covering the whole image"
    )]
    Singular,
    /// The data does not determine the camera: a parameter's uncertainty is absurd.
    #[error(
        "the views do not determine {parameter}: {value:.2} ± {std_dev:.2} (more than \
         {limit}) — record more views of the target, tilted 20–45° in different directions \
         and covering the whole image"
    )]
    Undetermined {
        /// The parameter, e.g. `fx`.
        parameter: &'static str,
        /// Its value.
        value: f64,
        /// Its standard deviation.
        std_dev: f64,
        /// The limit exceeded, in words.
        limit: String,
    },
}

/// Something the user should know about an otherwise successful calibration.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum IntrinsicsWarning {
    /// The target's points cover too little of the image: distortion is extrapolated in
    /// the empty cells (listed as `(column, row)` of the coverage grid).
    PoorCoverage {
        /// Fraction of cells hit.
        fraction: f64,
        /// The empty cells.
        empty_cells: Vec<(u32, u32)>,
    },
    /// Views were rejected as outliers (listed by index).
    ViewsRejected {
        /// The views.
        views: Vec<usize>,
    },
    /// Views were unusable (degenerate homography) and skipped.
    ViewsSkipped {
        /// The views.
        views: Vec<usize>,
    },
    /// The optimiser hit its iteration cap.
    NotConverged,
    /// `k3` was held at zero because the data could not determine it.
    K3Fixed {
        /// Why, e.g. `only 5 views`.
        reason: String,
    },
}

/// One standard deviation of each estimated parameter, from the covariance of the final
/// fit (`σ² (JᵀJ)⁻¹`, `σ²` the residual variance per coordinate); `None` for a
/// parameter held fixed.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct IntrinsicsStdDev {
    /// Focal length x, pixels.
    pub fx: f64,
    /// Focal length y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Skew, pixels.
    pub skew: Option<f64>,
    /// Distortion in OpenCV order `k1, k2, p1, p2, k3`.
    pub distortion: [Option<f64>; 5],
}

/// Image coverage of the accepted views' points.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Coverage {
    /// Grid `(columns, rows)`.
    pub grid: (u32, u32),
    /// Points per cell, row-major.
    pub counts: Vec<usize>,
    /// Fraction of cells with at least one point.
    pub fraction: f64,
}

/// The quality report of an intrinsic calibration.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct IntrinsicsReport {
    /// Per input view: RMS reprojection error, pixels (`None` if unusable; for rejected
    /// views the RMS when rejected).
    pub per_view_rms_px: Vec<Option<f64>>,
    /// RMS over all points of the accepted views, pixels.
    pub rms_px: f64,
    /// Views rejected as outliers.
    pub rejected_views: Vec<usize>,
    /// Image coverage.
    pub coverage: Coverage,
    /// LM iterations over all fits.
    pub iterations: usize,
    /// Warnings to show.
    pub warnings: Vec<IntrinsicsWarning>,
    /// The parameters' standard deviations.
    pub std_dev: IntrinsicsStdDev,
}

/// The result of [`calibrate_intrinsics`].
#[derive(Debug, Clone, PartialEq)]
pub struct IntrinsicsCalibration {
    /// The camera matrix.
    pub intrinsics: Intrinsics,
    /// The lens distortion.
    pub distortion: Distortion,
    /// Image size `(width, height)`.
    pub image_size: (u32, u32),
    /// Per input view: the board pose (board → camera), `None` for unusable or rejected
    /// views.
    pub view_poses: Vec<Option<Pose>>,
    /// The quality report.
    pub report: IntrinsicsReport,
}

impl IntrinsicsCalibration {
    /// A camera model with these intrinsics at the identity pose.
    pub fn camera(&self, name: &str) -> Result<CameraModel, CameraError> {
        CameraModel::new(
            name,
            self.image_size,
            self.intrinsics,
            self.distortion,
            Pose::identity(),
        )
    }
}

/// Which global parameters are free: indices into `[fx, fy, cx, cy, skew]` and
/// `[k1, k2, p1, p2, k3]`.
struct Free {
    k: Vec<usize>,
    dist: Vec<usize>,
}

impl Free {
    fn new(o: &IntrinsicsOptions) -> Self {
        let mut k = vec![0, 1, 2, 3];
        if !o.fix_skew {
            k.push(4);
        }
        let mut dist = Vec::new();
        if !o.fix_distortion {
            dist.extend([0, 1]);
            if !o.fix_tangential {
                dist.extend([2, 3]);
            }
            if !o.fix_k3 {
                dist.push(4);
            }
        }
        Free { k, dist }
    }
    fn global(&self) -> usize {
        self.k.len() + self.dist.len()
    }
}

struct Fit {
    k: [f64; 5],
    dist: [f64; 5],
    poses: Vec<(nalgebra::Matrix3<f64>, Vector3<f64>)>,
    iterations: usize,
    converged: bool,
}

fn params(
    k: &[f64; 5],
    dist: &[f64; 5],
    pose: &(nalgebra::Matrix3<f64>, Vector3<f64>),
) -> CameraParams {
    CameraParams {
        k: *k,
        dist: *dist,
        r: pose.0,
        t: pose.1,
    }
}

fn board3(p: &Point2<f64>) -> Point3<f64> {
    Point3::new(p.x, p.y, 0.0)
}

fn cost(fit: &Fit, views: &[&TargetView]) -> f64 {
    let mut c = 0.0;
    for (v, pose) in views.iter().zip(&fit.poses) {
        let cam = params(&fit.k, &fit.dist, pose);
        for (b, px) in v.board.iter().zip(&v.pixels) {
            match cam.project(&board3(b)) {
                Some(p) => c += (p - px).norm_squared(),
                None => return f64::INFINITY,
            }
        }
    }
    if c.is_finite() { c } else { f64::INFINITY }
}

fn view_rms(
    k: &[f64; 5],
    dist: &[f64; 5],
    pose: &(nalgebra::Matrix3<f64>, Vector3<f64>),
    v: &TargetView,
) -> f64 {
    let cam = params(k, dist, pose);
    let s: f64 = v
        .board
        .iter()
        .zip(&v.pixels)
        .map(|(b, px)| {
            cam.project(&board3(b))
                .map_or(f64::INFINITY, |p| (p - px).norm_squared())
        })
        .sum();
    (s / v.board.len().max(1) as f64).sqrt()
}

/// `JᵀJ` and `Jᵀr` over the free globals and all poses; `None` if a point does not
/// project.
fn normal_equations(
    fit: &Fit,
    views: &[&TargetView],
    free: &Free,
) -> Option<(DMatrix<f64>, DVector<f64>)> {
    let ng = free.global();
    let n = ng + 6 * views.len();
    let mut a = DMatrix::<f64>::zeros(n, n);
    let mut g = DVector::<f64>::zeros(n);
    let mut idx: Vec<usize> = Vec::with_capacity(ng + 6);
    for (vi, (v, pose)) in views.iter().zip(&fit.poses).enumerate() {
        let cam = params(&fit.k, &fit.dist, pose);
        idx.clear();
        idx.extend(0..ng);
        idx.extend((0..6).map(|i| ng + 6 * vi + i));
        for (b, px) in v.board.iter().zip(&v.pixels) {
            let j = cam.project_with_jacobian(&board3(b))?;
            let r = j.pixel - px;
            let mut row = DMatrix::<f64>::zeros(2, ng + 6);
            for (c, &k) in free.k.iter().enumerate() {
                row.set_column(c, &j.d_k.column(k));
            }
            for (c, &d) in free.dist.iter().enumerate() {
                row.set_column(free.k.len() + c, &j.d_dist.column(d));
            }
            for c in 0..6 {
                row.set_column(ng + c, &j.d_pose.column(c));
            }
            let jtj = row.transpose() * &row;
            let jtr = row.transpose() * DVector::from_column_slice(r.as_slice());
            for (p, &ip) in idx.iter().enumerate() {
                g[ip] += jtr[p];
                for (q, &iq) in idx.iter().enumerate() {
                    a[(ip, iq)] += jtj[(p, q)];
                }
            }
        }
    }
    Some((a, g))
}

/// The free parameters' standard deviations at `fit` (see [`IntrinsicsStdDev`]); `None`
/// when the normal matrix is singular or there are no spare degrees of freedom.
fn std_devs(fit: &Fit, views: &[&TargetView], free: &Free) -> Option<IntrinsicsStdDev> {
    let (a, _) = normal_equations(fit, views, free)?;
    let points: usize = views.iter().map(|v| v.board.len()).sum();
    let dof = (2 * points).checked_sub(a.nrows()).filter(|&d| d > 0)?;
    let sigma2 = cost(fit, views) / dof as f64;
    let inv = a.cholesky()?.inverse();
    let sd = |i: usize| (sigma2 * inv[(i, i)]).max(0.0).sqrt();
    let mut k = [None; 5];
    for (c, &i) in free.k.iter().enumerate() {
        k[i] = Some(sd(c));
    }
    let mut distortion = [None; 5];
    for (c, &i) in free.dist.iter().enumerate() {
        distortion[i] = Some(sd(free.k.len() + c));
    }
    Some(IntrinsicsStdDev {
        fx: k[0]?,
        fy: k[1]?,
        cx: k[2]?,
        cy: k[3]?,
        skew: k[4],
        distortion,
    })
}

/// Levenberg–Marquardt over the free globals and all poses.
fn refine(fit: &mut Fit, views: &[&TargetView], free: &Free, max_iterations: usize) {
    let ng = free.global();
    let n = ng + 6 * views.len();
    let mut current = cost(fit, views);
    let mut lambda = 1e-3;
    for _ in 0..max_iterations {
        fit.iterations += 1;
        let Some((a, g)) = normal_equations(fit, views, free) else {
            return;
        };
        let mut damped = a.clone();
        for i in 0..n {
            damped[(i, i)] += lambda * a[(i, i)].max(1e-12);
        }
        let Some(chol) = damped.cholesky() else {
            lambda *= 10.0;
            if lambda > 1e12 {
                return;
            }
            continue;
        };
        let step = chol.solve(&(-&g));
        let mut cand = Fit {
            k: fit.k,
            dist: fit.dist,
            poses: fit.poses.clone(),
            iterations: 0,
            converged: false,
        };
        for (c, &k) in free.k.iter().enumerate() {
            cand.k[k] += step[c];
        }
        for (c, &d) in free.dist.iter().enumerate() {
            cand.dist[d] += step[free.k.len() + c];
        }
        for (vi, pose) in cand.poses.iter_mut().enumerate() {
            let o = ng + 6 * vi;
            let om = Vector3::new(step[o], step[o + 1], step[o + 2]);
            let ta = Vector3::new(step[o + 3], step[o + 4], step[o + 5]);
            let mut p = params(&fit.k, &fit.dist, pose);
            p.apply_pose_step(&om, &ta);
            *pose = (p.r, p.t);
        }
        let c = if cand.k[0] > 0.0 && cand.k[1] > 0.0 {
            cost(&cand, views)
        } else {
            f64::INFINITY
        };
        if c < current {
            let done = current - c <= 1e-12 * current;
            fit.k = cand.k;
            fit.dist = cand.dist;
            fit.poses = cand.poses;
            current = c;
            lambda = (lambda / 10.0).max(1e-12);
            if done {
                fit.converged = true;
                return;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e12 {
                fit.converged = true;
                return;
            }
        }
    }
}

fn coverage(views: &[&TargetView], size: (u32, u32), grid: (u32, u32)) -> Coverage {
    let (gc, gr) = grid;
    let mut counts = vec![0usize; (gc * gr) as usize];
    for v in views {
        for p in &v.pixels {
            let cx = ((p.x + 0.5) / f64::from(size.0) * f64::from(gc)).floor();
            let cy = ((p.y + 0.5) / f64::from(size.1) * f64::from(gr)).floor();
            if cx >= 0.0 && cy >= 0.0 && cx < f64::from(gc) && cy < f64::from(gr) {
                counts[(cy as u32 * gc + cx as u32) as usize] += 1;
            }
        }
    }
    let hit = counts.iter().filter(|&&c| c > 0).count();
    Coverage {
        grid,
        fraction: hit as f64 / counts.len().max(1) as f64,
        counts,
    }
}

/// Calibrates the intrinsics of one camera of `image_size` from views of a planar target.
/// Needs at least 3 usable views (2 with `fix_skew`).
pub fn calibrate_intrinsics(
    views: &[TargetView],
    image_size: (u32, u32),
    opts: &IntrinsicsOptions,
) -> Result<IntrinsicsCalibration, IntrinsicsError> {
    if image_size.0 == 0 || image_size.1 == 0 {
        return Err(IntrinsicsError::InvalidSize {
            width: image_size.0,
            height: image_size.1,
        });
    }
    if !(opts.outlier_view_factor > 1.0) {
        return Err(IntrinsicsError::InvalidOption {
            field: "outlier_view_factor",
            reason: "must be greater than 1",
        });
    }
    if opts.coverage_grid.0 == 0 || opts.coverage_grid.1 == 0 {
        return Err(IntrinsicsError::InvalidOption {
            field: "coverage_grid",
            reason: "both dimensions must be positive",
        });
    }
    let required = if opts.fix_skew { 2 } else { 3 };
    let mut warnings = Vec::new();
    let mut usable = Vec::new();
    let mut hs = Vec::new();
    let mut skipped = Vec::new();
    for (i, v) in views.iter().enumerate() {
        match homography(&v.board, &v.pixels, opts.refine_homographies) {
            Ok(h) => {
                usable.push(i);
                hs.push(h);
            }
            Err(HomographyError::Degenerate) => skipped.push(i),
            Err(source) => return Err(IntrinsicsError::Homography { view: i, source }),
        }
    }
    if !skipped.is_empty() {
        warnings.push(IntrinsicsWarning::ViewsSkipped { views: skipped });
    }
    if usable.len() < required {
        return Err(IntrinsicsError::TooFewViews {
            usable: usable.len(),
            given: views.len(),
            required,
        });
    }
    let k0 = intrinsics_from_homographies(&hs, image_size, opts.fix_skew)?;
    let mut k = [k0[(0, 0)], k0[(1, 1)], k0[(0, 2)], k0[(1, 2)], k0[(0, 1)]];
    if opts.fix_skew {
        k[4] = 0.0;
    }
    let mut poses = Vec::with_capacity(hs.len());
    for h in &hs {
        poses.push(pose_from_homography(&k0, h).ok_or(ZhangError::Degenerate {
            reason: "board pose from homography",
        })?);
    }
    let mut free = Free::new(opts);
    let mut fit = Fit {
        k,
        dist: [0.0; 5],
        poses,
        iterations: 0,
        converged: false,
    };
    let mut active = usable.clone();
    let mut per_view_rms_px = vec![None; views.len()];
    let mut rejected = Vec::new();
    for _round in 0..5 {
        let vs: Vec<&TargetView> = active.iter().map(|&i| &views[i]).collect();
        fit.converged = false;
        refine(&mut fit, &vs, &free, opts.max_iterations);
        let rms: Vec<f64> = active
            .iter()
            .zip(&fit.poses)
            .map(|(&i, p)| view_rms(&fit.k, &fit.dist, p, &views[i]))
            .collect();
        for (&i, r) in active.iter().zip(&rms) {
            per_view_rms_px[i] = Some(*r);
        }
        let mut sorted = rms.clone();
        let med = median(&mut sorted).unwrap_or(0.0);
        let limit = (opts.outlier_view_factor * med).max(OUTLIER_VIEW_FLOOR_PX);
        let bad: Vec<usize> = (0..active.len()).filter(|&j| !(rms[j] <= limit)).collect();
        if bad.is_empty() || active.len() - bad.len() < required.max(3) {
            break;
        }
        for &j in bad.iter().rev() {
            rejected.push(active.remove(j));
            fit.poses.remove(j);
        }
    }
    rejected.sort_unstable();
    if !rejected.is_empty() {
        warnings.push(IntrinsicsWarning::ViewsRejected {
            views: rejected.clone(),
        });
    }
    let vs: Vec<&TargetView> = active.iter().map(|&i| &views[i]).collect();
    let cov = coverage(&vs, image_size, opts.coverage_grid);
    if cov.fraction < MIN_COVERAGE_FRACTION {
        let (gc, _) = cov.grid;
        let empty_cells = cov
            .counts
            .iter()
            .enumerate()
            .filter(|(_, c)| **c == 0)
            .map(|(i, _)| (i as u32 % gc, i as u32 / gc))
            .collect();
        warnings.push(IntrinsicsWarning::PoorCoverage {
            fraction: cov.fraction,
            empty_cells,
        });
    }
    // The lens guard: hold k3 at zero when the data cannot determine it.
    if opts.guard_k3 && !opts.fix_k3 && !opts.fix_distortion {
        let k3_sd = std_devs(&fit, &vs, &free).and_then(|sd| sd.distortion[4]);
        let reason = if vs.len() < MIN_VIEWS_FOR_K3 {
            Some(format!(
                "only {} views, a free k3 needs {MIN_VIEWS_FOR_K3}",
                vs.len()
            ))
        } else if cov.fraction < MIN_COVERAGE_FRACTION {
            Some(format!(
                "the target covered only {:.0} % of the image",
                100.0 * cov.fraction
            ))
        } else {
            match k3_sd {
                Some(sd) if sd <= MAX_K3_STD => None,
                Some(sd) => Some(format!(
                    "k3 = {:.3} ± {sd:.3} is not determined by the views",
                    fit.dist[4]
                )),
                None => Some("k3 is not determined by the views".to_owned()),
            }
        };
        if let Some(reason) = reason {
            free = Free::new(&IntrinsicsOptions {
                fix_k3: true,
                ..opts.clone()
            });
            fit.dist[4] = 0.0;
            fit.converged = false;
            refine(&mut fit, &vs, &free, opts.max_iterations);
            for (&i, p) in active.iter().zip(&fit.poses) {
                per_view_rms_px[i] = Some(view_rms(&fit.k, &fit.dist, p, &views[i]));
            }
            warnings.push(IntrinsicsWarning::K3Fixed { reason });
        }
    }
    if !fit.converged {
        warnings.push(IntrinsicsWarning::NotConverged);
    }
    let total_points: usize = vs.iter().map(|v| v.board.len()).sum();
    let rms_px = (cost(&fit, &vs) / total_points.max(1) as f64).sqrt();
    // Refuse a camera the views do not determine rather than write it.
    let std_dev = std_devs(&fit, &vs, &free).ok_or(IntrinsicsError::Singular)?;
    let (w, h) = (f64::from(image_size.0), f64::from(image_size.1));
    for (parameter, value, sd, limit, what) in [
        (
            "fx",
            fit.k[0],
            std_dev.fx,
            MAX_FOCAL_REL_STD * fit.k[0],
            "of its value",
        ),
        (
            "fy",
            fit.k[1],
            std_dev.fy,
            MAX_FOCAL_REL_STD * fit.k[1],
            "of its value",
        ),
        (
            "cx",
            fit.k[2],
            std_dev.cx,
            MAX_PRINCIPAL_REL_STD * w,
            "of the image width",
        ),
        (
            "cy",
            fit.k[3],
            std_dev.cy,
            MAX_PRINCIPAL_REL_STD * h,
            "of the image height",
        ),
    ] {
        if !(sd <= limit) {
            let fraction = if parameter.starts_with('f') {
                MAX_FOCAL_REL_STD
            } else {
                MAX_PRINCIPAL_REL_STD
            };
            return Err(IntrinsicsError::Undetermined {
                parameter,
                value,
                std_dev: sd,
                limit: format!("{:.0} % {what}", 100.0 * fraction),
            });
        }
    }
    let intrinsics = Intrinsics::new(fit.k[0], fit.k[1], fit.k[2], fit.k[3], fit.k[4])?;
    let mut view_poses = vec![None; views.len()];
    for (&i, (r, t)) in active.iter().zip(&fit.poses) {
        view_poses[i] = Pose::from_matrix(*r, *t).ok();
    }
    Ok(IntrinsicsCalibration {
        intrinsics,
        distortion: Distortion::from_opencv(fit.dist),
        image_size,
        view_poses,
        report: IntrinsicsReport {
            per_view_rms_px,
            rms_px,
            rejected_views: rejected,
            coverage: cov,
            iterations: fit.iterations,
            warnings,
            std_dev,
        },
    })
}

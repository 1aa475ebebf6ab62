//! Cross-camera correspondence of identical markers.
//!
//! Markers are identical dots: which detection in camera A is which in camera B is
//! unknown, detections may be false (reflections) and markers may be occluded. Given one
//! list of raw-pixel detections per camera, [`Matcher::solve`] returns 3-D points, each with
//! the `(camera, detection)` pairs it used:
//!
//! 1. Every detection is undistorted once (detections outside the lens model's valid
//!    region are skipped and counted), turned into a world ray, and put in its camera's
//!    pixel grid (16 px cells).
//! 2. **Epipolar gate**: for each camera pair, best-conditioned pairs first, detection
//!    pairs whose epipolar distance is below `epipolar_gate_px` seed a two-view hypothesis
//!    (DLT). The candidates come from an index of the second camera's detections by the
//!    angle of their epipolar plane around the baseline (`epipolar.rs`), not from every
//!    detection pair; per detection and pair the [`SEEDS_PER_DETECTION`] nearest to the
//!    line are grown, and a seed whose point lies well outside the volume is dropped.
//! 3. **Hypotheses over camera subsets**: each seed is projected into every other camera
//!    and takes the nearest detection within `reprojection_gate_px`; the grown set is
//!    re-triangulated and views whose reprojection error exceeds `max_error_px` are
//!    dropped, worst first, while two remain. Identical view sets are merged. The
//!    detections of a hypothesis with ≥ 4 views seed nothing more (they may still join
//!    other hypotheses), so a marker is grown about once, not once per camera pair: the
//!    work grows with the markers, not with the pairs times the detection pairs.
//! 4. **Greedy assignment, best first**, in two phases. First the points of ≥ 3 views,
//!    ranked by number of views (more is better), then by RMS reprojection error; each
//!    detection is used at most once. A hypothesis some of whose detections a better
//!    point took keeps its other views and is re-evaluated on them: the blob where two
//!    markers merge in one camera goes to one of them, and the other is still
//!    triangulated from the cameras that saw it apart. Then the two-view candidates.
//! 5. **Two-view points and ghosts**: with two cameras, two-view points are taken by
//!    error like the rest. With more, a two-view point may be a marker hidden from the
//!    other cameras (occlusion is the normal case) or a ghost of two unrelated
//!    detections; each candidate is weighed on the evidence (`correspondence/evidence.rs`:
//!    the epipolar density inside the volume, its reprojection χ², the free detections
//!    left, and each camera that should see it and does not, at `occlusion_prior`) and
//!    taken while the odds favour a marker and no rival sharing a detection is nearly as
//!    likely. Any point with a view error above `max_error_px`, and, when a tracking
//!    volume is given, any point outside it, is rejected.
//!
//! Output order is deterministic: by the first `(camera, detection)` pair of each point.
//! [`Matcher::solve`] allocates nothing once its buffers have reached the frame's size:
//! [`Matcher::reserve`] sizes them up front for a detection count per camera (the fusion
//! pipeline reserves for the detector's `max_detections`); beyond it they grow once to the
//! new high-water mark and are reused from then on (`engine/tests/no_allocation.rs`
//! counts both the demo scene and 100 markers in 4 cameras).

use arrayvec::ArrayVec;
use nalgebra::{Matrix3, Point2, Vector2, Vector3};

use crate::camera::CameraModel;
use crate::dlt::{self, DltOptions, MAX_VIEWS, NormalisedView, Triangulation};

mod epipolar;
mod evidence;
mod grid;

use epipolar::{Basis, EpipolarIndex};
use grid::PixelGrid;

/// Index of "no detection".
const NONE: u16 = u16::MAX;

/// Most detections one camera may contribute per frame.
pub const MAX_DETECTIONS_PER_CAMERA: usize = 4096;

/// The default largest reprojection error a point may keep, pixels: 2.
pub const DEFAULT_MAX_ERROR_PX: f64 = 2.0;

/// The default largest epipolar distance of a matched pair, pixels: 2 (~10σ of a 0.2 px
/// detector on a good rig; tight, because with two cameras a wider gate lets more ghost
/// pairs through — a demo run with 4 px swapped an identity).
pub const DEFAULT_EPIPOLAR_GATE_PX: f64 = 2.0;

/// The default false detections expected per camera and frame: 2.
pub const DEFAULT_FALSE_PER_CAMERA: f64 = 2.0;

/// The default probability that a marker in a camera's view is hidden from it: 0.2.
pub const DEFAULT_OCCLUSION_PRIOR: f64 = 0.2;

/// With a recorded calibration residual `r` (per-camera reprojection RMS), the largest
/// reprojection error kept is at least this many `r`: 4 (a true point's error is rarely
/// beyond 4 RMS; real calibrations have `r` of 0.3–1.5 px, where a fixed 2 px dropped
/// good points).
pub const RESIDUAL_GATE_FACTOR: f64 = 4.0;

/// With a recorded residual `r`, the epipolar gate is at least this many `r`: 8. A true
/// pair's distance from the epipolar line is about the sum of its two reprojection
/// errors, so this is twice the reprojection gate's factor: a pair whose point would
/// pass the reprojection test at `4 r` is not refused before it is triangulated.
pub const RESIDUAL_EPIPOLAR_FACTOR: f64 = 8.0;

/// The matcher's two gates, from what the user gave and the calibration's own residual:
/// `(max_error_px, epipolar_gate_px)`.
///
/// - `max_error_px`: as given, else the larger of [`DEFAULT_MAX_ERROR_PX`] and
///   [`RESIDUAL_GATE_FACTOR`] × the residual (when recorded);
/// - `epipolar_gate_px`: as given, else the larger of [`DEFAULT_EPIPOLAR_GATE_PX`],
///   [`RESIDUAL_EPIPOLAR_FACTOR`] × the residual, and — when `max_error_px` was given —
///   twice it (widening the reprojection gate by hand widens the pair gate with it).
pub fn gates(
    max_error_px: Option<f64>,
    epipolar_gate_px: Option<f64>,
    residual_px: Option<f64>,
) -> (f64, f64) {
    let residual = residual_px.filter(|r| r.is_finite() && *r >= 0.0);
    let max_error = max_error_px.unwrap_or_else(|| {
        residual.map_or(DEFAULT_MAX_ERROR_PX, |r| {
            DEFAULT_MAX_ERROR_PX.max(RESIDUAL_GATE_FACTOR * r)
        })
    });
    let epipolar = epipolar_gate_px.unwrap_or_else(|| {
        let mut g = DEFAULT_EPIPOLAR_GATE_PX;
        if let Some(r) = residual {
            g = g.max(RESIDUAL_EPIPOLAR_FACTOR * r);
        }
        if let Some(m) = max_error_px {
            g = g.max(2.0 * m);
        }
        g
    });
    (max_error, epipolar)
}

/// Options of the matcher.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CorrespondenceOptions {
    /// Largest epipolar distance for a seed pair, pixels. Default 2 px
    /// ([`DEFAULT_EPIPOLAR_GATE_PX`]); [`gates`] widens it for a rough calibration.
    pub epipolar_gate_px: f64,
    /// Search radius around a hypothesis' projection in further cameras, pixels.
    pub reprojection_gate_px: f64,
    /// Largest per-view reprojection error kept in a point, pixels.
    pub max_error_px: f64,
    /// Fewest views a point needs (≥ 2).
    pub min_views: usize,
    /// A two-view point visible to at least this many other cameras that saw nothing near
    /// it is rejected outright, whatever its evidence. `None` (the default): no such veto;
    /// occlusion is the normal case, and the evidence (`correspondence/evidence.rs`) weighs
    /// each camera that missed it by [`CorrespondenceOptions::occlusion_prior`].
    pub max_unexplained_views: Option<usize>,
    /// False detections (reflections) expected per camera and frame, for the two-view
    /// evidence: default 2. More makes a lone two-view point less likely to be a marker.
    pub false_per_camera: f64,
    /// Probability that a marker inside a camera's view is hidden from it, for the
    /// two-view evidence: default 0.2. Each camera that should see a two-view point and
    /// does not multiplies its odds by this.
    pub occlusion_prior: f64,
    /// The tracking volume, if known: points outside it are ghosts. Two false detections
    /// that happen to lie on each other's epipolar lines meet somewhere only those two
    /// cameras see; a volume bound is the only geometric test left for them.
    pub volume: Option<TrackingVolume>,
    /// Options of the linear solve.
    pub dlt: DltOptions,
}

/// An axis-aligned box in the world frame, in the calibration's unit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrackingVolume {
    /// Minimum corner.
    pub min: nalgebra::Point3<f64>,
    /// Maximum corner.
    pub max: nalgebra::Point3<f64>,
}

impl TrackingVolume {
    /// Whether `p` lies inside (boundary included).
    pub fn contains(&self, p: &nalgebra::Point3<f64>) -> bool {
        (0..3).all(|k| p[k] >= self.min[k] && p[k] <= self.max[k])
    }
}

impl Default for CorrespondenceOptions {
    fn default() -> Self {
        let (max_error_px, epipolar_gate_px) = gates(None, None, None);
        CorrespondenceOptions {
            epipolar_gate_px,
            reprojection_gate_px: 3.0,
            max_error_px,
            min_views: 2,
            max_unexplained_views: None,
            false_per_camera: DEFAULT_FALSE_PER_CAMERA,
            occlusion_prior: DEFAULT_OCCLUSION_PRIOR,
            volume: None,
            dlt: DltOptions::default(),
        }
    }
}

impl CorrespondenceOptions {
    /// These options with the two gates of [`gates`] (`max_error_px`, `epipolar_gate_px`),
    /// and the search radius in further cameras widened to at least `max_error_px`.
    pub fn with_gates(self, (max_error_px, epipolar_gate_px): (f64, f64)) -> Self {
        CorrespondenceOptions {
            max_error_px,
            epipolar_gate_px,
            reprojection_gate_px: self.reprojection_gate_px.max(max_error_px),
            ..self
        }
    }
}

/// Why correspondence could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CorrespondenceError {
    /// Fewer than two cameras, or more than [`MAX_VIEWS`].
    #[error("{cameras} cameras given; correspondence needs 2 to {MAX_VIEWS}")]
    CameraCount {
        /// Number of cameras.
        cameras: usize,
    },
    /// An option is out of range.
    #[error("option {field} = {value} is invalid: {reason}")]
    InvalidOption {
        /// Which option.
        field: &'static str,
        /// Its value.
        value: f64,
        /// Why.
        reason: &'static str,
    },
    /// The tracking volume is empty or not finite along an axis.
    #[error(
        "tracking volume: {axis}min = {min}, {axis}max = {max}: need finite {axis}min < {axis}max"
    )]
    InvalidVolume {
        /// `x`, `y` or `z`.
        axis: &'static str,
        /// The volume's minimum along it.
        min: f64,
        /// Its maximum.
        max: f64,
    },
    /// The number of detection lists differs from the number of cameras.
    #[error("{lists} detection lists given for {cameras} cameras")]
    ListCount {
        /// Lists given.
        lists: usize,
        /// Cameras.
        cameras: usize,
    },
    /// A camera has more detections than [`MAX_DETECTIONS_PER_CAMERA`].
    #[error(
        "camera '{camera}': {count} detections exceed the limit of {MAX_DETECTIONS_PER_CAMERA}"
    )]
    TooManyDetections {
        /// Camera name.
        camera: String,
        /// Number of detections.
        count: usize,
    },
    /// A detection is NaN or infinite.
    #[error("camera '{camera}': detection {index} ({x}, {y}) is not finite")]
    NonFiniteDetection {
        /// Camera name.
        camera: String,
        /// Index in that camera's list.
        index: usize,
        /// x.
        x: f64,
        /// y.
        y: f64,
    },
}

/// A 3-D point found by correspondence.
#[derive(Debug, Clone, PartialEq)]
pub struct MatchedPoint {
    /// The point and its per-view reprojection errors (in `views` order).
    pub triangulation: Triangulation,
    /// `(camera index, detection index)` pairs, by ascending camera index.
    pub views: ArrayVec<(u16, u16), MAX_VIEWS>,
    /// The variance of the point along its worst direction per px² of detection noise,
    /// unit²/px², from its views' geometry (the largest eigenvalue of `(Σ Jᵀ J)⁻¹`, `J` the
    /// pinhole projection's Jacobian in each view): multiply by the detector's noise² for
    /// the point's variance. A two-view point is far less certain in depth than a
    /// four-view one; the tracker weighs it by this. Infinite when degenerate.
    pub dilution: f64,
    /// The track whose prediction found this point ([`Matcher::solve_guided`]); 0 when
    /// the combinatorial search found it.
    pub track: u32,
}

/// A confirmed track's prediction for [`Matcher::solve_guided`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Guide {
    /// The track's ID (≠ 0).
    pub track: u32,
    /// Predicted position at the frame's stamp, world frame.
    pub position: nalgebra::Point3<f64>,
    /// Per-axis standard deviation of the prediction, unit.
    pub sigma: f64,
}

/// A guided detection is searched for within this many pixels of the prediction's
/// projection at most: 20. A track less certain than that is no guide in that camera.
pub const GUIDE_MAX_RADIUS_PX: f64 = 20.0;

/// `√χ²₂(0.999)`: the image gate around a prediction, in standard deviations.
const GUIDE_GATE_SIGMAS: f64 = 3.717;

/// `χ²₃(0.999)`: the 3-D gate of a guided point around its prediction (as the tracker's
/// `gate_chi2`).
const GUIDE_GATE_CHI2_3D: f64 = 16.27;

/// Claim of a detection by no guide, and by more than one.
const UNCLAIMED: u32 = 0;
const CONTESTED: u32 = u32::MAX;

/// What one [`Matcher::solve`] call saw, for diagnostics.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct MatchStats {
    /// Detections outside their lens model's valid region (skipped).
    pub undistort_failures: usize,
    /// Seed pairs that passed the epipolar gate.
    pub seeds: usize,
    /// Exact epipolar tests made: the candidate pairs the epipolar index gave.
    pub pair_tests: usize,
    /// Seeds grown into hypotheses (each projects into every camera and runs a DLT or
    /// more): the bulk of the cost.
    pub grows: usize,
    /// Seeds inside the gate beyond the [`SEEDS_PER_DETECTION`] nearest, not grown.
    pub seed_overflow: usize,
    /// Distinct hypotheses after growing and merging.
    pub hypotheses: usize,
    /// Candidates rejected as ghosts or for their error.
    pub rejected: usize,
    /// Two-view candidates left out because a rival sharing a detection was nearly as
    /// likely.
    pub ambiguous: usize,
    /// Points found from a track's prediction ([`Matcher::solve_guided`]).
    pub guided: usize,
}

/// Per detection and camera pair, at most this many epipolar candidates (the nearest to
/// the line) are grown: 4. A true partner is almost always the nearest; a detection with
/// more candidates sits in a crowd where the others are ghosts.
pub const SEEDS_PER_DETECTION: usize = 4;

/// A grown hypothesis of this many views retires its detections as seeds: 4. Each
/// marker seen by ≥ 4 cameras is then grown about once, not once per camera pair (6 for
/// 4 views, 120 for 16). Not 3: a ghost with an accidental third view (a wrong seed pair
/// whose point lands within the gate of some detection of a third camera; at 4 cameras ×
/// 100 markers a few per frame) would retire real detections, and a real 3-view marker
/// whose detections it took would never be seeded (4 × 100 bench: 0.13 % ghosts with 3,
/// 0.01 % with 4). A 4-view ghost needs two accidental views.
const RETIRE_VIEWS: usize = 4;

/// A two-view candidate of the greedy's second phase and its evidence.
#[derive(Debug, Clone, Copy)]
struct TwoView {
    det: [u16; MAX_VIEWS],
    llr: f64,
}

#[derive(Debug, Clone, Copy)]
struct Hypothesis {
    /// Detection per camera, `NONE` where unused.
    det: [u16; MAX_VIEWS],
    n_views: u8,
    rms_px: f64,
}

/// A camera pair: its essential matrix `x_jᵀ E x_i = 0` for normalised points, and the
/// frame of its baseline for the epipolar index.
#[derive(Debug, Clone, Copy)]
struct Pair {
    i: usize,
    j: usize,
    e: Matrix3<f64>,
    /// Pixels per normalised unit in camera j (for the gate).
    f_j: f64,
    basis: Basis,
    /// Half width of the epipolar index's angle window, radians (≥ π/2: everything).
    window: f64,
}

/// Reusable correspondence solver for one rig.
#[derive(Debug, Clone)]
pub struct Matcher {
    cameras: Vec<CameraModel>,
    poses: Vec<nalgebra::Matrix3x4<f64>>,
    /// `R_cam_worldᵀ` per camera: camera-frame directions to world.
    to_world: Vec<Matrix3<f64>>,
    /// Camera pairs, best conditioned first (the order seeds are taken in).
    pairs: Vec<Pair>,
    opts: CorrespondenceOptions,
    /// The volume widened by 5 % per side: a seed's two-view point outside it is dropped
    /// before it is grown (its final point is checked against the volume itself).
    seed_volume: Option<TrackingVolume>,
    /// Undistorted normalised detections per camera (`None` where undistortion failed).
    norm: Vec<Vec<Option<Vector2<f64>>>>,
    /// World-frame ray directions `R_cᵀ (x, y, 1)` (zero where undistortion failed).
    rays: Vec<Vec<Vector3<f64>>>,
    /// Detections inside a grown hypothesis of ≥ 3 views: they seed nothing more (each
    /// marker is seeded about once), though a later hypothesis may still take them.
    retired: Vec<Vec<bool>>,
    /// Detections taken by an accepted point.
    used: Vec<Vec<bool>>,
    grids: Vec<PixelGrid>,
    index: EpipolarIndex,
    hyps: Vec<Hypothesis>,
    two_view: Vec<TwoView>,
    /// Per camera and detection, the guide (index + 1) whose gate holds it, or
    /// [`UNCLAIMED`] / [`CONTESTED`].
    claims: Vec<Vec<u32>>,
    stats: MatchStats,
}

fn skew(t: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -t.z, t.y, t.z, 0.0, -t.x, -t.y, t.x, 0.0)
}

/// The point nearest every camera's optical axis (least squares), where a ring of
/// cameras looks: the centre of attention when no volume is given.
fn attention_centre(cameras: &[CameraModel]) -> Vector3<f64> {
    let mut a = Matrix3::zeros();
    let mut b = Vector3::zeros();
    let mut mean = Vector3::zeros();
    for cam in cameras {
        let c = cam.centre_world().coords;
        let d = cam.world_from_camera() * Vector3::z();
        let m = Matrix3::identity() - d * d.transpose();
        a += m;
        b += m * c;
        mean += c + d;
    }
    mean /= cameras.len() as f64;
    match a.try_inverse() {
        Some(inv) if a.determinant().abs() > 1e-9 => inv * b,
        _ => mean,
    }
}

/// [`MatchedPoint::dilution`] of a point `x` seen by `views` of `cameras`.
pub fn dilution(
    cameras: &[CameraModel],
    views: impl Iterator<Item = usize>,
    x: &nalgebra::Point3<f64>,
) -> f64 {
    let mut info = Matrix3::zeros();
    for c in views {
        let cam = &cameras[c];
        let pc = cam.pose().to_camera(x);
        if !(pc.z > 0.0) {
            return f64::INFINITY;
        }
        let k = cam.intrinsics();
        let f = 0.5 * (k.fx() + k.fy());
        let (u, v) = (pc.x / pc.z, pc.y / pc.z);
        let j = nalgebra::Matrix2x3::new(1.0, 0.0, -u, 0.0, 1.0, -v)
            * cam.pose().rotation().matrix()
            * (f / pc.z);
        info += j.transpose() * j;
    }
    let lambda_min = info.symmetric_eigenvalues().min();
    if lambda_min > 0.0 && lambda_min.is_finite() {
        1.0 / lambda_min
    } else {
        f64::INFINITY
    }
}

impl Matcher {
    /// A matcher for `cameras` (2 to [`MAX_VIEWS`]).
    pub fn new(
        cameras: &[CameraModel],
        opts: CorrespondenceOptions,
    ) -> Result<Self, CorrespondenceError> {
        if cameras.len() < 2 || cameras.len() > MAX_VIEWS {
            return Err(CorrespondenceError::CameraCount {
                cameras: cameras.len(),
            });
        }
        for (field, value) in [
            ("epipolar_gate_px", opts.epipolar_gate_px),
            ("reprojection_gate_px", opts.reprojection_gate_px),
            ("max_error_px", opts.max_error_px),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return Err(CorrespondenceError::InvalidOption {
                    field,
                    value,
                    reason: "must be finite and positive",
                });
            }
        }
        if let Some(v) = opts.volume {
            for k in 0..3 {
                if !(v.min[k].is_finite() && v.max[k].is_finite() && v.min[k] < v.max[k]) {
                    return Err(CorrespondenceError::InvalidVolume {
                        axis: ["x", "y", "z"][k],
                        min: v.min[k],
                        max: v.max[k],
                    });
                }
            }
        }
        if !(opts.false_per_camera.is_finite() && opts.false_per_camera > 0.0) {
            return Err(CorrespondenceError::InvalidOption {
                field: "false_per_camera",
                value: opts.false_per_camera,
                reason: "must be finite and positive",
            });
        }
        if !(opts.occlusion_prior > 0.0 && opts.occlusion_prior < 1.0) {
            return Err(CorrespondenceError::InvalidOption {
                field: "occlusion_prior",
                value: opts.occlusion_prior,
                reason: "must be a probability strictly between 0 and 1",
            });
        }
        if opts.min_views < 2 {
            return Err(CorrespondenceError::InvalidOption {
                field: "min_views",
                value: opts.min_views as f64,
                reason: "a point needs at least 2 views",
            });
        }
        let centre = match opts.volume {
            Some(v) => (v.min.coords + v.max.coords) * 0.5,
            None => attention_centre(cameras),
        };
        let mut pairs = Vec::new();
        let mut score = Vec::new();
        for i in 0..cameras.len() {
            for j in (i + 1)..cameras.len() {
                let (ri, ti) = (
                    cameras[i].pose().rotation(),
                    cameras[i].pose().translation(),
                );
                let (rj, tj) = (
                    cameras[j].pose().rotation(),
                    cameras[j].pose().translation(),
                );
                // x_j = R_ji x_i + t_ji with R_ji = R_j R_iᵀ, t_ji = t_j − R_ji t_i.
                let r_ji = rj * ri.inverse();
                let t_ji = tj - r_ji * ti;
                let k = cameras[j].intrinsics();
                let f_j = 0.5 * (k.fx() + k.fy());
                let (ci, cj) = (
                    cameras[i].centre_world().coords,
                    cameras[j].centre_world().coords,
                );
                let g = opts.epipolar_gate_px / f_j / epipolar::NEAR_EPIPOLE_S;
                pairs.push(Pair {
                    i,
                    j,
                    e: skew(&t_ji) * r_ji.matrix(),
                    f_j,
                    basis: Basis::new(ci, cj, centre),
                    // A hair wider than the bound, for rounding.
                    window: if g < 0.99 {
                        g.asin() * (1.0 + 1e-6) + 1e-12
                    } else {
                        std::f64::consts::PI
                    },
                });
                // Conditioning: the sine of the angle the pair subtends at the centre.
                let (di, dj) = (ci - centre, cj - centre);
                let s = di.cross(&dj).norm() / (di.norm() * dj.norm()).max(f64::MIN_POSITIVE);
                score.push(if s.is_finite() { s } else { 0.0 });
            }
        }
        let mut order: Vec<usize> = (0..pairs.len()).collect();
        order.sort_by(|&a, &b| score[b].total_cmp(&score[a]).then(a.cmp(&b)));
        let pairs: Vec<Pair> = order.iter().map(|&p| pairs[p]).collect();
        let seed_volume = opts.volume.map(|v| {
            let pad = (v.max - v.min) * 0.05;
            TrackingVolume {
                min: v.min - pad,
                max: v.max + pad,
            }
        });
        Ok(Matcher {
            poses: cameras.iter().map(|c| c.pose().matrix3x4()).collect(),
            to_world: cameras
                .iter()
                .map(|c| *c.world_from_camera().matrix())
                .collect(),
            grids: cameras
                .iter()
                .map(|c| {
                    let (w, h) = c.size();
                    PixelGrid::new(w, h)
                })
                .collect(),
            cameras: cameras.to_vec(),
            pairs,
            opts,
            seed_volume,
            norm: vec![Vec::new(); cameras.len()],
            rays: vec![Vec::new(); cameras.len()],
            retired: vec![Vec::new(); cameras.len()],
            used: vec![Vec::new(); cameras.len()],
            index: EpipolarIndex::default(),
            hyps: Vec::new(),
            two_view: Vec::new(),
            claims: vec![Vec::new(); cameras.len()],
            stats: MatchStats::default(),
        })
    }

    /// Sizes the buffers for frames of up to `detections_per_camera` detections in every
    /// camera (capped at [`MAX_DETECTIONS_PER_CAMERA`]), so that [`Matcher::solve`] on
    /// such frames does not allocate: per camera its detections' rays, flags and pixel
    /// grid, one epipolar index, and room for `4 · n · cameras` hypotheses (48 bytes
    /// each) — about 100 KiB for 4 cameras × 128 detections, 400 KiB for 16. A frame with
    /// more hypotheses than that (many ambiguous seeds) grows the list once, to its new
    /// high-water mark.
    pub fn reserve(&mut self, detections_per_camera: usize) {
        let n = detections_per_camera.min(MAX_DETECTIONS_PER_CAMERA);
        for v in &mut self.norm {
            v.reserve(n.saturating_sub(v.len()));
        }
        for v in &mut self.rays {
            v.reserve(n.saturating_sub(v.len()));
        }
        for v in self.used.iter_mut().chain(self.retired.iter_mut()) {
            v.reserve(n.saturating_sub(v.len()));
        }
        for v in &mut self.claims {
            v.reserve(n.saturating_sub(v.len()));
        }
        for g in &mut self.grids {
            g.reserve(n);
        }
        self.index.reserve(n);
        // Hypotheses: one per seed pair that grew into a new point; a few per detection.
        let hyps = 4 * n * self.cameras.len();
        self.hyps.reserve(hyps.saturating_sub(self.hyps.len()));
        self.two_view
            .reserve(hyps.saturating_sub(self.two_view.len()));
    }

    /// The rig's cameras.
    pub fn cameras(&self) -> &[CameraModel] {
        &self.cameras
    }

    /// The options.
    pub fn options(&self) -> &CorrespondenceOptions {
        &self.opts
    }

    /// Diagnostics of the last [`Matcher::solve`].
    pub fn stats(&self) -> MatchStats {
        self.stats
    }

    /// Matches `detections[c]` (raw pixels of camera `c`) across cameras and appends the
    /// resulting 3-D points to `out` (cleared first).
    pub fn solve<D: AsRef<[Point2<f64>]>>(
        &mut self,
        detections: &[D],
        out: &mut Vec<MatchedPoint>,
    ) -> Result<(), CorrespondenceError> {
        self.solve_guided(detections, &[], out)
    }

    /// [`Matcher::solve`], guided by the predictions of confirmed tracks: each
    /// prediction is projected into every camera and takes the nearest detection within
    /// its gate (`3.7 σ` of the projected prediction and detection noise, at most
    /// [`GUIDE_MAX_RADIUS_PX`]); a detection in two predictions' gates goes to neither.
    /// A track with ≥ 2 such views is triangulated directly (worst views dropped as in the
    /// search) and kept if the point lies within the 3-D gate of its prediction; its
    /// detections are then taken, and only the rest go through the combinatorial search.
    /// A tracked marker seen by two cameras of many is thus found from its two rays
    /// however many cameras miss it, and identical markers keep their tracks.
    pub fn solve_guided<D: AsRef<[Point2<f64>]>>(
        &mut self,
        detections: &[D],
        guides: &[Guide],
        out: &mut Vec<MatchedPoint>,
    ) -> Result<(), CorrespondenceError> {
        out.clear();
        self.stats = MatchStats::default();
        let n_cams = self.cameras.len();
        if detections.len() != n_cams {
            return Err(CorrespondenceError::ListCount {
                lists: detections.len(),
                cameras: n_cams,
            });
        }
        // 1. Undistort once; rays and pixel grids.
        for (c, dets) in detections.iter().enumerate() {
            let dets = dets.as_ref();
            let cam = &self.cameras[c];
            if dets.len() > MAX_DETECTIONS_PER_CAMERA {
                return Err(CorrespondenceError::TooManyDetections {
                    camera: cam.name().to_owned(),
                    count: dets.len(),
                });
            }
            if let Some((k, px)) = dets
                .iter()
                .enumerate()
                .find(|(_, px)| !(px.x.is_finite() && px.y.is_finite()))
            {
                return Err(CorrespondenceError::NonFiniteDetection {
                    camera: cam.name().to_owned(),
                    index: k,
                    x: px.x,
                    y: px.y,
                });
            }
            let (norm, rays) = (&mut self.norm[c], &mut self.rays[c]);
            norm.clear();
            rays.clear();
            for px in dets {
                let n = cam.undistort_quiet(*px);
                if n.is_none() {
                    self.stats.undistort_failures += 1;
                }
                norm.push(n);
                rays.push(n.map_or(Vector3::zeros(), |n| {
                    self.to_world[c] * Vector3::new(n.x, n.y, 1.0)
                }));
            }
            for flags in [&mut self.used[c], &mut self.retired[c]] {
                flags.clear();
                flags.resize(dets.len(), false);
            }
            let norm = &self.norm[c];
            self.grids[c].build(dets, |k| norm[k].is_some());
        }

        // Guided points first: their detections seed nothing and join nothing.
        if !guides.is_empty() {
            self.guided(detections, guides, out);
        }

        // 2–3. Seeds and hypotheses, pair by pair, best-conditioned pairs first.
        self.hyps.clear();
        for p in 0..self.pairs.len() {
            let pair = self.pairs[p];
            let (i, j) = (pair.i, pair.j);
            {
                let (norm_j, retired_j) = (&self.norm[j], &self.retired[j]);
                self.index.build(&pair.basis, &self.rays[j], |b| {
                    norm_j[b].is_some() && !retired_j[b]
                });
            }
            for a in 0..self.norm[i].len() {
                if self.retired[i][a] {
                    continue;
                }
                let Some(xa) = self.norm[i][a] else { continue };
                let line = pair.e * Vector3::new(xa.x, xa.y, 1.0);
                let ln = (line.x * line.x + line.y * line.y).sqrt();
                if !(ln > 0.0) {
                    continue;
                }
                let (phi_a, _) = pair.basis.angle(&self.rays[i][a]);
                // The nearest few candidates, by distance to the line (then index).
                let mut best: ArrayVec<(f64, u16), SEEDS_PER_DETECTION> = ArrayVec::new();
                let (mut tests, mut seeds, mut overflow) = (0, 0, 0);
                let norm_j = &self.norm[j];
                let gate = self.opts.epipolar_gate_px;
                self.index.candidates(phi_a, pair.window, |b| {
                    tests += 1;
                    let Some(xb) = norm_j[b] else { return };
                    let dist_px = (line.x * xb.x + line.y * xb.y + line.z).abs() / ln * pair.f_j;
                    if !(dist_px <= gate) {
                        return;
                    }
                    seeds += 1;
                    let at = best
                        .iter()
                        .position(|&(d, k)| (dist_px, b as u16) < (d, k))
                        .unwrap_or(best.len());
                    if best.is_full() {
                        overflow += 1;
                        if at == best.len() {
                            return;
                        }
                        best.pop();
                    }
                    best.insert(at, (dist_px, b as u16));
                });
                self.stats.pair_tests += tests;
                self.stats.seeds += seeds;
                self.stats.seed_overflow += overflow;
                for &(_, b) in &best {
                    if self.retired[i][a] {
                        break;
                    }
                    if self.retired[j][b as usize] {
                        continue;
                    }
                    let mut det = [NONE; MAX_VIEWS];
                    det[i] = a as u16;
                    det[j] = b;
                    self.stats.grows += 1;
                    if let Some(h) = self.grow(det, detections) {
                        if h.n_views as usize >= RETIRE_VIEWS {
                            for (c, &d) in h.det.iter().enumerate().take(n_cams) {
                                if d != NONE {
                                    self.retired[c][d as usize] = true;
                                }
                            }
                        }
                        self.hyps.push(h);
                    }
                }
            }
        }
        // Merge identical view sets, then rank.
        self.hyps
            .sort_unstable_by(|x, y| x.det.cmp(&y.det).then(x.rms_px.total_cmp(&y.rms_px)));
        self.hyps.dedup_by(|x, y| x.det == y.det);
        self.stats.hypotheses = self.hyps.len();
        // Unstable sorts here and below: a stable sort allocates scratch once the slice
        // outgrows its stack buffer (~20 points), and after `dedup` both keys are total
        // orders (no two hypotheses share `det`, no two points share their first view), so
        // the order is the same.
        self.hyps.sort_unstable_by(|x, y| {
            y.n_views
                .cmp(&x.n_views)
                .then(x.rms_px.total_cmp(&y.rms_px))
                .then(x.det.cmp(&y.det))
        });

        // 4. Greedy assignment, in two phases. A: points of ≥ 3 free views, best first.
        //    A hypothesis cut down to two free views (a better point took the rest) joins
        //    the two-view candidates. B: two-view candidates, on the evidence.
        self.two_view.clear();
        for h in 0..self.hyps.len() {
            let mut hyp = self.hyps[h];
            // Views whose detection a better point took are dropped: a detection two
            // markers merged into belongs to neither, and the rest of the views may still
            // make a point (the camera subset this hypothesis contains).
            let mut n_free = 0;
            for c in 0..n_cams {
                if hyp.det[c] != NONE {
                    if self.used[c][hyp.det[c] as usize] {
                        hyp.det[c] = NONE;
                    } else {
                        n_free += 1;
                    }
                }
            }
            if n_free < self.opts.min_views {
                continue;
            }
            hyp.n_views = n_free as u8;
            if n_free == 2 {
                self.two_view.push(TwoView {
                    det: hyp.det,
                    llr: 0.0,
                });
                continue;
            }
            let Some(point) = self.evaluate(&hyp.det, detections) else {
                self.stats.rejected += 1;
                continue;
            };
            self.accept(&hyp.det, point, 0, out);
        }
        self.two_view_phase(detections, out);
        out.sort_unstable_by_key(|m| m.views[0]);
        Ok(())
    }

    /// Takes `det` as a point (of `track`, 0 if none).
    fn accept(
        &mut self,
        det: &[u16; MAX_VIEWS],
        point: Triangulation,
        track: u32,
        out: &mut Vec<MatchedPoint>,
    ) {
        let mut views = ArrayVec::new();
        for (c, &d) in det.iter().enumerate().take(self.cameras.len()) {
            if d != NONE {
                self.used[c][d as usize] = true;
                views.push((c as u16, d));
            }
        }
        let dilution = dilution(
            &self.cameras,
            views.iter().map(|&(c, _)| c as usize),
            &point.point,
        );
        out.push(MatchedPoint {
            triangulation: point,
            views,
            dilution,
            track,
        });
    }

    /// The per-axis detection noise the gates stand for, pixels: `max_error_px` is 4 RMS
    /// of a 2-D error, so `max_error_px / (4√2)` per axis.
    fn sigma_px(&self) -> f64 {
        self.opts.max_error_px / (RESIDUAL_GATE_FACTOR * std::f64::consts::SQRT_2)
    }

    /// The guided step of [`Matcher::solve_guided`].
    fn guided<D: AsRef<[Point2<f64>]>>(
        &mut self,
        detections: &[D],
        guides: &[Guide],
        out: &mut Vec<MatchedPoint>,
    ) {
        let n_cams = self.cameras.len();
        let sigma_px = self.sigma_px();
        for c in 0..n_cams {
            self.claims[c].clear();
            self.claims[c].resize(self.norm[c].len(), UNCLAIMED);
        }
        // Each guide claims its nearest detection in each camera's gate.
        for (g, guide) in guides.iter().enumerate() {
            for c in 0..n_cams {
                if let Some(k) = self.guide_candidate(c, guide, sigma_px, detections) {
                    let claim = &mut self.claims[c][k];
                    *claim = if *claim == UNCLAIMED {
                        g as u32 + 1
                    } else {
                        CONTESTED
                    };
                }
            }
        }
        for (g, guide) in guides.iter().enumerate() {
            let mut det = [NONE; MAX_VIEWS];
            for (c, d) in det.iter_mut().enumerate().take(n_cams) {
                if let Some(k) = self.guide_candidate(c, guide, sigma_px, detections)
                    && self.claims[c][k] == g as u32 + 1
                {
                    *d = k as u16;
                }
            }
            let Some(h) = self.prune(det, detections) else {
                continue;
            };
            let Some(point) = self.evaluate(&h.det, detections) else {
                continue;
            };
            let dil = dilution(
                &self.cameras,
                (0..n_cams).filter(|&c| h.det[c] != NONE),
                &point.point,
            );
            let var = guide.sigma * guide.sigma + dil * sigma_px * sigma_px;
            if !((point.point - guide.position).norm_squared() <= GUIDE_GATE_CHI2_3D * var) {
                continue;
            }
            for c in 0..n_cams {
                if h.det[c] != NONE {
                    self.retired[c][h.det[c] as usize] = true;
                }
            }
            self.stats.guided += 1;
            self.accept(&h.det, point, guide.track, out);
        }
    }

    /// The detection of camera `c` nearest `guide`'s projection within its gate.
    fn guide_candidate<D: AsRef<[Point2<f64>]>>(
        &self,
        c: usize,
        guide: &Guide,
        sigma_px: f64,
        detections: &[D],
    ) -> Option<usize> {
        let cam = &self.cameras[c];
        let px = cam.project_quiet(&guide.position)?;
        if !cam.in_image(px) {
            return None;
        }
        let z = cam.pose().to_camera(&guide.position).z;
        let k = cam.intrinsics();
        let f = 0.5 * (k.fx() + k.fy());
        let s = ((f * guide.sigma / z).powi(2) + sigma_px * sigma_px).sqrt();
        let radius = GUIDE_GATE_SIGMAS * s;
        if !(radius <= GUIDE_MAX_RADIUS_PX) {
            return None;
        }
        self.grids[c].nearest(detections[c].as_ref(), px, radius)
    }

    /// Phase B of the greedy assignment: the two-view candidates whose detections are
    /// still free, scored by [`evidence::llr`] (rigs of ≥ 3 cameras) and taken in
    /// descending order while the evidence favours a marker and no rival sharing a
    /// detection is nearly as likely. With two cameras every point is a two-view point and
    /// there is no camera to miss it: they are taken by error, as the hypotheses were
    /// ranked.
    fn two_view_phase<D: AsRef<[Point2<f64>]>>(
        &mut self,
        detections: &[D],
        out: &mut Vec<MatchedPoint>,
    ) {
        let n_cams = self.cameras.len();
        let mut free = [0usize; MAX_VIEWS];
        for (c, f) in free.iter_mut().enumerate().take(n_cams) {
            *f = (0..self.norm[c].len())
                .filter(|&k| self.norm[c][k].is_some() && !self.used[c][k])
                .count();
        }
        let sigma = self.sigma_px();
        let ln_p_occ = self.opts.occlusion_prior.ln();
        let mut kept = 0;
        for t in 0..self.two_view.len() {
            let cand = self.two_view[t];
            let mut cams = ArrayVec::<(usize, usize), 2>::new();
            for (c, &d) in cand.det.iter().enumerate().take(n_cams) {
                if d != NONE {
                    cams.push((c, d as usize));
                }
            }
            let [(c1, d1), (c2, _)] = [cams[0], cams[1]];
            if cams.iter().any(|&(c, d)| self.used[c][d]) {
                continue;
            }
            let Some(point) = self.evaluate(&cand.det, detections) else {
                self.stats.rejected += 1;
                continue;
            };
            let unexplained = self.unexplained_views(&cand.det, &point, detections);
            if self
                .opts
                .max_unexplained_views
                .is_some_and(|max| unexplained >= max)
            {
                self.stats.rejected += 1;
                continue;
            }
            let llr = if n_cams == 2 {
                // Ranked as the hypotheses were: by error.
                -point.rms_px
            } else {
                let t_chi2: f64 = point.errors_px.iter().map(|e| (e / sigma).powi(2)).sum();
                let (w, h) = self.cameras[c2].size();
                let segment = evidence::segment_px(
                    &self.cameras[c2],
                    &self.cameras[c1].centre_world(),
                    &self.rays[c1][d1],
                    self.opts.volume.as_ref(),
                );
                let prior = evidence::prior(free[c1], self.opts.false_per_camera)
                    .min(evidence::prior(free[c2], self.opts.false_per_camera));
                let llr = evidence::llr(
                    f64::from(w) * f64::from(h),
                    segment,
                    sigma,
                    t_chi2,
                    prior,
                    unexplained,
                    ln_p_occ,
                );
                if !(llr >= 0.0) {
                    self.stats.rejected += 1;
                    continue;
                }
                llr
            };
            self.two_view[kept] = TwoView { det: cand.det, llr };
            kept += 1;
        }
        self.two_view.truncate(kept);
        self.two_view
            .sort_unstable_by(|x, y| y.llr.total_cmp(&x.llr).then(x.det.cmp(&y.det)));
        for t in 0..self.two_view.len() {
            let cand = self.two_view[t];
            let free_now = |m: &Self, det: &[u16; MAX_VIEWS]| {
                det.iter()
                    .enumerate()
                    .take(n_cams)
                    .all(|(c, &d)| d == NONE || !m.used[c][d as usize])
            };
            if !free_now(self, &cand.det) {
                continue;
            }
            if n_cams > 2 {
                // A rival: another candidate still free, sharing a detection, nearly as
                // likely (they are sorted, so rivals after this one are below it).
                let rival = self.two_view.iter().enumerate().any(|(u, other)| {
                    u != t
                        && other.llr > cand.llr - evidence::AMBIGUITY_NATS
                        && (0..n_cams).any(|c| cand.det[c] != NONE && cand.det[c] == other.det[c])
                        && free_now(self, &other.det)
                });
                if rival {
                    self.stats.ambiguous += 1;
                    continue;
                }
            }
            let Some(point) = self.evaluate(&cand.det, detections) else {
                continue;
            };
            self.accept(&cand.det, point, 0, out);
        }
    }

    /// Triangulates the views in `det` from their normalised points.
    fn linear(&self, det: &[u16; MAX_VIEWS]) -> Option<dlt::DltPoint> {
        let mut views: ArrayVec<NormalisedView, MAX_VIEWS> = ArrayVec::new();
        for (c, &d) in det.iter().enumerate().take(self.cameras.len()) {
            if d != NONE {
                views.push(NormalisedView {
                    pose: self.poses[c],
                    point: self.norm[c][d as usize]?,
                    weight: 1.0,
                });
            }
        }
        dlt::dlt(&views, &self.opts.dlt).ok().flatten()
    }

    /// Full evaluation: DLT plus pixel reprojection errors; `None` when it fails the gates.
    fn evaluate<D: AsRef<[Point2<f64>]>>(
        &self,
        det: &[u16; MAX_VIEWS],
        detections: &[D],
    ) -> Option<Triangulation> {
        let p = self.linear(det)?;
        if let Some(v) = &self.opts.volume
            && !v.contains(&p.point)
        {
            return None;
        }
        let mut errors_px = ArrayVec::new();
        let mut sum_sq = 0.0;
        for (c, &d) in det.iter().enumerate().take(self.cameras.len()) {
            if d != NONE {
                let px = self.cameras[c].project_quiet(&p.point)?;
                let e = (px - detections[c].as_ref()[d as usize]).norm();
                if !(e <= self.opts.max_error_px) {
                    return None;
                }
                sum_sq += e * e;
                errors_px.push(e);
            }
        }
        let rms_px = (sum_sq / errors_px.len().max(1) as f64).sqrt();
        Some(Triangulation {
            point: p.point,
            errors_px,
            rms_px,
            ambiguity: p.ambiguity,
            max_ray_angle_rad: p.max_ray_angle_rad,
        })
    }

    /// Grows a seed into a hypothesis over all cameras.
    fn grow<D: AsRef<[Point2<f64>]>>(
        &self,
        mut det: [u16; MAX_VIEWS],
        detections: &[D],
    ) -> Option<Hypothesis> {
        let seed = self.linear(&det)?;
        if let Some(v) = &self.seed_volume
            && !v.contains(&seed.point)
        {
            return None;
        }
        for c in 0..self.cameras.len() {
            if det[c] != NONE {
                continue;
            }
            let Some(px) = self.cameras[c].project_quiet(&seed.point) else {
                continue;
            };
            det[c] = self.grids[c]
                .nearest(detections[c].as_ref(), px, self.opts.reprojection_gate_px)
                .map_or(NONE, |k| k as u16);
        }
        self.prune(det, detections)
    }

    /// Drops the worst view of `det` while any exceeds the error bound; `None` below
    /// `min_views`.
    fn prune<D: AsRef<[Point2<f64>]>>(
        &self,
        mut det: [u16; MAX_VIEWS],
        detections: &[D],
    ) -> Option<Hypothesis> {
        loop {
            let n_views = det.iter().filter(|&&d| d != NONE).count();
            if n_views < self.opts.min_views {
                return None;
            }
            let p = self.linear(&det)?;
            let mut worst = (0.0, usize::MAX);
            let mut sum_sq = 0.0;
            for c in 0..self.cameras.len() {
                if det[c] == NONE {
                    continue;
                }
                let err = match self.cameras[c].project_quiet(&p.point) {
                    Some(px) => (px - detections[c].as_ref()[det[c] as usize]).norm(),
                    None => f64::INFINITY,
                };
                sum_sq += err * err;
                if err > worst.0 {
                    worst = (err, c);
                }
            }
            if worst.0 <= self.opts.max_error_px {
                return Some(Hypothesis {
                    det,
                    n_views: n_views as u8,
                    rms_px: (sum_sq / n_views as f64).sqrt(),
                });
            }
            if n_views <= 2 {
                return None;
            }
            det[worst.1] = NONE;
        }
    }

    /// Cameras outside `det` that should see `point` (in front, inside the image) but have
    /// no detection within the reprojection gate of it.
    fn unexplained_views<D: AsRef<[Point2<f64>]>>(
        &self,
        det: &[u16; MAX_VIEWS],
        point: &Triangulation,
        detections: &[D],
    ) -> usize {
        let mut count = 0;
        for c in 0..self.cameras.len() {
            if det[c] != NONE {
                continue;
            }
            let Some(px) = self.cameras[c].project_quiet(&point.point) else {
                continue;
            };
            if !self.cameras[c].in_image(px) {
                continue;
            }
            if !self.grids[c].any_within(detections[c].as_ref(), px, self.opts.reprojection_gate_px)
            {
                count += 1;
            }
        }
        count
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::Intrinsics;
    use crate::distortion::Distortion;
    use crate::test_cameras::ring;
    use nalgebra::Point3;
    use ocellus_testkit::Rng;

    fn rig(n: usize) -> Vec<CameraModel> {
        let k = Intrinsics::new(500.0, 500.0, 319.5, 239.5, 0.0).unwrap();
        let lens = Distortion::from_opencv([-0.15, 0.03, 0.0, 0.0, 0.0]);
        ring(n, (k, lens), 2.8, 0.4, |_| 2.0, Point3::new(0.0, 0.0, 0.9))
    }

    fn markers(n: usize, rng: &mut Rng) -> Vec<Point3<f64>> {
        (0..n)
            .map(|_| {
                Point3::new(
                    rng.uniform() * 1.2 - 0.6,
                    rng.uniform() * 1.2 - 0.6,
                    0.4 + rng.uniform() * 1.0,
                )
            })
            .collect()
    }

    /// Default options with the tests' tracking volume (x, y ∈ [−1, 1], z ∈ [0, 1.8]).
    fn in_volume() -> CorrespondenceOptions {
        CorrespondenceOptions {
            volume: Some(TrackingVolume {
                min: Point3::new(-1.0, -1.0, 0.0),
                max: Point3::new(1.0, 1.0, 1.8),
            }),
            ..Default::default()
        }
    }

    type Detections = Vec<Vec<Point2<f64>>>;
    type Truth = Vec<Vec<Option<usize>>>;

    /// Projects markers into each camera, shuffles, adds false detections and noise.
    fn observe(
        cams: &[CameraModel],
        pts: &[Point3<f64>],
        false_per_cam: usize,
        noise_px: f64,
        rng: &mut Rng,
    ) -> (Detections, Truth) {
        let mut dets = Vec::new();
        let mut truth = Vec::new();
        for cam in cams {
            let mut d: Vec<(Point2<f64>, Option<usize>)> = Vec::new();
            for (m, p) in pts.iter().enumerate() {
                let px = cam.project(p).unwrap();
                if cam.in_image(px) {
                    let n =
                        Vector2::new(rng.uniform() - 0.5, rng.uniform() - 0.5) * (2.0 * noise_px);
                    d.push((px + n, Some(m)));
                }
            }
            for _ in 0..false_per_cam {
                d.push((
                    Point2::new(rng.uniform() * 639.0, rng.uniform() * 479.0),
                    None,
                ));
            }
            rng.shuffle(&mut d);
            dets.push(d.iter().map(|x| x.0).collect());
            truth.push(d.iter().map(|x| x.1).collect());
        }
        (dets, truth)
    }

    #[test]
    fn gates_follow_the_calibration_residual_unless_given() {
        assert_eq!(gates(None, None, None), (2.0, 2.0));
        // A good calibration keeps the floors; a rough one widens both gates.
        assert_eq!(gates(None, None, Some(0.2)), (2.0, 2.0));
        assert_eq!(gates(None, None, Some(0.45)), (2.0, 3.6));
        assert_eq!(gates(None, None, Some(1.5)), (6.0, 12.0));
        assert_eq!(gates(Some(1.0), None, Some(1.5)), (1.0, 12.0));
        assert_eq!(gates(Some(3.0), None, None), (3.0, 6.0));
        assert_eq!(gates(None, Some(3.0), Some(1.5)), (6.0, 3.0));
        assert_eq!(gates(None, None, Some(f64::NAN)), (2.0, 2.0));
    }

    /// A point 3 px from its epipolar line whose reprojection errors are under the 2 px
    /// gate (≈ 1.5 px each), on a calibration whose recorded residual is 0.45 px (the
    /// issue's real rig: corners of 1.1–1.7 px error dropped): the derived gates keep it,
    /// where the fixed 2 px epipolar gate refused it before it was ever triangulated.
    #[test]
    fn a_point_within_the_reprojection_gate_is_not_refused_by_the_epipolar_gate() {
        let cams = rig(2);
        let p = Point3::new(0.05, -0.02, 0.9);
        let a = cams[0].project(&p).unwrap();
        let b = cams[1].project(&p).unwrap();
        // The epipolar line of `a` in camera 1 near `b`: two points of camera 0's ray
        // through `p`, projected; `b` moved 3 px across it.
        let c0 = cams[0].pose().centre_world();
        let q = c0 + (p - c0) * 1.05;
        let line = (cams[1].project(&q).unwrap() - b).normalize();
        let normal = Vector2::new(-line.y, line.x);
        let dets = vec![vec![a], vec![b + 3.0 * normal]];
        let mut out = Vec::new();
        let mut strict = Matcher::new(
            &cams,
            CorrespondenceOptions {
                epipolar_gate_px: 2.0,
                ..Default::default()
            },
        )
        .unwrap();
        strict.solve(&dets, &mut out).unwrap();
        let strict_found = out.len();
        let derived = CorrespondenceOptions::default().with_gates(gates(None, None, Some(0.45)));
        let mut matcher = Matcher::new(&cams, derived).unwrap();
        matcher.solve(&dets, &mut out).unwrap();
        assert_eq!(out.len(), 1, "the derived gates keep the point");
        let m = &out[0];
        assert!(
            m.triangulation.errors_px.iter().all(|&e| e <= 2.0),
            "{:?}",
            m.triangulation
        );
        assert_eq!(
            strict_found, 0,
            "a 2 px epipolar gate refuses it (the old default)"
        );
    }

    #[test]
    fn finds_every_marker_in_a_cluttered_4_camera_scene() {
        let cams = rig(4);
        let mut rng = Rng::lcg(7);
        let mut matcher = Matcher::new(&cams, in_volume()).unwrap();
        let mut out = Vec::new();
        let mut total_found = 0;
        let mut total = 0;
        let mut ghosts = 0;
        for _trial in 0..30 {
            let pts = markers(10, &mut rng);
            let (dets, truth) = observe(&cams, &pts, 2, 0.2, &mut rng);
            matcher.solve(&dets, &mut out).unwrap();
            total += pts.len();
            for m in &out {
                // Every view of a point must come from the same true marker.
                let ids: Vec<_> = m
                    .views
                    .iter()
                    .map(|&(c, d)| truth[c as usize][d as usize])
                    .collect();
                if !ids.iter().all(|&id| id.is_some() && id == ids[0]) {
                    // A two-view ghost the evidence let through (two false detections
                    // on each other's epipolar lines, in the volume): rare, counted.
                    assert_eq!(m.views.len(), 2, "mixed views {ids:?}");
                    ghosts += 1;
                    continue;
                }
                let id = ids[0].unwrap();
                assert!((m.triangulation.point - pts[id]).norm() < 0.01);
                total_found += 1;
            }
            // Each detection used at most once.
            let mut seen = std::collections::HashSet::new();
            for m in &out {
                for v in &m.views {
                    assert!(seen.insert(*v));
                }
            }
        }
        // Markers seen by ≥ 3 cameras are almost always recovered.
        assert!(
            total_found as f64 >= 0.97 * total as f64,
            "{total_found}/{total}"
        );
        assert!(
            ghosts * 100 <= total_found,
            "{ghosts} ghosts, {total_found} points"
        );
    }

    /// 16 cameras × 100 markers (2 false detections each): the work grows with the
    /// markers, not with the camera pairs times the detection pairs — each marker is
    /// grown about once (`grows ≤ 2m + 8C`), and the exact epipolar tests stay within a
    /// small multiple of the detections per pair (`pair_tests ≤ n² + 4·P·n`; all pairs
    /// would be `P·n²` = 1.2 M) — and it still finds every marker, unmixed.
    #[test]
    fn work_grows_with_the_markers_at_16_cameras() {
        let cams = rig(16);
        let mut rng = Rng::lcg(16);
        let mut matcher = Matcher::new(&cams, in_volume()).unwrap();
        let mut out = Vec::new();
        let (mut found, mut total, mut views, mut mixed) = (0, 0, 0, 0);
        for _trial in 0..3 {
            let pts = markers(100, &mut rng);
            let (dets, truth) = observe(&cams, &pts, 2, 0.2, &mut rng);
            matcher.solve(&dets, &mut out).unwrap();
            let stats = matcher.stats();
            let n = dets.iter().map(Vec::len).max().unwrap();
            let pairs = 16 * 15 / 2;
            assert!(stats.grows <= 2 * 100 + 8 * 16, "{stats:?}");
            assert!(
                stats.pair_tests <= n * n + 4 * pairs * n,
                "{stats:?} n = {n}"
            );
            for m in &out {
                let ids: Vec<_> = m
                    .views
                    .iter()
                    .map(|&(c, d)| truth[c as usize][d as usize])
                    .collect();
                // The marker most views come from; with 100 markers two of them
                // sometimes project within a pixel of each other in one camera, and
                // that view may be the other's (as good a fit).
                let id = ids
                    .iter()
                    .max_by_key(|&&x| ids.iter().filter(|&&y| y == x).count())
                    .unwrap()
                    .expect("a false detection in a majority");
                assert!((m.triangulation.point - pts[id]).norm() < 0.01);
                views += ids.len();
                mixed += ids.iter().filter(|&&x| x != Some(id)).count();
            }
            total += pts.len();
            found += out.len();
        }
        assert!(found as f64 >= 0.99 * total as f64, "{found}/{total}");
        assert!(
            mixed * 200 <= views,
            "{mixed} of {views} views from another marker"
        );
    }

    #[test]
    fn output_is_deterministic_and_ordered() {
        let cams = rig(3);
        let mut rng = Rng::lcg(11);
        let pts = markers(8, &mut rng);
        let (dets, _) = observe(&cams, &pts, 1, 0.1, &mut rng);
        let mut m = Matcher::new(&cams, CorrespondenceOptions::default()).unwrap();
        let (mut a, mut b) = (Vec::new(), Vec::new());
        m.solve(&dets, &mut a).unwrap();
        m.solve(&dets, &mut b).unwrap();
        assert_eq!(a, b);
        assert!(a.windows(2).all(|w| w[0].views[0] < w[1].views[0]));
    }

    #[test]
    fn two_cameras_match_along_distinct_epipolar_lines() {
        let cams = rig(2);
        let pts = vec![Point3::new(0.0, 0.0, 1.0), Point3::new(0.3, -0.2, 0.6)];
        let mut rng = Rng::lcg(3);
        let (dets, truth) = observe(&cams, &pts, 0, 0.0, &mut rng);
        let mut m = Matcher::new(&cams, CorrespondenceOptions::default()).unwrap();
        let mut out = Vec::new();
        m.solve(&dets, &mut out).unwrap();
        assert_eq!(out.len(), 2);
        for p in &out {
            let id0 = truth[0][p.views[0].1 as usize];
            assert_eq!(id0, truth[1][p.views[1].1 as usize]);
            assert!(p.triangulation.rms_px < 1e-6);
        }
    }

    #[test]
    fn ghost_of_two_markers_is_rejected_when_other_cameras_see_nothing() {
        // Markers seen by cameras 0 and 1 only would create a ghost pairing; cameras 2, 3
        // see the real markers, so the ghosts are unexplained there and rejected, and the
        // real points win on views.
        let cams = rig(4);
        let mut rng = Rng::lcg(5);
        let pts = markers(6, &mut rng);
        let (dets, _) = observe(&cams, &pts, 0, 0.05, &mut rng);
        let mut m = Matcher::new(&cams, CorrespondenceOptions::default()).unwrap();
        let mut out = Vec::new();
        m.solve(&dets, &mut out).unwrap();
        for p in &out {
            let near = pts
                .iter()
                .any(|t| (t - p.triangulation.point).norm() < 0.01);
            assert!(near, "ghost at {:?}", p.triangulation.point);
        }
    }

    /// A marker seen by two of four cameras while the other two look straight at it and
    /// see nothing: occluded, as markers are behind a body or a hand. Alone in the frame
    /// and exact, the evidence takes it (it was refused as a ghost before: "other cameras
    /// should see it"); the old veto is still there for who asks for it
    /// (`max_unexplained_views: Some(2)`).
    #[test]
    fn an_isolated_two_view_point_hidden_from_two_cameras_is_taken() {
        let cams = rig(4);
        let p = Point3::new(0.05, -0.1, 0.9);
        let dets: Vec<Vec<Point2<f64>>> = (0..4)
            .map(|c| {
                if c < 2 {
                    vec![cams[c].project(&p).unwrap()]
                } else {
                    vec![]
                }
            })
            .collect();
        for cam in &cams[2..] {
            assert!(cam.in_image(cam.project(&p).unwrap()));
        }
        let mut out = Vec::new();
        let mut m = Matcher::new(&cams, CorrespondenceOptions::default()).unwrap();
        m.solve(&dets, &mut out).unwrap();
        assert_eq!(out.len(), 1, "{:?}", m.stats());
        assert!((out[0].triangulation.point - p).norm() < 1e-9);
        let veto = CorrespondenceOptions {
            max_unexplained_views: Some(2),
            ..Default::default()
        };
        let mut veto = Matcher::new(&cams, veto).unwrap();
        veto.solve(&dets, &mut out).unwrap();
        assert!(out.is_empty(), "{out:?}");
        assert_eq!(veto.stats().rejected, 1);
        // With one of the two other cameras seeing it, it is a three-view point.
        let mut dets3 = dets.clone();
        dets3[2].push(cams[2].project(&p).unwrap());
        veto.solve(&dets3, &mut out).unwrap();
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].views.len(), 3);
    }

    /// Two candidate points sharing camera 0's detection, equally good (camera 1 holds two
    /// detections on the same epipolar line, both consistent): neither is twenty times
    /// likelier, so neither is taken.
    #[test]
    fn two_equally_likely_two_view_rivals_are_both_left_out() {
        let cams = rig(4);
        let p = Point3::new(0.05, -0.1, 0.9);
        let c0 = cams[0].centre_world();
        let q = c0 + (p - c0) * 1.15;
        assert!(cams[1].in_image(cams[1].project(&q).unwrap()));
        let dets: Vec<Vec<Point2<f64>>> = vec![
            vec![cams[0].project(&p).unwrap()],
            vec![cams[1].project(&p).unwrap(), cams[1].project(&q).unwrap()],
            vec![],
            vec![],
        ];
        let mut out = Vec::new();
        let mut m = Matcher::new(&cams, CorrespondenceOptions::default()).unwrap();
        m.solve(&dets, &mut out).unwrap();
        assert!(out.is_empty(), "{out:?}");
        assert!(m.stats().ambiguous >= 2, "{:?}", m.stats());
        // Without the rival, the point is taken.
        let lone = vec![dets[0].clone(), vec![dets[1][0]], vec![], vec![]];
        m.solve(&lone, &mut out).unwrap();
        assert_eq!(out.len(), 1);
    }

    /// The evidence is counted against false detections: 500 frames of 4 cameras with
    /// 15 % occlusion and 2 false detections per camera, with the volume. Markers seen by
    /// exactly two cameras while inside more views are mostly recovered, and ghosts stay
    /// rare.
    #[test]
    fn occluded_two_view_points_are_recovered_and_ghosts_stay_rare() {
        let cams = rig(4);
        let mut rng = Rng::lcg(23);
        let opts = CorrespondenceOptions {
            volume: Some(TrackingVolume {
                min: Point3::new(-0.7, -0.7, 0.3),
                max: Point3::new(0.7, 0.7, 1.5),
            }),
            ..Default::default()
        };
        let mut matcher = Matcher::new(&cams, opts).unwrap();
        let mut out = Vec::new();
        let (mut occluded, mut occluded_found, mut points, mut ghosts) = (0, 0, 0, 0);
        for _ in 0..500 {
            let pts = markers(10, &mut rng);
            let (mut dets, mut truth) = observe(&cams, &pts, 2, 0.2, &mut rng);
            // Hide 15 % of the views.
            let mut seen = vec![0usize; pts.len()];
            let mut in_view = vec![0usize; pts.len()];
            for c in 0..cams.len() {
                let mut k = 0;
                while k < dets[c].len() {
                    if let Some(m) = truth[c][k] {
                        in_view[m] += 1;
                        if rng.uniform() < 0.15 {
                            dets[c].remove(k);
                            truth[c].remove(k);
                            continue;
                        }
                        seen[m] += 1;
                    }
                    k += 1;
                }
            }
            matcher.solve(&dets, &mut out).unwrap();
            points += out.len();
            ghosts += out
                .iter()
                .filter(|q| {
                    pts.iter()
                        .all(|p| (q.triangulation.point - p).norm() > 0.01)
                })
                .count();
            for (m, p) in pts.iter().enumerate() {
                if seen[m] == 2 && in_view[m] >= 3 {
                    occluded += 1;
                    occluded_found += usize::from(
                        out.iter()
                            .any(|q| (q.triangulation.point - p).norm() <= 0.01),
                    );
                }
            }
        }
        let recall = occluded_found as f64 / occluded as f64;
        let ghost_rate = ghosts as f64 / points as f64;
        assert!(occluded > 200, "{occluded}");
        assert!(
            recall >= 0.9,
            "occluded two-view recall {recall} ({occluded})"
        );
        assert!(
            ghost_rate <= 0.005,
            "ghost rate {ghost_rate} ({ghosts}/{points})"
        );
    }

    /// A tracked marker seen by two of 16 cameras while the other 14 look at it: the
    /// search takes it for a ghost (14 cameras should see it), its track's prediction
    /// finds it, with the track's ID; a prediction 5 cm off finds nothing.
    #[test]
    fn a_guided_marker_seen_by_two_of_sixteen_cameras_is_found_with_its_track() {
        let cams = rig(16);
        let p = Point3::new(0.05, -0.1, 0.9);
        let dets: Vec<Vec<Point2<f64>>> = (0..16)
            .map(|c| {
                if c == 0 || c == 5 {
                    vec![cams[c].project(&p).unwrap()]
                } else {
                    vec![]
                }
            })
            .collect();
        let mut out = Vec::new();
        let mut m = Matcher::new(&cams, CorrespondenceOptions::default()).unwrap();
        m.solve(&dets, &mut out).unwrap();
        assert!(out.is_empty(), "{out:?}");
        let guide = Guide {
            track: 7,
            position: p + Vector3::new(0.002, -0.001, 0.001),
            sigma: 0.003,
        };
        m.solve_guided(&dets, &[guide], &mut out).unwrap();
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].track, 7);
        assert_eq!(m.stats().guided, 1);
        assert!((out[0].triangulation.point - p).norm() < 1e-9);
        let far = Guide {
            position: p + Vector3::new(0.05, 0.0, 0.0),
            ..guide
        };
        m.solve_guided(&dets, &[far], &mut out).unwrap();
        assert!(out.is_empty(), "{out:?}");
    }

    /// Two predictions whose gates hold the same detection of one camera: it goes to
    /// neither, so neither track takes a point from it; the search still finds the marker
    /// (its views are ≥ 3).
    #[test]
    fn a_detection_in_two_guides_gates_goes_to_neither() {
        let cams = rig(4);
        let p = Point3::new(0.0, 0.0, 0.9);
        let dets: Vec<Vec<Point2<f64>>> =
            cams.iter().map(|c| vec![c.project(&p).unwrap()]).collect();
        let mut m = Matcher::new(&cams, CorrespondenceOptions::default()).unwrap();
        let mut out = Vec::new();
        let a = Guide {
            track: 1,
            position: p,
            sigma: 0.002,
        };
        let b = Guide {
            track: 2,
            position: p + Vector3::new(0.001, 0.0, 0.0),
            ..a
        };
        m.solve_guided(&dets, &[a, b], &mut out).unwrap();
        assert_eq!(out.len(), 1);
        assert_eq!(out[0].track, 0, "found by the search, not by a guide");
        assert_eq!(m.stats().guided, 0);
        m.solve_guided(&dets, &[a], &mut out).unwrap();
        assert_eq!((out.len(), out[0].track, out[0].views.len()), (1, 1, 4));
    }

    #[test]
    fn bad_input_is_a_clear_error() {
        let cams = rig(3);
        let mut m = Matcher::new(&cams, CorrespondenceOptions::default()).unwrap();
        let mut out = Vec::new();
        let dets: Vec<Vec<Point2<f64>>> = vec![vec![], vec![]];
        assert!(matches!(
            m.solve(&dets, &mut out),
            Err(CorrespondenceError::ListCount { .. })
        ));
        let dets = vec![vec![Point2::new(f64::NAN, 1.0)], vec![], vec![]];
        let err = m.solve(&dets, &mut out).unwrap_err();
        assert!(err.to_string().contains("cam0"), "{err}");
        assert!(Matcher::new(&cams[..1], CorrespondenceOptions::default()).is_err());
        let bad = CorrespondenceOptions {
            epipolar_gate_px: f64::NAN,
            ..Default::default()
        };
        assert!(Matcher::new(&cams, bad).is_err());
        // Empty frame: no points, no error.
        let empty: Vec<Vec<Point2<f64>>> = vec![vec![]; 3];
        m.solve(&empty, &mut out).unwrap();
        assert!(out.is_empty());
    }
}

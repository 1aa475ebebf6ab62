//! Sparse bundle adjustment: camera poses (optionally intrinsics) and 3-D points that
//! minimise a robust reprojection cost, with optional point-to-point length residuals (a
//! wand's known length).
//!
//! Cost (dimensionless):
//!
//! ```text
//! Σ_obs ρ(‖project(cam, X) − pixel‖ / σ_px)  +  Σ_len ((‖X_a − X_b‖ − L) / σ_L)²
//! ρ(s) = s²            for s ≤ k
//!      = 2 k s − k²    for s > k        (Huber)
//! ```
//!
//! Levenberg–Marquardt with Marquardt's diagonal damping `A + λ·diag(A)`; the Huber loss
//! enters as iteratively re-weighted least squares (weights `min(1, k/s)` frozen at each
//! linearisation). Points are grouped into blocks of one point, or two points tied by a
//! length constraint (6×6); the normal equations are reduced onto the cameras by the Schur
//! complement over these blocks, so a solve costs `O(blocks · cameras² )` plus one dense
//! Cholesky of the camera system — 500 wand samples × 4 cameras solve in milliseconds.
//!
//! Gauge: the poses of [`BundleOptions::fixed_poses`] (camera 0 by default) are held
//! fixed; the scale is fixed by the length residuals (without any, the scale is free and
//! only LM's damping holds it).
//!
//! Pose steps are left perturbations `R ← exp([ω]×) R`, `t ← t + τ`. With
//! [`BundleOptions::refine_intrinsics`] each camera also gets `fx, fy, cx, cy, k1, k2`.

use nalgebra::{DMatrix, DVector, Point2, Point3, SMatrix, Vector3, Vector6};

use super::projection::CameraParams;
use crate::camera::{CameraError, CameraModel, Intrinsics, Pose};
use crate::distortion::Distortion;

/// One 2-D observation of a point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BundleObservation {
    /// Camera index.
    pub camera: usize,
    /// Point index.
    pub point: usize,
    /// Raw (distorted) pixel.
    pub pixel: Point2<f64>,
}

/// A known distance between two points (a wand).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LengthConstraint {
    /// First point index.
    pub a: usize,
    /// Second point index.
    pub b: usize,
    /// The distance, calibration units.
    pub length: f64,
}

/// Default pixel noise σ: 0.5 px, a sub-pixel blob centroid on a real sensor.
pub const DEFAULT_PIXEL_SIGMA_PX: f64 = 0.5;
/// Default Huber threshold in σ: 3σ, beyond which residuals count linearly.
pub const DEFAULT_HUBER_K: f64 = 3.0;
/// Default σ of a length residual as a fraction of the length: 1e-3 (0.5 mm on a 0.5 m
/// wand, the machining tolerance of a rigid wand).
pub const DEFAULT_LENGTH_SIGMA_FRACTION: f64 = 1e-3;

/// Options of [`bundle_adjust`].
#[derive(Debug, Clone, PartialEq)]
pub struct BundleOptions {
    /// LM iterations (linear solves, accepted or not).
    pub max_iterations: usize,
    /// Stop when an accepted step lowers the cost by less than this fraction.
    pub cost_tolerance: f64,
    /// Pixel noise σ (see [`DEFAULT_PIXEL_SIGMA_PX`]).
    pub pixel_sigma_px: f64,
    /// Huber threshold in σ (see [`DEFAULT_HUBER_K`]); `f64::INFINITY` for plain least
    /// squares.
    pub huber_k: f64,
    /// σ of a length residual as a fraction of its length (see
    /// [`DEFAULT_LENGTH_SIGMA_FRACTION`]).
    pub length_sigma_fraction: f64,
    /// Cameras whose pose is held fixed (the gauge). Default: camera 0.
    pub fixed_poses: Vec<usize>,
    /// Also refine `fx, fy, cx, cy, k1, k2` of every camera.
    pub refine_intrinsics: bool,
}

impl Default for BundleOptions {
    fn default() -> Self {
        BundleOptions {
            max_iterations: 100,
            cost_tolerance: 1e-10,
            pixel_sigma_px: DEFAULT_PIXEL_SIGMA_PX,
            huber_k: DEFAULT_HUBER_K,
            length_sigma_fraction: DEFAULT_LENGTH_SIGMA_FRACTION,
            fixed_poses: vec![0],
            refine_intrinsics: false,
        }
    }
}

/// Why a bundle adjustment could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum BundleError {
    /// An observation names a camera or point that does not exist, or its pixel is not
    /// finite.
    #[error("observation {index}: {reason}")]
    InvalidObservation {
        /// Index into the observations.
        index: usize,
        /// What is wrong.
        reason: String,
    },
    /// A length constraint is invalid (bad index, a point in two constraints, a length
    /// that is not finite and positive).
    #[error("length constraint {index}: {reason}")]
    InvalidLength {
        /// Index into the length constraints.
        index: usize,
        /// What is wrong.
        reason: String,
    },
    /// A starting point is not finite.
    #[error("point {point} is not finite")]
    NonFinitePoint {
        /// Point index.
        point: usize,
    },
    /// A starting point lies behind a camera that observes it.
    #[error(
        "point {point} lies behind camera '{camera}' that observes it (observation \
         {observation}); triangulate the starting points with the starting poses"
    )]
    BehindCamera {
        /// Observation index.
        observation: usize,
        /// Camera name.
        camera: String,
        /// Point index.
        point: usize,
    },
    /// An option is out of range.
    #[error("bundle option {field} = {value} is invalid: {reason}")]
    InvalidOption {
        /// Field name.
        field: &'static str,
        /// Its value.
        value: f64,
        /// Why.
        reason: &'static str,
    },
    /// The refined camera parameters are invalid (e.g. a focal length went negative).
    #[error("refined camera {camera} is invalid: {source}")]
    Camera {
        /// Camera index.
        camera: usize,
        /// The model's complaint.
        source: CameraError,
    },
}

/// Why the iteration stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum BundleTermination {
    /// The relative cost decrease fell below [`BundleOptions::cost_tolerance`].
    Converged,
    /// [`BundleOptions::max_iterations`] were used up.
    MaxIterations,
    /// No step reduced the cost even with the largest damping.
    NoProgress,
}

/// The adjusted cameras and points.
#[derive(Debug, Clone, PartialEq)]
pub struct BundleResult {
    /// Cameras with refined poses (and intrinsics if asked).
    pub cameras: Vec<CameraModel>,
    /// Refined points.
    pub points: Vec<Point3<f64>>,
    /// LM iterations (linear solves).
    pub iterations: usize,
    /// Robust cost at the start.
    pub initial_cost: f64,
    /// Robust cost at the end (never above the start).
    pub final_cost: f64,
    /// Why it stopped.
    pub termination: BundleTermination,
    /// Per camera: RMS reprojection error over its observations, pixels (`None` without
    /// observations).
    pub per_camera_rms_px: Vec<Option<f64>>,
    /// Per camera: number of observations.
    pub per_camera_observations: Vec<usize>,
    /// Per observation: reprojection error, pixels.
    pub residuals_px: Vec<f64>,
    /// RMS of `‖X_a − X_b‖ − L` over the length constraints (`None` without any).
    pub length_rms_error: Option<f64>,
}

/// Dimension of a camera's parameter block: pose 6 (unless fixed) + intrinsics 6.
const MAX_CAM_DIM: usize = 12;
type CamJ = SMatrix<f64, 2, MAX_CAM_DIM>;
type CamW = SMatrix<f64, MAX_CAM_DIM, 6>;

struct Layout {
    /// Offset into the reduced camera vector, pose dims, intrinsic dims.
    offset: Vec<usize>,
    pose_dim: Vec<usize>,
    intr_dim: Vec<usize>,
    total: usize,
    /// Point → (block, slot 0/1).
    slot: Vec<(usize, usize)>,
    /// Block → (first point, optional second point, optional length).
    blocks: Vec<(usize, Option<usize>, f64)>,
    /// Observations per block.
    block_obs: Vec<Vec<usize>>,
}

fn huber(s: f64, k: f64) -> (f64, f64) {
    if s <= k {
        (s * s, 1.0)
    } else {
        (2.0 * k * s - k * k, k / s)
    }
}

fn params_of(c: &CameraModel) -> CameraParams {
    let k = c.intrinsics();
    CameraParams {
        k: [k.fx(), k.fy(), k.cx(), k.cy(), k.skew()],
        dist: c.distortion().to_opencv(),
        r: *c.pose().rotation().matrix(),
        t: *c.pose().translation(),
    }
}

fn validate(
    cameras: &[CameraModel],
    points: &[Point3<f64>],
    observations: &[BundleObservation],
    lengths: &[LengthConstraint],
    opts: &BundleOptions,
) -> Result<(), BundleError> {
    for (field, value, ok) in [
        (
            "pixel_sigma_px",
            opts.pixel_sigma_px,
            opts.pixel_sigma_px > 0.0 && opts.pixel_sigma_px.is_finite(),
        ),
        ("huber_k", opts.huber_k, opts.huber_k > 0.0),
        (
            "length_sigma_fraction",
            opts.length_sigma_fraction,
            opts.length_sigma_fraction > 0.0 && opts.length_sigma_fraction.is_finite(),
        ),
        (
            "cost_tolerance",
            opts.cost_tolerance,
            opts.cost_tolerance >= 0.0 && opts.cost_tolerance.is_finite(),
        ),
    ] {
        if !ok {
            return Err(BundleError::InvalidOption {
                field,
                value,
                reason: "must be positive (finite)",
            });
        }
    }
    for (i, p) in points.iter().enumerate() {
        if !p.coords.iter().all(|v| v.is_finite()) {
            return Err(BundleError::NonFinitePoint { point: i });
        }
    }
    for (index, o) in observations.iter().enumerate() {
        let reason = if o.camera >= cameras.len() {
            format!(
                "camera {} does not exist ({} cameras)",
                o.camera,
                cameras.len()
            )
        } else if o.point >= points.len() {
            format!("point {} does not exist ({} points)", o.point, points.len())
        } else if !(o.pixel.x.is_finite() && o.pixel.y.is_finite()) {
            format!("pixel ({}, {}) is not finite", o.pixel.x, o.pixel.y)
        } else {
            continue;
        };
        return Err(BundleError::InvalidObservation { index, reason });
    }
    let mut used = vec![false; points.len()];
    for (index, l) in lengths.iter().enumerate() {
        let reason = if l.a >= points.len() || l.b >= points.len() || l.a == l.b {
            format!("points {} and {} must be two existing points", l.a, l.b)
        } else if used[l.a] || used[l.b] {
            "a point may take part in one length constraint only".to_owned()
        } else if !(l.length > 0.0 && l.length.is_finite()) {
            format!("length {} must be finite and positive", l.length)
        } else {
            used[l.a] = true;
            used[l.b] = true;
            continue;
        };
        return Err(BundleError::InvalidLength { index, reason });
    }
    Ok(())
}

fn layout(
    n_cams: usize,
    n_points: usize,
    observations: &[BundleObservation],
    lengths: &[LengthConstraint],
    opts: &BundleOptions,
) -> Layout {
    let mut offset = Vec::with_capacity(n_cams);
    let mut pose_dim = Vec::with_capacity(n_cams);
    let mut intr_dim = Vec::with_capacity(n_cams);
    let mut total = 0;
    for c in 0..n_cams {
        let p = if opts.fixed_poses.contains(&c) { 0 } else { 6 };
        let i = if opts.refine_intrinsics { 6 } else { 0 };
        offset.push(total);
        pose_dim.push(p);
        intr_dim.push(i);
        total += p + i;
    }
    let mut slot = vec![(usize::MAX, 0); n_points];
    let mut blocks = Vec::new();
    for l in lengths {
        slot[l.a] = (blocks.len(), 0);
        slot[l.b] = (blocks.len(), 1);
        blocks.push((l.a, Some(l.b), l.length));
    }
    for (p, s) in slot.iter_mut().enumerate() {
        if s.0 == usize::MAX {
            *s = (blocks.len(), 0);
            blocks.push((p, None, 0.0));
        }
    }
    let mut block_obs = vec![Vec::new(); blocks.len()];
    for (i, o) in observations.iter().enumerate() {
        block_obs[slot[o.point].0].push(i);
    }
    Layout {
        offset,
        pose_dim,
        intr_dim,
        total,
        slot,
        blocks,
        block_obs,
    }
}

struct Problem<'a> {
    observations: &'a [BundleObservation],
    opts: &'a BundleOptions,
    lay: Layout,
}

impl Problem<'_> {
    /// Robust cost, or infinity when a point falls behind a camera.
    fn cost(&self, cams: &[CameraParams], points: &[Point3<f64>]) -> f64 {
        let mut cost = 0.0;
        for o in self.observations {
            let Some(px) = cams[o.camera].project(&points[o.point]) else {
                return f64::INFINITY;
            };
            let s = (px - o.pixel).norm() / self.opts.pixel_sigma_px;
            cost += huber(s, self.opts.huber_k).0;
        }
        for &(a, b, len) in &self.lay.blocks {
            if let Some(b) = b {
                let r = ((points[a] - points[b]).norm() - len)
                    / (self.opts.length_sigma_fraction * len);
                cost += r * r;
            }
        }
        if cost.is_finite() {
            cost
        } else {
            f64::INFINITY
        }
    }

    fn cam_jacobian(&self, c: usize, j: &super::projection::ProjectionJacobian) -> CamJ {
        let mut jc = CamJ::zeros();
        let pd = self.lay.pose_dim[c];
        if pd > 0 {
            jc.fixed_view_mut::<2, 6>(0, 0).copy_from(&j.d_pose);
        }
        if self.lay.intr_dim[c] > 0 {
            jc.fixed_view_mut::<2, 4>(0, pd)
                .copy_from(&j.d_k.fixed_view::<2, 4>(0, 0));
            jc.fixed_view_mut::<2, 2>(0, pd + 4)
                .copy_from(&j.d_dist.fixed_view::<2, 2>(0, 0));
        }
        jc
    }

    /// One damped Schur-complement solve; `None` if the reduced system is not positive
    /// definite. Returns (camera step, per-block point steps).
    fn step(
        &self,
        cams: &[CameraParams],
        points: &[Point3<f64>],
        lambda: f64,
    ) -> Option<(DVector<f64>, Vec<Vector6<f64>>)> {
        let lay = &self.lay;
        let n = lay.total;
        let mut u = DMatrix::<f64>::zeros(n, n);
        let mut gc = DVector::<f64>::zeros(n);
        let sigma = self.opts.pixel_sigma_px;
        let k = self.opts.huber_k;
        // Per block: V, g, W per camera.
        let mut v_blocks = Vec::with_capacity(lay.blocks.len());
        let mut g_blocks = Vec::with_capacity(lay.blocks.len());
        let mut w_blocks: Vec<Vec<(usize, CamW)>> = Vec::with_capacity(lay.blocks.len());
        for (b, &(pa, pb, len)) in lay.blocks.iter().enumerate() {
            let mut v = SMatrix::<f64, 6, 6>::zeros();
            let mut g = Vector6::<f64>::zeros();
            let mut ws: Vec<(usize, CamW)> = Vec::new();
            for &oi in &lay.block_obs[b] {
                let o = &self.observations[oi];
                let c = o.camera;
                let j = cams[c].project_with_jacobian(&points[o.point])?;
                let r = (j.pixel - o.pixel) / sigma;
                let (_, w) = huber(r.norm(), k);
                let jp = j.d_point / sigma;
                let jc = self.cam_jacobian(c, &j) / sigma;
                let s = 3 * lay.slot[o.point].1;
                let mut vv = v.fixed_view_mut::<3, 3>(s, s);
                vv += w * jp.transpose() * jp;
                let mut gg = g.fixed_rows_mut::<3>(s);
                gg += w * jp.transpose() * r;
                let dim = lay.pose_dim[c] + lay.intr_dim[c];
                if dim > 0 {
                    let off = lay.offset[c];
                    let jtj = w * jc.transpose() * jc;
                    let mut uu = u.view_mut((off, off), (dim, dim));
                    uu += jtj.view((0, 0), (dim, dim));
                    let jtr = w * jc.transpose() * r;
                    let mut gcc = gc.rows_mut(off, dim);
                    gcc += jtr.rows(0, dim);
                    let wpart = w * jc.transpose() * jp;
                    let entry = match ws.iter().position(|(cc, _)| *cc == c) {
                        Some(i) => &mut ws[i].1,
                        None => {
                            ws.push((c, CamW::zeros()));
                            let last = ws.len() - 1;
                            &mut ws[last].1
                        }
                    };
                    let mut ew = entry.fixed_view_mut::<MAX_CAM_DIM, 3>(0, s);
                    ew += wpart;
                }
            }
            if let Some(pb) = pb {
                let d = points[pa] - points[pb];
                let dn = d.norm();
                let sl = self.opts.length_sigma_fraction * len;
                if dn > 0.0 {
                    let r = (dn - len) / sl;
                    let ju = d / (dn * sl);
                    let mut jl = Vector6::zeros();
                    jl.fixed_rows_mut::<3>(0).copy_from(&ju);
                    jl.fixed_rows_mut::<3>(3).copy_from(&(-ju));
                    v += jl * jl.transpose();
                    g += jl * r;
                }
            } else {
                // Unused second slot: identity keeps the block invertible; its step is 0.
                for i in 3..6 {
                    v[(i, i)] = 1.0;
                }
            }
            v_blocks.push(v);
            g_blocks.push(g);
            w_blocks.push(ws);
        }

        // Damping and Schur complement.
        let mut s = u.clone();
        for i in 0..n {
            s[(i, i)] += lambda * u[(i, i)].max(1e-9);
        }
        let mut rhs = -gc;
        let mut v_inv_blocks = Vec::with_capacity(v_blocks.len());
        for (b, v) in v_blocks.iter().enumerate() {
            let mut vd = *v;
            for i in 0..6 {
                vd[(i, i)] += lambda * v[(i, i)].max(1e-9);
            }
            let vinv = vd.cholesky()?.inverse();
            let ws = &w_blocks[b];
            for (c1, w1) in ws {
                let d1 = lay.pose_dim[*c1] + lay.intr_dim[*c1];
                let o1 = lay.offset[*c1];
                let w1v = w1 * vinv;
                let add = w1v * g_blocks[b];
                let mut r = rhs.rows_mut(o1, d1);
                r += add.rows(0, d1);
                for (c2, w2) in ws {
                    let d2 = lay.pose_dim[*c2] + lay.intr_dim[*c2];
                    let o2 = lay.offset[*c2];
                    let m = w1v * w2.transpose();
                    let mut sv = s.view_mut((o1, o2), (d1, d2));
                    sv -= m.view((0, 0), (d1, d2));
                }
            }
            v_inv_blocks.push(vinv);
        }
        let dc = if n > 0 {
            s.cholesky()?.solve(&rhs)
        } else {
            DVector::zeros(0)
        };
        let mut dp = Vec::with_capacity(v_blocks.len());
        for (b, vinv) in v_inv_blocks.iter().enumerate() {
            let mut r = -g_blocks[b];
            for (c, w) in &w_blocks[b] {
                let d = lay.pose_dim[*c] + lay.intr_dim[*c];
                let mut dcc = SMatrix::<f64, MAX_CAM_DIM, 1>::zeros();
                dcc.rows_mut(0, d).copy_from(&dc.rows(lay.offset[*c], d));
                r -= w.transpose() * dcc;
            }
            dp.push(vinv * r);
        }
        dc.iter()
            .chain(dp.iter().flat_map(|d| d.iter()))
            .all(|v| v.is_finite())
            .then_some((dc, dp))
    }

    fn apply(
        &self,
        cams: &[CameraParams],
        points: &[Point3<f64>],
        dc: &DVector<f64>,
        dp: &[Vector6<f64>],
    ) -> (Vec<CameraParams>, Vec<Point3<f64>>) {
        let lay = &self.lay;
        let mut cams = cams.to_vec();
        for (c, cam) in cams.iter_mut().enumerate() {
            let o = lay.offset[c];
            let pd = lay.pose_dim[c];
            if pd > 0 {
                let om = Vector3::new(dc[o], dc[o + 1], dc[o + 2]);
                let ta = Vector3::new(dc[o + 3], dc[o + 4], dc[o + 5]);
                cam.apply_pose_step(&om, &ta);
            }
            if lay.intr_dim[c] > 0 {
                for i in 0..4 {
                    cam.k[i] += dc[o + pd + i];
                }
                cam.dist[0] += dc[o + pd + 4];
                cam.dist[1] += dc[o + pd + 5];
            }
        }
        let mut points = points.to_vec();
        for (p, pt) in points.iter_mut().enumerate() {
            let (b, s) = lay.slot[p];
            pt.coords += dp[b].fixed_rows::<3>(3 * s);
        }
        (cams, points)
    }
}

fn to_model(c: &CameraModel, p: &CameraParams, index: usize) -> Result<CameraModel, BundleError> {
    let err = |source| BundleError::Camera {
        camera: index,
        source,
    };
    let intr = Intrinsics::new(p.k[0], p.k[1], p.k[2], p.k[3], p.k[4]).map_err(err)?;
    let pose = Pose::from_matrix(p.r, p.t).map_err(err)?;
    CameraModel::new(
        c.name(),
        c.size(),
        intr,
        Distortion::from_opencv(p.dist),
        pose,
    )
    .map_err(err)
}

/// Bundle adjustment of `cameras` and `points` against `observations` (and `lengths`).
/// Errors for invalid input; an input that cannot be improved comes back unchanged with
/// [`BundleTermination::NoProgress`].
pub fn bundle_adjust(
    cameras: &[CameraModel],
    points: &[Point3<f64>],
    observations: &[BundleObservation],
    lengths: &[LengthConstraint],
    opts: &BundleOptions,
) -> Result<BundleResult, BundleError> {
    validate(cameras, points, observations, lengths, opts)?;
    let lay = layout(cameras.len(), points.len(), observations, lengths, opts);
    let prob = Problem {
        observations,
        opts,
        lay,
    };
    let mut cams: Vec<CameraParams> = cameras.iter().map(params_of).collect();
    let mut pts = points.to_vec();
    for (i, o) in observations.iter().enumerate() {
        if cams[o.camera].project(&pts[o.point]).is_none() {
            return Err(BundleError::BehindCamera {
                observation: i,
                camera: cameras[o.camera].name().to_owned(),
                point: o.point,
            });
        }
    }
    let initial_cost = prob.cost(&cams, &pts);
    let mut cost = initial_cost;
    let mut lambda = 1e-4;
    let mut iterations = 0;
    let mut termination = BundleTermination::MaxIterations;
    while iterations < opts.max_iterations {
        iterations += 1;
        let candidate = prob
            .step(&cams, &pts, lambda)
            .map(|(dc, dp)| prob.apply(&cams, &pts, &dc, &dp));
        let new_cost = candidate
            .as_ref()
            .map_or(f64::INFINITY, |(c, p)| prob.cost(c, p));
        if new_cost < cost {
            let decrease = cost - new_cost;
            if let Some((c, p)) = candidate {
                cams = c;
                pts = p;
            }
            cost = new_cost;
            lambda = (lambda / 3.0).max(1e-12);
            if decrease <= opts.cost_tolerance * cost.max(f64::MIN_POSITIVE) {
                termination = BundleTermination::Converged;
                break;
            }
        } else {
            lambda *= 4.0;
            if lambda > 1e12 {
                termination = if cost == 0.0 {
                    BundleTermination::Converged
                } else {
                    BundleTermination::NoProgress
                };
                break;
            }
        }
    }

    let mut models = Vec::with_capacity(cameras.len());
    for (i, (c, p)) in cameras.iter().zip(&cams).enumerate() {
        models.push(to_model(c, p, i)?);
    }
    let mut sum_sq = vec![0.0; cameras.len()];
    let mut count = vec![0usize; cameras.len()];
    let mut residuals_px = Vec::with_capacity(observations.len());
    for o in observations {
        let e = cams[o.camera]
            .project(&pts[o.point])
            .map_or(f64::INFINITY, |px| (px - o.pixel).norm());
        sum_sq[o.camera] += e * e;
        count[o.camera] += 1;
        residuals_px.push(e);
    }
    let per_camera_rms_px = sum_sq
        .iter()
        .zip(&count)
        .map(|(s, &n)| (n > 0).then(|| (s / n as f64).sqrt()))
        .collect();
    let length_rms_error = (!lengths.is_empty()).then(|| {
        let s: f64 = lengths
            .iter()
            .map(|l| ((pts[l.a] - pts[l.b]).norm() - l.length).powi(2))
            .sum();
        (s / lengths.len() as f64).sqrt()
    });
    Ok(BundleResult {
        cameras: models,
        points: pts,
        iterations,
        initial_cost,
        final_cost: cost,
        termination,
        per_camera_rms_px,
        per_camera_observations: count,
        residuals_px,
        length_rms_error,
    })
}

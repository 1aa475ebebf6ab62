//! N-view linear triangulation (DLT), Hartley-normalised, by homogeneous least squares.
//!
//! Each view `i` with normalised projection matrix `P_i = [R_i | t_i]` and undistorted
//! normalised image point `(x_i, y_i)` gives two rows of `A X = 0`:
//!
//! ```text
//! x_i · p3ᵀ − p1ᵀ
//! y_i · p3ᵀ − p2ᵀ
//! ```
//!
//! Conditioning (Hartley & Zisserman §4.4, applied to triangulation): image points are in
//! normalised coordinates (`K⁻¹` applied, i.e. the per-view image normalisation), the world
//! is translated to the centroid of the camera centres and scaled so their RMS distance
//! from it is √3, and each view's rows are multiplied by its weight. The algebraic
//! residual of a view's rows is its normalised image error times the point's depth in
//! that camera; a second solve divides each view's rows by the depth the first solve
//! found, so that near and far cameras count by their image error, as in the
//! reprojection error (this is what makes the linear result close to the optimum; a
//! plain DLT, e.g. aniposelib's, over-trusts the far cameras). The solution is the
//! eigenvector of the 4×4 normal matrix `AᵀA` for its
//! smallest eigenvalue — the same right singular vector the SVD of `A` gives; the normal
//! matrix is cheaper for 2–16 views and, after normalisation, equally accurate (see
//! `benches/triangulate.rs`, which measures both; [`dlt_svd`] is kept as the reference).
//!
//! Degenerate cases never produce NaN: fewer than two views is `Ok(None)`; non-finite
//! input, bad weights, rays that are nearly parallel, a solution at infinity, or a solution
//! behind a camera is a typed [`DltError`].

use arrayvec::ArrayVec;
use nalgebra::{
    Matrix3, Matrix3x4, Matrix4, Point2, Point3, SMatrix, SymmetricEigen, Vector2, Vector3, Vector4,
};

use crate::camera::{CameraError, CameraModel};

/// Most views one point may be triangulated from.
pub const MAX_VIEWS: usize = 16;

/// Default smallest angle between two rays of a point (1°): below it depth is worse than
/// ~57× the lateral error, which is no 3-D point worth reporting.
pub const DEFAULT_MIN_RAY_ANGLE_RAD: f64 = 1.0 * std::f64::consts::PI / 180.0;

/// One view of a point on normalised coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalisedView {
    /// `[R | t]` of the camera (world→camera).
    pub pose: Matrix3x4<f64>,
    /// The undistorted normalised image point `(X/Z, Y/Z)`.
    pub point: Vector2<f64>,
    /// Relative weight of this view (> 0; 1 for equal weights).
    pub weight: f64,
}

/// Options of [`dlt`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DltOptions {
    /// Smallest accepted angle between the two most divergent rays, radians.
    pub min_ray_angle_rad: f64,
}

impl Default for DltOptions {
    fn default() -> Self {
        DltOptions {
            min_ray_angle_rad: DEFAULT_MIN_RAY_ANGLE_RAD,
        }
    }
}

/// A linearly triangulated point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DltPoint {
    /// The point, world frame.
    pub point: Point3<f64>,
    /// Conditioning figure of the normalised system, `√(λ₄ / λ_min(B))` (an upper bound
    /// of `σ₄ / σ₃`, see `solve_eigen`; [`dlt_svd`] reports `σ₄ / σ₃` itself): 0 for a
    /// perfectly determined point, tending to 1 as the point becomes undetermined (nearly
    /// parallel rays); grows with noise too.
    pub ambiguity: f64,
    /// Largest angle between any two of the point's rays, radians.
    pub max_ray_angle_rad: f64,
}

/// Why a point could not be triangulated.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DltError {
    /// More than [`MAX_VIEWS`] views.
    #[error("{views} views given; at most {MAX_VIEWS} are supported")]
    TooManyViews {
        /// Number of views.
        views: usize,
    },
    /// A view's image point or pose is NaN or infinite.
    #[error("view {view}: non-finite image point or pose")]
    NonFinite {
        /// Index of the view.
        view: usize,
    },
    /// A weight is not finite and positive.
    #[error("view {view}: weight {weight} must be finite and positive")]
    InvalidWeight {
        /// Index of the view.
        view: usize,
        /// The weight.
        weight: f64,
    },
    /// The rays are nearly parallel.
    #[error(
        "rays are nearly parallel: the widest pair meets at {angle_deg:.4}°, below \
         {min_deg:.4}°"
    )]
    ParallelRays {
        /// The largest ray angle, degrees.
        angle_deg: f64,
        /// The threshold, degrees.
        min_deg: f64,
    },
    /// The homogeneous solution is at infinity.
    #[error("the solution lies at infinity (rays do not converge)")]
    AtInfinity,
    /// The solution lies behind one of the cameras.
    #[error("view {view}: the triangulated point lies behind the camera (depth {depth})")]
    BehindCamera {
        /// Index of the view.
        view: usize,
        /// Depth in that camera's frame.
        depth: f64,
    },
    /// An observation could not be undistorted.
    #[error("view {view}: {source}")]
    Camera {
        /// Index of the view.
        view: usize,
        /// Why.
        source: CameraError,
    },
}

/// Stacked, normalised system: 2 rows per view.
struct System {
    /// Two rows per view, in view order.
    rows: ArrayVec<Vector4<f64>, { 2 * MAX_VIEWS }>,
    /// Third row of each view's normalised projection: `depth = p3 · X'`.
    depth_rows: ArrayVec<Vector4<f64>, MAX_VIEWS>,
    /// Maps normalised homogeneous world coordinates back: `X = X'/s + c`.
    centroid: Vector3<f64>,
    scale: f64,
    max_ray_angle_rad: f64,
}

fn build_system(views: &[NormalisedView], opts: &DltOptions) -> Result<Option<System>, DltError> {
    if views.len() > MAX_VIEWS {
        return Err(DltError::TooManyViews { views: views.len() });
    }
    if views.len() < 2 {
        return Ok(None);
    }
    // Validate, collect camera centres and world rays.
    let mut centres: ArrayVec<Vector3<f64>, MAX_VIEWS> = ArrayVec::new();
    let mut rays: ArrayVec<Vector3<f64>, MAX_VIEWS> = ArrayVec::new();
    for (i, v) in views.iter().enumerate() {
        if !(v.point.x.is_finite() && v.point.y.is_finite() && v.pose.iter().all(|e| e.is_finite()))
        {
            return Err(DltError::NonFinite { view: i });
        }
        if !(v.weight.is_finite() && v.weight > 0.0) {
            return Err(DltError::InvalidWeight {
                view: i,
                weight: v.weight,
            });
        }
        let r = v.pose.fixed_view::<3, 3>(0, 0);
        let t = v.pose.fixed_view::<3, 1>(0, 3);
        centres.push(-(r.transpose() * t));
        let d = r.transpose() * Vector3::new(v.point.x, v.point.y, 1.0);
        rays.push(d.normalize());
    }
    // Widest ray pair: the smallest cosine, turned into an angle once (atan2 of the cross
    // and dot products keeps small angles accurate).
    let (mut min_cos, mut widest) = (f64::INFINITY, (0, 0));
    for i in 0..rays.len() {
        for j in (i + 1)..rays.len() {
            let c = rays[i].dot(&rays[j]);
            if c < min_cos {
                min_cos = c;
                widest = (i, j);
            }
        }
    }
    let (i, j) = widest;
    let max_angle = rays[i].cross(&rays[j]).norm().atan2(rays[i].dot(&rays[j]));
    if !(max_angle >= opts.min_ray_angle_rad) {
        return Err(DltError::ParallelRays {
            angle_deg: max_angle.to_degrees(),
            min_deg: opts.min_ray_angle_rad.to_degrees(),
        });
    }
    let n = centres.len() as f64;
    let centroid = centres.iter().sum::<Vector3<f64>>() / n;
    let rms = (centres
        .iter()
        .map(|c| (c - centroid).norm_squared())
        .sum::<f64>()
        / n)
        .sqrt();
    // All centres coincide only for a degenerate rig; keep scale 1 then.
    let scale = if rms > 0.0 { 3f64.sqrt() / rms } else { 1.0 };
    let mut rows = ArrayVec::new();
    let mut depth_rows = ArrayVec::new();
    for v in views {
        // P' = P · T⁻¹ with T⁻¹ = [[I/s, c], [0, 1]]: columns 0..3 scale by 1/s, the last
        // becomes R c + t.
        let r = v.pose.fixed_view::<3, 3>(0, 0);
        let t = v.pose.fixed_view::<3, 1>(0, 3);
        let last = r * centroid + t;
        let p = |k: usize| {
            Vector4::new(
                r[(k, 0)] / scale,
                r[(k, 1)] / scale,
                r[(k, 2)] / scale,
                last[k],
            )
        };
        let (p1, p2, p3) = (p(0), p(1), p(2));
        // Unnormalised rows: their algebraic residual is depth × the normalised image
        // error; the depth reweighting pass in `solve` divides the depth out.
        rows.push((p3 * v.point.x - p1) * v.weight);
        rows.push((p3 * v.point.y - p2) * v.weight);
        depth_rows.push(p3);
    }
    Ok(Some(System {
        rows,
        depth_rows,
        centroid,
        scale,
        max_ray_angle_rad: max_angle,
    }))
}

fn finish(
    sys: &System,
    x: Vector4<f64>,
    ambiguity: f64,
    views: &[NormalisedView],
) -> Result<DltPoint, DltError> {
    let w = x.w;
    let norm = x.norm();
    if !(w.abs() > 1e-12 * norm) {
        return Err(DltError::AtInfinity);
    }
    let xn = Vector3::new(x.x, x.y, x.z) / w;
    let point = Point3::from(xn / sys.scale + sys.centroid);
    if !point.coords.iter().all(|v| v.is_finite()) {
        return Err(DltError::AtInfinity);
    }
    for (i, v) in views.iter().enumerate() {
        let depth = (v.pose * point.to_homogeneous()).z;
        if !(depth > 0.0) {
            return Err(DltError::BehindCamera { view: i, depth });
        }
    }
    Ok(DltPoint {
        point,
        ambiguity,
        max_ray_angle_rad: sys.max_ray_angle_rad,
    })
}

/// A homogeneous least-squares solver: the unit null vector and `σ₄/σ₃`.
type Solver = fn(&[Vector4<f64>]) -> (Vector4<f64>, f64);

/// Smallest eigenvalue of a symmetric 3×3 matrix, closed form (Smith 1961).
fn smallest_eigenvalue_sym3(b: &Matrix3<f64>) -> f64 {
    let p1 = b[(0, 1)].powi(2) + b[(0, 2)].powi(2) + b[(1, 2)].powi(2);
    let q = b.trace() / 3.0;
    let p2 = (b[(0, 0)] - q).powi(2) + (b[(1, 1)] - q).powi(2) + (b[(2, 2)] - q).powi(2) + 2.0 * p1;
    if !(p2 > 0.0) {
        return q;
    }
    let p = (p2 / 6.0).sqrt();
    let r = ((b - Matrix3::identity() * q) / p).determinant() / 2.0;
    let phi = r.clamp(-1.0, 1.0).acos() / 3.0;
    q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos()
}

/// The eigenvector of the 4×4 normal matrix `M = AᵀA` for its smallest eigenvalue — the
/// homogeneous least-squares solution, the same vector the SVD of `A` gives — and a
/// conditioning figure.
///
/// With `M = [[B, b], [bᵀ, c]]` the eigenvector is `(X, 1)` with `(B − λI) X = −b` and
/// `λ = c + bᵀX`. Newton's method on that secular equation, from `λ = 0`, converges
/// quadratically to the smallest eigenvalue in 2–4 steps of a 3×3 Cholesky solve: ~10×
/// cheaper than a general 4×4 eigen decomposition, and exact to rounding (tests check it
/// against the SVD). Falls back to the full decomposition if `B − λI` stops being
/// positive definite (only for degenerate geometry).
///
/// The figure is `√(λ₄ / λ_min(B))`; by eigenvalue interlacing `λ₄ ≤ λ_min(B) ≤ λ₃`, so it
/// bounds `σ₄/σ₃` from above: 0 for exact data, towards 1 as the point becomes
/// undetermined.
fn solve_eigen(rows: &[Vector4<f64>]) -> (Vector4<f64>, f64) {
    let mut m = Matrix4::zeros();
    for r in rows {
        m.ger(1.0, r, r, 1.0);
    }
    let b: Matrix3<f64> = m.fixed_view::<3, 3>(0, 0).into_owned();
    let bv: Vector3<f64> = m.fixed_view::<3, 1>(0, 3).into_owned();
    let c = m[(3, 3)];
    let scale = m.trace().max(f64::MIN_POSITIVE);
    let mut lambda = 0.0;
    for _ in 0..8 {
        let Some(chol) = (b - Matrix3::identity() * lambda).cholesky() else {
            return solve_full_eigen(&m);
        };
        let x = -chol.solve(&bv);
        let g = c + bv.dot(&x) - lambda;
        let step = g / (1.0 + x.norm_squared());
        lambda += step;
        if step.abs() <= 1e-15 * scale {
            let Some(chol) = (b - Matrix3::identity() * lambda).cholesky() else {
                return solve_full_eigen(&m);
            };
            let x = -chol.solve(&bv);
            let lmin_b = smallest_eigenvalue_sym3(&b);
            let ambiguity = if lmin_b > 0.0 {
                (lambda.max(0.0) / lmin_b).sqrt().min(1.0)
            } else {
                1.0
            };
            return (Vector4::new(x.x, x.y, x.z, 1.0), ambiguity);
        }
    }
    solve_full_eigen(&m)
}

/// The general symmetric eigen decomposition of the normal matrix (`σ₄/σ₃` exactly).
fn solve_full_eigen(m: &Matrix4<f64>) -> (Vector4<f64>, f64) {
    let eig = SymmetricEigen::new(*m);
    // Eigenvalues are σ²; sort to find the two smallest.
    let mut idx = [0usize, 1, 2, 3];
    idx.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let (l4, l3) = (
        eig.eigenvalues[idx[0]].max(0.0),
        eig.eigenvalues[idx[1]].max(0.0),
    );
    let ambiguity = if l3 > 0.0 { (l4 / l3).sqrt() } else { 1.0 };
    (eig.eigenvectors.column(idx[0]).into_owned(), ambiguity)
}

/// The same by the SVD of the stacked `2N × 4` system.
fn solve_svd(rows: &[Vector4<f64>]) -> (Vector4<f64>, f64) {
    // Pad to a fixed 32×4 matrix: zero rows do not change the right singular vectors.
    let mut a = SMatrix::<f64, { 2 * MAX_VIEWS }, 4>::zeros();
    for (i, r) in rows.iter().enumerate() {
        a.set_row(i, &r.transpose());
    }
    let svd = a.svd(false, true);
    let Some(v_t) = svd.v_t else {
        return (Vector4::zeros(), 1.0);
    };
    let mut idx = [0usize, 1, 2, 3];
    idx.sort_by(|&a, &b| svd.singular_values[a].total_cmp(&svd.singular_values[b]));
    let (s4, s3) = (svd.singular_values[idx[0]], svd.singular_values[idx[1]]);
    let ambiguity = if s3 > 0.0 { s4 / s3 } else { 1.0 };
    (v_t.row(idx[0]).transpose(), ambiguity)
}

/// Solves, then re-solves with each view's rows divided by its depth from the first
/// solution, so the minimised algebraic error is the normalised image error of each view
/// (close to the reprojection error) instead of the image error times depth.
fn solve(sys: &mut System, views: &[NormalisedView], solver: Solver) -> Result<DltPoint, DltError> {
    let (x, ambiguity) = solver(&sys.rows);
    let mut depths = [0.0; MAX_VIEWS];
    let mut mean = 0.0;
    for (i, p3) in sys.depth_rows.iter().enumerate() {
        depths[i] = p3.dot(&x) / x.w;
        if !(depths[i].is_finite() && depths[i] > 0.0) {
            // The first pass already fails cheirality or is at infinity: report that.
            return finish(sys, x, ambiguity, views);
        }
        mean += depths[i];
    }
    mean /= sys.depth_rows.len() as f64;
    for (i, d) in depths.iter().take(sys.depth_rows.len()).enumerate() {
        let k = mean / d;
        sys.rows[2 * i] *= k;
        sys.rows[2 * i + 1] *= k;
    }
    let (x, ambiguity) = solver(&sys.rows);
    finish(sys, x, ambiguity, views)
}

/// Triangulates one point from 2–[`MAX_VIEWS`] views by the normal-matrix eigenvector.
///
/// `Ok(None)` for fewer than two views; errors as documented on [`DltError`].
pub fn dlt(views: &[NormalisedView], opts: &DltOptions) -> Result<Option<DltPoint>, DltError> {
    let Some(mut sys) = build_system(views, opts)? else {
        return Ok(None);
    };
    solve(&mut sys, views, solve_eigen).map(Some)
}

/// The same triangulation by the SVD of the stacked `2N × 4` system: the reference
/// implementation [`dlt`] is measured against.
pub fn dlt_svd(views: &[NormalisedView], opts: &DltOptions) -> Result<Option<DltPoint>, DltError> {
    let Some(mut sys) = build_system(views, opts)? else {
        return Ok(None);
    };
    solve(&mut sys, views, solve_svd).map(Some)
}

/// One raw observation for [`triangulate_pixels`].
#[derive(Debug, Clone, Copy)]
pub struct PixelObservation<'a> {
    /// The camera that saw it.
    pub camera: &'a CameraModel,
    /// Raw (distorted) pixel.
    pub pixel: Point2<f64>,
    /// Relative weight (> 0).
    pub weight: f64,
}

/// A point triangulated from raw pixels, with its reprojection errors.
#[derive(Debug, Clone, PartialEq)]
pub struct Triangulation {
    /// The point, world frame.
    pub point: Point3<f64>,
    /// Per-view reprojection error, pixels (through the full lens model), in input order.
    pub errors_px: ArrayVec<f64, MAX_VIEWS>,
    /// RMS of `errors_px`.
    pub rms_px: f64,
    /// Conditioning figure of the linear solve (see [`DltPoint::ambiguity`]).
    pub ambiguity: f64,
    /// Largest angle between two rays, radians.
    pub max_ray_angle_rad: f64,
}

/// Undistorts each observation, triangulates linearly and reports reprojection errors in
/// pixels through the full lens model.
pub fn triangulate_pixels(
    observations: &[PixelObservation<'_>],
    opts: &DltOptions,
) -> Result<Option<Triangulation>, DltError> {
    if observations.len() > MAX_VIEWS {
        return Err(DltError::TooManyViews {
            views: observations.len(),
        });
    }
    let mut views: ArrayVec<NormalisedView, MAX_VIEWS> = ArrayVec::new();
    for (i, o) in observations.iter().enumerate() {
        let point = o
            .camera
            .undistort(o.pixel)
            .map_err(|source| DltError::Camera { view: i, source })?;
        views.push(NormalisedView {
            pose: o.camera.pose().matrix3x4(),
            point,
            weight: o.weight,
        });
    }
    let Some(p) = dlt(&views, opts)? else {
        return Ok(None);
    };
    Ok(Some(with_errors(
        observations,
        p.point,
        p.ambiguity,
        p.max_ray_angle_rad,
    )?))
}

/// Builds a [`Triangulation`] for `point`, computing per-view pixel errors.
pub fn with_errors(
    observations: &[PixelObservation<'_>],
    point: Point3<f64>,
    ambiguity: f64,
    max_ray_angle_rad: f64,
) -> Result<Triangulation, DltError> {
    if observations.len() > MAX_VIEWS {
        return Err(DltError::TooManyViews {
            views: observations.len(),
        });
    }
    let mut errors_px = ArrayVec::new();
    let mut sum_sq = 0.0;
    for (i, o) in observations.iter().enumerate() {
        let px = o
            .camera
            .project(&point)
            .map_err(|source| DltError::Camera { view: i, source })?;
        let e = (px - o.pixel).norm();
        sum_sq += e * e;
        errors_px.push(e);
    }
    let rms_px = (sum_sq / observations.len().max(1) as f64).sqrt();
    Ok(Triangulation {
        point,
        errors_px,
        rms_px,
        ambiguity,
        max_ray_angle_rad,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Intrinsics, Pose};
    use crate::distortion::Distortion;
    use crate::test_cameras::ring;
    use nalgebra::Rotation3;
    use ocellus_testkit::Rng;
    use proptest::prelude::*;

    fn rig(n: usize) -> Vec<CameraModel> {
        let k = Intrinsics::new(600.0, 600.0, 319.5, 239.5, 0.0).unwrap();
        let lens = Distortion::from_opencv([-0.2, 0.04, 0.0005, -0.0005, 0.0]);
        let height = |i| 1.8 + 0.1 * i as f64;
        ring(n, (k, lens), 2.5, 0.3, height, Point3::new(0.0, 0.0, 0.8))
    }

    fn views_of(cams: &[CameraModel], p: &Point3<f64>) -> Vec<NormalisedView> {
        cams.iter()
            .map(|c| {
                let pc = c.pose().to_camera(p);
                NormalisedView {
                    pose: c.pose().matrix3x4(),
                    point: Vector2::new(pc.x / pc.z, pc.y / pc.z),
                    weight: 1.0,
                }
            })
            .collect()
    }

    #[test]
    fn two_view_hand_computed_case() {
        // Cameras at x = 0 and x = 1 looking down +Z: the point (0.5, 0.2, 4) is seen at
        // x = 0.125 and x = −0.125, y = 0.05 in both.
        let v = |tx: f64, x: f64| NormalisedView {
            pose: Pose::from_rodrigues(Vector3::zeros(), Vector3::new(tx, 0.0, 0.0))
                .unwrap()
                .matrix3x4(),
            point: Vector2::new(x, 0.05),
            weight: 1.0,
        };
        let p = dlt(&[v(0.0, 0.125), v(-1.0, -0.125)], &DltOptions::default())
            .unwrap()
            .unwrap();
        assert!(
            (p.point - Point3::new(0.5, 0.2, 4.0)).norm() < 1e-12,
            "{p:?}"
        );
        assert!(p.ambiguity < 1e-6);
        // cos θ = (−0.125² + 0.05² + 1) / (0.125² + 0.05² + 1).
        let cos = (1.0 - 0.015625 + 0.0025) / (1.0 + 0.015625 + 0.0025);
        assert!((p.max_ray_angle_rad - f64::acos(cos)).abs() < 1e-12);
    }

    #[test]
    fn exact_projections_return_the_point_for_2_3_4_and_16_views() {
        for n in [2, 3, 4, 16] {
            let cams = rig(n);
            let p = Point3::new(0.31, -0.22, 0.93);
            let views = views_of(&cams, &p);
            for solver in [dlt, dlt_svd] {
                let got = solver(&views, &DltOptions::default()).unwrap().unwrap();
                let rel = (got.point - p).norm() / p.coords.norm();
                assert!(rel < 1e-9, "{n} views: relative error {rel}");
            }
        }
    }

    #[test]
    fn fast_eigen_solve_equals_the_svd_on_noisy_views() {
        let mut rng = Rng::xorshift64(0x1234_5678_9abc_def0);
        let mut u = || rng.uniform() - 0.5;
        for n in [2, 3, 4, 7, 16] {
            let cams = rig(n);
            for _ in 0..50 {
                let p = Point3::new(u(), u(), 0.8 + u());
                let mut views = views_of(&cams, &p);
                for v in &mut views {
                    v.point += Vector2::new(u(), u()) * 2e-3; // ~1 px
                    v.weight = 0.5 + u().abs();
                }
                let a = dlt(&views, &DltOptions::default()).unwrap().unwrap();
                let b = dlt_svd(&views, &DltOptions::default()).unwrap().unwrap();
                let d = (a.point - b.point).norm();
                assert!(d < 1e-10, "{n} views: eigen and SVD differ by {d}");
                assert!(a.ambiguity >= b.ambiguity * (1.0 - 1e-9) && a.ambiguity <= 1.0);
            }
        }
    }

    #[test]
    fn degenerate_inputs_are_typed_never_nan() {
        let cams = rig(3);
        let p = Point3::new(0.1, 0.1, 0.8);
        let views = views_of(&cams, &p);
        let o = DltOptions::default();
        assert_eq!(dlt(&views[..1], &o).unwrap(), None);
        assert_eq!(dlt(&[], &o).unwrap(), None);
        let mut bad = views.clone();
        bad[1].point.x = f64::NAN;
        assert_eq!(dlt(&bad, &o), Err(DltError::NonFinite { view: 1 }));
        let mut bad = views.clone();
        bad[2].weight = 0.0;
        assert!(matches!(
            dlt(&bad, &o),
            Err(DltError::InvalidWeight { view: 2, .. })
        ));
        let many = vec![views[0]; MAX_VIEWS + 1];
        assert!(matches!(dlt(&many, &o), Err(DltError::TooManyViews { .. })));
        // The same camera twice: parallel rays.
        assert!(matches!(
            dlt(&[views[0], views[0]], &o),
            Err(DltError::ParallelRays { .. })
        ));
        // Two cameras 1 mm apart looking at a point 3 m away: ~0.02°.
        let a = Pose::from_rodrigues(Vector3::zeros(), Vector3::zeros()).unwrap();
        let b = Pose::from_rodrigues(Vector3::zeros(), Vector3::new(-0.001, 0.0, 0.0)).unwrap();
        let vv = [
            NormalisedView {
                pose: a.matrix3x4(),
                point: Vector2::new(0.0, 0.0),
                weight: 1.0,
            },
            NormalisedView {
                pose: b.matrix3x4(),
                point: Vector2::new(-0.001 / 3.0, 0.0),
                weight: 1.0,
            },
        ];
        assert!(matches!(dlt(&vv, &o), Err(DltError::ParallelRays { .. })));
    }

    #[test]
    fn point_behind_a_camera_is_an_error() {
        // Two cameras facing each other along x; observations consistent with a point
        // *behind* camera 0 (between would be fine).
        let a = Pose::from_centre(Rotation3::identity(), Point3::new(0.0, 0.0, 0.0)).unwrap();
        let b = Pose::from_centre(
            Rotation3::from_axis_angle(&Vector3::y_axis(), 0.3),
            Point3::new(1.0, 0.0, 0.0),
        )
        .unwrap();
        let p = Point3::new(0.2, 0.1, -3.0);
        let view = |pose: &Pose| {
            let pc = pose.to_camera(&p);
            NormalisedView {
                pose: pose.matrix3x4(),
                point: Vector2::new(pc.x / pc.z, pc.y / pc.z),
                weight: 1.0,
            }
        };
        let r = dlt(&[view(&a), view(&b)], &DltOptions::default());
        assert!(matches!(r, Err(DltError::BehindCamera { .. })), "{r:?}");
    }

    #[test]
    fn weights_pull_towards_the_trusted_view() {
        let cams = rig(3);
        let p = Point3::new(0.0, 0.2, 0.7);
        let mut views = views_of(&cams, &p);
        views[2].point.x += 0.01; // a bad observation
        let equal = dlt(&views, &DltOptions::default()).unwrap().unwrap();
        views[2].weight = 0.01;
        let weighted = dlt(&views, &DltOptions::default()).unwrap().unwrap();
        assert!((weighted.point - p).norm() < 0.2 * (equal.point - p).norm());
    }

    #[test]
    fn noisy_rigs_error_scales_with_noise() {
        // Deterministic pseudo-noise: 0.2 px on 2, 3 and 4 cameras; 3-D error must be of
        // the order noise × depth / f ≈ 0.2 × 2.5 / 600 ≈ 0.8 mm and shrink with views.
        let mut rng = Rng::xorshift64(0x2545F4914F6CDD1D);
        let mut rms = Vec::new();
        for n in [2, 3, 4] {
            let cams = rig(n);
            let mut sum = 0.0;
            let trials = 300;
            for k in 0..trials {
                let p = Point3::new(
                    0.3 * (k as f64 * 0.7).sin(),
                    0.3 * (k as f64 * 1.3).cos(),
                    0.8 + 0.2 * (k as f64 * 0.4).sin(),
                );
                let obs: Vec<_> = cams
                    .iter()
                    .map(|c| {
                        let px = c.project(&p).unwrap();
                        PixelObservation {
                            camera: c,
                            pixel: px
                                + nalgebra::Vector2::new(0.2 * rng.gauss(), 0.2 * rng.gauss()),
                            weight: 1.0,
                        }
                    })
                    .collect();
                let t = triangulate_pixels(&obs, &DltOptions::default())
                    .unwrap()
                    .unwrap();
                sum += (t.point - p).norm_squared();
                assert!(t.rms_px < 1.5, "reprojection rms {}", t.rms_px);
            }
            rms.push((sum / trials as f64).sqrt());
        }
        assert!(rms[0] < 2.0e-3 && rms[0] > 1e-4, "2-view RMS {} m", rms[0]);
        assert!(rms[2] < rms[0], "more views must help: {rms:?}");
    }

    proptest! {
        #[test]
        fn dlt_of_exact_projections_is_exact(
            x in -0.8f64..0.8, y in -0.8f64..0.8, z in 0.2f64..1.6, n in 2usize..6
        ) {
            let cams = rig(n);
            let p = Point3::new(x, y, z);
            let got = dlt(&views_of(&cams, &p), &DltOptions::default()).unwrap().unwrap();
            prop_assert!((got.point - p).norm() <= 1e-9 * p.coords.norm().max(1.0));
            // And from raw distorted pixels, reprojection ≈ 0.
            let obs: Vec<_> = cams.iter().map(|c| PixelObservation {
                camera: c, pixel: c.project(&p).unwrap(), weight: 1.0 }).collect();
            let t = triangulate_pixels(&obs, &DltOptions::default()).unwrap().unwrap();
            prop_assert!(t.rms_px < 1e-6);
        }
    }
}

//! Levenberg–Marquardt refinement of one point's reprojection error.
//!
//! The DLT ([`crate::dlt`]) minimises an algebraic error on undistorted normalised
//! coordinates; what a calibrated rig actually measures is the pixel. [`refine_point`]
//! starts from a (DLT) estimate `X₀` and minimises
//!
//! ```text
//! cost(X) = Σᵢ wᵢ ‖project_i(X) − pixel_i‖²        (pixels², no factor ½)
//! ```
//!
//! through the full camera model of each view (world→camera `R, t`, perspective division,
//! OpenCV distortion, `K` with skew), with an analytic Jacobian:
//!
//! ```text
//! ∂pixel/∂X = K₂ · D(n) · ∂n/∂x_cam · R
//! K₂ = [[fx, skew], [0, fy]],  D = Distortion::jacobian(n),
//! ∂n/∂x_cam = [[1/z, 0, −x/z²], [0, 1/z, −y/z²]],  n = (x/z, y/z)
//! ```
//!
//! The 3×3 damped normal equations `(JᵀWJ + μI) δ = −JᵀWr` are solved by Cholesky; μ follows
//! Nielsen's update (Madsen, Nielsen & Tingleff, *Methods for Non-Linear Least Squares
//! Problems*, 2004, Algorithm 3.16): start at `τ · max diag(JᵀWJ)`, multiply by
//! `max(1/3, 1 − (2ρ − 1)³)` after an accepted step (gain ratio ρ > 0), by ν (2, 4, 8, …)
//! after a rejected one.
//!
//! A step is rejected (and the damping raised) when it would put the point on or behind
//! any camera, outside any camera's invertible lens region
//! ([`CameraModel::valid_radius`]), or make the cost non-finite; so the returned point is
//! always finite, in front of every camera and never costlier than the start. Nothing is
//! allocated: every quantity is a fixed-size nalgebra type.

use nalgebra::{Matrix2, Matrix2x3, Matrix3, Point3, Vector2, Vector3};

use crate::camera::CameraModel;
use crate::dlt::{self, DltError, DltOptions, PixelObservation, Triangulation};

/// Default iteration cap. From a DLT start with sub-pixel noise LM converges in 3–6
/// iterations (measured in this module's tests); 20 leaves room for poor starts.
pub const DEFAULT_MAX_ITERATIONS: usize = 20;

/// Default relative step tolerance: stop when `‖δ‖ ≤ tol · (‖X‖ + tol)` (Madsen et al.
/// ε₂). 1e-10 of a 3 m coordinate is 0.3 nm, far below any pixel noise.
pub const DEFAULT_STEP_TOLERANCE: f64 = 1e-10;

/// Default gradient tolerance: stop when `‖JᵀWr‖∞ ≤ tol` (pixels² per length unit).
/// With `JᵀJ ≈ (f/Z)² ≈ 6·10⁴ px²/m²` per view (f = 600 px, Z = 2.5 m), a 1e-10 gradient
/// corresponds to a remaining step of ~1e-15 m.
pub const DEFAULT_GRADIENT_TOLERANCE: f64 = 1e-10;

/// Default τ of the initial damping `μ₀ = τ · max diag(JᵀWJ)`. 1e-3: Madsen et al.'s
/// recommendation for a start believed to be close to the minimum (a DLT estimate is).
pub const DEFAULT_INITIAL_DAMPING: f64 = 1e-3;

/// Damping above which refinement gives up: the step would be ~1e-30 of a gradient step,
/// i.e. no step of any length reduces the cost while staying feasible.
const MAX_DAMPING: f64 = 1e30;

/// Options of [`refine_point`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RefineOptions {
    /// Most LM iterations (linear solves). 0 returns the start unchanged.
    pub max_iterations: usize,
    /// Relative step size at which to stop (see [`DEFAULT_STEP_TOLERANCE`]); ≥ 0.
    pub step_tolerance: f64,
    /// Infinity norm of the gradient at which to stop (see
    /// [`DEFAULT_GRADIENT_TOLERANCE`]); ≥ 0.
    pub gradient_tolerance: f64,
    /// τ of the initial damping (see [`DEFAULT_INITIAL_DAMPING`]); > 0.
    pub initial_damping: f64,
}

impl Default for RefineOptions {
    fn default() -> Self {
        RefineOptions {
            max_iterations: DEFAULT_MAX_ITERATIONS,
            step_tolerance: DEFAULT_STEP_TOLERANCE,
            gradient_tolerance: DEFAULT_GRADIENT_TOLERANCE,
            initial_damping: DEFAULT_INITIAL_DAMPING,
        }
    }
}

impl RefineOptions {
    /// Checks that every tolerance is finite and non-negative and the damping positive.
    pub fn validate(&self) -> Result<(), RefineError> {
        for (field, value) in [
            ("step_tolerance", self.step_tolerance),
            ("gradient_tolerance", self.gradient_tolerance),
        ] {
            if !(value.is_finite() && value >= 0.0) {
                return Err(RefineError::InvalidOption {
                    field,
                    value,
                    reason: "must be finite and non-negative",
                });
            }
        }
        if !(self.initial_damping.is_finite() && self.initial_damping > 0.0) {
            return Err(RefineError::InvalidOption {
                field: "initial_damping",
                value: self.initial_damping,
                reason: "must be finite and positive",
            });
        }
        Ok(())
    }
}

/// Why refinement stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Termination {
    /// The cost is exactly zero: the start reprojects perfectly.
    ZeroCost,
    /// The gradient fell below [`RefineOptions::gradient_tolerance`].
    Gradient,
    /// The step fell below [`RefineOptions::step_tolerance`].
    StepSize,
    /// [`RefineOptions::max_iterations`] were used up.
    MaxIterations,
    /// No feasible step reduced the cost even with the largest damping.
    NoProgress,
}

/// A refined point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refined {
    /// The refined point, world frame.
    pub point: Point3<f64>,
    /// LM iterations (linear solves, accepted or rejected).
    pub iterations: usize,
    /// `Σ wᵢ ‖project_i(X₀) − pixel_i‖²` at the start, pixels².
    pub initial_cost: f64,
    /// The same at `point`; never above `initial_cost`.
    pub final_cost: f64,
    /// True when a gradient, step-size or zero-cost criterion was met.
    pub converged: bool,
    /// Which criterion ended the iteration.
    pub termination: Termination,
}

/// Why a point could not be refined.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RefineError {
    /// Fewer than two observations: the point is not determined.
    #[error("{views} observation(s) given; refinement needs at least 2")]
    TooFewViews {
        /// Number of observations.
        views: usize,
    },
    /// The starting point is NaN or infinite.
    #[error("initial point ({x}, {y}, {z}) is not finite")]
    NonFiniteInitial {
        /// x.
        x: f64,
        /// y.
        y: f64,
        /// z.
        z: f64,
    },
    /// An observed pixel is NaN or infinite.
    #[error("view {view}: pixel ({u}, {v}) is not finite")]
    NonFinitePixel {
        /// Index of the observation.
        view: usize,
        /// u.
        u: f64,
        /// v.
        v: f64,
    },
    /// A weight is not finite and positive.
    #[error("view {view}: weight {weight} must be finite and positive")]
    InvalidWeight {
        /// Index of the observation.
        view: usize,
        /// The weight.
        weight: f64,
    },
    /// The starting point is on or behind a camera.
    #[error("view {view}: initial point lies behind the camera (depth {depth})")]
    BehindCamera {
        /// Index of the observation.
        view: usize,
        /// Depth in that camera's frame.
        depth: f64,
    },
    /// The starting point projects outside a camera's invertible lens region.
    #[error(
        "view {view}: initial point is outside the lens model's valid region (normalised \
         radius {radius:.4} > {r_max:.4})"
    )]
    OutsideLensModel {
        /// Index of the observation.
        view: usize,
        /// Undistorted normalised radius of the point in that camera.
        radius: f64,
        /// [`CameraModel::valid_radius`].
        r_max: f64,
    },
    /// An option is out of range.
    #[error("refine option {field} = {value} is invalid: {reason}")]
    InvalidOption {
        /// Which option.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// The linear triangulation that provides the start failed.
    #[error("linear triangulation: {source}")]
    Dlt {
        /// Why.
        #[from]
        source: DltError,
    },
}

/// Where a candidate point is infeasible.
enum Infeasible {
    Behind {
        view: usize,
        depth: f64,
    },
    Outside {
        view: usize,
        radius: f64,
        r_max: f64,
    },
}

/// Normalised undistorted coordinates of `p` in `camera`, checked for feasibility.
#[inline]
fn normalised(
    camera: &CameraModel,
    view: usize,
    p: &Point3<f64>,
) -> Result<(Vector3<f64>, Vector2<f64>), Infeasible> {
    let pc = camera.pose().to_camera(p);
    if !(pc.z > 0.0) {
        return Err(Infeasible::Behind { view, depth: pc.z });
    }
    let n = Vector2::new(pc.x / pc.z, pc.y / pc.z);
    let radius = n.norm();
    let r_max = camera.valid_radius();
    if !(radius <= r_max) {
        return Err(Infeasible::Outside {
            view,
            radius,
            r_max,
        });
    }
    Ok((pc, n))
}

/// Pixel of normalised point `n` and its Jacobian with respect to the world point.
#[inline]
fn project_with_jacobian(
    camera: &CameraModel,
    pc: &Vector3<f64>,
    n: Vector2<f64>,
) -> (Vector2<f64>, Matrix2x3<f64>) {
    let k = camera.intrinsics();
    let d = camera.distortion();
    let nd = d.distort(n);
    let px = k.to_pixel(nd).coords;
    let k2 = Matrix2::new(k.fx(), k.skew(), 0.0, k.fy());
    let iz = 1.0 / pc.z;
    let dn_dpc = Matrix2x3::new(iz, 0.0, -n.x * iz, 0.0, iz, -n.y * iz);
    let r: &Matrix3<f64> = camera.pose().rotation().matrix();
    let jac = k2 * d.jacobian(n) * dn_dpc * r;
    (px, jac)
}

/// Cost at `p`, or why `p` is infeasible.
fn cost_at(observations: &[PixelObservation<'_>], p: &Point3<f64>) -> Result<f64, Infeasible> {
    let mut cost = 0.0;
    for (i, o) in observations.iter().enumerate() {
        let (_, n) = normalised(o.camera, i, p)?;
        let px = o
            .camera
            .intrinsics()
            .to_pixel(o.camera.distortion().distort(n));
        cost += o.weight * (px - o.pixel).norm_squared();
    }
    Ok(cost)
}

/// Normal matrix `JᵀWJ`, gradient `JᵀWr` and cost at a feasible `p`.
fn linearise(
    observations: &[PixelObservation<'_>],
    p: &Point3<f64>,
) -> Result<(Matrix3<f64>, Vector3<f64>, f64), Infeasible> {
    let mut a = Matrix3::zeros();
    let mut g = Vector3::zeros();
    let mut cost = 0.0;
    for (i, o) in observations.iter().enumerate() {
        let (pc, n) = normalised(o.camera, i, p)?;
        let (px, j) = project_with_jacobian(o.camera, &pc, n);
        let r = px - o.pixel.coords;
        let jt = j.transpose();
        a += jt * j * o.weight;
        g += jt * r * o.weight;
        cost += o.weight * r.norm_squared();
    }
    Ok((a, g, cost))
}

/// Refines `initial` to minimise the weighted squared pixel reprojection error over
/// `observations` (see the module docs for the model, damping and stopping rules).
///
/// Errors for fewer than two observations, non-finite pixels or start, weights that are
/// not finite and positive, invalid options, and a start that is behind a camera or outside
/// a camera's lens model. Once started it always returns a finite, feasible point whose
/// cost is not above the start's; [`Refined::converged`] says whether a stopping criterion
/// (rather than the iteration cap or a stall) ended it.
pub fn refine_point(
    observations: &[PixelObservation<'_>],
    initial: Point3<f64>,
    opts: &RefineOptions,
) -> Result<Refined, RefineError> {
    opts.validate()?;
    if observations.len() < 2 {
        return Err(RefineError::TooFewViews {
            views: observations.len(),
        });
    }
    if !initial.coords.iter().all(|v| v.is_finite()) {
        return Err(RefineError::NonFiniteInitial {
            x: initial.x,
            y: initial.y,
            z: initial.z,
        });
    }
    for (i, o) in observations.iter().enumerate() {
        if !(o.pixel.x.is_finite() && o.pixel.y.is_finite()) {
            return Err(RefineError::NonFinitePixel {
                view: i,
                u: o.pixel.x,
                v: o.pixel.y,
            });
        }
        if !(o.weight.is_finite() && o.weight > 0.0) {
            return Err(RefineError::InvalidWeight {
                view: i,
                weight: o.weight,
            });
        }
    }
    let infeasible = |e: Infeasible| match e {
        Infeasible::Behind { view, depth } => RefineError::BehindCamera { view, depth },
        Infeasible::Outside {
            view,
            radius,
            r_max,
        } => RefineError::OutsideLensModel {
            view,
            radius,
            r_max,
        },
    };
    let (mut a, mut g, mut cost) = linearise(observations, &initial).map_err(infeasible)?;
    let initial_cost = cost;
    let mut x = initial;
    let done = |x: Point3<f64>, iterations, cost, termination| Refined {
        point: x,
        iterations,
        initial_cost,
        final_cost: cost,
        converged: matches!(
            termination,
            Termination::ZeroCost | Termination::Gradient | Termination::StepSize
        ),
        termination,
    };
    if cost == 0.0 {
        return Ok(done(x, 0, cost, Termination::ZeroCost));
    }
    if !(g.amax() > opts.gradient_tolerance) {
        return Ok(done(x, 0, cost, Termination::Gradient));
    }
    let mut mu = opts.initial_damping * a.diagonal().max();
    if !(mu > 0.0) {
        // A zero normal matrix (no view constrains the point); any damping works.
        mu = opts.initial_damping;
    }
    let mut nu = 2.0;
    for it in 1..=opts.max_iterations {
        let reject = |mu: &mut f64, nu: &mut f64| {
            *mu *= *nu;
            *nu *= 2.0;
        };
        let damped = a + Matrix3::from_diagonal_element(mu);
        let Some(chol) = damped.cholesky() else {
            reject(&mut mu, &mut nu);
            if !(mu < MAX_DAMPING) {
                return Ok(done(x, it, cost, Termination::NoProgress));
            }
            continue;
        };
        let step = chol.solve(&(-g));
        let step_norm = step.norm();
        if !step_norm.is_finite() {
            reject(&mut mu, &mut nu);
            if !(mu < MAX_DAMPING) {
                return Ok(done(x, it, cost, Termination::NoProgress));
            }
            continue;
        }
        if step_norm <= opts.step_tolerance * (x.coords.norm() + opts.step_tolerance) {
            return Ok(done(x, it, cost, Termination::StepSize));
        }
        let candidate = x + step;
        // Predicted decrease of the linear model, δᵀ(μδ − g) (> 0 for any μ > 0).
        let predicted = step.dot(&(step * mu - g));
        let accepted = match cost_at(observations, &candidate) {
            Ok(new_cost) if new_cost.is_finite() && new_cost < cost && predicted > 0.0 => {
                Some((cost - new_cost) / predicted)
            }
            _ => None,
        };
        match accepted {
            Some(rho) => {
                // The candidate was feasible a moment ago; linearise cannot fail on it,
                // but stay on the safe side and treat a failure as a rejection.
                match linearise(observations, &candidate) {
                    Ok((a_new, g_new, c_new)) => {
                        x = candidate;
                        a = a_new;
                        g = g_new;
                        cost = c_new;
                        mu *= (1.0 - (2.0 * rho - 1.0).powi(3)).max(1.0 / 3.0);
                        nu = 2.0;
                        if cost == 0.0 {
                            return Ok(done(x, it, cost, Termination::ZeroCost));
                        }
                        if !(g.amax() > opts.gradient_tolerance) {
                            return Ok(done(x, it, cost, Termination::Gradient));
                        }
                    }
                    Err(_) => reject(&mut mu, &mut nu),
                }
            }
            None => reject(&mut mu, &mut nu),
        }
        if !(mu < MAX_DAMPING) {
            return Ok(done(x, it, cost, Termination::NoProgress));
        }
    }
    Ok(done(
        x,
        opts.max_iterations,
        cost,
        Termination::MaxIterations,
    ))
}

/// DLT ([`dlt::triangulate_pixels`]), then [`refine_point`] from the DLT point, then
/// per-view pixel errors ([`dlt::with_errors`]) at the refined point.
///
/// `Ok(None)` exactly when the DLT gives no result (fewer than two views). `ambiguity`
/// and `max_ray_angle_rad` of the result are the DLT's. The refined point is returned even
/// when refinement hit its iteration cap: it is never worse in reprojection than the DLT
/// point. Call [`refine_point`] directly to see the iteration count and convergence flag.
///
/// ```
/// use nalgebra::{Point3, Rotation3, Vector3};
/// use ocellus_triangulate::camera::{CameraModel, Intrinsics, Pose};
/// use ocellus_triangulate::distortion::Distortion;
/// use ocellus_triangulate::dlt::{DltOptions, PixelObservation};
/// use ocellus_triangulate::refine::{triangulate_refined, RefineOptions};
///
/// let k = Intrinsics::new(600.0, 600.0, 320.0, 240.0, 0.0)?;
/// let lens = Distortion::from_opencv([-0.2, 0.04, 0.0, 0.0, 0.0]);
/// let cam = |x: f64| -> Result<CameraModel, ocellus_triangulate::camera::CameraError> {
///     let pose = Pose::from_centre(Rotation3::identity(), Point3::new(x, 0.0, 0.0))?;
///     CameraModel::new("c", (640, 480), k, lens, pose)
/// };
/// let (a, b) = (cam(0.0)?, cam(1.0)?);
/// let p = Point3::new(0.4, 0.1, 2.0);
/// let obs = [
///     PixelObservation { camera: &a, pixel: a.project(&p)?, weight: 1.0 },
///     PixelObservation { camera: &b, pixel: b.project(&p)?, weight: 1.0 },
/// ];
/// let t = triangulate_refined(&obs, &DltOptions::default(), &RefineOptions::default())?;
/// assert!(t.is_some_and(|t| (t.point - p).norm() < 1e-9));
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
pub fn triangulate_refined(
    observations: &[PixelObservation<'_>],
    dlt_opts: &DltOptions,
    refine_opts: &RefineOptions,
) -> Result<Option<Triangulation>, RefineError> {
    let Some(linear) = dlt::triangulate_pixels(observations, dlt_opts)? else {
        return Ok(None);
    };
    let refined = refine_point(observations, linear.point, refine_opts)?;
    Ok(Some(dlt::with_errors(
        observations,
        refined.point,
        linear.ambiguity,
        linear.max_ray_angle_rad,
    )?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::camera::{Intrinsics, Pose};
    use crate::distortion::Distortion;
    use crate::test_cameras;
    use nalgebra::{Point2, Rotation3};
    use ocellus_testkit::Rng;

    /// A camera at `centre` looking at `target` (y-down image, world z up), with skew and a
    /// strong barrel lens so that the full model matters.
    fn look_at(name: &str, centre: Point3<f64>, target: Point3<f64>, f: f64) -> CameraModel {
        let k = Intrinsics::new(f, 1.02 * f, 321.3, 238.1, 0.8).unwrap();
        let lens = Distortion::from_opencv([-0.27, 0.09, 0.0012, -0.0009, -0.01]);
        test_cameras::look_at(name, k, lens, centre, target)
    }

    /// An irregular rig of `n` cameras (3 or 4) at different distances and focal lengths.
    fn rig(n: usize) -> Vec<CameraModel> {
        let specs = [
            (Point3::new(2.4, 0.3, 1.9), 560.0),
            (Point3::new(-1.1, 2.2, 2.3), 640.0),
            (Point3::new(-1.6, -1.9, 1.5), 480.0),
            (Point3::new(0.6, -3.1, 2.8), 700.0),
        ];
        specs[..n]
            .iter()
            .enumerate()
            .map(|(i, &(c, f))| look_at(&format!("cam{i}"), c, Point3::new(0.0, 0.0, 0.8), f))
            .collect()
    }

    fn exact<'a>(cams: &'a [CameraModel], p: &Point3<f64>) -> Vec<PixelObservation<'a>> {
        cams.iter()
            .map(|c| PixelObservation {
                camera: c,
                pixel: c.project(p).unwrap(),
                weight: 1.0,
            })
            .collect()
    }

    #[test]
    fn analytic_jacobian_matches_finite_differences() {
        let cams = rig(4);
        for p in [
            Point3::new(0.1, -0.2, 0.9),
            Point3::new(-0.5, 0.4, 0.3),
            Point3::new(0.6, 0.5, 1.4),
        ] {
            for c in &cams {
                let (pc, n) = normalised(c, 0, &p).ok().unwrap();
                let (px, j) = project_with_jacobian(c, &pc, n);
                assert!((px - c.project(&p).unwrap().coords).norm() < 1e-12);
                let h = 1e-6;
                for k in 0..3 {
                    let mut d = Vector3::zeros();
                    d[k] = h;
                    let num =
                        (c.project(&(p + d)).unwrap() - c.project(&(p - d)).unwrap()) / (2.0 * h);
                    for row in 0..2 {
                        let rel = (j[(row, k)] - num[row]).abs() / j.amax();
                        assert!(rel < 1e-7, "{}: ∂{row}/∂{k} rel err {rel}", c.name());
                    }
                }
            }
        }
    }

    #[test]
    fn exact_data_stays_put() {
        let cams = rig(3);
        let p = Point3::new(0.21, -0.33, 0.74);
        let obs = exact(&cams, &p);
        let r = refine_point(&obs, p, &RefineOptions::default()).unwrap();
        assert!(
            (r.point - p).norm() <= 1e-9,
            "moved by {}",
            (r.point - p).norm()
        );
        assert!(r.converged);
        assert!(r.final_cost <= r.initial_cost && r.final_cost < 1e-18);
        // From the DLT start as well.
        let t = triangulate_refined(&obs, &DltOptions::default(), &RefineOptions::default())
            .unwrap()
            .unwrap();
        assert!((t.point - p).norm() <= 1e-9, "{}", (t.point - p).norm());
        // 1e-7 px is ~3e-10 m at 2 m: the LM step tolerance, not a bias.
        assert!(t.rms_px < 1e-7, "rms {} px", t.rms_px);
    }

    #[test]
    fn converges_from_a_poor_start() {
        let cams = rig(4);
        let p = Point3::new(-0.3, 0.2, 1.1);
        let obs = exact(&cams, &p);
        let start = p + Vector3::new(0.15, -0.1, 0.2);
        let r = refine_point(&obs, start, &RefineOptions::default()).unwrap();
        assert!(r.converged, "{r:?}");
        assert!((r.point - p).norm() <= 1e-9, "{r:?}");
        assert!(r.initial_cost > 1e3 && r.final_cost < 1e-15);
    }

    #[test]
    fn refinement_beats_dlt_in_reprojection_on_every_noisy_trial() {
        let mut rng = Rng::xorshift64(0x9E37_79B9_7F4A_7C15);
        let sigma_px = 0.5;
        for n in [3, 4] {
            let cams = rig(n);
            let (mut err_dlt, mut err_ref) = (0.0, 0.0);
            let (mut max_it, mut sum_it) = (0, 0);
            let trials = 200;
            for k in 0..trials {
                let p = Point3::new(
                    0.6 * (k as f64 * 0.71).sin(),
                    0.6 * (k as f64 * 1.37).cos(),
                    0.8 + 0.5 * (k as f64 * 0.43).sin(),
                );
                let obs: Vec<_> = exact(&cams, &p)
                    .into_iter()
                    .map(|o| PixelObservation {
                        pixel: o.pixel
                            + Vector2::new(sigma_px * rng.gauss(), sigma_px * rng.gauss()),
                        ..o
                    })
                    .collect();
                let lin = dlt::triangulate_pixels(&obs, &DltOptions::default())
                    .unwrap()
                    .unwrap();
                let r = refine_point(&obs, lin.point, &RefineOptions::default()).unwrap();
                assert!(r.converged, "trial {k}: {r:?}");
                let refined = dlt::with_errors(&obs, r.point, 0.0, 0.0).unwrap();
                assert!(
                    refined.rms_px <= lin.rms_px + 1e-12,
                    "trial {k}: refined {} px > DLT {} px",
                    refined.rms_px,
                    lin.rms_px
                );
                err_dlt += (lin.point - p).norm();
                err_ref += (r.point - p).norm();
                max_it = max_it.max(r.iterations);
                sum_it += r.iterations;
            }
            let (mean_dlt, mean_ref) = (err_dlt / trials as f64, err_ref / trials as f64);
            eprintln!(
                "{n} cams, σ = {sigma_px} px: mean 3-D error DLT {:.4} mm, refined {:.4} mm; \
                 iterations mean {:.2}, max {max_it}",
                mean_dlt * 1e3,
                mean_ref * 1e3,
                sum_it as f64 / trials as f64
            );
            assert!(mean_ref <= mean_dlt, "{n} cams: {mean_ref} > {mean_dlt}");
        }
    }

    #[test]
    fn weights_pull_towards_trusted_views_and_scale_the_cost() {
        let cams = rig(4);
        let p = Point3::new(0.1, 0.2, 0.9);
        let mut obs = exact(&cams, &p);
        obs[2].pixel += Vector2::new(6.0, -4.0); // a bad observation
        let opts = RefineOptions::default();
        let equal = refine_point(&obs, p, &opts).unwrap();
        obs[2].weight = 1e-3;
        let weighted = refine_point(&obs, p, &opts).unwrap();
        assert!((weighted.point - p).norm() < 0.01 * (equal.point - p).norm());
        // Scaling every weight scales the cost and leaves the minimum where it is.
        let scaled: Vec<_> = obs
            .iter()
            .map(|o| PixelObservation {
                weight: o.weight * 7.0,
                ..*o
            })
            .collect();
        let s = refine_point(&scaled, p, &opts).unwrap();
        assert!((s.point - weighted.point).norm() < 1e-9);
        assert!((s.final_cost - 7.0 * weighted.final_cost).abs() < 1e-9 * s.final_cost);
    }

    #[test]
    fn degenerate_input_is_a_typed_error_never_nan() {
        let cams = rig(3);
        let p = Point3::new(0.0, 0.1, 0.8);
        let obs = exact(&cams, &p);
        let o = RefineOptions::default();
        assert_eq!(
            refine_point(&obs[..1], p, &o),
            Err(RefineError::TooFewViews { views: 1 })
        );
        assert!(matches!(
            refine_point(&obs, Point3::new(f64::NAN, 0.0, 0.0), &o),
            Err(RefineError::NonFiniteInitial { .. })
        ));
        let mut bad = obs.clone();
        bad[1].pixel = Point2::new(f64::INFINITY, 3.0);
        assert!(matches!(
            refine_point(&bad, p, &o),
            Err(RefineError::NonFinitePixel { view: 1, .. })
        ));
        let mut bad = obs.clone();
        bad[2].weight = -1.0;
        assert!(matches!(
            refine_point(&bad, p, &o),
            Err(RefineError::InvalidWeight { view: 2, .. })
        ));
        // The start at a camera centre: behind (on) its image plane.
        assert!(matches!(
            refine_point(&obs, cams[1].centre_world(), &o),
            Err(RefineError::BehindCamera { view: 1, .. })
        ));
        let bad_opts = RefineOptions {
            step_tolerance: f64::NAN,
            ..o
        };
        assert!(matches!(
            refine_point(&obs, p, &bad_opts),
            Err(RefineError::InvalidOption {
                field: "step_tolerance",
                ..
            })
        ));
        // Through the DLT: one view is no result, NaN is an error.
        assert_eq!(
            triangulate_refined(&obs[..1], &DltOptions::default(), &o),
            Ok(None)
        );
        assert!(matches!(
            triangulate_refined(&bad, &DltOptions::default(), &o),
            Err(RefineError::Dlt { .. })
        ));
    }

    #[test]
    fn start_beyond_the_lens_fold_is_an_error() {
        // k1 = −0.3 folds at r = √(1/0.9) ≈ 1.054: a start at 60° off-axis (r ≈ 1.73) has
        // no meaningful projection.
        let lens = Distortion::from_opencv([-0.3, 0.0, 0.0, 0.0, 0.0]);
        let k = Intrinsics::new(600.0, 600.0, 320.0, 240.0, 0.0).unwrap();
        let cams: Vec<_> = [0.0, 1.0]
            .iter()
            .map(|&x| {
                let pose = Pose::from_centre(Rotation3::identity(), Point3::new(x, 0.0, 0.0));
                CameraModel::new("c", (640, 480), k, lens, pose.unwrap()).unwrap()
            })
            .collect();
        let obs = exact(&cams, &Point3::new(0.5, 0.0, 2.0));
        let start = Point3::new(0.5 + 3f64.sqrt(), 0.0, 1.0);
        assert!(matches!(
            refine_point(&obs, start, &RefineOptions::default()),
            Err(RefineError::OutsideLensModel { view: 0, .. })
        ));
    }

    #[test]
    fn parallel_rays_stay_finite() {
        // Two cameras at the same centre: depth along the ray is undetermined, JᵀJ is
        // rank 2. Damping keeps every step finite.
        let a = look_at(
            "a",
            Point3::new(2.0, 0.0, 1.0),
            Point3::new(0.0, 0.0, 0.8),
            600.0,
        );
        let b = look_at(
            "b",
            Point3::new(2.0, 0.0, 1.0),
            Point3::new(0.0, 0.3, 0.8),
            600.0,
        );
        let cams = [a, b];
        let p = Point3::new(0.1, 0.1, 0.8);
        let mut obs = exact(&cams, &p);
        obs[0].pixel.x += 0.7;
        let r = refine_point(
            &obs,
            p + Vector3::new(0.0, 0.0, 0.05),
            &RefineOptions::default(),
        )
        .unwrap();
        assert!(r.point.coords.iter().all(|v| v.is_finite()), "{r:?}");
        assert!(r.final_cost.is_finite() && r.final_cost <= r.initial_cost);
    }

    #[test]
    fn steps_behind_a_camera_are_rejected() {
        // Two pinhole cameras 1 apart looking along +Z at a point at depth 1. From a start
        // at depth 3 the Gauss–Newton step overshoots to depth 2·3 − 3²/1 = −3, behind both
        // cameras; LM must reject it, raise the damping and still reach the point.
        let k = Intrinsics::new(600.0, 600.0, 320.0, 240.0, 0.0).unwrap();
        let cams: Vec<_> = [0.0, 1.0]
            .iter()
            .map(|&x| {
                let pose = Pose::from_centre(Rotation3::identity(), Point3::new(x, 0.0, 0.0));
                CameraModel::new("c", (640, 480), k, Distortion::NONE, pose.unwrap()).unwrap()
            })
            .collect();
        let p = Point3::new(0.5, 0.05, 1.0);
        let obs = exact(&cams, &p);
        let start = Point3::new(0.5, 0.05, 3.0);
        let (a, g, _) = linearise(&obs, &start).ok().unwrap();
        let gn = start + a.cholesky().unwrap().solve(&(-g));
        assert!(gn.z < 0.0, "the undamped step should go behind: {gn}");
        let r = refine_point(&obs, start, &RefineOptions::default()).unwrap();
        assert!(r.converged, "{r:?}");
        assert!((r.point - p).norm() < 1e-9, "{r:?}");
    }
}

//! Ray-based pose fallback: PnP from a predicted pose.
//!
//! When a body has fewer than three labelled 3-D markers — markers occluded, or seen by
//! one camera only so that no 3-D point exists for them — its pose is refined from what
//! is left: 2-D detections (as world rays from
//! [`ocellus_triangulate::camera::CameraModel::ray`]) and any labelled
//! 3-D markers. **It needs a prior pose**: the body's prediction picks which detection is
//! which marker (nearest to the marker's predicted projection within a gate) and is the
//! starting point and a prior term of the refinement, so it only runs for a body that was
//! tracked within the coast time. With two markers in one camera the measurements alone
//! leave the pose undetermined; the prior makes the problem well posed, and with good
//! measurements it has little weight.
//!
//! Minimised (Levenberg–Marquardt over the 6 DoF, world-frame rotation increment
//! `R ← exp(δθ)·R`, `t ← t + δt`), with `Xₖ = R·mₖ + t`:
//!
//! ```text
//! Σ_rays  (f/σ_px)² · ‖[e₁·v, e₂·v] / (d·v)‖²       v = Xₖ − o, e₁ ⊥ e₂ ⊥ d
//! + Σ_3d  ‖Xₖ − pₖ‖² / σ²
//! + ‖t − t_pred‖² / σ_t² + ‖log(R·R_predᵀ)‖² / σ_θ²
//! ```
//!
//! The ray term is the reprojection error in an ideal camera looking along the ray, in
//! pixels of the real camera's focal length — lens distortion is handled once, by the
//! ray.

use super::Views;
use super::config::FallbackSettings;
use super::rigid_body::{Labels, MAX_BODY_MARKERS};
use arrayvec::ArrayVec;
use nalgebra::{Matrix3, Matrix6, Point2, Point3, Rotation3, Unit, Vector3, Vector6};

/// Most ray observations in one fallback (every marker in 16 cameras).
pub const MAX_RAYS: usize = MAX_BODY_MARKERS * 16;

/// A detection taken as a marker's ray.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayObservation {
    /// Marker index in the body model.
    pub marker: u8,
    /// Camera index.
    pub camera: u16,
    /// Ray origin (camera centre), world frame.
    pub origin: Point3<f64>,
    /// Unit ray direction, world frame.
    pub direction: Unit<Vector3<f64>>,
    /// Weight `f_px / σ_px` turning the angular residual into standard deviations.
    pub scale: f64,
}

/// A labelled 3-D marker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerObservation {
    /// Marker index in the body model.
    pub marker: u8,
    /// The point, world frame.
    pub position: Point3<f64>,
    /// Per-axis standard deviation, unit.
    pub sigma: f64,
}

/// The prior: the predicted pose and its uncertainty.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PosePrior {
    /// Predicted `r_world_body`.
    pub r_world_body: Rotation3<f64>,
    /// Predicted `t_world_body`.
    pub t_world_body: Vector3<f64>,
    /// Per-axis standard deviation of the predicted position, unit.
    pub sigma_t: f64,
    /// Standard deviation of the predicted orientation, radians.
    pub sigma_rad: f64,
}

/// A refined pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FallbackPose {
    /// `r_world_body`.
    pub r_world_body: Rotation3<f64>,
    /// `t_world_body`.
    pub t_world_body: Vector3<f64>,
    /// RMS of point-to-ray and marker-to-point distances, unit.
    pub residual: f64,
    /// Mean per-axis posterior variance of the position, unit².
    pub position_variance: f64,
}

/// Associates 2-D detections with markers that have no 3-D label: each marker's
/// predicted position is projected into every camera and takes the nearest free
/// detection within `gate_px` (a detection goes to the closer of two markers claiming
/// it). `used(c, i)` says whether detection `i` of camera `c` is already taken (by a 3-D
/// point). Appends to `out`.
pub fn associate<D: AsRef<[Point2<f64>]>>(
    markers: &[Point3<f64>],
    labels: &Labels,
    prior: &PosePrior,
    views: &Views<'_, D>,
    used: impl Fn(usize, usize) -> bool,
    settings: &FallbackSettings,
    out: &mut ArrayVec<RayObservation, MAX_RAYS>,
) {
    let (gate_px, sigma_px) = (settings.gate_px, settings.sigma_px);
    for (c, (cam, dets)) in views.cameras.iter().zip(views.detections).enumerate() {
        let dets = dets.as_ref();
        // (detection, distance²) per marker.
        let mut best: [Option<(usize, f64)>; MAX_BODY_MARKERS] = [None; MAX_BODY_MARKERS];
        for (k, m) in markers.iter().enumerate().take(MAX_BODY_MARKERS) {
            if labels[k].is_some() {
                continue;
            }
            let x = Point3::from(prior.r_world_body * m.coords + prior.t_world_body);
            let Ok(px) = cam.project(&x) else { continue };
            if !cam.in_image(px) {
                continue;
            }
            for (i, d) in dets.iter().enumerate() {
                if used(c, i) {
                    continue;
                }
                let d2 = (d - px).norm_squared();
                if d2 <= gate_px * gate_px && best[k].is_none_or(|(_, b)| d2 < b) {
                    best[k] = Some((i, d2));
                }
            }
        }
        // A detection claimed by two markers goes to the closer one.
        for k in 0..markers.len().min(MAX_BODY_MARKERS) {
            let Some((i, d2)) = best[k] else { continue };
            let lost = best
                .iter()
                .enumerate()
                .any(|(k2, b)| k2 != k && b.is_some_and(|(i2, e2)| i2 == i && (e2, k2) < (d2, k)));
            if lost {
                continue;
            }
            let Ok(ray) = cam.ray(dets[i]) else { continue };
            if out.is_full() {
                return;
            }
            out.push(RayObservation {
                marker: k as u8,
                camera: c as u16,
                origin: ray.origin,
                direction: ray.direction,
                scale: cam.intrinsics().fx().max(cam.intrinsics().fy()) / sigma_px,
            });
        }
    }
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Two unit vectors spanning the plane normal to `d`.
fn basis(d: &Vector3<f64>) -> (Vector3<f64>, Vector3<f64>) {
    let a = if d.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let e1 = d.cross(&a).normalize();
    let e2 = d.cross(&e1);
    (e1, e2)
}

struct Normal {
    h: Matrix6<f64>,
    g: Vector6<f64>,
    cost: f64,
    /// Σ squared world distances and their count (for the residual).
    dist2: f64,
    n: usize,
}

fn accumulate(
    markers: &[Point3<f64>],
    points: &[MarkerObservation],
    rays: &[RayObservation],
    prior: &PosePrior,
    r: &Rotation3<f64>,
    t: &Vector3<f64>,
) -> Normal {
    let mut h = Matrix6::zeros();
    let mut g = Vector6::zeros();
    let mut cost = 0.0;
    let (mut dist2, mut n) = (0.0, 0);
    let mut add = |j: &nalgebra::Matrix3x6<f64>, res: &Vector3<f64>| {
        h += j.transpose() * j;
        g += j.transpose() * res;
        cost += res.norm_squared();
    };
    for p in points {
        let Some(m) = markers.get(p.marker as usize) else {
            continue;
        };
        let y = r * m.coords;
        let x = y + t;
        let res = (x - p.position.coords) / p.sigma;
        let mut j = nalgebra::Matrix3x6::zeros();
        j.fixed_view_mut::<3, 3>(0, 0)
            .copy_from(&(-skew(&y) / p.sigma));
        j.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&(Matrix3::identity() / p.sigma));
        add(&j, &res);
        dist2 += (x - p.position.coords).norm_squared();
        n += 1;
    }
    for o in rays {
        let Some(m) = markers.get(o.marker as usize) else {
            continue;
        };
        let y = r * m.coords;
        let v = y + t - o.origin.coords;
        let d = o.direction.into_inner();
        let c = d.dot(&v);
        if !(c > 1e-9) {
            continue;
        }
        let (e1, e2) = basis(&d);
        let (a1, a2) = (e1.dot(&v), e2.dot(&v));
        let res = Vector3::new(o.scale * a1 / c, o.scale * a2 / c, 0.0);
        // ∂(aᵢ/c)/∂v = (eᵢ c − aᵢ d) / c²;  ∂v/∂δ = [−[y]×, I].
        let dv1 = (e1 * c - d * a1) * (o.scale / (c * c));
        let dv2 = (e2 * c - d * a2) * (o.scale / (c * c));
        let mut dvd = nalgebra::Matrix3x6::zeros();
        dvd.fixed_view_mut::<3, 3>(0, 0).copy_from(&(-skew(&y)));
        dvd.fixed_view_mut::<3, 3>(0, 3)
            .copy_from(&Matrix3::identity());
        let mut j = nalgebra::Matrix3x6::zeros();
        j.row_mut(0).copy_from(&(dv1.transpose() * dvd));
        j.row_mut(1).copy_from(&(dv2.transpose() * dvd));
        add(&j, &res);
        dist2 += (v - d * c).norm_squared();
        n += 1;
    }
    // Prior.
    let res_t = (t - prior.t_world_body) / prior.sigma_t;
    let mut j = nalgebra::Matrix3x6::zeros();
    j.fixed_view_mut::<3, 3>(0, 3)
        .copy_from(&(Matrix3::identity() / prior.sigma_t));
    add(&j, &res_t);
    let res_r = (r * prior.r_world_body.inverse()).scaled_axis() / prior.sigma_rad;
    let mut j = nalgebra::Matrix3x6::zeros();
    j.fixed_view_mut::<3, 3>(0, 0)
        .copy_from(&(Matrix3::identity() / prior.sigma_rad));
    add(&j, &res_r);
    Normal {
        h,
        g,
        cost,
        dist2,
        n,
    }
}

/// Refines the pose from the prior; `None` when the normal equations are singular or
/// nothing but the prior is observed.
pub fn refine(
    markers: &[Point3<f64>],
    points: &[MarkerObservation],
    rays: &[RayObservation],
    prior: &PosePrior,
    max_iterations: usize,
) -> Option<FallbackPose> {
    let mut r = prior.r_world_body;
    let mut t = prior.t_world_body;
    let mut ne = accumulate(markers, points, rays, prior, &r, &t);
    if ne.n == 0 {
        return None;
    }
    let mut lambda = 1e-4;
    for _ in 0..max_iterations {
        let mut a = ne.h;
        for i in 0..6 {
            a[(i, i)] *= 1.0 + lambda;
        }
        let delta = a.cholesky()?.solve(&(-ne.g));
        let r_new = Rotation3::from_scaled_axis(delta.fixed_rows::<3>(0).into_owned()) * r;
        let t_new = t + delta.fixed_rows::<3>(3);
        let ne_new = accumulate(markers, points, rays, prior, &r_new, &t_new);
        if ne_new.cost.is_finite() && ne_new.cost <= ne.cost {
            let converged = ne.cost - ne_new.cost <= 1e-12 * ne.cost || delta.norm() < 1e-12;
            r = r_new;
            t = t_new;
            ne = ne_new;
            lambda = (lambda * 0.1).max(1e-9);
            if converged {
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e6 {
                break;
            }
        }
    }
    let cov = ne.h.cholesky()?.inverse();
    let position_variance = (cov[(3, 3)] + cov[(4, 4)] + cov[(5, 5)]) / 3.0;
    let residual = (ne.dist2 / ne.n as f64).sqrt();
    if !(residual.is_finite() && position_variance.is_finite()) {
        return None;
    }
    Some(FallbackPose {
        r_world_body: r,
        t_world_body: t,
        residual,
        position_variance,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exact_rays_recover_the_pose_from_an_offset_prior() {
        let markers = [
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(0.1, 0.0, 0.0),
            Point3::new(0.0, 0.07, 0.0),
            Point3::new(0.03, 0.02, 0.05),
        ];
        let r_true = Rotation3::from_euler_angles(0.2, 0.1, -0.4);
        let t_true = Vector3::new(0.1, -0.05, 1.0);
        let cams = [Point3::new(0.0, -2.0, 1.5), Point3::new(2.0, 0.0, 1.2)];
        let mut rays = ArrayVec::<RayObservation, MAX_RAYS>::new();
        for (c, o) in cams.iter().enumerate() {
            for (k, m) in markers.iter().enumerate() {
                let x = r_true * m + t_true;
                rays.push(RayObservation {
                    marker: k as u8,
                    camera: c as u16,
                    origin: *o,
                    direction: Unit::new_normalize(x - o),
                    scale: 600.0 / 0.3,
                });
            }
        }
        let prior = PosePrior {
            r_world_body: Rotation3::from_euler_angles(0.0, 0.0, 0.03) * r_true,
            t_world_body: t_true + Vector3::new(0.004, -0.003, 0.002),
            sigma_t: 1e3,
            sigma_rad: 1e3,
        };
        let fit = refine(&markers, &[], &rays, &prior, 20).unwrap();
        assert!(
            (fit.t_world_body - t_true).norm() < 1e-6,
            "{:?}",
            fit.t_world_body
        );
        let a = nalgebra::UnitQuaternion::from_rotation_matrix(&fit.r_world_body)
            .angle_to(&nalgebra::UnitQuaternion::from_rotation_matrix(&r_true));
        assert!(a < 1e-6, "{a}");
        assert!(fit.residual < 1e-6);
    }
}

//! Point-set registration: Umeyama (rigid or similarity) and weighted Kabsch rigid-body
//! pose.
//!
//! Both find the proper rotation `R` (det +1), translation `t` and, for Umeyama with scale,
//! the scale `s` that minimise `Σᵢ wᵢ ‖dstᵢ − (s · R · srcᵢ + t)‖²` (Umeyama, *Least-squares
//! estimation of transformation parameters between two point patterns*, IEEE PAMI 13(4),
//! 1991). With weighted centroids `μ_src`, `μ_dst`, the centred cross-covariance
//! `Σ = Σᵢ wᵢ (dstᵢ − μ_dst)(srcᵢ − μ_src)ᵀ / Σ wᵢ = U D Vᵀ`:
//!
//! ```text
//! S = diag(1, 1, sign(det U · det V))    (turns a best-fit reflection into a rotation)
//! R = U S Vᵀ,   s = tr(D S) / σ²_src,   t = μ_dst − s R μ_src
//! ```
//!
//! Degenerate input is a typed [`RegistrationError`]: fewer than three points, mismatched
//! lengths, non-finite values, bad weights, coincident points (no spread) and collinear
//! points (the rotation about the line is undetermined: `σ₂(Σ) ≤`
//! [`COLLINEARITY_TOLERANCE`]` · σ₁(Σ)`).
//!
//! [`umeyama`] is for calibration (world-frame alignment, rig-to-rig): any number of
//! points, its per-point residuals are one `Vec`. [`kabsch`] is for the per-frame
//! rigid-body pose: at most [`MAX_MARKERS`] markers, nothing allocated.

use arrayvec::ArrayVec;
use nalgebra::{Matrix3, Point3, Rotation3, Vector3};

/// Most markers on one rigid body for [`kabsch`]. 32 is ~4× the marker count of common
/// motion-capture rigid bodies (4–8) and keeps [`RigidPose`] at ~300 bytes.
pub const MAX_MARKERS: usize = 32;

/// Relative threshold on the singular values of the centred cross-covariance: below
/// `σ₂ ≤ 1e-8 · σ₁` the points are treated as collinear. `σ₂/σ₁` is the squared ratio of the
/// spread across the line to the spread along it, so 1e-8 flags sets whose width is below
/// 1e-4 of their length (10 µm on a 10 cm marker tree); exactly collinear data gives ~1e-16.
pub const COLLINEARITY_TOLERANCE: f64 = 1e-8;

/// Relative threshold on the RMS spread of a point set about its centroid: below
/// `1e-12 · ‖centroid‖` (or exactly zero) the points coincide. Identical points give a
/// spread of rounding size, ~1e-16 of their magnitude.
pub const COINCIDENCE_TOLERANCE: f64 = 1e-12;

/// Jacobi sweeps allowed to the 3×3 SVD; it converges in well under 50 for any finite
/// matrix.
const SVD_MAX_ITERATIONS: usize = 200;

/// Which of the two point sets a [`RegistrationError`] is about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PointSet {
    /// The points being moved (`src`, `model_points_body`).
    Source,
    /// The points being matched (`dst`, `observed_world`).
    Destination,
}

impl std::fmt::Display for PointSet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            PointSet::Source => "source",
            PointSet::Destination => "destination",
        })
    }
}

/// Why two point sets could not be registered.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RegistrationError {
    /// The two sets (or the weights) have different lengths.
    #[error("length mismatch: {what} has {got} entries, expected {expected}")]
    LengthMismatch {
        /// `"destination"` or `"weights"`.
        what: &'static str,
        /// Its length.
        got: usize,
        /// The source's length.
        expected: usize,
    },
    /// Fewer than three points (with positive weight).
    #[error("{points} point(s) with positive weight; registration needs at least 3")]
    TooFewPoints {
        /// Number of usable points.
        points: usize,
    },
    /// More markers than [`MAX_MARKERS`].
    #[error("{markers} markers given; at most {MAX_MARKERS} are supported")]
    TooManyMarkers {
        /// Number of markers.
        markers: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("{set} point {index} is not finite")]
    NonFinite {
        /// Which set.
        set: PointSet,
        /// Index of the point.
        index: usize,
    },
    /// A weight is negative or not finite.
    #[error("weight {index} = {weight} must be finite and non-negative")]
    InvalidWeight {
        /// Index of the weight.
        index: usize,
        /// Its value.
        weight: f64,
    },
    /// The points of one set coincide.
    #[error("{set} points coincide (RMS spread {spread:.3e})")]
    Coincident {
        /// Which set.
        set: PointSet,
        /// RMS distance from the centroid.
        spread: f64,
    },
    /// The points are collinear: the rotation about their line is undetermined.
    #[error(
        "points are collinear: singular value ratio σ₂/σ₁ = {ratio:.3e} is below \
         {COLLINEARITY_TOLERANCE:e}"
    )]
    Collinear {
        /// `σ₂ / σ₁` of the centred cross-covariance.
        ratio: f64,
    },
    /// The 3×3 SVD did not converge (only for pathological magnitudes).
    #[error("the SVD of the cross-covariance did not converge")]
    NoConvergence,
}

/// A fitted similarity `dst ≈ scale · r_dst_src · src + t_dst_src`, from [`umeyama`].
#[derive(Debug, Clone, PartialEq)]
pub struct Similarity {
    /// Rotation from the source frame to the destination frame (det +1).
    pub r_dst_src: Rotation3<f64>,
    /// Translation, destination frame.
    pub t_dst_src: Vector3<f64>,
    /// Scale; exactly 1 when fitted without scale.
    pub scale: f64,
    /// Per-point residual `‖dstᵢ − transform(srcᵢ)‖`, destination units, input order.
    pub residuals: Vec<f64>,
    /// RMS of `residuals`.
    pub rms: f64,
}

impl Similarity {
    /// Maps a source-frame point into the destination frame.
    pub fn transform(&self, p_src: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.scale * (self.r_dst_src * p_src.coords) + self.t_dst_src)
    }
}

/// A rigid-body pose `p_world = r_world_body · p_body + t_world_body`, from [`kabsch`].
#[derive(Debug, Clone, PartialEq)]
pub struct RigidPose {
    /// Rotation from the body frame to the world frame (det +1).
    pub r_world_body: Rotation3<f64>,
    /// Position of the body origin, world frame.
    pub t_world_body: Vector3<f64>,
    /// Per-marker residual `‖observedᵢ − pose(modelᵢ)‖`, world units, input order
    /// (markers with weight 0 included).
    pub residuals: ArrayVec<f64, MAX_MARKERS>,
    /// Weighted RMS `√(Σ wᵢ eᵢ² / Σ wᵢ)` of the residuals.
    pub rms: f64,
}

impl RigidPose {
    /// Maps a body-frame point into the world frame.
    pub fn transform(&self, p_body: &Point3<f64>) -> Point3<f64> {
        Point3::from(self.r_world_body * p_body.coords + self.t_world_body)
    }
}

/// The transform shared by both fits.
struct Fit {
    r: Rotation3<f64>,
    t: Vector3<f64>,
    scale: f64,
}

/// Checks lengths, finiteness and weights; returns the number of positively weighted
/// points.
fn validate(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    weights: Option<&[f64]>,
) -> Result<usize, RegistrationError> {
    if dst.len() != src.len() {
        return Err(RegistrationError::LengthMismatch {
            what: "destination",
            got: dst.len(),
            expected: src.len(),
        });
    }
    if let Some(w) = weights
        && w.len() != src.len()
    {
        return Err(RegistrationError::LengthMismatch {
            what: "weights",
            got: w.len(),
            expected: src.len(),
        });
    }
    for (set, points) in [(PointSet::Source, src), (PointSet::Destination, dst)] {
        if let Some(index) = points
            .iter()
            .position(|p| !p.coords.iter().all(|v| v.is_finite()))
        {
            return Err(RegistrationError::NonFinite { set, index });
        }
    }
    let used = match weights {
        None => src.len(),
        Some(w) => {
            if let Some(index) = w.iter().position(|&x| !(x.is_finite() && x >= 0.0)) {
                return Err(RegistrationError::InvalidWeight {
                    index,
                    weight: w[index],
                });
            }
            w.iter().filter(|&&x| x > 0.0).count()
        }
    };
    if used < 3 {
        return Err(RegistrationError::TooFewPoints { points: used });
    }
    Ok(used)
}

/// Weighted Umeyama on validated input (see the module docs).
fn fit(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    weights: Option<&[f64]>,
    with_scale: bool,
) -> Result<Fit, RegistrationError> {
    let weight = |i: usize| weights.map_or(1.0, |w| w[i]);
    // Two passes: centroids, then centred sums (more accurate than one pass when the
    // points are far from the origin).
    let mut w_sum = 0.0;
    let mut mu_src = Vector3::zeros();
    let mut mu_dst = Vector3::zeros();
    for (i, (s, d)) in src.iter().zip(dst).enumerate() {
        let w = weight(i);
        w_sum += w;
        mu_src += s.coords * w;
        mu_dst += d.coords * w;
    }
    mu_src /= w_sum;
    mu_dst /= w_sum;
    let mut var_src = 0.0;
    let mut var_dst = 0.0;
    let mut cov = Matrix3::zeros();
    for (i, (s, d)) in src.iter().zip(dst).enumerate() {
        let w = weight(i);
        let (cs, cd) = (s.coords - mu_src, d.coords - mu_dst);
        var_src += w * cs.norm_squared();
        var_dst += w * cd.norm_squared();
        cov += cd * cs.transpose() * w;
    }
    var_src /= w_sum;
    var_dst /= w_sum;
    cov /= w_sum;
    for (set, var, mu) in [
        (PointSet::Source, var_src, mu_src),
        (PointSet::Destination, var_dst, mu_dst),
    ] {
        let spread = var.sqrt();
        if !(spread > COINCIDENCE_TOLERANCE * mu.norm()) || spread == 0.0 {
            return Err(RegistrationError::Coincident { set, spread });
        }
    }
    let svd = cov
        .try_svd(true, true, f64::EPSILON, SVD_MAX_ITERATIONS)
        .ok_or(RegistrationError::NoConvergence)?;
    let (Some(u), Some(v_t)) = (svd.u, svd.v_t) else {
        return Err(RegistrationError::NoConvergence);
    };
    // Singular values are sorted in descending order by `try_svd`.
    let d = svd.singular_values;
    let ratio = if d[0] > 0.0 { d[1] / d[0] } else { 0.0 };
    if !(ratio > COLLINEARITY_TOLERANCE) {
        return Err(RegistrationError::Collinear { ratio });
    }
    let sign = if u.determinant() * v_t.determinant() < 0.0 {
        -1.0
    } else {
        1.0
    };
    let s_diag = Vector3::new(1.0, 1.0, sign);
    let r = Rotation3::from_matrix_unchecked(u * Matrix3::from_diagonal(&s_diag) * v_t);
    let scale = if with_scale {
        d.dot(&s_diag) / var_src
    } else {
        1.0
    };
    let t = mu_dst - (r * mu_src) * scale;
    Ok(Fit { r, t, scale })
}

/// Umeyama's least-squares similarity (`with_scale`) or rigid transform between matched
/// point sets: `dst ≈ scale · r_dst_src · src + t_dst_src` with a proper rotation. A
/// reflected `dst` still gets the best proper rotation, with large residuals.
///
/// For calibration-time use: any number of points; allocates the residual `Vec`. For a
/// per-frame rigid body use [`kabsch`].
pub fn umeyama(
    src: &[Point3<f64>],
    dst: &[Point3<f64>],
    with_scale: bool,
) -> Result<Similarity, RegistrationError> {
    validate(src, dst, None)?;
    let f = fit(src, dst, None, with_scale)?;
    let mut sum_sq = 0.0;
    let residuals: Vec<f64> = src
        .iter()
        .zip(dst)
        .map(|(s, d)| {
            let e = (d.coords - (f.r * s.coords * f.scale + f.t)).norm();
            sum_sq += e * e;
            e
        })
        .collect();
    Ok(Similarity {
        r_dst_src: f.r,
        t_dst_src: f.t,
        scale: f.scale,
        rms: (sum_sq / src.len() as f64).sqrt(),
        residuals,
    })
}

/// Kabsch rigid-body pose from a known marker set: finds
/// `observed_world ≈ r_world_body · model_points_body + t_world_body` (proper rotation,
/// no scale), optionally weighted (weight ≥ 0; 0 leaves a marker, e.g. an occluded one,
/// out of the fit while still reporting its residual). At least three markers need a
/// positive weight, at most [`MAX_MARKERS`] markers in all. Allocates nothing.
///
/// ```
/// use nalgebra::{Point3, Rotation3, Vector3};
/// use ocellus_triangulate::registration::kabsch;
///
/// let body = [
///     Point3::new(0.0, 0.0, 0.0),
///     Point3::new(0.1, 0.0, 0.0),
///     Point3::new(0.0, 0.1, 0.0),
///     Point3::new(0.0, 0.0, 0.1),
/// ];
/// let r = Rotation3::from_axis_angle(&Vector3::z_axis(), 0.5);
/// let t = Vector3::new(1.0, 2.0, 0.5);
/// let seen: Vec<_> = body.iter().map(|p| r * p + t).collect();
/// let pose = kabsch(&body, &seen, None)?;
/// assert!((pose.t_world_body - t).norm() < 1e-12 && pose.rms < 1e-12);
/// # Ok::<(), ocellus_triangulate::registration::RegistrationError>(())
/// ```
pub fn kabsch(
    model_points_body: &[Point3<f64>],
    observed_world: &[Point3<f64>],
    weights: Option<&[f64]>,
) -> Result<RigidPose, RegistrationError> {
    if model_points_body.len() > MAX_MARKERS {
        return Err(RegistrationError::TooManyMarkers {
            markers: model_points_body.len(),
        });
    }
    validate(model_points_body, observed_world, weights)?;
    let f = fit(model_points_body, observed_world, weights, false)?;
    let mut residuals = ArrayVec::new();
    let (mut sum_sq, mut w_sum) = (0.0, 0.0);
    for (i, (m, o)) in model_points_body.iter().zip(observed_world).enumerate() {
        let e = (o.coords - (f.r * m.coords + f.t)).norm();
        let w = weights.map_or(1.0, |w| w[i]);
        sum_sq += w * e * e;
        w_sum += w;
        residuals.push(e);
    }
    Ok(RigidPose {
        r_world_body: f.r,
        t_world_body: f.t,
        residuals,
        rms: (sum_sq / w_sum).sqrt(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ocellus_testkit::Rng;

    /// A non-planar marker tree, body frame (metres).
    fn markers() -> Vec<Point3<f64>> {
        vec![
            Point3::new(0.0, 0.0, 0.0),
            Point3::new(0.12, 0.0, 0.0),
            Point3::new(0.0, 0.08, 0.0),
            Point3::new(0.03, 0.02, 0.05),
            Point3::new(-0.04, 0.06, 0.02),
        ]
    }

    fn apply(
        r: &Rotation3<f64>,
        t: &Vector3<f64>,
        s: f64,
        pts: &[Point3<f64>],
    ) -> Vec<Point3<f64>> {
        pts.iter()
            .map(|p| Point3::from(s * (r * p.coords) + t))
            .collect()
    }

    #[test]
    fn hand_computed_quarter_turn_about_z() {
        // R_z(90°): (x, y, z) → (−y, x, z); then + (1, 2, 3).
        let src = [
            Point3::new(1.0, 0.0, 0.0),
            Point3::new(0.0, 1.0, 0.0),
            Point3::new(0.0, 0.0, 1.0),
            Point3::new(1.0, 1.0, 1.0),
        ];
        let dst = [
            Point3::new(1.0, 3.0, 3.0),
            Point3::new(0.0, 2.0, 3.0),
            Point3::new(1.0, 2.0, 4.0),
            Point3::new(0.0, 3.0, 4.0),
        ];
        let want = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
        let s = umeyama(&src, &dst, true).unwrap();
        assert!((s.r_dst_src.matrix() - want).amax() < 1e-14, "{s:?}");
        assert!((s.t_dst_src - Vector3::new(1.0, 2.0, 3.0)).amax() < 1e-14);
        assert!((s.scale - 1.0).abs() < 1e-14);
        assert!(s.rms < 1e-14 && s.residuals.len() == 4);
        let k = kabsch(&src, &dst, None).unwrap();
        assert!((k.r_world_body.matrix() - want).amax() < 1e-14);
        assert!((k.t_world_body - Vector3::new(1.0, 2.0, 3.0)).amax() < 1e-14);
        assert!((k.transform(&src[3]) - dst[3]).norm() < 1e-14);
    }

    #[test]
    fn random_rotations_are_recovered_exactly_with_and_without_scale() {
        let mut rng = Rng::xorshift64(0xD1B5_4A32_D192_ED03);
        for _ in 0..200 {
            let n = 3 + (rng.uniform() * 20.0) as usize;
            let src: Vec<_> = (0..n).map(|_| rng.point_in_cube(1.0)).collect();
            let r = rng.rotation();
            let t = rng.point_in_cube(5.0).coords;
            let scale = 0.1 + 10.0 * rng.uniform();
            let dst = apply(&r, &t, scale, &src);
            let s = umeyama(&src, &dst, true).unwrap();
            assert!((s.r_dst_src.matrix() - r.matrix()).amax() < 1e-10);
            assert!((s.t_dst_src - t).amax() < 1e-10);
            assert!((s.scale - scale).abs() < 1e-10 * scale);
            assert!(s.rms < 1e-10 * scale);
            assert!((s.r_dst_src.matrix().determinant() - 1.0).abs() < 1e-12);
            // Rigid data: Umeyama without scale and Kabsch agree with each other and the truth.
            let rigid = apply(&r, &t, 1.0, &src);
            let u = umeyama(&src, &rigid, false).unwrap();
            assert_eq!(u.scale, 1.0);
            if n <= MAX_MARKERS {
                let k = kabsch(&src, &rigid, None).unwrap();
                assert!((k.r_world_body.matrix() - r.matrix()).amax() < 1e-10);
                assert!((k.t_world_body - t).amax() < 1e-10);
                assert!((k.r_world_body.matrix() - u.r_dst_src.matrix()).amax() < 1e-12);
                assert!((k.t_world_body - u.t_dst_src).amax() < 1e-12);
                assert!(k.rms < 1e-10);
            }
        }
    }

    #[test]
    fn planar_marker_sets_work() {
        // Coplanar points: one singular value is 0 and det U · det V may be −1; the sign
        // correction must still give the exact rotation.
        let mut rng = Rng::xorshift64(7);
        let src: Vec<_> = (0..6)
            .map(|_| Point3::new(rng.uniform(), rng.uniform(), 0.0))
            .collect();
        for _ in 0..50 {
            let r = rng.rotation();
            let t = rng.point_in_cube(2.0).coords;
            let k = kabsch(&src, &apply(&r, &t, 1.0, &src), None).unwrap();
            assert!((k.r_world_body.matrix() - r.matrix()).amax() < 1e-10);
            assert!(k.rms < 1e-12);
        }
    }

    #[test]
    fn mirrored_set_gets_a_proper_rotation_with_large_residual() {
        let src = markers();
        let mirror: Vec<_> = src.iter().map(|p| Point3::new(p.x, p.y, -p.z)).collect();
        for fit in [
            umeyama(&src, &mirror, false).unwrap().r_dst_src,
            umeyama(&src, &mirror, true).unwrap().r_dst_src,
            kabsch(&src, &mirror, None).unwrap().r_world_body,
        ] {
            assert!((fit.matrix().determinant() - 1.0).abs() < 1e-12, "{fit:?}");
        }
        let k = kabsch(&src, &mirror, None).unwrap();
        // The z extent of the tree is 5 cm; a reflection cannot be matched to within mm.
        assert!(k.rms > 5e-3, "rms {}", k.rms);
    }

    #[test]
    fn residual_rms_matches_the_noise() {
        let mut rng = Rng::xorshift64(0x1234_5678_9ABC_DEF1);
        let sigma = 1e-3;
        let src: Vec<_> = (0..MAX_MARKERS).map(|_| rng.point_in_cube(0.2)).collect();
        let (mut sum_sq, mut count) = (0.0, 0);
        for _ in 0..100 {
            let r = rng.rotation();
            let t = rng.point_in_cube(3.0).coords;
            let noisy: Vec<_> = apply(&r, &t, 1.0, &src)
                .into_iter()
                .map(|p| p + rng.gauss_vector3(sigma))
                .collect();
            let k = kabsch(&src, &noisy, None).unwrap();
            sum_sq += k.rms * k.rms;
            count += 1;
            // Rotation error of order σ / (marker spread · √n).
            let angle = (k.r_world_body.inverse() * r).angle();
            assert!(angle < 5e-3, "rotation error {angle} rad");
        }
        // E[rms²] = σ² (3n − 6) / n: the fit absorbs 6 of the 3n degrees of freedom.
        let n = MAX_MARKERS as f64;
        let expected = (sigma * sigma * (3.0 * n - 6.0) / n).sqrt();
        let got = (sum_sq / count as f64).sqrt();
        assert!(
            (got / expected - 1.0).abs() < 0.05,
            "rms {got} vs {expected}"
        );
    }

    #[test]
    fn weights_ignore_an_occluded_marker_but_report_its_residual() {
        let src = markers();
        let r = Rotation3::from_euler_angles(0.3, -0.2, 1.1);
        let t = Vector3::new(0.5, 1.0, 1.5);
        let mut dst = apply(&r, &t, 1.0, &src);
        dst[4] += Vector3::new(0.3, 0.0, 0.0); // a ghost marker
        let w = [1.0, 1.0, 1.0, 1.0, 0.0];
        let k = kabsch(&src, &dst, Some(&w)).unwrap();
        assert!((k.r_world_body.matrix() - r.matrix()).amax() < 1e-12);
        assert!(k.rms < 1e-12);
        assert!((k.residuals[4] - 0.3).abs() < 1e-12);
        // Scaling all weights changes nothing.
        let w2 = w.map(|x| 3.5 * x);
        let k2 = kabsch(&src, &dst, Some(&w2)).unwrap();
        assert!((k2.t_world_body - k.t_world_body).amax() < 1e-12);
    }

    #[test]
    fn collinearity_threshold_is_relative_to_the_set_width() {
        // A 40 cm wand with one marker off the line by `off`: σ₂/σ₁ ≈ (off / length)²
        // up to a constant, so 1e-6 of the length is collinear and 1e-3 is not.
        let wand = |off: f64| {
            vec![
                Point3::new(0.0, 0.0, 0.0),
                Point3::new(0.1, 0.0, 0.0),
                Point3::new(0.25, off, 0.0),
                Point3::new(0.4, 0.0, 0.0),
            ]
        };
        let r = Rotation3::from_euler_angles(0.1, 0.2, 0.3);
        let t = Vector3::new(0.0, 1.0, 0.0);
        let thin = wand(0.4e-6);
        assert!(matches!(
            kabsch(&thin, &apply(&r, &t, 1.0, &thin), None),
            Err(RegistrationError::Collinear { .. })
        ));
        let wide = wand(0.4e-3);
        let k = kabsch(&wide, &apply(&r, &t, 1.0, &wide), None).unwrap();
        assert!((k.r_world_body.matrix() - r.matrix()).amax() < 1e-9);
    }

    #[test]
    fn degenerate_input_is_a_typed_error() {
        let src = markers();
        let dst = src.clone();
        assert!(matches!(
            kabsch(&src[..2], &dst[..2], None),
            Err(RegistrationError::TooFewPoints { points: 2 })
        ));
        assert!(matches!(
            umeyama(&[], &[], true),
            Err(RegistrationError::TooFewPoints { points: 0 })
        ));
        assert!(matches!(
            umeyama(&src, &dst[..4], true),
            Err(RegistrationError::LengthMismatch {
                what: "destination",
                ..
            })
        ));
        assert!(matches!(
            kabsch(&src, &dst, Some(&[1.0; 4])),
            Err(RegistrationError::LengthMismatch {
                what: "weights",
                ..
            })
        ));
        let mut bad = dst.clone();
        bad[3].y = f64::NAN;
        assert_eq!(
            kabsch(&src, &bad, None),
            Err(RegistrationError::NonFinite {
                set: PointSet::Destination,
                index: 3
            })
        );
        assert!(matches!(
            kabsch(&src, &dst, Some(&[1.0, 1.0, -1.0, 1.0, 1.0])),
            Err(RegistrationError::InvalidWeight { index: 2, .. })
        ));
        assert!(matches!(
            kabsch(&src, &dst, Some(&[1.0, 0.0, 0.0, 1.0, 0.0])),
            Err(RegistrationError::TooFewPoints { points: 2 })
        ));
        assert!(matches!(
            kabsch(&src, &dst, Some(&[f64::NAN, 1.0, 1.0, 1.0, 1.0])),
            Err(RegistrationError::InvalidWeight { index: 0, .. })
        ));
        let many = vec![Point3::origin(); MAX_MARKERS + 1];
        assert!(matches!(
            kabsch(&many, &many, None),
            Err(RegistrationError::TooManyMarkers { .. })
        ));
        // Collinear: a wand, exactly and to rounding after a rotation.
        let line: Vec<_> = (0..5)
            .map(|i| Point3::new(0.1 * i as f64, 0.0, 0.0))
            .collect();
        let r = Rotation3::from_euler_angles(0.4, 0.5, 0.6);
        let moved = apply(&r, &Vector3::new(1.0, 2.0, 3.0), 1.0, &line);
        assert!(matches!(
            umeyama(&line, &moved, true),
            Err(RegistrationError::Collinear { .. })
        ));
        assert!(matches!(
            kabsch(&moved, &line, None),
            Err(RegistrationError::Collinear { .. })
        ));
        // Coincident: all points at one place.
        let same = vec![Point3::new(1.0, 2.0, 3.0); 4];
        assert!(matches!(
            umeyama(&same, &src[..4], true),
            Err(RegistrationError::Coincident {
                set: PointSet::Source,
                ..
            })
        ));
        assert!(matches!(
            kabsch(&src[..4], &same, None),
            Err(RegistrationError::Coincident {
                set: PointSet::Destination,
                ..
            })
        ));
    }
}

//! The essential matrix of a calibrated camera pair and its decomposition.
//!
//! Points are undistorted normalised coordinates (`X/Z`, `Y/Z`, from
//! [`crate::camera::CameraModel::undistort`]). With camera 2's frame related to camera 1's
//! by `x₂ = R x₁ + t`, the essential matrix is `E = [t]× R` and every correspondence
//! satisfies `x̂₂ᵀ E x̂₁ = 0` (`x̂ = (x, y, 1)`).
//!
//! [`eight_point`] is the Hartley-normalised linear 8-point algorithm with the essential
//! constraint (two equal singular values, one zero) enforced by SVD. [`ransac_essential`]
//! wraps it in a deterministic RANSAC over *ambiguous* matches: a wand sample seen by both
//! cameras gives two unlabelled markers per camera, so it offers two possible pairings and
//! RANSAC decides which one is right (and whether the sample is an inlier at all).
//! [`decompose_essential`] returns the one of the four `(R, t)` solutions that puts the
//! most points in front of both cameras.

use arrayvec::ArrayVec;
use nalgebra::{DMatrix, Matrix2, Matrix3, Rotation3, Unit, Vector2, Vector3};

use super::linalg::{apply_h, hartley, median, null_vector};
use super::projection::{nearest_rotation, skew};
use super::rng::XorShift;

/// Minimum correspondences of the linear algorithm.
pub const MIN_CORRESPONDENCES: usize = 8;

/// One point correspondence, undistorted normalised coordinates in cameras 1 and 2.
pub type Correspondence = (Vector2<f64>, Vector2<f64>);

/// A sample's possible correspondences between two cameras: exactly one of `options` (one
/// or two correspondences each) is assumed right, or none when the sample is an outlier.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct AmbiguousMatch {
    /// The alternatives (at most two).
    pub options: ArrayVec<ArrayVec<Correspondence, 2>, 2>,
}

/// The relative pose of camera 2 with respect to camera 1: `x₂ = R x₁ + t`, `‖t‖ = 1`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RelativePose {
    /// `R` of `x₂ = R x₁ + t`.
    pub r_2_1: Rotation3<f64>,
    /// Unit baseline direction `t` (camera-2 frame).
    pub t_2_1: Unit<Vector3<f64>>,
    /// How many of the given correspondences triangulate in front of both cameras.
    pub in_front: usize,
}

/// Linear 8-point essential matrix (Hartley-normalised), scaled to unit Frobenius norm,
/// with singular values `(1, 1, 0)/√2`. `None` for fewer than 8 correspondences or a
/// degenerate configuration.
pub fn eight_point(matches: &[Correspondence]) -> Option<Matrix3<f64>> {
    if matches.len() < MIN_CORRESPONDENCES {
        return None;
    }
    let p1: Vec<Vector2<f64>> = matches.iter().map(|m| m.0).collect();
    let p2: Vec<Vector2<f64>> = matches.iter().map(|m| m.1).collect();
    let (t1, t2) = (hartley(&p1)?, hartley(&p2)?);
    let mut a = DMatrix::zeros(matches.len(), 9);
    for (i, (x1, x2)) in p1.iter().zip(&p2).enumerate() {
        let (a1, a2) = (apply_h(&t1, x1)?, apply_h(&t2, x2)?);
        let row = [
            a2.x * a1.x,
            a2.x * a1.y,
            a2.x,
            a2.y * a1.x,
            a2.y * a1.y,
            a2.y,
            a1.x,
            a1.y,
            1.0,
        ];
        for (j, v) in row.iter().enumerate() {
            a[(i, j)] = *v;
        }
    }
    let (v, _) = null_vector(&a)?;
    let en = Matrix3::from_row_slice(v.as_slice());
    let e = t2.transpose() * en * t1;
    enforce_essential(&e)
}

/// The nearest essential matrix (singular values `(1, 1, 0)/√2`) to `m`.
pub fn enforce_essential(m: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u?, svd.v_t?);
    let s = std::f64::consts::FRAC_1_SQRT_2;
    let e = u * Matrix3::from_diagonal(&Vector3::new(s, s, 0.0)) * v_t;
    e.iter().all(|x| x.is_finite()).then_some(e)
}

/// Sampson distance of a correspondence to `E` (first-order geometric error, normalised
/// units, summed over both images).
pub fn sampson_distance(e: &Matrix3<f64>, m: &Correspondence) -> f64 {
    let x1 = Vector3::new(m.0.x, m.0.y, 1.0);
    let x2 = Vector3::new(m.1.x, m.1.y, 1.0);
    let ex1 = e * x1;
    let etx2 = e.transpose() * x2;
    let num = x2.dot(&ex1);
    let den = ex1.x * ex1.x + ex1.y * ex1.y + etx2.x * etx2.x + etx2.y * etx2.y;
    if den > 0.0 {
        (num * num / den).sqrt()
    } else {
        f64::INFINITY
    }
}

/// Triangulates a correspondence for cameras `[I | 0]` and `[R | t]`; returns the point
/// in camera 1's frame and its depth in camera 2, or `None` for parallel rays.
pub fn triangulate_pair(
    r_2_1: &Matrix3<f64>,
    t_2_1: &Vector3<f64>,
    m: &Correspondence,
) -> Option<(Vector3<f64>, f64)> {
    // d₁ R x̂₁ + t = d₂ x̂₂  →  [R x̂₁, −x̂₂] (d₁, d₂)ᵀ = −t (least squares).
    let a = r_2_1 * Vector3::new(m.0.x, m.0.y, 1.0);
    let b = -Vector3::new(m.1.x, m.1.y, 1.0);
    let ata = Matrix2::new(a.dot(&a), a.dot(&b), a.dot(&b), b.dot(&b));
    let atb = Vector2::new(-a.dot(t_2_1), -b.dot(t_2_1));
    let d = ata.try_inverse()? * atb;
    let det = ata.determinant();
    if !(det > 1e-12 * ata[(0, 0)] * ata[(1, 1)]) {
        return None;
    }
    Some((Vector3::new(m.0.x, m.0.y, 1.0) * d.x, d.y))
}

/// Decomposes `E` into the `(R, t)` (of the four) that puts the most `matches` in front of
/// both cameras. `None` when `E` is degenerate or no point is in front.
pub fn decompose_essential(e: &Matrix3<f64>, matches: &[Correspondence]) -> Option<RelativePose> {
    let svd = e.svd(true, true);
    let (mut u, mut v_t) = (svd.u?, svd.v_t?);
    if u.determinant() < 0.0 {
        u = -u;
    }
    if v_t.determinant() < 0.0 {
        v_t = -v_t;
    }
    let w = Matrix3::new(0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0);
    let t = u.column(2).into_owned();
    let mut best: Option<RelativePose> = None;
    for r in [u * w * v_t, u * w.transpose() * v_t] {
        let r = nearest_rotation(&r)?;
        for t in [t, -t] {
            let in_front = matches
                .iter()
                .filter(|m| {
                    triangulate_pair(&r, &t, m).is_some_and(|(p1, z2)| p1.z > 0.0 && z2 > 0.0)
                })
                .count();
            if best.is_none_or(|b| in_front > b.in_front) {
                best = Some(RelativePose {
                    r_2_1: Rotation3::from_matrix_unchecked(r),
                    t_2_1: Unit::new_normalize(t),
                    in_front,
                });
            }
        }
    }
    best.filter(|b| b.in_front > 0)
}

/// The essential matrix of a relative pose, `[t]× R`.
pub fn essential_from_pose(r_2_1: &Matrix3<f64>, t_2_1: &Vector3<f64>) -> Matrix3<f64> {
    skew(t_2_1) * r_2_1
}

/// Options of [`ransac_essential`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RansacOptions {
    /// Hypotheses to try. 1000: with half the samples ambiguous (1/2 per sample to pick
    /// the right pairing) and 20 % outliers, 8 correspondences from 4–8 samples are all
    /// right with probability ≳ 1 %, so 1000 tries miss with probability < 1e-4.
    pub iterations: usize,
    /// Inlier threshold on the Sampson distance, normalised units (pixels / focal length).
    pub threshold: f64,
    /// Seed of the sampler: the same seed and input give the same result.
    pub seed: u64,
}

impl Default for RansacOptions {
    fn default() -> Self {
        RansacOptions {
            iterations: 1000,
            // 2 px at f = 1000 px: ~10σ of a 0.2 px detector.
            threshold: 2e-3,
            seed: 0x0CE1_1CA1,
        }
    }
}

/// A robust essential matrix with its inliers.
#[derive(Debug, Clone, PartialEq)]
pub struct EssentialEstimate {
    /// `E` refitted to all unambiguous inliers.
    pub e: Matrix3<f64>,
    /// Its decomposition.
    pub pose: RelativePose,
    /// Per input match: the index of the option that fits, `None` for an outlier.
    pub choice: Vec<Option<usize>>,
    /// Per input match: both options fit (the pairing cannot be told apart).
    pub ambiguous: Vec<bool>,
    /// Number of inlier correspondences (points, not samples).
    pub inlier_correspondences: usize,
    /// Median Sampson distance of the inlier correspondences, normalised units.
    pub median_distance: f64,
}

/// Scores `e`: per match the best option and whether it is an inlier; returns
/// (inlier correspondences, sum of truncated distances, choices, ambiguity flags).
fn score(
    e: &Matrix3<f64>,
    matches: &[AmbiguousMatch],
    threshold: f64,
) -> (usize, f64, Vec<Option<usize>>, Vec<bool>) {
    let mut inliers = 0;
    let mut cost = 0.0;
    let mut choice = Vec::with_capacity(matches.len());
    let mut ambiguous = Vec::with_capacity(matches.len());
    for m in matches {
        let mut fits: ArrayVec<(usize, f64), 2> = ArrayVec::new();
        let mut best_cost = f64::INFINITY;
        for (k, opt) in m.options.iter().enumerate() {
            let worst = opt
                .iter()
                .map(|c| sampson_distance(e, c))
                .fold(0.0, f64::max);
            let c: f64 = opt
                .iter()
                .map(|c| sampson_distance(e, c).min(threshold).powi(2))
                .sum();
            best_cost = best_cost.min(c);
            if worst < threshold {
                fits.push((k, c));
            }
        }
        cost += if best_cost.is_finite() {
            best_cost
        } else {
            threshold * threshold
        };
        let pick = fits.iter().min_by(|a, b| a.1.total_cmp(&b.1)).map(|f| f.0);
        if let Some(k) = pick {
            inliers += m.options[k].len();
        }
        ambiguous.push(fits.len() > 1);
        choice.push(pick);
    }
    (inliers, cost, choice, ambiguous)
}

/// Deterministic RANSAC essential matrix over ambiguous matches. Returns `None` when fewer
/// than [`MIN_CORRESPONDENCES`] correspondences are available or no hypothesis is
/// consistent.
pub fn ransac_essential(
    matches: &[AmbiguousMatch],
    opts: &RansacOptions,
) -> Option<EssentialEstimate> {
    let usable: Vec<usize> = (0..matches.len())
        .filter(|&i| !matches[i].options.is_empty())
        .collect();
    let max_corr: usize = usable
        .iter()
        .map(|&i| {
            matches[i]
                .options
                .iter()
                .map(|o| o.len())
                .max()
                .unwrap_or(0)
        })
        .sum();
    if max_corr < MIN_CORRESPONDENCES {
        return None;
    }
    let mut rng = XorShift::new(opts.seed);
    let mut best: Option<(usize, f64, Matrix3<f64>)> = None;
    let mut sample: Vec<Correspondence> = Vec::with_capacity(MIN_CORRESPONDENCES + 1);
    let mut used: Vec<usize> = Vec::new();
    for _ in 0..opts.iterations.max(1) {
        sample.clear();
        used.clear();
        let mut guard = 0;
        while sample.len() < MIN_CORRESPONDENCES && guard < 64 {
            guard += 1;
            let i = usable[rng.below(usable.len())];
            if used.contains(&i) {
                continue;
            }
            used.push(i);
            let m = &matches[i];
            let opt = &m.options[rng.below(m.options.len())];
            sample.extend(opt.iter().copied());
        }
        if sample.len() < MIN_CORRESPONDENCES {
            continue;
        }
        let Some(e) = eight_point(&sample) else {
            continue;
        };
        let (inl, cost, _, _) = score(&e, matches, opts.threshold);
        if best.is_none_or(|(bi, bc, _)| inl > bi || (inl == bi && cost < bc)) {
            best = Some((inl, cost, e));
        }
    }
    let (_, _, mut e) = best?;
    // Refit on unambiguous inliers, twice (the choices can change after the first refit).
    for _ in 0..2 {
        let (_, _, choice, ambiguous) = score(&e, matches, opts.threshold);
        let refit: Vec<Correspondence> = choice
            .iter()
            .zip(&ambiguous)
            .enumerate()
            .filter_map(|(i, (c, amb))| c.filter(|_| !amb).map(|k| (i, k)))
            .flat_map(|(i, k)| matches[i].options[k].iter().copied())
            .collect();
        match eight_point(&refit) {
            Some(e2) => e = e2,
            None => break,
        }
    }
    let (inlier_correspondences, _, choice, ambiguous) = score(&e, matches, opts.threshold);
    let inliers: Vec<Correspondence> = choice
        .iter()
        .enumerate()
        .filter_map(|(i, c)| c.map(|k| (i, k)))
        .flat_map(|(i, k)| matches[i].options[k].iter().copied())
        .collect();
    if inliers.len() < MIN_CORRESPONDENCES {
        return None;
    }
    let mut d: Vec<f64> = inliers.iter().map(|c| sampson_distance(&e, c)).collect();
    let median_distance = median(&mut d)?;
    let pose = decompose_essential(&e, &inliers)?;
    Some(EssentialEstimate {
        e,
        pose,
        choice,
        ambiguous,
        inlier_correspondences,
        median_distance,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    fn pair() -> (Matrix3<f64>, Vector3<f64>) {
        let r = *Rotation3::from_euler_angles(0.05, -0.4, 0.1).matrix();
        let t = Vector3::new(-1.0, 0.1, 0.2);
        (r, t)
    }

    fn points() -> Vec<Point3<f64>> {
        (0..40)
            .map(|i| {
                let f = i as f64;
                Point3::new(
                    (f * 0.37).sin() * 0.8,
                    (f * 0.91).cos() * 0.6,
                    3.0 + (f * 1.3).sin() * 0.7,
                )
            })
            .collect()
    }

    fn correspondences(r: &Matrix3<f64>, t: &Vector3<f64>) -> Vec<Correspondence> {
        points()
            .iter()
            .map(|p| {
                let q = r * p.coords + t;
                (
                    Vector2::new(p.x / p.z, p.y / p.z),
                    Vector2::new(q.x / q.z, q.y / q.z),
                )
            })
            .collect()
    }

    #[test]
    fn eight_point_satisfies_epipolar_constraint_and_decomposes_back() {
        let (r, t) = pair();
        let m = correspondences(&r, &t);
        let e = eight_point(&m).unwrap();
        for c in &m {
            let x1 = Vector3::new(c.0.x, c.0.y, 1.0);
            let x2 = Vector3::new(c.1.x, c.1.y, 1.0);
            assert!((x2.transpose() * e * x1)[0].abs() < 1e-10);
        }
        // Proportional to [t]× R.
        let truth = essential_from_pose(&r, &t.normalize()) / std::f64::consts::SQRT_2;
        let d = (e - truth).norm().min((e + truth).norm());
        assert!(d < 1e-9, "E differs from [t]×R by {d}");
        let pose = decompose_essential(&e, &m).unwrap();
        assert_eq!(pose.in_front, m.len());
        assert!((pose.r_2_1.matrix() - r).norm() < 1e-9);
        assert!((pose.t_2_1.into_inner() - t.normalize()).norm() < 1e-9);
    }

    #[test]
    fn degenerate_input_gives_none() {
        let (r, t) = pair();
        let m = correspondences(&r, &t);
        assert!(eight_point(&m[..7]).is_none());
        let same = vec![m[0]; 10];
        assert!(eight_point(&same).is_none());
        let nan = vec![(Vector2::new(f64::NAN, 0.0), Vector2::new(0.0, 0.0)); 10];
        assert!(eight_point(&nan).is_none());
    }

    #[test]
    fn ransac_resolves_pairings_and_rejects_outliers_deterministically() {
        let (r, t) = pair();
        let m = correspondences(&r, &t);
        let mut matches = Vec::new();
        for (i, pairs) in m.chunks(2).enumerate() {
            let (a, b) = (pairs[0], pairs[1]);
            let mut am = AmbiguousMatch::default();
            // The right pairing listed first or second, alternating.
            let right: ArrayVec<Correspondence, 2> = [a, b].into_iter().collect();
            let wrong: ArrayVec<Correspondence, 2> = [(a.0, b.1), (b.0, a.1)].into_iter().collect();
            if i % 2 == 0 {
                am.options.push(right);
                am.options.push(wrong);
            } else {
                am.options.push(wrong);
                am.options.push(right);
            }
            matches.push(am);
        }
        // Two outliers.
        for k in 0..2 {
            let mut am = AmbiguousMatch::default();
            let c = (
                Vector2::new(0.1 * k as f64, 0.2),
                Vector2::new(-0.3, 0.05 * k as f64),
            );
            am.options.push([c].into_iter().collect());
            matches.push(am);
        }
        let opts = RansacOptions::default();
        let est = ransac_essential(&matches, &opts).unwrap();
        for (i, c) in est.choice.iter().take(20).enumerate() {
            assert_eq!(*c, Some(i % 2), "sample {i}");
        }
        assert_eq!(est.choice[20], None);
        assert_eq!(est.choice[21], None);
        assert!((est.pose.r_2_1.matrix() - r).norm() < 1e-8);
        let again = ransac_essential(&matches, &opts).unwrap();
        assert_eq!(again, est);
    }
}

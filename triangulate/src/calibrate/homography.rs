//! Plane-to-image homographies: `p_image ≃ H · (X, Y, 1)ᵀ`.
//!
//! [`homography_dlt`] is the linear DLT on Hartley-normalised points (Hartley & Zisserman,
//! *Multiple View Geometry*, 2nd ed., Algorithm 4.2); [`refine_homography`] then minimises
//! the pixel error `Σ ‖π(H Xᵢ) − pᵢ‖²` by Levenberg–Marquardt over the nine entries
//! (rescaled to unit norm after each step). [`homography`] does both.

use nalgebra::{DMatrix, DVector, Matrix3, Point2, SMatrix, Vector2, Vector3};

use super::linalg::{apply_h, hartley, null_vector};

/// Fewest correspondences that determine a homography.
pub const MIN_POINTS: usize = 4;

/// Why a homography could not be computed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HomographyError {
    /// Fewer than [`MIN_POINTS`] correspondences.
    #[error("{points} correspondence(s); a homography needs at least {MIN_POINTS}")]
    TooFewPoints {
        /// Number given.
        points: usize,
    },
    /// The two point lists differ in length.
    #[error("{src} plane points but {dst} image points")]
    LengthMismatch {
        /// Plane points.
        src: usize,
        /// Image points.
        dst: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("correspondence {index} is not finite")]
    NonFinite {
        /// Its index.
        index: usize,
    },
    /// The points are (nearly) collinear or coincident: no unique homography.
    #[error("the correspondences are degenerate (collinear or coincident points)")]
    Degenerate,
}

fn check(src: &[Point2<f64>], dst: &[Point2<f64>]) -> Result<(), HomographyError> {
    if src.len() != dst.len() {
        return Err(HomographyError::LengthMismatch {
            src: src.len(),
            dst: dst.len(),
        });
    }
    if src.len() < MIN_POINTS {
        return Err(HomographyError::TooFewPoints { points: src.len() });
    }
    for (index, (s, d)) in src.iter().zip(dst).enumerate() {
        if !(s.coords.iter().chain(d.coords.iter())).all(|v| v.is_finite()) {
            return Err(HomographyError::NonFinite { index });
        }
    }
    Ok(())
}

/// Maps a plane point through `h`; `None` at infinity.
pub fn apply(h: &Matrix3<f64>, p: &Point2<f64>) -> Option<Point2<f64>> {
    apply_h(h, &p.coords).map(Point2::from)
}

/// Linear (DLT) homography with Hartley normalisation, scaled to `H[2][2] = 1` when
/// possible (else unit norm).
pub fn homography_dlt(
    src: &[Point2<f64>],
    dst: &[Point2<f64>],
) -> Result<Matrix3<f64>, HomographyError> {
    check(src, dst)?;
    let s: Vec<Vector2<f64>> = src.iter().map(|p| p.coords).collect();
    let d: Vec<Vector2<f64>> = dst.iter().map(|p| p.coords).collect();
    let ts = hartley(&s).ok_or(HomographyError::Degenerate)?;
    let td = hartley(&d).ok_or(HomographyError::Degenerate)?;
    let mut a = DMatrix::zeros(2 * s.len(), 9);
    for (i, (p, q)) in s.iter().zip(&d).enumerate() {
        let p = apply_h(&ts, p).ok_or(HomographyError::Degenerate)?;
        let q = apply_h(&td, q).ok_or(HomographyError::Degenerate)?;
        let r0 = [-p.x, -p.y, -1.0, 0.0, 0.0, 0.0, q.x * p.x, q.x * p.y, q.x];
        let r1 = [0.0, 0.0, 0.0, -p.x, -p.y, -1.0, q.y * p.x, q.y * p.y, q.y];
        for j in 0..9 {
            a[(2 * i, j)] = r0[j];
            a[(2 * i + 1, j)] = r1[j];
        }
    }
    let (v, ratio) = null_vector(&a).ok_or(HomographyError::Degenerate)?;
    // A second (near-)null vector means the points do not pin the homography down.
    if !(ratio < 0.5) && s.len() > MIN_POINTS {
        return Err(HomographyError::Degenerate);
    }
    let hn = Matrix3::from_row_slice(v.as_slice());
    let td_inv = td.try_inverse().ok_or(HomographyError::Degenerate)?;
    let h = td_inv * hn * ts;
    normalise(&h).ok_or(HomographyError::Degenerate)
}

fn normalise(h: &Matrix3<f64>) -> Option<Matrix3<f64>> {
    let n = h.norm();
    if !(n > 0.0 && n.is_finite()) {
        return None;
    }
    let h = if h[(2, 2)].abs() > 1e-12 * n {
        h / h[(2, 2)]
    } else {
        h / n
    };
    // A rank-deficient H maps the plane to a line.
    let det = h.determinant();
    (det.abs() > 1e-14 * h.norm().powi(3)).then_some(h)
}

/// Sum of squared pixel errors of `h`.
pub fn reprojection_cost(h: &Matrix3<f64>, src: &[Point2<f64>], dst: &[Point2<f64>]) -> f64 {
    src.iter()
        .zip(dst)
        .map(|(s, d)| apply(h, s).map_or(f64::INFINITY, |p| (p - d).norm_squared()))
        .sum()
}

/// Levenberg–Marquardt refinement of the pixel error, starting from `h`; never returns a
/// costlier homography than the start.
pub fn refine_homography(
    h: &Matrix3<f64>,
    src: &[Point2<f64>],
    dst: &[Point2<f64>],
    max_iterations: usize,
) -> Matrix3<f64> {
    let mut h = *h;
    let mut cost = reprojection_cost(&h, src, dst);
    let mut lambda = 1e-3;
    for _ in 0..max_iterations {
        let mut jtj = SMatrix::<f64, 9, 9>::zeros();
        let mut jtr = SMatrix::<f64, 9, 1>::zeros();
        for (s, d) in src.iter().zip(dst) {
            let x = Vector3::new(s.x, s.y, 1.0);
            let q = h * x;
            if q.z.abs() < 1e-300 {
                return h;
            }
            let (u, v) = (q.x / q.z, q.y / q.z);
            let mut j = SMatrix::<f64, 2, 9>::zeros();
            for k in 0..3 {
                j[(0, k)] = x[k] / q.z;
                j[(0, 6 + k)] = -u * x[k] / q.z;
                j[(1, 3 + k)] = x[k] / q.z;
                j[(1, 6 + k)] = -v * x[k] / q.z;
            }
            let r = nalgebra::Vector2::new(u - d.x, v - d.y);
            jtj += j.transpose() * j;
            jtr += j.transpose() * r;
        }
        let mut a = jtj;
        for i in 0..9 {
            a[(i, i)] += lambda * jtj[(i, i)].max(1e-12);
        }
        let a = DMatrix::from_column_slice(9, 9, a.as_slice());
        let b = DVector::from_column_slice(jtr.as_slice());
        let Some(step) = a.lu().solve(&(-b)) else {
            return h;
        };
        let cand = h + Matrix3::from_column_slice(step.as_slice()).transpose();
        let cand = match normalise(&cand) {
            Some(c) => c,
            None => {
                lambda *= 10.0;
                continue;
            }
        };
        let c = reprojection_cost(&cand, src, dst);
        if c < cost {
            let done = cost - c < 1e-12 * cost;
            h = cand;
            cost = c;
            lambda = (lambda / 10.0).max(1e-12);
            if done {
                break;
            }
        } else {
            lambda *= 10.0;
            if lambda > 1e12 {
                break;
            }
        }
    }
    h
}

/// DLT homography, optionally refined on the pixel error.
pub fn homography(
    src: &[Point2<f64>],
    dst: &[Point2<f64>],
    refine: bool,
) -> Result<Matrix3<f64>, HomographyError> {
    let h = homography_dlt(src, dst)?;
    Ok(if refine {
        refine_homography(&h, src, dst, 20)
    } else {
        h
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid() -> Vec<Point2<f64>> {
        (0..5)
            .flat_map(|r| (0..4).map(move |c| Point2::new(c as f64 * 0.03, r as f64 * 0.03)))
            .collect()
    }

    #[test]
    fn recovers_a_known_homography() {
        // Hand-made: rotation by 30°, scale 2000, translation, mild perspective.
        let (c, s) = (30f64.to_radians().cos(), 30f64.to_radians().sin());
        let h_true = Matrix3::new(
            2000.0 * c,
            -2000.0 * s,
            320.0,
            2000.0 * s,
            2000.0 * c,
            240.0,
            0.4,
            -0.3,
            1.0,
        );
        let src = grid();
        let dst: Vec<_> = src.iter().map(|p| apply(&h_true, p).unwrap()).collect();
        let h = homography_dlt(&src, &dst).unwrap();
        assert!(
            (h - h_true).norm() < 1e-6 * h_true.norm(),
            "{h} vs {h_true}"
        );
        // Pure translation by hand: (x, y) → (x + 3, y − 1).
        let src4 = [
            Point2::new(0.0, 0.0),
            Point2::new(1.0, 0.0),
            Point2::new(1.0, 1.0),
            Point2::new(0.0, 1.0),
        ];
        let dst4: Vec<_> = src4
            .iter()
            .map(|p| Point2::new(p.x + 3.0, p.y - 1.0))
            .collect();
        let h = homography(&src4, &dst4, true).unwrap();
        let want = Matrix3::new(1.0, 0.0, 3.0, 0.0, 1.0, -1.0, 0.0, 0.0, 1.0);
        assert!((h - want).norm() < 1e-9);
    }

    #[test]
    fn refinement_never_increases_the_pixel_error() {
        let h_true = Matrix3::new(1800.0, 40.0, 300.0, -30.0, 1750.0, 250.0, 0.2, 0.1, 1.0);
        let src = grid();
        let dst: Vec<_> = src
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let q = apply(&h_true, p).unwrap();
                Point2::new(
                    q.x + 0.3 * (i as f64).sin(),
                    q.y + 0.3 * (i as f64 * 1.7).cos(),
                )
            })
            .collect();
        let h0 = homography_dlt(&src, &dst).unwrap();
        let h1 = refine_homography(&h0, &src, &dst, 20);
        assert!(reprojection_cost(&h1, &src, &dst) <= reprojection_cost(&h0, &src, &dst));
    }

    #[test]
    fn degenerate_input_is_an_error() {
        let line: Vec<_> = (0..6)
            .map(|i| Point2::new(i as f64, 2.0 * i as f64))
            .collect();
        assert_eq!(
            homography_dlt(&line, &line),
            Err(HomographyError::Degenerate)
        );
        let g = grid();
        assert!(matches!(
            homography_dlt(&g[..3], &g[..3]),
            Err(HomographyError::TooFewPoints { points: 3 })
        ));
        assert!(matches!(
            homography_dlt(&g, &g[..5]),
            Err(HomographyError::LengthMismatch { .. })
        ));
        let mut bad = g.clone();
        bad[2].x = f64::NAN;
        assert_eq!(
            homography_dlt(&bad, &g),
            Err(HomographyError::NonFinite { index: 2 })
        );
    }
}

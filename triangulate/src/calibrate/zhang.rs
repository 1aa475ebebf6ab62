//! Zhang's closed-form camera matrix from plane homographies (Z. Zhang, *A flexible new
//! technique for camera calibration*, IEEE PAMI 22(11), 2000, §3.1), and the board pose of
//! a view from its homography.
//!
//! With `H = [h₁ h₂ h₃] ≃ K [r₁ r₂ t]` and `B = K⁻ᵀ K⁻¹` (symmetric, 6 unknowns
//! `b = (B₁₁, B₁₂, B₂₂, B₁₃, B₂₃, B₃₃)`), each view gives
//! `h₁ᵀ B h₂ = 0` and `h₁ᵀ B h₁ − h₂ᵀ B h₂ = 0`, i.e. `v₁₂ᵀ b = 0`, `(v₁₁ − v₂₂)ᵀ b = 0`.
//! Three views determine `b`; with two (or when asked) the zero-skew constraint `B₁₂ = 0`
//! is added. For conditioning the homographies are first mapped to pixel coordinates
//! centred on the image and scaled by its half-diagonal (`K` is recovered through the
//! same affine map).

use nalgebra::{DMatrix, Matrix3, Vector3};

use super::linalg::null_vector;
use super::projection::nearest_rotation;

/// Why `K` could not be recovered.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ZhangError {
    /// Fewer than two homographies.
    #[error("{views} view(s); Zhang's method needs at least 2 (3 to estimate skew)")]
    TooFewViews {
        /// Views given.
        views: usize,
    },
    /// The constraints do not give a positive-definite `B` (e.g. all boards parallel, or
    /// pure translations of one board).
    #[error(
        "the views do not determine the camera matrix ({reason}); tilt the target \
         differently in each view"
    )]
    Degenerate {
        /// Which check failed.
        reason: &'static str,
    },
}

fn v_ij(h: &Matrix3<f64>, i: usize, j: usize) -> [f64; 6] {
    let (a, b) = (h.column(i), h.column(j));
    [
        a[0] * b[0],
        a[0] * b[1] + a[1] * b[0],
        a[1] * b[1],
        a[2] * b[0] + a[0] * b[2],
        a[2] * b[1] + a[1] * b[2],
        a[2] * b[2],
    ]
}

/// The camera matrix from ≥ 2 homographies (board `(X, Y)` → pixels) of an image of
/// `image_size`. `zero_skew` adds the constraint `skew = 0` (always added for 2 views).
pub fn intrinsics_from_homographies(
    homographies: &[Matrix3<f64>],
    image_size: (u32, u32),
    zero_skew: bool,
) -> Result<Matrix3<f64>, ZhangError> {
    if homographies.len() < 2 {
        return Err(ZhangError::TooFewViews {
            views: homographies.len(),
        });
    }
    let (w, h) = (f64::from(image_size.0), f64::from(image_size.1));
    let s = 0.5 * (w * w + h * h).sqrt().max(1.0);
    // N maps pixels to conditioned coordinates; K' = N K.
    let n = Matrix3::new(
        1.0 / s,
        0.0,
        -0.5 * (w - 1.0) / s,
        0.0,
        1.0 / s,
        -0.5 * (h - 1.0) / s,
        0.0,
        0.0,
        1.0,
    );
    let with_skew_row = zero_skew || homographies.len() == 2;
    let rows = 2 * homographies.len() + usize::from(with_skew_row);
    let mut v = DMatrix::zeros(rows, 6);
    for (k, hk) in homographies.iter().enumerate() {
        let hn = n * hk;
        let hn = hn / hn.norm();
        let v12 = v_ij(&hn, 0, 1);
        let v11 = v_ij(&hn, 0, 0);
        let v22 = v_ij(&hn, 1, 1);
        for c in 0..6 {
            v[(2 * k, c)] = v12[c];
            v[(2 * k + 1, c)] = v11[c] - v22[c];
        }
    }
    if with_skew_row {
        // Weighted like a view's constraint.
        v[(rows - 1, 1)] = 1.0;
    }
    let (b, _) = null_vector(&v).ok_or(ZhangError::Degenerate {
        reason: "SVD failed",
    })?;
    let (b11, b12, b22, b13, b23, b33) = (b[0], b[1], b[2], b[3], b[4], b[5]);
    // B is defined up to sign; make B₁₁ positive.
    let sg = if b11 < 0.0 { -1.0 } else { 1.0 };
    let (b11, b12, b22, b13, b23, b33) =
        (sg * b11, sg * b12, sg * b22, sg * b13, sg * b23, sg * b33);
    let den = b11 * b22 - b12 * b12;
    if !(b11 > 0.0 && den > 0.0) {
        return Err(ZhangError::Degenerate {
            reason: "B is not positive definite",
        });
    }
    let v0 = (b12 * b13 - b11 * b23) / den;
    let lambda = b33 - (b13 * b13 + v0 * (b12 * b13 - b11 * b23)) / b11;
    if !(lambda / b11 > 0.0) {
        return Err(ZhangError::Degenerate {
            reason: "negative focal length squared",
        });
    }
    let alpha = (lambda / b11).sqrt();
    let beta = (lambda * b11 / den).sqrt();
    let gamma = -b12 * alpha * alpha * beta / lambda;
    let u0 = gamma * v0 / beta - b13 * alpha * alpha / lambda;
    let kn = Matrix3::new(alpha, gamma, u0, 0.0, beta, v0, 0.0, 0.0, 1.0);
    let k = n.try_inverse().ok_or(ZhangError::Degenerate {
        reason: "conditioning matrix",
    })? * kn;
    if !(k.iter().all(|x| x.is_finite()) && k[(0, 0)] > 0.0 && k[(1, 1)] > 0.0) {
        return Err(ZhangError::Degenerate {
            reason: "non-finite or non-positive focal length",
        });
    }
    Ok(k / k[(2, 2)])
}

/// The board pose of one view, `x_cam = R (X, Y, 0)ᵀ + t`, from its homography and `K`:
/// `r₁ = λ K⁻¹h₁`, `r₂ = λ K⁻¹h₂`, `r₃ = r₁ × r₂`, `t = λ K⁻¹h₃`, `λ = 1/‖K⁻¹h₁‖`, the sign
/// chosen so that the board is in front (`t_z > 0`), `R` orthonormalised by SVD.
pub fn pose_from_homography(
    k: &Matrix3<f64>,
    h: &Matrix3<f64>,
) -> Option<(Matrix3<f64>, Vector3<f64>)> {
    let kinv = k.try_inverse()?;
    let a = kinv * h;
    let (c1, c2, c3) = (a.column(0), a.column(1), a.column(2));
    let norm = 0.5 * (c1.norm() + c2.norm());
    if !(norm > 0.0) {
        return None;
    }
    let mut lambda = 1.0 / norm;
    if c3.z * lambda < 0.0 {
        lambda = -lambda;
    }
    let r1 = c1 * lambda;
    let r2 = c2 * lambda;
    let r3 = r1.cross(&r2);
    let r = nearest_rotation(&Matrix3::from_columns(&[r1, r2, r3]))?;
    Some((r, c3 * lambda))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Rotation3;

    fn k_true() -> Matrix3<f64> {
        Matrix3::new(1000.0, 0.0, 650.0, 0.0, 990.0, 500.0, 0.0, 0.0, 1.0)
    }

    fn views() -> Vec<(Matrix3<f64>, Vector3<f64>)> {
        [
            (0.3, 0.1, 0.0),
            (-0.2, 0.35, 0.4),
            (0.1, -0.4, -0.2),
            (0.45, 0.2, 1.0),
        ]
        .iter()
        .enumerate()
        .map(|(i, &(a, b, c))| {
            (
                *Rotation3::from_euler_angles(a, b, c).matrix(),
                Vector3::new(-0.1 + 0.05 * i as f64, -0.08, 0.7 + 0.1 * i as f64),
            )
        })
        .collect()
    }

    fn h_of(k: &Matrix3<f64>, r: &Matrix3<f64>, t: &Vector3<f64>) -> Matrix3<f64> {
        k * Matrix3::from_columns(&[r.column(0).into_owned(), r.column(1).into_owned(), *t])
    }

    #[test]
    fn exact_homographies_give_k_and_poses_back() {
        let k = k_true();
        let hs: Vec<_> = views().iter().map(|(r, t)| h_of(&k, r, t) * 3.7).collect();
        for zero_skew in [false, true] {
            let est = intrinsics_from_homographies(&hs, (1280, 1024), zero_skew).unwrap();
            assert!((est - k).norm() < 1e-6, "{est}");
        }
        // Two views with the zero-skew assumption.
        let est = intrinsics_from_homographies(&hs[..2], (1280, 1024), true).unwrap();
        assert!((est - k).norm() < 1e-6);
        for ((r, t), h) in views().iter().zip(&hs) {
            let (r2, t2) = pose_from_homography(&k, &(-h)).unwrap();
            assert!((r2 - r).norm() < 1e-9 && (t2 - t).norm() < 1e-9);
        }
    }

    #[test]
    fn parallel_boards_are_degenerate() {
        let k = k_true();
        let r = Matrix3::identity();
        let hs: Vec<_> = (0..4)
            .map(|i| h_of(&k, &r, &Vector3::new(0.01 * i as f64, 0.0, 0.8)))
            .collect();
        assert!(matches!(
            intrinsics_from_homographies(&hs, (1280, 1024), true),
            Err(ZhangError::Degenerate { .. })
        ));
        assert!(matches!(
            intrinsics_from_homographies(&hs[..1], (1280, 1024), true),
            Err(ZhangError::TooFewViews { views: 1 })
        ));
    }
}

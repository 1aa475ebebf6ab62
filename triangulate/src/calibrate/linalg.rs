//! Small dense linear-algebra helpers shared by the calibration solvers.

use nalgebra::{DMatrix, DVector, Vector2};

/// The right singular vector of `a` with the smallest singular value (the least-squares
/// solution of `a x = 0`, `‖x‖ = 1`), and the ratio of the two smallest singular values
/// (≈ 0 for a well-determined null space). `a` is padded with zero rows when it has fewer
/// rows than columns (nalgebra's thin SVD would drop the null vector). `None` when the
/// SVD fails or the input is not finite.
pub(crate) fn null_vector(a: &DMatrix<f64>) -> Option<(DVector<f64>, f64)> {
    if a.ncols() == 0 || !a.iter().all(|v| v.is_finite()) {
        return None;
    }
    let a = if a.nrows() < a.ncols() {
        let mut p = DMatrix::zeros(a.ncols(), a.ncols());
        p.view_mut((0, 0), (a.nrows(), a.ncols())).copy_from(a);
        p
    } else {
        a.clone()
    };
    let svd = a.svd(false, true);
    let v_t = svd.v_t?;
    let s = &svd.singular_values;
    let mut idx: Vec<usize> = (0..s.len()).collect();
    idx.sort_by(|&i, &j| s[i].total_cmp(&s[j]));
    let smallest = *idx.first()?;
    let ratio = match idx.get(1) {
        Some(&next) if s[next] > 0.0 => s[smallest] / s[next],
        _ => 1.0,
    };
    Some((v_t.row(smallest).transpose(), ratio))
}

/// Hartley normalisation of 2-D points: `T` (3×3, row-major `[s, 0, −s·cx; 0, s, −s·cy;
/// 0, 0, 1]`) moving the centroid to the origin and the mean distance to √2. `None` for
/// an empty or coincident set.
pub(crate) fn hartley(points: &[Vector2<f64>]) -> Option<nalgebra::Matrix3<f64>> {
    if points.is_empty() {
        return None;
    }
    let n = points.len() as f64;
    let c = points.iter().fold(Vector2::zeros(), |a, p| a + p) / n;
    let mean = points.iter().map(|p| (p - c).norm()).sum::<f64>() / n;
    if !(mean > 0.0 && mean.is_finite()) {
        return None;
    }
    let s = std::f64::consts::SQRT_2 / mean;
    Some(nalgebra::Matrix3::new(
        s,
        0.0,
        -s * c.x,
        0.0,
        s,
        -s * c.y,
        0.0,
        0.0,
        1.0,
    ))
}

/// Applies a 3×3 projective transform to a 2-D point (`None` at infinity).
pub(crate) fn apply_h(h: &nalgebra::Matrix3<f64>, p: &Vector2<f64>) -> Option<Vector2<f64>> {
    let q = h * nalgebra::Vector3::new(p.x, p.y, 1.0);
    (q.z.abs() > 1e-300).then(|| Vector2::new(q.x / q.z, q.y / q.z))
}

/// The median of `values` (NaNs sort last); `None` when empty.
pub(crate) fn median(values: &mut [f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    values.sort_by(|a, b| a.total_cmp(b));
    let m = values.len() / 2;
    Some(if values.len() % 2 == 1 {
        values[m]
    } else {
        0.5 * (values[m - 1] + values[m])
    })
}

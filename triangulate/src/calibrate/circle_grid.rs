//! Ordering the blob centres of a symmetric circle grid into rows and columns.
//!
//! [`order_circle_grid`] takes the centres the blob detector found (any order) and returns
//! them row-major, `rows × cols`, matching [`grid_board_points`]: the convex hull's four
//! corners (the hull quadrilateral of largest area) give a homography from grid indices to
//! the image; every grid position is projected and matched to its nearest centre, then
//! the homography is refitted on all points and the match repeated.
//!
//! Orientation convention: index (0, 0) is the grid corner nearest the image's top-left
//! (smallest `u + v`); rows run along the corner's neighbour edge that holds `cols`
//! centres. A symmetric grid is ambiguous under a half-turn (and a square one under a
//! quarter-turn): the ordering follows the image, not the physical board, which is enough
//! for intrinsics (each view has its own pose) but not to identify board points across
//! cameras.

use nalgebra::{Matrix3, Point2};

use super::homography::{apply, homography_dlt};

/// The board coordinates of a `rows × cols` grid with `spacing` between centres,
/// row-major: point `r · cols + c` is `(c · spacing, r · spacing)`.
pub fn grid_board_points(rows: usize, cols: usize, spacing: f64) -> Vec<Point2<f64>> {
    (0..rows)
        .flat_map(|r| (0..cols).map(move |c| Point2::new(c as f64 * spacing, r as f64 * spacing)))
        .collect()
}

/// Why a grid could not be ordered.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CircleGridError {
    /// The grid size is smaller than 2×2.
    #[error("grid {rows}x{cols} is too small: both dimensions must be at least 2")]
    TooSmall {
        /// Rows.
        rows: usize,
        /// Columns.
        cols: usize,
    },
    /// A centre is NaN or infinite.
    #[error("centre {index} is not finite")]
    NonFinite {
        /// Index.
        index: usize,
    },
}

fn cross(o: &Point2<f64>, a: &Point2<f64>, b: &Point2<f64>) -> f64 {
    (a.x - o.x) * (b.y - o.y) - (a.y - o.y) * (b.x - o.x)
}

/// Convex hull indices, counter-clockwise in a y-up sense (Andrew's monotone chain).
fn hull(p: &[Point2<f64>]) -> Vec<usize> {
    let mut idx: Vec<usize> = (0..p.len()).collect();
    idx.sort_by(|&a, &b| p[a].x.total_cmp(&p[b].x).then(p[a].y.total_cmp(&p[b].y)));
    let mut h: Vec<usize> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = h.len();
        let iter: Box<dyn Iterator<Item = &usize>> = if pass == 0 {
            Box::new(idx.iter())
        } else {
            Box::new(idx.iter().rev())
        };
        for &i in iter {
            while h.len() >= start + 2
                && cross(&p[h[h.len() - 2]], &p[h[h.len() - 1]], &p[i]) <= 0.0
            {
                h.pop();
            }
            h.push(i);
        }
        h.pop();
    }
    h
}

/// Matches every grid position projected by `h` to its nearest centre; `None` unless the
/// match is one-to-one and every distance below 0.35 of the local grid spacing.
fn assign(
    h: &Matrix3<f64>,
    centres: &[Point2<f64>],
    rows: usize,
    cols: usize,
) -> Option<Vec<usize>> {
    let mut used = vec![false; centres.len()];
    let mut order = Vec::with_capacity(rows * cols);
    for g in grid_board_points(rows, cols, 1.0) {
        let p = apply(h, &g)?;
        let right = apply(h, &Point2::new(g.x + 1.0, g.y))?;
        let down = apply(h, &Point2::new(g.x, g.y + 1.0))?;
        let spacing = (right - p).norm().min((down - p).norm());
        let (best, d) = centres
            .iter()
            .enumerate()
            .map(|(i, c)| (i, (c - p).norm()))
            .min_by(|a, b| a.1.total_cmp(&b.1))?;
        if used[best] || !(d < 0.35 * spacing) {
            return None;
        }
        used[best] = true;
        order.push(best);
    }
    Some(order)
}

/// Orders `centres` into a `rows × cols` symmetric grid (row-major, see the module docs).
/// `Ok(None)` when the centres do not form such a grid (wrong count, a centre missing or
/// extra, too much distortion).
pub fn order_circle_grid(
    centres: &[Point2<f64>],
    rows: usize,
    cols: usize,
) -> Result<Option<Vec<Point2<f64>>>, CircleGridError> {
    if rows < 2 || cols < 2 {
        return Err(CircleGridError::TooSmall { rows, cols });
    }
    if let Some(index) = centres
        .iter()
        .position(|c| !(c.x.is_finite() && c.y.is_finite()))
    {
        return Err(CircleGridError::NonFinite { index });
    }
    if centres.len() != rows * cols {
        return Ok(None);
    }
    let hv = hull(centres);
    if hv.len() < 4 {
        return Ok(None);
    }
    // The hull quadrilateral of largest area: its vertices are the grid's corners.
    let n = hv.len();
    let mut best = (0.0, [0usize; 4]);
    for a in 0..n {
        for b in a + 1..n {
            for c in b + 1..n {
                for d in c + 1..n {
                    let q = [hv[a], hv[b], hv[c], hv[d]].map(|i| centres[i]);
                    let area =
                        0.5 * (cross(&q[0], &q[1], &q[2]) + cross(&q[0], &q[2], &q[3])).abs();
                    if area > best.0 {
                        best = (area, [hv[a], hv[b], hv[c], hv[d]]);
                    }
                }
            }
        }
    }
    let quad = best.1.map(|i| centres[i]);
    // Centres along each quad edge.
    let on_edge = |a: &Point2<f64>, b: &Point2<f64>| {
        let len = (b - a).norm();
        let tol = 0.2 * len / (rows.max(cols) as f64);
        centres
            .iter()
            .filter(|p| (cross(a, b, p) / len).abs() < tol)
            .count()
    };
    let start = (0..4)
        .min_by(|&i, &j| (quad[i].x + quad[i].y).total_cmp(&(quad[j].x + quad[j].y)))
        .unwrap_or(0);
    let (next, prev) = ((start + 1) % 4, (start + 3) % 4);
    let opposite = (start + 2) % 4;
    // The row edge holds `cols` centres; for a square grid take the edge nearer to
    // horizontal in the image.
    let along_next = on_edge(&quad[start], &quad[next]);
    let along_prev = on_edge(&quad[start], &quad[prev]);
    let next_is_row = if rows == cols {
        let (dn, dp) = (quad[next] - quad[start], quad[prev] - quad[start]);
        dn.x.abs() * dp.norm() >= dp.x.abs() * dn.norm()
    } else {
        along_next == cols || (along_prev != cols && along_next > along_prev)
    };
    let (row_end, col_end) = if next_is_row {
        (next, prev)
    } else {
        (prev, next)
    };
    let (c1, r1) = ((cols - 1) as f64, (rows - 1) as f64);
    let src = [
        Point2::new(0.0, 0.0),
        Point2::new(c1, 0.0),
        Point2::new(c1, r1),
        Point2::new(0.0, r1),
    ];
    let dst = [quad[start], quad[row_end], quad[opposite], quad[col_end]];
    let Ok(h0) = homography_dlt(&src, &dst) else {
        return Ok(None);
    };
    let Some(order) = assign(&h0, centres, rows, cols) else {
        return Ok(None);
    };
    // Refit on all points (absorbs mild distortion) and match again.
    let board = grid_board_points(rows, cols, 1.0);
    let ordered: Vec<Point2<f64>> = order.iter().map(|&i| centres[i]).collect();
    let order = match homography_dlt(&board, &ordered) {
        Ok(h1) => assign(&h1, centres, rows, cols).unwrap_or(order),
        Err(_) => order,
    };
    Ok(Some(order.iter().map(|&i| centres[i]).collect()))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn view(rows: usize, cols: usize) -> (Vec<Point2<f64>>, Vec<Point2<f64>>) {
        // A tilted perspective view; (0, 0) lands top-left, rows go right.
        let h = Matrix3::new(38.0, -6.0, 200.0, 5.0, 36.0, 150.0, 0.004, 0.006, 1.0);
        let truth: Vec<_> = grid_board_points(rows, cols, 1.0)
            .iter()
            .map(|p| {
                let q = apply(&h, p).unwrap();
                // Mild barrel distortion about (320, 240).
                let d = q - Point2::new(320.0, 240.0);
                q + d * (-2e-7 * d.norm_squared())
            })
            .collect();
        // Shuffled deterministically.
        let mut shuffled = truth.clone();
        let n = shuffled.len();
        for i in 0..n {
            shuffled.swap(i, (i * 7 + 3) % n);
        }
        (truth, shuffled)
    }

    #[test]
    fn orders_a_shuffled_perspective_grid() {
        for (rows, cols) in [(4, 11), (7, 5), (6, 6)] {
            let (truth, shuffled) = view(rows, cols);
            let got = order_circle_grid(&shuffled, rows, cols).unwrap().unwrap();
            assert_eq!(got, truth, "{rows}x{cols}");
        }
    }

    #[test]
    fn a_missing_or_extra_centre_gives_none() {
        let (_, mut shuffled) = view(4, 11);
        shuffled.pop();
        assert_eq!(order_circle_grid(&shuffled, 4, 11), Ok(None));
        let (_, mut more) = view(4, 11);
        more[5] = Point2::new(more[5].x + 15.0, more[5].y);
        assert_eq!(order_circle_grid(&more, 4, 11), Ok(None));
        assert!(order_circle_grid(&more, 1, 44).is_err());
        more[0].x = f64::NAN;
        assert_eq!(
            order_circle_grid(&more, 4, 11),
            Err(CircleGridError::NonFinite { index: 0 })
        );
    }
}

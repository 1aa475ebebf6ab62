//! Chessboard detection: the `rows × cols` inner corners of a chessboard in a GRAY8 image,
//! ordered, with sub-pixel accuracy.
//!
//! 1. **Saddle response.** The image is smoothed (Gaussian, [`ChessboardOptions::sigma_px`])
//!    and the Hessian taken by central differences; an inner corner is a saddle of the
//!    intensity, where `det H = Ixx·Iyy − Ixy²` is strongly negative, so the response is
//!    `R = Ixy² − Ixx·Iyy`. Local maxima of `R` above a fraction of the strongest one are
//!    candidates, kept only if a ring around them reads dark–light–dark–light (exactly four
//!    transitions: an X-junction, not an edge, an L-corner of the board's border or noise).
//! 2. **Lattice growth.** From a strong seed and its two nearest non-collinear neighbours,
//!    lattice cells are predicted from already found ones (linear extrapolation along a row
//!    or column, or the parallelogram rule) and filled with the nearest unused candidate
//!    within [`ChessboardOptions::search_fraction`] of the local step; growth repeats until
//!    nothing is added. A seed succeeds when the lattice is exactly `rows × cols` (either
//!    way round) and full.
//! 3. **Sub-pixel refinement** of every corner on the raw image with
//!    [`ocellus_triangulate::calibrate::subpix::corner_subpix`].
//!
//! Output order matches `grid_board_points(rows, cols, s)`: corner `r · cols + c` is the
//! board point `(c · s, r · s)`; of the lattice's flips, the one whose first corner is
//! nearest the image's top-left is returned (a chessboard is ambiguous under a half-turn;
//! for intrinsics each view has its own pose, so any consistent lattice order is right).
//! Pixel (0, 0)'s centre is at (0.0, 0.0).

use std::collections::HashMap;

use nalgebra::Point2;
use ocellus_triangulate::calibrate::subpix::{GrayImage, SubPixOptions, corner_subpix};

use crate::image::{ImageView, PixelFormat};

/// Options of [`find_chessboard`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChessboardOptions {
    /// Smoothing before the Hessian, pixels. 1.5: suppresses sensor noise while keeping
    /// the saddle of squares down to ≈ 8 px.
    pub sigma_px: f64,
    /// Candidates need at least this fraction of the strongest response. 0.05: inner
    /// corners under uneven lighting and perspective stay far above it, flat noise below.
    pub min_response_fraction: f64,
    /// Non-maximum suppression radius, pixels. 3: corners closer than that are not
    /// resolvable by the smoothed Hessian anyway.
    pub nms_radius: usize,
    /// Radius of the X-junction test ring, pixels. 4: inside squares of ≥ 10 px.
    pub ring_radius: f64,
    /// A cell accepts a candidate within this fraction of the local lattice step of its
    /// prediction. 0.3: well below the half step to a neighbour.
    pub search_fraction: f64,
    /// Seeds tried (strongest first) before giving up.
    pub max_seeds: usize,
    /// Sub-pixel refinement; its half window is reduced to 40 % of the lattice step on
    /// small boards. Half window 12 (25×25): the blurred core of a skewed corner biases
    /// the gradient-orthogonality estimate less, the more edge pixels surround it.
    pub subpix: SubPixOptions,
}

impl Default for ChessboardOptions {
    fn default() -> Self {
        ChessboardOptions {
            sigma_px: 1.5,
            min_response_fraction: 0.05,
            nms_radius: 3,
            ring_radius: 4.0,
            search_fraction: 0.3,
            max_seeds: 30,
            subpix: SubPixOptions {
                half_window: 12,
                ..SubPixOptions::default()
            },
        }
    }
}

/// Why the detector could not run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ChessboardError {
    /// The image is not GRAY8.
    #[error("chessboard detection needs GRAY8 images, got {format:?}")]
    WrongPixelFormat {
        /// The format.
        format: PixelFormat,
    },
    /// The board has fewer than 2×2 inner corners.
    #[error("chessboard {rows}x{cols} inner corners is too small: at least 2x2")]
    TooSmall {
        /// Rows.
        rows: usize,
        /// Columns.
        cols: usize,
    },
    /// An option is out of range.
    #[error("chessboard option {field} is invalid: {reason}")]
    InvalidOption {
        /// Field.
        field: &'static str,
        /// Why.
        reason: &'static str,
    },
}

/// A float image, row-major, tightly packed.
struct Plane {
    w: usize,
    h: usize,
    v: Vec<f32>,
}

impl Plane {
    fn at(&self, x: usize, y: usize) -> f32 {
        self.v[y * self.w + x]
    }

    fn bilinear(&self, x: f64, y: f64) -> Option<f64> {
        if !(x >= 0.0 && y >= 0.0 && x <= (self.w - 1) as f64 && y <= (self.h - 1) as f64) {
            return None;
        }
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.w - 1), (y0 + 1).min(self.h - 1));
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let top = f64::from(self.at(x0, y0)) * (1.0 - fx) + f64::from(self.at(x1, y0)) * fx;
        let bot = f64::from(self.at(x0, y1)) * (1.0 - fx) + f64::from(self.at(x1, y1)) * fx;
        Some(top * (1.0 - fy) + bot * fy)
    }
}

/// Separable Gaussian blur with clamped borders.
fn smooth(image: &ImageView<'_>, sigma: f64) -> Plane {
    let (w, h) = (image.width() as usize, image.height() as usize);
    let r = (3.0 * sigma).ceil().max(1.0) as usize;
    let mut k: Vec<f32> = (0..=2 * r)
        .map(|i| {
            let d = i as f64 - r as f64;
            (-d * d / (2.0 * sigma * sigma)).exp() as f32
        })
        .collect();
    let s: f32 = k.iter().sum();
    for v in &mut k {
        *v /= s;
    }
    let mut tmp = vec![0f32; w * h];
    for y in 0..h {
        let row = image.row(y as u32);
        for x in 0..w {
            let mut acc = 0f32;
            for (i, kv) in k.iter().enumerate() {
                let xx = (x + i).saturating_sub(r).min(w - 1);
                acc += kv * f32::from(row[xx]);
            }
            tmp[y * w + x] = acc;
        }
    }
    let mut out = vec![0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0f32;
            for (i, kv) in k.iter().enumerate() {
                let yy = (y + i).saturating_sub(r).min(h - 1);
                acc += kv * tmp[yy * w + x];
            }
            out[y * w + x] = acc;
        }
    }
    Plane { w, h, v: out }
}

/// `R = Ixy² − Ixx·Iyy` (zero on the one-pixel border).
fn saddle_response(p: &Plane) -> Plane {
    let (w, h) = (p.w, p.h);
    let mut out = vec![0f32; w * h];
    for y in 1..h.saturating_sub(1) {
        for x in 1..w.saturating_sub(1) {
            let c = p.at(x, y);
            let ixx = p.at(x + 1, y) - 2.0 * c + p.at(x - 1, y);
            let iyy = p.at(x, y + 1) - 2.0 * c + p.at(x, y - 1);
            let ixy = 0.25
                * (p.at(x + 1, y + 1) - p.at(x + 1, y - 1) - p.at(x - 1, y + 1)
                    + p.at(x - 1, y - 1));
            out[y * w + x] = ixy * ixy - ixx * iyy;
        }
    }
    Plane { w, h, v: out }
}

/// Whether a ring around `(x, y)` on the smoothed image crosses its mean exactly four
/// times with dark and light arcs of comparable contrast (an X-junction).
fn is_x_junction(p: &Plane, x: f64, y: f64, radius: f64) -> bool {
    const SAMPLES: usize = 32;
    let mut ring = [0f64; SAMPLES];
    for (k, v) in ring.iter_mut().enumerate() {
        let a = std::f64::consts::TAU * k as f64 / SAMPLES as f64;
        match p.bilinear(x + radius * a.cos(), y + radius * a.sin()) {
            Some(s) => *v = s,
            None => return false,
        }
    }
    let (lo, hi) = ring
        .iter()
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &v| {
            (l.min(v), h.max(v))
        });
    if !(hi - lo > 20.0) {
        return false;
    }
    let mid = 0.5 * (lo + hi);
    let sign: Vec<bool> = ring.iter().map(|&v| v > mid).collect();
    let transitions = (0..SAMPLES)
        .filter(|&k| sign[k] != sign[(k + 1) % SAMPLES])
        .count();
    transitions == 4
}

/// Candidate corners `(x, y, response)`, strongest first, sub-pixel by a parabola fit.
fn candidates(resp: &Plane, smooth: &Plane, opts: &ChessboardOptions) -> Vec<(Point2<f64>, f32)> {
    let max = resp.v.iter().copied().fold(0f32, f32::max);
    if !(max > 0.0) {
        return Vec::new();
    }
    let floor = opts.min_response_fraction as f32 * max;
    let r = opts.nms_radius.max(1);
    let (w, h) = (resp.w, resp.h);
    let mut out = Vec::new();
    for y in r..h.saturating_sub(r) {
        'px: for x in r..w.saturating_sub(r) {
            let v = resp.at(x, y);
            if v <= floor {
                continue;
            }
            for yy in y - r..=y + r {
                for xx in x - r..=x + r {
                    let o = resp.at(xx, yy);
                    // Strict on one side so that plateaus keep exactly one pixel.
                    if o > v || (o == v && (yy, xx) < (y, x)) {
                        continue 'px;
                    }
                }
            }
            let fit = |a: f32, b: f32, c: f32| {
                let d = a - 2.0 * b + c;
                if d < 0.0 {
                    f64::from(0.5 * (a - c) / d).clamp(-0.5, 0.5)
                } else {
                    0.0
                }
            };
            let dx = fit(resp.at(x - 1, y), v, resp.at(x + 1, y));
            let dy = fit(resp.at(x, y - 1), v, resp.at(x, y + 1));
            let p = Point2::new(x as f64 + dx, y as f64 + dy);
            if is_x_junction(smooth, p.x, p.y, opts.ring_radius) {
                out.push((p, v));
            }
        }
    }
    out.sort_by(|a, b| b.1.total_cmp(&a.1));
    out
}

type Cell = (i32, i32);

/// Grows a lattice from `seed`; returns cell → candidate index.
fn grow(
    pts: &[Point2<f64>],
    seed: usize,
    limit: i32,
    opts: &ChessboardOptions,
) -> Option<HashMap<Cell, usize>> {
    let p0 = pts[seed];
    let mut near: Vec<usize> = (0..pts.len()).filter(|&k| k != seed).collect();
    near.sort_by(|&a, &b| (pts[a] - p0).norm().total_cmp(&(pts[b] - p0).norm()));
    let &a = near.first()?;
    let u = pts[a] - p0;
    let &b = near.iter().skip(1).take(6).find(|&&k| {
        let v = pts[k] - p0;
        let cos = u.dot(&v) / (u.norm() * v.norm());
        cos.abs() < 0.6 && v.norm() < 2.0 * u.norm()
    })?;
    let v = pts[b] - p0;
    let mut grid: HashMap<Cell, usize> = HashMap::new();
    let mut used = vec![false; pts.len()];
    for (cell, k) in [((0, 0), seed), ((1, 0), a), ((0, 1), b)] {
        grid.insert(cell, k);
        used[k] = true;
    }
    let dirs: [Cell; 4] = [(1, 0), (-1, 0), (0, 1), (0, -1)];
    loop {
        let mut frontier: Vec<Cell> = Vec::new();
        for &(i, j) in grid.keys() {
            for (di, dj) in dirs {
                let t = (i + di, j + dj);
                if t.0.abs() <= limit && t.1.abs() <= limit && !grid.contains_key(&t) {
                    frontier.push(t);
                }
            }
        }
        frontier.sort_unstable();
        frontier.dedup();
        let mut added = false;
        for t in frontier {
            let at = |c: Cell| grid.get(&c).map(|&k| pts[k]);
            let mut sum = nalgebra::Vector2::zeros();
            let mut n = 0.0;
            let mut step = f64::INFINITY;
            for (di, dj) in dirs {
                if let (Some(p1), Some(p2)) =
                    (at((t.0 - di, t.1 - dj)), at((t.0 - 2 * di, t.1 - 2 * dj)))
                {
                    sum += 2.0 * p1.coords - p2.coords;
                    n += 1.0;
                    step = step.min((p1 - p2).norm());
                }
            }
            for (d1, d2) in [
                ((1, 0), (0, 1)),
                ((1, 0), (0, -1)),
                ((-1, 0), (0, 1)),
                ((-1, 0), (0, -1)),
            ] {
                let a1 = at((t.0 - d1.0, t.1 - d1.1));
                let a2 = at((t.0 - d2.0, t.1 - d2.1));
                let a12 = at((t.0 - d1.0 - d2.0, t.1 - d1.1 - d2.1));
                if let (Some(a1), Some(a2), Some(a12)) = (a1, a2, a12) {
                    sum += a1.coords + a2.coords - a12.coords;
                    n += 1.0;
                    step = step.min((a1 - a12).norm()).min((a2 - a12).norm());
                }
            }
            if n == 0.0 {
                // Next to the seed's first three cells: the seed's basis vectors.
                for (di, dj) in dirs {
                    if let Some(p) = at((t.0 - di, t.1 - dj)) {
                        let d = u * f64::from(di) + v * f64::from(dj);
                        sum += p.coords + d;
                        n += 1.0;
                        step = step.min(d.norm());
                    }
                }
            }
            if n == 0.0 || !step.is_finite() {
                continue;
            }
            let pred = Point2::from(sum / n);
            let radius = opts.search_fraction * step;
            let best = (0..pts.len())
                .filter(|&k| !used[k])
                .map(|k| (k, (pts[k] - pred).norm()))
                .min_by(|x, y| x.1.total_cmp(&y.1));
            if let Some((k, d)) = best {
                if d < radius {
                    grid.insert(t, k);
                    used[k] = true;
                    added = true;
                }
            }
        }
        if !added {
            return Some(grid);
        }
    }
}

/// The lattice as `rows × cols` row-major points, or `None` if it is not exactly that.
fn order(
    grid: &HashMap<Cell, usize>,
    pts: &[Point2<f64>],
    rows: usize,
    cols: usize,
) -> Option<Vec<Point2<f64>>> {
    if grid.len() != rows * cols {
        return None;
    }
    let imin = grid.keys().map(|c| c.0).min()?;
    let imax = grid.keys().map(|c| c.0).max()?;
    let jmin = grid.keys().map(|c| c.1).min()?;
    let jmax = grid.keys().map(|c| c.1).max()?;
    let (ni, nj) = ((imax - imin + 1) as usize, (jmax - jmin + 1) as usize);
    // (row, col) of a cell.
    let rc: Box<dyn Fn(Cell) -> (usize, usize)> = if (ni, nj) == (cols, rows) {
        Box::new(move |c: Cell| ((c.1 - jmin) as usize, (c.0 - imin) as usize))
    } else if (ni, nj) == (rows, cols) {
        Box::new(move |c: Cell| ((c.0 - imin) as usize, (c.1 - jmin) as usize))
    } else {
        return None;
    };
    let mut out = vec![Point2::origin(); rows * cols];
    for (&c, &k) in grid {
        let (r, col) = rc(c);
        out[r * cols + col] = pts[k];
    }
    // Of the four flips, the one whose first corner is nearest the top-left.
    let idx = |r: usize, c: usize, f: usize| {
        let r = if f & 1 == 1 { rows - 1 - r } else { r };
        let c = if f & 2 == 2 { cols - 1 - c } else { c };
        r * cols + c
    };
    let f = (0..4).min_by(|&a, &b| {
        let pa = out[idx(0, 0, a)];
        let pb = out[idx(0, 0, b)];
        (pa.x + pa.y).total_cmp(&(pb.x + pb.y))
    })?;
    Some(
        (0..rows)
            .flat_map(|r| (0..cols).map(move |c| (r, c)))
            .map(|(r, c)| out[idx(r, c, f)])
            .collect(),
    )
}

/// Finds the `rows × cols` inner corners of a chessboard (see the module docs).
/// `Ok(None)` when the board is not (entirely) found.
pub fn find_chessboard(
    image: &ImageView<'_>,
    rows: usize,
    cols: usize,
    opts: &ChessboardOptions,
) -> Result<Option<Vec<Point2<f64>>>, ChessboardError> {
    if image.format() != PixelFormat::Gray8 {
        return Err(ChessboardError::WrongPixelFormat {
            format: image.format(),
        });
    }
    if rows < 2 || cols < 2 {
        return Err(ChessboardError::TooSmall { rows, cols });
    }
    if !(opts.sigma_px > 0.0 && opts.sigma_px <= 20.0) {
        return Err(ChessboardError::InvalidOption {
            field: "sigma_px",
            reason: "must be in (0, 20]",
        });
    }
    if !(opts.search_fraction > 0.0 && opts.search_fraction < 0.5) {
        return Err(ChessboardError::InvalidOption {
            field: "search_fraction",
            reason: "must be in (0, 0.5)",
        });
    }
    if !(opts.ring_radius >= 1.0 && opts.ring_radius.is_finite()) {
        return Err(ChessboardError::InvalidOption {
            field: "ring_radius",
            reason: "must be at least 1 pixel",
        });
    }
    let smoothed = smooth(image, opts.sigma_px);
    let resp = saddle_response(&smoothed);
    let cands = candidates(&resp, &smoothed, opts);
    let pts: Vec<Point2<f64>> = cands.iter().map(|c| c.0).collect();
    if pts.len() < rows * cols {
        return Ok(None);
    }
    let limit = (rows + cols) as i32;
    let mut ordered = None;
    for seed in 0..pts.len().min(opts.max_seeds) {
        if let Some(grid) = grow(&pts, seed, limit, opts) {
            if let Some(o) = order(&grid, &pts, rows, cols) {
                ordered = Some(o);
                break;
            }
        }
    }
    let Some(ordered) = ordered else {
        return Ok(None);
    };
    // Each corner's window is bounded by its own nearest lattice neighbour (0.4 of that
    // step keeps the other corners out): on a tilted board the near side's big squares
    // get big windows (less noise) while the far side's small ones stay clean.
    let local_step = |r: usize, c: usize| -> f64 {
        let p = ordered[r * cols + c];
        let mut step = f64::INFINITY;
        let mut near = |q: Point2<f64>| step = step.min((q - p).norm());
        if c + 1 < cols {
            near(ordered[r * cols + c + 1]);
        }
        if c > 0 {
            near(ordered[r * cols + c - 1]);
        }
        if r + 1 < rows {
            near(ordered[(r + 1) * cols + c]);
        }
        if r > 0 {
            near(ordered[(r - 1) * cols + c]);
        }
        step
    };
    let Ok(gray) = GrayImage::new(
        image.data(),
        image.width() as usize,
        image.height() as usize,
        image.stride(),
    ) else {
        return Ok(None);
    };
    let mut refined = Vec::with_capacity(ordered.len());
    for (k, &p) in ordered.iter().enumerate() {
        let mut sp = opts.subpix;
        let step = local_step(k / cols, k % cols);
        sp.half_window = sp.half_window.min((0.4 * step).floor().max(2.0) as usize);
        match corner_subpix(&gray, p, &sp) {
            Ok(Some(q)) => refined.push(q),
            _ => return Ok(None),
        }
    }
    Ok(Some(refined))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic::target::{PlanarTarget, TargetRender, render_target};
    use nalgebra::Matrix3;

    /// Board → image homography of a tilted board.
    fn homography(tilt: f64, rot: f64, origin: (f64, f64), scale: f64) -> Matrix3<f64> {
        let (c, s) = (rot.cos(), rot.sin());
        Matrix3::new(
            scale * c,
            -scale * s,
            origin.0,
            scale * s,
            scale * c,
            origin.1,
            tilt,
            0.3 * tilt,
            1.0,
        )
    }

    fn render(
        h: &Matrix3<f64>,
        rows: usize,
        cols: usize,
        noise: f64,
        seed: u64,
    ) -> crate::image::ImageBuf {
        let hinv = h.try_inverse().unwrap();
        let target = PlanarTarget::Chessboard {
            rows,
            cols,
            square: 1.0,
        };
        render_target(
            &target,
            640,
            480,
            &|u, v| {
                let q = hinv * nalgebra::Vector3::new(u, v, 1.0);
                (q.z > 0.0).then(|| Point2::new(q.x / q.z, q.y / q.z))
            },
            &TargetRender {
                supersample: 4,
                blur_sigma_px: 0.8,
                noise_sigma: noise,
                seed,
            },
        )
        .unwrap()
    }

    fn project(h: &Matrix3<f64>, x: f64, y: f64) -> Point2<f64> {
        let q = h * nalgebra::Vector3::new(x, y, 1.0);
        Point2::new(q.x / q.z, q.y / q.z)
    }

    /// (RMS, max) error of the found corners against the truth, up to the lattice flips.
    fn errors(found: &[Point2<f64>], h: &Matrix3<f64>, rows: usize, cols: usize) -> (f64, f64) {
        (0..4)
            .map(|f| {
                let mut worst = 0.0f64;
                let mut sq = 0.0;
                for r in 0..rows {
                    for c in 0..cols {
                        let (rr, cc) = (
                            if f & 1 == 1 { rows - 1 - r } else { r },
                            if f & 2 == 2 { cols - 1 - c } else { c },
                        );
                        let t = project(h, cc as f64, rr as f64);
                        let e = (found[r * cols + c] - t).norm();
                        worst = worst.max(e);
                        sq += e * e;
                    }
                }
                ((sq / (rows * cols) as f64).sqrt(), worst)
            })
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .unwrap()
    }

    #[test]
    fn finds_tilted_noisy_boards_to_a_few_hundredths_of_a_pixel() {
        let cases = [
            (homography(0.0, 0.0, (150.0, 110.0), 40.0), 6, 8),
            (homography(0.03, 0.35, (200.0, 80.0), 38.0), 6, 8),
            (homography(-0.03, -0.5, (180.0, 260.0), 30.0), 5, 7),
            (homography(0.05, 1.2, (380.0, 60.0), 32.0), 7, 6),
        ];
        for (k, (h, rows, cols)) in cases.iter().enumerate() {
            let img = render(h, *rows, *cols, 2.0, k as u64);
            let found = find_chessboard(&img.view(), *rows, *cols, &ChessboardOptions::default())
                .unwrap()
                .unwrap_or_else(|| panic!("case {k}: board not found"));
            assert_eq!(found.len(), rows * cols);
            let (rms, max) = errors(&found, h, *rows, *cols);
            eprintln!("case {k}: corner error RMS {rms:.4} px, max {max:.4} px");
            assert!(
                rms < 0.05 && max < 0.12,
                "case {k}: corner error RMS {rms}, max {max} px"
            );
            // Row-major along the board: consecutive points one square apart.
            let d = (found[1] - found[0]).norm();
            assert!(d > 15.0 && d < 60.0, "case {k}: step {d}");
        }
    }

    #[test]
    fn a_wrong_size_or_an_empty_image_is_none() {
        let h = homography(0.0, 0.1, (150.0, 110.0), 40.0);
        let img = render(&h, 6, 8, 1.0, 7);
        let opts = ChessboardOptions::default();
        assert_eq!(find_chessboard(&img.view(), 7, 8, &opts).unwrap(), None);
        assert_eq!(find_chessboard(&img.view(), 5, 8, &opts).unwrap(), None);
        let flat = crate::image::ImageBuf::new(64, 48, PixelFormat::Gray8).unwrap();
        assert_eq!(find_chessboard(&flat.view(), 3, 3, &opts).unwrap(), None);
        assert!(matches!(
            find_chessboard(&flat.view(), 1, 3, &opts),
            Err(ChessboardError::TooSmall { .. })
        ));
    }

    #[test]
    fn a_partly_hidden_board_is_none() {
        let h = homography(0.0, 0.0, (-60.0, 110.0), 40.0);
        let img = render(&h, 6, 8, 1.0, 3);
        assert_eq!(
            find_chessboard(&img.view(), 6, 8, &ChessboardOptions::default()).unwrap(),
            None
        );
    }
}

//! Chessboard detection: the `rows × cols` inner corners of a chessboard in a GRAY8 image,
//! ordered, with sub-pixel accuracy — on real photos (clutter around the board, uneven
//! light, steep angles, small boards, boards near the image edge).
//!
//! 1. **Corners and grid** by the `calib-targets-chessboard` crate: ChESS X-junction
//!    corners, clustered by their two edge directions, grown into a labelled lattice
//!    `(u, v)` that is checked for projective consistency. It finds the board wherever it
//!    is in the image, needs no white margin and labels a partly seen board as far as it
//!    is seen. (Ocellus's own saddle-and-lattice detector, which this replaced, found the
//!    board in 1 and 0 of the 13 views of each camera of OpenCV's stereo sample set; this
//!    finds all 26, as OpenCV does — `tests/data/opencv-stereo-chessboard`.)
//! 2. **The board in the lattice**: the `rows × cols` window (either way round) with the
//!    most labelled corners; it must be complete, else the view is a miss with its reason
//!    ([`BoardMiss`]). The lattice is made right-handed in the image (a board seen from
//!    the front keeps its handedness).
//! 3. **Which corner is first.** A board with one odd and one even side (9×6: what OpenCV
//!    recommends) is told apart from its half-turn by the colour of its squares: the
//!    square diagonally outside corner 0 is dark (as on a board OpenCV or
//!    [`crate::synthetic::target`] draws, whose top-left square is black), so every camera
//!    numbers the corners alike — what a stereo or rig calibration needs. Other boards
//!    (both sides odd or both even) are symmetric under the half-turn; of their flips the
//!    one whose first corner is nearest the image's top-left is returned.
//! 4. **Sub-pixel refinement** of every corner on the raw image with
//!    [`ocellus_triangulate::calibrate::subpix::corner_subpix`] (the gradient-orthogonality
//!    refinement of OpenCV's `cornerSubPix`), its window bounded by the corner's nearest
//!    lattice neighbour and by the image edge.
//!
//! Output order matches `grid_board_points(rows, cols, s)`: corner `r · cols + c` is the
//! board point `(c · s, r · s)`. Pixel (0, 0)'s centre is at (0.0, 0.0).

use calib_targets_chessboard::{
    ChessboardDetector, ChessboardParams, GrayImageView, default_chess_config, detect_corner_frame,
};
use nalgebra::Point2;
use ocellus_triangulate::calibrate::subpix::{GrayImage, SubPixOptions, corner_subpix};

use crate::image::{ImageView, PixelFormat};

/// Options of [`find_chessboard`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChessboardOptions {
    /// Sub-pixel refinement. Half window 5 (11×11, OpenCV's usual `cornerSubPix` window);
    /// it is further reduced to 40 % of the distance to the nearest lattice neighbour (so
    /// no other corner enters it) and to what fits inside the image.
    pub subpix: SubPixOptions,
    /// Minimum ChESS response of a corner. 0: a board far from the camera or out of focus
    /// has weak corners, and the lattice check rejects the clutter this lets in.
    pub min_corner_strength: f32,
}

impl Default for ChessboardOptions {
    fn default() -> Self {
        ChessboardOptions {
            subpix: SubPixOptions {
                half_window: 5,
                ..SubPixOptions::default()
            },
            min_corner_strength: 0.0,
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

/// Why a board was not found in an image.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BoardMiss {
    /// No chessboard corner pattern at all.
    #[error("no chessboard pattern in the image ({corners} corner candidate(s))")]
    NoGrid {
        /// X-junction candidates found.
        corners: usize,
    },
    /// A chessboard pattern, but not all of the board: covered, outside the image, or a
    /// board of another size than the one given.
    #[error(
        "only {found} of the board's {needed} corners seen (the chessboard pattern found is \
         {grid_u}x{grid_v} corners{hint})"
    )]
    Partial {
        /// Corners of the best `rows × cols` window that were seen.
        found: usize,
        /// `rows · cols`.
        needed: usize,
        /// The labelled lattice's extent along its first axis.
        grid_u: usize,
        /// The labelled lattice's extent along its second axis.
        grid_v: usize,
        /// A hint when the lattice is complete but of another size.
        hint: String,
    },
    /// The chessboard in the image has more corners than the board given: a full row or
    /// column of corners lies just outside it.
    #[error(
        "the chessboard pattern is larger than {rows}x{cols} inner corners (about \
         {grid_v}x{grid_u} found): --rows/--cols count the inner corners, where four squares \
         meet"
    )]
    Larger {
        /// The labelled lattice's extent along its first axis.
        grid_u: usize,
        /// The labelled lattice's extent along its second axis.
        grid_v: usize,
        /// Rows given.
        rows: usize,
        /// Columns given.
        cols: usize,
    },
}

impl BoardMiss {
    /// Whether the image shows a chessboard that does not match the board given.
    pub fn wrong_board(&self) -> bool {
        matches!(self, BoardMiss::Larger { .. })
            || matches!(self, BoardMiss::Partial { hint, .. } if !hint.is_empty())
    }
}

/// What [`find_chessboard`] found in one image.
#[derive(Debug, Clone, PartialEq)]
pub enum BoardSearch {
    /// The board's corners, in board order.
    Found(Vec<Point2<f64>>),
    /// Not found, and why.
    Missed(BoardMiss),
}

impl BoardSearch {
    /// The corners, when found.
    pub fn found(self) -> Option<Vec<Point2<f64>>> {
        match self {
            BoardSearch::Found(p) => Some(p),
            BoardSearch::Missed(_) => None,
        }
    }
}

/// Lattice coordinates and the image position of each labelled corner.
type Labelled = Vec<((i32, i32), Point2<f64>)>;

/// Makes the lattice right-handed in the image (`u` × `v` pointing out of the screen with
/// `y` down, like the board's `x` × `y` seen from the front) by mirroring `u` if needed.
fn right_handed(mut pts: Labelled) -> Labelled {
    let find = |pts: &Labelled, c: (i32, i32)| pts.iter().find(|q| q.0 == c).map(|q| q.1);
    let mut cross = 0.0;
    for &((u, v), p) in &pts {
        if let (Some(pu), Some(pv)) = (find(&pts, (u + 1, v)), find(&pts, (u, v + 1))) {
            let (a, b) = (pu - p, pv - p);
            cross += a.x * b.y - a.y * b.x;
        }
    }
    if cross < 0.0 {
        for q in &mut pts {
            q.0.0 = -q.0.0;
        }
    }
    pts
}

/// The four ways a `rows × cols` board can lie in the lattice (rotations by a quarter turn
/// `k`), as the lattice cell of board corner `(r, c)` given the window's origin.
fn board_cell(k: u8, r: usize, c: usize, rows: usize, cols: usize) -> (i32, i32) {
    let (r, c, rows, cols) = (r as i32, c as i32, rows as i32, cols as i32);
    match k {
        0 => (c, r),
        1 => (rows - 1 - r, c),
        2 => (cols - 1 - c, rows - 1 - r),
        _ => (r, cols - 1 - c),
    }
}

/// Mean grey level of the 3×3 pixels around `p` (None outside the image).
fn grey(img: &GrayImage<'_>, p: Point2<f64>) -> Option<f64> {
    let mut sum = 0.0;
    for dy in -1..=1 {
        for dx in -1..=1 {
            sum += img.sample(p.x + f64::from(dx), p.y + f64::from(dy))?;
        }
    }
    Some(sum / 9.0)
}

/// Dark minus light: the mean grey of the cells whose parity should be dark (cell `(r, c)`
/// between corners `(r, c)` and `(r + 1, c + 1)` is dark for even `r + c`) minus that of
/// the others. Negative for the right corner numbering.
fn parity_contrast(img: &GrayImage<'_>, corners: &[Point2<f64>], rows: usize, cols: usize) -> f64 {
    let (mut even, mut odd, mut ne, mut no) = (0.0, 0.0, 0usize, 0usize);
    for r in 0..rows - 1 {
        for c in 0..cols - 1 {
            let q = [
                corners[r * cols + c],
                corners[r * cols + c + 1],
                corners[(r + 1) * cols + c],
                corners[(r + 1) * cols + c + 1],
            ];
            let centre = Point2::new(
                q.iter().map(|p| p.x).sum::<f64>() / 4.0,
                q.iter().map(|p| p.y).sum::<f64>() / 4.0,
            );
            let Some(g) = grey(img, centre) else { continue };
            if (r + c) % 2 == 0 {
                even += g;
                ne += 1;
            } else {
                odd += g;
                no += 1;
            }
        }
    }
    if ne == 0 || no == 0 {
        return 0.0;
    }
    even / ne as f64 - odd / no as f64
}

/// Predicts the missing lattice corner `cell` from its neighbours (the median of the
/// straight-line and parallelogram predictions), refines it, and adds it when the refined
/// corner stays within a quarter of the local step of the prediction.
fn fill_corner(
    gray: &GrayImage<'_>,
    lattice: &mut std::collections::HashMap<(i32, i32), Point2<f64>>,
    cell: (i32, i32),
    opts: &ChessboardOptions,
) -> bool {
    let (u, v) = cell;
    let at = |du: i32, dv: i32| lattice.get(&(u + du, v + dv)).copied();
    let mut guesses: Vec<Point2<f64>> = Vec::new();
    let mut steps: Vec<f64> = Vec::new();
    for (du, dv) in [(1, 0), (-1, 0), (0, 1), (0, -1)] {
        if let (Some(a), Some(b)) = (at(du, dv), at(2 * du, 2 * dv)) {
            guesses.push(a + (a - b));
            steps.push((a - b).norm());
        }
    }
    for (du, dv) in [(1, 1), (1, -1), (-1, 1), (-1, -1)] {
        if let (Some(a), Some(b), Some(d)) = (at(du, 0), at(0, dv), at(du, dv)) {
            guesses.push(a + (b - d));
            steps.push((a - d).norm().min((b - d).norm()));
        }
    }
    if guesses.is_empty() {
        return false;
    }
    let median = |mut x: Vec<f64>| {
        x.sort_by(f64::total_cmp);
        x[x.len() / 2]
    };
    let guess = Point2::new(
        median(guesses.iter().map(|p| p.x).collect()),
        median(guesses.iter().map(|p| p.y).collect()),
    );
    let step = median(steps);
    let (w, h) = (gray.width() as f64, gray.height() as f64);
    let edge = guess
        .x
        .min(guess.y)
        .min(w - 1.0 - guess.x)
        .min(h - 1.0 - guess.y)
        - 2.0;
    let limit = (0.4 * step).min(edge).floor();
    if limit < 2.0 {
        return false;
    }
    let mut sp = opts.subpix;
    sp.half_window = sp.half_window.min(limit as usize);
    match corner_subpix(gray, guess, &sp) {
        Ok(Some(q)) if (q - guess).norm() <= 0.25 * step => {
            lattice.insert(cell, q);
            true
        }
        _ => false,
    }
}

/// Finds the `rows × cols` inner corners of a chessboard (see the module docs).
pub fn find_chessboard(
    image: &ImageView<'_>,
    rows: usize,
    cols: usize,
    opts: &ChessboardOptions,
) -> Result<BoardSearch, ChessboardError> {
    if image.format() != PixelFormat::Gray8 {
        return Err(ChessboardError::WrongPixelFormat {
            format: image.format(),
        });
    }
    if rows < 2 || cols < 2 {
        return Err(ChessboardError::TooSmall { rows, cols });
    }
    if !(opts.min_corner_strength >= 0.0 && opts.min_corner_strength.is_finite()) {
        return Err(ChessboardError::InvalidOption {
            field: "min_corner_strength",
            reason: "must be a finite non-negative response",
        });
    }
    let (w, h) = (image.width() as usize, image.height() as usize);
    // The corner detector wants a tightly packed buffer.
    let packed = image.packed();
    let view = GrayImageView {
        width: w,
        height: h,
        data: &packed,
    };
    let frame = detect_corner_frame(&view, &default_chess_config());
    let mut params = ChessboardParams::default();
    params.min_corner_strength = opts.min_corner_strength;
    let detector = ChessboardDetector::new(params).map_err(|_| ChessboardError::InvalidOption {
        field: "min_corner_strength",
        reason: "rejected by the grid detector",
    })?;
    // The largest labelled component: a board split by a reflection or an occluder comes
    // back in pieces, and only the largest can hold the whole board.
    let Some(det) = detector
        .detect_all(&frame.corners)
        .into_iter()
        .max_by_key(|d| d.corners.len())
    else {
        return Ok(BoardSearch::Missed(BoardMiss::NoGrid {
            corners: frame.corners.len(),
        }));
    };
    let labelled = right_handed(
        det.corners
            .iter()
            .map(|c| {
                (
                    (c.grid.u, c.grid.v),
                    Point2::new(f64::from(c.position.x), f64::from(c.position.y)),
                )
            })
            .collect(),
    );
    let lattice: std::collections::HashMap<(i32, i32), Point2<f64>> =
        labelled.iter().copied().collect();
    let (umin, umax) = (
        labelled.iter().map(|q| q.0.0).min().unwrap_or(0),
        labelled.iter().map(|q| q.0.0).max().unwrap_or(0),
    );
    let (vmin, vmax) = (
        labelled.iter().map(|q| q.0.1).min().unwrap_or(0),
        labelled.iter().map(|q| q.0.1).max().unwrap_or(0),
    );
    // The window (origin, rotation) holding the most labelled corners.
    let mut best: Option<(usize, (i32, i32), u8)> = None;
    for k in 0..4u8 {
        let (wu, wv) = if k % 2 == 0 {
            (cols, rows)
        } else {
            (rows, cols)
        };
        // One line past the lattice on either side: a missing outer row can be filled.
        for u0 in umin - 1..=(umax - wu as i32 + 2).max(umin) {
            for v0 in vmin - 1..=(vmax - wv as i32 + 2).max(vmin) {
                let n = (0..rows)
                    .flat_map(|r| (0..cols).map(move |c| (r, c)))
                    .filter(|&(r, c)| {
                        let (du, dv) = board_cell(k, r, c, rows, cols);
                        lattice.contains_key(&(u0 + du, v0 + dv))
                    })
                    .count();
                if best.is_none_or(|b| n > b.0) {
                    best = Some((n, (u0, v0), k));
                }
            }
        }
    }
    let needed = rows * cols;
    let (grid_u, grid_v) = ((umax - umin + 1) as usize, (vmax - vmin + 1) as usize);
    let Ok(gray) = GrayImage::new(image.data(), w, h, image.stride()) else {
        return Ok(BoardSearch::Missed(BoardMiss::NoGrid { corners: 0 }));
    };
    // A full row or column of corners just outside the window: the printed board is
    // bigger than `rows × cols` (counting the board's edge squares as corners would put
    // every point one square off). Clutter adds a stray corner or two, never a row.
    if let Some((_, (u0, v0), k)) = best.filter(|b| b.0 + needed / 10 >= needed) {
        let (wu, wv) = if k % 2 == 0 {
            (cols, rows)
        } else {
            (rows, cols)
        };
        let (wu, wv) = (wu as i32, wv as i32);
        let count = |cells: &mut dyn Iterator<Item = (i32, i32)>| {
            cells.filter(|c| lattice.contains_key(c)).count() as i32
        };
        let sides = [
            (count(&mut (v0..v0 + wv).map(|v| (u0 - 1, v))), wv),
            (count(&mut (v0..v0 + wv).map(|v| (u0 + wu, v))), wv),
            (count(&mut (u0..u0 + wu).map(|u| (u, v0 - 1))), wu),
            (count(&mut (u0..u0 + wu).map(|u| (u, v0 + wv))), wu),
        ];
        if sides.iter().any(|&(n, len)| 5 * n >= 4 * len) {
            return Ok(BoardSearch::Missed(BoardMiss::Larger {
                grid_u,
                grid_v,
                rows,
                cols,
            }));
        }
    }
    // A few corners of the board may be missing from the lattice (a weak corner, a
    // reflection): each is predicted from its lattice neighbours and refined; the view
    // counts only when every one of them is found.
    let max_missing = needed / 10;
    let mut filled = None;
    if let Some((n, origin, k)) = best.filter(|b| b.0 + max_missing >= needed) {
        let mut window: std::collections::HashMap<(i32, i32), Point2<f64>> = (0..rows)
            .flat_map(|r| (0..cols).map(move |c| (r, c)))
            .filter_map(|(r, c)| {
                let (du, dv) = board_cell(k, r, c, rows, cols);
                let cell = (origin.0 + du, origin.1 + dv);
                lattice.get(&cell).map(|&p| (cell, p))
            })
            .collect();
        let missing: Vec<(i32, i32)> = (0..rows)
            .flat_map(|r| (0..cols).map(move |c| (r, c)))
            .map(|(r, c)| {
                let (du, dv) = board_cell(k, r, c, rows, cols);
                (origin.0 + du, origin.1 + dv)
            })
            .filter(|cell| !window.contains_key(cell))
            .collect();
        debug_assert_eq!(missing.len(), needed - n);
        if missing
            .iter()
            .all(|&cell| fill_corner(&gray, &mut window, cell, opts))
        {
            filled = Some((window, origin, k));
        }
    }
    let Some((lattice, origin, k)) = filled else {
        let found = best.map_or(0, |b| b.0);
        let complete = labelled.len() == grid_u * grid_v;
        let sorted = |a: usize, b: usize| (a.min(b), a.max(b));
        let hint = if complete && sorted(grid_u, grid_v) != sorted(rows, cols) {
            format!("; is the board {grid_v}x{grid_u} rather than {rows}x{cols}?")
        } else {
            String::new()
        };
        return Ok(BoardSearch::Missed(BoardMiss::Partial {
            found,
            needed,
            grid_u,
            grid_v,
            hint,
        }));
    };
    let at = |k: u8, r: usize, c: usize| {
        let (du, dv) = board_cell(k, r, c, rows, cols);
        lattice[&(origin.0 + du, origin.1 + dv)]
    };
    let ordered = |k: u8| -> Vec<Point2<f64>> {
        (0..rows)
            .flat_map(|r| (0..cols).map(move |c| (r, c)))
            .map(|(r, c)| at(k, r, c))
            .collect()
    };
    // The window found fixes the board up to a half-turn (k or k + 2).
    let half_turn = (k + 2) % 4;
    let mut corners = ordered(k);
    if (rows + cols) % 2 == 1 {
        if parity_contrast(&gray, &corners, rows, cols) > 0.0 {
            corners = ordered(half_turn);
        }
    } else {
        let other = ordered(half_turn);
        if other[0].x + other[0].y < corners[0].x + corners[0].y {
            corners = other;
        }
    }
    // Each corner's window is bounded by its nearest lattice neighbour (0.4 of that step
    // keeps the other corners out) and by the image edge.
    let local_step = |r: usize, c: usize| -> f64 {
        let p = corners[r * cols + c];
        let mut step = f64::INFINITY;
        let mut near = |q: Point2<f64>| step = step.min((q - p).norm());
        if c + 1 < cols {
            near(corners[r * cols + c + 1]);
        }
        if c > 0 {
            near(corners[r * cols + c - 1]);
        }
        if r + 1 < rows {
            near(corners[(r + 1) * cols + c]);
        }
        if r > 0 {
            near(corners[(r - 1) * cols + c]);
        }
        step
    };
    let mut refined = Vec::with_capacity(corners.len());
    for (i, &p) in corners.iter().enumerate() {
        let mut sp = opts.subpix;
        let step = local_step(i / cols, i % cols);
        // The window (sampled ± half window, gradients ± 1 px more) must stay inside.
        let edge =
            p.x.min(p.y)
                .min(w as f64 - 1.0 - p.x)
                .min(h as f64 - 1.0 - p.y)
                - 2.0;
        let limit = (0.4 * step).min(edge).floor();
        if limit < 2.0 {
            // Too close to the edge for a window: the corner detector's own sub-pixel
            // position stands.
            refined.push(p);
            continue;
        }
        sp.half_window = sp.half_window.min(limit as usize);
        match corner_subpix(&gray, p, &sp) {
            Ok(Some(q)) => refined.push(q),
            _ => refined.push(p),
        }
    }
    Ok(BoardSearch::Found(refined))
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

    /// (RMS, max) error of the found corners against the truth, up to the lattice flips
    /// (and the flip).
    fn errors(
        found: &[Point2<f64>],
        h: &Matrix3<f64>,
        rows: usize,
        cols: usize,
    ) -> (f64, f64, usize) {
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
                ((sq / (rows * cols) as f64).sqrt(), worst, f)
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
                .found()
                .unwrap_or_else(|| panic!("case {k}: board not found"));
            assert_eq!(found.len(), rows * cols);
            let (rms, max, flip) = errors(&found, h, *rows, *cols);
            eprintln!("case {k}: corner error RMS {rms:.4} px, max {max:.4} px, flip {flip}");
            assert!(
                rms < 0.05 && max < 0.12,
                "case {k}: corner error RMS {rms}, max {max} px"
            );
            if (rows + cols) % 2 == 1 {
                // One odd and one even side: the squares' colours fix the first corner.
                assert_eq!(flip, 0, "case {k}: corners numbered from the wrong end");
            }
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
        let missed = |r| match r {
            Ok(BoardSearch::Missed(why)) => why,
            other => panic!("expected a miss, got {other:?}"),
        };
        let why = missed(find_chessboard(&img.view(), 7, 8, &opts));
        assert!(why.to_string().contains("is the board 6x8"), "{why}");
        missed(find_chessboard(&img.view(), 5, 9, &opts));
        // A smaller board than the print: a full row or column of corners left over.
        for (r, c) in [(5, 8), (6, 7), (4, 6)] {
            let why = missed(find_chessboard(&img.view(), r, c, &opts));
            assert!(
                matches!(why, BoardMiss::Larger { .. }) && why.wrong_board(),
                "{r}x{c}: {why}"
            );
        }
        let flat = crate::image::ImageBuf::new(64, 48, PixelFormat::Gray8).unwrap();
        assert!(matches!(
            missed(find_chessboard(&flat.view(), 3, 3, &opts)),
            BoardMiss::NoGrid { .. }
        ));
        assert!(matches!(
            find_chessboard(&flat.view(), 1, 3, &opts),
            Err(ChessboardError::TooSmall { .. })
        ));
    }

    #[test]
    fn a_partly_hidden_board_is_none() {
        let h = homography(0.0, 0.0, (-60.0, 110.0), 40.0);
        let img = render(&h, 6, 8, 1.0, 3);
        let r = find_chessboard(&img.view(), 6, 8, &ChessboardOptions::default()).unwrap();
        assert!(
            matches!(r, BoardSearch::Missed(BoardMiss::Partial { .. })),
            "{r:?}"
        );
    }
}

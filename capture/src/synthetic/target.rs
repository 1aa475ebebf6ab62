//! Synthetic images of planar calibration targets (chessboard, circle grid) seen through
//! any camera model, for tests of the target detectors and the intrinsic calibration.
//!
//! The caller gives the map from a pixel position to the board plane
//! (`pixel_to_board(u, v) -> Option<(X, Y)>`, `None` where the ray misses the board, e.g.
//! behind the camera): a homography for a pinhole view, or undistort + ray/plane
//! intersection for a lens with distortion. Each pixel is the mean of `supersample²`
//! samples of the pattern at sub-pixel positions (area anti-aliasing), then the lens's
//! blur (a Gaussian point-spread function of `blur_sigma_px`; a real lens never images an
//! edge as a one-pixel step, and corner refinement on such steps locks onto the pixel
//! grid), then Gaussian sensor noise. Pixel (0, 0)'s centre is at (0.0, 0.0).
//!
//! Board geometry matches `ocellus_triangulate::calibrate::circle_grid::grid_board_points`:
//! target point `(c, r)` (inner corner or circle centre) is at `(c · s, r · s)`.

use nalgebra::Point2;

use super::noise::SplitMix64;
use crate::image::{ImageBuf, ImageError, PixelFormat};

/// Grey level of a chessboard's dark squares and of the circles.
pub const DARK: f64 = 30.0;
/// Grey level of the white squares and the board margin.
pub const LIGHT: f64 = 220.0;
/// Grey level where the pixel sees no board.
pub const BACKGROUND: f64 = 110.0;

/// A planar target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PlanarTarget {
    /// A chessboard with `rows × cols` inner corners (so `(rows + 1) × (cols + 1)`
    /// squares of side `square`), with a one-square white margin.
    Chessboard {
        /// Inner-corner rows.
        rows: usize,
        /// Inner-corner columns.
        cols: usize,
        /// Square side, board units.
        square: f64,
    },
    /// `rows × cols` dark circles of `radius` at `spacing`, on a white board with a
    /// one-spacing margin.
    CircleGrid {
        /// Rows.
        rows: usize,
        /// Columns.
        cols: usize,
        /// Centre spacing, board units.
        spacing: f64,
        /// Circle radius, board units.
        radius: f64,
    },
}

impl PlanarTarget {
    /// The grey level of board point `(x, y)`.
    pub fn shade(&self, x: f64, y: f64) -> f64 {
        match *self {
            PlanarTarget::Chessboard { rows, cols, square } => {
                let (fx, fy) = (x / square + 1.0, y / square + 1.0);
                let (w, h) = ((cols + 1) as f64, (rows + 1) as f64);
                if fx < -1.0 || fy < -1.0 || fx > w + 1.0 || fy > h + 1.0 {
                    BACKGROUND
                } else if fx < 0.0 || fy < 0.0 || fx >= w || fy >= h {
                    LIGHT
                } else if (fx.floor() as i64 + fy.floor() as i64) % 2 == 0 {
                    DARK
                } else {
                    LIGHT
                }
            }
            PlanarTarget::CircleGrid {
                rows,
                cols,
                spacing,
                radius,
            } => {
                let (fx, fy) = (x / spacing, y / spacing);
                if fx < -1.0 || fy < -1.0 || fx > cols as f64 || fy > rows as f64 {
                    return BACKGROUND;
                }
                let c = fx.round().clamp(0.0, (cols - 1) as f64);
                let r = fy.round().clamp(0.0, (rows - 1) as f64);
                let (dx, dy) = (x - c * spacing, y - r * spacing);
                if dx * dx + dy * dy <= radius * radius {
                    DARK
                } else {
                    LIGHT
                }
            }
        }
    }
}

/// How [`render_target`] images a target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetRender {
    /// Samples per pixel along each axis (area anti-aliasing), ≥ 1.
    pub supersample: u32,
    /// Standard deviation of the lens's Gaussian point-spread function, pixels (0: none).
    pub blur_sigma_px: f64,
    /// Sensor noise, grey levels (σ).
    pub noise_sigma: f64,
    /// Noise seed.
    pub seed: u64,
}

impl Default for TargetRender {
    /// 4×4 samples, a 0.8 px lens blur, noise σ 1.5, seed 1.
    fn default() -> Self {
        TargetRender {
            supersample: 4,
            blur_sigma_px: 0.8,
            noise_sigma: 1.5,
            seed: 1,
        }
    }
}

/// Renders `target` into a `width × height` GRAY8 image (see the module docs).
pub fn render_target(
    target: &PlanarTarget,
    width: u32,
    height: u32,
    pixel_to_board: &dyn Fn(f64, f64) -> Option<Point2<f64>>,
    how: &TargetRender,
) -> Result<ImageBuf, ImageError> {
    let mut img = ImageBuf::new(width, height, PixelFormat::Gray8)?;
    let k = how.supersample.max(1);
    let mut rng = SplitMix64::new(how.seed);
    let (w, h) = (width as usize, height as usize);
    let mut plane = vec![0.0f64; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut sum = 0.0;
            for sy in 0..k {
                for sx in 0..k {
                    let u = x as f64 - 0.5 + (f64::from(sx) + 0.5) / f64::from(k);
                    let v = y as f64 - 0.5 + (f64::from(sy) + 0.5) / f64::from(k);
                    sum += pixel_to_board(u, v).map_or(BACKGROUND, |b| target.shade(b.x, b.y));
                }
            }
            plane[y * w + x] = sum / f64::from(k * k);
        }
    }
    if how.blur_sigma_px > 0.0 && how.blur_sigma_px.is_finite() {
        gaussian_blur(&mut plane, w, h, how.blur_sigma_px);
    }
    for (px, v) in img.data_mut().iter_mut().zip(&plane) {
        // Box–Muller.
        let (a, b) = (rng.next_f64().max(1e-300), rng.next_f64());
        let n = (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos();
        *px = (v + how.noise_sigma * n).round().clamp(0.0, 255.0) as u8;
    }
    Ok(img)
}

/// Separable Gaussian blur of a `w × h` plane, edges clamped.
fn gaussian_blur(plane: &mut [f64], w: usize, h: usize, sigma: f64) {
    let r = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f64> = (-r..=r)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let norm: f64 = kernel.iter().sum();
    let mut tmp = vec![0.0f64; w * h];
    let clamp = |i: isize, n: usize| i.clamp(0, n as isize - 1) as usize;
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for (j, kv) in kernel.iter().enumerate() {
                acc += kv * plane[y * w + clamp(x as isize + j as isize - r, w)];
            }
            tmp[y * w + x] = acc / norm;
        }
    }
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for (j, kv) in kernel.iter().enumerate() {
                acc += kv * tmp[clamp(y as isize + j as isize - r, h) * w + x];
            }
            plane[y * w + x] = acc / norm;
        }
    }
}

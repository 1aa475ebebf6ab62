//! Sub-pixel refinement of chessboard corners on a GRAY8 image (the gradient-orthogonality
//! iteration of OpenCV's `cornerSubPix`).
//!
//! At the true corner `q`, the image gradient `gᵢ` at every point `pᵢ` near it is either
//! zero (inside a square) or orthogonal to `pᵢ − q` (on an edge through the corner), so
//! `gᵢᵀ (pᵢ − q) = 0`. Least squares over a window, Gaussian-weighted:
//! `q = (Σ w g gᵀ)⁻¹ Σ w g gᵀ p`, iterated with the window re-centred until the step is
//! below [`SubPixOptions::epsilon_px`]. As OpenCV's: the window is sampled at whole-pixel
//! offsets from the current estimate (bilinear), gradients are central differences, and
//! the weight is `exp(−(dx² + dy²) / h²)` for half window `h`. On real photos this
//! matters: a narrower weight (σ = h/2, sampled every half pixel, as this module had)
//! gave 0.20 / 0.22 px calibration RMS on OpenCV's stereo sample where OpenCV gets 0.196 /
//! 0.207, and 14 % more scatter in the triangulated corner spacing; with OpenCV's weight
//! the figures agree (`tests/calibrate_real_photos.rs`).

use nalgebra::{Matrix2, Point2, Vector2};

/// A borrowed 8-bit grayscale image, row `y` at `data[y * stride ..][.. width]`.
#[derive(Debug, Clone, Copy)]
pub struct GrayImage<'a> {
    data: &'a [u8],
    width: usize,
    height: usize,
    stride: usize,
}

/// Why a corner could not be refined.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SubPixError {
    /// The buffer is too small for the stated geometry, or `stride < width`.
    #[error("image {width}x{height} with stride {stride} needs {needed} bytes, got {got}")]
    BadBuffer {
        /// Width.
        width: usize,
        /// Height.
        height: usize,
        /// Stride.
        stride: usize,
        /// Bytes needed.
        needed: usize,
        /// Bytes given.
        got: usize,
    },
    /// The initial corner is not finite or outside the image.
    #[error("initial corner ({x}, {y}) is not inside the image")]
    OutsideImage {
        /// x.
        x: f64,
        /// y.
        y: f64,
    },
    /// An option is out of range.
    #[error("subpix option {field} is invalid: {reason}")]
    InvalidOption {
        /// Field.
        field: &'static str,
        /// Why.
        reason: &'static str,
    },
}

impl<'a> GrayImage<'a> {
    /// Validated constructor.
    pub fn new(
        data: &'a [u8],
        width: usize,
        height: usize,
        stride: usize,
    ) -> Result<Self, SubPixError> {
        let needed = if height == 0 {
            0
        } else {
            (height - 1).saturating_mul(stride).saturating_add(width)
        };
        if stride < width || data.len() < needed || width == 0 || height == 0 {
            return Err(SubPixError::BadBuffer {
                width,
                height,
                stride,
                needed,
                got: data.len(),
            });
        }
        Ok(GrayImage {
            data,
            width,
            height,
            stride,
        })
    }

    fn at(&self, x: usize, y: usize) -> f64 {
        f64::from(self.data[y * self.stride + x])
    }

    /// Width, pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height, pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Bilinear sample; `None` outside `[0, w−1] × [0, h−1]`.
    pub fn sample(&self, x: f64, y: f64) -> Option<f64> {
        if !(x >= 0.0 && y >= 0.0 && x <= (self.width - 1) as f64 && y <= (self.height - 1) as f64)
        {
            return None;
        }
        let (x0, y0) = (x.floor() as usize, y.floor() as usize);
        let (x1, y1) = ((x0 + 1).min(self.width - 1), (y0 + 1).min(self.height - 1));
        let (fx, fy) = (x - x0 as f64, y - y0 as f64);
        let top = self.at(x0, y0) * (1.0 - fx) + self.at(x1, y0) * fx;
        let bottom = self.at(x0, y1) * (1.0 - fx) + self.at(x1, y1) * fx;
        Some(top * (1.0 - fy) + bottom * fy)
    }
}

/// Options of [`corner_subpix`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SubPixOptions {
    /// Half the window side, pixels (window `2·h + 1` square). 5: OpenCV's usual 11×11.
    pub half_window: usize,
    /// Iterations at most.
    pub max_iterations: usize,
    /// Stop when the corner moves less than this, pixels.
    pub epsilon_px: f64,
}

impl Default for SubPixOptions {
    fn default() -> Self {
        SubPixOptions {
            half_window: 5,
            max_iterations: 40,
            epsilon_px: 1e-3,
        }
    }
}

/// Refines a chessboard corner near `initial`. `Ok(None)` when the window has no corner
/// structure (flat or a single edge), leaves the image, or the corner wanders further than
/// the half window from `initial`.
pub fn corner_subpix(
    image: &GrayImage<'_>,
    initial: Point2<f64>,
    opts: &SubPixOptions,
) -> Result<Option<Point2<f64>>, SubPixError> {
    if opts.half_window == 0 || opts.half_window > 100 {
        return Err(SubPixError::InvalidOption {
            field: "half_window",
            reason: "must be 1..=100",
        });
    }
    if !(opts.epsilon_px >= 0.0) {
        return Err(SubPixError::InvalidOption {
            field: "epsilon_px",
            reason: "must be non-negative",
        });
    }
    if image.sample(initial.x, initial.y).is_none() {
        return Err(SubPixError::OutsideImage {
            x: initial.x,
            y: initial.y,
        });
    }
    let h = opts.half_window as i64;
    // OpenCV's weight exp(−r²/h²): σ = h/√2.
    let sigma = opts.half_window as f64 / std::f64::consts::SQRT_2;
    let mut q = initial;
    for _ in 0..opts.max_iterations.max(1) {
        let mut g_sum = Matrix2::zeros();
        let mut b = Vector2::zeros();
        for ky in -h..=h {
            for kx in -h..=h {
                let (dx, dy) = (kx as f64, ky as f64);
                let p = Point2::new(q.x + dx, q.y + dy);
                let (Some(l), Some(r), Some(u), Some(d)) = (
                    image.sample(p.x - 1.0, p.y),
                    image.sample(p.x + 1.0, p.y),
                    image.sample(p.x, p.y - 1.0),
                    image.sample(p.x, p.y + 1.0),
                ) else {
                    return Ok(None);
                };
                let g = Vector2::new(0.5 * (r - l), 0.5 * (d - u));
                let w = (-(dx * dx + dy * dy) / (2.0 * sigma * sigma)).exp();
                let ggt = g * g.transpose() * w;
                g_sum += ggt;
                b += ggt * p.coords;
            }
        }
        // A single edge gives a rank-1 system: no corner.
        let det = g_sum.determinant();
        if !(det > 1e-6 * g_sum.trace().powi(2)) {
            return Ok(None);
        }
        let Some(inv) = g_sum.try_inverse() else {
            return Ok(None);
        };
        let next = Point2::from(inv * b);
        let step = (next - q).norm();
        q = next;
        if (q - initial).norm() > opts.half_window as f64 || !step.is_finite() {
            return Ok(None);
        }
        if step < opts.epsilon_px {
            break;
        }
    }
    Ok(Some(q))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A 48×40 checker corner at `c`, edges rotated by `angle`, blurred like a real lens
    /// (smooth steps `tanh(u / 0.8 px)`), 4×4 supersampled.
    fn corner_image(c: Point2<f64>, angle: f64) -> Vec<u8> {
        let (w, h) = (48usize, 40usize);
        let (s, co) = angle.sin_cos();
        let mut img = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = 0.0f64;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let px = x as f64 - 0.5 + (sx as f64 + 0.5) / 4.0 - c.x;
                        let py = y as f64 - 0.5 + (sy as f64 + 0.5) / 4.0 - c.y;
                        let (u, v) = (co * px + s * py, -s * px + co * py);
                        acc += 125.0 + 95.0 * (u / 0.8).tanh() * (v / 0.8).tanh();
                    }
                }
                img[y * w + x] = (acc / 16.0).round() as u8;
            }
        }
        img
    }

    #[test]
    fn refines_a_rendered_corner_to_a_few_hundredths_of_a_pixel() {
        for (c, angle) in [
            (Point2::new(23.37, 18.81), 0.0),
            (Point2::new(20.6, 21.2), 0.4),
            (Point2::new(25.1, 19.55), -0.9),
        ] {
            let data = corner_image(c, angle);
            let img = GrayImage::new(&data, 48, 40, 48).unwrap();
            let start = Point2::new(c.x.round() + 1.0, c.y.round() - 1.0);
            let q = corner_subpix(&img, start, &SubPixOptions::default())
                .unwrap()
                .unwrap();
            // OpenCV's whole-pixel sampling: 0.031, 0.030, 0.022 px on these sharp
            // (0.8 px) synthetic edges — half-pixel sampling got under 0.03, but on real
            // photos OpenCV's scheme gives the better calibration (module docs).
            assert!((q - c).norm() < 0.04, "{q} vs {c}");
        }
    }

    #[test]
    fn flat_regions_and_bad_input() {
        let flat = vec![100u8; 48 * 40];
        let img = GrayImage::new(&flat, 48, 40, 48).unwrap();
        let o = SubPixOptions::default();
        assert_eq!(corner_subpix(&img, Point2::new(20.0, 20.0), &o), Ok(None));
        assert!(matches!(
            corner_subpix(&img, Point2::new(-3.0, 20.0), &o),
            Err(SubPixError::OutsideImage { .. })
        ));
        assert!(matches!(
            corner_subpix(&img, Point2::new(f64::NAN, 20.0), &o),
            Err(SubPixError::OutsideImage { .. })
        ));
        assert!(GrayImage::new(&flat, 48, 41, 48).is_err());
        assert!(GrayImage::new(&flat, 49, 40, 48).is_err());
        // Near the border the window leaves the image: no result.
        let data = corner_image(Point2::new(2.5, 2.5), 0.0);
        let img = GrayImage::new(&data, 48, 40, 48).unwrap();
        assert_eq!(corner_subpix(&img, Point2::new(2.0, 2.0), &o), Ok(None));
    }
}

//! 2-D marker detection: bright blobs (GRAY8, or the Y of YUYV) and coloured targets
//! (RGB24 via HSV, YUYV via YUV), with sub-pixel centroids.
//!
//! One pass over the frame: threshold / colour test ([`threshold`], [`colour`]), 8-connected
//! components by run-length encoding and union-find on runs ([`components`]), area and
//! roundness filters, and per blob an **intensity-weighted centroid** whose weights are the
//! intensity *above the threshold* (`I − T` in bright mode; `V − val_min + 1` or
//! `Y − y_min + 1` in colour mode), so anti-aliased edge pixels count in proportion to
//! their brightness and the centroid is sub-pixel.
//!
//! Coordinates are raw (distorted) pixel coordinates, OpenCV convention: the centre of
//! pixel (0, 0) is at (0.0, 0.0).
//!
//! A [`Detector`] owns all scratch; [`Detector::detect`] and [`Detector::detect_roi`]
//! allocate nothing once the detector has seen an image of the frame's width (it is
//! pre-sized for `max_width` at construction). Output goes into a fixed-capacity
//! [`Detections`].
//!
//! ```
//! use ocellus_capture::detect::{Detections, Detector, DetectorConfig};
//! use ocellus_capture::image::{ImageBuf, PixelFormat};
//!
//! let mut img = ImageBuf::new(16, 16, PixelFormat::Gray8).unwrap();
//! for (x, y) in [(5, 5), (6, 5), (5, 6), (6, 6)] {
//!     img.data_mut()[y * 16 + x] = 200;
//! }
//! let mut detector = Detector::new(DetectorConfig::default(), 640).unwrap();
//! let mut found = Detections::new();
//! detector.detect(&img.view(), &mut found).unwrap();
//! assert_eq!(found.len(), 1);
//! assert!((found[0].x - 5.5).abs() < 1e-12 && (found[0].y - 5.5).abs() < 1e-12);
//! ```

pub mod colour;
pub mod components;
pub mod config;
pub mod roi;
pub mod threshold;

#[cfg(test)]
mod tests;

use arrayvec::ArrayVec;

pub use colour::{ColourTarget, HsvRange, YuvRange};
pub use config::{DetectError, DetectorConfig, MAX_IMAGE_SIDE, Mode};
pub use roi::Rect;

use crate::image::{ImageView, PixelFormat};
use colour::{HsvRgb, YuvYuyv};
use components::{Component, Labeller};
use threshold::{BrightGray, BrightYuyv, Classify};

/// Fixed capacity of [`Detections`]: 128, several times the markers of one rig (rigid
/// bodies of 4–6 markers, a few bodies) plus distractors.
pub const MAX_DETECTIONS: usize = 128;

/// Most ROI windows per call of [`Detector::detect_roi`] (one per prediction before
/// merging): 128, as [`MAX_DETECTIONS`].
pub const MAX_WINDOWS: usize = 128;

/// Most mask rectangles per detector ([`Detector::set_mask`]): 64, room for every static
/// reflection of a busy room.
pub const MAX_MASK_RECTS: usize = 64;

/// Scans of the ROI windows at most per [`Detector::detect_roi`] call: each pass grows a
/// window over the blobs cut by its edges (by the visible part's size on every side, so a
/// blob seen 3 px wide is covered up to ≈ 80 px across by the fourth scan); blobs still
/// cut after the last pass are reported with [`Detection::truncated`] set.
pub const MAX_ROI_PASSES: usize = 4;

/// One detected blob.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Detection {
    /// Intensity-weighted centroid, pixels (pixel (0, 0)'s centre is 0.0).
    pub x: f64,
    /// Intensity-weighted centroid, pixels.
    pub y: f64,
    /// Marker pixels in the blob.
    pub area: u32,
    /// Σ weights (intensity above the threshold), a flux-like brightness.
    pub weight: u64,
    /// Brightest pixel value (grey, Y, or HSV value).
    pub peak: u8,
    /// `λ_min / λ_max` of the intensity-weighted second-moment matrix of the blob's pixel
    /// squares (each pixel a unit square, hence the `1/12` added to both variances: a
    /// single pixel is round). 1 = circle; the axis ratio is `1/√roundness`.
    pub roundness: f64,
    /// Bounding box of the blob's pixels.
    pub bbox: Rect,
    /// The blob touches the image border (its centroid may be biased inwards).
    pub touches_border: bool,
    /// ROI mode only: the blob is still cut by a window edge after [`MAX_ROI_PASSES`]
    /// passes, so its figures describe only the part inside the window.
    pub truncated: bool,
}

/// A fixed-capacity list of detections plus what did not make it in.
///
/// Derefs to `[Detection]`, sorted by `y` then `x`.
#[derive(Debug, Clone, Default)]
pub struct Detections {
    items: ArrayVec<Detection, MAX_DETECTIONS>,
    overflow: u32,
    rejected: u32,
}

impl Detections {
    /// Empty.
    pub fn new() -> Self {
        Detections::default()
    }

    /// Empties the list and resets the counters.
    pub fn clear(&mut self) {
        self.items.clear();
        self.overflow = 0;
        self.rejected = 0;
    }

    /// The detections, sorted by `y` then `x`.
    pub fn as_slice(&self) -> &[Detection] {
        &self.items
    }

    /// Blobs that passed the filters but did not fit (capacity or
    /// [`DetectorConfig::max_detections`]). The kept ones are the first to *finish* in scan
    /// order (by their last row, top to bottom, then left to right; ROI windows in turn),
    /// so truncation is deterministic.
    pub fn overflow(&self) -> u32 {
        self.overflow
    }

    /// Whether some accepted blobs were dropped for lack of room.
    pub fn is_truncated(&self) -> bool {
        self.overflow > 0
    }

    /// Components rejected by the area or roundness filter.
    pub fn rejected(&self) -> u32 {
        self.rejected
    }
}

impl std::ops::Deref for Detections {
    type Target = [Detection];
    fn deref(&self) -> &[Detection] {
        &self.items
    }
}

/// The detector: a validated configuration plus reusable scratch.
#[derive(Debug)]
pub struct Detector {
    config: DetectorConfig,
    labeller: Labeller,
    windows: ArrayVec<Rect, MAX_WINDOWS>,
    mask: ArrayVec<Rect, MAX_MASK_RECTS>,
}

impl Detector {
    /// Validates `config` and pre-sizes the scratch for frames up to `max_width` pixels
    /// wide (wider frames work too; the first one grows the scratch once).
    pub fn new(config: DetectorConfig, max_width: u32) -> Result<Self, DetectError> {
        config.validate()?;
        Ok(Detector {
            config,
            labeller: Labeller::with_width(max_width.min(MAX_IMAGE_SIDE)),
            windows: ArrayVec::new(),
            mask: ArrayVec::new(),
        })
    }

    /// Masks `rects` (half-open pixel rectangles; parts outside the frame are ignored):
    /// their pixels are background to every later scan, full-frame and ROI alike, so a
    /// static reflection inside one is never detected. A marker that crosses a mask loses
    /// its masked pixels (its blob shrinks or vanishes there), as in other motion-capture
    /// systems: draw masks only a few pixels larger than the reflection. Replaces the
    /// previous mask; an empty list removes it.
    pub fn set_mask(&mut self, rects: &[Rect]) -> Result<(), DetectError> {
        if rects.len() > MAX_MASK_RECTS {
            return Err(DetectError::TooManyMaskRects {
                count: rects.len(),
                capacity: MAX_MASK_RECTS,
            });
        }
        if let Some((index, r)) = rects.iter().enumerate().find(|(_, r)| r.is_empty()) {
            return Err(DetectError::EmptyMaskRect {
                index,
                x0: r.x0,
                y0: r.y0,
                x1: r.x1,
                y1: r.y1,
            });
        }
        self.mask.clear();
        self.mask.extend(rects.iter().copied());
        Ok(())
    }

    /// The mask ([`Detector::set_mask`]).
    pub fn mask(&self) -> &[Rect] {
        &self.mask
    }

    /// The configuration.
    pub fn config(&self) -> &DetectorConfig {
        &self.config
    }

    /// The windows scanned by the last [`Detector::detect_roi`] call, after merging and
    /// growing.
    pub fn windows(&self) -> &[Rect] {
        &self.windows
    }

    /// Scratch capacities (no-growth test).
    #[cfg(test)]
    pub(crate) fn scratch_capacities(&self) -> [usize; 5] {
        self.labeller.capacities()
    }

    /// Detects blobs in the whole frame, replacing the contents of `out`.
    pub fn detect(
        &mut self,
        image: &ImageView<'_>,
        out: &mut Detections,
    ) -> Result<(), DetectError> {
        self.check(image)?;
        out.clear();
        let full = Rect::full(image.width(), image.height());
        let mut grow = None;
        self.scan(image, full, out, &mut grow);
        sort(out);
        Ok(())
    }

    /// Detects blobs only in windows of half-size `half_size` (a `2·half_size + 1` square)
    /// around the pixels nearest `predictions` (`[x, y]`, pixel-centre coordinates),
    /// replacing the contents of `out`.
    ///
    /// Windows that overlap or touch are merged into their bounding rectangle. A blob cut
    /// by a window edge (not the image border) makes that window grow over it and the
    /// windows are scanned again, up to [`MAX_ROI_PASSES`] scans; so wherever the windows
    /// contain part of a blob, the result equals [`Detector::detect`]'s for that blob.
    /// Predictions outside the image are ignored. When to fall back to a full frame (every
    /// N frames, on loss) is the caller's policy.
    pub fn detect_roi(
        &mut self,
        image: &ImageView<'_>,
        predictions: &[[f64; 2]],
        half_size: u32,
        out: &mut Detections,
    ) -> Result<(), DetectError> {
        self.check(image)?;
        if predictions.len() > MAX_WINDOWS {
            return Err(DetectError::TooManyWindows {
                count: predictions.len(),
                capacity: MAX_WINDOWS,
            });
        }
        let (w, h) = (image.width(), image.height());
        self.windows.clear();
        for (index, &[x, y]) in predictions.iter().enumerate() {
            if !(x.is_finite() && y.is_finite()) {
                return Err(DetectError::InvalidPrediction { index, x, y });
            }
            if let Some(r) = Rect::around(x, y, half_size.min(MAX_IMAGE_SIDE), w, h) {
                self.windows.push(r);
            }
        }
        roi::merge(&mut self.windows);
        for pass in 0..MAX_ROI_PASSES {
            out.clear();
            let last = pass + 1 == MAX_ROI_PASSES;
            let mut grew = false;
            for i in 0..self.windows.len() {
                let win = self.windows[i];
                let mut grow = None;
                self.scan(image, win, out, &mut grow);
                if let (Some(g), false) = (grow, last) {
                    self.windows[i] = win.union(&g);
                    grew = true;
                }
            }
            if !grew {
                break;
            }
            roi::merge(&mut self.windows);
        }
        sort(out);
        Ok(())
    }

    fn check(&self, image: &ImageView<'_>) -> Result<(), DetectError> {
        let format = image.format();
        if !self.config.mode.supports(format) {
            return Err(DetectError::WrongPixelFormat {
                mode: self.config.mode.name(),
                format,
            });
        }
        if image.width() > MAX_IMAGE_SIDE || image.height() > MAX_IMAGE_SIDE {
            return Err(DetectError::ImageTooLarge {
                width: image.width(),
                height: image.height(),
                max: MAX_IMAGE_SIDE,
            });
        }
        Ok(())
    }

    /// Scans `win` with the classifier for this mode and format; `grow` receives the
    /// bounding box (plus one pixel) of blobs cut by an inner edge of `win`.
    fn scan(
        &mut self,
        image: &ImageView<'_>,
        win: Rect,
        out: &mut Detections,
        grow: &mut Option<Rect>,
    ) {
        let cfg = self.config;
        let l = &mut self.labeller;
        let m = &self.mask[..];
        match (cfg.mode, image.format()) {
            (Mode::Bright { threshold }, PixelFormat::Gray8) => {
                scan_with(l, &BrightGray { threshold }, image, win, m, &cfg, out, grow);
            }
            (Mode::Bright { threshold }, PixelFormat::Yuyv) => {
                scan_with(l, &BrightYuyv { threshold }, image, win, m, &cfg, out, grow);
            }
            (Mode::Colour(t), PixelFormat::Rgb24) => {
                scan_with(l, &HsvRgb { range: t.hsv }, image, win, m, &cfg, out, grow);
            }
            (Mode::Colour(t), PixelFormat::Yuyv) => {
                scan_with(l, &YuvYuyv { range: t.yuv }, image, win, m, &cfg, out, grow);
            }
            // Ruled out by `check`.
            _ => {}
        }
    }
}

fn sort(out: &mut Detections) {
    out.items
        .sort_unstable_by(|a, b| a.y.total_cmp(&b.y).then(a.x.total_cmp(&b.x)));
}

#[allow(clippy::too_many_arguments)]
fn scan_with<C: Classify>(
    labeller: &mut Labeller,
    cls: &C,
    image: &ImageView<'_>,
    win: Rect,
    mask: &[Rect],
    cfg: &DetectorConfig,
    out: &mut Detections,
    grow: &mut Option<Rect>,
) {
    let (w, h) = (image.width(), image.height());
    let mut sink = |c: &Component| {
        let cut = (c.x_min == win.x0 && win.x0 > 0)
            || (c.y_min == win.y0 && win.y0 > 0)
            || (c.x_max + 1 == win.x1 && win.x1 < w)
            || (c.y_max + 1 == win.y1 && win.y1 < h);
        if cut {
            // Grow by the visible part's own size on every side, so the visible part
            // roughly triples per pass and few passes reach the whole blob.
            let m = (c.x_max - c.x_min).max(c.y_max - c.y_min) + 1;
            let around = Rect {
                x0: c.x_min.saturating_sub(m),
                y0: c.y_min.saturating_sub(m),
                x1: c.x_max.saturating_add(m + 1).min(w),
                y1: c.y_max.saturating_add(m + 1).min(h),
            };
            *grow = Some(grow.map_or(around, |g| g.union(&around)));
        }
        let d = measure(c, w, h, cut);
        if d.area < cfg.min_area || d.area > cfg.max_area || d.roundness < cfg.min_roundness {
            out.rejected += 1;
        } else if out.items.len() < cfg.max_detections {
            out.items.push(d);
        } else {
            out.overflow += 1;
        }
    };
    labeller.scan(cls, image, win, mask, &mut sink);
}

/// Centroid, roundness and the rest from a component's exact integer moments.
fn measure(c: &Component, width: u32, height: u32, truncated: bool) -> Detection {
    let w = c.w as f64;
    // Central second moments, exact in i128 (n² times the variance), then scaled.
    let (n, sx, sy) = (i128::from(c.w), i128::from(c.wx), i128::from(c.wy));
    let n2 = w * w;
    let pixel_var = 1.0 / 12.0;
    let cxx = (n * i128::from(c.wxx) - sx * sx) as f64 / n2 + pixel_var;
    let cyy = (n * i128::from(c.wyy) - sy * sy) as f64 / n2 + pixel_var;
    let cxy = (n * i128::from(c.wxy) - sx * sy) as f64 / n2;
    let half_tr = 0.5 * (cxx + cyy);
    let disc = (0.25 * (cxx - cyy) * (cxx - cyy) + cxy * cxy).sqrt();
    let (l_max, l_min) = (half_tr + disc, (half_tr - disc).max(0.0));
    Detection {
        x: c.wx as f64 / w,
        y: c.wy as f64 / w,
        area: c.count,
        weight: c.w,
        peak: c.peak,
        roundness: l_min / l_max,
        bbox: Rect {
            x0: c.x_min,
            y0: c.y_min,
            x1: c.x_max + 1,
            y1: c.y_max + 1,
        },
        touches_border: c.x_min == 0
            || c.y_min == 0
            || c.x_max + 1 == width
            || c.y_max + 1 == height,
        truncated,
    }
}

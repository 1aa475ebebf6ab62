//! Detector configuration, its validation, and the detection error type.
//!
//! A [`DetectorConfig`] is validated once, by [`Detector::new`](super::Detector::new);
//! nothing is re-checked inside the per-frame loop except what depends on the frame (its
//! pixel format and size).

use super::MAX_DETECTIONS;
use super::colour::ColourTarget;
use crate::image::PixelFormat;

/// Largest image side the detector accepts, in pixels.
///
/// 16384: the moment sums are exact `u64` integers, and `255 · w · h · max(w, h)²/3`
/// stays below `2⁶⁴` up to this size.
pub const MAX_IMAGE_SIDE: u32 = 16_384;

/// What counts as a marker pixel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Mode {
    /// Bright blobs: a pixel is a marker pixel iff its intensity is **strictly above**
    /// `threshold`; its centroid weight is `intensity − threshold` (so the weight is the
    /// intensity above the threshold, ≥ 1). GRAY8, or the Y channel of YUYV.
    Bright {
        /// Grey level, 1..=254.
        threshold: u8,
    },
    /// Coloured targets: HSV ranges on RGB24, YUV ranges on YUYV (see [`ColourTarget`]).
    Colour(ColourTarget),
}

impl Mode {
    /// Default bright threshold: 100 grey levels, above the background of IR-lit rigs
    /// (typically < 60) and well below saturated retro-reflective markers (≥ 200).
    pub const DEFAULT_THRESHOLD: u8 = 100;

    /// A short name for error messages (`"bright"`, `"colour"`).
    pub fn name(&self) -> &'static str {
        match self {
            Mode::Bright { .. } => "bright",
            Mode::Colour(_) => "colour",
        }
    }

    /// Whether this mode can run on `format`.
    pub fn supports(&self, format: PixelFormat) -> bool {
        match self {
            Mode::Bright { .. } => matches!(format, PixelFormat::Gray8 | PixelFormat::Yuyv),
            Mode::Colour(_) => matches!(format, PixelFormat::Rgb24 | PixelFormat::Yuyv),
        }
    }
}

impl Default for Mode {
    /// Bright blobs above [`Mode::DEFAULT_THRESHOLD`].
    fn default() -> Self {
        Mode::Bright {
            threshold: Mode::DEFAULT_THRESHOLD,
        }
    }
}

/// Detector settings. Build one (or take [`Default`]), then [`Detector::new`] validates it.
///
/// [`Detector::new`]: super::Detector::new
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetectorConfig {
    /// Which pixels are marker pixels. Default: bright above 100.
    pub mode: Mode,
    /// Smallest accepted blob, in pixels (≥ 1). Default 4: isolated noise pixels and
    /// pairs are rejected, a marker of radius ≥ 1.2 px is kept.
    pub min_area: u32,
    /// Largest accepted blob, in pixels. Default 20 000 (a disc of radius ≈ 80 px); larger
    /// blobs are lamps, reflections or an over-exposed frame.
    pub max_area: u32,
    /// Smallest accepted roundness, `λ_min / λ_max` of the blob's second-moment matrix
    /// (1 = circle, → 0 for a line; the axis ratio is `1/√roundness`). Default 0.2: rejects
    /// blobs more than ≈ 2.2 times longer than wide (edges, streaks), keeps markers seen
    /// obliquely or slightly motion-blurred. In 0..=1.
    pub min_roundness: f64,
    /// How many detections a frame may report, 1..=[`MAX_DETECTIONS`]; further accepted
    /// blobs are counted in [`Detections::overflow`](super::Detections::overflow).
    /// Default [`MAX_DETECTIONS`].
    pub max_detections: usize,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        DetectorConfig {
            mode: Mode::default(),
            min_area: 4,
            max_area: 20_000,
            min_roundness: 0.2,
            max_detections: MAX_DETECTIONS,
        }
    }
}

impl DetectorConfig {
    /// Checks every field; the error names the field and its value.
    pub fn validate(&self) -> Result<(), DetectError> {
        match self.mode {
            Mode::Bright { threshold } => {
                if threshold == 0 || threshold == u8::MAX {
                    return Err(DetectError::ThresholdOutOfRange { threshold });
                }
            }
            Mode::Colour(target) => target.validate()?,
        }
        if self.min_area == 0 || self.min_area > self.max_area {
            return Err(DetectError::InvalidAreaRange {
                min_area: self.min_area,
                max_area: self.max_area,
            });
        }
        if !(0.0..=1.0).contains(&self.min_roundness) {
            return Err(DetectError::RoundnessOutOfRange {
                min_roundness: self.min_roundness,
            });
        }
        if self.max_detections == 0 || self.max_detections > MAX_DETECTIONS {
            return Err(DetectError::MaxDetectionsOutOfRange {
                max_detections: self.max_detections,
                capacity: MAX_DETECTIONS,
            });
        }
        Ok(())
    }
}

/// Why a detector could not be built or could not run on a frame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DetectError {
    /// The mode cannot run on this pixel format (bright needs GRAY8/YUYV, colour
    /// RGB24/YUYV).
    #[error("detection mode `{mode}` cannot run on {format:?} images")]
    WrongPixelFormat {
        /// Mode name (`bright`, `colour`).
        mode: &'static str,
        /// The frame's pixel format.
        format: PixelFormat,
    },
    /// Bright threshold 0 (everything is a marker) or 255 (nothing can be).
    #[error("mode.threshold = {threshold} is out of range 1..=254")]
    ThresholdOutOfRange {
        /// Given threshold.
        threshold: u8,
    },
    /// A colour range bound is out of its domain or `min > max`.
    #[error("colour range field `{field}` = {value} is invalid ({reason})")]
    InvalidColourRange {
        /// Field name, e.g. `hsv.hue_min_deg`.
        field: &'static str,
        /// Its value.
        value: u16,
        /// What is wrong.
        reason: &'static str,
    },
    /// `min_area` is 0 or above `max_area`.
    #[error("min_area = {min_area}, max_area = {max_area}: need 1 ≤ min_area ≤ max_area")]
    InvalidAreaRange {
        /// Given minimum.
        min_area: u32,
        /// Given maximum.
        max_area: u32,
    },
    /// `min_roundness` is outside 0..=1 (or NaN).
    #[error("min_roundness = {min_roundness} is out of range 0..=1")]
    RoundnessOutOfRange {
        /// Given value.
        min_roundness: f64,
    },
    /// `max_detections` is 0 or above the fixed capacity.
    #[error("max_detections = {max_detections} is out of range 1..={capacity}")]
    MaxDetectionsOutOfRange {
        /// Given value.
        max_detections: usize,
        /// [`MAX_DETECTIONS`].
        capacity: usize,
    },
    /// The image is larger than [`MAX_IMAGE_SIDE`] on a side.
    #[error("image {width}x{height} exceeds the detector's limit of {max} px per side")]
    ImageTooLarge {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
        /// [`MAX_IMAGE_SIDE`].
        max: u32,
    },
    /// More ROI predictions than [`MAX_WINDOWS`](super::MAX_WINDOWS).
    #[error("{count} ROI predictions exceed the capacity of {capacity} windows")]
    TooManyWindows {
        /// Number of predictions given.
        count: usize,
        /// [`MAX_WINDOWS`](super::MAX_WINDOWS).
        capacity: usize,
    },
    /// More mask rectangles than [`MAX_MASK_RECTS`](super::MAX_MASK_RECTS).
    #[error("{count} mask rectangles exceed the capacity of {capacity}")]
    TooManyMaskRects {
        /// Number given.
        count: usize,
        /// [`MAX_MASK_RECTS`](super::MAX_MASK_RECTS).
        capacity: usize,
    },
    /// A mask rectangle is empty (`x0 ≥ x1` or `y0 ≥ y1`).
    #[error(
        "mask rectangle {index} = [{x0}, {y0}, {x1}, {y1}] is empty (need x0 < x1 and y0 < y1)"
    )]
    EmptyMaskRect {
        /// Index into the rectangles.
        index: usize,
        /// First column.
        x0: u32,
        /// First row.
        y0: u32,
        /// One past the last column.
        x1: u32,
        /// One past the last row.
        y1: u32,
    },
    /// A predicted position is not finite.
    #[error("ROI prediction {index} = ({x}, {y}) is not finite")]
    InvalidPrediction {
        /// Index into the predictions.
        index: usize,
        /// Its x.
        x: f64,
        /// Its y.
        y: f64,
    },
}

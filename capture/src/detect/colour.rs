//! Colour targets: HSV ranges on RGB24, YUV ranges on YUYV, the `red` and `white`
//! presets, and their pixel classifiers.
//!
//! A pixel is a marker pixel iff it lies inside every range. Its centroid weight is its
//! brightness above the range's lower brightness bound, plus one so that every member has
//! weight ≥ 1: `V − val_min + 1` (HSV) or `Y − y_min + 1` (YUV). Anti-aliased edge pixels,
//! which are darker, therefore weigh less — the same intensity weighting as bright mode.

use super::config::DetectError;
use super::threshold::{Classify, max_byte};

/// An HSV box. Hue in degrees 0..=359 (OpenCV's full-range convention, red at 0);
/// saturation `255·(max−min)/max` and value `max(R, G, B)` on 0..=255.
/// `hue_min_deg > hue_max_deg` wraps through 0 (e.g. 330..=30 for red). Achromatic pixels
/// (R = G = B) have hue 0.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HsvRange {
    /// Lowest hue, degrees.
    pub hue_min_deg: u16,
    /// Highest hue, degrees (below `hue_min_deg`: the range wraps through 0).
    pub hue_max_deg: u16,
    /// Lowest saturation.
    pub sat_min: u8,
    /// Highest saturation.
    pub sat_max: u8,
    /// Lowest value (≥ 1: a range containing black would make the background a blob).
    pub val_min: u8,
    /// Highest value.
    pub val_max: u8,
}

/// A YUV box on the bytes of a YUYV frame (whatever range the camera uses; the presets
/// assume BT.601 limited range, as V4L2 webcams deliver).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct YuvRange {
    /// Lowest Y (≥ 1).
    pub y_min: u8,
    /// Highest Y.
    pub y_max: u8,
    /// Lowest U (Cb).
    pub u_min: u8,
    /// Highest U.
    pub u_max: u8,
    /// Lowest V (Cr).
    pub v_min: u8,
    /// Highest V.
    pub v_max: u8,
}

/// A coloured target: its HSV box (used on RGB24) and its YUV box (used on YUYV).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ColourTarget {
    /// Used on RGB24 frames.
    pub hsv: HsvRange,
    /// Used on YUYV frames.
    pub yuv: YuvRange,
}

impl ColourTarget {
    /// Red targets. HSV: hue 330..=30°, saturation ≥ 100, value ≥ 60 (pure red down to a
    /// quarter brightness, and pinkish reds up to 60 % saturation). YUV (BT.601 limited):
    /// Y ≥ 30, U ≤ 120, V ≥ 170 — pure red is (81, 90, 240), half-bright red (49, 109, 184).
    pub const fn red() -> Self {
        ColourTarget {
            hsv: HsvRange {
                hue_min_deg: 330,
                hue_max_deg: 30,
                sat_min: 100,
                sat_max: 255,
                val_min: 60,
                val_max: 255,
            },
            yuv: YuvRange {
                y_min: 30,
                y_max: 255,
                u_min: 0,
                u_max: 120,
                v_min: 170,
                v_max: 255,
            },
        }
    }

    /// White targets. HSV: any hue, saturation ≤ 60, value ≥ 180. YUV: Y ≥ 180, U and V
    /// within ±20 of the neutral 128.
    pub const fn white() -> Self {
        ColourTarget {
            hsv: HsvRange {
                hue_min_deg: 0,
                hue_max_deg: 359,
                sat_min: 0,
                sat_max: 60,
                val_min: 180,
                val_max: 255,
            },
            yuv: YuvRange {
                y_min: 180,
                y_max: 255,
                u_min: 108,
                u_max: 148,
                v_min: 108,
                v_max: 148,
            },
        }
    }

    /// Checks both boxes; the error names the field.
    pub fn validate(&self) -> Result<(), DetectError> {
        let h = &self.hsv;
        for (field, value) in [
            ("hsv.hue_min_deg", h.hue_min_deg),
            ("hsv.hue_max_deg", h.hue_max_deg),
        ] {
            if value > 359 {
                return Err(DetectError::InvalidColourRange {
                    field,
                    value,
                    reason: "hue must be 0..=359 degrees",
                });
            }
        }
        let y = &self.yuv;
        let pairs = [
            ("hsv.sat_min", h.sat_min, h.sat_max),
            ("hsv.val_min", h.val_min, h.val_max),
            ("yuv.y_min", y.y_min, y.y_max),
            ("yuv.u_min", y.u_min, y.u_max),
            ("yuv.v_min", y.v_min, y.v_max),
        ];
        for (field, lo, hi) in pairs {
            if lo > hi {
                return Err(DetectError::InvalidColourRange {
                    field,
                    value: u16::from(lo),
                    reason: "minimum above maximum",
                });
            }
        }
        for (field, lo) in [("hsv.val_min", h.val_min), ("yuv.y_min", y.y_min)] {
            if lo == 0 {
                return Err(DetectError::InvalidColourRange {
                    field,
                    value: 0,
                    reason: "must be ≥ 1 so that black background is never a marker",
                });
            }
        }
        Ok(())
    }
}

/// Hue of an RGB pixel in whole degrees 0..=359 (0 for grey).
#[inline]
pub(super) fn hue_deg(r: u8, g: u8, b: u8) -> u16 {
    let (r, g, b) = (i32::from(r), i32::from(g), i32::from(b));
    let max = r.max(g).max(b);
    let d = max - r.min(g).min(b);
    if d == 0 {
        return 0;
    }
    let h = if max == r {
        60 * (g - b) / d
    } else if max == g {
        120 + 60 * (b - r) / d
    } else {
        240 + 60 * (r - g) / d
    };
    // h is in -60..300 here, so the cast after rem_euclid is lossless.
    h.rem_euclid(360) as u16
}

/// RGB24 against an [`HsvRange`].
#[derive(Debug, Clone, Copy)]
pub(super) struct HsvRgb {
    pub range: HsvRange,
}

impl Classify for HsvRgb {
    const CHUNK: usize = 16;

    #[inline(always)]
    fn pixel(&self, row: &[u8], x: usize) -> (u32, u8) {
        let p = &row[3 * x..3 * x + 3];
        let (r, g, b) = (p[0], p[1], p[2]);
        let h = &self.range;
        let max = r.max(g).max(b);
        if max < h.val_min || max > h.val_max {
            return (0, 0);
        }
        // Saturation test without division: sat = 255·d/max.
        let d = u32::from(max - r.min(g).min(b));
        let m = u32::from(max);
        if 255 * d < u32::from(h.sat_min) * m || 255 * d > u32::from(h.sat_max) * m {
            return (0, 0);
        }
        if !(h.hue_min_deg == 0 && h.hue_max_deg == 359) {
            let hue = hue_deg(r, g, b);
            let inside = if h.hue_min_deg <= h.hue_max_deg {
                (h.hue_min_deg..=h.hue_max_deg).contains(&hue)
            } else {
                hue >= h.hue_min_deg || hue <= h.hue_max_deg
            };
            if !inside {
                return (0, 0);
            }
        }
        (u32::from(max - h.val_min) + 1, max)
    }

    #[inline(always)]
    fn all_background(&self, row: &[u8], x0: usize, x1: usize) -> bool {
        // V = max(R, G, B): if no byte reaches val_min, no pixel does.
        max_byte(&row[3 * x0..3 * x1]) < self.range.val_min
    }
}

/// YUYV against a [`YuvRange`] (U and V shared by each pixel pair).
#[derive(Debug, Clone, Copy)]
pub(super) struct YuvYuyv {
    pub range: YuvRange,
}

impl Classify for YuvYuyv {
    const CHUNK: usize = 16;

    #[inline(always)]
    fn pixel(&self, row: &[u8], x: usize) -> (u32, u8) {
        let q = &row[4 * (x / 2)..4 * (x / 2) + 4];
        let (y, u, v) = (row[2 * x], q[1], q[3]);
        let k = &self.range;
        if (k.y_min..=k.y_max).contains(&y)
            && (k.u_min..=k.u_max).contains(&u)
            && (k.v_min..=k.v_max).contains(&v)
        {
            (u32::from(y - k.y_min) + 1, y)
        } else {
            (0, 0)
        }
    }

    #[inline(always)]
    fn all_background(&self, row: &[u8], x0: usize, x1: usize) -> bool {
        row[2 * x0..2 * x1]
            .chunks_exact(2)
            .fold(0u8, |m, p| m.max(p[0]))
            < self.range.y_min
    }
}

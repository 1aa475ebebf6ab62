//! Pixel classification for bright blobs: which pixels are marker pixels, and their
//! centroid weights.
//!
//! Every classifier answers two questions: the weight of one pixel (0 = background), and
//! — cheaply, over a chunk of pixels — whether no pixel of the chunk can be a marker
//! pixel. The second lets the row scanner skip background at memory speed (the compiler
//! turns the byte maximum into SIMD `max` instructions).

/// How the row scanner asks about pixels. Implementations are monomorphised into the
/// scanner, so the calls inline.
pub(super) trait Classify {
    /// Pixels per chunk handed to [`Classify::all_background`].
    const CHUNK: usize;
    /// `(weight, value)` of pixel `x` of `row`; weight 0 means background. `value` is the
    /// pixel's intensity (grey, Y or HSV value) and feeds the blob's peak.
    fn pixel(&self, row: &[u8], x: usize) -> (u32, u8);
    /// `true` only if no pixel in `x0..x1` can be a marker pixel (may say `false` when
    /// unsure).
    fn all_background(&self, row: &[u8], x0: usize, x1: usize) -> bool;
}

/// Largest byte of `bytes` (0 when empty); written so that it vectorises.
#[inline]
pub(super) fn max_byte(bytes: &[u8]) -> u8 {
    bytes.iter().fold(0u8, |m, &b| m.max(b))
}

/// GRAY8: marker iff `intensity > threshold`, weight `intensity − threshold`.
#[derive(Debug, Clone, Copy)]
pub(super) struct BrightGray {
    /// The threshold (1..=254, validated by the config).
    pub threshold: u8,
}

impl Classify for BrightGray {
    const CHUNK: usize = 32;

    #[inline(always)]
    fn pixel(&self, row: &[u8], x: usize) -> (u32, u8) {
        let v = row[x];
        (u32::from(v.saturating_sub(self.threshold)), v)
    }

    #[inline(always)]
    fn all_background(&self, row: &[u8], x0: usize, x1: usize) -> bool {
        max_byte(&row[x0..x1]) <= self.threshold
    }
}

/// YUYV, luminance only: as [`BrightGray`] on the Y bytes (even bytes of the row).
#[derive(Debug, Clone, Copy)]
pub(super) struct BrightYuyv {
    /// The threshold (1..=254, validated by the config).
    pub threshold: u8,
}

impl Classify for BrightYuyv {
    const CHUNK: usize = 16;

    #[inline(always)]
    fn pixel(&self, row: &[u8], x: usize) -> (u32, u8) {
        let v = row[2 * x];
        (u32::from(v.saturating_sub(self.threshold)), v)
    }

    #[inline(always)]
    fn all_background(&self, row: &[u8], x0: usize, x1: usize) -> bool {
        row[2 * x0..2 * x1]
            .chunks_exact(2)
            .fold(0u8, |m, p| m.max(p[0]))
            <= self.threshold
    }
}

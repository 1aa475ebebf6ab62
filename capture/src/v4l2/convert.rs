//! Pure pixel conversions from what a V4L2 camera sends into the frame Ocellus publishes.
//!
//! Every function reads a validated, stride-aware [`ImageView`] (drivers pad rows:
//! `bytesperline` may exceed `width · bytes_per_pixel`) and writes rows `dst_stride` bytes
//! apart into a caller buffer (the loaned shared-memory sample), so nothing allocates per
//! frame. Bytes of `dst` between the end of a row and the next stride are left as they are.

use crate::image::{ImageError, ImageView, PixelFormat};

/// Why a conversion could not run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConvertError {
    /// The source buffer does not hold the image the format says.
    #[error("source frame: {source}")]
    Source {
        /// What is wrong with it.
        #[source]
        source: ImageError,
    },
    /// The source image has another pixel format than the conversion reads.
    #[error("conversion reads {expected:?} frames, got {got:?}")]
    SourceFormat {
        /// Format the conversion reads.
        expected: PixelFormat,
        /// Format of the given view.
        got: PixelFormat,
    },
    /// The destination stride is shorter than one output row.
    #[error("destination stride {stride} is shorter than a row of {row_bytes} bytes")]
    DestinationStride {
        /// Given stride.
        stride: usize,
        /// Bytes of one output row.
        row_bytes: usize,
    },
    /// The destination buffer is shorter than `stride · (height − 1) + row_bytes`.
    #[error("destination buffer is {len} bytes, the frame needs {needed}")]
    DestinationTooShort {
        /// Buffer length.
        len: usize,
        /// Bytes needed.
        needed: usize,
    },
    /// The JPEG could not be decoded.
    #[error("MJPEG frame: {reason}")]
    Jpeg {
        /// The decoder's message.
        reason: String,
    },
    /// The JPEG's size is not the size the camera was set to.
    #[error("MJPEG frame is {got_width}x{got_height}, the camera was set to {width}x{height}")]
    JpegSize {
        /// Configured width.
        width: u32,
        /// Configured height.
        height: u32,
        /// The JPEG's width.
        got_width: usize,
        /// The JPEG's height.
        got_height: usize,
    },
}

impl From<ImageError> for ConvertError {
    fn from(source: ImageError) -> Self {
        ConvertError::Source { source }
    }
}

/// The value range of a YUV frame (`v4l2_quantization`): which BT.601 matrix turns it into
/// RGB.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum YuvRange {
    /// Y in 16..=235, U and V in 16..=240 (V4L2's default for YUYV).
    #[default]
    Limited,
    /// Y, U, V in 0..=255 (JPEG/JFIF style, what some webcams send).
    Full,
}

/// Checks that `dst` holds `height` rows of `row_bytes`, `dst_stride` apart.
pub fn check_destination(
    dst_len: usize,
    dst_stride: usize,
    row_bytes: usize,
    height: u32,
) -> Result<(), ConvertError> {
    if dst_stride < row_bytes {
        return Err(ConvertError::DestinationStride {
            stride: dst_stride,
            row_bytes,
        });
    }
    let needed = if height == 0 {
        0
    } else {
        dst_stride * (height as usize - 1) + row_bytes
    };
    if dst_len < needed {
        return Err(ConvertError::DestinationTooShort {
            len: dst_len,
            needed,
        });
    }
    Ok(())
}

fn rows_mut(
    dst: &mut [u8],
    dst_stride: usize,
    row_bytes: usize,
) -> impl Iterator<Item = &mut [u8]> {
    dst.chunks_mut(dst_stride).map(move |r| &mut r[..row_bytes])
}

/// Copies an image row by row into `dst` (same pixel format): GREY → GRAY8, RGB3 →
/// RGB24, YUYV passthrough. Strides may differ on both sides.
pub fn copy_rows(
    src: &ImageView<'_>,
    dst: &mut [u8],
    dst_stride: usize,
) -> Result<(), ConvertError> {
    let row_bytes = src.width() as usize * src.format().bytes_per_pixel();
    check_destination(dst.len(), dst_stride, row_bytes, src.height())?;
    for (y, out) in (0..src.height()).zip(rows_mut(dst, dst_stride, row_bytes)) {
        out.copy_from_slice(src.row(y));
    }
    Ok(())
}

fn expect_format(src: &ImageView<'_>, expected: PixelFormat) -> Result<(), ConvertError> {
    if src.format() != expected {
        return Err(ConvertError::SourceFormat {
            expected,
            got: src.format(),
        });
    }
    Ok(())
}

/// YUYV → GRAY8 by taking Y (the luma every YUYV pixel carries at full resolution): what
/// bright-marker detection wants, at the cost of one byte read per pixel.
pub fn yuyv_to_gray8(
    src: &ImageView<'_>,
    dst: &mut [u8],
    dst_stride: usize,
) -> Result<(), ConvertError> {
    expect_format(src, PixelFormat::Yuyv)?;
    let w = src.width() as usize;
    check_destination(dst.len(), dst_stride, w, src.height())?;
    for (y, out) in (0..src.height()).zip(rows_mut(dst, dst_stride, w)) {
        for (o, yuyv) in out.iter_mut().zip(src.row(y).chunks_exact(2)) {
            *o = yuyv[0];
        }
    }
    Ok(())
}

#[inline]
fn clamp_u8(v: i32) -> u8 {
    v.clamp(0, 255) as u8
}

/// One pixel, BT.601, 8.8 fixed point (the integer forms of ITU-R BT.601 and JFIF).
#[inline]
fn yuv_to_rgb(y: u8, u: u8, v: u8, range: YuvRange) -> [u8; 3] {
    let d = i32::from(u) - 128;
    let e = i32::from(v) - 128;
    match range {
        YuvRange::Limited => {
            let c = 298 * (i32::from(y) - 16);
            [
                clamp_u8((c + 409 * e + 128) >> 8),
                clamp_u8((c - 100 * d - 208 * e + 128) >> 8),
                clamp_u8((c + 516 * d + 128) >> 8),
            ]
        }
        YuvRange::Full => {
            let c = 256 * i32::from(y);
            [
                clamp_u8((c + 359 * e + 128) >> 8),
                clamp_u8((c - 88 * d - 183 * e + 128) >> 8),
                clamp_u8((c + 454 * d + 128) >> 8),
            ]
        }
    }
}

/// YUYV → RGB24 (BT.601 in the given range; each pixel pair shares its U and V).
pub fn yuyv_to_rgb24(
    src: &ImageView<'_>,
    dst: &mut [u8],
    dst_stride: usize,
    range: YuvRange,
) -> Result<(), ConvertError> {
    expect_format(src, PixelFormat::Yuyv)?;
    let row_bytes = src.width() as usize * 3;
    check_destination(dst.len(), dst_stride, row_bytes, src.height())?;
    for (y, out) in (0..src.height()).zip(rows_mut(dst, dst_stride, row_bytes)) {
        for (o, q) in out.chunks_exact_mut(6).zip(src.row(y).chunks_exact(4)) {
            o[..3].copy_from_slice(&yuv_to_rgb(q[0], q[1], q[3], range));
            o[3..].copy_from_slice(&yuv_to_rgb(q[2], q[1], q[3], range));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A YUYV view over `data` with rows `stride` bytes apart.
    fn yuyv(data: &[u8], w: u32, h: u32, stride: usize) -> ImageView<'_> {
        ImageView::new(data, w, h, stride, PixelFormat::Yuyv).unwrap()
    }

    #[test]
    fn yuyv_to_gray8_takes_y_with_padded_rows_on_both_sides() {
        // 4×2 pixels, source rows padded to 12 bytes (8 used), destination to 6 (4 used).
        #[rustfmt::skip]
        let src = [
            10, 128, 11, 129, 12, 130, 13, 131, 0xEE, 0xEE, 0xEE, 0xEE,
            20, 128, 21, 129, 22, 130, 23, 131, 0xEE, 0xEE, 0xEE, 0xEE,
        ];
        let mut dst = [0xAAu8; 10];
        yuyv_to_gray8(&yuyv(&src, 4, 2, 12), &mut dst, 6).unwrap();
        assert_eq!(dst, [10, 11, 12, 13, 0xAA, 0xAA, 20, 21, 22, 23]);
    }

    #[test]
    fn yuyv_to_rgb24_hand_computed_limited_range() {
        // Black, white, BT.601 red (Y 81, U 90, V 240) and mid-grey.
        let src = [16, 128, 235, 128, 81, 90, 126, 240];
        let mut dst = [0u8; 12];
        yuyv_to_rgb24(&yuyv(&src, 4, 1, 8), &mut dst, 12, YuvRange::Limited).unwrap();
        assert_eq!(&dst[0..3], &[0, 0, 0]);
        assert_eq!(&dst[3..6], &[255, 255, 255]);
        // (298·65 + 409·112 + 128) >> 8 = 255; G = 2 >> 8 = 0; B < 0 → 0.
        assert_eq!(&dst[6..9], &[255, 0, 0]);
        // Y 126 with the red pixel's chroma: R = (298·110 + 409·112 + 128) >> 8 = 307 → 255,
        // G = (32780 + 3800 − 23296 + 128) >> 8 = 52, B = (32780 − 19608 + 128) >> 8 = 51.
        assert_eq!(&dst[9..12], &[255, 52, 51]);
    }

    #[test]
    fn yuyv_to_rgb24_full_range_keeps_grey_grey() {
        let src = [0, 128, 255, 128, 100, 128, 200, 128];
        let mut dst = [0u8; 12];
        yuyv_to_rgb24(&yuyv(&src, 4, 1, 8), &mut dst, 12, YuvRange::Full).unwrap();
        assert_eq!(dst, [0, 0, 0, 255, 255, 255, 100, 100, 100, 200, 200, 200]);
        let mut lim = [0u8; 12];
        yuyv_to_rgb24(&yuyv(&src, 4, 1, 8), &mut lim, 12, YuvRange::Limited).unwrap();
        // Limited range stretches: Y 100 → (298·84 + 128) >> 8 = 98.
        assert_eq!(&lim[6..9], &[98, 98, 98]);
    }

    #[test]
    fn copy_rows_drops_source_padding_and_keeps_destination_padding() {
        let src = [1, 2, 3, 9, 4, 5, 6, 9];
        let view = ImageView::new(&src, 3, 2, 4, PixelFormat::Gray8).unwrap();
        let mut tight = [0u8; 6];
        copy_rows(&view, &mut tight, 3).unwrap();
        assert_eq!(tight, [1, 2, 3, 4, 5, 6]);
        let mut padded = [7u8; 9];
        copy_rows(&view, &mut padded, 5).unwrap();
        assert_eq!(padded, [1, 2, 3, 7, 7, 4, 5, 6, 7]);

        let rgb = [1, 2, 3, 4, 5, 6, 0, 0];
        let view = ImageView::new(&rgb, 2, 1, 8, PixelFormat::Rgb24).unwrap();
        let mut out = [0u8; 6];
        copy_rows(&view, &mut out, 6).unwrap();
        assert_eq!(out, [1, 2, 3, 4, 5, 6]);
    }

    #[test]
    fn bad_destinations_and_formats_are_errors_not_panics() {
        let src = [0u8; 16];
        let view = yuyv(&src, 4, 2, 8);
        let mut small = [0u8; 7];
        assert_eq!(
            yuyv_to_gray8(&view, &mut small, 4),
            Err(ConvertError::DestinationTooShort { len: 7, needed: 8 })
        );
        let mut dst = [0u8; 64];
        assert_eq!(
            yuyv_to_rgb24(&view, &mut dst, 11, YuvRange::Limited),
            Err(ConvertError::DestinationStride {
                stride: 11,
                row_bytes: 12
            })
        );
        let grey = ImageView::new(&src, 4, 2, 4, PixelFormat::Gray8).unwrap();
        assert!(matches!(
            yuyv_to_gray8(&grey, &mut dst, 4),
            Err(ConvertError::SourceFormat { .. })
        ));
    }
}

//! Borrowed and owned 8-bit images in the pixel formats Ocellus captures.
//!
//! Rows are `stride` bytes apart (`stride ≥ width · bytes_per_pixel`); pixel (0, 0) is the
//! top-left one and its centre is at (0.0, 0.0) in the pixel coordinates used everywhere
//! else (OpenCV convention).

/// Pixel formats on the wire and in detection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum PixelFormat {
    /// One byte per pixel, luminance (IR-style bright markers).
    Gray8 = 1,
    /// Three bytes per pixel, R, G, B.
    Rgb24 = 2,
    /// 4:2:2 packed Y0 U Y1 V, two bytes per pixel (V4L2 `YUYV`).
    Yuyv = 3,
}

impl PixelFormat {
    /// Bytes per pixel (YUYV: 2, averaged over a pixel pair).
    pub const fn bytes_per_pixel(self) -> usize {
        match self {
            PixelFormat::Gray8 => 1,
            PixelFormat::Rgb24 => 3,
            PixelFormat::Yuyv => 2,
        }
    }

    /// From the wire code (`repr(u32)` value).
    pub fn from_code(code: u32) -> Option<Self> {
        match code {
            1 => Some(PixelFormat::Gray8),
            2 => Some(PixelFormat::Rgb24),
            3 => Some(PixelFormat::Yuyv),
            _ => None,
        }
    }
}

/// Why an image buffer does not describe a valid image.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ImageError {
    /// Width or height is zero, or YUYV with an odd width.
    #[error("invalid image size {width}x{height} for {format:?}")]
    InvalidSize {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
        /// Pixel format.
        format: PixelFormat,
    },
    /// The stride is shorter than a row.
    #[error("stride {stride} is shorter than a row of {row_bytes} bytes")]
    StrideTooShort {
        /// Given stride.
        stride: usize,
        /// Bytes needed for one row.
        row_bytes: usize,
    },
    /// The buffer is shorter than `stride · (height − 1) + row_bytes`.
    #[error("buffer of {len} bytes is too short for the image (needs {needed})")]
    BufferTooShort {
        /// Buffer length.
        len: usize,
        /// Bytes needed.
        needed: usize,
    },
}

/// A borrowed image.
#[derive(Debug, Clone, Copy)]
pub struct ImageView<'a> {
    data: &'a [u8],
    width: u32,
    height: u32,
    stride: usize,
    format: PixelFormat,
}

fn check(
    len: usize,
    width: u32,
    height: u32,
    stride: usize,
    format: PixelFormat,
) -> Result<(), ImageError> {
    if width == 0 || height == 0 || (format == PixelFormat::Yuyv && !width.is_multiple_of(2)) {
        return Err(ImageError::InvalidSize {
            width,
            height,
            format,
        });
    }
    let row_bytes = width as usize * format.bytes_per_pixel();
    if stride < row_bytes {
        return Err(ImageError::StrideTooShort { stride, row_bytes });
    }
    let needed = stride * (height as usize - 1) + row_bytes;
    if len < needed {
        return Err(ImageError::BufferTooShort { len, needed });
    }
    Ok(())
}

impl<'a> ImageView<'a> {
    /// Validated view over `data`.
    pub fn new(
        data: &'a [u8],
        width: u32,
        height: u32,
        stride: usize,
        format: PixelFormat,
    ) -> Result<Self, ImageError> {
        check(data.len(), width, height, stride, format)?;
        Ok(ImageView {
            data,
            width,
            height,
            stride,
            format,
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }
    /// Bytes between the starts of consecutive rows.
    pub fn stride(&self) -> usize {
        self.stride
    }
    /// Pixel format.
    pub fn format(&self) -> PixelFormat {
        self.format
    }
    /// The raw bytes.
    pub fn data(&self) -> &'a [u8] {
        self.data
    }
    /// Row `y` (exactly `width · bytes_per_pixel` bytes).
    #[inline]
    pub fn row(&self, y: u32) -> &'a [u8] {
        let start = y as usize * self.stride;
        &self.data[start..start + self.width as usize * self.format.bytes_per_pixel()]
    }
    /// The pixels with tightly packed rows: borrowed when the rows already are, else a
    /// copy without the row padding (for libraries that take no stride).
    pub fn packed(&self) -> std::borrow::Cow<'a, [u8]> {
        let row = self.width as usize * self.format.bytes_per_pixel();
        if self.stride == row {
            std::borrow::Cow::Borrowed(&self.data[..row * self.height as usize])
        } else {
            std::borrow::Cow::Owned(
                (0..self.height)
                    .flat_map(|y| self.row(y).iter().copied())
                    .collect(),
            )
        }
    }
}

/// An owned image with tightly packed rows.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ImageBuf {
    data: Vec<u8>,
    width: u32,
    height: u32,
    format: PixelFormat,
}

impl ImageBuf {
    /// A zero-filled image.
    pub fn new(width: u32, height: u32, format: PixelFormat) -> Result<Self, ImageError> {
        let stride = width as usize * format.bytes_per_pixel();
        let len = stride * height as usize;
        check(len, width, height, stride, format)?;
        Ok(ImageBuf {
            data: vec![0; len],
            width,
            height,
            format,
        })
    }

    /// Wraps tightly packed bytes.
    pub fn from_vec(
        data: Vec<u8>,
        width: u32,
        height: u32,
        format: PixelFormat,
    ) -> Result<Self, ImageError> {
        let stride = width as usize * format.bytes_per_pixel();
        check(data.len(), width, height, stride, format)?;
        if data.len() != stride * height as usize {
            return Err(ImageError::BufferTooShort {
                len: data.len(),
                needed: stride * height as usize,
            });
        }
        Ok(ImageBuf {
            data,
            width,
            height,
            format,
        })
    }

    /// A borrowed view.
    pub fn view(&self) -> ImageView<'_> {
        ImageView {
            data: &self.data,
            width: self.width,
            height: self.height,
            stride: self.width as usize * self.format.bytes_per_pixel(),
            format: self.format,
        }
    }
    /// Width in pixels.
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Height in pixels.
    pub fn height(&self) -> u32 {
        self.height
    }
    /// Pixel format.
    pub fn format(&self) -> PixelFormat {
        self.format
    }
    /// The bytes, rows tightly packed.
    pub fn data(&self) -> &[u8] {
        &self.data
    }
    /// The bytes, mutable.
    pub fn data_mut(&mut self) -> &mut [u8] {
        &mut self.data
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn views_are_validated() {
        let buf = [0u8; 100];
        assert!(ImageView::new(&buf, 10, 10, 10, PixelFormat::Gray8).is_ok());
        assert!(matches!(
            ImageView::new(&buf, 10, 11, 10, PixelFormat::Gray8),
            Err(ImageError::BufferTooShort { .. })
        ));
        assert!(matches!(
            ImageView::new(&buf, 10, 2, 20, PixelFormat::Rgb24),
            Err(ImageError::StrideTooShort { .. })
        ));
        assert!(matches!(
            ImageView::new(&buf, 3, 2, 8, PixelFormat::Yuyv),
            Err(ImageError::InvalidSize { .. })
        ));
        let v = ImageView::new(&buf, 4, 3, 12, PixelFormat::Gray8).unwrap();
        assert_eq!(v.row(2).len(), 4);
    }
}

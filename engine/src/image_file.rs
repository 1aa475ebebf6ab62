//! Image files read by the offline tools (`ocellus detect`, `calibrate intrinsics`):
//! bounded in size, decoded from memory, and refused when cut short.
//!
//! The JPEG decoder fills a truncated scan with grey and reports success, so `detect` on
//! the first third of a photo gave exit 0 and one blob of three. A JPEG is accepted only
//! if its end-of-image marker follows the first scan (inside entropy-coded data a 0xFF is
//! always stuffed or a restart marker, so `FF D9` there can only be the real end). PNG
//! and PNM truncation is already an error of their decoders.

use std::io::Read;
use std::path::{Path, PathBuf};

/// The largest image file read (a 16-bit 100-megapixel PNM is ~200 MB).
pub const MAX_IMAGE_BYTES: u64 = 256 << 20;

/// Why an image file was refused. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum ImageFileError {
    /// It could not be opened or read.
    #[error("{path}: cannot read the image")]
    Read {
        /// The file.
        path: PathBuf,
        /// The system's error.
        #[source]
        source: std::io::Error,
    },
    /// It is larger than [`MAX_IMAGE_BYTES`] (or endless, like a device).
    #[error("{path}: larger than {max} bytes; not an image this tool reads")]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// The limit.
        max: u64,
    },
    /// Not a regular file (a device such as `/dev/zero`, a FIFO, a directory).
    #[error("{path}: not a regular file")]
    NotAFile {
        /// The path.
        path: PathBuf,
    },
    /// A JPEG without its end: cut short (a partial copy or download).
    #[error("{path}: the JPEG is truncated (no end-of-image marker after its image data)")]
    Truncated {
        /// The file.
        path: PathBuf,
    },
    /// The decoder refused it.
    #[error("{path}: cannot decode the image")]
    Decode {
        /// The file.
        path: PathBuf,
        /// The decoder's error.
        #[source]
        source: image::ImageError,
    },
}

/// Reads and decodes `path` (see the module docs).
pub fn read(path: &Path) -> Result<image::DynamicImage, ImageFileError> {
    let read_err = |source| ImageFileError::Read {
        path: path.to_owned(),
        source,
    };
    let file = std::fs::File::open(path).map_err(read_err)?;
    let meta = file.metadata().map_err(read_err)?;
    if !meta.is_file() {
        return Err(ImageFileError::NotAFile {
            path: path.to_owned(),
        });
    }
    if meta.len() > MAX_IMAGE_BYTES {
        return Err(ImageFileError::TooLarge {
            path: path.to_owned(),
            max: MAX_IMAGE_BYTES,
        });
    }
    let mut bytes = Vec::with_capacity(meta.len() as usize);
    file.take(MAX_IMAGE_BYTES + 1)
        .read_to_end(&mut bytes)
        .map_err(read_err)?;
    if bytes.len() as u64 > MAX_IMAGE_BYTES {
        return Err(ImageFileError::TooLarge {
            path: path.to_owned(),
            max: MAX_IMAGE_BYTES,
        });
    }
    if bytes.starts_with(&[0xFF, 0xD8]) && !jpeg_is_complete(&bytes) {
        return Err(ImageFileError::Truncated {
            path: path.to_owned(),
        });
    }
    image::load_from_memory(&bytes).map_err(|source| ImageFileError::Decode {
        path: path.to_owned(),
        source,
    })
}

/// Whether a JPEG's end-of-image marker (`FF D9`) follows its first start-of-scan, found
/// by walking the marker segments (so an EXIF thumbnail's own markers are skipped).
pub fn jpeg_is_complete(bytes: &[u8]) -> bool {
    let mut i = 2; // after SOI
    while i + 4 <= bytes.len() {
        if bytes[i] != 0xFF {
            return false;
        }
        let marker = bytes[i + 1];
        match marker {
            // Fill bytes before a marker.
            0xFF => i += 1,
            // Markers without a length.
            0x01 | 0xD0..=0xD7 => i += 2,
            0xD9 => return false, // EOI before any scan: no image data
            _ => {
                let len = usize::from(u16::from_be_bytes([bytes[i + 2], bytes[i + 3]]));
                if marker == 0xDA {
                    let data = bytes.get(i + 2 + len..).unwrap_or(&[]);
                    return data.windows(2).any(|w| w == [0xFF, 0xD9]);
                }
                i += 2 + len;
            }
        }
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jpeg() -> Vec<u8> {
        let mut img = image::GrayImage::new(320, 240);
        for (x, y, p) in img.enumerate_pixels_mut() {
            *p = image::Luma([((x * 7 + y * 13 + x * y) % 251) as u8]);
        }
        let mut out = std::io::Cursor::new(Vec::new());
        image::DynamicImage::ImageLuma8(img)
            .write_to(&mut out, image::ImageFormat::Jpeg)
            .unwrap();
        out.into_inner()
    }

    #[test]
    fn a_whole_jpeg_reads_and_a_cut_one_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let whole = jpeg();
        assert!(jpeg_is_complete(&whole));
        let path = dir.path().join("view.jpg");
        std::fs::write(&path, &whole).unwrap();
        assert_eq!(read(&path).unwrap().width(), 320);
        for keep in [whole.len() / 3, whole.len() - 2] {
            let cut = dir.path().join("cut.jpg");
            std::fs::write(&cut, &whole[..keep]).unwrap();
            // The decoder alone accepts it: that is the defect this module closes.
            assert!(image::load_from_memory(&whole[..keep]).is_ok());
            let e = read(&cut).unwrap_err();
            assert!(matches!(e, ImageFileError::Truncated { .. }), "{e}");
            assert!(e.to_string().contains("cut.jpg"), "{e}");
        }
        // Trailing bytes after the end are harmless.
        let mut padded = whole.clone();
        padded.extend_from_slice(&[0, 0, 0]);
        assert!(jpeg_is_complete(&padded));
    }

    #[test]
    fn an_endless_file_is_refused_not_read_into_memory() {
        let e = read(Path::new("/dev/zero")).unwrap_err();
        assert!(matches!(e, ImageFileError::NotAFile { .. }), "{e}");
    }
}

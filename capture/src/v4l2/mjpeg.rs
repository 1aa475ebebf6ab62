//! MJPEG frames → GRAY8 or RGB24 with `zune-jpeg` (pure Rust), into the caller's buffer.
//!
//! UVC cameras often leave the Huffman tables out of their frames (the AVI1 MJPEG
//! convention: the decoder is to use the standard tables of JPEG Annex K.3). `zune-jpeg`
//! fills those in when the frame carries the `AVI1` APP0 marker; for frames that carry
//! neither tables nor the marker, [`MjpegDecoder`] inserts the marker into a reused patch
//! buffer first.
//!
//! Allocation: the output goes straight into the destination when its rows are tightly
//! packed, else into a scratch buffer made once; the patch buffer grows to the largest
//! frame once and is then reused. `zune-jpeg` itself keeps no reusable decoder state, so
//! its internal per-image tables and MCU rows are allocated by the decoder on every
//! frame; that is the one per-frame allocation in the V4L2 path, and only for MJPEG.

use zune_core::bytestream::ZCursor;
use zune_core::colorspace::ColorSpace;
use zune_core::options::DecoderOptions;
use zune_jpeg::JpegDecoder;

use super::convert::{ConvertError, check_destination, copy_rows};
use crate::image::{ImageView, PixelFormat};

/// APP0 segment `AVI1\0` (length 7 = 2 length bytes + 5): tells `zune-jpeg` that missing
/// Huffman tables are the standard ones.
const AVI1_APP0: [u8; 9] = [0xFF, 0xE0, 0x00, 0x07, b'A', b'V', b'I', b'1', 0x00];

/// What the segments before the first scan hold.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct JpegHeaderScan {
    /// A DHT (Huffman table) segment was seen.
    pub has_huffman_tables: bool,
    /// An `AVI1` APP0 segment was seen.
    pub has_avi1: bool,
}

/// Walks the marker segments from SOI to the first SOS.
pub fn scan_jpeg_header(jpeg: &[u8]) -> Result<JpegHeaderScan, ConvertError> {
    let bad = |what: &str| ConvertError::Jpeg {
        reason: what.to_string(),
    };
    if jpeg.len() < 4 || jpeg[0] != 0xFF || jpeg[1] != 0xD8 {
        return Err(bad(
            "no SOI marker at the start (not a JPEG, or an empty buffer)",
        ));
    }
    let mut scan = JpegHeaderScan {
        has_huffman_tables: false,
        has_avi1: false,
    };
    let mut i = 2;
    loop {
        if i + 1 >= jpeg.len() {
            return Err(bad("ends before the first scan (SOS)"));
        }
        if jpeg[i] != 0xFF {
            return Err(bad("marker expected between header segments"));
        }
        let marker = jpeg[i + 1];
        if marker == 0xFF {
            // Fill byte before a marker.
            i += 1;
            continue;
        }
        if marker == 0xDA {
            return Ok(scan);
        }
        if marker == 0x01 || (0xD0..=0xD7).contains(&marker) {
            i += 2;
            continue;
        }
        if i + 3 >= jpeg.len() {
            return Err(bad("truncated segment length"));
        }
        let len = usize::from(u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]));
        if len < 2 || i + 2 + len > jpeg.len() {
            return Err(bad("segment runs past the end of the frame"));
        }
        match marker {
            0xC4 => scan.has_huffman_tables = true,
            0xE0 if jpeg[i + 4..i + 2 + len].starts_with(b"AVI1") => scan.has_avi1 = true,
            _ => {}
        }
        i += 2 + len;
    }
}

/// Decodes MJPEG frames of one size into GRAY8 or RGB24, reusing its buffers.
#[derive(Debug)]
pub struct MjpegDecoder {
    width: u32,
    height: u32,
    output: PixelFormat,
    /// Tightly packed decoded frame, for destinations with padded rows.
    scratch: Vec<u8>,
    /// The frame with an `AVI1` marker inserted, for frames without Huffman tables.
    patched: Vec<u8>,
}

impl MjpegDecoder {
    /// A decoder for `width`×`height` frames into `output` (GRAY8 or RGB24);
    /// `max_jpeg_bytes` sizes the patch buffer (the driver's `sizeimage`).
    pub fn new(
        width: u32,
        height: u32,
        output: PixelFormat,
        max_jpeg_bytes: usize,
    ) -> Result<Self, ConvertError> {
        if output == PixelFormat::Yuyv {
            return Err(ConvertError::Jpeg {
                reason: "MJPEG decodes to GRAY8 or RGB24, not YUYV".into(),
            });
        }
        let bytes = width as usize * height as usize * output.bytes_per_pixel();
        Ok(MjpegDecoder {
            width,
            height,
            output,
            scratch: vec![0; bytes],
            patched: Vec::with_capacity(max_jpeg_bytes + AVI1_APP0.len()),
        })
    }

    /// Decodes one frame into `dst` (rows `dst_stride` apart). A JPEG of another size
    /// than the decoder's is an error.
    pub fn decode(
        &mut self,
        jpeg: &[u8],
        dst: &mut [u8],
        dst_stride: usize,
    ) -> Result<(), ConvertError> {
        let row_bytes = self.width as usize * self.output.bytes_per_pixel();
        check_destination(dst.len(), dst_stride, row_bytes, self.height)?;
        let scan = scan_jpeg_header(jpeg)?;
        let input: &[u8] = if scan.has_huffman_tables || scan.has_avi1 {
            jpeg
        } else {
            self.patched.clear();
            self.patched.extend_from_slice(&jpeg[..2]);
            self.patched.extend_from_slice(&AVI1_APP0);
            self.patched.extend_from_slice(&jpeg[2..]);
            &self.patched
        };
        let colour = match self.output {
            PixelFormat::Gray8 => ColorSpace::Luma,
            _ => ColorSpace::RGB,
        };
        let options = DecoderOptions::default()
            .jpeg_set_out_colorspace(colour)
            .set_max_width(self.width as usize)
            .set_max_height(self.height as usize);
        let mut decoder = JpegDecoder::new_with_options(ZCursor::new(input), options);
        let jpeg_err = |e: zune_jpeg::errors::DecodeErrors| ConvertError::Jpeg {
            reason: e.to_string(),
        };
        decoder.decode_headers().map_err(jpeg_err)?;
        let (w, h) = decoder.dimensions().unwrap_or((0, 0));
        if w != self.width as usize || h != self.height as usize {
            return Err(ConvertError::JpegSize {
                width: self.width,
                height: self.height,
                got_width: w,
                got_height: h,
            });
        }
        let frame_bytes = row_bytes * self.height as usize;
        if dst_stride == row_bytes {
            decoder
                .decode_into(&mut dst[..frame_bytes])
                .map_err(jpeg_err)?;
        } else {
            decoder
                .decode_into(&mut self.scratch[..frame_bytes])
                .map_err(jpeg_err)?;
            let view = ImageView::new(
                &self.scratch,
                self.width,
                self.height,
                row_bytes,
                self.output,
            )?;
            copy_rows(&view, dst, dst_stride)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::ExtendedColorType;
    use image::codecs::jpeg::JpegEncoder;

    const W: u32 = 32;
    const H: u32 = 16;

    /// Four flat 16×8 quadrants (flat 8×8 blocks survive JPEG almost exactly).
    fn quadrant_rgb() -> Vec<u8> {
        let colours = [
            [200u8, 30, 30],
            [30, 200, 30],
            [30, 30, 200],
            [220, 220, 220],
        ];
        let mut px = Vec::new();
        for y in 0..H {
            for x in 0..W {
                let q = usize::from(x >= W / 2) + 2 * usize::from(y >= H / 2);
                px.extend_from_slice(&colours[q]);
            }
        }
        px
    }

    fn encode(px: &[u8], colour: ExtendedColorType) -> Vec<u8> {
        let mut out = Vec::new();
        JpegEncoder::new_with_quality(&mut out, 95)
            .encode(px, W, H, colour)
            .unwrap();
        out
    }

    /// The same JPEG without its DHT segments, as many UVC cameras send it.
    fn strip_huffman_tables(jpeg: &[u8]) -> Vec<u8> {
        let mut out = jpeg[..2].to_vec();
        let mut i = 2;
        while jpeg[i + 1] != 0xDA {
            let len = usize::from(u16::from_be_bytes([jpeg[i + 2], jpeg[i + 3]]));
            if jpeg[i + 1] != 0xC4 {
                out.extend_from_slice(&jpeg[i..i + 2 + len]);
            }
            i += 2 + len;
        }
        out.extend_from_slice(&jpeg[i..]);
        out
    }

    fn assert_close(got: &[u8], want: &[u8], tol: u8) {
        assert_eq!(got.len(), want.len());
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!(g.abs_diff(*w) <= tol, "byte {i}: {g} vs {w}");
        }
    }

    /// Means of 32 × 32 blocks, row-major (RGB: per channel).
    fn block_means(px: &[u8], width: usize, height: usize, channels: usize) -> Vec<f64> {
        let mut out = Vec::new();
        for by in 0..height / 32 {
            for bx in 0..width / 32 {
                for ch in 0..channels {
                    let mut sum = 0u64;
                    for y in by * 32..(by + 1) * 32 {
                        for x in bx * 32..(bx + 1) * 32 {
                            sum += u64::from(px[(y * width + x) * channels + ch]);
                        }
                    }
                    out.push(sum as f64 / 1024.0);
                }
            }
        }
        out
    }

    #[test]
    fn real_camera_frames_decode_with_and_without_their_huffman_tables() {
        // Real 640×480 4:2:2 JPEGs from a Nokia N70 and a Nintendo 3DS, with the standard
        // tables UVC cameras assume (tests/data/real-camera-jpeg/README.md), against
        // OpenCV's decode of the same files.
        let dir =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/real-camera-jpeg");
        let reference: toml::Table =
            toml::from_str(&std::fs::read_to_string(dir.join("opencv_block_means.toml")).unwrap())
                .unwrap();
        for name in ["iptc.jpg", "sugarshack_frame0.jpg"] {
            let jpeg = std::fs::read(dir.join(name)).unwrap();
            let stripped = strip_huffman_tables(&jpeg);
            assert!(
                scan_jpeg_header(&jpeg).unwrap().has_huffman_tables,
                "{name}"
            );
            assert!(
                !scan_jpeg_header(&stripped).unwrap().has_huffman_tables,
                "{name}"
            );
            let want = &reference[name];
            for (format, key, channels) in [
                (PixelFormat::Gray8, "gray", 1),
                (PixelFormat::Rgb24, "rgb", 3),
            ] {
                let mut dec = MjpegDecoder::new(640, 480, format, jpeg.len()).unwrap();
                let mut with = vec![0u8; 640 * 480 * channels];
                dec.decode(&jpeg, &mut with, 640 * channels).unwrap();
                let mut without = vec![0u8; 640 * 480 * channels];
                dec.decode(&stripped, &mut without, 640 * channels).unwrap();
                // The tables a camera leaves out are the ones the decoder puts back.
                assert_eq!(with, without, "{name} {key}");
                let got = block_means(&with, 640, 480, channels);
                let want: Vec<f64> = want[key]
                    .as_array()
                    .unwrap()
                    .iter()
                    .map(|v| v.as_float().unwrap())
                    .collect();
                assert_eq!(got.len(), want.len(), "{name} {key}");
                let worst = got
                    .iter()
                    .zip(&want)
                    .map(|(g, w)| (g - w).abs())
                    .fold(0.0, f64::max);
                // Two IDCTs and upsamplers: block means agree to well under a grey level.
                assert!(
                    worst < 1.0,
                    "{name} {key}: a block mean is {worst} off OpenCV's"
                );
            }
        }
    }

    #[test]
    fn decodes_rgb_into_tight_and_padded_destinations() {
        let px = quadrant_rgb();
        let jpeg = encode(&px, ExtendedColorType::Rgb8);
        let mut dec = MjpegDecoder::new(W, H, PixelFormat::Rgb24, jpeg.len()).unwrap();
        let mut tight = vec![0u8; px.len()];
        dec.decode(&jpeg, &mut tight, W as usize * 3).unwrap();
        assert_close(&tight, &px, 12);

        let stride = W as usize * 3 + 5;
        let mut padded = vec![0xABu8; stride * H as usize];
        dec.decode(&jpeg, &mut padded, stride).unwrap();
        for y in 0..H as usize {
            let row = &padded[y * stride..y * stride + W as usize * 3];
            assert_eq!(row, &tight[y * W as usize * 3..(y + 1) * W as usize * 3]);
            assert!(
                padded[y * stride + W as usize * 3..(y + 1) * stride]
                    .iter()
                    .all(|&b| b == 0xAB)
            );
        }
    }

    #[test]
    fn decodes_luma_from_colour_and_grey_jpegs() {
        let grey: Vec<u8> = (0..W * H)
            .map(|i| if (i % W) < W / 2 { 40 } else { 210 })
            .collect();
        let jpeg = encode(&grey, ExtendedColorType::L8);
        let mut dec = MjpegDecoder::new(W, H, PixelFormat::Gray8, 0).unwrap();
        let mut out = vec![0u8; grey.len()];
        dec.decode(&jpeg, &mut out, W as usize).unwrap();
        assert_close(&out, &grey, 6);

        // Colour JPEG → luma: the white quadrant stays near 220, the others are darker.
        let jpeg = encode(&quadrant_rgb(), ExtendedColorType::Rgb8);
        dec.decode(&jpeg, &mut out, W as usize).unwrap();
        let white = out[(H as usize - 2) * W as usize + W as usize - 2];
        let blue = out[(H as usize - 2) * W as usize + 1];
        assert!(white.abs_diff(220) <= 8, "{white}");
        assert!(blue < 80, "{blue}");
    }

    #[test]
    fn frames_without_huffman_tables_decode_with_the_standard_ones() {
        let px = quadrant_rgb();
        let jpeg = encode(&px, ExtendedColorType::Rgb8);
        let bare = strip_huffman_tables(&jpeg);
        let scan = scan_jpeg_header(&bare).unwrap();
        assert!(!scan.has_huffman_tables && !scan.has_avi1);
        assert!(scan_jpeg_header(&jpeg).unwrap().has_huffman_tables);

        let mut dec = MjpegDecoder::new(W, H, PixelFormat::Rgb24, bare.len()).unwrap();
        let mut with_tables = vec![0u8; px.len()];
        let mut without = vec![0u8; px.len()];
        dec.decode(&jpeg, &mut with_tables, W as usize * 3).unwrap();
        dec.decode(&bare, &mut without, W as usize * 3).unwrap();
        assert_eq!(with_tables, without);
    }

    #[test]
    fn wrong_size_garbage_and_truncation_are_errors() {
        let jpeg = encode(&quadrant_rgb(), ExtendedColorType::Rgb8);
        let mut dec = MjpegDecoder::new(W * 2, H, PixelFormat::Rgb24, 0).unwrap();
        let mut out = vec![0u8; (W * 2 * H * 3) as usize];
        assert!(matches!(
            dec.decode(&jpeg, &mut out, (W * 2 * 3) as usize),
            Err(ConvertError::JpegSize {
                got_width: 32,
                got_height: 16,
                ..
            })
        ));
        let mut dec = MjpegDecoder::new(W, H, PixelFormat::Rgb24, 0).unwrap();
        assert!(matches!(
            dec.decode(&[], &mut out, (W * 3) as usize),
            Err(ConvertError::Jpeg { .. })
        ));
        assert!(matches!(
            dec.decode(&[0xFF, 0xD8, 0xFF, 0xC0, 0x00], &mut out, (W * 3) as usize),
            Err(ConvertError::Jpeg { .. })
        ));
        assert!(matches!(
            dec.decode(&jpeg, &mut out[..10], (W * 3) as usize),
            Err(ConvertError::DestinationTooShort { .. })
        ));
        assert!(MjpegDecoder::new(W, H, PixelFormat::Yuyv, 0).is_err());
    }
}

//! Camera pixels → the published frame, written straight into the caller's buffer (the
//! capture process's iceoryx2 loan): one pass, no intermediate image. Deeper monochrome
//! formats keep their high 8 bits (bright markers saturate the top of the range either
//! way); a Bayer mosaic becomes its luminance, each pixel weighing its 3 × 3
//! neighbourhood 1/4 red, 1/2 green, 1/4 blue whatever the phase, centred on it, so a
//! marker's centroid does not move with the mosaic's colour pattern.

use super::config::CameraPixelFormat;

/// Why a frame could not be converted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ConvertError {
    /// The camera sent fewer bytes than the format and size need.
    #[error("{format} frame of {width}×{height} needs {expected} bytes, the camera sent {got}")]
    Short {
        /// The camera's format.
        format: &'static str,
        /// Width, pixels.
        width: u32,
        /// Height, pixels.
        height: u32,
        /// Bytes needed.
        expected: usize,
        /// Bytes received.
        got: usize,
    },
    /// The output buffer cannot hold the frame at the given stride.
    #[error("output buffer of {got} bytes cannot hold {height} rows of {stride} bytes")]
    Output {
        /// Bytes needed per row.
        stride: usize,
        /// Rows.
        height: u32,
        /// Bytes given.
        got: usize,
    },
}

/// Converts one `width × height` frame of `format` from `src` into `out`, rows `stride`
/// bytes apart (GRAY8, or RGB24 for RGB8: see [`CameraPixelFormat::output`]).
pub fn convert(
    format: CameraPixelFormat,
    src: &[u8],
    width: u32,
    height: u32,
    out: &mut [u8],
    stride: usize,
) -> Result<(), ConvertError> {
    let expected = format.frame_bytes(width, height);
    if src.len() < expected {
        return Err(ConvertError::Short {
            format: format.name(),
            width,
            height,
            expected,
            got: src.len(),
        });
    }
    let (w, h) = (width as usize, height as usize);
    let row_out = w * format.output().bytes_per_pixel();
    if stride < row_out || (h > 0 && out.len() < stride * (h - 1) + row_out) {
        return Err(ConvertError::Output {
            stride: stride.max(row_out),
            height,
            got: out.len(),
        });
    }
    match format {
        CameraPixelFormat::Mono8 | CameraPixelFormat::RGB8 => {
            for y in 0..h {
                out[y * stride..y * stride + row_out]
                    .copy_from_slice(&src[y * row_out..(y + 1) * row_out]);
            }
        }
        CameraPixelFormat::Mono10 | CameraPixelFormat::Mono12 | CameraPixelFormat::Mono16 => {
            let shift = match format {
                CameraPixelFormat::Mono10 => 2,
                CameraPixelFormat::Mono12 => 4,
                _ => 8,
            };
            for y in 0..h {
                let row = &src[y * w * 2..(y + 1) * w * 2];
                for (o, px) in out[y * stride..y * stride + w]
                    .iter_mut()
                    .zip(row.chunks_exact(2))
                {
                    let v = u16::from_le_bytes([px[0], px[1]]);
                    *o = (v >> shift).min(255) as u8;
                }
            }
        }
        CameraPixelFormat::Mono10Packed | CameraPixelFormat::Mono12Packed => {
            // Bytes 0 and 2 of each triple are two pixels' high 8 bits.
            for i in 0..w * h {
                let b = src[(i / 2) * 3 + (i % 2) * 2];
                let (y, x) = (i / w, i % w);
                out[y * stride + x] = b;
            }
        }
        CameraPixelFormat::Mono10p | CameraPixelFormat::Mono12p => {
            let bits = format.bits_per_pixel() as usize;
            let shift = bits - 8;
            for i in 0..w * h {
                let bit = i * bits;
                let byte = bit / 8;
                let lo = u32::from(src[byte]);
                let hi = src.get(byte + 1).copied().map_or(0, u32::from);
                let v = ((lo | hi << 8) >> (bit % 8)) & ((1 << bits) - 1);
                let (y, x) = (i / w, i % w);
                out[y * stride + x] = (v >> shift) as u8;
            }
        }
        CameraPixelFormat::BayerRG8
        | CameraPixelFormat::BayerGR8
        | CameraPixelFormat::BayerGB8
        | CameraPixelFormat::BayerBG8 => {
            // The 3 × 3 binomial kernel centred on each pixel weighs its neighbourhood
            // 1/4 red, 1/2 green, 1/4 blue at every phase of the mosaic; edges clamp.
            for y in 0..h {
                let rows = [y.saturating_sub(1), y, (y + 1).min(h - 1)];
                for x in 0..w {
                    let cols = [x.saturating_sub(1), x, (x + 1).min(w - 1)];
                    let mut sum = 0u32;
                    for (ry, wy) in rows.iter().zip([1u32, 2, 1]) {
                        for (cx, wx) in cols.iter().zip([1u32, 2, 1]) {
                            sum += wy * wx * u32::from(src[ry * w + cx]);
                        }
                    }
                    out[y * stride + x] = ((sum + 8) / 16) as u8;
                }
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Packs 16-bit pixel values LSB-first into `bits`-bit fields (PFNC `…p`).
    fn pack_lsb(values: &[u16], bits: usize) -> Vec<u8> {
        let mut out = vec![0u8; (values.len() * bits).div_ceil(8)];
        for (i, &v) in values.iter().enumerate() {
            for b in 0..bits {
                if v >> b & 1 == 1 {
                    let at = i * bits + b;
                    out[at / 8] |= 1 << (at % 8);
                }
            }
        }
        out
    }

    #[test]
    fn deep_monochrome_keeps_the_high_bits() {
        let values: Vec<u16> = (0..12).map(|i| i * 341).collect(); // 0..3751, 12-bit
        let want: Vec<u8> = values.iter().map(|v| (v >> 4) as u8).collect();
        let mut out = vec![0u8; 4 * 3 + 2 * 4];
        // Mono12 in 16-bit words, into rows of stride 6 (padding left alone).
        let words: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
        out.fill(0xEE);
        convert(CameraPixelFormat::Mono12, &words, 4, 3, &mut out, 6).unwrap();
        for y in 0..3 {
            assert_eq!(&out[y * 6..y * 6 + 4], &want[y * 4..y * 4 + 4]);
            if y < 2 {
                assert_eq!(&out[y * 6 + 4..y * 6 + 6], &[0xEE, 0xEE]);
            }
        }
        // Mono12p: the same pixels bit-packed.
        let mut p = vec![0u8; 12];
        convert(
            CameraPixelFormat::Mono12p,
            &pack_lsb(&values, 12),
            4,
            3,
            &mut p,
            4,
        )
        .unwrap();
        assert_eq!(p, want);
        // Mono10p.
        let v10: Vec<u16> = (0..8).map(|i| i * 146).collect();
        let mut p = vec![0u8; 8];
        convert(
            CameraPixelFormat::Mono10p,
            &pack_lsb(&v10, 10),
            8,
            1,
            &mut p,
            8,
        )
        .unwrap();
        assert_eq!(p, v10.iter().map(|v| (v >> 2) as u8).collect::<Vec<_>>());
        // Mono12Packed (GigE Vision): high bytes at 0 and 2 of each triple.
        let mut gv = Vec::new();
        for pair in values.chunks(2) {
            gv.push((pair[0] >> 4) as u8);
            gv.push(((pair[0] & 0xF) | ((pair[1] & 0xF) << 4)) as u8);
            gv.push((pair[1] >> 4) as u8);
        }
        let mut p = vec![0u8; 12];
        convert(CameraPixelFormat::Mono12Packed, &gv, 4, 3, &mut p, 4).unwrap();
        assert_eq!(p, want);
        // Mono16.
        let mut p = vec![0u8; 2];
        convert(
            CameraPixelFormat::Mono16,
            &[0xFF, 0x12, 0x00, 0xFF],
            2,
            1,
            &mut p,
            2,
        )
        .unwrap();
        assert_eq!(p, [0x12, 0xFF]);
    }

    #[test]
    fn a_bayer_spot_stays_where_it_is() {
        // A 3 × 3 bright spot centred on pixel (5, 4) of a 10 × 8 mosaic: its luminance
        // centroid stays at that pixel's centre (5.5, 4.5) for every phase.
        for format in [
            CameraPixelFormat::BayerRG8,
            CameraPixelFormat::BayerGR8,
            CameraPixelFormat::BayerGB8,
            CameraPixelFormat::BayerBG8,
        ] {
            let (w, h) = (10usize, 8usize);
            let mut src = vec![10u8; w * h];
            for y in 3..=5 {
                for x in 4..=6 {
                    src[y * w + x] = 250;
                }
            }
            let mut out = vec![0u8; w * h];
            convert(format, &src, w as u32, h as u32, &mut out, w).unwrap();
            let (mut sx, mut sy, mut s) = (0.0, 0.0, 0.0);
            for y in 0..h {
                for x in 0..w {
                    let v = f64::from(out[y * w + x]) - 10.0;
                    sx += v * (x as f64 + 0.5);
                    sy += v * (y as f64 + 0.5);
                    s += v;
                }
            }
            assert!(
                (sx / s - 5.5).abs() < 1e-9 && (sy / s - 4.5).abs() < 1e-9,
                "{format:?}"
            );
        }
    }

    #[test]
    fn short_frames_and_small_buffers_are_refused() {
        let mut out = vec![0u8; 16];
        let e = convert(CameraPixelFormat::Mono8, &[0; 15], 4, 4, &mut out, 4).unwrap_err();
        assert!(
            matches!(
                e,
                ConvertError::Short {
                    expected: 16,
                    got: 15,
                    ..
                }
            ),
            "{e}"
        );
        let e = convert(CameraPixelFormat::Mono8, &[0; 16], 4, 4, &mut out[..15], 4).unwrap_err();
        assert!(matches!(e, ConvertError::Output { .. }), "{e}");
        let e = convert(CameraPixelFormat::RGB8, &[0; 48], 4, 4, &mut out, 4).unwrap_err();
        assert!(matches!(e, ConvertError::Output { .. }), "{e}");
    }
}

//! The static part of a synthetic frame, computed once per camera: level, gradient,
//! value-noise texture and distractor blobs, quantised to 8 bits.

use nalgebra::Point2;

use super::noise::{SplitMix64, mix64};
use super::settings::{BackgroundSettings, DistractorSettings};

/// A distractor blob baked into the background (ground truth for tests of detection's
/// rejection): an elliptical Gaussian spot added to every channel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Distractor {
    /// Centre, pixels.
    pub centre_px: Point2<f64>,
    /// σ along the major axis, pixels.
    pub sigma_major_px: f64,
    /// σ along the minor axis, pixels.
    pub sigma_minor_px: f64,
    /// Angle of the major axis from the +u axis towards +v, radians.
    pub angle_rad: f64,
    /// Peak added brightness, grey levels.
    pub peak: f64,
}

/// How far out a distractor is drawn, in σ (its value there is e^(−12.5)·peak < 0.001).
const DISTRACTOR_EXTENT_SIGMA: f64 = 5.0;

/// Lattice value in `[−1, 1]` of octave `octave` at `(ix, iy)`.
#[inline]
fn lattice(seed: u64, octave: u64, ix: i64, iy: i64) -> f64 {
    let h =
        mix64(seed ^ mix64((ix as u64).wrapping_mul(0x9E37_79B9) ^ ((iy as u64) << 32) ^ octave));
    (h >> 11) as f64 * (2.0 / (1u64 << 53) as f64) - 1.0
}

/// Smooth value noise in `[−1, 1]` with lattice spacing `cell` pixels.
fn value_noise(seed: u64, octave: u64, x: f64, y: f64, cell: f64) -> f64 {
    let (fx, fy) = (x / cell, y / cell);
    let (ix, iy) = (fx.floor(), fy.floor());
    let (tx, ty) = (fx - ix, fy - iy);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let (ix, iy) = (ix as i64, iy as i64);
    let v00 = lattice(seed, octave, ix, iy);
    let v10 = lattice(seed, octave, ix + 1, iy);
    let v01 = lattice(seed, octave, ix, iy + 1);
    let v11 = lattice(seed, octave, ix + 1, iy + 1);
    let a = v00 + (v10 - v00) * sx;
    let b = v01 + (v11 - v01) * sx;
    a + (b - a) * sy
}

/// Renders the background (tightly packed, `channels` bytes per pixel) and returns the
/// distractors it contains. Runs once per camera; allocation is fine here.
pub(crate) fn render_background(
    width: u32,
    height: u32,
    channels: usize,
    bg: &BackgroundSettings,
    distractors: &DistractorSettings,
    seed: u64,
) -> (Vec<u8>, Vec<Distractor>) {
    let (w, h) = (width as usize, height as usize);
    let mut level = vec![0f32; w * h];
    let cell = f64::from(bg.texture_cell_px);
    let amp = f64::from(bg.texture_amplitude);
    let tex_seed = mix64(seed ^ 0x7E47);
    for (y, row) in level.chunks_exact_mut(w).enumerate() {
        let gy = f64::from(bg.gradient_y) * ((y as f64 + 0.5) / h as f64 - 0.5);
        for (x, v) in row.iter_mut().enumerate() {
            let gx = f64::from(bg.gradient_x) * ((x as f64 + 0.5) / w as f64 - 0.5);
            let tex = if amp > 0.0 {
                // Two octaves normalised so the peak deviation is `amp`.
                amp * (value_noise(tex_seed, 0, x as f64, y as f64, cell)
                    + 0.5 * value_noise(tex_seed, 1, x as f64, y as f64, 0.5 * cell))
                    / 1.5
            } else {
                0.0
            };
            *v = (gx + gy + tex) as f32;
        }
    }

    let mut rng = SplitMix64::new(mix64(seed ^ 0xD157));
    let mut blobs = Vec::with_capacity(distractors.count as usize);
    for _ in 0..distractors.count {
        let sigma_major = rng.uniform(
            f64::from(distractors.sigma_px_min),
            f64::from(distractors.sigma_px_max).max(f64::from(distractors.sigma_px_min) + 1e-9),
        );
        let aspect = rng.uniform(1.0, f64::from(distractors.max_aspect) + 1e-9);
        let d = Distractor {
            centre_px: Point2::new(
                rng.uniform(0.0, w as f64 - 1.0),
                rng.uniform(0.0, h as f64 - 1.0),
            ),
            sigma_major_px: sigma_major,
            sigma_minor_px: sigma_major / aspect,
            angle_rad: rng.uniform(0.0, std::f64::consts::PI),
            peak: f64::from(distractors.peak),
        };
        add_distractor(&mut level, w, h, &d);
        blobs.push(d);
    }

    let base = bg.colour.channels();
    let base = if channels == 1 {
        [bg.colour.luma(); 3]
    } else {
        base
    };
    let mut out = vec![0u8; w * h * channels];
    for (px, &l) in out.chunks_exact_mut(channels).zip(&level) {
        for (o, &b) in px.iter_mut().zip(&base) {
            *o = (b + l).round().clamp(0.0, 255.0) as u8;
        }
    }
    (out, blobs)
}

fn add_distractor(level: &mut [f32], w: usize, h: usize, d: &Distractor) {
    let ext = DISTRACTOR_EXTENT_SIGMA * d.sigma_major_px;
    let x0 = (d.centre_px.x - ext).floor().max(0.0) as usize;
    let x1 = ((d.centre_px.x + ext).ceil() as usize).min(w - 1);
    let y0 = (d.centre_px.y - ext).floor().max(0.0) as usize;
    let y1 = ((d.centre_px.y + ext).ceil() as usize).min(h - 1);
    let (s, c) = d.angle_rad.sin_cos();
    let (ia, ib) = (
        1.0 / (d.sigma_major_px * d.sigma_major_px),
        1.0 / (d.sigma_minor_px * d.sigma_minor_px),
    );
    for y in y0..=y1 {
        for x in x0..=x1 {
            let (dx, dy) = (x as f64 - d.centre_px.x, y as f64 - d.centre_px.y);
            let (a, b) = (c * dx + s * dy, -s * dx + c * dy);
            let q = a * a * ia + b * b * ib;
            level[y * w + x] += (d.peak * (-0.5 * q).exp()) as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn value_noise_is_continuous_and_bounded() {
        let mut prev = value_noise(7, 0, 0.0, 3.3, 10.0);
        for i in 1..1000 {
            let v = value_noise(7, 0, i as f64 * 0.05, 3.3, 10.0);
            assert!((-1.0..=1.0).contains(&v));
            assert!((v - prev).abs() < 0.05, "jump at {i}: {prev} → {v}");
            prev = v;
        }
    }

    #[test]
    fn flat_settings_give_a_flat_background() {
        let bg = BackgroundSettings {
            gradient_x: 0.0,
            gradient_y: 0.0,
            texture_amplitude: 0.0,
            ..BackgroundSettings::default()
        };
        let none = DistractorSettings {
            count: 0,
            ..DistractorSettings::default()
        };
        let (img, d) = render_background(16, 8, 3, &bg, &none, 1);
        assert!(d.is_empty());
        assert!(img.iter().all(|&v| v == 30));
    }
}

//! Exact anti-aliasing of a disc: the pixel response and its closed form.
//!
//! **Pixel response.** Pixel `(i, j)` (centre at integers, OpenCV convention) records the
//! scene weighted by the separable tent `T(x − i) · T(y − j)`, `T(s) = max(0, 1 − |s|)`:
//! the sensor's box aperture (100 % fill factor) convolved with a one-pixel box of optical
//! blur (lens PSF / optical low-pass filter). The tent is chosen because it *reproduces
//! linear functions*, `Σᵢ i · T(x − i) = x` and `Σᵢ T(x − i) = 1` for every `x`, so for any
//! shape the discrete intensity-weighted centroid `Σ i · vᵢ / Σ vᵢ` equals the shape's true
//! area centroid exactly (as long as the image contains every pixel the shape reaches). A
//! plain box aperture only reproduces constants and leaves a phase-dependent centroid
//! error of ≈ 0.01 px at 1.5 px radius. The weights integrate to 1, so a pixel wholly
//! inside a disc has coverage 1.
//!
//! **Closed form.** The tent is linear on each of the four unit cells around a pixel
//! centre, so a pixel's coverage is a combination of the moments `∫∫ (1, x, y, xy)` of the
//! disc ∩ each cell, which have closed forms via the primitive of the circle segment.

/// Moments `∫∫ (1, x, y, x·y) dx dy` of a region, coordinates relative to the disc centre.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct Moments {
    m00: f64,
    m10: f64,
    m01: f64,
    m11: f64,
}

impl Moments {
    #[inline]
    fn sub(self, o: Moments) -> Moments {
        Moments {
            m00: self.m00 - o.m00,
            m10: self.m10 - o.m10,
            m01: self.m01 - o.m01,
            m11: self.m11 - o.m11,
        }
    }
    #[inline]
    fn add(self, o: Moments) -> Moments {
        Moments {
            m00: self.m00 + o.m00,
            m10: self.m10 + o.m10,
            m01: self.m01 + o.m01,
            m11: self.m11 + o.m11,
        }
    }
    /// The moments of the region mirrored in `y ↦ −y`.
    #[inline]
    fn mirror_y(self) -> Moments {
        Moments {
            m01: -self.m01,
            m11: -self.m11,
            ..self
        }
    }
}

/// Primitives in `x` of the moments of the disc part above the line `y = h` (`h ≥ 0`),
/// valid for `|x| ≤ √(r² − h²)`.
#[inline]
fn above_primitive(x: f64, h: f64, r: f64) -> Moments {
    let r2 = r * r;
    let s = (r2 - x * x).max(0.0).sqrt();
    let x2 = x * x;
    let c = r2 - h * h;
    Moments {
        m00: 0.5 * (x * s + r2 * (x / r).clamp(-1.0, 1.0).asin()) - h * x,
        m10: -s * s * s / 3.0 - 0.5 * h * x2,
        m01: 0.5 * (c * x - x2 * x / 3.0),
        m11: 0.5 * (0.5 * c * x2 - 0.25 * x2 * x2),
    }
}

/// Moments of the disc (centre at the origin, radius `r`) ∩ `{x0 ≤ x ≤ x1, y ≥ h}`,
/// `h ≥ 0`, `x0 ≤ x1`.
#[inline]
fn above(x0: f64, x1: f64, h: f64, r: f64) -> Moments {
    if h >= r {
        return Moments::default();
    }
    let s = (r * r - h * h).sqrt();
    let a = x0.clamp(-s, s);
    let b = x1.clamp(-s, s);
    above_primitive(b, h, r).sub(above_primitive(a, h, r))
}

/// Moments of the disc (centre at the origin, radius `r > 0`) ∩ the rectangle
/// `[x0, x1] × [y0, y1]` (`x0 ≤ x1`, `y0 ≤ y1`).
pub(crate) fn disc_rect_moments(x0: f64, x1: f64, y0: f64, y1: f64, r: f64) -> Moments {
    let (xn, yn) = (x0.max(0.0).max(-x1), y0.max(0.0).max(-y1));
    if xn * xn + yn * yn >= r * r {
        return Moments::default();
    }
    let (xf, yf) = (x0.abs().max(x1.abs()), y0.abs().max(y1.abs()));
    if xf * xf + yf * yf <= r * r {
        // Wholly inside: moments of the rectangle.
        let (dx, dy) = (x1 - x0, y1 - y0);
        let (sx, sy) = (0.5 * (x1 * x1 - x0 * x0), 0.5 * (y1 * y1 - y0 * y0));
        return Moments {
            m00: dx * dy,
            m10: sx * dy,
            m01: dx * sy,
            m11: sx * sy,
        };
    }
    if y0 >= 0.0 {
        above(x0, x1, y0, r).sub(above(x0, x1, y1, r))
    } else if y1 <= 0.0 {
        above(x0, x1, -y1, r).sub(above(x0, x1, -y0, r)).mirror_y()
    } else {
        let half = above(x0, x1, 0.0, r);
        let upper = half.sub(above(x0, x1, y1, r));
        let lower = half.sub(above(x0, x1, -y0, r)).mirror_y();
        upper.add(lower)
    }
}

/// Exact area of the disc (centre at the origin, radius `r > 0`) ∩ the rectangle
/// `[x0, x1] × [y0, y1]` (`x0 ≤ x1`, `y0 ≤ y1`).
pub fn disc_rect_area(x0: f64, x1: f64, y0: f64, y1: f64, r: f64) -> f64 {
    disc_rect_moments(x0, x1, y0, y1, r).m00.max(0.0)
}

/// Coverage of pixel `(px, py)` (integer pixel centre) by the disc of radius `r` centred at
/// `(cx, cy)`: `∫∫_disc T(x − px) T(y − py)`, in `[0, 1]` (see the module docs).
#[inline]
pub fn pixel_coverage(cx: f64, cy: f64, r: f64, px: f64, py: f64) -> f64 {
    // Offsets of the pixel centre from the disc centre.
    let a = px - cx;
    let b = py - cy;
    let (dx, dy) = (a.abs(), b.abs());
    let near_x = (dx - 1.0).max(0.0);
    let near_y = (dy - 1.0).max(0.0);
    let r2 = r * r;
    if near_x * near_x + near_y * near_y >= r2 {
        return 0.0;
    }
    let far_x = dx + 1.0;
    let far_y = dy + 1.0;
    if far_x * far_x + far_y * far_y <= r2 {
        return 1.0;
    }
    // Left cell X ∈ [a − 1, a]: weight 1 − a + X; right cell X ∈ [a, a + 1]: 1 + a − X.
    let mut sum = 0.0;
    for (x0, ax, sx) in [(a - 1.0, 1.0 - a, 1.0), (a, 1.0 + a, -1.0)] {
        for (y0, ay, sy) in [(b - 1.0, 1.0 - b, 1.0), (b, 1.0 + b, -1.0)] {
            let m = disc_rect_moments(x0, x0 + 1.0, y0, y0 + 1.0, r);
            sum += ax * ay * m.m00 + ay * sx * m.m10 + ax * sy * m.m01 + sx * sy * m.m11;
        }
    }
    sum.clamp(0.0, 1.0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn whole_disc_quarter_and_half() {
        let r = 1.7;
        assert!((disc_rect_area(-5.0, 5.0, -5.0, 5.0, r) - PI * r * r).abs() < 1e-12);
        assert!((disc_rect_area(0.0, 5.0, 0.0, 5.0, r) - PI * r * r / 4.0).abs() < 1e-12);
        assert!((disc_rect_area(-5.0, 5.0, -5.0, 0.0, r) - PI * r * r / 2.0).abs() < 1e-12);
        assert!((disc_rect_area(-5.0, 0.0, -5.0, 5.0, r) - PI * r * r / 2.0).abs() < 1e-12);
        assert_eq!(disc_rect_area(2.0, 3.0, 0.0, 1.0, r), 0.0);
    }

    #[test]
    fn hand_computed_segment_and_half_disc_centroid() {
        // Unit disc above y = 0.5: segment area r²·acos(h/r) − h·√(r² − h²).
        let h: f64 = 0.5;
        let want = h.acos() - h * (1.0 - h * h).sqrt();
        assert!((disc_rect_area(-2.0, 2.0, 0.5, 2.0, 1.0) - want).abs() < 1e-12);
        // Upper half disc: centroid y = 4r/(3π), x = 0.
        let m = disc_rect_moments(-2.0, 2.0, 0.0, 2.0, 1.0);
        assert!((m.m01 / m.m00 - 4.0 / (3.0 * PI)).abs() < 1e-12);
        assert!(m.m10.abs() < 1e-12);
        // Quarter disc x, y ≥ 0: ∫∫ xy = r⁴/8.
        let q = disc_rect_moments(0.0, 3.0, 0.0, 3.0, 1.0);
        assert!((q.m11 - 0.125).abs() < 1e-12);
        let q = disc_rect_moments(-3.0, 0.0, -3.0, 0.0, 1.0);
        assert!((q.m11 - 0.125).abs() < 1e-12 && (q.m10 + 1.0 / 3.0).abs() < 1e-12);
    }

    #[test]
    fn coverages_sum_to_the_area_and_have_the_exact_centroid() {
        let (cx, cy, r) = (10.37, 7.81, 1.3);
        let (mut s, mut sx, mut sy) = (0.0, 0.0, 0.0);
        for j in 0..20 {
            for i in 0..25 {
                let c = pixel_coverage(cx, cy, r, i as f64, j as f64);
                assert!((0.0..=1.0).contains(&c));
                s += c;
                sx += c * i as f64;
                sy += c * j as f64;
            }
        }
        assert!((s - PI * r * r).abs() < 1e-9, "{s}");
        assert!((sx / s - cx).abs() < 1e-9 && (sy / s - cy).abs() < 1e-9);
    }

    #[test]
    fn coverage_matches_supersampling_of_the_tent() {
        let (cx, cy, r) = (0.23, -0.41, 0.9);
        let n = 400;
        for (px, py) in [
            (0.0, 0.0),
            (1.0, 0.0),
            (0.0, -1.0),
            (1.0, -1.0),
            (-1.0, 0.0),
        ] {
            let mut sum = 0.0;
            for a in 0..n {
                for b in 0..n {
                    let x = px - 1.0 + 2.0 * (a as f64 + 0.5) / n as f64;
                    let y = py - 1.0 + 2.0 * (b as f64 + 0.5) / n as f64;
                    if (x - cx).powi(2) + (y - cy).powi(2) <= r * r {
                        sum += (1.0 - (x - px).abs()) * (1.0 - (y - py).abs());
                    }
                }
            }
            let ss = sum * 4.0 / (n * n) as f64;
            let exact = pixel_coverage(cx, cy, r, px, py);
            assert!((ss - exact).abs() < 2e-3, "({px},{py}): {ss} vs {exact}");
        }
    }
}

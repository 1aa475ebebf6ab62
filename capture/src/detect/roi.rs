//! Regions of interest: windows around predicted marker positions, merged so that no two
//! overlap or touch.

use arrayvec::ArrayVec;

/// A half-open pixel rectangle `x0..x1 × y0..y1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Rect {
    /// First column.
    pub x0: u32,
    /// First row.
    pub y0: u32,
    /// One past the last column.
    pub x1: u32,
    /// One past the last row.
    pub y1: u32,
}

impl Rect {
    /// The whole `width × height` image.
    pub const fn full(width: u32, height: u32) -> Self {
        Rect {
            x0: 0,
            y0: 0,
            x1: width,
            y1: height,
        }
    }

    /// The square of half-size `half` around the pixel nearest `(x, y)` (pixel-centre
    /// coordinates), clipped to a `width × height` image; `None` if nothing is left. `x`
    /// and `y` must be finite.
    pub fn around(x: f64, y: f64, half: u32, width: u32, height: u32) -> Option<Self> {
        let h = f64::from(half);
        // Clamping in f64 first makes the casts lossless and saturating.
        let lo = |c: f64, n: u32| (c.round() - h).clamp(0.0, f64::from(n)) as u32;
        let hi = |c: f64, n: u32| (c.round() + h + 1.0).clamp(0.0, f64::from(n)) as u32;
        let r = Rect {
            x0: lo(x, width),
            y0: lo(y, height),
            x1: hi(x, width),
            y1: hi(y, height),
        };
        (!r.is_empty()).then_some(r)
    }

    /// No pixel inside.
    pub const fn is_empty(&self) -> bool {
        self.x0 >= self.x1 || self.y0 >= self.y1
    }

    /// Pixels inside.
    pub const fn area(&self) -> u64 {
        if self.is_empty() {
            0
        } else {
            (self.x1 - self.x0) as u64 * (self.y1 - self.y0) as u64
        }
    }

    /// Overlapping or sharing an edge or corner.
    pub const fn meets(&self, o: &Rect) -> bool {
        self.x0 <= o.x1 && o.x0 <= self.x1 && self.y0 <= o.y1 && o.y0 <= self.y1
    }

    /// The bounding rectangle of both.
    pub fn union(&self, o: &Rect) -> Rect {
        Rect {
            x0: self.x0.min(o.x0),
            y0: self.y0.min(o.y0),
            x1: self.x1.max(o.x1),
            y1: self.y1.max(o.y1),
        }
    }
}

/// Replaces windows that meet by their bounding rectangle until no two meet (the result
/// covers every pixel the input covered).
pub(super) fn merge<const N: usize>(windows: &mut ArrayVec<Rect, N>) {
    loop {
        let mut merged = false;
        let mut i = 0;
        while i < windows.len() {
            let mut j = i + 1;
            while j < windows.len() {
                if windows[i].meets(&windows[j]) {
                    windows[i] = windows[i].union(&windows[j]);
                    windows.swap_remove(j);
                    merged = true;
                } else {
                    j += 1;
                }
            }
            i += 1;
        }
        if !merged {
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_are_clipped_and_merged() {
        // Pixel nearest (1.4, 1.6) is (1, 2); half 2 → x −1..=3, y 0..=4, clipped.
        let a = Rect::around(1.4, 1.6, 2, 10, 10).unwrap();
        assert_eq!(
            a,
            Rect {
                x0: 0,
                y0: 0,
                x1: 4,
                y1: 5
            }
        );
        assert_eq!(Rect::around(-10.0, 3.0, 2, 10, 10), None);
        assert_eq!(Rect::around(9.0, 9.0, 1, 10, 10).unwrap().area(), 4);

        let mut w: ArrayVec<Rect, 8> = ArrayVec::new();
        w.push(Rect {
            x0: 0,
            y0: 0,
            x1: 4,
            y1: 4,
        });
        w.push(Rect {
            x0: 20,
            y0: 20,
            x1: 24,
            y1: 24,
        });
        w.push(Rect {
            x0: 4,
            y0: 4,
            x1: 8,
            y1: 8,
        }); // touches the first at a corner
        w.push(Rect {
            x0: 7,
            y0: 7,
            x1: 21,
            y1: 21,
        }); // bridges to the second via the union
        merge(&mut w);
        assert_eq!(w.len(), 1, "{w:?}");
        assert_eq!(
            w[0],
            Rect {
                x0: 0,
                y0: 0,
                x1: 24,
                y1: 24
            }
        );

        let mut w: ArrayVec<Rect, 8> = ArrayVec::new();
        w.push(Rect {
            x0: 0,
            y0: 0,
            x1: 4,
            y1: 4,
        });
        w.push(Rect {
            x0: 5,
            y0: 0,
            x1: 9,
            y1: 4,
        });
        merge(&mut w);
        assert_eq!(w.len(), 2);
    }
}

//! A per-camera bucket grid of detections in raw pixels, for "which detections lie within
//! `r` px of this projection" without scanning the whole list.
//!
//! Counting sort into square cells: `start[cell]..start[cell + 1]` indexes `idx`. Points
//! outside the image go into the nearest edge cell (clamping is monotone, so a query's
//! clamped cell range still covers them). Built once per frame in O(n + cells); a query
//! visits the cells its disc touches and tests the exact distance.

use nalgebra::Point2;

/// Cell side, pixels.
pub(super) const CELL_PX: f64 = 16.0;

#[derive(Debug, Clone, Default)]
pub(super) struct PixelGrid {
    cols: usize,
    rows: usize,
    /// Per cell, the start of its run in `idx` (`cols·rows + 1` entries).
    start: Vec<u32>,
    /// Detection indices, by cell.
    idx: Vec<u16>,
}

impl PixelGrid {
    /// A grid for a `width × height` image.
    pub(super) fn new(width: u32, height: u32) -> Self {
        let cols = ((f64::from(width) / CELL_PX).ceil() as usize).max(1);
        let rows = ((f64::from(height) / CELL_PX).ceil() as usize).max(1);
        PixelGrid {
            cols,
            rows,
            start: vec![0; cols * rows + 1],
            idx: Vec::new(),
        }
    }

    /// Room for `n` detections.
    pub(super) fn reserve(&mut self, n: usize) {
        self.idx.reserve(n.saturating_sub(self.idx.len()));
    }

    fn col(&self, x: f64) -> usize {
        let c = ((x + 0.5) / CELL_PX).floor();
        // NaN and −∞ go to 0, +∞ to the last column.
        (c.max(0.0) as usize).min(self.cols - 1)
    }

    fn row(&self, y: f64) -> usize {
        let r = ((y + 0.5) / CELL_PX).floor();
        (r.max(0.0) as usize).min(self.rows - 1)
    }

    /// Indexes `points[k]` for every `k` with `include(k)`.
    pub(super) fn build(&mut self, points: &[Point2<f64>], include: impl Fn(usize) -> bool) {
        self.start.iter_mut().for_each(|s| *s = 0);
        for (k, p) in points.iter().enumerate() {
            if include(k) {
                let cell = self.row(p.y) * self.cols + self.col(p.x);
                self.start[cell + 1] += 1;
            }
        }
        for c in 0..self.cols * self.rows {
            self.start[c + 1] += self.start[c];
        }
        let total = self.start[self.cols * self.rows] as usize;
        self.idx.clear();
        self.idx.resize(total, 0);
        // Fill by running each cell's cursor from its start; `start` is restored after.
        for (k, p) in points.iter().enumerate() {
            if include(k) {
                let cell = self.row(p.y) * self.cols + self.col(p.x);
                let at = self.start[cell] as usize;
                self.idx[at] = k as u16;
                self.start[cell] += 1;
            }
        }
        // Each cell's cursor now sits at its end, the next cell's start: shift back.
        for c in (1..=self.cols * self.rows).rev() {
            self.start[c] = self.start[c - 1];
        }
        self.start[0] = 0;
    }

    /// Calls `f(k, distance)` for every indexed point within `r` of `q`.
    #[inline]
    pub(super) fn for_each_within(
        &self,
        points: &[Point2<f64>],
        q: Point2<f64>,
        r: f64,
        mut f: impl FnMut(usize, f64),
    ) {
        let (c0, c1) = (self.col(q.x - r), self.col(q.x + r));
        let (r0, r1) = (self.row(q.y - r), self.row(q.y + r));
        for row in r0..=r1 {
            let base = row * self.cols;
            let (s, e) = (
                self.start[base + c0] as usize,
                self.start[base + c1 + 1] as usize,
            );
            for &k in &self.idx[s..e] {
                let d = (points[k as usize] - q).norm();
                if d <= r {
                    f(k as usize, d);
                }
            }
        }
    }

    /// The nearest indexed point within `r` of `q` (ties: the highest index, as a scan
    /// that keeps the last of equals would).
    #[inline]
    pub(super) fn nearest(&self, points: &[Point2<f64>], q: Point2<f64>, r: f64) -> Option<usize> {
        let mut best: Option<(f64, usize)> = None;
        self.for_each_within(points, q, r, |k, d| {
            if best.is_none_or(|(bd, bk)| d < bd || (d == bd && k > bk)) {
                best = Some((d, k));
            }
        });
        best.map(|b| b.1)
    }

    /// Whether any indexed point lies within `r` of `q`.
    #[inline]
    pub(super) fn any_within(&self, points: &[Point2<f64>], q: Point2<f64>, r: f64) -> bool {
        let mut any = false;
        self.for_each_within(points, q, r, |_, _| any = true);
        any
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// Every query (inside, on cell edges, outside the image) gives the brute-force
        /// answer.
        #[test]
        fn queries_match_brute_force(
            pts in proptest::collection::vec((-40.0f64..680.0, -40.0f64..520.0), 0..120),
            q in (-60.0f64..700.0, -60.0f64..540.0),
            r in 0.0f64..40.0,
            skip in 0usize..5,
        ) {
            let points: Vec<Point2<f64>> = pts.iter().map(|&(x, y)| Point2::new(x, y)).collect();
            // Snap some coordinates onto cell edges.
            let points: Vec<Point2<f64>> = points
                .iter()
                .enumerate()
                .map(|(k, p)| if k % 7 == 0 { Point2::new((p.x / 16.0).round() * 16.0 - 0.5, p.y) } else { *p })
                .collect();
            let include = |k: usize| skip == 0 || !k.is_multiple_of(skip);
            let mut g = PixelGrid::new(640, 480);
            g.build(&points, include);
            let q = Point2::new(q.0, q.1);
            let mut got = Vec::new();
            g.for_each_within(&points, q, r, |k, _| got.push(k));
            got.sort_unstable();
            let want: Vec<usize> = (0..points.len())
                .filter(|&k| include(k) && (points[k] - q).norm() <= r)
                .collect();
            prop_assert_eq!(&got, &want);
            let brute_nearest = want
                .iter()
                .copied()
                .fold(None::<(f64, usize)>, |b, k| {
                    let d = (points[k] - q).norm();
                    match b {
                        Some((bd, _)) if d > bd => b,
                        _ => Some((d, k)),
                    }
                })
                .map(|b| b.1);
            prop_assert_eq!(g.nearest(&points, q, r), brute_nearest);
            prop_assert_eq!(g.any_within(&points, q, r), !want.is_empty());
        }
    }
}

//! Image coverage of calibration detections on a coarse grid (the binary prints it as
//! ASCII) so the user sees which parts of each image still lack samples (distortion and the
//! pose are only constrained where something was seen).

use nalgebra::Point2;
use serde::Serialize;

/// Default grid: 4×4 cells, like the intrinsic report's coverage.
pub const DEFAULT_GRID: (u32, u32) = (4, 4);

/// Detections counted per grid cell of one image.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct CoverageGrid {
    size: (u32, u32),
    grid: (u32, u32),
    counts: Vec<usize>,
}

impl CoverageGrid {
    /// An empty grid of `grid = (columns, rows)` cells over an image of `size = (w, h)`.
    pub fn new(size: (u32, u32), grid: (u32, u32)) -> Self {
        let grid = (grid.0.max(1), grid.1.max(1));
        CoverageGrid {
            size: (size.0.max(1), size.1.max(1)),
            grid,
            counts: vec![0; (grid.0 * grid.1) as usize],
        }
    }

    /// Counts `px` in its cell (pixels outside the image go to the nearest cell).
    pub fn add(&mut self, px: Point2<f64>) {
        let cell = |v: f64, len: u32, n: u32| -> usize {
            let f = (v + 0.5) / f64::from(len) * f64::from(n);
            if f.is_finite() {
                (f.floor().max(0.0) as usize).min(n as usize - 1)
            } else {
                0
            }
        };
        let c = cell(px.x, self.size.0, self.grid.0);
        let r = cell(px.y, self.size.1, self.grid.1);
        self.counts[r * self.grid.0 as usize + c] += 1;
    }

    /// Counts per cell, row-major.
    pub fn counts(&self) -> &[usize] {
        &self.counts
    }

    /// Fraction of cells with at least one detection.
    pub fn fraction(&self) -> f64 {
        self.counts.iter().filter(|&&n| n > 0).count() as f64 / self.counts.len() as f64
    }

    /// The grid `(columns, rows)`.
    pub fn grid(&self) -> (u32, u32) {
        self.grid
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_cells() {
        let mut g = CoverageGrid::new((100, 100), (2, 2));
        g.add(Point2::new(0.0, 0.0));
        g.add(Point2::new(99.0, 0.0));
        g.add(Point2::new(99.0, 0.0));
        g.add(Point2::new(-5.0, 200.0));
        assert_eq!(g.counts(), &[1, 2, 1, 0]);
        assert!((g.fraction() - 0.75).abs() < 1e-12);
        assert_eq!(g.grid(), (2, 2));
    }
}

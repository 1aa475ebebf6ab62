//! Image coverage of calibration detections on a coarse grid, printed as ASCII so the user
//! sees which parts of each image still lack samples (distortion and the pose are only
//! constrained where something was seen).

use std::fmt::Write as _;

use nalgebra::Point2;

/// Default grid: 4×4 cells, like the intrinsic report's coverage.
pub const DEFAULT_GRID: (u32, u32) = (4, 4);

/// Detections counted per grid cell of one image.
#[derive(Debug, Clone, PartialEq, Eq)]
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

    /// The grid as text: one line per row, each cell's count right-aligned, empty cells
    /// shown as `.` so that holes stand out.
    pub fn render(&self, indent: &str) -> String {
        let mut s = String::new();
        for r in 0..self.grid.1 as usize {
            s.push_str(indent);
            s.push('|');
            for c in 0..self.grid.0 as usize {
                let n = self.counts[r * self.grid.0 as usize + c];
                if n == 0 {
                    let _ = write!(s, "{:>6}", ".");
                } else {
                    let _ = write!(s, "{n:>6}");
                }
            }
            s.push_str(" |\n");
        }
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_cells_and_renders_holes() {
        let mut g = CoverageGrid::new((100, 100), (2, 2));
        g.add(Point2::new(0.0, 0.0));
        g.add(Point2::new(99.0, 0.0));
        g.add(Point2::new(99.0, 0.0));
        g.add(Point2::new(-5.0, 200.0));
        assert_eq!(g.counts(), &[1, 2, 1, 0]);
        assert!((g.fraction() - 0.75).abs() < 1e-12);
        assert_eq!(g.render(""), "|     1     2 |\n|     1     . |\n");
    }
}

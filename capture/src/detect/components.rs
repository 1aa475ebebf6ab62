//! Single-pass 8-connected component labelling with moment accumulation.
//!
//! Each row is cut into runs of marker pixels (skipping background chunk by chunk); a run
//! is joined to every run of the previous row it touches, including diagonally
//! (8-connectivity), through a union-find over component labels. Moments are accumulated
//! per run and added to its component, and merged when components meet, so no label image
//! is ever written and the frame is read exactly once.
//!
//! A component is finished when a row contains none of its runs; it is then handed to the
//! caller and its label recycled. At most `runs(previous row) + runs(current row)` labels
//! are alive at once, so all scratch is bounded by the window width and is allocated once.
//!
//! All sums are exact integers (`u64`, safe up to
//! [`MAX_IMAGE_SIDE`](super::config::MAX_IMAGE_SIDE)), so the result does not depend on the
//! order in which runs are merged — which is why an ROI scan reproduces the full scan bit
//! for bit.

use arrayvec::ArrayVec;

use super::MAX_MASK_RECTS;
use super::roi::Rect;
use super::threshold::Classify;
use crate::image::ImageView;

/// Sentinel for "no label yet".
const NONE: u32 = u32::MAX;
/// `last_row` of a finished component.
const DONE: u32 = u32::MAX;

/// A run of marker pixels `x0..x1` in one row and its component label.
#[derive(Debug, Clone, Copy)]
struct Run {
    x0: u32,
    x1: u32,
    label: u32,
}

/// A connected component: union-find node plus raw weighted moments in absolute pixel
/// coordinates (weights from the classifier).
#[derive(Debug, Clone, Copy)]
pub(super) struct Component {
    parent: u32,
    last_row: u32,
    /// Pixel count.
    pub count: u32,
    /// Largest pixel value.
    pub peak: u8,
    /// Inclusive bounding box.
    pub x_min: u32,
    /// Inclusive bounding box.
    pub x_max: u32,
    /// Inclusive bounding box.
    pub y_min: u32,
    /// Inclusive bounding box.
    pub y_max: u32,
    /// Σw.
    pub w: u64,
    /// Σw·x.
    pub wx: u64,
    /// Σw·y.
    pub wy: u64,
    /// Σw·x².
    pub wxx: u64,
    /// Σw·y².
    pub wyy: u64,
    /// Σw·x·y.
    pub wxy: u64,
}

impl Component {
    fn new(label: u32) -> Self {
        Component {
            parent: label,
            last_row: 0,
            count: 0,
            peak: 0,
            x_min: u32::MAX,
            x_max: 0,
            y_min: u32::MAX,
            y_max: 0,
            w: 0,
            wx: 0,
            wy: 0,
            wxx: 0,
            wyy: 0,
            wxy: 0,
        }
    }

    fn absorb(&mut self, o: &Component) {
        self.count += o.count;
        self.peak = self.peak.max(o.peak);
        self.x_min = self.x_min.min(o.x_min);
        self.x_max = self.x_max.max(o.x_max);
        self.y_min = self.y_min.min(o.y_min);
        self.y_max = self.y_max.max(o.y_max);
        self.w += o.w;
        self.wx += o.wx;
        self.wy += o.wy;
        self.wxx += o.wxx;
        self.wyy += o.wyy;
        self.wxy += o.wxy;
        self.last_row = self.last_row.max(o.last_row);
    }
}

/// Sums of one run before it is labelled.
#[derive(Debug, Clone, Copy)]
struct RunSums {
    x0: u32,
    count: u32,
    peak: u8,
    w: u64,
    wx: u64,
    wxx: u64,
}

/// Reusable scratch of the labeller.
#[derive(Debug, Default)]
pub(super) struct Labeller {
    prev: Vec<Run>,
    cur: Vec<Run>,
    comps: Vec<Component>,
    free: Vec<u32>,
    aliased: Vec<u32>,
    /// First run of `prev` that may still touch the next run of the current row.
    j: usize,
}

impl Labeller {
    /// Scratch for windows up to `width` pixels wide.
    pub fn with_width(width: u32) -> Self {
        let mut l = Labeller::default();
        l.reserve(width);
        l
    }

    /// Makes sure windows `width` wide need no allocation.
    pub fn reserve(&mut self, width: u32) {
        let runs = (width as usize).div_ceil(2) + 1;
        let labels = 2 * runs + 2;
        // `reserve` is relative to len; everything is cleared between scans.
        self.prev.reserve(runs.saturating_sub(self.prev.len()));
        self.cur.reserve(runs.saturating_sub(self.cur.len()));
        self.comps.reserve(labels.saturating_sub(self.comps.len()));
        self.free.reserve(labels.saturating_sub(self.free.len()));
        self.aliased
            .reserve(labels.saturating_sub(self.aliased.len()));
    }

    /// Capacities of all scratch buffers (for the no-growth test).
    #[cfg(test)]
    pub fn capacities(&self) -> [usize; 5] {
        [
            self.prev.capacity(),
            self.cur.capacity(),
            self.comps.capacity(),
            self.free.capacity(),
            self.aliased.capacity(),
        ]
    }

    /// Labels the marker pixels of `rect` (inside `image`) and calls `sink` once per
    /// finished component, in the order components finish (by last row, then left to
    /// right).
    ///
    /// Pixels inside a rectangle of `mask` are background.
    pub fn scan<C: Classify, F: FnMut(&Component)>(
        &mut self,
        cls: &C,
        image: &ImageView<'_>,
        rect: Rect,
        mask: &[Rect],
        sink: &mut F,
    ) {
        self.reserve(rect.x1 - rect.x0);
        self.prev.clear();
        self.cur.clear();
        self.comps.clear();
        self.free.clear();
        self.aliased.clear();
        self.j = 0;
        let (xa, xb) = (rect.x0 as usize, rect.x1 as usize);
        // The mask rectangles that meet the window: only those are looked at per row.
        let mut near: ArrayVec<Rect, MAX_MASK_RECTS> = ArrayVec::new();
        for m in mask {
            if m.x0 < rect.x1 && rect.x0 < m.x1 && m.y0 < rect.y1 && rect.y0 < m.y1 {
                near.push(*m);
            }
        }
        // This row's masked columns, clipped to the window, sorted and merged.
        let mut masked: ArrayVec<(usize, usize), MAX_MASK_RECTS> = ArrayVec::new();
        for y in rect.y0..rect.y1 {
            let row = image.row(y);
            masked.clear();
            for m in near.iter().filter(|m| m.y0 <= y && y < m.y1) {
                masked.push((m.x0.max(rect.x0) as usize, m.x1.min(rect.x1) as usize));
            }
            if masked.len() > 1 {
                masked.sort_unstable();
                let mut k = 0;
                for i in 1..masked.len() {
                    if masked[i].0 <= masked[k].1 {
                        masked[k].1 = masked[k].1.max(masked[i].1);
                    } else {
                        k += 1;
                        masked[k] = masked[i];
                    }
                }
                masked.truncate(k + 1);
            }
            // The unmasked spans of the row, each scanned as a whole row was (a masked
            // pixel is background: a run ends at a mask's edge). Without masks this is one
            // span, the whole window: the fast path is the unmasked scanner as it was.
            let mut start = xa;
            for &(m0, m1) in masked.iter() {
                if m0 > start {
                    self.scan_span(cls, row, y, start, m0);
                }
                start = start.max(m1);
            }
            if start < xb {
                self.scan_span(cls, row, y, start, xb);
            }
            self.end_row(y, sink);
        }
        // Everything still open ends at the last row.
        self.end_row(rect.y1, sink);
    }

    /// Finds the runs of pixels `x0..x1` of row `y` and adds them.
    #[inline(always)]
    fn scan_span<C: Classify>(&mut self, cls: &C, row: &[u8], y: u32, x0: usize, x1: usize) {
        let mut open: Option<RunSums> = None;
        let mut x = x0;
        while x < x1 {
            let end = (x + C::CHUNK).min(x1);
            if open.is_none() && cls.all_background(row, x, end) {
                x = end;
                continue;
            }
            for xi in x..end {
                let (w, v) = cls.pixel(row, xi);
                if w > 0 {
                    let (w, xu) = (u64::from(w), xi as u64);
                    let s = open.get_or_insert(RunSums {
                        x0: xi as u32,
                        count: 0,
                        peak: 0,
                        w: 0,
                        wx: 0,
                        wxx: 0,
                    });
                    s.count += 1;
                    s.peak = s.peak.max(v);
                    s.w += w;
                    s.wx += w * xu;
                    s.wxx += w * xu * xu;
                } else if let Some(s) = open.take() {
                    self.add_run(&s, y);
                }
            }
            x = end;
        }
        if let Some(s) = open.take() {
            self.add_run(&s, y);
        }
    }

    fn find(&mut self, mut a: u32) -> u32 {
        loop {
            let p = self.comps[a as usize].parent;
            if p == a {
                return a;
            }
            let gp = self.comps[p as usize].parent;
            self.comps[a as usize].parent = gp;
            a = p;
        }
    }

    /// Merges root `b` into root `a`; returns `a`.
    fn union(&mut self, a: u32, b: u32) -> u32 {
        let other = self.comps[b as usize];
        self.comps[a as usize].absorb(&other);
        self.comps[b as usize].parent = a;
        self.aliased.push(b);
        a
    }

    fn alloc(&mut self) -> u32 {
        if let Some(l) = self.free.pop() {
            self.comps[l as usize] = Component::new(l);
            l
        } else {
            let l = self.comps.len() as u32;
            self.comps.push(Component::new(l));
            l
        }
    }

    /// Joins a finished run of row `y` to the components of the previous row it touches.
    fn add_run(&mut self, s: &RunSums, y: u32) {
        let x0 = s.x0;
        let x1 = s.x0 + s.count; // exclusive
        // 8-connected: a previous run `p` touches iff p.x1 ≥ x0 and p.x0 ≤ x1.
        while self.j < self.prev.len() && self.prev[self.j].x1 < x0 {
            self.j += 1;
        }
        let mut label = NONE;
        let mut k = self.j;
        while k < self.prev.len() && self.prev[k].x0 <= x1 {
            let root = self.find(self.prev[k].label);
            label = if label == NONE || label == root {
                root
            } else {
                self.union(label, root)
            };
            k += 1;
        }
        if k > self.j {
            // The last touched run may touch the next run of this row too.
            self.j = k - 1;
        }
        if label == NONE {
            label = self.alloc();
        }
        let (yu, w) = (u64::from(y), s.w);
        let c = &mut self.comps[label as usize];
        c.count += s.count;
        c.peak = c.peak.max(s.peak);
        c.x_min = c.x_min.min(x0);
        c.x_max = c.x_max.max(x1 - 1);
        c.y_min = c.y_min.min(y);
        c.y_max = c.y_max.max(y);
        c.w += w;
        c.wx += s.wx;
        c.wy += w * yu;
        c.wxx += s.wxx;
        c.wyy += w * yu * yu;
        c.wxy += s.wx * yu;
        c.last_row = y;
        self.cur.push(Run { x0, x1, label });
    }

    /// Finishes row `y`: points this row's runs at their roots, emits the components that
    /// did not continue into it, recycles labels, and makes this row the previous one.
    fn end_row<F: FnMut(&Component)>(&mut self, y: u32, sink: &mut F) {
        for i in 0..self.cur.len() {
            let root = self.find(self.cur[i].label);
            self.cur[i].label = root;
        }
        for i in 0..self.prev.len() {
            let root = self.find(self.prev[i].label);
            let c = self.comps[root as usize];
            if c.last_row < y {
                sink(&c);
                self.comps[root as usize].last_row = DONE;
                self.free.push(root);
            }
        }
        // Aliases are referenced only by the previous row, which is now discarded.
        self.free.extend_from_slice(&self.aliased);
        self.aliased.clear();
        std::mem::swap(&mut self.prev, &mut self.cur);
        self.cur.clear();
        self.j = 0;
    }
}

//! Epipolar candidates of a camera pair without testing every detection pair.
//!
//! Every 3-D point `X` lies in one plane through the baseline `Cᵢ Cⱼ`, and both its rays
//! lie in that plane, on the same side of the baseline: so in the plane orthogonal to the
//! baseline `β`, both rays point the same way. With `u, v ⟂ β`, a world ray `d` has the
//! angle `φ = atan2(d·v, d·u)` and the length `s = |d × β|`; corresponding rays have
//! equal `φ`. This holds with the epipole inside the image (opposite cameras of a ring),
//! where rectification breaks down, and it tells the two sides of the epipole apart, which
//! the epipolar line cannot.
//!
//! **The bound.** A detection `x_b` of camera `j` (the ray `D_b = R_jᵀ (x, y, 1)`, in
//! normalised units at depth 1) is at least its distance from the epipolar *plane* of `a`
//! away from `a`'s epipolar line: `|n̂·D_b| = s_b·|sin(φ_b − φ_a)|`. So every `b` within the
//! gate `g` (normalised) has `|sin Δφ| ≤ g / s_b`. Detections with `s_b ≥ s₀` are binned by
//! `φ`, and a query scans the bins within `asin(g / s₀)` of `φ_a`; the few with `s_b < s₀`
//! (rays within ~14° of the baseline, near the epipole) are always candidates. The exact
//! line test stays with the caller.

use nalgebra::Vector3;

/// Rays this close to the baseline (`s = |d × β|` of `d = (x, y, 1)`, ≥ 1·sin of the angle)
/// are not binned: 0.25, about 14.5° from the baseline.
pub(super) const NEAR_EPIPOLE_S: f64 = 0.25;

/// Most bins per index.
const MAX_BINS: usize = 1024;

/// A camera pair's frame around its baseline.
#[derive(Debug, Clone, Copy)]
pub(super) struct Basis {
    /// `u, v`: orthonormal, orthogonal to the baseline.
    pub u: Vector3<f64>,
    pub v: Vector3<f64>,
}

impl Basis {
    /// The frame of the baseline `from → to`, with `u` towards `towards` (the tracking
    /// volume's centre, so that the angles of points in view sit near 0, away from ±π).
    pub(super) fn new(from: Vector3<f64>, to: Vector3<f64>, towards: Vector3<f64>) -> Self {
        let beta = (to - from).normalize();
        let mut u = towards - from;
        u -= beta * beta.dot(&u);
        if !(u.norm() > 1e-9 * (to - from).norm()) {
            // The volume centre on the baseline: any orthogonal direction.
            let axis = if beta.x.abs() < 0.9 {
                Vector3::x()
            } else {
                Vector3::y()
            };
            u = axis - beta * beta.dot(&axis);
        }
        let u = u.normalize();
        Basis {
            u,
            v: beta.cross(&u),
        }
    }

    /// `(φ, s)` of a world ray.
    #[inline]
    pub(super) fn angle(&self, d: &Vector3<f64>) -> (f64, f64) {
        let (x, y) = (d.dot(&self.u), d.dot(&self.v));
        (y.atan2(x), x.hypot(y))
    }
}

/// One pair's index of camera `j`'s detections, rebuilt for each pair from reused buffers.
#[derive(Debug, Clone, Default)]
pub(super) struct EpipolarIndex {
    /// `φ` per binned entry, by bin.
    phi: Vec<f64>,
    /// Detection per binned entry, by bin.
    idx: Vec<u16>,
    /// `bins + 1` run starts.
    start: Vec<u32>,
    /// Detections near the epipole: always candidates.
    near: Vec<u16>,
    /// Scratch: `(bin, φ, detection)` before sorting into bins.
    scratch: Vec<(u32, f64, u16)>,
    lo: f64,
    hi: f64,
    width: f64,
    bins: usize,
}

impl EpipolarIndex {
    /// Room for `n` detections.
    pub(super) fn reserve(&mut self, n: usize) {
        self.phi.reserve(n.saturating_sub(self.phi.len()));
        self.idx.reserve(n.saturating_sub(self.idx.len()));
        self.near.reserve(n.saturating_sub(self.near.len()));
        self.scratch.reserve(n.saturating_sub(self.scratch.len()));
        self.start
            .reserve((MAX_BINS + 1).saturating_sub(self.start.len()));
    }

    /// Indexes the rays `rays[k]` (world directions of camera `j`) with `include(k)`.
    pub(super) fn build(
        &mut self,
        basis: &Basis,
        rays: &[Vector3<f64>],
        include: impl Fn(usize) -> bool,
    ) {
        self.near.clear();
        self.scratch.clear();
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for (k, d) in rays.iter().enumerate() {
            if !include(k) {
                continue;
            }
            let (phi, s) = basis.angle(d);
            if !(s >= NEAR_EPIPOLE_S) {
                self.near.push(k as u16);
                continue;
            }
            lo = lo.min(phi);
            hi = hi.max(phi);
            self.scratch.push((0, phi, k as u16));
        }
        let m = self.scratch.len();
        self.bins = m.clamp(1, MAX_BINS);
        self.lo = if m > 0 { lo } else { 0.0 };
        self.hi = if m > 0 { hi } else { 0.0 };
        let span = self.hi - self.lo;
        self.width = if span > 0.0 {
            span / self.bins as f64
        } else {
            1.0
        };
        self.start.clear();
        self.start.resize(self.bins + 1, 0);
        for e in 0..m {
            let b = self.bin(self.scratch[e].1) as u32;
            self.scratch[e].0 = b;
            self.start[b as usize + 1] += 1;
        }
        for b in 0..self.bins {
            self.start[b + 1] += self.start[b];
        }
        self.phi.clear();
        self.phi.resize(m, 0.0);
        self.idx.clear();
        self.idx.resize(m, 0);
        // Place with per-bin cursors, then shift the cursors back to the starts.
        for e in 0..m {
            let (b, phi, k) = self.scratch[e];
            let at = self.start[b as usize] as usize;
            self.phi[at] = phi;
            self.idx[at] = k;
            self.start[b as usize] += 1;
        }
        for b in (1..=self.bins).rev() {
            self.start[b] = self.start[b - 1];
        }
        self.start[0] = 0;
    }

    #[inline]
    fn bin(&self, phi: f64) -> usize {
        let b = ((phi - self.lo) / self.width).floor();
        (b.max(0.0) as usize).min(self.bins - 1)
    }

    /// Calls `f(b)` for every indexed detection whose `φ` lies within `w` of `phi` (on the
    /// circle), and for every near-epipole one. `w ≥ π/2` (a gate as wide as the image)
    /// visits everything.
    #[inline]
    pub(super) fn candidates(&self, phi: f64, w: f64, mut f: impl FnMut(usize)) {
        for &k in &self.near {
            f(k as usize);
        }
        if self.idx.is_empty() {
            return;
        }
        if !(w < std::f64::consts::FRAC_PI_2) {
            for &k in &self.idx {
                f(k as usize);
            }
            return;
        }
        let tau = std::f64::consts::TAU;
        for shift in [0.0, tau, -tau] {
            let (l, h) = (phi - w + shift, phi + w + shift);
            if h < self.lo || l > self.hi {
                continue;
            }
            let (b0, b1) = (self.bin(l), self.bin(h));
            let (s, e) = (self.start[b0] as usize, self.start[b1 + 1] as usize);
            for at in s..e {
                let p = self.phi[at];
                if p >= l && p <= h {
                    f(self.idx[at] as usize);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    proptest! {
        /// The candidates are exactly the brute-force set: near-epipole rays, and binned
        /// rays within `w` of `φ` on the circle (wrapping at ±π).
        #[test]
        fn candidates_match_brute_force(
            rays in proptest::collection::vec((-2.0f64..2.0, -2.0f64..2.0, -2.0f64..2.0), 0..80),
            q in (-2.0f64..2.0, -2.0f64..2.0, -2.0f64..2.0),
            w in 0.0f64..1.6,
            towards in (-1.0f64..1.0, -1.0f64..1.0, -1.0f64..1.0),
        ) {
            let basis = Basis::new(
                Vector3::zeros(),
                Vector3::new(1.0, 0.2, -0.1),
                Vector3::new(towards.0, towards.1, towards.2),
            );
            let rays: Vec<Vector3<f64>> = rays.iter().map(|&(x, y, z)| Vector3::new(x, y, z)).collect();
            let mut ix = EpipolarIndex::default();
            ix.build(&basis, &rays, |k| k % 5 != 3);
            let (phi_q, _) = basis.angle(&Vector3::new(q.0, q.1, q.2));
            let mut got = Vec::new();
            ix.candidates(phi_q, w, |k| got.push(k));
            got.sort_unstable();
            let mut want: Vec<usize> = (0..rays.len())
                .filter(|&k| k % 5 != 3)
                .filter(|&k| {
                    let (phi, s) = basis.angle(&rays[k]);
                    if !(s >= NEAR_EPIPOLE_S) || w >= std::f64::consts::FRAC_PI_2 {
                        return true;
                    }
                    let mut d = (phi - phi_q).abs();
                    if d > std::f64::consts::PI {
                        d = std::f64::consts::TAU - d;
                    }
                    d <= w + 1e-12
                })
                .collect();
            want.sort_unstable();
            // Points exactly at the window's edge may fall on either side of the
            // rounding; compare away from it.
            let edge = |k: usize| {
                let (phi, _) = basis.angle(&rays[k]);
                let mut d = (phi - phi_q).abs();
                if d > std::f64::consts::PI {
                    d = std::f64::consts::TAU - d;
                }
                (d - w).abs() < 1e-9
            };
            let got: Vec<usize> = got.into_iter().filter(|&k| !edge(k)).collect();
            let want: Vec<usize> = want.into_iter().filter(|&k| !edge(k)).collect();
            prop_assert_eq!(got, want);
        }
    }

    #[test]
    fn corresponding_rays_share_the_angle_and_opposite_sides_do_not() {
        let (ci, cj) = (Vector3::new(0.0, 0.0, 0.0), Vector3::new(2.0, 0.0, 0.0));
        let basis = Basis::new(ci, cj, Vector3::new(1.0, 1.0, 0.0));
        let x = Vector3::new(0.7, 0.9, 0.4);
        let (pi, _) = basis.angle(&(x - ci));
        let (pj, _) = basis.angle(&((x - cj) * 3.0));
        assert!((pi - pj).abs() < 1e-12);
        // The mirror image across the baseline has the opposite half-plane.
        let (pm, _) = basis.angle(&(Vector3::new(0.7, -0.9, -0.4) - cj));
        assert!(((pm - pi).abs() - std::f64::consts::PI).abs() < 1e-12);
    }
}

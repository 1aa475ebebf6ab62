//! The evidence for a two-view point: a real marker hidden from the other cameras, or a
//! ghost made of two unrelated detections that happen to lie on each other's epipolar
//! lines?
//!
//! With more than two cameras, "the other cameras should see it and do not" is only
//! evidence, not proof: occlusion (a body, a hand, a vehicle's frame) is the normal case
//! in motion capture. A two-view candidate gets the log-likelihood ratio of *real marker*
//! against *ghost of random free detections*:
//!
//! ```text
//! LLR = ln(A / (L·√(4π)·σ)) − T/2                 b given a: Gaussian across a's epipolar
//!                                                 line, uniform along its L px inside the
//!                                                 volume — against uniform on the image A
//!     + min over both cameras of ln(((f − λ)⁺ + ¼) / λ)
//!                                                 prior odds that a free detection is a
//!                                                 marker: f free detections, λ false ones
//!                                                 expected
//!     + k·ln p_occ                                k cameras that should see it saw nothing
//! ```
//!
//! `T = Σ e²/σ²` is the reprojection χ² of the two-view point (the distance of the rays,
//! counted once), `σ` the per-axis detection noise. A candidate is accepted in descending
//! LLR while LLR ≥ 0 (posterior odds ≥ 1), and not at all while another candidate
//! sharing one of its detections is within [`AMBIGUITY_NATS`] of it (likelihood ratio
//! under 20: the tracker's ray path may still use those detections).

use nalgebra::{Point3, Vector3};

use super::TrackingVolume;
use crate::camera::CameraModel;

/// Two candidates sharing a detection whose LLRs are closer than this (ln 20) are both
/// left out: neither is twenty times likelier than the other.
pub(super) const AMBIGUITY_NATS: f64 = 2.995_732_273_553_991;

/// `√(4π)`: the Gaussian across the line has variance `2σ²` (both detections' noise).
const SQRT_4PI: f64 = 3.544_907_701_811_032;

/// The length in `cam`'s pixels of the part of the ray `origin + t·dir` (t ≥ 0) inside
/// `volume`, projected; the image diagonal without a volume, or where the segment does not
/// project (an end behind the camera). At least 1 px, at most the diagonal.
pub(super) fn segment_px(
    cam: &CameraModel,
    origin: &Point3<f64>,
    dir: &Vector3<f64>,
    volume: Option<&TrackingVolume>,
) -> f64 {
    let (w, h) = cam.size();
    let diagonal = f64::from(w).hypot(f64::from(h));
    let Some(v) = volume else { return diagonal };
    let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
    for k in 0..3 {
        if dir[k].abs() < 1e-15 {
            if origin[k] < v.min[k] || origin[k] > v.max[k] {
                return 1.0;
            }
        } else {
            let (a, b) = (
                (v.min[k] - origin[k]) / dir[k],
                (v.max[k] - origin[k]) / dir[k],
            );
            t0 = t0.max(a.min(b));
            t1 = t1.min(a.max(b));
        }
    }
    if !(t0 <= t1) {
        return 1.0;
    }
    match (
        cam.project_quiet(&(origin + dir * t0)),
        cam.project_quiet(&(origin + dir * t1)),
    ) {
        (Some(p), Some(q)) => (q - p).norm().clamp(1.0, diagonal),
        _ => diagonal,
    }
}

/// Prior log-odds that one of `free` detections left in a camera is a marker, with
/// `lambda` false detections expected there.
pub(super) fn prior(free: usize, lambda: f64) -> f64 {
    (((free as f64 - lambda).max(0.0) + 0.25) / lambda).ln()
}

/// The LLR of a two-view candidate: `area` of the second image (px²), `segment` (px) of
/// the first detection's epipolar line inside the volume, noise `sigma` (px per axis),
/// reprojection χ² `t`, the smaller `prior` of the two cameras, `unexplained` cameras
/// that should see it, and `ln_p_occ` the log of the occlusion prior.
pub(super) fn llr(
    area: f64,
    segment: f64,
    sigma: f64,
    t: f64,
    prior: f64,
    unexplained: usize,
    ln_p_occ: f64,
) -> f64 {
    (area / (segment * SQRT_4PI * sigma)).ln() - 0.5 * t + prior + unexplained as f64 * ln_p_occ
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The terms by hand: a 640×480 image, a 360 px segment, σ = 0.354 px (density term
    /// ln(307 200 / (360 · 3.5449 · 0.354)) = ln 680.0 = 6.5221), T = 1,
    /// 2.5 free detections expected 2 false, two unexplained cameras at p_occ = 0.2.
    #[test]
    fn the_llr_is_the_sum_of_its_terms() {
        let area = 640.0 * 480.0;
        let density = (area / (360.0 * SQRT_4PI * 0.354f64)).ln();
        assert!((density - 6.5221).abs() < 1e-3, "{density}");
        assert!((prior(3, 2.0) - (1.25f64 / 2.0).ln()).abs() < 1e-12);
        assert!((prior(1, 2.0) - (0.125f64).ln()).abs() < 1e-12);
        let l = llr(area, 360.0, 0.354, 1.0, prior(3, 2.0), 2, 0.2f64.ln());
        let want = density - 0.5 + (0.625f64).ln() + 2.0 * 0.2f64.ln();
        assert!((l - want).abs() < 1e-12);
        assert!((AMBIGUITY_NATS - 20f64.ln()).abs() < 1e-12);
    }
}

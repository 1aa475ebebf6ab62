//! Point tracks with persistent IDs.
//!
//! Each frame: every track is predicted to the frame stamp (constant velocity, variable
//! `dt`); the frame's 3-D points are assigned to the predictions by a globally optimal
//! assignment ([`super::assignment`]) on the squared Mahalanobis distance, gated at
//! [`TrackerConfig::gate_chi2`]; assigned tracks are updated, the rest coast.
//!
//! Life of a track:
//! - **Tentative**: started by an unassigned point, ID 0. Confirmed, and given the next
//!   ID, once it was hit in `confirm_hits` (M) of its first `confirm_window` (N) frames;
//!   dropped when N frames pass without confirmation.
//! - **Confirmed**: IDs are `u32` from 1, increasing, never reused within a session.
//! - **Coasting**: a confirmed track without a measurement keeps predicting; its gate
//!   grows with the prediction's covariance, so a marker that reappears within
//!   `max_coast_ns` near its predicted path is re-identified: it keeps its ID.
//! - **Deleted** when it has coasted longer than `max_coast_ns`.

use arrayvec::ArrayVec;
use triangulate::correspondence::MatchedPoint;

use super::assignment::{Assignment, MAX_DIM, UNASSIGNED};
use super::config::TrackerConfig;
use super::kalman::CvFilter;
use super::output::{BodyMarker, FrameStats, PointFlags, PointOutput, PredictedPoint, Predictions};
use super::{MAX_POINTS, MAX_TRACKS};

/// "No track" in the point → track map.
pub(crate) const NO_TRACK: u16 = u16::MAX;

/// One track.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Track {
    /// 0 while tentative.
    pub id: u32,
    pub filter: CvFilter,
    /// Stamp of `filter`'s state.
    pub t_ns: u64,
    pub last_hit_ns: u64,
    /// Hit history, newest in bit 0.
    pub history: u8,
    /// Frames since the track started (saturating).
    pub age: u8,
    /// This frame's measurement: RMS error (px) and camera mask; `None` when coasting.
    pub measured: Option<(f64, u32)>,
    /// Body label of this frame's point.
    pub body: Option<BodyMarker>,
    /// Index of this frame's point, [`NO_TRACK`] when coasting.
    pub point: u16,
}

impl Track {
    fn confirmed(&self) -> bool {
        self.id != 0
    }
}

/// Camera bitmask of a point's views (camera indices were checked to be < 32).
pub(crate) fn camera_mask(p: &MatchedPoint) -> u32 {
    p.views.iter().fold(0u32, |m, &(c, _)| {
        m | 1u32.checked_shl(u32::from(c)).unwrap_or(0)
    })
}

/// The set of point tracks.
#[derive(Debug, Clone)]
pub(crate) struct PointTracker {
    cfg: TrackerConfig,
    tracks: ArrayVec<Track, MAX_TRACKS>,
    next_id: u32,
    assignment: Assignment,
    row_to_col: [u16; MAX_DIM],
    /// Point index → track slot after [`PointTracker::step`].
    point_track: [u16; MAX_POINTS],
}

/// Measurement variance of a point (per axis): `measurement_sigma`, inflated by the
/// triangulation's RMS error above `reference_rms_px`.
pub(crate) fn measurement_variance(cfg: &TrackerConfig, p: &MatchedPoint) -> f64 {
    let mut s = cfg.measurement_sigma;
    if let Some(r) = cfg.reference_rms_px {
        s *= (p.triangulation.rms_px / r).max(1.0);
    }
    s * s
}

pub(crate) fn dt_s(from_ns: u64, to_ns: u64) -> f64 {
    if to_ns >= from_ns {
        (to_ns - from_ns) as f64 * 1e-9
    } else {
        -((from_ns - to_ns) as f64 * 1e-9)
    }
}

impl PointTracker {
    pub fn new(cfg: &TrackerConfig) -> Self {
        PointTracker {
            cfg: cfg.clone(),
            tracks: ArrayVec::new(),
            next_id: 1,
            assignment: Assignment::new(),
            row_to_col: [UNASSIGNED; MAX_DIM],
            point_track: [NO_TRACK; MAX_POINTS],
        }
    }

    /// One frame; `points` were validated by the caller.
    pub fn step(&mut self, t_ns: u64, points: &[MatchedPoint], stats: &mut FrameStats) {
        let q = self.cfg.acceleration_psd;
        for tr in &mut self.tracks {
            tr.filter.predict(dt_s(tr.t_ns, t_ns), q);
            tr.t_ns = t_ns;
            tr.measured = None;
            tr.body = None;
            tr.point = NO_TRACK;
        }
        let n_tracks = self.tracks.len();
        let n_points = points.len().min(MAX_POINTS);
        let gate = self.cfg.gate_chi2;
        for (i, tr) in self.tracks.iter().enumerate() {
            for (j, p) in points.iter().take(n_points).enumerate() {
                let r = measurement_variance(&self.cfg, p);
                let d2 = tr.filter.mahalanobis2(&p.triangulation.point, r);
                self.assignment
                    .set(i, j, if d2.is_finite() { d2 } else { gate });
            }
        }
        self.assignment
            .solve(n_tracks, n_points, gate, &mut self.row_to_col);
        let mut point_taken = [false; MAX_POINTS];
        let (m, n) = (self.cfg.confirm_hits, self.cfg.confirm_window);
        let window = if n >= 8 { u8::MAX } else { (1u8 << n) - 1 };
        for (i, tr) in self.tracks.iter_mut().enumerate() {
            let j = self.row_to_col[i];
            tr.history <<= 1;
            tr.age = tr.age.saturating_add(1);
            if j != UNASSIGNED {
                let p = &points[j as usize];
                let r = measurement_variance(&self.cfg, p);
                tr.filter.update(&p.triangulation.point, r);
                tr.history |= 1;
                tr.last_hit_ns = t_ns;
                tr.measured = Some((p.triangulation.rms_px, camera_mask(p)));
                tr.point = j;
                point_taken[j as usize] = true;
                stats.assigned += 1;
            }
            if !tr.confirmed() && (tr.history & window).count_ones() >= u32::from(m) {
                tr.id = self.next_id;
                self.next_id = self.next_id.saturating_add(1);
                stats.confirmed += 1;
            }
        }
        let max_coast = self.cfg.max_coast_ns;
        let before = self.tracks.len();
        self.tracks.retain(|tr| {
            if tr.confirmed() {
                t_ns - tr.last_hit_ns <= max_coast
            } else {
                tr.age < n && t_ns - tr.last_hit_ns <= max_coast
            }
        });
        stats.deleted += (before - self.tracks.len()) as u32;
        // Births.
        let v_var = self.cfg.initial_velocity_sigma * self.cfg.initial_velocity_sigma;
        for (j, p) in points.iter().take(n_points).enumerate() {
            if point_taken[j] {
                continue;
            }
            if self.tracks.is_full() {
                stats.dropped += 1;
                continue;
            }
            let r = measurement_variance(&self.cfg, p);
            let mut tr = Track {
                id: 0,
                filter: CvFilter::new(p.triangulation.point, r, v_var),
                t_ns,
                last_hit_ns: t_ns,
                history: 1,
                age: 1,
                measured: Some((p.triangulation.rms_px, camera_mask(p))),
                body: None,
                point: j as u16,
            };
            if m <= 1 {
                tr.id = self.next_id;
                self.next_id = self.next_id.saturating_add(1);
                stats.confirmed += 1;
            }
            self.tracks.push(tr);
            stats.started += 1;
        }
        // Point → track map (the slots moved in `retain`).
        self.point_track.fill(NO_TRACK);
        for (slot, tr) in self.tracks.iter().enumerate() {
            if let Some(p) = self.point_track.get_mut(tr.point as usize) {
                *p = slot as u16;
            }
        }
    }

    /// The track slot that took point `j` this frame.
    pub fn track_of_point(&self, j: usize) -> Option<usize> {
        match self.point_track.get(j) {
            Some(&s) if s != NO_TRACK => Some(s as usize),
            _ => None,
        }
    }

    /// Sets a track's body label for this frame.
    pub fn set_body(&mut self, slot: usize, body: BodyMarker) {
        if let Some(tr) = self.tracks.get_mut(slot) {
            tr.body = Some(body);
        }
    }

    /// Appends this frame's tracks to `out`, sorted by ID, tentative last.
    pub fn write(&self, out: &mut ArrayVec<PointOutput, MAX_TRACKS>) {
        out.clear();
        for tr in &self.tracks {
            if !tr.confirmed() && !self.cfg.report_tentative {
                continue;
            }
            let mut flags = PointFlags::default();
            if !tr.confirmed() {
                flags.insert(PointFlags::TENTATIVE);
            }
            if tr.measured.is_none() {
                flags.insert(PointFlags::COASTING);
            }
            if tr.body.is_some() {
                flags.insert(PointFlags::BODY_MEMBER);
            }
            let (error_px, camera_mask) = tr.measured.unwrap_or((0.0, 0));
            out.push(PointOutput {
                id: tr.id,
                position: tr.filter.position,
                velocity: tr.filter.velocity,
                sigma: tr.filter.pxx.sqrt(),
                error_px,
                camera_mask,
                flags,
                body: tr.body,
            });
        }
        out.sort_unstable_by_key(|p| (p.id == 0, p.id));
    }

    /// Predicted positions of every live track at `t_ns`, sorted like [`Self::write`].
    pub fn predict_at(&self, t_ns: u64, out: &mut Predictions) {
        out.clear();
        for tr in &self.tracks {
            let (position, pxx) = tr
                .filter
                .predicted(dt_s(tr.t_ns, t_ns), self.cfg.acceleration_psd);
            out.push(PredictedPoint {
                id: tr.id,
                position,
                sigma: pxx.max(0.0).sqrt(),
            });
        }
        out.sort_unstable_by_key(|p| (p.id == 0, p.id));
    }
}

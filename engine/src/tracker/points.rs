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
//!   `max_coast_frames` frames and `max_coast_ns` near its predicted path is
//!   re-identified: it keeps its ID.
//! - **Deleted** when it has missed more than `max_coast_frames` frames in a row, or
//!   coasted longer than `max_coast_ns`. Frames count as they arrive: a stall of the
//!   frame-set stream costs no track its ID.
//!
//! Live points are not all clean (issue #4): a marker whose blob merged with another in
//! one camera triangulates a few mm off for a few frames with a sub-pixel reprojection
//! error, and a stray correspondence can put a duplicate point next to a marker. Both
//! used to start tracks of their own that took IDs. So, with `min_marker_separation`
//! (the closest two real markers can be):
//! - a confirmed track left without a point by the gated assignment takes the nearest
//!   free point within the separation, fused into its position only, with the variance
//!   inflated to the gate (a Huber-like robust update that leaves the velocity alone);
//! - an unassigned point within the separation of a track starts no track;
//! - a coasting confirmed track within the separation of a measured track is merged with
//!   it (re-identification by merge): the older ID survives — if the coasting track is
//!   the older, it takes the newcomer's point (position only) and keeps its velocity.
//!
//! **Passing markers** (issue #16): two markers that pass closer than their blobs'
//! size (the demo's hands pass 26 mm apart with 25 mm balls) make one blob in every
//! camera for ~10 frames, and its point lies between them. Taken as either marker's
//! measurement it drags that track onto the other's path, and the two IDs swap as they
//! part. So a point that is the only one near two neighbouring tracks (each other's
//! nearest, measured apart; predicted within 6 separations, 10 once hidden) and lies
//! between their predictions measures neither and starts nothing: both coast on their
//! predictions, and such frames do not count as missed (for at most `max_coast_frames`
//! of them; `max_coast_ns` still holds).
//!
//! **Single-view support** (issue #4, two- and three-camera rigs): a marker hidden in all
//! cameras but one — most often merged into another marker's blob in the second camera —
//! makes no 3-D point, and with two cameras that lasts long enough (> 100 ms) to cost a
//! track its ID. So a confirmed track left without a point takes, in each camera, the
//! nearest detection no 3-D point used whose ray passes within the gate of its
//! prediction ([`TrackerConfig::ray_gate_chi2`], 2 degrees of freedom), and is updated
//! with the ray ([`CvFilter::update_ray`]): across the ray it is measured, along it the
//! depth stays predicted (and uncertain). A detection claimed by two tracks goes to the
//! closer. Such a track is flagged [`PointFlags::RAYS`] and lives at most
//! [`TrackerConfig::max_single_view_frames`] frames in a row on rays alone. Only a track
//! measured by 3-D points in at least [`MIN_POINT_FRAMES_FOR_RAYS`] frames takes rays: a
//! ghost of two stray detections that met for a few frames then coasts out as usual
//! rather than living 50 frames more on one of them. Tracks
//! labelled as rigid-body markers get none: the body's own ray fallback measures them.
//! A detection near another track's projection ([`TrackerConfig::ray_exclusion_px`]) is
//! nobody's ray: when two markers cross, their merged blob's ray passes between them.

use arrayvec::ArrayVec;
use nalgebra::{Point2, Point3, Vector3};
use ocellus_triangulate::camera::CameraModel;
use ocellus_triangulate::correspondence::MatchedPoint;
use ocellus_triangulate::dlt::MAX_VIEWS;

use super::assignment::{Assignment, MAX_DIM, UNASSIGNED};
use super::config::TrackerConfig;
use super::kalman::CvFilter;
use super::output::{BodyMarker, FrameStats, PointFlags, PointOutput, PredictedPoint, Predictions};
use super::{MAX_POINTS, MAX_TRACKS, Views};

/// Detections farther than this from a track's predicted projection are not tried as
/// its ray, pixels (a cheap pre-filter; the gate is the Mahalanobis test).
const RAY_SEARCH_PX: f64 = 40.0;

/// Most single-view (ray) measurements per frame.
const MAX_RAY_UPDATES: usize = 2 * MAX_TRACKS;

/// `cam.project(p)` without building the error (which allocates) for a point behind the
/// camera or non-finite.
fn project_quiet(cam: &CameraModel, p: &Point3<f64>) -> Option<Point2<f64>> {
    if !p.coords.iter().all(|v| v.is_finite()) {
        return None;
    }
    let pc = cam.pose().to_camera(p);
    if !(pc.z > 0.0) {
        return None;
    }
    cam.project_camera_frame(&pc).ok()
}

/// Whether a 3-D point used detection `i` of camera `c`: `used(c, i)`.
pub(crate) type UsedFn<'a> = dyn Fn(usize, usize) -> bool + 'a;

/// One camera's ray for one track.
#[derive(Debug, Clone, Copy)]
struct RayUpdate {
    track: u16,
    camera: u16,
    detection: u16,
    d2: f64,
    origin: Point3<f64>,
    direction: Vector3<f64>,
    r: f64,
}

/// A coasting track is merged into a measured one only within this many missed frames.
const MERGE_MAX_MISSED: u32 = 3;

/// A track remembers the nearest other confirmed track measured in the same frame within
/// this distance (and beyond twice the separation), m: the marker it may pass next.
const NEIGHBOUR_RADIUS_M: f64 = 0.1;

/// Whether `a` and `b` are two markers: one was, within `window_ns` before `t_ns`, the
/// other's nearest neighbour, both measured apart in one frame.
fn known_apart(a: &Track, b: &Track, t_ns: u64, window_ns: u64) -> bool {
    let fresh = |x: &Track| t_ns.saturating_sub(x.neighbour_ns) <= window_ns;
    (a.neighbour == b.id && b.id != 0 && fresh(a)) || (b.neighbour == a.id && a.id != 0 && fresh(b))
}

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
    /// Frames missed in a row (0 when measured this frame).
    pub missed: u32,
    /// Merged into another track this frame; removed with the deleted ones.
    pub merged: bool,
    /// Hit history, newest in bit 0.
    pub history: u8,
    /// ID of the nearest other confirmed track measured in a frame this one was measured
    /// too, further than twice the separation and within [`NEIGHBOUR_RADIUS_M`] (0: none),
    /// and the stamp of that frame.
    pub neighbour: u32,
    pub neighbour_ns: u64,
    /// Frames it coasted hidden in a merged blob with its neighbour since its last point.
    pub shadowed: u32,
    /// Frames since the track started (saturating).
    pub age: u8,
    /// This frame's measurement: RMS error (px) and camera mask; `None` when coasting.
    pub measured: Option<(f64, u32)>,
    /// Body label of this frame's point.
    pub body: Option<BodyMarker>,
    /// Index of this frame's point, [`NO_TRACK`] when coasting.
    pub point: u16,
    /// Frames in a row measured by rays alone (no 3-D point).
    pub single_view: u32,
    /// Frames measured by a 3-D point since the track started (saturating): single-view
    /// support starts at [`MIN_POINT_FRAMES_FOR_RAYS`].
    pub point_frames: u32,
    /// Measured by rays alone this frame.
    pub rays: bool,
    /// Labelled as a rigid-body marker in some frame (the body's own ray fallback
    /// measures those, also in the frames where they lost their label; they get no
    /// single-view support of their own).
    pub was_body: bool,
}

impl Track {
    fn confirmed(&self) -> bool {
        self.id != 0
    }
}

/// Frames a track must have been measured by 3-D points before it may live on single-view
/// rays: 10, 0.1 s at 100 Hz. In the demo a transient two-view ghost (a distractor
/// epipolar-consistent with a marker for ~3 frames) otherwise lived ~50 frames more on
/// the distractor's ray; a real marker hidden in one camera has been tracked far longer.
pub const MIN_POINT_FRAMES_FOR_RAYS: u32 = 10;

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
    /// This frame's ray measurements.
    rays: ArrayVec<RayUpdate, MAX_RAY_UPDATES>,
    /// Scratch of [`PointTracker::find_rays`]: every track's predicted projection per
    /// camera (`None` behind the camera), computed once per frame that needs rays.
    projections: Box<[[Option<Point2<f64>>; MAX_TRACKS]; MAX_VIEWS]>,
}

/// Measurement variance of a point (per axis): `measurement_sigma`, inflated by the
/// triangulation's RMS error above `reference_rms_px`, and at least the variance of the
/// point's geometry along its worst direction (its [`MatchedPoint::dilution`] at the
/// detector noise `ray_sigma_px`): a two-view point's depth, or a point far from its
/// cameras, is several times less certain than `measurement_sigma` (2–6 mm against
/// 0.5 mm for two views on the demo ring), and weighed as 0.5 mm it falls out of its own
/// track's gate — the track lost, a new ID for the marker (`bench fusion --swarm`: 191 ID
/// switches in 60 s with two-view points, 18 with them alone inflated, 0 with all).
pub(crate) fn measurement_variance(cfg: &TrackerConfig, p: &MatchedPoint) -> f64 {
    let mut s = cfg.measurement_sigma;
    if let Some(r) = cfg.reference_rms_px {
        s *= (p.triangulation.rms_px / r).max(1.0);
    }
    let geometry = if p.dilution.is_finite() {
        p.dilution * cfg.ray_sigma_px * cfg.ray_sigma_px
    } else {
        0.0
    };
    (s * s).max(geometry)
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
            rays: ArrayVec::new(),
            projections: Box::new([[None; MAX_TRACKS]; MAX_VIEWS]),
        }
    }

    /// One frame; `points` were validated by the caller. With `views` (the cameras, their
    /// raw detections and whether a 3-D point used detection `i` of camera `c`), confirmed
    /// tracks without a point may be measured by single-camera rays.
    pub fn step<D: AsRef<[Point2<f64>]>>(
        &mut self,
        t_ns: u64,
        points: &[MatchedPoint],
        views: Option<(&Views<'_, D>, &UsedFn<'_>)>,
        stats: &mut FrameStats,
    ) {
        let q = self.cfg.acceleration_psd;
        for tr in &mut self.tracks {
            tr.filter.predict(dt_s(tr.t_ns, t_ns), q);
            tr.t_ns = t_ns;
            tr.measured = None;
            tr.was_body |= tr.body.is_some();
            tr.body = None;
            tr.point = NO_TRACK;
            tr.rays = false;
        }
        let n_tracks = self.tracks.len();
        let n_points = points.len().min(MAX_POINTS);
        let gate = self.cfg.gate_chi2;
        let sep2 = self.cfg.min_marker_separation * self.cfg.min_marker_separation;
        // Merged blobs: a point between two passing markers (known apart, predicted
        // closer than 6 separations) and between their predictions is their blobs merged in every
        // camera — a measurement of neither. Both coast through; it starts no track.
        let mut blob = [false; MAX_POINTS];
        let mut shadowed = [false; MAX_TRACKS];
        self.find_merged_blobs(t_ns, &points[..n_points], &mut blob, &mut shadowed);
        for (i, tr) in self.tracks.iter().enumerate() {
            for (j, p) in points.iter().take(n_points).enumerate() {
                let r = measurement_variance(&self.cfg, p);
                let d2 = tr.filter.mahalanobis2(&p.triangulation.point, r);
                // A point found from a track's prediction is that track's or nobody's.
                let other = p.track != 0 && p.track != tr.id;
                self.assignment.set(
                    i,
                    j,
                    if d2.is_finite() && !other && !blob[j] {
                        d2
                    } else {
                        gate
                    },
                );
            }
        }
        self.assignment
            .solve(n_tracks, n_points, gate, &mut self.row_to_col);
        let mut point_taken = blob;
        for &j in self.row_to_col.iter().take(n_tracks) {
            if j != UNASSIGNED {
                point_taken[j as usize] = true;
            }
        }
        // Second pass: confirmed tracks without a point take the nearest free point within
        // the marker separation (a biased measurement of the same marker), nearest pair
        // first.
        loop {
            let mut best: Option<(usize, usize, f64)> = None;
            for (i, tr) in self.tracks.iter().enumerate() {
                if !tr.confirmed() || self.row_to_col[i] != UNASSIGNED {
                    continue;
                }
                for (j, p) in points.iter().take(n_points).enumerate() {
                    if point_taken[j] {
                        continue;
                    }
                    let d2 = (p.triangulation.point - tr.filter.position).norm_squared();
                    if d2 <= sep2 && best.is_none_or(|(_, _, b)| d2 < b) {
                        best = Some((i, j, d2));
                    }
                }
            }
            let Some((i, j, _)) = best else { break };
            self.row_to_col[i] = j as u16;
            point_taken[j] = true;
        }
        // Third pass: confirmed tracks still without a point take single-camera rays.
        self.rays.clear();
        if let Some((v, used)) = views
            && self.cfg.max_single_view_frames > 0
        {
            self.find_rays(v, used);
        }
        let (m, n) = (self.cfg.confirm_hits, self.cfg.confirm_window);
        let max_shadowed = self.cfg.max_coast_frames;
        let window = if n >= 8 { u8::MAX } else { (1u8 << n) - 1 };
        for (i, tr) in self.tracks.iter_mut().enumerate() {
            let j = self.row_to_col[i];
            tr.history <<= 1;
            tr.age = tr.age.saturating_add(1);
            let p = (j != UNASSIGNED).then(|| &points[j as usize]);
            let r = p.map_or(0.0, |p| measurement_variance(&self.cfg, p));
            match p {
                // In the gate: a measurement.
                Some(p) if tr.filter.mahalanobis2(&p.triangulation.point, r) <= gate => {
                    tr.filter.update(&p.triangulation.point, r);
                    tr.history |= 1;
                    tr.last_hit_ns = t_ns;
                    tr.missed = 0;
                    tr.measured = Some((p.triangulation.rms_px, camera_mask(p)));
                    tr.point = j;
                    stats.assigned += 1;
                }
                // A second-pass point (a biased measurement of this marker): fused with
                // its variance inflated so that the innovation sits at the gate, and into
                // the position only — a ghost or a merged blob must not drag the
                // velocity, which is what carries the track through the next frames.
                Some(p) => {
                    let z = p.triangulation.point;
                    let d2 = tr.filter.mahalanobis2(&z, r);
                    let velocity = tr.filter.velocity;
                    tr.filter.update(&z, r * d2 / gate);
                    tr.filter.velocity = velocity;
                    tr.history |= 1;
                    tr.last_hit_ns = t_ns;
                    tr.missed = 0;
                    tr.measured = Some((p.triangulation.rms_px, camera_mask(p)));
                    tr.point = j;
                    stats.claimed += 1;
                }
                // Hidden in a merged blob with its neighbour: seen, if not measured, for
                // up to `max_coast_frames` frames more (`max_coast_ns` still holds).
                None if shadowed[i] && tr.shadowed < max_shadowed => {
                    tr.shadowed += 1;
                }
                None => tr.missed = tr.missed.saturating_add(1),
            }
            if p.is_some() {
                tr.single_view = 0;
                tr.shadowed = 0;
                tr.point_frames = tr.point_frames.saturating_add(1);
            }
        }
        // Single-view measurements of the tracks the points left.
        for u in &self.rays {
            let tr = &mut self.tracks[usize::from(u.track)];
            tr.filter.update_ray(&u.origin, &u.direction, u.r);
            if !tr.rays {
                tr.rays = true;
                tr.history |= 1;
                tr.last_hit_ns = t_ns;
                tr.missed = 0;
                tr.single_view = tr.single_view.saturating_add(1);
                stats.single_view += 1;
            }
            let mask =
                tr.measured.map_or(0, |m| m.1) | 1u32.checked_shl(u32::from(u.camera)).unwrap_or(0);
            // No reprojection residual exists for a ray (the point is put on it): report
            // the assumed detector noise rather than a perfect 0.
            tr.measured = Some((self.cfg.ray_sigma_px, mask));
        }
        // Confirmation, except for a duplicate sitting within the separation of a measured
        // confirmed track (it stays tentative and dies).
        for i in 0..self.tracks.len() {
            let tr = self.tracks[i];
            if tr.confirmed() || (tr.history & window).count_ones() < u32::from(m) {
                continue;
            }
            let duplicate = self.tracks.iter().any(|o| {
                o.confirmed()
                    && o.measured.is_some()
                    && (o.filter.position - tr.filter.position).norm_squared() <= sep2
            });
            if !duplicate {
                self.tracks[i].id = self.next_id;
                self.next_id = self.next_id.saturating_add(1);
                stats.confirmed += 1;
            }
        }
        // Neighbours: each measured confirmed track notes the nearest other one measured
        // apart in this frame, the marker it may pass next.
        let (near2, far2) = (4.0 * sep2, NEIGHBOUR_RADIUS_M * NEIGHBOUR_RADIUS_M);
        let max_coast = self.cfg.max_coast_ns;
        for a in 0..self.tracks.len() {
            let ta = &self.tracks[a];
            if !ta.confirmed() || ta.point == NO_TRACK {
                continue;
            }
            let nearest = self
                .tracks
                .iter()
                .filter(|tb| tb.confirmed() && tb.point != NO_TRACK && tb.id != ta.id)
                .map(|tb| {
                    (
                        tb.id,
                        (tb.filter.position - ta.filter.position).norm_squared(),
                    )
                })
                .filter(|&(_, d2)| d2 > near2 && d2 <= far2)
                .min_by(|x, y| x.1.total_cmp(&y.1));
            if let Some((id, _)) = nearest {
                self.tracks[a].neighbour = id;
                self.tracks[a].neighbour_ns = t_ns;
            }
        }
        // Merge: a coasting confirmed track on top of a measured one is the same marker;
        // the measured track goes on with the older ID.
        for c in 0..self.tracks.len() {
            let tc = self.tracks[c];
            // Only a track that just lost its point: one that coasted longer has drifted
            // with its prediction and may pass a different marker (or a ghost).
            if !tc.confirmed() || tc.merged || tc.measured.is_some() || tc.missed > MERGE_MAX_MISSED
            {
                continue;
            }
            let near = self.tracks.iter().enumerate().position(|(k, tn)| {
                k != c
                    && !tn.merged
                    && tn.point != NO_TRACK
                    && (tn.filter.position - tc.filter.position).norm_squared() <= 4.0 * sep2
            });
            if let Some(n) = near {
                let tn = self.tracks[n];
                if tn.confirmed() && tn.id < tc.id {
                    // The coasting one is the younger duplicate: drop it.
                    self.tracks[c].merged = true;
                } else {
                    // The measured one is the newcomer (it caught the point while the
                    // older track coasted): the older track takes its point — fused into
                    // the position only, its own velocity being the better one — and
                    // goes on; the newcomer is dropped.
                    let p = &points[tn.point as usize];
                    let r = measurement_variance(&self.cfg, p);
                    let tr = &mut self.tracks[c];
                    let d2 = tr.filter.mahalanobis2(&p.triangulation.point, r);
                    let velocity = tr.filter.velocity;
                    tr.filter
                        .update(&p.triangulation.point, r * (d2 / gate).max(1.0));
                    tr.filter.velocity = velocity;
                    tr.history |= 1;
                    tr.last_hit_ns = t_ns;
                    tr.missed = 0;
                    tr.measured = tn.measured;
                    tr.point = tn.point;
                    // Measured by a 3-D point now, not by rays.
                    tr.single_view = 0;
                    tr.point_frames = tr.point_frames.saturating_add(1);
                    tr.rays = false;
                    self.tracks[n].merged = true;
                }
            }
        }
        let max_missed = self.cfg.max_coast_frames;
        let max_single = self.cfg.max_single_view_frames;
        let before = self.tracks.len();
        self.tracks.retain(|tr| {
            if tr.merged {
                false
            } else if tr.confirmed() {
                t_ns - tr.last_hit_ns <= max_coast
                    && tr.missed <= max_missed
                    && tr.single_view <= max_single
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
            // A duplicate of a marker already tracked (or born this frame) starts nothing.
            let z = p.triangulation.point;
            if self
                .tracks
                .iter()
                .any(|tr| (tr.filter.position - z).norm_squared() <= sep2)
            {
                stats.duplicates += 1;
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
                missed: 0,
                merged: false,
                history: 1,
                neighbour: 0,
                neighbour_ns: 0,
                shadowed: 0,
                age: 1,
                measured: Some((p.triangulation.rms_px, camera_mask(p))),
                body: None,
                point: j as u16,
                single_view: 0,
                point_frames: 1,
                rays: false,
                was_body: false,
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

    /// Flags in `blob` the points that are two passing markers' merged blobs: for each
    /// pair of confirmed tracks known apart ([`known_apart`]) and predicted closer than
    /// six separations (ten once hidden in a blob), a point between their predictions: in the middle 60 % of the
    /// segment joining them, less than half its length from it, and the only point near
    /// them (two points there are the two markers resolved). (A marker seen while its
    /// neighbour is hidden makes a point near its own prediction, not between; a real
    /// point taken for a blob costs one frame of coasting, a blob taken for a point can
    /// swap two IDs.)
    fn find_merged_blobs(
        &self,
        t_ns: u64,
        points: &[MatchedPoint],
        blob: &mut [bool],
        shadowed: &mut [bool],
    ) {
        let sep = self.cfg.min_marker_separation;
        let max_coast = self.cfg.max_coast_ns;
        for (a, ta) in self.tracks.iter().enumerate() {
            if !ta.confirmed() || ta.neighbour == 0 {
                continue;
            }
            for (b, tb) in self.tracks.iter().enumerate().skip(a + 1) {
                if !tb.confirmed() || !known_apart(ta, tb, t_ns, max_coast) {
                    continue;
                }
                let (pa, pb) = (ta.filter.position, tb.filter.position);
                let d = (pa - pb).norm();
                // Hysteresis: a pair already hidden in a blob stays a pair further out (their
                // coasting predictions part faster than the blob resolves).
                let reach = if ta.shadowed > 0 || tb.shadowed > 0 {
                    10.0
                } else {
                    6.0
                };
                if d >= reach * sep {
                    continue;
                }
                let u = (pb - pa) / d;
                let mid = nalgebra::center(&pa, &pb);
                let mut between = None;
                let mut nearby = 0;
                for (j, p) in points.iter().enumerate() {
                    let z = p.triangulation.point;
                    if (z - mid).norm() <= 0.5 * d + 2.0 * sep {
                        nearby += 1;
                    }
                    let w = z - pa;
                    let along = w.dot(&u);
                    let across = (w - u * along).norm();
                    if (0.2 * d..=0.8 * d).contains(&along) && across < 0.5 * d {
                        between = Some(j);
                    }
                }
                // One point for two markers; two points near them are both resolved.
                if let (Some(j), 1) = (between, nearby) {
                    blob[j] = true;
                    shadowed[a] = true;
                    shadowed[b] = true;
                }
            }
        }
    }

    /// Fills `self.rays`: for each confirmed track without a point (`row_to_col`), per
    /// camera, the nearest unused detection whose ray passes the gate; a detection two
    /// tracks want goes to the one it fits better.
    fn find_rays<D: AsRef<[Point2<f64>]>>(&mut self, views: &Views<'_, D>, used: &UsedFn<'_>) {
        let gate = self.cfg.ray_gate_chi2;
        let sigma_px = self.cfg.ray_sigma_px;
        let excl_px = self.cfg.ray_exclusion_px;
        let wants_rays = |i: usize, tr: &Track| {
            tr.confirmed()
                && !tr.was_body
                && tr.point_frames >= MIN_POINT_FRAMES_FOR_RAYS
                && self.row_to_col[i] == UNASSIGNED
        };
        if !self
            .tracks
            .iter()
            .enumerate()
            .any(|(i, tr)| wants_rays(i, tr))
        {
            return;
        }
        let n_cams = views.cameras.len().min(MAX_VIEWS);
        for (c, cam) in views.cameras.iter().enumerate().take(n_cams) {
            for (k, tr) in self.tracks.iter().enumerate() {
                self.projections[c][k] = project_quiet(cam, &tr.filter.position);
            }
        }
        'tracks: for (i, tr) in self.tracks.iter().enumerate() {
            if !wants_rays(i, tr) {
                continue;
            }
            for (c, (cam, dets)) in views
                .cameras
                .iter()
                .zip(views.detections)
                .enumerate()
                .take(MAX_VIEWS)
            {
                let Some(px) = self.projections[c][i] else {
                    continue;
                };
                if !cam.in_image(px) {
                    continue;
                }
                let f = cam.intrinsics().fx().max(cam.intrinsics().fy());
                let mut best: Option<RayUpdate> = None;
                for (k, d) in dets.as_ref().iter().enumerate() {
                    if (d - px).norm_squared() > RAY_SEARCH_PX * RAY_SEARCH_PX || used(c, k) {
                        continue;
                    }
                    // A detection near another track's projection may be both markers'
                    // merged blob, whose ray passes between them: it is nobody's ray.
                    let crowded = self.projections[c][..self.tracks.len()]
                        .iter()
                        .enumerate()
                        .any(|(o, q)| {
                            o != i && q.is_some_and(|q| (q - d).norm_squared() <= excl_px * excl_px)
                        });
                    if crowded {
                        continue;
                    }
                    let Ok(ray) = cam.ray(*d) else { continue };
                    let depth = (tr.filter.position - ray.origin).dot(&ray.direction);
                    if !(depth > 0.0) {
                        continue;
                    }
                    let s = sigma_px * depth / f;
                    let r = s * s;
                    let d2 = tr.filter.ray_mahalanobis2(&ray.origin, &ray.direction, r);
                    if d2 <= gate && best.is_none_or(|b| d2 < b.d2) {
                        best = Some(RayUpdate {
                            track: i as u16,
                            camera: c as u16,
                            detection: k as u16,
                            d2,
                            origin: ray.origin,
                            direction: ray.direction.into_inner(),
                            r,
                        });
                    }
                }
                if let Some(b) = best {
                    if self.rays.is_full() {
                        // Still resolve the conflicts among the rays found.
                        break 'tracks;
                    }
                    self.rays.push(b);
                }
            }
        }
        // A detection claimed by two tracks: the better fit keeps it (ties: lower slot).
        let n = self.rays.len();
        let mut keep = [true; MAX_RAY_UPDATES];
        for (a, k) in keep.iter_mut().enumerate().take(n) {
            let x = &self.rays[a];
            *k = !self.rays.iter().enumerate().any(|(b, y)| {
                a != b
                    && x.camera == y.camera
                    && x.detection == y.detection
                    && (y.d2, y.track) < (x.d2, x.track)
            });
        }
        let mut k = 0;
        self.rays.retain(|_| {
            k += 1;
            keep[k - 1]
        });
    }

    /// `(camera, detection)` of every single-view ray taken this frame.
    pub fn ray_detections(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.rays
            .iter()
            .map(|u| (usize::from(u.camera), usize::from(u.detection)))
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
            if tr.rays {
                flags.insert(PointFlags::RAYS);
            }
            let (error_px, camera_mask) = tr.measured.unwrap_or((0.0, 0));
            out.push(PointOutput {
                id: tr.id,
                position: tr.filter.position,
                velocity: tr.filter.velocity,
                sigma: tr.filter.variance().sqrt(),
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

//! The tracker: persistent point IDs and rigid-body poses from each frame's 3-D points.
//!
//! Pure and deterministic: the same sequence of [`Tracker::update`] calls gives
//! bit-identical [`TrackerOutput`]s. No allocation per frame: tracks, assignment buffers
//! and outputs have fixed capacities ([`MAX_TRACKS`], [`MAX_POINTS`], [`MAX_BODIES`]) and
//! are allocated once by [`Tracker::new`].
//!
//! Per frame (stamp `t_ns`, the frame set's mid-exposure time, strictly increasing):
//! 1. [`points`]: constant-velocity Kalman tracks ([`kalman`]) predicted to `t_ns`,
//!    optimal gated assignment ([`assignment`]), M-of-N confirmation, coasting,
//!    re-identification and deletion.
//! 2. [`rigid_body`]: each body labels free points (seeded by its predicted pose, else a
//!    full distance-consistency search) and gets a Kabsch pose; failing that, the
//!    [`fallback`] refines the predicted pose from 2-D detections (rays) and the few
//!    labelled 3-D markers; failing that, it coasts on its prediction.
//! 3. Output: points sorted by ID (body members flagged), then the bodies.
//!
//! [`Tracker::predict_at`] gives every track's predicted position at a later stamp, for
//! ROI detection in the next frame.
//!
//! ```
//! use ocellus_engine::tracker::{Tracker, TrackerConfig, TrackerOutput, Predictions};
//! let mut tracker = Tracker::new(TrackerConfig::default(), &[])?;
//! let mut out = TrackerOutput::default();
//! tracker.update(1_000_000_000, &[], &mut out)?; // stamp in ns, this frame's points
//! let mut next = Predictions::new();
//! tracker.predict_at(1_010_000_000, &mut next); // for ROI detection in the next frame
//! assert!(out.points.is_empty() && next.is_empty());
//! # Ok::<(), ocellus_engine::tracker::TrackerError>(())
//! ```

pub mod assignment;
pub mod config;
pub mod error;
pub mod fallback;
pub mod kalman;
pub mod output;
pub mod points;
pub mod rigid_body;

#[cfg(test)]
mod tests;

use arrayvec::ArrayVec;
use nalgebra::{Point2, Point3};
use ocellus_triangulate::camera::CameraModel;
use ocellus_triangulate::correspondence::{MAX_DETECTIONS_PER_CAMERA, MatchedPoint};
use ocellus_triangulate::dlt::MAX_VIEWS;

pub use config::{BodySettings, FallbackSettings, RigidBodyConfig, TrackerConfig};
pub use error::TrackerError;
pub use output::{
    BodyMarker, BodyOutput, FrameStats, PointFlags, PointOutput, PoseSource, PredictedPoint,
    Predictions, TrackerOutput,
};
pub use rigid_body::{MAX_BODY_MARKERS, RigidBodyModel};

use assignment::{Assignment, UNASSIGNED};
use fallback::{MAX_RAYS, MarkerObservation, PosePrior, RayObservation};
use points::{PointTracker, camera_mask, measurement_variance};
use rigid_body::{BodyState, Labels};

/// Most live tracks (tentative, confirmed and coasting). 64: ~4× a full-body marker set
/// plus a few rigid bodies; the assignment stays well under a millisecond.
pub const MAX_TRACKS: usize = 64;
/// Most 3-D points per frame.
pub const MAX_POINTS: usize = assignment::MAX_DIM;
/// Most rigid bodies.
pub const MAX_BODIES: usize = 8;

/// The frame's cameras and their raw-pixel detections, for the ray fallback. The
/// detection indices in [`MatchedPoint::views`] refer to these lists; detections used by
/// a 3-D point are not used again by the fallback.
#[derive(Debug, Clone, Copy)]
pub struct Views<'a, D> {
    /// The cameras, in the order of the camera indices of the points.
    pub cameras: &'a [CameraModel],
    /// One list of raw (distorted) pixel detections per camera.
    pub detections: &'a [D],
}

/// Words of the per-camera "detection used" bitset.
const USED_WORDS: usize = MAX_DETECTIONS_PER_CAMERA.div_ceil(64);

/// Reused per-frame buffers.
#[derive(Debug, Clone)]
struct Scratch {
    positions: ArrayVec<Point3<f64>, MAX_POINTS>,
    claimed: [bool; MAX_POINTS],
    membership: [Option<BodyMarker>; MAX_POINTS],
    candidates: ArrayVec<u16, MAX_POINTS>,
    used: Vec<u64>,
    rays: ArrayVec<RayObservation, MAX_RAYS>,
    markers_3d: ArrayVec<MarkerObservation, MAX_BODY_MARKERS>,
    seed: Assignment,
    row_to_col: [u16; MAX_BODY_MARKERS],
}

#[derive(Debug, Clone)]
struct Body {
    model: RigidBodyModel,
    state: BodyState,
}

/// The tracker of one session.
#[derive(Debug, Clone)]
pub struct Tracker {
    config: TrackerConfig,
    points: PointTracker,
    bodies: ArrayVec<Body, MAX_BODIES>,
    last_t_ns: Option<u64>,
    scratch: Box<Scratch>,
}

impl Tracker {
    /// Validates the configuration and the rigid-body definitions (IDs and names unique,
    /// geometry per [`RigidBodyModel::new`]) and allocates every buffer.
    pub fn new(
        config: TrackerConfig,
        rigid_bodies: &[RigidBodyConfig],
    ) -> Result<Self, TrackerError> {
        config.validate()?;
        if rigid_bodies.len() > MAX_BODIES {
            return Err(TrackerError::TooManyBodies {
                bodies: rigid_bodies.len(),
            });
        }
        let mut bodies = ArrayVec::new();
        for (i, b) in rigid_bodies.iter().enumerate() {
            if let Some(other) = rigid_bodies[..i]
                .iter()
                .find(|o| o.id == b.id || o.name == b.name)
            {
                return Err(TrackerError::InvalidBody {
                    name: b.name.clone(),
                    id: b.id,
                    reason: format!(
                        "ID or name already used by body '{}' (id {})",
                        other.name, other.id
                    ),
                });
            }
            bodies.push(Body {
                model: RigidBodyModel::new(b, config.bodies.distance_tolerance)?,
                state: BodyState::default(),
            });
        }
        Ok(Tracker {
            points: PointTracker::new(&config),
            config,
            bodies,
            last_t_ns: None,
            scratch: Box::new(Scratch {
                positions: ArrayVec::new(),
                claimed: [false; MAX_POINTS],
                membership: [None; MAX_POINTS],
                candidates: ArrayVec::new(),
                used: vec![0; MAX_VIEWS * USED_WORDS],
                rays: ArrayVec::new(),
                markers_3d: ArrayVec::new(),
                seed: Assignment::new(),
                row_to_col: [UNASSIGNED; MAX_BODY_MARKERS],
            }),
        })
    }

    /// The configuration in use.
    pub fn config(&self) -> &TrackerConfig {
        &self.config
    }

    /// The rigid-body models, in definition order.
    pub fn bodies(&self) -> impl Iterator<Item = &RigidBodyModel> {
        self.bodies.iter().map(|b| &b.model)
    }

    /// Tracks one frame of 3-D points (no ray fallback: bodies without a Kabsch pose
    /// coast). See [`Tracker::update_with_views`].
    pub fn update(
        &mut self,
        t_ns: u64,
        points: &[MatchedPoint],
        out: &mut TrackerOutput,
    ) -> Result<(), TrackerError> {
        self.update_impl::<&[Point2<f64>]>(t_ns, points, None, out)
    }

    /// Tracks one frame: `points` are the frame's 3-D points (from
    /// [`ocellus_triangulate::correspondence::Matcher`]), `views` the cameras and the raw
    /// detections the points were made from (for the ray fallback). Invalid input is an
    /// error and leaves the tracker as it was.
    pub fn update_with_views<D: AsRef<[Point2<f64>]>>(
        &mut self,
        t_ns: u64,
        points: &[MatchedPoint],
        views: &Views<'_, D>,
        out: &mut TrackerOutput,
    ) -> Result<(), TrackerError> {
        self.update_impl(t_ns, points, Some(views), out)
    }

    /// Every live track's predicted position at `t_ns` (sorted by ID, tentative last), for
    /// ROI detection; does not change the tracker.
    pub fn predict_at(&self, t_ns: u64, out: &mut Predictions) {
        self.points.predict_at(t_ns, out);
    }

    fn validate<D: AsRef<[Point2<f64>]>>(
        &self,
        t_ns: u64,
        points: &[MatchedPoint],
        views: Option<&Views<'_, D>>,
    ) -> Result<(), TrackerError> {
        if let Some(previous_ns) = self.last_t_ns
            && t_ns <= previous_ns
        {
            return Err(TrackerError::TimeNotIncreasing { t_ns, previous_ns });
        }
        if points.len() > MAX_POINTS {
            return Err(TrackerError::TooManyPoints {
                points: points.len(),
            });
        }
        let n_cams = match views {
            Some(v) => {
                if v.cameras.len() != v.detections.len() || v.cameras.len() > MAX_VIEWS {
                    return Err(TrackerError::ViewCount {
                        lists: v.detections.len(),
                        cameras: v.cameras.len(),
                    });
                }
                for (c, d) in v.detections.iter().enumerate() {
                    let d = d.as_ref();
                    if d.len() > MAX_DETECTIONS_PER_CAMERA {
                        return Err(TrackerError::TooManyDetections {
                            camera: c,
                            count: d.len(),
                        });
                    }
                    if let Some((index, p)) = d
                        .iter()
                        .enumerate()
                        .find(|(_, p)| !(p.x.is_finite() && p.y.is_finite()))
                    {
                        return Err(TrackerError::NonFiniteDetection {
                            camera: c,
                            index,
                            u: p.x,
                            v: p.y,
                        });
                    }
                }
                v.cameras.len()
            }
            None => 32,
        };
        for (index, p) in points.iter().enumerate() {
            let x = &p.triangulation.point;
            let rms = p.triangulation.rms_px;
            if !(x.iter().all(|v| v.is_finite()) && rms.is_finite()) {
                return Err(TrackerError::NonFinitePoint {
                    index,
                    x: x.x,
                    y: x.y,
                    z: x.z,
                    rms_px: rms,
                });
            }
            if let Some(&(camera, _)) = p.views.iter().find(|(c, _)| usize::from(*c) >= n_cams) {
                return Err(TrackerError::CameraOutOfRange {
                    index,
                    camera,
                    cameras: n_cams,
                });
            }
        }
        Ok(())
    }

    fn update_impl<D: AsRef<[Point2<f64>]>>(
        &mut self,
        t_ns: u64,
        points: &[MatchedPoint],
        views: Option<&Views<'_, D>>,
        out: &mut TrackerOutput,
    ) -> Result<(), TrackerError> {
        self.validate(t_ns, points, views)?;
        let dt = self.last_t_ns.map_or(0.0, |p| (t_ns - p) as f64 * 1e-9);
        self.last_t_ns = Some(t_ns);
        out.t_ns = t_ns;
        out.stats = FrameStats::default();
        out.bodies.clear();
        let s = &mut *self.scratch;
        if let Some(v) = views {
            s.used[..v.cameras.len() * USED_WORDS].fill(0);
            for p in points {
                for &(c, i) in &p.views {
                    let (c, i) = (usize::from(c), usize::from(i));
                    if i < MAX_DETECTIONS_PER_CAMERA {
                        s.used[c * USED_WORDS + i / 64] |= 1u64 << (i % 64);
                    }
                }
            }
        }
        {
            let used = &s.used;
            let is_used =
                |c: usize, i: usize| used[c * USED_WORDS + i / 64] & (1u64 << (i % 64)) != 0;
            self.points.step(
                t_ns,
                points,
                views.map(|v| (v, &is_used as _)),
                &mut out.stats,
            );
        }
        // A detection a free track took as its ray is not a rigid body's ray as well.
        if views.is_some() {
            for (c, i) in self.points.ray_detections() {
                if i < MAX_DETECTIONS_PER_CAMERA {
                    s.used[c * USED_WORDS + i / 64] |= 1u64 << (i % 64);
                }
            }
        }

        s.positions.clear();
        s.positions
            .extend(points.iter().map(|p| p.triangulation.point));
        s.claimed.fill(false);
        s.membership.fill(None);
        for body in &mut self.bodies {
            let o = track_body(&self.config, body, t_ns, dt, points, views, s);
            out.bodies.push(o);
        }
        for (j, m) in s.membership.iter().enumerate().take(points.len()) {
            if let (Some(m), Some(slot)) = (m, self.points.track_of_point(j)) {
                self.points.set_body(slot, *m);
            }
        }
        self.points.write(&mut out.points);
        Ok(())
    }
}

/// Labels, fits and filters one body; marks the points it claims in `s`.
fn track_body<D: AsRef<[Point2<f64>]>>(
    cfg: &TrackerConfig,
    body: &mut Body,
    frame_t: u64,
    dt: f64,
    points: &[MatchedPoint],
    views: Option<&Views<'_, D>>,
    s: &mut Scratch,
) -> BodyOutput {
    let bs = &cfg.bodies;
    let model = &body.model;
    let state = &mut body.state;
    state.predict(frame_t, bs.acceleration_psd);
    let n_markers = model.markers().len();
    s.candidates.clear();
    s.candidates
        .extend((0..points.len().min(MAX_POINTS) as u16).filter(|&j| !s.claimed[j as usize]));

    // 1. Seeded labelling from the predicted pose.
    let mut seeded: Labels = [None; MAX_BODY_MARKERS];
    if state.active && state.fixed_last_frame && !s.candidates.is_empty() {
        let (r, t) = state.pose();
        for (k, m) in model.markers().iter().enumerate() {
            let x = r * m + t;
            for (ci, &j) in s.candidates.iter().enumerate() {
                s.seed
                    .set(k, ci, (s.positions[j as usize] - x).norm_squared());
            }
        }
        s.seed.solve(
            n_markers,
            s.candidates.len(),
            bs.seed_gate * bs.seed_gate,
            &mut s.row_to_col,
        );
        for (k, l) in seeded.iter_mut().enumerate().take(n_markers) {
            let c = s.row_to_col[k];
            if c != UNASSIGNED {
                *l = Some(s.candidates[c as usize]);
            }
        }
    }
    let accept = |labels: Labels, s: &Scratch| {
        rigid_body::fit(model, &labels, &s.positions)
            .filter(|f| f.rms <= bs.max_residual)
            .map(|f| (labels, f))
    };
    let mut kabsch_fit = None;
    if rigid_body::count(&seeded) >= bs.min_markers {
        kabsch_fit = accept(seeded, s);
    }
    // 2. Full search.
    if kabsch_fit.is_none() {
        kabsch_fit = rigid_body::search(model, &s.positions, &s.candidates, bs)
            .and_then(|labels| accept(labels, s));
    }
    let v_var = cfg.initial_velocity_sigma * cfg.initial_velocity_sigma;
    let sigma2 = cfg.measurement_sigma * cfg.measurement_sigma;
    let claim = |labels: &Labels, s: &mut Scratch| -> u32 {
        let mut mask = 0;
        for (k, l) in labels.iter().enumerate() {
            if let Some(j) = l {
                s.claimed[*j as usize] = true;
                s.membership[*j as usize] = Some(BodyMarker {
                    body_id: model.id(),
                    marker: k as u8,
                });
                mask |= camera_mask(&points[*j as usize]);
            }
        }
        mask
    };
    if let Some((labels, f)) = kabsch_fit {
        let n = rigid_body::count(&labels);
        let r = (sigma2 + f.rms * f.rms) / n as f64;
        state.update(&f.r_world_body, &f.t_world_body, r, dt, v_var, bs);
        state.fixed_last_frame = true;
        state.missed = 0;
        let mask = claim(&labels, s);
        return body_output(model, state, f.rms, n as u8, mask, PoseSource::Kabsch);
    }

    // 3. Ray fallback from the prediction.
    let recent = state.active
        && frame_t - state.last_fix_ns <= cfg.max_coast_ns
        && state.missed < cfg.max_coast_frames;
    if let (true, true, Some(v)) = (recent, bs.fallback.enabled, views) {
        let (r_pred, t_pred) = state.pose();
        let prior = PosePrior {
            r_world_body: r_pred,
            t_world_body: t_pred,
            sigma_t: state.filter.variance().sqrt().max(cfg.measurement_sigma),
            sigma_rad: bs.fallback.prior_sigma_rad,
        };
        s.markers_3d.clear();
        for (k, l) in seeded.iter().enumerate() {
            if let Some(j) = l {
                let p = &points[*j as usize];
                s.markers_3d.push(MarkerObservation {
                    marker: k as u8,
                    position: p.triangulation.point,
                    sigma: measurement_variance(cfg, p).sqrt(),
                });
            }
        }
        s.rays.clear();
        let used = &s.used;
        fallback::associate(
            model.markers(),
            &seeded,
            &prior,
            v,
            |c, i| used[c * USED_WORDS + i / 64] & (1u64 << (i % 64)) != 0,
            &bs.fallback,
            &mut s.rays,
        );
        let mut seen = [false; MAX_BODY_MARKERS];
        for m in &s.markers_3d {
            seen[m.marker as usize] = true;
        }
        let mut ray_mask = 0u32;
        for r in &s.rays {
            seen[r.marker as usize] = true;
            ray_mask |= 1u32 << r.camera;
        }
        let n_seen = seen.iter().filter(|&&b| b).count();
        let fit = if n_seen >= bs.fallback.min_markers {
            fallback::refine(
                model.markers(),
                &s.markers_3d,
                &s.rays,
                &prior,
                bs.fallback.max_iterations,
            )
            .filter(|f| f.residual <= bs.max_residual)
        } else {
            None
        };
        if let Some(f) = fit {
            state.update(
                &f.r_world_body,
                &f.t_world_body,
                f.position_variance.max(1e-12),
                dt,
                v_var,
                bs,
            );
            state.fixed_last_frame = true;
            state.missed = 0;
            let mask = claim(&seeded, s) | ray_mask;
            return body_output(
                model,
                state,
                f.residual,
                n_seen as u8,
                mask,
                PoseSource::RayFallback,
            );
        }
    }
    state.fixed_last_frame = false;
    state.missed = state.missed.saturating_add(1);
    if recent {
        return body_output(model, state, 0.0, 0, 0, PoseSource::Predicted);
    }
    state.active = false;
    body_output(model, state, 0.0, 0, 0, PoseSource::Lost)
}

fn body_output(
    model: &RigidBodyModel,
    state: &BodyState,
    residual: f64,
    markers_used: u8,
    camera_mask: u32,
    source: PoseSource,
) -> BodyOutput {
    BodyOutput {
        id: model.id(),
        position: state.filter.position,
        velocity: state.filter.velocity,
        orientation: state.orientation,
        angular_velocity: state.angular_velocity,
        residual,
        markers_used,
        camera_mask,
        source,
    }
}

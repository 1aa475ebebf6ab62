//! Rigid bodies: the marker model, labelling of free 3-D points, and the pose filter.
//!
//! **Labelling.** When the body was tracked in the previous frame, its predicted pose
//! places every model marker in the world; each takes the nearest free point within
//! [`BodySettings::seed_gate`] (an optimal assignment, so two markers never take one
//! point). When that labels fewer than `min_markers` or the Kabsch residual fails, a
//! **full search** runs: an interpretation tree over (marker → point or "missing"),
//! depth-first, pruned by distance consistency — every pair of labelled markers must be
//! as far apart as in the model within [`BodySettings::distance_tolerance`] — and by the
//! best count found so far. The labelling with the most markers wins, ties go to the
//! smallest sum of squared distance errors. The tree visits at most `max_search_nodes`
//! nodes. A labelling of `min_markers` or more goes through
//! [`ocellus_triangulate::registration::kabsch`]; its RMS residual must be within `max_residual`.
//!
//! **Pose filter.** The body origin runs the same constant-velocity Kalman filter as the
//! point tracks. The orientation runs an α-β filter on SO(3) — honest about what it is:
//! fixed gains, not a Kalman filter. With angular velocity `ω` (world frame):
//!
//! ```text
//! predict:  q⁻ = exp(ω·dt) ⊗ q
//! update:   δ = log(q_meas ⊗ (q⁻)⁻¹)      (rotation vector, world frame)
//!           q = exp(α·δ) ⊗ q⁻,   ω ← ω + β·δ/dt
//! ```

use arrayvec::ArrayVec;
use nalgebra::{Point3, Rotation3, UnitQuaternion, Vector3};
use ocellus_triangulate::registration::{RigidPose, kabsch};

use super::config::{BodySettings, RigidBodyConfig};
use super::error::TrackerError;
use super::kalman::CvFilter;

pub use crate::wire::MAX_BODY_MARKERS;

/// Marker → point index labelling, `None` where missing.
pub type Labels = [Option<u16>; MAX_BODY_MARKERS];

/// A validated rigid-body model.
#[derive(Debug, Clone, PartialEq)]
pub struct RigidBodyModel {
    id: u32,
    name: String,
    markers: ArrayVec<Point3<f64>, MAX_BODY_MARKERS>,
    /// Pairwise model distances.
    dist: [[f64; MAX_BODY_MARKERS]; MAX_BODY_MARKERS],
}

impl RigidBodyModel {
    /// Validates a definition: 3 to [`MAX_BODY_MARKERS`] finite markers, not collinear,
    /// every pair further apart than `2 · distance_tolerance` (closer pairs cannot be told
    /// apart).
    pub fn new(cfg: &RigidBodyConfig, distance_tolerance: f64) -> Result<Self, TrackerError> {
        let bad = |reason: String| TrackerError::InvalidBody {
            name: cfg.name.clone(),
            id: cfg.id,
            reason,
        };
        if cfg.name.is_empty() {
            return Err(bad("name is empty".into()));
        }
        if cfg.markers.len() < 3 || cfg.markers.len() > MAX_BODY_MARKERS {
            return Err(bad(format!(
                "{} markers; a body needs 3 to {MAX_BODY_MARKERS}",
                cfg.markers.len()
            )));
        }
        let mut markers = ArrayVec::new();
        for (i, m) in cfg.markers.iter().enumerate() {
            if !m.iter().all(|v| v.is_finite()) {
                return Err(bad(format!("marker {i} {m:?} is not finite")));
            }
            markers.push(Point3::new(m[0], m[1], m[2]));
        }
        let mut dist = [[0.0; MAX_BODY_MARKERS]; MAX_BODY_MARKERS];
        for i in 0..markers.len() {
            for j in 0..markers.len() {
                let d = (markers[i] - markers[j]).norm();
                dist[i][j] = d;
                if i < j && !(d > 2.0 * distance_tolerance) {
                    return Err(bad(format!(
                        "markers {i} and {j} are {d} apart, not more than 2 × \
                         distance_tolerance ({distance_tolerance})"
                    )));
                }
            }
        }
        if let Err(e) = kabsch(&markers, &markers, None) {
            return Err(bad(format!("marker geometry is degenerate: {e}")));
        }
        Ok(RigidBodyModel {
            id: cfg.id,
            name: cfg.name.clone(),
            markers,
            dist,
        })
    }

    /// The body's ID.
    pub fn id(&self) -> u32 {
        self.id
    }

    /// The body's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Marker positions, body frame.
    pub fn markers(&self) -> &[Point3<f64>] {
        &self.markers
    }

    /// Distance between markers `i` and `j` in the model.
    pub fn distance(&self, i: usize, j: usize) -> f64 {
        self.dist[i][j]
    }
}

/// Number of labelled markers.
pub fn count(labels: &Labels) -> usize {
    labels.iter().filter(|l| l.is_some()).count()
}

/// Kabsch on the labelled markers; `None` for fewer than 3 or degenerate geometry.
pub fn fit(model: &RigidBodyModel, labels: &Labels, points: &[Point3<f64>]) -> Option<RigidPose> {
    let mut m: ArrayVec<Point3<f64>, MAX_BODY_MARKERS> = ArrayVec::new();
    let mut o: ArrayVec<Point3<f64>, MAX_BODY_MARKERS> = ArrayVec::new();
    for (k, l) in labels.iter().enumerate().take(model.markers.len()) {
        if let Some(j) = l {
            m.push(model.markers[k]);
            o.push(*points.get(*j as usize)?);
        }
    }
    if m.len() < 3 {
        return None;
    }
    kabsch(&m, &o, None).ok()
}

/// Interpretation-tree search state.
struct Search<'a> {
    model: &'a RigidBodyModel,
    points: &'a [Point3<f64>],
    candidates: &'a [u16],
    tol: f64,
    budget: usize,
    nodes: usize,
    cur: [u16; MAX_BODY_MARKERS],
    best: [u16; MAX_BODY_MARKERS],
    best_n: usize,
    best_err: f64,
}

const MISSING: u16 = u16::MAX;

impl Search<'_> {
    fn dfs(&mut self, k: usize, n: usize, err: f64) {
        let k_total = self.model.markers.len();
        if self.nodes >= self.budget {
            return;
        }
        self.nodes += 1;
        if k == k_total {
            if n > self.best_n || (n == self.best_n && err < self.best_err) {
                self.best = self.cur;
                self.best_n = n;
                self.best_err = err;
            }
            return;
        }
        if n + (k_total - k) < self.best_n {
            return;
        }
        for &c in self.candidates {
            if self.cur[..k].contains(&c) {
                continue;
            }
            let pc = self.points[c as usize];
            let mut e = 0.0;
            let mut ok = true;
            for i in 0..k {
                let ci = self.cur[i];
                if ci == MISSING {
                    continue;
                }
                let d = (pc - self.points[ci as usize]).norm() - self.model.dist[i][k];
                if !(d.abs() <= self.tol) {
                    ok = false;
                    break;
                }
                e += d * d;
            }
            if ok {
                self.cur[k] = c;
                self.dfs(k + 1, n + 1, err + e);
            }
        }
        self.cur[k] = MISSING;
        self.dfs(k + 1, n, err);
    }
}

/// Full search: the most consistent labelling of `candidates` (indices into `points`)
/// with at least `min_markers` markers, or `None`.
pub fn search(
    model: &RigidBodyModel,
    points: &[Point3<f64>],
    candidates: &[u16],
    settings: &BodySettings,
) -> Option<Labels> {
    let mut s = Search {
        model,
        points,
        candidates,
        tol: settings.distance_tolerance,
        budget: settings.max_search_nodes,
        nodes: 0,
        cur: [MISSING; MAX_BODY_MARKERS],
        best: [MISSING; MAX_BODY_MARKERS],
        best_n: settings.min_markers,
        best_err: f64::INFINITY,
    };
    // `best_n` starts at `min_markers`, so only labellings that large are recorded.
    s.dfs(0, 0, 0.0);
    if s.best_err.is_finite() {
        let mut labels = [None; MAX_BODY_MARKERS];
        for (l, &b) in labels.iter_mut().zip(&s.best) {
            *l = (b != MISSING).then_some(b);
        }
        Some(labels)
    } else {
        None
    }
}

/// The pose state of one body.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyState {
    /// Whether the body has been acquired and not lost since.
    pub active: bool,
    /// Body-origin filter.
    pub filter: CvFilter,
    /// `r_world_body`.
    pub orientation: UnitQuaternion<f64>,
    /// Angular velocity, world frame, rad/s.
    pub angular_velocity: Vector3<f64>,
    /// Stamp of the state.
    pub t_ns: u64,
    /// Stamp of the last measured pose (Kabsch or fallback).
    pub last_fix_ns: u64,
    /// Whether the previous frame had a measured pose (enables seeded labelling).
    pub fixed_last_frame: bool,
    /// Frames in a row without a pose fix.
    pub missed: u32,
}

impl Default for BodyState {
    fn default() -> Self {
        BodyState {
            active: false,
            filter: CvFilter::new(Point3::origin(), 0.0, 0.0),
            orientation: UnitQuaternion::identity(),
            angular_velocity: Vector3::zeros(),
            t_ns: 0,
            last_fix_ns: 0,
            fixed_last_frame: false,
            missed: 0,
        }
    }
}

impl BodyState {
    /// Predicts the state to `t_ns` (no-op when inactive).
    pub fn predict(&mut self, t_ns: u64, q: f64) {
        let dt = super::points::dt_s(self.t_ns, t_ns);
        self.t_ns = t_ns;
        if !self.active {
            return;
        }
        self.filter.predict(dt, q);
        self.orientation =
            UnitQuaternion::from_scaled_axis(self.angular_velocity * dt) * self.orientation;
        self.t_ns = t_ns;
    }

    /// The predicted pose as a rotation and translation.
    pub fn pose(&self) -> (Rotation3<f64>, Vector3<f64>) {
        (
            self.orientation.to_rotation_matrix(),
            self.filter.position.coords,
        )
    }

    /// Measurement update, at the stamp of the last [`BodyState::predict`], with a pose
    /// whose origin has per-axis variance `r`; `dt` is the step since the previous frame
    /// (s) and `v_var` the velocity variance of a new acquisition.
    pub fn update(
        &mut self,
        r_world_body: &Rotation3<f64>,
        t_world_body: &Vector3<f64>,
        r: f64,
        dt: f64,
        v_var: f64,
        settings: &BodySettings,
    ) {
        let q_meas = UnitQuaternion::from_rotation_matrix(r_world_body);
        let z = Point3::from(*t_world_body);
        if !self.active {
            self.active = true;
            self.filter = CvFilter::new(z, r, v_var);
            self.orientation = q_meas;
            self.angular_velocity = Vector3::zeros();
        } else {
            self.filter.update(&z, r);
            let delta = (q_meas * self.orientation.inverse()).scaled_axis();
            self.orientation = UnitQuaternion::from_scaled_axis(delta * settings.orientation_gain)
                * self.orientation;
            if dt > 0.0 {
                self.angular_velocity += delta * (settings.angular_rate_gain / dt);
            }
        }
        self.last_fix_ns = self.t_ns;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn body() -> RigidBodyConfig {
        RigidBodyConfig {
            id: 7,
            name: "wand".into(),
            markers: vec![
                [0.0, 0.0, 0.0],
                [0.1, 0.0, 0.0],
                [0.0, 0.07, 0.0],
                [0.03, 0.02, 0.05],
            ],
        }
    }

    #[test]
    fn rejects_bad_definitions() {
        let mut b = body();
        b.markers.truncate(2);
        assert!(RigidBodyModel::new(&b, 3e-3).is_err());
        let mut b = body();
        b.markers[3] = [0.001, 0.0, 0.0];
        assert!(RigidBodyModel::new(&b, 3e-3).is_err());
        let mut b = body();
        b.markers = vec![[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.2, 0.0, 0.0]];
        assert!(RigidBodyModel::new(&b, 3e-3).is_err());
        let mut b = body();
        b.markers[1][2] = f64::NAN;
        assert!(RigidBodyModel::new(&b, 3e-3).is_err());
        assert!(RigidBodyModel::new(&body(), 3e-3).is_ok());
    }

    #[test]
    fn search_finds_the_body_among_distractors_and_with_a_marker_missing() {
        let model = RigidBodyModel::new(&body(), 3e-3).unwrap();
        let r = Rotation3::from_euler_angles(0.3, -0.5, 1.1);
        let t = Vector3::new(0.2, 0.4, 1.0);
        let mut pts: Vec<Point3<f64>> =
            vec![Point3::new(0.25, 0.42, 1.03), Point3::new(0.15, 0.35, 0.98)];
        let order = [2usize, 0, 3, 1];
        for &k in &order {
            pts.push(r * model.markers()[k] + t);
        }
        let cand: Vec<u16> = (0..pts.len() as u16).collect();
        let labels = search(&model, &pts, &cand, &BodySettings::default()).unwrap();
        for (slot, &k) in order.iter().enumerate() {
            assert_eq!(labels[k], Some(slot as u16 + 2));
        }
        // Without marker 0 (point index 3).
        let cand: Vec<u16> = [0u16, 1, 2, 4, 5].to_vec();
        let labels = search(&model, &pts, &cand, &BodySettings::default()).unwrap();
        assert_eq!(labels[0], None);
        assert_eq!(labels[2], Some(2));
        assert_eq!(labels[3], Some(4));
        assert_eq!(labels[1], Some(5));
    }
}

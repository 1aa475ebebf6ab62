//! Accuracy of a demo run against the scene's ground truth.
//!
//! Each frame set's tracks are compared with the truth at the set's reference stamp (the
//! mean mid-exposure of its frames): every free truth marker takes the nearest confirmed
//! track within [`MATCH_RADIUS_M`]; its distance goes into the RMS, a truth marker with
//! no track nearby counts as missed, and a truth marker whose nearest track ID changes
//! counts as an ID switch. While a free marker is closer than twice the match radius to
//! another marker of the scene (the demo's hands pass 26 mm apart, and as close to the
//! body's markers, their blobs merged in every camera), the nearest track says nothing
//! about identity — one point between them may be nearest to both, or a body's track may
//! take it — so its ID is not compared (those samples are counted as `ambiguous`); as they
//! part it is compared with the ID it had before, so a swap or a lost track that outlasts
//! the encounter is counted. The rigid body's pose is compared in position (mm) and in
//! rotation angle (degrees).
//!
//! The gantry's tool plate (rigid body 2) and its target are not demo markers: plate
//! markers are body members (not candidates) and the target and any unlabelled plate
//! marker stay ≥ 9 cm from every demo marker (`crate::demo::servo`), far outside the
//! match radius, so they add no samples, misses or ID switches; the rigid-body figures
//! are those of [`BODY_ID`] only.

use arrayvec::ArrayVec;
use nalgebra::{Point3, Quaternion, UnitQuaternion};
use serde::Serialize;

use crate::sim::mocap::{BODY_ID, DemoScene};
use crate::wire::{POINT_BODY_MEMBER, POINT_TENTATIVE, POSE_NONE, TracksMessage};

/// A track further than this from a truth marker is not that marker (20 mm: 20× the
/// expected error; IDs are compared only while no other marker is within twice it).
pub const MATCH_RADIUS_M: f64 = 0.02;

/// The figures of a run.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct AccuracyReport {
    /// RMS 3-D error of the free markers, mm.
    pub rms_error_mm: f64,
    /// Free-marker samples compared.
    pub free_samples: u64,
    /// Free-marker samples with no track within 20 mm.
    pub missed: u64,
    /// Times a free marker's track ID changed.
    pub id_switches: u64,
    /// Free-marker samples whose ID was not compared: another marker of the scene was
    /// within twice [`MATCH_RADIUS_M`].
    pub ambiguous: u64,
    /// RMS position error of the rigid body, mm.
    pub rigid_body_rms_mm: f64,
    /// RMS rotation error of the rigid body, degrees.
    pub rigid_body_rms_deg: f64,
    /// Rigid-body samples compared.
    pub rigid_body_samples: u64,
    /// Frame sets where the body had no pose.
    pub rigid_body_missed: u64,
    /// Confirmed points (not body members) further than [`MATCH_RADIUS_M`] from every
    /// marker of the scene, summed over the frame sets: ghosts, reflections taken for
    /// markers, or a track left behind. Points in the ignored box (the gantry's reach,
    /// whose target and plate are not demo markers) are not counted.
    pub false_points: u64,
}

/// Accumulates the comparison over a run.
#[derive(Debug, Clone)]
pub struct Accuracy {
    scene: DemoScene,
    /// The last track ID of each free marker.
    ids: Vec<Option<u32>>,
    /// This frame's truth of each scene marker, the free ones first (scratch).
    truth: Vec<Point3<f64>>,
    sq_m2: f64,
    body_sq_m2: f64,
    body_sq_deg2: f64,
    report: AccuracyReport,
    /// Points inside this box (min, max corner) are not counted as false.
    ignored: Option<(Point3<f64>, Point3<f64>)>,
}

impl Accuracy {
    /// Compares against `scene`.
    pub fn new(scene: DemoScene) -> Self {
        Accuracy {
            scene,
            ids: vec![None; scene.free_markers],
            truth: Vec::with_capacity(scene.marker_count()),
            sq_m2: 0.0,
            body_sq_m2: 0.0,
            body_sq_deg2: 0.0,
            report: AccuracyReport::default(),
            ignored: None,
        }
    }

    /// Points inside the box `min`–`max` are not counted as false points (the gantry's
    /// reach: its target and tool plate are not markers of the demo scene).
    pub fn ignoring(mut self, min: Point3<f64>, max: Point3<f64>) -> Self {
        self.ignored = Some((min, max));
        self
    }

    /// Compares one frame set's tracks, taken at `t_ns`.
    pub fn record(&mut self, msg: &TracksMessage, t_ns: u64) {
        let candidates: ArrayVec<(u32, Point3<f64>), { crate::wire::MAX_POINTS }> = msg
            .points()
            .iter()
            .filter(|p| p.flags & (POINT_TENTATIVE | POINT_BODY_MEMBER) == 0)
            .map(|p| (p.id, Point3::from(p.position)))
            .collect();
        let n = self.ids.len();
        self.truth.clear();
        self.truth
            .extend((0..self.scene.marker_count()).map(|k| self.scene.marker(k, t_ns)));
        let apart2 = (2.0 * MATCH_RADIUS_M).powi(2);
        for k in 0..n {
            let truth = self.truth[k];
            let ambiguous = self
                .truth
                .iter()
                .enumerate()
                .any(|(j, o)| j != k && (o - truth).norm_squared() < apart2);
            let best = candidates
                .iter()
                .map(|(id, p)| (*id, (p - truth).norm()))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            self.report.free_samples += 1;
            match best {
                Some((_, d)) if d <= MATCH_RADIUS_M && ambiguous => {
                    self.sq_m2 += d * d;
                    self.report.ambiguous += 1;
                }
                Some((id, d)) if d <= MATCH_RADIUS_M => {
                    self.sq_m2 += d * d;
                    if self.ids[k].is_some_and(|old| old != id) {
                        self.report.id_switches += 1;
                    }
                    self.ids[k] = Some(id);
                }
                _ => self.report.missed += 1,
            }
        }
        let r2 = MATCH_RADIUS_M * MATCH_RADIUS_M;
        let ignored = |p: &Point3<f64>| {
            self.ignored
                .is_some_and(|(lo, hi)| (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k]))
        };
        self.report.false_points += candidates
            .iter()
            .filter(|(_, p)| !ignored(p) && self.truth.iter().all(|t| (t - p).norm_squared() > r2))
            .count() as u64;
        if let Some(b) = msg.bodies().iter().find(|b| b.id == BODY_ID) {
            if b.method == POSE_NONE {
                self.report.rigid_body_missed += 1;
            } else {
                let (r, t) = self.scene.body_pose(t_ns);
                let d = (Point3::from(b.position) - Point3::from(t.vector)).norm();
                let q = b.quaternion;
                let est = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
                let angle = est.angle_to(&r).to_degrees();
                self.body_sq_m2 += d * d;
                self.body_sq_deg2 += angle * angle;
                self.report.rigid_body_samples += 1;
            }
        }
    }

    /// The figures so far.
    pub fn report(&self) -> AccuracyReport {
        let mut r = self.report;
        let matched = r.free_samples - r.missed;
        if matched > 0 {
            r.rms_error_mm = (self.sq_m2 / matched as f64).sqrt() * 1e3;
        }
        if r.rigid_body_samples > 0 {
            let n = r.rigid_body_samples as f64;
            r.rigid_body_rms_mm = (self.body_sq_m2 / n).sqrt() * 1e3;
            r.rigid_body_rms_deg = (self.body_sq_deg2 / n).sqrt();
        }
        r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::TrackedPoint;

    /// A message with confirmed tracks `ids[k]` exactly on free marker `marker[k]`.
    fn message(scene: &DemoScene, t_ns: u64, tracks: &[(u32, usize)]) -> TracksMessage {
        let mut msg = TracksMessage::default();
        for (n, &(id, k)) in tracks.iter().enumerate() {
            msg.points[n] = TrackedPoint {
                id,
                position: scene.free_marker(k, t_ns).coords.into(),
                body_id: u32::MAX,
                ..TrackedPoint::default()
            };
        }
        msg.n_points = tracks.len() as u32;
        msg
    }

    #[test]
    fn ids_are_not_compared_while_two_markers_pass_but_a_lasting_swap_counts() {
        let scene = DemoScene::new(0);
        let mut acc = Accuracy::new(scene);
        let s = |t: f64| (t * 1e9) as u64;
        // Hands 0 and 2 pass 26 mm apart at 27.34 s (and every 100 s).
        let pass = s(27.34);
        let gap = (scene.free_marker(0, pass) - scene.free_marker(2, pass)).norm();
        assert!(gap < 2.0 * MATCH_RADIUS_M, "{gap}");
        let own = [(10, 0), (11, 1), (12, 2)];
        acc.record(&message(&scene, s(20.0), &own), s(20.0));
        // In the pass the two tracks sit on each other's marker for a frame: nearest
        // track says nothing there.
        acc.record(&message(&scene, pass, &[(12, 0), (11, 1), (10, 2)]), pass);
        acc.record(&message(&scene, s(28.0), &own), s(28.0));
        let r = acc.report();
        assert_eq!((r.id_switches, r.ambiguous, r.missed), (0, 2, 0));
        assert_eq!(r.free_samples, 9);
        // A swap that outlasts the pass is two switches.
        acc.record(
            &message(&scene, s(29.0), &[(12, 0), (11, 1), (10, 2)]),
            s(29.0),
        );
        assert_eq!(acc.report().id_switches, 2);
        // With more markers, each is compared.
        let big = DemoScene::with_free_markers(0, 30);
        let mut acc = Accuracy::new(big);
        let all: Vec<(u32, usize)> = (0..30).map(|k| (100 + k as u32, k)).collect();
        acc.record(&message(&big, s(20.0), &all), s(20.0));
        let mut swapped = all.clone();
        (swapped[5].0, swapped[6].0) = (all[6].0, all[5].0);
        acc.record(&message(&big, s(20.01), &swapped), s(20.01));
        assert_eq!(acc.report().id_switches, 2);
        assert_eq!(acc.report().free_samples, 60);
    }

    #[test]
    fn a_point_far_from_every_marker_is_false_unless_in_the_ignored_box() {
        let scene = DemoScene::new(0);
        let t = 20_000_000_000;
        let mut msg = message(&scene, t, &[(10, 0), (11, 1), (12, 2)]);
        // A ghost 2 m out, and a point in the gantry's reach.
        for (n, xyz) in [[-2.2, 1.3, 0.44], [0.0, 0.0, 0.2]].into_iter().enumerate() {
            msg.points[3 + n] = TrackedPoint {
                id: 20 + n as u32,
                position: xyz,
                body_id: u32::MAX,
                ..TrackedPoint::default()
            };
        }
        msg.n_points = 5;
        let mut all = Accuracy::new(scene);
        all.record(&msg, t);
        assert_eq!(all.report().false_points, 2);
        let mut reach = Accuracy::new(scene)
            .ignoring(Point3::new(-0.4, -0.4, -0.2), Point3::new(0.4, 0.4, 0.5));
        reach.record(&msg, t);
        reach.record(&msg, t);
        let r = reach.report();
        assert_eq!((r.false_points, r.missed), (2, 0));
    }
}

//! Accuracy of a demo run against the scene's ground truth.
//!
//! Each frame set's tracks are compared with the truth at the set's reference stamp (the
//! mean mid-exposure of its frames): every free truth marker takes the nearest confirmed
//! track within [`MATCH_RADIUS_M`]; its distance goes into the RMS, a truth marker with
//! no track nearby counts as missed, and a truth marker whose nearest track ID changes
//! counts as an ID switch. The rigid body's pose is compared in position (mm) and in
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
/// expected error, half the closest approach of two demo markers).
pub const MATCH_RADIUS_M: f64 = 0.02;

/// Number of free markers in the demo scene.
pub const FREE_MARKERS: usize = 3;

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
    /// RMS position error of the rigid body, mm.
    pub rigid_body_rms_mm: f64,
    /// RMS rotation error of the rigid body, degrees.
    pub rigid_body_rms_deg: f64,
    /// Rigid-body samples compared.
    pub rigid_body_samples: u64,
    /// Frame sets where the body had no pose.
    pub rigid_body_missed: u64,
}

/// Accumulates the comparison over a run.
#[derive(Debug, Clone)]
pub struct Accuracy {
    scene: DemoScene,
    ids: [Option<u32>; FREE_MARKERS],
    sq_m2: f64,
    body_sq_m2: f64,
    body_sq_deg2: f64,
    report: AccuracyReport,
}

impl Accuracy {
    /// Compares against `scene`.
    pub fn new(scene: DemoScene) -> Self {
        Accuracy {
            scene,
            ids: [None; FREE_MARKERS],
            sq_m2: 0.0,
            body_sq_m2: 0.0,
            body_sq_deg2: 0.0,
            report: AccuracyReport::default(),
        }
    }

    /// Compares one frame set's tracks, taken at `t_ns`.
    pub fn record(&mut self, msg: &TracksMessage, t_ns: u64) {
        let candidates: ArrayVec<(u32, Point3<f64>), { crate::wire::MAX_POINTS }> = msg
            .points()
            .iter()
            .filter(|p| p.flags & (POINT_TENTATIVE | POINT_BODY_MEMBER) == 0)
            .map(|p| (p.id, Point3::from(p.position)))
            .collect();
        for k in 0..FREE_MARKERS {
            let truth = self.scene.free_marker(k, t_ns);
            let best = candidates
                .iter()
                .map(|(id, p)| (*id, (p - truth).norm()))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            self.report.free_samples += 1;
            match best {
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

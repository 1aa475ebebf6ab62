//! What the servo takes from one tracks message: the target (the free point) and the
//! tip (from the tool body's 6-DoF pose), both at the message's exposure time.
//!
//! - **Tip**: the tool body's pose, when fresh (`POSE_KABSCH` or `POSE_RAYS`), carries the
//!   tip from the plate frame to the world: `tip_world = R(q) · tip_in_plate + t`. A pose
//!   that is `POSE_NONE` or `POSE_PREDICTED` (coasting) is no measurement.
//! - **Target**: a confirmed, measured free point (not `TENTATIVE`, not `COASTING`, not a
//!   body member) that is not an unlabelled plate marker (within
//!   [`PLATE_MARKER_GATE_M`] of where the tool pose puts one). Once acquired, the target
//!   is the candidate nearest its last position within [`TARGET_GATE_M`]; before that,
//!   or after [`REACQUIRE_NS`] without it, the candidate with the lowest track ID (the
//!   oldest confirmed one).
//! - **Region** (optional, [`VisionReader::with_region`]): only a point inside the
//!   gantry's workspace (a box in the robot frame, mapped through the registration
//!   estimate) is a candidate, so other markers in the volume (the demo's free markers)
//!   are never taken for the target.
//!
//! Non-finite values are passed on, not dropped, so the watchdog counts them.

use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use crate::servo::registration::RobotFromWorld;

use crate::wire::{
    POINT_BODY_MEMBER, POINT_COASTING, POINT_RAYS, POINT_TENTATIVE, POSE_KABSCH, POSE_RAYS,
    TracksMessage,
};

/// A free point this close to a plate marker's posed position is that marker, unlabelled
/// this frame, m (2 cm: five times the tracker's 3 mm residual gate).
pub const PLATE_MARKER_GATE_M: f64 = 0.02;
/// Largest jump of the target between two messages, m (5 cm: 5 m/s at 100 Hz).
pub const TARGET_GATE_M: f64 = 0.05;
/// After this long without the target, any candidate may be acquired, ns (0.5 s).
pub const REACQUIRE_NS: u64 = 500_000_000;

/// The tool as the servo knows it.
#[derive(Debug, Clone, PartialEq)]
pub struct ToolModel {
    /// Body ID of the tool plate in the tracks.
    pub body_id: u32,
    /// The tip, plate frame, m.
    pub tip_in_plate_m: Vector3<f64>,
    /// The plate markers, plate frame, m.
    pub markers_m: Vec<Vector3<f64>>,
}

/// Where the target may be: a box in the robot frame, through the registration estimate
/// (what the servo knows of where its robot stands).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetRegion {
    /// The registration estimate.
    pub robot_from_world: RobotFromWorld,
    /// Lower corner, robot frame, m.
    pub min_m: Vector3<f64>,
    /// Upper corner, robot frame, m.
    pub max_m: Vector3<f64>,
}

impl TargetRegion {
    /// Whether the world point `p` is inside (a non-finite point is not).
    pub fn contains(&self, p_world: &Vector3<f64>) -> bool {
        let p = self.robot_from_world.point(p_world);
        (0..3).all(|i| p[i] >= self.min_m[i] && p[i] <= self.max_m[i])
    }
}

/// One message's measurements.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VisionSample {
    /// Exposure stamp of the message, ns.
    pub exposure_ns: u64,
    /// The target, world frame, m, with its track ID.
    pub target: Option<(u32, Vector3<f64>)>,
    /// The tip, world frame, m.
    pub tip: Option<Vector3<f64>>,
    /// Free points that were candidates for the target.
    pub candidates: u32,
}

/// Picks target and tip out of tracks messages, remembering the target between them.
#[derive(Debug, Clone)]
pub struct VisionReader {
    tool: ToolModel,
    region: Option<TargetRegion>,
    last_target: Option<(u64, Vector3<f64>)>,
}

impl VisionReader {
    /// A reader for `tool`; every free point may be the target.
    pub fn new(tool: ToolModel) -> Self {
        VisionReader {
            tool,
            region: None,
            last_target: None,
        }
    }

    /// Only finite points inside `region` are target candidates (non-finite ones are still
    /// passed on, for the watchdog to count).
    pub fn with_region(mut self, region: TargetRegion) -> Self {
        self.region = Some(region);
        self
    }

    /// The target region, if any.
    pub fn region(&self) -> Option<&TargetRegion> {
        self.region.as_ref()
    }

    /// The tool.
    pub fn tool(&self) -> &ToolModel {
        &self.tool
    }

    /// Reads one message. Allocates nothing.
    pub fn read(&mut self, msg: &TracksMessage) -> VisionSample {
        let stamp = msg.stamps.exposure_ns;
        let pose = msg.bodies().iter().find(|b| {
            b.id == self.tool.body_id && (b.method == POSE_KABSCH || b.method == POSE_RAYS)
        });
        let mut plate = [Vector3::zeros(); 8];
        let mut n_plate = 0;
        let tip = pose.map(|b| {
            let q = b.quaternion;
            let r = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
            let t = Vector3::from(b.position);
            for m in self.tool.markers_m.iter().take(plate.len()) {
                plate[n_plate] = r * m + t;
                n_plate += 1;
            }
            r * self.tool.tip_in_plate_m + t
        });
        let plate = &plate[..n_plate];
        let recent = self
            .last_target
            .filter(|(s, _)| stamp.saturating_sub(*s) <= REACQUIRE_NS)
            .map(|(_, p)| p);
        let mut best: Option<(u32, Vector3<f64>, f64)> = None;
        let mut candidates = 0;
        for p in msg.points() {
            // A ray-only point's depth is predicted, not measured: no target.
            if p.flags & (POINT_TENTATIVE | POINT_COASTING | POINT_BODY_MEMBER | POINT_RAYS) != 0 {
                continue;
            }
            let x = Vector3::from(p.position);
            if x.iter().all(|v| v.is_finite())
                && (plate.iter().any(|m| (m - x).norm() < PLATE_MARKER_GATE_M)
                    || self.region.as_ref().is_some_and(|r| !r.contains(&x)))
            {
                continue;
            }
            candidates += 1;
            // Lower is better: distance to the last target, or the track ID.
            let score = match recent {
                Some(last) => {
                    let d = (x - last).norm();
                    if !(d <= TARGET_GATE_M) && x.iter().all(|v| v.is_finite()) {
                        continue;
                    }
                    if d.is_finite() { d } else { f64::MAX }
                }
                None => f64::from(p.id),
            };
            if best.is_none_or(|(_, _, s)| score < s) {
                best = Some((p.id, x, score));
            }
        }
        let target = best.map(|(id, x, _)| (id, x));
        if let Some((_, x)) = target
            && x.iter().all(|v| v.is_finite())
        {
            self.last_target = Some((stamp, x));
        }
        VisionSample {
            exposure_ns: stamp,
            target,
            tip,
            candidates,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::{POSE_PREDICTED, RigidBodyPose, TrackedPoint};

    fn tool() -> ToolModel {
        ToolModel {
            body_id: 1,
            tip_in_plate_m: Vector3::new(0.0, 0.0, -0.1),
            markers_m: vec![
                Vector3::new(0.04, 0.0, 0.0),
                Vector3::new(0.0, 0.05, 0.0),
                Vector3::new(-0.03, -0.03, 0.02),
            ],
        }
    }

    fn point(id: u32, flags: u32, p: [f64; 3]) -> TrackedPoint {
        TrackedPoint {
            id,
            flags,
            position: p,
            body_id: u32::MAX,
            ..Default::default()
        }
    }

    fn message(points: &[TrackedPoint], method: u32) -> TracksMessage {
        let mut m = TracksMessage::default();
        m.stamps.exposure_ns = 1_000;
        for (i, p) in points.iter().enumerate() {
            m.points[i] = *p;
        }
        m.n_points = points.len() as u32;
        // Tool rotated 90° about z, origin at (0.1, 0.2, 1.1).
        let h = std::f64::consts::FRAC_1_SQRT_2;
        m.bodies[0] = RigidBodyPose {
            id: 1,
            method,
            markers: 3,
            position: [0.1, 0.2, 1.1],
            quaternion: [h, 0.0, 0.0, h],
            ..Default::default()
        };
        m.n_bodies = 1;
        m
    }

    #[test]
    fn tip_from_the_pose_and_target_from_the_free_points() {
        let mut r = VisionReader::new(tool());
        let pts = [
            point(7, POINT_BODY_MEMBER, [0.1, 0.24, 1.1]),
            // An unlabelled plate marker: (0.04,0,0) rotated 90° → (0, 0.04, 0) + origin.
            point(3, 0, [0.1005, 0.2405, 1.1]),
            point(5, POINT_TENTATIVE, [0.0, 0.0, 1.0]),
            point(9, 0, [0.1, 0.2, 1.0]),
            point(12, 0, [-0.5, 0.3, 1.2]),
        ];
        let s = r.read(&message(&pts, POSE_KABSCH));
        let tip = s.tip.unwrap();
        assert!((tip - Vector3::new(0.1, 0.2, 1.0)).norm() < 1e-12, "{tip}");
        // 9 is older than 12; 3 is a plate marker; 5 tentative; 7 a member.
        assert_eq!(s.target.map(|t| t.0), Some(9));
        assert_eq!(s.candidates, 2);
        // Acquired: now the nearest to the last position wins over the lower ID, and a
        // jump beyond the gate is no target.
        let pts = [point(2, 0, [-0.5, 0.3, 1.2]), point(9, 0, [0.11, 0.2, 1.0])];
        let s = r.read(&message(&pts, POSE_KABSCH));
        assert_eq!(s.target.map(|t| t.0), Some(9));
        let pts = [point(2, 0, [-0.5, 0.3, 1.2])];
        assert!(r.read(&message(&pts, POSE_KABSCH)).target.is_none());
    }

    #[test]
    fn a_region_keeps_markers_outside_the_workspace_from_being_the_target() {
        // Robot frame = world shifted by (0, 0, −1): the box is world z 0.9..1.1 around
        // x, y ∈ [0, 0.3].
        let region = TargetRegion {
            robot_from_world: RobotFromWorld::new(
                nalgebra::Rotation3::identity(),
                Vector3::new(0.0, 0.0, -1.0),
            ),
            min_m: Vector3::new(0.0, 0.0, -0.1),
            max_m: Vector3::new(0.3, 0.3, 0.1),
        };
        assert!(region.contains(&Vector3::new(0.1, 0.2, 1.0)));
        assert!(!region.contains(&Vector3::new(0.1, 0.2, 1.2)));
        assert!(!region.contains(&Vector3::new(f64::NAN, 0.2, 1.0)));
        // Without the region the oldest free point (ID 2, a demo marker outside) wins.
        let pts = [
            point(2, 0, [-0.5, 0.3, 1.2]),
            point(9, 0, [0.25, 0.05, 1.05]),
        ];
        let mut plain = VisionReader::new(tool());
        assert_eq!(
            plain.read(&message(&pts, POSE_KABSCH)).target.map(|t| t.0),
            Some(2)
        );
        let mut r = VisionReader::new(tool()).with_region(region);
        assert!(r.region().is_some());
        let s = r.read(&message(&pts, POSE_KABSCH));
        assert_eq!(s.target.map(|t| t.0), Some(9));
        assert_eq!(s.candidates, 1);
        // Only the outside marker left: no target, even after the reacquire delay.
        let only_outside = [point(2, 0, [-0.5, 0.3, 1.2])];
        let mut m = message(&only_outside, POSE_KABSCH);
        m.stamps.exposure_ns += 2 * REACQUIRE_NS;
        assert!(r.read(&m).target.is_none());
        // A non-finite point is still passed on (the watchdog counts it).
        let nan = [point(4, 0, [f64::NAN, 0.0, 1.0])];
        let mut m = message(&nan, POSE_KABSCH);
        m.stamps.exposure_ns += 4 * REACQUIRE_NS;
        assert!(r.read(&m).target.unwrap().1.x.is_nan());
    }

    #[test]
    fn coasting_points_and_predicted_poses_are_no_measurement_nan_is_passed_on() {
        let mut r = VisionReader::new(tool());
        let pts = [point(4, POINT_COASTING, [0.0, 0.0, 1.0])];
        let s = r.read(&message(&pts, POSE_PREDICTED));
        assert!(s.target.is_none() && s.tip.is_none());
        // Nor is a point measured by one camera's ray only (its depth is predicted).
        let pts = [point(4, POINT_RAYS, [0.0, 0.0, 1.0])];
        assert!(r.read(&message(&pts, POSE_PREDICTED)).target.is_none());
        let pts = [point(4, 0, [f64::NAN, 0.0, 1.0])];
        let mut m = message(&pts, POSE_RAYS);
        m.bodies[0].position[2] = f64::INFINITY;
        let s = r.read(&m);
        assert!(s.target.unwrap().1.x.is_nan());
        assert!(!s.tip.unwrap().z.is_finite());
    }
}

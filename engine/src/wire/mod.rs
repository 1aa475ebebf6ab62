//! The engine's wire types: the `tracks` message the fusion stage publishes once per frame
//! set (here), and the sim world's messages ([`sim`]).
//!
//! `#[repr(C)]`, `Copy`, `ZeroCopySend`, fixed capacity, explicit padding, so a Python or C
//! client mirrors it field by field (`docs/WIRE.md`, pinned by the tests here). Positions
//! are in the calibration file's unit (metres by default), world frame; times are `u64` ns
//! of `CLOCK_MONOTONIC`.

use iceoryx2::prelude::ZeroCopySend;

pub mod sim;

/// Most markers of one rigid body (the tracker's model capacity; a sim vehicle's or tool
/// plate's marker count is bounded by it too).
pub const MAX_BODY_MARKERS: usize = 16;

/// `TracksMessage::magic`: the bytes `"OCTK"` read as a little-endian `u32`.
pub const TRACKS_MAGIC: u32 = u32::from_le_bytes(*b"OCTK");

/// `TracksMessage::version` of this layout. Bump it on any change of fields or meaning.
pub const TRACKS_VERSION: u32 = 1;

/// Most points one message carries.
pub const MAX_POINTS: usize = 64;

/// Most rigid bodies one message carries.
pub const MAX_BODIES: usize = 8;

/// The iceoryx2 type name of [`TracksMessage`].
pub const TRACKS_TYPE_NAME: &str = "ocellus::Tracks";

/// `TrackedPoint::flags`: the track is tentative (not yet confirmed).
pub const POINT_TENTATIVE: u32 = 1;
/// `TrackedPoint::flags`: not measured this frame; the position is the prediction.
pub const POINT_COASTING: u32 = 1 << 1;
/// `TrackedPoint::flags`: the point is a marker of a rigid body (see `body_id`).
pub const POINT_BODY_MEMBER: u32 = 1 << 2;
/// `TrackedPoint::flags`: measured by one camera's ray only this frame (no 3-D point):
/// the position across the ray is measured, the depth along it is predicted.
pub const POINT_RAYS: u32 = 1 << 3;

/// `RigidBodyPose::method`: no pose this frame.
pub const POSE_NONE: u32 = 0;
/// `RigidBodyPose::method`: Kabsch on ≥ 3 triangulated markers.
pub const POSE_KABSCH: u32 = 1;
/// `RigidBodyPose::method`: ray-based refinement from a predicted pose (markers seen by
/// one camera only, or fewer than three triangulated).
pub const POSE_RAYS: u32 = 2;
/// `RigidBodyPose::method`: predicted only (coasting through an occlusion).
pub const POSE_PREDICTED: u32 = 3;

/// Stage stamps of one frame set, ns of `CLOCK_MONOTONIC`. Latency of a stage is its stamp
/// minus `exposure_ns` (the reference mid-exposure).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("ocellus::StageStamps")]
pub struct StageStamps {
    /// Offset 0. Earliest mid-exposure stamp among the set's frames.
    pub exposure_ns: u64,
    /// Offset 8. Latest capture-process publish stamp among the set's frames.
    pub published_ns: u64,
    /// Offset 16. When the fusion stage had received the whole set.
    pub received_ns: u64,
    /// Offset 24. 2-D detection done on every camera.
    pub detected_ns: u64,
    /// Offset 32. Correspondence and triangulation done.
    pub triangulated_ns: u64,
    /// Offset 40. Tracker done.
    pub tracked_ns: u64,
    /// Offset 48. Just before this message was sent.
    pub sent_ns: u64,
}

/// One tracked 3-D point. 64 bytes.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("ocellus::TrackedPoint")]
pub struct TrackedPoint {
    /// Offset 0. Persistent track ID (never reused within a session).
    pub id: u32,
    /// Offset 4. `POINT_*` flags.
    pub flags: u32,
    /// Offset 8. Bit `c` set when camera `c` (its `cam_N` index) saw the point.
    pub camera_mask: u32,
    /// Offset 12. ID of the rigid body this point belongs to, or `u32::MAX`.
    pub body_id: u32,
    /// Offset 16. Position, world frame.
    pub position: [f64; 3],
    /// Offset 40. RMS reprojection error, pixels (0 when coasting).
    pub error_px: f64,
    /// Offset 48. Speed estimate `|v|`, units per second.
    pub speed: f64,
    /// Offset 56. Reserved, zero.
    pub reserved: u64,
}

/// One rigid body's pose, `x_world = R(q) · x_body + position`. 80 bytes.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("ocellus::RigidBodyPose")]
pub struct RigidBodyPose {
    /// Offset 0. Body ID from the rig file.
    pub id: u32,
    /// Offset 4. `POSE_*` method.
    pub method: u32,
    /// Offset 8. Markers used for the pose.
    pub markers: u32,
    /// Offset 12. Reserved, zero.
    pub reserved: u32,
    /// Offset 16. Position of the body origin, world frame (`t_world_body`).
    pub position: [f64; 3],
    /// Offset 40. Orientation `r_world_body` as a unit quaternion `[w, x, y, z]`.
    pub quaternion: [f64; 4],
    /// Offset 72. RMS marker residual, calibration units.
    pub residual: f64,
}

/// What the fusion stage publishes once per frame set on `ocellus/<rig>/tracks`.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("ocellus::Tracks")]
pub struct TracksMessage {
    /// Offset 0. [`TRACKS_MAGIC`].
    pub magic: u32,
    /// Offset 4. [`TRACKS_VERSION`].
    pub version: u32,
    /// Offset 8. Frame-set counter from 0; a gap is a frame set that was dropped.
    pub frame_index: u64,
    /// Offset 16. Per-stage stamps.
    pub stamps: StageStamps,
    /// Offset 72. Bit `c` set when camera `c` contributed a frame to this set.
    pub cameras_present: u32,
    /// Offset 76. Valid entries in `points`.
    pub n_points: u32,
    /// Offset 80. Valid entries in `bodies`.
    pub n_bodies: u32,
    /// Offset 84. Reserved, zero.
    pub reserved: u32,
    /// Offset 88. The points; entries past `n_points` are zero.
    pub points: [TrackedPoint; MAX_POINTS],
    /// Offset 88 + 64·64 = 4184. The bodies; entries past `n_bodies` are zero.
    pub bodies: [RigidBodyPose; MAX_BODIES],
}

impl Default for TracksMessage {
    fn default() -> Self {
        TracksMessage {
            magic: TRACKS_MAGIC,
            version: TRACKS_VERSION,
            frame_index: 0,
            stamps: StageStamps::default(),
            cameras_present: 0,
            n_points: 0,
            n_bodies: 0,
            reserved: 0,
            points: [TrackedPoint::default(); MAX_POINTS],
            bodies: [RigidBodyPose::default(); MAX_BODIES],
        }
    }
}

impl TracksMessage {
    /// Whether magic and version match this build.
    pub fn is_current(&self) -> bool {
        self.magic == TRACKS_MAGIC && self.version == TRACKS_VERSION
    }

    /// The valid points.
    pub fn points(&self) -> &[TrackedPoint] {
        &self.points[..(self.n_points as usize).min(MAX_POINTS)]
    }

    /// The valid bodies.
    pub fn bodies(&self) -> &[RigidBodyPose] {
        &self.bodies[..(self.n_bodies as usize).min(MAX_BODIES)]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::mem::{align_of, offset_of, size_of};

    #[test]
    fn layout_is_pinned() {
        assert_eq!(size_of::<StageStamps>(), 56);
        assert_eq!(size_of::<TrackedPoint>(), 64);
        assert_eq!(offset_of!(TrackedPoint, position), 16);
        assert_eq!(offset_of!(TrackedPoint, error_px), 40);
        assert_eq!(size_of::<RigidBodyPose>(), 80);
        assert_eq!(offset_of!(RigidBodyPose, quaternion), 40);
        assert_eq!(offset_of!(RigidBodyPose, residual), 72);
        assert_eq!(offset_of!(TracksMessage, stamps), 16);
        assert_eq!(offset_of!(TracksMessage, cameras_present), 72);
        assert_eq!(offset_of!(TracksMessage, points), 88);
        assert_eq!(offset_of!(TracksMessage, bodies), 88 + 64 * MAX_POINTS);
        assert_eq!(
            size_of::<TracksMessage>(),
            88 + 64 * MAX_POINTS + 80 * MAX_BODIES
        );
        assert_eq!(align_of::<TracksMessage>(), 8);
    }

    #[test]
    fn default_is_current_and_empty() {
        let m = TracksMessage::default();
        assert!(m.is_current());
        assert!(m.points().is_empty() && m.bodies().is_empty());
    }
}

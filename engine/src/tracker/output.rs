//! What the tracker reports per frame: fixed-capacity arrays, reused across frames.

use arrayvec::ArrayVec;
use nalgebra::{Point3, UnitQuaternion, Vector3};

use super::{MAX_BODIES, MAX_TRACKS};

/// Per-point status bits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Hash)]
pub struct PointFlags(pub u8);

impl PointFlags {
    /// Not yet confirmed (M-of-N); its ID is 0. Reported only with
    /// [`super::TrackerConfig::report_tentative`].
    pub const TENTATIVE: PointFlags = PointFlags(1);
    /// No measurement this frame: the position is the prediction.
    pub const COASTING: PointFlags = PointFlags(2);
    /// Labelled as a marker of a rigid body this frame (see [`PointOutput::body`]).
    pub const BODY_MEMBER: PointFlags = PointFlags(4);
    /// Measured this frame by single-camera rays only (no 3-D point): the position is
    /// measured across the rays, the depth along them is the prediction's.
    pub const RAYS: PointFlags = PointFlags(8);

    /// Whether every bit of `other` is set.
    pub fn contains(self, other: PointFlags) -> bool {
        self.0 & other.0 == other.0
    }

    /// Sets the bits of `other`.
    pub fn insert(&mut self, other: PointFlags) {
        self.0 |= other.0;
    }
}

/// Which rigid-body marker a point was labelled as.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BodyMarker {
    /// The body's ID (from its definition).
    pub body_id: u32,
    /// Index of the marker in the body's definition.
    pub marker: u8,
}

/// One tracked point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointOutput {
    /// Persistent ID: ≥ 1, increasing, never reused in a session; 0 for tentative tracks.
    pub id: u32,
    /// Filtered position at the frame stamp, world frame.
    pub position: Point3<f64>,
    /// Filtered velocity, unit/s.
    pub velocity: Vector3<f64>,
    /// Per-axis standard deviation of `position` (filter covariance), unit.
    pub sigma: f64,
    /// RMS reprojection error of this frame's triangulation, pixels (0 when coasting).
    pub error_px: f64,
    /// Bit `c` set when camera `c` contributed to this frame's measurement.
    pub camera_mask: u32,
    /// Status bits.
    pub flags: PointFlags,
    /// The rigid-body marker this point was labelled as, if any.
    pub body: Option<BodyMarker>,
}

/// How a body's pose was obtained this frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PoseSource {
    /// Labelled 3-D markers and [`ocellus_triangulate::registration::kabsch`].
    Kabsch,
    /// Ray-based refinement from the predicted pose (fewer than 3 labelled 3-D markers).
    RayFallback,
    /// No usable measurement: the prediction, within the coast time.
    Predicted,
    /// Not tracked (never acquired, or coasted too long); the pose fields are the last
    /// known values (identity before the first acquisition).
    Lost,
}

/// One rigid body's pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyOutput {
    /// The body's ID.
    pub id: u32,
    /// Body origin in the world frame, `t_world_body` (filtered).
    pub position: Point3<f64>,
    /// Velocity of the body origin, unit/s.
    pub velocity: Vector3<f64>,
    /// Orientation `r_world_body` as a unit quaternion: `p_world = q · p_body · q⁻¹ +
    /// position`. `[w, x, y, z]` via [`BodyOutput::quaternion_wxyz`].
    pub orientation: UnitQuaternion<f64>,
    /// Angular velocity, world frame, rad/s.
    pub angular_velocity: Vector3<f64>,
    /// RMS residual of the fit, unit: marker-to-point distance (Kabsch), or point-to-ray
    /// and marker-to-point distance (ray fallback); 0 when predicted or lost.
    pub residual: f64,
    /// Markers used in the fit (3-D markers, plus markers seen in ≥ 1 camera for the
    /// fallback).
    pub markers_used: u8,
    /// Bit `c` set when camera `c` contributed.
    pub camera_mask: u32,
    /// How the pose was obtained.
    pub source: PoseSource,
}

impl BodyOutput {
    /// The orientation as `[w, x, y, z]`, `w ≥ 0`.
    pub fn quaternion_wxyz(&self) -> [f64; 4] {
        let q = self.orientation.quaternion();
        let s = if q.w < 0.0 { -1.0 } else { 1.0 };
        [s * q.w, s * q.i, s * q.j, s * q.k]
    }
}

/// Counters of one frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameStats {
    /// Points assigned to existing tracks.
    pub assigned: u32,
    /// Tentative tracks started.
    pub started: u32,
    /// Tracks confirmed (given an ID).
    pub confirmed: u32,
    /// Tracks deleted (coasted too long, or tentative and not confirmed).
    pub deleted: u32,
    /// Points not tracked because all [`MAX_TRACKS`] slots were in use.
    pub dropped: u32,
    /// Points that started no track because they lie within
    /// [`super::TrackerConfig::min_marker_separation`] of a track (duplicates).
    pub duplicates: u32,
    /// Points outside every gate taken (robustly, position only) by a confirmed track
    /// within [`super::TrackerConfig::min_marker_separation`] (biased measurements).
    pub claimed: u32,
    /// Confirmed tracks without a 3-D point measured by single-camera rays.
    pub single_view: u32,
}

/// A tracker frame: points sorted by ID (tentative last), then one entry per configured
/// body in definition order.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct TrackerOutput {
    /// The frame stamp, ns.
    pub t_ns: u64,
    /// Tracked points (confirmed and coasting; tentative when configured).
    pub points: ArrayVec<PointOutput, MAX_TRACKS>,
    /// Rigid bodies.
    pub bodies: ArrayVec<BodyOutput, MAX_BODIES>,
    /// Counters.
    pub stats: FrameStats,
}

/// A predicted point for the next frame (for ROI detection).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PredictedPoint {
    /// Track ID (0 for tentative tracks).
    pub id: u32,
    /// Predicted position, world frame.
    pub position: Point3<f64>,
    /// Per-axis standard deviation of the prediction, unit.
    pub sigma: f64,
}

/// Predictions of every live track at one stamp.
pub type Predictions = ArrayVec<PredictedPoint, MAX_TRACKS>;

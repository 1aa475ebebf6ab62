//! The tracker's error type.
//!
//! Bad configuration is caught once by [`super::Tracker::new`]; bad per-frame input (NaN,
//! time going backwards, more points than the fixed capacity) is an error returned before
//! any state changes, so the tracker stays usable and nothing non-finite gets into it.

/// Why the tracker could not be built or could not take a frame.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrackerError {
    /// A configuration field is out of range.
    #[error("tracker config: {field} = {value} is invalid: {reason}")]
    InvalidConfig {
        /// Field path, e.g. `bodies.seed_gate`.
        field: &'static str,
        /// Its value.
        value: f64,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// A rigid-body definition is invalid.
    #[error("rigid body '{name}' (id {id}): {reason}")]
    InvalidBody {
        /// Body name.
        name: String,
        /// Body ID.
        id: u32,
        /// What is wrong with it.
        reason: String,
    },
    /// More rigid bodies than [`super::MAX_BODIES`].
    #[error("{bodies} rigid bodies given; at most {max} are supported", max = super::MAX_BODIES)]
    TooManyBodies {
        /// Number given.
        bodies: usize,
    },
    /// The frame stamp is not later than the previous frame's.
    #[error("frame stamp {t_ns} ns is not after the previous frame's {previous_ns} ns")]
    TimeNotIncreasing {
        /// This frame's stamp.
        t_ns: u64,
        /// The previous frame's stamp.
        previous_ns: u64,
    },
    /// More points in one frame than [`super::MAX_POINTS`].
    #[error("{points} points in one frame; at most {max} are supported", max = super::MAX_POINTS)]
    TooManyPoints {
        /// Number given.
        points: usize,
    },
    /// A point's position or error is NaN or infinite.
    #[error("point {index} is not finite: ({x}, {y}, {z}), rms {rms_px} px")]
    NonFinitePoint {
        /// Index in the frame's point list.
        index: usize,
        /// x.
        x: f64,
        /// y.
        y: f64,
        /// z.
        z: f64,
        /// Its RMS reprojection error.
        rms_px: f64,
    },
    /// A point names a camera the camera mask or the given views cannot hold.
    #[error("point {index} uses camera {camera}, but only {cameras} are known")]
    CameraOutOfRange {
        /// Index in the frame's point list.
        index: usize,
        /// Camera index.
        camera: u16,
        /// Cameras known (32 without views: the width of the camera mask).
        cameras: usize,
    },
    /// The views have a different number of cameras and detection lists.
    #[error("{lists} detection lists for {cameras} cameras")]
    ViewCount {
        /// Detection lists.
        lists: usize,
        /// Cameras.
        cameras: usize,
    },
    /// A camera has more detections than the correspondence stage allows.
    #[error("camera {camera}: {count} detections exceed the limit of {max}",
        max = ocellus_triangulate::correspondence::MAX_DETECTIONS_PER_CAMERA)]
    TooManyDetections {
        /// Camera index.
        camera: usize,
        /// Number of detections.
        count: usize,
    },
    /// A 2-D detection is NaN or infinite.
    #[error("camera {camera}: detection {index} ({u}, {v}) is not finite")]
    NonFiniteDetection {
        /// Camera index.
        camera: usize,
        /// Index in that camera's list.
        index: usize,
        /// u.
        u: f64,
        /// v.
        v: f64,
    },
}

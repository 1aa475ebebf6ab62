//! The MAVLink interface to PX4 and ArduPilot: attitude commands out
//! ([`MavlinkAttitude`], an [`Actuator`](crate::actuator::Actuator)), mocap poses out
//! ([`VisionPoseSender`]), the vehicle's HEARTBEAT and ATTITUDE in ([`MavlinkLink`]).
//!
//! MAVLink 2, `common` dialect (the `mavlink` crate's generated types), unsigned frames,
//! over UDP (`udpout:`/`udpin:`) or a serial port ([`Endpoint`]). Our ids default to
//! a GCS (255/190, `MAV_TYPE_GCS`); on a companion computer use the vehicle's system id
//! with component 191 and [`OurType::OnboardController`]. See docs/INTERFACES.md for the
//! message mapping, the frame conversions with a worked example, and autopilot settings.
//!
//! ```no_run
//! use ocellus_control::actuator::Actuator;
//! use ocellus_control::attitude::AttitudeCommand;
//! use ocellus_control::mavlink_link::{
//!     AttitudeTargetConfig, MavlinkAttitude, MavlinkConfig, MavlinkLink,
//!     MocapPose, VisionConfig, VisionPoseSender,
//! };
//! use ocellus_clock::MonotonicClock;
//! # fn main() -> Result<(), ocellus_control::mavlink_link::MavlinkError> {
//! let link = MavlinkLink::open(&"udpout:127.0.0.1:14580".parse()?, MavlinkConfig::default(), MonotonicClock)?;
//! let mut fc = MavlinkAttitude::new(link, AttitudeTargetConfig::default());
//! let mut vision = VisionPoseSender::new(VisionConfig::default())?;
//! # let pose = MocapPose::new(0, nalgebra::Vector3::zeros(), nalgebra::UnitQuaternion::identity());
//! // every tracker frame:
//! vision.send(fc.link_mut(), &pose)?;
//! fc.set_yaw_enu_rad(pose.q_enu_flu.euler_angles().2)?;
//! // every servo tick:
//! fc.send(&AttitudeCommand { roll_rad: 0.0, pitch_rad: 0.0, yaw_rate_rad_s: 0.0, thrust: 0.5 })?;
//! # Ok(()) }
//! ```

mod attitude;
mod endpoint;
mod error;
mod link;
mod vision;

pub use attitude::{
    AttitudeTargetConfig, MavlinkAttitude, YawRateMapping, YawSource, attitude_command_from_target,
    set_attitude_target,
};
pub use endpoint::Endpoint;
pub use error::MavlinkError;
pub use link::{
    AutopilotState, CommandAck, DEFAULT_COMPONENT_ID, DEFAULT_HEARTBEAT_INTERVAL_NS,
    DEFAULT_SYSTEM_ID, DEFAULT_TARGET_COMPONENT, DEFAULT_TARGET_SYSTEM, DEFAULT_VEHICLE_TIMEOUT_NS,
    LinkCounters, MavlinkConfig, MavlinkLink, ONBOARD_COMPUTER_COMPONENT_ID, OurType, Received,
    VehicleAttitude, VehicleHeartbeat,
};
pub use vision::{
    EstimatorType, LocalFrame, MocapPose, VisionConfig, VisionCounters, VisionMessage,
    VisionPoseSender, urt_index,
};

/// The `mavlink` crate's common dialect (message structs and enums), for callers that
/// inspect what was sent or build their own messages for [`MavlinkLink::send_message`].
pub use mavlink::dialects::common;

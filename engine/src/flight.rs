//! One vehicle's position loop on vision, shared by the quadrotor experiment
//! (`crate::servo::quadrotor`) and the rig's offboard vehicles (`crate::outputs::offboard`):
//!
//! - [`estimator`]: rigid-body pose → position, velocity, yaw (fresh or not).
//! - [`plan`]: take-off, optional waypoint tour, hover.
//! - [`servo`]: one vehicle's loop tick: estimator → watchdog → cascade or safe action.
//!
//! Pure: no process, service or socket here; the callers own the clock and the link.

pub mod estimator;
pub mod plan;
pub mod servo;

/// A refused flight configuration.
#[derive(Debug, thiserror::Error)]
pub enum FlightError {
    /// A bad option or configuration (names the field).
    #[error("flight: {0}")]
    Config(String),
    /// A controller or watchdog refused its configuration.
    #[error("flight: {0}")]
    Control(#[from] ocellus_control::ControlError),
}

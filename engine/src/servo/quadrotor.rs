//! The quadrotor experiment (`ocellus servo quadrotor`, `docs/QUADROTOR.md`): one or two
//! simulated vehicles in the sim world, their marker patterns tracked by the cameras and
//! fusion as rigid bodies, each flown by its own PX4-style position cascade from the
//! `control` crate that sends (roll, pitch, yaw rate, thrust) over a [`SimLink`], as the
//! source experiment's ground computer did over its serial link.
//!
//! - [`crate::flight`]: the estimator, the flight plan and one vehicle's loop tick
//!   (shared with the rig's offboard vehicles).
//! - [`experiment`]: the session, the 50 Hz loop over all vehicles, fault injection,
//!   the summary and the plots.
//!
//! [`SimLink`]: crate::sim::link::SimLink

pub mod experiment;

/// Errors of the quadrotor experiment.
#[derive(Debug, thiserror::Error)]
pub enum QuadrotorError {
    /// A bad option or configuration (names the field).
    #[error("servo quadrotor: {0}")]
    Config(String),
    /// The flight loop refused its configuration.
    #[error(transparent)]
    Flight(#[from] crate::flight::FlightError),
    /// A controller or watchdog refused its configuration.
    #[error("servo quadrotor: {0}")]
    Control(#[from] ocellus_control::ControlError),
    /// The session (sim world, cameras, fusion) failed.
    #[error(transparent)]
    Session(#[from] crate::servo::session::SessionError),
    /// The sim link or world failed.
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    /// Writing the summary or a plot failed.
    #[error("{path}: {reason}")]
    Output {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        reason: String,
    },
}

//! Controllers, plant models, trajectories, the watchdog and the actuator trait.
//!
//! This crate knows nothing of cameras: it takes positions with timestamps and produces
//! commands. Of its siblings it depends only on the leaf clock crate (`ocellus-clock`),
//! whose absolute `CLOCK_MONOTONIC` is also the epoch of every frame stamp.
//!
//! Frames: the simulation world is ENU-like, **z up**, metres; vehicle bodies are FLU
//! (x forward, y left, z up). [`frames`] converts to the NED/FRD convention of
//! PX4/ArduPilot for the MAVLink interface.

pub mod actuator;
pub mod attitude;
pub mod cartesian;
pub mod error;
pub mod frames;
pub mod grbl;
pub mod loop_runner;
pub mod mavlink_link;
pub mod mixer;
pub mod noise;
pub mod pid;
pub mod plant;
pub mod position;
pub mod quadrotor;
pub mod trajectory;
pub mod vehicle;
pub mod watchdog;

pub use error::ControlError;

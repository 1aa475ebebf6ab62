//! Controllers, plant models, trajectories, the watchdog and the actuator trait.
//!
//! This crate knows nothing of cameras: it takes positions with timestamps and produces
//! commands. It depends on no sibling crate.

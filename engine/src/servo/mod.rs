//! The servo stage's runtime: experiment sessions (sim world + cameras + fusion), the
//! tracks client, and the experiments (`ocellus servo …`, `docs/SERVO.md`).

pub mod cartesian;
pub mod live;
pub mod plot;
pub mod quadrotor;
pub mod registration;
pub mod registration_file;
pub mod rig_registration;
pub mod session;
pub mod tracks;

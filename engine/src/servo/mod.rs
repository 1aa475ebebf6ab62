//! The servo stage's runtime: experiment sessions (sim world + cameras + fusion), the
//! tracks client, and the experiments (`ocellus servo …`, `docs/SERVO.md`).

pub mod session;
pub mod tracks;

//! `ocellus bench …`: measurements of the runtime's own parts, each reported against a
//! baseline measured in the same run (docs/WIRE.md).

pub mod fusion;
pub mod ipc;
pub mod latency;
pub mod serial_led;

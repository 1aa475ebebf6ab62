//! GenICam cameras (GigE Vision, USB3 Vision) through Aravis: the industrial cameras a
//! marker system is built from, with hardware or software triggers.
//!
//! * [`config`]: the rig file's `[cameras.source] kind = "genicam"` table and its
//!   validation.
//! * [`convert`]: the camera's pixel formats (Mono8, Mono10/12/16, Mono10p/12p,
//!   Mono10Packed/12Packed, Bayer 8-bit, RGB8) into the published GRAY8 / RGB24, straight
//!   into the caller's buffer.
//! * [`clock`]: the camera's tick clock → CLOCK_MONOTONIC (offset and drift through the
//!   least-delayed frames), frame ids → sequence.
//! * `device` and `enumerate` (the `genicam` feature, which links `libaravis-0.8`): the
//!   source itself and the cameras this host sees.
//!
//! Everything but `device` and `enumerate` is plain Rust, built and tested without
//! Aravis. The device tests run against Aravis's own GigE Vision camera emulator
//! (`arv-fake-gv-camera-0.8`, Debian's `aravis-tools`): `tests/genicam.rs`.

pub mod clock;
pub mod config;
pub mod convert;
#[cfg(feature = "genicam")]
pub mod device;
#[cfg(feature = "genicam")]
pub mod enumerate;

pub use config::{CameraPixelFormat, GenicamConfig, TriggerKind};
#[cfg(feature = "genicam")]
pub use device::GenicamSource;

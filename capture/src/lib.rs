//! Photons to 2-D: frame sources (synthetic, replay, V4L2 behind the `v4l` feature), the
//! frame wire types shared with the fusion stage, and 2-D marker detection.
//!
//! Depends on the geometry crate (`triangulate`) for the camera model and on the leaf
//! clock crate (`ocellus-clock`) for `CLOCK_MONOTONIC` stamps and the injectable clock.

pub mod charuco;
pub mod chessboard;
pub mod detect;
pub mod frame_dir;
pub mod frame_recorder;
pub mod genicam;
pub mod image;
pub mod ipc;
pub mod recording;
pub mod replay;
pub mod source;
pub mod synthetic;
pub mod synthetic_source;
pub mod transport;
#[cfg(feature = "v4l")]
pub mod v4l2;
pub mod wire;

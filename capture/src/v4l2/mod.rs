//! V4L2 cameras (the `v4l` feature): [`V4l2Source`] opens a device node from a rig-file
//! [`V4l2Config`], negotiates format, size, rate and exposure, and delivers frames as a
//! [`FrameSource`](crate::source::FrameSource): GREY, YUYV (passed through, its Y plane
//! as GRAY8 for bright markers, or RGB24 for colour), MJPEG (decoded to GRAY8 or RGB24)
//! and RGB3, stamped at mid-exposure on CLOCK_MONOTONIC.
//!
//! * [`config`]: the rig-file table and its validation.
//! * [`convert`] and [`mjpeg`]: pure pixel conversions into the caller's buffer.
//! * [`timestamp`]: driver clock → CLOCK_MONOTONIC, mid-exposure, sequence unwrapping,
//!   trigger offsets; pure.
//! * [`device`]: the source itself (needs a camera).
//! * [`enumerate`](mod@enumerate): the cameras on this machine and what they offer.
//!
//! Everything but `device` and `enumerate` is tested without hardware. The hardware tests
//! are `#[ignore]`d; run them with a camera at `/dev/video0` (a UVC webcam, or
//! `sudo modprobe v4l2loopback exclusive_caps=1` fed by
//! `ffmpeg -re -f lavfi -i testsrc=size=640x480:rate=30 -pix_fmt yuyv422 -f v4l2 /dev/video0`):
//! `cargo test -p ocellus-capture --features v4l -- --ignored`
//! (`OCELLUS_V4L2_DEVICE` picks another node).

pub mod config;
pub mod convert;
pub mod device;
pub mod enumerate;
pub mod mjpeg;
pub mod timestamp;

#[cfg(test)]
mod hardware_tests;

pub use config::{CameraPixelFormat, OutputFormat, StampPoint, V4l2Config};
pub use device::{FPS_TOLERANCE, GrantedSettings, V4l2Source};
pub use enumerate::{CameraInfo, enumerate};

//! Tests that need a V4L2 camera; `#[ignore]`d so CI passes without one.
//!
//! Run with a camera at `/dev/video0` (or set `OCELLUS_V4L2_DEVICE`):
//! `cargo test -p ocellus-capture --features v4l -- --ignored`. Without a webcam:
//!
//! ```sh
//! sudo apt-get install v4l2loopback-dkms ffmpeg
//! sudo modprobe v4l2loopback exclusive_caps=1 video_nr=0
//! ffmpeg -re -f lavfi -i testsrc=size=640x480:rate=30 -pix_fmt yuyv422 -f v4l2 /dev/video0 &
//! ```
//!
//! The tests ask for 640×480 YUYV at 30 Hz, which every UVC webcam and the command above
//! provide; v4l2loopback has no exposure control, so they leave exposure alone.

use std::path::PathBuf;

use ocellus_clock::monotonic_ns;

use super::*;
use crate::source::{FrameSource, SourceError, TriggerSchedule};

fn device() -> PathBuf {
    std::env::var_os("OCELLUS_V4L2_DEVICE")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from("/dev/video0"))
}

fn config(output: OutputFormat) -> V4l2Config {
    V4l2Config {
        device: device(),
        width: 640,
        height: 480,
        fps: 30,
        pixel_format: CameraPixelFormat::Yuyv,
        exposure_us: None,
        output,
        stamp_point: StampPoint::Auto,
        buffers: 4,
        schedule: None,
    }
}

/// Needs a camera at /dev/video0 (see the module docs).
#[test]
#[ignore = "needs a V4L2 camera at /dev/video0 (see capture/src/v4l2/hardware_tests.rs)"]
fn enumerate_lists_the_camera() {
    let cams = enumerate();
    println!("{cams:#?}");
    let dev = device();
    let cam = cams
        .iter()
        .flatten()
        .find(|c| c.path == dev)
        .expect("camera listed");
    assert!(cam.formats.iter().any(|f| f.fourcc == "YUYV"), "{cam}");
}

/// Needs a camera at /dev/video0 (see the module docs): 60 frames of YUYV → GRAY8 with
/// increasing sequence numbers and stamps that are recent, increasing and ~1/30 s apart.
#[test]
#[ignore = "needs a V4L2 camera at /dev/video0 (see capture/src/v4l2/hardware_tests.rs)"]
fn streams_gray_frames_with_monotonic_mid_exposure_stamps() {
    let mut cam = V4l2Source::open("hw", config(OutputFormat::Gray8)).unwrap();
    println!("{cam:?}");
    let mut buf = vec![0u8; cam.geometry().payload_len()];
    let mut last: Option<crate::source::FrameInfo> = None;
    let mut first_stamp = 0;
    for i in 0..60 {
        let info = cam
            .next_frame(&mut buf)
            .unwrap()
            .expect("a camera does not end");
        let now = monotonic_ns();
        assert!(
            info.exposure_mid_ns <= now,
            "stamp in the future: {info:?} now {now}"
        );
        assert!(
            now - info.exposure_mid_ns < 500_000_000,
            "stamp too old: {info:?} now {now}"
        );
        if let Some(prev) = last {
            assert!(info.sequence > prev.sequence);
            assert!(info.exposure_mid_ns > prev.exposure_mid_ns);
        } else {
            first_stamp = info.exposure_mid_ns;
        }
        assert_eq!(info.trigger_offset_ns, 0);
        last = Some(info);
        if i == 59 {
            let span = info.exposure_mid_ns - first_stamp;
            let per_frame = span as f64 / info.sequence.max(1) as f64;
            assert!(
                (per_frame - 33.3e6).abs() < 5e6,
                "frame period {per_frame} ns"
            );
        }
    }
    assert!(buf.iter().any(|&b| b != buf[0]), "frame is flat");
    println!(
        "clock mapping {:?}, skipped {}",
        cam.clock_mapping(),
        cam.skipped_frames()
    );
}

/// Needs a camera at /dev/video0: RGB24 and YUYV passthrough open and deliver, and a
/// schedule gives offsets within half a period.
#[test]
#[ignore = "needs a V4L2 camera at /dev/video0 (see capture/src/v4l2/hardware_tests.rs)"]
fn rgb_and_passthrough_frames_and_trigger_offsets() {
    for output in [OutputFormat::Rgb24, OutputFormat::Yuyv] {
        let mut c = config(output);
        c.schedule = Some(TriggerSchedule {
            period_ns: 33_333_333,
            offset_ns: 0,
            start_ns: monotonic_ns(),
        });
        let mut cam = V4l2Source::open("hw", c).unwrap();
        let mut buf = vec![0u8; cam.geometry().payload_len()];
        for _ in 0..10 {
            let info = cam.next_frame(&mut buf).unwrap().unwrap();
            assert!(info.trigger_offset_ns.abs() <= 16_666_667, "{info:?}");
        }
    }
}

/// Needs a camera at /dev/video0: an impossible size is refused with a message naming
/// the camera, the device and what the camera offers.
#[test]
#[ignore = "needs a V4L2 camera at /dev/video0 (see capture/src/v4l2/hardware_tests.rs)"]
fn refused_settings_name_camera_and_device() {
    let mut c = config(OutputFormat::Gray8);
    c.width = 7680;
    c.height = 4320;
    let e = V4l2Source::open("cam-x", c).unwrap_err();
    let msg = e.to_string();
    println!("{msg}");
    assert!(matches!(e, SourceError::Device { .. }));
    assert!(
        msg.contains("cam-x") && msg.contains(&device().display().to_string()),
        "{msg}"
    );
    assert!(msg.contains("offers"), "{msg}");
}

/// Runs anywhere: a node that does not exist is a clear open error, not a panic.
#[test]
fn a_missing_device_is_a_clear_error() {
    let mut c = config(OutputFormat::Gray8);
    c.device = PathBuf::from("/dev/ocellus-no-such-video-node");
    let msg = V4l2Source::open("cam-y", c).unwrap_err().to_string();
    assert!(
        msg.contains("cam-y") && msg.contains("/dev/ocellus-no-such-video-node"),
        "{msg}"
    );
    assert!(msg.contains("plugged in"), "{msg}");
}

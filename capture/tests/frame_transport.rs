//! Frame transport conformance tests, in-process over `local::Service`, each test under its
//! own iceoryx2 prefix and rig name so that parallel tests never meet.

use core::time::Duration;

use iceoryx2::node::Node;
use iceoryx2::prelude::local;
use ocellus_capture::image::{ImageBuf, PixelFormat};
use ocellus_capture::transport::{
    FrameGeometry, FramePublisher, FrameStamps, FrameSubscriber, TransportError,
    config_with_prefix, create_node, frames_service_name,
};
use ocellus_capture::wire::FrameHeader;

fn node(test: &str) -> Result<Node<local::Service>, TransportError> {
    let prefix = format!("ocellus_t{}_{test}_", std::process::id());
    create_node::<local::Service>(&config_with_prefix(&prefix)?)
}

fn pattern(width: u32, height: u32, format: PixelFormat, seed: u8) -> ImageBuf {
    let mut img = match ImageBuf::new(width, height, format) {
        Ok(img) => img,
        Err(e) => unreachable!("test pattern {width}x{height}: {e}"),
    };
    for (i, b) in img.data_mut().iter_mut().enumerate() {
        *b = (i as u8).wrapping_mul(31).wrapping_add(seed);
    }
    img
}

#[test]
fn service_names_follow_the_convention() {
    assert_eq!(
        frames_service_name("lab", "cam0").unwrap(),
        "ocellus/lab/cam/cam0/frames"
    );
    for (rig, cam) in [("", "cam0"), ("lab", ""), ("a/b", "cam0"), ("lab", "c am")] {
        let err = frames_service_name(rig, cam).unwrap_err();
        assert!(matches!(err, TransportError::InvalidName { .. }), "{err}");
    }
}

#[test]
fn round_trip_carries_bytes_and_header() {
    let node = node("roundtrip").unwrap();
    let geometry = FrameGeometry::new(64, 48, PixelFormat::Rgb24).unwrap();
    let subscriber = FrameSubscriber::create(&node, "rt", "cam1").unwrap();
    let mut publisher = FramePublisher::create(&node, "rt", "cam1", 1, geometry).unwrap();
    let img = pattern(64, 48, PixelFormat::Rgb24, 7);
    let stamps = FrameStamps {
        exposure_mid_ns: 123_456,
        trigger_offset_ns: -2_000,
    };
    let sent = publisher.publish(&img.view(), stamps).unwrap();

    let frame = subscriber
        .wait_latest(Duration::from_secs(1))
        .unwrap()
        .expect("a frame");
    let h: FrameHeader = *frame.header();
    assert_eq!(h, sent);
    assert!(h.is_current());
    assert_eq!(
        (h.camera_index, h.sequence, h.width, h.height, h.stride),
        (1, 0, 64, 48, 192)
    );
    assert_eq!(h.format(), Some(PixelFormat::Rgb24));
    assert_eq!(h.payload_len as usize, 64 * 48 * 3);
    assert_eq!(h.exposure_mid_ns, 123_456);
    assert_eq!(h.trigger_offset_ns, -2_000);
    assert!(h.publish_ns >= 123_456);
    assert_eq!(frame.pixels(), img.data());
    let view = frame.image().unwrap();
    assert_eq!((view.width(), view.height()), (64, 48));
    drop(frame);

    // In-place (zero-copy) path: write the loan, then send.
    let mut loan = publisher.loan().unwrap();
    assert_eq!(loan.pixels_mut().len(), 64 * 48 * 3);
    loan.pixels_mut()[5] = 99;
    let sent = loan.send(FrameStamps::default()).unwrap();
    assert_eq!(sent.sequence, 1);
    let frame = subscriber.receive_latest().unwrap().expect("second frame");
    assert_eq!(frame.header().sequence, 1);
    assert_eq!(frame.pixels()[5], 99);
    assert_eq!(frame.pixels()[4], 0);
    assert_eq!(subscriber.stats().frames, 2);
    assert_eq!(subscriber.stats().dropped, 0);
}

#[test]
fn slow_subscriber_gets_newest_and_counts_drops() {
    let node = node("overflow").unwrap();
    let geometry = FrameGeometry::new(32, 16, PixelFormat::Gray8).unwrap();
    let subscriber = FrameSubscriber::create(&node, "of", "cam0").unwrap();
    let mut publisher = FramePublisher::create(&node, "of", "cam0", 0, geometry).unwrap();

    let img = pattern(32, 16, PixelFormat::Gray8, 0);
    publisher
        .publish(&img.view(), FrameStamps::default())
        .unwrap();
    assert_eq!(
        subscriber
            .receive_latest()
            .unwrap()
            .unwrap()
            .header()
            .sequence,
        0
    );

    // The subscriber "sleeps" while ten more frames go out; none of these sends may block
    // or fail although the subscriber buffers only two.
    for seed in 1..=10u8 {
        let img = pattern(32, 16, PixelFormat::Gray8, seed);
        publisher
            .publish(&img.view(), FrameStamps::default())
            .unwrap();
    }
    assert_eq!(publisher.next_sequence(), 11);

    let frame = subscriber.receive_latest().unwrap().expect("newest frame");
    assert_eq!(frame.header().sequence, 10);
    assert_eq!(
        frame.pixels(),
        pattern(32, 16, PixelFormat::Gray8, 10).data()
    );
    let stats = subscriber.stats();
    assert_eq!(stats.frames, 2);
    assert_eq!(stats.dropped, 9, "{stats:?}");
    // Frame 9 was still buffered (buffer of 2) and skipped for 10; 1..=8 were overwritten.
    assert_eq!(stats.superseded, 1, "{stats:?}");
    drop(frame);
    assert!(subscriber.receive_latest().unwrap().is_none());
}

#[test]
fn wrong_frame_size_is_an_error_naming_the_camera() {
    let node = node("mismatch").unwrap();
    let geometry = FrameGeometry::new(32, 16, PixelFormat::Gray8).unwrap();
    let mut publisher = FramePublisher::create(&node, "mm", "left_cam", 0, geometry).unwrap();
    for img in [
        pattern(32, 17, PixelFormat::Gray8, 0),
        pattern(16, 16, PixelFormat::Rgb24, 0),
    ] {
        let err = publisher
            .publish(&img.view(), FrameStamps::default())
            .unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, TransportError::FrameMismatch { .. }), "{msg}");
        assert!(msg.contains("left_cam"), "{msg}");
        assert!(msg.contains("ocellus/mm/cam/left_cam/frames"), "{msg}");
    }
    assert_eq!(publisher.next_sequence(), 0);
}

#[test]
fn second_publisher_is_refused_with_the_camera_named() {
    let node = node("twopub").unwrap();
    let geometry = FrameGeometry::new(8, 8, PixelFormat::Gray8).unwrap();
    let _first = FramePublisher::create(&node, "tp", "cam0", 0, geometry).unwrap();
    let err = FramePublisher::create(&node, "tp", "cam0", 0, geometry).unwrap_err();
    assert!(err.to_string().contains("cam0"), "{err}");
}

#[test]
fn invalid_geometry_is_rejected() {
    assert!(FrameGeometry::new(0, 10, PixelFormat::Gray8).is_err());
    assert!(FrameGeometry::new(3, 2, PixelFormat::Yuyv).is_err());
    assert!(FrameGeometry::with_stride(10, 10, 9, PixelFormat::Gray8).is_err());
    let g = FrameGeometry::with_stride(10, 4, 16, PixelFormat::Gray8).unwrap();
    assert_eq!(g.payload_len(), 64);
}

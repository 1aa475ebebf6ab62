//! Multi-process tests of `ocellus capture`: frames on the trigger schedule through
//! iceoryx2, clean shutdown on SIGINT/SIGTERM, recovery after SIGKILL, clear errors,
//! recording and replay. Each test has its own rig name and iceoryx2 prefix.
//!
//! No assertion bounds a run time; waits have generous timeouts only so that a broken
//! process fails the test instead of hanging it.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::time::Duration;

use common::capture::{TestRig, signal, wait_exit};
use iceoryx2::prelude::ipc;
use ocellus_capture::recording::RecordingReader;
use ocellus_capture::transport::{FrameSubscriber, create_node};
use ocellus_capture::wire::FrameHeader;

const PERIOD_NS: u64 = 20_000_000; // 50 Hz
const OFFSET_NS: i64 = 250_000;
const EXPOSURE_NS: u64 = 1_000_000;
const READOUT_NS: u64 = 2_000_000;

/// One synthetic camera `cam_b` (calibration index 1) at 50 Hz, offset 250 µs.
fn rig_body() -> String {
    format!(
        "[trigger]\nrate_hz = 50.0\n[exposure]\nexposure_us = {}\n\
         [[cameras]]\nname = \"cam_b\"\noffset_us = {}\n\
         [cameras.source]\nkind = \"synthetic\"\nreadout_latency_us = {}\n",
        EXPOSURE_NS / 1000,
        OFFSET_NS / 1000,
        READOUT_NS / 1000
    )
}

/// Receives `n` frames (headers only), waiting at most 30 s for each.
fn receive(rig: &TestRig, n: usize) -> Vec<FrameHeader> {
    let node = create_node::<ipc::Service>(&rig.config()).unwrap();
    let sub = FrameSubscriber::create(&node, &rig.name, "cam_b").unwrap();
    let mut out = Vec::new();
    while out.len() < n {
        let frame = sub
            .wait_latest(Duration::from_secs(30))
            .unwrap()
            .expect("no frame within 30 s");
        assert_eq!(frame.pixels().len(), 640 * 480);
        out.push(*frame.header());
    }
    out
}

fn check_on_schedule(headers: &[FrameHeader]) {
    for h in headers {
        assert!(h.is_current());
        assert_eq!(
            (h.camera_index, h.width, h.height, h.stride),
            (1, 640, 480, 640)
        );
        assert_eq!(h.payload_len, 640 * 480);
        assert_eq!(h.pixel_format, 1, "GRAY8");
        assert_eq!(h.trigger_offset_ns, OFFSET_NS);
        // Exposure exactly on the common grid (trigger 0 at CLOCK_MONOTONIC 0) + offset.
        assert_eq!(
            (h.exposure_mid_ns - OFFSET_NS as u64) % PERIOD_NS,
            0,
            "{h:?}"
        );
        // Published no earlier than the end of the exposure plus the readout.
        assert!(
            h.publish_ns >= h.exposure_mid_ns + EXPOSURE_NS / 2 + READOUT_NS,
            "{h:?}"
        );
        // …and not absurdly later (a loose sanity bound, not a speed claim).
        assert!(h.publish_ns < h.exposure_mid_ns + 10_000_000_000, "{h:?}");
    }
    for w in headers.windows(2) {
        assert!(w[1].sequence > w[0].sequence);
        let dt = w[1].exposure_mid_ns - w[0].exposure_mid_ns;
        assert!(dt >= PERIOD_NS && dt % PERIOD_NS == 0, "{dt}");
    }
}

#[test]
fn frames_arrive_on_the_schedule_and_sigint_leaves_no_files() {
    let rig = TestRig::new("sched", &rig_body());
    // A subscriber that never reads: it must not hold the camera up (safe overflow).
    let idle_node = create_node::<ipc::Service>(&rig.config()).unwrap();
    let idle = FrameSubscriber::create(&idle_node, &rig.name, "cam_b").unwrap();
    let child = rig.spawn_capture("cam_b", &[]);
    let headers = receive(&rig, 15);
    drop((idle, idle_node));
    check_on_schedule(&headers);
    // Most frames are one period apart; the subscriber's newest-frame policy may skip some
    // on a loaded machine, so only check that the span is covered.
    let span = headers[14].exposure_mid_ns - headers[0].exposure_mid_ns;
    assert!(span >= 14 * PERIOD_NS);
    signal(&child, "INT");
    let (status, stderr) = wait_exit(child, Duration::from_secs(30));
    assert!(status.success(), "{status}\n{stderr}");
    assert!(stderr.contains("capture ended"), "{stderr}");
    let left = rig.leftover_files();
    assert!(left.is_empty(), "files left behind: {left:?}");
}

#[test]
fn sigterm_also_shuts_down_cleanly() {
    let rig = TestRig::new("term", &rig_body());
    let child = rig.spawn_capture("cam_b", &[]);
    receive(&rig, 2);
    signal(&child, "TERM");
    let (status, stderr) = wait_exit(child, Duration::from_secs(30));
    assert!(status.success(), "{status}\n{stderr}");
    assert!(
        rig.leftover_files().is_empty(),
        "{:?}",
        rig.leftover_files()
    );
}

#[test]
fn after_sigkill_the_next_start_cleans_the_stale_resources() {
    let rig = TestRig::new("kill", &rig_body());
    let child = rig.spawn_capture("cam_b", &[]);
    receive(&rig, 2);
    signal(&child, "KILL");
    let (status, _) = wait_exit(child, Duration::from_secs(30));
    assert!(!status.success());
    // The killed process could not clean up: its node and service files are still there.
    let stale = rig.leftover_files();
    assert!(!stale.is_empty(), "SIGKILL left nothing behind?");
    // A new capture process of the same camera starts (one publisher per service: this
    // only works if the dead one was removed) and publishes from sequence 0 again.
    let child = rig.spawn_capture("cam_b", &[]);
    let headers = receive(&rig, 3);
    check_on_schedule(&headers);
    assert!(headers[0].sequence < 50, "{:?}", headers[0]);
    signal(&child, "INT");
    let (status, stderr) = wait_exit(child, Duration::from_secs(30));
    assert!(status.success(), "{status}\n{stderr}");
    let left = rig.leftover_files();
    assert!(left.is_empty(), "stale files not cleaned: {left:?}");
}

#[test]
fn unknown_camera_is_a_clear_error() {
    let rig = TestRig::new("nocam", &rig_body());
    let child = rig.spawn_capture("cam_q", &[]);
    let (status, stderr) = wait_exit(child, Duration::from_secs(30));
    assert!(!status.success());
    assert!(
        stderr.contains("cam_q") && stderr.contains("cam_b") && stderr.contains("rig.toml"),
        "{stderr}"
    );
}

#[test]
fn record_then_replay_reproduces_the_headers() {
    let rig = TestRig::new("rec", &rig_body());
    let rec = rig.dir.path().join("cam_b.ocrec");
    let child = rig.spawn_capture(
        "cam_b",
        &["--frames", "8", "--record", rec.to_str().unwrap()],
    );
    let (status, stderr) = wait_exit(child, Duration::from_secs(60));
    assert!(status.success(), "{status}\n{stderr}");
    let mut reader = RecordingReader::open(&rec).unwrap();
    assert_eq!((reader.frames(), reader.camera()), (8, "cam_b"));
    let mut buf = vec![0u8; 640 * 480];
    let mut recorded = Vec::new();
    while let Some(h) = reader.next_frame(&mut buf).unwrap() {
        recorded.push(h);
    }
    check_on_schedule(&recorded);
    assert_eq!(recorded[0].sequence, 0);

    // Replay it, stamps kept, at recorded speed; the replayed frames carry the recorded
    // exposure stamps.
    let body = format!(
        "[trigger]\nrate_hz = 50.0\n[[cameras]]\nname = \"cam_b\"\n\
         [cameras.source]\nkind = \"replay\"\npath = \"{}\"\nstamps = \"keep\"\n",
        rec.display()
    );
    let replay_rig = TestRig::new("replay", &body);
    let node = create_node::<ipc::Service>(&replay_rig.config()).unwrap();
    let sub = FrameSubscriber::create(&node, &replay_rig.name, "cam_b").unwrap();
    let child = replay_rig.spawn_capture("cam_b", &[]);
    let mut seen = Vec::new();
    while let Some(frame) = sub.wait_latest(Duration::from_secs(10)).unwrap() {
        seen.push(frame.header().exposure_mid_ns);
        if seen.len() == 8 {
            break;
        }
    }
    let (status, stderr) = wait_exit(child, Duration::from_secs(30));
    assert!(
        status.success(),
        "replay ends normally at the end: {status}\n{stderr}"
    );
    assert!(!seen.is_empty());
    let recorded_stamps: Vec<u64> = recorded.iter().map(|h| h.exposure_mid_ns).collect();
    for s in &seen {
        assert!(recorded_stamps.contains(s), "{s} not recorded");
    }
}

#[test]
fn a_camera_that_fails_ends_the_process_with_an_error() {
    // A recording whose third frame is damaged: the replayed camera "vanishes" there.
    let rig = TestRig::new("fail", &rig_body());
    let rec = rig.dir.path().join("bad.ocrec");
    let child = rig.spawn_capture(
        "cam_b",
        &["--frames", "4", "--record", rec.to_str().unwrap()],
    );
    let (status, stderr) = wait_exit(child, Duration::from_secs(60));
    assert!(status.success(), "{stderr}");
    let mut bytes = std::fs::read(&rec).unwrap();
    let third = 128 + 2 * (80 + 640 * 480);
    bytes[third..third + 4].copy_from_slice(b"XXXX");
    std::fs::write(&rec, bytes).unwrap();
    let body = format!(
        "[trigger]\nrate_hz = 50.0\n[[cameras]]\nname = \"cam_b\"\n\
         [cameras.source]\nkind = \"replay\"\npath = \"{}\"\nspeed = \"max\"\n",
        rec.display()
    );
    let replay_rig = TestRig::new("failreplay", &body);
    let child = replay_rig.spawn_capture("cam_b", &[]);
    let (status, stderr) = wait_exit(child, Duration::from_secs(30));
    assert!(!status.success(), "{stderr}");
    assert!(
        stderr.contains("bad.ocrec")
            && stderr.contains("frame 2")
            && stderr.contains("after 2 frames"),
        "{stderr}"
    );
    assert!(
        replay_rig.leftover_files().is_empty(),
        "{:?}",
        replay_rig.leftover_files()
    );
}

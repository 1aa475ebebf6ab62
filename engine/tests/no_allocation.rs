//! "No allocation per frame" on the hot paths, counted: this binary's global allocator is
//! the testkit's [`Counting`] (allocations of the calling thread), and each test runs its
//! path warmed up and asserts the count did not move.
//!
//! - the fusion thread's frame set: the synthetic cameras' renderer, detection (full
//!   frame and ROI windows, on a one-thread rayon pool that is the test's own thread, so
//!   the detectors' work is counted too), the matcher, the tracker with a rigid body,
//!   the message, and the session recorder's `record` (its writer thread is not counted:
//!   the claim is that the fusion thread never allocates);
//! - the camera process's raw-frame recorder (`stage` + `commit`) and the direct
//!   recording writer (`write_frame`);
//! - the servo's 50 Hz tick (tracks subscription, vision reader, estimator, controller,
//!   the sim link's send), over iceoryx2 in this process: the one allocation per tick is
//!   iceoryx2 0.10's own, inside `Publisher::loan_uninit` (see the test), counted exactly;
//! - the Grbl status parsers (the look-and-move loop parses a report every poll).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use iceoryx2::prelude::*;
use nalgebra::Vector3;
use ocellus_capture::frame_recorder::FrameRecorder;
use ocellus_capture::image::{ImageBuf, PixelFormat};
use ocellus_capture::recording::RecordingWriter;
use ocellus_capture::synthetic::{RenderSettings, SyntheticRenderer};
use ocellus_capture::transport::FrameGeometry;
use ocellus_capture::wire::FrameHeader;
use ocellus_control::trajectory::Reference;
use ocellus_engine::fusion::pipeline::{FusionPipeline, PipelineConfig};
use ocellus_engine::fusion::stage::{StageConfig, open_tracks_service};
use ocellus_engine::recorder::{RecordOutcome, SessionRecorder};
use ocellus_engine::rig::servo::Mode;
use ocellus_engine::servo::cartesian::CartesianError;
use ocellus_engine::servo::cartesian::controller::ControllerConfig;
use ocellus_engine::servo::cartesian::servo_loop::{LoopHost, LoopSetup, ServoLoop};
use ocellus_engine::servo::cartesian::vision::{ToolModel, VisionReader};
use ocellus_engine::servo::registration::RobotFromWorld;
use ocellus_engine::servo::tracks::TracksClient;
use ocellus_engine::sim::cameras::demo_cameras;
use ocellus_engine::sim::link::SimLink;
use ocellus_engine::sim::mocap::{BODY_ID, DemoScene};
use ocellus_engine::sim::service::WorldSubscriber;
use ocellus_engine::wire::{POSE_KABSCH, RigidBodyPose, TrackedPoint, TracksMessage};
use ocellus_testkit::alloc::{Counting, counted};
use ocellus_triangulate::calibration_file::Calibration;

#[global_allocator]
static ALLOC: Counting = Counting;

/// A unique name per test process (the iceoryx2 services live in /dev/shm).
fn unique(what: &str) -> String {
    format!("noalloc_{what}_{}", std::process::id())
}

#[test]
fn a_fusion_frame_set_from_render_to_record_allocates_nothing() {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .use_current_thread()
        .build()
        .unwrap();
    pool.install(|| {
        // The detection runs inline on this (counted) thread, not on other workers.
        assert_eq!(rayon::current_num_threads(), 1);
        let cams = demo_cameras(4).unwrap();
        let scene = DemoScene::new(0);
        let mut renderers: Vec<SyntheticRenderer> = cams
            .iter()
            .enumerate()
            .map(|(i, c)| {
                let settings = RenderSettings {
                    seed: 11 + i as u64,
                    ..RenderSettings::default()
                };
                SyntheticRenderer::new(c.clone(), settings).unwrap()
            })
            .collect();
        let mut bufs: Vec<ImageBuf> = renderers.iter().map(|r| r.new_frame().unwrap()).collect();
        let cfg = PipelineConfig {
            rigid_bodies: vec![ocellus_engine::sim::mocap::body_config()],
            ..PipelineConfig::default()
        };
        let mut pipeline = FusionPipeline::new(&cams, cfg.clone()).unwrap();
        let cal = Calibration {
            cameras: cams.clone(),
            metadata: Default::default(),
        };
        let stage = StageConfig {
            rig: unique("fusion"),
            cameras: cams.iter().map(|c| c.name().to_owned()).collect(),
            period_ns: 10_000_000,
            tolerance_ns: 2_000_000,
            deadline_ns: 8_000_000,
            min_cameras: 2,
            pipeline: cfg,
            warmup_sets: 0,
            realtime: Default::default(),
            mask_updates: Default::default(),
        };
        let dir = tempfile::tempdir().unwrap();
        let mut recorder =
            SessionRecorder::create(dir.path().join("session"), &cal, &stage).unwrap();
        let mut msg = TracksMessage::default();
        let mut truth = Vec::with_capacity(64);
        let mut full_sweeps = 0;
        let mut roi_sets = 0;
        let mut frame_set = |k: u64, msg: &mut TracksMessage| {
            let t = 1_000_000_000 + k * 10_000_000;
            for (r, b) in renderers.iter_mut().zip(bufs.iter_mut()) {
                r.render(&scene, t, b, &mut truth).unwrap();
            }
            let views = [
                Some(bufs[0].view()),
                Some(bufs[1].view()),
                Some(bufs[2].view()),
                Some(bufs[3].view()),
            ];
            let report = pipeline.detect(&views, t).unwrap();
            pipeline.fuse(t, msg, || {}).unwrap();
            msg.stamps.exposure_ns = t;
            assert_eq!(recorder.record(msg, &pipeline), RecordOutcome::Queued);
            report.full_frame
        };
        // Warm-up: the tracker confirms its tracks and the body, buffers reach their size.
        for k in 0..40 {
            frame_set(k, &mut msg);
        }
        let ((), allocations) = counted(|| {
            for k in 40..240 {
                if frame_set(k, &mut msg) {
                    full_sweeps += 1;
                } else {
                    roi_sets += 1;
                }
            }
        });
        // The path did the real work: both detection modes, every marker, the body posed.
        assert!(
            full_sweeps >= 15 && roi_sets >= 150,
            "{full_sweeps} {roi_sets}"
        );
        // (The demo scene's 3 free markers and the 4-marker body; one may be hidden.)
        assert!(msg.n_points >= 6, "{:?}", msg.points());
        assert!(
            msg.bodies()
                .iter()
                .any(|b| b.id == BODY_ID && b.method == POSE_KABSCH),
            "{:?}",
            msg.bodies()
        );
        assert_eq!(
            allocations, 0,
            "200 frame sets (render, detect, match, track, record) allocated {allocations} times"
        );
        let report = recorder.finish().unwrap();
        assert_eq!(report.records, 240, "{report:?}");
    });
}

#[test]
fn raw_frame_recording_allocates_nothing_per_frame() {
    let dir = tempfile::tempdir().unwrap();
    let geometry = FrameGeometry::new(640, 480, PixelFormat::Gray8).unwrap();
    let pixels = vec![7u8; 640 * 480];
    let header = |seq: u64| FrameHeader {
        sequence: seq,
        width: 640,
        height: 480,
        stride: 640,
        payload_len: 640 * 480,
        pixel_format: PixelFormat::Gray8 as u32,
        exposure_mid_ns: 1_000 + seq * 10_000_000,
        publish_ns: 2_000 + seq * 10_000_000,
        ..FrameHeader::default()
    };
    // The camera loop's recorder: copy into a pool buffer, hand it to the writer thread.
    let mut r = FrameRecorder::create(dir.path().join("pool.ocrec"), "cam0", geometry, 8).unwrap();
    let mut staged = 0;
    let ((), allocations) = counted(|| {
        for seq in 0..200 {
            // A full pool drops the frame (counted, no allocation either); here each
            // frame waits for a free buffer so that all 200 go through the pool.
            while !r.stage(&pixels) {
                std::thread::sleep(std::time::Duration::from_millis(1));
            }
            staged += 1;
            r.commit(&header(seq));
        }
    });
    assert_eq!(staged, 200);
    assert_eq!(
        allocations, 0,
        "the frame recorder allocated {allocations} times"
    );
    let report = r.finish().unwrap();
    // Every staged frame was written; the retries above are the drops.
    assert_eq!(report.written, 200, "{report:?}");

    // The direct writer (replay's and the tools' path).
    let mut w = RecordingWriter::create(dir.path().join("direct.ocrec"), "cam0", geometry).unwrap();
    w.write_frame(&header(0), &pixels).unwrap();
    let ((), allocations) = counted(|| {
        for seq in 1..100 {
            w.write_frame(&header(seq), &pixels).unwrap();
        }
    });
    assert_eq!(
        allocations, 0,
        "the recording writer allocated {allocations} times"
    );
    assert_eq!(w.finish().unwrap(), 100);
}

struct Host {
    tracks: TracksClient,
}

impl LoopHost for Host {
    fn poll(&mut self, _now_ns: u64, _loop_t_s: Option<f64>) -> Result<bool, CartesianError> {
        Ok(false)
    }
    fn tracks(&self) -> &TracksClient {
        &self.tracks
    }
    fn world(&self) -> Option<&WorldSubscriber<ipc::Service>> {
        None
    }
}

#[test]
fn a_servo_tick_allocates_only_iceoryx2s_loan() {
    let rig = unique("servo");
    let node = ocellus_capture::transport::create_node::<ipc::Service>(
        &iceoryx2::config::Config::default(),
    )
    .unwrap();
    let tool = ToolModel {
        body_id: 3,
        tip_in_plate_m: Vector3::new(0.0, 0.0, -0.1),
        markers_m: vec![
            Vector3::new(0.04, 0.0, 0.0),
            Vector3::new(0.0, 0.05, 0.0),
            Vector3::new(-0.03, -0.03, 0.02),
        ],
    };
    let mut host = Host {
        tracks: TracksClient::create(&node, &rig).unwrap(),
    };
    let mut link = SimLink::<Reference>::create(&node, &rig, 1).unwrap();
    let lo = Vector3::new(-0.5, -0.5, 0.0);
    let hi = Vector3::new(0.5, 0.5, 1.5);
    let mut lp = ServoLoop::new(
        LoopSetup {
            config: ControllerConfig::new(Mode::Closed, lo, hi, 100_000_000),
            transform: RobotFromWorld::new(Default::default(), Vector3::zeros()),
            hold_at: Reference {
                position_m: Vector3::new(0.0, 0.0, 1.0),
                velocity_m_s: Vector3::zeros(),
            },
            target_entity: 0,
            gantry_entity: 1,
            max_ticks: 1_000,
            trace_ticks: 20,
            settle_window_s: 1.0,
            settle_band_m: 0.002,
        },
        VisionReader::new(tool),
    )
    .unwrap();
    // The fusion stage's stand-in, at 100 Hz on its own thread: the tool plate (its tip
    // a few mm from the target) and the target as a free point, stamped now.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let fusion = {
        let (rig, stop) = (rig.clone(), stop.clone());
        std::thread::spawn(move || {
            let node = ocellus_capture::transport::create_node::<ipc::Service>(
                &iceoryx2::config::Config::default(),
            )
            .unwrap();
            let publisher = open_tracks_service(&node, &rig)
                .unwrap()
                .publisher_builder()
                .create()
                .unwrap();
            let mut k = 0;
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                publish(&publisher, k);
                k += 1;
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
        })
    };
    lp.acquire(&mut host, &mut link, 5.0).unwrap();
    for _ in 0..30 {
        lp.tick(&mut host, &mut link).unwrap();
    }
    let mut allocations = 0;
    let sent_before = link.sent();
    for _ in 0..100 {
        let (r, n) = counted(|| lp.tick(&mut host, &mut link));
        r.unwrap();
        allocations += n;
    }
    let sent = link.sent() - sent_before;
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    fusion.join().unwrap();
    let out = lp.finish();
    // It ran the loop for real: commands computed from fresh measurements and sent.
    assert!(
        out.commands >= 100,
        "{} commands, {} holds",
        out.commands,
        out.holds
    );
    // Every tick sent one command (or hold) over the sim link's iceoryx2 publisher, and
    // iceoryx2 0.10's `loan_uninit` allocates one small reference-counted block per
    // sample (`ChunkMutSharedState::new` → `Rc::new`, iceoryx2-cal
    // `arc_sync_policy/single_threaded.rs`). That one is upstream's; everything of ours
    // in the tick (receive, vision, estimator, controller, figures) allocates nothing.
    assert_eq!(sent, 100);
    assert_eq!(
        allocations, sent,
        "100 servo ticks allocated {allocations} times for {sent} iceoryx2 loans"
    );
}

fn publish(
    publisher: &iceoryx2::port::publisher::Publisher<ipc::Service, TracksMessage, ()>,
    k: u64,
) {
    {
        let mut m = TracksMessage::default();
        m.stamps.exposure_ns = ocellus_clock::monotonic_ns();
        m.frame_index = k;
        let wobble = 0.002 * ((k as f64) * 0.3).sin();
        m.points[0] = TrackedPoint {
            id: 10,
            position: [0.05 + wobble, 0.02, 0.95],
            body_id: u32::MAX,
            ..Default::default()
        };
        m.n_points = 1;
        m.bodies[0] = RigidBodyPose {
            id: 3,
            method: POSE_KABSCH,
            markers: 3,
            position: [0.0, 0.0, 1.05],
            quaternion: [1.0, 0.0, 0.0, 0.0],
            ..Default::default()
        };
        m.n_bodies = 1;
        let sample = publisher.loan_uninit().unwrap().write_payload(m);
        sample.send().unwrap();
    }
}

/// The matcher on a crowded frame: 100 markers in 4 cameras (plus 2 false detections
/// each), where sorting hundreds of hypotheses would need heap scratch with a stable
/// sort and the buffers a reserve for 128 detections per camera.
#[test]
fn matching_100_markers_allocates_nothing_after_reserve() {
    use ocellus_testkit::{Ring, Rng};
    use ocellus_triangulate::correspondence::{CorrespondenceOptions, Matcher};
    let cams = Ring::new(3.0, 2.0, nalgebra::Point3::new(0.0, 0.0, 1.0))
        .image((1280, 960), 900.0)
        .cameras(4);
    let mut rng = Rng::xorshift64_star(0x100);
    let mut frames = Vec::new();
    for _ in 0..5 {
        let points: Vec<_> = (0..100)
            .map(|_| {
                let p = rng.point_in_cube(0.6);
                nalgebra::Point3::new(p.x, p.y, p.z + 1.0)
            })
            .collect();
        let dets: Vec<Vec<nalgebra::Point2<f64>>> = cams
            .iter()
            .map(|c| {
                let mut v: Vec<_> = points
                    .iter()
                    .filter_map(|p| c.project(p).ok())
                    .map(|px| {
                        nalgebra::Point2::new(
                            px.x + rng.normal(0.0, 0.2),
                            px.y + rng.normal(0.0, 0.2),
                        )
                    })
                    .collect();
                v.push(nalgebra::Point2::new(
                    rng.range(0.0, 1280.0),
                    rng.range(0.0, 960.0),
                ));
                v.push(nalgebra::Point2::new(
                    rng.range(0.0, 1280.0),
                    rng.range(0.0, 960.0),
                ));
                rng.shuffle(&mut v);
                v
            })
            .collect();
        frames.push(dets);
    }
    let mut m = Matcher::new(&cams, CorrespondenceOptions::default()).unwrap();
    m.reserve(128);
    let mut out = Vec::with_capacity(256);
    let mut matched = 0;
    let ((), allocations) = counted(|| {
        for _ in 0..3 {
            for f in &frames {
                m.solve(f, &mut out).unwrap();
                matched += out.len();
            }
        }
    });
    // It did the crowded work: most of the 100 markers matched in every frame.
    assert!(matched >= 15 * 90, "{matched} points in 15 frames");
    assert_eq!(allocations, 0, "the matcher allocated {allocations} times");
}

/// The matcher on the demo's 16-camera ring with 100 markers and false detections: its
/// per-camera pixel grids, epipolar index and seed lists, sized by `reserve`, allocate
/// nothing per frame.
#[test]
fn matching_16_cameras_allocates_nothing_after_reserve() {
    use ocellus_testkit::Rng;
    use ocellus_triangulate::correspondence::{CorrespondenceOptions, Matcher};
    let cams = demo_cameras(16).unwrap();
    let mut rng = Rng::xorshift64_star(0x16);
    let mut frames = Vec::new();
    for _ in 0..4 {
        let points: Vec<_> = (0..100)
            .map(|_| {
                let p = rng.point_in_cube(0.8);
                nalgebra::Point3::new(p.x, p.y, 1.0 + p.z)
            })
            .collect();
        let dets: Vec<Vec<nalgebra::Point2<f64>>> = cams
            .iter()
            .map(|c| {
                let (w, h) = c.size();
                let mut v: Vec<_> = points
                    .iter()
                    .filter_map(|p| c.project(p).ok())
                    .filter(|px| c.in_image(*px))
                    .map(|px| {
                        nalgebra::Point2::new(
                            px.x + rng.normal(0.0, 0.2),
                            px.y + rng.normal(0.0, 0.2),
                        )
                    })
                    .collect();
                for _ in 0..2 {
                    v.push(nalgebra::Point2::new(
                        rng.range(0.0, f64::from(w) - 1.0),
                        rng.range(0.0, f64::from(h) - 1.0),
                    ));
                }
                rng.shuffle(&mut v);
                v
            })
            .collect();
        frames.push(dets);
    }
    let mut m = Matcher::new(&cams, CorrespondenceOptions::default()).unwrap();
    m.reserve(128);
    let mut out = Vec::with_capacity(256);
    let mut matched = 0;
    let ((), allocations) = counted(|| {
        for _ in 0..2 {
            for f in &frames {
                m.solve(f, &mut out).unwrap();
                matched += out.len();
            }
        }
    });
    assert!(matched >= 8 * 90, "{matched} points in 8 frames");
    assert_eq!(allocations, 0, "the matcher allocated {allocations} times");
}

#[test]
fn grbl_status_parsing_allocates_nothing() {
    use ocellus_control::grbl::{parse_line, parse_status};
    let lines = [
        "<Idle|MPos:1.000,-2.500,3.250|FS:0,0|WCO:0.000,1.000,0.000>",
        "<Jog|WPos:10.5,0.000,-1.000|Bf:15,127|F:600|Ln:12>",
        "<Hold:1|MPos:0,0,0,5.0|FS:120,1000|Ov:100,100,90|Pn:XP|A:SF>",
        "ok",
        "error:9",
        "ALARM:1",
    ];
    let mut parsed = 0;
    let ((), allocations) = counted(|| {
        for _ in 0..100 {
            for l in &lines[..3] {
                if parse_status(l).is_ok() {
                    parsed += 1;
                }
            }
            for l in &lines {
                if parse_line(l).is_ok() {
                    parsed += 1;
                }
            }
        }
    });
    assert_eq!(parsed, 900);
    assert_eq!(allocations, 0, "Grbl parsing allocated {allocations} times");
}

/// The counter counts: a test that cannot see an allocation would pass vacuously.
#[test]
fn the_counter_sees_an_allocation() {
    let (v, n) = counted(|| std::hint::black_box(vec![1u8; 100]));
    assert_eq!(v.len(), 100);
    assert!(n >= 1, "{n}");
}

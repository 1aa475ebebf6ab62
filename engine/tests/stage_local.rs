//! The live fusion stage in one process: `stage::run::<local::Service>` against frame
//! publishers on another thread (iceoryx2's process-local flavour: no shared memory, no
//! capture processes). The stage's own code — WaitSet, frame-set assembly by exposure
//! stamp, the pipeline, the tracks publication and its report — runs exactly as in
//! production; only the service flavour differs.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use iceoryx2::prelude::*;
use ocellus_capture::synthetic::{RenderSettings, SyntheticRenderer};
use ocellus_capture::transport::{
    FrameGeometry, FramePublisher, FrameStamps, config_with_prefix, create_node,
};
use ocellus_engine::demo::accuracy::Accuracy;
use ocellus_engine::fusion::pipeline::PipelineConfig;
use ocellus_engine::fusion::stage::{self, StageConfig};
use ocellus_engine::metrics::Interval;
use ocellus_engine::servo::tracks::TracksClient;
use ocellus_engine::sim::cameras::demo_cameras;
use ocellus_engine::sim::mocap::DemoScene;
use ocellus_triangulate::camera::CameraModel;

const PERIOD_NS: u64 = 10_000_000;

fn monotonic_ns() -> u64 {
    ocellus_clock::monotonic_ns()
}

fn stage_config(rig: &str, cams: &[CameraModel]) -> StageConfig {
    StageConfig {
        rig: rig.to_owned(),
        cameras: cams.iter().map(|c| c.name().to_owned()).collect(),
        period_ns: PERIOD_NS,
        tolerance_ns: PERIOD_NS / 2,
        deadline_ns: PERIOD_NS * 8 / 10,
        min_cameras: 2,
        pipeline: PipelineConfig {
            rigid_bodies: vec![ocellus_engine::sim::mocap::body_config()],
            ..PipelineConfig::default()
        },
        warmup_sets: 5,
        realtime: Default::default(),
        mask_updates: Default::default(),
    }
}

/// The demo scene with its clock 10 s behind at `start_ns`: the run sees scene time
/// 10–11.5 s, the same stretch on every machine. The demo's scene time is otherwise the
/// machine's uptime, and a run starting at uptime ≈ 26 s (mod 100) meets the hands' pass
/// (27.3 s of every 100), where two markers make one blob in every camera for ~10
/// frames; under a loaded debug run that cost an ID before and after the tracker's
/// passing-marker fix (issue #16, reproduced with `unshare -T --monotonic`). The pass is
/// the tracker's to test (`tracker::tests::markers_passing_with_merged_blobs_keep_their_ids`,
/// the `id_switches` probe); this test is the stage's.
fn test_scene(start_ns: u64) -> DemoScene {
    DemoScene::new(start_ns.saturating_sub(10_000_000_000))
}

/// Renders the demo scene for every camera at `frames` trigger times from `start_ns` and
/// publishes each frame once its exposure has "ended" (real time, paced like a camera).
/// Camera `vanishing` (if any) stops publishing after `frames / 2`.
fn publish(
    config: &iceoryx2::config::Config,
    rig: &str,
    cams: &[CameraModel],
    start_ns: u64,
    frames: u64,
    vanishing: Option<usize>,
    ready: &AtomicBool,
) {
    let node = create_node::<local::Service>(config).unwrap();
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
    let mut bufs: Vec<_> = renderers.iter().map(|r| r.new_frame().unwrap()).collect();
    let mut publishers: Vec<FramePublisher<local::Service>> = cams
        .iter()
        .zip(&bufs)
        .enumerate()
        .map(|(i, (c, b))| {
            let g = FrameGeometry::of_image(&b.view()).unwrap();
            FramePublisher::create(&node, rig, c.name(), i as u32, g).unwrap()
        })
        .collect();
    ready.store(true, Ordering::Release);
    let scene = test_scene(start_ns);
    let mut truth = Vec::new();
    for k in 0..frames {
        let t = start_ns + k * PERIOD_NS;
        for (c, (r, b)) in renderers.iter_mut().zip(bufs.iter_mut()).enumerate() {
            if vanishing == Some(c) && k >= frames / 2 {
                continue;
            }
            r.render(&scene, t, b, &mut truth).unwrap();
        }
        // Readout: frames leave the "camera" 2 ms after mid-exposure.
        let due = t + 2_000_000;
        while monotonic_ns() < due {
            std::thread::sleep(Duration::from_nanos(due.saturating_sub(monotonic_ns())));
        }
        for (c, (p, b)) in publishers.iter_mut().zip(&bufs).enumerate() {
            if vanishing == Some(c) && k >= frames / 2 {
                continue;
            }
            let stamps = FrameStamps {
                exposure_mid_ns: t,
                trigger_offset_ns: 0,
            };
            p.publish(&b.view(), stamps).unwrap();
        }
    }
}

struct Outcome {
    report: stage::StageReport,
    accuracy: ocellus_engine::demo::accuracy::AccuracyReport,
    messages: u64,
    received_by_client: u64,
}

fn run_stage(rig: &str, cams_n: usize, frames: u64, vanishing: Option<usize>) -> Outcome {
    let cams = demo_cameras(cams_n).unwrap();
    let config = config_with_prefix(&format!("ocellus_test_{}_", std::process::id())).unwrap();
    let stage_cfg = stage_config(rig, &cams);
    let start_ns = monotonic_ns() + 200_000_000;
    let end_ns = start_ns + frames * PERIOD_NS;
    let ready = Arc::new(AtomicBool::new(false));
    let publisher = {
        let (config, rig, cams, ready) =
            (config.clone(), rig.to_owned(), cams.clone(), ready.clone());
        std::thread::spawn(move || {
            publish(&config, &rig, &cams, start_ns, frames, vanishing, &ready)
        })
    };
    // A tracks subscriber, as a servo would hold one, sees what the stage publishes.
    let client_node = create_node::<local::Service>(&config).unwrap();
    let client = TracksClient::<local::Service>::create(&client_node, rig).unwrap();
    let mut accuracy = Accuracy::new(test_scene(start_ns));
    let mut messages = 0u64;
    let report = stage::run::<local::Service>(
        &config,
        &stage_cfg,
        &cams,
        |now_ns: u64| now_ns > end_ns + 300_000_000,
        |msg, _pipeline| {
            messages += 1;
            // Published before `on_message` is called: the client has it now.
            client.latest().unwrap().expect("a message per frame set");
            // The tracker needs a few frames to confirm tracks.
            if msg.frame_index >= 5 {
                accuracy.record(msg, msg.stamps.exposure_ns);
            }
        },
        |_status| {},
    )
    .unwrap();
    let received_by_client = client.received();
    publisher.join().unwrap();
    assert!(ready.load(Ordering::Acquire));
    Outcome {
        report,
        accuracy: accuracy.report(),
        messages,
        received_by_client,
    }
}

#[test]
fn the_stage_fuses_in_process_frames_to_the_demo_accuracy() {
    let frames = 150;
    let o = run_stage("stagelocal", 3, frames, None);
    let r = &o.report;
    eprintln!(
        "{} sets, assembly {:?}, frames {:?}, dropped {:?}, accuracy {:?}",
        r.sets, r.assembly, r.camera_frames, r.camera_dropped, o.accuracy
    );
    // Every frame published reached the stage, and (almost) every trigger became a set:
    // the first few may fall before the subscribers were attached.
    assert!(r.camera_frames.iter().all(|&n| n + 3 >= frames), "{r:?}");
    assert!(r.sets + 3 >= frames, "{r:?}");
    assert_eq!(o.messages, r.sets);
    assert_eq!(o.received_by_client, r.sets);
    // The accuracy bound tests/demo.rs holds the demo to (3 mm; the noise is rendered
    // per exposure, and runs here gave 0.4–1.1 mm free, 0.8–1.8 mm body), and no ID switch.
    assert_eq!(o.accuracy.id_switches, 0, "{:?}", o.accuracy);
    assert!(o.accuracy.rms_error_mm < 3.0, "{:?}", o.accuracy);
    assert!(o.accuracy.rigid_body_samples > 100, "{:?}", o.accuracy);
    assert!(o.accuracy.rigid_body_rms_mm < 3.0, "{:?}", o.accuracy);
    // Latency histograms are filled from the stage's own stamps.
    let rx = r.metrics.percentiles(Interval::ReceivedToTracks);
    assert!(rx.count + 10 >= r.sets && rx.p50 > 0.0, "{rx:?}");
    let exp = r.metrics.percentiles(Interval::ExposureToTracks);
    // Frames leave the "camera" 2 ms after mid-exposure: no set can be tracked sooner.
    assert!(exp.p50 >= 2_000.0, "{exp:?}");
}

#[test]
fn a_vanishing_camera_leaves_partial_sets_not_a_stopped_stage() {
    let frames = 120;
    let o = run_stage("stagelocalvanish", 3, frames, Some(2));
    let r = &o.report;
    eprintln!(
        "{} sets, assembly {:?}, frames {:?}, accuracy {:?}",
        r.sets, r.assembly, r.camera_frames, o.accuracy
    );
    // Camera 2 stopped half way; the other two kept the stage fusing.
    assert!(r.camera_frames[2] <= frames / 2 + 1, "{r:?}");
    assert!(r.camera_frames[0] + 3 >= frames, "{r:?}");
    assert!(r.sets + 3 >= frames, "{r:?}");
    assert!(r.assembly.partial + 5 >= frames / 2, "{:?}", r.assembly);
    assert!(o.accuracy.rms_error_mm < 3.0, "{:?}", o.accuracy);
}

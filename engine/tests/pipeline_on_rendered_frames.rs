//! The fusion pipeline on frames rendered by the synthetic cameras (no transport): the
//! accuracy, identity and rigid-body figures the demo reports, on 2, 3 and 4 cameras.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use ocellus_capture::image::ImageBuf;
use ocellus_capture::synthetic::{RenderSettings, SyntheticRenderer};
use ocellus_engine::demo::accuracy::Accuracy;
use ocellus_engine::fusion::pipeline::{FusionPipeline, PipelineConfig};
use ocellus_engine::sim::cameras::demo_cameras;
use ocellus_engine::sim::mocap::DemoScene;
use ocellus_engine::wire::TracksMessage;

fn run(n: usize, frames: u64) -> ocellus_engine::demo::accuracy::AccuracyReport {
    let cams = demo_cameras(n).unwrap();
    let scene = DemoScene::new(0);
    let mut renderers: Vec<SyntheticRenderer> = cams
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let settings = RenderSettings {
                seed: 7 + i as u64,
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
    let mut pipeline = FusionPipeline::new(&cams, cfg).unwrap();
    let mut acc = Accuracy::new(scene);
    let mut msg = TracksMessage::default();
    let mut truth = Vec::new();
    let period = 10_000_000u64;
    for k in 0..frames {
        let t = 1_000_000_000 + k * period;
        for (r, b) in renderers.iter_mut().zip(bufs.iter_mut()) {
            r.render(&scene, t, b, &mut truth).unwrap();
        }
        let views: Vec<_> = bufs.iter().map(|b| Some(b.view())).collect();
        pipeline.detect(&views, t).unwrap();
        pipeline.fuse(t, &mut msg, || {}).unwrap();
        // The tracker needs a few frames to confirm tracks.
        if k >= 5 {
            acc.record(&msg, t);
        }
    }
    let r = acc.report();
    eprintln!("{n} cameras, {frames} frame sets: {r:?}");
    r
}

#[test]
fn four_cameras_meet_the_demo_goals() {
    let r = run(4, 200);
    assert_eq!(r.missed, 0, "{r:?}");
    assert_eq!(r.id_switches, 0, "{r:?}");
    assert!(r.rms_error_mm < 1.0, "{r:?}");
    assert!(
        r.rigid_body_samples > 190 && r.rigid_body_rms_mm < 2.0,
        "{r:?}"
    );
    assert!(r.rigid_body_rms_deg < 1.0, "{r:?}");
}

#[test]
fn two_and_three_cameras_still_track() {
    for n in [2, 3] {
        let r = run(n, 120);
        assert!(r.missed * 10 < r.free_samples, "{n} cameras: {r:?}");
        assert!(r.rms_error_mm < 3.0, "{n} cameras: {r:?}");
    }
}

//! The fusion stage's work per frame set, what bounds its rate: 4 cameras × 640×480 GRAY8
//! frames of the demo scene (3 free markers, a 4-marker rigid body; rendered once, before
//! timing), through `FusionPipeline::detect` (ROI windows around the predictions, a full
//! sweep every 10th set) and `fuse` (match, triangulate, track, pose), beside the
//! baseline `fuse_only_baseline`: the same sets' detections (found once, untimed) fused
//! alone, measured in the same run, so the two say what detection and fusion each cost.
//!
//! The time per set is the stage's capacity: `1 / time` frame sets per second against
//! the 100 Hz trigger of the demo (10 ms per set) and the 50 Hz the README promises. The
//! frames play forwards and then backwards (a marker reverses, never jumps), so the
//! tracker keeps its tracks for any number of iterations.

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::Point2;
use ocellus_capture::image::ImageBuf;
use ocellus_capture::synthetic::{RenderSettings, SyntheticRenderer};
use ocellus_engine::fusion::pipeline::{FusionPipeline, PipelineConfig};
use ocellus_engine::sim::cameras::demo_cameras;
use ocellus_engine::sim::mocap::DemoScene;
use ocellus_engine::wire::TracksMessage;

const CAMERAS: usize = 4;
const SETS: usize = 50;
const PERIOD_NS: u64 = 10_000_000;

fn bench(c: &mut Criterion) {
    let cams = demo_cameras(CAMERAS).unwrap();
    let scene = DemoScene::new(0);
    let mut truth = Vec::new();
    let frames: Vec<Vec<ImageBuf>> = (0..SETS)
        .map(|k| {
            let t = 1_000_000_000 + k as u64 * PERIOD_NS;
            cams.iter()
                .enumerate()
                .map(|(i, cam)| {
                    let settings = RenderSettings {
                        seed: 3 + i as u64,
                        ..RenderSettings::default()
                    };
                    let mut r = SyntheticRenderer::new(cam.clone(), settings).unwrap();
                    let mut buf = r.new_frame().unwrap();
                    r.render(&scene, t, &mut buf, &mut truth).unwrap();
                    buf
                })
                .collect()
        })
        .collect();
    let cfg = PipelineConfig {
        rigid_bodies: vec![ocellus_engine::sim::mocap::body_config()],
        ..PipelineConfig::default()
    };
    // Set `k` of the ping-pong: 0, 1, …, SETS−1, SETS−2, …, 1, 0, 1, …
    let index = |k: u64| {
        let period = 2 * (SETS as u64 - 1);
        let p = k % period;
        (if p < SETS as u64 { p } else { period - p }) as usize
    };

    // The baseline's input: each set's detections, found once on the whole frames.
    let detections: Vec<Vec<Vec<Point2<f64>>>> = {
        let mut p = FusionPipeline::new(
            &cams,
            PipelineConfig {
                full_sweep_every: 1,
                ..cfg.clone()
            },
        )
        .unwrap();
        frames
            .iter()
            .enumerate()
            .map(|(k, set)| {
                let views: Vec<_> = set.iter().map(|f| Some(f.view())).collect();
                p.detect(&views, 1_000_000_000 + k as u64 * PERIOD_NS)
                    .unwrap();
                p.detections().to_vec()
            })
            .collect()
    };

    let mut g = c.benchmark_group("fusion");
    g.throughput(Throughput::Elements(1));
    for (name, detect) in [("4x640x480_frame_set", true), ("fuse_only_baseline", false)] {
        let mut pipeline = FusionPipeline::new(&cams, cfg.clone()).unwrap();
        let mut msg = TracksMessage::default();
        let mut k = 0u64;
        let step = |pipeline: &mut FusionPipeline, msg: &mut TracksMessage, k: &mut u64| {
            let i = index(*k);
            let t = 1_000_000_000 + *k * PERIOD_NS;
            *k += 1;
            if detect {
                let set = &frames[i];
                let views = [
                    Some(set[0].view()),
                    Some(set[1].view()),
                    Some(set[2].view()),
                    Some(set[3].view()),
                ];
                pipeline.detect(&views, t).unwrap();
            } else {
                pipeline.set_detections(&detections[i]).unwrap();
            }
            pipeline.fuse(t, msg, || {}).unwrap();
        };
        // Warm up the tracker: both time the steady state, every marker tracked (and the
        // full pipeline its ROI windows in use).
        for _ in 0..100 {
            step(&mut pipeline, &mut msg, &mut k);
        }
        assert!(
            msg.n_points >= 6,
            "{name}: the warm-up did not track the scene"
        );
        g.bench_function(name, |b| {
            b.iter(|| step(&mut pipeline, black_box(&mut msg), &mut k))
        });
    }
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);

//! Session recorder: the cost of `SessionRecorder::record_set` on the fusion thread, and
//! the end-to-end throughput (1000 demo-like frame sets to a synced file) of the recorder
//! next to a plain baseline measured in the same run: the same records encoded and written
//! through one `BufWriter` on the calling thread, then synced.
//!
//! A set is what the 4-camera demo produces: 7 detections per camera, 7 tracked points,
//! one rigid body (1 096-byte record bodies, 1 108 bytes with framing).
//!
//! `replay/500_sets` re-fuses a 5 s recording of the demo scene (its markers projected
//! into the demo's 4 cameras, fused and recorded as the live stage does) through
//! `Replay`, beside `replay/read_only_baseline`, the same records only read and decoded.
//! Replay speed in real time = 5 s ÷ the `500_sets` time (docs/RECORDING.md).

#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::hint::black_box;
use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use nalgebra::Point2;
use ocellus_engine::fusion::pipeline::FusionPipeline;
use ocellus_engine::fusion::pipeline::PipelineConfig;
use ocellus_engine::fusion::stage::StageConfig;
use ocellus_engine::recorder::format::encode_set;
use ocellus_engine::recorder::{
    RecordOutcome, RecordedSet, Replay, SessionRecorder, SessionRecording,
};
use ocellus_engine::sim::mocap::DemoScene;
use ocellus_engine::wire::{RigidBodyPose, TrackedPoint, TracksMessage};
use ocellus_triangulate::calibration_file::Calibration;

const CAMERAS: usize = 4;
const SETS: u64 = 1000;

fn calibration() -> Calibration {
    Calibration {
        cameras: ocellus_engine::sim::cameras::demo_cameras(CAMERAS).unwrap(),
        metadata: Default::default(),
    }
}

fn stage(cal: &Calibration) -> StageConfig {
    StageConfig {
        rig: "bench".into(),
        cameras: cal.cameras.iter().map(|c| c.name().to_owned()).collect(),
        period_ns: 10_000_000,
        tolerance_ns: 2_000_000,
        deadline_ns: 8_000_000,
        min_cameras: 2,
        pipeline: PipelineConfig::default(),
        warmup_sets: 0,
        realtime: Default::default(),
        mask_updates: Default::default(),
    }
}

struct Set {
    t: u64,
    detections: Vec<Vec<Point2<f64>>>,
    msg: TracksMessage,
}

fn set(k: u64) -> Set {
    let t = 1_000_000_000 + k * 10_000_000;
    let detections = (0..CAMERAS)
        .map(|c| {
            (0..7)
                .map(|i| Point2::new(100.0 + i as f64 * 31.7 + c as f64, 200.0 + k as f64 * 0.13))
                .collect()
        })
        .collect();
    let mut msg = TracksMessage {
        frame_index: k,
        cameras_present: 0b1111,
        n_points: 7,
        n_bodies: 1,
        ..TracksMessage::default()
    };
    msg.stamps.exposure_ns = t;
    for i in 0..7 {
        msg.points[i] = TrackedPoint {
            id: i as u32 + 1,
            camera_mask: 0b1111,
            body_id: u32::MAX,
            position: [0.1 * i as f64, 1.0 / 3.0, k as f64 * 1e-3],
            error_px: 0.2,
            ..TrackedPoint::default()
        };
    }
    msg.bodies[0] = RigidBodyPose {
        id: 1,
        method: 1,
        markers: 4,
        quaternion: [1.0, 0.0, 0.0, 0.0],
        ..RigidBodyPose::default()
    };
    Set { t, detections, msg }
}

static RUN: AtomicU64 = AtomicU64::new(0);

fn fresh(root: &Path) -> std::path::PathBuf {
    root.join(format!("s{}", RUN.fetch_add(1, Ordering::Relaxed)))
}

fn bench(c: &mut Criterion) {
    let root = tempfile::tempdir().unwrap();
    let cal = calibration();
    let stage = stage(&cal);
    let sets: Vec<Set> = (0..SETS).map(set).collect();

    // The fusion thread's cost of one call (the writer drains in the background; the
    // loop waits, untimed, whenever half the pool is in flight, so no call is a drop).
    let mut g = c.benchmark_group("recorder");
    g.sample_size(20).measurement_time(Duration::from_secs(3));
    g.bench_function("record_call", |b| {
        let mut r = SessionRecorder::create(fresh(root.path()), &cal, &stage).unwrap();
        let mut k = 0usize;
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                let s = &sets[k % sets.len()];
                k += 1;
                let t = Instant::now();
                let o = r.record_set(s.t, &s.msg, &s.detections);
                total += t.elapsed();
                assert_eq!(o, RecordOutcome::Queued);
                while r.pending() > 128 {
                    std::thread::yield_now();
                }
            }
            total
        });
        r.finish().unwrap();
    });

    g.throughput(Throughput::Elements(SETS));
    g.bench_function("recorder_1000_sets_synced", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            for _ in 0..iters {
                let dir = fresh(root.path());
                let t = Instant::now();
                let mut r = SessionRecorder::create(&dir, &cal, &stage).unwrap();
                for s in &sets {
                    while r.record_set(s.t, &s.msg, &s.detections) != RecordOutcome::Queued {
                        // A full pool: only in this unpaced loop, never at 100 Hz.
                        std::thread::yield_now();
                    }
                }
                black_box(r.finish().unwrap());
                total += t.elapsed();
                let _ = std::fs::remove_dir_all(&dir);
            }
            total
        });
    });
    g.bench_function("baseline_bufwriter_1000_sets_synced", |b| {
        b.iter_custom(|iters| {
            let mut total = Duration::ZERO;
            let mut buf = Vec::new();
            for _ in 0..iters {
                let dir = fresh(root.path());
                std::fs::create_dir_all(&dir).unwrap();
                let t = Instant::now();
                let f = std::fs::File::create(dir.join("plain.bin")).unwrap();
                let mut w = std::io::BufWriter::with_capacity(1 << 16, f);
                for (i, s) in sets.iter().enumerate() {
                    let counts: Vec<u16> = s.detections.iter().map(|d| d.len() as u16).collect();
                    let pts: Vec<[f64; 2]> =
                        s.detections.iter().flatten().map(|p| [p.x, p.y]).collect();
                    encode_set(&mut buf, i as u64, 0, s.t, &counts, &pts, &s.msg);
                    w.write_all(&buf).unwrap();
                }
                w.into_inner().unwrap().sync_all().unwrap();
                total += t.elapsed();
                let _ = std::fs::remove_dir_all(&dir);
            }
            total
        });
    });
    g.finish();
}

/// A 5 s recording of the demo scene at 100 Hz: each set's detections are the markers
/// projected into the cameras, fused by the live pipeline and recorded with its message.
fn demo_recording(dir: &Path, cal: &Calibration) -> u64 {
    let pipeline_cfg = PipelineConfig {
        rigid_bodies: vec![ocellus_engine::sim::mocap::body_config()],
        ..PipelineConfig::default()
    };
    let mut stage = stage(cal);
    stage.pipeline = pipeline_cfg.clone();
    let mut pipeline = FusionPipeline::new(&cal.cameras, pipeline_cfg).unwrap();
    let mut r = SessionRecorder::create(dir, cal, &stage).unwrap();
    let scene = DemoScene::new(0);
    let mut dets: Vec<Vec<Point2<f64>>> = vec![Vec::new(); CAMERAS];
    let mut msg = TracksMessage::default();
    for k in 0..500u64 {
        let t = 1_000_000_000 + k * 10_000_000;
        for (c, cam) in cal.cameras.iter().enumerate() {
            dets[c].clear();
            for m in 0..scene.marker_count() {
                if let Ok(px) = cam.project(&scene.marker(m, t)) {
                    let (w, h) = cam.size();
                    if px.x >= 0.0 && px.y >= 0.0 && px.x < f64::from(w) && px.y < f64::from(h) {
                        dets[c].push(px);
                    }
                }
            }
        }
        pipeline.set_detections(&dets).unwrap();
        msg.frame_index = k;
        msg.stamps.exposure_ns = t;
        pipeline.fuse(t, &mut msg, || {}).unwrap();
        while r.pending() > 128 {
            std::thread::yield_now();
        }
        assert_eq!(r.record_set(t, &msg, &dets), RecordOutcome::Queued);
    }
    r.finish().unwrap().records
}

fn bench_replay(c: &mut Criterion) {
    let root = tempfile::tempdir().unwrap();
    // The cameras as a live run has them: loaded from a calibration file (the recording
    // stores them that way, and a pose read back from TOML may differ from the in-memory
    // one in the last bit, which would make every replayed set differ).
    let path = root.path().join("calibration.toml");
    calibration().save(&path).unwrap();
    let cal = Calibration::load(&path).unwrap();
    let dir = root.path().join("demo");
    assert_eq!(demo_recording(&dir, &cal), 500);
    let recording = SessionRecording::open(&dir).unwrap();
    // The replay reproduces the live run (else it would be timing something else).
    let mut replay = Replay::new(&recording).unwrap();
    while replay.next_set().unwrap().is_some() {}
    assert_eq!(replay.stats().sets, 500);
    assert_eq!(replay.stats().differing_sets, 0, "{:?}", replay.stats());

    let mut g = c.benchmark_group("replay");
    g.sample_size(20).measurement_time(Duration::from_secs(5));
    g.throughput(Throughput::Elements(500));
    g.bench_function("500_sets", |b| {
        b.iter(|| {
            let mut replay = Replay::new(&recording).unwrap();
            let mut n = 0;
            while let Some((_, msg)) = replay.next_set().unwrap() {
                n += black_box(msg).n_points as u64;
            }
            n
        })
    });
    g.bench_function("read_only_baseline", |b| {
        b.iter(|| {
            let mut reader = recording.records().unwrap();
            let mut set = RecordedSet::new(CAMERAS);
            let mut n = 0;
            while reader.next_set(&mut set).unwrap() {
                n += black_box(&set).live.n_points as u64;
            }
            n
        })
    });
    g.finish();
}

criterion_group!(benches, bench, bench_replay);
criterion_main!(benches);

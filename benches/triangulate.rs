//! Geometry benches, each beside the baseline it must beat, measured in the same run:
//!
//! - `dlt/{2,3,4}_views`: the normal-matrix eigen solve (`dlt::dlt`) against the SVD of the
//!   stacked system (`dlt::dlt_svd`), per point. Target: 4 views ≤ 2 µs.
//! - `refine/4_views`: Levenberg–Marquardt refinement of a DLT point, against the DLT
//!   itself (refinement costs a few DLTs).
//! - `correspondence/10x4+2`: 10 markers, 4 cameras, 2 false detections per camera,
//!   against an exhaustive baseline that triangulates every 4-camera tuple of detections
//!   (the brute force of simple open-source mocap matchers). Target ≤ 100 µs.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{Point2, Point3, Vector2};
use ocellus_testkit::{Ring, Rng};
use ocellus_triangulate::camera::CameraModel;
use ocellus_triangulate::correspondence::{CorrespondenceOptions, Matcher};
use ocellus_triangulate::dlt::{self, DltOptions, NormalisedView, PixelObservation};
use ocellus_triangulate::refine::{self, RefineOptions};

fn rig(n: usize) -> Vec<CameraModel> {
    Ring::new(2.8, 2.0, Point3::new(0.0, 0.0, 0.9))
        .phase(0.4)
        .image((640, 480), 500.0)
        .lens([-0.15, 0.03, 0.0005, -0.0003, 0.0])
        .cameras(n)
}

fn bench_dlt(c: &mut Criterion) {
    let mut g = c.benchmark_group("dlt");
    let p = Point3::new(0.21, -0.13, 0.97);
    for n in [2usize, 3, 4] {
        let cams = rig(n);
        let views: Vec<NormalisedView> = cams
            .iter()
            .map(|c| {
                let pc = c.pose().to_camera(&p);
                NormalisedView {
                    pose: c.pose().matrix3x4(),
                    point: Vector2::new(pc.x / pc.z + 1e-4, pc.y / pc.z - 1e-4),
                    weight: 1.0,
                }
            })
            .collect();
        let o = DltOptions::default();
        g.bench_function(format!("{n}_views/eigen"), |b| {
            b.iter(|| dlt::dlt(black_box(&views), &o))
        });
        g.bench_function(format!("{n}_views/svd_baseline"), |b| {
            b.iter(|| dlt::dlt_svd(black_box(&views), &o))
        });
    }
    g.finish();
}

fn bench_refine(c: &mut Criterion) {
    let mut g = c.benchmark_group("refine");
    let cams = rig(4);
    let p = Point3::new(0.21, -0.13, 0.97);
    let obs: Vec<PixelObservation> = cams
        .iter()
        .enumerate()
        .map(|(i, c)| PixelObservation {
            camera: c,
            pixel: c.project(&p).unwrap() + Vector2::new(0.3, -0.2) * (i as f64 - 1.5),
            weight: 1.0,
        })
        .collect();
    let start = dlt::triangulate_pixels(&obs, &DltOptions::default())
        .unwrap()
        .unwrap()
        .point;
    g.bench_function("4_views/lm", |b| {
        b.iter(|| refine::refine_point(black_box(&obs), start, &RefineOptions::default()))
    });
    g.bench_function("4_views/dlt_pixels_baseline", |b| {
        b.iter(|| dlt::triangulate_pixels(black_box(&obs), &DltOptions::default()))
    });
    g.finish();
}

fn scene(cams: &[CameraModel], rng: &mut Rng) -> Vec<Vec<Point2<f64>>> {
    let pts: Vec<Point3<f64>> = (0..10)
        .map(|_| {
            Point3::new(
                rng.uniform() * 1.2 - 0.6,
                rng.uniform() * 1.2 - 0.6,
                0.4 + rng.uniform(),
            )
        })
        .collect();
    cams.iter()
        .map(|cam| {
            let mut d: Vec<Point2<f64>> = pts
                .iter()
                .map(|p| {
                    cam.project(p).unwrap()
                        + Vector2::new(rng.uniform() - 0.5, rng.uniform() - 0.5) * 0.3
                })
                .collect();
            for _ in 0..2 {
                d.push(Point2::new(rng.uniform() * 639.0, rng.uniform() * 479.0));
            }
            rng.shuffle(&mut d);
            d
        })
        .collect()
}

/// Exhaustive baseline: triangulate every 4-tuple of detections, keep those under the
/// error gate, greedy by error with each detection used once.
fn exhaustive(
    cams: &[CameraModel],
    dets: &[Vec<Point2<f64>>],
    kept: &mut Vec<(f64, [usize; 4])>,
) -> usize {
    kept.clear();
    let o = DltOptions::default();
    let n = [dets[0].len(), dets[1].len(), dets[2].len(), dets[3].len()];
    for a in 0..n[0] {
        for b in 0..n[1] {
            for c in 0..n[2] {
                for d in 0..n[3] {
                    let idx = [a, b, c, d];
                    let obs: [PixelObservation; 4] = std::array::from_fn(|k| PixelObservation {
                        camera: &cams[k],
                        pixel: dets[k][idx[k]],
                        weight: 1.0,
                    });
                    if let Ok(Some(t)) = dlt::triangulate_pixels(&obs, &o)
                        && t.rms_px < 2.0
                    {
                        kept.push((t.rms_px, idx));
                    }
                }
            }
        }
    }
    kept.sort_by(|x, y| x.0.total_cmp(&y.0));
    let mut used = [[false; 64]; 4];
    let mut found = 0;
    for (_, idx) in kept.iter() {
        if (0..4).all(|k| !used[k][idx[k]]) {
            (0..4).for_each(|k| used[k][idx[k]] = true);
            found += 1;
        }
    }
    found
}

fn bench_correspondence(c: &mut Criterion) {
    let mut g = c.benchmark_group("correspondence");
    let cams = rig(4);
    let mut rng = Rng::lcg(42);
    let dets = scene(&cams, &mut rng);
    let mut m = Matcher::new(&cams, CorrespondenceOptions::default()).unwrap();
    let mut out = Vec::new();
    m.solve(&dets, &mut out).unwrap();
    assert_eq!(out.len(), 10, "the bench scene must resolve all 10 markers");
    g.bench_function("10x4+2/matcher", |b| {
        b.iter(|| m.solve(black_box(&dets), &mut out).unwrap())
    });
    let mut kept = Vec::new();
    assert_eq!(exhaustive(&cams, &dets, &mut kept), 10);
    g.sample_size(10);
    g.bench_function("10x4+2/exhaustive_baseline", |b| {
        b.iter(|| exhaustive(&cams, black_box(&dets), &mut kept))
    });
    g.finish();
}

criterion_group!(benches, bench_dlt, bench_refine, bench_correspondence);
criterion_main!(benches);

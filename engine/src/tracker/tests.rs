//! Scene tests of the tracker: synthetic trajectories with seeded noise, built from
//! `triangulate` types (hand-made [`MatchedPoint`]s, or projections through real
//! [`CameraModel`]s and the [`Matcher`]).

use super::*;
use arrayvec::ArrayVec;
use nalgebra::{Point2, Point3, UnitQuaternion, Vector3};
use ocellus_capture::synthetic::Trajectory;
use ocellus_testkit::{Ring, Rng};
use ocellus_triangulate::correspondence::{CorrespondenceOptions, Matcher};
use ocellus_triangulate::dlt::Triangulation;

const PERIOD_NS: u64 = 10_000_000;
const SIGMA: f64 = 5e-4;

/// A hand-made 3-D point seen by cameras 0 and 1.
fn mp(p: Point3<f64>) -> MatchedPoint {
    let mut errors_px = ArrayVec::new();
    errors_px.push(0.2);
    errors_px.push(0.2);
    let mut views = ArrayVec::new();
    views.push((0, 0));
    views.push((1, 0));
    MatchedPoint {
        triangulation: Triangulation {
            point: p,
            errors_px,
            rms_px: 0.2,
            ambiguity: 0.0,
            max_ray_angle_rad: 0.5,
        },
        views,
        dilution: 0.0,
        track: 0,
    }
}

fn config() -> TrackerConfig {
    TrackerConfig {
        measurement_sigma: SIGMA,
        ..TrackerConfig::default()
    }
}

/// Confirmed output point nearest to `p` within `r`.
fn nearest(out: &TrackerOutput, p: &Point3<f64>, r: f64) -> Option<PointOutput> {
    out.points
        .iter()
        .filter(|o| o.id != 0 && (o.position - p).norm() < r)
        .min_by(|a, b| (a.position - p).norm().total_cmp(&(b.position - p).norm()))
        .copied()
}

/// Runs a free-marker scene: `truth(t_s)` gives each marker's position (or `None` when
/// hidden). Returns (track RMS, raw measurement RMS, ID switches, frames with a marker
/// unaccounted for after warm-up).
fn run_scene(
    seed: u64,
    frames: usize,
    jitter: bool,
    truth: impl Fn(f64) -> Vec<Option<Point3<f64>>>,
) -> (f64, f64, usize, usize) {
    let mut rng = Rng::xorshift64(seed);
    let mut tracker = Tracker::new(config(), &[]).unwrap();
    let mut out = TrackerOutput::default();
    let (mut se, mut se_raw, mut n, mut n_raw) = (0.0, 0.0, 0usize, 0usize);
    let mut ids: Vec<Option<u32>> = Vec::new();
    let (mut switches, mut misses) = (0, 0);
    let mut t_ns = 1_000_000_000u64;
    for k in 0..frames {
        t_ns += PERIOD_NS;
        if jitter {
            // ±1 ms stamp jitter and 5 % dropped frames: variable dt.
            if rng.uniform() < 0.05 {
                continue;
            }
        }
        let stamp = if jitter {
            t_ns - 1_000_000 + (rng.uniform() * 2e6) as u64
        } else {
            t_ns
        };
        let t = stamp as f64 * 1e-9 - 1.0;
        let tr = truth(t);
        ids.resize(tr.len(), None);
        let mut pts = Vec::new();
        for p in tr.iter().flatten() {
            let z = p + rng.gauss_vector3(SIGMA);
            se_raw += (z - p).norm_squared();
            n_raw += 1;
            pts.push(mp(z));
        }
        rng.shuffle(&mut pts);
        tracker.update(stamp, &pts, &mut out).unwrap();
        for (i, p) in tr.iter().enumerate() {
            let Some(p) = p else { continue };
            match nearest(&out, p, 0.01) {
                Some(o) => {
                    if ids[i].is_some_and(|id| id != o.id) {
                        switches += 1;
                    }
                    ids[i] = Some(o.id);
                    if k >= 20 {
                        se += (o.position - p).norm_squared();
                        n += 1;
                    }
                }
                None if k >= 20 => misses += 1,
                None => {}
            }
        }
    }
    (
        (se / n.max(1) as f64).sqrt(),
        (se_raw / n_raw.max(1) as f64).sqrt(),
        switches,
        misses,
    )
}

#[test]
fn constant_velocity_track_is_smoother_than_the_measurements() {
    let v = Vector3::new(0.8, -0.3, 0.2);
    let (rms, raw, switches, misses) = run_scene(1, 400, false, |t| {
        vec![Some(Point3::new(-0.2, 0.1, 1.0) + v * t)]
    });
    eprintln!(
        "constant velocity: track RMS {:.3} mm, raw {:.3} mm",
        rms * 1e3,
        raw * 1e3
    );
    assert!(rms < raw, "{rms} vs {raw}");
    assert_eq!((switches, misses), (0, 0));
}

#[test]
fn curved_trajectories_track_below_measurement_noise() {
    // Three markers on circles (2.5 m/s² centripetal) with vertical bobbing; jittered
    // stamps and dropped frames.
    let (rms, raw, switches, misses) = run_scene(2, 600, true, |t| {
        (0..3)
            .map(|i| {
                let w = std::f64::consts::PI * (1.0 + 0.2 * i as f64);
                let r = 0.25 + 0.05 * i as f64;
                let a = w * t + i as f64 * 2.0;
                Some(Point3::new(
                    r * a.cos(),
                    r * a.sin(),
                    1.0 + 0.1 * (2.0 * t + i as f64).sin(),
                ))
            })
            .collect()
    });
    eprintln!(
        "curved: track RMS {:.3} mm, raw {:.3} mm",
        rms * 1e3,
        raw * 1e3
    );
    assert!(rms < raw, "{rms} vs {raw}");
    assert_eq!((switches, misses), (0, 0));
}

#[test]
fn crossing_markers_never_switch_ids() {
    // Two markers at 1.5 m/s crossing at angles from 20° to head-on, 3 cm apart at the
    // closest, 10 seeds each, jittered stamps and dropped frames.
    let mut total = 0;
    for (s, angle_deg) in [20.0f64, 45.0, 90.0, 135.0, 180.0].iter().enumerate() {
        for seed in 0..10u64 {
            let a = angle_deg.to_radians();
            let u = Vector3::new(a.cos(), a.sin(), 0.0);
            let c = Point3::new(0.0, 0.0, 1.0);
            let (_, _, switches, misses) = run_scene(100 + 10 * s as u64 + seed, 100, true, |t| {
                let tc = t - 0.5;
                vec![
                    Some(c + Vector3::x() * 1.5 * tc),
                    Some(c + Vector3::new(0.0, 0.0, 0.03) + u * 1.5 * tc),
                ]
            });
            assert_eq!(misses, 0, "angle {angle_deg}, seed {seed}");
            total += switches;
        }
    }
    eprintln!("crossing: {total} ID switches over 50 runs");
    assert_eq!(total, 0);
}

/// Two markers at velocities `v` (m/s) pass `gap` apart at the closest; while they are
/// closer than 40 mm their blobs merge in every camera: one point between them, in a
/// third of the frames none. Returns, per marker, the confirmed ID nearest to it before
/// and after the encounter (while ≥ 50 mm apart), and the highest ID handed out.
fn run_passing(
    seed: u64,
    gap: f64,
    v: [Vector3<f64>; 2],
) -> ([Option<u32>; 2], [Option<u32>; 2], u32) {
    let mut rng = Rng::xorshift64(seed);
    let mut tracker = Tracker::new(config(), &[]).unwrap();
    let mut out = TrackerOutput::default();
    let c = Point3::new(0.0, 0.0, 1.0);
    let (mut before, mut after) = ([None; 2], [None; 2]);
    let mut max_id = 0;
    for k in 0..200u64 {
        let t = (k as f64 - 100.0) * 0.01;
        let across = v[0].cross(&v[1]).normalize() * 0.5 * gap;
        let truth = [c + v[0] * t + across, c + v[1] * t - across];
        let d = (truth[0] - truth[1]).norm();
        let mut pts = Vec::new();
        if d >= 0.04 {
            for p in &truth {
                pts.push(mp(p + rng.gauss_vector3(SIGMA)));
            }
            rng.shuffle(&mut pts);
        } else if rng.uniform() > 0.33 {
            let mid = nalgebra::center(&truth[0], &truth[1]);
            pts.push(mp(mid + rng.gauss_vector3(SIGMA)));
        }
        tracker
            .update(1_000_000_000 + k * PERIOD_NS, &pts, &mut out)
            .unwrap();
        max_id = out.points.iter().map(|p| p.id).fold(max_id, u32::max);
        if d < 0.05 {
            continue;
        }
        for (i, p) in truth.iter().enumerate() {
            let id = nearest(&out, p, 0.01).map(|o| o.id);
            if t < 0.0 {
                before[i] = id;
            } else {
                after[i] = id;
            }
        }
    }
    (before, after, max_id)
}

#[test]
fn markers_passing_with_merged_blobs_keep_their_ids() {
    // The demo's hands pass 26 mm apart; at 2.9 m their 25 mm balls then make one blob
    // in every camera for ~10 frames. One track takes the point between them (or neither
    // does) and the other coasts: it must not be merged into the first as a duplicate of
    // the same marker, since both were measured apart just before. (A pass merged for
    // longer than `max_coast_frames` costs the coasting track its ID.)
    // The demo's pass (t = 27.3 s, every 100 s): 0.39 and 0.32 m/s, 110° apart.
    let (va, vb) = (
        Vector3::new(0.31, -0.05, -0.23),
        Vector3::new(-0.15, 0.28, -0.04),
    );
    let turn = UnitQuaternion::from_euler_angles(0.4, -0.2, 1.1);
    for (s, (gap, v)) in [
        (0.026, [va, vb]),
        (0.026, [turn * va, turn * vb]),
        (0.03, [va * 2.0, vb * 2.0]),
        (0.026, [va * 0.7, vb * 0.7]),
    ]
    .into_iter()
    .enumerate()
    {
        let speed = format!("{:.2}/{:.2} m/s", v[0].norm(), v[1].norm());
        for seed in 0..10u64 {
            let (before, after, max_id) = run_passing(700 + 10 * s as u64 + seed, gap, v);
            assert!(
                before.iter().all(Option::is_some),
                "{gap} m, {speed}, seed {seed}: {before:?}"
            );
            assert_eq!(before, after, "{gap} m, {speed}, seed {seed}");
            assert_eq!(max_id, 2, "{gap} m, {speed}, seed {seed}: a new ID");
        }
    }
}

/// A marker on a gentle curve.
fn curve(t: f64) -> Point3<f64> {
    Point3::new(-0.5 + 1.0 * t, 0.2 * (1.5 * t).sin(), 1.0 + 0.05 * t * t)
}

#[test]
fn marker_reappearing_after_50_ms_keeps_its_id() {
    let mut rng = Rng::xorshift64(3);
    let mut tracker = Tracker::new(config(), &[]).unwrap();
    let mut out = TrackerOutput::default();
    let mut id = None;
    for k in 0..100u64 {
        let t_ns = 1_000_000_000 + k * PERIOD_NS;
        let t = k as f64 * 0.01;
        let hidden = (40..45).contains(&k); // 50 ms
        let pts: Vec<_> = if hidden {
            vec![]
        } else {
            vec![mp(curve(t) + rng.gauss_vector3(SIGMA))]
        };
        tracker.update(t_ns, &pts, &mut out).unwrap();
        if k < 2 {
            continue;
        }
        assert_eq!(out.points.len(), 1, "frame {k}");
        let p = out.points[0];
        assert_eq!(p.flags.contains(PointFlags::COASTING), hidden, "frame {k}");
        if hidden {
            assert_eq!(p.camera_mask, 0);
        } else {
            assert_eq!(p.camera_mask, 0b11);
        }
        assert_eq!(*id.get_or_insert(p.id), p.id, "frame {k}");
    }
}

#[test]
fn new_marker_gets_a_new_id_after_confirmation() {
    let mut rng = Rng::xorshift64(4);
    let cfg = TrackerConfig {
        report_tentative: true,
        ..config()
    };
    let mut tracker = Tracker::new(cfg, &[]).unwrap();
    let mut out = TrackerOutput::default();
    for k in 0..60u64 {
        let t = k as f64 * 0.01;
        let mut pts = vec![mp(curve(t) + rng.gauss_vector3(SIGMA))];
        if k >= 50 {
            pts.push(mp(Point3::new(0.3, -0.2, 1.2) + rng.gauss_vector3(SIGMA)));
        }
        tracker
            .update(1_000_000_000 + k * PERIOD_NS, &pts, &mut out)
            .unwrap();
        match k {
            0 | 50 => {
                // First sighting: tentative, ID 0, listed last.
                let last = out.points.last().unwrap();
                assert_eq!(last.id, 0);
                assert!(last.flags.contains(PointFlags::TENTATIVE));
            }
            1..50 => assert_eq!(out.points.iter().map(|p| p.id).collect::<Vec<_>>(), [1]),
            _ => assert_eq!(out.points.iter().map(|p| p.id).collect::<Vec<_>>(), [1, 2]),
        }
    }
    // Without `report_tentative` the first sighting is not reported.
    let mut tracker = Tracker::new(config(), &[]).unwrap();
    tracker
        .update(1, &[mp(Point3::new(0.0, 0.0, 1.0))], &mut out)
        .unwrap();
    assert!(out.points.is_empty());
    assert_eq!(out.stats.started, 1);
}

#[test]
fn long_occlusion_ends_the_track_and_the_id_is_not_reused() {
    let mut rng = Rng::xorshift64(5);
    let mut tracker = Tracker::new(config(), &[]).unwrap();
    let mut out = TrackerOutput::default();
    let mut deleted_at = None;
    for k in 0..120u64 {
        let t = k as f64 * 0.01;
        let hidden = (40..70).contains(&k); // 300 ms
        let pts: Vec<_> = if hidden {
            vec![]
        } else {
            vec![mp(curve(t) + rng.gauss_vector3(SIGMA))]
        };
        tracker
            .update(1_000_000_000 + k * PERIOD_NS, &pts, &mut out)
            .unwrap();
        if (40..=49).contains(&k) {
            // Coasting for up to 100 ms after the last hit at frame 39.
            assert_eq!(out.points.len(), 1, "frame {k}");
            assert!(out.points[0].flags.contains(PointFlags::COASTING));
        }
        if k == 50 {
            assert!(out.points.is_empty(), "110 ms without a hit: deleted");
            assert_eq!(out.stats.deleted, 1);
            deleted_at = Some(k);
        }
        if k >= 71 {
            assert_eq!(out.points.len(), 1);
            assert_eq!(out.points[0].id, 2, "a new ID, never the old one");
        }
    }
    assert_eq!(deleted_at, Some(50));
}

#[test]
fn predictions_lead_the_track() {
    let mut rng = Rng::xorshift64(6);
    let mut tracker = Tracker::new(config(), &[]).unwrap();
    let mut out = TrackerOutput::default();
    let v = Vector3::new(1.0, 0.5, -0.2);
    let p0 = Point3::new(0.0, 0.0, 1.0);
    for k in 0..100u64 {
        let t = k as f64 * 0.01;
        tracker
            .update(
                k * PERIOD_NS,
                &[mp(p0 + v * t + rng.gauss_vector3(SIGMA))],
                &mut out,
            )
            .unwrap();
    }
    let mut pred = Predictions::new();
    tracker.predict_at(100 * PERIOD_NS, &mut pred);
    assert_eq!(pred.len(), 1);
    let e = (pred[0].position - (p0 + v * 1.0)).norm();
    eprintln!("prediction one frame ahead: error {:.3} mm", e * 1e3);
    assert!(e < 4.0 * SIGMA && pred[0].sigma > 0.0, "{e}");
}

// ---------------------------------------------------------------- live-pipeline faults

/// The faults of the live pipeline, as seen in `ocellus demo` runs (issue #4): frame-set
/// stalls, markers missing from a frame, and — the one that cost IDs — points that are
/// off by a few millimetres for a few frames in a row while their reprojection error
/// stays under a pixel (a marker's blob merged with another blob in one camera pulls
/// that view's centroid), plus the odd duplicate point next to a marker.
#[derive(Debug, Clone, Copy)]
struct Faults {
    /// Chance per frame of a stall: the next 2–9 frames never arrive (20–90 ms).
    stall: f64,
    /// Chance per marker and frame that it is missing for 1–3 frames.
    miss: f64,
    /// Chance per marker and frame of a burst of 1–4 biased points, 2–5 mm off.
    outlier: f64,
    /// Chance per marker and frame of a second point 3–8 mm away for 1–5 frames.
    duplicate: f64,
}

const LIVE_FAULTS: Faults = Faults {
    stall: 0.015,
    miss: 0.02,
    outlier: 0.01,
    duplicate: 0.005,
};

const NO_FAULTS: Faults = Faults {
    stall: 0.0,
    miss: 0.0,
    outlier: 0.0,
    duplicate: 0.0,
};

/// A hand-made 3-D point with the given triangulation RMS.
fn mp_rms(p: Point3<f64>, rms_px: f64) -> MatchedPoint {
    let mut m = mp(p);
    m.triangulation.rms_px = rms_px;
    for e in &mut m.triangulation.errors_px {
        *e = rms_px;
    }
    m
}

/// Per-marker fault state.
#[derive(Debug, Clone, Copy, Default)]
struct MarkerFault {
    missing: usize,
    biased: usize,
    bias: Vector3<f64>,
    rms_px: f64,
    duplicated: usize,
    offset: Vector3<f64>,
}

/// Unit vector in a random direction.
fn direction(rng: &mut Rng) -> Vector3<f64> {
    loop {
        let v = rng.gauss_vector3(1.0);
        if v.norm() > 0.1 {
            return v.normalize();
        }
    }
}

/// Draws this frame's faults for one marker and returns its points (none, one, or one
/// plus a duplicate).
fn faulty_points(
    rng: &mut Rng,
    f: &mut MarkerFault,
    faults: &Faults,
    p: Point3<f64>,
    out: &mut Vec<MatchedPoint>,
) {
    if f.missing == 0 && rng.uniform() < faults.miss {
        f.missing = 1 + (rng.uniform() * 3.0) as usize;
    }
    if f.biased == 0 && rng.uniform() < faults.outlier {
        f.biased = 1 + (rng.uniform() * 4.0) as usize;
        f.bias = direction(rng) * (2e-3 + 3e-3 * rng.uniform());
        f.rms_px = 0.5 + 0.5 * rng.uniform();
    }
    if f.duplicated == 0 && rng.uniform() < faults.duplicate {
        f.duplicated = 1 + (rng.uniform() * 5.0) as usize;
        f.offset = direction(rng) * (3e-3 + 5e-3 * rng.uniform());
    }
    if f.missing > 0 {
        f.missing -= 1;
        f.biased = f.biased.saturating_sub(1);
        f.duplicated = f.duplicated.saturating_sub(1);
        return;
    }
    let z = p + rng.gauss_vector3(SIGMA);
    if f.biased > 0 {
        f.biased -= 1;
        // A merge drifts a little from frame to frame.
        f.bias += rng.gauss_vector3(3e-4);
        out.push(mp_rms(z + f.bias, f.rms_px));
    } else {
        out.push(mp(z));
    }
    if f.duplicated > 0 {
        f.duplicated -= 1;
        out.push(mp_rms(p + f.offset + rng.gauss_vector3(SIGMA), 0.3));
    }
}

/// What a faulty run gave.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct FaultyRun {
    /// Free-marker ID switches, counted as `demo::accuracy` counts them: the nearest
    /// confirmed, non-body track within 20 mm changed ID.
    switches: usize,
    /// Frames in which a free marker had no such track.
    misses: usize,
    /// Body-marker point IDs that changed (the track labelled as marker `k` of the body
    /// had a different ID than the last time marker `k` was labelled).
    body_switches: usize,
    /// Frames fused.
    frames: usize,
}

/// Three hand-waved markers: Lissajous paths of 0.3–0.5 m amplitude, 0.1–0.3 Hz, up to
/// ~0.6 m/s (the demo world's free markers, `crate::sim::mocap::DemoScene::free_marker`,
/// written as trajectories: a cosine is a sine a quarter turn on).
fn waving_paths() -> [Trajectory; 3] {
    let q = std::f64::consts::FRAC_PI_2;
    let path = |c: [f64; 3], a: [f64; 3], f: [f64; 3], p: [f64; 3]| Trajectory::Lissajous {
        centre_m: Point3::from(c),
        amplitude_m: Vector3::from(a),
        frequency_hz: Vector3::from(f),
        phase_rad: Vector3::from(p),
    };
    [
        path(
            [0.0, 0.0, 1.0],
            [0.45, 0.35, 0.3],
            [0.11, 0.17, 0.13],
            [0.0, 0.5, 0.0],
        ),
        path(
            [-0.3, 0.0, 0.8],
            [0.3, 0.3, 0.25],
            [0.23, 0.19, 0.29],
            [1.0 + q, 0.0, 2.0],
        ),
        path(
            [0.0, -0.25, 1.2],
            [0.35, 0.35, 0.3],
            [0.07, 0.13, 0.09],
            [2.0 + q, 1.0 + q, q],
        ),
    ]
}

/// Three free markers on the demo's paths for `frames` frame periods with `faults`;
/// with `body`, also the wand moving randomly nearby. Deterministic in `seed`.
fn run_faulty(seed: u64, frames: usize, faults: Faults, body: bool) -> FaultyRun {
    let wand = wand();
    let model = markers(&wand);
    let bodies = if body { vec![wand] } else { vec![] };
    let mut tracker = Tracker::new(config(), &bodies).unwrap();
    let mut out = TrackerOutput::default();
    let mut rng = Rng::xorshift64(seed);
    let mut motion = Motion::new(seed ^ 0x5eed);
    let n_free = 3;
    let n_all = n_free + if body { model.len() } else { 0 };
    let mut state = vec![MarkerFault::default(); n_all];
    let mut ids: Vec<Option<u32>> = vec![None; n_free];
    let mut body_ids: Vec<Option<u32>> = vec![None; model.len()];
    let mut run = FaultyRun::default();
    let mut stalled = 0usize;
    let mut pts = Vec::new();
    // Start far into the scene, as a live run does (CLOCK_MONOTONIC since boot).
    let t_start = 3_000.0 + 97.0 * (seed % 100) as f64;
    for k in 0..frames {
        motion.step(0.01);
        if stalled > 0 {
            stalled -= 1;
            continue;
        }
        if rng.uniform() < faults.stall {
            stalled = 1 + (rng.uniform() * 8.0) as usize;
        }
        let t = t_start + k as f64 * 0.01;
        let stamp = (t * 1e9) as u64;
        let paths = waving_paths();
        let mut truth: Vec<Point3<f64>> =
            (0..n_free).map(|i| paths[i].position_at(stamp)).collect();
        if body {
            // The body wanders around a point of its own, ≥ 25 cm from the free markers'
            // volume centre so that the two only meet by chance.
            truth.extend(
                model
                    .iter()
                    .map(|m| motion.r * m + motion.t + Vector3::new(0.3, 0.3, 0.0)),
            );
        }
        pts.clear();
        for (i, p) in truth.iter().enumerate() {
            faulty_points(&mut rng, &mut state[i], &faults, *p, &mut pts);
        }
        rng.shuffle(&mut pts);
        tracker.update(stamp, &pts, &mut out).unwrap();
        run.frames += 1;
        if k < 50 {
            continue;
        }
        for (i, p) in truth.iter().take(n_free).enumerate() {
            let best = out
                .points
                .iter()
                .filter(|o| o.id != 0 && !o.flags.contains(PointFlags::BODY_MEMBER))
                .map(|o| (o.id, (o.position - p).norm()))
                .min_by(|a, b| a.1.total_cmp(&b.1));
            match best {
                Some((id, d)) if d <= 0.02 => {
                    if ids[i].is_some_and(|old| old != id) {
                        run.switches += 1;
                    }
                    ids[i] = Some(id);
                }
                _ => run.misses += 1,
            }
        }
        for o in out.points.iter().filter(|o| o.id != 0) {
            if let Some(m) = o.body {
                let slot = &mut body_ids[m.marker as usize];
                if slot.is_some_and(|old| old != o.id) {
                    run.body_switches += 1;
                }
                *slot = Some(o.id);
            }
        }
    }
    run
}

#[test]
fn without_faults_the_demo_paths_keep_their_ids() {
    let r = run_faulty(40, 3000, NO_FAULTS, true);
    eprintln!("no faults: {r:?}");
    assert_eq!((r.switches, r.misses, r.body_switches), (0, 0, 0), "{r:?}");
}

#[test]
fn biased_points_for_a_few_frames_do_not_cost_free_markers_their_ids() {
    // Only the outliers of the live pipeline: 2–5 mm off for 1–4 frames, rms < 1 px.
    let faults = Faults {
        outlier: 0.02,
        ..NO_FAULTS
    };
    let mut total = FaultyRun::default();
    for seed in 0..5 {
        let r = run_faulty(50 + seed, 2000, faults, false);
        total.switches += r.switches;
        total.misses += r.misses;
    }
    eprintln!("outliers only, 5 × 20 s: {total:?}");
    assert_eq!((total.switches, total.misses), (0, 0), "{total:?}");
}

#[test]
fn stalls_missed_markers_outliers_and_duplicates_keep_every_id() {
    // Everything the live demo showed at once, free markers and a rigid body, 5 × 30 s.
    let mut total = FaultyRun::default();
    for seed in 0..5 {
        let r = run_faulty(60 + seed, 3000, LIVE_FAULTS, true);
        eprintln!("live faults, seed {}: {r:?}", 60 + seed);
        total.switches += r.switches;
        total.misses += r.misses;
        total.body_switches += r.body_switches;
        total.frames += r.frames;
    }
    eprintln!("live faults, 5 × 30 s: {total:?}");
    assert_eq!((total.switches, total.body_switches), (0, 0), "{total:?}");
    // A marker is missed only while it has no point at all for longer than the tracks
    // coast (it never is here: bursts of ≤ 3 frames plus stalls ≤ 90 ms).
    assert_eq!(total.misses, 0, "{total:?}");
}

#[test]
fn a_duplicate_point_next_to_a_marker_never_gets_an_id() {
    // A second point 5 mm from a marker in every frame (a persistent ghost of it).
    let mut tracker = Tracker::new(config(), &[]).unwrap();
    let mut out = TrackerOutput::default();
    let mut rng = Rng::xorshift64(70);
    for k in 0..200u64 {
        let t = k as f64 * 0.01;
        let p = curve(t);
        let mut pts = vec![mp(p + rng.gauss_vector3(SIGMA))];
        if k >= 20 {
            pts.push(mp_rms(
                p + Vector3::new(0.0, 0.005, 0.0) + rng.gauss_vector3(SIGMA),
                0.3,
            ));
        }
        rng.shuffle(&mut pts);
        tracker
            .update(1_000_000_000 + k * PERIOD_NS, &pts, &mut out)
            .unwrap();
        if k >= 2 {
            let ids: Vec<u32> = out.points.iter().map(|p| p.id).collect();
            assert_eq!(ids, [1], "frame {k}");
        }
    }
}

// ---------------------------------------------------------------- rigid bodies

fn wand() -> RigidBodyConfig {
    RigidBodyConfig {
        id: 10,
        name: "wand".into(),
        markers: vec![
            [0.0, 0.0, 0.0],
            [0.12, 0.0, 0.0],
            [0.0, 0.08, 0.0],
            [0.03, 0.02, 0.06],
        ],
    }
}

fn markers(b: &RigidBodyConfig) -> Vec<Point3<f64>> {
    b.markers
        .iter()
        .map(|m| Point3::new(m[0], m[1], m[2]))
        .collect()
}

/// Smooth random motion: angular velocity and acceleration random walks.
struct Motion {
    rng: Rng,
    r: UnitQuaternion<f64>,
    w: Vector3<f64>,
    t: Vector3<f64>,
    v: Vector3<f64>,
}

impl Motion {
    fn new(seed: u64) -> Self {
        let mut rng = Rng::xorshift64(seed);
        let r = UnitQuaternion::from_scaled_axis(rng.gauss_vector3(1.5));
        Motion {
            rng,
            r,
            w: Vector3::zeros(),
            t: Vector3::new(0.0, 0.0, 1.0),
            v: Vector3::zeros(),
        }
    }
    fn step(&mut self, dt: f64) {
        self.w += self.rng.gauss_vector3(0.4) - self.w * 0.02;
        self.v += self.rng.gauss_vector3(0.02) - (self.t - Vector3::new(0.0, 0.0, 1.0)) * 0.01;
        self.r = UnitQuaternion::from_scaled_axis(self.w * dt) * self.r;
        self.t += self.v * dt;
    }
}

struct BodyStats {
    rms_mm: f64,
    max_mm: f64,
    rms_deg: f64,
    max_deg: f64,
    mislabels: usize,
    not_kabsch: usize,
}

/// A body moving randomly with three free markers 16–20 cm from its origin (≥ 4 cm
/// from its markers); `missing(k)` hides a
/// body marker in frame `k`.
fn run_body(seed: u64, frames: usize, missing: impl Fn(usize) -> Option<usize>) -> BodyStats {
    let body = wand();
    let model = markers(&body);
    let mut tracker = Tracker::new(config(), std::slice::from_ref(&body)).unwrap();
    let mut out = TrackerOutput::default();
    let mut motion = Motion::new(seed);
    let mut rng = Rng::xorshift64(seed ^ 0xabcdef);
    let offsets = [
        Vector3::new(0.12, 0.1, 0.05),
        Vector3::new(-0.1, 0.14, -0.06),
        Vector3::new(0.15, -0.09, 0.1),
    ];
    let (mut se, mut sa, mut n) = (0.0, 0.0, 0usize);
    let (mut max_mm, mut max_deg) = (0.0f64, 0.0f64);
    let (mut mislabels, mut not_kabsch) = (0, 0);
    for k in 0..frames {
        motion.step(0.01);
        let mut truth: Vec<(Point3<f64>, Option<usize>)> = Vec::new();
        for (i, m) in model.iter().enumerate() {
            if missing(k) != Some(i) {
                truth.push((motion.r * m + motion.t, Some(i)));
            }
        }
        for o in &offsets {
            let wobble = Vector3::new((k as f64 * 0.05).sin(), 0.0, 0.0) * 0.01;
            truth.push((Point3::from(motion.t + o + wobble), None));
        }
        rng.shuffle(&mut truth);
        let pts: Vec<_> = truth
            .iter()
            .map(|(p, _)| mp(p + rng.gauss_vector3(SIGMA)))
            .collect();
        tracker
            .update(1_000_000_000 + k as u64 * PERIOD_NS, &pts, &mut out)
            .unwrap();
        let b = out.bodies[0];
        if b.source != PoseSource::Kabsch {
            not_kabsch += 1;
            continue;
        }
        // Labels: every confirmed point near a body marker is flagged with that marker,
        // and no free marker is.
        for (p, label) in &truth {
            if let Some(o) = nearest(&out, p, 0.005) {
                let got = o.body.map(|m| m.marker as usize);
                if got != *label {
                    mislabels += 1;
                }
                assert_eq!(o.flags.contains(PointFlags::BODY_MEMBER), got.is_some());
            }
        }
        if k >= 20 {
            let e = (b.position.coords - motion.t).norm() * 1e3;
            let a = b.orientation.angle_to(&motion.r).to_degrees();
            se += e * e;
            sa += a * a;
            max_mm = max_mm.max(e);
            max_deg = max_deg.max(a);
            n += 1;
        }
    }
    BodyStats {
        rms_mm: (se / n as f64).sqrt(),
        max_mm,
        rms_deg: (sa / n as f64).sqrt(),
        max_deg,
        mislabels,
        not_kabsch,
    }
}

#[test]
fn rigid_body_pose_follows_random_motion_among_free_markers() {
    let s = run_body(11, 500, |_| None);
    eprintln!(
        "rigid body, 4 markers: {:.3} mm RMS ({:.3} max), {:.3}° RMS ({:.3} max), \
         {} mislabels, {} frames without Kabsch",
        s.rms_mm, s.max_mm, s.rms_deg, s.max_deg, s.mislabels, s.not_kabsch
    );
    assert_eq!((s.mislabels, s.not_kabsch), (0, 0));
    assert!(
        s.rms_mm < 0.5 && s.max_mm < 2.0,
        "{} {}",
        s.rms_mm,
        s.max_mm
    );
    assert!(
        s.rms_deg < 0.5 && s.max_deg < 2.0,
        "{} {}",
        s.rms_deg,
        s.max_deg
    );
}

#[test]
fn rigid_body_with_a_marker_missing_is_labelled_and_posed() {
    // Marker 1 missing from frame 100 on, a different marker every frame before.
    let s = run_body(12, 300, |k| if k >= 100 { Some(1) } else { Some(k % 4) });
    eprintln!(
        "rigid body, 3 of 4 markers: {:.3} mm RMS ({:.3} max), {:.3}° RMS ({:.3} max), \
         {} mislabels, {} frames without Kabsch",
        s.rms_mm, s.max_mm, s.rms_deg, s.max_deg, s.mislabels, s.not_kabsch
    );
    assert_eq!((s.mislabels, s.not_kabsch), (0, 0));
    assert!(
        s.rms_mm < 1.0 && s.max_mm < 3.0,
        "{} {}",
        s.rms_mm,
        s.max_mm
    );
    assert!(
        s.rms_deg < 1.0 && s.max_deg < 4.0,
        "{} {}",
        s.rms_deg,
        s.max_deg
    );
}

#[test]
fn determinism_same_input_gives_bit_identical_output() {
    let run = || {
        let body = wand();
        let model = markers(&body);
        let mut tracker = Tracker::new(config(), std::slice::from_ref(&body)).unwrap();
        let mut motion = Motion::new(21);
        let mut rng = Rng::xorshift64(22);
        let mut outs = Vec::new();
        for k in 0..200u64 {
            motion.step(0.01);
            let mut pts: Vec<_> = model
                .iter()
                .map(|m| mp(motion.r * m + motion.t + rng.gauss_vector3(SIGMA)))
                .collect();
            pts.push(mp(Point3::new(0.5, 0.5, 1.0) + rng.gauss_vector3(SIGMA)));
            if k % 7 == 0 {
                pts.remove(0);
            }
            rng.shuffle(&mut pts);
            let mut out = TrackerOutput::default();
            tracker.update(k * PERIOD_NS + 5, &pts, &mut out).unwrap();
            outs.push(format!("{out:?}"));
        }
        outs
    };
    assert_eq!(run(), run());
}

// ---------------------------------------------------------------- ray fallback

/// Four cameras 2 m out, 1.8 m up, looking at (0, 0, 1): 640×480, f = 600 px, mild barrel.
fn rig() -> Vec<CameraModel> {
    Ring::new(2.0, 1.8, Point3::new(0.0, 0.0, 1.0))
        .phase(0.4)
        .image((640, 480), 600.0)
        .lens([-0.1, 0.02, 0.0, 0.0, 0.0])
        .cameras(4)
}

/// Per frame: source, position error mm, angle error deg, flagged members, matched
/// points on body markers.
type RigFrame = (PoseSource, f64, f64, usize, usize);

/// Which cameras see which body marker in a frame.
type Visibility = fn(usize, usize, usize) -> bool;

/// The realistic path: project the body into 4 cameras (0.2 px noise), match with the
/// [`Matcher`], track with views. Returns per-frame (source, position error mm, angle
/// error deg, flagged body members, matched 3-D points on body markers).
fn run_rig(frames: usize, visible: Visibility) -> Vec<RigFrame> {
    let cams = rig();
    let body = wand();
    let model = markers(&body);
    let opts = CorrespondenceOptions {
        max_unexplained_views: Some(10),
        ..CorrespondenceOptions::default()
    };
    let mut matcher = Matcher::new(&cams, opts).unwrap();
    let mut tracker = Tracker::new(config(), std::slice::from_ref(&body)).unwrap();
    let mut out = TrackerOutput::default();
    let mut rng = Rng::xorshift64(31);
    let mut points = Vec::new();
    let mut dets: Vec<Vec<Point2<f64>>> = vec![Vec::new(); cams.len()];
    let w = Vector3::new(0.3, -0.5, 0.8);
    let v = Vector3::new(0.2, 0.1, -0.05);
    let r0 = UnitQuaternion::from_euler_angles(0.4, -0.2, 0.3);
    let mut result = Vec::new();
    for k in 0..frames {
        let t = k as f64 * 0.01;
        let r = UnitQuaternion::from_scaled_axis(w * t) * r0;
        let pos = Vector3::new(-0.1, 0.05, 1.0) + v * t;
        for (c, cam) in cams.iter().enumerate() {
            dets[c].clear();
            for (i, m) in model.iter().enumerate() {
                if visible(k, c, i) {
                    let px = cam.project(&(r * m + pos)).unwrap();
                    dets[c].push(px + nalgebra::Vector2::new(rng.gauss(), rng.gauss()) * 0.2);
                }
            }
            rng.shuffle(&mut dets[c]);
        }
        matcher.solve(&dets, &mut points).unwrap();
        let true_points = points
            .iter()
            .filter(|p| {
                model
                    .iter()
                    .any(|m| (p.triangulation.point - (r * m + pos)).norm() < 0.005)
            })
            .count();
        let views = Views {
            cameras: &cams,
            detections: &dets,
        };
        tracker
            .update_with_views(k as u64 * PERIOD_NS, &points, &views, &mut out)
            .unwrap();
        let b = out.bodies[0];
        let members = out
            .points
            .iter()
            .filter(|p| p.flags.contains(PointFlags::BODY_MEMBER))
            .count();
        result.push((
            b.source,
            (b.position.coords - pos).norm() * 1e3,
            b.orientation.angle_to(&r).to_degrees(),
            members,
            true_points,
        ));
    }
    result
}

fn report(name: &str, r: &[RigFrame], from: usize) -> (f64, f64) {
    for (k, x) in r.iter().enumerate().skip(from.saturating_sub(2)) {
        eprintln!(
            "  {name} frame {k}: {:?} {:.3} mm {:.3}° members {}/{}",
            x.0, x.1, x.2, x.3, x.4
        );
    }
    let (mm, deg) = r[from..]
        .iter()
        .fold((0.0f64, 0.0f64), |(a, b), x| (a.max(x.1), b.max(x.2)));
    eprintln!(
        "{name}: max {mm:.3} mm, {deg:.3}° over frames {from}..{}",
        r.len()
    );
    (mm, deg)
}

#[test]
fn all_cameras_give_kabsch_poses_with_flagged_members() {
    let r = run_rig(60, |_, _, _| true);
    assert!(r[5..].iter().all(|x| x.0 == PoseSource::Kabsch && x.3 == 4));
    let (mm, deg) = report("4 cameras, Kabsch", &r, 5);
    assert!(mm < 2.0 && deg < 1.0);
}

#[test]
fn body_seen_by_one_camera_only_keeps_a_pose_by_ray_fallback() {
    // All four cameras for 40 frames, then camera 0 alone for 15 frames (150 ms).
    let r = run_rig(55, |k, c, _| k < 40 || c == 0);
    assert!(r[20..40].iter().all(|x| x.0 == PoseSource::Kabsch));
    for (k, x) in r.iter().enumerate().skip(40) {
        assert_eq!(x.0, PoseSource::RayFallback, "frame {k}");
        assert_eq!(x.3, 0, "no 3-D points, no members");
    }
    let (mm, deg) = report("1 camera, ray fallback", &r, 40);
    assert!(mm < 5.0 && deg < 2.0, "{mm} mm {deg}°");
}

#[test]
fn body_with_two_3d_markers_uses_them_and_rays() {
    // From frame 40: markers 0 and 1 in cameras 0 and 1 (3-D points), markers 2 and 3 in
    // camera 0 only.
    let r = run_rig(70, |k, c, i| k < 40 || c == 0 || (c == 1 && i < 2));
    let (mm, deg) = report("2 3-D markers + 1 camera", &r, 40);
    let mut two = 0;
    for (k, x) in r.iter().enumerate().skip(41) {
        assert_eq!(x.0, PoseSource::RayFallback, "frame {k}");
        // The matcher sometimes pairs a camera-0-only detection with another marker's
        // detection in camera 1 instead (a ghost); every true 3-D marker is flagged.
        assert!(
            x.4 <= 2 && x.3 == x.4,
            "frame {k}: {} flagged, {} true",
            x.3,
            x.4
        );
        two += usize::from(x.3 == 2);
    }
    eprintln!("2 3-D markers matched in {two} of 29 frames");
    assert!(two >= 15, "{two}");
    assert!(mm < 3.0 && deg < 1.5, "{mm} mm {deg}°");
}

#[test]
fn without_views_a_hidden_body_coasts_then_is_lost() {
    let body = wand();
    let model = markers(&body);
    let mut tracker = Tracker::new(config(), std::slice::from_ref(&body)).unwrap();
    let mut out = TrackerOutput::default();
    for k in 0..40u64 {
        let pts: Vec<_> = if k < 20 {
            model
                .iter()
                .map(|m| mp(m + Vector3::new(0.0, 0.0, 1.0)))
                .collect()
        } else {
            vec![]
        };
        tracker.update(k * PERIOD_NS, &pts, &mut out).unwrap();
        let expected = match k {
            0..20 => PoseSource::Kabsch,
            20..30 => PoseSource::Predicted,
            _ => PoseSource::Lost,
        };
        assert_eq!(out.bodies[0].source, expected, "frame {k}");
    }
}

// ---------------------------------------------------------------- bad input, config

#[test]
fn non_finite_input_is_a_typed_error_and_changes_nothing() {
    let mut a = Tracker::new(config(), &[wand()]).unwrap();
    let mut b = a.clone();
    let mut out_a = TrackerOutput::default();
    let mut out_b = TrackerOutput::default();
    let good = |k: u64| vec![mp(Point3::new(0.01 * k as f64, 0.0, 1.0))];
    for k in 0..5 {
        a.update(k * PERIOD_NS, &good(k), &mut out_a).unwrap();
        b.update(k * PERIOD_NS, &good(k), &mut out_b).unwrap();
    }
    let mut bad = good(5);
    bad.push(mp(Point3::new(f64::NAN, 0.0, 1.0)));
    assert!(matches!(
        a.update(5 * PERIOD_NS, &bad, &mut out_a),
        Err(TrackerError::NonFinitePoint { index: 1, .. })
    ));
    let mut bad = good(5);
    bad[0].triangulation.rms_px = f64::INFINITY;
    assert!(matches!(
        a.update(5 * PERIOD_NS, &bad, &mut out_a),
        Err(TrackerError::NonFinitePoint { index: 0, .. })
    ));
    let cams = rig();
    let dets = vec![vec![Point2::new(1.0, f64::NAN)], vec![], vec![], vec![]];
    let views = Views {
        cameras: &cams,
        detections: &dets,
    };
    assert!(matches!(
        a.update_with_views(5 * PERIOD_NS, &good(5), &views, &mut out_a),
        Err(TrackerError::NonFiniteDetection {
            camera: 0,
            index: 0,
            ..
        })
    ));
    assert!(matches!(
        a.update(4 * PERIOD_NS, &good(5), &mut out_a),
        Err(TrackerError::TimeNotIncreasing { .. })
    ));
    let mut far = good(5);
    far[0].views.push((40, 0));
    assert!(matches!(
        a.update(5 * PERIOD_NS, &far, &mut out_a),
        Err(TrackerError::CameraOutOfRange { camera: 40, .. })
    ));
    // The failed calls left `a` exactly where `b` is.
    for k in 5..10 {
        a.update(k * PERIOD_NS, &good(k), &mut out_a).unwrap();
        b.update(k * PERIOD_NS, &good(k), &mut out_b).unwrap();
        assert_eq!(out_a, out_b);
        assert!(
            out_a
                .points
                .iter()
                .all(|p| p.position.iter().all(|v| v.is_finite()))
        );
    }
}

#[test]
fn config_is_validated_and_rejects_unknown_fields() {
    assert!(TrackerConfig::default().validate().is_ok());
    let c: TrackerConfig =
        serde_json::from_str(r#"{"max_coast_ns": 50000000, "bodies": {"seed_gate": 0.02}}"#)
            .unwrap();
    assert_eq!(c.max_coast_ns, 50_000_000);
    assert_eq!(c.bodies.seed_gate, 0.02);
    assert_eq!(c.gate_chi2, TrackerConfig::default().gate_chi2);
    assert!(serde_json::from_str::<TrackerConfig>(r#"{"gate": 3.0}"#).is_err());
    assert!(
        serde_json::from_str::<RigidBodyConfig>(
            r#"{"id": 1, "name": "a", "markers": [[0,0,0]], "colour": 1}"#
        )
        .is_err()
    );
    for (cfg, field) in [
        (
            TrackerConfig {
                gate_chi2: -1.0,
                ..config()
            },
            "gate_chi2",
        ),
        (
            TrackerConfig {
                measurement_sigma: f64::NAN,
                ..config()
            },
            "measurement_sigma",
        ),
        (
            TrackerConfig {
                confirm_hits: 4,
                ..config()
            },
            "confirm_hits",
        ),
    ] {
        match Tracker::new(cfg, &[]) {
            Err(TrackerError::InvalidConfig { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
    let mut twin = wand();
    twin.name = "other".into();
    assert!(matches!(
        Tracker::new(config(), &[wand(), twin]),
        Err(TrackerError::InvalidBody { .. })
    ));
    let many = vec![wand(); MAX_BODIES + 1];
    assert!(matches!(
        Tracker::new(config(), &many),
        Err(TrackerError::TooManyBodies { .. })
    ));
}

// ---------------------------------------------------------------- single-view support

/// Two cameras 90° apart, two free markers; marker A is hidden in camera 1 (merged into
/// another blob, or behind something) for frames 20..60 — 0.4 s, four times the coast
/// limit — while camera 0 still sees it. Returns, per frame after warm-up, A's confirmed
/// ID, its position error and the part of it across camera 0's ray (mm); and how many
/// frames were flagged RAYS.
fn run_hidden_in_one_camera(
    config: TrackerConfig,
) -> (Vec<Option<u32>>, Vec<f64>, Vec<f64>, usize) {
    run_hidden_in_camera_1(config, 20..60)
}

/// [`run_hidden_in_one_camera`] with A hidden in camera 1 during the frames `hidden`.
fn run_hidden_in_camera_1(
    config: TrackerConfig,
    hidden: std::ops::Range<usize>,
) -> (Vec<Option<u32>>, Vec<f64>, Vec<f64>, usize) {
    let cams: Vec<CameraModel> = rig().into_iter().take(2).collect();
    let mut matcher = Matcher::new(&cams, CorrespondenceOptions::default()).unwrap();
    let mut tracker = Tracker::new(config, &[]).unwrap();
    let mut out = TrackerOutput::default();
    let mut rng = Rng::xorshift64(77);
    let mut points = Vec::new();
    let mut dets: Vec<Vec<Point2<f64>>> = vec![Vec::new(); 2];
    let (mut ids, mut errors, mut across, mut rays) = (Vec::new(), Vec::new(), Vec::new(), 0);
    for k in 0..100usize {
        let t = k as f64 * 0.01;
        // A curves (the prediction alone would drift), B goes straight.
        let a = Point3::new(
            0.2 * (2.0 * t).sin(),
            -0.1 + 0.3 * t,
            1.0 + 0.1 * (3.0 * t).cos(),
        );
        let b = Point3::new(-0.25 + 0.2 * t, 0.2, 1.1);
        for (c, cam) in cams.iter().enumerate() {
            dets[c].clear();
            for (m, p) in [a, b].iter().enumerate() {
                if m == 0 && c == 1 && hidden.contains(&k) {
                    continue;
                }
                let px = cam.project(p).unwrap();
                dets[c].push(px + nalgebra::Vector2::new(rng.gauss(), rng.gauss()) * 0.2);
            }
            rng.shuffle(&mut dets[c]);
        }
        matcher.solve(&dets, &mut points).unwrap();
        let views = Views {
            cameras: &cams,
            detections: &dets,
        };
        tracker
            .update_with_views(
                1_000_000_000 + k as u64 * PERIOD_NS,
                &points,
                &views,
                &mut out,
            )
            .unwrap();
        // B is 0.35 m away: anything within 0.2 m of A is A's track.
        let near = nearest(&out, &a, 0.2);
        if k >= 5 {
            ids.push(near.map(|p| p.id));
            let e = near.map_or(Vector3::repeat(f64::INFINITY), |p| p.position - a);
            let ray = (a - cams[0].centre_world()).normalize();
            errors.push(e.norm() * 1e3);
            across.push((e - ray * e.dot(&ray)).norm() * 1e3);
        }
        if near.is_some_and(|p| p.flags.contains(PointFlags::RAYS)) {
            rays += 1;
        }
    }
    (ids, errors, across, rays)
}

#[test]
fn a_marker_seen_by_one_of_two_cameras_keeps_its_id_on_rays() {
    let (ids, errors, across, rays) = run_hidden_in_one_camera(config());
    let first = ids[0];
    assert!(first.is_some());
    assert!(ids.iter().all(|&i| i == first), "{ids:?}");
    // Every hidden frame is measured by camera 0's ray: across it the track stays within
    // a few mm. Along it the depth is only predicted (with the agile motion model's
    // velocity uncertainty it drifts by centimetres over 0.4 s), and the honest
    // covariance there is what lets the marker's 3-D point back into the gate.
    assert_eq!(rays, 40);
    let worst = across.iter().copied().fold(0.0, f64::max);
    assert!(worst < 3.0, "{across:?}");
    // Back in both cameras (frame 60 = index 55), the track is as accurate as before.
    assert!(errors[57..].iter().all(|&e| e < 2.0), "{:?}", &errors[57..]);
}

#[test]
fn a_track_seen_in_3d_for_a_few_frames_only_gets_no_rays_and_coasts_out() {
    // A is a two-view point for 4 frames (a transient ghost: a stray detection meeting a
    // real one), then only camera 0 has it: no single-view support for so short a track.
    let (ids, _, _, rays) = run_hidden_in_camera_1(config(), 4..100);
    assert!(ids[0].is_some(), "confirmed before it is hidden: {ids:?}");
    assert_eq!(rays, 0, "{ids:?}");
    assert!(ids.iter().skip(20).all(Option::is_none), "{ids:?}");
    // Seen for 10 frames, it takes them.
    let (ids, _, _, rays) = run_hidden_in_camera_1(config(), 15..60);
    assert!(rays >= 40, "{rays} {ids:?}");
}

#[test]
fn without_single_view_support_the_hidden_marker_loses_its_id() {
    let off = TrackerConfig {
        max_single_view_frames: 0,
        ..config()
    };
    let (ids, _, _, rays) = run_hidden_in_one_camera(off);
    assert_eq!(rays, 0);
    let first = ids[0];
    let last = ids[ids.len() - 1];
    assert!(
        first.is_some() && last.is_some() && first != last,
        "{ids:?}"
    );
}

#[test]
fn a_single_view_track_is_deleted_after_max_single_view_frames() {
    let short = TrackerConfig {
        max_single_view_frames: 15,
        ..config()
    };
    let (ids, _, _, rays) = run_hidden_in_one_camera(short);
    // 15 frames on rays, then coasting (10 frames), then deleted: a new ID afterwards.
    assert_eq!(rays, 15);
    assert_ne!(ids[0], ids[ids.len() - 1], "{ids:?}");
}

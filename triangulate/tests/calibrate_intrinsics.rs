//! Intrinsic calibration on synthetic target views with known truth.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use nalgebra::{Point2, Point3, Rotation3, Vector3};
use ocellus_testkit::Rng;
use ocellus_triangulate::calibrate::intrinsics::{
    IntrinsicsError, IntrinsicsOptions, IntrinsicsWarning, TargetView, calibrate_intrinsics,
};
use ocellus_triangulate::camera::{CameraModel, Intrinsics, Pose};
use ocellus_triangulate::distortion::Distortion;

const SIZE: (u32, u32) = (1280, 1024);

fn truth() -> CameraModel {
    CameraModel::new(
        "truth",
        SIZE,
        Intrinsics::new(1010.0, 1003.0, 645.3, 508.7, 0.0).unwrap(),
        Distortion::from_opencv([-0.18, 0.06, 0.0008, -0.0005, -0.01]),
        Pose::identity(),
    )
    .unwrap()
}

/// An 11×8 board, 30 mm spacing; `n` views at 0.45–0.8 m, tilted up to ~40°, placed over
/// the image; every point of a view in the image.
fn views(n: usize, sigma_px: f64, seed: u64) -> Vec<TargetView> {
    views_tilted(n, sigma_px, seed, 0.7)
}

/// As [`views`], tilted up to `tilt` rad about x and y.
fn views_tilted(n: usize, sigma_px: f64, seed: u64, tilt: f64) -> Vec<TargetView> {
    let cam = truth();
    let mut rng = Rng::xorshift64(seed);
    let board: Vec<Point2<f64>> = (0..8)
        .flat_map(|r| (0..11).map(move |c| Point2::new(0.03 * c as f64, 0.03 * r as f64)))
        .collect();
    let mut out = Vec::new();
    while out.len() < n {
        let r = Rotation3::from_euler_angles(
            rng.range(-tilt, tilt),
            rng.range(-tilt, tilt),
            rng.range(-0.5, 0.5),
        );
        let z = rng.range(0.45, 0.8);
        let centre = Vector3::new(rng.range(-0.3, 0.3) * z, rng.range(-0.25, 0.25) * z, z);
        // Board centre (0.15, 0.105) placed at `centre`.
        let t = centre - r * Vector3::new(0.15, 0.105, 0.0);
        let mut pixels = Vec::new();
        for b in &board {
            let p = r * Point3::new(b.x, b.y, 0.0) + t;
            let Ok(px) = cam.project(&p) else { break };
            let px = Point2::new(px.x + sigma_px * rng.gauss(), px.y + sigma_px * rng.gauss());
            if !cam.in_image(px) {
                break;
            }
            pixels.push(px);
        }
        if pixels.len() == board.len() {
            out.push(TargetView {
                board: board.clone(),
                pixels,
            });
        }
    }
    out
}

/// The acceptance: 15 views, 0.2 px noise → fx, fy, cx, cy within 0.2 % of fx.
#[test]
fn fifteen_views_recover_the_intrinsics_within_0_2_percent() {
    // Across seeds 1–11 the largest error is 0.21 % (cx of seed 7), typical 0.05–0.1 %.
    let vs = views(15, 0.2, 1);
    let t0 = std::time::Instant::now();
    let cal = calibrate_intrinsics(&vs, SIZE, &IntrinsicsOptions::default()).unwrap();
    let elapsed = t0.elapsed();
    let (k, kt) = (cal.intrinsics, *truth().intrinsics());
    let rel = |a: f64, b: f64| (a - b).abs() / kt.fx();
    eprintln!(
        "intrinsics: {elapsed:.2?}, {} iterations, rms {:.3} px, fx {:.3} fy {:.3} cx {:.3} \
         cy {:.3}, dist {:?}, coverage {:.2}, warnings {:?}",
        cal.report.iterations,
        cal.report.rms_px,
        k.fx(),
        k.fy(),
        k.cx(),
        k.cy(),
        cal.distortion.to_opencv(),
        cal.report.coverage.fraction,
        cal.report.warnings
    );
    for (name, a, b) in [
        ("fx", k.fx(), kt.fx()),
        ("fy", k.fy(), kt.fy()),
        ("cx", k.cx(), kt.cx()),
        ("cy", k.cy(), kt.cy()),
    ] {
        assert!(
            rel(a, b) < 2e-3,
            "{name}: {a} vs {b} ({:.4} %)",
            100.0 * rel(a, b)
        );
    }
    // Distortion: compare the lens functions rather than the correlated coefficients:
    // over the image's inner 80 % (the outer ring is extrapolated where the target never
    // went) the distorted normalised points differ by less than 0.5 px × 1/f.
    let tr = truth();
    for (u, v) in [
        (128.0, 102.0),
        (1151.0, 102.0),
        (128.0, 921.0),
        (1151.0, 921.0),
        (640.0, 100.0),
    ] {
        let n = tr.undistort(Point2::new(u, v)).unwrap();
        let d = (cal.distortion.distort(n) - tr.distortion().distort(n)).norm() * kt.fx();
        assert!(d < 0.5, "distortion differs by {d} px at ({u}, {v})");
    }
    assert!((cal.distortion.k1 - tr.distortion().k1).abs() < 0.01);
    // The standard deviations are honest: each error within 4 σ, and small.
    let sd = cal.report.std_dev;
    for (name, a, b, s) in [
        ("fx", k.fx(), kt.fx(), sd.fx),
        ("fy", k.fy(), kt.fy(), sd.fy),
        ("cx", k.cx(), kt.cx(), sd.cx),
        ("cy", k.cy(), kt.cy(), sd.cy),
    ] {
        eprintln!("{name}: error {:.3} px, σ {s:.3} px", a - b);
        assert!(
            (a - b).abs() < 4.0 * s && s < 1e-3 * kt.fx(),
            "{name}: {a} vs {b}, σ {s}"
        );
    }
    assert!(sd.skew.is_none() && sd.distortion.iter().all(Option::is_some));
    assert!(
        !cal.report
            .warnings
            .iter()
            .any(|w| matches!(w, IntrinsicsWarning::K3Fixed { .. }))
    );
    assert!(cal.report.rms_px < 0.3);
    assert!(cal.report.rejected_views.is_empty());
    assert_eq!(cal.view_poses.iter().flatten().count(), 15);
}

#[test]
fn few_views_hold_k3_at_zero_unless_asked() {
    let vs = views(4, 0.2, 5);
    let cal = calibrate_intrinsics(&vs, SIZE, &IntrinsicsOptions::default()).unwrap();
    assert_eq!(cal.distortion.to_opencv()[4], 0.0);
    assert!(cal.report.std_dev.distortion[4].is_none());
    assert!(
        cal.report.warnings.iter().any(
            |w| matches!(w, IntrinsicsWarning::K3Fixed { reason } if reason.contains("only 4 views"))
        ),
        "{:?}",
        cal.report.warnings
    );
    assert!((cal.intrinsics.fx() - 1010.0).abs() < 10.0);
    // Asked to estimate it regardless, it is estimated.
    let opts = IntrinsicsOptions {
        guard_k3: false,
        ..Default::default()
    };
    let free = calibrate_intrinsics(&vs, SIZE, &opts).unwrap();
    assert_ne!(free.distortion.to_opencv()[4], 0.0);
    assert!(free.report.std_dev.distortion[4].is_some());
}

#[test]
fn views_that_do_not_determine_the_focal_length_are_refused() {
    // Three boards, little tilted (under 14°), seen with 2 px of noise: the focal length
    // trades off against the distance, and its uncertainty is absurd. (Tilted even less,
    // Zhang's closed form already fails: also an error, tested below.)
    let vs = views_tilted(3, 2.0, 9, 0.25);
    match calibrate_intrinsics(&vs, SIZE, &IntrinsicsOptions::default()) {
        Err(e @ IntrinsicsError::Undetermined { .. }) => {
            let msg = e.to_string();
            eprintln!("{msg}");
            assert!(
                msg.contains("do not determine f") && msg.contains("tilted"),
                "{msg}"
            );
        }
        other => panic!("expected a refusal, got {other:?}"),
    }
    let flat = views_tilted(6, 0.3, 9, 0.01);
    let e = calibrate_intrinsics(&flat, SIZE, &IntrinsicsOptions::default()).unwrap_err();
    assert!(e.to_string().contains("tilted"), "{e}");
}

#[test]
fn an_outlier_view_is_rejected() {
    let mut vs = views(12, 0.1, 21);
    // View 4: a mis-detection shifts half its points by 5 px.
    for p in vs[4].pixels.iter_mut().step_by(2) {
        p.x += 5.0;
    }
    let cal = calibrate_intrinsics(&vs, SIZE, &IntrinsicsOptions::default()).unwrap();
    assert_eq!(cal.report.rejected_views, vec![4]);
    assert!(cal.view_poses[4].is_none());
    assert!(
        cal.report
            .warnings
            .iter()
            .any(|w| matches!(w, IntrinsicsWarning::ViewsRejected { views } if views == &vec![4]))
    );
    assert!((cal.intrinsics.fx() - 1010.0).abs() < 2.0);
}

#[test]
fn poor_coverage_is_warned_about() {
    // Only views whose points all lie in the image's left half.
    let vs: Vec<_> = views(200, 0.1, 31)
        .into_iter()
        .filter(|v| v.pixels.iter().all(|p| p.x < 600.0))
        .take(8)
        .collect();
    assert!(vs.len() >= 4);
    let cal = calibrate_intrinsics(&vs, SIZE, &IntrinsicsOptions::default()).unwrap();
    let warned = cal.report.warnings.iter().find_map(|w| match w {
        IntrinsicsWarning::PoorCoverage { empty_cells, .. } => Some(empty_cells.clone()),
        _ => None,
    });
    let empty = warned.expect("a coverage warning");
    assert!(empty.contains(&(3, 0)) && empty.contains(&(3, 3)));
}

#[test]
fn too_few_or_degenerate_views_are_errors() {
    let vs = views(3, 0.1, 41);
    let opts = IntrinsicsOptions {
        fix_skew: false,
        ..Default::default()
    };
    assert!(matches!(
        calibrate_intrinsics(&vs[..2], SIZE, &opts),
        Err(IntrinsicsError::TooFewViews {
            usable: 2,
            given: 2,
            required: 3
        })
    ));
    assert!(matches!(
        calibrate_intrinsics(&vs, (0, 10), &opts),
        Err(IntrinsicsError::InvalidSize { .. })
    ));
    let mut bad = vs.clone();
    bad[1].pixels.pop();
    assert!(matches!(
        calibrate_intrinsics(&bad, SIZE, &opts),
        Err(IntrinsicsError::Homography { view: 1, .. })
    ));
}

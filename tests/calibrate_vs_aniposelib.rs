//! Ocellus's wand calibration against aniposelib's bundle adjustment on the same data:
//! the synthetic 4-camera rig of `ocellus_testkit::wand` (500 samples,
//! 0.2 px noise, occlusions), the same labelled 2-D points and the same starting
//! cameras (Ocellus's spanning-tree chain). Both results are aligned to the truth by a
//! similarity on the camera centres (aniposelib has no metric scale), then compared.
//! Prints both errors and run times. Asserts the like-for-like comparison: Ocellus's
//! bundle adjustment alone (same start, same labelled points, no wand-length term) matches
//! or beats aniposelib's, to 1 µm and 1e-4° (the data are seeded, so the figures are the
//! same every run: 0.339 mm / 0.0077° against 0.356 mm / 0.0087° when this was written).
//! Speed is reported, not asserted.
//!
//! Needs aniposelib (tests/python/requirements.txt); skips without it unless
//! `OCELLUS_REQUIRE_PYTHON_PEERS=1`.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::fmt::Write as _;
use std::time::Instant;

use nalgebra::{Point3, Rotation3};
use ocellus_testkit::wand;
use ocellus_triangulate::calibrate::bundle::{BundleOptions, bundle_adjust};
use ocellus_triangulate::calibrate::wand::{WandOptions, calibrate_wand};
use ocellus_triangulate::calibration_file::Calibration;
use ocellus_triangulate::camera::CameraModel;
use ocellus_triangulate::dlt::{DltOptions, PixelObservation, triangulate_pixels};
use ocellus_triangulate::registration::umeyama;

/// "Matches": equal to within rounding (1 µm, 1e-4°).
const SLACK_CENTRE_M: f64 = 1e-6;
const SLACK_ROTATION_DEG: f64 = 1e-4;

/// (max centre error m, max rotation error °) after a similarity alignment to the truth.
fn aligned_errors(est: &[CameraModel], truth: &[CameraModel]) -> (f64, f64) {
    let src: Vec<Point3<f64>> = est.iter().map(|c| c.centre_world()).collect();
    let dst: Vec<Point3<f64>> = truth.iter().map(|c| c.centre_world()).collect();
    let sim = umeyama(&src, &dst, true).unwrap();
    let mut worst = (0.0f64, 0.0f64);
    for (e, t) in est.iter().zip(truth) {
        let dc = (sim.transform(&e.centre_world()) - t.centre_world()).norm();
        // x_cam = R_e x_est = R_e R_aᵀ (x_true − t)/s: the aligned rotation is R_e R_aᵀ.
        let r: Rotation3<f64> = *e.pose().rotation() * sim.r_dst_src.inverse();
        let dr = (r * t.pose().rotation().inverse()).angle().to_degrees();
        worst = (worst.0.max(dc), worst.1.max(dr));
    }
    worst
}

#[test]
#[cfg_attr(
    not(python_peers),
    ignore = "needs the Python peers: pip install -r tests/python/requirements.txt"
)]
fn wand_bundle_adjustment_matches_or_beats_aniposelib() {
    let Some(python) = common::python_peer("calibrate_vs_aniposelib", &["aniposelib", "toml"])
    else {
        return;
    };
    let s = wand::scene(500, 0.2, 0.1, 0x5EED_0001);
    let t0 = Instant::now();
    let ours = calibrate_wand(&s.cameras, &s.samples, &WandOptions::new(s.wand_length)).unwrap();
    let ours_total = t0.elapsed();

    // Ours, bundle adjustment alone from the same start aniposelib gets.
    let start = &ours.initial_cameras;
    let n_points = ours.points.len();
    let mut per_point: Vec<Vec<PixelObservation<'_>>> = vec![Vec::new(); n_points];
    for o in &ours.observations {
        per_point[o.point].push(PixelObservation {
            camera: &start[o.camera],
            pixel: o.pixel,
            weight: 1.0,
        });
    }
    let p0: Vec<Point3<f64>> = per_point
        .iter()
        .map(|v| {
            triangulate_pixels(v, &DltOptions::default())
                .unwrap()
                .unwrap()
                .point
        })
        .collect();
    let t1 = Instant::now();
    let ba = bundle_adjust(
        start,
        &p0,
        &ours.observations,
        &ours.lengths,
        &BundleOptions::default(),
    )
    .unwrap();
    let ours_ba = t1.elapsed();

    let dir = tempfile::tempdir().unwrap();
    let calib_in = dir.path().join("initial.toml");
    let obs_csv = dir.path().join("observations.csv");
    Calibration {
        cameras: start.clone(),
        metadata: toml::Table::new(),
    }
    .save(&calib_in)
    .unwrap();
    let mut text = String::from("camera,point,u,v\n");
    for o in &ours.observations {
        writeln!(
            text,
            "{},{},{:?},{:?}",
            o.camera, o.point, o.pixel.x, o.pixel.y
        )
        .unwrap();
    }
    std::fs::write(&obs_csv, text).unwrap();

    let truth = &s.cameras;
    let e_ours = aligned_errors(&ours.cameras, truth);
    let e_ba = aligned_errors(&ba.cameras, truth);
    let e_start = aligned_errors(start, truth);
    eprintln!(
        "start (spanning-tree chain): centre {:.3} mm, rotation {:.4}°",
        e_start.0 * 1e3,
        e_start.1
    );
    eprintln!(
        "ocellus calibrate_wand: centre {:.3} mm, rotation {:.4}°, {:.1} ms total; bundle \
         adjustment alone {:.1} ms ({} iterations; centre {:.3} mm, rotation {:.4}°), wand RMS \
         error {:.4} mm",
        e_ours.0 * 1e3,
        e_ours.1,
        ours_total.as_secs_f64() * 1e3,
        ours_ba.as_secs_f64() * 1e3,
        ba.iterations,
        e_ba.0 * 1e3,
        e_ba.1,
        ours.report.wand_length_rms_error.unwrap() * 1e3,
    );
    for method in ["iter", "plain"] {
        let calib_out = dir.path().join(format!("anipose_{method}.toml"));
        let out = python.run(
            "anipose_bundle.py",
            &[
                calib_in.as_os_str(),
                obs_csv.as_os_str(),
                calib_out.as_os_str(),
                std::ffi::OsStr::new(method),
            ],
        );
        let seconds: f64 = out
            .split_whitespace()
            .find_map(|w| w.strip_prefix("seconds="))
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no seconds= in {out:?}"));
        let theirs = Calibration::load(&calib_out).unwrap();
        let mut cams = Vec::new();
        for c in start {
            cams.push(theirs.camera(c.name()).unwrap().1.clone());
        }
        let e_theirs = aligned_errors(&cams, truth);
        eprintln!(
            "aniposelib {method}: centre {:.3} mm, rotation {:.4}°, bundle adjustment {:.1} ms \
             ({:.1}× ours)",
            e_theirs.0 * 1e3,
            e_theirs.1,
            seconds * 1e3,
            seconds / ours_ba.as_secs_f64()
        );
        assert!(
            e_ba.0 <= e_theirs.0 + SLACK_CENTRE_M,
            "bundle adjustment centre error {} vs aniposelib {method} {}",
            e_ba.0,
            e_theirs.0
        );
        assert!(
            e_ba.1 <= e_theirs.1 + SLACK_ROTATION_DEG,
            "bundle adjustment rotation error {} vs aniposelib {method} {}",
            e_ba.1,
            e_theirs.1
        );
    }
}

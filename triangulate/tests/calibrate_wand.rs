//! Wand extrinsic calibration on synthetic rigs with known truth, and its errors on bad
//! input.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use ocellus_testkit::wand::{in_camera0_frame, pose_errors, scene};
use ocellus_triangulate::calibrate::wand::{WandError, WandOptions, calibrate_wand};

/// The acceptance: 4 cameras, 500 samples, 0.2 px noise, occlusions → centres
/// within 2 mm, rotations within 0.05°, wand length RMS error ≤ 0.2 mm.
#[test]
fn four_camera_rig_meets_the_acceptance_figures() {
    let s = scene(500, 0.2, 0.1, 0x5EED_0001);
    let t0 = std::time::Instant::now();
    let cal = calibrate_wand(&s.cameras, &s.samples, &WandOptions::new(s.wand_length)).unwrap();
    let elapsed = t0.elapsed();
    let truth = in_camera0_frame(&s.cameras);
    let errors = pose_errors(&cal.cameras, &truth);
    let r = &cal.report;
    eprintln!(
        "wand calibration: {elapsed:.2?}, {} iterations, {} of {} samples, rejected {}, \
         per-camera RMS {:?} px, wand length RMS error {:.4} mm, mean {:.5} m",
        r.iterations,
        r.samples_used,
        r.samples_total,
        r.rejected_observations,
        r.per_camera_rms_px,
        r.wand_length_rms_error.unwrap() * 1e3,
        r.wand_length_mean.unwrap(),
    );
    for (i, (dc, dr)) in errors.iter().enumerate() {
        eprintln!(
            "  cam{i}: centre error {:.3} mm, rotation error {:.4}°",
            dc * 1e3,
            dr
        );
        assert!(*dc < 2e-3, "cam{i} centre error {dc} m");
        assert!(*dr < 0.05, "cam{i} rotation error {dr}°");
    }
    assert!(r.wand_length_rms_error.unwrap() <= 2e-4);
    for rms in &r.per_camera_rms_px {
        assert!(rms.unwrap() < 0.4, "per-camera RMS {rms:?}");
    }
    assert!(r.pairs.iter().filter(|p| p.in_tree).count() == 3);
}

#[test]
fn calibration_is_deterministic() {
    let s = scene(120, 0.2, 0.1, 7);
    let opts = WandOptions::new(s.wand_length);
    let a = calibrate_wand(&s.cameras, &s.samples, &opts).unwrap();
    let b = calibrate_wand(&s.cameras, &s.samples, &opts).unwrap();
    assert_eq!(a, b);
}

#[test]
fn a_camera_that_never_sees_the_wand_is_named() {
    let mut s = scene(100, 0.2, 0.0, 3);
    for sample in &mut s.samples {
        sample.per_camera[2].clear();
    }
    let err = calibrate_wand(&s.cameras, &s.samples, &WandOptions::new(s.wand_length)).unwrap_err();
    match &err {
        WandError::TooFewSamples {
            cameras, counts, ..
        } => {
            assert_eq!(cameras, &vec!["cam2".to_owned()]);
            assert_eq!(counts, &vec![0]);
        }
        other => panic!("unexpected {other:?}"),
    }
    assert!(err.to_string().contains("cam2"));
}

#[test]
fn a_disconnected_pair_graph_lists_the_groups() {
    let mut s = scene(200, 0.2, 0.0, 4);
    // Cameras {0, 1} see the first half, {2, 3} the second half: no common samples.
    for (i, sample) in s.samples.iter_mut().enumerate() {
        let hide: &[usize] = if i < 100 { &[2, 3] } else { &[0, 1] };
        for &c in hide {
            sample.per_camera[c].clear();
        }
    }
    let err = calibrate_wand(&s.cameras, &s.samples, &WandOptions::new(s.wand_length)).unwrap_err();
    match &err {
        WandError::DisconnectedPairGraph { components, .. } => {
            assert_eq!(
                components,
                &vec![
                    vec!["cam0".to_owned(), "cam1".to_owned()],
                    vec!["cam2".to_owned(), "cam3".to_owned()]
                ]
            );
        }
        other => panic!("unexpected {other:?}"),
    }
    eprintln!("{err}");
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let s = scene(50, 0.2, 0.0, 5);
    assert!(matches!(
        calibrate_wand(&s.cameras, &s.samples, &WandOptions::new(f64::NAN)),
        Err(WandError::InvalidOption {
            field: "wand_length",
            ..
        })
    ));
    assert!(matches!(
        calibrate_wand(&s.cameras[..1], &[], &WandOptions::new(0.5)),
        Err(WandError::TooFewCameras { cameras: 1 })
    ));
    assert!(matches!(
        calibrate_wand(&s.cameras[..3], &s.samples, &WandOptions::new(0.5)),
        Err(WandError::CameraCountMismatch {
            sample: 0,
            got: 4,
            expected: 3
        })
    ));
    assert!(matches!(
        calibrate_wand(&s.cameras, &s.samples[..5], &WandOptions::new(0.5)),
        Err(WandError::TooFewSamples { .. })
    ));
    // NaN pixels and crowded cameras are skipped, not fatal.
    let mut noisy = s.samples.clone();
    noisy[0].per_camera[0][0].x = f64::NAN;
    noisy[1].per_camera[1].extend([nalgebra::Point2::new(1.0, 2.0); 3]);
    let cal = calibrate_wand(&s.cameras, &noisy, &WandOptions::new(s.wand_length)).unwrap();
    assert!(cal.report.skipped_observations >= 4);
}

#[test]
fn the_report_round_trips_through_the_calibration_file() {
    use ocellus_triangulate::calibrate::report::insert_wand;
    use ocellus_triangulate::calibration_file::Calibration;
    let s = scene(80, 0.2, 0.0, 9);
    let cal = calibrate_wand(&s.cameras, &s.samples, &WandOptions::new(s.wand_length)).unwrap();
    let mut file = Calibration {
        cameras: cal.cameras.clone(),
        metadata: toml::Table::new(),
    };
    insert_wand(&mut file.metadata, &cal.report);
    let text = file.to_toml_string().unwrap();
    let back = Calibration::from_toml_str(&text, "t").unwrap();
    let wand = back.metadata["wand"].as_table().unwrap();
    let rms = wand["per_camera_rms_px"]["cam1"].as_float().unwrap();
    assert_eq!(rms, cal.report.per_camera_rms_px[1].unwrap());
    assert_eq!(wand["pairs"].as_array().unwrap().len(), 6);
    assert!(wand["wand_length_rms_error"].as_float().unwrap() < 1e-3);
}

/// Two random points per frame are not a wand: their distance varies from sample to
/// sample. The calibration refuses them (it used to report "wand length RMS error
/// 0.000071" with baselines 1.76× too long, the gates having rejected 47 % silently).
#[test]
fn two_random_points_per_frame_are_refused() {
    let s = ocellus_testkit::wand::random_pairs_scene(400, 0.2, 0xDEC0_0001);
    let result = calibrate_wand(&s.cameras, &s.samples, &WandOptions::new(s.wand_length));
    match &result {
        Ok(cal) => panic!("random points calibrated: {:?}", cal.report),
        Err(e) => eprintln!("{e}"),
    }
}

/// The gates' rejections are counted against what was labelled, and a result that keeps
/// less than `1 − max_rejected_share` of it is refused instead of reported as a fit.
#[test]
fn the_rejected_share_is_reported_and_bounded() {
    let mut s = scene(300, 0.2, 0.0, 0x0BAD_5EED);
    // Every fifth sample, camera 3's detections are 30 px off: gross outliers.
    for sample in s.samples.iter_mut().step_by(5) {
        for px in &mut sample.per_camera[3] {
            px.x += 30.0;
        }
    }
    let cal = calibrate_wand(&s.cameras, &s.samples, &WandOptions::new(s.wand_length)).unwrap();
    let r = &cal.report;
    let share = r.rejected_observations as f64 / r.labelled_observations as f64;
    eprintln!(
        "rejected {} of {} ({:.1} %)",
        r.rejected_observations,
        r.labelled_observations,
        100.0 * share
    );
    // 60 samples × up to 2 markers of one camera, out of ~2400 observations.
    assert!(r.rejected_observations >= 60, "{r:?}");
    assert!((0.02..0.1).contains(&share), "{share}");
    let mut strict = WandOptions::new(s.wand_length);
    strict.max_rejected_share = 0.01;
    let err = calibrate_wand(&s.cameras, &s.samples, &strict).unwrap_err();
    match &err {
        WandError::MostRejected {
            rejected, total, ..
        } => {
            assert_eq!(
                (*rejected, *total),
                (r.rejected_observations, r.labelled_observations)
            );
        }
        other => panic!("unexpected {other:?}"),
    }
    eprintln!("{err}");
}

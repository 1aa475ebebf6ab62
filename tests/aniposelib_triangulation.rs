//! `ocellus triangulate` against aniposelib's `CameraGroup.triangulate` on the same
//! calibration file and observations (one marker per frame, so both see the same
//! correspondence): the two must agree, and ours must be at least as close to the truth.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::collections::HashMap;
use std::fmt::Write as _;
use std::path::Path;
use std::process::Command;

use nalgebra::{Point3, Vector2};
use ocellus_testkit::{Ring, Rng};
use ocellus_triangulate::calibration_file::Calibration;
use ocellus_triangulate::camera::{CameraModel, Intrinsics};
use ocellus_triangulate::distortion::Distortion;

fn rig() -> Vec<CameraModel> {
    let lenses = [
        [-0.21, 0.05, 0.0008, -0.0005, -0.004],
        [-0.12, 0.02, -0.0004, 0.0006, 0.0],
        [0.05, -0.01, 0.0, 0.0, 0.0],
        [-0.28, 0.09, 0.001, 0.001, -0.01],
    ];
    let k = |i: usize| Intrinsics::new(900.0 + 20.0 * i as f64, 905.0, 641.0, 358.0, 0.0).unwrap();
    Ring::new(3.0, 2.2, Point3::new(0.0, 0.0, 0.9))
        .phase(0.3)
        .size((1280, 720))
        .cameras_with(4, |i| (k(i), Distortion::from_opencv(lenses[i])))
}

fn read_xyz(path: &Path, frame_col: usize, x_col: usize) -> HashMap<u64, Point3<f64>> {
    let mut r = csv::Reader::from_path(path).unwrap();
    r.records()
        .map(|rec| {
            let rec = rec.unwrap();
            let f = |k: usize| rec[k].parse::<f64>().unwrap();
            (
                rec[frame_col].parse().unwrap(),
                Point3::new(f(x_col), f(x_col + 1), f(x_col + 2)),
            )
        })
        .collect()
}

struct Comparison {
    frames: usize,
    median_um: f64,
    max_um: f64,
    rms_ours_mm: f64,
    rms_theirs_mm: f64,
}

fn compare(python: &common::PythonPeer, noise_px: f64) -> Comparison {
    let dir = tempfile::tempdir().unwrap();
    let cams = rig();
    let calib = dir.path().join("calibration.toml");
    Calibration {
        cameras: cams.clone(),
        metadata: Default::default(),
    }
    .save(&calib)
    .unwrap();

    // One marker wandering the whole volume (so points reach the image corners, where
    // undistortion matters), 0.3 px noise, one camera occluded in every fifth frame.
    let mut rng = Rng::lcg(0x9E3779B97F4A7C15);
    let frames = 300;
    let truth: Vec<Point3<f64>> = (0..frames)
        .map(|f| {
            let t = f as f64 * 0.05;
            Point3::new(
                0.9 * (1.3 * t).sin(),
                0.9 * (0.7 * t).cos(),
                0.9 + 0.6 * (0.45 * t).sin(),
            )
        })
        .collect();
    let mut obs = String::from("frame,camera,x,y\n");
    for (f, p) in truth.iter().enumerate() {
        for (c, cam) in cams.iter().enumerate() {
            if f % 5 == 0 && c == f / 5 % 4 {
                continue;
            }
            let px = cam.project(p).unwrap();
            if !cam.in_image(px) {
                continue;
            }
            let px = px + Vector2::new(rng.gauss(), rng.gauss()) * noise_px;
            writeln!(obs, "{f},{},{:?},{:?}", cam.name(), px.x, px.y).unwrap();
        }
    }
    let obs_path = dir.path().join("obs.csv");
    std::fs::write(&obs_path, obs).unwrap();

    let ours_path = dir.path().join("ours.csv");
    let out = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .arg("triangulate")
        .arg("--calibration")
        .arg(&calib)
        .arg("--points")
        .arg(&obs_path)
        .arg("--out")
        .arg(&ours_path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let theirs_path = dir.path().join("theirs.csv");
    python.run(
        "anipose_triangulate.py",
        &[
            calib.as_os_str(),
            obs_path.as_os_str(),
            theirs_path.as_os_str(),
        ],
    );

    let ours = read_xyz(&ours_path, 0, 2);
    let theirs = read_xyz(&theirs_path, 0, 1);
    assert!(
        ours.len() >= frames * 95 / 100,
        "we triangulated {} of {frames}",
        ours.len()
    );
    let mut diffs = Vec::new();
    let (mut sq_ours, mut sq_theirs) = (0.0, 0.0);
    for (f, p) in &ours {
        let q = theirs
            .get(f)
            .unwrap_or_else(|| panic!("aniposelib has no frame {f}"));
        diffs.push((p - q).norm());
        sq_ours += (p - truth[*f as usize]).norm_squared();
        sq_theirs += (q - truth[*f as usize]).norm_squared();
    }
    diffs.sort_by(f64::total_cmp);
    let n = diffs.len() as f64;
    let median_um = diffs[diffs.len() / 2] * 1e6;
    let max_um = diffs[diffs.len() - 1] * 1e6;
    let rms_ours_mm = (sq_ours / n).sqrt() * 1e3;
    let rms_theirs_mm = (sq_theirs / n).sqrt() * 1e3;
    eprintln!(
        "noise {noise_px} px, ocellus vs aniposelib over {} frames: median |Δ| {median_um:.3} µm, \
         max {max_um:.3} µm; RMS error vs truth: ocellus {rms_ours_mm:.4} mm, aniposelib \
         {rms_theirs_mm:.4} mm",
        diffs.len()
    );
    Comparison {
        frames: diffs.len(),
        median_um,
        max_um,
        rms_ours_mm,
        rms_theirs_mm,
    }
}

#[test]
#[cfg_attr(
    not(python_peers),
    ignore = "needs the Python peers: pip install -r tests/python/requirements.txt"
)]
fn agrees_with_aniposelib_and_is_at_least_as_accurate() {
    let Some(python) = common::python_peer(
        "agrees_with_aniposelib_and_is_at_least_as_accurate",
        &["aniposelib", "numpy"],
    ) else {
        return;
    };
    // Exact observations: same calibration reading, same lens model, same answer (up to
    // OpenCV's iterative undistortion, which stops after a few iterations).
    let exact = compare(&python, 0.0);
    assert!(exact.frames >= 285);
    assert!(
        exact.median_um < 1.0,
        "median difference {} µm",
        exact.median_um
    );
    assert!(exact.max_um < 20.0, "max difference {} µm", exact.max_um);
    assert!(
        exact.rms_ours_mm < 1e-6,
        "ours off exact data by {} mm",
        exact.rms_ours_mm
    );
    // Noisy observations: the estimators differ (ours divides out each view's depth), by
    // well under the noise, and ours must not be the less accurate one.
    let noisy = compare(&python, 0.3);
    assert!(
        noisy.median_um < 0.5 * noisy.rms_ours_mm * 1e3,
        "{}",
        noisy.median_um
    );
    assert!(
        noisy.rms_ours_mm <= noisy.rms_theirs_mm * 1.01,
        "ocellus {} mm is less accurate than aniposelib {} mm",
        noisy.rms_ours_mm,
        noisy.rms_theirs_mm
    );
}

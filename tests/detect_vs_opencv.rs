//! `ocellus detect` against OpenCV (`threshold` + `connectedComponentsWithStats` +
//! intensity-weighted centroids from `moments`, `tests/python/detect_opencv.py`) on a frame
//! rendered by the synthetic camera: markers of several sizes at sub-pixel positions, sensor
//! noise, the background texture and distractor blobs. Both must find the same blobs with
//! the same areas and the same centroids to 1e-6 px.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::process::Command;

use nalgebra::{Point3, Vector3};
use ocellus_capture::synthetic::{Colour, Marker, RenderSettings, SyntheticRenderer};
use ocellus_triangulate::camera::{CameraModel, Intrinsics, Pose};
use ocellus_triangulate::distortion::Distortion;

fn read_csv(path: &std::path::Path) -> Vec<(f64, f64, u32)> {
    let mut r = csv::Reader::from_path(path).unwrap();
    assert_eq!(r.headers().unwrap(), vec!["x", "y", "area"]);
    r.records()
        .map(|rec| {
            let rec = rec.unwrap();
            (
                rec[0].parse().unwrap(),
                rec[1].parse().unwrap(),
                rec[2].parse().unwrap(),
            )
        })
        .collect()
}

#[test]
#[cfg_attr(
    not(python_peers),
    ignore = "needs the Python peers: pip install -r tests/python/requirements.txt"
)]
fn detect_cli_matches_opencv_on_a_rendered_frame() {
    let Some(python) = common::python_peer("detect_vs_opencv", &["cv2", "numpy"]) else {
        return;
    };
    let camera = CameraModel::new(
        "cam_a",
        (640, 480),
        Intrinsics::new(800.0, 800.0, 319.5, 239.5, 0.0).unwrap(),
        Distortion::from_opencv([-0.05, 0.01, 0.0, 0.0, 0.0]),
        Pose::from_rodrigues(Vector3::new(0.02, -0.03, 0.01), Vector3::new(0.0, 0.0, 0.0)).unwrap(),
    )
    .unwrap();
    let settings = RenderSettings {
        seed: 7,
        noise_sigma: 2.0,
        ..RenderSettings::default()
    };
    let mut renderer = SyntheticRenderer::new(camera, settings).unwrap();
    let markers: Vec<Marker> = (0..12)
        .map(|i| {
            let f = f64::from(i);
            Marker {
                position_world_m: Point3::new(
                    -0.6 + 0.11 * f + 0.0137 * f * f % 0.05,
                    -0.4 + 0.071 * f,
                    2.0 + 0.1 * (f % 4.0),
                ),
                radius_m: 0.004 + 0.001 * (f % 5.0),
                colour: Colour::WHITE,
            }
        })
        .collect();
    let mut frame = renderer.new_frame().unwrap();
    let mut truth = Vec::new();
    renderer
        .render_markers(&markers, 1_000_000, &mut frame, &mut truth)
        .unwrap();

    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("frame.png");
    image::GrayImage::from_raw(640, 480, frame.data().to_vec())
        .unwrap()
        .save(&png)
        .unwrap();
    let ours = dir.path().join("ours.csv");
    let theirs = dir.path().join("opencv.csv");
    let out = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args(["detect", "--image"])
        .arg(&png)
        .args([
            "--threshold",
            "100",
            "--min-area",
            "4",
            "--min-roundness",
            "0",
            "--out",
        ])
        .arg(&ours)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    python.run(
        "detect_opencv.py",
        &[
            png.as_os_str(),
            "100".as_ref(),
            "4".as_ref(),
            "20000".as_ref(),
            theirs.as_os_str(),
        ],
    );
    let ours = read_csv(&ours);
    let theirs = read_csv(&theirs);
    // The markers are all in view, plus whatever distractors pass the threshold.
    assert!(ours.len() >= 12, "{ours:?}");
    assert_eq!(ours.len(), theirs.len(), "ours {ours:?}\nopencv {theirs:?}");
    for (a, b) in ours.iter().zip(&theirs) {
        assert_eq!(a.2, b.2, "area: ours {a:?} opencv {b:?}");
        assert!(
            (a.0 - b.0).abs() < 1e-6 && (a.1 - b.1).abs() < 1e-6,
            "centroid: ours {a:?} opencv {b:?}"
        );
    }
}

//! Ocellus's `calibration.toml` against aniposelib, the library that defines the layout:
//! a rig written by Ocellus loads in aniposelib, projects there like here (≤ 1e-6 px),
//! and aniposelib's own dump of it loads back here with the same parameters.
//!
//! Needs the Python peers of `tests/python/requirements.txt`; skips without them unless
//! `OCELLUS_REQUIRE_PYTHON_PEERS=1`.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::fmt::Write as _;

use nalgebra::Point3;
use ocellus_testkit::rig::look_at;
use ocellus_triangulate::calibration_file::Calibration;
use ocellus_triangulate::camera::{CameraModel, Intrinsics};
use ocellus_triangulate::distortion::Distortion;

/// More than ten cameras: aniposelib loads sections in lexicographic order (`cam_10`
/// before `cam_2`), so its camera order differs from ours and cameras match by name.
const CAMERAS: usize = 11;

/// Agreement required between aniposelib's projections (`cv2.projectPoints`) and ours.
const PROJECTION_TOLERANCE_PX: f64 = 1e-6;

/// Cameras on a ring of radius 3 m at varying heights, all looking at the origin, with
/// different intrinsics and lenses.
fn rig() -> Calibration {
    let cameras = (0..CAMERAS)
        .map(|i| {
            let f = i as f64;
            let angle = std::f64::consts::TAU * f / CAMERAS as f64;
            let centre = Point3::new(3.0 * angle.cos(), 3.0 * angle.sin(), 0.4 + 0.1 * f);
            look_at(
                &format!("cam-{}", (b'a' + i as u8) as char),
                (1280 + 16 * i as u32, 720),
                Intrinsics::new(
                    900.0 + 13.7 * f,
                    901.3 + 11.1 * f,
                    639.5 + f / 3.0,
                    359.5 - f / 7.0,
                    0.0, // OpenCV's projectPoints ignores skew.
                )
                .unwrap(),
                Distortion::from_opencv([
                    -0.21 + 0.01 * f,
                    0.05 - 0.002 * f,
                    1e-3 / (f + 1.0),
                    -7e-4 + 1e-4 * f,
                    1e-7 * f,
                ]),
                centre,
                Point3::origin(),
            )
        })
        .collect();
    let metadata = toml::toml! {
        adjusted = false
        error = 0.2512345678901234
        unit = "m"
        [board]
        rows = 5
        square_m = 0.025
    };
    Calibration { cameras, metadata }
}

/// Points in a 0.8 m cube around the origin, in front of every camera.
fn points() -> Vec<Point3<f64>> {
    let steps = [-0.4, -0.1371, 0.05, 0.4];
    let mut out = Vec::new();
    for &x in &steps {
        for &y in &steps {
            for &z in &steps {
                out.push(Point3::new(x, y * 0.9, z + 0.013));
            }
        }
    }
    out
}

/// Everything a calibration file stores about a camera, as plain numbers.
#[derive(Debug, PartialEq)]
struct Parameters {
    name: String,
    size: (u32, u32),
    k: [f64; 9],
    distortion: [f64; 5],
    rotation: [f64; 3],
    translation: [f64; 3],
}

fn parameters(c: &CameraModel) -> Parameters {
    let k = c.intrinsics().matrix();
    let (r, t) = (c.pose().rodrigues(), c.pose().translation());
    Parameters {
        name: c.name().to_owned(),
        size: c.size(),
        k: std::array::from_fn(|i| k[(i / 3, i % 3)]),
        distortion: c.distortion().to_opencv(),
        rotation: [r.x, r.y, r.z],
        translation: [t.x, t.y, t.z],
    }
}

#[test]
#[cfg_attr(
    not(python_peers),
    ignore = "needs the Python peers: pip install -r tests/python/requirements.txt"
)]
fn aniposelib_loads_projects_and_rewrites_an_ocellus_calibration() {
    let Some(python) = common::python_peer(
        "aniposelib_loads_projects_and_rewrites_an_ocellus_calibration",
        &["aniposelib.cameras"],
    ) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let ours_path = dir.path().join("calibration.toml");
    let points_path = dir.path().join("points.csv");
    let projections_path = dir.path().join("projections.csv");
    let theirs_path = dir.path().join("aniposelib_dump.toml");

    rig().save(&ours_path).unwrap();
    // Project with what the file holds, as aniposelib sees it.
    let ours = Calibration::load(&ours_path).unwrap();
    let points = points();
    let mut csv_text = String::new();
    for p in &points {
        writeln!(csv_text, "{:?},{:?},{:?}", p.x, p.y, p.z).unwrap();
    }
    std::fs::write(&points_path, csv_text).unwrap();

    python.run(
        "calib_roundtrip.py",
        &[
            ours_path.as_os_str(),
            points_path.as_os_str(),
            projections_path.as_os_str(),
            theirs_path.as_os_str(),
        ],
    );

    // Projections.
    let mut reader = csv::Reader::from_path(&projections_path).unwrap();
    let mut rows = 0;
    let mut worst_px: f64 = 0.0;
    for record in reader.records() {
        let record = record.unwrap();
        let (_, camera) = ours
            .camera(&record[0])
            .unwrap_or_else(|| panic!("aniposelib names an unknown camera {:?}", &record[0]));
        let point = &points[record[1].parse::<usize>().unwrap()];
        let theirs = nalgebra::Point2::new(
            record[2].parse::<f64>().unwrap(),
            record[3].parse::<f64>().unwrap(),
        );
        let mine = camera.project(point).unwrap();
        let error_px = (mine - theirs).norm();
        assert!(
            error_px <= PROJECTION_TOLERANCE_PX,
            "{}: point {point} projects to {mine} here, {theirs} in aniposelib ({error_px:.3e} px)",
            camera.name()
        );
        worst_px = worst_px.max(error_px);
        rows += 1;
    }
    assert_eq!(rows, CAMERAS * points.len());
    eprintln!("worst projection difference to aniposelib: {worst_px:.3e} px");

    // aniposelib's dump of our file loads here with exactly the same parameters.
    let theirs = Calibration::load(&theirs_path).unwrap();
    assert_eq!(theirs.cameras.len(), ours.cameras.len());
    for camera in &ours.cameras {
        let (_, back) = theirs
            .camera(camera.name())
            .unwrap_or_else(|| panic!("{} missing from aniposelib's dump", camera.name()));
        assert_eq!(parameters(back), parameters(camera));
    }
    assert_eq!(theirs.metadata, ours.metadata);
}

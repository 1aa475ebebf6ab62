//! `ocellus calibrate intrinsics --target chessboard` on real photos, against OpenCV.
//!
//! The set is OpenCV's own stereo sample (`tests/data/opencv-stereo-chessboard`: two
//! webcams, 13 views each, 640×480 JPEG, a 9×6-inner-corner board held by hand in an
//! office — clutter, uneven light, steep tilts, the board near the image edge). Ocellus
//! must find the board wherever OpenCV does and agree with OpenCV's `calibrateCamera`:
//! `fx, fy` within 0.5 %, the principal point within 1 % of the image size, an RMS
//! reprojection error at most 1.1× OpenCV's (issue #15).
//!
//! The reference (`tests/python/calibrate_opencv.py`) is OpenCV's tutorial pipeline:
//! `findChessboardCorners` + `cornerSubPix` + `calibrateCameraExtended`. Its sub-pixel
//! half window is 5 (an 11×11 window). OpenCV's stereo sample passes 11 (23×23), which on
//! these images' 25–50 px squares reaches the neighbouring corners and pulls some corners
//! by up to 5 px (OpenCV's own per-view RMS 1.2 px on `left02.jpg`, overall 0.41 px vs
//! 0.20 px with 5), so that figure measures OpenCV's window, not the camera; both are in
//! issue #15's closing note. With the peer missing the OpenCV half is skipped (CI sets
//! `OCELLUS_REQUIRE_PYTHON_PEERS=1`); the checks against OpenCV's recorded figures run
//! everywhere.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use ocellus_triangulate::calibration_file::Calibration;

const SET: &str = "tests/data/opencv-stereo-chessboard";

/// OpenCV 5.1's figures on this set (`calibrate_opencv.py`, half window 5): found,
/// fx, fy, cx, cy, RMS px. Deterministic (same images, same code).
const OPENCV_LEFT: (usize, f64, f64, f64, f64, f64) = (13, 532.83, 532.94, 342.49, 233.86, 0.196);
const OPENCV_RIGHT: (usize, f64, f64, f64, f64, f64) = (13, 537.45, 536.97, 327.59, 248.88, 0.207);

struct Ours {
    found: usize,
    images: usize,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    rms: f64,
    corners: serde_json::Value,
    corners_file: PathBuf,
    seconds: f64,
}

/// Copies one camera's views into `dir` and calibrates them.
fn calibrate(camera: &str, dir: &Path) -> Ours {
    let images = dir.join(camera);
    std::fs::create_dir_all(&images).unwrap();
    let set = Path::new(env!("CARGO_MANIFEST_DIR")).join(SET);
    let mut n = 0;
    for entry in std::fs::read_dir(&set).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if name.starts_with(camera) && name.ends_with(".jpg") {
            std::fs::copy(&path, images.join(&name)).unwrap();
            n += 1;
        }
    }
    assert_eq!(n, 13, "{camera}: the vendored set has 13 views per camera");
    let out = dir.join(format!("{camera}.toml"));
    let corners_file = dir.join(format!("{camera}-corners.json"));
    let t = std::time::Instant::now();
    let o = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args(["calibrate", "intrinsics", "--target", "chessboard"])
        .args([
            "--rows",
            "6",
            "--cols",
            "9",
            "--spacing",
            "25",
            "--camera",
            camera,
        ])
        .arg("--images")
        .arg(&images)
        .arg("--out")
        .arg(&out)
        .arg("--corners-out")
        .arg(&corners_file)
        .output()
        .unwrap();
    let seconds = t.elapsed().as_secs_f64();
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    eprintln!("{stdout}{}", String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success(), "{camera}: calibration failed");
    let found = stdout
        .lines()
        .find_map(|l| l.split_once(": found in ").map(|x| x.1.to_owned()))
        .and_then(|s| s.split_whitespace().next()?.parse().ok())
        .unwrap_or_else(|| panic!("no `found in` line:\n{stdout}"));
    let cal = Calibration::load(&out).unwrap();
    let (_, cam) = cal.camera(camera).unwrap();
    let k = cam.intrinsics();
    let rms = cal.metadata["intrinsics"][camera]["rms_px"]
        .as_float()
        .unwrap();
    let corners: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&corners_file).unwrap()).unwrap();
    Ours {
        found,
        images: n,
        fx: k.fx(),
        fy: k.fy(),
        cx: k.cx(),
        cy: k.cy(),
        rms,
        corners,
        corners_file,
        seconds,
    }
}

/// The Issue-#15 agreement: fx, fy within 0.5 %, cx, cy within 1 % of 640×480, RMS at most
/// 1.1× the reference's.
fn assert_agrees(camera: &str, ours: &Ours, fx: f64, fy: f64, cx: f64, cy: f64, rms: f64) {
    let rel = |a: f64, b: f64| (a - b).abs() / b;
    eprintln!(
        "{camera}: ours fx {:.2} fy {:.2} cx {:.2} cy {:.2} RMS {:.3}; OpenCV fx {fx:.2} fy \
         {fy:.2} cx {cx:.2} cy {cy:.2} RMS {rms:.3}",
        ours.fx, ours.fy, ours.cx, ours.cy, ours.rms
    );
    assert!(rel(ours.fx, fx) < 0.005, "{camera}: fx {} vs {fx}", ours.fx);
    assert!(rel(ours.fy, fy) < 0.005, "{camera}: fy {} vs {fy}", ours.fy);
    assert!(
        (ours.cx - cx).abs() < 6.4,
        "{camera}: cx {} vs {cx}",
        ours.cx
    );
    assert!(
        (ours.cy - cy).abs() < 4.8,
        "{camera}: cy {} vs {cy}",
        ours.cy
    );
    assert!(ours.rms <= 1.1 * rms, "{camera}: RMS {} vs {rms}", ours.rms);
}

fn num(v: &serde_json::Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("{key} missing: {v}"))
}

#[test]
fn real_stereo_sample_photos_calibrate_like_opencv() {
    let dir = tempfile::tempdir().unwrap();
    let python = common::python_peer(
        "real_stereo_sample_photos_calibrate_like_opencv",
        &["cv2", "numpy"],
    );
    for (camera, reference) in [("left", OPENCV_LEFT), ("right", OPENCV_RIGHT)] {
        let ours = calibrate(camera, dir.path());
        eprintln!(
            "| {camera} | {} | {} / {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.3} | {:.2} s |",
            ours.images,
            ours.found,
            reference.0,
            ours.fx,
            ours.fy,
            ours.cx,
            ours.cy,
            ours.rms,
            ours.seconds
        );
        assert!(ours.found >= reference.0, "{camera}: found {}", ours.found);
        let (_, fx, fy, cx, cy, rms) = reference;
        assert_agrees(camera, &ours, fx, fy, cx, cy, rms);

        let Some(python) = &python else { continue };
        let cv_out = dir.path().join(format!("{camera}-opencv.json"));
        python.run(
            "calibrate_opencv.py",
            &[
                dir.path().join(camera).as_os_str(),
                "6".as_ref(),
                "9".as_ref(),
                "25".as_ref(),
                "5".as_ref(),
                ours.corners_file.as_os_str(),
                cv_out.as_os_str(),
            ],
        );
        let cv: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&cv_out).unwrap()).unwrap();
        eprintln!(
            "| {camera} (OpenCV) | {} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.3} | {:.2} s |",
            num(&cv, "images"),
            num(&cv, "found"),
            num(&cv, "fx"),
            num(&cv, "fy"),
            num(&cv, "cx"),
            num(&cv, "cy"),
            num(&cv, "rms"),
            num(&cv, "seconds")
        );
        assert!(ours.found as f64 >= num(&cv, "found"), "{camera}: found");
        assert_agrees(
            camera,
            &ours,
            num(&cv, "fx"),
            num(&cv, "fy"),
            num(&cv, "cx"),
            num(&cv, "cy"),
            num(&cv, "rms"),
        );
        // The same points into both optimisers give the same camera: any difference
        // above is the corners'.
        let on_ours = &cv["on_ours"];
        for (key, value) in [
            ("fx", ours.fx),
            ("fy", ours.fy),
            ("cx", ours.cx),
            ("cy", ours.cy),
        ] {
            assert!(
                (num(on_ours, key) - value).abs() < 0.05,
                "{camera}: {key}: ours {value}, OpenCV on our points {}",
                num(on_ours, key)
            );
        }
        assert!(
            (num(on_ours, "rms") - ours.rms).abs() < 1e-3,
            "{camera}: RMS"
        );
        // Corner by corner: the same numbering (the squares' colours fix corner 0 as
        // OpenCV's does) and sub-pixel agreement.
        let mut dists = Vec::new();
        for image in ours.corners["images"].as_array().unwrap() {
            let file = image["file"].as_str().unwrap();
            let (Some(a), Some(b)) = (image["points"].as_array(), cv["corners"][file].as_array())
            else {
                continue;
            };
            assert_eq!(a.len(), b.len(), "{file}");
            for (p, q) in a.iter().zip(b) {
                let d = (num_at(p, 0) - num_at(q, 0)).hypot(num_at(p, 1) - num_at(q, 1));
                assert!(
                    d < 8.0,
                    "{file}: a corner {d:.1} px from OpenCV's: numbering differs"
                );
                dists.push(d);
            }
        }
        dists.sort_by(f64::total_cmp);
        let median = dists[dists.len() / 2];
        let p90 = dists[dists.len() * 9 / 10];
        eprintln!(
            "{camera}: {} corners, ours vs OpenCV median {median:.3} px, p90 {p90:.3} px",
            dists.len()
        );
        // Measured: median 0.040 / 0.043 px, p90 0.076 / 0.088 px (left / right);
        // deterministic, held to about twice that.
        assert!(
            median < 0.08 && p90 < 0.18,
            "{camera}: median {median}, p90 {p90}"
        );
    }
}

fn num_at(v: &serde_json::Value, i: usize) -> f64 {
    v[i].as_f64().unwrap()
}

/// Runs `calibrate intrinsics` on `images` for a `rows × cols` board; returns (success,
/// stderr).
fn try_calibrate(images: &Path, rows: &str, cols: &str, out: &Path) -> (bool, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args(["calibrate", "intrinsics", "--target", "chessboard"])
        .args([
            "--rows",
            rows,
            "--cols",
            cols,
            "--spacing",
            "25",
            "--camera",
            "left",
        ])
        .arg("--images")
        .arg(images)
        .arg("--out")
        .arg(out)
        .arg("--corners-out")
        .arg(out.with_extension("json"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr).into_owned();
    eprintln!("{stderr}");
    (o.status.success(), stderr)
}

/// Bad input on real photos: a clear error naming the cause, and nothing written.
#[test]
fn bad_input_on_real_photos_is_refused_and_writes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let set = Path::new(env!("CARGO_MANIFEST_DIR")).join(SET);
    let make = |name: &str, files: &[&str]| {
        let d = dir.path().join(name);
        std::fs::create_dir_all(&d).unwrap();
        for f in files {
            std::fs::copy(set.join(f), d.join(f)).unwrap();
        }
        d
    };
    let out = dir.path().join("calibration.toml");
    let nothing_written = || {
        assert!(!out.exists(), "{} was written", out.display());
        assert!(
            !out.with_extension("json").exists(),
            "the corners were written"
        );
    };
    let four = ["left01.jpg", "left02.jpg", "left03.jpg", "left04.jpg"];

    // A board definition that does not match the print: 5×9 and 6×8 are inside the 6×9
    // board (a full row or column left over); 7×9 and 6×10 are bigger than it.
    let views = make("four", &four);
    for (rows, cols, says) in [
        ("5", "9", "larger than 5x9"),
        ("6", "8", "larger than 6x8"),
        ("7", "9", "of the board's 63 corners seen"),
        ("6", "10", "of the board's 60 corners seen"),
    ] {
        let (ok, stderr) = try_calibrate(&views, rows, cols, &out);
        assert!(
            !ok && stderr.contains("found in 0 of 4"),
            "{rows}x{cols}: {stderr}"
        );
        assert!(stderr.contains(says), "{rows}x{cols}: {stderr}");
        nothing_written();
    }

    // Two views: too few.
    let two = make("two", &four[..2]);
    let (ok, stderr) = try_calibrate(&two, "6", "9", &out);
    assert!(!ok && stderr.contains("found in 2 of 2") && stderr.contains("at least 3"));
    assert!(stderr.contains("record more views"), "{stderr}");
    nothing_written();

    // No board anywhere: grey noise.
    let none = dir.path().join("none");
    std::fs::create_dir_all(&none).unwrap();
    let mut rng = ocellus_testkit::Rng::xorshift64(7);
    for k in 0..3 {
        let img = image::GrayImage::from_fn(640, 480, |_, _| {
            image::Luma([(128.0 + 40.0 * rng.gauss()).clamp(0.0, 255.0) as u8])
        });
        img.save(none.join(format!("noise{k}.png"))).unwrap();
    }
    let (ok, stderr) = try_calibrate(&none, "6", "9", &out);
    assert!(!ok && stderr.contains("found in 0 of 3"), "{stderr}");
    assert!(
        stderr.contains("noise0.png: "),
        "the first image's reason: {stderr}"
    );
    nothing_written();

    // A rig needs a board whose corner 0 every camera finds alike: not a symmetric one.
    let o = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args([
            "calibrate",
            "rig",
            "--rows",
            "6",
            "--cols",
            "8",
            "--spacing",
            "25",
        ])
        .arg("--camera")
        .arg(format!("left={}", views.display()))
        .arg("--camera")
        .arg(format!("right={}", views.display()))
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        !o.status.success() && stderr.contains("one odd and one even side"),
        "{stderr}"
    );
    assert!(!out.exists());

    // Mixed image sizes: one view at half size.
    let mixed = make("mixed", &four);
    let small = image::open(set.join("left05.jpg")).unwrap().to_luma8();
    image::imageops::resize(&small, 320, 240, image::imageops::FilterType::Triangle)
        .save(mixed.join("left05.png"))
        .unwrap();
    let (ok, stderr) = try_calibrate(&mixed, "6", "9", &out);
    assert!(!ok, "{stderr}");
    assert!(
        stderr.contains("left05.png") && stderr.contains("320x240, expected 640x480"),
        "{stderr}"
    );
    nothing_written();
}

//! ChArUco boards against OpenCV: detection on OpenCV's real tutorial photo
//! (`tests/data/opencv-charuco/choriginal.jpg`, 5×7 squares, `DICT_6X6_250`), the boards
//! `ocellus calibrate board --print` draws read back by OpenCV's own detectors, and a
//! ChArUco intrinsic calibration from views of the printed board.
//!
//! The OpenCV half needs the Python peer (`tests/python/charuco_opencv.py`); CI sets
//! `OCELLUS_REQUIRE_PYTHON_PEERS=1`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::Path;
use std::process::Command;

use nalgebra::Point2;
use ocellus_capture::charuco::{
    CharucoBoard, CharucoSearch, MAX_CHARUCO_HALF_WINDOW, find_charuco,
};
use ocellus_capture::chessboard::{BoardSearch, ChessboardOptions, find_chessboard};
use ocellus_capture::image::{ImageBuf, PixelFormat};
use ocellus_triangulate::calibrate::subpix::SubPixOptions;

fn gray(path: &Path) -> ImageBuf {
    let g = image::open(path).unwrap().to_luma8();
    let (w, h) = g.dimensions();
    ImageBuf::from_vec(g.into_raw(), w, h, PixelFormat::Gray8).unwrap()
}

/// The refinement `calibrate intrinsics --target charuco` uses: OpenCV's per-corner
/// window, at most 10.
fn subpix() -> SubPixOptions {
    SubPixOptions {
        half_window: MAX_CHARUCO_HALF_WINDOW,
        ..ChessboardOptions::default().subpix
    }
}

fn tutorial_board() -> CharucoBoard {
    // OpenCV's tutorial: 5×7 squares of 40 mm, 20 mm markers, DICT_6X6_250.
    CharucoBoard {
        squares_x: 5,
        squares_y: 7,
        square: 0.04,
        marker: 0.02,
        dictionary: "DICT_6X6_250".into(),
    }
}

fn ocellus(args: &[&str]) -> std::process::Output {
    let o = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args(args)
        .output()
        .unwrap();
    eprintln!(
        "ocellus {}\n{}{}",
        args.join(" "),
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

#[test]
fn the_real_tutorial_photo_gives_opencvs_corners() {
    let path =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/opencv-charuco/choriginal.jpg");
    let img = gray(&path);
    let found = match find_charuco(&img.view(), &tutorial_board(), &subpix()).unwrap() {
        CharucoSearch::Found(c) => c,
        CharucoSearch::Missed(why) => panic!("missed: {why}"),
    };
    let ids: Vec<u32> = found.iter().map(|c| c.id).collect();
    eprintln!("ours: {} corners {ids:?}", found.len());
    // OpenCV 5.1 finds all 24 inner corners (4×6) of this photo.
    assert_eq!(ids, (0..24).collect::<Vec<u32>>());
    // Board points by OpenCV's rule: id = r·4 + c at ((c + 1)·s, (r + 1)·s).
    assert_eq!(found[5].board, Point2::new(0.08, 0.08));
    // A wrong dictionary or size finds nothing, with the reason.
    let mut wrong = tutorial_board();
    wrong.dictionary = "DICT_4X4_50".into();
    assert!(matches!(
        find_charuco(&img.view(), &wrong, &subpix()).unwrap(),
        CharucoSearch::Missed(_)
    ));
    wrong.dictionary = "DICT_7X7_9000".into();
    let e = find_charuco(&img.view(), &wrong, &subpix()).unwrap_err();
    assert!(e.to_string().contains("DICT_7X7_9000"), "{e}");

    let Some(python) =
        common::python_peer("the_real_tutorial_photo_gives_opencvs_corners", &["cv2"])
    else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("opencv.json");
    python.run(
        "charuco_opencv.py",
        &[
            "charuco".as_ref(),
            path.as_os_str(),
            "5".as_ref(),
            "7".as_ref(),
            "0.04".as_ref(),
            "0.02".as_ref(),
            "DICT_6X6_250".as_ref(),
            out.as_os_str(),
        ],
    );
    let cv: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    let cv_ids: Vec<u32> = cv["ids"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as u32)
        .collect();
    assert!(
        cv_ids.iter().all(|i| ids.contains(i)),
        "OpenCV {cv_ids:?}, ours {ids:?}"
    );
    let mut d: Vec<f64> = cv_ids
        .iter()
        .zip(cv["corners"].as_array().unwrap())
        .map(|(id, p)| {
            let ours = found.iter().find(|c| c.id == *id).unwrap().pixel;
            (ours.x - p[0].as_f64().unwrap()).hypot(ours.y - p[1].as_f64().unwrap())
        })
        .collect();
    d.sort_by(f64::total_cmp);
    eprintln!(
        "ours vs OpenCV: median {:.4} px, max {:.4} px",
        d[d.len() / 2],
        d[d.len() - 1]
    );
    // The same corners to a few hundredths of a pixel (measured: median 0.010 px, max
    // 0.068 px; with a fixed 5 px window instead of OpenCV's per-corner one, 0.12 and
    // 0.57).
    assert!(d[d.len() / 2] < 0.03 && d[d.len() - 1] < 0.15, "{d:?}");
}

#[test]
fn printed_boards_are_read_back_by_opencv_and_by_ocellus() {
    let dir = tempfile::tempdir().unwrap();
    let charuco = dir.path().join("charuco.png");
    let o = ocellus(&[
        "calibrate",
        "board",
        "--print",
        charuco.to_str().unwrap(),
        "--target",
        "charuco",
        "--rows",
        "7",
        "--cols",
        "5",
        "--spacing",
        "30",
        "--marker-size",
        "22",
        "--dictionary",
        "DICT_4X4_50",
        "--dpi",
        "150",
    ]);
    assert!(o.status.success());
    assert!(String::from_utf8_lossy(&o.stdout).contains("150 x 210 mm"));
    let chess = dir.path().join("chess.svg");
    let o = ocellus(&[
        "calibrate",
        "board",
        "--print",
        chess.to_str().unwrap(),
        "--target",
        "chessboard",
        "--rows",
        "6",
        "--cols",
        "9",
        "--spacing",
        "20",
    ]);
    assert!(o.status.success());
    assert!(std::fs::read_to_string(&chess).unwrap().contains("<svg"));
    let chess_png = dir.path().join("chess.png");
    assert!(
        ocellus(&[
            "calibrate",
            "board",
            "--print",
            chess_png.to_str().unwrap(),
            "--target",
            "chessboard",
            "--rows",
            "6",
            "--cols",
            "9",
            "--spacing",
            "20",
            "--dpi",
            "100",
        ])
        .status
        .success()
    );
    // Too big for the page, or a bad file name: an error, nothing written.
    let big = dir.path().join("big.png");
    let o = ocellus(&[
        "calibrate",
        "board",
        "--print",
        big.to_str().unwrap(),
        "--target",
        "chessboard",
        "--rows",
        "20",
        "--cols",
        "30",
        "--spacing",
        "40",
    ]);
    assert!(!o.status.success() && !big.exists());
    let o = ocellus(&[
        "calibrate",
        "board",
        "--print",
        dir.path().join("b.pdf").to_str().unwrap(),
        "--target",
        "chessboard",
        "--rows",
        "6",
        "--cols",
        "9",
        "--spacing",
        "20",
    ]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains(".svg or .png"));

    // Ocellus reads its own prints: every ChArUco corner, the chessboard numbered from
    // the top-left (its top-left square is black, as OpenCV's are).
    let board = CharucoBoard {
        squares_x: 5,
        squares_y: 7,
        square: 30.0,
        marker: 22.0,
        dictionary: "DICT_4X4_50".into(),
    };
    let found = match find_charuco(&gray(&charuco).view(), &board, &subpix()).unwrap() {
        CharucoSearch::Found(c) => c,
        CharucoSearch::Missed(why) => panic!("{why}"),
    };
    assert_eq!(found.len(), 24);
    let corners = match find_chessboard(
        &gray(&chess_png).view(),
        6,
        9,
        &ChessboardOptions::default(),
    )
    .unwrap()
    {
        BoardSearch::Found(c) => c,
        BoardSearch::Missed(why) => panic!("{why}"),
    };
    assert!(
        corners[0].x < corners[8].x && corners[0].y < corners[45].y,
        "{corners:?}"
    );

    let Some(python) = common::python_peer(
        "printed_boards_are_read_back_by_opencv_and_by_ocellus",
        &["cv2"],
    ) else {
        return;
    };
    let out = dir.path().join("cv.json");
    python.run(
        "charuco_opencv.py",
        &[
            "charuco".as_ref(),
            charuco.as_os_str(),
            "5".as_ref(),
            "7".as_ref(),
            "30".as_ref(),
            "22".as_ref(),
            "DICT_4X4_50".as_ref(),
            out.as_os_str(),
        ],
    );
    let cv: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(
        cv["ids"].as_array().unwrap().len(),
        24,
        "OpenCV reads every corner: {cv}"
    );
    assert_eq!(
        cv["markers"].as_array().unwrap().len(),
        17,
        "and every marker: {cv}"
    );
    for (id, p) in cv["ids"]
        .as_array()
        .unwrap()
        .iter()
        .zip(cv["corners"].as_array().unwrap())
    {
        let ours = found
            .iter()
            .find(|c| u64::from(c.id) == id.as_u64().unwrap())
            .unwrap();
        let d =
            (ours.pixel.x - p[0].as_f64().unwrap()).hypot(ours.pixel.y - p[1].as_f64().unwrap());
        assert!(d < 0.5, "corner {id}: {d} px from OpenCV's");
    }
    python.run(
        "charuco_opencv.py",
        &[
            "chessboard".as_ref(),
            chess_png.as_os_str(),
            "6".as_ref(),
            "9".as_ref(),
            out.as_os_str(),
        ],
    );
    let cv: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    assert_eq!(cv["found"], true);
    let first = &cv["corners"][0];
    let d = (corners[0].x - first[0].as_f64().unwrap())
        .hypot(corners[0].y - first[1].as_f64().unwrap());
    assert!(
        d < 0.5,
        "OpenCV numbers the printed chessboard from the same corner ({d} px)"
    );
}

/// Views of a board OpenCV draws (an independent renderer), warped through a known
/// pinhole camera, some cut by the image edge: `calibrate intrinsics --target charuco`
/// recovers the camera.
#[test]
fn charuco_intrinsics_from_views_opencv_draws() {
    let Some(python) = common::python_peer("charuco_intrinsics_from_views_opencv_draws", &["cv2"])
    else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let views = dir.path().join("views");
    python.run(
        "charuco_views.py",
        &[
            views.as_os_str(),
            "7".as_ref(),
            "5".as_ref(),
            "30".as_ref(),
            "22".as_ref(),
            "DICT_4X4_50".as_ref(),
            "14".as_ref(),
            "1".as_ref(),
        ],
    );
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(views.join("truth.json")).unwrap()).unwrap();
    std::fs::remove_file(views.join("truth.json")).unwrap();
    let out = dir.path().join("calibration.toml");
    let corners = dir.path().join("corners.json");
    let o = ocellus(&[
        "calibrate",
        "intrinsics",
        "--images",
        views.to_str().unwrap(),
        "--target",
        "charuco",
        "--rows",
        "5",
        "--cols",
        "7",
        "--spacing",
        "30",
        "--marker-size",
        "22",
        "--dictionary",
        "DICT_4X4_50",
        "--camera",
        "cam",
        "--out",
        out.to_str().unwrap(),
        "--corners-out",
        corners.to_str().unwrap(),
    ]);
    assert!(o.status.success());
    let stdout = String::from_utf8_lossy(&o.stdout);
    // The one view OpenCV gets only 4 corners from (8 in view, the board small at the
    // image edge) is missed with its reason; the rest are found.
    assert!(stdout.contains("found in 13 of 14"), "{stdout}");
    // Partly seen boards count, with their IDs: per view, ours against OpenCV's
    // CharucoDetector on the same images (cut by the image edge or a grey card; the
    // renderer's count of inner corners left in view is the ceiling).
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&corners).unwrap()).unwrap();
    let cv_out = dir.path().join("opencv.json");
    python.run(
        "charuco_opencv.py",
        &[
            "charuco".as_ref(),
            views.as_os_str(),
            "7".as_ref(),
            "5".as_ref(),
            "30".as_ref(),
            "22".as_ref(),
            "DICT_4X4_50".as_ref(),
            cv_out.as_os_str(),
        ],
    );
    let cv: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&cv_out).unwrap()).unwrap();
    let in_view: Vec<usize> = truth["in_view"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_u64().unwrap() as usize)
        .collect();
    assert!(
        in_view.iter().filter(|&&n| n < 24).count() >= 4,
        "{in_view:?}"
    );
    let ids = |v: &serde_json::Value| -> Vec<u64> {
        v.as_array().map_or(Vec::new(), |a| {
            a.iter().map(|i| i.as_u64().unwrap()).collect()
        })
    };
    let (mut ours_views, mut cv_views, mut ours_total, mut cv_total) = (0, 0, 0, 0);
    for (image, &seen) in doc["images"].as_array().unwrap().iter().zip(&in_view) {
        let file = image["file"].as_str().unwrap();
        let ours = ids(&image["ids"]);
        let theirs = ids(&cv["images"][file]["ids"]);
        eprintln!(
            "{file}: ours {} corners, OpenCV {}, in view {seen}",
            ours.len(),
            theirs.len()
        );
        assert!(ours.len() <= seen, "{file}");
        // A view OpenCV finds with enough corners to use, we find, with its corners.
        if theirs.len() >= 6 {
            cv_views += 1;
            cv_total += theirs.len();
            assert!(
                theirs.iter().all(|i| ours.contains(i)),
                "{file}: ours {ours:?}, OpenCV {theirs:?}"
            );
        }
        if !ours.is_empty() {
            ours_views += 1;
            ours_total += ours.len();
        }
    }
    eprintln!(
        "views: ours {ours_views}, OpenCV {cv_views}; corners: ours {ours_total}, OpenCV {cv_total}"
    );
    assert!(ours_views >= cv_views && ours_total >= cv_total);
    let cal = ocellus_triangulate::calibration_file::Calibration::load(&out).unwrap();
    let k = *cal.camera("cam").unwrap().1.intrinsics();
    let rel = |a: f64, key: &str| {
        (a - truth[key].as_f64().unwrap()).abs() / truth["fx"].as_f64().unwrap()
    };
    let worst = [
        rel(k.fx(), "fx"),
        rel(k.fy(), "fy"),
        rel(k.cx(), "cx"),
        rel(k.cy(), "cy"),
    ]
    .into_iter()
    .fold(0.0, f64::max);
    eprintln!(
        "fx {:.2} fy {:.2} cx {:.2} cy {:.2} vs truth {truth}; worst {:.3} % of f",
        k.fx(),
        k.fy(),
        k.cx(),
        k.cy(),
        100.0 * worst
    );
    assert!(worst < 0.005, "worst {worst}");
}

/// A two-camera rig from views of a ChArUco board OpenCV draws, seen through two known
/// cameras (150 mm apart, one turned 12° towards the other), the board sometimes partly
/// out of one camera's view: `calibrate rig --target charuco` recovers the rig.
#[test]
fn charuco_rig_from_views_opencv_draws() {
    let Some(python) = common::python_peer("charuco_rig_from_views_opencv_draws", &["cv2"]) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let views = dir.path().join("views");
    python.run(
        "charuco_rig_views.py",
        &[
            views.as_os_str(),
            "7".as_ref(),
            "5".as_ref(),
            "30".as_ref(),
            "22".as_ref(),
            "DICT_4X4_50".as_ref(),
            "30".as_ref(),
            "3".as_ref(),
        ],
    );
    let truth: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(views.join("truth.json")).unwrap()).unwrap();
    assert!(truth["both"].as_u64().unwrap() >= 20, "{truth}");
    let out = dir.path().join("calibration.toml");
    let a = format!("a={}", views.join("a").display());
    let b = format!("b={}", views.join("b").display());
    let o = ocellus(&[
        "calibrate",
        "rig",
        "--camera",
        &a,
        "--camera",
        &b,
        "--target",
        "charuco",
        "--rows",
        "5",
        "--cols",
        "7",
        "--spacing",
        "30",
        "--marker-size",
        "22",
        "--dictionary",
        "DICT_4X4_50",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success());
    // The detectors' own per-search warnings are not shown; misses are reported per image.
    assert!(!String::from_utf8_lossy(&o.stderr).contains("WARN"));
    let cal = ocellus_triangulate::calibration_file::Calibration::load(&out).unwrap();
    let cam_b = cal.camera("b").unwrap().1;
    // Camera b's centre in camera a's frame: (150, 0, 0) mm.
    let c = cam_b.centre_world();
    let centre_error = (c - nalgebra::Point3::new(150.0, 0.0, 0.0)).norm();
    // Its rotation against the truth, degrees.
    let rv = &truth["b_rvec"];
    let r_true = nalgebra::Rotation3::new(nalgebra::Vector3::new(
        rv[0].as_f64().unwrap(),
        rv[1].as_f64().unwrap(),
        rv[2].as_f64().unwrap(),
    ));
    let angle = (cam_b.pose().rotation().inverse() * r_true)
        .angle()
        .to_degrees();
    eprintln!(
        "b centre {:.2} {:.2} {:.2} mm: {centre_error:.2} mm from the truth; rotation {angle:.3} deg off",
        c.x, c.y, c.z
    );
    // OpenCV's calibrateCamera on OpenCV's own corners of these views has principal
    // points 3 to 9 px off (few views of a small board), which bounds what any rig fit
    // can do: measured 0.56 mm and 0.31 deg.
    assert!(
        centre_error < 1.5 && angle < 0.5,
        "{centre_error} mm, {angle} deg"
    );
}

/// A board aniposelib draws (what anipose users print) is read with aniposelib's corner
/// IDs: every corner, at aniposelib's object point for that ID (its origin is corner 0,
/// OpenCV's and ours the board's outer corner: one square apart on both axes).
#[test]
fn aniposelib_boards_are_read_with_its_corner_ids() {
    let Some(python) = common::python_peer(
        "aniposelib_boards_are_read_with_its_corner_ids",
        &["cv2", "aniposelib"],
    ) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let png = dir.path().join("anipose.png");
    let json = dir.path().join("anipose.json");
    // 7x5 squares of 30 mm, 22 mm markers, 4x4 bits, 50 markers (DICT_4X4_50).
    python.run(
        "charuco_opencv.py",
        &[
            "anipose".as_ref(),
            png.as_os_str(),
            "7".as_ref(),
            "5".as_ref(),
            "30".as_ref(),
            "22".as_ref(),
            "4".as_ref(),
            "50".as_ref(),
            json.as_os_str(),
        ],
    );
    let doc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let objp = doc["object_points"].as_array().unwrap();
    let board = CharucoBoard {
        squares_x: 7,
        squares_y: 5,
        square: 30.0,
        marker: 22.0,
        dictionary: "DICT_4X4_50".into(),
    };
    let CharucoSearch::Found(found) = find_charuco(&gray(&png).view(), &board, &subpix()).unwrap()
    else {
        panic!("aniposelib's board not found");
    };
    assert_eq!(found.len(), objp.len());
    for c in &found {
        let p = &objp[c.id as usize];
        let theirs = Point2::new(p[0].as_f64().unwrap() + 30.0, p[1].as_f64().unwrap() + 30.0);
        assert!(
            (c.board - theirs).norm() < 1e-9,
            "corner {}: ours {}, aniposelib {theirs}",
            c.id,
            c.board
        );
    }
    // In the drawing (100 px per square, one square of margin) corner (c, r) is at pixel
    // ((c + 2) · 100 − 0.5, (r + 2) · 100 − 0.5).
    for c in &found {
        let (col, row) = (c.id % 6, c.id / 6);
        let expected = Point2::new(
            (col + 2) as f64 * 100.0 - 0.5,
            (row + 2) as f64 * 100.0 - 0.5,
        );
        assert!(
            (c.pixel - expected).norm() < 0.1,
            "corner {}: {} vs {expected}",
            c.id,
            c.pixel
        );
    }
}

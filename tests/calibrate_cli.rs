//! `ocellus calibrate …` end to end on synthetic data with known truth, as a user runs it:
//! rendered target images → `calibrate intrinsics`; a wand CSV from a 4-camera rig →
//! `calibrate wand`; an L-frame CSV → `calibrate world`; and bad input → a non-zero exit,
//! a clear message and no (or the previous, untouched) output file.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use nalgebra::{Point2, Point3, Rotation3, Vector3};
use ocellus_capture::synthetic::target::{PlanarTarget, TargetRender, render_target};
use ocellus_testkit::{Rng, wand};
use ocellus_triangulate::calibrate::wand::WandSample;
use ocellus_triangulate::calibration_file::Calibration;
use ocellus_triangulate::camera::{CameraModel, Intrinsics, Pose};
use ocellus_triangulate::distortion::Distortion;

fn ocellus(args: &[&str]) -> Output {
    let out = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args(args)
        .output()
        .unwrap();
    eprintln!(
        "ocellus {}\n--- stdout\n{}--- stderr\n{}",
        args.join(" "),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn write_calibration(path: &Path, cams: &[CameraModel]) {
    Calibration {
        cameras: cams.to_vec(),
        metadata: Default::default(),
    }
    .save(path)
    .unwrap();
}

fn write_samples(path: &Path, cams: &[CameraModel], samples: &[WandSample]) {
    let mut text = String::from("frame,camera,x,y\n");
    for (f, sample) in samples.iter().enumerate() {
        for (c, dets) in sample.per_camera.iter().enumerate() {
            for d in dets {
                writeln!(text, "{f},{},{},{}", cams[c].name(), d.x, d.y).unwrap();
            }
        }
    }
    std::fs::write(path, text).unwrap();
}

/// The cameras with their poses replaced by the identity: an intrinsics-only start.
fn intrinsics_only(cams: &[CameraModel]) -> Vec<CameraModel> {
    cams.iter().map(|c| c.with_pose(Pose::identity())).collect()
}

// ---------------------------------------------------------------------------------------
// Wand

#[test]
fn wand_recovers_the_rig_from_an_intrinsics_only_start() {
    let dir = tempfile::tempdir().unwrap();
    let scene = wand::scene(500, 0.2, 0.1, 0xCA11_B001);
    let init = dir.path().join("initial.toml");
    let rec = dir.path().join("wand.csv");
    let out = dir.path().join("calibration.toml");
    write_calibration(&init, &intrinsics_only(&scene.cameras));
    write_samples(&rec, &scene.cameras, &scene.samples);
    let o = ocellus(&[
        "calibrate",
        "wand",
        "--calibration",
        s(&init),
        "--recording",
        s(&rec),
        "--wand-length",
        "0.5",
        "--out",
        s(&out),
    ]);
    assert!(o.status.success());
    let stdout = String::from_utf8_lossy(&o.stdout);
    for want in [
        "samples per camera pair",
        "image coverage",
        "wand length",
        "RMS",
    ] {
        assert!(stdout.contains(want), "report lacks `{want}`");
    }
    let result = Calibration::load(&out).unwrap();
    let truth = wand::in_camera0_frame(&scene.cameras);
    let (worst_c, worst_r) = wand::worst_pose_errors("wand CLI", &result.cameras, &truth);
    // 1.545 mm / 0.0161°, deterministic (seeded renders and noise: the same figure in each of 15 runs of tests/bounds/runs.sh); held to 1.3× / 3× that.
    assert!(worst_c < 2e-3, "centre error {worst_c} m");
    assert!(worst_r < 0.05, "rotation error {worst_r}°");
    let wand = result
        .metadata
        .get("wand")
        .and_then(|v| v.as_table())
        .unwrap();
    assert!(wand.contains_key("wand_length_rms_error"), "{wand:?}");
    // Intrinsics are carried over untouched.
    for (r, t) in result.cameras.iter().zip(&scene.cameras) {
        assert_eq!(r.intrinsics(), t.intrinsics());
        assert_eq!(r.name(), t.name());
    }
}

fn run_wand(init: &Path, rec: &Path, out: &Path) -> Output {
    ocellus(&[
        "calibrate",
        "wand",
        "--calibration",
        s(init),
        "--recording",
        s(rec),
        "--wand-length",
        "0.5",
        "--out",
        s(out),
    ])
}

#[test]
fn wand_bad_input_fails_clearly_and_leaves_the_output_alone() {
    let dir = tempfile::tempdir().unwrap();
    let scene = wand::scene(300, 0.2, 0.1, 0xBAD_0001);
    let init = dir.path().join("initial.toml");
    write_calibration(&init, &intrinsics_only(&scene.cameras));
    let out = dir.path().join("calibration.toml");
    let sentinel = "# an earlier calibration\n";
    std::fs::write(&out, sentinel).unwrap();

    // A camera that never sees the wand.
    let missing: Vec<WandSample> = scene
        .samples
        .iter()
        .map(|smp| {
            let mut smp = smp.clone();
            smp.per_camera[3].clear();
            smp
        })
        .collect();
    let rec = dir.path().join("missing.csv");
    write_samples(&rec, &scene.cameras, &missing);
    let o = run_wand(&init, &rec, &out);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("cam3") && e.contains("too few samples"), "{e}");

    // Two groups of cameras that never see the wand at the same time.
    let split: Vec<WandSample> = scene
        .samples
        .iter()
        .enumerate()
        .map(|(i, smp)| {
            let mut smp = smp.clone();
            let drop = if i % 2 == 0 { [2, 3] } else { [0, 1] };
            for c in drop {
                smp.per_camera[c].clear();
            }
            smp
        })
        .collect();
    let rec = dir.path().join("split.csv");
    write_samples(&rec, &scene.cameras, &split);
    let o = run_wand(&init, &rec, &out);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("[cam0, cam1]") && e.contains("[cam2, cam3]"),
        "{e}"
    );
    assert!(e.contains("hint: wave the wand where"), "{e}");

    // Malformed rows name the line.
    for (text, want) in [
        ("frame,camera,x,y\n0,cam0,1,2\n0,cam1,3,abc\n", "line 3"),
        (
            "frame,camera,x,y\n0,cam0,1,2\n0,cam9,3,4\n",
            "camera `cam9`",
        ),
        ("frame,cam,x,y\n", "header"),
        ("frame,camera,x,y\n", "no observations"),
    ] {
        let rec = dir.path().join("bad.csv");
        std::fs::write(&rec, text).unwrap();
        let o = run_wand(&init, &rec, &out);
        assert!(!o.status.success());
        let e = stderr(&o);
        assert!(e.contains(want), "{text:?}: {e}");
    }

    // Not a wand: two random points per frame (this gave exit 0 and "wand length RMS
    // error 0.000071" with baselines 1.76x too long).
    let random = wand::random_pairs_scene(400, 0.2, 0xBAD_0002);
    let rec = dir.path().join("random.csv");
    write_samples(&rec, &random.cameras, &random.samples);
    let o = run_wand(&init, &rec, &out);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(e.contains("not a wand's detections"), "{e}");

    // Every frame crowded: a third blob in every camera is "more than 2 blobs", not an
    // empty recording.
    let crowded: Vec<WandSample> = scene
        .samples
        .iter()
        .map(|smp| {
            let mut smp = smp.clone();
            for dets in &mut smp.per_camera {
                dets.extend([Point2::new(10.0, 10.0); 3]);
            }
            smp
        })
        .collect();
    let rec = dir.path().join("crowded.csv");
    write_samples(&rec, &scene.cameras, &crowded);
    let o = run_wand(&init, &rec, &out);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("more than 2 blobs") && e.contains("cam0: 300 frame(s)"),
        "{e}"
    );

    // Too few samples overall.
    let rec = dir.path().join("short.csv");
    write_samples(&rec, &scene.cameras, &scene.samples[..10]);
    let o = run_wand(&init, &rec, &out);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("too few samples"), "{}", stderr(&o));

    assert_eq!(std::fs::read_to_string(&out).unwrap(), sentinel);
    // No stray temporary files beside the output.
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(names.iter().all(|n| !n.starts_with('.')), "{names:?}");
}

// ---------------------------------------------------------------------------------------
// World frame

#[test]
fn world_puts_the_origin_and_axes_on_the_l_frame() {
    let dir = tempfile::tempdir().unwrap();
    let truth = wand::rig();
    // The calibration as a wand calibration leaves it: camera 0 at the origin.
    let calib = dir.path().join("wand.toml");
    write_calibration(&calib, &wand::in_camera0_frame(&truth));
    // The L-frame in the true world: corner at the origin, long leg +X, short leg +Y.
    let markers = [
        Point3::new(0.0, 0.0, 0.0),
        Point3::new(0.5, 0.0, 0.0),
        Point3::new(0.0, 0.35, 0.0),
    ];
    let mut rng = Rng::xorshift64(0x1F4A_0001);
    let mut text = String::from("frame,camera,x,y\n");
    for f in 0..30 {
        for cam in &truth {
            let mut dets: Vec<Point2<f64>> = markers
                .iter()
                .map(|m| cam.project(m).unwrap())
                .map(|p| Point2::new(p.x + 0.2 * rng.gauss(), p.y + 0.2 * rng.gauss()))
                .collect();
            dets.rotate_left(f % 3);
            for d in dets {
                writeln!(text, "{f},{},{},{}", cam.name(), d.x, d.y).unwrap();
            }
        }
    }
    let rec = dir.path().join("lframe.csv");
    std::fs::write(&rec, text).unwrap();
    let out = dir.path().join("world.toml");
    let o = ocellus(&[
        "calibrate",
        "world",
        "--calibration",
        s(&calib),
        "--recording",
        s(&rec),
        "--out",
        s(&out),
    ]);
    assert!(o.status.success());
    let result = Calibration::load(&out).unwrap();
    let (worst_c, worst_r) = wand::worst_pose_errors("world CLI", &result.cameras, &truth);
    // 2.03 mm / 0.0324°, deterministic (seeded renders and noise: the same figure in each of 15 runs of tests/bounds/runs.sh); held to 1.5× / 3× that.
    assert!(worst_c < 3e-3, "centre error {worst_c} m");
    assert!(worst_r < 0.1, "rotation error {worst_r}°");
    let world = result
        .metadata
        .get("world")
        .and_then(|v| v.as_table())
        .unwrap();
    assert_eq!(
        world.get("method").and_then(|v| v.as_str()),
        Some("l-frame")
    );

    // A recording with the wrong number of markers is refused, the output kept.
    let before = std::fs::read_to_string(&out).unwrap();
    let rec2 = dir.path().join("two.csv");
    let mut text = String::from("frame,camera,x,y\n");
    for cam in &truth {
        for m in &markers[..2] {
            let p = cam.project(m).unwrap();
            writeln!(text, "0,{},{},{}", cam.name(), p.x, p.y).unwrap();
        }
    }
    std::fs::write(&rec2, text).unwrap();
    let o = ocellus(&[
        "calibrate",
        "world",
        "--calibration",
        s(&calib),
        "--recording",
        s(&rec2),
        "--out",
        s(&out),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("exactly three markers"),
        "{}",
        stderr(&o)
    );
    assert_eq!(std::fs::read_to_string(&out).unwrap(), before);
}

/// One marker per frame at each of `points`, 20 frames each, 0.2 px noise.
fn single_marker_csv(path: &Path, cams: &[CameraModel], points: &[Point3<f64>], rng: &mut Rng) {
    let mut text = String::from("frame,camera,x,y\n");
    let mut f = 0;
    for p in points {
        for _ in 0..20 {
            for cam in cams {
                let px = cam.project(p).unwrap();
                let (x, y) = (px.x + 0.2 * rng.gauss(), px.y + 0.2 * rng.gauss());
                writeln!(text, "{f},{},{x},{y}", cam.name()).unwrap();
            }
            f += 1;
        }
    }
    std::fs::write(path, text).unwrap();
}

#[test]
fn world_from_floor_points_an_origin_and_an_x_marker() {
    let dir = tempfile::tempdir().unwrap();
    let truth = wand::rig();
    let calib = dir.path().join("wand.toml");
    write_calibration(&calib, &wand::in_camera0_frame(&truth));
    let mut rng = Rng::xorshift64(0xF100_0001);
    let floor: Vec<Point3<f64>> = [
        (-0.6, -0.5),
        (0.7, -0.4),
        (0.5, 0.6),
        (-0.5, 0.7),
        (0.1, 0.1),
    ]
    .iter()
    .map(|&(x, y)| Point3::new(x, y, 0.0))
    .collect();
    let (rec, origin, xaxis) = (
        dir.path().join("floor.csv"),
        dir.path().join("origin.csv"),
        dir.path().join("x.csv"),
    );
    single_marker_csv(&rec, &truth, &floor, &mut rng);
    single_marker_csv(&origin, &truth, &[Point3::origin()], &mut rng);
    single_marker_csv(&xaxis, &truth, &[Point3::new(0.6, 0.0, 0.0)], &mut rng);
    let out = dir.path().join("world.toml");
    let o = ocellus(&[
        "calibrate",
        "world",
        "--method",
        "floor",
        "--calibration",
        s(&calib),
        "--recording",
        s(&rec),
        "--origin",
        s(&origin),
        "--x-towards",
        s(&xaxis),
        "--out",
        s(&out),
    ]);
    assert!(o.status.success());
    let result = Calibration::load(&out).unwrap();
    let (worst_c, worst_r) = wand::worst_pose_errors("world floor CLI", &result.cameras, &truth);
    // 0.961 mm / 0.0177°, deterministic (seeded renders and noise: the same figure in each of 15 runs of tests/bounds/runs.sh); held to 3× that.
    assert!(worst_c < 2.9e-3, "centre error {worst_c} m");
    assert!(worst_r < 0.055, "rotation error {worst_r}°");

    // Without --origin the floor method says what it needs.
    let o = ocellus(&[
        "calibrate",
        "world",
        "--method",
        "floor",
        "--calibration",
        s(&calib),
        "--recording",
        s(&rec),
        "--out",
        s(&dir.path().join("other.toml")),
    ]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--origin"), "{}", stderr(&o));
    assert!(!dir.path().join("other.toml").exists());
}

// ---------------------------------------------------------------------------------------
// Intrinsics

fn true_camera(name: &str) -> CameraModel {
    CameraModel::new(
        name,
        (640, 480),
        Intrinsics::new(600.0, 603.0, 322.5, 237.0, 0.0).unwrap(),
        Distortion::from_opencv([-0.08, 0.02, 0.0004, -0.0003, 0.0]),
        Pose::identity(),
    )
    .unwrap()
}

/// Board poses (board → camera) that keep the whole board (and its margin) in view,
/// spread over the image and tilted up to ~40°.
fn board_poses(
    cam: &CameraModel,
    extent: (f64, f64),
    margin: f64,
    n: usize,
    seed: u64,
) -> Vec<Pose> {
    let mut rng = Rng::xorshift64(seed);
    let mut poses = Vec::new();
    let corners = [
        Point3::new(-margin, -margin, 0.0),
        Point3::new(extent.0 + margin, -margin, 0.0),
        Point3::new(-margin, extent.1 + margin, 0.0),
        Point3::new(extent.0 + margin, extent.1 + margin, 0.0),
    ];
    while poses.len() < n {
        let axis = Vector3::new(rng.range(-1.0, 1.0), rng.range(-1.0, 1.0), 0.0);
        let tilt = rng.range(0.25, 0.7);
        let r = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), tilt)
            * Rotation3::from_axis_angle(&Vector3::z_axis(), rng.range(-0.4, 0.4));
        let z = rng.range(0.45, 0.7);
        let centre = Vector3::new(extent.0 / 2.0, extent.1 / 2.0, 0.0);
        let target = Vector3::new(rng.range(-0.3, 0.3) * z, rng.range(-0.22, 0.22) * z, z);
        let t = target - r * centre;
        let Ok(pose) = Pose::from_matrix(*r.matrix(), t) else {
            continue;
        };
        let inside = corners.iter().all(|p| {
            let pc = pose.to_camera(p);
            pc.z > 0.1
                && cam
                    .project_camera_frame(&pc)
                    .is_ok_and(|px| px.x > 8.0 && px.y > 8.0 && px.x < 631.0 && px.y < 471.0)
        });
        if inside {
            poses.push(pose);
        }
    }
    poses
}

fn render_views(dir: &Path, cam: &CameraModel, target: &PlanarTarget, poses: &[Pose]) {
    std::fs::create_dir_all(dir).unwrap();
    for (k, pose) in poses.iter().enumerate() {
        let r_inv = pose.rotation().inverse();
        let t = *pose.translation();
        let map = |u: f64, v: f64| -> Option<Point2<f64>> {
            let n = cam.undistort(Point2::new(u, v)).ok()?;
            let d = r_inv * Vector3::new(n.x, n.y, 1.0);
            let o = r_inv * (-t);
            let lambda = -o.z / d.z;
            (lambda > 0.0).then(|| {
                let p = o + d * lambda;
                Point2::new(p.x, p.y)
            })
        };
        let how = TargetRender {
            seed: k as u64,
            ..TargetRender::default()
        };
        let img = render_target(target, 640, 480, &map, &how).unwrap();
        image::GrayImage::from_raw(640, 480, img.data().to_vec())
            .unwrap()
            .save(dir.join(format!("view{k:02}.png")))
            .unwrap();
    }
}

fn check_intrinsics(out: &Path, name: &str, truth: &CameraModel) -> f64 {
    let c = Calibration::load(out).unwrap();
    let (_, cam) = c.camera(name).unwrap();
    let (e, t) = (cam.intrinsics(), truth.intrinsics());
    let rel = [
        (e.fx() - t.fx()) / t.fx(),
        (e.fy() - t.fy()) / t.fy(),
        (e.cx() - t.cx()) / t.cx(),
        (e.cy() - t.cy()) / t.cy(),
    ];
    let worst = rel.iter().map(|v| v.abs()).fold(0.0, f64::max);
    eprintln!(
        "{name}: fx {:.3} fy {:.3} cx {:.3} cy {:.3}; worst relative error {:.4} %",
        e.fx(),
        e.fy(),
        e.cx(),
        e.cy(),
        100.0 * worst
    );
    worst
}

fn run_intrinsics(
    images: &Path,
    target: &str,
    rows: &str,
    cols: &str,
    spacing: &str,
    out: &Path,
    camera: &str,
) -> Output {
    ocellus(&[
        "calibrate",
        "intrinsics",
        "--images",
        s(images),
        "--target",
        target,
        "--rows",
        rows,
        "--cols",
        cols,
        "--spacing",
        spacing,
        "--out",
        s(out),
        "--camera",
        camera,
        "--size",
        "640x480",
    ])
}

#[test]
fn intrinsics_from_chessboard_and_circle_grid_images() {
    let dir = tempfile::tempdir().unwrap();
    let out: PathBuf = dir.path().join("calibration.toml");

    // Chessboard: 6×8 inner corners, 25 mm squares.
    let cam0 = true_camera("cam0");
    let chess = PlanarTarget::Chessboard {
        rows: 6,
        cols: 8,
        square: 0.025,
    };
    let poses = board_poses(&cam0, (0.175, 0.125), 0.03, 15, 0xC4E5_0001);
    let chess_dir = dir.path().join("chess");
    render_views(&chess_dir, &cam0, &chess, &poses);
    let o = run_intrinsics(&chess_dir, "chessboard", "6", "8", "0.025", &out, "cam0");
    assert!(o.status.success());
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("found in 15 of 15 images"), "{stdout}");
    // Worst of fx, fy, cx, cy: 0.129 % (cy), deterministic (seeded renders and noise: the same figure in each of 15 runs of tests/bounds/runs.sh); held to 3× that.
    assert!(check_intrinsics(&out, "cam0", &cam0) < 0.0039);

    // Circle grid: 7×9 dark circles, 25 mm apart, 6 mm radius; into the same file as
    // another camera, which keeps cam0.
    let cam1 = true_camera("cam1");
    let circles = PlanarTarget::CircleGrid {
        rows: 7,
        cols: 9,
        spacing: 0.025,
        radius: 0.006,
    };
    let poses = board_poses(&cam1, (0.2, 0.15), 0.03, 15, 0xC1C1_0001);
    let circle_dir = dir.path().join("circles");
    render_views(&circle_dir, &cam1, &circles, &poses);
    let before = Calibration::load(&out).unwrap();
    let o = run_intrinsics(&circle_dir, "circles", "7", "9", "0.025", &out, "cam1");
    assert!(o.status.success());
    // 0.074 %, deterministic (seeded renders and noise: the same figure in each of 15 runs of tests/bounds/runs.sh); held to 3× that.
    assert!(check_intrinsics(&out, "cam1", &cam1) < 0.0022);
    let after = Calibration::load(&out).unwrap();
    assert_eq!(after.cameras.len(), 2);
    assert_eq!(
        after.camera("cam0").unwrap().1,
        before.camera("cam0").unwrap().1
    );
    let intr = after
        .metadata
        .get("intrinsics")
        .and_then(|v| v.as_table())
        .unwrap();
    assert!(
        intr.contains_key("cam0") && intr.contains_key("cam1"),
        "{intr:?}"
    );

    // The wrong grid size finds nothing: a clear error, the file untouched.
    let text = std::fs::read_to_string(&out).unwrap();
    let o = run_intrinsics(&circle_dir, "circles", "6", "9", "0.025", &out, "cam1");
    assert!(!o.status.success());
    assert!(stderr(&o).contains("found in 0 of 15"), "{}", stderr(&o));
    assert_eq!(std::fs::read_to_string(&out).unwrap(), text);
}

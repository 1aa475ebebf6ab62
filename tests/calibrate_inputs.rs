//! Calibration inputs other than a detection CSV, as a user makes them:
//! - raw-frame recordings: `ocellus capture --record` per camera into one directory, then
//!   `ocellus calibrate world --recording DIR` (frames replayed, detected and grouped into
//!   frame sets by exposure stamp);
//! - live: `ocellus calibrate wand --live RIG.toml` starts the rig's capture processes
//!   (synthetic cameras filming a waved wand) and calibrates from their frames.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::Path;
use std::process::Command;

use common::wand_rig::{rig_with_scene, wand_rig};
use ocellus_testkit::wand;
use ocellus_triangulate::calibration_file::Calibration;
use ocellus_triangulate::camera::CameraModel;

const CORNER: [f64; 3] = [0.1, -0.2, 0.9];

/// The L-frame rig: three static markers, the corner at CORNER, legs along +x and +y.
fn rig_text(cams: &[String]) -> String {
    let [x, y, z] = CORNER;
    let scene = format!(
        "kind = \"static\"\nmarkers = [\n\
         {{ position_m = [{x}, {y}, {z}], radius_m = 0.0125 }},\n\
         {{ position_m = [{}, {y}, {z}], radius_m = 0.0125 }},\n\
         {{ position_m = [{x}, {}, {z}], radius_m = 0.0125 }},\n]",
        x + 0.5,
        y + 0.35
    );
    rig_with_scene("calframes", cams, &scene)
}

/// Records every camera at once, as a user does (one capture process per camera, started
/// together): their frames share the rig's trigger grid, so the stamps line up.
fn record_all(exe: &Path, rig: &Path, cameras: &[String], dir: &Path, prefix: &str) {
    let children: Vec<_> = cameras
        .iter()
        .map(|camera| {
            let child = Command::new(exe)
                .arg("capture")
                .arg("--rig")
                .arg(rig)
                .args(["--camera", camera, "--frames", "25", "--iox-prefix", prefix])
                .arg("--record")
                .arg(dir.join(format!("{camera}.ocrec")))
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap();
            (camera, child)
        })
        .collect();
    for (camera, child) in children {
        let o = child.wait_with_output().unwrap();
        assert!(
            o.status.success(),
            "capture {camera}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
}

#[test]
fn world_frame_from_a_directory_of_frame_recordings() {
    let dir = tempfile::tempdir().unwrap();
    let truth = ocellus_engine::sim::cameras::demo_cameras(3).unwrap();
    let names: Vec<String> = truth.iter().map(|c| c.name().to_owned()).collect();
    let calib = dir.path().join("calibration.toml");
    Calibration {
        cameras: truth.clone(),
        metadata: Default::default(),
    }
    .save(&calib)
    .unwrap();
    let rig = dir.path().join("rig.toml");
    std::fs::write(&rig, rig_text(&names)).unwrap();
    let exe = Path::new(env!("CARGO_BIN_EXE_ocellus"));
    let prefix = format!("ocellus_calframes_{}_", std::process::id());
    let frames = dir.path().join("frames");
    std::fs::create_dir(&frames).unwrap();
    record_all(exe, &rig, &names, &frames, &prefix);
    // The capture processes are gone: the prefix's iceoryx2 domain counter goes too.
    ocellus_engine::supervisor::remove_idle_global_mgmt(&prefix);
    // The third camera's recording is set aside first: the error must say which is missing.
    let third = frames.join(format!("{}.ocrec", names[2]));
    let aside = dir.path().join("aside.ocrec");
    std::fs::rename(&third, &aside).unwrap();
    std::fs::write(frames.join("README.txt"), "not a recording\n").unwrap();
    let out = dir.path().join("world.toml");
    let run = || {
        Command::new(exe)
            .arg("calibrate")
            .arg("world")
            .arg("--calibration")
            .arg(&calib)
            .arg("--recording")
            .arg(&frames)
            .arg("--out")
            .arg(&out)
            .output()
            .unwrap()
    };
    let o = run();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(err.contains("cam2") && err.contains("--record"), "{err}");
    assert!(!out.exists());

    std::fs::rename(&aside, &third).unwrap();
    let o = run();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let result = Calibration::load(&out).unwrap();
    // The L-frame is axis-aligned at CORNER: the new world is the old one shifted by it.
    let mut worst_c = 0.0f64;
    let mut worst_r = 0.0f64;
    for (r, t) in result.cameras.iter().zip(&truth) {
        let expected = t.centre_world() - nalgebra::Vector3::from(CORNER);
        worst_c = worst_c.max((r.centre_world() - expected).norm());
        let dr = r.pose().rotation().rotation_to(t.pose().rotation());
        worst_r = worst_r.max(dr.angle().to_degrees());
    }
    eprintln!(
        "world from frame recordings: worst centre error {:.3} mm, rotation {:.4}°",
        worst_c * 1e3,
        worst_r
    );
    // 1.24–1.37 mm / 0.024–0.026° over 15 runs of tests/bounds/runs.sh (debug, loaded
    // 2-core VM); held to 2.2× / 3× the worst.
    assert!(worst_c < 3e-3, "centre error {worst_c} m");
    assert!(worst_r < 0.08, "rotation error {worst_r}°");
}

/// Runs `ocellus calibrate wand` with `source` args and checks the result against `truth`.
fn calibrate_wand_and_check(
    initial: &Path,
    source: &[&std::ffi::OsStr],
    out: &Path,
    truth: &[CameraModel],
    what: &str,
) {
    let o = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .arg("calibrate")
        .arg("wand")
        .arg("--calibration")
        .arg(initial)
        .args(source)
        .args(["--wand-length", "0.5"])
        .arg("--out")
        .arg(out)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    eprintln!("{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
    assert!(o.status.success());
    assert!(stdout.contains("wand samples"), "{stdout}");
    let result = Calibration::load(out).unwrap();
    let (worst_c, worst_r) =
        wand::worst_pose_errors(what, &result.cameras, &wand::in_camera0_frame(truth));
    // A few hundred samples from a loaded machine (dropped frames are fine): live
    // 0.11–0.36 mm / 0.0025–0.0085° over 15 runs of tests/bounds/runs.sh, from a session
    // recording 0.10–0.40 mm / 0.0023–0.011° over 10; held to 3× the worst.
    assert!(worst_c < 1.2e-3, "{what}: centre error {worst_c} m");
    assert!(worst_r < 0.033, "{what}: rotation error {worst_r}°");
}

fn shm_leftovers(prefix: &str) -> Vec<std::fs::DirEntry> {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(Result::ok)
        .filter(|e| e.file_name().to_string_lossy().contains(prefix))
        .collect()
}

#[test]
fn wand_calibration_live_from_the_capture_processes() {
    let dir = tempfile::tempdir().unwrap();
    let (rig, initial, truth) = wand_rig(dir.path(), "calwand");
    let prefix = format!("ocellus_calwand_{}_", std::process::id());
    let source: Vec<std::ffi::OsString> = vec![
        "--live".into(),
        rig.into(),
        "--seconds".into(),
        "10".into(),
        "--iox-prefix".into(),
        prefix.clone().into(),
    ];
    let source: Vec<&std::ffi::OsStr> = source.iter().map(|s| s.as_os_str()).collect();
    calibrate_wand_and_check(
        &initial,
        &source,
        &dir.path().join("wand.toml"),
        &truth,
        "live wand",
    );
    // Nothing of the live session is left behind.
    let left = shm_leftovers(&prefix);
    assert!(left.is_empty(), "{left:?}");
}

#[test]
fn wand_calibration_from_a_session_recording_of_ocellus_run() {
    let dir = tempfile::tempdir().unwrap();
    let (rig, initial, truth) = wand_rig(dir.path(), "calsession");
    let prefix = format!("ocellus_calsession_{}_", std::process::id());
    let session = dir.path().join("session");
    let o = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .arg("run")
        .arg("--rig")
        .arg(&rig)
        .args(["--seconds", "10", "--iox-prefix", &prefix])
        .arg("--record")
        .arg(&session)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("recorded"), "{stdout}");
    calibrate_wand_and_check(
        &initial,
        &["--recording".as_ref(), session.as_os_str()],
        &dir.path().join("wand.toml"),
        &truth,
        "wand from a session recording",
    );
    let left = shm_leftovers(&prefix);
    assert!(left.is_empty(), "{left:?}");
}

//! `ocellus mask` on the demo rig as a user runs it: the demo's synthetic cameras each
//! have a static reflection (a distractor baked into the background); the auto-mask must
//! find exactly those, write them into the rig (keeping the file loadable), and the next
//! run must no longer detect them, while the moving markers are left alone.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::process::Command;

use ocellus_capture::synthetic::SyntheticRenderer;
use ocellus_engine::rig::Rig;

fn ocellus(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args(args)
        .output()
        .unwrap()
}

fn mask(rig: &Path, report: &Path, extra: &[&str]) -> serde_json::Value {
    let mut args = vec![
        "mask",
        "--rig",
        rig.to_str().unwrap(),
        "--seconds",
        "10",
        "--summary",
        report.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    let out = ocellus(&args);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "mask failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    eprintln!("{stdout}");
    serde_json::from_str(&std::fs::read_to_string(report).unwrap()).unwrap()
}

#[test]
fn the_auto_mask_finds_the_demo_reflections_and_detection_then_skips_them() {
    let dir = tempfile::tempdir().unwrap();
    let rig_dir = dir.path().join("rig");
    let out = ocellus(&[
        "demo",
        "--no-servo",
        "--cameras",
        "3",
        // Only to write the rig: long enough for the 50 warm-up sets on a loaded machine.
        "--seconds",
        "2",
        "--rig-dir",
        rig_dir.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rig_path = rig_dir.join("rig.toml");
    let original = std::fs::read_to_string(&rig_path).unwrap();
    assert!(!original.contains("masks"), "the demo rig starts unmasked");

    // The truth: each camera's distractors, as its renderer draws them.
    let rig = Rig::load(&rig_path).unwrap();
    let truth: Vec<(String, Vec<(f64, f64)>)> = rig
        .camera_names()
        .map(|name| {
            let cam = rig.camera(name).unwrap();
            let r =
                SyntheticRenderer::new(cam.model.clone(), cam.render_settings().unwrap()).unwrap();
            let spots = r
                .distractors()
                .iter()
                .map(|d| (d.centre_px.x, d.centre_px.y))
                .collect();
            (name.to_owned(), spots)
        })
        .collect();

    let first = mask(&rig_path, &dir.path().join("first.json"), &[]);
    assert_eq!(first["written"], true, "{first}");
    let mut found = 0;
    for c in first["cameras"].as_array().unwrap() {
        let name = c["camera"].as_str().unwrap();
        let spots = &truth.iter().find(|(n, _)| n == name).unwrap().1;
        for b in c["static_blobs"].as_array().unwrap() {
            let (x, y) = (b["x"].as_f64().unwrap(), b["y"].as_f64().unwrap());
            // Only reflections are masked, never a marker.
            assert!(
                spots.iter().any(|&(u, v)| (u - x).hypot(v - y) < 2.0),
                "{name}: ({x:.1}, {y:.1}) is not a distractor of {spots:?}: {c}"
            );
            let r: Vec<u64> = b["rect"]
                .as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap())
                .collect();
            assert!(
                r[0] as f64 <= x && x < r[2] as f64 && r[1] as f64 <= y && y < r[3] as f64,
                "{c}"
            );
            assert!(r[2] - r[0] <= 30 && r[3] - r[1] <= 30, "a tight mask: {c}");
            found += 1;
        }
        assert_eq!(
            c["masks"].as_array().unwrap().len(),
            c["static_blobs"].as_array().unwrap().len()
        );
    }
    // One distractor per camera in the demo rig; each one that detection reports (an
    // elongated one may fail the shape filter) is found.
    assert!(found >= 2, "{first}");
    let masked_text = std::fs::read_to_string(&rig_path).unwrap();
    assert!(masked_text.starts_with(original.lines().next().unwrap()));
    let masked = Rig::load(&rig_path).unwrap();
    let total: usize = masked.file().cameras.iter().map(|c| c.masks.len()).sum();
    assert_eq!(total, found);

    // The next run sees what the masks leave: no static blob, one blob fewer per sweep
    // where one was masked, and a dry run leaves the file alone.
    let second = mask(&rig_path, &dir.path().join("second.json"), &["--dry-run"]);
    assert_eq!(second["written"], false);
    assert_eq!(std::fs::read_to_string(&rig_path).unwrap(), masked_text);
    for (a, b) in first["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .zip(second["cameras"].as_array().unwrap())
    {
        assert!(b["static_blobs"].as_array().unwrap().is_empty(), "{b}");
        let masked_here = a["static_blobs"].as_array().unwrap().len() as f64;
        let (before, after) = (
            a["detections_per_sweep"].as_f64().unwrap(),
            b["detections_per_sweep"].as_f64().unwrap(),
        );
        eprintln!(
            "{}: {before:.2} blobs per sweep before, {after:.2} after",
            a["camera"]
        );
        // In the first run, each reflection was there in every sweep: the blobs outside
        // the new masks are one per mask fewer.
        let outside = a["detections_per_sweep_after"].as_f64().unwrap();
        assert!(
            (before - masked_here - outside).abs() < 0.05,
            "before {before}, masked {masked_here}, outside {outside}"
        );
        // In the second, only the markers are left: at most the scene's 7 (3 free, 4 on
        // the body; fewer where they are hidden or merge), where the first run saw the
        // reflection on top (7.4–7.5 here).
        assert!(after <= 7.0, "{b}");
    }

    // A mask outside the image is refused by name.
    let bad = masked_text.replacen("masks = [", "masks = [\n    [0, 0, 700, 10],", 1);
    std::fs::write(&rig_path, bad).unwrap();
    let out = ocellus(&["run", "--rig", rig_path.to_str().unwrap(), "--seconds", "1"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("masks[0]") && err.contains("x1 <= 640"),
        "{err}"
    );
}

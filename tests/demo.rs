//! `ocellus demo` as a user runs it: capture processes, fusion, summary. Figures are
//! checked loosely (a debug build on a shared 2-core machine); the goals live in the
//! release build's numbers in the closing notes, not here.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::Command;

fn demo(cameras: usize, seconds: f64) -> serde_json::Value {
    let dir = tempfile::tempdir().unwrap();
    let summary = dir.path().join("summary.json");
    let out = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args([
            "demo",
            "--seconds",
            &seconds.to_string(),
            "--cameras",
            &cameras.to_string(),
        ])
        .arg("--summary")
        .arg(&summary)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "demo failed:\n{stdout}\n{stderr}");
    assert!(
        stdout.contains("exposure → tracks"),
        "no latency table:\n{stdout}"
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    eprintln!("{cameras} cameras: {s}");
    s
}

fn num(s: &serde_json::Value, key: &str) -> f64 {
    s[key]
        .as_f64()
        .unwrap_or_else(|| panic!("summary lacks numeric `{key}`: {s}"))
}

#[test]
fn demo_runs_with_4_3_and_2_cameras_and_reports_its_figures() {
    for (cameras, seconds) in [(4, 4.0), (3, 2.5), (2, 2.5)] {
        let s = demo(cameras, seconds);
        for key in [
            "fused_hz",
            "frames_complete",
            "frames_partial",
            "frames_dropped",
            "rms_error_mm",
            "rigid_body_rms_mm",
            "rigid_body_rms_deg",
            "id_switches",
        ] {
            num(&s, key);
        }
        for interval in ["exposure_to_tracks", "received_to_tracks"] {
            for p in ["p50", "p99", "p999", "max"] {
                assert!(
                    s["latency_us"][interval][p].is_number(),
                    "{interval}.{p}: {s}"
                );
            }
            assert!(num(&s["latency_us"][interval], "p50") > 0.0);
        }
        assert!(num(&s, "fused_hz") > 30.0, "{cameras} cameras: {s}");
        assert!(num(&s, "frames_complete") > 30.0, "{cameras} cameras: {s}");
        assert!(num(&s, "rms_error_mm") < 3.0, "{cameras} cameras: {s}");
        assert_eq!(s["shm_leftovers"], 0, "{cameras} cameras: {s}");
        if cameras == 4 {
            assert!(num(&s, "rigid_body_rms_mm") < 5.0, "{s}");
            assert!(num(&s, "rigid_body_rms_deg") < 5.0, "{s}");
        }
    }
}

#[test]
fn bad_demo_options_are_refused_clearly() {
    let out = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args(["demo", "--cameras", "7"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("--cameras 7"));
}

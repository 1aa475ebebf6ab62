//! `ocellus demo` as a user runs it: capture processes, fusion, summary. Figures are
//! checked loosely (a debug build on a shared 2-core machine); the goals live in the
//! release build's numbers in the closing notes, not here.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::Command;

fn demo(cameras: usize, seconds: f64, extra: &[&str]) -> serde_json::Value {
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
        .args(extra)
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
fn demo_runs_with_4_3_and_2_cameras_with_and_without_servo_and_reports_its_figures() {
    for (cameras, seconds) in [(4, 6.0), (3, 2.5), (2, 2.5)] {
        let s = demo(cameras, seconds, &[]);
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
        // No rate is asserted here (a debug build on a loaded 2-core machine); the rates
        // are `ocellus bench` figures. What is asserted is what the run measured.
        tracking_is_right(&s, cameras);
        assert_eq!(s["shm_leftovers"], 0, "{cameras} cameras: {s}");
        // The servo ran on every rig; its figures are there (the short runs may end
        // before the settling window, so `servo_rms_mm` may be null there).
        let servo = &s["servo"];
        assert!(num(servo, "commands_sent") > 0.0, "{cameras} cameras: {s}");
        for key in ["loop_jitter_us_p99", "safety_events", "holds_sent"] {
            assert!(num(servo, key) >= 0.0, "{key}: {s}");
        }
        // Null only when the run ended before the settling window (the short runs).
        let settling = &servo["settling_time_s"];
        assert!(
            settling.is_null() || settling.as_f64().is_some_and(|t| t >= 0.0),
            "{s}"
        );
        if cameras == 4 {
            // Release medians 0.82 mm / 0.75° (6 runs); debug on a loaded machine
            // 0.69–1.47 mm / 0.66–1.36° over 14 runs of tests/bounds/runs.sh: held to
            // 1.7× / 1.8× the worst.
            assert!(num(&s, "rigid_body_rms_mm") < 2.5, "{s}");
            assert!(num(&s, "rigid_body_rms_deg") < 2.5, "{s}");
            let a = &s["accuracy"];
            let posed = num(a, "rigid_body_samples");
            assert!(
                posed >= 100.0 && num(a, "rigid_body_missed") <= 0.1 * posed,
                "the body was not posed in most sets: {a}"
            );
            // Closed loop on a moving target, through the whole pipeline: 0.26 mm in a
            // release run. Each watchdog hold (a stale frame set: this build on a loaded
            // 2-core VM falls behind the 100 Hz trigger at times) stops the tip while the
            // target moves on, so the figure is held to 5 mm only when the vision stayed
            // fresh, and otherwise to following the target at all (a tip that stays put
            // is 100 mm off).
            // Over 14 runs of tests/bounds/runs.sh (debug, loaded 2-core VM): 0.34–0.36 mm
            // in the 3 runs with fresh vision (≤ 2 % hold ticks) and up to 0.95 mm with
            // 6–16 % holds: held to 2.5 mm (2.6× that, few runs); 0.35–14.5 mm over all of
            // them (hold ticks 1–53 % of the commands), held to 3× the worst, 45 mm.
            let rms = num(&s, "servo_rms_mm");
            let fresh = num(&servo["safety"], "hold_ticks") <= 0.02 * num(servo, "commands_sent");
            if fresh {
                assert!(rms.is_finite() && rms < 2.5, "{s}");
            } else {
                eprintln!("vision was stale at times (holds): servo_rms_mm {rms:.1} held to 45 mm");
                assert!(rms.is_finite() && rms < 45.0, "{s}");
            }
            // The 6 s run passes the settling window: the true (sim) error is measured.
            assert!(s["servo_rms_mm"].is_number(), "{s}");
            // The demo's safety events are the command limits that bit (the approach is
            // speed-limited); watchdog holds are counted apart, as hold ticks and holds
            // sent, and never as commands.
            let safety = &servo["safety"];
            let limits = num(safety, "speed_limited") + num(safety, "workspace_limited");
            assert_eq!(num(servo, "safety_events"), limits, "{s}");
            assert!(limits > 0.0, "the approach is speed-limited: {s}");
            assert_eq!(num(servo, "holds_sent"), num(safety, "hold_ticks"), "{s}");
            assert_eq!(num(safety, "non_finite"), 0.0, "{s}");
        }
    }
    no_servo_runs_the_demo_without_the_gantry();
}

/// Sequential with the runs above (one demo at a time on a 2-core machine). With ten
/// free markers: the three hands and seven on the rings around them.
fn no_servo_runs_the_demo_without_the_gantry() {
    let s = demo(3, 2.5, &["--no-servo", "--markers", "10"]);
    assert_eq!(s["markers"], 10, "{s}");
    assert!(s["servo"].is_null(), "{s}");
    assert!(s["servo_rms_mm"].is_null(), "{s}");
    tracking_is_right(&s, 3);
    assert_eq!(s["shm_leftovers"], 0, "{s}");
}

/// The free markers were tracked, against the scene's truth: enough samples to mean
/// something, almost none missed (no track within 20 mm: those are left out of the RMS,
/// so the RMS alone could not fail), no identity swapped, the error small.
fn tracking_is_right(s: &serde_json::Value, cameras: usize) {
    let a = &s["accuracy"];
    let samples = num(a, "free_samples");
    // 3 or more markers per fused set; a 2.5 s run fuses ~200 sets after its warm-up.
    assert!(
        samples >= 50.0 * num(s, "markers"),
        "{cameras} cameras: too few samples: {a}"
    );
    // With two cameras a marker hidden in either view cannot be triangulated: debug runs
    // missed 0–2.8 % (0/1053, 8/603, 17/603); held to 10 %. With three or four, 2 %.
    // Those runs saw the scene at the machine's uptime; one CI run fell on a stretch where
    // two markers shared epipolar planes for long (45–80 missed of ~600, with as many
    // ghosts). The demo's scene now starts with the run: 11 debug 2-camera runs, 6 of them
    // three at a time, missed 0 of ~600 with 0 ghosts.
    let missed_share = if cameras == 2 { 0.10 } else { 0.02 };
    assert!(
        num(a, "missed") <= missed_share * samples,
        "{cameras} cameras: markers missed: {a}"
    );
    // No identity swap: a marker's track may change its ID only after it was lost (a
    // missed sample; a new track then picks it up), never while it is seen. Release
    // runs: 0 switches, 0 missed; a debug 2-camera run on CI: 1 switch after 8 missed.
    // With only two cameras a ghost pair (two markers near one epipolar line, which no
    // third camera can refute) can hand a track the other marker's point while both are
    // seen: 1 switch with 0 missed in 3 of ~30 debug 2-camera runs in stop 27 (CI and
    // local, the same at the previous stop's code: 1 of 8 there, 18 missed) — a
    // correspondence limit of two-camera rigs (issue #16), allowed once per run here.
    let spare = if cameras == 2 { 1.0 } else { 0.0 };
    assert!(
        num(a, "id_switches") <= num(a, "missed") + spare,
        "{cameras} cameras: {a}"
    );
    // 3–4 cameras: RMS 0.25–0.92 mm over 6 release runs, 0.13–1.69 mm over 56 debug runs
    // of tests/bounds/runs.sh on a loaded VM; 3 mm is 1.8× the worst. Two cameras
    // triangulate less well (depth along the baseline): 0.18–3.18 mm in debug runs;
    // held to 6 mm (1.9×).
    let rms = num(s, "rms_error_mm");
    let rms_bound = if cameras == 2 { 6.0 } else { 3.0 };
    assert!(rms > 0.0 && rms < rms_bound, "{cameras} cameras: {s}");
    assert!(
        num(s, "frames_complete") + num(s, "frames_partial") >= 50.0,
        "{cameras} cameras: {s}"
    );
}

#[test]
fn bad_demo_options_are_refused_clearly() {
    let out = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args(["demo", "--cameras", "17"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("--cameras 17") && err.contains("2 to 16"),
        "{err}"
    );
    for bad in ["0", "49"] {
        let out = Command::new(env!("CARGO_BIN_EXE_ocellus"))
            .args(["demo", "--markers", bad])
            .output()
            .unwrap();
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            err.contains(&format!("--markers {bad}")) && err.contains("1 to 48"),
            "{err}"
        );
    }
}

//! `ocellus servo cartesian` through the real pipeline (sim world → capture processes →
//! fusion → servo → gantry): short open- and closed-loop runs on a static target with a
//! deliberately wrong registration (1° and 5 mm). Closed loop must remove most of the
//! registration error, open loop keeps it. Thresholds are loose (a loaded 2-core VM);
//! the measured figures are in `docs/SERVO.md`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::Command;

fn run(mode: &str, dir: &std::path::Path) -> serde_json::Value {
    run_target(mode, "static", "8", dir)
}

fn run_target(mode: &str, target: &str, seconds: &str, dir: &std::path::Path) -> serde_json::Value {
    let summary = dir.join(format!("{mode}_{target}.json"));
    let out = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args([
            "servo",
            "cartesian",
            "--mode",
            mode,
            "--target",
            target,
            "--seconds",
            seconds,
            "--cameras",
            "3",
            "--camera-rate-hz",
            "50",
            "--registration-error-deg",
            "1",
            "--registration-error-mm",
            "5",
            "--summary",
        ])
        .arg(&summary)
        .arg("--plots")
        .arg(dir.join("plots"))
        .env("RUST_LOG", "warn")
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{mode}: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    eprintln!("{mode} {target}: {s}");
    // Values, not the presence of always-written keys. Settling may not happen (open
    // loop keeps its registration error), so it is null or a time within the run.
    for key in [
        "rms_tracking_error_mm",
        "steady_state_error_mm",
        "loop_jitter_us_p99",
        "safety_events",
    ] {
        let v = s[key].as_f64();
        assert!(
            v.is_some_and(|v| v.is_finite() && v >= 0.0),
            "{mode}: {key}: {s}"
        );
    }
    let settling = &s["settling_time_s"];
    assert!(
        settling.is_null() || settling.as_f64().is_some_and(|t| (0.0..=20.0).contains(&t)),
        "{mode}: {s}"
    );
    assert!(
        s["loop_ticks"].as_u64().is_some_and(|n| n > 0),
        "{mode}: {s}"
    );
    for plot in ["error", "paths"] {
        let svg =
            std::fs::read_to_string(dir.join(format!("plots/{mode}_{target}_{plot}.svg"))).unwrap();
        assert!(svg.contains("<polyline"), "{mode} {plot} plot has no line");
    }
    assert_eq!(s["shm_leftovers"], 0, "{mode}: {s}");
    s
}

#[test]
fn closed_loop_removes_the_registration_error_that_open_loop_keeps() {
    let dir = tempfile::tempdir().unwrap();
    let open = run("open", dir.path());
    let closed = run("closed", dir.path());
    let f = |s: &serde_json::Value, k: &str| s[k].as_f64().unwrap();
    // The registration in use is ~5 mm off at the target: open loop inherits it.
    let reg = f(&open["registration"], "used_error_at_centre_mm");
    assert!(
        (4.0..7.0).contains(&reg),
        "registration error in use {reg} mm"
    );
    let (o, c) = (
        f(&open, "steady_state_error_mm"),
        f(&closed, "steady_state_error_mm"),
    );
    assert!(
        o > 3.0,
        "open-loop steady state {o} mm (the registration error is ~5 mm)"
    );
    // The goal is ≤ 1 mm; 2 mm leaves room for a loaded machine.
    assert!(c < 2.0, "closed-loop steady state {c} mm");
    assert!(c < 0.5 * o, "closed {c} mm vs open {o} mm");
    for s in [&open, &closed] {
        // The loop runs its 8 s × 50 Hz ticks whatever the load (its rate is a bench
        // figure, not a test's).
        assert_eq!(s["loop_ticks"].as_u64(), Some(400), "{s}");
        // Every command came from fresh data: after the run the gantry took commands.
        assert!(s["commands_sent"].as_u64().unwrap() > 100, "{s}");
    }
}

#[test]
fn closed_loop_follows_a_moving_target_and_open_loop_keeps_its_registration_error() {
    let dir = tempfile::tempdir().unwrap();
    let open = run_target("open", "circle", "10", dir.path());
    let closed = run_target("closed", "circle", "10", dir.path());
    let f = |s: &serde_json::Value, k: &str| s[k].as_f64().unwrap();
    for s in [&open, &closed] {
        // The target moved as the circle says: 0.1 m radius in 10 s is 62.8 mm/s, over
        // the loop's 500 ticks of 20 ms plus any it skipped when late (627 mm measured
        // with none skipped). ±10 %.
        let travel = f(s, "target_travel_mm");
        let loop_s = (500.0 + f(s, "loop_skipped_ticks")) * 0.02;
        let expected = 2.0 * std::f64::consts::PI * 100.0 / 10.0 * loop_s;
        assert!(
            (travel - expected).abs() < 0.1 * expected,
            "target travel {travel} mm, expected {expected:.0} mm: {s}"
        );
        assert_eq!(s["loop_ticks"].as_u64(), Some(500), "{s}");
        assert!(s["commands_sent"].as_u64().unwrap() > 100, "{s}");
    }
    // Closed loop follows it to well under the ~5 mm registration error open loop keeps.
    // The steady state (last 2 s) is the robust figure: hold ticks on a loaded machine
    // (stale vision) lift the whole-run RMS (docs/SERVO.md, run A), not the end.
    let (o, c) = (
        f(&open, "steady_state_error_mm"),
        f(&closed, "steady_state_error_mm"),
    );
    // Closed 0.25–0.41 mm, open 5.9–6.2 mm over 8 runs of tests/bounds/runs.sh (debug,
    // loaded 2-core VM): closed held to 3× its worst, open to half its best.
    assert!(o > 3.0, "open-loop steady state {o} mm");
    assert!(c < 1.25, "closed-loop steady state {c} mm");
    assert!(c < 0.5 * o, "closed {c} mm vs open {o} mm");
}

//! `ocellus servo quadrotor` through the real pipeline: the sim world's vehicle seen by
//! the synthetic cameras, tracked by fusion as a rigid body, flown by the PX4-style
//! cascade over the sim link. Thresholds are loose (a loaded 2-core VM, debug build);
//! the measured figures are in docs/QUADROTOR.md.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::Mutex;

use ocellus_engine::servo::quadrotor::experiment::{QuadrotorOptions, run_quadrotor};

/// The two tests each start four or five processes: run them one at a time.
static SERIAL: Mutex<()> = Mutex::new(());

fn options(name: &str) -> QuadrotorOptions {
    let mut o = QuadrotorOptions::new(env!("CARGO_BIN_EXE_ocellus").into());
    o.name = format!("{name}_{}", std::process::id());
    o
}

#[test]
fn hovers_through_the_pipeline_and_a_killed_camera_does_not_destabilise_it() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dir = tempfile::tempdir().unwrap();
    let mut o = options("quad_hover");
    o.cameras = 4;
    o.seconds = 11.0;
    o.kill_camera_at_s = Some(7.5);
    o.summary = Some(dir.path().join("summary.json"));
    o.plots = Some(dir.path().join("plots"));
    let s = run_quadrotor(&o).unwrap();
    let v = &s.vehicles[0];
    println!("{}", serde_json::to_string_pretty(&s).unwrap());
    assert!(v.hover_samples > 100, "{v:?}");
    // Goal 20 mm; twice that on a loaded machine still means a stable hover.
    assert!(v.hover_rms_mm < 40.0, "hover RMS {} mm", v.hover_rms_mm);
    let k = v.kill_camera.unwrap();
    assert!(k.max_after_mm < 100.0, "after the camera kill: {k:?}");
    assert!(!v.landed && v.touchdowns == 0, "{v:?}");
    assert_eq!(v.safety.landings, 0, "{:?}", v.safety);
    assert_eq!(v.safety.autopilot_failsafes, 0, "{:?}", v.safety);
    assert_eq!(s.shm_leftovers, 0);
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).unwrap())
            .unwrap();
    // The file says what the run measured (not only that the keys exist).
    let j = &json["vehicles"][0];
    // (serde_json's float parsing may differ in the last bit: not an exact compare.)
    let written = j["hover_rms_mm"].as_f64().unwrap();
    assert!(
        (written - v.hover_rms_mm).abs() <= 1e-9 * v.hover_rms_mm.abs(),
        "{j}"
    );
    assert_eq!(j["landed"].as_bool(), Some(false), "{j}");
    assert!(j["safety_events"].as_u64().is_some(), "{j}");
    // No gust in this run: no recovery to report.
    assert!(j["gust_recovery_s"].is_null(), "{j}");
    for f in ["quadrotor_position.svg", "quadrotor_error.svg"] {
        let svg = std::fs::read_to_string(dir.path().join("plots").join(f)).unwrap();
        assert!(svg.starts_with("<?xml") && svg.contains("vehicle 0"), "{f}");
    }
}

#[test]
fn all_cameras_lost_hovers_then_lands() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut o = options("quad_lost");
    o.cameras = 3;
    o.seconds = 13.0;
    o.lose_cameras_at_s = Some(6.0);
    let s = run_quadrotor(&o).unwrap();
    let v = &s.vehicles[0];
    println!("{}", serde_json::to_string_pretty(&s).unwrap());
    assert!(v.landed, "{v:?}");
    assert_eq!(v.touchdowns, 1, "{v:?}");
    assert!(v.touchdown_speed_m_s < 1.0, "{v:?}");
    assert_eq!(v.safety.landings, 1, "{:?}", v.safety);
    assert!(v.safety.stale > 0, "{:?}", v.safety);
    // Hovered on the last estimate for the timeout, then released to the autopilot.
    let released = v.released_at_s.unwrap();
    assert!(
        released > 6.0 + o.land_after_s - 0.2 && released < 6.0 + o.land_after_s + 1.0,
        "released at {released}"
    );
    assert!(v.ticks.safe_commands >= 80, "{:?}", v.ticks);
    assert_eq!(s.shm_leftovers, 0);
}

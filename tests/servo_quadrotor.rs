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
    // 3.8–6.1 mm hover RMS, 3.4–5.3 mm largest error after the kill, over 15 runs of
    // tests/bounds/runs.sh (debug, loaded 2-core VM); held to 3× the worst.
    assert!(v.hover_rms_mm < 18.0, "hover RMS {} mm", v.hover_rms_mm);
    let k = v.kill_camera.unwrap();
    assert!(k.max_after_mm < 16.0, "after the camera kill: {k:?}");
    // docs/QUADROTOR.md: the error after the kill is no larger than before (the hover
    // is still settling before it): after/before 0.41–0.68 over 16 runs.
    assert!(
        k.rms_after_mm <= k.rms_before_mm,
        "after the camera kill: {k:?}"
    );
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
    // Hovered on the last estimate for the whole timeout, then released to the
    // autopilot: never earlier (the last frames exposed before the cut may be up to a
    // few frame periods old, hence 0.2 s). How much later depends on the machine's load
    // (a late tick), so there is no upper bound here; `landed` says it happened.
    let released = v.released_at_s.unwrap();
    assert!(
        released > 6.0 + o.land_after_s - 0.2,
        "released at {released} s, before the {} s timeout",
        o.land_after_s
    );
    assert!(v.ticks.safe_commands >= 80, "{:?}", v.ticks);
    assert_eq!(s.shm_leftovers, 0);
}

#[test]
fn two_vehicles_fly_the_waypoint_tour_and_recover_from_a_gust() {
    let _serial = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let mut o = options("quad_tour");
    o.cameras = 4;
    o.vehicles = 2;
    o.seconds = 25.0;
    o.waypoints = true;
    o.gust_n = Some(1.0);
    let s = run_quadrotor(&o).unwrap();
    println!("{}", serde_json::to_string_pretty(&s).unwrap());
    assert_eq!(s.vehicles.len(), 2);
    // Over 9 runs of tests/bounds/runs.sh (debug, loaded 2-core VM), px4-default / stiff:
    // tour RMS 30–39 / 28–37 mm, gust peak 177–210 / 125–140 mm, recovery 5.9–6.9 /
    // 3.4–3.5 s, hover RMS 6.2–8.2 / 2.4–5.0 mm, with 0–32 safe-command entries (stale
    // vision). The accuracy bounds are 3× the worst of the two. A machine so loaded that
    // vision went stale more often than that may fail to recover within the 8 s window
    // (docs/QUADROTOR.md: one such run, 58 entries, 457 mm peak): then the figures are
    // reported, and only flying safely is asserted.
    const MOST_SAFE_ENTRIES_SEEN: u64 = 32;
    let fresh = s
        .vehicles
        .iter()
        .all(|v| v.safety.safe_entries <= MOST_SAFE_ENTRIES_SEEN);
    for v in &s.vehicles {
        let name = format!("vehicle {} ({})", v.vehicle, v.gains);
        assert!(v.hover_samples > 100, "{v:?}");
        assert!(!v.landed && v.touchdowns == 0, "{v:?}");
        assert_eq!(v.safety.autopilot_failsafes, 0, "{name}: {:?}", v.safety);
        let (tour, peak) = (v.tour_rms_mm.unwrap(), v.gust_peak_mm.unwrap());
        // The gust pushed it, whatever the load.
        assert!(peak > 50.0, "{name}: gust peak {peak} mm");
        if !fresh {
            eprintln!(
                "{name}: vision went stale {} times (more than the {MOST_SAFE_ENTRIES_SEEN} \
                 of any measured run): tour {tour:.0} mm, peak {peak:.0} mm, recovery {:?} s, \
                 hover {:.1} mm reported, not bounded",
                v.safety.safe_entries, v.gust_recovery_s, v.hover_rms_mm
            );
            continue;
        }
        assert!(tour < 120.0, "{name}: tour RMS {tour} mm");
        assert!(
            v.hover_rms_mm < 25.0,
            "{name}: hover RMS {} mm",
            v.hover_rms_mm
        );
        assert!(peak < 630.0, "{name}: gust peak {peak} mm");
        // Back within 2 cm for good inside the 8 s window (null otherwise, by definition).
        assert!(v.gust_recovery_s.is_some(), "{name}: not recovered: {v:?}");
    }
    if fresh {
        // The stiffer vehicle 1 is pushed less far and is back sooner than PX4's defaults
        // (docs: 141 vs 179 mm, 3.5 vs 5.9 s; 9 runs here, each: 125–140 vs 177–210 mm,
        // 3.4–3.5 vs 5.9–6.9 s).
        let (px4, stiff) = (&s.vehicles[0], &s.vehicles[1]);
        assert!(
            stiff.gust_recovery_s.unwrap() < px4.gust_recovery_s.unwrap(),
            "recovery: stiff {:?} s vs px4-default {:?} s",
            stiff.gust_recovery_s,
            px4.gust_recovery_s
        );
        assert!(
            stiff.gust_peak_mm.unwrap() < px4.gust_peak_mm.unwrap(),
            "stiff {:?} mm vs px4-default {:?} mm",
            stiff.gust_peak_mm,
            px4.gust_peak_mm
        );
    }
    assert_eq!(s.shm_leftovers, 0);
}

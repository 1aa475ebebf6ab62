//! `ocellus bench latency` as a user runs it (docs/LATENCY.md): on the demo rig with a
//! known, fixed readout delay, every onset of the sim LED is found in the frames and the
//! tracks, the first frame's exposure phase
//! lies within one trigger period of the onset, its readout is the rig's (half the
//! exposure plus the readout latency, never less), and the p50s match what the rig
//! predicts within one period. A real LED's bad port, a missing line or rig, and a sim
//! rig without an LED are refused before anything starts.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::Command;

use serde_json::Value;

const READOUT_US: f64 = 6000.0;

fn bench(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args(["bench", "latency"])
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn onsets_are_accounted_for_on_a_rig_with_a_known_readout_delay() {
    let out = bench(&[
        "--seconds",
        "8",
        "--cameras",
        "3",
        "--readout-us",
        &READOUT_US.to_string(),
        "--json",
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let r: Value = serde_json::from_str(&stdout).unwrap();
    eprintln!("{r:#}");
    let f = |v: &Value| v.as_f64().unwrap();
    let n = |v: &Value| v.as_u64().unwrap();
    let period = f(&r["expected"]["period_us"]);
    let exposure = f(&r["exposure_us"]);
    assert_eq!(f(&r["readout_latency_us"]), READOUT_US);
    // 8 s at one pulse per 0.5 s: every onset found in the tracks and in a frame.
    let pulses = n(&r["pulses"]);
    assert!(pulses >= 12, "{r}");
    assert!(n(&r["tracked"]) + 1 >= pulses, "{r}");
    assert!(n(&r["framed"]) + 1 >= pulses, "{r}");
    assert!(n(&r["missed"]) <= 1, "{r}");
    // Another marker seldom crosses the LED's image (never counted as the LED).
    assert!(n(&r["stray_frames"]) <= 3, "{r}");
    // The first frame that shows it was exposed after the onset, within a period (the
    // onset falls anywhere in the trigger period): its phase is P/2 on the median. A
    // frame attributed to the wrong pulse or to stray light would be off by periods.
    let phase = &r["frame_split_us"]["exposure_phase"];
    assert!(f(&phase["max"]) <= period + 50.0, "{phase}");
    assert!(
        (f(&phase["p50"]) - period / 2.0).abs() < period * 0.35,
        "{phase}"
    );
    // Mid-exposure → published: half the exposure and the fixed readout delay, plus the
    // rendering and the publish (never less, and far less than a period more).
    let readout = &r["frame_split_us"]["readout"];
    let floor = exposure / 2.0 + READOUT_US;
    assert!(f(&readout["p50"]) >= floor, "{readout}");
    assert!(f(&readout["p50"]) < floor + period, "{readout}");
    // Every split stage is a positive delay, and the tracks come after the frames.
    let s = &r["tracks_split_us"];
    for stage in ["readout", "transport", "detection", "fusion", "output"] {
        assert!(f(&s[stage]["p50"]) >= 1.0, "{stage}: {s}");
    }
    assert!(f(&r["onset_to_tracks_us"]["p50"]) > f(&r["onset_to_frame_us"]["p50"]));
    assert!(f(&r["onset_to_output_us"]["p50"]) >= f(&r["onset_to_tracks_us"]["p50"]));
    // The NatNet stage: every tracked onset's frame reached the bench's NatNet client,
    // after its tracks message was sent.
    let natnet = &r["natnet"];
    assert!(n(&natnet["missed"]) <= 1, "{natnet}");
    assert!(
        n(&natnet["onset_to_frame_us"]["count"]) + 1 >= n(&r["tracked"]),
        "{natnet}"
    );
    assert!(f(&natnet["tracks_to_frame_us"]["p50"]) >= 1.0, "{natnet}");
    assert!(
        f(&natnet["onset_to_frame_us"]["p50"]) >= f(&r["onset_to_tracks_us"]["p50"]),
        "{natnet}"
    );
    // What the rig predicts, within one trigger period.
    assert_eq!(
        r["expected"]["p50_within_one_period"], true,
        "{}",
        r["expected"]
    );
    assert_eq!(f(&r["switch_uncertainty_us"]), 0.0);
}

#[test]
fn a_real_led_that_cannot_be_used_is_refused_before_anything_starts() {
    let rig = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/examples/rigs/synthetic4/rig.toml"
    );
    for (args, says) in [
        (
            vec![
                "--led",
                "serial:/dev/null:dtr",
                "--rig",
                rig,
                "--led-pixel",
                "cam_a:10,10",
            ],
            "/dev/null (dtr): cannot open it as a serial port",
        ),
        (
            vec!["--led", "serial:/dev/ttyUSB9", "--rig", rig],
            "name the line",
        ),
        (vec!["--led", "serial:/dev/ttyUSB9:dtr"], "give --rig"),
        (vec!["--rig", rig], "has no LED entity"),
        (vec!["--led-pixel", "cam_a:ten,10"], "--led-pixel"),
        (vec!["--seconds", "0"], "seconds"),
    ] {
        let out = bench(&args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} succeeded");
        assert!(
            stderr.contains(says),
            "{args:?}: wanted {says:?} in\n{stderr}"
        );
    }
}

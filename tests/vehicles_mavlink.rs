//! A vehicle in `pose` mode against pymavlink playing the autopilot, on a live `ocellus demo
//! --mavlink-pose udpout:127.0.0.1:PORT` (docs/VEHICLES.md):
//!
//! - every ODOMETRY pymavlink decodes is the demo body's pose of the tracks message with
//!   the same exposure stamp, converted to NED/FRD (position to 1e-5 m, attitude to 0.01°),
//!   in `MAV_FRAME_LOCAL_FRD` with a body-FRD child frame, estimator VISION, a covariance
//!   from the fit, no reset;
//! - at 50 Hz by the stamps (every second 100 Hz frame set);
//! - our HEARTBEAT is a GCS's (255/190) at 1 Hz; TIMESYNC requests are answered with
//!   CLOCK_MONOTONIC (the vehicle's own clock on this host brackets the reply);
//! - an intruder on another port impersonating the autopilot (system 1: armed HEARTBEATs,
//!   TIMESYNC requests) gets nothing back, and the summary counts its datagrams as
//!   foreign and none of its heartbeats as the vehicle's;
//! - the summary has the vehicle's counters and `latency_us.exposure_to_body`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::collections::HashMap;
use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::tracks::{DemoTracks, angle_deg, wait_within};
use nalgebra::{Matrix3, Rotation3, UnitQuaternion};
use ocellus_engine::wire::{POSE_KABSCH, POSE_RAYS, TracksMessage};
use serde_json::Value;

fn num(v: &Value) -> f64 {
    match v {
        Value::String(s) if s == "NaN" => f64::NAN,
        other => other
            .as_f64()
            .unwrap_or_else(|| panic!("not a number: {other}")),
    }
}

/// `q_ned_frd = q_ned_enu · q_enu_flu · q_flu_frd`, worked out here from the two axis
/// permutations (docs/INTERFACES.md), not with the crate's own helpers.
fn ned_frd(q_enu_flu: [f64; 4]) -> [f64; 4] {
    let ned_enu = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        Matrix3::new(0.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, -1.0),
    ));
    let flu_frd = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        Matrix3::new(1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, -1.0),
    ));
    let [w, x, y, z] = q_enu_flu;
    let q = UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(w, x, y, z));
    let r = ned_enu * q * flu_frd;
    [r.w, r.i, r.j, r.k]
}

#[test]
#[cfg_attr(
    not(python_peers),
    ignore = "needs the Python peers: pip install -r tests/python/requirements.txt"
)]
fn pymavlink_vehicle_gets_the_demo_body_as_external_vision() {
    let Some(python) = common::python_peer("vehicles_mavlink", &["pymavlink"]) else {
        return;
    };
    let port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let dir = tempfile::tempdir().unwrap();
    // The vehicle first: it listens, as PX4 SITL does.
    let vehicle_out = dir.path().join("vehicle.json");
    let mut vehicle = python
        .command("mavlink_vehicle.py")
        .args(["--port", &port.to_string(), "--seconds", "8"])
        .stdout(std::fs::File::create(&vehicle_out).unwrap())
        .stderr(std::fs::File::create(dir.path().join("vehicle.err")).unwrap())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let summary_path = dir.path().join("summary.json");
    let mut demo = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args(["demo", "--seconds", "14", "--no-servo", "--summary"])
        .arg(&summary_path)
        .args(["--mavlink-pose", &format!("udpout:127.0.0.1:{port}")])
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.path().join("demo.log")).unwrap())
        .spawn()
        .unwrap();
    let recorder = DemoTracks::record(demo.id());
    let Some(vehicle_status) = wait_within(&mut vehicle, Duration::from_secs(90)) else {
        let _ = demo.kill();
        panic!("the pymavlink vehicle did not finish within 90 s");
    };
    let demo_status = demo.wait().unwrap();
    let tracks: Vec<TracksMessage> = recorder.finish();
    let log = std::fs::read_to_string(dir.path().join("demo.log")).unwrap_or_default();
    assert!(demo_status.success(), "demo failed:\n{log}");
    assert!(
        vehicle_status.success(),
        "vehicle failed: {}",
        std::fs::read_to_string(dir.path().join("vehicle.err")).unwrap_or_default()
    );
    let got: Value = serde_json::from_str(&std::fs::read_to_string(&vehicle_out).unwrap())
        .unwrap_or_else(|e| panic!("vehicle output: {e}"));
    assert!(got.get("error").is_none(), "{got}");

    // ODOMETRY ↔ the tracks message with its exposure stamp.
    let by_stamp: HashMap<u64, &TracksMessage> = tracks
        .iter()
        .map(|t| (t.stamps.exposure_ns / 1000, t))
        .collect();
    let odometry = got["odometry"].as_array().unwrap();
    assert!(
        odometry.len() > 300,
        "{} ODOMETRY in 8 s (50 Hz expected)",
        odometry.len()
    );
    assert!(got["vpe"].as_array().unwrap().is_empty(), "ODOMETRY only");
    let mut matched = 0;
    let mut stamps = Vec::new();
    for o in odometry {
        let t_us = o["time_usec"].as_u64().unwrap();
        stamps.push(t_us);
        assert_eq!(o["frame_id"], 20, "MAV_FRAME_LOCAL_FRD: {o}");
        assert_eq!(o["child_frame_id"], 12, "MAV_FRAME_BODY_FRD: {o}");
        assert_eq!(o["estimator_type"], 2, "MAV_ESTIMATOR_TYPE_VISION: {o}");
        assert_eq!(o["reset_counter"], 0, "the demo body never jumps: {o}");
        for k in ["vx", "vy", "vz", "rollspeed", "pitchspeed", "yawspeed"] {
            assert!(num(&o[k]).is_nan(), "{k} is unknown, sent as NaN: {o}");
        }
        let cov: Vec<f64> = o["pose_covariance"]
            .as_array()
            .unwrap()
            .iter()
            .map(num)
            .collect();
        let (px, py, pz) = (cov[0], cov[6], cov[11]);
        assert!(
            (0.999e-6..1e-3).contains(&px) && px == py && py == pz,
            "{cov:?}"
        );
        assert!(
            cov[15] > 0.0 && cov[15] == cov[18] && cov[18] == cov[20],
            "{cov:?}"
        );
        assert_eq!(cov[1], 0.0, "no cross terms: {cov:?}");
        let Some(msg) = by_stamp.get(&t_us) else {
            continue; // a message the recorder's subscription lost
        };
        let b = msg.bodies().iter().find(|b| b.id == 1).unwrap();
        assert!(
            b.method == POSE_KABSCH || b.method == POSE_RAYS,
            "a pose that was not measured was sent: method {}",
            b.method
        );
        let [x, y, z] = b.position;
        for (k, want) in [("x", y), ("y", x), ("z", -z)] {
            let g = num(&o[k]);
            assert!(
                (g - want).abs() < 1e-5,
                "{k}: sent {g}, tracks say {want} (NED)"
            );
        }
        let q: Vec<f64> = o["q"].as_array().unwrap().iter().map(num).collect();
        let a = angle_deg([q[0], q[1], q[2], q[3]], ned_frd(b.quaternion));
        assert!(a < 0.01, "attitude off by {a}° from the tracks'");
        assert!(q[0] >= 0.0, "w ≥ 0: {q:?}");
        matched += 1;
    }
    assert!(
        matched * 10 >= odometry.len() * 9,
        "only {matched} of {} ODOMETRY matched a recorded tracks message",
        odometry.len()
    );

    // 50 Hz by the stamps: every second 100 Hz set.
    stamps.sort_unstable();
    let mut gaps: Vec<u64> = stamps.windows(2).map(|w| w[1] - w[0]).collect();
    gaps.sort_unstable();
    let median = gaps[gaps.len() / 2];
    assert!(
        (19_500..=20_500).contains(&median),
        "median spacing {median} µs"
    );
    let span_s = (stamps[stamps.len() - 1] - stamps[0]) as f64 * 1e-6;
    let rate = (stamps.len() - 1) as f64 / span_s;
    assert!((45.0..=50.5).contains(&rate), "{rate:.1} Hz");

    // Our HEARTBEAT: a GCS's, at 1 Hz.
    let hbs = got["heartbeats"].as_array().unwrap();
    assert!(hbs.len() >= 7, "{} heartbeats in 8 s", hbs.len());
    for h in hbs {
        assert_eq!(
            (h["src_system"].as_u64(), h["src_component"].as_u64()),
            (Some(255), Some(190))
        );
        assert_eq!(h["type"], 6, "MAV_TYPE_GCS");
    }

    // TIMESYNC: answered with CLOCK_MONOTONIC, which the vehicle's clock brackets.
    let replies = got["timesync_replies"].as_array().unwrap();
    let sent = got["timesync_sent"].as_u64().unwrap();
    assert!(
        replies.len() as u64 + 2 >= sent && sent >= 14,
        "{} of {sent}",
        replies.len()
    );
    for r in replies {
        let (tc1, ts1, at) = (
            r["tc1"].as_i64().unwrap(),
            r["ts1"].as_i64().unwrap(),
            r["received_ns"].as_i64().unwrap(),
        );
        assert!(ts1 <= tc1 && tc1 <= at, "tc1 {tc1} outside [{ts1}, {at}]");
    }

    // The intruder: nothing back, every datagram counted, none believed.
    assert_eq!(got["intruder_received"], 0, "the intruder got answers");
    let intruder_sent = got["intruder_sent"].as_u64().unwrap();
    assert!(intruder_sent >= 40, "{intruder_sent}");
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(&summary_path).unwrap()).unwrap();
    let v = &summary["vehicles"][0];
    assert_eq!(v["name"], "body", "{summary}");
    assert_eq!(v["kind"], "mavlink");
    let c = &v["vehicle"];
    assert_eq!(c["foreign_datagrams"].as_u64(), Some(intruder_sent), "{c}");
    let hb_sent = got["heartbeats_sent"].as_u64().unwrap();
    let hb_got = c["vehicle_heartbeats"].as_u64().unwrap();
    assert!(
        hb_got >= hb_sent.saturating_sub(1) && hb_got <= hb_sent,
        "{hb_got} of {hb_sent}"
    );
    assert_eq!(
        c["vehicle_armed"], false,
        "an intruder's armed heartbeat was believed"
    );
    let answered = c["timesync_replies"].as_u64().unwrap();
    assert!(
        answered >= replies.len() as u64 && answered <= sent,
        "{answered}: {c}"
    );
    assert!(c["poses_sent"].as_u64().unwrap() >= odometry.len() as u64);
    assert_eq!(c["non_finite"], 0);
    assert!(summary["outputs"].as_array().unwrap().is_empty());
    for k in ["exposure_to_body", "tracks_to_body"] {
        let l = &summary["latency_us"][k];
        assert!(l["count"].as_u64().unwrap() > 300, "{k}: {l}");
        assert!(l["p50"].as_f64().unwrap() > 0.0, "{k}: {l}");
    }
    assert!(
        summary["latency_us"]["exposure_to_body"]["p50"]
            .as_f64()
            .unwrap()
            > summary["latency_us"]["tracks_to_body"]["p50"]
                .as_f64()
                .unwrap()
    );
}

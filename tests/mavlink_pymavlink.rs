//! The MAVLink link against an independent decoder: pymavlink (the reference
//! implementation's Python generator) receives what `ocellus_control::mavlink_link` sends over
//! UDP and prints every decoded field; each is checked against values worked out by
//! hand from the MAVLink spec and our frame conventions (ENU/FLU → NED/FRD).
//!
//! Roles: the Rust link listens (`udpin:127.0.0.1:0`); `tests/python/mavlink_decode.py`
//! plays the vehicle (system 1, component 1), heartbeats until answered, then decodes.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::f64::consts::FRAC_PI_2;
use std::time::{Duration, Instant};

use nalgebra::{UnitQuaternion, Vector3};
use ocellus_clock::ManualClock;
use ocellus_control::actuator::Actuator;
use ocellus_control::attitude::AttitudeCommand;
use ocellus_control::mavlink_link::{
    AttitudeTargetConfig, MavlinkAttitude, MavlinkConfig, MavlinkLink, MocapPose, VisionConfig,
    VisionMessage, VisionPoseSender,
};
use serde_json::Value;

fn f(v: &Value) -> f64 {
    match v {
        Value::String(s) if s == "NaN" => f64::NAN,
        other => other
            .as_f64()
            .unwrap_or_else(|| panic!("not a number: {other}")),
    }
}

fn close(got: &Value, want: f64, what: &str) {
    let g = f(got);
    assert!(
        (g - want).abs() <= 1e-6 * want.abs().max(1.0),
        "{what}: pymavlink decoded {g}, expected {want}"
    );
}

#[test]
#[cfg_attr(
    not(python_peers),
    ignore = "needs the Python peers: pip install -r tests/python/requirements.txt"
)]
fn pymavlink_decodes_heartbeat_attitude_target_odometry_and_vision_estimate() {
    let Some(python) = common::python_peer("mavlink_pymavlink", &["pymavlink"]) else {
        return;
    };
    // 98.765 s after boot on the link's clock.
    let clock = ManualClock::new(98_765_000_000);
    let cfg = MavlinkConfig::default(); // 255 / 190, MAV_TYPE_GCS
    let link = MavlinkLink::open(&"udpin:127.0.0.1:0".parse().unwrap(), cfg, &clock).unwrap();
    let port = link.local_addr().unwrap().port().to_string();
    let peer = std::thread::spawn(move || {
        python.run(
            "mavlink_decode.py",
            &[
                "--port".as_ref(),
                port.as_ref(),
                "--count".as_ref(),
                "3".as_ref(),
                "--timeout".as_ref(),
                "60".as_ref(),
            ],
        )
    });
    let mut fc = MavlinkAttitude::new(link, AttitudeTargetConfig::default());

    // Wait (bounded) for the peer's heartbeat: the udpin link learns where to reply.
    let deadline = Instant::now() + Duration::from_secs(60);
    while fc.link().vehicle_heartbeat().is_none() {
        assert!(
            Instant::now() < deadline && !peer.is_finished(),
            "no heartbeat from pymavlink"
        );
        fc.link_mut().service().unwrap();
        std::thread::sleep(Duration::from_millis(5));
    }
    let hb = *fc.link().vehicle_heartbeat().unwrap();
    assert_eq!((hb.system_id, hb.component_id), (1, 1));
    assert_eq!((hb.mav_type, hb.autopilot, hb.system_status), (2, 12, 3));

    // 1. SET_ATTITUDE_TARGET: nose north (ENU yaw 90° = NED heading 0), FLU roll 0.1,
    //    FLU pitch 0.2 (nose down) = FRD pitch −0.2, yaw rate 0.4 rad/s about up.
    fc.set_yaw_enu_rad(FRAC_PI_2).unwrap();
    fc.send(&AttitudeCommand {
        roll_rad: 0.1,
        pitch_rad: 0.2,
        yaw_rate_rad_s: 0.4,
        thrust: 0.55,
    })
    .unwrap(); // also sends our first HEARTBEAT

    // 2. ODOMETRY and 3. VISION_POSITION_ESTIMATE of one pose: level, nose east, at
    //    ENU (1, 2, 3) moving east 0.5 and up 0.1, stamped 1.5 s.
    let mut pose = MocapPose::new(
        1_500_000_000,
        Vector3::new(1.0, 2.0, 3.0),
        UnitQuaternion::identity(),
    );
    pose.velocity_enu_m_s = Some(Vector3::new(0.5, 0.0, 0.1));
    pose.position_variance_enu_m2 = Some(Vector3::new(1e-6, 4e-6, 9e-6));
    let mut odom = VisionPoseSender::new(VisionConfig::default()).unwrap();
    odom.reset(); // reset_counter 1
    assert!(odom.send(fc.link_mut(), &pose).unwrap());
    let mut vpe = VisionPoseSender::new(VisionConfig {
        message: VisionMessage::VisionPositionEstimate,
        ..VisionConfig::default()
    })
    .unwrap();
    assert!(vpe.send(fc.link_mut(), &pose).unwrap());

    let out = peer.join().unwrap();
    let msgs: Vec<Value> = out
        .lines()
        .filter(|l| l.starts_with('{'))
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let of = |t: &str| -> Vec<&Value> { msgs.iter().filter(|m| m["type"] == t).collect() };
    assert!(
        of("BAD_DATA").is_empty(),
        "frames pymavlink rejected:\n{out}"
    );
    for m in &msgs {
        // Every frame: MAVLink 2, from our ids.
        assert_eq!(m["mavlink2"], true, "{m}");
        assert_eq!(
            (m["src_system"].as_u64(), m["src_component"].as_u64()),
            (Some(255), Some(190)),
            "{m}"
        );
    }
    // Sequence numbers count up from 0 over everything we sent.
    let seqs: Vec<u64> = msgs.iter().map(|m| m["seq"].as_u64().unwrap()).collect();
    assert_eq!(seqs, (0..seqs.len() as u64).collect::<Vec<_>>(), "{out}");

    let hb = of("HEARTBEAT");
    assert_eq!(hb.len(), 1, "{out}");
    let h = &hb[0]["fields"];
    assert_eq!(h["type"], 6); // MAV_TYPE_GCS
    assert_eq!(h["autopilot"], 8); // MAV_AUTOPILOT_INVALID
    assert_eq!(h["system_status"], 4); // MAV_STATE_ACTIVE
    assert_eq!(h["mavlink_version"], 3);

    let sat = of("SET_ATTITUDE_TARGET");
    assert_eq!(sat.len(), 1, "{out}");
    assert_eq!(sat[0]["msg_id"], 82);
    let s = &sat[0]["fields"];
    assert_eq!(s["time_boot_ms"], 98_765);
    assert_eq!(
        (s["target_system"].as_u64(), s["target_component"].as_u64()),
        (Some(1), Some(1))
    );
    assert_eq!(s["type_mask"], 3); // roll and pitch body rates ignored
    // q = qy(θ) · qx(φ), φ = 0.1, θ = −0.2, heading 0 (half angles).
    let (ch, sh) = ((-0.1f64).cos(), (-0.1f64).sin()); // θ/2
    let (cr, sr) = (0.05f64.cos(), 0.05f64.sin()); // φ/2
    let want_q = [ch * cr, ch * sr, sh * cr, -sh * sr];
    for (i, w) in want_q.iter().enumerate() {
        close(&s["q"][i], *w, &format!("SET_ATTITUDE_TARGET.q[{i}]"));
    }
    close(&s["body_yaw_rate"], -0.4, "body_yaw_rate");
    close(&s["body_roll_rate"], 0.0, "body_roll_rate");
    close(&s["thrust"], 0.55, "thrust");

    let od = of("ODOMETRY");
    assert_eq!(od.len(), 1, "{out}");
    assert_eq!(od[0]["msg_id"], 331);
    let o = &od[0]["fields"];
    assert_eq!(o["time_usec"], 1_500_000);
    assert_eq!(o["frame_id"], 20); // MAV_FRAME_LOCAL_FRD
    assert_eq!(o["child_frame_id"], 12); // MAV_FRAME_BODY_FRD
    assert_eq!(o["estimator_type"], 2); // MAV_ESTIMATOR_TYPE_VISION
    assert_eq!(o["reset_counter"], 1);
    close(&o["x"], 2.0, "ODOMETRY.x (north = ENU y)");
    close(&o["y"], 1.0, "ODOMETRY.y (east = ENU x)");
    close(&o["z"], -3.0, "ODOMETRY.z (down)");
    let h = std::f64::consts::FRAC_1_SQRT_2; // heading 90°: (cos 45°, 0, 0, sin 45°)
    for (i, w) in [h, 0.0, 0.0, h].iter().enumerate() {
        close(&o["q"][i], *w, &format!("ODOMETRY.q[{i}]"));
    }
    close(&o["vx"], 0.5, "ODOMETRY.vx (body forward)");
    close(&o["vy"], 0.0, "ODOMETRY.vy (body right)");
    close(&o["vz"], -0.1, "ODOMETRY.vz (body down)");
    assert!(
        f(&o["rollspeed"]).is_nan(),
        "unknown rates must be NaN: {o}"
    );
    close(&o["pose_covariance"][0], 4e-6, "pose_covariance[0] (north)");
    close(&o["pose_covariance"][6], 1e-6, "pose_covariance[6] (east)");
    close(
        &o["pose_covariance"][11],
        9e-6,
        "pose_covariance[11] (down)",
    );
    assert!(
        f(&o["pose_covariance"][15]).is_nan(),
        "unknown roll variance must be NaN"
    );
    assert!(
        f(&o["velocity_covariance"][0]).is_nan(),
        "no velocity variance given"
    );

    let vp = of("VISION_POSITION_ESTIMATE");
    assert_eq!(vp.len(), 1, "{out}");
    assert_eq!(vp[0]["msg_id"], 102);
    let v = &vp[0]["fields"];
    assert_eq!(v["usec"], 1_500_000);
    close(&v["x"], 2.0, "VISION_POSITION_ESTIMATE.x");
    close(&v["y"], 1.0, "VISION_POSITION_ESTIMATE.y");
    close(&v["z"], -3.0, "VISION_POSITION_ESTIMATE.z");
    close(&v["roll"], 0.0, "roll");
    close(&v["pitch"], 0.0, "pitch");
    close(&v["yaw"], FRAC_PI_2, "yaw (nose east = heading 90°)");
    close(&v["covariance"][0], 4e-6, "covariance[0]");
    assert_eq!(v["reset_counter"], 0);
}

//! The sim autopilot behind real MAVLink bytes: `ocellus sim` plays a quadrotor's PX4
//! autopilot on `udpin:127.0.0.1:PORT` (`[sim.entities.mavlink]`), and pymavlink, the
//! independent decoder, flies it as a ground station (tests/python/sim_autopilot_gcs.py):
//! HEARTBEAT identity and modes, arming refused without a position estimate, ODOMETRY
//! fused into LOCAL_POSITION_NED (ENU start ↔ NED), OFFBOARD refused without a set-point
//! stream and accepted with one, the climb and a roll set-point, an intruder's forced
//! disarm ignored, the offboard-loss failsafe landing and disarming the vehicle; and the
//! sim's own counters on exit.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::net::UdpSocket;
use std::process::Command;
use std::time::Duration;

use common::tracks::wait_within;
use ocellus_triangulate::calibration_file::Calibration;
use serde_json::Value;

const START_M: [f64; 3] = [0.4, -0.3, 0.0];

#[test]
#[cfg_attr(
    not(python_peers),
    ignore = "needs the Python peers: pip install -r tests/python/requirements.txt"
)]
fn pymavlink_flies_the_sim_autopilot_like_px4() {
    let Some(python) = common::python_peer("sim_autopilot", &["pymavlink"]) else {
        return;
    };
    let port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let dir = tempfile::tempdir().unwrap();
    let cams = ocellus_engine::sim::cameras::demo_cameras(2).unwrap();
    let names: Vec<String> = cams.iter().map(|c| c.name().to_owned()).collect();
    Calibration {
        cameras: cams,
        metadata: Default::default(),
    }
    .save(dir.path().join("calibration.toml"))
    .unwrap();
    let [x, y, z] = START_M;
    let mut rig = format!(
        "name = \"simap\"\ncalibration = \"calibration.toml\"\n[scene]\nkind = \"sim\"\n\
         [sim]\nrate_hz = 1000.0\n[[sim.entities]]\nkind = \"quadrotor\"\n\
         start_m = [{x}, {y}, {z}]\n[sim.entities.mavlink]\n\
         endpoint = \"udpin:127.0.0.1:{port}\"\n"
    );
    for n in &names {
        rig.push_str(&format!(
            "[[cameras]]\nname = \"{n}\"\nsource = {{ kind = \"synthetic\" }}\n"
        ));
    }
    let rig_path = dir.path().join("rig.toml");
    std::fs::write(&rig_path, rig).unwrap();
    let prefix = format!("ocellus_simap_{}_", std::process::id());
    let sim_log = dir.path().join("sim.log");
    let mut sim = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .arg("sim")
        .arg("--rig")
        .arg(&rig_path)
        .args(["--iox-prefix", &prefix, "--seconds", "50"])
        .stdout(std::fs::File::create(dir.path().join("sim.out")).unwrap())
        .stderr(std::fs::File::create(&sim_log).unwrap())
        .spawn()
        .unwrap();
    let hover = ocellus_control::quadrotor::QuadrotorParams::pelican().hover_thrust_fraction();
    let gcs_out = dir.path().join("gcs.json");
    let mut gcs = python
        .command("sim_autopilot_gcs.py")
        .args(["--port", &port.to_string(), "--start"])
        .args(START_M.map(|v| v.to_string()))
        .args(["--hover", &hover.to_string()])
        .stdout(std::fs::File::create(&gcs_out).unwrap())
        .stderr(std::fs::File::create(dir.path().join("gcs.err")).unwrap())
        .spawn()
        .unwrap();
    let gcs_status = wait_within(&mut gcs, Duration::from_secs(60));
    // SIGTERM: the sim's orderly stop prints its counters.
    let pid = rustix::process::Pid::from_raw(sim.id() as i32).unwrap();
    let _ = rustix::process::kill_process(pid, rustix::process::Signal::TERM);
    let sim_status = wait_within(&mut sim, Duration::from_secs(10));
    let log = std::fs::read_to_string(&sim_log).unwrap_or_default();
    let err = std::fs::read_to_string(dir.path().join("gcs.err")).unwrap_or_default();
    assert!(
        gcs_status.is_some_and(|s| s.success()),
        "pymavlink GCS failed: {err}\nsim:\n{log}"
    );
    assert!(sim_status.is_some_and(|s| s.success()), "sim:\n{log}");
    let got: Value = serde_json::from_str(&std::fs::read_to_string(&gcs_out).unwrap())
        .unwrap_or_else(|e| panic!("GCS output: {e}\n{err}"));
    assert!(got.get("error").is_none(), "{got}\nsim:\n{log}");
    let ctx = format!("{got:#}\nsim:\n{log}");

    // 1. A PX4 quadrotor, disarmed, in POSCTL, standby.
    let hb = &got["heartbeat"];
    assert_eq!(hb["type"], 2, "MAV_TYPE_QUADROTOR: {ctx}");
    assert_eq!(hb["autopilot"], 12, "MAV_AUTOPILOT_PX4: {ctx}");
    assert_eq!(hb["armed"], false, "{ctx}");
    assert_eq!(hb["main_mode"], 3, "POSCTL: {ctx}");
    assert_eq!(hb["system_status"], 3, "MAV_STATE_STANDBY: {ctx}");
    // 2. No estimate, no arming; the ACK goes to the GCS.
    assert_eq!(got["arm_without_vision"]["result"], "DENIED", "{ctx}");
    assert_eq!(got["arm_without_vision"]["target_system"], 255, "{ctx}");
    // 3. The start pose, ENU (x, y, z) → NED (y, x, −z), in the estimate within 5 mm.
    let est: Vec<f64> = got["estimate_ned"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let want = [START_M[1], START_M[0], -START_M[2]];
    for k in 0..3 {
        assert!(
            (est[k] - want[k]).abs() < 0.005,
            "estimate {est:?} vs {want:?}: {ctx}"
        );
    }
    // 4. Armed.
    assert_eq!(got["arm"]["result"], "ACCEPTED", "{ctx}");
    assert_eq!(got["heartbeat_armed"]["armed"], true, "{ctx}");
    assert_eq!(got["heartbeat_armed"]["system_status"], 4, "ACTIVE: {ctx}");
    // 5./6. OFFBOARD needs the stream first, as on PX4.
    assert_eq!(
        got["offboard_without_setpoints"]["result"], "TEMPORARILY_REJECTED",
        "{ctx}"
    );
    assert_eq!(got["offboard"]["result"], "ACCEPTED", "{ctx}");
    assert_eq!(got["heartbeat_offboard"]["main_mode"], 6, "OFFBOARD: {ctx}");
    // 1.2 s at 15 % above hover thrust: ~1.5 m/s² up (less the drag and motor lag).
    let climb = got["climb_m"].as_f64().unwrap();
    assert!((0.3..2.0).contains(&climb), "climb {climb} m: {ctx}");
    // Roll keeps its sign from FLU to FRD; 0.3 s after a 0.12 rad set-point.
    let roll = got["attitude_roll"].as_f64().unwrap();
    assert!((0.08..0.16).contains(&roll), "roll {roll}: {ctx}");
    // 7. The intruder's forced disarm never reached the vehicle.
    assert_eq!(got["armed_after_intruder"], true, "{ctx}");
    // 8. Set-points lost: failsafe (critical, AUTO.LAND), then down and disarmed.
    let lost = &got["heartbeat_lost"];
    assert_eq!(lost["system_status"], 5, "MAV_STATE_CRITICAL: {ctx}");
    assert_eq!(
        (lost["main_mode"].as_u64(), lost["sub_mode"].as_u64()),
        (Some(4), Some(6)),
        "AUTO.LAND: {ctx}"
    );
    let landed = &got["heartbeat_landed"];
    assert_eq!(landed["armed"], false, "disarmed at touchdown: {ctx}");
    assert_eq!(landed["system_status"], 3, "{ctx}");

    // The sim's own account.
    let line = log
        .lines()
        .find(|l| l.contains("sim autopilot of entity 0"))
        .unwrap_or_else(|| panic!("no autopilot counters: {ctx}"));
    let count = |key: &str| -> u64 {
        let i = line.find(key).unwrap_or_else(|| panic!("{key} in {line}"));
        line[..i]
            .split_whitespace()
            .last()
            .unwrap()
            .trim_end_matches(',')
            .parse()
            .unwrap_or_else(|e| panic!("{key} in {line}: {e}"))
    };
    assert_eq!(count(" offboard losses"), 1, "{line}");
    assert!(count(" fused") >= 45, "{line}");
    assert_eq!(count(" foreign messages"), 0, "{line}");
    // ARM (denied), ARM, OFFBOARD (rejected), OFFBOARD: 2 accepted, 2 refused.
    assert_eq!(count(" accepted"), 2, "{line}");
    assert_eq!(count(" refused;"), 2, "{line}");
}

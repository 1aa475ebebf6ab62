//! A vehicle in `offboard` mode against **pymavlink** playing PX4
//! (`tests/python/mavlink_offboard_vehicle.py`), on `ocellus run` with the sim quadrotor
//! scene (docs/VEHICLES.md, "Offboard"). What pymavlink decodes is judged here:
//!
//! - a vehicle whose body is never seen gets our heartbeats and nothing else: no
//!   ODOMETRY, no ARM, no set-point (`arm_withheld` counts the waiting);
//! - the seen one waits on the ground (`auto_takeoff = false`) until `ocellus vehicle
//!   --control PATH takeoff quad1`; `status` and refusals come back over the socket;
//! - then: ARM only once its ODOMETRY streams, asked again a second after PX4
//!   denied it; level zero-thrust set-points stream for 0.5 s before DO_SET_MODE
//!   (custom, main mode 6 = OFFBOARD), which PX4's rule then accepts at the first ask;
//! - in OFFBOARD: SET_ATTITUDE_TARGET at 50 Hz to system 1/1, attitude + yaw rate + thrust
//!   (roll and pitch rates ignored), a unit quaternion whose heading is the body's heading
//!   in the ODOMETRY (both NED/FRD, worked out here), thrust in [0, 1];
//! - when the pilot switches to POSCTL, the set-points stop within 0.2 s and no command
//!   follows (`mode taken over`);
//! - an intruder impersonating the autopilot from another port (ACKs accepting ARM and
//!   OFFBOARD, armed OFFBOARD heartbeats) changes nothing and gets nothing back.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::process::{Command, Stdio};
use std::time::Duration;

use common::SIM_QUADROTOR_EXAMPLE as EXAMPLE;
use common::free_udp_port as free_port;
use common::tracks::wait_within;
use nalgebra::{Quaternion, UnitQuaternion};
use serde_json::Value;

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

/// The heading (yaw about NED down, from north) of a `[w, x, y, z]` NED/FRD quaternion.
fn yaw_ned(q: &Value) -> f64 {
    let q: Vec<f64> = q.as_array().unwrap().iter().map(num).collect();
    let u = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
    u.euler_angles().2
}

fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(std::f64::consts::TAU);
    d.min(std::f64::consts::TAU - d)
}

#[test]
#[cfg_attr(
    not(python_peers),
    ignore = "needs the Python peers: pip install -r tests/python/requirements.txt"
)]
fn pymavlink_px4_is_armed_switched_and_flown_by_the_rules_and_let_go_on_a_takeover() {
    let Some(python) = common::python_peer("offboard_pymavlink", &["pymavlink"]) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let (port, ghost_port) = (free_port(), free_port());
    // The example's scene and bodies, its vehicles and sim autopilots replaced: quad1 is
    // flown against pymavlink, `ghost` is a body no camera sees.
    let example = std::fs::read_to_string(format!("{EXAMPLE}/rig.toml")).unwrap();
    let head = &example[..example.find("\n[[vehicles]]\n").unwrap()];
    let q = |name: &str| {
        let at = example
            .find(&format!("name = \"{name}\"\nmarkers_m = "))
            .unwrap();
        let line = example[at..].lines().nth(1).unwrap();
        line.trim_start_matches("markers_m = ").to_owned()
    };
    let rig = format!(
        "{head}
[[rigid_bodies]]
name = \"ghost\"
markers_m = [[0.3, 0.0, 0.0], [-0.3, 0.2, 0.0], [-0.2, -0.3, 0.05], [0.0, 0.0, 0.4]]

[[vehicles]]
body = \"quad1\"
endpoint = \"udpout:127.0.0.1:{port}\"
mode = \"offboard\"
[vehicles.offboard]
hover_thrust = 0.35
auto_takeoff = false

[[vehicles]]
body = \"ghost\"
endpoint = \"udpout:127.0.0.1:{ghost_port}\"
mode = \"offboard\"

[sim]
rate_hz = 1000.0
[[sim.entities]]
kind = \"quadrotor\"
start_m = [-0.4, 0.0, 0.0]
markers_m = {}
[[sim.entities]]
kind = \"quadrotor\"
start_m = [0.4, 0.0, 0.0]
markers_m = {}
",
        q("quad0"),
        q("quad1")
    );
    std::fs::copy(
        format!("{EXAMPLE}/calibration.toml"),
        dir.path().join("calibration.toml"),
    )
    .unwrap();
    let rig_path = dir.path().join("rig.toml");
    std::fs::write(&rig_path, rig).unwrap();

    let vehicle_out = dir.path().join("vehicle.json");
    let mut vehicle = python
        .command("mavlink_offboard_vehicle.py")
        .args(["--port", &port.to_string()])
        .args(["--ghost-port", &ghost_port.to_string()])
        .args(["--seconds", "12", "--takeover-after-s", "3"])
        .stdout(std::fs::File::create(&vehicle_out).unwrap())
        .stderr(std::fs::File::create(dir.path().join("vehicle.err")).unwrap())
        .spawn()
        .unwrap();
    std::thread::sleep(Duration::from_millis(500));
    let summary_path = dir.path().join("summary.json");
    let log_path = dir.path().join("run.log");
    let control = dir.path().join("control.sock");
    let mut run = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .arg("run")
        .arg("--rig")
        .arg(&rig_path)
        .arg("--summary")
        .arg(&summary_path)
        .args(["--iox-prefix", &format!("ocop{}_", std::process::id())])
        .args(["--seconds", "15"])
        .arg("--control")
        .arg(&control)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&log_path).unwrap())
        .spawn()
        .unwrap();
    // On the ground until told; then the take-off.
    let ask = |request: &[&str]| {
        let out = Command::new(env!("CARGO_BIN_EXE_ocellus"))
            .arg("vehicle")
            .arg("--control")
            .arg(&control)
            .args(request)
            .output()
            .unwrap();
        (
            out.status.success(),
            String::from_utf8_lossy(&out.stdout).trim().to_owned(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let mut waited = 0;
    while !control.exists() && waited < 300 {
        std::thread::sleep(Duration::from_millis(100));
        waited += 1;
    }
    std::thread::sleep(Duration::from_secs(3));
    let (ok, status, err) = ask(&["status"]);
    assert!(ok, "{err}");
    assert_eq!(status, "ok: quad1 ground; ghost ground");
    let (ok, _, err) = ask(&["goto", "quad1", "0", "0", "1"]);
    assert!(!ok && err.contains("not flying"), "{err}");
    let (ok, _, err) = ask(&["takeoff", "nobody"]);
    assert!(!ok && err.contains("no offboard vehicle"), "{err}");
    let takeoff_ns = ocellus_clock::monotonic_ns();
    let (ok, reply, err) = ask(&["takeoff", "quad1"]);
    assert!(
        ok && reply.starts_with("ok: take-off requested"),
        "{reply} {err}"
    );
    let Some(vehicle_status) = wait_within(&mut vehicle, Duration::from_secs(100)) else {
        let _ = run.kill();
        panic!("the pymavlink vehicle did not finish");
    };
    let run_status = wait_within(&mut run, Duration::from_secs(60)).expect("run did not end");
    let log = std::fs::read_to_string(&log_path).unwrap_or_default();
    assert!(run_status.success(), "run failed:\n{log}");
    assert!(
        vehicle_status.success(),
        "vehicle failed: {}",
        std::fs::read_to_string(dir.path().join("vehicle.err")).unwrap_or_default()
    );
    let got: Value = serde_json::from_str(&std::fs::read_to_string(&vehicle_out).unwrap())
        .unwrap_or_else(|e| panic!("vehicle output: {e}"));
    assert!(got.get("error").is_none(), "{got}");
    let summary: Value =
        serde_json::from_str(&std::fs::read_to_string(&summary_path).unwrap()).unwrap();
    let vehicles = summary["vehicles"].as_array().unwrap();
    let by_name = |n: &str| {
        vehicles
            .iter()
            .find(|v| v["name"] == n)
            .unwrap_or_else(|| panic!("no vehicle {n}: {summary:#}"))
    };

    // The ghost: heartbeats, nothing else; the take-off waited.
    let ghost = &got["ghost"];
    assert!(num(&ghost["HEARTBEAT"]) >= 5.0, "{ghost}");
    for kind in ["ODOMETRY", "COMMAND_LONG", "SET_ATTITUDE_TARGET"] {
        assert!(
            ghost.get(kind).is_none(),
            "the unseen body's vehicle got {kind}: {ghost}"
        );
    }
    let gf = &by_name("ghost")["vehicle"]["flight"];
    assert_eq!(gf["state"], "ground", "{gf:#}");
    assert_eq!(gf["arm_requests"], 0, "{gf:#}");
    assert!(num(&gf["arm_withheld"]) > 100.0, "{gf:#}");

    // quad1: the commands, in order, with PX4's answers.
    let cmds = got["commands"].as_array().unwrap();
    let first_odometry = num(&got["odometry"][0]["t"]);
    let summary_of: Vec<(u64, f64, u64)> = cmds
        .iter()
        .map(|c| {
            (
                c["command"].as_u64().unwrap(),
                num(&c["params"][0]),
                c["result"].as_u64().unwrap(),
            )
        })
        .collect();
    // 400 ARM_DISARM, 176 DO_SET_MODE; results 0 ACCEPTED, 2 DENIED.
    assert_eq!(
        summary_of,
        [(400, 1.0, 2), (400, 1.0, 0), (176, 1.0, 0)],
        "{cmds:#?}\n{log}"
    );
    let t_arm1 = num(&cmds[0]["t"]);
    let t_arm2 = num(&cmds[1]["t"]);
    let t_mode = num(&cmds[2]["t"]);
    assert!(t_arm1 > first_odometry, "ARM only once the pose streams");
    assert!(
        t_arm1 > takeoff_ns as f64 * 1e-9,
        "ARM only after the take-off command"
    );
    assert!(
        (0.9..1.5).contains(&(t_arm2 - t_arm1)),
        "asked again a second after the refusal: {}",
        t_arm2 - t_arm1
    );
    for c in cmds {
        assert_eq!(c["target"], serde_json::json!([1, 1]), "{c}");
    }
    assert_eq!(num(&cmds[2]["params"][1]), 6.0, "OFFBOARD: {}", cmds[2]);
    let sp = got["setpoints"].as_array().unwrap();
    let before: Vec<&Value> = sp
        .iter()
        .filter(|s| num(&s["t"]) > t_arm2 && num(&s["t"]) < t_mode)
        .collect();
    assert!(
        (20..=30).contains(&before.len()),
        "{} idle set-points before the switch (0.5 s at 50 Hz)",
        before.len()
    );
    for s in &before {
        assert_eq!(num(&s["thrust"]), 0.0, "{s}");
        let q: Vec<f64> = s["q"].as_array().unwrap().iter().map(num).collect();
        let u = UnitQuaternion::from_quaternion(Quaternion::new(q[0], q[1], q[2], q[3]));
        let (r, p, _) = u.euler_angles();
        assert!(r.abs() < 1e-6 && p.abs() < 1e-6, "level: {s}");
    }
    assert!(
        sp.iter().all(|s| num(&s["t"]) > t_arm2),
        "no set-point before ARM was accepted"
    );

    // In OFFBOARD, up to the takeover.
    let t_off = num(&got["offboard_t"]);
    let t_take = num(&got["takeover_t"]);
    assert!((t_take - t_off - 3.0).abs() < 0.1);
    let flying: Vec<&Value> = sp
        .iter()
        .filter(|s| num(&s["t"]) > t_off + 0.1 && num(&s["t"]) < t_take)
        .collect();
    let mut gaps: Vec<f64> = flying
        .windows(2)
        .map(|w| num(&w[1]["t"]) - num(&w[0]["t"]))
        .collect();
    gaps.sort_by(f64::total_cmp);
    let median = gaps[gaps.len() / 2];
    assert!(
        (0.018..0.022).contains(&median),
        "50 Hz set-points: median gap {median} s"
    );
    let rate = flying.len() as f64 / (t_take - t_off - 0.1);
    assert!((45.0..55.0).contains(&rate), "{rate} set-points/s");
    let odometry = got["odometry"].as_array().unwrap();
    let mut checked = 0;
    for s in &flying {
        assert_eq!(s["type_mask"], 3, "roll and pitch rates ignored: {s}");
        assert_eq!(s["target"], serde_json::json!([1, 1]), "{s}");
        let thrust = num(&s["thrust"]);
        assert!((0.0..=1.0).contains(&thrust), "{s}");
        let q: Vec<f64> = s["q"].as_array().unwrap().iter().map(num).collect();
        let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        assert!((norm - 1.0).abs() < 1e-5, "unit quaternion: {s}");
        // The heading kept is the body's, as the last ODOMETRY before it said.
        let t = num(&s["t"]);
        if let Some(o) = odometry.iter().rev().find(|o| num(&o["t"]) < t) {
            let d = angle_diff(yaw_ned(&s["q"]), yaw_ned(&o["q"]));
            assert!(d.to_degrees() < 1.0, "heading {d} rad off: {s} / {o}");
            checked += 1;
        }
    }
    assert!(checked > 100, "{checked}");
    // The ODOMETRY stream: 50 Hz by its stamps, NED/FRD.
    let stamps: Vec<u64> = odometry
        .iter()
        .map(|o| o["time_usec"].as_u64().unwrap())
        .collect();
    let mut d: Vec<u64> = stamps.windows(2).map(|w| w[1] - w[0]).collect();
    d.sort_unstable();
    assert_eq!(d[d.len() / 2], 20_000, "50 Hz poses");
    assert!(odometry.iter().all(|o| o["frame_id"] == 20));

    // The takeover: set-points stop, no command follows.
    let after: Vec<&Value> = sp.iter().filter(|s| num(&s["t"]) > t_take + 0.2).collect();
    assert!(
        after.is_empty(),
        "{} set-points after the takeover",
        after.len()
    );
    assert!(cmds.iter().all(|c| num(&c["t"]) < t_take));
    let f = &by_name("quad1")["vehicle"];
    let flight = &f["flight"];
    assert_eq!(flight["state"], "aborted", "{flight:#}");
    assert_eq!(flight["reason"], "mode taken over", "{flight:#}");
    assert_eq!(
        (&flight["arm_refused"], &flight["mode_refused"]),
        (&1.into(), &0.into()),
        "{flight:#}"
    );

    // The intruder.
    assert_eq!(got["intruder_received"], 0, "{got}");
    let sent = num(&got["intruder_sent"]);
    assert!(sent > 200.0, "{sent}");
    assert!(
        num(&f["foreign_datagrams"]) >= sent - 10.0,
        "every intruder datagram dropped unread: {f:#} vs {sent}"
    );
}

//! The ROS 2 output (feature `ros2`) against rclpy from PyPI's standalone ROS 2 wheels
//! (Fast DDS), on a live `ocellus demo --ros2`: the pose of every rigid body, the point
//! cloud and crazyswarm2's `/poses` (decoded by rosbags) equal what the tracks topic
//! published, with consistent stamps and frame IDs (docs/OUTPUTS.md).
//!
//! DDS discovery multicasts, so the demo and the subscriber run in a network namespace of
//! their own (`ip netns`, root) holding only a loopback interface: nothing leaves it, and
//! parallel tests or other DDS users on the machine never meet it. The Python peer is
//! `$OCELLUS_ROS2_PYTHON` (default `python3`) with `ros-rclpy[fastrtps]`,
//! `ros-geometry-msgs`, `ros-sensor-msgs` and `rosbags` (`.ci/run` installs them in a
//! venv).
#![cfg(feature = "ros2")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::collections::HashMap;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::tracks::{DemoTracks, angle_deg, dist, f64s, wait_within};
use ocellus_engine::wire::{POINT_COASTING, POSE_KABSCH, POSE_RAYS, TracksMessage};

const REQUIRE: &str = "OCELLUS_REQUIRE_PYTHON_PEERS";

fn skip_or_fail(why: &str) {
    if std::env::var(REQUIRE).as_deref() == Ok("1") {
        panic!("outputs_ros2: required ({REQUIRE}=1) but {why}");
    }
    eprintln!("SKIPPED outputs_ros2: {why}");
}

/// A network namespace with only `lo`, up; deleted when dropped.
struct Netns(String);

impl Netns {
    fn new() -> Result<Netns, String> {
        let name = format!("ocellus-ros2-{}", std::process::id());
        let ok = |args: &[&str]| {
            Command::new("ip")
                .args(args)
                .stdout(Stdio::null())
                .stderr(Stdio::piped())
                .output()
                .map_err(|e| format!("cannot run `ip`: {e}"))
                .and_then(|o| {
                    if o.status.success() {
                        Ok(())
                    } else {
                        Err(format!(
                            "`ip {}` failed: {}",
                            args.join(" "),
                            String::from_utf8_lossy(&o.stderr).trim()
                        ))
                    }
                })
        };
        ok(&["netns", "add", &name])?;
        let ns = Netns(name);
        ok(&["netns", "exec", &ns.0, "ip", "link", "set", "lo", "up"])?;
        Ok(ns)
    }

    fn command(&self, program: &std::ffi::OsStr) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.0]).arg(program);
        c
    }
}

impl Drop for Netns {
    fn drop(&mut self) {
        let _ = Command::new("ip").args(["netns", "del", &self.0]).status();
    }
}

#[test]
fn rclpy_reads_poses_markers_and_named_poses() {
    let python = std::env::var_os("OCELLUS_ROS2_PYTHON").unwrap_or_else(|| "python3".into());
    let imports = "import rclpy, geometry_msgs.msg, sensor_msgs.msg, rosbags";
    match Command::new(&python).args(["-c", imports]).output() {
        Ok(o) if o.status.success() => {}
        _ => {
            return skip_or_fail(&format!(
                "`{} -c '{imports}'` failed (pip install \"ros-rclpy[fastrtps]\" \
                 ros-geometry-msgs ros-sensor-msgs rosbags, and set OCELLUS_ROS2_PYTHON)",
                python.to_string_lossy()
            ));
        }
    }
    let ns = match Netns::new() {
        Ok(ns) => ns,
        Err(why) => return skip_or_fail(&format!("no network namespace: {why}")),
    };
    let dir = tempfile::tempdir().unwrap();
    let summary_path = dir.path().join("summary.json");
    // `ip netns exec` execs the command: the demo keeps the child's pid (its iceoryx2
    // prefix is `ocellus_demo_<pid>_`; shared memory is not namespaced).
    // Its log to a file: a pipe nobody reads until the end would block a chatty process.
    let demo_log = dir.path().join("demo.log");
    let mut demo = ns
        .command(env!("CARGO_BIN_EXE_ocellus").as_ref())
        .args(["demo", "--seconds", "20", "--ros2", "42", "--summary"])
        .arg(&summary_path)
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(&demo_log).unwrap())
        .spawn()
        .unwrap();
    let recorder = DemoTracks::record(demo.id());
    recorder.wait_for(100, Duration::from_secs(40));
    let out = std::fs::File::create(dir.path().join("ros2.out")).unwrap();
    let err = std::fs::File::create(dir.path().join("ros2.err")).unwrap();
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/python/ros2_client.py");
    let mut client = ns
        .command("env".as_ref())
        .arg("ROS_DOMAIN_ID=42")
        .arg(&python)
        .args([script, "6", "body", "tool"])
        .stdout(out)
        .stderr(err)
        .spawn()
        .unwrap();
    let status = wait_within(&mut client, Duration::from_secs(60))
        .unwrap_or_else(|| panic!("the rclpy client did not finish within 60 s"));
    let stdout = std::fs::read_to_string(dir.path().join("ros2.out")).unwrap();
    let stderr = std::fs::read_to_string(dir.path().join("ros2.err")).unwrap();
    assert!(
        status.success(),
        "rclpy client failed ({status}):\n{stderr}"
    );
    let demo_status = demo.wait().unwrap();
    let tracks = recorder.finish();
    let log = std::fs::read_to_string(&demo_log).unwrap_or_default();
    assert!(demo_status.success(), "demo failed:\n{log}");
    let lines: Vec<serde_json::Value> = stdout
        .lines()
        .filter(|l| l.starts_with('{'))
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let span = tracks.last().unwrap().frame_index - tracks[0].frame_index + 1;
    let lost = span - tracks.len() as u64;
    let allowed = |n: usize| if lost == 0 { 0 } else { n / 50 + 1 };
    let names = ["body", "tool"];
    let bodies = |m: &TracksMessage| {
        m.bodies()
            .iter()
            .filter(|b| b.method == POSE_KABSCH || b.method == POSE_RAYS)
            .copied()
            .collect::<Vec<_>>()
    };
    // A pose as the tracks topic published it: (message, stamp − exposure).
    let find = |id: u32, p: &[f64], q: [f64; 4]| {
        tracks.iter().find(|m| {
            bodies(m).iter().any(|b| {
                b.id == id && dist(p, &b.position) < 1e-9 && angle_deg(q, b.quaternion) < 1e-6
            })
        })
    };
    let mut offsets: Vec<i128> = Vec::new();
    let mut counts: HashMap<&str, usize> = HashMap::new();
    let mut unmatched = Vec::new();
    for l in &lines {
        match l["topic"].as_str().unwrap() {
            "pose" => {
                let name = l["name"].as_str().unwrap();
                assert_eq!(l["frame_id"], "world", "{l}");
                let id = names.iter().position(|n| *n == name).unwrap() as u32 + 1;
                let q = f64s(&l["orientation_wxyz"]);
                match find(id, &f64s(&l["position"]), [q[0], q[1], q[2], q[3]]) {
                    Some(m) => offsets.push(
                        i128::from(l["stamp"].as_u64().unwrap()) - i128::from(m.stamps.exposure_ns),
                    ),
                    None => unmatched.push(l.to_string()),
                }
                *counts.entry("pose").or_default() += 1;
            }
            "poses" => {
                for p in l["poses"].as_array().unwrap() {
                    let name = p[0].as_str().unwrap();
                    let id = names.iter().position(|n| *n == name).unwrap() as u32 + 1;
                    let q = f64s(&p[2]);
                    if find(id, &f64s(&p[1]), [q[0], q[1], q[2], q[3]]).is_none() {
                        unmatched.push(l.to_string());
                    }
                }
                *counts.entry("poses").or_default() += 1;
            }
            "markers" => {
                assert_eq!(l["frame_id"], "world", "{l}");
                assert_eq!(
                    l["fields"],
                    serde_json::json!([["x", 0, 7, 1], ["y", 4, 7, 1], ["z", 8, 7, 1]])
                );
                let pts: Vec<Vec<f64>> = l["points"].as_array().unwrap().iter().map(f64s).collect();
                let same = |m: &&TracksMessage| {
                    let measured: Vec<_> = m
                        .points()
                        .iter()
                        .filter(|p| p.flags & POINT_COASTING == 0)
                        .collect();
                    measured.len() == pts.len()
                        && measured
                            .iter()
                            .zip(&pts)
                            .all(|(a, b)| dist(&a.position, b) < 1e-5)
                };
                if !tracks.iter().any(|m| same(&m)) {
                    unmatched.push(format!("markers {}", pts.len()));
                }
                *counts.entry("markers").or_default() += 1;
            }
            other => panic!("unknown topic {other}"),
        }
    }
    for topic in ["pose", "poses", "markers"] {
        assert!(
            counts.get(topic).copied().unwrap_or(0) > 100,
            "{topic}: {counts:?}\n--- client stderr\n{}\n--- demo log\n{}",
            &stderr[stderr.len().saturating_sub(3000)..],
            &log[log.len().saturating_sub(3000)..]
        );
    }
    assert!(
        unmatched.len() <= allowed(lines.len()),
        "{} of {} messages match nothing the tracks topic published ({lost} lost by the \
         recorder): {:?}",
        unmatched.len(),
        lines.len(),
        &unmatched[..unmatched.len().min(3)]
    );
    // Every stamp is its frame set's mid-exposure on one clock offset (Unix − monotonic).
    let (lo, hi) = (offsets.iter().min().unwrap(), offsets.iter().max().unwrap());
    assert!(
        hi - lo <= 1_000,
        "stamp − exposure spreads over {} ns",
        hi - lo
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary_path).unwrap()).unwrap();
    let o = summary["outputs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|o| o["name"] == "ros2")
        .unwrap();
    assert!(
        o["frames_sent"].as_u64().unwrap() > 200 && o["error"].is_null(),
        "{o}"
    );
    assert!(
        summary["latency_us"]["tracks_to_ros2"]["count"]
            .as_u64()
            .unwrap()
            > 200
    );
}

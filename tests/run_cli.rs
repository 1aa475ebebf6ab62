//! `ocellus run --rig` as a user runs it on a rig file: capture processes, fusion, the exit
//! summary; a capture process killed mid-run is restarted and the run goes on; Ctrl-C
//! (SIGINT) ends a run without `--seconds` cleanly, leaving nothing in /dev/shm.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

use rustix::process::{Pid, Signal, kill_process};

fn start(rig: &Path, summary: &Path, prefix: &str, seconds: Option<f64>) -> Child {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_ocellus"));
    cmd.arg("run")
        .arg("--rig")
        .arg(rig)
        .arg("--summary")
        .arg(summary)
        .args(["--iox-prefix", prefix])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    if let Some(s) = seconds {
        cmd.args(["--seconds", &s.to_string()]);
    }
    cmd.spawn().unwrap()
}

mod common;

fn finish(run: Child, summary: &Path) -> serde_json::Value {
    let out = run.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "run failed:\n{stdout}\n{stderr}");
    assert!(stdout.contains("exposure → tracks"), "no table:\n{stdout}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(summary).unwrap()).unwrap();
    eprintln!("{stdout}\n{s}");
    s
}

#[test]
fn a_killed_capture_process_is_restarted_and_tracking_goes_on() {
    let dir = tempfile::tempdir().unwrap();
    let (rig, names) = ocellus_engine::demo::run::write_rig(dir.path(), 3).unwrap();
    let summary = dir.path().join("summary.json");
    let prefix = format!("ocellus_runkill_{}_", std::process::id());
    let run = start(&rig, &summary, &prefix, Some(8.0));
    let pids = common::child_pids(run.id(), names.len());
    assert_eq!(pids.len(), names.len(), "capture processes: {pids:?}");
    std::thread::sleep(Duration::from_secs(3));
    kill_process(Pid::from_raw(pids[0]).unwrap(), Signal::KILL).unwrap();
    let s = finish(run, &summary);
    let restarts: u64 = s["capture_restarts"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(restarts, 1, "{s}");
    // The run went on: most frame sets were fused (with two cameras while one was down),
    // and every camera, the restarted one too, delivered frames.
    let fused = s["fused_hz"].as_f64().unwrap();
    assert!(fused > 0.5 * s["trigger_hz"].as_f64().unwrap(), "{s}");
    assert!(s["frames_partial"].as_u64().unwrap() > 0, "{s}");
    for (i, f) in s["camera_frames"].as_array().unwrap().iter().enumerate() {
        assert!(f.as_u64().unwrap() > 100, "camera {i}: {s}");
    }
    assert_eq!(s["shm_leftovers"], 0, "{s}");
    assert!(
        common::shm_leftovers(&prefix).is_empty(),
        "{:?}",
        common::shm_leftovers(&prefix)
    );
}

#[test]
fn sigint_ends_a_run_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let (rig, names) = ocellus_engine::demo::run::write_rig(dir.path(), 2).unwrap();
    let summary = dir.path().join("summary.json");
    let prefix = format!("ocellus_runint_{}_", std::process::id());
    let run = start(&rig, &summary, &prefix, None);
    let pids = common::child_pids(run.id(), names.len());
    assert_eq!(pids.len(), names.len(), "capture processes: {pids:?}");
    std::thread::sleep(Duration::from_secs(3));
    kill_process(Pid::from_child(&run), Signal::INT).unwrap();
    let s = finish(run, &summary);
    assert!(s["frame_sets"].as_u64().unwrap() > 0, "{s}");
    assert_eq!(s["shm_leftovers"], 0, "{s}");
    assert!(
        common::shm_leftovers(&prefix).is_empty(),
        "{:?}",
        common::shm_leftovers(&prefix)
    );
    for pid in pids {
        assert!(
            !Path::new(&format!("/proc/{pid}")).exists(),
            "capture process {pid} still there"
        );
    }
}

//! The rig's `[realtime]` settings as a user meets them (docs/LATENCY.md): `ocellus run`
//! applies them in every capture process and in the fusion stage's threads, and its
//! summary reads back from `/proc` what the threads really ran with; a capture process
//! restarted by a pinned fusion thread does not inherit its CPU set; settings the user
//! may not have are refused with the reason and the run goes on; `ocellus realtime --rig`
//! says the same before a session.
//!
//! Real-time priorities need root (CAP_SYS_NICE) or an RLIMIT_RTPRIO: as root the test
//! checks they took, and drops the capabilities (`setpriv`) to check the refusals; as
//! another user it checks the refusals only.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use rustix::process::{Pid, Signal, kill_process};
use serde_json::Value;

mod common;

const CAPTURE_PRIORITY: u32 = 20;
const FUSION_PRIORITY: u32 = 10;

fn is_root() -> bool {
    rustix::process::geteuid().is_root()
}

/// The CPUs this test process may use, as `/proc` lists them (`0-1`).
fn my_cpus() -> String {
    std::fs::read_to_string("/proc/self/status")
        .unwrap()
        .lines()
        .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
        .unwrap()
        .trim()
        .to_owned()
}

fn last_cpu() -> usize {
    let list = std::fs::read_to_string("/sys/devices/system/cpu/online").unwrap();
    let last = list.trim().rsplit([',', '-']).next().unwrap();
    last.parse().unwrap()
}

/// The demo rig with 2 cameras and a `[realtime]` section asking for priorities, a CPU
/// for fusion and locked memory.
fn rig(dir: &Path) -> PathBuf {
    let (rig, _) = ocellus_engine::demo::run::write_rig(dir, 2).unwrap();
    let mut file: toml::Table = std::fs::read_to_string(&rig).unwrap().parse().unwrap();
    let realtime: toml::Table = format!(
        "lock_memory = true\n[capture]\npriority = {CAPTURE_PRIORITY}\n\
         [fusion]\npriority = {FUSION_PRIORITY}\ncpus = [{}]\n",
        last_cpu()
    )
    .parse()
    .unwrap();
    file.insert("realtime".into(), toml::Value::Table(realtime));
    std::fs::write(&rig, toml::to_string(&file).unwrap()).unwrap();
    rig
}

/// `setpriv` dropping every capability, for a root user to run a command as an
/// unprivileged one would (same files, no CAP_SYS_NICE / CAP_IPC_LOCK).
fn unprivileged(exe: &str) -> Command {
    if is_root() {
        let mut c = Command::new("setpriv");
        c.args(["--bounding-set=-all", "--inh-caps=-all", exe]);
        c
    } else {
        Command::new(exe)
    }
}

fn thread<'a>(process: &'a Value, name: &str) -> &'a Value {
    process["threads"]
        .as_array()
        .unwrap()
        .iter()
        .find(|t| {
            if name == "main" {
                t["tid"] == process["pid"]
            } else {
                t["name"] == name
            }
        })
        .unwrap_or_else(|| panic!("no thread {name} in {process}"))
}

fn observed<'a>(s: &'a Value, process: &str) -> &'a Value {
    s["realtime"]["observed"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["process"] == process)
        .unwrap_or_else(|| panic!("no process {process} in {}", s["realtime"]))
}

fn proc_status(pid: i32, key: &str) -> String {
    std::fs::read_to_string(format!("/proc/{pid}/status"))
        .unwrap()
        .lines()
        .find_map(|l| l.strip_prefix(key))
        .unwrap()
        .trim()
        .to_owned()
}

#[test]
fn a_run_applies_its_realtime_settings_and_reports_what_the_threads_ran_with() {
    if !is_root() {
        eprintln!("SKIPPED: real-time priorities need root here; the refusals are tested below");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let rig = rig(dir.path());
    let summary = dir.path().join("summary.json");
    let prefix = format!("ocellus_rt_{}_", std::process::id());
    let run = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .arg("run")
        .arg("--rig")
        .arg(&rig)
        .arg("--summary")
        .arg(&summary)
        .args(["--iox-prefix", &prefix, "--seconds", "6"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pids = common::child_pids(run.id(), 2);
    assert_eq!(pids.len(), 2, "{pids:?}");
    // A capture process restarted by the fusion thread (pinned, SCHED_FIFO) starts on
    // the CPUs the run started with and at normal priority, then applies its own.
    std::thread::sleep(Duration::from_secs(3));
    kill_process(Pid::from_raw(pids[0]).unwrap(), Signal::KILL).unwrap();
    let deadline = std::time::Instant::now() + Duration::from_secs(3);
    let restarted = loop {
        let now = common::child_pids(run.id(), 2);
        if let Some(&p) = now.iter().find(|p| !pids.contains(p)) {
            break p;
        }
        assert!(std::time::Instant::now() < deadline, "no restart: {now:?}");
        std::thread::sleep(Duration::from_millis(50));
    };
    std::thread::sleep(Duration::from_millis(1500));
    assert_eq!(proc_status(restarted, "Cpus_allowed_list:"), my_cpus());
    let stat = std::fs::read_to_string(format!("/proc/{restarted}/stat")).unwrap();
    let fields: Vec<&str> = stat
        .rsplit(')')
        .next()
        .unwrap()
        .split_whitespace()
        .collect();
    assert_eq!(
        (fields[40 - 3], fields[41 - 3]),
        (CAPTURE_PRIORITY.to_string().as_str(), "1"),
        "restarted capture process: rt_priority, policy"
    );
    let out = run.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("realtime (as the threads ran"), "{stdout}");
    assert!(stdout.contains("stalls"), "{stdout}");
    let s: Value = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    eprintln!("{stdout}\n{}", s["realtime"]);
    let outcomes = s["realtime"]["outcomes"].as_array().unwrap();
    assert!(
        outcomes.iter().all(|o| o["applied"] == true),
        "{outcomes:?}"
    );
    for setting in [
        "lock_memory",
        "priority",
        "cpus",
        "timer_slack",
        "prefault_stack",
    ] {
        assert!(
            outcomes.iter().any(|o| o["setting"] == setting),
            "{setting}: {outcomes:?}"
        );
    }
    let fusion = observed(&s, "fusion (this process)");
    let cpu = last_cpu().to_string();
    for name in ["main", "fusion-detect-0"] {
        let t = thread(fusion, name);
        assert_eq!(t["policy"], "SCHED_FIFO", "{t}");
        assert_eq!(t["priority"], FUSION_PRIORITY, "{t}");
        assert_eq!(t["cpus"], cpu.as_str(), "{t}");
    }
    assert!(fusion["locked_kib"].as_u64().unwrap() > 1000, "{fusion}");
    for cam in ["capture cam0", "capture cam1"] {
        let p = observed(&s, cam);
        let t = thread(p, "main");
        assert_eq!(t["policy"], "SCHED_FIFO", "{p}");
        assert_eq!(t["priority"], CAPTURE_PRIORITY, "{p}");
        // Not the fusion thread's CPU set: capture has none of its own.
        assert_eq!(t["cpus"], my_cpus().as_str(), "{p}");
        assert!(p["locked_kib"].as_u64().unwrap() > 1000, "{p}");
    }
    // The table's stall column has a figure per stage.
    let l = &s["latency_us"];
    assert_eq!(l["stall_threshold_us"], 10_000, "{l}");
    assert!(l["received_to_tracks"]["stalls"].is_u64(), "{l}");
    assert!(common::shm_leftovers(&prefix).is_empty());
}

#[test]
fn settings_the_user_may_not_have_are_refused_with_the_reason_and_the_run_goes_on() {
    let rtprio = rustix::process::getrlimit(rustix::process::Resource::Rtprio).current;
    if !is_root() && rtprio.is_none_or(|p| p >= u64::from(CAPTURE_PRIORITY)) {
        eprintln!("SKIPPED: this user may use real-time priorities (RLIMIT_RTPRIO {rtprio:?})");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let rig = rig(dir.path());
    let exe = env!("CARGO_BIN_EXE_ocellus");
    // The check before a session: exit 1, each refusal with its reason.
    let out = unprivileged(exe)
        .arg("realtime")
        .arg("--rig")
        .arg(&rig)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stdout}\n{stderr}");
    assert!(
        stderr.contains("settings of") && stderr.contains("refused on this machine"),
        "{stderr}"
    );
    let line = |needle: &str| {
        stdout
            .lines()
            .find(|l| l.contains(needle))
            .unwrap_or_else(|| panic!("no {needle:?} in\n{stdout}"))
            .to_owned()
    };
    let cap = line("capture check thread: priority");
    assert!(
        cap.contains("refused") && cap.contains("RLIMIT_RTPRIO"),
        "{cap}"
    );
    let lock = line("lock_memory");
    assert!(
        lock.contains("refused") && lock.contains("RLIMIT_MEMLOCK"),
        "{lock}"
    );
    assert!(
        line("fusion check thread: cpus").ends_with("applied"),
        "{stdout}"
    );
    assert!(
        line("servo check thread: timer_slack").ends_with("applied"),
        "{stdout}"
    );

    // The run itself: it goes on without them, and says so.
    let summary = dir.path().join("summary.json");
    let prefix = format!("ocellus_rtno_{}_", std::process::id());
    let out = unprivileged(exe)
        .arg("run")
        .arg("--rig")
        .arg(&rig)
        .arg("--summary")
        .arg(&summary)
        .args(["--iox-prefix", &prefix, "--seconds", "3"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    // Each capture process warns about its own refusals.
    assert!(
        stderr.contains("realtime: capture cam0: priority = SCHED_FIFO 20: refused"),
        "{stderr}"
    );
    assert!(
        stdout.contains("priority = SCHED_FIFO 10: refused"),
        "{stdout}"
    );
    let s: Value = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let refused: Vec<&str> = s["realtime"]["outcomes"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|o| o["applied"] == false)
        .map(|o| o["setting"].as_str().unwrap())
        .collect();
    // The stage's thread and each detection worker: priority; the process: lock_memory.
    assert!(
        refused.contains(&"lock_memory") && refused.contains(&"priority"),
        "{refused:?}"
    );
    let fusion = observed(&s, "fusion (this process)");
    assert_eq!(thread(fusion, "main")["policy"], "SCHED_OTHER", "{fusion}");
    assert_eq!(fusion["locked_kib"], 0, "{fusion}");
    assert!(s["frame_sets"].as_u64().unwrap() > 100, "{s}");
    assert!(common::shm_leftovers(&prefix).is_empty());
}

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

/// A `run` of the demo rig (its own directory, summary path and iceoryx2 prefix), started
/// and with all its capture processes up.
struct Running {
    dir: tempfile::TempDir,
    rig: std::path::PathBuf,
    summary: std::path::PathBuf,
    prefix: String,
    child: Child,
    pids: Vec<i32>,
}

/// Nothing of the run with iceoryx2 prefix `prefix` is left in /dev/shm.
fn assert_no_shm(prefix: &str) {
    let left = common::shm_leftovers(prefix);
    assert!(left.is_empty(), "{left:?}");
}

impl Running {
    fn start(tag: &str, cameras: usize, seconds: Option<f64>) -> Running {
        let dir = tempfile::tempdir().unwrap();
        let (rig, names) = ocellus_engine::demo::run::write_rig(dir.path(), cameras).unwrap();
        let summary = dir.path().join("summary.json");
        let prefix = format!("ocellus_run{tag}_{}_", std::process::id());
        let child = start(&rig, &summary, &prefix, seconds);
        let pids = common::child_pids(child.id(), names.len());
        assert_eq!(pids.len(), names.len(), "capture processes: {pids:?}");
        Running {
            dir,
            rig,
            summary,
            prefix,
            child,
            pids,
        }
    }
}

fn finish(run: Child, summary: &Path) -> serde_json::Value {
    let out = run.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "run failed:\n{stdout}\n{stderr}");
    assert!(stdout.contains("exposure → tracks"), "no table:\n{stdout}");
    // iceoryx2's global-config fallback (dead-node cleanup) used to warn on every run.
    assert!(
        !stderr.contains("No config file was loaded") && !stdout.contains("No config file"),
        "{stderr}"
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(summary).unwrap()).unwrap();
    eprintln!("{stdout}\n{s}");
    s
}

#[test]
fn a_killed_capture_process_is_restarted_and_tracking_goes_on() {
    let r = Running::start("kill", 3, Some(8.0));
    let Running {
        dir: _dir,
        rig: _,
        summary,
        prefix,
        child: run,
        pids,
    } = r;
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
    // (Counts, not a rate: a debug build on a loaded machine falls behind the trigger.)
    let sets = s["frames_complete"].as_u64().unwrap() + s["frames_partial"].as_u64().unwrap();
    assert!(sets > 200, "{s}");
    assert!(s["frames_partial"].as_u64().unwrap() > 0, "{s}");
    for (i, f) in s["camera_frames"].as_array().unwrap().iter().enumerate() {
        assert!(f.as_u64().unwrap() > 100, "camera {i}: {s}");
    }
    assert_eq!(s["shm_leftovers"], 0, "{s}");
    assert_no_shm(&prefix);
}

/// docs/SECURITY.md: everything a running rig has in /dev/shm (data segments,
/// connections, the domain's node counter that iceoryx2 creates 0666) is the user's alone,
/// mode 0600, so another local user can neither read the frames nor inject data.
fn assert_shm_private(prefix: &str) {
    use std::os::unix::fs::PermissionsExt;
    let files = common::shm_leftovers(prefix);
    // Frames and tracks segments, their connections and the node counter at least.
    assert!(files.len() >= 4, "{files:?}");
    assert!(
        files.iter().any(|f| f.contains("_node.")),
        "no node counter: {files:?}"
    );
    for f in &files {
        let Ok(meta) = std::fs::metadata(Path::new("/dev/shm").join(f)) else {
            continue; // (gone meanwhile: a connection that closed)
        };
        let mode = meta.permissions().mode() & 0o777;
        assert_eq!(mode & 0o077, 0, "/dev/shm/{f} is mode {mode:o}");
    }
}

/// Sends `signal` to a run without `--seconds` after 2 s: it must end like Ctrl-C, with
/// its summary written, its capture processes gone and nothing left in /dev/shm.
fn stops_cleanly_on(signal: Signal, tag: &str) {
    let r = Running::start(tag, 2, None);
    let Running {
        dir: _dir,
        rig: _,
        summary,
        prefix,
        child: run,
        pids,
    } = r;
    std::thread::sleep(Duration::from_secs(2));
    assert_shm_private(&prefix);
    kill_process(Pid::from_child(&run), signal).unwrap();
    let s = finish(run, &summary);
    assert!(s["frame_sets"].as_u64().unwrap() > 0, "{s}");
    assert_eq!(s["shm_leftovers"], 0, "{s}");
    let left = wait_gone(&pids, Duration::from_secs(5));
    assert!(left.is_empty(), "capture processes {left:?} still there");
    assert_no_shm(&prefix);
}

#[test]
fn sigint_ends_a_run_cleanly() {
    stops_cleanly_on(Signal::INT, "int");
}

/// Whether `pid` is still a live process (a zombie waiting for PID 1 to reap it is not).
fn alive(pid: i32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Ok(stat) => {
            // `pid (comm) S …`: the state follows the last ')'.
            let state = stat.rsplit(')').next().unwrap_or("").trim_start();
            !state.starts_with('Z') && !state.starts_with('X')
        }
        Err(_) => false,
    }
}

fn wait_gone(pids: &[i32], within: Duration) -> Vec<i32> {
    let deadline = std::time::Instant::now() + within;
    loop {
        let left: Vec<i32> = pids.iter().copied().filter(|&p| alive(p)).collect();
        if left.is_empty() || std::time::Instant::now() > deadline {
            return left;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn sigcont_does_not_end_a_run() {
    // Ctrl-Z then `fg` (SIGTSTP, SIGCONT) interrupts every wait: it used to end the run
    // early with exit 0 ("2.4 s tracked" of 8).
    let r = Running::start("cont", 2, Some(4.0));
    let Running {
        dir: _dir,
        rig: _,
        summary,
        prefix: _,
        child: run,
        pids,
    } = r;
    std::thread::sleep(Duration::from_millis(1500));
    for _ in 0..3 {
        for pid in pids.iter().copied().chain([run.id() as i32]) {
            let _ = kill_process(Pid::from_raw(pid).unwrap(), Signal::CONT);
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    let s = finish(run, &summary);
    let seconds = s["seconds"].as_f64().unwrap();
    assert!(seconds > 3.5, "the run stopped after {seconds} s: {s}");
    assert_eq!(s["capture_restarts"], serde_json::json!([0, 0]), "{s}");
}

#[test]
fn sighup_ends_a_run_like_sigint() {
    // Closing the terminal used to kill the launcher by SIGHUP's default action, with no
    // summary and every child left running.
    stops_cleanly_on(Signal::HUP, "hup");
}

#[test]
fn capture_processes_die_with_a_killed_launcher() {
    // SIGKILL cannot be caught: the children used to be re-parented to PID 1 and go on
    // (one ran ~10 minutes). Now the kernel sends them SIGTERM (PR_SET_PDEATHSIG).
    let r = Running::start("killed", 2, None);
    let Running {
        dir: _dir,
        rig: _,
        summary: _,
        prefix,
        child: mut run,
        pids,
    } = r;
    std::thread::sleep(Duration::from_secs(2));
    run.kill().unwrap();
    run.wait().unwrap();
    let left = wait_gone(&pids, Duration::from_secs(5));
    for &p in &left {
        let _ = kill_process(Pid::from_raw(p).unwrap(), Signal::KILL);
    }
    assert!(
        left.is_empty(),
        "capture processes {left:?} outlived the launcher"
    );
    // Their last one out also removed the domain's files the launcher could not
    // (iceoryx2's node counter, created 0666, is what used to stay).
    let deadline = std::time::Instant::now() + Duration::from_secs(3);
    while !common::shm_leftovers(&prefix).is_empty() && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_no_shm(&prefix);
}

#[test]
fn absurd_seconds_are_refused_before_anything_starts() {
    // `--seconds 1e20` used to overflow the stop time: `demo` printed nonsense and `run`
    // exited at once with zeros.
    for args in [
        &["demo", "--seconds", "1e20"][..],
        &["demo", "--seconds", "nan"][..],
        &["run", "--rig", "nonexistent.toml", "--seconds", "1e20"][..],
        &["sim", "--rig", "nonexistent.toml", "--seconds=-1"][..],
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_ocellus"))
            .args(args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{args:?} accepted");
        assert!(err.contains("--seconds"), "{args:?}: {err}");
    }
}

#[test]
fn a_missing_replay_source_is_refused_before_anything_starts() {
    // It used to restart that camera once a second and exit 0 with "0 frames received".
    let dir = tempfile::tempdir().unwrap();
    let (_, names) = ocellus_engine::demo::run::write_rig(dir.path(), 2).unwrap();
    let rig = dir.path().join("replay_rig.toml");
    std::fs::write(
        &rig,
        format!(
            "name = \"preflight{}\"\ncalibration = \"calibration.toml\"\n\
             [[cameras]]\nname = \"{}\"\nsource = {{ kind = \"synthetic\" }}\n\
             [[cameras]]\nname = \"{}\"\nsource = {{ kind = \"replay\", path = \"missing.ocrec\" }}\n",
            std::process::id(),
            names[0],
            names[1]
        ),
    )
    .unwrap();
    let summary = dir.path().join("summary.json");
    let prefix = format!("ocellus_runpre_{}_", std::process::id());
    let out = start(&rig, &summary, &prefix, Some(5.0))
        .wait_with_output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "accepted a missing recording: {err}");
    assert!(
        err.contains(&names[1]) && err.contains("missing.ocrec"),
        "the error names neither the camera nor the file: {err}"
    );
    assert!(!summary.exists(), "it ran before refusing");
    assert_no_shm(&prefix);
}

#[test]
fn a_second_run_of_a_running_rig_is_refused_not_fused_from_the_first() {
    // With the first run's (or orphaned) capture processes alive, a second run used to
    // fail every capture with ExceedsMaxSupportedPublishers yet report "fused 100.2 Hz"
    // and exit 0, from the other processes' frames.
    let r = Running::start("twice", 2, None);
    let Running {
        dir,
        rig,
        summary: first_summary,
        prefix,
        child: first,
        pids,
    } = r;
    std::thread::sleep(Duration::from_secs(2));
    let second_summary = dir.path().join("second.json");
    let second = start(&rig, &second_summary, &prefix, Some(2.0))
        .wait_with_output()
        .unwrap();
    let err = String::from_utf8_lossy(&second.stderr);
    kill_process(Pid::from_child(&first), Signal::INT).unwrap();
    let s = finish(first, &first_summary);
    assert!(!second.status.success(), "the second run succeeded: {err}");
    assert!(err.contains("already running"), "{err}");
    for pid in &pids {
        assert!(err.contains(&pid.to_string()), "pid {pid} not named: {err}");
    }
    assert!(!second_summary.exists());
    // The first run was not disturbed.
    assert_eq!(s["capture_restarts"], serde_json::json!([0, 0]), "{s}");
    assert_eq!(s["shm_leftovers"], 0, "{s}");
}

/// A demo killed by SIGKILL cannot remove its generated rig's private directory; its sim
/// process, which gets SIGTERM when the launcher dies, removes it (it used to stay in
/// /tmp), and every child is gone.
#[test]
fn a_killed_demo_leaves_no_temporary_directory() {
    let mut demo = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args(["demo", "--cameras", "2", "--no-servo", "--seconds", "60"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // The sim world and two capture processes.
    let pids = common::child_pids(demo.id(), 3);
    assert_eq!(pids.len(), 3, "children: {pids:?}");
    let rig = pids
        .iter()
        .find_map(|p| {
            let cmd = std::fs::read(format!("/proc/{p}/cmdline")).ok()?;
            let args: Vec<String> = cmd
                .split(|b| *b == 0)
                .map(|a| String::from_utf8_lossy(a).into_owned())
                .collect();
            let i = args.iter().position(|a| a == "--rig")?;
            args.get(i + 1).map(std::path::PathBuf::from)
        })
        .unwrap();
    let dir = rig.parent().unwrap().to_owned();
    assert!(dir.is_dir(), "{dir:?}");
    std::thread::sleep(Duration::from_secs(2));
    demo.kill().unwrap();
    demo.wait().unwrap();
    let left = wait_gone(&pids, Duration::from_secs(10));
    for &p in &left {
        let _ = kill_process(Pid::from_raw(p).unwrap(), Signal::KILL);
    }
    assert!(left.is_empty(), "children {left:?} outlived the demo");
    let deadline = std::time::Instant::now() + Duration::from_secs(3);
    while dir.exists() && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(!dir.exists(), "{dir:?} outlived the killed demo");
    let prefix = format!("ocellus_demo_{}_", demo.id());
    let deadline = std::time::Instant::now() + Duration::from_secs(3);
    while !common::shm_leftovers(&prefix).is_empty() && std::time::Instant::now() < deadline {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        common::shm_leftovers(&prefix).is_empty(),
        "{:?}",
        common::shm_leftovers(&prefix)
    );
}

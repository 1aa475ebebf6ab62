//! `ocellus run` flying the two sim quadrotors of `examples/rigs/sim_quadrotor` in
//! `offboard` mode, through real MAVLink bytes over UDP to the sim world's PX4 stand-ins
//! (docs/VEHICLES.md), as a user runs it. The sim world's ground truth (read by the run
//! for the summary only) says what happened:
//!
//! - nominal: both vehicles arm, take off, hover within 20 mm RMS of their set-points, are
//!   back within 2 cm less than 2 s after a 1 N gust, and land (NAV_LAND) on the plan's
//!   time; set-points at 50 Hz from fresh poses;
//! - every camera frozen (SIGSTOP) in the hover: the level hover on the last estimate,
//!   then NAV_LAND after `hold_s`; both vehicles land softly;
//! - the run itself frozen (SIGSTOP: no set-points, no pose): the autopilots' own
//!   link-loss failsafe lands them, and when the run comes back it sees the mode taken
//!   over and sends nothing more.
//!
//! One test, the three runs one after the other (each has four cameras at 100 Hz).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use common::SIM_QUADROTOR_EXAMPLE as EXAMPLE;
use common::free_udp_port as free_port;
use rustix::process::{Pid, Signal, kill_process};
use serde_json::Value;

/// The example rig in `dir`, on free ports, landing at `land_after_s` (if any), with
/// the gusts of the example (12 s and 15 s of flight) moved to `gusts_at_s`.
fn write_rig(dir: &Path, land_after_s: Option<f64>, gusts_at_s: Option<(f64, f64)>) -> PathBuf {
    let mut text = std::fs::read_to_string(format!("{EXAMPLE}/rig.toml")).unwrap();
    for old in ["14601", "14602"] {
        assert!(text.contains(old));
        text = text.replace(old, &free_port().to_string());
    }
    assert_eq!(text.matches("land_after_s = 25.0").count(), 2);
    text = text.replace(
        "land_after_s = 25.0",
        &land_after_s.map_or(String::new(), |t| format!("land_after_s = {t:?}")),
    );
    let (a, b) = ("at_s = 12.0", "at_s = 15.0");
    assert!(text.contains(a) && text.contains(b));
    match gusts_at_s {
        Some((ta, tb)) => {
            text = text
                .replace(a, &format!("at_s = {ta:?}"))
                .replace(b, &format!("at_s = {tb:?}"));
        }
        None => {
            text = text
                .lines()
                .filter(|l| !l.starts_with("gusts = "))
                .collect::<Vec<_>>()
                .join("\n");
        }
    }
    std::fs::copy(
        format!("{EXAMPLE}/calibration.toml"),
        dir.join("calibration.toml"),
    )
    .unwrap();
    let rig = dir.join("rig.toml");
    std::fs::write(&rig, text).unwrap();
    rig
}

fn start(rig: &Path, summary: &Path, seconds: f64, log: &Path) -> Child {
    let prefix = format!("ocob{}_", std::process::id());
    Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .arg("run")
        .arg("--rig")
        .arg(rig)
        .arg("--summary")
        .arg(summary)
        .args(["--iox-prefix", &prefix])
        .args(["--seconds", &seconds.to_string()])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(log).unwrap())
        .spawn()
        .unwrap()
}

fn finish(mut child: Child, summary: &Path, log: &Path) -> Value {
    let deadline = Instant::now() + Duration::from_secs(120);
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("the run did not end; log:\n{}", tail(log));
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(
        status.success(),
        "run failed: {status}; log:\n{}",
        tail(log)
    );
    serde_json::from_str(&std::fs::read_to_string(summary).unwrap()).unwrap()
}

fn tail(log: &Path) -> String {
    let text = std::fs::read_to_string(log).unwrap_or_default();
    let lines: Vec<&str> = text.lines().collect();
    lines[lines.len().saturating_sub(60)..].join("\n")
}

/// The children of `pid` whose command line has `word` as an argument.
fn children(pid: u32, word: &str) -> Vec<i32> {
    let mut out = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(p) = e.file_name().to_string_lossy().parse::<i32>() else {
            continue;
        };
        let Ok(stat) = std::fs::read_to_string(format!("/proc/{p}/stat")) else {
            continue;
        };
        // pid (comm) state ppid …: the comm may hold spaces, so parse after the ')'.
        let Some(rest) = stat.rsplit_once(')').map(|(_, r)| r) else {
            continue;
        };
        let ppid: u32 = rest.split_whitespace().nth(1).unwrap().parse().unwrap();
        let cmdline = std::fs::read(format!("/proc/{p}/cmdline")).unwrap_or_default();
        if ppid == pid && cmdline.split(|b| *b == 0).any(|a| a == word.as_bytes()) {
            out.push(p);
        }
    }
    out
}

fn signal(pids: &[i32], sig: Signal) {
    for p in pids {
        kill_process(Pid::from_raw(*p).unwrap(), sig).unwrap();
    }
}

fn num(v: &Value) -> f64 {
    v.as_f64().unwrap_or(f64::NAN)
}

fn flights(s: &Value) -> Vec<(String, Value)> {
    let v = s["vehicles"].as_array().unwrap();
    assert_eq!(v.len(), 2, "{s:#}");
    v.iter()
        .map(|v| {
            (
                v["name"].as_str().unwrap().to_owned(),
                v["vehicle"]["flight"].clone(),
            )
        })
        .collect()
}

#[test]
fn two_sim_quadrotors_fly_over_mavlink_and_survive_losing_the_cameras_and_the_link() {
    let dir = tempfile::tempdir().unwrap();

    // Nominal: take-off 3 s, settle 2 s, gusts at 9 s and 10 s of flight, land at 16 s.
    let d = dir.path().join("nominal");
    std::fs::create_dir(&d).unwrap();
    let rig = write_rig(&d, Some(16.0), Some((9.0, 10.0)));
    let (summary, log) = (d.join("s.json"), d.join("run.log"));
    let s = finish(start(&rig, &summary, 24.0, &log), &summary, &log);
    for (name, f) in flights(&s) {
        let t = &f["truth"];
        println!(
            "{name}: hover {:.1} mm RMS (truth), gust peak {:.0} mm, back in {:.2} s, {} set-points over {:.1} s ({} safe), exposure → set-point p50 {} µs p99 {} µs",
            num(&t["hover_rms_mm"]),
            num(&t["gust_peak_mm"]),
            num(&t["gust_recovery_s"]),
            f["setpoints_sent"],
            num(&f["flight_s"]),
            f["safe_commands"],
            f["exposure_to_setpoint_us"]["p50"],
            f["exposure_to_setpoint_us"]["p99"],
        );
        assert_eq!(f["state"], "landed", "{name}: {f:#}\n{}", tail(&log));
        assert_eq!(f["reason"], "plan", "{name}: {f:#}");
        assert!(num(&t["hover_rms_mm"]) <= 20.0, "{name}: {t:#}");
        assert!(num(&t["hover_samples"]) >= 150.0, "{name}: {t:#}");
        assert_eq!(t["gusts"], 1, "{name}: {t:#}");
        assert!(
            num(&t["gust_peak_mm"]) > 30.0,
            "{name}: the gust pushed: {t:#}"
        );
        let back = num(&t["gust_recovery_s"]);
        assert!(back < 2.0, "{name}: gust recovery {back} s: {t:#}");
        assert_eq!(t["landed"], true, "{name}: {t:#}");
        assert_eq!(t["touchdowns"], 1, "{name}: {t:#}");
        assert!(num(&t["touchdown_speed_m_s"]) < 1.0, "{name}: {t:#}");
        assert_eq!(t["link_failsafes"], 0, "{name}: {t:#}");
        // A stall of the shared host over 3 frame periods may give a tick or two of the
        // safe hover; more is a fault.
        assert!(num(&f["safe_commands"]) <= 10.0, "{name}: {f:#}");
        assert_eq!(f["geofence_breaches"], 0, "{name}: {f:#}");
        // 50 Hz set-points over the flight (the stream before the switch included).
        let rate = num(&f["commands"]) / num(&f["flight_s"]);
        assert!((45.0..=52.0).contains(&rate), "{name}: {rate} Hz: {f:#}");
        assert!(
            num(&f["exposure_to_setpoint_us"]["p50"]) < 20_000.0,
            "{f:#}"
        );
        assert_eq!(f["arm_requests"], 1, "{name}: {f:#}");
    }

    // Every camera frozen for 4 s in the hover: hover on the estimate, then land.
    let d = dir.path().join("cameras");
    std::fs::create_dir(&d).unwrap();
    let rig = write_rig(&d, None, None);
    let (summary, log) = (d.join("s.json"), d.join("run.log"));
    let run = start(&rig, &summary, 20.0, &log);
    std::thread::sleep(Duration::from_secs(10));
    let cams = children(run.id(), "capture");
    assert_eq!(cams.len(), 4, "capture processes of {}", run.id());
    signal(&cams, Signal::STOP);
    std::thread::sleep(Duration::from_secs(4));
    signal(&cams, Signal::CONT);
    let s = finish(run, &summary, &log);
    for (name, f) in flights(&s) {
        let t = &f["truth"];
        println!(
            "{name} (cameras lost): {} safe set-points, reason {}, landed {} at {:.2} m/s",
            f["safe_commands"],
            f["reason"],
            t["landed"],
            num(&t["touchdown_speed_m_s"])
        );
        assert_eq!(f["reason"], "vision lost", "{name}: {f:#}\n{}", tail(&log));
        assert_eq!(f["safe_entries"], 1, "{name}: {f:#}");
        // hold_s = 2 s of the level hover at 50 Hz.
        let safe = num(&f["safe_commands"]);
        assert!((80.0..=110.0).contains(&safe), "{name}: {f:#}");
        assert!(num(&f["land_requests"]) >= 1.0, "{name}: {f:#}");
        assert_eq!(t["landed"], true, "{name}: {t:#}");
        assert!(num(&t["touchdown_speed_m_s"]) < 1.0, "{name}: {t:#}");
    }

    // The run frozen for 1.5 s: the autopilots' offboard-loss failsafe.
    let d = dir.path().join("link");
    std::fs::create_dir(&d).unwrap();
    let rig = write_rig(&d, None, None);
    let (summary, log) = (d.join("s.json"), d.join("run.log"));
    let run = start(&rig, &summary, 18.0, &log);
    std::thread::sleep(Duration::from_secs(10));
    let pid = [run.id() as i32];
    signal(&pid, Signal::STOP);
    std::thread::sleep(Duration::from_millis(1500));
    signal(&pid, Signal::CONT);
    let s = finish(run, &summary, &log);
    for (name, f) in flights(&s) {
        let t = &f["truth"];
        println!(
            "{name} (link lost): reason {}, {} autopilot failsafes, landed {}",
            f["reason"], t["link_failsafes"], t["landed"]
        );
        assert_eq!(t["link_failsafes"], 1, "{name}: {t:#}\n{}", tail(&log));
        assert_eq!(f["state"], "aborted", "{name}: {f:#}");
        assert_eq!(f["reason"], "mode taken over", "{name}: {f:#}");
        assert_eq!(t["landed"], true, "{name}: {t:#}");
    }
}

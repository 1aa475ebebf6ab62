//! The soak (#14): the 4-camera demo with recording for 10 minutes, the resident memory
//! of every process of the run (the launcher, the sim world, each capture process)
//! sampled every 5 s. After a warm-up (a tenth of the run, at least 30 s) each process's
//! private memory (`RssAnon`: heap, stacks) must stay within 1 MB: anything that grows
//! with the run's length (a per-frame allocation kept, a trace, a leak) fails it. The
//! table also shows the total RSS and its shared part (`RssShmem`): the iceoryx2 frame
//! pools, fixed in size, whose pages count once a process has touched them — it rises in
//! steps while rarely used chunks are first touched, and is bounded by the pools.
//!
//! Outside the default test run (it takes the whole duration):
//!
//! ```sh
//! cargo test --release --test soak -- --ignored            # 600 s
//! OCELLUS_SOAK_SECONDS=120 cargo test --release --test soak -- --ignored
//! ```
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::BTreeMap;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// Largest growth of one process's RSS after the warm-up, kB.
const FLAT_KB: u64 = 1024;

/// `[VmRSS, RssAnon, RssShmem]` of `pid`, kB.
fn rss_kb(pid: i32) -> Option<[u64; 3]> {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |name: &str| {
        status
            .lines()
            .find_map(|l| l.strip_prefix(name))
            .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
    };
    Some([field("VmRSS:")?, field("RssAnon:")?, field("RssShmem:")?])
}

/// Process `pid`'s children, over all its threads.
fn children(pid: u32) -> Vec<i32> {
    let Ok(tasks) = std::fs::read_dir(format!("/proc/{pid}/task")) else {
        return Vec::new();
    };
    tasks
        .filter_map(Result::ok)
        .filter_map(|t| std::fs::read_to_string(t.path().join("children")).ok())
        .flat_map(|s| {
            s.split_whitespace()
                .filter_map(|p| p.parse().ok())
                .collect::<Vec<i32>>()
        })
        .collect()
}

/// A short name for a process of the run: `launcher`, `sim`, `capture cam_b`.
fn role(pid: i32, launcher: i32) -> String {
    if pid == launcher {
        return "launcher".into();
    }
    let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
    let args: Vec<String> = cmdline
        .split(|b| *b == 0)
        .map(|a| String::from_utf8_lossy(a).into_owned())
        .collect();
    match args.get(1).map(String::as_str) {
        Some("capture") => {
            let cam = args
                .iter()
                .position(|a| a == "--camera")
                .and_then(|i| args.get(i + 1))
                .cloned()
                .unwrap_or_default();
            format!("capture {cam}")
        }
        Some(other) => other.to_owned(),
        None => format!("pid {pid}"),
    }
}

#[derive(Default)]
struct Series {
    role: String,
    /// At the end of the warm-up, then the extremes after it: `[rss, anon, shmem]`.
    warm: Option<[u64; 3]>,
    min: [u64; 3],
    max: [u64; 3],
    last: [u64; 3],
    samples: usize,
}

#[test]
#[ignore = "a 10-minute soak: cargo test --release --test soak -- --ignored"]
fn soak_demo_with_recording_keeps_every_process_flat() {
    let seconds: u64 = std::env::var("OCELLUS_SOAK_SECONDS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(600);
    let warmup = Duration::from_secs((seconds / 10).max(30));
    let dir = tempfile::tempdir().unwrap();
    let summary = dir.path().join("summary.json");
    let mut child = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args(["demo", "--cameras", "4", "--seconds", &seconds.to_string()])
        .arg("--record")
        .arg(dir.path().join("session"))
        .arg("--summary")
        .arg(&summary)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let launcher = child.id() as i32;
    let started = Instant::now();
    let mut series: BTreeMap<i32, Series> = BTreeMap::new();
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        let warm = started.elapsed() >= warmup;
        let mut pids = vec![launcher];
        pids.extend(children(child.id()));
        for pid in pids {
            let Some(kb) = rss_kb(pid) else { continue };
            let s = series.entry(pid).or_insert_with(|| Series {
                role: role(pid, launcher),
                ..Series::default()
            });
            s.last = kb;
            if warm {
                if s.warm.is_none() {
                    s.warm = Some(kb);
                    s.min = kb;
                    s.max = kb;
                }
                for (k, v) in kb.iter().enumerate() {
                    s.min[k] = s.min[k].min(*v);
                    s.max[k] = s.max[k].max(*v);
                }
                s.samples += 1;
            }
        }
        std::thread::sleep(Duration::from_secs(5));
    };
    assert!(status.success(), "demo failed: {status:?}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    eprintln!(
        "soak: {seconds} s, fused {:.1} Hz, {} frame sets recorded ({} dropped), free-marker \
         RMS {:.2} mm, shm leftovers {}",
        s["fused_hz"].as_f64().unwrap_or(f64::NAN),
        s["recording"]["records"],
        s["recording"]["dropped"],
        s["rms_error_mm"].as_f64().unwrap_or(f64::NAN),
        s["shm_leftovers"]
    );
    eprintln!(
        "{:<16} {:>22} {:>22} {:>22} {:>8}",
        "process", "RSS warm→last (max)", "anon warm→last (max)", "shmem warm→last", "samples"
    );
    let mut grown = Vec::new();
    for x in series.values().filter(|x| x.warm.is_some()) {
        let w = x.warm.unwrap_or_default();
        eprintln!(
            "{:<16} {:>22} {:>22} {:>22} {:>8}",
            x.role,
            format!("{}→{} ({})", w[0], x.last[0], x.max[0]),
            format!("{}→{} ({})", w[1], x.last[1], x.max[1]),
            format!("{}→{}", w[2], x.last[2]),
            x.samples
        );
        if x.max[1] - x.min[1] > FLAT_KB {
            grown.push(format!(
                "{} private memory grew {} kB",
                x.role,
                x.max[1] - x.min[1]
            ));
        }
    }
    // The launcher, the sim world and the four capture processes.
    assert!(
        series.values().filter(|x| x.samples > 0).count() >= 6,
        "not every process was sampled"
    );
    assert!(grown.is_empty(), "not flat within {FLAT_KB} kB: {grown:?}");
}

//! Session recording end to end: `ocellus demo --record`, `ocellus replay` (bit-identical
//! twice, and equal to the live tracks), `ocellus export` to CSV and C3D (C3D read back by
//! the Python `c3d` package), and a recording cut off by a crash.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::collections::BTreeSet;
use std::path::Path;
use std::process::{Command, Output};

fn ocellus(args: &[&std::ffi::OsStr]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args(args)
        .output()
        .unwrap()
}

fn ok(out: Output, what: &str) -> String {
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(
        out.status.success(),
        "{what} failed:\n{}\n{stderr}",
        String::from_utf8_lossy(&out.stdout)
    );
    stderr
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn replay(session: &Path, out: &Path, summary: &Path) -> serde_json::Value {
    ok(
        ocellus(&[
            "replay".as_ref(),
            session.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
            "--summary".as_ref(),
            summary.as_os_str(),
        ]),
        "replay",
    );
    json(summary)
}

struct Row {
    frame: u64,
    time_s: f64,
    id: u32,
    xyz: [f64; 3],
    body: Option<u32>,
}

fn rows(csv: &str) -> Vec<Row> {
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "frame,time_s,id,x_mm,y_mm,z_mm,error_px,cameras,flags,body_id"
    );
    lines
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            assert_eq!(f.len(), 10, "{l}");
            Row {
                frame: f[0].parse().unwrap(),
                time_s: f[1].parse().unwrap(),
                id: f[2].parse().unwrap(),
                xyz: [
                    f[3].parse().unwrap(),
                    f[4].parse().unwrap(),
                    f[5].parse().unwrap(),
                ],
                body: (!f[9].is_empty()).then(|| f[9].parse().unwrap()),
            }
        })
        .collect()
}

#[test]
fn demo_recording_replays_bit_identically_and_exports_csv_and_c3d() {
    let dir = tempfile::tempdir().unwrap();
    let session = dir.path().join("session");
    let demo_summary = dir.path().join("demo.json");
    ok(
        ocellus(&[
            "demo".as_ref(),
            "--seconds".as_ref(),
            "2.5".as_ref(),
            "--cameras".as_ref(),
            "3".as_ref(),
            "--record".as_ref(),
            session.as_os_str(),
            "--summary".as_ref(),
            demo_summary.as_os_str(),
        ]),
        "demo --record",
    );
    let demo = json(&demo_summary);
    let records = demo["recording"]["records"].as_u64().unwrap();
    // Loose: on a loaded 2-core machine a debug demo fuses far below 100 Hz.
    assert!(records > 20, "{demo}");
    assert_eq!(
        demo["recording"]["bytes"].as_u64().unwrap(),
        std::fs::metadata(session.join("detections.ocdet"))
            .unwrap()
            .len()
    );

    // Twice, bit-identical, and equal to what the live run published.
    let (a, b) = (dir.path().join("a.csv"), dir.path().join("b.csv"));
    let sa = replay(&session, &a, &dir.path().join("a.json"));
    let sb = replay(&session, &b, &dir.path().join("b.json"));
    let (ta, tb) = (
        std::fs::read_to_string(&a).unwrap(),
        std::fs::read_to_string(&b).unwrap(),
    );
    assert_eq!(ta.as_bytes(), tb.as_bytes(), "two replays differ");
    for s in [&sa, &sb] {
        assert_eq!(s["sets"].as_u64().unwrap(), records, "{s}");
        assert_eq!(
            s["differing_sets"], 0,
            "replay differs from the live run: {s}"
        );
        assert_eq!(s["max_position_diff_mm"].as_f64().unwrap(), 0.0, "{s}");
        assert_eq!(s["complete"], true, "{s}");
        assert!(s["speed_vs_real_time"].as_f64().unwrap() > 0.0, "{s}");
    }
    let replayed = rows(&ta);
    assert!(
        replayed.len() as u64 > 3 * records / 2,
        "{} rows",
        replayed.len()
    );

    // The export of the recorded live tracks is the replay's CSV, byte for byte.
    let live = dir.path().join("live.csv");
    ok(
        ocellus(&[
            "export".as_ref(),
            session.as_os_str(),
            "--format".as_ref(),
            "csv".as_ref(),
            "--out".as_ref(),
            live.as_os_str(),
        ]),
        "export csv",
    );
    assert_eq!(std::fs::read(&live).unwrap(), ta.as_bytes());
    // Never over an existing file.
    let again = ocellus(&[
        "export".as_ref(),
        session.as_os_str(),
        "--format".as_ref(),
        "csv".as_ref(),
        "--out".as_ref(),
        live.as_os_str(),
    ]);
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("live.csv"));

    let c3d = dir.path().join("tracks.c3d");
    ok(
        ocellus(&[
            "export".as_ref(),
            session.as_os_str(),
            "--format".as_ref(),
            "c3d".as_ref(),
            "--out".as_ref(),
            c3d.as_os_str(),
        ]),
        "export c3d",
    );
    let Some(python) = common::python_peer("c3d_export_reads_back", &["c3d"]) else {
        return;
    };
    let out: serde_json::Value =
        serde_json::from_str(&python.run("read_c3d.py", &[c3d.as_os_str()])).unwrap();
    assert_eq!(out["rate"].as_f64().unwrap(), 100.0);
    assert_eq!(out["units"], "mm");
    assert_eq!(out["first_frame"], 1);
    let frames = out["frames"].as_u64().unwrap();
    assert_eq!(out["last_frame"].as_u64().unwrap(), frames);
    let last_time = replayed.last().unwrap().time_s;
    assert_eq!(frames, (last_time * 100.0).round() as u64 + 1, "{out:.200}");
    let labels: Vec<String> = out["labels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l.as_str().unwrap().to_owned())
        .collect();
    // A track is labelled by the first rigid body it is ever a marker of.
    let mut body_of = std::collections::HashMap::new();
    for r in &replayed {
        let e = body_of.entry(r.id).or_insert(None);
        if e.is_none() {
            *e = r.body;
        }
    }
    let label = |r: &Row| match body_of[&r.id] {
        Some(b) => format!("B{b}_M{}", r.id),
        None => format!("M{}", r.id),
    };
    let expected: BTreeSet<String> = replayed.iter().map(label).collect();
    assert_eq!(labels.iter().cloned().collect::<BTreeSet<_>>(), expected);
    // Every CSV row is a valid C3D sample at its frame, in mm to f32 precision.
    let samples = out["samples"].as_array().unwrap();
    assert_eq!(samples.len(), replayed.len());
    let mut by_key = std::collections::HashMap::new();
    for s in samples {
        let key = (s[0].as_u64().unwrap(), s[1].as_str().unwrap().to_owned());
        by_key.insert(
            key,
            [
                s[2].as_f64().unwrap(),
                s[3].as_f64().unwrap(),
                s[4].as_f64().unwrap(),
            ],
        );
    }
    for r in &replayed {
        let frame = (r.time_s * 100.0).round() as u64 + 1;
        let got = by_key
            .get(&(frame, label(r)))
            .unwrap_or_else(|| panic!("no C3D sample for frame {frame} {}", label(r)));
        for i in 0..3 {
            assert!(
                (got[i] - r.xyz[i]).abs() <= 1e-3 * r.xyz[i].abs().max(1.0),
                "frame {} id {}: C3D {got:?} vs CSV {:?}",
                r.frame,
                r.id,
                r.xyz
            );
        }
    }
    // Plausible: the demo volume is ~2 m across, in mm.
    assert!(
        replayed
            .iter()
            .all(|r| r.xyz.iter().all(|v| v.abs() < 5000.0))
    );

    // A crash mid-record: the replay keeps every complete record before the cut and
    // gives exactly the first rows of the full replay.
    let cut = dir.path().join("cut");
    std::fs::create_dir(&cut).unwrap();
    for f in ["calibration.toml", "session.toml", "detections.ocdet"] {
        std::fs::copy(session.join(f), cut.join(f)).unwrap();
    }
    let det = cut.join("detections.ocdet");
    let len = std::fs::metadata(&det).unwrap().len();
    std::fs::OpenOptions::new()
        .write(true)
        .open(&det)
        .unwrap()
        .set_len(len / 2 + 7)
        .unwrap();
    let cut_csv = dir.path().join("cut.csv");
    let sc = replay(&cut, &cut_csv, &dir.path().join("cut.json"));
    assert_eq!(sc["complete"], false, "{sc}");
    assert!(sc["tail"].as_str().unwrap().contains("incomplete"), "{sc}");
    let n = sc["sets"].as_u64().unwrap();
    assert!(n > records / 3 && n < records, "{n} of {records}");
    let cut_text = std::fs::read_to_string(&cut_csv).unwrap();
    assert!(
        ta.starts_with(&cut_text),
        "the cut replay is not a prefix of the full one"
    );
    assert!(rows(&cut_text).len() < replayed.len());
}

#[test]
fn replay_and_export_refuse_what_is_not_a_recording() {
    let dir = tempfile::tempdir().unwrap();
    let out = ocellus(&["replay".as_ref(), dir.path().join("nothing").as_os_str()]);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(
        e.contains("nothing") && e.contains("no such directory"),
        "{e}"
    );
    let out = ocellus(&[
        "export".as_ref(),
        dir.path().as_os_str(),
        "--format".as_ref(),
        "c3d".as_ref(),
        "--out".as_ref(),
        dir.path().join("x.c3d").as_os_str(),
    ]);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("not a session recording"), "{e}");
    let out = ocellus(&[
        "export".as_ref(),
        dir.path().as_os_str(),
        "--format".as_ref(),
        "trc".as_ref(),
        "--out".as_ref(),
        "x".as_ref(),
    ]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("csv or c3d"));
}

//! The Python tracks client (`examples/python/print_tracks.py`, iceoryx2 from PyPI)
//! against a live `ocellus demo`: it reads the fixed-size `TracksMessage` from shared
//! memory with the ctypes mirror of docs/WIRE.md.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::process::{Command, Stdio};

#[test]
#[cfg_attr(
    not(python_peers),
    ignore = "needs the Python peers: pip install -r tests/python/requirements.txt"
)]
fn python_client_reads_live_tracks() {
    let Some(python) = common::python_peer("python_tracks", &["iceoryx2"]) else {
        return;
    };
    let mut demo = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args(["demo", "--seconds", "6"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // The demo's iceoryx2 prefix is `ocellus_demo_<its pid>_`, its rig name `demo`.
    let prefix = format!("ocellus_demo_{}_", demo.id());
    let out = python.run(
        "../../examples/python/print_tracks.py",
        &[
            "--rig".as_ref(),
            "demo".as_ref(),
            "--prefix".as_ref(),
            prefix.as_ref(),
            "--messages".as_ref(),
            "5".as_ref(),
            "--timeout".as_ref(),
            "30".as_ref(),
        ],
    );
    assert!(demo.wait().unwrap().success());
    let frames: Vec<&str> = out.lines().filter(|l| l.starts_with("tracks ")).collect();
    assert_eq!(frames.len(), 5, "{out}");
    // Frame indices increase; points carry finite positions inside the demo volume.
    let index = |l: &str| -> u64 {
        l.split(' ')
            .find_map(|f| f.strip_prefix("frame="))
            .unwrap()
            .parse()
            .unwrap()
    };
    assert!(
        frames.windows(2).all(|w| index(w[0]) < index(w[1])),
        "{out}"
    );
    let points: Vec<&str> = out
        .lines()
        .filter(|l| l.trim_start().starts_with("point "))
        .collect();
    assert!(!points.is_empty(), "{out}");
    for p in points {
        let xyz = p.split("xyz=(").nth(1).unwrap().split(')').next().unwrap();
        let v: Vec<f64> = xyz.split(", ").map(|x| x.parse().unwrap()).collect();
        assert!(
            v.iter().all(|x| x.is_finite()) && v[0].abs() < 1.5 && v[2] > 0.0,
            "{p}"
        );
    }
}

//! `examples/python/subscribe_frames.py` (the `iceoryx2` PyPI bindings, zero-copy numpy
//! view) against a live `ocellus capture` process of a synthetic camera: the stamps,
//! sequence numbers and shape it prints must be those of the published frames.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::collections::HashMap;
use std::time::Duration;

use common::capture::{TestRig, signal, wait_exit};

const PERIOD_NS: u64 = 20_000_000;
const OFFSET_NS: u64 = 250_000;

#[test]
#[cfg_attr(
    not(python_peers),
    ignore = "needs the Python peers: pip install -r tests/python/requirements.txt"
)]
fn python_client_receives_live_frames() {
    let Some(python) = common::python_peer("python_subscriber", &["iceoryx2", "numpy"]) else {
        return;
    };
    let rig = TestRig::new(
        "py",
        "[trigger]\nrate_hz = 50.0\n[[cameras]]\nname = \"cam_b\"\noffset_us = 250\n\
         source = { kind = \"synthetic\" }\n",
    );
    let child = rig.spawn_capture("cam_b", &[]);
    let out = python.run(
        "../../examples/python/subscribe_frames.py",
        &[
            "--rig".as_ref(),
            rig.name.as_ref(),
            "--camera".as_ref(),
            "cam_b".as_ref(),
            "--prefix".as_ref(),
            rig.prefix.as_ref(),
            "--frames".as_ref(),
            "5".as_ref(),
            "--timeout".as_ref(),
            "30".as_ref(),
        ],
    );
    signal(&child, "INT");
    let (status, stderr) = wait_exit(child, Duration::from_secs(30));
    assert!(status.success(), "{status}\n{stderr}");

    let frames: Vec<HashMap<String, String>> = out
        .lines()
        .filter_map(|l| l.strip_prefix("frame "))
        .map(|l| {
            // `shape=(480, 640)` contains a space: split on `key=` boundaries instead.
            let mut fields = HashMap::new();
            for part in l.split(' ') {
                if let Some((k, v)) = part.split_once('=') {
                    fields.insert(k.to_owned(), v.to_owned());
                } else if let Some(last) = fields.get_mut("shape") {
                    last.push(' ');
                    last.push_str(part);
                }
            }
            fields
        })
        .collect();
    assert_eq!(frames.len(), 5, "{out}");
    let num = |f: &HashMap<String, String>, k: &str| -> u64 { f[k].parse().unwrap() };
    for f in &frames {
        assert_eq!(f["shape"], "(480, 640)", "{f:?}");
        assert_eq!(num(f, "camera_index"), 1);
        assert_eq!(num(f, "trigger_offset_ns"), OFFSET_NS);
        let exposure = num(f, "exposure_mid_ns");
        assert_eq!((exposure - OFFSET_NS) % PERIOD_NS, 0, "{f:?}");
        assert!(num(f, "publish_ns") > exposure, "{f:?}");
    }
    for w in frames.windows(2) {
        assert!(num(&w[1], "sequence") > num(&w[0], "sequence"));
        assert!(num(&w[1], "exposure_mid_ns") > num(&w[0], "exposure_mid_ns"));
    }
    assert!(
        rig.leftover_files().is_empty(),
        "{:?}",
        rig.leftover_files()
    );
}

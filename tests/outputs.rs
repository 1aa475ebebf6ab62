//! The NatNet and VRPN outputs against real third-party clients, on a live `ocellus demo
//! --natnet --vrpn` (docs/OUTPUTS.md):
//!
//! - libmotioncapture (`pip install motioncapture`, the library behind crazyswarm2's
//!   motion_capture_tracking) through its OptiTrack (NatNet) and VRPN clients reads every
//!   rigid body by name, each pose equal to one the tracks topic published (0.01 mm,
//!   0.01°), at close to the tracking rate;
//! - the `natnet` package (PyPI) reads the model definitions, and per frame the rigid
//!   bodies, the labeled and the unlabeled markers and the stamps of the tracks message
//!   with the same frame index;
//! - malformed NatNet requests and VRPN handshakes sent meanwhile are counted and change
//!   nothing for the clients;
//! - the summary reports each output and its `latency_us.tracks_to_<name>`.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::collections::HashMap;
use std::io::Write;
use std::net::{TcpListener, TcpStream, UdpSocket};
use std::process::{Command, Stdio};
use std::time::Duration;

use common::tracks::{DemoTracks, angle_deg, dist, f64s, wait_within};
use ocellus_engine::wire::{
    POINT_BODY_MEMBER, POINT_COASTING, POSE_KABSCH, POSE_RAYS, TracksMessage,
};

/// A UDP port `p` with `p + 1` free too (NatNet's command and data ports).
fn natnet_ports() -> u16 {
    loop {
        let a = UdpSocket::bind("127.0.0.1:0").unwrap();
        let p = a.local_addr().unwrap().port();
        if p < 65_000 && UdpSocket::bind(("127.0.0.1", p + 1)).is_ok() {
            return p;
        }
    }
}

/// A port free for both TCP and UDP (VRPN listens on both).
fn vrpn_port() -> u16 {
    loop {
        let t = TcpListener::bind("127.0.0.1:0").unwrap();
        let p = t.local_addr().unwrap().port();
        if UdpSocket::bind(("127.0.0.1", p)).is_ok() {
            return p;
        }
    }
}

/// Garbage for both servers: datagrams NatNet cannot parse, a VRPN request naming another
/// host, a VRPN connection with a wrong cookie, and one that never sends anything (held
/// open until the returned streams are dropped). Returns the TCP connections.
fn send_garbage(natnet: u16, vrpn: u16) -> [TcpStream; 2] {
    let u = UdpSocket::bind("127.0.0.1:0").unwrap();
    for bad in [
        &[1u8, 2][..],
        &[0, 0, 200, 0, 1],
        &[0xff, 0xff, 0, 0],
        &[9; 700],
    ] {
        u.send_to(bad, ("127.0.0.1", natnet)).unwrap();
    }
    u.send_to(b"hello\0", ("127.0.0.1", vrpn)).unwrap();
    u.send_to(b"10.9.8.7 5000\0", ("127.0.0.1", vrpn)).unwrap();
    let mut bad = TcpStream::connect(("127.0.0.1", vrpn)).unwrap();
    bad.write_all(b"GET / HTTP/1.0\r\n\r\n......").unwrap();
    [bad, TcpStream::connect(("127.0.0.1", vrpn)).unwrap()]
}

#[test]
#[cfg_attr(
    not(python_peers),
    ignore = "needs the Python peers: pip install -r tests/python/requirements.txt"
)]
fn natnet_and_vrpn_clients_read_the_demo() {
    let Some(python) = common::python_peer("outputs", &["motioncapture", "natnet", "numpy"]) else {
        return;
    };
    let (nn, vr) = (natnet_ports(), vrpn_port());
    let dir = tempfile::tempdir().unwrap();
    let summary_path = dir.path().join("summary.json");
    let mut demo = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args(["demo", "--seconds", "20", "--summary"])
        .arg(&summary_path)
        .args(["--natnet", &format!("127.0.0.1:{nn}")])
        .args(["--vrpn", &format!("127.0.0.1:{vr}")])
        // Its log to a file: a pipe nobody reads until the end could block it.
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(dir.path().join("demo.log")).unwrap())
        .spawn()
        .unwrap();
    let recorder = DemoTracks::record(demo.id());
    // The servers are up once the demo's tracks flow (they start before the cameras).
    recorder.wait_for(100, Duration::from_secs(40));
    let garbage = send_garbage(nn, vr);
    // Output to files: three clients writing to pipes read one after the other would
    // block each other.
    let client = |args: &[String]| {
        let name = &args[0];
        let out = std::fs::File::create(dir.path().join(format!("{name}.out"))).unwrap();
        let err = std::fs::File::create(dir.path().join(format!("{name}.err"))).unwrap();
        python
            .command("outputs_client.py")
            .args(args)
            .stdout(out)
            .stderr(err)
            .spawn()
            .unwrap()
    };
    let seconds = "4".to_owned();
    let clients = [
        (
            "optitrack",
            client(&[
                "optitrack".into(),
                "127.0.0.1".into(),
                nn.to_string(),
                seconds.clone(),
            ]),
        ),
        (
            "vrpn",
            client(&["vrpn".into(), format!("127.0.0.1:{vr}"), seconds.clone()]),
        ),
        (
            "natnet",
            client(&[
                "natnet".into(),
                "127.0.0.1".into(),
                nn.to_string(),
                seconds.clone(),
            ]),
        ),
    ];
    let mut outputs: HashMap<&str, Vec<serde_json::Value>> = HashMap::new();
    for (name, mut child) in clients {
        // libmotioncapture's NatNet client blocks for good without a server: a deadline.
        let status = wait_within(&mut child, Duration::from_secs(60))
            .unwrap_or_else(|| panic!("the {name} client did not finish within 60 s"));
        let stdout = std::fs::read_to_string(dir.path().join(format!("{name}.out"))).unwrap();
        let stderr = std::fs::read_to_string(dir.path().join(format!("{name}.err"))).unwrap();
        assert!(
            status.success(),
            "{name} client failed ({status}):\n{}\n{stderr}",
            &stdout[..stdout.len().min(2000)],
        );
        // libmotioncapture prints its own lines too ("Using unicast from server …").
        let lines = stdout
            .lines()
            .filter(|l| l.starts_with('{'))
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        outputs.insert(name, lines);
    }
    drop(garbage);
    let demo_status = demo.wait().unwrap();
    let tracks = recorder.finish();
    assert!(
        demo_status.success(),
        "demo failed:\n{}",
        std::fs::read_to_string(dir.path().join("demo.log")).unwrap_or_default()
    );
    assert!(tracks.len() > 500, "{} tracks messages", tracks.len());
    // The recorder's subscription holds 4 messages: on a loaded machine it may lose some,
    // and a client's pose from such a message matches nothing recorded.
    let span = tracks.last().unwrap().frame_index - tracks[0].frame_index + 1;
    let lost = span - tracks.len() as u64;
    let allowed = |samples: usize| if lost == 0 { 0 } else { samples / 50 + 1 };
    let names = ["body", "tool"];

    // libmotioncapture, both protocols: every pose is one the tracks topic published.
    for kind in ["optitrack", "vrpn"] {
        let samples = &outputs[kind];
        let mut per_body: HashMap<String, Vec<(f64, Vec<f64>)>> = HashMap::new();
        let mut unmatched: Vec<String> = Vec::new();
        for s in samples {
            let name = s["name"].as_str().unwrap().to_owned();
            let id = names.iter().position(|n| *n == name).unwrap_or_else(|| {
                panic!("{kind}: a body named {name:?}, not one of the rig's {names:?}")
            }) as u32
                + 1;
            let p = f64s(&s["position"]);
            let q = f64s(&s["rotation_wxyz"]);
            let q = [q[0], q[1], q[2], q[3]];
            let found = tracks.iter().flat_map(|m| m.bodies()).any(|b| {
                b.id == id
                    && (b.method == POSE_KABSCH || b.method == POSE_RAYS)
                    && dist(&p, &b.position) < 1e-5
                    && angle_deg(q, b.quaternion) < 0.01
            });
            if !found {
                unmatched.push(format!("{name} at {p:?} {q:?}"));
            }
            per_body
                .entry(name)
                .or_default()
                .push((s["t"].as_f64().unwrap(), p));
        }
        assert!(
            unmatched.len() <= allowed(samples.len()),
            "{kind}: {} of {} poses are none the tracks topic published ({lost} messages \
             lost by the recorder): {:?}",
            unmatched.len(),
            samples.len(),
            &unmatched[..unmatched.len().min(5)]
        );
        for name in names {
            let got = per_body
                .get(name)
                .unwrap_or_else(|| panic!("{kind}: no {name}"));
            let mut distinct = got.clone();
            distinct.dedup_by(|a, b| a.1 == b.1);
            let span = got.last().unwrap().0 - got[0].0;
            let rate = distinct.len() as f64 / span.max(1e-3);
            // libmotioncapture's VRPN client polls at a fixed 100 Hz and returns nothing on
            // every other call; its NatNet client waits for each frame.
            let min_rate = if kind == "vrpn" { 20.0 } else { 30.0 };
            assert!(
                rate > min_rate,
                "{kind}: {name} updated at {rate:.1} Hz ({} samples)",
                got.len()
            );
        }
    }

    // natnet (PyPI): model definitions, and frames equal to the tracks messages.
    let nat = &outputs["natnet"];
    assert_eq!(nat[0]["server"], "Ocellus");
    assert_eq!(nat[0]["protocol"], "4.1.0.0");
    let defs = &nat[1];
    let sets: Vec<&str> = defs["marker_sets"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s[0].as_str().unwrap())
        .collect();
    assert_eq!(sets, names);
    let bodies: Vec<(String, u64)> = defs["rigid_bodies"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| (b[0].as_str().unwrap().to_owned(), b[1].as_u64().unwrap()))
        .collect();
    assert_eq!(bodies, [("body".to_owned(), 1), ("tool".to_owned(), 2)]);
    let by_index: HashMap<u64, &TracksMessage> =
        tracks.iter().map(|m| (m.frame_index, m)).collect();
    let mut compared = 0;
    let (mut labeled, mut unlabeled) = (0, 0);
    for f in &nat[2..] {
        let Some(m) = by_index.get(&f["frame"].as_u64().unwrap()) else {
            continue;
        };
        compared += 1;
        assert_eq!(f["mid_exposure"].as_u64().unwrap(), m.stamps.exposure_ns);
        assert_eq!(f["received"].as_u64().unwrap(), m.stamps.received_ns);
        assert!(f["transmit"].as_u64().unwrap() >= m.stamps.sent_ns);
        assert_eq!(f["legacy"].as_u64().unwrap(), 0);
        for b in f["bodies"].as_array().unwrap() {
            if !b[3].as_bool().unwrap() {
                continue;
            }
            let pose = m
                .bodies()
                .iter()
                .find(|p| u64::from(p.id) == b[0].as_u64().unwrap())
                .unwrap();
            assert!(dist(&f64s(&b[1]), &pose.position) < 1e-5, "{b} vs {pose:?}");
            let r = f64s(&b[2]);
            assert!(
                angle_deg([r[3], r[0], r[1], r[2]], pose.quaternion) < 0.01,
                "{b} vs {pose:?}"
            );
        }
        let measured: Vec<_> = m
            .points()
            .iter()
            .filter(|p| p.flags & POINT_COASTING == 0)
            .collect();
        let markers = f["markers"].as_array().unwrap();
        assert_eq!(markers.len(), measured.len(), "frame {}", m.frame_index);
        for (mk, p) in markers.iter().zip(&measured) {
            assert!(dist(&f64s(&mk[4]), &p.position) < 1e-5, "{mk} vs {p:?}");
            let is_unlabeled = mk[3].as_bool().unwrap();
            assert_eq!(
                is_unlabeled,
                p.flags & POINT_BODY_MEMBER == 0,
                "{mk} vs {p:?}"
            );
            if is_unlabeled {
                assert_eq!(mk[0].as_u64().unwrap(), u64::from(p.id & 0xffff));
                unlabeled += 1;
            } else {
                assert_eq!(mk[1].as_u64().unwrap(), u64::from(p.body_id));
                labeled += 1;
            }
        }
    }
    assert!(
        compared > 150,
        "only {compared} NatNet frames matched a tracks message"
    );
    assert!(
        labeled > 0 && unlabeled > 0,
        "{labeled} labeled, {unlabeled} unlabeled markers"
    );

    // The summary: both outputs, their counters and send latency; the garbage counted.
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary_path).unwrap()).unwrap();
    let outs = summary["outputs"].as_array().unwrap();
    let out = |name: &str| outs.iter().find(|o| o["name"] == name).unwrap();
    assert!(
        out("natnet")["malformed"].as_u64().unwrap() >= 4,
        "{}",
        out("natnet")
    );
    assert!(
        out("vrpn")["malformed"].as_u64().unwrap() >= 3,
        "{}",
        out("vrpn")
    );
    for name in ["natnet", "vrpn"] {
        assert!(
            out(name)["frames_sent"].as_u64().unwrap() > 200,
            "{}",
            out(name)
        );
        assert!(out(name)["error"].is_null(), "{}", out(name));
        let l = &summary["latency_us"][format!("tracks_to_{name}")];
        assert!(
            l["count"].as_u64().unwrap() > 200 && l["p99"].as_f64().unwrap() > 0.0,
            "{l}"
        );
    }
}

//! What the output tests share: a recorder of the demo's tracks topic and the comparisons
//! of a client's poses with it.

use std::process::{Child, ExitStatus};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use iceoryx2::prelude::*;
use ocellus_engine::wire::TracksMessage;

/// Every tracks message of the demo's domain, until `stop`.
pub fn record_tracks(
    prefix: String,
    stop: Arc<AtomicBool>,
    seen: Arc<AtomicUsize>,
) -> Vec<TracksMessage> {
    let config = ocellus_capture::transport::config_with_prefix(&prefix).unwrap();
    let node = ocellus_capture::transport::create_node::<ipc::Service>(&config).unwrap();
    let subscriber = ocellus_engine::fusion::stage::open_tracks_service(&node, "demo")
        .unwrap()
        .subscriber_builder()
        .create()
        .unwrap();
    let mut all = Vec::new();
    while !stop.load(Ordering::Relaxed) {
        while let Some(s) = subscriber.receive().unwrap() {
            all.push(*s.payload());
            seen.store(all.len(), Ordering::Relaxed);
        }
        std::thread::sleep(Duration::from_micros(300));
    }
    drop(subscriber);
    drop(node);
    // This node may have been the domain's last (the demo gone first): the domain's node
    // counter is then ours to remove, as the launcher does, so that nothing outlives it.
    ocellus_engine::supervisor::remove_idle_global_mgmt(&prefix);
    all
}

/// A running demo's tracks topic, recorded on a thread of the test ([`record_tracks`]).
pub struct DemoTracks {
    stop: Arc<AtomicBool>,
    seen: Arc<AtomicUsize>,
    handle: JoinHandle<Vec<TracksMessage>>,
}

impl DemoTracks {
    /// Records the tracks of the `ocellus demo` whose process id is `pid` (its iceoryx2
    /// prefix is `ocellus_demo_<pid>_`).
    pub fn record(pid: u32) -> Self {
        let prefix = format!("ocellus_demo_{pid}_");
        let stop = Arc::new(AtomicBool::new(false));
        let seen = Arc::new(AtomicUsize::new(0));
        let handle = {
            let (stop, seen) = (stop.clone(), seen.clone());
            std::thread::spawn(move || record_tracks(prefix, stop, seen))
        };
        DemoTracks { stop, seen, handle }
    }

    /// Waits until `n` messages have arrived (the demo's outputs are up by then: they
    /// start before the cameras); panics after `timeout`.
    pub fn wait_for(&self, n: usize, timeout: Duration) {
        let started = Instant::now();
        while self.seen.load(Ordering::Relaxed) < n {
            assert!(started.elapsed() < timeout, "no tracks from the demo");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    /// Stops recording; every message recorded.
    pub fn finish(self) -> Vec<TracksMessage> {
        self.stop.store(true, Ordering::Relaxed);
        self.handle.join().unwrap()
    }
}

/// `child`'s exit status, or `None` — the child killed — if it has not exited within
/// `timeout` (a client blocked on a server that never answers must not hang the test).
pub fn wait_within(child: &mut Child, timeout: Duration) -> Option<ExitStatus> {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return Some(s);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The angle between two orientations `[w, x, y, z]`, degrees: `2·atan2(|v|, |w|)` of
/// `a⁻¹·b` (well conditioned near zero, unlike `acos` of the dot product).
pub fn angle_deg(a: [f64; 4], b: [f64; 4]) -> f64 {
    let [aw, ax, ay, az] = a;
    let [bw, bx, by, bz] = b;
    let (ax, ay, az) = (-ax, -ay, -az);
    let w = aw * bw - ax * bx - ay * by - az * bz;
    let x = aw * bx + ax * bw + ay * bz - az * by;
    let y = aw * by - ax * bz + ay * bw + az * bx;
    let z = aw * bz + ax * by - ay * bx + az * bw;
    2.0 * (x * x + y * y + z * z).sqrt().atan2(w.abs()).to_degrees()
}

pub fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt()
}

pub fn f64s(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

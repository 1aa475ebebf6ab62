//! What the output tests share: a recorder of the demo's tracks topic and the comparisons
//! of a client's poses with it.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::Duration;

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
    all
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

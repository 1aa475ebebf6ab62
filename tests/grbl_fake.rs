//! `ocellus_control::grbl` against a fake Grbl 1.1 on a pseudo-terminal
//! (`tests/python/fake_grbl.py`, an independent implementation of Grbl's serial protocol
//! with a 128-byte RX buffer that loses bytes on overflow, as the real one does).
//!
//! Checked: the exact bytes of our jog lines and real-time commands, reset and unlock on
//! open, character-counting flow control (the fake's RX buffer never overflows even when
//! it processes lines slowly), status parsing (MPos/WPos/WCO/FS/F) and the positions the
//! fake reached, jog cancel, and the error paths (ALARM, error:N, timeout, non-finite
//! command refused before anything is written).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use common::grbl::FakeGrbl as Fake;

use std::time::Duration;

use nalgebra::Vector3;
use ocellus_control::actuator::Actuator;
use ocellus_control::grbl::{Grbl, GrblConfig, GrblError, GrblJog, MachineState};
use serde_json::Value;

fn lines(events: &[Value]) -> Vec<&str> {
    events.iter().filter_map(|e| e["line"].as_str()).collect()
}

fn realtime(events: &[Value]) -> Vec<u64> {
    events.iter().filter_map(|e| e["rt"].as_u64()).collect()
}

fn last(events: &[Value], key: &str) -> Value {
    events
        .iter()
        .rev()
        .find(|e| !e[key].is_null())
        .map(|e| e[key].clone())
        .unwrap_or(Value::Null)
}

fn jog(x_mm: f64, y_mm: f64, z_mm: f64, feed_mm_min: f64) -> GrblJog {
    GrblJog {
        delta_m: Vector3::new(x_mm, y_mm, z_mm) * 1e-3,
        feed_m_s: feed_mm_min / 60_000.0,
    }
}

#[test]
fn open_resets_and_unlocks_jogs_are_counted_into_the_rx_buffer_and_status_is_parsed() {
    // The fake processes one line per 15 ms, so 20 jogs (> 128 bytes) queue up and only
    // character counting keeps its RX buffer from overflowing; it reports WPos with a
    // work offset, so machine positions come from the WCO.
    let Some(fake) = Fake::start(
        "grbl_fake_stream",
        &[
            "--lock-on-reset",
            "--line-delay-ms",
            "15",
            "--wpos",
            "--wco",
            "10,20,-5",
        ],
    ) else {
        return;
    };
    let mut g = Grbl::open(&fake.pty, GrblConfig::default()).unwrap();
    assert_eq!(g.version(), Some("1.1h"));
    assert_eq!(g.alarm(), None);

    let mut want = [0.0f64; 3];
    for k in 0..20 {
        let (dx, dy, dz) = (
            0.5 + 0.1 * k as f64,
            -0.25,
            if k % 4 == 0 { 0.125 } else { 0.0 },
        );
        want[0] += dx;
        want[1] += dy;
        want[2] += dz;
        g.send(&jog(dx, dy, dz, 3000.0)).unwrap();
        assert!(g.pending_bytes() <= 128, "{}", g.pending_bytes());
    }
    assert!(g.counters().buffer_waits > 0, "{:?}", g.counters());
    let st = g.wait_idle(Duration::from_secs(20)).unwrap();
    assert_eq!(st.state, MachineState::Idle);
    let w = st.wpos_mm.unwrap();
    let m = st.mpos_mm.expect("machine position from WPos + WCO");
    for i in 0..3 {
        assert!(
            (w[i] - (want[i] - [10.0, 20.0, -5.0][i])).abs() < 1e-3,
            "{w:?} vs {want:?}"
        );
        assert!((m[i] - want[i]).abs() < 1e-3, "{m:?} vs {want:?}");
    }
    // A jog below Grbl's 1 µm resolution is not sent.
    assert!(!g.jog(&jog(0.0004, 0.0, -0.0004, 100.0)).unwrap());
    let c = *g.counters();
    assert_eq!(
        (c.jogs_sent, c.jogs_skipped, c.errors, c.alarms),
        (20, 1, 0, 0)
    );
    drop(g);

    let ev = fake.finish();
    let got = lines(&ev);
    assert_eq!(got[0], "$X\n", "unlock first: {got:?}");
    assert_eq!(got[1], "$J=G91 G21 X0.500 Y-0.250 Z0.125 F3000\n");
    assert_eq!(got[2], "$J=G91 G21 X0.600 Y-0.250 F3000\n");
    assert_eq!(got.len(), 21, "{got:?}");
    let rt = realtime(&ev);
    assert_eq!(rt[0], 0x18, "soft reset first: {rt:?}");
    assert!(rt[1..].iter().all(|&b| b == u64::from(b'?')), "{rt:?}");
    assert!(ev.iter().all(|e| e["overflow"].is_null()), "RX overflow");
    let high = last(&ev, "rx_high").as_u64().unwrap();
    assert!((100..=128).contains(&high), "RX high-water mark {high}");
}

#[test]
fn jog_cancel_stops_a_long_jog_short_of_its_target() {
    let Some(fake) = Fake::start("grbl_fake_cancel", &["--feed-only"]) else {
        return;
    };
    let mut g = Grbl::open(&fake.pty, GrblConfig::default()).unwrap();
    // 50 mm at 600 mm/min would take 5 s.
    g.jog(&jog(50.0, 0.0, 0.0, 600.0)).unwrap();
    let mut moving = false;
    for _ in 0..100 {
        std::thread::sleep(Duration::from_millis(20));
        let st = g.query_status().unwrap();
        if st.state == MachineState::Jog && st.feed_mm_min == Some(600.0) {
            moving = true;
            break;
        }
    }
    assert!(moving, "never saw the jog: {:?}", g.status());
    g.cancel_jog().unwrap();
    let st = g.wait_idle(Duration::from_secs(3)).unwrap();
    let x = st.mpos_mm.unwrap()[0];
    assert!(x > 0.0 && x < 45.0, "stopped at {x} mm");
    assert_eq!(st.spindle_rpm, None, "F: variant has no spindle field");
    drop(g);
    let ev = fake.finish();
    assert!(realtime(&ev).contains(&0x85), "no 0x85: {ev:?}");
}

#[test]
fn an_alarm_is_an_error_and_locks_out_jogs_until_unlocked() {
    let Some(fake) = Fake::start("grbl_fake_alarm", &["--alarm-after-jogs", "2"]) else {
        return;
    };
    let mut g = Grbl::open(&fake.pty, GrblConfig::default()).unwrap();
    g.jog(&jog(1.0, 0.0, 0.0, 1200.0)).unwrap();
    g.wait_idle(Duration::from_secs(5)).unwrap();
    g.jog(&jog(1.0, 0.0, 0.0, 1200.0)).unwrap();
    let e = g.wait_idle(Duration::from_secs(5)).unwrap_err();
    assert!(
        matches!(e, GrblError::Alarm { code: 1, .. }),
        "expected ALARM:1, got {e}"
    );
    let msg = e.to_string();
    assert!(
        msg.contains(&fake.pty) && msg.contains("hard limit"),
        "{msg}"
    );
    assert_eq!(g.alarm(), Some(1));
    let e = g.jog(&jog(1.0, 0.0, 0.0, 1200.0)).unwrap_err();
    assert!(matches!(e, GrblError::Locked { .. }), "{e}");
    g.unlock().unwrap();
    g.jog(&jog(-1.0, 0.0, 0.0, 1200.0)).unwrap();
    let st = g.wait_idle(Duration::from_secs(5)).unwrap();
    assert!((st.mpos_mm.unwrap()[0] - 0.0).abs() < 1e-3, "{st:?}");
    drop(g);
    let got = fake.finish();
    let got = lines(&got);
    assert_eq!(
        got,
        [
            "$J=G91 G21 X1.000 F1200\n",
            "$J=G91 G21 X1.000 F1200\n",
            "$X\n",
            "$J=G91 G21 X-1.000 F1200\n"
        ]
    );
}

#[test]
fn a_rejected_jog_names_the_line_and_the_code() {
    let Some(fake) = Fake::start("grbl_fake_rejected", &["--max-travel", "5"]) else {
        return;
    };
    let mut g = Grbl::open(&fake.pty, GrblConfig::default()).unwrap();
    g.jog(&jog(0.0, 6.0, 0.0, 500.0)).unwrap();
    let e = g.wait_idle(Duration::from_secs(5)).unwrap_err();
    let msg = e.to_string();
    assert!(
        matches!(e, GrblError::Rejected { code: 15, .. })
            && msg.contains("$J=G91 G21 Y6.000 F500")
            && msg.contains("exceeds machine travel"),
        "{msg}"
    );
    // The link is still usable.
    g.jog(&jog(0.0, 2.0, 0.0, 500.0)).unwrap();
    let st = g.wait_idle(Duration::from_secs(5)).unwrap();
    assert!((st.mpos_mm.unwrap()[1] - 2.0).abs() < 1e-3, "{st:?}");
    drop(g);
    fake.finish();
}

#[test]
fn non_finite_or_oversized_commands_are_refused_before_anything_is_written() {
    let Some(fake) = Fake::start("grbl_fake_refuse", &[]) else {
        return;
    };
    let mut g = Grbl::open(&fake.pty, GrblConfig::default()).unwrap();
    for (bad, field) in [
        (jog(f64::NAN, 0.0, 0.0, 100.0), "delta_m.x"),
        (jog(0.0, f64::INFINITY, 0.0, 100.0), "delta_m.y"),
        (jog(0.0, 0.0, 1.0, f64::NAN), "feed_m_s"),
        (jog(0.0, 0.0, 1.0, 0.0), "feed_m_s"),
        (jog(0.0, 0.0, 1.0, 1e6), "feed_m_s"),
        (jog(0.0, 0.0, 500.0, 100.0), "delta_m.z"),
    ] {
        let e = g.send(&bad).unwrap_err();
        assert!(
            matches!(&e, GrblError::BadCommand { field: f, .. } if *f == field),
            "{e}"
        );
        assert!(e.to_string().contains(&fake.pty), "{e}");
    }
    assert_eq!(g.counters().lines_sent, 0);
    drop(g);
    let ev = fake.finish();
    assert!(lines(&ev).is_empty(), "{ev:?}");
}

#[test]
fn a_silent_port_times_out_naming_what_it_waited_for() {
    let Some(fake) = Fake::start("grbl_fake_silent", &["--silent"]) else {
        return;
    };
    let cfg = GrblConfig {
        startup_timeout_ms: 300,
        ..GrblConfig::default()
    };
    let e = Grbl::open(&fake.pty, cfg).unwrap_err();
    let msg = e.to_string();
    assert!(
        matches!(e, GrblError::Timeout { after_ms: 300, .. })
            && msg.contains("welcome banner")
            && msg.contains(&fake.pty),
        "{msg}"
    );
    // Without the reset it is the status report that never comes.
    let cfg = GrblConfig {
        reset_on_open: false,
        response_timeout_ms: 200,
        ..GrblConfig::default()
    };
    let e = Grbl::open(&fake.pty, cfg).unwrap_err();
    assert!(e.to_string().contains("status report"), "{e}");
    fake.finish();
}

#[test]
fn a_missing_port_is_a_clear_open_error() {
    let e = Grbl::open("/dev/ocellus-no-such-grbl", GrblConfig::default()).unwrap_err();
    assert!(
        matches!(e, GrblError::Open { .. }) && e.to_string().contains("/dev/ocellus-no-such-grbl"),
        "{e}"
    );
}

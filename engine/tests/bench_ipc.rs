//! End-to-end run of the IPC benchmark with the receiver in a thread (the multi-process case
//! is the `bench_ipc` example and `ocellus bench ipc`). Checks the protocol and the report,
//! not speed.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use ocellus_engine::bench::ipc::{IpcBenchOptions, PeerOptions, ReceiveMode, run};

#[test]
fn thread_peer_run_reports_both_transports() {
    for receive in [ReceiveMode::Spin, ReceiveMode::Block] {
        thread_peer_run(receive);
    }
}

fn thread_peer_run(receive: ReceiveMode) {
    let mut opts = IpcBenchOptions::new(64, 48, 3);
    opts.receive = receive;
    opts.frames = 40;
    opts.warmup = 5;
    opts.rate_hz = 500.0;
    opts.throughput_frames = 30;
    let report = run(&opts).unwrap();
    for r in [report.iceoryx2, report.uds] {
        assert_eq!(r.frames + r.dropped, 40, "{r:?}");
        assert!(
            r.p50_us > 0.0 && r.p50_us <= r.p99_us && r.p99_us <= r.max_us,
            "{r:?}"
        );
        assert!(r.frames_per_s > 0.0, "{r:?}");
        // Slot → receive is never shorter than the latency (whose origin is at or after the
        // slot), and the held frames are among the measured ones.
        assert!(r.from_slot_p99_us >= r.p99_us, "{r:?}");
        assert!(r.held <= r.frames, "{r:?}");
        // Small frames at 500 Hz: neither transport holds up its sender for every frame (a
        // wrong sign in the sender's held test would mark them all).
        assert!(r.held < r.frames, "{r:?}");
    }
    // The socket blocks instead of dropping.
    assert_eq!(report.uds.dropped + report.uds.throughput_dropped, 0);

    let json: serde_json::Value = serde_json::from_str(&report.to_json()).unwrap();
    for transport in ["iceoryx2", "uds"] {
        for key in [
            "p50_us",
            "p99_us",
            "p999_us",
            "max_us",
            "frames_per_s",
            "held",
            "send_late_p99_us",
            "from_slot_p99_us",
        ] {
            assert!(
                json[transport][key].is_number(),
                "{transport}.{key} in {json}"
            );
        }
    }
}

#[test]
fn peer_options_round_trip_through_args() {
    let opts = PeerOptions {
        width: 1920,
        height: 1080,
        channels: 3,
        paced: 1100,
        warmup: 100,
        unpaced: 500,
        rig: "b1_2".into(),
        socket: "/tmp/x.sock".into(),
        receive: ReceiveMode::Block,
    };
    assert_eq!(PeerOptions::from_args(opts.to_args()).unwrap(), opts);
    assert!(PeerOptions::from_args(["--width".into()]).is_err());
}

#[test]
fn bad_channel_count_is_rejected() {
    let err = run(&IpcBenchOptions::new(64, 48, 4)).unwrap_err();
    assert!(err.to_string().contains("--channels"), "{err}");
}

//! `ocellus demo --ui` in a real browser (Debian's chromium, headless, driven by Python
//! playwright: `tests/python/ui_browser.py`), against the tracks topic read beside it.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::PathBuf;

#[test]
#[cfg_attr(
    not(python_peers),
    ignore = "needs the Python peers: pip install -r tests/python/requirements.txt"
)]
fn the_page_shows_what_the_tracks_topic_says_and_asks_no_other_host() {
    let Some(python) = common::python_peer("ui_browser", &["playwright", "iceoryx2", "toml"])
    else {
        return;
    };
    let Some(browser) = common::chromium("ui_browser") else {
        return;
    };
    // Screenshots stay in the build directory for a person to look at.
    let shots = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("ui-shots");
    let port = common::free_tcp_port().to_string();
    let out = python.run(
        "ui_browser.py",
        &[
            "--exe".as_ref(),
            env!("CARGO_BIN_EXE_ocellus").as_ref(),
            "--port".as_ref(),
            port.as_ref(),
            "--chromium".as_ref(),
            browser.as_os_str(),
            "--shots".as_ref(),
            shots.as_os_str(),
        ],
    );
    let r: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    eprintln!("{r:#}");
    assert_eq!(r["demo_exit"], 0, "{r}");
    assert!(r["subscriber_errors"].as_array().unwrap().is_empty(), "{r}");
    // Nothing of the run is left in /dev/shm.
    assert_eq!(r["shm_left"], serde_json::json!([]), "{r}");
    // The page draws the demo's rig: its four cameras, and WebGL ran.
    assert_eq!(r["rig"], "demo");
    assert_eq!(r["cameras"].as_array().unwrap().len(), 4, "{r}");
    assert_eq!(r["webgl"], true, "{r}");
    // The scene holds exactly the markers and bodies of the topic's message of the frame
    // the page shows, every time it was compared.
    assert!(r["compared"].as_u64().unwrap() >= 20, "{r}");
    assert!(r["mismatches"].as_array().unwrap().is_empty(), "{r}");
    // Every camera's pane took new frames while it was watched (≥ 3 updates within 8 s: a
    // debug build beside a software-rendering browser on two cores, the panes' thread
    // under SCHED_IDLE; the release figure, 15 a second, is in docs/UI.md), its pixels
    // changed, and it drew the frame's detections and the tracked points'
    // back-projections.
    for name in r["cameras"].as_array().unwrap() {
        let p = &r["panes"][name.as_str().unwrap()];
        let (before, after) = (&p["before"], &p["after"]);
        assert!(
            before.is_object() && after.is_object(),
            "{name}: no pane: {p}"
        );
        assert!(
            after["updates"].as_u64().unwrap() >= before["updates"].as_u64().unwrap() + 3,
            "{name}: {p}"
        );
        assert!(
            after["sequence"].as_u64().unwrap() > before["sequence"].as_u64().unwrap(),
            "{name}: {p}"
        );
        assert_ne!(
            before["checksum"], after["checksum"],
            "{name}: same pixels: {p}"
        );
        assert!(after["checksum"].is_u64(), "{name}: {p}");
        assert!(after["detections"].as_u64().unwrap() > 0, "{name}: {p}");
        assert!(after["projected"].as_u64().unwrap() > 0, "{name}: {p}");
        assert!(after["error"].is_null(), "{name}: {p}");
        assert_eq!(after["restarts"], 0, "{name}: {p}");
    }
    // Nothing but the run's own origin: every asset is embedded.
    assert!(r["foreign"].as_array().unwrap().is_empty(), "{r}");
    assert_eq!(
        r["websockets"],
        serde_json::json!([format!("ws://127.0.0.1:{port}/ws")])
    );
    // A client that never reads loses its own updates; the page goes on getting its own
    // (the demo's 100 Hz sets, at most 60 a second to a page: 3 s of it is ≥ 90 in a
    // release build; a debug one on a loaded machine fuses slower).
    assert!(r["updates_while_stuck"].as_u64().unwrap() >= 30, "{r}");
    let ui = r["summary_outputs"]
        .as_array()
        .unwrap()
        .iter()
        .find(|o| o["kind"] == "ui")
        .unwrap_or_else(|| panic!("no ui output in the summary: {r}"));
    assert!(ui["connections"].as_u64().unwrap() >= 2, "{ui}");
    assert!(
        ui["send_errors"].as_u64().unwrap() > 0,
        "the stuck client lost nothing: {ui}"
    );
    assert!(ui["error"].is_null(), "{ui}");
    // The page's latency histograms are the summary's stages, from the same stamps and
    // computed the same way (warm-up left out, back-filled): read after the run ended,
    // each bin count adds up to its histogram's, which is the summary's but for the
    // sets the UI's subscriber lost, and each median is the summary's (to 15 %: the sets
    // lost on a loaded machine are not a random sample; with the CI's build beside it
    // the UI lost 7 % and a median moved 8 %).
    let summary = &r["summary_latency"];
    let stages = r["stages"].as_array().unwrap();
    for key in [
        "exposure_to_published",
        "exposure_to_received",
        "received_to_detected",
        "received_to_triangulated",
        "received_to_tracks",
        "exposure_to_tracks",
    ] {
        let st = stages
            .iter()
            .find(|s| s["key"] == key)
            .unwrap_or_else(|| panic!("no stage {key} on the page: {r}"));
        assert!(st["count"].as_u64().unwrap() > 100, "{st}");
        assert_eq!(st["count"], st["bins"], "{st}");
        let (count, run_count) = (
            st["count"].as_f64().unwrap(),
            summary[key]["count"].as_f64().unwrap(),
        );
        // Less only by what the UI's own subscriber lost on a loaded machine (its health
        // counts them as `missed`): its buffer holds 4 sets, 40 ms at 100 Hz, and with a
        // build beside it the UI thread was starved for longer, losing 4–10 %.
        assert!(
            count <= run_count && count >= 0.8 * run_count,
            "{key}: page count {count}, summary {run_count}"
        );
        let (page, run) = (
            st["p50"].as_f64().unwrap(),
            summary[key]["p50"].as_f64().unwrap(),
        );
        assert!(
            (page - run).abs() <= (0.15 * run).max(300.0),
            "{key}: page p50 {page} µs, summary {run} µs"
        );
    }
    // The sets complete and partial since the warm-up are the summary's, but for what
    // the UI's subscriber lost.
    let (page_sets, run_sets) = (&r["page_sets"], &r["summary_sets"]);
    let seen = page_sets["complete"].as_f64().unwrap() + page_sets["partial"].as_f64().unwrap();
    let run = run_sets["frames_complete"].as_f64().unwrap()
        + run_sets["frames_partial"].as_f64().unwrap();
    assert!(
        seen <= run && seen >= 0.8 * run,
        "{page_sets} vs {run_sets}"
    );
    // Every output's send latency is on the page: the UI's own, as the summary's
    // `tracks_to_ui` (the page's is at most a second older).
    let outputs = r["page_outputs"].as_array().unwrap();
    let ui_live = outputs
        .iter()
        .find(|o| o["name"] == "ui")
        .unwrap_or_else(|| panic!("no ui output on the page: {r}"));
    assert_eq!(ui_live["kind"], "ui");
    let run_ui = &summary["tracks_to_ui"];
    let (page, run) = (
        ui_live["count"].as_f64().unwrap(),
        run_ui["count"].as_f64().unwrap(),
    );
    assert!(page <= run && page >= 0.8 * run, "{ui_live} vs {run_ui}");
    let (page, run) = (
        ui_live["p50"].as_f64().unwrap(),
        run_ui["p50"].as_f64().unwrap(),
    );
    assert!(
        (page - run).abs() <= (0.25 * run).max(30.0),
        "{ui_live} vs {run_ui}"
    );
    // A mask drawn on the first pane (5–20 % across, 5–15 % down its 640 × 480 frame) was
    // saved into the rig file, for that camera only, and the pane took it; the same edit
    // without the token or from another site is refused.
    assert_eq!(r["mask_save"]["status"], 200, "{r}");
    // The demo does not record: fusion took the masks at once.
    assert_eq!(r["mask_save"]["fusion"], "now", "{r}");
    assert_eq!(r["pane_masks"], 1, "{r}");
    let masks = &r["rig_masks"];
    let first = r["cameras"][0].as_str().unwrap();
    let rect: Vec<f64> = masks[first][0]
        .as_array()
        .unwrap_or_else(|| panic!("no mask saved: {r}"))
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    let near = |v: f64, want: f64| (v - want).abs() <= 6.0;
    assert!(
        near(rect[0], 32.0) && near(rect[1], 24.0) && near(rect[2], 128.0) && near(rect[3], 72.0),
        "{rect:?}"
    );
    assert_eq!(masks[first].as_array().unwrap().len(), 1, "{r}");
    for name in r["cameras"].as_array().unwrap().iter().skip(1) {
        assert!(masks[name.as_str().unwrap()].is_null(), "{r}");
    }
    assert_eq!(r["post_refused"]["no_token"], 401, "{r}");
    assert_eq!(r["post_refused"]["other_origin"], 403, "{r}");
    // A take from the page (`--takes DIR`): started; a second start and a mask edit are
    // refused while it records, and so is a stop without the token or from another
    // site; stopped. It is a whole session recording: `ocellus replay` reads as many
    // frame sets as the page said (its tracker starting afresh mid-run, the IDs are not
    // the live ones), and its live tracks, exported, are the topic's.
    assert_eq!(r["rec_visible"], true, "{r}");
    assert_eq!(r["rec_start"]["status"], 200, "{r}");
    assert_eq!(r["rec_start"]["recording"], "take-001", "{r}");
    assert_eq!(r["rec_again"]["status"], 409, "{r}");
    assert!(
        r["rec_again"]["error"]
            .as_str()
            .unwrap()
            .contains("take-001 is recording"),
        "{r}"
    );
    assert_eq!(r["mask_while_recording"]["status"], 409, "{r}");
    assert_eq!(r["record_refused"]["no_token"], 401, "{r}");
    assert_eq!(r["record_refused"]["other_origin"], 403, "{r}");
    assert_eq!(r["rec_stop"]["status"], 200, "{r}");
    let written = &r["rec_stop"]["written"];
    assert_eq!(written["name"], "take-001", "{r}");
    assert!(written["records"].as_u64().unwrap() >= 50, "{r}");
    assert!(written["error"].is_null(), "{r}");
    assert_eq!(r["rec_state"]["takes"][0]["records"], written["records"]);
    let shown = r["rec_text"].as_str().unwrap();
    assert!(
        shown.contains(&format!("take-001: {} frame sets", written["records"])),
        "{shown}"
    );
    assert_eq!(r["summary_takes"][0]["name"], "take-001", "{r}");
    assert_eq!(r["summary_takes"][0]["records"], written["records"], "{r}");
    assert_eq!(r["replay_exit"], 0, "{r}");
    assert_eq!(r["replay"]["sets"], written["records"], "{r}");
    assert_eq!(r["replay"]["complete"], true, "{r}");
    assert_eq!(r["export_exit"], 0, "{r}");
    assert_eq!(r["take_frames"], written["records"], "{r}");
    // The subscriber beside the page may have lost a few messages; not many.
    let on_topic = r["take_frames_on_topic"].as_u64().unwrap();
    assert!(
        on_topic * 10 >= written["records"].as_u64().unwrap() * 9,
        "{r}"
    );
    assert!(r["take_mismatches"].as_array().unwrap().is_empty(), "{r}");
    // Clicking a marker in the list describes it.
    assert!(
        r["selected"].as_str().unwrap().starts_with("marker "),
        "{r}"
    );
    // Shown within seconds of opening (the goal, 2 s, is a release figure: docs/UI.md).
    assert!(r["shown_s"].as_f64().unwrap() < 15.0, "{r}");
    for shot in ["ui-page.png", "ui-3d.png", "ui-cams.png"] {
        let len = std::fs::metadata(shots.join(shot)).unwrap().len();
        assert!(len > 10_000, "{shot}: {len} bytes");
    }
    let errors: Vec<&serde_json::Value> = r["console"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|m| m.as_str().unwrap_or("").contains("error"))
        .collect();
    assert!(errors.is_empty(), "{errors:?}");
}

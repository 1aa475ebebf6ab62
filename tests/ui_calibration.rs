//! The web UI's calibration view (`ocellus calibrate wand --live --ui`) in a real browser
//! (Debian's chromium, headless, driven by Python playwright:
//! `tests/python/ui_calibration.py`), against the command's console and the file it wrote.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::PathBuf;

use serde_json::Value;

fn u(v: &Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("not a count: {v}"))
}

#[test]
#[cfg_attr(
    not(python_peers),
    ignore = "needs the Python peers: pip install -r tests/python/requirements.txt"
)]
fn the_calibration_view_fills_in_and_ends_with_the_files_result() {
    let Some(python) = common::python_peer("ui_calibration", &["playwright", "toml"]) else {
        return;
    };
    let Some(browser) = common::chromium("ui_calibration") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let (rig, initial, _truth) = common::wand_rig::wand_rig(dir.path(), "calui");
    let out = dir.path().join("wand.toml");
    let prefix = format!("ocellus_calui_{}_", std::process::id());
    let shots = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("ui-shots");
    let port = common::free_tcp_port().to_string();
    let text = python.run(
        "ui_calibration.py",
        &[
            "--exe".as_ref(),
            env!("CARGO_BIN_EXE_ocellus").as_ref(),
            "--rig".as_ref(),
            rig.as_os_str(),
            "--initial".as_ref(),
            initial.as_os_str(),
            "--out".as_ref(),
            out.as_os_str(),
            "--prefix".as_ref(),
            prefix.as_ref(),
            "--port".as_ref(),
            port.as_ref(),
            "--chromium".as_ref(),
            browser.as_os_str(),
            "--shots".as_ref(),
            shots.as_os_str(),
        ],
    );
    let mut r: Value = serde_json::from_str(text.lines().last().unwrap()).unwrap();
    let series = r["series"].take();
    eprintln!("{r:#}");
    let f = &r["final"];
    // The result reached the page and stayed served after the run's cameras stopped; the
    // command waited for Ctrl-C, then ended cleanly, leaving nothing in /dev/shm.
    assert_eq!(f["phase"], "done", "{r}");
    assert_eq!(r["section_visible"], true, "{r}");
    assert_eq!(r["late_phase"], "done", "{r}");
    assert_eq!(r["running_before_sigint"], true, "{r}");
    assert_eq!(r["exit"], 0, "{r}");
    assert_eq!(r["shm_left"], serde_json::json!([]), "{r}");
    assert_eq!(r["foreign_requests"], serde_json::json!([]), "{r}");
    assert_eq!(r["page_errors"], serde_json::json!([]), "{r}");

    // While collecting, the samples and every camera's drawn coverage only grew, through
    // several states (published 4 times a second over 8 s).
    let series = series.as_array().unwrap();
    let collecting: Vec<&Value> = series
        .iter()
        .filter(|s| s["phase"] == "collecting" && s["samples"].is_u64())
        .collect();
    let samples: Vec<u64> = collecting.iter().map(|s| u(&s["samples"])).collect();
    assert!(samples.windows(2).all(|w| w[0] <= w[1]), "{samples:?}");
    let mut distinct = samples.clone();
    distinct.dedup();
    assert!(
        distinct.len() >= 4,
        "too few states seen growing: {samples:?}"
    );
    let cameras: Vec<&str> = f["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap())
        .collect();
    assert_eq!(cameras.len(), 4);
    for cam in &cameras {
        let drawn: Vec<u64> = collecting
            .iter()
            .filter_map(|s| s["drawn"][cam].as_u64())
            .collect();
        assert!(drawn.windows(2).all(|w| w[0] <= w[1]), "{cam}: {drawn:?}");
        assert!(
            drawn.last() > drawn.first(),
            "{cam}: coverage never grew: {drawn:?}"
        );
    }

    // The page's final counts are the console's: samples, the pair matrix (diagonal: the
    // camera alone) and the coverage of the console's 4×4 grid.
    let console = &r["console"];
    assert_eq!(f["samples"], console["samples"], "{r}");
    assert_eq!(f["frames"], console["frames"], "{r}");
    let names: Vec<&str> = console["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap())
        .collect();
    assert_eq!(names, cameras);
    for (a, row) in console["matrix"].as_array().unwrap().iter().enumerate() {
        for (b, v) in row.as_array().unwrap().iter().enumerate() {
            let page = if a == b {
                &f["per_camera"][a]
            } else {
                &f["pair_common"][a][b]
            };
            assert_eq!(page, v, "pair {a}-{b}: {r}");
        }
        let percent = (100.0 * f["coverage_fraction"][a].as_f64().unwrap()).round();
        assert_eq!(
            percent,
            console["coverage_percent"][names[a]].as_f64().unwrap(),
            "{r}"
        );
    }
    // The cells the page drew filled are the cells with detections.
    for (k, cam) in cameras.iter().enumerate() {
        let cells = f["coverage"][k]["counts"].as_array().unwrap();
        let filled = cells.iter().filter(|c| u(c) > 0).count() as u64;
        assert_eq!(u(&r["drawn"][cam]), filled, "{cam}");
    }
    // The weakest pair is the smallest entry off the diagonal, and the page names it.
    let w = &f["weakest"];
    let (a, b) = (u(&w["a"]) as usize, u(&w["b"]) as usize);
    let least = (0..4)
        .flat_map(|i| (i + 1..4).map(move |j| (i, j)))
        .map(|(i, j)| u(&f["pair_common"][i][j]))
        .min()
        .unwrap();
    assert_eq!(u(&w["samples"]), least);
    let weakest_text = r["weakest_text"].as_str().unwrap();
    assert!(
        weakest_text.contains(&format!("{}–{}", cameras[a], cameras[b])),
        "{weakest_text}"
    );

    // The result on the page is the file's `[metadata.wand]`, and the page shows it.
    let m = &r["metadata_wand"];
    let res = &f["result"];
    assert_eq!(res["samples_used"], m["samples_used"], "{r}");
    assert_eq!(res["samples_total"], m["samples_total"], "{r}");
    let shown = r["result_text"].as_str().unwrap();
    for (k, cam) in cameras.iter().enumerate() {
        let page = res["per_camera_rms_px"][k].as_f64().unwrap();
        let file = m["per_camera_rms_px"][cam].as_f64().unwrap();
        assert!((page - file).abs() < 1e-12, "{cam}: {page} vs {file}");
        assert!(page < 1.0, "{cam}: {page} px");
        assert_eq!(
            res["per_camera_observations"][k], m["per_camera_observations"][cam],
            "{cam}"
        );
        assert!(shown.contains(&format!("{page:.3}")), "{shown}");
    }
    let page_len = res["wand_length_mean"].as_f64().unwrap();
    assert!((page_len - m["wand_length_mean"].as_f64().unwrap()).abs() < 1e-12);
    assert!((page_len - 0.5).abs() < 1e-3, "{page_len}");
    assert!(shown.contains(&out.display().to_string()), "{shown}");
    for shot in r["shots"].as_array().unwrap() {
        assert!(std::path::Path::new(shot.as_str().unwrap()).exists());
    }
    assert_eq!(r["shots"].as_array().unwrap().len(), 2, "{r}");
}

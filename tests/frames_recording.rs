//! `ocellus run --record DIR --record-frames` (#4): every camera's raw frames land in
//! `DIR/frames`, their stamps are the ones the session's frame sets were fused from, a
//! capture process killed mid-run comes back writing a `.1` segment that readers chain, and
//! the calibration reader of frame directories and a replay camera take the session's frames
//! directory.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::HashMap;
use std::process::{Command, Stdio};
use std::time::Duration;

use ocellus_capture::frame_dir;
use ocellus_engine::observations::ObservationFrame;
use ocellus_engine::recorder::{RecordedSet, SessionRecording};
use rustix::process::{Pid, Signal, kill_process};

mod common;

/// The `--camera` argument of process `pid`.
fn camera_of(pid: i32) -> String {
    let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap();
    let args: Vec<String> = cmdline
        .split(|&b| b == 0)
        .map(|a| String::from_utf8_lossy(a).into_owned())
        .collect();
    let i = args.iter().position(|a| a == "--camera").unwrap();
    args[i + 1].clone()
}

#[test]
fn run_records_raw_frames_per_camera_and_chains_a_restarted_cameras_segments() {
    let dir = tempfile::tempdir().unwrap();
    let (rig, names) = ocellus_engine::demo::run::write_rig(dir.path(), 3).unwrap();
    let session = dir.path().join("session");
    let summary = dir.path().join("summary.json");
    let prefix = format!("ocellus_rawrec_{}_", std::process::id());
    let run = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .arg("run")
        .arg("--rig")
        .arg(&rig)
        .args(["--seconds", "5", "--iox-prefix", &prefix, "--record-frames"])
        .arg("--record")
        .arg(&session)
        .arg("--summary")
        .arg(&summary)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let pids = common::child_pids(run.id(), names.len());
    assert_eq!(pids.len(), names.len(), "capture processes: {pids:?}");
    // Let every camera record a while, then kill one; the supervisor restarts it.
    std::thread::sleep(Duration::from_millis(2000));
    let killed = camera_of(pids[0]);
    kill_process(Pid::from_raw(pids[0]).unwrap(), Signal::KILL).unwrap();
    let out = run.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "run failed:\n{stdout}\n{stderr}");
    eprintln!("{stdout}");
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    assert_eq!(
        s["capture_restarts"]
            .as_array()
            .unwrap()
            .iter()
            .filter_map(|v| v.as_u64())
            .sum::<u64>(),
        1,
        "{s}"
    );

    // The layout: one file per camera, and a second segment of the killed one.
    let frames = session.join("frames");
    let mut files: Vec<String> = std::fs::read_dir(&frames)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    files.sort();
    let mut expected: Vec<String> = names.iter().map(|n| format!("{n}.ocrec")).collect();
    expected.push(format!("{killed}.1.ocrec"));
    expected.sort();
    assert_eq!(files, expected);

    // session.toml says frames were recorded.
    let rec = SessionRecording::open(&session).unwrap();
    let f = rec
        .session()
        .frames
        .clone()
        .expect("session.toml has no [frames]");
    assert_eq!(
        (f.dir.as_str(), f.cameras.clone()),
        ("frames", names.clone())
    );
    let tolerance = rec.session().stage.tolerance_ns;

    // Every camera's stamps, the killed camera's two segments as one stream.
    let streams = frame_dir::open_dir(&frames).unwrap();
    assert_eq!(streams.len(), names.len());
    let mut stamps: HashMap<String, Vec<u64>> = HashMap::new();
    for st in &streams {
        let n_segments = if st.camera() == killed { 2 } else { 1 };
        assert_eq!(st.segments().len(), n_segments, "{}", st.camera());
        let v: Vec<u64> = (0..st.frames())
            .map(|i| st.read_header(i).unwrap().unwrap().exposure_mid_ns)
            .collect();
        assert!(
            v.windows(2).all(|w| w[0] < w[1]),
            "{}: stamps not increasing",
            st.camera()
        );
        if st.camera() == killed {
            // The restarted process recorded too.
            assert!(
                st.segments()[1].frames() > 50,
                "{}",
                st.segments()[1].frames()
            );
        }
        stamps.insert(st.camera().to_owned(), v);
    }

    // Each fused set's stamp is the mean of its cameras' mid-exposures: the recorded frames
    // must reproduce it exactly.
    let mut sets = 0u64;
    let mut matched = 0u64;
    let mut reader = rec.records().unwrap();
    let mut set = RecordedSet::new(names.len());
    while reader.next_set(&mut set).unwrap() {
        sets += 1;
        let mut sum = 0u128;
        let mut count = 0u128;
        let mut all_found = true;
        for (c, name) in names.iter().enumerate() {
            if set.live.cameras_present & (1 << c) == 0 {
                continue;
            }
            let v = &stamps[name];
            // The camera's frame nearest the set's stamp, within the fusion tolerance.
            let i = v.partition_point(|&t| t + tolerance < set.t_ns);
            match v.get(i) {
                Some(&t) if t.abs_diff(set.t_ns) <= tolerance => {
                    sum += u128::from(t);
                    count += 1;
                }
                _ => all_found = false,
            }
        }
        if all_found && count > 0 && (sum / count) as u64 == set.t_ns {
            matched += 1;
        }
    }
    let frame_counts: Vec<u64> = streams.iter().map(|s| s.frames()).collect();
    eprintln!(
        "{sets} sets, {matched} with exactly the recorded frames' stamps; frames {frame_counts:?}"
    );
    assert!(sets > 300, "{sets} sets");
    assert!(
        matched as f64 >= 0.9 * sets as f64,
        "{matched} of {sets} sets matched"
    );
    for (st, n) in streams.iter().zip(&frame_counts) {
        // Roughly one frame per set (the killed camera misses its restart's gap).
        let lo = if st.camera() == killed { 0.4 } else { 0.9 };
        assert!(
            (*n as f64) >= lo * sets as f64 && (*n as f64) <= 1.2 * sets as f64 + 60.0,
            "{}: {n} frames, {sets} sets",
            st.camera()
        );
    }
    let report = &s["frames"]["cameras"];
    assert_eq!(report.as_array().unwrap().len(), names.len(), "{s}");

    // The calibration commands' reader of frame directories takes it: every recorded
    // frame consumed, grouped into about as many sets as were fused, markers detected.
    let calibration = session.join("calibration.toml");
    let cams: Vec<&str> = names.iter().map(String::as_str).collect();
    let mut r =
        ocellus_engine::calibrate::recording::open_recording(&frames, &calibration, &cams).unwrap();
    let mut frame = ObservationFrame::default();
    let (mut grouped, mut with_markers) = (0u64, 0u64);
    while r.next_frame(&mut frame).unwrap() {
        grouped += 1;
        if frame.per_camera.iter().filter(|d| !d.is_empty()).count() >= 2 {
            with_markers += 1;
        }
    }
    let (done, total) = r.progress().unwrap();
    assert_eq!(done, total);
    assert_eq!(total, frame_counts.iter().sum::<u64>());
    eprintln!("calibration reader: {grouped} sets, {with_markers} with markers in ≥ 2 cameras");
    // Frames of one trigger group into one set; a camera's frames without partners (its
    // start before the others', the others' while one was down) make sets of their own.
    let most = *frame_counts.iter().max().unwrap();
    assert!(
        grouped >= most && (grouped as f64) <= 1.3 * most as f64,
        "{grouped} sets from {frame_counts:?} frames"
    );
    assert!(
        with_markers as f64 >= 0.8 * sets as f64,
        "{with_markers} sets with markers, {sets} fused"
    );

    // A rig camera replaying the frames directory plays the killed camera's two segments
    // as one camera: every recorded frame is published, then the process ends normally.
    let killed_frames = streams
        .iter()
        .find(|s| s.camera() == killed)
        .unwrap()
        .frames();
    let replay_rig = dir.path().join("replay.toml");
    let replay_prefix = format!("{prefix}replay_");
    std::fs::write(
        &replay_rig,
        format!(
            "name = \"replay\"\ncalibration = \"{}\"\n[trigger]\nrate_hz = 100.0\n\
             [[cameras]]\nname = \"{killed}\"\n[cameras.source]\nkind = \"replay\"\n\
             path = \"{}\"\nspeed = \"max\"\nstamps = \"keep\"\n",
            calibration.display(),
            frames.display()
        ),
    )
    .unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .arg("capture")
        .arg("--rig")
        .arg(&replay_rig)
        .args(["--camera", &killed, "--iox-prefix", &replay_prefix])
        .output()
        .unwrap();
    // iceoryx2 0.10 leaves the domain's node counter; nothing else of it may be left.
    ocellus_engine::supervisor::remove_idle_global_mgmt(&replay_prefix);
    assert_eq!(ocellus_engine::supervisor::shm_files(&replay_prefix), 0);
    assert_eq!(ocellus_engine::supervisor::shm_files(&prefix), 0);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(
        err.contains(&format!("{killed_frames} frames published")) && err.contains("SourceEnded"),
        "{killed_frames} frames expected:\n{err}"
    );
}

#[test]
fn record_frames_needs_record() {
    let dir = tempfile::tempdir().unwrap();
    let (rig, _) = ocellus_engine::demo::run::write_rig(dir.path(), 2).unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .arg("run")
        .arg("--rig")
        .arg(&rig)
        .args(["--seconds", "1", "--record-frames"])
        .output()
        .unwrap();
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("--record"), "{err}");
}

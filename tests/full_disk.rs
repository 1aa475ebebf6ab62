//! A full disk under a recording (#14 item 10): `demo --record DIR --record-frames` onto a
//! 3 MB filesystem. The recorders stop within the first second; tracking must go on to the
//! end, the summary must be written and say what was not recorded, what was recorded must
//! stay readable, and the exit status must be the distinct "recording incomplete" (3), not
//! 1 with no summary as before.
//!
//! The small filesystem is a tmpfs mounted in a private mount namespace (`unshare -rm`,
//! util-linux), so the test needs no root and leaves no mount behind; the run's children
//! share the namespace. Without `unshare` (or user namespaces) the test says it skipped.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::process::Command;

fn have_private_mounts() -> bool {
    Command::new("unshare")
        .args(["-rm", "sh", "-c", "mount -t tmpfs -o size=1m tmpfs /mnt"])
        .output()
        .is_ok_and(|o| o.status.success())
}

#[test]
fn a_full_disk_keeps_tracking_counts_what_was_not_written_and_exits_3() {
    if !have_private_mounts() {
        eprintln!("skipped: `unshare -rm` with a tmpfs mount is not available here");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let disk = dir.path().join("disk");
    std::fs::create_dir(&disk).unwrap();
    let summary = dir.path().join("summary.json");
    let kept = dir.path().join("kept");
    let session = disk.join("session");
    // Mount a 3 MB tmpfs on `disk`, run the demo recording onto it, copy what it recorded
    // out (the mount goes with the namespace), exit with the demo's status.
    let script = r#"
        mount -t tmpfs -o size=3m tmpfs "$1" || exit 100
        session=$2; kept=$3; shift 3
        "$@"; rc=$?
        cp -a "$session" "$kept" || exit 101
        exit $rc
    "#;
    let out = Command::new("unshare")
        .args(["-rm", "sh", "-c", script, "sh"])
        .arg(&disk)
        .arg(&session)
        .arg(&kept)
        .arg(env!("CARGO_BIN_EXE_ocellus"))
        .args(["demo", "--seconds", "4", "--cameras", "2", "--no-servo"])
        .arg("--record")
        .arg(&session)
        .arg("--record-frames")
        .arg("--summary")
        .arg(&summary)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    eprintln!("{stdout}\n{stderr}");
    assert_eq!(out.status.code(), Some(3), "exit status: {:?}", out.status);
    assert!(stderr.contains("the recording is incomplete"), "{stderr}");
    // The summary was written, with the whole run in it.
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    eprintln!("{s}");
    assert!(
        s["seconds"].as_f64().unwrap() > 3.0,
        "tracking stopped early: {s}"
    );
    let sets = s["frames_complete"].as_u64().unwrap() + s["frames_partial"].as_u64().unwrap();
    assert!(sets > 100, "{s}");
    let why = s["recording_incomplete"].as_str().unwrap();
    assert!(why.contains("No space left on device"), "{why}");
    // Both writers stopped, and said how much they did not write.
    let rec = &s["recording"];
    assert!(
        rec["error"].as_str().unwrap().contains("No space left"),
        "{rec}"
    );
    assert!(
        rec["dropped_writer_stopped"].as_u64().unwrap() > 100,
        "{rec}"
    );
    let frames = &s["frames"];
    assert_eq!(
        frames["incomplete"].as_array().unwrap().len(),
        2,
        "{frames}"
    );
    for cam in frames["cameras"].as_array().unwrap() {
        let recorded = cam["frames"].as_u64().unwrap();
        let unrecorded = cam["unrecorded"].as_u64().unwrap();
        assert!(recorded < 20 && unrecorded > 300, "{cam}");
    }
    // What was written before the disk filled stays readable: the session replays.
    let replay = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .arg("replay")
        .arg(&kept)
        .output()
        .unwrap();
    let r_out = String::from_utf8_lossy(&replay.stdout);
    let r_err = String::from_utf8_lossy(&replay.stderr);
    assert!(
        replay.status.success(),
        "replay of the kept part:\n{r_out}\n{r_err}"
    );
    let records = rec["records"].as_u64().unwrap();
    assert!(
        r_err.contains(&format!("replayed {records} frame sets")) && r_err.contains("0 differ"),
        "replay read other than the {records} recorded sets:\n{r_out}\n{r_err}"
    );
}

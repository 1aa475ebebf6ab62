//! `ocellus triangulate` end to end, as a user runs it: a calibration file and an
//! observations CSV in, a points CSV out; bad input gets an error naming the line and
//! leaves no (or the previous) output.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

use nalgebra::{Point2, Point3};
use ocellus_testkit::{Ring, Rng};
use ocellus_triangulate::calibration_file::Calibration;
use ocellus_triangulate::camera::{CameraModel, Intrinsics};

fn rig(n: usize) -> Vec<CameraModel> {
    // A pair goes 90° apart: facing cameras have antiparallel rays.
    Ring::new(2.8, 2.0, Point3::new(0.0, 0.0, 0.9))
        .phase(0.4)
        .intrinsics(
            (640, 480),
            Intrinsics::new(510.0, 505.0, 321.0, 238.0, 0.0).unwrap(),
        )
        .lens([-0.18, 0.04, 0.0007, -0.0004, -0.002])
        .pair_at_right_angle()
        .cameras(n)
}

/// Marker `m` of frame `f`: smooth, distinct trajectories inside the volume.
fn marker(f: usize, m: usize) -> Point3<f64> {
    let t = f as f64 * 0.02 + m as f64 * 1.7;
    Point3::new(
        0.5 * (t + m as f64).sin(),
        0.5 * (0.7 * t).cos() - 0.1 * m as f64,
        0.9 + 0.3 * (1.3 * t).sin(),
    )
}

fn write_calibration(dir: &Path, cams: &[CameraModel]) -> PathBuf {
    let path = dir.join("calibration.toml");
    Calibration {
        cameras: cams.to_vec(),
        metadata: Default::default(),
    }
    .save(&path)
    .unwrap();
    path
}

/// Observations of `markers` per frame with noise and one false detection per camera,
/// shuffled within each camera.
fn write_observations(
    path: &Path,
    cams: &[CameraModel],
    frames: usize,
    markers: usize,
    noise_px: f64,
    rng: &mut Rng,
) {
    let mut s = String::from("frame,camera,x,y\n");
    for f in 0..frames {
        for cam in cams {
            let mut dets: Vec<Point2<f64>> = (0..markers)
                .filter_map(|m| cam.project(&marker(f, m)).ok())
                .filter(|px| cam.in_image(*px))
                .map(|px| px + nalgebra::Vector2::new(rng.gauss(), rng.gauss()) * noise_px)
                .collect();
            dets.push(Point2::new(rng.uniform() * 639.0, rng.uniform() * 479.0));
            rng.shuffle(&mut dets);
            for d in dets {
                writeln!(s, "{f},{},{},{}", cam.name(), d.x, d.y).unwrap();
            }
        }
    }
    std::fs::write(path, s).unwrap();
}

fn ocellus(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args(args)
        .output()
        .unwrap()
}

fn run_tool(calib: &Path, obs: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
        "triangulate",
        "--calibration",
        calib.to_str().unwrap(),
        "--points",
        obs.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    ocellus(&args)
}

struct Row {
    frame: usize,
    p: Point3<f64>,
    error_px: f64,
    cameras: String,
}

fn read_points(path: &Path) -> Vec<Row> {
    let mut r = csv::Reader::from_path(path).unwrap();
    assert_eq!(
        r.headers().unwrap(),
        vec!["frame", "point", "x", "y", "z", "error_px", "cameras"]
    );
    r.records()
        .map(|rec| {
            let rec = rec.unwrap();
            let f = |k: usize| rec[k].parse::<f64>().unwrap();
            Row {
                frame: rec[0].parse().unwrap(),
                p: Point3::new(f(2), f(3), f(4)),
                error_px: f(5),
                cameras: rec[6].to_owned(),
            }
        })
        .collect()
}

#[test]
fn recovers_markers_from_noisy_cluttered_observations_on_2_3_4_cameras() {
    for n in [2usize, 3, 4] {
        let dir = tempfile::tempdir().unwrap();
        let cams = rig(n);
        let calib = write_calibration(dir.path(), &cams);
        let obs = dir.path().join("obs.csv");
        let mut rng = Rng::lcg(n as u64);
        let markers = 3;
        let frames = 40;
        write_observations(&obs, &cams, frames, markers, 0.2, &mut rng);
        for refine in [false, true] {
            let out = dir.path().join(format!("points-{refine}.csv"));
            // The tracking volume is known, as in a real lab: two false detections that
            // happen to be epipolar-consistent meet somewhere only those two cameras see,
            // and only the volume can tell that point from a marker.
            let volume = "--volume=-1,-1,0,1,1,2";
            let extra: &[&str] = if refine {
                &["--refine", volume]
            } else {
                &[volume]
            };
            let o = run_tool(&calib, &obs, &out, extra);
            assert!(
                o.status.success(),
                "{n} cameras: {}",
                String::from_utf8_lossy(&o.stderr)
            );
            let rows = read_points(&out);
            // Every true marker in every frame, matched to its nearest output.
            let mut sq = 0.0;
            let mut found = 0;
            for f in 0..frames {
                for m in 0..markers {
                    let truth = marker(f, m);
                    let best = rows
                        .iter()
                        .filter(|r| r.frame == f)
                        .map(|r| (r.p - truth).norm())
                        .fold(f64::INFINITY, f64::min);
                    if best < 0.02 {
                        sq += best * best;
                        found += 1;
                    }
                }
            }
            let total = frames * markers;
            let rms_mm = (sq / found as f64).sqrt() * 1e3;
            // Two cameras cannot tell a ghost from a marker; three and four must find all.
            let want = if n == 2 { 0.9 } else { 0.99 };
            assert!(
                found as f64 >= want * total as f64,
                "{n} cameras, refine {refine}: found {found}/{total}"
            );
            // 0.2 px at ~3.1 m with f = 510 px is 1.2 mm of lateral error per view; two
            // views at 90° give ≈ 2 mm of 3-D RMS, more views proportionally less.
            let bound_mm = 1.5 * 3f64.sqrt() * 0.2 * 3.1 / 510.0 * 1e3 * (2.0 / n as f64).sqrt();
            eprintln!(
                "{n} cameras, refine {refine}: {found}/{total} found, RMS {rms_mm:.3} mm (bound {bound_mm:.3})"
            );
            assert!(rms_mm < bound_mm, "{n} cameras: RMS {rms_mm} mm");
            if n >= 3 {
                // Nothing but markers from three views or more; two-view points are
                // taken on the evidence (a marker hidden from the other cameras is the
                // normal case), so a pair of false detections that happen to be
                // epipolar-consistent inside the volume now and then passes: under 2 %
                // of the rows here (one false detection per camera and frame; the
                // matcher's own tests and `bench fusion` hold it under 0.5 % on larger
                // samples).
                let mut ghosts = 0;
                for r in &rows {
                    let d = (0..markers)
                        .map(|m| (marker(r.frame, m) - r.p).norm())
                        .fold(f64::INFINITY, f64::min);
                    let views = r.cameras.split(';').count();
                    assert!(views >= 2);
                    assert!(r.error_px < 2.0);
                    if d >= 0.02 {
                        assert_eq!(views, 2, "{n} cameras: ghost at {:?} ({})", r.p, r.cameras);
                        ghosts += 1;
                    }
                }
                assert!(
                    ghosts * 50 <= rows.len(),
                    "{n} cameras: {ghosts} ghosts in {} rows",
                    rows.len()
                );
            }
        }
    }
}

/// `bench fusion --write-observations` hands the benchmark's scene to the offline tool
/// (to time the same work there): the files it writes are read as a user's, and the
/// markers come out of them — every frame of 8 cameras × 20 markers has its 20 points.
#[test]
fn the_fusion_benchmark_scene_is_triangulated_offline() {
    let dir = tempfile::tempdir().unwrap();
    let o = ocellus(&[
        "bench",
        "fusion",
        "--cameras",
        "8",
        "--markers",
        "20",
        "--frames",
        "30",
        "--write-observations",
        dir.path().to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let printed = String::from_utf8_lossy(&o.stdout);
    // The reference size and the one asked for, each with the command that times it.
    assert_eq!(printed.lines().count(), 2, "{printed}");
    let sub = dir.path().join("8x20");
    assert!(dir.path().join("4x10/observations.csv").is_file());
    let volume = printed
        .lines()
        .find(|l| l.contains("8x20"))
        .and_then(|l| l.split_whitespace().find(|w| w.starts_with("--volume=")))
        .unwrap()
        .to_owned();
    let out = sub.join("points.csv");
    let o = run_tool(
        &sub.join("calibration.toml"),
        &sub.join("observations.csv"),
        &out,
        &[&volume],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let rows = read_points(&out);
    let mut per_frame = [0usize; 30];
    for r in &rows {
        per_frame[r.frame] += 1;
    }
    // Markers seen by two cameras or more are all there, ghosts are rare (1.5 false
    // detections per camera and frame).
    for (f, n) in per_frame.iter().enumerate() {
        assert!((19..=21).contains(n), "frame {f}: {n} points");
    }
    assert!(rows.len() >= 30 * 20 - 3, "{} rows", rows.len());
}

#[test]
fn bad_rows_name_the_line_and_leave_no_output() {
    let dir = tempfile::tempdir().unwrap();
    let cams = rig(3);
    let calib = write_calibration(dir.path(), &cams);
    let out = dir.path().join("points.csv");
    std::fs::write(&out, "previous result\n").unwrap();
    let cases: &[(&str, &str)] = &[
        ("frame,camera,x,y\n0,cam0,1,2\n0,cam1,3,nan\n", "line 3"),
        (
            "frame,camera,x,y\n0,cam0,1,2\n0,camX,3,4\n",
            "camera `camX`",
        ),
        (
            "frame,camera,x,y\n0,cam0,1,2\n1,cam0,1,2\n0,cam1,3,4\n",
            "contiguous",
        ),
        ("frame,camera,x,y\n0,cam0,1\n", "line 2"),
        ("frame,cam,x,y\n", "header"),
        ("frame,camera,x,y\n-1,cam0,1,2\n", "frame `-1`"),
        ("", "header"),
    ];
    for (text, want) in cases {
        let obs = dir.path().join("bad.csv");
        std::fs::write(&obs, text).unwrap();
        let o = run_tool(&calib, &obs, &out, &[]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "accepted {text:?}");
        assert!(
            err.contains(want),
            "error for {text:?} lacks {want:?}: {err}"
        );
        assert!(err.contains("bad.csv") || *want == "header", "{err}");
        assert_eq!(std::fs::read_to_string(&out).unwrap(), "previous result\n");
    }
    // A volume with min and max swapped names the axis, not "volume = -1".
    let obs = dir.path().join("bad.csv");
    std::fs::write(&obs, "frame,camera,x,y\n").unwrap();
    let o = run_tool(&calib, &obs, &out, &["--volume", "1,1,1,0,0,0"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("xmin = 1 and xmax = 0") && !err.contains("= -1"),
        "{err}"
    );
    // No temporary files left behind.
    let leftovers: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .filter_map(|e| e.ok())
        .filter(|e| e.file_name().to_string_lossy().contains("partial"))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

#[test]
fn a_fifo_or_device_as_out_is_written_in_place_not_replaced() {
    // `--out /dev/null` (as root) used to replace /dev/null with a regular file: the
    // output was written to a temporary file and renamed over the target. A FIFO shows
    // the same without touching the machine's /dev/null.
    use std::os::unix::fs::FileTypeExt;
    let dir = tempfile::tempdir().unwrap();
    let cams = rig(2);
    let calib = write_calibration(dir.path(), &cams);
    let obs = dir.path().join("obs.csv");
    let mut text = String::from("frame,camera,x,y\n");
    for (i, c) in cams.iter().enumerate() {
        let p = c.project(&marker(0, 0)).unwrap();
        text.push_str(&format!("0,cam{i},{},{}\n", p.x, p.y));
    }
    std::fs::write(&obs, text).unwrap();
    let fifo = dir.path().join("points.fifo");
    assert!(
        Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    let reader = {
        let fifo = fifo.clone();
        std::thread::spawn(move || std::fs::read_to_string(fifo).unwrap())
    };
    let o = run_tool(&calib, &obs, &fifo, &[]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let got = reader.join().unwrap();
    assert!(got.starts_with("frame,"), "{got}");
    assert!(
        std::fs::symlink_metadata(&fifo)
            .unwrap()
            .file_type()
            .is_fifo(),
        "the FIFO was replaced by a regular file"
    );
}

#[test]
fn malformed_calibration_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let calib = dir.path().join("calibration.toml");
    std::fs::write(&calib, "[cam_0]\nname = \"a\"\n").unwrap();
    let obs = dir.path().join("obs.csv");
    std::fs::write(&obs, "frame,camera,x,y\n").unwrap();
    let out = dir.path().join("points.csv");
    let o = run_tool(&calib, &obs, &out, &[]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains("calibration.toml") && err.contains("cam_0"),
        "{err}"
    );
    assert!(!out.exists());
}

/// Peak resident memory of a child, sampled from /proc while it runs.
fn peak_rss_kib(mut cmd: Command) -> u64 {
    let mut child = cmd
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let status_path = format!("/proc/{}/status", child.id());
    let mut peak = 0;
    loop {
        if let Ok(s) = std::fs::read_to_string(&status_path)
            && let Some(line) = s.lines().find(|l| l.starts_with("VmHWM:"))
        {
            let kib: u64 = line
                .split_whitespace()
                .nth(1)
                .and_then(|v| v.parse().ok())
                .unwrap_or(0);
            peak = peak.max(kib);
        }
        if let Some(st) = child.try_wait().unwrap() {
            assert!(st.success());
            return peak;
        }
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
}

#[test]
fn memory_does_not_grow_with_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let cams = rig(4);
    let calib = write_calibration(dir.path(), &cams);
    // One marker seen by four cameras per frame: 1 M observations = 250 k frames.
    let write = |path: &Path, frames: usize| {
        let mut s = String::with_capacity(frames * 4 * 40);
        s.push_str("frame,camera,x,y\n");
        for f in 0..frames {
            let p = marker(f, 0);
            for cam in &cams {
                let px = cam.project(&p).unwrap();
                writeln!(s, "{f},{},{:.4},{:.4}", cam.name(), px.x, px.y).unwrap();
            }
        }
        std::fs::write(path, s).unwrap();
    };
    let small = dir.path().join("small.csv");
    let large = dir.path().join("large.csv");
    write(&small, 25_000);
    write(&large, 250_000);
    let measure = |obs: &Path| {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_ocellus"));
        cmd.args(["triangulate", "--calibration"])
            .arg(&calib)
            .arg("--points")
            .arg(obs)
            .arg("--out")
            .arg(dir.path().join("out.csv"));
        peak_rss_kib(cmd)
    };
    let small_kib = measure(&small);
    let large_kib = measure(&large);
    let rows = read_points(&dir.path().join("out.csv"));
    assert_eq!(rows.len(), 250_000);
    // The large input is ~40 MB; the process must stay within a few MB of the small run.
    assert!(
        large_kib < small_kib + 8 * 1024,
        "peak RSS {small_kib} KiB for 100 k observations, {large_kib} KiB for 1 M"
    );
}

/// Ctrl-C during a triangulation leaves neither the output nor its temporary file (the
/// default SIGINT used to end the process with `.points.csv.partial-XXXXXX` left behind),
/// and the process still ends as SIGINT ends it.
#[test]
fn sigint_mid_run_leaves_no_partial_file() {
    use std::io::Write;
    use std::os::unix::process::ExitStatusExt;
    let dir = tempfile::tempdir().unwrap();
    let cams = rig(2);
    let calib = write_calibration(dir.path(), &cams);
    let fifo = dir.path().join("obs.fifo");
    assert!(
        Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success()
    );
    let out = dir.path().join("points.csv");
    let mut child = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args(["triangulate", "--calibration"])
        .arg(&calib)
        .arg("--points")
        .arg(&fifo)
        .arg("--out")
        .arg(&out)
        .spawn()
        .unwrap();
    // The observations arrive slowly: a header and a frame, then nothing (the writer
    // stays open), as from a live tool.
    let mut w = std::fs::OpenOptions::new().write(true).open(&fifo).unwrap();
    writeln!(w, "frame,camera,x,y\n0,cam0,320,240\n0,cam1,320,240").unwrap();
    w.flush().unwrap();
    let partials = || -> Vec<String> {
        std::fs::read_dir(dir.path())
            .unwrap()
            .filter_map(|e| e.ok())
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.contains("partial"))
            .collect()
    };
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    while partials().is_empty() {
        assert!(
            std::time::Instant::now() < deadline,
            "no partial output appeared"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let status = child.wait().unwrap();
    drop(w);
    assert!(
        status.signal() == Some(2) || status.code() == Some(130),
        "{status:?}"
    );
    assert!(partials().is_empty(), "left behind: {:?}", partials());
    assert!(!out.exists());
}

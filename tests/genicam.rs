//! The GenICam source against a real GigE Vision camera protocol: Aravis's own camera
//! emulator (`arv-fake-gv-camera-0.8`, Debian's `aravis-tools`), which answers GVCP and
//! streams GVSP over UDP on loopback. Read-backs go through `arv-tool-0.8`, a separate
//! GenICam client. `cargo test --features genicam --test genicam` (CI: `.ci/run`).
#![cfg(feature = "genicam")]
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

/// One emulator answers on 127.0.0.1's GVCP port: one test at a time.
static EMULATOR: Mutex<()> = Mutex::new(());

const FAKE: &str = "arv-fake-gv-camera-0.8";
const TOOL: &str = "arv-tool-0.8";

fn have(exe: &str) -> bool {
    Command::new("sh")
        .args(["-c", &format!("command -v {exe}")])
        .output()
        .is_ok_and(|o| o.status.success())
}

/// Whether the emulator is here; in CI (`OCELLUS_REQUIRE_PYTHON_PEERS=1`, the peers'
/// switch) its absence fails the test.
fn emulator_available() -> bool {
    if have(FAKE) && have(TOOL) {
        return true;
    }
    assert!(
        std::env::var_os("OCELLUS_REQUIRE_PYTHON_PEERS").is_none(),
        "{FAKE} / {TOOL} not found: apt-get install aravis-tools aravis-tools-cli"
    );
    eprintln!("skipped: {FAKE} not found (apt-get install aravis-tools aravis-tools-cli)");
    false
}

/// The emulator to ourselves (`None`, skipped, where it is not installed).
fn emulator() -> Option<(std::sync::MutexGuard<'static, ()>, Fake)> {
    lossy_emulator(&[])
}

fn lossy_emulator(args: &[&str]) -> Option<(std::sync::MutexGuard<'static, ()>, Fake)> {
    let one = EMULATOR.lock().unwrap_or_else(|e| e.into_inner());
    emulator_available().then(|| (one, Fake::start_with(args)))
}

/// The emulator, killed when dropped.
struct Fake(Child);

impl Fake {
    fn start() -> Fake {
        Fake::start_with(&[])
    }

    /// With more options (`-r N`: N packets in a thousand lost).
    fn start_with(args: &[&str]) -> Fake {
        let child = Command::new(FAKE)
            .args(["-i", "127.0.0.1"])
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let fake = Fake(child);
        let deadline = Instant::now() + Duration::from_secs(15);
        while Instant::now() < deadline {
            if read_features(&["DeviceID"]).is_some() {
                return fake;
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        panic!("{FAKE} did not answer within 15 s");
    }
}

impl Drop for Fake {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// `arv-tool-0.8 control NAME…` on the emulator: each feature's value as it prints it.
fn read_features(names: &[&str]) -> Option<Vec<(String, String)>> {
    let out = Command::new(TOOL)
        .args(["-a", "127.0.0.1", "control"])
        .args(names)
        .output()
        .ok()?;
    let text = String::from_utf8_lossy(&out.stdout);
    let values: Vec<(String, String)> = text
        .lines()
        .filter_map(|l| {
            let (k, v) = l.split_once(" = ")?;
            let v = v.split(" min:").next().unwrap_or(v).trim();
            Some((k.trim().to_owned(), v.to_owned()))
        })
        .collect();
    (values.len() == names.len()).then_some(values)
}

/// A rig of `cameras` (TOML), rate `hz`, with the synthetic example's calibration
/// (cameras cam_a…cam_d, 640 × 480).
fn rig(dir: &Path, hz: f64, cameras: &str) -> PathBuf {
    let example = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/rigs/synthetic4");
    std::fs::copy(
        example.join("calibration.toml"),
        dir.join("calibration.toml"),
    )
    .unwrap();
    let path = dir.join("rig.toml");
    std::fs::write(
        &path,
        format!(
            "name = \"genicam-test\"\ncalibration = \"calibration.toml\"\n[trigger]\n\
             rate_hz = {hz}\n[exposure]\nexposure_us = 2000\n[scene]\nkind = \"demo\"\n\
             {cameras}"
        ),
    )
    .unwrap();
    path
}

fn ocellus() -> Command {
    Command::new(env!("CARGO_BIN_EXE_ocellus"))
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// `… exposure→publish p50 N µs p99 M µs …` of a capture report.
fn latency(report: &str) -> (f64, f64) {
    let after = |key: &str| -> f64 {
        let i = report.find(key).unwrap() + key.len();
        report[i..]
            .split_whitespace()
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    (after("exposure→publish p50 "), after(" µs p99 "))
}

const GV_CAMERA: &str = "[[cameras]]\nname = \"cam_a\"\n[cameras.source]\nkind = \"genicam\"\n\
                         device = \"127.0.0.1\"\nclock = \"realtime\"\n";

#[test]
fn streams_ten_seconds_at_the_rigs_rate_format_and_settings() {
    let Some((_one, _fake)) = emulator() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let rig = rig(
        dir.path(),
        50.0,
        &format!(
            "{GV_CAMERA}pixel_format = \"Mono8\"\nwidth = 320\nheight = 240\noffset_x = 8\n\
             offset_y = 4\nexposure_us = 1500.0\ngain_db = 3.0\n"
        ),
    );
    let started = Instant::now();
    let child = ocellus()
        .args(["capture", "--rig"])
        .arg(&rig)
        .args(["--camera", "cam_a", "--frames", "500"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // While it streams, a second GenICam client reads the camera's registers.
    std::thread::sleep(Duration::from_secs(4));
    let features = read_features(&[
        "Width",
        "Height",
        "OffsetX",
        "OffsetY",
        "PixelFormat",
        "ExposureTimeAbs",
        "GainRaw",
        "AcquisitionFrameRate",
        "TriggerMode",
    ])
    .expect("arv-tool read the camera");
    let out = child.wait_with_output().unwrap();
    let elapsed = started.elapsed().as_secs_f64();
    let report = text(&out);
    assert!(out.status.success(), "{report}");
    let want = [
        ("Width", "320"),
        ("Height", "240"),
        ("OffsetX", "8"),
        ("OffsetY", "4"),
        ("PixelFormat", "Mono8"),
        ("ExposureTimeAbs", "1500"),
        ("GainRaw", "3"),
        ("AcquisitionFrameRate", "50"),
        ("TriggerMode", "Off"),
    ];
    for ((k, v), (wk, wv)) in features.iter().zip(want) {
        assert_eq!((k.as_str(), v.as_str()), (wk, wv), "{features:?}");
    }
    assert!(
        report.contains("500 frames published, 0 skipped by the source"),
        "{report}"
    );
    assert!(
        report.contains("geometry=320x240 Gray8") || report.contains("320x240 Gray8"),
        "{report}"
    );
    assert!(
        report.contains("500 frames, 0 incomplete, 0 lost"),
        "{report}"
    );
    // 500 frames at 50 Hz: 10 s of streaming (plus start-up), not a burst and not a crawl.
    assert!(
        (9.5..16.0).contains(&elapsed),
        "500 frames in {elapsed:.1} s"
    );
    let (p50, p99) = latency(&report);
    eprintln!("camera stamp (mid-exposure) → published: p50 {p50} µs, p99 {p99} µs");
    assert!(p50 > 0.0 && p99 >= p50 && p99 < 100_000.0, "{report}");
}

/// The first `n` numbers in `report` after `key`.
fn numbers_after(report: &str, key: &str, n: usize) -> Vec<f64> {
    let i = report
        .find(key)
        .unwrap_or_else(|| panic!("{key:?} in {report}"))
        + key.len();
    report[i..]
        .split_whitespace()
        .filter_map(|w| w.parse().ok())
        .take(n)
        .collect()
}

/// `N skipped by the source` and the source's `N incomplete, M lost` of a report.
fn counts(report: &str) -> (u64, u64, u64) {
    let before = |key: &str| -> u64 {
        let i = report
            .find(key)
            .unwrap_or_else(|| panic!("{key:?} in {report}"));
        report[..i]
            .split_whitespace()
            .last()
            .unwrap()
            .parse()
            .unwrap()
    };
    (
        before(" skipped by the source"),
        before(" incomplete"),
        before(" lost,"),
    )
}

#[test]
fn frames_with_lost_packets_are_counted_and_never_published() {
    // 3 packets in a thousand lost: about one 320×240 frame in six misses a packet.
    let Some((_one, _fake)) = lossy_emulator(&["-r", "3"]) else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let rig = rig(
        dir.path(),
        50.0,
        &format!("{GV_CAMERA}width = 320\nheight = 240\noffset_x = 0\noffset_y = 0\n"),
    );
    let out = ocellus()
        .args(["capture", "--rig"])
        .arg(&rig)
        .args(["--camera", "cam_a", "--frames", "200"])
        .output()
        .unwrap();
    let report = text(&out);
    assert!(out.status.success(), "{report}");
    assert!(report.contains("200 frames published"), "{report}");
    let (skipped, incomplete, lost) = counts(&report);
    eprintln!("200 frames published, {incomplete} incomplete, {lost} lost, {skipped} skipped");
    assert!(incomplete >= 5, "{report}");
    // Each incomplete frame is a gap in what was published, and nothing else is.
    assert_eq!(skipped, incomplete, "{report}");
    assert_eq!(lost, incomplete, "{report}");
    // `packets R resent M missing`: the emulator resends nothing.
    let i = report.find(" resent ").unwrap() + " resent ".len();
    let missing: u64 = report[i..]
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(missing >= incomplete, "{report}");
}

#[test]
fn a_software_trigger_gives_one_frame_per_trigger_at_its_time() {
    let Some((_one, _fake)) = emulator() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // The emulator looks for a software trigger every 40 ms: 10 Hz leaves it room.
    let rig = rig(
        dir.path(),
        10.0,
        &format!("{GV_CAMERA}width = 640\nheight = 480\ntrigger = \"software\"\n"),
    );
    let out = ocellus()
        .args(["capture", "--rig"])
        .arg(&rig)
        .args(["--camera", "cam_a", "--frames", "40"])
        .output()
        .unwrap();
    let report = text(&out);
    assert!(out.status.success(), "{report}");
    assert!(
        report.contains("40 frames published, 0 skipped by the source"),
        "{report}"
    );
    assert!(
        report.contains("40 software triggers (0 without a frame)"),
        "{report}"
    );
    // Trigger → start of exposure on our clock: the emulator's 40 ms polling, no more.
    let nums = numbers_after(&report, "trigger → exposure min ", 3);
    let (min, mean, max) = (nums[0], nums[1], nums[2]);
    eprintln!("software trigger → exposure: min {min} mean {mean} max {max} ms");
    let late = numbers_after(&report, "fired after the grid's instant by mean ", 2);
    eprintln!(
        "software trigger fired after its instant: mean {} max {} µs",
        late[0], late[1]
    );
    // A trigger goes out on the grid, not a frame late (a sanity bound, not a benchmark).
    assert!(late[1] < 50_000.0, "{report}");
    assert!(min > -1.0, "{report}");
    assert!(mean < 30.0, "{report}");
    assert!(max < 90.0, "{report}");
}

#[test]
fn a_lost_camera_is_restarted_and_cameras_writes_a_block_run_accepts() {
    let Some((_one, fake)) = emulator() else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    // A rig with one synthetic camera; `ocellus cameras` adds the emulator as cam_a.
    let rig = rig(
        dir.path(),
        50.0,
        "[[cameras]]\nname = \"cam_b\"\n[cameras.source]\nkind = \"synthetic\"\n",
    );
    let out = ocellus()
        .args(["cameras", "--names", "cam_a", "--write-rig"])
        .arg(&rig)
        .output()
        .unwrap();
    let listing = text(&out);
    assert!(out.status.success(), "{listing}");
    assert!(listing.contains("Aravis-Fake-GV01"), "{listing}");
    assert!(listing.contains("serial GV01"), "{listing}");
    let written = std::fs::read_to_string(&rig).unwrap();
    assert!(written.contains("device = \"127.0.0.1\""), "{written}");
    assert!(written.contains("Aravis-Fake-GV01"), "{written}");
    // The emulator's region is whatever the last client left: the calibration's size.
    let written = written
        .lines()
        .map(|l| {
            if l.starts_with("width = ") {
                "width = 640\nclock = \"realtime\"".to_owned()
            } else if l.starts_with("height = ") {
                "height = 480".to_owned()
            } else if l.starts_with("offset_") {
                String::new()
            } else {
                l.to_owned()
            }
        })
        .collect::<Vec<_>>()
        .join("\n");
    std::fs::write(&rig, written).unwrap();
    let summary = dir.path().join("summary.json");
    let run = ocellus()
        .args(["run", "--rig"])
        .arg(&rig)
        .args(["--seconds", "14", "--summary"])
        .arg(&summary)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The camera vanishes for 3 s, then comes back.
    std::thread::sleep(Duration::from_secs(4));
    drop(fake);
    std::thread::sleep(Duration::from_secs(3));
    let _back = Fake::start();
    let out = run.wait_with_output().unwrap();
    let report = text(&out);
    assert!(out.status.success(), "{report}");
    assert!(
        report.contains("camera 'cam_a' disconnected: no frame from"),
        "{report}"
    );
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    let names: Vec<&str> = s["cameras"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c.as_str().unwrap())
        .collect();
    let a = names
        .iter()
        .position(|n| *n == "cam_b")
        .map_or(0, |b| 1 - b);
    let restarts = s["capture_restarts"][a].as_u64().unwrap_or(0);
    let frames = s["camera_frames"][a].as_u64().unwrap();
    eprintln!("cam_a: {frames} frames, {restarts} restarts; {report}");
    assert!(restarts >= 1, "{s}");
    // Before the loss ~4 s at 50 Hz, after it several more seconds' worth.
    assert!(frames > 350, "{s}");
}

//! Round trips, drop accounting, crash tails and bad input of session recordings.

use std::path::Path;
use std::time::Duration;

use nalgebra::Point2;
use ocellus_triangulate::calibration_file::Calibration;

use super::format::{self, message_bytes};
use super::*;
use crate::fusion::pipeline::PipelineConfig;
use crate::fusion::stage::StageConfig;
use crate::wire::{TrackedPoint, TracksMessage};

pub(super) fn calibration() -> Calibration {
    let cams = crate::sim::cameras::demo_cameras(2).unwrap();
    let c = Calibration {
        cameras: cams,
        metadata: Default::default(),
    };
    // As the live run has it: read from a file.
    Calibration::from_toml_str(&c.to_toml_string().unwrap(), "calibration.toml").unwrap()
}

pub(super) fn stage(cal: &Calibration) -> StageConfig {
    StageConfig {
        rig: "test".into(),
        cameras: cal.cameras.iter().map(|c| c.name().to_owned()).collect(),
        period_ns: 10_000_000,
        tolerance_ns: 2_000_000,
        deadline_ns: 8_000_000,
        min_cameras: 2,
        pipeline: PipelineConfig::default(),
        warmup_sets: 0,
        realtime: Default::default(),
        mask_updates: Default::default(),
    }
}

fn set(k: u64) -> (u64, Vec<Vec<Point2<f64>>>, TracksMessage) {
    let t = 1_000_000_000 + k * 10_000_000;
    let det = vec![
        (0..k % 4)
            .map(|i| Point2::new(100.0 + i as f64 / 3.0, 200.0 - k as f64 * 0.1))
            .collect(),
        vec![Point2::new(f64::MIN_POSITIVE, 1e300)],
    ];
    let mut m = TracksMessage {
        frame_index: k,
        cameras_present: 0b11,
        n_points: 1,
        ..TracksMessage::default()
    };
    m.stamps.exposure_ns = t;
    m.stamps.sent_ns = t + 1234;
    m.points[0] = TrackedPoint {
        id: 1,
        camera_mask: 0b11,
        body_id: u32::MAX,
        position: [k as f64 * 0.01, 1.0 / 3.0, -2.0],
        error_px: 0.2,
        ..TrackedPoint::default()
    };
    (t, det, m)
}

fn write(dir: &Path, n: u64) -> RecordingReport {
    let cal = calibration();
    let mut r = SessionRecorder::create(dir, &cal, &stage(&cal)).unwrap();
    for k in 0..n {
        let (t, det, m) = set(k);
        assert_eq!(r.record_set(t, &m, &det), RecordOutcome::Queued);
    }
    r.finish().unwrap()
}

fn read_all(dir: &Path) -> (Vec<RecordedSet>, Tail) {
    let rec = SessionRecording::open(dir).unwrap();
    let mut reader = rec.records().unwrap();
    let mut out = Vec::new();
    let mut s = RecordedSet::new(2);
    while reader.next_set(&mut s).unwrap() {
        out.push(s.clone());
    }
    (out, reader.tail().unwrap().clone())
}

#[test]
fn records_read_back_bit_exact() {
    let dir = tempfile::tempdir().unwrap();
    let report = write(dir.path(), 6);
    assert_eq!((report.records, report.dropped), (6, 0));
    assert_eq!(
        report.bytes,
        std::fs::metadata(dir.path().join(DETECTIONS_FILE))
            .unwrap()
            .len()
    );
    let (sets, tail) = read_all(dir.path());
    assert_eq!(
        tail,
        Tail::Clean {
            records: 6,
            dropped: 0,
            dropped_after_last: 0
        }
    );
    assert_eq!(sets.len(), 6);
    for (k, s) in sets.iter().enumerate() {
        let (t, det, m) = set(k as u64);
        assert_eq!((s.record, s.t_ns, s.dropped_before), (k as u64, t, 0));
        let bits = |d: &[Vec<Point2<f64>>]| -> Vec<(u64, u64)> {
            d.iter()
                .flatten()
                .map(|p| (p.x.to_bits(), p.y.to_bits()))
                .collect()
        };
        assert_eq!(bits(&s.detections), bits(&det));
        assert_eq!(
            s.detections.iter().map(Vec::len).collect::<Vec<_>>(),
            det.iter().map(Vec::len).collect::<Vec<_>>()
        );
        assert_eq!(message_bytes(&s.live), message_bytes(&m));
    }
    let rec = SessionRecording::open(dir.path()).unwrap();
    assert_eq!(rec.stage().cameras, stage(&calibration()).cameras);
    assert_eq!(rec.calibration(), &calibration());
    assert_eq!(rec.rate_hz(), 100.0);
    // A second recording into the same directory is refused.
    let cal = calibration();
    let e = SessionRecorder::create(dir.path(), &cal, &stage(&cal)).unwrap_err();
    assert!(e.to_string().contains(DETECTIONS_FILE), "{e}");
}

#[test]
fn drops_are_counted_and_recorded_never_lost() {
    let dir = tempfile::tempdir().unwrap();
    let cal = calibration();
    let (open_gate, gate) = crossbeam::channel::bounded(1);
    let opts = RecorderOptions {
        capacity: 3,
        gate: Some(gate),
        ..RecorderOptions::default()
    };
    let mut r = SessionRecorder::create_with(dir.path(), &cal, &stage(&cal), opts).unwrap();
    let mut outcomes = Vec::new();
    for k in 0..8 {
        let (t, det, m) = set(k);
        outcomes.push(r.record_set(t, &m, &det));
    }
    // The writer is held: three slots, then the pool is empty.
    assert_eq!(outcomes[..3], [RecordOutcome::Queued; 3]);
    assert_eq!(
        outcomes[3..],
        [RecordOutcome::Dropped(DropReason::QueueFull); 5]
    );
    // Wrong camera count and too many detections are dropped too, for their own reasons.
    let (t, _, m) = set(8);
    assert_eq!(
        r.record_set(t, &m, &[Vec::<Point2<f64>>::new()]),
        RecordOutcome::Dropped(DropReason::CameraCount)
    );
    let many = vec![vec![Point2::new(1.0, 1.0); 200], Vec::new()];
    assert_eq!(
        r.record_set(t, &m, &many),
        RecordOutcome::Dropped(DropReason::Oversized)
    );
    open_gate.send(()).unwrap();
    while r.pending() > 0 {
        std::thread::sleep(Duration::from_millis(1));
    }
    let (t, det, m) = set(9);
    assert_eq!(r.record_set(t, &m, &det), RecordOutcome::Queued);
    let (t, det, m) = set(10);
    assert_eq!(
        r.record_set(t, &m, &[det[0].clone()]),
        RecordOutcome::Dropped(DropReason::CameraCount)
    );
    let report = r.finish().unwrap();
    assert_eq!(
        (
            report.records,
            report.dropped,
            report.dropped_queue_full,
            report.dropped_camera_count,
            report.dropped_oversized
        ),
        (4, 8, 5, 2, 1)
    );
    let (sets, tail) = read_all(dir.path());
    assert_eq!(
        sets.iter()
            .map(|s| (s.live.frame_index, s.dropped_before))
            .collect::<Vec<_>>(),
        [(0, 0), (1, 0), (2, 0), (9, 7)]
    );
    assert_eq!(
        tail,
        Tail::Clean {
            records: 4,
            dropped: 8,
            dropped_after_last: 1
        }
    );
}

fn record_offsets(dir: &Path) -> Vec<u64> {
    read_all(dir).0.iter().map(|s| s.offset).collect()
}

#[test]
fn a_crash_mid_record_keeps_everything_before_it() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), 5);
    let path = dir.path().join(DETECTIONS_FILE);
    let offsets = record_offsets(dir.path());
    let full = std::fs::metadata(&path).unwrap().len();
    let end_len = (format::RECORD_PREFIX + format::END_BODY_SIZE + format::RECORD_SUFFIX) as u64;
    let f = std::fs::OpenOptions::new().write(true).open(&path).unwrap();

    // Killed between records: no end record.
    f.set_len(full - end_len).unwrap();
    let (sets, tail) = read_all(dir.path());
    assert_eq!((sets.len(), tail), (5, Tail::Unfinished { records: 5 }));

    // Killed inside record 4.
    f.set_len(offsets[4] + 30).unwrap();
    let (sets, tail) = read_all(dir.path());
    assert_eq!(sets.len(), 4);
    assert_eq!(
        tail,
        Tail::Truncated {
            records: 4,
            offset: offsets[4],
            bytes: 30
        }
    );
    // Only the 8-byte prefix, or less, of record 4.
    f.set_len(offsets[4] + 5).unwrap();
    assert!(matches!(
        read_all(dir.path()).1,
        Tail::Truncated { records: 4, .. }
    ));

    // Record 4 complete in length but torn (its last bytes never reached the disk).
    f.set_len(offsets[4]).unwrap();
    drop(f);
    let (_, _, m) = set(4);
    let mut rec = Vec::new();
    format::encode_set(&mut rec, 4, 0, 1, &[0, 0], &[], &m);
    let n = rec.len();
    rec[n - 6..].fill(0);
    let mut bytes = std::fs::read(&path).unwrap();
    bytes.extend_from_slice(&rec);
    std::fs::write(&path, &bytes).unwrap();
    let (sets, tail) = read_all(dir.path());
    assert_eq!(sets.len(), 4);
    assert!(matches!(tail, Tail::Truncated { records: 4, offset, .. } if offset == offsets[4]));

    // A zeroed tail (file extended, data lost).
    bytes.truncate(offsets[4] as usize);
    bytes.extend_from_slice(&[0u8; 700]);
    std::fs::write(&path, &bytes).unwrap();
    let (sets, tail) = read_all(dir.path());
    assert_eq!(sets.len(), 4);
    assert!(matches!(
        tail,
        Tail::Truncated {
            records: 4,
            bytes: 700,
            ..
        }
    ));
}

#[test]
fn damage_before_the_end_names_record_and_offset() {
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), 5);
    let path = dir.path().join(DETECTIONS_FILE);
    let offsets = record_offsets(dir.path());
    let mut bytes = std::fs::read(&path).unwrap();
    bytes[offsets[2] as usize + 20] ^= 0x40;
    std::fs::write(&path, &bytes).unwrap();
    let rec = SessionRecording::open(dir.path()).unwrap();
    let mut reader = rec.records().unwrap();
    let mut s = RecordedSet::new(2);
    assert!(reader.next_set(&mut s).unwrap());
    assert!(reader.next_set(&mut s).unwrap());
    let e = reader.next_set(&mut s).unwrap_err();
    let msg = e.to_string();
    assert!(
        matches!(e, SessionError::Corrupt { record: 2, offset, .. } if offset == offsets[2]),
        "{msg}"
    );
    assert!(
        msg.contains(DETECTIONS_FILE)
            && msg.contains("record 2")
            && msg.contains(&format!("byte {}", offsets[2]))
            && msg.contains("checksum"),
        "{msg}"
    );
    // Garbage instead of a record magic in the middle.
    bytes[offsets[2] as usize + 20] ^= 0x40;
    bytes[offsets[3] as usize] = b'X';
    std::fs::write(&path, &bytes).unwrap();
    let rec = SessionRecording::open(dir.path()).unwrap();
    let mut reader = rec.records().unwrap();
    let mut n = 0;
    let e = loop {
        match reader.next_set(&mut s) {
            Ok(true) => n += 1,
            Ok(false) => panic!("read to the end past a damaged record"),
            Err(e) => break e,
        }
    };
    assert_eq!(n, 3);
    assert!(e.to_string().contains("bad record magic"), "{e}");
}

#[test]
fn foreign_missing_and_mismatched_recordings_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("nope");
    let e = SessionRecording::open(&missing).unwrap_err().to_string();
    assert!(e.contains("nope") && e.contains("no such directory"), "{e}");
    let empty = dir.path().join("empty");
    std::fs::create_dir(&empty).unwrap();
    let e = SessionRecording::open(&empty).unwrap_err().to_string();
    assert!(e.contains("empty") && e.contains("no session.toml"), "{e}");

    let good = dir.path().join("good");
    write(&good, 2);
    let det = good.join(DETECTIONS_FILE);
    let original = std::fs::read(&det).unwrap();

    // Another program's file.
    std::fs::write(
        &det,
        b"\x89PNG\r\n\x1a\n and so on, long enough to hold a header..........",
    )
    .unwrap();
    let e = SessionRecording::open(&good).unwrap_err().to_string();
    assert!(
        e.contains(DETECTIONS_FILE) && e.contains("not a session recording"),
        "{e}"
    );
    std::fs::write(&det, b"OCDET").unwrap();
    let e = SessionRecording::open(&good).unwrap_err().to_string();
    assert!(e.contains("5-byte file"), "{e}");

    // A future version.
    let mut v = original.clone();
    v[8] = 2;
    std::fs::write(&det, &v).unwrap();
    let e = SessionRecording::open(&good).unwrap_err().to_string();
    assert!(
        e.contains(DETECTIONS_FILE) && e.contains("version 2") && e.contains("reads version 1"),
        "{e}"
    );

    // The header's camera count disagrees with session.toml.
    let mut c = original.clone();
    c[16] = 3;
    std::fs::write(&det, &c).unwrap();
    let e = SessionRecording::open(&good).unwrap_err().to_string();
    assert!(e.contains("3 cameras") && e.contains("lists 2"), "{e}");
    let mut c = original.clone();
    c[16] = 40;
    std::fs::write(&det, &c).unwrap();
    let e = SessionRecording::open(&good).unwrap_err().to_string();
    assert!(e.contains("cameras = 40"), "{e}");
    std::fs::write(&det, &original).unwrap();

    // session.toml lists other cameras than the calibration.
    let session = good.join(SESSION_FILE);
    let text = std::fs::read_to_string(&session).unwrap();
    let names = stage(&calibration()).cameras;
    std::fs::write(
        &session,
        text.replace(&format!("\"{}\"", names[1]), "\"elsewhere\""),
    )
    .unwrap();
    let e = SessionRecording::open(&good).unwrap_err().to_string();
    assert!(e.contains(SESSION_FILE) && e.contains("elsewhere"), "{e}");
    std::fs::write(&session, text.replace("version = 1", "version = 7")).unwrap();
    let e = SessionRecording::open(&good).unwrap_err().to_string();
    assert!(e.contains("session.toml version 7"), "{e}");
    std::fs::write(
        &session,
        text.replace("[pipeline]", "bogus = 1\n[pipeline]"),
    )
    .unwrap();
    let e = SessionRecording::open(&good).unwrap_err().to_string();
    assert!(e.contains(SESSION_FILE) && e.contains("bogus"), "{e}");
}

#[test]
fn recorder_refuses_unusable_settings() {
    let dir = tempfile::tempdir().unwrap();
    let cal = calibration();
    let mut s = stage(&cal);
    s.cameras.reverse();
    let e = SessionRecorder::create(dir.path(), &cal, &s)
        .unwrap_err()
        .to_string();
    assert!(e.contains("not the calibration's"), "{e}");
    let mut s = stage(&cal);
    s.pipeline.tracker.gate_chi2 = -1.0;
    let e = SessionRecorder::create(dir.path(), &cal, &s)
        .unwrap_err()
        .to_string();
    assert!(e.contains("gate_chi2"), "{e}");
    // Nothing was left behind by the refused attempts.
    assert!(!dir.path().join(DETECTIONS_FILE).exists());
}

#[test]
fn a_failed_replay_or_export_leaves_no_output_and_the_retry_works() {
    // A checksum error mid-file used to leave the CSV written so far (1801 of 3601 lines)
    // and the retry then failed with "File exists".
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), 5);
    let path = dir.path().join(DETECTIONS_FILE);
    let offsets = record_offsets(dir.path());
    let good = std::fs::read(&path).unwrap();
    let mut bad = good.clone();
    bad[offsets[3] as usize + 20] ^= 0x40;
    std::fs::write(&path, &bad).unwrap();
    let out_dir = tempfile::tempdir().unwrap();
    let out = out_dir.path().join("tracks.csv");
    let bodies = out_dir.path().join("bodies.csv");
    let job = commands::ReplayJob {
        recording: dir.path().to_owned(),
        out: Some(out.clone()),
        bodies: Some(bodies.clone()),
        summary: None,
        unit: export::LengthUnit::default(),
    };
    let e = commands::replay(&job).unwrap_err();
    assert!(e.to_string().contains("checksum"), "{e}");
    let rec = SessionRecording::open(dir.path()).unwrap();
    let e = export::export_csv(&rec, &out, Some(&bodies), export::LengthUnit::default());
    assert!(e.is_err());
    let left: Vec<_> = std::fs::read_dir(out_dir.path()).unwrap().collect();
    assert!(left.is_empty(), "a failed replay/export left {left:?}");
    // Repaired, the same command succeeds (no "File exists"), and the file is whole.
    std::fs::write(&path, &good).unwrap();
    let summary = commands::replay(&job).unwrap();
    let text = std::fs::read_to_string(&out).unwrap();
    assert_eq!(
        text.lines().count() as u64,
        summary.point_rows + 1,
        "{text}"
    );
    assert!(bodies.exists());
}

//! Takes: session recordings started and stopped while a run goes on — the web UI's
//! Record button (`ocellus run|demo --ui --takes DIR`, docs/UI.md "Recording").
//!
//! Each take is a whole session recording (the layout of docs/RECORDING.md, readable by
//! `ocellus replay` and `ocellus export`) in a directory of its own, `DIR/take-001`,
//! `DIR/take-002`, …: the next number whose directory does not exist yet, created
//! exclusively (an existing file, directory or link of that name is never written into).
//!
//! [`Takes`] is the control (cloned into the UI): [`Takes::start`] creates the recorder
//! on the caller's thread — its files and its record pool — and hands it to the fusion
//! thread, whose [`TakeSlot`] records every tracks message into it from the next one on;
//! [`Takes::stop`] asks for it back and finishes it (the writer's flush and sync) on the
//! caller's thread again. So the fusion thread never creates a file, allocates or waits
//! for the disk.
//!
//! A take's `session.toml` holds the masks in force when it started: the run's masks
//! edited from the UI until then, and none can change while it records
//! ([`MaskUpdates::hold`]; the UI refuses edits meanwhile). The run's end finishes the
//! take that records ([`TakeSlot::finish`]).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use crossbeam::channel::{Receiver, Sender, bounded};
use ocellus_triangulate::calibration_file::Calibration;
use serde::Serialize;

use super::{RecorderOptions, RecordingReport, SessionError, SessionRecorder};
use crate::fusion::pipeline::{FusionPipeline, MaskUpdates};
use crate::fusion::stage::StageConfig;
use crate::wire::TracksMessage;

/// Most takes of one directory: take-001 … take-999.
pub const MAX_TAKES: u32 = 999;
/// Longest wait for the fusion thread to hand a stopped take back.
const STOP_TIMEOUT: Duration = Duration::from_secs(5);
/// Takes listed in the status, newest first.
const LISTED: usize = 10;

/// Why a take could not start or stop; the message is what the page shows.
#[derive(Debug, thiserror::Error)]
pub enum TakeError {
    /// A take records already.
    #[error("{0} is recording; stop it first")]
    Recording(String),
    /// Nothing records.
    #[error("no take is recording")]
    NotRecording,
    /// No free name left.
    #[error("{}: take-001 … take-{MAX_TAKES:03} are all taken; give another --takes directory", .0.display())]
    Full(PathBuf),
    /// The take's directory or recorder could not be made.
    #[error("{}: {reason}", path.display())]
    Create {
        /// The directory.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// The recording could not be finished.
    #[error(transparent)]
    Session(#[from] SessionError),
    /// The fusion stage did not answer (it ended, or no frame set came for 5 s).
    #[error("the fusion stage did not hand {0} back (has the run ended?)")]
    NoAnswer(String),
}

/// A finished take.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TakeReport {
    /// `take-001`, …
    pub name: String,
    /// Its length from the first frame set recorded to the last, ms.
    pub duration_ms: u64,
    /// What its recorder reported (directory, frame sets written and dropped, bytes,
    /// the writer's error).
    #[serde(flatten)]
    pub recording: RecordingReport,
}

/// The take recording now.
#[derive(Debug, Clone)]
struct Active {
    name: String,
    dir: PathBuf,
}

/// What [`Takes`] and [`TakeSlot`] share.
struct Inner {
    dir: PathBuf,
    calibration: Calibration,
    stage: StageConfig,
    options: RecorderOptions,
    masks: MaskUpdates,
    to_fusion: Sender<Command>,
    back: Receiver<SessionRecorder>,
    state: Mutex<State>,
    /// The recording take's frame sets handed to its writer, and dropped.
    records: AtomicU64,
    dropped: AtomicU64,
    /// Exposure stamps of the recording take's first and newest frame set (0: none).
    first_ns: AtomicU64,
    last_ns: AtomicU64,
    /// Bumped when a take starts or ends.
    version: AtomicU64,
}

#[derive(Default)]
struct State {
    active: Option<Active>,
    done: Vec<TakeReport>,
    /// The last start or stop that failed.
    error: Option<String>,
}

/// What the fusion thread is told.
enum Command {
    Start(Box<SessionRecorder>),
    Stop,
}

/// The control of a run's takes (cloned handles share them).
#[derive(Clone)]
pub struct Takes {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for Takes {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Takes")
            .field("dir", &self.inner.dir)
            .finish_non_exhaustive()
    }
}

/// The fusion thread's side: records into the take that is on.
pub struct TakeSlot {
    inner: Arc<Inner>,
    rx: Receiver<Command>,
    back: Sender<SessionRecorder>,
    current: Option<SessionRecorder>,
    /// A start that waits for the mask changes queued before it to be in force.
    waiting: Option<Box<SessionRecorder>>,
}

impl std::fmt::Debug for TakeSlot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TakeSlot")
            .field("recording", &self.current.is_some())
            .finish_non_exhaustive()
    }
}

impl Takes {
    /// Takes into `dir` (created if missing; it must be a directory) of a run of `stage`
    /// on the rig of `calibration`, whose mask edits come through `masks`.
    pub fn new(
        dir: &Path,
        calibration: &Calibration,
        stage: &StageConfig,
        options: RecorderOptions,
        masks: MaskUpdates,
    ) -> Result<(Takes, TakeSlot), TakeError> {
        let create = |reason: String| TakeError::Create {
            path: dir.to_owned(),
            reason,
        };
        std::fs::create_dir_all(dir).map_err(|e| create(format!("cannot create: {e}")))?;
        if !std::fs::metadata(dir).is_ok_and(|m| m.is_dir()) {
            return Err(create("not a directory".into()));
        }
        let (to_fusion, rx) = bounded(4);
        let (back, from_fusion) = bounded(1);
        let inner = Arc::new(Inner {
            dir: dir.to_owned(),
            calibration: calibration.clone(),
            stage: stage.clone(),
            options,
            masks,
            to_fusion,
            back: from_fusion,
            state: Mutex::new(State::default()),
            records: AtomicU64::new(0),
            dropped: AtomicU64::new(0),
            first_ns: AtomicU64::new(0),
            last_ns: AtomicU64::new(0),
            version: AtomicU64::new(0),
        });
        let slot = TakeSlot {
            inner: inner.clone(),
            rx,
            back,
            current: None,
            waiting: None,
        };
        Ok((Takes { inner }, slot))
    }

    /// The directory the takes go into.
    pub fn dir(&self) -> &Path {
        &self.inner.dir
    }

    /// Starts the next take; its name and directory.
    pub fn start(&self) -> Result<(String, PathBuf), TakeError> {
        let inner = &self.inner;
        let mut state = inner.state.lock().map_err(|_| TakeError::NotRecording)?;
        if let Some(a) = &state.active {
            return Err(TakeError::Recording(a.name.clone()));
        }
        let result = self.create_take();
        match &result {
            Ok((name, dir)) => {
                state.active = Some(Active {
                    name: name.clone(),
                    dir: dir.clone(),
                });
                state.error = None;
                inner.version.fetch_add(1, Ordering::Release);
                tracing::info!(take = %name, dir = %dir.display(), "take started");
            }
            Err(e) => state.error = Some(e.to_string()),
        }
        result
    }

    fn create_take(&self) -> Result<(String, PathBuf), TakeError> {
        let inner = &self.inner;
        let (name, dir) = (1..=MAX_TAKES)
            .map(|n| format!("take-{n:03}"))
            .find_map(|name| {
                let dir = inner.dir.join(&name);
                // Exclusive: a name that exists in any form is skipped, never reused.
                match std::fs::create_dir(&dir) {
                    Ok(()) => Some(Ok((name, dir))),
                    Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => None,
                    Err(e) => Some(Err(TakeError::Create {
                        path: dir,
                        reason: e.to_string(),
                    })),
                }
            })
            .unwrap_or_else(|| Err(TakeError::Full(inner.dir.clone())))?;
        // From here no mask edit is accepted until the take ends; the take's settings are
        // the masks the stage will be using by the time it records.
        let changed = inner.masks.hold();
        let mut stage = inner.stage.clone();
        for m in changed {
            stage.pipeline.masks.retain(|x| x.camera != m.camera);
            if !m.rects.is_empty() {
                stage.pipeline.masks.push(m);
            }
        }
        let recorder =
            SessionRecorder::create_with(&dir, &inner.calibration, &stage, inner.options.clone())
                .map_err(|e| {
                inner.masks.release();
                let _ = std::fs::remove_dir_all(&dir);
                TakeError::Create {
                    path: dir.clone(),
                    reason: e.to_string(),
                }
            })?;
        for a in [
            &inner.records,
            &inner.dropped,
            &inner.first_ns,
            &inner.last_ns,
        ] {
            a.store(0, Ordering::Relaxed);
        }
        if inner
            .to_fusion
            .try_send(Command::Start(Box::new(recorder)))
            .is_err()
        {
            inner.masks.release();
            return Err(TakeError::NoAnswer(name));
        }
        Ok((name, dir))
    }

    /// Stops the take that records, finishes its recording and reports it.
    pub fn stop(&self) -> Result<TakeReport, TakeError> {
        let inner = &self.inner;
        let mut state = inner.state.lock().map_err(|_| TakeError::NotRecording)?;
        let Some(active) = state.active.clone() else {
            return Err(TakeError::NotRecording);
        };
        let result: Result<TakeReport, TakeError> = (|| {
            inner
                .to_fusion
                .try_send(Command::Stop)
                .map_err(|_| TakeError::NoAnswer(active.name.clone()))?;
            let recorder = inner
                .back
                .recv_timeout(STOP_TIMEOUT)
                .map_err(|_| TakeError::NoAnswer(active.name.clone()))?;
            Ok(self.report(&active.name, recorder.finish()?))
        })();
        match &result {
            Ok(report) => {
                state.active = None;
                state.error = None;
                state.done.push(report.clone());
                inner.masks.release();
                inner.version.fetch_add(1, Ordering::Release);
                tracing::info!(take = %report.name, records = report.recording.records,
                    dropped = report.recording.dropped, "take written");
            }
            Err(e) => state.error = Some(e.to_string()),
        }
        result
    }

    fn report(&self, name: &str, recording: RecordingReport) -> TakeReport {
        let (a, b) = (
            self.inner.first_ns.load(Ordering::Relaxed),
            self.inner.last_ns.load(Ordering::Relaxed),
        );
        TakeReport {
            name: name.to_owned(),
            duration_ms: b.saturating_sub(a) / 1_000_000,
            recording,
        }
    }

    /// Whether a take records (no copy of its name: the UI asks on every update).
    pub fn is_recording(&self) -> bool {
        self.inner.state.lock().is_ok_and(|s| s.active.is_some())
    }

    /// The take that records, by name.
    pub fn recording(&self) -> Option<String> {
        self.inner
            .state
            .lock()
            .ok()
            .and_then(|s| s.active.as_ref().map(|a| a.name.clone()))
    }

    /// Every take finished in this run, oldest first.
    pub fn reports(&self) -> Vec<TakeReport> {
        self.inner
            .state
            .lock()
            .map(|s| s.done.clone())
            .unwrap_or_default()
    }

    /// Changes when a take starts or ends.
    pub fn version(&self) -> u64 {
        self.inner.version.load(Ordering::Acquire)
    }

    /// The page's view (`{"type": "recording", …}`, docs/UI.md).
    pub fn status_json(&self) -> String {
        let inner = &self.inner;
        let Ok(state) = inner.state.lock() else {
            return String::new();
        };
        let active = state.active.as_ref().map(|a| {
            let (first, last) = (
                inner.first_ns.load(Ordering::Relaxed),
                inner.last_ns.load(Ordering::Relaxed),
            );
            serde_json::json!({
                "name": a.name,
                "dir": a.dir.display().to_string(),
                "records": inner.records.load(Ordering::Relaxed),
                "dropped": inner.dropped.load(Ordering::Relaxed),
                "duration_ms": last.saturating_sub(first) / 1_000_000,
            })
        });
        let done: Vec<&TakeReport> = state.done.iter().rev().take(LISTED).collect();
        serde_json::json!({
            "type": "recording",
            "dir": inner.dir.display().to_string(),
            "active": active,
            "takes": done,
            "count": state.done.len(),
            "error": state.error,
        })
        .to_string()
    }
}

impl TakeSlot {
    /// Every published tracks message (on the fusion thread): the commands, then the
    /// take that records takes the message. Never blocks, never allocates.
    pub fn on_tracks(&mut self, msg: &TracksMessage, pipeline: &FusionPipeline) {
        self.on_set(msg, pipeline.detections());
    }

    /// [`TakeSlot::on_tracks`] with the set's detections (one list per camera, raw
    /// pixels).
    pub fn on_set<D: AsRef<[nalgebra::Point2<f64>]>>(
        &mut self,
        msg: &TracksMessage,
        detections: &[D],
    ) {
        self.commands();
        if let Some(r) = self.current.as_mut() {
            let inner = &self.inner;
            match r.record_set(msg.stamps.exposure_ns, msg, detections) {
                super::RecordOutcome::Queued => inner.records.fetch_add(1, Ordering::Relaxed),
                super::RecordOutcome::Dropped(_) => inner.dropped.fetch_add(1, Ordering::Relaxed),
            };
            let t = msg.stamps.exposure_ns;
            if inner.first_ns.load(Ordering::Relaxed) == 0 {
                inner.first_ns.store(t, Ordering::Relaxed);
            }
            inner.last_ns.store(t, Ordering::Relaxed);
        }
    }

    /// Takes the commands (also called without a message, about once a second, so that
    /// a stop is answered while no frame set comes).
    pub fn commands(&mut self) {
        // A start waits until the mask edits accepted before it are in force.
        if self.waiting.is_some() && !self.inner.masks.has_pending() {
            self.current = self.waiting.take().map(|b| *b);
        }
        while let Ok(cmd) = self.rx.try_recv() {
            match cmd {
                Command::Start(r) if self.inner.masks.has_pending() => self.waiting = Some(r),
                Command::Start(r) => self.current = Some(*r),
                Command::Stop => {
                    if let Some(r) = self.current.take().or(self.waiting.take().map(|b| *b)) {
                        // The channel holds one: the control waits for it.
                        let _ = self.back.try_send(r);
                    }
                }
            }
        }
    }

    /// The run ends: the take that records is finished here and listed (a start or stop
    /// still queued is carried out first).
    pub fn finish(mut self) -> Option<TakeReport> {
        self.commands();
        let recorder = self.current.take().or(self.waiting.take().map(|b| *b))?;
        let takes = Takes {
            inner: self.inner.clone(),
        };
        let mut state = self.inner.state.lock().ok()?;
        let name = state.active.take()?.name;
        let report = match recorder.finish() {
            Ok(r) => takes.report(&name, r),
            Err(e) => {
                state.error = Some(e.to_string());
                return None;
            }
        };
        state.done.push(report.clone());
        self.inner.masks.release();
        self.inner.version.fetch_add(1, Ordering::Release);
        tracing::info!(take = %report.name, records = report.recording.records,
            "take written at the run's end");
        Some(report)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fusion::pipeline::CameraMask;
    use crate::recorder::{RecordedSet, SessionRecording};
    use ocellus_capture::detect::Rect;
    use std::sync::atomic::AtomicBool;

    use crate::recorder::tests::{calibration, stage};

    /// The fusion thread: a set every 2 ms, the mask changes taken before each as the
    /// stage takes them, until `stop`.
    fn fusion(
        mut slot: TakeSlot,
        masks: MaskUpdates,
        stop: Arc<AtomicBool>,
    ) -> std::thread::JoinHandle<TakeSlot> {
        std::thread::spawn(move || {
            let mut k = 0u64;
            let dets = vec![vec![nalgebra::Point2::new(10.0, 20.0)], Vec::new()];
            while !stop.load(Ordering::Relaxed) {
                let _ = masks.take();
                let mut m = TracksMessage {
                    frame_index: k,
                    cameras_present: 0b11,
                    ..TracksMessage::default()
                };
                m.stamps.exposure_ns = 1_000_000_000 + k * 10_000_000;
                slot.on_set(&m, &dets);
                k += 1;
                std::thread::sleep(Duration::from_millis(2));
            }
            slot
        })
    }

    fn records(dir: &Path) -> (u64, SessionRecording) {
        let rec = SessionRecording::open(dir).unwrap();
        let mut reader = rec.records().unwrap();
        let mut set = RecordedSet::new(2);
        let mut n = 0;
        while reader.next_set(&mut set).unwrap() {
            n += 1;
        }
        (n, rec)
    }

    #[test]
    fn takes_start_stop_number_themselves_and_hold_the_masks_in_force() {
        let dir = tempfile::tempdir().unwrap();
        let cal = calibration();
        let masks = MaskUpdates::default();
        let (takes, slot) = Takes::new(
            dir.path(),
            &cal,
            &stage(&cal),
            RecorderOptions::default(),
            masks.clone(),
        )
        .unwrap();
        // A mask edited before the take is in its settings.
        let rect = Rect {
            x0: 1,
            y0: 2,
            x1: 30,
            y1: 40,
        };
        assert!(masks.push(CameraMask {
            camera: cal.cameras[0].name().to_owned(),
            rects: vec![rect],
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let worker = fusion(slot, masks.clone(), stop.clone());
        // take-002 exists (a file): it is skipped, never written into.
        std::fs::write(dir.path().join("take-002"), b"not a take").unwrap();

        assert!(matches!(takes.stop(), Err(TakeError::NotRecording)));
        let (name, path) = takes.start().unwrap();
        assert_eq!(name, "take-001");
        assert!(matches!(takes.start(), Err(TakeError::Recording(n)) if n == "take-001"));
        // No mask edit while it records.
        assert!(masks.is_held());
        assert!(!masks.push(CameraMask {
            camera: cal.cameras[1].name().to_owned(),
            rects: vec![rect],
        }));
        std::thread::sleep(Duration::from_millis(100));
        let status: serde_json::Value = serde_json::from_str(&takes.status_json()).unwrap();
        assert_eq!(status["active"]["name"], "take-001");
        let first = takes.stop().unwrap();
        assert!(!masks.is_held());
        assert!(first.recording.records > 10, "{first:?}");
        assert_eq!(first.recording.dropped, 0);
        let (n, rec) = records(&path);
        assert_eq!(n, first.recording.records);
        let in_force = &rec.stage().pipeline.masks;
        assert_eq!(in_force.len(), 1, "{in_force:?}");
        assert_eq!(in_force[0].rects, vec![rect]);

        let (name, _) = takes.start().unwrap();
        assert_eq!(name, "take-003");
        assert_eq!(
            std::fs::read(dir.path().join("take-002")).unwrap(),
            b"not a take"
        );
        std::thread::sleep(Duration::from_millis(50));
        // The run ends while it records: the slot finishes it.
        stop.store(true, Ordering::Relaxed);
        let slot = worker.join().unwrap();
        let last = slot.finish().unwrap();
        assert_eq!(last.name, "take-003");
        let (n, _) = records(&dir.path().join("take-003"));
        assert_eq!(n, last.recording.records);
        let all = takes.reports();
        assert_eq!(
            all.iter().map(|t| t.name.as_str()).collect::<Vec<_>>(),
            ["take-001", "take-003"]
        );
        assert!(takes.recording().is_none());
        assert!(!masks.is_held());
    }

    #[test]
    fn a_takes_directory_that_is_a_file_is_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("takes");
        std::fs::write(&file, b"x").unwrap();
        let cal = calibration();
        let e = Takes::new(
            &file,
            &cal,
            &stage(&cal),
            RecorderOptions::default(),
            MaskUpdates::default(),
        )
        .unwrap_err();
        assert!(e.to_string().contains(&file.display().to_string()), "{e}");
    }
}

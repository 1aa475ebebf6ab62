//! Live calibration input: the rig's capture processes are started here (one per camera,
//! as `ocellus run` does), the fusion stage assembles their frames into frame sets by
//! exposure stamp and detects markers in every camera, and each set's raw detections
//! become one frame of a [`DetectionRecording`]. Collection ends after `--seconds` (from
//! the first frame set) or when the user presses Ctrl-C; the calibration then runs on
//! what was collected.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;

use ocellus_clock::monotonic_ns;

use super::recording::{DetectionRecording, RecordingError};
use crate::fusion::pipeline::FusionPipeline;
use crate::fusion::stage::Status;
use crate::launch::{Hooks, Launch, LaunchSpec};
use crate::observations::ObservationFrame;
use crate::rig::Rig;
use crate::wire::TracksMessage;

/// Frame sets buffered between the fusion thread and the calibration (~10 s at 100 Hz);
/// more are dropped and counted, never blocking the stage.
const QUEUE: usize = 1024;
/// Longest wait for the first frame set before giving up.
const FIRST_SET_TIMEOUT_NS: u64 = 10_000_000_000;

/// How to collect live.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// The rig file (cameras, trigger, detection; its calibration is only used to start
    /// the fusion stage, the detections are raw pixels).
    pub rig: PathBuf,
    /// Collection time from the first frame set, seconds.
    pub seconds: f64,
    /// iceoryx2 prefix override (default: the rig's).
    pub iox_prefix: Option<String>,
    /// The `ocellus` executable that runs the capture processes.
    pub exe: PathBuf,
    /// Serve the web UI's calibration view (`--ui`), fed with the collection's state.
    pub ui: Option<LiveUi>,
}

/// The web UI of a live calibration (docs/UI.md, "Calibration view").
#[derive(Debug, Clone)]
pub struct LiveUi {
    /// Where it listens.
    pub settings: crate::rig::outputs::UiSettings,
    /// What it shows; the page stays served until the last clone is dropped.
    pub feed: crate::outputs::ui::CalibrationFeed,
}

/// Detections collected live from a rig's capture processes.
pub struct LiveRecording {
    rig: PathBuf,
    rx: Receiver<ObservationFrame>,
    worker: Option<JoinHandle<Result<(), RecordingError>>>,
    stop: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    started_ns: Arc<AtomicU64>,
    seconds_ns: u64,
}

impl LiveRecording {
    /// Starts the rig's capture processes and the fusion stage; frames arrive through
    /// [`DetectionRecording::next_frame`] with cameras in the order of `cameras` (the
    /// calibration's), each of which the rig must have.
    pub fn start(opts: &LiveOptions, cameras: &[&str]) -> Result<Self, RecordingError> {
        let live_err = |reason: String| RecordingError::Live {
            rig: opts.rig.clone(),
            reason,
        };
        if !(opts.seconds.is_finite() && opts.seconds > 0.0) {
            return Err(live_err(format!(
                "--seconds {} must be a positive number",
                opts.seconds
            )));
        }
        let rig = Rig::load(&opts.rig).map_err(|e| live_err(e.to_string()))?;
        let names: Vec<String> = rig.camera_names().map(str::to_owned).collect();
        let mut to_calibration = vec![None; names.len()];
        for (k, c) in cameras.iter().enumerate() {
            match names.iter().position(|n| n == c) {
                Some(i) => to_calibration[i] = Some(k),
                None => {
                    return Err(live_err(format!(
                        "camera `{c}` of the calibration is not in the rig (its cameras: {}); \
                         calibrate the rig's cameras or add the camera to the rig",
                        names.join(", ")
                    )));
                }
            }
        }
        let mut launch = Launch::start(
            rig,
            &LaunchSpec {
                iox_prefix: opts.iox_prefix.clone(),
                outputs: false,
                extra_outputs: opts
                    .ui
                    .iter()
                    .map(|u| crate::rig::outputs::OutputSettings::Ui(u.settings.clone()))
                    .collect(),
                calibration: opts.ui.as_ref().map(|u| u.feed.clone()),
                ..LaunchSpec::of_exe(opts.exe.clone())
            },
        )
        .map_err(|e| live_err(e.to_string()))?;
        let (tx, rx) = sync_channel(QUEUE);
        let stop = Arc::new(AtomicBool::new(false));
        let dropped = Arc::new(AtomicU64::new(0));
        let started_ns = Arc::new(AtomicU64::new(0));
        let seconds_ns = (opts.seconds * 1e9) as u64;
        let mut hooks = Collector {
            tx,
            to_calibration,
            n: cameras.len(),
            frame_no: 0,
            launched_ns: monotonic_ns(),
            seconds_ns,
            stop: stop.clone(),
            dropped: dropped.clone(),
            started_ns: started_ns.clone(),
        };
        let rig_path = opts.rig.clone();
        let worker = std::thread::Builder::new()
            .name("calibrate-live".into())
            .spawn(move || {
                let result = launch.run_fusion(&mut hooks);
                let (report, _) = launch.finish();
                let live = |reason: String| RecordingError::Live {
                    rig: rig_path.clone(),
                    reason,
                };
                if let Some(e) = report.failure {
                    return Err(live(e.to_string()));
                }
                result.map(|_| ()).map_err(|e| live(e.to_string()))
            })
            .map_err(|e| live_err(format!("cannot start the collection thread: {e}")))?;
        Ok(LiveRecording {
            rig: opts.rig.clone(),
            rx,
            worker: Some(worker),
            stop,
            dropped,
            started_ns,
            seconds_ns,
        })
    }

    /// Frame sets dropped because the calibration fell behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    fn join(&mut self) -> Result<(), RecordingError> {
        match self.worker.take().map(JoinHandle::join) {
            None => Ok(()),
            Some(Ok(r)) => r,
            Some(Err(_)) => Err(RecordingError::Live {
                rig: self.rig.clone(),
                reason: "the collection thread panicked".into(),
            }),
        }
    }
}

/// The fusion stage's side of a live collection: each frame set's raw detections, in the
/// calibration's camera order, go to the calibration through a bounded queue.
struct Collector {
    tx: SyncSender<ObservationFrame>,
    /// Rig camera index → calibration camera index.
    to_calibration: Vec<Option<usize>>,
    n: usize,
    frame_no: u64,
    launched_ns: u64,
    seconds_ns: u64,
    stop: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
    started_ns: Arc<AtomicU64>,
}

impl Hooks for Collector {
    fn should_stop(&mut self, now: u64) -> bool {
        if self.stop.load(Ordering::Relaxed) {
            return true;
        }
        match self.started_ns.load(Ordering::Relaxed) {
            0 => now >= self.launched_ns + FIRST_SET_TIMEOUT_NS,
            t0 => now >= t0 + self.seconds_ns,
        }
    }

    fn on_tracks(&mut self, msg: &TracksMessage, pipeline: &FusionPipeline) {
        if self.frame_no == 0 {
            self.started_ns.store(monotonic_ns(), Ordering::Relaxed);
        }
        let mut frame = ObservationFrame::new(self.n);
        frame.frame = self.frame_no;
        self.frame_no += 1;
        for (i, dets) in pipeline.detections().iter().enumerate() {
            let present = msg.cameras_present & (1 << i) != 0;
            if let (true, Some(Some(k))) = (present, self.to_calibration.get(i)) {
                frame.per_camera[*k].extend_from_slice(dets);
            }
        }
        match self.tx.try_send(frame) {
            Ok(()) | Err(TrySendError::Disconnected(_)) => {}
            Err(TrySendError::Full(_)) => {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    fn on_status(&mut self, status: &Status) {
        tracing::debug!(%status, "calibration collection");
    }
}

impl DetectionRecording for LiveRecording {
    fn source(&self) -> &Path {
        &self.rig
    }

    fn next_frame(&mut self, frame: &mut ObservationFrame) -> Result<bool, RecordingError> {
        match self.rx.recv() {
            Ok(f) => {
                *frame = f;
                Ok(true)
            }
            Err(_) => {
                self.join()?;
                let dropped = self.dropped();
                if dropped > 0 {
                    tracing::warn!(dropped, "frame sets dropped while collecting");
                }
                Ok(false)
            }
        }
    }

    fn dropped(&self) -> u64 {
        LiveRecording::dropped(self)
    }

    fn progress(&self) -> Option<(u64, u64)> {
        let t0 = self.started_ns.load(Ordering::Relaxed);
        let total_ms = self.seconds_ns / 1_000_000;
        if t0 == 0 {
            return Some((0, total_ms));
        }
        Some((
            (monotonic_ns().saturating_sub(t0) / 1_000_000).min(total_ms),
            total_ms,
        ))
    }
}

impl Drop for LiveRecording {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // Drain so the stage never waits on a full queue, then wait for the shutdown of
        // the capture processes (the supervisor leaves nothing running).
        while self.rx.try_recv().is_ok() {}
        let _ = self.join();
    }
}

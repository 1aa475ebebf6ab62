//! Live calibration input: the rig's capture processes are started here (one per camera,
//! as `ocellus run` does), the fusion stage assembles their frames into frame sets by
//! exposure stamp and detects markers in every camera, and each set's raw detections
//! become one frame of a [`DetectionRecording`]. Collection ends after `--seconds` (from
//! the first frame set) or when the user presses Ctrl-C; the calibration then runs on
//! what was collected.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, TrySendError, sync_channel};
use std::thread::JoinHandle;

use ocellus_capture::clock::monotonic_ns;

use super::recording::{DetectionRecording, RecordingError};
use crate::capture_process::rig_config;
use crate::fusion::stage::{self, StageConfig};
use crate::observations::ObservationFrame;
use crate::rig::Rig;
use crate::supervisor::Supervisor;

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
        let config =
            rig_config(&rig, opts.iox_prefix.as_deref()).map_err(|e| live_err(e.to_string()))?;
        let prefix = config.global.prefix.to_string();
        let stage_cfg = StageConfig::for_rig(&rig, 0);
        let mut supervisor =
            Supervisor::start(&opts.exe, &opts.rig, opts.iox_prefix.as_deref(), &names)
                .map_err(|e| live_err(e.to_string()))?;
        let (tx, rx) = sync_channel(QUEUE);
        let stop = Arc::new(AtomicBool::new(false));
        let dropped = Arc::new(AtomicU64::new(0));
        let started_ns = Arc::new(AtomicU64::new(0));
        let seconds_ns = (opts.seconds * 1e9) as u64;
        let n = cameras.len();
        let rig_path = opts.rig.clone();
        let (stop_w, dropped_w, started_w) = (stop.clone(), dropped.clone(), started_ns.clone());
        let worker = std::thread::Builder::new()
            .name("calibrate-live".into())
            .spawn(move || {
                let launched = monotonic_ns();
                let mut frame_no = 0u64;
                let mut restart_error = None;
                let result = stage::run(
                    &config,
                    &stage_cfg,
                    rig.calibration().cameras.as_slice(),
                    |now: u64| {
                        if stop_w.load(Ordering::Relaxed) {
                            return true;
                        }
                        match started_w.load(Ordering::Relaxed) {
                            0 => now >= launched + FIRST_SET_TIMEOUT_NS,
                            t0 => now >= t0 + seconds_ns,
                        }
                    },
                    |msg, pipeline| {
                        if frame_no == 0 {
                            started_w.store(monotonic_ns(), Ordering::Relaxed);
                        }
                        let mut frame = ObservationFrame::new(n);
                        frame.frame = frame_no;
                        frame_no += 1;
                        for (i, dets) in pipeline.detections().iter().enumerate() {
                            let present = msg.cameras_present & (1 << i) != 0;
                            if let (true, Some(Some(k))) = (present, to_calibration.get(i)) {
                                frame.per_camera[*k].extend_from_slice(dets);
                            }
                        }
                        match tx.try_send(frame) {
                            Ok(()) | Err(TrySendError::Disconnected(_)) => {}
                            Err(TrySendError::Full(_)) => {
                                dropped_w.fetch_add(1, Ordering::Relaxed);
                            }
                        }
                    },
                    |status| {
                        tracing::debug!(%status, "calibration collection");
                        if let Err(e) = supervisor.restart_dead() {
                            restart_error = Some(e.to_string());
                        }
                    },
                );
                supervisor.shutdown();
                // The stage's node is gone with `stage::run`, the children with the
                // shutdown: drop the domain's node counter.
                crate::supervisor::remove_idle_global_mgmt(&prefix);
                if let Some(e) = restart_error {
                    return Err(RecordingError::Live {
                        rig: rig_path,
                        reason: e,
                    });
                }
                result.map(|_| ()).map_err(|e| RecordingError::Live {
                    rig: rig_path,
                    reason: e.to_string(),
                })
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

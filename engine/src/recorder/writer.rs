//! [`SessionRecorder`]: the recording side, a non-blocking hand-off from the fusion thread
//! to a background writer thread.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write as _};
use std::path::{Path, PathBuf};
use std::thread::JoinHandle;

use arrayvec::ArrayVec;
use crossbeam::channel::{self, Receiver, Sender, TryRecvError, TrySendError};
use nalgebra::Point2;
use ocellus_clock::monotonic_ns;
use ocellus_triangulate::calibration_file::Calibration;

use super::format::{self, FileHeader};
use super::settings::SessionFile;
use super::{CALIBRATION_FILE, DETECTIONS_FILE, SESSION_FILE, SessionError, io};
use crate::fusion::assembly::MAX_CAMERAS;
use crate::fusion::pipeline::FusionPipeline;
use crate::fusion::stage::StageConfig;
use crate::wire::{TRACKS_VERSION, TracksMessage};

/// Settings of a [`SessionRecorder`].
#[derive(Debug, Clone)]
pub struct RecorderOptions {
    /// Records that may wait for the disk at once (the preallocated pool). 256: 2.5 s of
    /// a stalled disk at 100 Hz, about 3.5 MB for four cameras.
    pub capacity: usize,
    /// Detections per camera a record holds; a frame set with more is dropped and counted
    /// ([`DropReason::Oversized`]). Default [`ocellus_capture::detect::MAX_DETECTIONS`], the most
    /// the detector reports.
    pub max_detections_per_camera: usize,
    /// Also record raw frames: creates the session's frames directory
    /// ([`super::frames::FRAMES_DIR`]) and says so in `session.toml`; the capture
    /// processes write into it ([`SessionRecorder::frames_dir`]).
    pub frames: bool,
    /// Test hook: the writer thread waits for this channel before its first record.
    #[cfg(test)]
    pub(crate) gate: Option<Receiver<()>>,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions {
            capacity: 256,
            max_detections_per_camera: ocellus_capture::detect::MAX_DETECTIONS,
            frames: false,
            #[cfg(test)]
            gate: None,
        }
    }
}

/// Why a frame set was not recorded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DropReason {
    /// Every preallocated record was waiting for the disk.
    QueueFull,
    /// More detections than a record holds.
    Oversized,
    /// The detection lists do not match the recording's cameras.
    CameraCount,
    /// The writer thread stopped (an I/O error, reported by
    /// [`SessionRecorder::finish`]).
    WriterStopped,
}

/// What [`SessionRecorder::record`] did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RecordOutcome {
    /// Queued for the writer.
    Queued,
    /// Counted as dropped.
    Dropped(DropReason),
}

/// What a recording holds, from [`SessionRecorder::finish`].
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct RecordingReport {
    /// The session directory.
    pub dir: PathBuf,
    /// Frame sets written.
    pub records: u64,
    /// Frame sets dropped, all reasons.
    pub dropped: u64,
    /// Of which: the queue was full.
    pub dropped_queue_full: u64,
    /// Of which: too many detections.
    pub dropped_oversized: u64,
    /// Of which: wrong number of detection lists.
    pub dropped_camera_count: u64,
    /// Of which: the writer had stopped (its I/O error is [`RecordingReport::error`]),
    /// including the sets it had queued when it stopped.
    pub dropped_writer_stopped: u64,
    /// Size of the detections file, bytes.
    pub bytes: u64,
    /// Why the writer stopped before the end (a full disk: "… No space left on device"):
    /// the recording holds the first `records` frame sets, the rest of the run is not in
    /// it. `None` when the recording is complete up to its drops.
    pub error: Option<String>,
}

impl RecordingReport {
    /// Whether the writer ran to the end (drops for a slow disk aside).
    pub fn is_complete(&self) -> bool {
        self.error.is_none()
    }
}

/// One preallocated record.
struct Slot {
    t_ns: u64,
    dropped_before: u64,
    counts: ArrayVec<u16, MAX_CAMERAS>,
    points: Vec<[f64; 2]>,
    msg: TracksMessage,
}

enum ToWriter {
    Set(Box<Slot>),
    End {
        dropped: u64,
        dropped_after_last: u64,
    },
}

struct WriterStats {
    records: u64,
    bytes: u64,
}

/// Records a live session (see the module docs of [`crate::recorder`]).
///
/// ```no_run
/// # fn demo(calibration: &ocellus_triangulate::calibration_file::Calibration,
/// #         stage: &ocellus_engine::fusion::stage::StageConfig,
/// #         msg: &ocellus_engine::wire::TracksMessage,
/// #         pipeline: &ocellus_engine::fusion::pipeline::FusionPipeline)
/// #         -> Result<(), ocellus_engine::recorder::SessionError> {
/// use ocellus_engine::recorder::SessionRecorder;
/// let mut recorder = SessionRecorder::create("session-1", calibration, stage)?;
/// // in the stage's `on_message(msg, pipeline)`:
/// recorder.record(msg, pipeline);
/// // after the stage returned:
/// let report = recorder.finish()?;
/// eprintln!("{} frame sets recorded, {} dropped", report.records, report.dropped);
/// # Ok(()) }
/// ```
pub struct SessionRecorder {
    dir: PathBuf,
    frames_dir: Option<PathBuf>,
    path: PathBuf,
    cameras: usize,
    max_per_camera: usize,
    free: Receiver<Box<Slot>>,
    to_writer: Option<Sender<ToWriter>>,
    thread: Option<JoinHandle<(WriterStats, Option<SessionError>)>>,
    dropped: [u64; 4],
    /// Frame sets handed to the writer.
    queued: u64,
    dropped_since_last: u64,
}

impl std::fmt::Debug for SessionRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SessionRecorder")
            .field("dir", &self.dir)
            .field("cameras", &self.cameras)
            .field("dropped", &self.dropped)
            .finish_non_exhaustive()
    }
}

/// Writes `bytes` to `path` through a temporary file in the same directory, synced, then
/// renamed over `path`.
pub(crate) fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), SessionError> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = path.with_file_name(format!(".{name}.partial-{}", std::process::id()));
    let result = (|| {
        let mut f = File::create(&tmp).map_err(io(&tmp, "create a temporary file"))?;
        f.write_all(bytes).map_err(io(&tmp, "write"))?;
        f.sync_all().map_err(io(&tmp, "sync"))?;
        std::fs::rename(&tmp, path).map_err(io(path, "rename the temporary file over"))
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result
}

impl SessionRecorder {
    /// Starts a recording in `dir` (created if needed; it must not already hold a
    /// recording) of a run of `stage` on the rig of `calibration` (whose cameras are the
    /// ones the pipeline was built with, in `cam_N` order).
    pub fn create(
        dir: impl AsRef<Path>,
        calibration: &Calibration,
        stage: &StageConfig,
    ) -> Result<Self, SessionError> {
        Self::create_with(dir, calibration, stage, RecorderOptions::default())
    }

    /// [`SessionRecorder::create`] with explicit options.
    pub fn create_with(
        dir: impl AsRef<Path>,
        calibration: &Calibration,
        stage: &StageConfig,
        options: RecorderOptions,
    ) -> Result<Self, SessionError> {
        let dir = dir.as_ref().to_owned();
        let invalid = |reason: String| SessionError::Invalid {
            dir: dir.clone(),
            reason,
        };
        let n = calibration.cameras.len();
        if !(2..=MAX_CAMERAS).contains(&n) {
            return Err(invalid(format!(
                "the calibration has {n} cameras; 2 to {MAX_CAMERAS} can be recorded"
            )));
        }
        let names: Vec<&str> = calibration.cameras.iter().map(|c| c.name()).collect();
        if stage
            .cameras
            .iter()
            .map(String::as_str)
            .ne(names.iter().copied())
        {
            return Err(invalid(format!(
                "the stage's cameras {:?} are not the calibration's {names:?} (same names, same \
                 order)",
                stage.cameras
            )));
        }
        if stage.period_ns == 0 {
            return Err(invalid("the stage's period_ns is 0".into()));
        }
        if options.capacity == 0 || options.max_detections_per_camera == 0 {
            return Err(invalid(format!(
                "recorder capacity {} and max_detections_per_camera {} must be positive",
                options.capacity, options.max_detections_per_camera
            )));
        }
        // Replay rebuilds this pipeline; refuse settings it would refuse, now.
        FusionPipeline::new(&calibration.cameras, stage.pipeline.clone()).map_err(|source| {
            SessionError::Pipeline {
                path: dir.join(SESSION_FILE),
                source,
            }
        })?;
        std::fs::create_dir_all(&dir).map_err(io(&dir, "create the session directory"))?;
        let path = dir.join(DETECTIONS_FILE);
        let mut file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(io(
                &path,
                "create the detections file (the directory must not hold a recording yet)",
            ))?;

        let cal_text = calibration.to_toml_string().map_err(Box::new)?;
        if ocellus_triangulate::calibration_file::Calibration::from_toml_str(
            &cal_text,
            CALIBRATION_FILE,
        )
        .ok()
        .as_ref()
            != Some(calibration)
        {
            // A calibration read from a file always round-trips; one built in code whose
            // rotation matrix is not exactly a Rodrigues vector's may not.
            tracing::warn!(
                dir = %dir.display(),
                "the calibration does not read back bit-exactly from its TOML form; replay \
                 may differ from the live run in the last bits"
            );
        }
        write_atomically(&dir.join(CALIBRATION_FILE), cal_text.as_bytes())?;
        let frames_dir = if options.frames {
            let d = dir.join(super::frames::FRAMES_DIR);
            std::fs::create_dir(&d).map_err(io(
                &d,
                "create the frames directory (the session directory must not hold one yet)",
            ))?;
            Some(d)
        } else {
            None
        };
        let created_ns = monotonic_ns();
        let mut session = SessionFile::new(stage, created_ns);
        session.frames = options.frames.then(|| super::settings::FramesFile {
            dir: super::frames::FRAMES_DIR.to_owned(),
            layout: super::frames::FRAMES_LAYOUT.to_owned(),
            cameras: stage.cameras.clone(),
        });
        let text = toml::to_string(&session).map_err(|e| SessionError::Settings {
            path: dir.join(SESSION_FILE),
            message: e.to_string(),
        })?;
        let text = format!(
            "# Ocellus session recording: the settings `ocellus replay` rebuilds the \
             pipeline from (docs/RECORDING.md).\n{text}"
        );
        write_atomically(&dir.join(SESSION_FILE), text.as_bytes())?;

        let header = FileHeader {
            cameras: n as u32,
            tracks_version: TRACKS_VERSION,
            period_ns: stage.period_ns,
            created_ns,
        };
        file.write_all(&header.to_bytes())
            .map_err(io(&path, "write the file header"))?;

        // The reader refuses more per camera than this; u16 counts.
        let max_per_camera = options
            .max_detections_per_camera
            .min(format::MAX_RECORD_DETECTIONS)
            .min(usize::from(u16::MAX));
        let max_points = max_per_camera.saturating_mul(n);
        let (free_tx, free) = channel::bounded(options.capacity);
        for _ in 0..options.capacity {
            let slot = Box::new(Slot {
                t_ns: 0,
                dropped_before: 0,
                counts: ArrayVec::new(),
                points: Vec::with_capacity(max_points),
                msg: TracksMessage::default(),
            });
            // Cannot fail: the channel holds `capacity` and its receiver is alive.
            let _ = free_tx.try_send(slot);
        }
        let (to_writer, from_recorder) = channel::bounded(options.capacity + 1);
        #[cfg(test)]
        let gate = options.gate.clone();
        #[cfg(not(test))]
        let gate: Option<Receiver<()>> = None;
        let thread_path = path.clone();
        let thread = std::thread::Builder::new()
            .name("ocellus-recorder".into())
            .spawn(move || writer_loop(&thread_path, file, &from_recorder, &free_tx, gate))
            .map_err(io(&path, "start the writer thread"))?;
        Ok(SessionRecorder {
            dir,
            frames_dir,
            path,
            cameras: n,
            max_per_camera,
            free,
            to_writer: Some(to_writer),
            thread: Some(thread),
            dropped: [0; 4],
            queued: 0,
            dropped_since_last: 0,
        })
    }

    /// The session directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The directory the capture processes record raw frames into, when
    /// [`RecorderOptions::frames`] was set.
    pub fn frames_dir(&self) -> Option<&Path> {
        self.frames_dir.as_deref()
    }

    /// Frame sets dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped.iter().sum()
    }

    /// Records handed to the writer and not yet written.
    pub fn pending(&self) -> usize {
        self.free.capacity().unwrap_or(0) - self.free.len()
    }

    /// Records the frame set `pipeline` just fused into `msg` (as the live stage's
    /// `on_message` sees them): the detections of [`FusionPipeline::detections`] and the
    /// message, with the stamp `fuse` was given (the stage passes
    /// `msg.stamps.exposure_ns`). Never blocks, never allocates.
    pub fn record(&mut self, msg: &TracksMessage, pipeline: &FusionPipeline) -> RecordOutcome {
        self.record_set(msg.stamps.exposure_ns, msg, pipeline.detections())
    }

    /// Records a frame set fused at `t_ns` from `detections` (one list per camera, raw
    /// pixels) into `msg`. Never blocks, never allocates.
    pub fn record_set<D: AsRef<[Point2<f64>]>>(
        &mut self,
        t_ns: u64,
        msg: &TracksMessage,
        detections: &[D],
    ) -> RecordOutcome {
        if detections.len() != self.cameras {
            return self.drop_one(DropReason::CameraCount);
        }
        if detections
            .iter()
            .any(|d| d.as_ref().len() > self.max_per_camera)
        {
            return self.drop_one(DropReason::Oversized);
        }
        let mut slot = match self.free.try_recv() {
            Ok(slot) => slot,
            Err(TryRecvError::Empty) => return self.drop_one(DropReason::QueueFull),
            Err(TryRecvError::Disconnected) => return self.drop_one(DropReason::WriterStopped),
        };
        slot.t_ns = t_ns;
        slot.dropped_before = self.dropped_since_last;
        slot.counts.clear();
        slot.points.clear();
        for d in detections {
            let d = d.as_ref();
            slot.counts.push(d.len() as u16);
            slot.points.extend(d.iter().map(|p| [p.x, p.y]));
        }
        copy_message(msg, &mut slot.msg);
        let Some(tx) = &self.to_writer else {
            return self.drop_one(DropReason::WriterStopped);
        };
        match tx.try_send(ToWriter::Set(slot)) {
            Ok(()) => {
                self.dropped_since_last = 0;
                self.queued += 1;
                RecordOutcome::Queued
            }
            // Cannot be full: the channel holds every slot of the pool and one end record.
            Err(TrySendError::Full(_)) => self.drop_one(DropReason::QueueFull),
            Err(TrySendError::Disconnected(_)) => self.drop_one(DropReason::WriterStopped),
        }
    }

    fn drop_one(&mut self, reason: DropReason) -> RecordOutcome {
        let i = match reason {
            DropReason::QueueFull => 0,
            DropReason::Oversized => 1,
            DropReason::CameraCount => 2,
            DropReason::WriterStopped => 3,
        };
        self.dropped[i] += 1;
        self.dropped_since_last += 1;
        RecordOutcome::Dropped(reason)
    }

    /// Waits for the writer to write everything queued, writes the end record, syncs the
    /// file to disk and reports. An I/O error of the writer thread (a full disk) is not an
    /// error here: the report says so in [`RecordingReport::error`] and counts what was not
    /// written, and what was written stays readable.
    pub fn finish(mut self) -> Result<RecordingReport, SessionError> {
        self.shutdown()
    }

    fn shutdown(&mut self) -> Result<RecordingReport, SessionError> {
        let path = self.path.clone();
        let Some(thread) = self.thread.take() else {
            return Err(SessionError::Writer {
                path,
                reason: "the recorder was already finished".into(),
            });
        };
        if let Some(tx) = self.to_writer.take() {
            // Blocks only until the writer has room; it drains the queue in order.
            let _ = tx.send(ToWriter::End {
                dropped: self.dropped(),
                dropped_after_last: self.dropped_since_last,
            });
        }
        let (stats, error) = thread.join().map_err(|_| SessionError::Writer {
            path: path.clone(),
            reason: "the writer thread panicked".into(),
        })?;
        if error.is_some() {
            // What the writer had been handed but never wrote.
            let lost = self.queued.saturating_sub(stats.records);
            self.dropped[3] += lost;
        }
        Ok(RecordingReport {
            dir: self.dir.clone(),
            records: stats.records,
            dropped: self.dropped(),
            dropped_queue_full: self.dropped[0],
            dropped_oversized: self.dropped[1],
            dropped_camera_count: self.dropped[2],
            dropped_writer_stopped: self.dropped[3],
            bytes: stats.bytes,
            error: error.map(|e| e.to_string()),
        })
    }
}

impl Drop for SessionRecorder {
    /// A recorder dropped without [`SessionRecorder::finish`] (an error path of the caller)
    /// still writes what it has queued and its end record.
    fn drop(&mut self) {
        if self.thread.is_some() {
            match self.shutdown() {
                Err(e) => tracing::error!("session recording: {e}"),
                Ok(RecordingReport { error: Some(e), .. }) => {
                    tracing::error!("session recording incomplete: {e}");
                }
                Ok(_) => {}
            }
        }
    }
}

/// Copies the header and the valid entries of `src` (the writer encodes only those).
fn copy_message(src: &TracksMessage, dst: &mut TracksMessage) {
    dst.magic = src.magic;
    dst.version = src.version;
    dst.frame_index = src.frame_index;
    dst.stamps = src.stamps;
    dst.cameras_present = src.cameras_present;
    dst.reserved = src.reserved;
    let (p, b) = (src.points(), src.bodies());
    dst.n_points = p.len() as u32;
    dst.n_bodies = b.len() as u32;
    dst.points[..p.len()].copy_from_slice(p);
    dst.bodies[..b.len()].copy_from_slice(b);
}

fn writer_loop(
    path: &Path,
    file: File,
    from_recorder: &Receiver<ToWriter>,
    free: &Sender<Box<Slot>>,
    gate: Option<Receiver<()>>,
) -> (WriterStats, Option<SessionError>) {
    let mut stats = WriterStats {
        records: 0,
        bytes: format::FILE_HEADER_SIZE as u64,
    };
    let error = write_records(path, file, from_recorder, free, gate, &mut stats).err();
    (stats, error)
}

fn write_records(
    path: &Path,
    file: File,
    from_recorder: &Receiver<ToWriter>,
    free: &Sender<Box<Slot>>,
    gate: Option<Receiver<()>>,
    stats: &mut WriterStats,
) -> Result<(), SessionError> {
    if let Some(g) = gate {
        let _ = g.recv();
    }
    let mut out = BufWriter::with_capacity(1 << 16, file);
    let mut buf = Vec::with_capacity(1 << 14);
    // Records and bytes encoded; `stats` gets them at each successful flush, so that after
    // an I/O error it counts only what reached the file.
    let (mut records, mut bytes) = (stats.records, stats.bytes);
    let fail = |operation: &'static str, e: std::io::Error| {
        tracing::error!(path = %path.display(), "session recording stopped: cannot {operation}: {e}");
        SessionError::Io {
            path: path.to_owned(),
            operation,
            source: e,
        }
    };
    while let Ok(item) = from_recorder.recv() {
        match item {
            ToWriter::Set(slot) => {
                format::encode_set(
                    &mut buf,
                    records,
                    slot.dropped_before,
                    slot.t_ns,
                    &slot.counts,
                    &slot.points,
                    &slot.msg,
                );
                // The slot goes back to the pool before the write, which may take a while.
                let _ = free.try_send(slot);
                out.write_all(&buf).map_err(|e| fail("write a record", e))?;
                records += 1;
                bytes += buf.len() as u64;
                if from_recorder.is_empty() {
                    // Idle: hand what we have to the OS, so a crash of this process loses
                    // nothing already recorded.
                    out.flush().map_err(|e| fail("write a record", e))?;
                    *stats = WriterStats { records, bytes };
                }
            }
            ToWriter::End {
                dropped,
                dropped_after_last,
            } => {
                format::encode_end(&mut buf, records, dropped, dropped_after_last);
                out.write_all(&buf)
                    .map_err(|e| fail("write the end record", e))?;
                bytes += buf.len() as u64;
                break;
            }
        }
    }
    out.flush().map_err(|e| fail("flush the recording", e))?;
    *stats = WriterStats { records, bytes };
    out.get_ref()
        .sync_all()
        .map_err(|e| fail("sync the recording", e))?;
    Ok(())
}

//! [`FrameRecorder`]: writes a camera's frames to a recording (`crate::recording`) on a
//! background thread, so that a slow disk never stalls the camera loop.
//!
//! The camera thread copies each frame's pixels into a buffer from a fixed pool
//! (allocated once, at [`FrameRecorder::create`]) and hands it with the frame's header to
//! the writer thread over a bounded channel; the writer returns the buffer to the pool once
//! the frame is in the file. When every buffer is waiting for the disk the frame is
//! **dropped and counted**, not waited for: the recording then lacks that frame (its
//! publisher sequence number is missing from the file), the camera goes on publishing.
//! Nothing is allocated per frame; the cost on the camera thread is one copy of the
//! frame (`stride · height` bytes) and two channel operations.
//!
//! The writer writes each frame with [`RecordingWriter::write_frame`] (pixels, then
//! header), straight to the file (no user-space buffer), so a crash of the process loses at
//! most the frames still in the pool and leaves at most one incomplete record. It runs at
//! niceness 10 (the camera loop first) and releases the page cache of what it wrote every
//! 16 MB ([`RecordingWriter::release_cache`]), so a long recording (123 MB/s for four
//! 640×480 cameras at 100 Hz) streams to disk instead of filling memory with dirty pages.

use std::path::{Path, PathBuf};
use std::sync::mpsc::{Receiver, SyncSender, TryRecvError, TrySendError, sync_channel};
use std::thread::JoinHandle;

use crate::recording::{RecordingError, RecordingWriter};
use crate::transport::FrameGeometry;
use crate::wire::FrameHeader;

/// Frames that may wait for the disk at once, by default: 0.5 s at 100 Hz (15 MB for
/// 640×480 GRAY8).
pub const DEFAULT_POOL_FRAMES: usize = 50;

/// What a [`FrameRecorder`] did, from [`FrameRecorder::finish`].
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct FrameRecorderReport {
    /// Frames written to the file.
    pub written: u64,
    /// Frames dropped because every pool buffer was waiting for the disk.
    pub dropped_queue_full: u64,
    /// Frames dropped because the writer thread had stopped (its I/O error is
    /// [`FrameRecorderReport::error`]), including those it had queued.
    pub dropped_writer_stopped: u64,
    /// Frames not recorded because they had the wrong size (a caller bug, logged).
    pub dropped_wrong_size: u64,
    /// Why the writer stopped before the end (a full disk); the file holds the first
    /// `written` frames. `None`: the recording is complete up to its drops.
    pub error: Option<String>,
}

impl FrameRecorderReport {
    /// Frames dropped, all reasons.
    pub fn dropped(&self) -> u64 {
        self.dropped_queue_full + self.dropped_writer_stopped + self.dropped_wrong_size
    }
}

struct Job {
    header: FrameHeader,
    pixels: Vec<u8>,
}

/// A recording written on a background thread (see the module docs).
pub struct FrameRecorder {
    path: PathBuf,
    payload_len: usize,
    free: Receiver<Vec<u8>>,
    to_writer: Option<SyncSender<Job>>,
    thread: Option<JoinHandle<(u64, Option<RecordingError>)>>,
    /// Frames handed to the writer.
    queued: u64,
    /// The buffer of the frame between [`stage`](Self::stage) and
    /// [`commit`](Self::commit).
    staged: Option<Vec<u8>>,
    dropped_queue_full: u64,
    dropped_writer_stopped: u64,
    dropped_wrong_size: u64,
}

impl std::fmt::Debug for FrameRecorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameRecorder")
            .field("path", &self.path)
            .field("dropped_queue_full", &self.dropped_queue_full)
            .field("dropped_writer_stopped", &self.dropped_writer_stopped)
            .finish_non_exhaustive()
    }
}

impl FrameRecorder {
    /// Creates the recording at `path` (refusing an existing file, like
    /// [`RecordingWriter::create`]) with a pool of `pool_frames` frame buffers (at least 1),
    /// and starts its writer thread.
    pub fn create(
        path: impl AsRef<Path>,
        camera: &str,
        geometry: FrameGeometry,
        pool_frames: usize,
    ) -> Result<Self, RecordingError> {
        Self::create_inner(path.as_ref(), camera, geometry, pool_frames, None)
    }

    /// `gate`: a test hook, the writer waits for it before its first frame.
    fn create_inner(
        path: &Path,
        camera: &str,
        geometry: FrameGeometry,
        pool_frames: usize,
        gate: Option<Receiver<()>>,
    ) -> Result<Self, RecordingError> {
        let path = path.to_owned();
        let writer = RecordingWriter::create(&path, camera, geometry)?;
        let pool_frames = pool_frames.max(1);
        let (free_tx, free) = sync_channel(pool_frames);
        for _ in 0..pool_frames {
            // Cannot fail: the channel holds `pool_frames` and its receiver is alive.
            // Filled with a non-zero byte so every page is mapped now: a zeroed allocation
            // would be mapped lazily, page-faulting in the camera loop's first copies.
            let _ = free_tx.try_send(vec![0x5au8; geometry.payload_len()]);
        }
        let (to_writer, jobs) = sync_channel::<Job>(pool_frames);
        let thread_path = path.clone();
        let thread = std::thread::Builder::new()
            .name("ocellus-frame-rec".into())
            .spawn(move || {
                if let Some(g) = gate {
                    let _ = g.recv();
                }
                writer_loop(&thread_path, writer, &jobs, &free_tx)
            })
            .map_err(|source| RecordingError::Io {
                path: path.clone(),
                operation: "start the recording's writer thread",
                source,
            })?;
        Ok(FrameRecorder {
            path,
            payload_len: geometry.payload_len(),
            free,
            to_writer: Some(to_writer),
            thread: Some(thread),
            staged: None,
            queued: 0,
            dropped_queue_full: 0,
            dropped_writer_stopped: 0,
            dropped_wrong_size: 0,
        })
    }

    /// The recording.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Frames dropped so far.
    pub fn dropped(&self) -> u64 {
        self.dropped_queue_full + self.dropped_writer_stopped + self.dropped_wrong_size
    }

    /// Copies the pixels of the next frame into a pool buffer; returns `false` (and counts
    /// the frame as dropped) when none is free. Never blocks, never allocates.
    pub fn stage(&mut self, pixels: &[u8]) -> bool {
        if pixels.len() != self.payload_len {
            // A frame of another size is a caller bug; it is not recorded, and counted.
            self.dropped_wrong_size += 1;
            tracing::error!(
                path = %self.path.display(),
                got = pixels.len(),
                expected = self.payload_len,
                "frame of the wrong size not recorded"
            );
            return false;
        }
        let mut buffer = match self.staged.take() {
            Some(b) => b,
            None => match self.free.try_recv() {
                Ok(b) => b,
                Err(TryRecvError::Empty) => {
                    self.dropped_queue_full += 1;
                    return false;
                }
                Err(TryRecvError::Disconnected) => {
                    self.dropped_writer_stopped += 1;
                    return false;
                }
            },
        };
        buffer.copy_from_slice(pixels);
        self.staged = Some(buffer);
        true
    }

    /// Hands the staged frame with its published `header` to the writer. Does nothing when
    /// [`stage`](Self::stage) dropped the frame. Never blocks.
    pub fn commit(&mut self, header: &FrameHeader) {
        let Some(pixels) = self.staged.take() else {
            return;
        };
        let Some(tx) = &self.to_writer else {
            self.dropped_writer_stopped += 1;
            return;
        };
        match tx.try_send(Job {
            header: *header,
            pixels,
        }) {
            Ok(()) => self.queued += 1,
            // Cannot be full: the channel holds every buffer of the pool.
            Err(TrySendError::Full(job)) => {
                self.staged = Some(job.pixels);
                self.dropped_queue_full += 1;
            }
            Err(TrySendError::Disconnected(_)) => self.dropped_writer_stopped += 1,
        }
    }

    /// Waits for the writer to write every queued frame, syncs the file and reports. An I/O
    /// error of the writer thread (a full disk) is in [`FrameRecorderReport::error`], with
    /// what it did not write counted; what it wrote stays readable.
    pub fn finish(mut self) -> Result<FrameRecorderReport, RecordingError> {
        self.shutdown()
    }

    fn shutdown(&mut self) -> Result<FrameRecorderReport, RecordingError> {
        self.to_writer = None;
        let Some(thread) = self.thread.take() else {
            return Err(RecordingError::Misuse {
                path: self.path.clone(),
                reason: "the frame recorder was already finished".into(),
            });
        };
        let (written, error) = thread.join().map_err(|_| RecordingError::Misuse {
            path: self.path.clone(),
            reason: "the recording's writer thread panicked".into(),
        })?;
        let lost = if error.is_some() {
            self.queued.saturating_sub(written)
        } else {
            0
        };
        Ok(FrameRecorderReport {
            written,
            dropped_queue_full: self.dropped_queue_full,
            dropped_writer_stopped: self.dropped_writer_stopped + lost,
            dropped_wrong_size: self.dropped_wrong_size,
            error: error.map(|e| e.to_string()),
        })
    }
}

impl Drop for FrameRecorder {
    /// A recorder dropped without [`FrameRecorder::finish`] (an error path) still writes
    /// what it has queued.
    fn drop(&mut self) {
        if self.thread.is_some() {
            match self.shutdown() {
                Err(e) => tracing::error!("frame recording: {e}"),
                Ok(FrameRecorderReport { error: Some(e), .. }) => {
                    tracing::error!("frame recording incomplete: {e}");
                }
                Ok(_) => {}
            }
        }
    }
}

/// The writer releases the page cache of what it wrote in steps of this many bytes.
const CACHE_CHUNK: u64 = 16 << 20;

/// Niceness of the writer thread: the camera loop (and on a small machine the fusion
/// stage) comes first; the kernel's share of each write is charged to this thread too.
const WRITER_NICE: i32 = 10;

fn writer_loop(
    path: &Path,
    mut writer: RecordingWriter,
    jobs: &Receiver<Job>,
    free: &SyncSender<Vec<u8>>,
) -> (u64, Option<RecordingError>) {
    // Only this thread (its tid); failure (no permission) leaves it at the process's.
    let _ = rustix::process::setpriority_process(Some(rustix::thread::gettid()), WRITER_NICE);
    let mut released_to = 0u64;
    while let Ok(job) = jobs.recv() {
        if let Err(e) = writer.write_frame(&job.header, &job.pixels) {
            tracing::error!(path = %path.display(), "frame recording stopped: {e}");
            // The frames before stay readable: the reader ends at the last whole one.
            return (writer.frames(), Some(e));
        }
        // Cannot fail while the recorder lives: the pool channel holds every buffer.
        let _ = free.try_send(job.pixels);
        // Each chunk is advised three times as it ages (the first starts its writeback,
        // the later ones drop its pages once clean): the recording streams to disk at the
        // rate it is written instead of piling up dirty pages for one large writeback.
        let written = writer.len();
        if written >= released_to + 2 * CACHE_CHUNK {
            let end = written - CACHE_CHUNK;
            writer.release_cache(end.saturating_sub(3 * CACHE_CHUNK), end);
            released_to = end;
        }
    }
    let frames = writer.frames();
    match writer.finish() {
        Ok(n) => (n, None),
        Err(e) => (frames, Some(e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::PixelFormat;
    use crate::recording::RecordingReader;

    fn geometry() -> FrameGeometry {
        FrameGeometry::new(4, 2, PixelFormat::Gray8).unwrap()
    }

    fn header(seq: u64) -> FrameHeader {
        FrameHeader {
            sequence: seq,
            width: 4,
            height: 2,
            stride: 4,
            payload_len: 8,
            pixel_format: PixelFormat::Gray8 as u32,
            exposure_mid_ns: 1000 + seq,
            publish_ns: 2000 + seq,
            ..FrameHeader::default()
        }
    }

    #[test]
    fn frames_are_written_in_order_and_the_file_is_never_overwritten() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("r.ocrec");
        let mut r = FrameRecorder::create(&path, "cam0", geometry(), 4).unwrap();
        let mut written = 0;
        for i in 0..40u64 {
            if r.stage(&[i as u8; 8]) {
                r.commit(&header(i));
                written += 1;
            } else {
                // The pool is full: wait for the writer, as a camera's next frame would.
                std::thread::sleep(std::time::Duration::from_millis(2));
            }
        }
        let report = r.finish().unwrap();
        assert_eq!(report.written, written);
        assert_eq!(report.written + report.dropped(), 40);
        let mut reader = RecordingReader::open(&path).unwrap();
        assert_eq!(reader.frames(), written);
        let mut buf = [0u8; 8];
        let mut last = None;
        while let Some(h) = reader.next_frame(&mut buf).unwrap() {
            assert_eq!(buf, [h.sequence as u8; 8]);
            assert!(last.is_none_or(|l| h.sequence > l));
            last = Some(h.sequence);
        }
        assert!(FrameRecorder::create(&path, "cam0", geometry(), 4).is_err());
    }

    #[test]
    fn a_full_pool_drops_and_counts_instead_of_blocking() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("full.ocrec");
        let (open, gate) = sync_channel(1);
        let mut r = FrameRecorder::create_inner(&path, "cam0", geometry(), 3, Some(gate)).unwrap();
        // The disk "stalls": the writer takes nothing until the gate opens, which is only
        // after this loop. The seven drops counted are the proof that `stage` returned
        // without a free buffer (no clock needed). Should it ever block instead, a
        // watchdog opens the gate after 30 s, so the test fails on the count rather than
        // hanging.
        let watchdog = open.clone();
        std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_secs(30));
            let _ = watchdog.try_send(());
        });
        for i in 0..10u64 {
            if r.stage(&[i as u8; 8]) {
                r.commit(&header(i));
            }
        }
        assert_eq!(r.dropped(), 7);
        open.send(()).unwrap();
        let report = r.finish().unwrap();
        assert_eq!(
            report,
            FrameRecorderReport {
                written: 3,
                dropped_queue_full: 7,
                dropped_writer_stopped: 0,
                dropped_wrong_size: 0,
                error: None,
            }
        );
        let mut reader = RecordingReader::open(&path).unwrap();
        let mut buf = [0u8; 8];
        let seqs: Vec<u64> = std::iter::from_fn(|| reader.next_frame(&mut buf).unwrap())
            .map(|h| h.sequence)
            .collect();
        assert_eq!(seqs, [0, 1, 2]);
    }

    #[test]
    fn a_wrong_sized_frame_is_counted_not_written() {
        let dir = tempfile::tempdir().unwrap();
        let mut r = FrameRecorder::create(dir.path().join("w.ocrec"), "c", geometry(), 2).unwrap();
        assert!(!r.stage(&[0; 7]));
        r.commit(&header(0));
        let report = r.finish().unwrap();
        assert_eq!((report.written, report.dropped_wrong_size), (0, 1));
    }
}

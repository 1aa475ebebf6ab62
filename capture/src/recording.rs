//! The Ocellus recording container: one camera's frames, each with its full
//! [`FrameHeader`] (every stamp), in one append-only file. The byte layout is in
//! `docs/RECORDING.md`.
//!
//! ```text
//! file header, 128 bytes   magic "OCRECORD", version, geometry, format, camera name
//! frame 0                  FrameHeader (80 bytes, little-endian) + stride·height pixel bytes
//! frame 1                  …
//! ```
//!
//! Every frame record has the same size, so frame `i` starts at
//! `128 + i · (80 + payload_len)`.
//!
//! **Crash safety.** [`RecordingWriter`] only ever writes past the last complete frame, and
//! writes each frame's pixels *before* its header: a frame whose header is not yet written
//! reads back as zeros there (no magic). A crash therefore leaves at most one incomplete
//! frame at the end of the file (short, or without a header), which [`RecordingReader`]
//! detects, skips with a warning and reports in [`RecordingReader::truncated`]; earlier
//! frames are never touched.

use std::fs::{File, OpenOptions};
use std::io::Write as _;
use std::os::unix::fs::FileExt as _;
use std::path::{Path, PathBuf};

use ocellus_clock::monotonic_ns;

use crate::image::PixelFormat;
use crate::transport::FrameGeometry;
use crate::wire::{FRAME_HEADER_MAGIC, FRAME_HEADER_SIZE, FrameHeader};

/// The first 8 bytes of every recording.
pub const RECORDING_MAGIC: [u8; 8] = *b"OCRECORD";
/// Layout version written by this build.
pub const RECORDING_VERSION: u32 = 1;
/// Size of the file header in bytes.
pub const RECORDING_HEADER_SIZE: usize = 128;
/// Longest camera name a recording can hold, bytes of UTF-8.
pub const MAX_CAMERA_NAME: usize = 64;

/// Errors of reading or writing a recording; each names the file.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// An I/O call failed.
    #[error("{path}: cannot {operation}: {source}")]
    Io {
        /// The recording.
        path: PathBuf,
        /// What was being done.
        operation: &'static str,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The file does not start with [`RECORDING_MAGIC`].
    #[error("{path}: not an Ocellus recording (first bytes {found:?}, expected \"OCRECORD\")")]
    NotARecording {
        /// The file.
        path: PathBuf,
        /// What it starts with (lossy UTF-8).
        found: String,
    },
    /// The recording's layout version is not one this build reads.
    #[error("{path}: recording version {version}, this build reads version {RECORDING_VERSION}")]
    Version {
        /// The file.
        path: PathBuf,
        /// Its version.
        version: u32,
    },
    /// A field of the file header is invalid.
    #[error("{path}: file header field {field} = {value} is invalid")]
    BadHeader {
        /// The file.
        path: PathBuf,
        /// Which field.
        field: &'static str,
        /// Its value.
        value: String,
    },
    /// A complete frame in the middle of the file is damaged.
    #[error("{path}: frame {frame}: {reason}")]
    Corrupt {
        /// The file.
        path: PathBuf,
        /// Index of the frame in the file.
        frame: u64,
        /// What is wrong.
        reason: String,
    },
    /// Recordings that should be segments of one camera's stream are not (another camera
    /// or geometry, or overlapping in time); see [`crate::frame_dir`].
    #[error("{path}: {reason}")]
    Segment {
        /// The later segment.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The writer was handed a frame of another geometry, or calls out of order.
    #[error("{path}: {reason}")]
    Misuse {
        /// The file.
        path: PathBuf,
        /// What was wrong.
        reason: String,
    },
}

fn io<'a>(
    path: &'a Path,
    operation: &'static str,
) -> impl FnOnce(std::io::Error) -> RecordingError + 'a {
    move |source| RecordingError::Io {
        path: path.to_owned(),
        operation,
        source,
    }
}

/// The file header's content.
#[derive(Debug, Clone, PartialEq, Eq)]
struct FileHeader {
    geometry: FrameGeometry,
    camera: String,
    created_ns: u64,
}

impl FileHeader {
    fn to_bytes(&self) -> [u8; RECORDING_HEADER_SIZE] {
        let mut b = [0u8; RECORDING_HEADER_SIZE];
        let g = self.geometry;
        b[0..8].copy_from_slice(&RECORDING_MAGIC);
        b[8..12].copy_from_slice(&RECORDING_VERSION.to_le_bytes());
        b[12..16].copy_from_slice(&(RECORDING_HEADER_SIZE as u32).to_le_bytes());
        b[16..20].copy_from_slice(&g.width().to_le_bytes());
        b[20..24].copy_from_slice(&g.height().to_le_bytes());
        b[24..28].copy_from_slice(&g.stride().to_le_bytes());
        b[28..32].copy_from_slice(&(g.format() as u32).to_le_bytes());
        // Fits: FrameGeometry guarantees stride · height ≤ u32::MAX.
        b[32..36].copy_from_slice(&(g.payload_len() as u32).to_le_bytes());
        let name = self.camera.as_bytes();
        b[36..40].copy_from_slice(&(name.len() as u32).to_le_bytes());
        b[40..48].copy_from_slice(&self.created_ns.to_le_bytes());
        b[64..64 + name.len()].copy_from_slice(name);
        b
    }

    fn from_bytes(path: &Path, b: &[u8; RECORDING_HEADER_SIZE]) -> Result<Self, RecordingError> {
        let u32_at = |at: usize| u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]]);
        if b[0..8] != RECORDING_MAGIC {
            return Err(RecordingError::NotARecording {
                path: path.to_owned(),
                found: String::from_utf8_lossy(&b[0..8]).into_owned(),
            });
        }
        let version = u32_at(8);
        if version != RECORDING_VERSION {
            return Err(RecordingError::Version {
                path: path.to_owned(),
                version,
            });
        }
        let bad = |field: &'static str, value: String| RecordingError::BadHeader {
            path: path.to_owned(),
            field,
            value,
        };
        if u32_at(12) as usize != RECORDING_HEADER_SIZE {
            return Err(bad("header_len", u32_at(12).to_string()));
        }
        let code = u32_at(28);
        let format =
            PixelFormat::from_code(code).ok_or_else(|| bad("pixel_format", code.to_string()))?;
        let (w, h, stride) = (u32_at(16), u32_at(20), u32_at(24));
        let geometry = FrameGeometry::with_stride(w, h, stride, format).map_err(|e| {
            bad(
                "width/height/stride",
                format!("{w}x{h} stride {stride} ({e})"),
            )
        })?;
        if u32_at(32) as usize != geometry.payload_len() {
            return Err(bad("payload_len", u32_at(32).to_string()));
        }
        let name_len = u32_at(36) as usize;
        if name_len > MAX_CAMERA_NAME {
            return Err(bad("camera_name_len", name_len.to_string()));
        }
        let camera = std::str::from_utf8(&b[64..64 + name_len])
            .map_err(|_| bad("camera_name", format!("{:?}", &b[64..64 + name_len])))?
            .to_owned();
        let mut created = [0u8; 8];
        created.copy_from_slice(&b[40..48]);
        Ok(FileHeader {
            geometry,
            camera,
            created_ns: u64::from_le_bytes(created),
        })
    }
}

/// Appends frames to a new recording (see the module docs for the crash-safety rules).
/// Per frame: [`write_pixels`](Self::write_pixels) then
/// [`commit_header`](Self::commit_header) (or both at once with
/// [`write_frame`](Self::write_frame)); no allocation per frame.
#[derive(Debug)]
pub struct RecordingWriter {
    path: PathBuf,
    file: File,
    geometry: FrameGeometry,
    /// Start of the next frame record.
    offset: u64,
    pixels_written: bool,
    frames: u64,
}

impl RecordingWriter {
    /// Creates a new recording at `path` for frames of `geometry` from `camera`. Refuses
    /// to overwrite an existing file.
    pub fn create(
        path: impl AsRef<Path>,
        camera: &str,
        geometry: FrameGeometry,
    ) -> Result<Self, RecordingError> {
        let path = path.as_ref().to_owned();
        if camera.len() > MAX_CAMERA_NAME {
            return Err(RecordingError::Misuse {
                path,
                reason: format!("camera name {camera:?} is longer than {MAX_CAMERA_NAME} bytes"),
            });
        }
        let mut file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&path)
            .map_err(io(&path, "create the recording (it must not exist yet)"))?;
        let header = FileHeader {
            geometry,
            camera: camera.to_owned(),
            created_ns: monotonic_ns(),
        };
        file.write_all(&header.to_bytes())
            .map_err(io(&path, "write the file header"))?;
        Ok(RecordingWriter {
            path,
            file,
            geometry,
            offset: RECORDING_HEADER_SIZE as u64,
            pixels_written: false,
            frames: 0,
        })
    }

    fn record_len(&self) -> u64 {
        (FRAME_HEADER_SIZE + self.geometry.payload_len()) as u64
    }

    /// Frames committed so far.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Bytes of the file up to the end of the last committed frame.
    pub fn len(&self) -> u64 {
        self.offset
    }

    /// Whether no frame was committed yet (the file holds only its header).
    pub fn is_empty(&self) -> bool {
        self.frames == 0
    }

    /// Tells the kernel the bytes `start..end` of the file (already written) are not needed
    /// in the page cache: it starts writing them back if dirty and drops them once clean.
    /// A long recording thus streams to disk instead of filling memory. Only advice: an
    /// error is ignored.
    pub fn release_cache(&self, start: u64, end: u64) {
        if let Some(len) = std::num::NonZeroU64::new(end.saturating_sub(start)) {
            let _ = rustix::fs::fadvise(&self.file, start, Some(len), rustix::fs::Advice::DontNeed);
        }
    }

    /// Writes the pixels of the next frame (`stride · height` bytes). The frame does not
    /// exist for a reader until [`commit_header`](Self::commit_header).
    pub fn write_pixels(&mut self, pixels: &[u8]) -> Result<(), RecordingError> {
        if pixels.len() != self.geometry.payload_len() {
            return Err(RecordingError::Misuse {
                path: self.path.clone(),
                reason: format!(
                    "frame has {} pixel bytes, the recording's frames have {}",
                    pixels.len(),
                    self.geometry.payload_len()
                ),
            });
        }
        self.file
            .write_all_at(pixels, self.offset + FRAME_HEADER_SIZE as u64)
            .map_err(io(&self.path, "write frame pixels"))?;
        self.pixels_written = true;
        Ok(())
    }

    /// Writes the header of the frame whose pixels were just written, completing it.
    pub fn commit_header(&mut self, header: &FrameHeader) -> Result<(), RecordingError> {
        let g = self.geometry;
        if !self.pixels_written {
            return Err(RecordingError::Misuse {
                path: self.path.clone(),
                reason: "commit_header without write_pixels".to_owned(),
            });
        }
        if (
            header.width,
            header.height,
            header.stride,
            header.pixel_format,
        ) != (g.width(), g.height(), g.stride(), g.format() as u32)
            || !header.is_current()
        {
            return Err(RecordingError::Misuse {
                path: self.path.clone(),
                reason: format!("frame header {header:?} does not match the recording's {g}"),
            });
        }
        self.file
            .write_all_at(&header.to_le_bytes(), self.offset)
            .map_err(io(&self.path, "write a frame header"))?;
        self.offset += self.record_len();
        self.pixels_written = false;
        self.frames += 1;
        Ok(())
    }

    /// Writes one complete frame (pixels, then header).
    pub fn write_frame(
        &mut self,
        header: &FrameHeader,
        pixels: &[u8],
    ) -> Result<(), RecordingError> {
        self.write_pixels(pixels)?;
        self.commit_header(header)
    }

    /// Flushes the recording to disk and closes it; returns the frame count.
    pub fn finish(self) -> Result<u64, RecordingError> {
        self.file
            .sync_data()
            .map_err(io(&self.path, "sync the recording"))?;
        Ok(self.frames)
    }
}

/// Reads a recording frame by frame (or by index).
#[derive(Debug)]
pub struct RecordingReader {
    path: PathBuf,
    file: File,
    header: FileHeader,
    frames: u64,
    truncated: bool,
    next: u64,
}

impl RecordingReader {
    /// Opens a recording and checks its header; a damaged last frame (from a crash while
    /// writing) is left out with a warning.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, RecordingError> {
        let path = path.as_ref().to_owned();
        let file = File::open(&path).map_err(io(&path, "open the recording"))?;
        let len = file
            .metadata()
            .map_err(io(&path, "read the recording's size"))?
            .len();
        let mut raw = [0u8; RECORDING_HEADER_SIZE];
        file.read_exact_at(&mut raw, 0).map_err(|source| {
            if source.kind() == std::io::ErrorKind::UnexpectedEof {
                RecordingError::NotARecording {
                    path: path.clone(),
                    found: format!("a {len}-byte file, shorter than the 128-byte header"),
                }
            } else {
                io(&path, "read the file header")(source)
            }
        })?;
        let header = FileHeader::from_bytes(&path, &raw)?;
        let record = (FRAME_HEADER_SIZE + header.geometry.payload_len()) as u64;
        let body = len - RECORDING_HEADER_SIZE as u64;
        let mut frames = body / record;
        let mut truncated = !body.is_multiple_of(record);
        if frames > 0 {
            // The last complete record may lack its header (crash between pixels and header).
            let mut h = [0u8; FRAME_HEADER_SIZE];
            file.read_exact_at(&mut h, RECORDING_HEADER_SIZE as u64 + (frames - 1) * record)
                .map_err(io(&path, "read the last frame header"))?;
            if FrameHeader::from_le_bytes(&h).magic != FRAME_HEADER_MAGIC {
                frames -= 1;
                truncated = true;
            }
        }
        if truncated {
            tracing::warn!(
                path = %path.display(),
                frames,
                "recording ends with an incomplete frame (the writer stopped mid-frame); skipping it"
            );
        }
        Ok(RecordingReader {
            path,
            file,
            header,
            frames,
            truncated,
            next: 0,
        })
    }

    /// The file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Camera name.
    pub fn camera(&self) -> &str {
        &self.header.camera
    }

    /// Geometry of every frame.
    pub fn geometry(&self) -> FrameGeometry {
        self.header.geometry
    }

    /// CLOCK_MONOTONIC time the recording was created, ns.
    pub fn created_ns(&self) -> u64 {
        self.header.created_ns
    }

    /// Complete frames.
    pub fn frames(&self) -> u64 {
        self.frames
    }

    /// Whether an incomplete last frame was left out.
    pub fn truncated(&self) -> bool {
        self.truncated
    }

    /// Index of the frame [`next_frame`](Self::next_frame) reads.
    pub fn position(&self) -> u64 {
        self.next
    }

    /// Moves to frame `index`.
    pub fn seek(&mut self, index: u64) {
        self.next = index;
    }

    /// Reads only the header of frame `index` (checked like [`read_frame`](Self::read_frame)
    /// checks it); `Ok(None)` past the last complete frame.
    pub fn read_header(&self, index: u64) -> Result<Option<FrameHeader>, RecordingError> {
        if index >= self.frames {
            return Ok(None);
        }
        let at = self.record_offset(index);
        let mut raw = [0u8; FRAME_HEADER_SIZE];
        self.file
            .read_exact_at(&mut raw, at)
            .map_err(io(&self.path, "read a frame header"))?;
        self.check_header(index, FrameHeader::from_le_bytes(&raw))
            .map(Some)
    }

    fn record_offset(&self, index: u64) -> u64 {
        RECORDING_HEADER_SIZE as u64
            + index * (FRAME_HEADER_SIZE + self.header.geometry.payload_len()) as u64
    }

    fn check_header(&self, index: u64, h: FrameHeader) -> Result<FrameHeader, RecordingError> {
        let g = self.header.geometry;
        let corrupt = |reason: String| RecordingError::Corrupt {
            path: self.path.clone(),
            frame: index,
            reason,
        };
        if !h.is_current() {
            return Err(corrupt(format!(
                "frame header magic {:#010x} version {}",
                h.magic, h.version
            )));
        }
        if (
            h.width,
            h.height,
            h.stride,
            h.pixel_format,
            h.payload_len as usize,
        ) != (
            g.width(),
            g.height(),
            g.stride(),
            g.format() as u32,
            g.payload_len(),
        ) {
            return Err(corrupt(format!(
                "frame header {h:?} disagrees with the file's {g}"
            )));
        }
        Ok(h)
    }

    /// Reads frame `index` into `out` (`stride · height` bytes) and returns its header;
    /// `Ok(None)` past the last complete frame.
    pub fn read_frame(
        &self,
        index: u64,
        out: &mut [u8],
    ) -> Result<Option<FrameHeader>, RecordingError> {
        if index >= self.frames {
            return Ok(None);
        }
        let g = self.header.geometry;
        if out.len() != g.payload_len() {
            return Err(RecordingError::Misuse {
                path: self.path.clone(),
                reason: format!(
                    "buffer has {} bytes, a frame has {}",
                    out.len(),
                    g.payload_len()
                ),
            });
        }
        let at = self.record_offset(index);
        let mut raw = [0u8; FRAME_HEADER_SIZE];
        self.file
            .read_exact_at(&mut raw, at)
            .map_err(io(&self.path, "read a frame header"))?;
        let h = self.check_header(index, FrameHeader::from_le_bytes(&raw))?;
        self.file
            .read_exact_at(out, at + FRAME_HEADER_SIZE as u64)
            .map_err(io(&self.path, "read frame pixels"))?;
        Ok(Some(h))
    }

    /// Reads the next frame (from 0, or where [`seek`](Self::seek) put it).
    pub fn next_frame(&mut self, out: &mut [u8]) -> Result<Option<FrameHeader>, RecordingError> {
        let h = self.read_frame(self.next, out)?;
        if h.is_some() {
            self.next += 1;
        }
        Ok(h)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn geometry() -> FrameGeometry {
        FrameGeometry::new(8, 4, PixelFormat::Gray8).unwrap()
    }

    fn header(seq: u64) -> FrameHeader {
        let g = geometry();
        FrameHeader {
            sequence: seq,
            width: g.width(),
            height: g.height(),
            stride: g.stride(),
            payload_len: g.payload_len() as u32,
            pixel_format: PixelFormat::Gray8 as u32,
            exposure_mid_ns: 1_000 + seq * 10,
            publish_ns: 2_000 + seq * 10,
            trigger_offset_ns: -7,
            camera_index: 2,
            ..FrameHeader::default()
        }
    }

    fn write(path: &Path, n: u64) {
        let mut w = RecordingWriter::create(path, "cam_a", geometry()).unwrap();
        for i in 0..n {
            w.write_frame(&header(i), &[i as u8; 32]).unwrap();
        }
        assert_eq!(w.finish().unwrap(), n);
    }

    #[test]
    fn round_trip_keeps_every_header_and_pixel() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.ocrec");
        write(&path, 5);
        let mut r = RecordingReader::open(&path).unwrap();
        assert_eq!(
            (r.camera(), r.geometry(), r.frames(), r.truncated()),
            ("cam_a", geometry(), 5, false)
        );
        let mut buf = [0u8; 32];
        for i in 0..5 {
            assert_eq!(r.next_frame(&mut buf).unwrap(), Some(header(i)));
            assert_eq!(buf, [i as u8; 32]);
        }
        assert_eq!(r.next_frame(&mut buf).unwrap(), None);
        assert_eq!(r.read_frame(3, &mut buf).unwrap(), Some(header(3)));
        // Never overwrites.
        assert!(RecordingWriter::create(&path, "cam_a", geometry()).is_err());
    }

    #[test]
    fn truncated_last_frame_is_skipped() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("t.ocrec");
        write(&path, 3);
        let full = std::fs::metadata(&path).unwrap().len();
        // Cut mid-way through frame 2's pixels.
        let f = OpenOptions::new().write(true).open(&path).unwrap();
        f.set_len(full - 10).unwrap();
        let mut r = RecordingReader::open(&path).unwrap();
        assert_eq!((r.frames(), r.truncated()), (2, true));
        let mut buf = [0u8; 32];
        assert_eq!(r.next_frame(&mut buf).unwrap(), Some(header(0)));
        assert_eq!(r.next_frame(&mut buf).unwrap(), Some(header(1)));
        assert_eq!(r.next_frame(&mut buf).unwrap(), None);
    }

    #[test]
    fn frame_without_header_is_skipped() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("h.ocrec");
        let mut w = RecordingWriter::create(&path, "cam_a", geometry()).unwrap();
        w.write_frame(&header(0), &[1; 32]).unwrap();
        // A crash after the pixels of frame 1, before its header.
        w.write_pixels(&[2; 32]).unwrap();
        drop(w);
        let r = RecordingReader::open(&path).unwrap();
        assert_eq!((r.frames(), r.truncated()), (1, true));
    }

    #[test]
    fn wrong_magic_names_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("not-a-recording.png");
        std::fs::write(&path, [0x89u8; 200]).unwrap();
        let e = RecordingReader::open(&path).unwrap_err();
        assert!(matches!(e, RecordingError::NotARecording { .. }));
        let msg = e.to_string();
        assert!(
            msg.contains("not-a-recording.png") && msg.contains("not an Ocellus recording"),
            "{msg}"
        );
        std::fs::write(&path, b"short").unwrap();
        let msg = RecordingReader::open(&path).unwrap_err().to_string();
        assert!(msg.contains("not-a-recording.png"), "{msg}");
        let missing = dir.path().join("missing.ocrec");
        let msg = RecordingReader::open(&missing).unwrap_err().to_string();
        assert!(msg.contains("missing.ocrec"), "{msg}");
    }

    #[test]
    fn writer_rejects_mismatched_frames() {
        let dir = tempfile::tempdir().unwrap();
        let mut w = RecordingWriter::create(dir.path().join("m.ocrec"), "c", geometry()).unwrap();
        assert!(w.write_pixels(&[0; 31]).is_err());
        assert!(w.commit_header(&header(0)).is_err());
        w.write_pixels(&[0; 32]).unwrap();
        let mut h = header(0);
        h.width = 9;
        assert!(w.commit_header(&h).is_err());
    }
}

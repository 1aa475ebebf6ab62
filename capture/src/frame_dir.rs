//! Directories of frame recordings (`docs/RECORDING.md`, "Raw frames of a session"): one
//! camera's frames may span several files, **segments**, when its capture process was
//! restarted — `<camera>.ocrec`, then `<camera>.1.ocrec`, `<camera>.2.ocrec`, … (a
//! recording is never overwritten, so each start of a capture process writes a new file).
//!
//! [`FrameStream`] reads the segments of one camera in order as one stream of frames;
//! [`open_dir`] finds every camera's segments in a directory. Segments are identified by
//! the camera name in their file header, not by their file name, and ordered by their
//! creation stamp (`created_ns`, CLOCK_MONOTONIC); consecutive segments must not overlap in
//! time (the first exposure stamp of a segment is later than the last of the previous one),
//! else opening fails naming both files.

use std::path::{Path, PathBuf};

use crate::recording::{RecordingError, RecordingReader};
use crate::transport::FrameGeometry;
use crate::wire::FrameHeader;

/// File extension of frame recordings.
pub const FRAME_EXTENSION: &str = "ocrec";

/// File name of segment `segment` of `camera`'s frames: `<camera>.ocrec` for the first
/// (segment 0), `<camera>.<segment>.ocrec` after it.
pub fn segment_file_name(camera: &str, segment: u32) -> String {
    if segment == 0 {
        format!("{camera}.{FRAME_EXTENSION}")
    } else {
        format!("{camera}.{segment}.{FRAME_EXTENSION}")
    }
}

/// The first segment file of `camera` in `dir` that does not exist yet, with its number:
/// where the next capture process of that camera records.
pub fn next_segment_path(dir: &Path, camera: &str) -> (u32, PathBuf) {
    let mut segment = 0;
    loop {
        let path = dir.join(segment_file_name(camera, segment));
        // `symlink_metadata`: a dangling link is "taken" too (create_new would refuse it).
        if std::fs::symlink_metadata(&path).is_err() {
            return (segment, path);
        }
        segment += 1;
    }
}

/// One camera's frames, from one or more segment files read in order.
#[derive(Debug)]
pub struct FrameStream {
    segments: Vec<RecordingReader>,
    /// Frames of the segments before each one (prefix sums), and the total last.
    starts: Vec<u64>,
    current: usize,
}

/// The exposure stamps of the first and last frame of `r`, or `None` when it has none.
fn stamp_range(r: &RecordingReader) -> Result<Option<(u64, u64)>, RecordingError> {
    if r.frames() == 0 {
        return Ok(None);
    }
    let first = r.read_header(0)?;
    let last = r.read_header(r.frames() - 1)?;
    Ok(first
        .zip(last)
        .map(|(a, b)| (a.exposure_mid_ns, b.exposure_mid_ns)))
}

impl FrameStream {
    /// Chains `segments` (at least one, all of the same camera and geometry) ordered by
    /// their creation stamp, then by path; checks that they do not overlap in time.
    pub fn new(mut segments: Vec<RecordingReader>) -> Result<Self, RecordingError> {
        segments.sort_by(|a, b| (a.created_ns(), a.path()).cmp(&(b.created_ns(), b.path())));
        let Some(first) = segments.first() else {
            return Err(RecordingError::Segment {
                path: PathBuf::new(),
                reason: "a frame stream needs at least one recording".to_owned(),
            });
        };
        let (camera, geometry) = (first.camera().to_owned(), first.geometry());
        let mut previous: Option<(&Path, u64)> = None;
        let mut starts = Vec::with_capacity(segments.len() + 1);
        let mut total = 0u64;
        for s in &segments {
            if s.camera() != camera || s.geometry() != geometry {
                return Err(RecordingError::Segment {
                    path: s.path().to_owned(),
                    reason: format!(
                        "camera {:?} {}, but {} is camera {camera:?} {geometry}: not segments of \
                         one stream",
                        s.camera(),
                        s.geometry(),
                        first.path().display()
                    ),
                });
            }
            if let Some((start, end)) = stamp_range(s)? {
                if let Some((prev_path, prev_end)) = previous
                    && start <= prev_end
                {
                    return Err(RecordingError::Segment {
                        path: s.path().to_owned(),
                        reason: format!(
                            "its first frame (exposure {start} ns) is not after the last of \
                                 {} ({prev_end} ns), recorded before it: two recordings of camera \
                                 {camera:?} overlap in time",
                            prev_path.display()
                        ),
                    });
                }
                previous = Some((s.path(), end));
            }
            starts.push(total);
            total += s.frames();
        }
        starts.push(total);
        Ok(FrameStream {
            segments,
            starts,
            current: 0,
        })
    }

    /// The segment the last frame [`next_frame`](Self::next_frame) returned came from
    /// (index into [`segments`](Self::segments)).
    pub fn current_segment(&self) -> usize {
        self.current.min(self.segments.len() - 1)
    }

    /// A stream of the one recording at `path`.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, RecordingError> {
        Ok(RecordingReader::open(path)?.into())
    }

    /// Camera name.
    pub fn camera(&self) -> &str {
        self.segments[0].camera()
    }

    /// Geometry of every frame.
    pub fn geometry(&self) -> FrameGeometry {
        self.segments[0].geometry()
    }

    /// The segments, in order.
    pub fn segments(&self) -> &[RecordingReader] {
        &self.segments
    }

    /// The segment [`next_frame`](Self::next_frame) reads from (the last one at the end).
    pub fn path(&self) -> &Path {
        self.segments[self.current.min(self.segments.len() - 1)].path()
    }

    /// Complete frames of all segments.
    pub fn frames(&self) -> u64 {
        self.starts[self.segments.len()]
    }

    /// Whether an incomplete last frame was left out of some segment (a capture process
    /// killed mid-frame, which is what ends a segment before a restart).
    pub fn truncated(&self) -> bool {
        self.segments.iter().any(RecordingReader::truncated)
    }

    /// Reads frame `index` of the whole stream into `out`; `Ok(None)` past the end.
    pub fn read_frame(
        &self,
        index: u64,
        out: &mut [u8],
    ) -> Result<Option<FrameHeader>, RecordingError> {
        // starts[i] ≤ index < starts[i + 1] for the segment holding it.
        let i = self.starts.partition_point(|&s| s <= index);
        if i == 0 || i > self.segments.len() {
            return Ok(None);
        }
        self.segments[i - 1].read_frame(index - self.starts[i - 1], out)
    }

    /// Reads only the header of frame `index` of the whole stream; `Ok(None)` past the end.
    pub fn read_header(&self, index: u64) -> Result<Option<FrameHeader>, RecordingError> {
        let i = self.starts.partition_point(|&s| s <= index);
        if i == 0 || i > self.segments.len() {
            return Ok(None);
        }
        self.segments[i - 1].read_header(index - self.starts[i - 1])
    }

    /// Reads the next frame, moving on to the next segment at the end of one.
    pub fn next_frame(&mut self, out: &mut [u8]) -> Result<Option<FrameHeader>, RecordingError> {
        while let Some(s) = self.segments.get_mut(self.current) {
            if let Some(h) = s.next_frame(out)? {
                return Ok(Some(h));
            }
            self.current += 1;
        }
        Ok(None)
    }
}

impl From<RecordingReader> for FrameStream {
    /// The stream of one recording.
    fn from(reader: RecordingReader) -> Self {
        let frames = reader.frames();
        FrameStream {
            segments: vec![reader],
            starts: vec![0, frames],
            current: 0,
        }
    }
}

/// The frames of `camera` in the directory `dir` (its segments chained), or an error
/// naming the directory and the cameras it has.
pub fn open_camera(dir: &Path, camera: &str) -> Result<FrameStream, RecordingError> {
    let streams = open_dir(dir)?;
    let have: Vec<String> = streams.iter().map(|s| s.camera().to_owned()).collect();
    streams
        .into_iter()
        .find(|s| s.camera() == camera)
        .ok_or_else(|| RecordingError::Segment {
            path: dir.to_owned(),
            reason: format!("no frame recording of camera {camera:?} (it has {have:?})"),
        })
}

/// Opens every frame recording in `dir` and chains each camera's segments into one
/// [`FrameStream`]; streams sorted by camera name. Files that are not frame recordings
/// (notes, a rig file, a segment whose process died before writing its header) are
/// skipped; a damaged recording is an error naming it.
pub fn open_dir(dir: &Path) -> Result<Vec<FrameStream>, RecordingError> {
    let entries = std::fs::read_dir(dir).map_err(|source| RecordingError::Io {
        path: dir.to_owned(),
        operation: "list the directory of frame recordings",
        source,
    })?;
    let mut paths: Vec<PathBuf> = entries
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| p.is_file())
        .collect();
    paths.sort();
    let mut by_camera: Vec<(String, Vec<RecordingReader>)> = Vec::new();
    for p in paths {
        let reader = match RecordingReader::open(&p) {
            Ok(r) => r,
            Err(RecordingError::NotARecording { .. }) => {
                tracing::debug!(path = %p.display(), "not a frame recording; skipped");
                continue;
            }
            Err(e) => return Err(e),
        };
        let name = reader.camera().to_owned();
        match by_camera.iter_mut().find(|(n, _)| *n == name) {
            Some((_, v)) => v.push(reader),
            None => by_camera.push((name, vec![reader])),
        }
    }
    by_camera.sort_by(|a, b| a.0.cmp(&b.0));
    by_camera
        .into_iter()
        .map(|(_, segments)| FrameStream::new(segments))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::image::PixelFormat;
    use crate::recording::RecordingWriter;

    fn geometry() -> FrameGeometry {
        FrameGeometry::new(4, 2, PixelFormat::Gray8).unwrap()
    }

    fn header(seq: u64, exposure: u64) -> FrameHeader {
        FrameHeader {
            sequence: seq,
            width: 4,
            height: 2,
            stride: 4,
            payload_len: 8,
            pixel_format: PixelFormat::Gray8 as u32,
            exposure_mid_ns: exposure,
            publish_ns: exposure + 5,
            ..FrameHeader::default()
        }
    }

    /// Writes `stamps` as a new segment of `camera` in `dir`, frame pixels = its stamp.
    fn segment(dir: &Path, camera: &str, stamps: &[u64]) -> PathBuf {
        let (_, path) = next_segment_path(dir, camera);
        let mut w = RecordingWriter::create(&path, camera, geometry()).unwrap();
        for (i, &t) in stamps.iter().enumerate() {
            w.write_frame(&header(i as u64, t), &[t as u8; 8]).unwrap();
        }
        w.finish().unwrap();
        path
    }

    #[test]
    fn segment_names_count_up_and_never_reuse_a_file() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(segment_file_name("cam0", 0), "cam0.ocrec");
        assert_eq!(segment_file_name("cam0", 2), "cam0.2.ocrec");
        assert_eq!(next_segment_path(dir.path(), "cam0").0, 0);
        segment(dir.path(), "cam0", &[10]);
        assert_eq!(
            next_segment_path(dir.path(), "cam0"),
            (1, dir.path().join("cam0.1.ocrec"))
        );
        // Another camera's files do not count.
        assert_eq!(next_segment_path(dir.path(), "cam1").0, 0);
    }

    #[test]
    fn segments_of_a_camera_read_as_one_stream_in_order() {
        let dir = tempfile::tempdir().unwrap();
        segment(dir.path(), "cam0", &[10, 20, 30]);
        segment(dir.path(), "cam1", &[11, 21]);
        // A capture process that died before its first frame, then a restart.
        segment(dir.path(), "cam0", &[]);
        segment(dir.path(), "cam0", &[60, 70]);
        std::fs::write(dir.path().join("notes.txt"), "not a recording").unwrap();
        std::fs::write(dir.path().join("cam0.9.ocrec"), b"").unwrap();
        let mut streams = open_dir(dir.path()).unwrap();
        assert_eq!(streams.len(), 2);
        let s = &mut streams[0];
        assert_eq!((s.camera(), s.frames(), s.segments().len()), ("cam0", 5, 3));
        let mut buf = [0u8; 8];
        let mut got = Vec::new();
        while let Some(h) = s.next_frame(&mut buf).unwrap() {
            assert_eq!(buf, [h.exposure_mid_ns as u8; 8]);
            got.push(h.exposure_mid_ns);
        }
        assert_eq!(got, [10, 20, 30, 60, 70]);
        assert_eq!(s.path(), dir.path().join("cam0.2.ocrec"));
        let at = |i| {
            s.read_frame(i, &mut [0u8; 8])
                .unwrap()
                .map(|h| h.exposure_mid_ns)
        };
        assert_eq!(
            (at(0), at(2), at(3), at(4), at(5)),
            (Some(10), Some(30), Some(60), Some(70), None)
        );
        assert_eq!(streams[1].frames(), 2);
    }

    #[test]
    fn overlapping_segments_are_refused_naming_both_files() {
        let dir = tempfile::tempdir().unwrap();
        let a = segment(dir.path(), "cam0", &[10, 20, 30]);
        let b = segment(dir.path(), "cam0", &[25, 40]);
        let e = open_dir(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains(&*b.to_string_lossy())
                && e.contains(&*a.to_string_lossy())
                && e.contains("overlap"),
            "{e}"
        );
    }

    #[test]
    fn segments_of_another_geometry_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        segment(dir.path(), "cam0", &[10]);
        let g = FrameGeometry::new(2, 2, PixelFormat::Gray8).unwrap();
        let other = dir.path().join("cam0.1.ocrec");
        RecordingWriter::create(&other, "cam0", g)
            .unwrap()
            .finish()
            .unwrap();
        let e = open_dir(dir.path()).unwrap_err().to_string();
        assert!(
            e.contains("cam0.1.ocrec") && e.contains("not segments"),
            "{e}"
        );
    }
}

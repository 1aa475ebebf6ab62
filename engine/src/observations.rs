//! Streaming reader of the 2-D observation CSV `frame,camera,x,y` shared by
//! `ocellus triangulate` and `ocellus calibrate`.
//!
//! One row per detection: `frame` a non-negative integer, `camera` a `name` of the
//! calibration file, `x, y` raw (distorted) pixels, OpenCV convention. Rows of one frame
//! must be contiguous (frames may come in any order); the reader holds one frame at a time,
//! so memory does not grow with the file. Every error names the file and the 1-based line.

use std::collections::{HashMap, HashSet};
use std::fs::File;
use std::io::{BufReader, Read};
use std::path::{Path, PathBuf};

use nalgebra::Point2;

/// The header every observation file starts with.
pub const OBSERVATION_HEADER: [&str; 4] = ["frame", "camera", "x", "y"];

/// The longest line an observation file may have (a row is ~40 bytes). A longer one is
/// an error, not a reason to keep reading: `--points /dev/zero` used to grow to 2 GB
/// and abort.
pub const MAX_LINE_BYTES: usize = 64 * 1024;

/// A reader that fails once a line runs longer than [`MAX_LINE_BYTES`].
#[derive(Debug)]
pub struct LineBound<R> {
    inner: R,
    since_newline: usize,
}

impl<R: Read> Read for LineBound<R> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let n = self.inner.read(buf)?;
        // The line running into this read continues the one from the last read.
        let mut segments = buf[..n].split(|&b| b == b'\n');
        let mut current = self.since_newline + segments.next().map_or(0, <[u8]>::len);
        let mut longest = current;
        for segment in segments {
            current = segment.len();
            longest = longest.max(current);
        }
        self.since_newline = current;
        if longest > MAX_LINE_BYTES {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("a line longer than {MAX_LINE_BYTES} bytes: not an observation CSV"),
            ));
        }
        Ok(n)
    }
}

/// An observation file being read ([`ObservationReader::open`]).
pub type FileObservations = ObservationReader<LineBound<BufReader<File>>>;

/// Why an observation file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum ObservationError {
    /// The file could not be opened or read.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The header is wrong (or the file is empty).
    #[error("{path}: line 1: header must be `frame,camera,x,y`, found `{found}`")]
    Header {
        /// The file.
        path: PathBuf,
        /// What the header was.
        found: String,
    },
    /// A row could not be parsed.
    #[error("{path}: line {line}: {reason}")]
    Row {
        /// The file.
        path: PathBuf,
        /// 1-based line number.
        line: u64,
        /// What is wrong.
        reason: String,
    },
}

/// One frame's observations: per camera (calibration order) the raw pixels, in file order.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ObservationFrame {
    /// The frame number.
    pub frame: u64,
    /// The last line of the file that belongs to this frame (for error messages).
    pub last_line: u64,
    /// Per camera, the detections.
    pub per_camera: Vec<Vec<Point2<f64>>>,
}

impl ObservationFrame {
    /// An empty frame for `cameras` cameras.
    pub fn new(cameras: usize) -> Self {
        ObservationFrame {
            frame: 0,
            last_line: 0,
            per_camera: vec![Vec::new(); cameras],
        }
    }

    fn clear(&mut self, cameras: usize) {
        self.per_camera.resize(cameras, Vec::new());
        for d in &mut self.per_camera {
            d.clear();
        }
    }
}

/// A row read ahead: the first row of the next frame.
#[derive(Debug, Clone, Copy)]
struct Pending {
    frame: u64,
    camera: usize,
    pixel: Point2<f64>,
    line: u64,
}

/// Reads an observation CSV frame by frame.
pub struct ObservationReader<R: Read> {
    path: PathBuf,
    calibration: PathBuf,
    names: HashMap<String, usize>,
    camera_list: String,
    reader: csv::Reader<R>,
    record: csv::StringRecord,
    line: u64,
    header_seen: bool,
    pending: Option<Pending>,
    done_frames: HashSet<u64>,
    observations: u64,
    bytes_total: Option<u64>,
}

impl ObservationReader<LineBound<BufReader<File>>> {
    /// Opens `path`; `cameras` are the calibration's camera names in order and
    /// `calibration` the calibration file (both for messages and camera lookup).
    pub fn open(
        path: &Path,
        calibration: &Path,
        cameras: &[&str],
    ) -> Result<Self, ObservationError> {
        let file = File::open(path).map_err(|source| ObservationError::Io {
            path: path.to_owned(),
            source,
        })?;
        let len = file.metadata().ok().map(|m| m.len());
        let input = LineBound {
            inner: BufReader::new(file),
            since_newline: 0,
        };
        let mut r = Self::from_reader(input, path, calibration, cameras);
        r.bytes_total = len;
        Ok(r)
    }
}

impl<R: Read> ObservationReader<R> {
    /// Reads from `input`; `path` names it in errors.
    pub fn from_reader(input: R, path: &Path, calibration: &Path, cameras: &[&str]) -> Self {
        let reader = csv::ReaderBuilder::new()
            .has_headers(false)
            .trim(csv::Trim::All)
            .flexible(true)
            .from_reader(input);
        ObservationReader {
            path: path.to_owned(),
            calibration: calibration.to_owned(),
            names: cameras
                .iter()
                .enumerate()
                .map(|(i, n)| ((*n).to_owned(), i))
                .collect(),
            camera_list: cameras.join(", "),
            reader,
            record: csv::StringRecord::new(),
            line: 0,
            header_seen: false,
            pending: None,
            done_frames: HashSet::new(),
            observations: 0,
            bytes_total: None,
        }
    }

    /// The file being read.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Observation rows read so far.
    pub fn observations(&self) -> u64 {
        self.observations
    }

    /// `(bytes read, file size)` when the size is known, for progress bars.
    pub fn progress(&self) -> Option<(u64, u64)> {
        self.bytes_total
            .map(|t| (self.reader.position().byte().min(t), t))
    }

    fn row_err(&self, line: u64, reason: String) -> ObservationError {
        ObservationError::Row {
            path: self.path.clone(),
            line,
            reason,
        }
    }

    /// Reads the next row; `None` at the end of the file.
    fn next_row(&mut self) -> Result<Option<Pending>, ObservationError> {
        loop {
            let more = self
                .reader
                .read_record(&mut self.record)
                .map_err(|e| self.row_err(self.line + 1, format!("cannot read CSV: {e}")))?;
            if !more {
                if !self.header_seen {
                    return Err(ObservationError::Header {
                        path: self.path.clone(),
                        found: String::new(),
                    });
                }
                return Ok(None);
            }
            self.line = self.record.position().map_or(self.line + 1, |p| p.line());
            let line = self.line;
            if !self.header_seen {
                self.header_seen = true;
                let fields: Vec<&str> = self.record.iter().collect();
                if fields != OBSERVATION_HEADER {
                    return Err(ObservationError::Header {
                        path: self.path.clone(),
                        found: fields.join(","),
                    });
                }
                continue;
            }
            let record = &self.record;
            if record.len() != 4 {
                return Err(
                    self.row_err(line, format!("expected 4 fields, found {}", record.len()))
                );
            }
            let Ok(frame) = record[0].parse::<u64>() else {
                return Err(self.row_err(
                    line,
                    format!("frame `{}` is not a non-negative integer", &record[0]),
                ));
            };
            let Some(camera) = self.names.get(&record[1]).copied() else {
                return Err(self.row_err(
                    line,
                    format!(
                        "camera `{}` is not in {} (cameras: {})",
                        &record[1],
                        self.calibration.display(),
                        self.camera_list
                    ),
                ));
            };
            let mut xy = [0.0; 2];
            for (k, what) in [(2, "x"), (3, "y")] {
                let Ok(v) = record[k].parse::<f64>() else {
                    return Err(
                        self.row_err(line, format!("{what} `{}` is not a number", &record[k]))
                    );
                };
                if !v.is_finite() {
                    return Err(self.row_err(line, format!("{what} = {v} is not finite")));
                }
                xy[k - 2] = v;
            }
            self.observations += 1;
            return Ok(Some(Pending {
                frame,
                camera,
                pixel: Point2::new(xy[0], xy[1]),
                line,
            }));
        }
    }

    /// Fills `out` with the next frame (its buffers are reused); `Ok(false)` at the end of
    /// the file.
    pub fn next_frame(&mut self, out: &mut ObservationFrame) -> Result<bool, ObservationError> {
        out.clear(self.names.len());
        let first = match self.pending.take() {
            Some(p) => p,
            None => match self.next_row()? {
                Some(p) => p,
                None => return Ok(false),
            },
        };
        if !self.done_frames.insert(first.frame) {
            return Err(self.row_err(
                first.line,
                format!(
                    "frame {} appeared earlier: rows of one frame must be contiguous",
                    first.frame
                ),
            ));
        }
        out.frame = first.frame;
        out.last_line = first.line;
        out.per_camera[first.camera].push(first.pixel);
        while let Some(p) = self.next_row()? {
            if p.frame != first.frame {
                self.pending = Some(p);
                break;
            }
            out.per_camera[p.camera].push(p.pixel);
            out.last_line = p.line;
        }
        Ok(true)
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn an_endless_line_is_an_error_not_a_growing_buffer() {
        // `--points /dev/zero`: no newline ever comes.
        let input = LineBound {
            inner: std::io::repeat(0).take(16 << 20),
            since_newline: 0,
        };
        let mut r =
            ObservationReader::from_reader(input, Path::new("zero"), Path::new("c.toml"), &["a"]);
        let mut f = ObservationFrame::default();
        let e = r.next_frame(&mut f).unwrap_err().to_string();
        assert!(e.contains("zero") && e.contains("longer than"), "{e}");
        // Long lines that end are fine up to the bound, in any chunking.
        let ok = format!("frame,camera,x,y\n#{}\n", "x".repeat(MAX_LINE_BYTES - 2));
        let mut bounded = LineBound {
            inner: ok.as_bytes(),
            since_newline: 0,
        };
        let mut sink = Vec::new();
        std::io::copy(&mut bounded, &mut sink).unwrap();
    }

    use super::*;

    fn reader(text: &str) -> ObservationReader<&[u8]> {
        ObservationReader::from_reader(
            text.as_bytes(),
            Path::new("obs.csv"),
            Path::new("calib.toml"),
            &["a", "b"],
        )
    }

    fn frames(text: &str) -> Result<Vec<ObservationFrame>, ObservationError> {
        let mut r = reader(text);
        let mut out = Vec::new();
        let mut f = ObservationFrame::new(2);
        while r.next_frame(&mut f)? {
            out.push(f.clone());
        }
        Ok(out)
    }

    #[test]
    fn groups_contiguous_rows_by_frame() {
        let f = frames("frame,camera,x,y\n3,a,1,2\n3,b,3,4\n3,a,5,6\n1,b,7,8\n").unwrap();
        assert_eq!(f.len(), 2);
        assert_eq!((f[0].frame, f[0].last_line), (3, 4));
        assert_eq!(
            f[0].per_camera[0],
            vec![Point2::new(1.0, 2.0), Point2::new(5.0, 6.0)]
        );
        assert_eq!(f[0].per_camera[1], vec![Point2::new(3.0, 4.0)]);
        assert_eq!((f[1].frame, f[1].per_camera[0].len()), (1, 0));
    }

    #[test]
    fn errors_name_the_line() {
        let cases = [
            ("", "line 1: header"),
            ("frame,cam,x,y\n", "line 1: header"),
            ("frame,camera,x,y\n0,a,1\n", "line 2: expected 4 fields"),
            ("frame,camera,x,y\n-1,a,1,2\n", "line 2: frame `-1`"),
            (
                "frame,camera,x,y\n0,c,1,2\n",
                "line 2: camera `c` is not in calib.toml",
            ),
            ("frame,camera,x,y\n0,a,1,2\n0,b,inf,2\n", "line 3: x = inf"),
            (
                "frame,camera,x,y\n0,a,1,2\n1,a,1,2\n0,b,1,2\n",
                "line 4: frame 0 appeared",
            ),
        ];
        for (text, want) in cases {
            let e = frames(text).unwrap_err().to_string();
            assert!(e.contains(want), "{text:?}: {e}");
        }
    }
}

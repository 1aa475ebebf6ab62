//! [`SessionRecording`]: opening a session directory and streaming its records.

use std::fs::File;
use std::io::{BufReader, Read as _, Seek as _, SeekFrom};
use std::path::{Path, PathBuf};

use nalgebra::Point2;
use ocellus_triangulate::calibration_file::Calibration;
use ocellus_triangulate::camera::CameraModel;

use super::format::{self, Cursor, FileHeader, HeaderProblem};
use super::settings::{SESSION_FORMAT, SESSION_VERSION, SessionFile};
use super::{CALIBRATION_FILE, DETECTIONS_FILE, SESSION_FILE, SessionError, io};
use crate::fusion::stage::StageConfig;
use crate::wire::TracksMessage;

/// How the records of a detections file end.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Tail {
    /// The recorder finished: an end record closes the file.
    Clean {
        /// Frame sets written (as the end record says).
        records: u64,
        /// Frame sets the recorder dropped in all.
        dropped: u64,
        /// Of which after the last written record.
        dropped_after_last: u64,
    },
    /// The records end at a record boundary but without an end record: the recorder was
    /// stopped between two records (a crash, or the process was killed).
    Unfinished {
        /// Frame sets read.
        records: u64,
    },
    /// The last record is incomplete (cut short, torn, or zeroed by a crash while it was
    /// written); it is left out and everything before it is kept.
    Truncated {
        /// Complete frame sets read before it.
        records: u64,
        /// Byte offset of the incomplete record.
        offset: u64,
        /// Bytes of it present.
        bytes: u64,
    },
}

impl std::fmt::Display for Tail {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Tail::Clean {
                records,
                dropped,
                dropped_after_last,
            } => write!(
                f,
                "complete: {records} frame sets, {dropped} dropped by the recorder \
                 ({dropped_after_last} after the last record)"
            ),
            Tail::Unfinished { records } => write!(
                f,
                "{records} frame sets; no end record (the recorder did not finish: crash or kill)"
            ),
            Tail::Truncated {
                records,
                offset,
                bytes,
            } => write!(
                f,
                "{records} frame sets; the record at byte {offset} is incomplete ({bytes} bytes, \
                 the writer stopped: a crash or a full disk) and was left out"
            ),
        }
    }
}

/// One recorded frame set.
#[derive(Debug, Clone)]
pub struct RecordedSet {
    /// Index of the record in the file (0 = first).
    pub record: u64,
    /// Byte offset of the record.
    pub offset: u64,
    /// Frame sets the recorder dropped between the previous record and this one.
    pub dropped_before: u64,
    /// The stamp the pipeline fused the set at, ns.
    pub t_ns: u64,
    /// Raw-pixel detections per camera, `cam_N` order.
    pub detections: Vec<Vec<Point2<f64>>>,
    /// The message the live stage published for the set.
    pub live: TracksMessage,
}

impl RecordedSet {
    /// An empty set for `cameras` cameras (buffers reused by [`RecordReader::next_set`]).
    pub fn new(cameras: usize) -> Self {
        RecordedSet {
            record: 0,
            offset: 0,
            dropped_before: 0,
            t_ns: 0,
            detections: vec![Vec::new(); cameras],
            live: TracksMessage::default(),
        }
    }
}

/// An opened, cross-checked session directory.
#[derive(Debug, Clone)]
pub struct SessionRecording {
    dir: PathBuf,
    session: SessionFile,
    stage: StageConfig,
    calibration: Calibration,
    header: FileHeader,
}

fn not_a_recording(path: &Path, reason: impl Into<String>) -> SessionError {
    SessionError::NotARecording {
        path: path.to_owned(),
        reason: reason.into(),
    }
}

impl SessionRecording {
    /// Opens the session in `dir`: reads `session.toml` and `calibration.toml`, checks the
    /// detections file's header, and checks that the three agree on the cameras.
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, SessionError> {
        let dir = dir.as_ref().to_owned();
        if !dir.is_dir() {
            return Err(not_a_recording(
                &dir,
                if dir.exists() {
                    "a session recording is a directory (calibration.toml, session.toml, \
                     detections.ocdet); this is a file"
                } else {
                    "no such directory"
                },
            ));
        }
        let session_path = dir.join(SESSION_FILE);
        let text = match ocellus_files::read_bounded(&session_path, ocellus_files::MAX_CONFIG_BYTES)
        {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                return Err(not_a_recording(&dir, format!("no {SESSION_FILE}")));
            }
            Err(e) => return Err(io(&session_path, "read")(e)),
        };
        let session: SessionFile = toml::from_str(&text).map_err(|e| SessionError::Settings {
            path: session_path.clone(),
            message: e.to_string(),
        })?;
        if session.format != SESSION_FORMAT {
            return Err(not_a_recording(
                &session_path,
                format!("format = {:?}, expected {SESSION_FORMAT:?}", session.format),
            ));
        }
        if session.version != SESSION_VERSION {
            return Err(SessionError::Version {
                path: session_path,
                what: "session.toml",
                version: session.version,
                supported: SESSION_VERSION,
            });
        }
        let cal_path = dir.join(CALIBRATION_FILE);
        if !cal_path.exists() {
            return Err(not_a_recording(&dir, format!("no {CALIBRATION_FILE}")));
        }
        let calibration = Calibration::load(&cal_path).map_err(Box::new)?;
        let stage = session.stage_config();
        let names: Vec<&str> = calibration.cameras.iter().map(|c| c.name()).collect();
        if stage
            .cameras
            .iter()
            .map(String::as_str)
            .ne(names.iter().copied())
        {
            return Err(SessionError::Cameras {
                path: session_path,
                reason: format!(
                    "stage.cameras = {:?}, but {} has cameras {names:?}",
                    stage.cameras,
                    cal_path.display()
                ),
            });
        }
        let det_path = dir.join(DETECTIONS_FILE);
        let header = read_header(&det_path)?;
        if header.cameras as usize != names.len() {
            return Err(SessionError::Cameras {
                path: det_path,
                reason: format!(
                    "the file header says {} cameras, {} lists {}",
                    header.cameras,
                    SESSION_FILE,
                    names.len()
                ),
            });
        }
        if header.period_ns != stage.period_ns {
            return Err(SessionError::Header {
                path: det_path,
                field: "period_ns",
                value: format!(
                    "{} ({} says {})",
                    header.period_ns, SESSION_FILE, stage.period_ns
                ),
            });
        }
        Ok(SessionRecording {
            dir,
            session,
            stage,
            calibration,
            header,
        })
    }

    /// The session directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The stage (and pipeline) settings of the recorded run.
    pub fn stage(&self) -> &StageConfig {
        &self.stage
    }

    /// `session.toml` as read.
    pub fn session(&self) -> &SessionFile {
        &self.session
    }

    /// The calibration the live run used.
    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }

    /// The rig's cameras.
    pub fn cameras(&self) -> &[CameraModel] {
        &self.calibration.cameras
    }

    /// Trigger rate, Hz.
    pub fn rate_hz(&self) -> f64 {
        1e9 / self.header.period_ns as f64
    }

    /// Path of the detections file.
    pub fn detections_path(&self) -> PathBuf {
        self.dir.join(DETECTIONS_FILE)
    }

    /// A reader positioned at the first record.
    pub fn records(&self) -> Result<RecordReader, SessionError> {
        RecordReader::open(self.detections_path(), self.header.cameras as usize)
    }
}

fn read_header(path: &Path) -> Result<FileHeader, SessionError> {
    let mut f = match File::open(path) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(not_a_recording(
                path.parent().unwrap_or(path),
                format!("no {DETECTIONS_FILE}"),
            ));
        }
        Err(e) => return Err(io(path, "open")(e)),
    };
    let mut raw = [0u8; format::FILE_HEADER_SIZE];
    let mut got = 0;
    while got < raw.len() {
        match f.read(&mut raw[got..]) {
            Ok(0) => break,
            Ok(n) => got += n,
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
            Err(e) => return Err(io(path, "read the file header")(e)),
        }
    }
    if got < raw.len() {
        return Err(not_a_recording(
            path,
            format!(
                "a {got}-byte file, shorter than the {}-byte detections header",
                format::FILE_HEADER_SIZE
            ),
        ));
    }
    FileHeader::from_bytes(&raw).map_err(|p| match p {
        HeaderProblem::Magic(m) => not_a_recording(
            path,
            format!(
                "first bytes {:?}, expected \"OCDETREC\"",
                String::from_utf8_lossy(&m)
            ),
        ),
        HeaderProblem::Version(version) => SessionError::Version {
            path: path.to_owned(),
            what: "detections file",
            version,
            supported: format::DETECTIONS_VERSION,
        },
        HeaderProblem::Field(field, value) => SessionError::Header {
            path: path.to_owned(),
            field,
            value: value.to_string(),
        },
    })
}

/// Streams the records of a detections file; see [`RecordReader::next_set`].
#[derive(Debug)]
pub struct RecordReader {
    path: PathBuf,
    file: BufReader<File>,
    len: u64,
    offset: u64,
    cameras: usize,
    next_record: u64,
    buf: Vec<u8>,
    tail: Option<Tail>,
}

impl RecordReader {
    fn open(path: PathBuf, cameras: usize) -> Result<Self, SessionError> {
        let f = File::open(&path).map_err(io(&path, "open"))?;
        let len = f.metadata().map_err(io(&path, "read the size of"))?.len();
        let mut file = BufReader::with_capacity(1 << 16, f);
        file.seek(SeekFrom::Start(format::FILE_HEADER_SIZE as u64))
            .map_err(io(&path, "seek in"))?;
        Ok(RecordReader {
            path,
            file,
            len,
            offset: format::FILE_HEADER_SIZE as u64,
            cameras,
            next_record: 0,
            buf: Vec::new(),
            tail: None,
        })
    }

    /// `(bytes read, file size)`, for a progress bar.
    pub fn position(&self) -> (u64, u64) {
        (self.offset, self.len)
    }

    /// The detections file.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// How the file ended, once [`RecordReader::next_set`] has returned `false`.
    pub fn tail(&self) -> Option<&Tail> {
        self.tail.as_ref()
    }

    /// Frame-set records read so far.
    pub fn records_read(&self) -> u64 {
        self.next_record
    }

    fn corrupt(&self, reason: impl Into<String>) -> SessionError {
        SessionError::Corrupt {
            path: self.path.clone(),
            record: self.next_record,
            offset: self.offset,
            reason: reason.into(),
        }
    }

    fn truncated(&mut self) -> Result<bool, SessionError> {
        let tail = Tail::Truncated {
            records: self.next_record,
            offset: self.offset,
            bytes: self.len - self.offset,
        };
        tracing::warn!(path = %self.path.display(), "{tail}");
        self.tail = Some(tail);
        Ok(false)
    }

    /// Reads bytes `start..end` of the current record into `buf[start..end]`.
    fn read_into(&mut self, start: usize, end: usize) -> Result<(), SessionError> {
        self.buf.resize(end, 0);
        let path = self.path.clone();
        self.file
            .read_exact(&mut self.buf[start..end])
            .map_err(io(&path, "read a record of"))
    }

    /// Whether everything after the (zero) record prefix just read to the end of the file
    /// is zero too: a crash after the file was extended but before the data reached it.
    fn rest_is_zero(&mut self) -> Result<bool, SessionError> {
        let rest = self.len - self.offset - format::RECORD_PREFIX as u64;
        if rest > format::max_set_body(self.cameras) as u64 {
            return Ok(false);
        }
        let start = format::RECORD_PREFIX;
        self.read_into(start, start + rest as usize)?;
        Ok(self.buf.iter().all(|&b| b == 0))
    }

    /// Reads the next frame set into `out`. Returns `false` at the end of the records
    /// (then [`RecordReader::tail`] says how they ended); an incomplete last record is
    /// reported there, damage before the end of the file is an error.
    pub fn next_set(&mut self, out: &mut RecordedSet) -> Result<bool, SessionError> {
        if self.tail.is_some() {
            return Ok(false);
        }
        let left = self.len - self.offset;
        if left == 0 {
            let tail = Tail::Unfinished {
                records: self.next_record,
            };
            tracing::warn!(path = %self.path.display(), "{tail}");
            self.tail = Some(tail);
            return Ok(false);
        }
        if left < format::RECORD_PREFIX as u64 {
            return self.truncated();
        }
        self.read_into(0, format::RECORD_PREFIX)?;
        let mut magic = [0u8; 4];
        magic.copy_from_slice(&self.buf[0..4]);
        let body_len = u32::from_le_bytes([self.buf[4], self.buf[5], self.buf[6], self.buf[7]]);
        let is_set = magic == format::SET_MAGIC;
        if !is_set && magic != format::END_MAGIC {
            let zero_prefix = self.buf.iter().all(|&b| b == 0);
            if zero_prefix && self.rest_is_zero()? {
                return self.truncated();
            }
            return Err(self.corrupt(format!(
                "bad record magic {:?} (expected \"OCDS\" or \"OCDE\")",
                String::from_utf8_lossy(&magic)
            )));
        }
        let body_len = body_len as usize;
        let limit = if is_set {
            format::max_set_body(self.cameras)
        } else {
            format::END_BODY_SIZE
        };
        if body_len > limit || (!is_set && body_len != format::END_BODY_SIZE) {
            return Err(self.corrupt(format!(
                "record length {body_len} is impossible (at most {limit})"
            )));
        }
        let total = format::RECORD_PREFIX + body_len + format::RECORD_SUFFIX;
        if (total as u64) > left {
            return self.truncated();
        }
        self.read_into(format::RECORD_PREFIX, total)?;
        if !format::crc_matches(&self.buf) {
            if total as u64 == left {
                // The last record of the file, torn by a crash mid-write.
                return self.truncated();
            }
            return Err(self.corrupt("checksum mismatch"));
        }
        let body = &self.buf[format::RECORD_PREFIX..format::RECORD_PREFIX + body_len];
        if !is_set {
            let mut c = Cursor::new(body);
            let (records, dropped, dropped_after_last) = (
                c.u64().unwrap_or(0),
                c.u64().unwrap_or(0),
                c.u64().unwrap_or(0),
            );
            if records != self.next_record {
                return Err(self.corrupt(format!(
                    "end record counts {records} frame sets, the file holds {}",
                    self.next_record
                )));
            }
            if total as u64 != left {
                return Err(self.corrupt(format!(
                    "{} bytes follow the end record",
                    left - total as u64
                )));
            }
            self.offset += total as u64;
            self.tail = Some(Tail::Clean {
                records,
                dropped,
                dropped_after_last,
            });
            return Ok(false);
        }
        let decoded = decode_set(body, self.cameras, self.next_record, out);
        if let Err(reason) = decoded {
            return Err(self.corrupt(reason));
        }
        out.offset = self.offset;
        self.offset += total as u64;
        self.next_record += 1;
        Ok(true)
    }
}

fn decode_set(
    body: &[u8],
    cameras: usize,
    expected: u64,
    out: &mut RecordedSet,
) -> Result<(), String> {
    let short = || "record ends early".to_owned();
    let mut c = Cursor::new(body);
    let record = c.u64().ok_or_else(short)?;
    if record != expected {
        return Err(format!(
            "record index {record}, expected {expected} (records are numbered in file order)"
        ));
    }
    out.record = record;
    out.dropped_before = c.u64().ok_or_else(short)?;
    out.t_ns = c.u64().ok_or_else(short)?;
    out.detections.resize_with(cameras, Vec::new);
    let mut counts = [0usize; crate::fusion::assembly::MAX_CAMERAS];
    for (cam, n) in counts.iter_mut().take(cameras).enumerate() {
        *n = usize::from(c.u16().ok_or_else(short)?);
        if *n > format::MAX_RECORD_DETECTIONS {
            return Err(format!(
                "camera {cam}: {n} detections (at most {})",
                format::MAX_RECORD_DETECTIONS
            ));
        }
    }
    for (cam, d) in out.detections.iter_mut().enumerate() {
        d.clear();
        for _ in 0..counts[cam] {
            let (x, y) = (c.f64().ok_or_else(short)?, c.f64().ok_or_else(short)?);
            d.push(Point2::new(x, y));
        }
    }
    format::get_message(&mut c, &mut out.live)?;
    if c.remaining() != 0 {
        return Err(format!(
            "{} bytes left over after the tracks message",
            c.remaining()
        ));
    }
    Ok(())
}

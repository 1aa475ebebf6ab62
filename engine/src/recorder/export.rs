//! Tracks out of a session: the tracks CSV (`ocellus replay --out`, `ocellus export
//! --format csv`) and C3D (`ocellus export --format c3d`), both laid out in
//! `docs/RECORDING.md`.
//!
//! Positions are written in millimetres: the calibration's unit times
//! [`LengthUnit::to_mm`] (Ocellus calibrations are in metres unless made otherwise).

use ocellus_files::{Output, Replace};
use std::io::Write;
use std::path::{Path, PathBuf};

use super::{RecordedSet, SessionError, SessionRecording, io};
use crate::wire::{POINT_COASTING, POINT_RAYS, TracksMessage};

/// The unit of a calibration (and so of every recorded position).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum LengthUnit {
    /// Metres (the default of `ocellus calibrate`).
    #[default]
    Metre,
    /// Millimetres.
    Millimetre,
}

impl LengthUnit {
    /// Millimetres per unit.
    pub fn to_mm(self) -> f64 {
        match self {
            LengthUnit::Metre => 1000.0,
            LengthUnit::Millimetre => 1.0,
        }
    }
}

impl std::str::FromStr for LengthUnit {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "m" => Ok(LengthUnit::Metre),
            "mm" => Ok(LengthUnit::Millimetre),
            _ => Err(format!("unit `{s}`: give m or mm")),
        }
    }
}

/// Header line of the tracks CSV.
pub const TRACKS_CSV_HEADER: &str =
    "frame,time_s,id,x_mm,y_mm,z_mm,error_px,cameras,flags,body_id\n";

/// Header line of the rigid-body CSV.
pub const BODIES_CSV_HEADER: &str =
    "frame,time_s,body_id,method,markers,x_mm,y_mm,z_mm,qw,qx,qy,qz,residual\n";

/// Starts writing `path`, which must not exist: the file appears only when the caller
/// commits it, whole (a failed export leaves nothing, and the retry is not refused with
/// "File exists"); a device node or FIFO is written in place.
pub fn create_new(path: &Path) -> Result<Output, SessionError> {
    Ok(Output::create(path, Replace::No)?)
}

/// Writes one row per tracked point (and, if asked, one per rigid body) of each message.
#[derive(Debug)]
pub struct TracksCsv<W: Write> {
    points: W,
    bodies: Option<W>,
    to_mm: f64,
    t0: Option<u64>,
    rows: u64,
    path: PathBuf,
}

/// `ns` since `t0` as seconds with nine decimals, exactly.
fn seconds(ns: u64, t0: u64) -> String {
    let d = ns.saturating_sub(t0);
    format!("{}.{:09}", d / 1_000_000_000, d % 1_000_000_000)
}

impl<W: Write> TracksCsv<W> {
    /// A writer into `points` (and `bodies`); `path` names the output in errors.
    pub fn new(
        mut points: W,
        mut bodies: Option<W>,
        unit: LengthUnit,
        path: &Path,
    ) -> Result<Self, SessionError> {
        points
            .write_all(TRACKS_CSV_HEADER.as_bytes())
            .map_err(io(path, "write"))?;
        if let Some(b) = &mut bodies {
            b.write_all(BODIES_CSV_HEADER.as_bytes())
                .map_err(io(path, "write"))?;
        }
        Ok(TracksCsv {
            points,
            bodies,
            to_mm: unit.to_mm(),
            t0: None,
            rows: 0,
            path: path.to_owned(),
        })
    }

    /// Point rows written.
    pub fn rows(&self) -> u64 {
        self.rows
    }

    /// Appends the rows of `msg`. `time_s` counts from the first message's exposure.
    pub fn write(&mut self, msg: &TracksMessage) -> Result<(), SessionError> {
        let t0 = *self.t0.get_or_insert(msg.stamps.exposure_ns);
        let t = seconds(msg.stamps.exposure_ns, t0);
        let k = self.to_mm;
        let err = io(&self.path, "write");
        let r: std::io::Result<()> = (|| {
            for p in msg.points() {
                let body = if p.body_id == u32::MAX {
                    String::new()
                } else {
                    p.body_id.to_string()
                };
                writeln!(
                    self.points,
                    "{},{t},{},{},{},{},{},{},{},{body}",
                    msg.frame_index,
                    p.id,
                    p.position[0] * k,
                    p.position[1] * k,
                    p.position[2] * k,
                    p.error_px,
                    p.camera_mask,
                    p.flags
                )?;
                self.rows += 1;
            }
            if let Some(out) = &mut self.bodies {
                for b in msg.bodies() {
                    let q = b.quaternion;
                    writeln!(
                        out,
                        "{},{t},{},{},{},{},{},{},{},{},{},{},{}",
                        msg.frame_index,
                        b.id,
                        b.method,
                        b.markers,
                        b.position[0] * k,
                        b.position[1] * k,
                        b.position[2] * k,
                        q[0],
                        q[1],
                        q[2],
                        q[3],
                        b.residual
                    )?;
                }
            }
            Ok(())
        })();
        r.map_err(err)
    }

    /// Flushes and returns the writers.
    pub fn finish(mut self) -> Result<(W, Option<W>), SessionError> {
        self.points.flush().map_err(io(&self.path, "write"))?;
        if let Some(b) = &mut self.bodies {
            b.flush().map_err(io(&self.path, "write"))?;
        }
        Ok((self.points, self.bodies))
    }
}

/// Calls `f` with every recorded set of `rec` in order; returns how the file ended.
fn for_each_set(
    rec: &SessionRecording,
    mut f: impl FnMut(&RecordedSet) -> Result<(), SessionError>,
) -> Result<super::Tail, SessionError> {
    let mut reader = rec.records()?;
    let mut set = RecordedSet::new(rec.cameras().len());
    while reader.next_set(&mut set)? {
        f(&set)?;
    }
    Ok(reader
        .tail()
        .cloned()
        .unwrap_or(super::Tail::Unfinished { records: 0 }))
}

/// What an export wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ExportReport {
    /// Frame sets read.
    pub sets: u64,
    /// Point rows (CSV) or labelled point channels (C3D).
    pub points: u64,
    /// C3D: frames in the file (sets plus gaps); CSV: equal to `sets`.
    pub frames: u64,
    /// C3D: sets left out because an earlier set took their frame slot.
    pub collisions: u64,
    /// How the recording ended.
    pub tail: super::Tail,
}

/// Writes the recorded (live) tracks of `rec` as CSV to `out` (and rigid bodies to
/// `bodies`); neither may exist.
pub fn export_csv(
    rec: &SessionRecording,
    out: &Path,
    bodies: Option<&Path>,
    unit: LengthUnit,
) -> Result<ExportReport, SessionError> {
    let points = create_new(out)?;
    let bodies = bodies.map(create_new).transpose()?;
    let mut csv = TracksCsv::new(points, bodies, unit, out)?;
    let mut sets = 0;
    let tail = for_each_set(rec, |s| {
        sets += 1;
        csv.write(&s.live)
    })?;
    let rows = csv.rows();
    let (p, b) = csv.finish()?;
    p.commit()?;
    if let Some(b) = b {
        b.commit()?;
    }
    Ok(ExportReport {
        sets,
        points: rows,
        frames: sets,
        collisions: 0,
        tail,
    })
}

// ---- C3D ---------------------------------------------------------------------------------

/// Bytes of a C3D block.
const BLOCK: usize = 512;
/// `POINT:SCALE` (and the header's scale): negative = float data; its magnitude is the
/// unit of the residual byte, here 0.1 px of reprojection error.
pub const C3D_SCALE: f32 = -0.1;
/// Labels per `POINT:LABELS` parameter (a dimension is one byte); more go to `LABELS2`, …
const LABELS_PER_PARAM: usize = 255;
/// Characters of a label.
const LABEL_LEN: usize = 8;

/// Builds the parameter section of a C3D file.
struct Params {
    bytes: Vec<u8>,
}

enum Value<'a> {
    I16(&'a [i16], &'a [u8]),
    F32(f32),
    Str(&'a str),
    Strings(&'a [String], usize),
}

impl Params {
    fn new() -> Self {
        Params { bytes: Vec::new() }
    }

    fn group(&mut self, id: i8, name: &str, desc: &str) {
        self.bytes.push(name.len() as u8);
        self.bytes.push((-id) as u8);
        self.bytes.extend_from_slice(name.as_bytes());
        let offset = 2 + 1 + desc.len();
        self.bytes.extend_from_slice(&(offset as i16).to_le_bytes());
        self.bytes.push(desc.len() as u8);
        self.bytes.extend_from_slice(desc.as_bytes());
    }

    fn param(&mut self, group: i8, name: &str, value: Value<'_>, desc: &str) {
        let mut rest = Vec::new();
        match value {
            Value::I16(v, dims) => {
                rest.push(2u8);
                rest.push(dims.len() as u8);
                rest.extend_from_slice(dims);
                for x in v {
                    rest.extend_from_slice(&x.to_le_bytes());
                }
            }
            Value::F32(x) => {
                rest.push(4u8);
                rest.push(0);
                rest.extend_from_slice(&x.to_le_bytes());
            }
            Value::Str(s) => {
                rest.push((-1i8) as u8);
                rest.push(1);
                rest.push(s.len() as u8);
                rest.extend_from_slice(s.as_bytes());
            }
            Value::Strings(strings, len) => {
                rest.push((-1i8) as u8);
                rest.push(2);
                rest.push(len as u8);
                rest.push(strings.len() as u8);
                for s in strings {
                    let mut b = s.as_bytes().to_vec();
                    b.resize(len, b' ');
                    rest.extend_from_slice(&b);
                }
            }
        }
        rest.push(desc.len() as u8);
        rest.extend_from_slice(desc.as_bytes());
        self.bytes.push(name.len() as u8);
        self.bytes.push(group as u8);
        self.bytes.extend_from_slice(name.as_bytes());
        self.bytes
            .extend_from_slice(&((2 + rest.len()) as i16).to_le_bytes());
        self.bytes.extend_from_slice(&rest);
    }
}

/// The C3D frame of a set exposed at `t_ns`: whole periods since the first set.
fn slot(t_ns: u64, t0: u64, period_ns: u64) -> u64 {
    (t_ns.saturating_sub(t0) + period_ns / 2) / period_ns
}

/// Writes the recorded (live) tracks of `rec` as a C3D file (Intel, float data): one
/// point channel per track ID (labelled `M<id>`, or `B<body>_M<id>` for a track that is
/// ever a rigid body's marker, the first body it joins), positions in mm, one frame per trigger period since the first set (a frame
/// with no set, or an ID absent from it, is an invalid sample), the trigger rate as
/// `POINT:RATE`. `out` must not exist.
pub fn export_c3d(
    rec: &SessionRecording,
    out: &Path,
    unit: LengthUnit,
) -> Result<ExportReport, SessionError> {
    let invalid = |reason: String| SessionError::Invalid {
        dir: out.to_owned(),
        reason,
    };
    let period_ns = rec.stage().period_ns;
    // Pass 1: the IDs (channels) and the frame span.
    let mut ids: Vec<(u32, u32)> = Vec::new();
    let mut t0 = None;
    let mut last_slot = 0u64;
    let mut sets = 0u64;
    let tail = for_each_set(rec, |s| {
        let t0 = *t0.get_or_insert(s.live.stamps.exposure_ns);
        last_slot = last_slot.max(slot(s.live.stamps.exposure_ns, t0, period_ns));
        sets += 1;
        for p in s.live.points() {
            match ids.binary_search_by_key(&p.id, |&(id, _)| id) {
                Err(i) => ids.insert(i, (p.id, p.body_id)),
                // A track that joins a body later is labelled as that body's marker.
                Ok(i) if ids[i].1 == u32::MAX => ids[i].1 = p.body_id,
                Ok(_) => {}
            }
        }
        Ok(())
    })?;
    let Some(t0) = t0 else {
        return Err(invalid(format!(
            "{} holds no frame set: nothing to export",
            rec.detections_path().display()
        )));
    };
    let frames = last_slot + 1;
    let n = ids.len();
    if n > i16::MAX as usize {
        return Err(invalid(format!(
            "{n} track IDs; a C3D file holds at most {} points",
            i16::MAX
        )));
    }
    if frames > u64::from(u32::MAX) {
        return Err(invalid(format!("{frames} frames is too long for C3D")));
    }
    let labels: Vec<String> = ids
        .iter()
        .map(|&(id, body)| {
            if body == u32::MAX {
                format!("M{id}")
            } else {
                format!("B{body}_M{id}")
            }
        })
        .collect();
    let descriptions: Vec<String> = ids
        .iter()
        .map(|&(id, body)| {
            if body == u32::MAX {
                format!("track {id}")
            } else {
                format!("body {body} marker {id}")
            }
        })
        .collect();
    let rate = rec.rate_hz() as f32;
    let header_frames = frames.min(u64::from(u16::MAX)) as u16;

    // Parameters; their size fixes the data block, which is itself a parameter: build
    // twice (the block count only changes by at most one).
    let build = |data_start: u16| -> Params {
        let mut p = Params::new();
        p.group(1, "POINT", "3-D point data");
        p.param(1, "USED", Value::I16(&[n as i16], &[]), "points per frame");
        p.param(
            1,
            "SCALE",
            Value::F32(C3D_SCALE),
            "float data; residual unit 0.1 px",
        );
        p.param(1, "RATE", Value::F32(rate), "frames per second");
        p.param(
            1,
            "DATA_START",
            Value::I16(&[data_start as i16], &[]),
            "first data block",
        );
        p.param(
            1,
            "FRAMES",
            Value::I16(&[header_frames as i16], &[]),
            "frames (see TRIAL)",
        );
        p.param(1, "UNITS", Value::Str("mm"), "position unit");
        let chunks = labels
            .chunks(LABELS_PER_PARAM)
            .zip(descriptions.chunks(LABELS_PER_PARAM));
        for (i, (l, d)) in chunks.enumerate() {
            let suffix = if i == 0 {
                String::new()
            } else {
                (i + 1).to_string()
            };
            p.param(
                1,
                &format!("LABELS{suffix}"),
                Value::Strings(l, LABEL_LEN),
                "track labels",
            );
            p.param(
                1,
                &format!("DESCRIPTIONS{suffix}"),
                Value::Strings(d, 32),
                "track descriptions",
            );
        }
        p.group(2, "ANALOG", "analog data");
        p.param(2, "USED", Value::I16(&[0], &[]), "no analog channels");
        p.param(2, "RATE", Value::F32(0.0), "no analog channels");
        p.group(3, "TRIAL", "frame range");
        let f = frames as u32;
        p.param(
            3,
            "ACTUAL_START_FIELD",
            Value::I16(&[1, 0], &[2]),
            "first frame (two 16-bit words)",
        );
        p.param(
            3,
            "ACTUAL_END_FIELD",
            Value::I16(&[(f & 0xffff) as u16 as i16, (f >> 16) as u16 as i16], &[2]),
            "last frame (two 16-bit words)",
        );
        p
    };
    let blocks_of = |p: &Params| (4 + p.bytes.len()).div_ceil(BLOCK);
    let mut param_blocks = blocks_of(&build(3));
    let mut params = build((2 + param_blocks) as u16);
    if blocks_of(&params) != param_blocks {
        param_blocks = blocks_of(&params);
        params = build((2 + param_blocks) as u16);
    }
    if param_blocks > 255 {
        return Err(invalid(format!(
            "{n} track IDs need {param_blocks} parameter blocks; C3D allows 255"
        )));
    }
    let data_start = 2 + param_blocks;

    let mut w = create_new(out)?;
    let werr = |e| io(out, "write")(e);
    let mut header = [0u8; BLOCK];
    header[0] = 2;
    header[1] = 0x50;
    header[2..4].copy_from_slice(&(n as u16).to_le_bytes());
    header[4..6].copy_from_slice(&0u16.to_le_bytes());
    header[6..8].copy_from_slice(&1u16.to_le_bytes());
    header[8..10].copy_from_slice(&header_frames.to_le_bytes());
    header[10..12].copy_from_slice(&0u16.to_le_bytes());
    header[12..16].copy_from_slice(&C3D_SCALE.to_le_bytes());
    header[16..18].copy_from_slice(&(data_start as u16).to_le_bytes());
    header[18..20].copy_from_slice(&0u16.to_le_bytes());
    header[20..24].copy_from_slice(&rate.to_le_bytes());
    w.write_all(&header).map_err(werr)?;
    let mut section = vec![0u8; param_blocks * BLOCK];
    section[0] = 1;
    section[1] = 0x50;
    section[2] = param_blocks as u8;
    section[3] = 84; // Intel
    section[4..4 + params.bytes.len()].copy_from_slice(&params.bytes);
    w.write_all(&section).map_err(werr)?;

    // Pass 2: the frames. A frame holds n × (x, y, z, camera/residual word) f32.
    let invalid_sample = [0f32, 0.0, 0.0, -1.0];
    let mut frame = vec![invalid_sample; n];
    let gap = vec![invalid_sample; n];
    let mut next_slot = 0u64;
    let mut collisions = 0u64;
    let mut written_bytes = 0usize;
    let to_mm = unit.to_mm();
    let mut write_frame = |w: &mut Output, frame: &[[f32; 4]]| -> std::io::Result<()> {
        for s in frame {
            for v in s {
                w.write_all(&v.to_le_bytes())?;
            }
        }
        written_bytes += frame.len() * 16;
        Ok(())
    };
    for_each_set(rec, |s| {
        let k = slot(s.live.stamps.exposure_ns, t0, period_ns);
        if k < next_slot {
            collisions += 1;
            return Ok(());
        }
        while next_slot < k {
            write_frame(&mut w, &gap).map_err(werr)?;
            next_slot += 1;
        }
        frame.fill(invalid_sample);
        for p in s.live.points() {
            let Ok(i) = ids.binary_search_by_key(&p.id, |&(id, _)| id) else {
                continue;
            };
            let finite = p.position.iter().all(|v| v.is_finite());
            if !finite {
                continue;
            }
            // Residual byte: 0 = not measured (coasting, or measured by one camera's ray
            // with its depth predicted: C3D's "interpolated"), else the reprojection error
            // in 0.1 px, at least 1. Camera byte: the camera mask.
            let residual = if p.flags & (POINT_COASTING | POINT_RAYS) != 0 {
                0
            } else {
                ((p.error_px / f64::from(-C3D_SCALE)).round() as i64).clamp(1, 255) as u32
            };
            let word = ((p.camera_mask & 0x7f) << 8) | residual;
            frame[i] = [
                (p.position[0] * to_mm) as f32,
                (p.position[1] * to_mm) as f32,
                (p.position[2] * to_mm) as f32,
                word as f32,
            ];
        }
        write_frame(&mut w, &frame).map_err(werr)?;
        next_slot += 1;
        Ok(())
    })?;
    let pad = (BLOCK - written_bytes % BLOCK) % BLOCK;
    w.write_all(&vec![0u8; pad]).map_err(werr)?;
    w.commit()?;
    Ok(ExportReport {
        sets,
        points: n as u64,
        frames,
        collisions,
        tail,
    })
}

//! The byte layout of a session's `detections.ocdet` (documented field by field in
//! `docs/RECORDING.md`): a 64-byte file header, one checksummed record per fused frame set,
//! and an end record written by a clean finish. Pure encoding and decoding, no I/O.
//!
//! ```text
//! file header   64 bytes   "OCDETREC", version, cameras, tracks version, period, created
//! set record    "OCDS" | body_len | record, dropped_before, t_ns, counts, detections,
//!                                   TracksMessage (compact) | crc32
//! …
//! end record    "OCDE" | 24 | records, dropped, dropped_after_last | crc32
//! ```
//!
//! Every integer and float is little-endian; floats are stored as their IEEE-754 bits, so
//! a detection or a position reads back bit for bit.

use crate::wire::{
    MAX_BODIES, MAX_POINTS, RigidBodyPose, StageStamps, TRACKS_VERSION, TrackedPoint, TracksMessage,
};

/// The first 8 bytes of a detections file.
pub const DETECTIONS_MAGIC: [u8; 8] = *b"OCDETREC";
/// Layout version written by this build.
pub const DETECTIONS_VERSION: u32 = 1;
/// Size of the file header, bytes (the offset of the first record).
pub const FILE_HEADER_SIZE: usize = 64;
/// Magic of a frame-set record.
pub const SET_MAGIC: [u8; 4] = *b"OCDS";
/// Magic of the end record.
pub const END_MAGIC: [u8; 4] = *b"OCDE";
/// Bytes before a record's body: magic and `body_len`.
pub const RECORD_PREFIX: usize = 8;
/// Bytes after a record's body: the CRC-32.
pub const RECORD_SUFFIX: usize = 4;
/// Fixed part of a set record's body: record index, dropped-before count, `t_ns`.
pub const SET_FIXED: usize = 24;
/// Bytes of one detection: `x`, `y` as f64.
pub const DETECTION_SIZE: usize = 16;
/// The fixed part of a [`TracksMessage`] (its first 88 bytes, `docs/WIRE.md`).
pub const MESSAGE_HEADER_SIZE: usize = 88;
/// One [`TrackedPoint`] (`docs/WIRE.md`).
pub const POINT_SIZE: usize = 64;
/// One [`RigidBodyPose`] (`docs/WIRE.md`).
pub const BODY_SIZE: usize = 80;
/// Body of the end record: records, dropped, dropped after the last record.
pub const END_BODY_SIZE: usize = 24;
/// Most detections per camera a record may hold when read back
/// ([`ocellus_triangulate::correspondence::MAX_DETECTIONS_PER_CAMERA`]). Bounds `body_len`, so a
/// damaged length never makes the reader allocate gigabytes.
pub const MAX_RECORD_DETECTIONS: usize =
    ocellus_triangulate::correspondence::MAX_DETECTIONS_PER_CAMERA;

/// The largest body a set record of `cameras` cameras can have.
pub fn max_set_body(cameras: usize) -> usize {
    SET_FIXED
        + 2 * cameras
        + DETECTION_SIZE * MAX_RECORD_DETECTIONS * cameras
        + MESSAGE_HEADER_SIZE
        + POINT_SIZE * MAX_POINTS
        + BODY_SIZE * MAX_BODIES
}

/// The file header's content.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FileHeader {
    /// Cameras of the rig (detection lists per record).
    pub cameras: u32,
    /// [`TRACKS_VERSION`] of the messages in the records.
    pub tracks_version: u32,
    /// Trigger period, ns.
    pub period_ns: u64,
    /// CLOCK_MONOTONIC when the recording was created, ns.
    pub created_ns: u64,
}

/// Why a file header was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum HeaderProblem {
    /// Not a detections file: the first 8 bytes.
    Magic([u8; 8]),
    /// Another layout version.
    Version(u32),
    /// A field out of range: name, value.
    Field(&'static str, u64),
}

impl FileHeader {
    /// The 64 header bytes.
    pub fn to_bytes(&self) -> [u8; FILE_HEADER_SIZE] {
        let mut b = [0u8; FILE_HEADER_SIZE];
        b[0..8].copy_from_slice(&DETECTIONS_MAGIC);
        b[8..12].copy_from_slice(&DETECTIONS_VERSION.to_le_bytes());
        b[12..16].copy_from_slice(&(FILE_HEADER_SIZE as u32).to_le_bytes());
        b[16..20].copy_from_slice(&self.cameras.to_le_bytes());
        b[20..24].copy_from_slice(&self.tracks_version.to_le_bytes());
        b[24..32].copy_from_slice(&self.period_ns.to_le_bytes());
        b[32..40].copy_from_slice(&self.created_ns.to_le_bytes());
        b
    }

    /// Parses and checks the 64 header bytes.
    pub fn from_bytes(b: &[u8; FILE_HEADER_SIZE]) -> Result<Self, HeaderProblem> {
        let mut magic = [0u8; 8];
        magic.copy_from_slice(&b[0..8]);
        if magic != DETECTIONS_MAGIC {
            return Err(HeaderProblem::Magic(magic));
        }
        let mut c = Cursor::new(&b[8..]);
        let (version, header_len, cameras, tracks_version) = (
            c.u32().unwrap_or(0),
            c.u32().unwrap_or(0),
            c.u32().unwrap_or(0),
            c.u32().unwrap_or(0),
        );
        let (period_ns, created_ns) = (c.u64().unwrap_or(0), c.u64().unwrap_or(0));
        if version != DETECTIONS_VERSION {
            return Err(HeaderProblem::Version(version));
        }
        if header_len as usize != FILE_HEADER_SIZE {
            return Err(HeaderProblem::Field("header_len", u64::from(header_len)));
        }
        if !(2..=crate::fusion::assembly::MAX_CAMERAS as u32).contains(&cameras) {
            return Err(HeaderProblem::Field("cameras", u64::from(cameras)));
        }
        if tracks_version != TRACKS_VERSION {
            return Err(HeaderProblem::Field(
                "tracks_version",
                u64::from(tracks_version),
            ));
        }
        if period_ns == 0 {
            return Err(HeaderProblem::Field("period_ns", 0));
        }
        Ok(FileHeader {
            cameras,
            tracks_version,
            period_ns,
            created_ns,
        })
    }
}

/// A little-endian reader over a byte slice; every getter returns `None` past the end.
#[derive(Debug)]
pub struct Cursor<'a> {
    b: &'a [u8],
    at: usize,
}

impl<'a> Cursor<'a> {
    /// A cursor at the start of `b`.
    pub fn new(b: &'a [u8]) -> Self {
        Cursor { b, at: 0 }
    }

    /// Bytes consumed so far.
    pub fn position(&self) -> usize {
        self.at
    }

    /// Bytes left.
    pub fn remaining(&self) -> usize {
        self.b.len() - self.at
    }

    fn take<const N: usize>(&mut self) -> Option<[u8; N]> {
        let s = self.b.get(self.at..self.at + N)?;
        self.at += N;
        let mut out = [0u8; N];
        out.copy_from_slice(s);
        Some(out)
    }

    /// A `u16`.
    pub fn u16(&mut self) -> Option<u16> {
        self.take().map(u16::from_le_bytes)
    }

    /// A `u32`.
    pub fn u32(&mut self) -> Option<u32> {
        self.take().map(u32::from_le_bytes)
    }

    /// A `u64`.
    pub fn u64(&mut self) -> Option<u64> {
        self.take().map(u64::from_le_bytes)
    }

    /// An `f64` from its bits.
    pub fn f64(&mut self) -> Option<f64> {
        self.take().map(f64::from_le_bytes)
    }
}

fn put_u32(out: &mut Vec<u8>, v: u32) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_u64(out: &mut Vec<u8>, v: u64) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_f64(out: &mut Vec<u8>, v: f64) {
    out.extend_from_slice(&v.to_le_bytes());
}

fn put_point(out: &mut Vec<u8>, p: &TrackedPoint) {
    put_u32(out, p.id);
    put_u32(out, p.flags);
    put_u32(out, p.camera_mask);
    put_u32(out, p.body_id);
    for v in p.position {
        put_f64(out, v);
    }
    put_f64(out, p.error_px);
    put_f64(out, p.speed);
    put_u64(out, p.reserved);
}

fn put_body(out: &mut Vec<u8>, b: &RigidBodyPose) {
    put_u32(out, b.id);
    put_u32(out, b.method);
    put_u32(out, b.markers);
    put_u32(out, b.reserved);
    for v in b.position {
        put_f64(out, v);
    }
    for v in b.quaternion {
        put_f64(out, v);
    }
    put_f64(out, b.residual);
}

fn put_message_header(out: &mut Vec<u8>, m: &TracksMessage, n_points: u32, n_bodies: u32) {
    put_u32(out, m.magic);
    put_u32(out, m.version);
    put_u64(out, m.frame_index);
    let s = &m.stamps;
    for v in [
        s.exposure_ns,
        s.published_ns,
        s.received_ns,
        s.detected_ns,
        s.triangulated_ns,
        s.tracked_ns,
        s.sent_ns,
    ] {
        put_u64(out, v);
    }
    put_u32(out, m.cameras_present);
    put_u32(out, n_points);
    put_u32(out, n_bodies);
    put_u32(out, m.reserved);
}

/// Appends `m` in its compact form: the 88-byte header of `docs/WIRE.md`, then only the
/// valid points and bodies (the entries past them are zero in a published message).
pub fn put_message(out: &mut Vec<u8>, m: &TracksMessage) {
    let (points, bodies) = (m.points(), m.bodies());
    put_message_header(out, m, points.len() as u32, bodies.len() as u32);
    for p in points {
        put_point(out, p);
    }
    for b in bodies {
        put_body(out, b);
    }
}

/// Length of [`put_message`]'s encoding of `m`.
pub fn message_len(m: &TracksMessage) -> usize {
    MESSAGE_HEADER_SIZE + POINT_SIZE * m.points().len() + BODY_SIZE * m.bodies().len()
}

/// Appends every byte of `m` as `docs/WIRE.md` lays it out (4824 bytes, all
/// [`MAX_POINTS`] points and [`MAX_BODIES`] bodies, `n_points`/`n_bodies` as stored): what
/// a subscriber receives. Two messages are the same on the wire iff these bytes are.
pub fn put_message_full(out: &mut Vec<u8>, m: &TracksMessage) {
    put_message_header(out, m, m.n_points, m.n_bodies);
    for p in &m.points {
        put_point(out, p);
    }
    for b in &m.bodies {
        put_body(out, b);
    }
}

/// [`put_message_full`] into a new vector.
pub fn message_bytes(m: &TracksMessage) -> Vec<u8> {
    let mut v = Vec::with_capacity(std::mem::size_of::<TracksMessage>());
    put_message_full(&mut v, m);
    v
}

fn get_point(c: &mut Cursor<'_>) -> Option<TrackedPoint> {
    Some(TrackedPoint {
        id: c.u32()?,
        flags: c.u32()?,
        camera_mask: c.u32()?,
        body_id: c.u32()?,
        position: [c.f64()?, c.f64()?, c.f64()?],
        error_px: c.f64()?,
        speed: c.f64()?,
        reserved: c.u64()?,
    })
}

fn get_body(c: &mut Cursor<'_>) -> Option<RigidBodyPose> {
    Some(RigidBodyPose {
        id: c.u32()?,
        method: c.u32()?,
        markers: c.u32()?,
        reserved: c.u32()?,
        position: [c.f64()?, c.f64()?, c.f64()?],
        quaternion: [c.f64()?, c.f64()?, c.f64()?, c.f64()?],
        residual: c.f64()?,
    })
}

/// Reads a compact message ([`put_message`]) into `m`; entries past the valid ones are
/// zeroed, as in a published message. The error says what is wrong.
pub fn get_message(c: &mut Cursor<'_>, m: &mut TracksMessage) -> Result<(), String> {
    let short = || "record ends inside its tracks message".to_owned();
    m.magic = c.u32().ok_or_else(short)?;
    m.version = c.u32().ok_or_else(short)?;
    m.frame_index = c.u64().ok_or_else(short)?;
    m.stamps = StageStamps {
        exposure_ns: c.u64().ok_or_else(short)?,
        published_ns: c.u64().ok_or_else(short)?,
        received_ns: c.u64().ok_or_else(short)?,
        detected_ns: c.u64().ok_or_else(short)?,
        triangulated_ns: c.u64().ok_or_else(short)?,
        tracked_ns: c.u64().ok_or_else(short)?,
        sent_ns: c.u64().ok_or_else(short)?,
    };
    m.cameras_present = c.u32().ok_or_else(short)?;
    m.n_points = c.u32().ok_or_else(short)?;
    m.n_bodies = c.u32().ok_or_else(short)?;
    m.reserved = c.u32().ok_or_else(short)?;
    if !m.is_current() {
        return Err(format!(
            "tracks message magic {:#010x} version {} (expected {:#010x} version {TRACKS_VERSION})",
            m.magic,
            m.version,
            crate::wire::TRACKS_MAGIC
        ));
    }
    let (np, nb) = (m.n_points as usize, m.n_bodies as usize);
    if np > MAX_POINTS || nb > MAX_BODIES {
        return Err(format!(
            "tracks message has n_points = {np}, n_bodies = {nb} (at most {MAX_POINTS}, {MAX_BODIES})"
        ));
    }
    for p in &mut m.points[..np] {
        *p = get_point(c).ok_or_else(short)?;
    }
    m.points[np..].fill(TrackedPoint::default());
    for b in &mut m.bodies[..nb] {
        *b = get_body(c).ok_or_else(short)?;
    }
    m.bodies[nb..].fill(RigidBodyPose::default());
    Ok(())
}

/// Starts a record in `out` (cleared): magic and a `body_len` placeholder.
pub fn begin_record(out: &mut Vec<u8>, magic: [u8; 4]) {
    out.clear();
    out.extend_from_slice(&magic);
    put_u32(out, 0);
}

/// Completes the record begun by [`begin_record`]: fills in `body_len` and appends the
/// CRC-32 of everything before it.
pub fn end_record(out: &mut Vec<u8>) {
    let body = (out.len() - RECORD_PREFIX) as u32;
    out[4..8].copy_from_slice(&body.to_le_bytes());
    let crc = crc32fast::hash(out);
    put_u32(out, crc);
}

/// Encodes one frame-set record into `out` (cleared first). `counts[c]` detections of
/// camera `c` are taken in order from `points`.
pub fn encode_set(
    out: &mut Vec<u8>,
    record: u64,
    dropped_before: u64,
    t_ns: u64,
    counts: &[u16],
    points: &[[f64; 2]],
    msg: &TracksMessage,
) {
    begin_record(out, SET_MAGIC);
    put_u64(out, record);
    put_u64(out, dropped_before);
    put_u64(out, t_ns);
    for &n in counts {
        out.extend_from_slice(&n.to_le_bytes());
    }
    for p in points {
        put_f64(out, p[0]);
        put_f64(out, p[1]);
    }
    put_message(out, msg);
    end_record(out);
}

/// Encodes the end record into `out` (cleared first).
pub fn encode_end(out: &mut Vec<u8>, records: u64, dropped: u64, dropped_after_last: u64) {
    begin_record(out, END_MAGIC);
    put_u64(out, records);
    put_u64(out, dropped);
    put_u64(out, dropped_after_last);
    end_record(out);
}

/// Whether `bytes` (a whole record: prefix, body, CRC) carries a matching CRC-32.
pub fn crc_matches(bytes: &[u8]) -> bool {
    let n = bytes.len();
    if n < RECORD_PREFIX + RECORD_SUFFIX {
        return false;
    }
    let mut stored = [0u8; 4];
    stored.copy_from_slice(&bytes[n - 4..]);
    crc32fast::hash(&bytes[..n - 4]) == u32::from_le_bytes(stored)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::wire::{POINT_COASTING, POSE_KABSCH};

    fn message() -> TracksMessage {
        let mut m = TracksMessage {
            frame_index: 17,
            cameras_present: 0b1011,
            n_points: 2,
            n_bodies: 1,
            ..TracksMessage::default()
        };
        m.stamps.exposure_ns = 1_000;
        m.stamps.sent_ns = 9_999;
        m.points[0] = TrackedPoint {
            id: 3,
            flags: POINT_COASTING,
            camera_mask: 0b11,
            body_id: u32::MAX,
            position: [0.1, -0.2, 1.0 / 3.0],
            error_px: 0.25,
            speed: 1e-300,
            reserved: 0,
        };
        m.points[1].id = 4;
        m.points[1].position = [f64::MIN_POSITIVE, -0.0, 7.0];
        m.bodies[0] = RigidBodyPose {
            id: 1,
            method: POSE_KABSCH,
            markers: 4,
            reserved: 0,
            position: [1.0, 2.0, 3.0],
            quaternion: [0.5, 0.5, 0.5, 0.5],
            residual: 1e-4,
        };
        m
    }

    #[test]
    fn full_encoding_is_the_wire_layout() {
        let m = message();
        let b = message_bytes(&m);
        assert_eq!(b.len(), std::mem::size_of::<TracksMessage>());
        // Spot checks against the offsets of docs/WIRE.md.
        assert_eq!(&b[8..16], &17u64.to_le_bytes());
        assert_eq!(&b[16..24], &1_000u64.to_le_bytes());
        assert_eq!(&b[72..76], &0b1011u32.to_le_bytes());
        assert_eq!(&b[88..92], &3u32.to_le_bytes());
        assert_eq!(&b[88 + 16..88 + 24], &0.1f64.to_le_bytes());
        assert_eq!(&b[88 + 64 * 64..88 + 64 * 64 + 4], &1u32.to_le_bytes());
    }

    #[test]
    fn compact_message_round_trips_bit_exact() {
        let m = message();
        let mut out = Vec::new();
        put_message(&mut out, &m);
        assert_eq!(out.len(), message_len(&m));
        assert_eq!(out.len(), MESSAGE_HEADER_SIZE + 2 * POINT_SIZE + BODY_SIZE);
        let mut back = TracksMessage::default();
        back.points[9].id = 99; // must be cleared
        get_message(&mut Cursor::new(&out), &mut back).unwrap();
        assert_eq!(message_bytes(&back), message_bytes(&m));
        // A message cut short or with too many points is refused.
        let mut cut = TracksMessage::default();
        assert!(get_message(&mut Cursor::new(&out[..out.len() - 1]), &mut cut).is_err());
        let mut bad = out.clone();
        bad[76..80].copy_from_slice(&65u32.to_le_bytes());
        let e = get_message(&mut Cursor::new(&bad), &mut cut).unwrap_err();
        assert!(e.contains("n_points = 65"), "{e}");
    }

    #[test]
    fn set_record_has_length_and_checksum() {
        let m = message();
        let mut out = Vec::new();
        encode_set(&mut out, 5, 2, 1_000, &[1, 0], &[[1.5, 2.5]], &m);
        let body = SET_FIXED + 4 + DETECTION_SIZE + message_len(&m);
        assert_eq!(out.len(), RECORD_PREFIX + body + RECORD_SUFFIX);
        assert_eq!(&out[0..4], b"OCDS");
        assert_eq!(&out[4..8], &(body as u32).to_le_bytes());
        assert!(crc_matches(&out));
        out[20] ^= 1;
        assert!(!crc_matches(&out));
        encode_end(&mut out, 1, 2, 3);
        assert_eq!(out.len(), RECORD_PREFIX + END_BODY_SIZE + RECORD_SUFFIX);
        assert!(crc_matches(&out));
    }

    #[test]
    fn header_round_trips_and_rejects_bad_fields() {
        let h = FileHeader {
            cameras: 4,
            tracks_version: TRACKS_VERSION,
            period_ns: 10_000_000,
            created_ns: 42,
        };
        let b = h.to_bytes();
        assert_eq!(FileHeader::from_bytes(&b), Ok(h));
        let mut v = b;
        v[8] = 9;
        assert_eq!(FileHeader::from_bytes(&v), Err(HeaderProblem::Version(9)));
        let mut c = b;
        c[16] = 1;
        assert_eq!(
            FileHeader::from_bytes(&c),
            Err(HeaderProblem::Field("cameras", 1))
        );
        let mut m = b;
        m[0] = b'X';
        assert!(matches!(
            FileHeader::from_bytes(&m),
            Err(HeaderProblem::Magic(_))
        ));
    }
}

//! Frame wire types: the `FrameHeader` that travels as the iceoryx2 user header in front of
//! every frame's `[u8]` pixel payload.
//!
//! The layout is fixed, `#[repr(C)]`, 80 bytes, 8-byte aligned, with no implicit padding,
//! so that a Python (`ctypes`) or C client can mirror it field by field; `docs/WIRE.md`
//! lists the byte offsets and a ctypes mirror, and a test here pins them. All integers are
//! in the machine's native byte order (little-endian on every platform Ocellus runs on);
//! [`FrameHeader::to_le_bytes`] and [`FrameHeader::from_le_bytes`] give the same layout as
//! explicit little-endian bytes for sockets and recording files.

use iceoryx2::prelude::ZeroCopySend;

use crate::image::PixelFormat;

/// `FrameHeader::magic`: the bytes `"OCFH"` read as a little-endian `u32`.
pub const FRAME_HEADER_MAGIC: u32 = u32::from_le_bytes(*b"OCFH");

/// `FrameHeader::version` of this layout. Bump it on any change of fields or meaning.
pub const FRAME_HEADER_VERSION: u32 = 1;

/// Size of [`FrameHeader`] in bytes (pinned by a test and by `docs/WIRE.md`).
pub const FRAME_HEADER_SIZE: usize = 80;

/// The iceoryx2 type name of [`FrameHeader`]; a client in another language must register its
/// user header under this name to open a frame service.
pub const FRAME_HEADER_TYPE_NAME: &str = "ocellus::FrameHeader";

/// Metadata of one published frame, sent as the iceoryx2 user header of the frame service;
/// the payload is the `[u8]` pixel buffer of `stride · height` bytes, row `y` starting at
/// byte `y · stride`.
///
/// Times are `u64` nanoseconds of `CLOCK_MONOTONIC` (see [`ocellus_clock::monotonic_ns`]),
/// the same clock in every process of one machine.
// SAFETY (ZeroCopySend): the type is `#[repr(C)]`, `Copy`, made of plain integers only (no
// pointers, no heap, no `Drop`), so its bytes are meaningful in any process that maps them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[repr(C)]
#[type_name("ocellus::FrameHeader")]
pub struct FrameHeader {
    /// Byte offset 0. Always [`FRAME_HEADER_MAGIC`] (`"OCFH"`); anything else is not an
    /// Ocellus frame.
    pub magic: u32,
    /// Byte offset 4. Layout version, [`FRAME_HEADER_VERSION`].
    pub version: u32,
    /// Byte offset 8. Index of the camera in the rig (its `cam_N` number in the calibration
    /// file).
    pub camera_index: u32,
    /// Byte offset 12. Pixel format code: the `repr(u32)` value of
    /// [`PixelFormat`](crate::image::PixelFormat) (1 = GRAY8, 2 = RGB24, 3 = YUYV).
    pub pixel_format: u32,
    /// Byte offset 16. Sequence number of the frame from this publisher, starting at 0 and
    /// incremented by one per published frame; a gap at the subscriber is a dropped frame.
    pub sequence: u64,
    /// Byte offset 24. Width in pixels.
    pub width: u32,
    /// Byte offset 28. Height in pixels (rows).
    pub height: u32,
    /// Byte offset 32. Bytes from the start of one row to the start of the next
    /// (`≥ width · bytes_per_pixel`).
    pub stride: u32,
    /// Byte offset 36. Length of the pixel payload in bytes, `stride · height`.
    pub payload_len: u32,
    /// Byte offset 40. Mid-exposure time of the frame, ns of `CLOCK_MONOTONIC`. Every
    /// latency in Ocellus is measured from this stamp.
    pub exposure_mid_ns: u64,
    /// Byte offset 48. Time the publisher handed the frame to the transport, ns of
    /// `CLOCK_MONOTONIC`.
    pub publish_ns: u64,
    /// Byte offset 56. Offset of this camera's trigger from the rig's common trigger
    /// schedule, signed ns (positive: this camera fires later).
    pub trigger_offset_ns: i64,
    /// Byte offset 64. Reserved for later versions; zero.
    pub reserved: [u64; 2],
}

impl Default for FrameHeader {
    /// A header with the magic and version set and every other field zero.
    fn default() -> Self {
        Self {
            magic: FRAME_HEADER_MAGIC,
            version: FRAME_HEADER_VERSION,
            camera_index: 0,
            pixel_format: 0,
            sequence: 0,
            width: 0,
            height: 0,
            stride: 0,
            payload_len: 0,
            exposure_mid_ns: 0,
            publish_ns: 0,
            trigger_offset_ns: 0,
            reserved: [0; 2],
        }
    }
}

impl FrameHeader {
    /// Whether magic and version are the ones this build writes.
    pub fn is_current(&self) -> bool {
        self.magic == FRAME_HEADER_MAGIC && self.version == FRAME_HEADER_VERSION
    }

    /// The pixel format, or `None` for an unknown code.
    pub fn format(&self) -> Option<PixelFormat> {
        PixelFormat::from_code(self.pixel_format)
    }

    /// The header as its 80 wire bytes, little-endian, in field order (the same bytes as the
    /// in-memory layout on a little-endian machine).
    pub fn to_le_bytes(&self) -> [u8; FRAME_HEADER_SIZE] {
        let mut out = [0u8; FRAME_HEADER_SIZE];
        let mut at = 0;
        let mut put = |bytes: &[u8]| {
            out[at..at + bytes.len()].copy_from_slice(bytes);
            at += bytes.len();
        };
        put(&self.magic.to_le_bytes());
        put(&self.version.to_le_bytes());
        put(&self.camera_index.to_le_bytes());
        put(&self.pixel_format.to_le_bytes());
        put(&self.sequence.to_le_bytes());
        put(&self.width.to_le_bytes());
        put(&self.height.to_le_bytes());
        put(&self.stride.to_le_bytes());
        put(&self.payload_len.to_le_bytes());
        put(&self.exposure_mid_ns.to_le_bytes());
        put(&self.publish_ns.to_le_bytes());
        put(&self.trigger_offset_ns.to_le_bytes());
        put(&self.reserved[0].to_le_bytes());
        put(&self.reserved[1].to_le_bytes());
        out
    }

    /// The header from its 80 little-endian wire bytes (the inverse of
    /// [`FrameHeader::to_le_bytes`]). Magic and version are not checked here; see
    /// [`FrameHeader::is_current`].
    pub fn from_le_bytes(bytes: &[u8; FRAME_HEADER_SIZE]) -> Self {
        let u32_at = |at: usize| {
            let mut b = [0u8; 4];
            b.copy_from_slice(&bytes[at..at + 4]);
            u32::from_le_bytes(b)
        };
        let u64_at = |at: usize| {
            let mut b = [0u8; 8];
            b.copy_from_slice(&bytes[at..at + 8]);
            u64::from_le_bytes(b)
        };
        Self {
            magic: u32_at(0),
            version: u32_at(4),
            camera_index: u32_at(8),
            pixel_format: u32_at(12),
            sequence: u64_at(16),
            width: u32_at(24),
            height: u32_at(28),
            stride: u32_at(32),
            payload_len: u32_at(36),
            exposure_mid_ns: u64_at(40),
            publish_ns: u64_at(48),
            trigger_offset_ns: i64::from_le_bytes(u64_at(56).to_le_bytes()),
            reserved: [u64_at(64), u64_at(72)],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::mem::{align_of, offset_of, size_of};
    use iceoryx2::prelude::ZeroCopySend;

    #[test]
    fn layout_matches_wire_doc() {
        assert_eq!(size_of::<FrameHeader>(), FRAME_HEADER_SIZE);
        assert_eq!(align_of::<FrameHeader>(), 8);
        assert_eq!(offset_of!(FrameHeader, magic), 0);
        assert_eq!(offset_of!(FrameHeader, version), 4);
        assert_eq!(offset_of!(FrameHeader, camera_index), 8);
        assert_eq!(offset_of!(FrameHeader, pixel_format), 12);
        assert_eq!(offset_of!(FrameHeader, sequence), 16);
        assert_eq!(offset_of!(FrameHeader, width), 24);
        assert_eq!(offset_of!(FrameHeader, height), 28);
        assert_eq!(offset_of!(FrameHeader, stride), 32);
        assert_eq!(offset_of!(FrameHeader, payload_len), 36);
        assert_eq!(offset_of!(FrameHeader, exposure_mid_ns), 40);
        assert_eq!(offset_of!(FrameHeader, publish_ns), 48);
        assert_eq!(offset_of!(FrameHeader, trigger_offset_ns), 56);
        assert_eq!(offset_of!(FrameHeader, reserved), 64);
    }

    #[test]
    #[allow(unsafe_code)] // only to read the name back; the wire types need no unsafe code
    fn type_name_is_explicit() {
        // SAFETY: `type_name` is only `unsafe` to discourage manual implementations.
        let name = unsafe { <FrameHeader as ZeroCopySend>::type_name() };
        assert_eq!(name, FRAME_HEADER_TYPE_NAME);
    }

    #[test]
    fn le_bytes_round_trip_and_offsets() {
        let h = FrameHeader {
            camera_index: 3,
            pixel_format: PixelFormat::Rgb24 as u32,
            sequence: 0x0102_0304_0506_0708,
            width: 1280,
            height: 720,
            stride: 3840,
            payload_len: 3840 * 720,
            exposure_mid_ns: 11,
            publish_ns: 22,
            trigger_offset_ns: -5,
            ..FrameHeader::default()
        };
        let b = h.to_le_bytes();
        assert_eq!(&b[0..4], b"OCFH");
        assert_eq!(b[8], 3);
        assert_eq!(b[16], 0x08);
        assert_eq!(&b[56..64], &(-5i64).to_le_bytes());
        assert_eq!(FrameHeader::from_le_bytes(&b), h);
        assert!(h.is_current());
        assert_eq!(h.format(), Some(PixelFormat::Rgb24));
    }
}

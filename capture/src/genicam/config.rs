//! What a GenICam camera is asked for, as the rig file's `[cameras.source]` says it
//! (`kind = "genicam"`): which device, pixel format, region of interest, binning,
//! exposure, gain, rate, the GigE Vision packet settings, the trigger and any raw GenICam
//! feature by name. Validated once by [`GenicamConfig::validate`], never in the frame loop.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::image::PixelFormat;
use crate::source::TriggerSchedule;

/// Highest accepted frame rate, Hz.
pub const MAX_FPS: f64 = 10_000.0;
/// Largest accepted width or height, pixels.
pub const MAX_DIMENSION: u32 = 16_384;
/// Longest accepted exposure, µs (10 s).
pub const MAX_EXPOSURE_US: f64 = 10_000_000.0;
/// Largest binning factor accepted.
pub const MAX_BINNING: u32 = 16;
/// GigE Vision stream packet sizes accepted, bytes: the IPv4 minimum datagram to a
/// 9000-byte jumbo frame's payload.
pub const PACKET_SIZE_RANGE: std::ops::RangeInclusive<u32> = 576..=9000;
/// Longest inter-packet delay accepted, ns (1 ms).
pub const MAX_PACKET_DELAY_NS: u64 = 1_000_000;
/// Default number of stream buffers: one being filled, one being read, two for jitter.
pub const DEFAULT_BUFFERS: u32 = 4;
/// Most stream buffers accepted.
pub const MAX_BUFFERS: u32 = 64;

/// The pixel format the camera sends, by its GenICam (PFNC) name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CameraPixelFormat {
    /// 8-bit monochrome.
    Mono8,
    /// 10-bit monochrome in 16-bit little-endian words.
    Mono10,
    /// 12-bit monochrome in 16-bit little-endian words.
    Mono12,
    /// 16-bit monochrome, little-endian.
    Mono16,
    /// 10-bit monochrome, PFNC packed: 4 pixels in 5 bytes, least significant bit first.
    Mono10p,
    /// 12-bit monochrome, PFNC packed: 2 pixels in 3 bytes, least significant bit first.
    Mono12p,
    /// 10-bit monochrome, GigE Vision packed: bytes 0 and 2 of each triple hold the high
    /// 8 bits of two pixels, byte 1 their low bits.
    Mono10Packed,
    /// 12-bit monochrome, GigE Vision packed, laid out as `Mono10Packed`.
    Mono12Packed,
    /// 8-bit Bayer mosaic, red-green first row.
    BayerRG8,
    /// 8-bit Bayer mosaic, green-red first row.
    BayerGR8,
    /// 8-bit Bayer mosaic, green-blue first row.
    BayerGB8,
    /// 8-bit Bayer mosaic, blue-green first row.
    BayerBG8,
    /// 8-bit R, G, B.
    #[serde(alias = "RGB8Packed")]
    RGB8,
}

impl CameraPixelFormat {
    /// Every format, in the order `ocellus cameras` prefers them.
    pub const ALL: [CameraPixelFormat; 13] = [
        CameraPixelFormat::Mono8,
        CameraPixelFormat::Mono10p,
        CameraPixelFormat::Mono12p,
        CameraPixelFormat::Mono10Packed,
        CameraPixelFormat::Mono12Packed,
        CameraPixelFormat::Mono10,
        CameraPixelFormat::Mono12,
        CameraPixelFormat::Mono16,
        CameraPixelFormat::BayerRG8,
        CameraPixelFormat::BayerGR8,
        CameraPixelFormat::BayerGB8,
        CameraPixelFormat::BayerBG8,
        CameraPixelFormat::RGB8,
    ];

    /// The GenICam `PixelFormat` entry's name.
    pub const fn name(self) -> &'static str {
        match self {
            CameraPixelFormat::Mono8 => "Mono8",
            CameraPixelFormat::Mono10 => "Mono10",
            CameraPixelFormat::Mono12 => "Mono12",
            CameraPixelFormat::Mono16 => "Mono16",
            CameraPixelFormat::Mono10p => "Mono10p",
            CameraPixelFormat::Mono12p => "Mono12p",
            CameraPixelFormat::Mono10Packed => "Mono10Packed",
            CameraPixelFormat::Mono12Packed => "Mono12Packed",
            CameraPixelFormat::BayerRG8 => "BayerRG8",
            CameraPixelFormat::BayerGR8 => "BayerGR8",
            CameraPixelFormat::BayerGB8 => "BayerGB8",
            CameraPixelFormat::BayerBG8 => "BayerBG8",
            CameraPixelFormat::RGB8 => "RGB8",
        }
    }

    /// From a GenICam entry name (`RGB8Packed` is the GigE Vision 1.x name of `RGB8`);
    /// `None` for formats Ocellus does not read.
    pub fn from_name(name: &str) -> Option<Self> {
        if name == "RGB8Packed" {
            return Some(CameraPixelFormat::RGB8);
        }
        Self::ALL.into_iter().find(|f| f.name() == name)
    }

    /// Bits per pixel on the wire.
    pub const fn bits_per_pixel(self) -> u32 {
        match self {
            CameraPixelFormat::Mono8
            | CameraPixelFormat::BayerRG8
            | CameraPixelFormat::BayerGR8
            | CameraPixelFormat::BayerGB8
            | CameraPixelFormat::BayerBG8 => 8,
            CameraPixelFormat::Mono10p => 10,
            CameraPixelFormat::Mono12p
            | CameraPixelFormat::Mono10Packed
            | CameraPixelFormat::Mono12Packed => 12,
            CameraPixelFormat::Mono10 | CameraPixelFormat::Mono12 | CameraPixelFormat::Mono16 => 16,
            CameraPixelFormat::RGB8 => 24,
        }
    }

    /// Bytes of a `width × height` frame on the wire (packed formats are one bit stream,
    /// rows not padded, as PFNC and GigE Vision lay them out).
    pub const fn frame_bytes(self, width: u32, height: u32) -> usize {
        let bits = width as usize * height as usize * self.bits_per_pixel() as usize;
        bits.div_ceil(8)
    }

    /// What the capture process publishes from it: RGB8 as RGB24, the rest as GRAY8
    /// (the high 8 bits of deeper pixels; a Bayer mosaic as its luminance).
    pub const fn output(self) -> PixelFormat {
        match self {
            CameraPixelFormat::RGB8 => PixelFormat::Rgb24,
            _ => PixelFormat::Gray8,
        }
    }
}

/// How exposures start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TriggerKind {
    /// The camera runs at `fps` on its own clock (`TriggerMode = Off`).
    #[default]
    Free,
    /// The capture process fires `TriggerSoftware` on the rig's trigger grid (rate and
    /// this camera's offset): cameras of one host expose together without a wire.
    Software,
    /// A hardware line (`trigger_line`, `trigger_activation`): a pulse generator or
    /// a master camera's strobe output drives every camera.
    Line,
}

/// Which edge of the trigger line starts an exposure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// `RisingEdge`, the default.
    #[default]
    RisingEdge,
    /// `FallingEdge`.
    FallingEdge,
}

impl Activation {
    /// The GenICam `TriggerActivation` entry.
    pub const fn name(self) -> &'static str {
        match self {
            Activation::RisingEdge => "RisingEdge",
            Activation::FallingEdge => "FallingEdge",
        }
    }
}

/// Which instant of the exposure the camera's frame timestamp marks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StampPoint {
    /// Start of exposure (most GigE Vision and USB3 Vision cameras, and the emulator).
    #[default]
    ExposureStart,
    /// End of exposure.
    ExposureEnd,
}

/// Which clock the camera's timestamps count.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraClockKind {
    /// The camera's own free-running counter: offset and drift are estimated from the
    /// frames' arrivals ([`super::clock`]); stamps are late by the least transport delay.
    #[default]
    Free,
    /// Unix time, ns, on a clock the host's CLOCK_REALTIME follows: a camera synchronised
    /// to the host by PTP (IEEE 1588, `linuxptp` with `phc2sys` on the host) set to UTC,
    /// or Aravis's emulator. Mapped exactly, with no transport delay in it.
    Realtime,
    /// As `realtime` on the TAI timescale (PTP's own, 37 s ahead of UTC): the host's
    /// CLOCK_TAI (its TAI offset set by `phc2sys`/`ptp4l`).
    Tai,
}

/// A raw GenICam feature value of `[cameras.source.features]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum FeatureValue {
    /// A `Boolean` feature.
    Bool(bool),
    /// An `Integer` feature.
    Int(i64),
    /// A `Float` feature.
    Float(f64),
    /// An `Enumeration` entry or a `String` feature.
    Text(String),
}

impl std::fmt::Display for FeatureValue {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            FeatureValue::Bool(b) => write!(f, "{b}"),
            FeatureValue::Int(i) => write!(f, "{i}"),
            FeatureValue::Float(x) => write!(f, "{x}"),
            FeatureValue::Text(s) => write!(f, "{s:?}"),
        }
    }
}

fn default_buffers() -> u32 {
    DEFAULT_BUFFERS
}

fn default_binning() -> u32 {
    1
}

/// `[cameras.source]` of a GenICam camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GenicamConfig {
    /// The source kind (`"genicam"`), kept so the rig's table parses as is.
    #[serde(default, skip_serializing)]
    pub kind: Option<String>,
    /// The camera: its Aravis device id (`Vendor-Model-Serial`, as `ocellus cameras`
    /// lists it), its serial number, its user-defined name or its IP address.
    pub device: String,
    /// The pixel format on the wire. Default `Mono8`.
    #[serde(default = "default_pixel_format")]
    pub pixel_format: CameraPixelFormat,
    /// Region of interest, pixels after binning; default the whole sensor.
    pub width: Option<u32>,
    /// See `width`.
    pub height: Option<u32>,
    /// Left edge of the region, pixels. Default 0.
    #[serde(default)]
    pub offset_x: u32,
    /// Top edge of the region, pixels. Default 0.
    #[serde(default)]
    pub offset_y: u32,
    /// Horizontal and vertical binning factor. Default 1.
    #[serde(default = "default_binning")]
    pub binning: u32,
    /// Exposure time, µs; default the camera's (auto exposure is turned off either way:
    /// marker detection needs a fixed exposure).
    pub exposure_us: Option<f64>,
    /// Analogue gain, dB; default the camera's.
    pub gain_db: Option<f64>,
    /// Free-running frame rate, Hz; default the rig's trigger rate. Ignored when
    /// triggered (the trigger sets the rate).
    pub fps: Option<f64>,
    /// GigE Vision stream packet size, bytes (`GevSCPSPacketSize`); default negotiated
    /// with the camera (the largest the path carries). Needs the link's MTU.
    pub packet_size: Option<u32>,
    /// GigE Vision inter-packet delay, ns (`GevSCPD`): spreads a frame's packets so that
    /// several cameras on one switch port do not overflow it. Default the camera's.
    pub packet_delay_ns: Option<u64>,
    /// `free`, `software` or `line`. Default `free`.
    #[serde(default)]
    pub trigger: TriggerKind,
    /// The line of a `line` trigger (`Line0`, `Line1`, …).
    pub trigger_line: Option<String>,
    /// The edge of a `line` trigger. Default `rising_edge`.
    pub trigger_activation: Option<Activation>,
    /// Which clock the camera's timestamps count: `free`, `realtime` or `tai`. Default
    /// `free`.
    #[serde(default)]
    pub clock: CameraClockKind,
    /// Which instant the camera's timestamps mark. Default `exposure_start`.
    #[serde(default)]
    pub stamp: StampPoint,
    /// Stream buffers. Default 4.
    #[serde(default = "default_buffers")]
    pub buffers: u32,
    /// Raw GenICam features by name, set after everything above in name order
    /// (`ReverseX = true`, `LineSelector = "Line1"`, …). The camera's own names.
    #[serde(default)]
    pub features: BTreeMap<String, FeatureValue>,
    /// The rig's trigger grid for this camera (rate and offset), filled in by the
    /// capture process: the software trigger fires on it, every mode reports its
    /// offset from it.
    #[serde(skip)]
    pub schedule: Option<TriggerSchedule>,
}

fn default_pixel_format() -> CameraPixelFormat {
    CameraPixelFormat::Mono8
}

impl GenicamConfig {
    /// A configuration of `device` with every default.
    pub fn new(device: impl Into<String>) -> Self {
        GenicamConfig {
            kind: None,
            device: device.into(),
            pixel_format: CameraPixelFormat::Mono8,
            width: None,
            height: None,
            offset_x: 0,
            offset_y: 0,
            binning: 1,
            exposure_us: None,
            gain_db: None,
            fps: None,
            packet_size: None,
            packet_delay_ns: None,
            trigger: TriggerKind::Free,
            trigger_line: None,
            trigger_activation: None,
            clock: CameraClockKind::Free,
            stamp: StampPoint::ExposureStart,
            buffers: DEFAULT_BUFFERS,
            features: BTreeMap::new(),
            schedule: None,
        }
    }

    /// Checks every field; the error names it (`cameras.source.exposure_us`) and says
    /// what is accepted.
    pub fn validate(&self, camera: &str) -> Result<(), String> {
        let bad = |field: &str, why: String| {
            Err(format!("camera '{camera}': cameras.source.{field}: {why}"))
        };
        if let Some(kind) = &self.kind
            && kind != "genicam"
        {
            return bad("kind", format!("{kind:?} is not a GenICam source"));
        }
        if self.device.trim().is_empty() {
            return bad(
                "device",
                "is empty: give the camera's id, serial, user name or IP address \
                 (`ocellus cameras` lists them)"
                    .into(),
            );
        }
        for (field, v) in [("width", self.width), ("height", self.height)] {
            if let Some(v) = v
                && !(1..=MAX_DIMENSION).contains(&v)
            {
                return bad(field, format!("{v} is not in 1..={MAX_DIMENSION}"));
            }
        }
        for (field, v) in [("offset_x", self.offset_x), ("offset_y", self.offset_y)] {
            if v >= MAX_DIMENSION {
                return bad(field, format!("{v} is not below {MAX_DIMENSION}"));
            }
        }
        if !(1..=MAX_BINNING).contains(&self.binning) {
            return bad(
                "binning",
                format!("{} is not in 1..={MAX_BINNING}", self.binning),
            );
        }
        if let Some(e) = self.exposure_us
            && !(e.is_finite() && e > 0.0 && e <= MAX_EXPOSURE_US)
        {
            return bad(
                "exposure_us",
                format!("{e} is not in (0, {MAX_EXPOSURE_US}]"),
            );
        }
        if let Some(g) = self.gain_db
            && !(g.is_finite() && (-100.0..=100.0).contains(&g))
        {
            return bad("gain_db", format!("{g} is not in [-100, 100] dB"));
        }
        if let Some(f) = self.fps
            && !(f.is_finite() && f > 0.0 && f <= MAX_FPS)
        {
            return bad("fps", format!("{f} is not in (0, {MAX_FPS}] Hz"));
        }
        if let (Some(e), Some(f)) = (self.exposure_us, self.fps)
            && self.trigger == TriggerKind::Free
            && e * f > 1e6
        {
            return bad(
                "exposure_us",
                format!("{e} µs is longer than a frame at {f} Hz"),
            );
        }
        if let Some(p) = self.packet_size
            && !PACKET_SIZE_RANGE.contains(&p)
        {
            return bad(
                "packet_size",
                format!(
                    "{p} is not in {}..={} bytes",
                    PACKET_SIZE_RANGE.start(),
                    PACKET_SIZE_RANGE.end()
                ),
            );
        }
        if let Some(d) = self.packet_delay_ns
            && d > MAX_PACKET_DELAY_NS
        {
            return bad(
                "packet_delay_ns",
                format!("{d} is above {MAX_PACKET_DELAY_NS} ns"),
            );
        }
        match (self.trigger, &self.trigger_line) {
            (TriggerKind::Line, None) => {
                return bad(
                    "trigger_line",
                    "a `line` trigger needs its line (\"Line0\", …)".into(),
                );
            }
            (TriggerKind::Line, Some(l)) if !is_feature_name(l) => {
                return bad("trigger_line", format!("{l:?} is not a GenICam line name"));
            }
            (TriggerKind::Free | TriggerKind::Software, Some(_)) => {
                return bad(
                    "trigger_line",
                    "only a `line` trigger has a line (set trigger = \"line\")".into(),
                );
            }
            _ => {}
        }
        if self.trigger != TriggerKind::Line && self.trigger_activation.is_some() {
            return bad(
                "trigger_activation",
                "only a `line` trigger has an edge (set trigger = \"line\")".into(),
            );
        }
        if !(2..=MAX_BUFFERS).contains(&self.buffers) {
            return bad(
                "buffers",
                format!("{} is not in 2..={MAX_BUFFERS}", self.buffers),
            );
        }
        for (name, value) in &self.features {
            if !is_feature_name(name) {
                return bad(
                    "features",
                    format!("{name:?} is not a GenICam feature name (letters, digits, _)"),
                );
            }
            if let FeatureValue::Float(x) = value
                && !x.is_finite()
            {
                return bad(&format!("features.{name}"), format!("{x} is not finite"));
            }
            if let FeatureValue::Text(s) = value
                && s.len() > 256
            {
                return bad(
                    &format!("features.{name}"),
                    "is longer than 256 bytes".into(),
                );
            }
        }
        Ok(())
    }
}

/// A GenICam name: a C identifier, as the standard's XML requires.
pub fn is_feature_name(s: &str) -> bool {
    let mut chars = s.chars();
    chars
        .next()
        .is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
        && s.len() <= 128
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<GenicamConfig, String> {
        let c: GenicamConfig = toml::from_str(text).map_err(|e| e.to_string())?;
        c.validate("cam_a")?;
        Ok(c)
    }

    #[test]
    fn a_full_table_parses() {
        let c = parse(
            "kind = \"genicam\"\ndevice = \"Aravis-Fake-GV01\"\npixel_format = \"Mono12p\"\n\
             width = 320\nheight = 240\noffset_x = 8\noffset_y = 4\nbinning = 2\n\
             exposure_us = 1500.0\ngain_db = 3.0\nfps = 100.0\npacket_size = 1400\n\
             packet_delay_ns = 2000\ntrigger = \"line\"\ntrigger_line = \"Line1\"\n\
             trigger_activation = \"falling_edge\"\nstamp = \"exposure_end\"\nbuffers = 8\n\
             clock = \"tai\"\n\
             [features]\nReverseX = true\nBlackLevel = 4\nGamma = 1.0\nLineMode = \"Output\"\n",
        )
        .unwrap();
        assert_eq!(c.pixel_format, CameraPixelFormat::Mono12p);
        assert_eq!(
            (c.width, c.height, c.offset_x, c.offset_y),
            (Some(320), Some(240), 8, 4)
        );
        assert_eq!(c.trigger, TriggerKind::Line);
        assert_eq!(c.clock, CameraClockKind::Tai);
        assert_eq!(c.trigger_activation, Some(Activation::FallingEdge));
        assert_eq!(c.features["ReverseX"], FeatureValue::Bool(true));
        assert_eq!(c.features["BlackLevel"], FeatureValue::Int(4));
        assert_eq!(c.features["Gamma"], FeatureValue::Float(1.0));
        assert_eq!(c.features["LineMode"], FeatureValue::Text("Output".into()));
        let d = parse("device = \"192.168.1.20\"").unwrap();
        assert_eq!(d, GenicamConfig::new("192.168.1.20"));
    }

    #[test]
    fn bad_values_name_the_field() {
        for (text, field) in [
            ("device = \" \"", "cameras.source.device"),
            ("device = \"x\"\nwidth = 0", "cameras.source.width"),
            ("device = \"x\"\nbinning = 0", "cameras.source.binning"),
            (
                "device = \"x\"\nexposure_us = -1.0",
                "cameras.source.exposure_us",
            ),
            (
                "device = \"x\"\nexposure_us = nan",
                "cameras.source.exposure_us",
            ),
            (
                "device = \"x\"\nexposure_us = 20000.0\nfps = 100.0",
                "cameras.source.exposure_us",
            ),
            ("device = \"x\"\nfps = 0.0", "cameras.source.fps"),
            ("device = \"x\"\ngain_db = inf", "cameras.source.gain_db"),
            (
                "device = \"x\"\npacket_size = 100",
                "cameras.source.packet_size",
            ),
            (
                "device = \"x\"\npacket_delay_ns = 5000000",
                "cameras.source.packet_delay_ns",
            ),
            (
                "device = \"x\"\ntrigger = \"line\"",
                "cameras.source.trigger_line",
            ),
            (
                "device = \"x\"\ntrigger_line = \"Line0\"",
                "cameras.source.trigger_line",
            ),
            (
                "device = \"x\"\ntrigger_activation = \"rising_edge\"",
                "cameras.source.trigger_activation",
            ),
            ("device = \"x\"\nbuffers = 1", "cameras.source.buffers"),
            (
                "device = \"x\"\n[features]\n\"Bad Name\" = 1",
                "cameras.source.features",
            ),
            (
                "device = \"x\"\n[features]\nGain = nan",
                "cameras.source.features.Gain",
            ),
            ("kind = \"v4l2\"\ndevice = \"x\"", "cameras.source.kind"),
        ] {
            let e = parse(text).unwrap_err();
            assert!(e.contains(field), "{text}: {e}");
            assert!(e.contains("cam_a"), "{text}: {e}");
        }
        assert!(
            parse("device = \"x\"\nexposure = 3")
                .unwrap_err()
                .contains("unknown field")
        );
        assert!(parse("device = \"x\"\npixel_format = \"YUV422\"").is_err());
    }

    #[test]
    fn formats_round_trip_their_names_and_sizes() {
        for f in CameraPixelFormat::ALL {
            assert_eq!(CameraPixelFormat::from_name(f.name()), Some(f));
        }
        assert_eq!(
            CameraPixelFormat::from_name("RGB8Packed"),
            Some(CameraPixelFormat::RGB8)
        );
        assert_eq!(CameraPixelFormat::from_name("YUV422Packed"), None);
        assert_eq!(CameraPixelFormat::Mono10p.frame_bytes(4, 1), 5);
        assert_eq!(CameraPixelFormat::Mono12p.frame_bytes(2, 1), 3);
        assert_eq!(
            CameraPixelFormat::Mono12Packed.frame_bytes(640, 480),
            640 * 480 * 3 / 2
        );
        assert_eq!(CameraPixelFormat::Mono16.frame_bytes(3, 2), 12);
        assert_eq!(CameraPixelFormat::RGB8.output(), PixelFormat::Rgb24);
        assert_eq!(CameraPixelFormat::BayerRG8.output(), PixelFormat::Gray8);
    }
}

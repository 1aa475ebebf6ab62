//! What a V4L2 camera is asked for, as the rig file says it: device node, resolution, frame
//! rate, the pixel format on the wire from the camera, the exposure, and the pixel format
//! the capture process publishes. Validated once by [`V4l2Config::validate`] (the source's
//! constructor calls it), never in the frame loop.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

use crate::image::PixelFormat;
use crate::source::TriggerSchedule;

/// Highest accepted frame rate, Hz: faster than any UVC or CSI camera we know of, so a
/// larger value is a typo (a period in µs written as a rate).
pub const MAX_FPS: u32 = 1000;
/// Largest accepted width or height, pixels (8K).
pub const MAX_DIMENSION: u32 = 8192;
/// Default number of mmap buffers: 4 lets the driver fill one while we convert one with
/// two spare for jitter, the v4l crate's own default.
pub const DEFAULT_BUFFERS: u32 = 4;
/// Most mmap buffers accepted (drivers cap at 32, `VIDEO_MAX_FRAME`).
pub const MAX_BUFFERS: u32 = 32;

/// The pixel format the camera sends (a V4L2 FourCC).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CameraPixelFormat {
    /// `GREY`: 8-bit luminance (monochrome and IR cameras).
    #[serde(rename = "GREY")]
    Grey,
    /// `YUYV`: packed 4:2:2 Y0 U Y1 V (every UVC camera offers it uncompressed).
    #[serde(rename = "YUYV")]
    Yuyv,
    /// `MJPG`: motion JPEG, one JPEG per frame (what UVC cameras use for high rates).
    #[serde(rename = "MJPG")]
    Mjpg,
    /// `RGB3`: packed 8-bit R, G, B.
    #[serde(rename = "RGB3")]
    Rgb3,
}

impl CameraPixelFormat {
    /// The four characters of the V4L2 code.
    pub const fn fourcc(self) -> [u8; 4] {
        match self {
            CameraPixelFormat::Grey => *b"GREY",
            CameraPixelFormat::Yuyv => *b"YUYV",
            CameraPixelFormat::Mjpg => *b"MJPG",
            CameraPixelFormat::Rgb3 => *b"RGB3",
        }
    }

    /// From the four characters of a V4L2 code; `None` for formats Ocellus does not read.
    pub fn from_fourcc(code: [u8; 4]) -> Option<Self> {
        match &code {
            b"GREY" => Some(CameraPixelFormat::Grey),
            b"YUYV" => Some(CameraPixelFormat::Yuyv),
            b"MJPG" => Some(CameraPixelFormat::Mjpg),
            b"RGB3" => Some(CameraPixelFormat::Rgb3),
            _ => None,
        }
    }

    /// Bytes per pixel of the uncompressed formats; `None` for MJPEG.
    pub const fn bytes_per_pixel(self) -> Option<usize> {
        match self {
            CameraPixelFormat::Grey => Some(1),
            CameraPixelFormat::Yuyv => Some(2),
            CameraPixelFormat::Rgb3 => Some(3),
            CameraPixelFormat::Mjpg => None,
        }
    }

    /// The published formats this camera format converts into: GREY → GRAY8; YUYV →
    /// YUYV (passthrough), GRAY8 (the Y plane, for bright markers) or RGB24 (for colour);
    /// MJPEG → GRAY8 or RGB24; RGB3 → RGB24.
    pub fn can_output(self, output: OutputFormat) -> bool {
        matches!(
            (self, output),
            (CameraPixelFormat::Grey, OutputFormat::Gray8)
                | (CameraPixelFormat::Yuyv, _)
                | (
                    CameraPixelFormat::Mjpg,
                    OutputFormat::Gray8 | OutputFormat::Rgb24
                )
                | (CameraPixelFormat::Rgb3, OutputFormat::Rgb24)
        )
    }
}

/// The pixel format the capture process publishes (what detection sees).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OutputFormat {
    /// One byte of luminance per pixel (bright-marker detection).
    Gray8,
    /// R, G, B (colour detection).
    Rgb24,
    /// YUYV as the camera sent it (colour detection on YUV ranges, no conversion cost).
    Yuyv,
}

impl From<OutputFormat> for PixelFormat {
    fn from(f: OutputFormat) -> PixelFormat {
        match f {
            OutputFormat::Gray8 => PixelFormat::Gray8,
            OutputFormat::Rgb24 => PixelFormat::Rgb24,
            OutputFormat::Yuyv => PixelFormat::Yuyv,
        }
    }
}

/// Which instant of a frame the driver's timestamp marks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StampPoint {
    /// Believe the driver's `V4L2_BUF_FLAG_TSTAMP_SRC_*` flag (start of exposure or end
    /// of frame). Default: it is the only statement the driver makes.
    #[default]
    Auto,
    /// The stamp is the start of exposure: mid-exposure = stamp + exposure / 2.
    StartOfExposure,
    /// The stamp is the end of exposure: mid-exposure = stamp − exposure / 2. Choose this
    /// for a `uvcvideo` camera whose stamps you measured to be late: `uvcvideo` flags its
    /// stamps "start of exposure", but for cameras without usable PTS/SCR clock data they
    /// are the host time of the frame's first USB packet, which arrives after the exposure.
    EndOfExposure,
}

/// One V4L2 camera in the rig file.
///
/// ```toml
/// device = "/dev/video0"
/// width = 640
/// height = 480
/// fps = 30
/// pixel_format = "YUYV"
/// exposure_us = 2000
/// output = "gray8"
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct V4l2Config {
    /// Device node, e.g. `/dev/video0` (a `/dev/v4l/by-id/...` link keeps its camera
    /// across reboots and replugs).
    pub device: PathBuf,
    /// Width, pixels; the driver must grant exactly this.
    pub width: u32,
    /// Height, pixels; the driver must grant exactly this.
    pub height: u32,
    /// Frame rate, Hz; the driver must grant it within `FPS_TOLERANCE` (1 %).
    pub fps: u32,
    /// The format the camera sends.
    pub pixel_format: CameraPixelFormat,
    /// Manual exposure time, µs (must fit in a frame period); `None` leaves the camera's
    /// exposure mode as it is (often auto exposure, whose time is then unknown and the
    /// stamps are not moved to mid-exposure).
    #[serde(default)]
    pub exposure_us: Option<u32>,
    /// The format published to the fusion stage (see [`CameraPixelFormat::can_output`]).
    pub output: OutputFormat,
    /// Which instant the driver's stamps mark. Default [`StampPoint::Auto`].
    #[serde(default)]
    pub stamp_point: StampPoint,
    /// mmap buffers to request. Default [`DEFAULT_BUFFERS`].
    #[serde(default = "default_buffers")]
    pub buffers: u32,
    /// The rig's common trigger schedule, set by the capture process (not read from the
    /// camera's table): a free-running camera then reports its measured offset from it
    /// as `trigger_offset_ns`; `None` reports 0.
    #[serde(skip)]
    pub schedule: Option<TriggerSchedule>,
}

fn default_buffers() -> u32 {
    DEFAULT_BUFFERS
}

impl V4l2Config {
    /// Checks every field; the error names the camera, the field and the value.
    pub fn validate(&self, camera: &str) -> Result<(), String> {
        let bad = |field: &str, value: String, why: &str| {
            format!(
                "camera '{camera}' ({}): {field} = {value}: {why}",
                self.device.display()
            )
        };
        if self.device.as_os_str().is_empty() {
            return Err(bad("device", "\"\"".into(), "empty device path"));
        }
        for (field, v) in [("width", self.width), ("height", self.height)] {
            if v == 0 || v > MAX_DIMENSION {
                return Err(bad(
                    field,
                    v.to_string(),
                    &format!("must be in 1..={MAX_DIMENSION}"),
                ));
            }
        }
        if !self.width.is_multiple_of(2)
            && (self.pixel_format == CameraPixelFormat::Yuyv || self.output == OutputFormat::Yuyv)
        {
            return Err(bad(
                "width",
                self.width.to_string(),
                "YUYV needs an even width (pixels come in pairs)",
            ));
        }
        if self.fps == 0 || self.fps > MAX_FPS {
            return Err(bad(
                "fps",
                self.fps.to_string(),
                &format!("must be in 1..={MAX_FPS}"),
            ));
        }
        if let Some(us) = self.exposure_us {
            let period_us = 1_000_000 / self.fps;
            if us == 0 || us > period_us {
                return Err(bad(
                    "exposure_us",
                    us.to_string(),
                    &format!(
                        "must be in 1..={period_us} (one frame period at {} Hz)",
                        self.fps
                    ),
                ));
            }
        }
        if !self.pixel_format.can_output(self.output) {
            return Err(bad(
                "output",
                format!("{:?}", self.output).to_lowercase(),
                &format!(
                    "cannot be made from pixel_format {:?} (GREY→gray8; YUYV→yuyv|gray8|rgb24; \
                     MJPG→gray8|rgb24; RGB3→rgb24)",
                    String::from_utf8_lossy(&self.pixel_format.fourcc())
                ),
            ));
        }
        if self.buffers < 2 || self.buffers > MAX_BUFFERS {
            return Err(bad(
                "buffers",
                self.buffers.to_string(),
                &format!("must be in 2..={MAX_BUFFERS}"),
            ));
        }
        Ok(())
    }

    /// The exposure time asked for, ns.
    pub fn exposure_ns(&self) -> Option<u64> {
        self.exposure_us.map(|us| u64::from(us) * 1_000)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(s: &str) -> Result<V4l2Config, toml::de::Error> {
        toml::from_str(s)
    }

    const GOOD: &str = r#"
        device = "/dev/video0"
        width = 640
        height = 480
        fps = 30
        pixel_format = "YUYV"
        exposure_us = 2000
        output = "gray8"
    "#;

    #[test]
    fn reads_the_rig_table_with_defaults() {
        let c = parse(GOOD).unwrap();
        assert_eq!(c.device, PathBuf::from("/dev/video0"));
        assert_eq!(c.pixel_format, CameraPixelFormat::Yuyv);
        assert_eq!(c.output, OutputFormat::Gray8);
        assert_eq!(c.exposure_us, Some(2000));
        assert_eq!(c.exposure_ns(), Some(2_000_000));
        assert_eq!(c.stamp_point, StampPoint::Auto);
        assert_eq!(c.buffers, DEFAULT_BUFFERS);
        assert_eq!(c.schedule, None);
        c.validate("cam0").unwrap();
    }

    #[test]
    fn unknown_fields_and_formats_are_rejected() {
        let typo = format!("{GOOD}\nexposure = 3");
        assert!(parse(&typo).unwrap_err().to_string().contains("exposure"));
        let nv12 = GOOD.replace("\"YUYV\"", "\"NV12\"");
        assert!(parse(&nv12).is_err());
        let schedule = format!("{GOOD}\nschedule = 3");
        assert!(
            parse(&schedule).is_err(),
            "the schedule is not a rig-table field"
        );
    }

    #[test]
    fn validation_names_camera_field_and_value() {
        let mut c = parse(GOOD).unwrap();
        c.exposure_us = Some(40_000);
        let e = c.validate("cam3").unwrap_err();
        assert!(e.contains("cam3") && e.contains("/dev/video0"), "{e}");
        assert!(e.contains("exposure_us = 40000"), "{e}");

        let mut c = parse(GOOD).unwrap();
        c.width = 641;
        assert!(c.validate("cam").unwrap_err().contains("width = 641"));

        let mut c = parse(GOOD).unwrap();
        c.fps = 0;
        assert!(c.validate("cam").unwrap_err().contains("fps = 0"));

        let mut c = parse(GOOD).unwrap();
        c.pixel_format = CameraPixelFormat::Mjpg;
        c.output = OutputFormat::Yuyv;
        assert!(c.validate("cam").unwrap_err().contains("output = yuyv"));
    }

    #[test]
    fn conversion_table() {
        use CameraPixelFormat as C;
        use OutputFormat as O;
        assert!(C::Grey.can_output(O::Gray8));
        assert!(!C::Grey.can_output(O::Rgb24));
        assert!(C::Yuyv.can_output(O::Yuyv));
        assert!(C::Yuyv.can_output(O::Gray8));
        assert!(C::Yuyv.can_output(O::Rgb24));
        assert!(C::Mjpg.can_output(O::Gray8));
        assert!(C::Mjpg.can_output(O::Rgb24));
        assert!(!C::Mjpg.can_output(O::Yuyv));
        assert!(C::Rgb3.can_output(O::Rgb24));
        assert!(!C::Rgb3.can_output(O::Yuyv));
        for f in [C::Grey, C::Yuyv, C::Mjpg, C::Rgb3] {
            assert_eq!(C::from_fourcc(f.fourcc()), Some(f));
        }
        assert_eq!(C::from_fourcc(*b"NV12"), None);
    }
}

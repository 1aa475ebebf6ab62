//! Which V4L2 cameras this machine has and what each offers (formats, sizes, rates): for
//! `ocellus cameras` and for error messages when a camera refuses a setting.

use std::fmt;
use std::path::{Path, PathBuf};

use v4l::Device;
use v4l::format::description::Flags as FormatFlags;
use v4l::frameinterval::FrameIntervalEnum;
use v4l::framesize::FrameSizeEnum;
use v4l::video::Capture;

use super::config::CameraPixelFormat;

/// Frame rates offered at one size.
#[derive(Debug, Clone, PartialEq)]
pub enum RateInfo {
    /// One rate, Hz.
    Discrete(f64),
    /// Any rate in a range, Hz.
    Range {
        /// Slowest, Hz.
        min_fps: f64,
        /// Fastest, Hz.
        max_fps: f64,
    },
}

/// Frame sizes offered for one format.
#[derive(Debug, Clone, PartialEq)]
pub enum SizeInfo {
    /// One size and its rates.
    Discrete {
        /// Width, pixels.
        width: u32,
        /// Height, pixels.
        height: u32,
        /// Rates at this size (empty if the driver does not enumerate them).
        rates: Vec<RateInfo>,
    },
    /// Any size on a grid (rates not enumerated: they depend on the size).
    Stepwise {
        /// Narrowest, pixels.
        min_width: u32,
        /// Widest, pixels.
        max_width: u32,
        /// Width step, pixels.
        step_width: u32,
        /// Lowest, pixels.
        min_height: u32,
        /// Highest, pixels.
        max_height: u32,
        /// Height step, pixels.
        step_height: u32,
    },
}

/// One pixel format a camera offers.
#[derive(Debug, Clone, PartialEq)]
pub struct FormatInfo {
    /// The V4L2 FourCC, as text (`"YUYV"`).
    pub fourcc: String,
    /// The driver's description.
    pub description: String,
    /// Compressed (MJPEG, H.264, …).
    pub compressed: bool,
    /// Emulated by libv4lconvert rather than sent by the camera.
    pub emulated: bool,
    /// The rig-file value if Ocellus reads this format.
    pub supported: Option<CameraPixelFormat>,
    /// Sizes.
    pub sizes: Vec<SizeInfo>,
}

/// One video-capture node.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraInfo {
    /// Device node.
    pub path: PathBuf,
    /// Card name (the camera's product name for UVC cameras).
    pub card: String,
    /// Kernel driver (`uvcvideo`, `v4l2 loopback`, …).
    pub driver: String,
    /// Bus (`usb-0000:00:14.0-1`): tells two identical cameras apart.
    pub bus: String,
    /// Formats.
    pub formats: Vec<FormatInfo>,
}

fn fps_of(f: v4l::Fraction) -> f64 {
    if f.numerator == 0 {
        0.0
    } else {
        f64::from(f.denominator) / f64::from(f.numerator)
    }
}

/// The formats a device offers; enumeration errors of one format or size leave it out.
pub fn formats(device: &Device) -> Vec<FormatInfo> {
    let Ok(descriptions) = device.enum_formats() else {
        return Vec::new();
    };
    descriptions
        .into_iter()
        .map(|d| {
            let sizes = device
                .enum_framesizes(d.fourcc)
                .unwrap_or_default()
                .into_iter()
                .map(|s| match s.size {
                    FrameSizeEnum::Discrete(ds) => {
                        let rates = device
                            .enum_frameintervals(d.fourcc, ds.width, ds.height)
                            .unwrap_or_default()
                            .into_iter()
                            .map(|i| match i.interval {
                                FrameIntervalEnum::Discrete(f) => RateInfo::Discrete(fps_of(f)),
                                FrameIntervalEnum::Stepwise(sw) => RateInfo::Range {
                                    min_fps: fps_of(sw.max),
                                    max_fps: fps_of(sw.min),
                                },
                            })
                            .collect();
                        SizeInfo::Discrete {
                            width: ds.width,
                            height: ds.height,
                            rates,
                        }
                    }
                    FrameSizeEnum::Stepwise(sw) => SizeInfo::Stepwise {
                        min_width: sw.min_width,
                        max_width: sw.max_width,
                        step_width: sw.step_width,
                        min_height: sw.min_height,
                        max_height: sw.max_height,
                        step_height: sw.step_height,
                    },
                })
                .collect();
            FormatInfo {
                fourcc: String::from_utf8_lossy(&d.fourcc.repr).into_owned(),
                description: d.description,
                compressed: d.flags.contains(FormatFlags::COMPRESSED),
                emulated: d.flags.contains(FormatFlags::EMULATED),
                supported: CameraPixelFormat::from_fourcc(d.fourcc.repr),
                sizes,
            }
        })
        .collect()
}

/// A one-line summary of a device's formats and sizes, for error messages.
pub fn describe_formats(device: &Device) -> String {
    let f = formats(device);
    if f.is_empty() {
        return "(the driver lists no formats)".into();
    }
    f.iter()
        .map(|f| {
            let sizes: Vec<String> = f.sizes.iter().map(size_text).collect();
            format!("{} [{}]", f.fourcc, sizes.join(", "))
        })
        .collect::<Vec<_>>()
        .join("; ")
}

fn rate_text(r: &RateInfo) -> String {
    match r {
        RateInfo::Discrete(f) => format!("{f:.4}")
            .trim_end_matches('0')
            .trim_end_matches('.')
            .to_string(),
        RateInfo::Range { min_fps, max_fps } => format!("{min_fps:.1}–{max_fps:.1}"),
    }
}

fn size_text(s: &SizeInfo) -> String {
    match s {
        SizeInfo::Discrete {
            width,
            height,
            rates,
        } => {
            let r: Vec<String> = rates.iter().map(rate_text).collect();
            if r.is_empty() {
                format!("{width}x{height}")
            } else {
                format!("{width}x{height}@{}", r.join("/"))
            }
        }
        SizeInfo::Stepwise {
            min_width,
            max_width,
            step_width,
            min_height,
            max_height,
            step_height,
        } => format!(
            "{min_width}–{max_width}/{step_width} x {min_height}–{max_height}/{step_height}"
        ),
    }
}

impl fmt::Display for CameraInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{}  {} ({}, {})",
            self.path.display(),
            self.card,
            self.driver,
            self.bus
        )?;
        for fmt in &self.formats {
            let note = match (fmt.supported, fmt.emulated) {
                (None, _) => "  (not read by Ocellus)",
                (Some(_), true) => "  (emulated)",
                _ => "",
            };
            writeln!(f, "  {} {}{note}", fmt.fourcc, fmt.description)?;
            for s in &fmt.sizes {
                writeln!(f, "    {}", size_text(s))?;
            }
        }
        Ok(())
    }
}

impl CameraInfo {
    /// A starting `[[cameras]]` block for this camera, named `name`: the first format
    /// Ocellus reads that the camera itself sends (GREY, then YUYV, MJPG, RGB3), at its
    /// largest size and that size's fastest rate, published as GRAY8 (RGB3 as RGB24);
    /// `None` if it offers nothing Ocellus reads.
    pub fn rig_block(&self, name: &str) -> Option<String> {
        let order = [
            CameraPixelFormat::Grey,
            CameraPixelFormat::Yuyv,
            CameraPixelFormat::Mjpg,
            CameraPixelFormat::Rgb3,
        ];
        let format = order.iter().find_map(|want| {
            self.formats
                .iter()
                .find(|f| f.supported == Some(*want) && !f.emulated)
        })?;
        let pixel = format.supported?;
        // Largest size; among its rates the fastest (30 Hz when the driver lists none).
        let (width, height, fps) = format
            .sizes
            .iter()
            .map(|s| match s {
                SizeInfo::Discrete {
                    width,
                    height,
                    rates,
                } => {
                    let fps = rates
                        .iter()
                        .map(|r| match r {
                            RateInfo::Discrete(f) => *f,
                            RateInfo::Range { max_fps, .. } => *max_fps,
                        })
                        .fold(0.0f64, f64::max);
                    (*width, *height, if fps > 0.0 { fps } else { 30.0 })
                }
                SizeInfo::Stepwise {
                    max_width,
                    max_height,
                    ..
                } => (*max_width, *max_height, 30.0),
            })
            .max_by_key(|&(w, h, _)| u64::from(w) * u64::from(h))?;
        let output = if pixel == CameraPixelFormat::Rgb3 {
            "rgb24"
        } else {
            "gray8"
        };
        let code = String::from_utf8_lossy(&pixel.fourcc()).into_owned();
        Some(format!(
            "[[cameras]]\nname = \"{name}\"\n[cameras.source]\nkind = \"v4l2\"\n\
             device = \"{}\"    # {}, {} ({}); a /dev/v4l/by-id/ link survives replugs\n\
             width = {width}\nheight = {height}\nfps = {}\npixel_format = \"{code}\"\n\
             output = \"{output}\"\n",
            self.path
                .display()
                .to_string()
                .replace('\\', "\\\\")
                .replace('"', "\\\""),
            self.card.replace('"', "'"),
            self.driver.replace('"', "'"),
            self.bus.replace('"', "'"),
            fps.round().max(1.0) as u32,
        ))
    }
}

/// One device node: `Ok(None)` if it is not a streaming video-capture node (the
/// metadata nodes UVC cameras also create).
pub fn query_device(path: &Path) -> std::io::Result<Option<CameraInfo>> {
    let device = Device::with_path(path)?;
    let caps = device.query_caps()?;
    let needed = v4l::capability::Flags::VIDEO_CAPTURE | v4l::capability::Flags::STREAMING;
    if !caps.capabilities.contains(needed) {
        return Ok(None);
    }
    Ok(Some(CameraInfo {
        path: path.to_path_buf(),
        card: caps.card,
        driver: caps.driver,
        bus: caps.bus,
        formats: formats(&device),
    }))
}

/// Every video-capture node under `/dev/video*`, sorted by path, with what it offers.
/// Nodes that cannot be opened (busy, no permission) come back as errors naming the node.
pub fn enumerate() -> Vec<Result<CameraInfo, String>> {
    let mut nodes: Vec<PathBuf> = v4l::context::enum_devices()
        .iter()
        .map(|n| n.path().to_path_buf())
        .collect();
    nodes.sort();
    nodes
        .into_iter()
        .filter_map(|p| match query_device(&p) {
            Ok(info) => info.map(Ok),
            Err(e) => Some(Err(format!("{}: {e}", p.display()))),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::v4l2::V4l2Config;

    fn format(
        fourcc: &str,
        supported: Option<CameraPixelFormat>,
        sizes: Vec<SizeInfo>,
    ) -> FormatInfo {
        FormatInfo {
            fourcc: fourcc.into(),
            description: fourcc.into(),
            compressed: fourcc == "MJPG",
            emulated: false,
            supported,
            sizes,
        }
    }

    fn size(width: u32, height: u32, rates: &[f64]) -> SizeInfo {
        SizeInfo::Discrete {
            width,
            height,
            rates: rates.iter().map(|&f| RateInfo::Discrete(f)).collect(),
        }
    }

    #[test]
    fn a_webcams_block_takes_its_uncompressed_format_at_its_largest_size() {
        let info = CameraInfo {
            path: "/dev/video0".into(),
            card: "HD Webcam \"C270\"".into(),
            driver: "uvcvideo".into(),
            bus: "usb-0000:00:14.0-1".into(),
            formats: vec![
                format(
                    "MJPG",
                    Some(CameraPixelFormat::Mjpg),
                    vec![size(1920, 1080, &[30.0])],
                ),
                format(
                    "YUYV",
                    Some(CameraPixelFormat::Yuyv),
                    vec![size(640, 480, &[30.0, 15.0]), size(1280, 720, &[10.0, 7.5])],
                ),
            ],
        };
        let block = info.rig_block("cam_a").unwrap();
        let table: toml::Table = toml::from_str(&block).unwrap();
        let source = table["cameras"].as_array().unwrap()[0]["source"].clone();
        let mut source = source.as_table().unwrap().clone();
        assert_eq!(source.remove("kind").unwrap().as_str(), Some("v4l2"));
        let config: V4l2Config = source.try_into().unwrap();
        config.validate("cam_a").unwrap();
        assert_eq!((config.width, config.height, config.fps), (1280, 720, 10));
        assert_eq!(config.pixel_format, CameraPixelFormat::Yuyv);
        assert_eq!(config.device, PathBuf::from("/dev/video0"));
        // Nothing Ocellus reads: no block.
        let h264 = CameraInfo {
            formats: vec![format("H264", None, vec![size(1920, 1080, &[30.0])])],
            ..info
        };
        assert_eq!(h264.rig_block("cam_b"), None);
    }
}

//! [`V4l2Source`]: a V4L2 camera as a [`FrameSource`], on the `v4l` crate's mmap stream.
//!
//! Opening negotiates format, size, frame interval and exposure, then reads back what the
//! driver granted and refuses to run on anything else (a camera silently running at
//! another size or rate would poison calibration and frame-set assembly). The frame loop
//! converts the mmap buffer straight into the caller's buffer, stamps it (see
//! [`super::timestamp`]) and reports the driver's sequence number.

use std::io;
use std::time::Duration;

use ocellus_clock::monotonic_ns;
use v4l::buffer::Type as BufferType;
use v4l::control::{Control, Value};
use v4l::format::Quantization;
use v4l::io::mmap::Stream;
use v4l::io::traits::{CaptureStream, Stream as _};
use v4l::video::Capture;
use v4l::video::capture::Parameters;
use v4l::{Device, Format, FourCC};

use super::config::{CameraPixelFormat, OutputFormat, StampPoint, V4l2Config};
use super::convert::{ConvertError, YuvRange, copy_rows, yuyv_to_gray8, yuyv_to_rgb24};
use super::enumerate::describe_formats;
use super::mjpeg::MjpegDecoder;
use super::timestamp::{
    ClockMapper, ClockMapping, SequenceUnwrapper, StampInstant, measured_trigger_offset_ns,
    mid_exposure_ns, timeval_ns,
};
use crate::image::{ImageView, PixelFormat};
use crate::source::{FrameInfo, FrameSource, SourceError};
use crate::transport::FrameGeometry;

/// Base of the camera control class (`V4L2_CID_CAMERA_CLASS_BASE`, linux/v4l2-controls.h).
const V4L2_CID_CAMERA_CLASS_BASE: u32 = 0x009a_0900;
/// `V4L2_CID_EXPOSURE_AUTO`: menu, 1 = manual, 3 = aperture priority (auto).
pub const V4L2_CID_EXPOSURE_AUTO: u32 = V4L2_CID_CAMERA_CLASS_BASE + 1;
/// `V4L2_CID_EXPOSURE_ABSOLUTE`: exposure time in units of 100 µs.
pub const V4L2_CID_EXPOSURE_ABSOLUTE: u32 = V4L2_CID_CAMERA_CLASS_BASE + 2;
/// `V4L2_CID_EXPOSURE_AUTO_PRIORITY`: 1 lets the camera lengthen frames in low light.
pub const V4L2_CID_EXPOSURE_AUTO_PRIORITY: u32 = V4L2_CID_CAMERA_CLASS_BASE + 3;
/// `V4L2_EXPOSURE_MANUAL`, the manual entry of the `EXPOSURE_AUTO` menu.
const V4L2_EXPOSURE_MANUAL: i64 = 1;
/// Unit of `V4L2_CID_EXPOSURE_ABSOLUTE`, µs.
const EXPOSURE_ABSOLUTE_UNIT_US: u32 = 100;

/// Granted frame rate may differ from the asked one by this fraction (1 %: 29.97 Hz for
/// 30 passes, 25 for 30 does not).
pub const FPS_TOLERANCE: f64 = 0.01;
/// Granted exposure may differ by this fraction, or by one 100 µs control step, whichever
/// is larger (drivers round to their step).
pub const EXPOSURE_TOLERANCE: f64 = 0.05;
/// A frame not delivered within this many frame periods (and at least
/// [`MIN_FRAME_TIMEOUT`]) means the camera stopped: it is reported as disconnected.
pub const FRAME_TIMEOUT_PERIODS: u32 = 10;
/// Lower bound of the frame timeout: UVC cameras take up to about a second for their
/// first frame after STREAMON.
pub const MIN_FRAME_TIMEOUT: Duration = Duration::from_secs(2);
/// This many unusable frames in a row (flagged `V4L2_BUF_FLAG_ERROR`, short, or an
/// undecodable JPEG) end the source with an error instead of skipping on forever.
pub const MAX_CONSECUTIVE_BAD_FRAMES: u32 = 30;

/// `V4L2_BUF_FLAG_ERROR`: the buffer's data may be corrupt.
const BUF_FLAG_ERROR: u32 = 0x0000_0040;
/// `V4L2_BUF_FLAG_TIMESTAMP_MASK` / `_MONOTONIC`.
const BUF_FLAG_TIMESTAMP_MASK: u32 = 0x0000_e000;
const BUF_FLAG_TIMESTAMP_MONOTONIC: u32 = 0x0000_2000;
/// `V4L2_BUF_FLAG_TSTAMP_SRC_MASK` / `_SOE` (`_EOF` is 0).
const BUF_FLAG_TSTAMP_SRC_MASK: u32 = 0x0007_0000;
const BUF_FLAG_TSTAMP_SRC_SOE: u32 = 0x0001_0000;

/// What the driver granted, as read back after negotiation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GrantedSettings {
    /// Width, pixels.
    pub width: u32,
    /// Height, pixels.
    pub height: u32,
    /// The camera's pixel format.
    pub pixel_format: CameraPixelFormat,
    /// Bytes per row of the driver's buffers (0 for MJPEG).
    pub bytes_per_line: u32,
    /// Largest buffer payload, bytes (`sizeimage`).
    pub size_image: u32,
    /// Frame rate, Hz (from the granted frame interval).
    pub fps: f64,
    /// Exposure time, µs, where known (manual exposure).
    pub exposure_us: Option<u32>,
    /// YUV range of YUYV frames (from the format's quantization).
    pub yuv_range: YuvRange,
}

/// A V4L2 camera (see the module docs).
pub struct V4l2Source {
    camera: String,
    config: V4l2Config,
    granted: GrantedSettings,
    geometry: FrameGeometry,
    // Declared before `_device` so it is dropped (STREAMOFF, munmap) first.
    stream: Option<Stream<'static>>,
    _device: Device,
    clock: ClockMapper,
    sequence: SequenceUnwrapper,
    mjpeg: Option<MjpegDecoder>,
    bad_in_a_row: u32,
    skipped: u64,
}

impl std::fmt::Debug for V4l2Source {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("V4l2Source")
            .field("camera", &self.camera)
            .field("device", &self.config.device)
            .field("granted", &self.granted)
            .field("clock", &self.clock.mapping())
            .field("skipped", &self.skipped)
            .finish_non_exhaustive()
    }
}

fn fourcc_text(f: FourCC) -> String {
    String::from_utf8_lossy(&f.repr).into_owned()
}

fn open_hint(e: &io::Error) -> &'static str {
    match e.raw_os_error() {
        Some(2) => " (no such node: is the camera plugged in? see `ls /dev/video*`)",
        Some(13) => " (permission denied: add the user to the `video` group)",
        Some(16) => " (device busy: another program is using the camera)",
        _ => "",
    }
}

impl V4l2Source {
    /// Opens `config.device` for camera `camera` and negotiates everything in `config`.
    /// Errors name the camera and the device and say what was asked and what granted.
    pub fn open(camera: &str, config: V4l2Config) -> Result<Self, SourceError> {
        let path = config.device.display().to_string();
        let dev_err = |reason: String| SourceError::Device {
            camera: camera.to_string(),
            reason: format!("{path}: {reason}"),
        };
        config
            .validate(camera)
            .map_err(|reason| SourceError::Device {
                camera: camera.to_string(),
                reason,
            })?;

        let device = Device::with_path(&config.device)
            .map_err(|e| dev_err(format!("cannot open: {e}{}", open_hint(&e))))?;
        let caps = device
            .query_caps()
            .map_err(|e| dev_err(format!("VIDIOC_QUERYCAP failed: {e} (not a V4L2 device?)")))?;
        let cap_flags = u32::from(caps.capabilities);
        let video_capture = u32::from(v4l::capability::Flags::VIDEO_CAPTURE);
        let streaming = u32::from(v4l::capability::Flags::STREAMING);
        if cap_flags & video_capture == 0 || cap_flags & streaming == 0 {
            return Err(dev_err(format!(
                "'{}' ({}) is not a streaming video-capture node (a metadata node of a UVC \
                 camera? try the camera's other /dev/video* node)",
                caps.card, caps.driver
            )));
        }

        let granted = negotiate(&device, &config).map_err(|reason| {
            let offers = describe_formats(&device);
            dev_err(format!(
                "'{}' ({}): {reason}; the camera offers: {offers}",
                caps.card, caps.driver
            ))
        })?;

        let geometry = FrameGeometry::new(config.width, config.height, config.output.into())
            .map_err(|e| dev_err(format!("frame geometry: {e}")))?;
        let mjpeg = match config.pixel_format {
            CameraPixelFormat::Mjpg => Some(
                MjpegDecoder::new(
                    config.width,
                    config.height,
                    config.output.into(),
                    granted.size_image as usize,
                )
                .map_err(|e| dev_err(e.to_string()))?,
            ),
            _ => None,
        };

        let mut stream = Stream::with_buffers(&device, BufferType::VideoCapture, config.buffers)
            .map_err(|e| dev_err(format!("cannot map {} buffers: {e}", config.buffers)))?;
        let period = Duration::from_secs_f64(1.0 / granted.fps.max(1e-3));
        stream.set_timeout((period * FRAME_TIMEOUT_PERIODS).max(MIN_FRAME_TIMEOUT));

        if granted.exposure_us.is_none() {
            tracing::warn!(
                camera,
                device = %path,
                "exposure time unknown (auto exposure): stamps are not moved to mid-exposure"
            );
        }
        tracing::info!(camera, device = %path, card = %caps.card, driver = %caps.driver,
            ?granted, "V4L2 camera opened");

        Ok(V4l2Source {
            camera: camera.to_string(),
            config,
            granted,
            geometry,
            stream: Some(stream),
            _device: device,
            clock: ClockMapper::new(),
            sequence: SequenceUnwrapper::new(),
            mjpeg,
            bad_in_a_row: 0,
            skipped: 0,
        })
    }

    /// What the driver granted.
    pub fn granted(&self) -> &GrantedSettings {
        &self.granted
    }

    /// The configuration the source was opened with.
    pub fn config(&self) -> &V4l2Config {
        &self.config
    }

    /// How driver stamps are mapped onto CLOCK_MONOTONIC (decided at the first frame).
    pub fn clock_mapping(&self) -> ClockMapping {
        self.clock.mapping()
    }

    /// Frames dequeued but not delivered (corrupt, short, undecodable); they also show as
    /// gaps in [`FrameInfo::sequence`].
    pub fn skipped_frames(&self) -> u64 {
        self.skipped
    }

    fn disconnected(&self, e: &io::Error) -> SourceError {
        let what = if e.kind() == io::ErrorKind::TimedOut {
            "no frame within the frame timeout (camera stalled or unplugged)".to_string()
        } else {
            e.to_string()
        };
        SourceError::Disconnected {
            camera: self.camera.clone(),
            reason: format!("{}: {what}", self.config.device.display()),
        }
    }
}

/// Sets format, interval and exposure; returns what was granted or why it is unacceptable.
fn negotiate(device: &Device, config: &V4l2Config) -> Result<GrantedSettings, String> {
    let want_fourcc = FourCC::new(&config.pixel_format.fourcc());
    let asked = format!(
        "{}x{} {}",
        config.width,
        config.height,
        fourcc_text(want_fourcc)
    );
    let got = device
        .set_format(&Format::new(config.width, config.height, want_fourcc))
        .map_err(|e| format!("VIDIOC_S_FMT {asked} failed: {e}"))?;
    if got.fourcc != want_fourcc || got.width != config.width || got.height != config.height {
        return Err(format!(
            "asked for {asked}, the driver granted {}x{} {}",
            got.width,
            got.height,
            fourcc_text(got.fourcc)
        ));
    }
    if let Some(bpp) = config.pixel_format.bytes_per_pixel() {
        let row = config.width as usize * bpp;
        let stride = got.stride as usize;
        if stride != 0 && stride < row {
            return Err(format!(
                "driver reports {stride} bytes per line, shorter than a row of {row}"
            ));
        }
    }
    let yuv_range = match got.quantization {
        Quantization::FullRange => YuvRange::Full,
        _ => YuvRange::Limited,
    };

    let params = device
        .set_params(&Parameters::with_fps(config.fps))
        .map_err(|e| format!("VIDIOC_S_PARM {} fps failed: {e}", config.fps))?;
    let iv = params.interval;
    if iv.numerator == 0 || iv.denominator == 0 {
        return Err(format!(
            "driver granted frame interval {}/{} s for {} fps",
            iv.numerator, iv.denominator, config.fps
        ));
    }
    let fps = f64::from(iv.denominator) / f64::from(iv.numerator);
    let want_fps = f64::from(config.fps);
    if (fps - want_fps).abs() > FPS_TOLERANCE * want_fps {
        return Err(format!(
            "asked for {} fps at {asked}, the driver granted {fps:.3} fps ({}/{} s)",
            config.fps, iv.numerator, iv.denominator
        ));
    }

    let exposure_us = match config.exposure_us {
        Some(us) => Some(set_manual_exposure(device, us)?),
        None => current_manual_exposure(device),
    };

    Ok(GrantedSettings {
        width: got.width,
        height: got.height,
        pixel_format: config.pixel_format,
        bytes_per_line: got.stride,
        size_image: got.size,
        fps,
        exposure_us,
        yuv_range,
    })
}

fn integer_control(device: &Device, id: u32) -> Option<i64> {
    match device.control(id) {
        Ok(Control {
            value: Value::Integer(v),
            ..
        }) => Some(v),
        Ok(Control {
            value: Value::Boolean(b),
            ..
        }) => Some(i64::from(b)),
        _ => None,
    }
}

/// Manual exposure of `us` µs; returns the granted time.
fn set_manual_exposure(device: &Device, us: u32) -> Result<u32, String> {
    let set = |id: u32, v: i64, name: &str| {
        device
            .set_control(Control {
                id,
                value: Value::Integer(v),
            })
            .map_err(|e| format!("setting {name} = {v} failed: {e}"))
    };
    set(
        V4L2_CID_EXPOSURE_AUTO,
        V4L2_EXPOSURE_MANUAL,
        "exposure_auto",
    )?;
    // Keep the frame rate fixed in low light; not every camera has this control.
    if let Err(e) = set(V4L2_CID_EXPOSURE_AUTO_PRIORITY, 0, "exposure_auto_priority") {
        tracing::debug!("{e}");
    }
    let steps = (us + EXPOSURE_ABSOLUTE_UNIT_US / 2) / EXPOSURE_ABSOLUTE_UNIT_US;
    set(
        V4L2_CID_EXPOSURE_ABSOLUTE,
        i64::from(steps.max(1)),
        "exposure_absolute",
    )?;
    let granted = integer_control(device, V4L2_CID_EXPOSURE_ABSOLUTE)
        .ok_or("exposure_absolute cannot be read back")?;
    let granted_us = u32::try_from(granted.max(0))
        .unwrap_or(u32::MAX)
        .saturating_mul(EXPOSURE_ABSOLUTE_UNIT_US);
    let tolerance = (f64::from(us) * EXPOSURE_TOLERANCE).max(f64::from(EXPOSURE_ABSOLUTE_UNIT_US));
    if f64::from(granted_us.abs_diff(us)) > tolerance {
        return Err(format!(
            "asked for exposure {us} µs, the driver granted {granted_us} µs"
        ));
    }
    Ok(granted_us)
}

/// The exposure time if the camera is already in manual mode, else `None`.
fn current_manual_exposure(device: &Device) -> Option<u32> {
    if integer_control(device, V4L2_CID_EXPOSURE_AUTO)? != V4L2_EXPOSURE_MANUAL {
        return None;
    }
    let v = integer_control(device, V4L2_CID_EXPOSURE_ABSOLUTE)?;
    u32::try_from(v)
        .ok()
        .map(|v| v.saturating_mul(EXPOSURE_ABSOLUTE_UNIT_US))
}

/// `time_t`/`suseconds_t` (64 or 32 bits by target) as i64; -1 if it does not fit.
fn to_i64<T: TryInto<i64>>(v: T) -> i64 {
    v.try_into().unwrap_or(-1)
}

/// Converts one driver buffer into the published frame.
fn convert(
    config: &V4l2Config,
    granted: &GrantedSettings,
    mjpeg: Option<&mut MjpegDecoder>,
    data: &[u8],
    out: &mut [u8],
    out_stride: usize,
) -> Result<(), ConvertError> {
    let (w, h) = (config.width, config.height);
    let view = |format: PixelFormat| {
        let stride = match granted.bytes_per_line {
            0 => w as usize * format.bytes_per_pixel(),
            s => s as usize,
        };
        ImageView::new(data, w, h, stride, format)
    };
    match (config.pixel_format, config.output) {
        (CameraPixelFormat::Grey, OutputFormat::Gray8) => {
            copy_rows(&view(PixelFormat::Gray8)?, out, out_stride)
        }
        (CameraPixelFormat::Rgb3, OutputFormat::Rgb24) => {
            copy_rows(&view(PixelFormat::Rgb24)?, out, out_stride)
        }
        (CameraPixelFormat::Yuyv, OutputFormat::Yuyv) => {
            copy_rows(&view(PixelFormat::Yuyv)?, out, out_stride)
        }
        (CameraPixelFormat::Yuyv, OutputFormat::Gray8) => {
            yuyv_to_gray8(&view(PixelFormat::Yuyv)?, out, out_stride)
        }
        (CameraPixelFormat::Yuyv, OutputFormat::Rgb24) => yuyv_to_rgb24(
            &view(PixelFormat::Yuyv)?,
            out,
            out_stride,
            granted.yuv_range,
        ),
        (CameraPixelFormat::Mjpg, _) => match mjpeg {
            Some(d) => d.decode(data, out, out_stride),
            None => Err(ConvertError::Jpeg {
                reason: "no decoder".into(),
            }),
        },
        // `V4l2Config::validate` rejected every other pair before the source opened.
        (from, to) => Err(ConvertError::Jpeg {
            reason: format!("no conversion {from:?} → {to:?}"),
        }),
    }
}

impl FrameSource for V4l2Source {
    fn camera(&self) -> &str {
        &self.camera
    }

    fn geometry(&self) -> FrameGeometry {
        self.geometry
    }

    /// Blocks for the next good frame. Corrupt or undecodable frames are skipped (they
    /// show as sequence gaps); [`MAX_CONSECUTIVE_BAD_FRAMES`] of them in a row are an
    /// error. Any stream error (ENODEV, EIO, a frame timeout) is
    /// [`SourceError::Disconnected`]. An interrupting signal (EINTR) costs one frame.
    fn next_frame(&mut self, out: &mut [u8]) -> Result<Option<FrameInfo>, SourceError> {
        let expected = self.geometry.payload_len();
        if out.len() != expected {
            return Err(SourceError::BufferSize {
                camera: self.camera.clone(),
                expected,
                got: out.len(),
            });
        }
        let out_stride = self.geometry.stride() as usize;
        loop {
            let Some(stream) = self.stream.as_mut() else {
                return Err(SourceError::Device {
                    camera: self.camera.clone(),
                    reason: "stream already closed".into(),
                });
            };
            let (data, meta) = match stream.next() {
                Ok((data, meta)) => (data, *meta),
                Err(e)
                    if matches!(
                        e.kind(),
                        io::ErrorKind::Interrupted | io::ErrorKind::WouldBlock
                    ) =>
                {
                    // `next()` queued the previous buffer and failed in the dequeue; dequeue
                    // one now so that the next `next()` re-queues it (its frame is lost).
                    loop {
                        match CaptureStream::dequeue(stream) {
                            Ok(_) => break,
                            Err(e)
                                if matches!(
                                    e.kind(),
                                    io::ErrorKind::Interrupted | io::ErrorKind::WouldBlock
                                ) => {}
                            Err(e) => return Err(self.disconnected(&e)),
                        }
                    }
                    continue;
                }
                Err(e) => return Err(self.disconnected(&e)),
            };
            let now = monotonic_ns();
            let flags = u32::from(meta.flags);
            let used = (meta.bytesused as usize).min(data.len());
            let result = if flags & BUF_FLAG_ERROR != 0 {
                Err(ConvertError::Jpeg {
                    reason: "driver flagged the buffer as corrupt (V4L2_BUF_FLAG_ERROR)".into(),
                })
            } else {
                convert(
                    &self.config,
                    &self.granted,
                    self.mjpeg.as_mut(),
                    &data[..used],
                    out,
                    out_stride,
                )
            };
            let sequence = self.sequence.next(meta.sequence);
            if let Err(e) = result {
                self.skipped += 1;
                self.bad_in_a_row += 1;
                tracing::debug!(camera = %self.camera, sequence, "frame skipped: {e}");
                if self.bad_in_a_row >= MAX_CONSECUTIVE_BAD_FRAMES {
                    return Err(SourceError::Device {
                        camera: self.camera.clone(),
                        reason: format!(
                            "{}: {} frames in a row unusable, last: {e}",
                            self.config.device.display(),
                            self.bad_in_a_row
                        ),
                    });
                }
                continue;
            }
            self.bad_in_a_row = 0;

            let instant = match self.config.stamp_point {
                StampPoint::StartOfExposure => StampInstant::StartOfExposure,
                StampPoint::EndOfExposure => StampInstant::EndOfExposure,
                StampPoint::Auto if flags & BUF_FLAG_TSTAMP_SRC_MASK == BUF_FLAG_TSTAMP_SRC_SOE => {
                    StampInstant::StartOfExposure
                }
                StampPoint::Auto => StampInstant::EndOfExposure,
            };
            let monotonic = flags & BUF_FLAG_TIMESTAMP_MASK == BUF_FLAG_TIMESTAMP_MONOTONIC;
            let (stamp, instant) =
                match timeval_ns(to_i64(meta.timestamp.sec), to_i64(meta.timestamp.usec)) {
                    Some(t) if t > 0 => (self.clock.map(t, monotonic, now), instant),
                    // A driver that stamps nothing: the dequeue time, which is after the frame.
                    _ => (now, StampInstant::EndOfExposure),
                };
            let exposure_ns = self.granted.exposure_us.map(|us| u64::from(us) * 1_000);
            let exposure_mid_ns = mid_exposure_ns(stamp, instant, exposure_ns);
            let trigger_offset_ns = self
                .config
                .schedule
                .map_or(0, |s| measured_trigger_offset_ns(&s, exposure_mid_ns));
            return Ok(Some(FrameInfo {
                sequence,
                exposure_mid_ns,
                trigger_offset_ns,
            }));
        }
    }
}

impl Drop for V4l2Source {
    fn drop(&mut self) {
        if let Some(mut stream) = self.stream.take() {
            match stream.stop() {
                Ok(()) => drop(stream),
                // ENODEV: the camera is gone; the v4l crate's drop ignores that too.
                Err(e) if e.raw_os_error() == Some(19) => drop(stream),
                Err(e) => {
                    // The v4l crate's `Drop` panics when STREAMOFF fails; leak the mapping
                    // instead (the process is ending with the camera's error anyway).
                    tracing::warn!(camera = %self.camera, "STREAMOFF failed: {e}; leaking the stream");
                    std::mem::forget(stream);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    fn setup(
        pixel_format: CameraPixelFormat,
        output: OutputFormat,
        bytes_per_line: u32,
    ) -> (V4l2Config, GrantedSettings) {
        let config = V4l2Config {
            device: PathBuf::from("/dev/video9"),
            width: 4,
            height: 2,
            fps: 30,
            pixel_format,
            exposure_us: None,
            output,
            stamp_point: StampPoint::Auto,
            buffers: 4,
            schedule: None,
        };
        let granted = GrantedSettings {
            width: 4,
            height: 2,
            pixel_format,
            bytes_per_line,
            size_image: 0,
            fps: 30.0,
            exposure_us: None,
            yuv_range: YuvRange::Limited,
        };
        (config, granted)
    }

    #[test]
    fn driver_row_padding_is_honoured_for_every_raw_path() {
        // YUYV rows padded from 8 to 10 bytes by the driver.
        #[rustfmt::skip]
        let yuyv = [
            1, 128, 2, 128, 3, 128, 4, 128, 0, 0,
            5, 128, 6, 128, 7, 128, 8, 128,
        ];
        let (c, g) = setup(CameraPixelFormat::Yuyv, OutputFormat::Gray8, 10);
        let mut out = [0u8; 8];
        convert(&c, &g, None, &yuyv, &mut out, 4).unwrap();
        assert_eq!(out, [1, 2, 3, 4, 5, 6, 7, 8]);

        let (c, g) = setup(CameraPixelFormat::Yuyv, OutputFormat::Yuyv, 10);
        let mut out = [0u8; 16];
        convert(&c, &g, None, &yuyv, &mut out, 8).unwrap();
        assert_eq!(&out[..8], &yuyv[..8]);
        assert_eq!(&out[8..], &yuyv[10..]);

        // GREY with bytesperline 0 (driver left it unset) means tightly packed.
        let grey = [9, 8, 7, 6, 5, 4, 3, 2];
        let (c, g) = setup(CameraPixelFormat::Grey, OutputFormat::Gray8, 0);
        let mut out = [0u8; 8];
        convert(&c, &g, None, &grey, &mut out, 4).unwrap();
        assert_eq!(out, grey);

        // A short buffer (bytesused below a frame) is an error, not a panic.
        assert!(matches!(
            convert(&c, &g, None, &grey[..5], &mut out, 4),
            Err(ConvertError::Source { .. })
        ));
    }
}

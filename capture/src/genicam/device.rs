//! [`GenicamSource`]: a GenICam camera (GigE Vision, USB3 Vision) as a [`FrameSource`],
//! through Aravis.
//!
//! Opening sets, in this order, the stream packet size and delay, the pixel format,
//! binning, the region, exposure and gain (their auto modes off), the trigger and the
//! rate, then the raw features of the rig; then it reads every one of them back through
//! GenICam and refuses to run on anything else (a camera silently running at another
//! size, rate or exposure would poison calibration and frame-set assembly). The frame
//! loop takes Aravis's filled buffer, converts it straight into the caller's buffer (the
//! iceoryx2 loan), hands the buffer back to the stream and stamps the frame: the camera's
//! own timestamp mapped onto CLOCK_MONOTONIC ([`super::clock`]), moved to mid-exposure.
//!
//! With `trigger = "software"` this process fires `TriggerSoftware` at the start of each
//! exposure of the rig's trigger grid (its rate and this camera's offset), so that the
//! cameras of one host, each in its own capture process, expose together; every trigger
//! is counted, with the frames it gave.

use std::time::Duration;

use aravis::glib::prelude::Cast;
use aravis::prelude::*;
use aravis::{Auto, Buffer, BufferStatus, Camera, GvStream, GvStreamSocketBuffer, Stream};
use ocellus_clock::monotonic_ns;

use super::clock::{CameraClock, FrameIds};
use super::config::{
    CameraClockKind, CameraPixelFormat, FeatureValue, GenicamConfig, StampPoint, TriggerKind,
};
use super::convert::convert;
use crate::source::{FrameInfo, FrameSource, SourceError, TriggerSchedule};
use crate::transport::FrameGeometry;

/// Granted exposure may differ from the asked one by this fraction (cameras round to
/// their line time).
pub const EXPOSURE_TOLERANCE: f64 = 0.02;
/// Granted free-running rate may differ by this fraction.
pub const FPS_TOLERANCE: f64 = 0.01;
/// Granted gain may differ by this much, dB.
pub const GAIN_TOLERANCE_DB: f64 = 0.1;
/// No frame for this many frame periods (and at least [`MIN_FRAME_TIMEOUT`]) means the
/// camera is gone: reported as disconnected, for the supervisor to restart the process.
pub const FRAME_TIMEOUT_PERIODS: u32 = 10;
/// Lower bound of the frame timeout.
pub const MIN_FRAME_TIMEOUT: Duration = Duration::from_secs(1);
/// This many incomplete frames in a row end the source with an error.
pub const MAX_CONSECUTIVE_BAD_FRAMES: u32 = 50;
/// How far ahead of the next software trigger's instant the frame loop must be to take
/// it rather than the one after, ns.
const TRIGGER_LEAD_NS: u64 = 200_000;
/// The last stretch before a software trigger's instant is spun, not slept, ns: a sleep
/// ends a wake-up late (tens to hundreds of µs on a virtual machine), a spin on time.
const TRIGGER_SPIN_NS: u64 = 150_000;

/// What the camera granted, read back through GenICam after the settings.
#[derive(Debug, Clone, PartialEq)]
pub struct Granted {
    /// The device id Aravis opened.
    pub device_id: String,
    /// Vendor and model.
    pub model: String,
    /// The camera's pixel format.
    pub pixel_format: CameraPixelFormat,
    /// Region: x, y, width, height.
    pub region: (u32, u32, u32, u32),
    /// Binning, horizontal and vertical.
    pub binning: (u32, u32),
    /// Exposure, µs.
    pub exposure_us: Option<f64>,
    /// Gain, dB.
    pub gain_db: Option<f64>,
    /// Free-running rate, Hz.
    pub fps: Option<f64>,
    /// `TriggerMode`, `TriggerSource` as the camera reports them.
    pub trigger: (String, String),
    /// Stream packet size, bytes (GigE Vision).
    pub packet_size: Option<u32>,
    /// Bytes of one frame's payload.
    pub payload: usize,
}

/// What the source counted.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct GenicamCounters {
    /// Frames delivered.
    pub frames: u64,
    /// Buffers that came back incomplete (missing packets, timeouts, size mismatches):
    /// never published.
    pub incomplete: u64,
    /// Frames the camera's ids say were sent and never arrived whole.
    pub lost: u64,
    /// Software triggers fired.
    pub triggers: u64,
    /// Software triggers that gave no frame.
    pub triggers_without_frame: u64,
    /// Camera clock jumps (restarts of the clock estimate).
    pub clock_jumps: u64,
    /// Software trigger → the frame's start of exposure on our clock, ns: least, most,
    /// sum (over `frames`): how soon the camera acts on a trigger.
    pub trigger_delay_ns: (i64, i64, i128),
    /// How late each software trigger went out after its instant on the rig's grid, ns:
    /// most, sum (over `triggers`).
    pub fire_late_ns: (u64, u128),
}

/// A GenICam camera (see the module docs).
pub struct GenicamSource {
    camera_name: String,
    config: GenicamConfig,
    granted: Granted,
    geometry: FrameGeometry,
    // Declared before `camera`: dropped (acquisition stopped, buffers freed) first.
    stream: Stream,
    camera: Camera,
    clock: CameraClock,
    ids: FrameIds,
    counters: GenicamCounters,
    timeout_us: u64,
    bad_in_a_row: u32,
    next_trigger: Option<u64>,
    fired_ns: u64,
    stopped: bool,
}

impl std::fmt::Debug for GenicamSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GenicamSource")
            .field("camera", &self.camera_name)
            .field("granted", &self.granted)
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

fn device_err(camera: &str, what: impl std::fmt::Display) -> SourceError {
    SourceError::Device {
        camera: camera.to_owned(),
        reason: what.to_string(),
    }
}

impl GenicamSource {
    /// Opens the camera `config.device` for the rig camera `camera`, applies the settings
    /// and starts the stream.
    pub fn open(camera: &str, config: GenicamConfig) -> Result<Self, SourceError> {
        config.validate(camera).map_err(|e| device_err(camera, e))?;
        let err = |what: &str, e: glib_error::Error| {
            device_err(camera, format!("{what}: {}", e.message()))
        };
        let cam = Camera::new(Some(&config.device)).map_err(|e| SourceError::Disconnected {
            camera: camera.to_owned(),
            reason: format!(
                "GenICam device {:?}: {} (`ocellus cameras` lists what this host sees)",
                config.device,
                e.message()
            ),
        })?;
        // A camera left streaming by a killed process: stop it before changing settings.
        let _ = cam.stop_acquisition();
        if cam.is_gv_device() {
            match config.packet_size {
                Some(p) => cam
                    .gv_set_packet_size(p as i32)
                    .map_err(|e| err("packet_size", e))?,
                None => cam
                    .gv_auto_packet_size()
                    .map_err(|e| err("packet size negotiation", e))?,
            }
            if let Some(d) = config.packet_delay_ns {
                cam.gv_set_packet_delay(d as i64)
                    .map_err(|e| err("packet_delay_ns", e))?;
            }
        }
        cam.set_pixel_format_from_string(config.pixel_format.name())
            .map_err(|e| err(&format!("pixel_format {}", config.pixel_format.name()), e))?;
        if config.binning > 1 || cam.is_binning_available().unwrap_or(false) {
            let b = config.binning as i32;
            cam.set_binning(b, b).map_err(|e| err("binning", e))?;
        }
        let (sensor_w, sensor_h) = cam.sensor_size().map_err(|e| err("SensorWidth", e))?;
        let b = config.binning as i32;
        let width = config
            .width
            .map_or(sensor_w / b - config.offset_x as i32, |w| w as i32);
        let height = config
            .height
            .map_or(sensor_h / b - config.offset_y as i32, |h| h as i32);
        cam.set_region(
            config.offset_x as i32,
            config.offset_y as i32,
            width,
            height,
        )
        .map_err(|e| err("region (offset_x, offset_y, width, height)", e))?;
        if cam.is_exposure_auto_available().unwrap_or(false) {
            cam.set_exposure_time_auto(Auto::Off)
                .map_err(|e| err("ExposureAuto", e))?;
        }
        if let Some(us) = config.exposure_us {
            cam.set_exposure_time(us)
                .map_err(|e| err("exposure_us", e))?;
        }
        if cam.is_gain_auto_available().unwrap_or(false) {
            cam.set_gain_auto(Auto::Off)
                .map_err(|e| err("GainAuto", e))?;
        }
        if let Some(db) = config.gain_db {
            cam.set_gain(db).map_err(|e| err("gain_db", e))?;
        }
        let schedule = config.schedule;
        let fps = config.fps.or_else(|| {
            schedule
                .filter(|s| s.period_ns > 0)
                .map(|s| 1e9 / s.period_ns as f64)
        });
        match config.trigger {
            TriggerKind::Free => {
                cam.clear_triggers()
                    .map_err(|e| err("TriggerMode Off", e))?;
                if let Some(fps) = fps {
                    cam.set_frame_rate(fps).map_err(|e| err("fps", e))?;
                }
            }
            TriggerKind::Software => {
                cam.set_trigger("Software")
                    .map_err(|e| err("trigger = software (TriggerSource Software)", e))?;
            }
            TriggerKind::Line => {
                let line = config.trigger_line.as_deref().unwrap_or("Line0");
                cam.set_trigger(line)
                    .map_err(|e| err(&format!("trigger_line {line}"), e))?;
                let edge = config.trigger_activation.unwrap_or_default();
                cam.set_string("TriggerActivation", edge.name())
                    .map_err(|e| err("trigger_activation", e))?;
            }
        }
        for (name, value) in &config.features {
            let set = match value {
                FeatureValue::Bool(b) => cam.set_boolean(name, *b),
                FeatureValue::Int(i) => cam.set_integer(name, *i),
                FeatureValue::Float(x) => cam.set_float(name, *x),
                FeatureValue::Text(s) => cam.set_string(name, s),
            };
            set.map_err(|e| err(&format!("features.{name} = {value}"), e))?;
        }
        let granted = read_back(camera, &cam, &config, fps)?;
        let geometry = FrameGeometry::new(
            granted.region.2,
            granted.region.3,
            config.pixel_format.output(),
        )
        .map_err(|e| device_err(camera, format!("frame geometry: {e}")))?;
        let stream = cam.create_stream().map_err(|e| err("create stream", e))?;
        if let Ok(gv) = stream.clone().downcast::<GvStream>() {
            // The kernel's default socket buffer drops packets of any frame larger than
            // it; as large as a frame, as Aravis's own viewer sets it.
            gv.set_socket_buffer(GvStreamSocketBuffer::Auto);
        }
        for _ in 0..config.buffers {
            stream.push_buffer(Buffer::new_allocate(granted.payload));
        }
        cam.start_acquisition()
            .map_err(|e| err("AcquisitionStart", e))?;
        let period_us = match config.trigger {
            TriggerKind::Free => fps.map_or(0, |f| (1e6 / f) as u64),
            _ => schedule.map_or(0, |s| s.period_ns / 1000),
        };
        let timeout_us = (period_us * u64::from(FRAME_TIMEOUT_PERIODS))
            .max(MIN_FRAME_TIMEOUT.as_micros() as u64);
        tracing::info!(
            camera,
            device = %granted.device_id,
            model = %granted.model,
            format = granted.pixel_format.name(),
            region = ?granted.region,
            exposure_us = ?granted.exposure_us,
            fps = ?granted.fps,
            trigger = ?granted.trigger,
            packet_size = ?granted.packet_size,
            "GenICam camera streaming"
        );
        Ok(GenicamSource {
            camera_name: camera.to_owned(),
            config,
            granted,
            geometry,
            stream,
            camera: cam,
            clock: CameraClock::new(),
            ids: FrameIds::new(),
            counters: GenicamCounters::default(),
            timeout_us,
            bad_in_a_row: 0,
            next_trigger: None,
            fired_ns: 0,
            stopped: false,
        })
    }

    /// What the camera granted.
    pub fn granted(&self) -> &Granted {
        &self.granted
    }

    /// What the source counted so far.
    pub fn counters(&self) -> GenicamCounters {
        GenicamCounters {
            clock_jumps: self.clock.jumps(),
            ..self.counters
        }
    }

    /// The camera-clock estimate in use.
    pub fn clock(&self) -> Option<super::clock::ClockFit> {
        self.clock.fit()
    }

    /// The stream's packet counters: (resent, missing), GigE Vision only.
    pub fn packets(&self) -> Option<(u64, u64)> {
        self.stream
            .clone()
            .downcast::<GvStream>()
            .ok()
            .map(|gv| gv.statistics())
    }

    /// Waits for the next software trigger's start of exposure and fires it.
    fn fire(&mut self, schedule: &TriggerSchedule) -> Result<(), SourceError> {
        let half = self.granted.exposure_us.map_or(0, |us| (us * 500.0) as u64);
        let now = monotonic_ns();
        let k = schedule
            .next_index_at_or_after(now + half + TRIGGER_LEAD_NS)
            .max(self.next_trigger.unwrap_or(0));
        let at = schedule.exposure_mid_ns(k).saturating_sub(half);
        self.next_trigger = Some(k + 1);
        let now = monotonic_ns();
        if at > now + TRIGGER_SPIN_NS {
            std::thread::sleep(Duration::from_nanos(at - now - TRIGGER_SPIN_NS));
        }
        let mut now = monotonic_ns();
        while now < at {
            std::hint::spin_loop();
            now = monotonic_ns();
        }
        let late = now - at;
        self.fired_ns = now;
        let f = &mut self.counters.fire_late_ns;
        *f = (f.0.max(late), f.1 + u128::from(late));
        self.camera
            .software_trigger()
            .map_err(|e| SourceError::Disconnected {
                camera: self.camera_name.clone(),
                reason: format!("TriggerSoftware: {}", e.message()),
            })?;
        self.counters.triggers += 1;
        Ok(())
    }
}

/// Reads every setting back and compares it with the rig's.
fn read_back(
    camera: &str,
    cam: &Camera,
    config: &GenicamConfig,
    fps: Option<f64>,
) -> Result<Granted, SourceError> {
    let err = |what: &str, e: glib_error::Error| {
        device_err(camera, format!("reading back {what}: {}", e.message()))
    };
    let refuse = |what: String| {
        Err(device_err(
            camera,
            format!("the camera did not take the rig's settings: {what}"),
        ))
    };
    let format_name = cam
        .pixel_format_as_string()
        .map_err(|e| err("PixelFormat", e))?;
    let Some(pixel_format) = CameraPixelFormat::from_name(&format_name) else {
        return refuse(format!(
            "pixel_format is {format_name}, which Ocellus does not read"
        ));
    };
    if pixel_format != config.pixel_format {
        return refuse(format!(
            "pixel_format {} asked, {format_name} granted",
            config.pixel_format.name()
        ));
    }
    let (x, y, w, h) = cam.region().map_err(|e| err("region", e))?;
    let region = (x as u32, y as u32, w as u32, h as u32);
    let asked = (
        config.offset_x,
        config.offset_y,
        config.width.unwrap_or(region.2),
        config.height.unwrap_or(region.3),
    );
    if region != asked || w <= 0 || h <= 0 {
        return refuse(format!(
            "region (offset_x, offset_y, width, height) {asked:?} asked, {region:?} granted"
        ));
    }
    let binning = cam
        .binning()
        .map_or((1, 1), |(bx, by)| (bx.max(1) as u32, by.max(1) as u32));
    if binning != (config.binning, config.binning) {
        return refuse(format!(
            "binning {} asked, {binning:?} granted",
            config.binning
        ));
    }
    let exposure_us = cam.exposure_time().ok();
    if let (Some(want), Some(got)) = (config.exposure_us, exposure_us)
        && (got - want).abs() > want * EXPOSURE_TOLERANCE
    {
        return refuse(format!("exposure_us {want} asked, {got} granted"));
    }
    let gain_db = cam.gain().ok();
    if let (Some(want), Some(got)) = (config.gain_db, gain_db)
        && (got - want).abs() > GAIN_TOLERANCE_DB
    {
        return refuse(format!("gain_db {want} asked, {got} granted"));
    }
    let granted_fps = cam.frame_rate().ok();
    if config.trigger == TriggerKind::Free
        && let (Some(want), Some(got)) = (fps, granted_fps)
        && (got - want).abs() > want * FPS_TOLERANCE
    {
        return refuse(format!("fps {want} asked, {got} granted"));
    }
    let trigger = (
        cam.string("TriggerMode")
            .map(|s| s.to_string())
            .unwrap_or_default(),
        cam.string("TriggerSource")
            .map(|s| s.to_string())
            .unwrap_or_default(),
    );
    let want_on = config.trigger != TriggerKind::Free;
    if want_on != (trigger.0 == "On") {
        return refuse(format!(
            "trigger {:?} asked, TriggerMode {} granted",
            config.trigger, trigger.0
        ));
    }
    let payload = cam.payload().map_err(|e| err("PayloadSize", e))? as usize;
    let needed = pixel_format.frame_bytes(region.2, region.3);
    if payload < needed {
        return refuse(format!(
            "a {}×{} {format_name} frame needs {needed} bytes, the camera's payload is {payload}",
            region.2, region.3
        ));
    }
    Ok(Granted {
        device_id: cam.device_id().map(|s| s.to_string()).unwrap_or_default(),
        model: format!(
            "{} {}",
            cam.vendor_name().map(|s| s.to_string()).unwrap_or_default(),
            cam.model_name().map(|s| s.to_string()).unwrap_or_default()
        ),
        pixel_format,
        region,
        binning,
        exposure_us,
        gain_db,
        fps: granted_fps,
        trigger,
        packet_size: cam
            .is_gv_device()
            .then(|| cam.gv_get_packet_size().ok())
            .flatten(),
        payload,
    })
}

impl FrameSource for GenicamSource {
    fn camera(&self) -> &str {
        &self.camera_name
    }

    fn geometry(&self) -> FrameGeometry {
        self.geometry
    }

    fn next_frame(&mut self, out: &mut [u8]) -> Result<Option<FrameInfo>, SourceError> {
        if out.len() != self.geometry.payload_len() {
            return Err(SourceError::BufferSize {
                camera: self.camera_name.clone(),
                expected: self.geometry.payload_len(),
                got: out.len(),
            });
        }
        let software = match (self.config.trigger, self.config.schedule) {
            (TriggerKind::Software, Some(s)) if s.period_ns > 0 => Some(s),
            (TriggerKind::Software, _) => {
                return Err(device_err(
                    &self.camera_name,
                    "trigger = \"software\" needs the rig's trigger rate",
                ));
            }
            _ => None,
        };
        loop {
            if let Some(s) = &software {
                self.fire(s)?;
            }
            let Some(buffer) = self.stream.timeout_pop_buffer(self.timeout_us) else {
                if software.is_some() {
                    self.counters.triggers_without_frame += 1;
                }
                return Err(SourceError::Disconnected {
                    camera: self.camera_name.clone(),
                    reason: format!(
                        "no frame from {} in {} ms: the camera stopped or its link is down",
                        self.granted.device_id,
                        self.timeout_us / 1000
                    ),
                });
            };
            let arrived = monotonic_ns();
            if buffer.status() != BufferStatus::Success {
                self.counters.incomplete += 1;
                if software.is_some() {
                    self.counters.triggers_without_frame += 1;
                }
                self.bad_in_a_row += 1;
                let status = buffer.status();
                self.stream.push_buffer(buffer);
                if self.bad_in_a_row >= MAX_CONSECUTIVE_BAD_FRAMES {
                    return Err(device_err(
                        &self.camera_name,
                        format!(
                            "{} incomplete frames in a row (last: {status:?}): check the \
                             packet size against the link's MTU, and the socket buffers",
                            self.bad_in_a_row
                        ),
                    ));
                }
                continue;
            }
            self.bad_in_a_row = 0;
            let (w, h) = (buffer.image_width(), buffer.image_height());
            let (_, _, gw, gh) = self.granted.region;
            if (w, h) != (gw as i32, gh as i32) {
                self.stream.push_buffer(buffer);
                return Err(device_err(
                    &self.camera_name,
                    format!("the camera sent a {w}×{h} frame; it was set to {gw}×{gh}"),
                ));
            }
            let (ptr, len) = buffer.data();
            let converted = if ptr.is_null() {
                Err(format!("an empty buffer of {len} bytes"))
            } else {
                // SAFETY: Aravis owns the buffer's `len` bytes at `ptr` until the buffer
                // is pushed back to the stream, which happens below, after this borrow.
                #[allow(unsafe_code)]
                let data = unsafe { std::slice::from_raw_parts(ptr, len) };
                let stride = self.geometry.stride() as usize;
                convert(self.granted.pixel_format, data, gw, gh, out, stride)
                    .map_err(|e| e.to_string())
            };
            let camera_ns = buffer.timestamp();
            let id = buffer.frame_id();
            self.stream.push_buffer(buffer);
            converted.map_err(|e| device_err(&self.camera_name, e))?;
            let stamp = match self.config.clock {
                CameraClockKind::Free => self.clock.map(camera_ns, arrived),
                kind => {
                    let id = match kind {
                        CameraClockKind::Tai => rustix::time::ClockId::Tai,
                        _ => rustix::time::ClockId::Realtime,
                    };
                    let (mono, other) = (
                        rustix::time::clock_gettime(rustix::time::ClockId::Monotonic),
                        rustix::time::clock_gettime(id),
                    );
                    let ns = |t: rustix::time::Timespec| {
                        i128::from(t.tv_sec) * 1_000_000_000 + i128::from(t.tv_nsec)
                    };
                    let m = i128::from(camera_ns) + ns(mono) - ns(other);
                    // A stamp from the future, or a minute old, is not on that clock.
                    if m > i128::from(arrived) + 5_000_000
                        || m < i128::from(arrived) - 60_000_000_000
                    {
                        return Err(device_err(
                            &self.camera_name,
                            format!(
                                "its timestamp {camera_ns} is {:.3} s from the host's {kind:?} \
                                 clock: the camera is not synchronised to it (set clock = \
                                 \"free\" to estimate its clock instead)",
                                (m - i128::from(arrived)) as f64 / 1e9
                            ),
                        ));
                    }
                    m.max(0) as u64
                }
            };
            let half = self.granted.exposure_us.map_or(0, |us| (us * 500.0) as u64);
            let exposure_mid_ns = match self.config.stamp {
                StampPoint::ExposureStart => stamp.saturating_add(half),
                StampPoint::ExposureEnd => stamp.saturating_sub(half),
            };
            if software.is_some() {
                let start = match self.config.stamp {
                    StampPoint::ExposureStart => stamp,
                    StampPoint::ExposureEnd => stamp.saturating_sub(2 * half),
                };
                let d = (i128::from(start) - i128::from(self.fired_ns)) as i64;
                let t = &mut self.counters.trigger_delay_ns;
                *t = if self.counters.frames == 0 {
                    (d, d, i128::from(d))
                } else {
                    (t.0.min(d), t.1.max(d), t.2 + i128::from(d))
                };
            }
            let sequence = self.ids.next(id);
            if sequence > self.counters.frames + self.counters.lost {
                self.counters.lost = sequence - self.counters.frames;
            }
            self.counters.frames += 1;
            let trigger_offset_ns = self
                .config
                .schedule
                .map_or(0, |s| s.measured_offset_ns(exposure_mid_ns));
            // Free-running and line-triggered cameras report the camera's own sequence;
            // a software-triggered one counts triggers, so a trigger lost is a gap.
            let sequence = if software.is_some() {
                self.counters.triggers - 1
            } else {
                sequence
            };
            return Ok(Some(FrameInfo {
                sequence,
                exposure_mid_ns,
                trigger_offset_ns,
            }));
        }
    }

    fn summary(&self) -> Option<String> {
        let c = self.counters();
        let mut s = format!(
            "genicam {}: {} frames, {} incomplete, {} lost",
            self.granted.device_id, c.frames, c.incomplete, c.lost
        );
        if let Some((resent, missing)) = self.packets() {
            s.push_str(&format!(", packets {resent} resent {missing} missing"));
        }
        if self.config.trigger == TriggerKind::Software {
            s.push_str(&format!(
                ", {} software triggers ({} without a frame)",
                c.triggers, c.triggers_without_frame
            ));
            if c.triggers > 0 {
                let (max, sum) = c.fire_late_ns;
                s.push_str(&format!(
                    ", fired after the grid's instant by mean {:.0} max {:.0} µs",
                    sum as f64 / c.triggers as f64 / 1e3,
                    max as f64 / 1e3
                ));
            }
            if c.frames > 0 {
                let (lo, hi, sum) = c.trigger_delay_ns;
                s.push_str(&format!(
                    ", trigger → exposure min {:.2} mean {:.2} max {:.2} ms",
                    lo as f64 / 1e6,
                    sum as f64 / c.frames as f64 / 1e6,
                    hi as f64 / 1e6
                ));
            }
        }
        if let Some(fit) = self.clock.fit() {
            s.push_str(&format!(
                ", camera clock drift {:+.2} ppm, fit residual {:.0} µs, {} jumps",
                fit.drift_ppm,
                fit.residual_ns / 1e3,
                c.clock_jumps
            ));
        }
        Some(s)
    }
}

impl Drop for GenicamSource {
    fn drop(&mut self) {
        if !self.stopped {
            self.stopped = true;
            let _ = self.camera.stop_acquisition();
        }
    }
}

mod glib_error {
    pub use aravis::glib::Error;
}

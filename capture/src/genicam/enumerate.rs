//! Which GenICam cameras this host sees (Aravis's discovery: GigE Vision broadcast on
//! every interface, USB3 Vision on the bus) and what each offers: for `ocellus cameras`,
//! which lists them and writes a starting `[[cameras]]` block for each into a rig.

use std::fmt;
use std::sync::Mutex;

use aravis::Camera;
use aravis::prelude::*;

use super::config::CameraPixelFormat;

/// One camera and what it offers.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraInfo {
    /// Aravis's device id (`Vendor-Model-Serial`): what `device` takes.
    pub id: String,
    /// Vendor.
    pub vendor: String,
    /// Model.
    pub model: String,
    /// Serial number (`DeviceSerialNumber`, or `DeviceID` on GigE Vision 1.x cameras);
    /// the physical id when the camera could not be opened.
    pub serial: String,
    /// Physical id (the MAC address of a GigE Vision camera).
    pub physical_id: String,
    /// Protocol: `GigEVision` or `USB3Vision`.
    pub protocol: String,
    /// Network address (GigE Vision) or bus path.
    pub address: String,
    /// What could be read once it was opened; the reason when it could not (in use by
    /// another controller, unreachable).
    pub details: Result<CameraDetails, String>,
}

/// What an opened camera offers.
#[derive(Debug, Clone, PartialEq)]
pub struct CameraDetails {
    /// Sensor width, height, pixels.
    pub sensor: (u32, u32),
    /// Current region: x, y, width, height.
    pub region: (u32, u32, u32, u32),
    /// Every pixel format it offers, by name.
    pub pixel_formats: Vec<String>,
    /// Those Ocellus reads, in its order of preference.
    pub readable: Vec<CameraPixelFormat>,
    /// Exposure range, µs.
    pub exposure_us: Option<(f64, f64)>,
    /// Current exposure, µs.
    pub exposure_now_us: Option<f64>,
    /// Gain range.
    pub gain: Option<(f64, f64)>,
    /// Frame-rate range, Hz.
    pub fps: Option<(f64, f64)>,
    /// Trigger sources (`Software`, `Line0`, …).
    pub trigger_sources: Vec<String>,
    /// Stream packet size, bytes (GigE Vision).
    pub packet_size: Option<u32>,
}

impl fmt::Display for CameraInfo {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "{}  ({} {}, serial {}, {} at {}, physical id {})",
            self.id,
            self.vendor,
            self.model,
            self.serial,
            self.protocol,
            self.address,
            self.physical_id
        )?;
        match &self.details {
            Err(e) => writeln!(f, "    could not open it: {e}"),
            Ok(d) => {
                writeln!(
                    f,
                    "    sensor {}×{}, region {}×{} at ({}, {})",
                    d.sensor.0, d.sensor.1, d.region.2, d.region.3, d.region.0, d.region.1
                )?;
                let formats: Vec<String> = d
                    .pixel_formats
                    .iter()
                    .map(|n| {
                        if CameraPixelFormat::from_name(n).is_some() {
                            n.clone()
                        } else {
                            format!("{n} (not read by Ocellus)")
                        }
                    })
                    .collect();
                writeln!(f, "    pixel formats: {}", formats.join(", "))?;
                if let Some((lo, hi)) = d.exposure_us {
                    writeln!(f, "    exposure {lo}–{hi} µs")?;
                }
                if let Some((lo, hi)) = d.fps {
                    writeln!(f, "    frame rate {lo}–{hi} Hz")?;
                }
                if let Some((lo, hi)) = d.gain {
                    writeln!(f, "    gain {lo}–{hi}")?;
                }
                if !d.trigger_sources.is_empty() {
                    writeln!(f, "    trigger sources: {}", d.trigger_sources.join(", "))?;
                }
                if let Some(p) = d.packet_size {
                    writeln!(f, "    packet size {p} bytes")?;
                }
                Ok(())
            }
        }
    }
}

impl CameraInfo {
    /// A starting `[[cameras]]` block for this camera, named `name`: its best format
    /// for markers, its current region, free-running at the rig's rate (set `trigger`
    /// for a synchronised rig: docs/CAMERAS.md).
    pub fn rig_block(&self, name: &str) -> String {
        // A GigE Vision camera by its address (give it a persistent IP: the id is
        // resolved through discovery, whose interface need not be the stream's); a USB3
        // Vision camera by its id.
        let device = if self.protocol == "GigEVision" && !self.address.is_empty() {
            &self.address
        } else {
            &self.id
        };
        let mut s = format!(
            "[[cameras]]\nname = \"{name}\"\n[cameras.source]\nkind = \"genicam\"\n\
             device = \"{}\"    # {}: {} {}, serial {}, {}\n",
            escape(device),
            escape(&self.id),
            escape(&self.vendor),
            escape(&self.model),
            escape(&self.serial),
            escape(&self.protocol),
        );
        if let Ok(d) = &self.details {
            if let Some(f) = d.readable.first() {
                s.push_str(&format!("pixel_format = \"{}\"\n", f.name()));
            }
            s.push_str(&format!(
                "width = {}\nheight = {}\noffset_x = {}\noffset_y = {}\n",
                d.region.2, d.region.3, d.region.0, d.region.1
            ));
            let software = d.trigger_sources.iter().any(|t| t == "Software");
            s.push_str(&format!(
                "trigger = \"free\"                 # free | software{} | line\n",
                if software { "" } else { " (not offered)" }
            ));
        }
        s
    }
}

fn escape(s: &str) -> String {
    s.replace('\\', "\\\\").replace('"', "\\\"")
}

/// Aravis's device list is global state: one caller at a time.
static DISCOVERY: Mutex<()> = Mutex::new(());

/// Every GenICam camera this host sees, each opened to read what it offers.
pub fn enumerate() -> Vec<CameraInfo> {
    let _one = DISCOVERY.lock().unwrap_or_else(|e| e.into_inner());
    // SAFETY: the lock above keeps every other caller of Aravis's discovery out.
    #[allow(unsafe_code)]
    let devices = unsafe { aravis::get_device_list() };
    devices
        .into_iter()
        .map(|d| {
            let text = |c: &std::ffi::CString| c.to_string_lossy().into_owned();
            let id = text(&d.id);
            let opened = details(&id);
            let (serial, details) = match opened {
                Ok((serial, details)) => (serial, Ok(details)),
                Err(e) => (text(&d.physical_id), Err(e)),
            };
            CameraInfo {
                vendor: text(&d.vendor),
                model: text(&d.model),
                serial,
                physical_id: text(&d.physical_id),
                protocol: text(&d.protocol),
                address: text(&d.address),
                id,
                details,
            }
        })
        .collect()
}

fn details(id: &str) -> Result<(String, CameraDetails), String> {
    let cam = Camera::new(Some(id)).map_err(|e| e.message().to_owned())?;
    let serial = cam
        .device_serial_number()
        .or_else(|_| cam.string("DeviceID"))
        .map(|s| s.to_string())
        .unwrap_or_default();
    let (w, h) = cam.sensor_size().map_err(|e| e.message().to_owned())?;
    let (x, y, rw, rh) = cam.region().map_err(|e| e.message().to_owned())?;
    let pixel_formats: Vec<String> = cam
        .dup_available_pixel_formats_as_strings()
        .map(|v| v.into_iter().map(|s| s.to_string()).collect())
        .unwrap_or_default();
    let readable = CameraPixelFormat::ALL
        .into_iter()
        .filter(|f| {
            pixel_formats
                .iter()
                .any(|n| CameraPixelFormat::from_name(n) == Some(*f))
        })
        .collect();
    Ok((
        serial,
        CameraDetails {
            sensor: (w.max(0) as u32, h.max(0) as u32),
            region: (
                x.max(0) as u32,
                y.max(0) as u32,
                rw.max(0) as u32,
                rh.max(0) as u32,
            ),
            pixel_formats,
            readable,
            exposure_us: cam.exposure_time_bounds().ok(),
            exposure_now_us: cam.exposure_time().ok(),
            gain: cam.gain_bounds().ok(),
            fps: cam.frame_rate_bounds().ok(),
            trigger_sources: cam
                .dup_available_trigger_sources()
                .map(|v| v.into_iter().map(|s| s.to_string()).collect())
                .unwrap_or_default(),
            packet_size: cam
                .is_gv_device()
                .then(|| cam.gv_get_packet_size().ok())
                .flatten(),
        },
    ))
}

//! The camera panes' feed: a thread of the UI output that, while a page is open, takes
//! each camera's newest frame from its iceoryx2 frame service [`THUMB_HZ`] times a
//! second, and sends every page a downscaled grey thumbnail of it with what the pane
//! draws over it — the frame's detections (found by the rig's detector with the camera's
//! masks, on that very frame), the back-projections of the newest tracked points, the
//! mask rectangles — and the camera's figures: frame rate, capture latency
//! (exposure → publish), the frame's age when the UI took it, publisher restarts, and the
//! frame sets fusion had to do without it.
//!
//! It is one more subscriber of each frame service, like the recorder: it takes the
//! newest frame and releases it at once, so it never slows a capture process, and it
//! runs beside fusion, never in its way. With no page open it subscribes to nothing.
//!
//! A pane update is two WebSocket messages, queued for a page as one item (a page behind
//! loses whole updates, counted): a JSON text (`"type": "camera"`, below) and then a
//! binary message, [`THUMB_HEADER`] bytes — `b"OCTH"`, camera index (u16 LE), width,
//! height (u16 LE each), reserved (u16), frame sequence (u32 LE, low bits) — then
//! `width × height` grey bytes, row by row.

use std::fmt::Write as _;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::prelude::*;
use nalgebra::Point3;
use ocellus_capture::detect::{Detections, Detector, DetectorConfig, Rect};
use ocellus_capture::image::{ImageView, PixelFormat};
use ocellus_capture::transport::{FrameSubscriber, create_node};
use ocellus_triangulate::camera::CameraModel;

use super::{CameraUpdate, Shared, push_f};

/// Pane updates per camera per second, at most.
pub const THUMB_HZ: u32 = 15;
/// Largest thumbnail, pixels: frames are reduced by a whole factor to fit.
pub const THUMB_MAX: (u32, u32) = (320, 240);
/// Bytes before a thumbnail's pixels.
pub const THUMB_HEADER: usize = 16;
/// Longest wait for a tracks message before the panes go on without one.
const MAX_WAIT: Duration = Duration::from_millis(100);
/// How often a camera whose frame service cannot be subscribed to is tried again.
const RETRY: Duration = Duration::from_secs(1);

/// What the feed needs of each camera.
pub(super) struct CameraSpec {
    pub model: CameraModel,
    pub masks: Vec<Rect>,
}

/// One camera's pane state.
struct Pane {
    index: usize,
    spec: CameraSpec,
    subscriber: Option<FrameSubscriber<ipc::Service>>,
    last_try: Option<Instant>,
    error: Option<String>,
    detector: Option<Detector>,
    detections: Detections,
    thumb: Vec<u8>,
    scratch: Scratch,
    last_sequence: Option<u64>,
    restarts: u64,
    /// (exposure stamp, sequence) of the frames shown in the last ~2 s, for the rate.
    recent: std::collections::VecDeque<(u64, u64)>,
}

/// The feed's thread body: runs until `shared.stop`.
pub(super) fn run(
    config: &Config,
    rig: &str,
    rate_hz: f64,
    detector: DetectorConfig,
    cameras: Vec<CameraSpec>,
    shared: &Arc<Shared>,
) {
    // Thumbnails are worth only the CPU time nothing else of the run wants.
    if let Err(e) = crate::realtime::background(crate::realtime::Background::Idle) {
        tracing::warn!("ui camera panes: cannot lower their thread's priority: {e}");
    }
    let mut panes: Vec<Pane> = cameras
        .into_iter()
        .enumerate()
        .map(|(index, spec)| {
            let (detector, error) =
                match Detector::new(detector, spec.model.size().0).and_then(|mut d| {
                    d.set_mask(&spec.masks)?;
                    Ok(d)
                }) {
                    Ok(d) => (Some(d), None),
                    Err(e) => (None, Some(format!("detector: {e}"))),
                };
            Pane {
                index,
                spec,
                subscriber: None,
                last_try: None,
                error,
                detector,
                detections: Detections::new(),
                thumb: Vec::new(),
                scratch: Scratch::default(),
                last_sequence: None,
                restarts: 0,
                recent: std::collections::VecDeque::with_capacity(64),
            }
        })
        .collect();
    let mut node = None;
    let period = Duration::from_secs(1) / THUMB_HZ;
    let mut text = String::with_capacity(4096);
    let mut points: Vec<(u32, [f64; 3], bool)> = Vec::new();
    // Panes due per tracks message: enough to give every camera THUMB_HZ at the rig's rate.
    let per_set = (panes.len() as f64 * f64::from(THUMB_HZ) / rate_hz.max(1.0))
        .ceil()
        .max(1.0) as usize;
    let mut next = 0usize;
    let mut last_shown: Vec<Option<Instant>> = vec![None; panes.len()];
    while !(shared.stop.load(Ordering::Relaxed) || shared.cams_stop.load(Ordering::Relaxed)) {
        let watched = shared.clients.lock().map_or(0, |c| c.len());
        if watched == 0 || panes.is_empty() {
            std::thread::sleep(Duration::from_millis(100));
            continue;
        }
        // The work is done in fusion's shadow: right after a tracks message, when fusion
        // has finished its frame set and waits for the next. With no tracks coming (a
        // stalled run, when the panes matter most) it goes on every MAX_WAIT.
        let _ = shared.kick.1.recv_timeout(MAX_WAIT);
        if node.is_none() {
            match create_node::<ipc::Service>(config) {
                Ok(n) => node = Some(n),
                Err(e) => {
                    for p in &mut panes {
                        p.error = Some(format!("iceoryx2 node: {e}"));
                    }
                    continue;
                }
            }
        }
        let Some(node) = node.as_ref() else { continue };
        // Masks saved from a page: this pane's detector takes them now (fusion's, from the
        // next start).
        if let Ok(mut edits) = shared.mask_edits.lock() {
            for (pane, edit) in panes.iter_mut().zip(edits.iter_mut()) {
                if let Some(rects) = edit.take() {
                    if let Some(d) = pane.detector.as_mut()
                        && let Err(e) = d.set_mask(&rects)
                    {
                        pane.error = Some(format!("masks: {e}"));
                    }
                    pane.spec.masks = rects;
                }
            }
        }
        if let Ok(latest) = shared.latest.lock() {
            points.clear();
            points.extend_from_slice(&latest);
        }
        // The next cameras due, round robin.
        let mut done = 0;
        for _ in 0..panes.len() {
            if done == per_set {
                break;
            }
            let k = next;
            next = (next + 1) % panes.len();
            if last_shown[k].is_some_and(|t| t.elapsed() < period) {
                continue;
            }
            let pane = &mut panes[k];
            if pane.subscriber.is_none() && pane.last_try.is_none_or(|t| t.elapsed() >= RETRY) {
                pane.last_try = Some(Instant::now());
                match FrameSubscriber::create(node, rig, pane.spec.model.name()) {
                    Ok(s) => pane.subscriber = Some(s),
                    Err(e) => pane.error = Some(format!("frames: {e}")),
                }
            }
            if let Some(update) = pane.take(&points, &shared.missing, &mut text) {
                shared.broadcast_camera(update);
                last_shown[k] = Some(Instant::now());
                done += 1;
            }
        }
    }
}

impl Pane {
    /// The camera's newest frame as a pane update, if a new one has come.
    fn take(
        &mut self,
        points: &[(u32, [f64; 3], bool)],
        missing: &[std::sync::atomic::AtomicU64],
        text: &mut String,
    ) -> Option<CameraUpdate> {
        let frame = match self.subscriber.as_ref()?.receive_latest() {
            Ok(Some(f)) => f,
            Ok(None) => return None,
            Err(e) => {
                // A broken service: subscribe again later.
                self.error = Some(format!("frames: {e}"));
                self.subscriber = None;
                return None;
            }
        };
        let h = *frame.header();
        let now = ocellus_clock::monotonic_ns();
        if self.last_sequence.is_some_and(|last| h.sequence < last) {
            self.restarts += 1;
            self.recent.clear();
        }
        self.last_sequence = Some(h.sequence);
        self.recent.push_back((h.exposure_mid_ns, h.sequence));
        while self
            .recent
            .front()
            .is_some_and(|&(t, _)| t + 2_000_000_000 < h.exposure_mid_ns)
        {
            self.recent.pop_front();
        }
        let fps = match (self.recent.front(), self.recent.back()) {
            (Some(&(t0, s0)), Some(&(t1, s1))) if t1 > t0 => {
                (s1 - s0) as f64 * 1e9 / (t1 - t0) as f64
            }
            _ => 0.0,
        };
        let (w, h_px) = self.spec.model.size();
        let mut error = None;
        let image = match frame.image() {
            Ok(img) if (img.width(), img.height()) == (w, h_px) => Some(img),
            Ok(img) => {
                error = Some(format!(
                    "frame {}×{}, the calibration says {w}×{h_px}",
                    img.width(),
                    img.height()
                ));
                Some(img)
            }
            Err(e) => {
                error = Some(format!("frame: {e}"));
                None
            }
        };
        self.detections.clear();
        let (tw, th) = match &image {
            Some(img) => {
                if error.is_none()
                    && let Some(d) = self.detector.as_mut()
                    && let Err(e) = d.detect(img, &mut self.detections)
                {
                    error = Some(format!("detect: {e}"));
                }
                thumbnail(
                    img,
                    self.index,
                    h.sequence,
                    &mut self.thumb,
                    &mut self.scratch,
                )
            }
            None => (0, 0),
        };
        if error.is_none() {
            error = self.error.take();
        } else {
            self.error = None;
        }
        let scale = if tw > 0 {
            f64::from(w) / f64::from(tw)
        } else {
            1.0
        };
        text.clear();
        let _ = write!(
            text,
            "{{\"type\":\"camera\",\"camera\":{},\"name\":{},\"sequence\":{},\"size\":[{w},{h_px}],\
             \"thumb\":[{tw},{th}],\"scale\":",
            self.index,
            serde_json::Value::from(self.spec.model.name()),
            h.sequence,
        );
        push_f(text, scale);
        text.push_str(",\"detections\":[");
        for (i, d) in self.detections.as_slice().iter().enumerate() {
            if i > 0 {
                text.push(',');
            }
            text.push('[');
            push_f(text, d.x);
            text.push(',');
            push_f(text, d.y);
            let _ = write!(text, ",{}]", d.area);
        }
        text.push_str("],\"projected\":[");
        let mut first = true;
        for &(id, p, on_body) in points {
            let Some(px) = self
                .spec
                .model
                .project_quiet(&Point3::new(p[0], p[1], p[2]))
            else {
                continue;
            };
            if !self.spec.model.in_image(px) {
                continue;
            }
            if !first {
                text.push(',');
            }
            first = false;
            let _ = write!(text, "[{id},");
            push_f(text, px.x);
            text.push(',');
            push_f(text, px.y);
            let _ = write!(text, ",{}]", u8::from(on_body));
        }
        text.push_str("],\"masks\":[");
        for (i, r) in self.spec.masks.iter().enumerate() {
            if i > 0 {
                text.push(',');
            }
            let _ = write!(text, "[{},{},{},{}]", r.x0, r.y0, r.x1, r.y1);
        }
        text.push_str("],\"fps\":");
        push_f(text, fps);
        let us = |a: u64, b: u64| b.saturating_sub(a) / 1000;
        let _ = write!(
            text,
            ",\"exposure_to_publish_us\":{},\"age_us\":{},\"restarts\":{},\"sets_without\":{},\"error\":{}}}",
            us(h.exposure_mid_ns, h.publish_ns),
            us(h.exposure_mid_ns, now),
            self.restarts,
            missing
                .get(self.index)
                .map_or(0, |m| m.load(Ordering::Relaxed)),
            error.map_or(serde_json::Value::Null, serde_json::Value::from),
        );
        Some(CameraUpdate {
            text: Arc::from(text.as_str()),
            thumb: Arc::from(&self.thumb[..]),
        })
    }
}

/// Row buffers of [`thumbnail`], kept between frames.
#[derive(Default)]
pub(super) struct Scratch {
    columns: Vec<u16>,
    luma: Vec<u8>,
}

/// Writes the thumbnail message of `img` (header and grey pixels, each the mean of a
/// whole-factor block of the frame's luma) into `out`; returns its size.
pub(super) fn thumbnail(
    img: &ImageView<'_>,
    camera: usize,
    sequence: u64,
    out: &mut Vec<u8>,
    scratch: &mut Scratch,
) -> (u32, u32) {
    let (w, h) = (img.width(), img.height());
    let f = w
        .div_ceil(THUMB_MAX.0)
        .max(h.div_ceil(THUMB_MAX.1))
        .clamp(1, 256);
    let (tw, th) = (w / f, h / f);
    out.clear();
    out.extend_from_slice(b"OCTH");
    out.extend_from_slice(&(camera.min(usize::from(u16::MAX)) as u16).to_le_bytes());
    out.extend_from_slice(&(tw.min(65535) as u16).to_le_bytes());
    out.extend_from_slice(&(th.min(65535) as u16).to_le_bytes());
    out.extend_from_slice(&0u16.to_le_bytes());
    out.extend_from_slice(&(sequence as u32).to_le_bytes());
    debug_assert_eq!(out.len(), THUMB_HEADER);
    let (f, tw_us) = (f as usize, tw as usize);
    let used = tw_us * f;
    scratch.columns.clear();
    scratch.columns.resize(used, 0);
    scratch.luma.resize(used, 0);
    let n = (f * f) as u32;
    for ty in 0..th {
        // Each column's sum over the block's rows (f ≤ 256 rows of ≤ 255 fit a u16)…
        scratch.columns.iter_mut().for_each(|s| *s = 0);
        for dy in 0..f as u32 {
            let row = img.row(ty * f as u32 + dy);
            let luma: &[u8] = match img.format() {
                PixelFormat::Gray8 => &row[..used],
                PixelFormat::Rgb24 => {
                    for (l, p) in scratch.luma.iter_mut().zip(row.chunks_exact(3)) {
                        *l = ((77 * u32::from(p[0]) + 150 * u32::from(p[1]) + 29 * u32::from(p[2]))
                            >> 8) as u8;
                    }
                    &scratch.luma
                }
                // Y0 U Y1 V: the luma of pixel x is byte 2x.
                PixelFormat::Yuyv => {
                    for (l, y) in scratch.luma.iter_mut().zip(row.iter().step_by(2)) {
                        *l = *y;
                    }
                    &scratch.luma
                }
            };
            for (s, &v) in scratch.columns.iter_mut().zip(luma) {
                *s += u16::from(v);
            }
        }
        // … then each block's sum over its columns.
        out.extend(
            scratch
                .columns
                .chunks_exact(f)
                .map(|block| (block.iter().map(|&v| u32::from(v)).sum::<u32>() / n) as u8),
        );
    }
    (tw, th)
}

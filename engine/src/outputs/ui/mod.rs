//! The web UI (`ocellus run|demo --ui`, `[[outputs]] kind = "ui"`; docs/UI.md): a single
//! page served from the binary itself — every asset embedded, three.js vendored — and a
//! WebSocket that streams the tracks to it.
//!
//! It is an output like NatNet or VRPN: its [`Sink`] runs on the output's own thread,
//! subscribed to the tracks topic, so fusion never waits for it. Each message is turned
//! into one JSON text at most 60 times a second and offered to every connected page
//! through a queue of [`QUEUE`] messages; a page that does not keep up loses its own
//! updates (counted), never anyone else's, and one whose socket stays blocked for a
//! second is dropped.
//!
//! HTTP is served by an acceptor thread and one short-lived thread per connection (at
//! most [`MAX_CONNECTIONS`]): `GET` of the embedded files and `GET /ws` (the WebSocket
//! upgrade), and `POST` of a page's changes (masks, takes). Requests are bounded (head
//! ≤ 8 KiB, 2 s to send it once begun, 30 s for a connection's first byte). Bound to
//! loopback, a request must name a loopback host (no DNS rebinding) and a WebSocket's
//! `Origin` must be the page's own; bound to any other address, every request must also
//! carry the run's token (`?token=…` once, then its cookie), which is printed on the
//! console.
//! Responses forbid loading anything from another host (`Content-Security-Policy`).

use std::io::{Read, Write};
use std::net::{IpAddr, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam::channel::{Receiver, Sender, TrySendError, bounded};
use hdrhistogram::Histogram;

use iceoryx2::config::Config;

use crate::outputs::{OutputCounters, OutputError, RigInfo, Sink};
use crate::rig::outputs::UiSettings;
use crate::wire::{StageStamps, TracksMessage};

/// Connections served at once (pages and asset requests together): 16.
pub const MAX_CONNECTIONS: usize = 16;
/// Messages queued per page: 4 (a page further behind loses updates).
pub const QUEUE: usize = 4;
/// Camera pane updates queued per page (a page further behind loses them).
pub const CAMERA_QUEUE: usize = 8;
/// Shortest interval between two updates, ns: 60 Hz.
pub const MIN_INTERVAL_NS: u64 = 16_666_667;
/// Largest request head, bytes.
const MAX_HEAD: usize = 8192;
/// Time to send a request head, and a write's limit.
const IO_TIMEOUT: Duration = Duration::from_secs(2);
/// Longest wait for a connection's first byte: longer than a browser keeps a connection
/// it opened ahead of its requests unused (Chromium: 10 s).
const IDLE_TIMEOUT: Duration = Duration::from_secs(30);
/// A page whose socket takes longer than this to take an update is dropped.
const WS_WRITE_TIMEOUT: Duration = Duration::from_secs(1);
/// Frustum depth drawn for each camera, metres.
const FRUSTUM_DEPTH_M: f64 = 0.4;

/// An embedded file.
struct Asset {
    path: &'static str,
    mime: &'static str,
    body: &'static [u8],
}

const ASSETS: &[Asset] = &[
    Asset {
        path: "/",
        mime: "text/html; charset=utf-8",
        body: include_bytes!("assets/index.html"),
    },
    Asset {
        path: "/style.css",
        mime: "text/css; charset=utf-8",
        body: include_bytes!("assets/style.css"),
    },
    Asset {
        path: "/app.js",
        mime: "text/javascript; charset=utf-8",
        body: include_bytes!("assets/app.js"),
    },
    Asset {
        path: "/three.module.min.js",
        mime: "text/javascript; charset=utf-8",
        body: include_bytes!("assets/three.module.min.js"),
    },
    Asset {
        path: "/OrbitControls.js",
        mime: "text/javascript; charset=utf-8",
        body: include_bytes!("assets/OrbitControls.js"),
    },
    Asset {
        path: "/CSS2DRenderer.js",
        mime: "text/javascript; charset=utf-8",
        body: include_bytes!("assets/CSS2DRenderer.js"),
    },
    Asset {
        path: "/THREE_LICENSE",
        mime: "text/plain; charset=utf-8",
        body: include_bytes!("assets/THREE_LICENSE"),
    },
];

const SECURITY_HEADERS: &str = "Cache-Control: no-store\r\n\
X-Content-Type-Options: nosniff\r\n\
X-Frame-Options: DENY\r\n\
Referrer-Policy: no-referrer\r\n\
Content-Security-Policy: default-src 'self'; script-src 'self'; style-src 'self'; \
img-src 'self' data: blob:; connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; \
form-action 'none'\r\n";

/// A page's end of the broadcast: the tracks, and the camera panes apart (so that
/// thumbnails never crowd out the 3-D view's updates).
struct Client {
    tx: Sender<Arc<str>>,
    cams: Sender<CameraUpdate>,
}

/// One camera pane's update ([`cameras`]): its JSON text, then its thumbnail.
#[derive(Clone)]
struct CameraUpdate {
    text: Arc<str>,
    thumb: Arc<[u8]>,
}

/// What the acceptor, the pages' threads and the sink share.
struct Shared {
    clients: Mutex<Vec<Client>>,
    hello: Arc<str>,
    token: String,
    need_token: bool,
    port: u16,
    stop: AtomicBool,
    active: AtomicUsize,
    connections: AtomicU64,
    malformed: AtomicU64,
    dropped_clients: AtomicU64,
    send_errors: AtomicU64,
    /// The newest tracked points (id, position m, on a body), for the panes'
    /// back-projections; written only while a page is open.
    latest: Mutex<Vec<(u32, [f64; 3], bool)>>,
    /// Per camera (calibration order), the frame sets fused without it.
    missing: Vec<AtomicU64>,
    /// Camera pane updates a page lost because it was behind.
    thumbs_dropped: AtomicU64,
    /// A tracks message has gone out: the camera panes' turn ([`cameras`]).
    kick: (Sender<()>, Receiver<()>),
    /// Each camera's name and frame size, in calibration order.
    camera_sizes: Vec<(String, (u32, u32))>,
    /// The rig file, where mask edits are saved.
    rig_path: Option<std::path::PathBuf>,
    /// Held while a mask edit is saved.
    saving: Mutex<()>,
    /// Per camera, masks saved from a page that its pane has not taken yet.
    mask_edits: Mutex<Vec<Option<Vec<ocellus_capture::detect::Rect>>>>,
    /// The fusion stage's mask changes, in a run with one.
    mask_updates: Option<crate::fusion::pipeline::MaskUpdates>,
    /// The live calibration's view (`calibrate wand --live --ui`), when there is one.
    calibration: Option<Arc<FeedText>>,
    /// Stops the camera panes' thread alone (the run's frames are gone, the page stays).
    cams_stop: AtomicBool,
    /// The run's takes (`--takes`): the page's Record button.
    takes: Option<crate::recorder::takes::Takes>,
}

impl Shared {
    /// Offers a pane update to every page.
    fn broadcast_camera(&self, update: CameraUpdate) {
        let Ok(clients) = self.clients.lock() else {
            return;
        };
        for c in clients.iter() {
            if let Err(TrySendError::Full(_)) = c.cams.try_send(update.clone()) {
                self.thumbs_dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }
}

/// The UI output.
pub struct Server {
    url: String,
    shared: Arc<Shared>,
    acceptor: Option<JoinHandle<()>>,
    cameras: Option<JoinHandle<()>>,
    last_ns: u64,
    text: String,
    frames_sent: u64,
    updates_dropped: u64,
    health: Health,
    /// A live calibration's view: the page is served on after the run (its frames and
    /// tracks) ends, until the calibration lets go of it.
    linger: Option<CalibrationFeed>,
    /// Every output's send latency.
    board: Option<crate::outputs::OutputBoard>,
}

/// The newest state of a live calibration, as the JSON text the page gets.
#[derive(Default)]
struct FeedText {
    /// Bumped on every publish.
    version: AtomicU64,
    text: Mutex<Option<Arc<str>>>,
    /// The newest version a page has been sent.
    delivered: AtomicU64,
}

/// A UI server kept serving past its run.
struct Kept {
    shared: Arc<Shared>,
    acceptor: Option<JoinHandle<()>>,
}

impl Drop for Kept {
    fn drop(&mut self) {
        stop_serving(&self.shared);
        if let Some(h) = self.acceptor.take() {
            let _ = h.join();
        }
    }
}

/// What `ocellus calibrate wand --live --ui` shows (docs/UI.md, "Calibration view"): the
/// calibration publishes its state — one JSON text of `"type": "calibration"` — and
/// every page gets the newest one (at least each time it changes, and on connecting).
///
/// A UI output started with a feed in its [`RigInfo::calibration`] keeps serving after
/// its run ends (the collection is over, the solve and its result are still to come)
/// until the last clone of the feed is dropped or [`CalibrationFeed::close`]d.
#[derive(Clone, Default)]
pub struct CalibrationFeed {
    text: Arc<FeedText>,
    kept: Arc<Mutex<Vec<Kept>>>,
}

impl std::fmt::Debug for CalibrationFeed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("CalibrationFeed")
            .field("version", &self.text.version.load(Ordering::Relaxed))
            .finish()
    }
}

impl CalibrationFeed {
    /// A feed nothing has been published to.
    pub fn new() -> Self {
        Self::default()
    }

    /// Makes `text` (a JSON object with `"type": "calibration"`) the newest state.
    pub fn publish(&self, text: String) {
        if let Ok(mut t) = self.text.text.lock() {
            *t = Some(Arc::from(text));
            self.text.version.fetch_add(1, Ordering::Release);
        }
    }

    /// The newest state published.
    pub fn newest(&self) -> Option<String> {
        self.text.text.lock().ok()?.as_deref().map(str::to_owned)
    }

    /// Waits up to `timeout` until a page has been sent the newest state (false: none
    /// was, e.g. no page is open).
    pub fn delivered_within(&self, timeout: Duration) -> bool {
        let deadline = std::time::Instant::now() + timeout;
        loop {
            let v = self.text.version.load(Ordering::Acquire);
            if self.text.delivered.load(Ordering::Acquire) >= v {
                return true;
            }
            if std::time::Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// Stops serving the pages kept open past their run.
    pub fn close(&self) {
        let kept = self.kept.lock().map(|mut k| std::mem::take(&mut *k));
        drop(kept);
    }

    /// Servers kept serving past their run.
    pub fn serving(&self) -> usize {
        self.kept.lock().map_or(0, |k| k.len())
    }

    fn keep(&self, k: Kept) {
        if let Ok(mut kept) = self.kept.lock() {
            kept.push(k);
        }
    }

    /// The newest text, if newer than `seen` (which it updates).
    fn newer_than(text: &FeedText, seen: &mut u64) -> Option<Arc<str>> {
        let v = text.version.load(Ordering::Acquire);
        if v <= *seen {
            return None;
        }
        let t = text.text.lock().ok()?.clone()?;
        *seen = v;
        Some(t)
    }
}

/// Ends every page's thread and the acceptor's loop.
fn stop_serving(shared: &Shared) {
    shared.stop.store(true, Ordering::Relaxed);
    shared.cams_stop.store(true, Ordering::Relaxed);
    if let Ok(mut c) = shared.clients.lock() {
        c.clear();
    }
}

impl std::fmt::Debug for Server {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ui::Server")
            .field("url", &self.url)
            .finish()
    }
}

/// Latency and rate figures from the tracks' own stamps: what the run's summary computes
/// from the same stamps, as it does (the warm-up's sets left out, a set later than a
/// period back-filled as HdrHistogram's `record_correct` does).
struct Health {
    /// The summary's stages, in its order.
    stages: Vec<Stage>,
    /// Sets at the start the stages leave out (the summary's warm-up).
    warmup_sets: u64,
    /// The trigger period, µs (the back-fill's interval).
    period_us: u64,
    /// The rig's cameras (a set with all of them is complete).
    cameras: u32,
    /// After the warm-up: sets with every camera, and with some missing (the summary's
    /// `frames_complete`, `frames_partial`).
    complete: u64,
    partial: u64,
    sets: u64,
    missed: u64,
    last_frame: Option<u64>,
    window: std::collections::VecDeque<u64>,
}

impl Health {
    fn new(warmup_sets: u64, rate_hz: f64, cameras: usize) -> Self {
        let h = || {
            Histogram::<u64>::new_with_bounds(1, 60_000_000, 3)
                .unwrap_or_else(|_| unreachable_histogram())
        };
        let stage = |name, key, from: fn(&StageStamps) -> u64, to: fn(&StageStamps) -> u64| Stage {
            name,
            key,
            from,
            to,
            histogram: h(),
            bins: [0; HISTOGRAM_BINS],
        };
        Health {
            stages: vec![
                stage(
                    "exposure → published",
                    "exposure_to_published",
                    |s| s.exposure_ns,
                    |s| s.published_ns,
                ),
                stage(
                    "exposure → received",
                    "exposure_to_received",
                    |s| s.exposure_ns,
                    |s| s.received_ns,
                ),
                stage(
                    "received → detected",
                    "received_to_detected",
                    |s| s.received_ns,
                    |s| s.detected_ns,
                ),
                stage(
                    "received → triangulated",
                    "received_to_triangulated",
                    |s| s.received_ns,
                    |s| s.triangulated_ns,
                ),
                stage(
                    "received → tracks",
                    "received_to_tracks",
                    |s| s.received_ns,
                    |s| s.tracked_ns,
                ),
                stage(
                    "exposure → tracks",
                    "exposure_to_tracks",
                    |s| s.exposure_ns,
                    |s| s.tracked_ns,
                ),
            ],
            warmup_sets,
            period_us: if rate_hz > 0.0 {
                // The summary's `period_ns / 1000`, truncated.
                (1e6 / rate_hz + 1e-6).floor() as u64
            } else {
                0
            },
            cameras: cameras.min(32) as u32,
            complete: 0,
            partial: 0,
            sets: 0,
            missed: 0,
            last_frame: None,
            window: std::collections::VecDeque::with_capacity(1024),
        }
    }

    fn record(&mut self, msg: &TracksMessage, now_ns: u64) {
        if self.sets >= self.warmup_sets {
            for stage in &mut self.stages {
                stage.record(&msg.stamps, self.period_us);
            }
            if msg.cameras_present.count_ones() >= self.cameras {
                self.complete += 1;
            } else {
                self.partial += 1;
            }
        }
        if let Some(last) = self.last_frame
            && msg.frame_index > last
        {
            self.missed += msg.frame_index - last - 1;
        }
        self.last_frame = Some(msg.frame_index);
        self.sets += 1;
        self.window.push_back(now_ns);
        while self
            .window
            .front()
            .is_some_and(|&t| t + 1_000_000_000 < now_ns)
        {
            self.window.pop_front();
        }
    }

    fn rate_hz(&self) -> f64 {
        match (self.window.front(), self.window.back()) {
            (Some(&a), Some(&b)) if b > a && self.window.len() > 1 => {
                (self.window.len() - 1) as f64 * 1e9 / (b - a) as f64
            }
            _ => 0.0,
        }
    }
}

/// Bins of a stage's live histogram: powers of two of µs, from below 32 µs to 32 ms and
/// above.
pub const HISTOGRAM_BINS: usize = 12;

/// One stage's latency, from two of the tracks' stamps.
struct Stage {
    name: &'static str,
    key: &'static str,
    from: fn(&StageStamps) -> u64,
    to: fn(&StageStamps) -> u64,
    histogram: Histogram<u64>,
    /// Counts per power-of-two bin: bin 0 below 32 µs, bin i in [2^(i+4), 2^(i+5)) µs,
    /// the last everything from 32 ms up.
    bins: [u64; HISTOGRAM_BINS],
}

impl Stage {
    fn record(&mut self, s: &StageStamps, period_us: u64) {
        let (from, to) = ((self.from)(s), (self.to)(s));
        if from == 0 || to < from {
            return;
        }
        let us = ((to - from) / 1000).clamp(1, 60_000_000);
        // As the summary's histograms: a set later than a period stands for the ones a
        // steady stream would have had behind it (coordinated omission).
        let _ = if period_us > 0 {
            self.histogram.record_correct(us, period_us)
        } else {
            self.histogram.record(us)
        };
        // The bins count what the histogram does: the value, and its back-fill (value −
        // period, − 2 periods, … while at least a period).
        let mut v = us;
        loop {
            let bin = (63 - v.leading_zeros() as usize).saturating_sub(4);
            self.bins[bin.min(HISTOGRAM_BINS - 1)] += 1;
            if period_us == 0 || v <= period_us {
                break;
            }
            v -= period_us;
            if v < period_us {
                break;
            }
        }
    }

    fn quantile(&self, q: f64) -> u64 {
        if self.histogram.is_empty() {
            0
        } else {
            self.histogram.value_at_quantile(q)
        }
    }
}

/// `Histogram::new_with_bounds(1, 60 s, 3)` cannot fail; this is never called.
fn unreachable_histogram() -> Histogram<u64> {
    Histogram::<u64>::new(3).unwrap_or_else(|_| std::process::abort())
}

/// 128 random bits from the kernel, hex.
fn new_token() -> std::io::Result<String> {
    let mut bytes = [0u8; 16];
    std::fs::File::open("/dev/urandom")?.read_exact(&mut bytes)?;
    Ok(bytes.iter().map(|b| format!("{b:02x}")).collect())
}

impl Server {
    /// Binds the UI's port and starts serving. With `frames` (the run's iceoryx2 domain),
    /// the camera panes show the cameras' frames ([`cameras`]); without, they stay empty.
    pub fn bind(
        name: &str,
        s: &UiSettings,
        rig: &RigInfo,
        frames: Option<&Config>,
    ) -> Result<Server, OutputError> {
        let addr = SocketAddr::new(s.address, s.port);
        let err = |what| OutputError::socket(name, what, addr);
        let listener = TcpListener::bind(addr).map_err(err("listen on TCP"))?;
        listener
            .set_nonblocking(true)
            .map_err(err("configure TCP"))?;
        let port = listener
            .local_addr()
            .map_err(err("read the address"))?
            .port();
        let token = new_token().map_err(err("make the access token for"))?;
        let need_token = !s.address.is_loopback();
        let host = match s.address {
            IpAddr::V6(a) => format!("[{a}]:{port}"),
            a => format!("{a}:{port}"),
        };
        // The URL the console shows carries the token (a page opened with it may change
        // things: masks); the summary's endpoint does not.
        let url = format!("http://{host}/");
        let console_url = format!("http://{host}/?token={token}");
        let shared = Arc::new(Shared {
            clients: Mutex::new(Vec::new()),
            hello: hello_json(rig).into(),
            token,
            need_token,
            port,
            stop: AtomicBool::new(false),
            active: AtomicUsize::new(0),
            connections: AtomicU64::new(0),
            malformed: AtomicU64::new(0),
            dropped_clients: AtomicU64::new(0),
            send_errors: AtomicU64::new(0),
            latest: Mutex::new(Vec::with_capacity(crate::wire::MAX_POINTS)),
            missing: rig.cameras.iter().map(|_| AtomicU64::new(0)).collect(),
            thumbs_dropped: AtomicU64::new(0),
            kick: bounded(1),
            camera_sizes: rig
                .cameras
                .iter()
                .map(|c| (c.name().to_owned(), c.size()))
                .collect(),
            rig_path: rig.path.clone(),
            saving: Mutex::new(()),
            mask_edits: Mutex::new(vec![None; rig.cameras.len()]),
            mask_updates: rig.mask_updates.clone(),
            calibration: rig.calibration.as_ref().map(|f| f.text.clone()),
            cams_stop: AtomicBool::new(false),
            takes: rig.takes.clone(),
        });
        let acceptor = {
            let shared = shared.clone();
            std::thread::Builder::new()
                .name(format!("{name}-http"))
                .spawn(move || accept_loop(&listener, &shared))
                .map_err(|source| OutputError::Thread {
                    output: name.to_owned(),
                    source,
                })?
        };
        let cameras = match frames {
            Some(config) => {
                let (feed, config, rig_name) = (shared.clone(), config.clone(), rig.name.clone());
                let (detector, rate_hz) = (rig.detector, rig.rate_hz);
                let specs: Vec<cameras::CameraSpec> = rig
                    .cameras
                    .iter()
                    .map(|c| cameras::CameraSpec {
                        model: c.clone(),
                        masks: rig
                            .masks
                            .iter()
                            .find(|m| m.camera == c.name())
                            .map(|m| m.rects.clone())
                            .unwrap_or_default(),
                    })
                    .collect();
                let spawned = std::thread::Builder::new()
                    .name(format!("{name}-cams"))
                    .spawn(move || {
                        cameras::run(&config, &rig_name, rate_hz, detector, specs, &feed)
                    });
                match spawned {
                    Ok(h) => Some(h),
                    Err(source) => {
                        shared.stop.store(true, Ordering::Relaxed);
                        let _ = acceptor.join();
                        return Err(OutputError::Thread {
                            output: name.to_owned(),
                            source,
                        });
                    }
                }
            }
            None => None,
        };
        // The one line a user needs: where to point the browser.
        eprintln!("ocellus: web UI at {console_url}");
        Ok(Server {
            url,
            shared,
            acceptor: Some(acceptor),
            cameras,
            last_ns: 0,
            text: String::with_capacity(16 * 1024),
            frames_sent: 0,
            updates_dropped: 0,
            health: Health::new(rig.warmup_sets, rig.rate_hz, rig.cameras.len()),
            linger: rig.calibration.clone(),
            board: rig.board.clone(),
        })
    }

    /// The page's address, without the token (the console shows the one with it).
    pub fn url(&self) -> &str {
        &self.url
    }

    /// Updates a page lost because it was behind.
    pub fn updates_dropped(&self) -> u64 {
        self.updates_dropped
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        // The camera panes' thread goes with the run (its frames do): a calibration's
        // page stays, served by the acceptor the feed keeps.
        if let (Some(feed), Some(acceptor)) = (self.linger.take(), self.acceptor.take()) {
            self.shared.cams_stop.store(true, Ordering::Relaxed);
            if let Some(h) = self.cameras.take() {
                let _ = h.join();
            }
            feed.keep(Kept {
                shared: self.shared.clone(),
                acceptor: Some(acceptor),
            });
            return;
        }
        stop_serving(&self.shared);
        for h in [self.acceptor.take(), self.cameras.take()]
            .into_iter()
            .flatten()
        {
            let _ = h.join();
        }
    }
}

impl Sink for Server {
    fn send(&mut self, msg: &TracksMessage, now_ns: u64) -> usize {
        self.health.record(msg, now_ns);
        for (i, m) in self.shared.missing.iter().enumerate() {
            if i < 32 && msg.cameras_present & (1 << i) == 0 {
                m.fetch_add(1, Ordering::Relaxed);
            }
        }
        // Every set, the camera panes' turn (if a page watches them).
        let _ = self.shared.kick.0.try_send(());
        if self.last_ns != 0 && now_ns.saturating_sub(self.last_ns) < MIN_INTERVAL_NS {
            return 0;
        }
        if self.shared.clients.lock().map_or(true, |c| c.is_empty()) {
            return 0;
        }
        if let Ok(mut latest) = self.shared.latest.lock() {
            latest.clear();
            let n = (msg.n_points as usize).min(msg.points.len());
            latest.extend(
                msg.points[..n]
                    .iter()
                    .map(|p| (p.id, p.position, p.body_id != u32::MAX)),
            );
        }
        let Ok(mut clients) = self.shared.clients.lock() else {
            return 0;
        };
        self.last_ns = now_ns;
        tracks_json(&mut self.text, msg, &self.health, self.board.as_ref());
        let text: Arc<str> = Arc::from(self.text.as_str());
        let mut sent = 0;
        let mut dropped = 0;
        clients.retain(|c| match c.tx.try_send(text.clone()) {
            Ok(()) => {
                sent += 1;
                true
            }
            Err(TrySendError::Full(_)) => {
                dropped += 1;
                true
            }
            Err(TrySendError::Disconnected(_)) => false,
        });
        self.updates_dropped += dropped;
        if sent > 0 {
            self.frames_sent += 1;
        }
        sent
    }

    fn poll(&mut self, _now_ns: u64) {}

    fn counters(&self) -> OutputCounters {
        let s = &self.shared;
        OutputCounters {
            frames_sent: self.frames_sent,
            // An update a page lost because its queue was full is a frame it did not get.
            send_errors: s.send_errors.load(Ordering::Relaxed) + self.updates_dropped,
            malformed: s.malformed.load(Ordering::Relaxed),
            connections: s.connections.load(Ordering::Relaxed),
            dropped_clients: s.dropped_clients.load(Ordering::Relaxed),
            clients: s.clients.lock().map_or(0, |c| c.len() as u64),
        }
    }

    fn endpoint(&self) -> String {
        self.url.clone()
    }
}

fn accept_loop(listener: &TcpListener, shared: &Arc<Shared>) {
    // The pages' threads (started from this one, so they inherit it) yield to the run's
    // hot path: a browser is served with what CPU is left.
    if let Err(e) = crate::realtime::background(crate::realtime::Background::Nice(10)) {
        tracing::warn!("ui: cannot lower the web server's priority: {e}");
    }
    while !shared.stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, _peer)) => {
                if shared.active.load(Ordering::Relaxed) >= MAX_CONNECTIONS {
                    let mut stream = stream;
                    let _ = stream.set_write_timeout(Some(IO_TIMEOUT));
                    let _ = respond(
                        &mut stream,
                        "503 Service Unavailable",
                        "text/plain",
                        b"busy\n",
                        "",
                    );
                    continue;
                }
                shared.active.fetch_add(1, Ordering::Relaxed);
                let s = shared.clone();
                let spawned = std::thread::Builder::new()
                    .name("ui-conn".into())
                    .spawn(move || {
                        serve(stream, &s);
                        s.active.fetch_sub(1, Ordering::Relaxed);
                    });
                if spawned.is_err() {
                    shared.active.fetch_sub(1, Ordering::Relaxed);
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(50)),
        }
    }
}

/// A parsed request head.
#[derive(Debug, PartialEq)]
struct Request {
    method: String,
    path: String,
    query: String,
    headers: Vec<(String, String)>,
}

impl Request {
    fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, v)| v.as_str())
    }

    fn query_param(&self, name: &str) -> Option<&str> {
        self.query.split('&').find_map(|kv| {
            let (k, v) = kv.split_once('=')?;
            (k == name).then_some(v)
        })
    }

    fn cookie(&self, name: &str) -> Option<&str> {
        self.header("cookie")?.split(';').find_map(|kv| {
            let (k, v) = kv.trim().split_once('=')?;
            (k == name).then_some(v)
        })
    }
}

/// Parses a request head (up to the blank line); `None` if it is not HTTP/1.x.
fn parse_head(head: &str) -> Option<Request> {
    let mut lines = head.split("\r\n");
    let mut first = lines.next()?.split(' ');
    let (method, target, version) = (first.next()?, first.next()?, first.next()?);
    if first.next().is_some() || !version.starts_with("HTTP/1.") || !target.starts_with('/') {
        return None;
    }
    let (path, query) = target.split_once('?').unwrap_or((target, ""));
    let mut headers = Vec::new();
    for line in lines.take_while(|l| !l.is_empty()) {
        let (n, v) = line.split_once(':')?;
        headers.push((n.trim().to_ascii_lowercase(), v.trim().to_owned()));
        if headers.len() > 64 {
            return None;
        }
    }
    Some(Request {
        method: method.to_owned(),
        path: path.to_owned(),
        query: query.to_owned(),
        headers,
    })
}

/// Reads a request head, byte by byte to its blank line (the WebSocket's first frame
/// must stay in the socket).
/// Reads a request head: its first byte may take [`IDLE_TIMEOUT`] to come (a browser
/// opens connections ahead of its requests and sends on them later; closing such a
/// socket sooner would fail the POST it then carries), the whole head then
/// [`IO_TIMEOUT`].
fn read_head(stream: &mut TcpStream) -> Option<String> {
    let mut head = Vec::with_capacity(1024);
    let mut byte = [0u8; 1];
    let _ = stream.set_read_timeout(Some(IDLE_TIMEOUT));
    let mut since = None;
    while head.len() < MAX_HEAD {
        match stream.read(&mut byte) {
            Ok(1) => head.push(byte[0]),
            _ => return None,
        }
        let t0 = *since.get_or_insert_with(|| {
            let _ = stream.set_read_timeout(Some(IO_TIMEOUT));
            std::time::Instant::now()
        });
        if t0.elapsed() > IO_TIMEOUT {
            return None;
        }
        if head.ends_with(b"\r\n\r\n") {
            return String::from_utf8(head).ok();
        }
    }
    None
}

fn respond(
    stream: &mut TcpStream,
    status: &str,
    mime: &str,
    body: &[u8],
    extra: &str,
) -> std::io::Result<()> {
    let head = format!(
        "HTTP/1.1 {status}\r\nContent-Type: {mime}\r\nContent-Length: {}\r\n{SECURITY_HEADERS}{extra}Connection: close\r\n\r\n",
        body.len()
    );
    stream.write_all(head.as_bytes())?;
    stream.write_all(body)?;
    stream.flush()
}

/// Constant-time comparison of two tokens.
fn same_token(a: &str, b: &str) -> bool {
    a.len() == b.len() && a.bytes().zip(b.bytes()).fold(0u8, |d, (x, y)| d | (x ^ y)) == 0
}

/// Whether `host` (a `Host` header) names this machine's loopback at `port`.
fn loopback_host(host: &str, port: u16) -> bool {
    ["127.0.0.1", "localhost", "[::1]"]
        .iter()
        .any(|h| host == format!("{h}:{port}"))
}

fn serve(mut stream: TcpStream, shared: &Shared) {
    let _ = stream.set_nonblocking(false);
    let _ = stream.set_read_timeout(Some(IO_TIMEOUT));
    let _ = stream.set_write_timeout(Some(IO_TIMEOUT));
    let _ = stream.set_nodelay(true);
    shared.connections.fetch_add(1, Ordering::Relaxed);
    let malformed = || {
        shared.malformed.fetch_add(1, Ordering::Relaxed);
    };
    let Some(req) = read_head(&mut stream).as_deref().and_then(parse_head) else {
        malformed();
        let _ = respond(
            &mut stream,
            "400 Bad Request",
            "text/plain",
            b"bad request\n",
            "",
        );
        return;
    };
    let host = req.header("host").unwrap_or("");
    if !shared.need_token && !loopback_host(host, shared.port) {
        malformed();
        let _ = respond(
            &mut stream,
            "403 Forbidden",
            "text/plain",
            b"wrong host\n",
            "",
        );
        return;
    }
    let mut set_cookie = String::new();
    let token_ok = req
        .query_param("token")
        .or_else(|| req.cookie("ocellus_token"))
        .is_some_and(|t| same_token(t, &shared.token));
    if req
        .query_param("token")
        .is_some_and(|t| same_token(t, &shared.token))
    {
        // The page keeps the token for its later requests (and its changes: POST).
        set_cookie = format!(
            "Set-Cookie: ocellus_token={}; HttpOnly; SameSite=Strict; Path=/\r\n",
            shared.token
        );
    }
    if shared.need_token && !token_ok {
        malformed();
        let _ = respond(
            &mut stream,
            "401 Unauthorized",
            "text/plain",
            b"this UI needs the token printed on the run's console: open the URL it printed\n",
            "",
        );
        return;
    }
    if req.method == "POST" && req.path == "/masks" {
        post_masks(stream, &req, host, token_ok, shared);
        return;
    }
    if req.method == "POST" && req.path == "/record" {
        post_record(stream, &req, host, token_ok, shared);
        return;
    }
    if req.method != "GET" {
        malformed();
        let _ = respond(
            &mut stream,
            "405 Method Not Allowed",
            "text/plain",
            b"GET only\n",
            "Allow: GET\r\n",
        );
        return;
    }
    if req.path == "/ws" {
        websocket(stream, &req, host, shared);
        return;
    }
    match ASSETS.iter().find(|a| a.path == req.path) {
        Some(a) => {
            let _ = respond(&mut stream, "200 OK", a.mime, a.body, &set_cookie);
        }
        None => {
            let _ = respond(
                &mut stream,
                "404 Not Found",
                "text/plain",
                b"not found\n",
                "",
            );
        }
    }
}

/// Largest request body (a mask edit), bytes.
const MAX_BODY: usize = 16 * 1024;

/// A mask edit from the page: one camera's rectangles, all of them.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct MaskEdit {
    camera: String,
    rects: Vec<[u32; 4]>,
}

/// A JSON answer to a POST.
fn answer(stream: &mut TcpStream, status: &str, body: serde_json::Value) {
    let _ = respond(
        stream,
        status,
        "application/json",
        body.to_string().as_bytes(),
        "",
    );
}

/// A POST refused: `{"error": why}`, counted as malformed.
fn refuse(stream: &mut TcpStream, shared: &Shared, status: &str, why: String) {
    shared.malformed.fetch_add(1, Ordering::Relaxed);
    answer(stream, status, serde_json::json!({ "error": why }));
}

/// The body of a POST that changes something, once it is known to come from this UI's
/// page with the run's token (the page's cookie from the URL printed on the console)
/// and its own `Origin`; `None` when refused (the refusal has been sent).
fn change_body(
    stream: &mut TcpStream,
    req: &Request,
    host: &str,
    token_ok: bool,
    shared: &Shared,
) -> Option<Vec<u8>> {
    // The body first (bounded): a refusal sent over an unread body would reach the page
    // as a reset connection, not as the refusal.
    let Some(len) = req
        .header("content-length")
        .and_then(|v| v.trim().parse::<usize>().ok())
    else {
        refuse(
            stream,
            shared,
            "411 Length Required",
            "no Content-Length".into(),
        );
        return None;
    };
    if len > MAX_BODY {
        refuse(
            stream,
            shared,
            "413 Content Too Large",
            format!("{len} bytes; at most {MAX_BODY}"),
        );
        return None;
    }
    let mut body = vec![0u8; len];
    if stream.read_exact(&mut body).is_err() {
        refuse(
            stream,
            shared,
            "400 Bad Request",
            "the body was cut short".into(),
        );
        return None;
    }
    if !token_ok {
        refuse(
            stream,
            shared,
            "401 Unauthorized",
            "changes need the run's token: open the URL with ?token= printed on the run's console"
                .into(),
        );
        return None;
    }
    if req.header("origin") != Some(format!("http://{host}").as_str()) {
        refuse(
            stream,
            shared,
            "403 Forbidden",
            "not from this UI's page".into(),
        );
        return None;
    }
    Some(body)
}

/// A start or stop of a take from the page.
#[derive(serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct RecordRequest {
    action: String,
}

/// `POST /record` (`{"action": "start" | "stop"}`): starts the run's next take or stops
/// the one that records ([`crate::recorder::takes`]); answers with the take, or its
/// report. Needs the token and the page's `Origin`, as every change does.
fn post_record(mut stream: TcpStream, req: &Request, host: &str, token_ok: bool, shared: &Shared) {
    let Some(body) = change_body(&mut stream, req, host, token_ok, shared) else {
        return;
    };
    let r: RecordRequest = match serde_json::from_slice(&body) {
        Ok(r) => r,
        Err(e) => {
            return refuse(
                &mut stream,
                shared,
                "400 Bad Request",
                format!("the body: {e}"),
            );
        }
    };
    let Some(takes) = shared.takes.as_ref() else {
        return refuse(
            &mut stream,
            shared,
            "409 Conflict",
            "this run records no takes: start it with --takes DIR".into(),
        );
    };
    match r.action.as_str() {
        "start" => match takes.start() {
            Ok((name, dir)) => answer(
                &mut stream,
                "200 OK",
                serde_json::json!({"recording": name, "dir": dir.display().to_string()}),
            ),
            Err(e) => refuse(&mut stream, shared, "409 Conflict", e.to_string()),
        },
        "stop" => match takes.stop() {
            Ok(report) => {
                eprintln!(
                    "ocellus: {} written to {}: {} frame sets, {} dropped{}",
                    report.name,
                    report.recording.dir.display(),
                    report.recording.records,
                    report.recording.dropped,
                    report
                        .recording
                        .error
                        .as_deref()
                        .map(|e| format!(" (incomplete: {e})"))
                        .unwrap_or_default()
                );
                answer(
                    &mut stream,
                    "200 OK",
                    serde_json::json!({"written": report}),
                );
            }
            Err(e) => refuse(&mut stream, shared, "409 Conflict", e.to_string()),
        },
        other => refuse(
            &mut stream,
            shared,
            "400 Bad Request",
            format!("action: {other:?}; \"start\" or \"stop\""),
        ),
    }
}

/// `POST /masks`: sets one camera's masks in the rig file and in the camera's pane.
/// Needs the run's token (the page's cookie from the URL printed on the console) and the
/// page's own `Origin`.
fn post_masks(mut stream: TcpStream, req: &Request, host: &str, token_ok: bool, shared: &Shared) {
    let refuse = |stream: &mut TcpStream, status: &str, why: String| {
        refuse(stream, shared, status, why);
    };
    let Some(body) = change_body(&mut stream, req, host, token_ok, shared) else {
        return;
    };
    if let Some(take) = shared.takes.as_ref().and_then(|t| t.recording()) {
        return refuse(
            &mut stream,
            "409 Conflict",
            format!("{take} is recording with the masks it started with: stop it to change masks"),
        );
    }
    let edit: MaskEdit = match serde_json::from_slice(&body) {
        Ok(e) => e,
        Err(e) => return refuse(&mut stream, "400 Bad Request", format!("the body: {e}")),
    };
    let Some(index) = shared
        .camera_sizes
        .iter()
        .position(|(n, _)| *n == edit.camera)
    else {
        return refuse(
            &mut stream,
            "400 Bad Request",
            format!("camera: no camera {:?} in the rig", edit.camera),
        );
    };
    let (w, h) = shared.camera_sizes[index].1;
    if edit.rects.len() > ocellus_capture::detect::MAX_MASK_RECTS {
        return refuse(
            &mut stream,
            "400 Bad Request",
            format!(
                "rects: {} rectangles; at most {}",
                edit.rects.len(),
                ocellus_capture::detect::MAX_MASK_RECTS
            ),
        );
    }
    if let Some((i, r)) = edit
        .rects
        .iter()
        .enumerate()
        .find(|(_, r)| !(r[0] < r[2] && r[1] < r[3] && r[2] <= w && r[3] <= h))
    {
        return refuse(
            &mut stream,
            "400 Bad Request",
            format!(
                "rects[{i}]: {r:?} is empty or outside the {w}×{h} frame of {}",
                edit.camera
            ),
        );
    }
    let Some(path) = shared.rig_path.as_deref() else {
        return refuse(
            &mut stream,
            "409 Conflict",
            "this run has no rig file to save into".into(),
        );
    };
    // One edit at a time: two pages saving at once must not interleave.
    let Ok(_one) = shared.saving.lock() else {
        return refuse(&mut stream, "500 Internal Server Error", "poisoned".into());
    };
    if let Err(e) = crate::rig::edit::save_camera_masks(path, &edit.camera, &edit.rects) {
        return refuse(
            &mut stream,
            "409 Conflict",
            format!("{}: {e}", path.display()),
        );
    }
    let rects: Vec<ocellus_capture::detect::Rect> = edit
        .rects
        .iter()
        .map(|r| ocellus_capture::detect::Rect {
            x0: r[0],
            y0: r[1],
            x1: r[2],
            y1: r[3],
        })
        .collect();
    if let Ok(mut edits) = shared.mask_edits.lock()
        && let Some(slot) = edits.get_mut(index)
    {
        *slot = Some(rects.clone());
    }
    // Fusion takes them before its next frame set, unless the run records (its session
    // keeps the masks it started with).
    let fusion = match &shared.mask_updates {
        Some(u)
            if u.push(crate::fusion::pipeline::CameraMask {
                camera: edit.camera.clone(),
                rects,
            }) =>
        {
            "now"
        }
        Some(_) => {
            "from the next start of the run (this run records its session, which keeps the masks it started with)"
        }
        None => "from the next start of the run",
    };
    tracing::info!(camera = %edit.camera, rects = edit.rects.len(), rig = %path.display(), "masks saved from the web UI");
    answer(
        &mut stream,
        "200 OK",
        serde_json::json!({
            "saved": path.display().to_string(),
            "camera": edit.camera,
            "rects": edit.rects,
            "fusion": fusion,
        }),
    );
}

fn websocket(mut stream: TcpStream, req: &Request, host: &str, shared: &Shared) {
    let upgrade = req
        .header("upgrade")
        .is_some_and(|u| u.eq_ignore_ascii_case("websocket"));
    let key = req.header("sec-websocket-key");
    let version = req.header("sec-websocket-version");
    // A page of another site must not read the tracks through the user's browser.
    let origin_ok = req
        .header("origin")
        .is_none_or(|o| o == format!("http://{host}"));
    let (true, Some(key), Some("13"), true) = (upgrade, key, version, origin_ok) else {
        shared.malformed.fetch_add(1, Ordering::Relaxed);
        let _ = respond(
            &mut stream,
            "400 Bad Request",
            "text/plain",
            b"not a WebSocket request from this page\n",
            "",
        );
        return;
    };
    let accept = tungstenite::handshake::derive_accept_key(key.as_bytes());
    let head = format!(
        "HTTP/1.1 101 Switching Protocols\r\nUpgrade: websocket\r\nConnection: Upgrade\r\nSec-WebSocket-Accept: {accept}\r\n\r\n"
    );
    if stream.write_all(head.as_bytes()).is_err() {
        return;
    }
    let _ = stream.set_write_timeout(Some(WS_WRITE_TIMEOUT));
    let mut ws =
        tungstenite::WebSocket::from_raw_socket(stream, tungstenite::protocol::Role::Server, None);
    let (tx, rx): (Sender<Arc<str>>, Receiver<Arc<str>>) = bounded(QUEUE);
    let (cams, cams_rx) = bounded::<CameraUpdate>(CAMERA_QUEUE);
    // Registered before the hello goes out, so a page that has the hello is sure to get
    // every update after it (they queue behind the hello).
    match shared.clients.lock() {
        Ok(mut c) => c.push(Client { tx, cams }),
        Err(_) => return,
    }
    if ws
        .send(tungstenite::Message::text(shared.hello.to_string()))
        .is_err()
    {
        return;
    }
    // The live calibration's newest state, sent on connecting and whenever it changes.
    let mut seen = 0;
    let mut calibration = |ws: &mut tungstenite::WebSocket<TcpStream>| {
        let Some(feed) = shared.calibration.as_deref() else {
            return Ok(());
        };
        match CalibrationFeed::newer_than(feed, &mut seen) {
            Some(text) => {
                ws.send(tungstenite::Message::text(text.to_string()))?;
                feed.delivered.fetch_max(seen, Ordering::AcqRel);
                Ok(())
            }
            None => Ok(()),
        }
    };
    // The takes' state: when a take starts or ends, and twice a second while one records.
    let mut takes_seen = None;
    let mut takes_sent = std::time::Instant::now();
    let mut takes = |ws: &mut tungstenite::WebSocket<TcpStream>| {
        let Some(t) = shared.takes.as_ref() else {
            return Ok(());
        };
        let v = t.version();
        let due = t.is_recording() && takes_sent.elapsed() >= Duration::from_millis(500);
        if takes_seen == Some(v) && !due {
            return Ok(());
        }
        takes_seen = Some(v);
        takes_sent = std::time::Instant::now();
        ws.send(tungstenite::Message::text(t.status_json()))
    };
    if calibration(&mut ws).and_then(|()| takes(&mut ws)).is_err() {
        return;
    }
    // With a calibration to follow, a quiet socket looks for its news 10 times a second.
    let idle = if shared.calibration.is_some() {
        Duration::from_millis(100)
    } else {
        Duration::from_millis(250)
    };
    while !shared.stop.load(Ordering::Relaxed) {
        let sent = crossbeam::channel::select! {
            recv(rx) -> text => match text {
                Ok(text) => ws.send(tungstenite::Message::text(text.to_string())),
                // The sink let go of this page (the run ends).
                Err(_) => break,
            },
            recv(cams_rx) -> update => match update {
                Ok(u) => ws
                    .send(tungstenite::Message::text(u.text.to_string()))
                    .and_then(|()| ws.send(tungstenite::Message::binary(u.thumb.to_vec()))),
                Err(_) => break,
            },
            default(idle) => Ok(()),
        };
        let sent = sent
            .and_then(|()| calibration(&mut ws))
            .and_then(|()| takes(&mut ws));
        if sent.is_err() {
            shared.send_errors.fetch_add(1, Ordering::Relaxed);
            shared.dropped_clients.fetch_add(1, Ordering::Relaxed);
            break;
        }
    }
    let _ = ws.close(None);
    let _ = ws.flush();
}

/// `s` as the inside of a JSON string, without allocating.
fn push_json_str(out: &mut String, s: &str) {
    use std::fmt::Write as _;
    for c in s.chars() {
        match c {
            '"' => out.push_str("\\\""),
            '\\' => out.push_str("\\\\"),
            c if u32::from(c) < 0x20 => {
                let _ = write!(out, "\\u{:04x}", u32::from(c));
            }
            c => out.push(c),
        }
    }
}

fn push_f(out: &mut String, v: f64) {
    use std::fmt::Write as _;
    if v.is_finite() {
        let _ = write!(out, "{v:.5}");
    } else {
        out.push_str("null");
    }
}

/// The first message a page gets: the rig, its cameras (centre and the four corners of
/// a frustum `FRUSTUM_DEPTH_M` deep, from the pinhole model), bodies and volume.
fn hello_json(rig: &RigInfo) -> String {
    let cameras: Vec<serde_json::Value> = rig
        .cameras
        .iter()
        .map(|c| {
            let (w, h) = c.size();
            let k = c.intrinsics();
            let r_inv = c.pose().rotation().inverse();
            let centre = c.pose().centre_world();
            let corner = |u: f64, v: f64| {
                let ray = nalgebra::Vector3::new((u - k.cx()) / k.fx(), (v - k.cy()) / k.fy(), 1.0);
                let p = centre + r_inv * (ray * FRUSTUM_DEPTH_M);
                [p.x, p.y, p.z]
            };
            let (wf, hf) = (f64::from(w), f64::from(h));
            serde_json::json!({
                "name": c.name(),
                "size": [w, h],
                "centre": [centre.x, centre.y, centre.z],
                "corners": [corner(0.0, 0.0), corner(wf, 0.0), corner(wf, hf), corner(0.0, hf)],
            })
        })
        .collect();
    let bodies: Vec<serde_json::Value> = rig
        .bodies
        .iter()
        .map(|b| serde_json::json!({"id": b.id, "name": b.name, "markers": b.markers_m}))
        .collect();
    let volume = rig
        .volume
        .map(|v| serde_json::json!({"min": v.min_m, "max": v.max_m}));
    serde_json::json!({
        "type": "hello",
        "rig": rig.name,
        "rate_hz": rig.rate_hz,
        "cameras": cameras,
        "bodies": bodies,
        "volume": volume,
        "calibration": rig.calibration.is_some(),
        "takes": rig.takes.as_ref().map(|t| t.dir().display().to_string()),
    })
    .to_string()
}

/// One update: the points `[id, x, y, z, body_id (-1: none), flags, error_px,
/// camera_mask]`, the bodies `[id, x, y, z, qw,
/// qx, qy, qz]` and the health figures. Written into `out` (cleared), no allocation once
/// it has grown.
fn tracks_json(
    out: &mut String,
    msg: &TracksMessage,
    health: &Health,
    board: Option<&crate::outputs::OutputBoard>,
) {
    use std::fmt::Write as _;
    out.clear();
    let _ = write!(
        out,
        "{{\"type\":\"tracks\",\"frame\":{},\"exposure_ns\":{},\"cameras_present\":{},\"points\":[",
        msg.frame_index, msg.stamps.exposure_ns, msg.cameras_present
    );
    let n = (msg.n_points as usize).min(msg.points.len());
    for (i, p) in msg.points[..n].iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        let _ = write!(out, "[{},", p.id);
        for v in p.position {
            push_f(out, v);
            out.push(',');
        }
        let body = if p.body_id == u32::MAX {
            -1
        } else {
            i64::from(p.body_id)
        };
        let _ = write!(out, "{body},{},", p.flags);
        push_f(out, p.error_px);
        let _ = write!(out, ",{}]", p.camera_mask);
    }
    out.push_str("],\"bodies\":[");
    let n = (msg.n_bodies as usize).min(msg.bodies.len());
    for (i, b) in msg.bodies[..n].iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        let _ = write!(out, "[{}", b.id);
        for v in b.position.iter().chain(&b.quaternion) {
            out.push(',');
            push_f(out, *v);
        }
        out.push(']');
    }
    let _ = write!(
        out,
        "],\"health\":{{\"fused_hz\":{:.2},\"sets\":{},\"missed\":{},\"complete\":{},\"partial\":{}",
        health.rate_hz(),
        health.sets,
        health.missed,
        health.complete,
        health.partial,
    );
    // Every output's send latency (tracks published → its send returned), about a
    // second old.
    out.push_str(",\"outputs\":[");
    if let Some(b) = board {
        b.read(|entries| {
            for (i, o) in entries.iter().enumerate() {
                if i > 0 {
                    out.push(',');
                }
                let _ = write!(
                    out,
                    "{{\"name\":\"",
                );
                push_json_str(out, &o.name);
                let _ = write!(
                    out,
                    "\",\"kind\":\"{}\",\"p50\":{},\"p99\":{},\"max\":{},\"count\":{},\"clients\":{},\"send_errors\":{},\"missed\":{}}}",
                    o.kind,
                    o.p50_us,
                    o.p99_us,
                    o.max_us,
                    o.count,
                    o.clients,
                    o.send_errors,
                    o.missed
                );
            }
        });
    }
    out.push(']');
    // The two headline figures, then every stage with its histogram.
    for key in ["exposure_to_tracks", "received_to_tracks"] {
        if let Some(st) = health.stages.iter().find(|st| st.key == key) {
            let _ = write!(
                out,
                ",\"{key}_us\":{{\"p50\":{},\"p99\":{}}}",
                st.quantile(0.5),
                st.quantile(0.99)
            );
        }
    }
    out.push_str(",\"stages\":[");
    for (i, st) in health.stages.iter().enumerate() {
        if i > 0 {
            out.push(',');
        }
        let _ = write!(
            out,
            "{{\"name\":\"{}\",\"key\":\"{}\",\"count\":{},\"p50\":{},\"p99\":{},\"p999\":{},\"max\":{},\"bins\":[",
            st.name,
            st.key,
            st.histogram.len(),
            st.quantile(0.5),
            st.quantile(0.99),
            st.quantile(0.999),
            st.histogram.max(),
        );
        for (k, b) in st.bins.iter().enumerate() {
            if k > 0 {
                out.push(',');
            }
            let _ = write!(out, "{b}");
        }
        out.push_str("]}");
    }
    out.push_str("]}}");
}

mod cameras;
#[cfg(test)]
mod tests;

//! The capture process, `ocellus capture --rig RIG.toml --camera NAME`: one camera's
//! source, published frame by frame to its iceoryx2 frame service.
//!
//! * The source writes each frame straight into the publisher's loaned shared-memory
//!   buffer (zero copy from renderer or driver to the subscribers); the publisher's memory
//!   is allocated once with the exact frame size ([`FramePublisher`]); nothing on the loop
//!   allocates.
//! * The frame service overflows safely: a slow subscriber loses its oldest frame, the
//!   camera never waits for it.
//! * Frames the source skipped (late synthetic frames, frames a driver dropped) show as gaps
//!   in its sequence numbers; they are counted, with the exposure→publish latency in an
//!   HdrHistogram, and reported at exit (per frame only at DEBUG).
//! * SIGINT and SIGTERM end the loop after the current frame (iceoryx2's signal handler,
//!   polled with `Node::wait(0)`); dropping the ports and the node removes every file the
//!   process made. A process killed with SIGKILL leaves its resources behind; the next
//!   start removes them ([`create_node`] cleans up dead nodes). One file stays by
//!   iceoryx2 0.10's design: the per-domain node counter
//!   `/dev/shm/<prefix><hash>_node.0_10_0.global_mgmt` (a few bytes, shared by every node
//!   of that prefix, never owned by one; removing it is only safe when no process of the
//!   domain runs, which a capture process cannot know). The tests check that nothing else
//!   is left.
//! * Each loan arrives zeroed (iceoryx2's `loan_slice` default-initialises), a memset of
//!   the frame per frame before the source overwrites it; the uninitialised loan would
//!   need `unsafe` to hand to the renderer as `&mut [u8]`.
//! * A source error (a camera that vanished) ends the process with that error; a source
//!   that ends (a replay at its end) ends it normally.
//! * `--record PATH` also writes every frame to a recording (`docs/RECORDING.md`) through a
//!   [`FrameRecorder`]: the pixels are copied from the loan into a buffer of a fixed pool
//!   before it is sent, the header added after, and a background thread writes them. The
//!   camera loop never waits for the disk: when the pool is full the frame is dropped from
//!   the recording and counted (reported at exit; in the file it is a missing publisher
//!   sequence number). Cost per frame on the camera loop: one copy of the frame.

use std::path::PathBuf;

use hdrhistogram::Histogram;
use iceoryx2::config::Config;
use iceoryx2::prelude::ipc;
use ocellus_capture::frame_recorder::{DEFAULT_POOL_FRAMES, FrameRecorder, FrameRecorderReport};
use ocellus_capture::recording::RecordingError;
use ocellus_capture::replay::{ReplayOptions, ReplaySource, ReplaySpeed, ReplayStamps};
use ocellus_capture::source::{FrameSource, SourceError};
use ocellus_capture::synthetic::{SynthError, SyntheticRenderer};
use ocellus_capture::synthetic_source::SyntheticSource;
use ocellus_capture::transport::{FramePublisher, FrameStamps, TransportError, create_node};

use crate::rig::realtime::Role;
use crate::rig::{
    ReplaySpeedSetting, ReplayStampsSetting, Rig, RigCamera, RigError, SourceSettings,
};

/// What to capture.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CaptureOptions {
    /// The rig file.
    pub rig: PathBuf,
    /// The camera (a name in the rig file).
    pub camera: String,
    /// Also write every frame to this recording.
    pub record: Option<PathBuf>,
    /// Frames the recording may hold back while the disk is behind (the recorder's pool,
    /// allocated once); more are dropped from the recording and counted.
    pub record_pool_frames: usize,
    /// iceoryx2 `global.prefix`, overriding the rig's `transport.prefix`.
    pub iox_prefix: Option<String>,
    /// Stop after this many frames (default: run until a signal or the source ends).
    pub max_frames: Option<u64>,
}

/// Why the capture loop ended (when it ended without an error).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CaptureEnd {
    /// SIGINT or SIGTERM.
    Signal,
    /// The source has no more frames (a replay at its end).
    SourceEnded,
    /// `max_frames` were published.
    MaxFrames,
}

/// What a capture process did.
#[derive(Debug, Clone)]
pub struct CaptureReport {
    /// Frames published.
    pub frames: u64,
    /// Frames the source skipped (gaps in its sequence: late synthetic frames, frames a
    /// driver dropped).
    pub skipped: u64,
    /// Exposure→publish latency of the published frames, ns.
    pub latency_ns: Histogram<u64>,
    /// Why it ended.
    pub end: CaptureEnd,
    /// With `--record`: frames written, and dropped because the disk fell behind.
    pub recording: Option<FrameRecorderReport>,
    /// With `--record`: time the camera loop spent handing each frame to the recorder
    /// (copy into the pool, hand-off), ns.
    pub record_call_ns: Option<Histogram<u64>>,
    /// What became of the rig's `[realtime]` capture settings (and `lock_memory`) in this
    /// process.
    pub realtime: Vec<crate::realtime::Outcome>,
    /// What the source itself counted ([`FrameSource::summary`]: a GenICam camera's
    /// incomplete frames, lost packets, clock mapping).
    pub source: Option<String>,
}

/// Errors of the capture process; each names the camera.
#[derive(Debug, thiserror::Error)]
pub enum CaptureError {
    /// The rig file is invalid or lacks the camera.
    #[error(transparent)]
    Rig(Box<RigError>),
    /// The source could not be opened.
    #[error("camera {camera:?}: cannot open its {kind} source: {reason}")]
    OpenSource {
        /// Camera name.
        camera: String,
        /// Source kind (`synthetic`, `replay`, `v4l2`).
        kind: &'static str,
        /// Why.
        reason: String,
    },
    /// The source failed while running (the camera vanished).
    #[error("camera {camera:?}: source failed after {frames} frames: {source}")]
    Source {
        /// Camera name.
        camera: String,
        /// Frames published before the failure.
        frames: u64,
        /// The source's error.
        source: SourceError,
    },
    /// The iceoryx2 transport failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The recording could not be written.
    #[error(transparent)]
    Recording(#[from] RecordingError),
}

impl From<RigError> for CaptureError {
    fn from(e: RigError) -> Self {
        CaptureError::Rig(Box::new(e))
    }
}

/// Highest latency the report's histogram tracks, ns (10 s; later frames saturate).
const LATENCY_MAX_NS: u64 = 10_000_000_000;

/// Opens every camera source that can be opened without taking it from its capture
/// process (a replay's recording: the file is opened, its header read, and closed), so a
/// rig naming a missing or foreign recording is refused before anything starts instead
/// of restarting that camera once a second.
pub fn preflight(rig: &Rig, cameras: &[String], config: &Config) -> Result<(), CaptureError> {
    for name in cameras {
        let camera = rig.camera(name)?;
        // A GenICam camera in a build without Aravis: refused now, not restarted forever.
        let unsupported = matches!(camera.settings.source, SourceSettings::Genicam(_))
            && !cfg!(feature = "genicam");
        if unsupported || matches!(camera.settings.source, SourceSettings::Replay(_)) {
            drop(open_source(rig, &camera, config)?);
        }
    }
    Ok(())
}

/// Opens the frame source of `camera` as the rig describes it.
pub fn open_source(
    rig: &Rig,
    camera: &RigCamera<'_>,
    config: &Config,
) -> Result<Box<dyn FrameSource>, CaptureError> {
    let name = camera.model.name().to_owned();
    match &camera.settings.source {
        SourceSettings::Synthetic(s) => {
            let synth_err = |e: SynthError| CaptureError::OpenSource {
                camera: name.clone(),
                kind: "synthetic",
                reason: e.to_string(),
            };
            let render = camera.render_settings().unwrap_or_default();
            let renderer =
                SyntheticRenderer::new(camera.model.clone(), render).map_err(synth_err)?;
            let scene: Box<dyn ocellus_capture::synthetic::SceneProvider + Send> =
                match rig.file().scene.provider().map_err(synth_err)? {
                    Some(scene) => scene,
                    None if matches!(rig.file().scene, crate::rig::SceneSettings::Sim) => Box::new(
                        crate::sim::scene::SimScene::connect(config, rig.name()).map_err(|e| {
                            CaptureError::OpenSource {
                                camera: name.clone(),
                                kind: "synthetic",
                                reason: e.to_string(),
                            }
                        })?,
                    ),
                    None => Box::new(crate::sim::mocap::DemoScene::new(0)),
                };
            let source = SyntheticSource::new(
                renderer,
                scene,
                rig.schedule(camera),
                u64::from(s.readout_latency_us) * 1000,
            )
            .map_err(|e| CaptureError::OpenSource {
                camera: name.clone(),
                kind: "synthetic",
                reason: e.to_string(),
            })?;
            Ok(Box::new(source))
        }
        SourceSettings::Replay(r) => {
            let options = ReplayOptions {
                speed: match r.speed {
                    ReplaySpeedSetting::Recorded => ReplaySpeed::Recorded,
                    ReplaySpeedSetting::Max => ReplaySpeed::Max,
                },
                stamps: match r.stamps {
                    ReplayStampsSetting::Rebase => ReplayStamps::Rebase,
                    ReplayStampsSetting::Keep => ReplayStamps::Keep,
                },
            };
            let path = rig.resolve(&r.path);
            // A directory (a session's `frames/`): this camera's segments, chained.
            let opened = if path.is_dir() {
                ReplaySource::open_camera(&path, &name, options)
            } else {
                ReplaySource::open(&path, options)
            };
            let source = opened.map_err(|e| CaptureError::OpenSource {
                camera: name.clone(),
                kind: "replay",
                reason: e.to_string(),
            })?;
            Ok(Box::new(source))
        }
        #[cfg(feature = "v4l")]
        SourceSettings::V4l2(table) => {
            let open_err = |reason: String| CaptureError::OpenSource {
                camera: name.clone(),
                kind: "v4l2",
                reason,
            };
            let mut config: ocellus_capture::v4l2::V4l2Config = table
                .clone()
                .try_into()
                .map_err(|e: toml::de::Error| open_err(format!("cameras.source: {e}")))?;
            config.validate(&name).map_err(open_err)?;
            // Free-running cameras report their real stamps; the schedule only lets them
            // report their offset from the rig's common trigger.
            config.schedule = Some(rig.schedule(camera));
            let source = ocellus_capture::v4l2::V4l2Source::open(&name, config)
                .map_err(|e| open_err(e.to_string()))?;
            Ok(Box::new(source))
        }
        #[cfg(feature = "genicam")]
        SourceSettings::Genicam(g) => {
            let mut config = (**g).clone();
            // The rig's exposure for the camera unless the source table sets its own;
            // the trigger grid for the software trigger and the offsets.
            if config.exposure_us.is_none() {
                config.exposure_us = Some(camera.exposure_ns as f64 / 1000.0);
            }
            config.schedule = Some(rig.schedule(camera));
            let source =
                ocellus_capture::genicam::GenicamSource::open(&name, config).map_err(|e| {
                    CaptureError::OpenSource {
                        camera: name.clone(),
                        kind: "genicam",
                        reason: e.to_string(),
                    }
                })?;
            Ok(Box::new(source))
        }
        #[cfg(not(feature = "genicam"))]
        SourceSettings::Genicam(_) => Err(CaptureError::OpenSource {
            camera: name,
            kind: "genicam",
            reason: "this build has no GenICam support: rebuild with `--features genicam` \
                     (needs libaravis-dev and libusb-1.0-0-dev; docs/CAMERAS.md)"
                .to_owned(),
        }),
        #[cfg(not(feature = "v4l"))]
        SourceSettings::V4l2(_) => Err(CaptureError::OpenSource {
            camera: name,
            kind: "v4l2",
            reason: "this build has no V4L2 support: rebuild with `--features v4l` \
                     (needs libclang-dev)"
                .to_owned(),
        }),
    }
}

/// The iceoryx2 configuration of a rig: its `transport.prefix`, or `override_prefix`.
pub fn rig_config(rig: &Rig, override_prefix: Option<&str>) -> Result<Config, CaptureError> {
    Ok(rig.iceoryx_config(override_prefix)?)
}

/// Runs one capture process until a signal, the end of the source or `max_frames`.
pub fn run(opts: &CaptureOptions) -> Result<CaptureReport, CaptureError> {
    let rig = Rig::load(&opts.rig)?;
    let camera = rig.camera(&opts.camera)?;
    let config = rig_config(&rig, opts.iox_prefix.as_deref())?;
    let node = create_node::<ipc::Service>(&config)?;
    // Installs iceoryx2's SIGINT/SIGTERM handler before anything that takes long.
    let mut end = crate::signals::terminated(&node).then_some(CaptureEnd::Signal);
    let mut source = open_source(&rig, &camera, &config)?;
    let geometry = source.geometry();
    let camera_index = u32::try_from(camera.index).unwrap_or(u32::MAX);
    let mut publisher =
        FramePublisher::create(&node, rig.name(), &opts.camera, camera_index, geometry)?;
    let mut recorder = match &opts.record {
        Some(path) => Some(FrameRecorder::create(
            path,
            &opts.camera,
            geometry,
            opts.record_pool_frames,
        )?),
        None => None,
    };
    tracing::info!(
        camera = %opts.camera,
        rig = rig.name(),
        %geometry,
        record = ?opts.record,
        "capture started"
    );

    // 3 significant digits over 1 ns..10 s: allocated once, here.
    let mut latency_ns = Histogram::<u64>::new_with_bounds(1, LATENCY_MAX_NS, 3).map_err(|e| {
        CaptureError::OpenSource {
            camera: opts.camera.clone(),
            kind: "histogram",
            reason: e.to_string(),
        }
    })?;
    let mut record_call_ns = match &recorder {
        Some(_) => Some(
            Histogram::<u64>::new_with_bounds(1, LATENCY_MAX_NS, 3).map_err(|e| {
                CaptureError::OpenSource {
                    camera: opts.camera.clone(),
                    kind: "histogram",
                    reason: e.to_string(),
                }
            })?,
        ),
        None => None,
    };
    // The frame loop is this thread: the rig's `[realtime] capture` settings go on it now
    // that the source and the publisher exist (their memory is what `lock_memory` locks).
    let settings = &rig.file().realtime;
    let mut realtime: Vec<_> = crate::realtime::lock_memory(settings, Role::Capture)
        .into_iter()
        .collect();
    realtime.extend(crate::realtime::apply_thread(
        settings,
        Role::Capture,
        &opts.camera,
    ));
    crate::realtime::log(&realtime);
    let mut frames = 0u64;
    let mut skipped = 0u64;
    let mut last_sequence: Option<u64> = None;
    while end.is_none() {
        if opts.max_frames.is_some_and(|n| frames >= n) {
            end = Some(CaptureEnd::MaxFrames);
            break;
        }
        // SIGINT/SIGTERM/SIGHUP end the capture; SIGCONT and other interruptions do not.
        if crate::signals::terminated(&node) {
            end = Some(CaptureEnd::Signal);
            break;
        }
        let mut loan = publisher.loan()?;
        let info = match source.next_frame(loan.pixels_mut()) {
            Ok(Some(info)) => info,
            Ok(None) => {
                end = Some(CaptureEnd::SourceEnded);
                break;
            }
            Err(error) => {
                // What the source counted is in the log before the process ends.
                if let Some(s) = source.summary() {
                    tracing::info!(camera = %opts.camera, "{s}");
                }
                return Err(CaptureError::Source {
                    camera: opts.camera.clone(),
                    frames,
                    source: error,
                });
            }
        };
        let mut record_ns = 0u64;
        if let Some(rec) = recorder.as_mut() {
            let t = ocellus_clock::monotonic_ns();
            rec.stage(loan.pixels_mut());
            record_ns = ocellus_clock::monotonic_ns().saturating_sub(t);
        }
        let header = loan.send(FrameStamps {
            exposure_mid_ns: info.exposure_mid_ns,
            trigger_offset_ns: info.trigger_offset_ns,
        })?;
        if let Some(rec) = recorder.as_mut() {
            let t = ocellus_clock::monotonic_ns();
            rec.commit(&header);
            record_ns += ocellus_clock::monotonic_ns().saturating_sub(t);
        }
        if let Some(h) = record_call_ns.as_mut() {
            h.saturating_record(record_ns.max(1));
        }
        if let Some(last) = last_sequence {
            skipped += info.sequence.saturating_sub(last + 1);
        }
        last_sequence = Some(info.sequence);
        frames += 1;
        let latency = header.publish_ns.saturating_sub(header.exposure_mid_ns);
        latency_ns.saturating_record(latency.max(1));
        tracing::debug!(
            sequence = header.sequence,
            source_sequence = info.sequence,
            exposure_mid_ns = header.exposure_mid_ns,
            latency_us = latency / 1000,
            "frame published"
        );
    }
    let recording = recorder.take().map(FrameRecorder::finish).transpose()?;
    if let Some(r) = &recording {
        if let Some(e) = &r.error {
            tracing::error!(
                camera = %opts.camera,
                written = r.written,
                not_written = r.dropped(),
                "frame recording incomplete: {e}"
            );
        } else if r.dropped() > 0 {
            tracing::warn!(
                camera = %opts.camera,
                written = r.written,
                dropped = r.dropped(),
                "frame recording: frames dropped because the disk fell behind"
            );
        }
    }
    let end = end.unwrap_or(CaptureEnd::Signal);
    // Leave the domain; if this was its last process (the launcher was killed and could
    // not clean up), also remove the domain's node counter, which no node owns.
    drop(publisher);
    let source_summary = source.summary();
    // The source may hold a node of its own (a synthetic camera rendering the sim world
    // subscribes to it): gone too, or the domain never looks idle to anyone.
    drop(source);
    // A launcher killed by SIGKILL left its node and ports: free them first.
    let _ = node.try_cleanup_dead_nodes();
    drop(node);
    let prefix = config.global.prefix.to_string();
    if crate::signals::orphaned() {
        // Every capture process of the dead launcher exits at once and each tries the
        // dead node's cleanup; one that finds it held by another skips it, and a cleanup
        // can be cut short. Until the domain is idle (or the grace is over), try again
        // from a short-lived node of our own: the last one out leaves nothing behind.
        let deadline = std::time::Instant::now() + crate::supervisor::ORPHAN_IDLE_GRACE;
        while !crate::supervisor::remove_idle_global_mgmt_now(&prefix)
            && std::time::Instant::now() < deadline
        {
            if let Ok(n) = create_node::<ipc::Service>(&config) {
                let _ = n.try_cleanup_dead_nodes();
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
    } else {
        crate::supervisor::remove_idle_global_mgmt(&prefix);
    }
    tracing::info!(
        camera = %opts.camera,
        frames,
        skipped,
        latency_p50_us = latency_ns.value_at_quantile(0.5) / 1000,
        latency_p99_us = latency_ns.value_at_quantile(0.99) / 1000,
        latency_max_us = latency_ns.max() / 1000,
        ?end,
        "capture ended"
    );
    Ok(CaptureReport {
        frames,
        skipped,
        latency_ns,
        end,
        recording,
        record_call_ns,
        realtime,
        source: source_summary,
    })
}

/// Default of [`CaptureOptions::record_pool_frames`].
pub const RECORD_POOL_FRAMES: usize = DEFAULT_POOL_FRAMES;

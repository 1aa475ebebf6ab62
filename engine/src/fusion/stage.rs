//! The live fusion stage: a WaitSet over every camera's frame events, frame-set assembly
//! by exposure stamp, the [`FusionPipeline`], and the `tracks` publication with its
//! paired event, plus the per-stage latency histograms and a once-a-second status.
//!
//! Generic over the iceoryx2 service flavour `S`: production runs
//! `run::<ipc::Service>` against capture processes; tests run `run::<local::Service>`
//! against frame publishers on another thread of the same process (no shared memory).

use std::time::Duration;

use iceoryx2::config::Config;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use iceoryx2::service::Service;
use iceoryx2::waitset::WaitSetRunResult;
use ocellus_capture::ipc::{IpcError, open_or_create_patiently};
use ocellus_capture::transport::{Frame, FrameSubscriber, TransportError, create_node};
use ocellus_clock::monotonic_ns;

use crate::fusion::assembly::{
    AssemblyConfig, AssemblyError, AssemblyStats, FrameSet, FrameSetAssembler,
};
use crate::fusion::pipeline::{FusionError, FusionPipeline, PipelineConfig};
use crate::metrics::{Interval, LatencyMetrics, Percentiles};
use crate::realtime::Outcome;
use crate::rig::realtime::{RealtimeSettings, Role};
use crate::wire::TracksMessage;

/// Name of a rig's tracks service (pub-sub of [`TracksMessage`] plus an event service of
/// the same name).
pub fn tracks_service_name(rig: &str) -> String {
    format!("ocellus/{rig}/tracks")
}

/// Subscribers a tracks service admits (viewers, recorders, servo, Python clients).
pub const TRACKS_MAX_SUBSCRIBERS: usize = 24;

/// Errors of the live stage.
#[derive(Debug, thiserror::Error)]
pub enum StageError {
    /// Frame transport failed.
    #[error(transparent)]
    Transport(#[from] TransportError),
    /// The tracks service or the WaitSet failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// Settings out of range.
    #[error(transparent)]
    Assembly(#[from] AssemblyError),
    /// The pipeline refused a frame set.
    #[error(transparent)]
    Fusion(#[from] FusionError),
    /// A frame's header does not describe a valid image.
    #[error("camera {camera}: {source}")]
    Frame {
        /// Camera index.
        camera: usize,
        /// Why.
        source: ocellus_capture::image::ImageError,
    },
    /// Histogram set-up failed.
    #[error("latency histograms")]
    Metrics(#[source] hdrhistogram::CreationError),
    /// The detection workers could not be started.
    #[error("fusion: cannot start the detection workers: {0}")]
    Workers(String),
}

/// Settings of one run of the stage.
#[derive(Debug, Clone)]
pub struct StageConfig {
    /// The rig name (service names).
    pub rig: String,
    /// Camera names in `cam_N` order.
    pub cameras: Vec<String>,
    /// Trigger period, ns.
    pub period_ns: u64,
    /// Frame-set tolerance, ns.
    pub tolerance_ns: u64,
    /// Frame-set deadline after its first frame, ns.
    pub deadline_ns: u64,
    /// Fewest cameras a set needs.
    pub min_cameras: usize,
    /// Pipeline settings.
    pub pipeline: PipelineConfig,
    /// Frame sets processed before the statistics start (warm-up), counted as usual.
    pub warmup_sets: u64,
    /// The rig's `[realtime]`: the stage applies its `fusion` settings to its own thread
    /// and its detection workers (and `lock_memory` to the process).
    pub realtime: RealtimeSettings,
    /// Mask changes while the stage runs (the web UI's editor), taken before each set.
    pub mask_updates: crate::fusion::pipeline::MaskUpdates,
}

impl StageConfig {
    /// The stage settings a rig file asks for: frame-set tolerance from `[fusion]
    /// max_skew_us` (default half a trigger period), a deadline of 0.8 periods after a
    /// set's first frame, `[fusion] min_cameras`, the matcher's gates from `[fusion]
    /// max_error_px / epipolar_gate_px` or the calibration's recorded residual
    /// ([`ocellus_triangulate::correspondence::gates`]), the rig's detector and its
    /// `[[rigid_bodies]]` (IDs 1, 2, … in file order).
    pub fn for_rig(rig: &crate::rig::Rig, warmup_sets: u64) -> StageConfig {
        let file = rig.file();
        let period_ns = rig.period_ns();
        let correspondence = ocellus_triangulate::correspondence::CorrespondenceOptions::default()
            .with_gates(ocellus_triangulate::correspondence::gates(
                file.fusion.max_error_px,
                file.fusion.epipolar_gate_px,
                ocellus_triangulate::calibrate::report::recorded_residual_px(
                    &rig.calibration().metadata,
                ),
            ));
        let correspondence = ocellus_triangulate::correspondence::CorrespondenceOptions {
            volume: file.fusion.volume.map(|v| v.tracking_volume()),
            ..correspondence
        };
        StageConfig {
            rig: rig.name().to_owned(),
            cameras: rig.camera_names().map(str::to_owned).collect(),
            period_ns,
            tolerance_ns: file
                .fusion
                .max_skew_us
                .map_or(period_ns / 2, |us| u64::from(us) * 1000),
            deadline_ns: period_ns * 8 / 10,
            min_cameras: file.fusion.min_cameras,
            pipeline: PipelineConfig {
                detector: file.detection.detector_config(),
                rigid_bodies: rig
                    .rigid_bodies()
                    .map(|(id, b)| crate::tracker::RigidBodyConfig {
                        id,
                        name: b.name.clone(),
                        markers: b.markers_m.clone(),
                    })
                    .collect(),
                correspondence,
                full_sweep_every: file.fusion.full_sweep_every,
                masks: crate::fusion::pipeline::CameraMask::of_rig(file),
                ..PipelineConfig::default()
            },
            warmup_sets,
            realtime: file.realtime.clone(),
            mask_updates: Default::default(),
        }
    }
}

/// One second of the status line.
#[derive(Debug, Clone, PartialEq)]
pub struct Status {
    /// Seconds since the stage started.
    pub elapsed_s: f64,
    /// Frames received per camera in the last interval, per second.
    pub camera_fps: Vec<f64>,
    /// Frames each camera's subscriber lost so far (sequence gaps).
    pub camera_dropped: Vec<u64>,
    /// Frame sets fused per second in the last interval.
    pub fused_hz: f64,
    /// Frame-set assembly counters so far.
    pub assembly: AssemblyStats,
    /// Points and bodies in the last message.
    pub points: u32,
    /// Rigid bodies with a pose in the last message.
    pub bodies: u32,
    /// `received_to_tracks` so far.
    pub received_to_tracks: Percentiles,
    /// `exposure_to_tracks` so far.
    pub exposure_to_tracks: Percentiles,
}

impl std::fmt::Display for Status {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{:6.1} s  fps", self.elapsed_s)?;
        for fps in &self.camera_fps {
            write!(f, " {fps:5.1}")?;
        }
        let dropped: u64 = self.camera_dropped.iter().sum();
        write!(
            f,
            "  drops {dropped}  fused {:5.1} Hz  sets {}/{} partial {} dropped {}  pts {} bodies {}  \
             rx→tracks p50 {:.0} µs p99 {:.0} µs  exp→tracks p50 {:.1} ms p99 {:.1} ms",
            self.fused_hz,
            self.assembly.complete,
            self.assembly.complete + self.assembly.partial + self.assembly.dropped,
            self.assembly.partial,
            self.assembly.dropped,
            self.points,
            self.bodies,
            self.received_to_tracks.p50,
            self.received_to_tracks.p99,
            self.exposure_to_tracks.p50 / 1000.0,
            self.exposure_to_tracks.p99 / 1000.0,
        )
    }
}

/// What a run of the stage did.
#[derive(Debug, Clone)]
pub struct StageReport {
    /// Frame sets fused.
    pub sets: u64,
    /// Seconds the stage ran.
    pub elapsed_s: f64,
    /// Assembly counters after the warm-up.
    pub assembly: AssemblyStats,
    /// Frames each camera's subscriber received.
    pub camera_frames: Vec<u64>,
    /// Frames each camera's subscriber lost (sequence gaps).
    pub camera_dropped: Vec<u64>,
    /// Latency histograms (after warm-up).
    pub metrics: LatencyMetrics,
    /// What became of the rig's `[realtime]` fusion settings in the stage's thread and
    /// its detection workers, and of `lock_memory`.
    pub realtime: Vec<Outcome>,
}

impl StageReport {
    /// Per camera, the frames its capture processes published as the stage saw them:
    /// received plus sequence gaps.
    pub fn published_frames(&self) -> Vec<u64> {
        self.camera_frames
            .iter()
            .zip(&self.camera_dropped)
            .map(|(r, d)| r + d)
            .collect()
    }
}

/// Why the stage loop should stop.
pub trait StopCondition {
    /// Called at least once a second; `true` ends the run.
    fn should_stop(&mut self, now_ns: u64) -> bool;
}

impl<F: FnMut(u64) -> bool> StopCondition for F {
    fn should_stop(&mut self, now_ns: u64) -> bool {
        self(now_ns)
    }
}

struct TracksPort<S: Service> {
    publisher: Publisher<S, TracksMessage, ()>,
    notifier: Notifier<S>,
    /// The service's name, for errors (made once: a frame set allocates nothing).
    service: String,
}

fn iox<'a, E: std::error::Error + Send + Sync + 'static>(
    service: &'a str,
    operation: &'static str,
) -> impl FnOnce(E) -> StageError + use<'a, E> {
    let f = IpcError::on(service, operation);
    move |e| StageError::Ipc(f(e))
}

/// Opens (or creates) a rig's tracks pub-sub service with its one set of settings; every
/// publisher and subscriber of it goes through here.
pub fn open_tracks_service<S: Service>(
    node: &Node<S>,
    rig: &str,
) -> Result<
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<S, TracksMessage, ()>,
    StageError,
> {
    let name = tracks_service_name(rig);
    let service_name = ServiceName::new(&name).map_err(iox(&name, "service name"))?;
    open_or_create_patiently(|| {
        node.service_builder(&service_name)
            .publish_subscribe::<TracksMessage>()
            .enable_safe_overflow(true)
            .max_publishers(1)
            .max_subscribers(TRACKS_MAX_SUBSCRIBERS)
            .subscriber_max_buffer_size(4)
            .history_size(1)
            .open_or_create()
    })
    .map_err(iox(&name, "open_or_create"))
}

fn open_tracks<S: Service>(node: &Node<S>, rig: &str) -> Result<TracksPort<S>, StageError> {
    let name = tracks_service_name(rig);
    let service_name = ServiceName::new(&name).map_err(iox(&name, "service name"))?;
    let service = open_tracks_service(node, rig)?;
    let publisher = service
        .publisher_builder()
        .create()
        .map_err(iox(&name, "create publisher"))?;
    let events =
        open_or_create_patiently(|| node.service_builder(&service_name).event().open_or_create())
            .map_err(iox(&name, "open_or_create event"))?;
    let notifier = events
        .notifier_builder()
        .create()
        .map_err(iox(&name, "create notifier"))?;
    Ok(TracksPort {
        publisher,
        notifier,
        service: name,
    })
}

/// Runs the stage until `stop` says so or a termination signal arrives. `on_message` sees
/// every published message (for accuracy against truth, recording); `on_status` is called
/// once a second.
///
/// `S` is the iceoryx2 service flavour of the frame, tracks and event services, and of
/// the WaitSet: `ipc::Service` in production (capture processes publish the frames),
/// `local::Service` for in-process tests. The bound on [`Listener`] only says that the
/// flavour's listeners can be attached to a WaitSet (true of every flavour iceoryx2
/// ships).
pub fn run<S: Service>(
    config: &Config,
    stage: &StageConfig,
    cameras: &[ocellus_triangulate::camera::CameraModel],
    mut stop: impl StopCondition,
    mut on_message: impl FnMut(&TracksMessage, &FusionPipeline),
    mut on_status: impl FnMut(&Status),
) -> Result<StageReport, StageError>
where
    Listener<S>: SynchronousMultiplexing,
{
    // This thread and its detection workers are the fusion stage's hot path: the rig's
    // `[realtime] fusion` settings go on them before anything is allocated.
    let mut realtime: Vec<Outcome> = crate::realtime::lock_memory(&stage.realtime, Role::Fusion)
        .into_iter()
        .collect();
    realtime.extend(crate::realtime::apply_thread(
        &stage.realtime,
        Role::Fusion,
        "fusion",
    ));
    // Held until the stage ends (the kernel drops the request with the process too).
    let _cpu_latency =
        crate::realtime::cpu_latency(&stage.realtime, Role::Fusion).and_then(|(outcome, guard)| {
            realtime.push(outcome);
            guard
        });
    crate::realtime::log(&realtime);
    let (workers, worker_outcomes) = detection_workers(&stage.realtime, stage.cameras.len())?;
    let node = create_node::<S>(config)?;
    let subscribers: Vec<FrameSubscriber<S>> = stage
        .cameras
        .iter()
        .map(|c| FrameSubscriber::create(&node, &stage.rig, c))
        .collect::<Result<_, _>>()?;
    let tracks = open_tracks(&node, &stage.rig)?;
    let mut pipeline = FusionPipeline::new(cameras, stage.pipeline.clone())?;
    let mut assembler: FrameSetAssembler<Frame<S>> = FrameSetAssembler::new(AssemblyConfig {
        cameras: stage.cameras.len(),
        tolerance_ns: stage.tolerance_ns,
        deadline_ns: stage.deadline_ns,
        min_cameras: stage.min_cameras,
    })?;
    let mut metrics = LatencyMetrics::new(stage.period_ns).map_err(StageError::Metrics)?;
    let waitset = WaitSetBuilder::new()
        .create::<S>()
        .map_err(iox(&stage.rig, "create WaitSet"))?;
    let guards = subscribers
        .iter()
        .map(|s| waitset.attach_notification(s.listener()))
        .collect::<Result<Vec<_>, _>>()
        .map_err(iox(&stage.rig, "attach listener"))?;

    let mut msg = TracksMessage::default();
    let mut at_warmup = AssemblyStats::default();
    let start_ns = monotonic_ns();
    let mut sets = 0u64;
    let n = stage.cameras.len();
    let mut last_status_ns = start_ns;
    let mut frames_at_status = vec![0u64; n];
    let mut sets_at_status = 0u64;
    let result = loop {
        let now = monotonic_ns();
        if stop.should_stop(now) || crate::signals::stop_requested() {
            break Ok(());
        }
        let wake = assembler
            .next_deadline_ns()
            .map_or(Duration::from_millis(100), |d| {
                Duration::from_nanos(d.saturating_sub(now).clamp(50_000, 100_000_000))
            });
        let run = waitset
            .wait_and_process_once_with_timeout(|_| CallbackProgression::Continue, wake)
            .map_err(iox(&stage.rig, "WaitSet wait"));
        match run {
            Ok(WaitSetRunResult::TerminationRequest) => {
                crate::signals::note_termination();
                break Ok(());
            }
            // Another signal (SIGCONT after Ctrl-Z, SIGTSTP, a debugger) interrupted the
            // wait: not a stop request; wait again.
            Ok(WaitSetRunResult::Interrupt) => {}
            Ok(_) => {}
            Err(e) => break Err(e),
        }
        // Drain every camera: the notification only says "something arrived".
        let mut failed = None;
        for (c, s) in subscribers.iter().enumerate() {
            if let Err(e) = s.listener().try_wait(|_| {}) {
                failed = Some(iox(&stage.rig, "listener try_wait")(e));
                break;
            }
            match s.receive_latest() {
                Ok(Some(frame)) => {
                    let exposure = frame.header().exposure_mid_ns;
                    let _ = assembler.push(c, exposure, monotonic_ns(), frame)?;
                }
                Ok(None) => {}
                Err(e) => {
                    failed = Some(StageError::Transport(e));
                    break;
                }
            }
        }
        if let Some(e) = failed {
            break Err(e);
        }
        while let Some(set) = assembler.poll(monotonic_ns()) {
            // Masks changed from the UI: in force from this set on.
            if let Some(changes) = stage.mask_updates.take() {
                for m in changes {
                    match pipeline.set_mask(&m.camera, &m.rects) {
                        Ok(()) => tracing::info!(
                            camera = %m.camera,
                            rects = m.rects.len(),
                            set = sets,
                            "fusion: masks changed"
                        ),
                        Err(e) => tracing::warn!("fusion: masks not changed: {e}"),
                    }
                }
            }
            process_set(&set, &mut pipeline, &mut msg, sets, &tracks, &workers)?;
            if sets >= stage.warmup_sets {
                metrics.record(&msg.stamps);
            }
            if sets + 1 == stage.warmup_sets {
                at_warmup = assembler.stats();
            }
            sets += 1;
            on_message(&msg, &pipeline);
        }
        let now = monotonic_ns();
        if now.saturating_sub(last_status_ns) >= 1_000_000_000 {
            let dt = (now - last_status_ns) as f64 * 1e-9;
            let stats: Vec<_> = subscribers.iter().map(|s| s.stats()).collect();
            let status = Status {
                elapsed_s: (now - start_ns) as f64 * 1e-9,
                camera_fps: stats
                    .iter()
                    .zip(&frames_at_status)
                    .map(|(s, f0)| (s.frames - f0) as f64 / dt)
                    .collect(),
                camera_dropped: stats.iter().map(|s| s.dropped).collect(),
                fused_hz: (sets - sets_at_status) as f64 / dt,
                assembly: assembler.stats(),
                points: msg.n_points,
                bodies: msg
                    .bodies()
                    .iter()
                    .filter(|b| b.method != crate::wire::POSE_NONE)
                    .count() as u32,
                received_to_tracks: metrics.percentiles(Interval::ReceivedToTracks),
                exposure_to_tracks: metrics.percentiles(Interval::ExposureToTracks),
            };
            on_status(&status);
            frames_at_status = stats.iter().map(|s| s.frames).collect();
            sets_at_status = sets;
            last_status_ns = now;
        }
    };
    drop(guards);
    result?;
    let stats: Vec<_> = subscribers.iter().map(|s| s.stats()).collect();
    let end = assembler.stats();
    Ok(StageReport {
        sets,
        elapsed_s: (monotonic_ns() - start_ns) as f64 * 1e-9,
        assembly: AssemblyStats {
            complete: end.complete - at_warmup.complete,
            partial: end.partial - at_warmup.partial,
            dropped: end.dropped - at_warmup.dropped,
            late_frames: end.late_frames - at_warmup.late_frames,
            duplicate_frames: end.duplicate_frames - at_warmup.duplicate_frames,
        },
        camera_frames: stats.iter().map(|s| s.frames).collect(),
        camera_dropped: stats.iter().map(|s| s.dropped).collect(),
        metrics,
        realtime: {
            realtime.extend(
                worker_outcomes
                    .lock()
                    .map(|v| v.clone())
                    .unwrap_or_default(),
            );
            realtime
        },
    })
}

/// The rayon pool that detects on every camera in parallel: one worker per camera up to
/// the CPUs available, each applying the `[realtime] fusion` settings as it starts (their
/// outcomes land in the returned list, which fills as the workers start).
type WorkerOutcomes = std::sync::Arc<std::sync::Mutex<Vec<Outcome>>>;

fn detection_workers(
    settings: &RealtimeSettings,
    cameras: usize,
) -> Result<(rayon::ThreadPool, WorkerOutcomes), StageError> {
    let cpus = settings.fusion.cpus.as_ref().map_or_else(
        || std::thread::available_parallelism().map_or(1, usize::from),
        Vec::len,
    );
    let outcomes = WorkerOutcomes::default();
    let (settings, sink) = (settings.clone(), outcomes.clone());
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(cameras.min(cpus).max(1))
        .thread_name(|i| format!("fusion-detect-{i}"))
        .start_handler(move |i| {
            let out = crate::realtime::apply_thread(
                &settings,
                Role::Fusion,
                &format!("fusion-detect-{i}"),
            );
            // Only refusals are news once the stage's own thread has logged the settings.
            out.iter()
                .filter(|o| !o.applied)
                .for_each(|o| tracing::warn!("realtime: {o}"));
            if let Ok(mut v) = sink.lock() {
                v.extend(out);
            }
        })
        .build()
        .map_err(|e| StageError::Workers(e.to_string()))?;
    Ok((pool, outcomes))
}

fn process_set<S: Service>(
    set: &FrameSet<Frame<S>>,
    pipeline: &mut FusionPipeline,
    msg: &mut TracksMessage,
    index: u64,
    tracks: &TracksPort<S>,
    workers: &rayon::ThreadPool,
) -> Result<(), StageError> {
    let n = pipeline.cameras().len();
    let mut views: arrayvec::ArrayVec<
        Option<ocellus_capture::image::ImageView<'_>>,
        { crate::fusion::assembly::MAX_CAMERAS },
    > = arrayvec::ArrayVec::new();
    let (mut sum, mut count, mut published) = (0u128, 0u128, 0u64);
    for c in 0..n {
        match &set.frames[c] {
            Some(f) => {
                views.push(Some(
                    f.image()
                        .map_err(|source| StageError::Frame { camera: c, source })?,
                ));
                sum += u128::from(f.header().exposure_mid_ns);
                count += 1;
                published = published.max(f.header().publish_ns);
            }
            None => views.push(None),
        }
    }
    // The instant the set's points describe: the mean of its cameras' mid-exposures.
    let t = (sum / count.max(1)) as u64;
    msg.frame_index = index;
    msg.cameras_present = set.present;
    msg.stamps.exposure_ns = t;
    msg.stamps.published_ns = published;
    msg.stamps.received_ns = set.last_arrival_ns;
    workers.install(|| pipeline.detect(&views, t))?;
    msg.stamps.detected_ns = monotonic_ns();
    let mut triangulated = 0;
    pipeline.fuse(t, msg, || triangulated = monotonic_ns())?;
    msg.stamps.triangulated_ns = triangulated;
    msg.stamps.tracked_ns = monotonic_ns();
    let sample = tracks
        .publisher
        .loan_uninit()
        .map_err(iox(&tracks.service, "loan"))?;
    msg.stamps.sent_ns = monotonic_ns();
    sample
        .write_payload(*msg)
        .send()
        .map_err(iox(&tracks.service, "send"))?;
    tracks
        .notifier
        .notify()
        .map_err(iox(&tracks.service, "notify"))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    #[test]
    fn the_rig_volume_reaches_the_matcher() {
        let dir =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/rigs/synthetic4");
        let text = std::fs::read_to_string(dir.join("rig.toml")).unwrap();
        let at = dir.join("test-rig.toml");
        let without = crate::rig::Rig::from_toml_str(&text, &at).unwrap();
        assert!(
            StageConfig::for_rig(&without, 0)
                .pipeline
                .correspondence
                .volume
                .is_none()
        );
        let text = text.replacen(
            "[[cameras]]",
            "[fusion.volume]\nmin_m = [-1.0, -2.0, 0.0]\nmax_m = [1.0, 2.0, 2.5]\n[[cameras]]",
            1,
        );
        let with = crate::rig::Rig::from_toml_str(&text, &at).unwrap();
        let v = StageConfig::for_rig(&with, 0)
            .pipeline
            .correspondence
            .volume
            .unwrap();
        assert_eq!(
            (v.min, v.max),
            (Point3::new(-1.0, -2.0, 0.0), Point3::new(1.0, 2.0, 2.5))
        );
    }
}

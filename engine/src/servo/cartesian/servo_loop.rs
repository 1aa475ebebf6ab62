//! The servo host's 50 Hz loop, shared by `ocellus servo cartesian` and `ocellus demo`:
//! per tick, the newest tracks → [`VisionReader`] → [`TargetEstimator`] → watchdog and
//! [`CartesianController`] → a tip reference (or a hold) over the sim link, and one
//! [`Sample`] of the sim world's truth for the report. Target acquisition (holding the
//! robot until target and tip are both measured) is here too.
//!
//! What differs between the callers is behind [`LoopHost`]: where the tracks and the
//! world states come from, and the housekeeping of each tick (the experiment's session
//! checks its children and injects faults; the demo has its own supervisor). The loop
//! body allocates nothing: the sample buffer is reserved up front and never grows.

use hdrhistogram::Histogram;
use iceoryx2::prelude::ipc;
use nalgebra::Vector3;
use ocellus_clock::MonotonicClock;
use ocellus_control::actuator::Actuator;
use ocellus_control::loop_runner::{LoopConfig, LoopRunner};
use ocellus_control::trajectory::Reference;
use ocellus_control::watchdog::RawMeasurement;

use super::controller::{Action, CartesianController, ControllerConfig, SafetyReport};
use super::estimator::TargetEstimator;
use super::experiment::GantryReport;
use super::report::Sample;
use super::vision::VisionReader;
use super::{CartesianError, LOOP_RATE_HZ};
use crate::metrics::Percentiles;
use crate::servo::registration::RobotFromWorld;
use crate::servo::tracks::TracksClient;
use crate::sim::gantry::{EXTRA_COMMANDS, EXTRA_HOLDING, EXTRA_LINK_TIMEOUTS};
use crate::sim::service::WorldSubscriber;
use crate::wire::sim::SimWorldMessage;

/// What the loop runs against.
pub trait LoopHost {
    /// Housekeeping once per tick, before the tracks are read: `loop_t_s` is the time
    /// into the loop (`None` during acquisition). Returns `true` on the tick on which
    /// vision was cut off on purpose (fault injection), so the loop can count commands
    /// computed after the age bound.
    fn poll(&mut self, now_ns: u64, loop_t_s: Option<f64>) -> Result<bool, CartesianError>;
    /// The fusion stage's tracks.
    fn tracks(&self) -> &TracksClient;
    /// The sim world's states (ground truth for the report; never for control), when the
    /// loop runs in a sim world whose truth may be read (`None` on a user's rig: the
    /// samples' truth stays NaN and only the vision error is reported).
    fn world(&self) -> Option<&WorldSubscriber<ipc::Service>>;
}

/// A servo thread's own subscriptions as the loop's host (the demo's and `ocellus run`'s):
/// the stop flag ends the acquisition (the caller ends the loop between ticks); no
/// housekeeping.
pub struct ThreadHost<'a> {
    /// The fusion stage's tracks.
    pub tracks: TracksClient,
    /// The sim world, where its truth may be read for the report (the demo).
    pub world: Option<WorldSubscriber<ipc::Service>>,
    /// Set when the thread is to stop.
    pub stop: &'a std::sync::atomic::AtomicBool,
}

impl LoopHost for ThreadHost<'_> {
    fn poll(&mut self, _now_ns: u64, loop_t_s: Option<f64>) -> Result<bool, CartesianError> {
        if loop_t_s.is_none() && self.stop.load(std::sync::atomic::Ordering::Relaxed) {
            return Err(CartesianError::Stopped);
        }
        Ok(false)
    }

    fn tracks(&self) -> &TracksClient {
        &self.tracks
    }

    fn world(&self) -> Option<&WorldSubscriber<ipc::Service>> {
        self.world.as_ref()
    }
}

/// How the loop is set up.
#[derive(Debug, Clone, Copy)]
pub struct LoopSetup {
    /// Gains, limits, age bound.
    pub config: ControllerConfig,
    /// The registration estimate in use.
    pub transform: RobotFromWorld,
    /// The reference the robot follows when the loop starts (held during acquisition).
    pub hold_at: Reference,
    /// Index of the target in the sim world (truth).
    pub target_entity: u32,
    /// Index of the gantry in the sim world (truth).
    pub gantry_entity: u32,
    /// Most ticks the loop runs ([`ServoLoop::is_full`] after them).
    pub max_ticks: usize,
    /// Ticks whose samples are kept in [`LoopOutcome::samples`] (for plots; the buffer is
    /// reserved for this many): the first ones. The figures cover every tick whatever
    /// this is, so a long run's memory stays flat.
    pub trace_ticks: usize,
    /// Settling window of the figures, s (see [`super::report`]).
    pub settle_window_s: f64,
    /// Settling band of the figures, m.
    pub settle_band_m: f64,
}

/// What a loop measured.
#[derive(Debug, Clone)]
pub struct LoopOutcome {
    /// The per-tick record of the first [`LoopSetup::trace_ticks`] ticks.
    pub samples: Vec<Sample>,
    /// The tracking figures over every tick.
    pub figures: super::report::TrackingFigures,
    /// The last tick's time, s since the loop started.
    pub last_t_s: f64,
    /// Safety figures.
    pub safety: SafetyReport,
    /// Ticks per second.
    pub loop_hz: f64,
    /// 99th percentile of the wake-up lateness, µs.
    pub jitter_p99_us: f64,
    /// Largest wake-up lateness, µs.
    pub jitter_max_us: f64,
    /// Ticks run.
    pub ticks: u64,
    /// Seconds from the first tick to the last.
    pub elapsed_s: f64,
    /// Ticks skipped by overruns.
    pub skipped: u64,
    /// Mid-exposure of the measurement → command sent, µs.
    pub latency: Percentiles,
    /// Commands computed from fresh measurements and sent.
    pub commands: u64,
    /// Hold references sent.
    pub holds: u64,
    /// The gantry controller's counters at the end.
    pub gantry: GantryReport,
    /// When vision was cut off on purpose, s into the loop.
    pub vision_cut_at_s: Option<f64>,
    /// Commands computed after the age bound had passed since the cut.
    pub commands_after_age_bound: u64,
}

/// The loop (see the module docs).
pub struct ServoLoop {
    runner: LoopRunner<MonotonicClock>,
    controller: CartesianController,
    reader: VisionReader,
    estimator: TargetEstimator,
    tip: Option<RawMeasurement>,
    setup: LoopSetup,
    samples: Vec<Sample>,
    figures: super::report::FiguresAccumulator,
    ticks: usize,
    last_sample: Option<Sample>,
    latency: Histogram<u64>,
    commands: u64,
    holds: u64,
    vision_cut_ns: Option<u64>,
    commands_after_bound: u64,
    first_ns: Option<u64>,
    last_ns: u64,
    truth_target: Vector3<f64>,
    truth_tip: Vector3<f64>,
    world: Box<SimWorldMessage>,
}

impl std::fmt::Debug for ServoLoop {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ServoLoop")
            .field("samples", &self.samples.len())
            .field("commands", &self.commands)
            .field("holds", &self.holds)
            .finish()
    }
}

/// The servo's 50 Hz loop runner on CLOCK_MONOTONIC.
pub(crate) fn runner() -> Result<LoopRunner<MonotonicClock>, CartesianError> {
    Ok(LoopRunner::new(
        MonotonicClock,
        LoopConfig {
            rate_hz: LOOP_RATE_HZ,
        },
    )?)
}

fn measurement(stamp_ns: u64, p: Vector3<f64>) -> RawMeasurement {
    RawMeasurement {
        stamp_ns,
        position_m: p,
        velocity_m_s: Vector3::zeros(),
        yaw_rad: 0.0,
    }
}

impl ServoLoop {
    /// A loop reading vision through `reader` (allocates the sample buffer).
    pub fn new(setup: LoopSetup, reader: VisionReader) -> Result<Self, CartesianError> {
        let mut controller = CartesianController::new(setup.config, setup.transform)?;
        controller.set_last_reference(setup.hold_at);
        let latency = Histogram::<u64>::new_with_bounds(1, 10_000_000, 3).map_err(|e| {
            CartesianError::Output {
                path: "(latency histogram)".into(),
                reason: e.to_string(),
            }
        })?;
        Ok(ServoLoop {
            runner: runner()?,
            controller,
            reader,
            estimator: TargetEstimator::new(),
            tip: None,
            setup,
            samples: Vec::with_capacity(setup.trace_ticks.min(setup.max_ticks)),
            figures: super::report::FiguresAccumulator::new(
                setup.settle_window_s,
                setup.settle_band_m,
            ),
            ticks: 0,
            last_sample: None,
            latency,
            commands: 0,
            holds: 0,
            vision_cut_ns: None,
            commands_after_bound: 0,
            first_ns: None,
            last_ns: 0,
            truth_target: Vector3::repeat(f64::NAN),
            truth_tip: Vector3::repeat(f64::NAN),
            world: Box::default(),
        })
    }

    /// Holds the robot at the setup's `hold_at` until both the target and the tip are
    /// measured (then the loop's clock starts afresh), or fails after `timeout_s`.
    pub fn acquire<H: LoopHost, A>(
        &mut self,
        host: &mut H,
        link: &mut A,
        timeout_s: f64,
    ) -> Result<(), CartesianError>
    where
        A: Actuator<Command = Reference>,
        CartesianError: From<A::Error>,
    {
        let ticks = (timeout_s * LOOP_RATE_HZ).ceil() as u64;
        for _ in 0..ticks {
            let t = self.runner.wait_next();
            host.poll(t.now_ns, None)?;
            link.send(&self.setup.hold_at)?;
            self.read_vision(host)?;
            // Open loop never uses the tip: the target alone starts it.
            let tip = self.tip.is_some() || self.setup.config.mode == super::controller::Mode::Open;
            if self.estimator.estimate().is_some() && tip {
                self.runner = runner()?;
                return Ok(());
            }
        }
        Err(CartesianError::NotAcquired {
            target: self.estimator.estimate().is_some(),
            tool: self.tip.is_some(),
            timeout_s,
        })
    }

    /// Reads the newest tracks; returns the vision-measured `|target − tip|` (NaN unless
    /// both were measured in it).
    fn read_vision<H: LoopHost>(&mut self, host: &H) -> Result<f64, CartesianError> {
        let mut vision_error = f64::NAN;
        if let Some(msg) = host.tracks().latest()? {
            let s = self.reader.read(&msg);
            if let Some((_, p)) = s.target {
                self.estimator.push(s.exposure_ns, p);
            }
            if let Some(p) = s.tip {
                self.tip = Some(measurement(s.exposure_ns, p));
            }
            if let (Some((_, p)), Some(q)) = (s.target, s.tip) {
                vision_error = (p - q).norm();
            }
        }
        Ok(vision_error)
    }

    /// Commands and holds sent so far, and the newest tick's vision `|target − tip|`, m
    /// (NaN when not measured): for a live status line.
    pub fn progress(&self) -> (u64, u64, f64) {
        (
            self.commands,
            self.holds,
            self.last_sample.map_or(f64::NAN, |s| s.vision_error_m),
        )
    }

    /// Whether the loop has run [`LoopSetup::max_ticks`] (a loop without a fixed length
    /// stops here).
    pub fn is_full(&self) -> bool {
        self.ticks >= self.setup.max_ticks
    }

    /// One tick: wait for its deadline, housekeeping, vision, controller, send, truth.
    pub fn tick<H: LoopHost, A>(&mut self, host: &mut H, link: &mut A) -> Result<(), CartesianError>
    where
        A: Actuator<Command = Reference>,
        CartesianError: From<A::Error>,
    {
        let t = self.runner.wait_next();
        let start = *self.first_ns.get_or_insert(t.now_ns);
        self.last_ns = t.now_ns;
        let t_s = (t.now_ns - start) as f64 * 1e-9;
        if host.poll(t.now_ns, Some(t_s))? && self.vision_cut_ns.is_none() {
            self.vision_cut_ns = Some(t.now_ns);
        }
        let vision_error = self.read_vision(host)?;
        let now = ocellus_clock::monotonic_ns();
        let dt = self.runner.period_s() * (1 + t.skipped) as f64;
        let target = self.estimator.estimate();
        let out = self
            .controller
            .step(now, dt, target.as_ref(), self.tip.as_ref());
        match out.action {
            Action::Command(r) => {
                link.send(&r)?;
                self.commands += 1;
                let sent = ocellus_clock::monotonic_ns();
                if let Some(stamp) = out.measurement_stamp_ns {
                    let _ = self
                        .latency
                        .record((sent.saturating_sub(stamp) / 1000).clamp(1, 10_000_000));
                }
                let bound = self.setup.config.max_age_ns;
                if self.vision_cut_ns.is_some_and(|k| now > k + bound) {
                    self.commands_after_bound += 1;
                }
            }
            Action::Hold(r) => {
                link.send(&r)?;
                self.holds += 1;
            }
            Action::Idle => {}
        }
        if let Some(world) = host.world()
            && world.latest(&mut self.world)?
        {
            let e = self.world.entities();
            if let (Some(a), Some(b)) = (
                e.get(self.setup.target_entity as usize),
                e.get(self.setup.gantry_entity as usize),
            ) {
                self.truth_target = Vector3::from(a.position_m);
                self.truth_tip = Vector3::from(b.position_m);
            }
        }
        let sample = Sample {
            t_s,
            target_m: self.truth_target,
            tip_m: self.truth_tip,
            vision_error_m: vision_error,
            held: matches!(out.action, Action::Hold(_) | Action::Idle),
        };
        self.ticks += 1;
        self.figures.push(&sample);
        self.last_sample = Some(sample);
        // Never past the reserved capacity: no allocation on the loop.
        if self.samples.len() < self.samples.capacity() {
            self.samples.push(sample);
        }
        Ok(())
    }

    /// The figures of the run.
    pub fn finish(self) -> LoopOutcome {
        let elapsed_s = self
            .last_ns
            .saturating_sub(self.first_ns.unwrap_or(self.last_ns)) as f64
            * 1e-9;
        let stats = self.runner.stats();
        let g = self
            .world
            .entities()
            .get(self.setup.gantry_entity as usize)
            .map(|g| g.extra)
            .unwrap_or_default();
        LoopOutcome {
            safety: self.controller.safety(),
            // From the runner's count: the sample buffer stops growing when it is full.
            loop_hz: if elapsed_s > 0.0 {
                stats.ticks().saturating_sub(1) as f64 / elapsed_s
            } else {
                0.0
            },
            elapsed_s,
            jitter_p99_us: stats.lateness_quantile_ns(0.99) as f64 * 1e-3,
            jitter_max_us: stats.max_lateness_ns() as f64 * 1e-3,
            ticks: stats.ticks(),
            skipped: stats.skipped(),
            latency: Percentiles::of(&self.latency),
            commands: self.commands,
            holds: self.holds,
            gantry: GantryReport {
                commands_received: g[EXTRA_COMMANDS] as u64,
                link_timeouts: g[EXTRA_LINK_TIMEOUTS] as u64,
                holding_at_end: g[EXTRA_HOLDING] != 0.0,
            },
            vision_cut_at_s: self
                .vision_cut_ns
                .zip(self.first_ns)
                .map(|(k, s)| k.saturating_sub(s) as f64 * 1e-9),
            commands_after_age_bound: self.commands_after_bound,
            figures: self.figures.figures(),
            last_t_s: self.last_sample.map_or(0.0, |s| s.t_s),
            samples: self.samples,
        }
    }
}

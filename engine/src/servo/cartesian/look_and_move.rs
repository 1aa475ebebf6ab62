//! Look-and-move servoing of a gantry that takes incremental jogs (Grbl, `docs/INTERFACES.md`):
//! look while the machine stands still, move once, wait until it stands still again, look
//! again.
//!
//! Grbl runs every jog through its look-ahead planner with acceleration ramps and reports
//! its position only when asked, so vision cannot close a continuous 50 Hz loop through it
//! (`docs/INTERFACES.md`, "Look-and-move only"). Each cycle of [`LookAndMove`] instead:
//!
//! 1. **Waits for Idle**: polls the machine's status every `status_interval_ns` until it
//!    reports Idle with every line answered (the machine position then is where the last
//!    jog ended). A move that takes longer than `move_timeout_ns` is an error.
//! 2. **Looks**: averages `samples` vision measurements *exposed after* the Idle report
//!    (frames of the moving machine are never used), each fresh (`now − exposure ≤
//!    max_age_ns`) and finite: the target, and in closed loop the tool tip too, from the
//!    same tracks message. A refused measurement is counted and the machine stays where
//!    it is (it holds on its own steppers); nothing is computed from it.
//! 3. **Moves**, by mode:
//!    - open loop: `goal = T̂(target)`, `step = goal − machine position` (the machine's
//!      position is the tip's, robot frame = machine coordinates);
//!    - closed loop: `step = gain · r̂ · (target − tip)`, both seen in the same frames, so
//!      the registration's error is measured away and only its rotation (cos 1° ≈ 1)
//!      scales the step.
//!
//!    The goal is clamped into the workspace box and the step to `max_step_m`; each limit
//!    that bites is counted. A step within `tolerance_m` is no move: the cycle counts as
//!    converged and looks again (a moving target is followed move by move).

use hdrhistogram::Histogram;
use nalgebra::Vector3;
use serde::Serialize;

use super::controller::Mode;
use super::vision::VisionSample;
use crate::metrics::Percentiles;
use crate::servo::registration::RobotFromWorld;

/// What the machine says of itself.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MachineStatus {
    /// The tip, robot frame (machine coordinates), m.
    pub position_m: Vector3<f64>,
    /// Standing still with nothing queued (Grbl: Idle, every line answered).
    pub idle: bool,
    /// When the answer arrived, CLOCK_MONOTONIC ns (`None`: at the tick's time).
    pub at_ns: Option<u64>,
}

/// A machine that moves by incremental jogs.
pub trait JogMachine {
    /// Why talking to it failed.
    type Error: std::error::Error;
    /// Asks for its status (a round trip on the link).
    fn status(&mut self) -> Result<MachineStatus, Self::Error>;
    /// Queues one incremental move at `feed_m_s`.
    fn jog(&mut self, delta_m: &Vector3<f64>, feed_m_s: f64) -> Result<(), Self::Error>;
    /// Stops: decelerates and drops queued moves (the end of a run).
    fn stop(&mut self) -> Result<(), Self::Error>;
}

impl JogMachine for ocellus_control::grbl::Grbl {
    type Error = ocellus_control::grbl::GrblError;

    fn status(&mut self) -> Result<MachineStatus, Self::Error> {
        // A report asked for while a jog line still waits in Grbl's RX buffer says Idle:
        // only one asked for after the last `ok` counts.
        self.service()?;
        let answered = self.pending_lines() == 0;
        let st = self.query_status()?;
        if st.state == ocellus_control::grbl::MachineState::Alarm {
            return Err(self.alarm_error());
        }
        let mpos = st
            .mpos_mm
            .ok_or(ocellus_control::grbl::GrblError::Malformed {
                line: String::new(),
                reason: "a status report without a machine position (MPos, or WPos and WCO)",
            })?;
        Ok(MachineStatus {
            position_m: Vector3::from(mpos) * 1e-3,
            idle: answered && st.state == ocellus_control::grbl::MachineState::Idle,
            at_ns: Some(ocellus_clock::monotonic_ns()),
        })
    }

    fn jog(&mut self, delta_m: &Vector3<f64>, feed_m_s: f64) -> Result<(), Self::Error> {
        ocellus_control::grbl::Grbl::jog(
            self,
            &ocellus_control::grbl::GrblJog {
                delta_m: *delta_m,
                feed_m_s,
            },
        )
        .map(|_| ())
    }

    fn stop(&mut self) -> Result<(), Self::Error> {
        self.cancel_jog()
    }
}

/// Settings of [`LookAndMove`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LookAndMoveConfig {
    /// What closes the loop.
    pub mode: Mode,
    /// The registration estimate, world → robot.
    pub transform: RobotFromWorld,
    /// The tip's box, robot frame, m.
    pub workspace_min_m: Vector3<f64>,
    /// Its upper corner, m.
    pub workspace_max_m: Vector3<f64>,
    /// Jog feed, m/s.
    pub feed_m_s: f64,
    /// A step this short is no move, m.
    pub tolerance_m: f64,
    /// Closed loop: the fraction of the measured error each move removes (≤ 1: a full
    /// step moves the vision noise too).
    pub gain: f64,
    /// Measurements averaged per look.
    pub samples: u32,
    /// Longest step, m.
    pub max_step_m: f64,
    /// Oldest measurement used, ns.
    pub max_age_ns: u64,
    /// Status queries while moving, every this many ns.
    pub status_interval_ns: u64,
    /// Longest move (jog → Idle), ns.
    pub move_timeout_ns: u64,
    /// Frames exposed before this long after the Idle report are refused, ns: the status
    /// round trip, the mechanics settling, and half the longest exposure.
    pub settle_ns: u64,
    /// The oldest frame of a look may be at most this old when the step is computed, ns.
    pub max_look_ns: u64,
    /// While looking, the status is checked every this many ns (and right before a jog).
    pub watch_interval_ns: u64,
}

/// Why look-and-move stopped.
#[derive(Debug, thiserror::Error)]
pub enum LookAndMoveError<E: std::error::Error> {
    /// The machine's link failed (an alarm, a vanished port, a rejected line).
    #[error(transparent)]
    Machine(E),
    /// A move did not end.
    #[error("the machine did not report Idle within {timeout_s} s of a jog")]
    MoveTimeout {
        /// The bound, s.
        timeout_s: f64,
    },
}

/// What a look-and-move run did (`servo.look_and_move` of the run summary).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LookAndMoveReport {
    /// Jogs sent.
    pub moves: u64,
    /// Looks whose step was within the tolerance (no move).
    pub converged_looks: u64,
    /// Status queries.
    pub status_queries: u64,
    /// Measurements refused: exposed before the machine stood still.
    pub refused_moving: u64,
    /// Refused: older than the age bound.
    pub refused_stale: u64,
    /// Refused: non-finite.
    pub refused_non_finite: u64,
    /// Refused: target (or, in closed loop, tip) not in the message.
    pub refused_missing: u64,
    /// Moves whose goal the workspace box clamped.
    pub workspace_limited: u64,
    /// Moves the step limit shortened.
    pub step_limited: u64,
    /// Looks started again because their first frame grew too old.
    pub looks_restarted: u64,
    /// Times the machine moved, or was busy, without a jog of ours (a pendant, a reset, a
    /// feed hold): the servo waited for Idle again.
    pub external_moves: u64,
    /// Jog → Idle, ms.
    pub move_time_ms: Percentiles,
    /// Newest exposure of a look → its jog sent, µs.
    pub exposure_to_command_us: Percentiles,
    /// The last look's error, mm: closed loop `|target − tip|` seen by vision, open loop
    /// `|T̂(target) − machine position|` (NaN before the first look).
    pub last_error_mm: f64,
    /// The last machine position, robot frame, mm.
    pub last_position_mm: Option<[f64; 3]>,
}

#[derive(Debug, Clone, Copy)]
enum Phase {
    /// Nothing asked yet.
    Start,
    /// A jog is out since `sent_ns`; last status query at `queried_ns`.
    Moving { sent_ns: u64, queried_ns: u64 },
    /// Standing still: averaging measurements exposed from `valid_from_ns` on, taken
    /// with the machine at `at_m`; its status last checked at `watched_ns`.
    Looking {
        valid_from_ns: u64,
        watched_ns: u64,
        n: u32,
        target: Vector3<f64>,
        tip: Vector3<f64>,
        oldest_ns: u64,
        newest_ns: u64,
        at_m: Option<Vector3<f64>>,
    },
}

/// The look-and-move controller (see the module docs). Allocates nothing per tick.
#[derive(Debug)]
pub struct LookAndMove {
    cfg: LookAndMoveConfig,
    phase: Phase,
    position_m: Option<Vector3<f64>>,
    report: LookAndMoveReport,
    move_ms: Histogram<u64>,
    latency_us: Histogram<u64>,
    errors_m: Vec<f64>,
    first_converged: Option<usize>,
}

/// Looks whose error is kept for the run summary's statistics.
pub const MAX_LOOKS_KEPT: usize = 100_000;

impl LookAndMove {
    /// A controller with `cfg` (the histograms and the look record are allocated here).
    pub fn new(cfg: LookAndMoveConfig) -> Result<Self, hdrhistogram::CreationError> {
        let hist = |hi| Histogram::<u64>::new_with_bounds(1, hi, 3);
        Ok(LookAndMove {
            cfg,
            phase: Phase::Start,
            position_m: None,
            report: LookAndMoveReport {
                moves: 0,
                converged_looks: 0,
                status_queries: 0,
                refused_moving: 0,
                refused_stale: 0,
                refused_non_finite: 0,
                refused_missing: 0,
                workspace_limited: 0,
                step_limited: 0,
                looks_restarted: 0,
                external_moves: 0,
                move_time_ms: Percentiles::default(),
                exposure_to_command_us: Percentiles::default(),
                last_error_mm: f64::NAN,
                last_position_mm: None,
            },
            move_ms: hist(3_600_000)?,
            latency_us: hist(100_000_000)?,
            errors_m: Vec::with_capacity(MAX_LOOKS_KEPT),
            first_converged: None,
        })
    }

    /// The settings.
    pub fn config(&self) -> &LookAndMoveConfig {
        &self.cfg
    }

    /// Jogs sent, converged looks, and the last look's error, m (NaN before the first):
    /// for a live status line.
    pub fn progress(&self) -> (u64, u64, f64) {
        (
            self.report.moves,
            self.report.converged_looks,
            self.report.last_error_mm * 1e-3,
        )
    }

    /// Whether a jog is out (the machine may be moving).
    pub fn moving(&self) -> bool {
        matches!(self.phase, Phase::Moving { .. })
    }

    /// The errors of the looks from the first converged one on (the approach left out),
    /// m; empty until a look converged.
    pub fn converged_errors_m(&self) -> &[f64] {
        self.first_converged
            .map_or(&[][..], |i| self.errors_m.get(i..).unwrap_or(&[]))
    }

    /// One tick at `now_ns` with the newest vision sample, if a new tracks message came.
    pub fn tick<M: JogMachine>(
        &mut self,
        now_ns: u64,
        vision: Option<&VisionSample>,
        machine: &mut M,
    ) -> Result<(), LookAndMoveError<M::Error>> {
        match self.phase {
            Phase::Start => {
                let st = self.query(machine)?;
                self.phase = if st.idle {
                    self.looking(st.at_ns.unwrap_or(now_ns).max(now_ns))
                } else {
                    Phase::Moving {
                        sent_ns: now_ns,
                        queried_ns: now_ns,
                    }
                };
            }
            Phase::Moving {
                sent_ns,
                queried_ns,
            } => {
                if now_ns.saturating_sub(queried_ns) >= self.cfg.status_interval_ns {
                    let st = self.query(machine)?;
                    if st.idle {
                        let ms = now_ns.saturating_sub(sent_ns) / 1_000_000;
                        let _ = self.move_ms.record(ms.max(1));
                        // The settle time counts from the answer, not from the question.
                        self.phase = self.looking(st.at_ns.unwrap_or(now_ns).max(now_ns));
                    } else if now_ns.saturating_sub(sent_ns) > self.cfg.move_timeout_ns {
                        return Err(LookAndMoveError::MoveTimeout {
                            timeout_s: self.cfg.move_timeout_ns as f64 * 1e-9,
                        });
                    } else {
                        self.phase = Phase::Moving {
                            sent_ns,
                            queried_ns: now_ns,
                        };
                    }
                }
            }
            Phase::Looking { watched_ns, .. } => {
                // While looking, the machine is watched too: an alarm ends the run (the
                // status errs), a move nobody here commanded (a jog from a pendant, a
                // reset) restarts from waiting for Idle.
                if now_ns.saturating_sub(watched_ns) >= self.cfg.watch_interval_ns
                    && !self.still(now_ns, machine)?
                {
                    return Ok(());
                }
                if let Some(v) = vision {
                    self.look(now_ns, v, machine)?;
                }
            }
        }
        Ok(())
    }

    /// A look that may use frames exposed from `settle_ns` after the Idle answer that
    /// arrived at `idle_ns` on.
    fn looking(&self, idle_ns: u64) -> Phase {
        Phase::Looking {
            valid_from_ns: idle_ns.saturating_add(self.cfg.settle_ns),
            watched_ns: idle_ns,
            n: 0,
            target: Vector3::zeros(),
            tip: Vector3::zeros(),
            oldest_ns: 0,
            newest_ns: 0,
            at_m: self.position_m,
        }
    }

    /// Asks whether the machine still stands where the look started; if not, the phase
    /// goes back to waiting for Idle (`false`).
    fn still<M: JogMachine>(
        &mut self,
        now_ns: u64,
        machine: &mut M,
    ) -> Result<bool, LookAndMoveError<M::Error>> {
        let Phase::Looking { at_m, .. } = self.phase else {
            return Ok(false);
        };
        let st = self.query(machine)?;
        let moved = at_m.is_none_or(|a| (st.position_m - a).norm() > self.cfg.tolerance_m / 2.0);
        if st.idle && !moved {
            if let Phase::Looking { watched_ns, .. } = &mut self.phase {
                *watched_ns = now_ns;
            }
            return Ok(true);
        }
        self.report.external_moves += 1;
        tracing::warn!(
            idle = st.idle,
            "servo: the machine moved or is busy without a jog of ours; waiting for Idle"
        );
        self.phase = Phase::Moving {
            sent_ns: now_ns,
            queried_ns: now_ns,
        };
        Ok(false)
    }

    fn query<M: JogMachine>(
        &mut self,
        machine: &mut M,
    ) -> Result<MachineStatus, LookAndMoveError<M::Error>> {
        let st = machine.status().map_err(LookAndMoveError::Machine)?;
        self.report.status_queries += 1;
        self.position_m = Some(st.position_m);
        Ok(st)
    }

    fn look<M: JogMachine>(
        &mut self,
        now_ns: u64,
        v: &VisionSample,
        machine: &mut M,
    ) -> Result<(), LookAndMoveError<M::Error>> {
        let Phase::Looking {
            valid_from_ns,
            watched_ns,
            mut n,
            mut target,
            mut tip,
            mut oldest_ns,
            newest_ns,
            at_m,
        } = self.phase
        else {
            return Ok(());
        };
        let closed = self.cfg.mode == Mode::Closed;
        let (Some((_, t)), Some(q)) = (
            v.target,
            if closed {
                v.tip
            } else {
                Some(Vector3::zeros())
            },
        ) else {
            self.report.refused_missing += 1;
            return Ok(());
        };
        if v.exposure_ns < valid_from_ns {
            self.report.refused_moving += 1;
            return Ok(());
        }
        if now_ns.saturating_sub(v.exposure_ns) > self.cfg.max_age_ns || v.exposure_ns > now_ns {
            self.report.refused_stale += 1;
            return Ok(());
        }
        if !(t.iter().all(|x| x.is_finite()) && q.iter().all(|x| x.is_finite())) {
            self.report.refused_non_finite += 1;
            return Ok(());
        }
        // A look is made of frames close together: when the first of them has grown too
        // old (the target seen only now and then), it starts again from this frame.
        if n > 0 && now_ns.saturating_sub(oldest_ns) > self.cfg.max_look_ns {
            self.report.looks_restarted += 1;
            n = 0;
            target = Vector3::zeros();
            tip = Vector3::zeros();
        }
        if n == 0 {
            oldest_ns = v.exposure_ns;
        }
        n += 1;
        target += t;
        tip += q;
        let newest_ns = newest_ns.max(v.exposure_ns);
        if n < self.cfg.samples {
            self.phase = Phase::Looking {
                valid_from_ns,
                watched_ns,
                n,
                target,
                tip,
                oldest_ns,
                newest_ns,
                at_m,
            };
            return Ok(());
        }
        // Looked: start the next look afresh whatever happens now.
        self.phase = Phase::Looking {
            valid_from_ns,
            watched_ns,
            n: 0,
            target: Vector3::zeros(),
            tip: Vector3::zeros(),
            oldest_ns: 0,
            newest_ns: 0,
            at_m,
        };
        let Some(position) = at_m else {
            return Ok(());
        };
        let target = target / f64::from(n);
        let tip = tip / f64::from(n);
        let tf = &self.cfg.transform;
        let (step, error_m) = match self.cfg.mode {
            Mode::Open => {
                let d = tf.point(&target) - position;
                (d, d.norm())
            }
            Mode::Closed => (
                self.cfg.gain * tf.vector(&(target - tip)),
                (target - tip).norm(),
            ),
        };
        self.report.last_error_mm = error_m * 1e3;
        if self.errors_m.len() < MAX_LOOKS_KEPT {
            self.errors_m.push(error_m);
        }
        let goal = position + step;
        let clamped = goal.zip_zip_map(
            &self.cfg.workspace_min_m,
            &self.cfg.workspace_max_m,
            |g, lo, hi| g.clamp(lo, hi),
        );
        let limited = clamped != goal;
        let mut step = clamped - position;
        let shortened = step.norm() > self.cfg.max_step_m;
        if shortened {
            step *= self.cfg.max_step_m / step.norm();
        }
        if step.norm() <= self.cfg.tolerance_m {
            self.report.converged_looks += 1;
            if self.first_converged.is_none() {
                self.first_converged = Some(self.errors_m.len().saturating_sub(1));
            }
            return Ok(());
        }
        // The step is from where the machine stood during the look: check it still
        // stands there, idle, right before moving.
        if !self.still(now_ns, machine)? {
            return Ok(());
        }
        self.report.workspace_limited += u64::from(limited);
        self.report.step_limited += u64::from(shortened);
        machine
            .jog(&step, self.cfg.feed_m_s)
            .map_err(LookAndMoveError::Machine)?;
        self.report.moves += 1;
        let sent = ocellus_clock::monotonic_ns().max(now_ns);
        let _ = self
            .latency_us
            .record((sent.saturating_sub(newest_ns) / 1000).max(1));
        self.phase = Phase::Moving {
            sent_ns: now_ns,
            queried_ns: now_ns,
        };
        Ok(())
    }

    /// Stops the machine if a jog may still run (the end of a run).
    pub fn stop<M: JogMachine>(&mut self, machine: &mut M) -> Result<(), M::Error> {
        if self.moving() {
            machine.stop()?;
        }
        Ok(())
    }

    /// Asks the machine for its status once more (the final position of a run).
    pub fn refresh<M: JogMachine>(
        &mut self,
        machine: &mut M,
    ) -> Result<(), LookAndMoveError<M::Error>> {
        self.query(machine).map(|_| ())
    }

    /// The figures so far.
    pub fn report(&self) -> LookAndMoveReport {
        LookAndMoveReport {
            move_time_ms: Percentiles::of(&self.move_ms),
            exposure_to_command_us: Percentiles::of(&self.latency_us),
            last_position_mm: self.position_m.map(|p| (p * 1e3).into()),
            ..self.report
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Rotation3, Unit};

    /// A gantry that jogs at its feed: a move takes `|delta| / feed` plus 0.3 s of ramps.
    struct FakeMachine {
        position: Vector3<f64>,
        goal: Vector3<f64>,
        busy_until_ns: u64,
        now_ns: u64,
        jogs: u64,
    }

    #[derive(Debug, thiserror::Error)]
    #[error("fake")]
    struct Never;

    impl JogMachine for FakeMachine {
        type Error = Never;
        fn status(&mut self) -> Result<MachineStatus, Never> {
            let idle = self.now_ns >= self.busy_until_ns;
            if idle {
                self.position = self.goal;
            }
            Ok(MachineStatus {
                position_m: self.position,
                idle,
                at_ns: None,
            })
        }
        fn jog(&mut self, d: &Vector3<f64>, feed: f64) -> Result<(), Never> {
            // Grbl's 1 µm resolution.
            self.goal += d.map(|x| (x * 1e6).round() * 1e-6);
            self.busy_until_ns = self.now_ns + ((d.norm() / feed + 0.3) * 1e9) as u64;
            self.jogs += 1;
            Ok(())
        }
        fn stop(&mut self) -> Result<(), Never> {
            Ok(())
        }
    }

    fn truth() -> RobotFromWorld {
        RobotFromWorld::new(
            Rotation3::from_axis_angle(&Vector3::z_axis(), 0.35),
            Vector3::new(0.2, -0.1, -0.8),
        )
    }

    fn config(mode: Mode, transform: RobotFromWorld) -> LookAndMoveConfig {
        LookAndMoveConfig {
            mode,
            transform,
            workspace_min_m: Vector3::repeat(0.0),
            workspace_max_m: Vector3::repeat(0.5),
            feed_m_s: 0.02,
            tolerance_m: 0.0002,
            gain: 0.8,
            samples: 5,
            max_step_m: 0.05,
            max_age_ns: 30_000_000,
            status_interval_ns: 50_000_000,
            move_timeout_ns: 30_000_000_000,
            settle_ns: 20_000_000,
            max_look_ns: 130_000_000,
            watch_interval_ns: 500_000_000,
        }
    }

    /// Runs `seconds` at 50 Hz with a camera seeing the target and the true tip with
    /// `noise_m` (deterministic pseudo-noise), 8 ms latency; `bump` moves the machine by
    /// hand at that time (s, robot-frame displacement). Returns the machine and the report.
    fn run_with(
        cfg: LookAndMoveConfig,
        target_world: Vector3<f64>,
        noise_m: f64,
        seconds: f64,
        bump: Option<(f64, Vector3<f64>)>,
    ) -> (FakeMachine, LookAndMoveReport) {
        let t = truth();
        let mut m = FakeMachine {
            position: Vector3::new(0.25, 0.25, 0.25),
            goal: Vector3::new(0.25, 0.25, 0.25),
            busy_until_ns: 0,
            now_ns: 0,
            jogs: 0,
        };
        let mut lam = LookAndMove::new(cfg).unwrap();
        let mut k = 0u64;
        let jitter = |i: u64| noise_m * ((i as f64 * 12.9898).sin() * 43758.545).fract();
        let mut bumped = false;
        for tick in 0..(seconds * 50.0) as u64 {
            let now = 1_000_000_000 + tick * 20_000_000;
            m.now_ns = now;
            if let Some((at_s, d)) = bump
                && !bumped
                && tick as f64 * 0.02 >= at_s
            {
                m.goal += d;
                m.position = m.goal;
                bumped = true;
            }
            // The camera exposed 8 ms ago; the tip is seen where the machine is at that
            // instant (at rest: its position; moving: somewhere on the way).
            let exposure = now - 8_000_000;
            let moving = exposure < m.busy_until_ns;
            let tip_robot = if moving {
                (m.position + m.goal) / 2.0
            } else {
                m.goal
            };
            k += 1;
            let v = VisionSample {
                exposure_ns: exposure,
                target: Some((1, target_world + Vector3::repeat(jitter(k)))),
                tip: Some(t.world_point(&tip_robot) + Vector3::repeat(jitter(k + 7))),
                candidates: 1,
            };
            lam.tick(now, Some(&v), &mut m).unwrap();
        }
        (m, lam.report())
    }

    fn run(
        cfg: LookAndMoveConfig,
        target_world: Vector3<f64>,
        noise_m: f64,
        seconds: f64,
    ) -> FakeMachine {
        run_with(cfg, target_world, noise_m, seconds, None).0
    }

    #[test]
    fn open_loop_puts_the_machine_on_the_mapped_target() {
        let target = truth().world_point(&Vector3::new(0.31, 0.22, 0.18));
        let m = run(config(Mode::Open, truth()), target, 0.0, 20.0);
        assert!(
            (m.goal - Vector3::new(0.31, 0.22, 0.18)).norm() < 0.0003,
            "{}",
            m.goal
        );
        assert!(m.jogs >= 1 && m.jogs <= 3, "{} jogs", m.jogs);
    }

    #[test]
    fn closed_loop_removes_the_registration_error() {
        let t = truth();
        // 1° about a skew axis and 5 mm off, as the experiments spoil the estimate.
        let wrong = t.perturbed(
            &Unit::new_normalize(Vector3::new(1.0, -2.0, 2.0)),
            1f64.to_radians(),
            &Vector3::new(0.003, 0.003, -0.003),
            &t.world_point(&Vector3::repeat(0.25)),
        );
        let goal = Vector3::new(0.31, 0.22, 0.18);
        let target = t.world_point(&goal);
        let open = run(config(Mode::Open, wrong), target, 0.0001, 30.0);
        let (closed, report) = run_with(config(Mode::Closed, wrong), target, 0.0001, 30.0, None);
        // The frame right after each Idle report (exposed within the settle time) was
        // refused, never used.
        assert!(report.refused_moving >= report.moves, "{report:?}");
        assert!(report.converged_looks > 10, "{report:?}");
        let open_err = (open.goal - goal).norm();
        let closed_err = (closed.goal - goal).norm();
        assert!(
            open_err > 0.004,
            "open loop keeps the registration error: {open_err}"
        );
        assert!(closed_err < 0.0005, "closed loop: {closed_err}");
    }

    #[test]
    fn a_machine_moved_by_hand_is_noticed_and_brought_back() {
        let goal = Vector3::new(0.31, 0.22, 0.18);
        let target = truth().world_point(&goal);
        let (m, report) = run_with(
            config(Mode::Open, truth()),
            target,
            0.0,
            20.0,
            Some((10.0, Vector3::new(0.004, 0.0, 0.0))),
        );
        assert!(report.external_moves >= 1, "{report:?}");
        assert!((m.goal - goal).norm() < 0.0003, "{}", m.goal);
        assert!(report.moves >= 2, "{report:?}");
    }

    #[test]
    fn the_workspace_and_the_step_limit_bound_the_move_and_stale_data_moves_nothing() {
        let t = truth();
        let mut cfg = config(Mode::Open, t);
        cfg.max_step_m = 0.01;
        // Far outside the box (x = 0.9 m).
        let target = t.world_point(&Vector3::new(0.9, 0.25, 0.25));
        let m = run(cfg, target, 0.0, 60.0);
        assert!((m.goal.x - 0.5).abs() < 1e-6, "{}", m.goal);
        // 0.25 m in steps of at most 10 mm.
        assert!(m.jogs >= 25, "{} jogs", m.jogs);
        // Stale measurements (older than the bound): no move at all.
        let mut lam = LookAndMove::new(config(Mode::Open, t)).unwrap();
        let mut fm = FakeMachine {
            position: Vector3::repeat(0.25),
            goal: Vector3::repeat(0.25),
            busy_until_ns: 0,
            now_ns: 0,
            jogs: 0,
        };
        for tick in 0..200u64 {
            let now = 1_000_000_000 + tick * 20_000_000;
            fm.now_ns = now;
            let v = VisionSample {
                exposure_ns: now - 50_000_000,
                target: Some((1, target)),
                tip: None,
                candidates: 1,
            };
            lam.tick(now, Some(&v), &mut fm).unwrap();
        }
        assert_eq!(fm.jogs, 0);
        assert!(lam.report().refused_stale > 100);
        // NaN: refused, no move.
        let mut lam = LookAndMove::new(config(Mode::Open, t)).unwrap();
        for tick in 0..200u64 {
            let now = 1_000_000_000 + tick * 20_000_000;
            fm.now_ns = now;
            let v = VisionSample {
                exposure_ns: now - 5_000_000,
                target: Some((1, Vector3::new(f64::NAN, 0.0, 1.0))),
                tip: None,
                candidates: 1,
            };
            lam.tick(now, Some(&v), &mut fm).unwrap();
        }
        assert_eq!(fm.jogs, 0);
        assert!(lam.report().refused_non_finite > 100);
    }
}

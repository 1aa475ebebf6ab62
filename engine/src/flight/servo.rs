//! One vehicle's servo tick: tracks → [`VisionEstimator`] → [`Watchdog`] → the PX4-style
//! [`PositionController`] on a fresh measurement, or the safe action otherwise.
//!
//! | watchdog verdict | [`Action`] | what the vehicle gets |
//! |---|---|---|
//! | fresh | `Command` | the cascade's command for the flight plan's reference |
//! | safe, no fresh pose ever | `Idle` | nothing: a vehicle on the ground stays disarmed |
//! | safe: hover (`since_s < land_after_s`) | `Safe` | [`PositionController::safe_command`]: level, yaw rate 0, the hover-thrust estimate — "hover on the last estimate" |
//! | safe: land | `Release` | nothing, from now on: the autopilot's link-loss failsafe (PX4 COM_OF_LOSS_T → land) descends on its onboard vertical-speed loop and disarms at touchdown |
//!
//! Landing is handed to the autopilot because the servo cannot close a descent without a
//! position: an open-loop descent on a hover-thrust estimate 2 % off either never
//! reaches the ground or hits it hard, while the autopilot has its own (IMU/baro)
//! vertical speed. The release is latched: a vehicle that began landing is never
//! commanded again, even if vision comes back (PX4 stays in its land mode too).
//!
//! No command is computed from anything but a watchdog-validated `Measurement`; the safe
//! command depends only on the controller's configuration and its integrator.

use ocellus_control::attitude::AttitudeCommand;
use ocellus_control::position::{PositionConfig, PositionController};
use ocellus_control::watchdog::{
    SafeAction, SafetyCounters, SafetyPolicy, Verdict, Watchdog, WatchdogConfig,
};

use crate::flight::FlightError;
use crate::flight::estimator::{EstimatorConfig, VisionEstimator};
use crate::flight::plan::{FlightPlan, Phase};
use crate::wire::TracksMessage;

/// Default hover time on the last estimate before landing, s.
pub const DEFAULT_LAND_AFTER_S: f64 = 2.0;

/// Configuration of one vehicle's servo.
#[derive(Debug, Clone)]
pub struct VehicleConfig {
    /// Fusion rigid-body ID (from 1).
    pub body_id: u32,
    /// The cascade's gains and limits.
    pub position: PositionConfig,
    /// The estimator.
    pub estimator: EstimatorConfig,
    /// Largest accepted estimate age, ns (3 camera periods).
    pub max_age_ns: u64,
    /// Hover on the last estimate this long, then land, s.
    pub land_after_s: f64,
}

/// What to do this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    /// Send nothing (no fresh pose yet).
    Idle,
    /// Send a command computed from a fresh measurement.
    Command {
        /// The command.
        command: AttitudeCommand,
        /// Exposure stamp of the measurement it came from, ns.
        stamp_ns: u64,
        /// The plan's phase.
        phase: Phase,
    },
    /// Send the safe action's command.
    Safe {
        /// The command.
        command: AttitudeCommand,
        /// The watchdog's action.
        action: SafeAction,
    },
    /// Landing handed to the autopilot: send nothing, from now on.
    Release,
}

impl Action {
    /// The command to send, if any.
    pub fn command(&self) -> Option<&AttitudeCommand> {
        match self {
            Action::Command { command, .. } | Action::Safe { command, .. } => Some(command),
            Action::Idle | Action::Release => None,
        }
    }
}

/// Tick counts of one servo.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct ServoCounters {
    /// Ticks with a command from a fresh measurement.
    pub commands: u64,
    /// Ticks with the safe hover command.
    pub safe_commands: u64,
    /// Ticks that sent nothing before the first fresh pose.
    pub idle: u64,
    /// Ticks after the landing was released to the autopilot.
    pub released: u64,
}

/// One vehicle's servo (see the module docs). `tick` does not allocate.
#[derive(Debug, Clone)]
pub struct VehicleServo {
    estimator: VisionEstimator,
    watchdog: Watchdog,
    controller: PositionController,
    plan: FlightPlan,
    yaw_sp_rad: Option<f64>,
    armed_ns: Option<u64>,
    released_ns: Option<u64>,
    counters: ServoCounters,
}

impl VehicleServo {
    /// A servo flying `plan`.
    pub fn new(cfg: &VehicleConfig, plan: FlightPlan) -> Result<Self, FlightError> {
        if !(cfg.land_after_s.is_finite() && cfg.land_after_s >= 0.0) {
            return Err(FlightError::Config(format!(
                "land_after_s = {}: must be finite and >= 0",
                cfg.land_after_s
            )));
        }
        Ok(VehicleServo {
            estimator: VisionEstimator::new(cfg.body_id, cfg.estimator)?,
            watchdog: Watchdog::new(WatchdogConfig {
                max_age_ns: cfg.max_age_ns,
                policy: SafetyPolicy::HoverThenLand {
                    land_after_s: cfg.land_after_s,
                },
            })?,
            controller: PositionController::new(cfg.position)?,
            plan,
            yaw_sp_rad: None,
            armed_ns: None,
            released_ns: None,
            counters: ServoCounters::default(),
        })
    }

    /// One loop tick at `now_ns` (CLOCK_MONOTONIC), with the newest tracks message if one
    /// arrived since the last tick; `dt_s` is the time since the last tick.
    pub fn tick(&mut self, now_ns: u64, msg: Option<&TracksMessage>, dt_s: f64) -> Action {
        if let Some(m) = msg {
            self.estimator.update(m);
        }
        if self.armed_ns.is_none() && self.estimator.last().is_none() {
            // Not flying and nothing seen yet: nothing to guard.
            self.counters.idle += 1;
            return Action::Idle;
        }
        let verdict = self.watchdog.check(now_ns, self.estimator.last());
        if self.released_ns.is_some() {
            self.counters.released += 1;
            return Action::Release;
        }
        match verdict {
            Verdict::Fresh(m) => {
                let armed = *self.armed_ns.get_or_insert(now_ns);
                let yaw_sp = *self.yaw_sp_rad.get_or_insert(m.yaw_rad());
                let t_s = now_ns.saturating_sub(armed) as f64 * 1e-9;
                let (reference, phase) = self.plan.reference(t_s);
                let accel_ff = self.plan.acceleration_m_s2(t_s);
                let command = self
                    .controller
                    .step_with_accel(&reference, &accel_ff, yaw_sp, &m, dt_s);
                if self.controller.last_step_limited() {
                    self.watchdog.record_command_limited();
                }
                self.counters.commands += 1;
                Action::Command {
                    command,
                    stamp_ns: m.stamp_ns(),
                    phase,
                }
            }
            Verdict::Safe(_) if self.armed_ns.is_none() => {
                self.counters.idle += 1;
                Action::Idle
            }
            Verdict::Safe(action @ SafeAction::Land { .. }) => {
                let _ = action;
                self.released_ns = Some(now_ns);
                self.counters.released += 1;
                tracing::warn!(
                    body = self.estimator.body_id(),
                    "quadrotor servo: no fresh pose for the hover timeout: landing handed to the autopilot"
                );
                Action::Release
            }
            Verdict::Safe(action) => {
                self.counters.safe_commands += 1;
                Action::Safe {
                    command: self.controller.safe_command(&action),
                    action,
                }
            }
        }
    }

    /// Flies `plan` from now on, its time starting at `now_ns` (a new destination in
    /// flight; the controller's integrators carry on).
    pub fn replan(&mut self, plan: FlightPlan, now_ns: u64) {
        self.plan = plan;
        if self.armed_ns.is_some() {
            self.armed_ns = Some(now_ns);
        }
    }

    /// Takes a tracks message into the estimator without ticking (for a caller that
    /// ticks at a lower rate than the tracks arrive: `tick(now, None, dt)` then uses it).
    pub fn observe(&mut self, msg: &TracksMessage) {
        self.estimator.update(msg);
    }

    /// Flight time at `now_ns`: seconds since the first command, or 0 before.
    pub fn flight_time_s(&self, now_ns: u64) -> f64 {
        self.armed_ns
            .map_or(0.0, |a| now_ns.saturating_sub(a) as f64 * 1e-9)
    }

    /// When the first command was sent, ns.
    pub fn armed_ns(&self) -> Option<u64> {
        self.armed_ns
    }

    /// When the landing was handed to the autopilot, ns.
    pub fn released_ns(&self) -> Option<u64> {
        self.released_ns
    }

    /// The estimator.
    pub fn estimator(&self) -> &VisionEstimator {
        &self.estimator
    }

    /// The watchdog's counters.
    pub fn safety(&self) -> &SafetyCounters {
        self.watchdog.counters()
    }

    /// Tick counts.
    pub fn counters(&self) -> &ServoCounters {
        &self.counters
    }

    /// The flight plan.
    pub fn plan(&self) -> &FlightPlan {
        &self.plan
    }

    /// The position controller.
    pub fn controller(&self) -> &PositionController {
        &self.controller
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::sim::{GustSettings, QuadrotorSettings};
    use crate::sim::link::{COMMAND_ATTITUDE, SimCommand};
    use crate::sim::quadrotor::QuadrotorEntity;
    use crate::sim::world::SimEntity;
    use crate::wire::sim::{SIM_COMMAND_VALUES, SimCommandMessage};
    use crate::wire::{POSE_KABSCH, POSE_PREDICTED, RigidBodyPose};
    use nalgebra::Vector3;
    use ocellus_control::noise::GaussianNoise;
    use ocellus_control::quadrotor::QuadrotorParams;
    use std::collections::VecDeque;

    const MS: u64 = 1_000_000;

    fn config() -> VehicleConfig {
        VehicleConfig {
            body_id: 1,
            position: PositionConfig {
                hover_thrust: QuadrotorParams::pelican().hover_thrust_fraction(),
                ..PositionConfig::default()
            },
            estimator: EstimatorConfig::default(),
            max_age_ns: 60 * MS,
            land_after_s: DEFAULT_LAND_AFTER_S,
        }
    }

    fn plan() -> FlightPlan {
        FlightPlan::new(Vector3::zeros(), Vector3::new(0.0, 0.0, 1.0), 3.0).unwrap()
    }

    fn msg(exposure_ns: u64, p: [f64; 3], q: [f64; 4], method: u32) -> TracksMessage {
        let mut m = TracksMessage::default();
        m.stamps.exposure_ns = exposure_ns;
        m.n_bodies = 1;
        m.bodies[0] = RigidBodyPose {
            id: 1,
            method,
            markers: 5,
            position: p,
            quaternion: q,
            ..Default::default()
        };
        m
    }

    /// Whether `a` is the safe action (or nothing) with the controller's safe command.
    fn is_safe(s: &VehicleServo, a: &Action) -> bool {
        match a {
            Action::Idle | Action::Release => true,
            Action::Safe { command, action } => {
                *command == s.controller().safe_command(action)
                    && command.roll_rad == 0.0
                    && command.pitch_rad == 0.0
                    && command.yaw_rate_rad_s == 0.0
                    && command.thrust.is_finite()
            }
            Action::Command { .. } => false,
        }
    }

    #[test]
    fn stale_or_non_finite_estimates_never_produce_anything_but_the_safe_action() {
        let level = [1.0, 0.0, 0.0, 0.0];
        // Before any pose: idle, whatever arrives that is not a fresh finite pose.
        let mut s = VehicleServo::new(&config(), plan()).unwrap();
        let mut t = 1_000 * MS;
        for bad in [
            msg(t - 5 * MS, [f64::NAN, 0.0, 0.0], level, POSE_KABSCH),
            msg(
                t - 5 * MS,
                [0.0, 0.0, 0.0],
                [f64::INFINITY, 0.0, 0.0, 0.0],
                POSE_KABSCH,
            ),
            msg(t - 5 * MS, [0.0, 0.0, 0.0], level, POSE_PREDICTED),
            msg(t - 500 * MS, [0.0, 0.0, 0.0], level, POSE_KABSCH), // old
        ] {
            let a = s.tick(t, Some(&bad), 0.02);
            assert_eq!(a, Action::Idle);
            t += 20 * MS;
        }
        // Flying on fresh poses.
        let mut s = VehicleServo::new(&config(), plan()).unwrap();
        let mut t = 1_000 * MS;
        for k in 0..50 {
            let m = msg(t - 25 * MS, [0.0, 0.0, 0.01 * k as f64], level, POSE_KABSCH);
            assert!(matches!(s.tick(t, Some(&m), 0.02), Action::Command { .. }));
            t += 20 * MS;
        }
        // Every kind of bad input, repeated and interleaved, for 4 s: never a command
        // from it, through hover (2 s) and the release. The last good pose (exposed
        // 25 ms before the last good tick) may be used while it is at most 60 ms old.
        let good_stamp = t - 20 * MS - 25 * MS;
        let mut noise = GaussianNoise::new(3);
        for k in 0..200u64 {
            let e = t - 25 * MS;
            let bad = match k % 6 {
                0 => Some(msg(e, [0.0, f64::NAN, 1.0], level, POSE_KABSCH)),
                1 => Some(msg(e, [0.0, 0.0, 1.0], [f64::NAN; 4], POSE_KABSCH)),
                2 => Some(msg(e, [0.0, 0.0, f64::NEG_INFINITY], level, POSE_KABSCH)),
                3 => Some(msg(e, [noise.sample(1.0), 0.0, 1.0], level, POSE_PREDICTED)),
                4 => Some(msg(t - 200 * MS, [0.0, 0.0, 1.0], level, POSE_KABSCH)),
                _ => None,
            };
            let a = s.tick(t, bad.as_ref(), 0.02);
            t += 20 * MS;
            if let Action::Command { stamp_ns, .. } = a {
                let age = t - 20 * MS - stamp_ns;
                assert!(stamp_ns == good_stamp && age <= 60 * MS, "tick {k}: {a:?}");
                continue;
            }
            assert!(is_safe(&s, &a), "tick {k}: {a:?}");
            if (2..95).contains(&k) {
                assert!(
                    matches!(a, Action::Safe { .. }),
                    "tick {k}: hovering, {a:?}"
                );
            }
            if k > 105 {
                assert_eq!(a, Action::Release, "tick {k}");
            }
        }
        // Released for good: a fresh pose now changes nothing.
        let m = msg(t - 10 * MS, [0.0, 0.0, 1.0], level, POSE_KABSCH);
        assert_eq!(s.tick(t, Some(&m), 0.02), Action::Release);
        let c = s.safety();
        assert!(c.stale >= 150, "{c:?}");
        assert_eq!((c.safe_entries, c.landings), (1, 1));
        // The NaN/inf poses never reach the filter; the 200 ms old ones are well formed
        // (the estimator takes them), and the watchdog refuses them as stale.
        let e = s.estimator().counters();
        assert!(
            e.rejected >= 100 && e.predicted >= 33 && e.fresh > 50,
            "{e:?}"
        );
    }

    /// A vehicle of the sim world flown by the servo on simulated vision: the true pose
    /// plus 0.5 mm noise, measured at 50 Hz, delivered 25 ms after its exposure.
    struct Bench {
        entity: QuadrotorEntity,
        servo: VehicleServo,
        t_ns: u64,
        queue: VecDeque<(u64, TracksMessage)>,
        noise: GaussianNoise,
        vision: bool,
    }

    impl Bench {
        fn new(gusts: Vec<GustSettings>) -> Bench {
            let t0 = 1_000 * MS;
            let entity = QuadrotorEntity::new(
                &QuadrotorSettings {
                    gusts,
                    ..Default::default()
                },
                t0,
            )
            .unwrap();
            Bench {
                entity,
                servo: VehicleServo::new(&config(), plan()).unwrap(),
                t_ns: t0,
                queue: VecDeque::new(),
                noise: GaussianNoise::new(7),
                vision: true,
            }
        }

        /// Runs `ms` milliseconds; returns the true positions at each servo tick.
        fn run(&mut self, ms: u64) -> Vec<Vector3<f64>> {
            let mut out = Vec::new();
            for _ in 0..ms {
                self.t_ns += MS;
                let t = self.t_ns;
                self.entity.step(t, 1e-3);
                if t.is_multiple_of(20 * MS) && self.vision {
                    let s = self.entity.state();
                    let q = s.q_world_body.quaternion();
                    let p = s.position_m + self.noise.vector3(5e-4);
                    let m = msg(t, p.into(), [q.w, q.i, q.j, q.k], POSE_KABSCH);
                    self.queue.push_back((t + 25 * MS, m));
                }
                if t % (20 * MS) == 5 * MS {
                    let mut newest = None;
                    while self.queue.front().is_some_and(|(due, _)| *due <= t) {
                        newest = self.queue.pop_front().map(|(_, m)| m);
                    }
                    let a = self.servo.tick(t, newest.as_ref(), 0.02);
                    if let Some(c) = a.command() {
                        let mut values = [0.0; SIM_COMMAND_VALUES];
                        c.encode(&mut values);
                        let cmd = SimCommandMessage {
                            kind: COMMAND_ATTITUDE,
                            values,
                            ..Default::default()
                        };
                        self.entity.apply(t, &cmd).unwrap();
                    }
                    out.push(self.entity.state().position_m);
                }
            }
            out
        }
    }

    fn rms(errors: impl Iterator<Item = f64>) -> f64 {
        let (s, n) = errors.fold((0.0, 0usize), |(s, n), e| (s + e * e, n + 1));
        (s / n.max(1) as f64).sqrt()
    }

    #[test]
    fn takes_off_hovers_rides_out_a_gust_and_lands_when_vision_is_lost() {
        let gust = GustSettings {
            at_s: 8.0,
            duration_s: 0.5,
            force_n: [1.0, 0.0, 0.0],
        };
        let mut b = Bench::new(vec![gust]);
        let hover = Vector3::new(0.0, 0.0, 1.0);
        let climb = b.run(5_000);
        assert!(climb.last().unwrap().z > 0.9, "{:?}", climb.last());
        let steady = b.run(3_000);
        let r = rms(steady.iter().map(|p| (p - hover).norm()));
        println!("offline hover RMS {:.2} mm", r * 1e3);
        assert!(r < 0.01, "hover RMS {r}");
        // Gust: 1 N for 0.5 s pushes it off, the cascade brings it back.
        let pushed = b.run(8_000);
        let peak = pushed
            .iter()
            .map(|p| (p - hover).norm())
            .fold(0.0, f64::max);
        let back = pushed
            .iter()
            .rposition(|p| (p - hover).norm() > 0.02)
            .map_or(0.0, |i| (i + 1) as f64 * 0.02);
        println!(
            "offline gust: peak {:.0} mm, back within 2 cm after {back:.2} s",
            peak * 1e3
        );
        assert!(peak > 0.03 && peak < 0.5, "{peak}");
        assert!(back < 8.0, "{back}");
        // Vision lost: level hover on the estimate, then the autopilot lands.
        b.vision = false;
        let lost = b.run(1_500);
        assert!(b.entity.armed() && !b.entity.failsafe());
        let drift = lost.iter().map(|p| (p - hover).norm()).fold(0.0, f64::max);
        assert!(drift < 0.3, "drift while hovering blind {drift}");
        b.run(6_000);
        assert!(
            b.entity.on_ground() && !b.entity.armed(),
            "{:?}",
            b.entity.state()
        );
        let (n, v) = b.entity.touchdowns();
        assert_eq!(n, 1);
        assert!(v < 1.0, "touchdown at {v} m/s");
        assert!(b.servo.released_ns().is_some());
        assert_eq!(b.servo.safety().landings, 1);
    }
}

//! The servo host's 50 Hz step, pure: measurements in, a tip reference for the robot's
//! own encoder loop out. No I/O, no clock: the experiment loop and the tests drive it.
//!
//! Both modes map the target through the registration `p_robot = r̂ · p_world + t̂` and
//! predict it from its exposure to the command instant with its velocity estimate
//! (`p + v · age`), so neither is handicapped by the pipeline's latency:
//!
//! - **Open loop** (vision gives the reference): `ref = T̂(p_target) , v_ref = r̂ · v_target`.
//!   Vision never sees the tip: the robot's encoders close the only loop, so any error
//!   of the registration is an error of the tip.
//! - **Closed loop** (vision is the sensor): `e = p_target − p_tip` (both measured in the
//!   same frame set, world frame), `e_r = r̂ · e`, and per robot axis a PI
//!   `c = kp · e_r + ki ∫ e_r dt` (clamped to ±`correction_limit_m`, integrating only while
//!   `|e_r| ≤ integral_zone_m`) corrects the reference: `ref = T̂(p_target) + c`,
//!   `v_ref = r̂ · v_target` (the target-velocity feed-forward). A registration error `ε`
//!   makes `e = −(ε + c)` at rest, so the integral settles at `c = −ε` and the tip on the
//!   target: the vision loop removes what the registration got wrong. The rotation error
//!   of `r̂` only turns `e_r` by that angle (cos 1° ≈ 1), which the loop tolerates.
//!
//! **Safety.** Every measurement goes through a [`Watchdog`] (the target's, and in closed
//! loop the tip's): older than `max_age_ns`, non-finite, from the future or out of order
//! → [`Action::Hold`]: the reference is the last one commanded with zero velocity, so the
//! robot stops on its encoders at a set-point computed from fresh data, and nothing is
//! computed from the refused data (the PI integrators freeze). Then the command limits:
//! the tip reference stays inside the robot's travel (less a margin) and moves at most
//! `max_tip_speed_m_s · dt` per step; each limit that bites is counted.

use nalgebra::Vector3;
use ocellus_control::ControlError;
use ocellus_control::pid::{AntiWindup, Pid, PidConfig};
use ocellus_control::trajectory::Reference;
use ocellus_control::watchdog::{
    RawMeasurement, SafetyCounters, Verdict, Watchdog, WatchdogConfig,
};
use serde::Serialize;

use crate::servo::registration::RobotFromWorld;

pub use crate::rig::servo::Mode;

/// Gains and limits of the servo host's step.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ControllerConfig {
    /// Open or closed loop.
    pub mode: Mode,
    /// Closed loop: proportional gain on the vision error (m of correction per m of
    /// error). 0.5: the robot's own loop (~1.3 Hz) already follows the reference; more
    /// would only amplify the vision noise.
    pub kp: f64,
    /// Closed loop: integral gain, 1/s. 4: the registration error decays with
    /// `(1 + kp) / ki` ≈ 0.4 s, while the loop, with the robot's 0.125 s lag and ~40 ms
    /// of vision latency, keeps ~80° of phase margin.
    pub ki_per_s: f64,
    /// Closed loop: largest correction, m. 30 mm: a registration worse than that is a
    /// failed one, not something to servo away.
    pub correction_limit_m: f64,
    /// Closed loop: the integral only accumulates while `|e_r| ≤` this, m. 10 mm: the
    /// approach transient does not charge it.
    pub integral_zone_m: f64,
    /// Largest tip-reference speed, m/s. 0.25: half the axes' 0.5 m/s.
    pub max_tip_speed_m_s: f64,
    /// Tip-reference box, robot frame, m (the travel plus the tool offset, less a margin).
    pub workspace_min_m: Vector3<f64>,
    /// Upper corner of the box, m.
    pub workspace_max_m: Vector3<f64>,
    /// Oldest measurement used, ns (3 camera frame periods).
    pub max_age_ns: u64,
}

impl ControllerConfig {
    /// The defaults above for `mode`, the workspace box and the age bound.
    pub fn new(
        mode: Mode,
        workspace_min_m: Vector3<f64>,
        workspace_max_m: Vector3<f64>,
        max_age_ns: u64,
    ) -> Self {
        // The rig's `[servo.gains]` defaults are these (the reasons: the fields' docs).
        let g = crate::rig::servo::GainSettings::default();
        ControllerConfig {
            mode,
            kp: g.kp,
            ki_per_s: g.ki_per_s,
            correction_limit_m: g.correction_limit_m,
            integral_zone_m: g.integral_zone_m,
            max_tip_speed_m_s: g.max_tip_speed_m_s,
            workspace_min_m,
            workspace_max_m,
            max_age_ns,
        }
    }
}

/// What to do this tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Action {
    /// Send this reference (computed from fresh measurements).
    Command(Reference),
    /// The watchdog refused: send this hold reference (the last command, at rest).
    Hold(Reference),
    /// Refused, and nothing was ever commanded: send nothing (the robot holds by itself).
    Idle,
}

impl Action {
    /// The reference to send, if any.
    pub fn reference(&self) -> Option<&Reference> {
        match self {
            Action::Command(r) | Action::Hold(r) => Some(r),
            Action::Idle => None,
        }
    }
}

/// One step's result.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutput {
    /// What to send.
    pub action: Action,
    /// Exposure stamp of the measurement the command was computed from.
    pub measurement_stamp_ns: Option<u64>,
    /// Closed loop: the vision error `target − tip`, world frame, m.
    pub vision_error_world_m: Option<Vector3<f64>>,
    /// Closed loop: the correction `c`, robot frame, m.
    pub correction_robot_m: Vector3<f64>,
    /// The speed limit bit.
    pub speed_limited: bool,
    /// The workspace limit bit.
    pub workspace_limited: bool,
}

/// Safety figures of a run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize)]
pub struct SafetyReport {
    /// Ticks on which the watchdog refused and the robot was held.
    pub hold_ticks: u64,
    /// Times the hold was entered.
    pub hold_entries: u64,
    /// Refusals: nothing measured yet.
    pub missing: u64,
    /// Refusals: older than the bound.
    pub stale: u64,
    /// Refusals: NaN or infinite.
    pub non_finite: u64,
    /// Refusals: stamped in the future.
    pub future: u64,
    /// Refusals: older than one already used.
    pub out_of_order: u64,
    /// Ticks on which the speed limit bit.
    pub speed_limited: u64,
    /// Ticks on which the workspace limit bit.
    pub workspace_limited: u64,
}

impl SafetyReport {
    /// Hold ticks plus ticks with a limit that bit.
    pub fn events(&self) -> u64 {
        self.hold_ticks + self.speed_limited + self.workspace_limited
    }
}

/// The servo host's controller (see the module docs).
#[derive(Debug, Clone)]
pub struct CartesianController {
    cfg: ControllerConfig,
    transform: RobotFromWorld,
    pi: [Pid; 3],
    target_watchdog: Watchdog,
    tip_watchdog: Watchdog,
    last_reference: Option<Reference>,
    holding: bool,
    report: SafetyReport,
}

impl CartesianController {
    /// A controller using the registration estimate `transform`.
    pub fn new(cfg: ControllerConfig, transform: RobotFromWorld) -> Result<Self, ControlError> {
        for (field, v) in [
            ("kp", cfg.kp),
            ("ki_per_s", cfg.ki_per_s),
            ("correction_limit_m", cfg.correction_limit_m),
            ("integral_zone_m", cfg.integral_zone_m),
            ("max_tip_speed_m_s", cfg.max_tip_speed_m_s),
        ] {
            if !(v.is_finite() && v >= 0.0) || (field != "kp" && field != "ki_per_s" && v == 0.0) {
                return Err(ControlError::InvalidConfig {
                    config: "ControllerConfig",
                    field,
                    value: v,
                    reason: "must be finite and positive",
                });
            }
        }
        for i in 0..3 {
            if !(cfg.workspace_min_m[i].is_finite()
                && cfg.workspace_max_m[i].is_finite()
                && cfg.workspace_min_m[i] < cfg.workspace_max_m[i])
            {
                return Err(ControlError::InvalidConfig {
                    config: "ControllerConfig",
                    field: "workspace_min_m",
                    value: cfg.workspace_min_m[i],
                    reason: "must be finite and below workspace_max_m on every axis",
                });
            }
        }
        let pid = Pid::new(PidConfig {
            kp: cfg.kp,
            ki: cfg.ki_per_s,
            kd: 0.0,
            output_min: -cfg.correction_limit_m,
            output_max: cfg.correction_limit_m,
            anti_windup: AntiWindup::Clamping,
            integral_zone: cfg.integral_zone_m,
            ..PidConfig::default()
        })?;
        let wd = WatchdogConfig {
            max_age_ns: cfg.max_age_ns,
            ..WatchdogConfig::default()
        };
        Ok(CartesianController {
            cfg,
            transform,
            pi: [pid.clone(), pid.clone(), pid],
            target_watchdog: Watchdog::new(wd)?,
            tip_watchdog: Watchdog::new(wd)?,
            last_reference: None,
            holding: false,
            report: SafetyReport::default(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }

    /// The reference the robot is following already (the last one of the registration),
    /// so the speed limit and a hold start from it.
    pub fn set_last_reference(&mut self, reference: Reference) {
        self.last_reference = Some(reference);
    }

    /// Safety figures so far.
    pub fn safety(&self) -> SafetyReport {
        let mut r = self.report;
        let add = |r: &mut SafetyReport, c: &SafetyCounters| {
            r.missing += c.missing;
            r.stale += c.stale;
            r.non_finite += c.non_finite;
            r.future += c.future;
            r.out_of_order += c.out_of_order;
        };
        add(&mut r, self.target_watchdog.counters());
        add(&mut r, self.tip_watchdog.counters());
        r
    }

    /// The PI corrections, robot frame, m (closed loop; zero in open loop).
    pub fn correction_m(&self) -> Vector3<f64> {
        Vector3::new(
            self.pi[0].integral(),
            self.pi[1].integral(),
            self.pi[2].integral(),
        )
    }

    /// One step at `now_ns`, `dt_s` after the last: `target` is the newest target estimate
    /// (position and velocity, world), `tip` the newest vision tip (world); either may be
    /// the same as last tick's (it then ages) or absent.
    pub fn step(
        &mut self,
        now_ns: u64,
        dt_s: f64,
        target: Option<&RawMeasurement>,
        tip: Option<&RawMeasurement>,
    ) -> StepOutput {
        let target = self.target_watchdog.check(now_ns, target);
        let tip = match self.cfg.mode {
            Mode::Closed => Some(self.tip_watchdog.check(now_ns, tip)),
            Mode::Open => None,
        };
        let mut out = StepOutput {
            action: Action::Idle,
            measurement_stamp_ns: None,
            vision_error_world_m: None,
            correction_robot_m: Vector3::zeros(),
            speed_limited: false,
            workspace_limited: false,
        };
        let (target, tip) = match (target, tip) {
            (Verdict::Fresh(t), None) => (t, None),
            (Verdict::Fresh(t), Some(Verdict::Fresh(p))) => (t, Some(p)),
            _ => {
                self.report.hold_ticks += 1;
                if !self.holding {
                    self.holding = true;
                    self.report.hold_entries += 1;
                }
                out.action = match self.last_reference {
                    Some(r) => Action::Hold(Reference {
                        position_m: r.position_m,
                        velocity_m_s: Vector3::zeros(),
                    }),
                    None => Action::Idle,
                };
                if let Some(r) = out.action.reference() {
                    self.last_reference = Some(*r);
                }
                out.correction_robot_m = self.correction_m();
                return out;
            }
        };
        self.holding = false;
        let age_s = target.age_ns() as f64 * 1e-9;
        let predicted = target.position_m() + target.velocity_m_s() * age_s;
        let mut position = self.transform.point(&predicted);
        let mut velocity = self.transform.vector(&target.velocity_m_s());
        out.measurement_stamp_ns = Some(target.stamp_ns());
        if let Some(tip) = tip {
            let e_world = target.position_m() - tip.position_m();
            let e = self.transform.vector(&e_world);
            let mut c = Vector3::zeros();
            for i in 0..3 {
                c[i] = self.pi[i].step_terms(e[i], 0.0, 0.0, dt_s).output;
            }
            position += c;
            out.vision_error_world_m = Some(e_world);
            out.correction_robot_m = c;
            out.measurement_stamp_ns = Some(target.stamp_ns().min(tip.stamp_ns()));
        }
        // Workspace.
        for i in 0..3 {
            let (lo, hi) = (self.cfg.workspace_min_m[i], self.cfg.workspace_max_m[i]);
            if position[i] < lo || position[i] > hi {
                position[i] = position[i].clamp(lo, hi);
                velocity[i] = 0.0;
                out.workspace_limited = true;
            }
        }
        // Speed.
        if let Some(last) = self.last_reference {
            let max_step = self.cfg.max_tip_speed_m_s * dt_s;
            let step = position - last.position_m;
            if step.norm() > max_step {
                let step = step * (max_step / step.norm());
                position = last.position_m + step;
                velocity = if dt_s > 0.0 {
                    step / dt_s
                } else {
                    Vector3::zeros()
                };
                out.speed_limited = true;
            }
        }
        let speed = velocity.norm();
        if speed > self.cfg.max_tip_speed_m_s {
            velocity *= self.cfg.max_tip_speed_m_s / speed;
            out.speed_limited = true;
        }
        self.report.speed_limited += u64::from(out.speed_limited);
        self.report.workspace_limited += u64::from(out.workspace_limited);
        let reference = Reference {
            position_m: position,
            velocity_m_s: velocity,
        };
        self.last_reference = Some(reference);
        out.action = Action::Command(reference);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::sim::GantrySettings;
    use crate::servo::registration::RobotFromWorld;
    use crate::sim::gantry::GantryEntity;
    use crate::sim::link::{COMMAND_TIP_REFERENCE, SimCommand};
    use crate::sim::world::SimEntity;
    use crate::wire::sim::{SIM_COMMAND_VALUES, SimCommandMessage};
    use nalgebra::{Rotation3, Unit};
    use ocellus_control::trajectory::{Circle, Trajectory};

    const MS: u64 = 1_000_000;

    fn placement() -> (Rotation3<f64>, Vector3<f64>) {
        let r = Rotation3::new(Vector3::new(0.01, -0.008, 0.35));
        let t = Vector3::new(0.0, 0.0, 1.0) - r * Vector3::new(0.25, 0.25, 0.25);
        (r, t)
    }

    fn config(mode: Mode) -> ControllerConfig {
        ControllerConfig::new(
            mode,
            Vector3::repeat(0.005),
            Vector3::repeat(0.495),
            30 * MS,
        )
    }

    /// The estimate a 1° / 5 mm registration error gives.
    fn bad_registration() -> RobotFromWorld {
        let (r, t) = placement();
        RobotFromWorld::from_world_robot(r, t).perturbed(
            &Unit::new_normalize(Vector3::new(1.0, -2.0, 2.0)),
            1f64.to_radians(),
            &Vector3::new(0.003, 0.004, 0.0),
            &Vector3::new(0.0, 0.0, 1.0),
        )
    }

    fn send(g: &mut GantryEntity, now: u64, r: &Reference) {
        let mut values = [0.0; SIM_COMMAND_VALUES];
        r.encode(&mut values);
        g.apply(
            now,
            &SimCommandMessage {
                kind: COMMAND_TIP_REFERENCE,
                values,
                ..Default::default()
            },
        )
        .unwrap();
    }

    /// The loop in process: the gantry entity integrated at 1 kHz, vision at 100 Hz
    /// seeing the truth 15 ms late (ages 15–25 ms at the
    /// 50 Hz steps, inside the 30 ms bound) with ±0.2 mm of deterministic noise, the controller
    /// at 50 Hz. Returns the true |tip − target| per tick, m.
    fn run_loop(mode: Mode, motion: &dyn Fn(f64) -> Reference, seconds: f64) -> Vec<f64> {
        let (r, t) = placement();
        let mut g =
            GantryEntity::new(&GantrySettings::new(r.scaled_axis().into(), t.into()), 0).unwrap();
        let mut c = CartesianController::new(config(mode), bad_registration()).unwrap();
        let mut est = super::super::estimator::TargetEstimator::new();
        let mut frames: Vec<(u64, Vector3<f64>, Vector3<f64>)> = Vec::new();
        let mut tip_meas = None;
        let mut errors = Vec::new();
        let latency = 15 * MS;
        let mut now = 0u64;
        for k in 0..(seconds * 1000.0) as u64 {
            now += MS;
            g.step(now, 0.001);
            let ts = now as f64 * 1e-9;
            if k % 10 == 0 {
                let n = k as f64;
                let noise = Vector3::new((n * 1.3).sin(), (n * 0.9).cos(), (n * 2.1).sin()) * 2e-4;
                frames.push((now, motion(ts).position_m + noise, g.tip_world_m() - noise));
            }
            // Frames become measurements `latency` after their exposure.
            while let Some(&(s, p, q)) = frames.first() {
                if s + latency > now {
                    break;
                }
                est.push(s, p);
                tip_meas = Some(RawMeasurement {
                    stamp_ns: s,
                    position_m: q,
                    velocity_m_s: Vector3::zeros(),
                    yaw_rad: 0.0,
                });
                frames.remove(0);
            }
            if k % 20 == 19 {
                let target = est.estimate();
                let o = c.step(now, 0.02, target.as_ref(), tip_meas.as_ref());
                if let Some(r) = o.action.reference() {
                    send(&mut g, now, r);
                }
                errors.push((g.tip_world_m() - motion(ts).position_m).norm());
            }
        }
        errors
    }

    fn rms(e: &[f64]) -> f64 {
        (e.iter().map(|x| x * x).sum::<f64>() / e.len() as f64).sqrt()
    }

    fn still(_: f64) -> Reference {
        Reference {
            position_m: Vector3::new(0.04, -0.03, 1.02),
            velocity_m_s: Vector3::zeros(),
        }
    }

    #[test]
    fn closed_loop_removes_the_registration_error_open_loop_keeps_it() {
        let open = run_loop(Mode::Open, &still, 8.0);
        let closed = run_loop(Mode::Closed, &still, 8.0);
        // Last 2 s (100 ticks).
        let tail = |e: &[f64]| e[e.len() - 100..].iter().sum::<f64>() / 100.0;
        let (o, c) = (tail(&open), tail(&closed));
        assert!(o > 4e-3, "open-loop steady state {:.2} mm", o * 1e3);
        assert!(c < 3e-4, "closed-loop steady state {:.3} mm", c * 1e3);
    }

    #[test]
    fn closed_loop_tracks_a_circle_better_than_half_the_open_loop() {
        let circle = Circle::new(Vector3::new(0.0, 0.0, 1.0), 0.1, 10.0, 0.0).unwrap();
        let motion = |t: f64| circle.sample(t);
        let open = run_loop(Mode::Open, &motion, 12.0);
        let closed = run_loop(Mode::Closed, &motion, 12.0);
        // After a 4 s settling window.
        let (o, c) = (rms(&open[200..]), rms(&closed[200..]));
        assert!(
            c < 0.5 * o,
            "closed {:.2} mm vs open {:.2} mm",
            c * 1e3,
            o * 1e3
        );
        assert!(c < 1.5e-3, "closed {:.2} mm", c * 1e3);
    }

    fn meas(stamp_ns: u64, p: [f64; 3]) -> RawMeasurement {
        RawMeasurement {
            stamp_ns,
            position_m: Vector3::from(p),
            velocity_m_s: Vector3::zeros(),
            yaw_rad: 0.0,
        }
    }

    #[test]
    fn stale_or_nan_measurements_hold_the_last_command_and_are_counted() {
        let (r, t) = placement();
        let truth = RobotFromWorld::from_world_robot(r, t);
        let mut c = CartesianController::new(config(Mode::Closed), truth).unwrap();
        let now = 1_000 * MS;
        let target = meas(now - 10 * MS, [0.0, 0.0, 1.0]);
        let tip = meas(now - 10 * MS, [0.0, 0.0, 1.0]);
        c.set_last_reference(Reference {
            position_m: truth.point(&Vector3::new(0.0, 0.0, 1.0)),
            velocity_m_s: Vector3::zeros(),
        });
        let o = c.step(now, 0.02, Some(&target), Some(&tip));
        let Action::Command(first) = o.action else {
            panic!("{o:?}");
        };
        assert!((first.position_m - Vector3::repeat(0.25)).norm() < 1e-9);
        // 31 ms later the same measurements are stale: hold at the last command, at rest.
        let o = c.step(now + 21 * MS, 0.02, Some(&target), Some(&tip));
        assert_eq!(
            o.action,
            Action::Hold(Reference {
                position_m: first.position_m,
                velocity_m_s: Vector3::zeros()
            })
        );
        assert!(o.measurement_stamp_ns.is_none());
        // A fresh but NaN target, a fresh tip: still held; the integrators did not move.
        let nan = meas(now + 40 * MS, [f64::NAN, 0.0, 1.0]);
        let moved_tip = meas(now + 40 * MS, [0.01, 0.0, 1.0]);
        let o = c.step(now + 41 * MS, 0.02, Some(&nan), Some(&moved_tip));
        assert!(matches!(o.action, Action::Hold(_)));
        assert_eq!(c.correction_m(), Vector3::zeros());
        // The tip lost (open loop would not care; closed loop holds).
        let good = meas(now + 60 * MS, [0.0, 0.0, 1.0]);
        let o = c.step(now + 61 * MS, 0.02, Some(&good), None);
        assert!(matches!(o.action, Action::Hold(_)));
        let s = c.safety();
        assert_eq!(s.hold_ticks, 3);
        assert_eq!(s.hold_entries, 1);
        assert_eq!(s.stale, 2); // target and tip at +21 ms
        assert_eq!(s.non_finite, 1);
        assert_eq!(s.missing, 1);
        assert_eq!(s.events(), 3);
    }

    #[test]
    fn limits_bite_and_are_counted() {
        let (r, t) = placement();
        let truth = RobotFromWorld::from_world_robot(r, t);
        let mut c = CartesianController::new(config(Mode::Open), truth).unwrap();
        let start = Vector3::repeat(0.25);
        c.set_last_reference(Reference {
            position_m: start,
            velocity_m_s: Vector3::zeros(),
        });
        // A target 0.5 m away in robot x (outside the travel too).
        let far = truth.world_point(&Vector3::new(0.75, 0.25, 0.25));
        let now = 1_000 * MS;
        let o = c.step(now, 0.02, Some(&meas(now, far.into())), None);
        let Action::Command(r1) = o.action else {
            panic!("{o:?}");
        };
        assert!(o.speed_limited && o.workspace_limited);
        assert!(((r1.position_m - start).norm() - 0.25 * 0.02).abs() < 1e-9);
        assert!(r1.velocity_m_s.norm() <= 0.25 + 1e-12);
        let s = c.safety();
        assert_eq!(
            (s.speed_limited, s.workspace_limited, s.events()),
            (1, 1, 2)
        );
        // Bad gains are refused by name.
        let mut bad = config(Mode::Closed);
        bad.max_tip_speed_m_s = 0.0;
        let e = CartesianController::new(bad, truth)
            .unwrap_err()
            .to_string();
        assert!(e.contains("max_tip_speed_m_s"), "{e}");
    }
}

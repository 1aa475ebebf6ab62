//! The guided registration on a rig's own actuator: `ocellus run --register` (see
//! `docs/SERVO.md`, "The servo on your rig"). The routine of
//! [`crate::servo::registration`] (box corners on the robot's own position sensing, vision
//! tip averaged after settling, Umeyama fit) runs against:
//!
//! - [`SimRegistrationRig`]: a gantry of the rig's sim world, referenced over the sim link;
//!   its position is the gantry controller's encoder reading (counts × resolution, as a
//!   robot controller reports it; never the true axis position), plus the tool offset;
//! - [`JogRegistrationRig`]: a machine moved by incremental jogs (Grbl): each corner is
//!   reached by jogs from the reported machine position (`MPos`, polled every
//!   `status_interval`), at most `max_step` per jog; the machine position is the robot
//!   frame's tip.
//!
//! The box ([`plan_for`]) sits in the middle of the servo's workspace, 40 % of its size,
//! so every corner is inside the box the servo may move in.

use std::sync::atomic::{AtomicBool, Ordering};

use iceoryx2::prelude::ipc;
use nalgebra::Vector3;
use ocellus_clock::Clock;
use ocellus_control::actuator::Actuator;
use ocellus_control::loop_runner::LoopRunner;
use ocellus_control::trajectory::Reference;

use crate::servo::cartesian::look_and_move::JogMachine;
use crate::servo::cartesian::vision::VisionReader;
use crate::servo::registration::{RegistrationError, RegistrationPlan, RegistrationRig, RigTick};
use crate::servo::tracks::TracksClient;
use crate::sim::gantry::EXTRA_ENCODER_M;
use crate::sim::link::SimLink;
use crate::sim::service::WorldSubscriber;
use crate::wire::sim::SimWorldMessage;

/// The box's size as a fraction of the workspace's on each axis.
pub const BOX_FRACTION: f64 = 0.4;

/// The registration plan for a servo workspace `[lo, hi]` (robot frame): 8 corners of a
/// box centred in it, [`BOX_FRACTION`] of its size; `reach_timeout_s` per corner.
pub fn plan_for(lo: &Vector3<f64>, hi: &Vector3<f64>, reach_timeout_s: f64) -> RegistrationPlan {
    RegistrationPlan {
        half_extent_m: (hi - lo) * (BOX_FRACTION / 2.0),
        reach_timeout_s,
        ..RegistrationPlan::around((lo + hi) / 2.0)
    }
}

fn stopped(stop: &AtomicBool) -> Result<(), RegistrationError> {
    if stop.load(Ordering::Relaxed) {
        return Err(RegistrationError::Rig("stopped".into()));
    }
    Ok(())
}

/// A sim-world gantry as the registration routine drives it (see the module docs).
pub struct SimRegistrationRig<'a, C: Clock> {
    /// The loop's clock and period.
    pub runner: &'a mut LoopRunner<C>,
    /// The gantry's command link.
    pub link: &'a mut SimLink<Reference>,
    /// The run's tracks.
    pub tracks: &'a TracksClient,
    /// Picks the tool tip out of the tracks.
    pub reader: &'a mut VisionReader,
    /// The sim world's states (only the gantry's encoder reading is used).
    pub world: &'a WorldSubscriber<ipc::Service>,
    /// Buffer for one state.
    pub buffer: &'a mut SimWorldMessage,
    /// The gantry's index in the world.
    pub entity: usize,
    /// The gantry's tool offset (tip = axes + offset), m.
    pub tool_offset_m: Vector3<f64>,
    /// The last encoder tip.
    pub encoder_tip: Option<Vector3<f64>>,
    /// Set when the run ends.
    pub stop: &'a AtomicBool,
}

impl<C: Clock> RegistrationRig for SimRegistrationRig<'_, C> {
    fn tick(&mut self, reference: &Reference) -> Result<RigTick, RegistrationError> {
        let rig = |e: &dyn std::fmt::Display| RegistrationError::Rig(e.to_string());
        let t = self.runner.wait_next();
        stopped(self.stop)?;
        self.link.send(reference).map_err(|e| rig(&e))?;
        let vision = match self.tracks.latest().map_err(|e| rig(&e))? {
            Some(msg) => {
                let s = self.reader.read(&msg);
                s.tip.map(|p| (s.exposure_ns, p))
            }
            None => None,
        };
        if self.world.latest(self.buffer).map_err(|e| rig(&e))?
            && let Some(g) = self.buffer.entities().get(self.entity)
        {
            let e = &g.extra[EXTRA_ENCODER_M..EXTRA_ENCODER_M + 3];
            self.encoder_tip = Some(Vector3::new(e[0], e[1], e[2]) + self.tool_offset_m);
        }
        Ok(RigTick {
            now_ns: t.now_ns,
            vision_tip_world: vision,
            encoder_tip_robot: self.encoder_tip,
        })
    }
}

/// How the registration rig jogs: at `feed_m_s`, at most `max_step_m` each, none once
/// within `tolerance_m` of the point (a stepper stops a step short or long: without it,
/// the rig would jog a few µm at every status), status every `status_interval_ns`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JogSettings {
    /// Jog feed, m/s.
    pub feed_m_s: f64,
    /// Longest single jog, m.
    pub max_step_m: f64,
    /// No jog once this close to the point, m.
    pub tolerance_m: f64,
    /// Status query interval, ns.
    pub status_interval_ns: u64,
}

/// A jogging machine as the registration routine drives it (see the module docs).
/// `vision` returns the newest tool tip that arrived (exposure stamp, world position).
pub struct JogRegistrationRig<'a, C: Clock, M: JogMachine, V> {
    runner: &'a mut LoopRunner<C>,
    machine: &'a mut M,
    vision: V,
    jog: JogSettings,
    stop: &'a AtomicBool,
    position: Option<Vector3<f64>>,
    moving: bool,
    queried_ns: Option<u64>,
    jogs: u64,
}

impl<'a, C: Clock, M: JogMachine, V> JogRegistrationRig<'a, C, M, V>
where
    V: FnMut() -> Result<Option<(u64, Vector3<f64>)>, String>,
{
    /// The rig, jogging as `jog` says, until `stop`.
    pub fn new(
        runner: &'a mut LoopRunner<C>,
        machine: &'a mut M,
        vision: V,
        jog: JogSettings,
        stop: &'a AtomicBool,
    ) -> Self {
        JogRegistrationRig {
            runner,
            machine,
            vision,
            jog,
            stop,
            position: None,
            moving: true,
            queried_ns: None,
            jogs: 0,
        }
    }

    /// Jogs sent so far.
    pub fn jogs(&self) -> u64 {
        self.jogs
    }

    /// Whether a jog may still run.
    pub fn moving(&self) -> bool {
        self.moving
    }
}

impl<C: Clock, M: JogMachine, V> RegistrationRig for JogRegistrationRig<'_, C, M, V>
where
    V: FnMut() -> Result<Option<(u64, Vector3<f64>)>, String>,
{
    fn tick(&mut self, reference: &Reference) -> Result<RigTick, RegistrationError> {
        let rig = |e: &dyn std::fmt::Display| RegistrationError::Rig(e.to_string());
        let t = self.runner.wait_next();
        stopped(self.stop)?;
        if self
            .queried_ns
            .is_none_or(|q| t.now_ns.saturating_sub(q) >= self.jog.status_interval_ns)
        {
            let st = self.machine.status().map_err(|e| rig(&e))?;
            self.position = Some(st.position_m);
            self.moving = !st.idle;
            self.queried_ns = Some(t.now_ns);
        }
        // From standing still, towards the reference: one jog of at most `max_step`.
        if let (false, Some(p)) = (self.moving, self.position) {
            let mut step = reference.position_m - p;
            if step.norm() <= self.jog.tolerance_m {
                step = Vector3::zeros();
            }
            if step.norm() > self.jog.max_step_m {
                step *= self.jog.max_step_m / step.norm();
            }
            if step != Vector3::zeros() {
                if !step.iter().all(|d| d.is_finite()) {
                    return Err(RegistrationError::Rig(format!(
                        "refusing a non-finite jog {step:?}"
                    )));
                }
                self.machine
                    .jog(&step, self.jog.feed_m_s)
                    .map_err(|e| rig(&e))?;
                self.jogs += 1;
                self.moving = true;
                // Ask again next tick rather than trusting a stale Idle.
                self.queried_ns = Some(t.now_ns);
            }
        }
        let vision = (self.vision)().map_err(RegistrationError::Rig)?;
        Ok(RigTick {
            now_ns: t.now_ns,
            vision_tip_world: vision,
            // Only a machine standing still is "on" a point: a report from the middle of a
            // move must not count towards settling.
            encoder_tip_robot: if self.moving { None } else { self.position },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::servo::cartesian::look_and_move::MachineStatus;
    use crate::servo::registration::{self, RobotFromWorld};
    use nalgebra::{Rotation3, Unit};
    use ocellus_clock::ManualClock;
    use ocellus_control::loop_runner::LoopConfig;
    use std::cell::RefCell;

    /// A machine on the shared simulated clock: a jog takes `|d| / feed + 0.2 s`.
    struct Machine<'c> {
        clock: &'c ManualClock,
        goal: Vector3<f64>,
        from: Vector3<f64>,
        start_ns: u64,
        end_ns: u64,
    }

    #[derive(Debug, thiserror::Error)]
    #[error("never")]
    struct Never;

    impl Machine<'_> {
        fn at(&self, ns: u64) -> Vector3<f64> {
            if ns >= self.end_ns {
                return self.goal;
            }
            if ns <= self.start_ns {
                return self.from;
            }
            let f = (ns - self.start_ns) as f64 / (self.end_ns - self.start_ns) as f64;
            self.from + (self.goal - self.from) * f
        }
    }

    impl JogMachine for Machine<'_> {
        type Error = Never;
        fn status(&mut self) -> Result<MachineStatus, Never> {
            let now = self.clock.now_ns();
            Ok(MachineStatus {
                position_m: self.at(now),
                idle: now >= self.end_ns,
                at_ns: None,
            })
        }
        fn jog(&mut self, d: &Vector3<f64>, feed: f64) -> Result<(), Never> {
            let now = self.clock.now_ns();
            assert!(now >= self.end_ns, "jog while moving");
            self.from = self.goal;
            self.goal += d.map(|x| (x * 1e6).round() * 1e-6);
            self.start_ns = now;
            self.end_ns = now + ((d.norm() / feed + 0.2) * 1e9) as u64;
            Ok(())
        }
        fn stop(&mut self) -> Result<(), Never> {
            Ok(())
        }
    }

    #[test]
    fn a_jogging_machine_is_registered_to_the_true_transform() {
        let truth = RobotFromWorld::new(
            Rotation3::from_axis_angle(&Unit::new_normalize(Vector3::new(0.1, 0.0, 1.0)), 0.6),
            Vector3::new(0.1, 0.2, -0.9),
        );
        let clock = ManualClock::new(1_000_000_000);
        let machine = RefCell::new(Machine {
            clock: &clock,
            goal: Vector3::new(0.01, 0.02, 0.0),
            from: Vector3::new(0.01, 0.02, 0.0),
            start_ns: 0,
            end_ns: 0,
        });
        let mut runner = LoopRunner::new(&clock, LoopConfig { rate_hz: 50.0 }).unwrap();
        let stop = AtomicBool::new(false);
        let mut k = 0u64;
        // The camera sees the tip where the machine was 8 ms ago, with ±50 µm noise.
        let vision = || {
            k += 1;
            let e = clock.now_ns() - 8_000_000;
            let p = machine.borrow().at(e);
            let n = 5e-5 * ((k as f64 * 12.9898).sin() * 43758.545).fract();
            Ok(Some((e, truth.world_point(&p) + Vector3::repeat(n))))
        };
        let lo = Vector3::new(0.0, 0.0, -0.1);
        let hi = Vector3::new(0.3, 0.3, 0.0);
        let plan = plan_for(&lo, &hi, 30.0);
        let mut m = MachineRef(&machine);
        let mut rig = JogRegistrationRig::new(
            &mut runner,
            &mut m,
            vision,
            JogSettings {
                feed_m_s: 0.02,
                max_step_m: 0.02,
                tolerance_m: 5e-5,
                status_interval_ns: 50_000_000,
            },
            &stop,
        );
        let reg = registration::run(&mut rig, &plan, 0.02).unwrap();
        // Jogs of at most 20 mm: the 120 mm edges take several.
        assert!(rig.jogs() > 8, "{} jogs", rig.jogs());
        assert!(reg.transform.rotation_error_rad(&truth).to_degrees() < 0.05);
        let c = truth.world_point(&((lo + hi) / 2.0));
        assert!(
            reg.transform.error_at_m(&truth, &c) < 1e-4,
            "{:?}",
            reg.transform
        );
        assert!(reg.rms_m < 1e-4);
        // Every corner is inside the workspace.
        for p in plan.targets_robot_m() {
            assert!((0..3).all(|i| p[i] > lo[i] && p[i] < hi[i]));
        }
    }

    /// The machine behind a `RefCell`, so the vision closure can read where it is.
    struct MachineRef<'a, 'c>(&'a RefCell<Machine<'c>>);

    impl JogMachine for MachineRef<'_, '_> {
        type Error = Never;
        fn status(&mut self) -> Result<MachineStatus, Never> {
            self.0.borrow_mut().status()
        }
        fn jog(&mut self, d: &Vector3<f64>, feed: f64) -> Result<(), Never> {
            self.0.borrow_mut().jog(d, feed)
        }
        fn stop(&mut self) -> Result<(), Never> {
            Ok(())
        }
    }
}

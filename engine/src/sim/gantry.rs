//! The gantry entity (`kind = "gantry"`): a [`CartesianRobot`] standing somewhere in the
//! mocap volume, with its **own** 50 Hz [`CartesianServo`] on its encoders (the robot
//! controller), following the tip references ([`COMMAND_TIP_REFERENCE`], robot frame) that
//! the servo host sends over the link. A tool plate of markers at the tip lets the
//! cameras measure the tip's 6-DoF pose.
//!
//! Frames: `p_world = r_world_robot · p_robot + t_world_robot`. The robot's axes are its
//! frame's axes (a Cartesian robot only translates), so the tool plate's frame is the
//! robot frame shifted to the tip: `p_robot = tip_robot − tip_in_plate + p_plate`.
//!
//! The robot controller, as industrial ones do:
//! - with no reference yet, it holds where its encoders are;
//! - between two references it runs the latest one forward by its velocity
//!   (`p + v · age`, for at most [`EXTRAPOLATE_MAX_S`]; past that the set-point stops
//!   there with no feed-forward), so a 50 Hz command stream gives a smooth set-point;
//! - when no command arrived for `link_timeout_s` (0.5 s by default), it holds at the
//!   encoder position of that moment, counts a link timeout, and resumes on the next
//!   command.
//!
//! Truth (`EntityTruth`): `position_m` = tip (world), `velocity_m_s` = tip velocity
//! (world), `quaternion_wxyz` = `r_world_robot` (= the tool plate's attitude), and
//! `extra`:
//!
//! | index | value |
//! |---|---|
//! | 0..3 | true axis positions q, m |
//! | 3..6 | encoder readings (counts × resolution), m — what the controller reports |
//! | 6..9 | the controller's current tip set-point, robot frame, m |
//! | 9 | tip references received |
//! | 10 | link timeouts (holds entered for lack of commands) |
//! | 11 | 1 while holding (no reference yet, or timed out), else 0 |

use nalgebra::{Rotation3, UnitQuaternion, Vector3};
use ocellus_control::cartesian::{
    CartesianCommand, CartesianRobot, CartesianServo, CartesianServoConfig, forward_kinematics,
};
use ocellus_control::plant::Plant;
use ocellus_control::trajectory::Reference;

use crate::rig::MarkerColour;
use crate::rig::sim::GantrySettings;
use crate::sim::SimError;
use crate::sim::link::{COMMAND_TIP_REFERENCE, decode_command};
use crate::sim::world::{ENTITY_GANTRY, SimEntity};
use crate::wire::sim::{
    EntityTruth, SIM_COLOUR_RED, SIM_COLOUR_WHITE, SimCommandMessage, SimMarker,
};

/// Longest time the controller runs a reference forward by its velocity, s: 50 ms, two
/// and a half periods of a 50 Hz command stream (one late command is bridged; a stream
/// that stopped is not extrapolated into the distance).
pub const EXTRAPOLATE_MAX_S: f64 = 0.05;

/// `extra` index of the first true axis position.
pub const EXTRA_AXIS_M: usize = 0;
/// `extra` index of the first encoder reading.
pub const EXTRA_ENCODER_M: usize = 3;
/// `extra` index of the first set-point coordinate.
pub const EXTRA_SETPOINT_M: usize = 6;
/// `extra` index of the references-received counter.
pub const EXTRA_COMMANDS: usize = 9;
/// `extra` index of the link-timeout counter.
pub const EXTRA_LINK_TIMEOUTS: usize = 10;
/// `extra` index of the holding flag.
pub const EXTRA_HOLDING: usize = 11;

/// Where the controller's set-point comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Setpoint {
    /// Holding this tip position (robot frame): no reference yet, or the link timed out.
    Hold(Vector3<f64>),
    /// Following a reference received at `received_ns`.
    Follow {
        reference: Reference,
        received_ns: u64,
    },
}

/// The gantry entity (see the module docs).
#[derive(Debug, Clone)]
pub struct GantryEntity {
    robot: CartesianRobot,
    servo: CartesianServo,
    r_world_robot: Rotation3<f64>,
    q_world_robot: UnitQuaternion<f64>,
    t_world_robot: Vector3<f64>,
    /// `p_plate − tip_in_plate` per marker: added to the tip (robot frame).
    marker_offsets_m: Vec<Vector3<f64>>,
    marker_radius_m: f64,
    colour: u32,
    servo_period_s: f64,
    since_servo_s: f64,
    link_timeout_ns: u64,
    setpoint: Setpoint,
    last_command_ns: Option<u64>,
    command: CartesianCommand,
    current_setpoint_m: Vector3<f64>,
    commands: u64,
    link_timeouts: u64,
    t_ns: u64,
}

impl GantryEntity {
    /// A gantry from validated settings, its clock at `start_ns`.
    pub fn new(s: &GantrySettings, start_ns: u64) -> Result<Self, SimError> {
        s.validate()
            .map_err(|(field, reason)| SimError::Settings { field, reason })?;
        let bad = |field: &str, e: ocellus_control::ControlError| SimError::Settings {
            field: field.to_owned(),
            reason: e.to_string(),
        };
        let tool = Vector3::from(s.tool_offset_m);
        let robot =
            CartesianRobot::new([s.axis_params(); 3], tool, Vector3::from(s.start_axes_m()))
                .map_err(|e| bad("axis", e))?;
        let mut servo_cfg = CartesianServoConfig {
            tool_offset_m: s.tool_offset_m,
            ..CartesianServoConfig::default()
        };
        servo_cfg.axis_pi.output_max = s.axis_params().max_velocity_m_s;
        servo_cfg.axis_pi.output_min = -s.axis_params().max_velocity_m_s;
        let servo = CartesianServo::new(servo_cfg).map_err(|e| bad("servo", e))?;
        let tip_in_plate = Vector3::from(s.tip_in_plate_m);
        let r_world_robot = s.r_world_robot();
        let hold = forward_kinematics(&robot.encoder_positions_m(), &tool);
        Ok(GantryEntity {
            q_world_robot: UnitQuaternion::from_rotation_matrix(&r_world_robot),
            r_world_robot,
            t_world_robot: Vector3::from(s.t_world_robot_m),
            marker_offsets_m: s
                .plate_markers_m
                .iter()
                .map(|m| Vector3::from(*m) - tip_in_plate)
                .collect(),
            marker_radius_m: s.marker_radius_m,
            colour: match s.colour {
                MarkerColour::White => SIM_COLOUR_WHITE,
                MarkerColour::Red => SIM_COLOUR_RED,
            },
            servo_period_s: 1.0 / s.servo_rate_hz,
            // The first servo step runs at the first world step.
            since_servo_s: 1.0 / s.servo_rate_hz,
            link_timeout_ns: (s.link_timeout_s * 1e9) as u64,
            setpoint: Setpoint::Hold(hold),
            last_command_ns: None,
            command: CartesianCommand::default(),
            current_setpoint_m: hold,
            commands: 0,
            link_timeouts: 0,
            robot,
            servo,
            t_ns: start_ns,
        })
    }

    /// The robot plant (true state).
    pub fn robot(&self) -> &CartesianRobot {
        &self.robot
    }

    /// Tip, world frame, m.
    pub fn tip_world_m(&self) -> Vector3<f64> {
        self.r_world_robot * self.robot.tip_position_m() + self.t_world_robot
    }

    /// Link timeouts so far.
    pub fn link_timeouts(&self) -> u64 {
        self.link_timeouts
    }

    /// Whether the controller is holding (no reference yet, or the link timed out).
    pub fn holding(&self) -> bool {
        matches!(self.setpoint, Setpoint::Hold(_))
    }

    fn encoder_tip_m(&self) -> Vector3<f64> {
        forward_kinematics(
            &self.robot.encoder_positions_m(),
            &self.robot.tool_offset_m(),
        )
    }

    /// One step of the robot's own controller at time `t_ns`.
    fn servo_step(&mut self, t_ns: u64) {
        if let (Setpoint::Follow { .. }, Some(last)) = (self.setpoint, self.last_command_ns)
            && t_ns.saturating_sub(last) > self.link_timeout_ns
        {
            let hold = self.encoder_tip_m();
            self.setpoint = Setpoint::Hold(hold);
            self.link_timeouts += 1;
            self.servo.reset();
            tracing::warn!(
                timeout_s = self.link_timeout_ns as f64 * 1e-9,
                "gantry: no command within the link timeout, holding on the encoders"
            );
        }
        let target = match self.setpoint {
            Setpoint::Hold(p) => Reference {
                position_m: p,
                velocity_m_s: Vector3::zeros(),
            },
            Setpoint::Follow {
                reference,
                received_ns,
            } => {
                let age_s = t_ns.saturating_sub(received_ns) as f64 * 1e-9;
                if age_s <= EXTRAPOLATE_MAX_S {
                    Reference {
                        position_m: reference.position_m + reference.velocity_m_s * age_s,
                        velocity_m_s: reference.velocity_m_s,
                    }
                } else {
                    Reference {
                        position_m: reference.position_m
                            + reference.velocity_m_s * EXTRAPOLATE_MAX_S,
                        velocity_m_s: Vector3::zeros(),
                    }
                }
            }
        };
        self.current_setpoint_m = target.position_m;
        let encoders = self.robot.encoder_positions_m();
        self.command = self.servo.step(&target, &encoders, self.servo_period_s);
    }
}

impl SimEntity for GantryEntity {
    fn kind(&self) -> u32 {
        ENTITY_GANTRY
    }

    fn apply(&mut self, now_ns: u64, command: &SimCommandMessage) -> Result<(), SimError> {
        if command.kind != COMMAND_TIP_REFERENCE {
            return Err(SimError::Command {
                entity: command.entity,
                reason: format!(
                    "a gantry takes tip references (kind {COMMAND_TIP_REFERENCE}), not kind {}",
                    command.kind
                ),
            });
        }
        let reference = decode_command::<Reference>(command)?;
        if self.link_timeouts > 0 && self.holding() {
            tracing::warn!("gantry: commands again, leaving the hold");
        }
        self.setpoint = Setpoint::Follow {
            reference,
            received_ns: now_ns,
        };
        self.last_command_ns = Some(now_ns);
        self.commands += 1;
        Ok(())
    }

    fn step(&mut self, t_ns: u64, dt_s: f64) {
        self.since_servo_s += dt_s;
        if self.since_servo_s >= self.servo_period_s - 1e-9 {
            // A world that stalled runs one servo step, not a burst of them.
            self.since_servo_s =
                (self.since_servo_s - self.servo_period_s).clamp(0.0, self.servo_period_s);
            self.servo_step(t_ns);
        }
        self.robot.advance(&self.command, dt_s);
        self.t_ns = t_ns;
    }

    fn markers(&self, index: u32, out: &mut dyn FnMut(SimMarker)) {
        let tip = self.robot.tip_position_m();
        for m in &self.marker_offsets_m {
            let p = self.r_world_robot * (tip + m) + self.t_world_robot;
            out(SimMarker {
                position_m: p.into(),
                radius_m: self.marker_radius_m,
                entity: index,
                colour: self.colour,
            });
        }
    }

    fn truth(&self, out: &mut EntityTruth) {
        out.kind = ENTITY_GANTRY;
        out.position_m = self.tip_world_m().into();
        out.velocity_m_s = (self.r_world_robot * self.robot.axis_velocities_m_s()).into();
        let q = self.q_world_robot.quaternion();
        out.quaternion_wxyz = [q.w, q.i, q.j, q.k];
        let e = &mut out.extra;
        let axes = self.robot.axis_positions_m();
        let enc = self.robot.encoder_positions_m();
        for i in 0..3 {
            e[EXTRA_AXIS_M + i] = axes[i];
            e[EXTRA_ENCODER_M + i] = enc[i];
            e[EXTRA_SETPOINT_M + i] = self.current_setpoint_m[i];
        }
        e[EXTRA_COMMANDS] = self.commands as f64;
        e[EXTRA_LINK_TIMEOUTS] = self.link_timeouts as f64;
        e[EXTRA_HOLDING] = if self.holding() { 1.0 } else { 0.0 };
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::sim::{DEFAULT_PLATE_MARKERS_M, DEFAULT_TIP_IN_PLATE_M};
    use crate::sim::link::SimCommand;
    use crate::wire::sim::SIM_COMMAND_VALUES;

    const MS: u64 = 1_000_000;

    fn settings() -> GantrySettings {
        GantrySettings::new([0.0, 0.0, 0.5], [-0.3, -0.2, 0.75])
    }

    fn reference_msg(p: [f64; 3], v: [f64; 3]) -> SimCommandMessage {
        let r = Reference {
            position_m: Vector3::from(p),
            velocity_m_s: Vector3::from(v),
        };
        let mut values = [0.0; SIM_COMMAND_VALUES];
        r.encode(&mut values);
        SimCommandMessage {
            kind: COMMAND_TIP_REFERENCE,
            entity: 1,
            values,
            ..Default::default()
        }
    }

    /// Runs the entity in 1 ms steps from `*t` for `ms` milliseconds.
    fn run(g: &mut GantryEntity, t: &mut u64, ms: u64) {
        for _ in 0..ms {
            *t += MS;
            g.step(*t, 0.001);
        }
    }

    #[test]
    fn follows_a_reference_on_its_encoders_and_markers_move_with_the_tip() {
        let mut g = GantryEntity::new(&settings(), 0).unwrap();
        let mut t = 0;
        let goal = [0.30, 0.20, 0.27];
        g.apply(t, &reference_msg(goal, [0.0; 3])).unwrap();
        // Keep the link alive at 50 Hz, as the servo host does.
        for _ in 0..100 {
            run(&mut g, &mut t, 20);
            g.apply(t, &reference_msg(goal, [0.0; 3])).unwrap();
        }
        let tip = g.robot().tip_position_m();
        assert!(
            (tip - Vector3::from(goal)).norm() < 5e-5,
            "tip {tip} vs {goal:?}"
        );
        let mut truth = EntityTruth::default();
        g.truth(&mut truth);
        let r = Rotation3::new(Vector3::new(0.0, 0.0, 0.5));
        let world = r * Vector3::from(goal) + Vector3::new(-0.3, -0.2, 0.75);
        assert!((Vector3::from(truth.position_m) - world).norm() < 5e-5);
        assert_eq!(truth.kind, ENTITY_GANTRY);
        assert_eq!(truth.extra[EXTRA_COMMANDS], 101.0);
        assert_eq!(truth.extra[EXTRA_HOLDING], 0.0);
        // Encoders quantise to 10 µm and floor.
        for i in 0..3 {
            let q = truth.extra[EXTRA_AXIS_M + i];
            let e = truth.extra[EXTRA_ENCODER_M + i];
            assert!(
                e <= q + 1e-12 && q - e < 1e-5 + 1e-12,
                "axis {i}: {q} vs {e}"
            );
        }
        // Markers: the plate in the world, rigidly at the tip.
        let mut markers = Vec::new();
        g.markers(1, &mut |m| markers.push(m));
        assert_eq!(markers.len(), 4);
        for (m, p) in markers.iter().zip(DEFAULT_PLATE_MARKERS_M) {
            let expect = r
                * (Vector3::from(goal) + Vector3::from(p) - Vector3::from(DEFAULT_TIP_IN_PLATE_M))
                + Vector3::new(-0.3, -0.2, 0.75);
            assert!((Vector3::from(m.position_m) - expect).norm() < 5e-5);
            assert_eq!(m.entity, 1);
        }
    }

    #[test]
    fn holds_without_a_reference_and_after_the_link_times_out() {
        let mut g = GantryEntity::new(&settings(), 0).unwrap();
        let start = g.robot().tip_position_m();
        let mut t = 0;
        run(&mut g, &mut t, 1000);
        assert!((g.robot().tip_position_m() - start).norm() < 2e-5);
        assert!(g.holding());
        assert_eq!(g.link_timeouts(), 0);
        // A reference moving at 0.1 m/s along x, sent once: the set-point runs forward for
        // at most EXTRAPOLATE_MAX_S, then stops; after 0.5 s the controller holds.
        g.apply(t, &reference_msg([0.25, 0.25, 0.25], [0.1, 0.0, 0.0]))
            .unwrap();
        run(&mut g, &mut t, 400);
        assert!(!g.holding());
        let tip = g.robot().tip_position_m();
        assert!(
            (tip[0] - (0.25 + 0.1 * EXTRAPOLATE_MAX_S)).abs() < 2e-3,
            "tip {tip}"
        );
        run(&mut g, &mut t, 200);
        assert!(g.holding());
        assert_eq!(g.link_timeouts(), 1);
        let held = g.robot().tip_position_m();
        run(&mut g, &mut t, 1000);
        assert!((g.robot().tip_position_m() - held).norm() < 1e-4);
        let mut truth = EntityTruth::default();
        g.truth(&mut truth);
        assert_eq!(truth.extra[EXTRA_LINK_TIMEOUTS], 1.0);
        assert_eq!(truth.extra[EXTRA_HOLDING], 1.0);
        // The next command resumes.
        g.apply(t, &reference_msg([0.2, 0.2, 0.2], [0.0; 3]))
            .unwrap();
        assert!(!g.holding());
    }

    #[test]
    fn refuses_other_kinds_and_non_finite_values() {
        let mut g = GantryEntity::new(&settings(), 0).unwrap();
        let mut msg = reference_msg([0.1, 0.1, 0.1], [0.0; 3]);
        msg.kind = crate::sim::link::COMMAND_ATTITUDE;
        assert!(g.apply(0, &msg).is_err());
        let mut msg = reference_msg([0.1, 0.1, 0.1], [0.0; 3]);
        msg.values[4] = f64::NAN;
        let e = g.apply(0, &msg).unwrap_err().to_string();
        assert!(e.contains("not finite"), "{e}");
        assert!(g.holding());
    }

    #[test]
    fn bad_settings_name_the_field() {
        type Mutation = fn(&mut GantrySettings);
        let cases: [(Mutation, &str); 6] = [
            (|s| s.t_world_robot_m[1] = f64::NAN, "t_world_robot_m"),
            (
                |s| s.rotation_world_robot = [4.0, 0.0, 0.0],
                "rotation_world_robot",
            ),
            (|s| s.start_m = Some([0.1, 0.9, 0.1]), "start_m"),
            (|s| s.plate_markers_m.truncate(2), "plate_markers_m"),
            (|s| s.link_timeout_s = 0.0, "link_timeout_s"),
            (|s| s.servo_rate_hz = 5000.0, "servo_rate_hz"),
        ];
        for (mutate, field) in cases {
            let mut s = settings();
            mutate(&mut s);
            let (f, reason) = s.validate().unwrap_err();
            assert_eq!(f, field, "{reason}");
            assert!(GantryEntity::new(&s, 0).is_err());
        }
        assert!(settings().validate().is_ok());
    }

    #[test]
    fn parses_from_toml_with_defaults() {
        let s: crate::rig::sim::EntitySettings = toml::from_str(
            "kind = \"gantry\"\nt_world_robot_m = [-0.25, -0.25, 0.75]\nrotation_world_robot = [0.0, 0.0, 0.3]\n",
        )
        .unwrap();
        let crate::rig::sim::EntitySettings::Gantry(g) = s else {
            panic!("not a gantry: {s:?}");
        };
        assert_eq!(g.plate_markers_m.len(), 4);
        assert_eq!(g.start_axes_m(), [0.25; 3]);
        assert!(g.validate().is_ok());
    }
}

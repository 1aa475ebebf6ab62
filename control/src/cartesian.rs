//! Cartesian (gantry) robot plant: three independent linear axes, each a motor and
//! carriage with a velocity-mode drive, friction, limits and a quantising encoder.
//!
//! Per axis, integrated at a fixed 1 kHz with semi-implicit Euler whatever the control
//! rate (see [`Plant`]):
//!
//! ```text
//! v_cmd  = clamp(command, ±max_velocity)
//! F      = clamp(k_drive · (v_cmd − v) + k_i ∫(v_cmd − v), ±max_force)   drive's PI velocity loop
//! m · a  = F − b · v − F_c · sign(v)                        viscous + Coulomb friction
//! a      = clamp(a, ±max_accel)
//! ```
//!
//! with stiction (the carriage stays put while `|F| ≤ F_c`), hard travel stops, and an
//! encoder reading `floor(x / resolution)` counts. The drive runs a fast velocity loop,
//! as real servo drives do; the 50 Hz position servo ([`CartesianServo`], PI on the
//! encoders) closes around it. The tip is `q + tool_offset` ([`forward_kinematics`]).

use nalgebra::Vector3;

use crate::error::{ControlError, finite, positive};
use crate::pid::{AntiWindup, Pid, PidConfig};
use crate::plant::{Plant, take_steps};
use crate::trajectory::Reference;

/// Internal integration step of the gantry: 1 kHz.
pub const CARTESIAN_STEP_S: f64 = 0.001;

/// Below this speed (1 µm/s) a carriage whose drive force does not exceed the Coulomb
/// force sticks (Karnopp's stick–slip model).
const STICTION_VELOCITY_M_S: f64 = 1.0e-6;

/// Parameters of one axis (motor + lead screw + carriage), SI units.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AxisParams {
    /// Moving mass including the motor's reflected rotor inertia, kg.
    pub mass_kg: f64,
    /// Viscous friction coefficient, N·s/m.
    pub viscous_n_s_per_m: f64,
    /// Coulomb (dry) friction force, N; also the breakaway force.
    pub coulomb_n: f64,
    /// Proportional gain of the drive's internal velocity loop, N·s/m.
    pub drive_gain_n_s_per_m: f64,
    /// Integral gain of the drive's velocity loop, N/m (removes the friction-induced
    /// velocity error; its state is clamped to the force limit).
    pub drive_integral_n_per_m: f64,
    /// Drive force (current) limit, N.
    pub max_force_n: f64,
    /// Speed limit, m/s.
    pub max_velocity_m_s: f64,
    /// Acceleration limit, m/s².
    pub max_accel_m_s2: f64,
    /// Encoder resolution, m per count.
    pub encoder_resolution_m: f64,
    /// Lower travel stop, m.
    pub travel_min_m: f64,
    /// Upper travel stop, m.
    pub travel_max_m: f64,
}

impl Default for AxisParams {
    /// A small lab gantry axis: 2 kg moving mass (1.5 kg carriage + reflected NEMA-23
    /// rotor through a 10 mm-lead screw), light friction (5 N·s/m, 2 N), a PI drive loop of
    /// ~32 Hz bandwidth (400 N·s/m on 2 kg, integral 8000 N/m: overdamped), 100 N peak force, 0.5 m/s, 5 m/s², 10 µm per
    /// count (1000 counts/rev on the 10 mm lead), 0–0.5 m travel.
    fn default() -> Self {
        Self {
            mass_kg: 2.0,
            viscous_n_s_per_m: 5.0,
            coulomb_n: 2.0,
            drive_gain_n_s_per_m: 400.0,
            drive_integral_n_per_m: 8000.0,
            max_force_n: 100.0,
            max_velocity_m_s: 0.5,
            max_accel_m_s2: 5.0,
            encoder_resolution_m: 1.0e-5,
            travel_min_m: 0.0,
            travel_max_m: 0.5,
        }
    }
}

impl AxisParams {
    /// Checks every parameter and that the drive loop is stable at the 1 kHz step.
    pub fn validate(&self) -> Result<(), ControlError> {
        const C: &str = "AxisParams";
        positive(C, "mass_kg", self.mass_kg)?;
        crate::error::non_negative(C, "viscous_n_s_per_m", self.viscous_n_s_per_m)?;
        crate::error::non_negative(C, "coulomb_n", self.coulomb_n)?;
        positive(C, "drive_gain_n_s_per_m", self.drive_gain_n_s_per_m)?;
        crate::error::non_negative(C, "drive_integral_n_per_m", self.drive_integral_n_per_m)?;
        positive(C, "max_force_n", self.max_force_n)?;
        positive(C, "max_velocity_m_s", self.max_velocity_m_s)?;
        positive(C, "max_accel_m_s2", self.max_accel_m_s2)?;
        positive(C, "encoder_resolution_m", self.encoder_resolution_m)?;
        finite(C, "travel_min_m", self.travel_min_m)?;
        finite(C, "travel_max_m", self.travel_max_m)?;
        if self.travel_min_m >= self.travel_max_m {
            return Err(ControlError::InvalidConfig {
                config: C,
                field: "travel_min_m",
                value: self.travel_min_m,
                reason: "must be < travel_max_m",
            });
        }
        let stiffness =
            (self.drive_gain_n_s_per_m + self.viscous_n_s_per_m) * CARTESIAN_STEP_S / self.mass_kg;
        if stiffness >= 1.0 {
            return Err(ControlError::InvalidConfig {
                config: C,
                field: "drive_gain_n_s_per_m",
                value: self.drive_gain_n_s_per_m,
                reason: "(gain + viscous) · 1 ms / mass must be < 1 for the 1 kHz integrator",
            });
        }
        Ok(())
    }
}

/// State of one axis.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AxisState {
    /// True position, m.
    pub position_m: f64,
    /// True velocity, m/s.
    pub velocity_m_s: f64,
}

#[derive(Debug, Clone)]
struct Axis {
    p: AxisParams,
    s: AxisState,
    /// The drive's velocity-loop integral, N.
    drive_i_n: f64,
}

impl Axis {
    fn step(&mut self, v_cmd: f64, h: f64) {
        let p = &self.p;
        let v = self.s.velocity_m_s;
        let v_cmd = if v_cmd.is_finite() {
            v_cmd.clamp(-p.max_velocity_m_s, p.max_velocity_m_s)
        } else {
            0.0
        };
        let ev = v_cmd - v;
        let f_drive =
            (p.drive_gain_n_s_per_m * ev + self.drive_i_n).clamp(-p.max_force_n, p.max_force_n);
        self.drive_i_n = (self.drive_i_n + p.drive_integral_n_per_m * ev * h)
            .clamp(-p.max_force_n, p.max_force_n);
        let v_new = if v.abs() < STICTION_VELOCITY_M_S && f_drive.abs() <= p.coulomb_n {
            0.0 // stiction
        } else {
            let dir = if v != 0.0 {
                v.signum()
            } else {
                f_drive.signum()
            };
            let a = ((f_drive - p.viscous_n_s_per_m * v - p.coulomb_n * dir) / p.mass_kg)
                .clamp(-p.max_accel_m_s2, p.max_accel_m_s2);
            let v_new = v + a * h;
            // Friction cannot reverse the motion: it stops it.
            if v != 0.0 && v_new * v < 0.0 && f_drive.abs() <= p.coulomb_n {
                0.0
            } else {
                v_new.clamp(-p.max_velocity_m_s, p.max_velocity_m_s)
            }
        };
        let mut x = self.s.position_m + v_new * h;
        let mut v_out = v_new;
        if x <= p.travel_min_m {
            x = p.travel_min_m;
            v_out = v_out.max(0.0);
        } else if x >= p.travel_max_m {
            x = p.travel_max_m;
            v_out = v_out.min(0.0);
        }
        self.s = AxisState {
            position_m: x,
            velocity_m_s: v_out,
        };
    }

    fn encoder_counts(&self) -> i64 {
        (self.s.position_m / self.p.encoder_resolution_m).floor() as i64
    }
}

/// Command to the gantry: a velocity set-point per axis (x, y, z), m/s.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct CartesianCommand {
    /// Axis velocity commands, m/s.
    pub axis_velocity_m_s: Vector3<f64>,
}

/// End tip in the robot frame: `tip = q + tool_offset` (axes are orthogonal and aligned
/// with the robot frame, so the kinematics is a translation).
pub fn forward_kinematics(
    axis_positions_m: &Vector3<f64>,
    tool_offset_m: &Vector3<f64>,
) -> Vector3<f64> {
    axis_positions_m + tool_offset_m
}

/// Axis positions that put the tip at `tip_m`: `q = tip − tool_offset`.
pub fn inverse_kinematics(tip_m: &Vector3<f64>, tool_offset_m: &Vector3<f64>) -> Vector3<f64> {
    tip_m - tool_offset_m
}

/// The three-axis gantry plant.
#[derive(Debug, Clone)]
pub struct CartesianRobot {
    axes: [Axis; 3],
    tool_offset_m: Vector3<f64>,
    time_s: f64,
    pending_s: f64,
}

impl CartesianRobot {
    /// A gantry with the given axes (x, y, z) and tool offset, axes at `start_m`
    /// (clamped into travel).
    pub fn new(
        axes: [AxisParams; 3],
        tool_offset_m: Vector3<f64>,
        start_m: Vector3<f64>,
    ) -> Result<Self, ControlError> {
        for a in &axes {
            a.validate()?;
        }
        for i in 0..3 {
            finite("CartesianRobot", "tool_offset_m", tool_offset_m[i])?;
            finite("CartesianRobot", "start_m", start_m[i])?;
        }
        let mk = |i: usize| Axis {
            p: axes[i],
            s: AxisState {
                position_m: start_m[i].clamp(axes[i].travel_min_m, axes[i].travel_max_m),
                velocity_m_s: 0.0,
            },
            drive_i_n: 0.0,
        };
        Ok(Self {
            axes: [mk(0), mk(1), mk(2)],
            tool_offset_m,
            time_s: 0.0,
            pending_s: 0.0,
        })
    }

    /// True axis positions, m.
    pub fn axis_positions_m(&self) -> Vector3<f64> {
        Vector3::new(
            self.axes[0].s.position_m,
            self.axes[1].s.position_m,
            self.axes[2].s.position_m,
        )
    }

    /// True axis velocities, m/s.
    pub fn axis_velocities_m_s(&self) -> Vector3<f64> {
        Vector3::new(
            self.axes[0].s.velocity_m_s,
            self.axes[1].s.velocity_m_s,
            self.axes[2].s.velocity_m_s,
        )
    }

    /// Raw encoder counts.
    pub fn encoder_counts(&self) -> [i64; 3] {
        [
            self.axes[0].encoder_counts(),
            self.axes[1].encoder_counts(),
            self.axes[2].encoder_counts(),
        ]
    }

    /// Encoder readings converted to metres (quantised).
    pub fn encoder_positions_m(&self) -> Vector3<f64> {
        let c = self.encoder_counts();
        Vector3::new(
            c[0] as f64 * self.axes[0].p.encoder_resolution_m,
            c[1] as f64 * self.axes[1].p.encoder_resolution_m,
            c[2] as f64 * self.axes[2].p.encoder_resolution_m,
        )
    }

    /// True end-tip position in the robot frame, m.
    pub fn tip_position_m(&self) -> Vector3<f64> {
        forward_kinematics(&self.axis_positions_m(), &self.tool_offset_m)
    }

    /// The tool offset, m.
    pub fn tool_offset_m(&self) -> Vector3<f64> {
        self.tool_offset_m
    }

    /// Parameters of axis `i` (0 = x, 1 = y, 2 = z; out-of-range gives z).
    pub fn axis_params(&self, i: usize) -> &AxisParams {
        &self.axes[i.min(2)].p
    }
}

impl Plant for CartesianRobot {
    type Command = CartesianCommand;

    fn advance(&mut self, command: &CartesianCommand, duration_s: f64) {
        let n = take_steps(&mut self.pending_s, duration_s, CARTESIAN_STEP_S);
        for _ in 0..n {
            for (i, axis) in self.axes.iter_mut().enumerate() {
                axis.step(command.axis_velocity_m_s[i], CARTESIAN_STEP_S);
            }
        }
        self.time_s += n as f64 * CARTESIAN_STEP_S;
    }

    fn time_s(&self) -> f64 {
        self.time_s
    }
}

/// Gains of the gantry's 50 Hz position servo (per axis, same on all three).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CartesianServoConfig {
    /// PI on position error (m) → velocity command (m/s); output limit is the speed limit.
    pub axis_pi: PidConfig,
    /// Tool offset used for inverse kinematics, m.
    pub tool_offset_m: [f64; 3],
}

impl Default for CartesianServoConfig {
    /// PI kp 8 /s, ki 0.5 /s² (the PI drive already removes friction offsets, so the
    /// integral only trims residual errors; integrating only within 2 mm of
    /// the target (integral separation) avoids the slow tail a PI has on an integrating plant), limited to the default axis speed 0.5 m/s: a position loop
    /// of ~1.3 Hz, well inside both the 50 Hz sample rate and the ~32 Hz drive loop,
    /// with clamping anti-windup against the speed limit.
    fn default() -> Self {
        Self {
            axis_pi: PidConfig {
                anti_windup: AntiWindup::Clamping,
                integral_zone: 0.002,
                ..PidConfig::pi(8.0, 0.5, AxisParams::default().max_velocity_m_s)
            },
            tool_offset_m: [0.0; 3],
        }
    }
}

/// The gantry's own position servo: PI on encoder position per axis, with velocity
/// feed-forward, producing axis velocity commands.
#[derive(Debug, Clone)]
pub struct CartesianServo {
    axes: [Pid; 3],
    tool_offset_m: Vector3<f64>,
}

impl CartesianServo {
    /// A servo with the given gains.
    pub fn new(cfg: CartesianServoConfig) -> Result<Self, ControlError> {
        let pid = Pid::new(cfg.axis_pi)?;
        for v in cfg.tool_offset_m {
            finite("CartesianServoConfig", "tool_offset_m", v)?;
        }
        Ok(Self {
            axes: [pid.clone(), pid.clone(), pid],
            tool_offset_m: Vector3::from(cfg.tool_offset_m),
        })
    }

    /// Clears the integrators (e.g. after a hold).
    pub fn reset(&mut self) {
        self.axes.iter_mut().for_each(Pid::reset);
    }

    /// One servo step: tip reference (robot frame) and encoder positions → command.
    pub fn step(
        &mut self,
        tip_reference: &Reference,
        encoder_positions_m: &Vector3<f64>,
        dt_s: f64,
    ) -> CartesianCommand {
        let q_ref = inverse_kinematics(&tip_reference.position_m, &self.tool_offset_m);
        let mut v = Vector3::zeros();
        for i in 0..3 {
            v[i] = self.axes[i]
                .step_terms(
                    q_ref[i],
                    encoder_positions_m[i],
                    tip_reference.velocity_m_s[i],
                    dt_s,
                )
                .output;
        }
        CartesianCommand {
            axis_velocity_m_s: v,
        }
    }

    /// A command that holds the axes where the encoders say they are (the gantry's safe
    /// action): zero velocity, integrators cleared so resuming is bumpless.
    pub fn hold(&mut self) -> CartesianCommand {
        self.reset();
        CartesianCommand::default()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robot(start: Vector3<f64>) -> CartesianRobot {
        CartesianRobot::new(
            [AxisParams::default(); 3],
            Vector3::new(0.0, 0.0, -0.05),
            start,
        )
        .unwrap()
    }

    #[test]
    fn kinematics_round_trip() {
        let off = Vector3::new(0.01, -0.02, 0.1);
        let q = Vector3::new(0.1, 0.2, 0.3);
        let tip = forward_kinematics(&q, &off);
        assert!((tip - Vector3::new(0.11, 0.18, 0.4)).norm() < 1e-15);
        assert!((inverse_kinematics(&tip, &off) - q).norm() < 1e-15);
    }

    #[test]
    fn stiction_holds_against_small_command_and_encoder_quantises() {
        // 2 N Coulomb; with the drive integral off, a 4 mm/s command gives 1.6 N < 2 N:
        // no motion. With it on, force builds up until the carriage breaks away.
        let p = AxisParams {
            drive_integral_n_per_m: 0.0,
            ..AxisParams::default()
        };
        let mut r =
            CartesianRobot::new([p; 3], Vector3::zeros(), Vector3::new(0.1, 0.1, 0.1)).unwrap();
        r.advance(
            &CartesianCommand {
                axis_velocity_m_s: Vector3::new(0.004, 0.0, 0.0),
            },
            1.0,
        );
        assert_eq!(r.axis_positions_m()[0], 0.1);
        let mut r = robot(Vector3::new(0.1, 0.1, 0.1));
        r.advance(
            &CartesianCommand {
                axis_velocity_m_s: Vector3::new(0.004, 0.0, 0.0),
            },
            1.0,
        );
        assert!(r.axis_positions_m()[0] > 0.1 + 0.002);
        let mut r = robot(Vector3::new(0.123_456_7, 0.1, 0.1));
        assert_eq!(r.encoder_counts()[0], 12_345);
        assert!((r.encoder_positions_m()[0] - 0.123_45).abs() < 1e-12);
        r.advance(&CartesianCommand::default(), 0.02);
        assert!((r.time_s() - 0.02).abs() < 1e-12);
    }

    #[test]
    fn velocity_and_travel_limits() {
        let mut r = robot(Vector3::new(0.1, 0.1, 0.1));
        r.advance(
            &CartesianCommand {
                axis_velocity_m_s: Vector3::new(10.0, -10.0, 0.0),
            },
            0.5,
        );
        let v = r.axis_velocities_m_s();
        assert!(v[0] <= 0.5 + 1e-12 && v[0] > 0.45, "{v}");
        r.advance(
            &CartesianCommand {
                axis_velocity_m_s: Vector3::new(10.0, -10.0, 0.0),
            },
            2.0,
        );
        assert_eq!(r.axis_positions_m()[0], 0.5);
        assert_eq!(r.axis_positions_m()[1], 0.0);
        // Acceleration limit: after 10 ms from rest, |v| ≤ 5 m/s² · 10 ms.
        let mut r = robot(Vector3::new(0.1, 0.1, 0.1));
        r.advance(
            &CartesianCommand {
                axis_velocity_m_s: Vector3::new(0.5, 0.0, 0.0),
            },
            0.01,
        );
        assert!(r.axis_velocities_m_s()[0] <= 0.05 + 1e-12);
    }

    #[test]
    fn rejects_bad_params() {
        let bad = AxisParams {
            mass_kg: 0.0,
            ..AxisParams::default()
        };
        assert!(CartesianRobot::new([bad; 3], Vector3::zeros(), Vector3::zeros()).is_err());
        let stiff = AxisParams {
            drive_gain_n_s_per_m: 5_000.0,
            ..AxisParams::default()
        };
        assert!(stiff.validate().is_err());
        let travel = AxisParams {
            travel_min_m: 1.0,
            ..AxisParams::default()
        };
        assert!(travel.validate().is_err());
    }
}

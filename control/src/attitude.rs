//! Inner attitude controller, as on the vehicle's own autopilot: takes
//! (roll, pitch, thrust, yaw rate) and produces rotor speed commands through the mixer.
//!
//! Attitude P (quaternion error, as PX4's `AttitudeControl`) → body-rate set-point
//! (limited) → rate PID per axis in angular-acceleration units → torque
//! `τ = I α + ω × I ω` → [`Mixer`]. Gains in acceleration units make them independent
//! of the vehicle's inertia.

use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use crate::error::{ControlError, positive};
use crate::mixer::Mixer;
use crate::pid::{AntiWindup, Pid, PidConfig};
use crate::quadrotor::{MotorCommand, QuadrotorParams, QuadrotorState};

/// What the outer loop (or a pilot, or MAVLink SET_ATTITUDE_TARGET) commands.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AttitudeCommand {
    /// Roll set-point about body x (FLU), rad.
    pub roll_rad: f64,
    /// Pitch set-point about body y (FLU; positive = nose down), rad.
    pub pitch_rad: f64,
    /// Yaw-rate set-point about world z (up), rad/s.
    pub yaw_rate_rad_s: f64,
    /// Collective thrust as a fraction of the maximum, `[0, 1]`.
    pub thrust: f64,
}

/// Gains and limits of the attitude controller.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AttitudeConfig {
    /// Roll/pitch attitude P gain, 1/s. Default 6.5: PX4 MC_ROLL_P / MC_PITCH_P.
    pub attitude_p: f64,
    /// Largest roll/pitch rate set-point, rad/s. Default 220°/s: PX4 MC_ROLLRATE_MAX.
    pub max_rate_rad_s: f64,
    /// Largest accepted roll/pitch set-point, rad. Default 60°.
    pub max_tilt_rad: f64,
    /// Roll/pitch rate PID → angular acceleration (rad/s²).
    pub rate_rp: PidConfig,
    /// Yaw rate PID → angular acceleration (rad/s²).
    pub rate_yaw: PidConfig,
}

impl Default for AttitudeConfig {
    /// Rate loop P 20 /s: crossover ~20 rad/s with ~60° phase margin against the
    /// Pelican's 25 ms down-lag; I 10 /s² trims offsets; D 0.1 s damps. Yaw P 8 /s.
    fn default() -> Self {
        let rate = |kp: f64, ki: f64, kd: f64, lim: f64| PidConfig {
            kp,
            ki,
            kd,
            derivative_filter_s: 0.005,
            output_min: -lim,
            output_max: lim,
            anti_windup: AntiWindup::Clamping,
            ..PidConfig::default()
        };
        Self {
            attitude_p: 6.5,
            max_rate_rad_s: 220f64.to_radians(),
            max_tilt_rad: 60f64.to_radians(),
            rate_rp: rate(20.0, 10.0, 0.1, 200.0),
            rate_yaw: rate(8.0, 2.0, 0.0, 20.0),
        }
    }
}

/// The attitude controller of one vehicle. `step` does not allocate.
#[derive(Debug, Clone)]
pub struct AttitudeController {
    cfg: AttitudeConfig,
    rate: [Pid; 3],
    mixer: Mixer,
    inertia: Matrix3<f64>,
    max_thrust_n: f64,
}

impl AttitudeController {
    /// A controller for the vehicle `params`.
    pub fn new(cfg: AttitudeConfig, params: &QuadrotorParams) -> Result<Self, ControlError> {
        positive("AttitudeConfig", "attitude_p", cfg.attitude_p)?;
        positive("AttitudeConfig", "max_rate_rad_s", cfg.max_rate_rad_s)?;
        positive("AttitudeConfig", "max_tilt_rad", cfg.max_tilt_rad)?;
        let rp = Pid::new(cfg.rate_rp)?;
        Ok(Self {
            cfg,
            rate: [rp.clone(), rp, Pid::new(cfg.rate_yaw)?],
            mixer: Mixer::new(params)?,
            inertia: Matrix3::from_diagonal(&Vector3::from(params.inertia_kg_m2)),
            max_thrust_n: params.max_collective_thrust_n(),
        })
    }

    /// Clears the rate integrators (e.g. on the ground).
    pub fn reset(&mut self) {
        self.rate.iter_mut().for_each(Pid::reset);
    }

    /// Body-rate set-point for `cmd` given the current attitude.
    pub fn rate_setpoint(
        &self,
        cmd: &AttitudeCommand,
        q_world_body: &UnitQuaternion<f64>,
    ) -> Vector3<f64> {
        let t = self.cfg.max_tilt_rad;
        let (_, _, yaw) = q_world_body.euler_angles();
        let q_d = UnitQuaternion::from_euler_angles(
            cmd.roll_rad.clamp(-t, t),
            cmd.pitch_rad.clamp(-t, t),
            yaw,
        );
        let mut e = (q_world_body.inverse() * q_d).into_inner();
        if e.w < 0.0 {
            e = -e;
        }
        let m = self.cfg.max_rate_rad_s;
        let k = 2.0 * self.cfg.attitude_p;
        Vector3::new(
            (k * e.i).clamp(-m, m),
            (k * e.j).clamp(-m, m),
            // yaw rate about world z, expressed in body z (exact when level)
            cmd.yaw_rate_rad_s.clamp(-m, m),
        )
    }

    /// One step at period `dt_s`: command and measured (onboard) state → rotor speeds.
    /// Non-finite commands are treated as level, zero thrust.
    pub fn step(
        &mut self,
        cmd: &AttitudeCommand,
        state: &QuadrotorState,
        dt_s: f64,
    ) -> MotorCommand {
        let finite = cmd.roll_rad.is_finite()
            && cmd.pitch_rad.is_finite()
            && cmd.yaw_rate_rad_s.is_finite()
            && cmd.thrust.is_finite();
        let cmd = if finite {
            *cmd
        } else {
            AttitudeCommand::default()
        };
        let sp = self.rate_setpoint(&cmd, &state.q_world_body);
        let w = state.rate_body_rad_s;
        let mut alpha = Vector3::zeros();
        for i in 0..3 {
            alpha[i] = self.rate[i].step(sp[i], w[i], dt_s);
        }
        let torque = self.inertia * alpha + w.cross(&(self.inertia * w));
        self.mixer
            .mix(cmd.thrust.clamp(0.0, 1.0) * self.max_thrust_n, &torque)
    }
}

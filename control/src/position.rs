//! Outer quadrotor position controller, PX4-style cascade (`mc_pos_control`):
//!
//! ```text
//! v_sp  = clamp(K_p (p_sp − p), v_max) + v_ff              position P
//! a_sp  = PID_vel(v_sp, v)                                 velocity PID (D on v), m/s²
//! f     = (a_sp + g ẑ) · hover/g                           normalised thrust vector
//! tilt(f) ≤ tilt_max,  |f| ∈ [thr_min, thr_max]
//! (roll, pitch) from f at the current yaw;  yaw_rate = K_yaw · wrap(ψ_sp − ψ)
//! ```
//!
//! It only runs on a watchdog-validated [`Measurement`]; for a [`SafeAction`] use
//! [`PositionController::safe_command`]. The hover-thrust estimate is the configured
//! hover thrust corrected by the z-velocity integrator: `ĥ = h (1 + I_z / g)`.

use nalgebra::Vector3;

use crate::attitude::AttitudeCommand;
use crate::error::{ControlError, positive};
use crate::frames::wrap_pi;
use crate::pid::{AntiWindup, Pid, PidConfig};
use crate::quadrotor::GRAVITY_M_S2;
use crate::trajectory::Reference;
use crate::watchdog::{Measurement, SafeAction};

/// Position-controller gains and limits. Defaults are PX4's (BACKGROUND.md and PX4
/// parameter reference), named per field.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PositionConfig {
    /// Horizontal position P, 1/s. PX4 MPC_XY_P 0.95.
    pub xy_p: f64,
    /// Vertical position P, 1/s. PX4 MPC_Z_P 1.0.
    pub z_p: f64,
    /// Horizontal velocity PID → m/s². PX4 MPC_XY_VEL_P/I/D_ACC 1.8/0.4/0.2.
    pub vel_xy: PidConfig,
    /// Vertical velocity PID → m/s². PX4 MPC_Z_VEL_P/I/D_ACC 4.0/2.0/0.
    pub vel_z: PidConfig,
    /// Yaw P, 1/s. PX4 MC_YAW_P 2.8.
    pub yaw_p: f64,
    /// Largest yaw-rate command, rad/s. PX4 MC_YAWRATE_MAX 200°/s.
    pub max_yaw_rate_rad_s: f64,
    /// Horizontal speed limit, m/s. PX4 MPC_XY_VEL_MAX 12.
    pub max_vel_xy_m_s: f64,
    /// Climb-rate limit, m/s. PX4 MPC_Z_VEL_MAX_UP 3.
    pub max_vel_up_m_s: f64,
    /// Descent-rate limit, m/s. PX4 MPC_Z_VEL_MAX_DN 1.
    pub max_vel_down_m_s: f64,
    /// Largest tilt, rad. PX4 MPC_TILTMAX_AIR 45°.
    pub max_tilt_rad: f64,
    /// Lowest thrust fraction. PX4 MPC_THR_MIN 0.12.
    pub thrust_min: f64,
    /// Highest thrust fraction. PX4 MPC_THR_MAX 1.0.
    pub thrust_max: f64,
    /// Hover thrust fraction. PX4 MPC_THR_HOVER 0.5; set it from the vehicle if known.
    pub hover_thrust: f64,
    /// Open-loop descent used by the landing safe action, m/s² of initial sink
    /// acceleration (thrust `ĥ (1 − a/g)` for 1 s, then `ĥ`: ≈ a m/s sink). Default 0.5.
    pub land_sink_accel_m_s2: f64,
}

impl Default for PositionConfig {
    fn default() -> Self {
        let vel = |kp: f64, ki: f64, kd: f64, lim: f64| PidConfig {
            kp,
            ki,
            kd,
            // 0.04 s: two 50 Hz periods of smoothing on the velocity derivative.
            derivative_filter_s: 0.04,
            output_min: -lim,
            output_max: lim,
            anti_windup: AntiWindup::Clamping,
            ..PidConfig::default()
        };
        Self {
            xy_p: 0.95,
            z_p: 1.0,
            vel_xy: vel(1.8, 0.4, 0.2, GRAVITY_M_S2),
            vel_z: vel(4.0, 2.0, 0.0, GRAVITY_M_S2),
            yaw_p: 2.8,
            max_yaw_rate_rad_s: 200f64.to_radians(),
            max_vel_xy_m_s: 12.0,
            max_vel_up_m_s: 3.0,
            max_vel_down_m_s: 1.0,
            max_tilt_rad: 45f64.to_radians(),
            thrust_min: 0.12,
            thrust_max: 1.0,
            hover_thrust: 0.5,
            land_sink_accel_m_s2: 0.5,
        }
    }
}

/// The outer loop of one vehicle. `step` does not allocate.
#[derive(Debug, Clone)]
pub struct PositionController {
    cfg: PositionConfig,
    vel: [Pid; 3],
    limited: bool,
}

impl PositionController {
    /// A controller with `cfg` (validated).
    pub fn new(cfg: PositionConfig) -> Result<Self, ControlError> {
        const C: &str = "PositionConfig";
        for (f, v) in [
            ("xy_p", cfg.xy_p),
            ("z_p", cfg.z_p),
            ("yaw_p", cfg.yaw_p),
            ("max_yaw_rate_rad_s", cfg.max_yaw_rate_rad_s),
            ("max_vel_xy_m_s", cfg.max_vel_xy_m_s),
            ("max_vel_up_m_s", cfg.max_vel_up_m_s),
            ("max_vel_down_m_s", cfg.max_vel_down_m_s),
            ("max_tilt_rad", cfg.max_tilt_rad),
            ("thrust_min", cfg.thrust_min),
            ("thrust_max", cfg.thrust_max),
            ("hover_thrust", cfg.hover_thrust),
            ("land_sink_accel_m_s2", cfg.land_sink_accel_m_s2),
        ] {
            positive(C, f, v)?;
        }
        if !(cfg.thrust_min < cfg.hover_thrust
            && cfg.hover_thrust < cfg.thrust_max
            && cfg.thrust_max <= 1.0)
        {
            return Err(ControlError::InvalidConfig {
                config: C,
                field: "hover_thrust",
                value: cfg.hover_thrust,
                reason: "need thrust_min < hover_thrust < thrust_max <= 1",
            });
        }
        if cfg.max_tilt_rad >= std::f64::consts::FRAC_PI_2 {
            return Err(ControlError::InvalidConfig {
                config: C,
                field: "max_tilt_rad",
                value: cfg.max_tilt_rad,
                reason: "must be < 90°",
            });
        }
        let xy = Pid::new(cfg.vel_xy)?;
        Ok(Self {
            cfg,
            vel: [xy.clone(), xy, Pid::new(cfg.vel_z)?],
            limited: false,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &PositionConfig {
        &self.cfg
    }

    /// Hover-thrust estimate `ĥ = h (1 + I_z / g)`, thrust fraction.
    pub fn hover_thrust_estimate(&self) -> f64 {
        (self.cfg.hover_thrust * (1.0 + self.vel[2].integral() / GRAVITY_M_S2))
            .clamp(self.cfg.thrust_min, self.cfg.thrust_max)
    }

    /// Whether the last step hit a tilt or thrust limit (to count as a safety event).
    pub fn last_step_limited(&self) -> bool {
        self.limited
    }

    /// One 50 Hz step: reference (world, ENU) + yaw set-point + validated measurement →
    /// attitude command.
    pub fn step(
        &mut self,
        reference: &Reference,
        yaw_sp_rad: f64,
        m: &Measurement,
        dt_s: f64,
    ) -> AttitudeCommand {
        self.step_with_accel(reference, &Vector3::zeros(), yaw_sp_rad, m, dt_s)
    }

    /// [`step`](Self::step) with an acceleration feed-forward (world, m/s²; PX4's
    /// `acceleration_sp` from its trajectory generator), added to the velocity loop's
    /// output before the tilt and thrust limits. Without it the velocity loop needs an
    /// error of `a / vel_p` to accelerate, so the vehicle lags a moving reference.
    /// A non-finite feed-forward is ignored (treated as zero).
    pub fn step_with_accel(
        &mut self,
        reference: &Reference,
        accel_ff_m_s2: &Vector3<f64>,
        yaw_sp_rad: f64,
        m: &Measurement,
        dt_s: f64,
    ) -> AttitudeCommand {
        let c = &self.cfg;
        let p = m.position_m();
        let v = m.velocity_m_s();
        let e = reference.position_m - p;
        let mut v_sp = Vector3::new(c.xy_p * e.x, c.xy_p * e.y, c.z_p * e.z);
        let xy = v_sp.xy().norm();
        if xy > c.max_vel_xy_m_s {
            v_sp.x *= c.max_vel_xy_m_s / xy;
            v_sp.y *= c.max_vel_xy_m_s / xy;
        }
        v_sp.z = v_sp.z.clamp(-c.max_vel_down_m_s, c.max_vel_up_m_s);
        v_sp += reference.velocity_m_s;
        let mut a_sp = Vector3::zeros();
        for i in 0..3 {
            a_sp[i] = self.vel[i].step(v_sp[i], v[i], dt_s);
        }
        if accel_ff_m_s2.iter().all(|x| x.is_finite()) {
            a_sp += accel_ff_m_s2;
        }
        let yaw = m.yaw_rad();
        let yaw_rate = if yaw_sp_rad.is_finite() {
            (c.yaw_p * wrap_pi(yaw_sp_rad - yaw)).clamp(-c.max_yaw_rate_rad_s, c.max_yaw_rate_rad_s)
        } else {
            0.0
        };
        let (cmd, limited) = thrust_to_attitude(
            &(a_sp + Vector3::new(0.0, 0.0, GRAVITY_M_S2)),
            yaw,
            yaw_rate,
            c,
        );
        self.limited = limited;
        cmd
    }

    /// The command for a watchdog [`SafeAction`]: level hover on the hover-thrust
    /// estimate (open loop: no fresh position exists), then an open-loop descent. The
    /// velocity integrators are frozen so the estimate survives the outage.
    pub fn safe_command(&self, action: &SafeAction) -> AttitudeCommand {
        let h = self.hover_thrust_estimate();
        let thrust = match *action {
            SafeAction::Hold | SafeAction::Hover { .. } => h,
            SafeAction::Land { since_s } if since_s < 1.0 => {
                h * (1.0 - self.cfg.land_sink_accel_m_s2 / GRAVITY_M_S2)
            }
            SafeAction::Land { .. } => h,
        };
        AttitudeCommand {
            thrust,
            ..AttitudeCommand::default()
        }
    }
}

/// Desired specific force (m/s², world) → attitude command with tilt and thrust limits.
/// Returns whether a limit was hit.
fn thrust_to_attitude(
    f: &Vector3<f64>,
    yaw: f64,
    yaw_rate: f64,
    c: &PositionConfig,
) -> (AttitudeCommand, bool) {
    let mut limited = false;
    let mut f = *f;
    let fz_min = c.thrust_min * GRAVITY_M_S2 / c.hover_thrust;
    if f.z < fz_min {
        f.z = fz_min;
        limited = true;
    }
    let max_xy = f.z * c.max_tilt_rad.tan();
    let xy = f.xy().norm();
    if xy > max_xy {
        f.x *= max_xy / xy;
        f.y *= max_xy / xy;
        limited = true;
    }
    let mut thrust = f.norm() * c.hover_thrust / GRAVITY_M_S2;
    if thrust > c.thrust_max || thrust < c.thrust_min {
        thrust = thrust.clamp(c.thrust_min, c.thrust_max);
        limited = true;
    }
    // Rotate into the heading frame and read ZYX roll/pitch off the thrust direction:
    // body z = (cos φ sin θ, −sin φ, cos φ cos θ) in the heading frame.
    let (s, co) = yaw.sin_cos();
    let hx = co * f.x + s * f.y;
    let hy = -s * f.x + co * f.y;
    let pitch = hx.atan2(f.z);
    let roll = (-hy).atan2((hx * hx + f.z * f.z).sqrt());
    (
        AttitudeCommand {
            roll_rad: roll,
            pitch_rad: pitch,
            yaw_rate_rad_s: yaw_rate,
            thrust,
        },
        limited,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    #[test]
    fn thrust_direction_maps_to_roll_pitch_that_reproduce_it() {
        let c = PositionConfig::default();
        for yaw in [0.0, 0.7, -2.0] {
            let f = Vector3::new(2.0, -1.0, 9.0);
            let (cmd, limited) = thrust_to_attitude(&f, yaw, 0.0, &c);
            assert!(!limited);
            let q = UnitQuaternion::from_euler_angles(cmd.roll_rad, cmd.pitch_rad, yaw);
            let z = q * Vector3::z();
            assert!((z - f.normalize()).norm() < 1e-12, "yaw {yaw}");
            assert!((cmd.thrust - f.norm() * 0.5 / GRAVITY_M_S2).abs() < 1e-12);
        }
    }

    #[test]
    fn tilt_and_thrust_limits() {
        let c = PositionConfig::default();
        let (cmd, limited) = thrust_to_attitude(&Vector3::new(50.0, 0.0, 9.8), 0.0, 0.0, &c);
        assert!(limited);
        assert!((cmd.pitch_rad - 45f64.to_radians()).abs() < 1e-12);
        let (cmd, limited) = thrust_to_attitude(&Vector3::new(0.0, 0.0, -30.0), 0.0, 0.0, &c);
        assert!(limited && (cmd.thrust - 0.12).abs() < 1e-12);
        let (cmd, _) = thrust_to_attitude(&Vector3::new(0.0, 0.0, 100.0), 0.0, 0.0, &c);
        assert!((cmd.thrust - 1.0).abs() < 1e-12);
    }

    #[test]
    fn rejects_inconsistent_thrusts() {
        let bad = PositionConfig {
            hover_thrust: 0.1,
            ..PositionConfig::default()
        };
        assert!(PositionController::new(bad).is_err());
        let bad = PositionConfig {
            max_tilt_rad: 2.0,
            ..PositionConfig::default()
        };
        assert!(PositionController::new(bad).is_err());
    }
}

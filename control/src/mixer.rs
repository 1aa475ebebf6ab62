//! Mixer: collective thrust and body torques → rotor speed commands.
//!
//! The allocation matrix `A` maps rotor thrusts to `(T, τx, τy, τz)`; column `i` is
//! `(1, yᵢ, −xᵢ, −sᵢ k_m)` for rotor `i` at `(xᵢ, yᵢ)` with spin `sᵢ` (see
//! [`crate::quadrotor`]). It is inverted once at construction. When a rotor would leave
//! `[0, T_max]` the yaw torque is dropped first (roll/pitch keep priority), then thrusts
//! are clamped.

use nalgebra::{Matrix4, Vector3, Vector4};

use crate::error::ControlError;
use crate::quadrotor::{MotorCommand, QuadrotorParams};

/// Thrust/torque → rotor speed allocation for one vehicle.
#[derive(Debug, Clone)]
pub struct Mixer {
    a_inv: Matrix4<f64>,
    motor_constant: f64,
    max_rotor_thrust_n: f64,
}

impl Mixer {
    /// The mixer for `params`' geometry and constants.
    pub fn new(params: &QuadrotorParams) -> Result<Self, ControlError> {
        params.validate()?;
        let mut a = Matrix4::zeros();
        for i in 0..4 {
            let (pos, spin) = params.rotor(i);
            a[(0, i)] = 1.0;
            a[(1, i)] = pos.y;
            a[(2, i)] = -pos.x;
            a[(3, i)] = -spin * params.moment_constant;
        }
        let a_inv = a.try_inverse().ok_or(ControlError::SingularMixer)?;
        Ok(Self {
            a_inv,
            motor_constant: params.motor_constant,
            max_rotor_thrust_n: params.motor_constant * params.max_rotor_speed_rad_s.powi(2),
        })
    }

    /// Rotor thrusts (N) for collective `thrust_n` and body `torque_nm`, before limits.
    pub fn thrusts(&self, thrust_n: f64, torque_nm: &Vector3<f64>) -> Vector4<f64> {
        self.a_inv * Vector4::new(thrust_n, torque_nm.x, torque_nm.y, torque_nm.z)
    }

    /// Rotor speed commands for collective `thrust_n` and body `torque_nm`.
    pub fn mix(&self, thrust_n: f64, torque_nm: &Vector3<f64>) -> MotorCommand {
        let max = self.max_rotor_thrust_n;
        let mut t = self.thrusts(thrust_n, torque_nm);
        if t.iter().any(|&ti| ti < 0.0 || ti > max) {
            t = self.thrusts(thrust_n, &Vector3::new(torque_nm.x, torque_nm.y, 0.0));
        }
        let mut cmd = MotorCommand::default();
        for i in 0..4 {
            let ti = if t[i].is_finite() {
                t[i].clamp(0.0, max)
            } else {
                0.0
            };
            cmd.rotor_speed_rad_s[i] = (ti / self.motor_constant).sqrt();
        }
        cmd
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hover_thrust_gives_hand_computed_speed_and_torques_round_trip() {
        let p = QuadrotorParams::pelican();
        let m = Mixer::new(&p).unwrap();
        let cmd = m.mix(
            p.mass_kg * crate::quadrotor::GRAVITY_M_S2,
            &Vector3::zeros(),
        );
        for w in cmd.rotor_speed_rad_s {
            assert!((w - 495.48).abs() < 0.01, "{w}");
        }
        let tau = Vector3::new(0.1, -0.05, 0.02);
        let t = m.thrusts(9.0, &tau);
        // Rebuild the wrench by hand from the rotor table.
        let mut wrench = Vector4::zeros();
        for i in 0..4 {
            let (pos, spin) = p.rotor(i);
            wrench += Vector4::new(1.0, pos.y, -pos.x, -spin * p.moment_constant) * t[i];
        }
        assert!((wrench - Vector4::new(9.0, 0.1, -0.05, 0.02)).norm() < 1e-12);
    }

    #[test]
    fn saturation_drops_yaw_first_and_clamps() {
        let p = QuadrotorParams::pelican();
        let m = Mixer::new(&p).unwrap();
        let cmd = m.mix(1.0, &Vector3::new(0.0, 0.0, 5.0));
        // Yaw dropped: all four equal.
        let w = cmd.rotor_speed_rad_s;
        assert!(w.iter().all(|x| (x - w[0]).abs() < 1e-9));
        let cmd = m.mix(1.0e6, &Vector3::zeros());
        assert!(
            cmd.rotor_speed_rad_s
                .iter()
                .all(|&x| (x - 838.0).abs() < 1e-9)
        );
        let cmd = m.mix(f64::NAN, &Vector3::zeros());
        assert!(cmd.rotor_speed_rad_s.iter().all(|&x| x == 0.0));
    }
}

//! A simulated quadrotor with its onboard autopilot: the plant plus the attitude
//! controller running at 500 Hz, driven by [`AttitudeCommand`]s like the real vehicle
//! over its serial/MAVLink link.
//!
//! The onboard controller reads the true attitude and rates (a perfect onboard IMU/
//! attitude estimator: attitude estimation is the autopilot's job, not ours).

use crate::attitude::{AttitudeCommand, AttitudeConfig, AttitudeController};
use crate::error::ControlError;
use crate::plant::{Plant, take_steps};
use crate::quadrotor::{Quadrotor, QuadrotorParams, QuadrotorState};

/// Onboard attitude-loop period: 500 Hz, a typical autopilot rate-loop figure.
pub const ONBOARD_STEP_S: f64 = 0.002;

/// Plant + onboard attitude controller.
#[derive(Debug, Clone)]
pub struct SimQuadrotor {
    quad: Quadrotor,
    attitude: AttitudeController,
    time_s: f64,
    pending_s: f64,
}

impl SimQuadrotor {
    /// A vehicle with `params`, onboard gains `attitude`, in `initial` state.
    pub fn new(
        params: QuadrotorParams,
        attitude: AttitudeConfig,
        initial: QuadrotorState,
    ) -> Result<Self, ControlError> {
        Ok(Self {
            quad: Quadrotor::new(params, initial)?,
            attitude: AttitudeController::new(attitude, &params)?,
            time_s: 0.0,
            pending_s: 0.0,
        })
    }

    /// The bare plant (true state, disturbances).
    pub fn quadrotor(&self) -> &Quadrotor {
        &self.quad
    }

    /// The bare plant, for setting disturbances.
    pub fn quadrotor_mut(&mut self) -> &mut Quadrotor {
        &mut self.quad
    }

    /// The true state.
    pub fn state(&self) -> QuadrotorState {
        self.quad.state()
    }
}

impl Plant for SimQuadrotor {
    type Command = AttitudeCommand;

    fn advance(&mut self, command: &AttitudeCommand, duration_s: f64) {
        let n = take_steps(&mut self.pending_s, duration_s, ONBOARD_STEP_S);
        for _ in 0..n {
            let s = self.quad.state();
            if self.quad.on_ground() && command.thrust <= self.quad.params().hover_thrust_fraction()
            {
                self.attitude.reset(); // no integrator wind-up while sitting on the ground
            }
            let motors = self.attitude.step(command, &s, ONBOARD_STEP_S);
            self.quad.advance(&motors, ONBOARD_STEP_S);
        }
        self.time_s += n as f64 * ONBOARD_STEP_S;
    }

    fn time_s(&self) -> f64 {
        self.time_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn hover_vehicle() -> SimQuadrotor {
        let p = QuadrotorParams::pelican();
        let mut s = QuadrotorState::at_rest(Vector3::new(0.0, 0.0, 10.0));
        s.rotor_speed_rad_s = [p.hover_rotor_speed_rad_s(); 4];
        SimQuadrotor::new(p, AttitudeConfig::default(), s).unwrap()
    }

    #[test]
    fn level_hover_thrust_holds_altitude() {
        let mut v = hover_vehicle();
        let h = v.quadrotor().params().hover_thrust_fraction();
        v.advance(
            &AttitudeCommand {
                thrust: h,
                ..AttitudeCommand::default()
            },
            3.0,
        );
        let s = v.state();
        assert!(
            (s.position_m - Vector3::new(0.0, 0.0, 10.0)).norm() < 1e-6,
            "{}",
            s.position_m
        );
    }

    #[test]
    fn roll_step_response_settles_with_small_overshoot() {
        let mut v = hover_vehicle();
        let h = v.quadrotor().params().hover_thrust_fraction();
        let target = 10f64.to_radians();
        let cmd = AttitudeCommand {
            roll_rad: target,
            thrust: h,
            ..AttitudeCommand::default()
        };
        let mut peak: f64 = 0.0;
        let mut t90 = None;
        let dt = 0.002;
        for k in 0..500 {
            v.advance(&cmd, dt);
            let (r, _, _) = v.state().euler_rad();
            peak = peak.max(r);
            if t90.is_none() && r >= 0.9 * target {
                t90 = Some((k + 1) as f64 * dt);
            }
        }
        let (r, p, _) = v.state().euler_rad();
        let t90 = t90.unwrap();
        println!(
            "roll 10° step: rise(90 %) {:.3} s, overshoot {:.1} %",
            t90,
            (peak / target - 1.0) * 100.0
        );
        assert!((r - target).abs() < 0.2f64.to_radians(), "final roll {r}");
        assert!(p.abs() < 0.2f64.to_radians());
        assert!(peak < target * 1.15, "overshoot {peak}");
        assert!(t90 < 0.5, "rise {t90}");
    }

    #[test]
    fn motor_lag_delays_the_attitude_response() {
        // Same gains, 4× slower motors: the response is visibly later.
        let rise = |tau_scale: f64| {
            let mut p = QuadrotorParams::pelican();
            p.tau_up_s *= tau_scale;
            p.tau_down_s *= tau_scale;
            let mut s = QuadrotorState::at_rest(Vector3::new(0.0, 0.0, 10.0));
            s.rotor_speed_rad_s = [p.hover_rotor_speed_rad_s(); 4];
            let mut v = SimQuadrotor::new(p, AttitudeConfig::default(), s).unwrap();
            let cmd = AttitudeCommand {
                roll_rad: 0.1,
                thrust: p.hover_thrust_fraction(),
                ..AttitudeCommand::default()
            };
            (0..1000)
                .position(|_| {
                    v.advance(&cmd, 0.002);
                    v.state().euler_rad().0 >= 0.05
                })
                .unwrap()
        };
        let fast = rise(1.0);
        let slow = rise(4.0);
        println!(
            "time to half of a 0.1 rad roll step: {} ms (τ ×1), {} ms (τ ×4)",
            fast * 2,
            slow * 2
        );
        assert!(slow > fast + 5, "fast {fast} slow {slow}");
    }

    #[test]
    fn yaw_rate_is_tracked() {
        let mut v = hover_vehicle();
        let h = v.quadrotor().params().hover_thrust_fraction();
        v.advance(
            &AttitudeCommand {
                yaw_rate_rad_s: 0.5,
                thrust: h,
                ..AttitudeCommand::default()
            },
            2.0,
        );
        let w = v.state().rate_body_rad_s.z;
        assert!((w - 0.5).abs() < 0.02, "{w}");
    }
}

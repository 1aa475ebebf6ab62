//! Quadrotor plant: a 6-DoF rigid body with four lagging rotors, drag, gravity and wind.
//!
//! **Frames.** World: ENU-like, **z up**, metres (gravity is `−g·ẑ`). Body: FLU (x forward,
//! y left, z up). The attitude `q_world_body` rotates body vectors into the world.
//! [`crate::frames`] converts to NED/FRD for PX4/ArduPilot.
//!
//! **Rotors**, X configuration in PX4's numbering (seen from above, arm length `l`,
//! `d = l/√2`):
//!
//! | index | position (FLU)  | spin (from above) |
//! |-------|-----------------|-------------------|
//! | 0     | front-right (+d, −d) | CCW |
//! | 1     | rear-left  (−d, +d)  | CCW |
//! | 2     | front-left (+d, +d)  | CW  |
//! | 3     | rear-right (−d, −d)  | CW  |
//!
//! Rotor `i` at speed `ωᵢ` gives thrust `Tᵢ = k_f ωᵢ²` along body +z and a reaction
//! (drag) torque `∓k_m Tᵢ` about body z (a CCW rotor pushes the body clockwise).
//! Motor speeds follow their command with a first-order lag, `τ_up` when speeding up and
//! `τ_down` when slowing down, limited to `[0, ω_max]`.
//!
//! ```text
//! m · v̇ = R(q) (0, 0, ΣTᵢ) − m g ẑ − D (v − v_wind) + F_ext
//! I · ω̇ = τ − ω × I ω,      q̇ = ½ q ⊗ (0, ω)
//! ```
//!
//! Integrated with RK4 at 1 kHz (all 17 states, rotors included). A flat ground at
//! `z = 0` stops the vehicle: touching it zeroes velocity and rates and levels the body.

use nalgebra::{Matrix3, Quaternion, SVector, UnitQuaternion, Vector3};

use crate::error::{ControlError, non_negative, positive};
use crate::plant::{Plant, take_steps};

/// Standard gravity, m/s².
pub const GRAVITY_M_S2: f64 = 9.80665;

/// Internal RK4 step of the quadrotor: 1 kHz.
pub const QUADROTOR_STEP_S: f64 = 0.001;

/// Rotor positions as multiples of `arm/√2` (x, y) and spin (+1 CCW, −1 CW), X layout.
const X_LAYOUT: [(f64, f64, f64); 4] = [
    (1.0, -1.0, 1.0),
    (-1.0, 1.0, 1.0),
    (1.0, 1.0, -1.0),
    (-1.0, -1.0, -1.0),
];

/// Physical parameters of a quadrotor, SI units.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuadrotorParams {
    /// Mass, kg.
    pub mass_kg: f64,
    /// Principal moments of inertia (body x, y, z), kg·m².
    pub inertia_kg_m2: [f64; 3],
    /// Distance from the centre to each rotor, m.
    pub arm_m: f64,
    /// Thrust constant `k_f`: `T = k_f ω²`, N/(rad/s)².
    pub motor_constant: f64,
    /// Moment constant `k_m`: drag torque = `k_m T`, m.
    pub moment_constant: f64,
    /// Motor time constant when speeding up, s.
    pub tau_up_s: f64,
    /// Motor time constant when slowing down, s.
    pub tau_down_s: f64,
    /// Largest rotor speed, rad/s.
    pub max_rotor_speed_rad_s: f64,
    /// Linear drag coefficients (world x, y, z), N·s/m.
    pub linear_drag_n_s_per_m: [f64; 3],
}

impl QuadrotorParams {
    /// AscTec Pelican as in rotors_simulator (BACKGROUND.md): 1.0 kg,
    /// I = diag(0.01, 0.01, 0.02), arm 0.21 m, k_f 9.9865e-6, k_m 0.016, τ 0.0125 s up /
    /// 0.025 s down, ω_max 838 rad/s. Drag 0.16 N·s/m ≈ 4 rotors × rotor-drag 8.06e-5 ×
    /// ω_hover 496 rad/s (rotors_simulator's rotor drag, linearised at hover).
    pub fn pelican() -> Self {
        Self {
            mass_kg: 1.0,
            inertia_kg_m2: [0.01, 0.01, 0.02],
            arm_m: 0.21,
            motor_constant: 9.9865e-6,
            moment_constant: 0.016,
            tau_up_s: 0.0125,
            tau_down_s: 0.025,
            max_rotor_speed_rad_s: 838.0,
            linear_drag_n_s_per_m: [0.16; 3],
        }
    }

    /// Crazyflie 2.x (BACKGROUND.md; Förster 2015): 0.027 kg, I = diag(1.4e-5, 1.4e-5,
    /// 2.17e-5), arm 0.046 m, k_f 2.88e-8 N/(rad/s)² (3.16e-10 N/rpm²), k_m 0.005964 m,
    /// τ 0.07 s both ways, ω_max 2200 rad/s (thrust-to-weight ≈ 2.1). Drag 0.005 N·s/m is
    /// a rough figure for a 27 g vehicle.
    pub fn crazyflie() -> Self {
        Self {
            mass_kg: 0.027,
            inertia_kg_m2: [1.4e-5, 1.4e-5, 2.17e-5],
            arm_m: 0.046,
            motor_constant: 2.88e-8,
            moment_constant: 0.005964,
            tau_up_s: 0.07,
            tau_down_s: 0.07,
            max_rotor_speed_rad_s: 2200.0,
            linear_drag_n_s_per_m: [0.005; 3],
        }
    }

    /// Checks every parameter and that the vehicle can lift itself.
    pub fn validate(&self) -> Result<(), ControlError> {
        const C: &str = "QuadrotorParams";
        positive(C, "mass_kg", self.mass_kg)?;
        for i in self.inertia_kg_m2 {
            positive(C, "inertia_kg_m2", i)?;
        }
        positive(C, "arm_m", self.arm_m)?;
        positive(C, "motor_constant", self.motor_constant)?;
        positive(C, "moment_constant", self.moment_constant)?;
        positive(C, "tau_up_s", self.tau_up_s)?;
        positive(C, "tau_down_s", self.tau_down_s)?;
        positive(C, "max_rotor_speed_rad_s", self.max_rotor_speed_rad_s)?;
        for d in self.linear_drag_n_s_per_m {
            non_negative(C, "linear_drag_n_s_per_m", d)?;
        }
        if self.max_collective_thrust_n() <= self.mass_kg * GRAVITY_M_S2 {
            return Err(ControlError::InvalidConfig {
                config: C,
                field: "max_rotor_speed_rad_s",
                value: self.max_rotor_speed_rad_s,
                reason: "4 · k_f · ω_max² must exceed the weight",
            });
        }
        Ok(())
    }

    /// Largest collective thrust, N: `4 k_f ω_max²`.
    pub fn max_collective_thrust_n(&self) -> f64 {
        4.0 * self.motor_constant * self.max_rotor_speed_rad_s.powi(2)
    }

    /// Rotor speed at which four rotors carry the weight, rad/s: `√(m g / 4 k_f)`.
    pub fn hover_rotor_speed_rad_s(&self) -> f64 {
        (self.mass_kg * GRAVITY_M_S2 / (4.0 * self.motor_constant)).sqrt()
    }

    /// Hover thrust as a fraction of the maximum collective thrust.
    pub fn hover_thrust_fraction(&self) -> f64 {
        self.mass_kg * GRAVITY_M_S2 / self.max_collective_thrust_n()
    }

    /// Rotor `i`'s position in the body frame (FLU), m, and spin (+1 CCW, −1 CW).
    pub fn rotor(&self, i: usize) -> (Vector3<f64>, f64) {
        let (x, y, s) = X_LAYOUT[i.min(3)];
        let d = self.arm_m / std::f64::consts::SQRT_2;
        (Vector3::new(x * d, y * d, 0.0), s)
    }
}

/// Rotor speed commands, rad/s (clamped to `[0, ω_max]` by the plant).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MotorCommand {
    /// Commanded speed of rotors 0–3, rad/s.
    pub rotor_speed_rad_s: [f64; 4],
}

/// Full state of the vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QuadrotorState {
    /// Position in the world, m.
    pub position_m: Vector3<f64>,
    /// Velocity in the world, m/s.
    pub velocity_m_s: Vector3<f64>,
    /// Attitude, body → world.
    pub q_world_body: UnitQuaternion<f64>,
    /// Angular velocity in the body frame, rad/s.
    pub rate_body_rad_s: Vector3<f64>,
    /// Actual rotor speeds, rad/s.
    pub rotor_speed_rad_s: [f64; 4],
}

impl QuadrotorState {
    /// At rest at `position_m`, level, rotors stopped.
    pub fn at_rest(position_m: Vector3<f64>) -> Self {
        Self {
            position_m,
            velocity_m_s: Vector3::zeros(),
            q_world_body: UnitQuaternion::identity(),
            rate_body_rad_s: Vector3::zeros(),
            rotor_speed_rad_s: [0.0; 4],
        }
    }

    /// Roll, pitch, yaw (ZYX), rad.
    pub fn euler_rad(&self) -> (f64, f64, f64) {
        self.q_world_body.euler_angles()
    }
}

/// External disturbances acting on the vehicle (the gust input).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Disturbance {
    /// Wind velocity in the world, m/s (acts through the linear drag).
    pub wind_m_s: Vector3<f64>,
    /// Extra force on the centre of mass in the world, N (a gust's push).
    pub force_n: Vector3<f64>,
}

type X = SVector<f64, 17>;

/// The quadrotor plant, driven by rotor speed commands.
#[derive(Debug, Clone)]
pub struct Quadrotor {
    p: QuadrotorParams,
    inertia: Matrix3<f64>,
    inertia_inv: Matrix3<f64>,
    x: X,
    disturbance: Disturbance,
    time_s: f64,
    pending_s: f64,
}

fn pack(s: &QuadrotorState) -> X {
    let q = s.q_world_body.quaternion();
    let mut x = X::zeros();
    x.fixed_rows_mut::<3>(0).copy_from(&s.position_m);
    x.fixed_rows_mut::<3>(3).copy_from(&s.velocity_m_s);
    x[6] = q.w;
    x[7] = q.i;
    x[8] = q.j;
    x[9] = q.k;
    x.fixed_rows_mut::<3>(10).copy_from(&s.rate_body_rad_s);
    for i in 0..4 {
        x[13 + i] = s.rotor_speed_rad_s[i];
    }
    x
}

fn unpack(x: &X) -> QuadrotorState {
    QuadrotorState {
        position_m: x.fixed_rows::<3>(0).into_owned(),
        velocity_m_s: x.fixed_rows::<3>(3).into_owned(),
        q_world_body: UnitQuaternion::from_quaternion(Quaternion::new(x[6], x[7], x[8], x[9])),
        rate_body_rad_s: x.fixed_rows::<3>(10).into_owned(),
        rotor_speed_rad_s: [x[13], x[14], x[15], x[16]],
    }
}

impl Quadrotor {
    /// A vehicle with `params` in `initial` state.
    pub fn new(params: QuadrotorParams, initial: QuadrotorState) -> Result<Self, ControlError> {
        params.validate()?;
        let inertia = Matrix3::from_diagonal(&Vector3::from(params.inertia_kg_m2));
        let inertia_inv =
            Matrix3::from_diagonal(&Vector3::from(params.inertia_kg_m2.map(|i| 1.0 / i)));
        Ok(Self {
            p: params,
            inertia,
            inertia_inv,
            x: pack(&initial),
            disturbance: Disturbance::default(),
            time_s: 0.0,
            pending_s: 0.0,
        })
    }

    /// The parameters.
    pub fn params(&self) -> &QuadrotorParams {
        &self.p
    }

    /// The current state.
    pub fn state(&self) -> QuadrotorState {
        unpack(&self.x)
    }

    /// Sets the disturbance (wind, gust force) acting from now on.
    pub fn set_disturbance(&mut self, d: Disturbance) {
        self.disturbance = d;
    }

    /// The disturbance acting now.
    pub fn disturbance(&self) -> Disturbance {
        self.disturbance
    }

    /// True when resting on the ground (`z ≤ 0` and not climbing).
    pub fn on_ground(&self) -> bool {
        self.x[2] <= 0.0 && self.x[5] <= 0.0
    }

    fn derivative(&self, x: &X, cmd: &[f64; 4]) -> X {
        let p = &self.p;
        let q = Quaternion::new(x[6], x[7], x[8], x[9]);
        let r = UnitQuaternion::from_quaternion(q);
        let v: Vector3<f64> = x.fixed_rows::<3>(3).into_owned();
        let w: Vector3<f64> = x.fixed_rows::<3>(10).into_owned();
        let mut thrust = 0.0;
        let mut torque = Vector3::zeros();
        let mut dx = X::zeros();
        for i in 0..4 {
            let wi = x[13 + i].max(0.0);
            let ti = p.motor_constant * wi * wi;
            let (pos, spin) = p.rotor(i);
            thrust += ti;
            torque += Vector3::new(pos.y * ti, -pos.x * ti, -spin * p.moment_constant * ti);
            let tau = if cmd[i] > x[13 + i] {
                p.tau_up_s
            } else {
                p.tau_down_s
            };
            dx[13 + i] = (cmd[i] - x[13 + i]) / tau;
        }
        let d = &self.disturbance;
        let drag = Vector3::from(p.linear_drag_n_s_per_m).component_mul(&(v - d.wind_m_s));
        let acc = r * Vector3::new(0.0, 0.0, thrust) / p.mass_kg
            - Vector3::new(0.0, 0.0, GRAVITY_M_S2)
            + (d.force_n - drag) / p.mass_kg;
        let w_dot = self.inertia_inv * (torque - w.cross(&(self.inertia * w)));
        let q_dot = q * Quaternion::new(0.0, w.x, w.y, w.z) * 0.5;
        dx.fixed_rows_mut::<3>(0).copy_from(&v);
        dx.fixed_rows_mut::<3>(3).copy_from(&acc);
        dx[6] = q_dot.w;
        dx[7] = q_dot.i;
        dx[8] = q_dot.j;
        dx[9] = q_dot.k;
        dx.fixed_rows_mut::<3>(10).copy_from(&w_dot);
        dx
    }

    fn rk4_step(&mut self, cmd: &[f64; 4], h: f64) {
        let x = self.x;
        let k1 = self.derivative(&x, cmd);
        let k2 = self.derivative(&(x + k1 * (h / 2.0)), cmd);
        let k3 = self.derivative(&(x + k2 * (h / 2.0)), cmd);
        let k4 = self.derivative(&(x + k3 * h), cmd);
        let mut n = x + (k1 + k2 * 2.0 + k3 * 2.0 + k4) * (h / 6.0);
        // Renormalise the quaternion; clamp rotor speeds.
        let qn = (n[6] * n[6] + n[7] * n[7] + n[8] * n[8] + n[9] * n[9]).sqrt();
        if qn > 0.0 {
            for i in 6..10 {
                n[i] /= qn;
            }
        }
        for i in 13..17 {
            n[i] = n[i].clamp(0.0, self.p.max_rotor_speed_rad_s);
        }
        // Flat ground at z = 0.
        if n[2] < 0.0 {
            n[2] = 0.0;
            if n[5] < 0.0 {
                let s = unpack(&n);
                let (_, _, yaw) = s.euler_rad();
                let level = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
                let mut g = QuadrotorState {
                    velocity_m_s: Vector3::zeros(),
                    rate_body_rad_s: Vector3::zeros(),
                    q_world_body: level,
                    ..s
                };
                g.position_m.z = 0.0;
                n = pack(&g);
            }
        }
        self.x = n;
    }
}

impl Plant for Quadrotor {
    type Command = MotorCommand;

    fn advance(&mut self, command: &MotorCommand, duration_s: f64) {
        let wmax = self.p.max_rotor_speed_rad_s;
        let cmd = command.rotor_speed_rad_s.map(|w| {
            if w.is_finite() {
                w.clamp(0.0, wmax)
            } else {
                0.0
            }
        });
        let n = take_steps(&mut self.pending_s, duration_s, QUADROTOR_STEP_S);
        for _ in 0..n {
            self.rk4_step(&cmd, QUADROTOR_STEP_S);
        }
        self.time_s += n as f64 * QUADROTOR_STEP_S;
    }

    fn time_s(&self) -> f64 {
        self.time_s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pelican_hover_speed_by_hand() {
        // ω = √(m g / 4 k_f) = √(9.80665 / (4 · 9.9865e-6)) = 495.48 rad/s
        let p = QuadrotorParams::pelican();
        let w = p.hover_rotor_speed_rad_s();
        assert!((w - 495.48).abs() < 0.01, "{w}");
        // 4 · 9.9865e-6 · 838² = 28.052 N ⇒ hover fraction 0.3496
        assert!((p.max_collective_thrust_n() - 28.052).abs() < 1e-3);
        assert!((p.hover_thrust_fraction() - 0.34959).abs() < 1e-4);
        QuadrotorParams::crazyflie().validate().unwrap();
    }

    #[test]
    fn hover_equilibrium_holds_at_hand_computed_speed() {
        let p = QuadrotorParams::pelican();
        let w = p.hover_rotor_speed_rad_s();
        let mut s = QuadrotorState::at_rest(Vector3::new(0.0, 0.0, 1.0));
        s.rotor_speed_rad_s = [w; 4];
        let mut quad = Quadrotor::new(p, s).unwrap();
        quad.advance(
            &MotorCommand {
                rotor_speed_rad_s: [w; 4],
            },
            5.0,
        );
        let st = quad.state();
        assert!(
            (st.position_m - Vector3::new(0.0, 0.0, 1.0)).norm() < 1e-9,
            "{}",
            st.position_m
        );
        assert!(st.rate_body_rad_s.norm() < 1e-12);
        assert!((quad.time_s() - 5.0).abs() < 1e-9);
    }

    #[test]
    fn free_fall_and_ground() {
        let mut quad = Quadrotor::new(
            QuadrotorParams::pelican(),
            QuadrotorState::at_rest(Vector3::new(0.0, 0.0, 10.0)),
        )
        .unwrap();
        quad.advance(&MotorCommand::default(), 0.5);
        // With drag c = 0.16 /s: z = 10 − (g/c)(t − (1 − e^(−ct))/c) = 8.8064.
        let (c, t) = (0.16, 0.5);
        let expect = 10.0 - GRAVITY_M_S2 / c * (t - (1.0 - f64::exp(-c * t)) / c);
        let z = quad.state().position_m.z;
        assert!((z - expect).abs() < 1e-6, "{z} vs {expect}");
        quad.advance(&MotorCommand::default(), 3.0);
        assert!(quad.on_ground());
        assert_eq!(quad.state().position_m.z, 0.0);
    }

    #[test]
    fn motor_lag_is_asymmetric() {
        let p = QuadrotorParams::pelican();
        let mut quad =
            Quadrotor::new(p, QuadrotorState::at_rest(Vector3::new(0.0, 0.0, 100.0))).unwrap();
        // Step up 0 → 600 rad/s: after 25 ms = 2 τ_up, 1 − e^(−2) = 86.5 % of the way.
        quad.advance(
            &MotorCommand {
                rotor_speed_rad_s: [600.0; 4],
            },
            0.025,
        );
        let w = quad.state().rotor_speed_rad_s[0];
        assert!((w / 600.0 - (1.0 - f64::exp(-2.0))).abs() < 1e-4, "{w}");
        quad.advance(
            &MotorCommand {
                rotor_speed_rad_s: [600.0; 4],
            },
            0.3,
        );
        // Step down 600 → 300: after the same 25 ms = 1 τ_down, only 63.2 %.
        quad.advance(
            &MotorCommand {
                rotor_speed_rad_s: [300.0; 4],
            },
            0.025,
        );
        let w = quad.state().rotor_speed_rad_s[0];
        let frac = (600.0 - w) / 300.0;
        assert!((frac - (1.0 - f64::exp(-1.0))).abs() < 1e-3, "{frac}");
    }

    #[test]
    fn differential_thrust_rolls_and_yaws_the_right_way() {
        let p = QuadrotorParams::pelican();
        let w = p.hover_rotor_speed_rad_s();
        let mut s = QuadrotorState::at_rest(Vector3::new(0.0, 0.0, 50.0));
        s.rotor_speed_rad_s = [w; 4];
        // Left rotors (1, 2) faster: left side up = positive roll about +x (forward).
        let mut quad = Quadrotor::new(p, s).unwrap();
        quad.advance(
            &MotorCommand {
                rotor_speed_rad_s: [w, w + 20.0, w + 20.0, w],
            },
            0.05,
        );
        assert!(quad.state().rate_body_rad_s.x > 0.1);
        // Front rotors (0, 2) faster: nose up = negative pitch about +y (left).
        let mut quad = Quadrotor::new(p, s).unwrap();
        quad.advance(
            &MotorCommand {
                rotor_speed_rad_s: [w + 20.0, w, w + 20.0, w],
            },
            0.05,
        );
        assert!(quad.state().rate_body_rad_s.y < -0.1);
        // CCW rotors (0, 1) faster: body yaws clockwise (negative about +z up).
        let mut quad = Quadrotor::new(p, s).unwrap();
        quad.advance(
            &MotorCommand {
                rotor_speed_rad_s: [w + 20.0, w + 20.0, w - 20.0, w - 20.0],
            },
            0.05,
        );
        let r = quad.state().rate_body_rad_s;
        assert!(r.z < -0.01 && r.x.abs() < 1e-9 && r.y.abs() < 1e-9, "{r}");
    }

    #[test]
    fn wind_drags_the_vehicle_downwind() {
        let p = QuadrotorParams::pelican();
        let w = p.hover_rotor_speed_rad_s();
        let mut s = QuadrotorState::at_rest(Vector3::new(0.0, 0.0, 5.0));
        s.rotor_speed_rad_s = [w; 4];
        let mut quad = Quadrotor::new(p, s).unwrap();
        quad.set_disturbance(Disturbance {
            wind_m_s: Vector3::new(5.0, 0.0, 0.0),
            force_n: Vector3::zeros(),
        });
        quad.advance(
            &MotorCommand {
                rotor_speed_rad_s: [w; 4],
            },
            1.0,
        );
        // a = 0.16 · 5 / 1 = 0.8 m/s² initially.
        let v = quad.state().velocity_m_s.x;
        assert!(v > 0.7 && v < 0.8, "{v}");
    }
}

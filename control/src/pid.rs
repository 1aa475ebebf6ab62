//! PI/PID controller: anti-windup, filtered derivative on measurement, output and rate limits.
//!
//! Discrete form, one call per sample of period `dt` (Åström & Murray, *Feedback Systems*,
//! §10.4, and Åström & Hägglund, *Advanced PID Control*, ch. 3):
//!
//! ```text
//! e      = r − y
//! P      = kp · e
//! D_k    = τ/(τ+dt) · D_{k−1} − kd/(τ+dt) · (y_k − y_{k−1})   (backward Euler, D on y)
//! v      = P + I + D + ff                                       (unsaturated)
//! u      = rate_limit(clamp(v, min, max))
//! I     += ki · e · dt + kt · (u − v) · dt                      (back-calculation)
//! ```
//!
//! The integral is updated *after* the output, so the first step of a pure PI with error
//! `e` outputs `kp · e`. Derivative on measurement means a setpoint step causes no
//! derivative kick. On the first step there is no previous measurement, so `D = 0`, and
//! no previous output, so the rate limit does not apply.

use crate::error::{ControlError, non_negative, positive};

/// How the integrator is kept from winding up while the output saturates.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum AntiWindup {
    /// No protection (for tests and comparisons only).
    None,
    /// Conditional integration: the integrator freezes while the output is saturated
    /// and the error would push it further into saturation; the integral term is also
    /// clamped to the output range.
    Clamping,
    /// Back-calculation with tracking gain `kt` (1/s): the integrator is pulled back by
    /// `kt · (u − v)`. Åström's rule of thumb: `kt ≈ 1/Ti = ki/kp`.
    BackCalculation {
        /// Tracking gain, 1/s.
        kt: f64,
    },
}

/// PID gains and limits, validated by [`Pid::new`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PidConfig {
    /// Proportional gain.
    pub kp: f64,
    /// Integral gain, per second.
    pub ki: f64,
    /// Derivative gain, seconds.
    pub kd: f64,
    /// Time constant of the first-order derivative filter, s. Must be > 0 when `kd > 0`.
    pub derivative_filter_s: f64,
    /// Lower output limit.
    pub output_min: f64,
    /// Upper output limit.
    pub output_max: f64,
    /// Largest change of output per second (`f64::INFINITY` for none).
    pub rate_limit_per_s: f64,
    /// Anti-windup strategy.
    pub anti_windup: AntiWindup,
    /// Integral separation: the integrator only accumulates while `|e| ≤ integral_zone`
    /// (`f64::INFINITY` for always). Keeps large transients from charging it, which on
    /// an integrating plant would leave a slow tail.
    pub integral_zone: f64,
}

impl Default for PidConfig {
    /// The source system's servo: a unit-gain PI (kp 1, ki 1/s — i.e. Ti = 1 s), no D,
    /// unlimited output, clamping anti-windup. Callers set real gains and limits.
    fn default() -> Self {
        Self {
            kp: 1.0,
            ki: 1.0,
            kd: 0.0,
            // 0.01 s: half a 50 Hz period, so D noise is filtered above ~16 Hz.
            derivative_filter_s: 0.01,
            output_min: f64::NEG_INFINITY,
            output_max: f64::INFINITY,
            rate_limit_per_s: f64::INFINITY,
            anti_windup: AntiWindup::Clamping,
            integral_zone: f64::INFINITY,
        }
    }
}

impl PidConfig {
    /// A PI with the given gains, symmetric output limit `±limit` and back-calculation
    /// anti-windup with Åström's `kt = ki/kp` (or `1` when `kp = 0`).
    pub fn pi(kp: f64, ki: f64, limit: f64) -> Self {
        let kt = if kp > 0.0 { ki / kp } else { 1.0 };
        Self {
            kp,
            ki,
            kd: 0.0,
            output_min: -limit,
            output_max: limit,
            anti_windup: AntiWindup::BackCalculation { kt },
            ..Self::default()
        }
    }

    /// Checks gains are finite and non-negative, the filter time positive, limits ordered.
    pub fn validate(&self) -> Result<(), ControlError> {
        const C: &str = "PidConfig";
        non_negative(C, "kp", self.kp)?;
        non_negative(C, "ki", self.ki)?;
        non_negative(C, "kd", self.kd)?;
        positive(C, "derivative_filter_s", self.derivative_filter_s)?;
        if self.output_min.is_nan()
            || self.output_max.is_nan()
            || self.output_min >= self.output_max
        {
            return Err(ControlError::InvalidConfig {
                config: C,
                field: "output_min",
                value: self.output_min,
                reason: "must be < output_max",
            });
        }
        if self.rate_limit_per_s.is_nan() || self.rate_limit_per_s <= 0.0 {
            return Err(ControlError::InvalidConfig {
                config: C,
                field: "rate_limit_per_s",
                value: self.rate_limit_per_s,
                reason: "must be > 0 (infinity for none)",
            });
        }
        if self.integral_zone.is_nan() || self.integral_zone <= 0.0 {
            return Err(ControlError::InvalidConfig {
                config: C,
                field: "integral_zone",
                value: self.integral_zone,
                reason: "must be > 0 (infinity for always)",
            });
        }
        if let AntiWindup::BackCalculation { kt } = self.anti_windup {
            non_negative(C, "anti_windup.kt", kt)?;
        }
        Ok(())
    }
}

/// A PID controller. `step` does not allocate.
#[derive(Debug, Clone)]
pub struct Pid {
    cfg: PidConfig,
    integral: f64,
    derivative: f64,
    prev_measurement: Option<f64>,
    prev_output: Option<f64>,
}

/// The terms of the last step, for logging and tests.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PidTerms {
    /// Proportional term.
    pub p: f64,
    /// Integral term used in this step's output (before this step's update).
    pub i: f64,
    /// Filtered derivative term.
    pub d: f64,
    /// Output before limits.
    pub unsaturated: f64,
    /// Output after limits.
    pub output: f64,
}

impl Pid {
    /// A controller in its reset state.
    pub fn new(cfg: PidConfig) -> Result<Self, ControlError> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            integral: 0.0,
            derivative: 0.0,
            prev_measurement: None,
            prev_output: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &PidConfig {
        &self.cfg
    }

    /// The integral term's current value.
    pub fn integral(&self) -> f64 {
        self.integral
    }

    /// Clears integrator, derivative filter and memory of the last sample.
    pub fn reset(&mut self) {
        self.integral = 0.0;
        self.derivative = 0.0;
        self.prev_measurement = None;
        self.prev_output = None;
    }

    /// Presets the integral term (bumpless transfer from another controller).
    pub fn set_integral(&mut self, integral: f64) {
        if integral.is_finite() {
            self.integral = integral;
        }
    }

    /// One step without feed-forward; returns the limited output.
    pub fn step(&mut self, setpoint: f64, measurement: f64, dt_s: f64) -> f64 {
        self.step_terms(setpoint, measurement, 0.0, dt_s).output
    }

    /// One step with feed-forward `ff` added before the limits; returns all terms.
    ///
    /// `dt_s` must be positive; a non-positive or non-finite `dt_s` returns the previous
    /// output unchanged (or 0) without touching the state.
    pub fn step_terms(&mut self, setpoint: f64, measurement: f64, ff: f64, dt_s: f64) -> PidTerms {
        let c = &self.cfg;
        if !(dt_s.is_finite() && dt_s > 0.0) {
            let u = self.prev_output.unwrap_or(0.0);
            return PidTerms {
                output: u,
                unsaturated: u,
                ..PidTerms::default()
            };
        }
        let e = setpoint - measurement;
        let p = c.kp * e;
        if let Some(y_prev) = self.prev_measurement {
            let tau = c.derivative_filter_s;
            self.derivative =
                tau / (tau + dt_s) * self.derivative - c.kd / (tau + dt_s) * (measurement - y_prev);
        }
        let i = self.integral;
        let d = self.derivative;
        let v = p + i + d + ff;
        let mut u = v.clamp(c.output_min, c.output_max);
        if let Some(u_prev) = self.prev_output {
            let du = c.rate_limit_per_s * dt_s;
            u = u.clamp(u_prev - du, u_prev + du);
        }
        let ki_e = if e.abs() <= c.integral_zone {
            c.ki * e
        } else {
            0.0
        };
        match c.anti_windup {
            AntiWindup::None => self.integral += ki_e * dt_s,
            AntiWindup::Clamping => {
                let saturated_high = v > c.output_max && e > 0.0;
                let saturated_low = v < c.output_min && e < 0.0;
                if !(saturated_high || saturated_low) {
                    self.integral += ki_e * dt_s;
                }
                self.integral = self.integral.clamp(c.output_min, c.output_max);
            }
            AntiWindup::BackCalculation { kt } => {
                self.integral += (ki_e + kt * (u - v)) * dt_s;
            }
        }
        self.prev_measurement = Some(measurement);
        self.prev_output = Some(u);
        PidTerms {
            p,
            i,
            d,
            unsaturated: v,
            output: u,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    fn cfg(kp: f64, ki: f64, kd: f64) -> PidConfig {
        PidConfig {
            kp,
            ki,
            kd,
            anti_windup: AntiWindup::None,
            ..PidConfig::default()
        }
    }

    #[test]
    fn pi_hand_computed_steps() {
        // kp 2, ki 1, dt 0.1, constant error 1: u0 = 2, u1 = 2 + 0.1, u2 = 2 + 0.2.
        let mut pid = Pid::new(cfg(2.0, 1.0, 0.0)).unwrap();
        assert_abs_diff_eq!(pid.step(1.0, 0.0, 0.1), 2.0, epsilon = 1e-12);
        assert_abs_diff_eq!(pid.step(1.0, 0.0, 0.1), 2.1, epsilon = 1e-12);
        assert_abs_diff_eq!(pid.step(1.0, 0.0, 0.1), 2.2, epsilon = 1e-12);
        assert_abs_diff_eq!(pid.integral(), 0.3, epsilon = 1e-12);
    }

    #[test]
    fn derivative_on_measurement_hand_computed_and_no_kick() {
        // kd 0.5, tau 0.1, dt 0.1 → D = 0.5·D_prev − 2.5·Δy.
        let mut c = cfg(0.0, 0.0, 0.5);
        c.derivative_filter_s = 0.1;
        let mut pid = Pid::new(c).unwrap();
        assert_abs_diff_eq!(pid.step(0.0, 0.0, 0.1), 0.0, epsilon = 1e-12);
        // setpoint step: no kick, measurement unchanged
        assert_abs_diff_eq!(pid.step(5.0, 0.0, 0.1), 0.0, epsilon = 1e-12);
        // measurement rises by 0.2: D = −0.5
        assert_abs_diff_eq!(pid.step(5.0, 0.2, 0.1), -0.5, epsilon = 1e-12);
        // measurement holds: D decays by tau/(tau+dt) = 0.5
        assert_abs_diff_eq!(pid.step(5.0, 0.2, 0.1), -0.25, epsilon = 1e-12);
    }

    #[test]
    fn output_and_rate_limits() {
        let mut c = cfg(10.0, 0.0, 0.0);
        c.output_min = -3.0;
        c.output_max = 3.0;
        c.rate_limit_per_s = 10.0;
        let mut pid = Pid::new(c).unwrap();
        assert_abs_diff_eq!(pid.step(1.0, 0.0, 0.1), 3.0, epsilon = 1e-12); // clamp
        // swing to −3 wanted; rate 10/s · 0.1 s = 1 per step
        assert_abs_diff_eq!(pid.step(-1.0, 0.0, 0.1), 2.0, epsilon = 1e-12);
        assert_abs_diff_eq!(pid.step(-1.0, 0.0, 0.1), 1.0, epsilon = 1e-12);
    }

    /// Saturate for a long time, then reverse the error: count steps until the output
    /// leaves saturation.
    fn steps_to_recover(aw: AntiWindup) -> usize {
        let mut c = cfg(1.0, 2.0, 0.0);
        c.output_min = -1.0;
        c.output_max = 1.0;
        c.anti_windup = aw;
        let mut pid = Pid::new(c).unwrap();
        for _ in 0..500 {
            pid.step(10.0, 0.0, 0.01); // e = 10, deep saturation for 5 s
        }
        (0..10_000)
            .position(|_| pid.step(-0.5, 0.0, 0.01) < 0.99)
            .unwrap_or(usize::MAX)
    }

    #[test]
    fn anti_windup_recovers_fast_without_it_slow() {
        let none = steps_to_recover(AntiWindup::None);
        let clamp = steps_to_recover(AntiWindup::Clamping);
        let back = steps_to_recover(AntiWindup::BackCalculation { kt: 2.0 });
        // No anti-windup: integral ≈ 2·10·5 = 100, unwinds at 2·0.5 = 1/s → ~100 s.
        assert!(none > 5_000, "none {none}");
        assert!(clamp <= 2, "clamp {clamp}");
        assert!(back < 50, "back-calculation {back}");
    }

    #[test]
    fn clamping_integral_stays_within_limits() {
        let mut c = cfg(0.0, 5.0, 0.0);
        c.output_min = -2.0;
        c.output_max = 2.0;
        c.anti_windup = AntiWindup::Clamping;
        let mut pid = Pid::new(c).unwrap();
        for _ in 0..1000 {
            pid.step(1.0, 0.0, 0.02);
        }
        assert!(pid.integral() <= 2.0 + 1e-12);
    }

    #[test]
    fn pi_removes_steady_state_error_on_first_order_plant() {
        // y' = (u − y)/0.5 plus a constant disturbance −0.3; PI drives e → 0.
        let mut pid = Pid::new(PidConfig::pi(2.0, 4.0, 10.0)).unwrap();
        let mut y = 0.0;
        let dt = 0.02;
        for _ in 0..1000 {
            let u = pid.step(1.0, y, dt);
            y += dt * ((u - 0.3) - y) / 0.5;
        }
        assert_abs_diff_eq!(y, 1.0, epsilon = 1e-4);
    }

    #[test]
    fn rejects_invalid_configs() {
        let bad = [
            PidConfig {
                kp: -1.0,
                ..PidConfig::default()
            },
            PidConfig {
                ki: f64::NAN,
                ..PidConfig::default()
            },
            PidConfig {
                derivative_filter_s: 0.0,
                ..PidConfig::default()
            },
            PidConfig {
                output_min: 1.0,
                output_max: 1.0,
                ..PidConfig::default()
            },
            PidConfig {
                rate_limit_per_s: 0.0,
                ..PidConfig::default()
            },
            PidConfig {
                anti_windup: AntiWindup::BackCalculation { kt: -1.0 },
                ..PidConfig::default()
            },
        ];
        for c in bad {
            assert!(Pid::new(c).is_err(), "{c:?}");
        }
    }

    #[test]
    fn integral_zone_blocks_large_errors() {
        let mut c = cfg(1.0, 1.0, 0.0);
        c.integral_zone = 0.5;
        let mut pid = Pid::new(c).unwrap();
        pid.step(1.0, 0.0, 0.1);
        assert_eq!(pid.integral(), 0.0);
        pid.step(1.0, 0.6, 0.1);
        assert_abs_diff_eq!(pid.integral(), 0.04, epsilon = 1e-12);
    }

    #[test]
    fn bad_dt_keeps_state() {
        let mut pid = Pid::new(cfg(1.0, 1.0, 0.0)).unwrap();
        let u = pid.step(1.0, 0.0, 0.1);
        assert_abs_diff_eq!(pid.step(1.0, 0.0, f64::NAN), u);
        assert_abs_diff_eq!(pid.step(1.0, 0.0, 0.0), u);
        assert_abs_diff_eq!(pid.integral(), 0.1, epsilon = 1e-12);
    }
}

//! Reference trajectories: position and velocity feed-forward as functions of time.
//!
//! Every generator is a pure function of `t_s` (seconds since the trajectory started);
//! sampling does not allocate. Positions are in whatever frame the caller uses (robot or
//! world), metres.

use nalgebra::Vector3;

use crate::error::{ControlError, finite, non_negative, positive};

/// A sampled reference: where to be and how fast to be moving there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reference {
    /// Position, m.
    pub position_m: Vector3<f64>,
    /// Velocity feed-forward, m/s.
    pub velocity_m_s: Vector3<f64>,
}

/// A reference trajectory.
pub trait Trajectory {
    /// The reference at time `t_s` (clamped to `t_s ≥ 0`).
    fn sample(&self, t_s: f64) -> Reference;
}

fn check_vec(
    config: &'static str,
    field: &'static str,
    v: &Vector3<f64>,
) -> Result<(), ControlError> {
    for x in v.iter() {
        finite(config, field, *x)?;
    }
    Ok(())
}

/// Holds `from` until `t_step_s`, then `to` (zero velocity feed-forward).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Step {
    from: Vector3<f64>,
    to: Vector3<f64>,
    t_step_s: f64,
}

impl Step {
    /// A step from `from` to `to` at `t_step_s ≥ 0`.
    pub fn new(from: Vector3<f64>, to: Vector3<f64>, t_step_s: f64) -> Result<Self, ControlError> {
        check_vec("Step", "from", &from)?;
        check_vec("Step", "to", &to)?;
        non_negative("Step", "t_step_s", t_step_s)?;
        Ok(Self { from, to, t_step_s })
    }
}

impl Trajectory for Step {
    fn sample(&self, t_s: f64) -> Reference {
        Reference {
            position_m: if t_s >= self.t_step_s {
                self.to
            } else {
                self.from
            },
            velocity_m_s: Vector3::zeros(),
        }
    }
}

/// Moves from `from` to `to` at constant velocity between `t_start_s` and
/// `t_start_s + duration_s`, holding the end points outside that interval.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ramp {
    from: Vector3<f64>,
    to: Vector3<f64>,
    t_start_s: f64,
    duration_s: f64,
}

impl Ramp {
    /// A ramp; `duration_s > 0`.
    pub fn new(
        from: Vector3<f64>,
        to: Vector3<f64>,
        t_start_s: f64,
        duration_s: f64,
    ) -> Result<Self, ControlError> {
        check_vec("Ramp", "from", &from)?;
        check_vec("Ramp", "to", &to)?;
        non_negative("Ramp", "t_start_s", t_start_s)?;
        positive("Ramp", "duration_s", duration_s)?;
        Ok(Self {
            from,
            to,
            t_start_s,
            duration_s,
        })
    }
}

impl Trajectory for Ramp {
    fn sample(&self, t_s: f64) -> Reference {
        let s = (t_s - self.t_start_s) / self.duration_s;
        if s <= 0.0 {
            Reference {
                position_m: self.from,
                velocity_m_s: Vector3::zeros(),
            }
        } else if s >= 1.0 {
            Reference {
                position_m: self.to,
                velocity_m_s: Vector3::zeros(),
            }
        } else {
            let d = self.to - self.from;
            Reference {
                position_m: self.from + d * s,
                velocity_m_s: d / self.duration_s,
            }
        }
    }
}

/// A circle in the horizontal (x–y) plane, counter-clockwise seen from +z:
/// `p = c + r (cos(ωt + φ), sin(ωt + φ), 0)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Circle {
    center: Vector3<f64>,
    radius_m: f64,
    omega_rad_s: f64,
    phase_rad: f64,
}

impl Circle {
    /// A circle of `radius_m > 0` run at `period_s > 0` per revolution.
    pub fn new(
        center: Vector3<f64>,
        radius_m: f64,
        period_s: f64,
        phase_rad: f64,
    ) -> Result<Self, ControlError> {
        check_vec("Circle", "center", &center)?;
        positive("Circle", "radius_m", radius_m)?;
        positive("Circle", "period_s", period_s)?;
        finite("Circle", "phase_rad", phase_rad)?;
        Ok(Self {
            center,
            radius_m,
            omega_rad_s: std::f64::consts::TAU / period_s,
            phase_rad,
        })
    }
}

impl Trajectory for Circle {
    fn sample(&self, t_s: f64) -> Reference {
        let a = self.omega_rad_s * t_s.max(0.0) + self.phase_rad;
        let (s, c) = a.sin_cos();
        let r = self.radius_m;
        let w = self.omega_rad_s;
        Reference {
            position_m: self.center + Vector3::new(r * c, r * s, 0.0),
            velocity_m_s: Vector3::new(-r * w * s, r * w * c, 0.0),
        }
    }
}

/// A Lissajous figure: `p_i = c_i + A_i sin(2π f_i t + φ_i)` per axis.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lissajous {
    center: Vector3<f64>,
    amplitude_m: Vector3<f64>,
    frequency_hz: Vector3<f64>,
    phase_rad: Vector3<f64>,
}

impl Lissajous {
    /// A Lissajous figure; amplitudes and frequencies must be non-negative.
    pub fn new(
        center: Vector3<f64>,
        amplitude_m: Vector3<f64>,
        frequency_hz: Vector3<f64>,
        phase_rad: Vector3<f64>,
    ) -> Result<Self, ControlError> {
        check_vec("Lissajous", "center", &center)?;
        check_vec("Lissajous", "phase_rad", &phase_rad)?;
        for (a, f) in amplitude_m.iter().zip(frequency_hz.iter()) {
            non_negative("Lissajous", "amplitude_m", *a)?;
            non_negative("Lissajous", "frequency_hz", *f)?;
        }
        Ok(Self {
            center,
            amplitude_m,
            frequency_hz,
            phase_rad,
        })
    }
}

impl Trajectory for Lissajous {
    fn sample(&self, t_s: f64) -> Reference {
        let t = t_s.max(0.0);
        let mut p = self.center;
        let mut v = Vector3::zeros();
        for i in 0..3 {
            let w = std::f64::consts::TAU * self.frequency_hz[i];
            let (s, c) = (w * t + self.phase_rad[i]).sin_cos();
            p[i] += self.amplitude_m[i] * s;
            v[i] = self.amplitude_m[i] * w * c;
        }
        Reference {
            position_m: p,
            velocity_m_s: v,
        }
    }
}

/// Limits of a jerk-limited move ([`SCurve`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotionLimits {
    /// Speed limit, m/s.
    pub max_speed_m_s: f64,
    /// Acceleration limit, m/s².
    pub max_accel_m_s2: f64,
    /// Jerk limit, m/s³.
    pub max_jerk_m_s3: f64,
}

impl MotionLimits {
    fn validate(&self, config: &'static str) -> Result<(), ControlError> {
        positive(config, "max_speed_m_s", self.max_speed_m_s)?;
        positive(config, "max_accel_m_s2", self.max_accel_m_s2)?;
        positive(config, "max_jerk_m_s3", self.max_jerk_m_s3)
    }
}

/// A rest-to-rest, jerk-limited ("S-curve", seven-phase) move of `distance_m` along a
/// line: jerk ±j ramps the acceleration to at most `a`, the speed rises to at most `v`,
/// cruises, and comes down symmetrically, arriving at rest with zero acceleration. When
/// the move is too short to reach `a` or `v`, the peak acceleration and speed are lowered
/// so that the profile still fits (the peak speed is found by bisection, to 1e-12 of the
/// distance). Position, speed and acceleration are continuous; jerk is piecewise constant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SCurve {
    distance_m: f64,
    jerk: f64,
    /// Length of each jerk phase, s.
    tj_s: f64,
    /// Length of the whole speed-up (and of the slow-down), s.
    ta_s: f64,
    /// Peak acceleration, m/s².
    a_peak: f64,
    /// Peak speed, m/s.
    v_peak: f64,
    /// Total duration, s.
    duration_s: f64,
}

impl SCurve {
    /// Speed-up phase (`tj`, `ta`, peak acceleration) to reach speed `v` from rest.
    fn speed_up(v: f64, a: f64, j: f64) -> (f64, f64, f64) {
        if v * j >= a * a {
            let tj = a / j;
            (tj, v / a + tj, a)
        } else {
            let tj = (v / j).sqrt();
            (tj, 2.0 * tj, j * tj)
        }
    }

    /// The move of `distance_m ≥ 0` under `limits`.
    pub fn new(distance_m: f64, limits: &MotionLimits) -> Result<Self, ControlError> {
        non_negative("SCurve", "distance_m", distance_m)?;
        limits.validate("SCurve")?;
        let (a, j) = (limits.max_accel_m_s2, limits.max_jerk_m_s3);
        let mut v = limits.max_speed_m_s;
        let (mut tj, mut ta, mut ap) = Self::speed_up(v, a, j);
        // Speeding up and slowing down cover v·ta; a shorter move cannot reach v.
        if v * ta > distance_m {
            let (mut lo, mut hi) = (0.0, v);
            for _ in 0..200 {
                let mid = 0.5 * (lo + hi);
                let (_, ta_mid, _) = Self::speed_up(mid, a, j);
                if mid * ta_mid > distance_m {
                    hi = mid;
                } else {
                    lo = mid;
                }
                if hi - lo <= 1e-15 * (1.0 + v) {
                    break;
                }
            }
            v = lo;
            (tj, ta, ap) = Self::speed_up(v, a, j);
        }
        let cruise_s = if v > 0.0 {
            ((distance_m - v * ta) / v).max(0.0)
        } else {
            0.0
        };
        Ok(SCurve {
            distance_m,
            jerk: j,
            tj_s: tj,
            ta_s: ta,
            a_peak: ap,
            v_peak: v,
            duration_s: if v > 0.0 { 2.0 * ta + cruise_s } else { 0.0 },
        })
    }

    /// Duration of the move, s.
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    /// Peak speed reached, m/s.
    pub fn peak_speed_m_s(&self) -> f64 {
        self.v_peak
    }

    /// Peak acceleration reached, m/s².
    pub fn peak_accel_m_s2(&self) -> f64 {
        self.a_peak
    }

    /// Distance covered and speed during the speed-up, `τ ∈ [0, ta]`.
    fn speed_up_at(&self, tau: f64) -> (f64, f64) {
        let (j, tj, ta, ap) = (self.jerk, self.tj_s, self.ta_s, self.a_peak);
        if tau <= tj {
            (j * tau.powi(3) / 6.0, j * tau * tau / 2.0)
        } else if tau <= ta - tj {
            let (s1, v1) = (j * tj.powi(3) / 6.0, j * tj * tj / 2.0);
            let u = tau - tj;
            (s1 + v1 * u + ap * u * u / 2.0, v1 + ap * u)
        } else {
            let (s1, v1) = (j * tj.powi(3) / 6.0, j * tj * tj / 2.0);
            let u2 = ta - 2.0 * tj;
            let (s2, v2) = (s1 + v1 * u2 + ap * u2 * u2 / 2.0, v1 + ap * u2);
            let u = tau - (ta - tj);
            (
                s2 + v2 * u + ap * u * u / 2.0 - j * u.powi(3) / 6.0,
                v2 + ap * u - j * u * u / 2.0,
            )
        }
    }

    /// Acceleration during the speed-up, `τ ∈ [0, ta]`.
    fn speed_up_accel(&self, tau: f64) -> f64 {
        let (j, tj, ta, ap) = (self.jerk, self.tj_s, self.ta_s, self.a_peak);
        if tau <= tj {
            j * tau
        } else if tau <= ta - tj {
            ap
        } else {
            (ap - j * (tau - (ta - tj))).max(0.0)
        }
    }

    /// Acceleration along the move at `t_s`, m/s² (0 outside it).
    pub fn accel_at(&self, t_s: f64) -> f64 {
        if self.duration_s <= 0.0 || t_s <= 0.0 || t_s >= self.duration_s {
            return 0.0;
        }
        if t_s <= self.ta_s {
            self.speed_up_accel(t_s)
        } else if t_s <= self.duration_s - self.ta_s {
            0.0
        } else {
            -self.speed_up_accel(self.duration_s - t_s)
        }
    }

    /// Distance covered and speed at `t_s` (clamped to the move).
    pub fn at(&self, t_s: f64) -> (f64, f64) {
        let t = t_s.clamp(0.0, self.duration_s);
        if self.duration_s <= 0.0 {
            return (self.distance_m, 0.0);
        }
        if t <= self.ta_s {
            self.speed_up_at(t)
        } else if t <= self.duration_s - self.ta_s {
            let (s_a, _) = self.speed_up_at(self.ta_s);
            (s_a + self.v_peak * (t - self.ta_s), self.v_peak)
        } else {
            let (s, v) = self.speed_up_at(self.duration_s - t);
            (self.distance_m - s, v)
        }
    }
}

/// Straight lines through waypoints, stopping at the last one. Either at a constant
/// speed `max_speed_m_s` with velocity steps at the corners ([`Waypoints::new`]), or
/// coming to rest at every waypoint on a jerk-limited [`SCurve`] per leg
/// ([`Waypoints::with_limits`]: continuous velocity and acceleration, what a real vehicle
/// can follow). The points are stored (allocated) once, at construction.
#[derive(Debug, Clone, PartialEq)]
pub struct Waypoints {
    points: Vec<Vector3<f64>>,
    /// Arrival time at each point; `arrival_s[0] = 0`.
    arrival_s: Vec<f64>,
    max_speed_m_s: f64,
    /// Per leg, with limits.
    legs: Vec<SCurve>,
}

impl Waypoints {
    /// A path through `points` (at least one) at `max_speed_m_s > 0`.
    pub fn new(points: Vec<Vector3<f64>>, max_speed_m_s: f64) -> Result<Self, ControlError> {
        if points.is_empty() {
            return Err(ControlError::TooFewPoints {
                trajectory: "Waypoints",
                min: 1,
                got: 0,
            });
        }
        positive("Waypoints", "max_speed_m_s", max_speed_m_s)?;
        for p in &points {
            check_vec("Waypoints", "points", p)?;
        }
        let mut arrival_s = Vec::with_capacity(points.len());
        arrival_s.push(0.0);
        for w in points.windows(2) {
            let last = arrival_s.last().copied().unwrap_or(0.0);
            arrival_s.push(last + (w[1] - w[0]).norm() / max_speed_m_s);
        }
        Ok(Self {
            points,
            arrival_s,
            max_speed_m_s,
            legs: Vec::new(),
        })
    }

    /// A path through `points` (at least one) that stops at each of them, every leg a
    /// jerk-limited [`SCurve`] under `limits`.
    pub fn with_limits(
        points: Vec<Vector3<f64>>,
        limits: &MotionLimits,
    ) -> Result<Self, ControlError> {
        limits.validate("Waypoints")?;
        let mut w = Self::new(points, limits.max_speed_m_s)?;
        let mut legs = Vec::with_capacity(w.points.len().saturating_sub(1));
        for k in 1..w.points.len() {
            let leg = SCurve::new((w.points[k] - w.points[k - 1]).norm(), limits)?;
            w.arrival_s[k] = w.arrival_s[k - 1] + leg.duration_s();
            legs.push(leg);
        }
        w.legs = legs;
        Ok(w)
    }

    /// Time at which the last waypoint is reached, s.
    pub fn duration_s(&self) -> f64 {
        self.arrival_s.last().copied().unwrap_or(0.0)
    }

    /// The speed limit, m/s.
    pub fn max_speed_m_s(&self) -> f64 {
        self.max_speed_m_s
    }
}

impl Waypoints {
    /// Acceleration feed-forward at `t_s`, m/s²: the S-curve's along its leg with
    /// [`Waypoints::with_limits`], zero for the constant-speed path (whose corners are
    /// velocity steps).
    pub fn acceleration_m_s2(&self, t_s: f64) -> Vector3<f64> {
        let t = t_s.max(0.0);
        let k = self.arrival_s.partition_point(|&a| a <= t);
        if k == 0 || k >= self.points.len() {
            return Vector3::zeros();
        }
        match self.legs.get(k - 1) {
            Some(leg) => {
                let d = self.points[k] - self.points[k - 1];
                let n = d.norm();
                if n > 0.0 {
                    d / n * leg.accel_at(t - self.arrival_s[k - 1])
                } else {
                    Vector3::zeros()
                }
            }
            None => Vector3::zeros(),
        }
    }
}

impl Trajectory for Waypoints {
    fn sample(&self, t_s: f64) -> Reference {
        let t = t_s.max(0.0);
        // First arrival time strictly after t: the segment ends there.
        let k = self.arrival_s.partition_point(|&a| a <= t);
        if k == 0 || k >= self.points.len() {
            let p = if k == 0 {
                self.points[0]
            } else {
                self.points[self.points.len() - 1]
            };
            return Reference {
                position_m: p,
                velocity_m_s: Vector3::zeros(),
            };
        }
        let (a, b) = (self.points[k - 1], self.points[k]);
        let (ta, tb) = (self.arrival_s[k - 1], self.arrival_s[k]);
        if let Some(leg) = self.legs.get(k - 1) {
            let d = b - a;
            let n = d.norm();
            let dir = if n > 0.0 { d / n } else { Vector3::zeros() };
            let (s, v) = leg.at(t - ta);
            return Reference {
                position_m: a + dir * s,
                velocity_m_s: dir * v,
            };
        }
        let v = (b - a) / (tb - ta);
        Reference {
            position_m: a + v * (t - ta),
            velocity_m_s: v,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_abs_diff_eq;

    fn v(x: f64, y: f64, z: f64) -> Vector3<f64> {
        Vector3::new(x, y, z)
    }

    /// Velocity feed-forward equals the numerical derivative of position.
    fn check_velocity_consistent(t: &dyn Trajectory, times: &[f64]) {
        let h = 1e-6;
        for &s in times {
            let num = (t.sample(s + h).position_m - t.sample(s - h).position_m) / (2.0 * h);
            assert_abs_diff_eq!(num, t.sample(s).velocity_m_s, epsilon = 1e-5);
        }
    }

    #[test]
    fn step_and_ramp() {
        let s = Step::new(v(0.0, 0.0, 0.0), v(1.0, 2.0, 3.0), 1.0).unwrap();
        assert_eq!(s.sample(0.99).position_m, v(0.0, 0.0, 0.0));
        assert_eq!(s.sample(1.0).position_m, v(1.0, 2.0, 3.0));
        let r = Ramp::new(v(0.0, 0.0, 0.0), v(2.0, 0.0, 0.0), 1.0, 2.0).unwrap();
        assert_abs_diff_eq!(r.sample(2.0).position_m, v(1.0, 0.0, 0.0), epsilon = 1e-12);
        assert_abs_diff_eq!(
            r.sample(2.0).velocity_m_s,
            v(1.0, 0.0, 0.0),
            epsilon = 1e-12
        );
        assert_eq!(r.sample(5.0).position_m, v(2.0, 0.0, 0.0));
        assert_eq!(r.sample(5.0).velocity_m_s, Vector3::zeros());
        assert!(Ramp::new(v(0.0, 0.0, 0.0), v(1.0, 0.0, 0.0), 0.0, 0.0).is_err());
    }

    #[test]
    fn circle_radius_and_velocity() {
        let c = Circle::new(v(1.0, 1.0, 0.5), 0.2, 4.0, 0.0).unwrap();
        for t in [0.0, 0.3, 1.0, 2.7] {
            let r = c.sample(t);
            assert_abs_diff_eq!(
                (r.position_m - v(1.0, 1.0, 0.5)).norm(),
                0.2,
                epsilon = 1e-12
            );
            assert_abs_diff_eq!(
                r.velocity_m_s.norm(),
                0.2 * std::f64::consts::TAU / 4.0,
                epsilon = 1e-12
            );
        }
        assert_abs_diff_eq!(c.sample(1.0).position_m, v(1.0, 1.2, 0.5), epsilon = 1e-12);
        check_velocity_consistent(&c, &[0.1, 1.3, 3.9]);
    }

    #[test]
    fn lissajous_velocity_consistent() {
        let l = Lissajous::new(
            v(0.0, 0.0, 1.0),
            v(0.3, 0.2, 0.1),
            v(0.5, 1.0, 0.25),
            v(0.0, 1.0, 0.0),
        )
        .unwrap();
        check_velocity_consistent(&l, &[0.1, 0.77, 2.5]);
        assert!(
            Lissajous::new(
                v(0.0, 0.0, 0.0),
                v(-1.0, 0.0, 0.0),
                v(1.0, 1.0, 1.0),
                v(0.0, 0.0, 0.0)
            )
            .is_err()
        );
    }

    #[test]
    fn waypoints_respect_speed_limit_and_pass_through_points() {
        let pts = vec![v(0.0, 0.0, 0.0), v(3.0, 4.0, 0.0), v(3.0, 4.0, 1.0)];
        let w = Waypoints::new(pts, 2.0).unwrap();
        assert_abs_diff_eq!(w.duration_s(), 2.5 + 0.5, epsilon = 1e-12);
        assert_abs_diff_eq!(w.sample(2.5).position_m, v(3.0, 4.0, 0.0), epsilon = 1e-12);
        assert_abs_diff_eq!(w.sample(1.25).position_m, v(1.5, 2.0, 0.0), epsilon = 1e-12);
        assert_eq!(w.sample(10.0).position_m, v(3.0, 4.0, 1.0));
        assert_eq!(w.sample(10.0).velocity_m_s, Vector3::zeros());
        for i in 0..300 {
            let r = w.sample(f64::from(i) * 0.01);
            assert!(r.velocity_m_s.norm() <= 2.0 + 1e-12);
        }
        check_velocity_consistent(&w, &[0.3, 2.7]);
        assert!(Waypoints::new(vec![], 1.0).is_err());
        let single = Waypoints::new(vec![v(1.0, 2.0, 3.0)], 1.0).unwrap();
        assert_eq!(single.sample(5.0).position_m, v(1.0, 2.0, 3.0));
    }

    fn limits(v: f64, a: f64, j: f64) -> MotionLimits {
        MotionLimits {
            max_speed_m_s: v,
            max_accel_m_s2: a,
            max_jerk_m_s3: j,
        }
    }

    /// Numerical speed, acceleration and jerk of `c` stay within the limits, the speed
    /// is the derivative of the distance, and the move ends at `distance` at rest.
    fn check_profile(c: &SCurve, distance: f64, l: &MotionLimits) {
        let h = 1e-4;
        let n = 2000;
        let t_end = c.duration_s();
        let mut last_s = 0.0;
        for i in 0..=n {
            let t = t_end * f64::from(i) / f64::from(n);
            let (s, v) = c.at(t);
            assert!(s >= last_s - 1e-12, "distance goes backwards at {t}");
            last_s = s;
            assert!(
                v >= -1e-12 && v <= l.max_speed_m_s * (1.0 + 1e-9),
                "v {v} at {t}"
            );
            let num_v = (c.at(t + h).0 - c.at(t - h).0) / (2.0 * h);
            if t > h && t < t_end - h {
                assert_abs_diff_eq!(num_v, v, epsilon = 1e-6);
            }
            let acc = (c.at(t + h).1 - c.at(t - h).1) / (2.0 * h);
            assert!(
                acc.abs() <= l.max_accel_m_s2 * (1.0 + 1e-6) + 1e-9,
                "a {acc} at {t}"
            );
            // Acceleration is continuous, so its finite difference is bounded by the jerk.
            let jerk = (c.at(t + h).1 - 2.0 * v + c.at(t - h).1) / (h * h);
            assert!(
                jerk.abs() <= l.max_jerk_m_s3 * (1.0 + 1e-3) + 1e-3,
                "j {jerk} at {t}"
            );
        }
        for i in 1..n {
            let t = t_end * f64::from(i) / f64::from(n);
            let num_a = (c.at(t + h).1 - c.at(t - h).1) / (2.0 * h);
            assert_abs_diff_eq!(num_a, c.accel_at(t), epsilon = l.max_jerk_m_s3 * h * 2.0);
        }
        assert_abs_diff_eq!(c.at(t_end).0, distance, epsilon = 1e-9);
        assert_eq!(c.at(t_end).1, 0.0);
        assert_eq!(c.at(0.0), (0.0, 0.0));
    }

    #[test]
    fn s_curve_long_move_matches_the_textbook_duration() {
        // Reaches both limits (v·j ≥ a²): T = D/v + v/a + a/j.
        let l = limits(0.5, 1.0, 5.0);
        let c = SCurve::new(2.0, &l).unwrap();
        assert_abs_diff_eq!(
            c.duration_s(),
            2.0 / 0.5 + 0.5 / 1.0 + 1.0 / 5.0,
            epsilon = 1e-12
        );
        assert_abs_diff_eq!(c.peak_speed_m_s(), 0.5, epsilon = 1e-12);
        assert_abs_diff_eq!(c.peak_accel_m_s2(), 1.0, epsilon = 1e-12);
        // Midway it cruises at the peak speed, at the midpoint (symmetry).
        assert_abs_diff_eq!(c.at(c.duration_s() / 2.0).0, 1.0, epsilon = 1e-12);
        assert_abs_diff_eq!(c.at(c.duration_s() / 2.0).1, 0.5, epsilon = 1e-12);
        check_profile(&c, 2.0, &l);
        // Jerk-bound only (v·j < a²): T = D/v + 2·sqrt(v/j).
        let l = limits(0.5, 10.0, 5.0);
        let c = SCurve::new(2.0, &l).unwrap();
        assert_abs_diff_eq!(
            c.duration_s(),
            2.0 / 0.5 + 2.0 * (0.5f64 / 5.0).sqrt(),
            epsilon = 1e-12
        );
        check_profile(&c, 2.0, &l);
    }

    #[test]
    fn s_curve_short_moves_lower_the_peaks_and_still_fit() {
        for (d, l) in [
            (0.1, limits(0.5, 1.0, 5.0)),
            (0.01, limits(0.5, 1.0, 5.0)),
            (0.3, limits(2.0, 1.0, 50.0)),
            (1e-6, limits(1.0, 1.0, 1.0)),
        ] {
            let c = SCurve::new(d, &l).unwrap();
            assert!(c.peak_speed_m_s() < l.max_speed_m_s);
            check_profile(&c, d, &l);
            // The peak is reached exactly at the midpoint: no cruise.
            assert_abs_diff_eq!(c.at(c.duration_s() / 2.0).0, d / 2.0, epsilon = 1e-9);
        }
        let zero = SCurve::new(0.0, &limits(1.0, 1.0, 1.0)).unwrap();
        assert_eq!(zero.duration_s(), 0.0);
        assert_eq!(zero.at(1.0), (0.0, 0.0));
        assert!(SCurve::new(-1.0, &limits(1.0, 1.0, 1.0)).is_err());
        assert!(SCurve::new(1.0, &limits(1.0, f64::NAN, 1.0)).is_err());
        assert!(SCurve::new(1.0, &limits(1.0, 1.0, 0.0)).is_err());
    }

    #[test]
    fn limited_waypoints_stop_at_every_point_with_continuous_velocity() {
        let pts = vec![
            v(0.0, 0.0, 1.0),
            v(0.0, 0.3, 1.0),
            v(0.0, 0.3, 1.3),
            v(0.0, 0.0, 1.0),
        ];
        let l = limits(0.5, 1.0, 4.0);
        let w = Waypoints::with_limits(pts.clone(), &l).unwrap();
        let mut t_arrive = 0.0;
        for (k, leg) in pts.windows(2).enumerate() {
            let c = SCurve::new((leg[1] - leg[0]).norm(), &l).unwrap();
            t_arrive += c.duration_s();
            let r = w.sample(t_arrive);
            assert_abs_diff_eq!(r.position_m, pts[k + 1], epsilon = 1e-9);
            assert!(r.velocity_m_s.norm() < 1e-9);
        }
        assert_abs_diff_eq!(w.duration_s(), t_arrive, epsilon = 1e-12);
        // No velocity steps: consecutive samples 1 ms apart differ by ≤ a·dt.
        let mut last = w.sample(0.0).velocity_m_s;
        for i in 1..(t_arrive * 1000.0) as usize {
            let r = w.sample(i as f64 * 1e-3);
            assert!((r.velocity_m_s - last).norm() <= 1.0 * 1e-3 * (1.0 + 1e-6));
            assert!(r.velocity_m_s.norm() <= 0.5 + 1e-9);
            last = r.velocity_m_s;
        }
        check_velocity_consistent(&w, &[0.2, 1.1, 2.0]);
        for t in [0.1, 0.45, 0.9, 1.3, 2.2] {
            let h = 1e-5;
            let num = (w.sample(t + h).velocity_m_s - w.sample(t - h).velocity_m_s) / (2.0 * h);
            assert_abs_diff_eq!(num, w.acceleration_m_s2(t), epsilon = 1e-3);
        }
        assert_eq!(w.acceleration_m_s2(100.0), Vector3::zeros());
        assert!(Waypoints::with_limits(pts, &limits(0.5, -1.0, 4.0)).is_err());
    }
}

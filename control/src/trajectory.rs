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

/// Straight lines through waypoints at a constant speed `max_speed_m_s`, stopping at
/// the last one. The points are stored (allocated) once, at construction.
#[derive(Debug, Clone, PartialEq)]
pub struct Waypoints {
    points: Vec<Vector3<f64>>,
    /// Arrival time at each point; `arrival_s[0] = 0`.
    arrival_s: Vec<f64>,
    max_speed_m_s: f64,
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
        })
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
}

//! The flight plan of one vehicle: the position reference as a function of flight time
//! (seconds since the first command armed the vehicle), and the phase it is in.
//!
//! ```text
//! 0 ── takeoff ramp ──► takeoff_s ── settle ──► [waypoints ── settle ──►] hover …
//! ```
//!
//! The take-off is a constant-velocity ramp from the start position to the hover point
//! (with its velocity as feed-forward); the optional waypoint tour stops at every
//! waypoint on a jerk-limited S-curve per leg (like PX4's auto mode with its jerk-limited
//! trajectory generator) and ends back at the hover point. The *settle* phases are the time after a
//! manoeuvre that the hover figures leave out.

use nalgebra::Vector3;
use ocellus_control::trajectory::{MotionLimits, Ramp, Reference, Trajectory, Waypoints};

use crate::flight::FlightError;

/// Seconds after a manoeuvre before the vehicle counts as hovering: 2 s, about three
/// time constants of the PX4-default position loop (1/0.95 s).
pub const SETTLE_S: f64 = 2.0;

/// Where in the plan the vehicle is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Phase {
    /// Climbing from the start to the hover point.
    Takeoff,
    /// Just after a manoeuvre.
    Settle,
    /// Flying the waypoint tour.
    Waypoints,
    /// Holding the hover point.
    Hover,
}

/// A vehicle's flight plan.
#[derive(Debug, Clone)]
pub struct FlightPlan {
    takeoff: Ramp,
    takeoff_s: f64,
    hover_m: Vector3<f64>,
    /// Start time and the tour.
    tour: Option<(f64, Waypoints)>,
}

impl FlightPlan {
    /// Take off from `start_m` to `hover_m` in `takeoff_s`, then hover.
    pub fn new(
        start_m: Vector3<f64>,
        hover_m: Vector3<f64>,
        takeoff_s: f64,
    ) -> Result<Self, FlightError> {
        if !(hover_m.iter().all(|v| v.is_finite()) && hover_m.z > 0.0) {
            return Err(FlightError::Config(format!(
                "hover point {hover_m:?} must be finite and above the ground"
            )));
        }
        let takeoff = Ramp::new(start_m, hover_m, 0.0, takeoff_s)
            .map_err(|e| FlightError::Config(format!("take-off: {e}")))?;
        Ok(FlightPlan {
            takeoff,
            takeoff_s,
            hover_m,
            tour: None,
        })
    }

    /// Adds a tour through `points` (relative to the hover point, m) under `limits`
    /// (speed, acceleration, jerk), stopping at each, starting after the take-off has
    /// settled and ending back at the hover point.
    pub fn with_tour(
        mut self,
        points_rel_m: &[Vector3<f64>],
        limits: &MotionLimits,
    ) -> Result<Self, FlightError> {
        let mut pts = Vec::with_capacity(points_rel_m.len() + 2);
        pts.push(self.hover_m);
        pts.extend(points_rel_m.iter().map(|p| self.hover_m + p));
        pts.push(self.hover_m);
        let w = Waypoints::with_limits(pts, limits)
            .map_err(|e| FlightError::Config(format!("waypoints: {e}")))?;
        self.tour = Some((self.takeoff_s + SETTLE_S, w));
        Ok(self)
    }

    /// The hover point.
    pub fn hover_m(&self) -> Vector3<f64> {
        self.hover_m
    }

    /// Flight time at which the hover phase begins (all manoeuvres settled), s.
    pub fn hover_from_s(&self) -> f64 {
        match &self.tour {
            Some((t0, w)) => t0 + w.duration_s() + SETTLE_S,
            None => self.takeoff_s + SETTLE_S,
        }
    }

    /// The tour's time span, if there is one.
    pub fn tour_span_s(&self) -> Option<(f64, f64)> {
        self.tour.as_ref().map(|(t0, w)| (*t0, t0 + w.duration_s()))
    }

    /// Acceleration feed-forward at flight time `t_s`, m/s² (non-zero only on the tour's
    /// S-curves).
    pub fn acceleration_m_s2(&self, t_s: f64) -> Vector3<f64> {
        match &self.tour {
            Some((t0, w)) if t_s >= *t0 => w.acceleration_m_s2(t_s - t0),
            _ => Vector3::zeros(),
        }
    }

    /// Reference and phase at flight time `t_s`.
    pub fn reference(&self, t_s: f64) -> (Reference, Phase) {
        if t_s < self.takeoff_s {
            return (self.takeoff.sample(t_s), Phase::Takeoff);
        }
        let hold = Reference {
            position_m: self.hover_m,
            velocity_m_s: Vector3::zeros(),
        };
        match &self.tour {
            Some((t0, w)) if t_s >= *t0 && t_s < t0 + w.duration_s() => {
                (w.sample(t_s - t0), Phase::Waypoints)
            }
            _ if t_s < self.hover_from_s() => (hold, Phase::Settle),
            _ => (hold, Phase::Hover),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phases_in_order_with_the_ramp_feed_forward() {
        // Each 0.5 m leg at ≤ 0.5 m/s, ≤ 50 m/s², ≤ 5000 m/s³ takes
        // D/v + v/a + a/j = 1 + 0.01 + 0.01 = 1.02 s, stopping at the far point.
        let limits = MotionLimits {
            max_speed_m_s: 0.5,
            max_accel_m_s2: 50.0,
            max_jerk_m_s3: 5000.0,
        };
        let p = FlightPlan::new(Vector3::zeros(), Vector3::new(0.0, 0.0, 1.0), 2.0)
            .unwrap()
            .with_tour(&[Vector3::new(0.5, 0.0, 0.0)], &limits)
            .unwrap();
        let (r, ph) = p.reference(1.0);
        assert_eq!(ph, Phase::Takeoff);
        assert!((r.position_m.z - 0.5).abs() < 1e-12 && (r.velocity_m_s.z - 0.5).abs() < 1e-12);
        assert_eq!(p.reference(3.0).1, Phase::Settle);
        // Tour from 4 s: out (1.02 s), at rest at the far point, back (1.02 s).
        let (r, ph) = p.reference(4.51);
        assert_eq!(ph, Phase::Waypoints);
        assert!((r.position_m.x - 0.25).abs() < 1e-9 && (r.velocity_m_s.x - 0.5).abs() < 1e-9);
        let (r, _) = p.reference(5.02);
        assert!((r.position_m.x - 0.5).abs() < 1e-9 && r.velocity_m_s.norm() < 1e-9);
        let (t0, t1) = p.tour_span_s().unwrap();
        assert!((t0 - 4.0).abs() < 1e-12 && (t1 - 6.04).abs() < 1e-9);
        assert_eq!(p.reference(7.0).1, Phase::Settle);
        assert!((p.hover_from_s() - 8.04).abs() < 1e-9);
        assert_eq!(p.reference(8.0).1, Phase::Settle);
        let (r, ph) = p.reference(8.1);
        assert_eq!(ph, Phase::Hover);
        assert_eq!(r.position_m, Vector3::new(0.0, 0.0, 1.0));
    }

    #[test]
    fn bad_plans_are_refused() {
        assert!(FlightPlan::new(Vector3::zeros(), Vector3::new(0.0, 0.0, -1.0), 2.0).is_err());
        assert!(FlightPlan::new(Vector3::zeros(), Vector3::new(0.0, 0.0, 1.0), 0.0).is_err());
        let p = FlightPlan::new(Vector3::zeros(), Vector3::new(0.0, 0.0, 1.0), 2.0).unwrap();
        assert!(
            p.with_tour(
                &[Vector3::new(f64::NAN, 0.0, 0.0)],
                &MotionLimits {
                    max_speed_m_s: 0.5,
                    max_accel_m_s2: 1.0,
                    max_jerk_m_s3: 4.0
                }
            )
            .is_err()
        );
    }
}

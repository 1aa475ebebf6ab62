//! The flight plan of one vehicle: the position reference as a function of flight time
//! (seconds since the first command armed the vehicle), and the phase it is in.
//!
//! ```text
//! 0 ── takeoff ramp ──► takeoff_s ── settle ──► [waypoints ── settle ──►] hover …
//! ```
//!
//! The take-off is a constant-velocity ramp from the start position to the hover point
//! (with its velocity as feed-forward); the optional waypoint tour is flown at a constant
//! speed and ends back at the hover point. The *settle* phases are the time after a
//! manoeuvre that the hover figures leave out.

use control::trajectory::{Ramp, Reference, Trajectory, Waypoints};
use nalgebra::Vector3;

use crate::servo::quadrotor::QuadrotorError;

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
    ) -> Result<Self, QuadrotorError> {
        if !(hover_m.iter().all(|v| v.is_finite()) && hover_m.z > 0.0) {
            return Err(QuadrotorError::Config(format!(
                "hover point {hover_m:?} must be finite and above the ground"
            )));
        }
        let takeoff = Ramp::new(start_m, hover_m, 0.0, takeoff_s)
            .map_err(|e| QuadrotorError::Config(format!("take-off: {e}")))?;
        Ok(FlightPlan {
            takeoff,
            takeoff_s,
            hover_m,
            tour: None,
        })
    }

    /// Adds a tour through `points` (relative to the hover point, m) at `speed_m_s`,
    /// starting after the take-off has settled and ending back at the hover point.
    pub fn with_tour(
        mut self,
        points_rel_m: &[Vector3<f64>],
        speed_m_s: f64,
    ) -> Result<Self, QuadrotorError> {
        let mut pts = Vec::with_capacity(points_rel_m.len() + 2);
        pts.push(self.hover_m);
        pts.extend(points_rel_m.iter().map(|p| self.hover_m + p));
        pts.push(self.hover_m);
        let w = Waypoints::new(pts, speed_m_s)
            .map_err(|e| QuadrotorError::Config(format!("waypoints: {e}")))?;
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
        let p = FlightPlan::new(Vector3::zeros(), Vector3::new(0.0, 0.0, 1.0), 2.0)
            .unwrap()
            .with_tour(&[Vector3::new(0.5, 0.0, 0.0)], 0.5)
            .unwrap();
        let (r, ph) = p.reference(1.0);
        assert_eq!(ph, Phase::Takeoff);
        assert!((r.position_m.z - 0.5).abs() < 1e-12 && (r.velocity_m_s.z - 0.5).abs() < 1e-12);
        assert_eq!(p.reference(3.0).1, Phase::Settle);
        // Tour from 4 s: out 0.5 m at 0.5 m/s (1 s), back (1 s).
        let (r, ph) = p.reference(4.5);
        assert_eq!(ph, Phase::Waypoints);
        assert!((r.position_m.x - 0.25).abs() < 1e-12 && (r.velocity_m_s.x - 0.5).abs() < 1e-12);
        assert_eq!(p.tour_span_s(), Some((4.0, 6.0)));
        assert_eq!(p.reference(7.0).1, Phase::Settle);
        assert!((p.hover_from_s() - 8.0).abs() < 1e-12);
        let (r, ph) = p.reference(8.0);
        assert_eq!(ph, Phase::Hover);
        assert_eq!(r.position_m, Vector3::new(0.0, 0.0, 1.0));
    }

    #[test]
    fn bad_plans_are_refused() {
        assert!(FlightPlan::new(Vector3::zeros(), Vector3::new(0.0, 0.0, -1.0), 2.0).is_err());
        assert!(FlightPlan::new(Vector3::zeros(), Vector3::new(0.0, 0.0, 1.0), 0.0).is_err());
        let p = FlightPlan::new(Vector3::zeros(), Vector3::new(0.0, 0.0, 1.0), 2.0).unwrap();
        assert!(
            p.with_tour(&[Vector3::new(f64::NAN, 0.0, 0.0)], 0.5)
                .is_err()
        );
    }
}

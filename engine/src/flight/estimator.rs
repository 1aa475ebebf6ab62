//! Vision state estimator of one vehicle: the fusion stage's rigid-body pose → position,
//! velocity and yaw for the position controller, as a [`RawMeasurement`] for the
//! watchdog.
//!
//! **Fresh or not.** Only a pose measured this frame set counts: `POSE_KABSCH` (≥ 3
//! triangulated markers) or `POSE_RAYS` (ray refinement from the prediction).
//! `POSE_PREDICTED` (the tracker coasting), `POSE_NONE`, a body missing from the message,
//! a non-finite value or a quaternion far from unit norm are *no fresh measurement*: the
//! estimator keeps its last estimate, whose stamp then ages until the watchdog refuses
//! it. A pose not newer than the last one (a replayed message) is ignored.
//!
//! **Velocity.** The wire carries the body's (filtered) position but no velocity, so the
//! estimator runs its own constant-velocity Kalman filter per axis on the exposure
//! stamps (`exposure_ns`, the instant the position describes):
//!
//! ```text
//! x = (p, v),  F = [[1, dt], [0, 1]],  Q = q [[dt³/3, dt²/2], [dt²/2, dt]],  R = σ²
//! ```
//!
//! A gap longer than [`EstimatorConfig::reset_gap_s`] restarts the filter at the new
//! position with zero velocity (its variance large), since the old velocity means
//! nothing after an outage.
//!
//! **Stamp.** The measurement keeps `exposure_ns` as its stamp and the position at that
//! instant (no forward prediction), so the watchdog's age is the real end-to-end
//! latency exposure → controller.
//!
//! **Yaw** from the quaternion `q_world_body` (world z up, body FLU), ZYX:
//! `ψ = atan2(2(w z + x y), 1 − 2(y² + z²))`.

use nalgebra::Vector3;
use ocellus_control::watchdog::RawMeasurement;

use crate::flight::FlightError;
use crate::wire::{
    POSE_KABSCH, POSE_NONE, POSE_PREDICTED, POSE_RAYS, RigidBodyPose, TracksMessage,
};

/// Estimator settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimatorConfig {
    /// White-noise acceleration spectral density `q`, m²/s³ per axis. 4: √(q/dt) ≈
    /// 14 m/s² RMS at 50 Hz — a vehicle pushed by a gust or tilting 45° moves that hard,
    /// so the filter never lags a manoeuvre by more than a frame.
    pub accel_psd_m2_s3: f64,
    /// Standard deviation of one pose's position, m, per axis. 1 mm: twice the tracker's
    /// 0.5 mm point sigma (the body position is already averaged over its markers, but
    /// the tracker's own filter makes successive poses correlated).
    pub sigma_m: f64,
    /// Standard deviation of the velocity when the filter (re)starts, m/s. 0.5.
    pub initial_velocity_sigma_m_s: f64,
    /// A gap between fresh poses longer than this restarts the filter, s. 0.25.
    pub reset_gap_s: f64,
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        EstimatorConfig {
            accel_psd_m2_s3: 4.0,
            sigma_m: 1e-3,
            initial_velocity_sigma_m_s: 0.5,
            reset_gap_s: 0.25,
        }
    }
}

impl EstimatorConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), FlightError> {
        for (field, v) in [
            ("accel_psd_m2_s3", self.accel_psd_m2_s3),
            ("sigma_m", self.sigma_m),
            (
                "initial_velocity_sigma_m_s",
                self.initial_velocity_sigma_m_s,
            ),
            ("reset_gap_s", self.reset_gap_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(FlightError::Config(format!(
                    "estimator.{field} = {v}: must be finite and > 0"
                )));
            }
        }
        Ok(())
    }
}

/// What the estimator made of each message.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub struct EstimatorCounters {
    /// Fresh poses used (Kabsch or rays).
    pub fresh: u64,
    /// Of those, from the ray fallback.
    pub rays: u64,
    /// Messages in which the body was only predicted (coasting).
    pub predicted: u64,
    /// Messages without the body, or with `POSE_NONE`.
    pub missing: u64,
    /// Poses refused: non-finite, not a unit quaternion, unknown method, not newer.
    pub rejected: u64,
    /// Filter restarts after a gap.
    pub resets: u64,
}

/// One axis of the constant-velocity filter.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
struct Axis {
    p: f64,
    v: f64,
    /// Covariance `[[pp, pv], [pv, vv]]`.
    pp: f64,
    pv: f64,
    vv: f64,
}

impl Axis {
    fn start(p: f64, r: f64, vv: f64) -> Self {
        Axis {
            p,
            v: 0.0,
            pp: r,
            pv: 0.0,
            vv,
        }
    }

    fn predict_update(&mut self, z: f64, dt: f64, q: f64, r: f64) {
        // Predict.
        self.p += self.v * dt;
        let pp = self.pp + 2.0 * dt * self.pv + dt * dt * self.vv + q * dt * dt * dt / 3.0;
        let pv = self.pv + dt * self.vv + q * dt * dt / 2.0;
        let vv = self.vv + q * dt;
        // Update with z = p + noise.
        let s = pp + r;
        let (kp, kv) = (pp / s, pv / s);
        let y = z - self.p;
        self.p += kp * y;
        self.v += kv * y;
        self.pp = (1.0 - kp) * pp;
        self.pv = (1.0 - kp) * pv;
        self.vv = vv - kv * pv;
    }
}

/// Yaw (ZYX, about world z) of `q = [w, x, y, z]`, rad.
pub fn yaw_of_wxyz(q: &[f64; 4]) -> f64 {
    let [w, x, y, z] = *q;
    (2.0 * (w * z + x * y)).atan2(1.0 - 2.0 * (y * y + z * z))
}

/// The estimator of one vehicle (one rigid body). Does not allocate.
#[derive(Debug, Clone)]
pub struct VisionEstimator {
    cfg: EstimatorConfig,
    body_id: u32,
    axes: [Axis; 3],
    last: Option<RawMeasurement>,
    counters: EstimatorCounters,
}

impl VisionEstimator {
    /// An estimator for rigid body `body_id` (the rig's body IDs count from 1).
    pub fn new(body_id: u32, cfg: EstimatorConfig) -> Result<Self, FlightError> {
        cfg.validate()?;
        Ok(VisionEstimator {
            cfg,
            body_id,
            axes: [Axis::default(); 3],
            last: None,
            counters: EstimatorCounters::default(),
        })
    }

    /// The body this estimator follows.
    pub fn body_id(&self) -> u32 {
        self.body_id
    }

    /// Counters so far.
    pub fn counters(&self) -> &EstimatorCounters {
        &self.counters
    }

    /// The latest estimate (from the last fresh pose), for the watchdog; `None` before
    /// the first fresh pose.
    pub fn last(&self) -> Option<&RawMeasurement> {
        self.last.as_ref()
    }

    /// Takes one tracks message; returns the new estimate when it held a fresh pose of
    /// this body.
    pub fn update(&mut self, msg: &TracksMessage) -> Option<RawMeasurement> {
        match msg.bodies().iter().find(|b| b.id == self.body_id) {
            Some(b) => self.update_pose(msg.stamps.exposure_ns, b),
            None => {
                self.counters.missing += 1;
                None
            }
        }
    }

    /// Takes one pose of this body measured at `exposure_ns`.
    pub fn update_pose(&mut self, exposure_ns: u64, b: &RigidBodyPose) -> Option<RawMeasurement> {
        match b.method {
            POSE_KABSCH | POSE_RAYS => {}
            POSE_PREDICTED => {
                self.counters.predicted += 1;
                return None;
            }
            POSE_NONE => {
                self.counters.missing += 1;
                return None;
            }
            _ => {
                self.counters.rejected += 1;
                return None;
            }
        }
        let n2: f64 = b.quaternion.iter().map(|c| c * c).sum();
        let finite = b
            .position
            .iter()
            .chain(b.quaternion.iter())
            .all(|v| v.is_finite());
        if !finite || !(0.81..=1.21).contains(&n2) {
            self.counters.rejected += 1;
            return None;
        }
        if self.last.is_some_and(|l| exposure_ns <= l.stamp_ns) {
            self.counters.rejected += 1;
            return None;
        }
        let n = n2.sqrt();
        let q = b.quaternion.map(|c| c / n);
        let r = self.cfg.sigma_m * self.cfg.sigma_m;
        let vv = self.cfg.initial_velocity_sigma_m_s * self.cfg.initial_velocity_sigma_m_s;
        let gap_s = self.last.map(|l| (exposure_ns - l.stamp_ns) as f64 * 1e-9);
        match gap_s {
            Some(dt) if dt <= self.cfg.reset_gap_s => {
                for (a, z) in self.axes.iter_mut().zip(b.position) {
                    a.predict_update(z, dt, self.cfg.accel_psd_m2_s3, r);
                }
            }
            other => {
                if other.is_some() {
                    self.counters.resets += 1;
                }
                for (a, z) in self.axes.iter_mut().zip(b.position) {
                    *a = Axis::start(z, r, vv);
                }
            }
        }
        self.counters.fresh += 1;
        if b.method == POSE_RAYS {
            self.counters.rays += 1;
        }
        let m = RawMeasurement {
            stamp_ns: exposure_ns,
            position_m: Vector3::new(self.axes[0].p, self.axes[1].p, self.axes[2].p),
            velocity_m_s: Vector3::new(self.axes[0].v, self.axes[1].v, self.axes[2].v),
            yaw_rad: yaw_of_wxyz(&q),
        };
        self.last = Some(m);
        Some(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    const MS: u64 = 1_000_000;

    fn pose(method: u32, p: [f64; 3], yaw: f64) -> RigidBodyPose {
        let q = UnitQuaternion::from_euler_angles(0.05, -0.1, yaw);
        let q = q.quaternion();
        RigidBodyPose {
            id: 2,
            method,
            markers: 5,
            position: p,
            quaternion: [q.w, q.i, q.j, q.k],
            ..Default::default()
        }
    }

    #[test]
    fn yaw_by_hand() {
        // Pure yaw ψ: q = (cos ψ/2, 0, 0, sin ψ/2).
        let h = 0.6f64;
        assert!((yaw_of_wxyz(&[h.cos(), 0.0, 0.0, h.sin()]) - 1.2).abs() < 1e-12);
        // 180° about x (upside down, nose still +x): yaw 0.
        assert!(yaw_of_wxyz(&[0.0, 1.0, 0.0, 0.0]).abs() < 1e-12);
        // Roll and pitch do not leak into yaw.
        let q = UnitQuaternion::from_euler_angles(0.3, -0.4, -2.5);
        let q = q.quaternion();
        assert!((yaw_of_wxyz(&[q.w, q.i, q.j, q.k]) + 2.5).abs() < 1e-12);
    }

    #[test]
    fn constant_velocity_is_recovered_and_the_stamp_is_the_exposure() {
        let mut e = VisionEstimator::new(2, EstimatorConfig::default()).unwrap();
        let v = [0.4, -0.2, 0.1];
        let mut last = None;
        for k in 0..100u64 {
            let t = k as f64 * 0.01;
            let p = [1.0 + v[0] * t, v[1] * t, 1.0 + v[2] * t];
            last = e.update_pose(5_000 * MS + k * 10 * MS, &pose(POSE_KABSCH, p, 0.9));
        }
        let m = last.unwrap();
        assert_eq!(m.stamp_ns, 5_000 * MS + 990 * MS);
        for (k, vk) in v.iter().enumerate() {
            assert!((m.velocity_m_s[k] - vk).abs() < 1e-3, "{}", m.velocity_m_s);
        }
        assert!((m.position_m.x - (1.0 + 0.4 * 0.99)).abs() < 1e-4);
        assert!((m.yaw_rad - 0.9).abs() < 1e-12);
        assert_eq!(e.counters().fresh, 100);
    }

    #[test]
    fn noise_is_smoothed_in_velocity() {
        // ±1 mm alternating noise on a still body: velocity stays well under the 0.2 m/s
        // a plain difference at 100 Hz would give.
        let mut e = VisionEstimator::new(2, EstimatorConfig::default()).unwrap();
        let mut worst: f64 = 0.0;
        for k in 0..200u64 {
            let n = if k % 2 == 0 { 1e-3 } else { -1e-3 };
            let m = e
                .update_pose(k * 10 * MS + 1, &pose(POSE_RAYS, [0.0, 0.0, 1.0 + n], 0.0))
                .unwrap();
            if k > 20 {
                worst = worst.max(m.velocity_m_s.z.abs());
            }
        }
        assert!(worst < 0.1, "{worst}");
        assert_eq!(e.counters().rays, 200);
    }

    #[test]
    fn predicted_none_missing_bad_and_old_poses_are_not_fresh() {
        let mut e = VisionEstimator::new(2, EstimatorConfig::default()).unwrap();
        assert!(
            e.update_pose(100 * MS, &pose(POSE_KABSCH, [0.0; 3], 0.0))
                .is_some()
        );
        assert!(
            e.update_pose(110 * MS, &pose(POSE_PREDICTED, [1.0; 3], 0.0))
                .is_none()
        );
        assert!(
            e.update_pose(120 * MS, &pose(POSE_NONE, [1.0; 3], 0.0))
                .is_none()
        );
        let mut nan = pose(POSE_KABSCH, [0.0; 3], 0.0);
        nan.position[1] = f64::NAN;
        assert!(e.update_pose(130 * MS, &nan).is_none());
        let mut q = pose(POSE_KABSCH, [0.0; 3], 0.0);
        q.quaternion = [2.0, 0.0, 0.0, 0.0];
        assert!(e.update_pose(140 * MS, &q).is_none());
        assert!(
            e.update_pose(100 * MS, &pose(POSE_KABSCH, [0.0; 3], 0.0))
                .is_none()
        );
        assert!(e.update_pose(150 * MS, &pose(7, [0.0; 3], 0.0)).is_none());
        // The last estimate is still the first one, aging.
        assert_eq!(e.last().unwrap().stamp_ns, 100 * MS);
        let c = *e.counters();
        assert_eq!((c.fresh, c.predicted, c.missing, c.rejected), (1, 1, 1, 4));
        // A message without this body counts as missing.
        let mut msg = TracksMessage {
            n_bodies: 1,
            ..Default::default()
        };
        msg.bodies[0] = pose(POSE_KABSCH, [0.0; 3], 0.0);
        msg.bodies[0].id = 1;
        msg.stamps.exposure_ns = 200 * MS;
        assert!(e.update(&msg).is_none());
        assert_eq!(e.counters().missing, 2);
        msg.bodies[0].id = 2;
        assert!(e.update(&msg).is_some());
    }

    #[test]
    fn a_long_gap_restarts_the_filter_with_zero_velocity() {
        let mut e = VisionEstimator::new(2, EstimatorConfig::default()).unwrap();
        for k in 0..50u64 {
            let p = [k as f64 * 0.01, 0.0, 1.0]; // 1 m/s along x
            e.update_pose(k * 10 * MS + 1, &pose(POSE_KABSCH, p, 0.0));
        }
        assert!((e.last().unwrap().velocity_m_s.x - 1.0).abs() < 1e-2);
        let m = e
            .update_pose(2_000 * MS, &pose(POSE_KABSCH, [3.0, 0.0, 1.0], 0.0))
            .unwrap();
        assert_eq!(m.velocity_m_s, Vector3::zeros());
        assert_eq!(m.position_m, Vector3::new(3.0, 0.0, 1.0));
        assert_eq!(e.counters().resets, 1);
    }

    #[test]
    fn bad_config_is_refused_with_its_field() {
        let cfg = EstimatorConfig {
            sigma_m: 0.0,
            ..Default::default()
        };
        let e = VisionEstimator::new(1, cfg).unwrap_err();
        assert!(e.to_string().contains("estimator.sigma_m"), "{e}");
    }
}

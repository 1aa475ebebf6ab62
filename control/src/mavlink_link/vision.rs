//! `VisionPoseSender`: a mocap pose (ENU world, FLU body) to the autopilot's external
//! vision input, as ODOMETRY (#331, default) or VISION_POSITION_ESTIMATE (#102).
//!
//! | field | ours | sent |
//! |---|---|---|
//! | position | ENU, m | `enu_to_ned`: (y, x, −z) in `MAV_FRAME_LOCAL_FRD` (default) or `LOCAL_NED` |
//! | attitude | `q_enu_flu` | `q_ned_frd = q_ned_enu · q_enu_flu · q_flu_frd`, `[w, x, y, z]`, `w ≥ 0` |
//! | velocity | ENU world, m/s | FRD body (`child_frame_id = MAV_FRAME_BODY_FRD`, as PX4 and ArduPilot require) |
//! | angular velocity | FLU body | FRD body: (x, −y, −z) |
//! | time | `stamp_ns`, mid-exposure, `CLOCK_MONOTONIC` | `time_usec` = stamp / 1000 (the link answers TIMESYNC so the autopilot can map it) |
//! | covariance | per-axis variances | 21-float upper triangle, row-major; unknown diagonal entries NaN (so an all-unknown matrix starts with NaN, as the spec asks) |
//!
//! Rate: PX4's EKF2 wants external vision at 30–50 Hz, ArduPilot at ≥ 4 Hz. The sender
//! limits itself to [`VisionConfig::max_rate_hz`] by the *pose stamps* (not the wall
//! clock), so a 100 Hz tracker feeding a 50 Hz limit sends every second pose; the caller
//! may call [`VisionPoseSender::send`] with every pose.
//!
//! Send only one of the two messages to one autopilot: PX4 maps both onto
//! `vehicle_visual_odometry`, and two streams of the same pose would be fused twice.

use mavlink::dialects::common::{
    MavEstimatorType, MavFrame, ODOMETRY_DATA, VISION_POSITION_ESTIMATE_DATA,
};
use nalgebra::{Matrix3, UnitQuaternion, Vector3};

use super::error::{MavlinkError, check_finite};
use super::link::MavlinkLink;
use crate::frames::{attitude_enu_flu_to_ned_frd, enu_to_ned, flu_to_frd};
use ocellus_clock::Clock;

/// One mocap pose of a rigid body, in our conventions.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MocapPose {
    /// Mid-exposure time of the frames it came from, `CLOCK_MONOTONIC` ns.
    pub stamp_ns: u64,
    /// Body origin in the world (ENU, z up), m.
    pub position_enu_m: Vector3<f64>,
    /// Attitude: FLU body → ENU world.
    pub q_enu_flu: UnitQuaternion<f64>,
    /// Linear velocity in the world (ENU), m/s, if the tracker estimates it.
    pub velocity_enu_m_s: Option<Vector3<f64>>,
    /// Angular velocity in the body (FLU), rad/s, if known.
    pub angular_velocity_flu_rad_s: Option<Vector3<f64>>,
    /// Position variances along ENU x, y, z, m².
    pub position_variance_enu_m2: Option<Vector3<f64>>,
    /// Roll, pitch, yaw variances, rad².
    pub attitude_variance_rad2: Option<Vector3<f64>>,
    /// Velocity variances along ENU x, y, z, (m/s)².
    pub velocity_variance_enu_m2_s2: Option<Vector3<f64>>,
    /// Tracking quality 1..=100 (ODOMETRY `quality`); `None` sends 0, "unknown".
    pub quality_percent: Option<u8>,
}

impl MocapPose {
    /// A pose with position and attitude only (velocity and covariances unknown).
    pub fn new(
        stamp_ns: u64,
        position_enu_m: Vector3<f64>,
        q_enu_flu: UnitQuaternion<f64>,
    ) -> Self {
        Self {
            stamp_ns,
            position_enu_m,
            q_enu_flu,
            velocity_enu_m_s: None,
            angular_velocity_flu_rad_s: None,
            position_variance_enu_m2: None,
            attitude_variance_rad2: None,
            velocity_variance_enu_m2_s2: None,
            quality_percent: None,
        }
    }
}

/// Which message carries the pose (`odometry`, `vision_position_estimate` in a rig).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum VisionMessage {
    /// ODOMETRY (#331): pose, velocity, covariances, reset counter, estimator type.
    /// Preferred by ArduPilot; the only one that carries velocity into PX4. Default.
    #[default]
    Odometry,
    /// VISION_POSITION_ESTIMATE (#102): position + Euler angles + covariance.
    VisionPositionEstimate,
}

/// The local frame the position is expressed in (ODOMETRY `frame_id`; `frd`, `ned`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LocalFrame {
    /// `MAV_FRAME_LOCAL_FRD` (20): x along our world north axis (ENU y), z down, heading
    /// not tied to true north. The honest choice for a mocap world; what ArduPilot
    /// requires and PX4 ≥ 1.14 accepts. Default.
    #[default]
    Frd,
    /// `MAV_FRAME_LOCAL_NED` (1): only if the world's y axis really points north.
    Ned,
}

/// ODOMETRY `estimator_type` (`vision`, `mocap`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EstimatorType {
    /// `MAV_ESTIMATOR_TYPE_VISION` (2): PX4 routes it to `vehicle_visual_odometry`, the
    /// topic EKF2 fuses. Default.
    #[default]
    Vision,
    /// `MAV_ESTIMATOR_TYPE_MOCAP` (6): PX4 routes it to `vehicle_mocap_odometry`, which
    /// EKF2 does *not* fuse. Only for setups that want that.
    Mocap,
}

/// Settings of [`VisionPoseSender`].
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VisionConfig {
    /// Which message. Default ODOMETRY.
    pub message: VisionMessage,
    /// Local frame id. Default `MAV_FRAME_LOCAL_FRD`.
    pub local_frame: LocalFrame,
    /// Estimator type (ODOMETRY only). Default VISION.
    pub estimator: EstimatorType,
    /// Most poses per second sent, by pose stamps; 1..=200. Default 50 Hz (the top of
    /// PX4's 30–50 Hz window).
    pub max_rate_hz: f64,
}

impl Default for VisionConfig {
    fn default() -> Self {
        Self {
            message: VisionMessage::Odometry,
            local_frame: LocalFrame::Frd,
            estimator: EstimatorType::Vision,
            max_rate_hz: 50.0,
        }
    }
}

/// Counters of a [`VisionPoseSender`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct VisionCounters {
    /// Poses sent.
    pub sent: u64,
    /// Poses skipped by the rate limit.
    pub rate_limited: u64,
    /// Poses skipped because their stamp was older than the last one sent.
    pub out_of_order: u64,
}

/// Index of element (row, col), row ≤ col, of a 6×6 symmetric matrix in MAVLink's
/// 21-float row-major upper-triangle layout.
pub fn urt_index(row: usize, col: usize) -> usize {
    debug_assert!(row <= col && col < 6);
    row * 6 - row * row.saturating_sub(1) / 2 + (col - row)
}

/// Mocap pose → the autopilot's external-vision input. Stateful: rate limit and
/// `reset_counter`.
#[derive(Debug, Clone)]
pub struct VisionPoseSender {
    cfg: VisionConfig,
    min_interval_ns: u64,
    last_sent_ns: Option<u64>,
    reset_counter: u8,
    counters: VisionCounters,
}

const ODOM: &str = "ODOMETRY";
const VPE: &str = "VISION_POSITION_ESTIMATE";

impl VisionPoseSender {
    /// A sender; checks the rate.
    pub fn new(cfg: VisionConfig) -> Result<Self, MavlinkError> {
        if !(cfg.max_rate_hz.is_finite() && (1.0..=200.0).contains(&cfg.max_rate_hz)) {
            return Err(MavlinkError::Config {
                config: "VisionConfig",
                field: "max_rate_hz",
                value: cfg.max_rate_hz.to_string(),
                reason: "must be 1..=200 Hz (PX4 wants 30–50 Hz, ArduPilot ≥ 4 Hz)",
            });
        }
        Ok(Self {
            cfg,
            // 10 % slack, so that a stream at exactly the limit with jitter is not halved.
            min_interval_ns: (0.9e9 / cfg.max_rate_hz) as u64,
            last_sent_ns: None,
            reset_counter: 0,
            counters: VisionCounters::default(),
        })
    }

    /// Settings.
    pub fn config(&self) -> &VisionConfig {
        &self.cfg
    }

    /// Counters.
    pub fn counters(&self) -> &VisionCounters {
        &self.counters
    }

    /// The current `reset_counter`.
    pub fn reset_counter(&self) -> u8 {
        self.reset_counter
    }

    /// Tells the autopilot that the pose jumped (world frame re-registered, body
    /// re-acquired after a loss): increments `reset_counter` (wrapping), so the estimator
    /// resets its vision reference instead of treating the jump as motion.
    pub fn reset(&mut self) {
        self.reset_counter = self.reset_counter.wrapping_add(1);
    }

    /// Sends `pose` unless the rate limit or an out-of-order stamp skips it.
    /// `Ok(true)` if sent. Refuses non-finite poses. Does not allocate.
    pub fn send<C: Clock>(
        &mut self,
        link: &mut MavlinkLink<C>,
        pose: &MocapPose,
    ) -> Result<bool, MavlinkError> {
        if let Some(last) = self.last_sent_ns {
            if pose.stamp_ns < last {
                self.counters.out_of_order += 1;
                return Ok(false);
            }
            if pose.stamp_ns - last < self.min_interval_ns {
                self.counters.rate_limited += 1;
                return Ok(false);
            }
        }
        match self.cfg.message {
            VisionMessage::Odometry => {
                let m = self.odometry(pose)?;
                link.send_message(&m)?;
            }
            VisionMessage::VisionPositionEstimate => {
                let m = self.vision_position_estimate(pose)?;
                link.send_message(&m)?;
            }
        }
        self.last_sent_ns = Some(pose.stamp_ns);
        self.counters.sent += 1;
        Ok(true)
    }

    /// The ODOMETRY message for `pose` (pure; no rate limit).
    pub fn odometry(&self, pose: &MocapPose) -> Result<ODOMETRY_DATA, MavlinkError> {
        let c = Converted::new(ODOM, pose)?;
        let (vel, vel_cov) = match pose.velocity_enu_m_s {
            Some(v_enu) => {
                let v = c.q_ned_frd.inverse() * enu_to_ned(&v_enu);
                let mut cov = [0.0f32; 21];
                match pose.velocity_variance_enu_m2_s2 {
                    Some(var) => {
                        check_vec(ODOM, "velocity_variance_enu_m2_s2", &var)?;
                        // Σ_body = Rᵀ Σ_ned R with R = R_ned_frd.
                        let s_ned = Matrix3::from_diagonal(&variance_enu_to_ned(&var));
                        let r = c.q_ned_frd.to_rotation_matrix().into_inner();
                        let s_body = r.transpose() * s_ned * r;
                        for i in 0..3 {
                            for j in i..3 {
                                cov[urt_index(i, j)] = s_body[(i, j)] as f32;
                            }
                        }
                    }
                    None => (0..3).for_each(|i| cov[urt_index(i, i)] = f32::NAN),
                }
                (0..3).for_each(|i| cov[urt_index(i + 3, i + 3)] = f32::NAN);
                ([v.x as f32, v.y as f32, v.z as f32], cov)
            }
            None => {
                let mut cov = [0.0f32; 21];
                cov[0] = f32::NAN;
                ([f32::NAN; 3], cov)
            }
        };
        let w = match pose.angular_velocity_flu_rad_s {
            Some(w) => {
                let w = flu_to_frd(&w);
                [w.x as f32, w.y as f32, w.z as f32]
            }
            None => [f32::NAN; 3],
        };
        let q = c.q_ned_frd.quaternion();
        Ok(ODOMETRY_DATA {
            time_usec: pose.stamp_ns / 1_000,
            x: c.p_ned.x as f32,
            y: c.p_ned.y as f32,
            z: c.p_ned.z as f32,
            q: [q.w as f32, q.i as f32, q.j as f32, q.k as f32],
            vx: vel[0],
            vy: vel[1],
            vz: vel[2],
            rollspeed: w[0],
            pitchspeed: w[1],
            yawspeed: w[2],
            pose_covariance: c.pose_covariance,
            velocity_covariance: vel_cov,
            frame_id: match self.cfg.local_frame {
                LocalFrame::Frd => MavFrame::MAV_FRAME_LOCAL_FRD,
                LocalFrame::Ned => MavFrame::MAV_FRAME_LOCAL_NED,
            },
            child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
            reset_counter: self.reset_counter,
            estimator_type: match self.cfg.estimator {
                EstimatorType::Vision => MavEstimatorType::MAV_ESTIMATOR_TYPE_VISION,
                EstimatorType::Mocap => MavEstimatorType::MAV_ESTIMATOR_TYPE_MOCAP,
            },
            quality: pose.quality_percent.map_or(0, |p| p.clamp(1, 100) as i8),
        })
    }

    /// The VISION_POSITION_ESTIMATE message for `pose` (pure; no rate limit).
    pub fn vision_position_estimate(
        &self,
        pose: &MocapPose,
    ) -> Result<VISION_POSITION_ESTIMATE_DATA, MavlinkError> {
        let c = Converted::new(VPE, pose)?;
        let (roll, pitch, yaw) = c.q_ned_frd.euler_angles();
        Ok(VISION_POSITION_ESTIMATE_DATA {
            usec: pose.stamp_ns / 1_000,
            x: c.p_ned.x as f32,
            y: c.p_ned.y as f32,
            z: c.p_ned.z as f32,
            roll: roll as f32,
            pitch: pitch as f32,
            yaw: yaw as f32,
            covariance: c.pose_covariance,
            reset_counter: self.reset_counter,
        })
    }
}

/// Per-axis variances ENU → NED: the axes swap x and y; a variance has no sign.
fn variance_enu_to_ned(v: &Vector3<f64>) -> Vector3<f64> {
    Vector3::new(v.y, v.x, v.z)
}

fn check_vec(
    message: &'static str,
    field: &'static str,
    v: &Vector3<f64>,
) -> Result<(), MavlinkError> {
    for x in v.iter() {
        check_finite(message, field, *x)?;
    }
    Ok(())
}

/// The parts both messages share.
struct Converted {
    p_ned: Vector3<f64>,
    q_ned_frd: UnitQuaternion<f64>,
    pose_covariance: [f32; 21],
}

impl Converted {
    fn new(message: &'static str, pose: &MocapPose) -> Result<Self, MavlinkError> {
        check_vec(message, "position_enu_m", &pose.position_enu_m)?;
        for x in pose.q_enu_flu.coords.iter() {
            check_finite(message, "q_enu_flu", *x)?;
        }
        if let Some(v) = &pose.velocity_enu_m_s {
            check_vec(message, "velocity_enu_m_s", v)?;
        }
        if let Some(w) = &pose.angular_velocity_flu_rad_s {
            check_vec(message, "angular_velocity_flu_rad_s", w)?;
        }
        let mut q = attitude_enu_flu_to_ned_frd(&pose.q_enu_flu);
        if q.w < 0.0 {
            q = UnitQuaternion::new_unchecked(-q.into_inner());
        }
        let mut cov = [0.0f32; 21];
        match &pose.position_variance_enu_m2 {
            Some(var) => {
                check_vec(message, "position_variance_enu_m2", var)?;
                let v = variance_enu_to_ned(var);
                (0..3).for_each(|i| cov[urt_index(i, i)] = v[i] as f32);
            }
            None => (0..3).for_each(|i| cov[urt_index(i, i)] = f32::NAN),
        }
        match &pose.attitude_variance_rad2 {
            Some(var) => {
                check_vec(message, "attitude_variance_rad2", var)?;
                (0..3).for_each(|i| cov[urt_index(i + 3, i + 3)] = var[i] as f32);
            }
            None => (0..3).for_each(|i| cov[urt_index(i + 3, i + 3)] = f32::NAN),
        }
        Ok(Self {
            p_ned: enu_to_ned(&pose.position_enu_m),
            q_ned_frd: q,
            pose_covariance: cov,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;

    #[test]
    fn urt_indices_match_the_spec_layout() {
        let diag: Vec<usize> = (0..6).map(|i| urt_index(i, i)).collect();
        assert_eq!(diag, vec![0, 6, 11, 15, 18, 20]);
        assert_eq!(urt_index(0, 5), 5);
        assert_eq!(urt_index(1, 2), 7);
        assert_eq!(urt_index(4, 5), 19);
    }

    fn pose() -> MocapPose {
        let mut p = MocapPose::new(
            1_234_567_891,
            Vector3::new(1.0, 2.0, 3.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.0),
        );
        p.velocity_enu_m_s = Some(Vector3::new(0.5, 0.0, 0.1));
        p.angular_velocity_flu_rad_s = Some(Vector3::new(0.1, 0.2, 0.3));
        p.position_variance_enu_m2 = Some(Vector3::new(1e-6, 4e-6, 9e-6));
        p.attitude_variance_rad2 = Some(Vector3::new(1e-4, 2e-4, 3e-4));
        p
    }

    #[test]
    fn odometry_converts_frames() {
        let s = VisionPoseSender::new(VisionConfig::default()).unwrap();
        let m = s.odometry(&pose()).unwrap();
        assert_eq!(m.time_usec, 1_234_567);
        // ENU (1, 2, 3) → NED (2, 1, −3).
        assert_eq!((m.x, m.y, m.z), (2.0, 1.0, -3.0));
        // Level, nose east: heading +90° about down.
        let h = std::f32::consts::FRAC_1_SQRT_2;
        assert_relative_eq!(m.q[0], h, epsilon = 1e-6);
        assert_relative_eq!(m.q[3], h, epsilon = 1e-6);
        // Nose east, moving east at 0.5 and up at 0.1: body forward 0.5, down −0.1.
        assert_relative_eq!(m.vx, 0.5, epsilon = 1e-6);
        assert_relative_eq!(m.vy, 0.0, epsilon = 1e-6);
        assert_relative_eq!(m.vz, -0.1, epsilon = 1e-6);
        assert_eq!((m.rollspeed, m.pitchspeed, m.yawspeed), (0.1, -0.2, -0.3));
        assert_eq!(m.frame_id, MavFrame::MAV_FRAME_LOCAL_FRD);
        assert_eq!(m.child_frame_id, MavFrame::MAV_FRAME_BODY_FRD);
        assert_eq!(
            m.estimator_type,
            MavEstimatorType::MAV_ESTIMATOR_TYPE_VISION
        );
        // Position variances swap x/y into NED; attitude variances pass through.
        assert_eq!(m.pose_covariance[0], 4e-6);
        assert_eq!(m.pose_covariance[6], 1e-6);
        assert_eq!(m.pose_covariance[11], 9e-6);
        assert_eq!(m.pose_covariance[15], 1e-4);
        assert_eq!(m.pose_covariance[20], 3e-4);
        assert_eq!(m.pose_covariance[1], 0.0);
        // Velocity given without variance: its diagonal is NaN.
        assert!(m.velocity_covariance[0].is_nan());
        assert_eq!(m.velocity_covariance[1], 0.0);
        assert_eq!(m.quality, 0);
    }

    #[test]
    fn velocity_covariance_rotates_into_the_body() {
        let mut p = pose();
        // Nose north (ENU yaw 90°): body forward = world north = ENU y.
        p.q_enu_flu = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        p.velocity_variance_enu_m2_s2 = Some(Vector3::new(1.0, 4.0, 9.0));
        let m = VisionPoseSender::new(VisionConfig::default())
            .unwrap()
            .odometry(&p)
            .unwrap();
        assert_relative_eq!(m.velocity_covariance[0], 4.0, epsilon = 1e-5); // forward = north
        assert_relative_eq!(m.velocity_covariance[6], 1.0, epsilon = 1e-5); // right = east
        assert_relative_eq!(m.velocity_covariance[11], 9.0, epsilon = 1e-5); // down
        assert!(m.velocity_covariance[15].is_nan()); // angular: unknown
    }

    #[test]
    fn unknown_everything_is_nan_first() {
        let p = MocapPose::new(5_000, Vector3::zeros(), UnitQuaternion::identity());
        let s = VisionPoseSender::new(VisionConfig::default()).unwrap();
        let m = s.odometry(&p).unwrap();
        assert!(m.pose_covariance[0].is_nan());
        assert!(m.velocity_covariance[0].is_nan());
        assert!(m.vx.is_nan() && m.rollspeed.is_nan());
        let v = s.vision_position_estimate(&p).unwrap();
        assert!(v.covariance[0].is_nan());
        assert_eq!(v.usec, 5);
        assert_relative_eq!(v.yaw, std::f32::consts::FRAC_PI_2, epsilon = 1e-6);
    }

    #[test]
    fn vision_position_estimate_euler_angles() {
        let mut p = pose();
        p.q_enu_flu = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
        let v = VisionPoseSender::new(VisionConfig::default())
            .unwrap()
            .vision_position_estimate(&p)
            .unwrap();
        assert_relative_eq!(v.roll, 0.1, epsilon = 1e-6);
        assert_relative_eq!(v.pitch, -0.2, epsilon = 1e-6);
        assert_relative_eq!(
            f64::from(v.yaw),
            std::f64::consts::FRAC_PI_2 - 0.3,
            epsilon = 1e-6
        );
    }

    #[test]
    fn non_finite_poses_are_refused_naming_the_field() {
        let s = VisionPoseSender::new(VisionConfig::default()).unwrap();
        let mut p = pose();
        p.position_enu_m.y = f64::NAN;
        let e = s.odometry(&p).unwrap_err();
        assert!(e.to_string().contains("position_enu_m"), "{e}");
        let mut p = pose();
        p.velocity_enu_m_s = Some(Vector3::new(0.0, f64::INFINITY, 0.0));
        let e = s.vision_position_estimate(&p).unwrap_err();
        assert!(e.to_string().contains("velocity_enu_m_s"), "{e}");
        let bad = VisionConfig {
            max_rate_hz: 0.0,
            ..VisionConfig::default()
        };
        assert!(VisionPoseSender::new(bad).is_err());
    }
}

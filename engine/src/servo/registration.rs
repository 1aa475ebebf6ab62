//! Guided camera-to-robot registration: where the robot frame is in the camera (world)
//! frame, measured by moving the robot.
//!
//! The routine commands the tip to N ≥ 6 non-coplanar points of a box (its corners, in an
//! order where consecutive corners share an edge, so the tool travels along edges and
//! never sweeps through the middle of the volume) through the robot's **own** encoder
//! loop; at each it waits until the encoder-FK tip has settled on the point, then
//! averages the vision tip over a few frames exposed after settling, and records the
//! pair (vision tip in the world, encoder-FK tip in the robot frame). Umeyama's rigid
//! fit ([`ocellus_triangulate::registration::umeyama`], no scale: both are metres) then gives
//!
//! ```text
//! p_robot = r_robot_world · p_world + t_robot_world
//! ```
//!
//! with the RMS residual of the pairs as its quality figure (the vision noise averaged
//! over the frames, plus the encoders' 10 µm quantisation).
//!
//! [`RobotFromWorld::perturbed`] deliberately spoils an estimate — a rotation about a
//! non-trivial axis through the registration points' centroid, plus a translation — so
//! the servo's robustness to a bad registration can be measured.
//!
//! The routine talks to the robot and the cameras through [`RegistrationRig`], so it runs
//! against the live session and, in tests, against an in-process plant.

use nalgebra::{Matrix3, Point3, Rotation3, Unit, Vector3};
use ocellus_control::trajectory::Reference;
use serde::Serialize;

/// Fewest registration points (the issue's minimum; three would do for a rigid fit, six
/// non-coplanar ones make its residual meaningful).
pub const MIN_POINTS: usize = 6;
/// Most registration points: the eight corners of the box.
pub const MAX_POINTS: usize = 8;

/// A rigid transform from the world (camera) frame to the robot frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RobotFromWorld {
    /// Rotation world → robot.
    pub r_robot_world: Rotation3<f64>,
    /// The world origin in the robot frame, m.
    pub t_robot_world: Vector3<f64>,
}

impl RobotFromWorld {
    /// The transform `p_robot = r · p_world + t`.
    pub fn new(r_robot_world: Rotation3<f64>, t_robot_world: Vector3<f64>) -> Self {
        RobotFromWorld {
            r_robot_world,
            t_robot_world,
        }
    }

    /// The inverse of a robot → world placement `p_world = r_world_robot · p_robot +
    /// t_world_robot`.
    pub fn from_world_robot(r_world_robot: Rotation3<f64>, t_world_robot: Vector3<f64>) -> Self {
        let r = r_world_robot.inverse();
        RobotFromWorld {
            r_robot_world: r,
            t_robot_world: -(r * t_world_robot),
        }
    }

    /// A world point in the robot frame.
    pub fn point(&self, p_world: &Vector3<f64>) -> Vector3<f64> {
        self.r_robot_world * p_world + self.t_robot_world
    }

    /// A world vector (velocity, error) in the robot frame.
    pub fn vector(&self, v_world: &Vector3<f64>) -> Vector3<f64> {
        self.r_robot_world * v_world
    }

    /// A robot point in the world.
    pub fn world_point(&self, p_robot: &Vector3<f64>) -> Vector3<f64> {
        self.r_robot_world.inverse() * (p_robot - self.t_robot_world)
    }

    /// This estimate spoilt on purpose: rotated by `angle_rad` about `axis` (robot frame)
    /// through `pivot_world`, then shifted by `shift_robot_m`. At the pivot the mapped
    /// point moves by exactly `shift_robot_m`; a point `d` away from it by up to
    /// `|shift| + angle · d` more.
    pub fn perturbed(
        &self,
        axis: &Unit<Vector3<f64>>,
        angle_rad: f64,
        shift_robot_m: &Vector3<f64>,
        pivot_world: &Vector3<f64>,
    ) -> Self {
        let d = Rotation3::from_axis_angle(axis, angle_rad);
        let c = self.point(pivot_world);
        RobotFromWorld {
            r_robot_world: d * self.r_robot_world,
            t_robot_world: d * (self.t_robot_world - c) + c + shift_robot_m,
        }
    }

    /// Angle of the rotation between this and `other`, rad.
    pub fn rotation_error_rad(&self, other: &RobotFromWorld) -> f64 {
        (self.r_robot_world * other.r_robot_world.inverse()).angle()
    }

    /// How far apart the two transforms put `p_world`, m.
    pub fn error_at_m(&self, other: &RobotFromWorld, p_world: &Vector3<f64>) -> f64 {
        (self.point(p_world) - other.point(p_world)).norm()
    }
}

/// Why registration failed.
#[derive(Debug, thiserror::Error)]
pub enum RegistrationError {
    /// Bad settings.
    #[error("registration: {field} = {value}: {reason}")]
    Settings {
        /// Which setting.
        field: &'static str,
        /// Its value.
        value: String,
        /// Why it is refused.
        reason: String,
    },
    /// The robot did not settle on a point.
    #[error(
        "registration point {index} {point_m:?} (robot frame): the encoder tip is still \
         {distance_mm:.2} mm away after {timeout_s} s"
    )]
    NotReached {
        /// Point index.
        index: usize,
        /// The point, m.
        point_m: [f64; 3],
        /// Encoder-FK distance to it at the timeout, mm (∞ if the robot never reported).
        distance_mm: f64,
        /// The timeout, s.
        timeout_s: f64,
    },
    /// Vision did not see the tool at a point.
    #[error(
        "registration point {index} {point_m:?} (robot frame): {got} of {needed} tool poses \
         within {timeout_s} s of settling (is the tool plate in view of two cameras?)"
    )]
    NotSeen {
        /// Point index.
        index: usize,
        /// The point, m.
        point_m: [f64; 3],
        /// Tool poses received.
        got: usize,
        /// Tool poses needed.
        needed: usize,
        /// The timeout, s.
        timeout_s: f64,
    },
    /// The fit failed (degenerate points).
    #[error("registration fit: {0}")]
    Fit(#[from] ocellus_triangulate::registration::RegistrationError),
    /// The rig (robot link or cameras) failed.
    #[error("registration: {0}")]
    Rig(String),
}

/// Settings of the guided routine.
#[derive(Debug, Clone, PartialEq)]
pub struct RegistrationPlan {
    /// Centre of the box of points, robot frame, m.
    pub centre_robot_m: Vector3<f64>,
    /// Half extents of the box, m (all > 0: the corners are then non-coplanar).
    pub half_extent_m: Vector3<f64>,
    /// Points used, [`MIN_POINTS`]..=[`MAX_POINTS`] (the first corners in edge order).
    pub points: usize,
    /// Encoder-FK distance within which the tip counts as on the point, m. 0.1 mm: ten
    /// encoder counts.
    pub settle_tolerance_m: f64,
    /// Ticks the tip must stay within tolerance before averaging starts. 10 (0.2 s at
    /// 50 Hz): the servo's integrator has trimmed the last tenths of a millimetre.
    pub settle_ticks: u32,
    /// Vision tool poses averaged per point. 10: noise down by √10.
    pub samples: usize,
    /// Time allowed to reach and settle on one point, s.
    pub reach_timeout_s: f64,
    /// Time allowed to collect the samples after settling, s.
    pub sample_timeout_s: f64,
}

impl RegistrationPlan {
    /// The default plan around `centre_robot_m`: a 24 × 24 × 16 cm box, 8 points.
    pub fn around(centre_robot_m: Vector3<f64>) -> Self {
        RegistrationPlan {
            centre_robot_m,
            half_extent_m: Vector3::new(0.12, 0.12, 0.08),
            points: MAX_POINTS,
            settle_tolerance_m: 1e-4,
            settle_ticks: 10,
            samples: 10,
            reach_timeout_s: 5.0,
            sample_timeout_s: 2.0,
        }
    }

    /// Checks the settings.
    pub fn validate(&self) -> Result<(), RegistrationError> {
        let bad = |field: &'static str, value: String, reason: &str| {
            Err(RegistrationError::Settings {
                field,
                value,
                reason: reason.to_owned(),
            })
        };
        if !(MIN_POINTS..=MAX_POINTS).contains(&self.points) {
            return bad(
                "points",
                self.points.to_string(),
                &format!("must be {MIN_POINTS} to {MAX_POINTS} (box corners)"),
            );
        }
        if !self.centre_robot_m.iter().all(|v| v.is_finite()) {
            return bad(
                "centre_robot_m",
                format!("{:?}", self.centre_robot_m.as_slice()),
                "must be finite",
            );
        }
        if !self.half_extent_m.iter().all(|v| v.is_finite() && *v > 0.0) {
            return bad(
                "half_extent_m",
                format!("{:?}", self.half_extent_m.as_slice()),
                "every half extent must be > 0 (else the points are coplanar)",
            );
        }
        for (field, v) in [
            ("settle_tolerance_m", self.settle_tolerance_m),
            ("reach_timeout_s", self.reach_timeout_s),
            ("sample_timeout_s", self.sample_timeout_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, v.to_string(), "must be > 0");
            }
        }
        if self.samples == 0 {
            return bad("samples", "0".into(), "must be ≥ 1");
        }
        Ok(())
    }

    /// The points, robot frame: box corners in Gray-code order (consecutive corners
    /// differ in one axis).
    pub fn targets_robot_m(&self) -> Vec<Vector3<f64>> {
        const GRAY: [[f64; 3]; 8] = [
            [-1.0, -1.0, -1.0],
            [-1.0, -1.0, 1.0],
            [-1.0, 1.0, 1.0],
            [-1.0, 1.0, -1.0],
            [1.0, 1.0, -1.0],
            [1.0, 1.0, 1.0],
            [1.0, -1.0, 1.0],
            [1.0, -1.0, -1.0],
        ];
        GRAY[..self.points.min(MAX_POINTS)]
            .iter()
            .map(|s| self.centre_robot_m + Vector3::from(*s).component_mul(&self.half_extent_m))
            .collect()
    }
}

/// What the rig saw during one tick of the routine.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RigTick {
    /// Now, ns (CLOCK_MONOTONIC).
    pub now_ns: u64,
    /// The newest vision tip that arrived since the last tick: (exposure stamp, world
    /// position).
    pub vision_tip_world: Option<(u64, Vector3<f64>)>,
    /// The robot's reported encoder-FK tip, robot frame.
    pub encoder_tip_robot: Option<Vector3<f64>>,
}

/// The robot and the cameras, as the routine needs them.
pub trait RegistrationRig {
    /// Waits for the next loop tick, sends `reference` to the robot's encoder loop and
    /// returns what arrived.
    fn tick(&mut self, reference: &Reference) -> Result<RigTick, RegistrationError>;
}

/// One recorded pair.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct RegistrationPair {
    /// Mean vision tip, world frame, m.
    pub vision_world_m: [f64; 3],
    /// Mean encoder-FK tip, robot frame, m.
    pub encoder_robot_m: [f64; 3],
    /// Fit residual of this pair, mm.
    pub residual_mm: f64,
    /// Largest deviation of one vision sample from the mean, mm (vision noise at rest).
    pub vision_spread_mm: f64,
}

/// The result of the routine.
#[derive(Debug, Clone, PartialEq)]
pub struct Registration {
    /// The fitted transform.
    pub transform: RobotFromWorld,
    /// RMS residual of the pairs, m.
    pub rms_m: f64,
    /// The pairs, in visiting order.
    pub pairs: Vec<RegistrationPair>,
    /// Centroid of the vision points, world frame, m (the pivot of a perturbation).
    pub centroid_world_m: Vector3<f64>,
    /// Time the routine took, s.
    pub duration_s: f64,
}

/// Fits the transform to recorded (vision world, encoder robot) pairs; fills each
/// pair's residual.
pub fn fit(
    vision_world: &[Vector3<f64>],
    encoder_robot: &[Vector3<f64>],
) -> Result<(RobotFromWorld, f64, Vec<f64>), RegistrationError> {
    let src: Vec<Point3<f64>> = vision_world.iter().map(|v| Point3::from(*v)).collect();
    let dst: Vec<Point3<f64>> = encoder_robot.iter().map(|v| Point3::from(*v)).collect();
    if src.len() < MIN_POINTS {
        return Err(RegistrationError::Settings {
            field: "points",
            value: src.len().to_string(),
            reason: format!("registration needs at least {MIN_POINTS} pairs"),
        });
    }
    let planarity = planarity(&src);
    if planarity < 1e-3 {
        return Err(RegistrationError::Settings {
            field: "points",
            value: format!("{} pairs", src.len()),
            reason: format!(
                "the points are (nearly) coplanar: smallest/largest spread {planarity:.1e}"
            ),
        });
    }
    let s = ocellus_triangulate::registration::umeyama(&src, &dst, false)?;
    Ok((
        RobotFromWorld::new(s.r_dst_src, s.t_dst_src),
        s.rms,
        s.residuals,
    ))
}

/// Ratio of the smallest to the largest principal spread of the points (0 for coplanar).
fn planarity(points: &[Point3<f64>]) -> f64 {
    let n = points.len() as f64;
    let mean = points.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
    let mut c = Matrix3::zeros();
    for p in points {
        let d = p.coords - mean;
        c += d * d.transpose();
    }
    let e = c.symmetric_eigenvalues();
    let (lo, hi) = (e.min(), e.max());
    if hi > 0.0 {
        (lo.max(0.0) / hi).sqrt()
    } else {
        0.0
    }
}

/// Runs the guided routine on `rig` (see the module docs). `tick_s` is the rig's tick
/// period, for the timeouts.
pub fn run(
    rig: &mut impl RegistrationRig,
    plan: &RegistrationPlan,
    tick_s: f64,
) -> Result<Registration, RegistrationError> {
    plan.validate()?;
    if !(tick_s.is_finite() && tick_s > 0.0) {
        return Err(RegistrationError::Settings {
            field: "tick_s",
            value: tick_s.to_string(),
            reason: "must be > 0".into(),
        });
    }
    let targets = plan.targets_robot_m();
    let mut vision = Vec::with_capacity(targets.len());
    let mut encoder = Vec::with_capacity(targets.len());
    let mut spreads = Vec::with_capacity(targets.len());
    let mut started_ns = None;
    let mut last_ns = 0;
    for (index, p) in targets.iter().enumerate() {
        let reference = Reference {
            position_m: *p,
            velocity_m_s: Vector3::zeros(),
        };
        let point_m = [p.x, p.y, p.z];
        // Reach and settle on the encoders.
        let reach_ticks = (plan.reach_timeout_s / tick_s).ceil() as u64;
        let mut within = 0u32;
        let mut distance = f64::INFINITY;
        let mut settled_ns = None;
        for _ in 0..reach_ticks {
            let t = rig.tick(&reference)?;
            started_ns.get_or_insert(t.now_ns);
            last_ns = t.now_ns;
            // No position this tick (a rig that reports none while the robot moves)
            // restarts the count: only consecutive reports at the point settle it.
            match t.encoder_tip_robot {
                Some(e) => {
                    distance = (e - p).norm();
                    within = if distance <= plan.settle_tolerance_m {
                        within + 1
                    } else {
                        0
                    };
                }
                None => within = 0,
            }
            if within >= plan.settle_ticks {
                settled_ns = Some(t.now_ns);
                break;
            }
        }
        let Some(settled_ns) = settled_ns else {
            return Err(RegistrationError::NotReached {
                index,
                point_m,
                distance_mm: distance * 1e3,
                timeout_s: plan.reach_timeout_s,
            });
        };
        // Average vision (frames exposed after settling) and encoders.
        let sample_ticks = (plan.sample_timeout_s / tick_s).ceil() as u64;
        let mut seen: Vec<Vector3<f64>> = Vec::with_capacity(plan.samples);
        let mut enc_sum = Vector3::zeros();
        let mut enc_n = 0u32;
        let mut last_stamp = 0;
        for _ in 0..sample_ticks {
            if seen.len() >= plan.samples {
                break;
            }
            let t = rig.tick(&reference)?;
            last_ns = t.now_ns;
            let Some(e) = t.encoder_tip_robot else {
                // The robot reports no position (it moves): neither its position nor the
                // frames of this tick are averaged.
                continue;
            };
            enc_sum += e;
            enc_n += 1;
            if let Some((stamp, v)) = t.vision_tip_world
                && stamp >= settled_ns
                && stamp > last_stamp
                && v.iter().all(|x| x.is_finite())
            {
                last_stamp = stamp;
                seen.push(v);
            }
        }
        if seen.len() < plan.samples || enc_n == 0 {
            return Err(RegistrationError::NotSeen {
                index,
                point_m,
                got: seen.len(),
                needed: plan.samples,
                timeout_s: plan.sample_timeout_s,
            });
        }
        let mean = seen.iter().sum::<Vector3<f64>>() / seen.len() as f64;
        let spread = seen.iter().map(|v| (v - mean).norm()).fold(0.0, f64::max);
        vision.push(mean);
        encoder.push(enc_sum / f64::from(enc_n));
        spreads.push(spread);
    }
    let (transform, rms_m, residuals) = fit(&vision, &encoder)?;
    let centroid_world_m = vision.iter().sum::<Vector3<f64>>() / vision.len() as f64;
    let pairs = vision
        .iter()
        .zip(&encoder)
        .zip(residuals.iter().zip(&spreads))
        .map(|((v, e), (r, s))| RegistrationPair {
            vision_world_m: [v.x, v.y, v.z],
            encoder_robot_m: [e.x, e.y, e.z],
            residual_mm: r * 1e3,
            vision_spread_mm: s * 1e3,
        })
        .collect();
    Ok(Registration {
        transform,
        rms_m,
        pairs,
        centroid_world_m,
        duration_s: last_ns.saturating_sub(started_ns.unwrap_or(last_ns)) as f64 * 1e-9,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use ocellus_control::cartesian::{
        AxisParams, CartesianRobot, CartesianServo, CartesianServoConfig,
    };
    use ocellus_control::plant::Plant;

    fn truth() -> RobotFromWorld {
        RobotFromWorld::from_world_robot(
            Rotation3::new(Vector3::new(0.01, -0.008, 0.35)),
            Vector3::new(-0.3, -0.2, 0.75),
        )
    }

    /// An in-process rig: the gantry and its encoder servo at 50 Hz, and a "camera" that
    /// sees the true tip with a fixed per-frame noise pattern and two frames of latency.
    struct FakeRig {
        robot: CartesianRobot,
        servo: CartesianServo,
        world_from_robot: RobotFromWorld,
        t_ns: u64,
        frames: u64,
        delayed: Vec<(u64, Vector3<f64>)>,
        see: bool,
    }

    impl FakeRig {
        fn new(see: bool) -> Self {
            FakeRig {
                robot: CartesianRobot::new(
                    [AxisParams::default(); 3],
                    Vector3::zeros(),
                    Vector3::new(0.25, 0.25, 0.25),
                )
                .unwrap(),
                servo: CartesianServo::new(CartesianServoConfig::default()).unwrap(),
                world_from_robot: truth(),
                t_ns: 1_000_000_000,
                frames: 0,
                delayed: Vec::new(),
                see,
            }
        }
    }

    impl RegistrationRig for FakeRig {
        fn tick(&mut self, reference: &Reference) -> Result<RigTick, RegistrationError> {
            let enc = self.robot.encoder_positions_m();
            let cmd = self.servo.step(reference, &enc, 0.02);
            self.robot.advance(&cmd, 0.02);
            self.t_ns += 20_000_000;
            self.frames += 1;
            // ±0.2 mm deterministic "noise".
            let k = self.frames as f64;
            let noise = Vector3::new((k * 1.7).sin(), (k * 2.3).cos(), (k * 0.7).sin()) * 2e-4;
            let tip_world = self
                .world_from_robot
                .world_point(&self.robot.tip_position_m())
                + noise;
            self.delayed.push((self.t_ns, tip_world));
            let vision = if self.see && self.delayed.len() > 2 {
                Some(self.delayed[self.delayed.len() - 3])
            } else {
                None
            };
            Ok(RigTick {
                now_ns: self.t_ns,
                vision_tip_world: vision,
                encoder_tip_robot: Some(self.robot.encoder_positions_m()),
            })
        }
    }

    #[test]
    fn routine_recovers_the_true_transform() {
        let mut rig = FakeRig::new(true);
        let plan = RegistrationPlan::around(Vector3::new(0.25, 0.25, 0.25));
        let r = run(&mut rig, &plan, 0.02).unwrap();
        assert_eq!(r.pairs.len(), 8);
        let t = truth();
        let rot_deg = r.transform.rotation_error_rad(&t).to_degrees();
        let at_centre = r.transform.error_at_m(&t, &r.centroid_world_m);
        assert!(rot_deg < 0.05, "rotation error {rot_deg}°");
        assert!(at_centre < 2e-4, "error at centre {at_centre} m");
        assert!(r.rms_m < 3e-4, "rms {}", r.rms_m);
        assert!(r.duration_s > 1.0);
    }

    #[test]
    fn routine_reports_a_tool_it_cannot_see() {
        let mut rig = FakeRig::new(false);
        let plan = RegistrationPlan {
            points: 6,
            ..RegistrationPlan::around(Vector3::new(0.25, 0.25, 0.25))
        };
        let e = run(&mut rig, &plan, 0.02).unwrap_err();
        assert!(
            matches!(
                e,
                RegistrationError::NotSeen {
                    index: 0,
                    got: 0,
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn fit_is_exact_on_exact_pairs_and_refuses_coplanar_ones() {
        let t = truth();
        let plan = RegistrationPlan::around(Vector3::new(0.25, 0.25, 0.25));
        let robot = plan.targets_robot_m();
        let world: Vec<_> = robot.iter().map(|p| t.world_point(p)).collect();
        let (f, rms, res) = fit(&world, &robot).unwrap();
        assert!(rms < 1e-12 && res.len() == 8);
        assert!(f.rotation_error_rad(&t) < 1e-9);
        // Six points on the first four corners' face plus their mirror in that face: flat.
        let flat: Vec<_> = (0..6)
            .map(|i| Vector3::new(0.0, (i % 3) as f64 * 0.1, (i / 3) as f64 * 0.1))
            .collect();
        let e = fit(&flat, &flat).unwrap_err().to_string();
        assert!(e.contains("coplanar"), "{e}");
        assert!(fit(&world[..5], &robot[..5]).is_err());
        // The first six corners in edge order are not coplanar.
        let six = RegistrationPlan {
            points: 6,
            ..plan.clone()
        }
        .targets_robot_m();
        assert!(planarity(&six.iter().map(|v| Point3::from(*v)).collect::<Vec<_>>()) > 0.3);
    }

    #[test]
    fn perturbation_moves_the_pivot_by_the_shift_and_rotates_by_the_angle() {
        let t = truth();
        let pivot = Vector3::new(0.0, 0.0, 1.0);
        let axis = Unit::new_normalize(Vector3::new(1.0, 2.0, 3.0));
        let shift = Vector3::new(0.003, -0.004, 0.0);
        let p = t.perturbed(&axis, 1f64.to_radians(), &shift, &pivot);
        assert!((p.error_at_m(&t, &pivot) - 0.005).abs() < 1e-12);
        assert!((p.rotation_error_rad(&t).to_degrees() - 1.0).abs() < 1e-9);
        // 10 cm from the pivot the error grows by at most 1° · 10 cm ≈ 1.75 mm.
        let off = pivot + Vector3::new(0.1, 0.0, 0.0);
        let e = p.error_at_m(&t, &off);
        assert!(
            e > 0.005 - 0.00175 - 1e-9 && e < 0.005 + 0.00175 + 1e-9,
            "{e}"
        );
    }

    #[test]
    fn plan_validation_names_the_field() {
        let mut plan = RegistrationPlan::around(Vector3::new(0.25, 0.25, 0.25));
        plan.points = 5;
        assert!(plan.validate().unwrap_err().to_string().contains("points"));
        plan.points = 6;
        plan.half_extent_m.z = 0.0;
        assert!(
            plan.validate()
                .unwrap_err()
                .to_string()
                .contains("half_extent_m")
        );
    }
}

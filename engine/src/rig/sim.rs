//! The rig file's `[sim]` section: what the sim world integrates (`docs/SIM.md`): its
//! entities' settings (targets, gantries, quadrotors, the demo's mocap markers), read and
//! validated here; the sim world (`crate::sim`) builds its entities from them.
//!
//! ```toml
//! [scene]
//! kind = "sim"            # the synthetic cameras render the sim world
//!
//! [sim]
//! rate_hz = 1000.0        # integration and publication rate
//!
//! [[sim.entities]]
//! kind = "target"
//! radius_m = 0.0125
//! motion = { kind = "circle", centre_m = [0.0, 0.0, 1.0], radius_m = 0.1, period_s = 8.0 }
//! ```

use nalgebra::{Rotation3, Vector3};
use ocellus_control::cartesian::AxisParams;
use ocellus_control::quadrotor::QuadrotorParams;
use ocellus_control::trajectory::{Circle, Lissajous, Reference, Trajectory};
use serde::{Deserialize, Serialize};

use super::MarkerColour;
use crate::wire::sim::SIM_MAX_ENTITIES;

/// The `[sim]` section.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimSettings {
    /// Integration and publication rate, Hz (100..=10 000). Default 1000.
    #[serde(default = "default_rate_hz")]
    pub rate_hz: f64,
    /// The entities, in index order (commands address them by index).
    pub entities: Vec<EntitySettings>,
}

fn default_rate_hz() -> f64 {
    1000.0
}

/// One entity of the sim world.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "lowercase")]
pub enum EntitySettings {
    /// A single marker moving on a prescribed path (the servo's target).
    Target(TargetSettings),
    /// A Cartesian gantry with its own encoder servo and a tool plate of markers.
    Gantry(GantrySettings),
    /// A quadrotor with its autopilot (`ocellus_engine::sim::quadrotor`).
    Quadrotor(QuadrotorSettings),
    /// The `ocellus demo` world's scripted mocap markers (three free markers and the demo
    /// rigid body, [`crate::sim::mocap::DemoScene`]) at absolute CLOCK_MONOTONIC time.
    Mocap(MocapSettings),
    /// A marker that switches on and off at known times: the light of `ocellus bench
    /// latency` ([`crate::sim::led::LedEntity`]).
    Led(LedSettings),
}

/// A blinking marker (`kind = "led"`): pulse `k ≥ 1` of the schedule switches on at
/// `start + k · interval_s + u_k · jitter_s` (`u_k` uniform in [0, 1), from `seed`) and
/// stays on for `on_s`. The jitter spreads the onsets over the cameras' trigger phase, so
/// that the measured delay is not that of one phase.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LedSettings {
    /// Centre, world frame, m.
    pub position_m: [f64; 3],
    /// Sphere radius, m. Default 0.01.
    #[serde(default = "default_led_radius_m")]
    pub radius_m: f64,
    /// Time between pulse windows, s (0.05..=60). Default 0.5.
    #[serde(default = "default_led_interval_s")]
    pub interval_s: f64,
    /// On time of a pulse, s; at most half the interval. Default 0.15.
    #[serde(default = "default_led_on_s")]
    pub on_s: f64,
    /// Onset jitter within a window, s; `on_s + jitter_s` at most 0.9 of the interval.
    /// Default 0.25.
    #[serde(default = "default_led_jitter_s")]
    pub jitter_s: f64,
    /// Seed of the jitter. Default 1.
    #[serde(default = "default_led_seed")]
    pub seed: u64,
}

fn default_led_radius_m() -> f64 {
    0.01
}
fn default_led_interval_s() -> f64 {
    0.5
}
fn default_led_on_s() -> f64 {
    0.15
}
fn default_led_jitter_s() -> f64 {
    0.25
}
fn default_led_seed() -> u64 {
    1
}

impl LedSettings {
    /// An LED at `position_m` with the default schedule.
    pub fn at(position_m: [f64; 3]) -> Self {
        LedSettings {
            position_m,
            radius_m: default_led_radius_m(),
            interval_s: default_led_interval_s(),
            on_s: default_led_on_s(),
            jitter_s: default_led_jitter_s(),
            seed: default_led_seed(),
        }
    }

    /// Checks the ranges: `(field, reason)`.
    pub fn validate(&self) -> Result<(), (String, String)> {
        if !self.position_m.iter().all(|v| v.is_finite()) {
            return Err((
                "position_m".into(),
                format!("{:?} must be finite", self.position_m),
            ));
        }
        if !(self.radius_m.is_finite() && self.radius_m > 0.0 && self.radius_m < 0.5) {
            return Err((
                "radius_m".into(),
                format!("{} must be in (0, 0.5) m", self.radius_m),
            ));
        }
        if !(self.interval_s.is_finite() && (0.05..=60.0).contains(&self.interval_s)) {
            return Err((
                "interval_s".into(),
                format!("{} must be in [0.05, 60] s", self.interval_s),
            ));
        }
        if !(self.on_s.is_finite() && self.on_s > 0.0 && self.on_s <= 0.5 * self.interval_s) {
            return Err((
                "on_s".into(),
                format!(
                    "{} must be positive and at most half of interval_s",
                    self.on_s
                ),
            ));
        }
        if !(self.jitter_s.is_finite()
            && self.jitter_s >= 0.0
            && self.on_s + self.jitter_s <= 0.9 * self.interval_s)
        {
            return Err((
                "jitter_s".into(),
                format!(
                    "{} must be ≥ 0 with on_s + jitter_s at most 0.9 of interval_s (the LED is \
                     off between pulses)",
                    self.jitter_s
                ),
            ));
        }
        Ok(())
    }
}

/// The demo's scripted markers (`kind = "mocap"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MocapSettings {
    /// The scene's time zero, ns of CLOCK_MONOTONIC (not the world's start: every process
    /// of a demo run, and its accuracy report, use the same absolute clock). Default 0
    /// (the scene runs on the machine's uptime); `ocellus demo` sets it to the run's
    /// start, so every demo run sees the same motion.
    #[serde(default)]
    pub epoch_ns: u64,
    /// Free markers of the scene, 1 to 48: the three "hands", then markers on rings around
    /// them (`ocellus demo --markers M`; docs/SIM.md). Default 3.
    #[serde(default = "default_free_markers")]
    pub free_markers: usize,
}

/// Free markers of the default demo scene: the three "hands" of
/// `crate::sim::mocap::DemoScene::free_marker`.
pub const DEFAULT_FREE_MARKERS: usize = 3;

/// Most free markers of the demo scene: 48, so that with the body (4), the gantry's tool
/// plate (4) and its target (1) the sim world's 64 markers and the `tracks` message's 64
/// points hold all of them.
pub const MAX_FREE_MARKERS: usize = 48;

fn default_free_markers() -> usize {
    DEFAULT_FREE_MARKERS
}

/// A target marker.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetSettings {
    /// Sphere radius, m. Default 0.0125.
    #[serde(default = "default_target_radius_m")]
    pub radius_m: f64,
    /// Colour. Default white.
    #[serde(default)]
    pub colour: MarkerColour,
    /// How it moves (time from the world's start).
    pub motion: MotionSettings,
}

fn default_target_radius_m() -> f64 {
    0.0125
}

/// A prescribed motion, world frame, time from the world's start.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "lowercase")]
pub enum MotionSettings {
    /// Does not move.
    Static {
        /// Position, m.
        position_m: [f64; 3],
    },
    /// A horizontal circle, counter-clockwise seen from +z.
    Circle {
        /// Centre, m.
        centre_m: [f64; 3],
        /// Radius, m.
        radius_m: f64,
        /// Seconds per revolution.
        period_s: f64,
        /// Phase at the world's start, rad. Default 0.
        #[serde(default)]
        phase_rad: f64,
    },
    /// `centre + amplitude ⊙ sin(2π f t + φ)` per axis.
    Lissajous {
        /// Centre, m.
        centre_m: [f64; 3],
        /// Amplitude per axis, m.
        amplitude_m: [f64; 3],
        /// Frequency per axis, Hz.
        frequency_hz: [f64; 3],
        /// Phase per axis, rad. Default 0.
        #[serde(default)]
        phase_rad: [f64; 3],
    },
}

/// A validated motion.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Motion {
    /// Still.
    Static(Vector3<f64>),
    /// Circle.
    Circle(Circle),
    /// Lissajous.
    Lissajous(Lissajous),
}

impl Motion {
    /// Position and velocity at `t_s` after the world's start.
    pub fn sample(&self, t_s: f64) -> Reference {
        match self {
            Motion::Static(p) => Reference {
                position_m: *p,
                velocity_m_s: Vector3::zeros(),
            },
            Motion::Circle(c) => c.sample(t_s),
            Motion::Lissajous(l) => l.sample(t_s),
        }
    }
}

impl MotionSettings {
    /// Validates the settings.
    pub fn motion(&self) -> Result<Motion, String> {
        let finite = |v: &[f64; 3], what: &str| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(Vector3::from(*v))
            } else {
                Err(format!("{what} must be finite, got {v:?}"))
            }
        };
        match self {
            MotionSettings::Static { position_m } => {
                Ok(Motion::Static(finite(position_m, "position_m")?))
            }
            MotionSettings::Circle {
                centre_m,
                radius_m,
                period_s,
                phase_rad,
            } => Circle::new(
                finite(centre_m, "centre_m")?,
                *radius_m,
                *period_s,
                *phase_rad,
            )
            .map(Motion::Circle)
            .map_err(|e| e.to_string()),
            MotionSettings::Lissajous {
                centre_m,
                amplitude_m,
                frequency_hz,
                phase_rad,
            } => Lissajous::new(
                finite(centre_m, "centre_m")?,
                finite(amplitude_m, "amplitude_m")?,
                finite(frequency_hz, "frequency_hz")?,
                finite(phase_rad, "phase_rad")?,
            )
            .map(Motion::Lissajous)
            .map_err(|e| e.to_string()),
        }
    }
}

impl SimSettings {
    /// Checks every value; the error names the field (`sim.entities[1].motion`).
    pub fn validate(&self) -> Result<(), (String, String)> {
        if !(self.rate_hz.is_finite() && (100.0..=10_000.0).contains(&self.rate_hz)) {
            return Err((
                "sim.rate_hz".into(),
                format!("{} must be in [100, 10000] Hz", self.rate_hz),
            ));
        }
        if self.entities.is_empty() || self.entities.len() > SIM_MAX_ENTITIES {
            return Err((
                "sim.entities".into(),
                format!(
                    "{} entities: a sim world has 1 to {}",
                    self.entities.len(),
                    SIM_MAX_ENTITIES
                ),
            ));
        }
        for (i, e) in self.entities.iter().enumerate() {
            match e {
                EntitySettings::Target(t) => {
                    if !(t.radius_m.is_finite() && t.radius_m > 0.0 && t.radius_m < 0.5) {
                        return Err((
                            format!("sim.entities[{i}].radius_m"),
                            format!("{} must be in (0, 0.5) m", t.radius_m),
                        ));
                    }
                    t.motion
                        .motion()
                        .map_err(|e| (format!("sim.entities[{i}].motion"), e))?;
                }
                EntitySettings::Gantry(g) => g
                    .validate()
                    .map_err(|(field, reason)| (format!("sim.entities[{i}].{field}"), reason))?,
                EntitySettings::Quadrotor(q) => q
                    .validate()
                    .map_err(|(f, r)| (format!("sim.entities[{i}].{f}"), r))?,
                EntitySettings::Led(l) => l
                    .validate()
                    .map_err(|(f, r)| (format!("sim.entities[{i}].{f}"), r))?,
                EntitySettings::Mocap(m) => {
                    let max = MAX_FREE_MARKERS;
                    if !(1..=max).contains(&m.free_markers) {
                        return Err((
                            format!("sim.entities[{i}].free_markers"),
                            format!("{} must be 1 to {max}", m.free_markers),
                        ));
                    }
                }
            }
        }
        Ok(())
    }
}

// ---- `kind = "gantry"` ----

/// Most tool-plate markers.
pub const MAX_PLATE_MARKERS: usize = 8;

/// The default tool plate, plate frame, m: four markers on posts of different heights
/// (5.8–12.5 cm), 15–25 cm apart, no two triangles of them alike within 11 mm (the
/// tracker's distance tolerance is 3 mm), so a partial view is still labelled
/// unambiguously. The size is set by the cameras: at the demo rig's ~2.9 m a 12.5 mm
/// marker is a ~4.5 px blob, and a plate 2.5× smaller put pairs of markers 2–4 px apart
/// in some views, where their blobs merged and the plate was never posed; at this size
/// at least two cameras see every marker of plate and target ≥ 6.7 px apart anywhere in
/// the reach.
pub const DEFAULT_PLATE_MARKERS_M: [[f64; 3]; 4] = [
    [-0.0775, -0.0975, 0.125],
    [0.0675, 0.090, 0.0575],
    [0.100, -0.0575, 0.0675],
    [-0.0925, 0.060, 0.1075],
];

/// The default tip in the plate frame, m: a 12 cm pointer below the plate, so a target
/// marker the tip touches stays ≥ 21 cm from every plate marker.
pub const DEFAULT_TIP_IN_PLATE_M: [f64; 3] = [0.0, 0.0, -0.12];

/// A gantry in the sim world (`[[sim.entities]] kind = "gantry"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GantrySettings {
    /// `r_world_robot` as a rotation vector (axis × angle, rad). Default `[0, 0, 0]`.
    #[serde(default)]
    pub rotation_world_robot: [f64; 3],
    /// `t_world_robot`: the robot frame's origin in the world, m.
    pub t_world_robot_m: [f64; 3],
    /// Axis positions at start, m. Default: the middle of the travel.
    #[serde(default)]
    pub start_m: Option<[f64; 3]>,
    /// Tool offset of the kinematics (`tip = q + tool_offset`), robot frame, m. Default 0.
    #[serde(default)]
    pub tool_offset_m: [f64; 3],
    /// Parameters of each axis (the same on all three). Default [`AxisParams::default`].
    #[serde(default)]
    pub axis: Option<AxisParams>,
    /// Tool-plate markers, plate frame (axes = robot axes), m. Default
    /// [`DEFAULT_PLATE_MARKERS_M`].
    #[serde(default = "default_plate_markers")]
    pub plate_markers_m: Vec<[f64; 3]>,
    /// The tip in the plate frame, m. Default [`DEFAULT_TIP_IN_PLATE_M`].
    #[serde(default = "default_tip")]
    pub tip_in_plate_m: [f64; 3],
    /// Plate marker radius, m. Default 0.0125 (as a target's).
    #[serde(default = "default_plate_marker_radius_m")]
    pub marker_radius_m: f64,
    /// Plate marker colour. Default white.
    #[serde(default)]
    pub colour: MarkerColour,
    /// Rate of the robot's own encoder servo, Hz. Default 50 (the source system's).
    #[serde(default = "default_gantry_servo_rate_hz")]
    pub servo_rate_hz: f64,
    /// Seconds without a command after which the controller holds. Default 0.5.
    #[serde(default = "default_gantry_link_timeout_s")]
    pub link_timeout_s: f64,
}

fn default_plate_markers() -> Vec<[f64; 3]> {
    DEFAULT_PLATE_MARKERS_M.to_vec()
}
fn default_tip() -> [f64; 3] {
    DEFAULT_TIP_IN_PLATE_M
}
fn default_plate_marker_radius_m() -> f64 {
    0.0125
}
fn default_gantry_servo_rate_hz() -> f64 {
    ocellus_control::loop_runner::DEFAULT_LOOP_RATE_HZ
}
fn default_gantry_link_timeout_s() -> f64 {
    0.5
}

impl GantrySettings {
    /// A gantry at `t_world_robot_m`, rotated by `rotation_world_robot`, everything else
    /// default.
    pub fn new(rotation_world_robot: [f64; 3], t_world_robot_m: [f64; 3]) -> Self {
        GantrySettings {
            rotation_world_robot,
            t_world_robot_m,
            start_m: None,
            tool_offset_m: [0.0; 3],
            axis: None,
            plate_markers_m: default_plate_markers(),
            tip_in_plate_m: default_tip(),
            marker_radius_m: default_plate_marker_radius_m(),
            colour: MarkerColour::White,
            servo_rate_hz: default_gantry_servo_rate_hz(),
            link_timeout_s: default_gantry_link_timeout_s(),
        }
    }

    /// The axis parameters in use.
    pub fn axis_params(&self) -> AxisParams {
        self.axis.unwrap_or_default()
    }

    /// Axis positions at start.
    pub fn start_axes_m(&self) -> [f64; 3] {
        let a = self.axis_params();
        self.start_m
            .unwrap_or([0.5 * (a.travel_min_m + a.travel_max_m); 3])
    }

    /// `r_world_robot`.
    pub fn r_world_robot(&self) -> Rotation3<f64> {
        Rotation3::new(Vector3::from(self.rotation_world_robot))
    }

    /// Checks every value; the error is `(field, reason)` relative to the entity.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let finite = |v: &[f64; 3], field: &str| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                Err((field.to_owned(), format!("{v:?} must be finite")))
            }
        };
        finite(&self.rotation_world_robot, "rotation_world_robot")?;
        let angle = Vector3::from(self.rotation_world_robot).norm();
        if angle > std::f64::consts::PI {
            return Err((
                "rotation_world_robot".into(),
                format!("angle {angle} rad: a rotation vector is at most π long"),
            ));
        }
        finite(&self.t_world_robot_m, "t_world_robot_m")?;
        finite(&self.tool_offset_m, "tool_offset_m")?;
        finite(&self.tip_in_plate_m, "tip_in_plate_m")?;
        let axis = self.axis_params();
        axis.validate()
            .map_err(|e| ("axis".to_owned(), e.to_string()))?;
        let start = self.start_axes_m();
        finite(&start, "start_m")?;
        if let Some(i) = start
            .iter()
            .position(|q| !(axis.travel_min_m..=axis.travel_max_m).contains(q))
        {
            return Err((
                "start_m".into(),
                format!(
                    "axis {i} at {} m is outside the travel [{}, {}] m",
                    start[i], axis.travel_min_m, axis.travel_max_m
                ),
            ));
        }
        let n = self.plate_markers_m.len();
        if !(3..=MAX_PLATE_MARKERS).contains(&n) {
            return Err((
                "plate_markers_m".into(),
                format!("{n} markers: a tool plate has 3 to {MAX_PLATE_MARKERS}"),
            ));
        }
        for (k, m) in self.plate_markers_m.iter().enumerate() {
            finite(m, &format!("plate_markers_m[{k}]"))?;
        }
        if !(self.marker_radius_m.is_finite()
            && self.marker_radius_m > 0.0
            && self.marker_radius_m < 0.5)
        {
            return Err((
                "marker_radius_m".into(),
                format!("{} must be in (0, 0.5) m", self.marker_radius_m),
            ));
        }
        if !(self.servo_rate_hz.is_finite() && (1.0..=1000.0).contains(&self.servo_rate_hz)) {
            return Err((
                "servo_rate_hz".into(),
                format!(
                    "{} must be in [1, 1000] Hz (the world steps at ≤ 1 ms)",
                    self.servo_rate_hz
                ),
            ));
        }
        if !(self.link_timeout_s.is_finite() && self.link_timeout_s > 0.0) {
            return Err((
                "link_timeout_s".into(),
                format!(
                    "{} must be a positive number of seconds",
                    self.link_timeout_s
                ),
            ));
        }
        Ok(())
    }
}

// ---- `kind = "quadrotor"` ----

/// Marker patterns of the experiment's vehicles (body frame FLU, m): four markers on the
/// arms (at different distances from the centre, 3 cm above the arm plane) and one on a
/// mast, so no triangle of one pattern matches a triangle of itself or of the other
/// within 14 mm — about 5× the tracker's 3 mm distance tolerance — and fusion's
/// rigid-body labelling can tell the two vehicles (and each vehicle's orientation) apart.
pub const MARKER_PATTERNS: [[[f64; 3]; 5]; 2] = [
    [
        // arms at 0.18 / 0.19 / 0.15 / 0.16 m (FR, FL, RL, RR), mast off-centre
        [0.1273, -0.1273, 0.03],
        [0.1344, 0.1344, 0.03],
        [-0.1061, 0.1061, 0.03],
        [-0.1131, -0.1131, 0.03],
        [-0.02, 0.03, 0.09],
    ],
    [
        // arms at 0.15 / 0.20 / 0.20 / 0.12 m, mast off-centre the other way
        [0.1061, -0.1061, 0.03],
        [0.1414, 0.1414, 0.03],
        [-0.1414, 0.1414, 0.03],
        [-0.0849, -0.0849, 0.03],
        [0.04, -0.03, 0.10],
    ],
];

/// Vehicle parameter presets.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ParamsPreset {
    /// AscTec Pelican ([`QuadrotorParams::pelican`]).
    #[default]
    Pelican,
    /// Crazyflie 2.x ([`QuadrotorParams::crazyflie`]).
    Crazyflie,
}

impl ParamsPreset {
    /// The parameters.
    pub fn params(self) -> QuadrotorParams {
        match self {
            ParamsPreset::Pelican => QuadrotorParams::pelican(),
            ParamsPreset::Crazyflie => QuadrotorParams::crazyflie(),
        }
    }
}

/// One scheduled gust.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GustSettings {
    /// Start, seconds of flight time (since the vehicle armed).
    pub at_s: f64,
    /// Duration, s.
    pub duration_s: f64,
    /// Force on the centre of mass, world frame, N.
    pub force_n: [f64; 3],
}

impl GustSettings {
    /// Whether the gust acts at flight time `t_s`.
    pub fn active(&self, t_s: f64) -> bool {
        t_s >= self.at_s && t_s < self.at_s + self.duration_s
    }
}

/// A quadrotor of the sim world (`[[sim.entities]] kind = "quadrotor"`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuadrotorSettings {
    /// Start position of the centre of mass, world, m. `z = 0`: on the ground, disarmed;
    /// `z > 0`: in the air, armed, hovering. Default the origin.
    #[serde(default)]
    pub start_m: [f64; 3],
    /// Initial yaw about world z, rad. Default 0 (nose along +x).
    #[serde(default)]
    pub yaw_rad: f64,
    /// Parameter preset. Default "pelican".
    #[serde(default)]
    pub params: ParamsPreset,
    /// Marker positions, body frame (FLU), m: 3 to 16, asymmetric, distinct per vehicle.
    /// Default [`MARKER_PATTERNS`]`[0]`.
    #[serde(default = "default_vehicle_markers")]
    pub markers_m: Vec<[f64; 3]>,
    /// Marker sphere radius, m. Default 0.0125 (the sim's marker size).
    #[serde(default = "default_vehicle_marker_radius_m")]
    pub marker_radius_m: f64,
    /// Marker colour. Default white.
    #[serde(default)]
    pub colour: MarkerColour,
    /// Gust schedule (flight time). Default none.
    #[serde(default)]
    pub gusts: Vec<GustSettings>,
    /// No command for longer than this → the autopilot's own failsafe, s. Default 0.5
    /// (PX4 COM_OF_LOSS_T).
    #[serde(default = "default_vehicle_link_timeout_s")]
    pub link_timeout_s: f64,
    /// Descent rate of that failsafe, m/s. Default 0.5.
    #[serde(default = "default_failsafe_descent_m_s")]
    pub failsafe_descent_m_s: f64,
    /// A MAVLink endpoint on which the sim world plays this vehicle's autopilot (PX4's
    /// messages and modes, `docs/SIM.md`, "A vehicle behind MAVLink"). Default none: the
    /// vehicle takes the servo's attitude commands over iceoryx2.
    #[serde(default)]
    pub mavlink: Option<SimAutopilotSettings>,
}

/// The sim autopilot of a quadrotor (`[sim.entities.mavlink]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimAutopilotSettings {
    /// `udpin:127.0.0.1:PORT` (it listens, as a flight controller behind
    /// mavlink-router does; Ocellus' `[[vehicles]]` endpoint is then `udpout:` to it) or
    /// `udpout:HOST:PORT`. A udpin endpoint off loopback needs `peer`.
    pub endpoint: String,
    /// Its system id (component 1, the autopilot). Default 1.
    #[serde(default = "default_autopilot_system_id")]
    pub system_id: u8,
    /// The only system whose commands and set-points it takes: the ground station's
    /// (Ocellus' `[[vehicles]] system_id`). Default 255.
    #[serde(default = "default_gcs_system_id")]
    pub gcs_system_id: u8,
    /// udpin: the only address it talks to. Default none: the first sender of a frame
    /// from `gcs_system_id`.
    #[serde(default)]
    pub peer: Option<std::net::SocketAddr>,
    /// ATTITUDE rate, Hz (1–200). Default 50.
    #[serde(default = "default_attitude_rate_hz")]
    pub attitude_rate_hz: f64,
    /// LOCAL_POSITION_NED rate (its estimate), Hz (1–200). Default 30.
    #[serde(default = "default_position_rate_hz")]
    pub position_rate_hz: f64,
    /// External vision older than this no longer counts for arming, s. Default 0.5
    /// (PX4 EKF2 drops a source after ~0.5 s without data).
    #[serde(default = "default_vision_timeout_s")]
    pub vision_timeout_s: f64,
    /// Random-walk of the estimator's velocity error (the integrated IMU's drift),
    /// m/s per √s. Default 0.02. Without vision the estimate wanders off by that.
    #[serde(default = "default_velocity_drift")]
    pub velocity_drift_m_s_per_sqrt_s: f64,
    /// Seed of that drift. Default 1.
    #[serde(default = "default_drift_seed")]
    pub seed: u64,
}

fn default_autopilot_system_id() -> u8 {
    1
}
fn default_gcs_system_id() -> u8 {
    255
}
fn default_attitude_rate_hz() -> f64 {
    50.0
}
fn default_position_rate_hz() -> f64 {
    30.0
}
fn default_vision_timeout_s() -> f64 {
    0.5
}
fn default_velocity_drift() -> f64 {
    0.02
}
fn default_drift_seed() -> u64 {
    1
}

impl SimAutopilotSettings {
    /// Settings listening on `endpoint` with every default.
    pub fn on(endpoint: impl Into<String>) -> Self {
        SimAutopilotSettings {
            endpoint: endpoint.into(),
            system_id: default_autopilot_system_id(),
            gcs_system_id: default_gcs_system_id(),
            peer: None,
            attitude_rate_hz: default_attitude_rate_hz(),
            position_rate_hz: default_position_rate_hz(),
            vision_timeout_s: default_vision_timeout_s(),
            velocity_drift_m_s_per_sqrt_s: default_velocity_drift(),
            seed: default_drift_seed(),
        }
    }

    /// The parsed endpoint.
    pub fn parsed_endpoint(&self) -> Result<ocellus_control::mavlink_link::Endpoint, String> {
        self.endpoint
            .parse::<ocellus_control::mavlink_link::Endpoint>()
            .map_err(|e| e.to_string())
    }

    /// Checks every value; the error is `(field relative to the entity, reason)`.
    pub fn validate(&self) -> Result<(), (String, String)> {
        use ocellus_control::mavlink_link::Endpoint;
        let err = |f: &str, r: String| Err((format!("mavlink.{f}"), r));
        let endpoint = self.parsed_endpoint().map_err(|e| {
            (
                String::from("mavlink.endpoint"),
                format!("{:?}: {e}", self.endpoint),
            )
        })?;
        if let Err((f, value, reason)) =
            super::vehicles::check_link(&endpoint, self.peer, &self.endpoint)
        {
            return err(f, format!("{value}: {reason}"));
        }
        if matches!(endpoint, Endpoint::Serial { .. }) {
            return err(
                "endpoint",
                format!(
                    "{:?}: the sim autopilot speaks UDP (udpin/udpout)",
                    self.endpoint
                ),
            );
        }
        if self.system_id == 0 {
            return err("system_id", "0 is the broadcast id; use 1..=255".into());
        }
        if self.gcs_system_id == 0 || self.gcs_system_id == self.system_id {
            return err(
                "gcs_system_id",
                format!(
                    "{}: must be 1..=255 and not the vehicle's own system_id",
                    self.gcs_system_id
                ),
            );
        }
        for (f, v) in [
            ("attitude_rate_hz", self.attitude_rate_hz),
            ("position_rate_hz", self.position_rate_hz),
        ] {
            if !(v.is_finite() && (1.0..=200.0).contains(&v)) {
                return err(f, format!("{v} must be 1 to 200 Hz"));
            }
        }
        let t = self.vision_timeout_s;
        if !(t.is_finite() && t > 0.0 && t <= 5.0) {
            return err("vision_timeout_s", format!("{t} must be in (0, 5] s"));
        }
        let d = self.velocity_drift_m_s_per_sqrt_s;
        if !(d.is_finite() && (0.0..=1.0).contains(&d)) {
            return err(
                "velocity_drift_m_s_per_sqrt_s",
                format!("{d} must be in [0, 1] m/s/√s"),
            );
        }
        Ok(())
    }
}

fn default_vehicle_markers() -> Vec<[f64; 3]> {
    MARKER_PATTERNS[0].to_vec()
}

fn default_vehicle_marker_radius_m() -> f64 {
    0.0125
}

fn default_vehicle_link_timeout_s() -> f64 {
    0.5
}

fn default_failsafe_descent_m_s() -> f64 {
    0.5
}

impl Default for QuadrotorSettings {
    fn default() -> Self {
        QuadrotorSettings {
            start_m: [0.0; 3],
            yaw_rad: 0.0,
            params: ParamsPreset::Pelican,
            markers_m: default_vehicle_markers(),
            marker_radius_m: default_vehicle_marker_radius_m(),
            colour: MarkerColour::White,
            gusts: Vec::new(),
            link_timeout_s: default_vehicle_link_timeout_s(),
            failsafe_descent_m_s: default_failsafe_descent_m_s(),
            mavlink: None,
        }
    }
}

/// Most markers on one vehicle (the tracker's rigid-body limit).
pub const MAX_VEHICLE_MARKERS: usize = crate::wire::MAX_BODY_MARKERS;

impl QuadrotorSettings {
    /// Checks every value; the error is `(field relative to the entity, reason)`.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let err = |f: &str, r: String| Err((f.to_owned(), r));
        if !self.start_m.iter().all(|v| v.is_finite()) || self.start_m[2] < 0.0 {
            return err(
                "start_m",
                format!("{:?} must be finite with z >= 0 (the ground)", self.start_m),
            );
        }
        if !self.yaw_rad.is_finite() {
            return err("yaw_rad", format!("{} must be finite", self.yaw_rad));
        }
        let n = self.markers_m.len();
        if !(3..=MAX_VEHICLE_MARKERS).contains(&n) {
            return err(
                "markers_m",
                format!("{n} markers: a vehicle needs 3 to {MAX_VEHICLE_MARKERS}"),
            );
        }
        for (i, m) in self.markers_m.iter().enumerate() {
            let r = (m[0] * m[0] + m[1] * m[1] + m[2] * m[2]).sqrt();
            if !(r.is_finite() && r <= 1.0) {
                return err(
                    &format!("markers_m[{i}]"),
                    format!("{m:?} must be finite and within 1 m of the centre of mass"),
                );
            }
        }
        let r = self.marker_radius_m;
        if !(r.is_finite() && r > 0.0 && r < 0.05) {
            return err("marker_radius_m", format!("{r} must be in (0, 0.05) m"));
        }
        for (i, g) in self.gusts.iter().enumerate() {
            if !(g.at_s.is_finite() && g.at_s >= 0.0) {
                return err(
                    &format!("gusts[{i}].at_s"),
                    format!("{} must be >= 0", g.at_s),
                );
            }
            if !(g.duration_s.is_finite() && g.duration_s > 0.0) {
                return err(
                    &format!("gusts[{i}].duration_s"),
                    format!("{} must be > 0", g.duration_s),
                );
            }
            let f = g.force_n;
            if !(f.iter().all(|v| v.is_finite()) && Vector3::from(f).norm() <= 100.0) {
                return err(
                    &format!("gusts[{i}].force_n"),
                    format!("{f:?} must be finite and at most 100 N"),
                );
            }
        }
        let t = self.link_timeout_s;
        if !(t.is_finite() && t > 0.0 && t <= 10.0) {
            return err("link_timeout_s", format!("{t} must be in (0, 10] s"));
        }
        let d = self.failsafe_descent_m_s;
        if !(d.is_finite() && d > 0.0 && d <= 3.0) {
            return err("failsafe_descent_m_s", format!("{d} must be in (0, 3] m/s"));
        }
        if let Some(m) = &self.mavlink {
            m.validate()?;
        }
        Ok(())
    }
}

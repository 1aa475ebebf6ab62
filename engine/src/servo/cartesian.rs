//! `ocellus servo cartesian`: the Cartesian visual-servo experiment of the source system
//! (BACKGROUND.md), closed through the whole pipeline: a gantry ([`crate::sim::gantry`])
//! stands in the mocap volume; its tip should follow a target marker. Vision (sim world →
//! synthetic cameras → capture processes → fusion → tracks) measures the target (a free
//! point) and the tip (from the tool plate's 6-DoF pose).
//!
//! 1. [`crate::servo::registration`]: the guided routine finds `r_robot_world,
//!    t_robot_world` by moving the tip through box corners on the robot's encoders;
//!    `--registration-error-deg/-mm` then spoil the estimate on purpose.
//! 2. The 50 Hz loop ([`ocellus_control::loop_runner::LoopRunner`] on CLOCK_MONOTONIC): tracks →
//!    [`vision::VisionReader`] → target estimator ([`estimator`]) → watchdog and
//!    [`controller::CartesianController`] (open or closed loop) → tip reference → the
//!    gantry's own 50 Hz encoder servo over the sim link.
//! 3. The figures ([`report`]) from the sim world's truth: tracking error, settling,
//!    steady state; the vision-measured error; loop rate and jitter; exposure → command
//!    latency; safety events. See `docs/SERVO.md`.
//!
//! [`run_cartesian`] is the whole experiment as a function (the CLI and the demo call it).

pub mod controller;
pub mod estimator;
pub mod experiment;
pub mod look_and_move;
pub mod report;
pub mod servo_loop;
pub mod vision;

use std::path::PathBuf;

use nalgebra::{Rotation3, Unit, Vector3};
use serde::Serialize;

pub use controller::Mode;
pub use experiment::run_cartesian;

use crate::rig::RigidBodySettings;
use crate::rig::sim::GantrySettings;
use crate::rig::sim::{EntitySettings, MotionSettings, SimSettings, TargetSettings};
use crate::servo::registration::RobotFromWorld;

/// Rig name of the experiment (its services are `ocellus/servo_cartesian/...`).
pub const RIG_NAME: &str = "servo_cartesian";
/// Index of the target in the sim world.
pub const TARGET_ENTITY: u32 = 0;
/// Index of the gantry in the sim world.
pub const GANTRY_ENTITY: u32 = 1;
/// Name of the tool plate's rigid body in the experiment's rig (its ID in the tracks:
/// [`crate::rig::Rig::rigid_body_id`]).
pub const TOOL_BODY: &str = "tool";
/// The servo host's loop rate, Hz (the source system's 50 Hz).
pub const LOOP_RATE_HZ: f64 = ocellus_control::loop_runner::DEFAULT_LOOP_RATE_HZ;
/// A measurement older than this many camera frame periods is stale.
pub const MAX_AGE_FRAMES: u64 = 3;

/// True `r_world_robot` of the gantry, rotation vector, rad: 20° of yaw and ~0.7° of tilt
/// (a robot set down by hand, not aligned with the mocap axes, on a floor not quite level).
pub const GANTRY_ROTATION_WORLD_ROBOT: [f64; 3] = [0.01, -0.008, 0.35];
/// Where the middle of the gantry's reach (tip at axes (0.25, 0.25, 0.25) m) is in the
/// world: the centre of the cameras' view.
pub const WORKSPACE_CENTRE_WORLD_M: [f64; 3] = [0.0, 0.0, 1.0];
/// The static target, world, m: 5 cm from the workspace centre.
pub const STATIC_TARGET_WORLD_M: [f64; 3] = [0.04, -0.03, 1.02];
/// The circle target: centre (world, m), radius (m), period (s): 6.3 cm/s.
pub const CIRCLE_TARGET: ([f64; 3], f64, f64) = ([0.0, 0.0, 1.0], 0.1, 10.0);
/// Axis of the deliberate registration rotation error (robot frame, normalised): not a
/// coordinate axis, so every axis of the robot sees part of it.
pub const PERTURBATION_AXIS: [f64; 3] = [1.0, -2.0, 2.0];
/// Direction of the deliberate registration translation error (robot frame, normalised).
pub const PERTURBATION_SHIFT_DIR: [f64; 3] = [2.0, 2.0, -1.0];

/// What the target does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum TargetKind {
    /// Still, at [`STATIC_TARGET_WORLD_M`].
    Static,
    /// A horizontal circle ([`CIRCLE_TARGET`]).
    Circle,
}

impl TargetKind {
    /// `"static"` or `"circle"`.
    pub fn name(self) -> &'static str {
        match self {
            TargetKind::Static => "static",
            TargetKind::Circle => "circle",
        }
    }
}

/// What to run.
#[derive(Debug, Clone)]
pub struct CartesianOptions {
    /// Open or closed loop.
    pub mode: Mode,
    /// Static or circle target.
    pub target: TargetKind,
    /// Seconds of the experiment loop (after registration).
    pub seconds: f64,
    /// Cameras, 2..=4.
    pub cameras: usize,
    /// Camera trigger rate, Hz.
    pub camera_rate_hz: f64,
    /// Deliberate registration rotation error, degrees.
    pub registration_error_deg: f64,
    /// Deliberate registration translation error, mm.
    pub registration_error_mm: f64,
    /// Registration points, 6..=8.
    pub registration_points: usize,
    /// RMS tracking error counts from this many seconds into the loop.
    pub settle_window_s: f64,
    /// Settling band, mm.
    pub settle_band_mm: f64,
    /// Fault injection: SIGKILL every camera this many seconds into the loop.
    pub kill_cameras_at_s: Option<f64>,
    /// Write the summary JSON here.
    pub summary: Option<PathBuf>,
    /// Write the SVG plots into this directory (`{mode}_{target}_error.svg`,
    /// `{mode}_{target}_paths.svg`); created if missing.
    pub plots: Option<PathBuf>,
    /// The `ocellus` executable.
    pub exe: PathBuf,
    /// Keep the generated rig here.
    pub rig_dir: Option<PathBuf>,
    /// Write the fitted registration here (`crate::servo::registration_file`).
    pub save_registration: Option<PathBuf>,
}

impl CartesianOptions {
    /// The defaults for `mode` and `target`: 20 s, 4 cameras at 50 Hz (the servo rate; see docs/SERVO.md), no registration
    /// error, 8 points, 3 s settling window, 1 mm band.
    pub fn new(mode: Mode, target: TargetKind, exe: PathBuf) -> Self {
        CartesianOptions {
            mode,
            target,
            seconds: 20.0,
            cameras: 4,
            camera_rate_hz: 50.0,
            registration_error_deg: 0.0,
            registration_error_mm: 0.0,
            registration_points: crate::servo::registration::MAX_POINTS,
            settle_window_s: 3.0,
            settle_band_mm: 1.0,
            kill_cameras_at_s: None,
            summary: None,
            plots: None,
            exe,
            rig_dir: None,
            save_registration: None,
        }
    }

    /// Checks the options; the error names the flag.
    pub fn validate(&self) -> Result<(), CartesianError> {
        let bad = |flag: &'static str, value: String, reason: &str| {
            Err(CartesianError::Options {
                flag,
                value,
                reason: reason.to_owned(),
            })
        };
        if !(self.seconds.is_finite() && self.seconds >= 1.0 && self.seconds <= 3600.0) {
            return bad("--seconds", self.seconds.to_string(), "must be 1 to 3600");
        }
        if !(2..=4).contains(&self.cameras) {
            return bad(
                "--cameras",
                self.cameras.to_string(),
                "the demo rig has 2 to 4 cameras",
            );
        }
        if !(self.camera_rate_hz.is_finite() && (25.0..=500.0).contains(&self.camera_rate_hz)) {
            return bad(
                "--camera-rate-hz",
                self.camera_rate_hz.to_string(),
                "must be 25 to 500 Hz",
            );
        }
        if !(self.registration_error_deg.is_finite()
            && (0.0..=10.0).contains(&self.registration_error_deg))
        {
            return bad(
                "--registration-error-deg",
                self.registration_error_deg.to_string(),
                "must be 0 to 10 degrees",
            );
        }
        if !(self.registration_error_mm.is_finite()
            && (0.0..=25.0).contains(&self.registration_error_mm))
        {
            return bad(
                "--registration-error-mm",
                self.registration_error_mm.to_string(),
                "must be 0 to 25 mm (the closed loop corrects at most 30 mm)",
            );
        }
        if !(crate::servo::registration::MIN_POINTS..=crate::servo::registration::MAX_POINTS)
            .contains(&self.registration_points)
        {
            return bad(
                "--registration-points",
                self.registration_points.to_string(),
                "must be 6 to 8 (box corners)",
            );
        }
        if !(self.settle_window_s.is_finite()
            && self.settle_window_s >= 0.0
            && self.settle_window_s < self.seconds)
        {
            return bad(
                "--settle-window-s",
                self.settle_window_s.to_string(),
                "must be ≥ 0 and shorter than --seconds",
            );
        }
        if !(self.settle_band_mm.is_finite() && self.settle_band_mm > 0.0) {
            return bad(
                "--settle-band-mm",
                self.settle_band_mm.to_string(),
                "must be > 0",
            );
        }
        if let Some(k) = self.kill_cameras_at_s
            && !(k.is_finite() && k >= 0.0 && k < self.seconds)
        {
            return bad(
                "--kill-cameras-at-s",
                k.to_string(),
                "must be within the run (0 to --seconds)",
            );
        }
        Ok(())
    }
}

/// The experiment's geometry: where the gantry stands, its tool, the target.
#[derive(Debug, Clone, PartialEq)]
pub struct Layout {
    /// The gantry entity.
    pub gantry: GantrySettings,
    /// The target entity.
    pub target: TargetSettings,
}

impl Layout {
    /// The layout for `target`: the gantry placed by [`GANTRY_ROTATION_WORLD_ROBOT`] with
    /// the middle of its reach at [`WORKSPACE_CENTRE_WORLD_M`].
    pub fn new(target: TargetKind) -> Self {
        let motion = match target {
            TargetKind::Static => MotionSettings::Static {
                position_m: STATIC_TARGET_WORLD_M,
            },
            TargetKind::Circle => MotionSettings::Circle {
                centre_m: CIRCLE_TARGET.0,
                radius_m: CIRCLE_TARGET.1,
                period_s: CIRCLE_TARGET.2,
                phase_rad: 0.0,
            },
        };
        Self::placed(WORKSPACE_CENTRE_WORLD_M, motion)
    }

    /// The gantry placed by [`GANTRY_ROTATION_WORLD_ROBOT`] with the middle of its reach at
    /// `centre_world_m`, and a 12.5 mm white target moving by `motion`.
    pub fn placed(centre_world_m: [f64; 3], motion: MotionSettings) -> Self {
        let r = Rotation3::new(Vector3::from(GANTRY_ROTATION_WORLD_ROBOT));
        let mut gantry = GantrySettings::new(GANTRY_ROTATION_WORLD_ROBOT, [0.0; 3]);
        let centre_robot =
            Vector3::from(gantry.start_axes_m()) + Vector3::from(gantry.tool_offset_m);
        gantry.t_world_robot_m = (Vector3::from(centre_world_m) - r * centre_robot).into();
        Layout {
            gantry,
            target: TargetSettings {
                radius_m: 0.0125,
                colour: Default::default(),
                motion,
            },
        }
    }

    /// The sim world: the target (entity 0) and the gantry (entity 1).
    pub fn sim(&self) -> SimSettings {
        SimSettings {
            rate_hz: 1000.0,
            entities: vec![
                EntitySettings::Target(self.target.clone()),
                EntitySettings::Gantry(self.gantry.clone()),
            ],
        }
    }

    /// The tool plate as fusion tracks it.
    pub fn tool_body(&self) -> RigidBodySettings {
        RigidBodySettings {
            name: TOOL_BODY.into(),
            markers_m: self.gantry.plate_markers_m.clone(),
        }
    }

    /// The tool as the servo reads it, tracked as body `body_id`.
    pub fn tool_model_as(&self, body_id: u32) -> vision::ToolModel {
        vision::ToolModel {
            body_id,
            tip_in_plate_m: Vector3::from(self.gantry.tip_in_plate_m),
            markers_m: self
                .gantry
                .plate_markers_m
                .iter()
                .map(|m| Vector3::from(*m))
                .collect(),
        }
    }

    /// The true registration (for reports: how wrong the estimate is).
    pub fn true_robot_from_world(&self) -> crate::servo::registration::RobotFromWorld {
        crate::servo::registration::RobotFromWorld::from_world_robot(
            self.gantry.r_world_robot(),
            Vector3::from(self.gantry.t_world_robot_m),
        )
    }

    /// The reach as a target region, through the registration estimate `estimate`.
    pub fn target_region(&self, estimate: RobotFromWorld) -> vision::TargetRegion {
        let (min_m, max_m) = self.workspace_robot_m();
        vision::TargetRegion {
            robot_from_world: estimate,
            min_m,
            max_m,
        }
    }

    /// The true placement spoilt on purpose by `deg` about [`PERTURBATION_AXIS`] and `mm`
    /// along [`PERTURBATION_SHIFT_DIR`] (pivot: the middle of the reach): the "nominal
    /// mounting" a servo starts from when it skips the guided registration.
    pub fn nominal_mounting(&self, deg: f64, mm: f64) -> RobotFromWorld {
        let truth = self.true_robot_from_world();
        let (axis, dir) = perturbation_directions();
        let centre = truth.world_point(&self.centre_robot_m());
        truth.perturbed(&axis, deg.to_radians(), &(dir * mm * 1e-3), &centre)
    }

    /// The middle of the reach, robot frame (tip), m.
    pub fn centre_robot_m(&self) -> Vector3<f64> {
        Vector3::from(self.gantry.start_axes_m()) + Vector3::from(self.gantry.tool_offset_m)
    }

    /// The tip's reference box, robot frame: the travel plus the tool offset, 5 mm inside
    /// the hard stops.
    pub fn workspace_robot_m(&self) -> (Vector3<f64>, Vector3<f64>) {
        let a = self.gantry.axis_params();
        let tool = Vector3::from(self.gantry.tool_offset_m);
        let margin = 0.005;
        (
            Vector3::repeat(a.travel_min_m + margin) + tool,
            Vector3::repeat(a.travel_max_m - margin) + tool,
        )
    }
}

/// The deliberate registration error's axis and shift direction, unit vectors.
pub fn perturbation_directions() -> (Unit<Vector3<f64>>, Vector3<f64>) {
    (
        Unit::new_normalize(Vector3::from(PERTURBATION_AXIS)),
        Vector3::from(PERTURBATION_SHIFT_DIR).normalize(),
    )
}

/// Errors of the experiment.
#[derive(Debug, thiserror::Error)]
pub enum CartesianError {
    /// A bad option.
    #[error("servo cartesian: {flag} {value}: {reason}")]
    Options {
        /// The flag.
        flag: &'static str,
        /// Its value.
        value: String,
        /// Why.
        reason: String,
    },
    /// The session (sim world, cameras, fusion) failed.
    #[error(transparent)]
    Session(#[from] crate::servo::session::SessionError),
    /// The sim link failed.
    #[error(transparent)]
    Sim(#[from] crate::sim::SimError),
    /// Registration failed.
    #[error(transparent)]
    Registration(#[from] crate::servo::registration::RegistrationError),
    /// Target or tool not tracked after registration.
    #[error(
        "servo cartesian: after registration the target was {} and the tool {} within {timeout_s} s",
        if *target { "tracked" } else { "not tracked" },
        if *tool { "tracked" } else { "not tracked" }
    )]
    NotAcquired {
        /// Whether the target was tracked.
        target: bool,
        /// Whether the tool was tracked.
        tool: bool,
        /// The wait, s.
        timeout_s: f64,
    },
    /// The rig has no rigid body of this name (the tool plate).
    #[error("servo cartesian: the rig has no rigid body named {0:?}")]
    NoToolBody(&'static str),
    /// A controller setting was refused.
    #[error("servo cartesian: {0}")]
    Control(#[from] ocellus_control::ControlError),
    /// The host asked the loop to stop before it started (the demo ended first).
    #[error("servo: stopped before target and tool were acquired")]
    Stopped,
    /// The robot's link failed (an alarm, a vanished serial port, a move that never ended).
    #[error("servo: {actuator}: {reason}")]
    Actuator {
        /// Which actuator (e.g. `grbl /dev/ttyUSB0`).
        actuator: String,
        /// Why.
        reason: String,
    },
    /// Writing an output failed.
    #[error("{path}: {reason}")]
    Output {
        /// The file.
        path: PathBuf,
        /// Why.
        reason: String,
    },
}

/// Dumps `v` as pretty JSON into `path`.
pub(crate) fn write_json(path: &std::path::Path, v: &impl Serialize) -> Result<(), CartesianError> {
    let err = |reason: String| CartesianError::Output {
        path: path.to_owned(),
        reason,
    };
    let text = serde_json::to_string_pretty(v).map_err(|e| err(e.to_string()))?;
    std::fs::write(path, text + "\n").map_err(|e| err(e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_puts_the_reach_in_view_and_validates() {
        for kind in [TargetKind::Static, TargetKind::Circle] {
            let l = Layout::new(kind);
            assert!(l.sim().validate().is_ok());
            let t = l.true_robot_from_world();
            let c = t.world_point(&l.centre_robot_m());
            assert!((c - Vector3::from(WORKSPACE_CENTRE_WORLD_M)).norm() < 1e-12);
            // The target is inside the reference box, in the robot frame.
            let (lo, hi) = l.workspace_robot_m();
            let p = t.point(&Vector3::from(STATIC_TARGET_WORLD_M));
            assert!((0..3).all(|i| p[i] > lo[i] && p[i] < hi[i]), "{p}");
        }
        assert_eq!(
            Layout::new(TargetKind::Static).tool_body().markers_m.len(),
            4
        );
    }

    #[test]
    fn options_are_checked_by_flag() {
        let exe = PathBuf::from("ocellus");
        let mut o = CartesianOptions::new(Mode::Closed, TargetKind::Static, exe);
        assert!(o.validate().is_ok());
        o.seconds = 0.5;
        assert!(o.validate().unwrap_err().to_string().contains("--seconds"));
        o.seconds = 10.0;
        o.registration_points = 5;
        assert!(
            o.validate()
                .unwrap_err()
                .to_string()
                .contains("--registration-points")
        );
        o.registration_points = 6;
        o.kill_cameras_at_s = Some(12.0);
        assert!(
            o.validate()
                .unwrap_err()
                .to_string()
                .contains("--kill-cameras-at-s")
        );
    }
}

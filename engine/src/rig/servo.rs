//! The rig file's `[servo]` section: the servo `ocellus run` closes on the tracks
//! (`docs/SERVO.md`, "The servo on your rig"): mode, registration file, tool body, the
//! tip's workspace, gains and the actuator. Read and validated here against the rest of
//! the rig file; `crate::servo::live` resolves it into what the servo thread runs.

use std::path::PathBuf;

use ocellus_control::grbl::GrblConfig;
use serde::{Deserialize, Serialize};

use super::sim::EntitySettings;
use super::{RigFile, SceneSettings, SettingError};

/// Where the servo's reference comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Vision gives the reference; the encoders close the loop.
    Open,
    /// Vision measures target and tip; a PI on the vision error corrects the reference.
    Closed,
}

impl Mode {
    /// `"open"` or `"closed"`.
    pub fn name(self) -> &'static str {
        match self {
            Mode::Open => "open",
            Mode::Closed => "closed",
        }
    }
}

fn yes() -> bool {
    true
}
fn three() -> u64 {
    3
}

/// `[servo]` of a rig file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServoSettings {
    /// `open`: vision gives the reference; `closed`: vision measures target and tip.
    pub mode: Mode,
    /// The registration file (world → robot), relative to the rig file's directory.
    pub registration: PathBuf,
    /// The tool's rigid body (a `[[rigid_bodies]]` name); required in closed loop.
    #[serde(default)]
    pub tool_body: Option<String>,
    /// The tip in the tool body's frame, m. Default the body's origin.
    #[serde(default)]
    pub tip_in_body_m: [f64; 3],
    /// The tip's box, robot frame, m: no reference or jog goes outside it.
    pub workspace_min_m: [f64; 3],
    /// Its upper corner, m.
    pub workspace_max_m: [f64; 3],
    /// Only a point inside the workspace (through the registration) is taken for the
    /// target. Default true: other markers in the volume are never the target.
    #[serde(default = "yes")]
    pub target_in_workspace: bool,
    /// Sim actuator: where the tip is held until target and tool are tracked, robot
    /// frame, m. Default the workspace's middle.
    #[serde(default)]
    pub hold_at_m: Option<[f64; 3]>,
    /// Oldest measurement used, in trigger periods. Default 3.
    #[serde(default = "three")]
    pub max_age_frames: u64,
    /// The continuous loop's gains and speed limit.
    #[serde(default)]
    pub gains: GainSettings,
    /// What moves the tip.
    pub actuator: ActuatorSettings,
}

/// Gains of the continuous loop (`[servo.gains]`; `ocellus servo cartesian`'s defaults).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GainSettings {
    /// Closed loop: proportional gain. Default 0.5.
    pub kp: f64,
    /// Closed loop: integral gain, 1/s. Default 4.
    pub ki_per_s: f64,
    /// Closed loop: largest correction, m. Default 0.03.
    pub correction_limit_m: f64,
    /// Closed loop: the integral accumulates within this error, m. Default 0.01.
    pub integral_zone_m: f64,
    /// Largest tip-reference speed, m/s. Default 0.25.
    pub max_tip_speed_m_s: f64,
}

impl Default for GainSettings {
    fn default() -> Self {
        // Why each value: `crate::servo::cartesian::controller::ControllerConfig`.
        GainSettings {
            kp: 0.5,
            ki_per_s: 4.0,
            correction_limit_m: 0.03,
            integral_zone_m: 0.01,
            max_tip_speed_m_s: 0.25,
        }
    }
}

/// `[servo.actuator]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum ActuatorSettings {
    /// A gantry of the rig's `[sim]` world.
    Sim(SimActuatorSettings),
    /// A Grbl gantry on a serial port.
    Grbl(GrblActuatorSettings),
}

/// `[servo.actuator]` with `kind = "sim"`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimActuatorSettings {
    /// Index of the gantry in `[sim].entities`.
    pub entity: u32,
}

fn feed() -> f64 {
    600.0
}
fn tolerance() -> f64 {
    0.2
}
fn gain() -> f64 {
    0.8
}
fn samples() -> u32 {
    5
}
fn max_step() -> f64 {
    20.0
}
fn move_timeout() -> f64 {
    30.0
}

/// `[servo.actuator]` with `kind = "grbl"` (look-and-move).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GrblActuatorSettings {
    /// The serial port, e.g. `/dev/ttyUSB0`.
    pub port: String,
    /// Jog feed, mm/min. Default 600.
    #[serde(default = "feed")]
    pub feed_mm_min: f64,
    /// A step this short is no move, mm. Default 0.2.
    #[serde(default = "tolerance")]
    pub tolerance_mm: f64,
    /// Closed loop: fraction of the seen error each move removes, (0, 1]. Default 0.8.
    #[serde(default = "gain")]
    pub gain: f64,
    /// Measurements averaged per look, 1..=100. Default 5.
    #[serde(default = "samples")]
    pub samples: u32,
    /// Longest jog, mm. Default 20.
    #[serde(default = "max_step")]
    pub max_step_mm: f64,
    /// Longest move (jog → Idle), s. Default 30.
    #[serde(default = "move_timeout")]
    pub move_timeout_s: f64,
    /// The serial link (`[servo.actuator.link]`: baud, buffer, timeouts; `GrblConfig`).
    #[serde(default)]
    pub link: GrblConfig,
}

fn bad(field: &str, value: impl std::fmt::Debug, reason: &str) -> SettingError {
    SettingError::new(format!("servo.{field}"), format!("{value:?}"), reason)
}

impl ServoSettings {
    /// Checks the section against the rest of the rig file (not the registration file,
    /// which [`LivePlan::new`] reads).
    pub fn validate(&self, rig: &RigFile) -> Result<(), SettingError> {
        let finite = |v: &[f64; 3]| v.iter().all(|x| x.is_finite());
        if !finite(&self.tip_in_body_m) {
            return Err(bad("tip_in_body_m", self.tip_in_body_m, "must be finite"));
        }
        let (lo, hi) = (self.workspace_min_m, self.workspace_max_m);
        if !finite(&lo) {
            return Err(bad("workspace_min_m", lo, "must be finite"));
        }
        if !(finite(&hi) && (0..3).all(|i| lo[i] < hi[i])) {
            return Err(bad(
                "workspace_max_m",
                hi,
                &format!("must be finite and above workspace_min_m {lo:?} on every axis"),
            ));
        }
        if let Some(h) = self.hold_at_m
            && !(finite(&h) && (0..3).all(|i| lo[i] <= h[i] && h[i] <= hi[i]))
        {
            return Err(bad("hold_at_m", h, "must be inside the workspace box"));
        }
        if !(1..=100).contains(&self.max_age_frames) {
            return Err(bad(
                "max_age_frames",
                self.max_age_frames,
                "must be 1..=100",
            ));
        }
        let g = &self.gains;
        for (name, v) in [("gains.kp", g.kp), ("gains.ki_per_s", g.ki_per_s)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(bad(name, v, "must be finite and ≥ 0"));
            }
        }
        for (name, v) in [
            ("gains.correction_limit_m", g.correction_limit_m),
            ("gains.integral_zone_m", g.integral_zone_m),
            ("gains.max_tip_speed_m_s", g.max_tip_speed_m_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(name, v, "must be finite and > 0"));
            }
        }
        match &self.tool_body {
            Some(name) if !rig.rigid_bodies.iter().any(|b| &b.name == name) => {
                let names: Vec<&str> = rig.rigid_bodies.iter().map(|b| b.name.as_str()).collect();
                return Err(bad(
                    "tool_body",
                    name,
                    &format!("not a [[rigid_bodies]] name (the rig has: {names:?})"),
                ));
            }
            Some(_) => {}
            None if self.mode == Mode::Closed => {
                return Err(bad(
                    "tool_body",
                    "(none)",
                    "the closed loop measures the tip: name the tool's rigid body",
                ));
            }
            None => {}
        }
        match &self.actuator {
            ActuatorSettings::Sim(s) => {
                if !matches!(rig.scene, SceneSettings::Sim) {
                    return Err(bad(
                        "actuator.kind",
                        "sim",
                        "a sim gantry is only seen by the cameras of a sim scene: \
                         set [scene] kind = \"sim\"",
                    ));
                }
                let entity = rig
                    .sim
                    .as_ref()
                    .and_then(|w| w.entities.get(s.entity as usize));
                if !matches!(entity, Some(EntitySettings::Gantry(_))) {
                    return Err(bad(
                        "actuator.entity",
                        s.entity,
                        "a sim actuator is a gantry of the rig's [sim] world: \
                         its index in [sim].entities",
                    ));
                }
            }
            ActuatorSettings::Grbl(s) => {
                if s.port.is_empty() {
                    return Err(bad("actuator.port", &s.port, "name the serial port"));
                }
                if let Err(e) = s.link.validate() {
                    return Err(bad("actuator.link", s.link, &e.to_string()));
                }
                if !(s.feed_mm_min.is_finite()
                    && s.feed_mm_min > 0.0
                    && s.feed_mm_min <= s.link.max_feed_mm_min)
                {
                    return Err(bad(
                        "actuator.feed_mm_min",
                        s.feed_mm_min,
                        &format!(
                            "must be in (0, link.max_feed_mm_min = {}]",
                            s.link.max_feed_mm_min
                        ),
                    ));
                }
                if !(s.tolerance_mm.is_finite() && s.tolerance_mm >= 0.001) {
                    return Err(bad(
                        "actuator.tolerance_mm",
                        s.tolerance_mm,
                        "must be ≥ 0.001 (Grbl's resolution)",
                    ));
                }
                if !(s.gain.is_finite() && s.gain > 0.0 && s.gain <= 1.0) {
                    return Err(bad("actuator.gain", s.gain, "must be in (0, 1]"));
                }
                if !(1..=100).contains(&s.samples) {
                    return Err(bad("actuator.samples", s.samples, "must be 1..=100"));
                }
                // Below the driver's limit with a margin: a step scaled to the limit can
                // round above it.
                if !(s.max_step_mm.is_finite()
                    && s.max_step_mm > s.tolerance_mm
                    && s.max_step_mm <= 0.99 * s.link.max_jog_mm)
                {
                    return Err(bad(
                        "actuator.max_step_mm",
                        s.max_step_mm,
                        &format!(
                            "must be above tolerance_mm and at most 0.99 × link.max_jog_mm = {}",
                            0.99 * s.link.max_jog_mm
                        ),
                    ));
                }
                if !(s.move_timeout_s.is_finite()
                    && s.move_timeout_s > 0.0
                    && s.move_timeout_s <= 3600.0)
                {
                    return Err(bad(
                        "actuator.move_timeout_s",
                        s.move_timeout_s,
                        "must be in (0, 3600] s",
                    ));
                }
            }
        }
        Ok(())
    }
}

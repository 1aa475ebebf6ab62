//! The rig file's `[sim]` section: what the sim world integrates (`docs/SIM.md`).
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

use nalgebra::Vector3;
use ocellus_control::trajectory::{Circle, Lissajous, Reference, Trajectory};
use serde::{Deserialize, Serialize};

use crate::rig::MarkerColour;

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
    Gantry(crate::sim::gantry::GantrySettings),
    /// A quadrotor with its autopilot (`ocellus_engine::sim::quadrotor`).
    Quadrotor(crate::sim::quadrotor::QuadrotorSettings),
    /// The `ocellus demo` world's scripted mocap markers (three free markers and the demo
    /// rigid body, [`crate::demo::scene::DemoScene`]) at absolute CLOCK_MONOTONIC time.
    Mocap(MocapSettings),
}

/// The demo's scripted markers (`kind = "mocap"`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MocapSettings {
    /// The scene's time zero, ns of CLOCK_MONOTONIC (not the world's start: every process
    /// of a demo run, and its accuracy report, use the same absolute clock). Default 0.
    #[serde(default)]
    pub epoch_ns: u64,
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
        if self.entities.is_empty() || self.entities.len() > crate::sim::wire::SIM_MAX_ENTITIES {
            return Err((
                "sim.entities".into(),
                format!(
                    "{} entities: a sim world has 1 to {}",
                    self.entities.len(),
                    crate::sim::wire::SIM_MAX_ENTITIES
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
                EntitySettings::Mocap(_) => {}
            }
        }
        Ok(())
    }
}

//! What the synthetic cameras look at: spherical markers and where they are at a time.
//!
//! A [`SceneProvider`] answers "which markers are where at `t_ns`" (CLOCK_MONOTONIC
//! nanoseconds, the clock of every Ocellus process). The renderer asks it several times per
//! frame when motion blur is on, so implementations must be cheap, must not allocate once
//! `out` has grown to the marker count, and must return the markers in the same order and
//! number at every time within one exposure (marker `i` is the same sphere at every
//! sub-sample). [`TrajectoryScene`] moves free markers along closed-form paths; the demo's
//! sim world is another implementation (not in this crate).

use std::f64::consts::TAU;

use nalgebra::{Point3, Vector3};

use super::SynthError;

/// Radiance of a surface in grey levels per channel (0–255 maps to the 8-bit output range;
/// values above 255 model an over-exposed target and clip in the image).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Colour {
    /// Red.
    pub r: f32,
    /// Green.
    pub g: f32,
    /// Blue.
    pub b: f32,
}

impl Colour {
    /// A white target at full scale (also the bright IR retro-reflector in GRAY8).
    pub const WHITE: Colour = Colour::grey(255.0);
    /// A red target as in the source system: bright red, little green and blue, so that
    /// colour detection has R ≫ G, B to key on (luma 94 in GRAY8).
    pub const RED: Colour = Colour {
        r: 230.0,
        g: 25.0,
        b: 25.0,
    };

    /// A grey (equal channels).
    pub const fn grey(level: f32) -> Colour {
        Colour {
            r: level,
            g: level,
            b: level,
        }
    }

    /// Rec. 601 luma `0.299 R + 0.587 G + 0.114 B`: what a monochrome sensor behind the
    /// same optics sees (used for GRAY8).
    pub fn luma(&self) -> f32 {
        0.299 * self.r + 0.587 * self.g + 0.114 * self.b
    }

    /// The channels as `[r, g, b]`.
    pub fn channels(&self) -> [f32; 3] {
        [self.r, self.g, self.b]
    }

    pub(crate) fn is_valid(&self) -> bool {
        self.channels().iter().all(|c| c.is_finite() && *c >= 0.0)
    }
}

/// A spherical marker at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Marker {
    /// Centre of the sphere, world frame, metres.
    pub position_world_m: Point3<f64>,
    /// Sphere radius, metres (> 0).
    pub radius_m: f64,
    /// Uniform radiance of the marker's image.
    pub colour: Colour,
}

/// Marker world positions as a function of time.
pub trait SceneProvider {
    /// Clears `out` and fills it with the markers at `t_ns` (CLOCK_MONOTONIC nanoseconds),
    /// in a stable order. Must not allocate once `out` has the capacity.
    fn markers_at(&self, t_ns: u64, out: &mut Vec<Marker>);
}

impl<T: SceneProvider + ?Sized> SceneProvider for Box<T> {
    fn markers_at(&self, t_ns: u64, out: &mut Vec<Marker>) {
        (**self).markers_at(t_ns, out);
    }
}

/// A scene given as a closure `Fn(t_ns, &mut Vec<Marker>)`.
#[derive(Debug, Clone, Copy)]
pub struct FnScene<F>(pub F);

impl<F: Fn(u64, &mut Vec<Marker>)> SceneProvider for FnScene<F> {
    fn markers_at(&self, t_ns: u64, out: &mut Vec<Marker>) {
        out.clear();
        (self.0)(t_ns, out);
    }
}

/// A closed-form path of a marker centre, world frame, metres; `t` in seconds is
/// `t_ns · 10⁻⁹`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Trajectory {
    /// Does not move.
    Static {
        /// Position.
        position_m: Point3<f64>,
    },
    /// Constant velocity: `start_m + velocity_m_s · (t − t0)` (t may precede t0).
    Linear {
        /// Position at `t0_ns`.
        start_m: Point3<f64>,
        /// Velocity, m/s.
        velocity_m_s: Vector3<f64>,
        /// Time of `start_m`, ns.
        t0_ns: u64,
    },
    /// `centre_m + axis_u_m · cos(2π t / period_s + phase_rad) + axis_v_m · sin(…)`: a
    /// circle when the axes are orthogonal and of equal length (see
    /// [`Trajectory::circle`]), an ellipse otherwise.
    Orbit {
        /// Centre.
        centre_m: Point3<f64>,
        /// Position offset at phase 0.
        axis_u_m: Vector3<f64>,
        /// Position offset at phase π/2.
        axis_v_m: Vector3<f64>,
        /// Period, s (> 0).
        period_s: f64,
        /// Phase at t = 0, radians.
        phase_rad: f64,
    },
    /// `centre_m + amplitude_m ⊙ sin(2π frequency_hz · t + phase_rad)`, per axis.
    Lissajous {
        /// Centre.
        centre_m: Point3<f64>,
        /// Amplitude per axis, m.
        amplitude_m: Vector3<f64>,
        /// Frequency per axis, Hz.
        frequency_hz: Vector3<f64>,
        /// Phase per axis, radians.
        phase_rad: Vector3<f64>,
    },
}

impl Trajectory {
    /// A circle of `radius_m` around `centre_m` in the plane with normal `normal`
    /// (need not be unit; counter-clockwise seen from the normal's tip).
    pub fn circle(
        centre_m: Point3<f64>,
        radius_m: f64,
        normal: Vector3<f64>,
        period_s: f64,
        phase_rad: f64,
    ) -> Trajectory {
        let n = normal.try_normalize(1e-12).unwrap_or_else(Vector3::z);
        // Any vector not parallel to n gives the in-plane basis.
        let helper = if n.x.abs() < 0.9 {
            Vector3::x()
        } else {
            Vector3::y()
        };
        let u = n.cross(&helper).normalize();
        let v = n.cross(&u);
        Trajectory::Orbit {
            centre_m,
            axis_u_m: u * radius_m,
            axis_v_m: v * radius_m,
            period_s,
            phase_rad,
        }
    }

    /// The position at `t_ns`.
    pub fn position_at(&self, t_ns: u64) -> Point3<f64> {
        let t_s = t_ns as f64 * 1e-9;
        match *self {
            Trajectory::Static { position_m } => position_m,
            Trajectory::Linear {
                start_m,
                velocity_m_s,
                t0_ns,
            } => {
                let dt_s = (i128::from(t_ns) - i128::from(t0_ns)) as f64 * 1e-9;
                start_m + velocity_m_s * dt_s
            }
            Trajectory::Orbit {
                centre_m,
                axis_u_m,
                axis_v_m,
                period_s,
                phase_rad,
            } => {
                // Reduce the time modulo the period in integer nanoseconds first, so the
                // phase keeps full precision after days of uptime.
                let period_ns = (period_s * 1e9).round().max(1.0) as u64;
                let a = TAU * (t_ns % period_ns) as f64 / period_ns as f64 + phase_rad;
                centre_m + axis_u_m * a.cos() + axis_v_m * a.sin()
            }
            Trajectory::Lissajous {
                centre_m,
                amplitude_m,
                frequency_hz,
                phase_rad,
            } => {
                let s = Vector3::from_fn(|i, _| {
                    (TAU * frequency_hz[i] * t_s + phase_rad[i]).sin() * amplitude_m[i]
                });
                centre_m + s
            }
        }
    }

    fn check(&self, index: usize) -> Result<(), SynthError> {
        let bad = |field: &'static str, value: f64| SynthError::InvalidTrajectory {
            index,
            field,
            value,
        };
        let finite3 =
            |field: &'static str, v: &Vector3<f64>| match v.iter().find(|c| !c.is_finite()) {
                Some(&c) => Err(bad(field, c)),
                None => Ok(()),
            };
        match self {
            Trajectory::Static { position_m } => finite3("position_m", &position_m.coords),
            Trajectory::Linear {
                start_m,
                velocity_m_s,
                ..
            } => {
                finite3("start_m", &start_m.coords)?;
                finite3("velocity_m_s", velocity_m_s)
            }
            Trajectory::Orbit {
                centre_m,
                axis_u_m,
                axis_v_m,
                period_s,
                phase_rad,
            } => {
                finite3("centre_m", &centre_m.coords)?;
                finite3("axis_u_m", axis_u_m)?;
                finite3("axis_v_m", axis_v_m)?;
                if !(period_s.is_finite() && *period_s >= 1e-9) {
                    return Err(bad("period_s", *period_s));
                }
                if !phase_rad.is_finite() {
                    return Err(bad("phase_rad", *phase_rad));
                }
                Ok(())
            }
            Trajectory::Lissajous {
                centre_m,
                amplitude_m,
                frequency_hz,
                phase_rad,
            } => {
                finite3("centre_m", &centre_m.coords)?;
                finite3("amplitude_m", amplitude_m)?;
                finite3("frequency_hz", frequency_hz)?;
                finite3("phase_rad", phase_rad)
            }
        }
    }
}

/// A marker that follows a [`Trajectory`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajectoryMarker {
    /// Path of the centre.
    pub trajectory: Trajectory,
    /// Sphere radius, metres (> 0).
    pub radius_m: f64,
    /// Radiance.
    pub colour: Colour,
}

/// Free markers moving along closed-form trajectories.
#[derive(Debug, Clone, PartialEq)]
pub struct TrajectoryScene {
    markers: Vec<TrajectoryMarker>,
}

impl TrajectoryScene {
    /// Validated constructor: finite parameters, positive radii and periods, valid colours.
    pub fn new(markers: Vec<TrajectoryMarker>) -> Result<Self, SynthError> {
        for (index, m) in markers.iter().enumerate() {
            m.trajectory.check(index)?;
            if !(m.radius_m.is_finite() && m.radius_m > 0.0) {
                return Err(SynthError::InvalidTrajectory {
                    index,
                    field: "radius_m",
                    value: m.radius_m,
                });
            }
            if !m.colour.is_valid() {
                return Err(SynthError::InvalidTrajectory {
                    index,
                    field: "colour",
                    value: f64::from(m.colour.luma()),
                });
            }
        }
        Ok(TrajectoryScene { markers })
    }

    /// A demo scene around the world origin: three white 7 mm markers on circles and
    /// Lissajous paths within a 0.5 m cube, and one red marker (the two target kinds of
    /// the source system). 7 mm: a common passive-marker radius (14 mm balls).
    pub fn demo() -> Self {
        let r = 0.007;
        let o = Point3::origin();
        TrajectoryScene {
            markers: vec![
                TrajectoryMarker {
                    trajectory: Trajectory::circle(o, 0.2, Vector3::z(), 4.0, 0.0),
                    radius_m: r,
                    colour: Colour::WHITE,
                },
                TrajectoryMarker {
                    trajectory: Trajectory::circle(
                        Point3::new(0.0, 0.0, 0.1),
                        0.15,
                        Vector3::new(1.0, 0.0, 1.0),
                        3.0,
                        1.0,
                    ),
                    radius_m: r,
                    colour: Colour::WHITE,
                },
                TrajectoryMarker {
                    trajectory: Trajectory::Lissajous {
                        centre_m: o,
                        amplitude_m: Vector3::new(0.25, 0.2, 0.15),
                        frequency_hz: Vector3::new(0.3, 0.4, 0.5),
                        phase_rad: Vector3::new(0.0, 0.5, 1.0),
                    },
                    radius_m: r,
                    colour: Colour::WHITE,
                },
                TrajectoryMarker {
                    trajectory: Trajectory::Lissajous {
                        centre_m: Point3::new(0.05, -0.05, 0.0),
                        amplitude_m: Vector3::new(0.2, 0.25, 0.1),
                        frequency_hz: Vector3::new(0.35, 0.25, 0.2),
                        phase_rad: Vector3::new(1.0, 0.0, 2.0),
                    },
                    radius_m: r,
                    colour: Colour::RED,
                },
            ],
        }
    }

    /// The markers.
    pub fn markers(&self) -> &[TrajectoryMarker] {
        &self.markers
    }
}

impl SceneProvider for TrajectoryScene {
    fn markers_at(&self, t_ns: u64, out: &mut Vec<Marker>) {
        out.clear();
        out.extend(self.markers.iter().map(|m| Marker {
            position_world_m: m.trajectory.position_at(t_ns),
            radius_m: m.radius_m,
            colour: m.colour,
        }));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn circle_has_constant_radius_and_period() {
        let c = Point3::new(1.0, 2.0, 3.0);
        let t = Trajectory::circle(c, 0.5, Vector3::new(1.0, 1.0, 0.0), 2.0, 0.3);
        let p0 = t.position_at(0);
        for k in 0..20 {
            let p = t.position_at(k * 137_000_000);
            assert!(((p - c).norm() - 0.5).abs() < 1e-12);
            assert!((p - c).dot(&Vector3::new(1.0, 1.0, 0.0)).abs() < 1e-12);
        }
        assert!((t.position_at(2_000_000_000) - p0).norm() < 1e-12);
    }

    #[test]
    fn linear_goes_both_ways_from_t0() {
        let t = Trajectory::Linear {
            start_m: Point3::origin(),
            velocity_m_s: Vector3::new(1.0, 0.0, 0.0),
            t0_ns: 1_000_000_000,
        };
        assert!((t.position_at(500_000_000).x + 0.5).abs() < 1e-12);
        assert!((t.position_at(3_000_000_000).x - 2.0).abs() < 1e-12);
    }

    #[test]
    fn invalid_trajectories_are_rejected() {
        let ok = TrajectoryMarker {
            trajectory: Trajectory::Static {
                position_m: Point3::origin(),
            },
            radius_m: 0.01,
            colour: Colour::WHITE,
        };
        assert!(TrajectoryScene::new(vec![ok]).is_ok());
        let bad_r = TrajectoryMarker {
            radius_m: 0.0,
            ..ok
        };
        assert!(matches!(
            TrajectoryScene::new(vec![ok, bad_r]),
            Err(SynthError::InvalidTrajectory {
                index: 1,
                field: "radius_m",
                ..
            })
        ));
        let bad_period = TrajectoryMarker {
            trajectory: Trajectory::circle(Point3::origin(), 1.0, Vector3::z(), 0.0, 0.0),
            ..ok
        };
        assert!(TrajectoryScene::new(vec![bad_period]).is_err());
        let bad_pos = TrajectoryMarker {
            trajectory: Trajectory::Static {
                position_m: Point3::new(f64::NAN, 0.0, 0.0),
            },
            ..ok
        };
        assert!(TrajectoryScene::new(vec![bad_pos]).is_err());
    }
}

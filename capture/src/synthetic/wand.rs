//! A calibration wand waved through the volume: two markers a fixed distance apart whose
//! midpoint sweeps a box on a Lissajous path while the wand turns through every direction
//! (incommensurate frequencies, so the samples cover the volume and the orientations
//! instead of retracing one curve). For synthetic wand calibrations: `ocellus calibrate
//! wand --live` against a rig whose scene is `kind = "wand"`.

use std::f64::consts::TAU;

use nalgebra::{Point3, Vector3};

use super::SynthError;
use super::scene::{Colour, Marker, SceneProvider};

/// Midpoint frequencies per axis, Hz (a ~0.5 m/s wave for a ~0.8 m box).
const CENTRE_HZ: [f64; 3] = [0.131, 0.173, 0.109];
/// Phases of the midpoint per axis, rad.
const CENTRE_PHASE: [f64; 3] = [0.0, 1.1, 2.3];
/// Azimuth turn rate of the wand, Hz.
const AZIMUTH_HZ: f64 = 0.231;
/// Elevation swing rate, Hz, and its amplitude, rad (±60°).
const ELEVATION_HZ: f64 = 0.071;
const ELEVATION_AMPLITUDE: f64 = 1.05;

/// Two markers `length_m` apart, waved through `centre_m ± half_extent_m`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WandScene {
    centre_m: Point3<f64>,
    half_extent_m: Vector3<f64>,
    length_m: f64,
    radius_m: f64,
}

impl WandScene {
    /// A wand of `length_m` between marker centres, markers of `radius_m`, its midpoint
    /// within `centre_m ± half_extent_m` (each half extent ≥ 0).
    pub fn new(
        centre_m: Point3<f64>,
        half_extent_m: Vector3<f64>,
        length_m: f64,
        radius_m: f64,
    ) -> Result<Self, SynthError> {
        let bad = |field: &'static str, value: f64, reason: &'static str| {
            Err(SynthError::InvalidSetting {
                field,
                value,
                reason,
            })
        };
        if let Some(v) = centre_m.iter().find(|v| !v.is_finite()) {
            return bad("wand.centre_m", *v, "must be finite");
        }
        if let Some(v) = half_extent_m
            .iter()
            .find(|v| !(v.is_finite() && **v >= 0.0))
        {
            return bad("wand.half_extent_m", *v, "must be finite and >= 0");
        }
        if !(length_m.is_finite() && length_m > 0.0) {
            return bad("wand.length_m", length_m, "must be a positive distance");
        }
        if !(radius_m.is_finite() && radius_m > 0.0) {
            return bad("wand.radius_m", radius_m, "must be a positive radius");
        }
        if 2.0 * radius_m >= length_m {
            return bad(
                "wand.radius_m",
                radius_m,
                "the two markers would touch: the diameter must be less than the length",
            );
        }
        Ok(WandScene {
            centre_m,
            half_extent_m,
            length_m,
            radius_m,
        })
    }

    /// The wand's two marker centres at `t_ns`.
    pub fn ends_at(&self, t_ns: u64) -> [Point3<f64>; 2] {
        let t = t_ns as f64 * 1e-9;
        let mid = self.centre_m
            + Vector3::from_fn(|i, _| {
                self.half_extent_m[i] * (TAU * CENTRE_HZ[i] * t + CENTRE_PHASE[i]).sin()
            });
        let azimuth = TAU * AZIMUTH_HZ * t;
        let elevation = ELEVATION_AMPLITUDE * (TAU * ELEVATION_HZ * t).sin();
        let dir = Vector3::new(
            elevation.cos() * azimuth.cos(),
            elevation.cos() * azimuth.sin(),
            elevation.sin(),
        );
        let half = dir * (0.5 * self.length_m);
        [mid - half, mid + half]
    }
}

impl SceneProvider for WandScene {
    fn markers_at(&self, t_ns: u64, out: &mut Vec<Marker>) {
        out.clear();
        out.extend(self.ends_at(t_ns).into_iter().map(|p| Marker {
            position_world_m: p,
            radius_m: self.radius_m,
            colour: Colour::WHITE,
        }));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn wand() -> WandScene {
        WandScene::new(
            Point3::new(0.0, 0.0, 1.0),
            Vector3::new(0.4, 0.4, 0.25),
            0.5,
            0.0125,
        )
        .unwrap_or_else(|e| unreachable!("{e}"))
    }

    #[test]
    fn keeps_its_length_and_stays_in_the_box() {
        let w = wand();
        let mut out = Vec::new();
        let mut dir_z = (f64::MAX, f64::MIN);
        for k in 0..20_000u64 {
            let t = k * 10_000_000;
            w.markers_at(t, &mut out);
            assert_eq!(out.len(), 2);
            let d = out[1].position_world_m - out[0].position_world_m;
            assert!((d.norm() - 0.5).abs() < 1e-12);
            let mid = nalgebra::center(&out[0].position_world_m, &out[1].position_world_m);
            assert!((mid.x).abs() <= 0.4 + 1e-12 && (mid.z - 1.0).abs() <= 0.25 + 1e-12);
            dir_z = (dir_z.0.min(d.z / 0.5), dir_z.1.max(d.z / 0.5));
        }
        // Over 200 s the wand points well up and well down.
        assert!(dir_z.0 < -0.8 && dir_z.1 > 0.8, "{dir_z:?}");
    }

    #[test]
    fn rejects_bad_settings_by_name() {
        let c = Point3::new(0.0, 0.0, 1.0);
        let e = Vector3::new(0.4, 0.4, 0.25);
        for (r, field) in [
            (WandScene::new(c, e, 0.0, 0.01), "wand.length_m"),
            (WandScene::new(c, e, 0.5, f64::NAN), "wand.radius_m"),
            (WandScene::new(c, e, 0.02, 0.015), "wand.radius_m"),
            (WandScene::new(c, -e, 0.5, 0.01), "wand.half_extent_m"),
        ] {
            match r {
                Err(SynthError::InvalidSetting { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{other:?}"),
            }
        }
    }
}

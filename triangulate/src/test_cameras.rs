//! Cameras for triangulate's own unit tests.
//!
//! Integration tests, benches and the other crates use `ocellus_testkit::rig`. These unit
//! tests cannot: they are built into a second copy of this crate, whose `CameraModel` is
//! not the one testkit returns (see tests/testkit/src/lib.rs). They share testkit's RNG.

use nalgebra::{Point3, Vector3};

use crate::camera::{CameraModel, Intrinsics, Pose};
use crate::distortion::Distortion;

/// A 640×480 camera at `centre` looking at `target`, world +Z up ([`Pose::look_at`]).
pub(crate) fn look_at(
    name: &str,
    k: Intrinsics,
    lens: Distortion,
    centre: Point3<f64>,
    target: Point3<f64>,
) -> CameraModel {
    let pose = Pose::look_at(centre, target, Vector3::z()).expect("centre not above target");
    CameraModel::new(name, (640, 480), k, lens, pose).expect("valid camera")
}

/// `n` cameras `cam0`, `cam1`, … with intrinsics `k` and lens `lens` on a circle of
/// radius `radius` about world Z, all looking at `target`: camera `i` at angle
/// `i·2π/n + phase` from +X and height `height(i)`.
pub(crate) fn ring(
    n: usize,
    (k, lens): (Intrinsics, Distortion),
    radius: f64,
    phase: f64,
    height: impl Fn(usize) -> f64,
    target: Point3<f64>,
) -> Vec<CameraModel> {
    (0..n)
        .map(|i| {
            let a = i as f64 * std::f64::consts::TAU / n as f64 + phase;
            let centre = Point3::new(radius * a.cos(), radius * a.sin(), height(i));
            look_at(&format!("cam{i}"), k, lens, centre, target)
        })
        .collect()
}

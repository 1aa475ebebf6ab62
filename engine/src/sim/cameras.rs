//! The demo rig: 2–4 synthetic 640×480 cameras on a 2.6 m circle, 2.2 m up, looking at
//! the centre of the volume (0, 0, 1) — the layout of a small lab mocap setup.

use nalgebra::{Point3, Vector3};
use ocellus_triangulate::camera::{CameraError, CameraModel, Intrinsics, Pose};
use ocellus_triangulate::distortion::Distortion;

/// Demo image width, pixels.
pub const WIDTH: u32 = 640;
/// Demo image height, pixels.
pub const HEIGHT: u32 = 480;

/// The cameras, named `cam0`…; each has its own slightly different lens, as real ones do.
pub fn demo_cameras(n: usize) -> Result<Vec<CameraModel>, CameraError> {
    let lenses = [
        [-0.21, 0.05, 0.0008, -0.0005, -0.004],
        [-0.18, 0.04, -0.0004, 0.0006, 0.0],
        [-0.24, 0.07, 0.0002, 0.0003, -0.01],
        [-0.20, 0.045, 0.001, -0.0008, -0.002],
    ];
    (0..n)
        .map(|i| {
            // Two cameras go 90° apart (facing cameras triangulate depth poorly).
            let spacing = if n == 2 {
                std::f64::consts::FRAC_PI_2
            } else {
                std::f64::consts::TAU / n as f64
            };
            let a = i as f64 * spacing + std::f64::consts::FRAC_PI_4;
            CameraModel::new(
                format!("cam{i}"),
                (WIDTH, HEIGHT),
                Intrinsics::new(
                    520.0 + 4.0 * i as f64,
                    521.0 + 3.0 * i as f64,
                    319.5 + i as f64,
                    239.5 - i as f64,
                    0.0,
                )?,
                Distortion::from_opencv(lenses[i % lenses.len()]),
                Pose::look_at(
                    Point3::new(2.6 * a.cos(), 2.6 * a.sin(), 2.2),
                    Point3::new(0.0, 0.0, 1.0),
                    Vector3::z(),
                )?,
            )
        })
        .collect()
}

/// The rig-file side of the cameras `names` (the calibration side is [`demo_cameras`]):
/// synthetic sources rendering the scene with `noise_sigma` grey levels of sensor noise
/// and `distractors` stray reflections each, a 1 ms readout, and small per-camera trigger
/// delays (0, 100, 200, … µs), as a hardware trigger with cable skew gives.
pub fn synthetic_camera_settings(
    names: &[String],
    noise_sigma: f64,
    distractors: u32,
) -> Vec<crate::rig::CameraSettings> {
    use crate::rig::{CameraSettings, SourceSettings, SyntheticSourceSettings};
    names
        .iter()
        .enumerate()
        .map(|(i, name)| {
            let mut render = ocellus_capture::synthetic::RenderSettings {
                seed: i as u64 + 1,
                noise_sigma: noise_sigma as f32,
                ..Default::default()
            };
            render.distractors.count = distractors;
            CameraSettings {
                name: name.clone(),
                offset_us: i as i64 * 100,
                exposure_us: None,
                source: SourceSettings::Synthetic(SyntheticSourceSettings {
                    render,
                    readout_latency_us: 1000,
                }),
                masks: Vec::new(),
            }
        })
        .collect()
}

//! A synthetic wand calibration: a 4-camera rig around a 2 m volume, a wand of known
//! length waved through it, detections with Gaussian pixel noise and occlusions. Used by
//! `triangulate/tests/calibrate_wand.rs` and the root `tests/calibrate_*.rs`.

use nalgebra::{Point2, Point3, Rotation3, Vector3};
use ocellus_triangulate::calibrate::wand::WandSample;
use ocellus_triangulate::camera::{CameraModel, Intrinsics, Pose};
use ocellus_triangulate::distortion::Distortion;

use crate::rng::Rng;

/// The truth of a synthetic wand recording.
pub struct WandScene {
    /// The true cameras (world: z up, volume centred at (0, 0, 1)).
    pub cameras: Vec<CameraModel>,
    /// The wand's marker positions per sample.
    pub markers: Vec<[Point3<f64>; 2]>,
    /// The detections (unlabelled, shuffled order per camera).
    pub samples: Vec<WandSample>,
    /// The wand length, metres.
    pub wand_length: f64,
}

/// 4 cameras, 2.5–3 m from the volume centre, 1280×1024, f ≈ 800 px, mild distortion.
pub fn rig() -> Vec<CameraModel> {
    let centres = [
        Point3::new(2.8, 0.3, 2.2),
        Point3::new(-0.4, 2.7, 2.6),
        Point3::new(-2.6, -0.5, 1.9),
        Point3::new(0.5, -2.9, 2.4),
    ];
    centres
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let f = i as f64;
            CameraModel::new(
                format!("cam{i}"),
                (1280, 1024),
                Intrinsics::new(800.0 + 10.0 * f, 801.0 + 9.0 * f, 639.5 + f, 511.5 - f, 0.0)
                    .unwrap(),
                Distortion::from_opencv([-0.12 + 0.01 * f, 0.03, 0.0005, -0.0003, 0.0]),
                Pose::look_at(*c, Point3::new(0.0, 0.0, 1.0), Vector3::z()).unwrap(),
            )
            .unwrap()
        })
        .collect()
}

/// `n` wand samples in the 2 m cube `[−1, 1]² × [0, 2]`, noise `sigma_px`, each marker
/// occluded per camera with probability `occlusion`.
pub fn scene(n: usize, sigma_px: f64, occlusion: f64, seed: u64) -> WandScene {
    let wand_length = 0.5;
    scene_of(n, sigma_px, occlusion, seed, wand_length, |rng| {
        let centre = point_in_volume(rng);
        let d = rng.unit_vector() * (wand_length / 2.0);
        [centre + d, centre - d]
    })
}

/// Not a wand: two independent random points in the volume per sample (any distance
/// apart), seen like [`scene`]'s markers; `wand_length` is what the user claims (0.5).
pub fn random_pairs_scene(n: usize, sigma_px: f64, seed: u64) -> WandScene {
    scene_of(n, sigma_px, 0.1, seed, 0.5, |rng| {
        [point_in_volume(rng), point_in_volume(rng)]
    })
}

/// A uniform point in `[−0.8, 0.8]² × [0.2, 1.8]`.
fn point_in_volume(rng: &mut Rng) -> Point3<f64> {
    Point3::new(
        rng.range(-0.8, 0.8),
        rng.range(-0.8, 0.8),
        rng.range(0.2, 1.8),
    )
}

/// `n` samples of the two points `markers` draws, projected into [`rig`].
fn scene_of(
    n: usize,
    sigma_px: f64,
    occlusion: f64,
    seed: u64,
    wand_length: f64,
    mut markers_of: impl FnMut(&mut Rng) -> [Point3<f64>; 2],
) -> WandScene {
    let cameras = rig();
    let mut rng = Rng::xorshift64(seed);
    let mut markers = Vec::with_capacity(n);
    let mut samples = Vec::with_capacity(n);
    while markers.len() < n {
        let m = markers_of(&mut rng);
        let mut per_camera = Vec::with_capacity(cameras.len());
        for cam in &cameras {
            let mut dets = Vec::new();
            for p in &m {
                let Ok(px) = cam.project(p) else { continue };
                let noisy =
                    Point2::new(px.x + sigma_px * rng.gauss(), px.y + sigma_px * rng.gauss());
                if cam.in_image(noisy) && rng.uniform() >= occlusion {
                    dets.push(noisy);
                }
            }
            if dets.len() == 2 && rng.uniform() < 0.5 {
                dets.swap(0, 1);
            }
            per_camera.push(dets);
        }
        markers.push(m);
        samples.push(WandSample { per_camera });
    }
    WandScene {
        cameras,
        markers,
        samples,
        wand_length,
    }
}

/// `cameras` re-expressed in camera 0's frame (camera 0 at the origin), as the wand
/// calibration returns them.
pub fn in_camera0_frame(cameras: &[CameraModel]) -> Vec<CameraModel> {
    let r0 = *cameras[0].pose().rotation();
    let t0 = *cameras[0].pose().translation();
    cameras
        .iter()
        .map(|c| {
            let r = *c.pose().rotation() * r0.inverse();
            let t = c.pose().translation() - r * t0;
            c.with_pose(Pose::from_matrix(*r.matrix(), t).unwrap())
        })
        .collect()
}

/// Per camera: (centre error, rotation error in degrees) of `est` against `truth`.
pub fn pose_errors(est: &[CameraModel], truth: &[CameraModel]) -> Vec<(f64, f64)> {
    est.iter()
        .zip(truth)
        .map(|(e, t)| {
            let dc = (e.centre_world() - t.centre_world()).norm();
            let dr: Rotation3<f64> = *e.pose().rotation() * t.pose().rotation().inverse();
            (dc, dr.angle().to_degrees())
        })
        .collect()
}

/// The worst centre error (m) and rotation error (°) of [`pose_errors`] over the cameras,
/// also written to stderr as `{what}: worst centre error … mm, rotation …°`.
pub fn worst_pose_errors(what: &str, est: &[CameraModel], truth: &[CameraModel]) -> (f64, f64) {
    let errors = pose_errors(est, truth);
    let worst_c = errors.iter().map(|e| e.0).fold(0.0, f64::max);
    let worst_r = errors.iter().map(|e| e.1).fold(0.0, f64::max);
    eprintln!(
        "{what}: worst centre error {:.3} mm, rotation {:.4}°",
        worst_c * 1e3,
        worst_r
    );
    (worst_c, worst_r)
}

//! Test cameras: a ring of cameras looking at a target, a pinhole camera at the origin,
//! one camera looking at a point.

use nalgebra::{Point3, Vector3};
use ocellus_triangulate::camera::{CameraModel, Intrinsics, Pose};
use ocellus_triangulate::distortion::Distortion;

/// Intrinsics with focal length `f` px on both axes, no skew, and the principal point at
/// the image centre (`(w − 1)/2, (h − 1)/2`, pixel-centre convention).
pub fn centred_intrinsics((w, h): (u32, u32), f: f64) -> Intrinsics {
    Intrinsics::new(
        f,
        f,
        (f64::from(w) - 1.0) / 2.0,
        (f64::from(h) - 1.0) / 2.0,
        0.0,
    )
    .expect("positive focal length")
}

/// A camera at the world origin looking down +Z: centred principal point, focal `f` px,
/// no lens distortion.
pub fn pinhole(name: &str, size: (u32, u32), f: f64) -> CameraModel {
    CameraModel::new(
        name,
        size,
        centred_intrinsics(size, f),
        Distortion::NONE,
        Pose::identity(),
    )
    .expect("valid pinhole camera")
}

/// A camera at `centre` looking at `target`, world +Z up ([`Pose::look_at`]).
pub fn look_at(
    name: &str,
    size: (u32, u32),
    intrinsics: Intrinsics,
    distortion: Distortion,
    centre: Point3<f64>,
    target: Point3<f64>,
) -> CameraModel {
    let pose = Pose::look_at(centre, target, Vector3::z()).expect("centre not above target");
    CameraModel::new(name, size, intrinsics, distortion, pose).expect("valid camera")
}

/// `n` cameras named `cam0`, `cam1`, … evenly spaced on a horizontal circle about the
/// world Z axis (radius `radius`, height `height`), all looking at `target`. Camera `i`
/// sits at angle `phase + i·2π/n` from +X, except that with [`Ring::pair_at_right_angle`]
/// two cameras go 90° apart instead of facing each other (antiparallel rays triangulate
/// depth poorly).
///
/// Defaults: phase 0, 640×480 px, f = 600 px with a centred principal point, no lens.
#[derive(Debug, Clone)]
pub struct Ring {
    radius: f64,
    height: f64,
    target: Point3<f64>,
    phase: f64,
    size: (u32, u32),
    intrinsics: Intrinsics,
    distortion: Distortion,
    pair_at_right_angle: bool,
}

impl Ring {
    /// A ring of radius `radius` m at height `height` m looking at `target`.
    pub fn new(radius: f64, height: f64, target: Point3<f64>) -> Self {
        let size = (640, 480);
        Self {
            radius,
            height,
            target,
            phase: 0.0,
            size,
            intrinsics: centred_intrinsics(size, 600.0),
            distortion: Distortion::NONE,
            pair_at_right_angle: false,
        }
    }

    /// Camera 0's angle from +X, radians.
    pub fn phase(mut self, phase: f64) -> Self {
        self.phase = phase;
        self
    }

    /// `size` px images with focal length `f` px and a centred principal point.
    pub fn image(mut self, size: (u32, u32), f: f64) -> Self {
        self.size = size;
        self.intrinsics = centred_intrinsics(size, f);
        self
    }

    /// `size` px images, the intrinsics unchanged (for [`Ring::cameras_with`], whose
    /// closure gives each camera's own).
    pub fn size(mut self, size: (u32, u32)) -> Self {
        self.size = size;
        self
    }

    /// `size` px images with intrinsics `k`.
    pub fn intrinsics(mut self, size: (u32, u32), k: Intrinsics) -> Self {
        self.size = size;
        self.intrinsics = k;
        self
    }

    /// Every camera's lens: OpenCV coefficients `[k1, k2, p1, p2, k3]`.
    pub fn lens(mut self, opencv: [f64; 5]) -> Self {
        self.distortion = Distortion::from_opencv(opencv);
        self
    }

    /// A ring of two puts its cameras 90° apart rather than 180°.
    pub fn pair_at_right_angle(mut self) -> Self {
        self.pair_at_right_angle = true;
        self
    }

    /// Camera `i`'s centre in a ring of `n`.
    pub fn centre(&self, i: usize, n: usize) -> Point3<f64> {
        let spacing = if n == 2 && self.pair_at_right_angle {
            std::f64::consts::FRAC_PI_2
        } else {
            std::f64::consts::TAU / n as f64
        };
        let a = i as f64 * spacing + self.phase;
        Point3::new(self.radius * a.cos(), self.radius * a.sin(), self.height)
    }

    /// `n` cameras, all with the ring's image size, intrinsics and lens.
    pub fn cameras(&self, n: usize) -> Vec<CameraModel> {
        self.cameras_with(n, |_| (self.intrinsics, self.distortion))
    }

    /// `n` cameras of the ring's image size; `lens(i)` gives camera `i`'s intrinsics and
    /// distortion.
    pub fn cameras_with(
        &self,
        n: usize,
        mut lens: impl FnMut(usize) -> (Intrinsics, Distortion),
    ) -> Vec<CameraModel> {
        (0..n)
            .map(|i| {
                let (k, d) = lens(i);
                look_at(
                    &format!("cam{i}"),
                    self.size,
                    k,
                    d,
                    self.centre(i, n),
                    self.target,
                )
            })
            .collect()
    }
}

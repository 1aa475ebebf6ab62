//! The synthetic camera's renderer: what a calibrated camera of the rig sees of a scene of
//! spherical markers, with known sub-pixel ground truth.
//!
//! [`SyntheticRenderer::render`] draws one frame into a caller's buffer (no allocation per
//! frame): a precomputed static background (level, gradient, value-noise texture,
//! distractor blobs), the markers of a [`SceneProvider`] at the frame's exposure, Gaussian
//! sensor noise and 8-bit clipping. GRAY8 for IR-style bright markers, RGB24 for coloured
//! (red and white) targets. The capture process and the transport are elsewhere.
//!
//! # Ground truth and the sphere-as-disc approximation
//!
//! A marker of radius `R` whose centre is at `p = (x, y, z)` in the camera frame is drawn as
//! a **uniform disc** centred on the *distorted projection of the sphere centre*,
//! `c = K · distort(x/z, y/z)` (exactly [`CameraModel::project`]), with radius
//! `r_px = √(fx · fy · det J_d) · R / z`, where `J_d` is the Jacobian of the lens
//! distortion at the centre (the disc has the area of the sphere's image to first order).
//! Each pixel records the disc weighted by a tent of one pixel half-width (the sensor's
//! box aperture convolved with one pixel of optical blur; see `coverage.rs`), computed in
//! closed form. The tent reproduces linear functions, so the intensity-weighted centroid
//! of the drawn disc over the image's pixels *is* `c`, exactly, whatever the radius and
//! sub-pixel phase — only 8-bit rounding remains (the centroid test measures RMS
//! ≤ 0.002 px for radii 1.5–8 px without noise; asserted bound 0.01 px). This holds when
//! the disc lies within the span of pixel centres ([`Visibility::Visible`]). A plain box
//! aperture would leave ≈ 0.01 px of phase-dependent error at 1.5 px radius.
//! [`MarkerTruth::centre_px`] reports `c` (with motion blur: the area-weighted mean of the
//! sub-sample discs' centres, which is exactly the centroid of what is drawn).
//!
//! A real sphere's image is not that disc. Under a pinhole the sphere's outline is an
//! ellipse elongated radially whose centroid lies *outward* of `c` by
//! `Δ = f · ρ · R² / (z · (z² − R²))` (ρ: the centre's distance from the axis in the same
//! units as z, i.e. `Δ ≈ ρ_px · (R/z)²`), reported per marker as
//! [`MarkerTruth::sphere_bias_px`]; lens distortion adds a second-order term of order
//! `r_px² · |∇²distort| / f`, not modelled. Example: R = 7 mm at z = 2 m, 300 px off-axis,
//! Δ = 0.004 px; R = 10 mm at z = 1 m, Δ = 0.03 px. So the disc is the *ground truth of the
//! image*, and `sphere_bias_px` is how far that is from what a real sphere would give:
//! compare detections with `centre_px`, not with a triangulation of the sphere centre,
//! when checking sub-0.05 px claims on close, large markers.
//!
//! # What is not drawn
//!
//! A marker whose sphere reaches the camera plane (`z ≤ R`) is [`Visibility::BehindCamera`];
//! one outside the lens model's valid radius ([`CameraModel::valid_radius`], where the
//! distortion polynomial folds back and would paint ghosts into the image) is
//! [`Visibility::OutsideLensModel`]; one whose disc misses the image is
//! [`Visibility::OffImage`]. A disc cut by the border is drawn clipped
//! ([`Visibility::Partial`]); its truth is still the full disc's centre.
//!
//! # Noise, blur, determinism
//!
//! Sensor noise is Gaussian with σ = [`RenderSettings::noise_sigma`] grey levels, added to
//! every byte before clipping to 0–255 (so over-exposed markers, radiance > 255, stay
//! saturated). It is *counter-based*: the sample of byte `i` of the frame stamped `t` is a
//! SplitMix64 hash of (seed, camera name, `t`, `i`) looked up in an inverse-CDF table
//! (tails cut at ±4.3 σ). Frames are therefore independent of each other and of the order
//! they are rendered in, and a frame is a pure function of settings, camera, scene and
//! stamp. Rounding to 8 bits adds 1/12 to the variance: a flat region's sample std is
//! `√(σ² + 1/12)`. Cost: one 64-bit hash per four bytes.
//!
//! Motion blur averages the marker coverage over [`MotionBlurSettings::sub_samples`]
//! instants `t_mid − E/2 + (k + ½)·E/K` ([`SyntheticRenderer::sample_times`]); for linear
//! motion in the image the blob's centroid stays at the mid-exposure position.
//!
//! Overlapping markers are composited far to near (painter's order by depth); each marker
//! occludes what is behind it in proportion to its coverage.
//!
//! [`CameraModel::project`]: ocellus_triangulate::camera::CameraModel::project
//! [`CameraModel::valid_radius`]: ocellus_triangulate::camera::CameraModel::valid_radius

mod background;
mod coverage;
mod noise;
mod renderer;
mod scene;
mod settings;
pub mod target;
mod wand;

pub use background::Distractor;
pub use coverage::{disc_rect_area, pixel_coverage};
pub use renderer::{MarkerTruth, SyntheticRenderer, Visibility};
pub use scene::{
    Colour, FnScene, Marker, SceneProvider, Trajectory, TrajectoryMarker, TrajectoryScene,
};
pub use settings::{
    BackgroundSettings, DistractorSettings, MAX_DISTRACTORS, MAX_NOISE_SIGMA, MAX_RADIANCE,
    MAX_SUB_SAMPLES, MotionBlurSettings, RenderSettings, SyntheticFormat,
};
pub use wand::WandScene;

use crate::image::PixelFormat;

/// Errors of the synthetic camera.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SynthError {
    /// A render setting is out of range.
    #[error("synthetic camera setting {field} = {value} is invalid: {reason}")]
    InvalidSetting {
        /// Which setting (dotted path as in the rig file).
        field: &'static str,
        /// Its value.
        value: f64,
        /// What is wrong with it.
        reason: &'static str,
    },
    /// The camera's image is larger than the renderer supports.
    #[error("camera '{camera}': image {width}x{height} exceeds the synthetic renderer's 8192x8192")]
    ImageTooLarge {
        /// Camera name.
        camera: String,
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// The output buffer's size differs from the camera's image size.
    #[error(
        "camera '{camera}': output buffer is {buffer_width}x{buffer_height}, the camera's image is {camera_width}x{camera_height}"
    )]
    BufferSize {
        /// Camera name.
        camera: String,
        /// Buffer width.
        buffer_width: u32,
        /// Buffer height.
        buffer_height: u32,
        /// Camera width.
        camera_width: u32,
        /// Camera height.
        camera_height: u32,
    },
    /// A raw output slice has the wrong length.
    #[error("camera '{camera}': output slice has {len} bytes, a frame needs {needed}")]
    BufferLength {
        /// Camera name.
        camera: String,
        /// Slice length.
        len: usize,
        /// Frame size in bytes.
        needed: usize,
    },
    /// The output buffer's pixel format is not the one the renderer was set up for.
    #[error("camera '{camera}': output buffer is {buffer:?}, the renderer draws {expected:?}")]
    FormatMismatch {
        /// Camera name.
        camera: String,
        /// The buffer's format.
        buffer: PixelFormat,
        /// The renderer's format.
        expected: PixelFormat,
    },
    /// A marker from the scene has a non-finite position or an invalid radius or colour.
    #[error("scene marker {index}: {field} = {value} is invalid")]
    InvalidMarker {
        /// Index of the marker in the scene's list.
        index: usize,
        /// Which field.
        field: &'static str,
        /// The offending value.
        value: f64,
    },
    /// The scene returned a different number of markers at two instants of one exposure.
    #[error(
        "scene returned {got} markers at t = {t_ns} ns, {expected} earlier in the same exposure"
    )]
    MarkerCountChanged {
        /// Count at the first sub-sample.
        expected: usize,
        /// Count at `t_ns`.
        got: usize,
        /// The sub-sample's time.
        t_ns: u64,
    },
    /// An image buffer could not be made.
    #[error("camera '{camera}': {source}")]
    Image {
        /// Camera name.
        camera: String,
        /// Why.
        source: crate::image::ImageError,
    },
    /// A trajectory parameter is invalid.
    #[error("trajectory marker {index}: {field} = {value} is invalid")]
    InvalidTrajectory {
        /// Index of the marker.
        index: usize,
        /// Which parameter.
        field: &'static str,
        /// Its value.
        value: f64,
    },
}

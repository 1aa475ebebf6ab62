//! [`SyntheticRenderer`]: one camera's frames from a scene (see the module docs of
//! [`crate::synthetic`] for the ground-truth model).

use nalgebra::{Point2, Vector2};
use ocellus_triangulate::camera::CameraModel;

use super::SynthError;
use super::background::{Distractor, render_background};
use super::coverage::pixel_coverage;
use super::noise::{GaussianNoise, fnv1a64, mix64};
use super::scene::{Marker, SceneProvider};
use super::settings::RenderSettings;
use crate::image::{ImageBuf, PixelFormat};

/// Largest image side the renderer accepts (its working buffers scale with the area).
const MAX_SIDE_PX: u32 = 8192;

/// Whether and how a marker appears in a frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Visibility {
    /// Drawn, whole disc within the span of pixel centres (`0 ..= width − 1`, same for
    /// rows) at every sub-sample: the drawn centroid is exactly `centre_px`.
    Visible,
    /// Drawn, but reaching over the border (or off-image for part of the exposure): the
    /// image holds only part of it, so its centroid there is not `centre_px`.
    Partial,
    /// In front of the camera but the disc misses the image.
    OffImage,
    /// Outside the lens model's valid radius: not drawn (see the module docs).
    OutsideLensModel,
    /// The sphere reaches the camera plane or lies behind it: not drawn.
    BehindCamera,
}

impl Visibility {
    /// Whether any pixel of the marker was drawn.
    pub fn is_drawn(self) -> bool {
        matches!(self, Visibility::Visible | Visibility::Partial)
    }
}

/// Ground truth for one scene marker in one frame (same index as the scene's list).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MarkerTruth {
    /// Whether it was drawn.
    pub visibility: Visibility,
    /// Centroid of the drawn disc(s) in raw (distorted) pixels: the distorted projection
    /// of the sphere centre; with motion blur, the area-weighted mean over the
    /// sub-samples. For a clipped marker, still the full disc's centre. `None` when the
    /// marker did not project (behind the camera or outside the lens model).
    pub centre_px: Option<Point2<f64>>,
    /// Disc radius, pixels (root mean square over sub-samples; 0 if not projected).
    pub radius_px: f64,
    /// Mean camera-frame depth `z` of the centre, metres (NaN if not projected).
    pub depth_m: f64,
    /// Estimated offset of a real sphere's image centroid from `centre_px` under a
    /// pinhole, pixels, radially outward (see the module docs).
    pub sphere_bias_px: f64,
}

/// Inclusive pixel rectangle.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct PixelBox {
    x0: usize,
    x1: usize,
    y0: usize,
    y1: usize,
}

impl PixelBox {
    fn union(self, o: PixelBox) -> PixelBox {
        PixelBox {
            x0: self.x0.min(o.x0),
            x1: self.x1.max(o.x1),
            y0: self.y0.min(o.y0),
            y1: self.y1.max(o.y1),
        }
    }
}

/// One marker at one sub-sample instant, projected.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Sample {
    BehindCamera,
    OutsideLensModel,
    Projected {
        u: f64,
        v: f64,
        r_px: f64,
        depth_m: f64,
        bias_px: f64,
        /// Pixels it touches, clipped to the image; `None` when off-image.
        pixels: Option<PixelBox>,
        /// The whole disc is inside the image area.
        inside: bool,
    },
}

/// A marker to composite: its pixels over the exposure, depth and colour.
#[derive(Debug, Clone, Copy)]
struct Layer {
    marker: usize,
    pixels: PixelBox,
    depth_m: f64,
    colour: [f32; 3],
}

/// Renders one calibrated camera's view of a scene into caller-provided frames.
///
/// Set up once per camera ([`SyntheticRenderer::new`] validates the settings and
/// precomputes the background and the noise table); then every
/// [`render`](SyntheticRenderer::render) writes a whole frame without allocating (once the
/// marker buffers have reached the scene's marker count, reserved up front for
/// [`RenderSettings::max_markers`]). A frame is a pure function of the settings, the
/// camera name, the scene and the mid-exposure stamp: rendering the same stamp twice gives
/// identical bytes.
#[derive(Debug, Clone)]
pub struct SyntheticRenderer {
    camera: CameraModel,
    settings: RenderSettings,
    format: PixelFormat,
    channels: usize,
    width: usize,
    height: usize,
    background: Vec<u8>,
    distractors: Vec<Distractor>,
    noise: GaussianNoise,
    /// Noise-free radiance, valid inside the current frame's layer boxes only.
    radiance: Vec<f32>,
    /// Coverage of the current layer, zero outside its box while it is drawn.
    coverage: Vec<f32>,
    /// Markers of all sub-samples, sample-major (`samples[k · m + j]`).
    samples: Vec<Marker>,
    scratch: Vec<Marker>,
    /// Projections, marker-major (`projected[j · k_count + k]`).
    projected: Vec<Sample>,
    layers: Vec<Layer>,
}

impl SyntheticRenderer {
    /// Validates `settings` and prepares the renderer for `camera` (renders the
    /// background, builds the noise table, allocates the working buffers).
    pub fn new(camera: CameraModel, settings: RenderSettings) -> Result<Self, SynthError> {
        settings.validate()?;
        let (w, h) = camera.size();
        if w > MAX_SIDE_PX || h > MAX_SIDE_PX {
            return Err(SynthError::ImageTooLarge {
                camera: camera.name().to_owned(),
                width: w,
                height: h,
            });
        }
        let format = PixelFormat::from(settings.format);
        let channels = format.bytes_per_pixel();
        let base_seed = mix64(settings.seed ^ fnv1a64(camera.name()));
        let (background, distractors) = render_background(
            w,
            h,
            channels,
            &settings.background,
            &settings.distractors,
            mix64(base_seed ^ 1),
        );
        let noise = GaussianNoise::new(f64::from(settings.noise_sigma), mix64(base_seed ^ 2));
        let k = settings.motion_blur.sub_samples as usize;
        let m = settings.max_markers;
        let (wu, hu) = (w as usize, h as usize);
        Ok(SyntheticRenderer {
            settings,
            format,
            channels,
            width: wu,
            height: hu,
            radiance: vec![0.0; background.len()],
            coverage: vec![0.0; wu * hu],
            background,
            distractors,
            noise,
            samples: Vec::with_capacity(k * m),
            scratch: Vec::with_capacity(m),
            projected: Vec::with_capacity(k * m),
            layers: Vec::with_capacity(m),
            camera,
        })
    }

    /// The camera.
    pub fn camera(&self) -> &CameraModel {
        &self.camera
    }
    /// The (validated) settings.
    pub fn settings(&self) -> &RenderSettings {
        &self.settings
    }
    /// The output pixel format.
    pub fn format(&self) -> PixelFormat {
        self.format
    }
    /// The distractor blobs baked into the background.
    pub fn distractors(&self) -> &[Distractor] {
        &self.distractors
    }
    /// The static background, tightly packed, before markers and noise.
    pub fn background(&self) -> &[u8] {
        &self.background
    }
    /// Bytes of one frame.
    pub fn frame_len(&self) -> usize {
        self.background.len()
    }

    /// An output buffer of the right size and format (allocates: call it once).
    pub fn new_frame(&self) -> Result<ImageBuf, SynthError> {
        ImageBuf::from_vec(
            self.background.clone(),
            self.width as u32,
            self.height as u32,
            self.format,
        )
        .map_err(|source| SynthError::Image {
            camera: self.camera.name().to_owned(),
            source,
        })
    }

    /// The `sub_samples` instants of the exposure centred on `t_mid_ns`, in order.
    /// Instant `k` is `t_mid − E/2 + (k + ½) · E/K` (clamped at 0), so they are symmetric
    /// about mid-exposure.
    pub fn sample_times(&self, t_mid_ns: u64) -> impl Iterator<Item = u64> + use<> {
        let k_count = self.settings.motion_blur.sub_samples.max(1);
        let e = self.settings.motion_blur.exposure_ns;
        (0..k_count).map(move |k| sample_time(t_mid_ns, k, k_count, e))
    }

    /// Renders the frame whose mid-exposure stamp is `t_mid_ns` into `out` and fills
    /// `truth` (one entry per scene marker, in the scene's order). The scene is sampled
    /// [`MotionBlurSettings::sub_samples`](super::MotionBlurSettings) times over the
    /// exposure.
    pub fn render<S: SceneProvider + ?Sized>(
        &mut self,
        scene: &S,
        t_mid_ns: u64,
        out: &mut ImageBuf,
        truth: &mut Vec<MarkerTruth>,
    ) -> Result<(), SynthError> {
        self.check_buf(out)?;
        self.sample_scene(scene, t_mid_ns)?;
        let k = self.settings.motion_blur.sub_samples as usize;
        self.render_core(t_mid_ns, k, out.data_mut(), truth)
    }

    /// As [`render`](Self::render), into a raw tightly packed slice of exactly
    /// [`frame_len`](Self::frame_len) bytes (e.g. a loaned shared-memory sample).
    pub fn render_into<S: SceneProvider + ?Sized>(
        &mut self,
        scene: &S,
        t_mid_ns: u64,
        out: &mut [u8],
        truth: &mut Vec<MarkerTruth>,
    ) -> Result<(), SynthError> {
        self.check_len(out)?;
        self.sample_scene(scene, t_mid_ns)?;
        let k = self.settings.motion_blur.sub_samples as usize;
        self.render_core(t_mid_ns, k, out, truth)
    }

    /// Renders static `markers` (no motion) at stamp `t_mid_ns` (which keys the noise).
    pub fn render_markers(
        &mut self,
        markers: &[Marker],
        t_mid_ns: u64,
        out: &mut ImageBuf,
        truth: &mut Vec<MarkerTruth>,
    ) -> Result<(), SynthError> {
        self.check_buf(out)?;
        self.samples.clear();
        self.samples.extend_from_slice(markers);
        self.render_core(t_mid_ns, 1, out.data_mut(), truth)
    }

    fn check_buf(&self, out: &ImageBuf) -> Result<(), SynthError> {
        if out.width() as usize != self.width || out.height() as usize != self.height {
            let (camera_width, camera_height) = self.camera.size();
            return Err(SynthError::BufferSize {
                camera: self.camera.name().to_owned(),
                buffer_width: out.width(),
                buffer_height: out.height(),
                camera_width,
                camera_height,
            });
        }
        if out.format() != self.format {
            return Err(SynthError::FormatMismatch {
                camera: self.camera.name().to_owned(),
                buffer: out.format(),
                expected: self.format,
            });
        }
        self.check_len(out.data())
    }

    fn check_len(&self, out: &[u8]) -> Result<(), SynthError> {
        if out.len() != self.frame_len() {
            return Err(SynthError::BufferLength {
                camera: self.camera.name().to_owned(),
                len: out.len(),
                needed: self.frame_len(),
            });
        }
        Ok(())
    }

    /// Fills `samples` with the scene at every sub-sample instant.
    fn sample_scene<S: SceneProvider + ?Sized>(
        &mut self,
        scene: &S,
        t_mid_ns: u64,
    ) -> Result<(), SynthError> {
        self.samples.clear();
        let mut expected = None;
        let k_count = self.settings.motion_blur.sub_samples.max(1);
        let e = self.settings.motion_blur.exposure_ns;
        for k in 0..k_count {
            let t_ns = sample_time(t_mid_ns, k, k_count, e);
            scene.markers_at(t_ns, &mut self.scratch);
            let got = self.scratch.len();
            match expected {
                None => expected = Some(got),
                Some(expected) if expected != got => {
                    return Err(SynthError::MarkerCountChanged {
                        expected,
                        got,
                        t_ns,
                    });
                }
                Some(_) => {}
            }
            self.samples.extend_from_slice(&self.scratch);
        }
        Ok(())
    }

    /// Projects one marker at one instant.
    fn project(&self, mk: &Marker) -> Sample {
        let pc = self.camera.pose().to_camera(&mk.position_world_m);
        let radius = mk.radius_m;
        if pc.z.is_nan() || pc.z <= radius {
            return Sample::BehindCamera;
        }
        let n = Vector2::new(pc.x / pc.z, pc.y / pc.z);
        let n_norm = n.norm();
        if n_norm.is_nan() || n_norm > self.camera.valid_radius() {
            return Sample::OutsideLensModel;
        }
        let dist = self.camera.distortion();
        let det_j = dist.jacobian(n).determinant();
        if det_j.is_nan() || det_j <= 0.0 {
            return Sample::OutsideLensModel;
        }
        let k = self.camera.intrinsics();
        let c = k.to_pixel(dist.distort(n));
        let f2 = k.fx() * k.fy();
        let r_px = (f2 * det_j).sqrt() * radius / pc.z;
        let rho = (pc.x * pc.x + pc.y * pc.y).sqrt();
        let bias_px = f2.sqrt() * rho * radius * radius / (pc.z * (pc.z * pc.z - radius * radius));
        let (w, h) = (self.width as f64, self.height as f64);
        let (u, v) = (c.x, c.y);
        // The pixel response reaches one pixel out (see `coverage`); the drawn centroid is
        // exact when the disc lies within the span of pixel centres.
        let inside =
            u - r_px >= 0.0 && v - r_px >= 0.0 && u + r_px <= w - 1.0 && v + r_px <= h - 1.0;
        let (x0, x1) = ((u - r_px - 1.0).floor(), (u + r_px + 1.0).ceil());
        let (y0, y1) = ((v - r_px - 1.0).floor(), (v + r_px + 1.0).ceil());
        let pixels = if x1 < 0.0 || y1 < 0.0 || x0 > w - 1.0 || y0 > h - 1.0 {
            None
        } else {
            Some(PixelBox {
                x0: x0.max(0.0) as usize,
                x1: (x1 as usize).min(self.width - 1),
                y0: y0.max(0.0) as usize,
                y1: (y1 as usize).min(self.height - 1),
            })
        };
        Sample::Projected {
            u,
            v,
            r_px,
            depth_m: pc.z,
            bias_px,
            pixels,
            inside,
        }
    }

    /// The frame from `samples` (`k_count` sub-samples): background + noise everywhere,
    /// then the markers' boxes redrawn from radiance.
    fn render_core(
        &mut self,
        t_mid_ns: u64,
        k_count: usize,
        out: &mut [u8],
        truth: &mut Vec<MarkerTruth>,
    ) -> Result<(), SynthError> {
        let m = self.samples.len() / k_count;
        validate_markers(&self.samples, m)?;
        let key = self.noise.frame_key(t_mid_ns);
        self.noise.apply(key, &self.background, out);

        // Project every marker at every sub-sample; aggregate truth and layers.
        truth.clear();
        self.projected.clear();
        self.layers.clear();
        for j in 0..m {
            for k in 0..k_count {
                let s = self.project(&self.samples[k * m + j]);
                self.projected.push(s);
            }
            let mid = self.samples[(k_count / 2) * m + j];
            let (t, layer) = aggregate(&self.projected[j * k_count..(j + 1) * k_count]);
            truth.push(t);
            if let Some(pixels) = layer {
                let colour = match self.format {
                    PixelFormat::Gray8 => [mid.colour.luma(); 3],
                    _ => mid.colour.channels(),
                };
                self.layers.push(Layer {
                    marker: j,
                    pixels,
                    depth_m: t.depth_m,
                    colour,
                });
            }
        }
        if self.layers.is_empty() {
            return Ok(());
        }

        let (w, ch) = (self.width, self.channels);
        // Noise-free radiance starts as the background over every layer's box.
        for layer in &self.layers {
            let b = layer.pixels;
            for y in b.y0..=b.y1 {
                let row = (y * w + b.x0) * ch..(y * w + b.x1 + 1) * ch;
                for (r, &bg) in self.radiance[row.clone()]
                    .iter_mut()
                    .zip(&self.background[row])
                {
                    *r = f32::from(bg);
                }
            }
        }

        // Far to near, so nearer markers occlude farther ones.
        self.layers
            .sort_unstable_by(|a, b| b.depth_m.total_cmp(&a.depth_m));
        let weight = 1.0 / k_count as f64;
        for li in 0..self.layers.len() {
            let layer = self.layers[li];
            let b = layer.pixels;
            for y in b.y0..=b.y1 {
                self.coverage[y * w + b.x0..=y * w + b.x1].fill(0.0);
            }
            for k in 0..k_count {
                if let Sample::Projected {
                    u,
                    v,
                    r_px,
                    pixels: Some(sb),
                    ..
                } = self.projected[layer.marker * k_count + k]
                {
                    for y in sb.y0..=sb.y1 {
                        for x in sb.x0..=sb.x1 {
                            let c = pixel_coverage(u, v, r_px, x as f64, y as f64);
                            if c > 0.0 {
                                self.coverage[y * w + x] += (weight * c) as f32;
                            }
                        }
                    }
                }
            }
            for y in b.y0..=b.y1 {
                for x in b.x0..=b.x1 {
                    let c = self.coverage[y * w + x].min(1.0);
                    if c > 0.0 {
                        let px = &mut self.radiance[(y * w + x) * ch..(y * w + x + 1) * ch];
                        for (r, &col) in px.iter_mut().zip(&layer.colour) {
                            *r += c * (col - *r);
                        }
                    }
                }
            }
        }

        // Boxes back to 8 bits with the same noise the background pass used. Overlapping
        // boxes are rewritten with the same values.
        for layer in &self.layers {
            let b = layer.pixels;
            for y in b.y0..=b.y1 {
                let start = (y * w + b.x0) * ch;
                let end = (y * w + b.x1 + 1) * ch;
                for (i, (o, &r)) in out[start..end]
                    .iter_mut()
                    .zip(&self.radiance[start..end])
                    .enumerate()
                {
                    let v = r.round() as i32 + self.noise.at(key, start + i);
                    *o = v.clamp(0, 255) as u8;
                }
            }
        }
        Ok(())
    }
}

/// Sub-sample `k` of `k_count` over an exposure of `exposure_ns` centred on `t_mid_ns`.
fn sample_time(t_mid_ns: u64, k: u32, k_count: u32, exposure_ns: u64) -> u64 {
    if k_count <= 1 {
        return t_mid_ns;
    }
    let e = exposure_ns as f64;
    let offset = -0.5 * e + (f64::from(k) + 0.5) * e / f64::from(k_count);
    (i128::from(t_mid_ns) + offset.round() as i128).max(0) as u64
}

/// Checks the scene's markers (sample-major, `m` per sample).
fn validate_markers(samples: &[Marker], m: usize) -> Result<(), SynthError> {
    for (i, mk) in samples.iter().enumerate() {
        let index = if m == 0 { 0 } else { i % m };
        if let Some(&value) = mk.position_world_m.coords.iter().find(|c| !c.is_finite()) {
            return Err(SynthError::InvalidMarker {
                index,
                field: "position_world_m",
                value,
            });
        }
        if !(mk.radius_m.is_finite() && mk.radius_m > 0.0) {
            return Err(SynthError::InvalidMarker {
                index,
                field: "radius_m",
                value: mk.radius_m,
            });
        }
        if !mk.colour.is_valid() {
            return Err(SynthError::InvalidMarker {
                index,
                field: "colour",
                value: f64::from(mk.colour.luma()),
            });
        }
    }
    Ok(())
}

/// Truth and drawn box of one marker from its sub-sample projections.
fn aggregate(samples: &[Sample]) -> (MarkerTruth, Option<PixelBox>) {
    let mut area = 0.0;
    let mut sum_u = 0.0;
    let mut sum_v = 0.0;
    let mut sum_depth = 0.0;
    let mut sum_bias = 0.0;
    let mut projected = 0usize;
    let mut any_outside_model = false;
    let mut all_inside = true;
    let mut pixels: Option<PixelBox> = None;
    for s in samples {
        match *s {
            Sample::BehindCamera => all_inside = false,
            Sample::OutsideLensModel => {
                any_outside_model = true;
                all_inside = false;
            }
            Sample::Projected {
                u,
                v,
                r_px,
                depth_m,
                bias_px,
                pixels: p,
                inside,
            } => {
                let a = r_px * r_px;
                area += a;
                sum_u += a * u;
                sum_v += a * v;
                sum_depth += depth_m;
                sum_bias += bias_px;
                projected += 1;
                all_inside &= inside;
                if let Some(p) = p {
                    pixels = Some(pixels.map_or(p, |q| q.union(p)));
                }
            }
        }
    }
    let visibility = match (pixels.is_some(), all_inside, projected > 0) {
        (true, true, _) => Visibility::Visible,
        (true, false, _) => Visibility::Partial,
        (false, _, true) => Visibility::OffImage,
        (false, _, false) if any_outside_model => Visibility::OutsideLensModel,
        _ => Visibility::BehindCamera,
    };
    let n = projected.max(1) as f64;
    let truth = MarkerTruth {
        visibility,
        centre_px: (projected > 0 && area > 0.0).then(|| Point2::new(sum_u / area, sum_v / area)),
        radius_px: (area / n).sqrt(),
        depth_m: if projected > 0 {
            sum_depth / n
        } else {
            f64::NAN
        },
        sphere_bias_px: sum_bias / n,
    };
    (truth, pixels)
}

#[cfg(test)]
mod tests;

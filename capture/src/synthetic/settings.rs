//! Render settings of a synthetic camera: typed, serde-readable from the rig file
//! (`deny_unknown_fields`, every field optional with the documented default), validated
//! once by [`RenderSettings::validate`] (the renderer's constructor calls it).

use serde::{Deserialize, Serialize};

use super::SynthError;
use super::scene::Colour;
use crate::image::PixelFormat;

/// Largest accepted noise σ, grey levels: beyond it an 8-bit frame is mostly clipped noise.
pub const MAX_NOISE_SIGMA: f32 = 64.0;
/// Largest accepted number of motion-blur sub-samples: 256 steps make a 1/256 px-scale
/// staircase for any blur under 256 px; more only costs time.
pub const MAX_SUB_SAMPLES: u32 = 256;
/// Largest accepted number of distractor blobs ("a few"; this bounds set-up time).
pub const MAX_DISTRACTORS: u32 = 1024;
/// Largest accepted radiance in a setting, grey levels (16× over-exposure).
pub const MAX_RADIANCE: f32 = 4096.0;

/// The output format of a synthetic camera.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SyntheticFormat {
    /// Monochrome (IR-style bright markers on a dark background); channel = Rec. 601 luma.
    #[default]
    Gray8,
    /// R, G, B (coloured targets).
    Rgb24,
}

impl From<SyntheticFormat> for PixelFormat {
    fn from(f: SyntheticFormat) -> PixelFormat {
        match f {
            SyntheticFormat::Gray8 => PixelFormat::Gray8,
            SyntheticFormat::Rgb24 => PixelFormat::Rgb24,
        }
    }
}

/// The static background: a level, a linear gradient and smooth value-noise texture.
/// Pixel value = level + gradient · (position − centre) / size + texture.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BackgroundSettings {
    /// Mean radiance. Default grey 30: an IR-filtered short-exposure mocap camera sees a
    /// dark scene, and 30 leaves room for the noise below it without clipping at 0.
    pub colour: Colour,
    /// Change across the full width (right minus left), grey levels. Default 12: a mild
    /// illumination fall-off, so thresholds cannot rely on a flat background.
    pub gradient_x: f32,
    /// Change across the full height (bottom minus top), grey levels. Default −8.
    pub gradient_y: f32,
    /// Peak deviation of the value-noise texture, grey levels. Default 8: clearly
    /// visible structure, well below a marker's contrast.
    pub texture_amplitude: f32,
    /// Lattice spacing of the texture's coarse octave, pixels (a finer octave at half the
    /// spacing and half the amplitude is added). Default 24 px: larger than a marker, so
    /// texture does not look like markers.
    pub texture_cell_px: f32,
}

impl Default for BackgroundSettings {
    fn default() -> Self {
        BackgroundSettings {
            colour: Colour::grey(30.0),
            gradient_x: 12.0,
            gradient_y: -8.0,
            texture_amplitude: 8.0,
            texture_cell_px: 24.0,
        }
    }
}

/// Distractor blobs: static elliptical Gaussian spots (specular reflections of fixed lab
/// objects), baked into the background at deterministic positions from the seed.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DistractorSettings {
    /// How many. Default 3 ("a few distractor blobs", issue 3).
    pub count: u32,
    /// Smallest σ of a blob's major axis, pixels. Default 1.0 px: marker-sized.
    pub sigma_px_min: f32,
    /// Largest σ of a blob's major axis, pixels. Default 3.0 px.
    pub sigma_px_max: f32,
    /// Largest major/minor axis ratio (≥ 1; drawn uniformly in `[1, max_aspect]`).
    /// Default 3: some blobs are round like markers, some elongated for shape filters.
    pub max_aspect: f32,
    /// Peak brightness above the background, grey levels (added to all channels: a white
    /// glint). Default 150: above a typical bright-blob threshold, so detection must
    /// reject them by shape or tracking, not by brightness alone.
    pub peak: f32,
}

impl Default for DistractorSettings {
    fn default() -> Self {
        DistractorSettings {
            count: 3,
            sigma_px_min: 1.0,
            sigma_px_max: 3.0,
            max_aspect: 3.0,
            peak: 150.0,
        }
    }
}

/// Motion blur: the frame integrates the scene over its exposure, sampled at
/// `sub_samples` evenly spaced instants centred on the mid-exposure stamp.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotionBlurSettings {
    /// Exposure time, ns. Default 1 ms: a typical strobed-IR mocap exposure.
    pub exposure_ns: u64,
    /// Sub-samples over the exposure; 1 turns blur off (the scene is sampled once, at
    /// mid-exposure). Default 1: a marker at 1 m/s, 2 m away, f = 600 px moves 0.3 px in
    /// 1 ms, below what blur would show; raise it for fast motion (cost ∝ sub-samples ×
    /// marker area, the background is unaffected).
    pub sub_samples: u32,
}

impl Default for MotionBlurSettings {
    fn default() -> Self {
        MotionBlurSettings {
            exposure_ns: 1_000_000,
            sub_samples: 1,
        }
    }
}

/// Everything about how a synthetic camera renders, apart from its calibration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RenderSettings {
    /// Output format. Default GRAY8 (the IR bright-marker case).
    pub format: SyntheticFormat,
    /// Seed of texture, distractors and noise; mixed with the camera name, so cameras of
    /// one rig differ even with the same seed. Default 0.
    pub seed: u64,
    /// Background.
    pub background: BackgroundSettings,
    /// Gaussian sensor noise σ, grey levels (0 = none). Default 2.0: issue 3 reports the
    /// centroid accuracy at σ = 2; typical read + shot noise of an 8-bit machine-vision
    /// sensor at moderate gain.
    pub noise_sigma: f32,
    /// Motion blur.
    pub motion_blur: MotionBlurSettings,
    /// Distractor blobs.
    pub distractors: DistractorSettings,
    /// Marker capacity reserved up front so that frames do not allocate; more markers
    /// still work (the buffers grow once). Default 64: a few rigid bodies plus free
    /// markers.
    pub max_markers: usize,
}

impl Default for RenderSettings {
    fn default() -> Self {
        RenderSettings {
            format: SyntheticFormat::Gray8,
            seed: 0,
            background: BackgroundSettings::default(),
            noise_sigma: 2.0,
            motion_blur: MotionBlurSettings::default(),
            distractors: DistractorSettings::default(),
            max_markers: 64,
        }
    }
}

fn check(
    field: &'static str,
    value: f32,
    ok: bool,
    reason: &'static str,
) -> Result<(), SynthError> {
    if ok && value.is_finite() {
        Ok(())
    } else {
        Err(SynthError::InvalidSetting {
            field,
            value: f64::from(value),
            reason,
        })
    }
}

fn check_colour(field: &'static str, c: &Colour) -> Result<(), SynthError> {
    for v in c.channels() {
        check(
            field,
            v,
            (0.0..=MAX_RADIANCE).contains(&v),
            "radiance must be in 0..=4096 grey levels",
        )?;
    }
    Ok(())
}

impl RenderSettings {
    /// Checks every field; the error names the field and its value.
    pub fn validate(&self) -> Result<(), SynthError> {
        let b = &self.background;
        check_colour("background.colour", &b.colour)?;
        for (field, v) in [
            ("background.gradient_x", b.gradient_x),
            ("background.gradient_y", b.gradient_y),
        ] {
            check(
                field,
                v,
                v.abs() <= MAX_RADIANCE,
                "must be finite, |g| ≤ 4096",
            )?;
        }
        check(
            "background.texture_amplitude",
            b.texture_amplitude,
            (0.0..=MAX_RADIANCE).contains(&b.texture_amplitude),
            "must be in 0..=4096 grey levels",
        )?;
        check(
            "background.texture_cell_px",
            b.texture_cell_px,
            b.texture_cell_px >= 2.0,
            "must be at least 2 px",
        )?;
        check(
            "noise_sigma",
            self.noise_sigma,
            (0.0..=MAX_NOISE_SIGMA).contains(&self.noise_sigma),
            "must be in 0..=64 grey levels",
        )?;
        let m = &self.motion_blur;
        if m.sub_samples == 0 || m.sub_samples > MAX_SUB_SAMPLES {
            return Err(SynthError::InvalidSetting {
                field: "motion_blur.sub_samples",
                value: f64::from(m.sub_samples),
                reason: "must be in 1..=256",
            });
        }
        if m.sub_samples > 1 && m.exposure_ns == 0 {
            return Err(SynthError::InvalidSetting {
                field: "motion_blur.exposure_ns",
                value: 0.0,
                reason: "must be positive when motion_blur.sub_samples > 1",
            });
        }
        let d = &self.distractors;
        if d.count > MAX_DISTRACTORS {
            return Err(SynthError::InvalidSetting {
                field: "distractors.count",
                value: f64::from(d.count),
                reason: "must be at most 1024",
            });
        }
        check(
            "distractors.sigma_px_min",
            d.sigma_px_min,
            d.sigma_px_min >= 0.3,
            "must be at least 0.3 px",
        )?;
        check(
            "distractors.sigma_px_max",
            d.sigma_px_max,
            d.sigma_px_max >= d.sigma_px_min && d.sigma_px_max <= 256.0,
            "must be in sigma_px_min..=256 px",
        )?;
        check(
            "distractors.max_aspect",
            d.max_aspect,
            (1.0..=100.0).contains(&d.max_aspect),
            "must be in 1..=100",
        )?;
        check(
            "distractors.peak",
            d.peak,
            (0.0..=MAX_RADIANCE).contains(&d.peak),
            "must be in 0..=4096 grey levels",
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_bad_values_name_the_field() {
        RenderSettings::default().validate().unwrap();
        let s = RenderSettings {
            noise_sigma: f32::NAN,
            ..RenderSettings::default()
        };
        assert!(matches!(
            s.validate(),
            Err(SynthError::InvalidSetting {
                field: "noise_sigma",
                ..
            })
        ));
        let mut s = RenderSettings::default();
        s.motion_blur.sub_samples = 0;
        assert!(matches!(
            s.validate(),
            Err(SynthError::InvalidSetting {
                field: "motion_blur.sub_samples",
                ..
            })
        ));
        let mut s = RenderSettings::default();
        s.distractors.sigma_px_max = 0.5;
        assert!(s.validate().is_err());
        let mut s = RenderSettings::default();
        s.background.colour.g = -1.0;
        assert!(matches!(
            s.validate(),
            Err(SynthError::InvalidSetting {
                field: "background.colour",
                ..
            })
        ));
    }

    #[test]
    fn reads_from_toml_with_defaults_and_rejects_unknown_fields() {
        let s: RenderSettings = toml::from_str(
            "format = \"rgb24\"\nnoise_sigma = 1.5\n[motion_blur]\nsub_samples = 8\n",
        )
        .unwrap();
        assert_eq!(s.format, SyntheticFormat::Rgb24);
        assert_eq!(s.noise_sigma, 1.5);
        assert_eq!(s.motion_blur.sub_samples, 8);
        assert_eq!(s.motion_blur.exposure_ns, 1_000_000);
        assert_eq!(s.background, BackgroundSettings::default());
        assert!(toml::from_str::<RenderSettings>("noise_sigm = 1.0").is_err());
    }
}

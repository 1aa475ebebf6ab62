//! `session.toml`: the settings of the recorded run that replay needs (stage and pipeline,
//! including tracker and rigid bodies), as a typed TOML file.
//!
//! The fusion types ([`PipelineConfig`] and what it holds) carry no serde derives of their
//! own, so this module mirrors them field by field. Every conversion destructures the
//! source struct exhaustively: a field added to one of them is a compile error here until
//! it is recorded too, so a recording can never silently lose a setting. Floats are written
//! in Rust's shortest round-trip form, so every setting reads back bit for bit.

use ocellus_capture::detect::{ColourTarget, DetectorConfig, HsvRange, Mode, YuvRange};
use ocellus_triangulate::correspondence::{CorrespondenceOptions, TrackingVolume};
use ocellus_triangulate::dlt::DltOptions;
use serde::{Deserialize, Serialize};

use crate::fusion::pipeline::PipelineConfig;
use crate::fusion::stage::StageConfig;
use crate::tracker::{BodySettings, FallbackSettings, RigidBodyConfig, TrackerConfig};

/// `format` of every `session.toml`.
pub const SESSION_FORMAT: &str = "ocellus-session";
/// `version` of the `session.toml` layout written by this build.
pub const SESSION_VERSION: u32 = 1;

/// The whole `session.toml`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionFile {
    /// Always [`SESSION_FORMAT`].
    pub format: String,
    /// [`SESSION_VERSION`].
    pub version: u32,
    /// Version of the `ocellus` that recorded.
    pub ocellus_version: String,
    /// CLOCK_MONOTONIC when the recording was created, ns.
    pub created_ns: u64,
    /// The stage settings.
    pub stage: StageFile,
    /// The pipeline settings.
    pub pipeline: PipelineFile,
    /// With `--record-frames`: where the raw frames of the session are (absent when only
    /// detections were recorded).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames: Option<FramesFile>,
}

/// `[frames]` of `session.toml`: the session's raw frames (docs/RECORDING.md).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FramesFile {
    /// The directory of frame recordings, relative to the session directory.
    pub dir: String,
    /// File layout: `ocrec-segments` (`<camera>.ocrec`, then `<camera>.N.ocrec` per
    /// restart of its capture process).
    pub layout: String,
    /// The cameras whose frames were recorded, in `cam_N` order.
    pub cameras: Vec<String>,
}

/// [`StageConfig`] without its pipeline.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageFile {
    /// Rig name.
    pub rig: String,
    /// Camera names in `cam_N` order.
    pub cameras: Vec<String>,
    /// Trigger period, ns.
    pub period_ns: u64,
    /// Frame-set tolerance, ns.
    pub tolerance_ns: u64,
    /// Frame-set deadline, ns.
    pub deadline_ns: u64,
    /// Fewest cameras of a set.
    pub min_cameras: usize,
    /// Warm-up sets.
    pub warmup_sets: u64,
}

/// [`PipelineConfig`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PipelineFile {
    /// ROI half size, px.
    pub roi_half_size: u32,
    /// Full sweep every this many sets.
    pub full_sweep_every: u32,
    /// Detector.
    pub detector: DetectorFile,
    /// Correspondence.
    pub correspondence: CorrespondenceFile,
    /// Tracker.
    pub tracker: TrackerFile,
    /// Rigid bodies.
    #[serde(default)]
    pub rigid_bodies: Vec<RigidBodyFile>,
    /// Detection masks by camera (absent in recordings made before masks existed).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub masks: Vec<MaskFile>,
}

/// [`crate::fusion::pipeline::CameraMask`].
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MaskFile {
    /// Camera name.
    pub camera: String,
    /// `[x0, y0, x1, y1]` pixel rectangles, half-open.
    pub rects: Vec<[u32; 4]>,
}

/// [`DetectorConfig`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorFile {
    /// Smallest blob, px.
    pub min_area: u32,
    /// Largest blob, px.
    pub max_area: u32,
    /// Smallest roundness.
    pub min_roundness: f64,
    /// Detections per frame.
    pub max_detections: usize,
    /// Mode.
    pub mode: ModeFile,
}

/// [`Mode`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase", deny_unknown_fields)]
pub enum ModeFile {
    /// [`Mode::Bright`].
    Bright {
        /// Threshold.
        threshold: u8,
    },
    /// [`Mode::Colour`].
    Colour {
        /// HSV box (used on RGB24).
        hsv: HsvFile,
        /// YUV box (used on YUYV).
        yuv: YuvFile,
    },
}

/// [`HsvRange`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HsvFile {
    /// Lowest hue, degrees.
    pub hue_min_deg: u16,
    /// Highest hue, degrees.
    pub hue_max_deg: u16,
    /// Lowest saturation.
    pub sat_min: u8,
    /// Highest saturation.
    pub sat_max: u8,
    /// Lowest value.
    pub val_min: u8,
    /// Highest value.
    pub val_max: u8,
}

/// [`YuvRange`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct YuvFile {
    /// Lowest Y.
    pub y_min: u8,
    /// Highest Y.
    pub y_max: u8,
    /// Lowest U.
    pub u_min: u8,
    /// Highest U.
    pub u_max: u8,
    /// Lowest V.
    pub v_min: u8,
    /// Highest V.
    pub v_max: u8,
}

/// [`CorrespondenceOptions`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CorrespondenceFile {
    /// Epipolar gate, px.
    pub epipolar_gate_px: f64,
    /// Reprojection gate, px.
    pub reprojection_gate_px: f64,
    /// Largest view error, px.
    pub max_error_px: f64,
    /// Fewest views.
    pub min_views: usize,
    /// Two-view veto (unexplained views); absent: none (the evidence decides).
    #[serde(default)]
    pub max_unexplained_views: Option<usize>,
    /// Two-view evidence: false detections expected per camera; absent in sessions
    /// recorded before it existed (the default then).
    #[serde(default = "default_false_per_camera")]
    pub false_per_camera: f64,
    /// Two-view evidence: occlusion prior; absent in older sessions (the default then).
    #[serde(default = "default_occlusion_prior")]
    pub occlusion_prior: f64,
    /// DLT smallest ray angle, rad.
    pub min_ray_angle_rad: f64,
    /// Tracking volume `[xmin, ymin, zmin, xmax, ymax, zmax]`, absent if none.
    #[serde(default)]
    pub volume: Option<[f64; 6]>,
}

/// [`TrackerConfig`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrackerFile {
    /// See [`TrackerConfig::acceleration_psd`].
    pub acceleration_psd: f64,
    /// See [`TrackerConfig::measurement_sigma`].
    pub measurement_sigma: f64,
    /// See [`TrackerConfig::reference_rms_px`]; absent if none.
    #[serde(default)]
    pub reference_rms_px: Option<f64>,
    /// See [`TrackerConfig::initial_velocity_sigma`].
    pub initial_velocity_sigma: f64,
    /// See [`TrackerConfig::gate_chi2`].
    pub gate_chi2: f64,
    /// See [`TrackerConfig::confirm_hits`].
    pub confirm_hits: u8,
    /// See [`TrackerConfig::confirm_window`].
    pub confirm_window: u8,
    /// See [`TrackerConfig::max_coast_ns`].
    pub max_coast_ns: u64,
    /// See [`TrackerConfig::max_coast_frames`].
    pub max_coast_frames: u32,
    /// See [`TrackerConfig::min_marker_separation`].
    pub min_marker_separation: f64,
    /// See [`TrackerConfig::ray_gate_chi2`]; recordings made before single-view support
    /// lack it (then the default).
    #[serde(default = "default_ray_gate_chi2")]
    pub ray_gate_chi2: f64,
    /// See [`TrackerConfig::ray_sigma_px`] (default when absent).
    #[serde(default = "default_ray_sigma_px")]
    pub ray_sigma_px: f64,
    /// See [`TrackerConfig::ray_exclusion_px`] (default when absent).
    #[serde(default = "default_ray_exclusion_px")]
    pub ray_exclusion_px: f64,
    /// See [`TrackerConfig::max_single_view_frames`]; absent in recordings made before
    /// single-view support, which replay without it (0), as they ran.
    #[serde(default)]
    pub max_single_view_frames: u32,
    /// See [`TrackerConfig::report_tentative`].
    pub report_tentative: bool,
    /// See [`BodySettings`].
    pub bodies: BodiesFile,
}

fn default_ray_gate_chi2() -> f64 {
    TrackerConfig::default().ray_gate_chi2
}

fn default_ray_sigma_px() -> f64 {
    TrackerConfig::default().ray_sigma_px
}

fn default_ray_exclusion_px() -> f64 {
    TrackerConfig::default().ray_exclusion_px
}

/// [`BodySettings`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BodiesFile {
    /// See [`BodySettings::acceleration_psd`].
    pub acceleration_psd: f64,
    /// See [`BodySettings::distance_tolerance`].
    pub distance_tolerance: f64,
    /// See [`BodySettings::seed_gate`].
    pub seed_gate: f64,
    /// See [`BodySettings::max_residual`].
    pub max_residual: f64,
    /// See [`BodySettings::min_markers`].
    pub min_markers: usize,
    /// See [`BodySettings::max_search_nodes`].
    pub max_search_nodes: usize,
    /// See [`BodySettings::orientation_gain`].
    pub orientation_gain: f64,
    /// See [`BodySettings::angular_rate_gain`].
    pub angular_rate_gain: f64,
    /// See [`FallbackSettings`].
    pub fallback: FallbackFile,
}

/// [`FallbackSettings`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FallbackFile {
    /// See [`FallbackSettings::enabled`].
    pub enabled: bool,
    /// See [`FallbackSettings::gate_px`].
    pub gate_px: f64,
    /// See [`FallbackSettings::sigma_px`].
    pub sigma_px: f64,
    /// See [`FallbackSettings::prior_sigma_rad`].
    pub prior_sigma_rad: f64,
    /// See [`FallbackSettings::min_markers`].
    pub min_markers: usize,
    /// See [`FallbackSettings::max_iterations`].
    pub max_iterations: usize,
}

/// [`RigidBodyConfig`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigidBodyFile {
    /// Body ID.
    pub id: u32,
    /// Name.
    pub name: String,
    /// Markers in the body frame.
    pub markers: Vec<[f64; 3]>,
}

impl SessionFile {
    /// The file for a run with `stage` settings.
    pub fn new(stage: &StageConfig, created_ns: u64) -> Self {
        let StageConfig {
            rig,
            cameras,
            period_ns,
            tolerance_ns,
            deadline_ns,
            min_cameras,
            pipeline,
            warmup_sets,
            // How the recording's threads were scheduled is the run's summary, not the
            // session's settings: a replay schedules its own.
            realtime: _,
            // A recording run refuses live mask changes (MaskUpdates::freeze): the masks
            // are the pipeline's.
            mask_updates: _,
        } = stage;
        SessionFile {
            format: SESSION_FORMAT.to_owned(),
            version: SESSION_VERSION,
            ocellus_version: env!("CARGO_PKG_VERSION").to_owned(),
            created_ns,
            stage: StageFile {
                rig: rig.clone(),
                cameras: cameras.clone(),
                period_ns: *period_ns,
                tolerance_ns: *tolerance_ns,
                deadline_ns: *deadline_ns,
                min_cameras: *min_cameras,
                warmup_sets: *warmup_sets,
            },
            pipeline: PipelineFile::from(pipeline),
            frames: None,
        }
    }

    /// The stage settings as recorded.
    pub fn stage_config(&self) -> StageConfig {
        let StageFile {
            rig,
            cameras,
            period_ns,
            tolerance_ns,
            deadline_ns,
            min_cameras,
            warmup_sets,
        } = &self.stage;
        StageConfig {
            rig: rig.clone(),
            cameras: cameras.clone(),
            period_ns: *period_ns,
            tolerance_ns: *tolerance_ns,
            deadline_ns: *deadline_ns,
            min_cameras: *min_cameras,
            pipeline: self.pipeline.to_config(),
            warmup_sets: *warmup_sets,
            realtime: Default::default(),
            mask_updates: Default::default(),
        }
    }
}

impl From<&PipelineConfig> for PipelineFile {
    fn from(p: &PipelineConfig) -> Self {
        let PipelineConfig {
            detector,
            roi_half_size,
            full_sweep_every,
            correspondence,
            tracker,
            rigid_bodies,
            masks,
        } = p;
        PipelineFile {
            roi_half_size: *roi_half_size,
            full_sweep_every: *full_sweep_every,
            detector: DetectorFile::from(detector),
            correspondence: CorrespondenceFile::from(correspondence),
            tracker: TrackerFile::from(tracker),
            rigid_bodies: rigid_bodies
                .iter()
                .map(|b| {
                    let RigidBodyConfig { id, name, markers } = b;
                    RigidBodyFile {
                        id: *id,
                        name: name.clone(),
                        markers: markers.clone(),
                    }
                })
                .collect(),
            masks: masks
                .iter()
                .map(|m| MaskFile {
                    camera: m.camera.clone(),
                    rects: m.rects.iter().map(|r| [r.x0, r.y0, r.x1, r.y1]).collect(),
                })
                .collect(),
        }
    }
}

impl PipelineFile {
    /// The pipeline settings as recorded.
    pub fn to_config(&self) -> PipelineConfig {
        PipelineConfig {
            detector: self.detector.to_config(),
            roi_half_size: self.roi_half_size,
            full_sweep_every: self.full_sweep_every,
            correspondence: self.correspondence.to_config(),
            tracker: self.tracker.to_config(),
            rigid_bodies: self
                .rigid_bodies
                .iter()
                .map(|b| RigidBodyConfig {
                    id: b.id,
                    name: b.name.clone(),
                    markers: b.markers.clone(),
                })
                .collect(),
            masks: self
                .masks
                .iter()
                .map(|m| crate::fusion::pipeline::CameraMask {
                    camera: m.camera.clone(),
                    rects: m
                        .rects
                        .iter()
                        .map(|&[x0, y0, x1, y1]| ocellus_capture::detect::Rect { x0, y0, x1, y1 })
                        .collect(),
                })
                .collect(),
        }
    }
}

impl From<&DetectorConfig> for DetectorFile {
    fn from(d: &DetectorConfig) -> Self {
        let DetectorConfig {
            mode,
            min_area,
            max_area,
            min_roundness,
            max_detections,
        } = d;
        let mode = match mode {
            Mode::Bright { threshold } => ModeFile::Bright {
                threshold: *threshold,
            },
            Mode::Colour(ColourTarget { hsv, yuv }) => {
                let HsvRange {
                    hue_min_deg,
                    hue_max_deg,
                    sat_min,
                    sat_max,
                    val_min,
                    val_max,
                } = *hsv;
                let YuvRange {
                    y_min,
                    y_max,
                    u_min,
                    u_max,
                    v_min,
                    v_max,
                } = *yuv;
                ModeFile::Colour {
                    hsv: HsvFile {
                        hue_min_deg,
                        hue_max_deg,
                        sat_min,
                        sat_max,
                        val_min,
                        val_max,
                    },
                    yuv: YuvFile {
                        y_min,
                        y_max,
                        u_min,
                        u_max,
                        v_min,
                        v_max,
                    },
                }
            }
        };
        DetectorFile {
            min_area: *min_area,
            max_area: *max_area,
            min_roundness: *min_roundness,
            max_detections: *max_detections,
            mode,
        }
    }
}

impl DetectorFile {
    fn to_config(&self) -> DetectorConfig {
        let mode = match &self.mode {
            ModeFile::Bright { threshold } => Mode::Bright {
                threshold: *threshold,
            },
            ModeFile::Colour { hsv, yuv } => Mode::Colour(ColourTarget {
                hsv: HsvRange {
                    hue_min_deg: hsv.hue_min_deg,
                    hue_max_deg: hsv.hue_max_deg,
                    sat_min: hsv.sat_min,
                    sat_max: hsv.sat_max,
                    val_min: hsv.val_min,
                    val_max: hsv.val_max,
                },
                yuv: YuvRange {
                    y_min: yuv.y_min,
                    y_max: yuv.y_max,
                    u_min: yuv.u_min,
                    u_max: yuv.u_max,
                    v_min: yuv.v_min,
                    v_max: yuv.v_max,
                },
            }),
        };
        DetectorConfig {
            mode,
            min_area: self.min_area,
            max_area: self.max_area,
            min_roundness: self.min_roundness,
            max_detections: self.max_detections,
        }
    }
}

fn default_false_per_camera() -> f64 {
    ocellus_triangulate::correspondence::DEFAULT_FALSE_PER_CAMERA
}

fn default_occlusion_prior() -> f64 {
    ocellus_triangulate::correspondence::DEFAULT_OCCLUSION_PRIOR
}

impl From<&CorrespondenceOptions> for CorrespondenceFile {
    fn from(c: &CorrespondenceOptions) -> Self {
        let CorrespondenceOptions {
            epipolar_gate_px,
            reprojection_gate_px,
            max_error_px,
            min_views,
            max_unexplained_views,
            false_per_camera,
            occlusion_prior,
            volume,
            dlt,
        } = c;
        let DltOptions { min_ray_angle_rad } = dlt;
        CorrespondenceFile {
            epipolar_gate_px: *epipolar_gate_px,
            reprojection_gate_px: *reprojection_gate_px,
            max_error_px: *max_error_px,
            min_views: *min_views,
            max_unexplained_views: *max_unexplained_views,
            false_per_camera: *false_per_camera,
            occlusion_prior: *occlusion_prior,
            min_ray_angle_rad: *min_ray_angle_rad,
            volume: volume.map(|v| {
                let TrackingVolume { min, max } = v;
                [min.x, min.y, min.z, max.x, max.y, max.z]
            }),
        }
    }
}

impl CorrespondenceFile {
    fn to_config(&self) -> CorrespondenceOptions {
        CorrespondenceOptions {
            epipolar_gate_px: self.epipolar_gate_px,
            reprojection_gate_px: self.reprojection_gate_px,
            max_error_px: self.max_error_px,
            min_views: self.min_views,
            max_unexplained_views: self.max_unexplained_views,
            false_per_camera: self.false_per_camera,
            occlusion_prior: self.occlusion_prior,
            volume: self.volume.map(|v| TrackingVolume {
                min: nalgebra::Point3::new(v[0], v[1], v[2]),
                max: nalgebra::Point3::new(v[3], v[4], v[5]),
            }),
            dlt: DltOptions {
                min_ray_angle_rad: self.min_ray_angle_rad,
            },
        }
    }
}

impl From<&TrackerConfig> for TrackerFile {
    fn from(t: &TrackerConfig) -> Self {
        let TrackerConfig {
            acceleration_psd,
            measurement_sigma,
            reference_rms_px,
            initial_velocity_sigma,
            gate_chi2,
            confirm_hits,
            confirm_window,
            max_coast_ns,
            max_coast_frames,
            min_marker_separation,
            ray_gate_chi2,
            ray_sigma_px,
            ray_exclusion_px,
            max_single_view_frames,
            report_tentative,
            bodies,
        } = t;
        let BodySettings {
            acceleration_psd: body_psd,
            distance_tolerance,
            seed_gate,
            max_residual,
            min_markers,
            max_search_nodes,
            orientation_gain,
            angular_rate_gain,
            fallback,
        } = bodies;
        let FallbackSettings {
            enabled,
            gate_px,
            sigma_px,
            prior_sigma_rad,
            min_markers: fallback_min_markers,
            max_iterations,
        } = fallback;
        TrackerFile {
            acceleration_psd: *acceleration_psd,
            measurement_sigma: *measurement_sigma,
            reference_rms_px: *reference_rms_px,
            initial_velocity_sigma: *initial_velocity_sigma,
            gate_chi2: *gate_chi2,
            confirm_hits: *confirm_hits,
            confirm_window: *confirm_window,
            max_coast_ns: *max_coast_ns,
            max_coast_frames: *max_coast_frames,
            min_marker_separation: *min_marker_separation,
            ray_gate_chi2: *ray_gate_chi2,
            ray_sigma_px: *ray_sigma_px,
            ray_exclusion_px: *ray_exclusion_px,
            max_single_view_frames: *max_single_view_frames,
            report_tentative: *report_tentative,
            bodies: BodiesFile {
                acceleration_psd: *body_psd,
                distance_tolerance: *distance_tolerance,
                seed_gate: *seed_gate,
                max_residual: *max_residual,
                min_markers: *min_markers,
                max_search_nodes: *max_search_nodes,
                orientation_gain: *orientation_gain,
                angular_rate_gain: *angular_rate_gain,
                fallback: FallbackFile {
                    enabled: *enabled,
                    gate_px: *gate_px,
                    sigma_px: *sigma_px,
                    prior_sigma_rad: *prior_sigma_rad,
                    min_markers: *fallback_min_markers,
                    max_iterations: *max_iterations,
                },
            },
        }
    }
}

impl TrackerFile {
    fn to_config(&self) -> TrackerConfig {
        let b = &self.bodies;
        let f = &b.fallback;
        TrackerConfig {
            acceleration_psd: self.acceleration_psd,
            measurement_sigma: self.measurement_sigma,
            reference_rms_px: self.reference_rms_px,
            initial_velocity_sigma: self.initial_velocity_sigma,
            gate_chi2: self.gate_chi2,
            confirm_hits: self.confirm_hits,
            confirm_window: self.confirm_window,
            max_coast_ns: self.max_coast_ns,
            max_coast_frames: self.max_coast_frames,
            min_marker_separation: self.min_marker_separation,
            ray_gate_chi2: self.ray_gate_chi2,
            ray_sigma_px: self.ray_sigma_px,
            ray_exclusion_px: self.ray_exclusion_px,
            max_single_view_frames: self.max_single_view_frames,
            report_tentative: self.report_tentative,
            bodies: BodySettings {
                acceleration_psd: b.acceleration_psd,
                distance_tolerance: b.distance_tolerance,
                seed_gate: b.seed_gate,
                max_residual: b.max_residual,
                min_markers: b.min_markers,
                max_search_nodes: b.max_search_nodes,
                orientation_gain: b.orientation_gain,
                angular_rate_gain: b.angular_rate_gain,
                fallback: FallbackSettings {
                    enabled: f.enabled,
                    gate_px: f.gate_px,
                    sigma_px: f.sigma_px,
                    prior_sigma_rad: f.prior_sigma_rad,
                    min_markers: f.min_markers,
                    max_iterations: f.max_iterations,
                },
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn stage() -> StageConfig {
        let mut tracker = TrackerConfig {
            reference_rms_px: None,
            max_coast_ns: 123_456_789,
            ..TrackerConfig::default()
        };
        tracker.bodies.seed_gate = 0.1 + 0.2; // not a short decimal
        tracker.bodies.fallback.enabled = false;
        StageConfig {
            rig: "lab".into(),
            cameras: vec!["a".into(), "b".into(), "c".into()],
            period_ns: 8_333_333,
            tolerance_ns: 1_000_000,
            deadline_ns: 6_000_000,
            min_cameras: 2,
            pipeline: PipelineConfig {
                detector: DetectorConfig {
                    mode: Mode::Colour(ColourTarget::red()),
                    min_roundness: 1.0 / 3.0,
                    ..DetectorConfig::default()
                },
                roi_half_size: 17,
                full_sweep_every: 5,
                correspondence: CorrespondenceOptions {
                    volume: Some(TrackingVolume {
                        min: nalgebra::Point3::new(-1.0, -2.0, 1e-9),
                        max: nalgebra::Point3::new(1.0, 2.0, std::f64::consts::PI),
                    }),
                    ..CorrespondenceOptions::default()
                },
                tracker,
                rigid_bodies: vec![RigidBodyConfig {
                    id: 7,
                    name: "wand".into(),
                    markers: vec![[0.0, 0.0, 0.0], [0.1, 1e-17, -0.05], [0.0, 0.2, 0.0]],
                }],
                masks: vec![crate::fusion::pipeline::CameraMask {
                    camera: "b".into(),
                    rects: vec![ocellus_capture::detect::Rect {
                        x0: 1,
                        y0: 2,
                        x1: 30,
                        y1: 40,
                    }],
                }],
            },
            warmup_sets: 3,
            realtime: Default::default(),
            mask_updates: Default::default(),
        }
    }

    #[test]
    fn every_setting_round_trips_through_toml_bit_exact() {
        let s = stage();
        let text = toml::to_string(&SessionFile::new(&s, 99)).unwrap();
        let back: SessionFile = toml::from_str(&text).unwrap();
        let r = back.stage_config();
        assert_eq!(
            (&r.rig, &r.cameras, r.period_ns, r.tolerance_ns),
            (&s.rig, &s.cameras, s.period_ns, s.tolerance_ns)
        );
        assert_eq!(
            (r.deadline_ns, r.min_cameras, r.warmup_sets),
            (s.deadline_ns, s.min_cameras, s.warmup_sets)
        );
        let (p, q) = (&r.pipeline, &s.pipeline);
        assert_eq!(p.detector, q.detector);
        assert_eq!(
            (p.roi_half_size, p.full_sweep_every),
            (q.roi_half_size, q.full_sweep_every)
        );
        assert_eq!(p.correspondence, q.correspondence);
        assert_eq!(p.tracker, q.tracker);
        assert_eq!(p.rigid_bodies, q.rigid_bodies);
        assert_eq!(back.created_ns, 99);
        // And the text is stable: writing what was read gives the same file.
        assert_eq!(toml::to_string(&back).unwrap(), text);
    }

    #[test]
    fn unknown_keys_are_refused() {
        let text = toml::to_string(&SessionFile::new(&stage(), 1)).unwrap();
        let bad = text.replace("roi_half_size", "roi_half_sise");
        let e = toml::from_str::<SessionFile>(&bad).unwrap_err().to_string();
        assert!(e.contains("roi_half_sise"), "{e}");
    }
}

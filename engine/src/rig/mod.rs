//! The Ocellus rig file: the Ocellus-only settings of a camera rig (trigger schedule,
//! per-camera sources, exposure, detection, transport, and the later sections of fusion and
//! rigid bodies), pointing at an anipose/aniposelib `calibration.toml` for the geometry.
//!
//! The format is documented with a complete example in `docs/RIG.md`; an example rig is
//! in `examples/rigs/synthetic4/`. Every table is `deny_unknown_fields` (a misspelt key is
//! an error, not a silently ignored setting) and every section but `cameras` is
//! `#[serde(default)]`, so a new setting is added by adding a field with a default.
//!
//! [`Rig::load`] parses the file, reads the calibration (relative to the rig file) and
//! validates everything once, at start-up; an error names the file, the field (as a dotted
//! path such as `cameras[1].offset_us`) and the value. A [`Rig`] that exists is valid.

pub mod edit;
pub mod outputs;
pub mod realtime;
pub mod servo;
pub mod sim;
pub mod vehicles;

use std::collections::HashSet;
use std::path::{Path, PathBuf};

use nalgebra::Point3;
use ocellus_capture::detect::{ColourTarget, DetectError, DetectorConfig, MAX_DETECTIONS, Mode};
use ocellus_capture::source::TriggerSchedule;
use ocellus_capture::synthetic::{
    Colour, MotionBlurSettings, RenderSettings, SceneProvider, SynthError, Trajectory,
    TrajectoryMarker, TrajectoryScene, WandScene,
};
use ocellus_capture::transport::{config_with_prefix, frames_service_name};
use ocellus_triangulate::calibration_file::{Calibration, CalibrationError};
use ocellus_triangulate::camera::CameraModel;
use serde::{Deserialize, Serialize};

/// Highest accepted trigger rate, Hz: 10 kHz, beyond any camera Ocellus drives.
pub const MAX_RATE_HZ: f64 = 10_000.0;

/// Longest accepted synthetic readout latency, µs (1 s).
pub const MAX_READOUT_LATENCY_US: u32 = 1_000_000;

/// Errors of reading and validating a rig file; each names the rig file.
#[derive(Debug, thiserror::Error)]
pub enum RigError {
    /// The rig file could not be read.
    #[error("{file}: cannot read the rig file: {source}")]
    Read {
        /// The rig file.
        file: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The rig file is not valid TOML or does not have the rig file's shape (unknown key,
    /// wrong type, missing field); the message carries line, column and key.
    #[error("{file}: {message}")]
    Parse {
        /// The rig file.
        file: PathBuf,
        /// The parser's message.
        message: String,
    },
    /// A value is out of range or inconsistent.
    #[error(
        "{file}: {field}{}: {reason}",
        if value.is_empty() { String::new() } else { format!(" = {value}") }
    )]
    Invalid {
        /// The rig file.
        file: PathBuf,
        /// Dotted path of the field, e.g. `cameras[1].offset_us`.
        field: String,
        /// The rejected value.
        value: String,
        /// What is wrong.
        reason: String,
    },
    /// The calibration file named by the rig could not be read.
    #[error("{file}: calibration: {source}")]
    Calibration {
        /// The rig file.
        file: PathBuf,
        /// The calibration reader's error (it names the calibration file).
        source: Box<CalibrationError>,
    },
    /// A camera was asked for that the rig does not have.
    #[error("{file}: no camera named {camera:?} in the rig (cameras: {known})")]
    UnknownCamera {
        /// The rig file.
        file: PathBuf,
        /// The requested name.
        camera: String,
        /// The rig's camera names, comma-separated.
        known: String,
    },
}

/// A refused setting of one section, before the rig file is named: the dotted field
/// (`servo.gains.kp`), the value as written, and why. [`Rig::load`] turns it into
/// [`RigError::Invalid`].
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{field} = {value}: {reason}")]
pub struct SettingError {
    /// Dotted path of the field.
    pub field: String,
    /// The rejected value.
    pub value: String,
    /// What is wrong.
    pub reason: String,
}

impl SettingError {
    /// A refused `field = value`.
    pub fn new(
        field: impl Into<String>,
        value: impl Into<String>,
        reason: impl Into<String>,
    ) -> Self {
        SettingError {
            field: field.into(),
            value: value.into(),
            reason: reason.into(),
        }
    }
}

/// The rig file as written (see `docs/RIG.md`). Validate it through [`Rig::load`] or
/// [`Rig::from_toml_str`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigFile {
    /// Rig name, part of every service name (`ocellus/<name>/cam/<camera>/frames`): ASCII
    /// letters, digits, `_`, `-`, `.`.
    pub name: String,
    /// The anipose-format calibration file, relative to the rig file's directory.
    pub calibration: PathBuf,
    /// The common trigger.
    #[serde(default)]
    pub trigger: TriggerSettings,
    /// Exposure defaults.
    #[serde(default)]
    pub exposure: ExposureSettings,
    /// 2-D marker detection.
    #[serde(default)]
    pub detection: DetectionSettings,
    /// iceoryx2 transport.
    #[serde(default)]
    pub transport: TransportSettings,
    /// What the synthetic cameras see.
    #[serde(default)]
    pub scene: SceneSettings,
    /// Frame-set assembly and triangulation.
    #[serde(default)]
    pub fusion: FusionSettings,
    /// Rigid bodies to track.
    #[serde(default)]
    pub rigid_bodies: Vec<RigidBodySettings>,
    /// The sim world (`docs/SIM.md`); required by `scene.kind = "sim"`.
    #[serde(default)]
    pub sim: Option<sim::SimSettings>,
    /// The servo `ocellus run` closes on the tracks (`docs/SERVO.md`, "The servo on your
    /// rig"); none by default.
    #[serde(default)]
    pub servo: Option<servo::ServoSettings>,
    /// Scheduling, CPU placement and memory locking of the hot threads
    /// ([`realtime::RealtimeSettings`]); the defaults need no privileges.
    #[serde(default)]
    pub realtime: realtime::RealtimeSettings,
    /// Where the tracks are streamed besides the iceoryx2 topic: NatNet, VRPN, ROS 2
    /// (`docs/OUTPUTS.md`); none by default.
    #[serde(default)]
    pub outputs: Vec<outputs::OutputSettings>,
    /// MAVLink vehicles among the rigid bodies, and what Ocellus sends each
    /// (`docs/VEHICLES.md`); none by default.
    #[serde(default)]
    pub vehicles: Vec<vehicles::VehicleSettings>,
    /// The cameras, each named as in the calibration file.
    pub cameras: Vec<CameraSettings>,
}

/// The common trigger: every camera exposes at `k / rate_hz + offset_us` (mid-exposure) on
/// the machine's CLOCK_MONOTONIC, trigger 0 at time 0, so that separate capture processes
/// share one grid without talking to each other.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TriggerSettings {
    /// Trigger rate, Hz. Default 100: the camera rate Ocellus runs its loops at.
    pub rate_hz: f64,
}

impl Default for TriggerSettings {
    fn default() -> Self {
        TriggerSettings { rate_hz: 100.0 }
    }
}

/// Exposure defaults for every camera (a camera may override `exposure_us`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ExposureSettings {
    /// Exposure time, µs. Default 1000: a typical strobed-IR mocap exposure.
    pub exposure_us: u32,
}

impl Default for ExposureSettings {
    fn default() -> Self {
        ExposureSettings { exposure_us: 1000 }
    }
}

/// Which pixels are marker pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DetectionMode {
    /// Bright blobs above `threshold` (GRAY8, Y of YUYV).
    #[default]
    Bright,
    /// Red targets ([`ColourTarget::red`]; RGB24, YUYV).
    Red,
    /// White targets ([`ColourTarget::white`]; RGB24, YUYV).
    White,
}

/// 2-D detection settings (see [`DetectorConfig`] for the meaning of each).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DetectionSettings {
    /// Mode. Default bright.
    pub mode: DetectionMode,
    /// Bright threshold, grey levels 1..=254. Default [`Mode::DEFAULT_THRESHOLD`].
    pub threshold: u8,
    /// Smallest blob, pixels. Default as [`DetectorConfig::default`] (4).
    pub min_area: u32,
    /// Largest blob, pixels. Default 20 000.
    pub max_area: u32,
    /// Smallest roundness, 0..=1. Default 0.2.
    pub min_roundness: f64,
    /// Detections per frame, 1..=128. Default 128.
    pub max_detections: usize,
}

impl Default for DetectionSettings {
    fn default() -> Self {
        let d = DetectorConfig::default();
        DetectionSettings {
            mode: DetectionMode::Bright,
            threshold: Mode::DEFAULT_THRESHOLD,
            min_area: d.min_area,
            max_area: d.max_area,
            min_roundness: d.min_roundness,
            max_detections: MAX_DETECTIONS,
        }
    }
}

/// A detector-configuration error in the rig's terms: the `[detection]` field, its value
/// and what is wrong (not a `Debug` dump of the whole section).
fn detection_error(d: &DetectionSettings, e: &DetectError) -> (String, String, String) {
    let (field, value, reason) = match e {
        DetectError::ThresholdOutOfRange { threshold } => (
            "threshold",
            threshold.to_string(),
            "must be in 1..=254".to_owned(),
        ),
        DetectError::InvalidAreaRange { min_area, max_area } => (
            "min_area",
            min_area.to_string(),
            format!("must be at least 1 and at most detection.max_area ({max_area})"),
        ),
        DetectError::RoundnessOutOfRange { min_roundness } => (
            "min_roundness",
            min_roundness.to_string(),
            "must be in [0, 1]".to_owned(),
        ),
        DetectError::MaxDetectionsOutOfRange {
            max_detections,
            capacity,
        } => (
            "max_detections",
            max_detections.to_string(),
            format!("must be in 1..={capacity}"),
        ),
        other => (
            "mode",
            format!("{:?}", d.mode).to_lowercase(),
            other.to_string(),
        ),
    };
    (format!("detection.{field}"), value, reason)
}

impl DetectionSettings {
    /// The detector configuration (not yet validated; [`Rig::load`] validates it).
    pub fn detector_config(&self) -> DetectorConfig {
        let mode = match self.mode {
            DetectionMode::Bright => Mode::Bright {
                threshold: self.threshold,
            },
            DetectionMode::Red => Mode::Colour(ColourTarget::red()),
            DetectionMode::White => Mode::Colour(ColourTarget::white()),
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

/// iceoryx2 transport settings.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TransportSettings {
    /// iceoryx2 `global.prefix`: the start of every shared-memory and file name of the
    /// rig's services. Default none: iceoryx2's own default (`iox2_`). Give each rig that
    /// must never meet another one its own prefix; `ocellus capture --iox-prefix`
    /// overrides it.
    pub prefix: Option<String>,
}

/// What the synthetic cameras look at.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, tag = "kind", rename_all = "lowercase")]
pub enum SceneSettings {
    /// [`TrajectoryScene::demo`]: three white and one red 7 mm markers moving within a
    /// 0.5 m cube around the origin. The default.
    #[default]
    Demo,
    /// The `ocellus demo` world ([`crate::sim::mocap::DemoScene`]): three free markers
    /// and the demo rigid body, 12.5 mm markers in a ~2 m volume 1 m above the floor.
    Mocap,
    /// The sim world (`[sim]`, `docs/SIM.md`): markers of simulated targets, gantries and
    /// vehicles, published by `ocellus sim` over iceoryx2.
    Sim,
    /// Markers that do not move.
    Static {
        /// The markers.
        markers: Vec<StaticMarkerSettings>,
    },
    /// A calibration wand waved through the volume ([`ocellus_capture::synthetic::WandScene`]):
    /// two white markers `length_m` apart, the midpoint within `centre_m ±
    /// half_extent_m`, turning through every direction. For `ocellus calibrate wand --live`.
    Wand {
        /// Distance between the marker centres, metres. Default 0.5.
        #[serde(default = "default_wand_length_m")]
        length_m: f64,
        /// Marker radius, metres. Default 0.0125.
        #[serde(default = "default_wand_radius_m")]
        radius_m: f64,
        /// Centre of the waving volume, world frame, metres. Default [0, 0, 1].
        #[serde(default = "default_wand_centre_m")]
        centre_m: [f64; 3],
        /// Half size of the waving volume per axis, metres. Default [0.4, 0.4, 0.25].
        #[serde(default = "default_wand_half_extent_m")]
        half_extent_m: [f64; 3],
    },
}

fn default_wand_length_m() -> f64 {
    0.5
}

fn default_wand_radius_m() -> f64 {
    0.0125
}

fn default_wand_centre_m() -> [f64; 3] {
    [0.0, 0.0, 1.0]
}

fn default_wand_half_extent_m() -> [f64; 3] {
    [0.4, 0.4, 0.25]
}

/// A marker of a static scene.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StaticMarkerSettings {
    /// Centre, world frame, metres.
    pub position_m: [f64; 3],
    /// Sphere radius, metres. Default 0.007 (14 mm balls, a common passive marker).
    #[serde(default = "default_marker_radius_m")]
    pub radius_m: f64,
    /// Colour. Default white.
    #[serde(default)]
    pub colour: MarkerColour,
}

fn default_marker_radius_m() -> f64 {
    0.007
}

/// Marker colours of a scene.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum MarkerColour {
    /// [`Colour::WHITE`].
    #[default]
    White,
    /// [`Colour::RED`].
    Red,
}

impl SceneSettings {
    /// The scene the synthetic cameras render, for the scenes that are data; `None` for
    /// the two the runtime provides: the demo's scripted markers (`mocap`,
    /// `crate::sim::mocap::DemoScene`) and the sim world (`sim`, its iceoryx2 service).
    pub fn provider(&self) -> Result<Option<Box<dyn SceneProvider + Send>>, SynthError> {
        match self {
            SceneSettings::Mocap | SceneSettings::Sim => Ok(None),
            SceneSettings::Wand {
                length_m,
                radius_m,
                centre_m,
                half_extent_m,
            } => Ok(Some(Box::new(WandScene::new(
                Point3::from(*centre_m),
                nalgebra::Vector3::from(*half_extent_m),
                *length_m,
                *radius_m,
            )?))),
            other => Ok(Some(Box::new(other.scene()?))),
        }
    }

    /// The scene provider (validated by [`Rig::load`]).
    pub fn scene(&self) -> Result<TrajectoryScene, SynthError> {
        match self {
            SceneSettings::Demo | SceneSettings::Mocap | SceneSettings::Sim => {
                Ok(TrajectoryScene::demo())
            }
            SceneSettings::Wand { .. } => Err(SynthError::InvalidSetting {
                field: "scene.kind",
                value: f64::NAN,
                reason: "a wand scene is not made of trajectories (use `provider`)",
            }),
            SceneSettings::Static { markers } => TrajectoryScene::new(
                markers
                    .iter()
                    .map(|m| TrajectoryMarker {
                        trajectory: Trajectory::Static {
                            position_m: Point3::from(m.position_m),
                        },
                        radius_m: m.radius_m,
                        colour: match m.colour {
                            MarkerColour::White => Colour::WHITE,
                            MarkerColour::Red => Colour::RED,
                        },
                    })
                    .collect(),
            ),
        }
    }
}

/// Frame-set assembly and triangulation (read by the fusion stage).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionSettings {
    /// Frames whose exposure stamps differ by at most this much belong to one frame set,
    /// µs. Default none: half a trigger period.
    pub max_skew_us: Option<u32>,
    /// Fewest cameras of a frame set. Default 2: the least a DLT needs.
    pub min_cameras: usize,
    /// Largest per-view reprojection error a point may keep, pixels. Default none: 2, or
    /// 4× the calibration's recorded reprojection RMS when that is larger
    /// (`ocellus_triangulate::correspondence::gates`).
    pub max_error_px: Option<f64>,
    /// Largest epipolar distance of a matched pair, pixels. Default none: 2, or 8× the
    /// calibration's recorded reprojection RMS, or twice `max_error_px` when that is set,
    /// whichever is largest.
    pub epipolar_gate_px: Option<f64>,
    /// Detection looks for new markers in the whole frame every this many frame sets
    /// (and whenever a track is lost); in between only around the tracked markers.
    /// Default 10: a marker that appears is found within 0.1 s at 100 Hz. 1 sweeps every
    /// frame: a light that switches on is found in the first frame that shows it, at the
    /// cost of full-frame detection on every frame (docs/LATENCY.md).
    pub full_sweep_every: u32,
    /// The tracking volume: a point triangulated outside it is a ghost (two false or
    /// mismatched detections whose rays happen to meet) and is never reported. Default
    /// none: every point the gates pass. Set it to the room's usable box; `ocellus demo`
    /// writes its scene's.
    pub volume: Option<VolumeSettings>,
}

/// An axis-aligned box in the world frame, metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VolumeSettings {
    /// Minimum corner `[x, y, z]`, m.
    pub min_m: [f64; 3],
    /// Maximum corner `[x, y, z]`, m.
    pub max_m: [f64; 3],
}

impl VolumeSettings {
    /// The matcher's [`ocellus_triangulate::correspondence::TrackingVolume`].
    pub fn tracking_volume(&self) -> ocellus_triangulate::correspondence::TrackingVolume {
        ocellus_triangulate::correspondence::TrackingVolume {
            min: Point3::from(self.min_m),
            max: Point3::from(self.max_m),
        }
    }

    /// `Err((axis, reason))` unless every corner is finite and `min < max` on each axis.
    fn validate(&self) -> Result<(), (usize, &'static str)> {
        for k in 0..3 {
            if !(self.min_m[k].is_finite() && self.max_m[k].is_finite()) {
                return Err((k, "must be finite metres"));
            }
            if self.min_m[k] >= self.max_m[k] {
                return Err((k, "min_m must be below max_m on every axis"));
            }
        }
        Ok(())
    }
}

/// Default of [`FusionSettings::full_sweep_every`].
pub const DEFAULT_FULL_SWEEP_EVERY: u32 = 10;

impl Default for FusionSettings {
    fn default() -> Self {
        FusionSettings {
            max_skew_us: None,
            min_cameras: 2,
            max_error_px: None,
            epipolar_gate_px: None,
            full_sweep_every: DEFAULT_FULL_SWEEP_EVERY,
            volume: None,
        }
    }
}

/// A rigid body: its markers in its own frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigidBodySettings {
    /// Name (unique in the rig).
    pub name: String,
    /// Marker positions in the body frame, metres (at least 3).
    pub markers_m: Vec<[f64; 3]>,
}

/// One camera of the rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSettings {
    /// Name as in the calibration file.
    pub name: String,
    /// Delay of this camera's exposure after the common trigger, µs (negative: earlier).
    /// Default 0. `|offset_us|` must be below one trigger period.
    #[serde(default)]
    pub offset_us: i64,
    /// Exposure time of this camera, µs. Default: `exposure.exposure_us`.
    #[serde(default)]
    pub exposure_us: Option<u32>,
    /// Where the frames come from.
    pub source: SourceSettings,
    /// Static-reflection masks: half-open pixel rectangles `[x0, y0, x1, y1]` (`x0 < x1 ≤
    /// width`, `y0 < y1 ≤ height` of the calibration's image), at most
    /// [`ocellus_capture::detect::MAX_MASK_RECTS`]. Detection treats their pixels as
    /// background; `ocellus mask` finds the reflections and writes them here. Default none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub masks: Vec<[u32; 4]>,
}

impl CameraSettings {
    /// The masks as detector rectangles.
    pub fn mask_rects(&self) -> Vec<ocellus_capture::detect::Rect> {
        self.masks
            .iter()
            .map(|&[x0, y0, x1, y1]| ocellus_capture::detect::Rect { x0, y0, x1, y1 })
            .collect()
    }
}

/// A camera's frame source.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum SourceSettings {
    /// The synthetic renderer looking at `[scene]`.
    Synthetic(SyntheticSourceSettings),
    /// A recording (`docs/RECORDING.md`).
    Replay(ReplaySourceSettings),
    /// A V4L2 device. The table is handed as is to the V4L2 source, which reads its own
    /// settings from it (device, format, resolution, …).
    V4l2(toml::Table),
    /// A GenICam camera (GigE Vision, USB3 Vision) through Aravis (the `genicam`
    /// feature; docs/CAMERAS.md). Parsed and checked in every build.
    Genicam(Box<ocellus_capture::genicam::GenicamConfig>),
}

/// Settings of a synthetic camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SyntheticSourceSettings {
    /// How it renders. `motion_blur.exposure_ns` is not set here but from the camera's
    /// exposure (`exposure_us`).
    pub render: RenderSettings,
    /// Time from the end of the exposure to the frame being delivered, µs (sensor readout
    /// and transfer). Default 2000: a 640×480 global-shutter sensor reads out in about
    /// 1–3 ms.
    pub readout_latency_us: u32,
}

impl Default for SyntheticSourceSettings {
    fn default() -> Self {
        SyntheticSourceSettings {
            render: RenderSettings::default(),
            readout_latency_us: 2000,
        }
    }
}

/// Settings of a replayed camera.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplaySourceSettings {
    /// The recording, relative to the rig file's directory.
    pub path: PathBuf,
    /// `recorded` (default): reproduce the recorded inter-frame timing; `max`: as fast as
    /// the reader goes.
    #[serde(default)]
    pub speed: ReplaySpeedSetting,
    /// `rebase` (default): shift the recorded stamps so that the first frame is exposed
    /// now; `keep`: publish the recorded stamps unchanged.
    #[serde(default)]
    pub stamps: ReplayStampsSetting,
}

/// Replay speed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ReplaySpeedSetting {
    /// At the recorded speed.
    #[default]
    Recorded,
    /// As fast as possible.
    Max,
}

/// What a replay does with the recorded stamps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ReplayStampsSetting {
    /// Shift them onto now.
    #[default]
    Rebase,
    /// Keep them as recorded.
    Keep,
}

/// A validated rig: the rig file, its calibration, and where both are.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    path: PathBuf,
    file: RigFile,
    calibration_path: PathBuf,
    calibration: Calibration,
}

/// One camera of a validated rig.
#[derive(Debug, Clone, Copy)]
pub struct RigCamera<'a> {
    /// Index of the camera in the calibration file (its `cam_N`).
    pub index: usize,
    /// The calibrated camera.
    pub model: &'a CameraModel,
    /// The rig file's settings of the camera.
    pub settings: &'a CameraSettings,
    /// Exposure time, ns (the camera's own or the rig's default).
    pub exposure_ns: u64,
}

fn parent_dir(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

impl Rig {
    /// Reads, parses and validates the rig file at `path` and the calibration it names.
    pub fn load(path: impl AsRef<Path>) -> Result<Rig, RigError> {
        let path = path.as_ref();
        let text = ocellus_files::read_bounded(path, ocellus_files::MAX_CONFIG_BYTES).map_err(
            |source| RigError::Read {
                file: path.to_owned(),
                source,
            },
        )?;
        Self::from_toml_str(&text, path)
    }

    /// Parses and validates the text of a rig file; `path` names it in errors and anchors
    /// the relative paths (calibration, recordings).
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Rig, RigError> {
        let file: RigFile = toml::from_str(text).map_err(|e| RigError::Parse {
            file: path.to_owned(),
            message: ocellus_files::excerpt(e.to_string().trim_end(), ocellus_files::EXCERPT_CHARS),
        })?;
        let calibration_path = parent_dir(path).join(&file.calibration);
        let calibration =
            Calibration::load(&calibration_path).map_err(|source| RigError::Calibration {
                file: path.to_owned(),
                source: Box::new(source),
            })?;
        let rig = Rig {
            path: path.to_owned(),
            file,
            calibration_path,
            calibration,
        };
        rig.validate()?;
        Ok(rig)
    }

    fn invalid(
        &self,
        field: impl Into<String>,
        value: impl ToString,
        reason: impl Into<String>,
    ) -> RigError {
        RigError::Invalid {
            file: self.path.clone(),
            field: field.into(),
            value: ocellus_files::excerpt(&value.to_string(), ocellus_files::EXCERPT_CHARS),
            // A reason may quote the value too (an invalid service name).
            reason: ocellus_files::excerpt(&reason.into(), 4 * ocellus_files::EXCERPT_CHARS),
        }
    }

    fn validate(&self) -> Result<(), RigError> {
        let f = &self.file;
        if let Err(e) = frames_service_name(&f.name, "camera") {
            return Err(self.invalid("name", format!("{:?}", f.name), e.to_string()));
        }
        let rate = f.trigger.rate_hz;
        if !(rate.is_finite() && rate > 0.0 && rate <= MAX_RATE_HZ) {
            return Err(self.invalid("trigger.rate_hz", rate, "must be in (0, 10000] Hz"));
        }
        let period_ns = self.period_ns();
        if f.exposure.exposure_us == 0 || u64::from(f.exposure.exposure_us) * 1000 >= period_ns {
            return Err(self.invalid(
                "exposure.exposure_us",
                f.exposure.exposure_us,
                format!("must be positive and shorter than the trigger period ({period_ns} ns)"),
            ));
        }
        if let Err(e) = f.detection.detector_config().validate() {
            let (field, value, reason) = detection_error(&f.detection, &e);
            return Err(self.invalid(field, value, reason));
        }
        if let Some(prefix) = &f.transport.prefix
            && config_with_prefix(prefix).is_err()
        {
            return Err(self.invalid(
                "transport.prefix",
                format!("{prefix:?}"),
                "not a valid iceoryx2 file-name prefix",
            ));
        }
        // The sim scene's provider is the world's service, checked with `[sim]` below.
        if let Err(e) = f.scene.provider() {
            return Err(self.invalid("scene", "", e.to_string()));
        }
        match (&f.scene, &f.sim) {
            (SceneSettings::Sim, None) => {
                return Err(self.invalid(
                    "scene.kind",
                    "\"sim\"",
                    "a sim scene needs a [sim] section with the world's entities",
                ));
            }
            (_, Some(sim)) => {
                if let Err((field, reason)) = sim.validate() {
                    return Err(self.invalid(field, "", reason));
                }
            }
            _ => {}
        }
        for (field, value) in [
            ("fusion.max_error_px", f.fusion.max_error_px),
            ("fusion.epipolar_gate_px", f.fusion.epipolar_gate_px),
        ] {
            if let Some(v) = value
                && !(v.is_finite() && v > 0.0 && v <= 1000.0)
            {
                return Err(self.invalid(
                    field,
                    v,
                    "must be a positive number of pixels (at most 1000)",
                ));
            }
        }
        if !(1..=1000).contains(&f.fusion.full_sweep_every) {
            return Err(self.invalid(
                "fusion.full_sweep_every",
                f.fusion.full_sweep_every,
                "must be 1 to 1000 frame sets",
            ));
        }
        if let Some(v) = &f.fusion.volume
            && let Err((axis, reason)) = v.validate()
        {
            return Err(self.invalid(
                format!("fusion.volume[{}]", ["x", "y", "z"][axis]),
                format!("min_m {} max_m {}", v.min_m[axis], v.max_m[axis]),
                reason,
            ));
        }
        if f.fusion.min_cameras < 2 {
            return Err(self.invalid(
                "fusion.min_cameras",
                f.fusion.min_cameras,
                "must be at least 2 (a triangulation needs two views)",
            ));
        }
        let mut bodies = HashSet::new();
        for (i, body) in f.rigid_bodies.iter().enumerate() {
            if !bodies.insert(body.name.as_str()) || body.name.is_empty() {
                return Err(self.invalid(
                    format!("rigid_bodies[{i}].name"),
                    format!("{:?}", body.name),
                    "must be non-empty and unique",
                ));
            }
            if body.markers_m.len() < 3 || body.markers_m.iter().flatten().any(|v| !v.is_finite()) {
                return Err(self.invalid(
                    format!("rigid_bodies[{i}].markers_m"),
                    format!("{:?}", body.markers_m),
                    "needs at least 3 markers with finite coordinates",
                ));
            }
        }
        if let Some(servo) = &f.servo
            && let Err(e) = servo.validate(f)
        {
            return Err(self.invalid(e.field, e.value, e.reason));
        }
        if let Err(e) = f.realtime.validate() {
            return Err(self.invalid(e.field, e.value, e.reason));
        }
        let body_names: Vec<&str> = f.rigid_bodies.iter().map(|b| b.name.as_str()).collect();
        if let Err(e) = outputs::validate(&f.outputs, &body_names) {
            return Err(self.invalid(e.field, e.value, e.reason));
        }
        let output_names: Vec<&str> = f.outputs.iter().map(|o| o.name()).collect();
        if let Err(e) = vehicles::validate(
            &f.vehicles,
            &body_names,
            &output_names,
            f.fusion.volume.as_ref(),
        ) {
            return Err(self.invalid(e.field, e.value, e.reason));
        }
        if f.cameras.is_empty() {
            return Err(self.invalid("cameras", "[]", "a rig needs at least one camera"));
        }
        let mut names = HashSet::new();
        for (i, cam) in f.cameras.iter().enumerate() {
            self.validate_camera(i, cam, period_ns)?;
            if !names.insert(cam.name.as_str()) {
                return Err(self.invalid(
                    format!("cameras[{i}].name"),
                    format!("{:?}", cam.name),
                    "appears twice",
                ));
            }
        }
        Ok(())
    }

    fn validate_camera(
        &self,
        i: usize,
        cam: &CameraSettings,
        period_ns: u64,
    ) -> Result<(), RigError> {
        if let Err(e) = frames_service_name(&self.file.name, &cam.name) {
            return Err(self.invalid(
                format!("cameras[{i}].name"),
                format!("{:?}", cam.name),
                e.to_string(),
            ));
        }
        if self.calibration.camera(&cam.name).is_none() {
            return Err(self.invalid(
                format!("cameras[{i}].name"),
                format!("{:?}", cam.name),
                format!(
                    "not in the calibration file {} (it has: {})",
                    self.calibration_path.display(),
                    self.calibration
                        .cameras
                        .iter()
                        .map(|c| c.name())
                        .collect::<Vec<_>>()
                        .join(", ")
                ),
            ));
        }
        if cam.masks.len() > ocellus_capture::detect::MAX_MASK_RECTS {
            return Err(self.invalid(
                format!("cameras[{i}].masks"),
                cam.masks.len(),
                format!(
                    "at most {} rectangles per camera",
                    ocellus_capture::detect::MAX_MASK_RECTS
                ),
            ));
        }
        if let Some((_, model)) = self.calibration.camera(&cam.name) {
            let (w, h) = model.size();
            for (k, &[x0, y0, x1, y1]) in cam.masks.iter().enumerate() {
                if !(x0 < x1 && x1 <= w && y0 < y1 && y1 <= h) {
                    return Err(self.invalid(
                        format!("cameras[{i}].masks[{k}]"),
                        format!("[{x0}, {y0}, {x1}, {y1}]"),
                        format!(
                            "a mask is [x0, y0, x1, y1] with x0 < x1 <= {w} and y0 < y1 <= {h} \
                             (camera `{}` is {w}x{h} in the calibration)",
                            cam.name
                        ),
                    ));
                }
            }
        }
        if u128::from(cam.offset_us.unsigned_abs()) * 1000 >= u128::from(period_ns) {
            return Err(self.invalid(
                format!("cameras[{i}].offset_us"),
                cam.offset_us,
                format!("|offset| must be shorter than the trigger period ({period_ns} ns)"),
            ));
        }
        if let Some(e) = cam.exposure_us
            && (e == 0 || u64::from(e) * 1000 >= period_ns)
        {
            return Err(self.invalid(
                format!("cameras[{i}].exposure_us"),
                e,
                format!("must be positive and shorter than the trigger period ({period_ns} ns)"),
            ));
        }
        match &cam.source {
            SourceSettings::Synthetic(s) => {
                if s.render.motion_blur.exposure_ns != MotionBlurSettings::default().exposure_ns {
                    return Err(self.invalid(
                        format!("cameras[{i}].source.render.motion_blur.exposure_ns"),
                        s.render.motion_blur.exposure_ns,
                        "set the exposure with `exposure_us` (of the camera or [exposure]); \
                         the renderer takes it from there",
                    ));
                }
                if let Err(e) = s.render.validate() {
                    return Err(self.invalid(
                        format!("cameras[{i}].source.render"),
                        "",
                        e.to_string(),
                    ));
                }
                if s.readout_latency_us > MAX_READOUT_LATENCY_US {
                    return Err(self.invalid(
                        format!("cameras[{i}].source.readout_latency_us"),
                        s.readout_latency_us,
                        "must be at most 1 000 000 µs",
                    ));
                }
            }
            SourceSettings::Replay(r) => {
                if r.path.as_os_str().is_empty() {
                    return Err(self.invalid(
                        format!("cameras[{i}].source.path"),
                        "\"\"",
                        "is empty",
                    ));
                }
            }
            SourceSettings::V4l2(_) => {}
            SourceSettings::Genicam(g) => {
                g.validate(&cam.name)
                    .map_err(|e| self.invalid(format!("cameras[{i}].source"), &g.device, e))?;
            }
        }
        Ok(())
    }

    /// The rig file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The rig file's settings.
    pub fn file(&self) -> &RigFile {
        &self.file
    }

    /// Rig name.
    pub fn name(&self) -> &str {
        &self.file.name
    }

    /// The calibration.
    pub fn calibration(&self) -> &Calibration {
        &self.calibration
    }

    /// Where the calibration was read from.
    pub fn calibration_path(&self) -> &Path {
        &self.calibration_path
    }

    /// A path of the rig file (a recording) resolved against the rig file's directory.
    pub fn resolve(&self, path: &Path) -> PathBuf {
        parent_dir(&self.path).join(path)
    }

    /// The iceoryx2 configuration of the rig's services: its `transport.prefix`, or
    /// `override_prefix` (a per-run domain); iceoryx2's defaults otherwise.
    pub fn iceoryx_config(
        &self,
        override_prefix: Option<&str>,
    ) -> Result<iceoryx2::config::Config, ocellus_capture::transport::TransportError> {
        match override_prefix.or(self.file.transport.prefix.as_deref()) {
            Some(prefix) => config_with_prefix(prefix),
            None => Ok(iceoryx2::config::Config::default()),
        }
    }

    /// The rig's rigid bodies with their tracker IDs: 1, 2, … in file order (the IDs in
    /// the `tracks` message and in recordings).
    pub fn rigid_bodies(&self) -> impl Iterator<Item = (u32, &RigidBodySettings)> {
        (1u32..).zip(&self.file.rigid_bodies)
    }

    /// The tracker ID of the rigid body named `name` ([`Rig::rigid_bodies`]).
    pub fn rigid_body_id(&self, name: &str) -> Option<u32> {
        self.rigid_bodies()
            .find(|(_, b)| b.name == name)
            .map(|(id, _)| id)
    }

    /// Trigger period, ns (rate validated, so at least 100 µs).
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.file.trigger.rate_hz).round() as u64
    }

    /// The rig's camera names in rig-file order.
    pub fn camera_names(&self) -> impl Iterator<Item = &str> {
        self.file.cameras.iter().map(|c| c.name.as_str())
    }

    /// The camera named `name`.
    pub fn camera(&self, name: &str) -> Result<RigCamera<'_>, RigError> {
        let settings = self
            .file
            .cameras
            .iter()
            .find(|c| c.name == name)
            .ok_or_else(|| RigError::UnknownCamera {
                file: self.path.clone(),
                camera: name.to_owned(),
                known: self.camera_names().collect::<Vec<_>>().join(", "),
            })?;
        // Validated: every rig camera is in the calibration.
        let (index, model) =
            self.calibration
                .camera(name)
                .ok_or_else(|| RigError::UnknownCamera {
                    file: self.calibration_path.clone(),
                    camera: name.to_owned(),
                    known: String::new(),
                })?;
        let exposure_us = settings
            .exposure_us
            .unwrap_or(self.file.exposure.exposure_us);
        Ok(RigCamera {
            index,
            model,
            settings,
            exposure_ns: u64::from(exposure_us) * 1000,
        })
    }

    /// The trigger schedule of a camera: trigger 0 at CLOCK_MONOTONIC 0, so every process
    /// of the machine derives the same grid.
    pub fn schedule(&self, camera: &RigCamera<'_>) -> TriggerSchedule {
        TriggerSchedule {
            period_ns: self.period_ns(),
            offset_ns: camera.settings.offset_us.saturating_mul(1000),
            start_ns: 0,
        }
    }
}

impl RigCamera<'_> {
    /// Render settings of a synthetic camera, with the exposure filled in; `None` for
    /// other sources.
    pub fn render_settings(&self) -> Option<RenderSettings> {
        match &self.settings.source {
            SourceSettings::Synthetic(s) => {
                let mut r = s.render;
                r.motion_blur.exposure_ns = self.exposure_ns;
                Some(r)
            }
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn example_dir() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/rigs/synthetic4")
    }

    fn rig_from(text: &str) -> Result<Rig, RigError> {
        Rig::from_toml_str(text, &example_dir().join("test-rig.toml"))
    }

    const MINIMAL: &str = r#"
name = "t"
calibration = "calibration.toml"
[[cameras]]
name = "cam_a"
source = { kind = "synthetic" }
"#;

    #[test]
    fn example_rig_loads() {
        let rig = Rig::load(example_dir().join("rig.toml")).unwrap();
        assert_eq!(rig.name(), "synthetic4");
        assert_eq!(rig.camera_names().count(), 4);
        let cam = rig.camera("cam_b").unwrap();
        assert_eq!(cam.index, 1);
        assert_eq!(rig.period_ns(), 10_000_000);
        let s = rig.schedule(&cam);
        assert_eq!(s.start_ns, 0);
        assert_eq!(s.offset_ns, 250_000);
        assert!(cam.render_settings().is_some());
    }

    #[test]
    fn the_complete_example_of_docs_rig_md_is_valid() {
        let doc =
            std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("../docs/RIG.md"))
                .unwrap();
        let start = doc.find("```toml\n").unwrap() + "```toml\n".len();
        let end = start + doc[start..].find("```").unwrap();
        let rig = rig_from(&doc[start..end]).unwrap();
        assert_eq!(rig.camera_names().count(), 3);
        assert_eq!(rig.file().rigid_bodies.len(), 2);
        // The [servo] example spells out the defaults.
        let servo = rig.file().servo.as_ref().unwrap();
        assert_eq!(servo.gains, crate::rig::servo::GainSettings::default());
        assert!(servo.target_in_workspace);
        assert_eq!(servo.max_age_frames, 3);
        let crate::rig::servo::ActuatorSettings::Grbl(g) = &servo.actuator else {
            panic!("the example's actuator is grbl");
        };
        assert_eq!(g.link, ocellus_control::grbl::GrblConfig::default());
        let defaults: crate::rig::servo::GrblActuatorSettings =
            toml::from_str("port = \"/dev/ttyUSB0\"").unwrap();
        assert_eq!(g, &defaults);
        assert_eq!(
            rig.file().detection.detector_config(),
            DetectorConfig::default()
        );
    }

    #[test]
    fn minimal_rig_takes_defaults() {
        let rig = rig_from(MINIMAL).unwrap();
        assert_eq!(rig.file().trigger.rate_hz, 100.0);
        assert_eq!(rig.file().scene, SceneSettings::Demo);
        let cam = rig.camera("cam_a").unwrap();
        assert_eq!(cam.exposure_ns, 1_000_000);
        assert_eq!(
            cam.render_settings().unwrap().motion_blur.exposure_ns,
            1_000_000
        );
        assert_eq!(
            rig.file().detection.detector_config(),
            DetectorConfig::default()
        );
    }

    #[test]
    fn unknown_keys_are_errors_naming_the_key() {
        let text = MINIMAL.replace("name = \"t\"", "name = \"t\"\nrate = 3");
        let e = rig_from(&text).unwrap_err().to_string();
        assert!(e.contains("test-rig.toml") && e.contains("rate"), "{e}");
        let text = MINIMAL.replace("kind = \"synthetic\"", "kind = \"synthetic\", nois = 1");
        let e = rig_from(&text).unwrap_err().to_string();
        assert!(e.contains("nois"), "{e}");
        let text = MINIMAL.replace("kind = \"synthetic\"", "kind = \"webcam\"");
        let e = rig_from(&text).unwrap_err().to_string();
        assert!(e.contains("webcam"), "{e}");
    }

    #[test]
    fn the_tracking_volume_is_read_and_a_bad_one_names_its_axis() {
        let text = MINIMAL.replace(
            "[[cameras]]",
            "[fusion.volume]\nmin_m = [-1.0, -2.0, 0.0]\nmax_m = [1.0, 2.0, 2.5]\n[[cameras]]",
        );
        let rig = rig_from(&text).unwrap();
        let v = rig.file().fusion.volume.unwrap().tracking_volume();
        assert_eq!(
            (v.min, v.max),
            (Point3::new(-1.0, -2.0, 0.0), Point3::new(1.0, 2.0, 2.5))
        );
        assert!(!v.contains(&Point3::new(-2.2, 1.3, 0.4)));
        for (min, max, axis) in [
            ("[-1.0, 2.0, 0.0]", "[1.0, 2.0, 2.5]", "y"),
            ("[-1.0, -2.0, nan]", "[1.0, 2.0, 2.5]", "z"),
            ("[-1.0, -2.0, 0.0]", "[inf, 2.0, 2.5]", "x"),
        ] {
            let text = MINIMAL.replace(
                "[[cameras]]",
                &format!("[fusion.volume]\nmin_m = {min}\nmax_m = {max}\n[[cameras]]"),
            );
            let e = rig_from(&text).unwrap_err();
            assert!(
                matches!(&e, RigError::Invalid { field, .. } if *field == format!("fusion.volume[{axis}]")),
                "{e}"
            );
        }
        assert!(rig_from(MINIMAL).unwrap().file().fusion.volume.is_none());
    }

    #[test]
    fn bad_values_name_file_field_and_value() {
        let text = format!("{MINIMAL}offset_us = 20000\n");
        let e = rig_from(&text).unwrap_err();
        assert!(
            matches!(&e, RigError::Invalid { field, value, .. } if field == "cameras[0].offset_us" && value == "20000"),
            "{e}"
        );
        assert!(e.to_string().contains("test-rig.toml"));
        let text = MINIMAL.replace("cam_a", "cam_z");
        let e = rig_from(&text).unwrap_err().to_string();
        assert!(
            e.contains("cameras[0].name") && e.contains("cam_z") && e.contains("cam_a"),
            "{e}"
        );
        let text = MINIMAL.replace("name = \"t\"", "name = \"a/b\"");
        assert!(matches!(rig_from(&text), Err(RigError::Invalid { field, .. }) if field == "name"));
        let text = format!("{MINIMAL}[trigger]\nrate_hz = -1.0\n");
        assert!(
            matches!(rig_from(&text), Err(RigError::Invalid { field, .. }) if field == "trigger.rate_hz")
        );
        let text = MINIMAL.replace(
            "kind = \"synthetic\"",
            "kind = \"synthetic\", render = { noise_sigma = 100.0 }",
        );
        let e = rig_from(&text).unwrap_err().to_string();
        assert!(
            e.contains("cameras[0].source.render") && e.contains("noise_sigma"),
            "{e}"
        );
        let text = format!(
            "{MINIMAL}[[cameras]]\nname = \"cam_a\"\nsource = {{ kind = \"synthetic\" }}\n"
        );
        let e = rig_from(&text).unwrap_err().to_string();
        assert!(e.contains("cameras[1].name") && e.contains("twice"), "{e}");
    }

    #[test]
    fn errors_name_the_field_not_a_debug_dump_and_cut_long_values() {
        // Was `detection = DetectionSettings { mode: Bright, threshold: 0, … }`.
        let text = format!("{MINIMAL}[detection]\nthreshold = 0\n");
        let e = rig_from(&text).unwrap_err().to_string();
        assert!(
            e.ends_with("test-rig.toml: detection.threshold = 0: must be in 1..=254"),
            "{e}"
        );
        let text = format!("{MINIMAL}[detection]\nmin_area = 50\nmax_area = 10\n");
        let e = rig_from(&text).unwrap_err().to_string();
        assert!(e.contains("detection.min_area = 50: must be"), "{e}");
        assert!(!e.contains("DetectionSettings"), "{e}");
        // No empty `= :` when there is no single value to show.
        let text = "name = \"t\"\ncalibration = \"calibration.toml\"\n[scene]\nkind = \"sim\"\n";
        let e = rig_from(text).unwrap_err().to_string();
        assert!(!e.contains(" = :"), "{e}");
        // A 30 MB value is not echoed whole (it was, by the parser's message).
        let long = "x".repeat(30_000_000);
        let text = MINIMAL.replace(
            "name = \"t\"",
            &format!("name = \"t\"\nnonsense = \"{long}\""),
        );
        let e = rig_from(&text).unwrap_err().to_string();
        assert!(e.len() < 2_000, "{} bytes of error", e.len());
        let text = MINIMAL.replace("name = \"t\"", &format!("name = \"{long}\""));
        let e = rig_from(&text).unwrap_err().to_string();
        assert!(
            e.len() < 2_000 && e.contains("bytes)"),
            "{} bytes of error",
            e.len()
        );
    }

    #[test]
    fn an_endless_calibration_file_is_refused_not_read_until_memory_runs_out() {
        let text = MINIMAL.replace("calibration.toml", "/dev/zero");
        let e = rig_from(&text).unwrap_err().to_string();
        assert!(
            e.contains("/dev/zero") && e.contains("longer than 4 MiB"),
            "{e}"
        );
    }

    #[test]
    fn missing_calibration_and_unknown_camera_are_clear() {
        let text = MINIMAL.replace("calibration.toml", "nope.toml");
        let e = rig_from(&text).unwrap_err().to_string();
        assert!(e.contains("nope.toml"), "{e}");
        let rig = rig_from(MINIMAL).unwrap();
        let e = rig.camera("cam_q").unwrap_err().to_string();
        assert!(e.contains("cam_q") && e.contains("cam_a"), "{e}");
    }

    #[test]
    fn v4l2_and_replay_sources_parse() {
        let text = r#"
name = "t"
calibration = "calibration.toml"
[[cameras]]
name = "cam_a"
[cameras.source]
kind = "v4l2"
device = "/dev/video0"
format = "GREY"
[[cameras]]
name = "cam_b"
source = { kind = "replay", path = "rec/cam_b.ocrec", speed = "max" }
"#;
        let rig = rig_from(text).unwrap();
        let SourceSettings::V4l2(t) = &rig.camera("cam_a").unwrap().settings.source else {
            panic!("not v4l2")
        };
        assert_eq!(
            t.get("device").and_then(|v| v.as_str()),
            Some("/dev/video0")
        );
        assert!(!t.contains_key("kind"));
        let SourceSettings::Replay(r) = &rig.camera("cam_b").unwrap().settings.source else {
            panic!("not replay")
        };
        assert_eq!(r.speed, ReplaySpeedSetting::Max);
        assert_eq!(r.stamps, ReplayStampsSetting::Rebase);
        assert_eq!(rig.resolve(&r.path), example_dir().join("rec/cam_b.ocrec"));
    }
}

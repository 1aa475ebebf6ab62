//! Tracker settings and rigid-body definitions as read from the rig file, validated once
//! by [`super::Tracker::new`].
//!
//! Lengths are in the calibration file's unit (metres in the shipped rigs); the defaults
//! below assume metres. Times are `u64` nanoseconds of the frame (mid-exposure) clock.

use serde::Deserialize;

use super::error::TrackerError;
use super::rigid_body::MAX_BODY_MARKERS;

/// Point-tracking and rigid-body settings (`[tracker]` in the rig file).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrackerConfig {
    /// Spectral density `q` of the white-noise acceleration driving the constant-velocity
    /// model, unit²/s³ (per axis). The RMS acceleration it stands for over a frame period
    /// `dt` is `√(q / dt)`: 1 m²/s³ ≙ 10 m/s² at 100 Hz, a marker on a moving hand or a
    /// small quadrotor manoeuvring hard.
    pub acceleration_psd: f64,
    /// Per-axis standard deviation of a triangulated point, unit. 0.5 mm: a 0.3 px
    /// detector on 640×480 cameras ~2.5 m from the volume.
    pub measurement_sigma: f64,
    /// When set, a point whose triangulation RMS reprojection error `rms_px` exceeds this
    /// many pixels gets `measurement_sigma · rms_px / reference_rms_px` instead (the
    /// triangulation's own error inflates its noise; it never shrinks it). 1 px: well above
    /// the detector's noise, so only degraded points are inflated.
    pub reference_rms_px: Option<f64>,
    /// Standard deviation of the velocity of a newly seen marker, unit/s. 2 m/s covers a
    /// walking subject and a hovering drone; the second sighting then gates within
    /// ~`4 · 2 m/s · dt` (8 cm at 100 Hz).
    pub initial_velocity_sigma: f64,
    /// Gate on the squared Mahalanobis distance (3 degrees of freedom) between a point and
    /// a track's prediction. 16.27: the χ²₃ 99.9 % quantile.
    pub gate_chi2: f64,
    /// `M` of the M-of-N confirmation: a tentative track gets an ID once it was seen in
    /// `M` of its first `N` frames. 2 (of 3): one sighting may be a ghost, two in a row
    /// rarely are, and the ID costs only one frame of latency.
    pub confirm_hits: u8,
    /// `N` of the M-of-N confirmation (≤ 8). A tentative track not confirmed within `N`
    /// frames is dropped.
    pub confirm_window: u8,
    /// Longest a confirmed track coasts on its prediction without a measurement before it
    /// is deleted, ns, however few frames arrived meanwhile. A point that reappears within
    /// this time (and [`Self::max_coast_frames`]) inside the (growing) gate keeps its ID.
    /// 250 ms: a marker passing behind a limb or a rotor arm while the frame sets also
    /// stall (live runs see 20–90 ms without a frame set).
    pub max_coast_ns: u64,
    /// Most frames in a row a confirmed track may miss before it is deleted. Counted in
    /// frames that arrived, so a stall of the frame-set stream (no frames at all) does not
    /// use it up. 10: 100 ms of frames at 100 Hz.
    pub max_coast_frames: u32,
    /// Closest two distinct markers can be, unit (centre to centre; physical markers are
    /// at least this big). A point within it of a confirmed track that got no point in the
    /// gate is that track's (biased) measurement, fused into its position with the
    /// variance inflated to the gate; a point within it of another track is a duplicate
    /// and starts no track, and a tentative track within it of a measured confirmed one
    /// is not confirmed; a track that just lost its point (≤ 3 frames) within twice it of
    /// a measured track is merged with it, the older ID surviving. 10 mm.
    pub min_marker_separation: f64,
    /// Gate on the squared Mahalanobis distance (2 degrees of freedom) between a confirmed
    /// track's prediction and the ray of a detection no 3-D point used, for single-view
    /// support (the track got no point this frame). 13.82: the χ²₂ 99.9 % quantile.
    pub ray_gate_chi2: f64,
    /// Detector noise for single-view (ray) updates, pixels: the variance across a ray
    /// is `(ray_sigma_px · depth / f)²`. 0.5 px: a blob centroid's noise plus the bias of
    /// a blob half-merged with another.
    pub ray_sigma_px: f64,
    /// A detection within this many pixels of another track's predicted projection gives
    /// no single-view ray: it may be the merged blob of both markers, whose ray passes
    /// between them. 8 px: two blobs of a few pixels' radius merge closer than that.
    pub ray_exclusion_px: f64,
    /// Most frames in a row a confirmed track may be measured by rays alone (one camera,
    /// or cameras whose views made no 3-D point) before it is deleted; 0 disables
    /// single-view support. Along the ray its depth is only predicted, so this bounds the
    /// depth drift. 50: 0.5 s at 100 Hz — a marker hidden by another in one of two
    /// cameras keeps its ID through the crossing.
    pub max_single_view_frames: u32,
    /// Report tentative tracks (ID 0, flagged [`super::PointFlags::TENTATIVE`]).
    pub report_tentative: bool,
    /// Rigid-body settings.
    pub bodies: BodySettings,
}

impl Default for TrackerConfig {
    fn default() -> Self {
        TrackerConfig {
            acceleration_psd: 1.0,
            measurement_sigma: 5e-4,
            reference_rms_px: Some(1.0),
            initial_velocity_sigma: 2.0,
            gate_chi2: 16.27,
            confirm_hits: 2,
            confirm_window: 3,
            max_coast_ns: 250_000_000,
            max_coast_frames: 10,
            min_marker_separation: 1e-2,
            ray_gate_chi2: 13.82,
            ray_sigma_px: 0.5,
            ray_exclusion_px: 8.0,
            max_single_view_frames: 50,
            report_tentative: false,
            bodies: BodySettings::default(),
        }
    }
}

/// Rigid-body labelling, pose filtering and ray-fallback settings (`[tracker.bodies]`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BodySettings {
    /// Acceleration spectral density of the body-origin filter, unit²/s³ (see
    /// [`TrackerConfig::acceleration_psd`]). 0.3 m²/s³ ≙ 5.5 m/s² RMS at 100 Hz: a body is
    /// heavier than a loose marker, and a smoother velocity is what keeps the one-camera
    /// ray fallback's depth (which comes from the prediction) within a few mm.
    pub acceleration_psd: f64,
    /// Largest difference between a measured and a model inter-marker distance for a
    /// labelling to be consistent, unit. 3 mm: ~4σ of the difference of two 0.5 mm points.
    pub distance_tolerance: f64,
    /// Radius around a predicted marker position in which the nearest point is taken when
    /// the body was tracked in the previous frame, unit. 1 cm.
    pub seed_gate: f64,
    /// Largest Kabsch (or ray-fallback) RMS residual for a pose to be accepted, unit. 3 mm.
    pub max_residual: f64,
    /// Fewest labelled 3-D markers for a Kabsch pose (≥ 3: fewer leave a rotation free).
    pub min_markers: usize,
    /// Interpretation-tree nodes visited at most per body per frame in the full search;
    /// the best labelling found so far is used when the budget runs out. 20 000 covers a
    /// 16-marker body among ~60 points with the distance pruning.
    pub max_search_nodes: usize,
    /// Orientation gain `α` ∈ (0, 1] of the α-β orientation filter: the fraction of the
    /// rotation innovation applied. 0.7: most of the measurement, a little smoothing.
    pub orientation_gain: f64,
    /// Angular-rate gain `β` ∈ [0, 1) of the α-β orientation filter: `ω += β · δ / dt`.
    /// 0.3: the rate follows a change of spin within a few frames.
    pub angular_rate_gain: f64,
    /// Ray fallback settings.
    pub fallback: FallbackSettings,
}

impl Default for BodySettings {
    fn default() -> Self {
        BodySettings {
            acceleration_psd: 0.3,
            distance_tolerance: 3e-3,
            seed_gate: 1e-2,
            max_residual: 3e-3,
            min_markers: 3,
            max_search_nodes: 20_000,
            orientation_gain: 0.7,
            angular_rate_gain: 0.3,
            fallback: FallbackSettings::default(),
        }
    }
}

/// Settings of the ray-based (PnP-from-prediction) fallback (`[tracker.bodies.fallback]`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FallbackSettings {
    /// Use the fallback at all.
    pub enabled: bool,
    /// Search radius around a marker's predicted projection for its 2-D detection, pixels.
    /// 8 px: a 1 cm prediction error at 1.5 m seen with f = 600 px is 4 px.
    pub gate_px: f64,
    /// Detector noise, pixels (weights the ray residuals). 0.3 px.
    pub sigma_px: f64,
    /// Standard deviation of the predicted orientation used as a prior, radians. 0.02 rad
    /// (~1°): the α-β prediction over one frame of a body turning at a few rad/s.
    pub prior_sigma_rad: f64,
    /// Fewest distinct body markers seen (as 3-D points or in any camera) for a fallback
    /// pose. 2: with the prior, two markers pin position and two rotation axes.
    pub min_markers: usize,
    /// Gauss–Newton (Levenberg–Marquardt) iterations at most. 10.
    pub max_iterations: usize,
}

impl Default for FallbackSettings {
    fn default() -> Self {
        FallbackSettings {
            enabled: true,
            gate_px: 8.0,
            sigma_px: 0.3,
            prior_sigma_rad: 0.02,
            min_markers: 2,
            max_iterations: 10,
        }
    }
}

/// A rigid body as defined in the rig file (`[[rigid_body]]`).
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigidBodyConfig {
    /// Caller-chosen ID, unique within the rig.
    pub id: u32,
    /// Human-readable name, unique within the rig.
    pub name: String,
    /// Marker positions in the body frame, unit (3 to [`MAX_BODY_MARKERS`]). The body's
    /// origin is the origin of these coordinates, and the reported pose maps them to the
    /// world: `p_world = r_world_body · p_body + t_world_body`.
    pub markers: Vec<[f64; 3]>,
}

fn positive(field: &'static str, value: f64) -> Result<(), TrackerError> {
    if !(value > 0.0) || !value.is_finite() {
        return Err(TrackerError::InvalidConfig {
            field,
            value,
            reason: "must be finite and positive",
        });
    }
    Ok(())
}

fn in_range(field: &'static str, value: f64, lo: f64, hi: f64) -> Result<(), TrackerError> {
    if !(value >= lo && value <= hi) {
        return Err(TrackerError::InvalidConfig {
            field,
            value,
            reason: "out of range",
        });
    }
    Ok(())
}

impl TrackerConfig {
    /// Checks every field; called once by [`super::Tracker::new`].
    pub fn validate(&self) -> Result<(), TrackerError> {
        positive("acceleration_psd", self.acceleration_psd)?;
        positive("measurement_sigma", self.measurement_sigma)?;
        if let Some(r) = self.reference_rms_px {
            positive("reference_rms_px", r)?;
        }
        positive("initial_velocity_sigma", self.initial_velocity_sigma)?;
        positive("gate_chi2", self.gate_chi2)?;
        in_range("confirm_window", f64::from(self.confirm_window), 1.0, 8.0)?;
        in_range(
            "confirm_hits",
            f64::from(self.confirm_hits),
            1.0,
            f64::from(self.confirm_window),
        )?;
        if self.max_coast_ns == 0 {
            return Err(TrackerError::InvalidConfig {
                field: "max_coast_ns",
                value: 0.0,
                reason: "must be positive",
            });
        }
        in_range(
            "max_coast_frames",
            f64::from(self.max_coast_frames),
            1.0,
            1e6,
        )?;
        positive("min_marker_separation", self.min_marker_separation)?;
        positive("ray_gate_chi2", self.ray_gate_chi2)?;
        positive("ray_sigma_px", self.ray_sigma_px)?;
        positive("ray_exclusion_px", self.ray_exclusion_px)?;
        in_range(
            "max_single_view_frames",
            f64::from(self.max_single_view_frames),
            0.0,
            1e6,
        )?;
        let b = &self.bodies;
        positive("bodies.acceleration_psd", b.acceleration_psd)?;
        positive("bodies.distance_tolerance", b.distance_tolerance)?;
        positive("bodies.seed_gate", b.seed_gate)?;
        positive("bodies.max_residual", b.max_residual)?;
        in_range(
            "bodies.min_markers",
            b.min_markers as f64,
            3.0,
            MAX_BODY_MARKERS as f64,
        )?;
        in_range(
            "bodies.max_search_nodes",
            b.max_search_nodes as f64,
            1.0,
            1e9,
        )?;
        in_range("bodies.orientation_gain", b.orientation_gain, 1e-6, 1.0)?;
        in_range("bodies.angular_rate_gain", b.angular_rate_gain, 0.0, 0.999)?;
        let f = &b.fallback;
        positive("bodies.fallback.gate_px", f.gate_px)?;
        positive("bodies.fallback.sigma_px", f.sigma_px)?;
        positive("bodies.fallback.prior_sigma_rad", f.prior_sigma_rad)?;
        in_range(
            "bodies.fallback.min_markers",
            f.min_markers as f64,
            1.0,
            MAX_BODY_MARKERS as f64,
        )?;
        in_range(
            "bodies.fallback.max_iterations",
            f.max_iterations as f64,
            1.0,
            1000.0,
        )?;
        Ok(())
    }
}

//! Extrinsic calibration from a wand: two markers a known distance apart (or a single
//! marker in some samples) waved through the volume, seen by cameras with known
//! intrinsics.
//!
//! Pipeline ([`calibrate_wand`]):
//!
//! 1. Undistort every detection to normalised coordinates (the intrinsics are trusted).
//! 2. Per camera pair with at least [`WandOptions::min_pair_samples`] common samples: the
//!    essential matrix by RANSAC over both possible marker pairings of each sample
//!    ([`super::essential::ransac_essential`]), decomposed into `R, t̂`; the metric
//!    baseline from the wand: `|t| = L / median(‖X_a − X_b‖)` over the pair's unambiguous
//!    two-marker samples.
//!    A wand's two markers keep their distance: a pair whose triangulated distances
//!    spread by more than [`WandOptions::max_length_spread`] is not used, and when that
//!    leaves the cameras unconnected the input is refused as [`WandError::NotAWand`].
//! 3. The maximum spanning tree of the pair graph (weight: inlier correspondences) from
//!    the most connected camera; poses chained along it and expressed in camera 0's
//!    frame (camera 0 at the origin, looking along +Z).
//! 4. Per sample: the markers labelled consistently across cameras (epipolar cost against
//!    the cameras already labelled), triangulated (DLT), observations beyond
//!    [`WandOptions::label_gate_px`] dropped.
//! 5. Sparse bundle adjustment ([`super::bundle`]) with the Huber loss and a wand-length
//!    residual per two-marker sample, camera 0 fixed; then observations beyond
//!    [`WandOptions::outlier_gate_px`] are dropped and the adjustment runs once more.
//!    When the gates reject more than [`WandOptions::max_rejected_share`] of the labelled
//!    observations the result is refused ([`WandError::MostRejected`]): what is left fits
//!    only because the rest was thrown away.
//!
//! Bad input is a [`WandError`] that names the cameras and says what to do.

use nalgebra::{Matrix3, Point2, Point3, Vector2, Vector3};

use super::bundle::{
    BundleError, BundleObservation, BundleOptions, BundleTermination, LengthConstraint,
    bundle_adjust,
};
use super::essential::{
    AmbiguousMatch, Correspondence, RansacOptions, ransac_essential, sampson_distance,
    triangulate_pair,
};
use super::linalg::median;
use super::pose_graph::{PairEdge, chain_poses, connected_components, most_connected};
use super::projection::skew;
use crate::camera::{CameraError, CameraModel, Pose};
use crate::dlt::{DltOptions, PixelObservation, triangulate_pixels};

/// One synchronised sample: per camera (in the order of the cameras given to
/// [`calibrate_wand`]) the raw pixels of the wand markers it detected, zero, one or two,
/// unlabelled. A camera with more than two detections in a sample is ignored for that
/// sample (and counted in [`WandReport::skipped_observations`]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct WandSample {
    /// Per camera, the detected marker pixels.
    pub per_camera: Vec<Vec<Point2<f64>>>,
}

/// Default smallest number of common samples for a camera pair to be used: 20 (the
/// 8-point algorithm needs 8 correspondences; 20 samples give RANSAC a margin).
pub const DEFAULT_MIN_PAIR_SAMPLES: usize = 20;

/// Options of [`calibrate_wand`].
#[derive(Debug, Clone, PartialEq)]
pub struct WandOptions {
    /// Distance between the wand's two markers, calibration units (e.g. metres).
    pub wand_length: f64,
    /// See [`DEFAULT_MIN_PAIR_SAMPLES`].
    pub min_pair_samples: usize,
    /// RANSAC inlier threshold, pixels (converted per pair with the mean focal length).
    /// 2 px: ~10σ of a 0.2 px detector, still well below a wrong pairing.
    pub ransac_threshold_px: f64,
    /// RANSAC hypotheses and seed (the threshold there is overwritten per pair).
    pub ransac: RansacOptions,
    /// Reprojection gate for labelling and for the bundle's starting points, pixels. 10 px
    /// accepts the error of the chained linear start.
    pub label_gate_px: f64,
    /// After the first adjustment, observations with a larger reprojection error are
    /// dropped and the adjustment rerun. 2 px: 4σ at the default pixel σ of 0.5 px.
    pub outlier_gate_px: f64,
    /// The bundle adjustment's options (loss, σ, intrinsics refinement, iterations). Its
    /// `fixed_poses` is set to camera 0.
    pub bundle: BundleOptions,
    /// Largest robust relative spread (1.4826 · MAD / median) of a pair's triangulated
    /// marker distances for the pair to be used. 0.15: a 0.5 m wand at 3 m with 1 px of
    /// detection noise spreads by ~2 %; two unrelated points in a 2 m volume by ~40 %.
    pub max_length_spread: f64,
    /// Largest share of the labelled observations the gates may reject before the result
    /// is refused. 0.5: a wand recording with reflections loses a few per cent.
    pub max_rejected_share: f64,
}

impl WandOptions {
    /// Defaults for a wand of `wand_length` (calibration units).
    pub fn new(wand_length: f64) -> Self {
        WandOptions {
            wand_length,
            min_pair_samples: DEFAULT_MIN_PAIR_SAMPLES,
            ransac_threshold_px: 2.0,
            ransac: RansacOptions::default(),
            label_gate_px: 10.0,
            outlier_gate_px: 2.0,
            bundle: BundleOptions::default(),
            max_length_spread: 0.15,
            max_rejected_share: 0.5,
        }
    }
}

/// Why a wand calibration failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WandError {
    /// An option is out of range.
    #[error("wand option {field} = {value} is invalid: {reason}")]
    InvalidOption {
        /// Field name.
        field: &'static str,
        /// Its value.
        value: f64,
        /// Why.
        reason: &'static str,
    },
    /// Fewer than two cameras.
    #[error("{cameras} camera(s) given; a wand calibration needs at least 2")]
    TooFewCameras {
        /// Number of cameras.
        cameras: usize,
    },
    /// A sample lists detections for a different number of cameras.
    #[error("sample {sample} has detections for {got} cameras, expected {expected}")]
    CameraCountMismatch {
        /// Sample index.
        sample: usize,
        /// Cameras in that sample.
        got: usize,
        /// Cameras given.
        expected: usize,
    },
    /// Some cameras never (or too rarely) see the wand.
    #[error(
        "camera(s) {} see the wand in too few samples ({counts:?}; at least {required} \
         needed): check that they are connected and aimed at the volume, wave the wand \
         where they see it, or remove them from the calibration",
        cameras.join(", ")
    )]
    TooFewSamples {
        /// The cameras.
        cameras: Vec<String>,
        /// Their sample counts, in the same order.
        counts: Vec<usize>,
        /// [`WandOptions::min_pair_samples`].
        required: usize,
    },
    /// The pair graph does not connect all cameras.
    #[error(
        "the cameras form {} groups with no usable pair between them: {}; wave the wand \
         where cameras of different groups see it at the same time (pairs need at least \
         {required} common samples with a consistent epipolar geometry)",
        components.len(),
        components.iter().map(|c| format!("[{}]", c.join(", "))).collect::<Vec<_>>().join(" ")
    )]
    DisconnectedPairGraph {
        /// The groups of camera names.
        components: Vec<Vec<String>>,
        /// [`WandOptions::min_pair_samples`].
        required: usize,
        /// Every pair with its common-sample count, for the message's reader.
        pairs: Vec<PairReport>,
    },
    /// Too few samples survived to triangulate anything.
    #[error(
        "only {samples} sample(s) could be triangulated consistently; check the intrinsics \
         and the wand length, or record more samples"
    )]
    TooFewTriangulated {
        /// Samples triangulated.
        samples: usize,
    },
    /// A camera keeps no observation after labelling and gating.
    #[error(
        "camera '{camera}' keeps no consistent observation after labelling; its \
         intrinsics may be wrong or its detections not the wand's"
    )]
    CameraLost {
        /// Camera name.
        camera: String,
    },
    /// The two markers' distance is not constant: the input is not a wand's.
    #[error(
        "these are not a wand's detections: the distance between the two markers varies \
         by {:.0} % across the {samples} two-marker samples {a} and {b} both see (a wand's \
         is constant; at most {:.0} % is accepted): check that only the wand's two markers \
         are in view (no other markers, reflections or lights) and that the detections \
         come from one synchronised recording",
        100.0 * spread, 100.0 * limit
    )]
    NotAWand {
        /// First camera of the pair with the most samples among those refused.
        a: String,
        /// Second camera.
        b: String,
        /// Its unambiguous two-marker samples.
        samples: usize,
        /// Their robust relative spread of the marker distance.
        spread: f64,
        /// [`WandOptions::max_length_spread`].
        limit: f64,
    },
    /// The gates rejected most observations: what is left is not a fit of the data.
    #[error(
        "the consistency gates rejected {rejected} of {total} observations ({:.0} %; at \
         most {:.0} % is accepted): the detections do not fit one rigid rig and a wand of \
         length {wand_length}; check the intrinsics, the wand length and that only the \
         wand is in view",
        100.0 * *rejected as f64 / (*total).max(1) as f64, 100.0 * limit
    )]
    MostRejected {
        /// Observations rejected.
        rejected: usize,
        /// Labelled observations.
        total: usize,
        /// [`WandOptions::max_rejected_share`].
        limit: f64,
        /// [`WandOptions::wand_length`].
        wand_length: f64,
    },
    /// The bundle adjustment failed.
    #[error("bundle adjustment: {0}")]
    Bundle(#[from] BundleError),
    /// A camera model could not be built.
    #[error("camera '{camera}': {source}")]
    Camera {
        /// Camera name.
        camera: String,
        /// Why.
        source: CameraError,
    },
}

/// One camera pair of the pair graph.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PairReport {
    /// First camera name.
    pub a: String,
    /// Second camera name.
    pub b: String,
    /// Samples in which both cameras detected something.
    pub common_samples: usize,
    /// Samples consistent with the pair's essential matrix (0 if not estimated).
    pub inlier_samples: usize,
    /// Median Sampson error of the inliers, pixels (`None` if not estimated).
    pub median_error_px: Option<f64>,
    /// Unambiguous two-marker inlier samples triangulated for the pair's scale.
    pub length_samples: usize,
    /// Robust relative spread (1.4826 · MAD / median) of their marker distance (`None`
    /// with fewer than three); above [`WandOptions::max_length_spread`] the pair is not used.
    pub length_spread: Option<f64>,
    /// Whether the pair is an edge of the spanning tree.
    pub in_tree: bool,
}

/// The quality report of a wand calibration.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct WandReport {
    /// Camera names, in input order.
    pub cameras: Vec<String>,
    /// Per camera: RMS reprojection error after adjustment, pixels.
    pub per_camera_rms_px: Vec<Option<f64>>,
    /// Per camera: observations used in the adjustment.
    pub per_camera_observations: Vec<usize>,
    /// RMS of (reconstructed wand length − L), calibration units.
    pub wand_length_rms_error: Option<f64>,
    /// Mean reconstructed wand length, calibration units.
    pub wand_length_mean: Option<f64>,
    /// Samples triangulated and adjusted.
    pub samples_used: usize,
    /// Samples given.
    pub samples_total: usize,
    /// Every camera pair.
    pub pairs: Vec<PairReport>,
    /// The spanning tree's root camera.
    pub root_camera: String,
    /// Detections ignored: crowded (more than two in a camera) or not undistortable.
    pub skipped_observations: usize,
    /// Observations dropped by the gates (labelling and post-adjustment outliers).
    pub rejected_observations: usize,
    /// Observations labelled and offered to the gates (`rejected_observations` of them
    /// were dropped).
    pub labelled_observations: usize,
    /// Bundle iterations, both passes.
    pub iterations: usize,
    /// Why the last adjustment stopped.
    pub termination: BundleTermination,
}

/// A wand calibration's result.
#[derive(Debug, Clone, PartialEq)]
pub struct WandCalibration {
    /// The cameras with their new poses (camera 0 at the origin), intrinsics as given
    /// unless [`BundleOptions::refine_intrinsics`].
    pub cameras: Vec<CameraModel>,
    /// The adjusted wand points: per used sample, marker a and (if seen) marker b.
    pub points: Vec<Point3<f64>>,
    /// For each of `points`, the sample it came from.
    pub point_samples: Vec<usize>,
    /// The labelled observations the final adjustment used (indices into `cameras` and
    /// `points`), e.g. for residual plots or another bundle adjuster.
    pub observations: Vec<BundleObservation>,
    /// The wand-length constraints of the adjustment (pairs of `points`).
    pub lengths: Vec<LengthConstraint>,
    /// The cameras before bundle adjustment: poses chained along the spanning tree.
    pub initial_cameras: Vec<CameraModel>,
    /// The quality report.
    pub report: WandReport,
}

/// A camera index and a raw pixel.
type CameraPixel = (usize, Point2<f64>);

/// A marker's labelled observations: camera, normalised point, raw pixel.
type Track = Vec<(usize, Vector2<f64>, Point2<f64>)>;

/// Per camera, per sample: undistorted normalised points with their raw pixels.
type Normalised = Vec<Vec<Vec<(Vector2<f64>, Point2<f64>)>>>;

fn validate(
    cameras: &[CameraModel],
    samples: &[WandSample],
    opts: &WandOptions,
) -> Result<(), WandError> {
    for (field, value) in [
        ("wand_length", opts.wand_length),
        ("ransac_threshold_px", opts.ransac_threshold_px),
        ("label_gate_px", opts.label_gate_px),
        ("outlier_gate_px", opts.outlier_gate_px),
        ("max_length_spread", opts.max_length_spread),
        ("max_rejected_share", opts.max_rejected_share),
    ] {
        if !(value > 0.0 && value.is_finite()) {
            return Err(WandError::InvalidOption {
                field,
                value,
                reason: "must be finite and positive",
            });
        }
    }
    if opts.min_pair_samples < 8 {
        return Err(WandError::InvalidOption {
            field: "min_pair_samples",
            value: opts.min_pair_samples as f64,
            reason: "must be at least 8 (the 8-point algorithm's minimum)",
        });
    }
    if cameras.len() < 2 {
        return Err(WandError::TooFewCameras {
            cameras: cameras.len(),
        });
    }
    for (i, s) in samples.iter().enumerate() {
        if s.per_camera.len() != cameras.len() {
            return Err(WandError::CameraCountMismatch {
                sample: i,
                got: s.per_camera.len(),
                expected: cameras.len(),
            });
        }
    }
    Ok(())
}

fn normalise(cameras: &[CameraModel], samples: &[WandSample]) -> (Normalised, usize) {
    let mut skipped = 0;
    let mut out: Normalised = (0..cameras.len())
        .map(|_| Vec::with_capacity(samples.len()))
        .collect();
    for s in samples {
        for (c, cam) in cameras.iter().enumerate() {
            let dets = &s.per_camera[c];
            let mut v = Vec::new();
            if dets.len() > 2 {
                skipped += dets.len();
            } else {
                let ok: Option<Vec<_>> = dets
                    .iter()
                    .map(|px| cam.undistort(*px).ok().map(|n| (n, *px)))
                    .collect();
                match ok {
                    Some(pts) => v = pts,
                    None => skipped += dets.len(),
                }
            }
            out[c].push(v);
        }
    }
    (out, skipped)
}

fn ambiguous_match(
    a: &[(Vector2<f64>, Point2<f64>)],
    b: &[(Vector2<f64>, Point2<f64>)],
) -> AmbiguousMatch {
    let mut m = AmbiguousMatch::default();
    match (a.len(), b.len()) {
        (2, 2) => {
            m.options
                .push([(a[0].0, b[0].0), (a[1].0, b[1].0)].into_iter().collect());
            m.options
                .push([(a[0].0, b[1].0), (a[1].0, b[0].0)].into_iter().collect());
        }
        (2, 1) => {
            m.options.push([(a[0].0, b[0].0)].into_iter().collect());
            m.options.push([(a[1].0, b[0].0)].into_iter().collect());
        }
        (1, 2) => {
            m.options.push([(a[0].0, b[0].0)].into_iter().collect());
            m.options.push([(a[0].0, b[1].0)].into_iter().collect());
        }
        (1, 1) => m.options.push([(a[0].0, b[0].0)].into_iter().collect()),
        _ => {}
    }
    m
}

/// Estimates one pair's edge; returns the report and, if usable, the edge.
fn estimate_pair(
    a: usize,
    b: usize,
    cameras: &[CameraModel],
    norm: &Normalised,
    opts: &WandOptions,
) -> (PairReport, Option<PairEdge>) {
    let common: Vec<usize> = (0..norm[a].len())
        .filter(|&s| !norm[a][s].is_empty() && !norm[b][s].is_empty())
        .collect();
    let mut report = PairReport {
        a: cameras[a].name().to_owned(),
        b: cameras[b].name().to_owned(),
        common_samples: common.len(),
        inlier_samples: 0,
        median_error_px: None,
        length_samples: 0,
        length_spread: None,
        in_tree: false,
    };
    if common.len() < opts.min_pair_samples {
        return (report, None);
    }
    let f = 0.25
        * (cameras[a].intrinsics().fx()
            + cameras[a].intrinsics().fy()
            + cameras[b].intrinsics().fx()
            + cameras[b].intrinsics().fy());
    let matches: Vec<AmbiguousMatch> = common
        .iter()
        .map(|&s| ambiguous_match(&norm[a][s], &norm[b][s]))
        .collect();
    let ransac = RansacOptions {
        threshold: opts.ransac_threshold_px / f,
        seed: opts.ransac.seed ^ ((a as u64) << 32 | b as u64),
        ..opts.ransac
    };
    let Some(est) = ransac_essential(&matches, &ransac) else {
        return (report, None);
    };
    let inlier_samples = est.choice.iter().filter(|c| c.is_some()).count();
    report.inlier_samples = inlier_samples;
    report.median_error_px = Some(est.median_distance * f);
    if inlier_samples < opts.min_pair_samples.min(common.len()) / 2 {
        return (report, None);
    }
    // Metric baseline from unambiguous two-marker samples.
    let r = *est.pose.r_2_1.matrix();
    let t = est.pose.t_2_1.into_inner();
    let mut lengths: Vec<f64> = Vec::new();
    for (k, m) in matches.iter().enumerate() {
        let (Some(choice), false) = (est.choice[k], est.ambiguous[k]) else {
            continue;
        };
        let opt = &m.options[choice];
        if opt.len() != 2 {
            continue;
        }
        let p: Vec<Vector3<f64>> = opt
            .iter()
            .filter_map(|c: &Correspondence| triangulate_pair(&r, &t, c))
            .filter(|(p, z2)| p.z > 0.0 && *z2 > 0.0)
            .map(|(p, _)| p)
            .collect();
        if p.len() == 2 {
            lengths.push((p[0] - p[1]).norm());
        }
    }
    report.length_samples = lengths.len();
    // Three wand samples at least, so a single bad one cannot set the scale.
    if lengths.len() < 3 {
        return (report, None);
    }
    let Some(d) = median(&mut lengths).filter(|d| *d > 0.0) else {
        return (report, None);
    };
    let mut deviations: Vec<f64> = lengths.iter().map(|l| (l - d).abs()).collect();
    let spread = median(&mut deviations).map(|mad| 1.4826 * mad / d);
    report.length_spread = spread;
    if spread.is_none_or(|v| !(v <= opts.max_length_spread)) {
        return (report, None);
    }
    let edge = PairEdge {
        a,
        b,
        weight: est.inlier_correspondences as f64,
        r_b_a: r,
        t_b_a: t * (opts.wand_length / d),
    };
    (report, Some(edge))
}

/// The essential matrix from camera `l` to camera `c` of two posed cameras.
fn essential_between(l: &CameraModel, c: &CameraModel) -> Matrix3<f64> {
    let (rl, tl) = (l.pose().rotation().matrix(), l.pose().translation());
    let (rc, tc) = (c.pose().rotation().matrix(), c.pose().translation());
    let r = rc * rl.transpose();
    let t = tc - r * tl;
    skew(&t) * r
}

/// Triangulates a marker from its observations, dropping the worst until every
/// reprojection error is within `gate`; returns the point and the kept observations.
fn triangulate_gated(
    cams: &[CameraModel],
    mut obs: Vec<(usize, Point2<f64>)>,
    gate: f64,
    rejected: &mut usize,
) -> Option<(Point3<f64>, Vec<CameraPixel>)> {
    while obs.len() >= 2 {
        let views: Vec<PixelObservation<'_>> = obs
            .iter()
            .map(|(c, px)| PixelObservation {
                camera: &cams[*c],
                pixel: *px,
                weight: 1.0,
            })
            .collect();
        let Ok(Some(t)) = triangulate_pixels(&views, &DltOptions::default()) else {
            return None;
        };
        let (worst, err) = t
            .errors_px
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(i, e)| (i, *e))?;
        if err <= gate {
            return Some((t.point, obs));
        }
        obs.remove(worst);
        *rejected += 1;
    }
    None
}

struct Built {
    points: Vec<Point3<f64>>,
    point_samples: Vec<usize>,
    observations: Vec<BundleObservation>,
    lengths: Vec<LengthConstraint>,
    samples_used: usize,
}

/// Labels and triangulates every sample with the chained poses.
#[allow(clippy::needless_range_loop)] // `s` indexes every camera's list.
fn build(
    cams: &[CameraModel],
    norm: &Normalised,
    opts: &WandOptions,
    rejected: &mut usize,
) -> Built {
    let n_samples = norm.first().map_or(0, |v| v.len());
    let mut out = Built {
        points: Vec::new(),
        point_samples: Vec::new(),
        observations: Vec::new(),
        lengths: Vec::new(),
        samples_used: 0,
    };
    for s in 0..n_samples {
        // Marker tracks: per marker a list of (camera, normalised, pixel).
        let mut tracks: [Track; 2] = [Vec::new(), Vec::new()];
        let two: Vec<usize> = (0..cams.len()).filter(|&c| norm[c][s].len() == 2).collect();
        let one: Vec<usize> = (0..cams.len()).filter(|&c| norm[c][s].len() == 1).collect();
        let mut order = two.clone();
        order.extend(&one);
        let pairs_sample = !two.is_empty();
        for (k, &c) in order.iter().enumerate() {
            let pts = &norm[c][s];
            if k == 0 {
                for (m, p) in pts.iter().enumerate() {
                    tracks[m].push((c, p.0, p.1));
                }
                continue;
            }
            if !pairs_sample {
                tracks[0].push((c, pts[0].0, pts[0].1));
                continue;
            }
            // Epipolar cost of assigning pts to markers, against labelled cameras.
            let cost = |assign: &[(usize, usize)]| -> f64 {
                assign
                    .iter()
                    .map(|&(pi, marker)| {
                        tracks[marker]
                            .iter()
                            .map(|(l, nl, _)| {
                                let e = essential_between(&cams[*l], &cams[c]);
                                sampson_distance(&e, &(*nl, pts[pi].0))
                            })
                            .sum::<f64>()
                    })
                    .sum()
            };
            let options: Vec<Vec<(usize, usize)>> = if pts.len() == 2 {
                vec![vec![(0, 0), (1, 1)], vec![(0, 1), (1, 0)]]
            } else {
                vec![vec![(0, 0)], vec![(0, 1)]]
            };
            let best = options
                .iter()
                .min_by(|x, y| cost(x).total_cmp(&cost(y)))
                .cloned()
                .unwrap_or_default();
            for (pi, marker) in best {
                tracks[marker].push((c, pts[pi].0, pts[pi].1));
            }
        }
        let mut ids: [Option<usize>; 2] = [None, None];
        for (m, track) in tracks.iter().enumerate() {
            let obs: Vec<(usize, Point2<f64>)> = track.iter().map(|(c, _, px)| (*c, *px)).collect();
            let Some((p, kept)) = triangulate_gated(cams, obs, opts.label_gate_px, rejected) else {
                *rejected += track.len();
                continue;
            };
            let id = out.points.len();
            out.points.push(p);
            out.point_samples.push(s);
            for (c, px) in kept {
                out.observations.push(BundleObservation {
                    camera: c,
                    point: id,
                    pixel: px,
                });
            }
            ids[m] = Some(id);
        }
        if let [Some(a), Some(b)] = ids {
            out.lengths.push(LengthConstraint {
                a,
                b,
                length: opts.wand_length,
            });
        }
        if ids.iter().any(|i| i.is_some()) {
            out.samples_used += 1;
        }
    }
    out
}

/// Calibrates the extrinsics of `cameras` (their intrinsics are used, their poses
/// ignored) from synchronised wand samples.
pub fn calibrate_wand(
    cameras: &[CameraModel],
    samples: &[WandSample],
    opts: &WandOptions,
) -> Result<WandCalibration, WandError> {
    validate(cameras, samples, opts)?;
    let n = cameras.len();
    let (norm, skipped) = normalise(cameras, samples);

    // Cameras that (almost) never see the wand.
    let seen: Vec<usize> = norm
        .iter()
        .map(|v| v.iter().filter(|p| !p.is_empty()).count())
        .collect();
    let lacking: Vec<usize> = (0..n)
        .filter(|&c| seen[c] < opts.min_pair_samples)
        .collect();
    if !lacking.is_empty() {
        return Err(WandError::TooFewSamples {
            cameras: lacking
                .iter()
                .map(|&c| cameras[c].name().to_owned())
                .collect(),
            counts: lacking.iter().map(|&c| seen[c]).collect(),
            required: opts.min_pair_samples,
        });
    }

    let mut pairs = Vec::new();
    let mut edges = Vec::new();
    for a in 0..n {
        for b in a + 1..n {
            let (report, edge) = estimate_pair(a, b, cameras, &norm, opts);
            pairs.push(report);
            edges.extend(edge);
        }
    }
    let root = most_connected(n, &edges);
    let poses = chain_poses(n, &edges, root, 0).map_err(|components| {
        if let Some(e) = not_a_wand(&pairs, opts) {
            return e;
        }
        let components = if components.len() > 1 {
            components
        } else {
            connected_components(n, &edges)
        };
        WandError::DisconnectedPairGraph {
            components: components
                .iter()
                .map(|g| g.iter().map(|&c| cameras[c].name().to_owned()).collect())
                .collect(),
            required: opts.min_pair_samples,
            pairs: pairs.clone(),
        }
    })?;
    let tree = super::pose_graph::maximum_spanning_tree(n, &edges, root);
    for k in tree.iter().flatten() {
        let e = &edges[*k];
        let (na, nb) = (cameras[e.a].name(), cameras[e.b].name());
        for p in pairs.iter_mut().filter(|p| p.a == na && p.b == nb) {
            p.in_tree = true;
        }
    }
    let mut cams = Vec::with_capacity(n);
    for (cam, (r, t)) in cameras.iter().zip(&poses) {
        let pose = Pose::from_matrix(*r, *t).map_err(|source| WandError::Camera {
            camera: cam.name().to_owned(),
            source,
        })?;
        cams.push(cam.with_pose(pose));
    }

    let mut rejected = 0;
    let built = build(&cams, &norm, opts, &mut rejected);
    let labelled = rejected + built.observations.len();
    if built.samples_used < opts.min_pair_samples {
        return Err(WandError::TooFewTriangulated {
            samples: built.samples_used,
        });
    }
    let bundle_opts = BundleOptions {
        fixed_poses: vec![0],
        ..opts.bundle.clone()
    };
    check_cameras(cameras, &built.observations)?;
    let first = bundle_adjust(
        &cams,
        &built.points,
        &built.observations,
        &built.lengths,
        &bundle_opts,
    )?;
    // Second pass without the gross outliers.
    let kept: Vec<BundleObservation> = built
        .observations
        .iter()
        .zip(&first.residuals_px)
        .filter(|(_, e)| **e <= opts.outlier_gate_px)
        .map(|(o, _)| *o)
        .collect();
    let dropped = built.observations.len() - kept.len();
    let mut final_obs = built.observations.clone();
    rejected += dropped;
    if rejected as f64 > opts.max_rejected_share * labelled as f64 {
        return Err(WandError::MostRejected {
            rejected,
            total: labelled,
            limit: opts.max_rejected_share,
            wand_length: opts.wand_length,
        });
    }
    let (result, iterations) = if dropped > 0 {
        check_cameras(cameras, &kept)?;
        final_obs = kept.clone();
        let second = bundle_adjust(
            &first.cameras,
            &first.points,
            &kept,
            &built.lengths,
            &bundle_opts,
        )?;
        let it = first.iterations + second.iterations;
        (second, it)
    } else {
        let it = first.iterations;
        (first, it)
    };
    let wand_length_mean = (!built.lengths.is_empty()).then(|| {
        built
            .lengths
            .iter()
            .map(|l| (result.points[l.a] - result.points[l.b]).norm())
            .sum::<f64>()
            / built.lengths.len() as f64
    });
    let report = WandReport {
        cameras: cameras.iter().map(|c| c.name().to_owned()).collect(),
        per_camera_rms_px: result.per_camera_rms_px.clone(),
        per_camera_observations: result.per_camera_observations.clone(),
        wand_length_rms_error: result.length_rms_error,
        wand_length_mean,
        samples_used: built.samples_used,
        samples_total: samples.len(),
        pairs,
        root_camera: cameras[root].name().to_owned(),
        skipped_observations: skipped,
        rejected_observations: rejected,
        labelled_observations: labelled,
        iterations,
        termination: result.termination,
    };
    Ok(WandCalibration {
        cameras: result.cameras,
        points: result.points,
        point_samples: built.point_samples,
        observations: final_obs,
        lengths: built.lengths,
        initial_cameras: cams,
        report,
    })
}

/// [`WandError::NotAWand`] for the best-sampled pair refused for its length spread, if any.
fn not_a_wand(pairs: &[PairReport], opts: &WandOptions) -> Option<WandError> {
    pairs
        .iter()
        .filter(|p| {
            p.length_spread
                .is_some_and(|v| !(v <= opts.max_length_spread))
        })
        .max_by_key(|p| p.length_samples)
        .map(|p| WandError::NotAWand {
            a: p.a.clone(),
            b: p.b.clone(),
            samples: p.length_samples,
            spread: p.length_spread.unwrap_or(f64::NAN),
            limit: opts.max_length_spread,
        })
}

fn check_cameras(cameras: &[CameraModel], obs: &[BundleObservation]) -> Result<(), WandError> {
    for (c, cam) in cameras.iter().enumerate() {
        if !obs.iter().any(|o| o.camera == c) {
            return Err(WandError::CameraLost {
                camera: cam.name().to_owned(),
            });
        }
    }
    Ok(())
}

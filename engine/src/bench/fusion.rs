//! `ocellus bench fusion`: the correspondence stage alone — [`Matcher::solve`] on
//! pre-generated detections, no rendering and no processes — at a grid of rig sizes,
//! each against the 4-camera × 10-marker reference size measured in the same run.
//!
//! **The scene.** The demo's ring of cameras ([`demo_cameras`]: 640×480, each with its
//! own distorted lens, 2.6 m out and 2.2 m up, looking at the centre) and `markers`
//! identical markers moving smoothly (each axis a sinusoid, speeds up to 2 m/s) through
//! the volume x, y ∈ [−0.8, 0.8] m, z ∈ [0.2, 1.8] m. Per camera and frame, every marker
//! in front of the camera and inside its image is detected with Gaussian pixel noise
//! (σ `noise_px`), unless occluded: hidden with probability `occlusion` (inside the
//! view, behind a body or a hand); then `false_per_camera` false detections on average
//! (uniform in the image: reflections); the list is shuffled. The matcher is given the
//! volume (with a 0.2 m margin), as a rig file's `[fusion]` volume would.
//!
//! **The measures**, per size: the time of each `solve` (p50, p99, max, from an
//! HdrHistogram), the cost per observation (the median frame time over the frame's
//! detections, true and false), **recall** (of the markers seen by ≥ 2 cameras, the
//! share with an output point within 10 mm) and recall of the markers seen by exactly 2
//! cameras while inside the view of more (the occluded 2-ray case), and the **ghost
//! rate** (output points more than 10 mm from every marker, over all output points).
//! `per_observation_ratio` is the size's cost per observation over the reference
//! size's, from the same run: the machine's speed cancels, the growth of the cost with
//! the work is what remains.

use std::time::Instant;

use hdrhistogram::Histogram;
use nalgebra::{Point2, Point3};
use ocellus_triangulate::camera::CameraModel;
use ocellus_triangulate::correspondence::{
    CorrespondenceOptions, Guide, MatchedPoint, Matcher, TrackingVolume,
};
use serde::Serialize;

use crate::sim::cameras::demo_cameras;
use crate::tracker::output::TrackerOutput;
use crate::tracker::{Predictions, Tracker, TrackerConfig, Views};

/// The reference size every size is compared with: 4 cameras, 10 markers.
pub const REFERENCE: (usize, usize) = (4, 10);

/// A marker counts as reconstructed with an output point this close, metres: 10 mm.
pub const RECALL_RADIUS_M: f64 = 0.010;

/// A marker's track is the nearest confirmed track this close, metres: 30 mm (the
/// filtered position lags a fast marker by a few mm, and a coasting one more).
pub const TRACK_RADIUS_M: f64 = 0.030;

/// What to measure.
#[derive(Debug, Clone, PartialEq)]
pub struct FusionBenchConfig {
    /// Rig sizes `(cameras, markers)`.
    pub sizes: Vec<(usize, usize)>,
    /// Probability a marker in a camera's view is hidden from it.
    pub occlusion: f64,
    /// Mean number of false detections per camera and frame.
    pub false_per_camera: f64,
    /// Detection noise, pixels (σ).
    pub noise_px: f64,
    /// Frames per size (after `warmup`).
    pub frames: usize,
    /// Frames solved before timing starts.
    pub warmup: usize,
    /// Seed of the scene.
    pub seed: u64,
    /// Also run the tracker on the matcher's points and count ID switches.
    pub tracked: bool,
    /// The swarm scene instead of free markers: markers on a 0.6 m lattice, each moving
    /// within 0.2 m of its node (so ≥ 0.2 m apart) at up to 2 m/s and 1.2 g, and every
    /// ~5 s hidden from all but two cameras for 0.6–1.0 s.
    pub swarm: bool,
}

impl Default for FusionBenchConfig {
    fn default() -> Self {
        FusionBenchConfig {
            sizes: vec![(4, 10), (8, 50), (16, 50), (16, 100)],
            occlusion: 0.0,
            false_per_camera: 1.5,
            noise_px: 0.25,
            frames: 300,
            warmup: 20,
            seed: 1,
            tracked: false,
            swarm: false,
        }
    }
}

/// One size's figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FusionBenchSize {
    /// Cameras.
    pub cameras: usize,
    /// Markers.
    pub markers: usize,
    /// Occlusion probability per view.
    pub occlusion: f64,
    /// Frames timed.
    pub frames: usize,
    /// Detections per frame (true and false, all cameras), mean.
    pub observations_per_frame: f64,
    /// `solve` time per frame, microseconds: median.
    pub p50_us: f64,
    /// 99th percentile.
    pub p99_us: f64,
    /// Maximum.
    pub max_us: f64,
    /// Median frame time over the mean detections per frame, nanoseconds.
    pub per_observation_ns: f64,
    /// `per_observation_ns` over the reference size's (same run).
    pub per_observation_ratio: f64,
    /// Of the markers seen by ≥ 2 cameras, the share reconstructed within 10 mm.
    pub recall: f64,
    /// Markers seen by exactly 2 cameras while inside ≥ 3 cameras' views (frame-markers).
    pub occluded_two_view: usize,
    /// Of those, the share reconstructed.
    pub occluded_two_view_recall: f64,
    /// Output points more than 10 mm from every marker, over all output points.
    pub ghost_rate: f64,
    /// Output points per frame, mean.
    pub points_per_frame: f64,
    /// With `tracked`: times a marker's nearest confirmed track (within 30 mm) changed its
    /// ID; `null` without.
    pub id_switches: Option<usize>,
    /// With `tracked`: of the frame-markers seen by ≥ 2 cameras after the first second,
    /// the share with a confirmed track within 30 mm.
    pub track_recall: Option<f64>,
}

impl FusionBenchSize {
    /// One JSON object (a figure that does not exist, such as the recall of a case that
    /// never occurred, is `null`).
    pub fn to_json(&self) -> String {
        serde_json::to_string(self).unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}"))
    }
}

/// The run: the reference size first, then every size asked for.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FusionBenchReport {
    /// The reference size's figures.
    pub reference: FusionBenchSize,
    /// Each size asked for, in order.
    pub sizes: Vec<FusionBenchSize>,
}

/// Why the benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum FusionBenchError {
    /// An argument is out of range.
    #[error("--{flag} {value}: {reason}")]
    Argument {
        /// The flag.
        flag: &'static str,
        /// Its value.
        value: String,
        /// Why.
        reason: String,
    },
    /// The cameras or the matcher could not be built.
    #[error("{0}")]
    Setup(String),
}

/// SplitMix64: a small, seeded, portable generator (the scene must be the same on every
/// machine for the figures to compare).
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in [0, 1).
    fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.uniform()
    }
    /// Standard normal (Box–Muller).
    fn normal(&mut self) -> f64 {
        let u = self.uniform().max(f64::MIN_POSITIVE);
        let v = self.uniform();
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// A marker's motion: per axis `centre + amplitude · sin(ω t + φ)`.
struct Motion {
    centre: [f64; 3],
    amplitude: [f64; 3],
    omega: [f64; 3],
    phase: [f64; 3],
}

impl Motion {
    fn at(&self, t: f64) -> Point3<f64> {
        let c = |k: usize| {
            self.centre[k] + self.amplitude[k] * (self.omega[k] * t + self.phase[k]).sin()
        };
        Point3::new(c(0), c(1), c(2))
    }
}

const VOLUME_MIN: [f64; 3] = [-0.8, -0.8, 0.2];
const VOLUME_MAX: [f64; 3] = [0.8, 0.8, 1.8];
/// The frame period of the scene, seconds (100 Hz).
const PERIOD_S: f64 = 0.01;

/// One frame: per camera its detections, and the truth.
struct Frame {
    detections: Vec<Vec<Point2<f64>>>,
    markers: Vec<Point3<f64>>,
    /// Per marker: cameras that detected it, and cameras it was inside the view of.
    seen: Vec<(usize, usize)>,
}

fn scene(
    cams: &[CameraModel],
    markers: usize,
    cfg: &FusionBenchConfig,
    frames: usize,
) -> Vec<Frame> {
    let mut rng = Rng(cfg.seed ^ ((cams.len() as u64) << 32) ^ markers as u64);
    let motions: Vec<Motion> = if cfg.swarm {
        swarm_motions(markers, &mut rng)
    } else {
        free_motions(markers, &mut rng)
    };
    let bursts: Vec<Vec<Burst>> = if cfg.swarm {
        (0..markers)
            .map(|_| bursts(cams.len(), frames as f64 * PERIOD_S, &mut rng))
            .collect()
    } else {
        vec![Vec::new(); markers]
    };
    (0..frames)
        .map(|f| {
            let t = f as f64 * PERIOD_S;
            let points: Vec<Point3<f64>> = motions.iter().map(|m| m.at(t)).collect();
            let mut seen = vec![(0usize, 0usize); markers];
            let detections = cams
                .iter()
                .enumerate()
                .map(|(c, cam)| {
                    let mut list = Vec::with_capacity(markers + 4);
                    for (m, p) in points.iter().enumerate() {
                        let Ok(px) = cam.project(p) else { continue };
                        if !cam.in_image(px) {
                            continue;
                        }
                        seen[m].1 += 1;
                        if rng.uniform() < cfg.occlusion {
                            continue;
                        }
                        if bursts[m]
                            .iter()
                            .any(|b| t >= b.start && t < b.end && !b.visible.contains(&c))
                        {
                            continue;
                        }
                        let noisy = Point2::new(
                            px.x + cfg.noise_px * rng.normal(),
                            px.y + cfg.noise_px * rng.normal(),
                        );
                        if cam.in_image(noisy) {
                            seen[m].0 += 1;
                            list.push(noisy);
                        }
                    }
                    let (w, h) = cam.size();
                    let whole = cfg.false_per_camera.floor();
                    let extra = usize::from(rng.uniform() < cfg.false_per_camera - whole);
                    for _ in 0..(whole as usize + extra) {
                        list.push(Point2::new(
                            rng.range(0.0, f64::from(w) - 1.0),
                            rng.range(0.0, f64::from(h) - 1.0),
                        ));
                    }
                    // Fisher–Yates: the matcher must not lean on the order.
                    for i in (1..list.len()).rev() {
                        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
                        list.swap(i, j);
                    }
                    list
                })
                .collect();
            Frame {
                detections,
                markers: points,
                seen,
            }
        })
        .collect()
}

/// A spell during which a marker is hidden from every camera but `visible`.
#[derive(Debug, Clone)]
struct Burst {
    start: f64,
    end: f64,
    visible: [usize; 2],
}

/// Every ~5 s (random phase) a spell of 0.6–1.0 s during which only two random cameras
/// see the marker.
fn bursts(cameras: usize, duration_s: f64, rng: &mut Rng) -> Vec<Burst> {
    let mut out = Vec::new();
    let mut t = rng.range(0.5, 5.0);
    while t < duration_s {
        let a = (rng.next_u64() % cameras as u64) as usize;
        let b = (a + 1 + (rng.next_u64() % (cameras as u64 - 1)) as usize) % cameras;
        let len = rng.range(0.6, 1.0);
        out.push(Burst {
            start: t,
            end: t + len,
            visible: [a, b],
        });
        t += rng.range(4.0, 6.0);
    }
    out
}

/// The swarm: one marker per node of a 3×3×3 lattice of pitch [`SWARM_PITCH_M`] around
/// (0, 0, 1) m (nodes in random order), each moving per axis within
/// [`SWARM_AMPLITUDE_M`] of its node at up to 2 m/s: any two stay ≥ 0.6 − 2 · 0.2 =
/// 0.2 m apart, all inside the volume.
fn swarm_motions(markers: usize, rng: &mut Rng) -> Vec<Motion> {
    let mut nodes: Vec<[f64; 3]> = Vec::with_capacity(27);
    for i in -1..=1 {
        for j in -1..=1 {
            for k in -1..=1 {
                nodes.push([
                    f64::from(i) * SWARM_PITCH_M,
                    f64::from(j) * SWARM_PITCH_M,
                    1.0 + f64::from(k) * SWARM_PITCH_M,
                ]);
            }
        }
    }
    for i in (1..nodes.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        nodes.swap(i, j);
    }
    nodes
        .iter()
        .take(markers)
        .map(|node| {
            let mut m = Motion {
                centre: *node,
                amplitude: [0.0; 3],
                omega: [0.0; 3],
                phase: [0.0; 3],
            };
            for k in 0..3 {
                m.amplitude[k] = rng.range(0.6, 1.0) * SWARM_AMPLITUDE_M;
                // Per axis ≤ 2/√3 m/s and ≤ 6.67 m/s², so |v| ≤ 2 m/s and |a| ≤ 11.5 m/s²
                // (1.2 g: a small quadrotor manoeuvring hard).
                let vmax = 2.0 / 3f64.sqrt();
                let amax = 6.67;
                let omega = (vmax / m.amplitude[k]).min((amax / m.amplitude[k]).sqrt());
                m.omega[k] = rng.range(0.6, 1.0) * omega;
                m.phase[k] = rng.range(0.0, std::f64::consts::TAU);
            }
            m
        })
        .collect()
}

/// Lattice pitch of the swarm scene, metres.
const SWARM_PITCH_M: f64 = 0.6;
/// Largest excursion per axis of a swarm marker from its node, metres.
const SWARM_AMPLITUDE_M: f64 = 0.2;
/// Most markers of the swarm scene (its lattice nodes).
pub const SWARM_MAX_MARKERS: usize = 27;

fn free_motions(markers: usize, rng: &mut Rng) -> Vec<Motion> {
    (0..markers)
        .map(|_| {
            let mut m = Motion {
                centre: [0.0; 3],
                amplitude: [0.0; 3],
                omega: [0.0; 3],
                phase: [0.0; 3],
            };
            for k in 0..3 {
                let half = 0.5 * (VOLUME_MAX[k] - VOLUME_MIN[k]);
                let mid = 0.5 * (VOLUME_MAX[k] + VOLUME_MIN[k]);
                m.amplitude[k] = rng.range(0.1, 0.5) * half;
                m.centre[k] = mid + rng.range(-1.0, 1.0) * (half - m.amplitude[k]);
                // Speed per axis up to amplitude · ω ≤ 2/√3 m/s, so |v| ≤ 2 m/s.
                let vmax = 2.0 / 3f64.sqrt();
                m.omega[k] = rng.range(0.2, 1.0) * vmax / m.amplitude[k];
                m.phase[k] = rng.range(0.0, std::f64::consts::TAU);
            }
            m
        })
        .collect()
}

fn measure(
    cameras: usize,
    markers: usize,
    cfg: &FusionBenchConfig,
) -> Result<FusionBenchSize, FusionBenchError> {
    let cams = demo_cameras(cameras).map_err(|e| FusionBenchError::Setup(e.to_string()))?;
    let margin = 0.2;
    let opts = CorrespondenceOptions {
        volume: Some(TrackingVolume {
            min: Point3::new(
                VOLUME_MIN[0] - margin,
                VOLUME_MIN[1] - margin,
                VOLUME_MIN[2] - margin,
            ),
            max: Point3::new(
                VOLUME_MAX[0] + margin,
                VOLUME_MAX[1] + margin,
                VOLUME_MAX[2] + margin,
            ),
        }),
        ..CorrespondenceOptions::default()
    };
    let mut matcher =
        Matcher::new(&cams, opts).map_err(|e| FusionBenchError::Setup(e.to_string()))?;
    let frames = scene(&cams, markers, cfg, cfg.warmup + cfg.frames);
    let most = frames
        .iter()
        .flat_map(|f| f.detections.iter().map(Vec::len))
        .max()
        .unwrap_or(0);
    matcher.reserve(most);
    let mut out: Vec<MatchedPoint> = Vec::with_capacity(4 * markers + 16);
    let mut hist = Histogram::<u64>::new_with_bounds(1, 60_000_000_000, 3)
        .map_err(|e| FusionBenchError::Setup(e.to_string()))?;
    let (mut observations, mut recalled, mut eligible, mut occ2, mut occ2_recalled) =
        (0usize, 0usize, 0usize, 0usize, 0usize);
    let (mut points, mut ghosts) = (0usize, 0usize);
    let mut tracker = if cfg.tracked {
        Some(
            Tracker::new(TrackerConfig::default(), &[])
                .map_err(|e| FusionBenchError::Setup(e.to_string()))?,
        )
    } else {
        None
    };
    let mut tracked = TrackerOutput::default();
    let mut predictions = Predictions::new();
    let mut guides: Vec<Guide> = Vec::with_capacity(crate::tracker::MAX_TRACKS);
    let mut last_id: Vec<Option<u32>> = vec![None; markers];
    let (mut id_switches, mut track_eligible, mut track_hits) = (0usize, 0usize, 0usize);
    for (k, frame) in frames.iter().enumerate() {
        let t_ns = k as u64 * (PERIOD_S * 1e9) as u64;
        guides.clear();
        if let Some(tracker) = tracker.as_ref() {
            tracker.predict_at(t_ns, &mut predictions);
            guides.extend(predictions.iter().filter(|p| p.id != 0).map(|p| Guide {
                track: p.id,
                position: p.position,
                sigma: p.sigma,
            }));
        }
        let start = Instant::now();
        matcher
            .solve_guided(&frame.detections, &guides, &mut out)
            .map_err(|e| FusionBenchError::Setup(e.to_string()))?;
        let ns = start.elapsed().as_nanos();
        if let Some(tracker) = tracker.as_mut() {
            let views = Views {
                cameras: &cams,
                detections: &frame.detections,
            };
            tracker
                .update_with_views(t_ns, &out, &views, &mut tracked)
                .map_err(|e| FusionBenchError::Setup(e.to_string()))?;
            for (m, p) in frame.markers.iter().enumerate() {
                let nearest = tracked
                    .points
                    .iter()
                    .filter(|q| q.id != 0)
                    .map(|q| ((q.position - p).norm(), q.id))
                    .filter(|&(d, _)| d <= TRACK_RADIUS_M)
                    .min_by(|a, b| a.0.total_cmp(&b.0));
                if let Some((_, id)) = nearest {
                    if last_id[m].is_some_and(|l| l != id) {
                        id_switches += 1;
                    }
                    last_id[m] = Some(id);
                }
                if k as f64 * PERIOD_S >= 1.0 && frame.seen[m].0 >= 2 {
                    track_eligible += 1;
                    track_hits += usize::from(nearest.is_some());
                }
            }
        }
        if k < cfg.warmup {
            continue;
        }
        hist.record(u64::try_from(ns).unwrap_or(u64::MAX).max(1))
            .map_err(|e| FusionBenchError::Setup(e.to_string()))?;
        observations += frame.detections.iter().map(Vec::len).sum::<usize>();
        for (m, p) in frame.markers.iter().enumerate() {
            let (detected, in_view) = frame.seen[m];
            if detected < 2 {
                continue;
            }
            let hit = out
                .iter()
                .any(|q| (q.triangulation.point - p).norm() <= RECALL_RADIUS_M);
            eligible += 1;
            recalled += usize::from(hit);
            if detected == 2 && in_view >= 3 {
                occ2 += 1;
                occ2_recalled += usize::from(hit);
            }
        }
        points += out.len();
        ghosts += out
            .iter()
            .filter(|q| {
                frame
                    .markers
                    .iter()
                    .all(|p| (q.triangulation.point - p).norm() > RECALL_RADIUS_M)
            })
            .count();
    }
    let n = cfg.frames.max(1) as f64;
    let us = |q: f64| hist.value_at_quantile(q) as f64 / 1000.0;
    let p50_us = us(0.5);
    let obs_per_frame = observations as f64 / n;
    let ratio = |a: usize, b: usize| {
        if b == 0 {
            f64::NAN
        } else {
            a as f64 / b as f64
        }
    };
    Ok(FusionBenchSize {
        cameras,
        markers,
        occlusion: cfg.occlusion,
        frames: cfg.frames,
        observations_per_frame: obs_per_frame,
        p50_us,
        p99_us: us(0.99),
        max_us: hist.max() as f64 / 1000.0,
        per_observation_ns: 1000.0 * p50_us / obs_per_frame.max(1.0),
        per_observation_ratio: f64::NAN,
        recall: ratio(recalled, eligible),
        occluded_two_view: occ2,
        occluded_two_view_recall: ratio(occ2_recalled, occ2),
        ghost_rate: ratio(ghosts, points),
        points_per_frame: points as f64 / n,
        id_switches: cfg.tracked.then_some(id_switches),
        track_recall: cfg.tracked.then(|| ratio(track_hits, track_eligible)),
    })
}

/// Runs the benchmark: the reference size, then each size of `cfg`.
pub fn run(cfg: &FusionBenchConfig) -> Result<FusionBenchReport, FusionBenchError> {
    check(cfg)?;
    let mut reference = measure(REFERENCE.0, REFERENCE.1, cfg)?;
    reference.per_observation_ratio = 1.0;
    let mut sizes = Vec::with_capacity(cfg.sizes.len());
    for &(c, m) in &cfg.sizes {
        let mut s = measure(c, m, cfg)?;
        s.per_observation_ratio = s.per_observation_ns / reference.per_observation_ns;
        sizes.push(s);
    }
    Ok(FusionBenchReport { reference, sizes })
}

/// Writes the scene of the reference size and of each size of `cfg` as input of the
/// offline `ocellus triangulate`, so that the same work can be timed there: for each,
/// `DIR/<cameras>x<markers>/calibration.toml` (the ring) and `observations.csv`
/// (`frame,camera,x,y`, the `cfg.frames` timed frames, detections in the order the
/// benchmark gives them). Returns the directories written and the `--volume` argument
/// that gives the matcher the benchmark's volume.
pub fn write_observations(
    cfg: &FusionBenchConfig,
    dir: &std::path::Path,
) -> Result<(Vec<std::path::PathBuf>, String), FusionBenchError> {
    use std::fmt::Write as _;
    check(cfg)?;
    let io = |path: &std::path::Path, e: &dyn std::fmt::Display| {
        FusionBenchError::Setup(format!("{}: {e}", path.display()))
    };
    let mut written = Vec::new();
    let sizes = std::iter::once(&REFERENCE).chain(cfg.sizes.iter().filter(|&&s| s != REFERENCE));
    for &(c, m) in sizes {
        let cams = demo_cameras(c).map_err(|e| FusionBenchError::Setup(e.to_string()))?;
        let sub = dir.join(format!("{c}x{m}"));
        std::fs::create_dir_all(&sub).map_err(|e| io(&sub, &e))?;
        let calibration = sub.join("calibration.toml");
        ocellus_triangulate::calibration_file::Calibration {
            cameras: cams.clone(),
            metadata: Default::default(),
        }
        .save(&calibration)
        .map_err(|e| io(&calibration, &e))?;
        let frames = scene(&cams, m, cfg, cfg.warmup + cfg.frames);
        let mut csv = String::from("frame,camera,x,y\n");
        for (k, frame) in frames.iter().skip(cfg.warmup).enumerate() {
            for (cam, dets) in cams.iter().zip(&frame.detections) {
                for d in dets {
                    let _ = writeln!(csv, "{k},{},{:.4},{:.4}", cam.name(), d.x, d.y);
                }
            }
        }
        let obs = sub.join("observations.csv");
        ocellus_files::write(&obs, csv.as_bytes(), ocellus_files::Replace::Yes)
            .map_err(|e| io(&obs, &e))?;
        written.push(sub);
    }
    let margin = 0.2;
    let volume = format!(
        "{},{},{},{},{},{}",
        VOLUME_MIN[0] - margin,
        VOLUME_MIN[1] - margin,
        VOLUME_MIN[2] - margin,
        VOLUME_MAX[0] + margin,
        VOLUME_MAX[1] + margin,
        VOLUME_MAX[2] + margin
    );
    Ok((written, volume))
}

/// The ranges of `cfg`'s settings.
fn check(cfg: &FusionBenchConfig) -> Result<(), FusionBenchError> {
    if !(0.0..1.0).contains(&cfg.occlusion) {
        return Err(FusionBenchError::Argument {
            flag: "occlusion",
            value: cfg.occlusion.to_string(),
            reason: "a probability in [0, 1)".into(),
        });
    }
    if !(0.0..=64.0).contains(&cfg.false_per_camera) {
        return Err(FusionBenchError::Argument {
            flag: "false-detections",
            value: cfg.false_per_camera.to_string(),
            reason: "0 to 64 per camera and frame".into(),
        });
    }
    if !(cfg.noise_px >= 0.0 && cfg.noise_px <= 10.0) {
        return Err(FusionBenchError::Argument {
            flag: "noise-px",
            value: cfg.noise_px.to_string(),
            reason: "0 to 10 pixels".into(),
        });
    }
    if !(1..=1_000_000).contains(&cfg.frames) {
        return Err(FusionBenchError::Argument {
            flag: "frames",
            value: cfg.frames.to_string(),
            reason: "1 to 1000000".into(),
        });
    }
    for &(c, m) in &cfg.sizes {
        if !(2..=ocellus_triangulate::dlt::MAX_VIEWS).contains(&c) {
            return Err(FusionBenchError::Argument {
                flag: "cameras",
                value: c.to_string(),
                reason: format!("2 to {} cameras", ocellus_triangulate::dlt::MAX_VIEWS),
            });
        }
        if !(1..=1000).contains(&m) {
            return Err(FusionBenchError::Argument {
                flag: "markers",
                value: m.to_string(),
                reason: "1 to 1000 markers".into(),
            });
        }
    }
    for &(_, m) in &cfg.sizes {
        if cfg.swarm && m > SWARM_MAX_MARKERS {
            return Err(FusionBenchError::Argument {
                flag: "markers",
                value: m.to_string(),
                reason: format!("the swarm scene has {SWARM_MAX_MARKERS} lattice nodes"),
            });
        }
        if cfg.tracked && m > crate::tracker::MAX_TRACKS {
            return Err(FusionBenchError::Argument {
                flag: "markers",
                value: m.to_string(),
                reason: format!("the tracker holds {} tracks", crate::tracker::MAX_TRACKS),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small(occlusion: f64) -> FusionBenchConfig {
        FusionBenchConfig {
            sizes: vec![(4, 10)],
            occlusion,
            frames: 40,
            warmup: 2,
            ..FusionBenchConfig::default()
        }
    }

    #[test]
    fn the_scene_is_seeded_and_its_markers_stay_in_the_volume_at_2_m_per_s_at_most() {
        let cams = demo_cameras(4).unwrap();
        let cfg = small(0.15);
        let a = scene(&cams, 10, &cfg, 50);
        let b = scene(&cams, 10, &cfg, 50);
        assert_eq!(a[7].detections, b[7].detections);
        for w in a.windows(2) {
            for (p, q) in w[0].markers.iter().zip(&w[1].markers) {
                assert!((q - p).norm() / PERIOD_S <= 2.0 + 1e-9);
                for k in 0..3 {
                    assert!(p[k] >= VOLUME_MIN[k] - 1e-9 && p[k] <= VOLUME_MAX[k] + 1e-9);
                }
            }
        }
        // Occlusion hides about its share of the views (15 % here).
        let (detected, in_view) = a
            .iter()
            .flat_map(|f| f.seen.iter())
            .fold((0, 0), |acc, s| (acc.0 + s.0, acc.1 + s.1));
        let hidden = 1.0 - detected as f64 / in_view as f64;
        assert!((0.10..0.20).contains(&hidden), "{hidden}");
    }

    #[test]
    fn without_occlusion_the_reference_size_is_recalled_and_ghost_free() {
        let r = run(&small(0.0)).unwrap();
        let s = &r.sizes[0];
        assert!(s.recall > 0.98, "{s:?}");
        assert!(s.ghost_rate < 0.01, "{s:?}");
        assert!(s.observations_per_frame > 40.0, "{s:?}");
        assert!(s.p50_us > 0.0 && s.p99_us >= s.p50_us && s.max_us >= s.p99_us);
    }

    /// The swarm: 20 identical single markers, ≥ 0.2 m apart, up to 2 m/s, 60 s at
    /// 100 Hz on 4 cameras, each hidden from all but two cameras for 0.6–1.0 s every ~5 s,
    /// 1.5 false detections per camera: every marker keeps its track's ID (before the
    /// track-guided matching and the geometric measurement variance: 677 switches).
    #[test]
    fn the_swarm_keeps_every_id_for_60_s() {
        let cfg = FusionBenchConfig {
            sizes: vec![(4, 20)],
            frames: 6000,
            warmup: 0,
            tracked: true,
            swarm: true,
            ..FusionBenchConfig::default()
        };
        let r = run(&cfg).unwrap();
        let s = &r.sizes[0];
        assert_eq!(s.id_switches, Some(0), "{s:?}");
        assert!(s.track_recall.unwrap() >= 0.999, "{s:?}");
        assert!(s.occluded_two_view > 1000, "{s:?}");
        assert!(s.ghost_rate <= 0.005, "{s:?}");
    }

    #[test]
    fn bad_arguments_name_the_flag() {
        let bad = |cfg: FusionBenchConfig| match run(&cfg) {
            Err(FusionBenchError::Argument { flag, .. }) => flag,
            other => panic!("{other:?}"),
        };
        assert_eq!(
            bad(FusionBenchConfig {
                occlusion: 1.0,
                ..small(0.0)
            }),
            "occlusion"
        );
        assert_eq!(
            bad(FusionBenchConfig {
                sizes: vec![(17, 10)],
                ..small(0.0)
            }),
            "cameras"
        );
        assert_eq!(
            bad(FusionBenchConfig {
                sizes: vec![(4, 0)],
                ..small(0.0)
            }),
            "markers"
        );
        assert_eq!(
            bad(FusionBenchConfig {
                noise_px: f64::NAN,
                ..small(0.0)
            }),
            "noise-px"
        );
        assert_eq!(
            bad(FusionBenchConfig {
                frames: 0,
                ..small(0.0)
            }),
            "frames"
        );
    }
}

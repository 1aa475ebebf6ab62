//! `ocellus calibrate wand`: camera extrinsics from a recording of a wand waved through
//! the volume, by [`ocellus_triangulate::calibrate::calibrate_wand`] (pair essentials, spanning
//! tree, sparse bundle adjustment with the wand length as metric scale).
//!
//! Steps: read the recording ([`super::recording`]) into [`WandSample`]s (per frame and
//! camera 0–2 detections; a camera with more than two in a frame has that frame's
//! observations dropped and counted), print the samples per camera pair and each image's
//! coverage, calibrate, print the report, and write the calibration (intrinsics as given
//! or refined, camera 0 at the origin, `[metadata.wand]` holding the report).

use std::fmt::Write as _;
use std::path::PathBuf;

use ocellus_triangulate::calibrate::report::insert_wand;
use ocellus_triangulate::calibrate::wand::{
    DEFAULT_MIN_PAIR_SAMPLES, PairReport, WandCalibration, WandError, WandOptions, WandReport,
    WandSample, calibrate_wand,
};
use ocellus_triangulate::calibration_file::Calibration;
use ocellus_triangulate::camera::CameraModel;

use super::WORLD_KEY;
use super::coverage::{CoverageGrid, DEFAULT_GRID};
use super::error::CalibrateError;
use super::live::{LiveOptions, LiveRecording};
use super::progress::Progress;
use super::recording::{DetectionRecording, open_recording};
use crate::observations::ObservationFrame;

/// Most wand markers a camera may report in one frame: the wand's two.
pub const MAX_WAND_DETECTIONS: usize = 2;

/// Arguments of `ocellus calibrate wand`.
#[derive(Debug, Clone, clap::Args)]
pub struct WandArgs {
    /// Calibration file supplying the intrinsics (its extrinsics are ignored; e.g. the
    /// output of `ocellus calibrate intrinsics` for every camera).
    #[arg(long)]
    pub calibration: PathBuf,
    /// The wand recording: a `frame,camera,x,y` CSV of 2-D detections (raw pixels), or a
    /// directory of per-camera frame recordings (`ocellus capture --record`).
    #[arg(long, required_unless_present = "live", conflicts_with = "live")]
    pub recording: Option<PathBuf>,
    /// Collect live instead: start this rig's capture processes and take the wand
    /// samples from their frames for `--seconds` (Ctrl-C ends the collection early).
    #[arg(long, value_name = "RIG.toml")]
    pub live: Option<PathBuf>,
    /// Live collection time, seconds, from the first frame set.
    #[arg(long, default_value_t = 30.0, requires = "live")]
    pub seconds: f64,
    /// Live: iceoryx2 prefix override (default: the rig's).
    #[arg(long, requires = "live")]
    pub iox_prefix: Option<String>,
    /// Distance between the wand's two marker centres, in the calibration's unit (e.g.
    /// metres).
    #[arg(long)]
    pub wand_length: f64,
    /// Where to write the calibration (atomically; an existing file is replaced only on
    /// success).
    #[arg(long)]
    pub out: PathBuf,
    /// Smallest number of common samples for a camera pair to be used.
    #[arg(long, default_value_t = DEFAULT_MIN_PAIR_SAMPLES)]
    pub min_pair_samples: usize,
    /// Also refine fx, fy, cx, cy, k1, k2 of every camera in the bundle adjustment.
    #[arg(long)]
    pub refine_intrinsics: bool,
}

/// The samples of a wand recording and what was learnt while reading it.
#[derive(Debug, Clone)]
pub struct WandCollection {
    /// One sample per frame with any usable detection.
    pub samples: Vec<WandSample>,
    /// Frames read.
    pub frames: usize,
    /// Per camera: frames whose observations were dropped for more than two detections.
    pub crowded: Vec<usize>,
    /// Per camera: samples in which it saw at least one marker.
    pub per_camera: Vec<usize>,
    /// `pair_common[a][b]`: samples in which cameras `a` and `b` both saw a marker.
    pub pair_common: Vec<Vec<usize>>,
    /// Per camera: where its detections fell.
    pub coverage: Vec<CoverageGrid>,
}

/// Reads every frame of `recording` into wand samples for `cameras`.
pub fn collect_samples(
    recording: &mut dyn DetectionRecording,
    cameras: &[CameraModel],
    progress: &Progress,
) -> Result<WandCollection, CalibrateError> {
    let n = cameras.len();
    let mut c = WandCollection {
        samples: Vec::new(),
        frames: 0,
        crowded: vec![0; n],
        per_camera: vec![0; n],
        pair_common: vec![vec![0; n]; n],
        coverage: cameras
            .iter()
            .map(|cam| CoverageGrid::new(cam.size(), DEFAULT_GRID))
            .collect(),
    };
    let mut frame = ObservationFrame::new(n);
    while recording.next_frame(&mut frame)? {
        c.frames += 1;
        if let Some((done, total)) = recording.progress() {
            progress.set(done, total);
        }
        let mut sample = WandSample {
            per_camera: frame.per_camera.clone(),
        };
        for (cam, dets) in sample.per_camera.iter_mut().enumerate() {
            if dets.len() > MAX_WAND_DETECTIONS {
                c.crowded[cam] += 1;
                dets.clear();
            }
        }
        let seen: Vec<usize> = (0..n)
            .filter(|&k| !sample.per_camera[k].is_empty())
            .collect();
        if seen.is_empty() {
            continue;
        }
        for (i, &a) in seen.iter().enumerate() {
            c.per_camera[a] += 1;
            for &px in &sample.per_camera[a] {
                c.coverage[a].add(px);
            }
            for &b in &seen[i + 1..] {
                c.pair_common[a][b] += 1;
                c.pair_common[b][a] += 1;
            }
        }
        c.samples.push(sample);
        if c.samples.len() % 25 == 0 {
            progress.message(&live_counts(&c, cameras));
        }
    }
    progress.finish();
    Ok(c)
}

/// The progress bar's running tally: samples per camera and the weakest camera pair.
fn live_counts(c: &WandCollection, cameras: &[CameraModel]) -> String {
    let mut s = format!("{} samples;", c.samples.len());
    for (k, cam) in cameras.iter().enumerate() {
        let _ = write!(s, " {} {}", cam.name(), c.per_camera[k]);
    }
    let n = cameras.len();
    let weakest = (0..n)
        .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
        .min_by_key(|&(a, b)| c.pair_common[a][b]);
    if let Some((a, b)) = weakest {
        let _ = write!(
            s,
            "; weakest pair {}-{} {}",
            cameras[a].name(),
            cameras[b].name(),
            c.pair_common[a][b]
        );
    }
    s
}

/// The collection summary: samples per camera and pair, crowded frames, coverage.
pub fn collection_summary(c: &WandCollection, cameras: &[CameraModel]) -> String {
    let names: Vec<&str> = cameras.iter().map(|c| c.name()).collect();
    let w = names.iter().map(|n| n.len()).max().unwrap_or(4).max(6);
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{} frames read, {} wand samples",
        c.frames,
        c.samples.len()
    );
    let _ = writeln!(s, "samples per camera pair (diagonal: the camera alone):");
    let _ = write!(s, "  {:>w$}", "");
    for n in &names {
        let _ = write!(s, " {n:>w$}");
    }
    s.push('\n');
    for (a, na) in names.iter().enumerate() {
        let _ = write!(s, "  {na:>w$}");
        for b in 0..names.len() {
            let v = if a == b {
                c.per_camera[a]
            } else {
                c.pair_common[a][b]
            };
            let _ = write!(s, " {v:>w$}");
        }
        s.push('\n');
    }
    for (k, &n) in c.crowded.iter().enumerate() {
        if n > 0 {
            let _ = writeln!(
                s,
                "  {}: {n} frame(s) with more than {MAX_WAND_DETECTIONS} detections dropped \
                 (reflections or other markers in view?)",
                names[k]
            );
        }
    }
    let _ = writeln!(
        s,
        "image coverage ({}x{} cells, detections per cell; `.` = none):",
        DEFAULT_GRID.0, DEFAULT_GRID.1
    );
    for (k, g) in c.coverage.iter().enumerate() {
        let _ = writeln!(
            s,
            "  {} ({:.0} % of cells):",
            names[k],
            100.0 * g.fraction()
        );
        s.push_str(&g.render("    "));
    }
    s
}

/// The bundle adjustment report as text.
pub fn report_text(r: &WandReport) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "wand calibration: {} of {} samples used, {} iterations ({:?}), root camera {}",
        r.samples_used, r.samples_total, r.iterations, r.termination, r.root_camera
    );
    let _ = writeln!(s, "  per camera: reprojection RMS, observations");
    for (i, name) in r.cameras.iter().enumerate() {
        let rms = r
            .per_camera_rms_px
            .get(i)
            .copied()
            .flatten()
            .map_or("-".to_owned(), |v| format!("{v:.3} px"));
        let obs = r.per_camera_observations.get(i).copied().unwrap_or(0);
        let _ = writeln!(s, "    {name}: {rms}, {obs}");
    }
    match (r.wand_length_mean, r.wand_length_rms_error) {
        (Some(mean), Some(rms)) => {
            let _ = writeln!(s, "  wand length: mean {mean:.6}, RMS error {rms:.6}");
        }
        _ => {
            let _ = writeln!(s, "  wand length: no two-marker sample");
        }
    }
    let used: Vec<&PairReport> = r.pairs.iter().filter(|p| p.in_tree).collect();
    let _ = writeln!(
        s,
        "  pairs: {} of {} estimated, spanning tree:",
        r.pairs
            .iter()
            .filter(|p| p.median_error_px.is_some())
            .count(),
        r.pairs.len()
    );
    for p in used {
        let _ = writeln!(
            s,
            "    {}-{}: {} common, {} inliers, median Sampson error {}",
            p.a,
            p.b,
            p.common_samples,
            p.inlier_samples,
            p.median_error_px
                .map_or("-".to_owned(), |e| format!("{e:.3} px"))
        );
    }
    let _ = writeln!(
        s,
        "  observations: {} crowded/undistortable skipped, {} rejected by the gates",
        r.skipped_observations, r.rejected_observations
    );
    s
}

/// Extra advice for a wand error (empty when the message says it all).
pub fn hint(e: &WandError) -> String {
    match e {
        WandError::DisconnectedPairGraph {
            components,
            required,
            pairs,
        } => {
            let group = |name: &str| components.iter().position(|g| g.iter().any(|n| n == name));
            let best = pairs
                .iter()
                .filter(|p| group(&p.a) != group(&p.b))
                .max_by_key(|p| p.common_samples);
            match best {
                Some(p) => format!(
                    "\nhint: wave the wand where {} and {} both see it (they share {} \
                     sample(s) now; at least {required} are needed)",
                    p.a, p.b, p.common_samples
                ),
                None => String::new(),
            }
        }
        WandError::TooFewTriangulated { .. } | WandError::CameraLost { .. } => {
            "\nhint: check that --calibration holds these cameras' intrinsics (run `ocellus \
             calibrate intrinsics` first) and that --wand-length is right"
                .to_owned()
        }
        _ => String::new(),
    }
}

/// Runs the wand calibration on collected samples.
pub fn calibrate(
    cameras: &[CameraModel],
    c: &WandCollection,
    args: &WandArgs,
) -> Result<WandCalibration, CalibrateError> {
    let mut opts = WandOptions::new(args.wand_length);
    opts.min_pair_samples = args.min_pair_samples;
    opts.bundle.refine_intrinsics = args.refine_intrinsics;
    calibrate_wand(cameras, &c.samples, &opts).map_err(|error| {
        let hint = hint(&error);
        CalibrateError::Wand { error, hint }
    })
}

/// `ocellus calibrate wand`.
pub fn run(args: &WandArgs) -> Result<(), CalibrateError> {
    if !(args.wand_length > 0.0 && args.wand_length.is_finite()) {
        return Err(CalibrateError::Argument {
            flag: "wand-length",
            value: args.wand_length.to_string(),
            reason: "must be a positive distance in the calibration's unit".into(),
        });
    }
    let initial = Calibration::load(&args.calibration)?;
    let names: Vec<&str> = initial.cameras.iter().map(|c| c.name()).collect();
    let (mut recording, source, what): (Box<dyn DetectionRecording>, PathBuf, &str) =
        match (&args.recording, &args.live) {
            (_, Some(rig)) => {
                let opts = LiveOptions {
                    rig: rig.clone(),
                    seconds: args.seconds,
                    iox_prefix: args.iox_prefix.clone(),
                    exe: std::env::current_exe().map_err(|e| CalibrateError::Argument {
                        flag: "live",
                        value: rig.display().to_string(),
                        reason: format!("cannot find the ocellus executable: {e}"),
                    })?,
                };
                let live = LiveRecording::start(&opts, &names)?;
                (
                    Box::new(live),
                    rig.clone(),
                    "collecting wand samples (Ctrl-C ends)",
                )
            }
            (Some(path), None) => (
                open_recording(path, &args.calibration, &names)?,
                path.clone(),
                "reading wand recording",
            ),
            (None, None) => {
                return Err(CalibrateError::Argument {
                    flag: "recording",
                    value: String::new(),
                    reason: "give --recording FILE or --live RIG.toml".into(),
                });
            }
        };
    let progress = Progress::new(what);
    let collection = collect_samples(recording.as_mut(), &initial.cameras, &progress)?;
    drop(recording);
    if collection.samples.is_empty() {
        return Err(CalibrateError::EmptyRecording { path: source });
    }
    print!("{}", collection_summary(&collection, &initial.cameras));
    let result = calibrate(&initial.cameras, &collection, args)?;
    print!("{}", report_text(&result.report));
    let mut out = Calibration {
        cameras: result.cameras,
        metadata: initial.metadata,
    };
    // The old world frame no longer applies: the result is in camera 0's frame.
    out.metadata.remove(WORLD_KEY);
    insert_wand(&mut out.metadata, &result.report);
    out.save(&args.out)?;
    println!(
        "wrote {} (camera {} at the origin; set the world frame with `ocellus calibrate world`)",
        args.out.display(),
        names.first().copied().unwrap_or("0")
    );
    Ok(())
}

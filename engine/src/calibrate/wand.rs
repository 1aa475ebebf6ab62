//! `ocellus calibrate wand`: camera extrinsics from a recording of a wand waved through
//! the volume, by [`ocellus_triangulate::calibrate::calibrate_wand`] (pair essentials, spanning
//! tree, sparse bundle adjustment with the wand length as metric scale).
//!
//! Steps: [`collect`] reads the recording ([`super::recording`]) into [`WandSample`]s (per
//! frame and camera 0–2 detections; a camera with more than two in a frame has that frame's
//! observations dropped and counted) and counts the samples per camera pair and each
//! image's coverage ([`WandCollectionSummary`], which the binary prints before the
//! calibration runs); [`solve`] calibrates and writes the calibration (intrinsics as given
//! or refined, camera 0 at the origin, `[metadata.wand]` holding the report), returning
//! the [`WandOutcome`].

use std::fmt::Write as _;
use std::path::PathBuf;

use ocellus_triangulate::calibrate::report::insert_wand;
pub use ocellus_triangulate::calibrate::wand::DEFAULT_MIN_PAIR_SAMPLES;
use ocellus_triangulate::calibrate::wand::{
    WandCalibration, WandError, WandOptions, WandReport, WandSample, calibrate_wand,
};
use ocellus_triangulate::calibration_file::Calibration;
use ocellus_triangulate::camera::CameraModel;
use serde::Serialize;

use super::WORLD_KEY;
use super::coverage::{CoverageGrid, DEFAULT_GRID};
use super::error::CalibrateError;
use super::live::{LiveOptions, LiveRecording};
use super::progress::ProgressSink;
use super::recording::{DetectionRecording, open_recording};
use super::view::WandView;
use crate::observations::ObservationFrame;

/// Most wand markers a camera may report in one frame: the wand's two.
pub const MAX_WAND_DETECTIONS: usize = 2;

/// Where the wand samples come from.
#[derive(Debug, Clone)]
pub enum WandInput {
    /// A recording: a `frame,camera,x,y` CSV of 2-D detections (raw pixels), a directory
    /// of per-camera frame recordings (`ocellus capture --record`) or a session recording.
    Recording(PathBuf),
    /// Live: start the rig's capture processes and take the wand samples from their
    /// frames for [`LiveOptions::seconds`] (Ctrl-C ends the collection early).
    Live(LiveOptions),
}

/// What `ocellus calibrate wand` does.
#[derive(Debug, Clone)]
pub struct WandJob {
    /// Calibration file supplying the intrinsics (its extrinsics are ignored).
    pub calibration: PathBuf,
    /// Where the samples come from.
    pub input: WandInput,
    /// Distance between the wand's two marker centres, in the calibration's unit.
    pub wand_length: f64,
    /// Where to write the calibration (atomically; an existing file is replaced only on
    /// success).
    pub out: PathBuf,
    /// Smallest number of common samples for a camera pair to be used (default
    /// [`DEFAULT_MIN_PAIR_SAMPLES`]).
    pub min_pair_samples: usize,
    /// Also refine fx, fy, cx, cy, k1, k2 of every camera in the bundle adjustment.
    pub refine_intrinsics: bool,
}

/// What was learnt while reading a wand recording.
#[derive(Debug, Clone, Serialize)]
pub struct WandCollectionSummary {
    /// Camera names, in the calibration's order (the index of every per-camera list).
    pub cameras: Vec<String>,
    /// Frames read.
    pub frames: usize,
    /// Samples: frames with any usable detection.
    pub samples: usize,
    /// Per camera: frames whose observations were dropped for more than two detections.
    pub crowded: Vec<usize>,
    /// Per camera: samples in which it saw at least one marker.
    pub per_camera: Vec<usize>,
    /// `pair_common[a][b]`: samples in which cameras `a` and `b` both saw a marker.
    pub pair_common: Vec<Vec<usize>>,
    /// Per camera: where its detections fell.
    pub coverage: Vec<CoverageGrid>,
}

/// The samples of a wand recording and what was learnt while reading it.
#[derive(Debug, Clone)]
pub struct WandCollection {
    /// One sample per frame with any usable detection.
    pub samples: Vec<WandSample>,
    /// The counts.
    pub summary: WandCollectionSummary,
}

/// Reads every frame of `recording` into wand samples for `cameras`; `view` (the web UI's
/// calibration view) is kept up to date as they come.
pub fn collect_samples(
    recording: &mut dyn DetectionRecording,
    cameras: &[CameraModel],
    progress: &dyn ProgressSink,
    mut view: Option<&mut WandView>,
) -> Result<WandCollection, CalibrateError> {
    let n = cameras.len();
    let mut samples = Vec::new();
    let mut c = WandCollectionSummary {
        cameras: cameras.iter().map(|c| c.name().to_owned()).collect(),
        frames: 0,
        samples: 0,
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
            if let Some(v) = view.as_deref_mut() {
                v.collecting(&c, recording.progress(), recording.dropped(), false);
            }
            continue;
        }
        for (i, &a) in seen.iter().enumerate() {
            c.per_camera[a] += 1;
            for &px in &sample.per_camera[a] {
                c.coverage[a].add(px);
                if let Some(v) = view.as_deref_mut() {
                    v.add(a, px);
                }
            }
            for &b in &seen[i + 1..] {
                c.pair_common[a][b] += 1;
                c.pair_common[b][a] += 1;
            }
        }
        samples.push(sample);
        c.samples = samples.len();
        if c.samples.is_multiple_of(25) {
            progress.message(&live_counts(&c));
        }
        if let Some(v) = view.as_deref_mut() {
            v.collecting(&c, recording.progress(), recording.dropped(), false);
        }
    }
    if let Some(v) = view {
        v.collecting(&c, recording.progress(), recording.dropped(), true);
    }
    progress.finish();
    Ok(WandCollection {
        samples,
        summary: c,
    })
}

/// The progress label's running tally: samples per camera and the weakest camera pair.
fn live_counts(c: &WandCollectionSummary) -> String {
    let mut s = format!("{} samples;", c.samples);
    for (name, n) in c.cameras.iter().zip(&c.per_camera) {
        let _ = write!(s, " {name} {n}");
    }
    let n = c.cameras.len();
    let weakest = (0..n)
        .flat_map(|a| (a + 1..n).map(move |b| (a, b)))
        .min_by_key(|&(a, b)| c.pair_common[a][b]);
    if let Some((a, b)) = weakest {
        let _ = write!(
            s,
            "; weakest pair {}-{} {}",
            c.cameras[a], c.cameras[b], c.pair_common[a][b]
        );
    }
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
    job: &WandJob,
) -> Result<WandCalibration, CalibrateError> {
    let mut opts = WandOptions::new(job.wand_length);
    opts.min_pair_samples = job.min_pair_samples;
    opts.bundle.refine_intrinsics = job.refine_intrinsics;
    calibrate_wand(cameras, &c.samples, &opts).map_err(|error| {
        let hint = hint(&error);
        CalibrateError::Wand { error, hint }
    })
}

/// The first step of [`run`]: the samples collected, with the calibration they are for.
#[derive(Debug, Clone)]
pub struct WandCollected {
    /// The samples and their counts.
    pub collection: WandCollection,
    /// The calibration supplying the intrinsics.
    initial: Calibration,
    /// The web UI's calibration view (`--live` with `--ui`).
    view: Option<WandView>,
}

/// What `ocellus calibrate wand` found and wrote.
#[derive(Debug, Clone, Serialize)]
pub struct WandOutcome {
    /// What the recording held.
    pub collection: WandCollectionSummary,
    /// The bundle adjustment's report (also stored under `[metadata.wand]`).
    pub report: WandReport,
    /// The camera at the origin of the new calibration (the calibration's first).
    pub origin_camera: Option<String>,
    /// The calibration file written.
    pub out: PathBuf,
}

/// Checks the job, reads the intrinsics and collects the wand samples (from the recording
/// or live); an error when the recording holds none.
pub fn collect(
    job: &WandJob,
    progress: &dyn ProgressSink,
) -> Result<WandCollected, CalibrateError> {
    if !(job.wand_length > 0.0 && job.wand_length.is_finite()) {
        return Err(CalibrateError::Argument {
            flag: "wand-length",
            value: job.wand_length.to_string(),
            reason: "must be a positive distance in the calibration's unit".into(),
        });
    }
    let initial = Calibration::load(&job.calibration)?;
    let mut view = match &job.input {
        WandInput::Live(LiveOptions { ui: Some(ui), .. }) => Some(WandView::new(
            ui.feed.clone(),
            &initial.cameras,
            job.min_pair_samples,
        )),
        _ => None,
    };
    let result = collect_into(job, initial, view.as_mut(), progress);
    if let (Err(e), Some(v)) = (&result, view.as_mut()) {
        v.failed(&e.to_string());
    }
    result.map(|mut collected| {
        collected.view = view;
        collected
    })
}

/// [`collect`] once the job is checked and the intrinsics read.
fn collect_into(
    job: &WandJob,
    initial: Calibration,
    view: Option<&mut WandView>,
    progress: &dyn ProgressSink,
) -> Result<WandCollected, CalibrateError> {
    let names: Vec<&str> = initial.cameras.iter().map(|c| c.name()).collect();
    let (mut recording, source, what): (Box<dyn DetectionRecording>, PathBuf, &str) =
        match &job.input {
            WandInput::Live(opts) => (
                Box::new(LiveRecording::start(opts, &names)?),
                opts.rig.clone(),
                "collecting wand samples (Ctrl-C ends)",
            ),
            WandInput::Recording(path) => (
                open_recording(path, &job.calibration, &names)?,
                path.clone(),
                "reading wand recording",
            ),
        };
    progress.message(what);
    let collection = collect_samples(recording.as_mut(), &initial.cameras, progress, view)?;
    drop(recording);
    if collection.samples.is_empty() {
        let c = &collection.summary;
        let crowded: Vec<(String, usize)> = c
            .cameras
            .iter()
            .zip(&c.crowded)
            .filter(|(_, n)| **n > 0)
            .map(|(name, n)| (name.clone(), *n))
            .collect();
        if crowded.is_empty() {
            return Err(CalibrateError::EmptyRecording { path: source });
        }
        return Err(CalibrateError::CrowdedRecording {
            path: source,
            frames: c.frames,
            max: MAX_WAND_DETECTIONS,
            crowded,
        });
    }
    Ok(WandCollected {
        collection,
        initial,
        view: None,
    })
}

/// Calibrates from the samples of `collected` and writes the calibration to `--out`.
pub fn solve(job: &WandJob, collected: WandCollected) -> Result<WandOutcome, CalibrateError> {
    let WandCollected {
        collection,
        initial,
        mut view,
    } = collected;
    if let Some(v) = view.as_mut() {
        v.solving();
    }
    let outcome = solve_collection(job, collection, initial);
    if let Some(v) = view.as_mut() {
        match &outcome {
            Ok(o) => v.done(o),
            Err(e) => v.failed(&e.to_string()),
        }
    }
    outcome
}

/// [`solve`]'s calibration and file.
fn solve_collection(
    job: &WandJob,
    collection: WandCollection,
    initial: Calibration,
) -> Result<WandOutcome, CalibrateError> {
    let result = calibrate(&initial.cameras, &collection, job)?;
    let origin_camera = initial.cameras.first().map(|c| c.name().to_owned());
    let mut out = Calibration {
        cameras: result.cameras,
        metadata: initial.metadata,
    };
    // The old world frame no longer applies: the result is in camera 0's frame.
    out.metadata.remove(WORLD_KEY);
    insert_wand(&mut out.metadata, &result.report);
    out.save(&job.out)?;
    Ok(WandOutcome {
        collection: collection.summary,
        report: result.report,
        origin_camera,
        out: job.out.clone(),
    })
}

/// `ocellus calibrate wand`: [`collect`], then [`solve`].
pub fn run(job: &WandJob, progress: &dyn ProgressSink) -> Result<WandOutcome, CalibrateError> {
    let collected = collect(job, progress)?;
    solve(job, collected)
}

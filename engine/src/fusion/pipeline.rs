//! The fusion pipeline, free of transport: images (or recorded detections) of one frame
//! set in, a [`TracksMessage`] out.
//!
//! 1. [`FusionPipeline::detect`]: 2-D detection on every camera in parallel (rayon), in
//!    windows around the tracker's predictions projected into each camera, with a
//!    full-frame sweep every `full_sweep_every` sets and whenever a track is coasting or
//!    nothing is tracked yet.
//! 2. [`FusionPipeline::fuse`]: correspondence + DLT ([`ocellus_triangulate::correspondence`]),
//!    tracker (persistent IDs, rigid bodies), and the wire message.
//!
//! The live stage and `ocellus replay` both call these two functions, so a recording of
//! detections replayed through `fuse` gives the tracks the live run gave, bit for bit.
//! Nothing allocates per frame set after the first few.

use arrayvec::ArrayVec;
use nalgebra::Point2;
use ocellus_capture::detect::{DetectError, Detections, Detector, DetectorConfig, MAX_WINDOWS};
use ocellus_capture::image::ImageView;
use ocellus_triangulate::camera::CameraModel;
use ocellus_triangulate::correspondence::{
    CorrespondenceError, CorrespondenceOptions, Guide, MatchedPoint, Matcher,
};
use rayon::prelude::*;

use crate::tracker::{
    PointFlags, PoseSource, Predictions, RigidBodyConfig, Tracker, TrackerConfig, TrackerError,
    TrackerOutput, Views,
};
use crate::wire::{
    MAX_BODIES, MAX_POINTS, POINT_BODY_MEMBER, POINT_COASTING, POINT_RAYS, POINT_TENTATIVE,
    POSE_KABSCH, POSE_NONE, POSE_PREDICTED, POSE_RAYS, RigidBodyPose, TrackedPoint, TracksMessage,
};

/// Settings of the pipeline (from the rig file).
#[derive(Debug, Clone)]
pub struct PipelineConfig {
    /// Blob detection.
    pub detector: DetectorConfig,
    /// Half size of the detection window around each predicted marker, pixels. 24 px:
    /// a marker of ≤ 10 px radius moving ≤ 1.4 m/s at 2.5 m and 100 Hz stays inside.
    pub roi_half_size: u32,
    /// Full-frame sweep every this many frame sets (to find new markers). 10: new
    /// markers are found within 0.1 s at 100 Hz.
    pub full_sweep_every: u32,
    /// Cross-camera matching.
    pub correspondence: CorrespondenceOptions,
    /// Tracker.
    pub tracker: TrackerConfig,
    /// Rigid bodies.
    pub rigid_bodies: Vec<RigidBodyConfig>,
    /// Static-reflection masks, by camera name (the rig's `cameras[].masks`); cameras
    /// without an entry have none.
    pub masks: Vec<CameraMask>,
}

/// One camera's detection mask.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct CameraMask {
    /// The camera's name.
    pub camera: String,
    /// Masked pixel rectangles ([`Detector::set_mask`]).
    pub rects: Vec<ocellus_capture::detect::Rect>,
}

/// Mask changes made while a run is live (the web UI's mask editor), handed to the
/// fusion stage, which takes them before its next frame set. Cloned handles share one
/// queue. A run that records its session freezes it ([`MaskUpdates::freeze`]): the
/// recording's settings are the masks it started with, so they must stay in force. A take
/// (a recording started from the UI, [`crate::recorder::takes`]) holds it for as long as
/// it records ([`MaskUpdates::hold`]).
#[derive(Debug, Clone, Default)]
pub struct MaskUpdates {
    queue: std::sync::Arc<std::sync::Mutex<MaskQueue>>,
    pending: std::sync::Arc<std::sync::atomic::AtomicBool>,
    frozen: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

/// What [`MaskUpdates`] guards.
#[derive(Debug, Default)]
struct MaskQueue {
    /// Changes the stage has not taken yet.
    pending: Vec<CameraMask>,
    /// Every change accepted since the start, the newest per camera.
    accepted: Vec<CameraMask>,
    /// A take records: changes are refused until it ends.
    held: bool,
}

impl MaskUpdates {
    /// From now on, changes are refused (the run records its session).
    pub fn freeze(&self) {
        self.frozen
            .store(true, std::sync::atomic::Ordering::Relaxed);
    }

    /// Whether changes are refused for the rest of the run.
    pub fn is_frozen(&self) -> bool {
        self.frozen.load(std::sync::atomic::Ordering::Relaxed)
    }

    /// Refuses changes until [`MaskUpdates::release`], and returns every change accepted
    /// so far (the newest per camera): with the run's starting masks, the masks in force
    /// once the stage has taken what is pending ([`MaskUpdates::has_pending`]).
    pub fn hold(&self) -> Vec<CameraMask> {
        match self.queue.lock() {
            Ok(mut q) => {
                q.held = true;
                q.accepted.clone()
            }
            Err(_) => Vec::new(),
        }
    }

    /// Accepts changes again after [`MaskUpdates::hold`].
    pub fn release(&self) {
        if let Ok(mut q) = self.queue.lock() {
            q.held = false;
        }
    }

    /// Whether changes are held (a take records).
    pub fn is_held(&self) -> bool {
        self.queue.lock().map_or(true, |q| q.held)
    }

    /// Whether changes wait for the stage to take them.
    pub fn has_pending(&self) -> bool {
        self.pending.load(std::sync::atomic::Ordering::Acquire)
    }

    /// Queues one camera's new masks; false when frozen or held.
    pub fn push(&self, mask: CameraMask) -> bool {
        if self.is_frozen() {
            return false;
        }
        match self.queue.lock() {
            Ok(mut q) if !q.held => {
                q.pending.retain(|m| m.camera != mask.camera);
                q.accepted.retain(|m| m.camera != mask.camera);
                q.accepted.push(mask.clone());
                q.pending.push(mask);
                self.pending
                    .store(true, std::sync::atomic::Ordering::Release);
                true
            }
            _ => false,
        }
    }

    /// The queued changes, oldest first, if there are any. Costs one atomic load when
    /// there are none (the stage asks before every frame set).
    pub fn take(&self) -> Option<Vec<CameraMask>> {
        if !self
            .pending
            .swap(false, std::sync::atomic::Ordering::Acquire)
        {
            return None;
        }
        self.queue
            .lock()
            .ok()
            .map(|mut q| std::mem::take(&mut q.pending))
    }
}

impl CameraMask {
    /// The masks of a rig file's cameras (`cameras[].masks`), for the cameras that have
    /// any.
    pub fn of_rig(file: &crate::rig::RigFile) -> Vec<CameraMask> {
        file.cameras
            .iter()
            .filter(|c| !c.masks.is_empty())
            .map(|c| CameraMask {
                camera: c.name.clone(),
                rects: c.mask_rects(),
            })
            .collect()
    }
}

impl Default for PipelineConfig {
    fn default() -> Self {
        PipelineConfig {
            detector: DetectorConfig::default(),
            roi_half_size: 24,
            full_sweep_every: crate::rig::DEFAULT_FULL_SWEEP_EVERY,
            correspondence: CorrespondenceOptions::default(),
            tracker: TrackerConfig::default(),
            rigid_bodies: Vec::new(),
            masks: Vec::new(),
        }
    }
}

/// Why a frame set could not be fused.
#[derive(Debug, thiserror::Error)]
pub enum FusionError {
    /// Detection refused a camera's frame.
    #[error("camera '{camera}': detection failed: {source}")]
    Detect {
        /// Camera name.
        camera: String,
        /// Why.
        source: DetectError,
    },
    /// Wrong number of frames or detection lists.
    #[error("{given} frames/detection lists given for a rig of {cameras} cameras")]
    CameraCount {
        /// Given.
        given: usize,
        /// Cameras in the rig.
        cameras: usize,
    },
    /// A frame's size differs from its camera's calibrated size.
    #[error(
        "camera '{camera}': frame is {width}x{height}, the calibration says \
         {calib_width}x{calib_height}"
    )]
    FrameSize {
        /// Camera name.
        camera: String,
        /// Frame width.
        width: u32,
        /// Frame height.
        height: u32,
        /// Calibrated width.
        calib_width: u32,
        /// Calibrated height.
        calib_height: u32,
    },
    /// A mask names a camera the pipeline does not have.
    #[error("a detection mask names camera '{camera}', which is not one of the pipeline's")]
    MaskCamera {
        /// The name.
        camera: String,
    },
    /// Correspondence refused the frame set.
    #[error(transparent)]
    Correspondence(#[from] CorrespondenceError),
    /// The tracker refused the frame set.
    #[error(transparent)]
    Tracker(#[from] TrackerError),
}

/// What one [`FusionPipeline::detect`] call did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct DetectReport {
    /// Whether the whole frame was scanned (else ROI windows).
    pub full_frame: bool,
    /// Detections per camera.
    pub detections: [u16; crate::fusion::assembly::MAX_CAMERAS],
}

struct Worker {
    detector: Detector,
    detections: Detections,
    /// The last [`FusionPipeline::detect`] scanned a whole frame of this camera.
    full_frame: bool,
    windows: ArrayVec<[f64; 2], MAX_WINDOWS>,
    result: Result<(), DetectError>,
}

/// The pipeline of one rig.
pub struct FusionPipeline {
    cameras: Vec<CameraModel>,
    workers: Vec<Worker>,
    points2d: Vec<Vec<Point2<f64>>>,
    matcher: Matcher,
    matched: Vec<MatchedPoint>,
    tracker: Tracker,
    out: TrackerOutput,
    predictions: Predictions,
    /// The confirmed tracks' predictions at the set being fused, for the matcher.
    guides: ArrayVec<Guide, { crate::tracker::MAX_TRACKS }>,
    cfg: PipelineConfig,
    sets: u64,
    force_full: bool,
}

impl FusionPipeline {
    /// Replaces camera `camera`'s masks from the next [`FusionPipeline::detect`] on.
    pub fn set_mask(
        &mut self,
        camera: &str,
        rects: &[ocellus_capture::detect::Rect],
    ) -> Result<(), FusionError> {
        let Some(i) = self.cameras.iter().position(|c| c.name() == camera) else {
            return Err(FusionError::MaskCamera {
                camera: camera.to_owned(),
            });
        };
        self.workers[i]
            .detector
            .set_mask(rects)
            .map_err(|source| FusionError::Detect {
                camera: camera.to_owned(),
                source,
            })
    }

    /// A pipeline for `cameras` (the calibration's, in `cam_N` order).
    pub fn new(cameras: &[CameraModel], cfg: PipelineConfig) -> Result<Self, FusionError> {
        if let Some(m) = cfg
            .masks
            .iter()
            .find(|m| !cameras.iter().any(|c| c.name() == m.camera))
        {
            return Err(FusionError::MaskCamera {
                camera: m.camera.clone(),
            });
        }
        let mut workers = Vec::with_capacity(cameras.len());
        for c in cameras {
            let err = |source| FusionError::Detect {
                camera: c.name().to_owned(),
                source,
            };
            let mut detector = Detector::new(cfg.detector, c.size().0).map_err(err)?;
            if let Some(m) = cfg.masks.iter().find(|m| m.camera == c.name()) {
                detector.set_mask(&m.rects).map_err(err)?;
            }
            workers.push(Worker {
                detector,
                detections: Detections::new(),
                full_frame: false,
                windows: ArrayVec::new(),
                result: Ok(()),
            });
        }
        let mut matcher = Matcher::new(cameras, cfg.correspondence)?;
        // The detector reports at most `max_detections` per camera: sized for that, a
        // frame set does not make the matcher grow a buffer.
        matcher.reserve(cfg.detector.max_detections);
        let tracker = Tracker::new(cfg.tracker.clone(), &cfg.rigid_bodies)?;
        Ok(FusionPipeline {
            cameras: cameras.to_vec(),
            workers,
            // (Not `vec![Vec::with_capacity(..); n]`: a clone of a Vec keeps its length,
            // not its capacity, and every camera but the last would start empty.)
            points2d: (0..cameras.len())
                .map(|_| Vec::with_capacity(ocellus_capture::detect::MAX_DETECTIONS))
                .collect(),
            matcher,
            matched: Vec::with_capacity(MAX_POINTS),
            tracker,
            out: TrackerOutput::default(),
            predictions: Predictions::new(),
            guides: ArrayVec::new(),
            cfg,
            sets: 0,
            force_full: true,
        })
    }

    /// The rig's cameras.
    pub fn cameras(&self) -> &[CameraModel] {
        &self.cameras
    }

    /// The detections of the last [`FusionPipeline::detect`], per camera, raw pixels.
    pub fn detections(&self) -> &[Vec<Point2<f64>>] {
        &self.points2d
    }

    /// The tracker's output for the last fused set.
    pub fn tracker_output(&self) -> &TrackerOutput {
        &self.out
    }

    /// The 3-D points of the last fused set, before tracking.
    pub fn matched(&self) -> &[MatchedPoint] {
        &self.matched
    }

    /// Detects markers in one frame set (`frames[c]` for camera `c`, `None` where
    /// missing) taken at `t_ns`; the results are in [`FusionPipeline::detections`].
    pub fn detect(
        &mut self,
        frames: &[Option<ImageView<'_>>],
        t_ns: u64,
    ) -> Result<DetectReport, FusionError> {
        if frames.len() != self.cameras.len() {
            return Err(FusionError::CameraCount {
                given: frames.len(),
                cameras: self.cameras.len(),
            });
        }
        for (c, f) in frames.iter().enumerate() {
            if let Some(img) = f {
                let (w, h) = self.cameras[c].size();
                if img.width() != w || img.height() != h {
                    return Err(FusionError::FrameSize {
                        camera: self.cameras[c].name().to_owned(),
                        width: img.width(),
                        height: img.height(),
                        calib_width: w,
                        calib_height: h,
                    });
                }
            }
        }
        let full = self.force_full
            || self.cfg.full_sweep_every <= 1
            || self
                .sets
                .is_multiple_of(u64::from(self.cfg.full_sweep_every));
        // Windows around the predictions, projected into each camera.
        self.tracker.predict_at(t_ns, &mut self.predictions);
        if !full {
            let margin = f64::from(self.cfg.roi_half_size);
            for (w, cam) in self.workers.iter_mut().zip(&self.cameras) {
                w.windows.clear();
                let (width, height) = cam.size();
                for p in self.predictions.iter() {
                    let Ok(px) = cam.project(&p.position) else {
                        continue;
                    };
                    let inside = px.x > -margin
                        && px.y > -margin
                        && px.x < f64::from(width) + margin
                        && px.y < f64::from(height) + margin;
                    if inside && !w.windows.is_full() {
                        w.windows.push([px.x, px.y]);
                    }
                }
            }
        }
        let half = self.cfg.roi_half_size;
        self.workers
            .par_iter_mut()
            .zip(frames.par_iter())
            .for_each(|(w, f)| {
                w.full_frame = full && f.is_some();
                w.result = match f {
                    None => {
                        w.detections.clear();
                        Ok(())
                    }
                    Some(img) if full => w.detector.detect(img, &mut w.detections),
                    Some(img) => w
                        .detector
                        .detect_roi(img, &w.windows, half, &mut w.detections),
                };
            });
        let mut report = DetectReport {
            full_frame: full,
            ..DetectReport::default()
        };
        for c in 0..self.workers.len() {
            let r = std::mem::replace(&mut self.workers[c].result, Ok(()));
            r.map_err(|source| FusionError::Detect {
                camera: self.cameras[c].name().to_owned(),
                source,
            })?;
            let pts = &mut self.points2d[c];
            pts.clear();
            pts.extend(
                self.workers[c]
                    .detections
                    .iter()
                    .map(|d| Point2::new(d.x, d.y)),
            );
            report.detections[c] = pts.len() as u16;
        }
        Ok(report)
    }

    /// Camera `camera`'s blobs (with their bounding boxes) from the last
    /// [`FusionPipeline::detect`], when it scanned that camera's whole frame; `None` after
    /// an ROI scan, a missing frame, or recorded detections.
    pub fn full_frame_blobs(&self, camera: usize) -> Option<&[ocellus_capture::detect::Detection]> {
        let w = self.workers.get(camera)?;
        w.full_frame.then_some(w.detections.as_slice())
    }

    /// Replaces the current detections with recorded ones (for replay).
    pub fn set_detections<D: AsRef<[Point2<f64>]>>(
        &mut self,
        detections: &[D],
    ) -> Result<(), FusionError> {
        for w in &mut self.workers {
            w.full_frame = false;
        }
        if detections.len() != self.cameras.len() {
            return Err(FusionError::CameraCount {
                given: detections.len(),
                cameras: self.cameras.len(),
            });
        }
        for (dst, src) in self.points2d.iter_mut().zip(detections) {
            dst.clear();
            dst.extend_from_slice(src.as_ref());
        }
        Ok(())
    }

    /// Matches, triangulates and tracks the current detections of the set taken at
    /// `t_ns`, and writes the points and bodies into `msg` (stamps and frame index are the
    /// caller's). `triangulated` is called between triangulation and tracking (the live
    /// stage stamps it).
    pub fn fuse(
        &mut self,
        t_ns: u64,
        msg: &mut TracksMessage,
        mut triangulated: impl FnMut(),
    ) -> Result<(), FusionError> {
        // Track-guided correspondence: the confirmed tracks' predictions at this set's
        // stamp find their markers first. Computed here, not taken from `detect`, so a
        // replay (recorded detections, no `detect`) matches exactly as the live run did.
        self.tracker.predict_at(t_ns, &mut self.predictions);
        self.guides.clear();
        for p in self.predictions.iter().filter(|p| p.id != 0) {
            self.guides.push(Guide {
                track: p.id,
                position: p.position,
                sigma: p.sigma,
            });
        }
        self.matcher
            .solve_guided(&self.points2d, &self.guides, &mut self.matched)?;
        triangulated();
        let views = Views {
            cameras: &self.cameras,
            detections: &self.points2d,
        };
        self.tracker
            .update_with_views(t_ns, &self.matched, &views, &mut self.out)?;
        self.sets += 1;
        // Re-acquire on the whole frame when a track is lost or nothing is tracked.
        self.force_full = self.out.points.is_empty()
            || self
                .out
                .points
                .iter()
                .any(|p| p.flags.contains(PointFlags::COASTING));
        write_message(&self.out, msg);
        Ok(())
    }
}

/// Fills the points and bodies of `msg` from a tracker frame.
pub fn write_message(out: &TrackerOutput, msg: &mut TracksMessage) {
    let mut n = 0;
    for p in out.points.iter().take(MAX_POINTS) {
        let mut flags = 0;
        if p.flags.contains(PointFlags::TENTATIVE) {
            flags |= POINT_TENTATIVE;
        }
        if p.flags.contains(PointFlags::COASTING) {
            flags |= POINT_COASTING;
        }
        if p.flags.contains(PointFlags::BODY_MEMBER) {
            flags |= POINT_BODY_MEMBER;
        }
        if p.flags.contains(PointFlags::RAYS) {
            flags |= POINT_RAYS;
        }
        msg.points[n] = TrackedPoint {
            id: p.id,
            flags,
            camera_mask: p.camera_mask,
            body_id: p.body.map_or(u32::MAX, |b| b.body_id),
            position: [p.position.x, p.position.y, p.position.z],
            error_px: p.error_px,
            speed: p.velocity.norm(),
            reserved: 0,
        };
        n += 1;
    }
    msg.points[n..].fill(TrackedPoint::default());
    msg.n_points = n as u32;
    let mut nb = 0;
    for b in out.bodies.iter().take(MAX_BODIES) {
        msg.bodies[nb] = RigidBodyPose {
            id: b.id,
            method: match b.source {
                PoseSource::Kabsch => POSE_KABSCH,
                PoseSource::RayFallback => POSE_RAYS,
                PoseSource::Predicted => POSE_PREDICTED,
                PoseSource::Lost => POSE_NONE,
            },
            markers: u32::from(b.markers_used),
            reserved: 0,
            position: [b.position.x, b.position.y, b.position.z],
            quaternion: b.quaternion_wxyz(),
            residual: b.residual,
        };
        nb += 1;
    }
    msg.bodies[nb..].fill(RigidBodyPose::default());
    msg.n_bodies = nb as u32;
}

#[cfg(test)]
mod mask_tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use ocellus_capture::detect::Rect;
    use ocellus_capture::image::{ImageBuf, PixelFormat};

    fn rect(x0: u32, y0: u32, x1: u32, y1: u32) -> Rect {
        Rect { x0, y0, x1, y1 }
    }

    #[test]
    fn masks_changed_while_running_take_effect_at_the_next_detection() {
        let cameras = crate::sim::cameras::demo_cameras(2).unwrap();
        let mut pipeline = FusionPipeline::new(&cameras, PipelineConfig::default()).unwrap();
        let (w, h) = cameras[0].size();
        let mut img = ImageBuf::new(w, h, PixelFormat::Gray8).unwrap();
        for y in 96..=104u32 {
            for x in 96..=104u32 {
                img.data_mut()[(y * w + x) as usize] = 250;
            }
        }
        let frames = [Some(img.view()), None];
        pipeline.detect(&frames, 1_000_000_000).unwrap();
        assert_eq!(pipeline.full_frame_blobs(0).unwrap().len(), 1);
        pipeline
            .set_mask("cam0", &[rect(90, 90, 111, 111)])
            .unwrap();
        pipeline.detect(&frames, 1_010_000_000).unwrap();
        assert_eq!(pipeline.full_frame_blobs(0).unwrap().len(), 0);
        pipeline.set_mask("cam0", &[]).unwrap();
        pipeline.detect(&frames, 1_020_000_000).unwrap();
        assert_eq!(pipeline.full_frame_blobs(0).unwrap().len(), 1);
        assert!(matches!(
            pipeline.set_mask("cam9", &[]),
            Err(FusionError::MaskCamera { .. })
        ));
    }

    #[test]
    fn mask_updates_coalesce_per_camera_and_a_frozen_queue_refuses() {
        let u = MaskUpdates::default();
        assert!(u.take().is_none());
        let m = |camera: &str, n: u32| CameraMask {
            camera: camera.into(),
            rects: vec![rect(0, 0, n, n)],
        };
        let other = u.clone();
        assert!(other.push(m("a", 1)));
        assert!(other.push(m("b", 2)));
        assert!(other.push(m("a", 3)));
        // The newest edit of each camera, in the order they were last made.
        assert_eq!(u.take().unwrap(), vec![m("b", 2), m("a", 3)]);
        assert!(u.take().is_none());
        u.freeze();
        assert!(other.is_frozen());
        assert!(!other.push(m("a", 4)));
        assert!(u.take().is_none());
    }
}

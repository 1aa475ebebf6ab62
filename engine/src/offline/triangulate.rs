//! `ocellus triangulate`: the offline tool from recorded 2-D observations to 3-D points.
//!
//! Input rows `frame,camera,x,y` (camera = a `name` of the calibration file; raw, distorted
//! pixels; any number of rows per camera per frame; which detection is which marker is
//! unknown). Rows of one frame must be contiguous (frames may come in any order); the tool
//! holds one frame at a time, so memory does not grow with the file. Output rows
//! `frame,point,x,y,z,error_px,cameras` with `error_px` the RMS reprojection error and
//! `cameras` the names joined by `;`, in the calibration file's unit.
//!
//! The output is written to a temporary file beside `--out` and renamed over it only when
//! every input row has been processed, so a failure never leaves a half-written file (nor
//! clobbers an older one).

use std::io::Write;

use ocellus_files::{Output, Replace};
use std::path::PathBuf;

use ocellus_triangulate::calibrate::report::recorded_residual_px;
use ocellus_triangulate::calibration_file::{Calibration, CalibrationError};
use ocellus_triangulate::correspondence::{
    CorrespondenceError, CorrespondenceOptions, MatchedPoint, Matcher, TrackingVolume, gates,
};
use ocellus_triangulate::dlt::PixelObservation;
use ocellus_triangulate::refine::{self, RefineOptions};

use crate::observations::{ObservationError, ObservationFrame, ObservationReader};

/// Settings of one run.
#[derive(Debug, Clone)]
pub struct TriangulateJob {
    /// The anipose-format calibration file.
    pub calibration: PathBuf,
    /// The observations CSV (`frame,camera,x,y`).
    pub points: PathBuf,
    /// Where to write `frame,point,x,y,z,error_px,cameras`.
    pub out: PathBuf,
    /// Refine each point by Levenberg–Marquardt on its reprojection error.
    pub refine: bool,
    /// Largest per-view reprojection error a point may keep, pixels; `None`: from the
    /// calibration's recorded residual ([`gates`]).
    pub max_error_px: Option<f64>,
    /// Largest epipolar distance of a seed pair, pixels; `None`: twice the reprojection
    /// gate ([`gates`]).
    pub epipolar_gate_px: Option<f64>,
    /// Optional tracking volume; points outside it are dropped as ghosts.
    pub volume: Option<TrackingVolume>,
}

/// What a run did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TriangulateReport {
    /// The reprojection gate used, pixels.
    pub max_error_px: f64,
    /// The epipolar gate used, pixels.
    pub epipolar_gate_px: f64,
    /// The calibration's recorded residual the gates were derived from, if any.
    pub residual_px: Option<f64>,
    /// Observation rows read.
    pub observations: u64,
    /// Frames processed.
    pub frames: u64,
    /// 3-D points written.
    pub points: u64,
    /// Observations that ended up in no point.
    pub unmatched: u64,
}

/// Why the tool failed. Every variant names the file (and line) at fault.
#[derive(Debug, thiserror::Error)]
pub enum TriangulateToolError {
    /// The output could not be written (names the file).
    #[error(transparent)]
    Output(#[from] ocellus_files::OutputError),
    /// The calibration file could not be used.
    #[error(transparent)]
    Calibration(#[from] Box<CalibrationError>),
    /// A file could not be opened, read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The observations file is unreadable or has a bad header or row (named by line).
    #[error(transparent)]
    Observations(#[from] ObservationError),
    /// The settings are out of range.
    #[error("invalid triangulation settings: {source}")]
    Settings {
        /// Why.
        source: CorrespondenceError,
    },
    /// A camera name cannot be written into the output's `cameras` column.
    #[error(
        "{path}: camera name `{name}` contains `{ch}`, which the output's `cameras` column \
         cannot carry; rename the camera"
    )]
    CameraName {
        /// The calibration file.
        path: PathBuf,
        /// The name.
        name: String,
        /// The offending character.
        ch: char,
    },
    /// Correspondence refused the frame.
    #[error("{path}: frame {frame} (ending at line {line}): {source}")]
    Frame {
        /// The file.
        path: PathBuf,
        /// The frame.
        frame: u64,
        /// Last line of the frame.
        line: u64,
        /// Why.
        source: CorrespondenceError,
    },
}

/// Runs the tool. The output appears only if the whole input was processed.
pub fn run(job: &TriangulateJob) -> Result<TriangulateReport, TriangulateToolError> {
    let calib = Calibration::load(&job.calibration).map_err(Box::new)?;
    let residual_px = recorded_residual_px(&calib.metadata);
    let (max_error_px, epipolar_gate_px) =
        gates(job.max_error_px, job.epipolar_gate_px, residual_px);
    let opts = CorrespondenceOptions {
        volume: job.volume,
        ..CorrespondenceOptions::default()
    }
    .with_gates((max_error_px, epipolar_gate_px));
    let mut matcher = Matcher::new(&calib.cameras, opts)
        .map_err(|source| TriangulateToolError::Settings { source })?;
    for c in &calib.cameras {
        if let Some(ch) = c
            .name()
            .chars()
            .find(|ch| matches!(ch, ',' | ';' | '"' | '\n' | '\r'))
        {
            return Err(TriangulateToolError::CameraName {
                path: job.calibration.clone(),
                name: c.name().to_owned(),
                ch,
            });
        }
    }
    let names: Vec<&str> = calib.cameras.iter().map(|c| c.name()).collect();
    let mut reader = ObservationReader::open(&job.points, &job.calibration, &names)?;

    // The CSV appears whole and only on success (a device node such as /dev/null is
    // written in place, never replaced).
    let mut out = Output::create(&job.out, Replace::Yes)?;
    let report = process(job, &mut reader, &mut out, &mut matcher)?;
    out.commit()?;
    Ok(TriangulateReport {
        max_error_px,
        epipolar_gate_px,
        residual_px,
        ..report
    })
}

fn process<R: std::io::Read, W: Write>(
    job: &TriangulateJob,
    reader: &mut ObservationReader<R>,
    writer: &mut W,
    matcher: &mut Matcher,
) -> Result<TriangulateReport, TriangulateToolError> {
    let io_err = |source: std::io::Error| TriangulateToolError::Io {
        path: job.out.clone(),
        source,
    };
    writeln!(writer, "frame,point,x,y,z,error_px,cameras").map_err(io_err)?;

    let mut report = TriangulateReport::default();
    let mut buf = ObservationFrame::new(matcher.cameras().len());
    let mut out = Vec::new();
    while reader.next_frame(&mut buf)? {
        flush(job, matcher, &buf, &mut out, writer, &mut report)?;
    }
    report.observations = reader.observations();
    Ok(report)
}

fn flush<W: Write>(
    job: &TriangulateJob,
    matcher: &mut Matcher,
    buf: &ObservationFrame,
    out: &mut Vec<MatchedPoint>,
    writer: &mut W,
    report: &mut TriangulateReport,
) -> Result<(), TriangulateToolError> {
    matcher
        .solve(&buf.per_camera, out)
        .map_err(|source| TriangulateToolError::Frame {
            path: job.points.clone(),
            frame: buf.frame,
            line: buf.last_line,
            source,
        })?;
    let io_err = |source: std::io::Error| TriangulateToolError::Io {
        path: job.out.clone(),
        source,
    };
    let total: usize = buf.per_camera.iter().map(Vec::len).sum();
    let mut used = 0;
    for (k, m) in out.iter().enumerate() {
        used += m.views.len();
        let mut t = m.triangulation.clone();
        if job.refine {
            let obs: arrayvec::ArrayVec<
                PixelObservation<'_>,
                { ocellus_triangulate::dlt::MAX_VIEWS },
            > = m
                .views
                .iter()
                .map(|&(c, d)| PixelObservation {
                    camera: &matcher.cameras()[c as usize],
                    pixel: buf.per_camera[c as usize][d as usize],
                    weight: 1.0,
                })
                .collect();
            if let Ok(r) = refine::refine_point(&obs, t.point, &RefineOptions::default())
                && let Ok(better) = ocellus_triangulate::dlt::with_errors(
                    &obs,
                    r.point,
                    t.ambiguity,
                    t.max_ray_angle_rad,
                )
                && better.rms_px <= t.rms_px
            {
                t = better;
            }
        }
        write!(
            writer,
            "{},{},{},{},{},{:.6},",
            buf.frame, k, t.point.x, t.point.y, t.point.z, t.rms_px
        )
        .map_err(io_err)?;
        for (i, &(c, _)) in m.views.iter().enumerate() {
            if i > 0 {
                writer.write_all(b";").map_err(io_err)?;
            }
            writer
                .write_all(matcher.cameras()[c as usize].name().as_bytes())
                .map_err(io_err)?;
        }
        writer.write_all(b"\n").map_err(io_err)?;
        report.points += 1;
    }
    report.unmatched += (total - used) as u64;
    report.frames += 1;
    Ok(())
}

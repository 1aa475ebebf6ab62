//! `ocellus replay` and `ocellus export`: the commands over a session recording.

use std::path::{Path, PathBuf};

use ocellus_clock::monotonic_ns;
use serde::Serialize;

use super::export::{self, LengthUnit, TracksCsv};
use super::{Replay, SessionError, SessionRecording, Tail, io};

/// What `ocellus replay` does.
#[derive(Debug, Clone)]
pub struct ReplayJob {
    /// The session directory.
    pub recording: PathBuf,
    /// Write the replayed tracks as CSV here (must not exist).
    pub out: Option<PathBuf>,
    /// Write the replayed rigid bodies as CSV here (must not exist).
    pub bodies: Option<PathBuf>,
    /// Write the summary JSON here.
    pub summary: Option<PathBuf>,
    /// The calibration's length unit.
    pub unit: LengthUnit,
}

/// The summary of a replay (`--summary FILE.json`).
#[derive(Debug, Clone, Serialize)]
pub struct ReplaySummary {
    /// The session directory.
    pub recording: PathBuf,
    /// Frame sets replayed.
    pub sets: u64,
    /// Point rows written to `--out`.
    pub point_rows: u64,
    /// Sets whose replayed tracks differ from the recorded live ones in any bit.
    pub differing_sets: u64,
    /// Record index of the first differing set.
    pub first_difference: Option<u64>,
    /// Largest replayed-vs-live distance of a point ID, mm.
    pub max_position_diff_mm: f64,
    /// Frame sets the recorder had dropped (gaps the replay ran across).
    pub recorder_dropped: u64,
    /// How the recording ended.
    pub tail: String,
    /// Whether it ended with the recorder's end record.
    pub complete: bool,
    /// Span of the recording, first to last exposure, s.
    pub recorded_seconds: f64,
    /// Wall time of the replay, s.
    pub replay_seconds: f64,
    /// `recorded_seconds / replay_seconds`: how many times faster than real time.
    pub speed_vs_real_time: f64,
}

fn write_json<T: Serialize>(path: &Path, value: &T) -> Result<(), SessionError> {
    let json = serde_json::to_string_pretty(value).map_err(|e| SessionError::Invalid {
        dir: path.to_owned(),
        reason: e.to_string(),
    })?;
    std::fs::write(path, json + "\n").map_err(io(path, "write"))
}

/// Runs `ocellus replay`.
pub fn replay(job: &ReplayJob) -> Result<ReplaySummary, SessionError> {
    let rec = SessionRecording::open(&job.recording)?;
    let mut replay = Replay::new(&rec)?;
    let out = job
        .out
        .as_deref()
        .map(|p| export::create_new(p).map(|w| (p, w)))
        .transpose()?;
    let bodies = job.bodies.as_deref().map(export::create_new).transpose()?;
    let mut csv = match out {
        Some((p, w)) => Some(TracksCsv::new(w, bodies, job.unit, p)?),
        None => None,
    };
    let started = monotonic_ns();
    let (mut first, mut last) = (None, 0u64);
    while let Some((set, msg)) = replay.next_set()? {
        first.get_or_insert(set.live.stamps.exposure_ns);
        last = set.live.stamps.exposure_ns;
        if let Some(c) = csv.as_mut() {
            c.write(msg)?;
        }
    }
    let point_rows = csv.as_ref().map_or(0, TracksCsv::rows);
    // The CSVs appear only now, whole: a replay that failed above left nothing behind.
    if let Some(c) = csv {
        let (points, bodies) = c.finish()?;
        points.commit()?;
        if let Some(b) = bodies {
            b.commit()?;
        }
    }
    let elapsed = (monotonic_ns() - started) as f64 * 1e-9;
    let recorded = last.saturating_sub(first.unwrap_or(last)) as f64 * 1e-9;
    let stats = replay.stats().clone();
    let tail = replay
        .tail()
        .cloned()
        .unwrap_or(Tail::Unfinished { records: 0 });
    let summary = ReplaySummary {
        recording: job.recording.clone(),
        sets: stats.sets,
        point_rows,
        differing_sets: stats.differing_sets,
        first_difference: stats.first_difference,
        max_position_diff_mm: stats.max_position_diff * job.unit.to_mm(),
        recorder_dropped: stats.recorder_dropped,
        tail: tail.to_string(),
        complete: matches!(tail, Tail::Clean { .. }),
        recorded_seconds: recorded,
        replay_seconds: elapsed,
        speed_vs_real_time: if elapsed > 0.0 {
            recorded / elapsed
        } else {
            0.0
        },
    };
    if let Some(p) = &job.summary {
        write_json(p, &summary)?;
    }
    Ok(summary)
}

/// Output format of `ocellus export`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ExportFormat {
    /// The tracks CSV.
    Csv,
    /// C3D.
    C3d,
}

impl std::str::FromStr for ExportFormat {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "csv" => Ok(ExportFormat::Csv),
            "c3d" => Ok(ExportFormat::C3d),
            _ => Err(format!("format `{s}`: give csv or c3d")),
        }
    }
}

/// What `ocellus export` does.
#[derive(Debug, Clone)]
pub struct ExportJob {
    /// The session directory.
    pub recording: PathBuf,
    /// The format.
    pub format: ExportFormat,
    /// The output file (must not exist).
    pub out: PathBuf,
    /// CSV only: also write the rigid bodies here.
    pub bodies: Option<PathBuf>,
    /// The calibration's length unit.
    pub unit: LengthUnit,
}

/// Runs `ocellus export`: the recorded live tracks (what `ocellus replay` reproduces).
pub fn export(job: &ExportJob) -> Result<export::ExportReport, SessionError> {
    let rec = SessionRecording::open(&job.recording)?;
    match job.format {
        ExportFormat::Csv => export::export_csv(&rec, &job.out, job.bodies.as_deref(), job.unit),
        ExportFormat::C3d => {
            if let Some(b) = &job.bodies {
                return Err(SessionError::Invalid {
                    dir: b.clone(),
                    reason: "--bodies is for --format csv; C3D holds the markers only".into(),
                });
            }
            export::export_c3d(&rec, &job.out, job.unit)
        }
    }
}

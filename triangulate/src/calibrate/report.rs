//! Calibration reports as tables for the calibration file's `[metadata]` section
//! ([`crate::calibration_file::Calibration::metadata`]).
//!
//! A wand calibration goes under `[metadata.wand]`, an intrinsic calibration under
//! `[metadata.intrinsics.<camera>]`; per-camera figures are tables keyed by camera name,
//! lengths are in the calibration's unit, pixel figures end in `_px`. Values that do not
//! exist (a camera without observations) are left out: TOML has no null.

use toml::{Table, Value};

use super::intrinsics::{IntrinsicsReport, IntrinsicsWarning};
use super::wand::WandReport;

/// Metadata key of a wand calibration's report.
pub const WAND_KEY: &str = "wand";
/// Metadata key of a board-based rig calibration's report (`ocellus calibrate rig`).
pub const BOARD_KEY: &str = "board";
/// Metadata key of the intrinsic calibrations' reports (a table per camera).
pub const INTRINSICS_KEY: &str = "intrinsics";

fn int(n: usize) -> Value {
    Value::Integer(i64::try_from(n).unwrap_or(i64::MAX))
}

/// The calibration's own residual as recorded in its `[metadata]`: the largest per-camera
/// reprojection RMS of the extrinsic calibration (`[metadata.wand] per_camera_rms_px`, or
/// `[metadata.board]` of a board-based rig calibration),
/// or, for a file with intrinsics only, the largest `[metadata.intrinsics.<camera>]
/// rms_px`. `None` when nothing is recorded (a hand-written or simulated calibration).
pub fn recorded_residual_px(metadata: &Table) -> Option<f64> {
    let largest = |values: &mut dyn Iterator<Item = f64>| {
        values
            .filter(|v| v.is_finite() && *v >= 0.0)
            .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v))))
    };
    let float = |v: &Value| v.as_float().or_else(|| v.as_integer().map(|i| i as f64));
    let extrinsic = [WAND_KEY, BOARD_KEY].iter().find_map(|key| {
        metadata
            .get(*key)
            .and_then(|w| w.get("per_camera_rms_px"))
            .and_then(Value::as_table)
            .and_then(|t| largest(&mut t.values().filter_map(float)))
    });
    extrinsic.or_else(|| {
        metadata
            .get(INTRINSICS_KEY)
            .and_then(Value::as_table)
            .and_then(|t| {
                largest(&mut t.values().filter_map(|c| c.get("rms_px")).filter_map(float))
            })
    })
}

/// The wand report as a table.
pub fn wand_table(r: &WandReport) -> Table {
    let mut t = Table::new();
    let mut rms = Table::new();
    let mut obs = Table::new();
    for (i, name) in r.cameras.iter().enumerate() {
        if let Some(Some(v)) = r.per_camera_rms_px.get(i) {
            rms.insert(name.clone(), Value::Float(*v));
        }
        if let Some(n) = r.per_camera_observations.get(i) {
            obs.insert(name.clone(), int(*n));
        }
    }
    t.insert("per_camera_rms_px".into(), Value::Table(rms));
    t.insert("per_camera_observations".into(), Value::Table(obs));
    if let Some(v) = r.wand_length_rms_error {
        t.insert("wand_length_rms_error".into(), Value::Float(v));
    }
    if let Some(v) = r.wand_length_mean {
        t.insert("wand_length_mean".into(), Value::Float(v));
    }
    t.insert("samples_used".into(), int(r.samples_used));
    t.insert("samples_total".into(), int(r.samples_total));
    t.insert("root_camera".into(), Value::String(r.root_camera.clone()));
    t.insert("skipped_observations".into(), int(r.skipped_observations));
    t.insert("rejected_observations".into(), int(r.rejected_observations));
    t.insert("labelled_observations".into(), int(r.labelled_observations));
    t.insert("iterations".into(), int(r.iterations));
    t.insert(
        "termination".into(),
        Value::String(format!("{:?}", r.termination)),
    );
    let pairs = r
        .pairs
        .iter()
        .map(|p| {
            let mut e = Table::new();
            e.insert(
                "cameras".into(),
                Value::Array(vec![Value::String(p.a.clone()), Value::String(p.b.clone())]),
            );
            e.insert("common_samples".into(), int(p.common_samples));
            e.insert("inlier_samples".into(), int(p.inlier_samples));
            if let Some(m) = p.median_error_px {
                e.insert("median_error_px".into(), Value::Float(m));
            }
            e.insert("length_samples".into(), int(p.length_samples));
            if let Some(v) = p.length_spread {
                e.insert("length_spread".into(), Value::Float(v));
            }
            e.insert("in_tree".into(), Value::Boolean(p.in_tree));
            Value::Table(e)
        })
        .collect();
    t.insert("pairs".into(), Value::Array(pairs));
    t
}

/// The intrinsic report as a table.
pub fn intrinsics_table(r: &IntrinsicsReport) -> Table {
    let mut t = Table::new();
    t.insert("rms_px".into(), Value::Float(r.rms_px));
    t.insert(
        "per_view_rms_px".into(),
        // Unusable views as -1: TOML arrays cannot hold a null.
        Value::Array(
            r.per_view_rms_px
                .iter()
                .map(|v| Value::Float(v.unwrap_or(-1.0)))
                .collect(),
        ),
    );
    t.insert(
        "rejected_views".into(),
        Value::Array(r.rejected_views.iter().map(|&v| int(v)).collect()),
    );
    t.insert(
        "coverage_fraction".into(),
        Value::Float(r.coverage.fraction),
    );
    t.insert("iterations".into(), int(r.iterations));
    let warnings = r
        .warnings
        .iter()
        .map(|w| {
            Value::String(match w {
                IntrinsicsWarning::PoorCoverage { fraction, .. } => {
                    format!("poor image coverage ({:.0} % of cells)", 100.0 * fraction)
                }
                IntrinsicsWarning::ViewsRejected { views } => format!("views rejected: {views:?}"),
                IntrinsicsWarning::ViewsSkipped { views } => format!("views skipped: {views:?}"),
                IntrinsicsWarning::NotConverged => "optimiser did not converge".to_owned(),
                IntrinsicsWarning::K3Fixed { reason } => format!("k3 held at 0: {reason}"),
            })
        })
        .collect();
    t.insert("warnings".into(), Value::Array(warnings));
    // One standard deviation per estimated parameter (fixed ones left out).
    let sd = &r.std_dev;
    let mut std = Table::new();
    for (key, v) in [
        ("fx", Some(sd.fx)),
        ("fy", Some(sd.fy)),
        ("cx", Some(sd.cx)),
        ("cy", Some(sd.cy)),
        ("skew", sd.skew),
        ("k1", sd.distortion[0]),
        ("k2", sd.distortion[1]),
        ("p1", sd.distortion[2]),
        ("p2", sd.distortion[3]),
        ("k3", sd.distortion[4]),
    ] {
        if let Some(v) = v {
            std.insert(key.into(), Value::Float(v));
        }
    }
    t.insert("std_dev".into(), Value::Table(std));
    t
}

/// Puts a wand report into a `[metadata]` table (replacing an earlier one).
pub fn insert_wand(metadata: &mut Table, r: &WandReport) {
    metadata.insert(WAND_KEY.into(), Value::Table(wand_table(r)));
}

/// Puts camera `camera`'s intrinsic report into a `[metadata]` table.
pub fn insert_intrinsics(metadata: &mut Table, camera: &str, r: &IntrinsicsReport) {
    let entry = metadata
        .entry(INTRINSICS_KEY)
        .or_insert_with(|| Value::Table(Table::new()));
    if !entry.is_table() {
        *entry = Value::Table(Table::new());
    }
    if let Value::Table(t) = entry {
        t.insert(camera.into(), Value::Table(intrinsics_table(r)));
    }
}

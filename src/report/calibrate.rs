//! What `ocellus calibrate …` prints: the target search, the intrinsic and wand reports,
//! the wand collection's counts and coverage, the world frame and the files written.

use std::fmt::Write as _;
use std::io::Write as _;
use std::path::Path;

use ocellus_engine::calibrate::board_rig::BoardRigOutcome;
use ocellus_engine::calibrate::coverage::DEFAULT_GRID;
use ocellus_engine::calibrate::intrinsics::{IntrinsicsOutcome, TargetSearch};
use ocellus_engine::calibrate::wand::{MAX_WAND_DETECTIONS, WandCollectionSummary, WandOutcome};
use ocellus_engine::calibrate::world::{WorldFit, WorldOutcome};
use ocellus_triangulate::calibrate::intrinsics::IntrinsicsWarning;
use ocellus_triangulate::calibrate::wand::{PairReport, WandReport};

fn print(text: &str) -> std::io::Result<()> {
    let mut out = std::io::stdout().lock();
    out.write_all(text.as_bytes())?;
    out.flush()
}

/// A file's name, for the per-image lines.
fn file_name(p: &Path) -> String {
    p.file_name()
        .map_or_else(String::new, |n| n.to_string_lossy().into_owned())
}

/// A coverage grid of `grid = (columns, rows)` cells (counts row-major): one line per row,
/// each cell's count right-aligned, empty cells shown as `.` so that holes stand out.
fn coverage_rows(s: &mut String, indent: &str, grid: (u32, u32), counts: &[usize]) {
    for row in 0..grid.1 as usize {
        s.push_str(indent);
        s.push('|');
        for col in 0..grid.0 as usize {
            match counts.get(row * grid.0 as usize + col) {
                Some(0) | None => {
                    let _ = write!(s, "{:>6}", ".");
                }
                Some(n) => {
                    let _ = write!(s, "{n:>6}");
                }
            }
        }
        s.push_str(" |\n");
    }
}

/// `{target}: found in N of M images`.
pub fn targets_found(s: &TargetSearch) -> std::io::Result<()> {
    print(&format!(
        "{}: found in {} of {} images\n",
        s.target,
        s.found(),
        s.images.len()
    ))
}

/// The intrinsic calibration's report, with the image names.
fn intrinsics_text(o: &IntrinsicsOutcome) -> String {
    let r = &o.report;
    let mut s = String::new();
    for m in &o.missed {
        let _ = writeln!(
            s,
            "  {}: target not found: {}",
            file_name(&m.path),
            m.reason
        );
    }
    let _ = writeln!(s, "per-view reprojection RMS:");
    for (i, v) in o.views.iter().enumerate() {
        let rms = r.per_view_rms_px.get(i).copied().flatten();
        let tag = if r.rejected_views.contains(&i) {
            " REJECTED (outlier)"
        } else if rms.is_none() {
            " SKIPPED (degenerate view)"
        } else {
            ""
        };
        let rms = rms.map_or("-".to_owned(), |v| format!("{v:.3} px"));
        let _ = writeln!(s, "  {}: {rms}{tag}", file_name(v));
    }
    let d = &o.distortion;
    let _ = writeln!(
        s,
        "overall RMS {:.3} px over {} views ({} rejected), {} iterations",
        r.rms_px,
        o.views.len() - r.rejected_views.len(),
        r.rejected_views.len(),
        r.iterations
    );
    let sd = &r.std_dev;
    let pm = |v: Option<f64>| v.map_or(" (fixed)".to_owned(), |v| format!(" ± {v:.5}"));
    let _ = writeln!(
        s,
        "fx {:.3} ± {:.3}  fy {:.3} ± {:.3}  cx {:.3} ± {:.3}  cy {:.3} ± {:.3}  size {}x{}",
        o.fx, sd.fx, o.fy, sd.fy, o.cx, sd.cx, o.cy, sd.cy, o.image_size.0, o.image_size.1
    );
    let _ = writeln!(
        s,
        "distortion k1 {:.5}{}  k2 {:.5}{}  p1 {:.5}{}  p2 {:.5}{}  k3 {:.5}{}",
        d[0],
        pm(sd.distortion[0]),
        d[1],
        pm(sd.distortion[1]),
        d[2],
        pm(sd.distortion[2]),
        d[3],
        pm(sd.distortion[3]),
        d[4],
        pm(sd.distortion[4])
    );
    let _ = writeln!(s, "(± one standard deviation, from the fit's covariance)");
    let cov = &r.coverage;
    let _ = writeln!(
        s,
        "coverage ({}x{} cells, target points per cell; `.` = none): {:.0} %",
        cov.grid.0,
        cov.grid.1,
        100.0 * cov.fraction
    );
    coverage_rows(&mut s, "  ", cov.grid, &cov.counts);
    let names = |views: &[usize]| {
        views
            .iter()
            .filter_map(|&i| o.views.get(i).map(|v| file_name(v)))
            .collect::<Vec<_>>()
            .join(", ")
    };
    for w in &r.warnings {
        let msg = match w {
            IntrinsicsWarning::PoorCoverage {
                fraction,
                empty_cells,
            } => format!(
                "the target covered only {:.0} % of the image (empty cells {empty_cells:?}): \
                 distortion there is extrapolated; add views with the target near those \
                 parts of the image",
                100.0 * fraction
            ),
            IntrinsicsWarning::ViewsRejected { views } => format!(
                "{} view(s) rejected as outliers: {}",
                views.len(),
                names(views)
            ),
            IntrinsicsWarning::ViewsSkipped { views } => format!(
                "{} degenerate view(s) skipped: {}",
                views.len(),
                names(views)
            ),
            IntrinsicsWarning::NotConverged => {
                "the optimiser hit its iteration cap; the result may be inaccurate".to_owned()
            }
            IntrinsicsWarning::K3Fixed { reason } => format!(
                "k3 held at 0 ({reason}): a free k3 would fit noise; add views with the \
                 target near the image's corners and edges to estimate it"
            ),
        };
        let _ = writeln!(s, "warning: {msg}");
    }
    s
}

/// `ocellus calibrate rig`: per camera its board views, intrinsics and rig residual.
pub fn board_rig(o: &BoardRigOutcome) -> std::io::Result<()> {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "rig from {} shots seen by two or more cameras{}; overall RMS {:.3} px; root camera {}",
        o.shots,
        if o.shared_shots > o.shots {
            format!(
                " (every {:.1}th of {})",
                o.shared_shots as f64 / o.shots as f64,
                o.shared_shots
            )
        } else {
            String::new()
        },
        o.rms_px,
        o.root
    );
    for c in &o.cameras {
        let _ = writeln!(
            s,
            "  {}: board in {} of {} images; intrinsics fx {:.2} fy {:.2} cx {:.2} cy {:.2} \
             (RMS {:.3} px); rig RMS {} over {} corners; centre ({:.4}, {:.4}, {:.4})",
            c.name,
            c.found,
            c.images,
            c.k[0],
            c.k[1],
            c.k[2],
            c.k[3],
            c.intrinsics_rms_px,
            c.rig_rms_px
                .map_or("-".to_owned(), |v| format!("{v:.3} px")),
            c.observations,
            c.centre[0],
            c.centre[1],
            c.centre[2]
        );
    }
    let _ = writeln!(
        s,
        "wrote {} cameras to {}",
        o.cameras.len(),
        o.out.display()
    );
    print(&s)
}

/// `ocellus calibrate intrinsics`: the report and the file written.
pub fn intrinsics(o: &IntrinsicsOutcome) -> std::io::Result<()> {
    let mut s = intrinsics_text(o);
    let _ = writeln!(s, "wrote camera `{}` to {}", o.camera, o.out.display());
    print(&s)
}

/// The wand collection: samples per camera and pair, crowded frames, coverage.
fn wand_collection_text(c: &WandCollectionSummary) -> String {
    let names = &c.cameras;
    let w = names.iter().map(|n| n.len()).max().unwrap_or(4).max(6);
    let mut s = String::new();
    let _ = writeln!(s, "{} frames read, {} wand samples", c.frames, c.samples);
    let _ = writeln!(s, "samples per camera pair (diagonal: the camera alone):");
    let _ = write!(s, "  {:>w$}", "");
    for n in names {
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
        coverage_rows(&mut s, "    ", g.grid(), g.counts());
    }
    s
}

/// What the wand recording held (printed before the calibration runs).
pub fn wand_collection(c: &WandCollectionSummary) -> std::io::Result<()> {
    print(&wand_collection_text(c))
}

/// The bundle adjustment report.
fn wand_report_text(r: &WandReport) -> String {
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
            "    {}-{}: {} common, {} inliers, median Sampson error {}, marker distance \
             spread {} over {} samples",
            p.a,
            p.b,
            p.common_samples,
            p.inlier_samples,
            p.median_error_px
                .map_or("-".to_owned(), |e| format!("{e:.3} px")),
            p.length_spread
                .map_or("-".to_owned(), |v| format!("{:.1} %", 100.0 * v)),
            p.length_samples
        );
    }
    let _ = writeln!(
        s,
        "  observations: {} crowded/undistortable skipped; of {} labelled, {} ({:.1} %) \
         rejected by the gates",
        r.skipped_observations,
        r.labelled_observations,
        r.rejected_observations,
        100.0 * r.rejected_observations as f64 / r.labelled_observations.max(1) as f64
    );
    s
}

/// `ocellus calibrate wand`: the report and the file written (the collection is printed
/// by [`wand_collection`] before).
pub fn wand(o: &WandOutcome) -> std::io::Result<()> {
    let mut s = wand_report_text(&o.report);
    let _ = writeln!(
        s,
        "wrote {} (camera {} at the origin; set the world frame with `ocellus calibrate world`)",
        o.out.display(),
        o.origin_camera.as_deref().unwrap_or("0")
    );
    print(&s)
}

/// `ocellus calibrate world`: what the frame was fitted to, the cameras' new centres and
/// the file written.
fn world_text(o: &WorldOutcome) -> String {
    let mut s = String::new();
    match &o.fit {
        WorldFit::LFrame {
            frames_used,
            corner_angle_deg,
            legs,
        } => {
            let _ = writeln!(
                s,
                "L-frame from {frames_used} of {} frames: corner angle {corner_angle_deg:.2}°, \
                 legs {:.4} and {:.4}",
                o.frames, legs.0, legs.1
            );
        }
        WorldFit::Floor { floor_points } => {
            let _ = writeln!(s, "floor plane from {floor_points} points");
        }
    }
    for c in &o.cameras {
        let p = c.centre;
        let _ = writeln!(
            s,
            "  {}: centre ({:.4}, {:.4}, {:.4})",
            c.camera, p[0], p[1], p[2]
        );
    }
    let _ = writeln!(s, "wrote {}", o.out.display());
    s
}

/// `ocellus calibrate world`.
pub fn world(o: &WorldOutcome) -> std::io::Result<()> {
    print(&world_text(o))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coverage_shows_holes() {
        let mut s = String::new();
        coverage_rows(&mut s, "", (2, 2), &[1, 2, 1, 0]);
        assert_eq!(s, "|     1     2 |\n|     1     . |\n");
    }
}

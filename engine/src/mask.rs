//! `ocellus mask`: finds the static reflections of a rig's cameras and masks them.
//!
//! The rig runs as `ocellus run` runs it (capture processes, fusion, no outputs and no
//! vehicles) for `--seconds`, with nothing in the volume. Every full-frame detection sweep
//! (one set in `fusion.full_sweep_every`) adds each camera's blobs to a grid of 4 px
//! cells; a blob whose 3 × 3 cell neighbourhood holds a blob in at least `--min-share` of
//! that camera's sweeps stays put: a reflection, a lamp, a marker left lying about. Each
//! group of such cells becomes one rectangle (the union of its blobs' boxes, grown by
//! `--margin-px`), and the rectangles are added to the camera's `masks` in the rig file
//! (comments and layout kept; the file replaced atomically, and only if it did not change
//! during the run). Detection then treats those pixels as background.
//!
//! A marker that moves passes through a cell in a few sweeps and is not masked; one that
//! stands still is — hence "nothing in view". Existing masks stay; the run sees only what
//! they leave, so a second run reports what is left (the "after" of the first).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use ocellus_capture::detect::{Detection, MAX_MASK_RECTS, Rect};
use ocellus_clock::monotonic_ns;
use serde::Serialize;

use crate::fusion::pipeline::FusionPipeline;
use crate::launch::{Hooks, Launch, LaunchSpec};
use crate::rig::Rig;
use crate::wire::TracksMessage;

/// Side of a grid cell, pixels.
const CELL_PX: f64 = 4.0;
/// Fewest full-frame sweeps per camera for a verdict.
pub const MIN_SWEEPS: u64 = 10;
/// Longest wait for the first frame set.
const FIRST_SET_TIMEOUT_NS: u64 = 10_000_000_000;

/// What `ocellus mask` is asked.
#[derive(Debug, Clone)]
pub struct MaskOptions {
    /// The rig file.
    pub rig: PathBuf,
    /// Collection time from the first frame set, seconds.
    pub seconds: f64,
    /// Share of a camera's sweeps a blob must be seen in, at the same place, to be masked.
    pub min_share: f64,
    /// Pixels added around each masked blob's box.
    pub margin_px: u32,
    /// Report only; leave the rig file as it is.
    pub dry_run: bool,
    /// iceoryx2 prefix override.
    pub iox_prefix: Option<String>,
    /// The `ocellus` executable that runs the capture processes.
    pub exe: PathBuf,
}

/// Why `ocellus mask` failed.
#[derive(Debug, thiserror::Error)]
pub enum MaskError {
    /// A bad option.
    #[error("{0}")]
    Options(String),
    /// The rig did not load or did not run.
    #[error("rig {rig}: {reason}")]
    Rig {
        /// The rig file.
        rig: PathBuf,
        /// Why.
        reason: String,
    },
    /// A camera gave too few full-frame sweeps.
    #[error(
        "camera `{camera}`: only {sweeps} full-frame detection sweeps in the run \
         (need {MIN_SWEEPS}): run longer (--seconds) or check the camera"
    )]
    TooFewSweeps {
        /// The camera.
        camera: String,
        /// Its sweeps.
        sweeps: u64,
    },
    /// The camera would have more rectangles than the detector takes.
    #[error(
        "camera `{camera}`: {count} mask rectangles (existing and new) exceed the {MAX_MASK_RECTS} \
         a camera may have: the view is not empty, or the threshold catches the background \
         (raise detection.threshold)"
    )]
    TooManyMasks {
        /// The camera.
        camera: String,
        /// Rectangles it would have.
        count: usize,
    },
    /// The rig file could not be rewritten.
    #[error("rig {rig}: cannot write the masks: {reason}")]
    Write {
        /// The rig file.
        rig: PathBuf,
        /// Why.
        reason: String,
    },
}

/// A blob found standing still.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct StaticBlob {
    /// Mean centroid, pixels.
    pub x: f64,
    /// Mean centroid, pixels.
    pub y: f64,
    /// Share of the sweeps it was seen in.
    pub share: f64,
    /// The rectangle masking it (grown by the margin; groups merged).
    pub rect: [u32; 4],
}

/// One camera's result.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct CameraMaskReport {
    /// The camera.
    pub camera: String,
    /// Full-frame sweeps seen.
    pub sweeps: u64,
    /// Mean blobs per sweep, with the masks the rig had.
    pub detections_per_sweep: f64,
    /// Mean blobs per sweep outside the new rectangles too: what detection will report
    /// once they are in the rig.
    pub detections_per_sweep_after: f64,
    /// The static blobs found.
    pub static_blobs: Vec<StaticBlob>,
    /// Masks the rig had for the camera.
    pub masks_before: usize,
    /// The camera's masks after: the rig's, then the new ones.
    pub masks: Vec<[u32; 4]>,
}

/// What `ocellus mask` did.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct MaskReport {
    /// The rig file.
    pub rig: PathBuf,
    /// Seconds collected.
    pub seconds: f64,
    /// The share threshold.
    pub min_share: f64,
    /// Whether the rig file was rewritten (not with `--dry-run`, nor when nothing new was
    /// found).
    pub written: bool,
    /// Per camera, in the calibration's order.
    pub cameras: Vec<CameraMaskReport>,
}

impl MaskReport {
    /// Writes the report as JSON to `path` (whole, or not at all).
    pub fn write_json(&self, path: &Path) -> Result<(), ocellus_files::OutputError> {
        let json = serde_json::to_vec_pretty(self).unwrap_or_default();
        ocellus_files::write(path, &json, ocellus_files::Replace::Yes)
    }
}

#[derive(Debug, Clone, Copy)]
struct Cell {
    /// Sweeps with a blob in this cell's 3 × 3 neighbourhood.
    near: u64,
    near_last: u64,
    /// Blobs centred in this cell: count, centroid sums and the union of their boxes.
    own: u64,
    sx: f64,
    sy: f64,
    bbox: Option<Rect>,
}

/// Finds blobs that stay put over many detection sweeps of one camera.
#[derive(Debug, Clone)]
pub struct StaticFinder {
    width: u32,
    height: u32,
    sweeps: u64,
    blobs: u64,
    cells: HashMap<(i64, i64), Cell>,
    seen: Vec<Rect>,
}

impl StaticFinder {
    /// A finder for a `width × height` camera.
    pub fn new(width: u32, height: u32) -> Self {
        StaticFinder {
            width,
            height,
            sweeps: 0,
            blobs: 0,
            cells: HashMap::new(),
            seen: Vec::new(),
        }
    }

    /// Sweeps added.
    pub fn sweeps(&self) -> u64 {
        self.sweeps
    }

    /// Adds the blobs of one full-frame sweep.
    pub fn add_sweep(&mut self, blobs: &[Detection]) {
        self.sweeps += 1;
        let stamp = self.sweeps;
        for d in blobs {
            if !(d.x.is_finite() && d.y.is_finite()) {
                continue;
            }
            self.blobs += 1;
            self.seen.push(d.bbox);
            let (cx, cy) = (
                (d.x / CELL_PX).floor() as i64,
                (d.y / CELL_PX).floor() as i64,
            );
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let c = self.cells.entry((cx + dx, cy + dy)).or_insert(Cell {
                        near: 0,
                        near_last: 0,
                        own: 0,
                        sx: 0.0,
                        sy: 0.0,
                        bbox: None,
                    });
                    if c.near_last != stamp {
                        c.near_last = stamp;
                        c.near += 1;
                    }
                    if dx == 0 && dy == 0 {
                        c.own += 1;
                        c.sx += d.x;
                        c.sy += d.y;
                        c.bbox = Some(c.bbox.map_or(d.bbox, |b| b.union(&d.bbox)));
                    }
                }
            }
        }
    }

    /// Mean blobs per sweep.
    pub fn blobs_per_sweep(&self) -> f64 {
        self.blobs as f64 / self.sweeps.max(1) as f64
    }

    /// The static blobs: groups of touching cells whose neighbourhoods held a blob in at
    /// least `min_share` of the sweeps, each masked by the union of its blobs' boxes grown
    /// by `margin_px` (clipped to the image); overlapping rectangles are merged.
    pub fn static_blobs(&self, min_share: f64, margin_px: u32) -> Vec<StaticBlob> {
        let need = (min_share * self.sweeps as f64).ceil().max(1.0) as u64;
        let mut hot: Vec<(i64, i64)> = self
            .cells
            .iter()
            .filter(|(_, c)| c.own > 0 && c.near >= need)
            .map(|(&k, _)| k)
            .collect();
        hot.sort_unstable();
        // Groups of 8-connected hot cells.
        let mut group: HashMap<(i64, i64), usize> = HashMap::new();
        let mut groups: Vec<Vec<(i64, i64)>> = Vec::new();
        for &k in &hot {
            if group.contains_key(&k) {
                continue;
            }
            let g = groups.len();
            let mut stack = vec![k];
            let mut members = Vec::new();
            group.insert(k, g);
            while let Some(p) = stack.pop() {
                members.push(p);
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        let q = (p.0 + dx, p.1 + dy);
                        if hot.binary_search(&q).is_ok() && !group.contains_key(&q) {
                            group.insert(q, g);
                            stack.push(q);
                        }
                    }
                }
            }
            groups.push(members);
        }
        let mut found: Vec<(StaticBlob, Rect)> = groups
            .iter()
            .filter_map(|members| {
                let (mut n, mut sx, mut sy, mut near) = (0u64, 0.0, 0.0, 0u64);
                let mut bbox: Option<Rect> = None;
                for k in members {
                    let c = &self.cells[k];
                    n += c.own;
                    sx += c.sx;
                    sy += c.sy;
                    near = near.max(c.near);
                    if let Some(b) = c.bbox {
                        bbox = Some(bbox.map_or(b, |a| a.union(&b)));
                    }
                }
                let b = bbox?;
                let rect = Rect {
                    x0: b.x0.saturating_sub(margin_px),
                    y0: b.y0.saturating_sub(margin_px),
                    x1: b.x1.saturating_add(margin_px).min(self.width),
                    y1: b.y1.saturating_add(margin_px).min(self.height),
                };
                Some((
                    StaticBlob {
                        x: sx / n as f64,
                        y: sy / n as f64,
                        share: near as f64 / self.sweeps.max(1) as f64,
                        rect: [rect.x0, rect.y0, rect.x1, rect.y1],
                    },
                    rect,
                ))
            })
            .collect();
        // Merge rectangles that overlap, until none do.
        loop {
            let mut merged = false;
            'outer: for i in 0..found.len() {
                for j in i + 1..found.len() {
                    if overlap(&found[i].1, &found[j].1) {
                        let (b, rb) = found.swap_remove(j);
                        let (a, ra) = &mut found[i];
                        let r = ra.union(&rb);
                        *ra = r;
                        a.rect = [r.x0, r.y0, r.x1, r.y1];
                        a.share = a.share.max(b.share);
                        merged = true;
                        break 'outer;
                    }
                }
            }
            if !merged {
                break;
            }
        }
        found.sort_by_key(|a| a.0.rect);
        found.into_iter().map(|(s, _)| s).collect()
    }

    /// Mean blobs per sweep whose box lies outside every rectangle of `rects`.
    pub fn blobs_per_sweep_outside(&self, rects: &[Rect]) -> f64 {
        let left = self
            .seen
            .iter()
            .filter(|b| !rects.iter().any(|r| contains(r, b)))
            .count();
        left as f64 / self.sweeps.max(1) as f64
    }
}

fn overlap(a: &Rect, b: &Rect) -> bool {
    a.x0 < b.x1 && b.x0 < a.x1 && a.y0 < b.y1 && b.y0 < a.y1
}

fn contains(outer: &Rect, inner: &Rect) -> bool {
    outer.x0 <= inner.x0 && outer.y0 <= inner.y0 && inner.x1 <= outer.x1 && inner.y1 <= outer.y1
}

struct Collector {
    finders: Vec<StaticFinder>,
    launched_ns: u64,
    first_ns: Option<u64>,
    seconds_ns: u64,
}

impl Hooks for Collector {
    fn should_stop(&mut self, now_ns: u64) -> bool {
        match self.first_ns {
            Some(t0) => now_ns >= t0 + self.seconds_ns,
            None => now_ns >= self.launched_ns + FIRST_SET_TIMEOUT_NS,
        }
    }

    fn on_tracks(&mut self, _msg: &TracksMessage, pipeline: &FusionPipeline) {
        self.first_ns.get_or_insert_with(monotonic_ns);
        for (c, f) in self.finders.iter_mut().enumerate() {
            if let Some(blobs) = pipeline.full_frame_blobs(c) {
                f.add_sweep(blobs);
            }
        }
    }
}

/// Runs the rig, finds the static blobs and (unless `dry_run`) writes the masks into the
/// rig file.
pub fn run(opts: &MaskOptions) -> Result<MaskReport, MaskError> {
    if !(opts.seconds.is_finite() && opts.seconds > 0.0 && opts.seconds <= 3600.0) {
        return Err(MaskError::Options(format!(
            "--seconds {} must be a number of seconds in (0, 3600]",
            opts.seconds
        )));
    }
    if !(opts.min_share > 0.0 && opts.min_share <= 1.0) {
        return Err(MaskError::Options(format!(
            "--min-share {} must be in (0, 1]",
            opts.min_share
        )));
    }
    if opts.margin_px > 64 {
        return Err(MaskError::Options(format!(
            "--margin-px {} must be at most 64",
            opts.margin_px
        )));
    }
    let rig_err = |reason: String| MaskError::Rig {
        rig: opts.rig.clone(),
        reason,
    };
    // The file as it was: the masks are written into this text, and only if the file
    // still holds it at the end.
    let original = ocellus_files::read_bounded(&opts.rig, ocellus_files::MAX_CONFIG_BYTES)
        .map_err(|e| rig_err(e.to_string()))?;
    let rig = Rig::from_toml_str(&original, &opts.rig).map_err(|e| rig_err(e.to_string()))?;
    let cameras = rig.calibration().cameras.clone();
    let existing: Vec<Vec<[u32; 4]>> = cameras
        .iter()
        .map(|c| {
            rig.file()
                .cameras
                .iter()
                .find(|s| s.name == c.name())
                .map(|s| s.masks.clone())
                .unwrap_or_default()
        })
        .collect();
    let in_rig: Vec<bool> = cameras
        .iter()
        .map(|c| rig.camera_names().any(|n| n == c.name()))
        .collect();
    let mut launch = Launch::start(
        rig,
        &LaunchSpec {
            iox_prefix: opts.iox_prefix.clone(),
            outputs: false,
            ..LaunchSpec::of_exe(opts.exe.clone())
        },
    )
    .map_err(|e| rig_err(e.to_string()))?;
    let mut hooks = Collector {
        finders: cameras
            .iter()
            .map(|c| StaticFinder::new(c.size().0, c.size().1))
            .collect(),
        launched_ns: monotonic_ns(),
        first_ns: None,
        seconds_ns: (opts.seconds * 1e9) as u64,
    };
    let result = launch.run_fusion(&mut hooks);
    let (report, _) = launch.finish();
    if let Some(e) = report.failure {
        return Err(rig_err(e.to_string()));
    }
    result.map_err(|e| rig_err(e.to_string()))?;
    if crate::signals::stop_requested() {
        return Err(rig_err(
            "interrupted before the collection ended: the rig file is unchanged".into(),
        ));
    }

    let mut out = Vec::new();
    let mut changed = false;
    for (c, cam) in cameras.iter().enumerate() {
        if !in_rig[c] {
            continue;
        }
        let f = &hooks.finders[c];
        if f.sweeps() < MIN_SWEEPS {
            return Err(MaskError::TooFewSweeps {
                camera: cam.name().to_owned(),
                sweeps: f.sweeps(),
            });
        }
        let found = f.static_blobs(opts.min_share, opts.margin_px);
        let mut masks = existing[c].clone();
        masks.extend(found.iter().map(|s| s.rect));
        if masks.len() > MAX_MASK_RECTS {
            return Err(MaskError::TooManyMasks {
                camera: cam.name().to_owned(),
                count: masks.len(),
            });
        }
        changed |= !found.is_empty();
        let new_rects: Vec<Rect> = found
            .iter()
            .map(|s| Rect {
                x0: s.rect[0],
                y0: s.rect[1],
                x1: s.rect[2],
                y1: s.rect[3],
            })
            .collect();
        out.push(CameraMaskReport {
            camera: cam.name().to_owned(),
            sweeps: f.sweeps(),
            detections_per_sweep: f.blobs_per_sweep(),
            detections_per_sweep_after: f.blobs_per_sweep_outside(&new_rects),
            static_blobs: found,
            masks_before: existing[c].len(),
            masks,
        });
    }
    let written = changed && !opts.dry_run;
    if written {
        write_masks(&opts.rig, &original, &out)?;
    }
    Ok(MaskReport {
        rig: opts.rig.clone(),
        seconds: opts.seconds,
        min_share: opts.min_share,
        written,
        cameras: out,
    })
}

/// `original` (the rig file's text) with each camera's `masks` set as in `cameras`;
/// comments and layout are kept.
pub fn with_masks(original: &str, cameras: &[CameraMaskReport]) -> Result<String, String> {
    let pairs: Vec<(&str, &[[u32; 4]])> = cameras
        .iter()
        .map(|r| (r.camera.as_str(), r.masks.as_slice()))
        .collect();
    crate::rig::edit::with_camera_masks(original, &pairs)
}

/// Rewrites the rig file with the masks, atomically, if it still holds `original`.
fn write_masks(path: &Path, original: &str, cameras: &[CameraMaskReport]) -> Result<(), MaskError> {
    let err = |reason: String| MaskError::Write {
        rig: path.to_owned(),
        reason,
    };
    let text = with_masks(original, cameras).map_err(err)?;
    crate::rig::edit::replace(path, original, &text).map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn blob(x: f64, y: f64, r: u32) -> Detection {
        let (cx, cy) = (x.round() as u32, y.round() as u32);
        Detection {
            x,
            y,
            area: (2 * r + 1) * (2 * r + 1),
            weight: 100,
            peak: 200,
            roundness: 1.0,
            bbox: Rect {
                x0: cx - r,
                y0: cy - r,
                x1: cx + r + 1,
                y1: cy + r + 1,
            },
            touches_border: false,
            truncated: false,
        }
    }

    #[test]
    fn a_blob_that_stays_is_masked_and_moving_ones_are_not() {
        let mut f = StaticFinder::new(640, 480);
        let mut rng = ocellus_testkit::Rng::xorshift64_star(5);
        for k in 0..60 {
            let t = f64::from(k);
            let mut blobs = vec![
                // A reflection, jittering by ±0.3 px and across a cell edge.
                blob(
                    100.0 + 0.6 * (rng.uniform() - 0.5),
                    203.9 + 0.6 * (rng.uniform() - 0.5),
                    2,
                ),
                // Markers moving at 3 and 8 px per sweep.
                blob(50.0 + 3.0 * t, 300.0, 2),
                blob(400.0, 20.0 + 8.0 * t, 3),
            ];
            // A flicker seen in a third of the sweeps: below the default share.
            if k % 3 == 0 {
                blobs.push(blob(500.0, 400.0, 1));
            }
            // An elongated glint whose centroid wanders over 10 px.
            blobs.push(blob(300.0 + f64::from(k % 5) * 2.0, 100.0, 2));
            f.add_sweep(&blobs);
        }
        let found = f.static_blobs(0.5, 2);
        assert_eq!(found.len(), 2, "{found:?}");
        let refl = found.iter().find(|s| (s.x - 100.0).abs() < 1.0).unwrap();
        assert!(
            (refl.y - 203.9).abs() < 0.5 && refl.share > 0.95,
            "{refl:?}"
        );
        let [x0, y0, x1, y1] = refl.rect;
        assert!(x0 <= 96 && x1 >= 104 && y0 <= 200 && y1 >= 208, "{refl:?}");
        assert!(
            x1 - x0 <= 12 && y1 - y0 <= 12,
            "margin 2 on a 5 px blob: {refl:?}"
        );
        let glint = found.iter().find(|s| (s.y - 100.0).abs() < 1.0).unwrap();
        assert!(glint.rect[0] <= 296 && glint.rect[2] >= 311, "{glint:?}");
        // Five blobs per sweep before, and a third of one for the flicker; after: the
        // two markers and the flicker.
        assert!((f.blobs_per_sweep() - (4.0 + 1.0 / 3.0)).abs() < 1e-9);
        let rects: Vec<Rect> = found
            .iter()
            .map(|s| Rect {
                x0: s.rect[0],
                y0: s.rect[1],
                x1: s.rect[2],
                y1: s.rect[3],
            })
            .collect();
        assert!((f.blobs_per_sweep_outside(&rects) - (2.0 + 1.0 / 3.0)).abs() < 1e-9);
        // A lower share takes the flicker too.
        assert_eq!(f.static_blobs(0.3, 2).len(), 3);
    }

    #[test]
    fn blobs_near_each_other_merge_into_one_rectangle_clipped_to_the_image() {
        let mut f = StaticFinder::new(640, 480);
        for _ in 0..20 {
            f.add_sweep(&[blob(2.0, 2.0, 2), blob(9.0, 3.0, 2), blob(637.0, 477.0, 2)]);
        }
        let found = f.static_blobs(0.5, 3);
        assert_eq!(found.len(), 2, "{found:?}");
        assert_eq!(found[0].rect, [0, 0, 15, 9]);
        assert_eq!(found[1].rect[2..], [640, 480]);
    }

    #[test]
    fn masks_are_written_into_the_rig_text_keeping_its_comments() {
        let text = "# my rig\nname = \"lab\"\n\n[[cameras]]\nname = \"a\" # left\n[cameras.source]\nkind = \"synthetic\"\n\n[[cameras]]\nname = \"b\"\nmasks = [[1, 2, 3, 4]]\n";
        let report = |camera: &str, masks: Vec<[u32; 4]>| CameraMaskReport {
            camera: camera.into(),
            sweeps: 10,
            detections_per_sweep: 0.0,
            detections_per_sweep_after: 0.0,
            static_blobs: Vec::new(),
            masks_before: 0,
            masks,
        };
        let out = with_masks(
            text,
            &[
                report("a", vec![[10, 20, 30, 40], [0, 0, 5, 5]]),
                report("b", vec![[1, 2, 3, 4], [7, 7, 9, 9]]),
            ],
        )
        .unwrap();
        assert!(
            out.starts_with("# my rig\n") && out.contains("name = \"a\" # left"),
            "{out}"
        );
        let v: toml::Table = toml::from_str(&out).unwrap();
        let cams = v["cameras"].as_array().unwrap();
        let masks = |i: usize| -> Vec<Vec<i64>> {
            cams[i]["masks"]
                .as_array()
                .unwrap()
                .iter()
                .map(|r| {
                    r.as_array()
                        .unwrap()
                        .iter()
                        .map(|x| x.as_integer().unwrap())
                        .collect()
                })
                .collect()
        };
        assert_eq!(masks(0), vec![vec![10, 20, 30, 40], vec![0, 0, 5, 5]]);
        assert_eq!(masks(1), vec![vec![1, 2, 3, 4], vec![7, 7, 9, 9]]);
        assert_eq!(cams[0]["source"]["kind"].as_str(), Some("synthetic"));
        let err = with_masks(text, &[report("c", vec![[0, 0, 1, 1]])]).unwrap_err();
        assert!(err.contains("`c`"), "{err}");
        let err = with_masks("cameras = [{ name = \"a\" }]\n", &[report("a", vec![])]);
        assert!(err.unwrap_err().contains("[[cameras]]"));
    }
}

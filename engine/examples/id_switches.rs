//! Offline ID-switch probe of the demo (issue #4): renders the demo scene with the demo
//! rig's synthetic cameras (same render settings, per-camera trigger offsets, noise and
//! distractor), runs every frame set through the same [`FusionPipeline`] the live stage
//! uses, counts ID switches exactly as `ocellus demo` does ([`Accuracy`]) and, for each
//! switch, prints what led to it — per frame, for the free marker concerned: its nearest
//! tracks, the 3-D point (if any) made from its detections, whether that point mixes
//! detections of different markers (a ghost or a swapped match), whether its blob merged
//! with another marker's in some camera, and what the tracker did.
//!
//! ```text
//! cargo run --release -p ocellus-engine --example id_switches -- \
//!     --cameras 2 [--markers 3] --seconds 30 --start 100 [--quiet]
//! ```
//!
//! `--start` is the scene time of the first frame set, seconds (the live demo starts at
//! the machine's CLOCK_MONOTONIC uptime, so each live run sees another stretch of the
//! trajectories; this probe can sweep them deterministically).

// Marker k indexes several per-marker arrays at once.
#![allow(clippy::needless_range_loop)]

use std::collections::VecDeque;
use std::fmt::Write as _;

use anyhow::{Context, bail};
use nalgebra::Point3;
use ocellus_capture::image::ImageBuf;
use ocellus_capture::synthetic::{MarkerTruth, SyntheticRenderer, Visibility};
use ocellus_engine::demo::accuracy::{Accuracy, MATCH_RADIUS_M};
use ocellus_engine::demo::run::write_rig;
use ocellus_engine::fusion::pipeline::{FusionPipeline, PipelineConfig};
use ocellus_engine::rig::Rig;
use ocellus_engine::sim::mocap::{BODY_ID, BODY_MARKERS_M, DemoScene};
use ocellus_engine::tracker::{PointFlags, RigidBodyConfig};
use ocellus_engine::wire::TracksMessage;

/// A detection within this many pixels of a marker's drawn centre is that marker's.
const LABEL_PX: f64 = 3.0;
/// Frames of history printed before a switch.
const HISTORY: usize = 14;

struct Args {
    cameras: usize,
    markers: usize,
    seconds: f64,
    start: f64,
    quiet: bool,
    coast_frames: Option<u32>,
    coast_ms: Option<u64>,
    single_view_frames: Option<u32>,
}

fn args() -> anyhow::Result<Args> {
    let mut a = Args {
        cameras: 2,
        markers: ocellus_engine::sim::mocap::DEFAULT_FREE_MARKERS,
        seconds: 10.0,
        start: 100.0,
        quiet: false,
        coast_frames: None,
        coast_ms: None,
        single_view_frames: None,
    };
    let mut it = std::env::args().skip(1);
    while let Some(k) = it.next() {
        let mut val = || it.next().with_context(|| format!("{k} needs a value"));
        match k.as_str() {
            "--cameras" => a.cameras = val()?.parse()?,
            "--markers" => a.markers = val()?.parse()?,
            "--seconds" => a.seconds = val()?.parse()?,
            "--start" => a.start = val()?.parse()?,
            "--quiet" => a.quiet = true,
            "--coast-frames" => a.coast_frames = Some(val()?.parse()?),
            "--coast-ms" => a.coast_ms = Some(val()?.parse()?),
            "--single-view-frames" => a.single_view_frames = Some(val()?.parse()?),
            _ => bail!("unknown argument {k}"),
        }
    }
    Ok(a)
}

/// Which scene marker each detection of a camera is (`None`: distractor or noise), and
/// whether it is the blob of two or more markers.
fn label(dets: &[nalgebra::Point2<f64>], truth: &[MarkerTruth]) -> Vec<(Option<usize>, bool)> {
    dets.iter()
        .map(|d| {
            let mut near: Vec<(usize, f64)> = truth
                .iter()
                .enumerate()
                .filter(|(_, t)| matches!(t.visibility, Visibility::Visible | Visibility::Partial))
                .filter_map(|(m, t)| t.centre_px.map(|c| (m, (c - d).norm(), t.radius_px)))
                .filter(|(_, dist, r)| *dist <= LABEL_PX + 2.0 * r)
                .map(|(m, dist, _)| (m, dist))
                .collect();
            near.sort_by(|a, b| a.1.total_cmp(&b.1));
            let merged = near.len() > 1;
            (
                near.first().filter(|n| n.1 <= LABEL_PX).map(|n| n.0),
                merged,
            )
        })
        .collect()
}

fn main() -> anyhow::Result<()> {
    let a = args()?;
    let dir = std::env::temp_dir().join(format!("ocellus-idprobe-{}", std::process::id()));
    let (rig_path, _) = write_rig(&dir, a.cameras)?;
    let rig = Rig::load(&rig_path)?;
    let cams = rig.calibration().cameras.clone();
    let scene = DemoScene::with_free_markers(0, a.markers);
    let free_markers = scene.free_markers;
    // As [`Accuracy`]: no ID is compared while another marker of the scene is within
    // twice the match radius.
    let ambiguous = |fk: usize, t: u64| {
        let p = scene.free_marker(fk, t);
        (0..scene.marker_count())
            .any(|j| j != fk && (scene.marker(j, t) - p).norm() < 2.0 * MATCH_RADIUS_M)
    };
    let mut renderers = Vec::new();
    let mut schedules = Vec::new();
    for name in rig.camera_names().map(str::to_owned).collect::<Vec<_>>() {
        let cam = rig.camera(&name)?;
        let settings = cam.render_settings().context("synthetic camera")?;
        renderers.push(SyntheticRenderer::new(cam.model.clone(), settings)?);
        schedules.push(rig.schedule(&cam));
    }
    let _ = std::fs::remove_dir_all(&dir);
    let mut bufs: Vec<ImageBuf> = renderers
        .iter()
        .map(|r| r.new_frame())
        .collect::<Result<_, _>>()?;
    let mut cfg = PipelineConfig {
        detector: rig.file().detection.detector_config(),
        rigid_bodies: vec![RigidBodyConfig {
            id: BODY_ID,
            name: "body".into(),
            markers: BODY_MARKERS_M.to_vec(),
        }],
        ..PipelineConfig::default()
    };
    if let Some(f) = a.coast_frames {
        cfg.tracker.max_coast_frames = f;
    }
    if let Some(f) = a.single_view_frames {
        cfg.tracker.max_single_view_frames = f;
    }
    if let Some(ms) = a.coast_ms {
        cfg.tracker.max_coast_ns = ms * 1_000_000;
    }
    let mut pipeline = FusionPipeline::new(&cams, cfg)?;
    let mut acc = Accuracy::new(scene);
    let mut msg = TracksMessage::default();
    let mut truth: Vec<Vec<MarkerTruth>> = vec![Vec::new(); cams.len()];
    let k0 = (a.start * 100.0) as u64;
    let frames = (a.seconds * 100.0) as u64;
    let warmup = 50;
    let mut history: Vec<VecDeque<String>> = vec![VecDeque::new(); free_markers];
    let mut last_id: Vec<Option<u32>> = vec![None; free_markers];
    let mut counts = std::collections::BTreeMap::<&'static str, u32>::new();
    let (mut ghosts, mut ghost_frames, mut merged_frames) = (0u64, 0u64, 0u64);
    for k in k0..k0 + frames {
        let mut sum = 0u128;
        for (c, (r, b)) in renderers.iter_mut().zip(bufs.iter_mut()).enumerate() {
            let mid = schedules[c].exposure_mid_ns(k);
            sum += u128::from(mid);
            r.render(&scene, mid, b, &mut truth[c])?;
        }
        let t = (sum / cams.len() as u128) as u64;
        let views: Vec<_> = bufs.iter().map(|b| Some(b.view())).collect();
        pipeline.detect(&views, t)?;
        pipeline.fuse(t, &mut msg, || {})?;
        msg.stamps.exposure_ns = t;
        let labels: Vec<_> = pipeline
            .detections()
            .iter()
            .zip(&truth)
            .map(|(d, tr)| label(d, tr))
            .collect();
        // Points and what they are made of.
        let mut point_marker: Vec<Option<usize>> = Vec::new();
        let mut frame_ghosts = 0;
        for m in pipeline.matched() {
            let ids: Vec<Option<usize>> = m
                .views
                .iter()
                .map(|&(c, d)| labels[c as usize][d as usize].0)
                .collect();
            let same = ids.iter().all(|&i| i.is_some() && i == ids[0]);
            if !same {
                frame_ghosts += 1;
            }
            point_marker.push(if same { ids[0] } else { None });
        }
        ghosts += frame_ghosts;
        ghost_frames += u64::from(frame_ghosts > 0);
        let any_merged = labels.iter().flatten().any(|l| l.1);
        merged_frames += u64::from(any_merged);
        let before = acc.report().id_switches;
        if k - k0 >= warmup {
            acc.record(&msg, t);
        }
        let after = acc.report().id_switches;
        let out = pipeline.tracker_output();
        for fk in 0..free_markers {
            let truth_p = scene.free_marker(fk, t);
            let mut line = String::new();
            let _ = write!(line, "  f{k} m{fk}:");
            // Nearest free confirmed tracks.
            let mut near: Vec<(u32, f64, PointFlags)> = out
                .points
                .iter()
                .filter(|p| !p.flags.contains(PointFlags::BODY_MEMBER))
                .map(|p| (p.id, (p.position - truth_p).norm(), p.flags))
                .filter(|p| p.1 < 0.05)
                .collect();
            near.sort_by(|a, b| a.1.total_cmp(&b.1));
            for (id, d, f) in near.iter().take(3) {
                let _ = write!(
                    line,
                    " #{id}@{:.1}mm{}",
                    d * 1e3,
                    if f.contains(PointFlags::COASTING) {
                        "(coast)"
                    } else {
                        ""
                    }
                );
            }
            let body_near: Vec<_> = out
                .points
                .iter()
                .filter(|p| p.flags.contains(PointFlags::BODY_MEMBER))
                .filter(|p| (p.position - truth_p).norm() < MATCH_RADIUS_M)
                .map(|p| p.id)
                .collect();
            if !body_near.is_empty() {
                let _ = write!(line, " body-member-near{body_near:?}");
            }
            // Its detections and the point made of them.
            for (c, l) in labels.iter().enumerate() {
                let hits: Vec<_> = l.iter().filter(|x| x.0 == Some(fk)).collect();
                match hits.first() {
                    None => {
                        let _ = write!(line, " c{c}:none");
                    }
                    Some((_, true)) => {
                        let _ = write!(line, " c{c}:MERGED");
                    }
                    _ => {}
                }
            }
            let mine = point_marker.iter().position(|&p| p == Some(fk));
            match mine {
                Some(j) => {
                    let m = &pipeline.matched()[j];
                    let _ = write!(
                        line,
                        " pt{j}({}v {:.2}px {:.1}mm)",
                        m.views.len(),
                        m.triangulation.rms_px,
                        (m.triangulation.point - truth_p).norm() * 1e3
                    );
                }
                None => {
                    let _ = write!(line, " NO-POINT");
                }
            }
            // Ghosts that use this marker's detections, or lie near it.
            for (j, m) in pipeline.matched().iter().enumerate() {
                if point_marker[j].is_some() {
                    continue;
                }
                let uses = m
                    .views
                    .iter()
                    .any(|&(c, d)| labels[c as usize][d as usize].0 == Some(fk));
                let d = (m.triangulation.point - truth_p).norm();
                if uses || d < MATCH_RADIUS_M {
                    let mk: Vec<_> = m
                        .views
                        .iter()
                        .map(|&(c, d)| labels[c as usize][d as usize].0)
                        .collect();
                    let _ = write!(
                        line,
                        " GHOST{j}{mk:?}({:.2}px {:.0}mm)",
                        m.triangulation.rms_px,
                        d * 1e3
                    );
                }
            }
            let h = &mut history[fk];
            h.push_back(line);
            if h.len() > HISTORY {
                h.pop_front();
            }
        }
        if after > before {
            // Which marker switched: the one whose nearest ID changed.
            let cand: Vec<_> = msg
                .points()
                .iter()
                .filter(|p| {
                    p.flags
                        & (ocellus_engine::wire::POINT_TENTATIVE
                            | ocellus_engine::wire::POINT_BODY_MEMBER)
                        == 0
                })
                .map(|p| (p.id, Point3::from(p.position)))
                .collect();
            for fk in 0..free_markers {
                let tp = scene.free_marker(fk, t);
                if ambiguous(fk, t) {
                    continue;
                }
                let best = cand
                    .iter()
                    .map(|(id, p)| (*id, (p - tp).norm()))
                    .min_by(|a, b| a.1.total_cmp(&b.1))
                    .filter(|b| b.1 <= MATCH_RADIUS_M);
                if let Some((id, _)) = best
                    && last_id[fk].is_some_and(|o| o != id)
                {
                    let old = last_id[fk].unwrap_or(0);
                    let old_alive = out.points.iter().find(|p| p.id == old);
                    let kind = match old_alive {
                        Some(p) if p.flags.contains(PointFlags::BODY_MEMBER) => {
                            "old-id-now-body-member"
                        }
                        Some(p) if (p.position - tp).norm() <= MATCH_RADIUS_M => {
                            "two-tracks-near-marker"
                        }
                        Some(_) => "old-track-wandered-off",
                        None if id > old => "lost-reacquired-new-id",
                        None => "took-older-id",
                    };
                    *counts.entry(kind).or_default() += 1;
                    println!(
                        "SWITCH frame {k} (t={:.2}s) marker {fk}: #{old} -> #{id} [{kind}]",
                        t as f64 * 1e-9
                    );
                    if !a.quiet {
                        for l in &history[fk] {
                            println!("{l}");
                        }
                    }
                }
            }
        }
        for fk in 0..free_markers {
            let tp = scene.free_marker(fk, t);
            if ambiguous(fk, t) {
                continue;
            }
            let best = msg
                .points()
                .iter()
                .filter(|p| {
                    p.flags
                        & (ocellus_engine::wire::POINT_TENTATIVE
                            | ocellus_engine::wire::POINT_BODY_MEMBER)
                        == 0
                })
                .map(|p| (p.id, (Point3::from(p.position) - tp).norm()))
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .filter(|b| b.1 <= MATCH_RADIUS_M);
            if let Some((id, _)) = best
                && k - k0 >= warmup
            {
                last_id[fk] = Some(id);
            }
        }
    }
    let r = acc.report();
    println!(
        "{} cameras, scene {:.0}–{:.0} s: {} switches {:?}; free RMS {:.3} mm, missed {}/{}; \
         body {:.3} mm / {:.3}° ({} without pose); ghost points {ghosts} in {ghost_frames} \
         sets; sets with a merged blob {merged_frames}",
        a.cameras,
        a.start,
        a.start + a.seconds,
        r.id_switches,
        counts,
        r.rms_error_mm,
        r.missed,
        r.free_samples,
        r.rigid_body_rms_mm,
        r.rigid_body_rms_deg,
        r.rigid_body_missed
    );
    Ok(())
}

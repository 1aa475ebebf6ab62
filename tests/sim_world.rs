//! The sim world in the loop: `ocellus sim` integrates a target on a circle and publishes
//! it; three `ocellus capture` processes render it (`scene.kind = "sim"`); the fusion
//! stage tracks it. The tracked position must match the world's own truth at each frame
//! set's exposure time — the whole chain, with its real latency, adds no lag.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::cell::RefCell;
use std::process::{Command, Stdio};

use iceoryx2::prelude::*;
use ocellus_engine::capture_process::rig_config;
use ocellus_engine::fusion::pipeline::PipelineConfig;
use ocellus_engine::fusion::stage::{self, StageConfig};
use ocellus_engine::rig::Rig;
use ocellus_engine::sim::service::WorldSubscriber;
use ocellus_engine::supervisor::Supervisor;
use ocellus_triangulate::calibration_file::Calibration;

const RIG: &str = r#"
name = "simtest"
calibration = "calibration.toml"

[trigger]
rate_hz = 50.0

[scene]
kind = "sim"

[sim]
rate_hz = 1000.0

[[sim.entities]]
kind = "target"
radius_m = 0.0125
motion = { kind = "circle", centre_m = [0.0, 0.0, 1.0], radius_m = 0.15, period_s = 3.0 }
"#;

fn camera_toml(name: &str, seed: u32) -> String {
    format!(
        "\n[[cameras]]\nname = \"{name}\"\n[cameras.source]\nkind = \"synthetic\"\n\
         readout_latency_us = 1000\n[cameras.source.render]\nseed = {seed}\nnoise_sigma = 1.0\n\
         [cameras.source.render.distractors]\ncount = 0\n"
    )
}

fn interpolate(truth: &[(u64, [f64; 3])], t: u64) -> Option<[f64; 3]> {
    let i = truth.partition_point(|(s, _)| *s <= t);
    if i == 0 || i == truth.len() {
        return None;
    }
    let (ta, a) = truth[i - 1];
    let (tb, b) = truth[i];
    let w = (t - ta) as f64 / (tb - ta) as f64;
    Some([0, 1, 2].map(|k| a[k] + w * (b[k] - a[k])))
}

#[test]
fn fusion_tracks_what_the_sim_world_publishes() {
    let dir = tempfile::tempdir().unwrap();
    let cams = ocellus_engine::sim::cameras::demo_cameras(3).unwrap();
    let names: Vec<String> = cams.iter().map(|c| c.name().to_owned()).collect();
    Calibration {
        cameras: cams,
        metadata: Default::default(),
    }
    .save(dir.path().join("calibration.toml"))
    .unwrap();
    let mut rig_text = RIG.to_owned();
    for (i, n) in names.iter().enumerate() {
        rig_text.push_str(&camera_toml(n, i as u32 + 1));
    }
    let rig_path = dir.path().join("rig.toml");
    std::fs::write(&rig_path, rig_text).unwrap();
    let rig = Rig::load(&rig_path).unwrap();
    let prefix = format!("ocellus_simtest_{}_", std::process::id());
    let config = rig_config(&rig, Some(&prefix)).unwrap();
    let exe = std::path::Path::new(env!("CARGO_BIN_EXE_ocellus"));

    let sim = Command::new(exe)
        .arg("sim")
        .arg("--rig")
        .arg(&rig_path)
        .args(["--iox-prefix", &prefix, "--seconds", "30"])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // The test's own view of the world's truth.
    let node = NodeBuilder::new()
        .config(&config)
        .create::<ipc::Service>()
        .unwrap();
    let world = WorldSubscriber::create(&node, rig.name()).unwrap();
    let mut supervisor = Supervisor::start(exe, &rig_path, Some(&prefix), &names).unwrap();

    let period_ns = rig.period_ns();
    let stage_cfg = StageConfig {
        rig: rig.name().to_owned(),
        cameras: names.clone(),
        period_ns,
        tolerance_ns: period_ns / 5,
        deadline_ns: period_ns * 8 / 10,
        min_cameras: 2,
        pipeline: PipelineConfig {
            detector: rig.file().detection.detector_config(),
            ..PipelineConfig::default()
        },
        warmup_sets: 25,
        realtime: Default::default(),
        mask_updates: Default::default(),
    };
    let truth = RefCell::new(Vec::<(u64, [f64; 3])>::new());
    let errors = RefCell::new(Vec::<f64>::new());
    let sets = RefCell::new(0u64);
    let started = ocellus_clock::monotonic_ns();
    let report = stage::run::<ipc::Service>(
        &config,
        &stage_cfg,
        rig.calibration().cameras.as_slice(),
        |now: u64| *sets.borrow() >= 150 || now > started + 60_000_000_000,
        |msg, _| {
            world
                .drain(|m| {
                    truth
                        .borrow_mut()
                        .push((m.stamp_ns, m.entities[0].position_m))
                })
                .unwrap();
            *sets.borrow_mut() += 1;
            if *sets.borrow() <= 25 {
                return;
            }
            let points = msg.points();
            if points.len() != 1 || points[0].flags & ocellus_engine::wire::POINT_TENTATIVE != 0 {
                return;
            }
            if let Some(t) = interpolate(&truth.borrow(), msg.stamps.exposure_ns) {
                let p = points[0].position;
                let e =
                    ((p[0] - t[0]).powi(2) + (p[1] - t[1]).powi(2) + (p[2] - t[2]).powi(2)).sqrt();
                errors.borrow_mut().push(e);
            }
        },
        |_| {},
    );
    supervisor.shutdown();
    drop(supervisor);
    // SIGTERM: the sim world stops on iceoryx2's termination request and reports.
    let _ = rustix::process::kill_process(
        rustix::process::Pid::from_child(&sim),
        rustix::process::Signal::TERM,
    );
    let sim_out = sim.wait_with_output().unwrap();
    let sim_err = String::from_utf8_lossy(&sim_out.stderr);
    let report = report.unwrap();
    drop(world);
    drop(node);
    ocellus_engine::supervisor::remove_idle_global_mgmt(&prefix);
    assert!(sim_out.status.success(), "sim world failed: {sim_err}");
    assert!(sim_err.contains("sim world:"), "{sim_err}");
    let errors = errors.into_inner();
    assert!(
        errors.len() >= 80,
        "only {} of {} sets had the one target with truth around it ({:?})",
        errors.len(),
        report.sets,
        report.assembly
    );
    let rms = (errors.iter().map(|e| e * e).sum::<f64>() / errors.len() as f64).sqrt();
    let max = errors.iter().cloned().fold(0.0, f64::max);
    eprintln!(
        "sim target: {} sets, RMS {:.3} mm, max {:.3} mm",
        errors.len(),
        rms * 1e3,
        max * 1e3
    );
    // The target moves at 0.31 m/s: a frame of lag would be 6 mm, a whole-pixel centroid
    // ~2 mm. Interpolated sim states and sub-pixel detection keep it well below both:
    // RMS 0.15–0.20 mm, max 0.26–0.52 mm over 10 debug runs on a loaded 2-core VM (while
    // a clean-clone CI build ran); held to 3× the worst.
    assert!(rms < 0.0006, "RMS {:.3} mm", rms * 1e3);
    assert!(max < 0.0015, "max {:.3} mm", max * 1e3);
}

#[test]
fn a_sim_scene_without_a_sim_section_or_with_bad_entities_is_refused_by_field() {
    let dir = tempfile::tempdir().unwrap();
    Calibration {
        cameras: ocellus_engine::sim::cameras::demo_cameras(2).unwrap(),
        metadata: Default::default(),
    }
    .save(dir.path().join("calibration.toml"))
    .unwrap();
    let cams: String = ["cam0", "cam1"].iter().map(|c| camera_toml(c, 1)).collect();
    let path = dir.path().join("rig.toml");
    let no_sim = format!(
        "name = \"x\"\ncalibration = \"calibration.toml\"\n[scene]\nkind = \"sim\"\n{cams}"
    );
    let e = Rig::from_toml_str(&no_sim, &path).unwrap_err().to_string();
    assert!(e.contains("scene.kind") && e.contains("[sim]"), "{e}");
    let bad = RIG.replace("radius_m = 0.15", "radius_m = -0.15") + &cams;
    let e = Rig::from_toml_str(&bad, &path).unwrap_err().to_string();
    assert!(e.contains("sim.entities[0].motion"), "{e}");
}

/// The matcher's gates in the live stage: from the calibration's recorded residual, or
/// from `[fusion]`; a bad value is refused by field.
#[test]
fn the_stage_derives_its_gates_from_the_calibration_unless_the_rig_sets_them() {
    let dir = tempfile::tempdir().unwrap();
    let mut metadata = toml::Table::new();
    // A rough calibration: 1.5 px per-camera reprojection RMS.
    metadata.insert(
        "wand".into(),
        toml::Value::Table(
            toml::from_str("per_camera_rms_px = { cam0 = 0.4, cam1 = 1.5 }").unwrap(),
        ),
    );
    Calibration {
        cameras: ocellus_engine::sim::cameras::demo_cameras(2).unwrap(),
        metadata,
    }
    .save(dir.path().join("calibration.toml"))
    .unwrap();
    let cams: String = ["cam0", "cam1"].iter().map(|c| camera_toml(c, 1)).collect();
    let path = dir.path().join("rig.toml");
    let gates = |fusion: &str| {
        let text = format!("{RIG}\n[fusion]\n{fusion}\n{cams}");
        let rig = Rig::from_toml_str(&text, &path).map_err(|e| e.to_string())?;
        let c = StageConfig::for_rig(&rig, 0).pipeline.correspondence;
        Ok::<_, String>((c.max_error_px, c.epipolar_gate_px, c.reprojection_gate_px))
    };
    // 4 × 1.5 px, and 8 × for the pairs.
    assert_eq!(gates(""), Ok((6.0, 12.0, 6.0)));
    assert_eq!(gates("max_error_px = 3.0"), Ok((3.0, 12.0, 3.0)));
    assert_eq!(
        gates("max_error_px = 1.0\nepipolar_gate_px = 2.5"),
        Ok((1.0, 2.5, 3.0))
    );
    let e = gates("epipolar_gate_px = -1.0").unwrap_err();
    assert!(e.contains("fusion.epipolar_gate_px"), "{e}");
    let e = gates("max_error_px = nan").unwrap_err();
    assert!(e.contains("fusion.max_error_px"), "{e}");
}

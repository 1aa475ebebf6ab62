//! The synthetic rigs of the calibration tests (tests/calibrate_inputs.rs,
//! tests/ui_calibration.rs).

use std::path::{Path, PathBuf};

use ocellus_triangulate::calibration_file::Calibration;
use ocellus_triangulate::camera::CameraModel;

/// A synthetic rig of `cams` filming `scene` (a TOML `[scene]` body).
pub fn rig_with_scene(name: &str, cams: &[String], scene: &str) -> String {
    let mut s = format!(
        "name = \"{name}\"\ncalibration = \"calibration.toml\"\n[trigger]\nrate_hz = 50.0\n\
         [scene]\n{scene}\n"
    );
    for (i, c) in cams.iter().enumerate() {
        s.push_str(&format!(
            "\n[[cameras]]\nname = \"{c}\"\n[cameras.source]\nkind = \"synthetic\"\n\
             readout_latency_us = 1000\n[cameras.source.render]\nseed = {}\nnoise_sigma = 2.0\n\
             [cameras.source.render.distractors]\ncount = 0\n",
            i + 1
        ));
    }
    s
}

/// A 4-camera synthetic rig filming a waved 0.5 m wand: (rig file, intrinsics-only
/// calibration to refine, the true cameras). The rig's own calibration (the fusion
/// stage's start) is the truth.
pub fn wand_rig(dir: &Path, name: &str) -> (PathBuf, PathBuf, Vec<CameraModel>) {
    let truth = ocellus_engine::sim::cameras::demo_cameras(4).unwrap();
    let names: Vec<String> = truth.iter().map(|c| c.name().to_owned()).collect();
    let save = |path: &Path, cameras: Vec<CameraModel>| {
        Calibration {
            cameras,
            metadata: Default::default(),
        }
        .save(path)
        .unwrap();
    };
    save(&dir.join("calibration.toml"), truth.clone());
    let initial = dir.join("initial.toml");
    save(
        &initial,
        truth
            .iter()
            .map(|c| c.with_pose(ocellus_triangulate::camera::Pose::identity()))
            .collect(),
    );
    let rig = dir.join("rig.toml");
    std::fs::write(
        &rig,
        rig_with_scene(name, &names, "kind = \"wand\"\nlength_m = 0.5"),
    )
    .unwrap();
    (rig, initial, truth)
}

//! `ocellus run` with a rig's `[servo]` section, as a user runs it:
//!
//! - the sim actuator: the demo's sim world (gantry, target, tool plate) with the servo
//!   starting from a registration file that is off by 1° and 5 mm; the closed loop
//!   measures the error away, the open loop keeps it (vision-measured `|target − tip|`,
//!   no ground truth is read by the run);
//! - the Grbl actuator: a static target and the fake Grbl on a pseudo-terminal
//!   (`tests/python/fake_grbl.py`, an independent implementation of Grbl's protocol):
//!   look-and-move in open loop ends with the fake's machine position on the target mapped
//!   through the registration;
//! - a malformed registration file stops the run before anything starts, naming the file
//!   and the field.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::path::Path;
use std::process::{Command, Stdio};

use nalgebra::{Rotation3, Vector3};
use ocellus_engine::servo::registration::RobotFromWorld;
use ocellus_engine::servo::registration_file::RegistrationFile;

fn run(rig: &Path, summary: &Path, prefix: &str, seconds: f64) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .arg("run")
        .arg("--rig")
        .arg(rig)
        .arg("--summary")
        .arg(summary)
        .args(["--iox-prefix", prefix])
        .args(["--seconds", &seconds.to_string()])
        .stdin(Stdio::null())
        .output()
        .unwrap();
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn summary_of(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

fn v3(v: Vector3<f64>) -> String {
    format!("[{:?}, {:?}, {:?}]", v.x, v.y, v.z)
}

#[test]
fn the_sim_gantry_closed_loop_removes_the_registration_error_and_open_loop_keeps_it() {
    let dir = tempfile::tempdir().unwrap();
    let (rig, _) = ocellus_engine::demo::run::write_sim_rig(dir.path(), 3, true).unwrap();
    let layout = ocellus_engine::demo::servo::layout();
    let wrong = layout.nominal_mounting(1.0, 5.0);
    RegistrationFile::of(&wrong, None, None)
        .save(&dir.path().join("registration.toml"))
        .unwrap();
    let (lo, hi) = layout.workspace_robot_m();
    let base = std::fs::read_to_string(&rig).unwrap();
    let with_servo = |mode: &str, registration: &str| {
        format!(
            "{base}\n[servo]\nmode = \"{mode}\"\nregistration = \"{registration}\"\n\
             tool_body = \"tool\"\ntip_in_body_m = {}\nworkspace_min_m = {}\nworkspace_max_m = {}\n\
             [servo.actuator]\nkind = \"sim\"\nentity = {}\n",
            v3(Vector3::from(layout.gantry.tip_in_plate_m)),
            v3(lo),
            v3(hi),
            ocellus_engine::demo::servo::GANTRY_ENTITY,
        )
    };
    let summary = dir.path().join("summary.json");
    let prefix = format!("ocellus_runservo_{}_", std::process::id());

    // A broken registration file: refused at start-up, naming the file and the field.
    std::fs::write(
        dir.path().join("broken.toml"),
        "format = \"ocellus-registration\"\nversion = 1\n\
         rotation = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]\n\
         translation_m = [0.0, nan, 0.0]\n",
    )
    .unwrap();
    std::fs::write(&rig, with_servo("closed", "broken.toml")).unwrap();
    let (ok, _, stderr) = run(&rig, &summary, &prefix, 5.0);
    assert!(!ok);
    assert!(
        stderr.contains("broken.toml") && stderr.contains("translation_m[1] = NaN"),
        "{stderr}"
    );
    assert!(!summary.exists());

    // A Grbl port that is not there: the run stops with the port in the message, and
    // leaves nothing behind (the cameras and the sim world had started).
    std::fs::write(
        &rig,
        with_servo("closed", "registration.toml").replace(
            "kind = \"sim\"\nentity = 1\n",
            "kind = \"grbl\"\nport = \"/nonexistent/ttyOCELLUS\"\n",
        ),
    )
    .unwrap();
    let (ok, _, stderr) = run(&rig, &summary, &prefix, 5.0);
    assert!(!ok);
    assert!(stderr.contains("/nonexistent/ttyOCELLUS"), "{stderr}");
    assert!(
        common::shm_leftovers(&prefix).is_empty(),
        "{:?}",
        common::shm_leftovers(&prefix)
    );
    // Nor a service description: the sim world stopped while creating one once left it
    // unfinished, and the next run of the rig could not open that service.
    assert!(
        common::service_leftovers(&prefix).is_empty(),
        "{:?}",
        common::service_leftovers(&prefix)
    );

    let mut rms = Vec::new();
    let mut truth_rms = Vec::new();
    let mut truth_mean = Vec::new();
    let mut stale = false;
    for mode in ["closed", "open"] {
        std::fs::write(&rig, with_servo(mode, "registration.toml")).unwrap();
        let (ok, stdout, stderr) = run(&rig, &summary, &prefix, 10.0);
        assert!(ok, "{mode}: run failed:\n{stdout}\n{stderr}");
        assert!(
            stdout.contains(&format!("servo {mode} loop on sim gantry")),
            "{stdout}"
        );
        let s = summary_of(&summary);
        eprintln!("{mode}: {}", s["servo"]);
        let servo = &s["servo"];
        let c = &servo["continuous"];
        // ~8 s of the loop at 50 Hz after acquisition.
        assert!(c["commands_sent"].as_u64().unwrap() > 250, "{servo}");
        // Vision was stale (the loop held) in fewer than 1 in 5 ticks in every measured
        // run but one on a machine also running two test loops (93 of 453): then the
        // accuracy figures say how loaded the machine was, not how well the loop works,
        // and are reported rather than bounded.
        let (holds, commands) = (
            c["holds_sent"].as_u64().unwrap(),
            c["commands_sent"].as_u64().unwrap(),
        );
        if holds >= commands / 5 {
            eprintln!("{mode}: vision stale in {holds} ticks against {commands} commands");
            stale = true;
        }
        assert!(
            servo["vision_error_mm"]["samples"].as_u64().unwrap() > 200,
            "{servo}"
        );
        rms.push(servo["vision_error_mm"]["rms_mm"].as_f64().unwrap());
        // The true error (the sim world's tip and target), which the loop does not see:
        // the vision error alone is what the closed loop minimises.
        let truth = &servo["tracking_error_mm"];
        assert!(truth["samples"].as_u64().unwrap() > 200, "{servo}");
        truth_rms.push(truth["rms_mm"].as_f64().unwrap());
        truth_mean.push(truth["mean_mm"].as_f64().unwrap());
        assert_eq!(s["shm_leftovers"], 0, "{s}");
        assert!(
            common::shm_leftovers(&prefix).is_empty(),
            "{:?}",
            common::shm_leftovers(&prefix)
        );
    }
    let open_file_mean = truth_mean[1];
    eprintln!(
        "true RMS: closed {:.2} mm, open {:.2} mm",
        truth_rms[0], truth_rms[1]
    );
    // Closed loop: the tip on the target to vision's noise; open loop: the registration's
    // ~5 mm stay.
    if stale {
        eprintln!("accuracy reported, not bounded: the machine starved the pipeline");
    } else {
        assert!(rms[0] < 1.5, "closed loop {} mm", rms[0]);
        assert!(rms[1] > 3.0, "open loop {} mm", rms[1]);
        // And in truth: the closed loop removes the registration error, the open loop keeps
        // it (the 1°/5 mm error of this rig's registration file).
        // Closed 0.26–1.09 mm, open 4.8–7.0 mm over 14 runs of tests/bounds/runs.sh (debug,
        // 2-core VM under two test loops and builds; stale frame sets make the loop hold
        // while the target moves on, which lifts the RMS). Held to 2.3× the worst closed
        // figure, the open one to keep most of its 5 mm, and their ratio to 0.5 (worst 0.17).
        assert!(
            truth_rms[0] < 2.5,
            "closed loop, true error {} mm",
            truth_rms[0]
        );
        assert!(
            truth_rms[1] > 3.0,
            "open loop, true error {} mm",
            truth_rms[1]
        );
        assert!(
            truth_rms[0] < 0.5 * truth_rms[1],
            "true errors {truth_rms:?}"
        );
    }

    // --register: the guided registration on the sim gantry writes a new file, and the
    // servo runs on it.
    std::fs::write(&rig, with_servo("open", "measured.toml")).unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_ocellus"))
        .args([
            "run",
            "--register",
            "--seconds",
            "40",
            "--iox-prefix",
            &prefix,
        ])
        .arg("--rig")
        .arg(&rig)
        .arg("--summary")
        .arg(&summary)
        .stdin(Stdio::null())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let s = summary_of(&summary);
    eprintln!("register: {}", s["servo"]);
    let fit = &s["servo"]["registered"];
    assert_eq!(fit["points"], 8, "{fit}");
    assert!(fit["rms_mm"].as_f64().unwrap() < 1.0, "{fit}");
    let measured = RegistrationFile::load(&dir.path().join("measured.toml")).unwrap();
    let truth = layout.true_robot_from_world();
    let centre = truth.world_point(&layout.centre_robot_m());
    let off_mm = measured.error_at_m(&truth, &centre) * 1e3;
    let off_deg = measured.rotation_error_rad(&truth).to_degrees();
    eprintln!("measured registration vs truth: {off_mm:.3} mm at the centre, {off_deg:.3} deg");
    assert!(off_mm < 1.0 && off_deg < 0.2, "{off_mm} mm, {off_deg} deg");
    // Open loop on the measured registration: the tip within ~1 mm of the target, where
    // the 1°/5 mm file left 5 mm. The true error (sim truth), its mean: 0.77–1.83 mm
    // over the 11 runs of tests/bounds/runs.sh that kept vision fresh (RMS 0.78–3.26 mm:
    // each watchdog hold on a loaded machine leaves the tip behind the moving target for
    // a moment, and the RMS weighs those moments most). Held to 2.3× the worst mean and
    // to half the same run's 1°/5 mm mean (4.7–5.9 mm). 3 more runs, under two test loops
    // and an OpenCV build, held in 18–76 % of ticks (means 3.0–19 mm): with vision that
    // stale the figure is held only to following the target at all, 3× the worst, 57 mm
    // (a tip left standing is ~100 mm off the target's circle).
    let c = &s["servo"]["continuous"];
    let (holds, commands) = (
        c["holds_sent"].as_u64().unwrap(),
        c["commands_sent"].as_u64().unwrap(),
    );
    let open_measured = s["servo"]["tracking_error_mm"]["mean_mm"].as_f64().unwrap();
    if stale || holds >= commands / 5 {
        eprintln!(
            "register: vision stale in {holds} ticks against {commands} commands: \
             open loop on the measured registration {open_measured:.2} mm, held to 57 mm"
        );
        assert!(open_measured < 57.0, "{open_measured} mm");
    } else {
        assert!(open_measured < 4.2, "{open_measured} mm");
        assert!(
            open_measured < 0.5 * open_file_mean,
            "measured registration {open_measured} mm vs the 1°/5 mm file {open_file_mean} mm"
        );
    }
    assert!(
        common::shm_leftovers(&prefix).is_empty(),
        "{:?}",
        common::shm_leftovers(&prefix)
    );
}

#[test]
fn grbl_look_and_move_puts_the_machine_on_the_mapped_target() {
    let Some(fake) = common::grbl::FakeGrbl::start(
        "grbl_look_and_move_puts_the_machine_on_the_mapped_target",
        &["--lifetime", "120"],
    ) else {
        return;
    };
    let pty = fake.pty.clone();

    let dir = tempfile::tempdir().unwrap();
    let (rig, _) = ocellus_engine::demo::run::write_rig(dir.path(), 3).unwrap();
    // A static target in the middle of the volume.
    let target_world = Vector3::new(0.05, -0.03, 0.9);
    // The machine frame: turned 30° about z; the target is at (12, −8, 5) mm in it.
    let goal_robot = Vector3::new(0.012, -0.008, 0.005);
    let r = Rotation3::from_axis_angle(&Vector3::z_axis(), 30f64.to_radians());
    let t = RobotFromWorld::new(r, goal_robot - r * target_world);
    RegistrationFile::of(&t, Some(0.3), Some(8))
        .save(&dir.path().join("registration.toml"))
        .unwrap();
    let text = std::fs::read_to_string(&rig).unwrap().replace(
        "[scene]\nkind = \"mocap\"\n",
        &format!(
            "[scene]\nkind = \"static\"\nmarkers = [ {{ position_m = {}, radius_m = 0.007, \
             colour = \"white\" }} ]\n",
            v3(target_world)
        ),
    );
    assert!(text.contains("kind = \"static\""));
    std::fs::write(
        &rig,
        format!(
            "{text}\n[servo]\nmode = \"open\"\nregistration = \"registration.toml\"\n\
             workspace_min_m = [-0.05, -0.05, -0.05]\nworkspace_max_m = [0.05, 0.05, 0.05]\n\
             [servo.actuator]\nkind = \"grbl\"\nport = \"{pty}\"\nfeed_mm_min = 1200.0\n"
        ),
    )
    .unwrap();
    let summary = dir.path().join("summary.json");
    let prefix = format!("ocellus_rungrbl_{}_", std::process::id());
    // A run that ends while its jog still runs (30 mm/min: the 15 mm take 30 s) cancels
    // the jog (0x85) before it closes the port.
    let text = std::fs::read_to_string(&rig).unwrap();
    std::fs::write(
        &rig,
        text.replace("feed_mm_min = 1200.0", "feed_mm_min = 30.0"),
    )
    .unwrap();
    let (ok, stdout, stderr) = run(&rig, &summary, &prefix, 4.0);
    assert!(ok, "run failed:\n{stdout}\n{stderr}");
    let slow = summary_of(&summary);
    assert_eq!(
        slow["servo"]["look_and_move"]["moves"], 1,
        "{}",
        slow["servo"]
    );
    std::fs::write(&rig, text).unwrap();
    let (ok, stdout, stderr) = run(&rig, &summary, &prefix, 8.0);
    let events = fake.finish();
    assert!(ok, "run failed:\n{stdout}\n{stderr}");
    let s = summary_of(&summary);
    eprintln!("{}", s["servo"]);
    let lam = &s["servo"]["look_and_move"];
    assert!(lam["moves"].as_u64().unwrap() >= 1, "{lam}");
    assert!(lam["converged_looks"].as_u64().unwrap() >= 1, "{lam}");
    // Every line the fake received was a well-formed jog (after the reset), none lost.
    let jogs: Vec<&str> = events.iter().filter_map(|e| e["line"].as_str()).collect();
    assert!(!jogs.is_empty(), "{events:?}");
    for j in &jogs {
        assert!(
            j.starts_with("$J=G91 G21 ")
                && (j.trim_end().ends_with(" F1200") || j.trim_end().ends_with(" F30")),
            "{j}"
        );
    }
    // The first run's cancel, the soft resets of both opens.
    let rt: Vec<u64> = events.iter().filter_map(|e| e["rt"].as_u64()).collect();
    assert!(rt.contains(&0x85), "no jog cancel: {rt:?}");
    assert!(rt.iter().filter(|b| **b == 0x18).count() >= 2, "{rt:?}");
    assert!(events.iter().all(|e| e["overflow"].is_null()), "{events:?}");
    // Where the fake's machine ended: on the target through the registration, to the
    // triangulation's noise (averaged over 5 frames) and Grbl's 1 µm.
    let end = events.iter().rev().find(|e| !e["mpos"].is_null()).unwrap();
    let mpos: Vec<f64> = end["mpos"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    // The servo's looks saw the machine within its tolerance (0.2 mm) of the mapped
    // target: 95 % of them (a single look is one triangulation, and a loaded machine's
    // late frame can put the last one just over it: 0.225 mm once in a clean-clone CI run
    // whose p95 was 0.10 mm); the target's triangulated position itself carries the rig's
    // error (the demo rig's static points: a few tenths of a mm).
    let vision = &s["servo"]["vision_error_mm"];
    assert!(vision["p95_mm"].as_f64().unwrap() < 0.2, "{vision}");
    assert!(lam["last_error_mm"].as_f64().unwrap() < 0.5, "{lam}");
    let err_mm = (Vector3::new(mpos[0], mpos[1], mpos[2]) * 1e-3 - goal_robot).norm() * 1e3;
    assert!(
        err_mm < 1.0,
        "machine at {mpos:?} mm, goal {goal_robot}: {err_mm} mm"
    );
    let last: Vec<f64> = lam["last_position_mm"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    // (Grbl reports 3 decimals.)
    for (a, b) in last.iter().zip(&mpos) {
        assert!(
            (a - b).abs() < 0.0011,
            "last status {last:?} vs the fake's {mpos:?}"
        );
    }
    assert_eq!(s["shm_leftovers"], 0, "{s}");
    assert!(
        common::shm_leftovers(&prefix).is_empty(),
        "{:?}",
        common::shm_leftovers(&prefix)
    );
}

//! The servo experiments' harness: a `Session` starts the sim world, the capture processes
//! and the fusion stage around a generated rig; a camera can be lost for good mid-run;
//! shutdown leaves nothing behind.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use ocellus_engine::rig::sim::{EntitySettings, MotionSettings, SimSettings, TargetSettings};
use ocellus_engine::servo::session::{Session, SessionSpec};
use ocellus_engine::wire::POINT_TENTATIVE;

#[test]
fn a_session_tracks_the_sim_world_survives_a_lost_camera_and_cleans_up() {
    let spec = SessionSpec {
        name: "servo_session_test".into(),
        cameras: 3,
        rate_hz: 50.0,
        sim: SimSettings {
            rate_hz: 1000.0,
            entities: vec![EntitySettings::Target(TargetSettings {
                radius_m: 0.0125,
                colour: Default::default(),
                motion: MotionSettings::Static {
                    position_m: [0.1, -0.05, 1.0],
                },
            })],
        },
        rigid_bodies: vec![],
        exe: env!("CARGO_BIN_EXE_ocellus").into(),
        rig_dir: None,
        noise_sigma: 1.0,
        distractors: 0,
    };
    let mut session = Session::start(&spec).unwrap();
    let seen = |session: &mut Session, sets: usize| {
        let mut positions = Vec::new();
        let mut cameras = Vec::new();
        let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
        while positions.len() < sets && std::time::Instant::now() < deadline {
            session.poll().unwrap();
            if let Some(m) = session.tracks().latest().unwrap() {
                cameras.push(m.cameras_present.count_ones());
                if let [p] = m.points()
                    && p.flags & POINT_TENTATIVE == 0
                {
                    positions.push(p.position);
                }
            }
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        (positions, cameras)
    };
    let (before, cams_before) = seen(&mut session, 30);
    assert_eq!(before.len(), 30, "the static target was not tracked");
    for p in &before {
        let e = ((p[0] - 0.1).powi(2) + (p[1] + 0.05).powi(2) + (p[2] - 1.0).powi(2)).sqrt();
        assert!(e < 0.002, "tracked {p:?}, truth [0.1, -0.05, 1.0]");
    }
    assert!(cams_before.contains(&3), "{cams_before:?}");
    let mut truth = ocellus_engine::wire::sim::SimWorldMessage::default();
    assert!(session.world().latest(&mut truth).unwrap());
    assert_eq!(truth.entities()[0].position_m, [0.1, -0.05, 1.0]);

    let pid = session.camera_pid(2).unwrap();
    session.kill_camera(2).unwrap();
    assert!(session.camera_pid(2).is_none());
    assert!(
        !std::path::Path::new(&format!("/proc/{pid}")).exists() || {
            // A zombie is reaped by kill(); the directory may linger for a moment.
            std::thread::sleep(std::time::Duration::from_millis(200));
            !std::path::Path::new(&format!("/proc/{pid}")).exists()
        }
    );
    std::thread::sleep(std::time::Duration::from_millis(300));
    let (after, cams_after) = seen(&mut session, 30);
    assert_eq!(
        after.len(),
        30,
        "tracking stopped after losing one of three cameras"
    );
    assert!(
        cams_after.iter().rev().take(10).all(|&c| c == 2),
        "the killed camera came back: {cams_after:?}"
    );
    let report = session.shutdown().unwrap();
    assert_eq!(report.capture_restarts, vec![0, 0, 0]);
    assert!(
        report.fusion.assembly.partial >= 10,
        "{:?}",
        report.fusion.assembly
    );
    assert_eq!(report.shm_leftovers, 0);
}

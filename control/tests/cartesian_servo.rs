//! Gantry closed on its own encoders at 50 Hz: step response and trajectory tracking.
#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers outside #[test] fns

use nalgebra::Vector3;
use ocellus_control::actuator::{Actuator, SimActuator};
use ocellus_control::cartesian::{
    AxisParams, CartesianCommand, CartesianRobot, CartesianServo, CartesianServoConfig,
};
use ocellus_control::loop_runner::DEFAULT_LOOP_RATE_HZ;
use ocellus_control::trajectory::{Circle, Reference, Step, Trajectory};

const DT: f64 = 1.0 / DEFAULT_LOOP_RATE_HZ;

fn setup(start: Vector3<f64>) -> (SimActuator<CartesianRobot>, CartesianServo) {
    let tool = Vector3::new(0.0, 0.0, -0.05);
    let robot = CartesianRobot::new([AxisParams::default(); 3], tool, start).unwrap();
    let servo = CartesianServo::new(CartesianServoConfig {
        tool_offset_m: tool.into(),
        ..CartesianServoConfig::default()
    })
    .unwrap();
    (SimActuator::new(robot, CartesianCommand::default()), servo)
}

/// Runs the 50 Hz loop for `seconds`, returning the tip error per tick.
fn run(
    act: &mut SimActuator<CartesianRobot>,
    servo: &mut CartesianServo,
    traj: &dyn Trajectory,
    seconds: f64,
) -> Vec<(f64, Vector3<f64>)> {
    let n = (seconds / DT).round() as usize;
    let mut log = Vec::with_capacity(n);
    for k in 0..n {
        let t = k as f64 * DT;
        let r: Reference = traj.sample(t);
        let cmd = servo.step(&r, &act.plant().encoder_positions_m(), DT);
        act.send(&cmd).unwrap();
        act.advance(DT);
        log.push((
            t + DT,
            act.plant().tip_position_m() - traj.sample(t + DT).position_m,
        ));
    }
    log
}

#[test]
fn axis_step_response_settles_without_overshoot() {
    let start = Vector3::new(0.1, 0.1, 0.1);
    let (mut act, mut servo) = setup(start);
    let tip0 = act.plant().tip_position_m();
    let step = 0.05; // 50 mm on x
    let traj = Step::new(tip0, tip0 + Vector3::new(step, 0.0, 0.0), 0.0).unwrap();
    let log = run(&mut act, &mut servo, &traj, 5.0);
    // Overshoot: how far the tip went past the target, as a fraction of the step.
    let overshoot = log
        .iter()
        .map(|(_, e)| e[0])
        .fold(f64::MIN, f64::max)
        .max(0.0)
        / step;
    // Settling (2 % band, stays inside afterwards).
    let band = 0.02 * step;
    let settle_idx = log
        .iter()
        .rposition(|(_, e)| e[0].abs() > band)
        .map_or(0, |i| i + 1);
    let settling_s = log.get(settle_idx).map_or(f64::INFINITY, |(t, _)| *t);
    let final_err = log.last().unwrap().1;
    println!(
        "step 50 mm: overshoot {:.2} %, settling(2 %) {settling_s:.2} s, final error {:.1} µm",
        overshoot * 100.0,
        final_err.norm() * 1e6
    );
    assert!(overshoot < 0.01, "overshoot {overshoot}");
    assert!(settling_s < 1.0, "settling {settling_s}");
    // Encoder resolution 10 µm: steady state within a few counts.
    assert!(final_err.norm() < 3.0e-5, "final error {final_err}");
}

#[test]
fn tracks_circle_on_encoder_feedback() {
    let center = Vector3::new(0.25, 0.25, 0.2);
    let traj = Circle::new(center, 0.05, 4.0, 0.0).unwrap();
    let (mut act, mut servo) = setup(traj.sample(0.0).position_m - Vector3::new(0.0, 0.0, -0.05));
    let log = run(&mut act, &mut servo, &traj, 12.0);
    let tail: Vec<_> = log.iter().filter(|(t, _)| *t > 4.0).collect();
    let rms = (tail.iter().map(|(_, e)| e.norm_squared()).sum::<f64>() / tail.len() as f64).sqrt();
    let max = tail.iter().map(|(_, e)| e.norm()).fold(0.0, f64::max);
    println!(
        "circle r 50 mm, 4 s period: RMS {:.3} mm, max {:.3} mm",
        rms * 1e3,
        max * 1e3
    );
    // Velocity feed-forward + PI: the residual is the drive loop's phase lag at 78 mm/s.
    assert!(rms < 0.5e-3, "rms {rms}");
}

#[test]
fn hold_stops_the_axes() {
    let (mut act, mut servo) = setup(Vector3::new(0.1, 0.1, 0.1));
    let tip0 = act.plant().tip_position_m();
    let traj = Step::new(tip0, tip0 + Vector3::new(0.2, 0.0, 0.0), 0.0).unwrap();
    run(&mut act, &mut servo, &traj, 0.3);
    assert!(act.plant().axis_velocities_m_s()[0] > 0.1);
    let cmd = servo.hold();
    act.send(&cmd).unwrap();
    act.advance(0.5);
    let p = act.plant().axis_positions_m();
    act.advance(0.5);
    // The drive's integral bleeds off slowly, so a creep below 1 µm/s may remain.
    assert!(act.plant().axis_velocities_m_s().norm() < 1e-6);
    assert!((act.plant().axis_positions_m() - p).norm() < 1e-5);
}

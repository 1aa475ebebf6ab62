//! Pelican closed through the outer position loop at 50 Hz with noisy measurements:
//! take-off to a waypoint, hover RMS, gust recovery, loss of measurements, determinism.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)] // test helpers

use nalgebra::Vector3;
use ocellus_clock::ManualClock;
use ocellus_control::actuator::{Actuator, SimActuator};
use ocellus_control::attitude::{AttitudeCommand, AttitudeConfig};
use ocellus_control::loop_runner::{LoopConfig, LoopRunner};
use ocellus_control::noise::GaussianNoise;
use ocellus_control::plant::Plant;
use ocellus_control::position::{PositionConfig, PositionController};
use ocellus_control::quadrotor::{Disturbance, QuadrotorParams, QuadrotorState};
use ocellus_control::trajectory::{MotionLimits, Reference, Step, Trajectory, Waypoints};
use ocellus_control::vehicle::SimQuadrotor;
use ocellus_control::watchdog::{RawMeasurement, SafetyPolicy, Verdict, Watchdog, WatchdogConfig};

const POSITION_NOISE_M: f64 = 0.001; // 1 mm: a good mocap's per-axis noise
const VELOCITY_NOISE_M_S: f64 = 0.02;

struct Scenario {
    seed: u64,
    seconds: f64,
    /// Gust: (start s, end s, force N).
    gust: Option<(f64, f64, Vector3<f64>)>,
    /// Measurements stop from this time on.
    blackout_from_s: Option<f64>,
}

struct Sample {
    t_s: f64,
    true_m: Vector3<f64>,
    ref_m: Vector3<f64>,
}

struct Outcome {
    log: Vec<Sample>,
    hover_estimate: f64,
    watchdog: Watchdog,
    on_ground: bool,
}

fn fly(s: &Scenario, traj: &dyn Trajectory) -> Outcome {
    fly_ff(s, traj, &|_| Vector3::zeros())
}

/// [`fly`] with an acceleration feed-forward `accel(t)`.
fn fly_ff(s: &Scenario, traj: &dyn Trajectory, accel: &dyn Fn(f64) -> Vector3<f64>) -> Outcome {
    let params = QuadrotorParams::pelican();
    let vehicle = SimQuadrotor::new(
        params,
        AttitudeConfig::default(),
        QuadrotorState::at_rest(Vector3::zeros()),
    )
    .unwrap();
    let mut act = SimActuator::new(vehicle, AttitudeCommand::default());
    // PX4's default hover thrust 0.5 although the Pelican needs 0.35: the estimate must learn it.
    let mut pos = PositionController::new(PositionConfig::default()).unwrap();
    let mut wd = Watchdog::new(WatchdogConfig {
        policy: SafetyPolicy::HoverThenLand { land_after_s: 2.0 },
        ..WatchdogConfig::default()
    })
    .unwrap();
    let mut runner = LoopRunner::new(ManualClock::new(0), LoopConfig::default()).unwrap();
    let dt = runner.period_s();
    let mut noise = GaussianNoise::new(s.seed);
    let n = (s.seconds / dt).round() as usize;
    let mut log = Vec::with_capacity(n);
    for _ in 0..n {
        let tick = runner.wait_next();
        let t = tick.now_ns as f64 * 1e-9;
        let st = act.plant().state();
        let blackout = s.blackout_from_s.is_some_and(|b| t >= b);
        let raw = (!blackout).then(|| RawMeasurement {
            stamp_ns: tick.now_ns,
            position_m: st.position_m + noise.vector3(POSITION_NOISE_M),
            velocity_m_s: st.velocity_m_s + noise.vector3(VELOCITY_NOISE_M_S),
            yaw_rad: st.euler_rad().2,
        });
        let r = traj.sample(t);
        let cmd = match wd.check(tick.now_ns, raw.as_ref()) {
            Verdict::Fresh(m) => pos.step_with_accel(&r, &accel(t), 0.0, &m, dt),
            Verdict::Safe(a) => pos.safe_command(&a),
        };
        act.send(&cmd).unwrap();
        let force = match s.gust {
            Some((a, b, f)) if t >= a && t < b => f,
            _ => Vector3::zeros(),
        };
        act.plant_mut()
            .quadrotor_mut()
            .set_disturbance(Disturbance {
                wind_m_s: Vector3::zeros(),
                force_n: force,
            });
        act.advance(dt);
        log.push(Sample {
            t_s: act.plant().time_s(),
            true_m: act.plant().state().position_m,
            ref_m: r.position_m,
        });
    }
    Outcome {
        log,
        hover_estimate: pos.hover_thrust_estimate(),
        on_ground: act.plant().quadrotor().on_ground(),
        watchdog: wd,
    }
}

fn waypoint() -> Step {
    Step::new(Vector3::zeros(), Vector3::new(1.0, -0.5, 1.5), 0.0).unwrap()
}

fn rms_between(log: &[Sample], a: f64, b: f64) -> f64 {
    let e: Vec<f64> = log
        .iter()
        .filter(|s| s.t_s >= a && s.t_s < b)
        .map(|s| (s.true_m - s.ref_m).norm_squared())
        .collect();
    (e.iter().sum::<f64>() / e.len() as f64).sqrt()
}

#[test]
fn takes_off_to_waypoint_and_holds_it() {
    let out = fly(
        &Scenario {
            seed: 1,
            seconds: 25.0,
            gust: None,
            blackout_from_s: None,
        },
        &waypoint(),
    );
    let rms = rms_between(&out.log, 15.0, 25.0);
    let settle = out
        .log
        .iter()
        .rposition(|s| (s.true_m - s.ref_m).norm() > 0.05)
        .map_or(0.0, |i| out.log[i].t_s);
    let overshoot_z = out
        .log
        .iter()
        .map(|s| s.true_m.z - 1.5)
        .fold(f64::MIN, f64::max);
    println!(
        "waypoint (1, −0.5, 1.5): within 5 cm after {settle:.2} s, z overshoot {:.1} cm, hover RMS {:.2} mm, hover-thrust estimate {:.3} (true {:.3})",
        overshoot_z * 100.0,
        rms * 1e3,
        out.hover_estimate,
        QuadrotorParams::pelican().hover_thrust_fraction()
    );
    assert!(rms < 0.02, "hover RMS {rms} m (goal ≤ 2 cm)");
    assert!(settle < 12.0, "settling {settle}");
    assert!((out.hover_estimate - QuadrotorParams::pelican().hover_thrust_fraction()).abs() < 0.01);
    assert_eq!(out.watchdog.counters().rejections(), 0);
}

#[test]
fn recovers_from_a_gust() {
    // 3 N sideways for 0.5 s (0.3 g on a 1 kg vehicle) once it is hovering.
    let out = fly(
        &Scenario {
            seed: 2,
            seconds: 30.0,
            gust: Some((18.0, 18.5, Vector3::new(3.0, 0.0, 0.0))),
            blackout_from_s: None,
        },
        &waypoint(),
    );
    let peak = out
        .log
        .iter()
        .filter(|s| s.t_s > 18.0)
        .map(|s| (s.true_m - s.ref_m).norm())
        .fold(0.0, f64::max);
    let back = |band: f64| {
        out.log
            .iter()
            .rposition(|s| (s.true_m - s.ref_m).norm() > band)
            .map(|i| out.log[i].t_s - 18.0)
            .unwrap()
    };
    let (back, back2) = (back(0.05), back(0.02));
    // PX4's gentle default gains (xy P 0.95, vel I 0.4) leave a slow integral tail.
    println!(
        "gust 3 N × 0.5 s: peak excursion {:.1} cm, back within 5 cm after {back:.2} s, 2 cm after {back2:.2} s",
        peak * 100.0
    );
    assert!(
        peak > 0.05,
        "the gust must visibly push the vehicle ({peak})"
    );
    assert!(back < 6.0, "recovery {back}");
    assert!(back2 < 12.0, "recovery to 2 cm {back2}");
    assert!(rms_between(&out.log, 27.0, 30.0) < 0.02);
}

#[test]
fn measurement_loss_hovers_then_lands() {
    let out = fly(
        &Scenario {
            seed: 3,
            seconds: 40.0,
            gust: None,
            blackout_from_s: Some(15.0),
        },
        &waypoint(),
    );
    let c = out.watchdog.counters();
    println!(
        "blackout at 15 s: missing {}, safe entries {}, landings {}, on ground {}",
        c.missing, c.safe_entries, c.landings, out.on_ground
    );
    // In the 2 s hover window the vehicle stays near where it was (open-loop hover).
    let at = |t: f64| out.log.iter().find(|s| s.t_s >= t).unwrap().true_m;
    assert!(
        (at(16.9) - at(15.0)).norm() < 0.3,
        "drift {}",
        (at(16.9) - at(15.0)).norm()
    );
    assert_eq!(c.safe_entries, 1);
    assert_eq!(c.landings, 1);
    assert!(c.missing > 1000);
    assert!(out.on_ground, "landed");
}

#[test]
fn same_seed_same_flight() {
    let s = |seed| Scenario {
        seed,
        seconds: 6.0,
        gust: Some((3.0, 3.2, Vector3::new(0.0, 2.0, 0.0))),
        blackout_from_s: None,
    };
    let a = fly(&s(7), &waypoint());
    let b = fly(&s(7), &waypoint());
    let c = fly(&s(8), &waypoint());
    assert!(a.log.iter().zip(&b.log).all(|(x, y)| x.true_m == y.true_m));
    assert!(a.log.iter().zip(&c.log).any(|(x, y)| x.true_m != y.true_m));
}

/// Hover at the tour's first point until `t0_s`, then fly the tour.
struct TourAfter {
    t0_s: f64,
    tour: Waypoints,
}

impl Trajectory for TourAfter {
    fn sample(&self, t_s: f64) -> Reference {
        self.tour.sample(t_s - self.t0_s)
    }
}

#[test]
fn acceleration_feed_forward_follows_a_jerk_limited_tour() {
    let hover = Vector3::new(0.0, 0.0, 1.0);
    let pts = vec![
        hover,
        hover + Vector3::new(0.0, 0.3, 0.0),
        hover + Vector3::new(0.0, 0.3, 0.3),
        hover + Vector3::new(0.0, -0.3, 0.3),
        hover,
    ];
    let limits = MotionLimits {
        max_speed_m_s: 0.5,
        max_accel_m_s2: 1.0,
        max_jerk_m_s3: 4.0,
    };
    let t = TourAfter {
        t0_s: 8.0,
        tour: Waypoints::with_limits(pts, &limits).unwrap(),
    };
    let end = t.t0_s + t.tour.duration_s();
    let s = Scenario {
        seed: 11,
        seconds: end + 1.0,
        gust: None,
        blackout_from_s: None,
    };
    let without = fly(&s, &t);
    let with = fly_ff(&s, &t, &|time| t.tour.acceleration_m_s2(time - t.t0_s));
    let rms_without = rms_between(&without.log, t.t0_s, end);
    let rms_with = rms_between(&with.log, t.t0_s, end);
    println!(
        "tour {:.2} s: RMS to reference {:.1} mm without, {:.1} mm with acceleration feed-forward",
        end - t.t0_s,
        rms_without * 1e3,
        rms_with * 1e3
    );
    // The velocity loop alone needs an error of a / vel_p to accelerate: it lags.
    assert!(rms_with < 0.6 * rms_without, "{rms_with} vs {rms_without}");
    assert!(rms_with < 0.05, "{rms_with}");
}

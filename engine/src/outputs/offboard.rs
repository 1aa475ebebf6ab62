//! A rig vehicle in `offboard` mode (`[[vehicles]] mode = "offboard"`, `docs/VEHICLES.md`):
//! Ocellus streams the body's pose to the autopilot (as in `pose` mode, through
//! [`PoseVehicle`]) and flies it, running the PX4-style position cascade
//! ([`crate::flight::servo`]) and sending SET_ATTITUDE_TARGET at `setpoint_rate_hz`.
//!
//! ```text
//! Ground ──(take-off asked, autopilot heard, fresh pose inside the geofence)──► Arming
//! Arming ──ARM accepted──► Streaming ──0.5 s of level idle set-points──► Switching
//! Switching ──OFFBOARD accepted──► Flying ──(land_after_s, run stops, geofence left,
//!                                            no pose for hold_s)──► Landing ──disarmed──► Landed
//! ```
//!
//! Safety (each event counted in [`FlightReport`]):
//! - ARM is never sent without a fresh, finite pose of the body inside the geofence
//!   (`[fusion.volume]`); the pose must stay fresh up to the switch to OFFBOARD, or the
//!   vehicle is disarmed again.
//! - In flight, every set-point comes from a watchdog-validated measurement; a pose older
//!   than `max_age_frames` periods gives the level hover command on the last estimate,
//!   and after `hold_s` NAV_LAND (the autopilot lands on its own estimate).
//! - Leaving the geofence lands. A mode change by the autopilot or a pilot (the heartbeat
//!   no longer says OFFBOARD), a disarm, or a silent link (no heartbeat for 3 s) stops
//!   every command for good: the autopilot's own failsafe (PX4 `COM_OF_LOSS_T`,
//!   `COM_OBL_RC_ACT`) is in charge then.
//! - Ticks run on the clock, not only on tracks messages: when the cameras stop, the
//!   watchdog still runs every period from [`Sink::poll`].
//!
//! Modes are PX4's (custom main mode 6 = OFFBOARD; the sim autopilot plays PX4) or
//! ArduPilot Copter's (GUIDED_NOGPS = 20, which takes attitude set-points), chosen by the
//! autopilot's HEARTBEAT.

use hdrhistogram::Histogram;
use nalgebra::Vector3;
use ocellus_control::attitude::AttitudeCommand;
use ocellus_control::mavlink_link::common::{MavCmd, MavModeFlag};
use ocellus_control::mavlink_link::{
    DEFAULT_VEHICLE_TIMEOUT_NS, YawRateMapping, set_attitude_target,
};
use ocellus_control::position::PositionConfig;
use serde::Serialize;

use super::mavlink::{PoseVehicle, VehicleCounters};
use super::{OutputCounters, OutputError, RigInfo, Sink};
use crate::flight::estimator::EstimatorConfig;
use crate::flight::plan::{FlightPlan, Phase};
use crate::flight::servo::{Action, VehicleConfig, VehicleServo};
use crate::metrics::{MAX_LATENCY_US, Percentiles};
use crate::rig::vehicles::{OffboardSettings, VehicleSettings};
use crate::wire::TracksMessage;
use crate::wire::sim::{EntityTruth, SimWorldMessage};

/// `MAV_AUTOPILOT_ARDUPILOTMEGA`.
const AUTOPILOT_ARDUPILOT: u32 = 3;
/// PX4 custom main mode OFFBOARD.
const PX4_OFFBOARD: u32 = 6;
/// ArduPilot Copter GUIDED_NOGPS (attitude set-points without a position estimate).
const ARDUPILOT_GUIDED_NOGPS: u32 = 20;
/// Level idle set-points before asking for OFFBOARD, ns (PX4 wants a stream first).
const STREAM_BEFORE_SWITCH_NS: u64 = 500_000_000;
/// A command without an answer is sent again after this, ns.
const RESEND_NS: u64 = 500_000_000;
/// A refused command is asked again after this, ns.
const RETRY_NS: u64 = 1_000_000_000;
/// Tries of one command before the flight is given up.
const MAX_TRIES: u32 = 5;
/// True position error beyond which a vehicle counts as pushed off its hover point, m.
const GUST_RECOVERED_M: f64 = 0.02;

/// Where the flight is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FlightState {
    /// On the ground, waiting for the take-off request, the autopilot and a fresh pose.
    Ground,
    /// ARM sent.
    Arming,
    /// Armed; level idle set-points streaming before the mode switch.
    Streaming,
    /// OFFBOARD (GUIDED_NOGPS) asked for.
    Switching,
    /// In offboard: the position loop flies the plan.
    Flying,
    /// NAV_LAND sent: the autopilot lands.
    Landing,
    /// Disarmed after the flight.
    Landed,
    /// Given up (a refused command, the link silent, the mode taken over): no more
    /// commands; the autopilot's own failsafe is in charge.
    Aborted,
}

/// An offboard vehicle's flight, for the summary.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FlightReport {
    /// Where it ended.
    pub state: FlightState,
    /// Why it landed or was given up (`plan`, `run stopped`, `vision lost`, `geofence`,
    /// `mode taken over`, `link lost`, …), if it did.
    pub reason: Option<&'static str>,
    /// Ticks while a take-off waited for a fresh pose inside the geofence (ARM withheld).
    pub arm_withheld: u64,
    /// ARM requests sent (retransmissions included).
    pub arm_requests: u64,
    /// ARM refusals (COMMAND_ACK other than ACCEPTED).
    pub arm_refused: u64,
    /// Mode requests sent.
    pub mode_requests: u64,
    /// Mode refusals.
    pub mode_refused: u64,
    /// NAV_LAND requests sent.
    pub land_requests: u64,
    /// DISARM requests sent (the pose went stale before take-off).
    pub disarm_requests: u64,
    /// SET_ATTITUDE_TARGETs sent: level idle ones before the switch, and in flight.
    pub setpoints_sent: u64,
    /// Of those, in flight from a fresh measurement.
    pub commands: u64,
    /// Of those, the safe level hover on the last estimate (no fresh pose).
    pub safe_commands: u64,
    /// Times the safe hover began.
    pub safe_entries: u64,
    /// Set-points not sent: the link refused them (an unreachable peer, …).
    pub setpoint_errors: u64,
    /// Landings begun because the estimate left the geofence.
    pub geofence_breaches: u64,
    /// Seconds of flight (first command in OFFBOARD to the landing request).
    pub flight_s: f64,
    /// Estimate − set-point while hovering (plan phase `hover`), RMS, mm: what vision
    /// saw.
    pub hover_rms_mm: f64,
    /// Mid-exposure of the measurement → its SET_ATTITUDE_TARGET sent, µs.
    pub exposure_to_setpoint_us: Percentiles,
    /// In a sim scene, the sim world's ground truth.
    pub truth: Option<TruthReport>,
}

/// What the sim world's truth says of a flight.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct TruthReport {
    /// The sim world's entity index of the vehicle.
    pub entity: u32,
    /// True position − hover set-point while hovering outside gusts and their
    /// recovery, RMS, mm.
    pub hover_rms_mm: f64,
    /// The largest such error, mm.
    pub hover_max_mm: f64,
    /// Samples of it (one per set-point tick).
    pub hover_samples: u64,
    /// Gusts that ended while the vehicle was flying.
    pub gusts: u64,
    /// The largest true error from a gust's start to its recovery, mm.
    pub gust_peak_mm: f64,
    /// The longest time from a gust's end to the vehicle back within 2 cm for good (for
    /// a second), s; `NaN` (`null` in JSON) if the last gust's vehicle was not back
    /// before the hover ended.
    pub gust_recovery_s: f64,
    /// At the end: on the ground and disarmed.
    pub landed: bool,
    /// Touchdowns, and the vertical speed at the last one, m/s.
    pub touchdowns: u64,
    /// The speed at the last touchdown, m/s.
    pub touchdown_speed_m_s: f64,
    /// The autopilot's own link-loss failsafes (set-points stopped in OFFBOARD).
    pub link_failsafes: u64,
}

/// The truth side: the vehicle's entity and the running figures.
#[derive(Default)]
struct Truth {
    entity: Option<u32>,
    latest: Option<EntityTruth>,
    report: TruthReport,
    sum_sq: f64,
    /// Gust under way or recovering: (ended at, last time out of 2 cm).
    gust: Option<(Option<u64>, u64)>,
}

struct Request {
    command: MavCmd,
    params: [f32; 7],
    sent_ns: u64,
    tries: u32,
}

/// One `[[vehicles]]` entry in `offboard` mode, its link open.
pub struct OffboardVehicle {
    pose: PoseVehicle,
    settings: OffboardSettings,
    config: VehicleConfig,
    fence: Option<(Vector3<f64>, Vector3<f64>)>,
    servo: Option<VehicleServo>,
    state: FlightState,
    since_ns: u64,
    request: Option<Request>,
    period_ns: u64,
    next_tick_ns: u64,
    last_tick_ns: Option<u64>,
    takeoff: bool,
    flying_from_ns: Option<u64>,
    hover_sq: (f64, u64),
    in_safe: bool,
    report: FlightReport,
    latency: Histogram<u64>,
    truth: Option<Truth>,
    last_warned_ns: u64,
    control: Option<super::control::VehicleEnd>,
}

impl std::fmt::Debug for OffboardVehicle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("OffboardVehicle")
            .field("pose", &self.pose)
            .field("state", &self.state)
            .finish_non_exhaustive()
    }
}

impl OffboardVehicle {
    /// Opens the vehicle's link.
    pub fn open(v: &VehicleSettings, rig: &RigInfo) -> Result<Self, OutputError> {
        let pose = PoseVehicle::open(v, rig)?;
        let body_id = rig
            .bodies
            .iter()
            .find(|b| b.name == v.body)
            .map_or(0, |b| b.id);
        let o = &v.offboard;
        let period_ns = (1e9 / rig.rate_hz) as u64;
        let config = VehicleConfig {
            body_id,
            position: o.gains.apply(PositionConfig {
                hover_thrust: o.hover_thrust,
                max_tilt_rad: o.max_tilt_deg.to_radians(),
                ..PositionConfig::default()
            }),
            estimator: EstimatorConfig::default(),
            max_age_ns: period_ns.saturating_mul(u64::from(v.pose.max_age_frames)),
            land_after_s: o.hold_s,
        };
        // The configuration is checked now, so a bad one fails the start-up.
        VehicleServo::new(
            &config,
            FlightPlan::new(Vector3::zeros(), Vector3::new(0.0, 0.0, 1.0), o.takeoff_s)
                .map_err(|e| vehicle_error(v.name(), e))?,
        )
        .map_err(|e| vehicle_error(v.name(), e))?;
        let fence = rig
            .volume
            .as_ref()
            .map(|f| (Vector3::from(f.min_m), Vector3::from(f.max_m)));
        if fence.is_none() {
            return Err(OutputError::Vehicle {
                vehicle: v.name().to_owned(),
                reason: "an offboard vehicle needs [fusion.volume] as its geofence".into(),
            });
        }
        let latency = Histogram::<u64>::new_with_bounds(1, MAX_LATENCY_US, 3)
            .map_err(|e| vehicle_error(v.name(), e))?;
        Ok(OffboardVehicle {
            pose,
            settings: o.clone(),
            config,
            fence,
            servo: None,
            state: FlightState::Ground,
            since_ns: 0,
            request: None,
            period_ns: (1e9 / o.setpoint_rate_hz) as u64,
            next_tick_ns: 0,
            last_tick_ns: None,
            takeoff: o.auto_takeoff,
            flying_from_ns: None,
            hover_sq: (0.0, 0),
            in_safe: false,
            report: FlightReport {
                state: FlightState::Ground,
                reason: None,
                arm_withheld: 0,
                arm_requests: 0,
                arm_refused: 0,
                mode_requests: 0,
                mode_refused: 0,
                land_requests: 0,
                disarm_requests: 0,
                setpoints_sent: 0,
                commands: 0,
                safe_commands: 0,
                safe_entries: 0,
                setpoint_errors: 0,
                geofence_breaches: 0,
                flight_s: 0.0,
                hover_rms_mm: 0.0,
                exposure_to_setpoint_us: Percentiles::default(),
                truth: None,
            },
            latency,
            truth: rig.sim_scene.then(Truth::default),
            last_warned_ns: 0,
            control: None,
        })
    }

    /// Takes commands from the control socket (`ocellus run --control`).
    pub fn with_control(mut self, control: Option<super::control::VehicleEnd>) -> Self {
        self.control = control;
        self
    }

    /// Carries out a control-socket command.
    fn command(
        &mut self,
        c: super::control::VehicleCommand,
        now_ns: u64,
    ) -> Result<String, String> {
        use super::control::VehicleCommand as C;
        match (c, self.state) {
            (C::Takeoff, FlightState::Ground | FlightState::Landed) => {
                self.takeoff = true;
                self.set_state(FlightState::Ground, now_ns);
                self.report.reason = None;
                Ok("take-off requested: it arms once the autopilot is heard and the pose is fresh inside the geofence".into())
            }
            (C::Takeoff, s) => Err(format!("not on the ground ({s:?})")),
            (C::Land, FlightState::Flying) => {
                self.land("commanded", now_ns);
                Ok("NAV_LAND sent".into())
            }
            (C::Land, FlightState::Arming | FlightState::Streaming | FlightState::Switching) => {
                self.end(FlightState::Aborted, "commanded", now_ns);
                self.ask(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7], now_ns);
                Ok("take-off cancelled: DISARM sent".into())
            }
            (C::Land, FlightState::Ground) => {
                self.takeoff = false;
                Ok("take-off request withdrawn".into())
            }
            (C::Land, s) => Err(format!("not flying ({s:?})")),
            (C::Goto(p), FlightState::Flying) => {
                let target = Vector3::from(p);
                if !self.inside(&target) {
                    return Err(format!("{p:?} is outside the geofence [fusion.volume]"));
                }
                let Some(servo) = self.servo.as_mut() else {
                    return Err("no flight plan".into());
                };
                let Some(from) = servo.estimator().last().map(|m| m.position_m) else {
                    return Err("no estimate of the vehicle yet".into());
                };
                let duration = ((target - from).norm() / self.settings.max_speed_m_s).max(0.5);
                let plan = FlightPlan::new(from, target, duration).map_err(|e| e.to_string())?;
                servo.replan(plan, now_ns);
                tracing::info!(vehicle = %self.pose.name(), to = ?p, duration_s = duration, "offboard vehicle: goto");
                Ok(format!("flying to {p:?} in {duration:.1} s"))
            }
            (C::Goto(_), s) => Err(format!("not flying ({s:?})")),
        }
    }

    fn serve_commands(&mut self, now_ns: u64) {
        while let Some(r) = self
            .control
            .as_ref()
            .and_then(|c| c.requests.try_recv().ok())
        {
            let answer = self.command(r.command, now_ns);
            let _ = r.reply.send(answer);
        }
    }

    /// Where the flight is.
    pub fn state(&self) -> FlightState {
        self.state
    }

    /// The flight so far.
    pub fn report(&self) -> FlightReport {
        let mut r = self.report;
        r.state = self.state;
        r.hover_rms_mm = if self.hover_sq.1 > 0 {
            (self.hover_sq.0 / self.hover_sq.1 as f64).sqrt() * 1e3
        } else {
            0.0
        };
        r.exposure_to_setpoint_us = Percentiles::of(&self.latency);
        r.truth = self.truth.as_ref().and_then(|t| {
            t.entity.map(|_| {
                let mut tr = t.report;
                if tr.hover_samples > 0 {
                    tr.hover_rms_mm = (t.sum_sq / tr.hover_samples as f64).sqrt() * 1e3;
                }
                if t.gust.is_some() {
                    tr.gust_recovery_s = f64::NAN;
                }
                if let Some(e) = &t.latest {
                    use crate::sim::quadrotor as q;
                    tr.landed = e.extra[q::EXTRA_ON_GROUND] > 0.5 && e.extra[q::EXTRA_ARMED] < 0.5;
                    tr.touchdowns = e.extra[q::EXTRA_TOUCHDOWNS] as u64;
                    tr.touchdown_speed_m_s = e.extra[q::EXTRA_TOUCHDOWN_SPEED];
                    tr.link_failsafes = e.extra[q::EXTRA_FAILSAFE_ENTRIES] as u64;
                }
                tr
            })
        });
        r
    }

    fn set_state(&mut self, s: FlightState, now_ns: u64) {
        if s != self.state {
            tracing::info!(vehicle = %self.pose.name(), from = ?self.state, to = ?s, "offboard vehicle");
        }
        self.state = s;
        self.since_ns = now_ns;
        if let Some(Ok(mut shared)) = self.control.as_ref().map(|c| c.state.lock()) {
            *shared = s;
        }
    }

    fn end(&mut self, s: FlightState, reason: &'static str, now_ns: u64) {
        if self.report.reason.is_none() {
            self.report.reason = Some(reason);
        }
        if let Some(t0) = self.flying_from_ns.take() {
            self.report.flight_s += now_ns.saturating_sub(t0) as f64 * 1e-9;
        }
        match s {
            FlightState::Aborted => {
                tracing::error!(vehicle = %self.pose.name(), reason, "offboard vehicle: no more commands; the autopilot's failsafe is in charge")
            }
            _ => tracing::warn!(vehicle = %self.pose.name(), reason, "offboard vehicle: landing"),
        }
        self.request = None;
        self.set_state(s, now_ns);
    }

    /// The fresh pose's position, if the last measured one is at most `max_age_ns` old
    /// and inside the geofence.
    fn fresh_position(&self, now_ns: u64) -> Option<Vector3<f64>> {
        let (stamp, p) = self.pose.last_measured()?;
        (now_ns.saturating_sub(stamp) <= self.config.max_age_ns && self.inside(&p)).then_some(p)
    }

    fn inside(&self, p: &Vector3<f64>) -> bool {
        self.fence.is_some_and(|(lo, hi)| {
            p.iter().all(|v| v.is_finite()) && (0..3).all(|k| p[k] >= lo[k] && p[k] <= hi[k])
        })
    }

    fn ardupilot(&self) -> bool {
        self.pose
            .link()
            .vehicle_heartbeat()
            .is_some_and(|h| h.autopilot == AUTOPILOT_ARDUPILOT)
    }

    /// The mode request's parameters and whether a heartbeat says we are in it.
    fn offboard_mode(&self) -> ([f32; 7], bool) {
        let custom = f32::from(MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits());
        let hb = self.pose.link().vehicle_heartbeat();
        if self.ardupilot() {
            let on = hb.is_some_and(|h| h.custom_mode == ARDUPILOT_GUIDED_NOGPS);
            (
                [
                    custom,
                    ARDUPILOT_GUIDED_NOGPS as f32,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                    0.0,
                ],
                on,
            )
        } else {
            let on = hb.is_some_and(|h| (h.custom_mode >> 16) & 0xff == PX4_OFFBOARD);
            ([custom, PX4_OFFBOARD as f32, 0.0, 0.0, 0.0, 0.0, 0.0], on)
        }
    }

    /// Sends (or resends) the pending command when due; `Some(true)` when accepted,
    /// `Some(false)` when refused for good (after [`MAX_TRIES`]).
    fn drive_request(&mut self, now_ns: u64) -> Option<bool> {
        let r = self.request.as_mut()?;
        let link = self.pose.link_mut();
        if let Some(ack) = link.command_ack(r.command).copied()
            && ack.received_ns >= r.sent_ns
            && !ack.in_progress()
        {
            if ack.accepted() {
                self.request = None;
                return Some(true);
            }
            link.clear_command_ack(r.command);
            match r.command {
                MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => self.report.arm_refused += 1,
                MavCmd::MAV_CMD_DO_SET_MODE => self.report.mode_refused += 1,
                _ => {}
            }
            tracing::warn!(vehicle = %self.pose.name(), command = ?r.command, result = ?ack.result, try_ = r.tries, "offboard vehicle: command refused");
            if r.tries >= MAX_TRIES {
                self.request = None;
                return Some(false);
            }
            // Ask again after RETRY_NS.
            r.sent_ns = now_ns.saturating_add(RETRY_NS).saturating_sub(RESEND_NS);
            return None;
        }
        if r.tries > 0 && now_ns.saturating_sub(r.sent_ns) < RESEND_NS {
            return None;
        }
        if r.tries >= MAX_TRIES + 2 {
            tracing::warn!(vehicle = %self.pose.name(), command = ?r.command, "offboard vehicle: no answer");
            self.request = None;
            return Some(false);
        }
        let confirmation = u8::try_from(r.tries).unwrap_or(u8::MAX);
        match link.send_command(r.command, r.params, confirmation) {
            Ok(()) => {
                r.tries += 1;
                r.sent_ns = now_ns;
                match r.command {
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM if r.params[0] == 1.0 => {
                        self.report.arm_requests += 1
                    }
                    MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => self.report.disarm_requests += 1,
                    MavCmd::MAV_CMD_DO_SET_MODE => self.report.mode_requests += 1,
                    MavCmd::MAV_CMD_NAV_LAND => self.report.land_requests += 1,
                    _ => {}
                }
            }
            Err(e) => {
                // Counted by the link's error path; tried again on the next tick.
                r.sent_ns = now_ns;
                tracing::debug!(error = %e, "offboard vehicle: command not sent");
            }
        }
        None
    }

    fn ask(&mut self, command: MavCmd, params: [f32; 7], now_ns: u64) {
        self.pose.link_mut().clear_command_ack(command);
        self.request = Some(Request {
            command,
            params,
            sent_ns: now_ns,
            tries: 0,
        });
        let _ = self.drive_request(now_ns);
    }

    fn land(&mut self, reason: &'static str, now_ns: u64) {
        self.end(FlightState::Landing, reason, now_ns);
        self.ask(MavCmd::MAV_CMD_NAV_LAND, [0.0; 7], now_ns);
    }

    fn send_setpoint(&mut self, cmd: &AttitudeCommand, yaw_enu_rad: f64) -> bool {
        let link = self.pose.link_mut();
        let cfg = *link.config();
        let sent = set_attitude_target(
            cmd,
            yaw_enu_rad,
            YawRateMapping::EulerNed,
            link.time_boot_ms(),
            cfg.target_system,
            cfg.target_component,
        )
        .and_then(|m| link.send_message(&m));
        match sent {
            Ok(()) => {
                self.report.setpoints_sent += 1;
                true
            }
            Err(e) => {
                self.report.setpoint_errors += 1;
                if self.report.setpoint_errors <= 10 {
                    tracing::warn!(vehicle = %self.pose.name(), error = %e, "offboard set-point not sent");
                }
                false
            }
        }
    }

    /// Level, zero thrust, current heading: what streams before OFFBOARD.
    fn send_idle(&mut self) {
        let yaw = self
            .servo
            .as_ref()
            .and_then(|s| s.estimator().last().map(|m| m.yaw_rad))
            .unwrap_or(0.0);
        self.send_setpoint(&AttitudeCommand::default(), yaw);
    }

    fn warn_every(&mut self, now_ns: u64, what: &str) {
        if now_ns.saturating_sub(self.last_warned_ns) >= 5_000_000_000 || self.last_warned_ns == 0 {
            self.last_warned_ns = now_ns.max(1);
            tracing::warn!(vehicle = %self.pose.name(), "{what}");
        }
    }

    /// One tick of the flight at `now_ns`.
    fn tick(&mut self, now_ns: u64) {
        let dt_s = self
            .last_tick_ns
            .map_or(self.period_ns as f64 * 1e-9, |t| {
                now_ns.saturating_sub(t) as f64 * 1e-9
            })
            .clamp(1e-3, 0.1);
        self.last_tick_ns = Some(now_ns);
        let link_alive = self.pose.link().vehicle_alive(DEFAULT_VEHICLE_TIMEOUT_NS);
        let armed = self
            .pose
            .link()
            .vehicle_heartbeat()
            .is_some_and(|h| h.armed());
        let in_air_states = matches!(
            self.state,
            FlightState::Arming
                | FlightState::Streaming
                | FlightState::Switching
                | FlightState::Flying
        );
        if in_air_states && !link_alive && self.state != FlightState::Arming {
            self.end(FlightState::Aborted, "link lost", now_ns);
            return;
        }
        match self.state {
            FlightState::Ground => {
                if !self.takeoff || !self.pose.heard() {
                    return;
                }
                if armed {
                    // Flown by someone else (a pilot, a mission): switching it to OFFBOARD
                    // behind the idle stream's zero thrust would drop it.
                    self.report.arm_withheld += 1;
                    self.warn_every(
                        now_ns,
                        "take-off waits: the vehicle is armed already (Ocellus takes off only from disarmed, on the ground)",
                    );
                    return;
                }
                let Some(start) = self.fresh_position(now_ns) else {
                    self.report.arm_withheld += 1;
                    self.warn_every(
                        now_ns,
                        "take-off waits: no fresh pose of the body inside the geofence (ARM withheld)",
                    );
                    return;
                };
                let hover = self.settings.hover_m.map_or(
                    start + Vector3::new(0.0, 0.0, self.settings.takeoff_height_m),
                    Vector3::from,
                );
                let plan = FlightPlan::new(start, hover, self.settings.takeoff_s).and_then(|p| {
                    if self.settings.waypoints_m.is_empty() {
                        Ok(p)
                    } else {
                        let pts: Vec<Vector3<f64>> = self
                            .settings
                            .waypoints_m
                            .iter()
                            .map(|w| Vector3::from(*w))
                            .collect();
                        p.with_tour(&pts, &self.settings.limits())
                    }
                });
                let outside = std::iter::once(hover)
                    .chain(
                        self.settings
                            .waypoints_m
                            .iter()
                            .map(|w| hover + Vector3::from(*w)),
                    )
                    .any(|p| !self.inside(&p));
                let servo = plan.and_then(|p| VehicleServo::new(&self.config, p));
                match servo {
                    Ok(s) if !outside => {
                        self.servo = Some(s);
                        self.takeoff = false;
                        self.set_state(FlightState::Arming, now_ns);
                        self.ask(
                            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
                            [1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0],
                            now_ns,
                        );
                    }
                    Ok(_) => {
                        self.report.geofence_breaches += 1;
                        self.end(
                            FlightState::Aborted,
                            "the flight plan leaves the geofence",
                            now_ns,
                        );
                    }
                    Err(e) => {
                        tracing::error!(vehicle = %self.pose.name(), error = %e, "offboard vehicle: no flight plan");
                        self.end(FlightState::Aborted, "no flight plan", now_ns);
                    }
                }
            }
            FlightState::Arming | FlightState::Streaming | FlightState::Switching => {
                if self.fresh_position(now_ns).is_none() {
                    // Lost the pose before flying: do not take off; disarm on the ground.
                    self.report.arm_withheld += 1;
                    self.set_state(FlightState::Ground, now_ns);
                    self.takeoff = true;
                    self.servo = None;
                    self.ask(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7], now_ns);
                    return;
                }
                if self.state != FlightState::Arming {
                    self.send_idle();
                }
                let done = self.drive_request(now_ns);
                match (self.state, done) {
                    (FlightState::Arming, Some(true)) => {
                        self.set_state(FlightState::Streaming, now_ns)
                    }
                    (FlightState::Arming, None) if armed => {
                        self.request = None;
                        self.set_state(FlightState::Streaming, now_ns);
                    }
                    (FlightState::Streaming, _)
                        if now_ns.saturating_sub(self.since_ns) >= STREAM_BEFORE_SWITCH_NS =>
                    {
                        self.set_state(FlightState::Switching, now_ns);
                        let (params, _) = self.offboard_mode();
                        self.ask(MavCmd::MAV_CMD_DO_SET_MODE, params, now_ns);
                    }
                    (FlightState::Switching, Some(true)) => {
                        self.flying_from_ns = Some(now_ns);
                        self.set_state(FlightState::Flying, now_ns);
                    }
                    // The ACK lost, but the heartbeat says the mode is ours.
                    (FlightState::Switching, None)
                        if self.offboard_mode().1
                            && self
                                .pose
                                .link()
                                .vehicle_heartbeat()
                                .is_some_and(|h| h.received_ns > self.since_ns) =>
                    {
                        self.request = None;
                        self.flying_from_ns = Some(now_ns);
                        self.set_state(FlightState::Flying, now_ns);
                    }
                    (_, Some(false)) => {
                        self.end(FlightState::Aborted, "the autopilot refused", now_ns);
                        self.ask(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7], now_ns);
                    }
                    _ => {}
                }
            }
            FlightState::Flying => self.fly(now_ns, dt_s, armed),
            FlightState::Landing => {
                let _ = self.drive_request(now_ns);
                if !armed && self.pose.link().vehicle_heartbeat().is_some() {
                    self.set_state(FlightState::Landed, now_ns);
                }
            }
            FlightState::Landed | FlightState::Aborted => {
                let _ = self.drive_request(now_ns);
            }
        }
    }

    fn fly(&mut self, now_ns: u64, dt_s: f64, armed: bool) {
        let (_, in_mode) = self.offboard_mode();
        let hb_after_switch = self
            .pose
            .link()
            .vehicle_heartbeat()
            .is_some_and(|h| h.received_ns > self.since_ns);
        if hb_after_switch && !armed {
            self.end(FlightState::Aborted, "the autopilot disarmed", now_ns);
            return;
        }
        if hb_after_switch && !in_mode {
            self.end(FlightState::Aborted, "mode taken over", now_ns);
            return;
        }
        let Some(servo) = self.servo.as_mut() else {
            self.end(FlightState::Aborted, "no flight plan", now_ns);
            return;
        };
        let action = servo.tick(now_ns, None, dt_s);
        let flight_s = self
            .flying_from_ns
            .map_or(0.0, |t| now_ns.saturating_sub(t) as f64 * 1e-9);
        let estimate = servo.estimator().last().copied();
        let hover = servo.plan().hover_m();
        match action {
            Action::Command {
                command,
                stamp_ns,
                phase,
            } => {
                self.in_safe = false;
                let yaw = estimate.map_or(0.0, |m| m.yaw_rad);
                if self.send_setpoint(&command, yaw) {
                    self.report.commands += 1;
                    let done = ocellus_clock::monotonic_ns();
                    let us = (done.saturating_sub(stamp_ns) / 1000).clamp(1, MAX_LATENCY_US);
                    let _ = self.latency.record(us);
                }
                if let Some(m) = estimate {
                    if phase == Phase::Hover {
                        self.hover_sq.0 += (m.position_m - hover).norm_squared();
                        self.hover_sq.1 += 1;
                    }
                    if !self.inside(&m.position_m) {
                        self.report.geofence_breaches += 1;
                        self.land("geofence", now_ns);
                        return;
                    }
                }
                self.watch_truth(now_ns, hover, phase);
                if self.settings.land_after_s.is_some_and(|t| flight_s >= t) {
                    self.land("plan", now_ns);
                }
            }
            Action::Safe { command, .. } => {
                if !self.in_safe {
                    self.in_safe = true;
                    self.report.safe_entries += 1;
                    tracing::warn!(vehicle = %self.pose.name(), "offboard vehicle: no fresh pose: level hover on the last estimate");
                }
                let yaw = estimate.map_or(0.0, |m| m.yaw_rad);
                if self.send_setpoint(&command, yaw) {
                    self.report.safe_commands += 1;
                }
                self.watch_truth(now_ns, hover, Phase::Settle);
            }
            Action::Release => self.land("vision lost", now_ns),
            Action::Idle => {
                // Offboard but no fresh pose yet: keep the stream alive, level, idle.
                self.send_idle();
            }
        }
    }

    /// Scores the sim world's truth of the vehicle against the hover point (sim scenes
    /// only).
    fn watch_truth(&mut self, now_ns: u64, hover: Vector3<f64>, phase: Phase) {
        let Some(t) = self.truth.as_mut() else {
            return;
        };
        let Some(e) = t.latest else { return };
        let err = (Vector3::from(e.position_m) - hover).norm();
        let gust_active = e.extra[crate::sim::quadrotor::EXTRA_GUST] > 0.0;
        if phase != Phase::Hover {
            return;
        }
        match (&mut t.gust, gust_active) {
            (None, true) => t.gust = Some((None, now_ns)),
            (Some((end, last_out)), active) => {
                if active {
                    *end = None;
                }
                if end.is_none() && !active {
                    *end = Some(now_ns);
                    t.report.gusts += 1;
                }
                if err > GUST_RECOVERED_M {
                    *last_out = now_ns;
                }
                t.report.gust_peak_mm = t.report.gust_peak_mm.max(err * 1e3);
                if let Some(end_ns) = *end {
                    let recovery = last_out.saturating_sub(end_ns) as f64 * 1e-9;
                    if recovery > t.report.gust_recovery_s {
                        t.report.gust_recovery_s = recovery;
                    }
                    // Back for a second: the gust is over for the figures.
                    if now_ns.saturating_sub(*last_out) >= 1_000_000_000 {
                        t.gust = None;
                    }
                }
            }
            (None, false) => {
                t.sum_sq += err * err;
                t.report.hover_samples += 1;
                t.report.hover_max_mm = t.report.hover_max_mm.max(err * 1e3);
            }
        }
    }

    /// Ticks when due. Ticks fall on tracks messages (`on_message`), a quarter period
    /// early counting as on time, so each set-point uses the newest measurement; without
    /// messages (the cameras gone) [`Sink::poll`] ticks once a tick is a quarter period
    /// late, so the watchdog runs on the clock.
    fn due(&mut self, now_ns: u64, on_message: bool) {
        let slack = self.period_ns / 4;
        let due = if on_message {
            now_ns.saturating_add(slack) >= self.next_tick_ns
        } else {
            now_ns >= self.next_tick_ns.saturating_add(slack)
        };
        if !due {
            return;
        }
        self.next_tick_ns = if on_message {
            now_ns + self.period_ns
        } else {
            // Keep the rate on the clock; after a long gap, start afresh.
            (self.next_tick_ns + self.period_ns).max(now_ns)
        };
        // What the autopilot said since the last look (its mode, armed state, acks)
        // before deciding anything.
        self.pose.poll(now_ns);
        self.tick(now_ns);
    }
}

fn vehicle_error(name: &str, e: impl std::fmt::Display) -> OutputError {
    OutputError::Vehicle {
        vehicle: name.to_owned(),
        reason: e.to_string(),
    }
}

impl Sink for OffboardVehicle {
    fn send(&mut self, msg: &TracksMessage, now_ns: u64) -> usize {
        let n = self.pose.send(msg, now_ns);
        if let Some(s) = self.servo.as_mut() {
            s.observe(msg);
        }
        self.due(now_ns, true);
        n
    }

    fn poll(&mut self, now_ns: u64) {
        self.pose.poll(now_ns);
        self.serve_commands(now_ns);
        self.due(now_ns, false);
    }

    fn counters(&self) -> OutputCounters {
        self.pose.counters()
    }

    fn endpoint(&self) -> String {
        self.pose.endpoint()
    }

    fn vehicle(&self) -> Option<VehicleCounters> {
        self.pose.vehicle().map(|mut v| {
            v.flight = Some(self.report());
            v
        })
    }

    fn wants_sim_truth(&self) -> bool {
        self.truth.is_some()
    }

    fn sim_truth(&mut self, world: &SimWorldMessage) {
        let measured = self.pose.last_measured().map(|(_, p)| p);
        let Some(t) = self.truth.as_mut() else {
            return;
        };
        let n = (world.n_entities as usize).min(world.entities.len());
        let entities = &world.entities[..n];
        if t.entity.is_none() {
            // The quadrotor entity nearest to the body's measured position (within 5 cm).
            let Some(p) = measured else { return };
            t.entity = entities
                .iter()
                .filter(|e| e.kind == crate::sim::world::ENTITY_QUADROTOR)
                .map(|e| (e.index, (Vector3::from(e.position_m) - p).norm()))
                .filter(|(_, d)| *d < 0.05)
                .min_by(|a, b| a.1.total_cmp(&b.1))
                .map(|(i, _)| i);
            if let Some(i) = t.entity {
                t.report.entity = i;
                tracing::info!(vehicle = %self.pose.name(), entity = i, "offboard vehicle: sim truth is entity {i}");
            }
        }
        if let Some(i) = t.entity {
            t.latest = entities.iter().find(|e| e.index == i).copied();
        }
    }

    fn finish(&mut self, now_ns: u64) {
        match self.state {
            FlightState::Flying => {
                self.land("run stopped", now_ns);
                tracing::warn!(
                    vehicle = %self.pose.name(),
                    "the run stopped with the vehicle in the air: NAV_LAND sent; the pose \
                     stream stops now, so the autopilot lands on its own estimate"
                );
            }
            FlightState::Arming | FlightState::Streaming | FlightState::Switching => {
                self.end(FlightState::Aborted, "run stopped", now_ns);
                self.ask(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, [0.0; 7], now_ns);
            }
            _ => {}
        }
        let _ = self.pose.link_mut().service();
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
mod tests {
    use std::net::{SocketAddr, UdpSocket};
    use std::time::Duration;

    use mavlink::dialects::common::{
        COMMAND_ACK_DATA, HEARTBEAT_DATA, MavAutopilot, MavMessage, MavResult, MavState, MavType,
    };
    use mavlink::{MavHeader, MavlinkVersion};

    use super::*;
    use crate::outputs::Body;
    use crate::rig::vehicles::{PoseSettings, VehicleMode};
    use crate::wire::{POSE_KABSCH, RigidBodyPose};

    /// The test's autopilot: a socket that answers as PX4 would, by hand.
    struct Autopilot {
        sock: UdpSocket,
        vehicle: Option<SocketAddr>,
        seq: u8,
    }

    impl Autopilot {
        fn send(&mut self, msg: &MavMessage) {
            let mut buf = Vec::new();
            let header = MavHeader {
                system_id: 1,
                component_id: 1,
                sequence: self.seq,
            };
            self.seq = self.seq.wrapping_add(1);
            mavlink::write_versioned_msg(&mut buf, MavlinkVersion::V2, header, msg).unwrap();
            self.sock.send_to(&buf, self.vehicle.unwrap()).unwrap();
        }

        fn heartbeat(&mut self, armed: bool, main: u32) {
            let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
            if armed {
                base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
            }
            self.send(&MavMessage::HEARTBEAT(HEARTBEAT_DATA {
                custom_mode: main << 16,
                mavtype: MavType::MAV_TYPE_QUADROTOR,
                autopilot: MavAutopilot::MAV_AUTOPILOT_PX4,
                base_mode: base,
                system_status: MavState::MAV_STATE_ACTIVE,
                mavlink_version: 3,
            }));
        }

        fn ack(&mut self, command: MavCmd, result: MavResult) {
            self.send(&MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                command,
                result,
                progress: 0,
                result_param2: 0,
                target_system: 255,
                target_component: 190,
            }));
        }

        /// Everything the vehicle sent since the last call.
        fn received(&mut self) -> Vec<MavMessage> {
            let mut out = Vec::new();
            let mut buf = [0u8; 2048];
            while let Ok((n, from)) = self.sock.recv_from(&mut buf) {
                self.vehicle = Some(from);
                let mut r = mavlink::MavlinkReader::new(&buf[..n]);
                while let Ok((_, m)) = r.read_message::<MavMessage>(MavlinkVersion::V2) {
                    out.push(m);
                }
            }
            out
        }
    }

    fn commands(msgs: &[MavMessage]) -> Vec<(MavCmd, f32)> {
        msgs.iter()
            .filter_map(|m| match m {
                MavMessage::COMMAND_LONG(c) => Some((c.command, c.param1)),
                _ => None,
            })
            .collect()
    }

    fn setpoints(msgs: &[MavMessage]) -> Vec<f32> {
        msgs.iter()
            .filter_map(|m| match m {
                MavMessage::SET_ATTITUDE_TARGET(s) => Some(s.thrust),
                _ => None,
            })
            .collect()
    }

    /// A tracks message with the body at `p` (or without it), exposed 5 ms ago.
    fn tracks(p: Option<[f64; 3]>) -> (TracksMessage, u64) {
        let now = ocellus_clock::monotonic_ns();
        let mut m = TracksMessage::default();
        m.stamps.exposure_ns = now - 5_000_000;
        if let Some(position) = p {
            m.n_bodies = 1;
            m.bodies[0] = RigidBodyPose {
                id: 1,
                method: POSE_KABSCH,
                markers: 4,
                reserved: 0,
                position,
                quaternion: [1.0, 0.0, 0.0, 0.0],
                residual: 0.0005,
            };
        }
        (m, now)
    }

    /// Runs `ms` milliseconds of 100 Hz tracks with the body at `p(k)`; returns what the
    /// autopilot got.
    fn fly(
        v: &mut OffboardVehicle,
        ap: &mut Autopilot,
        ms: u64,
        p: impl Fn(u64) -> Option<[f64; 3]>,
    ) -> Vec<MavMessage> {
        let mut got = Vec::new();
        for k in 0..ms / 10 {
            let (m, now) = tracks(p(k));
            v.send(&m, now);
            v.poll(now);
            got.extend(ap.received());
            std::thread::sleep(Duration::from_millis(10));
        }
        got
    }

    #[test]
    fn arms_only_on_a_fresh_pose_flies_and_lands_when_it_leaves_the_geofence() {
        let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
        sock.set_nonblocking(true).unwrap();
        let endpoint = format!("udpout:{}", sock.local_addr().unwrap());
        let mut ap = Autopilot {
            sock,
            vehicle: None,
            seq: 0,
        };
        let settings = VehicleSettings {
            name: None,
            body: "cf1".into(),
            endpoint,
            peer: None,
            system_id: 255,
            component_id: 190,
            target_system: 1,
            target_component: 1,
            companion: false,
            mode: VehicleMode::Offboard,
            pose: PoseSettings::default(),
            offboard: OffboardSettings {
                takeoff_height_m: 0.5,
                ..OffboardSettings::default()
            },
        };
        let rig = RigInfo {
            volume: Some(crate::rig::VolumeSettings {
                min_m: [-1.0, -1.0, 0.0],
                max_m: [1.0, 1.0, 2.0],
            }),
            ..RigInfo::of_bodies(
                "t",
                100.0,
                vec![Body {
                    id: 1,
                    name: "cf1".into(),
                    markers_m: vec![[0.05, 0.0, 0.0], [-0.05, 0.0, 0.0], [0.0, 0.05, 0.0]],
                }],
            )
        };
        let mut v = OffboardVehicle::open(&settings, &rig).unwrap();
        // Our heartbeat tells the autopilot where we are; it answers.
        v.poll(ocellus_clock::monotonic_ns());
        assert!(!ap.received().is_empty());
        ap.heartbeat(false, 3);
        // Heard, but the body is not seen: nothing but heartbeats, the take-off waits.
        let got = fly(&mut v, &mut ap, 300, |_| None);
        assert!(
            commands(&got).is_empty() && setpoints(&got).is_empty(),
            "{got:?}"
        );
        assert!(v.report().arm_withheld > 10, "{:?}", v.report());
        assert_eq!(v.state(), FlightState::Ground);
        // Seen: ARM.
        let ground = |_| Some([0.0, 0.0, 0.02]);
        let got = fly(&mut v, &mut ap, 100, ground);
        assert_eq!(
            commands(&got),
            [(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0)],
            "{got:?}"
        );
        ap.ack(
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            MavResult::MAV_RESULT_ACCEPTED,
        );
        ap.heartbeat(true, 3);
        // Armed: level idle set-points for 0.5 s, then DO_SET_MODE.
        let got = fly(&mut v, &mut ap, 700, ground);
        let sp = setpoints(&got);
        assert!(sp.len() >= 20 && sp.iter().all(|t| *t == 0.0), "{sp:?}");
        let cmds = commands(&got);
        assert_eq!(
            cmds.first(),
            Some(&(MavCmd::MAV_CMD_DO_SET_MODE, 1.0)),
            "{cmds:?}"
        );
        assert_eq!(v.state(), FlightState::Switching);
        // The ACK is lost; the heartbeat says OFFBOARD: flying.
        ap.heartbeat(true, PX4_OFFBOARD);
        let got = fly(&mut v, &mut ap, 300, ground);
        assert_eq!(v.state(), FlightState::Flying);
        let sp = setpoints(&got);
        assert!(sp.iter().any(|t| *t > 0.3), "climbing: {sp:?}");
        // Drifting out of the geofence (x > 1 m): NAV_LAND, and no set-point after it.
        let got = fly(&mut v, &mut ap, 500, |k| {
            Some([0.8 + 0.02 * k as f64, 0.0, 0.3])
        });
        let cmds = commands(&got);
        assert_eq!(cmds, [(MavCmd::MAV_CMD_NAV_LAND, 0.0)], "{cmds:?}");
        let land_at = got
            .iter()
            .position(|m| matches!(m, MavMessage::COMMAND_LONG(_)))
            .unwrap();
        assert!(setpoints(&got[land_at..]).is_empty());
        let r = v.report();
        assert_eq!(
            (r.state, r.reason),
            (FlightState::Landing, Some("geofence"))
        );
        assert_eq!(r.geofence_breaches, 1);
        // The autopilot lands and disarms.
        ap.ack(MavCmd::MAV_CMD_NAV_LAND, MavResult::MAV_RESULT_ACCEPTED);
        ap.heartbeat(false, 4);
        let got = fly(&mut v, &mut ap, 100, ground);
        assert!(commands(&got).is_empty() && setpoints(&got).is_empty());
        assert_eq!(v.state(), FlightState::Landed);
    }
}

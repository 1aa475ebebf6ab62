//! The sim autopilot: a simulated quadrotor's flight controller on the far side of real
//! MAVLink bytes (`[sim.entities.mavlink]`, docs/SIM.md "A vehicle behind MAVLink"), so
//! that Ocellus flies a sim vehicle exactly as it flies PX4 hardware: same messages,
//! same modes, same refusals.
//!
//! It speaks as system `system_id`, component 1, `MAV_TYPE_QUADROTOR` with
//! `MAV_AUTOPILOT_PX4`, and takes commands from one system only (`gcs_system_id`):
//!
//! | in | what it does |
//! |---|---|
//! | COMMAND_LONG ARM_DISARM (400) | arm: on the ground with a fresh external-vision estimate, else DENIED; disarm: on the ground, or anywhere with param2 = 21196 |
//! | COMMAND_LONG DO_SET_MODE (176) | param2 = PX4 main mode: OFFBOARD (6) when armed and set-points arrived in the last 0.5 s (else TEMPORARILY_REJECTED, as PX4), AUTO (4) with sub-mode LAND (6) lands, POSCTL (3) on the ground |
//! | COMMAND_LONG NAV_LAND (21) | lands |
//! | any other COMMAND_LONG | UNSUPPORTED |
//! | SET_ATTITUDE_TARGET | flown in OFFBOARD (roll, pitch from the quaternion, yaw rate, thrust); always counted as the set-point stream PX4 requires before OFFBOARD |
//! | ODOMETRY, VISION_POSITION_ESTIMATE | fused into its position estimate (delayed to the pose's `time_usec`) |
//!
//! Every COMMAND_LONG gets a COMMAND_ACK. Out: HEARTBEAT at 1 Hz (armed flag, PX4
//! custom mode `main << 16 | sub << 24`, `MAV_STATE` standby/active/critical), ATTITUDE
//! (the true attitude, NED/FRD: the attitude estimate of a real autopilot is good) and
//! LOCAL_POSITION_NED (its *estimate*, which depends on the vision it was sent). In
//! OFFBOARD, set-points older than the vehicle's `link_timeout_s` (PX4 `COM_OF_LOSS_T`)
//! are the offboard-loss failsafe: level descent, disarmed at touchdown.
//!
//! **Estimator.** Position and velocity error per axis: between vision updates it
//! dead-reckons on the true velocity plus a random-walk error (an integrated IMU's
//! drift, `velocity_drift_m_s_per_sqrt_s`); each vision position is compared with the
//! estimate *at the pose's own stamp* (a 0.5 s history, as EKF2's delayed fusion horizon)
//! and corrects position and velocity with fixed gains. Its error against the truth,
//! sampled at every LOCAL_POSITION_NED while vision is fresh, is in [`AutopilotStats`].

use mavlink::dialects::common::{
    ATTITUDE_DATA, COMMAND_ACK_DATA, COMMAND_LONG_DATA, LOCAL_POSITION_NED_DATA, MavCmd,
    MavMessage, MavModeFlag, MavResult, MavState,
};
use nalgebra::Vector3;
use ocellus_clock::MonotonicClock;
use ocellus_control::frames::{attitude_enu_flu_to_ned_frd, enu_to_ned};
use ocellus_control::mavlink_link::{
    AutopilotState, MavlinkConfig, MavlinkError, MavlinkLink, OurType, Received,
    attitude_command_from_target,
};
use ocellus_control::noise::GaussianNoise;

use crate::rig::sim::SimAutopilotSettings;
use crate::sim::SimError;
use crate::sim::quadrotor::{QuadrotorEntity, Refusal};

/// PX4 main modes (`custom_mode >> 16 & 0xff`).
pub const PX4_MAIN_POSCTL: u8 = 3;
/// PX4 main mode AUTO; with [`PX4_SUB_LAND`] it lands.
pub const PX4_MAIN_AUTO: u8 = 4;
/// PX4 main mode OFFBOARD.
pub const PX4_MAIN_OFFBOARD: u8 = 6;
/// PX4 AUTO sub-mode LAND (`custom_mode >> 24`).
pub const PX4_SUB_LAND: u8 = 6;
/// PX4's "force" value of ARM_DISARM param2: disarm in flight.
pub const FORCE_DISARM_MAGIC: f32 = 21196.0;
/// Set-points must have arrived this recently for OFFBOARD to be accepted, ns (PX4
/// wants a stream before the switch).
pub const OFFBOARD_STREAM_NS: u64 = 500_000_000;
/// History of the estimate kept for delayed vision fusion, samples (at the world's rate,
/// 1 kHz: 0.5 s).
const HISTORY: usize = 512;
/// Vision older than the history, or stamped in the future by more than this, is
/// rejected, ns.
const MAX_FUTURE_NS: u64 = 5_000_000;
/// α-β gains per vision update: α = 0.3 on the position, β = α²/(2 − α) on the bias
/// (the critically damped pair).
const ALPHA: f64 = 0.3;
const BETA: f64 = ALPHA * ALPHA / (2.0 - ALPHA);

/// Counters and figures of one sim autopilot.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize)]
pub struct AutopilotStats {
    /// COMMAND_LONGs answered ACCEPTED.
    pub commands_accepted: u64,
    /// COMMAND_LONGs answered otherwise (denied, rejected, unsupported).
    pub commands_refused: u64,
    /// SET_ATTITUDE_TARGETs received from the ground station.
    pub setpoints: u64,
    /// Of those, flown (armed, OFFBOARD).
    pub setpoints_flown: u64,
    /// Set-points refused (non-finite, rates-only, thrust outside [0, 1]).
    pub setpoints_refused: u64,
    /// Vision poses fused.
    pub vision_fused: u64,
    /// Vision poses refused (non-finite, stamped outside the history).
    pub vision_refused: u64,
    /// Vision `reset_counter` changes seen.
    pub vision_resets: u64,
    /// Messages from systems other than the ground station, ignored.
    pub foreign_messages: u64,
    /// Offboard-loss failsafes (set-points stopped in OFFBOARD).
    pub offboard_losses: u64,
    /// RMS of the estimate's error against the truth while vision was fresh, mm.
    pub estimate_rms_mm: f64,
    /// Largest such error, mm.
    pub estimate_max_mm: f64,
    /// Samples of that error.
    pub estimate_samples: u64,
}

/// The estimator (module docs): an α-β observer of position and of the IMU's velocity
/// bias, fused at each vision pose's own stamp.
#[derive(Debug, Clone)]
struct Estimator {
    position: Vector3<f64>,
    /// Estimated velocity bias of the dead reckoning.
    bias: Vector3<f64>,
    /// The simulated IMU's true velocity error (a random walk the estimator cannot see).
    drift: Vector3<f64>,
    /// (t_ns, position) ring, oldest overwritten.
    history: Vec<(u64, Vector3<f64>)>,
    head: usize,
    last_vision_ns: Option<u64>,
    reset_counter: Option<u8>,
    drift_sigma: f64,
    rng: GaussianNoise,
    sq_mm2: f64,
}

impl Estimator {
    fn new(start: Vector3<f64>, drift_sigma: f64, seed: u64) -> Self {
        Estimator {
            position: start,
            bias: Vector3::zeros(),
            drift: Vector3::zeros(),
            history: vec![(0, start); HISTORY],
            head: 0,
            last_vision_ns: None,
            reset_counter: None,
            drift_sigma,
            rng: GaussianNoise::new(seed),
            sq_mm2: 0.0,
        }
    }

    /// The velocity it reckons with: the truth plus the IMU's drift, less its bias
    /// estimate.
    fn velocity(&self, true_velocity: &Vector3<f64>) -> Vector3<f64> {
        true_velocity + self.drift - self.bias
    }

    /// Dead-reckons to `t_ns`.
    fn predict(&mut self, t_ns: u64, dt_s: f64, true_velocity: &Vector3<f64>) {
        if dt_s > 0.0 {
            self.drift += self.rng.vector3(self.drift_sigma * dt_s.sqrt());
            self.position += self.velocity(true_velocity) * dt_s;
        }
        self.head = (self.head + 1) % HISTORY;
        self.history[self.head] = (t_ns, self.position);
    }

    /// The estimate at `t_ns` from the history, if it reaches back that far.
    fn at(&self, t_ns: u64) -> Option<Vector3<f64>> {
        let newest = self.history[self.head];
        if t_ns >= newest.0 {
            return (t_ns - newest.0 <= MAX_FUTURE_NS).then_some(newest.1);
        }
        for k in 1..HISTORY {
            let (t, p) = self.history[(self.head + HISTORY - k) % HISTORY];
            if t == 0 {
                return None;
            }
            if t <= t_ns {
                return Some(p);
            }
        }
        None
    }

    /// Fuses a vision position (world ENU, m) stamped `t_ns`: (fused, was a reset).
    fn fuse(&mut self, now_ns: u64, t_ns: u64, z: &Vector3<f64>, reset: u8) -> (bool, bool) {
        let was_reset = self.reset_counter.is_some_and(|r| r != reset);
        if !z.iter().all(|v| v.is_finite()) {
            return (false, false);
        }
        let Some(then) = self.at(t_ns) else {
            return (false, false);
        };
        self.reset_counter = Some(reset);
        let r = z - then;
        match self.last_vision_ns {
            Some(last) if !was_reset => {
                let dt = (now_ns.saturating_sub(last) as f64 * 1e-9).clamp(0.005, 0.5);
                self.position += ALPHA * r;
                self.bias -= (BETA / dt) * r;
            }
            // The first pose, or a world jump: taken whole, as EKF2 does on a reset.
            _ => self.position += r,
        }
        self.last_vision_ns = Some(now_ns);
        (true, was_reset)
    }

    fn fresh(&self, now_ns: u64, timeout_ns: u64) -> bool {
        self.last_vision_ns
            .is_some_and(|t| now_ns.saturating_sub(t) <= timeout_ns)
    }
}

/// One sim vehicle's autopilot (module docs).
pub struct SimAutopilot {
    entity: usize,
    name: String,
    link: MavlinkLink<MonotonicClock>,
    system_id: u8,
    gcs: u8,
    last_setpoint_ns: Option<u64>,
    estimator: Estimator,
    vision_timeout_ns: u64,
    attitude_period_ns: u64,
    position_period_ns: u64,
    next_attitude_ns: u64,
    next_position_ns: u64,
    next_heartbeat_ns: u64,
    last_t_ns: u64,
    was_offboard: bool,
    stats: AutopilotStats,
}

impl std::fmt::Debug for SimAutopilot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimAutopilot")
            .field("entity", &self.entity)
            .field("endpoint", &self.link.endpoint())
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

fn refusal_result(r: Refusal) -> MavResult {
    match r {
        Refusal::AlreadyThere => MavResult::MAV_RESULT_ACCEPTED,
        Refusal::NotOnGround | Refusal::InFlight | Refusal::Disarmed => {
            MavResult::MAV_RESULT_DENIED
        }
    }
}

impl SimAutopilot {
    /// Opens the autopilot of entity `entity` (a quadrotor starting at `start_m`).
    pub fn open(
        entity: usize,
        s: &SimAutopilotSettings,
        start_m: [f64; 3],
        now_ns: u64,
    ) -> Result<Self, SimError> {
        let field = |reason: String| SimError::Settings {
            field: format!("sim.entities[{entity}].mavlink.endpoint"),
            reason,
        };
        let endpoint = s.parsed_endpoint().map_err(field)?;
        let cfg = MavlinkConfig {
            system_id: s.system_id,
            component_id: 1,
            target_system: s.gcs_system_id,
            target_component: 0,
            our_type: OurType::Autopilot,
            peer: s.peer,
            ..MavlinkConfig::default()
        };
        let link =
            MavlinkLink::open(&endpoint, cfg, MonotonicClock).map_err(|e| field(e.to_string()))?;
        Ok(SimAutopilot {
            entity,
            name: format!("sim.entities[{entity}] ({})", s.endpoint),
            link,
            system_id: s.system_id,
            gcs: s.gcs_system_id,
            last_setpoint_ns: None,
            estimator: Estimator::new(
                Vector3::from(start_m),
                s.velocity_drift_m_s_per_sqrt_s,
                s.seed,
            ),
            vision_timeout_ns: (s.vision_timeout_s * 1e9) as u64,
            attitude_period_ns: (1e9 / s.attitude_rate_hz) as u64,
            position_period_ns: (1e9 / s.position_rate_hz) as u64,
            next_attitude_ns: now_ns,
            next_position_ns: now_ns,
            next_heartbeat_ns: now_ns,
            last_t_ns: now_ns,
            was_offboard: false,
            stats: AutopilotStats::default(),
        })
    }

    /// The sim world entity it flies.
    pub fn entity(&self) -> usize {
        self.entity
    }

    /// Its local UDP address (for `udpin:…:0`).
    pub fn local_addr(&self) -> Option<std::net::SocketAddr> {
        self.link.local_addr()
    }

    /// Counters and the estimate's error.
    pub fn stats(&self) -> AutopilotStats {
        let mut s = self.stats;
        if s.estimate_samples > 0 {
            s.estimate_rms_mm = (self.estimator.sq_mm2 / s.estimate_samples as f64).sqrt();
        }
        s
    }

    fn state(&self, q: &QuadrotorEntity) -> AutopilotState {
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if q.armed() {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let (main, sub) = if q.offboard() {
            (PX4_MAIN_OFFBOARD, 0)
        } else if q.landing() || q.failsafe() {
            (PX4_MAIN_AUTO, PX4_SUB_LAND)
        } else {
            (PX4_MAIN_POSCTL, 0)
        };
        AutopilotState {
            base_mode: base,
            custom_mode: (u32::from(main) << 16) | (u32::from(sub) << 24),
            system_status: if q.failsafe() {
                MavState::MAV_STATE_CRITICAL
            } else if q.armed() {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
        }
    }

    /// Handles everything received, then sends what is due. Call once per world tick,
    /// after the world advanced to `now_ns`. Never blocks; does not allocate.
    pub fn service(&mut self, q: &mut QuadrotorEntity, now_ns: u64) -> Result<(), MavlinkError> {
        let truth = q.state();
        let dt = now_ns.saturating_sub(self.last_t_ns) as f64 * 1e-9;
        self.last_t_ns = now_ns;
        self.estimator.predict(now_ns, dt, &truth.velocity_m_s);
        while let Some(r) = self.link.poll()? {
            if let Received::Other {
                system_id,
                component_id,
                message,
            } = r
            {
                if system_id != self.gcs {
                    self.stats.foreign_messages += 1;
                    continue;
                }
                self.handle(q, now_ns, system_id, component_id, message)?;
            }
        }
        // Offboard loss is the entity's watchdog; count its entries.
        if self.was_offboard && !q.offboard() && q.failsafe() {
            self.stats.offboard_losses += 1;
            tracing::warn!(autopilot = %self.name, "sim autopilot: offboard set-points lost: failsafe");
        }
        self.was_offboard = q.offboard();
        if now_ns >= self.next_heartbeat_ns {
            self.link.set_autopilot_state(self.state(q));
            match self.link.send_heartbeat() {
                Ok(()) | Err(MavlinkError::NoPeer { .. }) => {}
                Err(e) => return Err(e),
            }
            self.next_heartbeat_ns = now_ns + 1_000_000_000;
        }
        let time_boot_ms = self.link.time_boot_ms();
        if now_ns >= self.next_attitude_ns {
            self.next_attitude_ns = now_ns + self.attitude_period_ns;
            let q_ned = attitude_enu_flu_to_ned_frd(&truth.q_world_body);
            let (roll, pitch, yaw) = q_ned.euler_angles();
            let w = truth.rate_body_rad_s;
            let a = ATTITUDE_DATA {
                time_boot_ms,
                roll: roll as f32,
                pitch: pitch as f32,
                yaw: yaw as f32,
                // FLU body rates → FRD.
                rollspeed: w.x as f32,
                pitchspeed: -w.y as f32,
                yawspeed: -w.z as f32,
            };
            self.send(&a)?;
        }
        if now_ns >= self.next_position_ns {
            self.next_position_ns = now_ns + self.position_period_ns;
            let p = enu_to_ned(&self.estimator.position);
            let v = enu_to_ned(&self.estimator.velocity(&truth.velocity_m_s));
            self.send(&LOCAL_POSITION_NED_DATA {
                time_boot_ms,
                x: p.x as f32,
                y: p.y as f32,
                z: p.z as f32,
                vx: v.x as f32,
                vy: v.y as f32,
                vz: v.z as f32,
            })?;
            if self.estimator.fresh(now_ns, self.vision_timeout_ns) {
                let e_mm = (self.estimator.position - truth.position_m).norm() * 1e3;
                self.estimator.sq_mm2 += e_mm * e_mm;
                self.stats.estimate_samples += 1;
                self.stats.estimate_max_mm = self.stats.estimate_max_mm.max(e_mm);
            }
        }
        Ok(())
    }

    /// Sends, treating "no peer yet" (udpin before the ground station spoke) as nothing
    /// to do.
    fn send<D: mavlink::MessageData>(&mut self, d: &D) -> Result<(), MavlinkError> {
        match self.link.send_message(d) {
            Ok(()) | Err(MavlinkError::NoPeer { .. }) => Ok(()),
            Err(e) => Err(e),
        }
    }

    fn handle(
        &mut self,
        q: &mut QuadrotorEntity,
        now_ns: u64,
        from_system: u8,
        from_component: u8,
        message: MavMessage,
    ) -> Result<(), MavlinkError> {
        let for_us = |t: u8| t == 0 || t == self.system_id;
        match message {
            MavMessage::COMMAND_LONG(c) if for_us(c.target_system) => {
                let result = self.command(q, now_ns, &c);
                if result == MavResult::MAV_RESULT_ACCEPTED {
                    self.stats.commands_accepted += 1;
                } else {
                    self.stats.commands_refused += 1;
                }
                tracing::info!(autopilot = %self.name, command = ?c.command, ?result, "sim autopilot: command");
                self.send(&COMMAND_ACK_DATA {
                    command: c.command,
                    result,
                    progress: 0,
                    result_param2: 0,
                    target_system: from_system,
                    target_component: from_component,
                })?;
            }
            MavMessage::SET_ATTITUDE_TARGET(m) if for_us(m.target_system) => {
                self.stats.setpoints += 1;
                match attitude_command_from_target(&m) {
                    Ok((cmd, _heading)) => {
                        self.last_setpoint_ns = Some(now_ns);
                        if q.offboard_command(now_ns, cmd) {
                            self.stats.setpoints_flown += 1;
                        }
                    }
                    Err(e) => {
                        self.stats.setpoints_refused += 1;
                        if self.stats.setpoints_refused <= 5 {
                            tracing::warn!(autopilot = %self.name, error = %e, "sim autopilot: set-point refused");
                        }
                    }
                }
            }
            MavMessage::ODOMETRY(o) => {
                // Our world is ENU; ODOMETRY's local frame is NED (or FRD, PX4 treats an
                // FRD vision frame like NED with an unknown heading offset).
                let ned = Vector3::new(f64::from(o.x), f64::from(o.y), f64::from(o.z));
                self.vision(now_ns, o.time_usec, &enu_to_ned(&ned), o.reset_counter);
            }
            MavMessage::VISION_POSITION_ESTIMATE(v) => {
                let ned = Vector3::new(f64::from(v.x), f64::from(v.y), f64::from(v.z));
                self.vision(now_ns, v.usec, &enu_to_ned(&ned), v.reset_counter);
            }
            _ => {}
        }
        Ok(())
    }

    fn vision(&mut self, now_ns: u64, time_usec: u64, enu: &Vector3<f64>, reset: u8) {
        // time_usec is the pose's stamp on our shared CLOCK_MONOTONIC (Ocellus sends
        // mid-exposure; a real autopilot maps it through TIMESYNC).
        let t_ns = time_usec.saturating_mul(1000);
        let (fused, was_reset) = self.estimator.fuse(now_ns, t_ns, enu, reset);
        if fused {
            self.stats.vision_fused += 1;
        } else {
            self.stats.vision_refused += 1;
        }
        if was_reset {
            self.stats.vision_resets += 1;
        }
    }

    fn command(
        &mut self,
        q: &mut QuadrotorEntity,
        now_ns: u64,
        c: &COMMAND_LONG_DATA,
    ) -> MavResult {
        match c.command {
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                if c.param1 == 1.0 {
                    if !self.estimator.fresh(now_ns, self.vision_timeout_ns) {
                        tracing::warn!(autopilot = %self.name, "sim autopilot: arming denied: no fresh position estimate (external vision)");
                        return MavResult::MAV_RESULT_DENIED;
                    }
                    match q.arm(now_ns) {
                        Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
                        Err(r) => refusal_result(r),
                    }
                } else if c.param1 == 0.0 {
                    match q.request_disarm(c.param2 == FORCE_DISARM_MAGIC) {
                        Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
                        Err(r) => refusal_result(r),
                    }
                } else {
                    MavResult::MAV_RESULT_DENIED
                }
            }
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let custom = (c.param1 as u32)
                    & MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.bits() as u32
                    != 0;
                if !custom || !c.param2.is_finite() || !c.param3.is_finite() {
                    return MavResult::MAV_RESULT_DENIED;
                }
                let (main, sub) = (c.param2 as u8, c.param3 as u8);
                match main {
                    PX4_MAIN_OFFBOARD => {
                        let streaming = self
                            .last_setpoint_ns
                            .is_some_and(|t| now_ns.saturating_sub(t) <= OFFBOARD_STREAM_NS);
                        if !streaming {
                            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
                        }
                        match q.set_offboard(true, now_ns) {
                            Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
                            Err(r) => refusal_result(r),
                        }
                    }
                    PX4_MAIN_AUTO if sub == PX4_SUB_LAND => match q.land() {
                        Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
                        Err(r) => refusal_result(r),
                    },
                    PX4_MAIN_POSCTL if q.on_ground() => {
                        let _ = q.set_offboard(false, now_ns);
                        MavResult::MAV_RESULT_ACCEPTED
                    }
                    // Position control in the air needs a pilot's sticks; other modes
                    // are not simulated.
                    _ => MavResult::MAV_RESULT_UNSUPPORTED,
                }
            }
            MavCmd::MAV_CMD_NAV_LAND => match q.land() {
                Ok(()) => MavResult::MAV_RESULT_ACCEPTED,
                Err(r) => refusal_result(r),
            },
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }
}

//! The quadrotor entity of the sim world (`kind = "quadrotor"`): a [`SimQuadrotor`]
//! (6-DoF plant + its onboard 500 Hz attitude controller, the vehicle's autopilot) that
//! follows the latest [`AttitudeCommand`] received over the command service, as a real
//! vehicle follows MAVLink SET_ATTITUDE_TARGET from a ground computer.
//!
//! **Frames.** World ENU-like, z up, metres; body FLU. The vehicle's reference point is
//! its centre of mass; markers are given in the body frame and published at
//! `p + R(q)·m`. The ground is the plane `z = 0` *of the centre of mass* (the plant's
//! ground contact), so a vehicle standing on the floor has `z = 0`.
//!
//! **Autopilot state machine** (what PX4 does in offboard mode, reduced to the cases the
//! experiments exercise):
//!
//! | state | entered when | rotors |
//! |---|---|---|
//! | disarmed | start on the ground; land detector; failsafe touchdown | off (commanded 0) |
//! | armed | the first command (the sim's stand-in for an arm command) | onboard attitude loop on the latest command |
//! | failsafe | armed and no command for more than `link_timeout_s` (PX4's offboard-loss failsafe, COM_OF_LOSS_T) | level attitude, onboard vertical-speed loop descending at `failsafe_descent_m_s` |
//!
//! A vehicle that starts in the air (`start_m[2] > 0`) starts armed, rotors at hover
//! speed, holding level hover thrust until commands arrive; the link timeout runs from
//! the start. The failsafe latches until touchdown; commands received meanwhile are
//! counted and ignored. The **land detector** disarms an armed vehicle that has flown
//! and then rested on the ground for [`LAND_DETECT_S`] with a commanded thrust at most
//! the hover thrust (PX4's land detector + COM_DISARM_LAND). A disarmed vehicle that has
//! flown stays disarmed: the sim has no re-arm command.
//!
//! **Gusts** (`gusts = [{ at_s, duration_s, force_n }]`): a force on the centre of mass,
//! world frame, applied through [`Disturbance::force_n`] during
//! `[at_s, at_s + duration_s)` of *flight time* — seconds since the vehicle armed — so a
//! schedule means the same thing whatever the start-up time of the cameras was.
//!
//! **Truth** ([`EntityTruth`]): `position_m` centre of mass, `quaternion_wxyz`
//! `q_world_body`, `velocity_m_s`, and in `extra` (indices [`EXTRA_ROTOR_SPEED`]…):
//!
//! | index | value |
//! |---|---|
//! | 0–3 | rotor speeds, rad/s (PX4 rotor numbering, `ocellus_control::quadrotor`) |
//! | 4 | armed (1/0) |
//! | 5 | on the ground (1/0): resting on `z = 0` |
//! | 6 | link failsafe active (1/0) |
//! | 7 | link failsafe entries so far |
//! | 8 | active gust: its index in `gusts` + 1, or 0 |
//! | 9 | touchdowns so far (ground contacts after having been ≥ 2 cm up) |
//! | 10 | speed at the last touchdown, m/s (just before contact), or 0 |
//! | 11 | flight time: seconds since the vehicle armed, or 0 before |

use nalgebra::{UnitQuaternion, Vector3};
use ocellus_control::attitude::{AttitudeCommand, AttitudeConfig};
use ocellus_control::plant::Plant;
use ocellus_control::quadrotor::{Disturbance, GRAVITY_M_S2, MotorCommand, QuadrotorState};
use ocellus_control::vehicle::SimQuadrotor;

use crate::rig::MarkerColour;
use crate::rig::sim::{GustSettings, QuadrotorSettings};
use crate::sim::SimError;
use crate::sim::link::{COMMAND_ATTITUDE, decode_command};
use crate::sim::world::{ENTITY_QUADROTOR, SimEntity};
use crate::wire::sim::{
    EntityTruth, SIM_COLOUR_RED, SIM_COLOUR_WHITE, SimCommandMessage, SimMarker,
};

/// `extra[0..4]`: rotor speeds, rad/s.
pub const EXTRA_ROTOR_SPEED: usize = 0;
/// `extra[4]`: armed (1/0).
pub const EXTRA_ARMED: usize = 4;
/// `extra[5]`: resting on the ground (1/0).
pub const EXTRA_ON_GROUND: usize = 5;
/// `extra[6]`: link failsafe active (1/0).
pub const EXTRA_FAILSAFE: usize = 6;
/// `extra[7]`: link failsafe entries.
pub const EXTRA_FAILSAFE_ENTRIES: usize = 7;
/// `extra[8]`: active gust index + 1, or 0.
pub const EXTRA_GUST: usize = 8;
/// `extra[9]`: touchdowns.
pub const EXTRA_TOUCHDOWNS: usize = 9;
/// `extra[10]`: speed at the last touchdown, m/s.
pub const EXTRA_TOUCHDOWN_SPEED: usize = 10;
/// `extra[11]`: flight time (since arming), s.
pub const EXTRA_FLIGHT_TIME: usize = 11;

/// Seconds at rest on the ground (after having flown, thrust ≤ hover) before the land
/// detector disarms: 1 s, between PX4's land-detector trigger time and COM_DISARM_LAND.
pub const LAND_DETECT_S: f64 = 1.0;

/// Height above which the vehicle counts as having left the ground, m (hysteresis of
/// the touchdown counter and the land detector).
pub const AIRBORNE_HEIGHT_M: f64 = 0.02;

/// Gain of the failsafe's onboard vertical-speed loop, 1/s: thrust
/// `h (1 + k (v_sp − v_z) / g)`. 3 /s settles the descent rate in about a second.
pub const FAILSAFE_VZ_GAIN: f64 = 3.0;

/// The autopilot's mode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    Disarmed,
    Armed,
    Failsafe,
    /// A commanded landing (MAVLink NAV_LAND or AUTO.LAND): the failsafe's level descent,
    /// not counted as a failsafe.
    Land,
}

/// Seconds an armed vehicle that has not taken off stays armed (PX4's
/// `COM_DISARM_PRFLT`, 10 s): a vehicle armed over MAVLink and left on the ground
/// disarms itself.
pub const PREFLIGHT_DISARM_S: f64 = 10.0;

/// Why an arming, disarming or mode request over MAVLink was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// Arming is only possible on the ground, disarmed.
    NotOnGround,
    /// Already in that state.
    AlreadyThere,
    /// Disarming in flight needs the force flag (param2 = 21196).
    InFlight,
    /// The vehicle is disarmed.
    Disarmed,
}

/// A quadrotor in the sim world (see the module docs).
#[derive(Debug, Clone)]
pub struct QuadrotorEntity {
    vehicle: SimQuadrotor,
    hover_thrust: f64,
    markers: Vec<Vector3<f64>>,
    marker_radius_m: f64,
    colour: u32,
    gusts: Vec<GustSettings>,
    link_timeout_ns: u64,
    failsafe_descent_m_s: f64,
    mode: Mode,
    /// Latest command and when it arrived.
    command: AttitudeCommand,
    last_command_ns: u64,
    armed_ns: Option<u64>,
    /// Has been up since the last touchdown.
    airborne: bool,
    /// Has flown at all (a landed vehicle stays disarmed).
    has_flown: bool,
    ground_since_ns: Option<u64>,
    t_ns: u64,
    failsafe_entries: u64,
    touchdowns: u64,
    touchdown_speed_m_s: f64,
    active_gust: usize,
    commands: u64,
    ignored_commands: u64,
    /// Flown over MAVLink ([`crate::sim::autopilot`]): armed and put in offboard by
    /// commands, not by the first attitude command; the iceoryx2 command path is refused.
    external: bool,
    /// In offboard mode (external only): set-points are flown and their loss is the
    /// failsafe.
    offboard: bool,
}

impl QuadrotorEntity {
    /// A vehicle from its settings, its world starting at `start_ns`.
    pub fn new(s: &QuadrotorSettings, start_ns: u64) -> Result<Self, SimError> {
        s.validate()
            .map_err(|(field, reason)| SimError::Settings { field, reason })?;
        let params = s.params.params();
        let mut initial = QuadrotorState::at_rest(Vector3::from(s.start_m));
        initial.q_world_body = UnitQuaternion::from_euler_angles(0.0, 0.0, s.yaw_rad);
        let in_air = s.start_m[2] > 0.0;
        if in_air {
            initial.rotor_speed_rad_s = [params.hover_rotor_speed_rad_s(); 4];
        }
        let vehicle =
            SimQuadrotor::new(params, AttitudeConfig::default(), initial).map_err(|e| {
                SimError::Settings {
                    field: "params".into(),
                    reason: e.to_string(),
                }
            })?;
        let hover_thrust = params.hover_thrust_fraction();
        Ok(QuadrotorEntity {
            vehicle,
            hover_thrust,
            markers: s.markers_m.iter().map(|m| Vector3::from(*m)).collect(),
            marker_radius_m: s.marker_radius_m,
            colour: match s.colour {
                MarkerColour::White => SIM_COLOUR_WHITE,
                MarkerColour::Red => SIM_COLOUR_RED,
            },
            gusts: s.gusts.clone(),
            link_timeout_ns: (s.link_timeout_s * 1e9) as u64,
            failsafe_descent_m_s: s.failsafe_descent_m_s,
            mode: if in_air { Mode::Armed } else { Mode::Disarmed },
            command: AttitudeCommand {
                thrust: if in_air { hover_thrust } else { 0.0 },
                ..AttitudeCommand::default()
            },
            last_command_ns: start_ns,
            armed_ns: in_air.then_some(start_ns),
            airborne: in_air,
            has_flown: in_air,
            ground_since_ns: None,
            t_ns: start_ns,
            failsafe_entries: 0,
            touchdowns: 0,
            touchdown_speed_m_s: 0.0,
            active_gust: 0,
            commands: 0,
            ignored_commands: 0,
            external: false,
            offboard: false,
        })
    }

    /// This vehicle is flown over MAVLink: from now on it arms, disarms, lands and
    /// enters offboard only by [`arm`](Self::arm), [`disarm`](Self::request_disarm),
    /// [`land`](Self::land) and [`set_offboard`](Self::set_offboard); the iceoryx2
    /// attitude commands are refused.
    pub fn fly_over_mavlink(&mut self) {
        self.external = true;
    }

    /// Arms a disarmed vehicle resting on the ground (MAVLink ARM_DISARM, param1 = 1).
    pub fn arm(&mut self, now_ns: u64) -> Result<(), Refusal> {
        match self.mode {
            Mode::Disarmed if self.on_ground() => {
                self.mode = Mode::Armed;
                self.armed_ns = Some(now_ns);
                self.has_flown = false;
                self.command = AttitudeCommand::default();
                self.last_command_ns = now_ns;
                tracing::info!("sim quadrotor: armed over MAVLink");
                Ok(())
            }
            Mode::Disarmed => Err(Refusal::NotOnGround),
            _ => Err(Refusal::AlreadyThere),
        }
    }

    /// Disarms (MAVLink ARM_DISARM, param1 = 0): on the ground, or anywhere with
    /// `force` (PX4's 21196: the rotors stop, the vehicle falls).
    pub fn request_disarm(&mut self, force: bool) -> Result<(), Refusal> {
        if self.mode == Mode::Disarmed {
            return Err(Refusal::AlreadyThere);
        }
        if !force && !self.on_ground() {
            return Err(Refusal::InFlight);
        }
        self.disarm();
        Ok(())
    }

    /// Lands where it is (MAVLink NAV_LAND, or AUTO.LAND by DO_SET_MODE): level descent
    /// at the failsafe's rate, disarmed at touchdown.
    pub fn land(&mut self) -> Result<(), Refusal> {
        match self.mode {
            Mode::Disarmed => Err(Refusal::Disarmed),
            Mode::Land => Err(Refusal::AlreadyThere),
            _ if self.on_ground() && !self.has_flown => {
                self.disarm();
                Ok(())
            }
            _ => {
                self.mode = Mode::Land;
                self.offboard = false;
                Ok(())
            }
        }
    }

    /// Enters or leaves offboard mode. Entering needs the vehicle armed (the caller
    /// checks the set-point stream, as PX4 does); leaving it in flight lands.
    pub fn set_offboard(&mut self, on: bool, now_ns: u64) -> Result<(), Refusal> {
        if on {
            if self.mode != Mode::Armed {
                return Err(Refusal::Disarmed);
            }
            self.offboard = true;
            self.last_command_ns = self.last_command_ns.max(now_ns);
        } else if self.offboard {
            self.offboard = false;
            if !self.on_ground() || self.has_flown {
                self.mode = Mode::Land;
            }
        }
        Ok(())
    }

    /// An offboard set-point (MAVLink SET_ATTITUDE_TARGET): flown when armed in
    /// offboard; otherwise counted as ignored. Returns whether it is flown.
    pub fn offboard_command(&mut self, now_ns: u64, c: AttitudeCommand) -> bool {
        if self.mode == Mode::Armed && self.offboard {
            self.command = c;
            self.last_command_ns = now_ns;
            self.commands += 1;
            true
        } else {
            self.ignored_commands += 1;
            false
        }
    }

    /// Whether it is in offboard mode (MAVLink only).
    pub fn offboard(&self) -> bool {
        self.offboard
    }

    /// Whether a commanded landing is under way.
    pub fn landing(&self) -> bool {
        self.mode == Mode::Land
    }

    /// The true state.
    pub fn state(&self) -> QuadrotorState {
        self.vehicle.state()
    }

    /// Whether the autopilot is armed (attitude loop or failsafe running).
    pub fn armed(&self) -> bool {
        self.mode != Mode::Disarmed
    }

    /// Whether the link failsafe is active.
    pub fn failsafe(&self) -> bool {
        self.mode == Mode::Failsafe
    }

    /// Link failsafe entries so far.
    pub fn failsafe_entries(&self) -> u64 {
        self.failsafe_entries
    }

    /// Touchdowns so far and the speed at the last one, m/s.
    pub fn touchdowns(&self) -> (u64, f64) {
        (self.touchdowns, self.touchdown_speed_m_s)
    }

    /// Commands applied, and commands received but ignored (failsafe, landed).
    pub fn commands(&self) -> (u64, u64) {
        (self.commands, self.ignored_commands)
    }

    /// Whether the vehicle rests on the ground.
    pub fn on_ground(&self) -> bool {
        self.vehicle.quadrotor().on_ground()
    }

    fn flight_time_s(&self) -> f64 {
        self.armed_ns
            .map_or(0.0, |a| self.t_ns.saturating_sub(a) as f64 * 1e-9)
    }

    /// The failsafe's command: level, vertical-speed loop on the onboard velocity.
    fn failsafe_command(&self, vz: f64) -> AttitudeCommand {
        let v_sp = -self.failsafe_descent_m_s;
        let thrust = self.hover_thrust * (1.0 + FAILSAFE_VZ_GAIN * (v_sp - vz) / GRAVITY_M_S2);
        AttitudeCommand {
            thrust: thrust.clamp(0.5 * self.hover_thrust, 1.5 * self.hover_thrust),
            ..AttitudeCommand::default()
        }
    }

    fn disarm(&mut self) {
        self.mode = Mode::Disarmed;
        self.offboard = false;
        self.command = AttitudeCommand::default();
    }
}

impl SimEntity for QuadrotorEntity {
    fn kind(&self) -> u32 {
        ENTITY_QUADROTOR
    }

    fn apply(&mut self, now_ns: u64, command: &SimCommandMessage) -> Result<(), SimError> {
        if command.kind != COMMAND_ATTITUDE {
            return Err(SimError::Command {
                entity: command.entity,
                reason: format!(
                    "a quadrotor takes attitude commands (kind {COMMAND_ATTITUDE}), not kind {}",
                    command.kind
                ),
            });
        }
        if self.external {
            return Err(SimError::Command {
                entity: command.entity,
                reason: "this quadrotor is flown over MAVLink (its `mavlink` endpoint)".into(),
            });
        }
        let c = decode_command::<AttitudeCommand>(command)?;
        match self.mode {
            Mode::Disarmed if self.has_flown => {
                self.ignored_commands += 1;
                return Ok(());
            }
            Mode::Failsafe | Mode::Land => {
                self.ignored_commands += 1;
                return Ok(());
            }
            Mode::Disarmed => {
                self.mode = Mode::Armed;
                self.armed_ns = Some(now_ns);
                tracing::info!("sim quadrotor: armed by the first command");
            }
            Mode::Armed => {}
        }
        self.command = c;
        self.last_command_ns = now_ns;
        self.commands += 1;
        Ok(())
    }

    fn step(&mut self, t_ns: u64, dt_s: f64) {
        self.t_ns = t_ns;
        // Link watchdog of the autopilot.
        if self.mode == Mode::Armed
            && (!self.external || self.offboard)
            && t_ns.saturating_sub(self.last_command_ns) > self.link_timeout_ns
        {
            self.mode = Mode::Failsafe;
            self.offboard = false;
            self.failsafe_entries += 1;
            tracing::warn!(
                timeout_s = self.link_timeout_ns as f64 * 1e-9,
                "sim quadrotor: no command, autopilot failsafe: level descent"
            );
        }
        let ft = self.flight_time_s();
        let gust = if self.mode == Mode::Disarmed {
            None
        } else {
            self.gusts.iter().position(|g| g.active(ft))
        };
        self.active_gust = gust.map_or(0, |i| i + 1);
        let force = gust.map_or([0.0; 3], |i| self.gusts[i].force_n);
        let before = self.vehicle.state();
        self.vehicle.quadrotor_mut().set_disturbance(Disturbance {
            wind_m_s: Vector3::zeros(),
            force_n: Vector3::from(force),
        });
        match self.mode {
            Mode::Disarmed => {
                // Motors off: the bare plant, rotors spinning down, resting on the ground.
                self.vehicle
                    .quadrotor_mut()
                    .advance(&MotorCommand::default(), dt_s);
            }
            Mode::Armed => {
                let c = self.command;
                self.vehicle.advance(&c, dt_s);
            }
            Mode::Failsafe | Mode::Land => {
                let c = self.failsafe_command(before.velocity_m_s.z);
                self.vehicle.advance(&c, dt_s);
            }
        }
        let after = self.vehicle.state();
        if after.position_m.z > AIRBORNE_HEIGHT_M {
            self.airborne = true;
            self.has_flown = true;
        }
        let touching = after.position_m.z <= 0.0;
        if self.airborne && touching {
            self.airborne = false;
            self.touchdowns += 1;
            self.touchdown_speed_m_s = before.velocity_m_s.norm();
            tracing::info!(
                speed_m_s = self.touchdown_speed_m_s,
                "sim quadrotor: touchdown"
            );
            if matches!(self.mode, Mode::Failsafe | Mode::Land) {
                self.disarm();
            }
        }
        // Pre-flight disarm: armed over MAVLink and never taken off.
        if self.external
            && self.mode == Mode::Armed
            && !self.has_flown
            && self
                .armed_ns
                .is_some_and(|a| t_ns.saturating_sub(a) as f64 * 1e-9 >= PREFLIGHT_DISARM_S)
        {
            tracing::info!(
                "sim quadrotor: armed {PREFLIGHT_DISARM_S} s without take-off: disarmed"
            );
            self.disarm();
        }
        // Land detector.
        if touching && self.vehicle.quadrotor().on_ground() {
            let since = *self.ground_since_ns.get_or_insert(t_ns);
            if self.mode == Mode::Armed
                && self.has_flown
                && self.command.thrust <= self.hover_thrust
                && t_ns.saturating_sub(since) as f64 * 1e-9 >= LAND_DETECT_S
            {
                tracing::info!("sim quadrotor: land detector: disarmed");
                self.disarm();
            }
        } else {
            self.ground_since_ns = None;
        }
    }

    fn markers(&self, index: u32, out: &mut dyn FnMut(SimMarker)) {
        let s = self.vehicle.state();
        for m in &self.markers {
            let p = s.position_m + s.q_world_body * m;
            out(SimMarker {
                position_m: p.into(),
                radius_m: self.marker_radius_m,
                entity: index,
                colour: self.colour,
            });
        }
    }

    fn as_quadrotor_mut(&mut self) -> Option<&mut QuadrotorEntity> {
        Some(self)
    }

    fn truth(&self, out: &mut EntityTruth) {
        let s = self.vehicle.state();
        let q = s.q_world_body.quaternion();
        out.kind = ENTITY_QUADROTOR;
        out.position_m = s.position_m.into();
        out.quaternion_wxyz = [q.w, q.i, q.j, q.k];
        out.velocity_m_s = s.velocity_m_s.into();
        let flag = |b: bool| if b { 1.0 } else { 0.0 };
        out.extra[EXTRA_ROTOR_SPEED..EXTRA_ROTOR_SPEED + 4].copy_from_slice(&s.rotor_speed_rad_s);
        out.extra[EXTRA_ARMED] = flag(self.armed());
        out.extra[EXTRA_ON_GROUND] = flag(self.on_ground());
        out.extra[EXTRA_FAILSAFE] = flag(self.failsafe());
        out.extra[EXTRA_FAILSAFE_ENTRIES] = self.failsafe_entries as f64;
        out.extra[EXTRA_GUST] = self.active_gust as f64;
        out.extra[EXTRA_TOUCHDOWNS] = self.touchdowns as f64;
        out.extra[EXTRA_TOUCHDOWN_SPEED] = self.touchdown_speed_m_s;
        out.extra[EXTRA_FLIGHT_TIME] = self.flight_time_s();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::sim::MARKER_PATTERNS;
    use crate::sim::link::SimCommand;
    use crate::wire::sim::SIM_COMMAND_VALUES;
    use ocellus_control::quadrotor::QuadrotorParams;

    const MS: u64 = 1_000_000;

    fn command(c: &AttitudeCommand) -> SimCommandMessage {
        let mut values = [0.0; SIM_COMMAND_VALUES];
        c.encode(&mut values);
        SimCommandMessage {
            kind: COMMAND_ATTITUDE,
            values,
            ..Default::default()
        }
    }

    /// Steps `e` in 1 ms steps from `t0` for `ms` ms, sending `c` every 20 ms if given.
    fn run(e: &mut QuadrotorEntity, t0: u64, ms: u64, c: Option<&AttitudeCommand>) -> u64 {
        for k in 1..=ms {
            let t = t0 + k * MS;
            if let Some(c) = c
                && k % 20 == 0
            {
                e.apply(t, &command(c)).unwrap();
            }
            e.step(t, 1e-3);
        }
        t0 + ms * MS
    }

    #[test]
    fn hover_thrust_holds_altitude_and_markers_ride_with_the_body() {
        let s = QuadrotorSettings {
            start_m: [0.3, -0.2, 1.0],
            yaw_rad: 0.7,
            ..Default::default()
        };
        let mut e = QuadrotorEntity::new(&s, 0).unwrap();
        let hover = AttitudeCommand {
            thrust: QuadrotorParams::pelican().hover_thrust_fraction(),
            ..Default::default()
        };
        run(&mut e, 0, 3000, Some(&hover));
        let st = e.state();
        assert!(
            (st.position_m - Vector3::new(0.3, -0.2, 1.0)).norm() < 1e-6,
            "{}",
            st.position_m
        );
        assert!(e.armed() && !e.failsafe());
        // Markers at p + R·m, R the 0.7 rad yaw.
        let mut got = Vec::new();
        e.markers(2, &mut |m| got.push(m));
        assert_eq!(got.len(), 5);
        let (c, s7) = (0.7f64.cos(), 0.7f64.sin());
        let m = MARKER_PATTERNS[0][4];
        let want = [
            0.3 + c * m[0] - s7 * m[1],
            -0.2 + s7 * m[0] + c * m[1],
            1.0 + m[2],
        ];
        for (k, w) in want.iter().enumerate() {
            assert!((got[4].position_m[k] - w).abs() < 1e-6, "{got:?}");
        }
        assert_eq!(got[4].entity, 2);
        let mut t = EntityTruth::default();
        e.truth(&mut t);
        assert_eq!(t.kind, ENTITY_QUADROTOR);
        assert_eq!(t.extra[EXTRA_ARMED], 1.0);
        assert!((t.extra[EXTRA_FLIGHT_TIME] - 3.0).abs() < 1e-9);
        let w = QuadrotorParams::pelican().hover_rotor_speed_rad_s();
        assert!((t.extra[0] - w).abs() < 1.0, "{}", t.extra[0]);
    }

    #[test]
    fn link_loss_failsafe_descends_at_its_rate_lands_and_cuts_the_motors() {
        let s = QuadrotorSettings {
            start_m: [0.0, 0.0, 1.5],
            ..Default::default()
        };
        let mut e = QuadrotorEntity::new(&s, 0).unwrap();
        // No command at all: 0.5 s of hover thrust, then the failsafe.
        let t = run(&mut e, 0, 499, None);
        assert!(!e.failsafe());
        let t = run(&mut e, t, 2, None);
        assert!(e.failsafe());
        assert_eq!(e.failsafe_entries(), 1);
        // Commands during the failsafe are ignored.
        e.apply(
            t,
            &command(&AttitudeCommand {
                thrust: 0.9,
                ..Default::default()
            }),
        )
        .unwrap();
        assert_eq!(e.commands(), (0, 1));
        // 2 s in: descending at the failsafe rate (0.5 m/s), level.
        let t = run(&mut e, t, 2000, None);
        let st = e.state();
        assert!(
            (st.velocity_m_s.z + 0.5).abs() < 0.05,
            "vz {}",
            st.velocity_m_s.z
        );
        let (r, p, _) = st.euler_rad();
        assert!(r.abs() < 1e-6 && p.abs() < 1e-6);
        // Lands about 3 s after the failsafe started (1.5 m at 0.5 m/s), motors off.
        let t = run(&mut e, t, 2500, None);
        assert!(e.on_ground() && !e.armed() && !e.failsafe());
        let (n, v) = e.touchdowns();
        assert_eq!(n, 1);
        assert!((v - 0.5).abs() < 0.1, "touchdown speed {v}");
        run(&mut e, t, 1000, None);
        let st = e.state();
        assert!(st.rotor_speed_rad_s.iter().all(|w| *w < 5.0), "{st:?}");
        assert_eq!(st.position_m.z, 0.0);
    }

    #[test]
    fn ground_start_is_disarmed_until_the_first_command_then_climbs_and_gusts_push() {
        let s = QuadrotorSettings {
            gusts: vec![GustSettings {
                at_s: 1.0,
                duration_s: 0.5,
                force_n: [2.0, 0.0, 0.0],
            }],
            ..Default::default()
        };
        let mut e = QuadrotorEntity::new(&s, 0).unwrap();
        let t = run(&mut e, 0, 2000, None);
        assert!(
            !e.armed() && !e.failsafe(),
            "no link timeout while disarmed"
        );
        assert_eq!(e.state().position_m, Vector3::zeros());
        let climb = AttitudeCommand {
            thrust: 1.2 * QuadrotorParams::pelican().hover_thrust_fraction(),
            ..Default::default()
        };
        let t = run(&mut e, t, 1000, Some(&climb));
        assert!(e.armed() && e.state().position_m.z > 0.3);
        assert!(e.state().velocity_m_s.x.abs() < 1e-9, "no gust before 1 s");
        let t = run(&mut e, t, 300, Some(&climb));
        let mut truth = EntityTruth::default();
        e.truth(&mut truth);
        assert_eq!(truth.extra[EXTRA_GUST], 1.0);
        run(&mut e, t, 200, Some(&climb));
        // 2 N on 1 kg for 0.5 s ≈ 1 m/s (less the drag).
        let vx = e.state().velocity_m_s.x;
        assert!(vx > 0.9 && vx < 1.0, "{vx}");
    }

    #[test]
    fn land_detector_disarms_after_a_flight_and_the_vehicle_stays_down() {
        let s = QuadrotorSettings {
            start_m: [0.0, 0.0, 0.3],
            ..Default::default()
        };
        let mut e = QuadrotorEntity::new(&s, 0).unwrap();
        let sink = AttitudeCommand {
            thrust: 0.9 * QuadrotorParams::pelican().hover_thrust_fraction(),
            ..Default::default()
        };
        let t = run(&mut e, 0, 3000, Some(&sink));
        assert!(e.on_ground() && !e.armed(), "{:?}", e.state());
        assert_eq!(e.touchdowns().0, 1);
        let up = AttitudeCommand {
            thrust: 0.8,
            ..Default::default()
        };
        run(&mut e, t, 500, Some(&up));
        assert!(e.on_ground() && !e.armed());
    }

    #[test]
    fn wrong_kind_or_non_finite_commands_are_refused() {
        let mut e = QuadrotorEntity::new(&QuadrotorSettings::default(), 0).unwrap();
        let mut c = command(&AttitudeCommand::default());
        c.kind = crate::sim::link::COMMAND_TIP_REFERENCE;
        assert!(e.apply(0, &c).unwrap_err().to_string().contains("attitude"));
        let mut c = command(&AttitudeCommand::default());
        c.values[3] = f64::NAN;
        assert!(e.apply(0, &c).is_err());
        assert!(!e.armed());
    }

    #[test]
    fn bad_settings_name_the_field() {
        let bad = |f: fn(&mut QuadrotorSettings)| {
            let mut s = QuadrotorSettings::default();
            f(&mut s);
            s.validate().unwrap_err().0
        };
        assert_eq!(bad(|s| s.start_m[2] = -0.1), "start_m");
        assert_eq!(bad(|s| s.markers_m.truncate(2)), "markers_m");
        assert_eq!(bad(|s| s.markers_m[1][0] = f64::NAN), "markers_m[1]");
        assert_eq!(
            bad(|s| s.gusts = vec![GustSettings {
                at_s: 1.0,
                duration_s: 0.0,
                force_n: [1.0, 0.0, 0.0]
            }]),
            "gusts[0].duration_s"
        );
        assert_eq!(bad(|s| s.link_timeout_s = 0.0), "link_timeout_s");
        assert_eq!(bad(|s| s.marker_radius_m = 0.2), "marker_radius_m");
    }

    /// The largest difference of the three side lengths of two triangles.
    fn mismatch(a: &[[f64; 3]], ia: [usize; 3], b: &[[f64; 3]], ib: [usize; 3]) -> f64 {
        let d = |p: [f64; 3], q: [f64; 3]| Vector3::from(p).metric_distance(&Vector3::from(q));
        [(0, 1), (0, 2), (1, 2)]
            .iter()
            .map(|&(i, j)| (d(a[ia[i]], a[ia[j]]) - d(b[ib[i]], b[ib[j]])).abs())
            .fold(0.0, f64::max)
    }

    #[test]
    fn marker_patterns_share_no_triangle_within_four_tolerances() {
        // Fusion labels a body by inter-marker distances within 3 mm; demand 12 mm.
        let tol = 4.0 * crate::tracker::BodySettings::default().distance_tolerance;
        let n = 5;
        let triples: Vec<[usize; 3]> = (0..n)
            .flat_map(|i| (i + 1..n).flat_map(move |j| (j + 1..n).map(move |k| [i, j, k])))
            .collect();
        let perms = |t: [usize; 3]| {
            let [a, b, c] = t;
            [
                [a, b, c],
                [a, c, b],
                [b, a, c],
                [b, c, a],
                [c, a, b],
                [c, b, a],
            ]
        };
        for (pa, a) in MARKER_PATTERNS.iter().enumerate() {
            for (pb, b) in MARKER_PATTERNS.iter().enumerate() {
                for &ta in &triples {
                    for &tb in &triples {
                        for p in perms(tb) {
                            if pa == pb && p == ta {
                                continue;
                            }
                            let e = mismatch(a, ta, b, p);
                            assert!(e > tol, "patterns {pa} {ta:?} / {pb} {p:?}: {e}");
                        }
                    }
                }
            }
        }
    }
}

//! One MAVLink 2 link: framing into a fixed buffer, the sequence counter, our 1 Hz
//! HEARTBEAT, TIMESYNC replies, and a non-blocking receive that tracks the vehicle's
//! HEARTBEAT and ATTITUDE.
//!
//! Nothing here allocates after [`MavlinkLink::open`]: frames are serialised into one
//! reused [`MAVLinkV2MessageRaw`], the receive buffer is allocated once.

use std::io;
use std::net::SocketAddr;
use std::sync::Arc;

use mavlink::dialects::common::{
    COMMAND_LONG_DATA, HEARTBEAT_DATA, MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavResult,
    MavState, MavType, TIMESYNC_DATA,
};
use mavlink::error::MessageReadError;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkReader, MessageData};

use super::endpoint::{Endpoint, MAX_DATAGRAM, Transport};
use super::error::MavlinkError;
use crate::frames::yaw_enu_to_ned;
use ocellus_clock::Clock;

/// Our system id by default: 255, the id ground stations use and ArduPilot's
/// `SYSID_MYGCS` default (its GCS failsafe watches heartbeats from this id).
pub const DEFAULT_SYSTEM_ID: u8 = 255;
/// Our component id by default: 190, `MAV_COMP_ID_MISSIONPLANNER` (a GCS).
pub const DEFAULT_COMPONENT_ID: u8 = 190;
/// `MAV_COMP_ID_ONBOARD_COMPUTER`, the id for Ocellus on a companion computer.
pub const ONBOARD_COMPUTER_COMPONENT_ID: u8 = 191;
/// The vehicle's autopilot: system 1, component 1 (`MAV_COMP_ID_AUTOPILOT1`).
pub const DEFAULT_TARGET_SYSTEM: u8 = 1;
/// See [`DEFAULT_TARGET_SYSTEM`].
pub const DEFAULT_TARGET_COMPONENT: u8 = 1;
/// 1 Hz: the HEARTBEAT rate the MAVLink heartbeat protocol asks for.
pub const DEFAULT_HEARTBEAT_INTERVAL_NS: u64 = 1_000_000_000;
/// The vehicle counts as gone after three missed 1 Hz heartbeats (our choice).
pub const DEFAULT_VEHICLE_TIMEOUT_NS: u64 = 3_000_000_000;

/// What kind of component we announce in our HEARTBEAT.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum OurType {
    /// `MAV_TYPE_GCS` (6): Ocellus on a ground machine, beside or instead of a GCS.
    Gcs,
    /// `MAV_TYPE_ONBOARD_CONTROLLER` (18): Ocellus on a companion computer.
    OnboardController,
    /// `MAV_TYPE_QUADROTOR` (2) with `MAV_AUTOPILOT_PX4` (12): the far side of the link,
    /// a simulated vehicle's autopilot (`ocellus sim`); its HEARTBEAT carries the state
    /// set by [`MavlinkLink::set_autopilot_state`].
    Autopilot,
}

/// What an [`OurType::Autopilot`] link's HEARTBEAT says.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AutopilotState {
    /// `MAV_MODE_FLAG` bits (`SAFETY_ARMED` 128 when armed, `CUSTOM_MODE_ENABLED` 1).
    pub base_mode: MavModeFlag,
    /// PX4's custom mode: `main_mode << 16 | sub_mode << 24`.
    pub custom_mode: u32,
    /// `MAV_STATE` (standby on the ground, active in flight, critical in a failsafe).
    pub system_status: MavState,
}

impl Default for AutopilotState {
    fn default() -> Self {
        Self {
            base_mode: MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            custom_mode: 0,
            system_status: MavState::MAV_STATE_STANDBY,
        }
    }
}

/// Ids and rates of a link.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MavlinkConfig {
    /// Our system id. Default 255 ([`DEFAULT_SYSTEM_ID`]).
    pub system_id: u8,
    /// Our component id. Default 190 ([`DEFAULT_COMPONENT_ID`]); 191 on a companion.
    pub component_id: u8,
    /// The vehicle's system id. Default 1.
    pub target_system: u8,
    /// The autopilot's component id. Default 1.
    pub target_component: u8,
    /// What our HEARTBEAT says we are. Default [`OurType::Gcs`].
    pub our_type: OurType,
    /// Interval of our HEARTBEAT, ns. Default 1 s.
    pub heartbeat_interval_ns: u64,
    /// Answer the vehicle's TIMESYNC requests (PX4 and ArduPilot use them to map our
    /// `time_usec` stamps onto their clock). Default on.
    pub answer_timesync: bool,
    /// udpin: the only address the link talks to. Default none: the first sender of a
    /// frame from `target_system`, kept for the life of the link. (udpout talks to its
    /// remote only; serial has no addresses.)
    #[serde(default)]
    pub peer: Option<SocketAddr>,
}

impl Default for MavlinkConfig {
    fn default() -> Self {
        Self {
            system_id: DEFAULT_SYSTEM_ID,
            component_id: DEFAULT_COMPONENT_ID,
            target_system: DEFAULT_TARGET_SYSTEM,
            target_component: DEFAULT_TARGET_COMPONENT,
            our_type: OurType::Gcs,
            heartbeat_interval_ns: DEFAULT_HEARTBEAT_INTERVAL_NS,
            answer_timesync: true,
            peer: None,
        }
    }
}

impl MavlinkConfig {
    /// Checks the ids and the heartbeat interval.
    pub fn validate(&self) -> Result<(), MavlinkError> {
        let bad = |field, value: u64, reason| MavlinkError::Config {
            config: "MavlinkConfig",
            field,
            value: value.to_string(),
            reason,
        };
        if self.system_id == 0 {
            return Err(bad("system_id", 0, "0 is the broadcast id; use 1..=255"));
        }
        if self.component_id == 0 {
            return Err(bad("component_id", 0, "0 is the broadcast id; use 1..=255"));
        }
        if self.heartbeat_interval_ns < 100_000_000 || self.heartbeat_interval_ns > 5_000_000_000 {
            return Err(bad(
                "heartbeat_interval_ns",
                self.heartbeat_interval_ns,
                "must be 0.1..=5 s (the heartbeat protocol expects ~1 Hz)",
            ));
        }
        Ok(())
    }
}

/// The vehicle's latest HEARTBEAT.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleHeartbeat {
    /// When we received it, on the link's clock, ns.
    pub received_ns: u64,
    /// Sender system id.
    pub system_id: u8,
    /// Sender component id.
    pub component_id: u8,
    /// `MAV_TYPE` value (2 = quadrotor).
    pub mav_type: u32,
    /// `MAV_AUTOPILOT` value (3 = ArduPilot, 12 = PX4).
    pub autopilot: u32,
    /// `MAV_MODE_FLAG` bits.
    pub base_mode: u8,
    /// Autopilot-specific mode.
    pub custom_mode: u32,
    /// `MAV_STATE` value (4 = active).
    pub system_status: u32,
}

impl VehicleHeartbeat {
    /// `MAV_MODE_FLAG_SAFETY_ARMED` is set.
    pub fn armed(&self) -> bool {
        self.base_mode & MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED.bits() != 0
    }
}

/// The vehicle's latest ATTITUDE (its own estimate, NED/FRD).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleAttitude {
    /// When we received it, on the link's clock, ns.
    pub received_ns: u64,
    /// The vehicle's `time_boot_ms`.
    pub time_boot_ms: u32,
    /// Roll, pitch, yaw (FRD body in NED), rad.
    pub roll_pitch_yaw_ned_rad: [f32; 3],
    /// Body rates p, q, r (FRD), rad/s.
    pub rates_frd_rad_s: [f32; 3],
}

impl VehicleAttitude {
    /// The vehicle's heading as a yaw about our world z-up (from east, counter-clockwise).
    pub fn yaw_enu_rad(&self) -> f64 {
        // ψ_enu = π/2 − ψ_ned, the same map in both directions.
        yaw_enu_to_ned(f64::from(self.roll_pitch_yaw_ned_rad[2]))
    }
}

/// A COMMAND_ACK from the target vehicle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandAck {
    /// When we received it, on the link's clock, ns.
    pub received_ns: u64,
    /// The command it answers.
    pub command: MavCmd,
    /// The result.
    pub result: MavResult,
}

impl CommandAck {
    /// `MAV_RESULT_ACCEPTED`.
    pub fn accepted(&self) -> bool {
        self.result == MavResult::MAV_RESULT_ACCEPTED
    }

    /// `MAV_RESULT_IN_PROGRESS`: neither accepted nor refused yet.
    pub fn in_progress(&self) -> bool {
        self.result == MavResult::MAV_RESULT_IN_PROGRESS
    }
}

/// How many commands' latest acknowledgements a link keeps.
const ACKS_KEPT: usize = 8;

/// What a [`MavlinkLink::poll`] call received.
///
/// `Other` holds the whole message by value: a `Box` would allocate per frame received.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Received {
    /// The target vehicle's HEARTBEAT (also stored, see [`MavlinkLink::vehicle_heartbeat`]).
    Heartbeat(VehicleHeartbeat),
    /// The target vehicle's ATTITUDE (also stored).
    Attitude(VehicleAttitude),
    /// A COMMAND_ACK from the target vehicle addressed to us (also stored, see
    /// [`MavlinkLink::command_ack`]).
    CommandAck(CommandAck),
    /// A TIMESYNC request, answered if [`MavlinkConfig::answer_timesync`].
    Timesync,
    /// Some other message of the common dialect.
    Other {
        /// Sender system id.
        system_id: u8,
        /// Sender component id.
        component_id: u8,
        /// The message.
        message: MavMessage,
    },
}

/// Counters of a link.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LinkCounters {
    /// Frames sent.
    pub sent: u64,
    /// Frames received with a valid CRC and known id.
    pub received: u64,
    /// Frames whose payload did not parse (bad enum value, …).
    pub parse_errors: u64,
    /// Heartbeats sent.
    pub heartbeats: u64,
    /// The target autopilot's heartbeats received.
    pub vehicle_heartbeats: u64,
    /// TIMESYNC requests answered.
    pub timesync_replies: u64,
    /// COMMAND_LONGs sent.
    pub commands_sent: u64,
    /// COMMAND_ACKs from the target received.
    pub command_acks: u64,
    /// UDP datagrams dropped unread because they came from someone other than the peer.
    pub foreign_datagrams: u64,
    /// Frames from a system other than the target, ignored (except TIMESYNC requests
    /// addressed to us).
    pub other_systems: u64,
}

/// An open MAVLink 2 link (unsigned frames), generic over the clock that stamps
/// `time_boot_ms` and TIMESYNC replies (use the clock the pose stamps come from:
/// [`MonotonicClock`](ocellus_clock::MonotonicClock) in production).
pub struct MavlinkLink<C: Clock> {
    endpoint: Arc<str>,
    cfg: MavlinkConfig,
    clock: C,
    reader: MavlinkReader<Transport>,
    raw: MAVLinkV2MessageRaw,
    sequence: u8,
    next_heartbeat_ns: Option<u64>,
    heartbeat: Option<VehicleHeartbeat>,
    attitude: Option<VehicleAttitude>,
    acks: [Option<CommandAck>; ACKS_KEPT],
    counters: LinkCounters,
    autopilot: AutopilotState,
}

impl<C: Clock> std::fmt::Debug for MavlinkLink<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MavlinkLink")
            .field("endpoint", &self.endpoint)
            .field("cfg", &self.cfg)
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

impl<C: Clock> MavlinkLink<C> {
    /// Opens `endpoint`. Nothing is sent until the first [`service`](Self::service) or
    /// send call (which sends the first HEARTBEAT).
    pub fn open(endpoint: &Endpoint, cfg: MavlinkConfig, clock: C) -> Result<Self, MavlinkError> {
        cfg.validate()?;
        let name: Arc<str> = endpoint.to_string().into();
        let transport =
            Transport::open(endpoint, cfg.peer, cfg.target_system).map_err(|source| {
                MavlinkError::Open {
                    endpoint: name.clone(),
                    source,
                }
            })?;
        Ok(Self {
            endpoint: name,
            cfg,
            clock,
            // Room for one whole datagram plus a partial frame left from the last one.
            reader: MavlinkReader::with_capacity(MAX_DATAGRAM + 512, transport),
            raw: MAVLinkV2MessageRaw::new(),
            sequence: 0,
            next_heartbeat_ns: None,
            heartbeat: None,
            attitude: None,
            acks: [None; ACKS_KEPT],
            counters: LinkCounters::default(),
            autopilot: AutopilotState::default(),
        })
    }

    /// The endpoint, as a string.
    pub fn endpoint(&self) -> &str {
        &self.endpoint
    }

    /// The link's configuration.
    pub fn config(&self) -> &MavlinkConfig {
        &self.cfg
    }

    /// The link's clock, ns.
    pub fn now_ns(&self) -> u64 {
        self.clock.now_ns()
    }

    /// `time_boot_ms` for messages sent now: the clock in ms, wrapping at 2³² ms (49.7 days).
    /// With [`MonotonicClock`](ocellus_clock::MonotonicClock) (absolute `CLOCK_MONOTONIC`)
    /// that is the time since boot MAVLink asks for, on the epoch of the pose stamps.
    pub fn time_boot_ms(&self) -> u32 {
        ((self.clock.now_ns() / 1_000_000) & u64::from(u32::MAX)) as u32
    }

    /// The local UDP address (useful with `udpin:…:0`), `None` for serial.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.reader.get_ref().local_addr()
    }

    /// Where frames go: the udpout remote, or the udpin peer once known.
    pub fn peer_addr(&self) -> Option<SocketAddr> {
        self.reader.get_ref().peer()
    }

    /// Counters.
    pub fn counters(&self) -> &LinkCounters {
        &self.counters
    }

    /// The target vehicle's latest HEARTBEAT.
    pub fn vehicle_heartbeat(&self) -> Option<&VehicleHeartbeat> {
        self.heartbeat.as_ref()
    }

    /// The target vehicle's latest ATTITUDE.
    pub fn vehicle_attitude(&self) -> Option<&VehicleAttitude> {
        self.attitude.as_ref()
    }

    /// The target's latest COMMAND_ACK for `command` (the latest of the last few
    /// commands acknowledged are kept).
    pub fn command_ack(&self, command: MavCmd) -> Option<&CommandAck> {
        self.acks.iter().flatten().find(|a| a.command == command)
    }

    /// Forgets the acknowledgement of `command`, before sending it again.
    pub fn clear_command_ack(&mut self, command: MavCmd) {
        for a in &mut self.acks {
            if a.is_some_and(|a| a.command == command) {
                *a = None;
            }
        }
    }

    /// Sends COMMAND_LONG `command` with `params` (param1..param7) to the target, with
    /// `confirmation` (0 on the first send, +1 on each retransmission).
    pub fn send_command(
        &mut self,
        command: MavCmd,
        params: [f32; 7],
        confirmation: u8,
    ) -> Result<(), MavlinkError> {
        let c = COMMAND_LONG_DATA {
            param1: params[0],
            param2: params[1],
            param3: params[2],
            param4: params[3],
            param5: params[4],
            param6: params[5],
            param7: params[6],
            command,
            target_system: self.cfg.target_system,
            target_component: self.cfg.target_component,
            confirmation,
        };
        self.send_message(&c)?;
        self.counters.commands_sent += 1;
        Ok(())
    }

    fn store_ack(&mut self, ack: CommandAck) {
        let slot = self
            .acks
            .iter()
            .position(|a| a.is_some_and(|a| a.command == ack.command))
            .or_else(|| self.acks.iter().position(Option::is_none))
            .unwrap_or_else(|| {
                // All taken by other commands: replace the oldest.
                self.acks
                    .iter()
                    .enumerate()
                    .min_by_key(|(_, a)| a.map_or(0, |a| a.received_ns))
                    .map_or(0, |(i, _)| i)
            });
        self.acks[slot] = Some(ack);
    }

    /// Whether the vehicle's last HEARTBEAT is younger than `timeout_ns`
    /// (e.g. [`DEFAULT_VEHICLE_TIMEOUT_NS`]).
    pub fn vehicle_alive(&self, timeout_ns: u64) -> bool {
        self.heartbeat
            .is_some_and(|h| self.clock.now_ns().saturating_sub(h.received_ns) < timeout_ns)
    }

    /// Serialises `data` as one MAVLink 2 frame from our ids and sends it.
    ///
    /// [`MavlinkError::NoPeer`] if a udpin link has not heard from anyone yet.
    pub fn send_message<D: MessageData>(&mut self, data: &D) -> Result<(), MavlinkError> {
        let header = MavHeader {
            system_id: self.cfg.system_id,
            component_id: self.cfg.component_id,
            sequence: self.sequence,
        };
        self.raw.serialize_message_data(header, data);
        let sent = self
            .reader
            .get_mut()
            .send(self.raw.raw_bytes())
            .map_err(|source| MavlinkError::Send {
                endpoint: self.endpoint.clone(),
                message: D::NAME,
                source,
            })?;
        if !sent {
            return Err(MavlinkError::NoPeer {
                endpoint: self.endpoint.clone(),
            });
        }
        self.sequence = self.sequence.wrapping_add(1);
        self.counters.sent += 1;
        Ok(())
    }

    /// Sets what an [`OurType::Autopilot`] link's HEARTBEAT says from now on (the other
    /// types always announce an active component with no mode).
    pub fn set_autopilot_state(&mut self, state: AutopilotState) {
        self.autopilot = state;
    }

    /// Sends our HEARTBEAT now.
    pub fn send_heartbeat(&mut self) -> Result<(), MavlinkError> {
        let (mavtype, autopilot, state) = match self.cfg.our_type {
            OurType::Gcs => (
                MavType::MAV_TYPE_GCS,
                MavAutopilot::MAV_AUTOPILOT_INVALID,
                None,
            ),
            OurType::OnboardController => (
                MavType::MAV_TYPE_ONBOARD_CONTROLLER,
                MavAutopilot::MAV_AUTOPILOT_INVALID,
                None,
            ),
            OurType::Autopilot => (
                MavType::MAV_TYPE_QUADROTOR,
                MavAutopilot::MAV_AUTOPILOT_PX4,
                Some(self.autopilot),
            ),
        };
        let hb = HEARTBEAT_DATA {
            custom_mode: state.map_or(0, |s| s.custom_mode),
            mavtype,
            autopilot,
            base_mode: state.map_or(MavModeFlag::empty(), |s| s.base_mode),
            system_status: state.map_or(MavState::MAV_STATE_ACTIVE, |s| s.system_status),
            mavlink_version: 3,
        };
        self.send_message(&hb)?;
        self.counters.heartbeats += 1;
        Ok(())
    }

    /// Housekeeping, cheap enough for every loop tick: sends our HEARTBEAT when due and
    /// handles everything received. Returns the number of messages received.
    ///
    /// A udpin link with no peer yet skips the heartbeat without error.
    pub fn service(&mut self) -> Result<usize, MavlinkError> {
        let now = self.clock.now_ns();
        if self.next_heartbeat_ns.is_none_or(|t| now >= t) {
            match self.send_heartbeat() {
                Ok(()) => {
                    self.next_heartbeat_ns =
                        Some(now.saturating_add(self.cfg.heartbeat_interval_ns));
                }
                Err(MavlinkError::NoPeer { .. }) => {}
                Err(e) => return Err(e),
            }
        }
        let mut n = 0;
        while self.poll()?.is_some() {
            n += 1;
        }
        Ok(n)
    }

    /// Receives and handles at most one message; `Ok(None)` when nothing is waiting.
    /// Never blocks.
    pub fn poll(&mut self) -> Result<Option<Received>, MavlinkError> {
        loop {
            let read = self
                .reader
                .read_message::<MavMessage>(mavlink::MavlinkVersion::V2);
            self.counters.foreign_datagrams = self.reader.get_ref().foreign();
            let (header, msg) = match read {
                Ok(m) => m,
                Err(MessageReadError::Io(e)) if e.kind() == io::ErrorKind::WouldBlock => {
                    return Ok(None);
                }
                Err(MessageReadError::Io(source)) => {
                    return Err(MavlinkError::Receive {
                        endpoint: self.endpoint.clone(),
                        source,
                    });
                }
                Err(MessageReadError::Parse(_)) => {
                    self.counters.parse_errors += 1;
                    continue;
                }
            };
            self.counters.received += 1;
            return self.handle(header, msg).map(Some);
        }
    }

    fn is_from_target(&self, header: &MavHeader) -> bool {
        self.cfg.target_system == 0 || header.system_id == self.cfg.target_system
    }

    fn handle(&mut self, header: MavHeader, msg: MavMessage) -> Result<Received, MavlinkError> {
        let now = self.clock.now_ns();
        match msg {
            MavMessage::HEARTBEAT(hb) if self.is_from_target(&header) => {
                let v = VehicleHeartbeat {
                    received_ns: now,
                    system_id: header.system_id,
                    component_id: header.component_id,
                    mav_type: hb.mavtype as u32,
                    autopilot: hb.autopilot as u32,
                    base_mode: hb.base_mode.bits(),
                    custom_mode: hb.custom_mode,
                    system_status: hb.system_status as u32,
                };
                // Only the autopilot's heartbeat says the vehicle is alive (a camera or
                // gimbal on the same system has its own).
                if header.component_id == self.cfg.target_component
                    || self.cfg.target_component == 0
                {
                    self.heartbeat = Some(v);
                    self.counters.vehicle_heartbeats += 1;
                }
                Ok(Received::Heartbeat(v))
            }
            MavMessage::ATTITUDE(a) if self.is_from_target(&header) => {
                let v = VehicleAttitude {
                    received_ns: now,
                    time_boot_ms: a.time_boot_ms,
                    roll_pitch_yaw_ned_rad: [a.roll, a.pitch, a.yaw],
                    rates_frd_rad_s: [a.rollspeed, a.pitchspeed, a.yawspeed],
                };
                self.attitude = Some(v);
                Ok(Received::Attitude(v))
            }
            MavMessage::COMMAND_ACK(a)
                if self.is_from_target(&header)
                    && (a.target_system == 0 || a.target_system == self.cfg.system_id) =>
            {
                let ack = CommandAck {
                    received_ns: now,
                    command: a.command,
                    result: a.result,
                };
                self.store_ack(ack);
                self.counters.command_acks += 1;
                Ok(Received::CommandAck(ack))
            }
            MavMessage::TIMESYNC(t) => {
                // A request has tc1 = 0; answer with our time, echoing ts1.
                let for_us = t.target_system == 0 || t.target_system == self.cfg.system_id;
                if t.tc1 == 0 && for_us && self.cfg.answer_timesync {
                    let reply = TIMESYNC_DATA {
                        tc1: i64::try_from(now).unwrap_or(i64::MAX),
                        ts1: t.ts1,
                        target_system: header.system_id,
                        target_component: header.component_id,
                    };
                    self.send_message(&reply)?;
                    self.counters.timesync_replies += 1;
                }
                Ok(Received::Timesync)
            }
            other => {
                if !self.is_from_target(&header) {
                    self.counters.other_systems += 1;
                }
                Ok(Received::Other {
                    system_id: header.system_id,
                    component_id: header.component_id,
                    message: other,
                })
            }
        }
    }
}

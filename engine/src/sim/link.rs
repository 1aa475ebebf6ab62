//! The simulated link: an [`Actuator`] that sends its commands to an entity of the sim
//! world over the command service, as a real link carries them to a robot controller or
//! an autopilot. The command leaves when `send` returns; the world applies it at its next
//! integration step (≤ 1 ms at the default rate), so the loop sees a link latency too.

use std::marker::PhantomData;

use iceoryx2::prelude::*;
use ocellus_control::actuator::Actuator;
use ocellus_control::attitude::AttitudeCommand;
use ocellus_control::trajectory::Reference;

use crate::sim::SimError;
use crate::sim::service::CommandPublisher;
use crate::wire::sim::{SIM_COMMAND_VALUES, SimCommandMessage};

/// `SimCommandMessage::kind`: the gantry's tip reference in the robot frame — values
/// `[x, y, z, vx, vy, vz]` (m, m/s) — for the gantry's own encoder servo to follow.
pub const COMMAND_TIP_REFERENCE: u32 = 1;
/// `SimCommandMessage::kind`: an attitude command for a vehicle's autopilot — values
/// `[roll_rad, pitch_rad, yaw_rate_rad_s, thrust]` (as MAVLink SET_ATTITUDE_TARGET).
pub const COMMAND_ATTITUDE: u32 = 2;

/// A command the sim world understands.
pub trait SimCommand {
    /// `COMMAND_*`.
    const KIND: u32;
    /// Writes the values; every one must be finite.
    fn encode(&self, values: &mut [f64; SIM_COMMAND_VALUES]);
    /// Reads the values back (the entity side).
    fn decode(values: &[f64; SIM_COMMAND_VALUES]) -> Self;
}

impl SimCommand for Reference {
    const KIND: u32 = COMMAND_TIP_REFERENCE;
    fn encode(&self, v: &mut [f64; SIM_COMMAND_VALUES]) {
        v[..3].copy_from_slice(self.position_m.as_slice());
        v[3..6].copy_from_slice(self.velocity_m_s.as_slice());
    }
    fn decode(v: &[f64; SIM_COMMAND_VALUES]) -> Self {
        Reference {
            position_m: nalgebra::Vector3::new(v[0], v[1], v[2]),
            velocity_m_s: nalgebra::Vector3::new(v[3], v[4], v[5]),
        }
    }
}

impl SimCommand for AttitudeCommand {
    const KIND: u32 = COMMAND_ATTITUDE;
    fn encode(&self, v: &mut [f64; SIM_COMMAND_VALUES]) {
        v[0] = self.roll_rad;
        v[1] = self.pitch_rad;
        v[2] = self.yaw_rate_rad_s;
        v[3] = self.thrust;
    }
    fn decode(v: &[f64; SIM_COMMAND_VALUES]) -> Self {
        AttitudeCommand {
            roll_rad: v[0],
            pitch_rad: v[1],
            yaw_rate_rad_s: v[2],
            thrust: v[3],
        }
    }
}

/// Decodes a command of kind `C`, refusing another kind or a non-finite value.
pub fn decode_command<C: SimCommand>(c: &SimCommandMessage) -> Result<C, SimError> {
    if c.kind != C::KIND {
        return Err(SimError::Command {
            entity: c.entity,
            reason: format!("command kind {} is not {} for this entity", c.kind, C::KIND),
        });
    }
    if let Some(i) = c.values.iter().position(|v| !v.is_finite()) {
        return Err(SimError::Command {
            entity: c.entity,
            reason: format!("value {i} is {} (not finite)", c.values[i]),
        });
    }
    Ok(C::decode(&c.values))
}

/// The servo side of the simulated link to one entity.
pub struct SimLink<C: SimCommand> {
    publisher: CommandPublisher<ipc::Service>,
    entity: u32,
    seq: u64,
    _command: PhantomData<C>,
}

impl<C: SimCommand> std::fmt::Debug for SimLink<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimLink")
            .field("entity", &self.entity)
            .field("seq", &self.seq)
            .finish()
    }
}

impl<C: SimCommand> SimLink<C> {
    /// A link to entity `entity` of rig `rig`'s sim world.
    pub fn create(node: &Node<ipc::Service>, rig: &str, entity: u32) -> Result<Self, SimError> {
        Ok(SimLink {
            publisher: CommandPublisher::create(node, rig)?,
            entity,
            seq: 0,
            _command: PhantomData,
        })
    }

    /// Commands sent so far.
    pub fn sent(&self) -> u64 {
        self.seq
    }
}

impl<C: SimCommand> Actuator for SimLink<C> {
    type Command = C;
    type Error = SimError;

    /// Sends the command; a non-finite value is refused before anything leaves.
    fn send(&mut self, command: &C) -> Result<(), SimError> {
        let mut msg = SimCommandMessage {
            stamp_ns: ocellus_clock::monotonic_ns(),
            seq: self.seq,
            entity: self.entity,
            kind: C::KIND,
            values: [0.0; SIM_COMMAND_VALUES],
        };
        command.encode(&mut msg.values);
        if let Some(i) = msg.values.iter().position(|v| !v.is_finite()) {
            return Err(SimError::Command {
                entity: self.entity,
                reason: format!("refusing to send value {i} = {}", msg.values[i]),
            });
        }
        self.publisher.send(&msg)?;
        self.seq += 1;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_round_trip_and_bad_ones_are_refused() {
        let a = AttitudeCommand {
            roll_rad: 0.1,
            pitch_rad: -0.2,
            yaw_rate_rad_s: 0.3,
            thrust: 0.55,
        };
        let mut msg = SimCommandMessage {
            kind: COMMAND_ATTITUDE,
            ..Default::default()
        };
        a.encode(&mut msg.values);
        assert_eq!(decode_command::<AttitudeCommand>(&msg).unwrap(), a);
        assert!(decode_command::<Reference>(&msg).is_err());
        msg.values[2] = f64::NAN;
        let e = decode_command::<AttitudeCommand>(&msg).unwrap_err();
        assert!(e.to_string().contains("not finite"), "{e}");
    }
}

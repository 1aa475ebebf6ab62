//! The `Actuator` trait — where commands leave the controller — and its simulated
//! implementation wrapping a [`Plant`].
//!
//! Real actuators (MAVLink, GRBL) move on their own clock; the simulated one moves when
//! the sim calls [`SimActuator::advance`], holding the last command sent.

use std::convert::Infallible;

use crate::plant::Plant;

/// Something that accepts commands: a simulated plant, a flight controller, a gantry.
pub trait Actuator {
    /// The command type.
    type Command;
    /// Why sending can fail (I/O for real links; [`Infallible`] in simulation).
    type Error: std::error::Error;

    /// Sends one command. Must not allocate on the loop path.
    fn send(&mut self, command: &Self::Command) -> Result<(), Self::Error>;
}

/// A simulated actuator: a plant plus the last command it was sent (zero-order hold).
#[derive(Debug, Clone)]
pub struct SimActuator<P: Plant> {
    plant: P,
    command: P::Command,
    sent: u64,
}

impl<P: Plant> SimActuator<P>
where
    P::Command: Clone,
{
    /// Wraps `plant`, holding `initial` until the first `send`.
    pub fn new(plant: P, initial: P::Command) -> Self {
        Self {
            plant,
            command: initial,
            sent: 0,
        }
    }

    /// Advances the plant by `duration_s` under the held command.
    pub fn advance(&mut self, duration_s: f64) {
        self.plant.advance(&self.command, duration_s);
    }

    /// The plant, for reading its true state.
    pub fn plant(&self) -> &P {
        &self.plant
    }

    /// The plant, for injecting disturbances.
    pub fn plant_mut(&mut self) -> &mut P {
        &mut self.plant
    }

    /// The command being held.
    pub fn command(&self) -> &P::Command {
        &self.command
    }

    /// Number of commands sent.
    pub fn sent(&self) -> u64 {
        self.sent
    }
}

impl<P: Plant> Actuator for SimActuator<P>
where
    P::Command: Clone,
{
    type Command = P::Command;
    type Error = Infallible;

    fn send(&mut self, command: &Self::Command) -> Result<(), Infallible> {
        self.command.clone_from(command);
        self.sent += 1;
        Ok(())
    }
}

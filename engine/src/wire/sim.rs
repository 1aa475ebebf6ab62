//! Wire types of the sim world: the world state it publishes (markers for the synthetic
//! cameras, ground truth for reports) and the commands actuators send it.
//!
//! `#[repr(C)]`, `Copy`, `ZeroCopySend`, fixed capacity, like every Ocellus wire type
//! (`docs/WIRE.md`). Positions in metres, world frame (z up); times in ns of
//! CLOCK_MONOTONIC.

use iceoryx2::prelude::ZeroCopySend;

/// Most markers the sim world publishes.
pub const SIM_MAX_MARKERS: usize = 64;
/// Most entities (targets, gantries, vehicles) of one sim world.
pub const SIM_MAX_ENTITIES: usize = 8;
/// Values of one command.
pub const SIM_COMMAND_VALUES: usize = 8;
/// Entity-specific values of one entity's truth.
pub const SIM_TRUTH_EXTRA: usize = 12;

/// `SimMarker::colour`: white (also the bright IR marker in GRAY8).
pub const SIM_COLOUR_WHITE: u32 = 0;
/// `SimMarker::colour`: red.
pub const SIM_COLOUR_RED: u32 = 1;
/// `SimMarker::colour`: dark (an LED that is off: it hides what is behind it and shines
/// nothing).
pub const SIM_COLOUR_OFF: u32 = 2;

/// One marker sphere at the message's instant.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("ocellus::SimMarker")]
pub struct SimMarker {
    /// Offset 0. Centre, world frame, m.
    pub position_m: [f64; 3],
    /// Offset 24. Radius, m.
    pub radius_m: f64,
    /// Offset 32. Index of the entity carrying it.
    pub entity: u32,
    /// Offset 36. `SIM_COLOUR_*`.
    pub colour: u32,
}

/// Ground truth of one entity (for reports and tests; never for control).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("ocellus::SimEntityTruth")]
pub struct EntityTruth {
    /// Offset 0. Entity kind (`ENTITY_*` of [`crate::sim::world`]).
    pub kind: u32,
    /// Offset 4. Entity index in the world.
    pub index: u32,
    /// Offset 8. Reference point (target centre, gantry tip, vehicle centre of mass),
    /// world frame, m.
    pub position_m: [f64; 3],
    /// Offset 32. Attitude body → world, quaternion (w, x, y, z).
    pub quaternion_wxyz: [f64; 4],
    /// Offset 64. Velocity of the reference point, world frame, m/s.
    pub velocity_m_s: [f64; 3],
    /// Offset 88. Entity-specific values (documented by each entity).
    pub extra: [f64; SIM_TRUTH_EXTRA],
}

/// The sim world at one instant.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("ocellus::SimWorld")]
pub struct SimWorldMessage {
    /// Offset 0. The instant this state describes, ns.
    pub stamp_ns: u64,
    /// Offset 8. Integration step counter.
    pub step: u64,
    /// Offset 16. Valid entries of `markers`.
    pub n_markers: u32,
    /// Offset 20. Valid entries of `entities`.
    pub n_entities: u32,
    /// Offset 24. Markers, in a stable order (the same every message of one world).
    pub markers: [SimMarker; SIM_MAX_MARKERS],
    /// Entities' ground truth.
    pub entities: [EntityTruth; SIM_MAX_ENTITIES],
}

impl Default for SimWorldMessage {
    fn default() -> Self {
        SimWorldMessage {
            stamp_ns: 0,
            step: 0,
            n_markers: 0,
            n_entities: 0,
            markers: [SimMarker::default(); SIM_MAX_MARKERS],
            entities: [EntityTruth::default(); SIM_MAX_ENTITIES],
        }
    }
}

impl SimWorldMessage {
    /// The valid markers.
    pub fn markers(&self) -> &[SimMarker] {
        &self.markers[..(self.n_markers as usize).min(SIM_MAX_MARKERS)]
    }

    /// The valid entities.
    pub fn entities(&self) -> &[EntityTruth] {
        &self.entities[..(self.n_entities as usize).min(SIM_MAX_ENTITIES)]
    }
}

/// One command to one entity of the sim world (what a real link would carry to the
/// robot controller or autopilot).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("ocellus::SimCommand")]
pub struct SimCommandMessage {
    /// Offset 0. When the sender computed the command, ns.
    pub stamp_ns: u64,
    /// Offset 8. Sender's sequence number.
    pub seq: u64,
    /// Offset 16. Index of the addressed entity.
    pub entity: u32,
    /// Offset 20. Command kind (`COMMAND_*` of [`crate::sim::world`]).
    pub kind: u32,
    /// Offset 24. The command's values (meaning per kind).
    pub values: [f64; SIM_COMMAND_VALUES],
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_fixed() {
        assert_eq!(std::mem::size_of::<SimMarker>(), 40);
        assert_eq!(std::mem::size_of::<EntityTruth>(), 88 + 8 * SIM_TRUTH_EXTRA);
        assert_eq!(std::mem::offset_of!(SimWorldMessage, markers), 24);
        assert_eq!(
            std::mem::size_of::<SimCommandMessage>(),
            24 + 8 * SIM_COMMAND_VALUES
        );
    }
}

//! The sim world (demo and tests only): integrates the plants and the scene on
//! CLOCK_MONOTONIC and publishes the markers' world positions over iceoryx2; the
//! synthetic cameras render them ([`scene::SimScene`]), so a servo loop is closed through
//! the whole pipeline with its real latency. Commands reach the world's entities over the
//! command service, as they would reach a robot controller or an autopilot over a link.
//! See `docs/SIM.md`.

pub mod autopilot;
pub mod cameras;
pub mod gantry;
pub mod led;
pub mod link;
pub mod mocap;
pub mod process;
pub mod quadrotor;
pub mod scene;
pub mod service;
pub mod world;

/// Errors of the sim world and its services.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// An iceoryx2 operation failed.
    #[error(transparent)]
    Ipc(#[from] ocellus_capture::ipc::IpcError),
    /// A `[sim]` setting is invalid.
    #[error("rig [sim]: {field}: {reason}")]
    Settings {
        /// Dotted field path.
        field: String,
        /// Why.
        reason: String,
    },
    /// A command was refused.
    #[error("sim command to entity {entity}: {reason}")]
    Command {
        /// The addressed entity.
        entity: u32,
        /// Why.
        reason: String,
    },
    /// The rig file could not be loaded.
    #[error(transparent)]
    Rig(#[from] crate::rig::RigError),
    /// The rig has no `[sim]` section.
    #[error("{rig}: no [sim] section: the sim world needs its entities (docs/SIM.md)")]
    NoSim {
        /// The rig file.
        rig: std::path::PathBuf,
    },
    /// The iceoryx2 configuration or node could not be made.
    #[error(transparent)]
    Transport(#[from] ocellus_capture::transport::TransportError),
}

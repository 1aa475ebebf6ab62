//! The Ocellus runtime: iceoryx2 services and the 3-D/command wire types, fusion, tracker,
//! servo runner, sim world, recorder, supervisor, configuration, metrics and the CLI
//! subcommands that the `ocellus` binary dispatches to.

pub mod bench;
pub mod calibrate;
pub mod capture_process;
pub mod demo;
pub mod exit_status;
pub mod flight;
pub mod fusion;
pub mod image_file;
pub mod launch;
pub mod live;
pub mod mask;
pub mod metrics;
pub mod observations;
pub mod offline;
pub mod outputs;
pub mod realtime;
pub mod recorder;
pub mod remote;
pub mod rig;
pub mod servo;
pub mod signals;
pub mod sim;
pub mod summary;
pub mod supervisor;
pub mod tracker;
pub mod wire;

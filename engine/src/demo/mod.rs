//! `ocellus demo`: the embedded default — a synthetic four-camera rig, its scene, and
//! the accuracy report against ground truth.

pub mod accuracy;
pub mod run;
pub mod servo;

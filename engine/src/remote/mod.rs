//! Cameras on other hosts (issue #20, docs/ARCHITECTURE.md): what the fusion host needs to
//! take a remote camera node's detections as its own.
//!
//! * [`sync`]: the node's clock against ours, NTP-style, with the minimum-delay filter.

pub mod sync;

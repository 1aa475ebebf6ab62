//! Test support shared by the workspace's tests and benches (a dev-dependency only):
//!
//! - [`Rng`]: the one seeded test RNG (xorshift64, xorshift64* or the MMIX LCG, whichever
//!   a test was tuned with; uniform, ranges, Gaussian, vectors, shuffles);
//! - [`rig`]: camera factories (a [`Ring`] of cameras looking at a target, a
//!   [`pinhole`](rig::pinhole) at the origin, [`look_at`](rig::look_at));
//! - [`wand`]: the synthetic wand-calibration scene.
//!
//! It depends on ocellus-triangulate (for `CameraModel`). Triangulate's own unit tests
//! (`#[cfg(test)]` in its `src/`) are compiled as a second copy of that crate, whose
//! types are not the ones [`rig`] and [`wand`] return: they use [`rng`] only, which names
//! nothing but std and nalgebra. Integration tests, benches and the crates above
//! triangulate may use it all. Production randomness (RANSAC sampling, simulated sensor
//! noise) stays in the crates that need it.

// Test helpers: a bad fixture is a bug in the test, and panicking is how it is reported.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

pub mod rig;
pub mod rng;
pub mod wand;

pub use rig::Ring;
pub use rng::Rng;

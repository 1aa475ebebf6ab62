//! Test support shared by the workspace's tests and benches (a dev-dependency only):
//!
//! - [`Rng`]: the one seeded test RNG (xorshift64, xorshift64* or the MMIX LCG, whichever
//!   a test was tuned with; uniform, ranges, Gaussian, vectors, shuffles);
//! - [`rig`]: camera factories (a [`Ring`] of cameras looking at a target, a
//!   [`pinhole`](rig::pinhole) at the origin, [`look_at`](rig::look_at));
//! - [`wand`]: the synthetic wand-calibration scene;
//! - [`alloc`]: a counting global allocator for "no allocation per frame" tests;
//! - [`error_chain`]: an error and its sources on one line, as `main` prints them.
//!
//! It depends on ocellus-triangulate (for `CameraModel`). Triangulate's own unit tests
//! (`#[cfg(test)]` in its `src/`) are compiled as a second copy of that crate, whose
//! types are not the ones [`rig`] and [`wand`] return: they use [`rng`] only, which names
//! nothing but std and nalgebra. Integration tests, benches and the crates above
//! triangulate may use it all. Production randomness (RANSAC sampling, simulated sensor
//! noise) stays in the crates that need it.

// Test helpers: a bad fixture is a bug in the test, and panicking is how it is reported.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

pub mod alloc;
pub mod rig;
pub mod rng;
pub mod wand;

pub use rig::Ring;
pub use rng::Rng;

/// `e` and each of its [`source`](std::error::Error::source)s, joined by `": "`: what a
/// user reads (on several lines) when `main` prints the chain, for tests that check an
/// error names its file, field or key.
pub fn error_chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut next = e.source();
    while let Some(s) = next {
        text.push_str(": ");
        text.push_str(&s.to_string());
        next = s.source();
    }
    text
}

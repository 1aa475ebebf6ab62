//! The machine-wide clock of Ocellus: `CLOCK_MONOTONIC` in nanoseconds.
//!
//! `std::time::Instant` reads the same clock on Linux but hides its absolute value, so it
//! cannot be compared across processes; every stamp that crosses a process boundary (frame
//! exposure, publish, receive, stage stamps) is a [`monotonic_ns`] value instead.

use rustix::time::{ClockId, clock_gettime};

/// Nanoseconds of `CLOCK_MONOTONIC` now: the same clock in every process of one machine
/// (time since boot, not counting suspend; never jumps).
pub fn monotonic_ns() -> u64 {
    let t = clock_gettime(ClockId::Monotonic);
    // CLOCK_MONOTONIC is non-negative with 0 ≤ tv_nsec < 1e9; `max(0)` only guards the type.
    let secs = u64::try_from(t.tv_sec.max(0)).unwrap_or(0);
    let nanos = u64::try_from(t.tv_nsec.max(0)).unwrap_or(0);
    secs.saturating_mul(1_000_000_000).saturating_add(nanos)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_and_agrees_with_instant() {
        let a = monotonic_ns();
        let i = std::time::Instant::now();
        std::thread::sleep(std::time::Duration::from_millis(2));
        let b = monotonic_ns();
        let dt = i.elapsed().as_nanos() as u64;
        assert!(b > a);
        // Both read CLOCK_MONOTONIC: the two intervals differ by the reading overhead only.
        assert!((b - a).abs_diff(dt) < 50_000_000, "{} vs {}", b - a, dt);
        assert!(a > 0);
    }
}

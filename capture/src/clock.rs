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

/// A clock a source paces itself by: [`MonotonicClock`] in production, [`ManualClock`] in
/// tests (time advances only when the source sleeps, so pacing logic is deterministic).
pub trait Clock: Send {
    /// Now, ns of CLOCK_MONOTONIC (or the mock's time).
    fn now_ns(&self) -> u64;
    /// Returns at or after `t_ns` (at once if it has passed).
    fn sleep_until_ns(&mut self, t_ns: u64);
}

/// The machine's clock, [`monotonic_ns`], with a sleeping wait.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }

    fn sleep_until_ns(&mut self, t_ns: u64) {
        // `thread::sleep` retries after signals, so it never returns early; it may overshoot
        // by the scheduler's wake-up latency (tens of µs on an idle machine).
        loop {
            let now = monotonic_ns();
            if now >= t_ns {
                return;
            }
            std::thread::sleep(std::time::Duration::from_nanos(t_ns - now));
        }
    }
}

/// A mock clock for tests: `now_ns` is whatever it was set to; sleeping jumps to the wake-up
/// time; [`ManualClock::advance`] simulates work that takes time.
#[derive(Debug, Clone, Copy, Default)]
pub struct ManualClock {
    now_ns: u64,
}

impl ManualClock {
    /// A clock reading `now_ns`.
    pub fn new(now_ns: u64) -> Self {
        ManualClock { now_ns }
    }

    /// Moves time forward by `dt_ns`.
    pub fn advance(&mut self, dt_ns: u64) {
        self.now_ns = self.now_ns.saturating_add(dt_ns);
    }
}

impl Clock for ManualClock {
    fn now_ns(&self) -> u64 {
        self.now_ns
    }

    fn sleep_until_ns(&mut self, t_ns: u64) {
        self.now_ns = self.now_ns.max(t_ns);
    }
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

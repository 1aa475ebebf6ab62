//! The injectable clock: a real monotonic clock for the loop and a simulated one for tests.
//!
//! Time is `u64` nanoseconds on a monotonic clock (see ARCHITECTURE.md, "Time").

use std::cell::Cell;
use std::time::{Duration, Instant};

/// A monotonic clock the loop runner reads and sleeps on.
pub trait Clock {
    /// Current time in nanoseconds. Never decreases.
    fn now_ns(&self) -> u64;
    /// Blocks (or, for a simulated clock, jumps) until `now_ns() >= deadline_ns`.
    fn sleep_until_ns(&self, deadline_ns: u64);
}

/// Real monotonic clock backed by [`std::time::Instant`].
///
/// `now_ns` counts from the moment the clock was created; the engine maps this onto the
/// shared `CLOCK_MONOTONIC` time base once, at start.
#[derive(Debug, Clone, Copy)]
pub struct MonotonicClock {
    origin: Instant,
}

impl MonotonicClock {
    /// A clock whose zero is now.
    pub fn new() -> Self {
        Self {
            origin: Instant::now(),
        }
    }
}

impl Default for MonotonicClock {
    fn default() -> Self {
        Self::new()
    }
}

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        u64::try_from(self.origin.elapsed().as_nanos()).unwrap_or(u64::MAX)
    }

    fn sleep_until_ns(&self, deadline_ns: u64) {
        let now = self.now_ns();
        if deadline_ns > now {
            std::thread::sleep(Duration::from_nanos(deadline_ns - now));
        }
    }
}

/// Simulated clock: time moves only when told, so tests are deterministic.
///
/// `sleep_until_ns` jumps straight to the deadline plus an optional fixed
/// `wake_latency_ns` (to exercise the runner's jitter accounting without real time).
#[derive(Debug, Default)]
pub struct SimClock {
    now_ns: Cell<u64>,
    wake_latency_ns: Cell<u64>,
}

impl SimClock {
    /// A simulated clock starting at `start_ns`.
    pub fn new(start_ns: u64) -> Self {
        Self {
            now_ns: Cell::new(start_ns),
            wake_latency_ns: Cell::new(0),
        }
    }

    /// Moves time forward by `dt_ns` (e.g. to simulate work done inside a tick).
    pub fn advance_ns(&self, dt_ns: u64) {
        self.now_ns.set(self.now_ns.get().saturating_add(dt_ns));
    }

    /// Every later wake-up lands `latency_ns` after its deadline.
    pub fn set_wake_latency_ns(&self, latency_ns: u64) {
        self.wake_latency_ns.set(latency_ns);
    }
}

impl Clock for SimClock {
    fn now_ns(&self) -> u64 {
        self.now_ns.get()
    }

    fn sleep_until_ns(&self, deadline_ns: u64) {
        let target = deadline_ns.saturating_add(self.wake_latency_ns.get());
        if target > self.now_ns.get() {
            self.now_ns.set(target);
        }
    }
}

impl<C: Clock + ?Sized> Clock for &C {
    fn now_ns(&self) -> u64 {
        (**self).now_ns()
    }

    fn sleep_until_ns(&self, deadline_ns: u64) {
        (**self).sleep_until_ns(deadline_ns)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_clock_jumps_to_deadline_and_never_goes_back() {
        let c = SimClock::new(100);
        c.sleep_until_ns(50);
        assert_eq!(c.now_ns(), 100);
        c.sleep_until_ns(1_000);
        assert_eq!(c.now_ns(), 1_000);
        c.set_wake_latency_ns(7);
        c.sleep_until_ns(2_000);
        assert_eq!(c.now_ns(), 2_007);
        c.advance_ns(3);
        assert_eq!(c.now_ns(), 2_010);
    }

    #[test]
    fn monotonic_clock_does_not_decrease() {
        let c = MonotonicClock::new();
        let a = c.now_ns();
        let b = c.now_ns();
        assert!(b >= a);
    }
}

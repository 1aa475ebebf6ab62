//! `CLOCK_MONOTONIC` as a [`Clock`]: the time base of every Ocellus stamp
//! (ARCHITECTURE.md, "Time"), and on Linux literally the time since boot, which is what
//! MAVLink's `time_boot_ms` asks for.

use std::time::Duration;

use crate::clock::Clock;

/// Reads `CLOCK_MONOTONIC` directly (not from a process-local origin like
/// [`MonotonicClock`](crate::clock::MonotonicClock)), so its nanoseconds equal the
/// frame stamps made by the capture processes.
#[derive(Debug, Clone, Copy, Default)]
pub struct BootClock;

impl Clock for BootClock {
    fn now_ns(&self) -> u64 {
        let t = rustix::time::clock_gettime(rustix::time::ClockId::Monotonic);
        let s = u64::try_from(t.tv_sec).unwrap_or(0);
        let ns = u64::try_from(t.tv_nsec).unwrap_or(0);
        s.saturating_mul(1_000_000_000).saturating_add(ns)
    }

    fn sleep_until_ns(&self, deadline_ns: u64) {
        let now = self.now_ns();
        if deadline_ns > now {
            std::thread::sleep(Duration::from_nanos(deadline_ns - now));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn boot_clock_is_monotonic_and_nonzero() {
        let c = BootClock;
        let a = c.now_ns();
        let b = c.now_ns();
        assert!(a > 0 && b >= a);
    }
}

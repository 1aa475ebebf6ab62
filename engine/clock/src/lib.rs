//! The one clock of Ocellus: `u64` nanoseconds of `CLOCK_MONOTONIC` (ARCHITECTURE.md,
//! "Time"), read by capture, fusion and control alike.
//!
//! * [`monotonic_ns`]: the machine's clock now.
//! * [`Clock`]: what a paced component (a frame source, the loop runner, a MAVLink link)
//!   reads and sleeps on, so tests can inject time.
//! * [`MonotonicClock`]: [`monotonic_ns`] as a [`Clock`], for production.
//! * [`ManualClock`]: time moves only when told, for deterministic tests.
//!
//! **One epoch.** Every [`Clock`] reads absolute `CLOCK_MONOTONIC` (time since boot, not
//! counting suspend), the value every process of one machine sees. A frame's exposure
//! stamp, the fusion stage's stamps, the loop runner's deadlines and the watchdog's ages
//! are therefore directly comparable, in one process or across several, and a
//! measurement's age is `now − stamp` with no offset in between. No clock here has its
//! zero at "when it was created": code that needs the time since some start (a loop's
//! first tick, a link's opening) keeps that start stamp and subtracts it:
//!
//! ```
//! use ocellus_clock::{Clock, ManualClock};
//!
//! // A test clock starts wherever the test likes; 12 s after boot here.
//! let clock = ManualClock::new(12_000_000_000);
//! let start_ns = clock.now_ns();
//! clock.sleep_until_ns(start_ns + 20_000_000);
//! let t_s = (clock.now_ns() - start_ns) as f64 * 1e-9;
//! assert!((t_s - 0.02).abs() < 1e-12);
//! ```
//!
//! `std::time::Instant` reads the same clock on Linux but hides its absolute value, so it
//! cannot be compared across processes or with a frame's stamp; that is why stamps are
//! [`monotonic_ns`] values.
//!
//! This crate is a leaf (it depends on no sibling, only on `rustix`), so `ocellus-capture`
//! and `ocellus-control` share it without depending on each other.

use std::cell::Cell;
use std::time::Duration;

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

/// A clock to read and sleep on: [`MonotonicClock`] in production, [`ManualClock`] in
/// tests. Times are ns of absolute `CLOCK_MONOTONIC` (or the mock's idea of it).
///
/// Both methods take `&self`, so one clock can be shared by reference (`&C` is a `Clock`
/// too): a test keeps the [`ManualClock`] and advances it while the loop runner or a
/// link it was lent to reads it. The trait does not require `Send` (a lent
/// `&ManualClock` is not `Send`); a component that must move to another thread, such as a
/// frame source, asks for `C: Clock + Send`.
pub trait Clock {
    /// Now, ns of `CLOCK_MONOTONIC`. Never decreases.
    fn now_ns(&self) -> u64;
    /// Returns once `now_ns() >= deadline_ns` (at once if it has passed); a mock jumps.
    fn sleep_until_ns(&self, deadline_ns: u64);
}

impl<C: Clock + ?Sized> Clock for &C {
    fn now_ns(&self) -> u64 {
        (**self).now_ns()
    }

    fn sleep_until_ns(&self, deadline_ns: u64) {
        (**self).sleep_until_ns(deadline_ns)
    }
}

/// The machine's clock: [`monotonic_ns`] with a sleeping wait.
///
/// Absolute, like every stamp: `now_ns` is time since boot, not since this value was
/// made, so it also serves as MAVLink's `time_boot_ms` source.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&self) -> u64 {
        monotonic_ns()
    }

    fn sleep_until_ns(&self, deadline_ns: u64) {
        // `thread::sleep` retries after signals, and the loop re-checks, so this never
        // returns early; it may overshoot by the scheduler's wake-up latency (tens of µs on
        // an idle machine).
        loop {
            let now = monotonic_ns();
            if now >= deadline_ns {
                return;
            }
            std::thread::sleep(Duration::from_nanos(deadline_ns - now));
        }
    }
}

/// A mock clock for tests: time moves only when told, so pacing logic is deterministic.
///
/// `now_ns` is the start time plus every [`advance_ns`](Self::advance_ns) (work that takes
/// time) and every sleep: [`sleep_until_ns`](Clock::sleep_until_ns) moves time to
/// `max(now, deadline + wake latency)`, the latency being fixed by
/// [`set_wake_latency_ns`](Self::set_wake_latency_ns) (0 by default; set it to exercise
/// jitter accounting). Time never goes back.
///
/// Interior mutability (`Cell`) lets a test advance the clock it has lent by reference; the
/// clock is `Send` but not `Sync` (one thread at a time). It is deliberately not `Clone`:
/// a copy would be a second, diverging time line.
#[derive(Debug, Default)]
pub struct ManualClock {
    now_ns: Cell<u64>,
    wake_latency_ns: Cell<u64>,
}

impl ManualClock {
    /// A clock reading `start_ns`, with no wake latency.
    pub fn new(start_ns: u64) -> Self {
        Self {
            now_ns: Cell::new(start_ns),
            wake_latency_ns: Cell::new(0),
        }
    }

    /// Moves time forward by `dt_ns` (e.g. to simulate work done between two sleeps).
    pub fn advance_ns(&self, dt_ns: u64) {
        self.now_ns.set(self.now_ns.get().saturating_add(dt_ns));
    }

    /// Every later wake-up lands `latency_ns` after its deadline.
    pub fn set_wake_latency_ns(&self, latency_ns: u64) {
        self.wake_latency_ns.set(latency_ns);
    }
}

impl Clock for ManualClock {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn monotonic_and_agrees_with_instant() {
        let a = monotonic_ns();
        let i = std::time::Instant::now();
        std::thread::sleep(Duration::from_millis(2));
        let b = monotonic_ns();
        let dt = i.elapsed().as_nanos() as u64;
        assert!(b > a);
        // Both read CLOCK_MONOTONIC: the two intervals differ by the reading overhead only.
        assert!((b - a).abs_diff(dt) < 50_000_000, "{} vs {}", b - a, dt);
        assert!(a > 0);
    }

    #[test]
    fn monotonic_clock_is_absolute_and_sleeps_until_the_deadline() {
        let before = monotonic_ns();
        let c = MonotonicClock;
        let a = c.now_ns();
        assert!(
            a >= before,
            "the clock reads CLOCK_MONOTONIC, not time since creation"
        );
        // Two values made at different times read the same clock.
        let later = MonotonicClock;
        assert!(later.now_ns() >= a);
        let deadline = a + 2_000_000;
        c.sleep_until_ns(deadline);
        assert!(c.now_ns() >= deadline);
        // A passed deadline returns at once (no sleep is computed from `a − now`).
        c.sleep_until_ns(a);
    }

    #[test]
    fn manual_clock_jumps_to_deadline_and_never_goes_back() {
        let c = ManualClock::new(100);
        c.sleep_until_ns(50);
        assert_eq!(c.now_ns(), 100);
        c.sleep_until_ns(1_000);
        assert_eq!(c.now_ns(), 1_000);
        c.set_wake_latency_ns(7);
        c.sleep_until_ns(2_000);
        assert_eq!(c.now_ns(), 2_007);
        c.advance_ns(3);
        assert_eq!(c.now_ns(), 2_010);
        // A deadline passed by more than the latency: no move.
        c.sleep_until_ns(2_000);
        assert_eq!(c.now_ns(), 2_010);
        // Passed, but the latency reaches beyond now: the wake-up still lands late.
        c.sleep_until_ns(2_005);
        assert_eq!(c.now_ns(), 2_012);
    }

    #[test]
    fn manual_clock_saturates_instead_of_wrapping() {
        let c = ManualClock::new(u64::MAX - 1);
        c.advance_ns(10);
        assert_eq!(c.now_ns(), u64::MAX);
        c.set_wake_latency_ns(10);
        c.sleep_until_ns(u64::MAX - 3);
        assert_eq!(c.now_ns(), u64::MAX);
    }

    #[test]
    fn default_manual_clock_reads_zero() {
        assert_eq!(ManualClock::default().now_ns(), 0);
    }

    #[test]
    fn a_lent_manual_clock_is_advanced_through_the_owner() {
        fn read(c: impl Clock) -> u64 {
            c.now_ns()
        }
        let c = ManualClock::new(5);
        c.advance_ns(10);
        assert_eq!(read(&c), 15);
        let shared: &dyn Clock = &c;
        shared.sleep_until_ns(40);
        assert_eq!(c.now_ns(), 40);
    }

    #[test]
    fn clocks_are_send_where_a_frame_source_needs_it() {
        fn send<T: Send>() {}
        send::<MonotonicClock>();
        send::<ManualClock>();
    }
}

//! Fixed-rate loop runner that measures its own wake-up jitter.
//!
//! Deadlines are absolute (`start + k · period`), so lateness never accumulates into drift.
//! A tick that wakes later than its deadline records the lateness in an HdrHistogram
//! (allocated once, at construction); a loop that overran whole periods skips the missed
//! ticks rather than bursting through them, and counts them.

use hdrhistogram::Histogram;
use ocellus_clock::Clock;

use crate::error::{ControlError, positive};

/// The servo rate of the source system: 50 Hz (0.02 s), from BACKGROUND.md.
pub const DEFAULT_LOOP_RATE_HZ: f64 = 50.0;

/// Largest lateness the histogram resolves exactly: 10 s. Larger values saturate.
const HISTOGRAM_MAX_NS: u64 = 10_000_000_000;

/// Loop-runner configuration.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoopConfig {
    /// Loop rate in Hz. Default [`DEFAULT_LOOP_RATE_HZ`].
    pub rate_hz: f64,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            rate_hz: DEFAULT_LOOP_RATE_HZ,
        }
    }
}

impl LoopConfig {
    /// Checks the rate is finite, positive and at most 1 MHz.
    pub fn validate(&self) -> Result<(), ControlError> {
        positive("LoopConfig", "rate_hz", self.rate_hz)?;
        if self.rate_hz > 1.0e6 {
            return Err(ControlError::InvalidConfig {
                config: "LoopConfig",
                field: "rate_hz",
                value: self.rate_hz,
                reason: "must be <= 1e6 Hz",
            });
        }
        Ok(())
    }
}

/// One wake-up of the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    /// Tick number since start (skipped ticks are counted, so `index · period` is time).
    pub index: u64,
    /// The absolute deadline of this tick, ns.
    pub deadline_ns: u64,
    /// When the loop actually woke, ns.
    pub now_ns: u64,
    /// `now_ns − deadline_ns`.
    pub lateness_ns: u64,
    /// Ticks skipped just before this one because the previous iteration overran.
    pub skipped: u64,
}

/// Wake-up statistics of a [`LoopRunner`].
#[derive(Debug, Clone)]
pub struct JitterStats {
    lateness_ns: Histogram<u64>,
    ticks: u64,
    skipped: u64,
}

impl JitterStats {
    fn new() -> Result<Self, ControlError> {
        // 3 significant figures over 1 ns..10 s: a fixed allocation of a few tens of kB.
        let lateness_ns = Histogram::new_with_bounds(1, HISTOGRAM_MAX_NS, 3).map_err(|_| {
            ControlError::Internal {
                what: "loop-runner lateness histogram bounds",
            }
        })?;
        Ok(Self {
            lateness_ns,
            ticks: 0,
            skipped: 0,
        })
    }

    /// Number of ticks delivered.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    /// Number of ticks skipped because an iteration overran a whole period.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    /// Lateness at quantile `q` in `[0, 1]`, ns (0 when no tick has run).
    pub fn lateness_quantile_ns(&self, q: f64) -> u64 {
        self.lateness_ns.value_at_quantile(q.clamp(0.0, 1.0))
    }

    /// Largest lateness seen, ns.
    pub fn max_lateness_ns(&self) -> u64 {
        self.lateness_ns.max()
    }

    /// Mean lateness, ns.
    pub fn mean_lateness_ns(&self) -> f64 {
        self.lateness_ns.mean()
    }
}

/// Runs a loop at a fixed rate on an injectable [`Clock`].
///
/// ```
/// use ocellus_clock::ManualClock;
/// use ocellus_control::loop_runner::{LoopConfig, LoopRunner};
/// let clock = ManualClock::new(0);
/// let mut runner = LoopRunner::new(&clock, LoopConfig::default()).unwrap();
/// let a = runner.wait_next();
/// let b = runner.wait_next();
/// assert_eq!(b.deadline_ns - a.deadline_ns, 20_000_000); // 50 Hz
/// ```
#[derive(Debug)]
pub struct LoopRunner<C: Clock> {
    clock: C,
    period_ns: u64,
    start_ns: u64,
    next_index: u64,
    stats: JitterStats,
}

impl<C: Clock> LoopRunner<C> {
    /// A runner whose first deadline is the clock's current time.
    pub fn new(clock: C, config: LoopConfig) -> Result<Self, ControlError> {
        config.validate()?;
        // Rounded to whole nanoseconds; 50 Hz is exact.
        let period_ns = (1.0e9 / config.rate_hz).round().max(1.0) as u64;
        let start_ns = clock.now_ns();
        Ok(Self {
            clock,
            period_ns,
            start_ns,
            next_index: 0,
            stats: JitterStats::new()?,
        })
    }

    /// The loop period in seconds (the `dt` to hand to controllers).
    pub fn period_s(&self) -> f64 {
        self.period_ns as f64 * 1.0e-9
    }

    /// The loop period in nanoseconds.
    pub fn period_ns(&self) -> u64 {
        self.period_ns
    }

    /// The clock the runner sleeps on.
    pub fn clock(&self) -> &C {
        &self.clock
    }

    /// Wake-up statistics so far.
    pub fn stats(&self) -> &JitterStats {
        &self.stats
    }

    /// Sleeps until the next deadline and returns the tick. Does not allocate.
    pub fn wait_next(&mut self) -> Tick {
        let deadline = |k: u64| {
            self.start_ns
                .saturating_add(k.saturating_mul(self.period_ns))
        };
        let before = self.clock.now_ns();
        let mut skipped = 0;
        let d = deadline(self.next_index);
        if before >= d.saturating_add(self.period_ns) {
            // The last iteration overran: skip to the latest deadline already passed.
            skipped = (before - d) / self.period_ns;
            self.next_index += skipped;
        }
        let index = self.next_index;
        let deadline_ns = deadline(index);
        self.clock.sleep_until_ns(deadline_ns);
        let now_ns = self.clock.now_ns();
        let lateness_ns = now_ns.saturating_sub(deadline_ns);
        self.stats.lateness_ns.saturating_record(lateness_ns);
        self.stats.ticks += 1;
        self.stats.skipped += skipped;
        self.next_index += 1;
        Tick {
            index,
            deadline_ns,
            now_ns,
            lateness_ns,
            skipped,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ocellus_clock::ManualClock;

    #[test]
    fn default_rate_is_50_hz() {
        let clock = ManualClock::new(1_000);
        let runner = LoopRunner::new(&clock, LoopConfig::default()).unwrap();
        assert_eq!(runner.period_ns(), 20_000_000);
        assert!((runner.period_s() - 0.02).abs() < 1e-15);
    }

    #[test]
    fn rejects_bad_rate() {
        let clock = ManualClock::new(0);
        for r in [0.0, -1.0, f64::NAN, f64::INFINITY, 2.0e6] {
            assert!(LoopRunner::new(&clock, LoopConfig { rate_hz: r }).is_err());
        }
    }

    #[test]
    fn deadlines_are_absolute_and_lateness_is_measured() {
        let clock = ManualClock::new(0);
        clock.set_wake_latency_ns(150_000);
        let mut runner = LoopRunner::new(&clock, LoopConfig { rate_hz: 100.0 }).unwrap();
        for k in 0..10u64 {
            let t = runner.wait_next();
            assert_eq!(t.index, k);
            assert_eq!(t.deadline_ns, k * 10_000_000);
            assert_eq!(t.lateness_ns, 150_000);
            clock.advance_ns(1_000_000); // 1 ms of work
        }
        let s = runner.stats();
        assert_eq!(s.ticks(), 10);
        assert_eq!(s.skipped(), 0);
        let p99 = s.lateness_quantile_ns(0.99);
        assert!((149_000..=151_000).contains(&p99), "p99 {p99}");
    }

    #[test]
    fn overrun_skips_missed_ticks_and_counts_them() {
        let clock = ManualClock::new(0);
        let mut runner = LoopRunner::new(&clock, LoopConfig { rate_hz: 50.0 }).unwrap();
        let t0 = runner.wait_next();
        assert_eq!(t0.index, 0);
        clock.advance_ns(65_000_000); // overran 3 periods and a bit
        let t = runner.wait_next();
        assert_eq!(t.skipped, 2);
        assert_eq!(t.index, 3);
        assert_eq!(t.lateness_ns, 5_000_000);
        let t = runner.wait_next();
        assert_eq!(t.index, 4);
        assert_eq!(t.lateness_ns, 0);
        assert_eq!(runner.stats().skipped(), 2);
    }
}

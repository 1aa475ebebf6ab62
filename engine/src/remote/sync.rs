//! A remote host's clock against ours (issue #20: camera nodes on other hosts). The fusion
//! host asks, the node answers, NTP-style: one exchange gives four stamps, `t1` (we sent,
//! our CLOCK_MONOTONIC), `t2` (the node received, its clock), `t3` (the node replied, its
//! clock), `t4` (we received, ours). Then
//!
//! * offset `θ = ((t2 − t1) + (t3 − t4)) / 2` (node − host), exact when the two directions
//!   took equally long, off by half their difference otherwise;
//! * round trip `δ = (t4 − t1) − (t3 − t2)`, and `|error of θ| ≤ δ / 2` whatever the split.
//!
//! So, like NTP's clock filter, the estimate leans on the exchanges with the shortest
//! round trip: of the last [`WINDOW`] exchanges, the eighth with the shortest `δ` (at
//! least [`MIN_BEST`]) give a first drift by least squares over time, refined from the
//! bounds' envelopes in the window's first and last thirds. Along that drift, every
//! exchange of the window bounds the offset from both sides (`t3 − t4 ≤ θ ≤ t2 − t1`: no
//! message takes negative time); the middle of the tightest bounds is the offset and their
//! half-width its uncertainty, so the fastest request and the fastest reply each count,
//! even when they were not one exchange. A node whose good exchanges suddenly disagree with the line ([`JUMP_AGREEMENT`] in a row, held
//! apart meanwhile so that an outlier pulls nothing) has jumped (restarted, stepped its
//! clock): the estimate starts again from them and the node is not
//! [`settled`](ClockSync::is_settled) until [`SETTLE_EXCHANGES`] exchanges agree again.
//! Exchanges whose stamps cannot be (negative round trip, time running backwards) are
//! refused and counted.

use arrayvec::ArrayVec;

/// Exchanges the estimate spans.
pub const WINDOW: usize = 512;
/// Fewest best exchanges the fit takes.
pub const MIN_BEST: usize = 4;
/// Exchanges after a (re)start before the estimate is trusted.
pub const SETTLE_EXCHANGES: usize = 8;
/// Good exchanges in a row that must disagree with the estimate before it is a jump.
pub const JUMP_AGREEMENT: u32 = 3;
/// A good exchange further than this from the estimate disagrees with it, ns (also at
/// least 4 × the uncertainty).
pub const JUMP_NS: i128 = 1_000_000;

/// One request/reply, its four stamps in ns (`t1`, `t4` on our clock; `t2`, `t3` on the
/// node's).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Exchange {
    /// We sent the request.
    pub t1: u64,
    /// The node received it.
    pub t2: u64,
    /// The node sent its reply.
    pub t3: u64,
    /// We received the reply.
    pub t4: u64,
}

impl Exchange {
    /// Offset `θ` (node − host), ns.
    pub fn offset_ns(&self) -> i128 {
        let (t1, t2, t3, t4) = self.stamps();
        ((t2 - t1) + (t3 - t4)).div_euclid(2)
    }

    /// Round trip `δ` without the node's own time, ns.
    pub fn round_trip_ns(&self) -> i128 {
        let (t1, t2, t3, t4) = self.stamps();
        (t4 - t1) - (t3 - t2)
    }

    fn stamps(&self) -> (i128, i128, i128, i128) {
        (
            i128::from(self.t1),
            i128::from(self.t2),
            i128::from(self.t3),
            i128::from(self.t4),
        )
    }
}

/// Why an exchange was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum BadExchange {
    /// The reply came before the request went, or the node replied before it received.
    #[error("stamps out of order (t1 ≤ t4 and t2 ≤ t3 must hold)")]
    OutOfOrder,
    /// Our clock went backwards between exchanges.
    #[error("our clock went backwards since the last exchange")]
    Backwards,
}

#[derive(Debug, Clone, Copy)]
struct Sample {
    /// Our time at the exchange's middle.
    at_ns: u64,
    offset_ns: i128,
    round_trip_ns: i128,
    /// The offset is at most this (`t2 − t1`: the request took no negative time)…
    hi_ns: i128,
    /// …and at least this (`t3 − t4`: nor did the reply).
    lo_ns: i128,
}

/// The current estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Offset (node − host) at `at_ns`, ns.
    pub offset_ns: i128,
    /// Node clock rate against ours, parts per million (positive: the node's runs fast).
    pub drift_ppm: f64,
    /// Our time the offset is given at.
    pub at_ns: u64,
    /// Bound on the offset's error, ns: half the shortest round trip plus the best
    /// exchanges' RMS scatter about the fit.
    pub uncertainty_ns: f64,
    /// Shortest round trip in the window, ns.
    pub round_trip_ns: i128,
    /// Exchanges in the window.
    pub exchanges: usize,
}

impl Estimate {
    /// The offset at our time `t_ns`.
    pub fn offset_at(&self, t_ns: u64) -> i128 {
        let dt = (i128::from(t_ns) - i128::from(self.at_ns)) as f64;
        self.offset_ns + (dt * self.drift_ppm * 1e-6).round() as i128
    }
}

/// The estimator (see the module docs).
#[derive(Debug, Clone, Default)]
pub struct ClockSync {
    samples: ArrayVec<Sample, WINDOW>,
    since_start: usize,
    estimate: Option<Estimate>,
    pending: ArrayVec<Sample, { JUMP_AGREEMENT as usize }>,
    last_t4: Option<u64>,
    jumps: u64,
    refused: u64,
}

impl ClockSync {
    /// No exchange yet.
    pub fn new() -> Self {
        Self::default()
    }

    /// The estimate, once there is one.
    pub fn estimate(&self) -> Option<Estimate> {
        self.estimate
    }

    /// Whether the estimate can be used: [`SETTLE_EXCHANGES`] since the last (re)start.
    pub fn is_settled(&self) -> bool {
        self.estimate.is_some() && self.since_start >= SETTLE_EXCHANGES
    }

    /// Jumps seen (each restarted the estimate).
    pub fn jumps(&self) -> u64 {
        self.jumps
    }

    /// Exchanges refused.
    pub fn refused(&self) -> u64 {
        self.refused
    }

    /// A node stamp on our clock, if the estimate is settled.
    pub fn to_local(&self, node_ns: u64) -> Option<u64> {
        if !self.is_settled() {
            return None;
        }
        let e = self.estimate?;
        // node = local + offset(local): one step of the fixed point is exact to well
        // under a ns for any drift a clock has.
        let guess = i128::from(node_ns) - e.offset_ns;
        let local = i128::from(node_ns) - e.offset_at(guess.clamp(0, i128::from(u64::MAX)) as u64);
        u64::try_from(local).ok()
    }

    /// Takes one exchange.
    pub fn add(&mut self, x: Exchange) -> Result<(), BadExchange> {
        if x.t4 < x.t1 || x.t3 < x.t2 {
            self.refused += 1;
            return Err(BadExchange::OutOfOrder);
        }
        if self
            .last_t4
            .is_some_and(|t| x.t1 < t.saturating_sub(1_000_000_000))
        {
            self.refused += 1;
            return Err(BadExchange::Backwards);
        }
        self.last_t4 = Some(x.t4);
        let sample = Sample {
            at_ns: x.t1 + (x.t4 - x.t1) / 2,
            offset_ns: x.offset_ns(),
            round_trip_ns: x.round_trip_ns(),
            hi_ns: i128::from(x.t2) - i128::from(x.t1),
            lo_ns: i128::from(x.t3) - i128::from(x.t4),
        };
        if let Some(e) = self.estimate {
            let good = sample.round_trip_ns <= 2 * e.round_trip_ns.max(1);
            let off = (sample.offset_ns - e.offset_at(sample.at_ns)).abs();
            let limit = JUMP_NS.max((4.0 * e.uncertainty_ns) as i128);
            if good && off > limit {
                // Held apart: an outlier must not pull the estimate, a jump must win.
                self.pending.push(sample);
                if self.pending.len() < JUMP_AGREEMENT as usize {
                    return Ok(());
                }
                // The node's clock moved: start again from the exchanges that said so.
                self.jumps += 1;
                self.samples = self.pending.drain(..).collect();
                self.since_start = self.samples.len();
                self.estimate = Some(self.fit());
                return Ok(());
            }
            if good {
                self.pending.clear();
            }
        }
        if self.samples.is_full() {
            self.samples.remove(0);
        }
        self.samples.push(sample);
        self.since_start += 1;
        self.estimate = Some(self.fit());
        Ok(())
    }

    /// The drift from the bounds' envelopes (see [`ClockSync::fit`]), ns per ns, refining
    /// `slope`; `None` while the window spans under 3 s. The tightest upper bound of the
    /// window's first third and of its last third lie one least request delay above the
    /// offset line, the tightest lower bounds one least reply delay below it: the lines
    /// through each pair are the drift to within those delays over two thirds of the
    /// window. Picking along the current estimate (twice) keeps the drift itself from
    /// biasing which exchanges are the tightest.
    fn envelope_slope(&self, mut slope: f64) -> Option<f64> {
        let first = self.samples.first()?.at_ns;
        let last = self.samples.last()?.at_ns;
        let span = last.saturating_sub(first);
        if span < 3_000_000_000 {
            return None;
        }
        let (a_end, b_start) = (first + span / 3, last - span / 3);
        for _ in 0..2 {
            let pick = |late: bool, upper: bool| {
                self.samples
                    .iter()
                    .filter(|s| {
                        if late {
                            s.at_ns >= b_start
                        } else {
                            s.at_ns <= a_end
                        }
                    })
                    .map(|s| {
                        let x = (i128::from(s.at_ns) - i128::from(first)) as f64;
                        let v = if upper { s.hi_ns } else { -s.lo_ns } as f64;
                        let detrended = v - if upper { slope } else { -slope } * x;
                        (x, v, detrended)
                    })
                    .min_by(|p, q| p.2.total_cmp(&q.2))
            };
            let through = |upper: bool| -> Option<f64> {
                let (xa, ya, _) = pick(false, upper)?;
                let (xb, yb, _) = pick(true, upper)?;
                let sign = if upper { 1.0 } else { -1.0 };
                Some(sign * (yb - ya) / (xb - xa))
            };
            slope = (through(true)? + through(false)?) / 2.0;
        }
        Some(slope)
    }

    fn fit(&self) -> Estimate {
        let mut best: ArrayVec<Sample, WINDOW> = self.samples.iter().copied().collect();
        best.sort_unstable_by_key(|s| s.round_trip_ns);
        let n = (best.len() / 8).max(MIN_BEST).min(best.len());
        let best = &best[..n];
        let shortest = best[0].round_trip_ns;
        let t0 = best.iter().map(|s| s.at_ns).min().unwrap_or(0);
        let o0 = best[0].offset_ns;
        let xs = || best.iter().map(|s| (s.at_ns - t0) as f64);
        let ys = || best.iter().map(|s| (s.offset_ns - o0) as f64);
        let k = n as f64;
        let (mx, my) = (xs().sum::<f64>() / k, ys().sum::<f64>() / k);
        let (mut sxx, mut sxy) = (0.0, 0.0);
        for (x, y) in xs().zip(ys()) {
            sxx += (x - mx) * (x - mx);
            sxy += (x - mx) * (y - my);
        }
        // A drift from exchanges less than a second apart is noise: offset only.
        let span = xs().fold(0.0, f64::max);
        let slope = if sxx > 0.0 && span >= 1e9 {
            sxy / sxx
        } else {
            0.0
        };
        // Better than the fit: the envelopes' own slope. In each half of the window the
        // tightest upper bound (fastest request) and lower bound (fastest reply) sit one
        // least delay from the offset line; the line through each half's pair is the drift,
        // to within those least delays over half the window.
        let slope = self.envelope_slope(slope).unwrap_or(slope);
        let intercept = my - slope * mx;
        let scatter = (xs()
            .zip(ys())
            .map(|(x, y)| (y - intercept - slope * x).powi(2))
            .sum::<f64>()
            / k)
            .sqrt();
        // Every exchange bounds the offset from both sides, whatever its delays' split:
        // along the fitted drift, the tightest bounds of the whole window. Their middle is
        // the offset and their half-width its uncertainty — unless they cross (a drift
        // not yet known well enough), when the fit's own intercept stands.
        let (mut hi, mut lo) = (f64::INFINITY, f64::NEG_INFINITY);
        for s in &self.samples {
            let x = (i128::from(s.at_ns) - i128::from(t0)) as f64;
            hi = hi.min((s.hi_ns - o0) as f64 - slope * x);
            lo = lo.max((s.lo_ns - o0) as f64 - slope * x);
        }
        let (offset, uncertainty) = if lo <= hi {
            ((hi + lo) / 2.0, (hi - lo) / 2.0)
        } else if hi.is_finite() && lo.is_finite() {
            // Crossed by a hair of drift error: still the best middle, with the overlap as
            // the uncertainty and the scatter of the best exchanges beside it.
            ((hi + lo) / 2.0, (lo - hi) / 2.0 + scatter)
        } else {
            (intercept, shortest as f64 / 2.0 + scatter)
        };
        Estimate {
            offset_ns: o0 + offset.round() as i128,
            drift_ppm: slope * 1e6,
            at_ns: t0,
            uncertainty_ns: uncertainty,
            round_trip_ns: shortest,
            exchanges: self.samples.len(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use ocellus_testkit::rng::Rng;

    /// A node whose clock reads `offset + (1 + drift) · t` of ours, each way of the link
    /// `base` plus up to `jitter` of uniform delay, the node taking 50 µs to reply.
    struct Link {
        rng: Rng,
        offset_ns: f64,
        drift: f64,
        base_ns: f64,
        jitter_ns: f64,
    }

    impl Link {
        fn node(&self, t: f64) -> u64 {
            (self.offset_ns + t * (1.0 + self.drift)) as u64
        }

        fn exchange(&mut self, t1: u64) -> Exchange {
            let up = self.base_ns + self.rng.uniform() * self.jitter_ns;
            let down = self.base_ns + self.rng.uniform() * self.jitter_ns;
            let at_node = t1 as f64 + up;
            let t2 = self.node(at_node);
            let t3 = self.node(at_node + 50_000.0);
            let t4 = (at_node + 50_000.0 + down) as u64;
            Exchange { t1, t2, t3, t4 }
        }

        fn true_offset(&self, t: u64) -> i128 {
            i128::from(self.node(t as f64)) - i128::from(t)
        }
    }

    #[test]
    fn an_offset_of_1000_s_is_found_through_milliseconds_of_delay_and_jitter() {
        // The case: a node +1000 s ahead (a time namespace), 2 ms each way with
        // 1 ms of jitter each way, 20 ppm of drift; one exchange every 50 ms for 30 s,
        // judged from 10 s on, for eight seeds.
        for seed in 1..=8u64 {
            let mut link = Link {
                rng: Rng::xorshift64_star(seed),
                offset_ns: 1000e9,
                drift: 20e-6,
                base_ns: 2e6,
                jitter_ns: 1e6,
            };
            let mut sync = ClockSync::new();
            let mut worst = 0i128;
            for k in 0..600u64 {
                let t1 = 5_000_000_000 + k * 50_000_000;
                sync.add(link.exchange(t1)).unwrap();
                if k >= 200 {
                    let e = sync.estimate().unwrap();
                    worst = worst.max((e.offset_at(t1) - link.true_offset(t1)).abs());
                }
            }
            assert!(sync.is_settled());
            let e = sync.estimate().unwrap();
            assert!(worst < 50_000, "seed {seed}: offset off by {worst} ns");
            assert!((e.drift_ppm - 20.0).abs() < 5.0, "{e:?}");
            assert!(e.uncertainty_ns < 2.5e6 + 50_000.0, "{e:?}");
            // A node stamp maps back onto our clock.
            let t = 20_000_000_000u64;
            let back = sync.to_local(link.node(t as f64)).unwrap();
            assert!(back.abs_diff(t) < 50_000, "{back} vs {t}");
        }
    }

    #[test]
    fn a_clock_jump_restarts_the_estimate_and_unsettles_the_node() {
        let mut link = Link {
            rng: Rng::xorshift64_star(9),
            offset_ns: 50e9,
            drift: 0.0,
            base_ns: 100_000.0,
            jitter_ns: 50_000.0,
        };
        let mut sync = ClockSync::new();
        let mut t = 1_000_000_000u64;
        for _ in 0..20 {
            sync.add(link.exchange(t)).unwrap();
            t += 10_000_000;
        }
        assert!(sync.is_settled());
        assert!(sync.to_local(link.node(t as f64)).is_some());
        // The node restarts: its clock jumps back 30 s.
        link.offset_ns -= 30e9;
        let mut unsettled = false;
        for _ in 0..20 {
            sync.add(link.exchange(t)).unwrap();
            unsettled |= !sync.is_settled();
            t += 10_000_000;
        }
        assert_eq!(sync.jumps(), 1);
        assert!(unsettled, "the node was never taken out after its jump");
        assert!(sync.is_settled());
        let e = sync.estimate().unwrap();
        assert!(
            (e.offset_at(t) - link.true_offset(t)).abs() < 100_000,
            "{e:?}"
        );
        // Stamps that cannot be are refused, and counted.
        let bad = Exchange {
            t1: t,
            t2: 5,
            t3: 4,
            t4: t + 1,
        };
        assert_eq!(sync.add(bad), Err(BadExchange::OutOfOrder));
        assert_eq!(sync.refused(), 1);
    }

    #[test]
    fn an_unsettled_node_maps_nothing() {
        let mut sync = ClockSync::new();
        assert_eq!(sync.to_local(123), None);
        sync.add(Exchange {
            t1: 10,
            t2: 1_000_010,
            t3: 1_000_020,
            t4: 40,
        })
        .unwrap();
        assert_eq!(sync.estimate().unwrap().offset_ns, 999_990);
        assert_eq!(sync.estimate().unwrap().round_trip_ns, 20);
        assert_eq!(sync.to_local(1_000_100), None);
    }
}

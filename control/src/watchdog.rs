//! Watchdog: the only way to obtain a [`Measurement`] a controller will accept.
//!
//! A [`RawMeasurement`] (from vision, a tracker, a file) goes through
//! [`Watchdog::check`]; it comes back either as a validated [`Measurement`] — fresh, finite,
//! in order — or as a [`SafeAction`]. `Measurement` has no public constructor, so no
//! command can be computed from stale or NaN data. Every rejection is counted; entering
//! and leaving the safe state is logged once at WARN (never per frame).

use nalgebra::Vector3;

use crate::error::{ControlError, positive};

/// A position measurement as it arrives, not yet trusted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RawMeasurement {
    /// Mid-exposure time of the measurement, ns (same clock as the loop).
    pub stamp_ns: u64,
    /// Position, m.
    pub position_m: Vector3<f64>,
    /// Velocity, m/s (from the tracker's filter).
    pub velocity_m_s: Vector3<f64>,
    /// Yaw about world z, rad (0 if the body has none).
    pub yaw_rad: f64,
}

/// A measurement the watchdog has accepted. Only [`Watchdog::check`] makes these.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measurement {
    raw: RawMeasurement,
    age_ns: u64,
}

impl Measurement {
    /// Stamp, ns.
    pub fn stamp_ns(&self) -> u64 {
        self.raw.stamp_ns
    }
    /// Position, m.
    pub fn position_m(&self) -> Vector3<f64> {
        self.raw.position_m
    }
    /// Velocity, m/s.
    pub fn velocity_m_s(&self) -> Vector3<f64> {
        self.raw.velocity_m_s
    }
    /// Yaw, rad.
    pub fn yaw_rad(&self) -> f64 {
        self.raw.yaw_rad
    }
    /// Age when it was checked, ns.
    pub fn age_ns(&self) -> u64 {
        self.age_ns
    }
}

/// What the plant's safe behaviour is when measurements stop being trustworthy.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, rename_all = "snake_case")]
pub enum SafetyPolicy {
    /// Gantry: hold position on the encoders.
    HoldPosition,
    /// Quadrotor: hover on the last estimate, then land after `land_after_s`.
    HoverThenLand {
        /// Seconds of hovering before landing.
        land_after_s: f64,
    },
}

/// The action to take instead of a normal control step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum SafeAction {
    /// Stop and hold where the plant is.
    Hold,
    /// Hover; `last` is the last accepted measurement, if any.
    Hover {
        /// The last good measurement.
        last: Option<Measurement>,
        /// Seconds since the safe state was entered.
        since_s: f64,
    },
    /// Land (the hover timeout expired).
    Land {
        /// Seconds since landing began.
        since_s: f64,
    },
}

/// The watchdog's answer for one loop tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Verdict {
    /// Use this measurement.
    Fresh(Measurement),
    /// Do this instead.
    Safe(SafeAction),
}

/// Why a measurement was refused.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rejection {
    /// Nothing arrived.
    Missing,
    /// A field was NaN or infinite.
    NonFinite,
    /// Older than the bound.
    Stale,
    /// Stamped in the future.
    Future,
    /// Older than a measurement already accepted.
    OutOfOrder,
}

/// Counts of every safety event since start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SafetyCounters {
    /// Ticks with no measurement.
    pub missing: u64,
    /// Measurements with NaN/inf.
    pub non_finite: u64,
    /// Measurements older than the bound.
    pub stale: u64,
    /// Measurements stamped in the future.
    pub future: u64,
    /// Measurements older than one already accepted.
    pub out_of_order: u64,
    /// Times the safe state was entered.
    pub safe_entries: u64,
    /// Times a landing was started.
    pub landings: u64,
    /// Commands clamped by a limit (reported by the controllers' users).
    pub commands_limited: u64,
}

impl SafetyCounters {
    /// Total number of refused measurements.
    pub fn rejections(&self) -> u64 {
        self.missing + self.non_finite + self.stale + self.future + self.out_of_order
    }
}

/// Watchdog configuration.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WatchdogConfig {
    /// Largest accepted measurement age, ns. Default 60 ms: 3 frame periods at 50 Hz.
    pub max_age_ns: u64,
    /// What to do when refusing.
    pub policy: SafetyPolicy,
}

impl Default for WatchdogConfig {
    fn default() -> Self {
        Self {
            max_age_ns: 3 * 20_000_000,
            policy: SafetyPolicy::HoldPosition,
        }
    }
}

impl WatchdogConfig {
    /// Checks the bound is positive and the land timeout valid.
    pub fn validate(&self) -> Result<(), ControlError> {
        positive("WatchdogConfig", "max_age_ns", self.max_age_ns as f64)?;
        if let SafetyPolicy::HoverThenLand { land_after_s } = self.policy {
            crate::error::non_negative("WatchdogConfig", "policy.land_after_s", land_after_s)?;
        }
        Ok(())
    }
}

/// Validates measurements and decides the safe action.
#[derive(Debug, Clone)]
pub struct Watchdog {
    cfg: WatchdogConfig,
    last: Option<Measurement>,
    unsafe_since_ns: Option<u64>,
    landing: bool,
    counters: SafetyCounters,
}

impl Watchdog {
    /// A watchdog; until the first good measurement arrives it answers with the safe action.
    pub fn new(cfg: WatchdogConfig) -> Result<Self, ControlError> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            last: None,
            unsafe_since_ns: None,
            landing: false,
            counters: SafetyCounters::default(),
        })
    }

    /// Safety counters so far.
    pub fn counters(&self) -> &SafetyCounters {
        &self.counters
    }

    /// Records that a controller clamped a command (counted with the safety events).
    pub fn record_command_limited(&mut self) {
        self.counters.commands_limited += 1;
    }

    fn classify(&self, now_ns: u64, m: Option<&RawMeasurement>) -> Result<Measurement, Rejection> {
        let m = m.ok_or(Rejection::Missing)?;
        let finite = m
            .position_m
            .iter()
            .chain(m.velocity_m_s.iter())
            .all(|x| x.is_finite())
            && m.yaw_rad.is_finite();
        if !finite {
            return Err(Rejection::NonFinite);
        }
        if m.stamp_ns > now_ns {
            return Err(Rejection::Future);
        }
        if self.last.is_some_and(|l| m.stamp_ns < l.stamp_ns()) {
            return Err(Rejection::OutOfOrder);
        }
        let age_ns = now_ns - m.stamp_ns;
        if age_ns > self.cfg.max_age_ns {
            return Err(Rejection::Stale);
        }
        Ok(Measurement { raw: *m, age_ns })
    }

    /// Checks the newest measurement (or `None` if none arrived) at loop time `now_ns`.
    /// Re-using the same measurement on several ticks is fine while it is young enough.
    pub fn check(&mut self, now_ns: u64, m: Option<&RawMeasurement>) -> Verdict {
        match self.classify(now_ns, m) {
            Ok(good) => {
                if self.unsafe_since_ns.take().is_some() {
                    tracing::warn!(
                        age_ns = good.age_ns,
                        "watchdog: measurements fresh again, leaving safe state"
                    );
                }
                self.landing = false;
                self.last = Some(good);
                Verdict::Fresh(good)
            }
            Err(why) => {
                let c = &mut self.counters;
                match why {
                    Rejection::Missing => c.missing += 1,
                    Rejection::NonFinite => c.non_finite += 1,
                    Rejection::Stale => c.stale += 1,
                    Rejection::Future => c.future += 1,
                    Rejection::OutOfOrder => c.out_of_order += 1,
                }
                let since = *self.unsafe_since_ns.get_or_insert_with(|| {
                    c.safe_entries += 1;
                    tracing::warn!(reason = ?why, "watchdog: refusing measurement, entering safe state");
                    now_ns
                });
                let since_s = (now_ns - since) as f64 * 1e-9;
                Verdict::Safe(match self.cfg.policy {
                    SafetyPolicy::HoldPosition => SafeAction::Hold,
                    SafetyPolicy::HoverThenLand { land_after_s } if since_s < land_after_s => {
                        SafeAction::Hover {
                            last: self.last,
                            since_s,
                        }
                    }
                    SafetyPolicy::HoverThenLand { land_after_s } => {
                        if !self.landing {
                            self.landing = true;
                            self.counters.landings += 1;
                            tracing::warn!(after_s = since_s, "watchdog: hover timeout, landing");
                        }
                        SafeAction::Land {
                            since_s: since_s - land_after_s,
                        }
                    }
                })
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn raw(stamp_ns: u64) -> RawMeasurement {
        RawMeasurement {
            stamp_ns,
            position_m: Vector3::new(1.0, 2.0, 3.0),
            velocity_m_s: Vector3::zeros(),
            yaw_rad: 0.0,
        }
    }

    #[test]
    fn accepts_fresh_refuses_stale_nan_future_out_of_order_missing() {
        let mut w = Watchdog::new(WatchdogConfig::default()).unwrap();
        let ms = 1_000_000;
        assert!(matches!(
            w.check(100 * ms, Some(&raw(90 * ms))),
            Verdict::Fresh(_)
        ));
        // 61 ms old: stale (bound 60 ms)
        assert_eq!(
            w.check(200 * ms, Some(&raw(139 * ms))),
            Verdict::Safe(SafeAction::Hold)
        );
        // exactly 60 ms: accepted
        assert!(matches!(
            w.check(200 * ms, Some(&raw(140 * ms))),
            Verdict::Fresh(_)
        ));
        let mut nan = raw(200 * ms);
        nan.position_m.x = f64::NAN;
        assert_eq!(
            w.check(201 * ms, Some(&nan)),
            Verdict::Safe(SafeAction::Hold)
        );
        let mut inf = raw(200 * ms);
        inf.yaw_rad = f64::INFINITY;
        assert_eq!(
            w.check(201 * ms, Some(&inf)),
            Verdict::Safe(SafeAction::Hold)
        );
        assert_eq!(
            w.check(201 * ms, Some(&raw(202 * ms))),
            Verdict::Safe(SafeAction::Hold)
        );
        assert_eq!(
            w.check(201 * ms, Some(&raw(139 * ms))),
            Verdict::Safe(SafeAction::Hold)
        );
        assert_eq!(w.check(201 * ms, None), Verdict::Safe(SafeAction::Hold));
        let c = *w.counters();
        assert_eq!(
            (c.stale, c.non_finite, c.future, c.out_of_order, c.missing),
            (1, 2, 1, 1, 1)
        );
        assert_eq!(c.rejections(), 6);
        // Two separate entries into the safe state (one before the good 140 ms sample).
        assert_eq!(c.safe_entries, 2);
    }

    #[test]
    fn hover_then_land_after_timeout() {
        let cfg = WatchdogConfig {
            policy: SafetyPolicy::HoverThenLand { land_after_s: 2.0 },
            ..WatchdogConfig::default()
        };
        let mut w = Watchdog::new(cfg).unwrap();
        let s = 1_000_000_000;
        let good = match w.check(s, Some(&raw(s))) {
            Verdict::Fresh(m) => m,
            v => panic!("{v:?}"),
        };
        assert_eq!(good.position_m(), Vector3::new(1.0, 2.0, 3.0));
        match w.check(2 * s, None) {
            Verdict::Safe(SafeAction::Hover { last, since_s }) => {
                assert_eq!(last, Some(good));
                assert_eq!(since_s, 0.0);
            }
            v => panic!("{v:?}"),
        }
        assert!(matches!(
            w.check(3 * s, None),
            Verdict::Safe(SafeAction::Hover { .. })
        ));
        assert!(matches!(
            w.check(4 * s, None),
            Verdict::Safe(SafeAction::Land { .. })
        ));
        assert!(matches!(
            w.check(5 * s, None),
            Verdict::Safe(SafeAction::Land { .. })
        ));
        assert_eq!(w.counters().landings, 1);
        assert_eq!(w.counters().safe_entries, 1);
        assert!(matches!(
            w.check(6 * s, Some(&raw(6 * s))),
            Verdict::Fresh(_)
        ));
    }

    #[test]
    fn starts_safe_until_first_measurement() {
        let mut w = Watchdog::new(WatchdogConfig::default()).unwrap();
        assert_eq!(w.check(0, None), Verdict::Safe(SafeAction::Hold));
        assert!(
            Watchdog::new(WatchdogConfig {
                max_age_ns: 0,
                ..WatchdogConfig::default()
            })
            .is_err()
        );
    }
}

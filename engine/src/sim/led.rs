//! [`LedEntity`]: a marker of the sim world that switches on and off at known times (the
//! light `ocellus bench latency` measures the delay from; docs/LATENCY.md).
//!
//! The schedule is a pure function of the world's start and [`LedSettings`], so a test
//! can compute it; what the cameras see is the world's published states, so the onset
//! that counts is the stamp of the first published state in which the LED is on (the
//! synthetic cameras take a marker's colour from the state at or before each sample
//! instant: they see it lit from exactly that stamp on). The entity's truth reports that
//! stamp:
//!
//! `EntityTruth::extra` of an LED: `[0]` 1 while on, else 0; `[1]` the stamp of the
//! latest pulse's first lit state, ns (0 before the first pulse); `[2]` that pulse's
//! number `k`; `[3]` the stamp its light went off again, ns (0 while on or before).

use std::cell::Cell;

use crate::rig::sim::LedSettings;
use crate::sim::SimError;
use crate::sim::world::{ENTITY_LED, SimEntity};
use crate::wire::sim::{
    EntityTruth, SIM_COLOUR_OFF, SIM_COLOUR_WHITE, SimCommandMessage, SimMarker,
};

/// `u_k` of pulse `k`: splitmix64 of `k` and the seed, in [0, 1).
fn unit(seed: u64, k: u64) -> f64 {
    let mut z = seed
        .wrapping_mul(0x9E37_79B9_7F4A_7C15)
        .wrapping_add(k.wrapping_mul(0xBF58_476D_1CE4_E5B9));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^= z >> 31;
    (z >> 11) as f64 / (1u64 << 53) as f64
}

/// When pulse `k ≥ 1` of `s` switches on and off, ns after the world's start.
pub fn pulse_ns(s: &LedSettings, k: u64) -> (u64, u64) {
    let on = (k as f64 * s.interval_s + unit(s.seed, k) * s.jitter_s) * 1e9;
    (on as u64, (on + s.on_s * 1e9) as u64)
}

/// The pulse `t_ns` after the world's start falls in, and whether the LED is on then.
pub fn state_at(s: &LedSettings, t_ns: u64) -> (u64, bool) {
    let k = (t_ns as f64 * 1e-9 / s.interval_s).floor() as u64;
    if k == 0 {
        return (0, false);
    }
    let (on, off) = pulse_ns(s, k);
    (k, t_ns >= on && t_ns < off)
}

/// A blinking marker.
#[derive(Debug)]
pub struct LedEntity {
    settings: LedSettings,
    start_ns: u64,
    t_ns: u64,
    pulse: u64,
    on: bool,
    /// The pulse whose onset stamp is `onset_ns` (set by the first `truth` while on).
    reported_pulse: Cell<u64>,
    onset_ns: Cell<u64>,
    off_ns: Cell<u64>,
}

impl LedEntity {
    /// An LED whose schedule starts at `start_ns` (the world's start).
    pub fn new(settings: &LedSettings, start_ns: u64) -> Self {
        LedEntity {
            settings: *settings,
            start_ns,
            t_ns: start_ns,
            pulse: 0,
            on: false,
            reported_pulse: Cell::new(0),
            onset_ns: Cell::new(0),
            off_ns: Cell::new(0),
        }
    }
}

impl SimEntity for LedEntity {
    fn kind(&self) -> u32 {
        ENTITY_LED
    }

    fn apply(&mut self, _now_ns: u64, command: &SimCommandMessage) -> Result<(), SimError> {
        Err(SimError::Command {
            entity: command.entity,
            reason: format!("an LED takes no commands (kind {})", command.kind),
        })
    }

    fn step(&mut self, t_ns: u64, _dt_s: f64) {
        self.t_ns = t_ns;
        let (pulse, on) = state_at(&self.settings, t_ns.saturating_sub(self.start_ns));
        self.pulse = pulse;
        self.on = on;
    }

    fn markers(&self, index: u32, out: &mut dyn FnMut(SimMarker)) {
        out(SimMarker {
            position_m: self.settings.position_m,
            radius_m: self.settings.radius_m,
            entity: index,
            colour: if self.on {
                SIM_COLOUR_WHITE
            } else {
                SIM_COLOUR_OFF
            },
        });
    }

    fn truth(&self, out: &mut EntityTruth) {
        // Called once per published state, right after the step that ends at its stamp.
        if self.on && self.reported_pulse.get() != self.pulse {
            self.reported_pulse.set(self.pulse);
            self.onset_ns.set(self.t_ns);
            self.off_ns.set(0);
        } else if !self.on && self.reported_pulse.get() != 0 && self.off_ns.get() == 0 {
            self.off_ns.set(self.t_ns);
        }
        out.kind = ENTITY_LED;
        out.position_m = self.settings.position_m;
        out.quaternion_wxyz = [1.0, 0.0, 0.0, 0.0];
        out.extra[0] = if self.on { 1.0 } else { 0.0 };
        out.extra[1] = self.onset_ns.get() as f64;
        out.extra[2] = self.reported_pulse.get() as f64;
        out.extra[3] = self.off_ns.get() as f64;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pulses_follow_the_schedule_and_spread_over_the_trigger_phase() {
        let s = LedSettings::at([0.0, 0.0, 1.0]);
        assert!(s.validate().is_ok());
        let mut phases = Vec::new();
        for k in 1..200 {
            let (on, off) = pulse_ns(&s, k);
            let window = (k as f64 * s.interval_s * 1e9) as u64;
            assert!(on >= window && on <= window + (s.jitter_s * 1e9) as u64);
            assert_eq!(off - on, (s.on_s * 1e9) as u64);
            assert_eq!(state_at(&s, on), (k, true));
            assert_eq!(state_at(&s, on - 1), (k, false));
            assert_eq!(state_at(&s, off), (k, false));
            phases.push((on % 10_000_000) as f64 / 1e7);
        }
        // The onsets' phase within a 10 ms trigger period is spread out, not one value.
        let mean = phases.iter().sum::<f64>() / phases.len() as f64;
        assert!((mean - 0.5).abs() < 0.1, "{mean}");
        assert!(phases.iter().any(|&p| p < 0.2) && phases.iter().any(|&p| p > 0.8));
    }

    #[test]
    fn the_truth_carries_the_first_lit_stamp() {
        let s = LedSettings::at([0.0, 0.0, 1.0]);
        let start = 1_000_000_000;
        let mut led = LedEntity::new(&s, start);
        let (on1, off1) = pulse_ns(&s, 1);
        let mut truth = EntityTruth::default();
        let mut first_lit = None;
        let mut t = start;
        // A world at 1 kHz: states every ms.
        while t < start + off1 + 5_000_000 {
            led.step(t, 0.001);
            led.truth(&mut truth);
            if truth.extra[0] == 1.0 && first_lit.is_none() {
                first_lit = Some(t);
            }
            t += 1_000_000;
        }
        let first_lit = first_lit.unwrap();
        assert!(first_lit >= start + on1 && first_lit < start + on1 + 1_000_000);
        assert_eq!(truth.extra[1], first_lit as f64);
        assert_eq!(truth.extra[2], 1.0);
        assert_eq!(truth.extra[0], 0.0);
        let off = truth.extra[3] as u64;
        assert!(off >= start + off1 && off < start + off1 + 1_000_000);
        let mut marker = None;
        led.markers(3, &mut |m| marker = Some(m));
        assert_eq!(marker.unwrap().colour, SIM_COLOUR_OFF);
    }

    #[test]
    fn bad_schedules_name_the_field() {
        let ok = LedSettings::at([0.0, 0.0, 1.0]);
        for (s, field) in [
            (LedSettings { on_s: 0.4, ..ok }, "on_s"),
            (
                LedSettings {
                    jitter_s: 0.4,
                    ..ok
                },
                "jitter_s",
            ),
            (
                LedSettings {
                    interval_s: 0.0,
                    ..ok
                },
                "interval_s",
            ),
            (
                LedSettings {
                    position_m: [f64::NAN, 0.0, 0.0],
                    ..ok
                },
                "position_m",
            ),
        ] {
            assert_eq!(s.validate().unwrap_err().0, field);
        }
    }
}

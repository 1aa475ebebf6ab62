//! The `Plant` trait: a simulated physical system advanced under a held command.
//!
//! Plants integrate with their own fixed internal step (1 kHz for the gantry, ≥ 500 Hz
//! RK4 for the quadrotor) regardless of how often the controller calls them: a
//! 50 Hz controller calls `advance(cmd, 0.02)` and the plant takes 20 or more internal
//! steps with the command held (zero-order hold, as a real drive would see it).

/// A simulated plant.
pub trait Plant {
    /// What the plant is driven with.
    type Command;

    /// Integrates forward by `duration_s` with `command` held constant. Time that does
    /// not fill a whole internal step is carried over to the next call, so simulated
    /// time never drifts. Non-finite or negative durations do nothing.
    fn advance(&mut self, command: &Self::Command, duration_s: f64);

    /// Simulated time since the plant was created, s (a whole number of internal steps).
    fn time_s(&self) -> f64;
}

/// Splits `pending + duration` into whole internal steps of `step_s`, keeping the rest.
///
/// Returns the number of steps to take now. A tolerance of 1e-9 steps absorbs rounding
/// so that `0.02 / 0.001` gives 20 steps, not 19.
pub(crate) fn take_steps(pending_s: &mut f64, duration_s: f64, step_s: f64) -> u64 {
    if !(duration_s.is_finite() && duration_s > 0.0) {
        return 0;
    }
    let total = *pending_s + duration_s;
    let n = (total / step_s + 1e-9).floor().max(0.0);
    *pending_s = (total - n * step_s).max(0.0);
    n as u64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_are_whole_and_remainder_carries() {
        let mut pending = 0.0;
        assert_eq!(take_steps(&mut pending, 0.02, 0.001), 20);
        assert!(pending.abs() < 1e-9);
        assert_eq!(take_steps(&mut pending, 0.0015, 0.001), 1);
        assert_eq!(take_steps(&mut pending, 0.0015, 0.001), 2);
        assert!(pending.abs() < 1e-9);
        assert_eq!(take_steps(&mut pending, f64::NAN, 0.001), 0);
        assert_eq!(take_steps(&mut pending, -1.0, 0.001), 0);
    }
}

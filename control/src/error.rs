//! The crate's error type.
//!
//! Errors are for bad configuration and bad input found at start-up; the loop path
//! itself does not fail — stale or non-finite data becomes a
//! [`SafeAction`](crate::watchdog::SafeAction), not an error.

/// Everything that can go wrong when building controllers, plants and trajectories.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    /// A configuration field has a value outside its valid range.
    #[error("invalid config: {config}.{field} = {value} ({reason})")]
    InvalidConfig {
        /// The config struct, e.g. `PidConfig`.
        config: &'static str,
        /// The offending field.
        field: &'static str,
        /// The value that was given.
        value: f64,
        /// What the valid range is.
        reason: &'static str,
    },
    /// A trajectory was given too few points (waypoints need at least one).
    #[error("trajectory {trajectory}: needs at least {min} points, got {got}")]
    TooFewPoints {
        /// The trajectory kind.
        trajectory: &'static str,
        /// Minimum number of points.
        min: usize,
        /// Number of points given.
        got: usize,
    },
    /// The mixer's allocation matrix cannot be inverted (degenerate rotor geometry).
    #[error("mixer: allocation matrix is singular (rotor geometry or constants degenerate)")]
    SingularMixer,
    /// A construction step that cannot fail with valid constants did fail.
    #[error("internal error: {what}")]
    Internal {
        /// What failed.
        what: &'static str,
    },
}

/// Checks that `value` is finite and strictly positive.
pub(crate) fn positive(
    config: &'static str,
    field: &'static str,
    value: f64,
) -> Result<(), ControlError> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(ControlError::InvalidConfig {
            config,
            field,
            value,
            reason: "must be finite and > 0",
        })
    }
}

/// Checks that `value` is finite and non-negative.
pub(crate) fn non_negative(
    config: &'static str,
    field: &'static str,
    value: f64,
) -> Result<(), ControlError> {
    if value.is_finite() && value >= 0.0 {
        Ok(())
    } else {
        Err(ControlError::InvalidConfig {
            config,
            field,
            value,
            reason: "must be finite and >= 0",
        })
    }
}

/// Checks that `value` is finite.
pub(crate) fn finite(
    config: &'static str,
    field: &'static str,
    value: f64,
) -> Result<(), ControlError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(ControlError::InvalidConfig {
            config,
            field,
            value,
            reason: "must be finite",
        })
    }
}

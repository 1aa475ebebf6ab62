//! The MAVLink interface's error type.

use std::sync::Arc;

/// Everything that can go wrong on a MAVLink link. Every variant names the endpoint or
/// the message field involved.
#[derive(Debug, thiserror::Error)]
pub enum MavlinkError {
    /// An endpoint string could not be parsed.
    #[error(
        "MAVLink endpoint {given:?}: {reason} (expected udpout:HOST:PORT, udpin:HOST:PORT or serial:PATH:BAUD)"
    )]
    Endpoint {
        /// The string that was given.
        given: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A configuration value is outside its valid range.
    #[error("invalid MAVLink config: {config}.{field} = {value} ({reason})")]
    Config {
        /// The config struct.
        config: &'static str,
        /// The offending field.
        field: &'static str,
        /// The value given, formatted.
        value: String,
        /// The valid range.
        reason: &'static str,
    },
    /// A received message carries a value the receiver does not act on.
    #[error("MAVLink {message} refused: {field} = {value} ({reason})")]
    Refused {
        /// The message.
        message: &'static str,
        /// The offending field.
        field: &'static str,
        /// The value received, formatted.
        value: String,
        /// Why it is refused.
        reason: &'static str,
    },
    /// The socket or serial port could not be opened.
    #[error("MAVLink {endpoint}: cannot open: {source}")]
    Open {
        /// The endpoint, as given.
        endpoint: Arc<str>,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Writing a frame failed.
    #[error("MAVLink {endpoint}: sending {message} failed: {source}")]
    Send {
        /// The endpoint.
        endpoint: Arc<str>,
        /// The message being sent.
        message: &'static str,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Reading from the link failed (not merely "nothing to read").
    #[error("MAVLink {endpoint}: receive failed: {source}")]
    Receive {
        /// The endpoint.
        endpoint: Arc<str>,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A `udpin:` link has not heard from the vehicle yet, so it has nowhere to send.
    #[error(
        "MAVLink {endpoint}: no peer yet — a udpin link replies to the vehicle's first datagram; nothing was sent"
    )]
    NoPeer {
        /// The endpoint.
        endpoint: Arc<str>,
    },
    /// An input value is NaN or infinite; the message was not sent.
    #[error("{message}: {field} = {value} is not finite; nothing was sent")]
    NonFinite {
        /// The message that would have carried it.
        message: &'static str,
        /// The input field.
        field: &'static str,
        /// The value.
        value: f64,
    },
    /// A SET_ATTITUDE_TARGET needs the vehicle's current heading, and none is known.
    #[error("SET_ATTITUDE_TARGET: current yaw unknown ({why}); nothing was sent")]
    YawUnknown {
        /// Where the yaw was expected to come from.
        why: &'static str,
    },
}

/// Checks that `value` is finite, naming `message` and `field` otherwise.
pub(crate) fn check_finite(
    message: &'static str,
    field: &'static str,
    value: f64,
) -> Result<(), MavlinkError> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(MavlinkError::NonFinite {
            message,
            field,
            value,
        })
    }
}

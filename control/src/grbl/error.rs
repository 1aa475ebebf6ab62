//! Errors of the GRBL interface. Each names the port and, where there is one, Grbl's code
//! and its meaning.

use super::status::{alarm_meaning, error_meaning};

/// Everything that can go wrong talking to Grbl.
#[derive(Debug, thiserror::Error)]
pub enum GrblError {
    /// The serial port could not be opened or configured.
    #[error("grbl {port}: cannot open: {source}")]
    Open {
        /// Device path.
        port: String,
        /// Why.
        source: serialport::Error,
    },
    /// Reading or writing the port failed.
    #[error("grbl {port}: I/O error while {doing}: {source}")]
    Io {
        /// Device path.
        port: String,
        /// What we were doing.
        doing: &'static str,
        /// Why.
        source: std::io::Error,
    },
    /// Grbl did not answer in time.
    #[error(
        "grbl {port}: no {waiting_for} within {after_ms} ms (is it Grbl 1.1, at this baud rate?)"
    )]
    Timeout {
        /// Device path.
        port: String,
        /// What we waited for.
        waiting_for: &'static str,
        /// How long, ms.
        after_ms: u64,
    },
    /// Grbl rejected a line with `error:N`.
    #[error("grbl {port}: line {line:?} rejected with error:{code} ({})", error_meaning(*.code))]
    Rejected {
        /// Device path.
        port: String,
        /// The line we sent (without its newline).
        line: String,
        /// Grbl's error code.
        code: u8,
    },
    /// Grbl raised `ALARM:N`; G-code is locked out until unlocked (`$X`) or reset.
    #[error("grbl {port}: ALARM:{code} ({}); unlock ($X) or reset before moving", alarm_meaning(*.code))]
    Alarm {
        /// Device path.
        port: String,
        /// Grbl's alarm code.
        code: u8,
    },
    /// Grbl is in its alarm state (seen in a status report or a lock-out message).
    #[error("grbl {port}: in alarm state; unlock ($X) or reset before moving")]
    Locked {
        /// Device path.
        port: String,
    },
    /// Grbl reset itself (its welcome banner arrived) while lines were unanswered.
    #[error("grbl {port}: unexpected reset (welcome banner) with {pending} line(s) unanswered")]
    UnexpectedReset {
        /// Device path.
        port: String,
        /// Lines lost.
        pending: usize,
    },
    /// A line from Grbl could not be parsed.
    #[error("grbl: cannot parse {line:?}: {reason}")]
    Malformed {
        /// The line.
        line: String,
        /// Why.
        reason: &'static str,
    },
    /// A command was refused before sending (non-finite, too large, …).
    #[error("grbl {port}: command refused: {field} = {value} ({reason})")]
    BadCommand {
        /// Device path.
        port: String,
        /// The field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// Why.
        reason: &'static str,
    },
    /// A configuration field is out of range.
    #[error("GrblConfig.{field} = {value} ({reason})")]
    Config {
        /// The field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// The valid range.
        reason: &'static str,
    },
}

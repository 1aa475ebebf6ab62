//! Exit statuses of the Ocellus commands beyond 0 (success) and 1 (the command failed;
//! clap uses 2 for a usage error).

/// A run finished but its recording is incomplete: a writer (the session's detections,
/// or a camera's frames) stopped on an I/O error such as a full disk. Tracking went on
/// and the summary was written; the recording holds what was written before the error.
pub const RECORDING_INCOMPLETE: u8 = 3;

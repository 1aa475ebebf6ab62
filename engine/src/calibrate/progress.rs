//! How a calibration command reports its progress: the library calls a [`ProgressSink`]
//! (the `ocellus` binary draws it as a progress bar on stderr); [`NoProgress`] ignores it.

/// Receives the progress of a long calibration step (reading a recording, detecting a
/// target in every image).
pub trait ProgressSink {
    /// `done` of `total` units (the total may change between calls).
    fn set(&self, done: u64, total: u64);
    /// What is being done (e.g. a running tally of the samples collected).
    fn message(&self, what: &str);
    /// The step is over.
    fn finish(&self);
}

/// A [`ProgressSink`] that ignores everything.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoProgress;

impl ProgressSink for NoProgress {
    fn set(&self, _done: u64, _total: u64) {}
    fn message(&self, _what: &str) {}
    fn finish(&self) {}
}

//! A progress bar on stderr for the calibration commands (hidden when stderr is not a
//! terminal, so logs and tests see only the reports).

use indicatif::{ProgressBar, ProgressStyle};

/// Bar template: what is being done, the bar, position/length and the time left.
const TEMPLATE: &str = "{msg} [{bar:40}] {pos}/{len} ({eta})";

/// A progress bar whose length is learnt on the first update.
#[derive(Debug)]
pub struct Progress {
    bar: ProgressBar,
}

impl Progress {
    /// A bar labelled `what`.
    pub fn new(what: &str) -> Self {
        let bar = ProgressBar::new(0);
        if let Ok(style) = ProgressStyle::with_template(TEMPLATE) {
            bar.set_style(style.progress_chars("=> "));
        }
        bar.set_message(what.to_owned());
        Progress { bar }
    }

    /// `done` of `total` units.
    pub fn set(&self, done: u64, total: u64) {
        if self.bar.length() != Some(total) {
            self.bar.set_length(total);
        }
        self.bar.set_position(done);
    }

    /// Replaces the label (e.g. with a running tally).
    pub fn message(&self, what: &str) {
        self.bar.set_message(what.to_owned());
    }

    /// Removes the bar.
    pub fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

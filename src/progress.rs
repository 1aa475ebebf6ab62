//! The progress bar of the calibration commands on stderr (hidden when stderr is not a
//! terminal, so logs and tests see only the reports).

use indicatif::{ProgressBar, ProgressStyle};
use ocellus_engine::calibrate::ProgressSink;

/// Bar template: what is being done, the bar, position/length and the time left.
const TEMPLATE: &str = "{msg} [{bar:40}] {pos}/{len} ({eta})";

/// A progress bar whose label and length are learnt from the library's updates.
#[derive(Debug)]
pub struct Bar {
    bar: ProgressBar,
}

impl Bar {
    /// An empty bar on stderr (drawn on the first update).
    pub fn stderr() -> Self {
        let bar = ProgressBar::new(0);
        if let Ok(style) = ProgressStyle::with_template(TEMPLATE) {
            bar.set_style(style.progress_chars("=> "));
        }
        Bar { bar }
    }
}

impl ProgressSink for Bar {
    fn set(&self, done: u64, total: u64) {
        if self.bar.length() != Some(total) {
            self.bar.set_length(total);
        }
        self.bar.set_position(done);
    }

    fn message(&self, what: &str) {
        self.bar.set_message(what.to_owned());
    }

    fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

impl Drop for Bar {
    fn drop(&mut self) {
        // A step that failed half-way leaves no bar behind its error message.
        if !self.bar.is_finished() {
            self.bar.finish_and_clear();
        }
    }
}

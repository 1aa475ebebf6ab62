//! The fake Grbl 1.1 on a pseudo-terminal (`tests/python/fake_grbl.py`), started for a
//! test: its pty path and its event log.

use std::io::{BufRead, BufReader};
use std::process::Child;
use std::sync::mpsc;
use std::time::Duration;

use serde_json::Value;

/// A running fake Grbl.
pub struct FakeGrbl {
    /// The fake's process.
    pub child: Child,
    /// Its pseudo-terminal, for `Grbl::open`.
    pub pty: String,
    /// Its events, one JSON object each.
    pub events: mpsc::Receiver<Value>,
}

impl FakeGrbl {
    /// Starts the fake with `args` (None, printed as a skip, without Python).
    pub fn start(test: &str, args: &[&str]) -> Option<FakeGrbl> {
        let python = super::python_peer(test, &["pty", "tty"])?;
        let mut child = python.spawn("fake_grbl.py", args);
        let stdout = child.stdout.take().unwrap();
        let (tx_pty, rx_pty) = mpsc::channel();
        let (tx, events) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let line = line.unwrap();
                if let Some(p) = line.strip_prefix("PTY ") {
                    tx_pty.send(p.to_owned()).unwrap();
                } else if tx.send(serde_json::from_str(&line).unwrap()).is_err() {
                    break;
                }
            }
        });
        let pty = rx_pty
            .recv_timeout(Duration::from_secs(30))
            .expect("fake Grbl did not print its pty");
        Some(FakeGrbl { child, pty, events })
    }

    /// Ends the fake and returns everything it logged.
    pub fn finish(mut self) -> Vec<Value> {
        drop(self.child.stdin.take());
        let status = self.child.wait().unwrap();
        assert!(status.success(), "fake Grbl: {status}");
        self.events.try_iter().collect()
    }
}

//! Helpers for tests that run `ocellus capture` processes: isolated rigs (own rig name and
//! iceoryx2 prefix), spawning, signalling and `/dev/shm` inspection.

#![allow(dead_code, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};

/// The example rig's directory.
pub fn example_rig_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/rigs/synthetic4")
}

/// A rig in a temporary directory with its own rig name and iceoryx2 prefix, so that
/// parallel tests never meet.
pub struct TestRig {
    /// Keeps the directory alive.
    pub dir: tempfile::TempDir,
    /// The rig file.
    pub path: PathBuf,
    /// Rig name.
    pub name: String,
    /// iceoryx2 `global.prefix` of this test.
    pub prefix: String,
}

static COUNTER: AtomicU32 = AtomicU32::new(0);

impl TestRig {
    /// Writes a rig named uniquely whose body (everything after `name` and `calibration`)
    /// is `body`, next to a copy of the example calibration.
    pub fn new(tag: &str, body: &str) -> TestRig {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        let id = format!("{tag}{}x{n}", std::process::id());
        let dir = tempfile::tempdir().unwrap();
        std::fs::copy(
            example_rig_dir().join("calibration.toml"),
            dir.path().join("calibration.toml"),
        )
        .unwrap();
        let name = format!("t{id}");
        let prefix = format!("ocxt{id}_");
        let text = format!(
            "name = \"{name}\"\ncalibration = \"calibration.toml\"\n[transport]\nprefix = \"{prefix}\"\n{body}"
        );
        let path = dir.path().join("rig.toml");
        std::fs::write(&path, text).unwrap();
        TestRig {
            dir,
            path,
            name,
            prefix,
        }
    }

    /// The iceoryx2 configuration of this rig.
    pub fn config(&self) -> iceoryx2::config::Config {
        ocellus_capture::transport::config_with_prefix(&self.prefix).unwrap()
    }

    /// Starts `ocellus capture` on `camera` with `extra` arguments; stderr is captured.
    pub fn spawn_capture(&self, camera: &str, extra: &[&str]) -> Child {
        Command::new(env!("CARGO_BIN_EXE_ocellus"))
            .arg("capture")
            .arg("--rig")
            .arg(&self.path)
            .args(["--camera", camera])
            .args(extra)
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    }

    /// Files in `/dev/shm` and under iceoryx2's root directory that carry this rig's
    /// prefix, except iceoryx2's per-domain node counter (`<prefix>…node.<version>.global_mgmt`),
    /// which iceoryx2 0.10 keeps on purpose for the life of the domain.
    pub fn leftover_files(&self) -> Vec<PathBuf> {
        let mut out = Vec::new();
        for root in [PathBuf::from("/dev/shm"), PathBuf::from("/tmp/iceoryx2")] {
            collect(&root, &self.prefix, &mut out);
        }
        out.retain(|p| {
            !p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.ends_with(".global_mgmt"))
        });
        out
    }
}

impl Drop for TestRig {
    fn drop(&mut self) {
        // The per-domain node counter of this test's private prefix: nobody else uses it.
        if let Ok(entries) = std::fs::read_dir("/dev/shm") {
            for e in entries.flatten() {
                let name = e.file_name();
                let name = name.to_string_lossy();
                if name.starts_with(&self.prefix) && name.ends_with(".global_mgmt") {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
    }
}

fn collect(dir: &Path, prefix: &str, out: &mut Vec<PathBuf>) {
    let Ok(entries) = std::fs::read_dir(dir) else {
        return;
    };
    for e in entries.flatten() {
        let path = e.path();
        if path.is_dir() {
            collect(&path, prefix, out);
        } else if e.file_name().to_string_lossy().starts_with(prefix) {
            out.push(path);
        }
    }
}

/// Sends `signal` (`"INT"`, `"TERM"`, `"KILL"`) to a child.
pub fn signal(child: &Child, signal: &str) {
    let status = Command::new("kill")
        .arg(format!("-{signal}"))
        .arg(child.id().to_string())
        .status()
        .unwrap();
    assert!(status.success(), "kill -{signal} failed");
}

/// Waits for a child to exit (panics after `timeout`, killing it); returns its status and
/// stderr.
pub fn wait_exit(mut child: Child, timeout: Duration) -> (ExitStatus, String) {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            let mut stderr = String::new();
            if let Some(mut e) = child.stderr.take() {
                use std::io::Read as _;
                let _ = e.read_to_string(&mut stderr);
            }
            return (status, stderr);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("process {} did not exit within {timeout:?}", child.id());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

//! [`SimProcess`]: an `ocellus sim --rig RIG --iox-prefix PREFIX` child process, as the
//! servo experiments' sessions and `ocellus demo` start it: spawned, watched, and stopped
//! with SIGTERM (SIGKILL after [`STOP_GRACE`]) when dropped.

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use rustix::process::{Pid, Signal, kill_process};

/// How long a stopping sim world has after SIGTERM before it is killed.
pub const STOP_GRACE: Duration = Duration::from_secs(3);

/// A running sim world process (see the module docs).
#[derive(Debug)]
pub struct SimProcess {
    child: Option<Child>,
}

impl SimProcess {
    /// Starts `exe sim --rig rig --iox-prefix prefix` (stdout discarded; `RUST_LOG=warn`
    /// unless the caller set one). With `private_dir` (the launcher's private temporary
    /// directory holding a generated rig) the sim removes that directory if it outlives
    /// its launcher (a SIGKILL, where the launcher cannot clean up): see
    /// [`remove_orphaned_dir`]. The error says what could not be started.
    pub fn spawn(
        exe: &Path,
        rig: &Path,
        prefix: &str,
        private_dir: Option<&Path>,
    ) -> Result<Self, String> {
        let mut cmd = Command::new(exe);
        cmd.arg("sim")
            .arg("--rig")
            .arg(rig)
            .arg("--iox-prefix")
            .arg(prefix)
            .stdin(Stdio::null())
            .stdout(Stdio::null());
        if let Some(d) = private_dir {
            cmd.arg("--remove-if-orphaned").arg(d);
        }
        if std::env::var_os("RUST_LOG").is_none() {
            cmd.env("RUST_LOG", "warn");
        }
        crate::signals::die_with_parent(&mut cmd);
        crate::realtime::unpinned_children(&mut cmd);
        let child = cmd
            .spawn()
            .map_err(|e| format!("{} sim: {e}", exe.display()))?;
        Ok(SimProcess { child: Some(child) })
    }

    /// An error if the process has exited (it should run until [`SimProcess::stop`]).
    pub fn check(&mut self) -> Result<(), String> {
        if let Some(c) = self.child.as_mut()
            && let Ok(Some(status)) = c.try_wait()
        {
            self.child = None;
            return Err(format!("exited early: {status}"));
        }
        Ok(())
    }

    /// PID of the process, while it runs.
    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    /// SIGTERM, then SIGKILL after [`STOP_GRACE`]; waits for the process. Idempotent.
    pub fn stop(&mut self) {
        let Some(mut c) = self.child.take() else {
            return;
        };
        if let Some(pid) = Pid::from_raw(c.id() as i32) {
            let _ = kill_process(pid, Signal::TERM);
        }
        let _ = crate::supervisor::wait_or_kill(&mut c, Instant::now() + STOP_GRACE);
    }
}

impl Drop for SimProcess {
    fn drop(&mut self) {
        self.stop();
    }
}

/// Removes `dir`, the private temporary directory of the launcher that started this
/// process, when that launcher is gone (`parent_at_start` is no longer the parent): a
/// launcher killed by SIGKILL cannot remove its generated rig itself. Only a directory
/// that is what a launcher makes is removed: not a symlink, owned by this user, mode
/// 0700, named `ocellus-…`. Returns whether it was removed.
pub fn remove_orphaned_dir(dir: &Path, parent_at_start: u32) -> bool {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    if std::os::unix::process::parent_id() == parent_at_start {
        return false;
    }
    let Ok(meta) = std::fs::symlink_metadata(dir) else {
        return false;
    };
    let named = dir
        .file_name()
        .is_some_and(|n| n.to_string_lossy().starts_with("ocellus-"));
    let ours = meta.uid() == rustix::process::geteuid().as_raw();
    if !(meta.is_dir() && ours && meta.permissions().mode() & 0o777 == 0o700 && named) {
        tracing::warn!(dir = %dir.display(), "not removing: not a launcher's private directory");
        return false;
    }
    match std::fs::remove_dir_all(dir) {
        Ok(()) => {
            tracing::info!(dir = %dir.display(), "removed the killed launcher's temporary directory");
            true
        }
        Err(e) => {
            tracing::warn!(dir = %dir.display(), "cannot remove the killed launcher's directory: {e}");
            false
        }
    }
}

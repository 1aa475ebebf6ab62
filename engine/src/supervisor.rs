//! The supervisor: one capture process per camera (the same executable), restarted when
//! it dies, stopped with SIGINT (then SIGKILL after a grace period) at the end.
//!
//! With a frames directory ([`Supervisor::start_recording`]) every capture process also
//! records its raw frames there: the first start of a camera's process writes
//! `<camera>.ocrec`, each restart the next segment `<camera>.1.ocrec`, `<camera>.2.ocrec`, …
//! (a recording is never overwritten; `ocellus_capture::frame_dir` reads the segments as one
//! stream).

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use rustix::process::{Pid, Signal, kill_process};

/// How long a child may take to exit after SIGINT before it is killed.
pub const SHUTDOWN_GRACE: Duration = Duration::from_secs(3);

/// Errors of the supervisor.
#[derive(Debug, thiserror::Error)]
pub enum SupervisorError {
    /// A child could not be started.
    #[error("cannot start the capture process of camera '{camera}' ({exe}): {source}")]
    Spawn {
        /// Camera name.
        camera: String,
        /// The executable.
        exe: PathBuf,
        /// Why.
        source: std::io::Error,
    },
}

struct Slot {
    camera: String,
    child: Option<Child>,
    restarts: u32,
    /// The frame recordings its processes were started with, in order.
    segments: Vec<PathBuf>,
    /// Whether one of its processes exited saying its recording is incomplete
    /// ([`crate::exit_status::RECORDING_INCOMPLETE`]: the writer hit an I/O error).
    recording_incomplete: bool,
}

/// Capture processes of one rig.
pub struct Supervisor {
    exe: PathBuf,
    rig: PathBuf,
    prefix: Option<String>,
    frames_dir: Option<PathBuf>,
    slots: Vec<Slot>,
}

impl Supervisor {
    /// Starts `ocellus capture --rig RIG --camera NAME` for every camera.
    pub fn start(
        exe: &Path,
        rig: &Path,
        prefix: Option<&str>,
        cameras: &[String],
    ) -> Result<Self, SupervisorError> {
        Self::start_recording(exe, rig, prefix, cameras, None)
    }

    /// [`Supervisor::start`], each capture process also recording its frames into
    /// `frames_dir` (an existing directory), one segment file per start (module docs).
    pub fn start_recording(
        exe: &Path,
        rig: &Path,
        prefix: Option<&str>,
        cameras: &[String],
        frames_dir: Option<&Path>,
    ) -> Result<Self, SupervisorError> {
        let mut s = Supervisor {
            exe: exe.to_owned(),
            rig: rig.to_owned(),
            prefix: prefix.map(str::to_owned),
            frames_dir: frames_dir.map(Path::to_owned),
            slots: cameras
                .iter()
                .map(|c| Slot {
                    camera: c.clone(),
                    child: None,
                    restarts: 0,
                    segments: Vec::new(),
                    recording_incomplete: false,
                })
                .collect(),
        };
        for i in 0..s.slots.len() {
            s.spawn(i)?;
        }
        Ok(s)
    }

    fn spawn(&mut self, i: usize) -> Result<(), SupervisorError> {
        let slot = &mut self.slots[i];
        let mut cmd = Command::new(&self.exe);
        cmd.arg("capture")
            .arg("--rig")
            .arg(&self.rig)
            .arg("--camera")
            .arg(&slot.camera)
            .stdin(Stdio::null())
            .stdout(Stdio::null());
        if let Some(p) = &self.prefix {
            cmd.arg("--iox-prefix").arg(p);
        }
        if let Some(dir) = &self.frames_dir {
            let (_, path) = ocellus_capture::frame_dir::next_segment_path(dir, &slot.camera);
            cmd.arg("--record").arg(&path);
            slot.segments.push(path);
        }
        if std::env::var_os("RUST_LOG").is_none() {
            cmd.env("RUST_LOG", "warn");
        }
        crate::signals::die_with_parent(&mut cmd);
        crate::realtime::unpinned_children(&mut cmd);
        let child = cmd.spawn().map_err(|source| SupervisorError::Spawn {
            camera: slot.camera.clone(),
            exe: self.exe.clone(),
            source,
        })?;
        tracing::debug!(camera = %slot.camera, pid = child.id(), "capture process started");
        slot.child = Some(child);
        Ok(())
    }

    /// Restarts every capture process that has exited; returns how many were restarted.
    pub fn restart_dead(&mut self) -> Result<u32, SupervisorError> {
        let mut restarted = 0;
        for i in 0..self.slots.len() {
            let exited = match self.slots[i].child.as_mut().map(Child::try_wait) {
                Some(Ok(Some(status))) => {
                    self.slots[i].recording_incomplete |= says_incomplete(status);
                    Some(status.to_string())
                }
                Some(Err(e)) => Some(e.to_string()),
                _ => None,
            };
            if let Some(status) = exited {
                tracing::warn!(camera = %self.slots[i].camera, %status, "capture process exited; restarting it");
                self.slots[i].restarts += 1;
                self.spawn(i)?;
                restarted += 1;
            }
        }
        Ok(restarted)
    }

    /// Cameras one of whose capture processes said its frame recording is incomplete (the
    /// writer hit an I/O error such as a full disk), in rig order.
    pub fn incomplete_recordings(&self) -> Vec<String> {
        self.slots
            .iter()
            .filter(|s| s.recording_incomplete)
            .map(|s| s.camera.clone())
            .collect()
    }

    /// Restarts so far, per camera.
    pub fn restarts(&self) -> Vec<u32> {
        self.slots.iter().map(|s| s.restarts).collect()
    }

    /// The frame recordings camera `i`'s capture processes were started with (empty
    /// without a frames directory), in order.
    pub fn segments(&self, i: usize) -> &[PathBuf] {
        self.slots.get(i).map_or(&[], |s| s.segments.as_slice())
    }

    /// The process ID of camera `i`'s capture process (for tests that kill one).
    pub fn pid(&self, i: usize) -> Option<u32> {
        self.slots.get(i)?.child.as_ref().map(Child::id)
    }

    /// SIGKILLs camera `i`'s capture process and retires its slot: it is not restarted
    /// (a camera lost for good, for experiments and tests). Returns whether one was running.
    pub fn kill(&mut self, i: usize) -> bool {
        let Some(mut child) = self.slots.get_mut(i).and_then(|s| s.child.take()) else {
            return false;
        };
        tracing::warn!(camera = %self.slots[i].camera, pid = child.id(), "killing capture process (not restarted)");
        let _ = child.kill();
        let _ = child.wait();
        true
    }

    /// SIGINT to every child, then SIGKILL to those still alive after the grace period.
    pub fn shutdown(&mut self) {
        for s in &self.slots {
            if let Some(pid) = s.child.as_ref().and_then(|c| Pid::from_raw(c.id() as i32)) {
                let _ = kill_process(pid, Signal::INT);
            }
        }
        let deadline = Instant::now() + SHUTDOWN_GRACE;
        for s in &mut self.slots {
            let Some(mut child) = s.child.take() else {
                continue;
            };
            match wait_or_kill(&mut child, deadline) {
                Some(status) if says_incomplete(status) => {
                    s.recording_incomplete = true;
                    tracing::warn!(camera = %s.camera, "capture process: its frame recording is incomplete");
                }
                Some(status) if !status.success() => {
                    tracing::warn!(camera = %s.camera, %status, "capture process ended with an error");
                }
                Some(_) => {}
                None => {
                    tracing::warn!(camera = %s.camera, "capture process did not stop; killed it");
                }
            }
        }
    }
}

fn says_incomplete(status: std::process::ExitStatus) -> bool {
    status.code() == Some(i32::from(crate::exit_status::RECORDING_INCOMPLETE))
}

/// Waits for `child` until `deadline`, then SIGKILLs and reaps it: its exit status if it
/// ended by itself, `None` if it had to be killed.
pub(crate) fn wait_or_kill(
    child: &mut Child,
    deadline: Instant,
) -> Option<std::process::ExitStatus> {
    loop {
        match child.try_wait() {
            Ok(Some(status)) => return Some(status),
            Ok(None) if Instant::now() < deadline => {
                std::thread::sleep(Duration::from_millis(10));
            }
            _ => {
                let _ = child.kill();
                let _ = child.wait();
                return None;
            }
        }
    }
}

impl Drop for Supervisor {
    fn drop(&mut self) {
        self.shutdown();
    }
}

/// Files in `/dev/shm` whose names start with `prefix` (an iceoryx2 domain's resources).
pub fn shm_files(prefix: &str) -> usize {
    std::fs::read_dir("/dev/shm")
        .map(|d| {
            d.filter_map(Result::ok)
                .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
                .count()
        })
        .unwrap_or(0)
}

/// How long [`remove_idle_global_mgmt`] waits for the domain's last nodes to remove
/// their files (a stopped process's node goes a moment after it exits), when the launcher
/// is alive (it cleans the domain itself after its children).
const IDLE_GRACE: std::time::Duration = std::time::Duration::from_millis(100);
/// The same when the launcher has died ([`crate::signals::orphaned`]): then the last
/// child out is the only one to remove the counter, and all of them exit at once (a debug
/// build's processes took longer than 100 ms to go, and the counter stayed).
pub const ORPHAN_IDLE_GRACE: std::time::Duration = std::time::Duration::from_secs(3);

/// Removes the domain's node counter if nothing else of the domain is left, without
/// waiting; returns whether the domain is idle now (nothing of it left, or only the
/// counter, now removed).
pub fn remove_idle_global_mgmt_now(prefix: &str) -> bool {
    match domain_counters_if_idle(prefix) {
        Some(counters) => {
            for p in &counters {
                let _ = std::fs::remove_file(p);
            }
            true
        }
        None => false,
    }
}

/// Removes iceoryx2 0.10's per-domain node counter (`<prefix>…_node.<version>.global_mgmt`,
/// never owned by one node, so no process removes it) once nothing else of the domain is
/// left in `/dev/shm`, i.e. no node of it runs; waits up to 100 ms for the last nodes of a
/// shutdown to go. Returns whether it removed one.
pub fn remove_idle_global_mgmt(prefix: &str) -> bool {
    let grace = if crate::signals::orphaned() {
        ORPHAN_IDLE_GRACE
    } else {
        IDLE_GRACE
    };
    let started = std::time::Instant::now();
    loop {
        match domain_counters_if_idle(prefix) {
            Some(counters) => {
                let mut removed = false;
                for p in &counters {
                    removed |= std::fs::remove_file(p).is_ok();
                }
                return removed;
            }
            None if started.elapsed() >= grace => return false,
            None => std::thread::sleep(std::time::Duration::from_millis(10)),
        }
    }
}

/// The domain's `*.global_mgmt` files when they are all that is left of it, else `None`.
fn domain_counters_if_idle(prefix: &str) -> Option<Vec<PathBuf>> {
    let dir = std::fs::read_dir("/dev/shm").ok()?;
    let mut counters = Vec::new();
    for e in dir.filter_map(Result::ok) {
        let name = e.file_name().to_string_lossy().into_owned();
        if !name.starts_with(prefix) {
            continue;
        }
        if !name.ends_with(".global_mgmt") {
            return None;
        }
        counters.push(e.path());
    }
    Some(counters)
}

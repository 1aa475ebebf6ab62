//! Helpers shared by the integration tests (each test file uses a subset).
//!
//! Python peers are independent implementations (aniposelib, OpenCV, …) that tests
//! compare against. On a machine without them a peer test prints why and passes; with
//! `OCELLUS_REQUIRE_PYTHON_PEERS=1` (as CI sets, see `.ci/run`) a missing peer fails it.

#![allow(dead_code, clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::ffi::{OsStr, OsString};
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;

pub mod capture;
pub mod grbl;
pub mod tracks;
pub mod wand_rig;

/// `examples/rigs/sim_quadrotor`: two sim PX4s flown in offboard mode.
pub const SIM_QUADROTOR_EXAMPLE: &str =
    concat!(env!("CARGO_MANIFEST_DIR"), "/examples/rigs/sim_quadrotor");

/// A UDP port on loopback that was free a moment ago (bound, then released).
pub fn free_udp_port() -> u16 {
    std::net::UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A TCP port on loopback that was free a moment ago (bound, then released).
#[allow(dead_code)]
pub fn free_tcp_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// This process's files in /dev/shm whose names start with `prefix` (an iceoryx2
/// domain's).
pub fn shm_leftovers(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(prefix))
        .collect()
}

/// iceoryx2 service descriptions of domain `prefix` under `/tmp/iceoryx2/services` (the
/// default root): a run leaves none, not even one a killed creator left unfinished.
pub fn service_leftovers(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/tmp/iceoryx2/services")
        .map(|d| {
            d.filter_map(Result::ok)
                .map(|e| e.file_name().to_string_lossy().into_owned())
                .filter(|n| n.starts_with(prefix))
                .collect()
        })
        .unwrap_or_default()
}

/// The child processes of process `pid`'s main thread (the capture processes a `run`
/// started), waiting up to 20 s for `n` of them.
pub fn child_pids(pid: u32, n: usize) -> Vec<i32> {
    let path = format!("/proc/{pid}/task/{pid}/children");
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(20);
    loop {
        let pids: Vec<i32> = std::fs::read_to_string(&path)
            .unwrap_or_default()
            .split_whitespace()
            .map(|p| p.parse().unwrap())
            .collect();
        if pids.len() >= n || std::time::Instant::now() > deadline {
            return pids;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// Set to `1` to make a missing Python peer a test failure instead of a skip.
pub const REQUIRE_PYTHON_PEERS_ENV: &str = "OCELLUS_REQUIRE_PYTHON_PEERS";

/// The Python interpreter to use; `python3` on `PATH` if unset.
pub const PYTHON_ENV: &str = "OCELLUS_PYTHON";

/// A Python interpreter on which the requested modules import.
#[derive(Debug, Clone)]
pub struct PythonPeer {
    interpreter: OsString,
}

/// Returns a peer if `import <module>` works for every module; otherwise prints a SKIPPED
/// line naming `test` and returns `None`, or panics if [`REQUIRE_PYTHON_PEERS_ENV`] is `1`.
///
/// ```ignore
/// let Some(python) = common::python_peer("my_test", &["aniposelib"]) else { return };
/// ```
pub fn python_peer(test: &str, modules: &[&str]) -> Option<PythonPeer> {
    let interpreter = std::env::var_os(PYTHON_ENV).unwrap_or_else(|| "python3".into());
    let imports = modules
        .iter()
        .map(|m| format!("import {m}"))
        .collect::<Vec<_>>()
        .join("; ");
    let why = match Command::new(&interpreter).args(["-c", &imports]).output() {
        Ok(out) if out.status.success() => return Some(PythonPeer { interpreter }),
        Ok(out) => {
            let stderr = String::from_utf8_lossy(&out.stderr);
            let last = stderr.lines().last().unwrap_or("").trim().to_owned();
            format!("{} ({last})", out.status)
        }
        Err(e) => format!("cannot run it: {e}"),
    };
    let what = format!(
        "`{} -c '{imports}'` failed: {why}",
        interpreter.to_string_lossy()
    );
    if std::env::var(REQUIRE_PYTHON_PEERS_ENV).as_deref() == Ok("1") {
        panic!("{test}: Python peer required ({REQUIRE_PYTHON_PEERS_ENV}=1) but {what}");
    }
    // Straight to the process's stderr, past the test harness's capture, so the skip
    // shows in a normal `cargo test` run.
    let _ = writeln!(
        std::io::stderr(),
        "SKIPPED {test}: {what}. Install tests/python/requirements.txt, or set \
         {REQUIRE_PYTHON_PEERS_ENV}=1 to make this a failure."
    );
    None
}

impl PythonPeer {
    /// A command that runs `tests/python/<script>` (to spawn it alongside others).
    #[allow(dead_code)]
    pub fn command(&self, script: &str) -> Command {
        let mut c = Command::new(&self.interpreter);
        c.arg(python_script(script));
        c
    }

    /// Runs `tests/python/<script>` with `args`; panics with its output if it fails.
    /// Returns its stdout.
    pub fn run(&self, script: &str, args: &[&OsStr]) -> String {
        let path = python_script(script);
        let out = Command::new(&self.interpreter)
            .arg(&path)
            .args(args)
            .output()
            .unwrap_or_else(|e| panic!("cannot run {}: {e}", path.display()));
        if !out.status.success() {
            panic!(
                "{} {args:?} failed ({}):\n--- stdout\n{}\n--- stderr\n{}",
                path.display(),
                out.status,
                String::from_utf8_lossy(&out.stdout),
                String::from_utf8_lossy(&out.stderr)
            );
        }
        String::from_utf8_lossy(&out.stdout).into_owned()
    }
}

/// The browser of the UI tests: `OCELLUS_CHROMIUM`, else Debian's `/usr/bin/chromium`.
/// Without one, prints a `SKIPPED` line naming `test` and returns `None`, or panics if
/// [`REQUIRE_PYTHON_PEERS_ENV`] is `1` (as in CI).
pub fn chromium(test: &str) -> Option<PathBuf> {
    let found = std::env::var_os("OCELLUS_CHROMIUM")
        .map(PathBuf::from)
        .or_else(|| Some(PathBuf::from("/usr/bin/chromium")))
        .filter(|p| p.exists());
    if found.is_none() {
        let why = "no chromium (apt-get install chromium, or set OCELLUS_CHROMIUM)";
        if std::env::var(REQUIRE_PYTHON_PEERS_ENV).as_deref() == Ok("1") {
            panic!("{test}: {why}");
        }
        eprintln!("SKIPPED {test}: {why}");
    }
    found
}

/// The path of a script in `tests/python/`.
pub fn python_script(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests")
        .join("python")
        .join(name)
}

impl PythonPeer {
    /// Starts `tests/python/<script>` with `args`, stdin and stdout piped (for peers that
    /// run beside the test, like a fake device). Kill or drop its stdin to end it.
    pub fn spawn(&self, script: &str, args: &[&str]) -> std::process::Child {
        let path = python_script(script);
        Command::new(&self.interpreter)
            .arg(&path)
            .args(args)
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .stderr(std::process::Stdio::inherit())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {}: {e}", path.display()))
    }
}

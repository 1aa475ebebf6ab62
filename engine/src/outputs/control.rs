//! The run's control socket (`ocellus run --control PATH`): commands to the rig's
//! offboard vehicles while the run is live, from `ocellus vehicle --control PATH …` or
//! any program that writes a line to a Unix socket (`docs/VEHICLES.md`, "Commands while
//! the run is live").
//!
//! One request per line, one reply line each (`ok: …` or `error: …`):
//!
//! ```text
//! takeoff NAME        arm and take off (a vehicle with auto_takeoff = false, or landed)
//! land NAME           NAV_LAND now (or, before the switch to OFFBOARD, disarm)
//! goto NAME X Y Z     fly to the point (world m, inside the geofence) and hover there
//! status              one line per vehicle: NAME STATE
//! ```
//!
//! The socket is created at PATH, which must not exist — except as the stale socket of a
//! killed run of the same user, which nobody answers on any more and which is replaced —
//! with mode 0600, and only a client of
//! the run's own user is served (its peer credentials are checked as well); PATH is
//! removed when the run ends, if it is still the socket this run made. A request line is
//! at most 256 bytes, a connection at most 16 requests and 2 s of silence: an endless or
//! stalled client cannot hold the server.

use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::fs::MetadataExt;
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use crossbeam::channel::{Receiver, Sender, bounded};

use super::OutputError;
use super::offboard::FlightState;

/// Longest request line, bytes.
const MAX_LINE: usize = 256;
/// Most requests on one connection.
const MAX_REQUESTS: usize = 16;
/// How long a client may stay silent, or a vehicle take to answer.
const TIMEOUT: Duration = Duration::from_secs(2);

/// What a vehicle is asked to do.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum VehicleCommand {
    /// Arm and take off.
    Takeoff,
    /// Land now.
    Land,
    /// Fly to this point (world m) and hover there.
    Goto([f64; 3]),
}

/// A command and where its answer goes (`Ok` text or the refusal).
#[derive(Debug)]
pub struct Request {
    /// The command.
    pub command: VehicleCommand,
    /// The answer.
    pub reply: Sender<Result<String, String>>,
}

/// A vehicle's end of the control socket: its requests and its published state.
#[derive(Debug, Clone)]
pub struct VehicleHandle {
    /// The vehicle's name.
    pub name: String,
    /// Where its requests go.
    pub requests: Sender<Request>,
    /// Its flight state, as it last set it.
    pub state: Arc<Mutex<FlightState>>,
}

/// The vehicle side of a [`VehicleHandle`].
#[derive(Debug)]
pub struct VehicleEnd {
    /// The requests.
    pub requests: Receiver<Request>,
    /// Where to publish the flight state.
    pub state: Arc<Mutex<FlightState>>,
}

/// A connected pair for vehicle `name`.
pub fn vehicle_channel(name: &str) -> (VehicleHandle, VehicleEnd) {
    let (tx, rx) = bounded(4);
    let state = Arc::new(Mutex::new(FlightState::Ground));
    (
        VehicleHandle {
            name: name.to_owned(),
            requests: tx,
            state: state.clone(),
        },
        VehicleEnd {
            requests: rx,
            state,
        },
    )
}

/// The control socket, served on a thread of its own.
#[derive(Debug)]
pub struct ControlServer {
    path: PathBuf,
    dev_ino: (u64, u64),
    stop: Arc<AtomicBool>,
    handle: Option<JoinHandle<()>>,
}

impl ControlServer {
    /// Creates the socket at `path` and serves `vehicles` from a new thread.
    pub fn start(path: &Path, vehicles: Vec<VehicleHandle>) -> Result<Self, OutputError> {
        let err = |what: &'static str| {
            let path = path.display().to_string();
            move |source: std::io::Error| OutputError::Control {
                path: path.clone(),
                what,
                source,
            }
        };
        if let Ok(m) = path.symlink_metadata() {
            use std::os::unix::fs::FileTypeExt;
            // A socket of ours that refuses connections is a killed run's leftover.
            let stale = m.file_type().is_socket()
                && m.uid() == rustix::process::getuid().as_raw()
                && UnixStream::connect(path)
                    .is_err_and(|e| e.kind() == std::io::ErrorKind::ConnectionRefused);
            if !stale {
                return Err(err("create the control socket")(std::io::Error::new(
                    std::io::ErrorKind::AlreadyExists,
                    "the path exists and is not a stale control socket of this user",
                )));
            }
            tracing::warn!(path = %path.display(), "control socket: replacing a killed run's stale socket");
            std::fs::remove_file(path).map_err(err("remove the stale control socket"))?;
        }
        // Created 0600 from the start: no window in which another user could connect.
        let listener = with_umask(0o177, || UnixListener::bind(path))
            .map_err(err("create the control socket"))?;
        let meta = path
            .symlink_metadata()
            .map_err(err("stat the control socket"))?;
        listener
            .set_nonblocking(true)
            .map_err(err("configure the control socket"))?;
        let stop = Arc::new(AtomicBool::new(false));
        let flag = stop.clone();
        let handle = std::thread::Builder::new()
            .name("control".into())
            .spawn(move || serve(&listener, &vehicles, &flag))
            .map_err(err("start the control thread"))?;
        tracing::info!(path = %path.display(), "control socket listening (ocellus vehicle --control …)");
        Ok(ControlServer {
            path: path.to_owned(),
            dev_ino: (meta.dev(), meta.ino()),
            stop,
            handle: Some(handle),
        })
    }
}

impl Drop for ControlServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
        // Only our own socket: if someone replaced the path meanwhile, it is theirs.
        if let Ok(m) = self.path.symlink_metadata()
            && (m.dev(), m.ino()) == self.dev_ino
        {
            let _ = std::fs::remove_file(&self.path);
        }
    }
}

/// Runs `f` with the process umask set to `mask`, then restores it. The umask is
/// process-wide: this runs at start-up, before the other threads create files.
fn with_umask<T>(mask: u32, f: impl FnOnce() -> T) -> T {
    let mode = rustix::fs::Mode::from_bits_truncate(mask);
    let old = rustix::process::umask(mode);
    let out = f();
    rustix::process::umask(old);
    out
}

fn serve(listener: &UnixListener, vehicles: &[VehicleHandle], stop: &AtomicBool) {
    let uid = rustix::process::getuid();
    while !stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((stream, _)) => {
                let ours =
                    rustix::net::sockopt::socket_peercred(&stream).is_ok_and(|c| c.uid == uid);
                if !ours {
                    tracing::warn!("control socket: a client of another user refused");
                    continue;
                }
                if let Err(e) = connection(stream, vehicles) {
                    tracing::debug!(error = %e, "control socket: connection ended");
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(20));
            }
            Err(e) => {
                tracing::warn!(error = %e, "control socket: accept failed");
                std::thread::sleep(Duration::from_millis(200));
            }
        }
    }
}

fn connection(stream: UnixStream, vehicles: &[VehicleHandle]) -> std::io::Result<()> {
    stream.set_nonblocking(false)?;
    stream.set_read_timeout(Some(TIMEOUT))?;
    stream.set_write_timeout(Some(TIMEOUT))?;
    let mut writer = stream.try_clone()?;
    let mut reader = BufReader::new(stream.take(u64::MAX));
    let mut line = Vec::with_capacity(MAX_LINE + 1);
    for _ in 0..MAX_REQUESTS {
        line.clear();
        let n = reader
            .by_ref()
            .take(MAX_LINE as u64 + 1)
            .read_until(b'\n', &mut line)?;
        if n == 0 {
            return Ok(());
        }
        let reply = if line.len() > MAX_LINE {
            Err(format!("a request is at most {MAX_LINE} bytes"))
        } else {
            match std::str::from_utf8(&line) {
                Ok(text) => handle(text.trim(), vehicles),
                Err(_) => Err("not UTF-8".into()),
            }
        };
        let text = match reply {
            Ok(t) => format!("ok: {t}\n"),
            Err(e) => format!("error: {e}\n"),
        };
        writer.write_all(text.as_bytes())?;
        if line.len() > MAX_LINE {
            return Ok(());
        }
    }
    writer.write_all(b"error: too many requests on one connection\n")
}

/// Parses and carries out one request.
pub fn handle(line: &str, vehicles: &[VehicleHandle]) -> Result<String, String> {
    let words: Vec<&str> = line.split_whitespace().collect();
    let usage = "requests: takeoff NAME | land NAME | goto NAME X Y Z | status";
    match words.as_slice() {
        ["status"] => Ok(vehicles
            .iter()
            .map(|v| {
                let s = v.state.lock().map(|s| *s).unwrap_or(FlightState::Aborted);
                format!("{} {}", v.name, state_name(s))
            })
            .collect::<Vec<_>>()
            .join("; ")),
        [verb, name, rest @ ..] => {
            let command = match (*verb, rest) {
                ("takeoff", []) => VehicleCommand::Takeoff,
                ("land", []) => VehicleCommand::Land,
                ("goto", [x, y, z]) => {
                    let p = [x, y, z].map(|v| v.parse::<f64>());
                    match p {
                        [Ok(x), Ok(y), Ok(z)] if [x, y, z].iter().all(|v| v.is_finite()) => {
                            VehicleCommand::Goto([x, y, z])
                        }
                        _ => return Err(format!("goto {name}: X Y Z must be finite numbers, m")),
                    }
                }
                _ => return Err(format!("{line:?}: {usage}")),
            };
            let v = vehicles.iter().find(|v| v.name == *name).ok_or_else(|| {
                let names: Vec<&str> = vehicles.iter().map(|v| v.name.as_str()).collect();
                format!("no offboard vehicle {name:?} (the rig has {names:?})")
            })?;
            let (tx, rx) = bounded(1);
            v.requests
                .try_send(Request { command, reply: tx })
                .map_err(|_| format!("vehicle {name:?} is busy or gone"))?;
            rx.recv_timeout(TIMEOUT)
                .map_err(|_| format!("vehicle {name:?} did not answer"))?
        }
        _ => Err(usage.into()),
    }
}

fn state_name(s: FlightState) -> &'static str {
    match s {
        FlightState::Ground => "ground",
        FlightState::Arming => "arming",
        FlightState::Streaming => "streaming",
        FlightState::Switching => "switching",
        FlightState::Flying => "flying",
        FlightState::Landing => "landing",
        FlightState::Landed => "landed",
        FlightState::Aborted => "aborted",
    }
}

/// Sends `request` (one line) to the control socket at `path` and returns the reply
/// line (`ocellus vehicle`).
pub fn send(path: &Path, request: &str) -> std::io::Result<String> {
    let mut s = UnixStream::connect(path)?;
    s.set_read_timeout(Some(TIMEOUT + Duration::from_secs(1)))?;
    s.write_all(request.trim().as_bytes())?;
    s.write_all(b"\n")?;
    s.shutdown(std::net::Shutdown::Write)?;
    let mut reply = String::new();
    BufReader::new(s.take(4096)).read_line(&mut reply)?;
    Ok(reply.trim_end().to_owned())
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    #[test]
    fn requests_reach_the_vehicle_and_bad_ones_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("control");
        let (handle, end) = vehicle_channel("quad0");
        let server = ControlServer::start(&path, vec![handle]).unwrap();
        use std::os::unix::fs::PermissionsExt;
        let mode = path.symlink_metadata().unwrap().permissions().mode() & 0o777;
        assert_eq!(mode, 0o600);
        // The vehicle: answers takeoff, refuses land.
        let vehicle = std::thread::spawn(move || {
            for _ in 0..3 {
                let r = end.requests.recv_timeout(Duration::from_secs(5)).unwrap();
                let answer = match r.command {
                    VehicleCommand::Takeoff => Ok("take-off requested".to_owned()),
                    VehicleCommand::Land => Err("not flying".to_owned()),
                    VehicleCommand::Goto(p) => Ok(format!("to {p:?}")),
                };
                r.reply.send(answer).unwrap();
            }
        });
        assert_eq!(
            send(&path, "takeoff quad0").unwrap(),
            "ok: take-off requested"
        );
        assert_eq!(send(&path, "land quad0").unwrap(), "error: not flying");
        assert_eq!(
            send(&path, "goto quad0 0.5 0 1.2").unwrap(),
            "ok: to [0.5, 0.0, 1.2]"
        );
        vehicle.join().unwrap();
        assert_eq!(send(&path, "status").unwrap(), "ok: quad0 ground");
        for (bad, says) in [
            ("takeoff quad9", "no offboard vehicle"),
            ("goto quad0 1 nan 1", "finite"),
            ("fly quad0", "requests:"),
            ("", "requests:"),
        ] {
            let r = send(&path, bad).unwrap();
            assert!(r.starts_with("error:") && r.contains(says), "{bad:?} → {r}");
        }
        // An endless line is cut off, and the server still serves.
        let mut s = UnixStream::connect(&path).unwrap();
        s.write_all(&[b'x'; 10_000]).unwrap();
        let mut reply = String::new();
        BufReader::new(&mut s).read_line(&mut reply).unwrap();
        assert!(reply.contains("at most 256 bytes"), "{reply}");
        assert_eq!(send(&path, "status").unwrap(), "ok: quad0 ground");
        // A live socket's path is refused, not replaced.
        assert!(ControlServer::start(&path, vec![]).is_err());
        drop(server);
        assert!(!path.exists(), "removed at the end");
        // A killed run's socket (nobody listening) is replaced.
        drop(UnixListener::bind(&path).unwrap());
        assert!(path.exists());
        let again = ControlServer::start(&path, vec![]).unwrap();
        assert_eq!(send(&path, "status").unwrap(), "ok:");
        drop(again);
        std::fs::write(&path, "somebody's file").unwrap();
        let e = ControlServer::start(&path, vec![]).unwrap_err().to_string();
        assert!(e.contains("exists"), "{e}");
        assert_eq!(std::fs::read_to_string(&path).unwrap(), "somebody's file");
    }
}

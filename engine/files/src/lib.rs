//! Every file Ocellus is asked to write (`--out`, `--summary`, exports, calibration and
//! registration files, generated rigs) goes through [`Output`]:
//!
//! - **Whole, and only on success.** A regular file is written into a fresh temporary
//!   file beside it (`.<name>.partial-XXXXXX`, created `O_EXCL` with a random name, mode
//!   0600 until it is committed) and renamed over the target by [`Output::commit`]. A
//!   failure, a panic or an early return drops the `Output`, which removes the temporary
//!   file: a reader never sees half a file and the previous file stays.
//! - **Never over a device node, FIFO or socket.** `--out /dev/null` or a named pipe is
//!   written in place (opened without `O_CREAT`); renaming a regular file over it, as a
//!   root user once did to `/dev/null`, never happens. Directories and block devices are
//!   refused.
//! - **No planted symlink is followed.** The target is inspected with `lstat`; a symlink
//!   is replaced by the new file (the rename replaces the link itself), never written
//!   through, so a link planted in a shared directory cannot redirect the write.
//! - **No partial file outlives a signal.** A command that writes outputs and has no
//!   signal handling of its own calls [`remove_partials_on_signals`] first: SIGINT,
//!   SIGTERM or SIGHUP then removes every uncommitted temporary file before the process
//!   ends as the signal would end it (Ctrl-C used to leave `.points.csv.partial-…`).
//! - [`Replace::No`] refuses a target that exists (a recording's CSV must not silently
//!   replace another); the check is made again, atomically, at commit (`link`-based
//!   no-clobber), so a file that appears meanwhile is not replaced either.

use std::fs::{File, OpenOptions};
use std::io::{self, BufWriter, Write};
use std::os::unix::fs::FileTypeExt;
use std::path::{Path, PathBuf};

/// Whether an existing regular file may be replaced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Replace {
    /// Replace it (atomically).
    Yes,
    /// Refuse it ([`OutputError::Exists`]).
    No,
}

/// Why an output could not be written. Every variant names the path.
#[derive(Debug, thiserror::Error)]
pub enum OutputError {
    /// The target exists and [`Replace::No`] was asked.
    #[error("{path}: already exists (choose another path or remove it)")]
    Exists {
        /// The target.
        path: PathBuf,
    },
    /// The target is a directory or a block device.
    #[error("{path}: is a {kind}, not a file to write")]
    NotWritable {
        /// The target.
        path: PathBuf,
        /// `directory`, `block device`.
        kind: &'static str,
    },
    /// A system call failed.
    #[error("{path}: cannot {operation}")]
    Io {
        /// The file concerned (the target, or the temporary file).
        path: PathBuf,
        /// What was attempted.
        operation: &'static str,
        /// The system's error.
        #[source]
        source: io::Error,
    },
}

fn io_err(path: &Path, operation: &'static str) -> impl FnOnce(io::Error) -> OutputError + use<> {
    let path = path.to_owned();
    move |source| OutputError::Io {
        path,
        operation,
        source,
    }
}

#[derive(Debug)]
enum Target {
    /// A new or regular file: written to `tmp`, renamed at commit.
    Regular(BufWriter<tempfile::NamedTempFile>, Partial),
    /// A character device, FIFO or socket: written in place.
    Special(BufWriter<File>),
}

/// A file being written to `path`; see the module docs. Write to it, then
/// [`commit`](Output::commit); dropping it uncommitted leaves the target as it was.
#[derive(Debug)]
pub struct Output {
    path: PathBuf,
    replace: Replace,
    target: Target,
}

impl Output {
    /// Starts writing `path`.
    pub fn create(path: impl AsRef<Path>, replace: Replace) -> Result<Output, OutputError> {
        let path = path.as_ref().to_owned();
        let existing = match std::fs::symlink_metadata(&path) {
            Ok(m) => Some(m.file_type()),
            Err(e) if e.kind() == io::ErrorKind::NotFound => None,
            Err(e) => return Err(io_err(&path, "inspect")(e)),
        };
        let target = match existing {
            Some(t) if t.is_dir() => {
                return Err(OutputError::NotWritable {
                    path,
                    kind: "directory",
                });
            }
            Some(t) if t.is_block_device() => {
                return Err(OutputError::NotWritable {
                    path,
                    kind: "block device",
                });
            }
            Some(t) if t.is_char_device() || t.is_fifo() || t.is_socket() => {
                let f = OpenOptions::new()
                    .write(true)
                    .open(&path)
                    .map_err(io_err(&path, "open"))?;
                Target::Special(BufWriter::new(f))
            }
            Some(_) if replace == Replace::No => return Err(OutputError::Exists { path }),
            _ => {
                let dir = match path.parent() {
                    Some(d) if !d.as_os_str().is_empty() => d.to_owned(),
                    _ => PathBuf::from("."),
                };
                let name = path
                    .file_name()
                    .ok_or_else(|| OutputError::NotWritable {
                        path: path.clone(),
                        kind: "path without a file name",
                    })?
                    .to_string_lossy()
                    .into_owned();
                let tmp = tempfile::Builder::new()
                    .prefix(&format!(".{name}.partial-"))
                    .tempfile_in(&dir)
                    .map_err(io_err(&dir, "create a temporary file in"))?;
                let partial = Partial::register(tmp.path());
                Target::Regular(BufWriter::new(tmp), partial)
            }
        };
        Ok(Output {
            path,
            replace,
            target,
        })
    }

    /// The target path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Flushes, syncs and puts the file in place.
    pub fn commit(self) -> Result<(), OutputError> {
        let path = self.path;
        match self.target {
            Target::Special(w) => {
                w.into_inner()
                    .map_err(|e| io_err(&path, "write")(e.into_error()))?;
                Ok(())
            }
            Target::Regular(w, _partial) => {
                let tmp = w
                    .into_inner()
                    .map_err(|e| io_err(&path, "write")(e.into_error()))?;
                tmp.as_file().sync_all().map_err(io_err(&path, "sync"))?;
                // A committed file gets the usual mode (0666 minus the umask), not the
                // temporary file's 0600.
                set_default_mode(tmp.as_file()).map_err(io_err(&path, "set the mode of"))?;
                let persisted = match self.replace {
                    Replace::Yes => tmp.persist(&path).map(drop),
                    Replace::No => tmp.persist_noclobber(&path).map(drop),
                };
                persisted.map_err(|e| {
                    if e.error.kind() == io::ErrorKind::AlreadyExists {
                        OutputError::Exists { path: path.clone() }
                    } else {
                        io_err(&path, "put in place")(e.error)
                    }
                })
            }
        }
    }
}

fn set_default_mode(f: &File) -> io::Result<()> {
    use std::os::unix::fs::PermissionsExt;
    // The umask can only be read by setting it; read it from a probe instead: the mode a
    // fresh 0666 file would get is what `File::create` users expect.
    let umask = current_umask();
    f.set_permissions(std::fs::Permissions::from_mode(0o666 & !umask))
}

fn current_umask() -> u32 {
    // /proc/self/status has `Umask:\t0022` (Linux ≥ 4.7); fall back to the common 022.
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find_map(|l| l.strip_prefix("Umask:"))
                .and_then(|v| u32::from_str_radix(v.trim(), 8).ok())
        })
        .unwrap_or(0o022)
}

impl Write for Output {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        match &mut self.target {
            Target::Regular(w, _) => w.write(buf),
            Target::Special(w) => w.write(buf),
        }
    }

    fn flush(&mut self) -> io::Result<()> {
        match &mut self.target {
            Target::Regular(w, _) => w.flush(),
            Target::Special(w) => w.flush(),
        }
    }
}

/// The temporary files of the uncommitted outputs of this process.
static PARTIALS: std::sync::Mutex<Vec<PathBuf>> = std::sync::Mutex::new(Vec::new());

/// An uncommitted temporary file, listed in [`PARTIALS`] while it lives (the temporary
/// file itself removes it on drop; this only keeps the list).
#[derive(Debug)]
struct Partial(PathBuf);

impl Partial {
    fn register(path: &Path) -> Partial {
        let path = path.to_owned();
        if let Ok(mut list) = PARTIALS.lock() {
            list.push(path.clone());
        }
        Partial(path)
    }
}

impl Drop for Partial {
    fn drop(&mut self) {
        if let Ok(mut list) = PARTIALS.lock() {
            list.retain(|p| *p != self.0);
        }
    }
}

/// Makes SIGINT, SIGTERM and SIGHUP remove this process's uncommitted temporary output
/// files, then end the process as the signal would have (exit status 128 + signal). For
/// the offline commands (`triangulate`, `replay`, `export`, `detect`, `calibrate` from a
/// recording), which have no signal handling of their own; not for processes whose
/// SIGINT means "stop cleanly" (a live run). Call once, early.
pub fn remove_partials_on_signals() -> io::Result<()> {
    use signal_hook::consts::{SIGHUP, SIGINT, SIGTERM};
    let mut signals = signal_hook::iterator::Signals::new([SIGINT, SIGTERM, SIGHUP])?;
    std::thread::Builder::new()
        .name("ocellus-partials".into())
        .spawn(move || {
            if let Some(signal) = signals.forever().next() {
                // Held until the process ends: no output registers a new file meanwhile. (A
                // commit racing with this either renamed its file first, and the removal
                // finds nothing, or loses it, and the target stays as it was.)
                let list = PARTIALS.lock();
                if let Ok(list) = &list {
                    for p in list.iter() {
                        let _ = std::fs::remove_file(p);
                    }
                }
                let _ = signal_hook::low_level::emulate_default_handler(signal);
                std::process::exit(128 + signal);
            }
        })?;
    Ok(())
}

/// Writes `bytes` to `path` as one [`Output`].
pub fn write(path: impl AsRef<Path>, bytes: &[u8], replace: Replace) -> Result<(), OutputError> {
    let mut out = Output::create(path, replace)?;
    out.write_all(bytes).map_err(io_err(out.path(), "write"))?;
    out.commit()
}

/// Largest configuration file read (rig, calibration, registration): 4 MiB. A 16-camera
/// calibration with its reports is tens of kB; anything larger is not one (a rig naming
/// `calibration = "/dev/zero"` used to read until memory ran out).
pub const MAX_CONFIG_BYTES: u64 = 4 << 20;

/// Reads the text file at `path`, refusing one longer than `limit` bytes (an endless
/// device or FIFO too) with an [`io::ErrorKind::FileTooLarge`] error that says so.
pub fn read_bounded(path: impl AsRef<Path>, limit: u64) -> io::Result<String> {
    use std::io::Read;
    let file = File::open(path.as_ref())?;
    let mut text = String::new();
    file.take(limit.saturating_add(1))
        .read_to_string(&mut text)?;
    if text.len() as u64 > limit {
        return Err(io::Error::new(
            io::ErrorKind::FileTooLarge,
            format!(
                "longer than {} — not a configuration file (a device or a wrong path?)",
                size_text(limit)
            ),
        ));
    }
    Ok(text)
}

fn size_text(bytes: u64) -> String {
    if bytes >= 1 << 20 && bytes.is_multiple_of(1 << 20) {
        format!("{} MiB", bytes >> 20)
    } else if bytes >= 1 << 10 && bytes.is_multiple_of(1 << 10) {
        format!("{} KiB", bytes >> 10)
    } else {
        format!("{bytes} bytes")
    }
}

/// At most `max_chars` characters of `value` for an error message: a longer value is cut
/// and ends with `… (N bytes)`, so a 30 MB field is not echoed whole on stderr. Applied
/// line by line, so a multi-line message (a TOML parse error quoting its line) keeps its
/// shape.
pub fn excerpt(value: &str, max_chars: usize) -> String {
    let mut out = String::with_capacity(value.len().min(4 * max_chars));
    for (i, line) in value.split('\n').enumerate() {
        if i > 0 {
            out.push('\n');
        }
        match line.char_indices().nth(max_chars) {
            None => out.push_str(line),
            Some((cut, _)) => {
                out.push_str(&line[..cut]);
                out.push_str(&format!("… ({} bytes)", line.len()));
            }
        }
    }
    out
}

/// The length [`excerpt`] cuts error-message values to.
pub const EXCERPT_CHARS: usize = 120;

//! Applying the rig's `[realtime]` settings ([`crate::rig::realtime`]) in the process and
//! thread that runs each hot loop, and saying what took: every setting comes back as an
//! [`Outcome`], applied or refused with the reason (and what would let it apply), logged
//! at start-up and kept for the run's summary. [`observe`] reads back from `/proc` what is
//! in effect for every thread of a process, the capture processes included, so the
//! summary reports the state of the threads and not only what was asked.
//!
//! - Priorities: `sched_setscheduler(SCHED_FIFO | SCHED_RR)` on the calling thread, with
//!   `SCHED_RESET_ON_FORK`, so that threads and processes it starts (the capture
//!   processes a fusion thread restarts) begin at normal priority and apply their own.
//! - CPU sets: `sched_setaffinity` on the calling thread. Affinity is inherited, so the
//!   mask the process started with is kept ([`startup_cpus`]) and a restarted capture
//!   process is given it back before it runs ([`unpinned_children`]).
//! - `mlockall(MCL_CURRENT | MCL_FUTURE)` for the process; the stack pre-fault and the
//!   timer slack per thread.

use std::io;
use std::num::NonZeroU64;
use std::os::unix::process::CommandExt;
use std::process::Command;
use std::sync::OnceLock;

use rustix::thread::CpuSet;
use serde::Serialize;

use crate::rig::realtime::{Policy, RealtimeSettings, Role};

/// What became of one setting.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Outcome {
    /// Whose setting: `capture`, `fusion` or `servo`.
    pub role: Role,
    /// The thread it was applied in (`fusion`, `fusion-detect-1`, `capture cam_a`, …), or
    /// `process` for a process-wide one.
    pub thread: String,
    /// `priority`, `cpus`, `lock_memory`, `prefault_stack`, `timer_slack`.
    pub setting: &'static str,
    /// What was asked, as it reads (`SCHED_FIFO 70`, `[0, 1]`, `256 KiB`).
    pub value: String,
    /// Whether it took.
    pub applied: bool,
    /// Why not, and what would let it (a capability, an rlimit); `None` when applied.
    pub reason: Option<String>,
}

impl std::fmt::Display for Outcome {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        if self.thread == self.role.name() {
            write!(f, "{}: ", self.thread)?;
        } else {
            write!(f, "{} {}: ", self.role.name(), self.thread)?;
        }
        write!(f, "{} = {}: ", self.setting, self.value)?;
        match &self.reason {
            None => f.write_str("applied"),
            Some(r) => write!(f, "refused ({r})"),
        }
    }
}

impl Outcome {
    fn new(
        role: Role,
        thread: &str,
        setting: &'static str,
        value: String,
        result: Result<(), String>,
    ) -> Self {
        Outcome {
            role,
            thread: thread.to_owned(),
            setting,
            value,
            applied: result.is_ok(),
            reason: result.err(),
        }
    }
}

/// Logs each outcome: applied ones at info, refused ones as warnings.
pub fn log(outcomes: &[Outcome]) {
    for o in outcomes {
        if o.applied {
            tracing::info!("realtime: {o}");
        } else {
            tracing::warn!("realtime: {o}");
        }
    }
}

/// `mlockall(MCL_CURRENT | MCL_FUTURE)` if the settings ask for it (for the process that
/// runs `role`); `None` when they do not.
pub fn lock_memory(settings: &RealtimeSettings, role: Role) -> Option<Outcome> {
    if !settings.lock_memory {
        return None;
    }
    let result = rustix::mm::mlockall(
        rustix::mm::MlockAllFlags::CURRENT | rustix::mm::MlockAllFlags::FUTURE,
    )
    .map_err(|e| {
        let limit = rustix::process::getrlimit(rustix::process::Resource::Memlock);
        let limit = limit
            .current
            .map_or("unlimited".to_owned(), |b| format!("{} KiB", b / 1024));
        format!(
            "{}: RLIMIT_MEMLOCK is {limit} and the process maps {} KiB; needs CAP_IPC_LOCK \
             (root) or a higher memlock limit",
            io::Error::from(e),
            mapped_kib().map_or("?".to_owned(), |k| k.to_string())
        )
    });
    Some(Outcome::new(
        role,
        "process",
        "lock_memory",
        "mlockall(MCL_CURRENT | MCL_FUTURE)".into(),
        result,
    ))
}

/// Where the kernel takes CPU wake-up latency requests (PM QoS).
pub const CPU_LATENCY_PATH: &str = "/dev/cpu_dma_latency";

/// A PM QoS request on the CPUs' wake-up latency, in force while this is alive: the
/// kernel drops the request when the file is closed, by drop or by the process's end.
#[derive(Debug)]
pub struct CpuLatency {
    _file: std::fs::File,
}

/// Asks the kernel to keep every CPU's wake-up latency at or below
/// `realtime.cpu_latency_us` (writing it to [`CPU_LATENCY_PATH`]), if the settings ask;
/// `None` when they do not. The request holds while the returned guard lives.
pub fn cpu_latency(
    settings: &RealtimeSettings,
    role: Role,
) -> Option<(Outcome, Option<CpuLatency>)> {
    let us = settings.cpu_latency_us?;
    let result = request_cpu_latency(std::path::Path::new(CPU_LATENCY_PATH), us);
    let (result, guard) = match result {
        Ok(g) => (Ok(()), Some(g)),
        Err(e) => (Err(e), None),
    };
    Some((
        Outcome::new(role, "process", "cpu_latency", format!("{us} µs"), result),
        guard,
    ))
}

fn request_cpu_latency(path: &std::path::Path, us: u32) -> Result<CpuLatency, String> {
    use std::io::Write;
    let value = i32::try_from(us).map_err(|_| format!("{us} µs does not fit the request"))?;
    let mut file = std::fs::OpenOptions::new()
        .write(true)
        .open(path)
        .map_err(|e| {
            let hint = if e.kind() == io::ErrorKind::PermissionDenied {
                " (the file is root's: run as root, or give the user write access to it)"
            } else {
                ""
            };
            format!("{}: {e}{hint}", path.display())
        })?;
    // The device takes the value as a native 32-bit integer.
    file.write_all(&value.to_ne_bytes())
        .map_err(|e| format!("{}: write: {e}", path.display()))?;
    Ok(CpuLatency { _file: file })
}

fn mapped_kib() -> Option<u64> {
    status_kib(
        &std::fs::read_to_string("/proc/self/status").ok()?,
        "VmSize:",
    )
}

fn status_kib(status: &str, key: &str) -> Option<u64> {
    status
        .lines()
        .find_map(|l| l.strip_prefix(key))?
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// The CPU set this process had before any setting changed it (taken on first use: call
/// it before pinning a thread that later starts processes).
pub fn startup_cpus() -> Option<&'static CpuSet> {
    static STARTUP: OnceLock<Option<CpuSet>> = OnceLock::new();
    STARTUP
        .get_or_init(|| rustix::thread::sched_getaffinity(None).ok())
        .as_ref()
}

/// Makes the child `cmd` starts run on [`startup_cpus`] (a thread pinned by `[realtime]`
/// must not pass its CPU set on to a capture process it restarts: the child applies its
/// own). Its priority needs nothing: `SCHED_RESET_ON_FORK` resets it.
pub fn unpinned_children(cmd: &mut Command) {
    let Some(cpus) = startup_cpus().cloned() else {
        return;
    };
    // SAFETY: the closure runs between fork and exec; sched_setaffinity(2) is an
    // async-signal-safe system call, `cpus` was copied before the fork, and it allocates
    // nothing.
    #[allow(unsafe_code)]
    unsafe {
        cmd.pre_exec(move || {
            rustix::thread::sched_setaffinity(None, &cpus).map_err(io::Error::from)
        });
    }
}

/// Applies `role`'s thread settings to the calling thread (named `thread` in the
/// outcomes): CPU set, priority, timer slack, stack pre-fault.
pub fn apply_thread(settings: &RealtimeSettings, role: Role, thread: &str) -> Vec<Outcome> {
    let _ = startup_cpus();
    let t = settings.thread(role);
    let mut out = Vec::new();
    if let Some(cpus) = &t.cpus {
        out.push(Outcome::new(
            role,
            thread,
            "cpus",
            format!("{cpus:?}"),
            set_cpus(cpus),
        ));
    }
    if let Some(p) = t.priority {
        out.push(Outcome::new(
            role,
            thread,
            "priority",
            format!("{} {p}", settings.policy.name()),
            set_priority(settings.policy, p),
        ));
    }
    if let Some(v) = NonZeroU64::new(settings.timer_slack_ns) {
        let ns = v.get();
        let result = rustix::thread::set_current_timer_slack(Some(v))
            .map_err(|e| io::Error::from(e).to_string());
        out.push(Outcome::new(
            role,
            thread,
            "timer_slack",
            format!("{ns} ns"),
            result,
        ));
    }
    if settings.prefault_stack_kib > 0 {
        touch_stack(settings.prefault_stack_kib.div_ceil(STACK_CHUNK_KIB));
        out.push(Outcome::new(
            role,
            thread,
            "prefault_stack",
            format!("{} KiB", settings.prefault_stack_kib),
            Ok(()),
        ));
    }
    out
}

const STACK_CHUNK_KIB: u32 = 16;

/// Writes `chunks` × 16 KiB of this thread's stack, so that those pages are resident
/// before the loop needs them.
#[inline(never)]
fn touch_stack(chunks: u32) {
    let mut buf = [0u8; STACK_CHUNK_KIB as usize * 1024];
    std::hint::black_box(&mut buf);
    if chunks > 1 {
        touch_stack(chunks - 1);
    }
    std::hint::black_box(&buf);
}

fn online_cpus() -> Option<Vec<usize>> {
    parse_cpu_list(
        std::fs::read_to_string("/sys/devices/system/cpu/online")
            .ok()?
            .trim(),
    )
}

/// `0-3,6,8-9` → [0, 1, 2, 3, 6, 8, 9].
pub fn parse_cpu_list(s: &str) -> Option<Vec<usize>> {
    let mut out = Vec::new();
    for part in s.split(',').filter(|p| !p.is_empty()) {
        match part.split_once('-') {
            Some((a, b)) => {
                let (a, b): (usize, usize) = (a.trim().parse().ok()?, b.trim().parse().ok()?);
                if b < a || b > crate::rig::realtime::MAX_CPU {
                    return None;
                }
                out.extend(a..=b);
            }
            None => out.push(part.trim().parse().ok()?),
        }
    }
    Some(out)
}

fn set_cpus(cpus: &[usize]) -> Result<(), String> {
    if let Some(online) = online_cpus()
        && let Some(c) = cpus.iter().find(|c| !online.contains(c))
    {
        return Err(format!("CPU {c} is not online (online: {online:?})"));
    }
    let mut set = CpuSet::new();
    for &c in cpus {
        set.set(c);
    }
    rustix::thread::sched_setaffinity(None, &set).map_err(|e| {
        format!(
            "{} (a cgroup cpuset or the start-up mask may exclude them)",
            io::Error::from(e)
        )
    })
}

/// How much a background thread yields to the run's others ([`background`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Background {
    /// `SCHED_IDLE`: runs only on CPU time no other thread wants.
    Idle,
    /// `SCHED_OTHER` at this nice value (1–19): gets a share of a busy CPU, a small one.
    Nice(i8),
}

/// Lowers the calling thread's scheduling for work that must never delay the hot path
/// (the UI's camera thumbnails and its pages' sockets). Needs no privilege: a thread may
/// always lower itself. Threads it starts afterwards inherit it.
pub fn background(how: Background) -> Result<(), String> {
    match how {
        Background::Idle => {
            let param = libc::sched_param { sched_priority: 0 };
            // SAFETY: as in `set_priority`: sched_setscheduler(2) reads a valid local and
            // changes only the calling thread's policy.
            #[allow(unsafe_code)]
            let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_IDLE, &param) };
            if rc != 0 {
                return Err(format!("SCHED_IDLE: {}", io::Error::last_os_error()));
            }
        }
        Background::Nice(n) => {
            // SAFETY: sched_setattr(2) would be as good; setpriority(2) with PRIO_PROCESS
            // and the caller's thread id sets that thread's nice value (per thread on
            // Linux), reading no memory of ours.
            #[allow(unsafe_code)]
            let rc = unsafe {
                let tid = libc::gettid() as libc::id_t;
                libc::setpriority(libc::PRIO_PROCESS, tid, i32::from(n.clamp(1, 19)))
            };
            if rc != 0 {
                return Err(format!("nice {n}: {}", io::Error::last_os_error()));
            }
        }
    }
    Ok(())
}

/// Gives `role`'s priority and CPU set to the threads of this process whose name starts
/// with `prefix`: a library's own threads that do an output's work (RustDDS sends from
/// its participant thread, not from the caller of `write`).
pub fn apply_to_threads_named(
    settings: &RealtimeSettings,
    role: Role,
    prefix: &str,
) -> Vec<Outcome> {
    let t = settings.thread(role);
    if t.priority.is_none() && t.cpus.is_none() {
        return Vec::new();
    }
    let Ok(tasks) = std::fs::read_dir("/proc/self/task") else {
        return Vec::new();
    };
    let mut out = Vec::new();
    for task in tasks.flatten() {
        let Ok(comm) = std::fs::read_to_string(task.path().join("comm")) else {
            continue;
        };
        let comm = comm.trim_end();
        let Some(tid) = task
            .file_name()
            .to_str()
            .and_then(|s| s.parse::<i32>().ok())
        else {
            continue;
        };
        if !comm.starts_with(prefix) {
            continue;
        }
        if let Some(cpus) = &t.cpus {
            let mut set = CpuSet::new();
            for &c in cpus {
                set.set(c);
            }
            let result =
                rustix::thread::sched_setaffinity(rustix::thread::Pid::from_raw(tid), &set)
                    .map_err(|e| io::Error::from(e).to_string());
            out.push(Outcome::new(
                role,
                comm,
                "cpus",
                format!("{cpus:?}"),
                result,
            ));
        }
        if let Some(p) = t.priority {
            out.push(Outcome::new(
                role,
                comm,
                "priority",
                format!("{} {p}", settings.policy.name()),
                set_priority_of(tid, settings.policy, p),
            ));
        }
    }
    out
}

fn set_priority(policy: Policy, priority: u8) -> Result<(), String> {
    set_priority_of(0, policy, priority)
}

/// `sched_setscheduler` on thread `tid` of this process (0: the calling thread).
fn set_priority_of(tid: i32, policy: Policy, priority: u8) -> Result<(), String> {
    let raw = match policy {
        Policy::Fifo => libc::SCHED_FIFO,
        Policy::Rr => libc::SCHED_RR,
    };
    let param = libc::sched_param {
        sched_priority: i32::from(priority),
    };
    // The engine's one scheduling call, not wrapped by rustix.
    // SAFETY: sched_setscheduler(2) reads `param`, a valid local, and changes only the
    // policy of thread `tid` (0: the caller); it touches no memory of ours.
    #[allow(unsafe_code)]
    let rc = unsafe { libc::sched_setscheduler(tid, raw | libc::SCHED_RESET_ON_FORK, &param) };
    if rc == 0 {
        return Ok(());
    }
    let e = io::Error::last_os_error();
    let rtprio = rustix::process::getrlimit(rustix::process::Resource::Rtprio)
        .current
        .map_or("unlimited".to_owned(), |v| v.to_string());
    Err(format!(
        "{e}: needs CAP_SYS_NICE (root) or RLIMIT_RTPRIO ≥ {priority} (it is {rtprio}; \
         e.g. `@realtime - rtprio 95` in /etc/security/limits.conf)"
    ))
}

/// What the rig's settings get on this machine, as this user: each role's thread
/// settings applied on a scratch thread of its own, and `lock_memory` for this process
/// (unlocked again afterwards). For `ocellus realtime --rig`: checking a rig before a
/// session, not running it.
pub fn check(settings: &RealtimeSettings) -> Vec<Outcome> {
    let mut out: Vec<Outcome> = lock_memory(settings, Role::Fusion).into_iter().collect();
    if out.first().is_some_and(|o| o.applied) {
        let _ = rustix::mm::munlockall();
    }
    // The request is dropped again with its guard, at the end of this statement.
    out.extend(cpu_latency(settings, Role::Fusion).map(|(o, _)| o));
    for role in Role::ALL {
        let s = settings.clone();
        let name = "check thread".to_owned();
        match std::thread::Builder::new()
            .name(role.name().into())
            .spawn(move || apply_thread(&s, role, &name))
            .map(std::thread::JoinHandle::join)
        {
            Ok(Ok(v)) => out.extend(v),
            _ => out.push(Outcome::new(
                role,
                role.name(),
                "thread",
                String::new(),
                Err("could not start a thread to check on".into()),
            )),
        }
    }
    out
}

/// What is in effect for one thread, read from `/proc`.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ThreadState {
    /// Thread ID.
    pub tid: u32,
    /// Its name (`comm`).
    pub name: String,
    /// `SCHED_OTHER`, `SCHED_FIFO`, `SCHED_RR`, `SCHED_BATCH`, `SCHED_IDLE`, … .
    pub policy: String,
    /// Real-time priority (0 under a normal policy).
    pub priority: u32,
    /// The CPUs it may run on (`Cpus_allowed_list`).
    pub cpus: String,
}

/// What is in effect for one process.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ProcessState {
    /// What it is (`fusion`, `capture cam_a`).
    pub process: String,
    /// Process ID.
    pub pid: u32,
    /// Locked memory, KiB (`VmLck`).
    pub locked_kib: u64,
    /// Resident memory, KiB (`VmRSS`).
    pub resident_kib: u64,
    /// Its threads.
    pub threads: Vec<ThreadState>,
}

fn policy_name(p: u32) -> String {
    match p {
        0 => "SCHED_OTHER".into(),
        1 => "SCHED_FIFO".into(),
        2 => "SCHED_RR".into(),
        3 => "SCHED_BATCH".into(),
        5 => "SCHED_IDLE".into(),
        6 => "SCHED_DEADLINE".into(),
        other => format!("policy {other}"),
    }
}

/// `(comm, rt_priority, policy)` of a `/proc/…/stat` line (fields 2, 40 and 41).
fn parse_stat(stat: &str) -> Option<(String, u32, u32)> {
    let open = stat.find('(')?;
    let close = stat.rfind(')')?;
    let name = stat.get(open + 1..close)?.to_owned();
    // After ") " come fields 3 (state) onwards: field k is at index k - 3.
    let fields: Vec<&str> = stat.get(close + 1..)?.split_whitespace().collect();
    let rt_priority = fields.get(40 - 3)?.parse().ok()?;
    let policy = fields.get(41 - 3)?.parse().ok()?;
    Some((name, rt_priority, policy))
}

/// Reads what is in effect for process `pid` (named `process` in the report): each
/// thread's policy, priority and CPU set, and the locked and resident memory. `None` if
/// the process is gone.
pub fn observe(process: &str, pid: u32) -> Option<ProcessState> {
    let base = format!("/proc/{pid}");
    let status = std::fs::read_to_string(format!("{base}/status")).ok()?;
    let mut threads = Vec::new();
    let mut tids: Vec<u32> = std::fs::read_dir(format!("{base}/task"))
        .ok()?
        .filter_map(|e| e.ok()?.file_name().to_str()?.parse().ok())
        .collect();
    tids.sort_unstable();
    for tid in tids {
        let dir = format!("{base}/task/{tid}");
        let Some((name, priority, policy)) = std::fs::read_to_string(format!("{dir}/stat"))
            .ok()
            .as_deref()
            .and_then(parse_stat)
        else {
            continue; // exited meanwhile
        };
        let cpus = std::fs::read_to_string(format!("{dir}/status"))
            .ok()
            .and_then(|s| {
                s.lines()
                    .find_map(|l| l.strip_prefix("Cpus_allowed_list:"))
                    .map(|v| v.trim().to_owned())
            })
            .unwrap_or_default();
        threads.push(ThreadState {
            tid,
            name,
            policy: policy_name(policy),
            priority,
            cpus,
        });
    }
    Some(ProcessState {
        process: process.to_owned(),
        pid,
        locked_kib: status_kib(&status, "VmLck:").unwrap_or(0),
        resident_kib: status_kib(&status, "VmRSS:").unwrap_or(0),
        threads,
    })
}

/// The realtime part of a run's summary: the rig's settings, what became of each when
/// it was applied, and what was in effect at the end.
#[derive(Debug, Clone, Serialize)]
pub struct RealtimeReport {
    /// The rig's `[realtime]`.
    pub settings: RealtimeSettings,
    /// Each setting the launcher's own threads applied (the capture processes log theirs;
    /// `observed` shows their state).
    pub outcomes: Vec<Outcome>,
    /// Every process of the run and its threads, read from `/proc` before shutdown.
    pub observed: Vec<ProcessState>,
}

impl RealtimeReport {
    /// Settings refused in the launcher's threads.
    pub fn refused(&self) -> usize {
        self.outcomes.iter().filter(|o| !o.applied).count()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::realtime::ThreadSettings;

    #[test]
    fn a_cpu_latency_request_is_the_value_as_the_kernel_reads_it() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("cpu_dma_latency");
        std::fs::write(&path, b"").unwrap();
        let guard = request_cpu_latency(&path, 20).unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), 20i32.to_ne_bytes());
        drop(guard);
        // No device: refused, naming the file; the settings' absence asks nothing.
        let e = request_cpu_latency(&dir.path().join("none"), 0).unwrap_err();
        assert!(e.contains("none"), "{e}");
        assert!(cpu_latency(&RealtimeSettings::default(), Role::Fusion).is_none());
    }

    #[test]
    fn cpu_lists_parse() {
        assert_eq!(parse_cpu_list("0-3,6,8-9"), Some(vec![0, 1, 2, 3, 6, 8, 9]));
        assert_eq!(parse_cpu_list("0"), Some(vec![0]));
        assert_eq!(parse_cpu_list("3-1"), None);
        assert_eq!(parse_cpu_list("x"), None);
    }

    #[test]
    fn stat_lines_parse_with_odd_names() {
        // A comm with a space and a parenthesis, as /proc prints it.
        let mut line = "1234 (my (odd) name) S".to_owned();
        for k in 4..=52 {
            line.push_str(&format!(
                " {}",
                if k == 40 {
                    70
                } else if k == 41 {
                    1
                } else {
                    k
                }
            ));
        }
        assert_eq!(parse_stat(&line), Some(("my (odd) name".to_owned(), 70, 1)));
    }

    #[test]
    fn a_thread_reads_back_what_it_applied() {
        // In a thread of its own: the test harness's threads keep their settings.
        std::thread::spawn(|| {
            let online = online_cpus().unwrap();
            let cpu = *online.last().unwrap();
            let settings = RealtimeSettings {
                fusion: ThreadSettings {
                    priority: None,
                    cpus: Some(vec![cpu]),
                },
                timer_slack_ns: 2000,
                ..RealtimeSettings::default()
            };
            let out = apply_thread(&settings, Role::Fusion, "test");
            assert!(out.iter().all(|o| o.applied), "{out:?}");
            assert_eq!(rustix::thread::current_timer_slack().unwrap(), 2000);
            let me = rustix::thread::gettid().as_raw_nonzero().get() as u32;
            let state = observe("test", std::process::id()).unwrap();
            let t = state.threads.iter().find(|t| t.tid == me).unwrap();
            assert_eq!(t.cpus, cpu.to_string());
            assert_eq!(t.policy, "SCHED_OTHER");
            // A CPU that is not there is refused, naming it.
            let bad = RealtimeSettings {
                fusion: ThreadSettings {
                    priority: None,
                    cpus: Some(vec![1000]),
                },
                ..RealtimeSettings::off()
            };
            let out = apply_thread(&bad, Role::Fusion, "test");
            assert!(!out[0].applied);
            assert!(
                out[0].reason.as_deref().unwrap().contains("CPU 1000"),
                "{out:?}"
            );
        })
        .join()
        .unwrap();
    }

    #[test]
    fn the_default_settings_apply_without_privileges() {
        std::thread::spawn(|| {
            let out = apply_thread(&RealtimeSettings::default(), Role::Capture, "test");
            let names: Vec<_> = out.iter().map(|o| o.setting).collect();
            assert_eq!(names, ["timer_slack", "prefault_stack"]);
            assert!(out.iter().all(|o| o.applied), "{out:?}");
            assert!(lock_memory(&RealtimeSettings::default(), Role::Capture).is_none());
        })
        .join()
        .unwrap();
    }
}

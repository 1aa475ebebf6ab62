//! Termination signals, handled the same way in every Ocellus process (the launcher and
//! its capture and sim children).
//!
//! - SIGINT and SIGTERM are caught by iceoryx2's handler: a node's `wait` and a WaitSet
//!   report them as a *termination request*. iceoryx2 keeps only the last signal and the
//!   first check consumes it, so whoever sees it calls [`note_termination`] and every
//!   other loop of the process reads the sticky [`stop_requested`].
//! - SIGHUP (the terminal closed, the ssh session dropped) is a termination request too:
//!   [`install`] makes it set the flag and send the process a SIGTERM.
//! - Any other signal that interrupts a wait (SIGCONT after Ctrl-Z, SIGTSTP, SIGUSR1, a
//!   debugger) is *not* a stop: a wait that returns `Interrupt` is simply waited again.
//! - Children die with their parent: [`die_with_parent`] makes a child get SIGTERM when
//!   the launcher dies, even by SIGKILL, so no capture or sim process outlives its run.

use std::os::unix::process::CommandExt;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};

use rustix::process::Signal;

static STOP: AtomicBool = AtomicBool::new(false);

/// This process's parent when [`install`] ran (0 before).
static PARENT_AT_START: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);

/// Whether the process that started this one has died since [`install`] (this one was
/// re-parented): a child of a launcher killed by SIGKILL, which must then clean up what
/// the launcher could not.
pub fn orphaned() -> bool {
    let at_start = PARENT_AT_START.load(Ordering::SeqCst);
    at_start != 0 && std::os::unix::process::parent_id() != at_start
}

/// Makes SIGHUP a termination request (sets the flag, then SIGTERM to this process). Call
/// once, first thing in `main`.
pub fn install() -> std::io::Result<()> {
    PARENT_AT_START.store(std::os::unix::process::parent_id(), Ordering::SeqCst);
    // The one unsafe block of the engine besides `die_with_parent`: registering a signal
    // handler is unsafe by nature.
    // SAFETY: the action only stores to an atomic and calls kill(2): both are
    // async-signal-safe, and it touches nothing the interrupted code may hold.
    #[allow(unsafe_code)]
    unsafe {
        signal_hook::low_level::register(signal_hook::consts::SIGHUP, || {
            STOP.store(true, Ordering::SeqCst);
            let _ = rustix::process::kill_process(rustix::process::getpid(), Signal::TERM);
        })?;
    }
    Ok(())
}

/// Records a termination request that iceoryx2 reported (and so consumed).
pub fn note_termination() {
    STOP.store(true, Ordering::SeqCst);
}

/// Whether a termination signal (SIGINT, SIGTERM, SIGHUP) has arrived in this process.
/// Stays true.
pub fn stop_requested() -> bool {
    STOP.load(Ordering::SeqCst)
}

/// A flag the next SIGINT, SIGTERM or SIGHUP sets, from now on (an earlier one, which
/// [`stop_requested`] keeps, does not count): e.g. to keep a result on show until the
/// user is done with it. The handlers already installed still run.
pub fn next_request() -> std::io::Result<std::sync::Arc<AtomicBool>> {
    let flag = std::sync::Arc::new(AtomicBool::new(false));
    for sig in [
        signal_hook::consts::SIGINT,
        signal_hook::consts::SIGTERM,
        signal_hook::consts::SIGHUP,
    ] {
        signal_hook::flag::register(sig, flag.clone())?;
    }
    Ok(flag)
}

/// Makes the child `cmd` starts receive SIGTERM when this thread's process dies (Linux
/// `PR_SET_PDEATHSIG`), and refuse to start if the parent has already gone by the time it
/// runs. The death signal follows the *thread* that spawns: spawn from the launcher's
/// long-lived thread (the one that also stops the children), not from a worker.
pub fn die_with_parent(cmd: &mut Command) {
    let parent = rustix::process::getpid();
    // SAFETY: the closure runs between fork and exec; prctl(2) and getppid(2) are
    // async-signal-safe system calls, and it allocates nothing.
    #[allow(unsafe_code)]
    unsafe {
        cmd.pre_exec(move || {
            rustix::process::set_parent_process_death_signal(Some(Signal::TERM))?;
            if rustix::process::getppid() != Some(parent) {
                return Err(std::io::Error::other("the parent process has exited"));
            }
            Ok(())
        });
    }
}

/// Polls `node` for a termination request without blocking: true once SIGINT, SIGTERM or
/// SIGHUP has arrived (here or seen by another loop of this process), false for any
/// other interruption.
pub fn terminated<S: iceoryx2::service::Service>(node: &iceoryx2::node::Node<S>) -> bool {
    match node.wait(std::time::Duration::ZERO) {
        Err(iceoryx2::node::NodeWaitFailure::TerminationRequest) => {
            note_termination();
            true
        }
        Ok(()) | Err(iceoryx2::node::NodeWaitFailure::Interrupt) => stop_requested(),
    }
}

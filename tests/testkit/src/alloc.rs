//! [`Counting`]: the system allocator with a per-thread count of allocations, for tests
//! that hold a hot path to "no allocation per frame". A test binary installs it with
//!
//! ```ignore
//! #[global_allocator]
//! static ALLOC: ocellus_testkit::alloc::Counting = ocellus_testkit::alloc::Counting;
//! ```
//!
//! and compares [`count`] before and after the warmed-up loop. The count is the calling
//! thread's own (`alloc` and `realloc`; `dealloc` is free), so tests running in parallel
//! and background threads (a writer thread, iceoryx2's) do not disturb it; a path that
//! hands work to another thread is held to "allocates nothing on the caller's thread",
//! which is the claim the fusion and camera loops make.
#![allow(unsafe_code)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;

thread_local! {
    static COUNT: Cell<u64> = const { Cell::new(0) };
    /// [`trap`]: print where each allocation comes from.
    static TRAP: Cell<bool> = const { Cell::new(false) };
    /// Inside the trap's own printing (which allocates).
    static IN_TRAP: Cell<bool> = const { Cell::new(false) };
}

/// The system allocator, counting (see the module docs).
#[derive(Debug, Clone, Copy, Default)]
pub struct Counting;

// SAFETY: forwards to the system allocator unchanged; only bumps a thread-local counter
// (const-initialised, no destructor, so touching it never allocates).
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        bump();
        // SAFETY: same contract as ours.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        bump();
        // SAFETY: same contract as ours.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as ours.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        bump();
        // SAFETY: same contract as ours.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

fn bump() {
    if IN_TRAP.try_with(Cell::get).unwrap_or(true) {
        return;
    }
    // `try_with`: during thread teardown the slot may be gone; those are not counted.
    let _ = COUNT.try_with(|c| c.set(c.get() + 1));
    // Not while panicking: the panic hook may hold std's backtrace lock, which
    // `force_capture` takes too (a hang instead of a failed test).
    if TRAP.try_with(Cell::get).unwrap_or(false) && !std::thread::panicking() {
        IN_TRAP.with(|t| t.set(true));
        // `writeln!` on a locked stderr, errors ignored: a panic (EPIPE) must not unwind
        // out of the allocator.
        use std::io::Write;
        let _ = writeln!(
            std::io::stderr().lock(),
            "allocation on a counted path:\n{}",
            std::backtrace::Backtrace::force_capture()
        );
        IN_TRAP.with(|t| t.set(false));
    }
}

/// While on, every allocation by the calling thread prints its backtrace to stderr (a
/// debugging aid for a failing count; [`counted`] turns it on when the environment
/// variable `OCELLUS_ALLOC_TRAP` is set).
pub fn trap(on: bool) {
    TRAP.with(|t| t.set(on));
}

/// Allocations (and reallocations) by the calling thread so far. Zero forever unless
/// [`Counting`] is the binary's global allocator.
pub fn count() -> u64 {
    COUNT.try_with(Cell::get).unwrap_or(0)
}

/// Runs `f` and returns what it returned and how many allocations the calling thread made
/// meanwhile.
pub fn counted<T>(f: impl FnOnce() -> T) -> (T, u64) {
    /// Turns the trap off however `f` ends (a panic included).
    struct Disarm;
    impl Drop for Disarm {
        fn drop(&mut self) {
            trap(false);
        }
    }
    let armed = std::env::var_os("OCELLUS_ALLOC_TRAP").is_some();
    let before = count();
    let _disarm = Disarm;
    trap(armed);
    let out = f();
    trap(false);
    (out, count() - before)
}

//! A counting global allocator: wraps [`System`] and tracks, per execution, the largest
//! single allocation request and the peak of live bytes above the execution's start.
//!
//! Why: a parser that trusts a header's count ("element vertex 1000000000000") and
//! reserves that much memory is a denial-of-service bug even when the allocation
//! happens to succeed (overcommit) or is freed again before anything is read. The
//! harness sets a per-execution limit ([`begin`]); a request above it is a
//! *header-driven allocation* finding. Because the allocation may fail and abort the
//! process before the harness regains control, the input is written to
//! [`set_emergency_path`]'s file from inside the allocator, the first time per
//! execution the limit is crossed (a reentrancy guard lets that write allocate).
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::io::Write;
use std::path::PathBuf;
use std::sync::atomic::{AtomicPtr, AtomicUsize, Ordering::Relaxed};
use std::sync::OnceLock;

/// The allocator type; installed as `#[global_allocator]` by this crate.
pub struct Counting;

static LIVE: AtomicUsize = AtomicUsize::new(0);
static PEAK: AtomicUsize = AtomicUsize::new(0);
static BASE: AtomicUsize = AtomicUsize::new(0);
static MAX_SINGLE: AtomicUsize = AtomicUsize::new(0);
static LIMIT: AtomicUsize = AtomicUsize::new(usize::MAX);
static OVER: AtomicUsize = AtomicUsize::new(0);
static INPUT_PTR: AtomicPtr<u8> = AtomicPtr::new(std::ptr::null_mut());
static INPUT_LEN: AtomicUsize = AtomicUsize::new(0);
static EMERGENCY: OnceLock<PathBuf> = OnceLock::new();

thread_local! {
    static IN_HOOK: Cell<bool> = const { Cell::new(false) };
}

#[inline]
fn note_alloc(size: usize) {
    let live = LIVE.fetch_add(size, Relaxed) + size;
    PEAK.fetch_max(live, Relaxed);
    MAX_SINGLE.fetch_max(size, Relaxed);
    if size > LIMIT.load(Relaxed) && OVER.fetch_add(1, Relaxed) == 0 {
        save_emergency(size);
    }
}

/// Writes the current input to the emergency file (once per execution). Runs inside
/// the allocator: the guard routes this thread's own allocations straight through.
#[cold]
fn save_emergency(size: usize) {
    let Some(path) = EMERGENCY.get() else { return };
    let ptr = INPUT_PTR.load(Relaxed);
    let len = INPUT_LEN.load(Relaxed);
    if ptr.is_null() || IN_HOOK.with(|g| g.replace(true)) {
        return;
    }
    // SAFETY: `begin` registered a slice the runner keeps alive until `end`.
    let data = unsafe { std::slice::from_raw_parts(ptr, len) };
    if let Ok(mut f) = std::fs::File::create(path) {
        let _ = f.write_all(data);
    }
    let _ = writeln!(
        std::io::stderr(),
        "mesometry-fuzz: allocation of {size} bytes over the limit; input saved to {}",
        path.display()
    );
    if std::env::var_os("MESOMETRY_FUZZ_BACKTRACE").is_some() {
        let _ = writeln!(
            std::io::stderr(),
            "{}",
            std::backtrace::Backtrace::force_capture()
        );
    }
    IN_HOOK.with(|g| g.set(false));
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note_alloc(layout.size());
        System.alloc(layout)
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note_alloc(layout.size());
        System.alloc_zeroed(layout)
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        LIVE.fetch_sub(layout.size(), Relaxed);
        System.dealloc(ptr, layout)
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        LIVE.fetch_sub(layout.size(), Relaxed);
        note_alloc(new_size);
        System.realloc(ptr, layout, new_size)
    }
}

/// Where an over-limit input is written from inside the allocator (set once).
pub fn set_emergency_path(path: PathBuf) {
    let _ = EMERGENCY.set(path);
}

/// Starts measuring one execution on `input` with the single-allocation `limit`.
/// `input` must stay alive and unmoved until [`end`].
pub fn begin(input: &[u8], limit: usize) {
    INPUT_PTR.store(input.as_ptr() as *mut u8, Relaxed);
    INPUT_LEN.store(input.len(), Relaxed);
    let live = LIVE.load(Relaxed);
    BASE.store(live, Relaxed);
    PEAK.store(live, Relaxed);
    MAX_SINGLE.store(0, Relaxed);
    OVER.store(0, Relaxed);
    LIMIT.store(limit, Relaxed);
}

/// What one execution allocated.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AllocStats {
    /// Largest single allocation (or reallocation target) in bytes.
    pub max_single: usize,
    /// Peak live bytes above the level at [`begin`].
    pub peak_live: usize,
    /// Requests above the limit.
    pub over_limit: usize,
}

/// Ends the measurement started by [`begin`].
pub fn end() -> AllocStats {
    LIMIT.store(usize::MAX, Relaxed);
    INPUT_PTR.store(std::ptr::null_mut(), Relaxed);
    INPUT_LEN.store(0, Relaxed);
    AllocStats {
        max_single: MAX_SINGLE.load(Relaxed),
        peak_live: PEAK.load(Relaxed).saturating_sub(BASE.load(Relaxed)),
        over_limit: OVER.load(Relaxed),
    }
}

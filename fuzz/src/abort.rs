//! Inputs that abort the process: a stack overflow (Rust's guard-page handler prints
//! "has overflowed its stack" and aborts), an `abort()` in native code, a failed
//! allocation. `catch_unwind` cannot see these, so a `SIGABRT` handler writes the input
//! of the running execution to `abort-current` in the target's findings folder before the
//! process dies; the campaign script renames it to `crash-abort-<hash>`.
//!
//! The handler only calls async-signal-safe functions (`open`, `write`, `close`,
//! `signal`, `raise`) on a buffer whose address and length were published with atomics
//! before the execution started (the harness does not touch the buffer while it runs).
use std::ffi::CString;
use std::sync::atomic::{AtomicPtr, AtomicUsize, Ordering::SeqCst};
use std::sync::OnceLock;

static INPUT_PTR: AtomicPtr<u8> = AtomicPtr::new(std::ptr::null_mut());
static INPUT_LEN: AtomicUsize = AtomicUsize::new(0);
static PATH: OnceLock<CString> = OnceLock::new();

/// Installs the `SIGABRT` handler writing the running input to `path` (once per process;
/// later calls keep the first path).
pub fn install(path: &std::path::Path) {
    let Ok(c) = CString::new(path.as_os_str().as_encoded_bytes()) else { return };
    if PATH.set(c).is_err() {
        return;
    }
    // SAFETY: installs a handler that only makes async-signal-safe calls.
    unsafe {
        libc::signal(libc::SIGABRT, on_abort as extern "C" fn(libc::c_int) as libc::sighandler_t);
    }
}

/// Publishes the input of the execution about to run. `data` must stay alive and
/// unmodified until the next call.
pub fn set_input(data: &[u8]) {
    INPUT_LEN.store(0, SeqCst);
    INPUT_PTR.store(data.as_ptr() as *mut u8, SeqCst);
    INPUT_LEN.store(data.len(), SeqCst);
}

extern "C" fn on_abort(sig: libc::c_int) {
    if let Some(path) = PATH.get() {
        let (ptr, len) = (INPUT_PTR.load(SeqCst), INPUT_LEN.load(SeqCst));
        // SAFETY: async-signal-safe calls on a path and a buffer published beforehand.
        unsafe {
            let fd = libc::open(path.as_ptr(), libc::O_WRONLY | libc::O_CREAT | libc::O_TRUNC, 0o644);
            if fd >= 0 {
                if !ptr.is_null() && len > 0 {
                    let _ = libc::write(fd, ptr as *const libc::c_void, len);
                }
                libc::close(fd);
            }
        }
    }
    // SAFETY: back to the default action, then die of the same signal.
    unsafe {
        libc::signal(sig, libc::SIG_DFL);
        libc::raise(sig);
    }
}

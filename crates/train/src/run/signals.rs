//! SIGINT (Ctrl-C), SIGTERM (`kill`, `timeout`, Slurm, `docker stop`) and SIGHUP (a closed
//! terminal) all ask a run to stop at the next episode boundary, finish its log and write its
//! checkpoint; the exit status is then 128 + the signal (130, 143, 129).
//!
//! A second signal exits at once with that status. Nothing of value is lost: the run checkpoints
//! after every update, and `--resume` closes the log at that checkpoint and continues from it.
//!
//! The handler only touches atomics and calls `write(2)` and `_exit(2)`, which are
//! async-signal-safe.

use std::sync::atomic::{AtomicBool, AtomicI32, AtomicPtr, AtomicUsize, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);
static SIGNAL: AtomicI32 = AtomicI32::new(0);

const NOTE: &[u8] = b"\nsignal received: stopping at the next episode boundary (send it again to exit at once; the last checkpoint is kept)\n";

/// What `replay` says: it has no episodes to finish and no checkpoint.
pub const REPLAY_NOTE: &[u8] =
    b"\nsignal received: stopping the replay server (send it again to exit at once)\n";

/// The line the handler writes (a static buffer, set before the handler is installed).
static NOTE_PTR: AtomicPtr<u8> = AtomicPtr::new(std::ptr::null_mut());
static NOTE_LEN: AtomicUsize = AtomicUsize::new(0);

extern "C" fn on_signal(sig: libc::c_int) {
    if STOP.swap(true, Ordering::SeqCst) {
        // SAFETY: _exit is async-signal-safe and ends the process without running any Rust code.
        unsafe { libc::_exit(128 + sig) }
    }
    SIGNAL.store(sig, Ordering::SeqCst);
    // The line set by `install_with_note` (its length is stored before its pointer).
    let (ptr, len) = (
        NOTE_PTR.load(Ordering::SeqCst),
        NOTE_LEN.load(Ordering::SeqCst),
    );
    let (ptr, len) = if ptr.is_null() {
        (NOTE.as_ptr(), NOTE.len())
    } else {
        (ptr.cast_const(), len)
    };
    // SAFETY: write(2) on stderr with a static buffer is async-signal-safe; a failed write is
    // of no consequence.
    unsafe {
        libc::write(2, ptr.cast(), len);
    }
}

/// [`install`], with `note` as the line written when the first signal arrives (the default
/// speaks of a run: episode boundary, checkpoint).
pub fn install_with_note(note: &'static [u8]) -> &'static AtomicBool {
    NOTE_LEN.store(note.len(), Ordering::SeqCst);
    NOTE_PTR.store(note.as_ptr().cast_mut(), Ordering::SeqCst);
    install()
}

/// Install the handler for SIGINT, SIGTERM and SIGHUP; returns the stop flag it sets.
pub fn install() -> &'static AtomicBool {
    for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
        // SAFETY: a zeroed sigaction is a valid "no flags, empty mask" value; the handler has the
        // signature sa_handler expects and is async-signal-safe (see the module docs).
        unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = on_signal as *const () as libc::sighandler_t;
            action.sa_flags = libc::SA_RESTART;
            libc::sigemptyset(&mut action.sa_mask);
            libc::sigaction(sig, &action, std::ptr::null_mut());
        }
    }
    &STOP
}

/// The exit status for a run stopped by a signal: 128 + its number (130 if none was recorded).
pub fn exit_status() -> u8 {
    match SIGNAL.load(Ordering::SeqCst) {
        0 => 130,
        s => (128 + s).clamp(0, 255) as u8,
    }
}

/// The name of the signal that stopped the run, for messages.
pub fn name() -> &'static str {
    match SIGNAL.load(Ordering::SeqCst) {
        libc::SIGTERM => "SIGTERM",
        libc::SIGHUP => "SIGHUP",
        _ => "Ctrl-C",
    }
}

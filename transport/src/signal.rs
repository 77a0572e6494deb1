//! SIGINT/SIGTERM handling for the transport: a latched flag plus a self-pipe that every blocking
//! wait polls, so a termination request ends any wait promptly and for good.
//!
//! iceoryx2 0.10 has its own handler (`iceoryx2_bb_posix::signal::SignalHandler`), installed
//! lazily the first time anything touches it (node waits, WaitSets, zeroing a new shared-memory
//! segment). It stores only the *last* signal and `termination_requested()` consumes it, and
//! creating shared memory resets it, so a SIGTERM can be lost. We therefore initialise that
//! handler first (so it never re-installs itself over ours later) and then install our own
//! handlers for SIGINT and SIGTERM; iceoryx2 ports run with `SignalHandlingMode::Disabled`.
//!
//! A second SIGINT/SIGTERM terminates the process the default way (for a process stuck outside
//! the transport, or Ctrl-C pressed twice).

use std::os::fd::RawFd;
use std::sync::Once;
use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

static INSTALL: Once = Once::new();
static INTERRUPTED: AtomicBool = AtomicBool::new(false);
static LAST_SIGNAL: AtomicI32 = AtomicI32::new(0);
static PIPE_READ: AtomicI32 = AtomicI32::new(-1);
static PIPE_WRITE: AtomicI32 = AtomicI32::new(-1);

extern "C" fn on_termination_signal(signal: libc::c_int) {
    // Only async-signal-safe operations: atomics, sigaction(2), raise(3) and write(2).
    LAST_SIGNAL.store(signal, Ordering::SeqCst);
    if INTERRUPTED.swap(true, Ordering::SeqCst) {
        // A second request (a stuck process, Ctrl-C pressed twice): terminate the default way.
        // SAFETY: restores the default disposition; the raised signal is delivered once this
        // handler returns.
        unsafe {
            let mut action: libc::sigaction = std::mem::zeroed();
            action.sa_sigaction = libc::SIG_DFL;
            libc::sigaction(signal, &action, std::ptr::null_mut());
            libc::raise(signal);
        }
        return;
    }
    let fd = PIPE_WRITE.load(Ordering::SeqCst);
    if fd >= 0 {
        let byte = 1u8;
        // SAFETY: writes one byte from a valid buffer to a non-blocking pipe; a full pipe is fine
        // (the read end is already readable then).
        unsafe {
            libc::write(fd, (&byte as *const u8).cast(), 1);
        }
    }
}

/// Installs the SIGINT/SIGTERM handlers (once per process). [`crate::Transport::open`]
/// calls it; call it earlier to cover start-up.
pub fn install_signal_handlers() {
    INSTALL.call_once(|| {
        // Let iceoryx2 install its handlers now; they are never installed again afterwards.
        let _ = iceoryx2_bb_posix::signal::SignalHandler::last_signal();

        let mut fds = [-1 as libc::c_int; 2];
        // SAFETY: `fds` has room for the two descriptors pipe2 writes.
        let rc = unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_NONBLOCK | libc::O_CLOEXEC) };
        if rc == 0 {
            PIPE_READ.store(fds[0], Ordering::SeqCst);
            PIPE_WRITE.store(fds[1], Ordering::SeqCst);
        }
        for signal in [libc::SIGINT, libc::SIGTERM] {
            // SAFETY: a zeroed sigaction with a valid handler and an empty mask; no SA_RESTART so
            // blocking calls return EINTR.
            unsafe {
                let mut action: libc::sigaction = std::mem::zeroed();
                action.sa_sigaction = on_termination_signal as *const () as libc::sighandler_t;
                libc::sigemptyset(&mut action.sa_mask);
                action.sa_flags = 0;
                libc::sigaction(signal, &action, std::ptr::null_mut());
            }
        }
    });
}

/// Whether SIGINT or SIGTERM was received since the handlers were installed. Once true, stays true.
pub fn interrupted() -> bool {
    INTERRUPTED.load(Ordering::SeqCst)
}

/// The last termination signal received (`libc::SIGINT` or `libc::SIGTERM`), if any.
pub fn termination_signal() -> Option<i32> {
    match LAST_SIGNAL.load(Ordering::SeqCst) {
        0 => None,
        s => Some(s),
    }
}

/// The read end of the self-pipe (readable for good after a termination signal), if installed.
pub(crate) fn wake_fd() -> Option<RawFd> {
    match PIPE_READ.load(Ordering::SeqCst) {
        -1 => None,
        fd => Some(fd),
    }
}

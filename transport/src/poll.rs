//! `poll(2)` over iceoryx2 event listeners and the signal self-pipe: the one blocking primitive
//! every wait of the transport is built on.

use super::{TransportError, signal};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{FileDescriptorBased, ipc};
use std::os::fd::RawFd;

/// The descriptor a listener's notifications arrive on.
pub(crate) fn fd_of(listener: &Listener<ipc::Service>) -> RawFd {
    // SAFETY: the descriptor is only polled while the listener is alive (borrowed for the wait).
    unsafe { listener.file_descriptor().native_handle() }
}

/// Polls `fds` and the signal self-pipe for input for up to `wait_ms` (-1: no limit); returns
/// which of `fds` are readable. EINTR reads as "nothing readable".
pub(crate) fn poll_fds(
    fds: &[RawFd],
    wait_ms: libc::c_int,
    what: &str,
) -> Result<Vec<bool>, TransportError> {
    let mut set: Vec<libc::pollfd> = fds
        .iter()
        .map(|&fd| libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        })
        .collect();
    if let Some(fd) = signal::wake_fd() {
        set.push(libc::pollfd {
            fd,
            events: libc::POLLIN,
            revents: 0,
        });
    }
    // SAFETY: `set` is a valid array of `set.len()` pollfd entries.
    let rc = unsafe { libc::poll(set.as_mut_ptr(), set.len() as libc::nfds_t, wait_ms) };
    if rc < 0 {
        let err = std::io::Error::last_os_error();
        if err.kind() != std::io::ErrorKind::Interrupted {
            return Err(TransportError::Io {
                op: format!("poll while waiting on {what}"),
                source: err,
            });
        }
    }
    Ok(set[..fds.len()]
        .iter()
        .map(|p| rc > 0 && p.revents != 0)
        .collect())
}

/// Empties a listener's pending notifications.
pub(crate) fn drain(listener: &Listener<ipc::Service>, what: &str) -> Result<(), TransportError> {
    listener
        .try_wait(|_| {})
        .map_err(|e| TransportError::ice("listener drain", what, e))?;
    Ok(())
}

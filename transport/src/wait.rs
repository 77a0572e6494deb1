//! Blocking waits on iceoryx2 event listeners, without polling: one `poll(2)` over the listeners
//! of the awaited subscribers, the control listeners of this process's publishers and the signal
//! self-pipe. While it waits, a process serves the subscribers connecting to its publishers (see
//! [`super::link`]), so a process blocked on its input still hands its last output to a
//! restarted peer.

use super::link::{Attacher, Keeper};
use super::{TransportError, signal};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::{FileDescriptorBased, ipc};
use std::cell::RefCell;
use std::os::fd::RawFd;
use std::rc::{Rc, Weak};
use std::time::{Duration, Instant};

/// The ports of one [`super::Transport`] that its waits serve.
#[derive(Default)]
pub(crate) struct Hub {
    keepers: RefCell<Vec<Weak<dyn Keeper>>>,
    attachers: RefCell<Vec<Weak<dyn Attacher>>>,
}

impl Hub {
    pub(crate) fn register_keeper(&self, keeper: Weak<dyn Keeper>) {
        let mut keepers = self.keepers.borrow_mut();
        keepers.retain(|k| k.strong_count() > 0);
        keepers.push(keeper);
    }

    pub(crate) fn register_attacher(&self, attacher: Weak<dyn Attacher>) {
        let mut attachers = self.attachers.borrow_mut();
        attachers.retain(|a| a.strong_count() > 0);
        attachers.push(attacher);
    }

    fn keepers(&self) -> Vec<Rc<dyn Keeper>> {
        self.keepers
            .borrow()
            .iter()
            .filter_map(Weak::upgrade)
            .collect()
    }

    /// Lets this transport's publishers handle their control events.
    pub(crate) fn serve_keepers(&self) -> Result<(), TransportError> {
        self.keepers().iter().try_for_each(|k| k.serve())
    }

    /// Lets this transport's subscribers attach to new publishers and acknowledge it.
    pub(crate) fn attach_local(&self) -> Result<(), TransportError> {
        let attachers: Vec<_> = self
            .attachers
            .borrow()
            .iter()
            .filter_map(Weak::upgrade)
            .collect();
        attachers.iter().try_for_each(|a| a.attach())
    }
}

/// Something a wait can block on: a subscriber's data listener and its non-blocking check.
pub trait Waitable {
    #[doc(hidden)]
    fn data_listener(&self) -> &Listener<ipc::Service>;
    /// Whether a sample can be received right now without blocking.
    fn has_data(&self) -> Result<bool, TransportError>;
}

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
fn drain(listener: &Listener<ipc::Service>, what: &str) -> Result<(), TransportError> {
    listener
        .try_wait(|_| {})
        .map_err(|e| TransportError::ice("listener drain", what, e))?;
    Ok(())
}

/// Blocks until `ready` yields a value, the timeout passes (`Ok(None)`) or a termination signal
/// arrives (`Err(Interrupted)`). `None` as timeout waits without limit.
pub(crate) fn wait_until<R>(
    hub: &Hub,
    listeners: &[&Listener<ipc::Service>],
    timeout: Option<Duration>,
    what: &str,
    mut ready: impl FnMut() -> Result<Option<R>, TransportError>,
) -> Result<Option<R>, TransportError> {
    let deadline = timeout.map(|t| Instant::now().checked_add(t));
    let mut fds: Vec<RawFd> = Vec::with_capacity(listeners.len() + 4);
    loop {
        if signal::interrupted() {
            return Err(TransportError::Interrupted);
        }
        if let Some(value) = ready()? {
            return Ok(Some(value));
        }
        let wait_ms: libc::c_int = match deadline {
            None | Some(None) => -1,
            Some(Some(deadline)) => {
                let left = deadline.saturating_duration_since(Instant::now());
                if left.is_zero() {
                    return Ok(None);
                }
                // Round up so that a wait never ends just before its deadline.
                left.as_micros().div_ceil(1000).min(i32::MAX as u128) as libc::c_int
            }
        };

        let keepers = hub.keepers();
        fds.clear();
        fds.extend(listeners.iter().map(|l| fd_of(l)));
        fds.extend(keepers.iter().map(|k| fd_of(k.link().control())));
        let readable = poll_fds(&fds, wait_ms, what)?;
        for (listener, _) in listeners.iter().zip(&readable).filter(|(_, r)| **r) {
            drain(listener, what)?;
        }
        for (keeper, _) in keepers
            .iter()
            .zip(&readable[listeners.len()..])
            .filter(|(_, r)| **r)
        {
            keeper.serve()?;
        }
    }
}

/// Waits until one of `sources` has data: `Ok(Some(index))` of the first that has, `Ok(None)` on
/// timeout, `Err(Interrupted)` on SIGINT/SIGTERM.
pub(crate) fn wait_any(
    hub: &Hub,
    sources: &[&dyn Waitable],
    timeout: Option<Duration>,
) -> Result<Option<usize>, TransportError> {
    let listeners: Vec<&Listener<ipc::Service>> =
        sources.iter().map(|s| s.data_listener()).collect();
    wait_until(hub, &listeners, timeout, "several subscribers", || {
        for (i, source) in sources.iter().enumerate() {
            if source.has_data()? {
                return Ok(Some(i));
            }
        }
        Ok(None)
    })
}

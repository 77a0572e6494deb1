//! Blocking waits on iceoryx2 event listeners, without polling: one `poll(2)` over the listeners
//! of the awaited subscribers, the control listeners of this process's publishers and the signal
//! self-pipe. While it waits, a process serves the subscribers connecting to its publishers (see
//! [`super::link`]), so a process blocked on its input still hands its last output to a
//! restarted peer.

use super::hub::Hub;
use super::poll::{drain, fd_of, poll_fds};
use super::{TransportError, signal};
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::ipc;
use std::os::fd::RawFd;
use std::time::{Duration, Instant};

/// Something a wait can block on: a subscriber's data listener and its non-blocking check.
pub trait Waitable {
    #[doc(hidden)]
    fn data_listener(&self) -> &Listener<ipc::Service>;
    /// Whether a sample can be received right now without blocking.
    fn has_data(&self) -> Result<bool, TransportError>;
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
        fds.extend(keepers.iter().map(|k| fd_of(k.control())));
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

//! Inboxes whose messages pass a check of the run's [`ReplayGuard`] first (blocking, or polling
//! as a free-running camera's), so that a message the replay cannot answer ends the service:
//! its receive returns the error, and it neither executes nor publishes anything for that
//! cycle.

use crate::node::ports::{Inbox, PollInbox, PortError};
use crate::run::replay::{GuardError, ReplayGuard};
use imsl_common::msg::PlainMessage;
use std::time::Duration;

/// An inbox whose messages pass a [`ReplayGuard`] check first.
pub struct GuardedInbox<'g, T: PlainMessage, I> {
    inner: I,
    guard: &'g ReplayGuard,
    check: fn(&ReplayGuard, &T) -> Result<(), GuardError>,
}

impl<'g, T: PlainMessage, I> GuardedInbox<'g, T, I> {
    /// `inner`, whose messages must pass `check` of `guard`.
    pub fn new(
        inner: I,
        guard: &'g ReplayGuard,
        check: fn(&ReplayGuard, &T) -> Result<(), GuardError>,
    ) -> Self {
        GuardedInbox {
            inner,
            guard,
            check,
        }
    }
}

impl<T: PlainMessage, I: Inbox<T>> Inbox<T> for GuardedInbox<'_, T, I> {
    fn recv_with<R>(&mut self, f: impl FnOnce(&T) -> R) -> Result<R, PortError> {
        let (guard, check) = (self.guard, self.check);
        self.inner
            .recv_with(|m| check(guard, m).map(|()| f(m)))?
            .map_err(|e| PortError::Transport(guard.fail(e)))
    }
}

impl<T: PlainMessage, I: PollInbox<T>> PollInbox<T> for GuardedInbox<'_, T, I> {
    fn recv_timeout_with<R>(
        &mut self,
        timeout: Duration,
        f: impl FnOnce(&T) -> R,
    ) -> Result<Option<R>, PortError> {
        let (guard, check) = (self.guard, self.check);
        match self
            .inner
            .recv_timeout_with(timeout, |m| check(guard, m).map(|()| f(m)))?
        {
            None => Ok(None),
            Some(checked) => checked
                .map(Some)
                .map_err(|e| PortError::Transport(guard.fail(e))),
        }
    }
}

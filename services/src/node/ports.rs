//! The ports a service loop talks through: receive a message, publish a message, publish or
//! receive a frame. iceoryx2 implements them for the process set; tests use in-memory fakes.
//!
//! Access is by closure so large messages are read and written in place (in shared memory for
//! iceoryx2), never copied onto the stack.

use imsl_common::msg::{FrameHeader, PlainMessage};
use std::time::Duration;

/// Why a port stopped delivering.
#[derive(Debug, thiserror::Error)]
pub enum PortError {
    /// SIGINT or SIGTERM arrived: the service should save its state and exit.
    #[error("interrupted by a signal")]
    Interrupted,
    /// The transport failed.
    #[error("{0}")]
    Transport(String),
}

/// A subscription to messages of type `T`.
pub trait Inbox<T: PlainMessage> {
    /// Blocks until a message arrives and passes it to `f`.
    fn recv_with<R>(&mut self, f: impl FnOnce(&T) -> R) -> Result<R, PortError>;
}

/// A publisher of messages of type `T`.
pub trait Outbox<T: PlainMessage + Default> {
    /// Loans a default-initialized message, lets `f` fill it, and publishes it.
    fn publish_with<R>(&mut self, f: impl FnOnce(&mut T) -> R) -> Result<R, PortError>;
}

/// A subscription to RGB-D frames.
pub trait FrameInbox {
    /// Blocks until a frame arrives and passes its header and payload to `f`.
    fn recv_frame<R>(&mut self, f: impl FnOnce(&FrameHeader, &[u8]) -> R) -> Result<R, PortError>;
}

/// A publisher of RGB-D frames.
pub trait FrameOutbox {
    /// Loans a frame of `len` payload bytes in place, lets `f` write header and payload, and
    /// publishes it.
    fn publish_frame<R>(
        &mut self,
        len: usize,
        f: impl FnOnce(&mut FrameHeader, &mut [u8]) -> R,
    ) -> Result<R, PortError>;
}

/// A subscription that can wait a bounded time.
pub trait PollInbox<T: PlainMessage> {
    /// Waits at most `timeout` for a message (zero: only looks) and passes it to `f`;
    /// `Ok(None)` if none came.
    fn recv_timeout_with<R>(
        &mut self,
        timeout: Duration,
        f: impl FnOnce(&T) -> R,
    ) -> Result<Option<R>, PortError>;
}

/// In-memory ports over channels: the service loops' test double (and a way to run the loops
/// as threads of one process).
pub mod memory {
    use super::*;
    use std::sync::mpsc::{Receiver, Sender, channel};

    /// A message or frame travelling through an in-memory port.
    pub type Frame = (FrameHeader, Vec<u8>);

    /// Receiving end of an in-memory topic.
    pub struct MemInbox<T> {
        rx: Receiver<T>,
    }

    /// Sending end of an in-memory topic. A recording outbox also keeps every message it sent
    /// in `sent`, so tests can inspect what a loop published.
    pub struct MemOutbox<T> {
        tx: Option<Sender<T>>,
        record: bool,
        pub sent: Vec<T>,
    }

    /// A connected outbox/inbox pair.
    pub fn topic<T>() -> (MemOutbox<T>, MemInbox<T>) {
        let (tx, rx) = channel();
        (
            MemOutbox {
                tx: Some(tx),
                record: false,
                sent: Vec::new(),
            },
            MemInbox { rx },
        )
    }

    /// A connected pair whose outbox records what it sent.
    pub fn recorded_topic<T>() -> (MemOutbox<T>, MemInbox<T>) {
        let (mut out, inbox) = topic();
        out.record = true;
        (out, inbox)
    }

    /// An outbox connected to nothing that records what it sent.
    pub fn sink<T>() -> MemOutbox<T> {
        MemOutbox {
            tx: None,
            record: true,
            sent: Vec::new(),
        }
    }

    impl<T> MemInbox<T> {
        /// An inbox whose sender is `tx` (to inject messages in tests).
        pub fn new() -> (Sender<T>, MemInbox<T>) {
            let (tx, rx) = channel();
            (tx, MemInbox { rx })
        }

        fn next(&mut self) -> Result<T, PortError> {
            // A closed channel stands for a signal: the peer is gone, the loop must end.
            self.rx.recv().map_err(|_| PortError::Interrupted)
        }
    }

    impl<T> MemOutbox<T> {
        fn push(&mut self, value: T)
        where
            T: Clone,
        {
            if self.record {
                self.sent.push(value.clone());
            }
            if let Some(tx) = &self.tx {
                // A receiver that has gone away is like a subscriber that has exited.
                let _ = tx.send(value);
            }
        }
    }

    impl<T: PlainMessage> Inbox<T> for MemInbox<T> {
        fn recv_with<R>(&mut self, f: impl FnOnce(&T) -> R) -> Result<R, PortError> {
            let m = self.next()?;
            Ok(f(&m))
        }
    }

    impl<T: PlainMessage + Default> Outbox<T> for MemOutbox<T> {
        fn publish_with<R>(&mut self, f: impl FnOnce(&mut T) -> R) -> Result<R, PortError> {
            let mut m = Box::<T>::default();
            let r = f(&mut m);
            self.push(*m);
            Ok(r)
        }
    }

    impl FrameInbox for MemInbox<Frame> {
        fn recv_frame<R>(
            &mut self,
            f: impl FnOnce(&FrameHeader, &[u8]) -> R,
        ) -> Result<R, PortError> {
            let (h, p) = self.next()?;
            Ok(f(&h, &p))
        }
    }

    impl FrameOutbox for MemOutbox<Frame> {
        fn publish_frame<R>(
            &mut self,
            len: usize,
            f: impl FnOnce(&mut FrameHeader, &mut [u8]) -> R,
        ) -> Result<R, PortError> {
            let mut h = FrameHeader::default();
            let mut p = vec![0u8; len];
            let r = f(&mut h, &mut p);
            self.push((h, p));
            Ok(r)
        }
    }
}

//! The transport ports of a service wrapped with its [`Timing`]: receiving ports record when
//! each input arrived, publishing ports stamp `t_ns` on each output just before the send. They
//! implement the loops' port traits ([`crate::node::ports`]) over `imsl-transport`, and keep a
//! systemd watchdog fed while they wait.

use crate::node::ports::{FrameInbox, FrameOutbox, Inbox, Outbox, PollInbox, PortError};
use crate::node::sd_notify;
use crate::node::timing::Timing;
use imsl_common::msg::FrameHeader;
use imsl_transport::{
    FramePublisher, FrameSubscriber, Message, Publisher, Subscriber, TransportError,
};
use std::rc::Rc;
use std::time::Duration;

fn port_error(e: TransportError) -> PortError {
    if e.is_interrupted() {
        PortError::Interrupted
    } else {
        PortError::Transport(e.to_string())
    }
}

/// A transport port of a service with the service's [`Timing`]: receiving ports record when
/// each input arrived, publishing ports stamp `t_ns` on each output just before the send (a
/// frame keeps the capture time a free-running camera set instead).
pub struct Timed<P> {
    port: P,
    timing: Rc<Timing>,
}

impl<P> Timed<P> {
    /// `port`, timed by `timing` (shared by all ports of one service).
    pub fn new(port: P, timing: &Rc<Timing>) -> Self {
        Timed {
            port,
            timing: timing.clone(),
        }
    }

    /// The underlying transport port.
    pub fn port(&self) -> &P {
        &self.port
    }
}

impl<T: Message> Inbox<T> for Timed<Subscriber<T>> {
    fn recv_with<R>(&mut self, f: impl FnOnce(&T) -> R) -> Result<R, PortError> {
        loop {
            // Under a systemd watchdog the wait wakes in time for the next keep-alive.
            let wake = sd_notify::wake_interval();
            if let Some(sample) = self.port.recv(wake).map_err(port_error)? {
                self.timing.received(sample.stamp());
                sd_notify::tick(Some(sample.stamp().k));
                return Ok(f(&sample));
            }
            sd_notify::tick(None);
        }
    }
}

impl<T: Message> PollInbox<T> for Timed<Subscriber<T>> {
    fn recv_timeout_with<R>(
        &mut self,
        timeout: Duration,
        f: impl FnOnce(&T) -> R,
    ) -> Result<Option<R>, PortError> {
        let sample = if timeout.is_zero() {
            self.port.try_recv()
        } else {
            self.port.recv(Some(timeout))
        }
        .map_err(port_error)?;
        sd_notify::tick(sample.as_ref().map(|s| s.stamp().k));
        Ok(sample.map(|sample| {
            self.timing.received(sample.stamp());
            f(&sample)
        }))
    }
}

impl<T: Message + Default> Outbox<T> for Timed<Publisher<T>> {
    fn publish_with<R>(&mut self, f: impl FnOnce(&mut T) -> R) -> Result<R, PortError> {
        let mut loan = self.port.loan().map_err(port_error)?;
        let r = f(&mut loan);
        let at = self.timing.stamp(loan.stamp_mut());
        let k = loan.stamp().k;
        loan.send().map_err(port_error)?;
        self.timing.published(k, at);
        Ok(r)
    }
}

impl FrameInbox for Timed<FrameSubscriber> {
    fn recv_frame<R>(&mut self, f: impl FnOnce(&FrameHeader, &[u8]) -> R) -> Result<R, PortError> {
        loop {
            let wake = sd_notify::wake_interval();
            if let Some(sample) = self.port.recv(wake).map_err(port_error)? {
                self.timing.received(&sample.header().stamp);
                sd_notify::tick(Some(sample.header().stamp.k));
                return Ok(f(sample.header(), sample.payload()));
            }
            sd_notify::tick(None);
        }
    }
}

impl FrameOutbox for Timed<FramePublisher> {
    fn publish_frame<R>(
        &mut self,
        len: usize,
        f: impl FnOnce(&mut FrameHeader, &mut [u8]) -> R,
    ) -> Result<R, PortError> {
        let mut loan = self.port.loan(len).map_err(port_error)?;
        let (header, payload) = loan.parts_mut();
        let r = f(header, payload);
        let header = loan.header_mut();
        // A free-running camera stamps the capture time itself; it is kept.
        let capture_ns = header.stamp.t_ns;
        let at = self.timing.stamp(&mut header.stamp);
        if capture_ns != 0 {
            header.stamp.t_ns = capture_ns;
        }
        let k = header.stamp.k;
        loan.send().map_err(port_error)?;
        self.timing.published(k, at);
        Ok(r)
    }
}

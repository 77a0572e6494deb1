//! The control protocol between the publishers and subscribers of a topic, on top of the event
//! services, that closes two gaps of iceoryx2 0.10's lockstep guarantees:
//!
//! - History: a publisher hands its history sample to a new subscriber only when it updates its
//!   connections (on `send`, or `update_connections`). A subscriber therefore announces itself
//!   ([`EVENT_CONNECT`]) and the waits of the publisher's process serve it.
//! - Attachment: a subscriber attaches to a publisher's connection only in its own
//!   `update_connections` (run by `receive`). Until then a full queue is not "connected", and a
//!   publisher with `RetryUntilDelivered` silently drops what does not fit instead of blocking.
//!   A new publisher therefore counts the subscribers present when it was created and, before the
//!   send that could overflow an unattached queue, waits until each has acknowledged attaching
//!   ([`EVENT_ATTACHED`]), bounded by [`ATTACH_TIMEOUT`] for subscribers that never answer.

use super::hub::{Hub, Keeper};
use super::poll::{fd_of, poll_fds};
use super::{TransportError, signal};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use std::cell::{Cell, RefCell};
use std::rc::Rc;
use std::time::{Duration, Instant};

/// Control event: a subscriber connected (publishers deliver their history).
pub const EVENT_CONNECT: EventId = EventId::new(1);
/// Control event: a subscriber attached to every publisher it knows of.
pub const EVENT_ATTACHED: EventId = EventId::new(2);
/// Data events name the cycle of the sample they announce, as `1 + k % CYCLE_EVENTS` (event
/// id 0 is a wake-up without a new sample), so a read-only watch of the events knows how far
/// each topic has got (the waits of the stages ignore the ids).
pub const CYCLE_EVENTS: u64 = 250;

/// The data event of a sample of cycle `k`.
pub fn cycle_event(k: u64) -> EventId {
    EventId::new(1 + (k % CYCLE_EVENTS) as usize)
}

/// How long a new publisher waits for subscribers to acknowledge attaching before it sends
/// more than their queues hold. Only a subscriber that is alive but does not touch its port for
/// this long can then lose samples of a burst.
pub const ATTACH_TIMEOUT: Duration = Duration::from_secs(5);

struct Startup {
    awaiting: usize,
    acks: usize,
    deadline: Instant,
}

/// Publisher side: data notifier, control listener, attachment bookkeeping.
pub(crate) struct PublisherLink {
    notifier: Notifier<ipc::Service>,
    control: Listener<ipc::Service>,
    name: String,
    buffer: usize,
    sent: Cell<usize>,
    startup: RefCell<Option<Startup>>,
    hub: Rc<Hub>,
}

impl PublisherLink {
    /// A link for a publisher created while `subscribers` subscribers whose queues hold `buffer`
    /// samples were registered.
    pub(crate) fn new(
        notifier: Notifier<ipc::Service>,
        control: Listener<ipc::Service>,
        name: String,
        buffer: usize,
        subscribers: usize,
        hub: Rc<Hub>,
    ) -> Self {
        let startup = (subscribers > 0).then(|| Startup {
            awaiting: subscribers,
            acks: 0,
            deadline: Instant::now() + ATTACH_TIMEOUT,
        });
        PublisherLink {
            notifier,
            control,
            name,
            buffer,
            sent: Cell::new(0),
            startup: RefCell::new(startup),
            hub,
        }
    }

    pub(crate) fn name(&self) -> &str {
        &self.name
    }

    pub(crate) fn control(&self) -> &Listener<ipc::Service> {
        &self.control
    }

    /// Wakes the subscribers.
    pub(crate) fn notify_data(&self) -> Result<(), TransportError> {
        self.notifier
            .notify()
            .map_err(|e| TransportError::ice("notify", &self.name, e))?;
        Ok(())
    }

    /// Drains the control listener, counting acknowledgements; whether a subscriber connected.
    pub(crate) fn drain_control(&self) -> Result<bool, TransportError> {
        let mut connected = false;
        let mut acks = 0;
        self.control
            .try_wait(|activation| {
                if activation.id == EVENT_CONNECT {
                    connected = true;
                } else if activation.id == EVENT_ATTACHED {
                    acks += activation.count as usize;
                }
            })
            .map_err(|e| TransportError::ice("control drain", &self.name, e))?;
        if let Some(startup) = self.startup.borrow_mut().as_mut() {
            startup.acks += acks;
        }
        Ok(connected)
    }

    /// Handles pending control events: delivers history to connecting subscribers (through
    /// `update_connections`, the iceoryx2 port's).
    pub(crate) fn serve(
        &self,
        update_connections: impl FnOnce() -> Result<(), TransportError>,
    ) -> Result<(), TransportError> {
        if self.drain_control()? {
            update_connections()?;
            self.notify_data()?;
        }
        Ok(())
    }

    /// Before a send: while the subscribers present at creation may not have attached and this
    /// send could overflow their queues, wait for their acknowledgements.
    pub(crate) fn before_send(&self, keeper: &dyn Keeper) -> Result<(), TransportError> {
        if self.sent.get() < self.buffer || self.startup.borrow().is_none() {
            return Ok(());
        }
        // Subscribers of this very transport cannot answer while we block: attach them now.
        self.hub.attach_local()?;
        loop {
            keeper.serve()?;
            let wait_ms = {
                let mut startup = self.startup.borrow_mut();
                let Some(s) = startup.as_ref() else {
                    return Ok(());
                };
                let left = s.deadline.saturating_duration_since(Instant::now());
                if s.acks >= s.awaiting || left.is_zero() {
                    *startup = None;
                    return Ok(());
                }
                left.as_micros().div_ceil(1000).min(i32::MAX as u128) as libc::c_int
            };
            if signal::interrupted() {
                return Err(TransportError::Interrupted);
            }
            poll_fds(&[fd_of(&self.control)], wait_ms, &self.name)?;
        }
    }

    /// After a successful send of a sample of cycle `k`: count it and wake the subscribers.
    pub(crate) fn after_send(&self, k: u64) -> Result<(), TransportError> {
        self.sent.set(self.sent.get().saturating_add(1));
        self.notifier
            .notify_with_custom_event_id(cycle_event(k))
            .map_err(|e| TransportError::ice("notify", &self.name, e))?;
        Ok(())
    }
}

/// Subscriber side: acknowledges attaching to publishers it has not seen before.
pub(crate) struct SubscriberLink {
    control: Notifier<ipc::Service>,
    name: String,
    known: RefCell<Vec<u128>>,
}

impl SubscriberLink {
    pub(crate) fn new(control: Notifier<ipc::Service>, name: String) -> Self {
        SubscriberLink {
            control,
            name,
            known: RefCell::new(Vec::new()),
        }
    }

    pub(crate) fn name(&self) -> &str {
        &self.name
    }

    /// Announces a new subscriber (publishers deliver their history).
    pub(crate) fn announce(&self) -> Result<(), TransportError> {
        self.control
            .notify_with_custom_event_id(EVENT_CONNECT)
            .map_err(|e| TransportError::ice("notify", &self.name, e))?;
        Ok(())
    }

    /// After the subscriber updated its connections (every receive does): if publishers joined
    /// since the last check, the subscriber is attached to them now; acknowledge it.
    /// `publishers` calls its argument with the id of every registered publisher.
    pub(crate) fn after_update(
        &self,
        publishers: impl Fn(&mut dyn FnMut(u128)),
    ) -> Result<(), TransportError> {
        let mut fresh = false;
        {
            let known = self.known.borrow();
            publishers(&mut |id| fresh |= !known.contains(&id));
        }
        if fresh {
            let mut known = self.known.borrow_mut();
            known.clear();
            publishers(&mut |id| known.push(id));
        }
        if fresh {
            self.control
                .notify_with_custom_event_id(EVENT_ATTACHED)
                .map_err(|e| TransportError::ice("notify", &self.name, e))?;
        }
        Ok(())
    }
}

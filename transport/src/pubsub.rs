//! Typed lockstep ports for the fixed-size messages: [`Publisher`], [`Subscriber`], and the
//! in-place [`MessageLoan`] and received [`Sample`] guards.

use super::hub::{Attacher, Hub, Keeper};
use super::link::{PublisherLink, SubscriberLink};
use super::wait::{self, Waitable};
use super::{
    Message, SMALL_QOS, Transport, TransportError, Wire, control_name, retry_in_flux, signal,
};
use iceoryx2::config::Config;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo, ReceiveError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::sample_mut::SampleMut;
use iceoryx2::sample_mut_uninit::SampleMutUninit;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use std::fmt::Debug;
use std::mem::MaybeUninit;
use std::ops::{Deref, DerefMut};
use std::rc::Rc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

/// How long a send waits on a full subscriber queue before it checks whether the subscriber's
/// process died (and then again every so long).
pub(crate) const STALL_CHECK: Duration = Duration::from_millis(250);

/// Backpressure of every imsl publisher: retry until the subscriber has room (lockstep, no
/// loss), but give up once a termination signal arrived so that a blocked send ends too. A
/// subscriber whose process was killed keeps its full queue "connected" until its node is
/// cleaned up, which would block the publisher for good: while a send is stalled, the run's
/// dead nodes are cleaned up every [`STALL_CHECK`], which disconnects such a subscriber.
pub(crate) fn lockstep_backpressure(
    config: Config,
) -> impl Fn(&BackpressureInfo) -> BackpressureAction + Send + 'static {
    let checks_done = AtomicU64::new(0);
    move |info| {
        if signal::interrupted() {
            return BackpressureAction::DiscardDataAndFail;
        }
        if info.retries == 0 {
            checks_done.store(0, Ordering::Relaxed);
        }
        let due = (info.elapsed_time.as_nanos() / STALL_CHECK.as_nanos()) as u64;
        if due > checks_done.load(Ordering::Relaxed) {
            checks_done.store(due, Ordering::Relaxed);
            remove_dead_nodes(&config);
        }
        BackpressureAction::Retry
    }
}

/// Removes the stale resources of the dead nodes of the run `config` belongs to; how many.
pub(crate) fn remove_dead_nodes(config: &Config) -> usize {
    let mut dead = Vec::new();
    let _ = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(view);
        }
        CallbackProgression::Continue
    });
    dead.into_iter()
        .filter_map(|view| view.try_remove_stale_resources().ok())
        .count()
}

/// Maps a failed send: a send given up because of a termination signal reads as `Interrupted`.
pub(crate) fn send_error(service: &str, e: SendError) -> TransportError {
    if e == SendError::UnableToDeliver && signal::interrupted() {
        TransportError::Interrupted
    } else {
        TransportError::ice("send", service, e)
    }
}

fn open_service<T: Message>(
    transport: &Transport,
    name: &str,
) -> Result<PubSubFactory<ipc::Service, Wire<T>, ()>, TransportError> {
    let service = transport.service(name)?;
    let q = SMALL_QOS;
    retry_in_flux(
        || {
            transport
                .node
                .service_builder(&service)
                .publish_subscribe::<Wire<T>>()
                .enable_safe_overflow(false)
                .history_size(q.history)
                .subscriber_max_buffer_size(q.buffer)
                .subscriber_max_borrowed_samples(q.borrowed)
                .max_publishers(q.max_publishers)
                .max_subscribers(q.max_subscribers)
                .open_or_create()
        },
        |e| matches!(e, PublishSubscribeOpenOrCreateError::SystemInFlux),
    )
    .map_err(|e| TransportError::ice("publish/subscribe service open", name, e))
}

struct PublisherInner<T: Message> {
    port: iceoryx2::port::publisher::Publisher<ipc::Service, Wire<T>, ()>,
    link: PublisherLink,
    _service: PubSubFactory<ipc::Service, Wire<T>, ()>,
    _events: (EventFactory<ipc::Service>, EventFactory<ipc::Service>),
}

impl<T: Message> Keeper for PublisherInner<T> {
    fn control(&self) -> &Listener<ipc::Service> {
        self.link.control()
    }

    fn serve(&self) -> Result<(), TransportError> {
        self.link.serve(|| {
            self.port
                .update_connections()
                .map_err(|e| TransportError::ice("update connections", self.link.name(), e))
        })
    }
}

impl<T: Message> PublisherInner<T> {
    fn loan_uninit(&self) -> Result<UninitSample<T>, TransportError> {
        self.link.before_send(self)?;
        self.port
            .loan_uninit()
            .map_err(|e| TransportError::ice("loan", self.link.name(), e))
    }

    fn send(&self, sample: SampleMut<ipc::Service, Wire<T>, ()>) -> Result<(), TransportError> {
        let k = sample.payload().0.stamp().k;
        sample.send().map_err(|e| send_error(self.link.name(), e))?;
        self.link.after_send(k)
    }
}

type UninitSample<T> = SampleMutUninit<ipc::Service, MaybeUninit<Wire<T>>, ()>;

/// Opens the data and control event services of topic service `name`.
pub(crate) fn open_events(
    transport: &Transport,
    name: &str,
) -> Result<(EventFactory<ipc::Service>, EventFactory<ipc::Service>), TransportError> {
    Ok((
        transport.event(name)?,
        transport.event(&control_name(name))?,
    ))
}

/// The event ports of a publisher that is about to be created. They must exist before the
/// publisher port: a subscriber may see the new port and acknowledge attaching to it at once,
/// and an acknowledgement sent before the control listener exists would be lost (the publisher
/// would then wait [`super::link::ATTACH_TIMEOUT`] for it).
pub(crate) struct PublisherEvents {
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    control: iceoryx2::port::listener::Listener<ipc::Service>,
}

/// Creates the event ports of a publisher of topic service `name`.
pub(crate) fn publisher_events(
    events: &(EventFactory<ipc::Service>, EventFactory<ipc::Service>),
    name: &str,
) -> Result<PublisherEvents, TransportError> {
    let notifier = events
        .0
        .notifier_builder()
        .create()
        .map_err(|e| TransportError::ice("notifier creation", name, e))?;
    let control = events
        .1
        .listener_builder()
        .create()
        .map_err(|e| TransportError::ice("listener creation", name, e))?;
    Ok(PublisherEvents { notifier, control })
}

/// The publisher-side link of a new publisher port, with its subscribers woken to attach.
pub(crate) fn publisher_link(
    transport: &Transport,
    ports: PublisherEvents,
    name: &str,
    buffer: usize,
    subscribers: usize,
    update_connections: impl FnOnce() -> Result<(), TransportError>,
) -> Result<PublisherLink, TransportError> {
    // Connect to the present subscribers and wake them so that they attach.
    update_connections()?;
    let link = PublisherLink::new(
        ports.notifier,
        ports.control,
        name.to_string(),
        buffer,
        subscribers,
        transport.hub().clone(),
    );
    link.notify_data()?;
    Ok(link)
}

/// The subscriber-side link of a new subscriber port.
pub(crate) fn subscriber_link(
    events: &(EventFactory<ipc::Service>, EventFactory<ipc::Service>),
    name: &str,
) -> Result<SubscriberLink, TransportError> {
    let control = events
        .1
        .notifier_builder()
        .create()
        .map_err(|e| TransportError::ice("notifier creation", name, e))?;
    Ok(SubscriberLink::new(control, name.to_string()))
}

/// Publishes `T` on its topic. Sends block while a subscriber's queue is full (lockstep: no
/// sample is lost) and return [`TransportError::Interrupted`] after SIGINT/SIGTERM.
pub struct Publisher<T: Message> {
    inner: Rc<PublisherInner<T>>,
}

impl<T: Message> Publisher<T> {
    pub(crate) fn create(transport: &Transport) -> Result<Self, TransportError> {
        let name = transport.service_name(T::TOPIC);
        let service = open_service::<T>(transport, &name)?;
        let events = open_events(transport, &name)?;
        let event_ports = publisher_events(&events, &name)?;
        let port = service
            .publisher_builder()
            .max_loaned_samples(SMALL_QOS.loaned)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(lockstep_backpressure(transport.node.config().clone()))
            .create()
            .map_err(|e| TransportError::ice("publisher creation", &name, e))?;
        let subscribers = service.dynamic_config().number_of_subscribers();
        let link = publisher_link(
            transport,
            event_ports,
            &name,
            SMALL_QOS.buffer,
            subscribers,
            || {
                port.update_connections()
                    .map_err(|e| TransportError::ice("update connections", &name, e))
            },
        )?;
        let inner = Rc::new(PublisherInner {
            port,
            link,
            _service: service,
            _events: events,
        });
        let keeper: Rc<dyn Keeper> = inner.clone();
        transport.hub().register_keeper(Rc::downgrade(&keeper));
        Ok(Publisher { inner })
    }

    /// The iceoryx2 service name.
    pub fn service_name(&self) -> &str {
        self.inner.link.name()
    }

    /// Copies `msg` into a loaned shared-memory sample (no temporary on the stack) and sends it.
    pub fn send(&self, msg: &T) -> Result<(), TransportError> {
        let mut uninit = self.inner.loan_uninit()?;
        // SAFETY: copies one `T` into the loaned, properly aligned payload; `Wire<T>` is
        // `repr(transparent)` over `T`, so the payload is then initialised.
        let sample = unsafe {
            std::ptr::copy_nonoverlapping(msg, uninit.payload_mut().as_mut_ptr().cast::<T>(), 1);
            uninit.assume_init()
        };
        self.inner.send(sample)
    }

    /// Loans a sample, zero-initialised in shared memory, to be written in place and then sent
    /// with [`MessageLoan::send`]. Dropping the loan without sending discards it.
    pub fn loan(&self) -> Result<MessageLoan<'_, T>, TransportError> {
        let mut uninit = self.inner.loan_uninit()?;
        // SAFETY: zeroes the payload in place; the all-zero pattern is a valid `T` (a contract of
        // `WireType`).
        let sample = unsafe {
            uninit.payload_mut().as_mut_ptr().write_bytes(0, 1);
            uninit.assume_init()
        };
        Ok(MessageLoan {
            sample,
            publisher: &self.inner,
        })
    }

    /// Loans a zeroed sample, lets `fill` write it in place, and sends it.
    pub fn send_with(&self, fill: impl FnOnce(&mut T)) -> Result<(), TransportError> {
        let mut loan = self.loan()?;
        fill(&mut loan);
        loan.send()
    }

    /// Serves subscribers that connected since the last send (delivers the history sample);
    /// waits on this transport do this on their own.
    pub fn serve_connections(&self) -> Result<(), TransportError> {
        self.inner.serve()
    }
}

/// A sample loaned from a [`Publisher`], written in place in shared memory.
pub struct MessageLoan<'a, T: Message> {
    sample: SampleMut<ipc::Service, Wire<T>, ()>,
    publisher: &'a PublisherInner<T>,
}

impl<T: Message> MessageLoan<'_, T> {
    /// Sends the sample and notifies the subscribers.
    pub fn send(self) -> Result<(), TransportError> {
        self.publisher.send(self.sample)
    }
}

impl<T: Message> Deref for MessageLoan<'_, T> {
    type Target = T;
    fn deref(&self) -> &T {
        &self.sample.payload().0
    }
}

impl<T: Message> DerefMut for MessageLoan<'_, T> {
    fn deref_mut(&mut self) -> &mut T {
        &mut self.sample.payload_mut().0
    }
}

/// A received message, read in place from shared memory; released when dropped.
pub struct Sample<T: Message> {
    inner: iceoryx2::sample::Sample<ipc::Service, Wire<T>, ()>,
}

impl<T: Message> Deref for Sample<T> {
    type Target = T;
    fn deref(&self) -> &T {
        &self.inner.payload().0
    }
}

impl<T: Message> std::fmt::Debug for Sample<T> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.deref().fmt(f)
    }
}

/// The iceoryx2 subscriber port of payload `P` and user header `H`.
type IceSubscriber<P, H> = iceoryx2::port::subscriber::Subscriber<ipc::Service, P, H>;

struct SubscriberInner<P: IceoryxSend + Debug + ?Sized + 'static, H: ZeroCopySend + Debug + 'static>
{
    port: IceSubscriber<P, H>,
    link: SubscriberLink,
    service: PubSubFactory<ipc::Service, P, H>,
}

impl<P: IceoryxSend + Debug + ?Sized, H: ZeroCopySend + Debug> SubscriberInner<P, H> {
    /// Acknowledges attaching to publishers that joined (the port just updated its connections).
    fn acknowledge(&self) -> Result<(), TransportError> {
        self.link.after_update(|each| {
            self.service.dynamic_config().list_publishers(|p| {
                each(p.publisher_id.value());
                CallbackProgression::Continue
            })
        })
    }
}

impl<P: IceoryxSend + Debug + ?Sized, H: ZeroCopySend + Debug> Attacher for SubscriberInner<P, H> {
    fn attach(&self) -> Result<(), TransportError> {
        self.port
            .update_connections()
            .map_err(|e| TransportError::ice("update connections", self.link.name(), e))?;
        self.acknowledge()
    }
}

/// What the message and frame subscribers share: the port, its link to the publishers (attach
/// acknowledgements), the data listener it blocks on and the transport's hub.
pub(crate) struct SubscriberPort<
    P: IceoryxSend + Debug + ?Sized + 'static,
    H: ZeroCopySend + Debug + 'static,
> {
    inner: Rc<SubscriberInner<P, H>>,
    listener: Listener<ipc::Service>,
    hub: Rc<Hub>,
    name: String,
    _events: (EventFactory<ipc::Service>, EventFactory<ipc::Service>),
}

impl<P: IceoryxSend + Debug + ?Sized, H: ZeroCopySend + Debug> SubscriberPort<P, H> {
    /// Subscribes to topic service `name` (opened as `service`) with a queue of `buffer` and a
    /// history request of `history`; `what` names the port in errors.
    pub(crate) fn create(
        transport: &Transport,
        name: String,
        service: PubSubFactory<ipc::Service, P, H>,
        buffer: usize,
        history: usize,
        what: &'static str,
    ) -> Result<Self, TransportError> {
        let events = open_events(transport, &name)?;
        // The listener exists before the subscriber connects, so no notification is missed.
        let listener = events
            .0
            .listener_builder()
            .create()
            .map_err(|e| TransportError::ice("listener creation", &name, e))?;
        let port = service
            .subscriber_builder()
            .buffer_size(buffer)
            .history_request(history)
            .create()
            .map_err(|e| TransportError::ice(what, &name, e))?;
        let link = subscriber_link(&events, &name)?;
        let inner = Rc::new(SubscriberInner {
            port,
            link,
            service,
        });
        // Attach to the present publishers at once, then ask them for their history.
        inner.attach()?;
        inner.link.announce()?;
        let attacher: Rc<dyn Attacher> = inner.clone();
        transport.hub().register_attacher(Rc::downgrade(&attacher));
        Ok(SubscriberPort {
            inner,
            listener,
            hub: transport.hub().clone(),
            name,
            _events: events,
        })
    }

    /// The iceoryx2 service name.
    pub(crate) fn name(&self) -> &str {
        &self.name
    }

    /// Publishers registered on the topic now (a killed one counts until it is cleaned up).
    pub(crate) fn publisher_count(&self) -> usize {
        self.inner.service.dynamic_config().number_of_publishers()
    }

    /// Receives with `take` (the port's `receive`, which iceoryx2 defines apart for sized and
    /// slice payloads) and acknowledges publishers that joined meanwhile.
    pub(crate) fn receive<S>(
        &self,
        take: impl FnOnce(&IceSubscriber<P, H>) -> Result<Option<S>, ReceiveError>,
    ) -> Result<Option<S>, TransportError> {
        let received =
            take(&self.inner.port).map_err(|e| TransportError::ice("receive", &self.name, e))?;
        self.inner.acknowledge()?;
        Ok(received)
    }

    /// Blocks until `ready` gives a value, `timeout` passes (`Ok(None)`; `None` waits without
    /// limit) or SIGINT/SIGTERM arrives (`Err(Interrupted)`).
    pub(crate) fn wait<R>(
        &self,
        timeout: Option<Duration>,
        ready: impl FnMut() -> Result<Option<R>, TransportError>,
    ) -> Result<Option<R>, TransportError> {
        wait::wait_until(&self.hub, &[&self.listener], timeout, &self.name, ready)
    }
}

impl<P: IceoryxSend + Debug + ?Sized, H: ZeroCopySend + Debug> Waitable for SubscriberPort<P, H> {
    fn data_listener(&self) -> &Listener<ipc::Service> {
        &self.listener
    }

    fn has_data(&self) -> Result<bool, TransportError> {
        let has = self
            .inner
            .port
            .has_samples()
            .map_err(|e| TransportError::ice("has samples", &self.name, e))?;
        self.inner.acknowledge()?;
        Ok(has)
    }
}

/// Receives `T` from its topic.
pub struct Subscriber<T: Message> {
    port: SubscriberPort<Wire<T>, ()>,
}

impl<T: Message> Subscriber<T> {
    pub(crate) fn create(transport: &Transport) -> Result<Self, TransportError> {
        let name = transport.service_name(T::TOPIC);
        let service = open_service::<T>(transport, &name)?;
        let port = SubscriberPort::create(
            transport,
            name,
            service,
            SMALL_QOS.buffer,
            SMALL_QOS.history,
            "subscriber creation",
        )?;
        Ok(Subscriber { port })
    }

    /// The iceoryx2 service name.
    pub fn service_name(&self) -> &str {
        self.port.name()
    }

    /// Publishers registered on the topic now (a killed one counts until it is cleaned up).
    pub fn publisher_count(&self) -> usize {
        self.port.publisher_count()
    }

    /// The next message without blocking, if one is queued.
    pub fn try_recv(&mut self) -> Result<Option<Sample<T>>, TransportError> {
        self.receive()
    }

    /// Blocks until a message arrives (`Ok(Some)`), `timeout` passes (`Ok(None)`; `None` waits
    /// without limit) or SIGINT/SIGTERM arrives (`Err(Interrupted)`). Messages arrive in the
    /// order they were sent; none is dropped.
    pub fn recv(&mut self, timeout: Option<Duration>) -> Result<Option<Sample<T>>, TransportError> {
        let this = &*self;
        this.port.wait(timeout, || this.receive())
    }

    fn receive(&self) -> Result<Option<Sample<T>>, TransportError> {
        let inner = self.port.receive(|port| port.receive())?;
        Ok(inner.map(|inner| Sample { inner }))
    }
}

impl<T: Message> Waitable for Subscriber<T> {
    fn data_listener(&self) -> &Listener<ipc::Service> {
        self.port.data_listener()
    }

    fn has_data(&self) -> Result<bool, TransportError> {
        self.port.has_data()
    }
}

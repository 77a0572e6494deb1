//! Zero-copy RGB-D frame ports: a `[u8]` payload with the [`FrameHeader`] as iceoryx2 user
//! header. The camera loans a frame and renders straight into shared memory; the receiver reads
//! the same memory.

use super::hub::Keeper;
use super::link::PublisherLink;
use super::pubsub::{
    SubscriberPort, lockstep_backpressure, open_events, publisher_events, publisher_link,
    send_error,
};
use super::wait::Waitable;
use super::{FRAME_QOS, FrameDelivery, Transport, TransportError, Wire, retry_in_flux};
use iceoryx2::port::listener::Listener;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use imsl_common::msg::{FrameHeader, FrameLayout, FrameRef, Topic};
use std::rc::Rc;
use std::time::Duration;

type FrameFactory = PubSubFactory<ipc::Service, [u8], Wire<FrameHeader>>;
type FrameSampleMut = iceoryx2::sample_mut::SampleMut<ipc::Service, [u8], Wire<FrameHeader>>;

/// The payload length `header` describes, if it fits in memory.
fn expected_len(header: &FrameHeader) -> Option<usize> {
    let pixels = (header.width as u128).checked_mul(header.height as u128)?;
    usize::try_from(pixels.checked_mul(5)?).ok()
}

fn check_frame(service: &str, header: &FrameHeader, got: usize) -> Result<(), TransportError> {
    let expected = expected_len(header);
    if expected == Some(got) {
        return Ok(());
    }
    Err(TransportError::MalformedFrame {
        service: service.to_string(),
        width: header.width,
        height: header.height,
        expected: expected.map_or_else(|| "more than addressable".to_string(), |n| n.to_string()),
        got,
    })
}

fn open_service(
    transport: &Transport,
    name: &str,
    delivery: FrameDelivery,
) -> Result<FrameFactory, TransportError> {
    let service = transport.service(name)?;
    let q = FRAME_QOS;
    retry_in_flux(
        || {
            transport
                .node
                .service_builder(&service)
                .publish_subscribe::<[u8]>()
                .user_header::<Wire<FrameHeader>>()
                .enable_safe_overflow(delivery == FrameDelivery::Newest)
                .history_size(q.history)
                .subscriber_max_buffer_size(delivery.buffer())
                .subscriber_max_borrowed_samples(q.borrowed)
                .max_publishers(q.max_publishers)
                .max_subscribers(q.max_subscribers)
                .open_or_create()
        },
        |e| matches!(e, PublishSubscribeOpenOrCreateError::SystemInFlux),
    )
    .map_err(|e| TransportError::ice("frame service open", name, e))
}

/// A subscriber's side: joins the frame service with whatever delivery its creator chose (an
/// observer of a free-running run reads its frames too), and creates it with `delivery` only if
/// it does not exist yet.
fn open_service_as_subscriber(
    transport: &Transport,
    name: &str,
    delivery: FrameDelivery,
) -> Result<FrameFactory, TransportError> {
    let service = transport.service(name)?;
    let existing = transport
        .node
        .service_builder(&service)
        .publish_subscribe::<[u8]>()
        .user_header::<Wire<FrameHeader>>()
        .open();
    match existing {
        Ok(factory) => Ok(factory),
        // Missing, or being created right now: open or create it, which also reports any
        // other failure.
        Err(_) => open_service(transport, name, delivery),
    }
}

struct FramePublisherInner {
    port: iceoryx2::port::publisher::Publisher<ipc::Service, [u8], Wire<FrameHeader>>,
    link: PublisherLink,
    max_payload: usize,
    _service: FrameFactory,
    _events: (EventFactory<ipc::Service>, EventFactory<ipc::Service>),
}

impl Keeper for FramePublisherInner {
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

/// Publishes RGB-D frames written in place into shared memory.
pub struct FramePublisher {
    inner: Rc<FramePublisherInner>,
}

impl FramePublisher {
    pub(crate) fn create(
        transport: &Transport,
        layout: FrameLayout,
        delivery: FrameDelivery,
    ) -> Result<Self, TransportError> {
        let name = transport.service_name(Topic::Frame);
        let max_payload = layout.len();
        let service = open_service(transport, &name, delivery)?;
        let events = open_events(transport, &name)?;
        let event_ports = publisher_events(&events, &name)?;
        let port = service
            .publisher_builder()
            .initial_max_slice_len(max_payload)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(FRAME_QOS.loaned)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(lockstep_backpressure(transport.node.config().clone()))
            .create()
            .map_err(|e| TransportError::ice("frame publisher creation", &name, e))?;
        let subscribers = service.dynamic_config().number_of_subscribers();
        let link = publisher_link(
            transport,
            event_ports,
            &name,
            delivery.buffer(),
            subscribers,
            || {
                port.update_connections()
                    .map_err(|e| TransportError::ice("update connections", &name, e))
            },
        )?;
        let inner = Rc::new(FramePublisherInner {
            port,
            link,
            max_payload,
            _service: service,
            _events: events,
        });
        let keeper: Rc<dyn Keeper> = inner.clone();
        transport.hub().register_keeper(Rc::downgrade(&keeper));
        Ok(FramePublisher { inner })
    }

    /// The iceoryx2 service name.
    pub fn service_name(&self) -> &str {
        self.inner.link.name()
    }

    /// The largest payload a loan may have (fixed at creation).
    pub fn max_payload(&self) -> usize {
        self.inner.max_payload
    }

    /// Loans a frame with a payload of `len` bytes in shared memory, with a default header.
    /// The payload holds whatever an earlier frame left there: write every byte.
    pub fn loan(&self, len: usize) -> Result<FrameLoan<'_>, TransportError> {
        let inner = &*self.inner;
        if len > inner.max_payload {
            return Err(TransportError::FrameTooLarge {
                len,
                max: inner.max_payload,
            });
        }
        inner.link.before_send(inner)?;
        let uninit = inner
            .port
            .loan_slice_uninit(len)
            .map_err(|e| TransportError::ice("frame loan", inner.link.name(), e))?;
        // SAFETY: the payload lies in a mapped shared-memory file, whose bytes always have a
        // defined value (zero since the segment was created, or what an earlier frame wrote);
        // every byte is a valid `u8`.
        let sample = unsafe { uninit.assume_init() };
        Ok(FrameLoan {
            sample,
            publisher: inner,
        })
    }

    /// Serves subscribers that connected since the last send (delivers the history frame).
    pub fn serve_connections(&self) -> Result<(), TransportError> {
        self.inner.serve()
    }
}

/// A frame loaned in shared memory: write the header and the payload, then [`FrameLoan::send`].
pub struct FrameLoan<'a> {
    sample: FrameSampleMut,
    publisher: &'a FramePublisherInner,
}

impl FrameLoan<'_> {
    /// The header, to fill in.
    pub fn header_mut(&mut self) -> &mut FrameHeader {
        &mut self.sample.user_header_mut().0
    }

    /// The payload in shared memory, to render into.
    pub fn payload_mut(&mut self) -> &mut [u8] {
        self.sample.payload_mut()
    }

    /// Header and payload at once.
    pub fn parts_mut(&mut self) -> (&mut FrameHeader, &mut [u8]) {
        let header: *mut Wire<FrameHeader> = self.sample.user_header_mut();
        let payload = self.sample.payload_mut();
        // SAFETY: the user header and the payload are disjoint regions of the loaned chunk in
        // shared memory, both borrowed from `self` for the same lifetime.
        (unsafe { &mut (*header).0 }, payload)
    }

    /// Checks that the header describes the payload, sends the frame and notifies subscribers.
    pub fn send(self) -> Result<(), TransportError> {
        let link = &self.publisher.link;
        check_frame(
            link.name(),
            &self.sample.user_header().0,
            self.sample.payload().len(),
        )?;
        let k = self.sample.user_header().0.stamp.k;
        self.sample.send().map_err(|e| send_error(link.name(), e))?;
        link.after_send(k)
    }
}

/// A received frame, read in place from shared memory; released when dropped.
pub struct FrameSample {
    inner: iceoryx2::sample::Sample<ipc::Service, [u8], Wire<FrameHeader>>,
}

impl FrameSample {
    /// The frame header.
    pub fn header(&self) -> &FrameHeader {
        &self.inner.user_header().0
    }

    /// The payload bytes (length checked against the header on receipt).
    pub fn payload(&self) -> &[u8] {
        self.inner.payload()
    }

    /// Header and planes.
    pub fn frame(&self) -> FrameRef<'_> {
        FrameRef::new(self.header(), self.payload())
    }
}

impl std::fmt::Debug for FrameSample {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("FrameSample")
            .field("header", self.header())
            .field("payload_len", &self.payload().len())
            .finish()
    }
}

/// Receives RGB-D frames.
pub struct FrameSubscriber {
    port: SubscriberPort<[u8], Wire<FrameHeader>>,
}

impl FrameSubscriber {
    pub(crate) fn create(
        transport: &Transport,
        delivery: FrameDelivery,
    ) -> Result<Self, TransportError> {
        let name = transport.service_name(Topic::Frame);
        let service = open_service_as_subscriber(transport, &name, delivery)?;
        let port = SubscriberPort::create(
            transport,
            name,
            service,
            delivery.buffer(),
            FRAME_QOS.history,
            "frame subscriber creation",
        )?;
        Ok(FrameSubscriber { port })
    }

    /// The iceoryx2 service name.
    pub fn service_name(&self) -> &str {
        self.port.name()
    }

    /// Publishers registered on the frame topic now (a killed one counts until it is cleaned
    /// up).
    pub fn publisher_count(&self) -> usize {
        self.port.publisher_count()
    }

    /// The next frame without blocking, if one is queued. A frame whose payload does not match
    /// its header is an error (and is released).
    pub fn try_recv(&mut self) -> Result<Option<FrameSample>, TransportError> {
        self.receive()
    }

    /// Blocks until a frame arrives, `timeout` passes (`Ok(None)`; `None` waits without limit)
    /// or SIGINT/SIGTERM arrives (`Err(Interrupted)`).
    pub fn recv(
        &mut self,
        timeout: Option<Duration>,
    ) -> Result<Option<FrameSample>, TransportError> {
        let this = &*self;
        this.port.wait(timeout, || this.receive())
    }

    fn receive(&self) -> Result<Option<FrameSample>, TransportError> {
        let Some(inner) = self.port.receive(|port| port.receive())? else {
            return Ok(None);
        };
        check_frame(
            self.port.name(),
            &inner.user_header().0,
            inner.payload().len(),
        )?;
        Ok(Some(FrameSample { inner }))
    }
}

impl Waitable for FrameSubscriber {
    fn data_listener(&self) -> &Listener<ipc::Service> {
        self.port.data_listener()
    }

    fn has_data(&self) -> Result<bool, TransportError> {
        self.port.has_data()
    }
}

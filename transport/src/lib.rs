//! The imsl transport over iceoryx2 shared memory: typed lockstep ports for the small messages,
//! zero-copy frame ports, blocking event-driven receives, per-run isolation and run cleanup.
//!
//! # Topics and services
//! Each topic of run `<run>` ([`Topic::service_name`]) is three iceoryx2 services of the same
//! name root: the publish/subscribe service `imsl/<run>/<topic>`, the event service
//! `imsl/<run>/<topic>` that publishers notify after every send (subscribers block on it), and the
//! event service `imsl/<run>/<topic>/connect` that a subscriber notifies when it connects, so a
//! publisher blocked waiting for its own input still hands its history sample to a restarted peer
//! (see [`wait`]).
//!
//! # Isolation
//! Besides the run in the service names, every run uses its own iceoryx2 configuration prefix
//! (`imsl_<run>_`): all its files in `/dev/shm` and under `/tmp/iceoryx2` start with it, nodes of
//! other runs are invisible to it (listing, dead-node cleanup), and [`cleanup_run`] can account
//! for every resource of a run. Run names are therefore restricted to `[A-Za-z0-9.-]`.
//!
//! A run split over hosts ([`host_domain`]) has one iceoryx2 domain per host, `<run>_h.<host>`
//! with the prefix `imsl_<run>_h.<host>_`: the hosts share no shared memory and meet only through
//! their bridges. Every function here that takes a run also takes such a domain, and treats it
//! on its own: a plain run's files never include those of its hosts' domains.
//!
//! # Quality of service (lockstep)
//! Safe overflow is disabled and publishers retry until every subscriber has room, so no sample
//! is ever lost (a slow subscriber slows its publisher down; a slow monitor slows the pipeline).
//! Each topic, frames included, keeps a history of its last sample for subscribers that connect
//! late: the processes of a run may start in any order, and a restarted process gets the input
//! its predecessor missed (receivers drop a duplicate `k`). A new publisher does not overflow
//! subscribers that have not attached to it yet (see [`link`]). The first process that creates
//! a service fixes its QoS; every imsl process asks for the same values ([`SMALL_QOS`],
//! [`FRAME_QOS`]).
//!
//! Free-running runs ([`FrameDelivery::Newest`]) turn safe overflow on for the frame topic only:
//! the camera never waits for feature extraction, whose queue keeps the newest frames. Every
//! other topic stays lossless.
//!
//! Samples a publisher sent stay readable after it exits (iceoryx2 keeps expired connections),
//! provided the subscriber attached before; a subscriber attaches on creation and on every
//! receive.
//!
//! # Threads
//! Ports use `ipc::Service` (single-threaded iceoryx2 ports): a [`Transport`] and its ports live
//! on the thread that opened them (they are `!Send`). A process may open several transports.

mod cleanup;
mod deadline;
mod error;
mod frame;
mod hub;
pub mod link;
mod listing;
mod observe;
mod poll;
mod pubsub;
mod signal;
pub mod wait;
mod wire;

#[cfg(test)]
mod tests;

pub use cleanup::{
    CleanupReport, SWEEP_GRACE, cleanup_run, leftover_files, run_has_no_live_node, run_is_dead,
    sweep_dead_runs,
};
pub use deadline::{DeadlineEvent, watch_deadlines};
pub use error::TransportError;
pub use frame::{FrameLoan, FramePublisher, FrameSample, FrameSubscriber};
pub use link::CYCLE_EVENTS;
pub use listing::{NodeInfo, TopicInfo, find_runs, live_nodes, run_topics};
pub use observe::{ObserveError, Observed, Observer, open_run, run_is_live};
pub use pubsub::{MessageLoan, Publisher, Sample, Subscriber};
pub use signal::{install_signal_handlers, interrupted, termination_signal};
pub use wait::Waitable;
pub use wire::{Message, Wire, WireType};

use hub::Hub;
use iceoryx2::config::Config;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;
use imsl_common::msg::{FrameLayout, Topic};
use std::rc::Rc;
use std::time::Duration;

/// Longest run name accepted.
pub const MAX_RUN_LEN: usize = 64;

/// QoS of a topic's publish/subscribe service and of its publishers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Qos {
    /// Publishers at once (a dead one that is not cleaned up yet plus its replacement).
    pub max_publishers: usize,
    /// Subscribers at once (the pipeline stage plus monitors, recorders, introspection).
    pub max_subscribers: usize,
    /// Samples a subscriber's queue holds before its publishers block.
    pub buffer: usize,
    /// Samples a subscriber may hold at once.
    pub borrowed: usize,
    /// Samples a late subscriber receives on connecting.
    pub history: usize,
    /// Samples a publisher may loan at once.
    pub loaned: usize,
}

/// QoS of the small messages ([`ActuatorState`](imsl_common::msg::ActuatorState),
/// [`FeatureSet`](imsl_common::msg::FeatureSet), [`Belief`](imsl_common::msg::Belief),
/// [`Command`](imsl_common::msg::Command)). A lockstep pipeline has one sample in flight per
/// topic; the buffer only absorbs bursts.
pub const SMALL_QOS: Qos = Qos {
    max_publishers: 4,
    max_subscribers: 8,
    buffer: 4,
    borrowed: 2,
    history: 1,
    loaned: 2,
};

/// QoS of the frame topic, trimmed because every preallocated sample is a whole frame: a
/// publisher reserves `max_subscribers * (buffer + borrowed) + history + loaned` = 8 frames
/// (about 12 MB at 640x480). Subscribers: feature extraction, a recorder and one viewer. The
/// history frame makes consecutive loans alternate between two chunks (one of them cold in the
/// cache), which the bench shows as ~20 µs on a 1.5 MB frame written in full.
pub const FRAME_QOS: Qos = Qos {
    max_publishers: 2,
    max_subscribers: 3,
    buffer: 1,
    borrowed: 1,
    history: 1,
    loaned: 1,
};

/// How the frame topic delivers frames to a subscriber that falls behind.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FrameDelivery {
    /// Lockstep: no frame is lost; a full queue blocks the camera ([`FRAME_QOS`]).
    #[default]
    Lossless,
    /// Free-running: the camera never blocks; a subscriber's queue keeps the newest
    /// [`NEWEST_FRAME_BUFFER`] frames and the oldest is overwritten (iceoryx2 safe overflow).
    Newest,
}

/// Queue of a frame subscriber in free-running runs: the cycle's frame survives one more frame
/// arriving before the subscriber wakes up.
pub const NEWEST_FRAME_BUFFER: usize = 2;

impl FrameDelivery {
    /// Frames a subscriber's queue holds.
    pub fn buffer(self) -> usize {
        match self {
            FrameDelivery::Lossless => FRAME_QOS.buffer,
            FrameDelivery::Newest => NEWEST_FRAME_BUFFER,
        }
    }
}

/// Listeners and notifiers per event service: every port of a topic has one.
const MAX_EVENT_PORTS: usize = 16;

/// Checks that `run` can name a run.
pub fn validate_run_name(run: &str) -> Result<(), TransportError> {
    const EXPECTED: &str = "1 to 64 characters from [A-Za-z0-9.-], starting with a letter or digit";
    let ok = !run.is_empty()
        && run.len() <= MAX_RUN_LEN
        && run
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'.' || b == b'-')
        && run.as_bytes()[0].is_ascii_alphanumeric();
    if ok {
        Ok(())
    } else {
        Err(TransportError::InvalidRun {
            run: run.to_string(),
            expected: EXPECTED,
        })
    }
}

/// Longest host name accepted.
pub const MAX_HOST_LEN: usize = 32;

/// What separates a run from its host in a domain name (`_` never occurs in a run name).
const HOST_MARK: &str = "_h.";

/// Checks that `host` can name a host of a split run.
pub fn validate_host_name(host: &str) -> Result<(), TransportError> {
    const EXPECTED: &str = "1 to 32 characters from [A-Za-z0-9-], starting with a letter or digit";
    let ok = !host.is_empty()
        && host.len() <= MAX_HOST_LEN
        && host.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-')
        && host.as_bytes()[0].is_ascii_alphanumeric();
    if ok {
        Ok(())
    } else {
        Err(TransportError::InvalidHost {
            host: host.to_string(),
            expected: EXPECTED,
        })
    }
}

/// The iceoryx2 domain of host `host` of run `run`: `<run>_h.<host>`.
pub fn host_domain(run: &str, host: &str) -> String {
    format!("{run}{HOST_MARK}{host}")
}

/// The domain of a run, or of one of its hosts.
pub fn domain_of(run: &str, host: Option<&str>) -> String {
    match host {
        Some(host) => host_domain(run, host),
        None => run.to_string(),
    }
}

/// A domain's run and host (`None` for a run on one host); checks both names.
pub fn split_domain(domain: &str) -> Result<(&str, Option<&str>), TransportError> {
    match domain.split_once(HOST_MARK) {
        Some((run, host)) => {
            validate_run_name(run)?;
            validate_host_name(host)?;
            Ok((run, Some(host)))
        }
        None => {
            validate_run_name(domain)?;
            Ok((domain, None))
        }
    }
}

/// The file-name prefix of every iceoryx2 resource of domain `domain` (a run, or a host of one).
pub fn run_prefix(domain: &str) -> String {
    format!("imsl_{domain}_")
}

/// Whether the file `name` belongs to domain `domain`. A plain run's prefix `imsl_<run>_` is also
/// the start of its hosts' prefixes `imsl_<run>_h.<host>_`; those files are not the run's (the
/// names iceoryx2 appends to a prefix start with a hash or a number, never with `h.`).
pub fn domain_owns(domain: &str, name: &str) -> bool {
    let prefix = run_prefix(domain);
    match name.strip_prefix(&prefix) {
        Some(rest) => domain.contains(HOST_MARK) || !rest.starts_with(&HOST_MARK[1..]),
        None => false,
    }
}

/// The iceoryx2 configuration of domain `domain` (its own prefix; otherwise defaults). Built in
/// code, so no config file is looked up and iceoryx2 does not warn about a missing one.
pub fn run_config(domain: &str) -> Result<Config, TransportError> {
    let run = domain;
    split_domain(run)?;
    let mut config = Config::default();
    config.global.prefix = FileName::new(run_prefix(run).as_bytes())
        .map_err(|e| TransportError::ice("config prefix", run, e))?;
    Ok(config)
}

/// Sets iceoryx2's log level to errors only unless `IOX2_LOG_LEVEL` says otherwise.
pub fn quiet_iceoryx2_logs() {
    iceoryx2::prelude::set_log_level_from_env_or(LogLevel::Error);
}

/// An iceoryx2 node of one run: the factory of this process's ports.
pub struct Transport {
    node: Node<ipc::Service>,
    run: String,
    hub: Rc<Hub>,
}

impl std::fmt::Debug for Transport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Transport")
            .field("run", &self.run)
            .field("node", self.node.name())
            .finish()
    }
}

impl Transport {
    /// Opens the transport of run `run` (or of one host's domain of a split run,
    /// [`host_domain`]) as node `node_name` (a label for introspection, e.g. `camera`). Installs
    /// the SIGINT/SIGTERM handlers, keeps iceoryx2 quiet, and removes the resources of dead nodes
    /// of this domain. Service names carry the run only, so every host names a topic alike.
    pub fn open(domain: &str, node_name: &str) -> Result<Transport, TransportError> {
        install_signal_handlers();
        quiet_iceoryx2_logs();
        let config = run_config(domain)?;
        let run = split_domain(domain)?.0;
        let name = NodeName::new(node_name).map_err(|_| TransportError::InvalidNodeName {
            name: node_name.to_string(),
            expected: "a name of at most 128 bytes",
        })?;
        let node = NodeBuilder::new()
            .name(&name)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| TransportError::ice("node creation", format!("run {run}"), e))?;
        // Node creation already cleans up dead nodes (default config); repeat it explicitly in
        // case another process was cleaning at that moment.
        let _ = node.try_cleanup_dead_nodes();
        Ok(Transport {
            node,
            run: run.to_string(),
            hub: Rc::default(),
        })
    }

    /// The run this transport belongs to.
    pub fn run(&self) -> &str {
        &self.run
    }

    /// The iceoryx2 node (for introspection).
    pub fn node(&self) -> &Node<ipc::Service> {
        &self.node
    }

    /// The service name of `topic` in this run.
    pub fn service_name(&self, topic: Topic) -> String {
        topic.service_name(&self.run)
    }

    /// A publisher of `T` on its topic ([`Message::TOPIC`]).
    pub fn publisher<T: Message>(&self) -> Result<Publisher<T>, TransportError> {
        Publisher::create(self)
    }

    /// A subscriber of `T` on its topic. It receives the topic's last sample (history) if one
    /// was published before it connected.
    pub fn subscriber<T: Message>(&self) -> Result<Subscriber<T>, TransportError> {
        Subscriber::create(self)
    }

    /// A frame publisher whose frames hold at most the payload of `max_layout` (the camera's
    /// resolution); the shared memory it reserves is sized from it.
    pub fn frame_publisher(
        &self,
        max_layout: FrameLayout,
    ) -> Result<FramePublisher, TransportError> {
        FramePublisher::create(self, max_layout, FrameDelivery::Lossless)
    }

    /// A frame publisher with the given delivery (the first port of the topic fixes it).
    pub fn frame_publisher_with(
        &self,
        max_layout: FrameLayout,
        delivery: FrameDelivery,
    ) -> Result<FramePublisher, TransportError> {
        FramePublisher::create(self, max_layout, delivery)
    }

    /// A frame subscriber. It joins the topic with the delivery its creator chose, or creates
    /// it lossless.
    pub fn frame_subscriber(&self) -> Result<FrameSubscriber, TransportError> {
        FrameSubscriber::create(self, FrameDelivery::Lossless)
    }

    /// A frame subscriber whose queue holds `delivery.buffer()` frames; creates the topic with
    /// `delivery` if it does not exist yet.
    pub fn frame_subscriber_with(
        &self,
        delivery: FrameDelivery,
    ) -> Result<FrameSubscriber, TransportError> {
        FrameSubscriber::create(self, delivery)
    }

    /// Blocks until one of `sources` has data: `Ok(Some(i))` for the first (in order) that has,
    /// `Ok(None)` when `timeout` passed, `Err(Interrupted)` on SIGINT/SIGTERM. `None` waits
    /// without limit. Meanwhile this transport's publishers serve connecting subscribers.
    pub fn wait_any(
        &self,
        sources: &[&dyn Waitable],
        timeout: Option<Duration>,
    ) -> Result<Option<usize>, TransportError> {
        wait::wait_any(&self.hub, sources, timeout)
    }

    /// Housekeeping without blocking (waits do this on their own): attaches this transport's
    /// subscribers to new publishers and lets its publishers deliver their history to
    /// subscribers that connected.
    pub fn serve_connections(&self) -> Result<(), TransportError> {
        self.hub.attach_local()?;
        self.hub.serve_keepers()
    }

    pub(crate) fn hub(&self) -> &Rc<Hub> {
        &self.hub
    }

    pub(crate) fn service(&self, name: &str) -> Result<ServiceName, TransportError> {
        ServiceName::new(name).map_err(|e| TransportError::ice("service name", name, e))
    }

    /// Opens (or creates) an event service.
    pub fn event(&self, name: &str) -> Result<EventFactory<ipc::Service>, TransportError> {
        let service = self.service(name)?;
        retry_in_flux(
            || {
                self.node
                    .service_builder(&service)
                    .event()
                    .max_notifiers(MAX_EVENT_PORTS)
                    .max_listeners(MAX_EVENT_PORTS)
                    .open_or_create()
            },
            |e| {
                matches!(
                    e,
                    iceoryx2::service::builder::event::EventOpenOrCreateError::SystemInFlux
                )
            },
        )
        .map_err(|e| TransportError::ice("event service open", name, e))
    }
}

/// The name of the control event service of a topic service.
pub(crate) fn control_name(service_name: &str) -> String {
    format!("{service_name}/connect")
}

/// Calls `open` again while it fails with an error `transient` accepts (a service being created
/// and removed at the same moment by other processes), a bounded number of times.
pub(crate) fn retry_in_flux<R, E>(
    mut open: impl FnMut() -> Result<R, E>,
    transient: impl Fn(&E) -> bool,
) -> Result<R, E> {
    let mut attempts = 0;
    loop {
        match open() {
            Err(e) if transient(&e) && attempts < 20 => {
                attempts += 1;
                std::thread::sleep(Duration::from_millis(5));
            }
            other => return other,
        }
    }
}

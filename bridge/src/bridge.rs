//! The bridge's two directions. The calling thread owns the local subscribers of the outbound
//! topics and puts what they deliver on zenoh; a second thread owns the local publishers of
//! the inbound topics and publishes what the zenoh subscribers (and the answers to resync
//! queries) hand it over a channel. Each thread opens its own transport (ports are `!Send`).

use crate::codec::{self, Compress};
use crate::config::{BridgeConfig, key_of, token_of};
use crate::error::BridgeError;
use imsl_common::msg::{ActuatorState, Belief, Command, FeatureSet, Topic, flags};
use imsl_transport::{
    FramePublisher, FrameSubscriber, Message, Publisher, Subscriber, Transport, Waitable,
    interrupted,
};
use std::collections::{BTreeMap, BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::bytes::ZBytes;
use zenoh::qos::CongestionControl;
use zenoh::sample::{Locality, SampleKind};

/// The file in the bridge's folder that holds its link state, one line per peer:
/// `PEER up|down UNIX_MS`.
pub const LINK_FILE: &str = "link.txt";
/// How often the threads look at the termination flag while nothing arrives.
const TICK: Duration = Duration::from_millis(50);
/// How long a bridge whose last end-of-run message went out waits for its peers to take it
/// (their tokens vanish when they end).
const LINGER: Duration = Duration::from_secs(5);
/// How long a resync query waits for answers.
const QUERY_TIMEOUT: Duration = Duration::from_secs(2);

/// One peer's link as the bridge last saw it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct LinkState {
    pub peer: String,
    pub up: bool,
    pub changed_unix_ms: u64,
}

impl LinkState {
    /// Reads a bridge's link file (`dir/link.txt`); missing or unreadable is no peers.
    pub fn read(dir: &Path) -> Vec<LinkState> {
        let Ok(text) = std::fs::read_to_string(dir.join(LINK_FILE)) else {
            return Vec::new();
        };
        text.lines()
            .filter_map(|l| {
                let mut words = l.split_whitespace();
                let peer = words.next()?.to_string();
                let up = words.next()? == "up";
                let changed_unix_ms = words.next()?.parse().ok()?;
                Some(LinkState {
                    peer,
                    up,
                    changed_unix_ms,
                })
            })
            .collect()
    }
}

impl LinkState {
    /// Marks every peer of the bridge whose folder is `dir` down (its bridge died: the
    /// supervisor says so for it).
    pub fn mark_down(dir: &Path) {
        let links = LinkState::read(dir);
        if links.iter().all(|l| !l.up) {
            return;
        }
        let now = unix_ms();
        write_links(
            dir,
            links.iter().map(|l| {
                let ms = if l.up { now } else { l.changed_unix_ms };
                (l.peer.as_str(), false, ms)
            }),
        );
    }
}

/// Replaces the link file in `dir` by the lines `PEER up|down UNIX_MS` of `links`
/// (atomically: readers see the old or the new file), the format [`LinkState::read`] reads.
fn write_links<'a>(dir: &Path, links: impl Iterator<Item = (&'a str, bool, u64)>) {
    let text: String = links
        .map(|(peer, up, ms)| format!("{peer} {} {ms}\n", if up { "up" } else { "down" }))
        .collect();
    let tmp = dir.join(format!("{LINK_FILE}.tmp"));
    if std::fs::write(&tmp, text).is_ok() {
        let _ = std::fs::rename(&tmp, dir.join(LINK_FILE));
    }
}

fn unix_ms() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_millis() as u64)
}

/// What both threads and the zenoh callbacks share.
struct Shared {
    host: String,
    dir: PathBuf,
    /// The last message put per outbound topic (answers resync queries).
    last: Mutex<HashMap<Topic, ZBytes>>,
    /// Peers seen, and whether each is up now.
    peers: Mutex<BTreeMap<String, (bool, u64)>>,
    /// Topics whose end-of-run message passed, and whether the last one was inbound.
    done: Mutex<(BTreeSet<&'static str>, bool)>,
}

impl Shared {
    fn log(&self, line: &str) {
        eprintln!("bridge {}: {line}", self.host);
    }

    fn peer_changed(&self, peer: &str, up: bool) {
        let mut peers = self.peers.lock().unwrap_or_else(|e| e.into_inner());
        let was = peers.get(peer).map(|p| p.0);
        if was == Some(up) {
            return;
        }
        peers.insert(peer.to_string(), (up, unix_ms()));
        self.log(&format!(
            "link to {peer} {}",
            if up { "up" } else { "down" }
        ));
        write_links(
            &self.dir,
            peers.iter().map(|(p, &(up, ms))| (p.as_str(), up, ms)),
        );
    }

    fn any_peer_up(&self) -> bool {
        let peers = self.peers.lock().unwrap_or_else(|e| e.into_inner());
        peers.values().any(|p| p.0)
    }

    fn mark_done(&self, topic: Topic, inbound: bool) {
        let mut done = self.done.lock().unwrap_or_else(|e| e.into_inner());
        done.0.insert(topic.name());
        done.1 = inbound;
    }
}

/// What the zenoh side hands the inbound thread.
enum Inbound {
    Data(Topic, ZBytes),
    /// A peer appeared: ask it for its last messages.
    Resync,
}

/// Runs the bridge until the end of the run has passed on every topic it carries (then it
/// returns `Ok`), or SIGINT/SIGTERM (`Err` that [`BridgeError::is_interrupted`]).
pub fn run_bridge(cfg: &BridgeConfig) -> Result<(), BridgeError> {
    let shared = Arc::new(Shared {
        host: cfg.host.clone(),
        dir: cfg.dir.clone(),
        last: Mutex::default(),
        peers: Mutex::default(),
        done: Mutex::default(),
    });
    // The transport first: it installs the signal handlers the loops watch.
    let transport = Transport::open(&cfg.domain, "bridge")?;
    let dictionary = cfg.dir.join(format!("bridge-{}.usrpwd", cfg.host));
    let zconfig = cfg.link.zenoh_config(&cfg.run, &dictionary)?;
    let session = zenoh::open(zconfig)
        .wait()
        .map_err(|e| BridgeError::Session(crate::error::without_locations(&e.to_string())))?;
    let _ = std::fs::remove_file(&dictionary);
    let result = bridge(cfg, &shared, &transport, &session);
    let _ = session.close().wait();
    result
}

fn bridge(
    cfg: &BridgeConfig,
    shared: &Arc<Shared>,
    transport: &Transport,
    session: &zenoh::Session,
) -> Result<(), BridgeError> {
    let (tx, rx) = mpsc::channel::<Inbound>();
    // Inbound: subscribers first, so nothing put after the peer sees our token is missed.
    let mut keep_subscribers = Vec::new();
    for &topic in &cfg.inbound {
        let tx = tx.clone();
        let sub = session
            .declare_subscriber(key_of(&cfg.run, topic))
            .allowed_origin(Locality::Remote)
            .callback(move |sample| {
                let _ = tx.send(Inbound::Data(topic, sample.payload().clone()));
            })
            .wait()
            .map_err(|e| BridgeError::zenoh("declaring a subscriber", e))?;
        keep_subscribers.push(sub);
    }
    // Outbound: a publisher and a queryable (the last message) per topic.
    let mut publishers = HashMap::new();
    let mut keep_queryables = Vec::new();
    for &topic in &cfg.outbound {
        let key = key_of(&cfg.run, topic);
        let publisher = session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(|e| BridgeError::zenoh("declaring a publisher", e))?;
        publishers.insert(topic, publisher);
        let last = shared.clone();
        let queryable = session
            .declare_queryable(key.clone())
            .callback(move |query| {
                let payload = {
                    let map = last.last.lock().unwrap_or_else(|e| e.into_inner());
                    map.get(&topic).cloned()
                };
                if let Some(payload) = payload {
                    let _ = query.reply(query.key_expr().clone(), payload).wait();
                }
            })
            .wait()
            .map_err(|e| BridgeError::zenoh("declaring a queryable", e))?;
        keep_queryables.push(queryable);
    }
    // Peers: every other bridge of the run announces itself with a liveliness token.
    let me = shared.clone();
    let resync = tx.clone();
    let prefix = format!("imsl/{}/bridge/", cfg.run);
    let _peers = session
        .liveliness()
        .declare_subscriber(format!("{prefix}*"))
        .history(true)
        .callback(move |sample| {
            let Some(peer) = sample.key_expr().as_str().strip_prefix(&prefix) else {
                return;
            };
            if peer == me.host {
                return;
            }
            let up = sample.kind() == SampleKind::Put;
            me.peer_changed(peer, up);
            if up {
                let _ = resync.send(Inbound::Resync);
            }
        })
        .wait()
        .map_err(|e| BridgeError::zenoh("watching the peers", e))?;
    drop(tx);

    let mut outbound = Outbound::open(transport, &cfg.outbound)?;
    let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let inbound_thread = {
        let cfg = cfg.clone();
        let shared = shared.clone();
        let session = session.clone();
        let stop = stop.clone();
        std::thread::Builder::new()
            .name("bridge-in".into())
            .spawn(move || inbound_loop(&cfg, &shared, &session, rx, &stop))
            .map_err(|e| BridgeError::Thread(format!("starting the inbound thread: {e}")))?
    };
    let _token = session
        .liveliness()
        .declare_token(token_of(&cfg.run, &cfg.host))
        .wait()
        .map_err(|e| BridgeError::zenoh("declaring the liveliness token", e))?;

    let carried: BTreeSet<&str> = cfg
        .outbound
        .iter()
        .chain(&cfg.inbound)
        .map(|t| t.name())
        .collect();
    let mut all_done_at: Option<Instant> = None;
    let result = (|| -> Result<(), BridgeError> {
        loop {
            if interrupted() {
                return Err(imsl_transport::TransportError::Interrupted.into());
            }
            if inbound_thread.is_finished() {
                return Err(BridgeError::Thread("the inbound thread ended".into()));
            }
            {
                let waitables = outbound.waitables();
                if waitables.is_empty() {
                    std::thread::sleep(TICK);
                } else {
                    transport.wait_any(&waitables, Some(TICK))?;
                }
            }
            outbound.forward(cfg.compress, shared, &publishers)?;
            let (done, last_inbound) = {
                let d = shared.done.lock().unwrap_or_else(|e| e.into_inner());
                (carried.iter().all(|t| d.0.contains(t)), d.1)
            };
            if done {
                // The peer answered our last end-of-run message: it has it. Else give it time
                // to take it and end (its token vanishes).
                if last_inbound || !shared.any_peer_up() {
                    return Ok(());
                }
                let since = *all_done_at.get_or_insert_with(Instant::now);
                if since.elapsed() >= LINGER {
                    return Ok(());
                }
            }
        }
    })();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let inbound = inbound_thread
        .join()
        .unwrap_or_else(|_| Err(BridgeError::Thread("the inbound thread panicked".into())));
    result.and(inbound)
}

/// The local subscribers of the outbound topics.
struct Outbound {
    state: Option<Subscriber<ActuatorState>>,
    frame: Option<FrameSubscriber>,
    features: Option<Subscriber<FeatureSet>>,
    belief: Option<Subscriber<Belief>>,
    command: Option<Subscriber<Command>>,
}

impl Outbound {
    fn open(t: &Transport, topics: &[Topic]) -> Result<Outbound, BridgeError> {
        let has = |topic| topics.contains(&topic);
        Ok(Outbound {
            state: has(Topic::ActuatorState)
                .then(|| t.subscriber())
                .transpose()?,
            frame: has(Topic::Frame)
                .then(|| t.frame_subscriber())
                .transpose()?,
            features: has(Topic::Features).then(|| t.subscriber()).transpose()?,
            belief: has(Topic::Belief).then(|| t.subscriber()).transpose()?,
            command: has(Topic::Command).then(|| t.subscriber()).transpose()?,
        })
    }

    fn waitables(&self) -> Vec<&dyn Waitable> {
        let mut w: Vec<&dyn Waitable> = Vec::new();
        if let Some(s) = &self.state {
            w.push(s);
        }
        if let Some(s) = &self.frame {
            w.push(s);
        }
        if let Some(s) = &self.features {
            w.push(s);
        }
        if let Some(s) = &self.belief {
            w.push(s);
        }
        if let Some(s) = &self.command {
            w.push(s);
        }
        w
    }

    /// Puts everything queued locally on zenoh, in arrival order per topic.
    fn forward(
        &mut self,
        compress: Compress,
        shared: &Shared,
        publishers: &HashMap<Topic, zenoh::pubsub::Publisher<'static>>,
    ) -> Result<(), BridgeError> {
        let put = |topic: Topic, bytes: Vec<u8>, done: bool| -> Result<(), BridgeError> {
            let payload = ZBytes::from(bytes);
            shared
                .last
                .lock()
                .unwrap_or_else(|e| e.into_inner())
                .insert(topic, payload.clone());
            publishers[&topic]
                .put(payload)
                .wait()
                .map_err(|e| BridgeError::zenoh("put", e))?;
            if done {
                shared.mark_done(topic, false);
            }
            Ok(())
        };
        fn small<T: Message>(
            sub: &mut Option<Subscriber<T>>,
            put: &dyn Fn(Topic, Vec<u8>, bool) -> Result<(), BridgeError>,
        ) -> Result<(), BridgeError> {
            let Some(sub) = sub else { return Ok(()) };
            while let Some(sample) = sub.try_recv()? {
                let done = sample.stamp().has(flags::DONE);
                put(T::TOPIC, codec::message_bytes::<T>(&sample).to_vec(), done)?;
            }
            Ok(())
        }
        small(&mut self.state, &put)?;
        if let Some(sub) = &mut self.frame {
            while let Some(sample) = sub.try_recv()? {
                let header = sample.header();
                let bytes = codec::encode_frame(header, sample.payload(), compress)?;
                let done = header.stamp.has(flags::DONE);
                drop(sample);
                put(Topic::Frame, bytes, done)?;
            }
        }
        small(&mut self.features, &put)?;
        small(&mut self.belief, &put)?;
        small(&mut self.command, &put)?;
        Ok(())
    }
}

/// The local publishers of the inbound topics.
struct InboundPorts {
    state: Option<Publisher<ActuatorState>>,
    /// Whether frames come in, and their publisher once the first one came (sized by it; a
    /// larger frame replaces it).
    frames: bool,
    frame: Option<FramePublisher>,
    features: Option<Publisher<FeatureSet>>,
    belief: Option<Publisher<Belief>>,
    command: Option<Publisher<Command>>,
}

/// The stamp (`k`, flags) at the start of every message's bytes.
fn stamp_of(bytes: &[u8]) -> Result<(u64, u32), BridgeError> {
    if bytes.len() < 24 {
        return Err(BridgeError::Malformed(format!(
            "a message of {} bytes, shorter than its stamp",
            bytes.len()
        )));
    }
    let k = u64::from_ne_bytes(bytes[0..8].try_into().unwrap_or_default());
    let flags = u32::from_ne_bytes(bytes[20..24].try_into().unwrap_or_default());
    Ok((k, flags))
}

impl InboundPorts {
    fn open(t: &Transport, topics: &[Topic]) -> Result<Self, BridgeError> {
        let has = |topic| topics.contains(&topic);
        Ok(InboundPorts {
            state: has(Topic::ActuatorState)
                .then(|| t.publisher())
                .transpose()?,
            frames: has(Topic::Frame),
            frame: None,
            features: has(Topic::Features).then(|| t.publisher()).transpose()?,
            belief: has(Topic::Belief).then(|| t.publisher()).transpose()?,
            command: has(Topic::Command).then(|| t.publisher()).transpose()?,
        })
    }

    fn publish(&mut self, t: &Transport, topic: Topic, bytes: &[u8]) -> Result<(), BridgeError> {
        fn small<T: Message>(p: &Option<Publisher<T>>, bytes: &[u8]) -> Result<(), BridgeError> {
            let Some(p) = p else { return Ok(()) };
            let mut msg = Box::<T>::new_uninit();
            // SAFETY: zeroes the box; the all-zero pattern is a valid `T` (`WireType`'s
            // contract), and message_from_bytes overwrites it whole.
            let mut msg = unsafe {
                msg.as_mut_ptr().write_bytes(0, 1);
                msg.assume_init()
            };
            codec::message_from_bytes(bytes, &mut *msg)?;
            p.send(&msg)?;
            Ok(())
        }
        match topic {
            Topic::ActuatorState => small(&self.state, bytes),
            Topic::Features => small(&self.features, bytes),
            Topic::Belief => small(&self.belief, bytes),
            Topic::Command => small(&self.command, bytes),
            Topic::Frame => {
                if !self.frames {
                    return Ok(());
                }
                let header = codec::frame_header(bytes)?;
                let len = header.layout().len();
                if self.frame.as_ref().is_none_or(|p| len > p.max_payload()) {
                    self.frame = None;
                    self.frame = Some(t.frame_publisher(header.layout())?);
                }
                let Some(p) = &self.frame else { return Ok(()) };
                let mut loan = p.loan(len)?;
                let (h, payload) = loan.parts_mut();
                *h = header;
                codec::decode_frame_payload(bytes, payload)?;
                loan.send()?;
                Ok(())
            }
        }
    }

    fn serve(&self) -> Result<(), BridgeError> {
        if let Some(p) = &self.state {
            p.serve_connections()?;
        }
        if let Some(p) = &self.frame {
            p.serve_connections()?;
        }
        if let Some(p) = &self.features {
            p.serve_connections()?;
        }
        if let Some(p) = &self.belief {
            p.serve_connections()?;
        }
        if let Some(p) = &self.command {
            p.serve_connections()?;
        }
        Ok(())
    }
}

fn inbound_loop(
    cfg: &BridgeConfig,
    shared: &Shared,
    session: &zenoh::Session,
    rx: mpsc::Receiver<Inbound>,
    stop: &std::sync::atomic::AtomicBool,
) -> Result<(), BridgeError> {
    let transport = Transport::open(&cfg.domain, "bridge-in")?;
    let mut ports = InboundPorts::open(&transport, &cfg.inbound)?;
    // The last stamp forwarded per topic, and the highest cycle.
    let mut seen: HashMap<Topic, ((u64, u32), u64)> = HashMap::new();
    let (replies_tx, replies) = mpsc::channel::<(Topic, ZBytes)>();
    loop {
        if stop.load(std::sync::atomic::Ordering::Relaxed) || interrupted() {
            return Ok(());
        }
        let item = match rx.recv_timeout(TICK) {
            Ok(item) => Some(item),
            Err(mpsc::RecvTimeoutError::Timeout) => None,
            Err(mpsc::RecvTimeoutError::Disconnected) => return Ok(()),
        };
        let mut batch: Vec<(Topic, ZBytes)> = replies.try_iter().collect();
        match item {
            Some(Inbound::Data(topic, payload)) => batch.push((topic, payload)),
            Some(Inbound::Resync) => {
                for &topic in &cfg.inbound {
                    let tx = replies_tx.clone();
                    session
                        .get(key_of(&cfg.run, topic))
                        .allowed_destination(Locality::Remote)
                        .timeout(QUERY_TIMEOUT)
                        .callback(move |reply| {
                            if let Ok(sample) = reply.result() {
                                let _ = tx.send((topic, sample.payload().clone()));
                            }
                        })
                        .wait()
                        .map_err(|e| BridgeError::zenoh("querying a peer", e))?;
                }
            }
            None => ports.serve()?,
        }
        for (topic, payload) in batch {
            let bytes = payload.to_bytes();
            let stamp = stamp_of(&bytes)?;
            if let Some((last, high)) = seen.get(&topic)
                && (*last == stamp || stamp.0 < *high)
            {
                continue;
            }
            ports.publish(&transport, topic, &bytes)?;
            let high = seen.get(&topic).map_or(stamp.0, |s| s.1.max(stamp.0));
            seen.insert(topic, (stamp, high));
            if stamp.1 & flags::DONE != 0 {
                shared.mark_done(topic, true);
            }
        }
    }
}

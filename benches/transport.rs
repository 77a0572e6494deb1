//! Round-trip latency of the imsl transport across two processes, against raw iceoryx2 and a Unix
//! domain socket (plain byte copy and postcard serialization) measured in the same run.
//!
//! The bench re-executes itself as the peer process (`IMSL_BENCH_PEER`). Each case sends a
//! message, the peer answers with a small message, and the time until the answer arrives is one
//! round trip. "small" is a `Command` answered by an `ActuatorState`; "frame" is a 640x480 RGB-D
//! frame (header plus 1,536,000 payload bytes, every byte written by the producer for each frame
//! unless the row says "header only") answered by an `ActuatorState`. Waits block on events.

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;
use imsl_common::msg::{ActuatorState, Command, FrameHeader, FrameLayout, Stamp};
use imsl_transport::{Transport, Wire, cleanup_run, run_config};
use serde::{Deserialize, Serialize};
use std::io::{BufRead, BufReader, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::process::{Child, Command as Process, Stdio};
use std::time::{Duration, Instant};

pub(crate) type Res<T> = Result<T, Box<dyn std::error::Error>>;

/// The frame of the frame cases unless a caller names another ([`run_case_sized`]).
pub(crate) const LAYOUT: FrameLayout = FrameLayout {
    width: 640,
    height: 480,
};
/// The environment variable that hands a peer its frame size (`WIDTHxHEIGHT`).
const FRAME_ENV: &str = "IMSL_BENCH_FRAME";
const SMALL_ITERS: usize = 5000;
const FRAME_ITERS: usize = 300;
const WARMUP_FRACTION: usize = 10;
const PATIENCE: Option<Duration> = Some(Duration::from_secs(30));

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Case {
    RawSmall,
    ImslSmall,
    UdsSmallBytes,
    UdsSmallPostcard,
    RawFrame,
    ImslFrame,
    ImslFrameHeader,
    UdsFrameBytes,
    UdsFramePostcard,
}

impl Case {
    const ALL: [Case; 9] = [
        Case::RawSmall,
        Case::ImslSmall,
        Case::UdsSmallBytes,
        Case::UdsSmallPostcard,
        Case::RawFrame,
        Case::ImslFrame,
        Case::ImslFrameHeader,
        Case::UdsFrameBytes,
        Case::UdsFramePostcard,
    ];

    pub(crate) fn name(self) -> &'static str {
        match self {
            Case::RawSmall => "small: raw iceoryx2 (Listener wait)",
            Case::ImslSmall => "small: imsl transport",
            Case::UdsSmallBytes => "small: Unix socket, plain bytes",
            Case::UdsSmallPostcard => "small: Unix socket, postcard",
            Case::RawFrame => "frame: raw iceoryx2 (all bytes written)",
            Case::ImslFrame => "frame: imsl transport (all bytes written)",
            Case::ImslFrameHeader => "frame: imsl transport (header only)",
            Case::UdsFrameBytes => "frame: Unix socket, plain copy",
            Case::UdsFramePostcard => "frame: Unix socket, postcard to Vec",
        }
    }

    fn key(self) -> String {
        format!("{self:?}")
    }

    fn from_key(key: &str) -> Option<Case> {
        Case::ALL.into_iter().find(|c| c.key() == key)
    }

    fn iterations(self) -> usize {
        match self {
            Case::RawSmall | Case::ImslSmall | Case::UdsSmallBytes | Case::UdsSmallPostcard => {
                SMALL_ITERS
            }
            _ => FRAME_ITERS,
        }
    }

    fn writes_frame(self) -> bool {
        !matches!(self, Case::ImslFrameHeader)
    }
}

fn command(k: u64) -> Command {
    Command {
        stamp: Stamp::new(k),
        action: 1,
        theta: 0.5,
        ..Default::default()
    }
}

fn state(k: u64) -> ActuatorState {
    ActuatorState {
        stamp: Stamp::new(k),
        theta: 0.25,
        ..Default::default()
    }
}

fn header(k: u64, layout: FrameLayout) -> FrameHeader {
    FrameHeader {
        stamp: Stamp::new(k),
        width: layout.width,
        height: layout.height,
        ..Default::default()
    }
}

/// "Renders" frame `k`: writes every payload byte.
fn render(payload: &mut [u8], k: u64) {
    payload.fill(k as u8);
}

fn bytes_of<T: Copy>(value: &T) -> &[u8] {
    // SAFETY: the protocol messages are plain `repr(C)` data; viewing them as bytes is sound.
    unsafe { std::slice::from_raw_parts((value as *const T).cast::<u8>(), size_of::<T>()) }
}

fn read_value<T: Copy + Default>(stream: &mut UnixStream) -> Res<T> {
    let mut value = T::default();
    // SAFETY: every bit pattern is a valid protocol message (integers and floats only).
    let bytes = unsafe {
        std::slice::from_raw_parts_mut((&mut value as *mut T).cast::<u8>(), size_of::<T>())
    };
    stream.read_exact(bytes)?;
    Ok(value)
}

// Postcard mirrors of the messages (the protocol types are not serde types).
#[derive(Serialize, Deserialize)]
struct PcCommand {
    k: u64,
    t_ns: u64,
    version: u32,
    flags: u32,
    action: u32,
    aspects: u32,
    theta: f64,
    m1: f64,
    m2: [f64; 3],
}

#[derive(Serialize, Deserialize)]
struct PcState {
    k: u64,
    theta: f64,
    commanded_theta: f64,
    action: u32,
    fault: u32,
}

#[derive(Serialize, Deserialize)]
struct PcFrame {
    k: u64,
    width: u32,
    height: u32,
    intrinsics: [f64; 6],
    action: u32,
    payload: Bytes,
}

/// A byte buffer serialized as one byte string (not element by element).
struct Bytes(Vec<u8>);

impl Serialize for Bytes {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_bytes(&self.0)
    }
}

impl<'de> Deserialize<'de> for Bytes {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl<'de> serde::de::Visitor<'de> for Visitor {
            type Value = Bytes;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a byte string")
            }
            fn visit_bytes<E>(self, v: &[u8]) -> Result<Bytes, E> {
                Ok(Bytes(v.to_vec()))
            }
            fn visit_borrowed_bytes<E>(self, v: &'de [u8]) -> Result<Bytes, E> {
                Ok(Bytes(v.to_vec()))
            }
        }
        d.deserialize_bytes(Visitor)
    }
}

fn write_message(stream: &mut UnixStream, bytes: &[u8]) -> Res<()> {
    stream.write_all(&(bytes.len() as u32).to_le_bytes())?;
    stream.write_all(bytes)?;
    Ok(())
}

fn read_message(stream: &mut UnixStream, buffer: &mut Vec<u8>) -> Res<()> {
    let mut len = [0u8; 4];
    stream.read_exact(&mut len)?;
    buffer.resize(u32::from_le_bytes(len) as usize, 0);
    stream.read_exact(buffer)?;
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Raw iceoryx2 ports (the baseline the transport should stay close to).

struct Raw {
    node: Node<ipc::Service>,
}

impl Raw {
    fn open(run: &str) -> Res<Raw> {
        let config = run_config(run)?;
        let node = NodeBuilder::new()
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()?;
        Ok(Raw { node })
    }

    fn name(topic: &str) -> Res<ServiceName> {
        Ok(ServiceName::new(&format!("bench/raw/{topic}"))?)
    }

    fn event(
        &self,
        topic: &str,
    ) -> Res<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>> {
        Ok(self
            .node
            .service_builder(&Self::name(topic)?)
            .event()
            .open_or_create()?)
    }

    fn small<T: imsl_transport::WireType>(
        &self,
        topic: &str,
    ) -> Res<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, Wire<T>, ()>,
    > {
        Ok(self
            .node
            .service_builder(&Self::name(topic)?)
            .publish_subscribe::<Wire<T>>()
            .enable_safe_overflow(false)
            .subscriber_max_buffer_size(4)
            .open_or_create()?)
    }

    fn frame(
        &self,
    ) -> Res<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<
            ipc::Service,
            [u8],
            Wire<FrameHeader>,
        >,
    > {
        Ok(self
            .node
            .service_builder(&Self::name("frame")?)
            .publish_subscribe::<[u8]>()
            .user_header::<Wire<FrameHeader>>()
            .enable_safe_overflow(false)
            .max_subscribers(2)
            .subscriber_max_buffer_size(1)
            .subscriber_max_borrowed_samples(1)
            .open_or_create()?)
    }
}

/// Blocks on `listener` until `try_get` yields.
fn raw_wait<R>(
    listener: &iceoryx2::port::listener::Listener<ipc::Service>,
    mut try_get: impl FnMut() -> Res<Option<R>>,
) -> Res<R> {
    loop {
        if let Some(value) = try_get()? {
            return Ok(value);
        }
        listener.timed_wait(|_| {}, Duration::from_secs(30))?;
    }
}

// ---------------------------------------------------------------------------------------------
// The ping side (this process) of every case; returns the round trips.

fn ping(case: Case, layout: FrameLayout, run: &str, peer: &mut Peer) -> Res<Vec<Duration>> {
    let n = case.iterations();
    let mut rtts = Vec::with_capacity(n);
    match case {
        Case::ImslSmall => {
            let t = Transport::open(run, "ping")?;
            let commands = t.publisher::<Command>()?;
            let mut states = t.subscriber::<ActuatorState>()?;
            peer.ready()?;
            for k in 0..n as u64 {
                let start = Instant::now();
                commands.send(&command(k))?;
                let reply = states.recv(PATIENCE)?.ok_or("no reply")?;
                rtts.push(start.elapsed());
                assert_eq!(reply.stamp.k, k);
            }
        }
        Case::ImslFrame | Case::ImslFrameHeader => {
            let t = Transport::open(run, "ping")?;
            let frames = t.frame_publisher(layout)?;
            let mut states = t.subscriber::<ActuatorState>()?;
            peer.ready()?;
            for k in 0..n as u64 {
                let start = Instant::now();
                let mut loan = frames.loan(layout.len())?;
                let (h, payload) = loan.parts_mut();
                *h = header(k, layout);
                if case.writes_frame() {
                    render(payload, k);
                }
                loan.send()?;
                let reply = states.recv(PATIENCE)?.ok_or("no reply")?;
                rtts.push(start.elapsed());
                assert_eq!(reply.stamp.k, k);
            }
        }
        Case::RawSmall => {
            let raw = Raw::open(run)?;
            let ping_service = raw.small::<Command>("ping")?;
            let pong_service = raw.small::<ActuatorState>("pong")?;
            let ping_event = raw.event("ping")?;
            let pong_event = raw.event("pong")?;
            let publisher = ping_service.publisher_builder().create()?;
            let notifier = ping_event.notifier_builder().create()?;
            let listener = pong_event.listener_builder().create()?;
            let subscriber = pong_service.subscriber_builder().create()?;
            peer.ready()?;
            publisher.update_connections()?;
            for k in 0..n as u64 {
                let start = Instant::now();
                publisher
                    .loan_uninit()?
                    .write_payload(Wire(command(k)))
                    .send()?;
                notifier.notify()?;
                let reply = raw_wait(&listener, || Ok(subscriber.receive()?))?;
                rtts.push(start.elapsed());
                assert_eq!(reply.payload().0.stamp.k, k);
            }
        }
        Case::RawFrame => {
            let raw = Raw::open(run)?;
            let frame_service = raw.frame()?;
            let pong_service = raw.small::<ActuatorState>("pong")?;
            let ping_event = raw.event("ping")?;
            let pong_event = raw.event("pong")?;
            let publisher = frame_service
                .publisher_builder()
                .initial_max_slice_len(layout.len())
                .create()?;
            let notifier = ping_event.notifier_builder().create()?;
            let listener = pong_event.listener_builder().create()?;
            let subscriber = pong_service.subscriber_builder().create()?;
            peer.ready()?;
            publisher.update_connections()?;
            for k in 0..n as u64 {
                let start = Instant::now();
                let uninit = publisher.loan_slice_uninit(layout.len())?;
                // SAFETY: mapped shared memory always holds defined bytes; every byte is a valid u8.
                let mut sample = unsafe { uninit.assume_init() };
                sample.user_header_mut().0 = header(k, layout);
                render(sample.payload_mut(), k);
                sample.send()?;
                notifier.notify()?;
                let reply = raw_wait(&listener, || Ok(subscriber.receive()?))?;
                rtts.push(start.elapsed());
                assert_eq!(reply.payload().0.stamp.k, k);
            }
        }
        Case::UdsSmallBytes => {
            let mut stream = peer.connect()?;
            for k in 0..n as u64 {
                let start = Instant::now();
                stream.write_all(bytes_of(&command(k)))?;
                let reply: ActuatorState = read_value(&mut stream)?;
                rtts.push(start.elapsed());
                assert_eq!(reply.stamp.k, k);
            }
        }
        Case::UdsSmallPostcard => {
            let mut stream = peer.connect()?;
            let mut buffer = Vec::new();
            for k in 0..n as u64 {
                let start = Instant::now();
                let c = command(k);
                let msg = PcCommand {
                    k: c.stamp.k,
                    t_ns: c.stamp.t_ns,
                    version: c.stamp.version,
                    flags: c.stamp.flags,
                    action: c.action,
                    aspects: c.aspects,
                    theta: c.theta,
                    m1: c.m1,
                    m2: [c.m2_min, c.m2_median, c.m2_max],
                };
                write_message(&mut stream, &postcard::to_allocvec(&msg)?)?;
                read_message(&mut stream, &mut buffer)?;
                let reply: PcState = postcard::from_bytes(&buffer)?;
                rtts.push(start.elapsed());
                assert_eq!(reply.k, k);
            }
        }
        Case::UdsFrameBytes => {
            let mut stream = peer.connect()?;
            let mut payload = vec![0u8; layout.len()];
            for k in 0..n as u64 {
                let start = Instant::now();
                render(&mut payload, k);
                stream.write_all(bytes_of(&header(k, layout)))?;
                stream.write_all(&payload)?;
                let reply: ActuatorState = read_value(&mut stream)?;
                rtts.push(start.elapsed());
                assert_eq!(reply.stamp.k, k);
            }
        }
        Case::UdsFramePostcard => {
            let mut stream = peer.connect()?;
            let mut buffer = Vec::new();
            let mut frame = PcFrame {
                k: 0,
                width: layout.width,
                height: layout.height,
                intrinsics: [500.0, 500.0, 320.0, 240.0, 0.001, 0.0],
                action: 0,
                payload: Bytes(vec![0u8; layout.len()]),
            };
            for k in 0..n as u64 {
                let start = Instant::now();
                frame.k = k;
                render(&mut frame.payload.0, k);
                write_message(&mut stream, &postcard::to_allocvec(&frame)?)?;
                read_message(&mut stream, &mut buffer)?;
                let reply: PcState = postcard::from_bytes(&buffer)?;
                rtts.push(start.elapsed());
                assert_eq!(reply.k, k);
            }
        }
    }
    Ok(rtts)
}

// ---------------------------------------------------------------------------------------------
// The peer side, run in the child process.

fn pong(case: Case, layout: FrameLayout, run: &str, socket: &str) -> Res<()> {
    let n = case.iterations() as u64;
    let ready = || {
        println!("@ready");
        std::io::stdout().flush()
    };
    match case {
        Case::ImslSmall => {
            let t = Transport::open(run, "pong")?;
            let mut commands = t.subscriber::<Command>()?;
            let states = t.publisher::<ActuatorState>()?;
            ready()?;
            for _ in 0..n {
                let cmd = commands.recv(PATIENCE)?.ok_or("no ping")?;
                states.send(&state(cmd.stamp.k))?;
            }
        }
        Case::ImslFrame | Case::ImslFrameHeader => {
            let t = Transport::open(run, "pong")?;
            let mut frames = t.frame_subscriber()?;
            let states = t.publisher::<ActuatorState>()?;
            ready()?;
            for _ in 0..n {
                let frame = frames.recv(PATIENCE)?.ok_or("no ping")?;
                let k = frame.header().stamp.k;
                if case.writes_frame() {
                    assert_eq!(frame.payload()[layout.len() - 1], k as u8);
                }
                drop(frame);
                states.send(&state(k))?;
            }
        }
        Case::RawSmall | Case::RawFrame => {
            let raw = Raw::open(run)?;
            let pong_service = raw.small::<ActuatorState>("pong")?;
            let ping_event = raw.event("ping")?;
            let pong_event = raw.event("pong")?;
            let listener = ping_event.listener_builder().create()?;
            let publisher = pong_service.publisher_builder().create()?;
            let notifier = pong_event.notifier_builder().create()?;
            if case == Case::RawSmall {
                let ping_service = raw.small::<Command>("ping")?;
                let subscriber = ping_service.subscriber_builder().create()?;
                ready()?;
                publisher.update_connections()?;
                for _ in 0..n {
                    let k = raw_wait(&listener, || {
                        Ok(subscriber.receive()?.map(|s| s.payload().0.stamp.k))
                    })?;
                    publisher
                        .loan_uninit()?
                        .write_payload(Wire(state(k)))
                        .send()?;
                    notifier.notify()?;
                }
            } else {
                let frame_service = raw.frame()?;
                let subscriber = frame_service.subscriber_builder().create()?;
                ready()?;
                publisher.update_connections()?;
                for _ in 0..n {
                    let k = raw_wait(&listener, || {
                        Ok(subscriber.receive()?.map(|s| {
                            let k = s.user_header().0.stamp.k;
                            assert_eq!(s.payload()[layout.len() - 1], k as u8);
                            k
                        }))
                    })?;
                    publisher
                        .loan_uninit()?
                        .write_payload(Wire(state(k)))
                        .send()?;
                    notifier.notify()?;
                }
            }
        }
        Case::UdsSmallBytes
        | Case::UdsSmallPostcard
        | Case::UdsFrameBytes
        | Case::UdsFramePostcard => {
            let listener = UnixListener::bind(socket)?;
            ready()?;
            let (mut stream, _) = listener.accept()?;
            let mut buffer = Vec::new();
            let mut payload = vec![0u8; layout.len()];
            for _ in 0..n {
                match case {
                    Case::UdsSmallBytes => {
                        let cmd: Command = read_value(&mut stream)?;
                        stream.write_all(bytes_of(&state(cmd.stamp.k)))?;
                    }
                    Case::UdsFrameBytes => {
                        let h: FrameHeader = read_value(&mut stream)?;
                        stream.read_exact(&mut payload)?;
                        assert_eq!(payload[layout.len() - 1], h.stamp.k as u8);
                        stream.write_all(bytes_of(&state(h.stamp.k)))?;
                    }
                    _ => {
                        read_message(&mut stream, &mut buffer)?;
                        let k = if case == Case::UdsSmallPostcard {
                            postcard::from_bytes::<PcCommand>(&buffer)?.k
                        } else {
                            let frame: PcFrame = postcard::from_bytes(&buffer)?;
                            assert_eq!(frame.payload.0[layout.len() - 1], frame.k as u8);
                            frame.k
                        };
                        let reply = PcState {
                            k,
                            theta: 0.25,
                            commanded_theta: 0.0,
                            action: 0,
                            fault: 0,
                        };
                        write_message(&mut stream, &postcard::to_allocvec(&reply)?)?;
                    }
                }
            }
            drop(listener);
            let _ = std::fs::remove_file(socket);
        }
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// Orchestration.

struct Peer {
    child: Child,
    lines: std::io::Lines<BufReader<std::process::ChildStdout>>,
    socket: String,
}

impl Peer {
    fn spawn(case: Case, layout: FrameLayout, run: &str, socket: &str) -> Res<Peer> {
        let mut child = Process::new(std::env::current_exe()?)
            .env("IMSL_BENCH_PEER", case.key())
            .env(FRAME_ENV, format!("{}x{}", layout.width, layout.height))
            .env("IMSL_BENCH_RUN", run)
            .env("IMSL_BENCH_SOCKET", socket)
            .stdout(Stdio::piped())
            .spawn()?;
        let stdout = child.stdout.take().ok_or("peer stdout")?;
        Ok(Peer {
            child,
            lines: BufReader::new(stdout).lines(),
            socket: socket.to_string(),
        })
    }

    fn ready(&mut self) -> Res<()> {
        for line in self.lines.by_ref() {
            if line? == "@ready" {
                return Ok(());
            }
        }
        Err("peer exited before it was ready".into())
    }

    fn connect(&mut self) -> Res<UnixStream> {
        self.ready()?;
        Ok(UnixStream::connect(&self.socket)?)
    }
}

fn percentile(sorted: &[Duration], p: f64) -> Duration {
    let i = ((sorted.len() as f64 - 1.0) * p).round() as usize;
    sorted[i]
}

fn micros(d: Duration) -> f64 {
    d.as_secs_f64() * 1e6
}

/// Runs `case` against a peer process (this executable, re-run with `IMSL_BENCH_PEER`; its
/// `main` must call [`run_peer_if_asked`] first); the median and p99 round trip.
pub(crate) fn run_case(case: Case) -> Res<(Duration, Duration)> {
    run_case_sized(case, LAYOUT)
}

/// [`run_case`] with frames of `layout` in the frame cases.
pub(crate) fn run_case_sized(case: Case, layout: FrameLayout) -> Res<(Duration, Duration)> {
    let run = format!("bench-{}-{}", std::process::id(), case.key().to_lowercase());
    let socket = format!(
        "/tmp/imsl-bench-{}-{}.sock",
        std::process::id(),
        case.key().to_lowercase()
    );
    let _ = std::fs::remove_file(&socket);
    let mut peer = Peer::spawn(case, layout, &run, &socket)?;
    let result = ping(case, layout, &run, &mut peer);
    let status = peer.child.wait()?;
    let _ = std::fs::remove_file(&socket);
    cleanup_run(&run)?;
    let rtts = result?;
    if !status.success() {
        return Err(format!("peer of {} failed: {status}", case.name()).into());
    }
    let mut measured = rtts[rtts.len() / WARMUP_FRACTION..].to_vec();
    measured.sort_unstable();
    Ok((percentile(&measured, 0.5), percentile(&measured, 0.99)))
}

/// Time to write every byte of one frame into a loaned shared-memory sample (no send).
pub(crate) fn fill_cost(layout: FrameLayout) -> Res<Duration> {
    let run = format!("bench-{}-fill", std::process::id());
    let mut times = Vec::new();
    {
        let t = Transport::open(&run, "fill")?;
        let frames = t.frame_publisher(layout)?;
        for k in 0..FRAME_ITERS as u64 {
            let mut loan = frames.loan(layout.len())?;
            let start = Instant::now();
            render(loan.payload_mut(), k);
            times.push(start.elapsed());
        }
    }
    cleanup_run(&run)?;
    times.sort_unstable();
    Ok(percentile(&times, 0.5))
}

/// Runs the peer side of a case if this process was started as a peer by [`run_case`].
pub(crate) fn run_peer_if_asked() -> Option<Res<()>> {
    let key = std::env::var("IMSL_BENCH_PEER").ok()?;
    Some((|| {
        let case = Case::from_key(&key).ok_or("unknown case")?;
        let run = std::env::var("IMSL_BENCH_RUN")?;
        let socket = std::env::var("IMSL_BENCH_SOCKET")?;
        let frame = std::env::var(FRAME_ENV)?;
        let layout = frame
            .split_once('x')
            .and_then(|(w, h)| {
                Some(FrameLayout {
                    width: w.parse().ok()?,
                    height: h.parse().ok()?,
                })
            })
            .ok_or_else(|| format!("{FRAME_ENV}={frame}: expected WIDTHxHEIGHT"))?;
        pong(case, layout, &run, &socket)
    })())
}

fn main() -> Res<()> {
    if let Some(peer) = run_peer_if_asked() {
        return peer;
    }
    imsl_transport::quiet_iceoryx2_logs();

    let mut results = Vec::new();
    for case in Case::ALL {
        let (median, p99) = run_case(case)?;
        eprintln!(
            "{:<44} median {:>9.1} us  p99 {:>9.1} us",
            case.name(),
            micros(median),
            micros(p99)
        );
        results.push((case, median, p99));
    }
    let fill = fill_cost(LAYOUT)?;
    let get = |case: Case| {
        results
            .iter()
            .find(|r| r.0 == case)
            .map(|r| r.1)
            .unwrap_or_default()
    };

    println!();
    println!(
        "Round trip across two processes ({} small / {} frame iterations, first {}% warm-up dropped)",
        SMALL_ITERS,
        FRAME_ITERS,
        100 / WARMUP_FRACTION
    );
    println!(
        "{:<44} {:>11} {:>11} {:>12}",
        "case", "median us", "p99 us", "vs imsl"
    );
    for (case, median, p99) in &results {
        let base = if matches!(
            case,
            Case::RawSmall | Case::ImslSmall | Case::UdsSmallBytes | Case::UdsSmallPostcard
        ) {
            get(Case::ImslSmall)
        } else {
            get(Case::ImslFrame)
        };
        let ratio = median.as_secs_f64() / base.as_secs_f64();
        println!(
            "{:<44} {:>11.1} {:>11.1} {:>11.2}x",
            case.name(),
            micros(*median),
            micros(*p99),
            ratio
        );
    }
    println!(
        "{:<44} {:>11.1}",
        "reference: writing 1.5 MB into a loan (no send)",
        micros(fill)
    );
    println!();
    let ratio = |a: Case, b: Case| get(a).as_secs_f64() / get(b).as_secs_f64();
    println!(
        "imsl / raw iceoryx2, small:                 {:.2}x (goal <= 2x)",
        ratio(Case::ImslSmall, Case::RawSmall)
    );
    println!(
        "imsl / raw iceoryx2, frame:                 {:.2}x",
        ratio(Case::ImslFrame, Case::RawFrame)
    );
    println!(
        "Unix socket plain copy / imsl, frame:       {:.1}x",
        ratio(Case::UdsFrameBytes, Case::ImslFrame)
    );
    println!(
        "Unix socket postcard / imsl, frame:         {:.1}x",
        ratio(Case::UdsFramePostcard, Case::ImslFrame)
    );
    println!(
        "Unix socket plain copy / imsl header-only:  {:.1}x (transport cost, rendering excluded)",
        ratio(Case::UdsFrameBytes, Case::ImslFrameHeader)
    );
    println!(
        "Unix socket postcard / imsl header-only:    {:.1}x",
        ratio(Case::UdsFramePostcard, Case::ImslFrameHeader)
    );
    Ok(())
}

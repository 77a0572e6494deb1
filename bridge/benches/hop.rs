//! The offboard link against the local hop, in one run: the median one-way hop of a small
//! message (a `Command`, half a ping-pong round trip) through iceoryx2 shared memory and through
//! a zenoh session pair on 127.0.0.1 (reliable, `CongestionControl::Block`, express, as the
//! bridge sends), and lockstep RGB-D frames per second (one frame in flight, answered by a
//! small acknowledgement, as a lockstep run sends them) at 320x240 (the room) and 640x480 (the
//! turntable), through iceoryx2 and through zenoh raw, LZ4 and PNG (each frame encoded from the
//! sample and decoded into a buffer, as the bridges do). Real rendered frames. Prints a table.
//!
//! `cargo bench -p imsl-bridge --bench hop` (run it with `nice -n 10` on a shared machine and
//! note the load average).

use imsl_bridge::codec::{self, Compress, message_bytes};
use imsl_common::msg::{ActuatorState, Command, FrameLayout, Stamp};
use imsl_transport::{Transport, cleanup_run};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::qos::CongestionControl;

const SMALL_ROUNDS: usize = 2000;
const FRAME_SECONDS: f64 = 3.0;

fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v[v.len() / 2]
}

/// Median one-way hop through iceoryx2: a command out, an actuator state back.
fn iceoryx2_hop(run: &str) -> Duration {
    let echo_run = run.to_string();
    let ready = std::sync::mpsc::channel::<()>();
    let echo = std::thread::spawn(move || {
        let t = Transport::open(&echo_run, "echo").unwrap();
        let mut commands = t.subscriber::<Command>().unwrap();
        let states = t.publisher::<ActuatorState>().unwrap();
        ready.0.send(()).unwrap();
        for _ in 0..SMALL_ROUNDS {
            let c = commands
                .recv(Some(Duration::from_secs(10)))
                .unwrap()
                .unwrap();
            let k = c.stamp.k;
            drop(c);
            states
                .send(&ActuatorState {
                    stamp: Stamp::new(k),
                    ..Default::default()
                })
                .unwrap();
        }
    });
    let t = Transport::open(run, "ping").unwrap();
    let commands = t.publisher::<Command>().unwrap();
    let mut states = t.subscriber::<ActuatorState>().unwrap();
    ready.1.recv().unwrap();
    let mut hops = Vec::with_capacity(SMALL_ROUNDS);
    for k in 0..SMALL_ROUNDS as u64 {
        let start = Instant::now();
        commands
            .send(&Command {
                stamp: Stamp::new(k),
                ..Default::default()
            })
            .unwrap();
        let s = states.recv(Some(Duration::from_secs(10))).unwrap().unwrap();
        assert_eq!(s.stamp.k, k);
        hops.push(start.elapsed() / 2);
    }
    echo.join().unwrap();
    median(hops)
}

fn zenoh_session(listen: Option<u16>, connect: Option<u16>) -> zenoh::Session {
    let mut c = zenoh::Config::default();
    let mut set = |k: &str, v: String| c.insert_json5(k, &v).unwrap();
    set("mode", "\"peer\"".into());
    set("scouting/multicast/enabled", "false".into());
    set("scouting/gossip/enabled", "false".into());
    let ep = |p: Option<u16>| match p {
        Some(p) => format!("[\"tcp/127.0.0.1:{p}\"]"),
        None => "[]".into(),
    };
    set("listen/endpoints", ep(listen));
    set("connect/endpoints", ep(connect));
    zenoh::open(c).wait().unwrap()
}

/// A pair of zenoh sessions joined over 127.0.0.1.
fn zenoh_pair() -> (zenoh::Session, zenoh::Session) {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let a = zenoh_session(Some(port), None);
    let b = zenoh_session(None, Some(port));
    let start = Instant::now();
    while a.info().peers_zid().wait().next().is_none() {
        assert!(start.elapsed() < Duration::from_secs(10), "no zenoh link");
        std::thread::sleep(Duration::from_millis(10));
    }
    (a, b)
}

fn publisher(s: &zenoh::Session, key: &str) -> zenoh::pubsub::Publisher<'static> {
    s.declare_publisher(key.to_string())
        .congestion_control(CongestionControl::Block)
        .express(true)
        .wait()
        .unwrap()
}

/// Median one-way hop through zenoh: a command's bytes out, an actuator state's bytes back.
fn zenoh_hop(a: &zenoh::Session, b: &zenoh::Session) -> Duration {
    let back = publisher(b, "bench/hop/back");
    let _echo = b
        .declare_subscriber("bench/hop/out")
        .callback(move |s| {
            let _ = back.put(s.payload().clone()).wait();
        })
        .wait()
        .unwrap();
    let out = publisher(a, "bench/hop/out");
    let replies = a.declare_subscriber("bench/hop/back").wait().unwrap();
    std::thread::sleep(Duration::from_millis(200));
    let mut hops = Vec::with_capacity(SMALL_ROUNDS);
    for k in 0..SMALL_ROUNDS as u64 {
        let c = Command {
            stamp: Stamp::new(k),
            ..Default::default()
        };
        let start = Instant::now();
        out.put(message_bytes(&c).to_vec()).wait().unwrap();
        replies
            .recv_timeout(Duration::from_secs(10))
            .unwrap()
            .unwrap();
        hops.push(start.elapsed() / 2);
    }
    median(hops)
}

/// Lockstep frames per second through iceoryx2 (a frame out, an actuator state back).
fn iceoryx2_frames(run: &str, header: imsl_common::msg::FrameHeader, payload: &[u8]) -> f64 {
    let echo_run = run.to_string();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let stop2 = stop.clone();
    let ready = std::sync::mpsc::channel::<()>();
    let echo = std::thread::spawn(move || {
        let t = Transport::open(&echo_run, "echo").unwrap();
        let mut frames = t.frame_subscriber().unwrap();
        let states = t.publisher::<ActuatorState>().unwrap();
        ready.0.send(()).unwrap();
        while !stop2.load(std::sync::atomic::Ordering::Relaxed) {
            let Some(f) = frames.recv(Some(Duration::from_millis(100))).unwrap() else {
                continue;
            };
            let k = f.header().stamp.k;
            drop(f);
            states
                .send(&ActuatorState {
                    stamp: Stamp::new(k),
                    ..Default::default()
                })
                .unwrap();
        }
    });
    let t = Transport::open(run, "camera").unwrap();
    let frames = t.frame_publisher(header.layout()).unwrap();
    let mut states = t.subscriber::<ActuatorState>().unwrap();
    ready.1.recv().unwrap();
    let start = Instant::now();
    let mut n = 0u64;
    while start.elapsed().as_secs_f64() < FRAME_SECONDS {
        let mut loan = frames.loan(payload.len()).unwrap();
        let (h, p) = loan.parts_mut();
        *h = header;
        h.stamp.k = n;
        p.copy_from_slice(payload);
        loan.send().unwrap();
        let s = states.recv(Some(Duration::from_secs(10))).unwrap().unwrap();
        assert_eq!(s.stamp.k, n);
        n += 1;
    }
    let fps = n as f64 / start.elapsed().as_secs_f64();
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    echo.join().unwrap();
    fps
}

/// Lockstep frames per second through zenoh: encoded from the frame, decoded into a payload
/// buffer on the other side, acknowledged.
fn zenoh_frames(
    a: &zenoh::Session,
    b: &zenoh::Session,
    header: imsl_common::msg::FrameHeader,
    payload: &[u8],
    compress: Compress,
    tag: &str,
) -> (f64, f64) {
    let (out_key, back_key) = (
        format!("bench/frame/{tag}/out"),
        format!("bench/frame/{tag}/back"),
    );
    let back = publisher(b, &back_key);
    let len = payload.len();
    let _echo = b
        .declare_subscriber(out_key.clone())
        .callback(move |s| {
            let bytes = s.payload().to_bytes();
            let mut into = vec![0u8; len];
            codec::decode_frame_payload(&bytes, &mut into).unwrap();
            let k = codec::frame_header(&bytes).unwrap().stamp.k;
            let _ = back.put(k.to_le_bytes().to_vec()).wait();
        })
        .wait()
        .unwrap();
    let out = publisher(a, &out_key);
    let acks = a.declare_subscriber(back_key).wait().unwrap();
    std::thread::sleep(Duration::from_millis(200));
    let start = Instant::now();
    let (mut n, mut bytes) = (0u64, 0usize);
    while start.elapsed().as_secs_f64() < FRAME_SECONDS {
        let mut h = header;
        h.stamp.k = n;
        let encoded = codec::encode_frame(&h, payload, compress).unwrap();
        bytes += encoded.len();
        out.put(encoded).wait().unwrap();
        let ack = acks.recv_timeout(Duration::from_secs(10)).unwrap().unwrap();
        assert_eq!(ack.payload().to_bytes().as_ref(), n.to_le_bytes());
        n += 1;
    }
    let fps = n as f64 / start.elapsed().as_secs_f64();
    (fps, bytes as f64 / n as f64 / len as f64)
}

fn main() {
    // `cargo bench` passes `--bench`; nothing else to parse.
    let run = format!("bench-hop-{}", std::process::id());
    imsl_transport::quiet_iceoryx2_logs();
    let (a, b) = zenoh_pair();
    let local = iceoryx2_hop(&run);
    let remote = zenoh_hop(&a, &b);
    println!("| small message (Command), median one-way hop | iceoryx2 | zenoh, 127.0.0.1 |");
    println!("| --- | --- | --- |");
    println!(
        "| hop | {:.1} us | {:.1} us |",
        local.as_secs_f64() * 1e6,
        remote.as_secs_f64() * 1e6
    );
    println!();
    println!(
        "| lockstep RGB-D frames/s | iceoryx2 | zenoh raw | zenoh lz4 (size) | zenoh png (size) |"
    );
    println!("| --- | --- | --- | --- | --- |");
    for (world, label) in [("room", "320x240"), ("turntable", "640x480")] {
        let text = imsl_sim::world::built_in(world).unwrap();
        let w = imsl_sim::world::World::from_toml_named(text, world).unwrap();
        let (header, payload) = imsl_sim::render::render_frame(&w, w.initial_theta(), 0, 0);
        assert_eq!(payload.len(), FrameLayout { ..header.layout() }.len());
        let ice = iceoryx2_frames(&format!("{run}-{world}"), header, &payload);
        let (raw, _) = zenoh_frames(
            &a,
            &b,
            header,
            &payload,
            Compress::None,
            &format!("{world}-raw"),
        );
        let (lz4, lz4_size) = zenoh_frames(
            &a,
            &b,
            header,
            &payload,
            Compress::Lz4,
            &format!("{world}-lz4"),
        );
        let (png, png_size) = zenoh_frames(
            &a,
            &b,
            header,
            &payload,
            Compress::Png,
            &format!("{world}-png"),
        );
        println!(
            "| {label} | {ice:.0} | {raw:.0} | {lz4:.0} ({:.0}%) | {png:.0} ({:.0}%) |",
            lz4_size * 100.0,
            png_size * 100.0
        );
        let _ = cleanup_run(&format!("{run}-{world}"));
    }
    let _ = a.close().wait();
    let _ = b.close().wait();
    let _ = cleanup_run(&run);
}

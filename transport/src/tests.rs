//! Tests of the transport: in-process round trips, zero-copy frames, isolation, lockstep bursts,
//! history for late subscribers, and multi-process hot swap, SIGKILL cleanup and interrupts
//! (the test binary re-executes itself as the child process, see [`child_process`]).

use super::*;
use imsl_common::msg::{
    ActuatorState, Belief, Command, FeatureSet, FrameHeader, FrameLayout, MAX_ASPECTS,
    MAX_FEATURES, Stamp,
};
use proptest::prelude::*;
use std::io::{BufRead, BufReader};
use std::process::{Child, ChildStdout, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::thread;

/// Generous limit after which a hanging test aborts the test binary (so it fails).
const WATCHDOG: Duration = Duration::from_secs(120);
/// How long a receive that must succeed may take before the test gives up.
const PATIENCE: Option<Duration> = Some(Duration::from_secs(30));

const ROLE_VAR: &str = "IMSL_TRANSPORT_TEST_ROLE";
const RUN_VAR: &str = "IMSL_TRANSPORT_TEST_RUN";
const FROM_VAR: &str = "IMSL_TRANSPORT_TEST_FROM";
const TO_VAR: &str = "IMSL_TRANSPORT_TEST_TO";
/// Exit status of a child that ended on `TransportError::Interrupted`.
const EXIT_INTERRUPTED: i32 = 42;

fn unique_run(tag: &str) -> String {
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    format!(
        "t{}-{tag}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )
}

/// Aborts the process if the test is still running after `limit`.
struct Watchdog {
    _stop: mpsc::Sender<()>,
}

impl Watchdog {
    fn new(name: &'static str) -> Self {
        let (stop, stopped) = mpsc::channel::<()>();
        thread::spawn(move || {
            if let Err(mpsc::RecvTimeoutError::Timeout) = stopped.recv_timeout(WATCHDOG) {
                eprintln!("watchdog: test {name} still running after {WATCHDOG:?}; aborting");
                std::process::abort();
            }
        });
        Watchdog { _stop: stop }
    }
}

/// Removes a run's resources when the test ends, also when it fails.
struct RunGuard(String);

impl Drop for RunGuard {
    fn drop(&mut self) {
        let _ = cleanup_run(&self.0);
    }
}

/// Cleans the run up and checks that nothing of it is left on disk.
fn assert_cleaned(run: &str) -> CleanupReport {
    let report = cleanup_run(run).expect("cleanup_run");
    let left = leftover_files(run).expect("leftover_files");
    assert!(
        left.is_empty(),
        "files of run {run} left after cleanup: {left:?}"
    );
    report
}

fn command(k: u64) -> Command {
    Command {
        stamp: Stamp::new(k),
        action: (k % 7) as u32,
        theta: k as f64 * 0.5,
        ..Default::default()
    }
}

/// The file of this process's memory map that holds the byte at `ptr`, and that byte's offset
/// in the file, from /proc/self/maps.
fn mapping_of(ptr: *const u8) -> Option<(String, usize)> {
    let addr = ptr as usize;
    let maps = std::fs::read_to_string("/proc/self/maps").ok()?;
    maps.lines().find_map(|line| {
        let mut parts = line.split_whitespace();
        let (lo, hi) = parts.next()?.split_once('-')?;
        let (lo, hi) = (
            usize::from_str_radix(lo, 16).ok()?,
            usize::from_str_radix(hi, 16).ok()?,
        );
        let offset = usize::from_str_radix(parts.nth(1)?, 16).ok()?;
        let path = parts.nth(2)?;
        (lo <= addr && addr < hi).then(|| (path.to_string(), offset + (addr - lo)))
    })
}

// ---------------------------------------------------------------------------------------------
// Child processes.

/// Entry point of the child processes the multi-process tests start (by re-executing this test
/// binary with `--ignored --exact`); it refuses to run on its own.
#[test]
#[ignore = "entry point of the child processes of the multi-process tests"]
fn child_process() {
    let role = std::env::var(ROLE_VAR).expect("only run as a child of the transport tests");
    let run = std::env::var(RUN_VAR).expect("child needs a run");
    // SAFETY: plain prctl call; the child dies with its parent (e.g. a watchdog abort).
    unsafe {
        libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGKILL);
    }
    let range = || {
        let get = |var| std::env::var(var).ok().and_then(|v| v.parse::<u64>().ok());
        get(FROM_VAR).expect("FROM")..=get(TO_VAR).expect("TO")
    };
    let code = match role.as_str() {
        "publish-then-wait" => child_publish_then_wait(&run, range()),
        "interrupt-recv" => child_interrupt_recv(&run),
        "interrupt-send" => child_interrupt_send(&run),
        "late-subscriber" => child_late_subscriber(&run),
        "frame-publisher" => child_frame_publisher(&run),
        "idle-subscriber" => child_idle_subscriber(&run),
        "stuck-after-interrupt" => child_stuck_after_interrupt(&run),
        other => panic!("unknown child role {other}"),
    };
    std::process::exit(code);
}

fn exit_code(result: Result<i32, TransportError>) -> i32 {
    match result {
        Ok(code) => code,
        Err(TransportError::Interrupted) => EXIT_INTERRUPTED,
        Err(e) => {
            eprintln!("child failed: {e}");
            1
        }
    }
}

fn say(line: &str) {
    use std::io::Write;
    let mut out = std::io::stdout().lock();
    let _ = writeln!(out, "@{line}");
    let _ = out.flush();
}

/// Publishes the commands of `range`, then blocks until a termination signal.
fn child_publish_then_wait(run: &str, range: std::ops::RangeInclusive<u64>) -> i32 {
    exit_code((|| {
        let transport = Transport::open(run, "child-publisher")?;
        let publisher = transport.publisher::<Command>()?;
        let mut idle = transport.subscriber::<Belief>()?;
        for k in range {
            publisher.send(&command(k))?;
        }
        say("sent");
        idle.recv(None)?;
        Ok(3)
    })())
}

/// Blocks in a receive that nothing satisfies; a signal must end it with `Interrupted`.
fn child_interrupt_recv(run: &str) -> i32 {
    exit_code((|| {
        let transport = Transport::open(run, "child-waiter")?;
        let mut subscriber = transport.subscriber::<Command>()?;
        say("waiting");
        subscriber.recv(None)?;
        Ok(3)
    })())
}

/// Publishes to a subscriber that never reads, so a send blocks; a signal must end it.
fn child_interrupt_send(run: &str) -> i32 {
    exit_code((|| {
        let transport = Transport::open(run, "child-sender")?;
        let publisher = transport.publisher::<Command>()?;
        for k in 0..1000 {
            publisher.send(&command(k))?;
            say(&format!("sent {k}"));
        }
        // Every send went through: the subscriber's queue overflowed or dropped samples.
        Ok(5)
    })())
}

/// Connects late to the actuator state, answers with a command of the same cycle, then waits
/// for the next state before leaving.
fn child_late_subscriber(run: &str) -> i32 {
    exit_code((|| {
        let transport = Transport::open(run, "child-camera")?;
        let mut states = transport.subscriber::<ActuatorState>()?;
        let commands = transport.publisher::<Command>()?;
        let Some(state) = states.recv(PATIENCE)? else {
            return Ok(6);
        };
        commands.send(&command(state.stamp.k))?;
        drop(state);
        match states.recv(PATIENCE)? {
            Some(next) if next.stamp.k == 8 => Ok(0),
            _ => Ok(7),
        }
    })())
}

/// Renders one 640x480 frame straight into shared memory, then waits for a termination signal.
fn child_frame_publisher(run: &str) -> i32 {
    exit_code((|| {
        let transport = Transport::open(run, "child-camera")?;
        let layout = FrameLayout {
            width: 640,
            height: 480,
        };
        let frames = transport.frame_publisher(layout)?;
        let mut idle = transport.subscriber::<Belief>()?;
        let mut loan = frames.loan(layout.len())?;
        let (header, payload) = loan.parts_mut();
        *header = FrameHeader {
            stamp: Stamp::new(21),
            width: 640,
            height: 480,
            ..Default::default()
        };
        for (i, byte) in payload.iter_mut().enumerate() {
            *byte = (i % 253) as u8;
        }
        loan.send()?;
        say("sent");
        idle.recv(None)?;
        Ok(3)
    })())
}

/// Subscribes to the commands and never reads them.
fn child_idle_subscriber(run: &str) -> i32 {
    exit_code((|| {
        let transport = Transport::open(run, "child-monitor")?;
        let _commands = transport.subscriber::<Command>()?;
        let mut idle = transport.subscriber::<Belief>()?;
        say("subscribed");
        idle.recv(None)?;
        Ok(3)
    })())
}

/// Ends its wait on the first signal, then stays busy outside the transport.
fn child_stuck_after_interrupt(run: &str) -> i32 {
    let transport = Transport::open(run, "child-stuck").expect("transport");
    let mut subscriber = transport.subscriber::<Command>().expect("subscriber");
    say("waiting");
    if !matches!(subscriber.recv(None), Err(TransportError::Interrupted)) {
        return 3;
    }
    say("interrupted");
    loop {
        thread::sleep(Duration::from_millis(10));
    }
}

struct ChildProcess {
    child: Child,
    lines: std::io::Lines<BufReader<ChildStdout>>,
}

impl ChildProcess {
    fn spawn(role: &str, run: &str, range: Option<(u64, u64)>) -> Self {
        let exe = std::env::current_exe().expect("test binary path");
        let mut cmd = std::process::Command::new(exe);
        cmd.args([
            "--exact",
            "tests::child_process",
            "--ignored",
            "--nocapture",
        ])
        .args(["--test-threads", "1"])
        .env(ROLE_VAR, role)
        .env(RUN_VAR, run)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit());
        if let Some((from, to)) = range {
            cmd.env(FROM_VAR, from.to_string())
                .env(TO_VAR, to.to_string());
        }
        let mut child = cmd.spawn().expect("spawn child");
        let stdout = child.stdout.take().expect("child stdout");
        ChildProcess {
            child,
            lines: BufReader::new(stdout).lines(),
        }
    }

    /// Reads the child's protocol lines until `line` (the test harness may print its own text
    /// before ours on the same line).
    fn expect_line(&mut self, line: &str) {
        let wanted = format!("@{line}");
        for got in self.lines.by_ref() {
            if got.expect("child stdout").ends_with(&wanted) {
                return;
            }
        }
        panic!("child ended before printing {wanted}");
    }

    fn signal(&self, signal: i32) {
        // SAFETY: sends a signal to our own child process.
        let rc = unsafe { libc::kill(self.child.id() as libc::pid_t, signal) };
        assert_eq!(rc, 0, "kill({}, {signal})", self.child.id());
    }

    fn wait(&mut self) -> std::process::ExitStatus {
        self.child.wait().expect("wait for child")
    }
}

impl Drop for ChildProcess {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

// ---------------------------------------------------------------------------------------------
// Names and prefixes.

#[test]
fn run_names_are_validated() {
    for good in ["r", "run-1.2", "T7", &"a".repeat(MAX_RUN_LEN)] {
        assert!(validate_run_name(good).is_ok(), "{good}");
    }
    for bad in [
        "",
        "a_b",
        "a/b",
        "-a",
        ".a",
        "a b",
        "é",
        &"a".repeat(MAX_RUN_LEN + 1),
    ] {
        let err = validate_run_name(bad).expect_err(bad);
        assert!(err.to_string().contains(&format!("{bad:?}")), "{err}");
    }
    assert!(matches!(
        Transport::open("a_b", "x"),
        Err(TransportError::InvalidRun { .. })
    ));
}

proptest! {
    #[test]
    fn run_prefixes_never_overlap(a in "[a-z0-9][a-z0-9.-]{0,20}", b in "[a-z0-9][a-z0-9.-]{0,20}") {
        prop_assert!(validate_run_name(&a).is_ok());
        prop_assert!(run_config(&b).is_ok());
        if a != b {
            // A run's cleanup sweeps files by prefix: it must never match another run's files.
            prop_assert!(!run_prefix(&a).starts_with(&run_prefix(&b)));
        }
    }
}

// ---------------------------------------------------------------------------------------------
// In-process behaviour.

#[test]
fn every_message_type_round_trips() {
    let _watchdog = Watchdog::new("every_message_type_round_trips");
    let run = unique_run("roundtrip");
    let _guard = RunGuard(run.clone());
    {
        let t = Transport::open(&run, "roundtrip").unwrap();

        let state = ActuatorState {
            stamp: Stamp::new(5),
            theta: 1.25,
            commanded_theta: 1.5,
            action: 3,
            fault: 2,
        };
        let state_pub = t.publisher::<ActuatorState>().unwrap();
        let mut state_sub = t.subscriber::<ActuatorState>().unwrap();
        state_pub.send(&state).unwrap();
        assert_eq!(*state_sub.recv(PATIENCE).unwrap().unwrap(), state);

        let cmd = Command {
            m1: 0.25,
            m2_min: 0.1,
            m2_median: 0.2,
            m2_max: 0.3,
            ..command(9)
        };
        let cmd_pub = t.publisher::<Command>().unwrap();
        let mut cmd_sub = t.subscriber::<Command>().unwrap();
        cmd_pub.send(&cmd).unwrap();
        assert_eq!(*cmd_sub.recv(PATIENCE).unwrap().unwrap(), cmd);

        // The large messages are written in place.
        let features_pub = t.publisher::<FeatureSet>().unwrap();
        let mut features_sub = t.subscriber::<FeatureSet>().unwrap();
        features_pub
            .send_with(|f| {
                f.stamp = Stamp::new(11);
                f.count = MAX_FEATURES as u32;
                for (i, feature) in f.features.iter_mut().enumerate() {
                    feature.x = i as f32;
                    feature.xyz = [f32::NAN, 1.0, i as f32];
                }
            })
            .unwrap();
        let got = features_sub.recv(PATIENCE).unwrap().unwrap();
        assert_eq!(got.stamp, Stamp::new(11));
        assert_eq!(got.features().len(), MAX_FEATURES);
        assert_eq!(got.features[MAX_FEATURES - 1].x, (MAX_FEATURES - 1) as f32);
        assert!(got.features[3].xyz[0].is_nan());
        assert_eq!(got.features[3].xyz[2], 3.0);
        drop(got);

        let belief_pub = t.publisher::<Belief>().unwrap();
        let mut belief_sub = t.subscriber::<Belief>().unwrap();
        let mut loan = belief_pub.loan().unwrap();
        assert_eq!(loan.count, 0, "loans start zeroed");
        loan.stamp = Stamp::new(12);
        loan.count = MAX_ASPECTS as u32;
        loan.probs.fill(1.0 / MAX_ASPECTS as f64);
        loan.send().unwrap();
        let got = belief_sub.recv(PATIENCE).unwrap().unwrap();
        assert_eq!(got.stamp.k, 12);
        assert_eq!(got.probs().len(), MAX_ASPECTS);
        assert!((got.probs().iter().sum::<f64>() - 1.0).abs() < 1e-9);

        // Nothing else is queued, and an empty wait times out.
        assert!(cmd_sub.try_recv().unwrap().is_none());
        assert!(
            cmd_sub
                .recv(Some(Duration::from_millis(20)))
                .unwrap()
                .is_none()
        );
    }
    assert_cleaned(&run);
}

#[test]
fn frames_are_written_and_read_in_shared_memory() {
    let _watchdog = Watchdog::new("frames_are_written_and_read_in_shared_memory");
    let run = unique_run("frame");
    let _guard = RunGuard(run.clone());
    let shm_prefix = format!("/dev/shm/{}", run_prefix(&run));
    {
        let t = Transport::open(&run, "frames").unwrap();
        let layout = FrameLayout {
            width: 640,
            height: 480,
        };
        let publisher = t.frame_publisher(layout).unwrap();
        let mut subscriber = t.frame_subscriber().unwrap();
        assert_eq!(publisher.max_payload(), 1_536_000);

        let mut loan = publisher.loan(layout.len()).unwrap();
        let (header, payload) = loan.parts_mut();
        *header = FrameHeader {
            stamp: Stamp::new(4),
            width: 640,
            height: 480,
            fx: 500.0,
            ..Default::default()
        };
        let written_at = payload.as_ptr();
        for (i, byte) in payload.iter_mut().enumerate() {
            *byte = (i % 251) as u8;
        }
        let written = mapping_of(written_at).expect("loan is mapped");
        assert!(
            written.0.starts_with(&shm_prefix),
            "loan lives in {written:?}, not in the run's shm"
        );
        loan.send().unwrap();

        let frame = subscriber.recv(PATIENCE).unwrap().unwrap();
        assert_eq!(frame.header().stamp.k, 4);
        assert_eq!(frame.header().fx, 500.0);
        assert_eq!(frame.payload().len(), layout.len());
        // The subscriber reads the very bytes the publisher wrote: same file, same offset.
        let read = mapping_of(frame.payload().as_ptr()).expect("sample is mapped");
        assert_eq!(read, written, "the received payload is not the loaned one");
        assert!(
            frame
                .payload()
                .iter()
                .enumerate()
                .all(|(i, &b)| b == (i % 251) as u8)
        );
        let view = frame.frame();
        assert_eq!(view.rgb_at(1, 0), [3, 4, 5]);
        assert_eq!(view.depth.len(), layout.depth_len());
        drop(frame);

        // A loan beyond the size fixed at creation and a header that lies are refused.
        assert!(matches!(
            publisher.loan(layout.len() + 1),
            Err(TransportError::FrameTooLarge {
                len: 1_536_001,
                max: 1_536_000
            })
        ));
        let mut small = publisher.loan(100).unwrap();
        small.header_mut().width = 640;
        small.header_mut().height = 480;
        let err = small.send().unwrap_err();
        assert!(
            matches!(err, TransportError::MalformedFrame { got: 100, .. }),
            "{err}"
        );
        assert!(subscriber.try_recv().unwrap().is_none());

        // A smaller frame than the maximum is fine when the header says so.
        let mut small = publisher
            .loan(
                FrameLayout {
                    width: 4,
                    height: 2,
                }
                .len(),
            )
            .unwrap();
        small.header_mut().width = 4;
        small.header_mut().height = 2;
        small.payload_mut().fill(7);
        small.send().unwrap();
        let frame = subscriber.recv(PATIENCE).unwrap().unwrap();
        assert_eq!(frame.frame().depth_raw(3, 1), 0x0707);
    }
    assert_cleaned(&run);
}

#[test]
fn a_frame_publisher_reserves_only_its_frames() {
    let _watchdog = Watchdog::new("a_frame_publisher_reserves_only_its_frames");
    let run = unique_run("budget");
    let _guard = RunGuard(run.clone());
    let shm_bytes = |run: &str| -> u64 {
        let files = leftover_files(run).unwrap();
        files
            .iter()
            .filter(|f| f.starts_with("/dev/shm"))
            .map(|f| std::fs::metadata(f).unwrap().len())
            .sum()
    };
    {
        let t = Transport::open(&run, "budget").unwrap();
        let before = shm_bytes(&run);
        let layout = FrameLayout {
            width: 640,
            height: 480,
        };
        let _frames = t.frame_publisher(layout).unwrap();
        let q = FRAME_QOS;
        let chunks = (q.max_subscribers * (q.buffer + q.borrowed) + q.history + q.loaned) as u64;
        let reserved = shm_bytes(&run) - before;
        let frame = layout.len() as u64;
        assert!(
            reserved >= chunks * frame,
            "{reserved} bytes for {chunks} frames"
        );
        // Headers and management data add little; an element padding or a larger QoS would not.
        assert!(
            reserved <= chunks * (frame + 4096) + 65536,
            "{reserved} bytes for {chunks} frames"
        );
    }
    assert_cleaned(&run);
}

#[test]
fn runs_with_the_same_topics_are_isolated() {
    let _watchdog = Watchdog::new("runs_with_the_same_topics_are_isolated");
    let (run_a, run_b) = (unique_run("iso-a"), unique_run("iso-b"));
    let (_guard_a, _guard_b) = (RunGuard(run_a.clone()), RunGuard(run_b.clone()));
    {
        let a = Transport::open(&run_a, "a").unwrap();
        let b = Transport::open(&run_b, "b").unwrap();
        let pub_a = a.publisher::<Command>().unwrap();
        let mut sub_a = a.subscriber::<Command>().unwrap();
        let mut sub_b = b.subscriber::<Command>().unwrap();
        let pub_b = b.publisher::<Command>().unwrap();
        pub_a.send(&command(1)).unwrap();
        pub_b.send(&command(2)).unwrap();
        assert_eq!(sub_a.recv(PATIENCE).unwrap().unwrap().stamp.k, 1);
        assert_eq!(sub_b.recv(PATIENCE).unwrap().unwrap().stamp.k, 2);
        assert!(
            sub_a
                .recv(Some(Duration::from_millis(100)))
                .unwrap()
                .is_none()
        );
        assert!(
            sub_b
                .recv(Some(Duration::from_millis(100)))
                .unwrap()
                .is_none()
        );

        // Their files are apart too.
        let files_a = leftover_files(&run_a).unwrap();
        assert!(!files_a.is_empty());
        assert!(
            files_a
                .iter()
                .all(|f| !leftover_files(&run_b).unwrap().contains(f))
        );
    }
    assert_cleaned(&run_a);
    assert_cleaned(&run_b);
}

#[test]
fn a_burst_to_a_slow_subscriber_loses_nothing() {
    let _watchdog = Watchdog::new("a_burst_to_a_slow_subscriber_loses_nothing");
    const N: u64 = 10_000;
    let run = unique_run("burst");
    let _guard = RunGuard(run.clone());
    {
        let t = Transport::open(&run, "slow-subscriber").unwrap();
        let mut subscriber = t.subscriber::<Command>().unwrap();
        let producer_run = run.clone();
        let producer = thread::spawn(move || -> Result<(), TransportError> {
            let t = Transport::open(&producer_run, "fast-publisher")?;
            let publisher = t.publisher::<Command>()?;
            for k in 0..N {
                publisher.send(&command(k))?;
            }
            Ok(())
        });
        for k in 0..N {
            let got = subscriber
                .recv(PATIENCE)
                .unwrap()
                .expect("sample within patience");
            assert_eq!(*got, command(k), "sample {k} out of order or corrupted");
            if k % 100 == 0 {
                thread::sleep(Duration::from_millis(2));
            }
        }
        producer.join().expect("producer thread").unwrap();
        assert!(
            subscriber
                .recv(Some(Duration::from_millis(50)))
                .unwrap()
                .is_none()
        );
    }
    assert_cleaned(&run);
}

#[test]
fn a_late_subscriber_receives_the_last_sample() {
    let _watchdog = Watchdog::new("a_late_subscriber_receives_the_last_sample");
    let run = unique_run("history");
    let _guard = RunGuard(run.clone());
    {
        let t = Transport::open(&run, "history").unwrap();
        let publisher = t.publisher::<Command>().unwrap();
        publisher.send(&command(40)).unwrap();
        publisher.send(&command(41)).unwrap();
        let mut late = t.subscriber::<Command>().unwrap();
        assert_eq!(late.recv(PATIENCE).unwrap().unwrap().stamp.k, 41);
        assert!(
            late.try_recv().unwrap().is_none(),
            "history is the last sample only"
        );

        let frames = t
            .frame_publisher(FrameLayout {
                width: 2,
                height: 2,
            })
            .unwrap();
        let mut loan = frames.loan(20).unwrap();
        loan.header_mut().width = 2;
        loan.header_mut().height = 2;
        loan.header_mut().stamp = Stamp::new(41);
        loan.send().unwrap();
        let mut late_frames = t.frame_subscriber().unwrap();
        assert_eq!(
            late_frames
                .recv(PATIENCE)
                .unwrap()
                .unwrap()
                .header()
                .stamp
                .k,
            41
        );
    }
    assert_cleaned(&run);
}

#[test]
fn a_publisher_blocked_in_a_wait_still_serves_a_late_subscriber() {
    let _watchdog = Watchdog::new("a_publisher_blocked_in_a_wait_still_serves_a_late_subscriber");
    let run = unique_run("serve");
    let _guard = RunGuard(run.clone());
    {
        let (published, is_published) = mpsc::channel();
        let actuator_run = run.clone();
        // The actuator publishes state 3 and then only waits for command 3.
        let actuator = thread::spawn(move || -> Result<u64, TransportError> {
            let t = Transport::open(&actuator_run, "actuator")?;
            let states = t.publisher::<ActuatorState>()?;
            let mut commands = t.subscriber::<Command>()?;
            states.send(&ActuatorState {
                stamp: Stamp::new(3),
                ..Default::default()
            })?;
            published.send(()).expect("test thread alive");
            let cmd = commands.recv(PATIENCE)?.expect("command within patience");
            Ok(cmd.stamp.k)
        });
        is_published.recv().unwrap();
        thread::sleep(Duration::from_millis(50));
        // The "camera" connects after the state was published.
        let t = Transport::open(&run, "camera").unwrap();
        let mut states = t.subscriber::<ActuatorState>().unwrap();
        let commands = t.publisher::<Command>().unwrap();
        let state = states.recv(PATIENCE).unwrap().expect("history sample");
        assert_eq!(state.stamp.k, 3);
        commands.send(&command(3)).unwrap();
        assert_eq!(actuator.join().expect("actuator thread").unwrap(), 3);
    }
    assert_cleaned(&run);
}

#[test]
fn wait_any_reports_the_subscriber_with_data() {
    let _watchdog = Watchdog::new("wait_any_reports_the_subscriber_with_data");
    let run = unique_run("any");
    let _guard = RunGuard(run.clone());
    {
        let t = Transport::open(&run, "monitor").unwrap();
        let mut commands = t.subscriber::<Command>().unwrap();
        let mut states = t.subscriber::<ActuatorState>().unwrap();
        let state_pub = t.publisher::<ActuatorState>().unwrap();
        let short = Some(Duration::from_millis(20));
        assert_eq!(t.wait_any(&[&commands, &states], short).unwrap(), None);
        state_pub
            .send(&ActuatorState {
                stamp: Stamp::new(1),
                ..Default::default()
            })
            .unwrap();
        assert_eq!(
            t.wait_any(&[&commands, &states], PATIENCE).unwrap(),
            Some(1)
        );
        assert_eq!(states.try_recv().unwrap().unwrap().stamp.k, 1);
        assert!(commands.try_recv().unwrap().is_none());
    }
    assert_cleaned(&run);
}

// ---------------------------------------------------------------------------------------------
// Several processes.

#[test]
fn a_killed_publisher_is_replaced_and_the_subscriber_continues() {
    let _watchdog = Watchdog::new("a_killed_publisher_is_replaced_and_the_subscriber_continues");
    let run = unique_run("hotswap");
    let _guard = RunGuard(run.clone());
    {
        let t = Transport::open(&run, "subscriber").unwrap();
        let mut commands = t.subscriber::<Command>().unwrap();

        // More commands than the subscriber's queue holds: the child blocks until we read.
        let mut first = ChildProcess::spawn("publish-then-wait", &run, Some((0, 6)));
        for k in 0..=6 {
            assert_eq!(*commands.recv(PATIENCE).unwrap().unwrap(), command(k));
        }
        first.expect_line("sent");
        first.signal(libc::SIGKILL);
        let status = first.wait();
        assert_eq!(
            std::os::unix::process::ExitStatusExt::signal(&status),
            Some(libc::SIGKILL)
        );

        let mut second = ChildProcess::spawn("publish-then-wait", &run, Some((7, 13)));
        for k in 7..=13 {
            assert_eq!(*commands.recv(PATIENCE).unwrap().unwrap(), command(k));
        }
        second.expect_line("sent");
        // The replacement ends cleanly on SIGTERM.
        second.signal(libc::SIGTERM);
        assert_eq!(second.wait().code(), Some(EXIT_INTERRUPTED));
        assert!(commands.try_recv().unwrap().is_none());
    }
    assert_cleaned(&run);
}

#[test]
fn a_frame_from_another_process_is_read_in_its_shared_memory() {
    let _watchdog = Watchdog::new("a_frame_from_another_process_is_read_in_its_shared_memory");
    let run = unique_run("xframe");
    let _guard = RunGuard(run.clone());
    {
        let t = Transport::open(&run, "feature-extraction").unwrap();
        let mut frames = t.frame_subscriber().unwrap();
        let mut camera = ChildProcess::spawn("frame-publisher", &run, None);
        let frame = frames
            .recv(PATIENCE)
            .unwrap()
            .expect("frame from the child");
        assert_eq!(frame.header().stamp.k, 21);
        assert!(
            frame
                .payload()
                .iter()
                .enumerate()
                .all(|(i, &b)| b == (i % 253) as u8)
        );
        // The payload is mapped from the camera's data segment, not copied into our memory.
        let (file, _) = mapping_of(frame.payload().as_ptr()).expect("payload is mapped");
        let shm = format!("/dev/shm/{}", run_prefix(&run));
        assert!(
            file.starts_with(&shm) && file.ends_with(".data"),
            "payload read from {file}"
        );
        drop(frame);
        camera.expect_line("sent");
        camera.signal(libc::SIGTERM);
        assert_eq!(camera.wait().code(), Some(EXIT_INTERRUPTED));
    }
    assert_cleaned(&run);
}

#[test]
fn a_killed_subscriber_with_a_full_queue_does_not_stall_its_publisher() {
    let _watchdog =
        Watchdog::new("a_killed_subscriber_with_a_full_queue_does_not_stall_its_publisher");
    let run = unique_run("deadsub");
    let _guard = RunGuard(run.clone());
    {
        let t = Transport::open(&run, "learner").unwrap();
        let commands = t.publisher::<Command>().unwrap();
        let mut live = t.subscriber::<Command>().unwrap();
        let mut monitor = ChildProcess::spawn("idle-subscriber", &run, None);
        monitor.expect_line("subscribed");
        monitor.signal(libc::SIGKILL);
        monitor.wait();
        // (Opening a service or creating a node now would clean the dead node up already.)
        // Far more than the dead subscriber's queue holds: without the dead-node cleanup of a
        // stalled send this blocks for good (and the watchdog fails the test).
        let n = 3 * SMALL_QOS.buffer as u64;
        for k in 0..n {
            commands.send(&command(k)).unwrap();
            assert_eq!(*live.recv(PATIENCE).unwrap().unwrap(), command(k));
        }
    }
    assert_cleaned(&run);
}

#[test]
fn cleanup_removes_everything_a_killed_process_left() {
    let _watchdog = Watchdog::new("cleanup_removes_everything_a_killed_process_left");
    let run = unique_run("killed");
    let _guard = RunGuard(run.clone());
    let mut child = ChildProcess::spawn("publish-then-wait", &run, Some((0, 2)));
    child.expect_line("sent");
    child.signal(libc::SIGKILL);
    child.wait();

    let left = leftover_files(&run).unwrap();
    assert!(
        left.iter().any(|f| f.starts_with("/dev/shm"))
            && left.iter().any(|f| f.starts_with("/tmp")),
        "a killed process leaves shared memory and node files: {left:?}"
    );
    let report = assert_cleaned(&run);
    assert_eq!(report.dead_nodes_removed, 1, "{report:?}");
    assert_eq!(report.alive_nodes, 0);
    assert!(report.global_segment_removed);
}

#[test]
fn a_run_is_dead_once_no_node_lives_and_its_files_rest() {
    let _watchdog = Watchdog::new("a_run_is_dead_once_no_node_lives_and_its_files_rest");
    let run = unique_run("dead");
    let _guard = RunGuard(run.clone());
    let mut child = ChildProcess::spawn("publish-then-wait", &run, Some((0, 2)));
    child.expect_line("sent");
    // A live node keeps the run alive however old its files are.
    assert!(!run_has_no_live_node(&run).unwrap());
    assert!(!run_is_dead(&run, Duration::ZERO).unwrap());
    child.signal(libc::SIGKILL);
    child.wait();
    assert!(run_has_no_live_node(&run).unwrap());
    // Files younger than the grace: perhaps a process creating the run's first node.
    assert!(!run_is_dead(&run, Duration::from_secs(3600)).unwrap());
    assert!(run_is_dead(&run, Duration::ZERO).unwrap());
    assert_cleaned(&run);
}

#[test]
fn signals_interrupt_a_blocked_receive() {
    let _watchdog = Watchdog::new("signals_interrupt_a_blocked_receive");
    let run = unique_run("sigrecv");
    let _guard = RunGuard(run.clone());
    for signal in [libc::SIGINT, libc::SIGTERM] {
        let mut child = ChildProcess::spawn("interrupt-recv", &run, None);
        child.expect_line("waiting");
        thread::sleep(Duration::from_millis(100));
        child.signal(signal);
        assert_eq!(
            child.wait().code(),
            Some(EXIT_INTERRUPTED),
            "signal {signal}"
        );
    }
    // The interrupted children dropped their ports: nothing but the run's node counter is left.
    let left = leftover_files(&run).unwrap();
    assert!(
        left.iter()
            .all(|f| f.to_string_lossy().ends_with(".global_mgmt")),
        "{left:?}"
    );
    assert_cleaned(&run);
}

#[test]
fn a_second_signal_terminates_a_stuck_process() {
    let _watchdog = Watchdog::new("a_second_signal_terminates_a_stuck_process");
    let run = unique_run("sig2");
    let _guard = RunGuard(run.clone());
    let mut child = ChildProcess::spawn("stuck-after-interrupt", &run, None);
    child.expect_line("waiting");
    child.signal(libc::SIGINT);
    child.expect_line("interrupted");
    child.signal(libc::SIGTERM);
    let status = child.wait();
    assert_eq!(
        std::os::unix::process::ExitStatusExt::signal(&status),
        Some(libc::SIGTERM)
    );
    drop(child);
    assert_cleaned(&run);
}

#[test]
fn a_signal_interrupts_a_send_blocked_by_a_full_subscriber() {
    let _watchdog = Watchdog::new("a_signal_interrupts_a_send_blocked_by_a_full_subscriber");
    let run = unique_run("sigsend");
    let _guard = RunGuard(run.clone());
    {
        let t = Transport::open(&run, "stalled-subscriber").unwrap();
        let mut commands = t.subscriber::<Command>().unwrap();
        let mut child = ChildProcess::spawn("interrupt-send", &run, None);
        // The subscriber's queue holds SMALL_QOS.buffer samples; the next send must block.
        let last = SMALL_QOS.buffer - 1;
        child.expect_line(&format!("sent {last}"));
        // Attach to the new publisher without reading, so that its next send blocks on the full
        // queue (and not on waiting for our attachment).
        t.serve_connections().unwrap();
        thread::sleep(Duration::from_millis(300));
        child.signal(libc::SIGTERM);
        assert_eq!(child.wait().code(), Some(EXIT_INTERRUPTED));
        // Exactly the queued samples arrived, in order.
        for k in 0..SMALL_QOS.buffer as u64 {
            assert_eq!(*commands.recv(PATIENCE).unwrap().unwrap(), command(k));
        }
        assert!(
            commands
                .recv(Some(Duration::from_millis(50)))
                .unwrap()
                .is_none()
        );
    }
    assert_cleaned(&run);
}

#[test]
fn a_restarted_process_gets_the_state_it_missed_from_a_waiting_publisher() {
    let _watchdog =
        Watchdog::new("a_restarted_process_gets_the_state_it_missed_from_a_waiting_publisher");
    let run = unique_run("latecam");
    let _guard = RunGuard(run.clone());
    {
        let t = Transport::open(&run, "actuator").unwrap();
        let states = t.publisher::<ActuatorState>().unwrap();
        let mut commands = t.subscriber::<Command>().unwrap();
        states
            .send(&ActuatorState {
                stamp: Stamp::new(7),
                ..Default::default()
            })
            .unwrap();
        // The camera starts only now; the actuator just waits for command 7.
        let mut camera = ChildProcess::spawn("late-subscriber", &run, None);
        let cmd = commands
            .recv(PATIENCE)
            .unwrap()
            .expect("command from the late camera");
        assert_eq!(cmd.stamp.k, 7);
        states
            .send(&ActuatorState {
                stamp: Stamp::new(8),
                ..Default::default()
            })
            .unwrap();
        assert_eq!(camera.wait().code(), Some(0));
    }
    assert_cleaned(&run);
}

// ---------------------------------------------------------------------------------------------
// Split runs: one domain per host.

#[test]
fn a_domain_name_tells_a_run_from_its_hosts() {
    assert_eq!(host_domain("r1", "robot"), "r1_h.robot");
    assert_eq!(split_domain("r1").unwrap(), ("r1", None));
    assert_eq!(split_domain("r1_h.robot").unwrap(), ("r1", Some("robot")));
    for bad in ["r1_h.", "r1_h.a.b", "r1_x.robot", "r1_h.ro_bot", "_h.robot"] {
        assert!(split_domain(bad).is_err(), "{bad}");
    }
    // The run's prefix starts its hosts' prefixes, but owns none of their files.
    let host_file = format!("{}0123abcd.service", run_prefix("r1_h.robot"));
    assert!(host_file.starts_with(&run_prefix("r1")));
    assert!(!domain_owns("r1", &host_file));
    assert!(domain_owns("r1_h.robot", &host_file));
    assert!(!domain_owns("r1_h.work", &host_file));
    assert!(domain_owns(
        "r1",
        &format!("{}0123abcd.service", run_prefix("r1"))
    ));
    // Names of other runs that share a start are apart too.
    assert!(!domain_owns("r1", "imsl_r1.2_0123.service"));
    assert_eq!(
        crate::listing::domain_of_file(&host_file).as_deref(),
        Some("r1_h.robot")
    );
    assert_eq!(
        crate::listing::domain_of_file("imsl_r1_0123.service").as_deref(),
        Some("r1")
    );
    // A transport of a host names its topics by the run alone.
    let run = unique_run("names");
    let domain = host_domain(&run, "robot");
    let _guard = RunGuard(domain.clone());
    let t = Transport::open(&domain, "names").unwrap();
    assert_eq!(t.run(), run);
    assert_eq!(
        t.service_name(Topic::Command),
        format!("imsl/{run}/command")
    );
}

#[test]
fn the_sweep_takes_each_host_of_a_run_on_its_own() {
    let _watchdog = Watchdog::new("the_sweep_takes_each_host_of_a_run_on_its_own");
    let run = unique_run("hosts");
    let (live, dead) = (host_domain(&run, "work"), host_domain(&run, "robot"));
    let (_g1, _g2, _g3) = (
        RunGuard(live.clone()),
        RunGuard(dead.clone()),
        RunGuard(run.clone()),
    );
    // Host `work` lives in this process; host `robot` is a killed process.
    let t = Transport::open(&live, "live").unwrap();
    let publisher = t.publisher::<Command>().unwrap();
    let mut subscriber = t.subscriber::<Command>().unwrap();
    let mut child = ChildProcess::spawn("publish-then-wait", &dead, Some((0, 2)));
    child.expect_line("sent");
    child.signal(libc::SIGKILL);
    child.wait();
    let live_files = leftover_files(&live).unwrap();
    let dead_files = leftover_files(&dead).unwrap();
    assert!(!live_files.is_empty() && !dead_files.is_empty());
    assert!(live_files.iter().all(|f| !dead_files.contains(f)));
    // The plain run owns neither host's files; cleaning it touches neither.
    assert!(leftover_files(&run).unwrap().is_empty());
    let runs = find_runs();
    assert!(runs.contains(&live) && runs.contains(&dead) && !runs.contains(&run));
    cleanup_run(&run).unwrap();
    assert_eq!(leftover_files(&live).unwrap(), live_files);
    // Once its files rest, the sweep removes the dead host and leaves the live one alone.
    thread::sleep(SWEEP_GRACE + Duration::from_millis(200));
    let swept = sweep_dead_runs(&|d| !d.starts_with(&run));
    let names: Vec<&str> = swept.iter().map(|(d, _)| d.as_str()).collect();
    // Every `imsl` command of a test running beside this one sweeps too, and may have taken
    // the dead host first; none may take the live one.
    assert!(
        names.is_empty() || names == vec![dead.as_str()],
        "{swept:?}"
    );
    assert!(leftover_files(&dead).unwrap().is_empty());
    assert_eq!(leftover_files(&live).unwrap(), live_files);
    publisher.send(&command(7)).unwrap();
    assert_eq!(subscriber.recv(PATIENCE).unwrap().unwrap().stamp.k, 7);
    drop((publisher, subscriber, t));
    assert_cleaned(&live);
}

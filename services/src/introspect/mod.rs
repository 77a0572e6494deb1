//! Introspection of live runs (what `ros2 topic` and `iox2` give their users): `imsl topics`,
//! `imsl echo`, `imsl hz` and `imsl status`.
//!
//! `echo` and `hz` are read-only observers: a subscriber whose receiving thread does nothing but
//! take each sample, summarise it in a line and hand the line over a bounded channel, dropping
//! lines when the printing side (a terminal, a pipe) falls behind. The subscriber's queue is
//! therefore emptied as fast as the pipeline fills it, so lockstep (whose publishers wait for
//! every subscriber) is not slowed by a slow terminal.

pub mod latency;

use crate::run::status::{self, RunStatus};
use anyhow::{Context, Result, anyhow, bail};
use imsl_common::msg::{
    ActuatorState, Belief, Command, Fault, FeatureSet, FrameHeader, NO_ACTION, Stamp, Topic, flags,
};
use imsl_transport::{
    Message, NodeInfo, TopicInfo, Transport, TransportError, find_runs, live_nodes, run_topics,
};
use std::collections::VecDeque;
use std::io::Write;
use std::process::ExitCode;
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::time::{Duration, Instant};

/// Lines buffered between the receiving thread and the printer before lines are dropped.
const LINE_BUFFER: usize = 4096;
/// How often the receiving thread checks whether it should stop.
const RECV_POLL: Duration = Duration::from_millis(100);

/// The topic named `name`, or an error listing the topics.
pub fn parse_topic(name: &str) -> Result<Topic> {
    Topic::from_name(name).ok_or_else(|| {
        let names: Vec<&str> = Topic::ALL.iter().map(|t| t.name()).collect();
        anyhow!(
            "unknown topic '{name}': expected one of {}",
            names.join(", ")
        )
    })
}

// ---------------------------------------------------------------------------------------------
// One-line summaries.

fn stamp_text(stamp: &Stamp) -> String {
    let mut s = format!("k={}", stamp.k);
    if stamp.t_ns != 0 {
        let _ =
            std::fmt::Write::write_fmt(&mut s, format_args!(" t={:.6}s", stamp.t_ns as f64 * 1e-9));
    }
    s
}

fn flag_text(stamp: &Stamp) -> String {
    let mut s = String::new();
    for (bit, name) in [
        (flags::FAULT, " FAULT"),
        (flags::DONE, " DONE"),
        (flags::NEW_ASPECT, " NEW_ASPECT"),
    ] {
        if stamp.has(bit) {
            s.push_str(name);
        }
    }
    s
}

fn action_text(action: u32) -> String {
    if action == NO_ACTION {
        "-".into()
    } else {
        action.to_string()
    }
}

/// `k=3 actuator_state theta=0.5236 commanded=0.5236 action=2 fault=none`.
pub fn summarize_actuator_state(m: &ActuatorState) -> String {
    let fault = match Fault::from_code(m.fault) {
        Fault::None => "none",
        Fault::Timeout => "timeout",
        Fault::Limit => "limit",
        Fault::Disconnected => "disconnected",
        Fault::Device => "device",
    };
    format!(
        "{} actuator_state theta={:.4} commanded={:.4} action={} fault={fault}{}",
        stamp_text(&m.stamp),
        m.theta,
        m.commanded_theta,
        action_text(m.action),
        flag_text(&m.stamp)
    )
}

/// `k=3 frame 640x480 1536000 B theta=0.5236 action=2 depth_scale=0.001`.
pub fn summarize_frame(h: &FrameHeader, payload: usize) -> String {
    format!(
        "{} frame {}x{} {payload} B theta={:.4} action={} depth_scale={}{}",
        stamp_text(&h.stamp),
        h.width,
        h.height,
        h.theta,
        action_text(h.action),
        h.depth_scale,
        flag_text(&h.stamp)
    )
}

/// `k=3 features n=12 theta=0.5236 action=2 strongest=(320.1,240.7,s=4.00)`.
pub fn summarize_features(m: &FeatureSet) -> String {
    let n = (m.count as usize).min(m.features.len());
    let strongest = m.features[..n]
        .iter()
        .max_by(|a, b| a.response.total_cmp(&b.response))
        .map(|f| format!(" strongest=({:.1},{:.1},s={:.2})", f.x, f.y, f.sigma))
        .unwrap_or_default();
    format!(
        "{} features n={n} theta={:.4} action={}{strongest}{}",
        stamp_text(&m.stamp),
        m.theta,
        action_text(m.action),
        flag_text(&m.stamp)
    )
}

/// `k=3 belief aspects=4 argmax=2 p=0.9731 theta=0.5236 action=2`.
pub fn summarize_belief(m: &Belief) -> String {
    let n = (m.count as usize).min(m.probs.len());
    let best = m.probs[..n]
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.total_cmp(b.1))
        .map(|(i, p)| format!(" argmax={i} p={p:.4}"))
        .unwrap_or_default();
    format!(
        "{} belief aspects={n}{best} theta={:.4} action={}{}",
        stamp_text(&m.stamp),
        m.theta,
        action_text(m.action),
        flag_text(&m.stamp)
    )
}

/// `k=3 command action=5 theta=1.0472 aspects=4 m1=0.012345 m2=[0.0010,0.0040,0.0100]`.
pub fn summarize_command(m: &Command) -> String {
    format!(
        "{} command action={} theta={:.4} aspects={} m1={:.6} m2=[{:.4},{:.4},{:.4}]{}",
        stamp_text(&m.stamp),
        action_text(m.action),
        m.theta,
        m.aspects,
        m.m1,
        m2_or(m.m2_min),
        m2_or(m.m2_median),
        m2_or(m.m2_max),
        flag_text(&m.stamp)
    )
}

fn m2_or(x: f64) -> f64 {
    if x.is_finite() { x } else { f64::NAN }
}

// ---------------------------------------------------------------------------------------------
// Observing a topic.

/// One received message.
pub struct Observation {
    pub k: u64,
    pub done: bool,
    pub line: String,
    pub at: Instant,
}

/// Why observing ended.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ObserveEnd {
    /// The callback asked to stop.
    Stopped,
    /// SIGINT/SIGTERM.
    Interrupted,
    /// No message for the idle timeout.
    Idle,
}

fn small<T: Message>(
    transport: &Transport,
    idle: Option<Duration>,
    summarize: fn(&T) -> String,
    stamp: fn(&T) -> Stamp,
    on: &mut dyn FnMut(Observation) -> bool,
) -> Result<ObserveEnd, TransportError> {
    let mut sub = transport.subscriber::<T>()?;
    receive(idle, on, || {
        Ok(sub
            .recv(Some(RECV_POLL))?
            .map(|sample| observation(stamp(&sample), || summarize(&sample))))
    })
}

fn frames(
    transport: &Transport,
    idle: Option<Duration>,
    on: &mut dyn FnMut(Observation) -> bool,
) -> Result<ObserveEnd, TransportError> {
    let mut sub = transport.frame_subscriber()?;
    receive(idle, on, || {
        Ok(sub.recv(Some(RECV_POLL))?.map(|sample| {
            let h = *sample.header();
            observation(h.stamp, || summarize_frame(&h, sample.payload().len()))
        }))
    })
}

/// The observation of a message with `stamp` arriving now, summarized by `line`.
fn observation(stamp: Stamp, line: impl FnOnce() -> String) -> Observation {
    let at = Instant::now();
    Observation {
        k: stamp.k,
        done: stamp.has(flags::DONE),
        line: line(),
        at,
    }
}

/// The receive loop of every topic: `recv` waits up to [`RECV_POLL`] for the next message and
/// returns its observation (the sample is released before `on` sees it).
fn receive(
    idle: Option<Duration>,
    on: &mut dyn FnMut(Observation) -> bool,
    mut recv: impl FnMut() -> Result<Option<Observation>, TransportError>,
) -> Result<ObserveEnd, TransportError> {
    let mut last = Instant::now();
    loop {
        match recv() {
            Ok(Some(obs)) => {
                last = obs.at;
                if !on(obs) {
                    return Ok(ObserveEnd::Stopped);
                }
            }
            Ok(None) => {
                if idle.is_some_and(|t| last.elapsed() >= t) {
                    return Ok(ObserveEnd::Idle);
                }
                if !on_tick(on) {
                    return Ok(ObserveEnd::Stopped);
                }
            }
            Err(e) if e.is_interrupted() => return Ok(ObserveEnd::Interrupted),
            Err(e) => return Err(e),
        }
    }
}

/// Lets the callback see time pass without a message (an empty line); whether to go on.
fn on_tick(on: &mut dyn FnMut(Observation) -> bool) -> bool {
    on(Observation {
        k: u64::MAX,
        done: false,
        line: String::new(),
        at: Instant::now(),
    })
}

/// Observes `topic` of run `run` as node `node` on the calling thread until `on` returns false,
/// a signal arrives, or nothing arrives for `idle`. `on` also gets ticks (observations with an
/// empty line) while nothing arrives.
pub fn observe(
    run: &str,
    topic: Topic,
    node: &str,
    idle: Option<Duration>,
    on: &mut dyn FnMut(Observation) -> bool,
) -> Result<ObserveEnd> {
    let transport = Transport::open(&observe_domain(run, topic), node)?;
    let end = match topic {
        Topic::ActuatorState => {
            small::<ActuatorState>(&transport, idle, summarize_actuator_state, |m| m.stamp, on)
        }
        Topic::Frame => frames(&transport, idle, on),
        Topic::Features => {
            small::<FeatureSet>(&transport, idle, summarize_features, |m| m.stamp, on)
        }
        Topic::Belief => small::<Belief>(&transport, idle, summarize_belief, |m| m.stamp, on),
        Topic::Command => small::<Command>(&transport, idle, summarize_command, |m| m.stamp, on),
    }?;
    Ok(end)
}

/// Runs [`observe`] on a thread of its own that hands observations to the caller over a
/// bounded channel (dropping them, and counting the drops, when the caller falls behind).
fn observe_in_background(
    run: &str,
    topic: Topic,
    node: &'static str,
    idle: Option<Duration>,
) -> (
    Receiver<Observation>,
    std::thread::JoinHandle<Result<ObserveEnd>>,
) {
    let (tx, rx): (SyncSender<Observation>, Receiver<Observation>) = sync_channel(LINE_BUFFER);
    let run = run.to_string();
    let handle = std::thread::spawn(move || {
        observe(&run, topic, node, idle, &mut |obs| {
            match tx.try_send(obs) {
                Ok(()) | Err(TrySendError::Full(_)) => true,
                // The printer is gone.
                Err(TrySendError::Disconnected(_)) => false,
            }
        })
    });
    (rx, handle)
}

fn seconds(arg: Option<f64>, name: &str) -> Result<Option<Duration>> {
    match arg {
        None => Ok(None),
        Some(s) if s.is_finite() && s > 0.0 => Ok(Some(Duration::from_secs_f64(s))),
        Some(s) => bail!("--{name} {s}: expected a number of seconds > 0"),
    }
}

fn finish(handle: std::thread::JoinHandle<Result<ObserveEnd>>, what: &str) -> Result<ExitCode> {
    match handle.join() {
        Ok(Ok(ObserveEnd::Idle)) => {
            eprintln!("imsl: no message on {what} within the timeout");
            Ok(ExitCode::from(1))
        }
        Ok(Ok(_)) => Ok(ExitCode::SUCCESS),
        Ok(Err(e)) => Err(e),
        Err(_) => Err(anyhow!("the receiving thread panicked")),
    }
}

/// `imsl echo TOPIC --run NAME`.
pub fn echo(run: &str, topic: &str, count: Option<u64>, timeout: Option<f64>) -> Result<ExitCode> {
    let topic = parse_topic(topic)?;
    let idle = seconds(timeout, "timeout")?;
    let (rx, handle) = observe_in_background(run, topic, "echo", idle);
    let mut out = std::io::stdout().lock();
    let mut printed = 0u64;
    for obs in rx.iter() {
        if obs.line.is_empty() {
            continue;
        }
        if writeln!(out, "{}", obs.line)
            .and_then(|()| out.flush())
            .is_err()
        {
            // A closed pipe (`| head`): stop quietly.
            break;
        }
        printed += 1;
        if count.is_some_and(|n| printed >= n) || obs.done {
            break;
        }
    }
    drop(rx);
    finish(handle, &topic.service_name(run))
}

/// The rate statistics of a window of arrival times.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Rate {
    pub hz: f64,
    pub min: Duration,
    pub max: Duration,
    pub std_dev: Duration,
    /// Messages in the window.
    pub window: usize,
}

/// The rate of the arrivals in `times` (ascending), if there are at least two.
pub fn rate(times: &VecDeque<Instant>) -> Option<Rate> {
    if times.len() < 2 {
        return None;
    }
    let gaps: Vec<f64> = times
        .iter()
        .zip(times.iter().skip(1))
        .map(|(a, b)| b.saturating_duration_since(*a).as_secs_f64())
        .collect();
    let n = gaps.len() as f64;
    let mean = gaps.iter().sum::<f64>() / n;
    let var = gaps.iter().map(|g| (g - mean).powi(2)).sum::<f64>() / n;
    let min = gaps.iter().copied().fold(f64::INFINITY, f64::min);
    let max = gaps.iter().copied().fold(0.0, f64::max);
    Some(Rate {
        hz: if mean > 0.0 {
            1.0 / mean
        } else {
            f64::INFINITY
        },
        min: Duration::from_secs_f64(min),
        max: Duration::from_secs_f64(max),
        std_dev: Duration::from_secs_f64(var.sqrt()),
        window: times.len(),
    })
}

/// `imsl hz TOPIC --run NAME`: a report a second.
pub fn hz(
    run: &str,
    topic: &str,
    window: usize,
    count: Option<u64>,
    timeout: Option<f64>,
) -> Result<ExitCode> {
    let topic = parse_topic(topic)?;
    if window < 2 {
        bail!("--window {}: expected at least 2 messages", window);
    }
    let idle = seconds(timeout, "timeout")?;
    let (rx, handle) = observe_in_background(run, topic, "hz", idle);
    let mut times: VecDeque<Instant> = VecDeque::with_capacity(window);
    let mut first_k = None;
    let mut next_report = Instant::now() + Duration::from_secs(1);
    let mut reports = 0u64;
    let mut out = std::io::stdout().lock();
    for obs in rx.iter() {
        if !obs.line.is_empty() {
            // The first message may be the topic's history sample, delivered at once on
            // connecting: time only what arrives after it.
            match first_k {
                None => first_k = Some(obs.k),
                Some(_) => {
                    if times.len() == window {
                        times.pop_front();
                    }
                    times.push_back(obs.at);
                }
            }
        }
        if Instant::now() < next_report {
            continue;
        }
        next_report += Duration::from_secs(1);
        let line = match rate(&times) {
            Some(r) => format!(
                "{}: average rate {:.2} Hz  min {:.3} ms  max {:.3} ms  std dev {:.3} ms  window {}",
                topic.name(),
                r.hz,
                r.min.as_secs_f64() * 1e3,
                r.max.as_secs_f64() * 1e3,
                r.std_dev.as_secs_f64() * 1e3,
                r.window
            ),
            None => format!("{}: no new messages", topic.name()),
        };
        if writeln!(out, "{line}").and_then(|()| out.flush()).is_err() {
            break;
        }
        reports += 1;
        if count.is_some_and(|n| reports >= n) || obs.done {
            break;
        }
    }
    drop(rx);
    finish(handle, &topic.service_name(run))
}

// ---------------------------------------------------------------------------------------------
// Topics.

/// The `imsl topics` table of one run.
pub fn topics_table(run: &str, nodes: &[NodeInfo], topics: &[TopicInfo]) -> String {
    let mut s = String::new();
    let list: Vec<String> = nodes
        .iter()
        .filter(|n| n.name != "topics")
        .map(|n| format!("{} ({})", n.name, n.pid))
        .collect();
    s.push_str(&format!("run {run}: nodes {}\n", list.join(", ")));
    s.push_str(&format!(
        "  {:<30} {:>10} {:>11}  {}\n",
        "topic", "publishers", "subscribers", "nodes"
    ));
    for t in topics {
        s.push_str(&format!(
            "  {:<30} {:>10} {:>11}  {}\n",
            t.service,
            t.publishers,
            t.subscribers,
            t.nodes.join(", ")
        ));
    }
    s
}

/// The environment variable that picks one host of a split run for the introspection commands.
pub const HOST_VAR: &str = "IMSL_HOST";

/// The iceoryx2 domains of run `run` on this machine: its own if it runs on one host, else
/// those of its hosts (`IMSL_HOST=NAME` picks one), found by their files and the registry.
pub fn run_domains(run: &str) -> Vec<String> {
    if let Ok(host) = std::env::var(HOST_VAR)
        && !host.is_empty()
    {
        return vec![imsl_transport::host_domain(run, &host)];
    }
    let mut domains: std::collections::BTreeSet<String> = find_runs()
        .into_iter()
        .filter(|d| imsl_transport::split_domain(d).is_ok_and(|(r, _)| r == run))
        .collect();
    for r in status::registered_runs() {
        if imsl_transport::split_domain(&r.run).is_ok_and(|(name, _)| name == run) {
            domains.insert(r.run.clone());
        }
    }
    if domains.is_empty() {
        domains.insert(run.to_string());
    }
    domains.into_iter().collect()
}

/// The domain of run `run` to observe `topic` in: the only one, or the first of its hosts'
/// where the topic has a publisher.
fn observe_domain(run: &str, topic: Topic) -> String {
    let domains = run_domains(run);
    if domains.len() > 1 {
        for d in &domains {
            if run_topics(d).is_ok_and(|ts| ts.iter().any(|t| t.topic == topic && t.publishers > 0))
            {
                return d.clone();
            }
        }
    }
    domains
        .into_iter()
        .next()
        .unwrap_or_else(|| run.to_string())
}

/// `imsl topics [--run NAME]`.
pub fn topics(run: Option<&str>) -> Result<ExitCode> {
    imsl_transport::quiet_iceoryx2_logs();
    let chosen = run;
    let runs: Vec<String> = match chosen {
        Some(run) => run_domains(run),
        None => find_runs().into_iter().collect(),
    };
    if runs.is_empty() {
        println!("no imsl runs on this machine");
        return Ok(ExitCode::SUCCESS);
    }
    for run in runs {
        let nodes = live_nodes(&run)?;
        let topics = run_topics(&run)?;
        if topics.is_empty() && chosen.is_some() {
            bail!("run {run} has no topics (is it running?)");
        }
        print!("{}", topics_table(&run, &nodes, &topics));
    }
    Ok(ExitCode::SUCCESS)
}

// ---------------------------------------------------------------------------------------------
// Status.

/// The `imsl status` text of a supervised run, `age` after its last update.
pub fn status_text(s: &RunStatus, age: Duration, supervisor_alive: bool) -> String {
    let mut t = String::new();
    let state =
        if !supervisor_alive && !matches!(s.state.as_str(), "done" | "interrupted" | "failed") {
            "supervisor gone".to_string()
        } else {
            s.state.clone()
        };
    t.push_str(&format!(
        "run {}: {state}, cycle {}, {} aspects, M1 {:.6}, {} restarts (supervisor {}, updated {:.1} s ago)\n",
        s.run,
        s.cycle,
        s.aspects,
        s.m1,
        s.restarts,
        s.supervisor_pid,
        age.as_secs_f64()
    ));
    if let Some(host) = &s.host {
        t.push_str(&format!("  host {host}"));
        for l in &s.links {
            t.push_str(&format!(", link to {} {}", l.peer, l.state));
        }
        t.push('\n');
    }
    // The supervisor's reason quotes a service's fatal error; it is shown once.
    if let Some(reason) = &s.reason
        && !s
            .fatal
            .as_ref()
            .is_some_and(|f| reason.contains(&f.message))
    {
        t.push_str(&format!("  reason: {reason}\n"));
    }
    if let Some(fatal) = &s.fatal {
        t.push_str(&format!(
            "  stopped by the {} service: {}\n",
            fatal.service, fatal.message
        ));
    }
    for swap in &s.swaps {
        t.push_str(&format!("  swapped {}\n", swap.line()));
    }
    t.push_str(&format!(
        "  {:<20} {:>8} {:<11} {:>8}  {:<11} {:<9} {:<10} {}\n",
        "service", "pid", "state", "restarts", "policy", "cpus", "sched", "last exit"
    ));
    for svc in &s.services {
        let cpus = svc
            .affinity
            .as_ref()
            .map(|c| {
                c.iter()
                    .map(|x| x.to_string())
                    .collect::<Vec<_>>()
                    .join(",")
            })
            .unwrap_or_else(|| "-".into());
        t.push_str(&format!(
            "  {:<20} {:>8} {:<11} {:>8}  {:<11} {:<9} {:<10} {}\n",
            svc.service,
            svc.pid.map_or("-".into(), |p| p.to_string()),
            svc.state,
            svc.restarts,
            svc.restart_policy,
            cpus,
            svc.scheduling.as_deref().unwrap_or("-"),
            svc.last_exit.as_deref().unwrap_or("-")
        ));
    }
    // The drivers, below the table so its columns stay as they were.
    for svc in &s.services {
        if let Some(driver) = &svc.driver {
            t.push_str(&format!("  {} driver: {driver}\n", svc.service));
        }
    }
    t.push_str(&format!(
        "  {:<20} {:>11} {:>12} {:>7}  {}\n",
        "topic", "deadline ms", "last msg ms", "misses", "health"
    ));
    for topic in &s.topics {
        t.push_str(&format!(
            "  {:<20} {:>11} {:>12} {:>7}  {}\n",
            topic.topic,
            topic.deadline_ms,
            topic.last_ms_ago.map_or("-".into(), |ms| ms.to_string()),
            topic.misses,
            if topic.stalled { "STALLED" } else { "ok" }
        ));
    }
    t
}

/// `imsl status --run NAME`.
pub fn status(run: &str, dir: Option<&std::path::Path>, json: bool) -> Result<ExitCode> {
    imsl_transport::validate_run_name(run)?;
    // A run split over hosts: each host's supervisor has its own status.
    if dir.is_none() && status::registered_dir(run).is_none() {
        let hosts: Vec<String> = run_domains(run)
            .into_iter()
            .filter(|d| d != run && status::registered_dir(d).is_some())
            .collect();
        if !hosts.is_empty() {
            for domain in hosts {
                let dir = status::registered_dir(&domain).unwrap_or_default();
                status(run, Some(&dir), json)?;
            }
            return Ok(ExitCode::SUCCESS);
        }
    }
    let dir = dir
        .map(std::path::Path::to_path_buf)
        .or_else(|| status::registered_dir(run));
    let Some(dir) = dir else {
        // No supervisor: a process set started by hand or by systemd.
        let nodes = live_nodes(run)?;
        if nodes.is_empty() {
            bail!(
                "run {}: no supervisor registered and no live process (give --dir RUN_DIR for a finished run)",
                run
            );
        }
        let list: Vec<String> = nodes
            .iter()
            .map(|n| format!("{} ({})", n.name, n.pid))
            .collect();
        println!(
            "run {}: no supervisor; live processes: {}",
            run,
            list.join(", ")
        );
        return Ok(ExitCode::SUCCESS);
    };
    let s = status::read_status(&dir).with_context(|| format!("run {}: no status yet", run))?;
    if s.run != run {
        bail!(
            "{} holds the status of run {}, not {}",
            dir.display(),
            s.run,
            run
        );
    }
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&s).context("encoding the status")?
        );
    } else {
        let age = Duration::from_millis(status::unix_ms().saturating_sub(s.updated_unix_ms));
        print!(
            "{}",
            status_text(&s, age, status::pid_alive(s.supervisor_pid))
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// `imsl status` without `--run`: every live run on this machine, supervised runs with their
/// status and process sets without a supervisor with their live processes.
pub fn status_all(json: bool) -> Result<ExitCode> {
    imsl_transport::quiet_iceoryx2_logs();
    let mut statuses = Vec::new();
    let mut text = String::new();
    let registered = status::registered_runs();
    for r in registered.iter().filter(|r| r.alive()) {
        let Ok(s) = status::read_status(&r.dir) else {
            text.push_str(&format!(
                "run {}: starting (folder {})\n",
                r.run,
                r.dir.display()
            ));
            continue;
        };
        let age = Duration::from_millis(status::unix_ms().saturating_sub(s.updated_unix_ms));
        text.push_str(&status_text(&s, age, true));
        statuses.push(s);
    }
    let mut unsupervised = Vec::new();
    for run in find_runs() {
        if registered.iter().any(|r| r.run == run && r.alive()) {
            continue;
        }
        let nodes = live_nodes(&run)?;
        if nodes.is_empty() {
            continue;
        }
        let list: Vec<String> = nodes
            .iter()
            .map(|n| format!("{} ({})", n.name, n.pid))
            .collect();
        text.push_str(&format!(
            "run {run}: no supervisor; live processes: {}\n",
            list.join(", ")
        ));
        unsupervised.push(serde_json::json!({ "run": run, "processes": list }));
    }
    if json {
        let all = serde_json::json!({ "supervised": statuses, "unsupervised": unsupervised });
        println!(
            "{}",
            serde_json::to_string_pretty(&all).context("encoding the status")?
        );
    } else if text.is_empty() {
        println!("no live imsl runs on this machine");
    } else {
        print!("{text}");
    }
    Ok(ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_are_summarised_by_k_size_and_resolution() {
        let mut h = FrameHeader {
            width: 640,
            height: 480,
            theta: 0.5,
            action: 3,
            depth_scale: 0.001,
            ..Default::default()
        };
        h.stamp.k = 12;
        let line = summarize_frame(&h, 640 * 480 * 5);
        assert_eq!(
            line,
            "k=12 frame 640x480 1536000 B theta=0.5000 action=3 depth_scale=0.001"
        );
    }

    #[test]
    fn messages_are_one_line_with_their_flags() {
        let mut c = Command {
            action: 5,
            aspects: 4,
            m1: 0.25,
            ..Default::default()
        };
        c.stamp.k = 7;
        c.stamp.flags = flags::DONE;
        let line = summarize_command(&c);
        assert!(line.starts_with("k=7 command action=5"), "{line}");
        assert!(line.ends_with(" DONE"), "{line}");
        let mut b = Belief {
            count: 3,
            ..Default::default()
        };
        b.probs[..3].copy_from_slice(&[0.1, 0.7, 0.2]);
        let line = summarize_belief(&b);
        assert!(line.contains("aspects=3 argmax=1 p=0.7000"), "{line}");
        let state = ActuatorState {
            action: NO_ACTION,
            ..Default::default()
        };
        assert!(summarize_actuator_state(&state).contains("action=- fault=none"));
        for line in [summarize_features(&FeatureSet::default()), line] {
            assert!(!line.contains('\n'));
        }
    }

    #[test]
    fn rate_of_regular_arrivals() {
        let t0 = Instant::now();
        let times: VecDeque<Instant> = (0..11)
            .map(|i| t0 + Duration::from_millis(10 * i))
            .collect();
        let r = rate(&times).unwrap();
        assert!((r.hz - 100.0).abs() < 1e-6, "{r:?}");
        assert_eq!(r.min, Duration::from_millis(10));
        assert_eq!(r.window, 11);
        assert!(r.std_dev < Duration::from_micros(1));
        assert!(rate(&VecDeque::from(vec![t0])).is_none());
    }

    #[test]
    fn unknown_topics_list_the_known_ones() {
        let e = parse_topic("frames").unwrap_err().to_string();
        assert!(
            e.contains("actuator_state, frame, features, belief, command"),
            "{e}"
        );
    }
}

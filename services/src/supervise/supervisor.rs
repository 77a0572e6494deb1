//! `imsl run --mode processes` and `imsl launch`: starts the five services of a [`Launch`] as
//! child processes (with their CPU affinity and scheduling), restarts one that fails according
//! to its restart policy (with backoff), watches every topic's deadline and handles a service
//! that stops producing like a failure, monitors the run's beliefs and commands, writes
//! `status.json` for `imsl status`, and collects the result.
//!
//! The supervisor is not in the data path: the services run in lockstep among themselves; the
//! supervisor only subscribes to the belief and command topics (like `ros2 topic echo`), listens
//! to the topics' notifications for their deadlines, and checks its children between messages.

use crate::node::checkpoint::{aspects_checkpoint, learner_checkpoint};
use crate::report::finish::RunResult;
use crate::report::monitor::{Monitor, Progress};
use crate::run::config::RUN_FILE;
use crate::run::config::Run;
use crate::run::factory::monitor;
use crate::run::launch::plan::{Launch, Restart, ServicePlan};
use crate::run::service::Service;
use crate::run::status::EXIT_CONFIG;
use crate::run::status::{self, FatalStatus, RunStatus, ServiceStatus, TopicStatus};
use crate::run::swap::{SwapRecord, take_stop};
use crate::supervise::control::{Control, Pending};
use crate::supervise::health::{HealthEvent, HealthWatch, producer};
use anyhow::{Context, Result, bail};
use imsl_common::msg::{Belief, Command, Topic};
use imsl_transport::{Subscriber, Transport, TransportError, cleanup_run};
use std::collections::BTreeMap;
use std::os::unix::process::CommandExt as _;
use std::path::{Path, PathBuf};
use std::process::{Child, Command as Process, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// How often the supervisor looks at its children while no message arrives.
const CHECK_INTERVAL: Duration = Duration::from_millis(100);
/// How often `status.json` is rewritten.
const STATUS_INTERVAL: Duration = Duration::from_millis(250);
/// How long children get to exit after SIGTERM before they are killed.
const TERM_GRACE: Duration = Duration::from_secs(5);
/// A service that ran this long before failing starts its backoff from the initial delay again.
const BACKOFF_RESET: Duration = Duration::from_secs(10);
/// How long the services may take to pass the end of the run on once the learner has sent its
/// last command (they need milliseconds). A service still waiting then waits for an end marker that was
/// lost with the process that sent it (a sample sent just before its publisher exited); the
/// outputs are written, so it is stopped.
const WIND_DOWN: Duration = Duration::from_secs(10);

/// The outcome of a supervised run.
pub struct Supervised {
    pub result: RunResult,
    pub restarts: u64,
    /// Whether SIGINT/SIGTERM stopped the run before the learner finished.
    pub interrupted: bool,
    /// Why the supervisor stopped the run early (a failed service whose policy is `never`).
    pub stopped: Option<String>,
    /// The error that ended the run, if one did (the outputs of its finished cycles are in
    /// `result` all the same).
    pub error: Option<anyhow::Error>,
    /// The service that ended the run with a configuration error ([`EXIT_CONFIG`]), if one
    /// did.
    pub fatal: Option<FatalStatus>,
    /// The drivers swapped by `imsl swap`, in order.
    pub swaps: Vec<SwapRecord>,
}

struct Slot {
    /// The service, or `None` for the host's zenoh bridge.
    service: Option<Service>,
    plan: ServicePlan,
    child: Option<Child>,
    started: Instant,
    finished: bool,
    failed: bool,
    stalled: bool,
    restarts: u32,
    /// Failures since the service last ran for [`BACKOFF_RESET`].
    consecutive: u32,
    /// When a scheduled restart is due.
    restart_at: Option<Instant>,
    last_exit: Option<String>,
    /// The driver of a camera or actuator now, and the one `imsl swap` put in place (given
    /// to every later start of the service).
    driver: Option<String>,
    swapped_to: Option<String>,
    /// A swap under way: its request and when the old process was asked to stop.
    swap: Option<(Pending, Instant)>,
}

impl Slot {
    fn name(&self) -> &'static str {
        self.service.map_or("bridge", Service::name)
    }

    fn state(&self) -> &'static str {
        if self.swap.is_some() {
            "swapping"
        } else if self.finished {
            "finished"
        } else if self.failed {
            "failed"
        } else if self.restart_at.is_some() {
            "restarting"
        } else if self.stalled {
            "stalled"
        } else if self.child.is_some() {
            "running"
        } else {
            "starting"
        }
    }
}

/// The children of a run; kills whatever is still running when dropped.
struct Children {
    exe: PathBuf,
    dir: PathBuf,
    /// The host of a split run, with the launch file and run its bridge reads.
    host: Option<(String, String, String)>,
    slots: Vec<Slot>,
    /// The error of the service that stopped the run, once one did.
    fatal: Option<FatalStatus>,
}

impl Children {
    fn spawn(
        &self,
        service: Option<Service>,
        plan: &ServicePlan,
        driver: Option<&str>,
    ) -> Result<Child> {
        let mut cmd = Process::new(&self.exe);
        match (service, &self.host) {
            (Some(service), host) => {
                cmd.arg("node")
                    .arg(service.name())
                    .arg("--dir")
                    .arg(&self.dir);
                if let Some((host, _, _)) = host {
                    cmd.arg("--host").arg(host);
                }
                if let Some(driver) = driver {
                    cmd.arg("--driver").arg(driver);
                }
            }
            (None, Some((host, file, run))) => {
                cmd.arg("bridge")
                    .arg(file)
                    .arg("--host")
                    .arg(host)
                    .arg("--run")
                    .arg(run)
                    .arg("--dir")
                    .arg(&self.dir);
            }
            (None, None) => bail!("a bridge needs a host"),
        }
        let what = service.map_or("bridge", Service::name);
        if let Some(cpus) = &plan.affinity {
            cmd.arg("--cpus").arg(cpus.arg());
        }
        if let Some(s) = &plan.scheduling {
            cmd.arg("--sched").arg(s.arg());
        }
        // A service ends (SIGTERM: it saves its state) when its supervisor dies, even by
        // SIGKILL, rather than running on unsupervised. systemd-started services are not
        // children of a supervisor and are unaffected.
        // SAFETY: the closure runs between fork and exec and only calls prctl, which is
        // async-signal-safe.
        unsafe {
            cmd.pre_exec(|| {
                if libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM) == -1 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        cmd.stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("starting the {what} service"))
    }

    fn start_all(&mut self) -> Result<()> {
        for i in 0..self.slots.len() {
            let child = self.spawn(self.slots[i].service, &self.slots[i].plan, None)?;
            self.slots[i].child = Some(child);
            self.slots[i].started = Instant::now();
        }
        Ok(())
    }

    fn slot_mut(&mut self, service: Service) -> Option<&mut Slot> {
        self.slots.iter_mut().find(|s| s.service == Some(service))
    }

    /// Reaps exited children, schedules restarts of those that failed (by their policy) and
    /// starts those whose backoff has passed. Returns the restarts made, or why the run must
    /// stop (a failed service whose policy is `never`).
    fn check(&mut self, log: &mut dyn FnMut(&str)) -> Result<(u64, Option<String>)> {
        let mut restarted = 0;
        let mut stop = None;
        let now = Instant::now();
        for i in 0..self.slots.len() {
            // A service whose driver is being swapped is the swap's (`advance_swaps`).
            if self.slots[i].swap.is_some() {
                continue;
            }
            if let Some(due) = self.slots[i].restart_at
                && now >= due
            {
                let slot = &self.slots[i];
                let child = self.spawn(slot.service, &slot.plan, slot.swapped_to.as_deref())?;
                let slot = &mut self.slots[i];
                slot.child = Some(child);
                slot.started = now;
                slot.restart_at = None;
                slot.stalled = false;
                restarted += 1;
                continue;
            }
            let status = match self.slots[i].child.as_mut() {
                Some(child) => child.try_wait().context("checking a service")?,
                None => continue,
            };
            let Some(status) = status else { continue };
            let slot = &mut self.slots[i];
            slot.child = None;
            let name = slot.name();
            if status.success() {
                slot.finished = true;
                slot.stalled = false;
                continue;
            }
            let how = describe(status);
            slot.last_exit = Some(how.clone());
            if slot.service.is_none() {
                // A dead bridge carries nothing: its links are down until it is back.
                imsl_bridge::LinkState::mark_down(&self.dir);
                if status.code() == Some(i32::from(EXIT_CONFIG)) {
                    let message = "cannot open its zenoh link (its error is above)".to_string();
                    self.fatal = Some(FatalStatus {
                        service: name.to_string(),
                        message: message.clone(),
                    });
                    bail!("the bridge {message}");
                }
            }
            if status.code() == Some(i32::from(EXIT_CONFIG))
                && let Some(service) = slot.service
            {
                // The service left its one-line error in the run folder (a replay divergence,
                // the end of a recording, a placement that is not permitted).
                let fatal = crate::run::status::fatal_file(&self.dir, service);
                if let Ok(message) = std::fs::read_to_string(&fatal)
                    && !message.trim().is_empty()
                {
                    let message = message.trim().to_string();
                    self.fatal = Some(FatalStatus {
                        service: name.to_string(),
                        message: message.clone(),
                    });
                    bail!("the {name} service stopped the run: {message}");
                }
                bail!(
                    "the {name} service cannot run with its configuration ({how}; its error is above)"
                );
            }
            match slot.plan.restart {
                Restart::Never => {
                    slot.failed = true;
                    let why = format!("the {name} service {how} and its restart policy is never");
                    log(&format!("{why}; stopping the run"));
                    stop = Some(why);
                }
                Restart::OnFailure(backoff) => {
                    if slot.restarts >= backoff.max_restarts {
                        bail!(
                            "the {name} service failed {} times (last: {how})",
                            backoff.max_restarts + 1
                        );
                    }
                    slot.restarts += 1;
                    slot.consecutive = if now.duration_since(slot.started) >= BACKOFF_RESET {
                        1
                    } else {
                        slot.consecutive + 1
                    };
                    let delay = backoff.delay(slot.consecutive);
                    log(&format!(
                        "{name} service {how}; restarting it in {} ms (restart {} of {})",
                        delay.as_millis(),
                        slot.restarts,
                        backoff.max_restarts
                    ));
                    slot.restart_at = Some(now + delay);
                }
            }
        }
        Ok((restarted, stop))
    }

    /// A service stopped producing: with the on-failure policy it is killed (and then restarted
    /// like any failed service); with `never` it is left alone and reported.
    fn stalled(&mut self, service: Service, log: &mut dyn FnMut(&str), why: &str) {
        let Some(slot) = self.slot_mut(service) else {
            return;
        };
        slot.stalled = true;
        let name = service.name();
        match (&slot.plan.restart, &mut slot.child) {
            (Restart::OnFailure(_), Some(child)) => {
                log(&format!(
                    "health: the {name} service stopped producing ({why}); killing it (restart policy on-failure)"
                ));
                let _ = child.kill();
            }
            _ => log(&format!(
                "health: the {name} service stopped producing ({why}); left running (restart policy never)"
            )),
        }
    }

    /// The output of `service` flows again; whether it had been reported stalled.
    fn recovered(&mut self, service: Service) -> bool {
        self.slot_mut(service)
            .is_some_and(|slot| std::mem::replace(&mut slot.stalled, false))
    }

    fn all_finished(&self) -> bool {
        self.slots.iter().all(|s| s.finished)
    }

    /// Sends SIGTERM to every running child, waits for them, and kills stragglers.
    fn stop(&mut self) {
        for slot in &mut self.slots {
            slot.restart_at = None;
            if let Some(child) = &slot.child {
                // SAFETY: sends a signal to a child process we spawned and have not reaped.
                unsafe {
                    libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
                }
            }
        }
        let deadline = Instant::now() + TERM_GRACE;
        for slot in &mut self.slots {
            if let Some(child) = &mut slot.child {
                while Instant::now() < deadline {
                    match child.try_wait() {
                        Ok(Some(_)) | Err(_) => break,
                        Ok(None) => std::thread::sleep(Duration::from_millis(10)),
                    }
                }
                if matches!(child.try_wait(), Ok(None)) {
                    let _ = child.kill();
                }
                let _ = child.wait();
                slot.child = None;
            }
        }
    }

    fn status(&self) -> Vec<ServiceStatus> {
        self.slots
            .iter()
            .map(|s| ServiceStatus {
                service: s.name().to_string(),
                pid: s.child.as_ref().map(Child::id),
                state: s.state().to_string(),
                restarts: s.restarts,
                last_exit: s.last_exit.clone(),
                restart_policy: match s.plan.restart {
                    Restart::Never => "never".into(),
                    Restart::OnFailure(_) => "on-failure".into(),
                },
                affinity: s.plan.affinity.as_ref().map(|c| c.cores().to_vec()),
                scheduling: s.plan.scheduling.as_ref().map(|s| s.arg()),
                driver: s.driver.clone(),
            })
            .collect()
    }
}

// Driver swaps (`imsl swap`): the old process is stopped at the end of its cycle (SIGTERM:
// a driver acts only on its input, and a stopping service finishes the cycle it is in), then
// the new driver starts in its place as a restart would, resuming the service's checkpoint.
impl Children {
    /// Begins the swap `request` asks for, or refuses it (`done`: the learner has finished).
    fn begin_swap(&mut self, request: Pending, done: bool, log: &mut dyn FnMut(&str)) {
        let dir = self.dir.clone();
        let Some(slot) = self.slot_mut(request.service) else {
            return request.refuse("the run has no such service".into());
        };
        let name = request.service.name();
        if slot.swap.is_some() {
            return request.refuse(format!("a swap of the {name} is under way"));
        }
        if done || slot.finished {
            return request.refuse("the run is ending: the learner has finished".into());
        }
        if slot.failed {
            return request.refuse(format!("the {name} service has failed"));
        }
        // A stop record of an earlier process would say the wrong cycle.
        let _ = take_stop(&dir, request.service);
        if let Some(child) = &slot.child {
            // SAFETY: sends a signal to a child process we spawned and have not reaped.
            unsafe {
                libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
            }
        }
        slot.restart_at = None;
        log(&format!(
            "swapping the {name} driver: {} -> {} (its process stops at the end of its cycle)",
            slot.driver.as_deref().unwrap_or("?"),
            request.driver
        ));
        slot.swap = Some((request, Instant::now()));
    }

    /// Starts the new driver of every swap whose old process has ended; returns the swaps
    /// made with their requests, to be answered. `next_k` (the cycles the supervisor has
    /// seen) stands in for the cycle when the old process left no stop record (it was
    /// killed).
    fn advance_swaps(
        &mut self,
        next_k: u64,
        log: &mut dyn FnMut(&str),
    ) -> Result<Vec<(SwapRecord, Pending)>> {
        let mut made = Vec::new();
        for i in 0..self.slots.len() {
            let slot = &mut self.slots[i];
            let Some((_, asked)) = &slot.swap else {
                continue;
            };
            let asked = *asked;
            if let Some(child) = &mut slot.child {
                match child.try_wait().context("checking a service")? {
                    None => {
                        if asked.elapsed() > TERM_GRACE {
                            let _ = child.kill();
                        }
                        continue;
                    }
                    Some(status) if !status.success() => {
                        slot.last_exit = Some(describe(status));
                    }
                    Some(_) => {}
                }
                slot.child = None;
            }
            let service = slot.plan.service;
            let Some((request, _)) = slot.swap.take() else {
                continue;
            };
            let stop = take_stop(&self.dir, service);
            if stop.is_some_and(|s| s.done) {
                // The end of the run passed through the old driver: nothing is left to serve.
                slot.finished = true;
                request.refuse("the run ended before the swap".into());
                continue;
            }
            let to = request.driver.to_string();
            let record = SwapRecord {
                service: service.name().to_string(),
                from: slot.driver.clone().unwrap_or_default(),
                to: to.clone(),
                cycle: stop.and_then(|s| s.last_k).map_or(next_k, |k| k + 1),
                unix_ms: status::unix_ms(),
            };
            let slot = &self.slots[i];
            let child = match self.spawn(slot.service, &slot.plan, Some(&to)) {
                Ok(child) => child,
                Err(e) => {
                    request.refuse(format!("starting the new driver: {e:#}"));
                    return Err(e);
                }
            };
            let slot = &mut self.slots[i];
            slot.child = Some(child);
            slot.started = Instant::now();
            slot.stalled = false;
            slot.driver = Some(to.clone());
            slot.swapped_to = Some(to);
            log(&record.line());
            made.push((record, request));
        }
        Ok(made)
    }
}

impl Drop for Children {
    fn drop(&mut self) {
        self.stop();
    }
}

fn describe(status: ExitStatus) -> String {
    use std::os::unix::process::ExitStatusExt;
    match (status.code(), status.signal()) {
        (Some(code), _) => format!("exited with status {code}"),
        (None, Some(sig)) => format!("was killed by signal {sig}"),
        _ => "exited".to_string(),
    }
}

/// Pairs each belief with the command decided from it and feeds the monitor.
struct Pairing {
    beliefs: BTreeMap<u64, Box<Belief>>,
    commands: BTreeMap<u64, Command>,
    next_k: u64,
}

impl Pairing {
    fn feed(&mut self, monitor: &mut Monitor) {
        while let (Some(b), Some(c)) = (
            self.beliefs.get(&self.next_k),
            self.commands.get(&self.next_k),
        ) {
            monitor.observe(b, c);
            self.beliefs.remove(&self.next_k);
            self.commands.remove(&self.next_k);
            self.next_k += 1;
        }
    }
}

fn drain(
    beliefs: &mut Subscriber<Belief>,
    commands: &mut Subscriber<Command>,
    pairing: &mut Pairing,
) -> Result<(), TransportError> {
    while let Some(b) = beliefs.try_recv()? {
        let k = b.stamp.k;
        // Resends after a restart repeat a cycle already seen: keep the first copy.
        if k >= pairing.next_k && !pairing.beliefs.contains_key(&k) {
            pairing.beliefs.insert(k, Box::new(*b));
        }
    }
    while let Some(c) = commands.try_recv()? {
        let k = c.stamp.k;
        if k >= pairing.next_k {
            pairing.commands.entry(k).or_insert(*c);
        }
    }
    Ok(())
}

/// Runs the process set of `run` as `launch` says, with its run folder `dir`, until the learner
/// is done.
pub fn run_processes(
    run: &Run,
    launch: &Launch,
    host: Option<&str>,
    dir: &Path,
    on_progress: &mut dyn FnMut(&Progress),
    log: &mut dyn FnMut(&str),
) -> Result<Supervised> {
    // A fresh run folder: checkpoints of an earlier run must not be resumed by this one.
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("clearing {}", dir.display()))?;
    }
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let spec = serde_json::to_string_pretty(&run.spec).context("encoding the run")?;
    crate::report::outputs::write_text(&dir.join(RUN_FILE), &spec)?;
    // The run's iceoryx2 domain: the run's own, or this host's of a split run.
    let name = imsl_transport::domain_of(&run.spec.run, host);
    // From here a SIGINT/SIGTERM stops the run with its outputs, even before its first cycle.
    imsl_transport::install_signal_handlers();
    status::register(&name, dir)?;
    let outcome = match supervise(run, launch, host, dir, on_progress, log) {
        // A signal during the start (creating a port, say) is a stop like any other.
        Err(_) if imsl_transport::interrupted() => Ok(Supervised {
            result: result_from(run, dir, monitor(run))?,
            restarts: 0,
            interrupted: true,
            stopped: None,
            error: None,
            fatal: None,
            swaps: Vec::new(),
        }),
        other => other,
    };
    status::unregister(&name);
    // Every resource of the run goes, however the run ended.
    if let Err(e) = cleanup_run(&name) {
        log(&format!("cleaning up run {name}: {e}"));
    }
    outcome
}

/// What the status file says about the run as a whole.
struct RunState {
    name: String,
    host: Option<String>,
    /// The topics in this host's domain.
    local: Vec<Topic>,
    started_unix_ms: u64,
    last_write: Option<Instant>,
    /// Why the run is stalled, while it is.
    stall: Option<String>,
    /// The drivers swapped so far.
    swaps: Vec<SwapRecord>,
}

impl RunState {
    fn write(
        &mut self,
        dir: &Path,
        (state, reason): (&str, Option<String>),
        (progress, cycle, restarts): (&Progress, u64, u64),
        children: &Children,
        health: &HealthWatch,
    ) -> Result<()> {
        self.last_write = Some(Instant::now());
        let topics = health.topics();
        let report = RunStatus {
            run: self.name.clone(),
            state: state.to_string(),
            reason,
            fatal: children.fatal.clone(),
            supervisor_pid: std::process::id(),
            started_unix_ms: self.started_unix_ms,
            updated_unix_ms: status::unix_ms(),
            cycle,
            aspects: progress.aspects,
            m1: progress.m1,
            habituated_or_done: progress.done,
            restarts,
            services: children.status(),
            host: self.host.clone(),
            links: imsl_bridge::LinkState::read(dir)
                .into_iter()
                .map(|l| status::LinkStatus {
                    peer: l.peer,
                    state: if l.up { "up" } else { "down" }.to_string(),
                    changed_unix_ms: l.changed_unix_ms,
                })
                .collect(),
            swaps: self.swaps.clone(),
            topics: topics
                .iter()
                .filter(|t| self.local.contains(&t.topic))
                .map(|t| TopicStatus {
                    topic: t.topic.name().to_string(),
                    deadline_ms: t.deadline.as_millis() as u64,
                    last_ms_ago: t.since_last.map(|d| d.as_millis() as u64),
                    misses: t.misses,
                    stalled: t.stalled,
                })
                .collect(),
        };
        status::write_status(dir, &report)
    }

    fn due(&self) -> bool {
        self.last_write
            .is_none_or(|t| t.elapsed() >= STATUS_INTERVAL)
    }
}

fn supervise(
    run: &Run,
    launch: &Launch,
    host: Option<&str>,
    dir: &Path,
    on_progress: &mut dyn FnMut(&Progress),
    log: &mut dyn FnMut(&str),
) -> Result<Supervised> {
    let domain = imsl_transport::domain_of(&run.spec.run, host);
    // The host with the learner (every run on one host) follows the cycles for the outputs.
    let primary = launch.writes_outputs(host);
    let local_topics = launch.topics_on(host);
    let transport = Transport::open(&domain, "supervisor")?;
    let mut beliefs = transport.subscriber::<Belief>()?;
    let mut commands = transport.subscriber::<Command>()?;
    let health = HealthWatch::start(&domain, &launch.health)?;
    let mut monitor = monitor(run);
    let mut pairing = Pairing {
        beliefs: BTreeMap::new(),
        commands: BTreeMap::new(),
        next_k: 0,
    };
    let exe = std::env::current_exe().context("locating the imsl executable")?;
    // Downstream first, so every subscriber exists before the actuator publishes cycle 0.
    let order = [
        Service::Learner,
        Service::AspectInference,
        Service::FeatureExtraction,
        Service::Camera,
        Service::Actuator,
    ];
    let here: Vec<Service> = match host {
        Some(h) => launch.services_on(h),
        None => Service::ALL.to_vec(),
    };
    let mut slots: Vec<(Option<Service>, ServicePlan)> = order
        .iter()
        .filter(|s| here.contains(s))
        .map(|&s| (Some(s), launch.plan(s).clone()))
        .collect();
    if host.is_some() {
        // The bridge restarts on failure like a service (the run's default policy).
        let plan = ServicePlan {
            affinity: None,
            scheduling: None,
            ..launch.plan(Service::Learner).clone()
        };
        slots.insert(0, (None, plan));
    }
    let mut children = Children {
        exe,
        dir: dir.to_path_buf(),
        host: host.map(|h| (h.to_string(), launch.origin.clone(), run.spec.run.clone())),
        slots: slots
            .into_iter()
            .map(|(service, plan)| Slot {
                service,
                plan,
                child: None,
                started: Instant::now(),
                finished: false,
                failed: false,
                stalled: false,
                restarts: 0,
                consecutive: 0,
                restart_at: None,
                last_exit: None,
                driver: match service {
                    Some(Service::Camera) => Some(run.camera.to_string()),
                    Some(Service::Actuator) => Some(run.actuator.to_string()),
                    _ => None,
                },
                swapped_to: None,
                swap: None,
            })
            .collect(),
        fatal: None,
    };
    // A recorder subscribes before any service starts, so it sees every message.
    let mut recorder = match &run.record {
        Some(path) => Some(crate::run::record::ProcessRecorder::start(run, path)?),
        None => None,
    };
    let mut state = RunState {
        name: run.spec.run.clone(),
        host: host.map(str::to_string),
        local: local_topics.clone(),
        started_unix_ms: status::unix_ms(),
        last_write: None,
        stall: None,
        swaps: Vec::new(),
    };
    // `imsl swap` talks to this; a run whose socket cannot be bound runs on without it.
    let control = match Control::start(&run.spec.run, crate::supervise::swap::driver_check()) {
        Ok(control) => Some(control),
        Err(e) => {
            log(&format!(
                "no driver swaps for this run: {}",
                crate::error_line(&e)
            ));
            None
        }
    };
    children.start_all()?;
    let mut restarts = 0;
    let mut interrupted = false;
    let mut stopped = None;
    let mut wound_down: Option<Instant> = None;
    let outcome: Result<()> = (|| {
        loop {
            match transport.wait_any(&[&beliefs, &commands], Some(CHECK_INTERVAL)) {
                Ok(_) => {}
                Err(e) if e.is_interrupted() => {
                    interrupted = true;
                    return Ok(());
                }
                Err(e) => return Err(e.into()),
            }
            drain(&mut beliefs, &mut commands, &mut pairing)?;
            if !primary {
                // A host without the learner sees the commands but no beliefs: it follows the
                // cycle from the commands and keeps none of them.
                if let Some((&k, _)) = pairing.commands.last_key_value() {
                    pairing.next_k = k + 1;
                }
                pairing.commands.clear();
                pairing.beliefs.clear();
            }
            pairing.feed(&mut monitor);
            on_progress(monitor.progress());
            let (made, stop) = children.check(log)?;
            restarts += made;
            if let Some(control) = &control {
                control.set_cycle(pairing.next_k);
                for request in control.take() {
                    children.begin_swap(request, monitor.progress().done, log);
                }
            }
            let swapped = children.advance_swaps(pairing.next_k, log)?;
            if !swapped.is_empty() {
                // The status shows a swap before `imsl swap` reports it (below).
                state.last_write = None;
                state
                    .swaps
                    .extend(swapped.iter().map(|(record, _)| record.clone()));
            }
            if let Some(why) = stop {
                stopped = Some(why);
                return Ok(());
            }
            // A host without the learner is done when its services are.
            let done = if primary {
                monitor.progress().done
            } else {
                children.slots.iter().any(|s| s.finished)
            };
            for event in health.take_events() {
                // Once the learner is done the ring winds down: silence is expected.
                if done {
                    continue;
                }
                // A split run's host watches only the topics in its own domain.
                let topic = match &event {
                    HealthEvent::Stalled { topic, .. } | HealthEvent::Recovered { topic } => *topic,
                };
                if !local_topics.contains(&topic) {
                    continue;
                }
                // A topic another host produces stalls on the link to that host; so does every
                // topic while a link is not up (the ring is broken there, and a stage blocked
                // on a full queue towards the link is not at fault).
                let peer =
                    remote_producer(launch, host, topic).or_else(|| peer_not_up(launch, host, dir));
                if let (
                    HealthEvent::Stalled {
                        silent, deadline, ..
                    },
                    Some(peer),
                ) = (&event, peer)
                {
                    let link = link_word(dir, peer);
                    let why = format!(
                        "link to {peer} {link}: no {} for {:.1} s, deadline {} ms",
                        topic.name(),
                        silent.as_secs_f64(),
                        deadline.as_millis()
                    );
                    if state.stall.as_deref() != Some(why.as_str()) && state.stall.is_none() {
                        log(&format!("health: {why}"));
                    }
                    state.stall = Some(why);
                    continue;
                }
                match event {
                    HealthEvent::Stalled {
                        topic,
                        silent,
                        deadline,
                        suspect: Some(service),
                    } => {
                        let why = format!(
                            "no {} for {:.1} s, deadline {} ms",
                            topic.name(),
                            silent.as_secs_f64(),
                            deadline.as_millis()
                        );
                        state.stall = Some(format!("{}: {why}", service.name()));
                        children.stalled(service, log, &why);
                    }
                    // Downstream of the stalled service: shown in the status, not logged.
                    HealthEvent::Stalled { suspect: None, .. } => {}
                    HealthEvent::Recovered { topic } => {
                        if remote_producer(launch, host, topic).is_some() {
                            if state.stall.take().is_some() {
                                log(&format!("health: {} has messages again", topic.name()));
                            }
                        } else if children.recovered(producer(topic)) {
                            log(&format!("health: {} has messages again", topic.name()));
                            state.stall = None;
                        }
                    }
                }
            }
            if state.due() {
                let stalled = health
                    .topics()
                    .iter()
                    .any(|t| t.stalled && local_topics.contains(&t.topic))
                    && !done;
                let (label, reason) = if stalled {
                    ("stalled", state.stall.clone())
                } else {
                    ("running", None)
                };
                state.write(
                    dir,
                    (label, reason),
                    (monitor.progress(), pairing.next_k, restarts),
                    &children,
                    &health,
                )?;
            }
            for (record, request) in swapped {
                request.swapped(record);
            }
            if done && children.all_finished() {
                return Ok(());
            }
            // The learner wrote its outputs when it sent its last command (`done`).
            if done {
                let since = *wound_down.get_or_insert_with(Instant::now);
                if since.elapsed() >= WIND_DOWN {
                    let waiting: Vec<&str> = children
                        .slots
                        .iter()
                        .filter(|s| !s.finished)
                        .map(Slot::name)
                        .collect();
                    log(&format!(
                        "the run ended {} s ago and {} still wait for its end: stopping them",
                        WIND_DOWN.as_secs(),
                        waiting.join(", ")
                    ));
                    return Ok(());
                }
            }
        }
    })();
    drop(control);
    children.stop();
    let (label, reason) = match (&outcome, interrupted, &stopped) {
        (Err(e), _, _) => ("failed", Some(crate::error_line(e))),
        (Ok(()), true, _) => ("interrupted", None),
        (Ok(()), false, Some(why)) => ("failed", Some(why.clone())),
        (Ok(()), false, None) => ("done", None),
    };
    let final_write = state.write(
        dir,
        (label, reason),
        (monitor.progress(), pairing.next_k, restarts),
        &children,
        &health,
    );
    // The recording is finished even when the run failed, so what was recorded stays readable.
    let recorded = recorder.as_mut().map(|r| r.finish()).transpose();
    // Cycles the services finished while the supervisor was stopping them count too.
    if drain(&mut beliefs, &mut commands, &mut pairing).is_ok() {
        pairing.feed(&mut monitor);
    }
    drop(health);
    drop((beliefs, commands, transport));
    let error = outcome.err().or(final_write.err()).or(recorded.err());
    Ok(Supervised {
        result: result_from(run, dir, monitor)?,
        restarts,
        interrupted,
        stopped,
        error,
        fatal: children.fatal.clone(),
        swaps: state.swaps,
    })
}

/// The host that produces `topic` when it is not `host` (a split run's link carries it).
fn remote_producer<'a>(launch: &'a Launch, host: Option<&str>, topic: Topic) -> Option<&'a str> {
    let host = host?;
    let from = launch.host_of(producer(topic))?;
    (from != host).then_some(from)
}

/// A peer of `host` (a host of a split run) whose link is not up now, if any.
fn peer_not_up<'a>(launch: &'a Launch, host: Option<&str>, dir: &Path) -> Option<&'a str> {
    let host = host?;
    let links = imsl_bridge::LinkState::read(dir);
    launch
        .hosts
        .iter()
        .map(|h| h.name.as_str())
        .filter(|&peer| peer != host && !launch.services_on(peer).is_empty())
        .find(|&peer| !links.iter().any(|l| l.peer == peer && l.up))
}

/// `up` or `down`, as this host's bridge last saw its link to `peer` (`unknown` before the
/// bridge saw it at all).
fn link_word(dir: &Path, peer: &str) -> &'static str {
    match imsl_bridge::LinkState::read(dir)
        .into_iter()
        .find(|l| l.peer == peer)
    {
        Some(l) if l.up => "up",
        Some(_) => "down",
        None => "not up yet",
    }
}

/// What the finished cycles of the run in `dir` learned, however the run ended: the services'
/// checkpoints with the cycles `monitor` saw (a run stopped before its first cycle learned
/// nothing: 0 actions).
fn result_from(run: &Run, dir: &Path, monitor: Monitor) -> Result<RunResult> {
    let learner = match learner_checkpoint(dir)? {
        Some(state) => state.learner,
        None => crate::run::factory::learner_stage(run, None)?
            .learner()
            .clone(),
    };
    let bank = match aspects_checkpoint(dir)? {
        Some(state) => state.bank,
        None => imsl_common::perception::aspects::AspectBank::new(run.aspects.clone()),
    };
    Ok(RunResult {
        monitor,
        learner,
        bank,
    })
}

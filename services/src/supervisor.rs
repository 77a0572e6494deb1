//! `imsl run --mode processes`: starts the five services as child processes, watches them,
//! restarts one that dies, monitors the run's beliefs and commands, and collects the result.
//!
//! The supervisor is not in the data path: the services run in lockstep among themselves; the
//! supervisor only subscribes to the belief and command topics (like `ros2 topic echo`) and
//! checks its children between messages.

use crate::cli::Service;
use crate::config::Run;
use crate::inproc::{RunResult, monitor};
use crate::monitor::{Monitor, Progress};
use crate::service::{RUN_FILE, aspects_checkpoint, learner_checkpoint};
use crate::transport::{Subscriber, Transport, TransportError, cleanup_run};
use anyhow::{Context, Result, bail};
use imsl_common::msg::{Belief, Command};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command as Process, ExitStatus, Stdio};
use std::time::{Duration, Instant};

/// How often the supervisor looks at its children while no message arrives.
const CHECK_INTERVAL: Duration = Duration::from_millis(100);
/// How long children get to exit after SIGTERM before they are killed.
const TERM_GRACE: Duration = Duration::from_secs(5);
/// Restarts of one service before the run is abandoned.
const MAX_RESTARTS: u32 = 20;

/// The outcome of a supervised run.
pub struct Supervised {
    pub result: RunResult,
    pub restarts: u64,
    /// Whether SIGINT/SIGTERM stopped the run before the learner finished.
    pub interrupted: bool,
}

struct Slot {
    service: Service,
    child: Option<Child>,
    finished: bool,
    restarts: u32,
}

/// The children of a run; kills whatever is still running when dropped.
struct Children {
    exe: PathBuf,
    dir: PathBuf,
    slots: Vec<Slot>,
}

impl Children {
    fn spawn(&self, service: Service) -> Result<Child> {
        Process::new(&self.exe)
            .arg("node")
            .arg(service.name())
            .arg("--dir")
            .arg(&self.dir)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::inherit())
            .spawn()
            .with_context(|| format!("starting the {} service", service.name()))
    }

    fn start_all(&mut self) -> Result<()> {
        for i in 0..self.slots.len() {
            let child = self.spawn(self.slots[i].service)?;
            self.slots[i].child = Some(child);
        }
        Ok(())
    }

    /// Reaps exited children and restarts those that failed; returns the restarts made.
    fn check(&mut self, log: &mut dyn FnMut(&str)) -> Result<u64> {
        let mut restarted = 0;
        for i in 0..self.slots.len() {
            let status = match self.slots[i].child.as_mut() {
                Some(child) => child.try_wait().context("checking a service")?,
                None => continue,
            };
            let Some(status) = status else { continue };
            self.slots[i].child = None;
            let name = self.slots[i].service.name();
            if status.success() {
                self.slots[i].finished = true;
                continue;
            }
            let slot = &mut self.slots[i];
            if slot.restarts >= MAX_RESTARTS {
                bail!(
                    "the {name} service failed {MAX_RESTARTS} times (last: {})",
                    describe(status)
                );
            }
            slot.restarts += 1;
            log(&format!(
                "{name} service {}; restarting it (restart {})",
                describe(status),
                slot.restarts
            ));
            let service = slot.service;
            let child = self.spawn(service)?;
            self.slots[i].child = Some(child);
            restarted += 1;
        }
        Ok(restarted)
    }

    fn all_finished(&self) -> bool {
        self.slots.iter().all(|s| s.finished)
    }

    /// Sends SIGTERM to every running child, waits for them, and kills stragglers.
    fn stop(&mut self) {
        for slot in &mut self.slots {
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

/// Runs the process set of `run` with its run folder `dir` until the learner is done.
pub fn run_processes(
    run: &Run,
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
    crate::outputs::write_text(&dir.join(RUN_FILE), &spec)?;
    let name = run.spec.run.clone();
    let outcome = supervise(run, dir, on_progress, log);
    // Every resource of the run goes, however the run ended.
    if let Err(e) = cleanup_run(&name) {
        log(&format!("cleaning up run {name}: {e}"));
    }
    outcome
}

fn supervise(
    run: &Run,
    dir: &Path,
    on_progress: &mut dyn FnMut(&Progress),
    log: &mut dyn FnMut(&str),
) -> Result<Supervised> {
    let transport = Transport::open(&run.spec.run, "supervisor")?;
    let mut beliefs = transport.subscriber::<Belief>()?;
    let mut commands = transport.subscriber::<Command>()?;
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
    let mut children = Children {
        exe,
        dir: dir.to_path_buf(),
        slots: order
            .iter()
            .map(|&service| Slot {
                service,
                child: None,
                finished: false,
                restarts: 0,
            })
            .collect(),
    };
    // A recorder subscribes before any service starts, so it sees every message.
    let mut recorder = match &run.record {
        Some(path) => Some(crate::record::ProcessRecorder::start(run, path)?),
        None => None,
    };
    children.start_all()?;
    let mut restarts = 0;
    let mut interrupted = false;
    loop {
        match transport.wait_any(&[&beliefs, &commands], Some(CHECK_INTERVAL)) {
            Ok(_) => {}
            Err(e) if e.is_interrupted() => {
                interrupted = true;
                break;
            }
            Err(e) => return Err(e.into()),
        }
        drain(&mut beliefs, &mut commands, &mut pairing)?;
        pairing.feed(&mut monitor);
        on_progress(monitor.progress());
        restarts += children.check(log)?;
        if monitor.progress().done && children.all_finished() {
            break;
        }
    }
    children.stop();
    if let Some(r) = &mut recorder {
        r.finish()?;
    }
    drop((beliefs, commands, transport));
    let learner = learner_checkpoint(dir)?
        .context("the learner left no checkpoint: the run ended before its first cycle")?
        .learner;
    let bank = match aspects_checkpoint(dir)? {
        Some(state) => state.bank,
        None => imsl_common::perception::aspects::AspectBank::new(run.aspects.clone()),
    };
    Ok(Supervised {
        result: RunResult {
            monitor,
            learner,
            bank,
        },
        restarts,
        interrupted,
    })
}

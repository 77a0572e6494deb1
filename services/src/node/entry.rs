//! `imsl node SERVICE --dir RUN_DIR` or `--run NAME --launch FILE`: one service of the process
//! set. Applies its CPU affinity and scheduling, builds the service's ports on iceoryx2, resumes
//! its checkpoint if there is one, and runs its loop.

use crate::cli::{NodeArgs, Service};
use crate::node::clock::MonotonicClock;
use crate::node::freerun::{Pacing, PollInbox, run_camera_free, run_features_free};
use crate::node::loops::{
    Exit, NodeError, run_actuator, run_aspects, run_camera, run_features, run_learner,
};
use crate::node::outputs::NodeOutputs;
use crate::node::ports::{FrameInbox, FrameOutbox, Inbox, Outbox, PortError};
use crate::node::timing::{Timing, TimingLog};
use crate::run::config::{Run, RunSpec};
use crate::run::inproc::learner_stage;
use anyhow::{Context, Result};
use imsl_common::msg::{ActuatorState, Belief, Command, FeatureSet, FrameHeader};
use imsl_common::perception::aspects::AspectBank;
use imsl_common::perception::features::FeatureExtractor;
use imsl_common::pipeline::{
    ActuatorRecord, ActuatorStage, AspectStage, AspectState, CameraStage, FeatureStage,
    LearnerStage, LearnerState,
};
use imsl_common::snapshot::{self, SlotFile};
use imsl_transport::{
    FrameDelivery, FramePublisher, FrameSubscriber, Message, Publisher, Subscriber, Transport,
    TransportError,
};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::rc::Rc;
use std::time::Duration;

/// The run description inside a run folder.
pub const RUN_FILE: &str = "run.json";
/// Checkpoint files inside a run folder.
pub const ASPECTS_CHECKPOINT: &str = "aspects.ckpt";
pub const LEARNER_CHECKPOINT: &str = "learner.ckpt";
pub const ACTUATOR_CHECKPOINT: &str = "actuator.ckpt";

const ASPECTS_KIND: &str = "aspect-stage";
const LEARNER_KIND: &str = "learner-stage";
const ACTUATOR_KIND: &str = "actuator-stage";

fn port_error(e: TransportError) -> PortError {
    if e.is_interrupted() {
        PortError::Interrupted
    } else {
        PortError::Transport(e.to_string())
    }
}

/// A transport port of a service with the service's [`Timing`]: receiving ports record when
/// each input arrived, publishing ports stamp `t_ns` on each output just before the send (a
/// frame keeps the capture time a free-running camera set instead).
pub struct Timed<P> {
    port: P,
    timing: Rc<Timing>,
}

impl<P> Timed<P> {
    /// `port`, timed by `timing` (shared by all ports of one service).
    pub fn new(port: P, timing: &Rc<Timing>) -> Self {
        Timed {
            port,
            timing: timing.clone(),
        }
    }

    /// The underlying transport port.
    pub fn port(&self) -> &P {
        &self.port
    }
}

impl<T: Message> Inbox<T> for Timed<Subscriber<T>> {
    fn recv_with<R>(&mut self, f: impl FnOnce(&T) -> R) -> Result<R, PortError> {
        loop {
            // Under a systemd watchdog the wait wakes in time for the next keep-alive.
            let wake = crate::node::sd_notify::wake_interval();
            if let Some(sample) = self.port.recv(wake).map_err(port_error)? {
                self.timing.received(sample.stamp());
                crate::node::sd_notify::tick(Some(sample.stamp().k));
                return Ok(f(&sample));
            }
            crate::node::sd_notify::tick(None);
        }
    }
}

impl<T: Message> PollInbox<T> for Timed<Subscriber<T>> {
    fn recv_timeout_with<R>(
        &mut self,
        timeout: Duration,
        f: impl FnOnce(&T) -> R,
    ) -> Result<Option<R>, PortError> {
        let sample = if timeout.is_zero() {
            self.port.try_recv()
        } else {
            self.port.recv(Some(timeout))
        }
        .map_err(port_error)?;
        crate::node::sd_notify::tick(sample.as_ref().map(|s| s.stamp().k));
        Ok(sample.map(|sample| {
            self.timing.received(sample.stamp());
            f(&sample)
        }))
    }
}

impl<T: Message + Default> Outbox<T> for Timed<Publisher<T>> {
    fn publish_with<R>(&mut self, f: impl FnOnce(&mut T) -> R) -> Result<R, PortError> {
        let mut loan = self.port.loan().map_err(port_error)?;
        let r = f(&mut loan);
        let at = self.timing.stamp(loan.stamp_mut());
        let k = loan.stamp().k;
        loan.send().map_err(port_error)?;
        self.timing.published(k, at);
        Ok(r)
    }
}

impl FrameInbox for Timed<FrameSubscriber> {
    fn recv_frame<R>(&mut self, f: impl FnOnce(&FrameHeader, &[u8]) -> R) -> Result<R, PortError> {
        loop {
            let wake = crate::node::sd_notify::wake_interval();
            if let Some(sample) = self.port.recv(wake).map_err(port_error)? {
                self.timing.received(&sample.header().stamp);
                crate::node::sd_notify::tick(Some(sample.header().stamp.k));
                return Ok(f(sample.header(), sample.payload()));
            }
            crate::node::sd_notify::tick(None);
        }
    }
}

impl FrameOutbox for Timed<FramePublisher> {
    fn publish_frame<R>(
        &mut self,
        len: usize,
        f: impl FnOnce(&mut FrameHeader, &mut [u8]) -> R,
    ) -> Result<R, PortError> {
        let mut loan = self.port.loan(len).map_err(port_error)?;
        let (header, payload) = loan.parts_mut();
        let r = f(header, payload);
        let header = loan.header_mut();
        // A free-running camera stamps the capture time itself; it is kept.
        let capture_ns = header.stamp.t_ns;
        let at = self.timing.stamp(&mut header.stamp);
        if capture_ns != 0 {
            header.stamp.t_ns = capture_ns;
        }
        let k = header.stamp.k;
        loan.send().map_err(port_error)?;
        self.timing.published(k, at);
        Ok(r)
    }
}

/// Reads and validates the run folder's `run.json`.
pub fn load_run(dir: &Path) -> Result<Run> {
    let path = dir.join(RUN_FILE);
    let text =
        std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?;
    let spec: RunSpec =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    spec.validate()
        .with_context(|| format!("validating {}", path.display()))
}

/// Loads a checkpoint if the file exists.
pub fn load_checkpoint<T: DeserializeOwned>(path: &Path, kind: &str) -> Result<Option<T>> {
    if !path.exists() {
        return Ok(None);
    }
    snapshot::load(path, kind)
        .map(Some)
        .with_context(|| format!("resuming from {}", path.display()))
}

/// The per-cycle checkpoint writer of a stage: a [`SlotFile`] at `path`, so a checkpoint costs
/// one write into the page cache on the control loop's critical path. It survives the process
/// being killed, not a power loss; the final state is written durably by the supervisor.
fn saver<T: Serialize>(
    path: PathBuf,
    kind: &'static str,
) -> Result<impl FnMut(&T) -> Result<(), String>> {
    let mut slots = SlotFile::open(&path, 4096)
        .with_context(|| format!("opening the checkpoint {}", path.display()))?;
    Ok(move |value: &T| {
        let bytes = snapshot::encode(kind, value).map_err(|e| e.to_string())?;
        slots.write(&bytes).map_err(|e| e.to_string())
    })
}

/// The learner checkpoint of a run folder, if any.
pub fn learner_checkpoint(dir: &Path) -> Result<Option<LearnerState>> {
    load_checkpoint(&dir.join(LEARNER_CHECKPOINT), LEARNER_KIND)
}

/// The aspect-inference checkpoint of a run folder, if any.
pub fn aspects_checkpoint(dir: &Path) -> Result<Option<AspectState>> {
    load_checkpoint(&dir.join(ASPECTS_CHECKPOINT), ASPECTS_KIND)
}

/// The file in a run folder where `service` leaves the error it exits with as a configuration
/// error ([`crate::run::launch::EXIT_CONFIG`]), for its supervisor to report.
pub fn fatal_file(dir: &Path, service: Service) -> PathBuf {
    dir.join(format!("{}.fatal", service.name()))
}

/// Writes `message` (one line) to `service`'s [`fatal_file`]; the exit status says the rest
/// if the folder is not writable.
fn write_fatal(dir: &Path, service: Service, message: &str) {
    let line = message.replace('\n', " ");
    let _ = std::fs::write(fatal_file(dir, service), format!("{line}\n"));
}

/// Runs one service until the run is done or a signal stops it.
pub fn run_node(args: &NodeArgs) -> Result<ExitCode> {
    let setup = crate::run::launch::NodeSetup::resolve(args)?;
    let mut log = |m: &str| eprintln!("imsl {}: {m}", args.service.name());
    // Counted as a restart if the service's previous process did not end cleanly.
    let (started, restart) = crate::run::status::record_start(&setup.dir, args.service)?;
    if restart {
        log(&format!(
            "its previous process did not end cleanly: restart {} of this service in the run",
            started.restarts
        ));
    }
    // Before any thread or port exists, so everything the service creates inherits it.
    if let Err(e) = setup.apply_placement(&mut log) {
        log(&format!("error: {e}"));
        write_fatal(&setup.dir, args.service, &format!("{e:#}"));
        return Ok(ExitCode::from(crate::run::launch::EXIT_CONFIG));
    }
    // A bad NOTIFY_SOCKET costs the notifications, not the service.
    if let Err(e) = crate::node::sd_notify::init(args.service.name()) {
        log(&format!("sd_notify disabled: {e}"));
    }
    let mut run = setup.run;
    if let Some(driver) = &args.driver {
        let spec = imsl_common::driver::DriverSpec::parse(driver).context("--driver")?;
        match args.service {
            Service::Camera => run.camera = spec,
            Service::Actuator => run.actuator = spec,
            other => anyhow::bail!(
                "--driver applies to camera and actuator, not {}",
                other.name()
            ),
        }
    }
    if let Some(cores) = crate::node::affinity::pin_from_env(args.service.name())? {
        eprintln!("imsl {}: pinned to cores {cores:?}", args.service.name());
    }
    // Free runs never block the camera on frames; every other topic stays lossless.
    let frames = match run.pacing {
        Pacing::Lockstep => FrameDelivery::Lossless,
        Pacing::Free { .. } => FrameDelivery::Newest,
    };
    let transport = Transport::open(&run.spec.run, args.service.name())
        .with_context(|| format!("opening the transport of run {}", run.spec.run))?;
    let dir = &setup.dir;
    let timing_log = TimingLog::from_env(dir, args.service.name())?;
    let timing = Rc::new(Timing::new(Box::new(MonotonicClock), timing_log));
    let guard = crate::run::replay::ReplayGuard::for_run(&run)?;
    let result = match args.service {
        Service::Camera => {
            let mut stage = CameraStage::new(guard.camera_driver(&run)?);
            let inbox = Timed::new(transport.subscriber::<ActuatorState>()?, &timing);
            let layout = stage.format().layout();
            let mut out = Timed::new(transport.frame_publisher_with(layout, frames)?, &timing);
            crate::node::sd_notify::ready();
            match run.pacing {
                Pacing::Lockstep => {
                    let mut inbox =
                        guard.guard_inbox(inbox, crate::run::replay::ReplayGuard::check_state);
                    run_camera(&mut stage, &mut inbox, &mut out, &mut log)
                }
                // `auto` picks lockstep for replay drivers, but a replay forced to `--clock
                // free`, or a fakenect dump, still ends the run at its end.
                Pacing::Free { period_ns } => {
                    let mut inbox =
                        guard.guard_inbox(inbox, crate::run::replay::ReplayGuard::check_state);
                    run_camera_free(
                        &mut stage,
                        &mut inbox,
                        &mut out,
                        &MonotonicClock,
                        period_ns,
                        &mut log,
                    )
                }
            }
        }
        Service::FeatureExtraction => {
            let mut stage = FeatureStage::new(FeatureExtractor::new(run.features.clone()));
            let mut inbox = Timed::new(transport.frame_subscriber_with(frames)?, &timing);
            let mut out = Timed::new(transport.publisher::<FeatureSet>()?, &timing);
            crate::node::sd_notify::ready();
            match run.pacing {
                Pacing::Lockstep => run_features(&mut stage, &mut inbox, &mut out),
                Pacing::Free { .. } => {
                    run_features_free(&mut stage, &mut inbox, &mut out, &mut log)
                }
            }
        }
        Service::AspectInference => {
            let path = dir.join(ASPECTS_CHECKPOINT);
            let mut stage = match aspects_checkpoint(dir)? {
                Some(state) => AspectStage::from_state(state),
                None => AspectStage::new(AspectBank::new(run.aspects.clone())),
            };
            let mut inbox = Timed::new(transport.subscriber::<FeatureSet>()?, &timing);
            let mut out = Timed::new(transport.publisher::<Belief>()?, &timing);
            crate::node::sd_notify::ready();
            run_aspects(
                &mut stage,
                &mut inbox,
                &mut out,
                &mut saver(path, ASPECTS_KIND)?,
            )
        }
        // Without a supervisor the learner writes the run's outputs itself, on a writer thread
        // of this scope (joined once the outputs are dropped).
        Service::Learner => std::thread::scope(|scope| -> Result<Result<Exit, NodeError>> {
            let path = dir.join(LEARNER_CHECKPOINT);
            let resumed = learner_checkpoint(dir)?;
            let mut outputs = match &setup.out {
                Some(out) => {
                    let (outputs, writer) = NodeOutputs::open(&run, dir, out, resumed.as_ref())?;
                    std::thread::Builder::new()
                        .name("output-writer".into())
                        .spawn_scoped(scope, move || writer.run())
                        .context("starting the output writer thread")?;
                    Some(outputs)
                }
                None => None,
            };
            let mut stage = match resumed {
                Some(state) => LearnerStage::from_state(state),
                None => learner_stage(&run)?,
            };
            let mut inbox = Timed::new(transport.subscriber::<Belief>()?, &timing);
            let mut out = Timed::new(transport.publisher::<Command>()?, &timing);
            crate::node::sd_notify::ready();
            let mut checkpoint = saver(path, LEARNER_KIND)?;
            let result = run_learner(
                &mut stage,
                &mut inbox,
                &mut out,
                &mut |state, belief, command| {
                    crate::node::sd_notify::set_learner_progress(command.aspects, command.m1);
                    let Some(outputs) = outputs.as_mut() else {
                        return checkpoint(state);
                    };
                    // The journal first: a checkpoint never holds a cycle the journal lacks.
                    outputs
                        .record(belief, command)
                        .map_err(|e| crate::error_line(&e))?;
                    checkpoint(state)?;
                    if outputs.due(command) {
                        outputs.write(&state.learner).map_err(|e| {
                            format!("writing the outputs: {}", crate::error_line(&e))
                        })?;
                    }
                    Ok(())
                },
            );
            // Finished, stopped by a signal or failed: the shutdown begins (the service manager
            // hears it before the last write), and the outputs hold everything learned.
            crate::node::sd_notify::stopping();
            if let Some(outputs) = outputs.as_mut() {
                match outputs.finish(stage.learner()) {
                    Ok(Some(summary)) => log(&format!(
                        "wrote the outputs of {} actions ({} aspects, M1 {:.3e}) to {}",
                        summary.actions,
                        summary.aspects,
                        summary.m1,
                        outputs.out().display()
                    )),
                    Ok(None) => {}
                    Err(e) if result.is_ok() => return Err(e),
                    Err(e) => log(&format!("error: {}", crate::error_line(&e))),
                }
            }
            Ok(result)
        })?,
        Service::Actuator => {
            let path = dir.join(ACTUATOR_CHECKPOINT);
            let record: Option<ActuatorRecord> = load_checkpoint(&path, ACTUATOR_KIND)?;
            let mut stage = match record {
                Some(r) => ActuatorStage::resume(guard.actuator_driver(&run, Some(r.theta))?, r),
                None => ActuatorStage::new(guard.actuator_driver(&run, None)?),
            };
            let mut inbox = guard.guard_inbox(
                Timed::new(transport.subscriber::<Command>()?, &timing),
                crate::run::replay::ReplayGuard::check_command,
            );
            let mut out = Timed::new(transport.publisher::<ActuatorState>()?, &timing);
            crate::node::sd_notify::ready();
            run_actuator(
                &mut stage,
                &mut inbox,
                &mut out,
                &mut saver(path, ACTUATOR_KIND)?,
                &mut log,
            )
        }
    };
    crate::node::sd_notify::stopping();
    // A clean end: the next start of this service is no restart.
    if matches!(
        result,
        Ok(Exit::Done) | Err(NodeError::Port(PortError::Interrupted))
    ) {
        crate::run::status::record_clean_stop(dir, args.service)?;
    }
    match result {
        Ok(Exit::Done) => Ok(ExitCode::SUCCESS),
        // A signal is a clean stop: the state of the last cycle is already checkpointed.
        Err(NodeError::Port(PortError::Interrupted)) => Ok(ExitCode::SUCCESS),
        // A replay that diverged or ran out of its recording fails the same way on every
        // restart: exit as a configuration error, leaving the message for the supervisor.
        Err(_) if guard.fatal().is_some() => {
            let message = guard.fatal().unwrap_or_default();
            log(&format!("error: {message}"));
            write_fatal(dir, args.service, message);
            Ok(ExitCode::from(crate::run::launch::EXIT_CONFIG))
        }
        Err(e) => Err(e).with_context(|| format!("service {}", args.service.name())),
    }
}

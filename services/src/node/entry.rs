//! `imsl node SERVICE --dir RUN_DIR` or `--run NAME --launch FILE`: one service of the process
//! set. [`run_node`] resolves the service's setup, records its start, applies its CPU affinity
//! and scheduling, opens the transport and hands over to the service's own function (one per
//! service: its stage from [`crate::run::factory`], its ports, its checkpoint, its loop), then
//! ends with the exit status a supervisor reads.

use crate::node::checkpoint::{
    ACTUATOR_CHECKPOINT, ACTUATOR_KIND, ASPECTS_CHECKPOINT, ASPECTS_KIND, LEARNER_CHECKPOINT,
    LEARNER_KIND, aspects_checkpoint, learner_checkpoint, load_checkpoint, saver,
};
use crate::node::freerun::{run_camera_free, run_features_free};
use crate::node::guarded::GuardedInbox;
use crate::node::loops::{
    Exit, NodeError, run_actuator, run_aspects, run_camera, run_features, run_learner,
};
use crate::node::outputs::NodeOutputs;
use crate::node::ports::PortError;
use crate::node::sd_notify;
use crate::node::setup::{NodeOptions, NodeSetup};
use crate::node::timed::Timed;
use crate::node::timing::{Timing, TimingLog};
use crate::run::clock::Pacing;
use crate::run::config::Run;
use crate::run::factory;
use crate::run::replay::ReplayGuard;
use crate::run::service::Service;
use crate::run::status::{EXIT_CONFIG, record_clean_stop, record_start, write_fatal};
use crate::run::swap::{StopRecord, write_stop};
use crate::run::timebase::MonotonicClock;
use anyhow::{Context, Result};
use imsl_common::msg::{ActuatorState, Belief, Command, FeatureSet};
use imsl_common::pipeline::{ActuatorRecord, CameraStage};
use imsl_transport::{FrameDelivery, Transport};
use std::path::Path;
use std::process::ExitCode;
use std::rc::Rc;

/// The log of a service: one line on stderr, prefixed with the service's name.
type Log<'a> = dyn FnMut(&str) + 'a;

/// What each service's function is given: the run, its folder, the transport and timing of
/// the process, the run's replay guard and how frames are delivered.
struct Node<'a> {
    run: &'a Run,
    dir: &'a Path,
    /// Where a learner without a supervisor writes the run's outputs.
    out: Option<&'a Path>,
    transport: &'a Transport,
    timing: &'a Rc<Timing>,
    guard: &'a ReplayGuard,
    frames: FrameDelivery,
}

/// The result of a service's loop, or the error that kept it from starting.
type Ran = Result<Result<Exit, NodeError>>;

/// Runs one service until the run is done or a signal stops it.
pub fn run_node(options: &NodeOptions) -> Result<ExitCode> {
    let service = options.service;
    // A launch file, run folder or placement that is wrong now is wrong at every restart.
    let setup = match NodeSetup::resolve(options) {
        Ok(setup) => setup,
        Err(e) => {
            eprintln!("imsl {}: error: {e:#}", service.name());
            if let Some(dir) = &options.dir {
                write_fatal(dir, service, &format!("{e:#}"));
            }
            return Ok(ExitCode::from(EXIT_CONFIG));
        }
    };
    let mut log = |m: &str| eprintln!("imsl {}: {m}", service.name());
    // Counted as a restart if the service's previous process did not end cleanly.
    let (started, restart) = record_start(&setup.dir, service)?;
    if restart {
        log(&format!(
            "its previous process did not end cleanly: restart {} of this service in the run",
            started.restarts
        ));
    }
    // Before any thread or port exists, so everything the service creates inherits it.
    if let Err(e) = setup.apply_placement(&mut log) {
        log(&format!("error: {e}"));
        write_fatal(&setup.dir, service, &format!("{e:#}"));
        return Ok(ExitCode::from(EXIT_CONFIG));
    }
    // A bad NOTIFY_SOCKET costs the notifications, not the service.
    if let Err(e) = sd_notify::init(service.name()) {
        log(&format!("sd_notify disabled: {e}"));
    }
    let mut run = setup.run;
    if let Some(driver) = &options.driver {
        let spec = imsl_common::driver::DriverSpec::parse(driver).context("--driver")?;
        match service {
            Service::Camera => run.camera = spec,
            Service::Actuator => run.actuator = spec,
            other => anyhow::bail!(
                "--driver applies to camera and actuator, not {}",
                other.name()
            ),
        }
    }
    // The stages' parallel loops (render bands, blob filter rows) run on rayon's pool. Called
    // from a thread outside the pool, each of them hands its work to a pool thread and sleeps
    // until it is done: two thread wake-ups per call, dozens of calls per frame, each a wait for
    // the scheduler on a busy machine. The service runs on a pool thread instead, where a
    // parallel loop starts on the calling thread and idle pool threads only steal from it.
    let (dir, out) = (setup.dir.as_path(), setup.out.as_deref());
    let domain = imsl_transport::domain_of(&run.spec.run, options.host.as_deref());
    rayon::scope(|_| serve(service, dir, out, &run, &domain))
}

/// The service's ports and loop, run on a thread of rayon's pool by [`run_node`].
fn serve(
    service: Service,
    dir: &Path,
    out: Option<&Path>,
    run: &Run,
    domain: &str,
) -> Result<ExitCode> {
    let mut log = |m: &str| eprintln!("imsl {}: {m}", service.name());
    let transport = Transport::open(domain, service.name())
        .with_context(|| format!("opening the transport of run {domain}"))?;
    let timing_log = TimingLog::from_env(dir, service.name())?;
    let timing = Rc::new(Timing::new(Box::new(MonotonicClock), timing_log));
    let guard = ReplayGuard::for_run(run)?;
    let node = Node {
        run,
        dir,
        out,
        transport: &transport,
        timing: &timing,
        guard: &guard,
        // Free runs never block the camera on frames; every other topic stays lossless.
        frames: match run.pacing {
            Pacing::Lockstep => FrameDelivery::Lossless,
            Pacing::Free { .. } => FrameDelivery::Newest,
        },
    };
    let result = match service {
        Service::Camera => camera(&node, &mut log),
        Service::FeatureExtraction => features(&node, &mut log),
        Service::AspectInference => aspects(&node),
        Service::Learner => learner(&node, &mut log),
        Service::Actuator => actuator(&node, &mut log),
    }?;
    sd_notify::stopping();
    // A clean end: the next start of this service is no restart.
    if matches!(
        result,
        Ok(Exit::Done) | Err(NodeError::Port(PortError::Interrupted))
    ) {
        record_clean_stop(dir, service)?;
        // A driver's supervisor reads where it stopped when it swaps the driver.
        if matches!(service, Service::Camera | Service::Actuator) {
            let stop = StopRecord {
                last_k: timing.last_published(),
                done: matches!(result, Ok(Exit::Done)),
            };
            write_stop(dir, service, &stop)?;
        }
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
            write_fatal(dir, service, message);
            Ok(ExitCode::from(EXIT_CONFIG))
        }
        Err(e) => Err(e).with_context(|| format!("service {}", service.name())),
    }
}

/// The camera: captures a frame per actuator state (lockstep), or on its own frame period.
fn camera(node: &Node, log: &mut Log) -> Ran {
    let mut stage = CameraStage::new(factory::camera_driver(node.run, node.guard)?);
    let inbox = Timed::new(node.transport.subscriber::<ActuatorState>()?, node.timing);
    let layout = stage.format().layout();
    let publisher = node.transport.frame_publisher_with(layout, node.frames)?;
    let mut out = Timed::new(publisher, node.timing);
    sd_notify::ready();
    // `auto` picks lockstep for replay drivers, but a replay forced to `--clock free`, or a
    // fakenect dump, still ends the run at its end: both inboxes are guarded.
    let mut inbox = GuardedInbox::new(inbox, node.guard, ReplayGuard::check_state);
    Ok(match node.run.pacing {
        Pacing::Lockstep => run_camera(&mut stage, &mut inbox, &mut out, log),
        Pacing::Free { period_ns } => run_camera_free(
            &mut stage,
            &mut inbox,
            &mut out,
            &MonotonicClock,
            period_ns,
            log,
        ),
    })
}

/// Feature extraction: a feature set per frame (in a free run, per cycle).
fn features(node: &Node, log: &mut Log) -> Ran {
    let mut stage = factory::feature_stage(node.run);
    let mut inbox = Timed::new(
        node.transport.frame_subscriber_with(node.frames)?,
        node.timing,
    );
    let mut out = Timed::new(node.transport.publisher::<FeatureSet>()?, node.timing);
    sd_notify::ready();
    Ok(match node.run.pacing {
        Pacing::Lockstep => run_features(&mut stage, &mut inbox, &mut out),
        Pacing::Free { .. } => run_features_free(&mut stage, &mut inbox, &mut out, log),
    })
}

/// Aspect inference: a belief per feature set, checkpointed after every cycle.
fn aspects(node: &Node) -> Ran {
    let mut stage = factory::aspect_stage(node.run, aspects_checkpoint(node.dir)?);
    let mut inbox = Timed::new(node.transport.subscriber::<FeatureSet>()?, node.timing);
    let mut out = Timed::new(node.transport.publisher::<Belief>()?, node.timing);
    sd_notify::ready();
    let mut save = saver(node.dir.join(ASPECTS_CHECKPOINT), ASPECTS_KIND)?;
    Ok(run_aspects(&mut stage, &mut inbox, &mut out, &mut save))
}

/// The learner: a command per belief, checkpointed after every cycle. Without a supervisor it
/// writes the run's outputs itself, on a writer thread of this scope (joined once the outputs
/// are dropped).
fn learner(node: &Node, log: &mut Log) -> Ran {
    std::thread::scope(|scope| {
        let resumed = learner_checkpoint(node.dir)?;
        let mut outputs = match node.out {
            Some(out) => {
                let (outputs, writer) =
                    NodeOutputs::open(node.run, node.dir, out, resumed.as_ref())?;
                std::thread::Builder::new()
                    .name("output-writer".into())
                    .spawn_scoped(scope, move || writer.run())
                    .context("starting the output writer thread")?;
                Some(outputs)
            }
            None => None,
        };
        let mut stage = factory::learner_stage(node.run, resumed)?;
        let mut inbox = Timed::new(node.transport.subscriber::<Belief>()?, node.timing);
        let mut out = Timed::new(node.transport.publisher::<Command>()?, node.timing);
        sd_notify::ready();
        let mut checkpoint = saver(node.dir.join(LEARNER_CHECKPOINT), LEARNER_KIND)?;
        let result = run_learner(
            &mut stage,
            &mut inbox,
            &mut out,
            &mut |state, belief, command| {
                sd_notify::set_learner_progress(command.aspects, command.m1);
                let Some(outputs) = outputs.as_mut() else {
                    return checkpoint(state);
                };
                // The journal first: a checkpoint never holds a cycle the journal lacks.
                outputs
                    .record(belief, command)
                    .map_err(|e| crate::error_line(&e))?;
                checkpoint(state)?;
                if outputs.due(command) {
                    outputs
                        .write(&state.learner)
                        .map_err(|e| format!("writing the outputs: {}", crate::error_line(&e)))?;
                }
                Ok(())
            },
        );
        // Finished, stopped by a signal or failed: the shutdown begins (the service manager
        // hears it before the last write), and the outputs hold everything learned.
        sd_notify::stopping();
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
    })
}

/// The actuator: executes each command and reports the pose reached, checkpointed after every
/// cycle (a restarted simulated actuator resumes at the checkpoint's pose).
fn actuator(node: &Node, log: &mut Log) -> Ran {
    let path = node.dir.join(ACTUATOR_CHECKPOINT);
    let record: Option<ActuatorRecord> = load_checkpoint(&path, ACTUATOR_KIND)?;
    let mut stage = factory::actuator_stage(node.run, node.guard, record)?;
    let mut inbox = GuardedInbox::new(
        Timed::new(node.transport.subscriber::<Command>()?, node.timing),
        node.guard,
        ReplayGuard::check_command,
    );
    let mut out = Timed::new(node.transport.publisher::<ActuatorState>()?, node.timing);
    sd_notify::ready();
    let mut save = saver(path, ACTUATOR_KIND)?;
    Ok(run_actuator(
        &mut stage, &mut inbox, &mut out, &mut save, log,
    ))
}

//! `imsl node SERVICE --dir RUN_DIR`: one service of the process set. Builds the service's
//! ports on iceoryx2, resumes its checkpoint if there is one, and runs its loop.

use crate::cli::{NodeArgs, Service};
use crate::config::{Run, RunSpec};
use crate::inproc::{actuator_driver_at, camera_driver, learner_stage};
use crate::node::{
    Exit, NodeError, run_actuator, run_aspects, run_camera, run_features, run_learner,
};
use crate::ports::{FrameInbox, FrameOutbox, Inbox, Outbox, PortError};
use crate::transport::{
    FramePublisher, FrameSubscriber, Message, Publisher, Subscriber, Transport, TransportError,
};
use anyhow::{Context, Result};
use imsl_common::msg::{ActuatorState, Belief, Command, FeatureSet, FrameHeader};
use imsl_common::perception::aspects::AspectBank;
use imsl_common::perception::features::FeatureExtractor;
use imsl_common::pipeline::{
    ActuatorRecord, ActuatorStage, AspectStage, AspectState, CameraStage, FeatureStage,
    LearnerStage, LearnerState,
};
use imsl_common::snapshot::{self, Durability, write_replace};
use serde::Serialize;
use serde::de::DeserializeOwned;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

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

impl<T: Message> Inbox<T> for Subscriber<T> {
    fn recv_with<R>(&mut self, f: impl FnOnce(&T) -> R) -> Result<R, PortError> {
        loop {
            if let Some(sample) = self.recv(None).map_err(port_error)? {
                return Ok(f(&sample));
            }
        }
    }
}

impl<T: Message + Default> Outbox<T> for Publisher<T> {
    fn publish_with<R>(&mut self, f: impl FnOnce(&mut T) -> R) -> Result<R, PortError> {
        let mut loan = self.loan().map_err(port_error)?;
        let r = f(&mut loan);
        loan.send().map_err(port_error)?;
        Ok(r)
    }
}

impl FrameInbox for FrameSubscriber {
    fn recv_frame<R>(&mut self, f: impl FnOnce(&FrameHeader, &[u8]) -> R) -> Result<R, PortError> {
        loop {
            if let Some(sample) = self.recv(None).map_err(port_error)? {
                return Ok(f(sample.header(), sample.payload()));
            }
        }
    }
}

impl FrameOutbox for FramePublisher {
    fn publish_frame<R>(
        &mut self,
        len: usize,
        f: impl FnOnce(&mut FrameHeader, &mut [u8]) -> R,
    ) -> Result<R, PortError> {
        let mut loan = self.loan(len).map_err(port_error)?;
        let (header, payload) = loan.parts_mut();
        let r = f(header, payload);
        loan.send().map_err(port_error)?;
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

fn saver<T: Serialize>(path: PathBuf, kind: &'static str) -> impl FnMut(&T) -> Result<(), String> {
    move |value: &T| {
        let bytes = snapshot::encode(kind, value).map_err(|e| e.to_string())?;
        // Per-cycle checkpoints must survive the process being killed, not a power loss; the
        // final state is written durably by the supervisor.
        write_replace(&path, &bytes, Durability::Process).map_err(|e| e.to_string())
    }
}

/// The learner checkpoint of a run folder, if any.
pub fn learner_checkpoint(dir: &Path) -> Result<Option<LearnerState>> {
    load_checkpoint(&dir.join(LEARNER_CHECKPOINT), LEARNER_KIND)
}

/// The aspect-inference checkpoint of a run folder, if any.
pub fn aspects_checkpoint(dir: &Path) -> Result<Option<AspectState>> {
    load_checkpoint(&dir.join(ASPECTS_CHECKPOINT), ASPECTS_KIND)
}

/// Runs one service until the run is done or a signal stops it.
pub fn run_node(args: &NodeArgs) -> Result<ExitCode> {
    let mut run = load_run(&args.dir)?;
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
    let transport = Transport::open(&run.spec.run, args.service.name())
        .with_context(|| format!("opening the transport of run {}", run.spec.run))?;
    let dir = &args.dir;
    let mut log = |m: &str| eprintln!("imsl {}: {m}", args.service.name());
    let result = match args.service {
        Service::Camera => {
            let mut stage = CameraStage::new(camera_driver(&run)?);
            let mut inbox = transport.subscriber::<ActuatorState>()?;
            let mut out = transport.frame_publisher(stage.format().layout())?;
            run_camera(&mut stage, &mut inbox, &mut out, &mut log)
        }
        Service::FeatureExtraction => {
            let mut stage = FeatureStage::new(FeatureExtractor::new(run.features.clone()));
            let mut inbox = transport.frame_subscriber()?;
            let mut out = transport.publisher::<FeatureSet>()?;
            run_features(&mut stage, &mut inbox, &mut out)
        }
        Service::AspectInference => {
            let path = dir.join(ASPECTS_CHECKPOINT);
            let mut stage = match aspects_checkpoint(dir)? {
                Some(state) => AspectStage::from_state(state),
                None => AspectStage::new(AspectBank::new(run.aspects.clone())),
            };
            let mut inbox = transport.subscriber::<FeatureSet>()?;
            let mut out = transport.publisher::<Belief>()?;
            run_aspects(
                &mut stage,
                &mut inbox,
                &mut out,
                &mut saver(path, ASPECTS_KIND),
            )
        }
        Service::Learner => {
            let path = dir.join(LEARNER_CHECKPOINT);
            let mut stage = match learner_checkpoint(dir)? {
                Some(state) => LearnerStage::from_state(state),
                None => learner_stage(&run)?,
            };
            let mut inbox = transport.subscriber::<Belief>()?;
            let mut out = transport.publisher::<Command>()?;
            run_learner(
                &mut stage,
                &mut inbox,
                &mut out,
                &mut saver(path, LEARNER_KIND),
            )
        }
        Service::Actuator => {
            let path = dir.join(ACTUATOR_CHECKPOINT);
            let record: Option<ActuatorRecord> = load_checkpoint(&path, ACTUATOR_KIND)?;
            let mut stage = match record {
                Some(r) => ActuatorStage::resume(actuator_driver_at(&run, Some(r.theta))?, r),
                None => ActuatorStage::new(actuator_driver_at(&run, None)?),
            };
            let mut inbox = transport.subscriber::<Command>()?;
            let mut out = transport.publisher::<ActuatorState>()?;
            run_actuator(
                &mut stage,
                &mut inbox,
                &mut out,
                &mut saver(path, ACTUATOR_KIND),
                &mut log,
            )
        }
    };
    match result {
        Ok(Exit::Done) => Ok(ExitCode::SUCCESS),
        // A signal is a clean stop: the state of the last cycle is already checkpointed.
        Err(NodeError::Port(PortError::Interrupted)) => Ok(ExitCode::SUCCESS),
        Err(e) => Err(e).with_context(|| format!("service {}", args.service.name())),
    }
}

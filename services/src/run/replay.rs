//! Replay drivers in a run (`--camera replay:FILE`, `--actuator replay:FILE`): opening a replay
//! camera, and the guard that ends a run when the recording can no longer answer it (the
//! drivers are opened by [`crate::run::factory`], which sets up the watches).
//!
//! A replay driver reports a divergence or the end of its recording as a driver fault, which
//! alone would only make the learner skip a cycle. Both conditions are permanent, so the
//! [`ReplayGuard`] checks each command and actuator state before the stage acts on it: the
//! in-process loop stops with the error, and a service returns it from its receive (so it
//! neither executes nor publishes anything for that cycle). A paced replay camera's end is
//! known only when it happens: the camera the factory opens signals it to the guard
//! ([`ReplayGuard::watch_paced`]), and the guard's next check of an actuator state stops the run. A fakenect dump
//! (`--camera freenect` with Debian's fakenect library) ends the same way: the freenect camera
//! signals the end of the dump ([`ReplayGuard::watch_dump`]). The check is the same in a lockstep and a
//! free-running camera (`--clock free`), whose polling inbox the guard wraps too. The first
//! such error is kept ([`ReplayGuard::fatal`]) so that a service can exit with it as a
//! configuration error, which its supervisor does not restart.

use crate::run::config::Run;
use anyhow::{Context, Result};
use imsl_common::driver::DriverSpec;
use imsl_common::msg::{ActuatorState, Command, flags};
use imsl_hw::actuator::RefusedSignal;
use imsl_hw::camera::freenect::DumpEnd;
use imsl_hw::mcap_io::{read_info, topics};
use imsl_hw::replay::{EndSignal, Pace, ReplayCamera, ReplayError, ReplayScript, ReplaySource};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

/// Why a guarded run cannot go on.
#[derive(Debug, thiserror::Error)]
pub enum GuardError {
    /// The replay diverged or its recording ended.
    #[error(transparent)]
    Replay(#[from] ReplayError),
    /// A camera that plays a finite source (a fakenect dump) has no more frames.
    #[error("camera {camera}: {cause}")]
    CameraEnded { camera: String, cause: String },
    /// The hardware actuator refused too many commands in a row.
    #[error("{0}")]
    ActuatorRefused(String),
}

/// Opens `--camera replay:FILE[?pace=...]`.
pub fn open_camera(path: &Path) -> Result<ReplayCamera> {
    let source = ReplaySource::parse(path)?;
    ReplayCamera::open(&source).with_context(|| format!("--camera replay:{}", path.display()))
}

/// What a run's replay drivers can still answer.
#[derive(Default)]
pub struct ReplayGuard {
    /// A lockstep replay camera: its file and frame count.
    frames: Option<(PathBuf, u64)>,
    /// A replay actuator's recorded commands.
    script: Option<Arc<ReplayScript>>,
    /// A paced replay camera opened by [`ReplayGuard::camera_driver`]: its file and end signal.
    paced: OnceLock<(PathBuf, EndSignal)>,
    /// A fakenect camera opened by [`ReplayGuard::camera_driver`]: its description and the
    /// end signal of its dump.
    dump: OnceLock<(String, DumpEnd)>,
    /// The first error a guarded inbox stopped on.
    fatal: OnceLock<String>,
    /// A hardware actuator opened by [`ReplayGuard::actuator_driver`]: set when its device has
    /// refused too many commands in a row.
    refused: OnceLock<RefusedSignal>,
}

impl ReplayGuard {
    /// The guard of `run` (empty unless it replays); loads the actuator's recording once.
    pub fn for_run(run: &Run) -> Result<ReplayGuard> {
        let mut guard = ReplayGuard::default();
        if let DriverSpec::Replay(path) = &run.camera {
            let source = ReplaySource::parse(path)?;
            if source.pace == Pace::Lockstep {
                let info = read_info(&source.path)
                    .with_context(|| format!("--camera replay:{}", path.display()))?;
                guard.frames = Some((source.path, info.count(topics::FRAME)));
            }
        }
        if let DriverSpec::Replay(path) = &run.actuator {
            let source = ReplaySource::parse(path)?;
            let script = ReplayScript::load(&source.path)
                .with_context(|| format!("--actuator replay:{}", path.display()))?;
            guard.script = Some(Arc::new(script));
        }
        Ok(guard)
    }

    /// The recorded commands a replay actuator answers from, if the run has one.
    pub fn script(&self) -> Option<&Arc<ReplayScript>> {
        self.script.as_ref()
    }

    /// Watches a hardware actuator for refusing too many commands in a row.
    pub fn watch_refusals(&self, signal: RefusedSignal) {
        let _ = self.refused.set(signal);
    }

    /// Watches a paced replay camera reading `file` for the end of its recording.
    pub fn watch_paced(&self, file: PathBuf, signal: EndSignal) {
        let _ = self.paced.set((file, signal));
    }

    /// Watches a camera playing a finite source (`describe` names it) for its end.
    pub fn watch_dump(&self, describe: String, signal: DumpEnd) {
        let _ = self.dump.set((describe, signal));
    }

    /// The error a guarded inbox stopped on, if one did: the divergence or the end of a
    /// recording, which no restart can cure.
    pub fn fatal(&self) -> Option<&str> {
        self.fatal.get().map(String::as_str)
    }

    /// Whether the camera has a frame for the cycle of `state`: for a lockstep replay, whether
    /// the recording holds it; for a paced replay or a fakenect dump, whether its end has not
    /// come yet.
    pub fn check_state(&self, state: &ActuatorState) -> Result<(), GuardError> {
        let k = state.stamp.k;
        if state.stamp.has(flags::DONE) {
            return Ok(());
        }
        if let Some((path, signal)) = self.paced.get()
            && let Some(end) = signal.get()
        {
            return Err(ReplayError::Ended {
                path: path.clone(),
                what: "frame",
                k: end.k,
                last: end.last,
            }
            .into());
        }
        if let Some((camera, signal)) = self.dump.get()
            && let Some(cause) = signal.get()
        {
            return Err(GuardError::CameraEnded {
                camera: camera.clone(),
                cause: cause.clone(),
            });
        }
        match &self.frames {
            Some((path, n)) if k >= *n => Err(ReplayError::Ended {
                path: path.clone(),
                what: "frame",
                k,
                last: n.saturating_sub(1),
            }
            .into()),
            _ => Ok(()),
        }
    }

    /// Whether the actuator can answer this command: a hardware device has not refused too
    /// many commands in a row, and a replay actuator's recording has it.
    pub fn check_command(&self, command: &Command) -> Result<(), GuardError> {
        if let Some(message) = self.refused.get().and_then(|signal| signal.get()) {
            return Err(GuardError::ActuatorRefused(message.clone()));
        }
        match &self.script {
            Some(script) if !command.stamp.has(flags::DONE) => script
                .check(command.stamp.k, command.action, command.theta)
                .map(|_| ())
                .map_err(GuardError::from),
            _ => Ok(()),
        }
    }

    /// Keeps the first error a check stopped a service on, and returns its message.
    pub fn fail(&self, e: GuardError) -> String {
        let message = e.to_string();
        let _ = self.fatal.set(message.clone());
        message
    }
}

//! Replay drivers in a run (`--camera replay:FILE`, `--actuator replay:FILE`): opening them, and
//! the guard that ends a run when the recording can no longer answer it.
//!
//! A replay driver reports a divergence or the end of its recording as a driver fault, which
//! alone would only make the learner skip a cycle. Both conditions are permanent, so the
//! [`ReplayGuard`] checks each command and actuator state before the stage acts on it: the
//! in-process loop stops with the error, and a service returns it from its receive (so it
//! neither executes nor publishes anything for that cycle). A paced replay camera's end is
//! known only when it happens: the camera the guard opens ([`ReplayGuard::camera_driver`])
//! signals it, and the guard's next check of an actuator state stops the run. A fakenect dump
//! (`--camera freenect` with Debian's fakenect library) ends the same way: the freenect camera
//! the guard opens signals the end of the dump. The check is the same in a lockstep and a
//! free-running camera (`--clock free`), whose polling inbox the guard wraps too. The first
//! such error is kept ([`ReplayGuard::fatal`]) so that a service can exit with it as a
//! configuration error, which its supervisor does not restart.

use crate::node::freerun::PollInbox;
use crate::node::ports::{Inbox, PortError};
use crate::run::config::Run;
use anyhow::{Context, Result};
use imsl_common::driver::{ActuatorDriver, CameraDriver, DriverSpec};
use imsl_common::msg::{ActuatorState, Command, PlainMessage, flags};
use imsl_hw::actuator::{RefusalPolicy, Refusals, RefusedSignal};
use imsl_hw::camera::freenect::{DumpEnd, FreenectCamera};
use imsl_hw::mcap_io::{read_info, topics};
use imsl_hw::replay::{
    EndSignal, Pace, ReplayActuator, ReplayCamera, ReplayError, ReplayScript, ReplaySource,
};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};
use std::time::Duration;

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

    /// The run's actuator driver, the replay one built from the script already loaded; a
    /// hardware one is watched for refusing every command ([`Refusals`]).
    pub fn actuator_driver(&self, run: &Run, pose: Option<f64>) -> Result<Box<dyn ActuatorDriver>> {
        match &self.script {
            Some(script) => Ok(Box::new(ReplayActuator::from_script(script.clone()))),
            None => {
                let driver = crate::run::inproc::actuator_driver_at(run, pose)?;
                if matches!(run.actuator, DriverSpec::Sim) {
                    return Ok(driver);
                }
                let guarded = Refusals::new(driver, RefusalPolicy::default());
                let _ = self.refused.set(guarded.signal());
                Ok(Box::new(guarded))
            }
        }
    }

    /// The run's camera driver; a paced replay camera is watched for the end of its recording,
    /// a freenect camera for the end of the fakenect dump it may replay.
    pub fn camera_driver(&self, run: &Run) -> Result<Box<dyn CameraDriver>> {
        match &run.camera {
            DriverSpec::Replay(path) => {
                let camera = open_camera(path)?;
                if camera.pace() == Pace::Recorded {
                    let file = ReplaySource::parse(path)?.path;
                    let _ = self.paced.set((file, camera.end_signal()));
                }
                Ok(Box::new(camera))
            }
            spec @ DriverSpec::Freenect { index } => {
                let camera =
                    FreenectCamera::open(*index).with_context(|| format!("--camera {spec}"))?;
                let _ = self.dump.set((camera.describe(), camera.end_signal()));
                Ok(Box::new(camera))
            }
            _ => crate::run::inproc::camera_driver(run),
        }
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

    /// Wraps a service's inbox (blocking, or polling as a free-running camera's) so that a
    /// message the replay cannot answer ends the service.
    pub fn guard_inbox<'g, T: PlainMessage, I>(
        &'g self,
        inner: I,
        check: fn(&ReplayGuard, &T) -> Result<(), GuardError>,
    ) -> GuardedInbox<'g, T, I> {
        GuardedInbox {
            inner,
            guard: self,
            check,
        }
    }

    /// Keeps the first error a guarded inbox stopped on and turns it into the port error that
    /// ends the service's loop.
    fn stop(&self, e: GuardError) -> PortError {
        let message = e.to_string();
        let _ = self.fatal.set(message.clone());
        PortError::Transport(message)
    }
}

/// An inbox whose messages pass a [`ReplayGuard`] check first.
pub struct GuardedInbox<'g, T: PlainMessage, I> {
    inner: I,
    guard: &'g ReplayGuard,
    check: fn(&ReplayGuard, &T) -> Result<(), GuardError>,
}

impl<T: PlainMessage, I: Inbox<T>> Inbox<T> for GuardedInbox<'_, T, I> {
    fn recv_with<R>(&mut self, f: impl FnOnce(&T) -> R) -> Result<R, PortError> {
        let (guard, check) = (self.guard, self.check);
        self.inner
            .recv_with(|m| check(guard, m).map(|()| f(m)))?
            .map_err(|e| guard.stop(e))
    }
}

impl<T: PlainMessage, I: PollInbox<T>> PollInbox<T> for GuardedInbox<'_, T, I> {
    fn recv_timeout_with<R>(
        &mut self,
        timeout: Duration,
        f: impl FnOnce(&T) -> R,
    ) -> Result<Option<R>, PortError> {
        let (guard, check) = (self.guard, self.check);
        match self
            .inner
            .recv_timeout_with(timeout, |m| check(guard, m).map(|()| f(m)))?
        {
            None => Ok(None),
            Some(checked) => checked.map(Some).map_err(|e| guard.stop(e)),
        }
    }
}

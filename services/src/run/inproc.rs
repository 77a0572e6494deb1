//! `--mode inproc`: the five stages called in a loop in one process, with the same stage code
//! and the same per-cycle random streams as the process set, so both modes give identical runs.

use crate::report::finish::RunResult;
use crate::report::monitor::Progress;
use crate::run::config::Run;
use crate::run::factory;
use crate::run::replay::ReplayGuard;
use anyhow::{Result, bail};
use imsl_common::driver::{ActuatorDriver, CameraDriver};
use imsl_common::msg::{Belief, FeatureSet, FrameHeader, flags};
use imsl_common::pipeline::{ActuatorStage, CameraStage};

/// Runs all five stages in this process until the learner is done.
///
/// `on_cycle` sees the progress after every cycle (for progress lines).
pub fn run_inproc(run: &Run, on_cycle: &mut dyn FnMut(&Progress)) -> Result<RunResult> {
    run_inproc_to_end(run, on_cycle)?.into_result()
}

/// A run that ended, at its end or by an error: what its finished cycles learned, and the
/// error that ended it, if one did.
pub struct Ended {
    pub result: RunResult,
    pub error: Option<anyhow::Error>,
}

impl Ended {
    /// The result of a run that ended at its end; the error of one that did not.
    pub fn into_result(self) -> Result<RunResult> {
        match self.error {
            Some(e) => Err(e),
            None => Ok(self.result),
        }
    }
}

/// [`run_inproc`] that keeps the finished cycles of a run ended by an error (the end of a
/// replay, a driver that failed); an error only if the run could not start.
pub fn run_inproc_to_end(run: &Run, on_cycle: &mut dyn FnMut(&Progress)) -> Result<Ended> {
    let guard = ReplayGuard::for_run(run)?;
    let camera = factory::camera_driver(run, &guard)?;
    let actuator = factory::actuator_driver(run, &guard, None)?;
    run_guarded(run, &guard, camera, actuator, on_cycle, &mut NoHook)
}

/// The stages of one control cycle, as a [`StageHook`] sees them, in the order they run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Stage {
    /// The camera driver's capture (the simulated render).
    Camera,
    /// Feature extraction (multi-scale LoG blobs, colour, 3D).
    Features,
    /// Aspect inference (generalized Hough scoring, new aspects).
    Aspects,
    /// The learner: belief update of counts and rewards, and the strategy's choice.
    Learner,
    /// The monitor's evaluation of the cycle (trace row, ground truth).
    Monitor,
    /// The actuator driver's move (not called on the learner's final DONE cycle).
    Actuator,
}

/// Called around every stage call of the in-process loop (for example to time it). A hook sees
/// the calls but not their data, so it cannot change a run.
pub trait StageHook {
    /// Runs `call`, the work of `stage`, and returns its result.
    fn stage<R>(&mut self, stage: Stage, call: impl FnOnce() -> R) -> R;
}

/// The hook that only calls: the untimed loop compiles to the plain stage calls.
pub struct NoHook;

impl StageHook for NoHook {
    #[inline(always)]
    fn stage<R>(&mut self, _stage: Stage, call: impl FnOnce() -> R) -> R {
        call()
    }
}

/// [`run_inproc`] with the given drivers instead of the ones the run names (tests use it to
/// wrap drivers, e.g. to inject faults). A replay recording the run names still guards the
/// cycles (a divergence from it ends the run).
pub fn run_inproc_with(
    run: &Run,
    camera: Box<dyn CameraDriver>,
    actuator: Box<dyn ActuatorDriver>,
    on_cycle: &mut dyn FnMut(&Progress),
) -> Result<RunResult> {
    run_inproc_hooked(run, camera, actuator, on_cycle, &mut NoHook)
}

/// [`run_inproc_with`] calling `hook` around every stage call (the timed runs of
/// `imsl experiment alpha` and the chain bench). Guard checks, recording and `on_cycle` run
/// outside the hook.
pub fn run_inproc_hooked<H: StageHook>(
    run: &Run,
    camera: Box<dyn CameraDriver>,
    actuator: Box<dyn ActuatorDriver>,
    on_cycle: &mut dyn FnMut(&Progress),
    hook: &mut H,
) -> Result<RunResult> {
    let guard = ReplayGuard::for_run(run)?;
    run_guarded(run, &guard, camera, actuator, on_cycle, hook)?.into_result()
}

/// The loop of [`run_inproc_with`], checked by `guard` (which opened the camera, if it is a
/// paced replay whose end it watches).
fn run_guarded<H: StageHook>(
    run: &Run,
    guard: &ReplayGuard,
    camera: Box<dyn CameraDriver>,
    actuator: Box<dyn ActuatorDriver>,
    on_cycle: &mut dyn FnMut(&Progress),
    hook: &mut H,
) -> Result<Ended> {
    let mut camera = CameraStage::new(camera);
    let mut features = factory::feature_stage(run);
    let mut aspects = factory::aspect_stage(run, None);
    let mut learner = factory::learner_stage(run, None)?;
    let mut actuator = ActuatorStage::new(actuator);
    let mut monitor = factory::monitor(run);
    let mut recorder = match &run.record {
        Some(path) => Some(crate::run::record::Recorder::for_run(path, run)?),
        None => None,
    };

    let mut header: FrameHeader = camera.format();
    let mut payload = vec![0u8; header.layout().len()];
    let mut feature_set = Box::<FeatureSet>::default();
    let mut belief = Box::<Belief>::default();
    let mut state = actuator.current();
    let mut cycles = || -> Result<()> {
        loop {
            guard.check_state(&state)?;
            let fault = hook.stage(Stage::Camera, || {
                camera.step(&state, &mut header, &mut payload)
            })?;
            if let Some(fault) = fault {
                eprintln!("imsl: camera fault at cycle {}: {fault}", state.stamp.k);
            }
            hook.stage(Stage::Features, || {
                features.step(&header, &payload, &mut feature_set)
            })?;
            hook.stage(Stage::Aspects, || aspects.step(&feature_set, &mut belief))?;
            let Some((command, _)) = hook.stage(Stage::Learner, || learner.step(&belief))? else {
                bail!("learner dropped cycle {} as a duplicate", belief.stamp.k);
            };
            // The cycle is finished once the learner has decided: it counts however the run ends.
            hook.stage(Stage::Monitor, || monitor.observe(&belief, &command));
            on_cycle(monitor.progress());
            if let Some(r) = &mut recorder {
                r.cycle(&state, &header, &payload, &feature_set, &belief, &command)?;
            }
            if command.stamp.has(flags::DONE) {
                return Ok(());
            }
            guard.check_command(&command)?;
            match hook.stage(Stage::Actuator, || actuator.step(&command))? {
                Some((next, fault)) => {
                    if let Some(fault) = fault {
                        eprintln!(
                            "imsl: actuator fault at command {}: {fault}",
                            command.stamp.k
                        );
                    }
                    state = next;
                }
                None => bail!(
                    "actuator dropped command {} as a duplicate",
                    command.stamp.k
                ),
            }
        }
    };
    let mut error = cycles().err();
    // The recording is finished however the run ended, so what was recorded stays readable.
    if let Some(r) = recorder
        && let Err(e) = r.finish()
    {
        error.get_or_insert(e);
    }
    Ok(Ended {
        result: RunResult {
            monitor,
            learner: learner.learner().clone(),
            bank: aspects.bank().clone(),
        },
        error,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::config::LoopArgs;
    use crate::run::config::RunSpec;
    use crate::run::mode::Mode;

    /// Records the stages it is called around.
    struct Recorder(Vec<Stage>);

    impl StageHook for Recorder {
        fn stage<R>(&mut self, stage: Stage, call: impl FnOnce() -> R) -> R {
            self.0.push(stage);
            call()
        }
    }

    /// The hook sees every stage call of every cycle in order (no actuator move on the final
    /// DONE cycle) and changes nothing in the run.
    #[test]
    fn the_hook_sees_every_stage_call_in_order() {
        let args = LoopArgs {
            max_actions: 6,
            ..LoopArgs::default()
        };
        let run = RunSpec::from_args(&args, "t".into(), "random", 3, Mode::Inproc, "sim", "sim")
            .and_then(RunSpec::validate)
            .expect("valid run");
        let (camera, actuator) = crate::run::factory::drivers(&run).expect("drivers");
        let mut hook = Recorder(Vec::new());
        let hooked =
            run_inproc_hooked(&run, camera, actuator, &mut |_| {}, &mut hook).expect("hooked run");
        let plain = run_inproc(&run, &mut |_| {}).expect("plain run");
        assert!(crate::report::monitor::same_trace(
            hooked.monitor.rows(),
            plain.monitor.rows()
        ));
        assert_eq!(hooked.learner, plain.learner);

        let cycles = plain.monitor.rows().len() + 1;
        let mut expected = Vec::new();
        for k in 0..cycles {
            expected.extend([
                Stage::Camera,
                Stage::Features,
                Stage::Aspects,
                Stage::Learner,
                Stage::Monitor,
            ]);
            if k + 1 < cycles {
                expected.push(Stage::Actuator);
            }
        }
        assert_eq!(hook.0, expected);
    }
}

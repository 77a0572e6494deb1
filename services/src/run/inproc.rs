//! `--mode inproc`: the five stages called in a loop in one process, with the same stage code
//! and the same per-cycle random streams as the process set, so both modes give identical runs.

use crate::report::monitor::{Monitor, Progress};
use crate::run::config::Run;
use anyhow::{Context, Result, bail};
use imsl_common::driver::{ActuatorDriver, CameraDriver, DriverSpec};
use imsl_common::learner::Learner;
use imsl_common::msg::{Belief, FeatureSet, FrameHeader, flags};
use imsl_common::perception::aspects::AspectBank;
use imsl_common::perception::features::FeatureExtractor;
use imsl_common::pipeline::{ActuatorStage, AspectStage, CameraStage, FeatureStage, LearnerStage};
use imsl_sim::drivers::{SimActuator, SimCamera};
use imsl_sim::truth::Truth;

/// What a finished run leaves behind.
pub struct RunResult {
    pub monitor: Monitor,
    pub learner: Learner,
    pub bank: AspectBank,
}

/// The camera driver a run asks for.
pub fn camera_driver(run: &Run) -> Result<Box<dyn CameraDriver>> {
    match &run.camera {
        DriverSpec::Sim => Ok(Box::new(SimCamera::new(&run.world, run.spec.seed))),
        DriverSpec::Replay(path) => Ok(Box::new(crate::run::replay::open_camera(path)?)),
        hw => imsl_hw::open_camera(hw).with_context(|| format!("--camera {hw}")),
    }
}

/// The actuator driver a run asks for.
pub fn actuator_driver(run: &Run) -> Result<Box<dyn ActuatorDriver>> {
    actuator_driver_at(run, None)
}

/// The actuator driver a run asks for; a simulated actuator resumes at `pose` if given (a
/// hardware actuator is where it is).
pub fn actuator_driver_at(run: &Run, pose: Option<f64>) -> Result<Box<dyn ActuatorDriver>> {
    match &run.actuator {
        DriverSpec::Sim => {
            let mut sim = SimActuator::new(&run.world, run.spec.seed);
            if let Some(theta) = pose {
                sim.set_pose(theta)
                    .with_context(|| format!("restoring the actuator pose {theta}"))?;
            }
            Ok(Box::new(sim))
        }
        DriverSpec::Replay(path) => {
            let source = imsl_hw::replay::ReplaySource::parse(path)?;
            let driver = imsl_hw::replay::ReplayActuator::open(&source)
                .with_context(|| format!("--actuator {}", run.actuator))?;
            Ok(Box::new(driver))
        }
        hw => imsl_hw::open_actuator(hw).with_context(|| format!("--actuator {hw}")),
    }
}

/// A fresh learner stage for a run.
pub fn learner_stage(run: &Run) -> Result<LearnerStage> {
    let thetas = run.world.actions().to_vec();
    let learner = Learner::new(thetas.len(), run.learner, &run.spec.strategy)
        .context("creating the learner")?;
    Ok(LearnerStage::new(learner, run.spec.seed, thetas))
}

/// A monitor for a run (with ground truth where the world has it).
pub fn monitor(run: &Run) -> Monitor {
    let truth = run.world.has_ground_truth().then(|| Truth::new(&run.world));
    Monitor::new(run.world.actions().len(), &run.learner, truth)
}

/// Runs all five stages in this process until the learner is done.
///
/// `on_cycle` sees the progress after every cycle (for progress lines).
pub fn run_inproc(run: &Run, on_cycle: &mut dyn FnMut(&Progress)) -> Result<RunResult> {
    let guard = crate::run::replay::ReplayGuard::for_run(run)?;
    let camera = guard.camera_driver(run)?;
    let actuator = guard.actuator_driver(run, None)?;
    run_guarded(run, &guard, camera, actuator, on_cycle, &mut NoHook)
}

/// The camera and actuator drivers of a run, opened through the run's replay guard (which
/// loads the recording a replay actuator answers from). The timed loops use them; a paced
/// replay's end is watched only by the guard [`run_inproc`] keeps.
pub fn drivers(run: &Run) -> Result<(Box<dyn CameraDriver>, Box<dyn ActuatorDriver>)> {
    let guard = crate::run::replay::ReplayGuard::for_run(run)?;
    Ok((guard.camera_driver(run)?, guard.actuator_driver(run, None)?))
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
    let guard = crate::run::replay::ReplayGuard::for_run(run)?;
    run_guarded(run, &guard, camera, actuator, on_cycle, hook)
}

/// The loop of [`run_inproc_with`], checked by `guard` (which opened the camera, if it is a
/// paced replay whose end it watches).
fn run_guarded<H: StageHook>(
    run: &Run,
    guard: &crate::run::replay::ReplayGuard,
    camera: Box<dyn CameraDriver>,
    actuator: Box<dyn ActuatorDriver>,
    on_cycle: &mut dyn FnMut(&Progress),
    hook: &mut H,
) -> Result<RunResult> {
    let mut camera = CameraStage::new(camera);
    let mut features = FeatureStage::new(FeatureExtractor::new(run.features.clone()));
    let mut aspects = AspectStage::new(AspectBank::new(run.aspects.clone()));
    let mut learner = learner_stage(run)?;
    let mut actuator = ActuatorStage::new(actuator);
    let mut monitor = monitor(run);
    let mut recorder = match &run.record {
        Some(path) => Some(crate::run::record::Recorder::for_run(path, run)?),
        None => None,
    };

    let mut header: FrameHeader = camera.format();
    let mut payload = vec![0u8; header.layout().len()];
    let mut feature_set = Box::<FeatureSet>::default();
    let mut belief = Box::<Belief>::default();
    let mut state = actuator.current();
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
        if let Some(r) = &mut recorder {
            r.cycle(&state, &header, &payload, &feature_set, &belief, &command)?;
        }
        hook.stage(Stage::Monitor, || monitor.observe(&belief, &command));
        on_cycle(monitor.progress());
        if command.stamp.has(flags::DONE) {
            break;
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
    if let Some(r) = recorder {
        r.finish()?;
    }
    Ok(RunResult {
        monitor,
        learner: learner.learner().clone(),
        bank: aspects.bank().clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::{LoopArgs, Mode};
    use crate::run::config::RunSpec;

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
        let (camera, actuator) = drivers(&run).expect("drivers");
        let mut hook = Recorder(Vec::new());
        let hooked =
            run_inproc_hooked(&run, camera, actuator, &mut |_| {}, &mut hook).expect("hooked run");
        let plain = run_inproc(&run, &mut |_| {}).expect("plain run");
        assert!(crate::experiment::same_trace(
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
